"""The closed-form Fisher-vector product and the rollout's fast actor: the same numbers as the code they replace."""

import copy

import numpy as np
import pytest
import torch as th
from gymnasium import spaces
from sb3_contrib.common.utils import flat_grad
from stable_baselines3.common.distributions import kl_divergence
from stable_baselines3.common.env_util import make_vec_env
from stable_baselines3.common.torch_layers import BaseFeaturesExtractor
from torch import nn

import sb3_grcpo.pcpo.pcpo as pcpo_module
from sb3_grcpo import PCPO
from sb3_grcpo.common.fisher import GaussianFisherProduct, gaussian_mlp_layers
from sb3_grcpo.common.policies import CostActorCriticPolicy

OBS_SPACE = spaces.Box(-1.0, 1.0, (5,), np.float32)
ACTION_SPACE = spaces.Box(-1.0, 1.0, (3,), np.float32)


def make_policy(seed=0, **kwargs):
    th.manual_seed(seed)
    policy = CostActorCriticPolicy(OBS_SPACE, ACTION_SPACE, lambda _: 1e-3, **kwargs)
    with th.no_grad():  # away from the initialisation: random log std and weights
        for param in policy.parameters():
            param.add_(0.3 * th.randn_like(param))
    return policy


def double_backward_product(policy, observations, params, damping):
    """sb3-contrib TRPO's Fisher-vector product: the Hessian of the mean KL by a double backward."""
    with th.no_grad():  # first: get_distribution returns the policy's one distribution object, updated
        old = copy.copy(policy.get_distribution(observations))
    distribution = policy.get_distribution(observations)
    kl = kl_divergence(distribution, old).mean()
    grads = th.autograd.grad(kl, params, create_graph=True)
    grad_kl = th.cat([grad.reshape(-1) for grad in grads])

    def product(vector):
        return th.cat([g.reshape(-1) for g in th.autograd.grad((grad_kl * vector).sum(), params, retain_graph=True)]) + (
            damping * vector
        )

    return product


def actor_params(policy):
    return [param for name, param in policy.named_parameters() if "value" not in name]


@pytest.mark.parametrize(
    "policy_kwargs",
    [
        dict(net_arch=[64, 64]),
        dict(net_arch=dict(pi=[16], vf=[8, 8]), activation_fn=nn.ReLU),
        dict(net_arch=[]),  # the mean is linear in the observation
    ],
)
def test_the_closed_form_fisher_product_is_the_double_backward(policy_kwargs):
    policy = make_policy(**policy_kwargs)
    observations = th.as_tensor(np.random.default_rng(0).uniform(-1, 1, (300, 5)), dtype=th.float32)
    params = actor_params(policy)
    layers = gaussian_mlp_layers(policy)
    assert layers is not None
    closed_form = GaussianFisherProduct(policy, layers, observations, params, damping=0.1)
    reference = double_backward_product(policy, observations, params, damping=0.1)
    for seed in range(3):
        vector = th.randn(sum(p.numel() for p in params), generator=th.Generator().manual_seed(seed))
        expected = reference(vector)
        assert th.linalg.vector_norm(closed_form(vector) - expected) <= 1e-6 * th.linalg.vector_norm(expected)


class Encoder(BaseFeaturesExtractor):
    def __init__(self, observation_space):
        super().__init__(observation_space, features_dim=4)
        self.linear = nn.Linear(5, 4)

    def forward(self, observations):
        return self.linear(observations)


@pytest.mark.parametrize(
    "kwargs",
    [
        dict(use_sde=True),
        dict(use_sde=True, squash_output=True),
        dict(activation_fn=nn.ELU),  # no derivative written out for it
        dict(features_extractor_class=Encoder),  # the features have parameters of their own
    ],
)
def test_other_actors_keep_the_double_backward_and_the_distributions_sampler(kwargs):
    policy = make_policy(**kwargs)
    assert gaussian_mlp_layers(policy) is None
    observations = th.zeros((4, 5))
    actions, draws = policy.sample_actions(observations)
    assert actions.shape == (4, 3)
    assert th.equal(policy.log_prob_of_draws(draws), draws)  # the log-probabilities themselves


def test_the_fast_actor_samples_the_distributions_actions_and_log_probabilities():
    policy = make_policy(net_arch=[32, 32])
    observations = th.as_tensor(np.random.default_rng(1).uniform(-1, 1, (6, 5)), dtype=th.float32)
    with th.no_grad():
        th.manual_seed(3)
        distribution = policy.get_distribution(observations)
        expected = distribution.get_actions()
        th.manual_seed(3)
        actions, noise = policy.sample_actions(observations)
        assert th.equal(actions, expected)  # bit for bit: the same draws of torch's generator
        rows = th.cat([policy.log_prob_of_draws(noise[i : i + 1]) for i in range(6)])
        assert th.equal(rows, policy.log_prob_of_draws(noise))  # a rollout's log-probabilities at once are the steps'
        assert th.allclose(rows, distribution.log_prob(actions), rtol=1e-5, atol=1e-5)


def test_a_seeded_update_takes_the_double_backwards_step_within_its_own_rounding(monkeypatch):
    """One seeded PCPO update on a Hopper body with the closed-form product against the same update with the double
    backward (the product the update used before). Float32 rounding, amplified by 15 conjugate-gradient iterations,
    moves the double backward's own step by ~2e-6 relative when its product is merely computed another way (v scaled
    by 3 inside and the product by 1/3 outside, the same in exact arithmetic), so the closed form is held to that
    floor rather than to 1e-6; a wrong product would move the step by orders of magnitude more."""

    def first_update_step():
        model = PCPO(
            "MlpPolicy", make_vec_env("HopperShortLeg-v4", n_envs=2, seed=0), n_steps=512, seed=0,
            cost_rate_limit=0.0, policy_kwargs=dict(net_arch=[64, 64]),
        )  # fmt: skip
        before = th.cat([p.detach().flatten().clone() for p in actor_params(model.policy)])
        model.learn(1024)
        assert model.logger.name_to_value["train/projection_active"] == 1.0  # a limit of 0: the step is projected
        return th.cat([p.detach().flatten() for p in actor_params(model.policy)]) - before

    def rescaled_double_backward(self, params, grad_kl, vector, retain_graph=True):
        return flat_grad((grad_kl * (3.0 * vector)).sum(), params, retain_graph=retain_graph) / 3.0 + self.cg_damping * vector

    closed_form_step = first_update_step()
    with monkeypatch.context() as patch:
        patch.setattr(pcpo_module, "gaussian_mlp_layers", lambda policy: None)
        double_backward_step = first_update_step()
        patch.setattr(PCPO, "hessian_vector_product", rescaled_double_backward)
        rescaled_step = first_update_step()
    norm = th.linalg.vector_norm(double_backward_step)
    rounding = float(th.linalg.vector_norm(rescaled_step - double_backward_step) / norm)
    difference = float(th.linalg.vector_norm(closed_form_step - double_backward_step) / norm)
    assert 0.0 < rounding < 1e-5
    assert difference <= max(3.0 * rounding, 1e-6)


@pytest.mark.parametrize("use_sde", [False, True])
def test_a_rollouts_stored_log_probabilities_are_those_of_its_stored_actions(use_sde):
    """Both sampler paths through PCPO's rollout (the Gaussian MLP's draws, computed into log-probabilities after the
    rollout; gSDE's distribution, whose draws are the log-probabilities): the buffer holds log pi(a|s) of the stored
    actions under the policy that drew them."""
    model = PCPO(
        "MlpPolicy", make_vec_env("HopperShortLeg-v4", n_envs=2, seed=0), n_steps=64, seed=0, use_sde=use_sde,
        cost_rate_limit=0.0, policy_kwargs=dict(log_std_init=-0.5),  # a log std that is not 0 enters the log-density
    )  # fmt: skip
    assert (model.policy._gaussian_mlp_layers is None) == use_sde
    _, callback = model._setup_learn(model.n_steps * model.n_envs)
    model.collect_rollouts(model.env, callback, model.rollout_buffer, n_rollout_steps=model.n_steps)
    buffer = model.rollout_buffer
    observations = th.as_tensor(buffer.observations.reshape(-1, *buffer.obs_shape))
    actions = th.as_tensor(buffer.actions.reshape(-1, buffer.action_dim))
    with th.no_grad():
        _, expected, _ = model.policy.evaluate_actions(observations, actions)
    stored = th.as_tensor(buffer.log_probs.reshape(-1))
    assert th.allclose(stored, expected.float(), rtol=1e-5, atol=1e-4)
    assert not th.allclose(stored, stored[:1].expand_as(stored))  # a real per-step quantity
