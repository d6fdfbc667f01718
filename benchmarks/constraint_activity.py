"""
How often each PCPO / GRPCPO training cell's constraint was violated, and how often its step was projected, from
the ``progress.csv`` the cells keep in their results folders (the committed snapshots do not keep it).

    python benchmarks/constraint_activity.py \\
        --results-dir paper=runs/eval_paper --results-dir ant_zoo=runs/ant_zoo_defaults \\
        --results-dir halfcheetah_zoo=runs/halfcheetah_zoo_settings \\
        --results benchmarks/results/evaluation/diagnostics/constraint_activity

Per update, ``b > 0`` is a violated constraint (the measured cost above its limit; GRPCPO: the risk percentile
above delta_t) and ``train/projection_active`` says whether the step was projected
(:func:`sb3_grcpo.experiments.report.activity.constraint_activity`). Prints one row per results folder, env and
method (means over the seeds) and writes ``cells.csv`` (one row per cell) and ``summary.csv`` / ``summary.md``
under ``--results``.
"""

from __future__ import annotations

import argparse
from pathlib import Path

import pandas as pd

from sb3_grcpo.experiments.report.activity import activity_table

SUMMARY_COLUMNS = (
    "violated_share",
    "projected_share",
    "violated_unprojected",
    "rejected_share",
    "b_last_quarter",
    "risk_percentile_last_quarter",
    "risk_threshold_last",
)


def labelled_folder(text: str) -> tuple[str, Path]:
    """``LABEL=PATH`` (or a bare path, labelled by its name)."""
    label, _, path = text.rpartition("=")
    folder = Path(path)
    if not folder.is_dir():
        raise argparse.ArgumentTypeError(f"{folder} is not a folder: pass a results folder (e.g. runs/eval_paper).")
    return label or folder.name, folder


def summarize(cells: pd.DataFrame) -> pd.DataFrame:
    """Means over the seeds per results folder, env and method, with the number of seeds."""
    columns = [c for c in SUMMARY_COLUMNS if c in cells]
    grouped = cells.groupby(["results", "env", "method"], sort=True)
    summary = grouped[columns].mean()
    summary.insert(0, "seeds", grouped.size())
    summary.insert(1, "updates", grouped["updates"].mean())
    return summary.reset_index()


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[1], formatter_class=argparse.RawTextHelpFormatter)
    parser.add_argument("--results-dir", action="append", required=True, type=labelled_folder, help="LABEL=PATH (repeatable)")
    parser.add_argument("--results", type=Path, required=True, help="folder for cells.csv, summary.csv and summary.md")
    args = parser.parse_args()

    tables = []
    for label, folder in args.results_dir:
        table = activity_table(folder)
        if table.empty:
            print(f"{folder}: no finished PCPO or GRPCPO training cell with a progress.csv")
            continue
        table.insert(0, "results", label)
        tables.append(table)
    if not tables:
        parser.error("None of the folders holds a finished PCPO or GRPCPO training cell with a progress.csv.")
    cells = pd.concat(tables, ignore_index=True)
    summary = summarize(cells)
    args.results.mkdir(parents=True, exist_ok=True)
    cells.to_csv(args.results / "cells.csv", index=False)
    summary.to_csv(args.results / "summary.csv", index=False)
    text = summary.to_markdown(index=False, floatfmt=".3f")
    (args.results / "summary.md").write_text(text + "\n")
    print(text)


if __name__ == "__main__":
    main()
