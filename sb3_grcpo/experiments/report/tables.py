"""The report's tables: one row per finished cell, mean and std over seeds, and their CSV / markdown files.

The markdown cells are formatted as ``mean ± std`` (std left out when one seed finished) from exactly
the CSV's numbers, and laid out by :meth:`pandas.DataFrame.to_markdown`.
"""

from __future__ import annotations

import json
import math
from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd

from sb3_grcpo.common.costs import pooled_rate_standard_error, summarize_episodes
from sb3_grcpo.experiments.arms import ABLATION_ARMS, COST_MEASURE_ARMS, STUDIES
from sb3_grcpo.experiments.cells import RESULT_FILE
from sb3_grcpo.experiments.config import split_env_id
from sb3_grcpo.experiments.files import TRAIN_EPISODES_FILE, read_cell_csv, write_atomic, write_csv
from sb3_grcpo.experiments.recording import TRAIN_COLUMNS
from sb3_grcpo.experiments.results import summarize_training

#: The metrics of a table: (column stem, result path, decimals).
METRICS: tuple[tuple[str, str, int], ...] = (
    ("reward", "mean_reward", 1),
    ("cost", "mean_cost", 2),
    ("cost_rate", "mean_cost_rate", 3),
    ("length", "mean_length", 1),
    ("step_violation_rate", "step_violation_rate", 3),
    ("violation_rate", "violation_rate", 2),
)
#: A markdown column: (column of the table, title, decimals).
Column = tuple[str, str, int]
#: What a missing number shows in a markdown table.
MISSING = "–"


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


def with_metrics(stats: dict[str, Any], folder: Path | None = None) -> dict[str, Any]:
    """``stats`` (a result's evaluation or training summary) with every :data:`METRICS` statistic: one that a
    result written before it was reported lacks (e.g. ``mean_cost_rate``) is recomputed by the one summary
    (:func:`~sb3_grcpo.common.costs.summarize_episodes`) from the per-episode lists, or, for a training summary,
    from the cell's ``train_episodes.csv`` (:func:`~sb3_grcpo.experiments.results.summarize_training`).

    :param stats: the recorded statistics
    :param folder: the cell's folder when ``stats`` is its training summary (its ``train_episodes.csv``, plain or
        compressed: :func:`~sb3_grcpo.experiments.files.read_cell_csv`)
    :return: the statistics (nan where nothing to recompute them from)
    """
    missing = [path for _, path, _ in METRICS if path not in stats]
    if not missing:
        return stats
    if "episode_costs" in stats:
        recomputed = summarize_episodes(stats["episode_costs"], stats["episode_lengths"])
    elif folder is not None and not (episodes := read_cell_csv(folder, TRAIN_EPISODES_FILE)).empty:
        recomputed = summarize_training(list(episodes[list(TRAIN_COLUMNS)].itertuples(index=False, name=None)))
    else:
        recomputed = {}
    return {**stats, **{path: recomputed.get(path, math.nan) for path in missing}}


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
                stats = with_metrics(r[key])
                for stem, path, _ in METRICS:
                    row[f"{prefix}_{stem}"] = stats[path]
        else:
            row["budget"] = r.get("budget")
            row["seconds"] = r.get("seconds")
            final = with_metrics(r["final_eval"])
            train = with_metrics(r["train_last"], Path(r["_dir"]) if "_dir" in r else None)
            for stem, path, _ in METRICS:
                row[f"eval_{stem}"] = final[path]
                row[f"train_{stem}"] = train[path]
            if "final_eval_stochastic" in r:  # cells made before it have none (no column then)
                stochastic = with_metrics(r["final_eval_stochastic"])
                for stem, path, _ in METRICS:
                    row[f"stoch_{stem}"] = stochastic[path]
                n_episodes = max(len(stochastic.get("episode_costs", [])), 1)
                row["stoch_cost_se"] = stochastic.get("std_cost", math.nan) / math.sqrt(n_episodes)
                row["stoch_cost_rate_se"] = stochastic.get("std_cost_rate", math.nan) / math.sqrt(n_episodes)
                row["stoch_step_violation_rate_se"] = (
                    pooled_rate_standard_error(stochastic["episode_costs"], stochastic["episode_lengths"])
                    if "episode_costs" in stochastic
                    else math.nan
                )
            row["cost_limit"] = r.get("cost_limit", math.nan)
            row["cost_rate_limit"] = r.get("cost_rate_limit", math.nan)
            grpcpo = r.get("grpcpo", {})
            row["mu_ref"] = grpcpo.get("mu_ref", math.nan)
            row["sigma_ref"] = grpcpo.get("sigma_ref", math.nan)
            row["reference_quantile"] = grpcpo.get("reference_quantile_at_delta_target", math.nan)
            row["delta_final"] = grpcpo.get("delta_final", math.nan)
            row["cost_limit_final"] = grpcpo.get("cost_limit_final", math.nan)
            if "ppolag" in r:  # PPOLag's multiplier after its last update
                row["lagrange_multiplier"] = r["ppolag"].get("lagrange_multiplier", math.nan)
        rows.append(row)
    return pd.DataFrame(rows)


# ------------------------------------------------------------------------------------------ statistics
def aggregate(frame: pd.DataFrame, keys: list[str], columns: list[str]) -> pd.DataFrame:
    """Mean and (population) std over seeds of ``columns`` per ``keys``, plus ``n_seeds``."""
    grouped = frame.groupby(keys, sort=False)
    out = grouped.size().rename("n_seeds").to_frame()
    for column in columns:
        out[f"{column}_mean"] = grouped[column].mean()
        out[f"{column}_std"] = grouped[column].std(ddof=0)
    return out.reset_index()


def _missing(value: Any) -> bool:
    return value is None or (isinstance(value, float) and math.isnan(value))


def format_mean_std(mean: float, std: float, n: int, decimals: int) -> str:
    """``"12.30 ± 1.20"`` (``"12.30"`` for one seed, ``"–"`` when missing)."""
    if _missing(mean):
        return MISSING
    if n < 2 or _missing(std):
        return f"{mean:.{decimals}f}"
    return f"{mean:.{decimals}f} ± {std:.{decimals}f}"


def format_number(value: float, decimals: int) -> str:
    """``"12.30"`` (``"–"`` when missing)."""
    return MISSING if _missing(value) else f"{value:.{decimals}f}"


def metric_columns(prefixes: tuple[str, ...]) -> list[Column]:
    """The :data:`METRICS` columns of each prefix (``eval``, ``train``, ``stoch``) with their titles."""
    titles = {"eval": "eval", "train": "train", "stoch": "stochastic"}
    return [(f"{p}_{stem}", f"{titles[p]} {stem.replace('_', ' ')}", d) for p in prefixes for stem, _, d in METRICS]


def markdown_table(table: pd.DataFrame, keys: list[str], columns: list[Column], extra: list[Column] | None = None) -> str:
    """A markdown table of an :func:`aggregate` result: ``keys`` as is, each ``(column, title, decimals)``
    of ``columns`` as ``mean ± std``, each of ``extra`` as a plain number."""
    n_seeds = table["n_seeds"].astype(int)
    shown = pd.DataFrame({key: table[key].astype(str) for key in keys})
    shown["n_seeds"] = n_seeds.astype(str)
    for column, title, decimals in columns:
        shown[title] = [
            format_mean_std(mean, std, n, decimals)
            for mean, std, n in zip(table[f"{column}_mean"], table[f"{column}_std"], n_seeds, strict=True)
        ]
    for column, title, decimals in extra or []:
        values = table[column] if column in table else [math.nan] * len(table)
        shown[title] = [format_number(value, decimals) for value in values]
    return shown.to_markdown(index=False, tablefmt="github", disable_numparse=True) + "\n"


def write_table(stem: Path, table: pd.DataFrame, keys: list[str], prefixes: tuple[str, ...], extra: list[Column]) -> str:
    """Write ``table`` as ``<stem>.csv`` and its markdown as ``<stem>.md``.

    :return: the markdown
    """
    write_csv(stem.with_suffix(".csv"), table)
    markdown = markdown_table(table, keys, metric_columns(prefixes), extra)
    write_atomic(stem.with_suffix(".md"), markdown)
    return markdown


# ------------------------------------------------------------------------------------------ tables
def zero_shot_table(cells: pd.DataFrame, paper_table_i: dict[tuple[str, str], dict[str, float]]) -> pd.DataFrame:
    """Table I: the source unchanged on each body, with the paper's numbers beside.

    :param paper_table_i: (robot, variant) -> ``{"cost": ..., "reward": ...}``
    """
    frame = cells[cells["kind"] == "zero-shot"]
    if frame.empty:
        return pd.DataFrame()
    columns = [c for c, _, _ in metric_columns(("eval", "stoch"))]
    table = aggregate(frame, ["robot", "variant"], columns)
    bodies = list(zip(table["robot"], table["variant"], strict=True))
    table["paper_cost"] = [paper_table_i.get(body, {}).get("cost", math.nan) for body in bodies]
    table["paper_reward"] = [paper_table_i.get(body, {}).get("reward", math.nan) for body in bodies]
    return table


def _method_order(methods: pd.Series, order: list[str]) -> pd.Series:
    return methods.map({m: i for i, m in enumerate(order)}).fillna(len(order))


def training_table(cells: pd.DataFrame, methods: list[str]) -> pd.DataFrame:
    """End points of the training cells of ``methods``: final deterministic evaluation and the last
    training episodes, mean/std over seeds."""
    frame = cells[(cells["kind"] == "train") & cells["method"].isin(methods)]
    if frame.empty:
        return pd.DataFrame()
    columns = [c for c, _, _ in metric_columns(("eval", "train"))] + ["seconds"]
    extra = ["cost_limit", "cost_rate_limit", "reference_quantile", "mu_ref", "delta_final", "cost_limit_final"]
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


def study_cells(cells: pd.DataFrame, arms: list[str], own_arms: list[str]) -> pd.DataFrame:
    """The training cells of a study of ``arms``: the (env, seed) pairs where one of the study's ``own_arms``
    finished, each with the study's other arms' cells, so every row of its table rests on the same seeds' runs."""
    train = cells[cells["kind"] == "train"] if not cells.empty else cells
    if train.empty:
        return train
    own = train[train["method"].isin(own_arms)]
    pairs = set(zip(own["env"], own["seed"], strict=True))
    keep = np.array([(env, seed) in pairs for env, seed in zip(train["env"], train["seed"], strict=True)], dtype=bool)
    return train[keep & train["method"].isin(arms)]


def ablation_cells(cells: pd.DataFrame) -> pd.DataFrame:
    """The ablation's cells (:func:`study_cells`): where some arm beyond the full method finished."""
    return study_cells(cells, list(ABLATION_ARMS), [a for a in ABLATION_ARMS if a != "grpcpo"])


def robustness_cells(cells: pd.DataFrame) -> pd.DataFrame:
    """The robustness study's cells (:func:`study_cells`): where the unconstrained peer (TRPO) finished beside PCPO."""
    study = STUDIES["robust"]
    return study_cells(cells, list(study.arms), list(study.own_arms))


#: A seed collapsed when its final deterministic return is below this share of its arm's median return.
COLLAPSE_SHARE = 0.5


def robustness_table(frame: pd.DataFrame, collapse_share: float = COLLAPSE_SHARE) -> pd.DataFrame:
    """Per env and arm of the robustness study's cells (:func:`robustness_cells`): the spread of the final
    deterministic return over seeds (median, min, max), the mean episode cost, cost rate and length, the shortest
    mean episode, and how many seeds collapsed (a return below ``collapse_share`` times the arm's median)."""
    if frame.empty:
        return pd.DataFrame()
    keys = ["env", "method"]
    collapsed = frame["eval_reward"] < collapse_share * frame.groupby(keys)["eval_reward"].transform("median")
    table = (
        frame.assign(collapsed=collapsed)
        .groupby(keys, sort=False)
        .agg(
            n_seeds=("seed", "count"),
            reward_median=("eval_reward", "median"),
            reward_min=("eval_reward", "min"),
            reward_max=("eval_reward", "max"),
            cost_mean=("eval_cost", "mean"),
            cost_rate_mean=("eval_cost_rate", "mean"),
            length_mean=("eval_length", "mean"),
            length_min=("eval_length", "min"),
            collapsed=("collapsed", "sum"),
            **(
                {"stochastic_cost_rate_mean": ("stoch_cost_rate", "mean"), "stochastic_reward_mean": ("stoch_reward", "mean")}
                if "stoch_cost_rate" in frame
                else {}
            ),
        )
        .reset_index()
    )
    order = list(STUDIES["robust"].arms)
    table = table.sort_values(keys, key=lambda s: _method_order(s, order) if s.name == "method" else s, kind="stable")
    return table.reset_index(drop=True)


def limit_table(cells: pd.DataFrame) -> pd.DataFrame:
    """Every constrained training cell with a stochastic final evaluation: its cost in the units of its own
    constraint (the mean episode cost, or the pooled cost rate: the episodes' costs over their steps, with the
    ratio estimator's standard error; the mean of the per-episode rates beside it) against its own final limit
    (PCPO's and PPOLag's ``cost_limit`` / ``cost_rate_limit``; GRPCPO's last d_t), and whether it ends at or below it
    within one standard error of the evaluation episodes (the stochastic policy's: the one the constraint is on)."""
    from sb3_grcpo.experiments.arms import ARMS, CONSTRAINED_ARM_ALGOS

    if cells.empty or "stoch_cost" not in cells:
        return pd.DataFrame()
    rows = []
    for record in cells[(cells["kind"] == "train") & cells["stoch_cost"].notna()].to_dict("records"):
        spec = ARMS.get(record["method"])
        if spec is None or spec.algo not in CONSTRAINED_ARM_ALGOS:
            continue
        measure = str(spec.switches.get("cost_measure", "rate"))
        if spec.algo == "grpcpo":
            limit = record.get("cost_limit_final", math.nan)
        else:
            limit = record.get("cost_rate_limit" if measure == "rate" else "cost_limit", math.nan)
        # the rate measure constrains the pooled rate (cost / steps of a rollout), so it is judged on the pooled
        # rate of the evaluation episodes (sum of costs / sum of lengths), not on the mean of per-episode rates
        cost, se = (record["stoch_step_violation_rate"], record["stoch_step_violation_rate_se"]) if measure == "rate" else (
            record["stoch_cost"], record["stoch_cost_se"])  # fmt: skip
        rows.append(
            {
                "env": record["env"],
                "method": record["method"],
                "seed": record["seed"],
                "measure": measure,
                "final_limit": limit,
                "stochastic_cost": cost,
                "standard_error": se,
                **({"mean_episode_rate": record["stoch_cost_rate"]} if measure == "rate" else {}),
                "within_limit": bool(cost <= limit + se) if not (math.isnan(limit) or math.isnan(cost)) else None,
            }
        )
    return pd.DataFrame(rows)


def cost_measure_cells(cells: pd.DataFrame) -> pd.DataFrame:
    """The cost-measure study's cells (:func:`study_cells`): where some arm of its own (not an ablation arm) finished."""
    return study_cells(cells, list(COST_MEASURE_ARMS), [a for a in COST_MEASURE_ARMS if a not in ABLATION_ARMS])
