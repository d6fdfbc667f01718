"""Callbacks that record learning curves the same way for every algorithm (PPO, PCPO, GRPCPO).

- :class:`TrainingEpisodeRecorder`: each finished training episode's stochastic return, length and
  cost, read from ``self.locals`` (``infos[i]["cost"]`` summed per env, ``dones``, and Monitor's
  ``info["episode"]`` for the raw return and length).
- :class:`CostEvalCallback`: every ``eval_freq`` steps, a deterministic
  :func:`~sb3_grcpo.evaluation.evaluate_with_cost` on a separate env (VecNormalize statistics synced
  from the training env first, as SB3's ``EvalCallback`` does).
"""

from __future__ import annotations

from typing import Any

import numpy as np
from stable_baselines3.common.callbacks import BaseCallback
from stable_baselines3.common.vec_env import VecEnv, sync_envs_normalization

from sb3_grcpo.evaluation import evaluate_with_cost

#: Columns of the periodic evaluation table.
EVAL_COLUMNS = (
    "timesteps",
    "mean_reward",
    "std_reward",
    "mean_cost",
    "std_cost",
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
        self._running_cost: np.ndarray | None = None

    def _on_training_start(self) -> None:
        self._running_cost = np.zeros(self.training_env.num_envs)

    def _on_step(self) -> bool:
        infos: list[dict[str, Any]] = self.locals["infos"]
        dones = self.locals["dones"]
        assert self._running_cost is not None
        for i, info in enumerate(infos):
            if "cost" not in info:
                raise ValueError("The training env does not report info['cost']: use one of sb3_grcpo's env ids.")
            self._running_cost[i] += float(info["cost"])
            if dones[i]:
                episode = info.get("episode")
                if episode is None:
                    raise ValueError("The training env is not Monitor-wrapped: build it with make_vec_env.")
                self.rows.append(
                    (int(self.num_timesteps), float(episode["r"]), float(self._running_cost[i]), int(episode["l"]))
                )
                self._running_cost[i] = 0.0
        return True


class CostEvalCallback(BaseCallback):
    """Deterministic evaluation with costs every ``eval_freq`` training steps (and at step 0).

    :param eval_env: the evaluation VecEnv (Monitor-wrapped; VecNormalize with ``training=False`` when
        the training env normalises)
    :param eval_freq: evaluate every this many total timesteps
    :param n_eval_episodes: episodes per evaluation
    """

    def __init__(self, eval_env: VecEnv, eval_freq: int, n_eval_episodes: int) -> None:
        super().__init__()
        if eval_freq < 1 or n_eval_episodes < 1:
            raise ValueError(f"eval_freq and n_eval_episodes must be >= 1, got {eval_freq} and {n_eval_episodes}.")
        self.eval_env = eval_env
        self.eval_freq = eval_freq
        self.n_eval_episodes = n_eval_episodes
        self.rows: list[dict[str, float]] = []
        self._next_eval = 0

    def evaluate(self) -> None:
        """Run one evaluation now and append its row."""
        sync_envs_normalization(self.training_env, self.eval_env)
        stats = evaluate_with_cost(self.model, self.eval_env, n_eval_episodes=self.n_eval_episodes, deterministic=True)
        self.rows.append({"timesteps": int(self.num_timesteps), **{k: float(stats[k]) for k in EVAL_COLUMNS[1:]}})

    def _on_training_start(self) -> None:
        self._next_eval = self.num_timesteps

    def _on_rollout_start(self) -> None:
        # Between updates, so PCPO/GRPCPO's (and PPO's) rollout state is never interrupted mid-rollout.
        if self.num_timesteps >= self._next_eval:
            self.evaluate()
            while self._next_eval <= self.num_timesteps:
                self._next_eval += self.eval_freq

    def _on_step(self) -> bool:
        return True
