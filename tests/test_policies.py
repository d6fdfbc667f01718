"""The two critics in one pass: the same function as the two networks evaluated one after the other, the same
parameters and state dict."""

import numpy as np
import pytest
import torch as th
from gymnasium import spaces
from stable_baselines3 import PPO
from stable_baselines3.common.env_util import make_vec_env
from stable_baselines3.common.policies import ActorCriticPolicy
from torch import nn

from sb3_grcpo import PCPO
from sb3_grcpo.common.policies import CostActorCriticPolicy, paired_layers, stacked_mlp
from sb3_grcpo.common.source import copy_source_weights
from sb3_grcpo.envs.toy import ConstrainedBanditEnv

OBS_SPACE = spaces.Box(-1.0, 1.0, (5,), np.float32)
ACTION_SPACE = spaces.Box(-1.0, 1.0, (3,), np.float32)
ARCHITECTURES = [
    dict(net_arch=[64, 64]),
    dict(net_arch=dict(pi=[16], vf=[8, 8]), activation_fn=nn.ReLU),
    dict(net_arch=[]),  # each critic is one linear layer
    dict(net_arch=[32], activation_fn=nn.LeakyReLU, ortho_init=False),
]


def make_policy(seed=0, **kwargs):
    th.manual_seed(seed)
    policy = CostActorCriticPolicy(OBS_SPACE, ACTION_SPACE, lambda _: 1e-3, **kwargs)
    with th.no_grad():  # the critics apart from each other and from their initialisation
        for param in policy.parameters():
            param.add_(0.3 * th.randn_like(param))
    return policy


def separate_critics(policy, observations):
    """The two critics one after the other, as the modules compute them."""
    features = policy._critic_features(observations)
    return policy.value_net(policy.mlp_extractor.forward_critic(features)), policy.cost_value_net(features)


def critic_parameters(policy):
    return {name: param for name, param in policy.named_parameters() if "value" in name}


@pytest.mark.parametrize("policy_kwargs", ARCHITECTURES)
def test_one_pass_gives_each_critics_predictions_and_gradients(policy_kwargs):
    """Predictions and the gradient of a joint loss on each critic's parameters, one pass against the two networks,
    to float32 rounding (relative 1e-6 of each tensor's size)."""
    policy = make_policy(**policy_kwargs)
    assert policy._critic_layer_pairs is not None
    rng = np.random.default_rng(0)
    observations = th.as_tensor(rng.uniform(-1, 1, (300, 5)), dtype=th.float32)
    targets = th.as_tensor(rng.normal(size=(2, 300)), dtype=th.float32)

    values, cost_values = separate_critics(policy, observations)
    one_pass = policy.predict_values_and_cost_values(observations)
    rows = policy.critic_values(observations)
    for expected, got, row in zip((values, cost_values), one_pass, rows, strict=True):
        assert got.shape == expected.shape == (300, 1)
        assert th.allclose(got, expected, rtol=1e-6, atol=1e-6 * float(expected.detach().abs().max()))
        assert th.equal(row, got.flatten())

    params = critic_parameters(policy)
    separate_loss = ((values.flatten() - targets[0]) ** 2).mean() + ((cost_values.flatten() - targets[1]) ** 2).mean()
    expected_grads = th.autograd.grad(separate_loss, list(params.values()))
    one_pass_loss = (rows - targets).square().mean(dim=1).sum()
    assert th.allclose(one_pass_loss, separate_loss, rtol=1e-6)
    grads = th.autograd.grad(one_pass_loss, list(params.values()))
    for name, expected, got in zip(params, expected_grads, grads, strict=True):
        assert th.linalg.vector_norm(got - expected) <= 1e-6 * th.linalg.vector_norm(expected), name
    assert any(name.startswith("cost_value_net.") for name in params) and any(name.startswith("value_net.") for name in params)


def test_the_state_dict_is_sb3s_plus_the_cost_critic():
    """No parameter or buffer is added for the one pass: the keys are ActorCriticPolicy's and ``cost_value_net.*``."""
    policy = make_policy(net_arch=[64, 64])
    th.manual_seed(0)
    sb3 = ActorCriticPolicy(OBS_SPACE, ACTION_SPACE, lambda _: 1e-3, net_arch=[64, 64])
    cost_keys = {f"cost_value_net.{index}.{kind}" for index in (0, 2, 4) for kind in ("weight", "bias")}
    assert set(policy.state_dict()) == set(sb3.state_dict()) | cost_keys
    assert sum(p.numel() for p in policy.parameters()) == sum(p.numel() for p in sb3.parameters()) + sum(
        p.numel() for p in policy.cost_value_net.parameters()
    )


def test_a_copied_source_critic_and_a_saved_model_give_the_same_values(tmp_path):
    """A PPO source's reward critic copied into the policy (GRPCPO's fine-tuning) predicts the source's values in the
    one pass, and a saved model loads into the same function."""
    env = make_vec_env(ConstrainedBanditEnv, n_envs=1, seed=0)
    source = PPO("MlpPolicy", env, n_steps=64, batch_size=64, policy_kwargs=dict(net_arch=[16, 16]), seed=0).learn(128)
    model = PCPO("MlpPolicy", env, n_steps=64, batch_size=64, policy_kwargs=dict(net_arch=[16, 16]), seed=1)
    copy_source_weights(model.policy, source, where="test")
    observations = th.linspace(0, 1, 50).reshape(50, 1)
    with th.no_grad():
        values, cost_values = model.policy.predict_values_and_cost_values(observations)
        expected = source.policy.predict_values(observations)
        assert th.allclose(values, expected, rtol=1e-6, atol=1e-7)
        model.save(tmp_path / "model.zip")
        loaded = PCPO.load(tmp_path / "model.zip")
        assert loaded.policy._critic_layer_pairs is not None
        again = loaded.policy.predict_values_and_cost_values(observations)
    assert th.equal(again[0], values) and th.equal(again[1], cost_values)


def test_critics_of_different_shapes_are_evaluated_one_after_the_other():
    linear, other = nn.Linear(4, 3), nn.Linear(4, 2)
    assert paired_layers([linear, nn.Tanh()], [nn.Linear(4, 3), nn.Tanh()]) is not None
    assert paired_layers([linear], [other]) is None  # shapes differ
    assert paired_layers([linear, nn.Tanh()], [nn.Linear(4, 3), nn.ReLU()]) is None  # activations differ
    assert paired_layers([linear, nn.LeakyReLU(0.1)], [nn.Linear(4, 3), nn.LeakyReLU(0.2)]) is None  # settings differ
    assert paired_layers([linear, nn.Softmax(dim=1)], [nn.Linear(4, 3), nn.Softmax(dim=1)]) is None  # not element-wise
    assert paired_layers([linear], [linear, nn.Tanh()]) is None  # lengths differ
    assert paired_layers([nn.Linear(4, 3, bias=False)], [nn.Linear(4, 3, bias=False)]) is None

    policy = make_policy(net_arch=[8])
    policy.cost_value_net = nn.Sequential(nn.Linear(5, 4), nn.Tanh(), nn.Linear(4, 1))  # another shape than V's
    from sb3_grcpo.common.policies import critic_layer_pairs

    policy._critic_layer_pairs = critic_layer_pairs(policy)
    assert policy._critic_layer_pairs is None
    observations = th.zeros((7, 5))
    values, cost_values = separate_critics(policy, observations)
    assert th.equal(policy.critic_values(observations), th.stack((values.flatten(), cost_values.flatten())))


def test_stacked_mlp_is_each_network_applied_to_the_input():
    th.manual_seed(0)
    first = nn.Sequential(nn.Linear(3, 5), nn.Tanh(), nn.Linear(5, 2))
    second = nn.Sequential(nn.Linear(3, 5), nn.Tanh(), nn.Linear(5, 2))
    x = th.randn(11, 3)
    both = stacked_mlp(x, paired_layers(list(first), list(second)))
    assert both.shape == (2, 11, 2)
    assert th.allclose(both[0], first(x), atol=1e-6) and th.allclose(both[1], second(x), atol=1e-6)
