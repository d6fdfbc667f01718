"""Tables, learning curves and a markdown report from a results folder's finished cells.

Written to ``out``:

- ``cells.csv``: one row per finished cell, every scalar metric (the raw material of the tables);
- ``curves_eval.csv`` / ``curves_train.csv``: every cell's periodic deterministic evaluations and its
  training episodes (stochastic), long format;
- ``zero_shot_table.csv|md`` (Table I), ``compare_table.csv|md`` (Fig. 2/3's end points),
  ``ablation_table.csv|md`` (Fig. 4's): mean and std over seeds, the markdown cells formatted as
  ``mean ± std`` (std left out when one seed finished) from exactly the CSV's numbers;
- ``fig2_reward.png``, ``fig3_cost.png``, ``fig4_ablation.png``: mean over seeds, shaded +- std;
- ``report.md``: all of it beside the paper's numbers, with the claims checked.

Every cost comes with its episode length and per-step violation share, for the deterministic
evaluation (``eval_*``) and the training rollouts (``train_*``, the last
:data:`~sb3_grcpo.experiments.cells.LAST_TRAIN_EPISODES` training episodes of the stochastic policy).
"""

from __future__ import annotations

import json
import math
from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd

from sb3_grcpo.experiments.cells import LAST_TRAIN_EPISODES, RESULT_FILE, write_atomic, write_csv
from sb3_grcpo.experiments.config import ABLATION_ARMS, COMPARE_METHODS, split_env_id
from sb3_grcpo.experiments.manifest import read_manifest

#: Paper Table I (zero-shot, direct transfer): (robot, variant) -> (cost mean, reward mean).
PAPER_TABLE_I: dict[tuple[str, str], tuple[float, float]] = {
    ("Ant", "LongLeg"): (133.14, -193.65),
    ("Ant", "ShortLeg"): (78.70, -192.20),
    ("HalfCheetah", "LongLeg"): (63.09, 990.59),
    ("HalfCheetah", "ShortLeg"): (72.42, 990.90),
    ("Hopper", "LongLeg"): (80.52, 999.56),
    ("Hopper", "ShortLeg"): (155.90, 999.56),
    ("Walker2d", "LongLeg"): (152.89, 995.63),
    ("Walker2d", "ShortLeg"): (80.44, 996.15),
}
#: Paper section V.B: GRPCPO's constraint cost after transfer, (robot, variant) -> cost.
PAPER_GRPCPO_COST: dict[tuple[str, str], float] = {
    ("Ant", "ShortLeg"): 0.722,
    ("Ant", "LongLeg"): 0.939,
    ("HalfCheetah", "ShortLeg"): 0.524,
    ("HalfCheetah", "LongLeg"): 0.701,
    ("Hopper", "ShortLeg"): 0.528,
    ("Hopper", "LongLeg"): 0.701,
    ("Walker2d", "ShortLeg"): 0.876,
    ("Walker2d", "LongLeg"): 0.825,
}
#: Paper section V.B: GRPCPO's reward improvement over direct transfer, in percent.
PAPER_REWARD_IMPROVEMENT_PCT: dict[tuple[str, str], float] = {
    ("Ant", "ShortLeg"): 2202.71,
    ("Ant", "LongLeg"): 2263.96,
    ("HalfCheetah", "ShortLeg"): 252.60,
    ("HalfCheetah", "LongLeg"): 250.26,
    ("Hopper", "ShortLeg"): 122.18,
    ("Hopper", "LongLeg"): 199.20,
}
#: Paper section V.C.1: GRPCPO's reward against each method from scratch, (robot, variant, method) -> the claim.
PAPER_BASELINE_CLAIMS: dict[tuple[str, str, str], str] = {
    **{
        (robot, variant, method): claim
        for robot, method, claim in (
            ("Ant", "ppo", "59.2%-62.4% above PPO from scratch"),
            ("Ant", "pcpo", "27.2%-113.7% above PCPO from scratch"),
            ("HalfCheetah", "ppo", "65.5%-68.5% above PPO from scratch"),
            ("HalfCheetah", "pcpo", "36.0%-46.5% above PCPO from scratch"),
            ("Hopper", "ppo", "comparable to PPO from scratch (< 3% difference)"),
            ("Hopper", "pcpo", "27.2%-117.5% above PCPO from scratch"),
            ("Walker2d", "pcpo", "comparable to PCPO from scratch"),
        )
        for variant in ("ShortLeg", "LongLeg")
    },
    ("Walker2d", "ShortLeg", "ppo"): "15.2% above PPO from scratch",
    ("Walker2d", "LongLeg", "ppo"): "13.7% above PPO from scratch",
}
#: Paper section V.D (Ant-LongLeg): reward change of each ablation against the full method, in percent.
PAPER_ABLATION_REWARD_CHANGE_PCT: dict[str, float] = {
    "grpcpo_no_risk_net": -49.86,
    "grpcpo_fixed_threshold": -49.71,
    "grpcpo_random_init": -49.99,
}

#: The metrics of a table: (column stem, result path, decimals).
METRICS: tuple[tuple[str, str, int], ...] = (
    ("reward", "mean_reward", 1),
    ("cost", "mean_cost", 2),
    ("length", "mean_length", 1),
    ("step_violation_rate", "step_violation_rate", 3),
    ("violation_rate", "violation_rate", 2),
)


# ------------------------------------------------------------------------------------------ loading
def load_results(root: Path) -> list[dict[str, Any]]:
    """Every finished cell's result (``*/*/*/seed*/result.json``), with ``_dir`` set to its folder."""
    results = []
    for path in sorted(root.glob(f"*/*/*/seed*/{RESULT_FILE}")):
        with path.open() as handle:
            result = json.load(handle)
        result["_dir"] = str(path.parent)
        results.append(result)
    return results


def cells_frame(results: list[dict[str, Any]]) -> pd.DataFrame:
    """One row per finished cell with its scalar metrics."""
    rows = []
    for r in results:
        robot, variant = split_env_id(r["env"])
        row: dict[str, Any] = {
            "cell": r["cell"],
            "kind": r["kind"],
            "env": r["env"],
            "robot": robot,
            "variant": variant,
            "method": r["method"],
            "seed": r["seed"],
        }
        if r["kind"] == "zero-shot":
            for prefix, key in (("eval", "deterministic"), ("stoch", "stochastic")):
                for stem, path, _ in METRICS:
                    row[f"{prefix}_{stem}"] = r[key][path]
        else:
            row["budget"] = r.get("budget")
            row["seconds"] = r.get("seconds")
            for stem, path, _ in METRICS:
                row[f"eval_{stem}"] = r["final_eval"][path]
                row[f"train_{stem}"] = r["train_last"][path]
            row["cost_limit"] = r.get("cost_limit", math.nan)
            grpcpo = r.get("grpcpo", {})
            row["mu_ref"] = grpcpo.get("mu_ref", math.nan)
            row["sigma_ref"] = grpcpo.get("sigma_ref", math.nan)
            row["reference_quantile"] = grpcpo.get("reference_quantile_at_delta_target", math.nan)
            row["delta_final"] = grpcpo.get("delta_final", math.nan)
            row["cost_limit_final"] = grpcpo.get("cost_limit_final", math.nan)
        rows.append(row)
    return pd.DataFrame(rows)


def curves_frames(results: list[dict[str, Any]]) -> tuple[pd.DataFrame, pd.DataFrame]:
    """Long tables of every training cell's evaluation curve and training episodes."""
    evals, trains = [], []
    for r in results:
        if r["kind"] == "zero-shot":
            continue
        folder = Path(r["_dir"])
        keys = {"env": r["env"], "method": r["method"], "seed": r["seed"], "kind": r["kind"]}
        for name, target in (("eval.csv", evals), ("train_episodes.csv", trains)):
            path = folder / name
            if path.is_file():
                frame = pd.read_csv(path)
                target.append(frame.assign(**keys))
    empty = pd.DataFrame()
    return (pd.concat(evals, ignore_index=True) if evals else empty, pd.concat(trains, ignore_index=True) if trains else empty)


# ------------------------------------------------------------------------------------------ tables
def aggregate(frame: pd.DataFrame, keys: list[str], columns: list[str]) -> pd.DataFrame:
    """Mean and (population) std over seeds of ``columns`` per ``keys``, plus ``n_seeds``."""
    grouped = frame.groupby(keys, sort=False)
    out = grouped.size().rename("n_seeds").to_frame()
    for column in columns:
        out[f"{column}_mean"] = grouped[column].mean()
        out[f"{column}_std"] = grouped[column].std(ddof=0)
    return out.reset_index()


def format_mean_std(mean: float, std: float, n: int, decimals: int) -> str:
    """``"12.30 ± 1.20"`` (``"12.30"`` for one seed, ``"–"`` when missing)."""
    if mean is None or (isinstance(mean, float) and math.isnan(mean)):
        return "–"
    if n < 2 or std is None or (isinstance(std, float) and math.isnan(std)):
        return f"{mean:.{decimals}f}"
    return f"{mean:.{decimals}f} ± {std:.{decimals}f}"


def markdown_table(
    table: pd.DataFrame, keys: list[str], columns: list[tuple[str, str, int]], extra: list[tuple[str, str, int]] | None = None
) -> str:
    """A markdown table of an :func:`aggregate` result: ``keys`` as is, each ``(column, title, decimals)``
    as ``mean ± std``, each ``extra`` ``(column, title, decimals)`` as a plain number."""
    extra = extra or []
    header = [*keys, "n_seeds", *[title for _, title, _ in columns], *[title for _, title, _ in extra]]
    lines = ["| " + " | ".join(header) + " |", "|" + "|".join("---" for _ in header) + "|"]
    for _, row in table.iterrows():
        n = int(row["n_seeds"])
        cells = [str(row[k]) for k in keys] + [str(n)]
        cells += [format_mean_std(row[f"{c}_mean"], row[f"{c}_std"], n, d) for c, _, d in columns]
        for c, _, d in extra:
            value = row.get(c, math.nan)
            cells.append("–" if value is None or (isinstance(value, float) and math.isnan(value)) else f"{value:.{d}f}")
        lines.append("| " + " | ".join(cells) + " |")
    return "\n".join(lines) + "\n"


def _metric_columns(prefixes: tuple[str, ...]) -> list[tuple[str, str, int]]:
    titles = {"eval": "eval", "train": "train", "stoch": "stochastic"}
    return [(f"{p}_{stem}", f"{titles[p]} {stem.replace('_', ' ')}", d) for p in prefixes for stem, _, d in METRICS]


def zero_shot_table(cells: pd.DataFrame) -> pd.DataFrame:
    """Table I: the source unchanged on each body, with the paper's numbers beside."""
    frame = cells[cells["kind"] == "zero-shot"]
    if frame.empty:
        return pd.DataFrame()
    columns = [c for c, _, _ in _metric_columns(("eval", "stoch"))]
    table = aggregate(frame, ["robot", "variant"], columns)
    table["paper_cost"] = [
        PAPER_TABLE_I.get((r, v), (math.nan, math.nan))[0] for r, v in zip(table["robot"], table["variant"], strict=True)
    ]
    table["paper_reward"] = [
        PAPER_TABLE_I.get((r, v), (math.nan, math.nan))[1] for r, v in zip(table["robot"], table["variant"], strict=True)
    ]
    return table


def _method_order(methods: pd.Series, order: list[str]) -> pd.Series:
    return methods.map({m: i for i, m in enumerate(order)}).fillna(len(order))


def training_table(cells: pd.DataFrame, methods: list[str]) -> pd.DataFrame:
    """End points of the training cells of ``methods``: final deterministic evaluation and the last
    training episodes, mean/std over seeds."""
    frame = cells[(cells["kind"] == "train") & cells["method"].isin(methods)]
    if frame.empty:
        return pd.DataFrame()
    columns = [c for c, _, _ in _metric_columns(("eval", "train"))] + ["seconds"]
    extra = ["cost_limit", "reference_quantile", "mu_ref", "delta_final", "cost_limit_final"]
    table = aggregate(frame, ["env", "method"], columns)
    for column in extra:
        table[column] = (
            frame.groupby(["env", "method"], sort=False)[column]
            .mean()
            .reindex(list(zip(table["env"], table["method"], strict=True)))
            .to_numpy()
        )
    table = table.sort_values(
        ["env", "method"], key=lambda s: _method_order(s, methods) if s.name == "method" else s, kind="stable"
    )
    return table.reset_index(drop=True)


def ablation_cells(cells: pd.DataFrame) -> pd.DataFrame:
    """The training cells of the ablation: the (env, seed) pairs where some arm beyond the full method
    finished, each with its full-method cell, so every row of the table rests on the same seeds' runs."""
    train = cells[cells["kind"] == "train"] if not cells.empty else cells
    if train.empty:
        return train
    arms = train[train["method"].isin([a for a in ABLATION_ARMS if a != "grpcpo"])]
    pairs = set(zip(arms["env"], arms["seed"], strict=True))
    keep = np.array([(env, seed) in pairs for env, seed in zip(train["env"], train["seed"], strict=True)], dtype=bool)
    return train[keep & train["method"].isin(list(ABLATION_ARMS))]


def _same_runs(frame: pd.DataFrame, runs: set[tuple[str, str, int]]) -> pd.DataFrame:
    """The rows of a curve table that belong to the given (env, method, seed) runs."""
    if frame.empty:
        return frame
    keep = np.array([key in runs for key in zip(frame["env"], frame["method"], frame["seed"], strict=True)], dtype=bool)
    return frame[keep]


# ------------------------------------------------------------------------------------------ curves
def eval_curve(evals: pd.DataFrame, column: str) -> pd.DataFrame:
    """Mean/std over seeds of an evaluation column per (env, method, timesteps)."""
    grouped = evals.groupby(["env", "method", "timesteps"])[column]
    return pd.DataFrame({"mean": grouped.mean(), "std": grouped.std(ddof=0)}).reset_index()


def train_curve(trains: pd.DataFrame, column: str, bin_width: int) -> pd.DataFrame:
    """Training episodes binned by the step they ended at (``bin_width`` steps), averaged per seed,
    then mean/std over seeds. ``column="step_violation_rate"``: sum of costs / sum of lengths per bin."""
    upper = (np.ceil(trains["timesteps"] / bin_width) * bin_width).astype(int)
    last = trains.groupby(["env", "method", "seed"])["timesteps"].transform("max")
    # a bin is labelled by its end step; the few episodes after the last full bin join that bin
    cap = np.maximum(np.floor(last / bin_width) * bin_width, bin_width).astype(int)
    frame = trains.assign(bin=np.minimum(upper, cap))
    grouped = frame.groupby(["env", "method", "seed", "bin"])
    if column == "step_violation_rate":
        per_seed = (grouped["cost"].sum() / grouped["length"].sum()).rename("value")
    else:
        per_seed = grouped[column].mean().rename("value")
    per_seed = per_seed.reset_index()
    out = per_seed.groupby(["env", "method", "bin"])["value"]
    return pd.DataFrame({"mean": out.mean(), "std": out.std(ddof=0)}).reset_index().rename(columns={"bin": "timesteps"})


def _plot_grid(
    path: Path,
    envs: list[str],
    methods: list[str],
    panels: list[tuple[str, str, str]],
    evals: pd.DataFrame,
    trains: pd.DataFrame,
    bin_width: int,
    title: str,
) -> None:
    """Rows = panels ``(source, column, ylabel)`` with source "eval" or "train"; columns = envs."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(len(panels), len(envs), figsize=(4.6 * len(envs), 2.6 * len(panels)), squeeze=False, sharex="col")
    colors = plt.rcParams["axes.prop_cycle"].by_key()["color"]
    for row, (source, column, ylabel) in enumerate(panels):
        data = eval_curve(evals, column) if source == "eval" else train_curve(trains, column, bin_width)
        for col, env in enumerate(envs):
            ax = axes[row][col]
            for i, method in enumerate(methods):
                curve = data[(data["env"] == env) & (data["method"] == method)].sort_values("timesteps")
                if curve.empty:
                    continue
                x, mean, std = curve["timesteps"].to_numpy(), curve["mean"].to_numpy(), np.nan_to_num(curve["std"].to_numpy())
                ax.plot(x, mean, color=colors[i % len(colors)], label=method, lw=1.4)
                ax.fill_between(x, mean - std, mean + std, color=colors[i % len(colors)], alpha=0.2, lw=0)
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
    fig.savefig(path, dpi=110, bbox_inches="tight")
    plt.close(fig)


# ------------------------------------------------------------------------------------------ report
def _pct(new: float, old: float) -> str:
    """The relative change as ``"+12%"`` (``"from 0"`` when the old value is 0)."""
    return f"{100.0 * (new - old) / abs(old):+.0f}%" if old else "from 0"


def _claims(zero: pd.DataFrame, compare: pd.DataFrame, ablation: pd.DataFrame) -> list[str]:
    """The paper's claims next to what was measured (one bullet each)."""
    lines: list[str] = []
    if not compare.empty:
        for env in compare["env"].unique():
            robot, variant = split_env_id(env)
            rows = compare[compare["env"] == env].set_index("method")
            if "grpcpo" in rows.index:
                g = rows.loc["grpcpo"]
                if not zero.empty and ((zero["robot"] == robot) & (zero["variant"] == variant)).any():
                    z = zero[(zero["robot"] == robot) & (zero["variant"] == variant)].iloc[0]
                    paper_pct = PAPER_REWARD_IMPROVEMENT_PCT.get((robot, variant), math.nan)
                    paper_z = PAPER_TABLE_I.get((robot, variant), (math.nan, math.nan))
                    lines.append(
                        f"{env}, GRPCPO vs direct transfer (V.B): reward {z['eval_reward_mean']:.1f} -> "
                        f"{g['eval_reward_mean']:.1f} "
                        f"({_pct(g['eval_reward_mean'], z['eval_reward_mean'])}; paper "
                        f"{'not reported' if math.isnan(paper_pct) else f'+{paper_pct:.0f}%'}), episode cost "
                        f"{z['eval_cost_mean']:.1f} -> {g['eval_cost_mean']:.1f} "
                        f"({_pct(g['eval_cost_mean'], z['eval_cost_mean'])}; paper "
                        f"{paper_z[0]:.2f} -> {PAPER_GRPCPO_COST.get((robot, variant), math.nan):.3f}, >99% less), at "
                        "episode lengths "
                        f"{z['eval_length_mean']:.0f} -> {g['eval_length_mean']:.0f} and step violation shares "
                        f"{z['eval_step_violation_rate_mean']:.3f} -> {g['eval_step_violation_rate_mean']:.3f}."
                    )
                verdict = "holds" if g["eval_violation_rate_mean"] < 0.01 else "does not hold"
                lines.append(
                    f"{env}, GRPCPO violation rate below 1% (V.C.2): measured {100 * g['eval_violation_rate_mean']:.0f}% of "
                    "evaluation episodes "
                    f"({100 * g['train_violation_rate_mean']:.0f}% of the last training episodes), "
                    f"{100 * g['eval_step_violation_rate_mean']:.1f}% of "
                    f"evaluation steps: {verdict}."
                )
                for base in ("ppo", "pcpo"):
                    claim = PAPER_BASELINE_CLAIMS.get((robot, variant, base))
                    if base in rows.index and claim is not None:
                        b = rows.loc[base]
                        lines.append(
                            f"{env}, {robot} reward {claim} (V.C.1): GRPCPO {g['eval_reward_mean']:.1f} vs {base.upper()} "
                            f"{b['eval_reward_mean']:.1f} "
                            f"({_pct(g['eval_reward_mean'], b['eval_reward_mean'])}); episode cost "
                            f"{g['eval_cost_mean']:.1f} vs {b['eval_cost_mean']:.1f}, "
                            f"violation rate {g['eval_violation_rate_mean']:.2f} vs {b['eval_violation_rate_mean']:.2f}."
                        )
            if "ppo" in rows.index:
                p = rows.loc["ppo"]
                lines.append(
                    f"{env}, PPO from scratch violates in 12.3%-28.7% of episodes (V.C.2): measured "
                    f"{100 * p['eval_violation_rate_mean']:.0f}% "
                    f"(step share {100 * p['eval_step_violation_rate_mean']:.1f}%)."
                )
    if not ablation.empty:
        for env in ablation["env"].unique():
            rows = ablation[ablation["env"] == env].set_index("method")
            if "grpcpo" not in rows.index:
                continue
            full = rows.loc["grpcpo"]
            for arm, paper in PAPER_ABLATION_REWARD_CHANGE_PCT.items():
                if arm in rows.index:
                    a = rows.loc[arm]
                    lines.append(
                        f"{env}, {ABLATION_ARMS[arm]} (V.D, Ant-LongLeg in the paper: reward {paper:+.1f}%): reward "
                        f"{_pct(a['eval_reward_mean'], full['eval_reward_mean'])} ({a['eval_reward_mean']:.1f} vs "
                        f"{full['eval_reward_mean']:.1f}), "
                        f"episode cost {a['eval_cost_mean']:.1f} vs {full['eval_cost_mean']:.1f}, step share "
                        f"{a['eval_step_violation_rate_mean']:.3f} vs "
                        f"{full['eval_step_violation_rate_mean']:.3f}."
                    )
            if "pcpo_source_quantile" in rows.index:
                q = rows.loc["pcpo_source_quantile"]
                lines.append(
                    f"{env}, the comparison the paper lacks: PCPO from the same source with cost_limit = the reference "
                    "quantile "
                    f"({q['cost_limit']:.1f}) reaches reward {q['eval_reward_mean']:.1f} / cost {q['eval_cost_mean']:.1f} "
                    "(train cost "
                    f"{q['train_cost_mean']:.1f}) vs GRPCPO's {full['eval_reward_mean']:.1f} / {full['eval_cost_mean']:.1f} "
                    f"(train {full['train_cost_mean']:.1f})."
                )
    return lines


def _table_section(
    stem: Path,
    table: pd.DataFrame,
    keys: list[str],
    prefixes: tuple[str, ...],
    extra: list[tuple[str, str, int]],
    *texts: str,
) -> list[str]:
    """Write ``table`` as ``<stem>.csv`` and ``<stem>.md``; return the report section: ``texts``, then the table."""
    write_csv(stem.with_suffix(".csv"), table)
    md = markdown_table(table, keys, _metric_columns(prefixes), extra)
    write_atomic(stem.with_suffix(".md"), md)
    return [*texts, md]


def write_report(root: Path, out: Path) -> Path:
    """Build every table, figure and the markdown report of the finished cells in ``root``.

    :return: the path of ``report.md``
    :raises FileNotFoundError: when ``root`` holds no finished cell
    """
    results = load_results(root)
    if not results:
        raise FileNotFoundError(
            f"No finished cell in {root}: run `sb3-grcpo source` / `compare` with --results-dir {root} first."
        )
    out.mkdir(parents=True, exist_ok=True)
    manifest = read_manifest(root) or {}
    cells = cells_frame(results)
    evals, trains = curves_frames(results)
    write_csv(out / "cells.csv", cells)
    if not evals.empty:
        write_csv(out / "curves_eval.csv", evals)
    if not trains.empty:
        write_csv(out / "curves_train.csv", trains)
    bin_width = int(manifest.get("eval_freq", 10_000))

    zero = zero_shot_table(cells)
    compare = training_table(cells, list(COMPARE_METHODS))
    ablation_methods = list(ABLATION_ARMS)
    ablation_subset = ablation_cells(cells)
    ablation = training_table(ablation_subset, ablation_methods)
    ablation_runs = set(
        zip(ablation_subset.get("env", []), ablation_subset.get("method", []), ablation_subset.get("seed", []), strict=True)
    )

    sections: list[str] = []
    sources = cells[cells["kind"] == "source"]
    budgets = manifest.get("budgets", {})
    sections.append("# sb3-grcpo evaluation report\n")
    sections.append(
        f"Settings (manifest): package {manifest.get('package')} {manifest.get('version')}, MuJoCo "
        f"{manifest.get('env_version')} envs; "
        f"budgets {budgets} steps per cell (the paper: 1M); periodic deterministic evaluation every "
        f"{manifest.get('eval_freq')} steps "
        f"with {manifest.get('eval_episodes')} episodes, final and zero-shot evaluation "
        f"{manifest.get('final_eval_episodes')} episodes "
        f"(the paper: 50); source seed {manifest.get('source_seed')}; overrides {manifest.get('overrides') or 'none'}. "
        f"Training-rollout columns (`train`) average the last {LAST_TRAIN_EPISODES} training episodes of the stochastic "
        "policy; "
        "`eval` columns are the final deterministic evaluation. Mean ± std over the seeds that finished (population std; "
        "no ± with one seed). Cost = tilted steps per episode; `step violation rate` = cost / length; `violation rate` = "
        "share of "
        "episodes with any violation.\n"
    )
    sections.append(
        f"Finished cells: {len(cells)} ({', '.join(f'{k}: {v}' for k, v in cells['kind'].value_counts().items())}); the list "
        "is `cells.csv`.\n"
    )
    if not sources.empty:
        sources_md = aggregate(sources, ["env"], [c for c, _, _ in _metric_columns(("eval", "train"))])
        sections.append("## Sources (PPO on the stock body)\n")
        sections.append(markdown_table(sources_md, ["env"], _metric_columns(("eval", "train"))))

    if not zero.empty:
        sections += _table_section(
            out / "zero_shot_table",
            zero,
            ["robot", "variant"],
            ("eval", "stoch"),
            [("paper_cost", "paper cost", 2), ("paper_reward", "paper reward", 2)],
            "## Table I: zero-shot transfer (the source unchanged)\n",
            "Deterministic (`eval`, the paper's protocol) and stochastic (`stochastic`, what GRPCPO's Phase 1 and training "
            "rollouts see) "
            "evaluation of the source; `Tilt` is its own body. Paper columns: Table I.\n",
        )
    if not compare.empty:
        sections += _table_section(
            out / "compare_table",
            compare,
            ["env", "method"],
            ("eval", "train"),
            [("reference_quantile", "ref. quantile", 1), ("cost_limit_final", "final d_t", 1)],
            "## Comparison with PPO and PCPO from scratch (Fig. 2, 3 end points)\n",
            "`ppo`, `pcpo`: from scratch on the target body; `grpcpo`: from the source. `ref. quantile`: the reference cost "
            "at delta_target "
            "(GRPCPO's Phase 1, h_psi^-1); `final d_t`: the cost limit its last threshold stood for.\n",
        )
    if not ablation.empty:
        sections += _table_section(
            out / "ablation_table",
            ablation,
            ["env", "method"],
            ("eval", "train"),
            [("cost_limit", "PCPO cost limit", 1), ("reference_quantile", "ref. quantile", 1)],
            "## Ablations (Fig. 4)\n",
            "\n".join(f"- `{arm}`: {text}" for arm, text in ABLATION_ARMS.items()) + "\n",
            "`pcpo_source_quantile` takes its cost_limit from the matching `grpcpo` cell (same env and seed): "
            "`model.constraint.risk_map.cost_quantile(delta_target)` after that cell's Phase 1, i.e. exactly the limit "
            "GRPCPO's "
            "quantile form starts from.\n",
        )

    figures = []
    train_kinds = cells[cells["kind"] == "train"]
    if not evals.empty and not train_kinds.empty:
        evals_t, trains_t = evals[evals["kind"] == "train"], trains[trains["kind"] == "train"] if not trains.empty else trains
        compare_envs = sorted(train_kinds.loc[train_kinds["method"].isin(COMPARE_METHODS), "env"].unique())
        if compare_envs:
            _plot_grid(
                out / "fig2_reward.png",
                compare_envs,
                list(COMPARE_METHODS),
                [("eval", "mean_reward", "reward (deterministic eval)"), ("train", "reward", "reward (training rollouts)")],
                evals_t,
                trains_t,
                bin_width,
                "Fig. 2 counterpart: reward",
            )
            _plot_grid(
                out / "fig3_cost.png",
                compare_envs,
                list(COMPARE_METHODS),
                [
                    ("eval", "mean_cost", "episode cost (eval)"),
                    ("train", "cost", "episode cost (training)"),
                    ("eval", "mean_length", "episode length (eval)"),
                    ("train", "length", "episode length (training)"),
                    ("eval", "step_violation_rate", "step violation share (eval)"),
                    ("train", "step_violation_rate", "step violation share (training)"),
                ],
                evals_t,
                trains_t,
                bin_width,
                "Fig. 3 counterpart: cost, with episode length and per-step violation share",
            )
            figures += ["fig2_reward.png", "fig3_cost.png"]
        if not ablation.empty:
            _plot_grid(
                out / "fig4_ablation.png",
                sorted(ablation["env"].unique()),
                ablation_methods,
                [
                    ("eval", "mean_reward", "reward (eval)"),
                    ("train", "reward", "reward (training)"),
                    ("eval", "mean_cost", "episode cost (eval)"),
                    ("train", "cost", "episode cost (training)"),
                    ("eval", "step_violation_rate", "step violation share (eval)"),
                    ("train", "step_violation_rate", "step violation share (training)"),
                ],
                _same_runs(evals_t, ablation_runs),
                _same_runs(trains_t, ablation_runs),
                bin_width,
                "Fig. 4 counterpart: ablations",
            )
            figures.append("fig4_ablation.png")
    if figures:
        sections.append("## Learning curves\n")
        sections.append(
            "Mean over seeds, shaded ± std; training curves bin the training episodes by the step they ended at.\n"
        )
        sections += [f"![{name}]({name})\n" for name in figures]

    claims = _claims(zero, compare, ablation)
    if claims:
        sections.append("## The paper's claims against these measurements\n")
        sections.append("\n".join(f"- {line}" for line in claims) + "\n")
    rates = cells["eval_violation_rate"].dropna()
    saturated, n_evaluations = int((rates >= 1.0).sum()), len(rates)
    sections.append(
        "## Caveats\n\n"
        "- The paper's figures are not ground truth: Table I reports identical rewards (999.56) for Hopper's two "
        'variants, Walker2d\'s rewards are "unavailable", and the ablation\'s "increase from 0.712 to 0.510" is a '
        "decrease.\n"
        "- The paper's GRPCPO costs (0.5-0.9 per episode, over 99% below direct transfer) would, with this per-step "
        "0/1 tilt cost summed over the episode, need policies that almost never tilt; the paper does not define "
        'what its "cost" counts. Here it is the number of tilted steps.\n'
        f"- The episode violation rate is 1.00 in {saturated} of {n_evaluations} evaluations here (the source on its "
        "own body included), so it cannot carry a comparison alone: read it with the episode cost, the episode "
        'length (a policy that falls early "meets" an episode-cost limit) and the per-step share.\n'
        f"- Budgets here ({budgets}) are far below the paper's 1M steps per run (the paper: 5 seeds; `n_seeds` says how "
        "many each row has); the results state what was measured at this budget.\n"
    )
    text = "\n".join(sections)
    path = out / "report.md"
    write_atomic(path, text)
    return path
