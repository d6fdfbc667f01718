import copy
import math
from collections import deque
from collections.abc import Callable
from functools import partial
from pathlib import Path
from typing import Any, ClassVar, NamedTuple, TypeVar

import numpy as np
import torch as th
from gymnasium import spaces
from sb3_contrib.common.utils import flat_grad
from stable_baselines3 import PPO
from stable_baselines3.common.base_class import maybe_make_env
from stable_baselines3.common.distributions import kl_divergence
from stable_baselines3.common.on_policy_algorithm import OnPolicyAlgorithm
from stable_baselines3.common.policies import BasePolicy
from stable_baselines3.common.type_aliases import GymEnv, MaybeCallback, Schedule
from stable_baselines3.common.utils import explained_variance, obs_as_tensor
from torch import nn
from torch.nn import functional as F

from sb3_grcpo.common.buffers import CostRolloutBuffer, CostRolloutBufferSamples, cross_fit_halves
from sb3_grcpo.common.checks import check_cost_limits
from sb3_grcpo.common.constraints import CostConstraint
from sb3_grcpo.common.cost_rollouts import CostRolloutMixin
from sb3_grcpo.common.costs import (
    DEFAULT_COST_MEASURE,
    confident_cost,
    env_horizon,
)
from sb3_grcpo.common.fisher import GaussianFisherProduct, gaussian_mlp_layers
from sb3_grcpo.common.policies import CostActorCriticPolicy, MlpPolicy
from sb3_grcpo.common.projection import (
    PROJECTION_ESTIMATES,
    PROJECTIONS,
    constrained_step,
    cross_fitted_product,
    halves_mean,
    pooled_mean,
    predicted_violation,
    solve_fisher_system,
)
from sb3_grcpo.common.source import (
    SourceCheckpoint,
    copy_source_weights,
    load_source_model,
    resolve_source,
    source_policy_kwargs,
    wrap_target_env,
)

SelfPCPO = TypeVar("SelfPCPO", bound="PCPO")

#: K, how many rollouts the cost gradient pools (the current one included) in the cross-fitted update of an absolute
#: limit (:func:`cost_gradient_rollouts`), and the base of their weights ``decay ** age``: CPO's original code's
#: ``batch_aggregate_n`` with weights ``0.5 ** age``.
POOLED_COST_ROLLOUTS = 4
POOLED_COST_DECAY = 0.5


class SurrogateBatch(NamedTuple):
    """One rollout as the surrogates read it: the samples, their actions, the (normalised) reward advantages,
    the centred cost advantages, and the action distribution of the policy that collected them."""

    data: CostRolloutBufferSamples
    actions: th.Tensor
    advantages: th.Tensor
    cost_advantages: th.Tensor
    old_distribution: Any


class PastRollout(NamedTuple):
    """What a rollout leaves for the pooled cost gradient of later updates: its observations and actions, the
    log-probabilities of the policy that collected them, its centred cost advantages, and the mask of its half A
    (:func:`~sb3_grcpo.common.buffers.cross_fit_halves`)."""

    observations: th.Tensor
    actions: th.Tensor
    log_prob: th.Tensor
    cost_advantages: th.Tensor
    in_a: th.Tensor


class HalfGradients(NamedTuple):
    """The surrogate gradients on each half of a rollout (:func:`~sb3_grcpo.common.buffers.cross_fit_halves`),
    half A's share of the samples (g = share * g_A + (1 - share) * g_B, likewise a), and the mask of half A."""

    g_a: th.Tensor
    g_b: th.Tensor
    a_a: th.Tensor
    a_b: th.Tensor
    share_a: float
    in_a: th.Tensor


class PolicyGradients(NamedTuple):
    """What one batch gives an update: the batch as the surrogates read it, the reward surrogate's value, the
    actor parameters, the surrogate gradients g (reward) and a (cost), v -> H v, and the gradients of each half
    of the rollout (None unless the projection is cross-fitted)."""

    batch: SurrogateBatch
    reward_surrogate: float
    actor_params: list[nn.Parameter]
    g: th.Tensor
    a: th.Tensor
    hvp: Callable[..., th.Tensor]
    halves: HalfGradients | None = None


class ConstraintEstimates(NamedTuple):
    """The inner products of one update's projection, as decided (``r``, ``s``) and in sample.

    :param r: the estimate of a_eff' H^-1 g that decides the projection (cross-fitted or in-sample)
    :param s: the estimate of a_eff' H^-1 a_eff that sizes the correction (None: in-sample)
    :param r_in_sample: a_eff . x on the whole rollout
    :param signal_share: the cross-fitted s over the in-sample one (nan in sample): how much of ``|a|^2`` in the
        Fisher metric is the cost gradient rather than noise
    """

    r: float
    s: float | None
    r_in_sample: float
    signal_share: float


def default_confidence_sigmas(projection_estimate: str, absolute_limit: bool) -> float:
    """
    The default margin k of ``cost_confidence_sigmas``: 1 standard error for an absolute limit with the cross-fitted
    estimates (a policy held at its limit, not about it), 0 in the papers' form (``"in_sample"``) and for a relative
    limit (GRPCPO's, a quantile of the source's own rollout measurements, which hold their noise already).

    :param projection_estimate: "cross_fit" or "in_sample"
    :param absolute_limit: whether the limit is absolute (PCPO's ``cost_limit``) rather than relative
    """
    return 1.0 if projection_estimate == "cross_fit" and absolute_limit else 0.0


def cost_gradient_rollouts(projection_estimate: str, absolute_limit: bool) -> int:
    """
    K, how many rollouts the cost gradient a pools, the current one included: :data:`POOLED_COST_ROLLOUTS` for an
    absolute limit with the cross-fitted estimates (beside the default margin, whose corrections a single rollout's
    cost gradient, mostly noise at 2,048 samples, does not land), 1 in the papers' form (``"in_sample"``) and for a
    relative limit (GRPCPO's).

    :param projection_estimate: "cross_fit" or "in_sample"
    :param absolute_limit: whether the limit is absolute (PCPO's ``cost_limit``) rather than relative
    """
    return POOLED_COST_ROLLOUTS if projection_estimate == "cross_fit" and absolute_limit else 1


def line_search_accepts(
    kl: float,
    kl_bound: float,
    reward_improvement: float,
    cost_change: float,
    projection_active: bool,
    recovery: bool,
) -> bool:
    """
    Whether the backtracking line search accepts a step fraction.

    - always: the measured KL is within ``kl_bound``;
    - a plain TRPO step (the projection not active): the reward surrogate improves (TRPO's rule);
    - a projected step: nothing more. The projection already placed it on the linearised constraint,
      and both surrogates move against it to second order. Asking for more rejects every fraction
      near ``b = 0`` or when the projection costs reward (and a rejected update repeats itself);
    - a recovery step (a pure cost-decreasing step): the cost surrogate decreases.

    :param kl: the measured mean KL of the fraction
    :param kl_bound: the bound on it
    :param reward_improvement: reward surrogate after minus before
    :param cost_change: the cost surrogate after (0 before: cost advantages are centred)
    :param projection_active: whether the step was projected onto the constraint
    :param recovery: whether the step is a recovery step
    """
    if not kl <= kl_bound:
        return False
    if recovery:
        return cost_change < 0.0
    return projection_active or reward_improvement > 0.0


class PCPO(CostRolloutMixin, OnPolicyAlgorithm):
    """
    Projection-based Constrained Policy Optimization (PCPO), Yang et al., ICLR 2020.

    Paper: https://arxiv.org/abs/2010.03152

    Each update takes the TRPO step on the reward surrogate, then projects it onto the linearised
    cost constraint (in the KL or the L2 metric), caps the KL of the projected step and backtracks
    until the step keeps the KL bound (and, when the projection is not active, improves the reward
    surrogate as TRPO's rule asks). The constraint is an object
    (:class:`~sb3_grcpo.common.constraints.CostConstraint`); PCPO uses an absolute limit, GRPCPO swaps
    in its generalized-risk constraint.

    What is constrained (``cost_measure``), both measured on the current policy's rollout:

    - ``"rate"`` (default): the mean cost per step of the rollout, ``rate <= cost_rate_limit`` (by default
      ``cost_limit / H``, the episode budget over the env's horizon H). Falling early buys nothing:
      the rate counts the policy's own steps, and the cost advantages treat a termination as a
      transition to the next episode's first state (the cost process goes on), not as a free end.
    - ``"episode"`` (the papers' form): J_c, the mean undiscounted episode cost of the episodes that finished in
      the rollout, ``J_c <= cost_limit``. A policy can meet it by ending its episodes sooner.

    The cost gradient a: cross-fitted with an absolute limit (the default), a is pooled over the last
    :data:`POOLED_COST_ROLLOUTS` rollouts (:func:`cost_gradient_rollouts`, :meth:`pool_cost_gradient`), as CPO's
    original code pools it: the mean, with weights ``0.5 ** age``, of the current rollout's gradient and those of the
    rollouts before it, each the gradient of its importance-weighted cost surrogate at the current policy,
    ``mean(A_C * pi_theta(a|s) / pi_k(a|s))`` with ``pi_k`` the policy that collected it and ``A_C`` its centred cost
    advantages. Each half of the cross-fitted estimates pools the same half of every rollout, so the halves stay
    independent. The reward gradient g, the measured cost, the margin and the Fisher metric are the current
    rollout's. In the papers' form and for GRPCPO's relative limit a is the current rollout's alone. The pool is saved
    with the model.

    Scale: the cost-surrogate gradient a is the gradient of a per-step mean, so the constraint value
    is put on the same scale: ``b = (J_c - d) / T`` with T the mean episode length for "episode",
    ``b = rate - d_rate`` for "rate".

    Costs come from ``info["cost"]`` at every step; on a time-out the cost is bootstrapped with
    gamma * V_C(terminal observation), as SB3 does for the reward. Both critics are evaluated in one
    batched pass after each rollout (identical numbers, less time than a pass per step). Linear
    systems ``H x = v`` are solved for ``v / |v|`` and rescaled
    (:func:`~sb3_grcpo.common.projection.solve_fisher_system`), so a small cost gradient is solved as
    accurately as a large one.

    :param policy: The policy model to use ("MlpPolicy" or a :class:`CostActorCriticPolicy` subclass)
    :param env: The environment to learn from (if registered in Gym, can be str); it must report
        ``info["cost"]``. None with a ``source``: the model is built from the checkpoint's spaces and the env
        comes with :meth:`set_env`
    :param learning_rate: Learning rate of both critics (Adam), can be a schedule
    :param n_steps: Steps per env per update (the buffer holds ``n_steps * n_envs`` transitions)
    :param batch_size: Minibatch size of the critic updates
    :param gamma: Discount factor (reward and cost)
    :param gae_lambda: GAE's lambda (reward and cost)
    :param cost_limit: d, the largest allowed mean episode cost J_c (for ``cost_measure="rate"`` an
        episode budget over the env's horizon H, its ``TimeLimit``, unless ``cost_rate_limit`` is given)
    :param cost_measure: "rate" (mean cost per step; default) or "episode" (J_c, the papers' form)
    :param cost_rate_limit: the largest allowed mean cost per step for "rate" (None: ``cost_limit / H``; an env
        without a time limit needs it)
    :param source: PPO checkpoint to start from (fine-tuning): a zip, or a run folder holding the zip
        and ``vecnormalize.pkl`` (the RL Zoo layout works); its ``policy_kwargs`` are reproduced, the
        actor and reward critic copied, its VecNormalize statistics loaded. None: random initialisation
    :param vec_normalize_path: VecNormalize statistics of the source (found next to the zip when None)
    :param projection: "kl" (project in the Fisher metric, default) or "l2" (Euclidean, the other
        option the PCPO paper offers; it tends to meet the limit by moving the mean while the action
        spread grows)
    :param target_kl: delta, the trust region of the TRPO step
    :param max_projection_kl: Cap on the KL of the whole projected step (default ``5 * target_kl``):
        from an infeasible start PCPO's projection alone can move far. With ``projection_estimate="cross_fit"``,
        a correction that alone exceeds the cap becomes a pure recovery step of that KL (as CPO's), instead
        of the whole step being shrunk (which shrinks the correction with it and leaves the constraint violated)
    :param projection_estimate: how the projection's inner products are estimated, and so when it acts
        (:func:`~sb3_grcpo.common.projection.constrained_step`): "cross_fit" (default) splits the rollout into two
        halves that keep trajectories together (half of the envs each, or the first and second half of the steps)
        and pairs each half's gradient with the other half's, so the noise that g and a share (a tilted step is a
        low-reward step) does not size the projection, and projects every violated update (``b > 0``), its
        correction counting a predicted cost increase of the reward step but not a predicted decrease;
        "in_sample" uses the whole rollout's g and a together and projects only where the TRPO step is predicted
        to violate the constraint (``b + a . d > 0``), as the PCPO paper, its code and every published PCPO do
    :param cg_max_steps: Conjugate-gradient iterations for H^-1 g and H^-1 a
    :param cg_damping: Damping added to the Fisher-vector products
    :param line_search_shrinking_factor: Step-size reduction factor of the backtracking check
    :param line_search_max_iter: Maximal number of backtracking iterations
    :param n_critic_updates: Epochs over the rollout for the critics per update
    :param cost_confidence_sigmas: k, how many standard errors of its own measurement the measured cost must stay
        below the limit: the constraint is linearised at ``measured cost + k * standard error`` (an upper
        confidence bound; the error is the pooled rate's over the rollout's episode segments for "rate", the mean's
        over the finished episodes for "episode"; without one, k is not applied). k = 0 holds the estimate itself to
        the limit, so a policy at the limit is above it on about half the rollouts; k = 1 keeps it about one
        standard error of a rollout below. None (default): :func:`default_confidence_sigmas`, 1 for an absolute
        limit with the cross-fitted estimates, 0 in the papers' form (``projection_estimate="in_sample"``) and for
        GRPCPO's relative limit (a quantile of the source's own rollout measurements, whose noise it already holds)
    :param normalize_advantage: Whether to normalise the reward advantages (cost advantages are
        centred, not scaled, so the constraint keeps its units)
    :param use_sde: Whether to use generalized State Dependent Exploration
    :param sde_sample_freq: Sample a new noise matrix every n steps when using gSDE
    :param stats_window_size: Window size for the rollout logging
    :param tensorboard_log: the log location for tensorboard (if None, no logging)
    :param policy_kwargs: additional arguments to be passed to the policy on creation
    :param verbose: the verbosity level: 0 no output, 1 info, 2 debug
    :param seed: Seed for the pseudo random generators
    :param device: Device (cpu, cuda, ...) on which the code should be run
    :param _init_setup_model: Whether or not to build the network at the creation of the instance
    """

    policy_aliases: ClassVar[dict[str, type[BasePolicy]]] = {"MlpPolicy": MlpPolicy}
    policy: CostActorCriticPolicy
    rollout_buffer: CostRolloutBuffer
    constraint: CostConstraint

    def __init__(
        self,
        policy: str | type[CostActorCriticPolicy],
        env: GymEnv | str | None,
        learning_rate: float | Schedule = 1e-3,
        n_steps: int = 2048,
        batch_size: int = 128,
        gamma: float = 0.99,
        gae_lambda: float = 0.97,
        cost_limit: float = 25.0,
        cost_measure: str = DEFAULT_COST_MEASURE,
        cost_rate_limit: float | None = None,
        source: str | Path | None = None,
        vec_normalize_path: str | Path | None = None,
        projection: str = "kl",
        target_kl: float = 0.01,
        max_projection_kl: float | None = None,
        projection_estimate: str = PROJECTION_ESTIMATES[0],
        cg_max_steps: int = 15,
        cg_damping: float = 0.1,
        line_search_shrinking_factor: float = 0.8,
        line_search_max_iter: int = 10,
        n_critic_updates: int = 10,
        cost_confidence_sigmas: float | None = None,
        normalize_advantage: bool = True,
        use_sde: bool = False,
        sde_sample_freq: int = -1,
        stats_window_size: int = 100,
        tensorboard_log: str | None = None,
        policy_kwargs: dict[str, Any] | None = None,
        verbose: int = 0,
        seed: int | None = None,
        device: th.device | str = "auto",
        _init_setup_model: bool = True,
    ):
        if projection not in PROJECTIONS:
            raise ValueError(f"Unknown projection {projection!r}: use 'kl' (the default) or 'l2'.")
        check_cost_limits(cost_limit, cost_measure, cost_rate_limit)
        if target_kl <= 0:
            raise ValueError(f"target_kl must be > 0, got {target_kl!r}.")
        if projection_estimate not in PROJECTION_ESTIMATES:
            raise ValueError(
                f"Unknown projection_estimate {projection_estimate!r}: use one of {list(PROJECTION_ESTIMATES)} (default "
                f"{PROJECTION_ESTIMATES[0]!r}; 'in_sample' is the papers' form)."
            )
        if max_projection_kl is not None and max_projection_kl < target_kl:
            raise ValueError(f"max_projection_kl ({max_projection_kl}) must be >= target_kl ({target_kl}), or None.")
        if cost_confidence_sigmas is None:
            cost_confidence_sigmas = default_confidence_sigmas(projection_estimate, self.uses_cost_limit)
        if not math.isfinite(cost_confidence_sigmas) or cost_confidence_sigmas < 0:
            raise ValueError(
                f"cost_confidence_sigmas must be a finite number of standard errors >= 0 (0: the papers' form), got "
                f"{cost_confidence_sigmas!r}."
            )
        self.source = None if source is None else str(source)
        source_model = None
        # A model built from a source without an env: the checkpoint its first env (set_env) must fit.
        self._pending_target_env: SourceCheckpoint | None = None
        checkpoint_path = self._checkpoint_to_load() if _init_setup_model else None
        if env is None and checkpoint_path is None and _init_setup_model:
            raise ValueError(
                f"{type(self).__name__} needs an env: pass the target env, or source= (a PPO checkpoint whose spaces "
                "the model is built from; the env then comes with set_env)."
            )
        if checkpoint_path is not None:
            checkpoint = resolve_source(checkpoint_path, vec_normalize_path)
            source_model = load_source_model(checkpoint)
            if env is None:
                self._pending_target_env = checkpoint
            else:
                env = wrap_target_env(env, source_model, checkpoint.vec_normalize_path, where=checkpoint_path)
            if self.source is not None:
                policy_kwargs = source_policy_kwargs(source_model, policy_kwargs)
        super().__init__(
            policy,
            env,
            learning_rate=learning_rate,
            n_steps=n_steps,
            gamma=gamma,
            gae_lambda=gae_lambda,
            ent_coef=0.0,  # no entropy bonus in TRPO-style updates
            vf_coef=0.0,  # the critics are optimised separately
            max_grad_norm=0.0,
            use_sde=use_sde,
            sde_sample_freq=sde_sample_freq,
            rollout_buffer_class=CostRolloutBuffer,
            stats_window_size=stats_window_size,
            tensorboard_log=tensorboard_log,
            policy_kwargs=policy_kwargs,
            verbose=verbose,
            device=device,
            seed=seed,
            _init_setup_model=False,
            supported_action_spaces=(spaces.Box, spaces.Discrete, spaces.MultiDiscrete, spaces.MultiBinary),
        )
        if self.env is None and source_model is not None:
            # Built from the checkpoint's spaces, as SB3's load without an env; set_env brings the target env.
            self.observation_space, self.action_space = source_model.observation_space, source_model.action_space
            self.n_envs = 1
        if (self.env is not None or source_model is not None) and isinstance(self.observation_space, spaces.Dict):
            raise ValueError("Dict observations are not supported yet: wrap the env in gymnasium's FlattenObservation.")
        if self.env is not None and self.env.num_envs * n_steps < 2:
            raise ValueError("n_steps * n_envs must be > 1 (advantage normalisation).")
        self.batch_size = batch_size
        self.cost_limit = float(cost_limit)
        self.cost_measure = cost_measure
        # H, the episode horizon: it turns cost_limit into a rate, and stands in for the episode length when no
        # episode finished in a rollout (the env's TimeLimit; None without one)
        self.cost_horizon = env_horizon(self.env) if self.env is not None else None
        self.cost_rate_limit = None if cost_rate_limit is None else float(cost_rate_limit)
        # (SB3's load builds the model with _init_setup_model=False and no env, then restores the saved limit;
        # a model built from a source without an env takes its horizon from the env set_env brings.)
        if _init_setup_model and self.env is not None:
            self._set_rate_limit_from_horizon()
        self.projection = projection
        self.target_kl = target_kl
        self.max_projection_kl = max_projection_kl
        self.projection_estimate = projection_estimate
        self.cg_max_steps = cg_max_steps
        self.cg_damping = cg_damping
        self.line_search_shrinking_factor = line_search_shrinking_factor
        self.line_search_max_iter = line_search_max_iter
        self.n_critic_updates = n_critic_updates
        self.cost_confidence_sigmas = cost_confidence_sigmas
        self.normalize_advantage = normalize_advantage
        self._init_cost_accounting()
        self._n_rejected_updates = 0
        self.cost_gradient_rollouts = cost_gradient_rollouts(projection_estimate, self.uses_cost_limit)
        self._past_rollouts: deque[PastRollout] = deque(maxlen=self.cost_gradient_rollouts - 1)
        if _init_setup_model:
            self._setup_model()
            if source_model is not None:
                self._adopt_source(source_model)

    # ------------------------------------------------------------------ source
    @classmethod
    def load_source(
        cls: type[SelfPCPO],
        path: str | Path,
        env: GymEnv | str | None = None,
        vec_normalize_path: str | Path | None = None,
        **kwargs: Any,
    ) -> SelfPCPO:
        """
        Build the algorithm from a PPO checkpoint: the checkpoint's network (``policy_kwargs``), its actor
        and reward critic copied (outputs identical before any update), its VecNormalize statistics loaded.

        Without ``env`` the model is built from the checkpoint's observation and action spaces, as SB3's
        ``PPO.load(path)``: give it the target env with :meth:`set_env` before :meth:`learn` (that env then
        gets the source's VecNormalize statistics, and GRPCPO's Phase 1 runs on it at the first ``learn``).

        :param path: PPO zip or run folder (the zoo's ``logs/ppo/{env}_{id}`` works)
        :param env: the target env (an id such as "HopperShortLeg-v4", a gym.Env or a VecEnv); None: set it
            later with :meth:`set_env`
        :param vec_normalize_path: VecNormalize statistics (found next to the zip when None)
        :param kwargs: the algorithm's other hyperparameters
        """
        return cls("MlpPolicy", env, source=path, vec_normalize_path=vec_normalize_path, **kwargs)

    def _checkpoint_to_load(self) -> str | None:
        """:return: the checkpoint whose spaces and VecNormalize statistics the env must carry."""
        return self.source

    def _adopt_source(self, source_model: PPO) -> None:
        """Copy the source's actor and reward critic into the policy."""
        copy_source_weights(self.policy, source_model, where=str(self.source))

    def set_env(self, env: GymEnv | str, force_reset: bool = True) -> None:
        """
        As SB3's ``set_env`` (an env id is made first). The first env of a model built from a source without
        one (``load_source(path)``) is its target env, treated as the constructor treats ``env``: checked
        against the checkpoint's spaces, given the source's VecNormalize statistics and the model's seed; it
        may have any number of sub-envs; its time limit sets ``cost_horizon`` and the rate limit
        ``cost_limit / H`` when they were not given.

        :param env: the target env (an id, a gym.Env or a VecEnv)
        :param force_reset: reset the env before the next ``learn`` (SB3's default)
        """
        if isinstance(env, str):
            env = maybe_make_env(env, self.verbose)
        checkpoint = self._pending_target_env
        if checkpoint is None:
            super().set_env(env, force_reset)
            return
        venv = wrap_target_env(env, self, checkpoint.vec_normalize_path, where=str(checkpoint.model_path))
        if venv.num_envs * self.n_steps < 2:
            raise ValueError("n_steps * n_envs must be > 1 (advantage normalisation).")
        horizon = env_horizon(venv)
        if self._awaits_cost_rate_limit and horizon is None:
            raise ValueError(self._RATE_LIMIT_NEEDED)
        if venv.num_envs != self.n_envs:  # nothing was collected yet: the buffer is rebuilt for the env's size
            self.n_envs = venv.num_envs
            self.rollout_buffer = self.rollout_buffer_class(
                self.n_steps,
                self.observation_space,
                self.action_space,
                device=self.device,
                gamma=self.gamma,
                gae_lambda=self.gae_lambda,
                n_envs=self.n_envs,
                **self.rollout_buffer_kwargs,
            )
        if self.seed is not None:
            venv.seed(self.seed)  # as the constructor's set-up seeds its env
        super().set_env(venv, force_reset)
        self.cost_horizon = horizon
        if self._awaits_cost_rate_limit:
            self._set_rate_limit_from_horizon()
            self._install_constraint()
        self._pending_target_env = None

    # ------------------------------------------------------------------ set-up
    def _setup_model(self) -> None:
        super()._setup_model()
        if not self._awaits_cost_rate_limit:  # else the limit, and so the constraint, comes with set_env's env
            self._install_constraint()
        if self._pending_target_env is not None and self.env is not None:
            # SB3's load(path, env) of a model saved before it had an env: that env is its target env.
            self.set_env(self.env)

    @property
    def projection_kl_bound(self) -> float:
        """The cap on the KL of a projected step (``max_projection_kl``, default 5 x target_kl)."""
        return self.max_projection_kl if self.max_projection_kl is not None else 5.0 * self.target_kl

    def _excluded_save_params(self) -> list[str]:
        # The constraint is rebuilt from the saved hyperparameters; its mutable state travels in
        # ``_constraint_state``.
        return [*super()._excluded_save_params(), "constraint"]

    # ------------------------------------------------------------------ update
    def _actor_parameters(
        self, kl_div: th.Tensor, observations: th.Tensor
    ) -> tuple[list[nn.Parameter], Callable[..., th.Tensor]]:
        """
        :param kl_div: the mean KL to the old policy over ``observations``, with its graph
        :param observations: the batch
        :return: the parameters the KL depends on (the actor; critics' names contain "value" and are
            skipped as in sb3-contrib's TRPO) and the Fisher-vector product ``(v, retain_graph=True) -> H v``:
            the closed form of :class:`~sb3_grcpo.common.fisher.GaussianFisherProduct` where the actor is a
            diagonal-Gaussian MLP, else :meth:`hessian_vector_product` (sb3-contrib's double backward)
        """
        candidates = [param for name, param in self.policy.named_parameters() if "value" not in name and param.requires_grad]
        layers = gaussian_mlp_layers(self.policy)
        grads = th.autograd.grad(kl_div, candidates, create_graph=layers is None, allow_unused=True, retain_graph=True)
        actor_params = [param for param, grad in zip(candidates, grads, strict=True) if grad is not None]
        if layers is not None:
            return actor_params, GaussianFisherProduct(self.policy, layers, observations, actor_params, self.cg_damping)
        grad_kl = th.cat([grad.reshape(-1) for grad in grads if grad is not None])
        return actor_params, partial(self.hessian_vector_product, actor_params, grad_kl)

    def hessian_vector_product(
        self, params: list[nn.Parameter], grad_kl: th.Tensor, vector: th.Tensor, retain_graph: bool = True
    ) -> th.Tensor:
        """
        Fisher-vector product H v (Hessian of the mean KL, plus ``cg_damping * v``).

        :param params: actor parameters
        :param grad_kl: flat gradient of the mean KL, built with ``create_graph=True``
        :param vector: v
        :param retain_graph: keep the graph for further products
        """
        return flat_grad((grad_kl * vector).sum(), params, retain_graph=retain_graph) + self.cg_damping * vector

    def _surrogate_terms(self, batch: SurrogateBatch) -> tuple[th.Tensor, th.Tensor, th.Tensor]:
        """:return: the per-sample reward and cost surrogate terms (advantage times probability ratio) and the mean
        KL to the old policy."""
        distribution = self.policy.get_distribution(batch.data.observations)
        ratio = th.exp(distribution.log_prob(batch.actions) - batch.data.old_log_prob)
        kl_div = kl_divergence(distribution, batch.old_distribution).mean()
        return batch.advantages * ratio, batch.cost_advantages * ratio, kl_div

    def _surrogates(self, batch: SurrogateBatch) -> tuple[th.Tensor, th.Tensor, th.Tensor]:
        """:return: reward surrogate, cost surrogate (per-step means) and the mean KL to the old policy."""
        reward_terms, cost_terms, kl_div = self._surrogate_terms(batch)
        return reward_terms.mean(), cost_terms.mean(), kl_div

    @staticmethod
    def _set_flat(params: list[nn.Parameter], originals: list[th.Tensor], flat_step: th.Tensor) -> None:
        start = 0
        for param, original in zip(params, originals, strict=True):
            n_params = param.numel()
            param.data.copy_(original + flat_step[start : start + n_params].view_as(param))
            start += n_params

    def policy_gradients(self, data: CostRolloutBufferSamples) -> PolicyGradients:
        """
        The first half of an update, on one batch: the advantages as the surrogates use them, the reward and
        cost surrogate gradients g and a at the current policy, and the Fisher-vector product.

        :param data: the whole rollout as one batch
        """
        actions = data.actions.long().flatten() if isinstance(self.action_space, spaces.Discrete) else data.actions
        advantages = data.advantages
        if self.normalize_advantage:
            advantages = (advantages - advantages.mean()) / (advantages.std() + 1e-8)
        # Centred, not scaled: the cost surrogate keeps its units, so b can be compared with it.
        cost_advantages = data.cost_advantages - data.cost_advantages.mean()

        with th.no_grad():
            old_distribution = copy.copy(self.policy.get_distribution(data.observations))
        batch = SurrogateBatch(data, actions, advantages, cost_advantages, old_distribution)
        if self.projection_estimate == "in_sample":
            reward_surrogate, cost_surrogate, kl_div = self._surrogates(batch)
            actor_params, hvp = self._actor_parameters(kl_div, data.observations)
            g = flat_grad(reward_surrogate, actor_params, retain_graph=True)
            a = flat_grad(cost_surrogate, actor_params, retain_graph=True)
            halves = None
        else:
            # One surrogate graph, its per-sample terms summed over each half: g_A, g_B, a_A, a_B; g and a are their
            # sample-weighted means (the whole rollout's gradients).
            reward_terms, cost_terms, kl_div = self._surrogate_terms(batch)
            reward_surrogate = reward_terms.mean()
            actor_params, hvp = self._actor_parameters(kl_div, data.observations)
            in_a = cross_fit_halves(data.positions, self.n_steps, self.n_envs)
            share_a = float(in_a.float().mean())
            if not 0.0 < share_a < 1.0:
                raise ValueError("cross_fit needs a rollout of at least 2 steps (n_steps * n_envs >= 2).")
            half_gradients = [
                flat_grad(terms[mask].mean(), actor_params, retain_graph=True)
                for terms in (reward_terms, cost_terms)
                for mask in (in_a, ~in_a)
            ]
            halves = HalfGradients(*half_gradients, share_a=share_a, in_a=in_a)
            g = share_a * halves.g_a + (1.0 - share_a) * halves.g_b
            a = share_a * halves.a_a + (1.0 - share_a) * halves.a_b
        return PolicyGradients(
            batch=batch,
            reward_surrogate=reward_surrogate.item(),
            actor_params=actor_params,
            g=g,
            a=a,
            hvp=hvp,
            halves=halves,
        )

    def pool_cost_gradient(self, terms: PolicyGradients) -> PolicyGradients:
        """
        The update's gradients with the cost gradient pooled over the last :attr:`cost_gradient_rollouts` rollouts,
        then the current rollout kept for the next updates. Each half's a is the
        :func:`~sb3_grcpo.common.projection.pooled_mean` of the current rollout's half and, at the current policy,
        the importance-weighted cost-surrogate gradients of the same half of each earlier rollout; a is the halves'
        mean. g, the Fisher-vector product and the batch stay the current rollout's. With one rollout (K = 1: the
        papers' form, GRPCPO), ``terms`` itself.

        :param terms: the current rollout's gradients (:meth:`policy_gradients`, cross-fitted when K > 1)
        """
        halves = terms.halves
        if self.cost_gradient_rollouts == 1 or halves is None:
            return terms
        pooled = terms
        if self._past_rollouts:
            past = [self._past_cost_gradients(rollout, terms.actor_params) for rollout in reversed(self._past_rollouts)]
            a_a = pooled_mean([halves.a_a, *(grads[0] for grads in past)], POOLED_COST_DECAY)
            a_b = pooled_mean([halves.a_b, *(grads[1] for grads in past)], POOLED_COST_DECAY)
            pooled = terms._replace(a=halves_mean(a_a, a_b, halves.share_a), halves=halves._replace(a_a=a_a, a_b=a_b))
        batch = terms.batch
        # copies: the buffer's tensors can share memory with its arrays, which the next rollout overwrites
        self._past_rollouts.append(
            PastRollout(
                batch.data.observations.clone(),
                batch.actions.clone(),
                batch.data.old_log_prob.clone(),
                batch.cost_advantages.detach().clone(),
                halves.in_a,
            )
        )
        return pooled

    def _past_cost_gradients(self, past: PastRollout, actor_params: list[nn.Parameter]) -> tuple[th.Tensor, th.Tensor]:
        """The gradients at the current policy of one earlier rollout's importance-weighted cost surrogate,
        ``mean(A_C * pi_theta(a|s) / pi_k(a|s))``, on its half A and its half B."""
        distribution = self.policy.get_distribution(past.observations)
        terms = past.cost_advantages * th.exp(distribution.log_prob(past.actions) - past.log_prob)
        return (
            flat_grad(terms[past.in_a].mean(), actor_params, retain_graph=True),
            flat_grad(terms[~past.in_a].mean(), actor_params),
        )

    def train(self) -> None:
        """One PCPO update on the collected rollout: TRPO step, projection, backtracking, critics."""
        self.policy.set_training_mode(True)
        self._update_learning_rate(self.policy.optimizer)

        data: CostRolloutBufferSamples = next(self.rollout_buffer.get(batch_size=None))
        terms = self.pool_cost_gradient(self.policy_gradients(data))
        g, a, hvp = terms.g, terms.a, terms.hvp

        measurement = self.cost_measurement()
        held_cost = confident_cost(measurement.value, measurement.standard_error, self.cost_confidence_sigmas)
        linearization = self.constraint.linearize(held_cost, measurement.per_step_scale)
        a_eff = linearization.gradient_scale * a
        b = linearization.b

        x = solve_fisher_system(hvp, g, max_iter=self.cg_max_steps)
        estimates, p = self.constraint_estimates(terms, x, a_eff, linearization.gradient_scale)
        decision = constrained_step(
            x,
            g,
            a_eff,
            b,
            hvp,
            partial(solve_fisher_system, hvp, max_iter=self.cg_max_steps),
            self.target_kl,
            self.projection_kl_bound,
            kind=self.projection,
            cross_fitted=terms.halves is not None,
            r=estimates.r,
            s=estimates.s,
            p=p,
            # a violated constraint with a flat map: a pure natural-gradient step down the unscaled cost gradient a
            # (a_eff = slope * T * a is ~0 there)
            recovery_gradient=a if linearization.recovery else None,
        )
        accepted_fraction, kl_taken = self._backtrack(
            terms, decision.step, decision.kl_bound, decision.projected, decision.recovery
        )
        if accepted_fraction == 0.0:
            self._n_rejected_updates += 1

        value_loss, cost_value_loss = self._train_critics(terms.actor_params)
        self.constraint.update(measurement.value)
        self._constraint_state = self.constraint.state()
        self._n_updates += 1

        buffer = self.rollout_buffer
        self._log_update(
            {
                "value_loss": value_loss,
                "cost_value_loss": cost_value_loss,
                "explained_variance": explained_variance(buffer.values.flatten(), buffer.returns.flatten()),
                "cost_explained_variance": explained_variance(buffer.cost_values.flatten(), buffer.cost_returns.flatten()),
                "policy_objective": terms.reward_surrogate,
                "cost_measure": self.cost_measure,
                "measured_cost": measurement.value,
                "measured_cost_standard_error": measurement.standard_error,
                **({"held_cost": held_cost} if self.cost_confidence_sigmas > 0 else {}),
                "cost_rate": measurement.cost_rate,
                **({"episode_cost": measurement.value} if self.cost_measure == "episode" else {}),
                "episode_length": measurement.episode_length,
                "cost_window_episodes": measurement.n_episodes,
                "b": b,
                "projection_active": float(decision.projected),
                "violated_unprojected": float(b > 0.0 and not decision.projected),
                "recovery": float(linearization.recovery),
                "capped_recovery": float(decision.capped_recovery),
                "constraint_prediction": decision.prediction,
                "constraint_prediction_in_sample": predicted_violation(x, g, b, self.target_kl, estimates.r_in_sample),
                "a_signal_share": estimates.signal_share,
                "projection_kl_raw": decision.raw_kl,
                "kl": kl_taken,
                "step_fraction": accepted_fraction,
                "is_line_search_success": float(accepted_fraction > 0),
                "rejected_update_share": self._n_rejected_updates / (self._n_updates or 1),
            }
        )

    def constraint_estimates(
        self, terms: PolicyGradients, x: th.Tensor, a_eff: th.Tensor, gradient_scale: float
    ) -> tuple[ConstraintEstimates, th.Tensor | None]:
        """
        The inner products that decide the projection (``r``, an estimate of a_eff' H^-1 g) and size its
        correction (``s``, of the metric's a_eff' M^-1 a_eff), with ``a_eff = gradient_scale * a``.

        In sample (``projection_estimate="in_sample"``): ``r = a_eff . x`` and the in-sample s. Cross-fitted: each
        half's a_eff is solved with the whole rollout's Fisher, ``p_A = H^-1 a_A``, ``p_B = H^-1 a_B``, and every
        product pairs one half with the other (:func:`~sb3_grcpo.common.projection.cross_fitted_product`), so the
        noise g and a share leaves them unbiased. The correction's direction, the whole rollout's H^-1 a_eff, is
        the halves' share-weighted mean of p_A and p_B (:func:`~sb3_grcpo.common.projection.halves_mean`; a_eff is
        that mean of a_A and a_B), so the update solves three systems, not four.

        :param terms: the update's gradients (with :class:`HalfGradients` when cross-fitted)
        :param x: H^-1 g
        :param a_eff: the whole rollout's ``gradient_scale * a``
        :param gradient_scale: the linearisation's factor on a
        :return: the estimates, and H^-1 a_eff where the halves' solves give it (None in sample, where it is solved
            only when the projection is active)
        """
        r_in_sample = float(th.dot(a_eff, x))
        halves = terms.halves
        if halves is None:
            return ConstraintEstimates(r_in_sample, None, r_in_sample, math.nan), None
        a_a, a_b = gradient_scale * halves.a_a, gradient_scale * halves.a_b
        p_a = solve_fisher_system(terms.hvp, a_a, max_iter=self.cg_max_steps)
        p_b = solve_fisher_system(terms.hvp, a_b, max_iter=self.cg_max_steps)
        r = cross_fitted_product(halves.g_a, halves.g_b, p_a, p_b)
        s_kl = cross_fitted_product(a_a, a_b, p_a, p_b)
        p = halves_mean(p_a, p_b, halves.share_a)
        s_in_sample = float(th.dot(a_eff, p))
        s = s_kl if self.projection == "kl" else float(th.dot(a_a, a_b))
        signal_share = s_kl / s_in_sample if s_in_sample > 0.0 else math.nan
        return ConstraintEstimates(r, s, r_in_sample, signal_share), p

    def _backtrack(
        self, terms: PolicyGradients, step: th.Tensor, kl_bound: float, projection_active: bool, recovery: bool
    ) -> tuple[float, float]:
        """
        Backtracking along the (projected) step: accept the first fraction that passes
        :func:`line_search_accepts`. If none passes, or the step is zero, the parameters are left
        unchanged and the fraction is 0.

        :param terms: the update's batch, actor parameters and reward surrogate before the step
        :param step: the full step of the actor parameters
        :param kl_bound: the largest KL a fraction may take
        :param projection_active: the step was projected
        :param recovery: the step is a pure cost-decreasing recovery step
        :return: the accepted step fraction (0 if none) and the KL taken
        """
        actor_params = terms.actor_params
        if not bool(th.any(step != 0)):
            return 0.0, 0.0
        originals = [param.detach().clone() for param in actor_params]
        fraction = 1.0
        with th.no_grad():
            for _ in range(self.line_search_max_iter):
                self._set_flat(actor_params, originals, fraction * step)
                reward_surrogate, cost_surrogate, kl_div = self._surrogates(terms.batch)
                if line_search_accepts(
                    kl_div.item(),
                    kl_bound,
                    reward_surrogate.item() - terms.reward_surrogate,
                    cost_surrogate.item(),
                    projection_active,
                    recovery,
                ):
                    return fraction, kl_div.item()
                fraction *= self.line_search_shrinking_factor
            self._set_flat(actor_params, originals, th.zeros_like(step))
        return 0.0, 0.0

    def _train_critics(self, actor_params: list[nn.Parameter]) -> tuple[float, float]:
        """
        Regress V on the reward returns and V_C on the cost returns: ``n_critic_updates`` epochs of
        shuffled minibatches, one joint loss per minibatch, the sum of the two critics' mean squared errors (the
        critics share no parameters, so the sum trains each on its own target). Both critics are evaluated in one
        pass (:meth:`~sb3_grcpo.common.policies.CostActorCriticPolicy.critic_values`). The data are made tensors
        once, not per minibatch.

        :param actor_params: the actor's parameters, whose gradients are dropped before each step
        :return: the mean over minibatches of the reward critic's loss and of the cost critic's
        """
        buffer = self.rollout_buffer
        observations = buffer.to_torch(buffer.observations)
        returns = buffer.to_torch(buffer.returns.flatten())
        cost_returns = buffer.to_torch(buffer.cost_returns.flatten())
        value_losses, cost_value_losses = [], []
        for _ in range(self.n_critic_updates):
            for idx in th.randperm(len(returns), device=self.device).split(self.batch_size):
                values, cost_values = self.policy.critic_values(observations[idx])
                value_loss = F.mse_loss(values, returns[idx])
                cost_value_loss = F.mse_loss(cost_values, cost_returns[idx])
                self.policy.optimizer.zero_grad()
                (value_loss + cost_value_loss).backward()
                for param in actor_params:  # shared layers must not move outside the trust region
                    param.grad = None
                self.policy.optimizer.step()
                value_losses.append(value_loss.detach())
                cost_value_losses.append(cost_value_loss.detach())
        return th.stack(value_losses).mean().item(), th.stack(cost_value_losses).mean().item()

    def fit_cost_critic(self, observations: np.ndarray, cost_returns: np.ndarray, n_epochs: int = 10) -> float:
        """
        Regress the cost critic V_C alone on given (observation, cost-return) pairs, e.g. to warm-start
        it on reference rollouts.

        :param observations: observations as the policy sees them, shape ``(N, *obs_shape)``
        :param cost_returns: targets, shape (N,)
        :param n_epochs: passes over the data in minibatches of ``batch_size``
        :return: the last epoch's mean loss
        """
        obs = obs_as_tensor(np.asarray(observations, dtype=np.float32), self.device)
        targets = th.as_tensor(np.asarray(cost_returns, dtype=np.float32), device=self.device)
        cost_params = list(self.policy.cost_value_net.parameters())
        optimizer = th.optim.Adam(cost_params, lr=self.lr_schedule(1.0))
        losses: list[float] = []
        for _ in range(n_epochs):
            losses = []
            for idx in th.randperm(len(targets)).split(self.batch_size):
                loss = F.mse_loss(self.policy.predict_cost_values(obs[idx]).flatten(), targets[idx])
                optimizer.zero_grad()
                loss.backward()
                optimizer.step()
                losses.append(loss.item())
        return float(np.mean(losses)) if losses else math.nan

    def learn(
        self: SelfPCPO,
        total_timesteps: int,
        callback: MaybeCallback = None,
        log_interval: int = 1,
        tb_log_name: str = "PCPO",
        reset_num_timesteps: bool = True,
        progress_bar: bool = False,
    ) -> SelfPCPO:
        if self.env is None:
            raise ValueError(
                f"{type(self).__name__}.learn() has no env to learn in: pass env= to load_source (or to the "
                "constructor), or call model.set_env(env) first."
            )
        return super().learn(
            total_timesteps=total_timesteps,
            callback=callback,
            log_interval=log_interval,
            tb_log_name=tb_log_name,
            reset_num_timesteps=reset_num_timesteps,
            progress_bar=progress_bar,
        )
