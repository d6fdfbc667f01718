"""benchmarks/paired_cells.py: the tally of a candidate update against a baseline on the same cells."""

from __future__ import annotations

import importlib.util
from pathlib import Path

import pandas as pd
import pytest

SCRIPT = Path(__file__).resolve().parents[1] / "benchmarks" / "paired_cells.py"


@pytest.fixture(scope="module")
def paired_cells():
    spec = importlib.util.spec_from_file_location("paired_cells", SCRIPT)
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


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


def test_a_pair_names_two_folders_and_their_arms(paired_cells):
    import argparse

    label, candidate, baseline = paired_cells.parse_pair("robust=a/cells:pcpo_rate,b/cells:pcpo_rate_every_violation")
    assert label == "robust" and candidate == (Path("a/cells"), "pcpo_rate")
    assert baseline == (Path("b/cells"), "pcpo_rate_every_violation")
    with pytest.raises(argparse.ArgumentTypeError, match="LABEL=CANDIDATE_CELLS:ARM,BASELINE_CELLS:ARM"):
        paired_cells.parse_pair("robust=a/cells")
