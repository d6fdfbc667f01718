"""``python -m zoo_plugin.plot_cost``: training reward *and* episode cost from the zoo's monitor files.

``python -m rl_zoo3.plots.plot_train`` plots one of reward/length/success (its ``-y`` choices are
fixed), so this is its counterpart with the same arguments, drawing the rolling mean of
``r`` (episode reward) and ``episode_cost`` (the tilt cost, a monitor column for this package's env
ids via ``monitor_kwargs`` in ``hyperparams/*.yml``) side by side, one line per run folder::

    python -m zoo_plugin.plot_cost -a grpcpo -e HopperShortLeg-v4 -f logs -o hopper_short.png

Evaluation costs are in each run's ``evaluations.npz`` under ``costs``:
``python -m rl_zoo3.plots.all_plots -a grpcpo -e HopperShortLeg-v4 -f logs -k costs``.
"""

from __future__ import annotations

import argparse
import os

import numpy as np
import pandas as pd

from sb3_grcpo.plots import draw_curve

COST_COLUMN = "episode_cost"


def run_folders(log_path: str, envs: list[str]) -> list[str]:
    """Run folders of ``envs`` under ``log_path`` (``logs/<algo>``), oldest first, as plot_train orders them."""
    if not os.path.isdir(log_path):
        return []
    entries = sorted(os.scandir(log_path), key=lambda entry: entry.stat().st_mtime)
    return [entry.path for env in envs for entry in entries if env in entry.name and entry.is_dir()]


def rolling_curves(data_frame: pd.DataFrame, x_axis: str, window: int) -> dict[str, tuple[np.ndarray, np.ndarray]]:
    """Rolling means of reward and episode cost against ``x_axis`` (SB3's results_plotter conventions);
    the window shrinks to the number of episodes for short runs."""
    from stable_baselines3.common.results_plotter import ts2xy, window_func

    x, _ = ts2xy(data_frame, x_axis)
    window = max(1, min(window, len(x)))
    curves = {}
    for column in ("r", COST_COLUMN):
        y = data_frame[column].to_numpy(dtype=float)
        curves[column] = window_func(x, y, window, np.mean) if window > 1 else (x, y)
    return curves


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser("Plot training reward and episode cost from the zoo's monitor files")
    parser.add_argument("-a", "--algo", help="Algorithm (the logs/<algo> folder)", type=str, required=True)
    parser.add_argument("-e", "--env", help="Environment(s) to include", nargs="+", type=str, required=True)
    parser.add_argument("-f", "--exp-folder", help="Log folder", type=str, default="logs")
    parser.add_argument("--figsize", help="Figure size, width, height in inches.", nargs=2, type=float, default=[12, 4.8])
    parser.add_argument("--fontsize", help="Font size", type=int, default=14)
    parser.add_argument("-max", "--max-timesteps", help="Max number of timesteps to display", type=int)
    parser.add_argument("-x", "--x-axis", help="X-axis", choices=["steps", "episodes", "time"], type=str, default="steps")
    parser.add_argument("-w", "--episode-window", help="Rolling window size", type=int, default=100)
    parser.add_argument("-o", "--output", help="Save the figure to this file (png, pdf, ...)", type=str, default=None)
    parser.add_argument("--no-display", action="store_true", default=False, help="Do not show the figure")
    args = parser.parse_args(argv)

    import matplotlib

    if args.output is not None or args.no_display:
        matplotlib.use("Agg")
    from matplotlib import pyplot as plt
    from stable_baselines3.common.monitor import LoadMonitorResultsError, load_results
    from stable_baselines3.common.results_plotter import X_EPISODES, X_TIMESTEPS, X_WALLTIME

    x_axis = {"steps": X_TIMESTEPS, "episodes": X_EPISODES, "time": X_WALLTIME}[args.x_axis]
    x_label = {"steps": "Timesteps", "episodes": "Episodes", "time": "Walltime (in hours)"}[args.x_axis]
    log_path = os.path.join(args.exp_folder, args.algo)
    folders = run_folders(log_path, args.env)
    if not folders:
        raise SystemExit(f"error: no run folder of {args.env} in {log_path}: train one with python -m rl_zoo3.train.")

    figure, (reward_axis, cost_axis) = plt.subplots(1, 2, figsize=args.figsize)
    for axis, title in ((reward_axis, "Training Episodic Reward"), (cost_axis, "Training Episode Cost")):
        axis.set_title(title, fontsize=args.fontsize)
        axis.set_xlabel(x_label, fontsize=args.fontsize)
    plotted = 0
    print(f"{'run':40s} {'episodes':>8s} {'reward':>10s} {'cost':>8s}   (means over the last {args.episode_window} episodes)")
    for folder in folders:
        try:
            data_frame = load_results(folder)
        except LoadMonitorResultsError:
            continue
        if COST_COLUMN not in data_frame.columns:
            print(
                f"{folder}: its monitor files have no {COST_COLUMN!r} column (trained without "
                "monitor_kwargs: \"dict(info_keywords=('episode_cost',))\"), skipped"
            )
            continue
        if args.max_timesteps is not None:
            data_frame = data_frame[data_frame.l.cumsum() <= args.max_timesteps]
        if len(data_frame) == 0:
            continue
        label = os.path.basename(folder)
        for column, (x, y) in rolling_curves(data_frame, x_axis, args.episode_window).items():
            draw_curve(reward_axis if column == "r" else cost_axis, x, y, label=label, lw=2)
        tail = data_frame.tail(args.episode_window)
        print(f"{label:40s} {len(data_frame):8d} {tail.r.mean():10.1f} {tail[COST_COLUMN].mean():8.1f}")
        plotted += 1
    if plotted == 0:
        raise SystemExit(f"error: none of {folders} has monitor files with an {COST_COLUMN!r} column.")
    reward_axis.legend()
    figure.tight_layout()
    if args.output is not None:
        figure.savefig(args.output)
        print(f"Saved {args.output}")
    if not args.no_display and args.output is None:
        plt.show()


if __name__ == "__main__":
    main()
