"""``register()``: put pcpo, grpcpo and ppolag into rl_zoo3 2.9.

rl_zoo3 has no plugin interface, so this changes a few of its objects. The registries are filled in place
(rl_zoo3's modules hold these dicts by reference: rebinding them would miss ``train.py``'s
``from rl_zoo3.utils import ALGOS``), which is how the zoo's own code adds algorithms:

- ``rl_zoo3.utils.ALGOS``: ``pcpo`` -> :class:`sb3_grcpo.PCPO`, ``grpcpo`` -> :class:`sb3_grcpo.GRPCPO`,
  ``ppolag`` -> :class:`sb3_grcpo.PPOLag` (importing sb3_grcpo registers the ``{Robot}{ShortLeg,LongLeg,Tilt}-v{4,5}``
  and ``{Robot}Velocity-v{4,5}`` env ids);
- ``rl_zoo3.hyperparams_opt.HYPERPARAMS_SAMPLER`` / ``HYPERPARAMS_CONVERTER``: our samplers.

The patches, each standing in for one zoo function (tests/test_zoo.py covers 1-3, tests/test_faults.py 4):

1. ``ExperimentManager.read_hyperparameters`` is wrapped (:func:`read_hyperparameters`). The zoo reads
   ``-conf`` or else only its own ``hyperparams/{algo}.yml``, and has no hook between reading the
   hyperparameters and building the model. Before the zoo's reader: without ``-conf``, pcpo/grpcpo/ppolag (and ppo
   on this package's env ids) read this package's files (:func:`sb3_grcpo.hyperparams.hyperparams_folder`).
   After it, before any model or env is built: the keys of pcpo/grpcpo/ppolag are checked against the constructor,
   ``source`` / ``reference_source`` are resolved to concrete checkpoints (:mod:`zoo_plugin.sources`), and
   the ``tuning_*`` keys become the run's :class:`~zoo_plugin.tuning.CostObjective`.
2. ``rl_zoo3.exp_manager.EvalCallback`` / ``TrialEvalCallback``, the module names that
   ``ExperimentManager.create_callbacks`` and ``ExperimentManager.objective`` build their evaluation
   callbacks from, are bound to the cost-aware ones (:func:`install_callbacks`) when a manager reads its
   hyperparameters; the trial callback with that run's objective (a closure, not a module global). The
   hyperparameters' ``callback:`` key cannot do this: it adds callbacks, while the zoo's trial value is its
   own TrialEvalCallback's ``last_mean_reward`` and ``evaluations.npz`` is its EvalCallback's.
3. ``sys.excepthook`` (Python's, not the zoo's): a :class:`~zoo_plugin.errors.ZooConfigError` reaching the top
   of ``python -m rl_zoo3.train`` prints its message without a traceback; any other exception goes to the
   previous hook. The zoo's ``train()`` catches nothing, so there is no zoo function to stand in for.
4. ``ExperimentManager.hyperparameters_optimization`` is wrapped (:func:`hyperparameters_optimization`). The
   zoo opens ``--storage`` itself: a ``.log`` journal file as it is, an RDB URL string handed to
   ``optuna.create_study`` (an ``RDBStorage`` without a heartbeat). So a killed worker's trial stayed RUNNING,
   and ``--max-total-trials`` (which counts RUNNING trials) ended the study short. Before the zoo's function,
   ``--storage`` is opened as the runner opens its own (:func:`sb3_grcpo.optuna_storage.make_storage`): a
   journal file whose last record was cut is repaired, an RDB URL gets Optuna's heartbeat
   (``SB3_GRCPO_HEARTBEAT_SECONDS``); the study's stale RUNNING trials (a dead worker's) are failed
   (:func:`~sb3_grcpo.optuna_storage.fail_stale_trials`). While the zoo's function runs,
   ``rl_zoo3.exp_manager.optuna`` (the module name it calls ``create_study`` through) is bound to a copy of
   optuna whose ``create_study`` takes that storage, so Optuna beats for RDB trials and fails stale ones before
   each trial, and ``self.objective`` runs each trial inside
   :func:`~sb3_grcpo.optuna_storage.journal_heartbeat` (a journal trial's ``heartbeat`` user attribute).
"""

from __future__ import annotations

import contextlib
import functools
import os
import sys
from collections.abc import Iterator
from typing import Any

from sb3_grcpo.hyperparams import (
    SOURCE_KEYS,
    TUNING_KEYS,
    algo_class,
    check_hyperparameter_names,
    hyperparams_file,
    read_entries,
)
from zoo_plugin.errors import ZooConfigError

OUR_ALGOS = ("pcpo", "grpcpo", "ppolag")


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
    """Take the ``tuning_*`` keys out of ``hyperparams``: the run's :class:`~zoo_plugin.tuning.CostObjective`."""
    from zoo_plugin.tuning import CostObjective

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

    :return: the run's :class:`~zoo_plugin.tuning.CostObjective` (the ``tuning_*`` keys, taken out)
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
    """Patch 2 (module docstring): ``rl_zoo3.exp_manager.EvalCallback`` -> :class:`~zoo_plugin.tuning.CostEvalCallback`,
    ``TrialEvalCallback`` -> :class:`~zoo_plugin.tuning.CostTrialEvalCallback` bound to ``objective``."""
    import rl_zoo3.exp_manager as exp_manager

    from zoo_plugin.tuning import CostEvalCallback, CostTrialEvalCallback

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


def open_tuning_storage(spec: str | None, study_name: str | None) -> Any:
    """The storage of an ``-optimize`` run's ``--storage``, opened by :func:`sb3_grcpo.optuna_storage.make_storage`
    (a ``.log`` journal file repaired when its last record was cut, an RDB URL with Optuna's heartbeat), with the
    stale RUNNING trials of the study ``study_name`` failed.

    :return: the storage; None without ``--storage`` or for one the zoo reads as neither (left to the zoo)
    :raises ZooConfigError: when the journal file is damaged before its end
    """
    import json

    import optuna
    from optuna.trial import TrialState

    from sb3_grcpo.optuna_storage import fail_stale_trials, grace_seconds, make_storage

    if spec is None or not (spec.endswith(".log") or "://" in spec):
        return None
    try:
        storage = make_storage(spec)
        study = None if study_name is None else optuna.load_study(study_name=study_name, storage=storage)
    except KeyError:  # no such study yet: the zoo creates it
        return storage
    except json.JSONDecodeError as error:
        raise ZooConfigError(
            f"The Optuna journal {spec} is damaged ({error}): it cannot be read. Move it away (or pass another "
            "--storage) and rerun; the trials it held are lost, the logs of their runs are kept."
        ) from None
    if study is not None:
        running = {t.number for t in study.get_trials(deepcopy=False, states=(TrialState.RUNNING,))}
        fail_stale_trials(study, storage)
        failed = [t.number for t in study.get_trials(deepcopy=False, states=(TrialState.FAIL,)) if t.number in running]
        if failed:
            print(
                f"Study {study_name}: failed the stale trial(s) {failed}, RUNNING without a heartbeat for more than "
                f"{grace_seconds()} s (a dead worker's).",
                flush=True,
            )
    return storage


@contextlib.contextmanager
def _bound(owner: Any, name: str, value: Any) -> Iterator[None]:
    """``owner.name`` is ``value`` inside the block; afterwards what it was (or unset, if ``owner`` only inherited it)."""
    own = vars(owner)
    missing = object()
    previous = own.get(name, missing)
    setattr(owner, name, value)
    try:
        yield
    finally:
        if previous is missing:
            delattr(owner, name)
        else:
            setattr(owner, name, previous)


def optuna_creating_studies_on(storage: Any) -> Any:
    """A copy of the ``optuna`` module whose ``create_study`` puts every study on ``storage``."""
    import types

    import optuna

    view = types.ModuleType(optuna.__name__, optuna.__doc__)
    view.__dict__.update(vars(optuna))
    view.create_study = lambda **kwargs: optuna.create_study(**{**kwargs, "storage": storage})  # type: ignore[attr-defined]
    return view


def hyperparameters_optimization(zoo_hyperparameters_optimization: Any) -> Any:
    """Patch 4 (module docstring): ``ExperimentManager.hyperparameters_optimization`` on ``--storage`` opened by
    :func:`open_tuning_storage`, each trial with a heartbeat."""

    @functools.wraps(zoo_hyperparameters_optimization)
    def wrapper(self: Any) -> None:
        storage = open_tuning_storage(self.storage, self.study_name)
        if storage is None:
            return zoo_hyperparameters_optimization(self)
        import rl_zoo3.exp_manager as exp_manager

        from sb3_grcpo.optuna_storage import journal_heartbeat

        zoo_objective = self.objective

        def objective(trial: Any) -> float:
            with journal_heartbeat(storage, trial):
                return zoo_objective(trial)

        with _bound(exp_manager, "optuna", optuna_creating_studies_on(storage)), _bound(self, "objective", objective):
            return zoo_hyperparameters_optimization(self)

    wrapper.zoo_hyperparameters_optimization = zoo_hyperparameters_optimization  # type: ignore[attr-defined]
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
    """Register pcpo, grpcpo and ppolag into rl_zoo3 (idempotent; see the module docstring)."""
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
    if not hasattr(manager.hyperparameters_optimization, "zoo_hyperparameters_optimization"):
        manager.hyperparameters_optimization = hyperparameters_optimization(  # type: ignore[method-assign]
            manager.hyperparameters_optimization
        )
    if not hasattr(sys.excepthook, "sb3_grcpo_previous"):
        sys.excepthook = excepthook(sys.excepthook)
