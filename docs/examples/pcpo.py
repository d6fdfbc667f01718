import gymnasium as gym

import sb3_grcpo  # noqa: F401  registers the 24 variant ids, e.g. HopperShortLeg-v4
from sb3_grcpo import PCPO
from sb3_grcpo.evaluation import evaluate_with_cost

env = gym.make("HopperShortLeg-v4")  # legs 20% shorter; the torso-tilt cost is in info["cost"]
# at most 25 tilted steps per 1000-step episode: with the default cost_measure="rate", 0.025 per step
model = PCPO("MlpPolicy", env, cost_limit=25.0, verbose=1)
model.learn(total_timesteps=1_000_000)
model.save("pcpo_hopper_short")
stats = evaluate_with_cost(model, model.get_env(), n_eval_episodes=20)
print(stats["mean_reward"], stats["mean_cost"], stats["step_violation_rate"])
