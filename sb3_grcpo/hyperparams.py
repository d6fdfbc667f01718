"""The one reader of the package's hyperparameter files ``hyperparams/{ppo,pcpo,grpcpo,ppolag}.yml``.

The files are RL Zoo files (``python -m rl_zoo3.train`` reads them through :mod:`zoo_plugin`) and the
settings of the experiment runner (``sb3-grcpo``, :mod:`sb3_grcpo.experiments.config`); both find them,
look up an env's entry and check its keys here. This module needs neither rl_zoo3 nor optuna.

Where the files are (:func:`hyperparams_folder`): the package data folder ``sb3_grcpo/default_hyperparams``,
found with :mod:`importlib.resources`. In the repository it is a link to the top-level ``hyperparams/``, the
files a developer edits; a build copies them into the package, so an installed package reads the same files
from the same place. A folder of the user's own (the zoo's ``-conf``, the ``folder`` argument below) overrides
them.

What an entry may hold (:func:`check_hyperparameter_names`) is one list, derived from the constructors so
that it cannot drift: the keyword arguments of ``PPO`` / ``PCPO`` / ``GRPCPO`` (``inspect.signature``,
following ``**kwargs`` up the MRO), the keys the zoo's ``ExperimentManager`` consumes itself
(:data:`ZOO_KEYS`) and the keys of the ``-optimize`` objective (:data:`TUNING_KEYS`); never the
arguments the zoo or the runner pass themselves (:data:`ZOO_ARGUMENTS`).
"""

from __future__ import annotations

import ast
import difflib
import inspect
from dataclasses import dataclass, field
from importlib import resources
from pathlib import Path
from typing import Any

import yaml

#: The package data folder of the hyperparameter files (in a checkout, a link to the top-level ``hyperparams/``).
PACKAGE_HYPERPARAMS = "default_hyperparams"
#: The algorithms with a hyperparameter file.
ALGOS: tuple[str, ...] = ("ppo", "pcpo", "grpcpo", "ppolag")
#: Keys the zoo's ExperimentManager consumes before calling the constructor (rl_zoo3 2.9.2,
#: ``ExperimentManager._preprocess_hyperparams``); every other key goes to ``ALGOS[algo](**hyperparams)``.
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
#: Constructor arguments the zoo (and the runner) pass themselves, with the zoo's command-line flag.
ZOO_ARGUMENTS: dict[str, str] = {
    "env": "--env",
    "tensorboard_log": "-tb",
    "seed": "--seed",
    "verbose": "--verbose",
    "device": "--device",
}
#: Keys of the ``-optimize`` objective (:class:`zoo_plugin.tuning.CostObjective`) -> its field names.
TUNING_KEYS: dict[str, str] = {"tuning_cost_budget": "cost_budget", "tuning_cost_penalty": "cost_penalty"}
#: Checkpoint hyperparameters: PCPO may fine-tune a ``source``; GRPCPO needs one (or a ``reference_source``
#: alone, the random-initialisation ablation).
SOURCE_KEYS: dict[str, tuple[str, ...]] = {
    "ppo": (),
    "pcpo": ("source",),
    "grpcpo": ("source", "reference_source"),
    "ppolag": (),
}


# ------------------------------------------------------------------------------------------ the files
def hyperparams_folder() -> Path:
    """The folder of the package's ``ppo.yml``, ``pcpo.yml`` and ``grpcpo.yml`` (package data, see the module
    docstring).

    :raises FileNotFoundError: when the package is installed where its data is no folder (a zip archive)
    """
    folder = resources.files("sb3_grcpo") / PACKAGE_HYPERPARAMS
    if not isinstance(folder, Path):
        raise FileNotFoundError(
            f"sb3_grcpo's hyperparameter files are not in a folder ({folder!r}): install the package unzipped "
            "(pip install sb3-grcpo), or pass a folder of your own."
        )
    return folder.resolve()  # a checkout: the repository's hyperparams/ itself, the path the zoo then prints


def hyperparams_file(algo: str, folder: Path | None = None) -> Path:
    """This package's hyperparameter file of ``algo`` (in :func:`hyperparams_folder` unless ``folder`` is given)."""
    return (hyperparams_folder() if folder is None else folder) / f"{algo}.yml"


def read_entries(path: str | Path) -> dict[str, Any]:
    """All entries of a hyperparameter file (``{env_id or "default": {key: value}}``).

    :raises FileNotFoundError: when the file is missing
    """
    path = Path(path)
    if not path.is_file():
        raise FileNotFoundError(f"Hyperparameter file {path} is missing: it ships with sb3-grcpo (reinstall the package).")
    with path.open() as handle:
        return yaml.safe_load(handle) or {}


def read_entry(algo: str, env_id: str, folder: Path | None = None) -> dict[str, Any]:
    """The entry of ``env_id`` in ``{algo}.yml``, else its ``default`` entry (as the zoo looks it up).

    :raises FileNotFoundError: when the file is missing
    :raises ValueError: when the file has no entry for the env
    """
    path = hyperparams_file(algo, folder)
    entries = read_entries(path)
    entry = entries.get(env_id, entries.get("default"))
    if entry is None:
        raise ValueError(
            f"{path} has no {algo} hyperparameters for {env_id!r} (nor a 'default'): add an entry `{env_id}:` "
            f"(copy one of {sorted(entries)[:3]}), or pass your own file with `-conf my.yml` to the zoo."
        )
    return dict(entry)


# ------------------------------------------------------------------------------------------ accepted keys
def algo_class(algo: str) -> type:
    """``ppo`` -> ``PPO``, ``trpo`` -> sb3-contrib's ``TRPO`` (PCPO's unconstrained peer, which has no file of
    its own), ``pcpo`` -> :class:`~sb3_grcpo.PCPO`, ``grpcpo`` -> :class:`~sb3_grcpo.GRPCPO`, ``ppolag`` ->
    :class:`~sb3_grcpo.PPOLag`."""
    if algo == "ppo":
        from stable_baselines3 import PPO

        return PPO
    if algo == "trpo":
        from sb3_contrib import TRPO

        return TRPO
    from sb3_grcpo import GRPCPO, PCPO, PPOLag

    classes: dict[str, type] = {"pcpo": PCPO, "grpcpo": GRPCPO, "ppolag": PPOLag}
    if algo not in classes:
        raise ValueError(f"Unknown algorithm {algo!r}: use one of {[*ALGOS, 'trpo']}.")
    return classes[algo]


def constructor_parameters(klass: type) -> set[str]:
    """Keyword names ``klass(...)`` accepts, following ``**kwargs`` up the MRO."""
    names: set[str] = set()
    for base in klass.__mro__:
        init = base.__dict__.get("__init__")
        if init is None:
            continue
        parameters = inspect.signature(init).parameters.values()
        names |= {p.name for p in parameters if p.kind in (p.POSITIONAL_OR_KEYWORD, p.KEYWORD_ONLY)}
        if not any(p.kind == p.VAR_KEYWORD for p in parameters):
            break
    return {name for name in names if name != "self" and not name.startswith("_")}


def algo_parameters(algo: str) -> set[str]:
    """Constructor argument names of ``algo`` (GRPCPO: its own plus PCPO's)."""
    return constructor_parameters(algo_class(algo))


def check_hyperparameter_names(algo: str, hyperparams: dict[str, Any], where: str) -> None:
    """Refuse keys that neither the constructor of ``algo``, the zoo nor the objective take.

    :param algo: one of :data:`ALGOS`
    :param hyperparams: an entry (after any overrides)
    :param where: where the entry comes from (for the message), e.g. the file's path
    :raises ValueError: on a key the zoo passes itself (naming its flag), or an unknown key (with the closest name)
    """
    accepted = algo_parameters(algo)
    given = set(hyperparams) - ZOO_KEYS - set(TUNING_KEYS)
    reserved = sorted(given & set(ZOO_ARGUMENTS))
    if reserved:
        flags = ", ".join(f"`{key}` ({ZOO_ARGUMENTS[key]})" for key in reserved)
        raise ValueError(
            f"{algo} hyperparameters from {where} set {flags}, which the zoo passes itself: "
            "remove them and use the command-line flag."
        )
    unknown = sorted(given - accepted)
    if unknown:
        hints = []
        for key in unknown:
            close = difflib.get_close_matches(key, sorted(accepted | ZOO_KEYS | set(TUNING_KEYS)), n=1)
            hints.append(f"`{key}`" + (f" (did you mean `{close[0]}`?)" if close else ""))
        raise ValueError(
            f"Unknown {algo} hyperparameter(s) {', '.join(hints)} from {where}. "
            f"{algo_class(algo).__name__} takes: {', '.join(sorted(accepted - set(ZOO_ARGUMENTS)))}; "
            f"the zoo itself takes: {', '.join(sorted(ZOO_KEYS))}; the plugin: {', '.join(sorted(TUNING_KEYS))}. "
            "Fix or remove the key."
        )


# ------------------------------------------------------------------------------------------ values
def safe_eval_kwargs(text: str) -> Any:
    """Evaluate the zoo's string-valued settings such as ``"dict(net_arch=dict(pi=[256], vf=[256]))"``
    or ``"dict(activation_fn=nn.ReLU)"`` without ``eval``: literals, ``dict(...)`` calls and
    ``nn.*`` / ``th.nn.*`` attributes only.

    :raises ValueError: on anything else
    """
    import torch

    namespaces = {"nn": torch.nn, "th": torch, "torch": torch}

    def convert(node: ast.AST) -> Any:
        if isinstance(node, ast.Constant):
            return node.value
        if isinstance(node, (ast.List, ast.Tuple)):
            items = [convert(e) for e in node.elts]
            return items if isinstance(node, ast.List) else tuple(items)
        if isinstance(node, ast.Dict):
            return {convert(k): convert(v) for k, v in zip(node.keys, node.values, strict=True)}  # type: ignore[arg-type]
        if isinstance(node, ast.UnaryOp) and isinstance(node.op, ast.USub):
            return -convert(node.operand)
        if isinstance(node, ast.Call) and isinstance(node.func, ast.Name) and node.func.id == "dict" and not node.args:
            return {kw.arg: convert(kw.value) for kw in node.keywords}
        if isinstance(node, ast.Attribute):
            parts = []
            target: ast.AST = node
            while isinstance(target, ast.Attribute):
                parts.append(target.attr)
                target = target.value
            if isinstance(target, ast.Name) and target.id in namespaces:
                obj: Any = namespaces[target.id]
                for part in reversed(parts):
                    obj = getattr(obj, part)
                return obj
        raise ValueError(
            f"Cannot evaluate {ast.unparse(node)!r} in hyperparameter {text!r}: only literals, dict(...) and nn.* are allowed."
        )

    return convert(ast.parse(text, mode="eval").body)


def normalize_kwargs(normalize: Any) -> dict[str, Any] | None:
    """The zoo's ``normalize`` value (``true``, ``false``, ``"dict(norm_reward=False)"`` or a dict) as VecNormalize
    keyword arguments, or None for no normalisation."""
    if isinstance(normalize, str):
        normalize = safe_eval_kwargs(normalize) if normalize.strip().startswith(("dict", "{")) else normalize.lower() == "true"
    if normalize is True:
        return {}
    return dict(normalize) if isinstance(normalize, dict) else None


@dataclass
class MethodSettings:
    """What one algorithm is built with for one env id outside the zoo (the experiment runner).

    :param algo: "ppo", "pcpo" or "grpcpo"
    :param env: the env id the entry belongs to
    :param kwargs: constructor keyword arguments
    :param policy: the policy argument
    :param n_envs: number of training envs
    :param normalize: VecNormalize keyword arguments, or None for no normalisation
    """

    algo: str
    env: str
    kwargs: dict[str, Any]
    policy: str = "MlpPolicy"
    n_envs: int = 1
    normalize: dict[str, Any] | None = field(default_factory=dict)


#: Zoo keys a :class:`MethodSettings` stands for (``n_timesteps``: the runner's budget replaces it; ``monitor_kwargs``:
#: the runner records the costs itself); the other :data:`ZOO_KEYS` only the zoo applies.
SETTINGS_ZOO_KEYS = frozenset({"n_timesteps", "n_envs", "normalize", "monitor_kwargs"})


def load_settings(algo: str, env_id: str, folder: Path | None = None) -> MethodSettings:
    """The entry of ``algo`` for ``env_id`` as constructor kwargs plus the zoo settings they come with.

    The zoo's string values (``*_kwargs``, ``normalize``) are parsed with :func:`safe_eval_kwargs`; the tuning keys
    and the checkpoint keys (:data:`SOURCE_KEYS`, whose ``{log_folder}`` convention is the zoo's; the runner passes
    its own source) are left out.

    :raises ValueError: on an unknown key, or a zoo-only key (``env_wrapper``, ``frame_stack``, ...) that a run
        outside the zoo would silently ignore
    """
    entry = read_entry(algo, env_id, folder)
    where = str(hyperparams_file(algo, folder))
    check_hyperparameter_names(algo, entry, where)
    zoo_only = sorted(set(entry) & (ZOO_KEYS - SETTINGS_ZOO_KEYS))
    if zoo_only:
        raise ValueError(
            f"{where} sets {zoo_only} for {env_id}, which only the RL Zoo applies: remove them, or train with "
            f"`python -m rl_zoo3.train --algo {algo} --env {env_id}`."
        )
    left_out = ZOO_KEYS | set(TUNING_KEYS) | set(SOURCE_KEYS[algo]) | {"policy"}
    kwargs = {key: value for key, value in entry.items() if key not in left_out}
    for key, value in kwargs.items():
        if isinstance(value, str) and key.endswith("_kwargs"):
            kwargs[key] = safe_eval_kwargs(value)
    return MethodSettings(
        algo=algo,
        env=env_id,
        kwargs=kwargs,
        policy=str(entry.get("policy", "MlpPolicy")),
        n_envs=int(entry.get("n_envs", 1)),
        normalize=normalize_kwargs(entry.get("normalize", False)),
    )
