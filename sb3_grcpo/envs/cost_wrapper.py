"""The base of the cost wrappers: a per-step safety cost in ``info["cost"]`` and its running episode sum."""

from __future__ import annotations

from typing import Any, SupportsFloat

import gymnasium as gym


class EpisodeCostWrapper(gym.Wrapper):
    """Adds a per-step cost to ``info``: ``cost``, the wrapper's own readings, and ``episode_cost``.

    Every step reports ``info["cost"]`` (:meth:`step_cost`; the terminal step counts), the readings the cost was
    computed from, and ``info["episode_cost"]`` (the running sum since the last reset). A subclass defines
    :meth:`step_cost`, and :meth:`reset_readings` where its readings exist before the first step.

    :param env: the env
    """

    def __init__(self, env: gym.Env) -> None:
        super().__init__(env)
        self.episode_cost = 0.0

    def step_cost(self, info: dict[str, Any]) -> tuple[float, dict[str, float]]:
        """The cost of the step just taken and the readings it was computed from (``info`` keys).

        :param info: the step's info, as the wrapped env reported it
        """
        raise NotImplementedError

    def reset_readings(self) -> dict[str, float]:
        """The readings to report at reset (none by default)."""
        return {}

    def reset(self, **kwargs: Any) -> tuple[Any, dict[str, Any]]:
        obs, info = self.env.reset(**kwargs)
        self.episode_cost = 0.0
        info.update(self.reset_readings())
        return obs, info

    def step(self, action: Any) -> tuple[Any, SupportsFloat, bool, bool, dict[str, Any]]:
        obs, reward, terminated, truncated, info = self.env.step(action)
        cost, readings = self.step_cost(info)
        self.episode_cost += cost
        info["cost"] = cost
        info.update(readings)
        info["episode_cost"] = self.episode_cost
        return obs, reward, terminated, truncated, info
