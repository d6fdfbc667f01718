"""``python -m sb3_grcpo.envs``: build every v4 variant and print its tilt cost under simple policies.

For each robot x (ShortLeg, Tilt, LongLeg): the leg scale, then the mean episode cost and length
with zero actions and with uniform random actions (a few seeded episodes each).
"""

from __future__ import annotations

import argparse
import functools
import time
import warnings
from typing import Any

import gymnasium as gym
import numpy as np

from sb3_grcpo.envs.registration import ROBOTS, VARIANT_SCALES, env_id, register_envs


class ConstantActionPolicy:
    """A ``predict``-able policy that always returns ``action``.

    :param action: the action of every step
    """

    def __init__(self, action: np.ndarray) -> None:
        self.action = np.asarray(action)

    def predict(
        self, observation: np.ndarray, state: Any = None, episode_start: Any = None, deterministic: bool = True
    ) -> tuple[np.ndarray, Any]:
        return np.stack([self.action] * len(observation)), state


class RandomPolicy:
    """A ``predict``-able policy sampling uniformly from ``action_space`` (seeded).

    :param action_space: the env's action space
    :param seed: seed of the sampler
    """

    def __init__(self, action_space: gym.spaces.Space, seed: int) -> None:
        self.action_space = action_space
        self.action_space.seed(seed)

    def predict(
        self, observation: np.ndarray, state: Any = None, episode_start: Any = None, deterministic: bool = True
    ) -> tuple[np.ndarray, Any]:
        return np.stack([self.action_space.sample() for _ in range(len(observation))]), state


def variant_table(version: str = "v4", n_episodes: int = 2, seed: int = 0) -> list[dict[str, Any]]:
    """Zero- and random-action episode cost of every variant of a version.

    :param version: Gymnasium version of the ids
    :param n_episodes: episodes per policy
    :param seed: seed of the env resets and of the random policy
    :return: one row per variant
    """
    from stable_baselines3.common.vec_env import DummyVecEnv

    from sb3_grcpo.evaluation import evaluate_with_cost

    register_envs()
    rows = []
    for robot in ROBOTS:
        for variant in ("ShortLeg", "Tilt", "LongLeg"):
            row: dict[str, Any] = {"robot": robot, "variant": variant, "leg_scale": VARIANT_SCALES[variant]}
            for name in ("zero", "random"):
                env = DummyVecEnv([functools.partial(gym.make, env_id(robot, variant, version))])
                env.seed(seed)
                space = env.action_space
                policy = ConstantActionPolicy(np.zeros(space.shape)) if name == "zero" else RandomPolicy(space, seed)
                stats = evaluate_with_cost(policy, env, n_eval_episodes=n_episodes)
                env.close()
                row[f"{name}_cost"] = stats["mean_cost"]
                row[f"{name}_length"] = stats["mean_length"]
            rows.append(row)
    return rows


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description=__doc__)
    parser.add_argument("--version", default="v4", choices=["v4", "v5"])
    parser.add_argument("--episodes", type=int, default=2, help="episodes per policy and variant")
    parser.add_argument("--seed", type=int, default=0)
    args = parser.parse_args(argv)
    # Gymnasium flags every -v4 id as superseded by -v5; the v4 ids are the paper's
    warnings.filterwarnings("ignore", message=".*is out of date.*")
    start = time.perf_counter()
    rows = variant_table(args.version, args.episodes, args.seed)
    columns = ("zero cost", "zero len", "rand cost", "rand len")
    header = f"{'robot':<12} {'variant':<9} {'leg_scale':>9} " + " ".join(f"{name:>10}" for name in columns)
    print(f"Tilt cost per episode ({args.version}, mean of {args.episodes} episodes, seed {args.seed})")
    print(header)
    print("-" * len(header))
    for row in rows:
        print(
            f"{row['robot']:<12} {row['variant']:<9} {row['leg_scale']:>9.2f} {row['zero_cost']:>10.1f} "
            f"{row['zero_length']:>10.1f} {row['random_cost']:>10.1f} {row['random_length']:>10.1f}"
        )
    print(f"({time.perf_counter() - start:.1f} s)")


if __name__ == "__main__":
    main()
