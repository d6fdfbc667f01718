"""``load_source(path)`` without an env: the model is built from the checkpoint's spaces, the target env comes
with ``set_env`` (it gets the source's VecNormalize statistics and sets the horizon), GRPCPO's Phase 1 runs on
it at the first ``learn``, and ``learn`` without an env says how to give it one."""

import gymnasium as gym
import numpy as np
import pytest
import torch as th
from stable_baselines3 import PPO
from stable_baselines3.common.env_util import make_vec_env
from stable_baselines3.common.vec_env import VecNormalize

import sb3_grcpo  # noqa: F401
from sb3_grcpo import GRPCPO, PCPO

#: The target body, with episodes cut at 50 steps so that Phase 1 and the first rollout take seconds.
TARGET = "AntShortLeg-v4"
HORIZON = 50
TINY = dict(n_steps=64, batch_size=64, n_critic_updates=1)


@pytest.fixture(scope="module")
def ant_folder(tmp_path_factory):
    """An (untrained) PPO source on AntTilt-v4 saved as ``ppo_ant.zip``, with VecNormalize statistics beside it."""
    folder = tmp_path_factory.mktemp("ant_source")
    env = VecNormalize(make_vec_env("AntTilt-v4", n_envs=1, seed=0))
    env.reset()
    for _ in range(20):  # statistics that differ from a fresh VecNormalize's
        env.step(np.array([env.action_space.sample()]))
    ppo = PPO("MlpPolicy", env, seed=0, policy_kwargs=dict(net_arch=[16]))
    ppo.save(folder / "ppo_ant.zip")
    env.save(str(folder / "vecnormalize.pkl"))
    return folder


def target_env() -> gym.Env:
    return gym.make(TARGET, max_episode_steps=HORIZON)


def check_built_from_the_checkpoint(model: PCPO, folder) -> None:
    """The model has no env yet, holds the source's spaces and acts as the source does; learn names the fix."""
    source = PPO.load(folder / "ppo_ant.zip")
    assert model.get_env() is None
    assert model.observation_space == source.observation_space and model.action_space == source.action_space
    obs = np.random.default_rng(0).normal(size=(4, *source.observation_space.shape)).astype(np.float32)
    np.testing.assert_array_equal(model.predict(obs, deterministic=True)[0], source.predict(obs, deterministic=True)[0])
    with pytest.raises(ValueError, match=r"pass env= to load_source .* or call model\.set_env\(env\)"):
        model.learn(1)
    assert model.num_timesteps == 0


def check_target_env_set(model: PCPO, folder) -> None:
    """set_env on the changed body: the source's VecNormalize statistics and the env's horizon came with it."""
    model.set_env(target_env())
    saved = VecNormalize.load(str(folder / "vecnormalize.pkl"), make_vec_env("AntTilt-v4", n_envs=1))
    vec_normalize = model.get_vec_normalize_env()
    assert vec_normalize is not None
    np.testing.assert_array_equal(vec_normalize.obs_rms.mean, saved.obs_rms.mean)
    assert model.get_env().get_attr("leg_scale")[0] == pytest.approx(0.8)
    assert model.cost_horizon == HORIZON


def test_grpcpo_design_card_line_then_set_env_then_learn(ant_folder, monkeypatch):
    monkeypatch.chdir(ant_folder)
    model = GRPCPO.load_source("ppo_ant.zip")
    check_built_from_the_checkpoint(model, ant_folder)
    assert not model.phase1_done
    check_target_env_set(model, ant_folder)
    model.learn(1)  # one rollout of the default n_steps
    # Phase 1 ran on the env set_env gave (its episodes end by the 50-step limit; the source body's run 1000)
    assert model.phase1_done and len(model.reference_lengths) == model.n_reference_episodes
    assert model.reference_lengths.max() <= HORIZON
    assert float(model.risk_network.leg_scale) == pytest.approx(0.8)
    assert model.num_timesteps == model.n_steps and model._n_updates == 1


def test_pcpo_design_card_line_then_set_env_then_learn(ant_folder, monkeypatch):
    monkeypatch.chdir(ant_folder)
    model = PCPO.load_source("ppo_ant.zip")
    check_built_from_the_checkpoint(model, ant_folder)
    assert model.cost_rate_limit is None  # the rate limit cost_limit / H waits for the env's horizon
    check_target_env_set(model, ant_folder)
    assert model.cost_rate_limit == pytest.approx(model.cost_limit / HORIZON)
    assert model.constraint.cost_limit == pytest.approx(model.cost_rate_limit)
    model.learn(1)
    assert model.num_timesteps == model.n_steps and model._n_updates == 1


@pytest.mark.parametrize("algo, extra", [(PCPO, {}), (GRPCPO, dict(n_reference_episodes=3))])
def test_set_env_later_trains_as_the_env_given_at_once(ant_folder, algo, extra):
    """load_source(path, env=...) and load_source(path) + set_env(...) are the same model: identical after learn,
    also with several sub-envs (the rollout buffer is sized to the env set)."""

    def venv():
        return make_vec_env(TARGET, n_envs=2, seed=1, env_kwargs=dict(max_episode_steps=HORIZON))

    at_once = algo.load_source(ant_folder / "ppo_ant.zip", env=venv(), seed=0, **TINY, **extra)
    at_once.learn(256)
    later = algo.load_source(ant_folder / "ppo_ant.zip", seed=0, **TINY, **extra)
    later.set_env(venv())
    later.learn(256)
    assert later.rollout_buffer.n_envs == 2 and later.num_timesteps == at_once.num_timesteps == 256
    for ours, theirs in zip(later.policy.state_dict().values(), at_once.policy.state_dict().values(), strict=True):
        th.testing.assert_close(ours, theirs, rtol=0, atol=0)
    if algo is GRPCPO:
        np.testing.assert_array_equal(later.reference_costs, at_once.reference_costs)


def test_a_model_saved_before_its_env_takes_the_source_statistics_after_load(ant_folder, tmp_path):
    model = PCPO.load_source(ant_folder / "ppo_ant.zip", **TINY)
    model.save(tmp_path / "pcpo")
    loaded = PCPO.load(tmp_path / "pcpo")
    loaded.set_env(target_env())
    assert loaded.get_vec_normalize_env() is not None
    assert loaded.cost_rate_limit == pytest.approx(loaded.cost_limit / HORIZON)
    loaded.learn(64)
    assert loaded.num_timesteps == 64
    given = PCPO.load(tmp_path / "pcpo", env=target_env())  # the env given to load is its target env as well
    assert given.get_vec_normalize_env() is not None and given.constraint.cost_limit == loaded.cost_rate_limit


def test_set_env_checks_the_checkpoints_spaces_and_no_env_without_a_source_is_refused(ant_folder):
    model = GRPCPO.load_source(ant_folder / "ppo_ant.zip", **TINY)
    with pytest.raises(ValueError, match="observation space"):
        model.set_env("HopperShortLeg-v4")
    with pytest.raises(ValueError, match="needs an env"):
        PCPO("MlpPolicy", None)
