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
    Interface of a constraint on the measured cost J_c, asked by PCPO once per update.

    What J_c is depends on PCPO's ``cost_measure`` (:class:`~sb3_grcpo.common.costs.CostMeasurement`): the mean
    episode cost ("episode", the paper's) or the rollout's cost per step ("rate"). A constraint compares it with
    a limit in the same units.
    """

    def linearize(self, measured_cost: float, per_step_scale: float) -> Linearization:
        """
        :param measured_cost: J_c(pi_k), the cost of the current policy in the cost measure's units
        :param per_step_scale: what turns the per-step cost gradient into the measure's scale: T, the mean
            episode length, for "episode"; 1 for "rate"
        :return: the linearised constraint at the current policy
        """
        raise NotImplementedError

    def update(self, measured_cost: float) -> None:
        """Called after each policy update (e.g. to adapt a threshold). Default: nothing."""

    def log_values(self) -> dict[str, float]:
        """:return: ``{logger key: value}`` recorded after each update."""
        return {}

    def state(self) -> dict[str, Any]:
        """:return: the mutable state to save with the model."""
        return {}

    def load_state(self, state: dict[str, Any]) -> None:
        """Restore what :meth:`state` returned."""


def per_step_violation(measured_cost: float, cost_limit: float, per_step_scale: float) -> float:
    """
    ``b = (J_c - d) / T``: the violation on the per-step scale of the cost surrogate's gradient a, which
    is a per-step mean (the two public PCPO implementations mix an episode-sum b with a per-step a, which
    makes the projection ~T times too weak). Under the rate measure T = 1 and b = J_c - d.

    :param measured_cost: J_c
    :param cost_limit: d
    :param per_step_scale: T (floored at 1)
    """
    return (measured_cost - cost_limit) / max(per_step_scale, 1.0)


class AbsoluteCostConstraint(CostConstraint):
    """
    Plain PCPO's constraint ``J_c(pi) <= d`` with an absolute episode-cost limit d (eq. 6).

    :param cost_limit: d, the largest allowed mean episode cost (>= 0)
    """

    def __init__(self, cost_limit: float):
        if not math.isfinite(cost_limit) or cost_limit < 0:
            raise ValueError(f"cost_limit must be a finite number >= 0, got {cost_limit!r}.")
        self.cost_limit = float(cost_limit)

    def linearize(self, measured_cost: float, per_step_scale: float) -> Linearization:
        return Linearization(b=per_step_violation(measured_cost, self.cost_limit, per_step_scale), cost_limit=self.cost_limit)

    def log_values(self) -> dict[str, float]:
        return {"train/cost_limit": self.cost_limit}
