from sb3_grcpo.common.policies import MlpPolicy
from sb3_grcpo.grpcpo.grpcpo import GRPCPO

__all__ = ["GRPCPO", "MlpPolicy"]
