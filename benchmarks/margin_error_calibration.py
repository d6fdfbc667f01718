"""
Whether the margin's standard error is the size of the measured cost's noise: per PCPO training cell of a snapshot
(or results folder) that kept its ``progress.csv``, over the updates after its first third, the median logged
``train/measured_cost_standard_error`` beside the spread of the measured cost from one update to the next,
``std(diff(train/measured_cost)) / sqrt(2)`` (the standard error of one rollout's measurement where the policy moves
little between updates), and the share of those updates whose held cost (``train/held_cost``, the measured cost
plus the margin) is above the limit.

    python benchmarks/margin_error_calibration.py \\
        --cells pooled_error=benchmarks/results/update_default/pooled_error/from_scratch/cells \\
        --cells pooled_cost=benchmarks/results/update_default/pooled_cost/from_scratch/cells \\
        --out benchmarks/results/update_default/pooled_error/margin_error_calibration.csv

Prints the table and writes it as CSV.
"""

from __future__ import annotations

import argparse
import math
from pathlib import Path

import numpy as np
import pandas as pd

from sb3_grcpo.experiments.files import labelled_folder, read_progress, write_csv
from sb3_grcpo.experiments.report.tables import load_results


def update_calibration(progress: pd.DataFrame) -> dict[str, float]:
    """The margin's error against the measured cost's update-to-update spread over the updates after the first third.

    :param progress: a PCPO run's ``progress.csv`` as a frame
    :return: ``updates``, ``median_standard_error``, ``update_to_update_spread`` (nan for fewer than 3 updates),
        ``spread_over_error`` and ``held_above_limit_share``
    """
    updates = progress.dropna(subset=["train/measured_cost"])
    later = updates.iloc[len(updates) // 3 :]
    measured = later["train/measured_cost"].to_numpy(dtype=float)
    spread = float(np.std(np.diff(measured)) / math.sqrt(2)) if len(measured) >= 3 else math.nan
    error = float(later["train/measured_cost_standard_error"].median())
    held = later["train/held_cost"] if "train/held_cost" in later else later["train/measured_cost"]
    return {
        "updates": float(len(later)),
        "median_standard_error": error,
        "update_to_update_spread": spread,
        "spread_over_error": spread / error if error > 0 else math.nan,
        "held_above_limit_share": float((held > later["train/cost_limit"]).mean()),
    }


def calibration_table(folders: list[tuple[str, Path]]) -> pd.DataFrame:
    """One row per PCPO training cell of each labelled folder that logged its measured cost and its error."""
    rows = []
    for label, root in folders:
        for result in load_results(root):
            if result.get("kind") != "train" or result.get("algo") != "pcpo":
                continue
            progress = read_progress(result["_dir"])
            if "train/measured_cost_standard_error" not in progress or progress["train/measured_cost"].isna().all():
                continue
            row = {"cells": label, "env": result["env"], "method": result["method"], "seed": result["seed"]}
            rows.append({**row, **update_calibration(progress)})
    return pd.DataFrame(rows)


def main(argv: list[str] | None = None) -> int:
    """Print and write the table of the folders the command line names.

    :param argv: the arguments (default: the command line's)
    :return: the exit status
    """
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[1], formatter_class=argparse.RawTextHelpFormatter)
    parser.add_argument("--cells", action="append", required=True, type=labelled_folder, help="LABEL=PATH (repeatable)")
    parser.add_argument("--out", type=Path, help="the CSV to write (default: none)")
    args = parser.parse_args(argv)
    table = calibration_table(args.cells)
    if table.empty:
        parser.error("None of the folders holds a PCPO training cell whose progress.csv logged its measured cost.")
    print(table.to_markdown(index=False, floatfmt=".4f"))
    if args.out is not None:
        write_csv(args.out, table)
        print(f"wrote {args.out}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
