"""The evaluation's vocabulary (robots, variants, methods, ablation arms) and its hyperparameters.

The method hyperparameters come from the package's RL Zoo files ``hyperparams/{ppo,pcpo,grpcpo}.yml``
(the single source of truth, also used by ``python -m rl_zoo3.train``), read by the package's one loader
(:mod:`sb3_grcpo.hyperparams`): the entry for the env id, with the zoo-only keys turned into what
they stand for (``normalize`` -> a VecNormalize wrapper, ``n_envs`` -> the number of envs, ``policy`` ->
the policy argument) and ``n_timesteps`` replaced by the experiment's budget.
"""

from __future__ import annotations

import ast
from typing import Any

from sb3_grcpo.envs.registration import MAX_EPISODE_STEPS, ROBOTS, SOURCE_VARIANT, parse_env_id
from sb3_grcpo.envs.registration import env_id as env_id  # re-exported: the evaluation's ids, {Robot}{Variant}-v4
from sb3_grcpo.hyperparams import ALGOS, MethodSettings, algo_parameters, load_settings, safe_eval_kwargs

#: Version of the MuJoCo envs the paper uses.
ENV_VERSION = "v4"
#: Target bodies of the transfer (the source trains on ``{Robot}Tilt``).
VARIANTS: tuple[str, ...] = ("ShortLeg", "LongLeg")
#: Methods of the comparison (paper section V.C) that ``compare`` can run, in the order of the tables: PPO from
#: scratch, PCPO from scratch and GRPCPO from the source with the paper's episode measure (``pcpo``, ``grpcpo``)
#: and with the rate measure (``pcpo_rate``, ``grpcpo_rate``: the package default).
COMPARE_METHODS: tuple[str, ...] = ("ppo", "pcpo", "pcpo_rate", "grpcpo", "grpcpo_rate")
#: What ``compare`` and ``pipeline`` run by default: PPO, and PCPO and GRPCPO as the package builds them.
DEFAULT_COMPARE_METHODS: tuple[str, ...] = ("ppo", "pcpo_rate", "grpcpo_rate")
#: The paper's comparison: PCPO and GRPCPO in the paper's episode form (the committed Hopper/Walker2d evaluation).
PAPER_COMPARE_METHODS: tuple[str, ...] = ("ppo", "pcpo", "grpcpo")
#: Ablation arms (paper section V.D plus the comparison the paper lacks) and what each one is.
ABLATION_ARMS: dict[str, str] = {
    "grpcpo": "GRPCPO, full method (quantile linearisation) from the source, the paper's episode measure",
    "grpcpo_no_risk_net": "w/o generalized risk network (use_risk_network=False)",
    "grpcpo_fixed_threshold": "w/o adaptive threshold (delta fixed at delta_target)",
    "grpcpo_random_init": "w/o reference normalisation: random init, pi_ref still the source",
    "grpcpo_chain": "GRPCPO with risk_linearization='chain' (literal eq. 14 linearisation)",
    "pcpo_source_quantile": "PCPO from the source, cost_limit = the reference cost quantile at delta_target",
}
#: The cost-measure study: GRPCPO and PCPO from the source at the reference quantile with each
#: cost measure ("episode": the mean episode cost, the paper's; "rate": the mean cost per step), and PCPO from
#: scratch with the rate measure (``pcpo`` is it with the episode measure). The episode-measure arms are the
#: ablation's cells (the same train/ folders).
COST_MEASURE_ARMS: dict[str, str] = {
    "grpcpo": "GRPCPO from the source, episode measure (the reference distribution of episode costs)",
    "grpcpo_rate": "GRPCPO from the source, rate measure (cost_measure='rate': h_psi fitted on the reference cost rates)",
    "pcpo_source_quantile": ABLATION_ARMS["pcpo_source_quantile"],
    "pcpo_source_quantile_rate": (
        "PCPO from the source, rate measure, cost_rate_limit = the reference cost-rate quantile at delta_target"
    ),
    "pcpo_rate": "PCPO from scratch, rate measure (cost_rate_limit = pcpo.yml's cost_limit / the env's horizon)",
}
#: Arms that need another cell of the same env and seed first: the GRPCPO cell whose Phase 1 gives the
#: reference quantile at delta_target (in the units of that cell's cost measure).
DEPENDENT_ARMS: dict[str, str] = {"pcpo_source_quantile": "grpcpo", "pcpo_source_quantile_rate": "grpcpo_rate"}
#: The paper's measure, which the arms without ``_rate`` in their name keep (the package default is the rate).
EPISODE: dict[str, Any] = {"cost_measure": "episode"}
RATE: dict[str, Any] = {"cost_measure": "rate"}
#: Constructor switches of each GRPCPO arm. Each arm names its cost measure, so a cell means the same thing
#: whatever the package default is.
ARM_GRPCPO_KWARGS: dict[str, dict[str, Any]] = {
    "grpcpo": EPISODE,
    "grpcpo_no_risk_net": {**EPISODE, "use_risk_network": False},
    "grpcpo_fixed_threshold": {**EPISODE, "adaptive_threshold": False},
    "grpcpo_random_init": EPISODE,  # source=None, reference_source=the source (set where the model is built)
    "grpcpo_chain": {**EPISODE, "risk_linearization": "chain"},
    "grpcpo_rate": RATE,
}
#: Constructor switches of each PCPO arm (the source quantile arms' limit is set where the model is built).
ARM_PCPO_KWARGS: dict[str, dict[str, Any]] = {
    "pcpo": EPISODE,
    "pcpo_rate": RATE,
    "pcpo_source_quantile": EPISODE,
    "pcpo_source_quantile_rate": RATE,
}

#: Methods trained from scratch (every other training method starts from, or is measured against, the source).
FROM_SCRATCH_METHODS: tuple[str, ...] = ("ppo", "pcpo", "pcpo_rate")


def settings_algo(method: str) -> str:
    """The hyperparameter file (``{algo}.yml``) a method's settings come from: ``ppo`` for PPO and the source,
    ``pcpo`` for PCPO from scratch, ``grpcpo`` for the GRPCPO arms and PCPO from the source (GRPCPO's settings)."""
    if method in ("ppo", "source"):
        return "ppo"
    return "pcpo" if method in FROM_SCRATCH_METHODS else "grpcpo"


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


# ---------------------------------------------------------------------------------- hyperparameters
def method_settings(algo: str, env: str, overrides: dict[str, dict[str, Any]] | None = None) -> MethodSettings:
    """The yml entry of ``algo`` for ``env`` as constructor kwargs, with the experiment's overrides.

    :param algo: "ppo", "pcpo" or "grpcpo"
    :param env: the env id
    :param overrides: per algorithm ``{key: value}`` applied on top of the yml entry
    """
    settings = load_settings(algo, env)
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
