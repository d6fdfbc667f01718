"""Build the model of a training cell from its arm (:data:`~sb3_grcpo.experiments.arms.ARMS`) alone.

The settings come from the arm's hyperparameter file (the entry for the env, with the experiment's
overrides); keys the arm's algorithm does not take are left out; the arm's switches go on top. The arm's
start says whether the policy is a fresh network or the PPO source's (whose VecNormalize statistics then
come along), and its ``limit_from`` where its absolute limit comes from.
"""

from __future__ import annotations

from typing import Any

from sb3_grcpo.common.costs import DEFAULT_COST_MEASURE
from sb3_grcpo.experiments.arms import Arm, arm
from sb3_grcpo.experiments.cells import Experiment, is_finished, read_result, robot_of, source_dir, train_cell
from sb3_grcpo.experiments.config import MethodSettings, check_budget, method_settings
from sb3_grcpo.hyperparams import algo_parameters

#: The cost measure of a GRPCPO cell that was written before cells recorded it (then always the episode's).
UNRECORDED_COST_MEASURE = "episode"


def make_train_env(env: str, settings: MethodSettings, seed: int, normalize: bool) -> Any:
    """``make_vec_env`` (Monitor-wrapped DummyVecEnv), with VecNormalize when asked for and the settings have one."""
    from stable_baselines3.common.env_util import make_vec_env
    from stable_baselines3.common.vec_env import VecNormalize

    venv = make_vec_env(env, n_envs=settings.n_envs, seed=seed)
    if normalize and settings.normalize is not None:
        venv = VecNormalize(venv, **settings.normalize)
    return venv


def arm_settings(experiment: Experiment, env: str, method: Arm) -> MethodSettings:
    """The arm's yml entry for ``env`` with the experiment's overrides."""
    return method_settings(method.settings, env, experiment.overrides, experiment.hyperparams_dir)


def build_model(experiment: Experiment, env: str, method: str, seed: int) -> tuple[Any, dict[str, Any]]:
    """Build the model of a training cell (``method`` is its arm's name).

    :return: the model and what it was built with (recorded in the result)
    :raises ValueError: on an unknown arm
    :raises FileNotFoundError: when an arm from the source lacks its source, or a dependent arm its GRPCPO cell
    """
    spec = arm(method)
    if spec.retired_in is not None:
        raise ValueError(
            f"The arm {method!r} was retired in sb3-grcpo {spec.retired_in}: its committed cells were made by an earlier "
            "version, with settings this one no longer has, so it is reported, not run. Run another of the study's arms."
        )
    settings = arm_settings(experiment, env, spec)
    allowed = algo_parameters(spec.algo)  # the settings the algorithm takes
    kwargs: dict[str, Any] = {k: v for k, v in settings.kwargs.items() if k in allowed}
    kwargs.update(spec.switches)
    info: dict[str, Any] = {}
    checkpoint: dict[str, Any] = {}
    if spec.from_source:
        source = str(source_dir(experiment, robot_of(env)))
        info["source"] = source
        venv = make_train_env(env, settings, seed, normalize=False)  # the source's VecNormalize comes along
        if spec.start == "source":
            checkpoint["source"] = source
        else:  # a fresh network of the source's shape; the source is pi_ref alone
            from sb3_grcpo.common.source import read_source_data, resolve_source

            kwargs["policy_kwargs"] = dict(read_source_data(resolve_source(source)).get("policy_kwargs", {}))
            checkpoint.update(source=None, reference_source=source)
    else:
        venv = make_train_env(env, settings, seed, normalize=True)
    if spec.limit_from is not None:
        measure = kwargs.get("cost_measure", DEFAULT_COST_MEASURE)
        limit_key, limit = source_quantile_limit(experiment, env, spec.name, seed, measure)
        kwargs[limit_key] = limit
        info.update(cost_limit_from=train_cell(env, spec.limit_from, seed).id, **{limit_key: limit})
    model = spec.model_class(settings.policy, venv, seed=seed, verbose=0, **checkpoint, **kwargs)
    if spec.algo in ("pcpo", "ppolag") and spec.limit_from is None:  # the limit of the settings, in its measure's units
        if model.cost_measure == "rate":
            info["cost_rate_limit"] = model.cost_rate_limit  # cost_limit / H unless the settings give it
        else:
            info["cost_limit"] = model.cost_limit
    if hasattr(model, "cost_measure"):
        info["cost_measure"] = model.cost_measure
    info["algo"] = spec.algo
    # what the constructor got: the yml entry with the overrides, plus the arm's own switches
    info["hyperparams"] = {
        k: repr(v) if not isinstance(v, (int, float, str, bool, type(None))) else v for k, v in kwargs.items()
    }
    return model, info


def source_quantile_limit(experiment: Experiment, env: str, method: str, seed: int, cost_measure: str) -> tuple[str, float]:
    """The limit of an arm with a ``limit_from``: the limit at delta_target of that GRPCPO cell (same env and seed),
    its Phase 1's reference quantile as its constraint applies it (never below the constraint's floor).

    :param method: the arm's name
    :param cost_measure: the arm's measure; the GRPCPO cell must have used the same one
    :return: the PCPO argument it sets (``cost_limit`` for "episode", ``cost_rate_limit`` for "rate") and its value
    :raises FileNotFoundError: when the GRPCPO cell has not finished
    :raises ValueError: when the GRPCPO cell used another cost measure (e.g. through an ``--override``)
    """
    spec = arm(method)
    if spec.limit_from is None:
        raise ValueError(f"Arm {method!r} takes its limit from its settings, not from a GRPCPO cell.")
    reference_cell = train_cell(env, spec.limit_from, seed)
    if not is_finished(experiment, reference_cell):
        raise FileNotFoundError(
            f"{spec.name} needs the finished GRPCPO cell {experiment.root / reference_cell} (its reference quantile): "
            "run the stage with its default arms (it trains that GRPCPO cell first)."
        )
    result = read_result(experiment, reference_cell)
    reference_measure = result.get("cost_measure", UNRECORDED_COST_MEASURE)
    if reference_measure != cost_measure:
        raise ValueError(
            f"{spec.name} takes a {cost_measure!r} limit, but its GRPCPO cell {reference_cell} used cost_measure="
            f"{reference_measure!r}: drop the --override of cost_measure, or use a new --results-dir."
        )
    # GRPCPO's limit at delta_target as its constraint applies it (never below its floor); a cell that did not record
    # it has the quantile itself, which a source that never incurs cost can put a hair below zero.
    grpcpo = result["grpcpo"]
    limit = max(0.0, float(grpcpo.get("cost_limit_at_delta_target", grpcpo["reference_quantile_at_delta_target"])))
    return ("cost_rate_limit" if cost_measure == "rate" else "cost_limit"), limit


def check_cell_budget(experiment: Experiment, env: str, method: str) -> None:
    """:raises ValueError: when the budget cannot hold one rollout and one full episode of this arm."""
    check_budget(experiment.budget, arm_settings(experiment, env, arm(method)), what=f"the {method} cells")
