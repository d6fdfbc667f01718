"""Update candidates under study: subclasses of the package's algorithms that a study's arm trains
(:attr:`~sb3_grcpo.experiments.arms.Arm.candidate`), measured before they are promoted to an option of the algorithm
or deleted.

:class:`PooledCostPCPO`: PCPO whose cost gradient ``a`` is pooled over the last rollouts with importance weights (the
pooling of CPO's original code, ``batch_aggregate_n`` with weights ``0.5 ** age``), so that the cost gradient sees
several rollouts' samples while every rollout still makes one update.
"""

from __future__ import annotations

from collections import deque
from collections.abc import Mapping
from types import MappingProxyType
from typing import Any, NamedTuple

import torch as th
from sb3_contrib.common.utils import flat_grad

from sb3_grcpo.common.buffers import CostRolloutBufferSamples, cross_fit_halves
from sb3_grcpo.pcpo.pcpo import PCPO, PolicyGradients


class PastRollout(NamedTuple):
    """What a rollout leaves for the pooled cost gradient of later updates: its observations and actions, the
    log-probabilities of the policy that collected them, its centred cost advantages, and its half A (cross-fitted
    estimates; None in sample)."""

    observations: th.Tensor
    actions: th.Tensor
    log_prob: th.Tensor
    cost_advantages: th.Tensor
    in_a: th.Tensor | None


def pooled_mean(gradients: list[th.Tensor], decay: float) -> th.Tensor:
    """The weighted mean of per-rollout gradients, newest first, with weights ``decay ** age`` (age 0: the newest).

    :param gradients: one gradient per rollout, the current rollout's first
    :param decay: the weight's base, in (0, 1]
    """
    weights = [decay**age for age in range(len(gradients))]
    return sum(w * grad for w, grad in zip(weights, gradients, strict=True)) / sum(weights)


class PooledCostPCPO(PCPO):
    """PCPO with the cost gradient pooled over the last ``cost_gradient_rollouts`` rollouts.

    Each update's reward gradient ``g``, measured cost and Fisher metric are the current rollout's, as PCPO's. Its cost
    gradient is the weighted mean, with weights ``cost_gradient_decay ** age``, of the current rollout's and those of
    the rollouts before it, each the gradient of its importance-weighted cost surrogate at the current policy: the
    mean over its samples of ``A_C * pi_theta(a|s) / pi_k(a|s)``, with ``pi_k`` the policy that collected it and
    ``A_C`` its centred cost advantages as they were computed then. Cross-fitted, each half's gradient pools the same
    half of every rollout, so the halves stay independent. The pool is not saved: a loaded model starts it again.

    :param cost_gradient_rollouts: how many rollouts the cost gradient pools, the current one included (1: PCPO's)
    :param cost_gradient_decay: the weight of a rollout ``age`` updates old is ``cost_gradient_decay ** age``
    :param kwargs: PCPO's arguments
    """

    def __init__(self, *args: Any, cost_gradient_rollouts: int = 4, cost_gradient_decay: float = 0.5, **kwargs: Any) -> None:
        if not (isinstance(cost_gradient_rollouts, int) and cost_gradient_rollouts >= 1):
            raise ValueError(f"cost_gradient_rollouts must be an integer >= 1, got {cost_gradient_rollouts!r}.")
        if not 0.0 < cost_gradient_decay <= 1.0:
            raise ValueError(f"cost_gradient_decay must be in (0, 1], got {cost_gradient_decay!r}.")
        self.cost_gradient_rollouts = cost_gradient_rollouts
        self.cost_gradient_decay = float(cost_gradient_decay)
        self._past_rollouts: deque[PastRollout] = deque(maxlen=max(cost_gradient_rollouts - 1, 0))
        super().__init__(*args, **kwargs)

    def _excluded_save_params(self) -> list[str]:
        return [*super()._excluded_save_params(), "_past_rollouts"]

    def _past_gradients(self, past: PastRollout, actor_params: list[th.nn.Parameter]) -> tuple[th.Tensor, ...]:
        """The gradients of one past rollout's importance-weighted cost surrogate: the whole rollout's, or its halves'."""
        distribution = self.policy.get_distribution(past.observations)
        terms = past.cost_advantages * th.exp(distribution.log_prob(past.actions) - past.log_prob)
        if past.in_a is None:
            return (flat_grad(terms.mean(), actor_params),)
        return (
            flat_grad(terms[past.in_a].mean(), actor_params, retain_graph=True),
            flat_grad(terms[~past.in_a].mean(), actor_params),
        )

    def policy_gradients(self, data: CostRolloutBufferSamples) -> PolicyGradients:
        terms = super().policy_gradients(data)
        pooled = terms
        if self._past_rollouts:
            past_gradients = [self._past_gradients(past, terms.actor_params) for past in reversed(self._past_rollouts)]
            halves = terms.halves
            if halves is None:
                a = pooled_mean([terms.a, *(grads[0] for grads in past_gradients)], self.cost_gradient_decay)
                pooled = terms._replace(a=a)
            else:
                a_a = pooled_mean([halves.a_a, *(grads[0] for grads in past_gradients)], self.cost_gradient_decay)
                a_b = pooled_mean([halves.a_b, *(grads[1] for grads in past_gradients)], self.cost_gradient_decay)
                a = halves.share_a * a_a + (1.0 - halves.share_a) * a_b
                pooled = terms._replace(a=a, halves=halves._replace(a_a=a_a, a_b=a_b))
        if self.cost_gradient_rollouts > 1:
            in_a = None if terms.halves is None else cross_fit_halves(data.positions, self.n_steps, self.n_envs)
            batch = terms.batch
            # copies: the buffer's tensors can share memory with its arrays, which the next rollout overwrites
            self._past_rollouts.append(
                PastRollout(
                    data.observations.clone(),
                    batch.actions.clone(),
                    data.old_log_prob.clone(),
                    batch.cost_advantages.detach().clone(),
                    in_a,
                )
            )
        return pooled


#: The candidates an arm can train, by name.
CANDIDATES: Mapping[str, type] = MappingProxyType({"pooled_cost_gradient": PooledCostPCPO})
