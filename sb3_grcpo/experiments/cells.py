"""The cells of the evaluation grid: what one cell trains or evaluates, and where it keeps its files.

A cell (:class:`Cell`) is named by a path-like id that is also its folder under the results directory:

=========================================  ==========================================================
``source/{Robot}Tilt-v4/ppo/seed{s}``      PPO source on the stock body (ppo.yml)
``zero-shot/{env}/source/seed{s}``         the source run unchanged on a body ({env} includes Tilt)
``train/{env}/{method}/seed{s}``           a method trained on a target variant (compare and ablate)
=========================================  ==========================================================

Compare and ablate share ``train/`` cells: the full GRPCPO cell of the ablation is the comparison's.

A cell folder holds ``model.zip`` and ``vecnormalize.pkl`` (training cells), ``eval.csv``
(periodic deterministic evaluation), ``train_episodes.csv`` (every training episode's stochastic
return, cost, length), ``progress.csv`` (the SB3 logger) and, written atomically last,
``result.json``: a cell is finished exactly when that file exists. While a process runs a cell it
holds the folder's ``.lock`` (:func:`claim_cell`).
"""

from __future__ import annotations

import json
import math
import os
import socket
import time
import warnings
import zipfile
from collections.abc import Callable, Iterator
from contextlib import contextmanager
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd
from filelock import FileLock, Timeout

from sb3_grcpo.common.costs import summarize_episodes
from sb3_grcpo.experiments.callbacks import EVAL_COLUMNS, TRAIN_COLUMNS, TrainingEpisodeRecorder, periodic_evaluation
from sb3_grcpo.experiments.config import (
    ABLATION_ARMS,
    ARM_GRPCPO_KWARGS,
    ARM_PCPO_KWARGS,
    COMPARE_METHODS,
    COST_MEASURE_ARMS,
    DEPENDENT_ARMS,
    SOURCE_VARIANT,
    MethodSettings,
    algo_parameters,
    check_budget,
    env_id,
    method_settings,
    settings_algo,
    split_env_id,
)

RESULT_FILE = "result.json"
MODEL_FILE = "model.zip"
LOCK_FILE = ".lock"
#: Seconds between checks while another process holds a cell.
LOCK_POLL_SECONDS = 5.0
#: Training episodes summarised as "the training rollouts' end" in the tables.
LAST_TRAIN_EPISODES = 20
#: Every method a train/ cell can hold.
TRAIN_METHODS: tuple[str, ...] = tuple(dict.fromkeys([*COMPARE_METHODS, *ABLATION_ARMS, *COST_MEASURE_ARMS]))


@dataclass
class Experiment:
    """The settings shared by every cell of a results folder.

    :param results_dir: where cells live
    :param budget: environment steps of a training cell (``source`` and ``train`` each have theirs)
    :param overrides: per algorithm hyperparameter overrides on top of the yml files
    :param eval_freq: steps between periodic evaluations
    :param eval_episodes: episodes per periodic evaluation
    :param final_eval_episodes: episodes of the final evaluation (the paper: 50)
    :param source_seed: which source seed the transfer methods start from
    """

    results_dir: str
    budget: int = 0
    overrides: dict[str, dict[str, Any]] = field(default_factory=dict)
    eval_freq: int = 10_000
    eval_episodes: int = 10
    final_eval_episodes: int = 50
    source_seed: int = 0

    @property
    def root(self) -> Path:
        return Path(self.results_dir)


# ------------------------------------------------------------------------------------------ ids
#: The kinds of cell, in the order the stages make them.
CELL_KINDS: tuple[str, ...] = ("source", "zero-shot", "train")


@dataclass(frozen=True)
class Cell:
    """One cell of the grid: ``{kind}/{env}/{method}/seed{seed}``, which is also its folder.

    :param kind: "source", "zero-shot" or "train"
    :param env: the env id (``HopperLongLeg-v4``)
    :param method: the trained method, ``ppo`` for a source, ``source`` for a zero-shot evaluation
    :param seed: the seed
    """

    kind: str
    env: str
    method: str
    seed: int

    def __post_init__(self) -> None:
        if self.kind not in CELL_KINDS:
            raise ValueError(f"Unknown cell kind {self.kind!r}: use one of {list(CELL_KINDS)}.")

    @classmethod
    def parse(cls, cell_id: str) -> Cell:
        """``"train/HopperLongLeg-v4/pcpo/seed0"`` -> ``Cell("train", "HopperLongLeg-v4", "pcpo", 0)``.

        :raises ValueError: when ``cell_id`` is not ``{kind}/{env}/{method}/seed{n}``
        """
        parts = cell_id.split("/")
        if len(parts) != 4 or not parts[3].startswith("seed") or not parts[3].removeprefix("seed").isdigit():
            raise ValueError(f"Malformed cell id {cell_id!r}: expected {{kind}}/{{env}}/{{method}}/seed{{n}}.")
        kind, env, method, seed = parts
        return cls(kind, env, method, int(seed.removeprefix("seed")))

    @classmethod
    def of(cls, cell: Cell | str) -> Cell:
        """``cell`` itself, or the cell a cell id names (the grid hands out ids)."""
        return cell if isinstance(cell, Cell) else cls.parse(cell)

    @property
    def id(self) -> str:
        """The cell id, e.g. ``"train/HopperLongLeg-v4/pcpo/seed0"`` (its folder under the results directory)."""
        return f"{self.kind}/{self.env}/{self.method}/seed{self.seed}"

    def __str__(self) -> str:
        return self.id

    def __fspath__(self) -> str:
        return self.id


def source_cell(robot: str, seed: int) -> Cell:
    return Cell("source", env_id(robot, SOURCE_VARIANT), "ppo", seed)


def zero_shot_cell(env: str, seed: int) -> Cell:
    return Cell("zero-shot", env, "source", seed)


def train_cell(env: str, method: str, seed: int) -> Cell:
    return Cell("train", env, method, seed)


def robot_of(env: str) -> str:
    """``"HopperLongLeg-v4"`` -> ``"Hopper"``."""
    return split_env_id(env)[0]


def cell_dir(experiment: Experiment, cell: Cell | str) -> Path:
    return experiment.root / Cell.of(cell).id


def damage(experiment: Experiment, cell: Cell | str) -> str | None:
    """What makes a cell's result unusable although ``result.json`` exists: a ``result.json`` that is not
    complete JSON, or a ``model.zip`` whose zip directory is cut off (a copy that stopped, a full disk).

    :return: the problem, or None when the files are complete (or ``result.json`` is absent)
    """
    folder = cell_dir(experiment, cell)
    try:
        json.loads((folder / RESULT_FILE).read_text())
    except FileNotFoundError:
        return None
    except (ValueError, UnicodeDecodeError) as error:
        return f"{RESULT_FILE} is not complete JSON ({error})"
    model = folder / MODEL_FILE
    if model.is_file():
        try:
            with zipfile.ZipFile(model):
                pass
        except zipfile.BadZipFile as error:
            return f"{MODEL_FILE} is not a complete zip archive ({error})"
    return None


def is_finished(experiment: Experiment, cell: Cell | str) -> bool:
    """A cell is finished when its result file exists and neither it nor the model is damaged (:func:`damage`)."""
    return (cell_dir(experiment, cell) / RESULT_FILE).is_file() and damage(experiment, cell) is None


def read_result(experiment: Experiment, cell: Cell | str) -> dict[str, Any]:
    with (cell_dir(experiment, cell) / RESULT_FILE).open() as handle:
        return json.load(handle)


def source_dir(experiment: Experiment, robot: str) -> Path:
    """The finished source run folder of ``robot`` (the zip + vecnormalize.pkl).

    :raises FileNotFoundError: when ``sb3-grcpo source`` has not produced it
    """
    cell = source_cell(robot, experiment.source_seed)
    if not is_finished(experiment, cell):
        raise FileNotFoundError(
            f"The {robot} source ({experiment.root / cell}) is missing: run "
            f"`sb3-grcpo source --robots {robot} --seeds {experiment.source_seed} --results-dir {experiment.results_dir}` "
            "first (`sb3-grcpo pipeline` does it)."
        )
    return cell_dir(experiment, cell)


# ------------------------------------------------------------------------------------------ files
def write_atomic(path: Path, text: str) -> None:
    """Write ``text`` to ``path`` through a temporary file and a rename (never a half-written file)."""
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(f".{path.name}.{os.getpid()}.tmp")
    tmp.write_text(text)
    os.replace(tmp, path)


def write_json(path: Path, data: dict[str, Any]) -> None:
    write_atomic(path, json.dumps(data, indent=1, default=_json_default))


def _json_default(value: Any) -> Any:
    if isinstance(value, (np.floating, np.integer)):
        return value.item()
    if isinstance(value, np.ndarray):
        return value.tolist()
    if isinstance(value, Path):
        return str(value)
    return str(value)


def write_csv(path: Path, frame: pd.DataFrame) -> None:
    write_atomic(path, frame.to_csv(index=False))


# ------------------------------------------------------------------------------------------ envs
def quiet_warnings() -> None:
    """Hide Gymnasium's "v4 is out of date" notice: v4 is the paper's version, chosen on purpose."""
    warnings.filterwarnings("ignore", message=".*is out of date.*")


def make_train_env(env: str, settings: MethodSettings, seed: int, normalize: bool) -> Any:
    """``make_vec_env`` (Monitor-wrapped DummyVecEnv), with VecNormalize when asked for."""
    from stable_baselines3.common.env_util import make_vec_env
    from stable_baselines3.common.vec_env import VecNormalize

    venv = make_vec_env(env, n_envs=settings.n_envs, seed=seed)
    if normalize and settings.normalize is not None:
        venv = VecNormalize(venv, **settings.normalize)
    return venv


def make_eval_env(env: str, seed: int, normalized: bool) -> Any:
    """One Monitor-wrapped env, with a frozen VecNormalize (statistics synced from the training env)."""
    from stable_baselines3.common.env_util import make_vec_env
    from stable_baselines3.common.vec_env import VecNormalize

    venv = make_vec_env(env, n_envs=1, seed=seed)
    if normalized:
        venv = VecNormalize(venv, training=False, norm_reward=False)
    return venv


# ------------------------------------------------------------------------------------------ models
def _filtered(kwargs: dict[str, Any], algo: str) -> dict[str, Any]:
    allowed = algo_parameters(algo)
    return {k: v for k, v in kwargs.items() if k in allowed}


def build_model(experiment: Experiment, env: str, method: str, seed: int) -> tuple[Any, dict[str, Any]]:
    """Build the model of a training cell.

    :return: the model and what it was built with (recorded in the result)
    :raises FileNotFoundError: when a transfer method's source is missing
    """
    from sb3_grcpo import PCPO

    if method not in TRAIN_METHODS and method != "source":
        raise ValueError(f"Unknown method {method!r}: use one of {list(TRAIN_METHODS)}.")
    settings = method_settings(settings_algo(method), env, experiment.overrides)
    info: dict[str, Any] = {}
    if settings.algo == "ppo":
        from stable_baselines3 import PPO

        kwargs = settings.kwargs
        model = PPO(settings.policy, make_train_env(env, settings, seed, True), seed=seed, verbose=0, **kwargs)
    elif method in ARM_GRPCPO_KWARGS:
        from sb3_grcpo.grpcpo import GRPCPO

        source = source_dir(experiment, robot_of(env))
        kwargs = {**settings.kwargs, **ARM_GRPCPO_KWARGS[method]}
        venv = make_train_env(env, settings, seed, normalize=False)  # the source's VecNormalize comes along
        if method == "grpcpo_random_init":
            from sb3_grcpo.common.source import read_source_data, resolve_source

            source_kwargs = read_source_data(resolve_source(source)).get("policy_kwargs", {})
            kwargs["policy_kwargs"] = dict(source_kwargs)
            model = GRPCPO(settings.policy, venv, source=None, reference_source=str(source), seed=seed, verbose=0, **kwargs)
        else:
            model = GRPCPO(settings.policy, venv, source=str(source), seed=seed, verbose=0, **kwargs)
        info["source"] = str(source)
    elif method in DEPENDENT_ARMS:
        # The same settings as GRPCPO's (grpcpo.yml, PCPO's part), from the same source, with the absolute
        # limit that delta_target stands for in the matching GRPCPO cell (in its cost measure's units).
        source = source_dir(experiment, robot_of(env))
        kwargs = {**_filtered(settings.kwargs, "pcpo"), **ARM_PCPO_KWARGS[method]}
        limit_key, limit = source_quantile_limit(experiment, env, method, seed, kwargs.get("cost_measure", "episode"))
        kwargs[limit_key] = limit
        venv = make_train_env(env, settings, seed, normalize=False)
        model = PCPO(settings.policy, venv, source=str(source), seed=seed, verbose=0, **kwargs)
        info.update(source=str(source), cost_limit_from=train_cell(env, DEPENDENT_ARMS[method], seed).id)
        info[limit_key] = limit
    else:
        kwargs = {**settings.kwargs, **ARM_PCPO_KWARGS[method]}
        model = PCPO(settings.policy, make_train_env(env, settings, seed, True), seed=seed, verbose=0, **kwargs)
        if model.cost_measure == "rate":
            info["cost_rate_limit"] = model.cost_rate_limit  # cost_limit / H unless the settings give it
    if settings.algo != "ppo":
        info["cost_measure"] = model.cost_measure
    info["algo"] = settings.algo
    # what the constructor got: the yml entry with the overrides, plus the arm's own switches
    info["hyperparams"] = {
        k: repr(v) if not isinstance(v, (int, float, str, bool, type(None))) else v for k, v in kwargs.items()
    }
    return model, info


def source_quantile_limit(experiment: Experiment, env: str, method: str, seed: int, cost_measure: str) -> tuple[str, float]:
    """The limit of a PCPO-from-the-source arm: the reference quantile at delta_target of its GRPCPO cell
    (:data:`DEPENDENT_ARMS`, same env and seed), as that cell's Phase 1 measured it.

    :param cost_measure: the arm's measure; the GRPCPO cell must have used the same one
    :return: the PCPO argument it sets (``cost_limit`` for "episode", ``cost_rate_limit`` for "rate") and its value
    :raises FileNotFoundError: when the GRPCPO cell has not finished
    :raises ValueError: when the GRPCPO cell used another cost measure (e.g. through an ``--override``)
    """
    reference_cell = train_cell(env, DEPENDENT_ARMS[method], seed)
    if not is_finished(experiment, reference_cell):
        raise FileNotFoundError(
            f"{method} needs the finished GRPCPO cell {experiment.root / reference_cell} (its reference quantile): "
            "run the stage with its default arms (it trains that GRPCPO cell first)."
        )
    result = read_result(experiment, reference_cell)
    reference_measure = result.get("cost_measure", "episode")  # cells made before the measure was recorded: episode
    if reference_measure != cost_measure:
        raise ValueError(
            f"{method} takes a {cost_measure!r} limit, but its GRPCPO cell {reference_cell} used cost_measure="
            f"{reference_measure!r}: drop the --override of cost_measure, or use a new --results-dir."
        )
    limit = float(result["grpcpo"]["reference_quantile_at_delta_target"])
    return ("cost_rate_limit" if cost_measure == "rate" else "cost_limit"), limit


def check_cell_budget(experiment: Experiment, env: str, method: str) -> None:
    """:raises ValueError: when the budget cannot hold one rollout and one full episode of this method."""
    settings = method_settings(settings_algo(method), env, experiment.overrides)
    check_budget(experiment.budget, settings, what=f"the {method} cells")


# ------------------------------------------------------------------------------------------ summaries
def summarize_training(rows: list[tuple[int, float, float, int]], last: int = LAST_TRAIN_EPISODES) -> dict[str, float]:
    """The last ``last`` training episodes (stochastic policy): mean reward, cost, length, violation shares and
    mean cost rate (:func:`~sb3_grcpo.common.costs.summarize_episodes`)."""
    if not rows:
        return {
            "n_episodes": 0,
            "mean_reward": math.nan,
            "mean_cost": math.nan,
            "mean_length": math.nan,
            "violation_rate": math.nan,
            "step_violation_rate": math.nan,
            "mean_cost_rate": math.nan,
        }
    tail = np.asarray(rows[-last:], dtype=float)
    stats = summarize_episodes(tail[:, 2], tail[:, 3], tail[:, 1])
    keys = ("mean_reward", "mean_cost", "mean_length", "violation_rate", "step_violation_rate", "mean_cost_rate")
    return {"n_episodes": int(len(rows)), **{key: stats[key] for key in keys}}


def _grpcpo_info(model: Any) -> dict[str, Any]:
    constraint = model.constraint
    risk_map = getattr(constraint, "risk_map", None)
    delta_target = float(model.delta_target)
    info: dict[str, Any] = {
        # the measure h_psi was fitted on: reference_costs and the cost limits below are in its units
        "cost_measure": str(model.cost_measure),
        "mu_ref": float(model.mu_ref),
        "sigma_ref": float(model.sigma_ref),
        "reference_costs": [float(c) for c in (model.reference_costs if model.reference_costs is not None else [])],
        "reference_lengths": [
            int(n) for n in (model.reference_lengths if getattr(model, "reference_lengths", None) is not None else [])
        ],
        "delta_target": delta_target,
        "delta_final": float(getattr(constraint, "delta_t", math.nan)),
    }
    if risk_map is not None:
        # The cost quantile that delta_target stands for, as GRPCPO's Phase 1 measured it (h_psi^-1, or
        # the Gaussian map of the no-risk-network ablation).
        info["reference_quantile_at_delta_target"] = float(risk_map.cost_quantile(delta_target))
        info["cost_limit_at_delta_min"] = float(risk_map.cost_quantile(float(model.delta_min)))
        info["cost_limit_at_delta_max"] = float(risk_map.cost_quantile(float(model.delta_max)))
        info["cost_limit_final"] = (
            float(risk_map.cost_quantile(info["delta_final"])) if math.isfinite(info["delta_final"]) else math.nan
        )
    if info["reference_costs"]:
        info["reference_empirical_median"] = float(np.median(info["reference_costs"]))
    return info


# ------------------------------------------------------------------------------------------ runners
def run_training_cell(experiment: Experiment, cell: Cell) -> None:
    """Train one source or train/ cell, evaluate it, write its files (result.json last)."""
    from stable_baselines3.common.logger import configure
    from stable_baselines3.common.vec_env import sync_envs_normalization

    kind, env, method, seed = cell.kind, cell.env, cell.method, cell.seed
    folder = cell_dir(experiment, cell)
    folder.mkdir(parents=True, exist_ok=True)
    start = time.time()
    model, info = build_model(experiment, env, "source" if kind == "source" else method, seed)
    model.set_logger(configure(str(folder), ["csv"]))
    vec_normalize = model.get_vec_normalize_env()
    eval_env = make_eval_env(env, seed + 10_000, normalized=vec_normalize is not None)
    recorder = TrainingEpisodeRecorder()
    evaluator = periodic_evaluation(eval_env, experiment.eval_freq, experiment.eval_episodes)
    model.learn(experiment.budget, callback=[recorder, evaluator])
    train_seconds = time.time() - start
    sync_envs_normalization(model.get_env(), eval_env)
    from sb3_grcpo.evaluation import evaluate_with_cost

    final = evaluate_with_cost(model, eval_env, n_eval_episodes=experiment.final_eval_episodes, deterministic=True)
    evaluator.rows.append({"timesteps": int(model.num_timesteps), **{k: float(final[k]) for k in EVAL_COLUMNS[1:]}})

    model.save(folder / "model.zip")
    if vec_normalize is not None:
        vec_normalize.save(str(folder / "vecnormalize.pkl"))
    write_csv(folder / "eval.csv", pd.DataFrame(evaluator.rows, columns=list(EVAL_COLUMNS)))
    write_csv(folder / "train_episodes.csv", pd.DataFrame(recorder.rows, columns=list(TRAIN_COLUMNS)))
    result: dict[str, Any] = {
        "cell": cell.id,
        "kind": kind,
        "env": env,
        "method": method,
        "seed": seed,
        "budget": experiment.budget,
        "timesteps": int(model.num_timesteps),
        "train_seconds": train_seconds,
        "seconds": time.time() - start,
        "final_eval": final,
        "train_last": summarize_training(recorder.rows),
        **info,
    }
    if method.startswith("grpcpo"):
        result["grpcpo"] = _grpcpo_info(model)
    write_json(folder / RESULT_FILE, result)


def run_zero_shot_cell(experiment: Experiment, cell: Cell) -> None:
    """Evaluate the source unchanged on one body: deterministic (the paper's Table I) and stochastic
    (what GRPCPO's Phase 1 and the training rollouts see)."""
    from stable_baselines3 import PPO
    from stable_baselines3.common.vec_env import VecNormalize

    from sb3_grcpo.common.source import resolve_source
    from sb3_grcpo.evaluation import evaluate_with_cost

    env, seed = cell.env, cell.seed
    start = time.time()
    checkpoint = resolve_source(source_dir(experiment, robot_of(env)))
    model = PPO.load(checkpoint.model_path, device="cpu")
    result: dict[str, Any] = {
        "cell": cell.id,
        "kind": "zero-shot",
        "env": env,
        "method": "source",
        "seed": seed,
        "source": str(checkpoint.model_path),
    }
    for mode, deterministic in (("deterministic", True), ("stochastic", False)):
        from stable_baselines3.common.env_util import make_vec_env

        venv = make_vec_env(env, n_envs=1, seed=seed + 20_000)
        if checkpoint.vec_normalize_path is not None:
            venv = VecNormalize.load(str(checkpoint.vec_normalize_path), venv)
            venv.training, venv.norm_reward = False, False
        result[mode] = evaluate_with_cost(
            model, venv, n_eval_episodes=experiment.final_eval_episodes, deterministic=deterministic
        )
    result["seconds"] = time.time() - start
    write_json(cell_dir(experiment, cell) / RESULT_FILE, result)


@contextmanager
def claim_cell(folder: Path, done: Callable[[], bool], poll_seconds: float = LOCK_POLL_SECONDS) -> Iterator[bool]:
    """Claim a cell folder for this process with a file lock (``.lock``, held through the OS, so the lock
    of a killed process is free at once): yields False when the cell is (or, after waiting for the
    process that holds it, turned out) finished, True when this process must run it.

    Two stages sharing a cell (compare and ablate), or Optuna's grid handing a running cell to a second
    worker at the end, thus never train it twice at once."""
    if done():
        yield False
        return
    folder.mkdir(parents=True, exist_ok=True)
    lock = FileLock(folder / LOCK_FILE)
    while True:
        try:
            lock.acquire(timeout=poll_seconds)
            break
        except Timeout:
            if done():
                yield False
                return
    try:
        yield not done()
    finally:
        lock.release()


def run_cell(experiment: Experiment, cell: Cell | str) -> None:
    """Run one cell unless it is finished; wait for it when another live process holds it."""
    cell = Cell.of(cell)
    with claim_cell(cell_dir(experiment, cell), lambda: is_finished(experiment, cell)) as mine:
        if not mine:
            return
        problem = damage(experiment, cell)
        if problem is not None:
            print(f"[{cell.id}] {problem}: running the cell again", flush=True)
            (cell_dir(experiment, cell) / RESULT_FILE).unlink()
        print(f"[{cell.id}] running in {socket.gethostname()}:{os.getpid()}", flush=True)
        if cell.kind == "zero-shot":
            run_zero_shot_cell(experiment, cell)
        else:
            run_training_cell(experiment, cell)
