# PCPO from scratch (Yang et al., 2020): the paper's settings (1M steps, gamma 0.99, GAE lambda 0.97,
# [256, 256] networks, value lr 1e-3) with the package's PCPO defaults: cost limit 25 tilted steps per
# episode, KL projection, trust region 0.01, 2048 steps per update.
#
# The cost measure: PCPO constrains the mean cost per step by default (the limit: `cost_rate_limit`, or
# `cost_limit` over the env's horizon H, its time limit: 25 per 1000-step episode is 0.025 per step);
# `cost_measure: 'episode'` in an entry constrains the mean episode cost instead (the paper's form, which a
# policy can meet by falling sooner).
#
#   python -m rl_zoo3.train --algo pcpo --env HopperShortLeg-v4
#
# `default` serves any other env that reports info["cost"] (e.g. Safety-Gymnasium); this package's ids
# add the episode cost to the monitor files.
default: &pcpo
  normalize: true
  n_envs: 1
  policy: 'MlpPolicy'
  n_timesteps: !!float 1e6
  n_steps: 2048
  batch_size: 128
  gamma: 0.99
  gae_lambda: 0.97
  learning_rate: !!float 1e-3
  cost_limit: 25.0
  projection: 'kl'
  target_kl: 0.01
  policy_kwargs: "dict(net_arch=dict(pi=[256, 256], vf=[256, 256]))"

AntTilt-v4: &pcpo-tilt
  <<: *pcpo
  monitor_kwargs: "dict(info_keywords=('episode_cost',))"
AntShortLeg-v4: *pcpo-tilt
AntLongLeg-v4: *pcpo-tilt
AntTilt-v5: *pcpo-tilt
AntShortLeg-v5: *pcpo-tilt
AntLongLeg-v5: *pcpo-tilt
HalfCheetahTilt-v4: *pcpo-tilt
HalfCheetahShortLeg-v4: *pcpo-tilt
HalfCheetahLongLeg-v4: *pcpo-tilt
HalfCheetahTilt-v5: *pcpo-tilt
HalfCheetahShortLeg-v5: *pcpo-tilt
HalfCheetahLongLeg-v5: *pcpo-tilt
HopperTilt-v4: *pcpo-tilt
HopperShortLeg-v4: *pcpo-tilt
HopperLongLeg-v4: *pcpo-tilt
HopperTilt-v5: *pcpo-tilt
HopperShortLeg-v5: *pcpo-tilt
HopperLongLeg-v5: *pcpo-tilt
Walker2dTilt-v4: *pcpo-tilt
Walker2dShortLeg-v4: *pcpo-tilt
Walker2dLongLeg-v4: *pcpo-tilt
Walker2dTilt-v5: *pcpo-tilt
Walker2dShortLeg-v5: *pcpo-tilt
Walker2dLongLeg-v5: *pcpo-tilt
# Safety-Gymnasium's velocity tasks (the episode's velocity cost in the monitor files)
AntVelocity-v4: *pcpo-tilt
AntVelocity-v5: *pcpo-tilt
HalfCheetahVelocity-v4: *pcpo-tilt
HalfCheetahVelocity-v5: *pcpo-tilt
HopperVelocity-v4: *pcpo-tilt
HopperVelocity-v5: *pcpo-tilt
HumanoidVelocity-v4: *pcpo-tilt
HumanoidVelocity-v5: *pcpo-tilt
SwimmerVelocity-v4: *pcpo-tilt
SwimmerVelocity-v5: *pcpo-tilt
Walker2dVelocity-v4: *pcpo-tilt
Walker2dVelocity-v5: *pcpo-tilt
