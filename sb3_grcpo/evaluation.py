"""Evaluate a policy's return and safety cost: SB3's ``evaluate_policy`` plus ``info["cost"]``.

Costs are summed per episode from ``info["cost"]`` (set by :class:`sb3_grcpo.envs.TiltCost` or
any env following the Safety-Gymnasium convention) through ``evaluate_policy``'s per-step
callback, with the same episode bookkeeping as the rewards, so the i-th cost belongs to the
i-th reward.
"""

from __future__ import annotations

import math
from typing import Any

import gymnasium as gym
import numpy as np
from stable_baselines3.common.evaluation import evaluate_policy
from stable_baselines3.common.monitor import Monitor
from stable_baselines3.common.vec_env import (
    DummyVecEnv,
    VecEnv,
    VecMonitor,
    VecNormalize,
    is_vecenv_wrapped,
    unwrap_vec_wrapper,
)


class _CostRecorder:
    """``evaluate_policy`` callback: sums ``info["cost"]`` (and raw rewards) per env episode.

    An episode ends where ``evaluate_policy`` ends one: at ``done``, and when the env is
    Monitor-wrapped only where ``info`` holds Monitor's ``"episode"``.

    :param n_envs: number of envs of the VecEnv
    :param vec_normalize: the VecNormalize of the env, if any (its original rewards are summed)
    """

    def __init__(self, n_envs: int, vec_normalize: VecNormalize | None) -> None:
        self.vec_normalize = vec_normalize
        self.current_costs = np.zeros(n_envs)
        self.current_raw_rewards = np.zeros(n_envs)
        self.current_lengths = np.zeros(n_envs, dtype=int)
        self.episode_costs: list[float] = []
        self.episode_raw_rewards: list[float] = []
        self.episode_lengths: list[int] = []

    def __call__(self, locals_: dict[str, Any], globals_: dict[str, Any]) -> None:
        i, info = locals_["i"], locals_["info"]
        if "cost" not in info:
            raise ValueError(
                f"The env did not report info['cost'] (info keys: {sorted(info)}): wrap it in "
                "sb3_grcpo.envs.TiltCost, or use a registered id such as 'HopperTilt-v4'."
            )
        cost = float(info["cost"])
        if not math.isfinite(cost):
            raise ValueError(f"info['cost'] must be a finite float, got {info['cost']!r}.")
        self.current_costs[i] += cost
        self.current_lengths[i] += 1
        if self.vec_normalize is not None:
            self.current_raw_rewards[i] += float(self.vec_normalize.get_original_reward()[i])
        else:
            self.current_raw_rewards[i] += float(locals_["reward"])
        if locals_["done"] and (not locals_["is_monitor_wrapped"] or "episode" in info):
            self.episode_costs.append(float(self.current_costs[i]))
            self.episode_raw_rewards.append(float(self.current_raw_rewards[i]))
            self.episode_lengths.append(int(self.current_lengths[i]))
            self.current_costs[i] = 0.0
            self.current_raw_rewards[i] = 0.0
            self.current_lengths[i] = 0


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

    ``step_violation_rate`` is ``sum(episode_costs) / sum(episode_lengths)``: the share of
    violating steps for a 0/1 cost such as :class:`~sb3_grcpo.envs.TiltCost`'s (for another cost,
    the mean cost per step).

    :param model: anything with SB3's ``predict`` (an algorithm or a policy)
    :param env: a ``gym.Env`` or ``VecEnv`` whose steps report ``info["cost"]``
    :param n_eval_episodes: number of episodes (split over the envs as ``evaluate_policy`` does)
    :param deterministic: deterministic actions
    :return: dict with ``mean_reward``, ``std_reward``, ``mean_cost``, ``std_cost``,
        ``mean_length``, ``std_length``, ``violation_rate`` (share of episodes with cost > 0),
        ``step_violation_rate``, and the per-episode lists ``episode_rewards``,
        ``episode_costs``, ``episode_lengths``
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
    recorder = _CostRecorder(env.num_envs, vec_normalize)  # type: ignore[arg-type]
    try:
        if vec_normalize is not None:
            vec_normalize.training = False
        rewards, lengths = evaluate_policy(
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

    # the same test evaluate_policy makes
    is_monitor_wrapped = is_vecenv_wrapped(env, VecMonitor) or env.env_is_wrapped(Monitor)[0]
    if not is_monitor_wrapped:  # evaluate_policy summed what env.step returned: maybe normalised
        rewards, lengths = recorder.episode_raw_rewards, recorder.episode_lengths
    return summarize_episodes(rewards, recorder.episode_costs, lengths)  # type: ignore[arg-type]


def _is_monitor_wrapped(env: gym.Env) -> bool:
    while isinstance(env, gym.Wrapper):
        if isinstance(env, Monitor):
            return True
        env = env.env
    return False


def summarize_episodes(episode_rewards: list[float], episode_costs: list[float], episode_lengths: list[int]) -> dict[str, Any]:
    """Statistics of evaluated episodes (see :func:`evaluate_with_cost`).

    :param episode_rewards: return of each episode
    :param episode_costs: undiscounted cost of each episode
    :param episode_lengths: steps of each episode
    :return: the statistics dict
    """
    if not (len(episode_rewards) == len(episode_costs) == len(episode_lengths) > 0):
        raise ValueError(
            f"Need the same positive number of rewards, costs and lengths, got "
            f"{len(episode_rewards)}, {len(episode_costs)}, {len(episode_lengths)}."
        )
    rewards = np.asarray(episode_rewards, dtype=float)
    costs = np.asarray(episode_costs, dtype=float)
    lengths = np.asarray(episode_lengths, dtype=float)
    return {
        "mean_reward": float(rewards.mean()),
        "std_reward": float(rewards.std()),
        "mean_cost": float(costs.mean()),
        "std_cost": float(costs.std()),
        "mean_length": float(lengths.mean()),
        "std_length": float(lengths.std()),
        "violation_rate": float((costs > 0).mean()),
        "step_violation_rate": float(costs.sum() / lengths.sum()),
        "episode_rewards": [float(r) for r in rewards],
        "episode_costs": [float(c) for c in costs],
        "episode_lengths": [int(n) for n in episode_lengths],
    }
