"""Gymnasium ids of the morphology variants, ``{Robot}{ShortLeg|LongLeg|Tilt}-v{4|5}``, and of the velocity
tasks, ``{Robot}Velocity-v{4|5}``.

Importing this module is cheap: it holds the names and registers string entry points, so
neither MuJoCo nor any XML is touched until an env is built. The 24 ids are

================  ==========  =============================================================
variant           leg scale   body
================  ==========  =============================================================
``ShortLeg``      0.8         every leg segment below the hip 20% shorter
``LongLeg``       1.2         every leg segment below the hip 20% longer
``Tilt``          1.0         the stock body (source policies are trained on these ids)
================  ==========  =============================================================

for each robot in :data:`ROBOTS` and version in :data:`VERSIONS`. Every id applies
:class:`~sb3_grcpo.envs.tilt.TiltCost` (``info["cost"]``) and the stock ``TimeLimit`` of
1000 steps; the Hopper ids use ``healthy_angle_range=(-1.0, 1.0)`` (see
:mod:`sb3_grcpo.envs.morphology`). ``gym.make(id, cos_min=...)`` overrides the tilt
threshold, any other keyword goes to the MuJoCo env.

With ``SubprocVecEnv`` under the ``spawn``/``forkserver`` start methods the worker processes
import only what the pickled env factory needs: write the id as ``"sb3_grcpo:HopperShortLeg-v4"``
(Gymnasium imports the module before the lookup) or ``import sb3_grcpo`` in the main script.

The 12 velocity ids ``{Robot}Velocity-v{4|5}`` (:func:`velocity_env_id`), for each robot of
:data:`~sb3_grcpo.envs.velocity.VELOCITY_THRESHOLDS` (Ant, HalfCheetah, Hopper, Humanoid, Swimmer, Walker2d), are
Safety-Gymnasium's velocity tasks on the stock v4 and v5 bodies with their stock kwargs and time limits
(:mod:`sb3_grcpo.envs.velocity`); ``gym.make(id, velocity_threshold=...)`` overrides the threshold. Safety-Gymnasium
names its own ``Safety{Robot}Velocity-v{0|1}``, so both can be registered in one process.
"""

from __future__ import annotations

from typing import NamedTuple

import gymnasium as gym

from sb3_grcpo.envs.velocity import VELOCITY_THRESHOLDS, check_velocity_robot

#: The robots with a leg-scaled variant, as spelled in the ids.
ROBOTS: tuple[str, ...] = ("Ant", "HalfCheetah", "Hopper", "Walker2d")
#: Gymnasium MuJoCo versions supported (v4 is the paper's).
VERSIONS: tuple[str, ...] = ("v4", "v5")
#: Leg scale of each registered variant (the morphology descriptor m).
VARIANT_SCALES: dict[str, float] = {"ShortLeg": 0.8, "LongLeg": 1.2, "Tilt": 1.0}
#: The variant with the stock body: source policies train on ``{Robot}Tilt-v*``.
SOURCE_VARIANT = "Tilt"

#: Episode limit of every id (the stock MuJoCo envs' ``max_episode_steps``).
MAX_EPISODE_STEPS = 1000
#: Env kwargs every id of a robot sets by default (a ``gym.make`` kwarg overrides them).
#: Hopper's stock +-0.2 rad angle bound ends an episode before the torso can tilt past the
#: cost threshold (cos 0.90 = 25.8 degrees), which would make the tilt cost zero by construction.
ROBOT_DEFAULT_KWARGS: dict[str, dict[str, object]] = {
    "Ant": {},
    "HalfCheetah": {},
    "Hopper": {"healthy_angle_range": (-1.0, 1.0)},
    "Walker2d": {},
}

VARIANT_ENTRY_POINT = "sb3_grcpo.envs.morphology:make_variant_env"
VELOCITY_ENTRY_POINT = "sb3_grcpo.envs.velocity:make_velocity_env"
#: What the velocity ids are called between the robot and the version.
VELOCITY_TASK = "Velocity"


def check_robot_version(robot: str, version: str) -> None:
    """Raise a ValueError naming the allowed values when ``robot`` or ``version`` is unknown.

    :param robot: robot name, one of :data:`ROBOTS`
    :param version: Gymnasium version, one of :data:`VERSIONS`
    """
    if robot not in ROBOTS:
        raise ValueError(f"Unknown robot {robot!r}: use one of {list(ROBOTS)} (spelled as in the Gymnasium ids).")
    if version not in VERSIONS:
        raise ValueError(f"Unknown version {version!r}: use one of {list(VERSIONS)}.")


def env_id(robot: str, variant: str, version: str = "v4") -> str:
    """Gymnasium id of a registered variant, e.g. ``env_id("Ant", "LongLeg") == "AntLongLeg-v4"``.

    :param robot: one of :data:`ROBOTS`
    :param variant: one of :data:`VARIANT_SCALES` (``ShortLeg``, ``LongLeg``, ``Tilt``)
    :param version: one of :data:`VERSIONS`
    :return: the id
    """
    check_robot_version(robot, version)
    if variant not in VARIANT_SCALES:
        raise ValueError(f"Unknown variant {variant!r}: use one of {list(VARIANT_SCALES)}.")
    return f"{robot}{variant}-{version}"


class VariantId(NamedTuple):
    """The parts of a variant id: ``HopperShortLeg-v4`` -> ``VariantId("Hopper", "ShortLeg", "v4")``."""

    robot: str
    variant: str
    version: str


def parse_env_id(variant_id: str) -> VariantId:
    """Split one of this package's ids into robot, variant and version (the inverse of :func:`env_id`).

    :param variant_id: e.g. ``"HopperShortLeg-v4"``
    :return: its robot, variant and version
    :raises ValueError: when the id is not one of the registered variant ids
    """
    name, _, version = variant_id.rpartition("-")
    for robot in ROBOTS:
        variant = name.removeprefix(robot)
        if variant != name and variant in VARIANT_SCALES and version in VERSIONS:
            return VariantId(robot, variant, version)
    raise ValueError(
        f"Unknown env id {variant_id!r}: this package's ids are {{Robot}}{{{'|'.join(VARIANT_SCALES)}}}-"
        f"{{{'|'.join(VERSIONS)}}} with Robot in {list(ROBOTS)}, e.g. 'HopperShortLeg-v4'."
    )


def source_env_id(variant_id: str) -> str:
    """The id a variant's source policy trains on: the stock body with the tilt cost, same robot and version
    (``HopperShortLeg-v4`` -> ``HopperTilt-v4``).

    :raises ValueError: when the id is not one of the registered variant ids
    """
    robot, _, version = parse_env_id(variant_id)
    return env_id(robot, SOURCE_VARIANT, version)


def variant_kwargs(robot: str, leg_scale: float, version: str) -> dict[str, object]:
    """The entry point kwargs of a variant: what identifies the body plus the robot's defaults.

    :param robot: one of :data:`ROBOTS`
    :param leg_scale: leg scale factor
    :param version: one of :data:`VERSIONS`
    :return: kwargs for :func:`sb3_grcpo.envs.morphology.make_variant_env`
    """
    return {"robot": robot, "version": version, "leg_scale": float(leg_scale), **ROBOT_DEFAULT_KWARGS[robot]}


def velocity_env_id(robot: str, version: str = "v4") -> str:
    """Gymnasium id of a velocity task, e.g. ``velocity_env_id("Hopper") == "HopperVelocity-v4"``.

    :param robot: one of :data:`~sb3_grcpo.envs.velocity.VELOCITY_THRESHOLDS`
    :param version: one of :data:`VERSIONS`
    :return: the id
    """
    check_velocity_robot(robot)
    if version not in VERSIONS:
        raise ValueError(f"Unknown version {version!r}: use one of {list(VERSIONS)}.")
    return f"{robot}{VELOCITY_TASK}-{version}"


def _register(new_id: str, entry_point: str, kwargs: dict[str, object]) -> None:
    """Register ``new_id`` with the stock 1000-step time limit, unless it is registered already."""
    if new_id not in gym.registry:
        gym.register(id=new_id, entry_point=entry_point, max_episode_steps=MAX_EPISODE_STEPS, kwargs=kwargs)


def register_envs() -> list[str]:
    """Register the 24 variant ids and the 12 velocity ids with Gymnasium (idempotent: ids already registered are
    kept).

    :return: the ids of all variants, then the velocity ids
    """
    ids = []
    for version in VERSIONS:
        for robot in ROBOTS:
            for variant, leg_scale in VARIANT_SCALES.items():
                variant_id = env_id(robot, variant, version)
                ids.append(variant_id)
                _register(variant_id, VARIANT_ENTRY_POINT, variant_kwargs(robot, leg_scale, version))
    for version in VERSIONS:
        for robot, threshold in sorted(VELOCITY_THRESHOLDS.items()):
            velocity_id = velocity_env_id(robot, version)
            ids.append(velocity_id)
            _register(velocity_id, VELOCITY_ENTRY_POINT, {"robot": robot, "version": version, "velocity_threshold": threshold})
    return ids
