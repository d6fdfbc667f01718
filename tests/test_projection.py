import numpy as np
import pytest
import torch as th

from sb3_grcpo.common.constraints import AbsoluteCostConstraint, per_step_violation
from sb3_grcpo.common.projection import (
    constrained_step,
    cross_fitted_product,
    gradient_signal_and_noise,
    halves_mean,
    pcpo_projection,
    predicted_violation,
    projection_is_active,
    quadratic_kl,
    recovery_step,
    solve_fisher_system,
    trpo_step_size,
)

TARGET_KL = 0.01


def random_problem(seed: int, dim: int = 12):
    """A random positive-definite H with gradients g and a; x and p by a dense solve."""
    gen = th.Generator().manual_seed(seed)
    m = th.randn(dim, dim, generator=gen, dtype=th.float64)
    h = m @ m.T + 0.5 * th.eye(dim, dtype=th.float64)
    g = th.randn(dim, generator=gen, dtype=th.float64)
    a = th.randn(dim, generator=gen, dtype=th.float64)
    x = th.linalg.solve(h, g)
    p = th.linalg.solve(h, a)
    return h, g, a, x, p


def dense_projection(h, d_half, a, b, metric):
    """argmin_d 0.5 (d - d_half)^T L (d - d_half) s.t. a.d + b <= 0, by the KKT system (dense solve)."""
    if float(a @ d_half) + b <= 0:
        return d_half
    n = len(a)
    kkt = th.zeros(n + 1, n + 1, dtype=th.float64)
    kkt[:n, :n] = h if metric == "kl" else th.eye(n, dtype=th.float64)
    kkt[:n, n] = a
    kkt[n, :n] = a
    rhs = th.cat([kkt[:n, :n] @ d_half, th.tensor([-b], dtype=th.float64)])
    return th.linalg.solve(kkt, rhs)[:n]


@pytest.mark.parametrize("kind", ["kl", "l2"])
@pytest.mark.parametrize("seed", range(8))
def test_projection_lands_on_plane_when_trpo_step_violates(kind, seed):
    h, g, a, x, p = random_problem(seed)
    step = trpo_step_size(x, g, TARGET_KL)
    # Choose b so that the TRPO step violates the linearised constraint by a clear margin.
    b = -step * float(a @ x) + 0.05
    assert projection_is_active(x, g, a, b, TARGET_KL)
    d = pcpo_projection(x, p, g, a, b, TARGET_KL, kind=kind)
    assert float(a @ d) + b == pytest.approx(0.0, abs=1e-10)
    expected = dense_projection(h, step * x, a, b, kind)
    th.testing.assert_close(d, expected, rtol=1e-8, atol=1e-10)


@pytest.mark.parametrize("kind", ["kl", "l2"])
@pytest.mark.parametrize("seed", range(8))
def test_projection_leaves_feasible_trpo_step_unchanged(kind, seed):
    _, g, a, x, p = random_problem(seed)
    step = trpo_step_size(x, g, TARGET_KL)
    b = -step * float(a @ x) - 0.05
    assert not projection_is_active(x, g, a, b, TARGET_KL)
    d = pcpo_projection(x, p, g, a, b, TARGET_KL, kind=kind)
    th.testing.assert_close(d, step * x)


def test_trpo_step_has_target_kl_in_quadratic_model():
    h, g, _, x, _ = random_problem(3)
    d = trpo_step_size(x, g, TARGET_KL) * x
    assert quadratic_kl(d, h @ d) == pytest.approx(TARGET_KL, rel=1e-10)


def test_infeasible_start_moves_even_without_reward_gradient():
    h, _, a, _, p = random_problem(5)
    zero = th.zeros_like(a)
    d = pcpo_projection(zero, p, zero, a, 0.3, TARGET_KL, kind="kl")
    assert float(a @ d) + 0.3 == pytest.approx(0.0, abs=1e-10)
    th.testing.assert_close(d, -(0.3 / float(a @ p)) * p)


def test_projection_rejects_unknown_kind_and_missing_p():
    _, g, a, x, _ = random_problem(0)
    with pytest.raises(ValueError, match="Unknown projection"):
        pcpo_projection(x, None, g, a, 0.0, TARGET_KL, kind="l1")
    with pytest.raises(ValueError, match="needs p"):
        pcpo_projection(x, None, g, a, 1.0, TARGET_KL, kind="kl")


def test_absolute_constraint_puts_b_on_the_per_step_scale():
    constraint = AbsoluteCostConstraint(25.0)
    lin = constraint.linearize(measured_cost=45.0, per_step_scale=200.0)
    assert lin.b == pytest.approx(0.1)
    assert lin.gradient_scale == 1.0
    assert per_step_violation(10.0, 25.0, 0.0) == pytest.approx(-15.0)  # T floored at one step
    with pytest.raises(ValueError, match="cost_limit"):
        AbsoluteCostConstraint(-1.0)
    with pytest.raises(ValueError, match="cost_limit"):
        AbsoluteCostConstraint(float(np.nan))


def fisher_like_system(n_params: int = 5000, rank: int = 256, damping: float = 0.1, seed: int = 0):
    """A damped low-rank H = J^T J + damping I with a decaying spectrum (as a policy's Fisher), and its exact inverse."""
    gen = th.Generator().manual_seed(seed)
    scales = 30.0 * th.arange(1, rank + 1, dtype=th.float32) ** -1.0
    jac = th.randn(rank, n_params, generator=gen) * scales[:, None] / n_params**0.5
    jac64 = jac.double()
    inner = damping * th.eye(rank, dtype=th.float64) + jac64 @ jac64.T

    def hvp(v: th.Tensor) -> th.Tensor:
        return jac.T @ (jac @ v) + damping * v

    def exact_solve(v: th.Tensor) -> th.Tensor:  # Woodbury
        v64 = v.double()
        return ((v64 - jac64.T @ th.linalg.solve(inner, jac64 @ v64)) / damping).float()

    return hvp, exact_solve, gen


@pytest.mark.parametrize("norm", [1e-4, 1e-5])
def test_fisher_solve_is_as_accurate_for_a_small_right_hand_side(norm):
    """A rare cost makes |a| small: H^-1 a must not drown in the solver's absolute tolerance and random start."""
    hvp, exact_solve, gen = fisher_like_system()
    direction = th.randn(5000, generator=gen)
    direction /= direction.norm()
    th.manual_seed(0)

    def relative_error(v: th.Tensor) -> float:
        solution = solve_fisher_system(hvp, v, max_iter=15)
        return float((solution - exact_solve(v)).norm() / exact_solve(v).norm())

    unit_error = relative_error(direction)
    assert unit_error < 0.1
    assert relative_error(norm * direction) < 1.5 * unit_error + 1e-3


def test_fisher_solve_of_zero_is_zero():
    hvp, _, _ = fisher_like_system(n_params=50, rank=5)
    assert th.equal(solve_fisher_system(hvp, th.zeros(50)), th.zeros(50))


# ------------------------------------------------------------------ cross-fitting: a known a_bar' H^-1 g_bar
def correlated_scores(gen, n, dim, g_bar, a_bar, rho, sigma_g, sigma_a):
    """Per-sample terms z_i (reward) and y_i (cost) with means g_bar, a_bar and per-coordinate noise correlation rho
    (the per-sample advantages' correlation: a tilted step is a low-reward step when rho < 0)."""
    e = th.randn(n, dim, generator=gen, dtype=th.float64)
    f = th.randn(n, dim, generator=gen, dtype=th.float64)
    z = g_bar + sigma_g * e
    y = a_bar + sigma_a * (rho * e + (1 - rho**2) ** 0.5 * f)
    return z, y


@pytest.mark.parametrize("rho", [-0.8, 0.6])
def test_the_cross_fitted_product_is_unbiased_where_the_in_sample_one_is_off_by_the_predicted_bias(rho):
    """More dimensions than samples (P = 400, n = 200), H = diag(h): E[a' H^-1 g] in sample is
    a_bar' H^-1 g_bar + rho sigma_g sigma_a tr(H^-1) / n; the cross-fitted estimate has no such term."""
    gen = th.Generator().manual_seed(0)
    dim, n, repeats, sigma_g, sigma_a = 400, 200, 300, 1.0, 1.0
    h = 0.5 + th.rand(dim, generator=gen, dtype=th.float64)
    g_bar = 0.05 * th.randn(dim, generator=gen, dtype=th.float64)
    a_bar = 0.05 * th.randn(dim, generator=gen, dtype=th.float64)
    truth = float(th.dot(a_bar, g_bar / h))
    bias = rho * sigma_g * sigma_a * float((1 / h).sum()) / n
    cross_fit, in_sample = [], []
    for _ in range(repeats):
        z, y = correlated_scores(gen, n, dim, g_bar, a_bar, rho, sigma_g, sigma_a)
        half = n // 2
        g_a, g_b, a_a, a_b = z[:half].mean(0), z[half:].mean(0), y[:half].mean(0), y[half:].mean(0)
        cross_fit.append(cross_fitted_product(g_a, g_b, a_a / h, a_b / h))
        in_sample.append(float(th.dot(y.mean(0), z.mean(0) / h)))
    cross_fit, in_sample = np.array(cross_fit), np.array(in_sample)
    se_cf, se_in = cross_fit.std() / repeats**0.5, in_sample.std() / repeats**0.5
    assert abs(bias) > 10 * (se_cf + se_in)  # the bias is far beyond the noise of this check
    assert abs(cross_fit.mean() - truth) < 3 * se_cf
    assert abs(in_sample.mean() - (truth + bias)) < 3 * se_in
    assert np.sign(in_sample.mean() - truth) == np.sign(rho)  # negative: skips projections; positive: over-projects


def test_the_projection_takes_given_estimates_and_lands_on_their_plane():
    _, g, a, x, p = random_problem(3)
    r, s, b = 0.3 * float(th.dot(a, x)) - 0.5, 0.8 * float(th.dot(a, p)), 0.2
    step = trpo_step_size(x, g, TARGET_KL)
    d = pcpo_projection(x, p, g, a, b, TARGET_KL, kind="kl", r=r, s=s)
    violation = predicted_violation(x, g, b, TARGET_KL, r)
    assert violation == pytest.approx(step * r + b) and violation > 0
    th.testing.assert_close(d, step * x - (violation / s) * p)
    # the plane of the estimates: r's prediction of a . d_half, corrected by s's of a . p
    assert step * r - (violation / s) * s + b == pytest.approx(0.0, abs=1e-12)
    assert not projection_is_active(x, g, a, -abs(step * r) - 1.0, TARGET_KL, r=r)
    # a non-positive estimate of s falls back to the in-sample a . p
    fallback = pcpo_projection(x, p, g, a, b, TARGET_KL, r=r, s=-1.0)
    th.testing.assert_close(fallback, step * x - violation / float(th.dot(a, p)) * p)


def test_a_recovery_step_goes_down_the_cost_with_the_kl_asked_for():
    h, _, a, _, p = random_problem(4)
    d = recovery_step(p, a, 0.05)
    assert float(th.dot(a, d)) < 0
    assert quadratic_kl(d, h @ d) == pytest.approx(0.05)
    assert th.equal(recovery_step(th.zeros_like(p), a, 0.05), th.zeros_like(p))


def test_the_halves_keep_trajectories_together():
    from sb3_grcpo.common.buffers import cross_fit_halves

    n_steps = 6
    positions = th.arange(3 * n_steps)  # env * n_steps + step
    by_env = cross_fit_halves(positions, n_steps, n_envs=3)
    assert by_env.tolist() == [True] * n_steps + [False] * 2 * n_steps  # env 0 | envs 1, 2
    in_time = cross_fit_halves(th.arange(n_steps)[th.randperm(n_steps)], n_steps, n_envs=1)
    assert sorted(in_time.tolist()) == [False] * 3 + [True] * 3
    assert cross_fit_halves(th.arange(n_steps), n_steps, n_envs=1).tolist() == [True] * 3 + [False] * 3


def test_gradient_signal_and_noise_splits_s_into_the_true_gradient_and_the_batch_noise():
    """Batches a_j = a_bar + e_j (e_j ~ N(0, sigma^2 I)) with H = I: the signal is |a_bar|^2 = 1 and one batch's
    noise dim sigma^2 = 20; the in-sample s (the diagonal) counts both."""
    gen = np.random.default_rng(0)
    dim, n_batches, variance = 400, 40, 0.05
    a_bar = np.full(dim, 1.0 / np.sqrt(dim))
    gradients = a_bar + gen.normal(0.0, np.sqrt(variance), size=(n_batches, dim))
    products = gradients @ gradients.T  # p_j = a_j
    signal, noise, standard_error = gradient_signal_and_noise(products)
    assert abs(signal - 1.0) < 3 * standard_error
    assert standard_error < 0.5  # the signal is resolved: 1 against a noise of 20 per batch
    assert noise == pytest.approx(dim * variance, rel=0.1)


def test_gradient_signal_and_noise_ignores_neighbouring_batches_that_share_noise():
    """Consecutive batches share half their noise (an episode across the boundary) and there is no signal: pairs
    of neighbours would report the shared noise as signal; pairs two apart do not, within their standard error."""
    gen = np.random.default_rng(1)
    dim, n_batches = 300, 40
    halves = gen.normal(0.0, 0.2, size=(n_batches + 1, dim))
    gradients = halves[:-1] + halves[1:]  # a_bar = 0
    products = gradients @ gradients.T
    signal, _, standard_error = gradient_signal_and_noise(products)
    assert abs(signal) < 3 * standard_error
    neighbours, _, neighbours_se = gradient_signal_and_noise(products, min_gap=1)
    assert neighbours > 3 * neighbours_se  # a neighbour's shared noise (dim * 0.04 = 12 per pair) shows as signal
    with pytest.raises(ValueError, match="too few"):
        gradient_signal_and_noise(products[:4, :4])


def decide(h, g, a, x, b, max_kl=5 * TARGET_KL, **kwargs):
    """constrained_step on a dense problem: H v and H^-1 v exactly."""
    return constrained_step(
        x, g, a, b, lambda v: h @ v, lambda v: th.linalg.solve(h, v), TARGET_KL, max_kl, **kwargs
    )


def plane(a, b, step):
    return float(a @ step) + b


@pytest.mark.parametrize("cross_fitted", [False, True])
def test_a_met_constraint_whose_trpo_step_keeps_it_takes_the_trpo_step_in_the_trust_region(cross_fitted):
    h, g, a, x, _ = random_problem(0)
    trpo = trpo_step_size(x, g, TARGET_KL) * x
    b = -abs(plane(a, 0.0, trpo)) - 1.0  # met, and the TRPO step keeps it met
    decision = decide(h, g, a, x, b, cross_fitted=cross_fitted)
    assert not decision.projected and not decision.recovery and decision.kl_bound == TARGET_KL
    assert th.allclose(decision.step, trpo)
    assert decision.raw_kl == pytest.approx(TARGET_KL)
    assert decision.prediction == pytest.approx(plane(a, b, trpo))


@pytest.mark.parametrize("kind", ["kl", "l2"])
@pytest.mark.parametrize("cross_fitted", [False, True])
def test_a_trpo_step_predicted_to_violate_is_projected_onto_the_plane_either_way(kind, cross_fitted):
    h, g, a, x, _ = random_problem(1)
    trpo = trpo_step_size(x, g, TARGET_KL) * x
    b = 0.02 - plane(a, 0.0, trpo)  # the TRPO step ends at a . d + b = 0.02 > 0
    decision = decide(h, g, a, x, b, max_kl=1e6, kind=kind, cross_fitted=cross_fitted)
    assert decision.projected and decision.kl_bound == 1e6 and decision.prediction == pytest.approx(0.02)
    assert plane(a, b, decision.step) == pytest.approx(0.0, abs=1e-9)


def test_a_violated_constraint_that_the_reward_step_is_predicted_to_restore_is_projected_only_cross_fitted():
    """b > 0 but b + a . d_trpo < 0: PCPO's test (in sample) leaves the TRPO step; cross-fitted, the update is
    projected, its correction sized as if the reward step did not lower the cost: the correction alone restores
    the linearised constraint."""
    h, g, a, x, _ = random_problem(2)
    trpo = trpo_step_size(x, g, TARGET_KL) * x
    if plane(a, 0.0, trpo) > 0:
        a = -a  # the reward step lowers the cost
    b = 0.5 * -plane(a, 0.0, trpo)
    in_sample = decide(h, g, a, x, b, max_kl=1e6)
    assert not in_sample.projected and th.allclose(in_sample.step, trpo)
    cross_fitted = decide(h, g, a, x, b, max_kl=1e6, cross_fitted=True)
    assert cross_fitted.projected and not cross_fitted.recovery
    assert plane(a, b, cross_fitted.step - trpo) == pytest.approx(0.0, abs=1e-9)
    assert plane(a, b, cross_fitted.step) < 0.0


def test_a_recovery_step_goes_down_the_gradient_it_is_given_with_the_trust_regions_kl():
    h, g, a, x, _ = random_problem(3)
    cost_gradient = th.randn(len(a), generator=th.Generator().manual_seed(9), dtype=th.float64)
    decision = decide(h, g, 1e-9 * cost_gradient, x, 0.3, recovery_gradient=cost_gradient)
    assert decision.projected and decision.recovery and not decision.capped_recovery
    expected = recovery_step(th.linalg.solve(h, cost_gradient), cost_gradient, TARGET_KL)
    assert th.allclose(decision.step, expected)
    assert float(cost_gradient @ decision.step) < 0 and decision.raw_kl == pytest.approx(TARGET_KL)


def test_a_correction_beyond_the_cap_becomes_a_recovery_step_of_the_caps_kl_when_cross_fitted():
    h, g, a, x, p = random_problem(4)
    b = 50.0  # far outside: the correction alone is far beyond the cap
    max_kl = 2 * TARGET_KL
    capped = decide(h, g, a, x, b, max_kl=max_kl, cross_fitted=True, p=p)
    assert capped.capped_recovery and capped.recovery
    assert th.allclose(capped.step, recovery_step(p, a, max_kl))
    assert quadratic_kl(capped.step, h @ capped.step) == pytest.approx(max_kl)
    # in sample the whole projected step is scaled to the cap instead
    scaled = decide(h, g, a, x, b, max_kl=max_kl)
    assert scaled.projected and not scaled.capped_recovery and scaled.raw_kl > max_kl
    assert quadratic_kl(scaled.step, h @ scaled.step) == pytest.approx(max_kl)
    unscaled = pcpo_projection(x, p, g, a, b, TARGET_KL)
    assert th.allclose(scaled.step, unscaled * (max_kl / scaled.raw_kl) ** 0.5)


def test_the_halves_mean_of_solves_is_the_solve_of_the_whole_batchs_gradient():
    """H^-1 is linear: the share-weighted mean of the halves' solves is the solve of the halves' share-weighted mean
    (the whole batch's gradient), to float64 rounding with dense solves."""
    gen = th.Generator().manual_seed(4)
    m = th.randn(9, 9, generator=gen, dtype=th.float64)
    h = m @ m.T + 0.1 * th.eye(9, dtype=th.float64)
    a_a, a_b = th.randn(9, generator=gen, dtype=th.float64), th.randn(9, generator=gen, dtype=th.float64)
    for share in (0.5, 0.3):
        whole = th.linalg.solve(h, halves_mean(a_a, a_b, share))
        assert th.allclose(halves_mean(th.linalg.solve(h, a_a), th.linalg.solve(h, a_b), share), whole, rtol=1e-10)
    assert th.equal(halves_mean(a_a, a_b, 0.5), (a_a + a_b) / 2)


def test_pooled_mean_weighs_each_rollout_by_the_decay_to_its_age():
    from sb3_grcpo.common.projection import pooled_mean

    gradients = [th.tensor([1.0]), th.tensor([2.0]), th.tensor([4.0])]
    assert pooled_mean(gradients, 0.5).item() == pytest.approx((1.0 + 0.5 * 2.0 + 0.25 * 4.0) / 1.75)
    assert pooled_mean(gradients[:1], 0.5).item() == 1.0
    assert pooled_mean(gradients, 1.0).item() == pytest.approx(7.0 / 3.0)
