"""benchmarks/paired_cells.py: the tally of a candidate update against a baseline on the same cells."""

from __future__ import annotations

from pathlib import Path

import pandas as pd
import pytest


@pytest.fixture(scope="module")
def paired_cells(load_benchmark):
    return load_benchmark("paired_cells")


def pairs_frame() -> pd.DataFrame:
    """Three bodies' cells: on Hopper the baseline's seed 1 falls (length 150 against 900-1000)."""
    rows = []
    for env, seed, candidate, baseline in [
        ("HopperLongLeg-v4", 0, (0.020, 0.002, True, 3000, 1000), (0.030, 0.003, False, 2800, 950)),
        ("HopperLongLeg-v4", 1, (0.024, 0.002, True, 2900, 900), (0.060, 0.004, False, 500, 150)),
        ("Walker2dLongLeg-v4", 0, (0.060, 0.010, False, 800, 400), (0.020, 0.004, True, 900, 420)),
    ]:
        row = {"study": "s", "env": env, "seed": seed}
        for side, values in (("candidate", candidate), ("baseline", baseline)):
            cost, se, within, ret, length = values
            row.update({f"limit_{side}": 0.025, f"cost_{side}": cost, f"se_{side}": se, f"within_{side}": within})
            row.update({f"return_{side}": ret, f"length_{side}": length})
        rows.append(row)
    return pd.DataFrame(rows)


def test_a_collapse_is_half_the_bodys_other_episode_lengths_and_the_tally_counts_each_side(paired_cells):
    pairs = paired_cells.mark_collapses(pairs_frame())
    assert pairs["collapsed_baseline"].tolist() == [False, True, False]
    assert not pairs["collapsed_candidate"].any()
    tally = paired_cells.tally(pairs).set_index("side")
    assert tally.loc["candidate", "within_limit"] == 2 and tally.loc["baseline", "within_limit"] == 1
    assert tally.loc["candidate", "above_twice_the_limit"] == 1  # 0.060 > 2 x 0.025
    assert tally.loc["baseline", "above_twice_the_limit"] == 1
    assert tally.loc["baseline", "collapsed"] == 1 and tally.loc["candidate", "median_return"] == 2900
    # Hopper: the candidate alone keeps its limit (twice); Walker2d: the baseline alone
    assert [paired_cells.kept_limit_winner(row) for _, row in pairs.iterrows()] == ["candidate", "candidate", "baseline"]
    assert tally.loc["candidate", "wins_at_kept_limit"] == 2 and tally.loc["baseline", "wins_at_kept_limit"] == 1
    assert tally.loc["candidate", "sign_test_p"] == pytest.approx(1.0)  # 2 against 1 decides nothing


def test_a_pair_both_keep_goes_to_the_higher_return_and_the_sign_test_is_exact(paired_cells):
    row = pairs_frame().iloc[0].copy()
    row[["within_candidate", "within_baseline"]] = True
    assert paired_cells.kept_limit_winner(row) == "candidate"  # 3000 against 2800
    row["return_baseline"] = 3000
    assert paired_cells.kept_limit_winner(row) == "neither"
    row[["within_candidate", "within_baseline"]] = False
    assert paired_cells.kept_limit_winner(row) == "neither"
    assert paired_cells.sign_test_p(5, 0) == pytest.approx(2 / 32)
    assert paired_cells.sign_test_p(5, 2) == pytest.approx(2 * (1 + 7 + 21) / 128)
    assert paired_cells.sign_test_p(0, 0) == 1.0


def test_a_pair_names_two_folders_and_their_arms(paired_cells):
    import argparse

    label, candidate, baseline = paired_cells.parse_pair("robust=a/cells:pcpo_rate,b/cells:pcpo_rate_every_violation")
    assert label == "robust" and candidate == (Path("a/cells"), "pcpo_rate")
    assert baseline == (Path("b/cells"), "pcpo_rate_every_violation")
    with pytest.raises(argparse.ArgumentTypeError, match="LABEL=CANDIDATE_CELLS:ARM,BASELINE_CELLS:ARM"):
        paired_cells.parse_pair("robust=a/cells")
