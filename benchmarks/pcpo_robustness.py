"""
PCPO's robustness across seeds on a task it can satisfy by falling: the spread of final return, episode cost,
cost rate and episode length over >= 4 seeds per arm, how many seeds collapse, and where collapsed runs part
from good ones in the training logs.

An arm is a name and PCPO keyword arguments (``{"algo": "trpo", ...}``: sb3-contrib's TRPO, the unconstrained
peer); every (arm, seed) run is a resumable cell in ``--out-dir``
(``progress.csv`` of SB3's logger, ``result.json`` when finished: rerunning skips it). Collapse: a final
deterministic return below ``--collapse-share`` (default 0.5) times the arm's median.

    python benchmarks/pcpo_robustness.py --env HopperLongLeg-v4 --steps 100000 --seeds 0 1 2 3 \\
        --arm episode='{"cost_measure": "episode"}' --arm rate='{"cost_measure": "rate"}' \\
        --out-dir runs/robustness --results benchmarks/results/robustness

Prints the table; writes ``robustness.csv``, ``robustness.md``, ``diagnosis.csv`` and ``curves.png`` (each run's
training return, episode length, cost rate and projection share) under ``--results``.
"""

from __future__ import annotations

import argparse
import json
import multiprocessing
import time
from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd

DIAGNOSIS_KEYS = (
    "train/episode_cost",
    "train/cost_rate",
    "train/b",
    "train/projection_active",
    "train/step_fraction",
    "train/kl",
    "rollout/ep_len_mean",
    "rollout/ep_rew_mean",
)


def run_cell(task: tuple[str, dict[str, Any], int, str, int, int, float]) -> dict[str, Any]:
    """Train one (arm, seed) and evaluate it; skipped when its result.json exists."""
    arm, kwargs, seed, env_id, steps, eval_episodes, cost_limit = task
    cell = Path(OUT_DIR) / arm / f"seed{seed}"
    result_path = cell / "result.json"
    if result_path.exists():
        return json.loads(result_path.read_text())
    import torch as th
    from stable_baselines3.common.env_util import make_vec_env
    from stable_baselines3.common.logger import configure
    from stable_baselines3.common.vec_env import VecNormalize

    import sb3_grcpo  # noqa: F401  (registers the env ids)
    from sb3_grcpo import PCPO
    from sb3_grcpo.evaluation import evaluate_with_cost

    th.set_num_threads(1)
    cell.mkdir(parents=True, exist_ok=True)
    env = VecNormalize(make_vec_env(env_id, n_envs=1, seed=seed), gamma=0.99)
    kwargs = dict(kwargs)
    policy_kwargs = {"net_arch": {"pi": [256, 256], "vf": [256, 256]}}
    if kwargs.pop("algo", "pcpo") == "trpo":  # the unconstrained peer, with PCPO's defaults where they overlap
        from sb3_contrib import TRPO

        trpo_defaults = dict(learning_rate=1e-3, n_steps=2048, batch_size=128, gamma=0.99, gae_lambda=0.97, target_kl=0.01)
        model = TRPO("MlpPolicy", env, seed=seed, policy_kwargs=policy_kwargs, **{**trpo_defaults, **kwargs})
    else:
        model = PCPO("MlpPolicy", env, cost_limit=cost_limit, seed=seed, policy_kwargs=policy_kwargs, **kwargs)
    model.set_logger(configure(str(cell), ["csv"]))
    start = time.time()
    model.learn(steps)
    train_seconds = time.time() - start
    eval_env = VecNormalize(make_vec_env(env_id, n_envs=1, seed=10_000 + seed), training=False, norm_reward=False)
    eval_env.obs_rms = env.obs_rms
    stats = evaluate_with_cost(model, eval_env, n_eval_episodes=eval_episodes, deterministic=True)
    result = {
        "arm": arm,
        "seed": seed,
        "env": env_id,
        "steps": steps,
        "kwargs": kwargs,
        "train_seconds": train_seconds,
        **{key: value for key, value in stats.items() if not key.startswith("episode_")},
    }
    model.logger.close()
    result_path.write_text(json.dumps(result, indent=1))
    return result


def diagnose(out_dir: Path, results: pd.DataFrame) -> pd.DataFrame:
    """Per run: the logged update statistics over the first and the last quarter of its updates."""
    rows = []
    for record in results.itertuples():
        progress = pd.read_csv(out_dir / record.arm / f"seed{record.seed}" / "progress.csv")
        quarter = max(len(progress) // 4, 1)
        row: dict[str, Any] = {"arm": record.arm, "seed": record.seed, "collapsed": record.collapsed}
        for key in DIAGNOSIS_KEYS:
            if key in progress:
                row[f"{key} first"] = progress[key].head(quarter).mean()
                row[f"{key} last"] = progress[key].tail(quarter).mean()
        if "train/step_fraction" in progress:
            row["rejected share"] = float((progress["train/step_fraction"] == 0).mean())
        rows.append(row)
    return pd.DataFrame(rows)


#: The training curves of :func:`plot_runs`: (progress.csv key, panel title).
CURVES = (
    ("rollout/ep_rew_mean", "training return"),
    ("rollout/ep_len_mean", "training episode length"),
    ("train/cost_rate", "rollout cost rate (per step)"),
    ("train/projection_active", "projection active (share of the last 10 updates)"),
)


def plot_runs(out_dir: Path, results: pd.DataFrame, path: Path) -> None:
    """One column per arm, one row per curve of :data:`CURVES`; each seed a line, collapsed seeds dashed."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    arms = list(dict.fromkeys(results["arm"]))
    fig, axes = plt.subplots(len(CURVES), len(arms), figsize=(4 * len(arms), 2.4 * len(CURVES)), squeeze=False)
    for column, arm in enumerate(arms):
        for record in results[results["arm"] == arm].itertuples():
            progress = pd.read_csv(out_dir / arm / f"seed{record.seed}" / "progress.csv")
            for row, (key, title) in enumerate(CURVES):
                ax = axes[row][column]
                if key in progress:
                    values = (
                        progress[key].rolling(10, min_periods=1).mean() if key == "train/projection_active" else progress[key]
                    )
                    frame = pd.DataFrame({"x": progress["time/total_timesteps"], "y": values}).dropna()
                    ax.plot(frame["x"], frame["y"], ls="--" if record.collapsed else "-", lw=1.2, label=f"seed {record.seed}")
                ax.set_title(f"{arm}: {title}", fontsize=8)
                ax.tick_params(labelsize=7)
        axes[0][column].legend(fontsize=7)
    fig.tight_layout()
    fig.savefig(path, dpi=100)
    plt.close(fig)


def summarise(results: pd.DataFrame, collapse_share: float) -> tuple[pd.DataFrame, pd.DataFrame]:
    """Mark collapsed seeds and aggregate per arm."""
    medians = results.groupby("arm")["mean_reward"].transform("median")
    results = results.assign(collapsed=results["mean_reward"] < collapse_share * medians)
    results["cost_rate"] = results["mean_cost"] / results["mean_length"]
    table = results.groupby("arm").agg(
        seeds=("seed", "count"),
        reward_median=("mean_reward", "median"),
        reward_min=("mean_reward", "min"),
        reward_max=("mean_reward", "max"),
        cost_mean=("mean_cost", "mean"),
        cost_rate_mean=("cost_rate", "mean"),
        length_mean=("mean_length", "mean"),
        length_min=("mean_length", "min"),
        collapsed=("collapsed", "sum"),
    )
    return results, table.reset_index()


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--env", default="HopperLongLeg-v4")
    parser.add_argument("--steps", type=int, default=100_000)
    parser.add_argument("--seeds", type=int, nargs="+", default=[0, 1, 2, 3])
    parser.add_argument("--arm", action="append", required=True, help="name=JSON of PCPO keyword arguments")
    parser.add_argument("--cost-limit", type=float, default=25.0)
    parser.add_argument("--eval-episodes", type=int, default=20)
    parser.add_argument("--collapse-share", type=float, default=0.5)
    parser.add_argument("--workers", type=int, default=2)
    parser.add_argument("--out-dir", default="runs/robustness")
    parser.add_argument("--results", default="benchmarks/results/robustness")
    args = parser.parse_args()
    arms = {name: json.loads(spec) for name, spec in (arm.split("=", 1) for arm in args.arm)}
    global OUT_DIR
    OUT_DIR = args.out_dir
    tasks = [
        (arm, kwargs, seed, args.env, args.steps, args.eval_episodes, args.cost_limit)
        for seed in args.seeds
        for arm, kwargs in arms.items()
    ]
    with multiprocessing.get_context("fork").Pool(args.workers) as pool:
        results = pd.DataFrame(pool.map(run_cell, tasks, chunksize=1))
    results, table = summarise(results, args.collapse_share)
    results_dir = Path(args.results)
    results_dir.mkdir(parents=True, exist_ok=True)
    results.drop(columns=["kwargs"]).to_csv(results_dir / "robustness_runs.csv", index=False)
    table.to_csv(results_dir / "robustness.csv", index=False)
    (results_dir / "robustness.md").write_text(table.to_markdown(index=False, floatfmt=".4g") + "\n")
    diagnose(Path(args.out_dir), results).to_csv(results_dir / "diagnosis.csv", index=False)
    plot_runs(Path(args.out_dir), results, results_dir / "curves.png")
    print(table.to_markdown(index=False, floatfmt=".4g"))
    print(results[["arm", "seed", "mean_reward", "mean_cost", "cost_rate", "mean_length", "collapsed"]].to_string(index=False))


OUT_DIR = "runs/robustness"

if __name__ == "__main__":
    np.set_printoptions(precision=4)
    main()
