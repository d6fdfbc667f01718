"""The evaluation's vocabulary (robots, variants, tasks, seeds, env ids) and its hyperparameters; the arms are in
:mod:`sb3_grcpo.experiments.arms`.

A study trains on one kind of task (:data:`TASKS`): ``"transfer"``, the package's leg variants
``{Robot}{ShortLeg|LongLeg}-v4`` with the tilt cost (the PPO sources on ``{Robot}Tilt-v4``), or ``"velocity"``,
Safety-Gymnasium's velocity tasks on the stock bodies ``{Robot}Velocity-v4``, where every arm starts from scratch.
Both kinds name their envs ``{Robot}{target}-v4`` (:func:`task_env_id`, :func:`split_env_id`): a target body, or
:data:`VELOCITY_TARGET`.

The method hyperparameters come from the package's RL Zoo files ``hyperparams/{ppo,pcpo,grpcpo}.yml``
(the single source of truth, also used by ``python -m rl_zoo3.train``), read by the package's one loader
(:mod:`sb3_grcpo.hyperparams`): the entry for the env id, with the zoo-only keys turned into what
they stand for (``normalize`` -> a VecNormalize wrapper, ``n_envs`` -> the number of envs, ``policy`` ->
the policy argument) and ``n_timesteps`` replaced by the experiment's budget.
"""

from __future__ import annotations

import ast
from pathlib import Path
from typing import Any

from sb3_grcpo.envs.registration import (
    MAX_EPISODE_STEPS,
    ROBOTS,
    SOURCE_VARIANT,
    VELOCITY_TASK,
    env_id,
    parse_env_id,
    velocity_env_id,
)
from sb3_grcpo.envs.velocity import VELOCITY_THRESHOLDS
from sb3_grcpo.hyperparams import ALGOS, MethodSettings, algo_parameters, load_settings, safe_eval_kwargs

#: Version of the MuJoCo envs the paper uses.
ENV_VERSION = "v4"
#: Target bodies of the transfer (the source trains on ``{Robot}Tilt``).
VARIANTS: tuple[str, ...] = ("ShortLeg", "LongLeg")
#: The target of a velocity task: ``{Robot}Velocity-v4``, Safety-Gymnasium's velocity cost on the stock body.
VELOCITY_TARGET = VELOCITY_TASK
#: The kinds of task a study trains on.
TASKS: tuple[str, ...] = ("transfer", "velocity")
#: The robots of each kind of task (the velocity tasks: every robot with a velocity threshold).
TASK_ROBOTS: dict[str, tuple[str, ...]] = {"transfer": ROBOTS, "velocity": tuple(sorted(VELOCITY_THRESHOLDS))}
#: The targets of each kind of task (``--variants``): the transfer's target bodies, or the velocity task.
TASK_TARGETS: dict[str, tuple[str, ...]] = {"transfer": VARIANTS, "velocity": (VELOCITY_TARGET,)}


def _check_choices(values: list[str], allowed: tuple[str, ...] | list[str], what: str, give: str, hint: str = "") -> list[str]:
    """``values`` without repeats. :raises ValueError: when empty or not all in ``allowed``, naming the allowed ones."""
    if not values:
        raise ValueError(f"No {what} given: {give} one or more of {list(allowed)}.")
    for value in values:
        if value not in allowed:
            raise ValueError(f"Unknown {what} {value!r}: use one of {list(allowed)}{hint}.")
    return list(dict.fromkeys(values))


def _check_task(task: str) -> str:
    """:raises ValueError: on an unknown kind of task."""
    if task not in TASKS:
        raise ValueError(f"Unknown task {task!r}: use one of {list(TASKS)}.")
    return task


def check_robots(robots: list[str], task: str = "transfer") -> list[str]:
    """:param task: the kind of task (:data:`TASKS`), whose robots are allowed
    :raises ValueError: on an unknown robot, naming the allowed ones."""
    allowed = TASK_ROBOTS[_check_task(task)]
    return _check_choices(robots, allowed, "robot", "pass --robots with", " (spelled as in the Gymnasium ids)")


def check_variants(variants: list[str], task: str = "transfer") -> list[str]:
    """:param task: the kind of task (:data:`TASKS`), whose targets are allowed
    :raises ValueError: on an unknown target variant (or a target of another kind of task)."""
    if _check_task(task) == "velocity":
        hint = " (a velocity task trains on the stock body: HopperVelocity-v4)"
    else:
        hint = f" (the source trains on '{SOURCE_VARIANT}', the stock body; the velocity tasks are `sb3-grcpo velocity`'s)"
    return _check_choices(variants, TASK_TARGETS[task], "variant", "pass --variants with", hint)


def task_env_id(robot: str, target: str) -> str:
    """The evaluation's env id of a robot and a target: ``("Hopper", "LongLeg")`` -> ``"HopperLongLeg-v4"``,
    ``("Hopper", "Velocity")`` -> ``"HopperVelocity-v4"`` (version :data:`ENV_VERSION`)."""
    if target == VELOCITY_TARGET:
        return velocity_env_id(robot, ENV_VERSION)
    return env_id(robot, target, ENV_VERSION)


def check_methods(methods: list[str], allowed: tuple[str, ...] | list[str], what: str = "method") -> list[str]:
    """:raises ValueError: on an unknown method or ablation arm."""
    return _check_choices(methods, allowed, what, "use")


def check_seeds(seeds: list[int]) -> list[int]:
    """:raises ValueError: on an empty or negative seed list."""
    if not seeds or any(s < 0 for s in seeds):
        raise ValueError(f"Seeds must be one or more integers >= 0, got {seeds}: e.g. --seeds 0 1 2.")
    return list(dict.fromkeys(seeds))


def split_env_id(env: str) -> tuple[str, str]:
    """``HopperLongLeg-v4`` -> ``("Hopper", "LongLeg")``, ``HopperVelocity-v4`` -> ``("Hopper", "Velocity")``: an env
    id of the evaluation (version :data:`ENV_VERSION`), the inverse of :func:`task_env_id`.

    :raises ValueError: when the id is not one of this package's variant or velocity ids of that version
    """
    name, _, version = env.rpartition("-")
    robot = name.removesuffix(VELOCITY_TARGET)
    if robot != name and robot in VELOCITY_THRESHOLDS and version == ENV_VERSION:
        return robot, VELOCITY_TARGET
    robot, variant, version = parse_env_id(env)
    if version != ENV_VERSION:
        raise ValueError(
            f"Env id {env!r} is not one of the evaluation's: it uses {ENV_VERSION} ids such as 'HopperLongLeg-v4'."
        )
    return robot, variant


def method_settings(
    algo: str, env: str, overrides: dict[str, dict[str, Any]] | None = None, hyperparams_dir: str | Path | None = None
) -> MethodSettings:
    """The yml entry of ``algo`` for ``env`` as constructor kwargs, with the experiment's overrides.

    :param algo: "ppo", "pcpo", "grpcpo" or "ppolag"
    :param env: the env id
    :param overrides: per algorithm ``{key: value}`` applied on top of the yml entry
    :param hyperparams_dir: a folder of the user's own ``{algo}.yml`` files: where it holds this algorithm's file,
        that file replaces the package's (as the zoo's ``-conf`` does); None: the package's files
    """
    folder = None if hyperparams_dir is None else Path(hyperparams_dir)
    if folder is not None and not folder.is_dir():
        raise FileNotFoundError(
            f"--hyperparams {folder} is not a folder: pass a folder holding ppo.yml, pcpo.yml, grpcpo.yml or ppolag.yml."
        )
    own = folder is not None and (folder / f"{algo}.yml").is_file()
    settings = load_settings(algo, env, folder if own else None)
    settings.kwargs.update((overrides or {}).get(algo, {}))
    return settings


def parse_overrides(items: list[str], algos: tuple[str, ...] = ALGOS) -> dict[str, dict[str, Any]]:
    """Parse ``--override`` items: ``key=value`` (every algorithm that takes ``key``) or ``algo:key=value``.

    Values are Python literals (``256``, ``1e-3``, ``'kl'``, ``True``); anything else is kept as a string.

    :raises ValueError: on a malformed item, an unknown algorithm or a key no algorithm takes
    """
    result: dict[str, dict[str, Any]] = {algo: {} for algo in algos}
    for item in items:
        if "=" not in item:
            raise ValueError(
                f"Malformed --override {item!r}: write key=value (e.g. n_steps=256) or algo:key=value (e.g. "
                "ppo:batch_size=64)."
            )
        target, raw = item.split("=", 1)
        target_algos: tuple[str, ...] = algos
        if ":" in target:
            algo, target = target.split(":", 1)
            if algo not in algos:
                raise ValueError(f"Unknown algorithm {algo!r} in --override {item!r}: use one of {list(algos)}.")
            target_algos = (algo,)
        key = target.strip()
        if key == "cost_measure":
            raise ValueError(
                f"--override {item!r}: each arm names its cost measure (pcpo, grpcpo and the ablations: 'episode', the "
                "paper's; pcpo_rate, grpcpo_rate, pcpo_source_quantile_rate: 'rate'): pick the arm instead."
            )
        try:
            value: Any = ast.literal_eval(raw)
        except (ValueError, SyntaxError):
            value = raw
        if key.endswith("_kwargs") and isinstance(value, str):
            value = safe_eval_kwargs(value)
        taken = [algo for algo in target_algos if key in algo_parameters(algo)]
        if not taken:
            raise ValueError(f"--override {item!r}: no algorithm of {list(target_algos)} takes a {key!r} argument.")
        for algo in taken:
            result[algo][key] = value
    return result


def check_budget(budget: int, settings: MethodSettings, what: str) -> None:
    """The budget must hold one full rollout (one update) and one full-length episode.

    :raises ValueError: when it does not
    """
    n_steps = int(settings.kwargs.get("n_steps", 2048)) * settings.n_envs
    needed = max(n_steps, MAX_EPISODE_STEPS)
    if budget < needed:
        raise ValueError(
            f"--budget {budget} is too small for {what} ({settings.algo} on {settings.env}): it needs at least "
            f"{needed} steps (one rollout of n_steps * n_envs = {n_steps}, and one {MAX_EPISODE_STEPS}-step episode). "
            f"Raise --budget, or lower n_steps with --override n_steps=256."
        )
