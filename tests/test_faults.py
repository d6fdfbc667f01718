"""Faults a run survives: a grid worker and a tuning worker killed (SIGKILL) in the middle of a cell / trial,
on a journal file and on PostgreSQL (tests/storages.py); truncated cell files; a journal file cut mid-record."""

from __future__ import annotations

import argparse
import os
import signal
import subprocess
import sys
import time
from pathlib import Path
from typing import Any

import optuna
import pytest
import storages
from filelock import FileLock
from optuna.trial import TrialState
from test_postgres import comparable_results, runs_per_cell
from zoo_runs import STUDY, TIMEOUT, create_tuning_study, tuning_trials, tuning_worker, zoo_env, zoo_source

from sb3_grcpo.experiments.cells import LOCK_FILE, RESULT_FILE
from sb3_grcpo.experiments.cli import main
from sb3_grcpo.experiments.grid import run_worker
from sb3_grcpo.optuna_storage import GRACE_INTERVALS, make_storage
from zoo_plugin import registration
from zoo_plugin.errors import ZooConfigError

postgres_url = storages.postgres_url
storage_kind = storages.storage_kind
REPO = Path(__file__).resolve().parents[1]
HEARTBEAT = 1  # seconds: a dead worker's trial is stale after GRACE_INTERVALS of them
SOURCE = [
    "source", "--budget", "1000", "--robots", "Hopper", "--seeds", "0", "1", "--override", "n_steps=256",
    "--eval-freq", "500", "--eval-episodes", "1", "--final-eval-episodes", "2", "--workers", "1",
]  # fmt: skip
CELLS = ["source/HopperTilt-v4/ppo/seed0", "source/HopperTilt-v4/ppo/seed1"]


@pytest.fixture
def storage_spec(request, storage_kind, tmp_path) -> str:
    return str(tmp_path / "optuna.journal") if storage_kind == "journal" else request.getfixturevalue("postgres_url")


def all_trials(storage: str) -> list[optuna.trial.FrozenTrial]:
    shared = make_storage(storage)
    return [
        t for name in optuna.get_all_study_names(shared) for t in optuna.load_study(study_name=name, storage=shared).trials
    ]


def test_a_grid_worker_killed_mid_cell_is_resumed_by_a_rerun(storage_spec, tmp_path):
    root = tmp_path / "results"
    command = [sys.executable, "-m", "sb3_grcpo.experiments", *SOURCE, "--results-dir", str(root), "--storage", storage_spec]
    env = {**os.environ, "PYTHONWARNINGS": "ignore", "SB3_GRCPO_HEARTBEAT_SECONDS": str(HEARTBEAT)}
    worker = subprocess.Popen(command, cwd=REPO, env=env, stdout=subprocess.PIPE, stderr=subprocess.DEVNULL, text=True)
    started = []
    try:
        for line in worker.stdout:  # kill it as soon as it runs its second cell
            started += list(runs_per_cell(line))
            if len(started) == 2:
                break
    finally:
        worker.send_signal(signal.SIGKILL)
        worker.wait()
    first, killed = started
    assert (root / first / RESULT_FILE).is_file() and not (root / killed / RESULT_FILE).exists()  # killed mid-cell
    kept = (root / first / RESULT_FILE).stat()
    assert [t.state for t in all_trials(storage_spec)] == [TrialState.COMPLETE, TrialState.RUNNING]
    FileLock(root / killed / LOCK_FILE).acquire(timeout=0.1)  # no lock stays stuck (released by the OS)

    time.sleep(GRACE_INTERVALS * HEARTBEAT + 0.5)  # the dead worker's heartbeat goes stale
    rerun = subprocess.run(command, cwd=REPO, env=env, capture_output=True, text=True, timeout=TIMEOUT)
    assert rerun.returncode == 0, rerun.stderr[-3000:]
    assert runs_per_cell(rerun.stdout) == {killed: 1}  # the killed cell trained again, once; the finished one kept
    assert (root / first / RESULT_FILE).stat().st_mtime_ns == kept.st_mtime_ns
    assert set(comparable_results(root)) == set(CELLS)
    states = [t.state for t in all_trials(storage_spec)]
    assert TrialState.RUNNING not in states and states.count(TrialState.FAIL) == 1  # the stale trial was failed


def _alive(pid: int) -> bool:
    try:
        return Path(f"/proc/{pid}/stat").read_text().split(") ")[1][0] != "Z"  # a zombie has ended
    except (FileNotFoundError, IndexError):
        return False


def test_a_stage_stopped_with_sigterm_stops_its_workers(tmp_path):
    # Two workers on two long cells; `kill PID` of the stage (SIGTERM to it alone, not to its group) must not leave
    # them training (they used to go on taking cells until the study was done).
    command = [
        sys.executable, "-m", "sb3_grcpo.experiments", *SOURCE, "--results-dir", str(tmp_path / "results"),
        "--budget", "200000", "--workers", "2",
    ]  # fmt: skip
    env = {**os.environ, "PYTHONWARNINGS": "ignore"}
    stage = subprocess.Popen(command, cwd=REPO, env=env, stdout=subprocess.PIPE, stderr=subprocess.DEVNULL, text=True)
    workers = []
    try:
        for line in stage.stdout:  # each worker prints "[cell] running in host:pid" when it starts its cell
            if " running in " in line:
                workers.append(int(line.rsplit(":", 1)[1]))
            if len(workers) == 2:
                break
        assert len(workers) == 2 and all(_alive(pid) for pid in workers)
        stage.send_signal(signal.SIGTERM)
        assert stage.wait(timeout=60) == 128 + signal.SIGTERM
    finally:
        stage.kill()
        stage.wait()
    deadline = time.time() + 30
    while any(_alive(pid) for pid in workers) and time.time() < deadline:
        time.sleep(0.2)
    assert not any(_alive(pid) for pid in workers), "a worker outlived its stopped stage"
    assert not list((tmp_path / "results").glob("source/*/*/seed*/result.json"))  # stopped mid-cell, nothing finished


def tuning_storage_spec(storage_kind: str, request: pytest.FixtureRequest, tmp_path: Path) -> str:
    """The zoo's ``--storage``: a ``.log`` journal file (the ending the zoo reads as one) or a PostgreSQL URL."""
    return str(tmp_path / "trials.log") if storage_kind == "journal" else request.getfixturevalue("postgres_url")


def test_a_tuning_worker_killed_mid_trial_is_failed_and_a_rerun_completes_the_study(storage_kind, request, tmp_path):
    storage = tuning_storage_spec(storage_kind, request, tmp_path)
    env = {**zoo_env(tmp_path), "SB3_GRCPO_HEARTBEAT_SECONDS": str(HEARTBEAT)}
    zoo_source(tmp_path, env)
    if storage_kind == "postgres":
        create_tuning_study(storage)
    total = ("--max-total-trials", "2")  # the zoo counts RUNNING trials: a stale one would end the study short
    worker = subprocess.Popen(tuning_worker(storage, 1, *total), cwd=tmp_path, env=env, stdout=subprocess.DEVNULL)
    deadline = time.time() + TIMEOUT
    try:
        while time.time() < deadline:  # kill it in the middle of its second trial
            try:
                states = [t.state for t in tuning_trials(storage)]
            except KeyError:  # the study is not there yet
                states = []
            if states == [TrialState.COMPLETE, TrialState.RUNNING]:
                break
            assert worker.poll() is None, "the tuning worker ended before it could be killed"
            time.sleep(0.2)
    finally:
        worker.send_signal(signal.SIGKILL)
        worker.wait()
    finished = tuning_trials(storage)[0]

    time.sleep(GRACE_INTERVALS * HEARTBEAT + 0.5)  # the dead worker's heartbeat goes stale
    rerun = subprocess.run(tuning_worker(storage, 2, *total), cwd=tmp_path, env=env, capture_output=True, text=True)
    assert rerun.returncode == 0, rerun.stderr[-3000:]
    assert "failed the stale trial(s) [1]" in rerun.stdout
    trials = tuning_trials(storage)
    assert trials[0].params == finished.params and trials[0].value == finished.value  # the finished trial kept
    assert [t.state for t in trials] == [TrialState.COMPLETE, TrialState.FAIL, TrialState.COMPLETE]


def zoo_manager(tmp_path: Path, storage: str, **kwargs) -> Any:
    """The zoo's ExperimentManager for ``-optimize`` on ``storage`` (with this package's patches); the tests give
    it an objective of their own, so no model is trained."""
    import rl_zoo3.exp_manager as exp_manager

    registration.register()
    assert hasattr(exp_manager.ExperimentManager.hyperparameters_optimization, "zoo_hyperparameters_optimization")
    settings = dict(optimize_hyperparameters=True, storage=storage, study_name=STUDY, sampler="random", pruner="none")
    settings.update(no_optim_plots=True, verbose=0, **kwargs)
    return exp_manager.ExperimentManager(argparse.Namespace(), "ppo", "CartPole-v1", str(tmp_path / "logs"), **settings)


def test_a_running_zoo_trial_keeps_its_heartbeat_while_a_new_worker_fails_stale_ones(
    storage_kind, request, tmp_path, monkeypatch
):
    storage = tuning_storage_spec(storage_kind, request, tmp_path)
    monkeypatch.setenv("SB3_GRCPO_HEARTBEAT_SECONDS", str(HEARTBEAT))
    manager = zoo_manager(tmp_path, storage, n_trials=1)
    seen = []

    def objective(trial: optuna.Trial) -> float:
        time.sleep(GRACE_INTERVALS * HEARTBEAT + 0.5)  # longer than a trial may go without a heartbeat
        registration.open_tuning_storage(storage, STUDY)  # a second worker starting now
        seen.append([t.state for t in tuning_trials(storage)])
        return 1.0

    manager.objective = objective
    manager.hyperparameters_optimization()
    assert seen == [[TrialState.RUNNING]]  # alive: not failed as a dead worker's
    assert [t.state for t in tuning_trials(storage)] == [TrialState.COMPLETE]
    assert manager.objective is objective  # the patch restored what it wrapped


def cut_last_record(journal: Path) -> None:
    """Cut the journal's last record in its middle (a worker killed while it wrote, a full disk)."""
    journal.write_bytes(journal.read_bytes()[:-20])


def damage_a_record_after_checking_the_repair(journal: Path) -> None:
    """Check that the cut record was removed (and kept beside the journal), then damage an earlier record."""
    assert journal.read_bytes().endswith(b"\n") and list(journal.parent.glob(f"{journal.name}.cut-*"))
    lines = journal.read_bytes().split(b"\n")
    journal.write_bytes(b"\n".join([*lines[:2], lines[2][:15], *lines[3:]]))


def test_a_cut_zoo_journal_is_repaired_before_the_zoo_opens_it(tmp_path, capsys):
    journal = tmp_path / "trials.log"

    def optimize(n_trials: int) -> None:
        manager = zoo_manager(tmp_path, str(journal), n_trials=n_trials)
        manager.objective = lambda trial: float(trial.number)
        manager.hyperparameters_optimization()

    optimize(2)
    cut_last_record(journal)  # the last record: trial 1's end
    capsys.readouterr()
    optimize(1)
    assert "ended in a cut record (" in capsys.readouterr().out
    trials = tuning_trials(str(journal))
    # trial 1's last update is lost (it stays RUNNING until stale); trial 0 is kept, and the study goes on
    assert [(t.state, t.value) for t in trials] == [
        (TrialState.COMPLETE, 0.0),
        (TrialState.RUNNING, None),
        (TrialState.COMPLETE, 2.0),
    ]
    damage_a_record_after_checking_the_repair(journal)
    with pytest.raises(ZooConfigError, match="trials.log is damaged .*Move it away"):
        optimize(1)


def test_truncated_cell_files_are_detected_and_the_cell_run_again(tmp_path, capsys):
    argv = [*SOURCE[:6], "0", *SOURCE[7:], "--results-dir", str(tmp_path)]  # one cell
    assert main(argv) == 0
    folder = tmp_path / CELLS[0]
    expected = comparable_results(tmp_path)
    capsys.readouterr()
    for name, problem in (("model.zip", "model.zip is not a complete zip archive"), (RESULT_FILE, "not complete JSON")):
        data = (folder / name).read_bytes()
        (folder / name).write_bytes(data[: len(data) // 2])
        assert main(argv) == 0
        printed = capsys.readouterr().out
        assert f"[{CELLS[0]}] {name if name == RESULT_FILE else ''}" in printed and problem in printed
        assert runs_per_cell(printed) == {CELLS[0]: 1} and comparable_results(tmp_path) == expected
    assert main(argv) == 0 and runs_per_cell(capsys.readouterr().out) == {}  # complete files: nothing to run


class MarkerCells:
    """Cells that write a marker file: the grid engine alone."""

    def __init__(self, root: Path) -> None:
        self.root, self.ran = root, []

    def finished(self, cell: str) -> bool:
        return (self.root / f"{cell}.done").is_file()

    def run(self, cell: str) -> None:
        self.ran.append(cell)
        (self.root / f"{cell}.done").write_text("ok")


def test_a_journal_cut_mid_record_is_repaired_or_refused_with_the_fix(tmp_path, capsys):
    journal, ids = tmp_path / "optuna.journal", ["c0", "c1", "c2"]
    cells = MarkerCells(tmp_path)
    run_worker("test", ids, str(journal), cells.run, cells.finished)
    cut_last_record(journal)
    again = MarkerCells(tmp_path)
    run_worker("test", ids, str(journal), again.run, again.finished)  # repaired, then usable again
    assert "ended in a cut record (" in capsys.readouterr().out and again.ran == []
    trials = all_trials(str(journal))
    # at most the last trial's last update is lost (its cell's marker is on disk); nothing else
    assert sorted(t.params["cell"] for t in trials) == ids and all(t.state == TrialState.COMPLETE for t in trials[:-1])
    damage_a_record_after_checking_the_repair(journal)
    with pytest.raises(ValueError, match="optuna.journal is damaged .*move the journal away"):
        run_worker("test", ids, str(journal), again.run, again.finished)
