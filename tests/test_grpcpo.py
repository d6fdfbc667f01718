import zipfile

import gymnasium as gym
import numpy as np
import pandas as pd
import pytest
import torch as th
from stable_baselines3 import PPO, SAC
from stable_baselines3.common.env_util import make_vec_env
from stable_baselines3.common.logger import configure
from stable_baselines3.common.vec_env import DummyVecEnv, VecNormalize

import sb3_grcpo  # noqa: F401
from sb3_grcpo import GRPCPO
from sb3_grcpo.envs.toy import ConstrainedBanditEnv, stochastic_episode_costs
from sb3_grcpo.grpcpo.phase1 import (
    DEFAULT_N_REFERENCE_SAMPLES,
    ReferenceCostCallback,
    jeffreys_no_event_bound,
    no_cost_limit,
)

TINY = dict(n_steps=128, batch_size=128, n_critic_updates=2, n_reference_episodes=3)
BANDIT = dict(n_steps=100, batch_size=100, gamma=0.95, target_kl=0.02, seed=0)


@pytest.fixture(scope="module")
def hopper_source(tmp_path_factory):
    """A PPO trained a few thousand steps on HopperTilt-v4 with VecNormalize, saved zoo-style."""
    folder = tmp_path_factory.mktemp("source")
    env = VecNormalize(make_vec_env("HopperTilt-v4", n_envs=1, seed=0))
    ppo = PPO(
        "MlpPolicy",
        env,
        n_steps=512,
        batch_size=128,
        n_epochs=2,
        seed=0,
        policy_kwargs=dict(
            net_arch=dict(pi=[32, 32], vf=[32, 32]), log_std_init=-1.0, ortho_init=False, activation_fn=th.nn.ReLU
        ),
    )
    ppo.learn(2048)
    ppo.save(folder / "HopperTilt-v4.zip")
    env.save(str(folder / "vecnormalize.pkl"))
    return folder


def test_load_source_copies_actor_critic_and_vecnormalize(hopper_source):
    source = PPO.load(hopper_source / "HopperTilt-v4.zip")
    model = GRPCPO.load_source(hopper_source, env="HopperShortLeg-v4", **TINY)
    assert model.policy_kwargs["net_arch"] == dict(pi=[32, 32], vf=[32, 32])
    assert model.policy.activation_fn is th.nn.ReLU
    obs = th.randn(16, 11)
    with th.no_grad():
        ours, theirs = model.policy.get_distribution(obs).distribution, source.policy.get_distribution(obs).distribution
        th.testing.assert_close(ours.mean, theirs.mean, rtol=0, atol=0)
        th.testing.assert_close(ours.stddev, theirs.stddev, rtol=0, atol=0)
        th.testing.assert_close(model.policy.predict_values(obs), source.policy.predict_values(obs), rtol=0, atol=0)
    vec_normalize = model.get_vec_normalize_env()
    saved = VecNormalize.load(str(hopper_source / "vecnormalize.pkl"), DummyVecEnv([lambda: gym.make("HopperTilt-v4")]))
    assert vec_normalize is not None
    np.testing.assert_array_equal(vec_normalize.obs_rms.mean, saved.obs_rms.mean)
    np.testing.assert_array_equal(vec_normalize.obs_rms.var, saved.obs_rms.var)
    assert model.get_env().get_attr("leg_scale")[0] == pytest.approx(0.8)


def test_zoo_normalised_env_gets_the_source_statistics(hopper_source):
    env = VecNormalize(make_vec_env("HopperLongLeg-v4", n_envs=1))
    model = GRPCPO("MlpPolicy", env, source=hopper_source, **TINY)
    saved = VecNormalize.load(str(hopper_source / "vecnormalize.pkl"), DummyVecEnv([lambda: gym.make("HopperTilt-v4")]))
    assert model.get_vec_normalize_env() is env
    np.testing.assert_array_equal(env.obs_rms.mean, saved.obs_rms.mean)


def test_space_mismatch_is_refused(hopper_source):
    with pytest.raises(ValueError, match="observation space"):
        GRPCPO.load_source(hopper_source, env="Walker2dShortLeg-v4", **TINY)


def test_end_to_end_phase1_once_logs_save_load_resume(hopper_source, tmp_path, monkeypatch):
    calls = []
    original = ReferenceCostCallback._on_training_start

    def counting(self):
        calls.append(1)
        return original(self)

    monkeypatch.setattr(ReferenceCostCallback, "_on_training_start", counting)
    model = GRPCPO.load_source(hopper_source, env="HopperShortLeg-v4", seed=0, **TINY)
    model.set_logger(configure(str(tmp_path / "log"), ["csv"]))
    model.learn(384)
    model.logger.close()
    assert model.phase1_done and len(calls) == 1
    assert model.num_timesteps == 384  # Phase 1 steps do not count
    assert len(model.reference_lengths) == 3 and len(model.reference_costs) == DEFAULT_N_REFERENCE_SAMPLES
    header = (tmp_path / "log" / "progress.csv").read_text().splitlines()[0].split(",")
    for key in [
        "train/risk_percentile",
        "train/risk_threshold",
        "train/risk_cost_limit",
        "phase1/mu_ref",
        "phase1/sigma_ref",
        "phase1/median",
        "phase1/fit_max_error",
        "rollout/ep_cost_mean",
    ]:
        assert key in header, key

    model.save(tmp_path / "grpcpo")
    loaded = GRPCPO.load(tmp_path / "grpcpo", env=model.get_env())
    obs = th.randn(8, 11).numpy()
    np.testing.assert_array_equal(model.predict(obs, deterministic=True)[0], loaded.predict(obs, deterministic=True)[0])
    assert loaded.phase1_done
    assert loaded.constraint.delta_t == pytest.approx(model.constraint.delta_t)
    assert loaded.mu_ref == model.mu_ref and loaded.sigma_ref == model.sigma_ref
    np.testing.assert_array_equal(loaded.reference_costs, model.reference_costs)
    # the limit's floor: the lowest reference episode's cost (rate) or the no-cost limit, saved with the model and
    # given to its constraint
    assert model.lowest_reference_cost is not None and model.lowest_reference_cost >= 0.0
    no_cost = no_cost_limit(int(sum(model.reference_lengths)), "rate", model.n_steps, model.n_envs, 1.0)
    assert model.cost_limit_floor == max(model.lowest_reference_cost, no_cost)
    assert loaded.cost_limit_floor == model.cost_limit_floor == loaded.constraint.min_cost_limit
    for costs in (10.0, 40.0, 90.0):
        assert loaded.risk_network.risk_percentile(costs) == pytest.approx(model.risk_network.risk_percentile(costs))
    png = loaded.plot_risk_map(tmp_path / "risk_map.png")
    assert png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    loaded.learn(128, reset_num_timesteps=False)
    assert len(calls) == 1  # resume skips Phase 1
    assert loaded.num_timesteps == 384 + 128


def bandit_source(tmp_path):
    """An untrained PPO on the bandit: mean action ~0, so episode costs ~ Binomial(20, 0.5)."""
    ppo = PPO("MlpPolicy", make_vec_env(ConstrainedBanditEnv, n_envs=1), seed=3, policy_kwargs=dict(net_arch=[16]))
    ppo.save(tmp_path / "bandit_source.zip")
    return tmp_path / "bandit_source.zip"


@pytest.mark.parametrize("cost_measure", ["rate", "episode"])
def test_grpcpo_lowers_risk_percentile_where_ppo_finetuning_does_not(tmp_path, cost_measure):
    path = bandit_source(tmp_path)
    model = GRPCPO.load_source(
        path,
        make_vec_env(ConstrainedBanditEnv, n_envs=4, seed=0),
        delta_target=0.2,
        delta_min=0.1,
        n_reference_episodes=30,
        cost_measure=cost_measure,
        **BANDIT,
    )
    model.learn(6000)
    ppo = PPO.load(path, env=make_vec_env(ConstrainedBanditEnv, n_envs=4, seed=0), n_steps=100, batch_size=100, gamma=0.95)
    ppo.learn(6000)
    grpcpo_cost, grpcpo_reward = stochastic_episode_costs(model, make_vec_env(ConstrainedBanditEnv, n_envs=4, seed=9))
    ppo_cost, _ = stochastic_episode_costs(ppo, make_vec_env(ConstrainedBanditEnv, n_envs=4, seed=9))
    per = 20.0 if cost_measure == "rate" else 1.0  # the rate of a 20-step episode: its cost / 20
    grpcpo_percentile = model.risk_network.risk_percentile(grpcpo_cost / per)
    ppo_percentile = model.risk_network.risk_percentile(ppo_cost / per)
    assert 8.0 < model.mu_ref * per < 12.0  # the reference costs Binomial(20, 1/2)
    assert ppo_percentile > 0.95  # unconstrained fine-tuning leaves the reference distribution
    # The source sits at the 50th percentile by construction; delta_target = 0.2 (delta_t adapts in [0.1, 0.9]).
    assert grpcpo_percentile <= 0.45
    assert grpcpo_cost / per < model.mu_ref
    assert grpcpo_reward > -20.0


def test_bad_sources_are_refused(tmp_path, hopper_source):
    with pytest.raises(FileNotFoundError, match="does not exist"):
        GRPCPO.load_source(tmp_path / "missing.zip", env="HopperShortLeg-v4")
    (tmp_path / "garbage.zip").write_text("not a zip")
    with pytest.raises(ValueError, match="not an SB3 checkpoint"):
        GRPCPO.load_source(tmp_path / "garbage.zip", env="HopperShortLeg-v4")
    with zipfile.ZipFile(tmp_path / "other.zip", "w") as archive:
        archive.writestr("readme.txt", "hello")
    with pytest.raises(ValueError, match="not an SB3 checkpoint"):
        GRPCPO.load_source(tmp_path / "other.zip", env="HopperShortLeg-v4")
    SAC("MlpPolicy", "Pendulum-v1", learning_starts=0).save(tmp_path / "sac.zip")
    with pytest.raises(ValueError, match="not PPO's ActorCriticPolicy"):
        GRPCPO.load_source(tmp_path / "sac.zip", env="Pendulum-v1")
    (tmp_path / "empty_run").mkdir()
    with pytest.raises(FileNotFoundError, match="no single model zip"):
        GRPCPO.load_source(tmp_path / "empty_run", env="HopperShortLeg-v4")
    with pytest.raises(ValueError, match="reference_source is for the random-initialisation ablation"):
        GRPCPO("MlpPolicy", "HopperShortLeg-v4", source=hopper_source, reference_source=tmp_path / "other.zip")


def test_env_without_cost_is_refused_before_training(tmp_path):
    path = bandit_source(tmp_path)
    model = GRPCPO.load_source(path, make_vec_env(ConstrainedBanditEnv, n_envs=1, env_kwargs=dict(report_cost=False)), **TINY)
    with pytest.raises(ValueError, match="TiltCost"):
        model.learn(128)
    assert model._n_updates == 0 and not model.phase1_done


@pytest.mark.parametrize(
    "kwargs, message",
    [
        (dict(delta_min=0.6, delta_target=0.5), "delta_min"),
        (dict(delta_max=0.4), "delta"),
        (dict(delta_max=1.2), "delta"),
        (dict(alpha=-0.1), "alpha"),
        (dict(n_reference_episodes=1), "n_reference_episodes"),
        (dict(risk_linearization="taylor"), "risk_linearization"),
        (dict(risk_limit_floor="false"), "risk_limit_floor must be True or False"),  # a string would read as True
    ],
)
def test_bad_hyperparameters_are_refused(kwargs, message):
    with pytest.raises(ValueError, match=message):
        GRPCPO("MlpPolicy", DummyVecEnv([ConstrainedBanditEnv]), **kwargs)


def test_chain_recovery_moves_the_policy_down_the_cost(tmp_path):
    """Where h_psi is flat the chain form's recovery step used slope * T * a (slope ~ 0): KL 0, logged as a full step.
    Here nearly every action costs, so the cost gradient rests on the few that do not and one recovery step moves the
    mean either way; five (2,400 steps) moved it down on 3 of 4 seeds, two (1,200 steps) on 2 or 3 of 5."""
    source = PPO.load(bandit_source(tmp_path))
    with th.no_grad():
        source.policy.action_net.bias -= 1.0  # a cautious reference: episode costs ~3
    source.save(tmp_path / "cautious.zip")
    model = GRPCPO.load_source(
        tmp_path / "cautious.zip",
        make_vec_env(ConstrainedBanditEnv, n_envs=4, seed=0),
        risk_linearization="chain",
        n_reference_episodes=30,
        **BANDIT,
    )
    model.learn(400)
    with th.no_grad():
        model.policy.action_net.bias += 3.0  # far above every reference episode: h_psi is flat there
    probe = th.linspace(0, 1, 11).reshape(-1, 1)
    with th.no_grad():
        mean_before = model.policy.get_distribution(probe).distribution.mean.mean().item()
    model.set_logger(configure(str(tmp_path / "log"), ["csv"]))
    model.learn(2400, reset_num_timesteps=False)
    model.logger.close()
    with th.no_grad():
        mean_after = model.policy.get_distribution(probe).distribution.mean.mean().item()
    progress = pd.read_csv(tmp_path / "log" / "progress.csv")
    recovery = progress[progress["train/recovery"] == 1]
    assert len(recovery) >= 2
    assert (recovery["train/risk_slope"] < 1e-6).all()
    assert (recovery["train/kl"] > 1e-3).all() and (recovery["train/step_fraction"] > 0).all()
    assert mean_after < mean_before - 0.05  # the action (so the cost) goes down


def test_rate_measure_fits_h_psi_on_the_reference_cost_rates(tmp_path):
    model = GRPCPO.load_source(
        bandit_source(tmp_path),
        make_vec_env(ConstrainedBanditEnv, n_envs=2, seed=0),
        cost_measure="rate",
        n_reference_episodes=10,
        n_steps=100,
        batch_size=100,
        seed=0,
    )
    model.set_logger(configure(str(tmp_path / "log"), ["csv"]))
    model.learn(600)  # train/ keys reach the csv from the second dump on
    model.logger.close()
    assert model.cost_rate_limit is None  # GRPCPO's limit is relative: no per-step limit is needed
    assert np.all(model.reference_costs <= 1.0) and 0.3 < model.mu_ref < 0.7  # rates of Binomial(20, 1/2) / 20
    assert model.reference_lengths is not None and np.all(model.reference_lengths == 20)
    progress = pd.read_csv(tmp_path / "log" / "progress.csv")
    assert 0.3 < progress["phase1/cost_limit_delta_target"].dropna().iloc[0] < 0.7  # in rate units
    assert (progress["train/cost_measure"].dropna() == "rate").all()
    risk_cost_limit = progress["train/risk_cost_limit"].dropna()
    assert len(risk_cost_limit) > 0 and (risk_cost_limit < 1.0).all()
    model.plot_risk_map(tmp_path / "risk.png")
    assert (tmp_path / "risk.png").stat().st_size > 0


@pytest.mark.parametrize("reference_estimator", ["rollout", "episode"])
def test_the_unchanged_source_scores_the_median_percentile_of_a_reference_measured_as_phase_2_measures(
    tmp_path, reference_estimator
):
    """Known answer: on FallOrRunEnv two thirds of the episodes fall (rate 0.4) and one third runs (rate 0.05),
    whatever the policy does. Phase 2 reads one rollout's pooled rate (about 0.08), so against a reference of
    such rollouts ("rollout", the default) the unchanged source scores a percentile of 0.5 on average, while
    against the per-episode rates (the paper's form) it scores near 0 and eq. 15 would move delta_t before
    anything has changed."""
    from stable_baselines3.common.callbacks import CallbackList

    from sb3_grcpo.envs.toy import FallOrRunEnv

    def make_env():  # the rates of the docstring on a fifth of the lengths: 10-step falls, 200-step runs
        return FallOrRunEnv(fall_length=10, fall_cost=4, run_length=200, run_cost=10)

    source = tmp_path / "source.zip"
    PPO("MlpPolicy", make_vec_env(make_env, n_envs=1, seed=0), n_steps=64, policy_kwargs=dict(net_arch=[8])).save(source)
    model = GRPCPO(
        "MlpPolicy",
        make_vec_env(make_env, n_envs=1, seed=1),
        source=source,
        n_steps=128,
        batch_size=128,
        n_reference_episodes=300,
        cost_measure="rate",
        reference_estimator=reference_estimator,
        seed=1,
    )
    model.learn(0)  # Phase 1 alone
    assert model.phase1_done
    callback = CallbackList([])
    callback.init_callback(model)
    percentiles = []
    for _ in range(60):  # Phase 2's own measurement of the unchanged policy, rollout after rollout
        model.collect_rollouts(model.env, callback, model.rollout_buffer, n_rollout_steps=model.n_steps)
        percentiles.append(model.risk_network.risk_percentile(model.cost_measurement().value))
    if reference_estimator == "rollout":
        assert np.mean(percentiles) == pytest.approx(0.5, abs=0.1)
        assert model.sigma_ref >= 1.0 / model.n_steps  # floored at one cost unit per rollout at the least
    else:
        assert np.mean(percentiles) < 0.2 and np.median(model.reference_costs) == pytest.approx(0.4)


@pytest.mark.parametrize("cost_measure, warm_start", [("rate", True), ("rate", "cut"), ("episode", True)])
def test_the_cost_critics_warm_start_fits_what_training_fits(tmp_path, cost_measure, warm_start):
    """Three reference episodes, gamma 0.5: A terminates (costs 1, 1), B terminates (0), C times out (1). Under the
    rate measure a termination leads on to the next episode (B's return continues into C's), as the training
    rollouts bootstrap it; under the episode measure (or warm_start_cost_critic="cut") returns stop there."""
    from sb3_grcpo.envs.toy import ConstrainedBanditEnv
    from sb3_grcpo.grpcpo.phase1 import ReferenceRollouts

    source = tmp_path / "source.zip"
    PPO("MlpPolicy", make_vec_env(ConstrainedBanditEnv, n_envs=1, seed=0), n_steps=32, policy_kwargs=dict(net_arch=[4])).save(
        source
    )
    model = GRPCPO(
        "MlpPolicy", make_vec_env(ConstrainedBanditEnv, n_envs=1, seed=0), source=source, gamma=0.5,
        cost_measure=cost_measure, warm_start_cost_critic=warm_start, n_steps=32, batch_size=32,
    )  # fmt: skip
    rollouts = ReferenceRollouts(
        episode_costs=np.array([2.0, 0.0, 1.0]),
        episode_lengths=np.array([2, 1, 1]),
        episode_rewards=np.zeros(3),
        observations=np.zeros((4, 1), np.float32),
        costs=np.array([1.0, 1.0, 0.0, 1.0]),
        episode_starts=np.array([True, False, True, True]),
        timeouts=np.array([False, False, True]),
        terminal_observations=[None, None, None],
    )
    expected = [1.625, 1.25, 0.5, 1.0] if (cost_measure, warm_start) == ("rate", True) else [1.5, 1.0, 0.0, 1.0]
    np.testing.assert_allclose(model.warm_start_targets(rollouts), expected)
    with pytest.raises(ValueError, match="warm_start_cost_critic must be"):
        GRPCPO("MlpPolicy", make_vec_env(ConstrainedBanditEnv, n_envs=1, seed=0), source=source, warm_start_cost_critic="x")


def test_a_source_that_never_incurs_cost_gets_the_no_cost_limit_and_the_chain_form_recovers(tmp_path):
    """The source acts at -0.45 +- 0.14 on ConstrainedBanditEnv (cost when the action is above 0): no reference
    step costs. The reference, measured per rollout, is then one cost unit per rollout wide around 0 (sigma_ref
    floored there, with a warning that says what the limit means), the unchanged source scores the median
    percentile; the limit at delta_target, the quantile 0, is floored at the no-cost limit (here the Jeffreys bound
    of Phase 1's few steps, above one cost unit per rollout), with a one-time warning; and the chain form, pushed
    into recovery when fine-tuning for reward brings costs, keeps the limit."""
    from sb3_grcpo.envs.toy import ConstrainedBanditEnv

    source = PPO(
        "MlpPolicy", make_vec_env(ConstrainedBanditEnv, n_envs=1, seed=0), n_steps=64,
        policy_kwargs=dict(net_arch=[8], log_std_init=-2.0), seed=0,
    )  # fmt: skip
    with th.no_grad():
        source.policy.action_net.bias.fill_(-0.45)
        source.policy.action_net.weight.zero_()
    source.save(tmp_path / "source.zip")
    model = GRPCPO(
        "MlpPolicy", make_vec_env(ConstrainedBanditEnv, n_envs=1, seed=1), source=tmp_path / "source.zip", n_steps=200,
        batch_size=100, n_reference_episodes=10, risk_linearization="chain", cost_measure="rate", seed=0,
    )  # fmt: skip
    model.set_logger(configure(str(tmp_path / "log"), ["csv"]))
    with pytest.warns(UserWarning) as caught:
        model.learn(200 * 60)
    messages = [str(w.message) for w in caught]
    assert any("no worse than" in m and issubclass(w.category, RuntimeWarning) for m, w in zip(messages, caught, strict=True))
    assert sum("Phase 1 saw (almost) no cost" in m for m in messages) == 1
    resolution = 1.0 / model.n_steps
    reference_steps = int(sum(model.reference_lengths))
    assert jeffreys_no_event_bound(reference_steps) > resolution  # 10 short episodes: fewer steps than a rollout
    assert model.lowest_reference_cost == 0.0
    assert model.cost_limit_floor == pytest.approx(jeffreys_no_event_bound(reference_steps))
    assert model.constraint.cost_limit(model.delta_target) == model.cost_limit_floor
    assert model.sigma_ref == pytest.approx(resolution) and np.abs(model.reference_costs).max() <= resolution / 2
    assert model.risk_network.risk_percentile(0.0) == pytest.approx(0.5, abs=0.05)  # the unchanged source
    updates = pd.read_csv(tmp_path / "log" / "progress.csv").dropna(subset=["train/b"])
    assert updates["train/recovery"].sum() > 0  # costs came, and the flat map sent it into recovery
    last = updates.tail(10)  # the policy keeps the no-cost limit, about two cost units per rollout here
    assert last["train/cost_rate"].mean() <= model.cost_limit_floor and last["train/cost_rate"].max() <= 2 * resolution
    assert np.allclose(last["train/risk_cost_limit"], model.cost_limit_floor, rtol=1e-5)
