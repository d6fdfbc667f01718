"""
Per-step safety costs: the one reader of ``info["cost"]``, the one per-env episode tracker and the one
summary of finished episodes. Everything in the package that measures costs (PCPO's rollouts, GRPCPO's
Phase 1, :func:`~sb3_grcpo.evaluation.evaluate_with_cost`, the evaluation callback, the experiment runner,
the zoo plugin) goes through this module.

Convention (Safety-Gymnasium's): every ``env.step`` reports the step's cost as a finite number in
``info["cost"]``; :class:`sb3_grcpo.envs.TiltCost` and this package's registered ids do.

A missing cost is an error: :func:`read_cost` raises a ValueError that names the env and the fix, and so
does a cost that is not a number or not finite. The one exception is one explicit flag,
``read_cost(..., required=False)``, which reads a *missing* cost as None (a bad one still raises). Exactly
one caller sets it: :class:`~sb3_grcpo.evaluation.CostEvalCallback` while it evaluates a model that is not
constrained (not a PCPO/GRPCPO), because the zoo plugin puts that callback in place of the zoo's
``EvalCallback`` for every algorithm and env (e.g. ``ppo`` on ``CartPole-v1``): on an env that reports no
cost at all it then behaves as SB3's ``EvalCallback`` (no cost statistics). An env that reports a cost on
some steps and not on others is an error there too.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np
from stable_baselines3.common.vec_env import VecEnv

__all__ = [
    "COST_KEY",
    "COST_MEASURES",
    "DEFAULT_COST_MEASURE",
    "CostEpisode",
    "CostMeasurement",
    "EpisodeCostTracker",
    "check_cost_measure",
    "describe_sub_env",
    "env_horizon",
    "episode_cost_rates",
    "measure_cost",
    "read_cost",
    "read_costs",
    "record_episode_costs",
    "summarize_episodes",
]

#: The info key of the per-step cost.
COST_KEY = "cost"


def describe_sub_env(env: VecEnv, index: int) -> str:
    """A readable name of the ``index``-th sub-env of ``env`` for error messages (its id when registered)."""
    try:
        spec = env.get_attr("spec", [index])[0]
        if spec is not None and getattr(spec, "id", None):
            return f"env {spec.id!r} (sub-env {index})"
    except Exception:  # noqa: BLE001 - only for a message
        pass
    try:
        return f"env {type(env.get_attr('unwrapped', [index])[0]).__name__} (sub-env {index})"
    except Exception:  # noqa: BLE001
        return f"sub-env {index} of {type(env).__name__}"


def read_cost(info: dict[str, Any], where: str | Callable[[], str] = "The env", required: bool = True) -> float | None:
    """
    The cost of one step, ``info["cost"]``, as a finite float.

    :param info: the info of one (sub-)env's step
    :param where: names the env in the error messages, or a function that does (called only on an error),
        e.g. ``functools.partial(describe_sub_env, env, 0)``
    :param required: False: a missing cost reads as None (see the module docstring for the one caller)
    :return: the cost (None only when it is missing and ``required`` is False)
    :raises ValueError: when the cost is missing (and required), not a number, or not finite
    """
    if COST_KEY not in info:
        if not required:
            return None
        raise ValueError(
            f"{_name(where)} reports no info['cost'] (info keys: {sorted(info)}): constrained algorithms and their "
            "evaluations read a per-step cost from info['cost'] (the Safety-Gymnasium convention). Use one of "
            "sb3_grcpo's registered ids (e.g. 'HopperShortLeg-v4'), wrap your env in sb3_grcpo.envs.TiltCost, "
            "or set info['cost'] in your env's step()."
        )
    value = info[COST_KEY]
    try:
        cost = float(value)
    except (TypeError, ValueError) as error:
        raise ValueError(
            f"{_name(where)} reports info['cost']={value!r}, which is not a number: the per-step cost must be a finite float."
        ) from error
    if not math.isfinite(cost):
        raise ValueError(
            f"{_name(where)} reports a non-finite info['cost'] ({cost}): the per-step cost must be a finite float; "
            "check the env's cost computation."
        )
    return cost


def _name(where: str | Callable[[], str]) -> str:
    return where if isinstance(where, str) else where()


def read_costs(infos: Sequence[dict[str, Any]], env: VecEnv) -> np.ndarray:
    """
    The costs of one vectorised step: :func:`read_cost` for each sub-env (a missing cost is an error).

    :param infos: the infos returned by ``env.step``
    :param env: the VecEnv (its sub-env is named in an error)
    :return: costs, shape (n_envs,), float64
    """
    costs = np.empty(len(infos), dtype=np.float64)
    for index, info in enumerate(infos):
        costs[index] = read_cost(info, lambda index=index: describe_sub_env(env, index))  # type: ignore[misc]
    return costs


@dataclass(frozen=True)
class CostEpisode:
    """
    One finished episode, as :class:`EpisodeCostTracker` measured it.

    :param cost: the undiscounted episode cost, the sum of its per-step costs
    :param length: its number of steps (>= 1)
    :param reward: its undiscounted reward (None when the tracker was not given rewards)
    :param violating_steps: its number of steps with a cost > 0
    :param step_costs: the cost of each of its steps (only when the tracker keeps them), shape (length,)
    """

    cost: float
    length: int
    reward: float | None = None
    violating_steps: int = 0
    step_costs: np.ndarray | None = None

    @property
    def cost_rate(self) -> float:
        """The episode's mean cost per step, ``cost / length``."""
        return self.cost / self.length


class EpisodeCostTracker:
    """
    The episodes in progress of a VecEnv's sub-envs: running cost, length, reward, steps with a cost > 0
    and (optionally) the per-step costs; each finished episode comes out as a :class:`CostEpisode`.

    Feed it either one vectorised step at a time (:meth:`step`) or one sub-env's step at a time
    (:meth:`step_env`, e.g. from ``evaluate_policy``'s per-step callback).

    :param n_envs: number of sub-envs
    :param keep_step_costs: also record each step's cost (``CostEpisode.step_costs``)
    """

    def __init__(self, n_envs: int, keep_step_costs: bool = False) -> None:
        if int(n_envs) != n_envs or n_envs < 1:
            raise ValueError(f"n_envs must be a positive integer, got {n_envs!r}.")
        self.n_envs = int(n_envs)
        self.keep_step_costs = keep_step_costs
        self.running_cost = np.zeros(self.n_envs, dtype=np.float64)
        self.running_length = np.zeros(self.n_envs, dtype=np.int64)
        self.running_reward = np.zeros(self.n_envs, dtype=np.float64)
        self.running_violating_steps = np.zeros(self.n_envs, dtype=np.int64)
        self._step_costs: list[list[float]] = [[] for _ in range(self.n_envs)]

    def step(self, costs: np.ndarray, dones: np.ndarray, rewards: np.ndarray | None = None) -> list[CostEpisode]:
        """
        Add one vectorised step.

        :param costs: each sub-env's cost of this step, shape (n_envs,)
        :param dones: whether this step ended each sub-env's episode, shape (n_envs,)
        :param rewards: each sub-env's reward of this step (None: rewards are not tracked)
        :return: the episodes this step finished, in sub-env order
        """
        costs = np.asarray(costs, dtype=np.float64)
        self.running_cost += costs
        self.running_length += 1
        self.running_violating_steps += costs > 0
        if rewards is not None:
            self.running_reward += np.asarray(rewards, dtype=np.float64)
        if self.keep_step_costs:
            for index in range(self.n_envs):
                self._step_costs[index].append(float(costs[index]))
        return [self._finish(int(index), rewards is not None) for index in np.flatnonzero(dones)]

    def step_env(self, index: int, cost: float, done: bool, reward: float | None = None) -> CostEpisode | None:
        """
        Add one step of sub-env ``index``.

        :param index: the sub-env
        :param cost: its cost of this step
        :param done: whether this step ended its episode
        :param reward: its reward of this step (None: rewards are not tracked)
        :return: the finished episode when ``done``, else None
        """
        self.running_cost[index] += cost
        self.running_length[index] += 1
        self.running_violating_steps[index] += int(cost > 0)
        if reward is not None:
            self.running_reward[index] += reward
        if self.keep_step_costs:
            self._step_costs[index].append(float(cost))
        return self._finish(index, reward is not None) if done else None

    def _finish(self, index: int, with_reward: bool) -> CostEpisode:
        episode = CostEpisode(
            cost=float(self.running_cost[index]),
            length=int(self.running_length[index]),
            reward=float(self.running_reward[index]) if with_reward else None,
            violating_steps=int(self.running_violating_steps[index]),
            step_costs=np.asarray(self._step_costs[index], dtype=np.float64) if self.keep_step_costs else None,
        )
        self.reset(index)
        return episode

    def reset(self, index: int | None = None) -> None:
        """Forget the episode in progress of sub-env ``index`` (None: of every sub-env)."""
        indices = range(self.n_envs) if index is None else [index]
        for i in indices:
            self.running_cost[i] = 0.0
            self.running_length[i] = 0
            self.running_reward[i] = 0.0
            self.running_violating_steps[i] = 0
            self._step_costs[i] = []


def record_episode_costs(logger: Any, episodes: Sequence[CostEpisode]) -> None:
    """
    Record the rollout statistics of finished episodes (:func:`summarize_episodes`) in an SB3 logger:
    ``rollout/ep_cost_mean``, ``rollout/violation_rate`` and ``rollout/step_violation_rate``; nothing without episodes.

    :param logger: the SB3 logger (``model.logger``)
    :param episodes: the finished episodes (e.g. the last ``stats_window_size``)
    """
    if not episodes:
        return
    stats = summarize_episodes([episode.cost for episode in episodes], [episode.length for episode in episodes])
    logger.record("rollout/ep_cost_mean", stats["mean_cost"])
    logger.record("rollout/violation_rate", stats["violation_rate"])
    logger.record("rollout/step_violation_rate", stats["step_violation_rate"])


def episode_cost_rates(episode_costs: Sequence[float] | np.ndarray, episode_lengths: Sequence[int] | np.ndarray) -> np.ndarray:
    """Each episode's mean cost per step, ``cost_i / length_i`` (lengths must be >= 1), float64."""
    return np.asarray(episode_costs, dtype=np.float64) / np.asarray(episode_lengths, dtype=np.float64)


def pooled_rate_standard_error(
    episode_costs: Sequence[float] | np.ndarray, episode_lengths: Sequence[int] | np.ndarray
) -> float:
    """
    The standard error of the pooled cost rate ``R = sum(cost_i) / sum(length_i)`` over n independent episodes
    (the ratio estimator's, by the delta method): ``sqrt(sum((cost_i - R length_i)^2) / (n (n - 1))) / mean(length)``.

    The pooled rate is what the "rate" measure constrains: the long-run cost per step of a policy whose episodes
    restart, ``E[episode cost] / E[episode length]``, which is what a rollout's cost / steps estimates. The mean of
    the per-episode rates is another quantity (it weighs a short episode as much as a long one).

    :param episode_costs: cost of each episode
    :param episode_lengths: steps of each episode (each >= 1)
    :return: the standard error (nan for fewer than 2 episodes)
    """
    costs = np.asarray(episode_costs, dtype=np.float64)
    lengths = np.asarray(episode_lengths, dtype=np.float64)
    n = len(costs)
    if n < 2:
        return math.nan
    rate = costs.sum() / lengths.sum()
    residuals = costs - rate * lengths
    return float(math.sqrt(float(np.sum(residuals**2)) / (n * (n - 1))) / lengths.mean())


def summarize_episodes(
    episode_costs: Sequence[float] | np.ndarray,
    episode_lengths: Sequence[int] | np.ndarray,
    episode_rewards: Sequence[float] | np.ndarray | None = None,
) -> dict[str, Any]:
    """
    The statistics of finished episodes; the one place violation statistics are computed.

    - ``mean_cost``, ``std_cost``: of the episode costs
    - ``mean_length``, ``std_length``: of the episode lengths
    - ``violation_rate``: the share of episodes with a cost > 0
    - ``step_violation_rate``: ``sum(costs) / sum(lengths)``, the share of violating steps for a 0/1 cost
      such as :class:`~sb3_grcpo.envs.TiltCost`'s (for another cost, the mean cost per step over all steps)
    - ``mean_cost_rate``, ``std_cost_rate``: of the per-episode cost rates ``cost_i / length_i``
    - ``episode_costs``, ``episode_lengths``: the per-episode lists
    - with rewards: ``mean_reward``, ``std_reward`` and ``episode_rewards``

    (standard deviations are population ones, numpy's default)

    :param episode_costs: undiscounted cost of each episode
    :param episode_lengths: steps of each episode (each >= 1)
    :param episode_rewards: return of each episode (None: no reward statistics)
    :return: the statistics (keys in the order: reward statistics, cost, length and violation statistics, the
        per-episode lists, the cost rates)
    :raises ValueError: without episodes, or when the lists differ in length
    """
    sizes = [len(episode_costs), len(episode_lengths)] + ([] if episode_rewards is None else [len(episode_rewards)])
    if len(set(sizes)) != 1 or sizes[0] == 0:
        names = "costs and lengths" if episode_rewards is None else "rewards, costs and lengths"
        raise ValueError(f"Need the same positive number of {names}, got {', '.join(map(str, sizes))}.")
    costs = np.asarray(episode_costs, dtype=float)
    lengths = np.asarray(episode_lengths, dtype=float)
    if np.any(lengths < 1):
        raise ValueError(f"Episode lengths must be >= 1, got {np.asarray(episode_lengths).tolist()}.")
    rates = episode_cost_rates(costs, lengths)
    stats: dict[str, Any] = {}
    if episode_rewards is not None:
        rewards = np.asarray(episode_rewards, dtype=float)
        stats.update(mean_reward=float(rewards.mean()), std_reward=float(rewards.std()))
    stats.update(
        mean_cost=float(costs.mean()),
        std_cost=float(costs.std()),
        mean_length=float(lengths.mean()),
        std_length=float(lengths.std()),
        violation_rate=float((costs > 0).mean()),
        step_violation_rate=float(costs.sum() / lengths.sum()),
    )
    if episode_rewards is not None:
        stats["episode_rewards"] = [float(r) for r in rewards]
    stats.update(
        episode_costs=[float(c) for c in costs],
        episode_lengths=[int(n) for n in episode_lengths],
        mean_cost_rate=float(rates.mean()),
        std_cost_rate=float(rates.std()),
    )
    return stats


#: What a constraint limits: the mean episode cost ("episode", the paper's J_c) or the mean cost per step ("rate").
COST_MEASURES = ("episode", "rate")
#: The package's default measure: the rate, which a policy cannot meet by ending its episodes sooner (the
#: robustness study, ``benchmarks/results/robustness/``); "episode" is the papers' form.
DEFAULT_COST_MEASURE = "rate"


@dataclass(frozen=True)
class CostMeasurement:
    """
    The cost of the current policy, as one update's constraint sees it.

    :param value: what the constraint compares with its limit: J_c, a mean episode cost ("episode"), or the
        mean cost per step ("rate")
    :param per_step_scale: the factor that puts ``value`` on the per-step scale of the cost surrogate's
        gradient: T, the mean episode length, for "episode" (``b = (J_c - d) / T``); 1 for "rate"
    :param cost_rate: the rollout's mean cost per step
    :param episode_length: the mean length of the episodes the value rests on (nan when none finished)
    :param n_episodes: how many finished episodes it rests on
    :param standard_error: the standard error of ``value`` (nan where it cannot be estimated): for "rate", of the
        pooled rate over the rollout's episode segments (:func:`pooled_rate_standard_error`); for "episode", of
        the mean over the finished episodes
    """

    value: float
    per_step_scale: float
    cost_rate: float
    episode_length: float
    n_episodes: int
    standard_error: float = math.nan


def confident_cost(value: float, standard_error: float, sigmas: float) -> float:
    """
    The cost a constraint holds to its limit: the measured ``value`` plus ``sigmas`` of its standard errors (an
    upper confidence bound), or ``value`` itself for ``sigmas = 0`` or an error that could not be estimated (nan).
    """
    if sigmas > 0.0 and math.isfinite(standard_error):
        return float(value + sigmas * standard_error)
    return float(value)


def check_cost_measure(cost_measure: str) -> str:
    """:return: ``cost_measure`` if it is one of :data:`COST_MEASURES`; else a ValueError naming them."""
    if cost_measure not in COST_MEASURES:
        raise ValueError(f"Unknown cost_measure {cost_measure!r}: use 'episode' (the paper's J_c) or 'rate' (cost per step).")
    return cost_measure


def env_horizon(env: VecEnv) -> int | None:
    """
    H, the episode horizon of the first sub-env: its registered ``max_episode_steps``, else the
    ``max_episode_steps`` of a ``gymnasium.wrappers.TimeLimit`` in its wrappers; None when it has neither.
    """
    for attribute in ("spec", "_max_episode_steps"):
        try:
            value = env.get_attr(attribute, [0])[0]
        except Exception:  # noqa: BLE001 - an env without it has no known horizon
            continue
        steps = getattr(value, "max_episode_steps", None) if attribute == "spec" else value
        if steps:
            return int(steps)
    return None


def measure_cost(
    measure: str,
    rollout_cost: float,
    rollout_steps: int,
    episodes: Sequence[CostEpisode],
    horizon: float,
    segments: Sequence[tuple[float, int]] = (),
) -> CostMeasurement:
    """
    The current policy's cost on its own rollout (the policy's own steps, finished and unfinished episodes alike).

    - ``"rate"``: ``rollout_cost / rollout_steps``, the mean cost per step. Ending an episode sooner does not
      lower it.
    - ``"episode"``: the mean cost and length of ``episodes`` (the episodes that finished in the rollout, or a
      window of recent ones); when none finished, the rollout's rate times ``horizon`` stands in for J_c
      (an episode of ``horizon`` steps at the current rate).

    :param measure: "episode" or "rate"
    :param rollout_cost: the sum of the rollout's per-step costs (undiscounted, not bootstrapped)
    :param rollout_steps: its number of steps (over all envs, >= 1)
    :param episodes: the finished episodes J_c rests on
    :param horizon: the episode length to assume when no episode finished (the env's time limit if known)
    :param segments: the rollout cut at episode ends, each sub-env's steps between two ends (or an end and the
        rollout's start or end) as ``(cost, steps)``: the units of the rate's standard error (none: nan)
    :return: the measurement
    """
    check_cost_measure(measure)
    if rollout_steps < 1:
        raise ValueError(f"A cost measurement needs a rollout of >= 1 step, got {rollout_steps}.")
    rate = float(rollout_cost) / rollout_steps
    length = float(np.mean([episode.length for episode in episodes])) if episodes else math.nan
    if measure == "rate":
        se = pooled_rate_standard_error(*zip(*segments, strict=True)) if len(segments) >= 2 else math.nan
        return CostMeasurement(rate, 1.0, rate, length, len(episodes), se)
    if episodes:
        costs = np.array([episode.cost for episode in episodes], dtype=np.float64)
        se = float(costs.std(ddof=1) / math.sqrt(len(costs))) if len(costs) >= 2 else math.nan
        return CostMeasurement(float(costs.mean()), length, rate, length, len(episodes), se)
    horizon = max(float(horizon), 1.0)
    return CostMeasurement(rate * horizon, horizon, rate, math.nan, 0)
