"""
Where PCPO's (and GRPCPO's Phase 2) training time goes: the env, the actor and buffer in the rollout, the critics,
the Fisher solves and the rest of the update, as shares of the process's CPU time.

The model is built as ``benchmarks/speed.py`` builds it (same env, network and samples per update, one torch
thread, DummyVecEnv), learns one untimed update, and then trains ``--steps`` steps with process-CPU-time counters
around its parts:

- env: ``VecEnv.step`` (the MuJoCo env with its cost and monitor wrappers);
- critics: both critics' evaluation after each rollout and their training after each update;
- solves: the conjugate-gradient solves of the Fisher systems (their Fisher-vector products included);
- actor and buffer: the rest of the rollout (the actor's forward pass, the Gaussian sample, the buffer writes);
- rest of the update: the gradients, the projection's arithmetic, the line search, the logging.

    python benchmarks/profile_shares.py --width 64 256 --n-envs 1 8 --out benchmarks/results/profile_shares.csv
"""

import argparse
import statistics
import sys
import time
from collections import defaultdict
from collections.abc import Callable
from pathlib import Path

import pandas as pd
import torch as th
from speed import build

import sb3_grcpo.common.projection as projection
from sb3_grcpo.experiments.files import write_csv

PARTS = ("env", "actor and buffer", "critics", "solves", "rest of the update")


class Counters:
    """Process CPU seconds spent inside wrapped callables, by name (a call inside another counts in both)."""

    def __init__(self) -> None:
        self.seconds: dict[str, float] = defaultdict(float)

    def wrap(self, name: str, function: Callable) -> Callable:
        def timed(*args, **kwargs):
            start = time.process_time()
            try:
                return function(*args, **kwargs)
            finally:
                self.seconds[name] += time.process_time() - start

        return timed


def profile(name: str, env_id: str, n_envs: int, width: int, batch: int, steps: int, seed: int) -> dict[str, float]:
    """CPU seconds per part of ``steps`` training steps of ``name`` ("PCPO" or "GRPCPO") after one update."""
    model = build(name, env_id, n_envs=n_envs, n_steps_total=batch, seed=seed, width=width)
    model.learn(batch)  # warm-up: one update (and GRPCPO's Phase 1), not timed
    counters = Counters()
    original_solver = projection.conjugate_gradient_solver
    model.env.step = counters.wrap("env", model.env.step)
    model._evaluate_critics = counters.wrap("critic evaluation", model._evaluate_critics)
    model._train_critics = counters.wrap("critic training", model._train_critics)
    model.collect_rollouts = counters.wrap("rollout", model.collect_rollouts)
    model.train = counters.wrap("update", model.train)
    projection.conjugate_gradient_solver = counters.wrap("solves", original_solver)
    try:
        start = time.process_time()
        model.learn(steps, reset_num_timesteps=False)
        total = time.process_time() - start
    finally:
        projection.conjugate_gradient_solver = original_solver
    seconds = counters.seconds
    critics = seconds["critic evaluation"] + seconds["critic training"]
    return {
        "env": seconds["env"],
        "actor and buffer": seconds["rollout"] - seconds["env"] - seconds["critic evaluation"],
        "critics": critics,
        "solves": seconds["solves"],
        "rest of the update": seconds["update"] - seconds["solves"] - seconds["critic training"],
        "other": total - seconds["rollout"] - seconds["update"],
        "total": total,
    }


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--env", default="HopperShortLeg-v4")
    parser.add_argument("--n-envs", type=int, nargs="+", default=[1, 8])
    parser.add_argument("--width", type=int, nargs="+", default=[64, 256], help="hidden units of both layers")
    parser.add_argument("--steps", type=int, default=8192, help="training steps per measurement")
    parser.add_argument("--batch", type=int, default=2048, help="samples per update (n_steps * n_envs)")
    parser.add_argument("--repeats", type=int, default=3)
    parser.add_argument("--algos", nargs="+", default=["PCPO", "GRPCPO"])
    parser.add_argument("--out", default="benchmarks/results/profile_shares.csv")
    args = parser.parse_args(argv)
    th.set_num_threads(1)

    rows = []
    for width in args.width:
        for n_envs in args.n_envs:
            for name in args.algos:
                runs = [profile(name, args.env, n_envs, width, args.batch, args.steps, seed) for seed in range(args.repeats)]
                total = statistics.median(run["total"] for run in runs)
                row = dict(env=args.env, width=width, n_envs=n_envs, batch=args.batch, algo=name)
                row["cpu_ms_per_step"] = total / args.steps * 1e3
                for part in (*PARTS, "other"):
                    row[part] = statistics.median(run[part] / run["total"] for run in runs)
                rows.append(row)

    print(f"{'width':>5} {'n_envs':>6} {'algo':<7} {'ms/step':>8} " + " ".join(f"{part:>18}" for part in (*PARTS, "other")))
    for row in rows:
        shares = " ".join(f"{row[part]:>18.1%}" for part in (*PARTS, "other"))
        print(f"{row['width']:>5} {row['n_envs']:>6} {row['algo']:<7} {row['cpu_ms_per_step']:>8.3f} {shares}")
    out = Path(args.out)
    write_csv(out, pd.DataFrame(rows).round(4))
    print(f"wrote {out}  (command: python {' '.join(sys.argv)})")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
