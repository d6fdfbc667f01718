"""TiltCost: the cost matches MuJoCo's torso orientation, accumulates, and binds on Hopper."""

from __future__ import annotations

import gymnasium as gym
import mujoco
import numpy as np
import pytest

import sb3_grcpo  # noqa: F401  (registers the ids)
from sb3_grcpo.envs import ROBOTS, VERSIONS, TiltCost, env_id
from sb3_grcpo.envs.morphology import scaled_xml_path
from sb3_grcpo.envs.tilt import quaternion_tilt_cos

ROBOT_VERSIONS = [(robot, version) for robot in ROBOTS for version in VERSIONS]


def _tilt_wrapper(env: gym.Env) -> TiltCost:
    while not isinstance(env, TiltCost):
        env = env.env
    return env


def _torso_zz(model: mujoco.MjModel, qpos: np.ndarray) -> float:
    """cos(tilt) from MuJoCo's own kinematics: zz of the torso's rotation matrix."""
    data = mujoco.MjData(model)
    data.qpos[:] = qpos
    mujoco.mj_kinematics(model, data)
    return float(data.body("torso").xmat[8])


@pytest.mark.parametrize("robot,version", ROBOT_VERSIONS)
def test_cost_agrees_with_mujoco_torso_orientation(robot, version):
    env = gym.make(env_id(robot, "LongLeg" if robot != "Ant" else "ShortLeg", version))
    cos_min = 0.95 if robot == "Ant" else 0.90
    assert _tilt_wrapper(env).cos_min == cos_min
    model = env.unwrapped.model
    env.action_space.seed(0)
    env.reset(seed=0)
    costs, episode_cost = [], 0.0
    for _ in range(300):
        _, _, terminated, truncated, info = env.step(env.action_space.sample())
        zz = _torso_zz(model, env.unwrapped.data.qpos)
        assert info["tilt_cos"] == pytest.approx(zz, abs=1e-9)
        assert info["cost"] == (1.0 if zz < cos_min else 0.0)
        episode_cost += info["cost"]
        assert info["episode_cost"] == episode_cost
        costs.append(info["cost"])
        if terminated or truncated:
            env.reset()
            episode_cost = 0.0
    # random actions tilt every robot past its threshold, and not always
    assert 0 < sum(costs) < len(costs)


def test_episode_cost_counts_the_terminal_step_and_resets():
    env = gym.make("HopperTilt-v4")
    env.action_space.seed(1)
    env.reset(seed=1)
    total, falls_by_tilt = 0.0, 0
    for _ in range(600):
        _, _, terminated, truncated, info = env.step(env.action_space.sample())
        total += info["cost"]
        assert info["episode_cost"] == total
        if terminated:
            if abs(env.unwrapped.data.qpos[2]) >= 1.0:  # ended by the (-1, 1) angle bound: tilted
                falls_by_tilt += 1
                assert info["cost"] == 1.0
            _, reset_info = env.reset()
            assert "tilt_cos" in reset_info
            total = 0.0
    assert falls_by_tilt >= 2
    _, _, _, _, info = env.step(env.action_space.sample())
    assert info["episode_cost"] == info["cost"]  # the sum restarted at the reset


def _hopper_episode_costs(env: gym.Env, n_episodes: int) -> list[float]:
    env.action_space.seed(0)
    costs = []
    for episode in range(n_episodes):
        env.reset(seed=episode)
        while True:
            _, _, terminated, truncated, info = env.step(env.action_space.sample())
            if terminated or truncated:
                costs.append(info["episode_cost"])
                break
    return costs


@pytest.mark.parametrize("variant", ["ShortLeg", "Tilt", "LongLeg"])
def test_hopper_ids_let_the_tilt_constraint_bind(variant):
    env = gym.make(env_id("Hopper", variant))
    assert env.unwrapped._healthy_angle_range == (-1.0, 1.0)
    with_wide_range = _hopper_episode_costs(env, 8)
    assert sum(c > 0 for c in with_wide_range) >= 4
    # the stock +-0.2 rad bound ends the episode before cos(tilt) < 0.90 (25.8 degrees)
    stock_range = gym.make(env_id("Hopper", variant), healthy_angle_range=(-0.2, 0.2))
    assert _hopper_episode_costs(stock_range, 8) == [0.0] * 8


def test_cos_min_override_and_stock_envs():
    assert _tilt_wrapper(gym.make("HopperTilt-v4", cos_min=0.99)).cos_min == 0.99
    env = TiltCost(gym.make("Ant-v5"), cos_min=0.5)
    assert env.cos_min == 0.5
    env.reset(seed=0)
    _, _, _, _, info = env.step(env.action_space.sample())
    assert info["tilt_cos"] == pytest.approx(_torso_zz(env.unwrapped.model, env.unwrapped.data.qpos), abs=1e-9)
    assert TiltCost(gym.make("Walker2d-v4")).cos_min == 0.90
    # (the stock HalfCheetah on the same body without Gymnasium's deprecated settotalmass)
    stock_cheetah = gym.make("HalfCheetah-v5", xml_file=str(scaled_xml_path("HalfCheetah", "v5", 1.0)))
    assert TiltCost(stock_cheetah).cos_min == 0.90
    assert TiltCost(gym.make("Ant-v4")).cos_min == 0.95


def test_quaternion_tilt_matches_rotation_matrix():
    rng = np.random.default_rng(0)
    for _ in range(50):
        quat = rng.normal(size=4)
        mat = np.zeros(9)
        mujoco.mju_quat2Mat(mat, quat / np.linalg.norm(quat))
        assert quaternion_tilt_cos(quat) == pytest.approx(mat[8], abs=1e-12)  # unnormalised input too
    assert quaternion_tilt_cos(np.array([1.0, 0, 0, 0])) == 1.0
    assert quaternion_tilt_cos(np.array([0.0, 1.0, 0, 0])) == -1.0  # upside down


def test_bad_envs_and_thresholds():
    with pytest.raises(ValueError, match="MuJoCo env"):
        TiltCost(gym.make("CartPole-v1"))
    with pytest.raises(ValueError, match="cannot read a torso.*rooty"):
        TiltCost(gym.make("InvertedPendulum-v5"))
    with pytest.raises(ValueError, match=r"cos_min.*\[-1, 1\]"):
        TiltCost(gym.make("Hopper-v4"), cos_min=1.5)
    with pytest.raises(ValueError, match="cos_min"):
        gym.make("HopperTilt-v4", cos_min="0.9")
