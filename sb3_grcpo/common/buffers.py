"""Rollout buffers that carry a per-step cost beside the reward."""

from collections.abc import Generator
from typing import NamedTuple

import numpy as np
import torch as th
from gymnasium import spaces
from stable_baselines3.common.buffers import RolloutBuffer
from stable_baselines3.common.vec_env import VecNormalize


class CostRolloutBufferSamples(NamedTuple):
    """SB3's ``RolloutBufferSamples`` fields, then the cost counterparts, then each sample's place in the
    rollout (``positions``: ``env * n_steps + step``, see :func:`cross_fit_halves`)."""

    observations: th.Tensor
    actions: th.Tensor
    old_values: th.Tensor
    old_log_prob: th.Tensor
    advantages: th.Tensor
    returns: th.Tensor
    old_cost_values: th.Tensor
    cost_advantages: th.Tensor
    cost_returns: th.Tensor
    positions: th.Tensor


def cross_fit_halves(positions: th.Tensor, n_steps: int, n_envs: int) -> th.Tensor:
    """
    Split a rollout into two halves that keep trajectories together: half of the envs each when ``n_envs >= 2``,
    else the first and the second half of the steps. (A random split of samples would leave the correlation
    between the steps of one trajectory in both halves.)

    :param positions: each sample's place in the rollout, ``env * n_steps + step`` (``CostRolloutBufferSamples``)
    :param n_steps: steps per env of the rollout
    :param n_envs: envs of the rollout
    :return: a boolean mask, True for the samples of half A
    """
    if n_envs >= 2:
        return positions // n_steps < n_envs // 2
    return positions % n_steps < n_steps // 2


def compute_gae(
    rewards: np.ndarray,
    values: np.ndarray,
    episode_starts: np.ndarray,
    last_values: np.ndarray,
    dones: np.ndarray,
    gamma: float,
    gae_lambda: float,
) -> tuple[np.ndarray, np.ndarray]:
    """
    Generalized Advantage Estimation (Schulman et al., 2016), exactly as SB3's ``RolloutBuffer`` does it,
    for any per-step signal (reward or cost).

    :param rewards: per-step signal, shape (n_steps, n_envs); time-outs already bootstrapped
    :param values: critic estimates V(s_t), shape (n_steps, n_envs)
    :param episode_starts: 1.0 where s_t is the first state of an episode, shape (n_steps, n_envs)
    :param last_values: V(s_T) of the observation after the last step, shape (n_envs,)
    :param dones: whether the last step ended an episode, shape (n_envs,)
    :param gamma: discount factor
    :param gae_lambda: GAE's lambda
    :return: advantages and lambda-returns (advantages + values), each (n_steps, n_envs)
    """
    n_steps = rewards.shape[0]
    advantages = np.zeros_like(rewards, dtype=np.float32)
    last_gae_lam = np.zeros_like(last_values, dtype=np.float32)
    for step in reversed(range(n_steps)):
        if step == n_steps - 1:
            next_non_terminal = 1.0 - dones.astype(np.float32)
            next_values = last_values
        else:
            next_non_terminal = 1.0 - episode_starts[step + 1]
            next_values = values[step + 1]
        delta = rewards[step] + gamma * next_values * next_non_terminal - values[step]
        last_gae_lam = delta + gamma * gae_lambda * next_non_terminal * last_gae_lam
        advantages[step] = last_gae_lam
    return advantages, advantages + values


class CostRolloutBuffer(RolloutBuffer):
    """
    SB3's ``RolloutBuffer`` plus costs c_t, cost values V_C(s_t), cost advantages (GAE with the same
    gamma and lambda as the reward) and cost returns.

    The critics' estimates may be written after the rollout (``values`` / ``cost_values`` are plain
    arrays): PCPO evaluates both critics in one batched pass over the stored observations instead of
    once per environment step, which gives the same numbers for less time.

    :param buffer_size: Max number of element in the buffer (per env)
    :param observation_space: Observation space
    :param action_space: Action space
    :param device: PyTorch device
    :param gae_lambda: Factor for trade-off of bias vs variance for Generalized Advantage Estimator
    :param gamma: Discount factor
    :param n_envs: Number of parallel environments
    """

    costs: np.ndarray
    cost_values: np.ndarray
    cost_advantages: np.ndarray
    cost_returns: np.ndarray

    def reset(self) -> None:
        shape = (self.buffer_size, self.n_envs)
        self.costs = np.zeros(shape, dtype=np.float32)
        self.cost_values = np.zeros(shape, dtype=np.float32)
        self.cost_advantages = np.zeros(shape, dtype=np.float32)
        self.cost_returns = np.zeros(shape, dtype=np.float32)
        super().reset()

    def add(  # type: ignore[override]
        self,
        obs: np.ndarray,
        action: np.ndarray,
        reward: np.ndarray,
        episode_start: np.ndarray,
        value: th.Tensor | None,
        log_prob: th.Tensor | None,
        cost: np.ndarray | None = None,
        cost_value: th.Tensor | None = None,
    ) -> None:
        """
        Same as ``RolloutBuffer.add`` (the same arrays, written in place without its intermediate copies), plus the
        step's cost.

        :param value: V(s_t), or None when the critics are evaluated after the rollout
            (then call :meth:`set_values` before :meth:`compute_returns_and_advantage`)
        :param log_prob: log pi(a_t|s_t), or None when they are computed after the rollout (then call
            :meth:`set_log_probs`)
        :param cost: per-env cost of this step (time-outs already bootstrapped)
        :param cost_value: V_C(s_t), or None (see ``value``)
        """
        pos = self.pos
        if isinstance(self.observation_space, spaces.Discrete):
            obs = obs.reshape((self.n_envs, *self.obs_shape))
        self.observations[pos] = obs
        self.actions[pos] = action.reshape((self.n_envs, self.action_dim))
        self.rewards[pos] = reward
        self.episode_starts[pos] = episode_start
        if value is not None:
            self.values[pos] = value.clone().cpu().numpy().flatten()
        if log_prob is not None:
            self.log_probs[pos] = log_prob.reshape(-1).cpu().numpy()
        if cost is not None:
            self.costs[pos] = cost
        if cost_value is not None:
            self.cost_values[pos] = cost_value.clone().cpu().numpy().flatten()
        self.pos += 1
        if self.pos == self.buffer_size:
            self.full = True

    def set_log_probs(self, log_probs: th.Tensor) -> None:
        """
        Write the log-probabilities of every stored step's action.

        :param log_probs: log pi(a_t|s_t), in step-major order (``buffer_size * n_envs``)
        """
        self.log_probs[:] = log_probs.detach().cpu().numpy().reshape(self.buffer_size, self.n_envs)

    def set_values(self, values: np.ndarray, cost_values: np.ndarray) -> None:
        """
        Write both critics' estimates for every stored step.

        :param values: V(s_t), shape (buffer_size, n_envs)
        :param cost_values: V_C(s_t), shape (buffer_size, n_envs)
        """
        self.values[:] = values.reshape(self.buffer_size, self.n_envs)
        self.cost_values[:] = cost_values.reshape(self.buffer_size, self.n_envs)

    def compute_returns_and_advantage(  # type: ignore[override]
        self, last_values: th.Tensor, dones: np.ndarray, last_cost_values: th.Tensor | None = None
    ) -> None:
        """
        GAE and lambda-returns for the reward and, with ``last_cost_values``, for the cost.

        :param last_values: V(s_T) for the observation after the last step (one per env)
        :param dones: whether the last step was terminal (one per env)
        :param last_cost_values: V_C(s_T) (one per env)
        """
        last = last_values.clone().cpu().numpy().flatten()
        self.advantages, self.returns = compute_gae(
            self.rewards, self.values, self.episode_starts, last, dones, self.gamma, self.gae_lambda
        )
        if last_cost_values is not None:
            last_cost = last_cost_values.clone().cpu().numpy().flatten()
            self.cost_advantages, self.cost_returns = compute_gae(
                self.costs, self.cost_values, self.episode_starts, last_cost, dones, self.gamma, self.gae_lambda
            )

    def get(self, batch_size: int | None = None) -> Generator[CostRolloutBufferSamples, None, None]:  # type: ignore[override]
        assert self.full, "the rollout buffer is not full yet"
        if not self.generator_ready:
            for name in ("cost_values", "cost_advantages", "cost_returns"):
                self.__dict__[name] = self.swap_and_flatten(self.__dict__[name])
        yield from super().get(batch_size)  # type: ignore[misc]

    def _get_samples(  # type: ignore[override]
        self, batch_inds: np.ndarray, env: VecNormalize | None = None
    ) -> CostRolloutBufferSamples:
        base = super()._get_samples(batch_inds, env)
        cost_data = (
            self.cost_values[batch_inds].flatten(),
            self.cost_advantages[batch_inds].flatten(),
            self.cost_returns[batch_inds].flatten(),
        )
        positions = th.as_tensor(batch_inds, dtype=th.long, device=self.device)
        return CostRolloutBufferSamples(*base, *map(self.to_torch, cost_data), positions)
