"""sb3-grcpo: PCPO, generalized-risk PCPO (GRPCPO) and PID-Lagrangian PPO (PPOLag) for Stable-Baselines3.

Importing the package registers the morphology-variant environment ids
(``{Robot}{ShortLeg|LongLeg|Tilt}-v{4|5}``) with Gymnasium, which is cheap: the algorithms (and
torch) are imported on first use of ``sb3_grcpo.PCPO`` / ``sb3_grcpo.GRPCPO``. ``sb3_grcpo.sources`` finds
the PPO sources that ship with the package.

It also registers Safety-Gymnasium's velocity tasks (``{Robot}Velocity-v{4|5}``); ``sb3_grcpo.PPOLag`` is imported
on first use as well.
"""

from typing import TYPE_CHECKING, Any

from sb3_grcpo.envs import register_envs
from sb3_grcpo.version import __version__

if TYPE_CHECKING:
    from sb3_grcpo.grpcpo import GRPCPO
    from sb3_grcpo.pcpo import PCPO
    from sb3_grcpo.ppolag import PPOLag

register_envs()

__all__ = ["GRPCPO", "PCPO", "PPOLag", "__version__", "sources"]


def __getattr__(name: str) -> Any:
    if name == "PCPO":
        from sb3_grcpo.pcpo import PCPO

        return PCPO
    if name == "GRPCPO":
        from sb3_grcpo.grpcpo import GRPCPO

        return GRPCPO
    if name == "PPOLag":
        from sb3_grcpo.ppolag import PPOLag

        return PPOLag
    if name == "sources":
        import sb3_grcpo.sources as sources

        return sources
    raise AttributeError(f"module 'sb3_grcpo' has no attribute {name!r}")
