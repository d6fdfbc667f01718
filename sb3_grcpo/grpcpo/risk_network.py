"""
GRPCPO's generalized risk network (paper section IV.B-C): rank labels (eq. 12), the risk network
h_psi (eq. 10-11) and its full-batch fit (eq. 13). The adaptive threshold (eq. 15) and the constraint
that uses h_psi are in :mod:`sb3_grcpo.grpcpo.risk_constraint`, its plot in :mod:`sb3_grcpo.grpcpo.risk_plot`.

Pure math on torch and numpy: nothing here knows about environments or SB3 algorithms.

Symbols: J_i the undiscounted episode cost of the i-th reference episode, mu_ref / sigma_ref their
mean and standard deviation (eq. 8), C~ = (J - mu_ref) / sigma_ref the normalised cost (eq. 9),
m the morphology descriptor (the leg scale), p_hat = h_psi(C~, mu_ref, sigma_ref, m) the risk
percentile, delta_t the allowed percentile at update t.
"""

import math
import time
import warnings
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
import torch as th
import torch.nn.functional as F
from torch import nn

__all__ = ["GeneralizedRiskNetwork", "RiskFitResult", "fit_risk_network", "rank_labels"]


def rank_labels(normalized_costs: np.ndarray | Sequence[float]) -> np.ndarray:
    """
    Rank labels of eq. 12: ``y_i = |{j : C~_j < C~_i}| / (N - 1)``.

    The count is of *strictly* smaller costs, so tied costs share the lowest rank of their group
    (e.g. costs ``[0, 0, 1]`` give ``[0, 0, 1]``, and ``[0, 1, 1]`` give ``[0, 0.5, 0.5]``). Integer
    episode costs tie often; with ties the largest label is below 1.

    :param normalized_costs: the normalised reference costs C~_i (any affine increasing transform of
        the raw costs gives the same labels), shape (N,)
    :return: the labels y_i in [0, 1], shape (N,), float64
    """
    costs = np.asarray(normalized_costs, dtype=np.float64)
    if costs.ndim != 1:
        raise ValueError(f"rank_labels expects a 1-D array of costs, got shape {costs.shape}: flatten it first.")
    if costs.shape[0] < 2:
        raise ValueError(f"rank_labels needs N >= 2 costs (eq. 12 divides by N - 1), got N = {costs.shape[0]}.")
    if not np.all(np.isfinite(costs)):
        raise ValueError("rank_labels got a non-finite cost (nan or inf): check the reference episode costs.")
    sorted_costs = np.sort(costs)
    # searchsorted(side="left") counts the elements strictly smaller than each cost.
    n_smaller = np.searchsorted(sorted_costs, costs, side="left")
    return n_smaller.astype(np.float64) / (costs.shape[0] - 1)


def _inverse_softplus(value: th.Tensor) -> th.Tensor:
    """The x with softplus(x) = value (value > 0)."""
    return value + th.log(-th.expm1(-value))


class GeneralizedRiskNetwork(nn.Module):
    """
    The generalized risk network h_psi (eq. 10-11):
    ``p_hat = sigmoid(W_3 tanh(W_2 tanh(W_1 x + b_1) + b_2) + b_3)``, ``x = [C~, mu_ref, sigma_ref, m]``.

    With the default ``net_arch=(32, 32)`` it has exactly 1,249 parameters: 4*32+32 + 32*32+32 + 32+1.
    (The paper states 1,217, which is the count for 3 inputs; eq. 10 lists four.)

    Monotone non-decreasing in C~ by construction: every weight on a path from C~ to the output is
    the softplus of a free parameter (the C~ column of W_1, all of W_2 and W_3), so it is positive;
    tanh and sigmoid are increasing. The W_1 columns of the context inputs (mu_ref, sigma_ref, m) and
    all biases are free. Hence h_psi^-1 (:meth:`inverse`) exists, and eq. 14's feasible set
    ``h_psi(C~) <= delta`` is exactly ``J_c <= mu_ref + sigma_ref * h_psi^-1(delta)``.

    For one target, mu_ref, sigma_ref and m are constants of the fit (every sample shares them), so
    the network is in effect a smooth empirical CDF of the reference costs in normalised units; the
    context inputs only act as a learned bias of the first layer.

    Input conditioning (inside :meth:`forward`, so that tanh does not saturate when mu_ref and
    sigma_ref are ~100): the network sees ``[cost_input_scale * C~, symlog(mu_ref), log1p(sigma_ref), m]``
    with ``symlog(v) = sign(v) log1p(|v|)``. The C~ scale (3 by default) lets the first layer's
    transitions be as steep as an empirical CDF of ~30 samples needs, within the fit's Adam steps.

    The reference statistics of the fit (mu_ref, sigma_ref, m) are registered buffers, saved in the
    ``state_dict`` beside the weights; :meth:`risk_percentile`, :meth:`cost_quantile` and
    :meth:`risk_gradient` use them to work on raw episode costs.

    :param net_arch: hidden layer sizes (the paper's [32, 32])
    :param cost_input_scale: factor on C~ before the first layer (> 0)
    """

    n_inputs = 4

    def __init__(self, net_arch: Sequence[int] = (32, 32), cost_input_scale: float = 3.0):
        super().__init__()
        net_arch = [int(size) for size in net_arch]
        if len(net_arch) == 0 or any(size < 1 for size in net_arch):
            raise ValueError(f"net_arch must list at least one positive layer size, got {net_arch}.")
        if not (math.isfinite(cost_input_scale) and cost_input_scale > 0):
            raise ValueError(f"cost_input_scale must be a positive number, got {cost_input_scale}.")
        self.net_arch = net_arch
        self.cost_input_scale = float(cost_input_scale)
        sizes = [self.n_inputs, *net_arch, 1]
        self.layers = nn.ModuleList(nn.Linear(n_in, n_out) for n_in, n_out in zip(sizes[:-1], sizes[1:], strict=True))
        self._init_monotone_weights()
        self.register_buffer("mu_ref", th.tensor(0.0))
        self.register_buffer("sigma_ref", th.tensor(1.0))
        self.register_buffer("leg_scale", th.tensor(1.0))
        self.register_buffer("is_fitted", th.tensor(False))

    def _init_monotone_weights(self) -> None:
        # Effective (positive) weights, stored as their softplus preimage: the C~ column of W_1 in
        # U(0.5, 2) (times cost_input_scale: first-layer slopes of 1.5-6 per sigma_ref), the later
        # layers in U(0, 2 / sqrt(fan_in)). (Other ranges tried, 1-3 and 1 / sqrt(fan_in), fitted no faster.)
        with th.no_grad():
            first = self.layers[0]
            first.weight[:, 0].copy_(_inverse_softplus(th.empty(first.out_features).uniform_(0.5, 2.0)))
            for layer in self.layers[1:]:
                bound = 2.0 / math.sqrt(layer.in_features)
                layer.weight.copy_(_inverse_softplus(th.empty_like(layer.weight).uniform_(1e-3, bound)))

    # ------------------------------------------------------------------ the map
    def effective_weights(self) -> list[th.Tensor]:
        """The weight matrices W_1, W_2, ... of eq. 11 as used (softplus applied on the C~ paths)."""
        first = self.layers[0].weight
        weights = [th.cat([F.softplus(first[:, :1]), first[:, 1:]], dim=1)]
        weights += [F.softplus(layer.weight) for layer in self.layers[1:]]
        return weights

    def condition_inputs(self, x: th.Tensor) -> th.Tensor:
        """``[C~, mu, sigma, m] -> [cost_input_scale * C~, symlog(mu), log1p(sigma), m]`` (the first layer's input)."""
        if x.ndim != 2 or x.shape[1] != self.n_inputs:
            raise ValueError(f"h_psi expects inputs of shape (N, 4) = [C~, mu_ref, sigma_ref, m], got {tuple(x.shape)}.")
        mu = x[:, 1:2]
        return th.cat(
            [
                self.cost_input_scale * x[:, 0:1],
                th.sign(mu) * th.log1p(mu.abs()),
                th.log1p(x[:, 2:3].clamp(min=0.0)),
                x[:, 3:4],
            ],
            dim=1,
        )

    def _forward_conditioned(self, features: th.Tensor) -> th.Tensor:
        hidden = features
        weights = self.effective_weights()
        for weight, layer in zip(weights[:-1], self.layers[:-1], strict=True):
            hidden = th.tanh(F.linear(hidden, weight, layer.bias))
        return th.sigmoid(F.linear(hidden, weights[-1], self.layers[-1].bias))

    def forward(self, x: th.Tensor) -> th.Tensor:
        """
        :param x: rows ``[C~, mu_ref, sigma_ref, m]``, shape (N, 4)
        :return: the risk percentiles p_hat in [0, 1], shape (N, 1)
        """
        return self._forward_conditioned(self.condition_inputs(x))

    # ------------------------------------------------------------------ on raw costs
    def _check_fitted(self) -> None:
        if not bool(self.is_fitted):
            raise RuntimeError(
                "This GeneralizedRiskNetwork has no reference statistics yet: fit it with "
                "fit_risk_network(network, episode_costs, leg_scale) (Phase 1) or load a fitted state_dict."
            )

    def _inputs_from_normalized(self, normalized_costs: th.Tensor) -> th.Tensor:
        ones = th.ones_like(normalized_costs)
        return th.stack([normalized_costs, ones * self.mu_ref, ones * self.sigma_ref, ones * self.leg_scale], dim=1)

    def _tensor(self, values: float | np.ndarray | Sequence[float]) -> th.Tensor:
        return th.as_tensor(np.asarray(values, dtype=np.float64), dtype=self.mu_ref.dtype, device=self.mu_ref.device)

    def normalize_cost(self, cost: float | np.ndarray) -> np.ndarray | float:
        """C~ = (J_c - mu_ref) / sigma_ref (eq. 9) with the fitted statistics."""
        return (cost - float(self.mu_ref)) / float(self.sigma_ref)

    def percentiles_of_normalized(self, normalized_costs: np.ndarray | Sequence[float]) -> np.ndarray:
        """h_psi(C~, mu_ref, sigma_ref, m) for an array of normalised costs, with the stored context."""
        with th.no_grad():
            costs = self._tensor(normalized_costs).reshape(-1)
            return self(self._inputs_from_normalized(costs)).reshape(-1).cpu().numpy().astype(np.float64)

    def risk_percentiles(self, episode_costs: np.ndarray | Sequence[float]) -> np.ndarray:
        """p_hat for an array of raw episode costs J_c (vectorised :meth:`risk_percentile`)."""
        self._check_fitted()
        return self.percentiles_of_normalized(self.normalize_cost(np.asarray(episode_costs, dtype=np.float64)))

    def risk_percentile(self, cost: float) -> float:
        """
        p_hat = h_psi((J_c - mu_ref) / sigma_ref, mu_ref, sigma_ref, m) for one raw episode cost.

        :param cost: J_c, in the units h_psi was fitted on (an undiscounted episode cost or a cost rate)
        :return: the risk percentile in [0, 1]
        """
        return float(self.risk_percentiles([float(cost)])[0])

    def risk_gradient(self, cost: float) -> float:
        """
        d p_hat / d J_c = h_psi'(C~) / sigma_ref at ``cost``, by autograd (the factor of
        the "chain" linearisation).

        :param cost: J_c
        :return: the slope of the risk percentile per unit of episode cost (>= 0)
        """
        self._check_fitted()
        with th.enable_grad():
            cost = self._tensor([float(cost)]).requires_grad_(True)
            normalized = (cost - self.mu_ref) / self.sigma_ref
            percentile = self(self._inputs_from_normalized(normalized)).sum()
            (gradient,) = th.autograd.grad(percentile, cost)
        return float(gradient.item())

    def percentile_range(self, bracket_limit: float = 1e3) -> tuple[float, float]:
        """The values of h_psi at C~ = -bracket_limit and +bracket_limit (the reach of :meth:`inverse`)."""
        low, high = self.percentiles_of_normalized([-bracket_limit, bracket_limit])
        return float(low), float(high)

    def inverse_checked(
        self, percentile: float, bracket_limit: float = 1e3, xtol: float = 1e-6, max_iterations: int = 200
    ) -> tuple[float, bool]:
        """
        h_psi^-1 in normalised-cost units, by bisection on the monotone map: the largest C~ with
        ``h_psi(C~) <= percentile`` (the edge of eq. 14's feasible set; where h_psi is strictly
        increasing, the C~ with ``h_psi(C~) = percentile``).

        The bracket starts at [-1, 1] and doubles until it holds the answer or reaches
        +-``bracket_limit``. Where the percentile is outside the map's range, the bracket end is
        returned with ``in_range=False``: ``-bracket_limit`` when even the smallest cost is above the
        percentile (eq. 14 cannot be met), ``+bracket_limit`` when every cost meets it.

        :param percentile: delta in [0, 1]
        :param bracket_limit: largest ``|C~|`` searched
        :param xtol: bracket width (relative to ``max(1, |C~|)``) at which bisection stops
        :param max_iterations: bisection steps at most
        :return: (C~, in_range)
        """
        if not (0.0 <= percentile <= 1.0):
            raise ValueError(f"A risk percentile must lie in [0, 1], got {percentile}.")
        if not bracket_limit >= 1.0:
            raise ValueError(f"bracket_limit must be >= 1 (normalised-cost units), got {bracket_limit}.")

        def h(value: float) -> float:
            return float(self.percentiles_of_normalized([value])[0])

        low, high = -1.0, 1.0
        while h(low) > percentile:
            if low <= -bracket_limit:
                return -float(bracket_limit), False
            low = max(2.0 * low, -bracket_limit)
        while h(high) <= percentile:
            if high >= bracket_limit:
                return float(bracket_limit), False
            high = min(2.0 * high, bracket_limit)
        # Invariant: h(low) <= percentile < h(high).
        for _ in range(max_iterations):
            if high - low <= xtol * max(1.0, abs(low)):
                break
            middle = 0.5 * (low + high)
            if middle in (low, high):
                break
            if h(middle) <= percentile:
                low = middle
            else:
                high = middle
        return low, True

    def inverse(self, percentile: float, bracket_limit: float = 1e3) -> float:
        """
        h_psi^-1(percentile) in normalised-cost units (see :meth:`inverse_checked`); warns when the
        percentile lies outside the map's range and the bracket end is returned.

        :param percentile: delta in [0, 1]
        :param bracket_limit: largest ``|C~|`` searched
        :return: the normalised cost C~
        """
        normalized_cost, in_range = self.inverse_checked(percentile, bracket_limit=bracket_limit)
        if not in_range:
            low, high = self.percentile_range(bracket_limit)
            warnings.warn(
                f"Risk percentile {percentile} lies outside h_psi's range [{low:.4g}, {high:.4g}]: "
                f"returning the bracket end C~ = {normalized_cost:g}. A delta this extreme has no cost "
                "limit inside the reference distribution; move delta_min/delta_max inside that range.",
                RuntimeWarning,
                stacklevel=2,
            )
        return normalized_cost

    def cost_quantile(self, percentile: float) -> float:
        """
        The episode-cost limit a percentile stands for: ``d = mu_ref + sigma_ref * h_psi^-1(percentile)``.

        :param percentile: delta in [0, 1]
        :return: the raw episode cost d
        """
        self._check_fitted()
        return float(self.mu_ref) + float(self.sigma_ref) * self.inverse(percentile)


@dataclass
class RiskFitResult:
    """
    What :func:`fit_risk_network` measured and reached.

    :param mu_ref: mean reference episode cost (eq. 8)
    :param sigma_ref: their standard deviation (eq. 8, ddof = 0), floored at ``min_sigma``
    :param median: median reference episode cost
    :param labels: the rank labels y_i (eq. 12)
    :param iterations: Adam steps taken
    :param final_loss: MSE of eq. 13 at the returned weights
    :param max_error: ``max_i |h_psi(C~_i) - y_i|`` at the returned weights
    :param converged: whether ``max_error`` reached the requested bound
    :param sigma_floored: whether sigma_ref was floored (near-identical reference costs)
    :param episode_costs: the raw reference costs J_i
    :param normalized_costs: C~_i (eq. 9)
    :param leg_scale: the morphology descriptor m
    :param fit_seconds: wall time of the optimisation loop
    """

    mu_ref: float
    sigma_ref: float
    median: float
    labels: np.ndarray
    iterations: int
    final_loss: float
    max_error: float
    converged: bool
    sigma_floored: bool
    episode_costs: np.ndarray
    normalized_costs: np.ndarray
    leg_scale: float
    fit_seconds: float


def _init_first_layer_biases(network: GeneralizedRiskNetwork, features: th.Tensor) -> None:
    """Place the first layer's tanh transitions at the quantiles of the (scaled) reference costs."""
    with th.no_grad():
        first = network.layers[0]
        weight = network.effective_weights()[0]
        scaled_costs = features[:, 0]
        levels = th.linspace(0.0, 1.0, first.out_features, dtype=scaled_costs.dtype, device=scaled_costs.device)
        centres = th.quantile(scaled_costs, levels)
        context = features[0, 1:]
        first.bias.copy_(-weight[:, 0] * centres - weight[:, 1:] @ context)


def fit_risk_network(
    network: GeneralizedRiskNetwork,
    episode_costs: np.ndarray | Sequence[float],
    leg_scale: float,
    lr: float = 1e-3,
    max_error: float = 0.05,
    max_iterations: int = 20_000,
    min_sigma: float = 1e-3,
    data_init: bool = True,
) -> RiskFitResult:
    """
    Phase 1, steps 2-4: reference statistics, rank labels and the fit of h_psi (eq. 8, 9, 12, 13).

    ``mu_ref = mean(J)``, ``sigma_ref = std(J)`` with ddof = 0 (the standard deviation of the
    empirical reference distribution), floored at ``min_sigma`` with a warning when the reference
    costs are (nearly) identical, e.g. all 0. ``C~_i = (J_i - mu_ref) / sigma_ref``, labels by
    :func:`rank_labels`. Then full-batch MSE (eq. 13) with Adam until ``max_i |h_psi(C~_i) - y_i|``
    is at most ``max_error`` (checked at every step, on the forward pass the step needs anyway);
    warns when ``max_iterations`` pass first. (The paper's 100 iterations leave a max error of ~0.23,
    which moves what delta means.) The statistics are stored in the network's buffers and the
    network is frozen (``requires_grad=False``, eval mode). Deterministic given the torch seed.

    :param network: h_psi to fit (its weights are updated in place)
    :param episode_costs: J_i, the undiscounted episode costs of the reference rollouts, shape (N,), N >= 2
    :param leg_scale: m, the morphology descriptor of the target body
    :param lr: Adam learning rate (the paper's 1e-3)
    :param max_error: stop once the max absolute error against the labels is at most this
    :param max_iterations: Adam steps at most
    :param min_sigma: floor of sigma_ref
    :param data_init: first place the first layer's transitions at the quantiles of C~ (faster, more
        reliable fits); False keeps the network's current biases
    :return: the statistics and the fit's outcome
    """
    costs = np.asarray(episode_costs, dtype=np.float64).reshape(-1)
    if costs.shape[0] < 2:
        raise ValueError(
            f"fit_risk_network needs at least 2 reference episode costs, got {costs.shape[0]}: raise n_reference_episodes."
        )
    if not np.all(np.isfinite(costs)):
        raise ValueError("fit_risk_network got a non-finite reference episode cost: check the env's info['cost'].")
    if not math.isfinite(float(leg_scale)):
        raise ValueError(f"leg_scale (the morphology descriptor m) must be finite, got {leg_scale}.")
    if not (lr > 0 and 0 < max_error < 1 and max_iterations >= 1 and min_sigma > 0):
        raise ValueError(
            f"Bad fit settings lr={lr}, max_error={max_error}, max_iterations={max_iterations}, min_sigma={min_sigma}: "
            "use lr > 0, 0 < max_error < 1, max_iterations >= 1, min_sigma > 0."
        )

    mu_ref = float(np.mean(costs))
    sigma_raw = float(np.std(costs))
    sigma_floored = not sigma_raw >= min_sigma
    sigma_ref = float(min_sigma) if sigma_floored else sigma_raw
    if sigma_floored:
        warnings.warn(
            f"The reference costs are (nearly) identical (std {sigma_raw:.3g}, mean {mu_ref:.4g}; e.g. a source that "
            f"never incurs cost on this body): sigma_ref is floored at {min_sigma:g} (with GRPCPO's reference measured "
            "per rollout: one cost unit per rollout, the estimator's resolution), so the limits mean \"no worse than "
            'the reference policy", within about that resolution, and the risk percentile reacts to any cost change.',
            RuntimeWarning,
            stacklevel=2,
        )
    normalized = (costs - mu_ref) / sigma_ref
    labels = rank_labels(normalized)

    dtype = network.mu_ref.dtype
    device = network.mu_ref.device
    with th.no_grad():
        network.mu_ref.fill_(mu_ref)
        network.sigma_ref.fill_(sigma_ref)
        network.leg_scale.fill_(float(leg_scale))
        network.is_fitted.fill_(True)
    network.requires_grad_(True)
    inputs = th.as_tensor(
        np.stack(
            [normalized, np.full_like(costs, mu_ref), np.full_like(costs, sigma_ref), np.full_like(costs, float(leg_scale))],
            axis=1,
        ),
        dtype=dtype,
        device=device,
    )
    features = network.condition_inputs(inputs).detach()
    label_tensor = th.as_tensor(labels, dtype=dtype, device=device)
    if data_init:
        _init_first_layer_biases(network, features)

    parameters = list(network.parameters())
    optimizer = th.optim.Adam(parameters, lr=lr, fused=True)  # fused: ~3x faster per step for a network this small
    start = time.perf_counter()
    iterations = 0
    while True:
        predictions = network._forward_conditioned(features).reshape(-1)
        residual = predictions - label_tensor
        loss = (residual * residual).mean()
        error = float(residual.detach().abs().max())
        if error <= max_error or iterations >= max_iterations:
            break
        optimizer.zero_grad()
        loss.backward()
        optimizer.step()
        iterations += 1
    fit_seconds = time.perf_counter() - start
    for parameter in parameters:
        parameter.grad = None
    network.requires_grad_(False)
    network.eval()

    converged = error <= max_error
    if not converged:
        warnings.warn(
            f"h_psi reached a max error of {error:.3f} against the rank labels after {iterations} iterations "
            f"(asked for {max_error}): the cost limits delta stands for are off by up to that much in percentile. "
            "Raise max_iterations, or use more reference episodes (clusters of nearly equal costs with "
            "different ranks need very steep fits).",
            RuntimeWarning,
            stacklevel=2,
        )
    return RiskFitResult(
        mu_ref=mu_ref,
        sigma_ref=sigma_ref,
        median=float(np.median(costs)),
        labels=labels,
        iterations=iterations,
        final_loss=float(loss.detach()),
        max_error=error,
        converged=converged,
        sigma_floored=sigma_floored,
        episode_costs=costs,
        normalized_costs=normalized,
        leg_scale=float(leg_scale),
        fit_seconds=fit_seconds,
    )
