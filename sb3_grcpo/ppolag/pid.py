"""
The PID Lagrangian multiplier of Stooke, Achiam and Abbeel, "Responsive Safety in Reinforcement Learning by PID
Lagrangian Methods" (ICML 2020), in the form OmniSafe's CPPOPID uses.

Once per update, with J_C the measured cost and d its limit:

- ``delta = J_C - d``
- integral: ``I <- max(0, I + K_i delta)``
- proportional: ``P <- EMA_p(delta)``, an exponential moving average ``P <- a_p P + (1 - a_p) delta``
- derivative: ``D = max(0, C - C_earlier)``, with ``C <- a_d C + (1 - a_d) J_C`` the moving average of the cost
  and ``C_earlier`` the same average ``d_delay`` updates earlier (0 before it has that many)
- ``lambda = min(lambda_max, max(0, K_p P + I + K_d D))``

With ``K_p = K_d = 0`` it is the plain integral of the classic PPO-Lagrangian: ``lambda`` moves by ``K_i delta``
per update and never below 0. The update is :func:`pid_lagrangian_update`, a pure function of :class:`PIDState`;
:class:`PIDLagrangian` holds the state between updates.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any, NamedTuple

import torch as th

from sb3_grcpo.common.checks import check_non_negative


@dataclass(frozen=True)
class PIDGains:
    """
    The gains and filters of the PID multiplier (defaults: OmniSafe's CPPOPID).

    :param kp: K_p, the gain on the moving average of the violation
    :param ki: K_i, the integral gain (the multiplier's learning rate in the classic PPO-Lagrangian)
    :param kd: K_d, the gain on the rise of the cost over ``d_delay`` updates
    :param d_delay: how many updates back the derivative compares the cost's moving average with (>= 1)
    :param p_ema_alpha: a_p, the weight of the past in the violation's moving average, in [0, 1)
    :param d_ema_alpha: a_d, the weight of the past in the cost's moving average, in [0, 1)
    :param multiplier_max: lambda_max, the largest multiplier (> 0; ``float("inf")``: no cap)
    :raises ValueError: on a negative or non-finite gain, a delay below 1, a weight outside [0, 1) or a cap <= 0
    """

    kp: float = 0.1
    ki: float = 0.01
    kd: float = 0.01
    d_delay: int = 10
    p_ema_alpha: float = 0.95
    d_ema_alpha: float = 0.95
    multiplier_max: float = 100.0

    def __post_init__(self) -> None:
        for name in ("kp", "ki", "kd"):
            check_non_negative(f"pid_{name}", getattr(self, name), "gain")
        if int(self.d_delay) != self.d_delay or self.d_delay < 1:
            raise ValueError(f"pid_d_delay must be a whole number of updates >= 1, got {self.d_delay!r}.")
        for name in ("p_ema_alpha", "d_ema_alpha"):
            value = getattr(self, name)
            if not 0.0 <= value < 1.0:
                raise ValueError(f"pid_{name} must be in [0, 1) (the weight of the past in a moving average), got {value!r}.")
        if not self.multiplier_max > 0.0:
            raise ValueError(f"multiplier_max must be > 0 (float('inf') for no cap), got {self.multiplier_max!r}.")


class PIDState(NamedTuple):
    """
    What the PID multiplier carries from one update to the next.

    :param integral: I
    :param error_average: P, the moving average of ``J_C - d``
    :param cost_average: C, the moving average of J_C
    :param cost_average_history: the last (up to ``d_delay``) values of C, oldest first; ``(0.0,)`` at the start
    :param derivative: D of the last update
    :param multiplier: lambda, the multiplier the next policy update uses
    """

    integral: float
    error_average: float
    cost_average: float
    cost_average_history: tuple[float, ...]
    derivative: float
    multiplier: float


def initial_pid_state(multiplier_init: float) -> PIDState:
    """The state before the first update: ``I = lambda = multiplier_init``, the moving averages and D at 0."""
    return PIDState(multiplier_init, 0.0, 0.0, (0.0,), 0.0, multiplier_init)


def pid_lagrangian_update(state: PIDState, cost: float, limit: float, gains: PIDGains) -> PIDState:
    """
    One update of the PID multiplier (the module docstring's equations).

    :param state: the state after the previous update (:func:`initial_pid_state` at the start)
    :param cost: J_C, the measured cost
    :param limit: d, its limit (in the same units)
    :param gains: the gains and filters
    :return: the new state; its ``multiplier`` is lambda
    """
    delta = float(cost) - float(limit)
    integral = max(0.0, state.integral + gains.ki * delta)
    error_average = gains.p_ema_alpha * state.error_average + (1.0 - gains.p_ema_alpha) * delta
    cost_average = gains.d_ema_alpha * state.cost_average + (1.0 - gains.d_ema_alpha) * float(cost)
    derivative = max(0.0, cost_average - state.cost_average_history[0])
    multiplier = min(gains.multiplier_max, max(0.0, gains.kp * error_average + integral + gains.kd * derivative))
    history = (*state.cost_average_history, cost_average)[-int(gains.d_delay) :]
    return PIDState(integral, error_average, cost_average, history, derivative, multiplier)


def lagrangian_advantages(advantages: th.Tensor, cost_advantages: th.Tensor, multiplier: float) -> th.Tensor:
    """
    The advantages the Lagrangian policy loss is built on, ``(A_r - lambda A_c) / (1 + lambda)``: the penalised
    advantage, divided so that its scale stays that of A_r however large lambda grows.

    :param advantages: A_r
    :param cost_advantages: A_c (same shape)
    :param multiplier: lambda (>= 0)
    :return: the advantages
    """
    return (advantages - multiplier * cost_advantages) / (1.0 + multiplier)


class PIDLagrangian:
    """
    The PID multiplier between updates: :meth:`update` once per update, :attr:`multiplier` for the policy loss.

    :param gains: the gains and filters (default: OmniSafe's CPPOPID)
    :param multiplier_init: lambda_0, the multiplier (and integral) before the first update (>= 0)
    """

    def __init__(self, gains: PIDGains | None = None, multiplier_init: float = 0.001) -> None:
        self.gains = PIDGains() if gains is None else gains
        self.pid_state = initial_pid_state(check_non_negative("multiplier_init", multiplier_init, "multiplier"))

    @property
    def multiplier(self) -> float:
        """lambda, as the last update left it."""
        return self.pid_state.multiplier

    def update(self, cost: float, limit: float) -> float:
        """
        :param cost: J_C, the measured cost
        :param limit: d, its limit (in the same units)
        :return: the new multiplier
        """
        self.pid_state = pid_lagrangian_update(self.pid_state, cost, limit, self.gains)
        return self.multiplier

    def terms(self) -> dict[str, float]:
        """The three terms of the last multiplier (before the clip to [0, lambda_max]): ``K_p P``, I, ``K_d D``."""
        state, gains = self.pid_state, self.gains
        return {"p": gains.kp * state.error_average, "i": state.integral, "d": gains.kd * state.derivative}

    def state(self) -> dict[str, Any]:
        """:return: the state to save with the model (plain numbers and lists)."""
        return {**self.pid_state._asdict(), "cost_average_history": list(self.pid_state.cost_average_history)}

    def load_state(self, state: dict[str, Any]) -> None:
        """Restore what :meth:`state` returned."""
        self.pid_state = PIDState(**{**state, "cost_average_history": tuple(state["cost_average_history"])})
