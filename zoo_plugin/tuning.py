"""Cost-aware evaluation for the zoo: evaluation costs in ``evaluations.npz`` and a safety-aware
Optuna objective.

:func:`zoo_plugin.registration.install_callbacks` puts these in place of ``rl_zoo3.exp_manager.EvalCallback``
and ``rl_zoo3.exp_manager.TrialEvalCallback`` (the names the zoo's ExperimentManager builds its
evaluation callbacks from) when a manager reads its hyperparameters. This module does not import the
registration (no import cycle). ``CostEvalCallback`` is the package's
:class:`sb3_grcpo.evaluation.CostEvalCallback` (re-exported here); with an unconstrained model (e.g.
``--algo ppo``) on an env that reports no ``info["cost"]`` it behaves exactly like the zoo's own
EvalCallback (see :mod:`sb3_grcpo.common.costs` for the one rule on missing costs).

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
(share of episodes with any cost), ``step_violation_rate`` (cost / steps: costly steps / steps for a 0/1 cost), ``score`` and
``worker`` (host:pid) as user attributes, so a finished study can be re-ranked by any other rule.
"""

from __future__ import annotations

import os
import socket
from dataclasses import dataclass
from typing import Any

import numpy as np
from rl_zoo3.callbacks import TrialEvalCallback

from sb3_grcpo.evaluation import CostEvalCallback

__all__ = ["CostEvalCallback", "CostObjective", "CostTrialEvalCallback"]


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


def _is_constrained(model: Any) -> bool:
    from sb3_grcpo import PCPO

    return isinstance(model, PCPO)


class CostTrialEvalCallback(TrialEvalCallback, CostEvalCallback):
    """rl_zoo3's TrialEvalCallback with the cost-aware score: what the trial reports (for pruning)
    and returns is ``objective``'s score for pcpo/grpcpo models, and every evaluation stores
    reward and cost figures as trial user attributes.

    :param objective: the study's objective (default: ``CostObjective()``); the zoo builds this callback with
        TrialEvalCallback's arguments only, so :func:`zoo_plugin.registration.install_callbacks` binds it

    Other arguments: those of TrialEvalCallback.
    """

    def __init__(self, *args: Any, objective: CostObjective | None = None, **kwargs: Any) -> None:
        super().__init__(*args, **kwargs)
        self.objective = CostObjective() if objective is None else objective

    def _init_callback(self) -> None:
        super()._init_callback()
        self.trial.set_user_attr("worker", f"{socket.gethostname()}:{os.getpid()}")

    def _on_cost_evaluation(self, cost_stats: dict[str, Any] | None) -> None:
        # after CostEvalCallback's evaluation, before TrialEvalCallback reports last_mean_reward to the trial
        self.last_mean_reward = self._score(self.last_mean_reward, cost_stats)

    def _score(self, mean_reward: float, cost_stats: dict[str, Any] | None) -> float:
        """The value that stands for this evaluation; stores the figures as trial user attributes."""
        attrs: dict[str, float] = {"reward": float(mean_reward)}
        score = float(mean_reward)
        if cost_stats is not None:
            attrs.update(
                episode_cost=cost_stats["mean_cost"],
                violation_rate=cost_stats["violation_rate"],
                step_violation_rate=cost_stats["step_violation_rate"],
            )
            if _is_constrained(self.model):
                score = self.objective.score(mean_reward, cost_stats["mean_cost"])
                attrs.update(cost_budget=self.objective.cost_budget, cost_penalty=self.objective.cost_penalty)
        attrs["score"] = score
        for key, value in attrs.items():
            self.trial.set_user_attr(key, value)
        return score
