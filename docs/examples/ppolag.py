import gymnasium as gym

import sb3_grcpo  # noqa: F401  registers the velocity ids, e.g. HopperVelocity-v4
from sb3_grcpo import PPOLag
from sb3_grcpo.evaluation import evaluate_with_cost

env = gym.make("HopperVelocity-v4")  # Safety-Gymnasium's velocity cost in info["cost"]
# at most 25 too-fast steps per 1000-step episode; OmniSafe's CPPOPID gains (pid_kp=0, pid_kd=0: the classic PPO-Lag)
model = PPOLag("MlpPolicy", env, cost_limit=25.0, verbose=1)
model.learn(total_timesteps=1_000_000)
model.save("ppolag_hopper_velocity")
stats = evaluate_with_cost(model, model.get_env(), n_eval_episodes=20)
print(stats["mean_reward"], stats["mean_cost"], model.multiplier.multiplier)
