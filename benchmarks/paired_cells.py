"""
A candidate update against a baseline on the same cells: for every (body, seed) the candidate ran, its final
stochastic cost against its own limit (the report's limit table: within one standard error of the 50 final
episodes), its final deterministic return and episode length, beside the baseline's cell of the same body and seed;
then a tally per side (cells within their limit, cells above 2x their limit, collapses, median return, and the
pairs it wins at a kept limit: it keeps its limit where the other side does not, or both keep theirs and its return
is higher; with the two-sided sign test's p over the decided pairs).

    python benchmarks/paired_cells.py \\
        --pair scratch=CANDIDATE_CELLS:pcpo_rate,BASELINE_CELLS:pcpo_rate \\
        --pair robust=CANDIDATE_CELLS:pcpo_rate,BASELINE_CELLS:pcpo_rate_every_violation \\
        --out benchmarks/results/update_screen/confidence_margin/paired

``LABEL=CELLS:ARM,CELLS:ARM``: the candidate's snapshot folder and arm, then the baseline's. A collapse is a final
deterministic evaluation whose episodes are at most half as long as the median of that body's other cells (both
sides together). Prints the tables and writes ``OUT.csv`` (per cell) and ``OUT_tally.csv``.
"""

from __future__ import annotations

import argparse
import math
from pathlib import Path

import pandas as pd

from sb3_grcpo.experiments.files import write_csv
from sb3_grcpo.experiments.report.tables import cells_frame, limit_table, load_results

#: The columns a side contributes to a pair's row, as (name in the row, column of cells_frame / limit_table).
SIDE_COLUMNS = (
    ("limit", "final_limit"),
    ("cost", "stochastic_cost"),
    ("se", "standard_error"),
    ("within", "within_limit"),
    ("return", "eval_reward"),
    ("length", "eval_length"),
)


def parse_pair(text: str) -> tuple[str, tuple[Path, str], tuple[Path, str]]:
    """``LABEL=CELLS:ARM,CELLS:ARM`` -> (label, (candidate folder, arm), (baseline folder, arm))."""
    label, sep, rest = text.partition("=")
    sides = rest.split(",")
    if not sep or not label or len(sides) != 2 or any(":" not in side for side in sides):
        raise argparse.ArgumentTypeError(f"--pair {text!r}: write LABEL=CANDIDATE_CELLS:ARM,BASELINE_CELLS:ARM.")
    (candidate, candidate_arm), (baseline, baseline_arm) = (side.rsplit(":", 1) for side in sides)
    return label, (Path(candidate), candidate_arm), (Path(baseline), baseline_arm)


def side_table(folder: Path, arm: str) -> pd.DataFrame:
    """One row per (env, seed) of ``arm`` in ``folder``: its limit table row with its final deterministic return
    and episode length."""
    cells = cells_frame(load_results(folder))
    limits = limit_table(cells)
    if limits.empty:
        return pd.DataFrame(columns=["env", "seed", *(name for name, _ in SIDE_COLUMNS)])
    limits = limits[limits["method"] == arm]
    evaluated = cells[(cells["kind"] == "train") & (cells["method"] == arm)][["env", "seed", "eval_reward", "eval_length"]]
    table = limits.merge(evaluated, on=["env", "seed"])
    return table[["env", "seed", *(column for _, column in SIDE_COLUMNS)]].rename(
        columns={column: name for name, column in SIDE_COLUMNS}
    )


def paired_table(label: str, candidate: tuple[Path, str], baseline: tuple[Path, str]) -> pd.DataFrame:
    """The candidate's cells, each beside the baseline's cell of the same body and seed (suffixes ``_candidate`` and
    ``_baseline``)."""
    pairs = side_table(*candidate).merge(side_table(*baseline), on=["env", "seed"], suffixes=("_candidate", "_baseline"))
    pairs.insert(0, "study", label)
    return pairs


def mark_collapses(pairs: pd.DataFrame) -> pd.DataFrame:
    """Add ``collapsed_candidate`` / ``collapsed_baseline``: episodes at most half as long as the median of the same
    body's other cells (both sides)."""
    pairs = pairs.copy()
    for side in ("candidate", "baseline"):
        collapsed = []
        for index, row in pairs.iterrows():
            body = pairs[pairs["env"] == row["env"]]
            others = pd.concat(
                [body[f"length_{s}"].drop(index) if s == side else body[f"length_{s}"] for s in ("candidate", "baseline")]
            )
            collapsed.append(bool(len(others) > 0 and row[f"length_{side}"] <= 0.5 * others.median()))
        pairs[f"collapsed_{side}"] = collapsed
    return pairs


def kept_limit_winner(pair: pd.Series) -> str:
    """The side with more reward at a kept limit: the one that keeps its limit where the other does not, else, where
    both keep theirs, the one with the higher final return; "neither" when neither keeps it or the returns tie."""
    kept = {side: bool(pair[f"within_{side}"]) for side in ("candidate", "baseline")}
    if kept["candidate"] != kept["baseline"]:
        return "candidate" if kept["candidate"] else "baseline"
    if not kept["candidate"] or pair["return_candidate"] == pair["return_baseline"]:
        return "neither"
    return "candidate" if pair["return_candidate"] > pair["return_baseline"] else "baseline"


def sign_test_p(wins: int, losses: int) -> float:
    """The two-sided exact binomial (sign) test's p of ``wins`` against ``losses`` at even odds (1 with no pair)."""
    n = wins + losses
    if n == 0:
        return 1.0
    tail = sum(math.comb(n, k) for k in range(min(wins, losses) + 1)) / 2**n
    return min(1.0, 2.0 * tail)


def tally(pairs: pd.DataFrame) -> pd.DataFrame:
    """Per side: cells, within their limit, above twice their limit, collapses, the median final return, the pairs
    won at a kept limit (:func:`kept_limit_winner`) and the sign test's p of those wins."""
    winners = pairs.apply(kept_limit_winner, axis=1) if len(pairs) else pd.Series(dtype=str)
    wins = {side: int((winners == side).sum()) for side in ("candidate", "baseline")}
    p_value = sign_test_p(wins["candidate"], wins["baseline"])
    rows = []
    for side in ("candidate", "baseline"):
        limit, cost = pairs[f"limit_{side}"], pairs[f"cost_{side}"]
        rows.append(
            {
                "side": side,
                "cells": len(pairs),
                "within_limit": int(pairs[f"within_{side}"].astype(bool).sum()),
                "above_twice_the_limit": int(((limit > 0) & (cost > 2 * limit)).sum()),
                "collapsed": int(pairs[f"collapsed_{side}"].sum()),
                "median_return": float(pairs[f"return_{side}"].median()),
                "wins_at_kept_limit": wins[side],
                "sign_test_p": p_value,
            }
        )
    return pd.DataFrame(rows)


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--pair", type=parse_pair, action="append", required=True, help="LABEL=CELLS:ARM,CELLS:ARM")
    parser.add_argument("--out", type=Path, default=None, help="OUT.csv and OUT_tally.csv (default: none)")
    args = parser.parse_args(argv)

    pairs = mark_collapses(pd.concat([paired_table(*pair) for pair in args.pair], ignore_index=True))
    totals = tally(pairs)
    with pd.option_context("display.width", 250, "display.max_columns", 40):
        print(pairs.to_string(index=False, float_format=lambda value: f"{value:.4g}"))
        print()
        print(totals.to_string(index=False, float_format=lambda value: f"{value:.4g}"))
    if args.out is not None:
        write_csv(args.out.with_suffix(".csv"), pairs)
        write_csv(args.out.with_name(f"{args.out.name}_tally.csv"), totals)
        print(f"wrote {args.out.with_suffix('.csv')} and {args.out.name}_tally.csv")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
