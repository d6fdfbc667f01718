"""Evaluate a policy's return and safety cost: SB3's ``evaluate_policy`` and ``EvalCallback`` plus ``info["cost"]``.

Costs are read (:func:`~sb3_grcpo.common.costs.read_cost`) and summed per episode
(:class:`~sb3_grcpo.common.costs.EpisodeCostTracker`) through ``evaluate_policy``'s per-step callback,
with the same episode bookkeeping as the rewards, so the i-th cost belongs to the i-th reward; the
statistics are :func:`~sb3_grcpo.common.costs.summarize_episodes`'.

- :func:`evaluate_with_cost`: one evaluation, its statistics.
- :class:`CostEvalCallback`: SB3's ``EvalCallback`` with the same cost statistics at every evaluation
  (the one cost-aware evaluation callback: the experiment runner and the zoo plugin use it).
- :func:`make_eval_env`: the one builder of an evaluation env with its frozen VecNormalize.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import gymnasium as gym
import numpy as np
from stable_baselines3.common.callbacks import EvalCallback
from stable_baselines3.common.env_util import make_vec_env
from stable_baselines3.common.evaluation import evaluate_policy
from stable_baselines3.common.monitor import Monitor
from stable_baselines3.common.vec_env import (
    DummyVecEnv,
    VecEnv,
    VecNormalize,
    sync_envs_normalization,
    unwrap_vec_wrapper,
)

from sb3_grcpo.common.buffers import CostRolloutBuffer
from sb3_grcpo.common.costs import CostEpisode, EpisodeCostTracker, read_cost, summarize_episodes

__all__ = ["CostEvalCallback", "evaluate_with_cost", "make_eval_env", "summarize_episodes"]


def make_eval_env(
    env_id: str,
    seed: int,
    normalization: VecNormalize | str | Path | None = None,
    norm_reward: bool = False,
) -> VecEnv:
    """
    One Monitor-wrapped env (``make_vec_env``, seeded) for evaluation, with a frozen VecNormalize when the
    policy saw normalised observations.

    :param env_id: the env id
    :param seed: the env's seed
    :param normalization: where the observation statistics come from: a training env's VecNormalize (a new
        frozen wrapper with a copy of its statistics; an ``EvalCallback`` syncs them again before each
        evaluation), a saved ``vecnormalize.pkl`` (loaded, then frozen), or None (no VecNormalize)
    :param norm_reward: keep normalising rewards (what a rollout that trains on them needs); evaluation
        reports raw rewards either way (Monitor's)
    :return: the VecEnv
    """
    venv: VecEnv = make_vec_env(env_id, n_envs=1, seed=seed)
    if normalization is None:
        return venv
    if isinstance(normalization, VecNormalize):
        frozen = VecNormalize(venv, training=False, norm_reward=norm_reward)
        sync_envs_normalization(normalization, frozen)
        return frozen
    loaded = VecNormalize.load(str(normalization), venv)
    loaded.training, loaded.norm_reward = False, norm_reward
    return loaded


class _CostRecorder:
    """``evaluate_policy`` callback: each env episode's cost, reward and length.

    An episode ends where ``evaluate_policy`` ends one: at ``done``, and when the env is
    Monitor-wrapped only where ``info`` holds Monitor's ``"episode"``. Its reward and length are then
    Monitor's (what ``evaluate_policy`` returns); without a Monitor, the sum of the raw rewards
    (``VecNormalize.get_original_reward()`` when there is a VecNormalize) and the steps counted here.

    :param env: the evaluated VecEnv
    :param required: False: an env that reports no cost at all is recorded without costs
        (:attr:`has_costs` False; see :mod:`sb3_grcpo.common.costs`); one that reports a cost on some
        steps and not on others is an error either way
    """

    def __init__(self, env: VecEnv, required: bool = True) -> None:
        self.vec_normalize = unwrap_vec_wrapper(env, VecNormalize)
        self.required = required
        self.tracker = EpisodeCostTracker(env.num_envs)
        self.episodes: list[CostEpisode] = []
        self.has_costs: bool | None = None  # unknown until the first step

    def __call__(self, locals_: dict[str, Any], globals_: dict[str, Any]) -> None:
        i, info = locals_["i"], locals_["info"]
        cost = read_cost(info, f"The evaluation env (sub-env {i})", required=self.required or bool(self.has_costs))
        if self.has_costs is None:
            self.has_costs = cost is not None
        elif cost is not None and not self.has_costs:
            raise ValueError(
                f"The evaluation env (sub-env {i}) reported info['cost'] only after steps without one: an env must "
                "report a cost on every step or on none."
            )
        if self.vec_normalize is not None:
            reward = float(self.vec_normalize.get_original_reward()[i])
        else:
            reward = float(locals_["reward"])
        monitored = locals_["is_monitor_wrapped"]
        ended = bool(locals_["done"]) and (not monitored or "episode" in info)
        episode = self.tracker.step_env(i, 0.0 if cost is None else cost, ended, reward)
        if episode is not None:
            if monitored:  # what evaluate_policy returns: Monitor's raw return and length
                episode = CostEpisode(
                    cost=episode.cost,
                    length=int(info["episode"]["l"]),
                    reward=float(info["episode"]["r"]),
                    violating_steps=episode.violating_steps,
                )
            self.episodes.append(episode)

    def summary(self) -> dict[str, Any] | None:
        """:func:`summarize_episodes` of the recorded episodes (None when the env reports no costs)."""
        if not self.has_costs:
            return None
        return summarize_episodes(
            [e.cost for e in self.episodes], [e.length for e in self.episodes], [e.reward for e in self.episodes]
        )


def evaluate_with_cost(
    model: Any,
    env: gym.Env | VecEnv,
    n_eval_episodes: int = 50,
    deterministic: bool = True,
) -> dict[str, Any]:
    """Run ``n_eval_episodes`` episodes; report return, episode cost, violations and lengths.

    Rewards are the raw env rewards: Monitor's when the env is Monitor-wrapped (a plain
    ``gym.Env`` is wrapped here), else the sum of ``VecNormalize.get_original_reward()``
    when there is a VecNormalize. A VecNormalize is evaluated with ``training=False``
    (statistics frozen) and its flag is restored afterwards.

    The statistics are :func:`~sb3_grcpo.common.costs.summarize_episodes`'; e.g. ``step_violation_rate``
    is ``sum(episode_costs) / sum(episode_lengths)``: the share of violating steps for a 0/1 cost such as
    :class:`~sb3_grcpo.envs.TiltCost`'s (for another cost, the mean cost per step).

    :param model: anything with SB3's ``predict`` (an algorithm or a policy)
    :param env: a ``gym.Env`` or ``VecEnv`` whose steps report ``info["cost"]``
    :param n_eval_episodes: number of episodes (split over the envs as ``evaluate_policy`` does)
    :param deterministic: deterministic actions
    :return: dict with ``mean_reward``, ``std_reward``, ``mean_cost``, ``std_cost``,
        ``mean_length``, ``std_length``, ``violation_rate`` (share of episodes with cost > 0),
        ``step_violation_rate``, the per-episode lists ``episode_rewards``, ``episode_costs``,
        ``episode_lengths``, and ``mean_cost_rate``, ``std_cost_rate`` (of the per-episode cost / length)
    """
    if not callable(getattr(model, "predict", None)):
        raise TypeError(f"model must have a predict method (an SB3 model or policy), got {type(model).__name__}.")
    if not isinstance(n_eval_episodes, (int, np.integer)) or n_eval_episodes < 1:
        raise ValueError(f"n_eval_episodes must be a positive integer, got {n_eval_episodes!r}.")
    if not isinstance(env, VecEnv):
        if not isinstance(env, gym.Env):
            raise TypeError(f"env must be a gymnasium.Env or an SB3 VecEnv, got {type(env).__name__}.")
        gym_env = env if _is_monitor_wrapped(env) else Monitor(env)
        env = DummyVecEnv([lambda: gym_env])

    vec_normalize = unwrap_vec_wrapper(env, VecNormalize)
    was_training = vec_normalize.training if vec_normalize is not None else None
    recorder = _CostRecorder(env)
    try:
        if vec_normalize is not None:
            vec_normalize.training = False
        evaluate_policy(
            model,
            env,
            n_eval_episodes=n_eval_episodes,
            deterministic=deterministic,
            callback=recorder,
            return_episode_rewards=True,
            warn=False,
        )
    finally:
        if vec_normalize is not None:
            vec_normalize.training = was_training  # type: ignore[assignment]
    summary = recorder.summary()
    assert summary is not None  # costs are required here
    return summary


def _is_monitor_wrapped(env: gym.Env) -> bool:
    while isinstance(env, gym.Wrapper):
        if isinstance(env, Monitor):
            return True
        env = env.env
    return False


class CostEvalCallback(EvalCallback):
    """
    SB3's :class:`~stable_baselines3.common.callbacks.EvalCallback` that also measures the cost of each
    evaluation episode (``info["cost"]``, through ``evaluate_policy``'s per-step callback, as
    :func:`evaluate_with_cost`). Everything EvalCallback does stays (``evaluations.npz``, best model,
    ``eval/mean_reward``, callbacks on a new best and after each evaluation). Per evaluation it adds:

    - ``last_cost_stats``: the :func:`~sb3_grcpo.common.costs.summarize_episodes` statistics of its
      episodes (rewards as :func:`evaluate_with_cost` reports them), and a row ``{"timesteps": ..., **stats}``
      (the scalar statistics) in ``rows``;
    - the log keys ``eval/mean_ep_cost``, ``eval/violation_rate``, ``eval/step_violation_rate`` and
      ``eval/mean_cost_rate`` (recorded before EvalCallback dumps the logger);
    - with a ``log_path``, ``costs`` and ``violating_steps`` (each n_evaluations x n_eval_episodes, like
      ``results``) in ``evaluations.npz``, so ``python -m rl_zoo3.plots.all_plots ... -k costs`` plots
      evaluation costs.

    Missing cost (see :mod:`sb3_grcpo.common.costs`): ``require_cost=None`` (default) requires a cost
    when the model is constrained (a PCPO/GRPCPO), and otherwise evaluates an env that reports no cost at
    all as EvalCallback does (``last_cost_stats`` None, no cost keys): the zoo plugin puts this class in
    place of the zoo's EvalCallback for every algorithm and env. True: always required; False: never.

    Schedule: by default EvalCallback's, every ``eval_freq`` calls of the callback (vectorised steps).
    ``between_rollouts=True``: at the start of training and then at the first rollout start after each
    further ``eval_freq`` *total timesteps*, so an on-policy rollout is never interrupted (the experiment
    runner's choice); the return values of ``callback_on_new_best`` / ``callback_after_eval`` cannot stop
    training there.

    :param eval_env: the evaluation env (Monitor-wrapped; VecNormalize with ``training=False`` when the
        training env normalises)
    :param args: EvalCallback's positional arguments
    :param require_cost: see above
    :param between_rollouts: see above
    :param kwargs: EvalCallback's keyword arguments
    """

    def __init__(
        self,
        eval_env: gym.Env | VecEnv,
        *args: Any,
        require_cost: bool | None = None,
        between_rollouts: bool = False,
        **kwargs: Any,
    ) -> None:
        super().__init__(eval_env, *args, **kwargs)
        if self.eval_freq < 1 and between_rollouts:
            raise ValueError(f"eval_freq must be >= 1 timestep with between_rollouts, got {self.eval_freq}.")
        self.require_cost = require_cost
        self.between_rollouts = between_rollouts
        self.last_cost_stats: dict[str, Any] | None = None
        self.rows: list[dict[str, float]] = []
        self.evaluations_costs: list[list[float]] = []
        self.evaluations_violating_steps: list[list[int]] = []
        self._recorder: _CostRecorder | None = None
        self._next_eval = 0

    def _cost_required(self) -> bool:
        if self.require_cost is not None:
            return self.require_cost
        # a model that trains on costs (PCPO, GRPCPO: their rollout buffer carries them) must be evaluated on them
        return isinstance(getattr(self.model, "rollout_buffer", None), CostRolloutBuffer)

    def _log_success_callback(self, locals_: dict[str, Any], globals_: dict[str, Any]) -> None:
        # SB3 has no public hook into the episodes of EvalCallback's evaluation: this private method is the
        # per-step callback EvalCallback hands evaluate_policy, so the costs are read there (extended, not
        # replaced). Pinned by tests/test_evaluation.py::test_the_eval_callback_records_each_evaluations_costs...
        super()._log_success_callback(locals_, globals_)
        recorder = self._recorder
        assert recorder is not None
        n_before = len(recorder.episodes)
        recorder(locals_, globals_)
        if len(recorder.episodes) == self.n_eval_episodes > n_before and recorder.has_costs:
            # the last episode of this evaluation: record before EvalCallback dumps the logger
            self.last_cost_stats = recorder.summary()
            assert self.last_cost_stats is not None
            self.logger.record("eval/mean_ep_cost", self.last_cost_stats["mean_cost"])
            self.logger.record("eval/violation_rate", self.last_cost_stats["violation_rate"])
            self.logger.record("eval/step_violation_rate", self.last_cost_stats["step_violation_rate"])
            self.logger.record("eval/mean_cost_rate", self.last_cost_stats["mean_cost_rate"])

    def evaluate(self) -> bool:
        """
        Run one evaluation now (EvalCallback's: its ``_on_step`` evaluates when ``n_calls % eval_freq == 0``,
        so ``eval_freq`` is 1 meanwhile), with costs.

        :return: whether training should continue (EvalCallback's answer)
        """
        self._recorder = _CostRecorder(self.eval_env, required=self._cost_required())
        self.last_cost_stats = None
        # EvalCallback has no public "evaluate now": its _on_step evaluates when n_calls % eval_freq == 0, which
        # eval_freq = 1 makes true (restored below; pinned by the same test as _log_success_callback).
        eval_freq, self.eval_freq = self.eval_freq, 1
        try:
            continue_training = super()._on_step()
        finally:
            self.eval_freq = eval_freq
        stats = self.last_cost_stats
        if stats is not None:
            self.rows.append({"timesteps": int(self.num_timesteps), **{k: v for k, v in stats.items() if np.isscalar(v)}})
            if self.log_path is not None:
                self.evaluations_costs.append(stats["episode_costs"])
                self.evaluations_violating_steps.append([e.violating_steps for e in self._recorder.episodes])
                extra = {"successes": self.evaluations_successes} if self.evaluations_successes else {}
                np.savez(
                    self.log_path,
                    timesteps=self.evaluations_timesteps,
                    results=self.evaluations_results,
                    ep_lengths=self.evaluations_length,
                    costs=self.evaluations_costs,
                    violating_steps=self.evaluations_violating_steps,
                    **extra,  # type: ignore[arg-type]
                )
        self._on_cost_evaluation(stats)
        return continue_training

    def _on_cost_evaluation(self, cost_stats: dict[str, Any] | None) -> None:
        """Called after each evaluation with its cost statistics (None without costs); for subclasses."""

    def _on_step(self) -> bool:
        if self.between_rollouts or not (self.eval_freq > 0 and self.n_calls % self.eval_freq == 0):
            return True
        return self.evaluate()

    def _on_training_start(self) -> None:
        self._next_eval = self.num_timesteps

    def _on_rollout_start(self) -> None:
        if self.between_rollouts and self.num_timesteps >= self._next_eval:
            self.evaluate()
            while self._next_eval <= self.num_timesteps:
                self._next_eval += self.eval_freq
