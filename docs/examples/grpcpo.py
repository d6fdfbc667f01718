import sb3_grcpo
from sb3_grcpo import GRPCPO
from sb3_grcpo.evaluation import evaluate_with_cost

# the PPO policy of the stock Hopper that ships with the package (model.zip, vecnormalize.pkl), moved to longer legs
model = GRPCPO.load_source(sb3_grcpo.sources.path("HopperTilt-v4"), env="HopperLongLeg-v4")
model.learn(total_timesteps=300_000)  # Phase 1 (the source's reference episodes) runs first
model.save("grpcpo_hopper_long")
model = GRPCPO.load("grpcpo_hopper_long", env=model.get_env())
stats = evaluate_with_cost(model, model.get_env(), n_eval_episodes=20)
print(stats["mean_reward"], stats["mean_cost_rate"], model.constraint.delta_t)
