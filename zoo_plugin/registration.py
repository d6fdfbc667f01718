"""``register()``: put pcpo and grpcpo into rl_zoo3 2.9.

What it changes, all in place (rl_zoo3's modules hold these objects by reference, so rebinding the
dicts would miss ``train.py``'s ``from rl_zoo3.utils import ALGOS``):

- ``rl_zoo3.utils.ALGOS``: ``pcpo`` -> :class:`sb3_grcpo.PCPO`, ``grpcpo`` -> :class:`sb3_grcpo.GRPCPO`
  (importing sb3_grcpo registers the ``{Robot}{ShortLeg,LongLeg,Tilt}-v{4,5}`` env ids);
- ``rl_zoo3.hyperparams_opt.HYPERPARAMS_SAMPLER`` / ``HYPERPARAMS_CONVERTER``: our samplers;
- ``rl_zoo3.exp_manager.EvalCallback`` / ``TrialEvalCallback``: cost-aware subclasses
  (identical behaviour on envs without ``info["cost"]``);
- ``ExperimentManager.read_hyperparameters`` is wrapped: without ``-conf``, pcpo/grpcpo (and ppo on
  this package's env ids) read this package's ``hyperparams/{algo}.yml``; for pcpo/grpcpo the keys are
  checked against the constructor, GRPCPO's ``source`` is resolved to a concrete checkpoint
  (:mod:`zoo_plugin.sources`) and the ``tuning_*`` keys set the ``-optimize`` objective — all before
  a model or env is built;
- ``sys.excepthook``: a :class:`~zoo_plugin.errors.ZooConfigError` reaching the top prints its
  message without a traceback.
"""

from __future__ import annotations

import difflib
import inspect
import os
import sys
from functools import wraps
from pathlib import Path
from typing import Any

import yaml

from zoo_plugin.errors import ZooConfigError

OUR_ALGOS = ("pcpo", "grpcpo")
# Keys ExperimentManager consumes itself before calling the constructor (rl_zoo3 2.9.2,
# ExperimentManager._preprocess_hyperparams); everything else goes to ALGOS[algo](**hyperparams).
ZOO_KEYS = frozenset(
    {
        "n_timesteps",
        "n_envs",
        "normalize",
        "env_kwargs",
        "monitor_kwargs",
        "frame_stack",
        "env_wrapper",
        "vec_env_wrapper",
        "callback",
    }
)
# Arguments ExperimentManager passes to the constructor itself (from the command line).
ZOO_ARGUMENTS = {"env": "--env", "tensorboard_log": "-tb", "seed": "--seed", "verbose": "--verbose", "device": "--device"}
# Keys the plugin takes out: the -optimize objective (zoo_plugin.callbacks.CostObjective).
TUNING_KEYS = {"tuning_cost_budget": "cost_budget", "tuning_cost_penalty": "cost_penalty"}
# Checkpoint hyperparameters the plugin resolves (zoo_plugin.sources): PCPO may fine-tune a source,
# GRPCPO needs one (or a reference_source alone, the random-initialisation ablation).
SOURCE_KEYS = {"pcpo": ("source",), "grpcpo": ("source", "reference_source")}

_registered = False


def hyperparams_folder() -> Path:
    """Where ``ppo.yml``, ``pcpo.yml`` and ``grpcpo.yml`` are: the installed copy inside the package,
    else the repository's ``hyperparams/`` (a source checkout), as rl_zoo3 itself looks them up."""
    installed = Path(__file__).resolve().parent / "hyperparams"
    return installed if installed.is_dir() else Path(__file__).resolve().parent.parent / "hyperparams"


def default_config(algo: str) -> Path:
    """This package's hyperparameter file for ``algo``."""
    return hyperparams_folder() / f"{algo}.yml"


def _load_yaml(path: str | Path) -> dict[str, Any]:
    with open(path) as file:
        return yaml.safe_load(file) or {}


def constructor_parameters(algo_class: type) -> set[str]:
    """Keyword names ``algo_class(...)`` accepts, following ``**kwargs`` up the MRO."""
    names: set[str] = set()
    for klass in algo_class.__mro__:
        init = klass.__dict__.get("__init__")
        if init is None:
            continue
        parameters = inspect.signature(init).parameters.values()
        names |= {p.name for p in parameters if p.kind in (p.POSITIONAL_OR_KEYWORD, p.KEYWORD_ONLY)}
        if not any(p.kind == p.VAR_KEYWORD for p in parameters):
            break
    return {name for name in names if name != "self" and not name.startswith("_")}


def check_hyperparameter_names(algo: str, algo_class: type, hyperparams: dict[str, Any], config: str) -> None:
    """Raise a :class:`ZooConfigError` for keys neither the zoo nor ``algo_class`` takes."""
    accepted = constructor_parameters(algo_class)
    given = set(hyperparams) - ZOO_KEYS - set(TUNING_KEYS)
    reserved = sorted(given & set(ZOO_ARGUMENTS))
    if reserved:
        flags = ", ".join(f"`{key}` ({ZOO_ARGUMENTS[key]})" for key in reserved)
        raise ZooConfigError(
            f"{algo} hyperparameters from {config} / --hyperparams set {flags}, which the zoo passes itself: "
            "remove them and use the command-line flag."
        )
    unknown = sorted(given - accepted)
    if unknown:
        hints = []
        for key in unknown:
            close = difflib.get_close_matches(key, sorted(accepted | ZOO_KEYS | set(TUNING_KEYS)), n=1)
            hints.append(f"`{key}`" + (f" (did you mean `{close[0]}`?)" if close else ""))
        raise ZooConfigError(
            f"Unknown {algo} hyperparameter(s) {', '.join(hints)} from {config} / --hyperparams. "
            f"{algo_class.__name__} takes: {', '.join(sorted(accepted - set(ZOO_ARGUMENTS)))}; "
            f"the zoo itself takes: {', '.join(sorted(ZOO_KEYS))}; the plugin: {', '.join(sorted(TUNING_KEYS))}. "
            "Fix or remove the key."
        )


def _zoo_default_config(algo: str) -> str:
    import rl_zoo3.exp_manager

    package = Path(rl_zoo3.exp_manager.__file__).parent
    root = package if (package / "hyperparams").is_dir() else package.parent
    return str(root / f"hyperparams/{algo}.yml")


def _use_package_hyperparams(manager: Any) -> None:
    """Point the zoo's default hyperparameter file at ours for pcpo/grpcpo, and for other algos
    (ppo: the source policies) on env ids our file has an entry for. ``-conf`` always wins."""
    if os.path.abspath(manager.config) != os.path.abspath(_zoo_default_config(manager.algo)):
        return
    ours = default_config(manager.algo)
    if manager.algo in OUR_ALGOS or (ours.is_file() and manager.env_name.gym_id in _load_yaml(ours)):
        manager.config = str(ours)


def _check_entry(manager: Any) -> None:
    if not manager.config.endswith((".yml", ".yaml")) or not os.path.isfile(manager.config):
        return
    entries = _load_yaml(manager.config)
    env_id = manager.env_name.gym_id
    if env_id not in entries and "default" not in entries:
        raise ZooConfigError(
            f"{manager.config} has no {manager.algo} hyperparameters for {env_id}. Pass `-conf my.yml` with an "
            f"entry `{env_id}:` (copy one from {default_config(manager.algo)}; for grpcpo it needs `source:`)."
        )


def algo_classes() -> dict[str, type]:
    """``{"pcpo": PCPO, "grpcpo": GRPCPO}`` (importing sb3_grcpo registers the env ids)."""
    from sb3_grcpo import GRPCPO, PCPO

    return {"pcpo": PCPO, "grpcpo": GRPCPO}


def _prepare(manager: Any, hyperparams: dict[str, Any], saved_hyperparams: dict[str, Any]) -> None:
    from zoo_plugin import callbacks
    from zoo_plugin.sources import resolve_source

    objective = {TUNING_KEYS[key]: float(hyperparams.pop(key)) for key in list(hyperparams) if key in TUNING_KEYS}
    try:
        callbacks.OBJECTIVE = callbacks.CostObjective(**objective)
    except ValueError as error:
        raise ZooConfigError(str(error)) from None
    if manager.algo not in OUR_ALGOS:
        return
    check_hyperparameter_names(manager.algo, algo_classes()[manager.algo], hyperparams, manager.config)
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
    resolved: dict[str, Any] = {key: source.model_path for key, source in sources.items()}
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
        resolved["vec_normalize_path"] = source.vec_normalize_path
    if manager.verbose > 0:
        print(f"{manager.algo} source checkpoints: {resolved}")
    for target in (hyperparams, saved_hyperparams):
        target.update(resolved)
    # config.yml keeps the concrete paths (saved_hyperparams is sorted by key, as the zoo writes it)
    ordered = sorted(saved_hyperparams.items())
    saved_hyperparams.clear()
    saved_hyperparams.update(ordered)


def _wrap_read_hyperparameters(read_hyperparameters: Any) -> Any:
    @wraps(read_hyperparameters)
    def wrapper(self: Any) -> tuple[dict[str, Any], dict[str, Any]]:
        _use_package_hyperparams(self)
        if self.algo in OUR_ALGOS:
            _check_entry(self)
        hyperparams, saved_hyperparams = read_hyperparameters(self)
        _prepare(self, hyperparams, saved_hyperparams)
        return hyperparams, saved_hyperparams

    wrapper._sb3_grcpo_wrapped = True  # type: ignore[attr-defined]
    return wrapper


def _install_excepthook() -> None:
    previous = sys.excepthook
    if getattr(previous, "_sb3_grcpo", False):
        return

    def excepthook(exc_type: type[BaseException], exc: BaseException, traceback: Any) -> None:
        if issubclass(exc_type, ZooConfigError) and not os.environ.get("SB3_GRCPO_TRACEBACK"):
            print(f"\nerror (sb3-grcpo): {exc}", file=sys.stderr)
            return
        previous(exc_type, exc, traceback)

    excepthook._sb3_grcpo = True  # type: ignore[attr-defined]
    sys.excepthook = excepthook


def is_registered() -> bool:
    return _registered


def install_callbacks() -> None:
    """Put the cost-aware callbacks in place of the zoo's. When ``zoo_plugin.callbacks`` is the module
    whose import pulled in rl_zoo3 (and so ran :func:`register` half-way through), it is not complete
    yet: it calls this itself on its last line."""
    import rl_zoo3.exp_manager as exp_manager

    module = sys.modules.get("zoo_plugin.callbacks")
    if module is None:
        import zoo_plugin.callbacks as module
    if not hasattr(module, "CostTrialEvalCallback"):
        return
    exp_manager.EvalCallback = module.CostEvalCallback  # type: ignore[misc]
    exp_manager.TrialEvalCallback = module.CostTrialEvalCallback  # type: ignore[misc]


def register() -> None:
    """Register pcpo and grpcpo into rl_zoo3 (idempotent; see the module docstring)."""
    global _registered
    if _registered:
        return
    import rl_zoo3.exp_manager as exp_manager
    from rl_zoo3.hyperparams_opt import HYPERPARAMS_CONVERTER, HYPERPARAMS_SAMPLER
    from rl_zoo3.utils import ALGOS

    from zoo_plugin.samplers import convert_params, sample_grpcpo_params, sample_pcpo_params

    ALGOS.update(algo_classes())
    HYPERPARAMS_SAMPLER.update(pcpo=sample_pcpo_params, grpcpo=sample_grpcpo_params)
    HYPERPARAMS_CONVERTER.update(pcpo=convert_params, grpcpo=convert_params)
    manager = exp_manager.ExperimentManager
    if not getattr(manager.read_hyperparameters, "_sb3_grcpo_wrapped", False):
        manager.read_hyperparameters = _wrap_read_hyperparameters(manager.read_hyperparameters)  # type: ignore[method-assign]
    _install_excepthook()
    _registered = True
    install_callbacks()
