"""Actor-critic policies with a second critic for the cost, V_C, beside the reward critic V."""

import math
from collections.abc import Callable
from functools import partial
from typing import Any

import numpy as np
import torch as th
from gymnasium import spaces
from stable_baselines3.common.base_class import BaseAlgorithm
from stable_baselines3.common.policies import ActorCriticPolicy, BasePolicy
from stable_baselines3.common.preprocessing import preprocess_obs
from stable_baselines3.common.torch_layers import FlattenExtractor, MlpExtractor, create_mlp
from stable_baselines3.common.type_aliases import PyTorchObs, Schedule
from torch import nn
from torch.nn import functional as F

from sb3_grcpo.common.fisher import gaussian_mlp_layers

_HALF_LOG_2PI = 0.5 * math.log(2 * math.pi)

#: Activations that act element by element (so one module applies to two stacked networks at once).
ELEMENTWISE_ACTIVATIONS: tuple[type[nn.Module], ...] = (
    nn.Tanh, nn.ReLU, nn.ReLU6, nn.LeakyReLU, nn.ELU, nn.SELU, nn.CELU, nn.GELU, nn.SiLU, nn.Mish, nn.Sigmoid,
    nn.Softplus, nn.Softsign, nn.Hardtanh, nn.Tanhshrink, nn.Identity,
)  # fmt: skip


def paired_layers(first: list[nn.Module], second: list[nn.Module]) -> list[tuple[nn.Module, nn.Module]] | None:
    """
    Two chains of layers paired position by position, if they are networks of one shape: at each position either two
    ``nn.Linear`` with biases and weights of one shape, or two of the same element-wise activation
    (:data:`ELEMENTWISE_ACTIVATIONS`, with the same settings).

    :param first: the first network's layers, in order
    :param second: the second's
    :return: the pairs, or None where the chains differ
    """
    if len(first) != len(second):
        return None
    for one, other in zip(first, second, strict=True):
        if isinstance(one, nn.Linear):
            if type(one) is not nn.Linear or type(other) is not nn.Linear or one.bias is None or other.bias is None:
                return None
            if one.weight.shape != other.weight.shape:
                return None
        elif type(one) not in ELEMENTWISE_ACTIVATIONS or type(one) is not type(other) or repr(one) != repr(other):
            return None
    return list(zip(first, second, strict=True))


def stacked_mlp(features: th.Tensor, pairs: list[tuple[nn.Module, nn.Module]]) -> th.Tensor:
    """
    Two MLPs of one shape on the same input in one pass: at each linear layer the two weights and biases are stacked
    and both outputs come from one batched matrix product (``torch.baddbmm``); an activation runs once on both. The
    numbers are the two networks' own up to float32 rounding, and the gradients reach each network's parameters
    through the stacking.

    :param features: the input, ``(batch, in_features)``
    :param pairs: the two networks' layers, paired (:func:`paired_layers`)
    :return: both outputs, ``(2, batch, out_features)``: the first network's, then the second's
    """
    hidden = features
    for one, other in pairs:
        if isinstance(one, nn.Linear):
            weight = th.stack((one.weight, other.weight)).transpose(1, 2)  # (2, in, out)
            bias = th.stack((one.bias, other.bias)).unsqueeze(1)  # (2, 1, out)
            inputs = hidden.expand(2, *hidden.shape) if hidden.dim() == 2 else hidden
            hidden = th.baddbmm(bias, inputs, weight)
        else:
            hidden = one(hidden)
    if hidden.dim() == 2:  # no linear layer at all
        hidden = hidden.expand(2, *hidden.shape)
    return hidden


def critic_layer_pairs(policy: "CostActorCriticPolicy") -> list[tuple[nn.Module, nn.Module]] | None:
    """
    The reward critic (SB3's ``mlp_extractor.value_net`` then ``value_net``) and the cost critic
    (``cost_value_net``) paired layer by layer (:func:`paired_layers`), where both are chains of one shape on the
    critic's features: SB3's ``MlpExtractor`` with any ``net_arch``, which is how the policy builds them.

    :param policy: the policy
    :return: the pairs (reward critic first), or None (the critics are then evaluated one after the other)
    """
    extractor = policy.mlp_extractor
    if type(extractor).forward_critic is not MlpExtractor.forward_critic:
        return None
    if not isinstance(extractor.value_net, nn.Sequential) or not isinstance(policy.cost_value_net, nn.Sequential):
        return None
    return paired_layers([*extractor.value_net, policy.value_net], list(policy.cost_value_net))


class CostActorCriticPolicy(ActorCriticPolicy):
    """
    SB3's ``ActorCriticPolicy`` plus a cost critic V_C(s), the expected discounted cost-to-go.

    The cost critic is a separate MLP with the same hidden layers as the reward critic (``net_arch``'s
    ``vf`` entry), fed by the critic's features. Its parameters are named ``cost_value_net.*``: names
    containing ``"value"`` mark critic parameters, so trust-region code that skips them (as
    sb3-contrib's TRPO does) never treats the cost head as part of the actor. Both critics share the
    policy's optimizer (one parameter group each): PCPO passes it only the critics' losses, PPOLag its whole loss (as
    SB3's PPO does). Adam runs its fused kernel unless ``optimizer_kwargs`` choose otherwise.

    Where both critics are evaluated together (:meth:`predict_values_and_cost_values`, :meth:`critic_values`) they
    run in one pass: the two networks have one shape, so each layer's two weights are stacked on the fly and
    multiplied in one batched product (:func:`stacked_mlp`). The parameters stay the two networks' own modules, so the
    state dict (``mlp_extractor.value_net.*``, ``value_net.*``, ``cost_value_net.*``) and everything that loads into it
    are unchanged.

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
        # the actor as a chain of layers where it is a diagonal-Gaussian MLP (the sampler's and Fisher's fast path)
        self._gaussian_mlp_layers = gaussian_mlp_layers(self)
        # the two critics' layers paired where they are networks of one shape (both evaluated in one pass)
        self._critic_layer_pairs = critic_layer_pairs(self)

    def sample_actions(self, obs: th.Tensor) -> tuple[th.Tensor, th.Tensor]:
        """
        Sample actions as ``forward`` does, without the critic, and return what their log-probabilities are
        computed from later, batched over a whole rollout (:meth:`log_prob_of_draws`).

        For a diagonal-Gaussian MLP actor (the MuJoCo case, see
        :func:`~sb3_grcpo.common.fisher.gaussian_mlp_layers`) the mean is the chain of its layers called directly
        and the sample ``mean + noise * std`` is written out, which skips ``torch.distributions``' per-call
        construction and the modules' call overhead (most of a step's time for small networks); the draws are then
        the standard-normal noise. The actions are ``DiagGaussianDistribution``'s bit for bit, from the same draws
        of torch's generator. Other distributions go through ``get_distribution`` and their draws are the
        log-probabilities themselves.

        :param obs: a batch of observations (already a tensor)
        :return: actions ``(batch, *action_shape)`` and the draws (the noise ``(batch, action_dim)``, or the
            log-probabilities ``(batch,)``)
        """
        layers = self._gaussian_mlp_layers
        if layers is None:
            distribution = self.get_distribution(obs)
            actions = distribution.get_actions()
            return actions, distribution.log_prob(actions)
        hidden = preprocess_obs(obs, self.observation_space, normalize_images=self.normalize_images)
        if type(self.pi_features_extractor) is FlattenExtractor:  # its forward, without two modules' call overhead
            hidden = hidden.flatten(1)
        else:
            hidden = self.pi_features_extractor(hidden)
        for layer in layers:
            hidden = F.linear(hidden, layer.weight, layer.bias) if isinstance(layer, nn.Linear) else layer.forward(hidden)
        noise = th.randn_like(hidden)
        return hidden + noise * th.exp(self.log_std), noise

    def log_prob_of_draws(self, draws: th.Tensor) -> th.Tensor:
        """
        The log-probabilities of actions :meth:`sample_actions` drew, from its draws (batched; for the Gaussian the
        sum over action dimensions of ``-noise^2 / 2 - log_std - log(2 pi) / 2``, the same numbers as
        ``DiagGaussianDistribution.log_prob`` of the actions, computed row by row or all at once).

        :param draws: :meth:`sample_actions`' draws, concatenated
        :return: the log-probabilities (batch,)
        """
        if self._gaussian_mlp_layers is None:
            return draws
        return (-0.5 * draws.square() - self.log_std - _HALF_LOG_2PI).sum(dim=1)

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
        Both critics on the critic's features, computed once: in one pass (:func:`stacked_mlp`) where the critics
        have one shape, else one after the other.

        :param obs: Observations (a batch)
        :return: V(s) and V_C(s), each of shape (batch, 1)
        """
        features = self._critic_features(obs)
        if self._critic_layer_pairs is not None:
            both = stacked_mlp(features, self._critic_layer_pairs)
            return both[0], both[1]
        values = self.value_net(self.mlp_extractor.forward_critic(features))
        return values, self.cost_value_net(features)

    def critic_values(self, obs: PyTorchObs) -> th.Tensor:
        """
        Both critics as the rows of one tensor (what a joint loss on both reads), as
        :meth:`predict_values_and_cost_values` computes them.

        :param obs: Observations (a batch)
        :return: ``(2, batch)``: V(s), then V_C(s)
        """
        if self._critic_layer_pairs is not None:
            return stacked_mlp(self._critic_features(obs), self._critic_layer_pairs).squeeze(-1)
        values, cost_values = self.predict_values_and_cost_values(obs)
        return th.stack((values.flatten(), cost_values.flatten()))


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
