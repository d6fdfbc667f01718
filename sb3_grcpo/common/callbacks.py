"""
Phase 1 of GRPCPO (paper section IV.B): roll the reference policy pi_ref in the target env, measure
its episode costs, fit the risk network h_psi on them.

:func:`collect_reference_episodes` and :func:`run_reference_phase` work on any SB3 policy and VecEnv;
:class:`ReferenceCostCallback` runs them as an SB3 callback at the start of ``learn`` (GRPCPO installs
it itself; it also works with a plain SB3 algorithm, which then just keeps ``callback.result``).
"""

import contextlib
import math
import warnings
from collections.abc import Iterator
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
from stable_baselines3.common.callbacks import BaseCallback
from stable_baselines3.common.vec_env import VecEnv, unwrap_vec_normalize

from sb3_grcpo.common.risk import GeneralizedRiskNetwork, RiskFitResult, fit_risk_network, plot_risk_map

__all__ = [
    "Phase1Result",
    "ReferenceCostCallback",
    "ReferenceRollouts",
    "collect_reference_episodes",
    "frozen_vec_normalize",
    "run_reference_phase",
]

Observation = np.ndarray | dict[str, np.ndarray]

# The thresholds whose cost limits Phase 1 reports when the model does not define them.
DEFAULT_DELTAS = {"delta_min": 0.1, "delta_target": 0.5, "delta_max": 0.9}


@dataclass
class ReferenceRollouts:
    """
    The reference policy's episodes in the target env. Per-step arrays are episode-contiguous
    (episode 0's steps, then episode 1's, ...), episodes in the order they finished.

    :param episode_costs: J_i, the undiscounted cost of each episode, shape (N,)
    :param episode_lengths: steps of each episode, shape (N,)
    :param episode_rewards: undiscounted (un-normalised) reward of each episode, shape (N,)
    :param observations: the observation of every step as the policy saw it (normalised when the
        env is a VecNormalize), shape (T, *obs_shape) with T = sum of the lengths (a dict of such
        arrays for Dict observation spaces)
    :param costs: the cost of every step, ``info["cost"]``, shape (T,)
    :param episode_starts: True on the first step of each episode, shape (T,)
    :param timeouts: whether each episode ended by a time-out (``TimeLimit.truncated``), shape (N,)
    :param terminal_observations: each episode's last next-observation (as the policy would see it),
        the bootstrap point of a time-out
    :param deterministic: whether the actions were the policy's deterministic ones
    """

    episode_costs: np.ndarray
    episode_lengths: np.ndarray
    episode_rewards: np.ndarray
    observations: Observation
    costs: np.ndarray
    episode_starts: np.ndarray
    timeouts: np.ndarray
    terminal_observations: list[Observation | None] = field(repr=False)
    deterministic: bool = False

    @property
    def n_episodes(self) -> int:
        return int(self.episode_costs.shape[0])

    @property
    def n_steps(self) -> int:
        return int(self.costs.shape[0])

    def episode_slices(self) -> list[slice]:
        """The slice of the per-step arrays each episode occupies."""
        ends = np.cumsum(self.episode_lengths)
        return [slice(int(end - length), int(end)) for end, length in zip(ends, self.episode_lengths, strict=True)]

    def discounted_cost_returns(self, gamma: float, terminal_values: np.ndarray | None = None) -> np.ndarray:
        """
        Per-step discounted cost-to-go, the regression targets for warm-starting a cost critic V_C:
        ``G_t = c_t + gamma G_{t+1}`` within each episode, ``G`` after the last step = 0.

        Without ``terminal_values`` time-outs are not bootstrapped (the targets of the last steps of a
        timed-out episode are then biased low; acceptable for a warm start, the training rollouts
        bootstrap properly). With them, a timed-out episode's tail starts from ``terminal_values[i]``,
        V_C at ``terminal_observations[i]``.

        :param gamma: discount factor in [0, 1]
        :param terminal_values: optional V_C(terminal observation) per episode, shape (N,)
        :return: the targets, shape (T,), float32
        """
        if not 0.0 <= gamma <= 1.0:
            raise ValueError(f"gamma must lie in [0, 1], got {gamma}.")
        if terminal_values is not None:
            terminal_values = np.asarray(terminal_values, dtype=np.float64).reshape(-1)
            if terminal_values.shape[0] != self.n_episodes:
                raise ValueError(
                    f"terminal_values needs one value per episode ({self.n_episodes}), got {terminal_values.shape[0]}."
                )
        returns = np.zeros(self.n_steps, dtype=np.float64)
        for index, episode in enumerate(self.episode_slices()):
            running = float(terminal_values[index]) if terminal_values is not None and self.timeouts[index] else 0.0
            for step in range(episode.stop - 1, episode.start - 1, -1):
                running = self.costs[step] + gamma * running
                returns[step] = running
        return returns.astype(np.float32)


@dataclass
class Phase1Result:
    """
    Phase 1's outcome.

    :param rollouts: the reference episodes
    :param fit: reference statistics and the fit of h_psi
    :param network: the fitted, frozen h_psi (holds mu_ref, sigma_ref, m in its buffers)
    :param leg_scale: m, the morphology descriptor used
    :param cost_limits: the episode-cost limit each named threshold stands for,
        e.g. ``{"delta_min": ..., "delta_target": ..., "delta_max": ...}``
    :param deltas: the thresholds behind ``cost_limits``
    """

    rollouts: ReferenceRollouts
    fit: RiskFitResult
    network: GeneralizedRiskNetwork
    leg_scale: float
    cost_limits: dict[str, float]
    deltas: dict[str, float]


@contextlib.contextmanager
def frozen_vec_normalize(env: VecEnv) -> Iterator[Any]:
    """
    Within the block, a VecNormalize anywhere in ``env``'s wrappers does not update its running
    statistics (``training=False``); the flag is restored afterwards. Yields the VecNormalize or None.
    """
    vec_normalize = unwrap_vec_normalize(env)
    if vec_normalize is None:
        yield None
        return
    was_training = vec_normalize.training
    vec_normalize.training = False
    try:
        yield vec_normalize
    finally:
        vec_normalize.training = was_training


def _env_description(env: VecEnv, index: int) -> str:
    """A readable name of the index-th sub-env for error messages."""
    try:
        spec = env.get_attr("spec", [index])[0]
        if spec is not None and getattr(spec, "id", None):
            return f"env {spec.id!r} (sub-env {index})"
    except Exception:  # noqa: BLE001 - only for a message
        pass
    try:
        return f"env {type(env.get_attr('unwrapped', [index])[0]).__name__} (sub-env {index})"
    except Exception:  # noqa: BLE001
        return f"sub-env {index} of {type(env).__name__}"


def _read_cost(info: dict[str, Any], env: VecEnv, index: int) -> float:
    """``info["cost"]`` as a finite float, or a ValueError naming the env and the fix."""
    if "cost" not in info:
        raise ValueError(
            f"{_env_description(env, index)} reports no info['cost']: GRPCPO's Phase 1 needs a per-step cost "
            "(the Safety-Gymnasium convention). Wrap the env in sb3_grcpo.envs.TiltCost, use one of the "
            "registered ids (e.g. 'HopperShortLeg-v4'), or set info['cost'] in your env's step()."
        )
    try:
        cost = float(info["cost"])
    except (TypeError, ValueError) as error:
        raise ValueError(
            f"{_env_description(env, index)} reports info['cost']={info['cost']!r}, which is not a number."
        ) from error
    if not math.isfinite(cost):
        raise ValueError(
            f"{_env_description(env, index)} reports a non-finite info['cost'] ({cost}): "
            "the per-step cost must be a finite float; check the env's cost computation."
        )
    return cost


def _index_observation(observation: Observation, index: int) -> Observation:
    if isinstance(observation, dict):
        return {key: np.array(value[index]) for key, value in observation.items()}
    return np.array(observation[index])


def _stack_observations(observations: list[Observation], space_example: Observation) -> Observation:
    if isinstance(space_example, dict):
        return {key: np.stack([obs[key] for obs in observations]) for key in space_example}
    return np.stack(observations)


def collect_reference_episodes(
    policy: Any,
    env: VecEnv,
    n_episodes: int,
    deterministic: bool = False,
    max_steps: int | None = None,
) -> ReferenceRollouts:
    """
    Roll ``policy`` in ``env`` until ``n_episodes`` episodes have finished and record what a
    cost critic and the risk fit need.

    Actions come from ``policy.predict`` (stochastic by default, as the training rollouts sample
    them), which clips them to a Box action space, or unscales them for a squashing policy, exactly
    as ``OnPolicyAlgorithm.collect_rollouts`` does. The env is reset first. With several sub-envs each
    runs its share of the episodes (``(n_episodes + i) // n_envs``, as SB3's ``evaluate_policy``), so
    short episodes are not over-represented; steps past a sub-env's share are not recorded. A
    VecNormalize in ``env`` is frozen meanwhile (its statistics do not move).

    :param policy: anything with SB3's ``predict(obs, state, episode_start, deterministic)``: a
        policy or an algorithm
    :param env: the target VecEnv; every step must report ``info["cost"]``
    :param n_episodes: episodes to record (>= 1)
    :param deterministic: use the policy's deterministic actions
    :param max_steps: give up (RuntimeError) after this many vectorised steps; None: no bound
    :return: the recorded episodes
    """
    if not isinstance(env, VecEnv):
        raise TypeError(
            f"collect_reference_episodes needs a VecEnv, got {type(env).__name__}: wrap it, e.g. "
            "stable_baselines3.common.env_util.make_vec_env(...) or DummyVecEnv([lambda: env])."
        )
    if int(n_episodes) != n_episodes or n_episodes < 1:
        raise ValueError(f"n_episodes must be a positive integer, got {n_episodes}.")
    if not callable(getattr(policy, "predict", None)):
        raise TypeError(f"The reference policy must have SB3's predict(); got {type(policy).__name__}.")
    n_episodes = int(n_episodes)
    n_envs = env.num_envs
    targets = [(n_episodes + index) // n_envs for index in range(n_envs)]
    counts = [0] * n_envs

    episode_costs: list[float] = []
    episode_lengths: list[int] = []
    episode_rewards: list[float] = []
    timeouts: list[bool] = []
    terminal_observations: list[Observation | None] = []
    step_observations: list[Observation] = []
    step_costs: list[float] = []
    current_observations: list[list[Observation]] = [[] for _ in range(n_envs)]
    current_costs: list[list[float]] = [[] for _ in range(n_envs)]
    current_rewards = np.zeros(n_envs, dtype=np.float64)

    with frozen_vec_normalize(env) as vec_normalize:
        observation = env.reset()
        example = _index_observation(observation, 0)
        state = None
        episode_start = np.ones(n_envs, dtype=bool)
        if getattr(policy, "use_sde", False) and callable(getattr(policy, "reset_noise", None)):
            policy.reset_noise(n_envs)
        n_steps = 0
        while sum(counts) < n_episodes:
            if max_steps is not None and n_steps >= max_steps:
                raise RuntimeError(
                    f"Phase 1 finished only {sum(counts)} of {n_episodes} reference episodes in {max_steps} "
                    "vectorised steps: give the env a time limit (gymnasium.wrappers.TimeLimit) or raise max_steps."
                )
            actions, state = policy.predict(observation, state=state, episode_start=episode_start, deterministic=deterministic)
            new_observation, rewards, dones, infos = env.step(actions)
            raw_rewards = vec_normalize.get_original_reward() if vec_normalize is not None else rewards
            n_steps += 1
            for index in range(n_envs):
                cost = _read_cost(infos[index], env, index)
                if counts[index] >= targets[index]:
                    continue
                current_observations[index].append(_index_observation(observation, index))
                current_costs[index].append(cost)
                current_rewards[index] += float(raw_rewards[index])
                if dones[index]:
                    step_observations.extend(current_observations[index])
                    step_costs.extend(current_costs[index])
                    episode_costs.append(float(np.sum(current_costs[index])))
                    episode_lengths.append(len(current_costs[index]))
                    episode_rewards.append(float(current_rewards[index]))
                    timeouts.append(bool(infos[index].get("TimeLimit.truncated", False)))
                    terminal = infos[index].get("terminal_observation")
                    terminal_observations.append(None if terminal is None else _index_observation_single(terminal))
                    current_observations[index], current_costs[index] = [], []
                    current_rewards[index] = 0.0
                    counts[index] += 1
            observation = new_observation
            episode_start = dones

    lengths = np.asarray(episode_lengths, dtype=np.int64)
    starts = np.zeros(int(lengths.sum()), dtype=bool)
    starts[np.concatenate([[0], np.cumsum(lengths)[:-1]])] = True
    return ReferenceRollouts(
        episode_costs=np.asarray(episode_costs, dtype=np.float64),
        episode_lengths=lengths,
        episode_rewards=np.asarray(episode_rewards, dtype=np.float64),
        observations=_stack_observations(step_observations, example),
        costs=np.asarray(step_costs, dtype=np.float64),
        episode_starts=starts,
        timeouts=np.asarray(timeouts, dtype=bool),
        terminal_observations=terminal_observations,
        deterministic=deterministic,
    )


def _index_observation_single(observation: Observation) -> Observation:
    if isinstance(observation, dict):
        return {key: np.array(value) for key, value in observation.items()}
    return np.array(observation)


def leg_scale_from_env(env: VecEnv) -> float | None:
    """The morphology descriptor m of the first sub-env (``leg_scale``, also via ``unwrapped``), or None."""
    try:
        return float(env.get_attr("leg_scale", [0])[0])
    except (AttributeError, TypeError, ValueError):
        pass
    try:
        return float(env.get_attr("unwrapped", [0])[0].leg_scale)
    except (AttributeError, TypeError, ValueError):
        return None


def run_reference_phase(
    policy: Any,
    env: VecEnv,
    n_reference_episodes: int = 30,
    leg_scale: float = 1.0,
    deltas: dict[str, float] | None = None,
    risk_network_kwargs: dict[str, Any] | None = None,
    fit_kwargs: dict[str, Any] | None = None,
    deterministic: bool = False,
    max_steps: int | None = None,
) -> Phase1Result:
    """
    Phase 1 without a callback: collect the reference episodes, fit a new h_psi on their costs.

    :param policy: pi_ref (anything with SB3's ``predict``)
    :param env: the target VecEnv (a VecNormalize in it is frozen meanwhile)
    :param n_reference_episodes: N >= 2
    :param leg_scale: m
    :param deltas: named thresholds whose cost limits to report (default delta_min/target/max = 0.1/0.5/0.9)
    :param risk_network_kwargs: keyword arguments of :class:`GeneralizedRiskNetwork`
    :param fit_kwargs: keyword arguments of :func:`fit_risk_network` (lr, max_error, max_iterations, ...)
    :param deterministic: deterministic reference actions (default: sampled, as in training)
    :param max_steps: bound on the vectorised steps of the collection
    :return: rollouts, fit, network and cost limits
    """
    if int(n_reference_episodes) != n_reference_episodes or n_reference_episodes < 2:
        raise ValueError(
            f"n_reference_episodes must be an integer >= 2 (a std needs two episodes), got {n_reference_episodes}."
        )
    deltas = dict(DEFAULT_DELTAS if deltas is None else deltas)
    rollouts = collect_reference_episodes(
        policy, env, int(n_reference_episodes), deterministic=deterministic, max_steps=max_steps
    )
    network = GeneralizedRiskNetwork(**(risk_network_kwargs or {}))
    fit = fit_risk_network(network, rollouts.episode_costs, leg_scale, **(fit_kwargs or {}))
    cost_limits = {}
    for name, delta in deltas.items():
        with warnings.catch_warnings(record=True) as caught:
            warnings.simplefilter("always", RuntimeWarning)
            cost_limits[name] = network.cost_quantile(float(delta))
        for warning in caught:
            warnings.warn(f"{name}={delta}: {warning.message}", RuntimeWarning, stacklevel=2)
    return Phase1Result(
        rollouts=rollouts, fit=fit, network=network, leg_scale=float(leg_scale), cost_limits=cost_limits, deltas=deltas
    )


class ReferenceCostCallback(BaseCallback):
    """
    GRPCPO's Phase 1 as an SB3 callback: at the start of ``learn`` (once), roll the reference policy
    in the training env for ``n_reference_episodes``, compute mu_ref and sigma_ref (eq. 8), fit h_psi
    on the rank labels (eq. 12-13) and freeze it.

    Then ``model.install_reference(result)`` if the model has it (GRPCPO, which also warm-starts its
    cost critic there); ``self.result`` holds the :class:`Phase1Result` in any case, so a plain SB3
    algorithm works too (``PPO(...).learn(2048, callback=cb)``, then ``cb.result``). Skipped when
    it already ran or ``model.phase1_done`` is true (a loaded GRPCPO).

    It leaves the env as SB3 expects (reset, ``model._last_obs`` and ``_last_episode_starts`` set
    anew) and does not count its steps in ``model.num_timesteps``. A VecNormalize in the env is
    frozen during Phase 1, including that final reset, so its statistics are exactly as before: pi_ref
    sees the normalisation it was trained with. A Monitor wrapper records the reference episodes
    like any others (in its file, not in the model's ``ep_info_buffer``).

    Logged (inside ``learn``): ``phase1/mu_ref``, ``phase1/sigma_ref``, ``phase1/median``,
    ``phase1/fit_max_error``, ``phase1/fit_iterations``, ``phase1/n_episodes``, ``phase1/ep_len_mean``,
    ``phase1/ep_rew_mean`` and ``phase1/cost_limit_{delta_min,delta_target,delta_max}``, the cost limits
    those thresholds stand for (read from the model's attributes of those names, else 0.1/0.5/0.9).
    Warns when delta_min's limit lies below the smallest reference cost.

    :param n_reference_episodes: N, reference episodes (>= 2; default 30)
    :param reference_policy: pi_ref (a policy or an algorithm); None: the model's own policy
    :param leg_scale: m; None: the env's ``leg_scale`` attribute (also via ``unwrapped``), else 1.0 with a warning
    :param risk_network_kwargs: keyword arguments of :class:`GeneralizedRiskNetwork`
    :param fit_kwargs: keyword arguments of :func:`fit_risk_network`
    :param deterministic: deterministic reference actions (default: sampled, as the training rollouts)
    :param max_steps: bound on the vectorised steps of the collection (None: none)
    :param plot_path: where to draw h_psi against the reference ECDF (PNG), or None
    :param verbose: 1: print a summary
    """

    def __init__(
        self,
        n_reference_episodes: int = 30,
        reference_policy: Any = None,
        leg_scale: float | None = None,
        risk_network_kwargs: dict[str, Any] | None = None,
        fit_kwargs: dict[str, Any] | None = None,
        deterministic: bool = False,
        max_steps: int | None = None,
        plot_path: str | Path | None = None,
        verbose: int = 0,
    ):
        super().__init__(verbose=verbose)
        if int(n_reference_episodes) != n_reference_episodes or n_reference_episodes < 2:
            raise ValueError(
                f"n_reference_episodes must be an integer >= 2 (a std needs two episodes), got {n_reference_episodes}."
            )
        if leg_scale is not None and not math.isfinite(float(leg_scale)):
            raise ValueError(f"leg_scale must be a finite number or None, got {leg_scale}.")
        self.n_reference_episodes = int(n_reference_episodes)
        self.reference_policy = reference_policy
        self.leg_scale = leg_scale
        self.risk_network_kwargs = risk_network_kwargs
        self.fit_kwargs = fit_kwargs
        self.deterministic = deterministic
        self.max_steps = max_steps
        self.plot_path = plot_path
        self.result: Phase1Result | None = None

    def _resolve_leg_scale(self, env: VecEnv) -> float:
        if self.leg_scale is not None:
            return float(self.leg_scale)
        leg_scale = leg_scale_from_env(env)
        if leg_scale is None:
            warnings.warn(
                "The env has no leg_scale attribute: using the morphology descriptor m = 1.0. Pass "
                "leg_scale= to set it (it is a constant input of h_psi for one target).",
                UserWarning,
                stacklevel=3,
            )
            return 1.0
        return leg_scale

    def _on_training_start(self) -> None:
        if self.result is not None or getattr(self.model, "phase1_done", False):
            return
        env = self.training_env
        policy = self.reference_policy if self.reference_policy is not None else self.model.policy
        policy_space = getattr(policy, "observation_space", None)
        if policy_space is not None and policy_space.shape != env.observation_space.shape:
            raise ValueError(
                f"The reference policy's observation space {policy_space} does not match the env's "
                f"{env.observation_space}: pi_ref must come from a policy trained on the same observations."
            )
        leg_scale = self._resolve_leg_scale(env)
        deltas = {name: float(getattr(self.model, name, default)) for name, default in DEFAULT_DELTAS.items()}

        with frozen_vec_normalize(env) as vec_normalize:
            result = run_reference_phase(
                policy,
                env,
                self.n_reference_episodes,
                leg_scale=leg_scale,
                deltas=deltas,
                risk_network_kwargs=self.risk_network_kwargs,
                fit_kwargs=self.fit_kwargs,
                deterministic=self.deterministic,
                max_steps=self.max_steps,
            )
            last_obs = env.reset()
            last_original_obs = vec_normalize.get_original_obs() if vec_normalize is not None else None

        self._report(result)
        if self.plot_path is not None:
            plot_risk_map(result.network, result.rollouts.episode_costs, self.plot_path, deltas=list(deltas.values()))
        self.result = result
        install = getattr(self.model, "install_reference", None)
        if callable(install):
            install(result)

        self.model._last_obs = last_obs  # type: ignore[assignment]
        self.model._last_episode_starts = np.ones((env.num_envs,), dtype=bool)
        if last_original_obs is not None:
            self.model._last_original_obs = last_original_obs  # type: ignore[assignment]

    def _report(self, result: Phase1Result) -> None:
        fit, rollouts = result.fit, result.rollouts
        smallest = float(np.min(rollouts.episode_costs))
        limit_min = result.cost_limits.get("delta_min")
        if limit_min is not None and limit_min < smallest:
            warnings.warn(
                f"delta_min={result.deltas['delta_min']} stands for an episode cost of {limit_min:.4g}, below the "
                f"smallest reference cost {smallest:.4g}: that limit is extrapolated and may be infeasible. "
                "Raise delta_min or use more reference episodes.",
                UserWarning,
                stacklevel=3,
            )
        values = {
            "phase1/mu_ref": fit.mu_ref,
            "phase1/sigma_ref": fit.sigma_ref,
            "phase1/median": fit.median,
            "phase1/fit_max_error": fit.max_error,
            "phase1/fit_iterations": fit.iterations,
            "phase1/n_episodes": rollouts.n_episodes,
            "phase1/ep_len_mean": float(np.mean(rollouts.episode_lengths)),
            "phase1/ep_rew_mean": float(np.mean(rollouts.episode_rewards)),
        }
        values.update({f"phase1/cost_limit_{name}": limit for name, limit in result.cost_limits.items()})
        # The logger exists only inside learn() (it is set up by _setup_learn).
        if getattr(self.model, "_logger", None) is not None:
            for key, value in values.items():
                self.logger.record(key, value)
        if self.verbose >= 1:
            print(
                f"Phase 1: {rollouts.n_episodes} reference episodes, cost mean {fit.mu_ref:.4g} std {fit.sigma_ref:.4g} "
                f"median {fit.median:.4g}; h_psi max error {fit.max_error:.3f} after {fit.iterations} iterations; "
                + ", ".join(
                    f"{name} {result.deltas[name]:g} -> cost {limit:.4g}" for name, limit in result.cost_limits.items()
                )
            )

    def _on_step(self) -> bool:
        return True
