import gymnasium as gym

from sb3_grcpo import GRPCPO, sources

source = sources.path("HopperTilt-v4")  # the PPO source that ships with the package
model = GRPCPO.load_source(source, cost_measure="episode", reference_estimator="episode")  # the paper's form
model.set_env(gym.make("HopperShortLeg-v4"))  # with the source's VecNormalize statistics
model.learn(total_timesteps=100_000)  # Phase 1 on HopperShortLeg-v4, then the fine-tuning
print(model.mu_ref, model.sigma_ref)  # eq. 8, from the reference episodes
print(model.constraint.delta_t, model.constraint.risk_map.cost_quantile(model.constraint.delta_t))
model.plot_risk_map("risk_map.png")  # h_psi against the reference costs' empirical CDF
