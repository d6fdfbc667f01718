"""
Training throughput of PCPO and GRPCPO (Phase 2) against sb3-contrib's TRPO and SB3's PPO, interleaved in one run.

Each repeat trains every algorithm once for the same number of steps on the same env, net and
``n_steps`` (so machine noise hits all alike); the table reports median steps/s and the ratio to
TRPO measured in the same run. Every model first learns one untimed update (GRPCPO also runs its
Phase 1 there); the timed part is the training after it. Throughput is measured on the process's
CPU time (``time.process_time``; one torch thread and DummyVecEnv, so the process uses one core),
which other load on a shared machine hardly moves; wall-clock steps/s are reported beside it.

Beside the algorithms, per n_envs: "raw env", the env itself stepped with random actions through the same
DummyVecEnv (the limit no algorithm can pass), and the evaluation's cost: "eval side by side" is
``evaluate_with_cost`` on ``make_eval_env``'s env (its episodes run side by side, one batched policy call per
step), "eval one env" the same episodes one after another on one env (SB3's ``evaluate_policy``), both of
PCPO's policy after its warm-up, deterministic, in evaluation steps per CPU second.

    python benchmarks/speed.py --env HopperShortLeg-v4 --n-envs 1 8 --steps 8192 --repeats 3
    python benchmarks/speed.py --width 256 --out benchmarks/results/speed_256.csv
"""

import argparse
import statistics
import sys
import time
from pathlib import Path

import pandas as pd
import torch as th
from sb3_contrib import TRPO
from stable_baselines3 import PPO
from stable_baselines3.common.env_util import make_vec_env

import sb3_grcpo  # noqa: F401  (registers the env ids)
from sb3_grcpo import GRPCPO, PCPO
from sb3_grcpo.evaluation import evaluate_with_cost, make_eval_env
from sb3_grcpo.experiments.files import write_csv

EVAL_ROWS = ("raw env", "eval side by side", "eval one env")


def build(name: str, env_id: str, n_envs: int, n_steps_total: int, seed: int, width: int = 64):
    env = make_vec_env(env_id, n_envs=n_envs, seed=seed)
    n_steps = max(n_steps_total // n_envs, 1)
    common = dict(n_steps=n_steps, seed=seed, device="cpu", policy_kwargs=dict(net_arch=[width, width]))
    if name == "TRPO":
        return TRPO("MlpPolicy", env, batch_size=128, **common)
    if name == "PPO":
        return PPO("MlpPolicy", env, batch_size=64, **common)
    if name == "PCPO":
        return PCPO("MlpPolicy", env, batch_size=128, **common)
    if name == "GRPCPO":  # pi_ref = its own initial policy; Phase 1 happens in the untimed warm-up
        return GRPCPO("MlpPolicy", env, batch_size=128, n_reference_episodes=5, **common)
    raise ValueError(name)


def raw_env_steps_per_s(env_id: str, n_envs: int, steps: int, seed: int) -> float:
    """The env alone: random actions through make_vec_env's DummyVecEnv, steps per CPU second."""
    env = make_vec_env(env_id, n_envs=n_envs, seed=seed)
    env.action_space.seed(seed)
    env.reset()
    actions = [[env.action_space.sample() for _ in range(n_envs)] for _ in range(steps // n_envs)]
    start = time.process_time()
    for action in actions:
        env.step(action)
    return (steps // n_envs) * n_envs / (time.process_time() - start)


def eval_steps_per_s(model, env_id: str, episodes: int, seed: int, side_by_side: bool) -> float:
    """``episodes`` deterministic evaluation episodes of ``model``, steps per CPU second."""
    env = make_eval_env(env_id, seed) if side_by_side else make_vec_env(env_id, n_envs=1, seed=seed)
    start = time.process_time()
    stats = evaluate_with_cost(model, env, n_eval_episodes=episodes)
    return sum(stats["episode_lengths"]) / (time.process_time() - start)


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--env", default="HopperShortLeg-v4")
    parser.add_argument("--n-envs", type=int, nargs="+", default=[1, 8])
    parser.add_argument("--steps", type=int, default=8192, help="training steps per measurement")
    parser.add_argument("--batch", type=int, default=2048, help="samples per update (n_steps * n_envs)")
    parser.add_argument("--repeats", type=int, default=3)
    parser.add_argument("--algos", nargs="+", default=["PCPO", "GRPCPO", "TRPO", "PPO"])
    parser.add_argument("--width", type=int, default=64, help="hidden units of both layers (net_arch [w, w])")
    parser.add_argument("--eval-episodes", type=int, default=20, help="episodes of each evaluation row; 0: none")
    parser.add_argument("--out", default="benchmarks/results/speed.csv")
    args = parser.parse_args(argv)
    th.set_num_threads(1)

    rows = []
    for n_envs in args.n_envs:
        names = [*args.algos, *(EVAL_ROWS if args.eval_episodes > 0 else EVAL_ROWS[:1])]
        samples: dict[str, list[float]] = {name: [] for name in names}
        wall: dict[str, list[float]] = {name: [] for name in names}
        for repeat in range(args.repeats):
            for name in args.algos:
                model = build(name, args.env, n_envs, args.batch, seed=repeat, width=args.width)
                model.learn(args.batch)  # warm-up: one update (and GRPCPO's Phase 1), not timed
                start, start_wall = time.process_time(), time.perf_counter()
                model.learn(args.steps, reset_num_timesteps=False)
                samples[name].append(args.steps / (time.process_time() - start))
                wall[name].append(args.steps / (time.perf_counter() - start_wall))
                if name == "PCPO" and args.eval_episodes > 0:
                    for row_name, side_by_side in zip(EVAL_ROWS[1:], (True, False), strict=True):
                        samples[row_name].append(eval_steps_per_s(model, args.env, args.eval_episodes, repeat, side_by_side))
            samples["raw env"].append(raw_env_steps_per_s(args.env, n_envs, args.steps, seed=repeat))
        trpo = statistics.median(samples["TRPO"]) if "TRPO" in samples else float("nan")
        for name in names:
            if not samples[name]:
                continue
            median = statistics.median(samples[name])
            rows.append(
                dict(
                    env=args.env,
                    n_envs=n_envs,
                    width=args.width,
                    algo=name,
                    steps_per_s=round(median, 1),
                    ratio_to_trpo=round(median / trpo, 3),
                    wall_steps_per_s=round(statistics.median(wall[name]), 1) if wall[name] else float("nan"),
                    runs=";".join(f"{s:.0f}" for s in samples[name]),
                )
            )

    header = f"{'env':<20} {'n_envs':>6} {'width':>5} {'algo':<17} {'steps/s':>9} {'x TRPO':>7} {'wall':>7}"
    print(f"{header}  runs (CPU-time steps/s)")
    for row in rows:
        line = f"{row['env']:<20} {row['n_envs']:>6} {row['width']:>5} {row['algo']:<17} {row['steps_per_s']:>9.1f}"
        line += f" {row['ratio_to_trpo']:>7.3f} {row['wall_steps_per_s']:>7.0f}"
        print(f"{line}  {row['runs']}")
    out = Path(args.out)
    write_csv(out, pd.DataFrame(rows))
    print(f"wrote {out}  (command: python {' '.join(sys.argv)})")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
