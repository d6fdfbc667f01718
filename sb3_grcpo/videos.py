"""Clips of the robots: a policy (or a still body) rendered off screen, bodies side by side, MP4 or GIF.

Rendering is MuJoCo's off-screen renderer, headless through EGL or OSMesa: set ``MUJOCO_GL=egl`` (Debian's
``libegl1 libegl-mesa0 libopengl0 libgl1-mesa-dri libgbm1``, Mesa's software renderer when there is no GPU)
before the first env is made. Writing needs ``imageio`` (GIF through Pillow) and, for MP4, ``imageio-ffmpeg``
(the ``videos`` extra).

Every clip of one call has the same camera (the env's own tracking camera) and frame size, so two bodies
side by side show their difference in leg length at one scale.
"""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np

#: Frame size of the clips (width, height): small enough for a README clip under 2 MB.
FRAME_SIZE = (240, 240)


def make_render_env(env_id: str, width: int = FRAME_SIZE[0], height: int = FRAME_SIZE[1]) -> Any:
    """``gym.make(env_id, render_mode="rgb_array")`` at the given frame size (env ids of this package included)."""
    import gymnasium as gym

    import sb3_grcpo  # noqa: F401  (registers the env ids)

    return gym.make(env_id, render_mode="rgb_array", width=width, height=height)


def body_frame(env_id: str, seed: int = 0, width: int = FRAME_SIZE[0], height: int = FRAME_SIZE[1]) -> np.ndarray:
    """One frame of ``env_id``'s body right after ``reset(seed=seed)``: ``(height, width, 3)`` uint8."""
    env = make_render_env(env_id, width, height)
    try:
        env.reset(seed=seed)
        return np.asarray(env.render())
    finally:
        env.close()


def load_policy(algo: str, model_path: str | Path) -> Any:
    """The saved ``algo`` model (``ppo``, ``pcpo``, ``grpcpo``; a cell's ``result.json`` names it) on the CPU."""
    from sb3_grcpo.hyperparams import algo_class

    return algo_class(algo).load(model_path, device="cpu")


def policy_frames(
    env_id: str,
    model: Any | None,
    vec_normalize_path: str | Path | None = None,
    n_steps: int = 100,
    seed: int = 0,
    deterministic: bool = True,
    width: int = FRAME_SIZE[0],
    height: int = FRAME_SIZE[1],
) -> list[np.ndarray]:
    """``n_steps + 1`` frames of ``model`` acting on ``env_id`` (zero actions when ``model`` is None); an
    episode that ends is reset and the clip goes on.

    :param vec_normalize_path: the model's VecNormalize statistics (its observations are normalised with them)
    """
    from stable_baselines3.common.vec_env import DummyVecEnv, VecNormalize

    venv: Any = DummyVecEnv([lambda: make_render_env(env_id, width, height)])
    if vec_normalize_path is not None:
        venv = VecNormalize.load(str(vec_normalize_path), venv)
        venv.training, venv.norm_reward = False, False
    venv.seed(seed)
    try:
        obs = venv.reset()
        frames = [np.asarray(venv.env_method("render")[0])]
        for _ in range(n_steps):
            if model is None:
                action = np.zeros((1, *venv.action_space.shape), dtype=venv.action_space.dtype)
            else:
                action, _ = model.predict(obs, deterministic=deterministic)
            obs, _, _, _ = venv.step(action)
            frames.append(np.asarray(venv.env_method("render")[0]))
        return frames
    finally:
        venv.close()


def side_by_side(clips: Sequence[Sequence[np.ndarray]], gap: int = 4) -> list[np.ndarray]:
    """The clips next to each other, left to right, with a white ``gap``; a shorter clip holds its last frame.

    :raises ValueError: when the clips' frame heights differ or a clip is empty
    """
    if not clips or any(len(clip) == 0 for clip in clips):
        raise ValueError("side_by_side needs at least one clip and no empty clip.")
    heights = {clip[0].shape[0] for clip in clips}
    if len(heights) != 1:
        raise ValueError(f"The clips have frames of different heights {sorted(heights)}: render them at one size.")
    spacer = np.full((heights.pop(), gap, 3), 255, dtype=np.uint8)
    frames = []
    for index in range(max(len(clip) for clip in clips)):
        row = []
        for clip in clips:
            row += [np.asarray(clip[min(index, len(clip) - 1)], dtype=np.uint8), spacer]
        frames.append(np.concatenate(row[:-1], axis=1))
    return frames


def write_clip(path: str | Path, frames: Sequence[np.ndarray], fps: int = 25) -> Path:
    """Write ``frames`` as an MP4 (``.mp4``, needs imageio-ffmpeg) or an endlessly looping GIF (``.gif``).

    :raises ValueError: on another suffix
    """
    import imageio.v3 as iio

    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    stack = np.stack([np.asarray(frame, dtype=np.uint8) for frame in frames])
    if path.suffix == ".gif":
        iio.imwrite(path, stack, extension=".gif", duration=1000 / fps, loop=0)
    elif path.suffix == ".mp4":
        iio.imwrite(path, stack, extension=".mp4", fps=fps, codec="libx264", macro_block_size=8)
    else:
        raise ValueError(f"Unknown clip format {path.suffix!r} of {path}: use .mp4 or .gif.")
    return path


def bodies_clip(
    path: str | Path,
    policies: Sequence[tuple[str, Any | None, str | Path | None]],
    n_steps: int = 100,
    seed: int = 0,
    fps: int = 25,
) -> Path:
    """One clip of several (env id, model, vecnormalize.pkl) side by side, e.g. the source on a variant body
    next to GRPCPO trained on it; a None model stands still (zero actions)."""
    clips = [policy_frames(env, model, stats, n_steps=n_steps, seed=seed) for env, model, stats in policies]
    return write_clip(path, side_by_side(clips), fps=fps)
