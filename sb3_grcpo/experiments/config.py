"""The evaluation's vocabulary (robots, variants, methods, ablation arms) and its hyperparameters.

The method hyperparameters come from the package's RL Zoo files ``hyperparams/{ppo,pcpo,grpcpo}.yml``
(the single source of truth, also used by ``python -m rl_zoo3.train``): the entry for the env id,
with the zoo-only keys turned into what they stand for (``normalize`` -> a VecNormalize wrapper,
``n_envs`` -> the number of envs, ``policy`` -> the policy argument) and ``n_timesteps`` replaced by
the experiment's budget.
"""

from __future__ import annotations

import ast
import inspect
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import yaml
from stable_baselines3 import PPO
from torch import nn

from sb3_grcpo.envs.registration import MAX_EPISODE_STEPS, ROBOTS

#: Version of the MuJoCo envs the paper uses.
ENV_VERSION = "v4"
#: Target bodies of the transfer (the source trains on ``{Robot}Tilt``).
VARIANTS: tuple[str, ...] = ("ShortLeg", "LongLeg")
SOURCE_VARIANT = "Tilt"
#: Methods of the comparison (paper section V.C), in the order of the tables.
COMPARE_METHODS: tuple[str, ...] = ("ppo", "pcpo", "grpcpo")
#: Ablation arms (paper section V.D plus the comparison the paper lacks) and what each one is.
ABLATION_ARMS: dict[str, str] = {
    "grpcpo": "GRPCPO, full method (quantile linearisation) from the source",
    "grpcpo_no_risk_net": "w/o generalized risk network (use_risk_network=False)",
    "grpcpo_fixed_threshold": "w/o adaptive threshold (delta fixed at delta_target)",
    "grpcpo_random_init": "w/o reference normalisation: random init, pi_ref still the source",
    "grpcpo_chain": "GRPCPO with risk_linearization='chain' (literal eq. 14 linearisation)",
    "pcpo_source_quantile": "PCPO from the source, cost_limit = the reference cost quantile at delta_target",
}
#: Arms that need another cell of the same env and seed first (the reference quantile of the full GRPCPO run).
ABLATION_DEPENDENT_ARMS: dict[str, str] = {"pcpo_source_quantile": "grpcpo"}
#: Default ablation env: the paper uses AntLongLeg-v4 (Ant is ~4.5k raw steps/s vs Hopper's ~10k here,
#: and needs far more than 150k steps to walk); HopperLongLeg-v4 is the variant with the larger body change
#: that fits the budget.
DEFAULT_ABLATION_ENV = "HopperLongLeg-v4"
#: Constructor switches of each GRPCPO arm.
ARM_GRPCPO_KWARGS: dict[str, dict[str, Any]] = {
    "grpcpo": {},
    "grpcpo_no_risk_net": {"use_risk_network": False},
    "grpcpo_fixed_threshold": {"adaptive_threshold": False},
    "grpcpo_random_init": {},  # source=None, reference_source=the source (set where the model is built)
    "grpcpo_chain": {"risk_linearization": "chain"},
}


def _hyperparams_dir() -> Path:
    """The repository's ``hyperparams/`` (a checkout or an editable install), else the copy a regular
    install ships as ``zoo_plugin/hyperparams/``."""
    repository = Path(__file__).resolve().parents[2] / "hyperparams"
    if (repository / "ppo.yml").is_file():
        return repository
    import importlib.util

    spec = importlib.util.find_spec("zoo_plugin")
    if spec is not None and spec.origin is not None:
        return Path(spec.origin).parent / "hyperparams"
    return repository


HYPERPARAMS_DIR = _hyperparams_dir()
#: Keys of a zoo entry that are not constructor arguments.
ZOO_ONLY_KEYS = ("normalize", "n_envs", "policy", "monitor_kwargs", "source", "n_timesteps", "env_wrapper", "frame_stack")


def check_robots(robots: list[str]) -> list[str]:
    """:raises ValueError: on an unknown robot, naming the allowed ones."""
    if not robots:
        raise ValueError(f"No robot given: pass --robots with one or more of {list(ROBOTS)}.")
    for robot in robots:
        if robot not in ROBOTS:
            raise ValueError(f"Unknown robot {robot!r}: use one of {list(ROBOTS)} (spelled as in the Gymnasium ids).")
    return list(dict.fromkeys(robots))


def check_variants(variants: list[str]) -> list[str]:
    """:raises ValueError: on an unknown target variant."""
    if not variants:
        raise ValueError(f"No variant given: pass --variants with one or more of {list(VARIANTS)}.")
    for variant in variants:
        if variant not in VARIANTS:
            raise ValueError(
                f"Unknown variant {variant!r}: use one of {list(VARIANTS)} (the source trains on "
                f"'{SOURCE_VARIANT}', the stock body)."
            )
    return list(dict.fromkeys(variants))


def check_methods(methods: list[str], allowed: tuple[str, ...] | list[str], what: str = "method") -> list[str]:
    """:raises ValueError: on an unknown method or ablation arm."""
    if not methods:
        raise ValueError(f"No {what} given: use one or more of {list(allowed)}.")
    for method in methods:
        if method not in allowed:
            raise ValueError(f"Unknown {what} {method!r}: use one of {list(allowed)}.")
    return list(dict.fromkeys(methods))


def check_seeds(seeds: list[int]) -> list[int]:
    """:raises ValueError: on an empty or negative seed list."""
    if not seeds or any(s < 0 for s in seeds):
        raise ValueError(f"Seeds must be one or more integers >= 0, got {seeds}: e.g. --seeds 0 1 2.")
    return list(dict.fromkeys(seeds))


def env_id(robot: str, variant: str, version: str = ENV_VERSION) -> str:
    """``{Robot}{Variant}-{version}``, e.g. ``HopperLongLeg-v4``."""
    return f"{robot}{variant}-{version}"


def split_env_id(env: str) -> tuple[str, str]:
    """``HopperLongLeg-v4`` -> ``("Hopper", "LongLeg")``.

    :raises ValueError: when the id is not one of this package's variant ids
    """
    name = env.rsplit("-", 1)[0]
    for robot in ROBOTS:
        for variant in (*VARIANTS, SOURCE_VARIANT):
            if name == f"{robot}{variant}" and env.endswith(f"-{ENV_VERSION}"):
                return robot, variant
    raise ValueError(
        f"Unknown env id {env!r}: use a target variant such as 'HopperLongLeg-v4' "
        f"({{Robot}}{{{'|'.join(VARIANTS)}}}-{ENV_VERSION}, Robot in {list(ROBOTS)})."
    )


# ---------------------------------------------------------------------------------- hyperparameters
_TORCH_NAMESPACES = {"nn": nn, "th": __import__("torch"), "torch": __import__("torch")}


def safe_eval_kwargs(text: str) -> Any:
    """Evaluate the zoo's string-valued settings such as ``"dict(net_arch=dict(pi=[256], vf=[256]))"``
    or ``"dict(activation_fn=nn.ReLU)"`` without ``eval``: literals, ``dict(...)`` calls and
    ``nn.*`` / ``th.nn.*`` attributes only.

    :raises ValueError: on anything else
    """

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
            if isinstance(target, ast.Name) and target.id in _TORCH_NAMESPACES:
                obj: Any = _TORCH_NAMESPACES[target.id]
                for part in reversed(parts):
                    obj = getattr(obj, part)
                return obj
        raise ValueError(
            f"Cannot evaluate {ast.unparse(node)!r} in hyperparameter {text!r}: only literals, dict(...) and nn.* are allowed."
        )

    return convert(ast.parse(text, mode="eval").body)


@dataclass
class MethodSettings:
    """What one algorithm is built with for one env id.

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


def load_zoo_entry(algo: str, env: str, hyperparams_dir: Path = HYPERPARAMS_DIR) -> dict[str, Any]:
    """The raw yml entry of ``env`` in ``hyperparams/{algo}.yml`` (``default`` when the id is absent).

    :raises FileNotFoundError: when the file is missing
    :raises ValueError: when the file has no entry for the env
    """
    path = hyperparams_dir / f"{algo}.yml"
    if not path.is_file():
        raise FileNotFoundError(f"Hyperparameter file {path} is missing: it ships with sb3-grcpo (reinstall the package).")
    with path.open() as handle:
        entries = yaml.safe_load(handle)
    entry = entries.get(env, entries.get("default"))
    if entry is None:
        raise ValueError(f"{path} has no entry for {env!r} (nor a 'default'): add one.")
    return dict(entry)


def algo_parameters(algo: str) -> set[str]:
    """Constructor argument names of an algorithm (GRPCPO: its own plus PCPO's)."""
    from sb3_grcpo import PCPO

    if algo == "ppo":
        classes: list[type] = [PPO]
    elif algo == "pcpo":
        classes = [PCPO]
    else:
        try:
            from sb3_grcpo.grpcpo import GRPCPO
        except ImportError:  # GRPCPO unavailable: PCPO's arguments plus the keys grpcpo.yml sets
            entry = load_zoo_entry("grpcpo", f"HopperLongLeg-{ENV_VERSION}")
            return algo_parameters("pcpo") | {k for k in entry if k not in ZOO_ONLY_KEYS}
        classes = [GRPCPO, PCPO]
    names: set[str] = set()
    for cls in classes:
        names |= {p for p in inspect.signature(cls.__init__).parameters if p not in ("self", "kwargs")}
    return names


def method_settings(algo: str, env: str, overrides: dict[str, dict[str, Any]] | None = None) -> MethodSettings:
    """The yml entry of ``algo`` for ``env`` as constructor kwargs, with the experiment's overrides.

    :param algo: "ppo", "pcpo" or "grpcpo"
    :param env: the env id
    :param overrides: per algorithm ``{key: value}`` applied on top of the yml entry
    """
    entry = load_zoo_entry(algo, env)
    normalize = entry.get("normalize", False)
    if isinstance(normalize, str):
        normalize = safe_eval_kwargs(normalize) if normalize.strip().startswith(("dict", "{")) else normalize.lower() == "true"
    normalize_kwargs: dict[str, Any] | None
    if normalize is True:
        normalize_kwargs = {}
    elif isinstance(normalize, dict):
        normalize_kwargs = dict(normalize)
    else:
        normalize_kwargs = None
    kwargs = {k: v for k, v in entry.items() if k not in ZOO_ONLY_KEYS}
    for key, value in list(kwargs.items()):
        if isinstance(value, str) and key.endswith("_kwargs"):
            kwargs[key] = safe_eval_kwargs(value)
    for key, value in (overrides or {}).get(algo, {}).items():
        kwargs[key] = value
    return MethodSettings(
        algo=algo,
        env=env,
        kwargs=kwargs,
        policy=str(entry.get("policy", "MlpPolicy")),
        n_envs=int(entry.get("n_envs", 1)),
        normalize=normalize_kwargs,
    )


def parse_overrides(items: list[str], algos: tuple[str, ...] = ("ppo", "pcpo", "grpcpo")) -> dict[str, dict[str, Any]]:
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
