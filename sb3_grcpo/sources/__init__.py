"""Trained PPO sources that ship with the package, ready for :meth:`~sb3_grcpo.grpcpo.grpcpo.GRPCPO.load_source`.

Each source is a folder of package data named after the env it was trained on, holding the policy
(``model.zip``, an SB3 checkpoint whose optimizer state is reset: the weights only) and its VecNormalize
statistics (``vecnormalize.pkl``). One ships:

- ``HopperTilt-v4``: PPO on the stock Hopper with the tilt cost, 400k steps of ``hyperparams/ppo.yml``
  ([256, 256] networks), seed 0; deterministic return 3341 and 31 tilted steps per 1000-step episode on its own body.

::

    from sb3_grcpo import GRPCPO, sources

    model = GRPCPO.load_source(sources.path("HopperTilt-v4"), env="HopperLongLeg-v4")

``sb3-grcpo export-source HopperTilt-v4 -o ppo_hopper.zip`` writes the same source as a zip of your own
(:func:`export`). The statistics are a pickle, as SB3's ``VecNormalize.load`` reads them: load only sources you trust.
"""

from __future__ import annotations

import io
import shutil
import zipfile
from pathlib import Path

from sb3_grcpo.common.source import VEC_NORMALIZE_FILE

__all__ = ["MODEL_FILE", "available", "export", "path", "strip_optimizer_state"]

#: The policy's file in a shipped source's folder.
MODEL_FILE = "model.zip"
#: The SB3 checkpoint entry that holds the optimizer's state dict.
OPTIMIZER_ENTRY = "policy.optimizer.pth"
_ROOT = Path(__file__).resolve().parent


def available() -> list[str]:
    """The env ids of the shipped sources, sorted."""
    return sorted(p.name for p in _ROOT.iterdir() if (p / MODEL_FILE).is_file())


def path(env_id: str) -> Path:
    """The folder of a shipped source: ``model.zip`` and ``vecnormalize.pkl``, a run folder that
    :meth:`~sb3_grcpo.grpcpo.grpcpo.GRPCPO.load_source` (and ``PCPO(..., source=...)``) accepts as it is.

    :param env_id: the env the source was trained on, one of :func:`available`
    :return: the folder, inside the installed package
    :raises ValueError: when no source for ``env_id`` ships
    """
    folder = _ROOT / env_id
    if not (folder / MODEL_FILE).is_file() or not (folder / VEC_NORMALIZE_FILE).is_file():
        raise ValueError(
            f"No shipped source for {env_id!r}: the package ships {available()}. Train one for another env with "
            "`sb3-grcpo source` or `python -m rl_zoo3.train --algo ppo --env ENV_ID`."
        )
    return folder


def export(env_id: str, out: str | Path) -> tuple[Path, Path]:
    """Write a shipped source as ``out`` (the policy zip) and ``<out without .zip>/vecnormalize.pkl``, the
    layout :func:`~sb3_grcpo.common.source.resolve_source` reads: ``GRPCPO.load_source(out)`` then loads both.
    Existing files there are replaced.

    :param env_id: one of :func:`available`
    :param out: the zip to write; ".zip" is added when missing
    :return: the zip's path and the statistics' path
    :raises ValueError: when no source for ``env_id`` ships
    """
    folder = path(env_id)
    model = Path(out).expanduser()
    if model.suffix != ".zip":
        model = model.with_name(f"{model.name}.zip")
    statistics = model.with_suffix("") / VEC_NORMALIZE_FILE
    statistics.parent.mkdir(parents=True, exist_ok=True)
    shutil.copyfile(folder / MODEL_FILE, model)
    shutil.copyfile(folder / VEC_NORMALIZE_FILE, statistics)
    return model, statistics


def strip_optimizer_state(checkpoint: str | Path, out: str | Path) -> Path:
    """Write a copy of an SB3 checkpoint whose optimizer state is that of a fresh optimizer (its parameter groups
    kept, Adam's moment estimates dropped): ``PPO.load`` reads it, the policy's weights and every other entry are the
    original's bytes, and the file is about a third of the size. Fine-tuning (GRPCPO, PCPO from a source) builds its
    own optimizer, so it behaves the same from either file. The copy is deflated, with the original's entry dates.

    :param checkpoint: the zip that ``model.save`` wrote
    :param out: the zip to write (not ``checkpoint`` itself)
    :return: ``out``
    :raises ValueError: when ``checkpoint`` is not an SB3 checkpoint with an optimizer state, or ``out`` is it
    """
    import torch

    source, target = Path(checkpoint), Path(out)
    if target.resolve() == source.resolve():
        raise ValueError(f"strip_optimizer_state writes a copy: pass an `out` other than the checkpoint {source}.")
    if not zipfile.is_zipfile(source):
        raise ValueError(f"{source} is not an SB3 checkpoint (not a zip file): pass the .zip that `model.save` wrote.")
    with zipfile.ZipFile(source) as archive:
        if OPTIMIZER_ENTRY not in archive.namelist():
            raise ValueError(f"{source} has no {OPTIMIZER_ENTRY}: pass the .zip that `model.save` wrote.")
        entries = [(info, archive.read(info)) for info in archive.infolist()]
    target.parent.mkdir(parents=True, exist_ok=True)
    with zipfile.ZipFile(target, "w", compression=zipfile.ZIP_DEFLATED, compresslevel=9) as archive:
        for info, data in entries:
            if info.filename == OPTIMIZER_ENTRY:
                state = torch.load(io.BytesIO(data), map_location="cpu", weights_only=True)
                buffer = io.BytesIO()
                torch.save({"state": {}, "param_groups": state["param_groups"]}, buffer)
                data = buffer.getvalue()
            entry = zipfile.ZipInfo(info.filename, date_time=info.date_time)
            entry.external_attr = info.external_attr
            archive.writestr(entry, data, compress_type=zipfile.ZIP_DEFLATED, compresslevel=9)
    return target
