"""How often a PCPO or GRPCPO run's constraint was violated and how often its update was projected, from the
SB3 logger's ``progress.csv`` of the run (a training cell keeps it, and so does a study's snapshot,
:func:`~sb3_grcpo.experiments.studies.snapshot_cells`; the evaluation's committed snapshots do not).

Each update writes one row with ``train/b`` (the linearised constraint's offset: the measured cost minus its
limit, or GRPCPO's risk percentile minus delta_t, so ``b > 0`` is a violated constraint), ``train/projection_active``
(whether the step was projected), ``train/recovery`` and ``train/step_fraction`` (0: the line search rejected
the step). Evaluation rows of the same file carry none of them and are skipped.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import pandas as pd

from sb3_grcpo.experiments.files import read_progress, write_atomic, write_csv
from sb3_grcpo.experiments.report.tables import load_results

#: The algorithms whose runs log a constraint.
CONSTRAINED_ALGOS = ("pcpo", "grpcpo")
#: The logged update statistics :func:`update_quarters` compares between a run's first and last quarter.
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


def constraint_activity(progress: pd.DataFrame) -> dict[str, float]:
    """
    The constraint's activity over one run's updates.

    :param progress: the run's ``progress.csv`` as a frame
    :return: ``updates``; ``violated_updates`` and ``violated_share`` (b > 0), ``projected_share``,
        ``violated_unprojected`` (updates whose constraint was violated but whose step was not projected: the
        first-order test said the step keeps or restores it), ``projected_unviolated``; ``recovery_share``,
        ``rejected_share``; ``b_last_quarter`` (the mean b over the last quarter of the updates); the measured cost's
        mean over the first and the last quarter and its standard deviation over the last (one rollout's spread);
        for runs that logged them, ``capped_recovery_share`` and ``a_signal_share_median`` (the cross-fitted update's,
        with its medians over the first and the last quarter); for GRPCPO,
        ``risk_percentile_last_quarter`` and ``risk_threshold_last`` (delta_t after the last update)
    :raises ValueError: when no row has ``train/b`` (not a PCPO or GRPCPO run)
    """
    if "train/b" not in progress or not progress["train/b"].notna().any():
        raise ValueError("No update row has train/b: pass the progress.csv of a PCPO or GRPCPO run.")
    updates = progress.dropna(subset=["train/b"])
    violated = updates["train/b"] > 0
    projected = updates["train/projection_active"] > 0
    last_quarter = updates.tail(max(len(updates) // 4, 1))
    row: dict[str, float] = {
        "updates": len(updates),
        "violated_updates": int(violated.sum()),
        "violated_share": float(violated.mean()),
        "projected_share": float(projected.mean()),
        "violated_unprojected": int((violated & ~projected).sum()),
        "projected_unviolated": int((projected & ~violated).sum()),
        "recovery_share": float((updates["train/recovery"] > 0).mean()),
        "rejected_share": float((updates["train/step_fraction"] == 0).mean()),
        "b_last_quarter": float(last_quarter["train/b"].mean()),
    }
    first_quarter = updates.head(max(len(updates) // 4, 1))
    if "train/measured_cost" in updates:  # where the cost went, against one rollout's spread
        row["measured_cost_first_quarter"] = float(first_quarter["train/measured_cost"].mean())
        row["measured_cost_last_quarter"] = float(last_quarter["train/measured_cost"].mean())
        row["measured_cost_sd_last_quarter"] = float(last_quarter["train/measured_cost"].std())
    if "train/capped_recovery" in updates:  # the cross-fitted update's own figures (runs made since it)
        row["capped_recovery_share"] = float((updates["train/capped_recovery"] > 0).mean())
        row["a_signal_share_median"] = float(updates["train/a_signal_share"].median())
        row["a_signal_share_first_quarter"] = float(first_quarter["train/a_signal_share"].median())
        row["a_signal_share_last_quarter"] = float(last_quarter["train/a_signal_share"].median())
    if "train/risk_percentile" in updates:
        row["risk_percentile_last_quarter"] = float(last_quarter["train/risk_percentile"].mean())
        row["risk_threshold_last"] = float(updates["train/risk_threshold_next"].iloc[-1])
    return row


def activity_table(root: Path) -> pd.DataFrame:
    """One row per finished PCPO or GRPCPO training cell under ``root`` (a results folder) that kept its
    ``progress.csv`` and logged at least one update: the cell's env, method and seed, then :func:`constraint_activity`."""
    return results_activity(load_results(root))


def results_activity(results: list[dict[str, Any]]) -> pd.DataFrame:
    """:func:`activity_table` of finished cells' results (with their folders, ``_dir``)."""
    rows: list[dict[str, Any]] = []
    for result in results:
        folder = Path(result["_dir"])
        if result.get("kind") != "train" or result.get("algo") not in CONSTRAINED_ALGOS:
            continue
        progress = read_progress(folder)
        if "train/b" not in progress or progress["train/b"].isna().all():
            continue  # a run too short to log an update (its only rollout's update is dumped by the next one)
        activity = constraint_activity(progress)
        rows.append({"env": result["env"], "method": result["method"], "seed": result["seed"], **activity})
    return pd.DataFrame(rows)


#: The columns of :func:`activity_summary`: each a mean over the seeds.
SUMMARY_COLUMNS: tuple[str, ...] = (
    "violated_share",
    "projected_share",
    "violated_unprojected",
    "rejected_share",
    "b_last_quarter",
    "risk_percentile_last_quarter",
    "risk_threshold_last",
)


def activity_summary(cells: pd.DataFrame) -> pd.DataFrame:
    """Means over the seeds of :data:`SUMMARY_COLUMNS` per results folder, env and method, with the number of seeds
    and the mean number of updates.

    :param cells: rows of :func:`activity_table` with a ``results`` column (the folder's label)
    """
    columns = [c for c in SUMMARY_COLUMNS if c in cells]
    grouped = cells.groupby(["results", "env", "method"], sort=True)
    summary = grouped[columns].mean()
    summary.insert(0, "seeds", grouped.size())
    summary.insert(1, "updates", grouped["updates"].mean())
    return summary.reset_index()


def write_activity(folders: Sequence[tuple[str, Path]], out: Path) -> pd.DataFrame:
    """The constraint's activity of every finished PCPO or GRPCPO training cell of several results folders (or
    snapshots): ``cells.csv`` (one row per cell, :func:`activity_table` with the folder's label in ``results``) and
    ``summary.csv`` / ``summary.md`` (:func:`activity_summary`) in ``out``.

    :param folders: (label, folder) pairs, in the order of the rows
    :param out: the folder to write (created)
    :return: the summary; empty, and nothing written, when no folder holds such a cell with a ``progress.csv``
    """
    tables = []
    for label, folder in folders:
        table = activity_table(folder)
        if not table.empty:
            table.insert(0, "results", label)
            tables.append(table)
    if not tables:
        return pd.DataFrame()
    cells = pd.concat(tables, ignore_index=True)
    summary = activity_summary(cells)
    write_csv(out / "cells.csv", cells)
    write_csv(out / "summary.csv", summary)
    write_atomic(out / "summary.md", summary.to_markdown(index=False, floatfmt=".3f") + "\n")
    return summary


#: A violated update left unprojected more often than this share of the violated ones: the test let them through.
UNPROJECTED_SHARE_LIMIT = 0.1
#: Below this median share of signal in the cost gradient (``a_signal_share``), a projection moves along noise.
SIGNAL_SHARE_FLOOR = 0.05
#: More projected steps than this share ended in a recovery step capped at the projection's KL bound.
CAPPED_SHARE_LIMIT = 0.25


def miss_reason(activity: dict[str, Any] | None) -> str:
    """
    Why a constrained cell ended above its limit, read off its training's constraint activity
    (:func:`constraint_activity`): every cause that applies, in this order, joined by ``"; "``:

    - no training log: nothing to say;
    - never violated in training: the training rollouts stayed under the limit (the evaluation differs);
    - violated updates left unprojected (more than :data:`UNPROJECTED_SHARE_LIMIT` of them): the test let them through;
    - the cost gradient unresolved (median ``a_signal_share`` below :data:`SIGNAL_SHARE_FLOOR`): the projections
      moved along the noise of ``a``, which does not move the cost;
    - corrections beyond the step cap (capped recovery in more than :data:`CAPPED_SHARE_LIMIT` of the updates);
    - none of these: projected, with a resolved gradient, and the cost did not come down (the first-order model
      failed).

    :param activity: the cell's :func:`constraint_activity`, or None where it kept no ``progress.csv``
    :return: one line
    """
    if activity is None:
        return "no training log kept (progress.csv), so no cause can be read off"
    violated = int(activity["violated_updates"])
    if violated == 0:
        return "never violated in training: the training rollouts stayed under the limit, the evaluation did not"
    unprojected = int(activity["violated_unprojected"])
    causes = []
    if unprojected > UNPROJECTED_SHARE_LIMIT * violated:
        causes.append(f"violated in {violated} of {int(activity['updates'])} updates, not projected in {unprojected}")
    signal = activity.get("a_signal_share_median", math.nan)
    if not math.isnan(signal) and signal < SIGNAL_SHARE_FLOOR:
        causes.append(f"cost gradient unresolved (median signal share {signal:.3f}): projections moved along noise")
    capped = activity.get("capped_recovery_share", 0.0)
    if capped > CAPPED_SHARE_LIMIT:
        causes.append(f"corrections beyond the step cap (capped recovery in {capped:.0%} of the updates)")
    if causes:
        return "; ".join(causes)
    return (
        f"projected in {violated - unprojected} of {violated} violated updates with a resolved gradient, and the cost "
        f"stayed up (mean b over the last quarter {activity['b_last_quarter']:.3g})"
    )


def update_quarters(progress: pd.DataFrame, keys: tuple[str, ...] = DIAGNOSIS_KEYS) -> dict[str, float]:
    """Where a run's training went: the mean of each logged ``keys`` over the first and the last quarter of the
    run's logged rows (``"{key} first"``, ``"{key} last"``), and the share of updates the line search rejected.

    :param progress: the run's ``progress.csv`` as a frame (:func:`~sb3_grcpo.experiments.files.read_progress`)
    """
    quarter = max(len(progress) // 4, 1)
    row: dict[str, float] = {}
    for key in keys:
        if key in progress:
            row[f"{key} first"] = float(progress[key].head(quarter).mean())
            row[f"{key} last"] = float(progress[key].tail(quarter).mean())
    if "train/step_fraction" in progress:
        row["rejected share"] = float((progress["train/step_fraction"] == 0).mean())
    return row


def diagnosis_table(results: list[dict[str, Any]], cells: pd.DataFrame) -> pd.DataFrame:
    """:func:`update_quarters` of each of ``cells`` (rows of the report's cell table) that kept its ``progress.csv``.

    :param results: the finished cells' results (with their folders, ``_dir``)
    """
    folders = {result["cell"]: Path(result["_dir"]) for result in results if "_dir" in result}
    rows = []
    for record in cells.itertuples():
        folder = folders.get(record.cell)
        progress = read_progress(folder) if folder is not None else pd.DataFrame()
        if not progress.empty:
            rows.append({"env": record.env, "method": record.method, "seed": record.seed, **update_quarters(progress)})
    return pd.DataFrame(rows)
