"""Velocity cost: Safety-Gymnasium's velocity tasks on the stock Gymnasium MuJoCo bodies.

Per step, ``cost = float(velocity > threshold)`` (Safety-Gymnasium's ``safe_velocity`` tasks, version 1), with the
velocity the stock env itself reports in ``info`` after the step:

* the forward velocity ``info["x_velocity"]`` for the planar runners (Hopper, Walker2d, HalfCheetah) and Swimmer;
* the planar speed ``sqrt(x_velocity^2 + y_velocity^2)`` for Ant and Humanoid, which can move in any direction
  (Ant's velocity is its torso's, Humanoid's its centre of mass's, as in Safety-Gymnasium).

The thresholds (:data:`VELOCITY_THRESHOLDS`) are Safety-Gymnasium's version-1 values: half the speed PPO reaches
after 1e7 steps. Its benchmark limits the episode cost to 25 over 1,000-step episodes.

The env under the cost is the stock one with the stock keyword arguments (e.g. Ant keeps its default
``use_contact_forces``); reward, observations, termination and time limit are unchanged.
"""

from __future__ import annotations

import math
from typing import Any

import gymnasium as gym
from gymnasium.envs.registration import load_env_creator

from sb3_grcpo.envs.cost_wrapper import EpisodeCostWrapper

#: The velocity above which a step costs 1, per robot (Safety-Gymnasium's version-1 thresholds).
VELOCITY_THRESHOLDS: dict[str, float] = {
    "Ant": 2.6222,
    "HalfCheetah": 3.2096,
    "Hopper": 0.7402,
    "Humanoid": 1.4149,
    "Swimmer": 0.2282,
    "Walker2d": 2.3415,
}
#: The robots whose cost is on their planar speed; the others' is on their forward (x) velocity.
PLANAR_SPEED_ROBOTS: frozenset[str] = frozenset({"Ant", "Humanoid"})


def velocity_cost(velocity: float, threshold: float) -> float:
    """Per-step cost: 1.0 when the velocity is above the threshold (strictly), else 0.0.

    :param velocity: the step's velocity (forward velocity or planar speed)
    :param threshold: the largest velocity that costs nothing
    :return: the cost
    """
    return 1.0 if velocity > threshold else 0.0


def reported_velocity(info: dict[str, Any], planar_speed: bool) -> float:
    """The velocity the cost is on, from what a stock MuJoCo env reports in its step's ``info``.

    :param info: the step's info (with ``x_velocity``, and ``y_velocity`` for the planar speed)
    :param planar_speed: True: ``sqrt(x_velocity^2 + y_velocity^2)``; False: ``x_velocity``
    :return: the velocity
    :raises ValueError: when the info lacks the velocity
    """
    keys = ("x_velocity", "y_velocity") if planar_speed else ("x_velocity",)
    missing = [key for key in keys if key not in info]
    if missing:
        raise ValueError(
            f"VelocityCost reads {list(keys)} from the step's info, but the env reports no {missing} (info keys: "
            f"{sorted(info)}): wrap a stock Gymnasium MuJoCo env (e.g. gym.make('Hopper-v4')), or report them in "
            "your env's step()."
        )
    if planar_speed:
        return math.hypot(float(info["x_velocity"]), float(info["y_velocity"]))
    return float(info["x_velocity"])


class VelocityCost(EpisodeCostWrapper, gym.utils.RecordConstructorArgs):
    """Adds the velocity cost to ``info``: ``cost``, ``velocity`` and ``episode_cost``.

    Every step reports ``info["cost"]`` (:func:`velocity_cost`, 0.0 or 1.0; the terminal step counts),
    ``info["velocity"]`` (the velocity it was computed from, :func:`reported_velocity`) and ``info["episode_cost"]``
    (the running sum since the last reset), as :class:`~sb3_grcpo.envs.tilt.TiltCost` reports its tilt cost.

    :param env: an env whose steps report ``x_velocity`` (and ``y_velocity`` for the planar speed) in ``info``
    :param velocity_threshold: the largest velocity that costs nothing (>= 0)
    :param planar_speed: True: the cost is on ``sqrt(x_velocity^2 + y_velocity^2)``; False: on ``x_velocity``
    """

    def __init__(self, env: gym.Env, velocity_threshold: float, planar_speed: bool = False) -> None:
        gym.utils.RecordConstructorArgs.__init__(self, velocity_threshold=velocity_threshold, planar_speed=planar_speed)
        EpisodeCostWrapper.__init__(self, env)
        is_number = isinstance(velocity_threshold, (int, float)) and not isinstance(velocity_threshold, bool)
        if not (is_number and math.isfinite(velocity_threshold) and velocity_threshold >= 0):
            raise ValueError(f"velocity_threshold must be a finite velocity >= 0, got {velocity_threshold!r}.")
        self.velocity_threshold = float(velocity_threshold)
        self.planar_speed = bool(planar_speed)

    def step_cost(self, info: dict[str, Any]) -> tuple[float, dict[str, float]]:
        velocity = reported_velocity(info, self.planar_speed)
        return velocity_cost(velocity, self.velocity_threshold), {"velocity": velocity}


def check_velocity_robot(robot: str) -> None:
    """Raise a ValueError naming the robots with a velocity task when ``robot`` is not one of them."""
    if robot not in VELOCITY_THRESHOLDS:
        raise ValueError(f"Unknown robot {robot!r} for a velocity task: use one of {sorted(VELOCITY_THRESHOLDS)}.")


def stock_env_id(robot: str, version: str) -> str:
    """The stock Gymnasium id of a velocity task's body, e.g. ``"Hopper-v4"``.

    :param robot: one of :data:`VELOCITY_THRESHOLDS`
    :param version: a Gymnasium MuJoCo version of that robot (e.g. "v4", "v5")
    :raises ValueError: when the robot has no velocity task, or Gymnasium has no such stock env
    """
    check_velocity_robot(robot)
    stock_id = f"{robot}-{version}"
    if stock_id not in gym.registry:
        raise ValueError(f"Gymnasium has no stock env {stock_id!r}: use a version it registers, e.g. 'v4' or 'v5'.")
    return stock_id


def make_velocity_env(
    robot: str, version: str = "v4", velocity_threshold: float | None = None, **env_kwargs: Any
) -> VelocityCost:
    """Entry point of the registered velocity ids: the stock ``{robot}-{version}`` env wrapped in :class:`VelocityCost`.

    The stock env is built from its registered entry point and keyword arguments (``env_kwargs`` override them);
    ``gym.make`` of a velocity id adds the env checker, order enforcing and the stock ``TimeLimit`` around it.

    :param robot: one of :data:`VELOCITY_THRESHOLDS`
    :param version: the Gymnasium MuJoCo version of the body ("v4" or "v5")
    :param velocity_threshold: the largest velocity that costs nothing (None: the robot's
        :data:`VELOCITY_THRESHOLDS` entry)
    :param env_kwargs: keyword arguments of the Gymnasium MuJoCo env
    :return: the wrapped env
    """
    stock = gym.spec(stock_env_id(robot, version))
    assert isinstance(stock.entry_point, str)
    env = load_env_creator(stock.entry_point)(**{**stock.kwargs, **env_kwargs})
    threshold = VELOCITY_THRESHOLDS[robot] if velocity_threshold is None else velocity_threshold
    return VelocityCost(env, threshold, planar_speed=robot in PLANAR_SPEED_ROBOTS)


__all__ = [
    "PLANAR_SPEED_ROBOTS",
    "VELOCITY_THRESHOLDS",
    "VelocityCost",
    "check_velocity_robot",
    "make_velocity_env",
    "reported_velocity",
    "stock_env_id",
    "velocity_cost",
]
