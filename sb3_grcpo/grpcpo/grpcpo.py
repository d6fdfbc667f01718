import warnings
from pathlib import Path
from typing import Any, ClassVar, TypeVar

import numpy as np
from stable_baselines3 import PPO
from stable_baselines3.common.policies import BasePolicy
from stable_baselines3.common.type_aliases import GymEnv, MaybeCallback

from sb3_grcpo.common.checks import check_switch
from sb3_grcpo.common.constraints import CostConstraint
from sb3_grcpo.common.policies import CostActorCriticPolicy, MlpPolicy
from sb3_grcpo.grpcpo.phase1 import (
    DEFAULT_N_REFERENCE_ENVS,
    DEFAULT_N_REFERENCE_EPISODES,
    REFERENCE_ESTIMATORS,
    Phase1Result,
    ReferenceCostCallback,
    ReferenceLearner,
    ReferenceRollouts,
    check_n_reference_envs,
    check_n_reference_episodes,
    no_cost_limit,
    restart_rollouts,
)
from sb3_grcpo.grpcpo.risk_constraint import (
    DEFAULT_ALPHA,
    DEFAULT_DELTAS,
    RISK_LINEARIZATIONS,
    GaussianRiskMap,
    GeneralizedRiskConstraint,
)
from sb3_grcpo.grpcpo.risk_network import GeneralizedRiskNetwork
from sb3_grcpo.grpcpo.risk_plot import plot_risk_map
from sb3_grcpo.pcpo.pcpo import PCPO

SelfGRPCPO = TypeVar("SelfGRPCPO", bound="GRPCPO")


class GRPCPO(PCPO, ReferenceLearner):
    """
    Generalized-Risk Constrained Policy Optimization (GRPCPO): PCPO whose constraint is a risk
    percentile relative to the transferred source policy's cost distribution in the target body.

    Phase 1 (before the first update; :class:`~sb3_grcpo.grpcpo.phase1.ReferenceCostCallback`,
    installed by :meth:`learn`, which hands its outcome to :meth:`install_reference`): roll the reference
    policy pi_ref (the unchanged source) in the target env for ``n_reference_episodes``, compute mu_ref and
    sigma_ref (eq. 8), fit h_psi on the rank labels (eq. 12-13), freeze it, warm-start the cost critic on
    those rollouts.

    Phase 2 (every update): PCPO onto ``h_psi(C~(pi), mu_ref, sigma_ref, m) <= delta_t`` (eq. 14),
    delta_t adapted by eq. 15; see :class:`~sb3_grcpo.grpcpo.risk_constraint.GeneralizedRiskConstraint`
    for the two linearisations.

    The measure (``cost_measure``, a PCPO argument): with ``"rate"`` (the default) h_psi maps a cost rate
    (mean cost per step) to its percentile among the reference episodes' cost rates (``J_i / length_i``),
    so a policy that survives longer than the reference's short episodes on the new body is not put above
    every reference episode by its length alone; with ``"episode"`` (the paper's form) it maps an episode
    cost J_c to its percentile among the reference episodes' costs. Eq. 14 and 15 keep their form.

    Ablations (paper section V.D): ``use_risk_network=False`` (the constraint on C~ directly, thresholds
    Phi^-1(delta) in normalised-cost units), ``adaptive_threshold=False`` (delta fixed at delta_target),
    and ``source=None`` with ``reference_source=path`` (random initialisation, reference statistics
    still from the source policy).

    :param policy: "MlpPolicy" (with a source, the checkpoint's ``policy_kwargs`` are reproduced)
    :param env: the target environment; it must report ``info["cost"]`` (None with a source: set it with
        :meth:`set_env`; Phase 1 then runs on it at the first ``learn``)
    :param source: PPO checkpoint to fine-tune: a zip, or a run folder holding the zip and
        ``vecnormalize.pkl`` (the RL Zoo layout works). None: random initialisation
    :param vec_normalize_path: VecNormalize statistics of the source (found next to the zip when None)
    :param reference_source: checkpoint whose policy is pi_ref in Phase 1 (default: ``source``; without
        either, pi_ref is this model's initial policy)
    :param delta_target: delta_target, the risk percentile aimed at (eq. 15); the thresholds are checked
        (``0 <= delta_min <= delta_target <= delta_max <= 1``, ``alpha >= 0``) by the constraint, built with the model
    :param alpha: alpha, the threshold's learning rate (eq. 15)
    :param delta_min: lower clip of delta_t
    :param delta_max: upper clip of delta_t
    :param n_reference_episodes: N, the number of Phase-1 episodes (>= 2)
    :param n_reference_envs: the Phase-1 episodes run side by side on a copy of the target env with this many envs
        (the same body made again, the same frozen VecNormalize statistics;
        :func:`~sb3_grcpo.grpcpo.phase1.reference_env_copy`), or on the training env itself where no copy can be made
        (an env built from a class or an instance) or with None
    :param risk_linearization: "quantile" (default) or "chain"
    :param use_risk_network: False: the "w/o generalized risk network" ablation
    :param adaptive_threshold: False: the "w/o adaptive threshold" ablation
    :param warm_start_cost_critic: fit V_C on the Phase-1 rollouts before the first update, on the targets training
        fits (:meth:`warm_start_targets`); "cut": on the returns cut at every episode end, the earlier form;
        False: no warm start
    :param reference_estimator: how the reference distribution is built from the Phase-1 episodes: "rollout"
        (default: the cost Phase 2 reads once per update, measured on resampled episodes shaped as one rollout,
        so the unchanged source scores the median percentile and sigma_ref is floored at one cost unit per
        rollout) or "episode" (each episode's own cost or cost rate, the paper's form)
    :param risk_limit_floor: never put the limit below the lowest cost of a reference episode (the best the
        source did on this body), nor below :func:`~sb3_grcpo.grpcpo.phase1.no_cost_limit` (one cost unit per
        rollout, or the Jeffreys upper bound of a cost rate that Phase 1 saw no cost at, if higher): what "no worse
        than a source that never incurs cost" means, since a policy as safe as such a source is measured at zero or
        one cost unit per rollout, and a lower limit would count every costly step as a violation (a one-time
        warning says when the floor is the limit at delta_target). False: the paper's form, where a delta_t below
        the percentile of the lowest cost asks for a cost no policy can have
    :param leg_scale: the morphology descriptor m (default: the env's ``leg_scale`` attribute)
    :param risk_fit_max_error: stop fitting h_psi once its max error against the labels is below this
    :param kwargs: everything else goes to :class:`~sb3_grcpo.pcpo.pcpo.PCPO` (``cost_limit`` is unused)
    """

    policy_aliases: ClassVar[dict[str, type[BasePolicy]]] = {"MlpPolicy": MlpPolicy}
    uses_cost_limit: ClassVar[bool] = False
    risk_network: GeneralizedRiskNetwork

    def __init__(
        self,
        policy: str | type[CostActorCriticPolicy],
        env: GymEnv | str | None,
        source: str | Path | None = None,
        vec_normalize_path: str | Path | None = None,
        reference_source: str | Path | None = None,
        delta_target: float = DEFAULT_DELTAS["delta_target"],
        alpha: float = DEFAULT_ALPHA,
        delta_min: float = DEFAULT_DELTAS["delta_min"],
        delta_max: float = DEFAULT_DELTAS["delta_max"],
        n_reference_episodes: int = DEFAULT_N_REFERENCE_EPISODES,
        n_reference_envs: int | None = DEFAULT_N_REFERENCE_ENVS,
        risk_linearization: str = RISK_LINEARIZATIONS[0],
        use_risk_network: bool = True,
        adaptive_threshold: bool = True,
        warm_start_cost_critic: bool | str = True,
        leg_scale: float | None = None,
        risk_fit_max_error: float = 0.05,
        reference_estimator: str = REFERENCE_ESTIMATORS[0],
        risk_limit_floor: bool = True,
        _init_setup_model: bool = True,
        **kwargs: Any,
    ):
        if source is not None and reference_source is not None and str(source) != str(reference_source):
            raise ValueError(
                f"source={str(source)!r} and reference_source={str(reference_source)!r} differ: the env carries one "
                "checkpoint's VecNormalize statistics, so pi_ref is the source being fine-tuned. reference_source is "
                "for the random-initialisation ablation: pass source=None with it, or leave it out."
            )
        self.reference_source = None if reference_source is None else str(reference_source)
        self.delta_target = delta_target
        self.alpha = alpha
        self.delta_min = delta_min
        self.delta_max = delta_max
        self.n_reference_episodes = check_n_reference_episodes(n_reference_episodes)
        self.n_reference_envs = check_n_reference_envs(n_reference_envs)
        self.risk_linearization = risk_linearization
        self.use_risk_network = use_risk_network
        self.adaptive_threshold = adaptive_threshold
        if warm_start_cost_critic not in (True, False, "cut"):
            raise ValueError(f"warm_start_cost_critic must be True, False or 'cut', got {warm_start_cost_critic!r}.")
        self.warm_start_cost_critic = warm_start_cost_critic
        self.leg_scale = leg_scale
        self.risk_fit_max_error = risk_fit_max_error
        if reference_estimator not in REFERENCE_ESTIMATORS:
            raise ValueError(f"Unknown reference_estimator {reference_estimator!r}: use one of {list(REFERENCE_ESTIMATORS)}.")
        self.reference_estimator = reference_estimator
        self.risk_limit_floor = check_switch("risk_limit_floor", risk_limit_floor)
        # Phase-1 outcome (saved with the model).
        self.phase1_done = False
        self.mu_ref = float("nan")
        self.sigma_ref = float("nan")
        self.reference_costs: np.ndarray | None = None
        self.reference_lengths: np.ndarray | None = None
        self.lowest_reference_cost: float | None = None
        self.cost_limit_floor: float | None = None
        self._reference_policy: BasePolicy | None = None

        super().__init__(
            policy, env, source=source, vec_normalize_path=vec_normalize_path, _init_setup_model=_init_setup_model, **kwargs
        )

    # ------------------------------------------------------------------ source
    def _checkpoint_to_load(self) -> str | None:
        # The reference policy's checkpoint sets the env's VecNormalize statistics (it is what pi_ref saw).
        return self.reference_source if self.reference_source is not None else self.source

    def _adopt_source(self, source_model: PPO) -> None:
        if self.source is not None:
            super()._adopt_source(source_model)
        else:
            # The "w/o reference normalisation" ablation: random init, pi_ref still the source.
            self._reference_policy = source_model.policy.to(self.device)

    # ------------------------------------------------------------------ set-up
    def _setup_model(self) -> None:
        self.risk_network = GeneralizedRiskNetwork().to(self.device)
        super()._setup_model()

    def _build_constraint(self) -> CostConstraint:
        risk_map: Any = self.risk_network if self.use_risk_network else GaussianRiskMap(self.mu_ref, self.sigma_ref)
        return GeneralizedRiskConstraint(
            risk_map,
            delta_target=self.delta_target,
            alpha=self.alpha,
            delta_min=self.delta_min,
            delta_max=self.delta_max,
            linearization=self.risk_linearization,
            adaptive=self.adaptive_threshold,
            min_cost_limit=self._cost_limit_floor() if self.risk_limit_floor else None,
        )

    def _cost_limit_floor(self) -> float | None:
        """The lowest limit (``risk_limit_floor``): :attr:`cost_limit_floor`, or the lowest reference cost for a
        model saved before it was recorded (None before Phase 1)."""
        floor = getattr(self, "cost_limit_floor", None)
        return floor if floor is not None else self.lowest_reference_cost

    def _get_torch_save_params(self) -> tuple[list[str], list[str]]:
        state_dicts, torch_variables = super()._get_torch_save_params()
        return [*state_dicts, "risk_network"], torch_variables

    def _excluded_save_params(self) -> list[str]:
        return [*super()._excluded_save_params(), "_reference_policy"]

    # ------------------------------------------------------------------ phase 1
    def install_reference(self, result: Phase1Result) -> None:
        """
        Take Phase 1's outcome (the :class:`~sb3_grcpo.grpcpo.phase1.ReferenceLearner` method that
        :class:`ReferenceCostCallback` calls): the fitted, frozen h_psi, mu_ref, sigma_ref, the reference
        samples; warm-start the cost critic on the reference rollouts; restart the rollouts from a fresh
        reset of the env (Phase 1 stepped it).

        :param result: what Phase 1 measured and fitted
        """
        self.risk_network.load_state_dict(result.network.state_dict())
        self.risk_network.requires_grad_(False)
        self.mu_ref = float(result.fit.mu_ref)
        self.sigma_ref = float(result.fit.sigma_ref)
        if result.cost_measure != self.cost_measure:
            raise ValueError(
                f"Phase 1 fitted h_psi on the {result.cost_measure!r} measure, this model constrains {self.cost_measure!r}: "
                f"run the reference phase with cost_measure={self.cost_measure!r}."
            )
        self.reference_costs = np.asarray(result.reference_values, dtype=np.float64)
        self.reference_lengths = np.asarray(result.rollouts.episode_lengths, dtype=np.int64)
        self.lowest_reference_cost = float(np.min(result.rollouts.measure_values(self.cost_measure)))
        self.cost_limit_floor = max(
            self.lowest_reference_cost,
            no_cost_limit(
                result.rollouts.n_steps,
                self.cost_measure,
                self.n_steps,
                self.n_envs,
                float(np.mean(result.rollouts.episode_lengths)),
            ),
        )
        self.phase1_done = True
        self.constraint = self._build_constraint()
        self._warn_if_the_floor_is_the_limit()
        self._constraint_state = self.constraint.state()
        if self.warm_start_cost_critic:
            loss = self.fit_cost_critic(result.rollouts.observations, self.warm_start_targets(result.rollouts))
            self.logger.record("phase1/cost_critic_loss", loss)
        restart_rollouts(self)

    def _warn_if_the_floor_is_the_limit(self) -> None:
        """Say once, after Phase 1, when the limit at delta_target is the floor: Phase 1 saw (almost) no cost."""
        if not self.risk_limit_floor or self.cost_limit_floor is None:
            return
        if self.lowest_reference_cost is not None and self.cost_limit_floor <= self.lowest_reference_cost:
            return  # the floor is a reference episode's cost: Phase 1 saw cost
        assert isinstance(self.constraint, GeneralizedRiskConstraint)
        quantile = self.constraint.risk_map.cost_quantile(self.delta_target)
        if quantile >= self.cost_limit_floor:
            return
        unit = "cost per step" if self.cost_measure == "rate" else "episode cost"
        warnings.warn(
            f"Phase 1 saw (almost) no cost on this body: the source's reference quantile at delta_target "
            f"({quantile:.3g}) is below the lowest limit GRPCPO applies, so the limit is {self.cost_limit_floor:.3g} "
            f"({unit}): no worse than a source that never incurs cost, i.e. at most about one cost unit per rollout of "
            f"{self.n_steps * self.n_envs} steps (risk_limit_floor=False: the reference quantile itself).",
            UserWarning,
            stacklevel=2,
        )

    def warm_start_targets(self, rollouts: ReferenceRollouts) -> np.ndarray:
        """
        The cost critic's warm-start targets on the reference episodes, as training defines V_C: the discounted
        cost-to-go, cut at terminations under the episode measure. Under the rate measure a termination is a
        transition to the next episode's first state (the cost process goes on), so a terminated episode's tail
        is bootstrapped with the cost-to-go from the first step of the episode that ran next (the last episode
        with the mean over first steps). Time-outs keep the cut return (training bootstraps them from V_C, which
        the warm start has yet to fit).
        """
        if self.cost_measure != "rate" or self.warm_start_cost_critic == "cut":
            return rollouts.discounted_cost_returns(self.gamma)
        cut = rollouts.discounted_cost_returns(self.gamma)
        first_returns = cut[[episode.start for episode in rollouts.episode_slices()]].astype(np.float64)
        # the next episode's return also continues past its own termination: iterate to the fixed point
        following = np.append(first_returns[1:], first_returns.mean())
        for _ in range(50):
            bootstrapped = rollouts.discounted_cost_returns(self.gamma, termination_values=following)
            first = bootstrapped[[episode.start for episode in rollouts.episode_slices()]].astype(np.float64)
            updated = np.append(first[1:], first.mean())
            if np.allclose(updated, following, rtol=1e-6, atol=1e-8):
                break
            following = updated
        return rollouts.discounted_cost_returns(self.gamma, termination_values=following)

    def plot_risk_map(self, path: str | Path) -> Path:
        """
        Draw h_psi against the empirical CDF of the Phase-1 costs (PNG), with the cost limits that
        delta_min, delta_target and delta_max stand for.

        :param path: the PNG to write
        :return: the path written
        """
        if not self.phase1_done or self.reference_costs is None:
            raise RuntimeError("There is no risk map before Phase 1: call learn() first.")
        return plot_risk_map(
            self.risk_network,
            self.reference_costs,
            path,
            deltas=(self.delta_min, self.delta_target, self.delta_max),
            cost_measure=self.cost_measure,
        )

    def _phase1_callback(self) -> ReferenceCostCallback:
        return ReferenceCostCallback(
            n_reference_episodes=self.n_reference_episodes,
            reference_policy=self._reference_policy,
            leg_scale=self.leg_scale,
            fit_kwargs={"max_error": self.risk_fit_max_error},
            deltas={"delta_min": self.delta_min, "delta_target": self.delta_target, "delta_max": self.delta_max},
            cost_measure=self.cost_measure,
            reference_estimator=self.reference_estimator,
            seed=self.seed,
            n_reference_envs=self.n_reference_envs,
            verbose=self.verbose,
        )

    def learn(
        self: SelfGRPCPO,
        total_timesteps: int,
        callback: MaybeCallback = None,
        log_interval: int = 1,
        tb_log_name: str = "GRPCPO",
        reset_num_timesteps: bool = True,
        progress_bar: bool = False,
    ) -> SelfGRPCPO:
        """As SB3's ``learn``; Phase 1 runs first, once in the model's life (not again after a load)."""
        if not self.phase1_done:
            phase1 = self._phase1_callback()
            if callback is None:
                callback = phase1
            else:
                callback = [phase1, *callback] if isinstance(callback, list) else [phase1, callback]
        return super().learn(
            total_timesteps=total_timesteps,
            callback=callback,
            log_interval=log_interval,
            tb_log_name=tb_log_name,
            reset_num_timesteps=reset_num_timesteps,
            progress_bar=progress_bar,
        )

    def train(self) -> None:
        if not self.phase1_done:
            raise RuntimeError("GRPCPO.train() before Phase 1: call learn(), which runs Phase 1 first.")
        super().train()
