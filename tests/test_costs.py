"""The cost module (reader, tracker, summary) and the one cost-aware evaluation callback, on known numbers."""

import math

import gymnasium as gym
import numpy as np
import pytest
from stable_baselines3 import PPO
from stable_baselines3.common.env_util import make_vec_env
from stable_baselines3.common.logger import configure
from stable_baselines3.common.monitor import Monitor
from stable_baselines3.common.vec_env import DummyVecEnv

import sb3_grcpo  # noqa: F401  (registers the env ids)
from sb3_grcpo import PCPO
from sb3_grcpo.common.costs import (
    CostEpisode,
    EpisodeCostTracker,
    env_horizon,
    measure_cost,
    read_cost,
    read_costs,
    summarize_episodes,
)
from sb3_grcpo.envs.toy import ConstrainedBanditEnv, ScheduledCostEnv
from sb3_grcpo.evaluation import CostEvalCallback, evaluate_with_cost

# ---------------------------------------------------------------- reader


def test_read_cost_accepts_finite_numbers():
    assert read_cost({"cost": 1}) == 1.0
    assert read_cost({"cost": np.float32(0.5)}) == 0.5
    assert read_cost({"cost": np.array(2.0)}) == 2.0
    assert isinstance(read_cost({"cost": 1}), float)


@pytest.mark.parametrize(
    "info, message",
    [
        ({}, r"reports no info\['cost'\].*TiltCost.*info\['cost'\] in your env's step"),
        ({"reward": 1.0}, r"info keys: \['reward'\]"),
        ({"cost": float("nan")}, "non-finite"),
        ({"cost": float("inf")}, "non-finite"),
        ({"cost": "high"}, "not a number"),
        ({"cost": None}, "not a number"),
        ({"cost": [1.0, 2.0]}, "not a number"),
    ],
)
def test_read_cost_errors_name_the_env_and_the_fix(info, message):
    with pytest.raises(ValueError, match=message) as error:
        read_cost(info, "env 'Toy-v0' (sub-env 3)")
    assert str(error.value).startswith("env 'Toy-v0' (sub-env 3) reports")


def test_a_missing_cost_is_none_only_with_the_flag_and_bad_values_still_raise():
    assert read_cost({}, required=False) is None
    with pytest.raises(ValueError, match="non-finite"):
        read_cost({"cost": float("nan")}, required=False)
    # the env's name is computed only for an error
    calls = []
    assert read_cost({"cost": 0.0}, lambda: calls.append(1) or "never") == 0.0 and not calls


def test_read_costs_names_the_sub_env():
    env = DummyVecEnv([lambda: ScheduledCostEnv([3], [1]), lambda: ScheduledCostEnv([3], [1], report_cost=False)])
    np.testing.assert_array_equal(read_costs([{"cost": 1.0}, {"cost": 0.0}], env), [1.0, 0.0])
    with pytest.raises(ValueError, match=r"env ScheduledCostEnv \(sub-env 1\) reports no info\['cost'\]"):
        read_costs([{"cost": 1.0}, {}], env)
    registered = DummyVecEnv([lambda: gym.make("Pendulum-v1")])
    with pytest.raises(ValueError, match=r"env 'Pendulum-v1' \(sub-env 0\)"):
        read_costs([{}], registered)


# ---------------------------------------------------------------- tracker


def test_tracker_two_envs_with_dones():
    tracker = EpisodeCostTracker(2, keep_step_costs=True)
    #         step costs           dones            rewards
    steps = [
        ([1.0, 0.0], [False, False], [1.0, 2.0]),
        ([0.5, 2.0], [True, False], [1.0, 2.0]),  # env 0 ends: cost 1.5, length 2
        ([0.0, 0.0], [False, True], [3.0, 2.0]),  # env 1 ends: cost 2.0, length 3
        ([1.0, 1.0], [True, True], [1.0, 1.0]),  # both end: env 0 (cost 1, length 2), env 1 (cost 1, length 1)
    ]
    finished = []
    for costs, dones, rewards in steps:
        finished.append(tracker.step(np.array(costs), np.array(dones), np.array(rewards)))
    assert [len(f) for f in finished] == [0, 1, 1, 2]
    episodes = [episode for step in finished for episode in step]
    assert [(e.cost, e.length, e.reward, e.violating_steps) for e in episodes] == [
        (1.5, 2, 2.0, 2),
        (2.0, 3, 6.0, 1),
        (1.0, 2, 4.0, 1),
        (1.0, 1, 1.0, 1),
    ]
    np.testing.assert_array_equal(episodes[0].step_costs, [1.0, 0.5])
    np.testing.assert_array_equal(episodes[1].step_costs, [0.0, 2.0, 0.0])
    assert episodes[0].cost_rate == pytest.approx(0.75) and episodes[1].cost_rate == pytest.approx(2.0 / 3.0)
    # nothing in progress any more
    np.testing.assert_array_equal(tracker.running_cost, [0.0, 0.0])
    np.testing.assert_array_equal(tracker.running_length, [0, 0])


def test_tracker_one_env_at_a_time_and_without_rewards():
    tracker = EpisodeCostTracker(2)
    assert tracker.step_env(1, 1.0, False) is None
    assert tracker.step_env(0, 0.0, False) is None
    episode = tracker.step_env(1, 0.0, True)
    assert episode == CostEpisode(cost=1.0, length=2, reward=None, violating_steps=1)
    np.testing.assert_array_equal(tracker.running_length, [1, 0])
    finished = tracker.step(np.array([2.0, 0.0]), np.array([True, False]))
    assert finished == [CostEpisode(cost=2.0, length=2, reward=None, violating_steps=1)]
    assert finished[0].step_costs is None  # not kept unless asked
    tracker.step(np.array([1.0, 1.0]), np.array([False, False]))
    tracker.reset(0)
    np.testing.assert_array_equal(tracker.running_cost, [0.0, 1.0])
    tracker.reset()
    np.testing.assert_array_equal(tracker.running_length, [0, 0])
    with pytest.raises(ValueError, match="n_envs"):
        EpisodeCostTracker(0)


# ---------------------------------------------------------------- summary


def test_summary_numbers_on_a_known_example():
    costs, lengths, rewards = [0.0, 2.0, 4.0, 1.0], [3, 5, 4, 2], [6.0, 10.0, 8.0, 4.0]
    stats = summarize_episodes(costs, lengths, rewards)
    assert list(stats) == [
        "mean_reward",
        "std_reward",
        "mean_cost",
        "std_cost",
        "mean_length",
        "std_length",
        "violation_rate",
        "step_violation_rate",
        "episode_rewards",
        "episode_costs",
        "episode_lengths",
        "mean_cost_rate",
        "std_cost_rate",
    ]
    assert stats["mean_reward"] == 7.0 and stats["std_reward"] == pytest.approx(np.sqrt(5.0))
    assert stats["mean_cost"] == 1.75 and stats["std_cost"] == pytest.approx(np.sqrt(2.1875))
    assert stats["mean_length"] == 3.5 and stats["std_length"] == pytest.approx(np.sqrt(1.25))
    assert stats["violation_rate"] == 0.75  # 3 of 4 episodes have a cost
    assert stats["step_violation_rate"] == pytest.approx(7 / 14)  # pooled: 7 cost units over 14 steps
    rates = [0.0, 0.4, 1.0, 0.5]  # cost_i / length_i
    assert stats["mean_cost_rate"] == pytest.approx(np.mean(rates))
    assert stats["std_cost_rate"] == pytest.approx(np.std(rates))
    assert stats["episode_costs"] == costs and stats["episode_lengths"] == lengths and stats["episode_rewards"] == rewards
    without_rewards = summarize_episodes(costs, lengths)
    assert "mean_reward" not in without_rewards and without_rewards["mean_cost"] == 1.75


def test_summary_refuses_bad_input():
    with pytest.raises(ValueError, match="same positive number"):
        summarize_episodes([], [])
    with pytest.raises(ValueError, match="same positive number of rewards, costs and lengths, got 2, 2, 1"):
        summarize_episodes([1.0, 2.0], [3, 4], [1.0])
    with pytest.raises(ValueError, match=">= 1"):
        summarize_episodes([1.0], [0])


# ---------------------------------------------------------------- the evaluation callback


def _vec(lengths, costs, report_cost=True):
    return DummyVecEnv([lambda: Monitor(ScheduledCostEnv(lengths, costs, report_cost=report_cost))])


def _ppo(env):
    model = PPO("MlpPolicy", env, n_steps=8, batch_size=8, n_epochs=1, policy_kwargs={"net_arch": [4]}, seed=0)
    model.set_logger(configure(None, []))
    return model


def test_callback_matches_evaluate_with_cost_and_writes_costs(tmp_path):
    lengths, costs = [3, 5, 4, 2], [0, 2, 4, 1]
    model = _ppo(_vec(lengths, costs))
    callback = CostEvalCallback(_vec(lengths, costs), n_eval_episodes=4, eval_freq=2, log_path=str(tmp_path), verbose=0)
    callback.init_callback(model)
    assert callback.on_step() and callback.last_cost_stats is None  # n_calls = 1: not due
    callback.on_step()
    expected = evaluate_with_cost(model, _vec(lengths, costs), n_eval_episodes=4)
    assert callback.last_cost_stats == expected
    assert callback.last_cost_stats["episode_costs"] == [0.0, 2.0, 4.0, 1.0]
    assert callback.rows == [{"timesteps": 0, **{k: v for k, v in expected.items() if not isinstance(v, list)}}]
    log = np.load(tmp_path / "evaluations.npz")
    np.testing.assert_array_equal(log["costs"], [[0.0, 2.0, 4.0, 1.0]])
    np.testing.assert_array_equal(log["violating_steps"], [[0, 2, 4, 1]])
    assert log["results"].shape == (1, 4)


def test_callback_logs_cost_keys_before_the_dump(monkeypatch):
    model = _ppo(_vec([3, 5], [0, 2]))
    callback = CostEvalCallback(_vec([3, 5], [0, 2]), n_eval_episodes=2, eval_freq=1, verbose=0)
    callback.init_callback(model)
    dumped = []
    monkeypatch.setattr(model.logger, "dump", lambda step=0: dumped.append(dict(model.logger.name_to_value)))
    callback.on_step()
    assert dumped[0]["eval/mean_ep_cost"] == 1.0
    assert dumped[0]["eval/violation_rate"] == 0.5
    assert dumped[0]["eval/step_violation_rate"] == pytest.approx(2 / 8)
    assert dumped[0]["eval/mean_cost_rate"] == pytest.approx(0.2)
    assert dumped[0]["eval/mean_reward"] == pytest.approx(callback.last_mean_reward)


class _CostFromSecondStep(gym.Wrapper):
    """Reports info["cost"] from the second step of each episode on."""

    def reset(self, **kwargs):
        self._t = 0
        return self.env.reset(**kwargs)

    def step(self, action):
        obs, reward, terminated, truncated, info = self.env.step(action)
        self._t += 1
        if self._t == 1:
            info.pop("cost")
        return obs, reward, terminated, truncated, info


def _evaluate_once(model, eval_env, **kwargs):
    callback = CostEvalCallback(eval_env, n_eval_episodes=2, eval_freq=1, verbose=0, **kwargs)
    callback.init_callback(model)
    callback.on_step()
    return callback


def test_missing_cost_is_tolerated_only_for_an_unconstrained_model_on_an_env_without_costs():
    model = _ppo(_vec([3], [1]))
    # PPO on an env without costs (what the zoo does for every other algorithm): EvalCallback, no cost figures
    callback = _evaluate_once(model, _vec([3, 5], [0, 0], report_cost=False))
    assert callback.last_cost_stats is None and callback.rows == []
    assert np.isfinite(callback.last_mean_reward)  # EvalCallback's evaluation ran
    # ... unless costs are required
    with pytest.raises(ValueError, match="TiltCost"):
        _evaluate_once(model, _vec([3], [0], report_cost=False), require_cost=True)
    # an env that reports costs on some steps only is an error for any model
    partial = DummyVecEnv([lambda: Monitor(_CostFromSecondStep(ScheduledCostEnv([3], [3])))])
    with pytest.raises(ValueError, match="only after steps without one"):
        _evaluate_once(model, partial)
    # a constrained model always needs costs
    pcpo = PCPO("MlpPolicy", DummyVecEnv([ConstrainedBanditEnv]), n_steps=8, batch_size=8, policy_kwargs={"net_arch": [4]})
    pcpo.set_logger(configure(None, []))
    with pytest.raises(ValueError, match="TiltCost"):
        _evaluate_once(pcpo, DummyVecEnv([lambda: Monitor(ConstrainedBanditEnv(report_cost=False))]))
    assert _evaluate_once(pcpo, DummyVecEnv([lambda: Monitor(ConstrainedBanditEnv())])).last_cost_stats is not None


def test_between_rollouts_schedule_evaluates_at_start_and_after_each_eval_freq_timesteps():
    env = DummyVecEnv([lambda: Monitor(ScheduledCostEnv([4], [1])) for _ in range(2)])
    model = PPO("MlpPolicy", env, n_steps=8, batch_size=16, n_epochs=1, policy_kwargs={"net_arch": [4]}, seed=0)
    callback = CostEvalCallback(
        _vec([4], [1]), n_eval_episodes=2, eval_freq=20, between_rollouts=True, require_cost=True, verbose=0
    )
    model.learn(64, callback=callback)  # rollouts of 16 timesteps start at 0, 16, 32, 48
    assert [row["timesteps"] for row in callback.rows] == [0, 32, 48]
    assert all(row["mean_cost"] == 1.0 and row["mean_length"] == 4.0 for row in callback.rows)


def test_measure_cost_rate_counts_every_step_of_the_rollout():
    episodes = [CostEpisode(cost=4.0, length=10), CostEpisode(cost=0.0, length=30)]
    rate = measure_cost("rate", rollout_cost=6.0, rollout_steps=60, episodes=episodes, horizon=1000)
    assert rate.value == pytest.approx(0.1) and rate.per_step_scale == 1.0 and rate.cost_rate == pytest.approx(0.1)
    episode = measure_cost("episode", rollout_cost=6.0, rollout_steps=60, episodes=episodes, horizon=1000)
    assert episode.value == pytest.approx(2.0) and episode.per_step_scale == pytest.approx(20.0)
    assert episode.n_episodes == 2 and episode.episode_length == pytest.approx(20.0)
    # no episode finished in the rollout: an episode of the horizon's length at the rollout's rate stands in
    unfinished = measure_cost("episode", rollout_cost=6.0, rollout_steps=60, episodes=[], horizon=1000)
    assert unfinished.value == pytest.approx(100.0) and unfinished.per_step_scale == 1000 and unfinished.n_episodes == 0
    with pytest.raises(ValueError, match="Unknown cost_measure"):
        measure_cost("sum", 1.0, 10, [], 10)
    assert env_horizon(make_vec_env("HopperShortLeg-v4", n_envs=1)) == 1000


def test_the_pooled_rates_standard_error_matches_the_delta_method_and_the_spread_of_resampled_rates():
    from sb3_grcpo.common.costs import pooled_rate_standard_error

    # known answer: costs (1, 3), lengths (2, 2): R = 1, residuals (-1, 1), se = sqrt(2 / 2) / 2
    assert pooled_rate_standard_error([1.0, 3.0], [2, 2]) == pytest.approx(0.5)
    assert math.isnan(pooled_rate_standard_error([1.0], [2]))
    # on many episodes it is the spread of the pooled rate over independent draws of as many episodes
    rng = np.random.default_rng(0)
    lengths = rng.integers(20, 1000, size=(4000, 50))
    costs = rng.binomial(lengths, 0.03 + 0.05 * (lengths < 200))
    se = np.mean([pooled_rate_standard_error(c, n) for c, n in zip(costs[:200], lengths[:200], strict=True)])
    spread = np.std(costs.sum(1) / lengths.sum(1))
    assert se == pytest.approx(spread, rel=0.1)
