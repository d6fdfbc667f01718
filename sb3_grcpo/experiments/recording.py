"""Callbacks that record learning curves the same way for every algorithm (PPO, PCPO, GRPCPO).

- :class:`TrainingEpisodeRecorder`: each finished training episode's stochastic return, length and
  cost, read from ``self.locals`` (``infos[i]["cost"]`` summed per env by
  :class:`~sb3_grcpo.common.costs.EpisodeCostTracker`, ``dones``, and Monitor's ``info["episode"]`` for
  the raw return and length).
- :func:`periodic_evaluation`: the package's :class:`~sb3_grcpo.evaluation.CostEvalCallback` as the
  runner uses it: a deterministic evaluation at the start of training and every ``eval_freq`` steps
  between rollouts, its rows (:data:`EVAL_COLUMNS`) in ``callback.rows``.
"""

from __future__ import annotations

from typing import Any

from stable_baselines3.common.callbacks import BaseCallback
from stable_baselines3.common.vec_env import VecEnv

from sb3_grcpo.common.costs import EpisodeCostTracker, read_costs
from sb3_grcpo.evaluation import CostEvalCallback

#: Columns of the periodic evaluation table.
EVAL_COLUMNS = (
    "timesteps",
    "mean_reward",
    "std_reward",
    "mean_cost",
    "std_cost",
    "mean_cost_rate",
    "mean_length",
    "violation_rate",
    "step_violation_rate",
)
#: Columns of the training-episode table.
TRAIN_COLUMNS = ("timesteps", "reward", "cost", "length")


class TrainingEpisodeRecorder(BaseCallback):
    """Record each finished training episode: ``(timesteps, reward, cost, length)``.

    The cost is the sum of ``info["cost"]`` over the episode's steps; reward and length come from
    Monitor's ``info["episode"]`` (the raw, unnormalised return), so the env must be Monitor-wrapped
    (``make_vec_env`` does it).
    """

    def __init__(self) -> None:
        super().__init__()
        self.rows: list[tuple[int, float, float, int]] = []
        self._tracker: EpisodeCostTracker | None = None

    def _on_training_start(self) -> None:
        self._tracker = EpisodeCostTracker(self.training_env.num_envs)

    def _on_step(self) -> bool:
        infos: list[dict[str, Any]] = self.locals["infos"]
        dones = self.locals["dones"]
        assert self._tracker is not None
        costs = read_costs(infos, self.training_env)
        for index, episode in zip((int(i) for i in dones.nonzero()[0]), self._tracker.step(costs, dones), strict=True):
            monitor_episode = infos[index].get("episode")
            if monitor_episode is None:
                raise ValueError("The training env is not Monitor-wrapped: build it with make_vec_env.")
            self.rows.append((int(self.num_timesteps), float(monitor_episode["r"]), episode.cost, int(monitor_episode["l"])))
        return True


def periodic_evaluation(eval_env: VecEnv, eval_freq: int, n_eval_episodes: int) -> CostEvalCallback:
    """The runner's deterministic evaluation with costs: at the start of training and then every
    ``eval_freq`` total timesteps, between rollouts (so PCPO/GRPCPO's and PPO's rollouts are never
    interrupted); costs required. Its rows are in ``callback.rows`` (:data:`EVAL_COLUMNS` and more).

    :param eval_env: the evaluation VecEnv (Monitor-wrapped; VecNormalize with ``training=False`` when
        the training env normalises; its statistics are synced from the training env first)
    :param eval_freq: evaluate every this many total timesteps
    :param n_eval_episodes: episodes per evaluation
    """
    if eval_freq < 1 or n_eval_episodes < 1:
        raise ValueError(f"eval_freq and n_eval_episodes must be >= 1, got {eval_freq} and {n_eval_episodes}.")
    return CostEvalCallback(
        eval_env,
        n_eval_episodes=n_eval_episodes,
        eval_freq=eval_freq,
        deterministic=True,
        verbose=0,
        warn=False,
        require_cost=True,
        between_rollouts=True,
    )
