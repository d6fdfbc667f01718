"""The PCPO projection (Yang et al., "Projection-Based Constrained Policy Optimization", ICLR 2020) as pure math."""

import math
from collections.abc import Callable

import torch as th
from sb3_contrib.common.utils import conjugate_gradient_solver

PROJECTIONS = ("kl", "l2")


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


def pcpo_projection(
    x: th.Tensor,
    p: th.Tensor | None,
    g: th.Tensor,
    a: th.Tensor,
    b: float,
    target_kl: float,
    kind: str = "kl",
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
    :return: the parameter change theta_{k+1} - theta_k
    """
    if kind not in PROJECTIONS:
        raise ValueError(f"Unknown projection {kind!r}: use one of {PROJECTIONS}.")
    step = trpo_step_size(x, g, target_kl)
    d_half = step * x
    violation = step * float(th.dot(a, x)) + b
    if violation <= 0.0:
        return d_half
    if kind == "kl":
        if p is None:
            raise ValueError("The KL projection of an active constraint needs p = H^-1 a.")
        s = float(th.dot(a, p))
        return d_half - (violation / s) * p if s > 0.0 else d_half
    aa = float(th.dot(a, a))
    return d_half - (violation / aa) * a if aa > 0.0 else d_half


def projection_is_active(x: th.Tensor, g: th.Tensor, a: th.Tensor, b: float, target_kl: float) -> bool:
    """
    :return: whether the TRPO step violates the linearised constraint (so p = H^-1 a is needed)
    """
    return trpo_step_size(x, g, target_kl) * float(th.dot(a, x)) + b > 0.0


def quadratic_kl(d: th.Tensor, hessian_vector_product_d: th.Tensor) -> float:
    """
    :return: the second-order KL model ``0.5 d^T H d`` of a parameter change d, given H d
    """
    return 0.5 * float(th.dot(d, hessian_vector_product_d))
