"""Actor-critic policies with a second critic for the cost, V_C, beside the reward critic V."""

import math
from collections.abc import Callable
from functools import partial
from typing import Any

import numpy as np
import torch as th
from gymnasium import spaces
from stable_baselines3.common.base_class import BaseAlgorithm
from stable_baselines3.common.distributions import DiagGaussianDistribution
from stable_baselines3.common.policies import ActorCriticPolicy, BasePolicy
from stable_baselines3.common.torch_layers import create_mlp
from stable_baselines3.common.type_aliases import PyTorchObs, Schedule
from torch import nn

_HALF_LOG_2PI = 0.5 * math.log(2 * math.pi)


class CostActorCriticPolicy(ActorCriticPolicy):
    """
    SB3's ``ActorCriticPolicy`` plus a cost critic V_C(s), the expected discounted cost-to-go.

    The cost critic is a separate MLP with the same hidden layers as the reward critic (``net_arch``'s
    ``vf`` entry), fed by the critic's features. Its parameters are named ``cost_value_net.*``: names
    containing ``"value"`` mark critic parameters, so trust-region code that skips them (as
    sb3-contrib's TRPO does) never treats the cost head as part of the actor. Both critics share the
    policy's optimizer (one parameter group each); only critic losses ever reach it. Adam runs its
    fused kernel unless ``optimizer_kwargs`` choose otherwise.

    All constructor arguments are those of :class:`stable_baselines3.common.policies.ActorCriticPolicy`.
    """

    cost_value_net: nn.Sequential

    def _build(self, lr_schedule: Schedule) -> None:
        super()._build(lr_schedule)
        vf_arch = self.net_arch["vf"] if isinstance(self.net_arch, dict) else self.net_arch
        critic_features_dim = self.features_dim
        self.cost_value_net = nn.Sequential(*create_mlp(critic_features_dim, 1, list(vf_arch), self.activation_fn))
        if self.ortho_init:
            # Same gains as the reward critic: sqrt(2) on the hidden layers, 1 on the output.
            hidden, output = self.cost_value_net[:-1], self.cost_value_net[-1]
            hidden.apply(partial(self.init_weights, gain=np.sqrt(2)))
            output.apply(partial(self.init_weights, gain=1.0))
        actor_critic = [p for name, p in self.named_parameters() if not name.startswith("cost_value_net.")]
        optimizer_kwargs = dict(self.optimizer_kwargs)
        if self.optimizer_class is th.optim.Adam and not {"fused", "foreach"} & optimizer_kwargs.keys():
            # The fused kernel takes ~35% less time than the default for these small critics (measured on CPU).
            optimizer_kwargs["fused"] = True
        self.optimizer = self.optimizer_class(  # type: ignore[call-arg]
            [{"params": actor_critic}, {"params": list(self.cost_value_net.parameters())}],
            lr=lr_schedule(1),
            **optimizer_kwargs,
        )

    def sample_actions(self, obs: th.Tensor) -> tuple[th.Tensor, th.Tensor]:
        """
        Sample actions and their log-probabilities, as ``forward`` does, without the critic.

        For a diagonal Gaussian (the MuJoCo case) the sample and its log-density are written out
        directly, which skips ``torch.distributions``' per-call construction and validation (a large
        share of per-step time for small networks); the numbers are those of
        ``DiagGaussianDistribution``. Other distributions go through ``get_distribution``.

        :param obs: a batch of observations (already a tensor)
        :return: actions ``(batch, *action_shape)`` and log-probabilities (batch,)
        """
        if not isinstance(self.action_dist, DiagGaussianDistribution) or self.squash_output:
            distribution = self.get_distribution(obs)
            actions = distribution.get_actions()
            return actions, distribution.log_prob(actions)
        features = super().extract_features(obs, self.pi_features_extractor)
        mean = self.action_net(self.mlp_extractor.forward_actor(features))
        log_std = self.log_std.expand_as(mean)
        noise = th.randn_like(mean)
        actions = mean + noise * th.exp(log_std)
        log_prob = (-0.5 * noise.square() - log_std - _HALF_LOG_2PI).sum(dim=1)
        return actions, log_prob

    def _critic_features(self, obs: PyTorchObs) -> th.Tensor:
        return super().extract_features(obs, self.vf_features_extractor)

    def predict_cost_values(self, obs: PyTorchObs) -> th.Tensor:
        """
        :param obs: Observations (a batch)
        :return: the estimated cost values V_C(s), shape (batch, 1)
        """
        return self.cost_value_net(self._critic_features(obs))

    def predict_values_and_cost_values(self, obs: PyTorchObs) -> tuple[th.Tensor, th.Tensor]:
        """
        Both critics in one pass over the critic's features.

        :param obs: Observations (a batch)
        :return: V(s) and V_C(s), each of shape (batch, 1)
        """
        features = self._critic_features(obs)
        values = self.value_net(self.mlp_extractor.forward_critic(features))
        return values, self.cost_value_net(features)


MlpPolicy = CostActorCriticPolicy


def batch_predictor(model: Any) -> Callable[[np.ndarray, bool], np.ndarray] | None:
    """
    ``model.predict``'s actions for a batch of observations, as a function ``(observations, deterministic) ->
    actions``, for loops that call it at every step (evaluation episodes, Phase 1's reference episodes).

    SB3's ``predict`` puts the policy in evaluation mode at every call, which walks all its modules (measured: 8% of
    a short GRPCPO cell's time); here that is done once, when the function is made, and each call is the rest of
    ``BasePolicy.predict``: the same tensors, the same forward pass, the same clipping or unscaling, so the same
    actions bit for bit (and, sampled, the same draws of torch's generator). An object of one's own with a
    ``predict`` is called as it is, without a state.

    :param model: an SB3 algorithm, an SB3 policy, or anything with SB3's ``predict``
    :return: the function (observations batched, ``(n, *obs_shape)``; actions ``(n, *action_shape)``), or None for
        an SB3 algorithm or policy with a ``predict`` of its own (e.g. a recurrent one, whose state the caller keeps)
    """
    if not isinstance(model, (BaseAlgorithm, BasePolicy)):
        return lambda observations, deterministic: model.predict(observations, deterministic=deterministic)[0]
    policy = model.policy if isinstance(model, BaseAlgorithm) else model
    if type(policy).predict is not BasePolicy.predict or (
        isinstance(model, BaseAlgorithm) and type(model).predict is not BaseAlgorithm.predict
    ):
        return None
    policy.set_training_mode(False)
    action_space = policy.action_space

    def predict(observations: np.ndarray, deterministic: bool) -> np.ndarray:
        obs_tensor, _ = policy.obs_to_tensor(observations)
        with th.no_grad():
            actions = policy._predict(obs_tensor, deterministic=deterministic)
        actions = actions.cpu().numpy().reshape((-1, *action_space.shape))  # type: ignore[misc]
        if isinstance(action_space, spaces.Box):
            if policy.squash_output:
                return policy.unscale_action(actions)
            return np.clip(actions, action_space.low, action_space.high)
        return actions

    return predict
