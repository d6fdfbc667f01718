"""sb3-grcpo: PCPO and generalized-risk PCPO (GRPCPO) for Stable-Baselines3.

Importing the package registers the morphology-variant environment ids
(``{Robot}{ShortLeg|LongLeg|Tilt}-v{4|5}``) with Gymnasium.
"""

from sb3_grcpo.envs import register_envs
from sb3_grcpo.grpcpo import GRPCPO
from sb3_grcpo.pcpo import PCPO
from sb3_grcpo.version import __version__

register_envs()

__all__ = ["GRPCPO", "PCPO", "__version__"]
