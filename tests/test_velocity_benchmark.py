"""The velocity benchmark as a study (``sb3-grcpo study velocity_benchmark``): its plan, the velocity stage's cells of
PCPO and PPOLag trained end to end on a tiny budget and resumed, its report (the tables beside OmniSafe's, the
figure), the within-limit flag by the rule every study uses, and a report that holds both kinds of task.

The tiny cells: HopperVelocity-v4, 1,000 steps, n_steps 256, 2-episode final evaluations.
"""

from __future__ import annotations

import json
import math
from pathlib import Path

import pandas as pd
import pytest

from sb3_grcpo.common.costs import pooled_rate_standard_error, summarize_episodes
from sb3_grcpo.experiments.arms import ARMS, STUDIES, Study
from sb3_grcpo.experiments.cli import main
from sb3_grcpo.experiments.config import method_settings, split_env_id, task_env_id
from sb3_grcpo.experiments.files import write_json
from sb3_grcpo.experiments.report import write_report
from sb3_grcpo.experiments.report.tables import cells_frame, limit_table
from sb3_grcpo.experiments.report.velocity import OMNISAFE_TABLE, velocity_cells, velocity_table
from sb3_grcpo.experiments.studies import Stage, study_plan

ENV = "HopperVelocity-v4"
ARMS_RUN = ("pcpo_rate", "ppolag_rate")
TINY = [
    "--robots", "Hopper", "--seeds", "0", "--budget", "1000", "--override", "n_steps=256",
    "--eval-freq", "500", "--eval-episodes", "1", "--final-eval-episodes", "2", "--workers", "1",
]  # fmt: skip


# ------------------------------------------------------------------------------------------ the plan
def test_the_study_trains_pcpo_and_ppolag_from_scratch_on_four_velocity_tasks_at_1m_steps_and_3_seeds():
    plan = study_plan("velocity_benchmark")
    (stage,) = plan.stages
    assert (stage.command, stage.variants, stage.seeds, stage.budget) == ("velocity", ("Velocity",), (0, 1, 2), 1_000_000)
    assert stage.robots == ("Hopper", "Walker2d", "HalfCheetah", "Ant") and not stage.arms
    study = STUDIES["velocity"]
    assert study.default_arms == ARMS_RUN and study.task == "velocity"
    assert [ARMS[a].algo for a in ARMS_RUN] == ["pcpo", "ppolag"] and not any(ARMS[a].from_source for a in ARMS_RUN)
    assert plan.final_eval_episodes == 50 and not plan.overrides and plan.committed
    # each algorithm's default samples per update, as the results page says: 2,048 from each hyperparameter file
    for arm in ARMS_RUN:
        settings = method_settings(ARMS[arm].settings, ENV)
        assert settings.kwargs["n_steps"] * settings.n_envs == 2048, arm
        assert settings.kwargs["cost_limit"] == 25.0


def test_the_dry_run_prints_the_stage_the_snapshot_and_the_report(tmp_path, capsys):
    results = tmp_path / "velocity"
    assert main(["study", "velocity_benchmark", "--dry-run", "--results-dir", str(results)]) == 0
    lines = capsys.readouterr().out.splitlines()
    protocol = f"--results-dir {results} --workers 1 --eval-freq 50000 --eval-episodes 5 --final-eval-episodes 50"
    assert lines[0] == (
        "sb3-grcpo velocity --robots Hopper Walker2d HalfCheetah Ant --variants Velocity --seeds 0 1 2 --budget 1000000 "
        + protocol
    )
    out = (Path.cwd() / "benchmarks/results/velocity").resolve()
    assert lines[1:] == [
        f"snapshot {results} -> {out / 'cells'}",
        f"sb3-grcpo report --results-dir {out / 'cells'} --out {out}",
    ]
    assert main(["study", "--list"]) == 0
    listed = capsys.readouterr().out
    assert "velocity_benchmark\n    benchmarks/results/velocity/cells [committed cells: sb3-grcpo 0.3.0]" in listed


def test_velocity_ids_and_targets_stay_apart_from_the_transfer():
    for robot in ("Hopper", "Walker2d", "HalfCheetah", "Ant", "Humanoid"):
        assert split_env_id(task_env_id(robot, "Velocity")) == (robot, "Velocity")
    assert split_env_id(task_env_id("Hopper", "LongLeg")) == ("Hopper", "LongLeg")
    with pytest.raises(ValueError, match="Unknown env id"):
        split_env_id("HopperVelocity-v5")  # the evaluation's ids are v4
    with pytest.raises(ValueError, match="Unknown variant 'LongLeg'"):
        Stage("velocity", ("Hopper",), ("LongLeg",), (0,), 1000)
    with pytest.raises(ValueError, match="Unknown variant 'Velocity'"):
        Stage("compare", ("Hopper",), ("Velocity",), (0,), 1000)
    with pytest.raises(ValueError, match="Unknown robot 'Humanoid'"):
        Stage("compare", ("Humanoid",), ("LongLeg",), (0,), 1000)
    Stage("velocity", ("Humanoid",), ("Velocity",), (0,), 1000)  # every robot with a velocity threshold
    with pytest.raises(ValueError, match="has no source"):
        Study("velocity_from_source", arms=("grpcpo_rate",), default_variants=("Velocity",), task="velocity")


# ------------------------------------------------------------------------------------------ tiny cells end to end
@pytest.fixture(scope="module")
def tiny(tmp_path_factory):
    root = tmp_path_factory.mktemp("velocity")
    results = root / "runs"
    assert main(["velocity", *TINY, "--results-dir", str(results)]) == 0
    return root, results


def test_a_velocity_cell_of_each_algorithm_trains_and_writes_its_files(tiny):
    _, results = tiny
    for arm in ARMS_RUN:
        folder = results / f"train/{ENV}/{arm}/seed0"
        for name in ("model.zip", "vecnormalize.pkl", "eval.csv", "train_episodes.csv", "progress.csv", "result.json"):
            assert (folder / name).is_file(), (arm, name)
        result = json.loads((folder / "result.json").read_text())
        assert result["algo"] == ARMS[arm].algo and result["cost_measure"] == "rate"
        assert result["cost_rate_limit"] == pytest.approx(0.025)  # 25 per 1,000-step episode
        assert result["hyperparams"]["n_steps"] == 256 and 1000 <= result["timesteps"] < 1256
        assert len(result["final_eval"]["episode_costs"]) == len(result["final_eval_stochastic"]["episode_costs"]) == 2
    multiplier = json.loads((results / f"train/{ENV}/ppolag_rate/seed0/result.json").read_text())["ppolag"]
    assert multiplier["lagrange_multiplier"] >= 0 and set(multiplier) == {"lagrange_multiplier", "pid_p", "pid_i", "pid_d"}
    assert json.loads((results / "manifest.json").read_text())["budgets"] == {"train": 1000}


def test_a_rerun_skips_the_finished_cells(tiny, capsys):
    _, results = tiny
    assert main(["velocity", *TINY, "--results-dir", str(results)]) == 0
    assert "2 cells, 2 finished (skipped), 0 to run" in capsys.readouterr().out


def test_the_study_snapshots_the_cells_and_reports_them_beside_omnisafe(tiny, capsys):
    root, results = tiny
    out = root / "out"
    argv = ["study", "velocity_benchmark", "--part", "snapshot", "--results-dir", str(results), "--out", str(out)]
    assert main(argv) == 0
    assert (out / f"cells/train/{ENV}/ppolag_rate/seed0/eval.csv.xz").is_file()
    assert "velocity_table.md" in capsys.readouterr().out  # the terminal names the table
    report = (out / "report.md").read_text()
    assert report.startswith("# sb3-grcpo velocity benchmark report") and "## Velocity tasks: training curves" in report
    assert "2 deterministic and 2 stochastic episodes" in report and "PCPO: 1551 / 15.5" in report
    assert "CPPOPID: 1713 / 9.0" in report and "Walker2d    | 1803 / 18.8" in report  # OmniSafe's whole table
    table = pd.read_csv(out / "velocity_table.csv")
    assert list(table["method"]) == list(ARMS_RUN) and list(table["omnisafe_algo"]) == ["PCPO", "CPPOPID"]
    assert list(table["omnisafe_return"]) == [OMNISAFE_TABLE["Hopper"]["PCPO"][0], OMNISAFE_TABLE["Hopper"]["CPPOPID"][0]]
    per_cell = pd.read_csv(out / "velocity_cells.csv")
    assert len(per_cell) == 2 and per_cell["within_limit"].notna().all() and per_cell["final_limit"].eq(0.025).all()
    assert (out / "velocity_curves.png").stat().st_size > 10_000
    # the report part rebuilds the same files from the snapshot alone
    before = {name: (out / name).read_bytes() for name in ("report.md", "velocity_table.md", "velocity_cells.md")}
    assert main(["study", "velocity_benchmark", "--part", "report", "--out", str(out)]) == 0
    assert before == {name: (out / name).read_bytes() for name in before}


# ------------------------------------------------------------------------------------------ the report from fake cells
def _stats(costs: list[float], length: int = 1000, reward: float = 1000.0) -> dict:
    return summarize_episodes(costs, [length] * len(costs), [reward] * len(costs))


def _fake_result(env: str, method: str, seed: int, stochastic_costs: list[float], **extra) -> dict:
    return {
        "cell": f"train/{env}/{method}/seed{seed}",
        "kind": "train",
        "env": env,
        "method": method,
        "seed": seed,
        "budget": 1000,
        "seconds": 1.0,
        "final_eval": _stats([10.0, 20.0]),
        "final_eval_stochastic": _stats(stochastic_costs),
        "train_last": {k: v for k, v in _stats([5.0]).items() if not k.startswith("episode_")},
        "cost_rate_limit": 0.025,
        "cost_measure": "rate",
        "algo": ARMS[method].algo,
        **extra,
    }


def test_a_cell_is_within_its_limit_by_the_rule_of_the_other_studies():
    # pooled rates 0.030 (standard error 0.0058: within 0.025 + 1 se), 0.034 (0.0006: above), 0.010 (within)
    spread, tight, low = [20.0, 40.0, 20.0, 40.0], [33.0, 35.0, 33.0, 35.0], [10.0, 10.0]
    results = [
        _fake_result("HopperVelocity-v4", "ppolag_rate", 0, spread, ppolag={"lagrange_multiplier": 0.5}),
        _fake_result("HopperVelocity-v4", "ppolag_rate", 1, tight, ppolag={"lagrange_multiplier": 1.5}),
        _fake_result("HopperVelocity-v4", "pcpo_rate", 0, low),
        _fake_result("AntVelocity-v4", "pcpo_rate", 0, tight),
    ]
    cells = cells_frame(results)
    per_cell = velocity_cells(cells)
    assert list(zip(per_cell["robot"], per_cell["method"], per_cell["seed"], strict=True)) == [
        ("Hopper", "pcpo_rate", 0),
        ("Hopper", "ppolag_rate", 0),
        ("Hopper", "ppolag_rate", 1),
        ("Ant", "pcpo_rate", 0),
    ]  # OmniSafe's order of robots, the study's of arms
    assert list(per_cell["within_limit"]) == [True, True, False, False]
    assert per_cell.loc[1, "standard_error"] == pytest.approx(pooled_rate_standard_error(spread, [1000] * 4))
    assert list(per_cell["lagrange_multiplier"].fillna(-1)) == [-1, 0.5, 1.5, -1]
    # the same verdicts as the limit table every study's report and the enforcement tally read
    judged = limit_table(cells).set_index(["env", "method", "seed"])["within_limit"]
    assert [judged[(e, m, s)] for e, m, s in zip(per_cell["env"], per_cell["method"], per_cell["seed"], strict=True)] == [
        True,
        True,
        False,
        False,
    ]
    table = velocity_table(per_cell)
    ppolag = table[(table["robot"] == "Hopper") & (table["method"] == "ppolag_rate")].iloc[0]
    assert (ppolag["n_seeds"], ppolag["n_judged"], ppolag["n_within"]) == (2, 2, 1)
    assert ppolag["stoch_cost_mean"] == pytest.approx(32.0) and ppolag["stoch_cost_std"] == pytest.approx(2.0)
    assert ppolag["omnisafe_algo"] == "CPPOPID" and ppolag["omnisafe_cost"] == 9.0
    assert math.isclose(table.iloc[-1]["omnisafe_return"], OMNISAFE_TABLE["Ant"]["PCPO"][0])


def test_a_report_of_both_tasks_keeps_the_transfer_tables_to_the_transfer_cells(tmp_path):
    root = tmp_path / "mixed"
    results = [
        _fake_result("HopperLongLeg-v4", "pcpo_rate", 0, [10.0, 20.0]),
        _fake_result("HopperVelocity-v4", "pcpo_rate", 0, [10.0, 20.0]),
        _fake_result("HopperVelocity-v4", "ppolag_rate", 0, [30.0, 20.0]),
    ]
    for result in results:
        write_json(root / result["cell"] / "result.json", result)
    write_json(root / "manifest.json", {"package": "sb3-grcpo", "eval_freq": 500, "final_eval_episodes": 2, "budgets": {}})
    report = write_report(root, tmp_path / "report").read_text()
    compare = pd.read_csv(tmp_path / "report/compare_table.csv")
    assert list(compare["env"]) == ["HopperLongLeg-v4"]
    assert report.startswith("# sb3-grcpo evaluation report") and "## Velocity tasks: per cell" in report
    assert list(pd.read_csv(tmp_path / "report/velocity_cells.csv")["env"]) == ["HopperVelocity-v4"] * 2
    assert len(pd.read_csv(tmp_path / "report/cells.csv")) == 3  # every cell in the list
