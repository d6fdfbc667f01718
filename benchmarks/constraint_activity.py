"""
How often each PCPO / GRPCPO training cell's constraint was violated, and how often its step was projected, from
the ``progress.csv`` the cells keep in their results folders (and in the snapshots ``sb3-grcpo study`` makes; the
evaluation's committed snapshots do not keep it).

    python benchmarks/constraint_activity.py \\
        --results-dir paper=runs/eval_paper --results-dir ant_zoo=runs/ant_zoo_defaults \\
        --results-dir halfcheetah_zoo=runs/halfcheetah_zoo_settings \\
        --results benchmarks/results/evaluation/diagnostics/constraint_activity

Per update, ``b > 0`` is a violated constraint (the measured cost above its limit; GRPCPO: the risk percentile
above delta_t) and ``train/projection_active`` says whether the step was projected
(:func:`sb3_grcpo.experiments.report.activity.constraint_activity`). Prints one row per results folder, env and
method (means over the seeds) and writes ``cells.csv`` (one row per cell) and ``summary.csv`` / ``summary.md``
under ``--results`` (:func:`sb3_grcpo.experiments.report.activity.write_activity`; a study's own activity tables are
written by ``sb3-grcpo study NAME``).
"""

from __future__ import annotations

import argparse
from pathlib import Path

from sb3_grcpo.experiments.files import labelled_folder
from sb3_grcpo.experiments.report.activity import write_activity


def main(argv: list[str] | None = None) -> int:
    """Write the activity tables of the folders the command line names (:func:`write_activity`) and print the summary.

    :param argv: the arguments (default: the command line's)
    :return: the exit status
    """
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[1], formatter_class=argparse.RawTextHelpFormatter)
    parser.add_argument("--results-dir", action="append", required=True, type=labelled_folder, help="LABEL=PATH (repeatable)")
    parser.add_argument("--results", type=Path, required=True, help="folder for cells.csv, summary.csv and summary.md")
    args = parser.parse_args(argv)
    summary = write_activity(args.results_dir, args.results)
    if summary.empty:
        parser.error("None of the folders holds a finished PCPO or GRPCPO training cell with a progress.csv.")
    print(summary.to_markdown(index=False, floatfmt=".3f"))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
