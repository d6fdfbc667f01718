"""Phase 1 (ReferenceCostCallback) on a toy env whose episode costs and lengths are known."""

import gymnasium as gym
import numpy as np
import pytest
from gymnasium import spaces
from gymnasium.wrappers import TimeLimit
from stable_baselines3 import PPO
from stable_baselines3.common.env_util import make_vec_env
from stable_baselines3.common.monitor import Monitor
from stable_baselines3.common.vec_env import DummyVecEnv, VecEnv, VecFrameStack, VecNormalize

from sb3_grcpo.envs.toy import FallOrRunEnv, ScheduledCostEnv
from sb3_grcpo.grpcpo import phase1 as phase1_module
from sb3_grcpo.grpcpo.phase1 import (
    Phase1Result,
    ReferenceCostCallback,
    ReferenceLearner,
    ReferenceRollouts,
    collect_reference_episodes,
    frozen_vec_normalize,
    reference_env_copy,
    run_reference_phase,
)

TIME_LIMIT = 8
# Episode k costs COSTS[k] (1.0 on each of its first COSTS[k] steps) and lasts LENGTHS[k] steps
# (terminated), or runs into the time limit where the length is None.
COSTS = (3, 0, 5, 2, 7, 1, 4, 6)
LENGTHS = (5, None, 6, 4, None, 3, 7, None)


def _expected(episode: int) -> tuple[int, int, bool]:
    """(cost, length, time-out) of scheduled episode ``episode``."""
    index = episode % len(COSTS)
    length = LENGTHS[index]
    return COSTS[index], TIME_LIMIT if length is None else length, length is None


def _make_env(n_envs: int = 1, **kwargs) -> DummyVecEnv:
    def make(offset: int) -> TimeLimit:
        return TimeLimit(ScheduledCostEnv(LENGTHS, COSTS, offset=offset, max_action=1.0, **kwargs), TIME_LIMIT)

    return DummyVecEnv([lambda i=i: make(3 * i) for i in range(n_envs)])


def _ppo(env, n_steps: int = 16) -> PPO:
    return PPO(
        "MlpPolicy", env, n_steps=n_steps, batch_size=16, n_epochs=1, policy_kwargs={"net_arch": [8]}, seed=0, device="cpu"
    )


def _start_phase1(model: PPO, callback: ReferenceCostCallback) -> None:
    """What ``learn`` does before the first rollout: set up (reset the env, logger), then on_training_start."""
    _, callback_list = model._setup_learn(total_timesteps=model.n_steps * model.n_envs, callback=callback)
    callback_list.on_training_start(locals(), globals())


def test_collects_exactly_the_known_episodes():
    env = _make_env()
    model = _ppo(env)
    callback = ReferenceCostCallback(5, leg_scale=1.0)
    _start_phase1(model, callback)
    rollouts = callback.result.rollouts
    expected = [_expected(k) for k in range(5)]
    np.testing.assert_array_equal(rollouts.episode_costs, [cost for cost, _, _ in expected])
    np.testing.assert_array_equal(rollouts.episode_lengths, [length for _, length, _ in expected])
    np.testing.assert_array_equal(rollouts.timeouts, [timeout for _, _, timeout in expected])
    assert rollouts.n_episodes == 5 and rollouts.n_steps == sum(length for _, length, _ in expected)
    # Per-step arrays are episode-contiguous and consistent with the episode sums.
    assert rollouts.observations.shape == (rollouts.n_steps, 2)
    for episode, part in enumerate(rollouts.episode_slices()):
        assert rollouts.costs[part].sum() == rollouts.episode_costs[episode]
        assert rollouts.episode_starts[part.start] and not rollouts.episode_starts[part.start + 1 : part.stop].any()
        np.testing.assert_allclose(rollouts.observations[part, 0], np.arange(part.stop - part.start) / 10.0, rtol=1e-6)
    for timeout, terminal in zip(rollouts.timeouts, rollouts.terminal_observations, strict=True):
        assert terminal is not None and terminal.shape == (2,)
        if timeout:
            assert terminal[0] == pytest.approx(TIME_LIMIT / 10.0)
    # Rewards are the sum of the (clipped) actions: within [-length, length].
    assert np.all(np.abs(rollouts.episode_rewards) <= rollouts.episode_lengths)


def test_phase1_leaves_the_model_as_sb3_expects_and_runs_once():
    env = _make_env(n_envs=2)
    model = _ppo(env)
    callback = ReferenceCostCallback(6, leg_scale=1.0, cost_measure="episode", reference_estimator="episode")  # the paper's
    _start_phase1(model, callback)
    result = callback.result
    assert isinstance(result, Phase1Result)
    assert model.num_timesteps == 0
    # Fresh episodes everywhere: t = 0 in every observation, episode starts all True.
    np.testing.assert_array_equal(model._last_obs[:, 0], [0.0, 0.0])
    # ... and not the stale observation of before Phase 1: its episode counter has moved on.
    expected_counter = (np.array([0, 3]) + np.array(env.get_attr("episodes_started"))) / 10.0
    np.testing.assert_allclose(model._last_obs[:, 1], expected_counter, rtol=1e-6)
    # (A sub-env done with its share keeps stepping, unrecorded, until the other one is done too.)
    assert all(started >= 3 for started in env.get_attr("episodes_started"))
    np.testing.assert_array_equal(model._last_episode_starts, [True, True])
    assert env.get_attr("_t") == [0, 0]
    # Each sub-env ran its share (3 + 3) of the schedule; costs as scheduled (offsets 0 and 3).
    expected_costs = sorted([_expected(k)[0] for k in range(3)] + [_expected(3 + k)[0] for k in range(3)])
    assert sorted(result.rollouts.episode_costs.tolist()) == expected_costs
    # A second start does nothing: no env step, the same result.
    started = env.get_attr("episodes_started")
    callback.on_training_start(locals(), globals())
    assert callback.result is result and env.get_attr("episodes_started") == started
    # Logged inside learn's set-up.
    logged = model.logger.name_to_value
    assert logged["phase1/mu_ref"] == pytest.approx(np.mean(expected_costs))
    assert logged["phase1/sigma_ref"] == pytest.approx(np.std(expected_costs))
    assert logged["phase1/median"] == pytest.approx(np.median(expected_costs))
    assert logged["phase1/n_episodes"] == 6 and logged["phase1/fit_max_error"] <= 0.05
    assert logged["phase1/fit_iterations"] == result.fit.iterations
    for name in ("delta_min", "delta_target", "delta_max"):
        assert logged[f"phase1/cost_limit_{name}"] == pytest.approx(result.cost_limits[name])
    assert result.cost_limits["delta_min"] < result.cost_limits["delta_target"] < result.cost_limits["delta_max"]
    assert result.deltas == {"delta_min": 0.1, "delta_target": 0.5, "delta_max": 0.9}


def test_plain_ppo_learn_with_the_callback(monkeypatch):
    runs = []
    original = phase1_module.run_reference_phase
    monkeypatch.setattr(
        phase1_module, "run_reference_phase", lambda *args, **kwargs: runs.append(1) or original(*args, **kwargs)
    )
    env = _make_env()
    model = _ppo(env, n_steps=32)
    callback = ReferenceCostCallback(5)
    with pytest.warns(UserWarning, match="leg_scale"):
        model.learn(64, callback=callback)
    # Phase 1's ~30 steps are not counted: exactly two rollouts of 32.
    assert model.num_timesteps == 64
    np.testing.assert_array_equal(callback.result.rollouts.episode_costs, [_expected(k)[0] for k in range(5)])
    assert callback.result.leg_scale == 1.0
    # Learning again with the same callback does not redo Phase 1.
    result = callback.result
    model.learn(32, callback=callback, reset_num_timesteps=False)
    assert callback.result is result and model.num_timesteps == 96
    assert len(runs) == 1


def test_vec_normalize_statistics_are_untouched():
    env = VecNormalize(_make_env(n_envs=2), norm_obs=True, norm_reward=True, gamma=0.99)
    # Give the statistics some history first.
    env.reset()
    for _ in range(20):
        env.step(np.zeros((2, 1), dtype=np.float32))
    model = _ppo(env)
    callback = ReferenceCostCallback(4, leg_scale=1.0)
    _, callback_list = model._setup_learn(total_timesteps=16, callback=callback)
    mean, var, count = env.obs_rms.mean.copy(), env.obs_rms.var.copy(), env.obs_rms.count
    ret_mean, ret_var, ret_count = env.ret_rms.mean, env.ret_rms.var, env.ret_rms.count
    callback_list.on_training_start(locals(), globals())
    np.testing.assert_array_equal(env.obs_rms.mean, mean)
    np.testing.assert_array_equal(env.obs_rms.var, var)
    assert env.obs_rms.count == count
    assert (env.ret_rms.mean, env.ret_rms.var, env.ret_rms.count) == (ret_mean, ret_var, ret_count)
    assert env.training  # restored
    # The recorded observations are the normalised ones the policy saw; rewards are the raw ones.
    rollouts = callback.result.rollouts
    starts = rollouts.observations[rollouts.episode_starts]
    np.testing.assert_allclose(starts[:, 0], env.normalize_obs(np.zeros((len(starts), 2), dtype=np.float32))[:, 0], rtol=1e-5)
    assert np.all(np.abs(rollouts.episode_rewards) <= rollouts.episode_lengths)
    np.testing.assert_allclose(model._last_original_obs[:, 0], [0.0, 0.0])
    # Frozen while inside the context only.
    with frozen_vec_normalize(env) as vec_normalize:
        assert vec_normalize is env and not env.training
    assert env.training


def test_missing_cost_raises_naming_tiltcost():
    env = _make_env(report_cost=False)
    with pytest.raises(ValueError, match="TiltCost") as error:
        collect_reference_episodes(_ppo(env).policy, env, 2)
    assert "ScheduledCostEnv" in str(error.value)


def test_nan_cost_raises():
    env = _make_env(cost_value=float("nan"))
    with pytest.raises(ValueError, match="non-finite"):
        collect_reference_episodes(_ppo(env).policy, env, 2)


def test_bad_arguments_raise():
    with pytest.raises(ValueError, match=">= 2"):
        ReferenceCostCallback(1)
    env = _make_env()
    policy = _ppo(env).policy
    with pytest.raises(TypeError, match="VecEnv"):
        collect_reference_episodes(policy, TimeLimit(ScheduledCostEnv(LENGTHS, COSTS), TIME_LIMIT), 2)
    with pytest.raises(RuntimeError, match="max_steps"):
        collect_reference_episodes(policy, env, 5, max_steps=10)


def test_leg_scale_comes_from_the_env_and_deltas_from_the_callback(tmp_path):
    env = _make_env(leg_scale=1.2)
    model = _ppo(env)
    deltas = {"delta_min": 0.0, "delta_target": 0.4, "delta_max": 0.8}
    callback = ReferenceCostCallback(4, plot_path=tmp_path / "risk.png", deltas=deltas)
    # delta_min = 0 lies outside h_psi's range: its limit is the bracket end, far below every reference cost.
    with pytest.warns(UserWarning, match="below the smallest reference cost"), pytest.warns(RuntimeWarning, match="outside"):
        _start_phase1(model, callback)
    result = callback.result
    assert result.leg_scale == 1.2 and float(result.network.leg_scale) == pytest.approx(1.2)
    assert result.deltas == {"delta_min": 0.0, "delta_target": 0.4, "delta_max": 0.8}
    assert result.cost_limits["delta_min"] < result.rollouts.episode_costs.min()
    assert (tmp_path / "risk.png").stat().st_size > 0


def test_install_reference_is_called_and_phase1_done_skips():
    class ModelWithReference(PPO, ReferenceLearner):
        phase1_done = False

        def install_reference(self, result):
            self.installed.append(result)
            self.obs_at_install = self._last_obs
            self.phase1_done = True

    env = _make_env()
    model = ModelWithReference(
        "MlpPolicy", env, n_steps=16, batch_size=16, n_epochs=1, policy_kwargs={"net_arch": [8]}, seed=0
    )
    model.installed = []
    callback = ReferenceCostCallback(3, leg_scale=0.8)
    _start_phase1(model, callback)
    assert model.installed == [callback.result]
    # A ReferenceLearner restarts its own rollouts: the callback leaves its state alone.
    assert model._last_obs is model.obs_at_install
    # A fresh callback on a model that already has its reference does nothing.
    again = ReferenceCostCallback(3, leg_scale=0.8)
    started = env.get_attr("episodes_started")
    _start_phase1(model, again)
    assert again.result is None and env.get_attr("episodes_started") == started


def test_a_duck_typed_install_reference_is_not_called():
    class LooksLikeALearner(PPO):
        def install_reference(self, result):
            raise AssertionError("only a ReferenceLearner is handed Phase 1's result")

    env = _make_env()
    model = LooksLikeALearner("MlpPolicy", env, n_steps=16, batch_size=16, policy_kwargs={"net_arch": [4]}, seed=1)
    callback = ReferenceCostCallback(3, leg_scale=1.0)
    _start_phase1(model, callback)
    assert callback.result is not None
    np.testing.assert_array_equal(model._last_obs[:, 0], [0.0])  # restarted by restart_rollouts


def test_reference_policy_other_than_the_model():
    env = _make_env()
    reference = _ppo(env)
    model = PPO("MlpPolicy", env, n_steps=16, batch_size=16, policy_kwargs={"net_arch": [4]}, seed=1)
    callback = ReferenceCostCallback(3, reference_policy=reference, leg_scale=1.0, deterministic=True)
    _start_phase1(model, callback)
    assert callback.result.rollouts.deterministic
    # The costs are the schedule's whatever the policy (they do not depend on the actions).
    np.testing.assert_array_equal(callback.result.rollouts.episode_costs, [_expected(k)[0] for k in range(3)])
    wrong = DummyVecEnv([lambda: TimeLimit(_OneDimensional(), TIME_LIMIT)])
    model_wrong = PPO("MlpPolicy", wrong, n_steps=16, batch_size=16, policy_kwargs={"net_arch": [4]}, seed=1)
    with pytest.raises(ValueError, match="observation space"):
        _start_phase1(model_wrong, ReferenceCostCallback(3, reference_policy=reference, leg_scale=1.0))


class _OneDimensional(ScheduledCostEnv):
    def __init__(self):
        super().__init__(LENGTHS, COSTS)
        self.observation_space = spaces.Box(-10.0, 10.0, shape=(3,), dtype=np.float32)

    def _obs(self) -> np.ndarray:
        return np.zeros(3, dtype=np.float32)


def test_discounted_cost_returns():
    rollouts = ReferenceRollouts(
        episode_costs=np.array([2.0, 1.0]),
        episode_lengths=np.array([3, 2]),
        episode_rewards=np.zeros(2),
        observations=np.zeros((5, 1)),
        costs=np.array([1.0, 0.0, 1.0, 0.0, 1.0]),
        episode_starts=np.array([True, False, False, True, False]),
        timeouts=np.array([False, True]),
        terminal_observations=[None, np.zeros(1)],
    )
    gamma = 0.5
    np.testing.assert_allclose(rollouts.discounted_cost_returns(gamma), [1.25, 0.5, 1.0, 0.5, 1.0])
    # Bootstrapping only the timed-out episode's tail.
    np.testing.assert_allclose(
        rollouts.discounted_cost_returns(gamma, terminal_values=[10.0, 4.0]), [1.25, 0.5, 1.0, 1.5, 3.0]
    )
    with pytest.raises(ValueError, match="gamma"):
        rollouts.discounted_cost_returns(1.5)


def test_run_reference_phase_standalone():
    env = _make_env()
    result = run_reference_phase(
        _ppo(env).policy, env, n_reference_episodes=6, leg_scale=0.8, fit_kwargs={"max_error": 0.04}, cost_measure="episode"
    )
    costs = [_expected(k)[0] for k in range(6)]
    np.testing.assert_array_equal(result.rollouts.episode_costs, costs)
    assert result.fit.converged and result.fit.max_error <= 0.04
    assert result.fit.mu_ref == pytest.approx(np.mean(costs))
    np.testing.assert_allclose(result.network.risk_percentiles(costs), result.fit.labels, atol=0.04 + 1e-6)
    assert not any(parameter.requires_grad for parameter in result.network.parameters())
    with pytest.raises(ValueError, match=">= 2"):
        run_reference_phase(_ppo(env).policy, env, n_reference_episodes=1)


def test_the_jeffreys_bound_after_no_event_is_the_beta_quantile_and_shrinks_with_the_trials():
    from scipy.stats import beta

    from sb3_grcpo.grpcpo.phase1 import jeffreys_no_event_bound

    bounds = [jeffreys_no_event_bound(n) for n in (1, 30, 2048, 30_000)]
    for n, bound in zip((1, 30, 2048, 30_000), bounds, strict=True):
        assert bound == pytest.approx(beta.ppf(0.95, 0.5, n + 0.5), rel=1e-6)
    assert bounds == sorted(bounds, reverse=True) and bounds[-1] > 0
    assert jeffreys_no_event_bound(100, confidence=0.5) == pytest.approx(beta.ppf(0.5, 0.5, 100.5), rel=1e-6)
    with pytest.raises(ValueError, match="n_trials >= 1"):
        jeffreys_no_event_bound(0)


def test_the_no_cost_limit_is_one_cost_unit_per_rollout_unless_phase_1_is_too_short_to_say_so():
    from sb3_grcpo.grpcpo.phase1 import jeffreys_no_event_bound, no_cost_limit, rollout_resolution

    # 30 episodes of 1,000 steps: the Jeffreys bound (6.4e-5 per step) is below one tilted step per 2,048
    assert rollout_resolution("rate", 2048, 1, 1000.0) == 1 / 2048
    assert no_cost_limit(30_000, "rate", 2048, 1, 1000.0) == 1 / 2048
    assert no_cost_limit(30_000, "rate", 512, 4, 1000.0) == 1 / 2048
    # a rollout finishes two 1,000-step episodes: one cost unit over them is 0.5 per episode
    assert rollout_resolution("episode", 2048, 1, 1000.0) == 0.5
    assert no_cost_limit(30_000, "episode", 2048, 1, 1000.0) == 0.5
    # Phase 1 shorter than a rollout: it cannot tell a rate below its Jeffreys bound from zero
    assert no_cost_limit(1000, "rate", 2048, 1, 100.0) == pytest.approx(jeffreys_no_event_bound(1000))
    assert no_cost_limit(1000, "episode", 2048, 1, 100.0) == pytest.approx(100 * jeffreys_no_event_bound(1000))


# ---------------------------------------------------------------- side by side on a copy of the target env
#: FallOrRunEnv under an id, so gym.make can make it again (a copy of the target env needs a spec)
FALL_OR_RUN = "Phase1TestFallOrRun-v0"
FALL, RUN, FALL_SHARE = 5, 60, 2 / 3
if FALL_OR_RUN not in gym.registry:
    gym.register(
        FALL_OR_RUN, entry_point=FallOrRunEnv,
        kwargs=dict(fall_share=FALL_SHARE, fall_length=FALL, fall_cost=2, run_length=RUN, run_cost=6),
    )  # fmt: skip


class _UnrecordedWrapper(gym.Wrapper):
    """A wrapper that does not record its arguments: gym.make cannot apply it again."""


def _fall_or_run(n_envs: int = 1, seed: int = 0, **kwargs) -> VecEnv:
    return make_vec_env(FALL_OR_RUN, n_envs=n_envs, seed=seed, **kwargs)


def _mean_and_error(values: np.ndarray) -> tuple[float, float]:
    return float(np.mean(values)), float(np.std(values, ddof=1) / np.sqrt(len(values)))


def test_side_by_side_reference_episodes_do_not_favour_short_ones():
    """Known answer: two thirds of FallOrRunEnv's episodes fall after 5 steps, one third runs 60 (mean length 23.3).
    The first 150 episodes to finish on 10 envs side by side would be nearly all falls (a fall ends 12 times as
    fast); the first 150 to start, each run to its end, are the episodes of one env. The training env is not
    stepped, and the callback says the episodes ran on a copy."""
    env = _fall_or_run()
    model = _ppo(env)
    rollouts = collect_reference_episodes(model.policy, env, 150, side_by_side=10, seed=0)
    assert rollouts.on_copy and rollouts.n_envs == 10 and rollouts.n_episodes == 150
    assert set(rollouts.episode_lengths) == {FALL, RUN}
    np.testing.assert_array_equal(rollouts.episode_costs, np.where(rollouts.episode_lengths == FALL, 2, 6))
    expected = FALL_SHARE * FALL + (1 - FALL_SHARE) * RUN
    error = (RUN - FALL) * np.sqrt(FALL_SHARE * (1 - FALL_SHARE) / 150)
    assert abs(rollouts.episode_lengths.mean() - expected) <= 3 * error
    assert env.envs[0].get_episode_lengths() == []  # the training env's Monitor saw no reference episode
    for episode, part in enumerate(rollouts.episode_slices()):  # the per-step arrays, episode by episode
        assert rollouts.costs[part].sum() == rollouts.episode_costs[episode]
        assert rollouts.episode_starts[part.start] and not rollouts.episode_starts[part.start + 1 : part.stop].any()
        np.testing.assert_allclose(rollouts.observations[part.start + 1 : part.stop, 0], np.arange(1, len(
            rollouts.costs[part])) / rollouts.episode_lengths[episode], rtol=1e-6)  # fmt: skip
        assert rollouts.terminal_observations[episode][0] == pytest.approx(1.0)
    assert not rollouts.timeouts.any()
    callback = ReferenceCostCallback(6, leg_scale=1.0, n_reference_envs=4)
    _start_phase1(model, callback)
    assert callback.result.rollouts.on_copy and callback.result.rollouts.n_envs == 4
    assert model.logger.name_to_value["phase1/on_copy"] == 1.0 and model.logger.name_to_value["phase1/n_envs"] == 4


def test_side_by_side_reference_statistics_agree_with_the_one_env_form():
    """A seeded case on a MuJoCo body: 100 reference episodes of one PPO policy on HopperShortLeg-v4 with VecNormalize
    statistics, side by side on a copy with 10 envs and one after another on the training env. Their mean episode
    cost, length and cost rate agree within 3 standard errors of the difference (measured here: 0.1, 0.6 and 0.1)."""
    import sb3_grcpo  # noqa: F401  (the ids)

    env = VecNormalize(make_vec_env("HopperShortLeg-v4", n_envs=1, seed=0))
    policy = PPO("MlpPolicy", env, n_steps=256, batch_size=64, n_epochs=1, seed=0).learn(256).policy
    statistics = env.obs_rms.mean.copy(), env.obs_rms.var.copy(), env.obs_rms.count
    side_by_side = collect_reference_episodes(policy, env, 100, side_by_side=10, seed=0)
    one_env = collect_reference_episodes(policy, env, 100)
    assert side_by_side.on_copy and not one_env.on_copy and one_env.n_envs == 1
    np.testing.assert_array_equal(env.obs_rms.mean, statistics[0])  # frozen
    np.testing.assert_array_equal(env.obs_rms.var, statistics[1])
    assert env.obs_rms.count == statistics[2]
    for name in ("episode_costs", "episode_lengths", "episode_cost_rates"):
        (mean, error), (mean_one, error_one) = (_mean_and_error(getattr(r, name)) for r in (side_by_side, one_env))
        assert abs(mean - mean_one) <= 3.0 * np.hypot(error, error_one), name


def test_the_copy_is_the_same_body_with_the_frozen_statistics():
    wrapped = _fall_or_run(n_envs=2, wrapper_class=TimeLimit, wrapper_kwargs=dict(max_episode_steps=1000))
    env = VecNormalize(wrapped, clip_obs=4.0, gamma=0.9)
    env.reset()
    for _ in range(30):  # statistics with some history
        env.step(np.zeros((2, 1), dtype=np.float32))
    copy = reference_env_copy(env, 3, seed=0)
    spec = phase1_module._rebuildable_spec(env)
    made = None if spec is None else gym.make(spec)
    why = (
        f"no copy: spec {spec}; wrappers of the env {phase1_module._wrapper_chain(env.venv.envs[0])}, of a remake "
        f"{None if made is None else phase1_module._wrapper_chain(made)}"
    )
    assert isinstance(copy, VecNormalize), why
    assert copy.num_envs == 3 and not copy.training
    assert copy.obs_rms is not env.obs_rms
    np.testing.assert_array_equal(copy.obs_rms.mean, env.obs_rms.mean)
    np.testing.assert_array_equal(copy.obs_rms.var, env.obs_rms.var)
    assert (copy.clip_obs, copy.gamma, copy.epsilon, copy.norm_reward) == (4.0, 0.9, env.epsilon, env.norm_reward)
    assert phase1_module._same_wrappers(copy.venv.envs[0], env.venv.envs[0])
    assert isinstance(copy.venv.envs[0], Monitor)
    copy.close()
    rollouts = collect_reference_episodes(_ppo(env).policy, env, 12, side_by_side=4, seed=0)
    starts = rollouts.observations[rollouts.episode_starts]  # FallOrRunEnv starts at 0, as the policy saw it
    np.testing.assert_allclose(starts, env.normalize_obs(np.zeros((12, 1), dtype=np.float32)), rtol=1e-6)
    # reproducible: the same seed gives the same episodes
    again = collect_reference_episodes(_ppo(env).policy, env, 12, side_by_side=4, seed=0, deterministic=True)
    same = collect_reference_episodes(_ppo(env).policy, env, 12, side_by_side=2, seed=0, deterministic=True)
    np.testing.assert_array_equal(again.episode_lengths, same.episode_lengths)  # whatever the envs
    np.testing.assert_array_equal(again.costs, same.costs)
    with pytest.raises(RuntimeError, match="max_steps"):
        collect_reference_episodes(_ppo(env).policy, env, 12, side_by_side=4, seed=0, max_steps=3)


def test_phase1_runs_on_the_env_itself_where_no_copy_can_be_made():
    """The one-env form stays where the target env cannot be made again: an env built from a class or an instance,
    a wrapper that does not record its arguments, a VecEnvWrapper other than VecNormalize; and with None."""
    from sb3_grcpo.envs.toy import ConstrainedBanditEnv

    assert reference_env_copy(make_vec_env(ConstrainedBanditEnv, n_envs=1), 4, seed=0) is None
    assert reference_env_copy(_make_env(), 4, seed=0) is None
    assert reference_env_copy(DummyVecEnv([lambda: _UnrecordedWrapper(gym.make(FALL_OR_RUN))]), 4, seed=0) is None
    assert reference_env_copy(VecFrameStack(_fall_or_run(), 2), 4, seed=0) is None
    assert reference_env_copy(VecNormalize(VecNormalize(_fall_or_run())), 4, seed=0) is None
    made = reference_env_copy(DummyVecEnv([lambda: gym.make(FALL_OR_RUN)]), 4, seed=0)  # gym.make in a lambda
    assert made is not None and made.num_envs == 4
    env = _make_env()
    rollouts = collect_reference_episodes(_ppo(env).policy, env, 5, side_by_side=10, seed=0)
    assert not rollouts.on_copy and rollouts.n_envs == 1
    np.testing.assert_array_equal(rollouts.episode_costs, [_expected(k)[0] for k in range(5)])
    on_env = collect_reference_episodes(_ppo(_fall_or_run()).policy, _fall_or_run(), 3, side_by_side=None)
    assert not on_env.on_copy
    with pytest.raises(ValueError, match="n_reference_envs"):
        ReferenceCostCallback(5, n_reference_envs=0)


def test_a_copy_is_made_when_the_zoo_patches_gymnasiums_time_limit():
    """RL Zoo's import patches the TimeLimit that ``gym.make`` applies (``PatchedTimeLimit``, a subclass): a target env
    made before the patch still gets its copy."""
    from gymnasium.wrappers import TimeLimit

    wrapped = _fall_or_run(n_envs=2, wrapper_class=TimeLimit, wrapper_kwargs=dict(max_episode_steps=1000))
    import rl_zoo3.gym_patches  # noqa: F401  (the zoo's import patches gymnasium's TimeLimit)

    copy = reference_env_copy(wrapped, 3, seed=0)
    assert copy is not None and copy.num_envs == 3
    copy.close()
