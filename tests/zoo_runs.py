"""The zoo's commands the tests run in fresh processes: the plugin set up as installed, a tiny PPO source run,
and ``-optimize`` tuning workers on one study (tests/test_zoo.py, tests/test_postgres.py, tests/test_faults.py,
tests/test_render.py)."""

from __future__ import annotations

import atexit
import os
import shutil
import subprocess
import sys
import tempfile
from collections.abc import Callable
from pathlib import Path

import optuna

REPO = Path(__file__).resolve().parents[1]
TIMEOUT = 300
#: The study every tuning worker of a test works on.
STUDY = "grpcpo-hopper"
#: A rollout and a minibatch small enough for -n 512 steps.
ZOO_TINY = ["n_steps:256", "batch_size:64"]


def zoo_env(tmp_path: Path) -> dict[str, str]:
    """The environment of a zoo subprocess: this package's plugin as installed (the shipped .pth, processed at start by
    a sitecustomize in ``tmp_path``), this working tree first on the path."""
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


#: The runs made once per test process: ``source`` (logs/ppo/HopperTilt-v4_1), ``journal study`` (the source
#: run and a two-worker study in trials.log), each a folder.
_MADE: dict[str, Path] = {}


def _once(name: str, make: Callable[[Path], None]) -> Path:
    """The folder ``make`` filled, made by the first call of this process (removed when it exits)."""
    if name not in _MADE:
        folder = Path(tempfile.mkdtemp(prefix="zoo_runs_"))
        atexit.register(shutil.rmtree, folder, ignore_errors=True)
        make(folder)
        _MADE[name] = folder
    return _MADE[name]


def zoo_source(folder: Path, env: dict[str, str]) -> None:
    """The zoo's tiny PPO source run logs/ppo/HopperTilt-v4_1 that grpcpo starts from, in ``folder/logs``.

    The zoo's command runs once per test process (it is seeded: every caller gets the same run), later calls copy it.
    """

    def make(made: Path) -> None:
        net = "policy_kwargs:dict(net_arch=dict(pi=[32], vf=[32]))"
        command = ["-m", "rl_zoo3.train", "--algo", "ppo", "--env", "HopperTilt-v4", "-n", "512", "--seed", "0"]
        command += ["--num-threads", "1", "--eval-freq", "-1", "--hyperparams", *ZOO_TINY, net]
        subprocess.run([sys.executable, *command], cwd=made, env=env, check=True, capture_output=True, timeout=TIMEOUT)

    shutil.copytree(_once("source", make) / "logs", folder / "logs", dirs_exist_ok=True)


def tuning_worker(storage: str, seed: int, *extra: str) -> list[str]:
    """A zoo tuning worker on ``storage`` (the study :data:`STUDY`), its sampler seeded with ``seed``."""
    return [
        sys.executable, "-m", "rl_zoo3.train", "--algo", "grpcpo", "--env", "HopperShortLeg-v4", "-optimize",
        "--storage", storage, "--study-name", STUDY, "-n", "512", "--n-evaluations", "1",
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
    command = ["optuna", "create-study", "--storage", storage, "--study-name", STUDY]
    subprocess.run([*command, "--direction", "maximize", "--skip-if-exists"], check=True, capture_output=True, timeout=TIMEOUT)


def tuning_trials(storage: str) -> list[optuna.trial.FrozenTrial]:
    """The trials of the tuning study on ``storage``."""
    return optuna.load_study(study_name=STUDY, storage=zoo_storage(storage)).trials


def run_tuning_workers(folder: Path, env: dict[str, str], storage: str) -> list[optuna.trial.FrozenTrial]:
    """Two tuning workers at once (sampler seeds 1 and 2), one trial each; the study's trials afterwards."""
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
    return tuning_trials(storage)


def journal_tuning_study(folder: Path, env: dict[str, str]) -> list[optuna.trial.FrozenTrial]:
    """:func:`run_tuning_workers` on the journal file ``folder/trials.log``, from the source run (also copied to
    ``folder``); run once per test process (the samplers are seeded), later calls copy it. Its trials."""

    def make(made: Path) -> None:
        zoo_source(made, env)
        run_tuning_workers(made, env, str(made / "trials.log"))

    shutil.copytree(_once("journal study", make), folder, dirs_exist_ok=True)
    return tuning_trials(str(folder / "trials.log"))
