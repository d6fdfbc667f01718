"""
The Fisher-vector product of a diagonal-Gaussian MLP actor, in closed (Gauss-Newton) form.

TRPO-style updates multiply by the Hessian of the mean KL to the old policy many times per update (every
conjugate-gradient iteration). sb3-contrib's TRPO forms that product by a double backward through the KL's
gradient. At the old policy, where every product of an update is taken, the Hessian of the KL is the Fisher
matrix, and for a Gaussian with mean mu(s) and a state-independent log standard deviation it has a closed form:

    H v = J' diag(1 / sigma^2) J v_mu / (N d)  (+ 2 v_logstd / d)

with J the Jacobian of the mean over the batch of N states and d the action dimension (the KL is averaged over
both, as SB3's ``kl_divergence`` of a ``DiagGaussianDistribution`` and the mean of TRPO give it). ``J v`` is one
forward pass of tangents and ``J' u`` one backward pass, written out for a chain of linear layers and
element-wise activations: four matrix products per hidden layer and no autograd graph, in 0.5-0.65 of the double
backward's time (2,048 states, [64, 64] and [256, 256] actors). The numbers are the double backward's up to
floating-point rounding (``tests/test_fisher.py``).
"""

from collections.abc import Callable

import torch as th
from stable_baselines3.common.distributions import DiagGaussianDistribution
from stable_baselines3.common.policies import ActorCriticPolicy
from torch import nn

#: activation -> its derivative as a function of the activation's output
_SLOPES: dict[type[nn.Module], Callable[[th.Tensor], th.Tensor]] = {
    nn.Tanh: lambda output: 1.0 - output * output,
    nn.ReLU: lambda output: (output > 0).to(output.dtype),
    nn.Identity: lambda output: th.ones_like(output),
}


def gaussian_mlp_layers(policy: ActorCriticPolicy) -> list[nn.Module] | None:
    """
    The actor's mean network as one chain of modules (the latent policy net, then ``action_net``), if the
    closed form applies to it.

    It applies to a diagonal Gaussian with a state-independent log std (no squashing, no gSDE) whose actor is a
    chain of ``nn.Linear`` layers and Tanh / ReLU / Identity activations fed by a features extractor without
    parameters (SB3's ``FlattenExtractor``), which is SB3's ``MlpPolicy`` with its default or any ``net_arch``.

    :param policy: an SB3 actor-critic policy
    :return: the modules in order, or None (the caller then uses the double backward)
    """
    if type(policy.action_dist) is not DiagGaussianDistribution or policy.squash_output or policy.use_sde:
        return None
    if any(True for _ in policy.pi_features_extractor.parameters()):
        return None
    policy_net = getattr(policy.mlp_extractor, "policy_net", None)
    if not isinstance(policy_net, nn.Sequential) or not isinstance(policy.action_net, nn.Linear):
        return None
    layers = [*policy_net, policy.action_net]
    if not all(isinstance(layer, nn.Linear) or type(layer) in _SLOPES for layer in layers):
        return None
    return layers


class GaussianFisherProduct:
    """
    ``v -> H v + damping * v``, H the Hessian of the mean KL at the current policy over a batch of states, in
    the closed form of the module docstring; a drop-in for the double-backward product.

    The layers' inputs and activation slopes are computed once, here; each product is then matrix products
    only. Only valid at the policy it was built at (an update's products all are).

    :param policy: the policy (see :func:`gaussian_mlp_layers` for which ones qualify)
    :param layers: ``gaussian_mlp_layers(policy)``
    :param observations: the batch of observations the KL is averaged over
    :param params: the actor parameters, in the order of the vectors (``log_std`` and the layers' weights and
        biases, in any order)
    :param damping: added ``damping * v`` (sb3-contrib's ``cg_damping``)
    """

    def __init__(
        self,
        policy: ActorCriticPolicy,
        layers: list[nn.Module],
        observations: th.Tensor,
        params: list[nn.Parameter],
        damping: float,
    ):
        with th.no_grad():
            hidden = policy.extract_features(observations, policy.pi_features_extractor)
            self._linears: list[nn.Linear] = []
            self._inputs: list[th.Tensor] = []  # each linear layer's input
            self._slopes: list[th.Tensor | None] = []  # the derivative of what follows each linear layer
            for layer in layers:
                if isinstance(layer, nn.Linear):
                    self._linears.append(layer)
                    self._inputs.append(hidden)
                    self._slopes.append(None)
                    hidden = layer(hidden)
                else:
                    hidden = layer(hidden)
                    if not self._linears:  # an activation of the features: no parameter before it
                        continue
                    slope = _SLOPES[type(layer)](hidden)
                    previous = self._slopes[-1]
                    self._slopes[-1] = slope if previous is None else previous * slope
            n_samples, action_dim = hidden.shape
            self._precision = th.exp(-2.0 * policy.log_std.detach()) / (n_samples * action_dim)  # 1 / (sigma^2 N d)
        self._log_std_scale = 2.0 / action_dim
        self._log_std = policy.log_std
        self._params = params
        self._damping = damping
        known = {id(self._log_std)} | {id(p) for layer in self._linears for p in (layer.weight, layer.bias)}
        if {id(p) for p in params} != known:
            raise ValueError("GaussianFisherProduct: params must be the actor's log_std and its layers' weights and biases.")

    def __call__(self, vector: th.Tensor, retain_graph: bool = True) -> th.Tensor:
        """
        :param vector: v, flat, in the order of ``params``
        :param retain_graph: unused (there is no graph); the double-backward product's signature
        :return: H v + damping * v
        """
        del retain_graph
        with th.no_grad():
            tangents: dict[int, th.Tensor] = {}
            start = 0
            for param in self._params:
                tangents[id(param)] = vector[start : start + param.numel()].view_as(param)
                start += param.numel()
            # forward: J v, the mean's tangent
            tangent = None
            for linear, inputs, slope in zip(self._linears, self._inputs, self._slopes, strict=True):
                out = th.addmm(tangents[id(linear.bias)], inputs, tangents[id(linear.weight)].T)
                if tangent is not None:
                    out.addmm_(tangent, linear.weight.T)
                tangent = out if slope is None else out * slope
            assert tangent is not None
            # backward: J' diag(1 / (sigma^2 N d)) J v
            cotangent = tangent * self._precision
            products: dict[int, th.Tensor] = {id(self._log_std): self._log_std_scale * tangents[id(self._log_std)]}
            for index in range(len(self._linears) - 1, -1, -1):
                linear = self._linears[index]
                products[id(linear.weight)] = cotangent.T @ self._inputs[index]
                products[id(linear.bias)] = cotangent.sum(dim=0)
                if index > 0:
                    cotangent = cotangent @ linear.weight
                    slope = self._slopes[index - 1]
                    if slope is not None:
                        cotangent = cotangent * slope
            flat = th.cat([products[id(param)].reshape(-1) for param in self._params])
        return flat + self._damping * vector
