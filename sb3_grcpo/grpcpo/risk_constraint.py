"""
GRPCPO's constraint (eq. 14 of the paper) and its adaptive threshold (eq. 15): "risk percentile
p_hat <= delta_t", linearised for PCPO's projection, with delta_t moving toward delta_target.
"""

import math
from statistics import NormalDist
from typing import Any, Protocol

import numpy as np

from sb3_grcpo.common.constraints import CostConstraint, Linearization, per_step_violation

#: The thresholds' defaults (the paper's): delta_min, delta_target, delta_max, and eq. 15's learning rate alpha.
DEFAULT_DELTAS: dict[str, float] = {"delta_min": 0.1, "delta_target": 0.5, "delta_max": 0.9}
DEFAULT_ALPHA = 0.02


def validate_threshold_bounds(delta_min: float, delta_target: float, delta_max: float, alpha: float) -> None:
    """
    Check the settings of eq. 15: ``0 <= delta_min <= delta_target <= delta_max <= 1`` and ``alpha >= 0``.

    :raises ValueError: naming the values and the fix
    """
    values = f"delta_min={delta_min}, delta_target={delta_target}, delta_max={delta_max}"
    if not (0.0 <= delta_min <= delta_target <= delta_max <= 1.0):
        raise ValueError(
            f"Risk thresholds must satisfy 0 <= delta_min <= delta_target <= delta_max <= 1 (percentiles), "
            f"got {values}: reorder them or bring them into [0, 1] (defaults 0.1, 0.5, 0.9)."
        )
    if not alpha >= 0.0:
        raise ValueError(
            f"The threshold's learning rate alpha must be >= 0 (0 fixes delta_t), got alpha={alpha} (default 0.02)."
        )


def adaptive_threshold_update(
    delta_t: float, risk_percentile: float, delta_target: float, alpha: float, delta_min: float, delta_max: float
) -> float:
    """
    Eq. 15: ``delta_{t+1} = clip(delta_t - alpha (p_hat_t - delta_target), delta_min, delta_max)``.

    An integral controller on the risk percentile: while p_hat is above delta_target the allowed
    percentile tightens (down to delta_min), while it is below it loosens (up to delta_max).

    :param delta_t: the current threshold delta_t
    :param risk_percentile: p_hat_t, the observed risk percentile of the current policy
    :param delta_target: delta_target
    :param alpha: alpha, the step size
    :param delta_min: lower clip bound
    :param delta_max: upper clip bound
    :return: delta_{t+1}
    """
    return float(np.clip(delta_t - alpha * (risk_percentile - delta_target), delta_min, delta_max))


RISK_LINEARIZATIONS = ("quantile", "chain")


class RiskMap(Protocol):
    """A monotone map from a measured cost J_c (an episode cost or a cost rate) to a risk percentile p_hat, with
    its inverse and slope."""

    def risk_percentile(self, measured_cost: float) -> float: ...

    def cost_quantile(self, percentile: float) -> float: ...

    def risk_gradient(self, measured_cost: float) -> float: ...


class GaussianRiskMap:
    """
    The map without a risk network (the paper's "w/o generalized risk network" ablation): the
    constraint acts on the normalised cost C~ = (J_c - mu_ref) / sigma_ref directly, with thresholds
    in normalised-cost units z = Phi^-1(delta), so that delta keeps its meaning under a Gaussian
    model of the reference costs: p_hat = Phi(C~).

    :param mu_ref: mean reference episode cost
    :param sigma_ref: standard deviation of the reference episode costs (> 0)
    """

    def __init__(self, mu_ref: float, sigma_ref: float):
        self.mu_ref = float(mu_ref)
        self.sigma_ref = float(sigma_ref)
        self._normal = NormalDist()

    def risk_percentile(self, measured_cost: float) -> float:
        return self._normal.cdf((measured_cost - self.mu_ref) / self.sigma_ref)

    def cost_quantile(self, percentile: float) -> float:
        clipped = min(max(percentile, 1e-6), 1.0 - 1e-6)
        return self.mu_ref + self.sigma_ref * self._normal.inv_cdf(clipped)

    def risk_gradient(self, measured_cost: float) -> float:
        return self._normal.pdf((measured_cost - self.mu_ref) / self.sigma_ref) / self.sigma_ref


class GeneralizedRiskConstraint(CostConstraint):
    """
    GRPCPO's constraint (eq. 14): ``p_hat = h_psi(C~(pi), mu_ref, sigma_ref, m) <= delta_t``, with the
    adaptive threshold of eq. 15,
    ``delta_{t+1} = clip(delta_t - alpha (p_hat_t - delta_target), delta_min, delta_max)``, delta_0 = delta_target.

    Two linearisations for the PCPO projection:

    - ``"quantile"`` (default): h_psi is monotone, so eq. 14's feasible set is exactly
      ``J_c <= d_t = mu_ref + sigma_ref * h_psi^-1(delta_t)``; it is projected onto with PCPO's own
      linearisation of J_c, ``b = (J_c - d_t) / T``. Nothing but what PCPO always linearises is
      linearised.
    - ``"chain"`` (the literal reading): linearise h_psi(C~(theta)) itself,
      ``b = p_hat - delta_t`` with the factor ``dp_hat/dJ_c * T`` on the per-step cost gradient
      (``dp_hat/dJ_c = h_psi'(C~) / sigma_ref``). Where h_psi is flat the step asks for impossible
      costs; when it is violated there, a pure cost-decreasing recovery step is taken instead.

    The threshold is an integral controller: it pulls p_hat toward delta_target from both sides
    (tightening while the constraint is missed, loosening up to delta_max while it is met).

    :param risk_map: h_psi (a :class:`~sb3_grcpo.grpcpo.risk_network.GeneralizedRiskNetwork`) or a
        :class:`GaussianRiskMap`
    :param delta_target: delta_target, the risk percentile aimed at
    :param alpha: alpha, the threshold's learning rate
    :param delta_min: lower clip of delta_t
    :param delta_max: upper clip of delta_t
    :param linearization: "quantile" or "chain"
    :param adaptive: adapt delta_t by eq. 15 (False: delta_t = delta_target throughout)
    :param min_slope: below this ``dp_hat/dC~`` the chain form counts h_psi as flat
    :param min_cost_limit: the lowest limit, in the measure's units (GRPCPO: the lowest cost of a reference
        episode): where delta_t's quantile falls below it, the quantile form takes it as ``d_t`` and the chain form
        compares p_hat with its percentile instead of delta_t. None: no floor
    """

    def __init__(
        self,
        risk_map: RiskMap,
        delta_target: float = DEFAULT_DELTAS["delta_target"],
        alpha: float = DEFAULT_ALPHA,
        delta_min: float = DEFAULT_DELTAS["delta_min"],
        delta_max: float = DEFAULT_DELTAS["delta_max"],
        linearization: str = "quantile",
        adaptive: bool = True,
        min_slope: float = 1e-3,
        min_cost_limit: float | None = None,
    ):
        if linearization not in RISK_LINEARIZATIONS:
            raise ValueError(
                f"Unknown risk_linearization {linearization!r}: use one of {list(RISK_LINEARIZATIONS)} (default "
                f"{RISK_LINEARIZATIONS[0]!r})."
            )
        validate_threshold_bounds(delta_min, delta_target, delta_max, alpha)
        self.risk_map = risk_map
        self.delta_target = delta_target
        self.alpha = alpha
        self.delta_min = delta_min
        self.delta_max = delta_max
        self.linearization = linearization
        self.adaptive = adaptive
        self.min_slope = min_slope
        self.min_cost_limit = min_cost_limit
        self.delta_t = delta_target
        self.n_recoveries = 0
        self._last: dict[str, float] = {}

    def cost_limit(self, delta: float | None = None) -> float:
        """
        The cost limit a threshold stands for: ``d = mu_ref + sigma_ref * h_psi^-1(delta)``, never below
        ``min_cost_limit``.

        :param delta: the threshold (default: the current delta_t)
        """
        return self._floored(self.risk_map.cost_quantile(self.delta_t if delta is None else delta))

    def _floored(self, quantile: float) -> float:
        return quantile if self.min_cost_limit is None else max(quantile, float(self.min_cost_limit))

    def linearize(self, measured_cost: float, per_step_scale: float) -> Linearization:
        risk_percentile = self.risk_map.risk_percentile(measured_cost)
        quantile = self.risk_map.cost_quantile(self.delta_t)
        risk_cost_limit = self._floored(quantile)
        threshold = self.delta_t
        floored = risk_cost_limit > quantile
        if floored:
            threshold = max(threshold, self.risk_map.risk_percentile(risk_cost_limit))
        self._last = {
            "train/risk_percentile": risk_percentile,
            "train/risk_threshold": self.delta_t,
            "train/risk_cost_limit": risk_cost_limit,
            **({"train/risk_limit_floored": float(floored)} if self.min_cost_limit is not None else {}),
        }
        if self.linearization == "quantile":
            return Linearization(
                b=per_step_violation(measured_cost, risk_cost_limit, per_step_scale), cost_limit=risk_cost_limit
            )
        slope = self.risk_map.risk_gradient(measured_cost)  # dp_hat / dJ_c
        b = risk_percentile - threshold
        sigma = getattr(self.risk_map, "sigma_ref", 1.0)
        flat = slope * float(sigma) < self.min_slope
        self._last["train/risk_slope"] = slope
        # the cost the first-order model puts at p_hat = delta_t; meaningless where h_psi is flat
        self._last["train/risk_implied_target"] = math.nan if flat else measured_cost - b / slope
        if flat and b > 0:
            self.n_recoveries += 1
        self._last["train/risk_recoveries"] = float(self.n_recoveries)
        return Linearization(
            b=b, gradient_scale=slope * max(per_step_scale, 1.0), cost_limit=risk_cost_limit, recovery=flat and b > 0
        )

    def update(self, measured_cost: float) -> None:
        if not self.adaptive:
            return
        risk_percentile = self._last.get("train/risk_percentile", self.risk_map.risk_percentile(measured_cost))
        self.delta_t = adaptive_threshold_update(
            self.delta_t, risk_percentile, self.delta_target, self.alpha, self.delta_min, self.delta_max
        )

    def log_values(self) -> dict[str, float]:
        at_bound = self.delta_t <= self.delta_min or self.delta_t >= self.delta_max
        return {**self._last, "train/risk_threshold_next": self.delta_t, "train/risk_threshold_at_bound": float(at_bound)}

    def state(self) -> dict[str, Any]:
        return {"delta_t": self.delta_t, "n_recoveries": self.n_recoveries}

    def load_state(self, state: dict[str, Any]) -> None:
        self.delta_t = float(state.get("delta_t", self.delta_target))
        self.n_recoveries = int(state.get("n_recoveries", 0))
