"""RL Zoo plugin: the zoo's own commands with ``--algo pcpo`` / ``--algo grpcpo``.

The command-line tests run the literal ``python -m rl_zoo3.train/enjoy`` in subprocesses with tiny
budgets. Their interpreter processes the shipped ``zoo_plugin/_hook.pth`` line from a site dir (as
site-packages does after ``pip install .``; the wheel test checks it lands there), and imports this
working tree first (PYTHONPATH), so they test the code here whatever is installed.
"""

from __future__ import annotations

import json
import os
import re
import shutil
import subprocess
import sys
import zipfile
from pathlib import Path
from types import SimpleNamespace

import gymnasium as gym
import numpy as np
import optuna
import pandas as pd
import pytest
import yaml
import zoo_runs
from zoo_runs import journal_tuning_study, tuning_trials, tuning_worker, zoo_source

import sb3_grcpo  # noqa: F401  (registers the env ids)
from sb3_grcpo.common.source import resolve_source as resolve_checkpoint
from sb3_grcpo.envs import ROBOTS, VARIANT_SCALES, VERSIONS, velocity_env_id
from sb3_grcpo.envs.registration import source_env_id
from sb3_grcpo.envs.velocity import VELOCITY_THRESHOLDS
from sb3_grcpo.hyperparams import check_hyperparameter_names
from zoo_plugin import plot_cost, registration, samplers, tuning
from zoo_plugin.errors import ZooConfigError
from zoo_plugin.sources import resolve_source

REPO = Path(__file__).resolve().parents[1]
ALL_IDS = [f"{robot}{variant}-{version}" for robot in ROBOTS for variant in VARIANT_SCALES for version in VERSIONS]
VELOCITY_IDS = [velocity_env_id(robot, version) for robot in VELOCITY_THRESHOLDS for version in VERSIONS]
# Tiny budgets: 2 updates of 256 steps, small nets (the zoo needs n_timesteps in the yml, -n overrides it).
TINY = ["n_steps:256", "batch_size:64"]
TINY_NET = "policy_kwargs:dict(net_arch=dict(pi=[32], vf=[32]))"
FAST = ["-n", "512", "--seed", "0", "--num-threads", "1"]
TIMEOUT = 240


# --------------------------------------------------------------------------------------------------
# helpers


@pytest.fixture(scope="module")
def zoo_env(tmp_path_factory: pytest.TempPathFactory) -> dict[str, str]:
    """Environment for subprocesses: the shipped .pth processed at start, this working tree first."""
    env = zoo_runs.zoo_env(tmp_path_factory.mktemp("zoo_site"))
    env.setdefault("MUJOCO_GL", "egl")
    env["PYTHONWARNINGS"] = "ignore::DeprecationWarning"
    return env


def run(args: list[str], cwd: Path, env: dict[str, str], check: bool = True) -> subprocess.CompletedProcess:
    result = subprocess.run([sys.executable, *args], cwd=cwd, env=env, capture_output=True, text=True, timeout=TIMEOUT)
    if check and result.returncode != 0:
        raise AssertionError(
            f"{' '.join(args)} failed ({result.returncode}):\n{result.stdout[-3000:]}\n{result.stderr[-5000:]}"
        )
    return result


def train(algo: str, env_id: str, cwd: Path, env: dict[str, str], *extra: str, hyperparams: list[str] = TINY):
    return run(
        ["-m", "rl_zoo3.train", "--algo", algo, "--env", env_id, *FAST, *extra, "--hyperparams", *hyperparams], cwd, env
    )


@pytest.fixture(scope="module")
def source_logs(tmp_path_factory: pytest.TempPathFactory, zoo_env: dict[str, str]) -> Path:
    """A folder with the zoo's PPO source run logs/ppo/HopperTilt-v4_1 (tiny), made by the zoo's command."""
    folder = tmp_path_factory.mktemp("chain")
    zoo_source(folder, zoo_env)  # the zoo's ppo run with FAST, TINY and TINY_NET, made once per process
    assert (folder / "logs/ppo/HopperTilt-v4_1/HopperTilt-v4.zip").is_file()
    return folder


def fake_manager(algo: str, env_id: str, log_folder: str, **kwargs) -> SimpleNamespace:
    defaults = dict(continue_training=False, verbose=0, config=f"{algo}.yml")
    return SimpleNamespace(algo=algo, env_name=SimpleNamespace(gym_id=env_id), log_folder=log_folder, **{**defaults, **kwargs})


def make_source_run(logs: Path, env_id: str, run_id: int, normalized: bool = True) -> Path:
    run_folder = logs / "ppo" / f"{env_id}_{run_id}"
    (run_folder / env_id).mkdir(parents=True)
    (run_folder / f"{env_id}.zip").write_bytes(b"")
    (run_folder / env_id / "config.yml").write_text(yaml.dump({"normalize": normalized}))
    if normalized:
        (run_folder / env_id / "vecnormalize.pkl").write_bytes(b"")
    return run_folder


# --------------------------------------------------------------------------------------------------
# mechanism and packaging


def test_fresh_processes_know_the_env_ids_without_importing_sb3_grcpo(zoo_env, tmp_path):
    """SubprocVecEnv workers (forkserver) import gymnasium, not sb3_grcpo: the hook registers the ids there."""
    code = """
import sys
import numpy as np
from stable_baselines3.common.env_util import make_vec_env
from stable_baselines3.common.vec_env import SubprocVecEnv
env = make_vec_env("HopperShortLeg-v4", n_envs=2, vec_env_cls=SubprocVecEnv)
env.reset()
_, _, _, infos = env.step(np.zeros((2, 3)))
print("cost" in infos[0], env.get_attr("leg_scale"))
env.close()
"""
    out = run(["-c", code], tmp_path, zoo_env).stdout.strip().splitlines()[-1]
    assert out == "True [0.8, 0.8]"


def test_interpreter_start_stays_light_and_importing_rl_zoo3_registers(zoo_env, tmp_path):
    code = """
import json, sys
before = {name: name in sys.modules for name in ("torch", "rl_zoo3", "sb3_grcpo", "zoo_plugin.registration")}
hooked = [type(finder).__name__ for finder in sys.meta_path].count("RLZooImportHook")
import rl_zoo3.train
import gymnasium as gym
import rl_zoo3.exp_manager as exp_manager
from rl_zoo3.hyperparams_opt import HYPERPARAMS_CONVERTER, HYPERPARAMS_SAMPLER
from rl_zoo3.utils import ALGOS
import sb3_grcpo
print(json.dumps({
    "before": before, "hooked": hooked,
    "after": [type(finder).__name__ for finder in sys.meta_path].count("RLZooImportHook"),
    "algos": {name: ALGOS[name].__name__ for name in ("pcpo", "grpcpo")},
    "same_classes": ALGOS["pcpo"] is sb3_grcpo.PCPO and ALGOS["grpcpo"] is sb3_grcpo.GRPCPO,
    "samplers": sorted(set(HYPERPARAMS_SAMPLER) & {"pcpo", "grpcpo"}),
    "converters": sorted(set(HYPERPARAMS_CONVERTER) & {"pcpo", "grpcpo"}),
    "callbacks": [exp_manager.EvalCallback.__module__, exp_manager.TrialEvalCallback.__module__],
    "env": "HopperShortLeg-v4" in gym.registry,
    "loader": type(rl_zoo3.__spec__.loader).__name__,
}))
"""
    report = json.loads(run(["-c", code], tmp_path, zoo_env).stdout.strip().splitlines()[-1])
    assert report["before"] == {"torch": False, "rl_zoo3": False, "sb3_grcpo": False, "zoo_plugin.registration": False}
    assert report["hooked"] == 1 and report["after"] == 0  # one-shot
    assert report["algos"] == {"pcpo": "PCPO", "grpcpo": "GRPCPO"} and report["same_classes"]
    assert report["samplers"] == report["converters"] == ["grpcpo", "pcpo"]
    # the evaluation callbacks are bound when a manager reads its hyperparameters (test_reading_...)
    assert report["callbacks"] == ["stable_baselines3.common.callbacks", "rl_zoo3.callbacks"]
    assert report["env"]
    assert report["loader"] != "_RegisterAfterExec"  # rl_zoo3 keeps its own loader


def test_wheel_ships_the_hook_at_its_root_the_hyperparameter_files_and_the_sources(tmp_path):
    source = tmp_path / "src"
    ignore = shutil.ignore_patterns("__pycache__", "*.pyc", "*.egg-info", "build")
    for name in ("sb3_grcpo", "zoo_plugin", "hyperparams"):
        shutil.copytree(REPO / name, source / name, ignore=ignore, symlinks=True)  # the package data link stays a link
    for name in ("setup.py", "setup.cfg", "pyproject.toml", "README.md"):
        if (REPO / name).exists():
            shutil.copyfile(REPO / name, source / name)
    subprocess.run(
        [
            sys.executable,
            "-m",
            "pip",
            "wheel",
            "--no-deps",
            "--no-build-isolation",
            "-q",
            "-w",
            str(tmp_path / "dist"),
            str(source),
        ],
        check=True,
        capture_output=True,
        timeout=TIMEOUT,
    )
    (wheel,) = (tmp_path / "dist").glob("*.whl")
    with zipfile.ZipFile(wheel) as archive:
        names = set(archive.namelist())
        assert archive.read("sb3_grcpo_zoo.pth") == (REPO / "zoo_plugin/_hook.pth").read_bytes()
        for algo in ("ppo", "pcpo", "grpcpo", "ppolag"):
            packaged = archive.read(f"sb3_grcpo/default_hyperparams/{algo}.yml")  # package data, read by importlib
            assert packaged == (REPO / f"hyperparams/{algo}.yml").read_bytes()
        for name in ("model.zip", "vecnormalize.pkl"):  # the shipped PPO source (sb3_grcpo.sources)
            shipped = archive.read(f"sb3_grcpo/sources/HopperTilt-v4/{name}")
            assert shipped == (REPO / f"sb3_grcpo/sources/HopperTilt-v4/{name}").read_bytes()
    assert {"zoo_plugin/_hook.py", "zoo_plugin/registration.py", "sb3_grcpo/__init__.py"} <= names


# --------------------------------------------------------------------------------------------------
# hyperparameter files, sources, samplers, objective (in process)


def test_hyperparameter_files_cover_every_id_with_the_paper_settings():
    files = {algo: yaml.safe_load((REPO / f"hyperparams/{algo}.yml").read_text()) for algo in ("ppo", "pcpo", "grpcpo")}
    assert len(ALL_IDS) == 24
    for algo, entries in files.items():
        assert set(ALL_IDS) <= set(entries), algo
        for env_id in ALL_IDS:
            entry = entries[env_id]
            assert (entry["gamma"], entry["gae_lambda"], entry["n_timesteps"], entry["normalize"]) == (0.99, 0.97, 1e6, True)
            assert eval(entry["monitor_kwargs"]) == {"info_keywords": ("episode_cost",)}
    for env_id in ALL_IDS:
        ppo = files["ppo"][env_id]
        assert ppo["learning_rate"] == 3e-4
        assert eval(ppo["policy_kwargs"]) == {"net_arch": {"pi": [256, 256], "vf": [256, 256]}}
        grpcpo = files["grpcpo"][env_id]
        assert "policy_kwargs" not in grpcpo  # GRPCPO takes the checkpoint's architecture
        assert grpcpo["source"] == f"{{log_folder}}/ppo/{source_env_id(env_id)}_latest"
        assert (grpcpo["delta_target"], grpcpo["alpha"], grpcpo["delta_min"], grpcpo["delta_max"]) == (0.5, 0.02, 0.1, 0.9)
    assert source_env_id("Walker2dLongLeg-v5") == "Walker2dTilt-v5"
    # every key the zoo hands to the constructor is one the constructor takes
    for algo in ("ppo", "pcpo", "grpcpo"):
        for env_id in [*ALL_IDS, "default"] if algo == "pcpo" else ALL_IDS:
            check_hyperparameter_names(algo, files[algo][env_id], f"{algo}.yml")


def test_the_ppolag_file_and_the_velocity_entries():
    files = {algo: yaml.safe_load((REPO / f"hyperparams/{algo}.yml").read_text()) for algo in ("pcpo", "ppolag")}
    assert len(VELOCITY_IDS) == 12
    for entries in files.values():
        for env_id in [*ALL_IDS, *VELOCITY_IDS]:
            assert eval(entries[env_id]["monitor_kwargs"]) == {"info_keywords": ("episode_cost",)}, env_id
    for env_id in [*ALL_IDS, *VELOCITY_IDS, "default"]:
        entry = files["ppolag"][env_id]
        check_hyperparameter_names("ppolag", entry, "ppolag.yml")
        assert (entry["gamma"], entry["gae_lambda"], entry["n_timesteps"], entry["normalize"]) == (0.99, 0.97, 1e6, True)
        assert (entry["learning_rate"], entry["cost_limit"]) == (3e-4, 25.0)
        assert (entry["pid_kp"], entry["pid_ki"], entry["pid_kd"]) == (0.1, 0.01, 0.01)  # OmniSafe's CPPOPID


def test_resolve_source_takes_the_latest_run_and_its_vecnormalize(tmp_path):
    logs = tmp_path / "logs"
    for run_id in (1, 2, 10):
        make_source_run(logs, "HopperTilt-v4", run_id)
    make_source_run(logs, "HopperTilt-v5", 7)  # another id: not a candidate
    resolved = resolve_source("{log_folder}/ppo/HopperTilt-v4_latest", "HopperShortLeg-v4", str(logs))
    run_folder = logs / "ppo" / "HopperTilt-v4_10"
    assert resolved.model_path == run_folder / "HopperTilt-v4.zip"
    assert resolved.vec_normalize_path == run_folder / "HopperTilt-v4" / "vecnormalize.pkl"
    assert resolved.normalized
    # a run folder, a zip, a zip without its suffix
    for given in (
        logs / "ppo/HopperTilt-v4_2",
        logs / "ppo/HopperTilt-v4_2/HopperTilt-v4.zip",
        logs / "ppo/HopperTilt-v4_2/HopperTilt-v4",
    ):
        resolved = resolve_source(str(given), "HopperShortLeg-v4", str(logs))
        assert resolved.model_path == logs / "ppo/HopperTilt-v4_2/HopperTilt-v4.zip"
        assert resolved.vec_normalize_path == logs / "ppo/HopperTilt-v4_2/HopperTilt-v4/vecnormalize.pkl"
    # the zoo's best_model.zip shares the run's {env}/ statistics
    (logs / "ppo/HopperTilt-v4_2/best_model.zip").write_bytes(b"")
    assert (
        resolve_source(str(logs / "ppo/HopperTilt-v4_2"), "HopperShortLeg-v4", str(logs)).model_path.name
        == "HopperTilt-v4.zip"
    )
    best = resolve_source(str(logs / "ppo/HopperTilt-v4_2/best_model.zip"), "HopperShortLeg-v4", str(logs))
    assert best.vec_normalize_path == logs / "ppo/HopperTilt-v4_2/HopperTilt-v4/vecnormalize.pkl" and best.normalized
    plain = make_source_run(logs, "HopperTilt-v4", 11, normalized=False)
    resolved = resolve_source("{log_folder}/ppo/HopperTilt-v4_latest", "HopperShortLeg-v4", str(logs))
    assert resolved.model_path == plain / "HopperTilt-v4.zip" and resolved.vec_normalize_path is None
    assert not resolved.normalized
    # the package's own resolver (PCPO/GRPCPO, sb3-grcpo) gives the same checkpoint: the zoo layer only expands
    assert resolve_checkpoint(plain) == resolved


def test_resolve_source_errors_name_the_key_and_the_command_that_makes_the_source(tmp_path):
    command = "python -m rl_zoo3.train --algo ppo --env HopperTilt-v4"
    for missing in (None, "", "{log_folder}/ppo/HopperTilt-v4_latest", str(tmp_path / "nowhere.zip")):
        with pytest.raises(ZooConfigError) as error:
            resolve_source(missing, "HopperShortLeg-v4", "logs")
        assert "`source`" in str(error.value) and command in str(error.value)
    with pytest.raises(ZooConfigError, match=r"-f my_logs"):
        resolve_source(None, "HopperShortLeg-v4", "my_logs")
    empty_run = tmp_path / "logs/ppo/HopperTilt-v4_3"
    (empty_run / "HopperTilt-v4").mkdir(parents=True)
    with pytest.raises(ZooConfigError, match=r"no single model zip: expected .*HopperTilt-v4_3/HopperTilt-v4\.zip") as error:
        resolve_source("{log_folder}/ppo/HopperTilt-v4_latest", "HopperShortLeg-v4", str(tmp_path / "logs"))
    assert "`source`" in str(error.value) and "-f " in str(error.value)


def test_prepare_resolves_source_before_the_model_and_checks_normalisation(tmp_path):
    logs = tmp_path / "logs"
    run_folder = make_source_run(logs, "HopperTilt-v4", 4)
    manager = fake_manager("grpcpo", "HopperShortLeg-v4", str(logs))
    hyperparams = {
        "source": "{log_folder}/ppo/HopperTilt-v4_latest",
        "normalize": True,
        "n_timesteps": 1000,
        "alpha": 0.1,
        "tuning_cost_budget": 5.0,
    }
    saved = dict(sorted(hyperparams.items()))
    objective = registration.prepare(manager, hyperparams, saved)
    assert hyperparams["source"] == saved["source"] == str(run_folder / "HopperTilt-v4.zip")
    assert (
        hyperparams["vec_normalize_path"] == saved["vec_normalize_path"] == str(run_folder / "HopperTilt-v4/vecnormalize.pkl")
    )
    assert "tuning_cost_budget" not in hyperparams and objective == tuning.CostObjective(cost_budget=5.0)
    assert list(saved) == sorted(saved)  # config.yml stays sorted, with the concrete paths
    with pytest.raises(ZooConfigError, match=r"`normalize: False`.*normalize:True"):
        registration.prepare(manager, {"source": str(run_folder), "normalize": False, "n_timesteps": 1}, {})
    with pytest.raises(
        ZooConfigError, match=r"Unknown grpcpo hyperparameter\(s\) `delta_targt` \(did you mean `delta_target`\?\)"
    ):
        registration.prepare(manager, {"source": str(run_folder), "normalize": True, "delta_targt": 0.3}, {})
    with pytest.raises(ZooConfigError, match=r"`seed` \(--seed\)"):
        registration.prepare(fake_manager("pcpo", "HopperShortLeg-v4", str(logs)), {"seed": 3}, {})
    with pytest.raises(ZooConfigError, match="tuning_cost_penalty"):
        registration.prepare(manager, {"tuning_cost_penalty": -1.0}, {})
    # PCPO may fine-tune a source (same conventions); GRPCPO's random-init ablation has only reference_source
    pcpo = {"source": "{log_folder}/ppo/HopperTilt-v4_latest", "normalize": True}
    registration.prepare(fake_manager("pcpo", "HopperShortLeg-v4", str(logs)), pcpo, {})
    assert pcpo["source"] == str(run_folder / "HopperTilt-v4.zip") and pcpo["vec_normalize_path"].endswith("vecnormalize.pkl")
    ablation = {"source": None, "reference_source": str(run_folder), "normalize": True}
    registration.prepare(manager, ablation, {})
    assert ablation["source"] is None and ablation["reference_source"] == str(run_folder / "HopperTilt-v4.zip")
    # continuing a grpcpo run (-i) needs no source: everything is in the zip
    continued = {"source": "{log_folder}/ppo/missing_latest", "normalize": True}
    registration.prepare(fake_manager("grpcpo", "HopperShortLeg-v4", str(logs), continue_training=True), continued, {})
    assert "source" not in continued


def test_env_ids_have_one_parser_shared_by_the_zoo_and_the_runner():
    from sb3_grcpo.envs.registration import env_id, parse_env_id
    from sb3_grcpo.experiments.config import split_env_id

    for variant_id in ALL_IDS:
        robot, variant, version = parse_env_id(variant_id)
        assert env_id(robot, variant, version) == variant_id
        assert source_env_id(variant_id) == env_id(robot, "Tilt", version)
    assert split_env_id("Walker2dLongLeg-v4") == ("Walker2d", "LongLeg")
    for foreign in ("Hopper-v4", "HopperShortLeg-v3", "HopperShort-v4", "CartPole-v1", "HopperShortLeg"):
        with pytest.raises(ValueError, match="Unknown env id"):
            parse_env_id(foreign)
    with pytest.raises(ValueError, match="v4 ids"):
        split_env_id("HopperLongLeg-v5")  # the evaluation's ids are v4
    from zoo_plugin.sources import source_command

    assert source_command("CartPole-v1") == "python -m rl_zoo3.train --algo ppo --env <the source env id>"


def test_the_core_loader_imports_without_rl_zoo3_and_optuna(tmp_path):
    code = """
import sys
sys.modules["rl_zoo3"] = sys.modules["optuna"] = None  # an import of either fails
from sb3_grcpo.hyperparams import hyperparams_folder, load_settings
from sb3_grcpo.common.source import resolve_source
settings = load_settings("grpcpo", "HopperShortLeg-v4")
print(hyperparams_folder(), settings.kwargs["delta_target"], settings.normalize, "source" in settings.kwargs)
"""
    env = {**os.environ, "PYTHONPATH": str(REPO)}
    out = run(["-c", code], tmp_path, env).stdout.strip().splitlines()[-1]
    folder, rest = out.split(" ", 1)
    assert Path(folder).resolve() == REPO / "hyperparams" and rest == "0.5 {} False"  # a checkout: the repo's files


def test_an_entry_with_keys_only_the_zoo_applies_is_refused_outside_the_zoo(tmp_path):
    from sb3_grcpo.hyperparams import load_settings

    entry = {"n_envs": 2, "normalize": "dict(norm_reward=False)", "n_steps": 64, "policy_kwargs": "dict(net_arch=[8])"}
    (tmp_path / "pcpo.yml").write_text(yaml.dump({"default": entry, "HopperTilt-v4": {**entry, "frame_stack": 4}}))
    settings = load_settings("pcpo", "HopperShortLeg-v4", tmp_path)
    assert (settings.n_envs, settings.normalize, settings.kwargs) == (
        2,
        {"norm_reward": False},
        {"n_steps": 64, "policy_kwargs": {"net_arch": [8]}},
    )
    with pytest.raises(ValueError, match=r"\['frame_stack'\] .*only the RL Zoo applies"):
        load_settings("pcpo", "HopperTilt-v4", tmp_path)
    (tmp_path / "ppo.yml").write_text(yaml.dump({"default": {"n_step": 64}}))
    with pytest.raises(ValueError, match=r"`n_step` \(did you mean `n_steps`\?\)"):
        load_settings("ppo", "HopperTilt-v4", tmp_path)


def test_reading_hyperparameters_uses_ours_unless_conf_and_binds_the_cost_callbacks(tmp_path, monkeypatch):
    """Patches 1 and 2 of zoo_plugin.registration, in process."""
    import argparse

    import rl_zoo3.exp_manager as exp_manager

    registration.register()
    monkeypatch.chdir(tmp_path)
    monkeypatch.setattr(exp_manager, "EvalCallback", exp_manager.EvalCallback)  # restored after the test
    monkeypatch.setattr(exp_manager, "TrialEvalCallback", exp_manager.TrialEvalCallback)

    def manager(algo: str, env_id: str, **kwargs) -> exp_manager.ExperimentManager:
        return exp_manager.ExperimentManager(argparse.Namespace(), algo, env_id, "logs", verbose=0, **kwargs)

    pcpo = manager("pcpo", "HopperShortLeg-v4", hyperparams={"tuning_cost_budget": 3.0})
    hyperparams, _ = pcpo.read_hyperparameters()
    assert pcpo.config == str(REPO / "hyperparams/pcpo.yml") and "tuning_cost_budget" not in hyperparams
    assert exp_manager.EvalCallback is tuning.CostEvalCallback
    study = optuna.create_study(direction="maximize")
    trial_callback = exp_manager.TrialEvalCallback(_eval_env(tmp_path), study.ask(), eval_freq=1)
    assert isinstance(trial_callback, tuning.CostTrialEvalCallback)
    assert trial_callback.objective == tuning.CostObjective(cost_budget=3.0)  # this run's, bound by the read

    ours = manager("ppo", "HopperTilt-v4")  # the source policies: our ppo.yml
    ours.read_hyperparameters()
    assert Path(ours.config).resolve() == REPO / "hyperparams/ppo.yml"
    zoo = manager("ppo", "CartPole-v1")  # other ids: the zoo's own file
    zoo.read_hyperparameters()
    assert Path(zoo.config).parent.name == "hyperparams" and Path(zoo.config).parent.parent != REPO
    conf = tmp_path / "mine.yml"  # -conf always wins, and a missing entry names the fix
    conf.write_text(yaml.dump({"HopperTilt-v4": {"n_timesteps": 10, "policy": "MlpPolicy"}}))
    with pytest.raises(ZooConfigError, match=r"no pcpo hyperparameters for HopperShortLeg-v4.*`HopperShortLeg-v4:`"):
        manager("pcpo", "HopperShortLeg-v4", config=str(conf)).read_hyperparameters()


def test_excepthook_prints_only_a_config_error_message_and_passes_the_rest_on(capsys, monkeypatch):
    """Patch 3 of zoo_plugin.registration."""
    seen = []
    hook = registration.excepthook(lambda *exc_info: seen.append(exc_info[0]))
    hook(ZooConfigError, ZooConfigError("set `source`"), None)
    assert capsys.readouterr().err == "\nerror (sb3-grcpo): set `source`\n" and seen == []
    hook(KeyError, KeyError("x"), None)
    monkeypatch.setenv("SB3_GRCPO_TRACEBACK", "1")
    hook(ZooConfigError, ZooConfigError("set `source`"), None)
    assert seen == [KeyError, ZooConfigError]


def test_zoo_plugin_has_no_import_cycle():
    import ast

    modules = {path.stem: path for path in (REPO / "zoo_plugin").glob("*.py")}
    imports: dict[str, set[str]] = {}
    for name, path in modules.items():
        found = set()
        for node in ast.walk(ast.parse(path.read_text())):  # every import, function-level ones included
            if isinstance(node, ast.ImportFrom) and node.module:
                targets = [node.module, *(f"{node.module}.{alias.name}" for alias in node.names)]
            elif isinstance(node, ast.Import):
                targets = [alias.name for alias in node.names]
            else:
                continue
            found |= {t.split(".")[1] for t in targets if t.startswith("zoo_plugin.") and t.split(".")[1] in modules}
        imports[name] = found - {name}

    def reaches(start: str, target: str, seen: set[str]) -> bool:
        return any(n == target or (n not in seen and reaches(n, target, seen | {n})) for n in imports[start])

    assert imports["registration"] >= {"tuning", "sources", "samplers", "errors"}  # the parse sees them
    assert [name for name in modules if reaches(name, name, set())] == []


def test_samplers_draw_within_the_documented_ranges_under_constructor_names():
    study = optuna.create_study(sampler=optuna.samplers.RandomSampler(seed=0), direction="maximize")
    for _ in range(30):
        trial = study.ask()
        grpcpo = samplers.sample_grpcpo_params(trial, 3, 1, {})
        pcpo = samplers.sample_pcpo_params(trial, 3, 1, {})
        assert set(trial.params) == {"alpha", "delta_target", "cost_limit", "target_kl"}
        assert 0.2 <= grpcpo["delta_target"] <= 0.8 and 1e-3 <= grpcpo["alpha"] <= 0.1
        assert 5.0 <= pcpo["cost_limit"] <= 100.0 and 1e-3 <= pcpo["target_kl"] <= 0.05
        assert samplers.convert_params(trial.params) == {**grpcpo, **pcpo}
        study.tell(trial, 0.0)
    alphas = np.array([trial.params["alpha"] for trial in study.trials])
    assert 0.25 < np.mean(alphas < 0.01) < 0.75  # log scale: half the draws below the geometric middle


def test_cost_objective_penalises_only_the_cost_above_the_budget():
    objective = tuning.CostObjective(cost_budget=25.0, cost_penalty=10.0)
    assert objective.score(1000.0, 20.0) == 1000.0
    assert objective.score(1000.0, 35.0) == 900.0
    with pytest.raises(ValueError, match="tuning_cost_budget"):
        tuning.CostObjective(cost_budget=-1.0)


def _eval_env(tmp_path: Path):
    from stable_baselines3.common.monitor import Monitor
    from stable_baselines3.common.vec_env import DummyVecEnv

    env = DummyVecEnv(
        [lambda: Monitor(gym.make("HopperShortLeg-v4"), str(tmp_path / "eval"), info_keywords=("episode_cost",))]
    )
    env.seed(0)
    return env


def test_cost_eval_callback_sums_info_cost_per_episode_like_the_monitor(tmp_path):
    from stable_baselines3 import PPO
    from stable_baselines3.common.logger import configure
    from stable_baselines3.common.monitor import load_results

    eval_env = _eval_env(tmp_path)
    model = PPO("MlpPolicy", gym.make("HopperShortLeg-v4"), n_steps=64, batch_size=32, seed=0, policy_kwargs={"net_arch": [8]})
    model.set_logger(configure(None, []))
    callback = tuning.CostEvalCallback(eval_env, n_eval_episodes=4, eval_freq=1, log_path=str(tmp_path), deterministic=False)
    callback.init_callback(model)
    callback.on_step()
    eval_env.close()
    monitor = load_results(str(tmp_path))  # TiltCost's running info["episode_cost"] at episode end
    log = np.load(tmp_path / "evaluations.npz")
    assert log["costs"].shape == log["results"].shape == (1, 4)
    np.testing.assert_allclose(log["costs"][0], monitor["episode_cost"].to_numpy())
    np.testing.assert_allclose(log["results"][0], monitor["r"].to_numpy(), rtol=1e-5)
    assert monitor["episode_cost"].sum() > 0  # a random Hopper tilts: the comparison is not 0 == 0
    stats = callback.last_cost_stats
    assert stats["mean_cost"] == pytest.approx(monitor["episode_cost"].mean())
    assert stats["violation_rate"] == pytest.approx((monitor["episode_cost"] > 0).mean())
    assert stats["step_violation_rate"] == pytest.approx(monitor["episode_cost"].sum() / monitor["l"].sum())
    assert callback.last_mean_reward == pytest.approx(monitor["r"].mean(), rel=1e-5)  # plain reward outside a trial


def test_trial_callback_scores_pcpo_by_the_penalised_objective_and_stores_user_attrs(tmp_path):
    from stable_baselines3.common.logger import configure

    study = optuna.create_study(direction="maximize")
    trial = study.ask()
    model = sb3_grcpo.PCPO(
        "MlpPolicy", gym.make("HopperShortLeg-v4"), n_steps=64, batch_size=32, seed=0, policy_kwargs={"net_arch": [8]}
    )
    model.set_logger(configure(None, []))
    objective = tuning.CostObjective(cost_budget=0.0, cost_penalty=10.0)
    callback = tuning.CostTrialEvalCallback(
        _eval_env(tmp_path), trial, n_eval_episodes=3, eval_freq=1, deterministic=False, objective=objective
    )
    callback.init_callback(model)
    callback.on_step()
    attrs = study.trials[0].user_attrs
    assert {"reward", "episode_cost", "violation_rate", "step_violation_rate", "score", "worker"} <= set(attrs)
    assert attrs["episode_cost"] > 0
    assert attrs["score"] == pytest.approx(attrs["reward"] - 10.0 * attrs["episode_cost"])
    assert callback.last_mean_reward == pytest.approx(attrs["score"])  # what the zoo's objective returns
    assert study.trials[0].intermediate_values == {1: pytest.approx(attrs["score"])}  # what the pruner sees


# --------------------------------------------------------------------------------------------------
# the zoo's commands (subprocesses)


def test_zoo_trains_pcpo_then_enjoys_it_and_plots_reward_and_cost(zoo_env, tmp_path, capsys):
    result = train(
        "pcpo",
        "HopperShortLeg-v4",
        tmp_path,
        zoo_env,
        "--eval-freq",
        "256",
        "--eval-episodes",
        "2",
        hyperparams=[*TINY, TINY_NET],
    )
    assert f"Loading hyperparameters from: {REPO / 'hyperparams' / 'pcpo.yml'}" in result.stdout
    run_folder = tmp_path / "logs/pcpo/HopperShortLeg-v4_1"
    assert (run_folder / "HopperShortLeg-v4.zip").is_file()
    assert (run_folder / "HopperShortLeg-v4/vecnormalize.pkl").is_file()
    monitor = pd.read_csv(run_folder / "0.monitor.csv", skiprows=1)
    assert list(monitor.columns) == ["r", "l", "t", "episode_cost"] and len(monitor) > 0
    log = np.load(run_folder / "evaluations.npz")
    assert log["costs"].shape == log["results"].shape == (2, 2)
    assert "|    mean_ep_cost " in result.stdout  # eval/mean_ep_cost in the zoo's log table

    enjoyed = run(
        ["-m", "rl_zoo3.enjoy", "--algo", "pcpo", "--env", "HopperShortLeg-v4", "-f", "logs", "--no-render", "-n", "50"],
        tmp_path,
        zoo_env,
    )
    assert "Loading logs/pcpo/HopperShortLeg-v4_1/HopperShortLeg-v4.zip" in enjoyed.stdout

    plot_cost.main(["-a", "pcpo", "-e", "HopperShortLeg-v4", "-f", str(tmp_path / "logs"), "-o", str(tmp_path / "curves.png")])
    assert (tmp_path / "curves.png").stat().st_size > 0
    assert re.search(rf"HopperShortLeg-v4_1\s+{len(monitor)}\s", capsys.readouterr().out)  # its summary row


def test_zoo_trains_ppolag_on_a_velocity_task_then_enjoys_it(zoo_env, tmp_path):
    env_id = "HopperVelocity-v4"
    common = ["--eval-freq", "256", "--eval-episodes", "2"]
    result = train("ppolag", env_id, tmp_path, zoo_env, *common, hyperparams=[*TINY, TINY_NET])
    assert f"Loading hyperparameters from: {REPO / 'hyperparams' / 'ppolag.yml'}" in result.stdout
    assert "|    lagrange_multiplier " in result.stdout and "|    mean_ep_cost " in result.stdout
    run_folder = tmp_path / f"logs/ppolag/{env_id}_1"
    monitor = pd.read_csv(run_folder / "0.monitor.csv", skiprows=1)
    assert list(monitor.columns) == ["r", "l", "t", "episode_cost"] and len(monitor) > 0
    assert np.load(run_folder / "evaluations.npz")["costs"].shape == (2, 2)
    model = sb3_grcpo.PPOLag.load(run_folder / f"{env_id}.zip", device="cpu")
    assert model.cost_limit == 25.0 and model.cost_rate_limit == pytest.approx(0.025)
    assert model.multiplier.pid_state.multiplier != 0.001  # two updates moved it from lambda_0
    enjoy = ["-m", "rl_zoo3.enjoy", "--algo", "ppolag", "--env", env_id, "-f", "logs", "--no-render", "-n", "50"]
    enjoyed = run(enjoy, tmp_path, zoo_env)
    assert f"Loading logs/ppolag/{env_id}_1/{env_id}.zip" in enjoyed.stdout


def test_ppo_source_then_grpcpo_chain_with_no_extra_flags(zoo_env, source_logs):
    result = train(
        "grpcpo", "HopperShortLeg-v4", source_logs, zoo_env, "--eval-freq", "-1", hyperparams=[*TINY, "n_reference_episodes:3"]
    )
    run_folder = source_logs / "logs/grpcpo/HopperShortLeg-v4_1"
    assert (run_folder / "HopperShortLeg-v4.zip").is_file()
    with open(run_folder / "HopperShortLeg-v4/config.yml") as file:
        config = yaml.load(file, Loader=yaml.UnsafeLoader)
    assert config["source"] == "logs/ppo/HopperTilt-v4_1/HopperTilt-v4.zip"
    assert config["vec_normalize_path"] == "logs/ppo/HopperTilt-v4_1/HopperTilt-v4/vecnormalize.pkl"
    assert "grpcpo source checkpoints:" in result.stdout
    # the checkpoint's architecture (the tiny [32] of the source run), not a default one
    model = sb3_grcpo.GRPCPO.load(run_folder / "HopperShortLeg-v4.zip", device="cpu")
    assert model.policy_kwargs["net_arch"] == {"pi": [32], "vf": [32]}

    enjoyed = run(
        ["-m", "rl_zoo3.enjoy", "--algo", "grpcpo", "--env", "HopperShortLeg-v4", "-f", "logs", "--no-render", "-n", "50"],
        source_logs,
        zoo_env,
    )
    assert "Loading logs/grpcpo/HopperShortLeg-v4_1/HopperShortLeg-v4.zip" in enjoyed.stdout


def test_optimize_two_workers_share_one_journal_study(zoo_env, tmp_path):
    journal = str(tmp_path / "trials.log")
    trials = journal_tuning_study(tmp_path, zoo_env)  # zoo_runs.run_tuning_workers: two workers, one trial each
    assert sorted(trial.number for trial in trials) == [0, 1]
    assert all(trial.state == optuna.trial.TrialState.COMPLETE for trial in trials)
    assert len({trial.user_attrs["worker"] for trial in trials}) == 2  # one trial from each process
    assert trials[0].params != trials[1].params
    for trial in trials:
        assert set(trial.params) == {"alpha", "delta_target"}
        attrs = trial.user_attrs
        assert 0.0 <= attrs["violation_rate"] <= 1.0
        assert trial.value == pytest.approx(attrs["score"]) == pytest.approx(attrs["reward"] - 10.0 * attrs["episode_cost"])

    # a third worker finds the study at --max-total-trials and runs none
    result = run(tuning_worker(journal, 3, "--max-total-trials", "2")[1:], tmp_path, zoo_env)
    assert "Number of finished trials:  2" in result.stdout
    assert len(tuning_trials(journal)) == 2


def test_bad_input_fails_before_training_with_the_fix_and_no_traceback(zoo_env, tmp_path):
    # (the other messages are checked in process above; this is the path to the user's terminal)
    no_source = run(
        ["-m", "rl_zoo3.train", "--algo", "grpcpo", "--env", "HopperShortLeg-v4", *FAST], tmp_path, zoo_env, check=False
    )
    assert no_source.returncode != 0
    assert "`source`" in no_source.stderr and "python -m rl_zoo3.train --algo ppo --env HopperTilt-v4" in no_source.stderr
    assert "Traceback" not in no_source.stderr and not (tmp_path / "logs/grpcpo").exists()
