"""The report's learning curves: every training cell's evaluations and episodes, mean over seeds, shaded ± std.

Figures are drawn on a :class:`matplotlib.figure.Figure` with the Agg canvas, so importing or using
this module never switches the process's matplotlib backend.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd

from sb3_grcpo.common.costs import summarize_episodes
from sb3_grcpo.experiments.arms import ABLATION_ARMS, COMPARE_METHODS, ROBUSTNESS_ARMS
from sb3_grcpo.experiments.files import EVAL_FILE, TRAIN_EPISODES_FILE, read_cell_csv, save_figure
from sb3_grcpo.plots import draw_curve

#: A panel of a figure: (source, column, y label), source "eval" (the periodic deterministic
#: evaluations, ``eval.csv``) or "train" (the training episodes, ``train_episodes.csv``).
Panel = tuple[str, str, str]
#: Fig. 2's counterpart: reward.
REWARD_PANELS: list[Panel] = [
    ("eval", "mean_reward", "reward (deterministic eval)"),
    ("train", "reward", "reward (training rollouts)"),
]
_COST_PANELS: list[Panel] = [("eval", "mean_cost", "episode cost (eval)"), ("train", "cost", "episode cost (training)")]
_STEP_SHARE_PANELS: list[Panel] = [
    ("eval", "step_violation_rate", "step violation share (eval)"),
    ("train", "step_violation_rate", "step violation share (training)"),
]
#: Fig. 3's counterpart: cost, with episode length and per-step violation share.
COST_PANELS: list[Panel] = [
    *_COST_PANELS,
    ("eval", "mean_length", "episode length (eval)"),
    ("train", "length", "episode length (training)"),
    *_STEP_SHARE_PANELS,
]
#: Fig. 4's counterpart: the ablations.
ABLATION_PANELS: list[Panel] = [
    ("eval", "mean_reward", "reward (eval)"),
    ("train", "reward", "reward (training)"),
    *_COST_PANELS,
    *_STEP_SHARE_PANELS,
]


def _episode_statistic(episodes: pd.DataFrame, statistic: str) -> float:
    """One of :func:`~sb3_grcpo.common.costs.summarize_episodes`' statistics of some training episodes
    (``cost`` and ``length`` columns)."""
    return summarize_episodes(episodes["cost"].to_numpy(), episodes["length"].to_numpy())[statistic]


# ------------------------------------------------------------------------------------------ curves
def curves_frames(results: list[dict[str, Any]]) -> tuple[pd.DataFrame, pd.DataFrame]:
    """Long tables of every training cell's evaluation curve and training episodes (plain or compressed files)."""
    evals, trains = [], []
    for r in results:
        if r["kind"] == "zero-shot":
            continue
        folder = Path(r["_dir"])
        keys = {"env": r["env"], "method": r["method"], "seed": r["seed"], "kind": r["kind"]}
        for name, target in ((EVAL_FILE, evals), (TRAIN_EPISODES_FILE, trains)):
            frame = read_cell_csv(folder, name)
            if not frame.empty:
                target.append(frame.assign(**keys))
    empty = pd.DataFrame()
    return (pd.concat(evals, ignore_index=True) if evals else empty, pd.concat(trains, ignore_index=True) if trains else empty)


def same_runs(frame: pd.DataFrame, runs: set[tuple[str, str, int]]) -> pd.DataFrame:
    """The rows of a curve table that belong to the given (env, method, seed) runs."""
    if frame.empty:
        return frame
    keep = np.array([key in runs for key in zip(frame["env"], frame["method"], frame["seed"], strict=True)], dtype=bool)
    return frame[keep]


def eval_curve(evals: pd.DataFrame, column: str) -> pd.DataFrame:
    """Mean/std over seeds of an evaluation column per (env, method, timesteps)."""
    grouped = evals.groupby(["env", "method", "timesteps"])[column]
    return pd.DataFrame({"mean": grouped.mean(), "std": grouped.std(ddof=0)}).reset_index()


def train_curve(trains: pd.DataFrame, column: str, bin_width: int) -> pd.DataFrame:
    """Training episodes binned by the step they ended at (``bin_width`` steps), averaged per seed,
    then mean/std over seeds. ``column="step_violation_rate"``: that statistic of each bin's episodes (sum of
    costs / sum of lengths, :func:`~sb3_grcpo.common.costs.summarize_episodes`)."""
    upper = (np.ceil(trains["timesteps"] / bin_width) * bin_width).astype(int)
    last = trains.groupby(["env", "method", "seed"])["timesteps"].transform("max")
    # a bin is labelled by its end step; the few episodes after the last full bin join that bin
    cap = np.maximum(np.floor(last / bin_width) * bin_width, bin_width).astype(int)
    frame = trains.assign(bin=np.minimum(upper, cap))
    grouped = frame.groupby(["env", "method", "seed", "bin"])
    if column == "step_violation_rate":
        per_seed = grouped[["cost", "length"]].apply(lambda bin_: _episode_statistic(bin_, column)).rename("value")
    else:
        per_seed = grouped[column].mean().rename("value")
    per_seed = per_seed.reset_index()
    out = per_seed.groupby(["env", "method", "bin"])["value"]
    return pd.DataFrame({"mean": out.mean(), "std": out.std(ddof=0)}).reset_index().rename(columns={"bin": "timesteps"})


# ------------------------------------------------------------------------------------------ plots
def plot_grid(
    path: Path,
    envs: list[str],
    methods: list[str],
    panels: list[Panel],
    evals: pd.DataFrame,
    trains: pd.DataFrame,
    bin_width: int,
    title: str,
    limits: dict[str, tuple[float, ...]] | None = None,
) -> None:
    """Write a PNG: rows = ``panels``, columns = ``envs``, one line per method (mean over seeds, shaded ± std).

    :param limits: panel column -> the limits drawn in its panels as dashed horizontal lines (a cost limit);
        None: none
    """
    import matplotlib
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    fig = Figure(figsize=(4.6 * len(envs), 2.6 * len(panels)))
    FigureCanvasAgg(fig)
    axes = fig.subplots(len(panels), len(envs), squeeze=False, sharex="col")
    colors = matplotlib.rcParams["axes.prop_cycle"].by_key()["color"]
    for row, (source, column, ylabel) in enumerate(panels):
        data = eval_curve(evals, column) if source == "eval" else train_curve(trains, column, bin_width)
        for col, env in enumerate(envs):
            ax = axes[row][col]
            for i, method in enumerate(methods):
                curve = data[(data["env"] == env) & (data["method"] == method)].sort_values("timesteps")
                if curve.empty:
                    continue
                x, mean, std = curve["timesteps"].to_numpy(), curve["mean"].to_numpy(), curve["std"].to_numpy()
                draw_curve(ax, x, mean, label=method, std=std, color=colors[i % len(colors)])
            for value in (limits or {}).get(column, ()):
                ax.axhline(value, color="black", ls="--", lw=0.9, label=f"limit {value:g}")
            if row == 0:
                ax.set_title(env, fontsize=10)
            if col == 0:
                ax.set_ylabel(ylabel, fontsize=8)
            if row == len(panels) - 1:
                ax.set_xlabel("environment steps", fontsize=8)
            ax.tick_params(labelsize=7)
            ax.grid(alpha=0.3)
    handles: list[Any] = []
    labels: list[str] = []
    for ax_row in axes:
        for ax in ax_row:
            h, lab = ax.get_legend_handles_labels()
            if len(h) > len(handles):
                handles, labels = h, lab
    fig.suptitle(title, fontsize=10)
    fig.tight_layout()
    if handles:
        axes[0][0].legend(handles, labels, fontsize=7, loc="best")
    save_figure(fig, path, dpi=110, bbox_inches="tight")


def write_figures(
    out: Path,
    cells: pd.DataFrame,
    evals: pd.DataFrame,
    trains: pd.DataFrame,
    ablation_runs: set[tuple[str, str, int]],
    bin_width: int,
    robustness_runs: set[tuple[str, str, int]] | None = None,
) -> list[str]:
    """Write Fig. 2, 3 (the comparison's envs) and 4 (the ablation's runs) counterparts as PNGs in ``out``, and the
    robustness study's curves when it ran.

    :param ablation_runs: the (env, method, seed) runs of the ablation table
    :param robustness_runs: the (env, method, seed) runs of the robustness table
    :return: the file names written
    """
    train_cells = cells[cells["kind"] == "train"]
    if evals.empty or train_cells.empty:
        return []
    evals = evals[evals["kind"] == "train"]
    trains = trains[trains["kind"] == "train"] if not trains.empty else trains
    names: list[str] = []
    compare_envs = sorted(train_cells.loc[train_cells["method"].isin(COMPARE_METHODS), "env"].unique())
    if compare_envs:
        present = set(train_cells["method"])
        methods = [m for m in COMPARE_METHODS if m in present]
        title = "Fig. 2 counterpart: reward"
        plot_grid(out / "fig2_reward.png", compare_envs, methods, REWARD_PANELS, evals, trains, bin_width, title)
        plot_grid(
            out / "fig3_cost.png",
            compare_envs,
            methods,
            COST_PANELS,
            evals,
            trains,
            bin_width,
            "Fig. 3 counterpart: cost, with episode length and per-step violation share",
        )
        names += ["fig2_reward.png", "fig3_cost.png"]
    studies = (
        ("fig4_ablation.png", ablation_runs, list(ABLATION_ARMS), "Fig. 4 counterpart: ablations"),
        ("robustness_curves.png", robustness_runs, list(ROBUSTNESS_ARMS), "Robustness: PCPO beside the unconstrained TRPO"),
    )
    for name, runs, arms, title in studies:
        if runs:
            envs = sorted({env for env, _, _ in runs})
            panels = ABLATION_PANELS
            plot_grid(out / name, envs, arms, panels, same_runs(evals, runs), same_runs(trains, runs), bin_width, title)
            names.append(name)
    return names
