"""The evaluation's vocabulary (robots, variants, seeds, env ids) and its hyperparameters; the arms are in
:mod:`sb3_grcpo.experiments.arms`.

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

from sb3_grcpo.envs.registration import MAX_EPISODE_STEPS, ROBOTS, SOURCE_VARIANT, parse_env_id
from sb3_grcpo.hyperparams import ALGOS, MethodSettings, algo_parameters, load_settings, safe_eval_kwargs

#: Version of the MuJoCo envs the paper uses.
ENV_VERSION = "v4"
#: Target bodies of the transfer (the source trains on ``{Robot}Tilt``).
VARIANTS: tuple[str, ...] = ("ShortLeg", "LongLeg")


def _check_choices(values: list[str], allowed: tuple[str, ...] | list[str], what: str, give: str, hint: str = "") -> list[str]:
    """``values`` without repeats. :raises ValueError: when empty or not all in ``allowed``, naming the allowed ones."""
    if not values:
        raise ValueError(f"No {what} given: {give} one or more of {list(allowed)}.")
    for value in values:
        if value not in allowed:
            raise ValueError(f"Unknown {what} {value!r}: use one of {list(allowed)}{hint}.")
    return list(dict.fromkeys(values))


def check_robots(robots: list[str]) -> list[str]:
    """:raises ValueError: on an unknown robot, naming the allowed ones."""
    return _check_choices(robots, ROBOTS, "robot", "pass --robots with", " (spelled as in the Gymnasium ids)")


def check_variants(variants: list[str]) -> list[str]:
    """:raises ValueError: on an unknown target variant."""
    hint = f" (the source trains on '{SOURCE_VARIANT}', the stock body)"
    return _check_choices(variants, VARIANTS, "variant", "pass --variants with", hint)


def check_methods(methods: list[str], allowed: tuple[str, ...] | list[str], what: str = "method") -> list[str]:
    """:raises ValueError: on an unknown method or ablation arm."""
    return _check_choices(methods, allowed, what, "use")


def check_seeds(seeds: list[int]) -> list[int]:
    """:raises ValueError: on an empty or negative seed list."""
    if not seeds or any(s < 0 for s in seeds):
        raise ValueError(f"Seeds must be one or more integers >= 0, got {seeds}: e.g. --seeds 0 1 2.")
    return list(dict.fromkeys(seeds))


def split_env_id(env: str) -> tuple[str, str]:
    """``HopperLongLeg-v4`` -> ``("Hopper", "LongLeg")``: an env id of the evaluation (version :data:`ENV_VERSION`).

    :raises ValueError: when the id is not one of this package's variant ids of that version
    """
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

    :param algo: "ppo", "pcpo" or "grpcpo"
    :param env: the env id
    :param overrides: per algorithm ``{key: value}`` applied on top of the yml entry
    :param hyperparams_dir: a folder of the user's own ``{algo}.yml`` files: where it holds this algorithm's file,
        that file replaces the package's (as the zoo's ``-conf`` does); None: the package's files
    """
    folder = None if hyperparams_dir is None else Path(hyperparams_dir)
    if folder is not None and not folder.is_dir():
        raise FileNotFoundError(
            f"--hyperparams {folder} is not a folder: pass a folder holding ppo.yml, pcpo.yml or grpcpo.yml."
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
