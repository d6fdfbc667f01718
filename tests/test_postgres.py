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
from zoo_runs import TIMEOUT, journal_tuning_study, run_tuning_workers, zoo_env, zoo_source

from sb3_grcpo.optuna_storage import make_storage

postgres_url = storages.postgres_url
REPO = Path(__file__).resolve().parents[1]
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


def test_zoo_optimize_two_workers_on_postgres_equals_a_journal_study(postgres_url, tmp_path):
    env = zoo_env(tmp_path)
    zoo_source(tmp_path, env)
    on_postgres = run_tuning_workers(tmp_path, env, postgres_url)
    on_journal = journal_tuning_study(tmp_path / "journal", env)  # the same seeds and source run
    for trials in (on_postgres, on_journal):
        assert sorted(t.number for t in trials) == [0, 1] and all(t.state == TrialState.COMPLETE for t in trials)
        assert len({t.user_attrs["worker"] for t in trials}) == 2  # one trial from each process

    def outcome(trials):  # per sampler seed (the order the two workers reached the storage may differ)
        return sorted((sorted(t.params.items()), round(t.value, 6), t.user_attrs["episode_cost"]) for t in trials)

    assert outcome(on_postgres) == outcome(on_journal)
