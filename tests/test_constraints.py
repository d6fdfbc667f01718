"""The constraint objects: PCPO's absolute limit and GRPCPO's generalized risk constraint (both linearisations)."""

import math

import numpy as np
import pytest

from sb3_grcpo.grpcpo.risk_constraint import GaussianRiskMap, GeneralizedRiskConstraint, adaptive_threshold_update
from sb3_grcpo.grpcpo.risk_network import GeneralizedRiskNetwork, fit_risk_network


@pytest.fixture(scope="module")
def fitted_network():
    rng = np.random.default_rng(0)
    costs = np.round(rng.lognormal(mean=3.0, sigma=0.5, size=30))  # skewed, integer, with ties
    network = GeneralizedRiskNetwork()
    fit = fit_risk_network(network, costs, leg_scale=1.2)
    assert fit.converged
    return network, costs


def test_quantile_form_projects_onto_the_cost_limit_delta_stands_for(fitted_network):
    network, costs = fitted_network
    constraint = GeneralizedRiskConstraint(network, delta_target=0.5, linearization="quantile")
    limit = network.cost_quantile(0.5)
    # eq. 14's feasible set: h(C~(J)) <= 0.5  <=>  J <= limit (h is monotone)
    assert network.risk_percentile(limit) == pytest.approx(0.5, abs=1e-4)
    assert abs(limit - np.median(costs)) < 0.35 * costs.std()
    lin = constraint.linearize(measured_cost=limit + 20.0, per_step_scale=200.0)
    assert lin.b == pytest.approx(20.0 / 200.0)
    assert lin.gradient_scale == 1.0 and lin.cost_limit == pytest.approx(limit)
    assert constraint.log_values()["train/risk_cost_limit"] == pytest.approx(limit)


@pytest.mark.parametrize("quantile", [0.3, 0.5, 0.7])
def test_chain_form_matches_finite_differences_of_the_risk_percentile(fitted_network, quantile):
    network, _ = fitted_network
    constraint = GeneralizedRiskConstraint(network, delta_target=0.5, linearization="chain")
    episode_cost, episode_length = network.cost_quantile(quantile), 150.0
    lin = constraint.linearize(episode_cost, episode_length)
    assert lin.b == pytest.approx(network.risk_percentile(episode_cost) - 0.5)
    # A per-step cost-surrogate change of dc moves J_c by T * dc; the linear model must predict
    # the change of h_psi(C~(J_c)) to first order.
    for dc in (1e-4, -1e-4):
        predicted = lin.b + lin.gradient_scale * dc
        actual = network.risk_percentile(episode_cost + episode_length * dc) - 0.5
        assert predicted == pytest.approx(actual, abs=1e-5)


def test_chain_form_recovers_where_the_map_is_flat(fitted_network):
    network, costs = fitted_network
    constraint = GeneralizedRiskConstraint(network, linearization="chain")
    far_above = costs.max() + 50 * costs.std()
    lin = constraint.linearize(far_above, 100.0)
    assert lin.b > 0 and lin.recovery
    assert constraint.log_values()["train/risk_recoveries"] == 1.0
    # no first-order target where h_psi is flat (1/slope would log a huge, meaningless cost)
    assert math.isnan(constraint.log_values()["train/risk_implied_target"])


def test_threshold_follows_eq15_and_is_saved(fitted_network):
    network, _ = fitted_network
    constraint = GeneralizedRiskConstraint(network, delta_target=0.5, alpha=0.2, delta_min=0.1, delta_max=0.9)
    expected = 0.5
    for cost in [network.cost_quantile(0.95)] * 6 + [network.cost_quantile(0.05)] * 12:
        constraint.linearize(cost, 100.0)
        p_hat = network.risk_percentile(cost)
        constraint.update(cost)
        expected = float(np.clip(expected - 0.2 * (p_hat - 0.5), 0.1, 0.9))
        assert constraint.delta_t == pytest.approx(expected)
        assert constraint.delta_t == pytest.approx(
            adaptive_threshold_update(constraint.state()["delta_t"], 0.5, 0.5, 0.2, 0.1, 0.9)
        )  # a percentile on target leaves it
    assert constraint.delta_t == pytest.approx(0.9)  # loosened up to the clip while met
    assert constraint.log_values()["train/risk_threshold_at_bound"] == 1.0
    restored = GeneralizedRiskConstraint(network, delta_target=0.5, alpha=0.2)
    restored.load_state(constraint.state())
    assert restored.delta_t == constraint.delta_t


def test_fixed_threshold_ablation_never_moves(fitted_network):
    network, _ = fitted_network
    constraint = GeneralizedRiskConstraint(network, delta_target=0.4, adaptive=False)
    for _ in range(5):
        constraint.linearize(network.cost_quantile(0.9), 100.0)
        constraint.update(network.cost_quantile(0.9))
    assert constraint.delta_t == 0.4


def test_gaussian_map_of_the_no_network_ablation():
    risk_map = GaussianRiskMap(mu_ref=40.0, sigma_ref=10.0)
    assert risk_map.risk_percentile(40.0) == pytest.approx(0.5)
    assert risk_map.cost_quantile(0.8413447) == pytest.approx(50.0, abs=1e-3)  # one sigma
    h = 1e-4
    numeric = (risk_map.risk_percentile(45.0 + h) - risk_map.risk_percentile(45.0 - h)) / (2 * h)
    assert risk_map.risk_gradient(45.0) == pytest.approx(numeric, rel=1e-6)


@pytest.mark.parametrize("linearization", ["quantile", "chain"])
def test_a_limit_never_falls_below_the_lowest_reference_cost(linearization):
    """A reference that never incurs cost (all values 0, spread over one resolution step around it) puts a cost-free
    policy at the median, so delta_t = 0.2 stands for a negative cost. With the floor at the lowest reference cost
    (0) a cost-free policy meets the limit and any cost violates it; without it, nothing can meet it."""
    resolution = 1.0 / 2048
    values = np.random.default_rng(0).uniform(-resolution / 2, resolution / 2, 200)  # the dithered zeros
    network = GeneralizedRiskNetwork()
    with pytest.warns(RuntimeWarning, match="nearly"):
        fit_risk_network(network, values, leg_scale=1.0, min_sigma=resolution)
    kwargs = dict(delta_target=0.2, delta_min=0.05, delta_max=0.5, linearization=linearization)
    floored = GeneralizedRiskConstraint(network, min_cost_limit=0.0, **kwargs)
    unfloored = GeneralizedRiskConstraint(network, **kwargs)
    assert network.cost_quantile(0.2) < 0.0 and network.risk_percentile(0.0) == pytest.approx(0.5, abs=0.1)
    assert floored.linearize(0.0, per_step_scale=1.0).b <= 1e-9  # a cost-free policy meets it
    assert floored.log_values()["train/risk_cost_limit"] == 0.0 and floored.log_values()["train/risk_limit_floored"] == 1.0
    assert floored.linearize(2 * resolution, per_step_scale=1.0).b > 0  # two tilted steps per rollout violate it
    assert floored.cost_limit() == floored.cost_limit(0.2) == 0.0 and unfloored.cost_limit(0.2) < 0.0
    assert floored.cost_limit(0.9) == unfloored.cost_limit(0.9) > 0.0  # a limit above the floor stays
    assert unfloored.linearize(0.0, per_step_scale=1.0).b > 0  # the earlier form: even a cost-free policy violates
    # a limit above the floor is left as it is
    above = GeneralizedRiskConstraint(network, min_cost_limit=-1.0, **kwargs)
    assert above.linearize(0.0, 1.0).b == pytest.approx(unfloored.linearize(0.0, 1.0).b)
