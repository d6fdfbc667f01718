import gymnasium as gym

import sb3_grcpo  # noqa: F401  registers {Ant,HalfCheetah,Hopper,Walker2d}{ShortLeg,LongLeg,Tilt}-v{4,5}
from sb3_grcpo.envs import make_morphology_env

env = gym.make("Walker2dLongLeg-v4")  # legs 20% longer, the tilt cost, a 1000-step TimeLimit
print(env.unwrapped.leg_scale)  # 1.2: the morphology descriptor m
odd = make_morphology_env("Hopper", 0.9)  # any scale in [0.5, 1.5] ([0.5, 1.2] for Ant)
strict = gym.make("HopperShortLeg-v4", cos_min=0.95)  # a stricter tilt threshold
obs, info = strict.reset(seed=0)
obs, reward, terminated, truncated, info = strict.step(strict.action_space.sample())
print(info["cost"], info["tilt_cos"])
