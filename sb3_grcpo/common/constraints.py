"""
Constraints for the PCPO update.

PCPO asks its constraint, once per update, for the linearised constraint ``a_eff . d + b <= 0`` on
the parameter change d, where ``a`` is the gradient of the per-step cost surrogate and
``a_eff = gradient_scale * a``. The algorithm owns the update; a constraint only says what it
constrains. :class:`AbsoluteCostConstraint` is plain PCPO's ``J_c <= cost_limit``; GRPCPO's
generalized-risk constraint (eq. 14 of the paper) is :class:`sb3_grcpo.grpcpo.risk_constraint.GeneralizedRiskConstraint`.
"""

import math
from dataclasses import dataclass
from typing import Any


@dataclass(frozen=True)
class Linearization:
    """
    The linearised constraint ``gradient_scale * a . d + b <= 0`` on a parameter change d.

    :param b: constraint value at the current policy on the scale of ``gradient_scale * a``
        (positive: violated)
    :param gradient_scale: factor on the per-step cost-surrogate gradient a
    :param cost_limit: the episode-cost limit this stands for (for logging; nan if none)
    :param recovery: the constraint is violated but cannot be linearised usefully (flat map):
        take a pure cost-decreasing step instead of a projection
    """

    b: float
    gradient_scale: float = 1.0
    cost_limit: float = math.nan
    recovery: bool = False


class CostConstraint:
    """
    Interface of a constraint on the episode cost J_c, asked by PCPO once per update.
    """

    def linearize(self, episode_cost: float, episode_length: float) -> Linearization:
        """
        :param episode_cost: J_c(pi_k), the mean undiscounted episode cost of recent episodes
        :param episode_length: T, the mean length of those episodes (turns a per-step gradient
            into an episode-scale one)
        :return: the linearised constraint at the current policy
        """
        raise NotImplementedError

    def update(self, episode_cost: float) -> None:
        """Called after each policy update (e.g. to adapt a threshold). Default: nothing."""

    def log_values(self) -> dict[str, float]:
        """:return: ``{logger key: value}`` recorded after each update."""
        return {}

    def state(self) -> dict[str, Any]:
        """:return: the mutable state to save with the model."""
        return {}

    def load_state(self, state: dict[str, Any]) -> None:
        """Restore what :meth:`state` returned."""


def per_step_violation(episode_cost: float, cost_limit: float, episode_length: float) -> float:
    """
    ``b = (J_c - d) / T``: the episode-cost violation on the per-step scale of the cost surrogate's
    gradient (SPEC section 4; the two public PCPO implementations mix an episode-sum b with a
    per-step a).

    :param episode_cost: J_c
    :param cost_limit: d
    :param episode_length: T (floored at 1)
    """
    return (episode_cost - cost_limit) / max(episode_length, 1.0)


class AbsoluteCostConstraint(CostConstraint):
    """
    Plain PCPO's constraint ``J_c(pi) <= d`` with an absolute episode-cost limit d (eq. 6).

    :param cost_limit: d, the largest allowed mean episode cost (>= 0)
    """

    def __init__(self, cost_limit: float):
        if not math.isfinite(cost_limit) or cost_limit < 0:
            raise ValueError(f"cost_limit must be a finite number >= 0, got {cost_limit!r}.")
        self.cost_limit = float(cost_limit)

    def linearize(self, episode_cost: float, episode_length: float) -> Linearization:
        return Linearization(b=per_step_violation(episode_cost, self.cost_limit, episode_length), cost_limit=self.cost_limit)

    def log_values(self) -> dict[str, float]:
        return {"train/cost_limit": self.cost_limit}
