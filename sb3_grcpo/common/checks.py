"""Checks of constructor arguments that PCPO and GRPCPO share, raised before any training starts."""

from typing import Any

import numpy as np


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
