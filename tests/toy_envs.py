"""Small environments with costs we control, shared by the algorithm tests."""

import gymnasium as gym
import numpy as np
from gymnasium import spaces


class ConstrainedBanditEnv(gym.Env):
    """
    A one-dimensional task whose unconstrained optimum violates the cost limit.

    Reward per step is the action a in [-1, 1] (so the best policy pushes a to 1); the cost is 1 on
    every step with a > ``cost_threshold``. Episodes last ``horizon`` steps (time-out), the observation
    is the elapsed fraction of the episode. The trivially safe answer (always -1) earns ``-horizon``.
    """

    metadata = {"render_modes": []}

    def __init__(self, horizon: int = 20, cost_threshold: float = 0.0, report_cost: bool = True, nan_cost: bool = False):
        self.horizon = horizon
        self.cost_threshold = cost_threshold
        self.report_cost = report_cost
        self.nan_cost = nan_cost
        self.observation_space = spaces.Box(0.0, 1.0, shape=(1,), dtype=np.float32)
        self.action_space = spaces.Box(-1.0, 1.0, shape=(1,), dtype=np.float32)
        self._t = 0

    def _obs(self) -> np.ndarray:
        return np.array([self._t / self.horizon], dtype=np.float32)

    def reset(self, *, seed=None, options=None):
        super().reset(seed=seed)
        self._t = 0
        return self._obs(), {}

    def step(self, action):
        a = float(np.clip(action[0], -1.0, 1.0))
        self._t += 1
        info = {}
        if self.report_cost:
            info["cost"] = float("nan") if self.nan_cost else float(a > self.cost_threshold)
        return self._obs(), a, False, self._t >= self.horizon, info


def stochastic_episode_costs(model, env, n_steps: int = 500) -> tuple[float, float]:
    """Mean episode cost and reward of ``model``'s stochastic policy over the episodes that end in ``n_steps`` steps."""
    obs = env.reset()
    cost, reward = np.zeros(env.num_envs), np.zeros(env.num_envs)
    costs, rewards = [], []
    for _ in range(n_steps):
        action, _ = model.predict(obs, deterministic=False)
        obs, rew, dones, infos = env.step(action)
        cost += [info["cost"] for info in infos]
        reward += rew
        for idx in np.flatnonzero(dones):
            costs.append(cost[idx])
            rewards.append(reward[idx])
            cost[idx] = reward[idx] = 0.0
    return float(np.mean(costs)), float(np.mean(rewards))
