"""The risk map of GRPCPO: rank labels (eq. 12), h_psi (eq. 11), its fit (eq. 13), eq. 15."""

import copy
import math
import warnings
from statistics import NormalDist

import numpy as np
import pytest
import torch as th

from sb3_grcpo.grpcpo.risk_constraint import adaptive_threshold_update, validate_threshold_bounds
from sb3_grcpo.grpcpo.risk_network import GeneralizedRiskNetwork, fit_risk_network, rank_labels
from sb3_grcpo.grpcpo.risk_plot import plot_risk_map


def _skewed(rng: np.random.Generator) -> np.ndarray:
    return rng.lognormal(3.0, 1.0, size=30)  # long right tail, like the measured Hopper costs


def _tied_integers(rng: np.random.Generator) -> np.ndarray:
    return rng.integers(0, 6, size=30).astype(np.float64)  # ~5 episodes share each value


def _bimodal(rng: np.random.Generator) -> np.ndarray:
    return np.concatenate([rng.normal(10.0, 1.0, 15), rng.normal(50.0, 3.0, 15)])


SAMPLES = {"skewed": _skewed, "tied_integers": _tied_integers, "bimodal": _bimodal}
# The seed of each kind's sample (fixed so the suite stays fast: the fit takes 300-5,000 steps by sample).
SAMPLE_SEEDS = {"skewed": 7, "tied_integers": 7, "bimodal": 5}
_FITTED: dict = {}


def _fitted(kind: str):
    """One fit per sample kind, shared by the tests that only read the fitted network (copy to modify)."""
    if kind not in _FITTED:
        costs = SAMPLES[kind](np.random.default_rng(SAMPLE_SEEDS[kind]))
        network, result = _fit(costs, seed=0, leg_scale=1.2)
        _FITTED[kind] = (network, result, costs)
    return _FITTED[kind]


def _fit(costs: np.ndarray, seed: int = 0, leg_scale: float = 1.0, **kwargs):
    th.manual_seed(seed)
    network = GeneralizedRiskNetwork()
    result = fit_risk_network(network, costs, leg_scale, **kwargs)
    return network, result


def _assert_monotone(network: GeneralizedRiskNetwork, context: tuple[float, float, float], low=-50.0, high=50.0) -> None:
    grid = th.linspace(low, high, 20_001, dtype=network.mu_ref.dtype)
    ones = th.ones_like(grid)
    inputs = th.stack([grid, ones * context[0], ones * context[1], ones * context[2]], dim=1)
    with th.no_grad():
        values = network(inputs).reshape(-1)
    assert th.all(values[1:] >= values[:-1]), "h_psi decreased somewhere in C~"


# ---------------------------------------------------------------- eq. 12
def test_rank_labels_by_hand():
    np.testing.assert_array_equal(rank_labels([3.0, 1.0, 2.0]), [1.0, 0.0, 0.5])
    np.testing.assert_array_equal(rank_labels([-0.5, 0.5]), [0.0, 1.0])
    # Ties take the lowest rank of their group (count of strictly smaller costs).
    np.testing.assert_array_equal(rank_labels([0.0, 0.0, 1.0]), [0.0, 0.0, 1.0])
    np.testing.assert_array_equal(rank_labels([0.0, 1.0, 1.0]), [0.0, 0.5, 0.5])
    np.testing.assert_array_equal(rank_labels([2.0, 2.0, 2.0, 2.0]), [0.0, 0.0, 0.0, 0.0])
    np.testing.assert_allclose(rank_labels([5, 1, 5, 3, 1]), np.array([3, 0, 3, 2, 0]) / 4)


def test_rank_labels_reject_bad_input():
    with pytest.raises(ValueError, match="N >= 2"):
        rank_labels([1.0])
    with pytest.raises(ValueError, match="1-D"):
        rank_labels(np.zeros((3, 2)))
    with pytest.raises(ValueError, match="non-finite"):
        rank_labels([1.0, float("nan")])


# ---------------------------------------------------------------- h_psi
def test_parameter_count_is_1249():
    network = GeneralizedRiskNetwork()
    assert sum(parameter.numel() for parameter in network.parameters()) == 1249
    # 3 inputs would give the paper's 1,217: the difference is one 32-wide input column.
    assert 1249 - 32 == 1217


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_monotone_in_cost_for_random_weights(seed):
    th.manual_seed(seed)
    network = GeneralizedRiskNetwork()
    _assert_monotone(network, (25.0, 10.0, 1.0))
    # Far from the init too: scramble every raw parameter, including the C~ paths.
    with th.no_grad():
        for parameter in network.parameters():
            parameter.copy_(3.0 * th.randn_like(parameter))
    _assert_monotone(network, (150.0, 80.0, 0.8))
    # And the slope is non-negative at random points (autograd through the conditioning).
    inputs = th.randn(256, 4) * th.tensor([3.0, 50.0, 30.0, 0.3]) + th.tensor([0.0, 50.0, 40.0, 1.0])
    inputs.requires_grad_(True)
    (gradient,) = th.autograd.grad(network(inputs).sum(), inputs)
    assert th.all(gradient[:, 0] >= 0)


def test_inputs_are_conditioned_against_saturation():
    network = GeneralizedRiskNetwork()
    features = network.condition_inputs(th.tensor([[0.5, 100.0, 120.0, 1.2], [0.0, -30.0, 0.0, 0.8]]))
    np.testing.assert_allclose(features[0].numpy(), [1.5, math.log1p(100.0), math.log1p(120.0), 1.2], rtol=1e-6)
    np.testing.assert_allclose(features[1].numpy(), [0.0, -math.log1p(30.0), 0.0, 0.8], rtol=1e-6)
    with pytest.raises(ValueError, match=r"\(N, 4\)"):
        network(th.zeros(3, 3))


# ---------------------------------------------------------------- eq. 13 fit
@pytest.mark.parametrize("kind", sorted(SAMPLES))
def test_fit_reaches_labels_and_tracks_empirical_cdf(kind):
    network, result, costs = _fitted(kind)
    n_costs = costs.shape[0]

    assert result.converged and result.max_error <= 0.05
    assert result.mu_ref == pytest.approx(np.mean(costs))
    assert result.sigma_ref == pytest.approx(np.std(costs))  # ddof = 0
    assert result.median == pytest.approx(np.median(costs))
    np.testing.assert_array_equal(result.labels, rank_labels(costs))
    assert result.leg_scale == 1.2 and float(network.leg_scale) == pytest.approx(1.2)
    # Recomputed independently of the fit loop: h_psi on the raw costs vs the labels.
    assert np.max(np.abs(network.risk_percentiles(costs) - result.labels)) <= 0.05 + 1e-6
    # Tied costs get one percentile.
    for value in np.unique(costs):
        assert np.ptp(network.risk_percentiles(costs[costs == value])) <= 1e-6

    # Smooth empirical CDF: within [min, max] of the samples, |h - F_N| <= 0.05 + 1/(N-1) + the largest
    # tie group's share (F_N jumps by k/N over a tie group of k while the labels do not).
    grid = np.linspace(costs.min(), costs.max(), 2_000)
    ecdf = np.searchsorted(np.sort(costs), grid, side="right") / n_costs
    _, tie_counts = np.unique(costs, return_counts=True)
    tolerance = 0.05 + 1.0 / (n_costs - 1) + (tie_counts.max() - 1) / n_costs
    assert np.max(np.abs(network.risk_percentiles(grid) - ecdf)) <= tolerance + 1e-6

    # Still monotone after the fit, frozen, in eval mode.
    _assert_monotone(network, (result.mu_ref, result.sigma_ref, 1.2))
    assert not any(parameter.requires_grad for parameter in network.parameters())
    assert not network.training


def test_fit_is_deterministic_given_the_seed():
    costs = _tied_integers(np.random.default_rng(3))
    first, result_first = _fit(costs, seed=5)
    second, result_second = _fit(costs, seed=5)
    assert result_first.iterations == result_second.iterations
    for key, value in first.state_dict().items():
        assert th.equal(value, second.state_dict()[key]), key


def test_fit_warns_when_not_converged():
    costs = _bimodal(np.random.default_rng(0))
    with pytest.warns(RuntimeWarning, match="max error"):
        _, result = _fit(costs, max_iterations=5)
    assert not result.converged and result.iterations == 5 and result.max_error > 0.05


def test_sigma_is_floored_on_identical_costs():
    with pytest.warns(RuntimeWarning, match="floored"):
        network, result = _fit(np.zeros(10), min_sigma=1e-3)
    assert result.sigma_floored and result.sigma_ref == 1e-3 and result.mu_ref == 0.0
    np.testing.assert_array_equal(result.labels, np.zeros(10))
    assert result.converged
    assert network.risk_percentile(0.0) <= 0.05
    # Any cost above the (all-zero) reference is near the top percentile.
    assert network.risk_percentile(1.0) > 0.9


def test_fit_rejects_bad_input():
    network = GeneralizedRiskNetwork()
    with pytest.raises(ValueError, match="at least 2"):
        fit_risk_network(network, [1.0], 1.0)
    with pytest.raises(ValueError, match="non-finite"):
        fit_risk_network(network, [1.0, float("inf")], 1.0)
    with pytest.raises(ValueError, match="max_error"):
        fit_risk_network(network, [1.0, 2.0], 1.0, max_error=0.0)
    with pytest.raises(RuntimeError, match="fit_risk_network"):
        network.risk_percentile(3.0)


def test_state_dict_carries_the_reference_statistics():
    network, result, _ = _fitted("skewed")
    state = network.state_dict()
    for key in ("mu_ref", "sigma_ref", "leg_scale", "is_fitted"):
        assert key in state
    restored = GeneralizedRiskNetwork()
    restored.load_state_dict(state)
    assert float(restored.mu_ref) == pytest.approx(result.mu_ref)
    assert restored.risk_percentile(30.0) == network.risk_percentile(30.0)
    assert restored.cost_quantile(0.3) == network.cost_quantile(0.3)


# ---------------------------------------------------------------- inverse, quantile, gradient
def test_inverse_undoes_the_map():
    network, result, _ = _fitted("skewed")
    for percentile in np.linspace(0.05, 0.95, 19):
        normalized, in_range = network.inverse_checked(float(percentile))
        assert in_range
        assert network.percentiles_of_normalized([normalized])[0] == pytest.approx(percentile, abs=1e-5)
    for normalized in result.normalized_costs:
        percentile = float(network.percentiles_of_normalized([normalized])[0])
        slope = network.risk_gradient(result.mu_ref + result.sigma_ref * normalized) * result.sigma_ref
        if 0.01 < percentile < 0.99 and slope > 1e-2:
            assert network.inverse(percentile) == pytest.approx(normalized, abs=1e-5 / slope + 1e-5)


def test_inverse_outside_the_range_returns_the_bracket_end():
    network, _, _ = _fitted("skewed")
    low, high = network.percentile_range()
    assert 0.0 < low < 0.05 and 0.95 < high < 1.0
    assert network.inverse_checked(1.0) == (1000.0, False)
    with pytest.warns(RuntimeWarning, match="outside h_psi's range"):
        assert network.inverse(1.0) == 1000.0
    assert network.inverse_checked(0.0, bracket_limit=50.0) == (-50.0, False)
    with pytest.raises(ValueError, match=r"\[0, 1\]"):
        network.inverse(1.5)


def test_cost_quantile_at_one_half_is_near_the_median():
    # A clean sample: evenly spaced normal quantiles, odd N so the median is a sample with label 0.5.
    n_costs = 31
    normal = NormalDist(25.0, 5.0)
    costs = np.array([normal.inv_cdf((index + 0.5) / n_costs) for index in range(n_costs)])
    network, result = _fit(costs)
    median = float(np.median(costs))
    spacing = float(np.min(np.diff(np.sort(costs))))
    assert result.median == pytest.approx(median)
    assert network.cost_quantile(0.5) == pytest.approx(median, abs=1.5 * spacing)
    # Tighter fit, closer quantile.
    network_tight, _ = _fit(costs, max_error=0.02)
    assert network_tight.cost_quantile(0.5) == pytest.approx(median, abs=0.5 * spacing)
    # The quantile is monotone in the percentile.
    limits = [network.cost_quantile(p) for p in (0.1, 0.3, 0.5, 0.7, 0.9)]
    assert limits == sorted(limits)


def test_risk_gradient_matches_finite_differences():
    fitted, result, _ = _fitted("bimodal")
    network = copy.deepcopy(fitted).double()  # finite differences in float64
    step = 1e-4 * result.sigma_ref
    for cost in (8.0, 10.0, 12.0, 30.0, 48.0, 55.0):
        finite_difference = (network.risk_percentile(cost + step) - network.risk_percentile(cost - step)) / (2 * step)
        gradient = network.risk_gradient(cost)
        assert gradient >= 0.0
        assert gradient == pytest.approx(finite_difference, rel=1e-5, abs=1e-9)
    # = h'(C~) / sigma_ref
    normalized = float(network.normalize_cost(10.0))
    inputs = th.tensor([[normalized, result.mu_ref, result.sigma_ref, 1.2]], dtype=th.float64, requires_grad=True)
    (slope,) = th.autograd.grad(network(inputs).sum(), inputs)
    assert network.risk_gradient(10.0) == pytest.approx(float(slope[0, 0]) / result.sigma_ref, rel=1e-7)


# ---------------------------------------------------------------- eq. 15
def test_threshold_follows_eq15_exactly():
    assert adaptive_threshold_update(0.5, 0.8, 0.5, 0.02, 0.1, 0.9) == 0.5 - 0.02 * (0.8 - 0.5)
    assert adaptive_threshold_update(0.5, 0.2, 0.5, 0.02, 0.1, 0.9) == 0.5 - 0.02 * (0.2 - 0.5)
    assert adaptive_threshold_update(0.37, 0.37, 0.5, 0.1, 0.1, 0.9) == 0.37 - 0.1 * (0.37 - 0.5)
    assert adaptive_threshold_update(0.42, 0.99, 0.5, 0.0, 0.1, 0.9) == 0.42  # alpha 0 fixes delta
    # Clipped at both bounds.
    assert adaptive_threshold_update(0.11, 1.0, 0.5, 0.1, 0.1, 0.9) == 0.1
    assert adaptive_threshold_update(0.89, 0.0, 0.5, 0.1, 0.1, 0.9) == 0.9
    # Integral controller: repeated violations walk delta down to delta_min and hold it there.
    delta = 0.5
    for _ in range(100):
        delta = adaptive_threshold_update(delta, 0.9, 0.5, 0.02, 0.1, 0.9)
    assert delta == 0.1


@pytest.mark.parametrize(
    "delta_min, delta_target, delta_max, alpha",
    [
        (0.6, 0.5, 0.9, 0.02),
        (0.1, 0.95, 0.9, 0.02),
        (-0.1, 0.5, 0.9, 0.02),
        (0.1, 0.5, 1.2, 0.02),
        (0.1, 0.5, 0.9, -0.01),
        (0.1, float("nan"), 0.9, 0.02),
    ],
)
def test_bad_threshold_bounds_raise(delta_min, delta_target, delta_max, alpha):
    with pytest.raises(ValueError, match="delta_min|alpha"):
        validate_threshold_bounds(delta_min, delta_target, delta_max, alpha)


def test_good_threshold_bounds_pass():
    validate_threshold_bounds(0.1, 0.5, 0.9, 0.02)
    validate_threshold_bounds(0.0, 0.0, 1.0, 0.0)
    validate_threshold_bounds(0.5, 0.5, 0.5, 1.0)


# ---------------------------------------------------------------- plot
def test_plot_risk_map_writes_a_png(tmp_path):
    network, _, costs = _fitted("tied_integers")
    with warnings.catch_warnings():
        warnings.simplefilter("error")  # no warning leaks from the out-of-range delta handling
        path = plot_risk_map(network, costs, tmp_path / "plots" / "risk_map.png", deltas=(0.1, 0.5, 0.9))
    assert path.exists() and path.stat().st_size > 5_000
    assert path.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
