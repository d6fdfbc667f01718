"""The evaluation CLI (sb3_grcpo.experiments): every subcommand end to end on a tiny budget, resuming,
the Optuna grid engine, the report's tables, and bad input.

One module-scoped results folder is built once (pipeline: source -> zero-shot -> compare -> report,
then ablate) on Hopper-LongLeg with 1000-step cells, n_steps 256 and 2-episode evaluations.
"""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import threading
import time
from pathlib import Path

import numpy as np
import pandas as pd
import pytest
import yaml
from filelock import FileLock, Timeout

from sb3_grcpo.experiments.cells import LOCK_FILE, Cell, Experiment, is_finished, source_cell, train_cell
from sb3_grcpo.experiments.cli import main
from sb3_grcpo.experiments.config import method_settings, parse_overrides
from sb3_grcpo.experiments.grid import run_worker, study_name
from sb3_grcpo.experiments.report import format_mean_std
from sb3_grcpo.experiments.report.tables import ablation_cells
from sb3_grcpo.experiments.run import claim_cell
from sb3_grcpo.hyperparams import safe_eval_kwargs
from sb3_grcpo.optuna_storage import make_storage
from sb3_grcpo.version import __version__

BUDGET = 1000
TINY = [
    "--robots", "Hopper", "--variants", "LongLeg", "--seeds", "0",
    "--override", "n_steps=256", "--override", "grpcpo:n_reference_episodes=3",
    "--eval-freq", "500", "--eval-episodes", "1", "--final-eval-episodes", "2", "--workers", "1",
]  # fmt: skip
ENV = "HopperLongLeg-v4"


def run_cli(*argv: str) -> int:
    return main(list(argv))


@pytest.fixture(scope="module")
def results(tmp_path_factory):
    root = tmp_path_factory.mktemp("evaluation")
    out = root / "report"
    args = [*TINY, "--results-dir", str(root)]
    assert run_cli("pipeline", "--budget", str(BUDGET), "--source-budget", str(BUDGET), "--out", str(out), *args) == 0
    # the pipeline runs the package's defaults (the rate measure); the paper's episode form beside them
    assert run_cli("compare", "--budget", str(BUDGET), "--methods", "pcpo", "grpcpo", *args) == 0
    assert run_cli("ablate", "--budget", str(BUDGET), "--arms", "grpcpo_random_init", "pcpo_source_quantile", *args) == 0
    assert run_cli("report", "--out", str(out), *args) == 0
    return root, out, args


def test_every_stage_writes_its_cells(results):
    root, out, _ = results
    source = root / "source/HopperTilt-v4/ppo/seed0"
    for name in ("model.zip", "vecnormalize.pkl", "eval.csv", "train_episodes.csv", "progress.csv", "result.json"):
        assert (source / name).is_file(), name
    for body in ("HopperTilt-v4", ENV):
        zero = json.loads((root / f"zero-shot/{body}/source/seed0/result.json").read_text())
        assert len(zero["deterministic"]["episode_costs"]) == 2 and len(zero["stochastic"]["episode_costs"]) == 2
    experiment = Experiment(str(root))
    for method in ("ppo", "pcpo_rate", "grpcpo_rate", "pcpo", "grpcpo", "grpcpo_random_init", "pcpo_source_quantile"):
        assert is_finished(experiment, train_cell(ENV, method, 0)), method
        assert (root / train_cell(ENV, method, 0) / "model.zip").is_file()
    for name in (
        "report.md",
        "cells.csv",
        "compare_table.csv",
        "zero_shot_table.csv",
        "ablation_table.csv",
        "fig2_reward.png",
        "fig3_cost.png",
        "fig4_ablation.png",
    ):
        assert (out / name).is_file(), name
    manifest = json.loads((root / "manifest.json").read_text())
    assert manifest["budgets"] == {"source": BUDGET, "train": BUDGET}


def test_curves_record_the_budget_and_every_training_episode(results):
    root, _, _ = results
    folder = root / train_cell(ENV, "grpcpo", 0)
    result = json.loads((folder / "result.json").read_text())
    steps = result["timesteps"]
    assert BUDGET <= steps < BUDGET + 256  # SB3 finishes the last rollout of n_steps
    evals = pd.read_csv(folder / "eval.csv")
    assert evals["timesteps"].iloc[0] == 0 and evals["timesteps"].iloc[-1] == steps
    assert evals["timesteps"].is_monotonic_increasing and len(evals) >= 3  # step 0, every 500 steps, the final one
    episodes = pd.read_csv(folder / "train_episodes.csv")
    # each episode's cost counts tilted steps: an integer between 0 and its length; they end within the budget
    assert ((episodes["cost"] >= 0) & (episodes["cost"] <= episodes["length"])).all()
    assert np.allclose(episodes["cost"], episodes["cost"].round())
    assert episodes["length"].sum() <= steps and episodes["timesteps"].is_monotonic_increasing
    tail = episodes.tail(20)
    assert result["train_last"]["mean_cost"] == pytest.approx(tail["cost"].mean())
    assert result["train_last"]["step_violation_rate"] == pytest.approx(tail["cost"].sum() / tail["length"].sum())


def test_pcpo_at_the_reference_quantile_takes_the_grpcpo_cells_limit(results):
    root, _, _ = results
    grpcpo = json.loads((root / train_cell(ENV, "grpcpo", 0) / "result.json").read_text())
    pcpo = json.loads((root / train_cell(ENV, "pcpo_source_quantile", 0) / "result.json").read_text())
    quantile = grpcpo["grpcpo"]["reference_quantile_at_delta_target"]
    costs = grpcpo["grpcpo"]["reference_costs"]
    # the reference distribution: 200 resampled rollouts of the 3 Phase-1 episodes, measured as Phase 2 measures
    assert grpcpo["grpcpo"]["reference_estimator"] == "rollout" and len(grpcpo["grpcpo"]["reference_lengths"]) == 3
    assert len(costs) == 200 and min(costs) - 1e-6 <= quantile <= max(costs) + 1e-6
    assert pcpo["cost_limit"] == pytest.approx(quantile)
    # the result records what the constructor got: the override and the limit
    assert pcpo["hyperparams"]["cost_limit"] == pytest.approx(quantile) and pcpo["hyperparams"]["n_steps"] == 256


def test_an_arms_result_records_its_own_switch(results):
    from sb3_grcpo.experiments.models import build_model

    root, _, _ = results
    experiment = Experiment(str(root), overrides=parse_overrides(["n_steps=256"]))
    model, info = build_model(experiment, ENV, "grpcpo_chain", 0)
    assert model.constraint.linearization == "chain" and info["hyperparams"]["risk_linearization"] == "chain"
    model.get_env().close()


def test_report_tables_match_their_csv(results):
    _, out, _ = results
    cells = pd.read_csv(out / "cells.csv")
    table = pd.read_csv(out / "compare_table.csv")
    markdown = (out / "compare_table.md").read_text().splitlines()

    def split(line: str) -> list[str]:
        return [value.strip() for value in line.strip().strip("|").split("|")]

    lines = [line for line in markdown if line.startswith("| HopperLongLeg")]
    header = split(markdown[0])
    assert len(lines) == len(table) == 5  # ppo, pcpo, pcpo_rate, grpcpo, grpcpo_rate
    assert table["method"].tolist() == ["ppo", "pcpo", "pcpo_rate", "grpcpo", "grpcpo_rate"]
    for line, (_, row) in zip(lines, table.iterrows(), strict=True):
        values = dict(zip(header, split(line), strict=True))
        assert values["method"] == row["method"]
        # the CSV holds the seed statistics of cells.csv, the markdown formats exactly those numbers
        cell = cells[(cells["env"] == row["env"]) & (cells["method"] == row["method"])]
        assert row["eval_cost_mean"] == pytest.approx(cell["eval_cost"].mean())
        assert values["eval cost"] == format_mean_std(row["eval_cost_mean"], row["eval_cost_std"], int(row["n_seeds"]), 2)
        assert values["train step violation rate"] == format_mean_std(
            row["train_step_violation_rate_mean"], row["train_step_violation_rate_std"], 1, 3
        )
        assert values["eval reward"] == f"{row['eval_reward_mean']:.1f}"
        if row["method"] == "grpcpo_rate":  # a per-step limit is legible (it was rounded to one decimal: "0.2")
            assert values["final d_t"] == f"{row['cost_limit_final']:.3f}" and float(values["final d_t"]) < 1
            assert 0.1 <= float(values["final delta_t"]) <= 0.9
    result = json.loads(
        (
            Path(cells.loc[cells["method"] == "ppo", "cell"].map(lambda c: str(out.parent / c)).iloc[0]) / "result.json"
        ).read_text()
    )
    assert cells.loc[cells["method"] == "ppo", "eval_reward"].iloc[0] == pytest.approx(result["final_eval"]["mean_reward"])
    report = (out / "report.md").read_text()
    assert "80.52" in report and "999.56" in report  # the paper's Table I beside ours
    assert format_mean_std(2.0, 0.5, 3, 2) == "2.00 ± 0.50" and format_mean_std(2.0, 0.0, 1, 1) == "2.0"


def test_rerun_skips_finished_cells(results, capsys):
    root, out, args = results
    stamp = (root / train_cell(ENV, "grpcpo", 0) / "result.json").stat().st_mtime_ns
    start = time.perf_counter()
    for command in (["source", "--budget", str(BUDGET)], ["zero-shot"], ["compare", "--budget", str(BUDGET)]):
        assert run_cli(*command, *args) == 0
    assert run_cli("ablate", "--budget", str(BUDGET), "--arms", "grpcpo_random_init", "pcpo_source_quantile", *args) == 0
    assert time.perf_counter() - start < 30.0
    printed = capsys.readouterr().out
    assert "0 to run" in printed and "1 to run" not in printed
    assert (root / train_cell(ENV, "grpcpo", 0) / "result.json").stat().st_mtime_ns == stamp


def test_the_robustness_stage_runs_trpo_beside_the_pcpo_cells_it_shares(results, tmp_path):
    root, _, args = results
    assert run_cli("robust", "--budget", str(BUDGET), *args) == 0  # pcpo and pcpo_rate are the comparison's cells
    trpo = json.loads((root / train_cell(ENV, "trpo", 0) / "result.json").read_text())
    assert trpo["algo"] == "trpo" and "cost_measure" not in trpo and "cost_limit" not in trpo["hyperparams"]
    assert trpo["hyperparams"]["n_steps"] == 256 and trpo["hyperparams"]["target_kl"] == 0.01  # pcpo.yml's settings
    assert trpo["final_eval"]["mean_cost"] >= 0  # the cost is measured though TRPO ignores it
    stochastic = trpo["final_eval_stochastic"]  # the policy the constraint is on, beside the deterministic one
    assert len(stochastic["episode_costs"]) == len(trpo["final_eval"]["episode_costs"]) == 2
    out = tmp_path / "report"
    assert run_cli("report", "--out", str(out), *args) == 0
    table = pd.read_csv(out / "robustness_table.csv")
    assert list(table["method"]) == ["trpo", "pcpo", "pcpo_rate_in_sample", "pcpo_rate"] and set(table["n_seeds"]) == {1}
    cells = pd.read_csv(out / "cells.csv").set_index("cell")
    for row in table.itertuples():
        assert row.reward_median == pytest.approx(cells.loc[train_cell(ENV, row.method, 0).id, "eval_reward"])
        assert row.collapsed == 0  # one seed is its own median
    assert table.loc[table["method"] == "trpo", "stochastic_cost_rate_mean"].iloc[0] == pytest.approx(
        stochastic["mean_cost_rate"]
    )
    diagnosis = pd.read_csv(out / "robustness_diagnosis.csv")
    assert set(diagnosis["method"]) == {"trpo", "pcpo", "pcpo_rate_in_sample", "pcpo_rate"}
    assert "rollout/ep_rew_mean last" in diagnosis
    assert "## Robustness across seeds" in (out / "report.md").read_text() and (out / "robustness_curves.png").is_file()
    limits = pd.read_csv(out / "limit_table.csv").set_index(["method", "seed"])  # every constrained cell, own limit
    rate = limits.loc[("pcpo_rate", 0)]
    assert rate["measure"] == "rate" and rate["final_limit"] == pytest.approx(0.025)
    assert rate["within_limit"] == (rate["stochastic_cost"] <= rate["final_limit"] + rate["standard_error"])
    # the rate is judged as it is constrained: pooled over the episodes (their costs over their steps)
    final = json.loads((root / train_cell(ENV, "pcpo_rate", 0) / "result.json").read_text())
    episodes = final["final_eval_stochastic"]
    assert rate["stochastic_cost"] == pytest.approx(sum(episodes["episode_costs"]) / sum(episodes["episode_lengths"]))
    assert rate["mean_episode_rate"] == pytest.approx(episodes["mean_cost_rate"])
    assert limits.loc[("pcpo", 0), "measure"] == "episode" and limits.loc[("pcpo", 0), "final_limit"] == 25.0
    assert "trpo" not in limits.index.get_level_values("method")


def test_the_pipeline_ends_with_the_summary_then_where_the_full_table_is(results, capsys):
    _, out, args = results
    assert run_cli("pipeline", "--budget", str(BUDGET), "--source-budget", str(BUDGET), "--out", str(out), *args) == 0
    printed = capsys.readouterr().out.splitlines()
    summary = printed[printed.index("Comparison: final deterministic evaluation, mean over seeds") :]
    assert summary[-2:] == [f"Report: {out / 'report.md'}", f"Full table: {out / 'compare_table.md'}"]
    assert max(len(line) for line in summary[:-2]) <= 100
    assert not any(line.startswith("|") for line in printed)  # the 18-column table stays in its file
    claim = "GRPCPO above PPO and PCPO on reward at a cost within its limit: holds for "
    assert sum(line.startswith(claim) and line.endswith(" of 2 GRPCPO rows:") for line in summary) == 1
    assert [line.split(":")[0] for line in summary if line.startswith("  ")] == [f"  {ENV} grpcpo", f"  {ENV} grpcpo_rate"]


@pytest.mark.parametrize(
    "argv, message",
    [
        (["compare", "--robots", "Robot"], "Unknown robot 'Robot'"),
        (["compare", "--variants", "Tilted"], "Unknown variant 'Tilted'"),
        (["compare", "--methods", "sac"], "Unknown method 'sac'"),
        (["ablate", "--arms", "no_such_arm"], "Unknown ablation arm"),
        (["measure", "--arms", "grpcpo_no_risk_net"], "Unknown cost-measure arm"),
        (["compare", "--budget", "500", "--override", "n_steps=256"], "--budget 500 is too small"),
        (["source", "--budget", "1500"], "n_steps * n_envs = 2048"),
        (["compare", "--budget", "1000", "--override", "n_steps=256"], "sb3-grcpo source"),
        (["source", "--override", "no_such_key=1"], "no algorithm"),
    ],
)
def test_bad_input_is_refused_before_training(tmp_path, capsys, argv, message):
    assert run_cli(*argv, "--results-dir", str(tmp_path)) == 2
    assert message in capsys.readouterr().err
    assert not list(tmp_path.glob("*/*/*/seed*/result.json"))


def test_incompatible_results_folder_is_refused(results, capsys):
    root, _, args = results
    assert run_cli("compare", "--budget", str(2 * BUDGET), *args) == 2
    assert "trained with --budget 1000" in capsys.readouterr().err
    changed = [a if a != "500" else "700" for a in args]  # another --eval-freq
    assert run_cli("zero-shot", *changed) == 2
    assert "incompatible run" in capsys.readouterr().err


def test_a_folder_with_cells_but_no_manifest_is_refused(tmp_path, capsys):
    foreign = tmp_path / "source/HopperTilt-v4/ppo/seed0"
    foreign.mkdir(parents=True)
    (foreign / "result.json").write_text("{}")
    assert run_cli("source", "--budget", "4096", "--results-dir", str(tmp_path)) == 2
    assert "no manifest.json" in capsys.readouterr().err


def test_hyperparameters_come_from_the_zoo_files():
    settings = method_settings("ppo", ENV, parse_overrides(["ppo:batch_size=32"]))
    assert settings.kwargs["policy_kwargs"] == {"net_arch": {"pi": [256, 256], "vf": [256, 256]}}
    assert settings.kwargs["gae_lambda"] == 0.97 and settings.kwargs["batch_size"] == 32
    assert settings.normalize == {} and "n_timesteps" not in settings.kwargs and "monitor_kwargs" not in settings.kwargs
    grpcpo = method_settings("grpcpo", ENV)
    assert grpcpo.kwargs["delta_target"] == 0.5 and "source" not in grpcpo.kwargs
    import torch.nn as nn

    assert safe_eval_kwargs("dict(activation_fn=nn.ReLU, log_std_init=-2)") == {"activation_fn": nn.ReLU, "log_std_init": -2}
    with pytest.raises(ValueError, match="only literals"):
        safe_eval_kwargs("__import__('os').system('true')")


class _Cells:
    """Cells for the grid engine alone: running one writes a marker (logged with the thread that ran it)."""

    def __init__(self, root: Path, sleep: float = 0.0, fail: str | None = None) -> None:
        self.root, self.sleep, self.fail, self.log = root, sleep, fail, []

    def finished(self, cell: str) -> bool:
        return (self.root / f"{cell}.done").is_file()

    def run(self, cell: str) -> None:
        # the same claim as run_cell: a cell another live worker holds is waited for, not run twice
        with claim_cell(self.root / cell, lambda: self.finished(cell), poll_seconds=0.05) as mine:
            if not mine:
                return
            self.log.append((cell, threading.get_ident()))
            time.sleep(self.sleep)
            if cell == self.fail:
                raise RuntimeError("boom")
            (self.root / f"{cell}.done").write_text("ok")


def _worker(cells: _Cells, cell_ids: list[str]) -> None:
    run_worker("test", cell_ids, str(cells.root / "optuna.journal"), cells.run, cells.finished)


def test_grid_workers_share_the_cells(tmp_path):
    cells, ids = _Cells(tmp_path, sleep=0.3), [f"c{i}" for i in range(6)]
    threads = [threading.Thread(target=_worker, args=(cells, ids)) for _ in range(2)]
    for thread in threads:
        thread.start()
    for thread in threads:
        thread.join(timeout=120)
    ran = [cell for cell, _ in cells.log]
    assert sorted(ran) == ids  # every cell exactly once
    assert len({worker for _, worker in cells.log}) == 2  # and both workers took cells


#: A grid worker that takes a trial and the lock of its cell, says which cell, and waits to be killed.
KILLED_WORKER = """
import sys, time
from pathlib import Path
import optuna
from sb3_grcpo.experiments.run import claim_cell
from sb3_grcpo.experiments.grid import study_name
from sb3_grcpo.optuna_storage import make_storage
root, ids = Path(sys.argv[1]), sys.argv[2].split(",")
sampler = optuna.samplers.GridSampler({"cell": ids}, seed=0)
storage = make_storage(str(root / "optuna.journal"))
study = optuna.create_study(study_name=study_name("test", ids), storage=storage, sampler=sampler, load_if_exists=True)
trial = study.ask()
cell = trial.suggest_categorical("cell", ids)
with claim_cell(root / cell, lambda: False):
    print(cell, flush=True)
    time.sleep(600)
"""


def test_grid_resumes_a_killed_worker_and_a_failed_cell(tmp_path):
    import optuna
    from optuna.trial import TrialState

    ids = ["c0", "c1", "c2"]
    # a worker killed mid-cell leaves its trial RUNNING and its cell's lock file behind
    worker = subprocess.Popen(
        [sys.executable, "-c", KILLED_WORKER, str(tmp_path), ",".join(ids)], stdout=subprocess.PIPE, text=True
    )
    try:
        killed = worker.stdout.readline().strip()
        assert killed in ids
        with pytest.raises(Timeout):  # held while the worker lives
            FileLock(tmp_path / killed / LOCK_FILE).acquire(timeout=0.1)
    finally:
        worker.send_signal(signal.SIGKILL)
        worker.wait()
    assert (tmp_path / killed / LOCK_FILE).is_file()
    cells = _Cells(tmp_path)
    _worker(cells, ids)
    assert sorted(cell for cell, _ in cells.log) == ids and all(cells.finished(c) for c in ids)  # the killed cell too
    study = optuna.load_study(study_name=study_name("test", ids), storage=make_storage(str(tmp_path / "optuna.journal")))
    assert [t.params["cell"] for t in study.get_trials(states=(TrialState.RUNNING,))] == [killed]  # the dead one
    # a cell that raised fails its worker; the next invocation runs it again (and only it)
    failed_root = tmp_path / "failed"
    failed_root.mkdir()
    with pytest.raises(RuntimeError, match="boom"):
        _worker(_Cells(failed_root, fail="c0"), ids)
    again = _Cells(failed_root)
    _worker(again, ids)
    assert all(again.finished(c) for c in ids) and "c0" in [cell for cell, _ in again.log]
    assert len(again.log) == len(set(again.log))


def test_a_claimed_cell_is_waited_for_not_run_twice(tmp_path):
    folder, done = tmp_path / "cell", tmp_path / "cell.done"
    claims_seen: list[bool] = []

    def first() -> None:
        with claim_cell(folder, done.is_file, poll_seconds=0.05) as mine:
            claims_seen.append(mine)
            time.sleep(0.5)
            done.write_text("ok")

    holder = threading.Thread(target=first)
    holder.start()
    while not claims_seen:
        time.sleep(0.01)
    start = time.perf_counter()
    with claim_cell(folder, done.is_file, poll_seconds=0.05) as mine:
        assert not mine and done.is_file()  # waited for the holder, then found the cell finished
    assert time.perf_counter() - start >= 0.3
    holder.join()
    with claim_cell(folder, done.is_file) as mine:
        assert not mine  # a finished cell is not claimed at all
    assert claims_seen == [True]


def test_a_cell_id_is_its_folder():
    cell = Cell.parse("train/HopperLongLeg-v4/pcpo_source_quantile/seed12")
    assert cell == train_cell("HopperLongLeg-v4", "pcpo_source_quantile", 12) == Cell.of(cell)
    assert (cell.kind, cell.env, cell.method, cell.seed) == ("train", "HopperLongLeg-v4", "pcpo_source_quantile", 12)
    assert str(cell) == cell.id == "train/HopperLongLeg-v4/pcpo_source_quantile/seed12"
    assert Path("runs") / cell == Path("runs/train/HopperLongLeg-v4/pcpo_source_quantile/seed12")
    assert source_cell("Walker2d", 0).id == "source/Walker2dTilt-v4/ppo/seed0"
    for bad in ("train/HopperLongLeg-v4/ppo", "train/HopperLongLeg-v4/ppo/0", "train/HopperLongLeg-v4/ppo/seedx"):
        with pytest.raises(ValueError, match="Malformed cell id"):
            Cell.parse(bad)
    with pytest.raises(ValueError, match="Unknown cell kind 'eval'"):
        Cell.parse("eval/HopperLongLeg-v4/ppo/seed0")


def test_ablation_rows_rest_on_the_seeds_the_arms_finished():
    rows = [("grpcpo", 0), ("grpcpo", 1), ("grpcpo_no_risk_net", 0), ("ppo", 0)]
    cells = pd.DataFrame([{"kind": "train", "env": ENV, "method": m, "seed": s} for m, s in rows])
    kept = ablation_cells(cells)
    assert sorted(zip(kept["method"], kept["seed"], strict=True)) == [("grpcpo", 0), ("grpcpo_no_risk_net", 0)]


def test_plotting_leaves_the_matplotlib_backend_alone(tmp_path):
    script = f"""
import matplotlib, pandas as pd
from pathlib import Path
from sb3_grcpo.experiments.report.figures import REWARD_PANELS, plot_grid
evals = pd.DataFrame({{"env": "E", "method": "ppo", "seed": 0, "timesteps": [0, 10], "mean_reward": [1.0, 2.0]}})
trains = pd.DataFrame({{"env": "E", "method": "ppo", "seed": 0, "timesteps": [5, 10], "reward": [1.0, 3.0]}})
plot_grid(Path({str(tmp_path)!r}) / "f.png", ["E"], ["ppo"], REWARD_PANELS, evals, trains, 10, "t")
print(matplotlib.get_backend())
"""
    env = {**os.environ, "MPLBACKEND": "svg"}
    printed = subprocess.run([sys.executable, "-c", script], env=env, capture_output=True, text=True, check=True).stdout
    assert printed.split() == ["svg"] and (tmp_path / "f.png").read_bytes().startswith(b"\x89PNG")


# ------------------------------------------------------------------------------------------ cost measures
MEASURE_ARMS = ("grpcpo_rate", "pcpo_source_quantile_rate", "pcpo_rate")


@pytest.fixture(scope="module")
def measure_results(results):
    """The rate-measure arms of ``sb3-grcpo measure`` in the shared folder (its episode arms are the ablation's)."""
    root, out, args = results
    assert run_cli("measure", "--budget", str(BUDGET), "--arms", *MEASURE_ARMS, *args) == 0
    assert run_cli("report", "--out", str(out), *args) == 0
    return root, out


def _result(root: Path, method: str) -> dict:
    return json.loads((root / train_cell(ENV, method, 0) / "result.json").read_text())


def test_grpcpo_with_the_rate_measure_fits_its_reference_on_cost_rates(measure_results):
    root, _ = measure_results
    rate, episode = _result(root, "grpcpo_rate"), _result(root, "grpcpo")
    assert rate["cost_measure"] == rate["grpcpo"]["cost_measure"] == rate["hyperparams"]["cost_measure"] == "rate"
    assert episode["grpcpo"].get("cost_measure", "episode") == "episode"
    rates = np.asarray(rate["grpcpo"]["reference_costs"])
    lengths = np.asarray(rate["grpcpo"]["reference_lengths"])
    # a Tilt cost counts tilted steps: each reference value is one simulated rollout's (whole tilted steps) / its
    # 256 steps, made of the 3 Phase-1 episodes, spread uniformly over one count (a randomised percentile)
    assert len(rates) == 200 and len(lengths) == 3
    counts = rates * 256
    offsets = counts - np.round(counts)
    assert (counts >= -0.5).all() and (counts <= 256.5).all() and 0.2 < offsets.std() < 0.38
    quantile = rate["grpcpo"]["reference_quantile_at_delta_target"]
    assert rates.min() - 1e-6 <= quantile <= rates.max() + 1e-6


def test_pcpo_at_the_reference_rate_quantile_takes_the_rate_grpcpo_cells_limit(measure_results):
    root, _ = measure_results
    grpcpo, pcpo = _result(root, "grpcpo_rate"), _result(root, "pcpo_source_quantile_rate")
    quantile = grpcpo["grpcpo"]["reference_quantile_at_delta_target"]
    assert pcpo["cost_rate_limit"] == pytest.approx(quantile) and "cost_limit" not in pcpo
    assert pcpo["hyperparams"]["cost_rate_limit"] == pytest.approx(quantile)
    assert pcpo["hyperparams"]["cost_measure"] == pcpo["cost_measure"] == "rate"
    assert pcpo["cost_limit_from"] == train_cell(ENV, "grpcpo_rate", 0).id and "source" in pcpo
    scratch = _result(root, "pcpo_rate")
    assert scratch["cost_measure"] == scratch["hyperparams"]["cost_measure"] == "rate" and "source" not in scratch
    # pcpo.yml's episode budget of 25 over the 1000-step horizon
    assert scratch["hyperparams"]["cost_limit"] == 25.0 and scratch["cost_rate_limit"] == pytest.approx(0.025)


def test_cells_report_the_cost_rate_beside_the_episode_cost(measure_results):
    root, out = measure_results
    folder = root / train_cell(ENV, "pcpo_rate", 0)
    result = json.loads((folder / "result.json").read_text())
    final = result["final_eval"]
    costs, lengths = np.asarray(final["episode_costs"]), np.asarray(final["episode_lengths"])
    assert final["mean_cost_rate"] == pytest.approx(np.mean(costs / lengths))
    evals = pd.read_csv(folder / "eval.csv")
    assert evals["mean_cost_rate"].iloc[-1] == pytest.approx(final["mean_cost_rate"])
    tail = pd.read_csv(folder / "train_episodes.csv").tail(20)
    assert result["train_last"]["mean_cost_rate"] == pytest.approx(np.mean(tail["cost"] / tail["length"]))
    table = pd.read_csv(out / "cost_measure_table.csv")
    assert list(table["method"]) == ["grpcpo", "grpcpo_rate", "pcpo_source_quantile", "pcpo_source_quantile_rate", "pcpo_rate"]
    row = table[table["method"] == "pcpo_rate"].iloc[0]
    assert row["eval_cost_rate_mean"] == pytest.approx(final["mean_cost_rate"])
    markdown = (out / "cost_measure_table.md").read_text()
    assert "eval cost rate" in markdown and "train cost rate" in markdown and "final delta_t" in markdown
    assert "eval cost rate" in (out / "compare_table.md").read_text()


def test_a_source_quantile_arm_refuses_a_grpcpo_cell_of_the_other_measure(tmp_path):
    from sb3_grcpo.experiments.files import write_json
    from sb3_grcpo.experiments.models import source_quantile_limit

    experiment = Experiment(str(tmp_path))
    reference = tmp_path / train_cell(ENV, "grpcpo_rate", 0) / "result.json"
    write_json(reference, {"cost_measure": "episode", "grpcpo": {"reference_quantile_at_delta_target": 40.0}})
    with pytest.raises(ValueError, match="used cost_measure='episode'"):
        source_quantile_limit(experiment, ENV, "pcpo_source_quantile_rate", 0, "rate")
    write_json(reference, {"cost_measure": "rate", "grpcpo": {"reference_quantile_at_delta_target": 0.04}})
    assert source_quantile_limit(experiment, ENV, "pcpo_source_quantile_rate", 0, "rate") == ("cost_rate_limit", 0.04)
    with pytest.raises(FileNotFoundError, match="needs the finished GRPCPO cell"):
        source_quantile_limit(experiment, ENV, "pcpo_source_quantile", 0, "episode")


def test_a_yml_entry_can_choose_the_cost_measure(tmp_path):
    from sb3_grcpo import PCPO
    from sb3_grcpo.hyperparams import check_hyperparameter_names, hyperparams_file, load_settings, read_entries

    for algo in ("pcpo", "grpcpo"):
        entries = read_entries(hyperparams_file(algo))
        entry = {**entries[ENV], "cost_measure": "rate", "cost_rate_limit": 0.02}
        (tmp_path / f"{algo}.yml").write_text(yaml.safe_dump({ENV: entry}))
        settings = load_settings(algo, ENV, tmp_path)
        assert settings.kwargs["cost_measure"] == "rate" and settings.kwargs["cost_rate_limit"] == 0.02
    with pytest.raises(ValueError, match="did you mean `cost_measure`"):
        check_hyperparameter_names("grpcpo", {"cost_measur": "rate"}, "my.yml")
    settings = load_settings("pcpo", ENV, tmp_path)
    model = PCPO(settings.policy, ENV, **{**settings.kwargs, "n_steps": 64, "batch_size": 64})
    assert (model.cost_measure, model.cost_rate_limit, model.cost_horizon) == ("rate", 0.02, 1000)
    model.get_env().close()


# ------------------------------------------------------------------------------------------ a core-only install
def test_the_cli_names_the_experiments_extra_when_it_is_missing():
    # A core install has neither pandas nor optuna: block both, as a meta-path finder that finds nothing would.
    script = """
import sys
sys.modules["pandas"] = None
sys.modules["optuna"] = None
from sb3_grcpo.experiments import main
sys.exit(main(["--help"]))
"""
    repository = Path(__file__).parents[1]
    done = subprocess.run([sys.executable, "-c", script], cwd=repository, capture_output=True, text=True, timeout=120)
    assert done.returncode == 2, done.stderr
    assert 'pip install "sb3-grcpo[experiments]"' in done.stderr and "Traceback" not in done.stderr
    # with the extra, the same entry point is the CLI
    shown = subprocess.run(
        [sys.executable, "-m", "sb3_grcpo.experiments", "--help"], cwd=repository, capture_output=True, text=True, timeout=120
    )
    assert shown.returncode == 0 and "measure" in shown.stdout


def test_the_risk_map_plot_needs_matplotlib_when_the_callback_is_built(monkeypatch, tmp_path):
    from sb3_grcpo.grpcpo.phase1 import ReferenceCostCallback

    ReferenceCostCallback(plot_path=tmp_path / "risk.png")  # matplotlib is installed here
    monkeypatch.setitem(sys.modules, "matplotlib", None)
    with pytest.raises(ImportError, match="pip install matplotlib"):
        ReferenceCostCallback(plot_path=tmp_path / "risk.png")
    ReferenceCostCallback(plot_path=None)  # without a plot, matplotlib is not needed


def test_a_source_quantile_below_zero_becomes_a_limit_of_zero(tmp_path):
    """A source that (nearly) never tilts on the new body has sigma_ref floored, and its quantile at delta_target can
    land a hair below zero (seen: -8.7e-6 per step on HopperShortLeg); PCPO refuses a negative limit, and no cost is
    below zero, so the arm's limit is zero."""
    from sb3_grcpo import PCPO
    from sb3_grcpo.experiments.files import write_json
    from sb3_grcpo.experiments.models import source_quantile_limit

    experiment = Experiment(str(tmp_path))
    reference = tmp_path / train_cell(ENV, "grpcpo_rate", 0) / "result.json"
    write_json(reference, {"cost_measure": "rate", "grpcpo": {"reference_quantile_at_delta_target": -8.7e-6}})
    key, limit = source_quantile_limit(experiment, ENV, "pcpo_source_quantile_rate", 0, "rate")
    assert (key, limit) == ("cost_rate_limit", 0.0)
    with pytest.raises(ValueError, match="cost_rate_limit must be a finite cost per step >= 0"):
        PCPO("MlpPolicy", ENV, cost_measure="rate", cost_rate_limit=-8.7e-6)


def test_a_folder_made_by_another_version_is_not_resumed_and_the_manifest_names_its_commit(tmp_path, monkeypatch):
    """The manifest records the package version (compared: another version's algorithms may train other cells) and
    the commit of the checkout that made the folder (recorded, not compared)."""
    from sb3_grcpo.experiments import manifest as manifest_module
    from sb3_grcpo.experiments.manifest import MANIFEST_FILE, check_manifest, compatibility_settings

    new = Experiment(str(tmp_path / "new"), budget=BUDGET)
    written = check_manifest(new, "train")
    commit = subprocess.run(["git", "rev-parse", "HEAD"], capture_output=True, text=True, cwd=Path(__file__).parent)
    if commit.returncode == 0:  # a test run from a checkout
        assert written["commit"].removesuffix("+dirty") == commit.stdout.strip()
    monkeypatch.setattr(manifest_module, "package_commit", lambda: "another-commit")
    check_manifest(new, "train")  # the commit is not compared
    old = Experiment(str(tmp_path / "old"), budget=BUDGET)
    old.root.mkdir()
    settings = {**compatibility_settings(old), "version": "0.0.1", "budgets": {"train": BUDGET}}
    (old.root / MANIFEST_FILE).write_text(json.dumps(settings))
    with pytest.raises(ValueError, match=r"version: folder has '0\.0\.1'"):
        check_manifest(old, "train", write=False)


def test_adopt_starts_a_folder_of_this_version_from_another_folders_sources(results, tmp_path, capsys):
    """The sources and zero-shot cells come along (not retrained), the training cells do not; the manifest keeps the
    old settings with this version, so a study runs there even when the old folder is another version's (and the
    source stage finds its cells finished). A folder that holds a run is not adopted into."""
    import shutil

    shared, _, args = results
    root = tmp_path / "old"
    shutil.copytree(shared, root, ignore=shutil.ignore_patterns(LOCK_FILE))
    old_manifest = json.loads((root / "manifest.json").read_text())
    (root / "manifest.json").write_text(json.dumps({**old_manifest, "version": "0.0.1"}))  # another version's
    new = tmp_path / "new"
    assert run_cli("adopt", "--from", str(root), "--results-dir", str(new)) == 0
    old_sources = sorted(p.relative_to(root) for p in (root / "source").rglob("*") if p.is_file())
    assert old_sources and sorted(p.relative_to(new) for p in (new / "source").rglob("*") if p.is_file()) == old_sources
    assert (new / "zero-shot").is_dir() and not (new / "train").exists()
    manifest = json.loads((new / "manifest.json").read_text())
    assert manifest["version"] == __version__ and "commit" in manifest
    assert manifest["budgets"] == {"source": old_manifest["budgets"]["source"]}
    assert manifest["overrides"] == old_manifest["overrides"]
    moved = [a if a != str(shared) else str(new) for a in args]
    assert run_cli("source", "--budget", str(BUDGET), *moved) == 0
    assert "1 finished (skipped), 0 to run" in capsys.readouterr().out
    assert run_cli("adopt", "--from", str(root), "--results-dir", str(new)) == 2
    assert "already holds a run" in capsys.readouterr().err
    assert run_cli("adopt", "--from", str(tmp_path / "nothing"), "--results-dir", str(tmp_path / "other")) == 2
    assert "no source cells" in capsys.readouterr().err
    # a constrained algorithm's override is the new folder's own; PPO's must be the sources'
    ppo = [a for key, value in old_manifest["overrides"].get("ppo", {}).items() for a in ("--override", f"ppo:{key}={value}")]
    tuned = tmp_path / "tuned"
    assert run_cli("adopt", "--from", str(root), "--results-dir", str(tuned), *ppo, "--override", "pcpo:target_kl=0.02") == 0
    manifest = json.loads((tuned / "manifest.json").read_text())
    assert manifest["overrides"] == {**old_manifest["overrides"], "pcpo": {"target_kl": "0.02"}}
    other = tmp_path / "other_ppo"
    assert run_cli("adopt", "--from", str(root), "--results-dir", str(other), "--override", "ppo:n_epochs=3") == 2
    assert "trained with PPO's overrides" in capsys.readouterr().err


def test_a_study_snapshot_keeps_every_finished_cells_small_files_and_reports_from_them(results, tmp_path, capsys):
    """``sb3-grcpo study NAME --part snapshot`` on a tiny results folder: every finished cell's result.json and
    compressed CSV files, the source's policy without its optimizer state and its statistics, no training model, no
    unfinished cell; then the study's report and its constraint activity from the snapshot; a second snapshot writes
    the same bytes."""
    import io
    import shutil
    import zipfile

    import torch

    from sb3_grcpo.experiments.files import CELL_CSV_FILES, compact_json, compressed_bytes
    from sb3_grcpo.experiments.studies import snapshot_cells
    from sb3_grcpo.sources import OPTIMIZER_ENTRY

    shared, _, _ = results
    root, out = tmp_path / "runs", tmp_path / "out"
    shutil.copytree(shared, root, ignore=shutil.ignore_patterns(LOCK_FILE, "report"))
    unfinished = root / "train" / ENV / "ppo" / "seed7"  # a cell a worker still runs: no result.json yet
    unfinished.mkdir(parents=True)
    (unfinished / "eval.csv").write_text("timesteps\n500\n")
    argv = ["study", "robustness_cross_fit", "--part", "snapshot", "--results-dir", str(root), "--out", str(out)]
    assert run_cli(*argv) == 0
    assert "[robustness_cross_fit] snapshot:" in capsys.readouterr().out
    cells = out / "cells"
    assert (cells / "manifest.json").read_bytes() == (root / "manifest.json").read_bytes()
    finished = sorted(p.parent.relative_to(root) for p in root.glob("*/*/*/seed*/result.json"))
    assert {p.parts[0] for p in finished} == {"source", "zero-shot", "train"}
    assert sorted(p.parent.relative_to(cells) for p in cells.glob("*/*/*/seed*/result.json")) == finished
    for cell in finished:
        assert (cells / cell / "result.json").read_bytes() == compact_json((root / cell / "result.json").read_bytes())
        for name in CELL_CSV_FILES:
            if (root / cell / name).is_file():
                assert (cells / cell / f"{name}.xz").read_bytes() == compressed_bytes((root / cell / name).read_bytes())
        assert not list((cells / cell).glob("*.csv"))
        if cell.parts[0] != "source":
            assert not (cells / cell / "model.zip").exists() and not (cells / cell / "vecnormalize.pkl").exists()
    source = Path("source/HopperTilt-v4/ppo/seed0")
    assert (cells / source / "vecnormalize.pkl").read_bytes() == (root / source / "vecnormalize.pkl").read_bytes()
    with zipfile.ZipFile(cells / source / "model.zip") as archive:
        state = torch.load(io.BytesIO(archive.read(OPTIMIZER_ENTRY)), weights_only=True)
    assert state["state"] == {} and state["param_groups"]
    assert not (cells / "train" / ENV / "ppo" / "seed7").exists()
    assert (out / "report" / "report.md").is_file() and (out / "activity" / "summary.md").is_file()
    before = {p: p.read_bytes() for p in cells.rglob("*") if p.is_file()}
    snapshot_cells(root, cells)
    assert {p: p.read_bytes() for p in cells.rglob("*") if p.is_file()} == before
