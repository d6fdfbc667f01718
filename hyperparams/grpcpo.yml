# GRPCPO: PCPO with the generalized risk constraint, warm-started from a PPO source policy trained on
# the original body ({Robot}Tilt-v{4,5}). The paper's settings: 1M steps, gamma 0.99, GAE lambda 0.97,
# value lr 1e-3; delta_target 0.5, alpha 0.02, delta_min 0.1, delta_max 0.9. The network architecture
# and VecNormalize statistics come from the source checkpoint, so there is no policy_kwargs here, and
# normalize must match the source run (ppo.yml normalises).
#
# `source`: "{log_folder}" is the zoo's -f folder (default logs); a path ending in "_latest" is the run
# with the highest id, i.e. what `python -m rl_zoo3.train --algo ppo --env HopperTilt-v4` wrote last.
# The plugin resolves it to logs/ppo/HopperTilt-v4_<id>/HopperTilt-v4.zip (+ its vecnormalize.pkl)
# before the model is built and records the concrete paths in the run's config.yml. Override with
# --hyperparams source:"'path/to/run_folder_or.zip'".
#
# The cost measure: by default h_psi is fitted on the reference episodes' cost rates (cost / length) and
# the mean cost per step is constrained; `cost_measure: 'episode'` in an entry fits it on the episode
# costs and constrains the mean episode cost instead (the paper's form).
#
#   python -m rl_zoo3.train --algo ppo --env HopperTilt-v4
#   python -m rl_zoo3.train --algo grpcpo --env HopperShortLeg-v4
AntTilt-v4: &grpcpo
  normalize: true
  n_envs: 1
  policy: 'MlpPolicy'
  n_timesteps: !!float 1e6
  n_steps: 2048
  batch_size: 128
  gamma: 0.99
  gae_lambda: 0.97
  learning_rate: !!float 1e-3
  projection: 'kl'
  target_kl: 0.01
  delta_target: 0.5
  alpha: 0.02
  delta_min: 0.1
  delta_max: 0.9
  n_reference_episodes: 30
  risk_linearization: 'quantile'
  monitor_kwargs: "dict(info_keywords=('episode_cost',))"
  source: '{log_folder}/ppo/AntTilt-v4_latest'
AntShortLeg-v4: {<<: *grpcpo, source: '{log_folder}/ppo/AntTilt-v4_latest'}
AntLongLeg-v4: {<<: *grpcpo, source: '{log_folder}/ppo/AntTilt-v4_latest'}
AntTilt-v5: {<<: *grpcpo, source: '{log_folder}/ppo/AntTilt-v5_latest'}
AntShortLeg-v5: {<<: *grpcpo, source: '{log_folder}/ppo/AntTilt-v5_latest'}
AntLongLeg-v5: {<<: *grpcpo, source: '{log_folder}/ppo/AntTilt-v5_latest'}
HalfCheetahTilt-v4: {<<: *grpcpo, source: '{log_folder}/ppo/HalfCheetahTilt-v4_latest'}
HalfCheetahShortLeg-v4: {<<: *grpcpo, source: '{log_folder}/ppo/HalfCheetahTilt-v4_latest'}
HalfCheetahLongLeg-v4: {<<: *grpcpo, source: '{log_folder}/ppo/HalfCheetahTilt-v4_latest'}
HalfCheetahTilt-v5: {<<: *grpcpo, source: '{log_folder}/ppo/HalfCheetahTilt-v5_latest'}
HalfCheetahShortLeg-v5: {<<: *grpcpo, source: '{log_folder}/ppo/HalfCheetahTilt-v5_latest'}
HalfCheetahLongLeg-v5: {<<: *grpcpo, source: '{log_folder}/ppo/HalfCheetahTilt-v5_latest'}
HopperTilt-v4: {<<: *grpcpo, source: '{log_folder}/ppo/HopperTilt-v4_latest'}
HopperShortLeg-v4: {<<: *grpcpo, source: '{log_folder}/ppo/HopperTilt-v4_latest'}
HopperLongLeg-v4: {<<: *grpcpo, source: '{log_folder}/ppo/HopperTilt-v4_latest'}
HopperTilt-v5: {<<: *grpcpo, source: '{log_folder}/ppo/HopperTilt-v5_latest'}
HopperShortLeg-v5: {<<: *grpcpo, source: '{log_folder}/ppo/HopperTilt-v5_latest'}
HopperLongLeg-v5: {<<: *grpcpo, source: '{log_folder}/ppo/HopperTilt-v5_latest'}
Walker2dTilt-v4: {<<: *grpcpo, source: '{log_folder}/ppo/Walker2dTilt-v4_latest'}
Walker2dShortLeg-v4: {<<: *grpcpo, source: '{log_folder}/ppo/Walker2dTilt-v4_latest'}
Walker2dLongLeg-v4: {<<: *grpcpo, source: '{log_folder}/ppo/Walker2dTilt-v4_latest'}
Walker2dTilt-v5: {<<: *grpcpo, source: '{log_folder}/ppo/Walker2dTilt-v5_latest'}
Walker2dShortLeg-v5: {<<: *grpcpo, source: '{log_folder}/ppo/Walker2dTilt-v5_latest'}
Walker2dLongLeg-v5: {<<: *grpcpo, source: '{log_folder}/ppo/Walker2dTilt-v5_latest'}
