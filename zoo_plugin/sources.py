"""Resolve GRPCPO's ``source`` hyperparameter to a concrete PPO checkpoint before the model is built.

Conventions (``hyperparams/grpcpo.yml`` uses both):

- ``{log_folder}`` in the value is the zoo's ``-f/--log-folder`` (default ``logs``);
- a path ending in ``_latest`` that does not exist as such is the zoo run folder with the highest
  run id: ``logs/ppo/HopperTilt-v4_latest`` -> ``logs/ppo/HopperTilt-v4_3`` (the zoo's own
  ``get_latest_run_id``), which is what ``python -m rl_zoo3.train --algo ppo --env HopperTilt-v4``
  wrote last.

A source is a PPO ``.zip`` or a zoo run folder ``{env}_{id}/`` holding ``{env}.zip`` and, for a
normalised run, ``{env}/vecnormalize.pkl`` and ``{env}/config.yml``.
"""

from __future__ import annotations

import os
import re
from dataclasses import dataclass
from typing import Any

import yaml

from zoo_plugin.errors import ZooConfigError

LATEST_SUFFIX = "_latest"
LOG_FOLDER_FIELD = "{log_folder}"
_VARIANT_ID = re.compile(r"^(?P<robot>Ant|HalfCheetah|Hopper|Walker2d)(?P<variant>ShortLeg|LongLeg|Tilt)-v(?P<version>\d+)$")
_RUN_FOLDER = re.compile(r"^(?P<env>.+)_(?P<run_id>\d+)$")


@dataclass(frozen=True)
class ResolvedSource:
    """A concrete source checkpoint.

    :param model_path: the PPO ``.zip``
    :param vec_normalize_path: its ``vecnormalize.pkl``, or None when the source was not normalised
    :param normalized: whether the source run used VecNormalize (from its config.yml, else from
        the presence of ``vecnormalize.pkl``)
    """

    model_path: str
    vec_normalize_path: str | None
    normalized: bool


def source_env_id(env_id: str) -> str | None:
    """The id the source policy of ``env_id`` is trained on: ``HopperShortLeg-v4`` -> ``HopperTilt-v4``
    (the original body with the tilt cost); None for ids outside this package."""
    match = _VARIANT_ID.match(env_id)
    if match is None:
        return None
    return f"{match['robot']}Tilt-v{match['version']}"


def source_command(env_id: str, log_folder: str = "logs") -> str:
    """The zoo command that trains the source policy ``resolve_source`` looks for."""
    source_id = source_env_id(env_id) or "<the source env id>"
    folder = "" if os.path.normpath(log_folder) == "logs" else f" -f {log_folder}"
    return f"python -m rl_zoo3.train --algo ppo --env {source_id}{folder}"


def _fix_hint(env_id: str, log_folder: str, key: str) -> str:
    return (
        f"Train the source first with `{source_command(env_id, log_folder)}`, or point the hyperparameter "
        f"`{key}` at a PPO .zip or zoo run folder: `--hyperparams {key}:\"'path/to/HopperTilt-v4_1'\"` "
        f"(or edit `{key}` in the yml / your -conf file)."
    )


def _source_normalized(config_path: str, vec_normalize_path: str | None) -> bool:
    if os.path.isfile(config_path):
        with open(config_path) as file:
            config: dict[str, Any] = yaml.load(file, Loader=yaml.UnsafeLoader) or {}
        return bool(config.get("normalize", False))
    return vec_normalize_path is not None


def _from_zip(model_path: str, run_env_name: str | None) -> ResolvedSource:
    folder = os.path.dirname(model_path)
    stem = os.path.splitext(os.path.basename(model_path))[0]
    # zoo layout: {run}/{env}.zip beside {run}/{env}/vecnormalize.pkl; best_model.zip shares {run}/{env}/
    stats_folders = [os.path.join(folder, stem)]
    if run_env_name is not None:
        stats_folders.append(os.path.join(folder, run_env_name))
    stats_folders.append(folder)
    for stats_folder in stats_folders:
        pkl = os.path.join(stats_folder, "vecnormalize.pkl")
        config = os.path.join(stats_folder, "config.yml")
        if os.path.isfile(pkl) or os.path.isfile(config):
            vec_normalize_path = pkl if os.path.isfile(pkl) else None
            return ResolvedSource(model_path, vec_normalize_path, _source_normalized(config, vec_normalize_path))
    return ResolvedSource(model_path, None, False)


def _run_env_name(folder: str) -> str | None:
    match = _RUN_FOLDER.match(os.path.basename(os.path.normpath(folder)))
    return match["env"] if match else None


def _from_folder(folder: str, env_id: str, log_folder: str, key: str) -> ResolvedSource:
    env_name = _run_env_name(folder)
    if env_name is not None and os.path.isfile(os.path.join(folder, f"{env_name}.zip")):
        return _from_zip(os.path.join(folder, f"{env_name}.zip"), env_name)
    zips = sorted(name for name in os.listdir(folder) if name.endswith(".zip"))
    if len(zips) == 1:
        return _from_zip(os.path.join(folder, zips[0]), env_name)
    expected = f"{folder}/{env_name}.zip" if env_name else f"one .zip in {folder}"
    found = f"it holds {len(zips)} .zip files: {zips}" if zips else "it holds no .zip"
    raise ZooConfigError(
        f"The `{key}` folder {folder!r} has no model: expected {expected} (the zoo writes it when training "
        f"ends; a run that is still training or crashed has none), but {found}. {_fix_hint(env_id, log_folder, key)}"
    )


def resolve_source(source: Any, env_id: str, log_folder: str = "logs", key: str = "source") -> ResolvedSource:
    """Turn the ``source`` (or ``reference_source``) hyperparameter into a concrete checkpoint.

    :param source: a PPO ``.zip`` path (``.zip`` may be left out), a zoo run folder, or
        ``<folder>/<env>_latest``; ``{log_folder}`` in it is replaced by ``log_folder``
    :param env_id: the target env id (for the error messages)
    :param log_folder: the zoo's ``-f`` log folder
    :param key: the hyperparameter's name (for the error messages)
    :return: the checkpoint, its VecNormalize statistics and whether the source was normalised
    :raises ZooConfigError: no source, a path that does not exist, a folder without a model
    """
    if source is None or (isinstance(source, str) and source.strip() == ""):
        raise ZooConfigError(
            f"GRPCPO on {env_id} needs a source policy, but the hyperparameter `{key}` is not set. "
            + _fix_hint(env_id, log_folder, key)
        )
    if not isinstance(source, (str, os.PathLike)):
        raise ZooConfigError(f"The hyperparameter `{key}` must be a path string, got {source!r} ({type(source).__name__}).")
    path = os.fspath(source).replace(LOG_FOLDER_FIELD, log_folder)

    if not os.path.exists(path) and path.endswith(LATEST_SUFFIX):
        from rl_zoo3.utils import get_latest_run_id

        base = path[: -len(LATEST_SUFFIX)]
        parent, env_name = os.path.split(base)
        run_id = get_latest_run_id(parent, env_name) if os.path.isdir(parent) else 0
        if run_id == 0:
            raise ZooConfigError(
                f"The hyperparameter `{key}` is {source!r}, i.e. the latest zoo run {base}_<id>, but there is "
                f"no such run folder in {parent or '.'!r}. {_fix_hint(env_id, log_folder, key)}"
            )
        path = f"{base}_{run_id}"
    if not path.endswith(".zip") and os.path.isfile(f"{path}.zip"):
        # SB3's own convention (save/load without the suffix); in the zoo layout {run}/{env} is also
        # the statistics folder beside {run}/{env}.zip, so the zip wins
        path = f"{path}.zip"
    if os.path.isdir(path):
        return _from_folder(path, env_id, log_folder, key)
    if os.path.isfile(path):
        if not path.endswith(".zip"):
            raise ZooConfigError(f"The `{key}` {path!r} is not a .zip model file. {_fix_hint(env_id, log_folder, key)}")
        return _from_zip(path, _run_env_name(os.path.dirname(path)))
    raise ZooConfigError(
        f"The hyperparameter `{key}` is {source!r}, and {path!r} does not exist (relative paths are "
        f"relative to the current folder {os.getcwd()!r}). {_fix_hint(env_id, log_folder, key)}"
    )
