"""Morphology variants: leg geometry, spawn, spaces, registration, cache, vectorised use."""

from __future__ import annotations

import configparser
import functools
import multiprocessing
import os
import pickle
import re
import subprocess
import sys
import xml.etree.ElementTree as ET
from pathlib import Path

import gymnasium as gym
import mujoco
import numpy as np
import pytest
from stable_baselines3.common.env_checker import check_env
from stable_baselines3.common.env_util import make_vec_env
from stable_baselines3.common.vec_env import SubprocVecEnv

import sb3_grcpo  # noqa: F401  (registers the ids)
from sb3_grcpo.envs import ROBOTS, VARIANT_SCALES, VERSIONS, TiltCost, env_id, make_morphology_env, morphology, register_envs
from sb3_grcpo.envs.morphology import (
    HIP_BODIES,
    LEG_SCALE_RANGE,
    lowest_point,
    replace_settotalmass,
    scaled_xml_path,
    stock_xml_path,
)

ROBOT_VERSIONS = [(robot, version) for robot in ROBOTS for version in VERSIONS]


def _compile(path) -> tuple[mujoco.MjModel, mujoco.MjData]:
    model = mujoco.MjModel.from_xml_path(str(path))
    return model, mujoco.MjData(model)


def _compile_stock(robot: str, version: str) -> tuple[mujoco.MjModel, mujoco.MjData]:
    """The stock body: the stock XML, or for HalfCheetah the same without the deprecated settotalmass."""
    return _compile(scaled_xml_path(robot, version, 1.0))


def _subtree_bodies(model: mujoco.MjModel, root: int) -> list[int]:
    """Body ids in the subtree of ``root``, root included."""
    bodies = []
    for body in range(model.nbody):
        ancestor = body
        while ancestor not in (0, root):
            ancestor = model.body_parentid[ancestor]
        if ancestor == root:
            bodies.append(body)
    return bodies


def _random_qpos(model: mujoco.MjModel, rng: np.random.Generator) -> np.ndarray:
    qpos = np.zeros(model.nq)
    for joint in range(model.njnt):
        adr = model.jnt_qposadr[joint]
        kind = model.jnt_type[joint]
        if kind == mujoco.mjtJoint.mjJNT_FREE:
            quat = rng.normal(size=4)
            qpos[adr : adr + 7] = np.concatenate([rng.uniform(-1, 1, 3), quat / np.linalg.norm(quat)])
        elif model.jnt_limited[joint]:
            qpos[adr] = rng.uniform(*model.jnt_range[joint])
        else:
            qpos[adr] = rng.uniform(-np.pi, np.pi)
    return qpos


# --- geometry ------------------------------------------------------------------------------


@pytest.mark.parametrize("leg_scale", [0.8, 1.2])
@pytest.mark.parametrize("robot,version", ROBOT_VERSIONS)
def test_leg_segments_scale_exactly(robot, version, leg_scale):
    stock, _ = _compile_stock(robot, version)
    scaled, _ = _compile(scaled_xml_path(robot, version, leg_scale))
    assert (stock.nbody, stock.ngeom, stock.njnt, stock.nq, stock.nu) == (
        scaled.nbody,
        scaled.ngeom,
        scaled.njnt,
        scaled.nq,
        scaled.nu,
    )
    in_leg = np.zeros(stock.nbody, dtype=bool)
    for hip_name in HIP_BODIES[robot]:
        hip = stock.body(hip_name).id
        in_leg[_subtree_bodies(stock, hip)] = True
        # the hip stays where it was on the torso
        np.testing.assert_array_equal(scaled.body_pos[hip], stock.body_pos[hip])
        below_hip = [body for body in _subtree_bodies(stock, hip) if body != hip]
        assert below_hip, "every hip has a lower leg"
        np.testing.assert_allclose(scaled.body_pos[below_hip], leg_scale * stock.body_pos[below_hip], rtol=0, atol=1e-14)

    leg_geoms = in_leg[stock.geom_bodyid]
    assert leg_geoms.sum() >= len(HIP_BODIES[robot]) * 2
    capsules = stock.geom_type == mujoco.mjtGeom.mjGEOM_CAPSULE
    # segment length: a capsule's half-length; its centre (in the body frame) moves with it
    np.testing.assert_allclose(
        scaled.geom_size[leg_geoms & capsules, 1], leg_scale * stock.geom_size[leg_geoms & capsules, 1], rtol=1e-14
    )
    np.testing.assert_allclose(scaled.geom_pos[leg_geoms], leg_scale * stock.geom_pos[leg_geoms], rtol=0, atol=1e-14)
    # radii, orientations, the torso's geoms: unchanged
    np.testing.assert_array_equal(scaled.geom_size[:, 0], stock.geom_size[:, 0])
    np.testing.assert_allclose(scaled.geom_quat, stock.geom_quat, atol=1e-14)
    np.testing.assert_array_equal(scaled.geom_size[~leg_geoms], stock.geom_size[~leg_geoms])
    np.testing.assert_array_equal(scaled.geom_pos[~leg_geoms], stock.geom_pos[~leg_geoms])
    # joints: anchors in the legs scale, axes and ranges stay
    leg_joints = in_leg[stock.jnt_bodyid]
    np.testing.assert_allclose(scaled.jnt_pos[leg_joints], leg_scale * stock.jnt_pos[leg_joints], atol=1e-14)
    np.testing.assert_array_equal(scaled.jnt_axis, stock.jnt_axis)
    np.testing.assert_array_equal(scaled.jnt_range, stock.jnt_range)
    np.testing.assert_array_equal(scaled.actuator_gear, stock.actuator_gear)


@pytest.mark.parametrize("robot,version", ROBOT_VERSIONS)
def test_limb_points_scale_about_the_hip_in_random_poses(robot, version):
    leg_scale = 1.2 if robot != "Ant" else 0.8
    stock, stock_data = _compile_stock(robot, version)
    scaled, scaled_data = _compile(scaled_xml_path(robot, version, leg_scale))
    rng = np.random.default_rng(0)
    for _ in range(10):
        qpos = _random_qpos(stock, rng)
        stock_data.qpos[:] = qpos
        scaled_data.qpos[:] = qpos
        mujoco.mj_kinematics(stock, stock_data)
        mujoco.mj_kinematics(scaled, scaled_data)
        for hip_name in HIP_BODIES[robot]:
            hip = stock.body(hip_name).id
            bodies = _subtree_bodies(stock, hip)
            geoms = np.flatnonzero(np.isin(stock.geom_bodyid, bodies))
            for points_of in (lambda d, b=bodies: d.xpos[b], lambda d, g=geoms: d.geom_xpos[g]):
                stock_rel = points_of(stock_data) - stock_data.xpos[hip]
                scaled_rel = points_of(scaled_data) - scaled_data.xpos[hip]
                np.testing.assert_allclose(scaled_rel, leg_scale * stock_rel, rtol=0, atol=1e-12)
            # the segments keep their direction: the limbs stay joined, nothing is rotated
            np.testing.assert_allclose(scaled_data.geom_xmat[geoms], stock_data.geom_xmat[geoms], atol=1e-12)


@pytest.mark.parametrize("leg_scale", [0.8, 1.2])
@pytest.mark.parametrize("robot,version", ROBOT_VERSIONS)
def test_robot_starts_on_the_floor(robot, version, leg_scale):
    stock, stock_data = _compile_stock(robot, version)
    scaled, scaled_data = _compile(scaled_xml_path(robot, version, leg_scale))
    mujoco.mj_kinematics(stock, stock_data)
    mujoco.mj_kinematics(scaled, scaled_data)
    # the stock clearance between the lowest point and the floor, at the initial pose
    assert lowest_point(scaled, scaled_data) == pytest.approx(lowest_point(stock, stock_data), abs=1e-9)
    assert lowest_point(scaled, scaled_data) >= 0.0

    def run(scale):
        env = make_morphology_env(robot, scale, version, reset_noise_scale=0.0)
        env.reset(seed=0)
        unwrapped = env.unwrapped
        heights, lows = [unwrapped.data.body("torso").xpos[2]], []
        for _ in range(10):
            env.step(np.zeros(env.action_space.shape))
            heights.append(unwrapped.data.body("torso").xpos[2])
            lows.append(lowest_point(unwrapped.model, unwrapped.data))
        if robot in ("Hopper", "Walker2d"):  # qpos[1] is the torso height, as in the stock model
            assert unwrapped.data.qpos[1] == pytest.approx(heights[-1], abs=1e-12)
        return np.array(heights), min(lows)

    stock_heights, _ = run(1.0)
    heights, lowest = run(leg_scale)
    assert lowest > -0.02, "sinks into the floor"
    if robot != "Ant":  # the stock Ant drops 0.25 m onto its legs, a taller Ant less
        # drops as far as the stock body does (it settles on its legs; without the spawn fix
        # a ShortLeg falls 0.12-0.23 m further), within what the leg springs add (~0.025 m)
        drop, stock_drop = heights[0] - heights, stock_heights[0] - stock_heights
        np.testing.assert_allclose(drop, stock_drop, atol=0.04)


def test_spawn_heights_match_the_measured_values():
    def torso_z(robot, scale):
        model, data = _compile(scaled_xml_path(robot, "v4", scale))
        mujoco.mj_kinematics(model, data)
        return data.body("torso").xpos[2]

    for robot in ("Hopper", "Walker2d"):
        for scale in (0.8, 1.2):
            assert torso_z(robot, scale) == pytest.approx(0.30 + 0.95 * scale, abs=1e-12)
    assert torso_z("HalfCheetah", 0.8) == pytest.approx(0.584, abs=2e-3)
    assert torso_z("HalfCheetah", 1.2) == pytest.approx(0.816, abs=2e-3)
    assert torso_z("Ant", 1.2) == pytest.approx(0.75)


# --- masses --------------------------------------------------------------------------------


@pytest.mark.parametrize("version", VERSIONS)
@pytest.mark.parametrize("leg_scale", [0.5, 0.8, 1.0, 1.2, 1.5])
def test_halfcheetah_masses_are_those_settotalmass_gave(version, leg_scale, mujoco_warnings):
    """The density that replaces settotalmass="14" gives every body the mass and inertia settotalmass gave it."""
    path = scaled_xml_path("HalfCheetah", version, leg_scale)
    assert path != stock_xml_path("HalfCheetah", version) and "settotalmass" not in path.read_text()
    model, _ = _compile(path)
    assert mujoco_warnings == []
    assert mujoco.mj_getTotalmass(model) == pytest.approx(14.0, abs=1e-9)

    # The build before this change: the same XML with the stock settotalmass="14" instead of the density.
    root = ET.parse(path).getroot()
    assert float(root.find("default/geom").attrib.pop("density")) != 1000.0
    from_densities = mujoco.MjModel.from_xml_string(ET.tostring(root, encoding="unicode"))
    root.find("compiler").set("settotalmass", "14")
    references = {}
    try:
        references["settotalmass"] = mujoco.MjModel.from_xml_string(ET.tostring(root, encoding="unicode"))
    except ValueError as error:  # a MuJoCo release without the attribute: only the replacement it advises
        assert "settotalmass" in str(error)
    else:  # deprecated: MuJoCo warned (into the fixture, not the console and MUJOCO_LOG.TXT)
        assert mujoco_warnings and all("settotalmass" in message for message in mujoco_warnings)
    # What MuJoCo's deprecation message advises instead: mj_setTotalmass on the model with the stock density.
    mujoco.mj_setTotalmass(from_densities, 14.0)
    references["mj_setTotalmass"] = from_densities
    for reference in references.values():
        np.testing.assert_allclose(model.body_mass, reference.body_mass, rtol=0, atol=1e-9)
        np.testing.assert_allclose(model.body_inertia, reference.body_inertia, rtol=0, atol=1e-9)
        np.testing.assert_array_equal(model.body_pos, reference.body_pos)
        np.testing.assert_array_equal(model.geom_size, reference.geom_size)


def _two_geom_model(compiler: str = "", box: str = "") -> str:
    """A body with a sphere and a box; ``compiler`` and ``box`` are extra attributes."""
    return (
        f"<mujoco><compiler {compiler}/><worldbody><body>"
        f'<geom size="0.1"/><geom type="box" size=".1 .2 .3" pos="1 0 0" {box}/>'
        "</body></worldbody></mujoco>"
    )


def test_replace_settotalmass_on_other_models():
    plain = mujoco.MjModel.from_xml_string(_two_geom_model())
    # no <default>: one is added; the total is the one asked for, in the proportions of the volumes
    root = ET.fromstring(_two_geom_model(compiler='settotalmass="2.5"'))
    replace_settotalmass(root)
    assert root.find("compiler").attrib == {} and root.find("default/geom").get("density") is not None
    scaled = mujoco.MjModel.from_xml_string(ET.tostring(root, encoding="unicode"))
    np.testing.assert_allclose(scaled.body_mass, plain.body_mass * 2.5 / mujoco.mj_getTotalmass(plain), rtol=1e-12)
    # without the attribute: untouched
    root = ET.fromstring(_two_geom_model())
    replace_settotalmass(root)
    assert ET.tostring(root, encoding="unicode") == ET.tostring(ET.fromstring(_two_geom_model()), encoding="unicode")
    # a mass of its own cannot follow one density: an error, the model left as it was
    explicit = ET.fromstring(_two_geom_model(compiler='settotalmass="2"', box='mass="1"'))
    with pytest.raises(ValueError, match="set their own mass"):
        replace_settotalmass(explicit)
    assert explicit.find("compiler").get("settotalmass") == "2"


def test_every_variant_builds_without_mujoco_warnings(tmp_path, monkeypatch, mujoco_warnings):
    monkeypatch.setenv("SB3_GRCPO_CACHE", str(tmp_path))  # generate every XML here, inside the capture
    for robot, version in ROBOT_VERSIONS:
        for variant in VARIANT_SCALES:
            env = gym.make(env_id(robot, variant, version))
            env.reset(seed=0)
            env.step(env.action_space.sample())
            env.close()
    assert mujoco_warnings == []


# --- envs ----------------------------------------------------------------------------------


@pytest.mark.parametrize("robot,version", ROBOT_VERSIONS)
def test_variants_keep_the_stock_spaces(robot, version, mujoco_warnings):
    stock = gym.make(f"{robot}-{version}")
    # Gymnasium's own HalfCheetah XML sets the deprecated settotalmass; the variants must not
    assert all("settotalmass" in message for message in mujoco_warnings)
    mujoco_warnings.clear()
    for variant, leg_scale in VARIANT_SCALES.items():
        env = gym.make(env_id(robot, variant, version))
        assert env.observation_space == stock.observation_space
        assert env.action_space == stock.action_space
        assert env.unwrapped.leg_scale == leg_scale
        assert env.spec.max_episode_steps == 1000
        assert isinstance(env.unwrapped, type(stock.unwrapped))
        obs, _ = env.reset(seed=0)
        assert obs.shape == stock.observation_space.shape
        env.close()
    assert mujoco_warnings == []


@pytest.mark.parametrize("robot,version", ROBOT_VERSIONS)
def test_sb3_check_env(robot, version):
    env = gym.make(env_id(robot, "LongLeg" if robot != "Ant" else "ShortLeg", version))
    check_env(env, warn=True)


def test_registered_ids():
    ids = register_envs()
    assert len(ids) == len(set(ids)) == 24 + 12  # the variants, then the velocity tasks
    before = len(gym.registry)
    assert register_envs() == ids  # idempotent
    assert len(gym.registry) == before
    assert env_id("Ant", "LongLeg") == "AntLongLeg-v4"
    assert env_id("Walker2d", "Tilt", "v5") == "Walker2dTilt-v5"
    assert VARIANT_SCALES == {"ShortLeg": 0.8, "LongLeg": 1.2, "Tilt": 1.0}
    for robot in ROBOTS:
        for version in VERSIONS:
            for variant, scale in VARIANT_SCALES.items():
                spec = gym.spec(env_id(robot, variant, version))
                assert spec.kwargs["leg_scale"] == scale and spec.max_episode_steps == 1000
                assert (spec.kwargs.get("healthy_angle_range") == (-1.0, 1.0)) == (robot == "Hopper")


def test_import_registers_without_building_anything(tmp_path):
    code = (
        "import sys, gymnasium as gym, sb3_grcpo\n"
        "assert 'HopperShortLeg-v4' in gym.registry and 'AntTilt-v5' in gym.registry\n"
        "assert 'mujoco' not in sys.modules, 'import should not load MuJoCo'\n"
    )
    env = {**os.environ, "SB3_GRCPO_CACHE": str(tmp_path)}
    subprocess.run([sys.executable, "-c", code], check=True, env=env, timeout=120)
    assert list(tmp_path.iterdir()) == []


#: Packages of the extras (setup.cfg) that the core (the algorithms, the envs, evaluation) must not import.
EXTRAS_ONLY = ("rl_zoo3", "optuna", "pandas", "matplotlib", "seaborn")


def test_core_imports_none_of_the_extras():
    code = (
        "import sys\n"
        "import sb3_grcpo\n"
        "from sb3_grcpo import GRPCPO, PCPO\n"
        "import sb3_grcpo.grpcpo.phase1, sb3_grcpo.envs.morphology, sb3_grcpo.envs.tilt, sb3_grcpo.evaluation\n"
        f"print(sorted(name for name in {EXTRAS_ONLY!r} if name in sys.modules))\n"
    )
    result = subprocess.run([sys.executable, "-c", code], check=True, capture_output=True, text=True, timeout=120)
    assert result.stdout.strip() == "[]", f"the core imports {result.stdout.strip()}: import them lazily"
    setup_cfg = configparser.ConfigParser()
    setup_cfg.read(Path(__file__).resolve().parents[1] / "setup.cfg")
    core = [re.split(r"[<>=!\[ ;]", line.strip())[0] for line in setup_cfg["options"]["install_requires"].split("\n")]
    core = [name.lower().replace("-", "_") for name in core if name]
    assert "torch" in core and not set(core) & {*EXTRAS_ONLY, "requests", "tensorboard", "rich", "tqdm"}


def test_make_morphology_env_is_the_registered_env():
    made = make_morphology_env("Hopper", 0.8)
    registered = gym.make("HopperShortLeg-v4")
    assert made.spec.id == "HopperShortLeg-v4"
    assert made.spec.kwargs == registered.spec.kwargs
    assert made.spec.max_episode_steps == 1000
    assert str(made) == str(registered)  # same wrapper chain: TimeLimit ... TiltCost
    assert made.unwrapped._healthy_angle_range == (-1.0, 1.0)
    obs_a, _ = made.reset(seed=3)
    obs_b, _ = registered.reset(seed=3)
    np.testing.assert_array_equal(obs_a, obs_b)
    rng = np.random.default_rng(0)
    for _ in range(20):
        action = rng.uniform(-1, 1, made.action_space.shape)
        step_a, step_b = made.step(action), registered.step(action)
        np.testing.assert_array_equal(step_a[0], step_b[0])
        assert step_a[1:4] == step_b[1:4] and step_a[4]["cost"] == step_b[4]["cost"]

    # any scale, and user kwargs override the defaults
    env = make_morphology_env("Walker2d", 0.9, "v5", healthy_z_range=(0.5, 3.0), max_episode_steps=50, cos_min=0.8)
    assert env.unwrapped.leg_scale == 0.9 and env.spec.id == "Walker2dMorphology-v5"
    assert env.unwrapped._healthy_z_range == (0.5, 3.0)
    assert env.spec.max_episode_steps == 50
    tilt = env
    while not isinstance(tilt, TiltCost):
        tilt = tilt.env
    assert tilt.cos_min == 0.8
    hopper = make_morphology_env("Hopper", 1.2, healthy_angle_range=(-0.2, 0.2))
    assert hopper.unwrapped._healthy_angle_range == (-0.2, 0.2)
    # a spec rebuilds the same env
    again = gym.make(env.spec)
    assert again.unwrapped.leg_scale == 0.9 and again.unwrapped._healthy_z_range == (0.5, 3.0)


def test_healthy_z_bounds_follow_the_legs():
    def bounds(robot, variant, **kwargs):
        return gym.make(env_id(robot, variant), **kwargs).unwrapped._healthy_z_range

    assert bounds("Hopper", "Tilt") == (0.7, float("inf"))
    assert bounds("Hopper", "ShortLeg") == pytest.approx((0.30 + 0.40 * 0.8, float("inf")))
    assert bounds("Walker2d", "LongLeg") == pytest.approx((0.30 + 0.5 * 1.2, 0.30 + 1.7 * 1.2))
    assert bounds("Ant", "LongLeg") == pytest.approx((0.2, 1.2))
    assert bounds("Ant", "ShortLeg") == (0.2, 1.0)  # never below the unscaled spawn height
    assert bounds("Hopper", "LongLeg", healthy_z_range=(0.7, 5.0)) == (0.7, 5.0)
    assert not hasattr(gym.make("HalfCheetahLongLeg-v4").unwrapped, "_healthy_z_range")


def test_long_leg_ant_is_not_cut_short_by_the_height_ceiling():
    """Random actions, 20 steps: how many episodes end because the torso rose above the ceiling."""

    def ended_high(env_id, **kwargs):
        env = gym.make(env_id, **kwargs)
        env.action_space.seed(0)
        count = 0
        for episode in range(40):
            env.reset(seed=episode)
            for _ in range(20):
                _, _, terminated, _, _ = env.step(env.action_space.sample())
                if terminated:
                    count += env.unwrapped.data.qpos[2] > 0.5
                    break
        return count

    # measured: stock Ant 3/40, LongLeg with the stock ceiling 16/40, with the scaled one 4/40
    stock_ceiling = ended_high("AntLongLeg-v4", healthy_z_range=(0.2, 1.0))
    scaled_ceiling = ended_high("AntLongLeg-v4")
    stock_body = ended_high("AntTilt-v4")
    assert stock_ceiling >= 3 * max(stock_body, 1)  # the stock bound cuts many LongLeg episodes short
    assert scaled_ceiling <= stock_body + 3


def test_env_pickles_and_rebuilds_the_same_body():
    env = gym.make("Walker2dLongLeg-v5")
    clone = pickle.loads(pickle.dumps(env))
    assert clone.unwrapped.leg_scale == 1.2
    np.testing.assert_array_equal(clone.unwrapped.model.body_pos, env.unwrapped.model.body_pos)
    assert clone.unwrapped._healthy_z_range == env.unwrapped._healthy_z_range


def test_variants_run_in_subproc_vec_env():
    # forkserver (SB3's default on Linux) starts fresh workers that unpickle their factories, so
    # the id names the module that registers it ("module:id"), or the factory is module-level
    vec_env = SubprocVecEnv(
        [
            functools.partial(gym.make, "sb3_grcpo:HopperShortLeg-v4"),
            functools.partial(make_morphology_env, "Hopper", 0.8, "v4"),
        ],
        start_method="forkserver",
    )
    try:
        assert vec_env.get_attr("leg_scale") == [0.8, 0.8]
        vec_env.seed(0)
        vec_env.reset()
        for _ in range(5):
            _, _, _, infos = vec_env.step(np.stack([vec_env.action_space.sample() for _ in range(2)]))
            assert all(info["cost"] in (0.0, 1.0) and "tilt_cos" in info for info in infos)
    finally:
        vec_env.close()


def test_make_vec_env_with_registered_ids():
    vec_env = make_vec_env("AntLongLeg-v5", n_envs=2, seed=0)
    assert vec_env.get_attr("leg_scale") == [1.2, 1.2]
    vec_env.reset()
    _, _, _, infos = vec_env.step(np.zeros((2, *vec_env.action_space.shape)))
    assert all("cost" in info for info in infos)


# --- cache ---------------------------------------------------------------------------------


def _build(scale: float) -> str:
    return str(scaled_xml_path("Hopper", "v4", scale))


def test_xml_cache_is_written_once_and_atomically(tmp_path, monkeypatch):
    monkeypatch.setenv("SB3_GRCPO_CACHE", str(tmp_path))
    path = scaled_xml_path("Hopper", "v4", 0.85)
    assert path.parent == tmp_path and "hopper" in path.name and "v4" in path.name and "0p85" in path.name
    mtime = path.stat().st_mtime_ns
    calls = []
    monkeypatch.setattr(morphology, "scaled_xml", lambda *args: calls.append(args) or "")
    assert scaled_xml_path("Hopper", "v4", 0.85) == path  # reused, not rebuilt
    assert calls == [] and path.stat().st_mtime_ns == mtime
    assert scaled_xml_path("Hopper", "v4", 1.0) == stock_xml_path("Hopper", "v4")
    assert scaled_xml_path("Hopper", "v5", 0.85) != path
    monkeypatch.undo()

    # several processes building the same new scale at once all get a complete file
    monkeypatch.setenv("SB3_GRCPO_CACHE", str(tmp_path / "concurrent"))
    with multiprocessing.get_context("fork").Pool(2) as pool:
        paths = pool.map(_build, [0.91] * 4)
    assert len(set(paths)) == 1
    assert [p.name for p in (tmp_path / "concurrent").iterdir()] == [os.path.basename(paths[0])]  # no temp files
    mujoco.MjModel.from_xml_path(paths[0])


# --- bad input -----------------------------------------------------------------------------


@pytest.mark.parametrize(
    "args,match",
    [
        (("Cheetah", 0.8), "Unknown robot.*HalfCheetah"),
        (("Hopper", 0.8, "v3"), "Unknown version.*v4"),
        (("Hopper", 0.0), r"outside the range \[0.5, 1.5\]"),
        (("Hopper", -1.0), "outside the range"),
        (("Hopper", 1.6), "outside the range"),
        (("Hopper", float("nan")), "outside the range"),
        (("Ant", 1.3), r"outside the range \[0.5, 1.2\] where Ant"),
    ],
)
def test_bad_input_is_a_value_error(args, match):
    with pytest.raises(ValueError, match=match):
        make_morphology_env(*args)


def test_bad_input_at_construction():
    with pytest.raises(ValueError, match="outside the range"):
        gym.make("HopperShortLeg-v4", leg_scale=3.0)
    with pytest.raises(ValueError, match="xml_file"):
        make_morphology_env("Ant", 0.8, xml_file="ant.xml")
    with pytest.raises(ValueError, match="Unknown variant.*ShortLeg"):
        env_id("Hopper", "Short")
    with pytest.raises(TypeError, match="number"):
        make_morphology_env("Hopper", "long")
    assert LEG_SCALE_RANGE["Hopper"] == (0.5, 1.5)


def test_cli_table(monkeypatch, capsys):
    from sb3_grcpo.envs import __main__ as cli

    monkeypatch.setattr(cli, "ROBOTS", ("Hopper",))
    cli.main(["--episodes", "1"])
    lines = capsys.readouterr().out.splitlines()
    rows = [line.split() for line in lines if line.startswith("Hopper")]
    assert [row[1] for row in rows] == ["ShortLeg", "Tilt", "LongLeg"]
    assert [float(row[2]) for row in rows] == [0.8, 1.0, 1.2]
    assert all(float(row[3]) > 0 for row in rows)  # a zero-action Hopper falls over and tilts
