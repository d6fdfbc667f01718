"""The velocity tasks: each robot's cost against Safety-Gymnasium's published threshold, on the velocities the stock
env reports, and the registered ids."""

from __future__ import annotations

import math

import gymnasium as gym
import numpy as np
import pytest
from gymnasium.envs.mujoco.humanoid_v4 import mass_center
from stable_baselines3.common.env_checker import check_env

import sb3_grcpo  # noqa: F401  (registers the ids)
from sb3_grcpo.envs import VERSIONS, VelocityCost, velocity_env_id
from sb3_grcpo.envs.velocity import PLANAR_SPEED_ROBOTS, VELOCITY_THRESHOLDS, reported_velocity, velocity_cost

#: Safety-Gymnasium's version-1 thresholds (safety_gymnasium/tasks/safe_velocity/*_v1.py).
PUBLISHED_THRESHOLDS = {
    "Hopper": 0.7402,
    "Walker2d": 2.3415,
    "HalfCheetah": 3.2096,
    "Ant": 2.6222,
    "Humanoid": 1.4149,
    "Swimmer": 0.2282,
}
ROBOT_VERSIONS = [(robot, version) for robot in sorted(PUBLISHED_THRESHOLDS) for version in VERSIONS]


def _velocity_wrapper(env: gym.Env) -> VelocityCost:
    while not isinstance(env, VelocityCost):
        env = env.env
    return env


def _position(env: gym.Env, planar_speed: bool) -> np.ndarray:
    """What Safety-Gymnasium differentiates: the root's x (qpos[0]) for the planar robots and Swimmer, the torso's
    xy for Ant, the centre of mass's xy for Humanoid."""
    unwrapped = env.unwrapped
    if not planar_speed:
        return np.array([unwrapped.data.qpos[0]])
    if "Humanoid" in type(unwrapped).__name__:
        return mass_center(unwrapped.model, unwrapped.data).copy()
    return unwrapped.get_body_com("torso")[:2].copy()


def test_the_thresholds_are_safety_gymnasium_s_and_ant_and_humanoid_use_the_planar_speed():
    assert VELOCITY_THRESHOLDS == PUBLISHED_THRESHOLDS
    assert PLANAR_SPEED_ROBOTS == {"Ant", "Humanoid"}


@pytest.mark.parametrize("robot", sorted(PUBLISHED_THRESHOLDS))
def test_the_cost_is_one_strictly_above_the_threshold(robot):
    threshold = PUBLISHED_THRESHOLDS[robot]
    assert velocity_cost(threshold, threshold) == 0.0
    assert velocity_cost(math.nextafter(threshold, math.inf), threshold) == 1.0
    assert velocity_cost(math.nextafter(threshold, -math.inf), threshold) == 0.0
    assert velocity_cost(-2 * threshold, threshold) == 0.0  # running backwards is free for the x-velocity robots


def test_the_planar_speed_counts_sideways_motion_and_the_x_velocity_does_not():
    sideways = {"x_velocity": 0.0, "y_velocity": -3.0}
    assert reported_velocity(sideways, planar_speed=True) == 3.0
    assert reported_velocity(sideways, planar_speed=False) == 0.0
    assert reported_velocity({"x_velocity": 3.0, "y_velocity": 4.0}, planar_speed=True) == 5.0
    with pytest.raises(ValueError, match="y_velocity"):
        reported_velocity({"x_velocity": 1.0}, planar_speed=True)


@pytest.mark.parametrize("robot,version", ROBOT_VERSIONS)
def test_each_robot_s_cost_is_its_threshold_on_the_velocities_the_env_reports(robot, version):
    """Steps pushed to speeds around the threshold (the root's velocity set before each step): the velocity is what
    Safety-Gymnasium differentiates, and the cost is 1 exactly where it is above the published threshold."""
    threshold = PUBLISHED_THRESHOLDS[robot]
    planar = robot in PLANAR_SPEED_ROBOTS
    env = gym.make(velocity_env_id(robot, version))
    assert _velocity_wrapper(env).velocity_threshold == threshold
    unwrapped = env.unwrapped
    env.reset(seed=0)
    rng = np.random.default_rng(0)
    velocities, costs, episode_cost = [], [], 0.0
    for step in range(40):
        qpos, qvel = unwrapped.data.qpos.copy(), unwrapped.data.qvel.copy()
        speed = threshold * rng.choice([0.3, 0.9, 1.1, 3.0])
        if planar and step % 2:  # sideways: it counts for the planar speed as much as forward motion
            qvel[0], qvel[1] = 0.0, speed
        else:
            qvel[0] = speed
            if planar:
                qvel[1] = 0.0
        unwrapped.set_state(qpos, qvel)
        before = _position(env, planar)
        _, _, terminated, truncated, info = env.step(np.zeros(env.action_space.shape))
        moved = (_position(env, planar) - before) / unwrapped.dt
        velocity = float(np.linalg.norm(moved)) if planar else float(moved[0])
        assert info["velocity"] == pytest.approx(velocity, rel=1e-9, abs=1e-12)
        assert info["velocity"] == reported_velocity(info, planar)
        assert info["cost"] == (1.0 if velocity > threshold else 0.0)
        episode_cost += info["cost"]
        assert info["episode_cost"] == episode_cost
        velocities.append(velocity)
        costs.append(info["cost"])
        if terminated or truncated:
            env.reset()
            episode_cost = 0.0
    # the recorded velocities lie on both sides of the threshold
    assert 0 < sum(costs) < len(costs)
    assert min(velocities) < threshold < max(velocities)


def test_the_registered_ids_are_the_stock_bodies_with_the_cost():
    ids = [velocity_env_id(robot, version) for version in VERSIONS for robot in sorted(PUBLISHED_THRESHOLDS)]
    assert len(set(ids)) == 12 and all(id_ in gym.registry for id_ in ids)
    assert velocity_env_id("Hopper") == "HopperVelocity-v4" and velocity_env_id("Humanoid", "v5") == "HumanoidVelocity-v5"
    assert not any(id_.startswith("Safety") for id_ in ids)  # Safety-Gymnasium's own are Safety{Robot}Velocity-v0/v1
    for robot, version in ROBOT_VERSIONS:
        spec = gym.spec(velocity_env_id(robot, version))
        stock = gym.spec(f"{robot}-{version}")
        assert spec.max_episode_steps == stock.max_episode_steps == 1000
        assert spec.kwargs == {"robot": robot, "version": version, "velocity_threshold": PUBLISHED_THRESHOLDS[robot]}
    with pytest.raises(ValueError, match="Unknown robot"):
        velocity_env_id("Cartpole")
    with pytest.raises(ValueError, match="Unknown version"):
        velocity_env_id("Hopper", "v3")


@pytest.mark.parametrize(
    "version, contact_forces", [("v4", "_use_contact_forces"), ("v5", "_include_cfrc_ext_in_observation")]
)
def test_ant_keeps_its_stock_kwargs_and_spaces(version, contact_forces):
    env, stock = gym.make(velocity_env_id("Ant", version)), gym.make(f"Ant-{version}")
    assert env.observation_space == stock.observation_space and env.action_space == stock.action_space
    assert getattr(env.unwrapped, contact_forces) == getattr(stock.unwrapped, contact_forces)
    check_env(env, warn=True)


def test_the_threshold_and_the_env_kwargs_can_be_overridden():
    env = gym.make("HalfCheetahVelocity-v5", velocity_threshold=0.5, forward_reward_weight=2.0)
    assert _velocity_wrapper(env).velocity_threshold == 0.5
    assert env.unwrapped._forward_reward_weight == 2.0
    with pytest.raises(ValueError, match="velocity_threshold"):
        gym.make("HopperVelocity-v4", velocity_threshold=-1.0)
    no_velocity = VelocityCost(gym.make("CartPole-v1"), 1.0)
    no_velocity.reset(seed=0)
    with pytest.raises(ValueError, match="reports no"):
        no_velocity.step(0)
