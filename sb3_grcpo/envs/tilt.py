"""Tilt cost: a per-step safety cost for the MuJoCo locomotion robots.

``cost = 1.0 if cos(tilt) < cos_min else 0.0`` with tilt the angle between the torso's z axis
and the world's, computed from ``qpos`` after the step (``data.xmat`` read after ``env.step`` is
one substep stale):

* a free-joint root (Ant): the zz element of the rotation of the unit quaternion
  ``qpos[3:7] = (w, x, y, z)``, ``1 - 2 (x^2 + y^2)``;
* a planar root with a ``rooty`` hinge (HalfCheetah, Hopper, Walker2d): ``cos(qpos[rooty] - ref)``.

Default ``cos_min``: 0.95 (18.2 degrees) for a free-joint root, 0.90 (25.8 degrees) for planar ones.
"""

from __future__ import annotations

import math
from typing import Any

import gymnasium as gym
import numpy as np

from sb3_grcpo.envs.cost_wrapper import EpisodeCostWrapper

#: Default threshold on cos(tilt) for each kind of root joint.
DEFAULT_COS_MIN: dict[str, float] = {"free": 0.95, "planar": 0.90}


def quaternion_tilt_cos(quaternion: np.ndarray) -> float:
    """cos(tilt) of a body with orientation ``quaternion = (w, x, y, z)``: zz of its rotation.

    Normalises first, so a slightly off-unit quaternion gives the same value as MuJoCo's xmat.

    :param quaternion: array of 4 floats
    :return: ``1 - 2 (x^2 + y^2) / |q|^2``
    """
    w, x, y, z = (float(v) for v in quaternion)
    return 1.0 - 2.0 * (x * x + y * y) / (w * w + x * x + y * y + z * z)


def tilt_cost(tilt_cos: float, cos_min: float) -> float:
    """Per-step cost: 1.0 when the torso tilts past the threshold, else 0.0.

    :param tilt_cos: cos(tilt)
    :param cos_min: threshold on cos(tilt)
    :return: the cost
    """
    return 1.0 if tilt_cos < cos_min else 0.0


def find_torso_orientation(unwrapped: gym.Env) -> tuple[str, int, float]:
    """Where a MuJoCo env keeps its torso orientation in ``qpos``.

    :param unwrapped: the unwrapped env (needs ``model``, a ``mujoco.MjModel``)
    :return: (kind, qpos address, joint ref): kind "free" (quaternion at ``qpos[adr + 3: adr + 7]``)
        or "planar" (hinge angle at ``qpos[adr]``)
    """
    import mujoco

    model = getattr(unwrapped, "model", None)
    if not isinstance(model, mujoco.MjModel) or not hasattr(unwrapped, "data"):
        raise ValueError(
            f"TiltCost needs a Gymnasium MuJoCo env (with .model and .data), got {type(unwrapped).__name__}: "
            "wrap one of Ant, HalfCheetah, Hopper, Walker2d (e.g. gym.make('Hopper-v4'))."
        )
    if model.njnt > 0 and model.jnt_type[0] == mujoco.mjtJoint.mjJNT_FREE:
        return "free", int(model.jnt_qposadr[0]), 0.0
    joint_id = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_JOINT, "rooty")
    if joint_id >= 0 and model.jnt_type[joint_id] == mujoco.mjtJoint.mjJNT_HINGE:
        address = int(model.jnt_qposadr[joint_id])
        return "planar", address, float(model.qpos0[address])
    raise ValueError(
        f"TiltCost cannot read a torso orientation from {type(unwrapped).__name__}: it needs a free root joint "
        "(Ant) or a hinge named 'rooty' (HalfCheetah, Hopper, Walker2d)."
    )


class TiltCost(EpisodeCostWrapper, gym.utils.RecordConstructorArgs):
    """Adds the tilt cost to ``info``: ``cost``, ``tilt_cos`` and ``episode_cost``.

    Every step reports ``info["cost"]`` (0.0 or 1.0; the terminal step counts),
    ``info["tilt_cos"]`` (cos of the torso tilt after the step) and ``info["episode_cost"]``
    (the running sum since the last reset).

    :param env: a Gymnasium MuJoCo env of Ant, HalfCheetah, Hopper or Walker2d (any wrappers)
    :param cos_min: threshold on cos(tilt); None: 0.95 for a free root (Ant), 0.90 for planar robots
    """

    def __init__(self, env: gym.Env, cos_min: float | None = None) -> None:
        gym.utils.RecordConstructorArgs.__init__(self, cos_min=cos_min)
        EpisodeCostWrapper.__init__(self, env)
        self._kind, self._qpos_address, self._ref = find_torso_orientation(env.unwrapped)
        if cos_min is None:
            cos_min = DEFAULT_COS_MIN[self._kind]
        if not (isinstance(cos_min, (int, float)) and -1.0 <= float(cos_min) <= 1.0):
            raise ValueError(f"cos_min must be a number in [-1, 1] (a cosine of the tilt angle), got {cos_min!r}.")
        self.cos_min = float(cos_min)

    def tilt_cos(self) -> float:
        """cos(tilt) of the torso from the current ``qpos``."""
        qpos = self.env.unwrapped.data.qpos  # type: ignore[attr-defined]
        adr = self._qpos_address
        if self._kind == "free":
            return quaternion_tilt_cos(qpos[adr + 3 : adr + 7])
        return math.cos(float(qpos[adr]) - self._ref)

    def reset_readings(self) -> dict[str, float]:
        return {"tilt_cos": self.tilt_cos()}

    def step_cost(self, info: dict[str, Any]) -> tuple[float, dict[str, float]]:
        tilt_cos = self.tilt_cos()
        return tilt_cost(tilt_cos, self.cos_min), {"tilt_cos": tilt_cos}
