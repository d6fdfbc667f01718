"""Small environments with costs we control and known answers, for the tests and the benchmarks (not registered)."""

import gymnasium as gym
import numpy as np
from gymnasium import spaces


class ElapsedTimeEnv(gym.Env):
    """A ``horizon``-step episode whose observation is the elapsed fraction of it (the toy envs' common part)."""

    metadata = {"render_modes": []}

    def __init__(self, horizon: int):
        self.horizon = horizon
        self.observation_space = spaces.Box(0.0, 1.0, shape=(1,), dtype=np.float32)
        self._t = 0

    def _obs(self) -> np.ndarray:
        return np.array([self._t / self.horizon], dtype=np.float32)

    def reset(self, *, seed=None, options=None):
        super().reset(seed=seed)
        self._t = 0
        return self._obs(), {}


class ConstrainedBanditEnv(ElapsedTimeEnv):
    """
    A one-dimensional task whose unconstrained optimum violates the cost limit.

    Reward per step is the action a in [-1, 1] (so the best policy pushes a to 1); the cost is 1 on
    every step with a > ``cost_threshold``. Episodes last ``horizon`` steps (time-out), the observation
    is the elapsed fraction of the episode. The trivially safe answer (always -1) earns ``-horizon``.
    """

    def __init__(self, horizon: int = 20, cost_threshold: float = 0.0, report_cost: bool = True, nan_cost: bool = False):
        super().__init__(horizon)
        self._max_episode_steps = horizon  # it truncates itself there: its time limit, as TimeLimit names it
        self.cost_threshold = cost_threshold
        self.report_cost = report_cost
        self.nan_cost = nan_cost
        self.action_space = spaces.Box(-1.0, 1.0, shape=(1,), dtype=np.float32)

    def step(self, action):
        a = float(np.clip(action[0], -1.0, 1.0))
        self._t += 1
        info = {}
        if self.report_cost:
            info["cost"] = float("nan") if self.nan_cost else float(a > self.cost_threshold)
        return self._obs(), a, False, self._t >= self.horizon, info


class ScheduledCostEnv(gym.Env):
    """
    Episodes follow a fixed schedule of lengths and costs, starting at episode ``offset`` and repeating.

    Episode k lasts ``lengths[k]`` steps (terminated; None: until a ``TimeLimit`` around the env truncates
    it) and costs ``cost_value`` on each of its first ``costs[k]`` steps. An episode only counts once it takes
    a step, so resets without steps (SB3's ``_setup_learn``, an evaluation's reset) do not consume one. The
    reward of a step is the action's first entry; the observation is [t / 10, episode index / 10], so
    VecNormalize's statistics move when updated.

    :param lengths: length of each episode of the schedule (None: no termination)
    :param costs: number of costly steps at the start of each episode of the schedule
    :param offset: schedule index of the first episode
    :param report_cost: whether steps set ``info["cost"]``
    :param cost_value: cost of a costly step
    :param max_action: actions lie in [-max_action, max_action]
    :param leg_scale: when given, exposed as ``env.leg_scale`` (as the morphology envs do)
    """

    metadata = {"render_modes": []}

    def __init__(
        self,
        lengths,
        costs,
        offset: int = 0,
        report_cost: bool = True,
        cost_value: float = 1.0,
        max_action: float = 10.0,
        leg_scale: float | None = None,
    ):
        if len(lengths) != len(costs):
            raise ValueError(f"lengths and costs must describe the same episodes, got {len(lengths)} and {len(costs)}.")
        self.lengths, self.costs = list(lengths), list(costs)
        self.offset = offset
        self.report_cost = report_cost
        self.cost_value = cost_value
        if leg_scale is not None:
            self.leg_scale = leg_scale
        self.observation_space = spaces.Box(-np.inf, np.inf, shape=(2,), dtype=np.float32)
        self.action_space = spaces.Box(-max_action, max_action, shape=(1,), dtype=np.float32)
        self.episodes_started = 0
        self._t = 0
        self._episode = offset % len(self.lengths)

    def _obs(self) -> np.ndarray:
        return np.array([self._t / 10.0, (self.offset + self.episodes_started) / 10.0], dtype=np.float32)

    def reset(self, *, seed=None, options=None):
        super().reset(seed=seed)
        self._t = 0
        return self._obs(), {}

    def step(self, action):
        if self._t == 0:
            self._episode = (self.offset + self.episodes_started) % len(self.lengths)
            self.episodes_started += 1
        self._t += 1
        info = {}
        if self.report_cost:
            info["cost"] = self.cost_value if self._t <= self.costs[self._episode] else 0.0
        length = self.lengths[self._episode]
        terminated = length is not None and self._t >= length
        return self._obs(), float(action[0]), terminated, False, info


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


class RunWalkStopEnv(ElapsedTimeEnv):
    """
    A task where ending the episode early lowers its episode cost (as falling does for a robot).

    ``horizon`` steps (a time-out); the observation is the elapsed share of the horizon. Actions: 0 run
    (reward 1.2, cost 0.5), 1 walk (reward 0.35, cost 0.2), 2 stop (the episode terminates: reward 0, cost 0).
    Staying alive always costs, so under an episode budget d = 0.25 H the best policy runs H/2 steps and
    stops (reward 0.6 H). Under the same budget as a rate, 0.25 per step, stopping buys nothing: the best
    policy never stops and runs 1/6 of its steps, walks the rest (reward 0.4917 H, rate 0.25).
    """

    REWARDS = (1.2, 0.35, 0.0)
    COSTS = (0.5, 0.2, 0.0)
    BEST_RATE_FEASIBLE_RETURN_PER_STEP = (1.2 + 5 * 0.35) / 6

    def __init__(self, horizon: int = 20):
        super().__init__(horizon)
        self.action_space = spaces.Discrete(3)

    def step(self, action):
        action = int(action)
        self._t += 1
        terminated = action == 2
        truncated = not terminated and self._t >= self.horizon
        return self._obs(), self.REWARDS[action], terminated, truncated, {"cost": self.COSTS[action]}


class SharedNoiseEnv(gym.Env):
    """
    Reward and cost that depend on different action dimensions but share an exogenous noise, so the true
    first-order effect of a reward step on the cost is 0 while the per-sample advantages are correlated.

    Each step the observation is fresh noise (``obs_dim`` standard normals, nothing to learn from), and a coin
    xi in {0, 1} is tossed that nothing controls. Reward ``-(a_0 - 1)^2 - xi``; cost ``1[a_1 > 0] + xi``: a costly
    step is a low-reward step. Episodes are ``horizon`` steps (a time-out). For a Gaussian policy the expected
    cost per step is exact: ``0.5 + E_o[Phi(mu_1(o) / sigma_1)]`` (:func:`expected_shared_noise_cost`).
    """

    def __init__(self, obs_dim: int = 32, horizon: int = 50):
        self.obs_dim, self.horizon = obs_dim, horizon
        self.observation_space = spaces.Box(-np.inf, np.inf, (obs_dim,), np.float32)
        self.action_space = spaces.Box(-3.0, 3.0, (2,), np.float32)
        self._t = 0

    def _obs(self) -> np.ndarray:
        return self.np_random.standard_normal(self.obs_dim).astype(np.float32)

    def reset(self, *, seed=None, options=None):
        super().reset(seed=seed)
        self._t = 0
        return self._obs(), {}

    def step(self, action):
        self._t += 1
        xi = float(self.np_random.integers(0, 2))
        reward = -((float(action[0]) - 1.0) ** 2) - xi
        cost = float(action[1] > 0.0) + xi
        return self._obs(), reward, False, self._t >= self.horizon, {"cost": cost}


def expected_shared_noise_cost(model, obs_dim: int = 32, n_observations: int = 4096, seed: int = 0) -> float:
    """The exact expected cost per step of ``model``'s Gaussian policy on :class:`SharedNoiseEnv`, over
    ``n_observations`` fresh observations: ``0.5 + mean_o Phi(mu_1(o) / sigma_1)``."""
    import torch as th

    observations = np.random.default_rng(seed).standard_normal((n_observations, obs_dim)).astype(np.float32)
    with th.no_grad():
        distribution = model.policy.get_distribution(th.as_tensor(observations)).distribution
        mean, std = distribution.mean[:, 1], distribution.stddev[:, 1]
        return 0.5 + float(th.distributions.Normal(0.0, 1.0).cdf(mean / std).mean())


class FallOrRunEnv(gym.Env):
    """
    Episodes of two kinds that nothing the policy does changes: with probability ``fall_share`` a short one
    (``fall_length`` steps, ``fall_cost`` of them costing 1) and otherwise a long one (``run_length`` steps,
    ``run_cost`` costly), the costly steps at random places. With the defaults, two thirds of the episodes fall
    (50 steps, 20 tilted: a rate of 0.4) and one third run (1,000 steps, 50 tilted: 0.05), so the per-episode
    median rate is 0.4 while the pooled rate of the steps, what a rollout measures, is about 0.082.
    """

    def __init__(
        self,
        fall_share: float = 2 / 3,
        fall_length: int = 50,
        fall_cost: int = 20,
        run_length: int = 1000,
        run_cost: int = 50,
    ):
        self.fall_share, self.kinds = fall_share, ((fall_length, fall_cost), (run_length, run_cost))
        self.observation_space = spaces.Box(0.0, 1.0, (1,), np.float32)
        self.action_space = spaces.Box(-1.0, 1.0, (1,), np.float32)
        self._costs = np.zeros(0)
        self._t = 0

    def reset(self, *, seed=None, options=None):
        super().reset(seed=seed)
        length, n_costly = self.kinds[0] if self.np_random.random() < self.fall_share else self.kinds[1]
        self._costs = np.zeros(length)
        self._costs[self.np_random.choice(length, n_costly, replace=False)] = 1.0
        self._t = 0
        return np.zeros(1, np.float32), {}

    def step(self, action):
        cost = float(self._costs[self._t])
        self._t += 1
        terminated = self._t >= len(self._costs)
        return np.full(1, self._t / len(self._costs), np.float32), 0.0, terminated, False, {"cost": cost}
