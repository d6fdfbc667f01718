"""Evaluate a policy's return and safety cost: SB3's ``evaluate_policy`` and ``EvalCallback`` plus ``info["cost"]``.

Costs are read (:func:`~sb3_grcpo.common.costs.read_cost`) and summed per episode
(:class:`~sb3_grcpo.common.costs.EpisodeCostTracker`) step by step, with the same episode bookkeeping as the
rewards, so the i-th cost belongs to the i-th reward; the statistics are :func:`~sb3_grcpo.common.costs.summarize_episodes`'.

- :func:`evaluate_with_cost`: one evaluation, its statistics.
- :class:`CostEvalCallback`: SB3's ``EvalCallback`` with the same cost statistics at every evaluation
  (the one cost-aware evaluation callback: the experiment runner and the zoo plugin use it).
- :func:`make_eval_env`: the one builder of an evaluation env with its frozen VecNormalize: an
  :class:`EvaluationVecEnv` of :data:`EVAL_ENVS` envs that runs the episodes side by side, one batched policy
  call per step, in the order and from the initial states a single env seeded once would run them.
- :func:`run_evaluation`: the one runner of evaluation episodes, under both.
"""

from __future__ import annotations

import copy
import os
import warnings
from collections.abc import Callable, Iterator
from pathlib import Path
from typing import Any, NamedTuple

import gymnasium as gym
import numpy as np
from gymnasium.utils import seeding
from stable_baselines3.common.callbacks import EvalCallback
from stable_baselines3.common.env_util import make_vec_env
from stable_baselines3.common.evaluation import evaluate_policy
from stable_baselines3.common.monitor import Monitor
from stable_baselines3.common.vec_env import (
    DummyVecEnv,
    VecEnv,
    VecEnvWrapper,
    VecNormalize,
    sync_envs_normalization,
    unwrap_vec_wrapper,
)

from sb3_grcpo.common.buffers import CostRolloutBuffer
from sb3_grcpo.common.costs import CostEpisode, EpisodeCostTracker, read_cost, summarize_episodes
from sb3_grcpo.common.policies import batch_predictor

__all__ = [
    "EVAL_ENVS",
    "CostEvalCallback",
    "EvaluationRun",
    "EvaluationVecEnv",
    "SideBySideStep",
    "evaluate_with_cost",
    "make_eval_env",
    "run_evaluation",
    "side_by_side_env",
    "side_by_side_steps",
    "summarize_episodes",
]

#: Envs an evaluation env built by :func:`make_eval_env` runs side by side.
EVAL_ENVS = 10


class EvaluationVecEnv(DummyVecEnv):
    """
    A DummyVecEnv whose sub-envs run one evaluation's episodes side by side: :func:`run_evaluation` hands each
    episode to a free sub-env and gives it the initial state that a single env, seeded once with this VecEnv's
    seed and reset after every episode, would draw for it (the protocol of SB3's ``evaluate_policy`` on one
    env). So ``n_envs`` envs run the same episodes, from the same initial states and in the same order, as one
    env runs them, with one batched policy call per step.

    The initial states are drawn by a spare copy of the env (made by the first env's constructor), reset
    with the stream's generator, so nothing is assumed about how an env draws them. As ``evaluate_policy``,
    an evaluation of n episodes uses n draws and drops one: the single env's auto-reset after its last
    episode, whose state the next evaluation's reset replaces.

    :param env_fns: the sub-envs' constructors (as DummyVecEnv's; :func:`make_eval_env` passes them)
    """

    def __init__(self, env_fns: list[Callable[[], gym.Env]]) -> None:
        super().__init__(env_fns)
        self._draw_env = env_fns[0]()
        self._stream_seed: int | None = None
        self._stream: np.random.Generator | None = None

    def seed(self, seed: int | None = None) -> Any:
        """Seed the stream of initial states (and, as DummyVecEnv, the sub-envs' first resets)."""
        self._stream_seed, self._stream = seed, None
        return super().seed(seed)

    def draw_episode_starts(self, n_episodes: int) -> list[np.random.Generator]:
        """
        :param n_episodes: the evaluation's number of episodes
        :return: one generator per episode, in order: the env's ``np_random`` just before that episode's reset
        """
        if self._stream is None:
            self._stream = seeding.np_random(self._stream_seed)[0]
        starts = []
        for _ in range(n_episodes + 1):  # + the single env's auto-reset after the last episode
            starts.append(copy.deepcopy(self._stream))
            self._draw_env.unwrapped.np_random = self._stream
            self._draw_env.reset()
        return starts[:n_episodes]

    def close(self) -> None:
        self._draw_env.close()
        super().close()


def make_eval_env(
    env_id: str,
    seed: int,
    normalization: VecNormalize | str | Path | None = None,
    norm_reward: bool = False,
    n_envs: int = EVAL_ENVS,
) -> VecEnv:
    """
    The evaluation env: an :class:`EvaluationVecEnv` of Monitor-wrapped envs (``make_vec_env``, seeded), with a
    frozen VecNormalize when the policy saw normalised observations.

    :param env_id: the env id
    :param seed: the env's seed
    :param normalization: where the observation statistics come from: a training env's VecNormalize (a new
        frozen wrapper with a copy of its statistics; an ``EvalCallback`` syncs them again before each
        evaluation), a saved ``vecnormalize.pkl`` (loaded, then frozen), or None (no VecNormalize)
    :param norm_reward: keep normalising rewards (what a rollout that trains on them needs); evaluation
        reports raw rewards either way (Monitor's)
    :param n_envs: envs run side by side (:class:`EvaluationVecEnv`); the episodes and their initial states do
        not depend on it
    :return: the VecEnv
    """
    venv: VecEnv = make_vec_env(env_id, n_envs=n_envs, seed=seed, vec_env_cls=EvaluationVecEnv)
    if normalization is None:
        return venv
    if isinstance(normalization, VecNormalize):
        frozen = VecNormalize(venv, training=False, norm_reward=norm_reward)
        sync_envs_normalization(normalization, frozen)
        return frozen
    loaded = VecNormalize.load(str(normalization), venv)
    loaded.training, loaded.norm_reward = False, norm_reward
    return loaded


class _CostRecorder:
    """Each env episode's cost, reward and length, step by step (``evaluate_policy``'s per-step callback, or
    :func:`run_evaluation`'s side-by-side loop).

    An episode ends where ``evaluate_policy`` ends one: at ``done``, and when the env is
    Monitor-wrapped only where ``info`` holds Monitor's ``"episode"``. Its reward and length are then
    Monitor's (what ``evaluate_policy`` returns); without a Monitor, the sum of the raw rewards
    (``VecNormalize.get_original_reward()`` when there is a VecNormalize) and the steps counted here.

    :param env: the evaluated VecEnv
    :param required: False: an env that reports no cost at all is recorded without costs
        (:attr:`has_costs` False; see :mod:`sb3_grcpo.common.costs`); one that reports a cost on some
        steps and not on others is an error either way
    """

    def __init__(self, env: VecEnv, required: bool = True) -> None:
        self.vec_normalize = unwrap_vec_wrapper(env, VecNormalize)
        self.required = required
        self.tracker = EpisodeCostTracker(env.num_envs)
        self.episodes: list[CostEpisode] = []
        self.successes: list[bool] = []  # info["is_success"] at the end of the episodes that report one
        self.has_costs: bool | None = None  # unknown until the first step

    def __call__(self, locals_: dict[str, Any], globals_: dict[str, Any]) -> None:
        i, info = locals_["i"], locals_["info"]
        if self.vec_normalize is not None:
            reward = float(self.vec_normalize.get_original_reward()[i])
        else:
            reward = float(locals_["reward"])
        self.record(i, info, reward, bool(locals_["done"]), locals_["is_monitor_wrapped"])

    def record(self, i: int, info: dict[str, Any], reward: float, done: bool, monitored: bool) -> CostEpisode | None:
        """
        One step of sub-env ``i``.

        :param reward: its raw reward
        :param done: the step ended the sub-env's episode (terminated or truncated)
        :param monitored: the sub-env is Monitor-wrapped
        :return: the episode the step finished, if any (also appended to :attr:`episodes`)
        """
        cost = read_cost(info, f"The evaluation env (sub-env {i})", required=self.required or bool(self.has_costs))
        if self.has_costs is None:
            self.has_costs = cost is not None
        elif cost is not None and not self.has_costs:
            raise ValueError(
                f"The evaluation env (sub-env {i}) reported info['cost'] only after steps without one: an env must "
                "report a cost on every step or on none."
            )
        ended = done and (not monitored or "episode" in info)
        episode = self.tracker.step_env(i, 0.0 if cost is None else cost, ended, reward)
        if episode is None:
            return None
        if monitored:  # what evaluate_policy returns: Monitor's raw return and length
            episode = CostEpisode(
                cost=episode.cost,
                length=int(info["episode"]["l"]),
                reward=float(info["episode"]["r"]),
                violating_steps=episode.violating_steps,
            )
        if info.get("is_success") is not None:
            self.successes.append(bool(info["is_success"]))
        self.episodes.append(episode)
        return episode

    def summary(self) -> dict[str, Any] | None:
        """:func:`summarize_episodes` of the recorded episodes (None when the env reports no costs)."""
        if not self.has_costs:
            return None
        return summarize_episodes(
            [e.cost for e in self.episodes], [e.length for e in self.episodes], [e.reward for e in self.episodes]
        )


class EvaluationRun(NamedTuple):
    """The episodes of one evaluation.

    :param episodes: in the order a single env runs them, with Monitor's reward and length
    :param stats: :func:`~sb3_grcpo.common.costs.summarize_episodes`' statistics (None when the env reports
        no cost and none was required)
    :param successes: ``info["is_success"]`` of the episodes that report one (EvalCallback's success rate)
    """

    episodes: list[CostEpisode]
    stats: dict[str, Any] | None
    successes: list[bool]


def run_evaluation(
    model: Any, env: VecEnv, n_eval_episodes: int, deterministic: bool = True, require_cost: bool = True
) -> EvaluationRun:
    """
    Run ``n_eval_episodes`` episodes of ``model`` on ``env`` and record each one's reward, length and cost.

    On an :class:`EvaluationVecEnv` (what :func:`make_eval_env` builds) the episodes run side by side, one
    batched ``predict`` per step for all running sub-envs, each from the initial state a single env would
    draw for it; a sub-env that finishes takes the next episode, and no step is spent on an episode that is
    not counted. The observations go through the VecNormalize's frozen statistics, the rewards are the raw
    ones (Monitor's). On any other VecEnv, one with a VecEnvWrapper other than a single VecNormalize, or for an SB3
    model with a ``predict`` of its own (e.g. a recurrent one): SB3's ``evaluate_policy``, the costs read by its
    per-step callback.

    The episodes and their initial states are those of ``evaluate_policy`` on one env. The trajectories
    agree with it up to floating point: a batched forward pass can differ from a single-row one in the last
    bits, and a MuJoCo episode can amplify that (three deterministic Hopper episodes of a trained policy: returns
    0.07, 2.2 and 25 apart).

    :param model: anything with SB3's ``predict``
    :param env: the evaluation VecEnv
    :param n_eval_episodes: number of episodes
    :param deterministic: deterministic actions
    :param require_cost: False: an env that reports no cost at all is evaluated without costs (``stats`` None)
    :return: the episodes and their statistics
    """
    vec_normalize = unwrap_vec_wrapper(env, VecNormalize)
    side_by_side = side_by_side_env(env)
    recorder = _CostRecorder(env, required=require_cost)
    was_training = vec_normalize.training if vec_normalize is not None else None
    try:
        if vec_normalize is not None:
            vec_normalize.training = False
        predict = batch_predictor(model) if side_by_side is not None else None
        if side_by_side is not None and predict is not None:
            _run_side_by_side(predict, side_by_side, vec_normalize, n_eval_episodes, deterministic, recorder)
        else:
            evaluate_policy(
                model,
                env,
                n_eval_episodes=n_eval_episodes,
                deterministic=deterministic,
                callback=recorder,
                return_episode_rewards=True,
                warn=False,
            )
    finally:
        if vec_normalize is not None:
            vec_normalize.training = was_training  # type: ignore[assignment]
    return EvaluationRun(recorder.episodes, recorder.summary(), recorder.successes)


def side_by_side_env(env: VecEnv) -> EvaluationVecEnv | None:
    """The :class:`EvaluationVecEnv` under ``env`` when its only VecEnvWrapper is (at most) one VecNormalize, whose
    observation statistics :func:`side_by_side_steps` applies itself; else None (another wrapper, e.g. a frame stack,
    needs the VecEnv's own stepping). SB3's ``unwrap_vec_wrapper`` looks at the wrappers only, not at the base.

    :param env: a VecEnv
    """
    n_normalizers = 0
    while isinstance(env, VecEnvWrapper):
        if not isinstance(env, VecNormalize):
            return None
        n_normalizers += 1
        env = env.venv
    return env if isinstance(env, EvaluationVecEnv) and n_normalizers <= 1 else None


class SideBySideStep(NamedTuple):
    """
    One sub-env's step in :func:`side_by_side_steps`.

    :param env_index: the sub-env that took it
    :param episode: its episode's index, in the order the episodes started
    :param batch: the index of the batched policy call that chose its action (the vectorised step)
    :param observation: the observation the action was chosen for, as the policy saw it (normalised where there is
        a VecNormalize)
    :param reward: the env's (raw) reward
    :param terminated: gymnasium's ``terminated``
    :param truncated: gymnasium's ``truncated``
    :param info: the step's info
    :param next_observation: the env's (raw) observation after the step; at the episode's end, its last one
    """

    env_index: int
    episode: int
    batch: int
    observation: np.ndarray
    reward: float
    terminated: bool
    truncated: bool
    info: dict[str, Any]
    next_observation: np.ndarray


def side_by_side_steps(
    predict: Callable[[np.ndarray, bool], np.ndarray],
    venv: EvaluationVecEnv,
    vec_normalize: VecNormalize | None,
    n_episodes: int,
    deterministic: bool,
) -> Iterator[SideBySideStep]:
    """
    Run ``n_episodes`` episodes on the sub-envs of ``venv`` side by side and yield every step: each sub-env takes
    the next episode when it is free, from the initial state a single env seeded with ``venv``'s seed would draw for
    that episode (:meth:`EvaluationVecEnv.draw_episode_starts`), and one batched ``predict`` per step chooses the
    actions of all running sub-envs. The episodes are the first ``n_episodes`` to start, each run to its end, and no
    step is spent on another; so a short episode is not favoured over a long one. The sub-envs are stepped directly
    (gymnasium's API, no auto-reset); observations go through ``vec_normalize``'s statistics, which do not move.

    :param predict: batched actions, ``(observations, deterministic) -> actions``
        (:func:`~sb3_grcpo.common.policies.batch_predictor`)
    :param venv: the sub-envs (Box observations)
    :param vec_normalize: the VecNormalize whose statistics normalise the observations, or None
    :param n_episodes: how many episodes
    :param deterministic: deterministic actions
    :return: the steps, in the order they are taken; the sub-env is reset for its next episode after the step that
        ends one is yielded
    """
    starts = venv.draw_episode_starts(n_episodes)
    envs = venv.envs
    observations = np.zeros((len(envs), *venv.observation_space.shape), dtype=venv.observation_space.dtype)
    running: dict[int, int] = {}  # sub-env -> the index of the episode it runs
    next_episode = 0

    def start(index: int) -> None:
        nonlocal next_episode
        envs[index].unwrapped.np_random = starts[next_episode]
        observations[index] = envs[index].reset()[0]
        running[index] = next_episode
        next_episode += 1

    for index in range(min(len(envs), n_episodes)):
        start(index)
    batch_index = 0
    while running:
        active = sorted(running)
        batch = observations[active]
        if vec_normalize is not None:
            batch = vec_normalize.normalize_obs(batch)
        actions = predict(batch, deterministic)
        for row, (index, action) in enumerate(zip(active, actions, strict=True)):
            observation, reward, terminated, truncated, info = envs[index].step(action)
            observations[index] = observation
            yield SideBySideStep(
                index, running[index], batch_index, batch[row], float(reward), bool(terminated), bool(truncated), info,
                observation,
            )  # fmt: skip
            if terminated or truncated:
                del running[index]
                if next_episode < n_episodes:
                    start(index)
        batch_index += 1


def _run_side_by_side(
    predict: Callable[[np.ndarray, bool], np.ndarray],
    venv: EvaluationVecEnv,
    vec_normalize: VecNormalize | None,
    n_episodes: int,
    deterministic: bool,
    recorder: _CostRecorder,
) -> None:
    """:func:`run_evaluation` on an :class:`EvaluationVecEnv`, with the model's batch predictor
    (:func:`~sb3_grcpo.common.policies.batch_predictor`); leaves the episodes in ``recorder``, in order."""
    finished: dict[int, CostEpisode] = {}
    for step in side_by_side_steps(predict, venv, vec_normalize, n_episodes, deterministic):
        done = step.terminated or step.truncated
        episode = recorder.record(step.env_index, step.info, step.reward, done, monitored=True)
        if episode is not None:
            finished[step.episode] = episode
    recorder.episodes = [finished[k] for k in range(n_episodes)]


def evaluate_with_cost(
    model: Any,
    env: gym.Env | VecEnv,
    n_eval_episodes: int = 50,
    deterministic: bool = True,
) -> dict[str, Any]:
    """Run ``n_eval_episodes`` episodes (:func:`run_evaluation`); report return, episode cost, violations and
    lengths.

    Rewards are the raw env rewards: Monitor's when the env is Monitor-wrapped (a plain
    ``gym.Env`` is wrapped here), else the sum of ``VecNormalize.get_original_reward()``
    when there is a VecNormalize. A VecNormalize is evaluated with ``training=False``
    (statistics frozen) and its flag is restored afterwards.

    The statistics are :func:`~sb3_grcpo.common.costs.summarize_episodes`'; e.g. ``step_violation_rate``
    is ``sum(episode_costs) / sum(episode_lengths)``: the share of violating steps for a 0/1 cost such as
    :class:`~sb3_grcpo.envs.TiltCost`'s (for another cost, the mean cost per step).

    :param model: anything with SB3's ``predict`` (an algorithm or a policy)
    :param env: a ``gym.Env`` or ``VecEnv`` whose steps report ``info["cost"]`` (:func:`make_eval_env`'s runs
        its episodes side by side)
    :param n_eval_episodes: number of episodes (split over the envs as ``evaluate_policy`` does on another
        VecEnv)
    :param deterministic: deterministic actions
    :return: dict with ``mean_reward``, ``std_reward``, ``mean_cost``, ``std_cost``,
        ``mean_length``, ``std_length``, ``violation_rate`` (share of episodes with cost > 0),
        ``step_violation_rate``, the per-episode lists ``episode_rewards``, ``episode_costs``,
        ``episode_lengths``, and ``mean_cost_rate``, ``std_cost_rate`` (of the per-episode cost / length)
    """
    if not callable(getattr(model, "predict", None)):
        raise TypeError(f"model must have a predict method (an SB3 model or policy), got {type(model).__name__}.")
    if not isinstance(n_eval_episodes, (int, np.integer)) or n_eval_episodes < 1:
        raise ValueError(f"n_eval_episodes must be a positive integer, got {n_eval_episodes!r}.")
    if not isinstance(env, VecEnv):
        if not isinstance(env, gym.Env):
            raise TypeError(f"env must be a gymnasium.Env or an SB3 VecEnv, got {type(env).__name__}.")
        gym_env = env if _is_monitor_wrapped(env) else Monitor(env)
        env = DummyVecEnv([lambda: gym_env])
    stats = run_evaluation(model, env, int(n_eval_episodes), deterministic).stats
    assert stats is not None  # costs are required here
    return stats


def _is_monitor_wrapped(env: gym.Env) -> bool:
    while isinstance(env, gym.Wrapper):
        if isinstance(env, Monitor):
            return True
        env = env.env
    return False


class CostEvalCallback(EvalCallback):
    """
    SB3's :class:`~stable_baselines3.common.callbacks.EvalCallback` that also measures the cost of each
    evaluation episode (``info["cost"]``), with the episodes run by :func:`run_evaluation` as
    :func:`evaluate_with_cost` runs them. Everything EvalCallback does stays (``evaluations.npz``, best model,
    ``eval/mean_reward``, callbacks on a new best and after each evaluation). Per evaluation it adds:

    - ``last_cost_stats``: the :func:`~sb3_grcpo.common.costs.summarize_episodes` statistics of its
      episodes (rewards as :func:`evaluate_with_cost` reports them), and a row ``{"timesteps": ..., **stats}``
      (the scalar statistics) in ``rows``;
    - the log keys ``eval/mean_ep_cost``, ``eval/violation_rate``, ``eval/step_violation_rate`` and
      ``eval/mean_cost_rate`` (recorded before EvalCallback dumps the logger);
    - with a ``log_path``, ``costs`` and ``violating_steps`` (each n_evaluations x n_eval_episodes, like
      ``results``) in ``evaluations.npz``, so ``python -m rl_zoo3.plots.all_plots ... -k costs`` plots
      evaluation costs.

    Missing cost (see :mod:`sb3_grcpo.common.costs`): ``require_cost=None`` (default) requires a cost
    when the model is constrained (a PCPO/GRPCPO), and otherwise evaluates an env that reports no cost at
    all as EvalCallback does (``last_cost_stats`` None, no cost keys): the zoo plugin puts this class in
    place of the zoo's EvalCallback for every algorithm and env. True: always required; False: never.

    Schedule: by default EvalCallback's, every ``eval_freq`` calls of the callback (vectorised steps).
    ``between_rollouts=True``: at the start of training and then at the first rollout start after each
    further ``eval_freq`` *total timesteps*, so an on-policy rollout is never interrupted (the experiment
    runner's choice); the return values of ``callback_on_new_best`` / ``callback_after_eval`` cannot stop
    training there.

    :param eval_env: the evaluation env (Monitor-wrapped; VecNormalize with ``training=False`` when the
        training env normalises)
    :param args: EvalCallback's positional arguments
    :param require_cost: see above
    :param between_rollouts: see above
    :param kwargs: EvalCallback's keyword arguments
    """

    def __init__(
        self,
        eval_env: gym.Env | VecEnv,
        *args: Any,
        require_cost: bool | None = None,
        between_rollouts: bool = False,
        **kwargs: Any,
    ) -> None:
        super().__init__(eval_env, *args, **kwargs)
        if self.eval_freq < 1 and between_rollouts:
            raise ValueError(f"eval_freq must be >= 1 timestep with between_rollouts, got {self.eval_freq}.")
        self.require_cost = require_cost
        self.between_rollouts = between_rollouts
        self.last_cost_stats: dict[str, Any] | None = None
        self.rows: list[dict[str, float]] = []
        self.evaluations_costs: list[list[float]] = []
        self.evaluations_violating_steps: list[list[int]] = []
        self._next_eval = 0

    def _cost_required(self) -> bool:
        if self.require_cost is not None:
            return self.require_cost
        # a model that trains on costs (PCPO, GRPCPO: their rollout buffer carries them) must be evaluated on them
        return isinstance(getattr(self.model, "rollout_buffer", None), CostRolloutBuffer)

    def evaluate(self) -> bool:
        """
        Run one evaluation now, with costs: :func:`run_evaluation` (side by side on :func:`make_eval_env`'s
        env), then what EvalCallback's ``_on_step`` does with an evaluation (``evaluations.npz``, the log keys
        and the dump, the best model, ``callback_on_new_best``, ``callback_after_eval``), in its order.

        :return: whether training should continue (EvalCallback's answer)
        """
        if self.model.get_vec_normalize_env() is not None:
            try:
                sync_envs_normalization(self.training_env, self.eval_env)
            except AttributeError as error:
                raise AssertionError(
                    "Training and eval env are not wrapped the same way: wrap the eval env in the same VecEnv "
                    "wrappers (e.g. VecNormalize) as the training env."
                ) from error
        run = run_evaluation(
            self.model, self.eval_env, self.n_eval_episodes, self.deterministic, require_cost=self._cost_required()
        )
        stats = self.last_cost_stats = run.stats
        self._is_success_buffer = list(run.successes)
        episode_rewards = [float(e.reward) for e in run.episodes]  # type: ignore[arg-type]
        episode_lengths = [int(e.length) for e in run.episodes]
        if stats is not None:
            self.rows.append({"timesteps": int(self.num_timesteps), **{k: v for k, v in stats.items() if np.isscalar(v)}})
        if self.log_path is not None:
            self.evaluations_timesteps.append(self.num_timesteps)
            self.evaluations_results.append(episode_rewards)  # type: ignore[arg-type]
            self.evaluations_length.append(episode_lengths)
            extra: dict[str, Any] = {}
            if self._is_success_buffer:
                self.evaluations_successes.append(self._is_success_buffer)
                extra["successes"] = self.evaluations_successes
            if stats is not None:
                self.evaluations_costs.append(stats["episode_costs"])
                self.evaluations_violating_steps.append([e.violating_steps for e in run.episodes])
                extra.update(costs=self.evaluations_costs, violating_steps=self.evaluations_violating_steps)
            np.savez(
                self.log_path,
                timesteps=self.evaluations_timesteps,
                results=self.evaluations_results,
                ep_lengths=self.evaluations_length,
                **extra,
            )

        mean_reward, std_reward = float(np.mean(episode_rewards)), float(np.std(episode_rewards))
        mean_length, std_length = float(np.mean(episode_lengths)), float(np.std(episode_lengths))
        self.last_mean_reward = mean_reward
        if self.verbose >= 1:
            print(f"Eval num_timesteps={self.num_timesteps}, episode_reward={mean_reward:.2f} +/- {std_reward:.2f}")
            print(f"Episode length: {mean_length:.2f} +/- {std_length:.2f}")
        self.logger.record("eval/mean_reward", mean_reward)
        self.logger.record("eval/mean_ep_length", mean_length)
        if stats is not None:
            self.logger.record("eval/mean_ep_cost", stats["mean_cost"])
            self.logger.record("eval/violation_rate", stats["violation_rate"])
            self.logger.record("eval/step_violation_rate", stats["step_violation_rate"])
            self.logger.record("eval/mean_cost_rate", stats["mean_cost_rate"])
        if self._is_success_buffer:
            success_rate = float(np.mean(self._is_success_buffer))
            if self.verbose >= 1:
                print(f"Success rate: {100 * success_rate:.2f}%")
            self.logger.record("eval/success_rate", success_rate)
        self.logger.record("time/total_timesteps", self.num_timesteps, exclude="tensorboard")
        self.logger.dump(self.num_timesteps)

        continue_training = True
        if mean_reward > self.best_mean_reward:
            if self.verbose >= 1:
                print("New best mean reward!")
            if self.best_model_save_path is not None:
                self.model.save(os.path.join(self.best_model_save_path, "best_model"))
            self.best_mean_reward = mean_reward
            if self.callback_on_new_best is not None:
                continue_training = self.callback_on_new_best.on_step()
        if self.callback is not None:
            continue_training = continue_training and self._on_event()
        self._on_cost_evaluation(stats)
        return continue_training

    def _init_callback(self) -> None:
        if isinstance(self.eval_env, EvaluationVecEnv) and isinstance(self.training_env, DummyVecEnv):
            # EvalCallback warns unless the training env is an instance of the eval env's type: a DummyVecEnv
            # is not one of its subclass EvaluationVecEnv, though the two wrap their envs alike
            with warnings.catch_warnings():
                warnings.filterwarnings("ignore", message="Training and eval env are not of the same type")
                super()._init_callback()
        else:
            super()._init_callback()

    def _on_cost_evaluation(self, cost_stats: dict[str, Any] | None) -> None:
        """Called after each evaluation with its cost statistics (None without costs); for subclasses."""

    def _on_step(self) -> bool:
        if self.between_rollouts or not (self.eval_freq > 0 and self.n_calls % self.eval_freq == 0):
            return True
        return self.evaluate()

    def _on_training_start(self) -> None:
        self._next_eval = self.num_timesteps

    def _on_rollout_start(self) -> None:
        if self.between_rollouts and self.num_timesteps >= self._next_eval:
            self.evaluate()
            while self._next_eval <= self.num_timesteps:
                self._next_eval += self.eval_freq
