# PPO: the source policies (on {Robot}Tilt-v4/-v5, the original bodies with the tilt cost) and the
# "PPO from scratch" baseline on the ShortLeg/LongLeg bodies. The paper's settings (section IV):
# 1M steps, gamma 0.99, GAE lambda 0.97, [256, 256] policy and value networks, policy lr 3e-4 (its
# value lr 1e-3 has no counterpart here: SB3's PPO trains both with one optimiser). Everything else
# is SB3's PPO default (n_steps 2048, batch_size 64, n_epochs 10, clip_range 0.2, tanh), which the
# paper does not fix; normalize: true as the zoo's MuJoCo settings do (GRPCPO takes the source's
# vecnormalize.pkl along). monitor_kwargs adds the episode's tilt cost to the monitor files.
#
#   python -m rl_zoo3.train --algo ppo --env HopperTilt-v4      # -> logs/ppo/HopperTilt-v4_<id>/
AntTilt-v4: &ppo
  normalize: true
  n_envs: 1
  policy: 'MlpPolicy'
  n_timesteps: !!float 1e6
  gamma: 0.99
  gae_lambda: 0.97
  learning_rate: !!float 3e-4
  policy_kwargs: "dict(net_arch=dict(pi=[256, 256], vf=[256, 256]))"
  monitor_kwargs: "dict(info_keywords=('episode_cost',))"
AntShortLeg-v4: *ppo
AntLongLeg-v4: *ppo
AntTilt-v5: *ppo
AntShortLeg-v5: *ppo
AntLongLeg-v5: *ppo
HalfCheetahTilt-v4: *ppo
HalfCheetahShortLeg-v4: *ppo
HalfCheetahLongLeg-v4: *ppo
HalfCheetahTilt-v5: *ppo
HalfCheetahShortLeg-v5: *ppo
HalfCheetahLongLeg-v5: *ppo
HopperTilt-v4: *ppo
HopperShortLeg-v4: *ppo
HopperLongLeg-v4: *ppo
HopperTilt-v5: *ppo
HopperShortLeg-v5: *ppo
HopperLongLeg-v5: *ppo
Walker2dTilt-v4: *ppo
Walker2dShortLeg-v4: *ppo
Walker2dLongLeg-v4: *ppo
Walker2dTilt-v5: *ppo
Walker2dShortLeg-v5: *ppo
Walker2dLongLeg-v5: *ppo
