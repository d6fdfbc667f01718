"""
What the constrained algorithms share around their update: a rollout that reads each step's cost into a
:class:`~sb3_grcpo.common.buffers.CostRolloutBuffer`, the accounting a cost is measured on, the limit in the
measure's units, and the update's log.
"""

from collections import deque
from typing import Any, ClassVar

import numpy as np
import torch as th
from gymnasium import spaces
from stable_baselines3.common.buffers import RolloutBuffer
from stable_baselines3.common.callbacks import BaseCallback
from stable_baselines3.common.type_aliases import MaybeCallback
from stable_baselines3.common.utils import obs_as_tensor
from stable_baselines3.common.vec_env import VecEnv

from sb3_grcpo.common.buffers import CostRolloutBuffer
from sb3_grcpo.common.constraints import AbsoluteCostConstraint, CostConstraint
from sb3_grcpo.common.costs import (
    CostEpisode,
    CostMeasurement,
    EpisodeCostTracker,
    measure_cost,
    read_costs,
    record_episode_costs,
)
from sb3_grcpo.common.policies import CostActorCriticPolicy


class CostRolloutMixin:
    """
    The cost side of an SB3 on-policy algorithm (mixed in before it, e.g. ``class PCPO(CostRolloutMixin,
    OnPolicyAlgorithm)``): :meth:`collect_rollouts` as SB3's plus each step's ``info["cost"]``, cost bootstrapping and
    the episode accounting; :meth:`cost_measurement` of the current policy in the units of ``cost_measure``; the
    limit ``cost_limit`` / ``cost_rate_limit`` (``cost_limit / H`` for "rate", H the env's horizon) as a
    :class:`~sb3_grcpo.common.constraints.CostConstraint`; and the update's log.

    The algorithm sets ``cost_limit``, ``cost_measure``, ``cost_rate_limit`` and ``cost_horizon`` and calls
    :meth:`_init_cost_accounting` in its constructor.
    """

    #: Whether the constraint is the absolute ``cost_limit`` / ``cost_rate_limit`` (GRPCPO's is relative).
    uses_cost_limit: ClassVar[bool] = True
    policy: CostActorCriticPolicy
    rollout_buffer: CostRolloutBuffer
    constraint: CostConstraint
    cost_limit: float
    cost_measure: str
    cost_rate_limit: float | None
    cost_horizon: int | None

    def _init_cost_accounting(self) -> None:
        """The accounting's state before the first rollout."""
        # The finished episodes, and the episodes in progress (running cost and length per env).
        self.ep_cost_buffer: deque[CostEpisode] | None = None
        self._cost_tracker: EpisodeCostTracker | None = None
        # The current rollout: its summed raw cost, its steps, the episodes that finished in it, and its steps cut
        # at episode ends into (cost, steps) segments (the units of the rate's standard error).
        self._rollout_cost = 0.0
        self._rollout_steps = 0
        self._rollout_episodes: list[CostEpisode] = []
        self._rollout_segments: list[tuple[float, int]] = []
        self._constraint_state: dict[str, Any] = {}

    # ------------------------------------------------------------------ the limit
    _RATE_LIMIT_NEEDED = (
        "cost_measure='rate' needs a limit per step: pass cost_rate_limit=..., or give the env a time limit "
        "(gymnasium's TimeLimit / max_episode_steps; the limit is then cost_limit / H)."
    )

    @property
    def _awaits_cost_rate_limit(self) -> bool:
        """Whether the rate limit ``cost_limit / H`` is still to be set (a model built without an env)."""
        return self.uses_cost_limit and self.cost_measure == "rate" and self.cost_rate_limit is None

    def _set_rate_limit_from_horizon(self) -> None:
        """For ``cost_measure="rate"`` without ``cost_rate_limit``: set it to ``cost_limit / cost_horizon``."""
        if not self._awaits_cost_rate_limit:
            return
        if self.cost_horizon is None:
            raise ValueError(self._RATE_LIMIT_NEEDED)
        self.cost_rate_limit = self.cost_limit / self.cost_horizon

    def _install_constraint(self) -> None:
        """Build the constraint and restore its saved state."""
        self.constraint = self._build_constraint()
        if self._constraint_state:
            self.constraint.load_state(self._constraint_state)

    def _build_constraint(self) -> CostConstraint:
        """:return: the constraint on the measured cost (the absolute ``J_c <= cost_limit`` or ``rate <= cost_rate_limit``)."""
        return AbsoluteCostConstraint(self.constrained_limit)

    @property
    def constrained_limit(self) -> float:
        """The absolute limit in the units of ``cost_measure``: ``cost_limit`` or ``cost_rate_limit``."""
        if self.cost_measure == "rate":
            assert self.cost_rate_limit is not None
            return self.cost_rate_limit
        return self.cost_limit

    # ------------------------------------------------------------------ rollouts
    def _setup_learn(
        self,
        total_timesteps: int,
        callback: MaybeCallback = None,
        reset_num_timesteps: bool = True,
        tb_log_name: str = "run",
        progress_bar: bool = False,
    ) -> tuple[int, BaseCallback]:
        resets_env = reset_num_timesteps or self._last_obs is None
        result = super()._setup_learn(total_timesteps, callback, reset_num_timesteps, tb_log_name, progress_bar)
        n_envs = self.env.num_envs if self.env is not None else 1
        if resets_env or self._cost_tracker is None or self._cost_tracker.n_envs != n_envs:
            self._cost_tracker = EpisodeCostTracker(n_envs)
        if self.ep_cost_buffer is None or reset_num_timesteps:
            self.ep_cost_buffer = deque(maxlen=self._stats_window_size)
        return result

    # ------------------------------------------------------------------ rollouts
    def collect_rollouts(
        self,
        env: VecEnv,
        callback: BaseCallback,
        rollout_buffer: RolloutBuffer,
        n_rollout_steps: int,
    ) -> bool:
        """
        Collect experiences with the current policy into a :class:`CostRolloutBuffer`, reading each
        step's ``info["cost"]``. As SB3's, plus costs, cost bootstrapping on time-outs (and, for the
        "rate" measure, on terminations: from the next episode's first state) and the cost accounting
        that J_c or the rate is measured on.

        :param env: The training environment
        :param callback: Callback called at each step (and at the beginning and end of the rollout)
        :param rollout_buffer: Buffer to fill with rollouts
        :param n_rollout_steps: Number of experiences to collect per environment
        :return: True if ``n_rollout_steps`` were collected, False if a callback stopped the rollout
        """
        assert self._last_obs is not None, "No previous observation was provided"
        assert isinstance(rollout_buffer, CostRolloutBuffer), f"{type(self).__name__} needs a CostRolloutBuffer"
        assert self._cost_tracker is not None and self.ep_cost_buffer is not None
        self.policy.set_training_mode(False)

        n_steps = 0
        rollout_buffer.reset()
        self._rollout_cost, self._rollout_steps, self._rollout_episodes = 0.0, 0, []
        segment_cost, segment_steps = np.zeros(env.num_envs), np.zeros(env.num_envs, dtype=np.int64)
        self._rollout_segments = []
        draws: list[th.Tensor] = []  # what the actions' log-probabilities are computed from (sample_actions)
        if self.use_sde:
            self.policy.reset_noise(env.num_envs)

        callback.on_rollout_start()

        while n_steps < n_rollout_steps:
            if self.use_sde and self.sde_sample_freq > 0 and n_steps % self.sde_sample_freq == 0:
                self.policy.reset_noise(env.num_envs)

            with th.no_grad():
                # Only the actor runs per step; the critics and the log-probabilities are computed once, batched,
                # after the rollout.
                obs_tensor = obs_as_tensor(self._last_obs, self.device)  # type: ignore[arg-type]
                actions_tensor, step_draws = self.policy.sample_actions(obs_tensor)
            draws.append(step_draws)
            actions = actions_tensor.cpu().numpy().reshape((-1, *self.action_space.shape))  # type: ignore[misc]

            clipped_actions = actions
            if isinstance(self.action_space, spaces.Box):
                if self.policy.squash_output:
                    clipped_actions = self.policy.unscale_action(clipped_actions)
                else:
                    clipped_actions = np.clip(actions, self.action_space.low, self.action_space.high)

            new_obs, rewards, dones, infos = env.step(clipped_actions)
            costs = read_costs(infos, env)

            self.num_timesteps += env.num_envs

            callback.update_locals(locals())
            if not callback.on_step():
                return False

            self._update_info_buffer(infos, dones)
            finished = self._cost_tracker.step(costs, dones)
            self.ep_cost_buffer.extend(finished)
            self._rollout_episodes.extend(finished)
            self._rollout_cost += float(costs.sum())
            self._rollout_steps += env.num_envs
            segment_cost += costs
            segment_steps += 1
            for index in np.flatnonzero(dones):
                self._rollout_segments.append((float(segment_cost[index]), int(segment_steps[index])))
                segment_cost[index], segment_steps[index] = 0.0, 0
            n_steps += 1

            if isinstance(self.action_space, spaces.Discrete):
                actions = actions.reshape(-1, 1)

            # Time-outs: bootstrap reward and cost with the critics (see SB3 GitHub issue #633).
            for idx, done in enumerate(dones):
                if (
                    done
                    and infos[idx].get("terminal_observation") is not None
                    and infos[idx].get("TimeLimit.truncated", False)
                ):
                    terminal_obs = self.policy.obs_to_tensor(infos[idx]["terminal_observation"])[0]
                    with th.no_grad():
                        terminal_value, terminal_cost_value = self.policy.predict_values_and_cost_values(terminal_obs)  # type: ignore[arg-type]
                    rewards[idx] += self.gamma * terminal_value.item()
                    costs[idx] += self.gamma * terminal_cost_value.item()
                elif done and self.cost_measure == "rate":
                    # A termination does not end the cost process: it goes on from the next episode's first
                    # state (new_obs after the auto-reset), so the cost advantages do not reward falling.
                    reset_obs = self.policy.obs_to_tensor(new_obs[idx])[0]
                    with th.no_grad():
                        costs[idx] += self.gamma * self.policy.predict_cost_values(reset_obs).item()  # type: ignore[arg-type]

            rollout_buffer.add(
                self._last_obs,  # type: ignore[arg-type]
                actions,
                rewards,
                self._last_episode_starts,  # type: ignore[arg-type]
                None,
                None,
                cost=costs,
            )
            self._last_obs = new_obs  # type: ignore[assignment]
            self._last_episode_starts = dones

        self._rollout_segments.extend(
            (float(cost), int(steps)) for cost, steps in zip(segment_cost, segment_steps, strict=True) if steps > 0
        )
        with th.no_grad():
            rollout_buffer.set_log_probs(self.policy.log_prob_of_draws(th.cat(draws)))
        self._evaluate_critics(rollout_buffer, new_obs, dones)

        callback.update_locals(locals())
        callback.on_rollout_end()
        return True

    def _evaluate_critics(self, rollout_buffer: CostRolloutBuffer, last_obs: np.ndarray, dones: np.ndarray) -> None:
        """Both critics on every stored observation and the last one, in one pass; then GAE."""
        n_stored = rollout_buffer.buffer_size * rollout_buffer.n_envs
        stored = rollout_buffer.observations.reshape((n_stored, *rollout_buffer.obs_shape))
        all_obs = np.concatenate([stored, np.asarray(last_obs).reshape((rollout_buffer.n_envs, *rollout_buffer.obs_shape))])
        with th.no_grad():
            values, cost_values = self.policy.predict_values_and_cost_values(obs_as_tensor(all_obs, self.device))
        values, cost_values = values.flatten(), cost_values.flatten()
        rollout_buffer.set_values(values[:n_stored].cpu().numpy(), cost_values[:n_stored].cpu().numpy())
        rollout_buffer.compute_returns_and_advantage(
            last_values=values[n_stored:], dones=dones, last_cost_values=cost_values[n_stored:]
        )

    def cost_measurement(self) -> CostMeasurement:
        """
        The current policy's cost in the units of ``cost_measure``, measured on the last rollout (see
        :func:`~sb3_grcpo.common.costs.measure_cost`): the episode measure rests on the episodes that finished in it.
        """
        assert self._cost_tracker is not None
        horizon = self.cost_horizon if self.cost_horizon is not None else float(np.mean(self._cost_tracker.running_length))
        return measure_cost(
            self.cost_measure,
            self._rollout_cost,
            max(self._rollout_steps, 1),
            self._rollout_episodes,
            horizon,
            self._rollout_segments,
        )

    def _log_update(self, values: dict[str, float | str]) -> None:
        """Record one update's figures as ``train/<name>``, then the constraint's own, the action std and the
        update count (text and counts stay out of tensorboard, as in SB3's algorithms)."""
        for name, value in values.items():
            self.logger.record(f"train/{name}", value, exclude="tensorboard" if isinstance(value, str) else None)
        for key, value in self.constraint.log_values().items():
            self.logger.record(key, value)
        if hasattr(self.policy, "log_std"):
            self.logger.record("train/std", th.exp(self.policy.log_std).mean().item())
        self.logger.record("train/n_updates", self._n_updates, exclude="tensorboard")

    def dump_logs(self, iteration: int = 0) -> None:
        record_episode_costs(self.logger, self.ep_cost_buffer or ())  # type: ignore[attr-defined]
        super().dump_logs(iteration)  # type: ignore[misc]
