from typing import Any, ClassVar, TypeVar

import numpy as np
import torch as th
from gymnasium import spaces
from stable_baselines3 import PPO
from stable_baselines3.common.policies import BasePolicy
from stable_baselines3.common.type_aliases import GymEnv, MaybeCallback, Schedule
from stable_baselines3.common.utils import explained_variance
from torch.nn import functional as F

from sb3_grcpo.common.buffers import CostRolloutBuffer
from sb3_grcpo.common.checks import check_cost_limits
from sb3_grcpo.common.constraints import AbsoluteCostConstraint
from sb3_grcpo.common.cost_rollouts import CostRolloutMixin
from sb3_grcpo.common.costs import (
    DEFAULT_COST_MEASURE,
    env_horizon,
)
from sb3_grcpo.common.policies import CostActorCriticPolicy, MlpPolicy
from sb3_grcpo.ppolag.pid import PIDGains, PIDLagrangian, lagrangian_advantages

SelfPPOLag = TypeVar("SelfPPOLag", bound="PPOLag")


def clipped_values(values: th.Tensor, old_values: th.Tensor, clip_range: float | None) -> th.Tensor:
    """
    The critic's prediction its loss is taken on: ``values`` itself (``clip_range`` None), or the old prediction
    moved by at most ``clip_range`` towards it (PPO's value clipping).

    :param values: the critic's current predictions
    :param old_values: its predictions when the rollout was collected
    :param clip_range: the largest move, or None
    """
    if clip_range is None:
        return values
    return old_values + th.clamp(values - old_values, -clip_range, clip_range)


class PPOLag(CostRolloutMixin, PPO):
    """
    PPO-Lagrangian with a PID multiplier: PPO (clip version) whose policy loss is the clipped surrogate of
    ``(A_r - lambda A_c) / (1 + lambda)``, with the multiplier lambda updated once per rollout by the PID
    Lagrangian method (Stooke, Achiam, Abbeel, ICML 2020; :mod:`sb3_grcpo.ppolag.pid`).

    Paper: https://arxiv.org/abs/2007.03964

    Each update first measures the rollout's cost J_C and moves lambda (up while J_C is above its limit d, down to 0
    while below), then runs PPO's epochs of minibatch updates on the penalised advantages. The defaults of the gains
    are OmniSafe's CPPOPID (K_p 0.1, K_i 0.01, K_d 0.01, d_delay 10, moving averages 0.95, lambda_0 0.001,
    lambda_max 100); ``pid_kp=0, pid_kd=0`` is the classic PPO-Lagrangian, lambda the integral of ``K_i (J_C - d)``.

    Rollouts, costs and the cost critic are PCPO's: the rollout is collected into a :class:`CostRolloutBuffer`
    reading ``info["cost"]`` at every step, both critics (the policy's V and V_C) are evaluated after it in one
    batched pass, and the cost advantages are GAE with the same gamma and lambda as the reward, centred over the
    rollout, not scaled. The cost critic is trained beside the reward critic on the cost returns
    (``vf_coef`` weighs both losses).

    What is constrained (``cost_measure``, as for PCPO):

    - ``"rate"`` (default): the rollout's mean cost per step against ``cost_rate_limit`` (by default
      ``cost_limit / H``, H the env's horizon). The multiplier sees both multiplied by H, as episode costs, so the
      gains mean the same under both measures;
    - ``"episode"``: the mean episode cost of the episodes that finished in the rollout, against ``cost_limit``.

    :param policy: The policy model to use ("MlpPolicy" or a :class:`CostActorCriticPolicy` subclass)
    :param env: The environment to learn from (if registered in Gym, can be str); it must report ``info["cost"]``
    :param learning_rate: The learning rate of the actor and both critics, it can be a function
        of the current progress remaining (from 1 to 0)
    :param n_steps: The number of steps to run for each environment per update
    :param batch_size: Minibatch size
    :param n_epochs: Number of epochs when optimizing the surrogate loss
    :param gamma: Discount factor (reward and cost)
    :param gae_lambda: GAE's lambda (reward and cost)
    :param clip_range: Clipping parameter of the policy loss, it can be a function of the current progress
        remaining (from 1 to 0)
    :param clip_range_vf: Clipping parameter of both critics' predictions (None: no clipping)
    :param normalize_advantage: Whether to normalise the reward advantages (per minibatch, as PPO)
    :param ent_coef: Entropy coefficient for the loss calculation
    :param vf_coef: Coefficient of the two critic losses in the loss
    :param max_grad_norm: The maximum value for the gradient clipping
    :param use_sde: Whether to use generalized State Dependent Exploration (gSDE)
    :param sde_sample_freq: Sample a new noise matrix every n steps when using gSDE
    :param target_kl: Stop an update's epochs early when the approximate KL exceeds 1.5 times this (None: never)
    :param cost_limit: d, the largest allowed mean episode cost (for ``cost_measure="rate"`` an episode budget over
        the env's horizon H, unless ``cost_rate_limit`` is given)
    :param cost_measure: "rate" (mean cost per step; default) or "episode" (mean episode cost)
    :param cost_rate_limit: the largest allowed mean cost per step for "rate" (None: ``cost_limit / H``)
    :param pid_kp: K_p, the gain on the moving average of the violation ``J_C - d``
    :param pid_ki: K_i, the integral gain
    :param pid_kd: K_d, the gain on the rise of the cost's moving average over ``pid_d_delay`` updates
    :param pid_d_delay: how many updates back the derivative term compares with
    :param pid_p_ema_alpha: the weight of the past in the violation's moving average, in [0, 1)
    :param pid_d_ema_alpha: the weight of the past in the cost's moving average, in [0, 1)
    :param multiplier_init: lambda_0, the multiplier (and the integral) before the first update
    :param multiplier_max: the largest multiplier (``float("inf")``: no cap)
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
    multiplier: PIDLagrangian
    constraint: AbsoluteCostConstraint

    def __init__(
        self,
        policy: str | type[CostActorCriticPolicy],
        env: GymEnv | str,
        learning_rate: float | Schedule = 3e-4,
        n_steps: int = 2048,
        batch_size: int = 64,
        n_epochs: int = 10,
        gamma: float = 0.99,
        gae_lambda: float = 0.95,
        clip_range: float | Schedule = 0.2,
        clip_range_vf: float | Schedule | None = None,
        normalize_advantage: bool = True,
        ent_coef: float = 0.0,
        vf_coef: float = 0.5,
        max_grad_norm: float = 0.5,
        use_sde: bool = False,
        sde_sample_freq: int = -1,
        target_kl: float | None = None,
        cost_limit: float = 25.0,
        cost_measure: str = DEFAULT_COST_MEASURE,
        cost_rate_limit: float | None = None,
        pid_kp: float = 0.1,
        pid_ki: float = 0.01,
        pid_kd: float = 0.01,
        pid_d_delay: int = 10,
        pid_p_ema_alpha: float = 0.95,
        pid_d_ema_alpha: float = 0.95,
        multiplier_init: float = 0.001,
        multiplier_max: float = 100.0,
        stats_window_size: int = 100,
        tensorboard_log: str | None = None,
        policy_kwargs: dict[str, Any] | None = None,
        verbose: int = 0,
        seed: int | None = None,
        device: th.device | str = "auto",
        _init_setup_model: bool = True,
    ):
        check_cost_limits(cost_limit, cost_measure, cost_rate_limit)
        self.pid_gains = PIDGains(pid_kp, pid_ki, pid_kd, pid_d_delay, pid_p_ema_alpha, pid_d_ema_alpha, multiplier_max)
        self.multiplier_init = multiplier_init
        PIDLagrangian(self.pid_gains, multiplier_init)  # refuses a bad multiplier_init before the env is built
        super().__init__(
            policy,
            env,
            learning_rate=learning_rate,
            n_steps=n_steps,
            batch_size=batch_size,
            n_epochs=n_epochs,
            gamma=gamma,
            gae_lambda=gae_lambda,
            clip_range=clip_range,
            clip_range_vf=clip_range_vf,
            normalize_advantage=normalize_advantage,
            ent_coef=ent_coef,
            vf_coef=vf_coef,
            max_grad_norm=max_grad_norm,
            use_sde=use_sde,
            sde_sample_freq=sde_sample_freq,
            rollout_buffer_class=CostRolloutBuffer,
            target_kl=target_kl,
            stats_window_size=stats_window_size,
            tensorboard_log=tensorboard_log,
            policy_kwargs=policy_kwargs,
            verbose=verbose,
            seed=seed,
            device=device,
            _init_setup_model=False,
        )
        self.cost_limit = float(cost_limit)
        self.cost_measure = cost_measure
        self.cost_rate_limit = None if cost_rate_limit is None else float(cost_rate_limit)
        # H, the env's horizon: it turns cost_limit into a rate, stands in for the episode length when no episode
        # finished in a rollout, and puts the rate on the episode scale the gains act on
        self.cost_horizon = env_horizon(self.env) if self.env is not None else None
        if _init_setup_model:
            self._set_rate_limit_from_horizon()
            if self.cost_measure == "rate" and self.cost_horizon is None:
                raise ValueError(
                    "PPOLag's multiplier acts on episode costs, and for cost_measure='rate' it needs the env's horizon "
                    "H to put the rate on that scale: give the env a time limit (gymnasium's TimeLimit / "
                    "max_episode_steps), or use cost_measure='episode'."
                )
        self._init_cost_accounting()
        self._multiplier_state: dict[str, Any] = {}
        if _init_setup_model:
            self._setup_model()

    def _setup_model(self) -> None:
        super()._setup_model()
        self._install_constraint()
        self.multiplier = PIDLagrangian(self.pid_gains, self.multiplier_init)
        if self._multiplier_state:
            self.multiplier.load_state(self._multiplier_state)

    def _excluded_save_params(self) -> list[str]:
        # The constraint and the multiplier are rebuilt from the saved hyperparameters; the multiplier's state travels
        # in ``_multiplier_state``.
        return [*super()._excluded_save_params(), "constraint", "multiplier"]

    @property
    def episode_scale(self) -> float:
        """What puts the measured cost and its limit on the episode scale the gains act on: 1 for "episode", H for
        "rate"."""
        if self.cost_measure == "rate":
            assert self.cost_horizon is not None
            return float(self.cost_horizon)
        return 1.0

    def train(self) -> None:
        """
        Update the multiplier on the rollout's cost, then the policy and both critics on the collected rollout.
        """
        self.policy.set_training_mode(True)
        self._update_learning_rate(self.policy.optimizer)
        clip_range = self.clip_range(self._current_progress_remaining)  # type: ignore[operator]
        clip_range_vf = None
        if self.clip_range_vf is not None:
            clip_range_vf = self.clip_range_vf(self._current_progress_remaining)  # type: ignore[operator]

        measurement = self.cost_measurement()
        scale = self.episode_scale
        multiplier = self.multiplier.update(measurement.value * scale, self.constraint.cost_limit * scale)
        self._multiplier_state = self.multiplier.state()
        # centred over the whole rollout, not scaled: the multiplier weighs them in their own units
        cost_advantage_mean = float(np.mean(self.rollout_buffer.cost_advantages))

        entropy_losses = []
        pg_losses, value_losses, cost_value_losses = [], [], []
        clip_fractions = []

        continue_training = True
        for epoch in range(self.n_epochs):
            approx_kl_divs = []
            for rollout_data in self.rollout_buffer.get(self.batch_size):
                actions = rollout_data.actions
                if isinstance(self.action_space, spaces.Discrete):
                    actions = rollout_data.actions.long().flatten()

                values, log_prob, entropy = self.policy.evaluate_actions(rollout_data.observations, actions)
                values = values.flatten()
                cost_values = self.policy.predict_cost_values(rollout_data.observations).flatten()
                advantages = rollout_data.advantages
                if self.normalize_advantage and len(advantages) > 1:
                    advantages = (advantages - advantages.mean()) / (advantages.std() + 1e-8)
                cost_advantages = rollout_data.cost_advantages - cost_advantage_mean
                penalised = lagrangian_advantages(advantages, cost_advantages, multiplier)

                # ratio between old and new policy, should be one at the first iteration
                ratio = th.exp(log_prob - rollout_data.old_log_prob)

                # clipped surrogate loss
                policy_loss_1 = penalised * ratio
                policy_loss_2 = penalised * th.clamp(ratio, 1 - clip_range, 1 + clip_range)
                policy_loss = -th.min(policy_loss_1, policy_loss_2).mean()

                pg_losses.append(policy_loss.item())
                clip_fractions.append(th.mean((th.abs(ratio - 1) > clip_range).float()).item())

                value_loss = F.mse_loss(rollout_data.returns, clipped_values(values, rollout_data.old_values, clip_range_vf))
                cost_value_loss = F.mse_loss(
                    rollout_data.cost_returns, clipped_values(cost_values, rollout_data.old_cost_values, clip_range_vf)
                )
                value_losses.append(value_loss.item())
                cost_value_losses.append(cost_value_loss.item())

                # Entropy loss favor exploration
                entropy_loss = -th.mean(-log_prob) if entropy is None else -th.mean(entropy)
                entropy_losses.append(entropy_loss.item())

                loss = policy_loss + self.ent_coef * entropy_loss + self.vf_coef * (value_loss + cost_value_loss)

                # Approximate reverse KL divergence for early stopping (as PPO)
                with th.no_grad():
                    log_ratio = log_prob - rollout_data.old_log_prob
                    approx_kl_div = th.mean((th.exp(log_ratio) - 1) - log_ratio).cpu().numpy()
                    approx_kl_divs.append(approx_kl_div)

                if self.target_kl is not None and approx_kl_div > 1.5 * self.target_kl:
                    continue_training = False
                    if self.verbose >= 1:
                        print(f"Early stopping at step {epoch} due to reaching max kl: {approx_kl_div:.2f}")
                    break

                self.policy.optimizer.zero_grad()
                loss.backward()
                th.nn.utils.clip_grad_norm_(self.policy.parameters(), self.max_grad_norm)
                self.policy.optimizer.step()

            self._n_updates += 1
            if not continue_training:
                break

        buffer = self.rollout_buffer
        self._log_update(
            {
                "entropy_loss": np.mean(entropy_losses),
                "policy_gradient_loss": np.mean(pg_losses),
                "value_loss": np.mean(value_losses),
                "cost_value_loss": np.mean(cost_value_losses),
                "approx_kl": np.mean(approx_kl_divs),
                "clip_fraction": np.mean(clip_fractions),
                "loss": loss.item(),
                "explained_variance": explained_variance(buffer.values.flatten(), buffer.returns.flatten()),
                "cost_explained_variance": explained_variance(buffer.cost_values.flatten(), buffer.cost_returns.flatten()),
                "clip_range": clip_range,
                **({"clip_range_vf": clip_range_vf} if clip_range_vf is not None else {}),
                "cost_measure": self.cost_measure,
                "measured_cost": measurement.value,
                "cost_rate": measurement.cost_rate,
                "episode_length": measurement.episode_length,
                "cost_window_episodes": measurement.n_episodes,
                "lagrange_multiplier": multiplier,
                **{f"pid_{name}": value for name, value in self.multiplier.terms().items()},
            }
        )

    def learn(
        self: SelfPPOLag,
        total_timesteps: int,
        callback: MaybeCallback = None,
        log_interval: int = 1,
        tb_log_name: str = "PPOLag",
        reset_num_timesteps: bool = True,
        progress_bar: bool = False,
    ) -> SelfPPOLag:
        return super().learn(
            total_timesteps=total_timesteps,
            callback=callback,
            log_interval=log_interval,
            tb_log_name=tb_log_name,
            reset_num_timesteps=reset_num_timesteps,
            progress_bar=progress_bar,
        )
