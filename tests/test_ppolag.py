"""PPOLag and its PID multiplier: the update's equations, the multiplier on the toy task, the limit met where PPO
misses it, save/load with the multiplier's state, and the checks before any training."""

import math

import pytest
import torch as th
from gymnasium.wrappers import TimeLimit
from stable_baselines3 import PPO
from stable_baselines3.common.callbacks import BaseCallback
from stable_baselines3.common.env_util import make_vec_env
from stable_baselines3.common.logger import configure
from stable_baselines3.common.vec_env import DummyVecEnv

from sb3_grcpo import PPOLag
from sb3_grcpo.common.buffers import CostRolloutBuffer
from sb3_grcpo.envs.toy import ConstrainedBanditEnv, RunWalkStopEnv, stochastic_episode_costs
from sb3_grcpo.ppolag.pid import (
    PIDGains,
    PIDLagrangian,
    initial_pid_state,
    lagrangian_advantages,
    pid_lagrangian_update,
)

HORIZON = 20
COST_LIMIT = 4.0
# The multiplier oscillates around the limit; 1.5 cost units is 7.5% of the horizon (as PCPO's test allows).
COST_TOLERANCE = 1.5
TOY_KWARGS = dict(n_steps=100, batch_size=100, gamma=0.95, policy_kwargs=dict(net_arch=[16], log_std_init=-0.5))


def make_env(n_envs=4, seed=0, **kwargs):
    return make_vec_env(ConstrainedBanditEnv, n_envs=n_envs, seed=seed, env_kwargs=kwargs)


class MultiplierRecorder(BaseCallback):
    """Each rollout's measured episode cost (the rate times the horizon) and the multiplier the update after it set."""

    def __init__(self) -> None:
        super().__init__()
        self.costs: list[float] = []
        self.multipliers: list[float] = []

    def _on_rollout_start(self) -> None:
        if self.costs:
            self.multipliers.append(self.model.multiplier.multiplier)

    def _on_rollout_end(self) -> None:
        self.costs.append(self.model.cost_measurement().value * self.model.episode_scale)

    def _on_step(self) -> bool:
        return True


# ------------------------------------------------------------------ the multiplier's equations
def test_the_plain_integral_moves_by_ki_times_the_violation_and_never_below_zero():
    gains = PIDGains(kp=0.0, ki=0.5, kd=0.0)
    state = initial_pid_state(0.0)
    expected = 0.0
    for cost in [3.0, 5.0, 0.0, 0.0, 0.0, 0.0, 2.0, 6.0]:
        state = pid_lagrangian_update(state, cost, 2.0, gains)
        expected = max(0.0, expected + 0.5 * (cost - 2.0))
        assert state.multiplier == pytest.approx(expected)
    assert state.multiplier == pytest.approx(2.0)  # an integral without the floor at 0 would end at 0


def test_the_pid_update_follows_the_equations_step_by_step():
    gains = PIDGains(kp=0.3, ki=0.1, kd=0.2, d_delay=2, p_ema_alpha=0.5, d_ema_alpha=0.25, multiplier_max=100.0)
    state = initial_pid_state(0.05)
    integral, p, c, history = 0.05, 0.0, 0.0, [0.0]
    for cost in [10.0, 12.0, 4.0, 9.0, 1.0]:
        state = pid_lagrangian_update(state, cost, 5.0, gains)
        delta = cost - 5.0
        integral = max(0.0, integral + 0.1 * delta)
        p = 0.5 * p + 0.5 * delta
        c = 0.25 * c + 0.75 * cost
        d = max(0.0, c - history[0])
        history = (history + [c])[-2:]
        assert state.integral == pytest.approx(integral)
        assert state.error_average == pytest.approx(p)
        assert state.cost_average == pytest.approx(c)
        assert state.derivative == pytest.approx(d)
        assert state.cost_average_history == pytest.approx(tuple(history))
        assert state.multiplier == pytest.approx(max(0.0, 0.3 * p + integral + 0.2 * d))


def test_the_multiplier_is_capped_at_its_maximum():
    gains = PIDGains(kp=0.0, ki=1.0, kd=0.0, multiplier_max=3.0)
    state = initial_pid_state(0.0)
    for _ in range(10):
        state = pid_lagrangian_update(state, 10.0, 0.0, gains)
    assert state.multiplier == 3.0
    assert state.integral == pytest.approx(100.0)  # the integral itself is not capped (OmniSafe's form)


def test_the_default_multiplier_rises_above_the_limit_and_is_zero_below_it():
    above = PIDLagrangian()
    multipliers = [above.update(40.0, 25.0) for _ in range(30)]
    assert all(later > earlier for earlier, later in zip([0.001, *multipliers], multipliers, strict=False))
    below = PIDLagrangian()
    # below the limit, even while the cost climbs towards it (the derivative term) or drops away from it
    for cost in [0.0, 5.0, 10.0, 15.0, 20.0, 24.0, 24.9, 12.0, 3.0, 0.0]:
        assert below.update(cost, 25.0) == 0.0


def test_the_lagrangian_advantages_weigh_the_cost_by_the_multiplier_and_keep_the_scale():
    advantages, cost_advantages = th.tensor([1.0, -2.0, 0.5]), th.tensor([2.0, 0.0, -1.0])
    th.testing.assert_close(lagrangian_advantages(advantages, cost_advantages, 0.0), advantages)
    th.testing.assert_close(lagrangian_advantages(advantages, cost_advantages, 3.0), th.tensor([-1.25, -0.5, 0.875]))
    # as the multiplier grows, the advantages tend to -A_c
    th.testing.assert_close(lagrangian_advantages(advantages, cost_advantages, 1e9), -cost_advantages, atol=1e-6, rtol=0)


def test_the_multiplier_state_round_trips():
    pid = PIDLagrangian(PIDGains(d_delay=3))
    for cost in [30.0, 28.0, 20.0, 26.0]:
        pid.update(cost, 25.0)
    restored = PIDLagrangian(PIDGains(d_delay=3))
    restored.load_state(pid.state())
    assert restored.pid_state == pid.pid_state
    assert restored.update(27.0, 25.0) == pid.update(27.0, 25.0)


# ------------------------------------------------------------------ PPOLag on the toy task
def test_ppolag_ends_within_the_limit_that_ppo_ignores():
    th.manual_seed(0)
    ppo = PPO("MlpPolicy", make_env(), seed=0, **TOY_KWARGS).learn(8_000)
    ppolag = PPOLag("MlpPolicy", make_env(), seed=0, cost_limit=COST_LIMIT, **TOY_KWARGS).learn(16_000)
    ppo_cost, _ = stochastic_episode_costs(ppo, make_env(seed=100))
    ppolag_cost, ppolag_reward = stochastic_episode_costs(ppolag, make_env(seed=100))
    assert ppo_cost > 3 * COST_LIMIT  # heading for the unconstrained optimum, which violates on every step
    assert ppolag_cost <= COST_LIMIT + COST_TOLERANCE
    assert ppolag_reward > -HORIZON + 2.0  # above the trivially safe answer (always -1)


def test_the_multiplier_rises_while_the_cost_is_above_the_limit():
    recorder = MultiplierRecorder()
    model = PPOLag("MlpPolicy", make_env(), seed=1, cost_limit=COST_LIMIT, **TOY_KWARGS)
    model.learn(3_200, callback=recorder)
    assert min(recorder.costs) > COST_LIMIT  # the first rollouts are all above the limit
    assert all(later > earlier for earlier, later in zip([0.001, *recorder.multipliers], recorder.multipliers, strict=False))


def test_the_multiplier_stays_at_zero_while_the_cost_is_below_the_limit():
    recorder = MultiplierRecorder()
    # a limit above the most any 20-step episode can cost
    model = PPOLag("MlpPolicy", make_env(), seed=1, cost_limit=HORIZON + 1.0, cost_measure="episode", **TOY_KWARGS)
    model.learn(3_200, callback=recorder)
    assert max(recorder.costs) > 10.0  # PPO's drive towards the costly actions is on
    assert recorder.multipliers == [0.0] * len(recorder.multipliers)


def test_the_rate_is_put_on_the_episode_scale_the_gains_act_on():
    rate, episode = (
        PPOLag("MlpPolicy", make_env(), seed=2, cost_limit=COST_LIMIT, cost_measure=measure, **TOY_KWARGS).learn(800)
        for measure in ("rate", "episode")
    )
    # fixed 20-step episodes: the rate times the horizon is the episode cost, so both measures move lambda alike
    assert rate.constraint.cost_limit == pytest.approx(COST_LIMIT / HORIZON) and rate.episode_scale == HORIZON
    assert episode.constraint.cost_limit == COST_LIMIT and episode.episode_scale == 1.0
    assert rate.multiplier.multiplier == pytest.approx(episode.multiplier.multiplier) and rate.multiplier.multiplier > 0


def test_rollouts_and_logs_are_pcpo_s(tmp_path):
    model = PPOLag("MlpPolicy", make_env(n_envs=2), n_steps=40, batch_size=40, seed=0)
    model.set_logger(configure(str(tmp_path), ["csv"]))
    model.learn(160)
    model.logger.close()
    assert isinstance(model.rollout_buffer, CostRolloutBuffer)
    assert model.ep_cost_buffer is not None and len(model.ep_cost_buffer) == 160 // HORIZON  # 2 envs x 80 steps
    header = (tmp_path / "progress.csv").read_text().splitlines()[0].split(",")
    for key in [
        "rollout/ep_cost_mean",
        "rollout/violation_rate",
        "train/cost_value_loss",
        "train/lagrange_multiplier",
        "train/pid_p",
        "train/pid_i",
        "train/pid_d",
        "train/measured_cost",
        "train/cost_limit",
        "train/cost_measure",
        "train/approx_kl",
    ]:
        assert key in header, key


def test_save_load_keeps_the_multiplier_and_training_resumes_from_it(tmp_path):
    model = PPOLag("MlpPolicy", make_env(n_envs=2), n_steps=50, batch_size=50, cost_limit=3.0, seed=0)
    model.learn(300)
    model.save(tmp_path / "ppolag")
    loaded = PPOLag.load(tmp_path / "ppolag", env=make_env(n_envs=2))
    assert loaded.multiplier.pid_state == model.multiplier.pid_state and loaded.multiplier.multiplier > 0
    assert loaded.pid_gains == model.pid_gains and loaded.constraint.cost_limit == pytest.approx(3.0 / HORIZON)
    saved_weights, loaded_weights = model.policy.state_dict(), loaded.policy.state_dict()
    assert saved_weights.keys() == loaded_weights.keys() and any("cost_value_net" in name for name in saved_weights)
    for name, weights in saved_weights.items():
        th.testing.assert_close(loaded_weights[name], weights)
    saved = loaded.multiplier.pid_state
    loaded.learn(100, reset_num_timesteps=False)
    cost = loaded.cost_measurement().value * HORIZON
    expected = pid_lagrangian_update(saved, cost, 3.0, loaded.pid_gains)
    resumed = loaded.multiplier.pid_state
    assert resumed.cost_average_history == pytest.approx(expected.cost_average_history)
    assert resumed._replace(cost_average_history=()) == pytest.approx(expected._replace(cost_average_history=()))
    bare = PPOLag.load(tmp_path / "ppolag")  # without an env, as rl_zoo3.enjoy loads it
    assert bare.multiplier.pid_state == model.multiplier.pid_state


# ------------------------------------------------------------------ bad input
@pytest.mark.parametrize(
    "kwargs, message",
    [
        (dict(cost_limit=-1.0), "cost_limit must be a finite episode cost >= 0"),
        (dict(cost_limit=float("nan")), "cost_limit must be a finite episode cost >= 0"),
        (dict(cost_measure="sum"), "Unknown cost_measure"),
        (dict(cost_rate_limit=-0.1), "cost_rate_limit"),
        (dict(pid_kp=-0.1), "pid_kp must be a finite gain >= 0"),
        (dict(pid_ki=-0.01), "pid_ki must be a finite gain >= 0"),
        (dict(pid_kd=float("nan")), "pid_kd must be a finite gain >= 0"),
        (dict(pid_d_delay=0), "pid_d_delay"),
        (dict(pid_p_ema_alpha=1.0), "pid_p_ema_alpha"),
        (dict(multiplier_init=-1.0), "multiplier_init"),
        (dict(multiplier_max=0.0), "multiplier_max"),
    ],
)
def test_bad_hyperparameters_are_refused_before_the_env_is_built(kwargs, message):
    with pytest.raises(ValueError, match=message):
        PPOLag("MlpPolicy", "NotRegistered-v0", **kwargs)  # building it would raise gymnasium's NameNotFound


def test_env_without_cost_is_refused_before_any_update():
    model = PPOLag("MlpPolicy", make_env(n_envs=1, report_cost=False), n_steps=8, batch_size=8)
    with pytest.raises(ValueError, match="reports no info\\['cost'\\]"):
        model.learn(8)
    assert model._n_updates == 0 and math.isclose(model.multiplier.multiplier, 0.001)


def test_the_rate_measure_needs_the_env_s_horizon():
    with pytest.raises(ValueError, match="cost_rate_limit"):
        PPOLag("MlpPolicy", DummyVecEnv([RunWalkStopEnv]))  # no TimeLimit, no rate limit
    with pytest.raises(ValueError, match="horizon"):
        PPOLag("MlpPolicy", DummyVecEnv([RunWalkStopEnv]), cost_rate_limit=0.1)
    episode = PPOLag("MlpPolicy", DummyVecEnv([RunWalkStopEnv]), cost_measure="episode")
    assert episode.episode_scale == 1.0
    timed = PPOLag("MlpPolicy", DummyVecEnv([lambda: TimeLimit(RunWalkStopEnv(), 20)]), cost_limit=5.0)
    assert timed.cost_rate_limit == pytest.approx(0.25) and timed.episode_scale == 20
