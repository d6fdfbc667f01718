"""
Constraints for the PCPO update.

PCPO asks its constraint, once per update, for the linearised constraint ``a_eff . d + b <= 0`` on
the parameter change d, where ``a`` is the gradient of the per-step cost surrogate and
``a_eff = gradient_scale * a``. The algorithm owns the update; a constraint only says what it
constrains. :class:`AbsoluteCostConstraint` is plain PCPO's ``J_c <= cost_limit``; GRPCPO's
generalized-risk constraint (eq. 14 of the paper) lives beside it.
"""

import math
from dataclasses import dataclass
from statistics import NormalDist
from typing import Any, Protocol

from sb3_grcpo.common.risk import adaptive_threshold_update, validate_threshold_bounds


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


RISK_LINEARIZATIONS = ("quantile", "chain")


class RiskMap(Protocol):
    """A monotone map from an episode cost J_c to a risk percentile p_hat, with its inverse and slope."""

    def risk_percentile(self, episode_cost: float) -> float: ...

    def cost_quantile(self, percentile: float) -> float: ...

    def risk_gradient(self, episode_cost: float) -> float: ...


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

    def risk_percentile(self, episode_cost: float) -> float:
        return self._normal.cdf((episode_cost - self.mu_ref) / self.sigma_ref)

    def cost_quantile(self, percentile: float) -> float:
        clipped = min(max(percentile, 1e-6), 1.0 - 1e-6)
        return self.mu_ref + self.sigma_ref * self._normal.inv_cdf(clipped)

    def risk_gradient(self, episode_cost: float) -> float:
        return self._normal.pdf((episode_cost - self.mu_ref) / self.sigma_ref) / self.sigma_ref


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

    :param risk_map: h_psi (a :class:`~sb3_grcpo.common.risk.GeneralizedRiskNetwork`) or a
        :class:`GaussianRiskMap`
    :param delta_target: delta_target, the risk percentile aimed at
    :param alpha: alpha, the threshold's learning rate
    :param delta_min: lower clip of delta_t
    :param delta_max: upper clip of delta_t
    :param linearization: "quantile" or "chain"
    :param adaptive: adapt delta_t by eq. 15 (False: delta_t = delta_target throughout)
    :param min_slope: below this ``dp_hat/dC~`` the chain form counts h_psi as flat
    """

    def __init__(
        self,
        risk_map: RiskMap,
        delta_target: float = 0.5,
        alpha: float = 0.02,
        delta_min: float = 0.1,
        delta_max: float = 0.9,
        linearization: str = "quantile",
        adaptive: bool = True,
        min_slope: float = 1e-3,
    ):
        if linearization not in RISK_LINEARIZATIONS:
            raise ValueError(f"Unknown risk_linearization {linearization!r}: use 'quantile' (default) or 'chain'.")
        validate_threshold_bounds(delta_min, delta_target, delta_max, alpha)
        self.risk_map = risk_map
        self.delta_target = delta_target
        self.alpha = alpha
        self.delta_min = delta_min
        self.delta_max = delta_max
        self.linearization = linearization
        self.adaptive = adaptive
        self.min_slope = min_slope
        self.delta_t = delta_target
        self.n_recoveries = 0
        self._last: dict[str, float] = {}

    def linearize(self, episode_cost: float, episode_length: float) -> Linearization:
        risk_percentile = self.risk_map.risk_percentile(episode_cost)
        risk_cost_limit = self.risk_map.cost_quantile(self.delta_t)
        self._last = {
            "train/risk_percentile": risk_percentile,
            "train/risk_threshold": self.delta_t,
            "train/risk_cost_limit": risk_cost_limit,
        }
        if self.linearization == "quantile":
            return Linearization(
                b=per_step_violation(episode_cost, risk_cost_limit, episode_length), cost_limit=risk_cost_limit
            )
        slope = self.risk_map.risk_gradient(episode_cost)  # dp_hat / dJ_c
        b = risk_percentile - self.delta_t
        sigma = getattr(self.risk_map, "sigma_ref", 1.0)
        flat = slope * float(sigma) < self.min_slope
        self._last["train/risk_slope"] = slope
        # the cost the first-order model puts at p_hat = delta_t; meaningless where h_psi is flat
        self._last["train/risk_implied_target"] = math.nan if flat else episode_cost - b / slope
        if flat and b > 0:
            self.n_recoveries += 1
        self._last["train/risk_recoveries"] = float(self.n_recoveries)
        return Linearization(
            b=b, gradient_scale=slope * max(episode_length, 1.0), cost_limit=risk_cost_limit, recovery=flat and b > 0
        )

    def update(self, episode_cost: float) -> None:
        if not self.adaptive:
            return
        risk_percentile = self._last.get("train/risk_percentile", self.risk_map.risk_percentile(episode_cost))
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
