"""
Phase 1 of GRPCPO (paper section IV.B): roll the reference policy pi_ref in the target env, measure
its episode costs, fit the risk network h_psi on them.

:func:`collect_reference_episodes` and :func:`run_reference_phase` work on any SB3 policy and VecEnv;
:class:`ReferenceCostCallback` runs them as an SB3 callback at the start of ``learn`` (GRPCPO installs
it itself; it also works with a plain SB3 algorithm, which then just keeps ``callback.result``). The
callback talks to the model it runs for through :class:`ReferenceLearner` alone (GRPCPO is one).
"""

import contextlib
import copy
import dataclasses
import importlib.util
import math
import warnings
from abc import ABC, abstractmethod
from collections.abc import Iterator
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import gymnasium as gym
import numpy as np
from gymnasium import spaces
from gymnasium.envs.registration import EnvSpec
from stable_baselines3.common.base_class import BaseAlgorithm
from stable_baselines3.common.callbacks import BaseCallback
from stable_baselines3.common.monitor import Monitor
from stable_baselines3.common.vec_env import DummyVecEnv, VecEnv, VecEnvWrapper, VecNormalize, unwrap_vec_normalize

from sb3_grcpo.common.costs import (
    DEFAULT_COST_MEASURE,
    CostEpisode,
    EpisodeCostTracker,
    check_cost_measure,
    episode_cost_rates,
    read_cost,
    read_costs,
)
from sb3_grcpo.common.policies import batch_predictor
from sb3_grcpo.evaluation import EvaluationVecEnv, side_by_side_env, side_by_side_steps
from sb3_grcpo.grpcpo.risk_constraint import DEFAULT_DELTAS
from sb3_grcpo.grpcpo.risk_network import GeneralizedRiskNetwork, RiskFitResult, fit_risk_network
from sb3_grcpo.grpcpo.risk_plot import plot_risk_map

__all__ = [
    "Phase1Result",
    "ReferenceCostCallback",
    "ReferenceLearner",
    "ReferenceRollouts",
    "collect_reference_episodes",
    "frozen_vec_normalize",
    "reference_env_copy",
    "restart_rollouts",
    "run_reference_phase",
]

Observation = np.ndarray | dict[str, np.ndarray]

# The thresholds whose cost limits Phase 1 reports unless it is given others (GRPCPO passes its own).
#: N, the Phase-1 episodes GRPCPO measures by default.
DEFAULT_N_REFERENCE_EPISODES = 30
#: The copies of the target env Phase 1 runs its reference episodes on side by side (:func:`reference_env_copy`).
DEFAULT_N_REFERENCE_ENVS = 10
#: How the reference distribution is built from the Phase-1 episodes:
#: - "rollout" (default): each reference value is measured as Phase 2 measures one update's cost, from resampled
#:   Phase-1 episodes (:func:`rollout_reference_values`), so the unchanged source scores the median percentile;
#: - "episode": each Phase-1 episode's own cost (or cost rate), the paper's form.
REFERENCE_ESTIMATORS: tuple[str, ...] = ("rollout", "episode")
#: How many resampled rollouts the "rollout" estimator measures.
DEFAULT_N_REFERENCE_SAMPLES = 200


#: The confidence of the upper bound on a cost rate that Phase 1 saw no cost at (:func:`no_cost_limit`).
NO_COST_CONFIDENCE = 0.95


def rollout_resolution(cost_measure: str, n_steps: int, n_envs: int, mean_episode_length: float) -> float:
    """
    One cost unit per rollout in the units of ``cost_measure``: the smallest cost one update's measurement tells from
    zero. "rate": ``1 / (n_steps * n_envs)``; "episode": one unit over the episodes a rollout finishes,
    ``1 / max(1, round(n_steps * n_envs / mean_episode_length))``.

    :param cost_measure: "rate" or "episode"
    :param n_steps: steps per env per rollout
    :param n_envs: envs
    :param mean_episode_length: the mean episode length (for "episode")
    """
    check_cost_measure(cost_measure)
    steps = n_steps * n_envs
    if cost_measure == "episode":
        return 1.0 / max(1, int(round(steps / float(mean_episode_length))))
    return 1.0 / steps


def jeffreys_no_event_bound(n_trials: int, confidence: float = NO_COST_CONFIDENCE) -> float:
    """
    The Jeffreys upper bound of a proportion after no event in ``n_trials`` trials: the ``confidence`` quantile of
    Beta(1/2, n_trials + 1/2). Its CDF is ``2 / B(1/2, b) * integral_0^sqrt(x) (1 - u^2)^(b - 1) du`` (t = u^2), by
    Gauss-Legendre quadrature; the quantile by bisection.

    :param n_trials: the trials (>= 1)
    :param confidence: in (0, 1)
    """
    if n_trials < 1 or not 0.0 < confidence < 1.0:
        raise ValueError(f"Need n_trials >= 1 and 0 < confidence < 1, got {n_trials} and {confidence}.")
    b = n_trials + 0.5
    log_beta = math.lgamma(0.5) + math.lgamma(b) - math.lgamma(b + 0.5)
    nodes, weights = np.polynomial.legendre.leggauss(64)

    def cdf(x: float) -> float:
        half_width = 0.5 * math.sqrt(x)
        u = half_width * (nodes + 1.0)
        return float(2.0 * half_width * np.sum(weights * np.exp((b - 1.0) * np.log1p(-(u**2)) - log_beta)))

    low, high = 0.0, 1.0
    for _ in range(200):
        middle = 0.5 * (low + high)
        low, high = (middle, high) if cdf(middle) < confidence else (low, middle)
        if high - low <= 1e-12 * high:
            break
    return 0.5 * (low + high)


def no_cost_limit(
    reference_steps: int,
    cost_measure: str,
    n_steps: int,
    n_envs: int,
    mean_episode_length: float,
    confidence: float = NO_COST_CONFIDENCE,
) -> float:
    """
    The limit that "no worse than a source that never incurs cost" stands for: the larger of

    - the Jeffreys upper bound (``confidence``) of the cost per step after no cost in ``reference_steps`` steps, the
      ``confidence`` quantile of Beta(1/2, reference_steps + 1/2): the highest rate that Phase 1 cannot tell from
      zero (it shrinks as Phase 1 runs longer);
    - one cost unit per rollout (:func:`rollout_resolution`): the lowest cost one update's measurement resolves, so
      a limit below it would count every costly step as a violation of it.

    For "episode" the rate bound is taken over ``mean_episode_length`` steps.

    :param reference_steps: the steps of the Phase-1 episodes
    :param cost_measure: "rate" or "episode"
    :param n_steps: steps per env per training rollout
    :param n_envs: envs
    :param mean_episode_length: the Phase-1 episodes' mean length
    :param confidence: the upper bound's confidence
    :return: the limit in the units of ``cost_measure``
    """
    rate_bound = jeffreys_no_event_bound(reference_steps, confidence)
    bound = rate_bound if cost_measure == "rate" else rate_bound * float(mean_episode_length)
    return max(bound, rollout_resolution(cost_measure, n_steps, n_envs, mean_episode_length))


def rollout_reference_values(
    rollouts: "ReferenceRollouts",
    cost_measure: str,
    n_steps: int,
    n_envs: int,
    n_samples: int = DEFAULT_N_REFERENCE_SAMPLES,
    seed: int | None = 0,
) -> tuple[np.ndarray, float]:
    """
    The reference distribution of the cost Phase 2 reads once per update, made from the Phase-1 episodes: each of
    ``n_samples`` values is one simulated rollout of ``n_envs`` streams of ``n_steps`` steps, every stream made of
    Phase-1 episodes drawn with replacement, starting where a rollout of a running stream starts (inside an
    episode drawn in proportion to its length, at a uniform step) and cut at the rollout's end, measured as
    PCPO measures the rollout:

    - "rate": the pooled cost per step of the rollout (its cost over its ``n_steps * n_envs`` steps);
    - "episode": the mean cost of as many drawn episodes as one rollout finishes (``n_steps * n_envs`` over the
      mean episode length, at least one).

    Per-episode values are not what Phase 2 compares: 20 falling episodes of 50 steps with 20 tilted steps and
    10 of 1,000 steps with 50 have a per-episode median rate of 0.40, their pooled rate is 0.082.

    The estimator is discrete (a count of cost units over the rollout), so the values are spread uniformly over
    one resolution step (a randomised percentile): a tie then ranks in the middle of its group, and a source that
    never incurs cost gives a reference one cost unit wide around 0 instead of a point, so the limit means "no
    worse than a source that never tilts", measured at the estimator's resolution.

    :return: the values, and the estimator's resolution (one cost unit per rollout, the floor of sigma_ref)
    """
    check_cost_measure(cost_measure)
    rng = np.random.default_rng(seed)
    slices = rollouts.episode_slices()
    steps = n_steps * n_envs
    resolution = rollout_resolution(cost_measure, n_steps, n_envs, float(np.mean(rollouts.episode_lengths)))
    if cost_measure == "episode":
        per_rollout = int(round(1.0 / resolution))
        draws = rng.integers(0, rollouts.n_episodes, size=(n_samples, per_rollout))
        return rollouts.episode_costs[draws].mean(axis=1) + resolution * (rng.random(n_samples) - 0.5), resolution
    # A rollout is a window of a stream that runs on from the last one: it starts inside an episode drawn in
    # proportion to its length, at a uniform step of it (the renewal process's stationary start).
    lengths = rollouts.episode_lengths.astype(np.float64)
    values = np.empty(n_samples, dtype=np.float64)
    for sample in range(n_samples):
        total = 0.0
        for _ in range(n_envs):
            first = int(rng.choice(rollouts.n_episodes, p=lengths / lengths.sum()))
            start = slices[first].start + int(rng.integers(int(lengths[first])))
            stream = [rollouts.costs[start : slices[first].stop]]
            length = stream[0].shape[0]
            while length < n_steps:
                episode = rollouts.costs[slices[int(rng.integers(rollouts.n_episodes))]]
                stream.append(episode)
                length += episode.shape[0]
            total += float(np.concatenate(stream)[:n_steps].sum())
        values[sample] = total / steps
    return values + resolution * (rng.random(n_samples) - 0.5), resolution


def check_n_reference_episodes(n_reference_episodes: int) -> int:
    """:return: N as an int. :raises ValueError: unless N is an integer >= 2 (a std needs two episodes)."""
    if int(n_reference_episodes) != n_reference_episodes or n_reference_episodes < 2:
        raise ValueError(
            f"n_reference_episodes must be an integer >= 2 (a std needs two episodes), got {n_reference_episodes}."
        )
    return int(n_reference_episodes)


def check_n_reference_envs(n_reference_envs: int | None) -> int | None:
    """:return: the envs of Phase 1's copy as an int, or None. :raises ValueError: unless an integer >= 1 or None."""
    if n_reference_envs is None:
        return None
    if int(n_reference_envs) != n_reference_envs or n_reference_envs < 1:
        raise ValueError(f"n_reference_envs must be an integer >= 1 or None, got {n_reference_envs}.")
    return int(n_reference_envs)


@dataclass
class ReferenceRollouts:
    """
    The reference policy's episodes in the target env. Per-step arrays are episode-contiguous
    (episode 0's steps, then episode 1's, ...), episodes in the order they finished.

    :param episode_costs: J_i, the undiscounted cost of each episode, shape (N,)
    :param episode_lengths: steps of each episode, shape (N,)
    :param episode_rewards: undiscounted (un-normalised) reward of each episode, shape (N,)
    :param observations: the observation of every step as the policy saw it (normalised when the
        env is a VecNormalize), shape ``(T, *obs_shape)`` with T = sum of the lengths (a dict of such
        arrays for Dict observation spaces)
    :param costs: the cost of every step, ``info["cost"]``, shape (T,)
    :param episode_starts: True on the first step of each episode, shape (T,)
    :param timeouts: whether each episode ended by a time-out (``TimeLimit.truncated``), shape (N,)
    :param terminal_observations: each episode's last next-observation (as the policy would see it),
        the bootstrap point of a time-out
    :param deterministic: whether the actions were the policy's deterministic ones
    :param n_envs: the envs the episodes ran on side by side (a copy of the target env's, or its own sub-envs)
    :param on_copy: whether they ran on a copy of the target env (:func:`reference_env_copy`) rather than on it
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
    n_envs: int = 1
    on_copy: bool = False

    @property
    def episode_cost_rates(self) -> np.ndarray:
        """Each episode's mean cost per step, ``J_i / length_i``, shape (N,)."""
        return episode_cost_rates(self.episode_costs, self.episode_lengths)

    def measure_values(self, cost_measure: str) -> np.ndarray:
        """The reference values of ``cost_measure``: the episode costs ("episode") or their cost rates ("rate")."""
        check_cost_measure(cost_measure)
        return self.episode_costs if cost_measure == "episode" else self.episode_cost_rates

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

    def discounted_cost_returns(
        self, gamma: float, terminal_values: np.ndarray | None = None, termination_values: np.ndarray | None = None
    ) -> np.ndarray:
        """
        Per-step discounted cost-to-go, the regression targets for warm-starting a cost critic V_C:
        ``G_t = c_t + gamma G_{t+1}`` within each episode, ``G`` after the last step = 0.

        Without ``terminal_values`` time-outs are not bootstrapped (the targets of the last steps of a
        timed-out episode are then biased low; acceptable for a warm start, the training rollouts
        bootstrap properly). With them, a timed-out episode's tail starts from ``terminal_values[i]``,
        V_C at ``terminal_observations[i]``.

        :param gamma: discount factor in [0, 1]
        :param terminal_values: optional V_C(terminal observation) per episode, shape (N,)
        :param termination_values: optional value after the last step of each episode that terminated (not timed
            out), shape (N,): what a cost process that goes on past a termination (the rate measure) bootstraps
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
        if termination_values is not None:
            termination_values = np.asarray(termination_values, dtype=np.float64).reshape(-1)
            if termination_values.shape[0] != self.n_episodes:
                raise ValueError(
                    f"termination_values needs one value per episode ({self.n_episodes}), got {termination_values.shape[0]}."
                )
        returns = np.zeros(self.n_steps, dtype=np.float64)
        for index, episode in enumerate(self.episode_slices()):
            if self.timeouts[index]:
                running = float(terminal_values[index]) if terminal_values is not None else 0.0
            else:
                running = float(termination_values[index]) if termination_values is not None else 0.0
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
    :param cost_limits: the limit each named threshold stands for, in the units of ``cost_measure``,
        e.g. ``{"delta_min": ..., "delta_target": ..., "delta_max": ...}``
    :param deltas: the thresholds behind ``cost_limits``
    :param cost_measure: what h_psi was fitted on: the reference episode costs ("episode") or their
        cost rates ("rate")
    :param reference_values: the reference distribution h_psi was fitted on, in the measure's units
        (:data:`REFERENCE_ESTIMATORS`)
    :param reference_estimator: how it was built from the episodes ("rollout" or "episode")
    """

    rollouts: ReferenceRollouts
    fit: RiskFitResult
    network: GeneralizedRiskNetwork
    leg_scale: float
    cost_limits: dict[str, float]
    deltas: dict[str, float]
    cost_measure: str = DEFAULT_COST_MEASURE
    reference_values: np.ndarray = field(default_factory=lambda: np.zeros(0))
    reference_estimator: str = "episode"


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


def _index_observation(observation: Observation, index: int) -> Observation:
    if isinstance(observation, dict):
        return {key: np.array(value[index]) for key, value in observation.items()}
    return np.array(observation[index])


def _stack_observations(observations: list[Observation], space_example: Observation) -> Observation:
    if isinstance(space_example, dict):
        return {key: np.stack([obs[key] for obs in observations]) for key in space_example}
    return np.stack(observations)


_MONITOR_ENTRY_POINT = f"{Monitor.__module__}:{Monitor.__name__}"


def _rebuildable_spec(env: VecEnv) -> EnvSpec | None:
    """The gymnasium spec that makes ``env``'s first sub-env again (``gym.make(spec)``): its own spec, less SB3's
    Monitor (which records nothing the env's dynamics depend on); None where it has none (an env built from a class
    or an instance rather than by ``gym.make``) or a wrapper after ``make`` did not record its arguments."""
    try:
        spec = env.get_attr("spec", [0])[0]
    except (AttributeError, IndexError, TypeError):
        return None
    if not isinstance(spec, EnvSpec):
        return None
    wrappers = tuple(wrapper for wrapper in spec.additional_wrappers if wrapper.entry_point != _MONITOR_ENTRY_POINT)
    if any(wrapper.kwargs is None for wrapper in wrappers):
        return None
    return dataclasses.replace(spec, additional_wrappers=wrappers)


def _wrapper_chain(env: gym.Env) -> list[str]:
    """The class names of ``env``'s wrappers and env, outermost first, less SB3's Monitor."""
    names = []
    while isinstance(env, gym.Wrapper):
        if not isinstance(env, Monitor):
            names.append(type(env).__qualname__)
        env = env.env
    return [*names, type(env).__qualname__]


def _same_wrappers(made: gym.Env, original: gym.Env) -> bool:
    """Whether two envs have the same chain of wrappers and env (less SB3's Monitor), a class and its subclass counting
    as one (e.g. RL Zoo's ``PatchedTimeLimit``, which ``gym.make`` applies once the zoo is imported, for ``TimeLimit``)."""

    def chain(env: gym.Env) -> list[type]:
        classes = []
        while isinstance(env, gym.Wrapper):
            if not isinstance(env, Monitor):
                classes.append(type(env))
            env = env.env
        return [*classes, type(env)]

    made_chain, original_chain = chain(made), chain(original)
    return len(made_chain) == len(original_chain) and all(
        issubclass(a, b) or issubclass(b, a) for a, b in zip(made_chain, original_chain, strict=True)
    )


def reference_env_copy(env: VecEnv, n_envs: int, seed: int | None) -> VecEnv | None:
    """
    ``n_envs`` copies of the target env for Phase 1's reference episodes side by side: an
    :class:`~sb3_grcpo.evaluation.EvaluationVecEnv` (SB3's DummyVecEnv) of envs made as ``env``'s first sub-env was
    made, ``gym.make`` of its gymnasium spec (the id, its keyword arguments and the wrappers recorded after it), each
    Monitor-wrapped; under a VecNormalize with a copy of ``env``'s statistics and settings, frozen
    (``training=False``), where ``env`` has one. The copies' episodes start from the initial states one env seeded
    with ``seed`` would draw, whatever ``n_envs``. The body is the same: the copy is checked to have the same
    observation and action spaces and, for a DummyVecEnv, the same chain of wrappers as ``env``'s sub-env.

    No copy can be made (None), and Phase 1 then runs on ``env`` itself, where:

    - the sub-env was not made by ``gym.make`` (an env class or an instance, e.g. ``DummyVecEnv([lambda: env])`` or
      ``make_vec_env(EnvClass)``): it has no spec to make it again, and its constructor's arguments are unknown;
    - a wrapper applied after ``gym.make`` does not record its arguments (gymnasium's ``RecordConstructorArgs``);
    - ``env`` has a VecEnvWrapper other than one VecNormalize (e.g. a frame stack), or Dict observations;
    - the made copy's spaces or wrappers differ from the sub-env's.

    :param env: the target VecEnv
    :param n_envs: copies side by side (>= 1)
    :param seed: the seed of the copies' initial states (None: unseeded)
    :return: the copy, or None
    """
    if n_envs < 1:
        raise ValueError(f"n_envs must be >= 1, got {n_envs}.")
    vec_normalize = None
    base = env
    while isinstance(base, VecEnvWrapper):
        if not isinstance(base, VecNormalize) or vec_normalize is not None:
            return None
        vec_normalize, base = base, base.venv
    spec = _rebuildable_spec(env)
    if spec is None or isinstance(env.observation_space, spaces.Dict):
        return None
    made = EvaluationVecEnv([lambda: Monitor(gym.make(spec))] * n_envs)
    first = made.envs[0]
    same_body = made.observation_space == env.observation_space and made.action_space == env.action_space
    if same_body and isinstance(base, DummyVecEnv):
        same_body = _same_wrappers(first, base.envs[0])
    if not same_body:
        made.close()
        return None
    made.seed(seed)
    if vec_normalize is None:
        return made
    frozen = VecNormalize(
        made, training=False, norm_obs=vec_normalize.norm_obs, norm_reward=vec_normalize.norm_reward,
        clip_obs=vec_normalize.clip_obs, clip_reward=vec_normalize.clip_reward, gamma=vec_normalize.gamma,
        epsilon=vec_normalize.epsilon, norm_obs_keys=vec_normalize.norm_obs_keys,
    )  # fmt: skip
    frozen.obs_rms, frozen.ret_rms = copy.deepcopy(vec_normalize.obs_rms), copy.deepcopy(vec_normalize.ret_rms)
    return frozen


def _check_collection(policy: Any, env: VecEnv, n_episodes: int) -> int:
    """:return: ``n_episodes`` as an int. :raises: where the arguments cannot be collected from."""
    if not isinstance(env, VecEnv):
        raise TypeError(
            f"collect_reference_episodes needs a VecEnv, got {type(env).__name__}: wrap it, e.g. "
            "stable_baselines3.common.env_util.make_vec_env(...) or DummyVecEnv([lambda: env])."
        )
    if int(n_episodes) != n_episodes or n_episodes < 1:
        raise ValueError(f"n_episodes must be a positive integer, got {n_episodes}.")
    if not callable(getattr(policy, "predict", None)):
        raise TypeError(f"The reference policy must have SB3's predict(); got {type(policy).__name__}.")
    return int(n_episodes)


def _too_many_steps(n_finished: int, n_episodes: int, max_steps: int) -> RuntimeError:
    return RuntimeError(
        f"Phase 1 finished only {n_finished} of {n_episodes} reference episodes in {max_steps} "
        "vectorised steps: give the env a time limit (gymnasium.wrappers.TimeLimit) or raise max_steps."
    )


def collect_reference_episodes(
    policy: Any,
    env: VecEnv,
    n_episodes: int,
    deterministic: bool = False,
    max_steps: int | None = None,
    side_by_side: int | None = None,
    seed: int | None = None,
) -> ReferenceRollouts:
    """
    Roll ``policy`` in ``env`` until ``n_episodes`` episodes have finished and record what a
    cost critic and the risk fit need.

    Actions come from ``policy.predict`` (stochastic by default, as the training rollouts sample
    them), which clips them to a Box action space, or unscales them for a squashing policy, exactly
    as ``OnPolicyAlgorithm.collect_rollouts`` does.

    With ``side_by_side`` the episodes run on a copy of ``env`` with that many envs (:func:`reference_env_copy`),
    one batched ``predict`` per step for all of them: the first ``n_episodes`` episodes to start, each run to its
    end, a free env taking the next (:func:`~sb3_grcpo.evaluation.side_by_side_steps`), so short episodes are not
    over-represented; ``env`` itself is not stepped. The copy is closed afterwards.

    On ``env`` itself (``side_by_side`` None; or where no copy can be made, see :func:`reference_env_copy`; or for a
    policy that needs the VecEnv's own stepping: one with a ``predict`` of its own, e.g. a recurrent one, or gSDE,
    whose noise is drawn per sub-env): the env is reset first; with several sub-envs each runs its share of the
    episodes (``(n_episodes + i) // n_envs``, as SB3's ``evaluate_policy``), so short episodes are not
    over-represented; steps past a sub-env's share are not recorded. A VecNormalize in ``env`` is frozen meanwhile
    (its statistics do not move).

    Either way the episodes are stored in the order they started (one env) or finished (several), the observations
    as the policy saw them (normalised where there is a VecNormalize), the rewards raw.

    :param policy: anything with SB3's ``predict(obs, state, episode_start, deterministic)``: a
        policy or an algorithm
    :param env: the target VecEnv; every step must report ``info["cost"]``
    :param n_episodes: episodes to record (>= 1)
    :param deterministic: use the policy's deterministic actions
    :param max_steps: give up (RuntimeError) after this many vectorised steps (batched policy calls); None: no bound
    :param side_by_side: envs of the copy of ``env`` to run the episodes on (None: on ``env`` itself)
    :param seed: the seed of the copy's initial states (:func:`reference_env_copy`)
    :return: the recorded episodes
    """
    n_episodes = _check_collection(policy, env, n_episodes)
    predict = batch_predictor(policy)  # policy.predict's actions (None: a predict of its own, called with its state)
    copied = None
    if side_by_side is not None and predict is not None and not getattr(policy, "use_sde", False):
        copied = reference_env_copy(env, int(side_by_side), seed)
    if copied is not None:
        try:
            return _collect_side_by_side(predict, copied, n_episodes, deterministic, max_steps)
        finally:
            copied.close()
    return _collect_on_env(policy, predict, env, n_episodes, deterministic, max_steps)


def _collect_side_by_side(
    predict: Any, venv: VecEnv, n_episodes: int, deterministic: bool, max_steps: int | None
) -> ReferenceRollouts:
    """:func:`collect_reference_episodes` on a copy made by :func:`reference_env_copy`."""
    base = side_by_side_env(venv)
    assert base is not None
    vec_normalize = unwrap_vec_normalize(venv)
    tracker = EpisodeCostTracker(base.num_envs, keep_step_costs=True)
    observations: dict[int, list[np.ndarray]] = {}
    finished: dict[int, tuple[CostEpisode, list[np.ndarray], bool, np.ndarray]] = {}
    for step in side_by_side_steps(predict, base, vec_normalize, n_episodes, deterministic):
        if max_steps is not None and step.batch >= max_steps:
            raise _too_many_steps(len(finished), n_episodes, max_steps)
        observations.setdefault(step.episode, []).append(np.array(step.observation))
        cost = read_cost(step.info, f"The Phase-1 copy of the target env (sub-env {step.env_index})")
        done = step.terminated or step.truncated
        episode = tracker.step_env(step.env_index, float(cost), done, step.reward)  # type: ignore[arg-type]
        if episode is not None:
            last = step.next_observation[None]
            terminal = vec_normalize.normalize_obs(last) if vec_normalize is not None else np.array(last)
            timeout = step.truncated and not step.terminated  # DummyVecEnv's TimeLimit.truncated
            finished[step.episode] = (episode, observations.pop(step.episode), timeout, terminal[0])
    ordered = [finished[index] for index in range(n_episodes)]
    return _rollouts(
        [episode for episode, _, _, _ in ordered],
        [obs for _, episode_observations, _, _ in ordered for obs in episode_observations],
        [timeout for _, _, timeout, _ in ordered],
        [terminal for _, _, _, terminal in ordered],
        deterministic,
        n_envs=base.num_envs,
        on_copy=True,
    )


def _collect_on_env(
    policy: Any, predict: Any, env: VecEnv, n_episodes: int, deterministic: bool, max_steps: int | None
) -> ReferenceRollouts:
    """:func:`collect_reference_episodes` on the target env itself."""
    n_envs = env.num_envs
    targets = [(n_episodes + index) // n_envs for index in range(n_envs)]
    counts = [0] * n_envs

    episodes: list[CostEpisode] = []
    timeouts: list[bool] = []
    terminal_observations: list[Observation | None] = []
    step_observations: list[Observation] = []
    current_observations: list[list[Observation]] = [[] for _ in range(n_envs)]
    tracker = EpisodeCostTracker(n_envs, keep_step_costs=True)

    with frozen_vec_normalize(env) as vec_normalize:
        observation = env.reset()
        state = None
        episode_start = np.ones(n_envs, dtype=bool)
        if getattr(policy, "use_sde", False) and callable(getattr(policy, "reset_noise", None)):
            policy.reset_noise(n_envs)
        n_steps = 0
        while sum(counts) < n_episodes:
            if max_steps is not None and n_steps >= max_steps:
                raise _too_many_steps(sum(counts), n_episodes, max_steps)
            if predict is not None:
                actions = predict(observation, deterministic)
            else:
                actions, state = policy.predict(
                    observation, state=state, episode_start=episode_start, deterministic=deterministic
                )
            new_observation, rewards, dones, infos = env.step(actions)
            raw_rewards = vec_normalize.get_original_reward() if vec_normalize is not None else rewards
            n_steps += 1
            costs = read_costs(infos, env)
            for index in range(n_envs):
                if counts[index] >= targets[index]:
                    continue
                current_observations[index].append(_index_observation(observation, index))
                episode = tracker.step_env(index, costs[index], bool(dones[index]), float(raw_rewards[index]))
                if episode is not None:
                    episodes.append(episode)
                    step_observations.extend(current_observations[index])
                    timeouts.append(bool(infos[index].get("TimeLimit.truncated", False)))
                    terminal = infos[index].get("terminal_observation")
                    terminal_observations.append(None if terminal is None else _index_observation_single(terminal))
                    current_observations[index] = []
                    counts[index] += 1
            observation = new_observation
            episode_start = dones
    return _rollouts(episodes, step_observations, timeouts, terminal_observations, deterministic, n_envs=n_envs)


def _rollouts(
    episodes: list[CostEpisode],
    step_observations: list[Observation],
    timeouts: list[bool],
    terminal_observations: list[Observation | None],
    deterministic: bool,
    n_envs: int,
    on_copy: bool = False,
) -> ReferenceRollouts:
    """The recorded episodes as :class:`ReferenceRollouts` (per-step arrays episode-contiguous, in their order)."""
    lengths = np.asarray([episode.length for episode in episodes], dtype=np.int64)
    starts = np.zeros(int(lengths.sum()), dtype=bool)
    starts[np.concatenate([[0], np.cumsum(lengths)[:-1]])] = True
    return ReferenceRollouts(
        episode_costs=np.asarray([episode.cost for episode in episodes], dtype=np.float64),
        episode_lengths=lengths,
        episode_rewards=np.asarray([episode.reward for episode in episodes], dtype=np.float64),
        observations=_stack_observations(step_observations, step_observations[0]),
        costs=np.concatenate([episode.step_costs for episode in episodes]),  # type: ignore[misc]
        episode_starts=starts,
        timeouts=np.asarray(timeouts, dtype=bool),
        terminal_observations=terminal_observations,
        deterministic=deterministic,
        n_envs=n_envs,
        on_copy=on_copy,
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
    n_reference_episodes: int = DEFAULT_N_REFERENCE_EPISODES,
    leg_scale: float = 1.0,
    deltas: dict[str, float] | None = None,
    risk_network_kwargs: dict[str, Any] | None = None,
    fit_kwargs: dict[str, Any] | None = None,
    deterministic: bool = False,
    max_steps: int | None = None,
    cost_measure: str = DEFAULT_COST_MEASURE,
    rollout_shape: tuple[int, int] | None = None,
    n_reference_samples: int = DEFAULT_N_REFERENCE_SAMPLES,
    seed: int | None = 0,
    n_reference_envs: int | None = DEFAULT_N_REFERENCE_ENVS,
) -> Phase1Result:
    """
    Phase 1 without a callback: collect the reference episodes, fit a new h_psi on the reference distribution
    of their costs (``cost_measure="episode"``, the paper's) or cost rates (``"rate"``).

    :param policy: pi_ref (anything with SB3's ``predict``)
    :param env: the target VecEnv (a VecNormalize in it is frozen meanwhile, or copied frozen)
    :param n_reference_episodes: N >= 2
    :param leg_scale: m
    :param deltas: named thresholds whose cost limits to report (default delta_min/target/max = 0.1/0.5/0.9)
    :param risk_network_kwargs: keyword arguments of :class:`GeneralizedRiskNetwork`
    :param fit_kwargs: keyword arguments of :func:`fit_risk_network` (lr, max_error, max_iterations, ...)
    :param deterministic: deterministic reference actions (default: sampled, as in training)
    :param max_steps: bound on the vectorised steps of the collection
    :param cost_measure: "episode" or "rate": the reference distribution h_psi is fitted on
    :param rollout_shape: ``(n_steps, n_envs)`` of the training rollout: the reference distribution is then the
        one Phase 2 reads (:func:`rollout_reference_values`, sigma_ref floored at its resolution); None: each
        episode's own value (the paper's form)
    :param n_reference_samples: the resampled rollouts of that distribution
    :param seed: the seed of the resampling and of the copy's initial states
    :param n_reference_envs: the episodes run side by side on a copy of ``env`` with this many envs, where one can be
        made (:func:`collect_reference_episodes`); None: on ``env`` itself
    :return: rollouts, fit, network and cost limits
    """
    n_reference_episodes = check_n_reference_episodes(n_reference_episodes)
    check_cost_measure(cost_measure)
    deltas = dict(DEFAULT_DELTAS if deltas is None else deltas)
    rollouts = collect_reference_episodes(
        policy, env, int(n_reference_episodes), deterministic=deterministic, max_steps=max_steps,
        side_by_side=n_reference_envs, seed=seed,
    )  # fmt: skip
    fit_kwargs = dict(fit_kwargs or {})
    if rollout_shape is None:
        reference_values, estimator = rollouts.measure_values(cost_measure), "episode"
    else:
        reference_values, resolution = rollout_reference_values(
            rollouts, cost_measure, *rollout_shape, n_samples=n_reference_samples, seed=seed
        )
        estimator = "rollout"
        fit_kwargs.setdefault("min_sigma", resolution)
    network = GeneralizedRiskNetwork(**(risk_network_kwargs or {}))
    fit = fit_risk_network(network, reference_values, leg_scale, **fit_kwargs)
    cost_limits = {}
    for name, delta in deltas.items():
        with warnings.catch_warnings(record=True) as caught:
            warnings.simplefilter("always", RuntimeWarning)
            cost_limits[name] = network.cost_quantile(float(delta))
        for warning in caught:
            warnings.warn(f"{name}={delta}: {warning.message}", RuntimeWarning, stacklevel=2)
    return Phase1Result(
        rollouts=rollouts,
        fit=fit,
        network=network,
        leg_scale=float(leg_scale),
        cost_limits=cost_limits,
        deltas=deltas,
        cost_measure=cost_measure,
        reference_values=np.asarray(reference_values, dtype=np.float64),
        reference_estimator=estimator,
    )


def restart_rollouts(model: BaseAlgorithm) -> None:
    """
    Start ``model``'s next rollout from a fresh reset of its env, as SB3's ``_setup_learn`` does (the
    last observation, all episode starts True, the VecNormalize's original observation). A VecNormalize
    in the env is frozen during the reset, so its statistics do not move.

    Phase 1 steps the training env between ``_setup_learn`` and the first rollout; this puts the model
    back where SB3 expects it. SB3 has no public way to restart a run's rollouts, so this writes the three
    attributes ``BaseAlgorithm._setup_learn`` sets (``_last_obs``, ``_last_episode_starts``,
    ``_last_original_obs``), as that function does; tests/test_phase1.py checks a PPO's next rollout starts
    from the fresh reset. :class:`ReferenceLearner` s call it from ``install_reference``; for any
    other SB3 algorithm :class:`ReferenceCostCallback` calls it.

    :param model: an SB3 algorithm with an env
    """
    env = model.get_env()
    if env is None:
        raise ValueError("The model has no env: Phase 1 needs the training env (set it with model.set_env).")
    with frozen_vec_normalize(env) as vec_normalize:
        model._last_obs = env.reset()  # type: ignore[assignment]
        if vec_normalize is not None:
            model._last_original_obs = vec_normalize.get_original_obs()  # type: ignore[assignment]
    model._last_episode_starts = np.ones((env.num_envs,), dtype=bool)


class ReferenceLearner(ABC):
    """
    What :class:`ReferenceCostCallback` asks of a model that takes Phase 1's outcome (GRPCPO is one;
    subclass this to make another). The callback uses nothing else of the model:

    - ``phase1_done``: True once the model holds its reference (the callback then does nothing);
    - :meth:`install_reference`: take Phase 1's outcome.
    """

    #: True once the model holds its reference (Phase 1 has run, or the model was loaded after it).
    phase1_done: bool

    @abstractmethod
    def install_reference(self, result: "Phase1Result") -> None:
        """
        Take Phase 1's outcome and set ``phase1_done``. Phase 1 has stepped the training env, so the
        model must also restart its rollouts from a fresh reset (:func:`restart_rollouts` does that).

        :param result: what Phase 1 measured and fitted
        """


class ReferenceCostCallback(BaseCallback):
    """
    GRPCPO's Phase 1 as an SB3 callback: at the start of ``learn`` (once), roll the reference policy
    in the target env for ``n_reference_episodes``, compute mu_ref and sigma_ref (eq. 8), fit h_psi
    on the rank labels (eq. 12-13) and freeze it. The episodes run side by side on a copy of the training env with
    ``n_reference_envs`` envs, the same body made again with the training env's frozen VecNormalize statistics
    (:func:`reference_env_copy`), or on the training env itself where no copy can be made (an env built from a class
    or an instance; see :func:`collect_reference_episodes`) or ``n_reference_envs`` is None.

    Then, for a :class:`ReferenceLearner` (GRPCPO), ``model.install_reference(result)``: the model takes
    the outcome (GRPCPO also warm-starts its cost critic) and restarts its rollouts. ``self.result`` holds
    the :class:`Phase1Result` in any case, so a plain SB3 algorithm works too
    (``PPO(...).learn(2048, callback=cb)``, then ``cb.result``); its rollouts are restarted by
    :func:`restart_rollouts`. Skipped when it already ran or the model's ``phase1_done`` is true (a
    loaded GRPCPO).

    Either way the env is left as SB3 expects (reset, the next rollout starting there), and Phase 1's
    steps are not counted in ``model.num_timesteps``. A VecNormalize in the env is frozen during Phase 1,
    including that final reset, so its statistics are exactly as before: pi_ref sees the normalisation it
    was trained with. Run on the training env, the reference episodes are recorded by its Monitor wrapper like any
    others (in its file, not in the model's ``ep_info_buffer``); a copy's Monitors write no file.

    Logged (inside ``learn``): ``phase1/mu_ref``, ``phase1/sigma_ref``, ``phase1/median``,
    ``phase1/fit_max_error``, ``phase1/fit_iterations``, ``phase1/n_episodes``, ``phase1/ep_len_mean``,
    ``phase1/ep_rew_mean``, ``phase1/n_envs`` (the envs the episodes ran on side by side), ``phase1/on_copy`` (1 on a
    copy of the training env) and ``phase1/cost_limit_{name}`` for each threshold of ``deltas``, the cost
    limit it stands for. Warns when delta_min's limit lies below the smallest reference cost.

    :param n_reference_episodes: N, reference episodes (>= 2; default 30)
    :param reference_policy: pi_ref (a policy or an algorithm); None: the model's own policy
    :param leg_scale: m; None: the env's ``leg_scale`` attribute (also via ``unwrapped``), else 1.0 with a warning
    :param risk_network_kwargs: keyword arguments of :class:`GeneralizedRiskNetwork`
    :param fit_kwargs: keyword arguments of :func:`fit_risk_network`
    :param deterministic: deterministic reference actions (default: sampled, as the training rollouts)
    :param max_steps: bound on the vectorised steps (batched policy calls) of the collection (None: none)
    :param plot_path: where to draw h_psi against the reference ECDF (PNG), or None
    :param deltas: the named risk thresholds whose cost limits to report and draw (GRPCPO passes its
        ``delta_min``, ``delta_target``, ``delta_max``); None: 0.1, 0.5 and 0.9 under those names
    :param cost_measure: what h_psi is fitted on: the reference episode costs ("episode", the paper's)
        or their cost rates ("rate"); the cost limits are then in those units
    :param reference_estimator: "rollout" (default): the reference distribution is the cost Phase 2 reads once
        per update, measured on resampled reference episodes shaped as the model's rollout (``n_steps`` x
        ``n_envs``; :func:`rollout_reference_values`); "episode": each reference episode's own cost (the paper's;
        also what a model without ``n_steps`` gets)
    :param seed: seed of the resampling and of the copy's initial states (None: the model's seed)
    :param n_reference_envs: envs of the copy of the training env the episodes run on side by side (None: on the
        training env itself)
    :param verbose: 1: print a summary
    """

    def __init__(
        self,
        n_reference_episodes: int = DEFAULT_N_REFERENCE_EPISODES,
        reference_policy: Any = None,
        leg_scale: float | None = None,
        risk_network_kwargs: dict[str, Any] | None = None,
        fit_kwargs: dict[str, Any] | None = None,
        deterministic: bool = False,
        max_steps: int | None = None,
        plot_path: str | Path | None = None,
        deltas: dict[str, float] | None = None,
        cost_measure: str = DEFAULT_COST_MEASURE,
        reference_estimator: str = REFERENCE_ESTIMATORS[0],
        seed: int | None = None,
        n_reference_envs: int | None = DEFAULT_N_REFERENCE_ENVS,
        verbose: int = 0,
    ):
        super().__init__(verbose=verbose)
        self.n_reference_envs = check_n_reference_envs(n_reference_envs)
        if reference_estimator not in REFERENCE_ESTIMATORS:
            raise ValueError(
                f"Unknown reference_estimator {reference_estimator!r}: use one of {list(REFERENCE_ESTIMATORS)} "
                f"(default {REFERENCE_ESTIMATORS[0]!r}; 'episode' is the paper's form)."
            )
        self.reference_estimator = reference_estimator
        self.seed = seed
        if leg_scale is not None and not math.isfinite(float(leg_scale)):
            raise ValueError(f"leg_scale must be a finite number or None, got {leg_scale}.")
        self.n_reference_episodes = check_n_reference_episodes(n_reference_episodes)
        self.reference_policy = reference_policy
        self.leg_scale = leg_scale
        self.risk_network_kwargs = risk_network_kwargs
        self.fit_kwargs = fit_kwargs
        self.deterministic = deterministic
        self.max_steps = max_steps
        if plot_path is not None and importlib.util.find_spec("matplotlib") is None:
            raise ImportError(
                f"ReferenceCostCallback(plot_path={str(plot_path)!r}) draws the risk map with matplotlib, which is not "
                'installed (the core install leaves it out): pip install matplotlib (or "sb3-grcpo[experiments]"), '
                "or pass plot_path=None."
            )
        self.plot_path = plot_path
        self.deltas = {name: float(delta) for name, delta in (DEFAULT_DELTAS if deltas is None else deltas).items()}
        self.cost_measure = check_cost_measure(cost_measure)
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
        learner = self.model if isinstance(self.model, ReferenceLearner) else None
        if self.result is not None or (learner is not None and learner.phase1_done):
            return
        env = self.training_env
        policy = self.reference_policy if self.reference_policy is not None else self.model.policy
        policy_space = getattr(policy, "observation_space", None)
        if policy_space is not None and policy_space.shape != env.observation_space.shape:
            raise ValueError(
                f"The reference policy's observation space {policy_space} does not match the env's "
                f"{env.observation_space}: pi_ref must come from a policy trained on the same observations."
            )
        result = run_reference_phase(
            policy,
            env,
            self.n_reference_episodes,
            leg_scale=self._resolve_leg_scale(env),
            deltas=self.deltas,
            risk_network_kwargs=self.risk_network_kwargs,
            fit_kwargs=self.fit_kwargs,
            deterministic=self.deterministic,
            max_steps=self.max_steps,
            cost_measure=self.cost_measure,
            rollout_shape=self._rollout_shape(),
            seed=self._resampling_seed(),
            n_reference_envs=self.n_reference_envs,
        )
        self._report(result)
        if self.plot_path is not None:
            plot_risk_map(
                result.network,
                result.reference_values,
                self.plot_path,
                deltas=list(self.deltas.values()),
                cost_measure=self.cost_measure,
            )
        self.result = result
        if learner is not None:
            learner.install_reference(result)
        else:
            restart_rollouts(self.model)

    def _resampling_seed(self) -> int:
        """The callback's seed, else the model's; else one drawn from NumPy's global generator (as SB3 draws what an
        unseeded model needs), so a run seeded only globally (the zoo's tuning trials) stays reproducible. It seeds
        the resampling and the copy's initial states."""
        seed = self.seed if self.seed is not None else getattr(self.model, "seed", None)
        return int(np.random.randint(2**31 - 1)) if seed is None else int(seed)

    def _rollout_shape(self) -> tuple[int, int] | None:
        """``(n_steps, n_envs)`` of the model's rollout for the "rollout" estimator; None for "episode" (or a model
        that has no rollout of fixed length)."""
        n_steps = getattr(self.model, "n_steps", None)
        if self.reference_estimator != "rollout" or n_steps is None:
            return None
        return int(n_steps), int(self.model.n_envs)

    def _report(self, result: Phase1Result) -> None:
        fit, rollouts = result.fit, result.rollouts
        smallest = float(np.min(result.reference_values))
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
            "phase1/n_envs": rollouts.n_envs,
            "phase1/on_copy": float(rollouts.on_copy),
        }
        values.update({f"phase1/cost_limit_{name}": limit for name, limit in result.cost_limits.items()})
        for key, value in values.items():  # on_training_start runs inside learn(), after the logger's set-up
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
