"""
Why a PPO source run does or does not learn: its training statistics side by side with another run's, from the
``progress.csv`` files SB3's logger wrote (a source cell of ``sb3-grcpo source`` keeps one).

Each ``--run LABEL=PATH`` names a cell folder (or its ``progress.csv``). Per run and PPO update it keeps the
training return and episode length, PPO's approximate KL, the action std and the clip fraction, and each periodic
deterministic evaluation (reward, tilted share of steps).

    python benchmarks/source_diagnosis.py \\
        --run paper=runs/eval_paper/source/AntTilt-v4/ppo/seed0 \\
        --run zoo=runs/ant_zoo_defaults/source/AntTilt-v4/ppo/seed0 \\
        --results benchmarks/results/evaluation/diagnostics/ant_source

Prints a table (one row per run: the last evaluation, the largest approximate KL and the last action std) and writes
``updates.csv``, ``evaluations.csv``, ``summary.csv`` and ``curves.png`` under ``--results``.
"""

from __future__ import annotations

import argparse
from pathlib import Path

import pandas as pd

from sb3_grcpo.experiments.files import PROGRESS_FILE, read_progress, save_figure

UPDATE_COLUMNS = {
    "time/total_timesteps": "timesteps",
    "rollout/ep_rew_mean": "train_return",
    "rollout/ep_len_mean": "train_length",
    "train/approx_kl": "approx_kl",
    "train/std": "action_std",
    "train/clip_fraction": "clip_fraction",
}
EVAL_COLUMNS = {
    "time/total_timesteps": "timesteps",
    "eval/mean_reward": "eval_reward",
    "eval/mean_ep_length": "eval_length",
    "eval/step_violation_rate": "eval_step_violation_rate",
}


def split_progress(path: Path) -> tuple[pd.DataFrame, pd.DataFrame]:
    """The update rows and the evaluation rows of one ``progress.csv`` (SB3 writes both kinds to one file).

    :param path: the file, or the folder holding it
    :raises FileNotFoundError: naming the missing file
    """
    folder = path.parent if path.name == PROGRESS_FILE else path
    frame = read_progress(folder)
    if frame.empty:
        raise FileNotFoundError(f"No progress.csv in {folder}: pass a source cell folder (it keeps SB3's progress.csv).")
    updates = frame.dropna(subset=["train/approx_kl"])[list(UPDATE_COLUMNS)].rename(columns=UPDATE_COLUMNS)
    evals = frame.dropna(subset=["eval/mean_reward"])[list(EVAL_COLUMNS)].rename(columns=EVAL_COLUMNS)
    return updates.reset_index(drop=True), evals.reset_index(drop=True)


def summarize(label: str, updates: pd.DataFrame, evals: pd.DataFrame) -> dict[str, float | str]:
    """One row per run: how far it got, its last evaluation, the largest approximate KL and its last action std."""
    last_eval = evals.iloc[-1]
    return {
        "run": label,
        "timesteps": int(updates["timesteps"].iloc[-1]),
        "last_eval_reward": float(last_eval["eval_reward"]),
        "last_eval_length": float(last_eval["eval_length"]),
        "last_eval_step_violation_rate": float(last_eval["eval_step_violation_rate"]),
        "median_approx_kl": float(updates["approx_kl"].median()),
        "max_approx_kl": float(updates["approx_kl"].max()),
        "last_action_std": float(updates["action_std"].iloc[-1]),
    }


def plot(runs: dict[str, tuple[pd.DataFrame, pd.DataFrame]], path: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    panels = [
        ("train_return", "training return (rollout mean)", "linear"),
        ("train_length", "training episode length", "linear"),
        ("approx_kl", "PPO approximate KL per update", "log"),
        ("action_std", "action std", "linear"),
    ]
    figure, axes = plt.subplots(1, len(panels), figsize=(4.2 * len(panels), 3.4))
    for axis, (column, title, scale) in zip(axes, panels, strict=True):
        for label, (updates, _) in runs.items():
            axis.plot(updates["timesteps"], updates[column], label=label, linewidth=1)
        axis.set_title(title, fontsize=9)
        axis.set_xlabel("steps")
        axis.set_yscale(scale)
    axes[0].legend(fontsize=8)
    figure.tight_layout()
    save_figure(figure, path, dpi=110)
    plt.close(figure)


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(
        description=__doc__.split("\n\n")[1], formatter_class=argparse.RawDescriptionHelpFormatter
    )
    parser.add_argument("--run", action="append", required=True, metavar="LABEL=PATH", help="a run: its label and cell folder")
    parser.add_argument("--results", type=Path, required=True, help="folder for the CSV files and curves.png")
    args = parser.parse_args(argv)
    runs: dict[str, tuple[pd.DataFrame, pd.DataFrame]] = {}
    for item in args.run:
        if "=" not in item:
            parser.error(f"--run {item!r}: write LABEL=PATH, e.g. paper=runs/eval_paper/source/AntTilt-v4/ppo/seed0")
        label, path = item.split("=", 1)
        runs[label] = split_progress(Path(path))
    args.results.mkdir(parents=True, exist_ok=True)
    pd.concat([u.assign(run=label) for label, (u, _) in runs.items()]).to_csv(args.results / "updates.csv", index=False)
    pd.concat([e.assign(run=label) for label, (_, e) in runs.items()]).to_csv(args.results / "evaluations.csv", index=False)
    summary = pd.DataFrame([summarize(label, u, e) for label, (u, e) in runs.items()])
    summary.to_csv(args.results / "summary.csv", index=False)
    plot(runs, args.results / "curves.png")
    print(summary.to_markdown(index=False, floatfmt=".3g"))


if __name__ == "__main__":
    main()
