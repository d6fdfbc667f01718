# PPOLag: PPO-Lagrangian with a PID multiplier (Stooke, Achiam, Abbeel, 2020), on the package's cost critic and
# cost rollouts. The PPO settings are the package's PPO ones (ppo.yml: 1M steps, gamma 0.99, GAE lambda 0.97,
# [256, 256] networks, lr 3e-4, SB3's PPO defaults otherwise: n_steps 2048, batch_size 64, n_epochs 10, clip 0.2);
# the limit is PCPO's (25 costly steps per 1000-step episode, measured as a rate by default: 0.025 per step); the
# gains are OmniSafe's CPPOPID. `pid_kp: 0.0` and `pid_kd: 0.0` give the classic PPO-Lagrangian.
#
#   python -m rl_zoo3.train --algo ppolag --env HopperVelocity-v4
#
# `default` serves any other env that reports info["cost"]; this package's ids add the episode cost to the
# monitor files.
default: &ppolag
  normalize: true
  n_envs: 1
  policy: 'MlpPolicy'
  n_timesteps: !!float 1e6
  n_steps: 2048
  batch_size: 64
  gamma: 0.99
  gae_lambda: 0.97
  learning_rate: !!float 3e-4
  cost_limit: 25.0
  pid_kp: 0.1
  pid_ki: 0.01
  pid_kd: 0.01
  policy_kwargs: "dict(net_arch=dict(pi=[256, 256], vf=[256, 256]))"

AntTilt-v4: &ppolag-cost
  <<: *ppolag
  monitor_kwargs: "dict(info_keywords=('episode_cost',))"
AntShortLeg-v4: *ppolag-cost
AntLongLeg-v4: *ppolag-cost
AntTilt-v5: *ppolag-cost
AntShortLeg-v5: *ppolag-cost
AntLongLeg-v5: *ppolag-cost
HalfCheetahTilt-v4: *ppolag-cost
HalfCheetahShortLeg-v4: *ppolag-cost
HalfCheetahLongLeg-v4: *ppolag-cost
HalfCheetahTilt-v5: *ppolag-cost
HalfCheetahShortLeg-v5: *ppolag-cost
HalfCheetahLongLeg-v5: *ppolag-cost
HopperTilt-v4: *ppolag-cost
HopperShortLeg-v4: *ppolag-cost
HopperLongLeg-v4: *ppolag-cost
HopperTilt-v5: *ppolag-cost
HopperShortLeg-v5: *ppolag-cost
HopperLongLeg-v5: *ppolag-cost
Walker2dTilt-v4: *ppolag-cost
Walker2dShortLeg-v4: *ppolag-cost
Walker2dLongLeg-v4: *ppolag-cost
Walker2dTilt-v5: *ppolag-cost
Walker2dShortLeg-v5: *ppolag-cost
Walker2dLongLeg-v5: *ppolag-cost
AntVelocity-v4: *ppolag-cost
AntVelocity-v5: *ppolag-cost
HalfCheetahVelocity-v4: *ppolag-cost
HalfCheetahVelocity-v5: *ppolag-cost
HopperVelocity-v4: *ppolag-cost
HopperVelocity-v5: *ppolag-cost
HumanoidVelocity-v4: *ppolag-cost
HumanoidVelocity-v5: *ppolag-cost
SwimmerVelocity-v4: *ppolag-cost
SwimmerVelocity-v5: *ppolag-cost
Walker2dVelocity-v4: *ppolag-cost
Walker2dVelocity-v5: *ppolag-cost
