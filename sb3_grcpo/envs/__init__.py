"""Morphology-variant MuJoCo envs with a tilt cost, and Safety-Gymnasium's velocity tasks.

``import sb3_grcpo`` registers the ids ``{Robot}{ShortLeg|LongLeg|Tilt}-v{4|5}`` and ``{Robot}Velocity-v{4|5}``
(:mod:`sb3_grcpo.envs.registration`); the leg scaling is in :mod:`sb3_grcpo.envs.morphology`, the tilt cost in
:mod:`sb3_grcpo.envs.tilt`, the velocity cost in :mod:`sb3_grcpo.envs.velocity` (both on
:class:`~sb3_grcpo.envs.cost_wrapper.EpisodeCostWrapper`). They are imported on first use, so registering the ids
stays cheap (no MuJoCo, no XML).
"""

from __future__ import annotations

import importlib
from typing import TYPE_CHECKING, Any

from sb3_grcpo.envs.registration import ROBOTS, VARIANT_SCALES, VERSIONS, env_id, register_envs, velocity_env_id

if TYPE_CHECKING:
    from sb3_grcpo.envs.morphology import make_morphology_env
    from sb3_grcpo.envs.tilt import TiltCost
    from sb3_grcpo.envs.velocity import VelocityCost

_LAZY = {
    "make_morphology_env": "sb3_grcpo.envs.morphology",
    "TiltCost": "sb3_grcpo.envs.tilt",
    "VelocityCost": "sb3_grcpo.envs.velocity",
}


def __getattr__(name: str) -> Any:
    if name in _LAZY:
        return getattr(importlib.import_module(_LAZY[name]), name)
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")


__all__ = [
    "ROBOTS",
    "VARIANT_SCALES",
    "VERSIONS",
    "TiltCost",
    "VelocityCost",
    "env_id",
    "make_morphology_env",
    "register_envs",
    "velocity_env_id",
]
