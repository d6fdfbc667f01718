"""evaluate_with_cost: exact numbers on a toy env whose costs and lengths are known."""

from __future__ import annotations

import gymnasium as gym
import numpy as np
import pytest
from stable_baselines3.common.monitor import Monitor
from stable_baselines3.common.vec_env import DummyVecEnv, VecNormalize

import sb3_grcpo  # noqa: F401  (registers the ids)
from sb3_grcpo.envs.__main__ import ConstantActionPolicy
from sb3_grcpo.envs.toy import ScheduledCostEnv
from sb3_grcpo.evaluation import evaluate_with_cost

REWARD_PER_STEP = 2.0  # the toy's reward is the action, and the model always acts 2.0


class ConstantModel:
    """Anything with ``predict`` will do."""

    def __init__(self, action=REWARD_PER_STEP):
        self.action = action
        self.deterministic_flags = []

    def predict(self, observation, state=None, episode_start=None, deterministic=True):
        self.deterministic_flags.append(deterministic)
        return np.full((len(observation), 1), self.action, np.float32), state


LENGTHS, VIOLATIONS = [3, 5, 4, 2], [0, 2, 4, 1]


def _check_single_env_stats(stats):
    assert stats["episode_lengths"] == LENGTHS
    assert stats["episode_costs"] == [0.0, 2.0, 4.0, 1.0]
    assert stats["episode_rewards"] == [6.0, 10.0, 8.0, 4.0]
    assert stats["mean_reward"] == pytest.approx(7.0)
    assert stats["std_reward"] == pytest.approx(np.std([6, 10, 8, 4]))
    assert stats["mean_cost"] == pytest.approx(1.75)
    assert stats["std_cost"] == pytest.approx(np.std([0, 2, 4, 1]))
    assert stats["mean_length"] == pytest.approx(3.5)
    assert stats["std_length"] == pytest.approx(np.std(LENGTHS))
    assert stats["violation_rate"] == pytest.approx(0.75)  # 3 of 4 episodes have a violation
    assert stats["step_violation_rate"] == pytest.approx(7 / 14)  # 7 violating steps of 14


@pytest.mark.parametrize("monitor", [False, True])
def test_exact_numbers_on_a_gym_env(monitor, recwarn):
    env = ScheduledCostEnv(LENGTHS, VIOLATIONS)
    model = ConstantModel()
    stats = evaluate_with_cost(model, Monitor(env) if monitor else env, n_eval_episodes=4)
    _check_single_env_stats(stats)
    assert set(model.deterministic_flags) == {True}
    assert not [w for w in recwarn if "Monitor" in str(w.message)]
    evaluate_with_cost(model, env, n_eval_episodes=1, deterministic=False)
    assert model.deterministic_flags[-1] is False


def test_costs_stay_with_their_episode_across_vec_envs():
    vec_env = DummyVecEnv(
        [lambda: Monitor(ScheduledCostEnv([3, 5], [0, 2])), lambda: Monitor(ScheduledCostEnv([4, 2], [4, 1]))]
    )
    stats = evaluate_with_cost(ConstantModel(), vec_env, n_eval_episodes=4)
    episodes = sorted(zip(stats["episode_rewards"], stats["episode_costs"], stats["episode_lengths"], strict=True))
    # (reward, cost, length) of each episode: the episodes end interleaved across the two envs
    assert episodes == [(4.0, 1.0, 2), (6.0, 0.0, 3), (8.0, 4.0, 4), (10.0, 2.0, 5)]
    assert stats["step_violation_rate"] == pytest.approx(7 / 14)


@pytest.mark.parametrize("monitor", [False, True])
@pytest.mark.parametrize("training", [True, False])
def test_vec_normalize_reports_raw_rewards_and_keeps_its_statistics(monitor, training):
    def make():
        env = ScheduledCostEnv(LENGTHS, VIOLATIONS)
        return Monitor(env) if monitor else env

    vec_env = VecNormalize(DummyVecEnv([make]), norm_obs=True, norm_reward=True, gamma=0.9)
    vec_env.reset()
    for _ in range(7):  # gather some statistics
        vec_env.step(np.full((1, 1), 5.0, np.float32))
    assert vec_env.normalize_reward(np.array([REWARD_PER_STEP]))[0] != pytest.approx(REWARD_PER_STEP)
    vec_env.training = training
    count, ret_var = vec_env.obs_rms.count, vec_env.ret_rms.var.copy()
    vec_env.venv.envs[0].unwrapped.episodes_started = 0  # the next episode starts the schedule again

    stats = evaluate_with_cost(ConstantModel(), vec_env, n_eval_episodes=4)
    _check_single_env_stats(stats)
    assert vec_env.training is training
    assert vec_env.obs_rms.count == count  # evaluated with training=False
    np.testing.assert_array_equal(vec_env.ret_rms.var, ret_var)


def test_matches_a_manual_rollout_of_a_registered_id():
    vec_env = DummyVecEnv([lambda: gym.make("HopperTilt-v4")])
    vec_env.seed(0)
    stats = evaluate_with_cost(ConstantActionPolicy(np.zeros(3)), vec_env, n_eval_episodes=2)

    env = gym.make("HopperTilt-v4")
    expected = []
    for seed in (0, None):
        env.reset(seed=seed)
        total_reward, length = 0.0, 0
        while True:
            _, reward, terminated, truncated, info = env.step(np.zeros(3))
            total_reward, length = total_reward + reward, length + 1
            if terminated or truncated:
                expected.append((total_reward, info["episode_cost"], length))
                break
    measured = list(zip(stats["episode_rewards"], stats["episode_costs"], stats["episode_lengths"], strict=True))
    np.testing.assert_allclose(measured, expected, rtol=1e-8)  # Monitor rounds returns to 6 decimals
    assert stats["mean_cost"] > 0  # a zero-action Hopper falls over: the cost is exercised
    assert stats["step_violation_rate"] == pytest.approx(sum(e[1] for e in expected) / sum(e[2] for e in expected))


def test_missing_or_bad_cost_and_bad_arguments():
    with pytest.raises(ValueError, match="info\\['cost'\\].*TiltCost"):
        evaluate_with_cost(ConstantModel(), ScheduledCostEnv([3], [1], report_cost=False), n_eval_episodes=1)
    with pytest.raises(ValueError, match="finite"):
        evaluate_with_cost(ConstantModel(), ScheduledCostEnv([3], [1], cost_value=np.nan), n_eval_episodes=1)
    with pytest.raises(TypeError, match="predict"):
        evaluate_with_cost(object(), ScheduledCostEnv([3], [1]), n_eval_episodes=1)
    with pytest.raises(ValueError, match="n_eval_episodes"):
        evaluate_with_cost(ConstantModel(), ScheduledCostEnv([3], [1]), n_eval_episodes=0)
    with pytest.raises(TypeError, match="gymnasium.Env or an SB3 VecEnv"):
        evaluate_with_cost(ConstantModel(), "HopperTilt-v4", n_eval_episodes=1)


def test_non_binary_costs_give_the_mean_cost_per_step():
    stats = evaluate_with_cost(ConstantModel(), ScheduledCostEnv([4], [2], cost_value=0.5), n_eval_episodes=3)
    assert stats["episode_costs"] == [1.0, 1.0, 1.0]
    assert stats["step_violation_rate"] == pytest.approx(3.0 / 12)
    assert stats["violation_rate"] == 1.0


@pytest.mark.parametrize("between_rollouts", [False, True])
def test_the_eval_callback_records_each_evaluations_costs_through_sb3s_hooks(tmp_path, between_rollouts):
    """CostEvalCallback relies on two of EvalCallback's internals that SB3 has no public form of: the per-step
    hook it hands ``evaluate_policy`` (``_log_success_callback``, where the costs are read) and ``_on_step``
    evaluating when ``n_calls % eval_freq == 0`` (``evaluate`` sets ``eval_freq`` to 1 around it). This pins
    both: a change in SB3 that breaks either fails here."""
    from stable_baselines3 import PPO
    from stable_baselines3.common.env_util import make_vec_env

    from sb3_grcpo.evaluation import CostEvalCallback

    def make():
        return ScheduledCostEnv(LENGTHS, VIOLATIONS)

    model = PPO("MlpPolicy", make_vec_env(make, n_envs=1, seed=0), n_steps=16, batch_size=16, seed=0)
    eval_env = make_vec_env(make, n_envs=1, seed=1)
    callback = CostEvalCallback(
        eval_env, n_eval_episodes=4, eval_freq=16, log_path=str(tmp_path), between_rollouts=between_rollouts, warn=False
    )
    model.learn(48, callback=callback)
    assert callback.eval_freq == 16  # restored after each evaluation
    n_evaluations = len(callback.evaluations_timesteps)
    assert n_evaluations >= 2 and len(callback.rows) == len(callback.evaluations_costs) == n_evaluations
    for costs, lengths in zip(callback.evaluations_costs, callback.evaluations_length, strict=True):
        expected = sorted(zip(LENGTHS, [0.0, 2.0, 4.0, 1.0], strict=True))
        assert sorted(zip(lengths, costs, strict=True)) == expected  # each episode's own cost
    saved = np.load(tmp_path / "evaluations.npz")
    assert saved["costs"].shape == (n_evaluations, 4) and saved["violating_steps"].sum(axis=1).tolist() == [7] * n_evaluations
    assert callback.last_cost_stats["step_violation_rate"] == pytest.approx(7 / 14)


def test_side_by_side_envs_run_a_single_envs_episodes_from_its_initial_states():
    """make_eval_env's envs run the episodes a single seeded env runs (SB3's evaluate_policy), in its order, over
    successive evaluations on one env. A constant policy makes each episode a function of its initial state alone,
    so equal per-episode returns mean equal initial states."""
    from stable_baselines3.common.env_util import make_vec_env

    from sb3_grcpo import evaluation
    from sb3_grcpo.evaluation import EvaluationVecEnv, make_eval_env

    policy = ConstantActionPolicy(np.full(3, 0.5))
    single = make_vec_env("HopperShortLeg-v4", n_envs=1, seed=7)  # a plain DummyVecEnv: evaluate_policy
    side_by_side = make_eval_env("HopperShortLeg-v4", seed=7, n_envs=4)
    assert isinstance(side_by_side, EvaluationVecEnv) and side_by_side.num_envs == 4
    sequential = evaluation.evaluate_policy
    for n_episodes in (6, 3):
        expected = evaluate_with_cost(policy, single, n_eval_episodes=n_episodes)
        evaluation.evaluate_policy = None  # the side-by-side path must not need it
        try:
            got = evaluate_with_cost(policy, side_by_side, n_eval_episodes=n_episodes)
        finally:
            evaluation.evaluate_policy = sequential
        assert len(set(expected["episode_rewards"])) == n_episodes  # the initial states tell the episodes apart
        assert got == expected


def test_one_side_by_side_env_reproduces_evaluate_policy_bit_for_bit_with_a_network(monkeypatch):
    """With one env the batched forward pass is a single-row one: a policy network's episodes, deterministic
    and sampled (same torch seed), are evaluate_policy's exactly, with a frozen VecNormalize in between."""
    import torch as th
    from stable_baselines3.common.env_util import make_vec_env

    from sb3_grcpo import PCPO, evaluation
    from sb3_grcpo.evaluation import make_eval_env

    train_env = VecNormalize(make_vec_env("HopperShortLeg-v4", n_envs=1, seed=0))
    model = PCPO("MlpPolicy", train_env, n_steps=64, batch_size=64, seed=0, policy_kwargs={"net_arch": [8]})
    train_env.reset()
    for _ in range(20):  # statistics that are not the identity
        train_env.step(np.zeros((1, 3)))
    single = VecNormalize(make_vec_env("HopperShortLeg-v4", n_envs=1, seed=3), training=False)
    single.obs_rms = train_env.obs_rms.copy()
    ours = make_eval_env("HopperShortLeg-v4", seed=3, normalization=train_env, n_envs=1)
    results = {}
    for deterministic in (True, False):
        th.manual_seed(1)
        results[deterministic] = evaluate_with_cost(model, single, n_eval_episodes=3, deterministic=deterministic)

    def not_this_path(*args, **kwargs):
        raise AssertionError("make_eval_env's env (with its VecNormalize) must run side by side, not evaluate_policy")

    monkeypatch.setattr(evaluation, "evaluate_policy", not_this_path)
    for deterministic in (True, False):
        th.manual_seed(1)
        assert evaluate_with_cost(model, ours, n_eval_episodes=3, deterministic=deterministic) == results[deterministic]


def test_the_batch_predictor_is_predict_bit_for_bit():
    """batch_predictor skips SB3's per-call set_training_mode and nothing else: the same actions, deterministic and
    sampled (from the same torch seed), for an algorithm and for its policy; a predict of one's own is called as it
    is, and an SB3 model that overrides predict (e.g. a recurrent one) is left to its caller."""
    import torch as th
    from stable_baselines3 import PPO
    from stable_baselines3.common.env_util import make_vec_env

    from sb3_grcpo import PCPO
    from sb3_grcpo.common.policies import batch_predictor

    observations = np.random.default_rng(0).normal(size=(7, 11))
    for cls in (PPO, PCPO):
        model = cls("MlpPolicy", make_vec_env("HopperShortLeg-v4", n_envs=1, seed=0), n_steps=64, batch_size=64, seed=0)
        for owner in (model, model.policy):
            predict = batch_predictor(owner)
            for deterministic in (True, False):
                th.manual_seed(3)
                expected = owner.predict(observations, deterministic=deterministic)[0]
                th.manual_seed(3)
                np.testing.assert_array_equal(predict(observations, deterministic), expected)
    constant = ConstantModel()
    assert batch_predictor(constant)(observations, True).shape == (7, 1)

    class OwnPredict(PPO):
        def predict(self, *args, **kwargs):
            return super().predict(*args, **kwargs)

    assert batch_predictor(OwnPredict("MlpPolicy", "HopperShortLeg-v4", n_steps=64, batch_size=64)) is None
