"""The zoo's conventions for the ``source`` / ``reference_source`` hyperparameters, on top of the package's one
source resolver (:func:`sb3_grcpo.common.source.resolve_source`).

Conventions (``hyperparams/grpcpo.yml`` uses both):

- ``{log_folder}`` in the value is the zoo's ``-f/--log-folder`` (default ``logs``);
- a path ending in ``_latest`` that does not exist as such is the zoo run folder with the highest
  run id: ``logs/ppo/HopperTilt-v4_latest`` -> ``logs/ppo/HopperTilt-v4_3`` (the zoo's own
  ``get_latest_run_id``), which is what ``python -m rl_zoo3.train --algo ppo --env HopperTilt-v4``
  wrote last.

What remains (a PPO ``.zip``, a zoo run folder ``{env}_{id}/`` holding ``{env}.zip`` and, for a
normalised run, ``{env}/vecnormalize.pkl`` and ``{env}/config.yml``) is the core resolver's job.
"""

from __future__ import annotations

import os
from typing import Any

from sb3_grcpo.common.source import SourceCheckpoint
from sb3_grcpo.common.source import resolve_source as resolve_checkpoint
from sb3_grcpo.envs.registration import source_env_id
from zoo_plugin.errors import ZooConfigError

LATEST_SUFFIX = "_latest"
LOG_FOLDER_FIELD = "{log_folder}"


def source_command(env_id: str, log_folder: str = "logs") -> str:
    """The zoo command that trains the source policy of ``env_id`` where :func:`resolve_source` looks for it."""
    try:
        source_id = source_env_id(env_id)
    except ValueError:  # an id of another package: no conventional source
        source_id = "<the source env id>"
    folder = "" if os.path.normpath(log_folder) == "logs" else f" -f {log_folder}"
    return f"python -m rl_zoo3.train --algo ppo --env {source_id}{folder}"


def _fix_hint(env_id: str, log_folder: str, key: str) -> str:
    return (
        f"Train the source first with `{source_command(env_id, log_folder)}`, or point the hyperparameter "
        f"`{key}` at a PPO .zip or zoo run folder: `--hyperparams {key}:\"'path/to/HopperTilt-v4_1'\"` "
        f"(or edit `{key}` in the yml / your -conf file)."
    )


def _latest_run(path: str, source: Any, env_id: str, log_folder: str, key: str) -> str:
    """``{folder}/{env}_latest`` -> ``{folder}/{env}_{highest run id}`` (the zoo's own numbering)."""
    from rl_zoo3.utils import get_latest_run_id

    base = path[: -len(LATEST_SUFFIX)]
    parent, env_name = os.path.split(base)
    run_id = get_latest_run_id(parent, env_name) if os.path.isdir(parent) else 0
    if run_id == 0:
        raise ZooConfigError(
            f"The hyperparameter `{key}` is {source!r}, i.e. the latest zoo run {base}_<id>, but there is "
            f"no such run folder in {parent or '.'!r}. {_fix_hint(env_id, log_folder, key)}"
        )
    return f"{base}_{run_id}"


def resolve_source(source: Any, env_id: str, log_folder: str = "logs", key: str = "source") -> SourceCheckpoint:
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
        path = _latest_run(path, source, env_id, log_folder, key)
    try:
        return resolve_checkpoint(path)
    except (FileNotFoundError, ValueError) as error:
        raise ZooConfigError(
            f"The hyperparameter `{key}` is {source!r}: {error} {_fix_hint(env_id, log_folder, key)}"
        ) from None
