"""Finding, checking and loading a PPO source checkpoint (a zip, or a run folder with its VecNormalize)."""

import warnings
import zipfile
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import yaml
from gymnasium import spaces
from stable_baselines3 import PPO
from stable_baselines3.common.base_class import BaseAlgorithm
from stable_baselines3.common.env_util import is_wrapped
from stable_baselines3.common.monitor import Monitor
from stable_baselines3.common.policies import ActorCriticPolicy
from stable_baselines3.common.save_util import load_from_zip_file
from stable_baselines3.common.type_aliases import GymEnv
from stable_baselines3.common.vec_env import DummyVecEnv, VecEnv, VecNormalize, unwrap_vec_normalize
from torch import nn

VEC_NORMALIZE_FILE = "vecnormalize.pkl"
#: The hyperparameters the zoo saves beside a run's statistics (``{run}/{env}/config.yml``).
ZOO_CONFIG_FILE = "config.yml"


@dataclass(frozen=True)
class SourceCheckpoint:
    """
    A PPO checkpoint located on disk.

    :param model_path: the SB3 zip
    :param vec_normalize_path: its ``vecnormalize.pkl`` (None when the source ran without one)
    :param normalized: whether the source run used VecNormalize: what the zoo's ``config.yml`` beside it says,
        else whether a ``vecnormalize.pkl`` was found (None: decide from ``vec_normalize_path``)
    """

    model_path: Path
    vec_normalize_path: Path | None
    normalized: bool | None = None

    def __post_init__(self) -> None:
        if self.normalized is None:
            object.__setattr__(self, "normalized", self.vec_normalize_path is not None)


def zoo_run_env(folder: Path) -> str | None:
    """The env id of an RL Zoo run folder ``{env}_{run_id}`` (``HopperTilt-v4_3`` -> ``HopperTilt-v4``), else None."""
    env, _, run_id = folder.name.rpartition("_")
    return env if env and run_id.isdigit() else None


def _folder_model(folder: Path) -> Path:
    """The model zip of a run folder: the zoo's final model ``{env}.zip`` in ``{env}_{id}/``, else its only zip."""
    env = zoo_run_env(folder)
    if env is not None and (folder / f"{env}.zip").is_file():
        return folder / f"{env}.zip"
    zips = sorted(folder.glob("*.zip"))
    if len(zips) == 1:
        return zips[0]
    expected = f"{folder / env}.zip" if env else f"one .zip in {folder}"
    found = f"it holds {len(zips)} .zip files: {[z.name for z in zips]}" if zips else "it holds no .zip"
    raise FileNotFoundError(
        f"The source folder {folder} holds no single model zip: expected {expected} (the zoo writes it when training "
        f"ends; a run that is still training or crashed has none), but {found}. Point `source` at the PPO zip itself, "
        "or at a run folder with one zip (e.g. the zoo's logs/ppo/HopperTilt-v4_1)."
    )


def _source_normalized(config_path: Path) -> bool:
    # the zoo dumps an OrderedDict with python tags; rl_zoo3.utils.get_saved_hyperparams reads it the same way
    with config_path.open() as file:
        config: dict[str, Any] = yaml.load(file, Loader=yaml.UnsafeLoader) or {}
    return bool(config.get("normalize", False))


def _find_statistics(model_path: Path) -> SourceCheckpoint:
    """The VecNormalize statistics beside a model: ``{run}/{stem}/`` (the zoo's ``{env}.zip`` + ``{env}/``), the run's
    ``{env}/`` (the zoo's ``best_model.zip``), then the zip's own folder (``sb3-grcpo source`` cells)."""
    folder = model_path.parent
    env = zoo_run_env(folder)
    candidates = [folder / model_path.stem, *([folder / env] if env else []), folder]
    for stats_folder in candidates:
        pkl, config = stats_folder / VEC_NORMALIZE_FILE, stats_folder / ZOO_CONFIG_FILE
        if pkl.is_file() or config.is_file():
            vec_normalize_path = pkl if pkl.is_file() else None
            normalized = _source_normalized(config) if config.is_file() else vec_normalize_path is not None
            return SourceCheckpoint(model_path, vec_normalize_path, normalized)
    return SourceCheckpoint(model_path, None)


def resolve_source(source: str | Path, vec_normalize_path: str | Path | None = None) -> SourceCheckpoint:
    """
    Locate a PPO source: a zip file, or a run folder holding the zip and (optionally) ``vecnormalize.pkl``,
    including the RL Zoo layout ``logs/ppo/{env}_{id}/{env}.zip`` + ``{env}/vecnormalize.pkl`` + ``{env}/config.yml``.
    The one resolver of the package: :class:`~sb3_grcpo.PCPO` / GRPCPO, the experiment runner and the zoo plugin
    (which first expands its ``{log_folder}`` and ``_latest`` conventions, :mod:`zoo_plugin.sources`) use it.

    :param source: the zip path (".zip" may be left out: SB3's own convention) or the run folder
    :param vec_normalize_path: explicit VecNormalize statistics; found next to the zip when None
    :raises FileNotFoundError: when nothing loadable is there
    :raises ValueError: when the file is not a zip
    """
    path = Path(source).expanduser()
    if path.suffix != ".zip" and path.with_name(f"{path.name}.zip").is_file():
        # in the zoo layout {run}/{env} is also the statistics folder beside {run}/{env}.zip, so the zip wins
        path = path.with_name(f"{path.name}.zip")
    if path.is_dir():
        model_path = _folder_model(path)
    elif path.is_file():
        if path.suffix != ".zip" and not zipfile.is_zipfile(path):
            raise ValueError(f"The source {path} is not a .zip model file: pass the .zip that `PPO.save` wrote.")
        model_path = path
    else:
        raise FileNotFoundError(
            f"The source checkpoint {path} does not exist (relative paths are relative to the current folder "
            f"{Path.cwd()}). Train one first, e.g. `python -m rl_zoo3.train --algo ppo --env HopperTilt-v4` or "
            "`sb3-grcpo source`, and pass its zip or run folder."
        )
    if vec_normalize_path is None:
        return _find_statistics(model_path)
    vec_path = Path(vec_normalize_path).expanduser()
    if not vec_path.is_file():
        raise FileNotFoundError(f"vec_normalize_path {vec_path} does not exist.")
    return SourceCheckpoint(model_path, vec_path, True)


def read_source_data(checkpoint: SourceCheckpoint) -> dict[str, Any]:
    """
    Read a checkpoint's saved hyperparameters and check that it holds an actor-critic policy
    (PPO, or A2C / TRPO with the same policy class) without building the model.

    :raises ValueError: when the file is not an SB3 zip or its policy is not PPO-compatible
    """
    path = checkpoint.model_path
    if not zipfile.is_zipfile(path):
        raise ValueError(f"{path} is not an SB3 checkpoint (not a zip file): pass the .zip that `PPO.save` wrote.")
    with zipfile.ZipFile(path) as archive:
        if "data" not in archive.namelist():
            raise ValueError(
                f"{path} is a zip but not an SB3 checkpoint (no 'data' entry): pass the .zip that `PPO.save` wrote."
            )
    data, _, _ = load_from_zip_file(path, device="cpu", print_system_info=False)
    policy_class = data.get("policy_class")
    if not (isinstance(policy_class, type) and issubclass(policy_class, ActorCriticPolicy)):
        raise ValueError(
            f"{path} holds a {getattr(policy_class, '__name__', policy_class)} policy, not PPO's ActorCriticPolicy: "
            "GRPCPO fine-tunes a PPO actor-critic; train the source with PPO."
        )
    return data


def load_source_model(checkpoint: SourceCheckpoint, device: str = "cpu") -> PPO:
    """Load the checkpoint as a PPO model (no env attached)."""
    read_source_data(checkpoint)
    return PPO.load(checkpoint.model_path, device=device)


def check_spaces(source: BaseAlgorithm, observation_space: spaces.Space, action_space: spaces.Space, where: str) -> None:
    """
    :raises ValueError: when the source policy cannot run in the target env (spaces differ)
    """
    for name, theirs, ours in (
        ("observation", source.observation_space, observation_space),
        ("action", source.action_space, action_space),
    ):
        same = type(theirs) is type(ours) and theirs.shape == ours.shape
        if same and isinstance(ours, spaces.Box):
            same = bool((theirs.low == ours.low).all() and (theirs.high == ours.high).all())
        if not same:
            raise ValueError(
                f"The source checkpoint's {name} space {theirs} differs from the target env's {ours} ({where}): "
                "the transferred policy cannot run there. Use a target variant of the robot the source was trained on "
                "(e.g. HopperTilt-v4 -> HopperShortLeg-v4)."
            )


def source_policy_kwargs(source_model: PPO, requested: dict[str, Any] | None) -> dict[str, Any]:
    """The checkpoint's ``policy_kwargs`` (net_arch, activation, log_std_init, ortho_init ...), which the
    fine-tuned policy must reproduce; conflicting requested ones are ignored with a warning."""
    policy_kwargs = dict(source_model.policy_kwargs)
    if requested and any(policy_kwargs.get(k) != v for k, v in requested.items()):
        warnings.warn(
            f"policy_kwargs {requested} are ignored: the network must match the source checkpoint's {policy_kwargs}.",
            stacklevel=3,
        )
    return policy_kwargs


def wrap_target_env(env: GymEnv | str, source_model: BaseAlgorithm, vec_normalize_path: Path | None, where: str) -> VecEnv:
    """
    The target env as a VecEnv (Monitor-wrapped), checked against the source's spaces, carrying the
    source's VecNormalize statistics when it has them: a VecNormalize already in ``env`` (e.g. the
    zoo's ``normalize: true``) gets the source's statistics, otherwise one is added.

    :param env: an env id, a gym.Env or a VecEnv
    :param source_model: the loaded source (or a model built from its spaces)
    :param vec_normalize_path: the source's ``vecnormalize.pkl`` or None
    :param where: the checkpoint's name, for error messages
    """
    if isinstance(env, str):
        import gymnasium as gym

        env = Monitor(gym.make(env))
    # what SB3's (private) BaseAlgorithm._wrap_env does for a vector-observation env, with public parts
    if not isinstance(env, VecEnv):
        monitored = env if is_wrapped(env, Monitor) else Monitor(env)
        env = DummyVecEnv([lambda: monitored])
    venv: VecEnv = env
    check_spaces(source_model, venv.observation_space, venv.action_space, where=where)
    if vec_normalize_path is None:
        return venv
    existing = unwrap_vec_normalize(venv)
    loaded = VecNormalize.load(str(vec_normalize_path), venv if existing is None else existing.venv)
    if existing is None:
        return loaded
    existing.obs_rms, existing.ret_rms = loaded.obs_rms, loaded.ret_rms
    existing.clip_obs, existing.clip_reward, existing.epsilon = loaded.clip_obs, loaded.clip_reward, loaded.epsilon
    return venv


def copy_source_weights(policy: nn.Module, source_model: PPO, where: str) -> None:
    """
    Copy the source's actor and reward critic into ``policy`` (everything but the cost critic).

    :raises ValueError: when the networks do not match
    """
    result = policy.load_state_dict(source_model.policy.state_dict(), strict=False)
    missing = [key for key in result.missing_keys if not key.startswith("cost_value_net.")]
    if result.unexpected_keys or missing:
        raise ValueError(
            f"The source checkpoint {where} does not fit this policy (missing {missing}, unexpected "
            f"{list(result.unexpected_keys)}): train the source with PPO's MlpPolicy."
        )
