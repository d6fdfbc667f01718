"""Is the constraint enforced? Over the training cells of several studies' snapshots: how many constrained cells end
at or below their own final limit (the report's limit table, :func:`~sb3_grcpo.experiments.report.tables.limit_table`:
the stochastic policy's cost within one standard error of its final episodes), and how many violated updates went
unprojected (:func:`~sb3_grcpo.experiments.report.activity.results_activity`, from the cells' ``progress.csv``), per
study and in all."""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path

import pandas as pd

from sb3_grcpo.experiments.files import write_csv
from sb3_grcpo.experiments.report.activity import results_activity
from sb3_grcpo.experiments.report.tables import cells_frame, limit_table, load_results

#: The tally's counts, which its "all" row sums.
COUNTS: tuple[str, ...] = ("cells", "within_limit", "violated_updates", "unprojected")


def study_tally(folder: Path, arms: Sequence[str] | None = None) -> dict[str, float]:
    """Cells within their own limit, and violated updates left unprojected, of one snapshot.

    :param folder: a snapshot (or results) folder
    :param arms: the arms that count (None: all); a cell counts where both its limit and its stochastic final
        evaluation are known
    :return: ``cells``, ``within_limit``, ``within_share``, ``violated_updates``, ``unprojected``, ``unprojected_share``
    """
    results = load_results(folder)
    limits = limit_table(cells_frame(results))
    activity = results_activity(results)
    if arms is not None:
        limits = limits[limits["method"].isin(arms)] if not limits.empty else limits
        activity = activity[activity["method"].isin(arms)] if not activity.empty else activity
    judged = limits.dropna(subset=["within_limit"]) if not limits.empty else limits
    within = int(judged["within_limit"].astype(bool).sum()) if not judged.empty else 0
    violated = int(activity["violated_updates"].sum()) if not activity.empty else 0
    unprojected = int(activity["violated_unprojected"].sum()) if not activity.empty else 0
    return {
        "cells": len(judged),
        "within_limit": within,
        "within_share": within / len(judged) if len(judged) else float("nan"),
        "violated_updates": violated,
        "unprojected": unprojected,
        "unprojected_share": unprojected / violated if violated else float("nan"),
    }


def enforcement_tally(studies: Sequence[tuple[str, Path, Sequence[str] | None]]) -> pd.DataFrame:
    """:func:`study_tally` of each study, one row each (its label in ``study``), then a row "all" of the sums.

    :param studies: (label, snapshot folder, arms that count or None) triples
    """
    table = pd.DataFrame([{"study": label, **study_tally(folder, arms)} for label, folder, arms in studies])
    total: dict[str, float] = {column: int(table[column].sum()) for column in COUNTS}
    cells, violated = total["cells"], total["violated_updates"]
    total["within_share"] = total["within_limit"] / cells if cells else float("nan")
    total["unprojected_share"] = total["unprojected"] / violated if violated else float("nan")
    return pd.concat([table, pd.DataFrame([{"study": "all", **total}])], ignore_index=True)


def write_enforcement_tally(studies: Sequence[tuple[str, Path, Sequence[str] | None]], out: Path) -> pd.DataFrame:
    """:func:`enforcement_tally` written as the CSV file ``out``.

    :param studies: as :func:`enforcement_tally` takes them
    :param out: the CSV file to write
    :return: the table
    """
    table = enforcement_tally(studies)
    write_csv(out, table)
    return table
