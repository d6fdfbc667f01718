"""benchmarks/margin_error_calibration.py: the margin's error against the measured cost's update-to-update spread."""

from __future__ import annotations

import math

import numpy as np
import pandas as pd
import pytest


@pytest.fixture(scope="module")
def calibration(load_benchmark):
    return load_benchmark("margin_error_calibration")


def progress_frame(n_updates: int, noise: float, logged_error: float, seed: int = 0) -> pd.DataFrame:
    """A PCPO log of a policy whose cost stays at 0.02: each update measures it with ``noise``, logs ``logged_error``
    as its error and holds the measurement plus that to a limit of 0.025; rows between updates (episode logs) carry
    no update keys."""
    rng = np.random.default_rng(seed)
    measured = 0.02 + noise * rng.standard_normal(n_updates)
    updates = pd.DataFrame(
        {
            "train/measured_cost": measured,
            "train/measured_cost_standard_error": logged_error,
            "train/held_cost": measured + logged_error,
            "train/cost_limit": 0.025,
        }
    )
    between = pd.DataFrame({"rollout/ep_rew_mean": np.ones(n_updates)})
    return pd.concat([updates, between], ignore_index=True)


def test_a_calibrated_error_matches_the_update_to_update_spread_and_a_small_one_is_named(calibration):
    calibrated = calibration.update_calibration(progress_frame(3000, noise=0.01, logged_error=0.01))
    assert calibrated["updates"] == 2000  # the updates after the first third; rows without an update are skipped
    assert calibrated["update_to_update_spread"] == pytest.approx(0.01, rel=0.05)
    assert calibrated["spread_over_error"] == pytest.approx(1.0, rel=0.05)
    # held = measured + 0.01 > 0.025 where measured > 0.015: P(N(0.02, 0.01) > 0.015) = 0.69
    assert calibrated["held_above_limit_share"] == pytest.approx(0.69, abs=0.03)
    small = calibration.update_calibration(progress_frame(3000, noise=0.01, logged_error=0.001))
    assert small["spread_over_error"] == pytest.approx(10.0, rel=0.05)
    too_short = calibration.update_calibration(progress_frame(3, noise=0.01, logged_error=0.01))
    assert math.isnan(too_short["update_to_update_spread"])
