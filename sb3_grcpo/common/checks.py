"""Checks of constructor arguments that the constrained algorithms share, raised before any training starts."""

import math
from typing import Any

import numpy as np

from sb3_grcpo.common.costs import check_cost_measure


def check_switch(name: str, value: Any, none_means: str | None = None) -> bool | None:
    """
    A True/False switch as given, refused when it is anything else: a string such as ``"False"`` (from an
    override or a hand-written config) would otherwise read as True.

    :param name: the argument's name, for the message
    :param value: what was given
    :param none_means: what None stands for, when None is allowed (e.g. "the default of projection_estimate")
    :return: the switch as a bool, or None when None is allowed and given
    :raises ValueError: for anything else
    """
    if value is None and none_means is not None:
        return None
    if not isinstance(value, (bool, np.bool_)):
        allowed = f"True, False or None ({none_means})" if none_means is not None else "True or False"
        raise ValueError(f"{name} must be {allowed}, got {value!r}; a string such as 'False' would read as True.")
    return bool(value)


def check_non_negative(name: str, value: Any, what: str = "number") -> float:
    """
    A finite number >= 0, refused when it is negative, NaN, infinite or not a number.

    :param name: the argument's name, for the message
    :param value: what was given
    :param what: what the number stands for, for the message (e.g. "episode cost")
    :return: the value as a float
    :raises ValueError: for anything else
    """
    is_number = isinstance(value, (int, float, np.integer, np.floating)) and not isinstance(value, (bool, np.bool_))
    if not is_number or not math.isfinite(value) or value < 0:
        raise ValueError(f"{name} must be a finite {what} >= 0, got {value!r}.")
    return float(value)


def check_cost_limits(cost_limit: float, cost_measure: str, cost_rate_limit: float | None) -> None:
    """
    The cost-limit arguments of the constrained algorithms: ``cost_limit`` a finite episode cost >= 0, ``cost_measure``
    one of :data:`~sb3_grcpo.common.costs.COST_MEASURES`, ``cost_rate_limit`` None or a finite cost per step >= 0.

    :raises ValueError: naming the argument and what it must be
    """
    check_non_negative("cost_limit", cost_limit, "episode cost")
    check_cost_measure(cost_measure)
    if cost_rate_limit is not None and (not math.isfinite(cost_rate_limit) or cost_rate_limit < 0):
        raise ValueError(f"cost_rate_limit must be a finite cost per step >= 0, or None; got {cost_rate_limit!r}.")
