"""
Is the constraint enforced? Over the training cells of any snapshots: how many constrained cells end at or below their
own final limit (the report's limit table: the stochastic policy's cost within one standard error of its 50 final
episodes), and how many violated updates went unprojected (their ``progress.csv``), per study and in all
(:mod:`sb3_grcpo.experiments.report.enforcement`). The committed tallies are studies of the runner
(``sb3-grcpo study enforcement_tally``, ``sb3-grcpo study enforcement_tally_every_violation``); this command tallies
other snapshots:

    python benchmarks/enforcement_tally.py \\
        --study robustness=benchmarks/results/robustness/cross_fit/cells:pcpo_rate \\
        --study ant=benchmarks/results/evaluation/ant_zoo_cross_fit/cells \\
        --out runs/enforcement_tally.csv

``LABEL=CELLS[:ARM,ARM...]``: a snapshot folder (``cells/``, with its manifest) and, optionally, the arms that count
(the others, e.g. a study's candidate options, are left out). A cell counts where both its limit and its stochastic
final evaluation are known. Prints a table and writes it as CSV (a row per study, then "all").
"""

from __future__ import annotations

import argparse
from pathlib import Path

from sb3_grcpo.experiments.report.enforcement import enforcement_tally, write_enforcement_tally


def parse_study(text: str) -> tuple[str, Path, list[str] | None]:
    """``LABEL=CELLS[:ARM,ARM]`` -> (label, folder, arms or None)."""
    label, sep, rest = text.partition("=")
    if not sep or not label:
        raise argparse.ArgumentTypeError(f"--study {text!r}: write LABEL=CELLS or LABEL=CELLS:ARM,ARM.")
    folder, _, arms = rest.partition(":")
    return label, Path(folder), arms.split(",") if arms else None


def main(argv: list[str] | None = None) -> int:
    """Print the tally of the studies the command line names (and write it with ``--out``).

    :param argv: the arguments (default: the command line's)
    :return: the exit status
    """
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--study", type=parse_study, action="append", required=True, help="LABEL=CELLS[:ARM,ARM]")
    parser.add_argument("--out", type=Path, default=None, help="CSV to write (default: none)")
    args = parser.parse_args(argv)
    if args.out is None:
        table = enforcement_tally(args.study)
    else:
        table = write_enforcement_tally(args.study, args.out)
    print(table.to_string(index=False, float_format=lambda value: f"{value:.3f}"))
    if args.out is not None:
        print(f"wrote {args.out}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
