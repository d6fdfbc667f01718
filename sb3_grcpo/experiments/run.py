"""Run one cell: train and evaluate it (or evaluate the source unchanged), write its files, ``result.json`` last.

A cell runs at most once at a time: :func:`run_cell` claims its folder with a file lock (:func:`claim_cell`)
and skips a finished cell, so stages and grid workers that share cells never train one twice.
"""

from __future__ import annotations

import os
import socket
import time
import warnings
from collections.abc import Callable, Iterator
from contextlib import contextmanager
from pathlib import Path
from typing import Any

import pandas as pd
from filelock import FileLock, Timeout

from sb3_grcpo.experiments.arms import arm
from sb3_grcpo.experiments.cells import (
    LOCK_FILE,
    MODEL_FILE,
    RESULT_FILE,
    Cell,
    Experiment,
    cell_dir,
    damage,
    is_finished,
    robot_of,
    source_dir,
)
from sb3_grcpo.experiments.files import EVAL_FILE, TRAIN_EPISODES_FILE, write_csv, write_json
from sb3_grcpo.experiments.models import build_model
from sb3_grcpo.experiments.recording import EVAL_COLUMNS, TRAIN_COLUMNS, TrainingEpisodeRecorder, periodic_evaluation
from sb3_grcpo.experiments.results import grpcpo_info, ppolag_info, summarize_training

#: Seconds between checks while another process holds a cell.
LOCK_POLL_SECONDS = 5.0
#: Seed offsets of the evaluation envs (apart from the training env's seed).
TRAINING_EVAL_SEED_OFFSET = 10_000
ZERO_SHOT_SEED_OFFSET = 20_000
STOCHASTIC_EVAL_SEED_OFFSET = 30_000


def quiet_warnings() -> None:
    """Hide Gymnasium's "v4 is out of date" notice: v4 is the paper's version, chosen on purpose."""
    warnings.filterwarnings("ignore", message=".*is out of date.*")


def run_training_cell(experiment: Experiment, cell: Cell) -> None:
    """Train one source or train/ cell, evaluate it, write its files (result.json last)."""
    from stable_baselines3.common.logger import configure
    from stable_baselines3.common.vec_env import sync_envs_normalization

    from sb3_grcpo.evaluation import evaluate_with_cost, make_eval_env

    kind, env, method, seed = cell.kind, cell.env, cell.method, cell.seed
    folder = cell_dir(experiment, cell)
    folder.mkdir(parents=True, exist_ok=True)
    start = time.time()
    model, info = build_model(experiment, env, method, seed)  # a source cell's method is its PPO arm
    model.set_logger(configure(str(folder), ["csv"]))
    vec_normalize = model.get_vec_normalize_env()
    eval_env = make_eval_env(env, seed + TRAINING_EVAL_SEED_OFFSET, normalization=vec_normalize)
    recorder = TrainingEpisodeRecorder()
    evaluator = periodic_evaluation(eval_env, experiment.eval_freq, experiment.eval_episodes)
    model.learn(experiment.budget, callback=[recorder, evaluator])
    train_seconds = time.time() - start
    sync_envs_normalization(model.get_env(), eval_env)

    final = evaluate_with_cost(model, eval_env, n_eval_episodes=experiment.final_eval_episodes, deterministic=True)
    final_stochastic = stochastic_evaluation(model, env, seed, experiment.final_eval_episodes)
    evaluator.rows.append({"timesteps": int(model.num_timesteps), **{k: float(final[k]) for k in EVAL_COLUMNS[1:]}})

    model.save(folder / MODEL_FILE)
    if vec_normalize is not None:
        vec_normalize.save(str(folder / "vecnormalize.pkl"))
    write_csv(folder / EVAL_FILE, pd.DataFrame(evaluator.rows, columns=list(EVAL_COLUMNS)))
    write_csv(folder / TRAIN_EPISODES_FILE, pd.DataFrame(recorder.rows, columns=list(TRAIN_COLUMNS)))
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
        "final_eval_stochastic": final_stochastic,
        "train_last": summarize_training(recorder.rows),
        **info,
    }
    if arm(method).algo == "grpcpo":
        result["grpcpo"] = grpcpo_info(model)
    elif arm(method).algo == "ppolag":
        result["ppolag"] = ppolag_info(model)
    write_json(folder / RESULT_FILE, result)


def stochastic_evaluation(model: Any, env: str, seed: int, n_episodes: int) -> dict[str, Any]:
    """The final evaluation of the stochastic policy, the one a constraint is on (the deterministic one is the
    paper's protocol): ``n_episodes`` on a fresh env of its own seed, with the model's observation statistics."""
    from sb3_grcpo.evaluation import evaluate_with_cost, make_eval_env

    venv = make_eval_env(env, seed + STOCHASTIC_EVAL_SEED_OFFSET, normalization=model.get_vec_normalize_env())
    return evaluate_with_cost(model, venv, n_eval_episodes=n_episodes, deterministic=False)


def run_zero_shot_cell(experiment: Experiment, cell: Cell) -> None:
    """Evaluate the source unchanged on one body: deterministic (the paper's Table I) and stochastic
    (what GRPCPO's Phase 1 and the training rollouts see)."""
    from stable_baselines3 import PPO

    from sb3_grcpo.common.source import resolve_source
    from sb3_grcpo.evaluation import evaluate_with_cost, make_eval_env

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
        venv = make_eval_env(env, seed + ZERO_SHOT_SEED_OFFSET, normalization=checkpoint.vec_normalize_path)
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
