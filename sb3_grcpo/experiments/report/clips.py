"""``sb3-grcpo report --clips mp4|gif``: a short clip per body, the source unchanged next to GRPCPO.

For every body with a zero-shot cell (``zero-shot/{env}/source/seed{s}``): the source (``source/{Robot}Tilt-v4/
ppo/seed{s}``'s model and statistics) acting on that body, and beside it GRPCPO trained on it
(``train/{env}/grpcpo/seed{s}``) where that cell kept its ``model.zip``. Rendering: :mod:`sb3_grcpo.videos`
(headless with ``MUJOCO_GL=egl``).
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

from sb3_grcpo.experiments.cells import MODEL_FILE, Cell, source_cell, train_cell
from sb3_grcpo.experiments.config import split_env_id

#: Steps of a clip (25 frames per second).
CLIP_STEPS = 100
CLIP_FORMATS = ("mp4", "gif")


def _policy(root: Path, cell: Cell, algo: str) -> tuple[Any, Path | None] | None:
    """The cell's model and VecNormalize statistics, or None when it kept no model."""
    from sb3_grcpo.videos import load_policy

    folder = root / cell.id
    if not (folder / MODEL_FILE).is_file():
        return None
    stats = folder / "vecnormalize.pkl"
    return load_policy(algo, folder / MODEL_FILE), stats if stats.is_file() else None


def write_clips(root: Path, out: Path, results: list[dict[str, Any]], suffix: str, n_steps: int | None = None) -> list[str]:
    """One clip per body of the zero-shot cells in ``results``, written to ``out/clips/{env}.{suffix}``.

    :param n_steps: steps per clip; default :data:`CLIP_STEPS`
    :return: the markdown lines that show them (one per clip, saying what stands where)
    :raises ValueError: on an unknown ``suffix``
    """
    from sb3_grcpo.videos import bodies_clip

    n_steps = CLIP_STEPS if n_steps is None else n_steps

    if suffix not in CLIP_FORMATS:
        raise ValueError(f"Unknown clip format {suffix!r}: use one of {list(CLIP_FORMATS)}.")
    lines = []
    for result in results:
        if result.get("kind") != "zero-shot":
            continue
        env, seed = result["env"], int(result["seed"])
        source = _policy(root, source_cell(split_env_id(env)[0], seed), "ppo")
        if source is None:
            continue
        panels = [(env, *source)]
        grpcpo = _policy(root, train_cell(env, "grpcpo", seed), "grpcpo")
        if grpcpo is not None:
            panels.append((env, *grpcpo))
        path = bodies_clip(out / "clips" / f"{env}.{suffix}", panels, n_steps=n_steps, seed=seed)
        shown = "the source unchanged (left) and GRPCPO (right)" if grpcpo is not None else "the source unchanged"
        lines.append(f"- {env}: {shown}, deterministic, {n_steps} steps: [{path.name}](clips/{path.name})")
    return lines
