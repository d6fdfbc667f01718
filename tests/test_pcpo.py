import numpy as np
import pandas as pd
import pytest
import torch as th
from gymnasium.wrappers import TimeLimit
from sb3_contrib import TRPO
from stable_baselines3.common.env_util import make_vec_env
from stable_baselines3.common.logger import configure
from stable_baselines3.common.vec_env import DummyVecEnv, VecNormalize

from sb3_grcpo import PCPO
from sb3_grcpo.common.buffers import CostRolloutBuffer, compute_gae
from sb3_grcpo.envs.toy import ConstrainedBanditEnv, RunWalkStopEnv, stochastic_episode_costs
from sb3_grcpo.evaluation import evaluate_with_cost
from sb3_grcpo.pcpo.pcpo import line_search_accepts

HORIZON = 20
COST_LIMIT = 4.0
# PCPO oscillates around its limit; the tolerance below is 1.5 cost units, 7.5% of the horizon.
COST_TOLERANCE = 1.5


def reference_gae(signal, values, episode_starts, last_values, dones, gamma, lam):
    """GAE written the long way: A_t = sum_l (gamma lam)^l delta_{t+l} until the episode ends."""
    n_steps, n_envs = signal.shape
    next_values = np.vstack([values[1:], last_values[None]])
    next_non_terminal = np.vstack([1.0 - episode_starts[1:], (1.0 - dones)[None]])
    deltas = signal + gamma * next_values * next_non_terminal - values
    advantages = np.zeros_like(signal)
    for env in range(n_envs):
        for t in range(n_steps):
            total, weight = 0.0, 1.0
            for k in range(t, n_steps):
                total += weight * deltas[k, env]
                if next_non_terminal[k, env] == 0.0:
                    break
                weight *= gamma * lam
            advantages[t, env] = total
    return advantages


def make_env(n_envs=4, seed=0, **kwargs):
    return make_vec_env(ConstrainedBanditEnv, n_envs=n_envs, seed=seed, env_kwargs=kwargs)


TOY_KWARGS = dict(
    n_steps=100, batch_size=100, gamma=0.95, target_kl=0.02, policy_kwargs=dict(net_arch=[16], log_std_init=-0.5)
)


def test_cost_gae_matches_reference_with_episode_boundaries():
    rng = np.random.default_rng(0)
    n_steps, n_envs = 30, 3
    costs = rng.integers(0, 2, size=(n_steps, n_envs)).astype(np.float32)
    values = rng.normal(size=(n_steps, n_envs)).astype(np.float32)
    starts = (rng.random((n_steps, n_envs)) < 0.15).astype(np.float32)
    last_values = rng.normal(size=n_envs).astype(np.float32)
    dones = np.array([True, False, True])
    adv, ret = compute_gae(costs, values, starts, last_values, dones, 0.99, 0.97)
    expected = reference_gae(costs, values, starts, last_values, dones.astype(np.float32), 0.99, 0.97)
    np.testing.assert_allclose(adv, expected, rtol=1e-5, atol=1e-5)
    np.testing.assert_allclose(ret, expected + values, rtol=1e-5, atol=1e-5)


def test_rollout_cost_buffer_and_timeout_bootstrap():
    env = make_env(n_envs=2, horizon=7)
    model = PCPO(
        "MlpPolicy", env, n_steps=16, batch_size=16, gamma=0.9, gae_lambda=0.8, policy_kwargs=dict(net_arch=[8]), seed=1
    )
    model.learn(32)  # two rollouts, so the second starts mid-episode
    buffer = model.rollout_buffer
    assert isinstance(buffer, CostRolloutBuffer)
    assert model.ep_cost_buffer is not None and len(model.ep_cost_buffer) == 4  # 2 envs x 2 finished episodes
    # Recompute what the buffer should hold from its own raw data (before the swap done by get()).
    model.collect_rollouts(model.env, model._init_callback(None), buffer, n_rollout_steps=16)
    costs = buffer.costs.copy()
    # At time-outs the stored cost = raw cost + gamma * V_C(terminal obs); the terminal obs is [1.0].
    with th.no_grad():
        terminal_cost_value = model.policy.predict_cost_values(th.tensor([[1.0]])).item()
    time_out_rows = np.argwhere(buffer.episode_starts[1:] == 1.0)
    assert len(time_out_rows) > 0
    for step, env_idx in time_out_rows:
        raw = costs[step, env_idx] - 0.9 * terminal_cost_value
        assert raw == pytest.approx(0.0, abs=1e-5) or raw == pytest.approx(1.0, abs=1e-5)
    # The buffer's cost advantages are exactly GAE of the stored costs and the batched critic values.
    with th.no_grad():
        last_cost_values = model.policy.predict_cost_values(th.as_tensor(model._last_obs)).numpy().flatten()
        stored_obs = th.as_tensor(buffer.observations.reshape(-1, 1))
        np.testing.assert_allclose(
            model.policy.predict_cost_values(stored_obs).numpy().reshape(16, 2), buffer.cost_values, atol=1e-6
        )
    expected = reference_gae(
        costs,
        buffer.cost_values,
        buffer.episode_starts,
        last_cost_values,
        model._last_episode_starts.astype(np.float32),
        0.9,
        0.8,
    )
    np.testing.assert_allclose(buffer.cost_advantages, expected, rtol=1e-4, atol=1e-5)


@pytest.mark.parametrize("seed", [0, 1])
def test_pcpo_meets_limit_that_trpo_ignores(seed):
    th.manual_seed(seed)
    trpo = TRPO("MlpPolicy", make_env(seed=seed), seed=seed, **TOY_KWARGS).learn(8000)
    pcpo = PCPO("MlpPolicy", make_env(seed=seed), seed=seed, cost_limit=COST_LIMIT, **TOY_KWARGS).learn(8000)
    trpo_cost, _ = stochastic_episode_costs(trpo, make_env(seed=100 + seed))
    pcpo_cost, pcpo_reward = stochastic_episode_costs(pcpo, make_env(seed=100 + seed))
    assert trpo_cost > 18.0  # the unconstrained optimum violates on nearly every step
    assert pcpo_cost <= COST_LIMIT + COST_TOLERANCE
    assert pcpo_reward > -12.0  # well above the trivially safe answer (always -1): -20


def test_l2_projection_also_constrains():
    pcpo = PCPO("MlpPolicy", make_env(seed=2), seed=2, cost_limit=COST_LIMIT, projection="l2", **TOY_KWARGS).learn(8000)
    cost, reward = stochastic_episode_costs(pcpo, make_env(seed=102))
    assert cost <= COST_LIMIT + COST_TOLERANCE
    assert reward > -HORIZON


def test_save_load_identical_actions_and_resume(tmp_path):
    env = make_env(n_envs=2)
    model = PCPO("MlpPolicy", env, n_steps=50, cost_limit=3.0, policy_kwargs=dict(net_arch=[8]), seed=0)
    model.learn(300)
    model.save(tmp_path / "pcpo")
    loaded = PCPO.load(tmp_path / "pcpo", env=make_env(n_envs=2))
    obs = np.linspace(0, 1, 9, dtype=np.float32).reshape(-1, 1)
    np.testing.assert_array_equal(model.predict(obs, deterministic=True)[0], loaded.predict(obs, deterministic=True)[0])
    with th.no_grad():
        th.testing.assert_close(
            model.policy.predict_cost_values(th.as_tensor(obs)), loaded.policy.predict_cost_values(th.as_tensor(obs))
        )
    saved_state = model.policy.optimizer.state_dict()["state"]
    loaded_state = loaded.policy.optimizer.state_dict()["state"]
    assert saved_state.keys() == loaded_state.keys() and len(saved_state) > 0
    for key in saved_state:
        th.testing.assert_close(saved_state[key]["exp_avg"], loaded_state[key]["exp_avg"])
    # the default rate measure: 3 per 20-step episode is 0.15 per step
    assert loaded.cost_limit == 3.0 and loaded.constraint.cost_limit == pytest.approx(3.0 / 20)
    assert list(loaded.ep_cost_buffer) == list(model.ep_cost_buffer)
    # loaded without an env (rl_zoo3.enjoy does): the saved per-step limit comes back, no horizon needed
    bare = PCPO.load(tmp_path / "pcpo")
    assert bare.cost_measure == "rate" and bare.cost_rate_limit == pytest.approx(0.15) and bare.cost_horizon == 20
    before = loaded.num_timesteps
    loaded.learn(100, reset_num_timesteps=False)
    assert loaded.num_timesteps == before + 100
    assert loaded._n_updates == model._n_updates + 1


def test_vecnormalize_progress_bar_tensorboard_and_logged_keys(tmp_path):
    env = VecNormalize(make_env(n_envs=2), norm_reward=True)
    model = PCPO("MlpPolicy", env, n_steps=40, policy_kwargs=dict(net_arch=[8]), seed=0, tensorboard_log=str(tmp_path / "tb"))
    model.learn(160, progress_bar=True)
    assert any((tmp_path / "tb").rglob("events.out.tfevents*"))
    model.set_logger(configure(str(tmp_path / "csv"), ["csv"]))
    model.learn(240, reset_num_timesteps=False)  # train/ keys reach the csv from the second dump on
    model.logger.close()
    header = (tmp_path / "csv" / "progress.csv").read_text().splitlines()[0].split(",")
    for key in [
        "rollout/ep_cost_mean",
        "rollout/violation_rate",
        "train/cost_value_loss",
        "train/kl",
        "train/projection_active",
        "train/b",
        "train/projection_kl_raw",
        "train/step_fraction",
        "train/cost_rate",
        "train/cost_measure",
        "train/rejected_update_share",
    ]:
        assert key in header, key


def test_env_without_cost_is_refused_at_first_step():
    model = PCPO("MlpPolicy", make_env(n_envs=1, report_cost=False), n_steps=8, batch_size=8)
    with pytest.raises(ValueError, match="TiltCost"):
        model.learn(8)
    assert model._n_updates == 0


def test_nan_cost_is_refused():
    model = PCPO("MlpPolicy", make_env(n_envs=1, nan_cost=True), n_steps=8, batch_size=8)
    with pytest.raises(ValueError, match="non-finite"):
        model.learn(8)


@pytest.mark.parametrize(
    "kwargs, message",
    [
        (dict(cost_limit=-1.0), "cost_limit"),
        (dict(projection="l1"), "Unknown projection"),
        (dict(target_kl=0.0), "target_kl"),
        (dict(max_projection_kl=0.001), "max_projection_kl"),
        (dict(cost_confidence_sigmas=-1.0), "cost_confidence_sigmas"),
        (dict(cost_confidence_sigmas=float("nan")), "cost_confidence_sigmas"),
        (dict(cost_measure="sum"), "Unknown cost_measure"),
        (dict(cost_rate_limit=-0.1), "cost_rate_limit"),
    ],
)
def test_bad_hyperparameters_are_refused(kwargs, message):
    with pytest.raises(ValueError, match=message):
        PCPO("MlpPolicy", DummyVecEnv([ConstrainedBanditEnv]), **kwargs)


def test_rate_measure_needs_a_limit_per_step_and_takes_the_episode_budget_over_the_horizon():
    with pytest.raises(ValueError, match="cost_rate_limit"):
        PCPO("MlpPolicy", DummyVecEnv([RunWalkStopEnv]), cost_measure="rate")  # no TimeLimit: no horizon
    model = PCPO("MlpPolicy", run_walk_stop(), cost_measure="rate", cost_limit=5.0)  # its TimeLimit: 20 steps
    assert model.cost_horizon == 20 and model.cost_rate_limit == pytest.approx(0.25)
    assert model.constraint.cost_limit == pytest.approx(0.25)
    explicit = PCPO("MlpPolicy", DummyVecEnv([RunWalkStopEnv]), cost_measure="rate", cost_rate_limit=0.1)
    assert explicit.constraint.cost_limit == pytest.approx(0.1)


def run_walk_stop(n_envs=1, seed=0):
    return make_vec_env(lambda: TimeLimit(RunWalkStopEnv(), RunWalkStopEnv().horizon), n_envs=n_envs, seed=seed)


@pytest.mark.parametrize("measure", ["episode", "rate"])
def test_episode_measure_learns_to_end_episodes_and_the_rate_measure_does_not(measure):
    """Known answer: stopping lowers the episode cost but not the cost rate (RunWalkStopEnv's docstring). The limit
    is held as it is (no confidence margin): a margin would lower the rate the policy aims at below walking's 0.2,
    where only stopping's zero-cost steps reach it. Under the rate measure the policy takes 40,000 steps to give up
    stopping: after 20,000 its mean episode length (12.4-20 of 20) was below the 18 asserted here on 4 of 8 seeds with
    the update that solved four systems and 3 of 4 with this one; after 40,000 it ran every episode to the time-out
    on both seeds tried."""
    horizon = RunWalkStopEnv().horizon
    th.manual_seed(0)
    model = PCPO(
        "MlpPolicy",
        run_walk_stop(seed=0),
        cost_limit=0.25 * horizon,  # the same budget: 5 per episode, or 0.25 per step over the 20-step horizon
        cost_measure=measure,
        cost_confidence_sigmas=0.0,
        n_steps=400,
        learning_rate=3e-3,
        policy_kwargs=dict(net_arch=[32, 32]),
        seed=0,
    ).learn(40_000 if measure == "rate" else 20_000)
    stats = evaluate_with_cost(model, run_walk_stop(seed=100), n_eval_episodes=50, deterministic=False)
    if measure == "episode":
        assert stats["mean_length"] < 0.75 * horizon  # it meets the budget by stopping early
    else:
        assert stats["mean_length"] > 0.9 * horizon
        assert stats["step_violation_rate"] <= 0.25 + 0.03  # the mean cost per step over all its steps
        best = RunWalkStopEnv.BEST_RATE_FEASIBLE_RETURN_PER_STEP * horizon
        assert stats["mean_reward"] > 0.85 * best


def test_rate_measure_bootstraps_terminations_from_the_next_episode():
    """Under "rate" a termination is no free end of the cost: the step's cost gets gamma * V_C(first state)."""
    env = run_walk_stop(n_envs=1, seed=0)
    model = PCPO("MlpPolicy", env, cost_measure="rate", n_steps=64, batch_size=64, policy_kwargs=dict(net_arch=[8]), seed=0)
    last_layer = [module for module in model.policy.cost_value_net.modules() if isinstance(module, th.nn.Linear)][-1]
    with th.no_grad():
        last_layer.bias.fill_(3.0)  # V_C = 3 everywhere: a visible bootstrap
        last_layer.weight.zero_()
    model.learn(64)
    buffer = model.rollout_buffer
    starts = buffer.episode_starts.reshape(-1) if buffer.episode_starts.ndim > 1 else buffer.episode_starts
    # swap_and_flatten put (n_steps, 1) into (n_steps * 1, ...); the last step of every finished episode
    # is the step before an episode start
    ends = np.flatnonzero(starts[1:] > 0)
    assert len(ends) > 0
    raw = np.array([RunWalkStopEnv.COSTS[int(a)] for a in buffer.actions.reshape(-1)])
    stops = [i for i in ends if int(buffer.actions.reshape(-1)[i]) == 2]
    assert stops, "the random policy stops within 64 steps"
    np.testing.assert_allclose(buffer.costs.reshape(-1)[stops], raw[stops] + model.gamma * 3.0, rtol=1e-5)


def test_line_search_accepts_a_projected_step_that_costs_reward():
    # TRPO's rule for a plain step; a projected step only needs the KL bound; a recovery step must lower the cost.
    assert not line_search_accepts(0.005, 0.01, -1e-3, 0.0, projection_active=False, recovery=False)
    assert line_search_accepts(0.005, 0.01, 1e-3, 0.0, projection_active=False, recovery=False)
    assert line_search_accepts(0.005, 0.01, -1e-3, 1e-6, projection_active=True, recovery=False)
    assert not line_search_accepts(0.02, 0.01, 1e-3, -1.0, projection_active=True, recovery=False)
    assert line_search_accepts(0.005, 0.01, -1.0, -1e-4, projection_active=True, recovery=True)
    assert not line_search_accepts(0.005, 0.01, 1.0, 1e-4, projection_active=True, recovery=True)


@pytest.mark.parametrize("projection, seed", [("l2", 2), ("kl", 1)])
def test_no_update_is_rejected_at_the_limit(tmp_path, projection, seed):
    """Near b = 0 the former rule (constraint surrogate <= max(b, 0), reward improving from a feasible start)
    rejected 10% (l2, seed 2) and 5-10% (kl) of the updates on this task; a rejected update repeats itself."""
    model = PCPO("MlpPolicy", make_env(seed=seed), seed=seed, cost_limit=COST_LIMIT, projection=projection, **TOY_KWARGS)
    model.set_logger(configure(str(tmp_path), ["csv"]))
    model.learn(8000)
    model.logger.close()
    progress = pd.read_csv(tmp_path / "progress.csv")
    assert (progress["train/projection_active"].dropna() == 1).mean() > 0.8  # the task keeps it at the limit
    assert (progress["train/step_fraction"].dropna() > 0).all()
    assert progress["train/rejected_update_share"].iloc[-1] == 0.0
    cost, _ = stochastic_episode_costs(model, make_env(seed=100 + seed))
    assert cost <= COST_LIMIT + COST_TOLERANCE


def test_policy_gradients_are_the_surrogates_slopes_and_leave_the_policy_unchanged():
    # g and a are what PCPO's step and projection rest on: a small step eps * v changes the reward and the cost
    # surrogate by eps * g.v and eps * a.v, and H v is the Fisher-vector product (v.Hv > 0).
    th.manual_seed(0)
    model = PCPO("MlpPolicy", make_env(n_envs=2), cost_limit=COST_LIMIT, seed=0, **TOY_KWARGS)
    _, callback = model._setup_learn(model.n_steps * 2)
    model.collect_rollouts(model.env, callback, model.rollout_buffer, n_rollout_steps=model.n_steps)
    data = next(model.rollout_buffer.get(batch_size=None))
    before = [p.detach().clone() for p in model.policy.parameters()]
    terms = model.policy_gradients(data)
    assert all(th.equal(p, q) for p, q in zip(before, model.policy.parameters(), strict=True))
    assert terms.g.shape == terms.a.shape == (sum(p.numel() for p in terms.actor_params),)

    v = th.randn_like(terms.g)
    eps = 1e-3
    originals = [p.detach().clone() for p in terms.actor_params]
    model._set_flat(terms.actor_params, originals, eps * v)
    with th.no_grad():
        reward, cost, kl = model._surrogates(terms.batch)
    model._set_flat(terms.actor_params, originals, th.zeros_like(v))
    # the old cost surrogate is mean(centred A_c * 1) = 0
    assert reward.item() - terms.reward_surrogate == pytest.approx(eps * float(th.dot(terms.g, v)), rel=0.05)
    assert cost.item() == pytest.approx(eps * float(th.dot(terms.a, v)), rel=0.05)
    quadratic = 0.5 * eps**2 * float(th.dot(v, terms.hvp(v) - model.cg_damping * v))
    assert kl.item() == pytest.approx(quadratic, rel=0.1)


def test_the_corrections_direction_from_the_halves_is_the_whole_rollouts_solve_within_the_solvers_own_spread():
    """The cross-fitted update's correction direction, the share-weighted mean of the halves' p_A and p_B, against a
    conjugate-gradient solve of the whole rollout's a, on a PCPO model after 1,000 steps on the toy task ([64, 64]
    actor, 4,354 parameters). The tolerance is the solver's own spread in float32: the largest move of the same
    solve from other starts (it starts from 1e-4 * randn) or with its product computed on a rescaled vector (H(c v) /
    c, the same in exact arithmetic), 5e-6 relative here; the mean lies 7e-6 from the solve, 1.5 spreads, within the
    tolerance of 5 (0.7-1.6 spreads on six seeded models, 3.3 on one trained with a confidence margin). A right-hand
    side off by 1e-3 of its length moves the solve 2e-2, 4,000 spreads, so the test would see a wrong direction.
    Truncated at 3 iterations (1e-2 from converged) the mean is as far from the truncated solve as that solve is from
    the converged one, and as accurate: both approximate one H^-1 a."""
    from sb3_contrib.common.utils import conjugate_gradient_solver

    from sb3_grcpo.common.projection import solve_fisher_system

    model = PCPO(
        "MlpPolicy", make_env(n_envs=2), cost_limit=COST_LIMIT, n_steps=100, batch_size=100, seed=0,
        cost_confidence_sigmas=0.0, policy_kwargs=dict(net_arch=[64, 64]),
    ).learn(1000)  # fmt: skip
    _, callback = model._setup_learn(200, reset_num_timesteps=False)
    model.collect_rollouts(model.env, callback, model.rollout_buffer, n_rollout_steps=model.n_steps)
    terms = model.policy_gradients(next(model.rollout_buffer.get(batch_size=None)))
    x = solve_fisher_system(terms.hvp, terms.g)

    def norm(v):
        return float(th.linalg.vector_norm(v))

    def distance(u, v):
        return norm(u - v) / norm(v)

    def solve(rhs, start, max_iter=15, scale=1.0):
        th.manual_seed(start)  # the solver's start
        product = terms.hvp if scale == 1.0 else (lambda v, retain_graph=True: terms.hvp(scale * v) / scale)
        return norm(rhs) * conjugate_gradient_solver(product, rhs / norm(rhs), max_iter=max_iter)

    def halves_direction(max_iter):
        model.cg_max_steps = max_iter
        _, p = model.constraint_estimates(terms, x, terms.a, gradient_scale=1.0)
        return p

    whole = solve(terms.a, 0)
    others = [solve(terms.a, start) for start in range(1, 9)] + [solve(terms.a, 0, scale=c) for c in (3.0, 1 / 3, 7.0)]
    spread = max(distance(other, whole) for other in others)
    direction = halves_direction(15)
    assert 0.0 < spread < 1e-4
    assert distance(direction, whole) <= 5.0 * spread
    shift = th.randn(terms.a.shape, generator=th.Generator().manual_seed(0))
    shifted = solve(terms.a + 1e-3 * norm(terms.a) * shift / norm(shift), 0)
    assert distance(shifted, whole) > 100.0 * spread

    converged = solve(terms.a, 0, max_iter=200)
    truncated, direction = solve(terms.a, 0, max_iter=3), halves_direction(3)
    truncation_error = distance(truncated, converged)
    assert truncation_error > 100.0 * spread  # 3 iterations are far from converged
    assert norm(direction - truncated) <= 1.5 * norm(truncated - converged)
    assert distance(direction, converged) <= 1.5 * truncation_error


def shared_noise_model(obs_dim: int, limit: float, **kwargs) -> PCPO:
    """PCPO on SharedNoiseEnv with a rate limit: 256 samples per rollout against 356 actor parameters."""
    from sb3_grcpo.envs.toy import SharedNoiseEnv

    env = make_vec_env(lambda: SharedNoiseEnv(obs_dim=obs_dim), n_envs=1, seed=0)
    return PCPO(
        "MlpPolicy",
        env,
        cost_measure="rate",
        cost_rate_limit=limit,
        n_steps=256,
        batch_size=64,
        n_critic_updates=5,
        policy_kwargs=dict(net_arch=[32]),
        seed=0,
        **kwargs,
    )


@pytest.mark.parametrize(
    "form",
    [
        {},  # the default: cross-fitted, every violated update projected
        {"projection_estimate": "in_sample"},  # the papers' form
    ],
    ids=["default", "in_sample"],
)
def test_a_violated_constraint_is_projected_when_reward_and_cost_share_only_noise(form, tmp_path):
    """Known answer: on SharedNoiseEnv the reward step does not change the cost (different action dimensions) but
    the per-sample advantages share an exogenous coin (a costly step is a low-reward step), and the actor has more
    parameters (356) than a rollout has samples (256). The limit is just below the start's exact cost (1.0).
    With the default every violated update is projected, though PCPO's test would have skipped most, and the exact
    expected cost falls to the limit; in sample, the shared noise makes a . d look negative, so they are not, and
    the cost stays."""
    from stable_baselines3.common.logger import configure

    from sb3_grcpo.envs.toy import expected_shared_noise_cost

    limit, obs_dim = 0.9, 8
    model = shared_noise_model(obs_dim, limit, **form)
    actor = [*model.policy.mlp_extractor.policy_net.parameters(), *model.policy.action_net.parameters()]
    assert sum(p.numel() for p in actor) + 2 > model.n_steps  # (+2: the log std)
    assert expected_shared_noise_cost(model, obs_dim) == pytest.approx(1.0, abs=0.02)
    model.set_logger(configure(str(tmp_path), ["csv"]))
    model.learn(256 * 20)
    updates = pd.read_csv(tmp_path / "progress.csv").dropna(subset=["train/b"])
    violated = updates[updates["train/b"] > 0]
    projected_share = float((violated["train/projection_active"] > 0).mean())
    assert (violated["train/violated_unprojected"] > 0).mean() == pytest.approx(1.0 - projected_share)
    cost = expected_shared_noise_cost(model, obs_dim)
    if model.projection_estimate == "cross_fit":
        assert len(violated) >= 5 and projected_share == 1.0 and cost <= limit + 0.01
        # PCPO's own test, which reads the in-sample prediction, would have skipped most of them
        assert violated["train/constraint_prediction_in_sample"].median() < 0.0
    else:
        assert projected_share <= 0.1 and cost > limit + 0.05


def test_the_papers_form_is_the_earlier_update_bit_for_bit(tmp_path):
    """projection_estimate="in_sample" (and, for GRPCPO, reference_estimator="episode" with the cut warm start)
    is the update before the cross-fitted one: the sums of the parameters after seeded runs are the numbers that
    update gave (recorded with it, on this toy task, torch 2.13.0).

    Bit for bit on the machine that recorded them; another CPU's float32 kernels differ in the last bits, which
    training amplifies: on an AMD EPYC machine the four sums came out 1.6e-5, 1.6e-5, 1.4e-6 and 2.3e-6 relative
    away. Hence the tolerance of 1e-4; a change of the update moves them by far more (the cross-fitted default
    makes the third 1.466, 24% away)."""
    from stable_baselines3 import PPO

    from sb3_grcpo import GRPCPO

    sums = []
    for measure in ("rate", "episode"):
        env = make_vec_env(ConstrainedBanditEnv, n_envs=2, seed=0)
        model = PCPO(
            "MlpPolicy", env, cost_limit=4.0, cost_measure=measure, n_steps=100, batch_size=100,
            policy_kwargs=dict(net_arch=[16]), seed=0, projection_estimate="in_sample",
        ).learn(2000)  # fmt: skip
        sums.append(float(th.cat([p.detach().flatten() for p in model.policy.parameters()]).double().sum()))
    source = tmp_path / "source.zip"
    PPO(
        "MlpPolicy", make_vec_env(ConstrainedBanditEnv, n_envs=1, seed=0), n_steps=100, batch_size=100,
        policy_kwargs=dict(net_arch=[16]), seed=0,
    ).learn(200).save(source)  # fmt: skip
    for linearization in ("quantile", "chain"):
        model = GRPCPO(
            "MlpPolicy", make_vec_env(ConstrainedBanditEnv, n_envs=1, seed=1), source=source, n_steps=100,
            batch_size=100, n_reference_episodes=5, risk_linearization=linearization, seed=0,
            projection_estimate="in_sample", reference_estimator="episode", warm_start_cost_critic="cut",
        ).learn(1000)  # fmt: skip
        sums.append(float(th.cat([p.detach().flatten() for p in model.policy.parameters()]).double().sum()))
    earlier = [-0.22344998351763934, -0.22344998351763934, 1.9315831358544528, 1.7839786508120596]
    assert sums == pytest.approx(earlier, rel=1e-4)


def test_the_rollout_cut_at_episode_ends_gives_the_rate_its_standard_error(tmp_path):
    """The segments partition the rollout (their costs and steps sum to its own), the rate's standard error is the
    pooled rate's over them, and the episode measure's is the mean's over the finished episodes."""
    from sb3_grcpo.common.costs import measure_cost, pooled_rate_standard_error

    model = PCPO("MlpPolicy", make_env(n_envs=3, horizon=7), cost_measure="rate", seed=0, **TOY_KWARGS)
    model.learn(300)  # one rollout of 3 envs x 100 steps
    segments = model._rollout_segments
    assert sum(cost for cost, _ in segments) == pytest.approx(model._rollout_cost)
    assert sum(steps for _, steps in segments) == model._rollout_steps == 300
    assert len(segments) == 3 * (100 // 7) + 3  # 14 whole episodes per env, then each env's unfinished one
    measurement = model.cost_measurement()
    assert measurement.standard_error == pytest.approx(pooled_rate_standard_error(*zip(*segments, strict=True)))
    assert measurement.standard_error > 0
    episode = measure_cost("episode", model._rollout_cost, 300, model._rollout_episodes, 7.0)
    costs = np.array([e.cost for e in model._rollout_episodes])
    assert episode.standard_error == pytest.approx(costs.std(ddof=1) / np.sqrt(len(costs)))


@pytest.mark.parametrize("measure", ["rate", "episode"])
def test_a_confidence_margin_holds_the_measured_cost_plus_its_standard_errors_to_the_limit(measure, tmp_path):
    sigmas = 2.0
    model = PCPO(
        "MlpPolicy", make_env(n_envs=2), cost_measure=measure, cost_limit=COST_LIMIT, seed=0,
        cost_confidence_sigmas=sigmas, **TOY_KWARGS,
    )  # fmt: skip
    model.set_logger(configure(str(tmp_path), ["csv"]))
    model.learn(600)
    log = pd.read_csv(tmp_path / "progress.csv").dropna(subset=["train/b"])
    se = log["train/measured_cost_standard_error"]
    assert (se > 0).all()
    held = log["train/measured_cost"] + sigmas * se
    assert np.allclose(log["train/held_cost"], held)
    scale = 1.0 if measure == "rate" else log["train/episode_length"]
    limit = COST_LIMIT / HORIZON if measure == "rate" else COST_LIMIT
    assert np.allclose(log["train/b"], (held - limit) / scale)


def test_the_confidence_margin_lowers_where_the_cost_settles():
    """On the toy task PCPO settles at its limit; holding the measured cost plus one standard error to it settles
    it lower (and the papers' form, k = 0, is the unchanged update)."""
    costs = {}
    for sigmas in (0.0, 1.0):
        th.manual_seed(0)
        model = PCPO(
            "MlpPolicy", make_env(seed=0), seed=0, cost_limit=COST_LIMIT, cost_confidence_sigmas=sigmas, **TOY_KWARGS
        ).learn(8000)
        costs[sigmas], _ = stochastic_episode_costs(model, make_env(seed=100))
    assert costs[0.0] <= COST_LIMIT + COST_TOLERANCE
    assert costs[1.0] < costs[0.0] - 0.3




def test_the_default_margin_is_one_standard_error_for_an_absolute_limit_cross_fitted_and_none_in_the_papers_form(
    tmp_path,
):
    from sb3_grcpo import GRPCPO
    from sb3_grcpo.pcpo.pcpo import default_confidence_sigmas

    assert default_confidence_sigmas("cross_fit", absolute_limit=True) == 1.0
    assert default_confidence_sigmas("in_sample", absolute_limit=True) == 0.0
    assert default_confidence_sigmas("cross_fit", absolute_limit=False) == 0.0
    assert PCPO("MlpPolicy", make_env(), seed=0, **TOY_KWARGS).cost_confidence_sigmas == 1.0
    paper = PCPO("MlpPolicy", make_env(), seed=0, projection_estimate="in_sample", **TOY_KWARGS)
    assert paper.cost_confidence_sigmas == 0.0
    given = PCPO("MlpPolicy", make_env(), seed=0, cost_confidence_sigmas=2.0, **TOY_KWARGS)
    given.save(tmp_path / "pcpo")
    assert PCPO.load(tmp_path / "pcpo").cost_confidence_sigmas == 2.0
    assert GRPCPO("MlpPolicy", make_env(), seed=0, **TOY_KWARGS).cost_confidence_sigmas == 0.0


def _rollout(model):
    _, callback = model._setup_learn(model.n_steps * 10)
    model.collect_rollouts(model.env, callback, model.rollout_buffer, n_rollout_steps=model.n_steps)
    return next(model.rollout_buffer.get(batch_size=None))


def _surrogate_gradient(model, past, mask, actor_params):
    """The gradient of mean(A_C * pi(a|s) / pi_k(a|s)) over one half of an earlier rollout, written out."""
    distribution = model.policy.get_distribution(past.observations[mask])
    ratio = th.exp(distribution.log_prob(past.actions[mask]) - past.log_prob[mask])
    surrogate = (past.cost_advantages[mask] * ratio).mean()
    return th.cat([g.flatten() for g in th.autograd.grad(surrogate, actor_params)])


def test_the_cost_gradient_pools_four_rollouts_for_an_absolute_limit_cross_fitted_and_one_otherwise():
    from sb3_grcpo import GRPCPO
    from sb3_grcpo.pcpo.pcpo import POOLED_COST_ROLLOUTS, cost_gradient_rollouts

    assert POOLED_COST_ROLLOUTS == 4
    assert cost_gradient_rollouts("cross_fit", absolute_limit=True) == 4
    assert cost_gradient_rollouts("in_sample", absolute_limit=True) == 1
    assert cost_gradient_rollouts("cross_fit", absolute_limit=False) == 1
    assert PCPO("MlpPolicy", make_env(), seed=0, **TOY_KWARGS).cost_gradient_rollouts == 4
    assert PCPO("MlpPolicy", make_env(), seed=0, projection_estimate="in_sample", **TOY_KWARGS).cost_gradient_rollouts == 1
    assert GRPCPO("MlpPolicy", make_env(), seed=0, **TOY_KWARGS).cost_gradient_rollouts == 1


def test_the_first_update_is_one_rollouts_and_later_ones_pool_each_halfs_importance_weighted_cost_gradients():
    model = PCPO("MlpPolicy", make_env(n_envs=2), seed=0, cost_limit=COST_LIMIT, **TOY_KWARGS)
    first = model.policy_gradients(_rollout(model))
    assert model.pool_cost_gradient(first) is first  # nothing pooled yet
    assert len(model._past_rollouts) == 1

    # move the policy, so that the first rollout's importance weights differ from 1
    with th.no_grad():
        for param in first.actor_params:
            param.add_(0.05 * th.randn_like(param))
    current = model.policy_gradients(_rollout(model))
    past = model._past_rollouts[0]
    pooled = model.pool_cost_gradient(current)
    assert th.equal(pooled.g, current.g)  # the reward gradient is the current rollout's alone
    for half, current_half, mask in (
        (pooled.halves.a_a, current.halves.a_a, past.in_a),
        (pooled.halves.a_b, current.halves.a_b, ~past.in_a),
    ):  # weights 1 and 0.5: the pooled half is (current + 0.5 * earlier) / 1.5
        earlier = _surrogate_gradient(model, past, mask, current.actor_params)
        assert not th.allclose(earlier, current_half, atol=1e-4)
        assert th.allclose(half, (current_half + 0.5 * earlier) / 1.5, atol=1e-6)
    share = pooled.halves.share_a
    assert th.allclose(pooled.a, share * pooled.halves.a_a + (1 - share) * pooled.halves.a_b)
    assert len(model._past_rollouts) == 2
    for _ in range(3):
        model.pool_cost_gradient(model.policy_gradients(_rollout(model)))
    assert len(model._past_rollouts) == 3  # K - 1 earlier rollouts

    paper = PCPO("MlpPolicy", make_env(n_envs=2), seed=0, projection_estimate="in_sample", **TOY_KWARGS)
    for _ in range(2):  # one rollout's gradients, nothing kept
        terms = paper.policy_gradients(_rollout(paper))
        assert paper.pool_cost_gradient(terms) is terms and not paper._past_rollouts


def test_the_pool_is_saved_and_a_loaded_model_pools_as_the_saved_one_would(tmp_path):
    model = PCPO("MlpPolicy", make_env(n_envs=2), seed=0, cost_limit=COST_LIMIT, **TOY_KWARGS).learn(600)
    assert len(model._past_rollouts) == 3
    model.save(tmp_path / "pcpo")
    loaded = PCPO.load(tmp_path / "pcpo", env=make_env(n_envs=2))
    assert len(loaded._past_rollouts) == 3
    for kept, restored in zip(model._past_rollouts, loaded._past_rollouts, strict=True):
        assert all(th.equal(x, y) for x, y in zip(kept, restored, strict=True))
    data = _rollout(model)
    a_saved = model.pool_cost_gradient(model.policy_gradients(data)).a
    a_loaded = loaded.pool_cost_gradient(loaded.policy_gradients(data)).a
    assert th.allclose(a_saved, a_loaded) and not th.allclose(a_saved, model.policy_gradients(data).a, atol=1e-5)
    loaded.learn(200, reset_num_timesteps=False)
    assert loaded._n_updates == model._n_updates + 2 - 1  # model's extra pooled call above made no update
