"""The constraint's activity per run, from the SB3 logger's progress.csv of a PCPO / GRPCPO cell."""

from __future__ import annotations

import json
import math
from pathlib import Path

import pandas as pd
import pytest

from sb3_grcpo.experiments.report.activity import activity_table, constraint_activity, miss_reason
from sb3_grcpo.experiments.report.writer import with_miss_reasons


def _progress(b: list[float], active: list[float], **extra: list[float]) -> pd.DataFrame:
    updates = pd.DataFrame(
        {
            "time/total_timesteps": [2048 * (k + 1) for k in range(len(b))],
            "train/b": b,
            "train/projection_active": active,
            "train/recovery": [0.0] * len(b),
            "train/step_fraction": [1.0] * (len(b) - 1) + [0.0],
            **extra,
        }
    )
    evaluation = pd.DataFrame({"time/total_timesteps": [0], "eval/mean_reward": [10.0]})  # no train/ keys
    return pd.concat([evaluation, updates], ignore_index=True)


def test_violated_and_projected_updates_are_counted_per_update_row():
    progress = _progress(b=[0.5, 0.2, -0.1, -0.3], active=[1.0, 0.0, 1.0, 0.0])
    activity = constraint_activity(progress)
    assert activity["updates"] == 4  # the evaluation row is not an update
    assert activity["violated_updates"] == 2 and activity["violated_share"] == 0.5 and activity["projected_share"] == 0.5
    assert activity["violated_unprojected"] == 1  # b = 0.2 > 0, not projected
    assert activity["projected_unviolated"] == 1  # b = -0.1: projected because the step would break it
    assert activity["rejected_share"] == 0.25 and activity["recovery_share"] == 0.0
    assert activity["b_last_quarter"] == -0.3  # the last of four updates
    assert "risk_percentile_last_quarter" not in activity  # PCPO logs no risk percentile


def test_grpcpo_runs_report_their_risk_percentile_and_final_threshold():
    progress = _progress(
        b=[0.1] * 8,
        active=[0.0] * 8,
        **{"train/risk_percentile": [0.9] * 6 + [0.3, 0.5], "train/risk_threshold_next": [0.5] * 7 + [0.42]},
    )
    activity = constraint_activity(progress)
    assert activity["risk_percentile_last_quarter"] == pytest.approx(0.4) and activity["risk_threshold_last"] == 0.42
    assert activity["violated_unprojected"] == 8


def test_a_run_without_a_constraint_is_refused():
    with pytest.raises(ValueError, match="PCPO or GRPCPO"):
        constraint_activity(pd.DataFrame({"time/total_timesteps": [1], "train/approx_kl": [0.01]}))


def test_the_table_has_a_row_per_finished_constrained_cell_with_a_progress_file(tmp_path: Path):
    def cell(env: str, method: str, algo: str, progress: bool = True, finished: bool = True) -> None:
        folder = tmp_path / "train" / env / method / "seed0"
        folder.mkdir(parents=True)
        if finished:
            result = {"kind": "train", "env": env, "method": method, "seed": 0, "algo": algo}
            (folder / "result.json").write_text(json.dumps(result))
        if progress:
            _progress(b=[1.0, -1.0], active=[1.0, 1.0]).to_csv(folder / "progress.csv", index=False)

    cell("HopperLongLeg-v4", "grpcpo", "grpcpo")
    cell("HopperLongLeg-v4", "pcpo_rate", "pcpo")
    cell("HopperLongLeg-v4", "ppo", "ppo")  # no constraint
    cell("HopperShortLeg-v4", "grpcpo", "grpcpo", progress=False)  # a snapshot keeps no progress.csv
    cell("HopperShortLeg-v4", "pcpo_rate", "pcpo", finished=False)  # still running
    cell("Walker2dLongLeg-v4", "pcpo_rate", "pcpo", progress=False)
    pd.DataFrame({"time/total_timesteps": [0, 2048], "eval/mean_reward": [1.0, None]}).to_csv(
        tmp_path / "train/Walker2dLongLeg-v4/pcpo_rate/seed0/progress.csv", index=False
    )  # one rollout: its update is never dumped, so the run has no update row
    table = activity_table(tmp_path)
    assert sorted(table["method"]) == ["grpcpo", "pcpo_rate"] and set(table["env"]) == {"HopperLongLeg-v4"}
    assert (table["projected_share"] == 1.0).all() and not math.isnan(table["violated_share"].iloc[0])


def test_a_missed_limit_names_every_cause_its_training_log_shows():
    n = 40
    violated = [0.1] * n
    # every violated update projected, the cost gradient's signal share logged at ~0: projections along noise
    noise_only = constraint_activity(
        _progress(violated, [1.0] * n, **{"train/capped_recovery": [0.0] * n, "train/a_signal_share": [0.01] * n})
    )
    assert miss_reason(noise_only).startswith("cost gradient unresolved (median signal share 0.010)")
    # a third of the violated updates not projected, and half of them capped recoveries, with a resolved gradient
    leaky = constraint_activity(
        _progress(
            violated,
            [0.0] * 14 + [1.0] * 26,
            **{"train/capped_recovery": [1.0] * 20 + [0.0] * 20, "train/a_signal_share": [0.3] * n},
        )
    )
    assert miss_reason(leaky) == (
        "violated in 40 of 40 updates, not projected in 14; corrections beyond the step cap (capped recovery in 50% "
        "of the updates)"
    )
    # projected, resolved, not capped: the first-order model failed; the in-sample form logs no signal share
    resolved = constraint_activity(_progress(violated, [1.0] * n))
    assert miss_reason(resolved).startswith("projected in 40 of 40 violated updates with a resolved gradient")
    never = constraint_activity(_progress([-0.1] * n, [0.0] * n))
    assert miss_reason(never).startswith("never violated in training")
    assert miss_reason(None).startswith("no training log kept")


def test_the_limit_table_explains_only_the_cells_that_miss():
    limits = pd.DataFrame(
        {
            "env": ["HopperLongLeg-v4"] * 3,
            "method": ["pcpo_rate"] * 3,
            "seed": [0, 1, 2],
            "final_limit": [0.025, 0.025, -1e-4],
            "within_limit": [True, False, False],
        }
    )
    activity = pd.DataFrame(
        [{"env": "HopperLongLeg-v4", "method": "pcpo_rate", "seed": 1, **constraint_activity(_progress([0.1] * 8, [0.0] * 8))}]
    )
    table = with_miss_reasons(limits, activity)
    assert table["why_missed"].tolist() == [
        "",
        "violated in 8 of 8 updates, not projected in 8",
        "a limit at or below zero (the source never incurs this cost on this body); no training log kept "
        "(progress.csv), so no cause can be read off",
    ]


def test_the_activity_says_where_the_measured_cost_and_the_signal_share_went():
    n = 8
    progress = _progress(
        [0.1] * n,
        [1.0] * n,
        **{
            "train/measured_cost": [0.4, 0.4, 0.3, 0.3, 0.2, 0.2, 0.1, 0.3],
            "train/capped_recovery": [0.0] * n,
            "train/a_signal_share": [0.4, 0.2, 0.1, 0.1, 0.1, 0.1, 0.0, 0.02],
        },
    )
    activity = constraint_activity(progress)
    assert activity["measured_cost_first_quarter"] == pytest.approx(0.4)
    assert activity["measured_cost_last_quarter"] == pytest.approx(0.2)
    assert activity["measured_cost_sd_last_quarter"] == pytest.approx(pd.Series([0.1, 0.3]).std())
    assert activity["a_signal_share_first_quarter"] == pytest.approx(0.3)
    assert activity["a_signal_share_last_quarter"] == pytest.approx(0.01)
