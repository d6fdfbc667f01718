"""Cost-aware evaluation for the zoo: evaluation costs in ``evaluations.npz`` and a safety-aware
Optuna objective.

:func:`zoo_plugin.register` puts these in place of ``rl_zoo3.exp_manager.EvalCallback`` and
``rl_zoo3.exp_manager.TrialEvalCallback`` (the names the zoo's ExperimentManager builds its
evaluation callbacks from). With an env that reports no ``info["cost"]`` they behave exactly like
the zoo's own.

Objective (the trial value, what ``-optimize`` maximises) for pcpo/grpcpo::

    score = mean_reward - cost_penalty * max(0, mean_episode_cost - cost_budget)

over the evaluation episodes (deterministic, as the zoo evaluates), i.e. a fixed-multiplier
Lagrangian: return counts in full while the mean episode cost is within the budget, and every
cost unit (a tilted step) above it costs ``cost_penalty`` reward. The budget is fixed for the
study and is *not* the tuned ``cost_limit`` (a limit that grades itself would drift up). Defaults:
``cost_budget = 25`` (the package's default cost limit) and ``cost_penalty = 10`` (more than a step
typically earns on these robots, so trading tilted steps for reward does not pay); set them per run
with ``--hyperparams tuning_cost_budget:50 tuning_cost_penalty:5``. Other algorithms keep the zoo's
plain mean reward as the value. Every trial stores ``reward``, ``episode_cost``, ``violation_rate``
(share of episodes with any cost), ``step_violation_rate`` (costly steps / steps), ``score`` and
``worker`` (host:pid) as user attributes, so a finished study can be re-ranked by any other rule.
"""

from __future__ import annotations

import os
import socket
from dataclasses import dataclass
from typing import Any

import numpy as np
from rl_zoo3.callbacks import TrialEvalCallback
from stable_baselines3.common.callbacks import EvalCallback


@dataclass
class CostObjective:
    """The scalarised objective of a trial (see the module docstring).

    :param cost_budget: mean episode cost allowed without penalty
    :param cost_penalty: reward units lost per unit of mean episode cost above the budget
    """

    cost_budget: float = 25.0
    cost_penalty: float = 10.0

    def __post_init__(self) -> None:
        if not (np.isfinite(self.cost_budget) and self.cost_budget >= 0):
            raise ValueError(f"tuning_cost_budget must be a finite number >= 0, got {self.cost_budget!r}.")
        if not (np.isfinite(self.cost_penalty) and self.cost_penalty >= 0):
            raise ValueError(f"tuning_cost_penalty must be a finite number >= 0, got {self.cost_penalty!r}.")

    def score(self, mean_reward: float, mean_episode_cost: float) -> float:
        return float(mean_reward - self.cost_penalty * max(0.0, mean_episode_cost - self.cost_budget))


# The objective of this process' study; zoo_plugin.registration sets it from the tuning_* hyperparameters.
OBJECTIVE = CostObjective()


def episode_cost_stats(episode_costs: list[float], violating_steps: list[int], lengths: list[int]) -> dict[str, float]:
    """Mean episode cost, violation rate (share of episodes with cost > 0) and step violation rate."""
    costs = np.asarray(episode_costs, dtype=float)
    return {
        "episode_cost": float(costs.mean()),
        "violation_rate": float((costs > 0).mean()),
        "step_violation_rate": float(np.sum(violating_steps) / max(1, np.sum(lengths))),
    }


class CostEvalCallback(EvalCallback):
    """:class:`~stable_baselines3.common.callbacks.EvalCallback` that also sums ``info["cost"]`` per
    evaluation episode (through ``evaluate_policy``'s per-step callback).

    It logs ``eval/mean_ep_cost``, ``eval/violation_rate``, ``eval/step_violation_rate`` and writes
    ``costs`` (shape n_evaluations x n_eval_episodes, like ``results``) and ``violating_steps`` into
    ``evaluations.npz``, so ``python -m rl_zoo3.plots.all_plots ... -k costs`` plots evaluation costs.
    Takes the same arguments as EvalCallback.
    """

    def __init__(self, *args: Any, **kwargs: Any) -> None:
        super().__init__(*args, **kwargs)
        self.evaluations_costs: list[list[float]] = []
        self.evaluations_violating_steps: list[list[int]] = []
        self.last_cost_stats: dict[str, float] | None = None
        self._reset_cost_buffers()

    def _reset_cost_buffers(self) -> None:
        self._cost_seen = False
        self._running: dict[int, list[float]] = {}  # env index -> [cost, violating steps, steps]
        self._episode_costs: list[float] = []
        self._episode_violating_steps: list[int] = []
        self._episode_lengths: list[int] = []

    def _log_success_callback(self, locals_: dict[str, Any], globals_: dict[str, Any]) -> None:
        super()._log_success_callback(locals_, globals_)
        info = locals_["info"]
        running = self._running.setdefault(locals_["i"], [0.0, 0, 0])
        cost = info.get("cost")
        if cost is not None:
            self._cost_seen = True
            running[0] += float(cost)
            running[1] += int(float(cost) > 0)
        running[2] += 1
        # evaluate_policy counts an episode where Monitor reports one (not at every `done`, e.g. Atari lives)
        if locals_["done"] and (not locals_.get("is_monitor_wrapped", False) or "episode" in info):
            self._episode_costs.append(running[0])
            self._episode_violating_steps.append(int(running[1]))
            self._episode_lengths.append(int(running[2]))
            self._running[locals_["i"]] = [0.0, 0, 0]
            if self._cost_seen:
                # recorded before EvalCallback dumps the logger; the last episode leaves the full mean
                stats = episode_cost_stats(self._episode_costs, self._episode_violating_steps, self._episode_lengths)
                self.logger.record("eval/mean_ep_cost", stats["episode_cost"])
                self.logger.record("eval/violation_rate", stats["violation_rate"])
                self.logger.record("eval/step_violation_rate", stats["step_violation_rate"])

    def _score(self, mean_reward: float, cost_stats: dict[str, float] | None) -> float:
        """The value that stands for this evaluation (``last_mean_reward``): the mean reward here."""
        return mean_reward

    def _on_step(self) -> bool:
        evaluating = self.eval_freq > 0 and self.n_calls % self.eval_freq == 0
        if evaluating:
            self._reset_cost_buffers()
        continue_training = super()._on_step()
        if evaluating:
            self.last_cost_stats = None
            if self._cost_seen and self._episode_costs:
                self.last_cost_stats = episode_cost_stats(
                    self._episode_costs, self._episode_violating_steps, self._episode_lengths
                )
                if self.log_path is not None:
                    self.evaluations_costs.append(self._episode_costs)
                    self.evaluations_violating_steps.append(self._episode_violating_steps)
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
            self.last_mean_reward = self._score(self.last_mean_reward, self.last_cost_stats)
        return continue_training


def _is_constrained(model: Any) -> bool:
    from sb3_grcpo import PCPO

    return isinstance(model, PCPO)


class CostTrialEvalCallback(TrialEvalCallback, CostEvalCallback):
    """rl_zoo3's TrialEvalCallback with the cost-aware score: what the trial reports (for pruning)
    and returns is :data:`OBJECTIVE`'s score for pcpo/grpcpo models, and every evaluation stores
    reward and cost figures as trial user attributes. Same arguments as TrialEvalCallback."""

    def _init_callback(self) -> None:
        super()._init_callback()
        self.trial.set_user_attr("worker", f"{socket.gethostname()}:{os.getpid()}")

    def _score(self, mean_reward: float, cost_stats: dict[str, float] | None) -> float:
        attrs: dict[str, float] = {"reward": float(mean_reward)}
        score = float(mean_reward)
        if cost_stats is not None:
            attrs.update(cost_stats)
            if _is_constrained(self.model):
                score = OBJECTIVE.score(mean_reward, cost_stats["episode_cost"])
                attrs.update(cost_budget=OBJECTIVE.cost_budget, cost_penalty=OBJECTIVE.cost_penalty)
        attrs["score"] = score
        for key, value in attrs.items():
            self.trial.set_user_attr(key, value)
        return score


# This module may be what first imported rl_zoo3 (and so ran register() before the classes above
# existed): finish that registration now.
from zoo_plugin import registration as _registration  # noqa: E402

if _registration.is_registered():
    _registration.install_callbacks()
