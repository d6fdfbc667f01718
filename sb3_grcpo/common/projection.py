"""The PCPO projection (Yang et al., "Projection-Based Constrained Policy Optimization", ICLR 2020) as pure math."""

import math
from collections.abc import Callable
from typing import NamedTuple

import numpy as np
import torch as th
from sb3_contrib.common.utils import conjugate_gradient_solver

PROJECTIONS = ("kl", "l2")
#: How the projection's inner products are estimated: "cross_fit" (default: from two halves of the rollout, each
#: gradient paired with the other half's, so their shared noise cancels; every violated update is projected) or
#: "in_sample" (the papers' and every published PCPO's: the whole rollout's g and a together, with PCPO's test).
PROJECTION_ESTIMATES = ("cross_fit", "in_sample")


def solve_fisher_system(
    hessian_vector_product: Callable[[th.Tensor], th.Tensor], rhs: th.Tensor, max_iter: int = 15
) -> th.Tensor:
    """
    ``H^-1 v`` by sb3-contrib's conjugate gradient, solved for the unit vector ``v / |v|`` and rescaled.

    The solver starts from ``1e-4 * randn`` and stops at an absolute squared residual of 1e-10, so
    for a small right-hand side (a rare cost makes ``|a|`` ~1e-5) its answer is mostly that noise.
    H v is linear in v, so solving for the unit vector and multiplying back by ``|v|`` gives the same
    solution with a tolerance relative to ``|v|``.

    :param hessian_vector_product: v -> H v (H symmetric positive definite, e.g. the damped Fisher)
    :param rhs: v
    :param max_iter: conjugate-gradient iterations
    :return: the approximate solution x of ``H x = v`` (zeros when v is zero or not finite)
    """
    norm = float(th.linalg.vector_norm(rhs))
    if not math.isfinite(norm) or norm == 0.0:
        return th.zeros_like(rhs)
    return norm * conjugate_gradient_solver(hessian_vector_product, rhs / norm, max_iter=max_iter)


def trpo_step_size(x: th.Tensor, g: th.Tensor, target_kl: float) -> float:
    """
    Length of the TRPO step along the natural gradient x = H^-1 g whose quadratic KL model equals
    ``target_kl``: ``sqrt(2 delta / (g . x))``.

    :param x: natural gradient direction H^-1 g
    :param g: gradient of the reward surrogate
    :param target_kl: the trust region delta
    :return: the step size (0.0 when g . x is not positive, i.e. there is nothing to gain)
    """
    q = float(th.dot(g, x))
    if not math.isfinite(q) or q <= 0.0:
        return 0.0
    return math.sqrt(2.0 * target_kl / q)


def cross_fitted_product(u_a: th.Tensor, u_b: th.Tensor, v_a: th.Tensor, v_b: th.Tensor) -> float:
    """
    An estimate of ``u_bar . v_bar`` from two independent halves of a batch: ``(u_A . v_B + u_B . v_A) / 2``.

    The in-sample product ``u . v`` of the whole batch's means carries the samples' shared noise: with per-sample
    terms u_i, v_i (n of them), ``E[u . v] = u_bar . v_bar + tr Cov(u_i, v_i) / n``, a bias of the order of
    ``rho sigma_u sigma_v P / n`` in P dimensions, which sets the sign of ``u . v`` when P exceeds n. Each product
    here pairs two halves whose noise is independent, so it is unbiased.

    With ``v = H^-1 w`` (the same H for both halves) this estimates ``u_bar' H^-1 w_bar``: e.g. r = a' H^-1 g
    from ``(g_A, g_B, p_A, p_B)`` with ``p = H^-1 a``, or s = a' H^-1 a from ``(a_A, a_B, p_A, p_B)``.

    :param u_a: u on half A
    :param u_b: u on half B
    :param v_a: v on half A
    :param v_b: v on half B
    """
    return 0.5 * (float(th.dot(u_a, v_b)) + float(th.dot(u_b, v_a)))


def pooled_mean(gradients: list[th.Tensor], decay: float) -> th.Tensor:
    """
    The weighted mean of per-rollout gradients, newest first, with weights ``decay ** age`` (age 0: the newest):
    the pooled cost gradient of CPO's original code (``batch_aggregate_n``, weights ``0.5 ** age``).

    :param gradients: one gradient per rollout, the current rollout's first
    :param decay: the weight's base, in (0, 1]
    """
    weights = [decay**age for age in range(len(gradients))]
    return sum(w * grad for w, grad in zip(weights, gradients, strict=True)) / sum(weights)


def halves_mean(v_a: th.Tensor, v_b: th.Tensor, share_a: float) -> th.Tensor:
    """
    The whole batch's value of a quantity linear in its gradient, from its two halves: ``share_a * v_A +
    (1 - share_a) * v_B``.

    The whole batch's gradient is that mean of the halves' (each a per-sample mean; ``share_a`` is half A's share
    of the samples), so for ``v = H^-1 w`` with one H for both halves it is the whole batch's ``H^-1 w``: e.g.
    ``p = H^-1 a`` from ``p_A = H^-1 a_A`` and ``p_B = H^-1 a_B``, without a solve of its own. A conjugate gradient
    truncated before it converges is not linear in its right-hand side; its answer is then as far from this mean
    about as far from ``H^-1 w`` as the truncated solve of ``w`` itself.

    :param v_a: v on half A
    :param v_b: v on half B
    :param share_a: half A's share of the samples, in (0, 1)
    """
    return share_a * v_a + (1.0 - share_a) * v_b


def gradient_signal_and_noise(products: np.ndarray, min_gap: int = 2) -> tuple[float, float, float]:
    """
    How much of a gradient estimate is signal: ``a_bar' H^-1 a_bar`` beside the noise of one batch, from K batches'
    gradients ``a_j`` and directions ``p_j = H_j^-1 a_j`` (each batch's own Fisher).

    ``M_ij = a_i . p_j``: the diagonal is the in-sample ``s = a' H^-1 a`` of each batch, whose expectation is the
    signal plus the batch's noise ``tr(H^-1 Cov(a))`` (it falls as one over the batch's samples); an off-diagonal
    term pairs two independent batches, whose noise cancels, so it estimates the signal alone. A batch's share of
    signal is ``signal / s``; with m batches pooled, ``signal / (signal + noise / m)``.

    :param products: the K x K matrix ``M`` of successive batches
    :param min_gap: batches at least this far apart count as independent (2: an episode may run across two
        consecutive batches)
    :return: the signal, one batch's noise, and the signal's standard error (a jackknife that leaves out blocks of
        ``min_gap`` consecutive batches, as the pairs that share a batch, or a neighbour's noise, are correlated)
    """
    n = len(products)
    apart = np.abs(np.subtract.outer(np.arange(n), np.arange(n))) >= min_gap
    if n < 2 * min_gap + 1:
        raise ValueError(f"{n} batches are too few for pairs {min_gap} apart and their standard error: pass more.")
    signal = float(products[apart].mean())
    left_out = []
    for start in range(0, n, min_gap):
        kept = np.ones(n, dtype=bool)
        kept[start : start + min_gap] = False
        left_out.append(products[apart & np.outer(kept, kept)].mean())
    k = len(left_out)
    standard_error = float(np.sqrt((k - 1) / k * np.sum((np.array(left_out) - np.mean(left_out)) ** 2)))
    return signal, float(np.diag(products).mean()) - signal, standard_error


def pcpo_projection(
    x: th.Tensor,
    p: th.Tensor | None,
    g: th.Tensor,
    a: th.Tensor,
    b: float,
    target_kl: float,
    kind: str = "kl",
    r: float | None = None,
    s: float | None = None,
) -> th.Tensor:
    """
    One PCPO update: the TRPO step, then its projection onto the linearised constraint half-space
    ``{d : a . d + b <= 0}``.

    With ``q = g.x``, ``r = a.x``, ``s = a.p`` and ``step = sqrt(2 delta / q)``::

        d_half = step * x                                             (TRPO step)
        KL projection (metric H):  d = d_half - max(0, (step*r + b) / s) * p
        L2 projection (metric I):  d = d_half - max(0, (step*r + b) / (a.a)) * a

    When the TRPO step already satisfies the linearised constraint (``step*r + b <= 0``) it is
    returned unchanged; otherwise the result lies exactly on the plane ``a . d + b = 0``.

    ``a`` and ``b`` must be on one scale: if ``a`` is the gradient of a per-step mean cost surrogate,
    ``b`` is the constraint value per step, e.g. ``(J_c - d) / T`` with T the mean episode length.

    :param x: natural gradient H^-1 g of the reward surrogate
    :param p: H^-1 a (needed for ``kind="kl"`` when the constraint is active; may be None otherwise)
    :param g: gradient of the reward surrogate
    :param a: gradient of the cost surrogate
    :param b: constraint value at the current policy (positive: violated)
    :param target_kl: trust region delta of the TRPO step
    :param kind: "kl" (project in the Fisher metric) or "l2" (Euclidean)
    :param r: the estimate of ``a . x`` that decides the projection and sizes it (None: ``a . x`` itself, the
        in-sample product; :func:`cross_fitted_product` gives an unbiased one)
    :param s: the estimate of the metric's ``a' M^-1 a`` that sizes the correction (``a . p`` for "kl", ``a . a``
        for "l2"; None: in-sample). A non-positive estimate falls back to the in-sample one.
    :return: the parameter change theta_{k+1} - theta_k
    """
    if kind not in PROJECTIONS:
        raise ValueError(f"Unknown projection {kind!r}: use one of {PROJECTIONS}.")
    step = trpo_step_size(x, g, target_kl)
    d_half = step * x
    violation = step * (float(th.dot(a, x)) if r is None else r) + b
    if violation <= 0.0:
        return d_half
    if kind == "kl":
        if p is None:
            raise ValueError("The KL projection of an active constraint needs p = H^-1 a.")
        direction, in_sample = p, float(th.dot(a, p))
    else:
        direction, in_sample = a, float(th.dot(a, a))
    size = s if s is not None and s > 0.0 else in_sample
    return d_half - (violation / size) * direction if size > 0.0 else d_half


def predicted_violation(x: th.Tensor, g: th.Tensor, b: float, target_kl: float, r: float) -> float:
    """
    The linearised constraint after the TRPO step, ``sqrt(2 delta / g.x) r + b`` (> 0: the step violates it).

    :param r: the estimate of ``a . x`` (in-sample, or :func:`cross_fitted_product`)
    """
    return trpo_step_size(x, g, target_kl) * r + b


def projection_is_active(x: th.Tensor, g: th.Tensor, a: th.Tensor, b: float, target_kl: float, r: float | None = None) -> bool:
    """
    :param r: the estimate of ``a . x`` (None: ``a . x`` itself, in-sample)
    :return: whether the TRPO step violates the linearised constraint (so p = H^-1 a is needed)
    """
    return predicted_violation(x, g, b, target_kl, float(th.dot(a, x)) if r is None else r) > 0.0


def recovery_step(p: th.Tensor, a: th.Tensor, kl_bound: float) -> th.Tensor:
    """
    A pure step down the cost in the Fisher metric, ``-sqrt(2 kl_bound / a.p) p`` with ``p = H^-1 a`` (CPO's
    recovery), whose quadratic KL model is ``kl_bound``; zeros when ``a . p`` is not positive.
    """
    s = float(th.dot(a, p))
    return -math.sqrt(2.0 * kl_bound / s) * p if s > 0.0 and math.isfinite(s) else th.zeros_like(p)


def quadratic_kl(d: th.Tensor, hessian_vector_product_d: th.Tensor) -> float:
    """
    :return: the second-order KL model ``0.5 d^T H d`` of a parameter change d, given H d
    """
    return 0.5 * float(th.dot(d, hessian_vector_product_d))


class ConstrainedStep(NamedTuple):
    """
    One update's decision: the parameter change before the line search, and what the line search and the log need.

    :param step: the parameter change theta_{k+1} - theta_k (before backtracking)
    :param kl_bound: the largest KL the line search may take (the trust region, or the cap of a projected step)
    :param projected: the step was projected onto the constraint (or is a recovery step)
    :param recovery: the step is a pure cost-decreasing step (the constraint's own, or the cap's)
    :param capped_recovery: the correction alone exceeded the cap, so a recovery step of the cap's KL was taken
    :param prediction: the linearised constraint after the TRPO step, ``b + sqrt(2 delta / g.x) r``
    :param raw_kl: the quadratic KL of the step before it was scaled to ``kl_bound``
    """

    step: th.Tensor
    kl_bound: float
    projected: bool
    recovery: bool
    capped_recovery: bool
    prediction: float
    raw_kl: float


def constrained_step(
    x: th.Tensor,
    g: th.Tensor,
    a: th.Tensor,
    b: float,
    hessian_vector_product: Callable[[th.Tensor], th.Tensor],
    solve: Callable[[th.Tensor], th.Tensor],
    target_kl: float,
    max_kl: float,
    kind: str = "kl",
    cross_fitted: bool = False,
    r: float | None = None,
    s: float | None = None,
    p: th.Tensor | None = None,
    recovery_gradient: th.Tensor | None = None,
) -> ConstrainedStep:
    """
    The PCPO update's step from its estimates: whether to project, the projection, a recovery step where one is
    due, and the KL cap.

    1. A constraint that asks for recovery (``recovery_gradient`` given: violated where it cannot be linearised) takes
       a pure natural-gradient step down ``recovery_gradient`` of KL ``target_kl`` (:func:`recovery_step`).
    2. Otherwise the TRPO step is projected (:func:`pcpo_projection`) when its predicted constraint
       ``b + step * r`` is positive (PCPO's test) or, with ``cross_fitted``, whenever ``b > 0``: the cross-fitted
       prediction is unbiased, but where one rollout does not resolve the cost gradient it is mostly noise, so every
       violated update is acted on, its correction sized as if the reward step did not lower the cost
       (``r`` counted only where positive).
    3. A projected step may take ``max_kl``, an unprojected one ``target_kl``. With ``cross_fitted``, a correction
       whose KL alone exceeds the cap becomes a recovery step of the cap's KL (CPO's), as shrinking the whole step
       would shrink the correction with it and leave the constraint violated. A step whose quadratic KL
       exceeds its bound is then scaled to it.

    :param x: H^-1 g
    :param g: the reward surrogate's gradient
    :param a: the linearised constraint's gradient (the cost gradient times the constraint's factor)
    :param b: the constraint at the current policy (positive: violated)
    :param hessian_vector_product: v -> H v
    :param solve: v -> H^-1 v (for p = H^-1 a when it is needed and not given)
    :param target_kl: delta, the trust region of the TRPO step
    :param max_kl: the cap on the KL of a projected step (>= target_kl)
    :param kind: the projection's metric, "kl" or "l2"
    :param cross_fitted: whether r and s are the cross-fitted estimates (see 2. and 3.)
    :param r: the estimate of ``a . x`` (None: in sample)
    :param s: the estimate of ``a' M^-1 a`` that sizes the correction (None: in sample)
    :param p: H^-1 a where it is already solved (None: solved when needed)
    :param recovery_gradient: the cost gradient to recover along (None: no recovery asked for)
    :return: the step and its decision
    """
    r_estimate = float(th.dot(a, x)) if r is None else r
    prediction = predicted_violation(x, g, b, target_kl, r_estimate)
    recovery = recovery_gradient is not None
    projected = recovery or prediction > 0.0 or (cross_fitted and b > 0.0)
    capped_recovery = False
    if recovery:
        assert recovery_gradient is not None
        step = recovery_step(solve(recovery_gradient), recovery_gradient, target_kl)
    else:
        if p is None and projected and kind == "kl":
            p = solve(a)
        r_used = max(r_estimate, 0.0) if cross_fitted and b > 0.0 else r_estimate
        step = pcpo_projection(x, p, g, a, b, target_kl, kind=kind, r=r_used, s=s)
    kl_bound = max_kl if projected else target_kl
    if projected and not recovery and cross_fitted and p is not None:
        correction = step - trpo_step_size(x, g, target_kl) * x
        if quadratic_kl(correction, hessian_vector_product(correction)) > kl_bound:
            step, capped_recovery = recovery_step(p, a, kl_bound), True
    raw_kl = quadratic_kl(step, hessian_vector_product(step))
    if raw_kl > kl_bound:
        step = step * math.sqrt(kl_bound / raw_kl)
    return ConstrainedStep(step, kl_bound, projected, recovery or capped_recovery, capped_recovery, prediction, raw_kl)
