"""
Is the constraint enforced? Over the training cells of several studies' snapshots: how many constrained cells end at
or below their own final limit (the report's limit table: the stochastic policy's cost within one standard error of
its 50 final episodes), and how many violated updates went unprojected (their ``progress.csv``), per study and in all.

    python benchmarks/enforcement_tally.py \\
        --study robustness=benchmarks/results/robustness/cross_fit/cells:pcpo_rate \\
        --study ant=benchmarks/results/evaluation/ant_zoo_cross_fit/cells \\
        --study from_scratch=benchmarks/results/evaluation/pcpo_rate_cross_fit/cells \\
        --study cost_measure=benchmarks/results/cost_measure/cross_fit/cells \\
        --out benchmarks/results/enforcement_tally.csv

``LABEL=CELLS[:ARM,ARM...]``: a snapshot folder (``cells/``, with its manifest) and, optionally, the arms that count
(the others, e.g. a study's candidate options, are left out). A cell counts where both its limit and its stochastic
final evaluation are known. Prints a table and writes it as CSV (a row per study, then "all").
"""

from __future__ import annotations

import argparse
from pathlib import Path

import pandas as pd

from sb3_grcpo.experiments.files import write_csv
from sb3_grcpo.experiments.report.activity import results_activity
from sb3_grcpo.experiments.report.tables import cells_frame, limit_table, load_results


def parse_study(text: str) -> tuple[str, Path, list[str] | None]:
    """``LABEL=CELLS[:ARM,ARM]`` -> (label, folder, arms or None)."""
    label, sep, rest = text.partition("=")
    if not sep or not label:
        raise argparse.ArgumentTypeError(f"--study {text!r}: write LABEL=CELLS or LABEL=CELLS:ARM,ARM.")
    folder, _, arms = rest.partition(":")
    return label, Path(folder), arms.split(",") if arms else None


def study_tally(folder: Path, arms: list[str] | None) -> dict[str, float]:
    """Cells within their own limit, and violated updates left unprojected, of one snapshot."""
    results = load_results(folder)
    limits = limit_table(cells_frame(results))
    activity = results_activity(results)
    if arms is not None:
        limits = limits[limits["method"].isin(arms)] if not limits.empty else limits
        activity = activity[activity["method"].isin(arms)] if not activity.empty else activity
    judged = limits.dropna(subset=["within_limit"]) if not limits.empty else limits
    within = int(judged["within_limit"].astype(bool).sum()) if not judged.empty else 0
    violated = int(activity["violated_updates"].sum()) if not activity.empty else 0
    unprojected = int(activity["violated_unprojected"].sum()) if not activity.empty else 0
    return {
        "cells": len(judged),
        "within_limit": within,
        "within_share": within / len(judged) if len(judged) else float("nan"),
        "violated_updates": violated,
        "unprojected": unprojected,
        "unprojected_share": unprojected / violated if violated else float("nan"),
    }


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--study", type=parse_study, action="append", required=True, help="LABEL=CELLS[:ARM,ARM]")
    parser.add_argument("--out", type=Path, default=None, help="CSV to write (default: none)")
    args = parser.parse_args(argv)

    rows = [{"study": label, **study_tally(folder, arms)} for label, folder, arms in args.study]
    table = pd.DataFrame(rows)
    total = {column: int(table[column].sum()) for column in ("cells", "within_limit", "violated_updates", "unprojected")}
    cells, violated = total["cells"], total["violated_updates"]
    total["within_share"] = total["within_limit"] / cells if cells else float("nan")
    total["unprojected_share"] = total["unprojected"] / violated if violated else float("nan")
    table = pd.concat([table, pd.DataFrame([{"study": "all", **total}])], ignore_index=True)
    print(table.to_string(index=False, float_format=lambda value: f"{value:.3f}"))
    if args.out is not None:
        write_csv(args.out, table)
        print(f"wrote {args.out}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
