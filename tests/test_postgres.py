"""Scale-out on a real PostgreSQL server: ``sb3-grcpo`` with two worker processes and the zoo's ``-optimize``
with two workers on one ``postgresql+psycopg://`` URL give what a journal-file run with the same seeds and cells
gives, every cell trained exactly once and every trial recorded (see tests/storages.py for the server)."""

from __future__ import annotations

import json
import os
import re
import subprocess
import sys
from collections import Counter
from pathlib import Path

import optuna
import storages
from optuna.trial import TrialState

from sb3_grcpo.experiments.grid import make_storage

postgres_url = storages.postgres_url
REPO = Path(__file__).resolve().parents[1]
TIMEOUT = 300
TINY = [
    "--robots", "Hopper", "--override", "n_steps=256",
    "--eval-freq", "500", "--eval-episodes", "1", "--final-eval-episodes", "2",
]  # fmt: skip
#: What differs between two runs of the same cell: wall-clock times and the results folder.
RUN_DEPENDENT = ("seconds", "train_seconds", "source")


def sb3_grcpo(*argv: str, env: dict[str, str] | None = None) -> subprocess.CompletedProcess:
    result = subprocess.run(
        [sys.executable, "-m", "sb3_grcpo.experiments", *argv],
        cwd=REPO,
        env={**os.environ, "PYTHONWARNINGS": "ignore", **(env or {})},
        capture_output=True,
        text=True,
        timeout=TIMEOUT,
    )
    assert result.returncode == 0, f"sb3-grcpo {' '.join(argv)} failed:\n{result.stdout[-3000:]}\n{result.stderr[-5000:]}"
    return result


def runs_per_cell(stdout: str) -> Counter:
    """How often each cell was run (``[cell] running in host:pid``, printed by the process that holds its lock)."""
    return Counter(re.findall(r"^\[(\S+)\] running in \S+$", stdout, flags=re.MULTILINE))


def comparable_results(root: Path) -> dict[str, dict]:
    results = {}
    for path in sorted(root.glob("*/*/*/seed*/result.json")):
        result = json.loads(path.read_text())
        results[result["cell"]] = {k: v for k, v in result.items() if k not in RUN_DEPENDENT}
    return results


def run_source_stage(root: Path, storage: str | None) -> Counter:
    """``source`` on three seeds with two worker processes (the last cell is handed to both: one waits)."""
    extra = [] if storage is None else ["--storage", storage]
    argv = ["source", "--budget", "1000", "--seeds", "0", "1", "2", *TINY, "--workers", "2", "--results-dir", str(root)]
    return runs_per_cell(sb3_grcpo(*argv, *extra).stdout)


def test_grid_on_postgres_with_two_workers_equals_a_journal_run(postgres_url, tmp_path):
    on_postgres = run_source_stage(tmp_path / "postgres", postgres_url)
    on_journal = run_source_stage(tmp_path / "journal", None)
    cells = {f"source/HopperTilt-v4/ppo/seed{seed}" for seed in (0, 1, 2)}
    assert on_postgres == on_journal == Counter({cell: 1 for cell in cells})  # every cell trained exactly once
    results = comparable_results(tmp_path / "postgres")
    assert set(results) == cells and results == comparable_results(tmp_path / "journal")
    # every trial recorded and ended, by both worker processes
    storage = make_storage(postgres_url)
    studies = [optuna.load_study(study_name=name, storage=storage) for name in optuna.get_all_study_names(storage)]
    trials = [trial for study in studies for trial in study.trials]
    assert {t.params["cell"] for t in trials} == cells
    assert all(t.state == TrialState.COMPLETE for t in trials)
    assert len({t.user_attrs["worker"] for t in trials}) == 2


def zoo_env(tmp_path: Path) -> dict[str, str]:
    """The zoo with this package's plugin (as tests/test_zoo.py sets it up: the shipped .pth, this tree first)."""
    import shutil

    site_dir, shim = tmp_path / "site", tmp_path / "shim"
    site_dir.mkdir()
    shim.mkdir()
    shutil.copyfile(REPO / "zoo_plugin" / "_hook.pth", site_dir / "sb3_grcpo_zoo.pth")
    (shim / "sitecustomize.py").write_text(f"import site\nsite.addsitedir({str(site_dir)!r})\n")
    return {
        **os.environ,
        "PYTHONPATH": os.pathsep.join([str(shim), str(REPO), os.environ.get("PYTHONPATH", "")]).rstrip(os.pathsep),
        "PYTHONWARNINGS": "ignore",
    }


ZOO_TINY = ["n_steps:256", "batch_size:64"]


def zoo_source(folder: Path, env: dict[str, str]) -> None:
    """The zoo's tiny PPO source run logs/ppo/HopperTilt-v4_1 that grpcpo starts from."""
    net = "policy_kwargs:dict(net_arch=dict(pi=[32], vf=[32]))"
    command = ["-m", "rl_zoo3.train", "--algo", "ppo", "--env", "HopperTilt-v4", "-n", "512", "--seed", "0"]
    command += ["--num-threads", "1", "--eval-freq", "-1", "--hyperparams", *ZOO_TINY, net]
    subprocess.run([sys.executable, *command], cwd=folder, env=env, check=True, capture_output=True, timeout=TIMEOUT)


def tuning_worker(storage: str, seed: int, *extra: str) -> list[str]:
    """A zoo tuning worker on ``storage`` (one study, ``grpcpo-hopper``), its sampler seeded with ``seed``."""
    return [
        sys.executable, "-m", "rl_zoo3.train", "--algo", "grpcpo", "--env", "HopperShortLeg-v4", "-optimize",
        "--storage", storage, "--study-name", "grpcpo-hopper", "-n", "512", "--n-evaluations", "1",
        "--eval-episodes", "2", "--sampler", "random", "--pruner", "none", "--no-optim-plots", "--num-threads", "1",
        "--seed", str(seed), *extra, "--hyperparams", *ZOO_TINY, "n_reference_episodes:3", "tuning_cost_budget:0.0",
    ]  # fmt: skip


def zoo_storage(spec: str):
    """The storage object the zoo makes of its ``--storage`` (a ``.log`` journal file, or an RDB URL)."""
    if spec.endswith(".log"):
        return optuna.storages.JournalStorage(optuna.storages.journal.JournalFileBackend(spec))
    return spec


def create_tuning_study(storage: str) -> None:
    """What the README has a user run before the workers: ``optuna create-study`` (on an empty database it
    creates the tables, which workers starting together would each try to create)."""
    command = ["optuna", "create-study", "--storage", storage, "--study-name", "grpcpo-hopper"]
    subprocess.run([*command, "--direction", "maximize", "--skip-if-exists"], check=True, capture_output=True, timeout=TIMEOUT)


def run_tuning_workers(folder: Path, env: dict[str, str], storage: str) -> list[optuna.trial.FrozenTrial]:
    if not storage.endswith(".log"):
        create_tuning_study(storage)
    workers = [
        subprocess.Popen(
            tuning_worker(storage, seed, "--n-trials", "1"),
            cwd=folder,
            env=env,
            stdout=subprocess.PIPE,
            stderr=subprocess.PIPE,
            text=True,
        )
        for seed in (1, 2)
    ]
    for process in workers:
        out, err = process.communicate(timeout=TIMEOUT)
        assert process.returncode == 0, f"{out[-3000:]}\n{err[-5000:]}"
    return optuna.load_study(study_name="grpcpo-hopper", storage=zoo_storage(storage)).trials


def test_zoo_optimize_two_workers_on_postgres_equals_a_journal_study(postgres_url, tmp_path):
    env = zoo_env(tmp_path)
    zoo_source(tmp_path, env)
    on_postgres = run_tuning_workers(tmp_path, env, postgres_url)
    on_journal = run_tuning_workers(tmp_path, env, str(tmp_path / "trials.log"))
    for trials in (on_postgres, on_journal):
        assert sorted(t.number for t in trials) == [0, 1] and all(t.state == TrialState.COMPLETE for t in trials)
        assert len({t.user_attrs["worker"] for t in trials}) == 2  # one trial from each process

    def outcome(trials):  # per sampler seed (the order the two workers reached the storage may differ)
        return sorted((sorted(t.params.items()), round(t.value, 6), t.user_attrs["episode_cost"]) for t in trials)

    assert outcome(on_postgres) == outcome(on_journal)
