from sb3_grcpo.common.policies import MlpPolicy
from sb3_grcpo.ppolag.pid import PIDGains, PIDLagrangian
from sb3_grcpo.ppolag.ppolag import PPOLag

__all__ = ["MlpPolicy", "PIDGains", "PIDLagrangian", "PPOLag"]
