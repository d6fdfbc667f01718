from sb3_grcpo.common.policies import MlpPolicy
from sb3_grcpo.pcpo.pcpo import PCPO

__all__ = ["PCPO", "MlpPolicy"]
