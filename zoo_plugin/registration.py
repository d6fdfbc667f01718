"""``register()``: put pcpo and grpcpo into rl_zoo3 2.9.

rl_zoo3 has no plugin interface, so this changes a few of its objects. The registries are filled in place
(rl_zoo3's modules hold these dicts by reference: rebinding them would miss ``train.py``'s
``from rl_zoo3.utils import ALGOS``), which is how the zoo's own code adds algorithms:

- ``rl_zoo3.utils.ALGOS``: ``pcpo`` -> :class:`sb3_grcpo.PCPO`, ``grpcpo`` -> :class:`sb3_grcpo.GRPCPO`
  (importing sb3_grcpo registers the ``{Robot}{ShortLeg,LongLeg,Tilt}-v{4,5}`` env ids);
- ``rl_zoo3.hyperparams_opt.HYPERPARAMS_SAMPLER`` / ``HYPERPARAMS_CONVERTER``: our samplers.

The patches, each standing in for one zoo function (tests/test_zoo.py covers each):

1. ``ExperimentManager.read_hyperparameters`` is wrapped (:func:`read_hyperparameters`). The zoo reads
   ``-conf`` or else only its own ``hyperparams/{algo}.yml``, and has no hook between reading the
   hyperparameters and building the model. Before the zoo's reader: without ``-conf``, pcpo/grpcpo (and ppo
   on this package's env ids) read this package's files (:func:`sb3_grcpo.common.hyperparams.hyperparams_folder`).
   After it, before any model or env is built: the keys of pcpo/grpcpo are checked against the constructor,
   ``source`` / ``reference_source`` are resolved to concrete checkpoints (:mod:`zoo_plugin.sources`), and
   the ``tuning_*`` keys become the run's :class:`~zoo_plugin.callbacks.CostObjective`.
2. ``rl_zoo3.exp_manager.EvalCallback`` / ``TrialEvalCallback``, the module names that
   ``ExperimentManager.create_callbacks`` and ``ExperimentManager.objective`` build their evaluation
   callbacks from, are bound to the cost-aware ones (:func:`install_callbacks`) when a manager reads its
   hyperparameters; the trial callback with that run's objective (a closure, not a module global). The
   hyperparameters' ``callback:`` key cannot do this: it adds callbacks, while the zoo's trial value is its
   own TrialEvalCallback's ``last_mean_reward`` and ``evaluations.npz`` is its EvalCallback's.
3. ``sys.excepthook`` (Python's, not the zoo's): a :class:`~zoo_plugin.errors.ZooConfigError` reaching the top
   of ``python -m rl_zoo3.train`` prints its message without a traceback; any other exception goes to the
   previous hook. The zoo's ``train()`` catches nothing, so there is no zoo function to stand in for.
"""

from __future__ import annotations

import functools
import os
import sys
from typing import Any

from sb3_grcpo.common.hyperparams import (
    SOURCE_KEYS,
    TUNING_KEYS,
    algo_class,
    check_hyperparameter_names,
    hyperparams_file,
    read_entries,
)
from zoo_plugin.errors import ZooConfigError

OUR_ALGOS = ("pcpo", "grpcpo")


def _zoo_default_config(algo: str) -> str:
    """The file ``ExperimentManager.__init__`` falls back to without ``-conf`` (the same lookup)."""
    import rl_zoo3.exp_manager

    package = os.path.dirname(rl_zoo3.exp_manager.__file__)
    root = package if os.path.isdir(os.path.join(package, "hyperparams")) else os.path.dirname(package)
    return os.path.join(root, "hyperparams", f"{algo}.yml")


def use_package_hyperparams(manager: Any) -> None:
    """Point the zoo's default hyperparameter file at ours for pcpo/grpcpo, and for other algos
    (ppo: the source policies) on env ids our file has an entry for. ``-conf`` always wins."""
    if os.path.abspath(manager.config) != os.path.abspath(_zoo_default_config(manager.algo)):
        return
    ours = hyperparams_file(manager.algo)
    if manager.algo in OUR_ALGOS or (ours.is_file() and manager.env_name.gym_id in read_entries(ours)):
        manager.config = str(ours)


def check_entry(manager: Any) -> None:
    """The zoo's own message for a missing entry is a bare ValueError: name the file and the fix instead."""
    if not manager.config.endswith((".yml", ".yaml")) or not os.path.isfile(manager.config):
        return
    env_id = manager.env_name.gym_id
    entries = read_entries(manager.config)
    if env_id not in entries and "default" not in entries:
        raise ZooConfigError(
            f"{manager.config} has no {manager.algo} hyperparameters for {env_id}. Pass `-conf my.yml` with an "
            f"entry `{env_id}:` (copy one from {hyperparams_file(manager.algo)}; for grpcpo it needs `source:`)."
        )


def cost_objective(hyperparams: dict[str, Any]) -> Any:
    """Take the ``tuning_*`` keys out of ``hyperparams``: the run's :class:`~zoo_plugin.callbacks.CostObjective`."""
    from zoo_plugin.callbacks import CostObjective

    fields = {TUNING_KEYS[key]: float(hyperparams.pop(key)) for key in list(hyperparams) if key in TUNING_KEYS}
    try:
        return CostObjective(**fields)
    except ValueError as error:
        raise ZooConfigError(str(error)) from None


def resolve_sources(manager: Any, hyperparams: dict[str, Any], saved_hyperparams: dict[str, Any]) -> None:
    """Replace pcpo/grpcpo's ``source`` / ``reference_source`` (in both dicts) by concrete checkpoints and set
    ``vec_normalize_path`` to the statistics the env takes, checking ``normalize`` against the source run."""
    from zoo_plugin.sources import resolve_source

    source_keys = SOURCE_KEYS[manager.algo]
    if manager.continue_training:  # -i: everything, the transferred weights included, is in the zip
        for key in (*source_keys, "vec_normalize_path"):
            hyperparams.pop(key, None)
        return
    env_id = manager.env_name.gym_id
    sources = {}
    for key in source_keys:
        # GRPCPO needs a policy to measure the reference costs with: `source`, or `reference_source` alone
        # (the random-initialisation ablation); PCPO's `source` (fine-tuning) is optional
        required = manager.algo == "grpcpo" and key == "source" and hyperparams.get("reference_source") is None
        if hyperparams.get(key) is not None or required:
            sources[key] = resolve_source(hyperparams.get(key), env_id, manager.log_folder, key=key)
    # plain strings: the zoo's config.yml is a yaml.dump
    resolved: dict[str, Any] = {key: str(source.model_path) for key, source in sources.items()}
    # the checkpoint whose VecNormalize statistics the env takes: pi_ref's (as the algorithms load it)
    stats_key = "reference_source" if "reference_source" in sources else "source"
    if stats_key not in sources:
        return
    source = sources[stats_key]
    normalize = bool(hyperparams.get("normalize", False))
    if source.normalized != normalize:
        raise ZooConfigError(
            f"The `{stats_key}` {source.model_path} was trained {'with' if source.normalized else 'without'} "
            f"VecNormalize, but this run has `normalize: {normalize}`: the transferred policy would see "
            f"observations on another scale. Set `--hyperparams normalize:{source.normalized}` (or edit `normalize` "
            "in the yml) to match the source."
        )
    if hyperparams.get("vec_normalize_path") is None and source.normalized:
        if source.vec_normalize_path is None:
            raise ZooConfigError(
                f"The `{stats_key}` {source.model_path} was trained with VecNormalize, but its vecnormalize.pkl is "
                "missing (the zoo writes it beside the model as {env}/vecnormalize.pkl). Give it with "
                "`--hyperparams vec_normalize_path:\"'path/to/vecnormalize.pkl'\"`."
            )
        resolved["vec_normalize_path"] = str(source.vec_normalize_path)
    if manager.verbose > 0:
        print(f"{manager.algo} source checkpoints: {resolved}")
    for target in (hyperparams, saved_hyperparams):
        target.update(resolved)
    # config.yml keeps the concrete paths (saved_hyperparams is sorted by key, as the zoo writes it)
    ordered = sorted(saved_hyperparams.items())
    saved_hyperparams.clear()
    saved_hyperparams.update(ordered)


def prepare(manager: Any, hyperparams: dict[str, Any], saved_hyperparams: dict[str, Any]) -> Any:
    """What the plugin does with the hyperparameters the zoo read, before any model or env is built.

    :return: the run's :class:`~zoo_plugin.callbacks.CostObjective` (the ``tuning_*`` keys, taken out)
    :raises ZooConfigError: on an unknown key, a missing or mismatched source, a bad objective
    """
    objective = cost_objective(hyperparams)
    if manager.algo in OUR_ALGOS:
        try:
            check_hyperparameter_names(manager.algo, hyperparams, f"{manager.config} / --hyperparams")
        except ValueError as error:
            raise ZooConfigError(str(error)) from None
        resolve_sources(manager, hyperparams, saved_hyperparams)
    return objective


def install_callbacks(objective: Any) -> None:
    """Patch 2 (module docstring): ``rl_zoo3.exp_manager.EvalCallback`` -> :class:`~zoo_plugin.callbacks.CostEvalCallback`,
    ``TrialEvalCallback`` -> :class:`~zoo_plugin.callbacks.CostTrialEvalCallback` bound to ``objective``."""
    import rl_zoo3.exp_manager as exp_manager

    from zoo_plugin.callbacks import CostEvalCallback, CostTrialEvalCallback

    exp_manager.EvalCallback = CostEvalCallback  # type: ignore[misc]
    exp_manager.TrialEvalCallback = functools.partial(CostTrialEvalCallback, objective=objective)  # type: ignore[misc]


def read_hyperparameters(zoo_read_hyperparameters: Any) -> Any:
    """Patch 1 (module docstring): ``ExperimentManager.read_hyperparameters`` with this package's defaults,
    checks and source resolution around the zoo's own reader."""

    @functools.wraps(zoo_read_hyperparameters)
    def wrapper(self: Any) -> tuple[dict[str, Any], dict[str, Any]]:
        use_package_hyperparams(self)
        if self.algo in OUR_ALGOS:
            check_entry(self)
        hyperparams, saved_hyperparams = zoo_read_hyperparameters(self)
        install_callbacks(prepare(self, hyperparams, saved_hyperparams))
        return hyperparams, saved_hyperparams

    wrapper.zoo_read_hyperparameters = zoo_read_hyperparameters  # type: ignore[attr-defined]
    return wrapper


def excepthook(previous: Any) -> Any:
    """Patch 3 (module docstring): ``previous`` (``sys.excepthook``) that prints a ZooConfigError's message alone
    (set ``SB3_GRCPO_TRACEBACK=1`` for the traceback)."""

    def hook(exc_type: type[BaseException], exc: BaseException, traceback: Any) -> None:
        if issubclass(exc_type, ZooConfigError) and not os.environ.get("SB3_GRCPO_TRACEBACK"):
            print(f"\nerror (sb3-grcpo): {exc}", file=sys.stderr)
            return
        previous(exc_type, exc, traceback)

    hook.sb3_grcpo_previous = previous  # type: ignore[attr-defined]
    return hook


def register() -> None:
    """Register pcpo and grpcpo into rl_zoo3 (idempotent; see the module docstring)."""
    import rl_zoo3.exp_manager as exp_manager
    from rl_zoo3.hyperparams_opt import HYPERPARAMS_CONVERTER, HYPERPARAMS_SAMPLER
    from rl_zoo3.utils import ALGOS

    from zoo_plugin.samplers import convert_params, sample_grpcpo_params, sample_pcpo_params

    ALGOS.update({algo: algo_class(algo) for algo in OUR_ALGOS})
    HYPERPARAMS_SAMPLER.update(pcpo=sample_pcpo_params, grpcpo=sample_grpcpo_params)
    HYPERPARAMS_CONVERTER.update(pcpo=convert_params, grpcpo=convert_params)
    manager = exp_manager.ExperimentManager
    if not hasattr(manager.read_hyperparameters, "zoo_read_hyperparameters"):
        manager.read_hyperparameters = read_hyperparameters(manager.read_hyperparameters)  # type: ignore[method-assign]
    if not hasattr(sys.excepthook, "sb3_grcpo_previous"):
        sys.excepthook = excepthook(sys.excepthook)
