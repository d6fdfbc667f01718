"""The comparison in a terminal: what ``sb3-grcpo report`` and ``pipeline`` print at the end.

Per body and method, from the report's ``compare_table.csv`` (the final deterministic evaluation, mean over
seeds): the reward, the cost against the limit the method constrains, and the episode length; then one line
saying whether GRPCPO is above PPO and PCPO on reward at a cost within its limit, where that does not hold and
why; last, where the report and the full table are. It fits :data:`TERMINAL_WIDTH` columns (the full table,
about 270 wide, stays in ``compare_table.md``).
"""

from __future__ import annotations

import math
import textwrap
from pathlib import Path

import pandas as pd

from sb3_grcpo.experiments.arms import ARMS, COMPARE_METHODS
from sb3_grcpo.experiments.report.tables import MISSING, format_number

__all__ = ["TERMINAL_WIDTH", "terminal_summary"]

#: The widest line of the summary (the paths at its end aside).
TERMINAL_WIDTH = 100
#: The file stem of the comparison table the summary reads (written by the report).
COMPARE_TABLE = "compare_table"
#: The file stem of the velocity tasks' table (written by the report where velocity cells finished).
VELOCITY_TABLE = "velocity_table"
#: The claim the summary checks per GRPCPO row.
CLAIM = "GRPCPO above PPO and PCPO on reward at a cost within its limit"
#: Units of a limit per cost measure.
LIMIT_UNITS = {"rate": "/step", "episode": "/ep"}


def _cost_measure(method: str) -> str | None:
    """The cost measure a comparison method constrains ("rate" or "episode"); None for PPO (unconstrained)."""
    spec = ARMS.get(method)
    if spec is None or spec.algo not in ("pcpo", "grpcpo"):
        return None
    return str(spec.switches["cost_measure"])


def _is_grpcpo(method: str) -> bool:
    return method in ARMS and ARMS[method].algo == "grpcpo"


def _number(row: pd.Series, column: str) -> float:
    value = row.get(column, math.nan)
    return math.nan if value is None or pd.isna(value) else float(value)


def _limit(row: pd.Series) -> float:
    """The limit a row's method was held to, in its measure's units: PCPO's ``cost_rate_limit`` / ``cost_limit``,
    GRPCPO's final d_t (the cost its last risk threshold stood for); nan for PPO or when not recorded."""
    method, measure = str(row["method"]), _cost_measure(str(row["method"]))
    if measure is None:
        return math.nan
    if _is_grpcpo(method):
        return _number(row, "cost_limit_final")
    return _number(row, "cost_rate_limit" if measure == "rate" else "cost_limit")


def _measured_cost(row: pd.Series) -> float:
    """The row's evaluation cost in the units of its method's measure (the cost rate for PPO)."""
    return _number(row, "eval_cost_mean" if _cost_measure(str(row["method"])) == "episode" else "eval_cost_rate_mean")


def _limit_cells(row: pd.Series) -> tuple[str, str]:
    """The ``limit`` and ``within`` cells of a row."""
    measure = _cost_measure(str(row["method"]))
    if measure is None:
        return "none", MISSING
    limit, cost = _limit(row), _measured_cost(row)
    if math.isnan(limit):
        return MISSING, MISSING
    shown = format_number(limit, 3 if measure == "rate" else 2) + LIMIT_UNITS[measure]
    return shown, MISSING if math.isnan(cost) else ("yes" if cost <= limit else "no")


def _layout(header: list[str], rows: list[list[str]], left: int) -> list[str]:
    """Columns padded to their widest cell, the first ``left`` left-aligned, the others right-aligned."""
    widths = [max(len(line[i]) for line in [header, *rows]) for i in range(len(header))]
    return [
        "  ".join(cell.ljust(w) if i < left else cell.rjust(w) for i, (cell, w) in enumerate(zip(line, widths, strict=True)))
        for line in [header, *rows]
    ]


def _table_lines(table: pd.DataFrame) -> list[str]:
    header = ["body", "method", "reward", "ep. cost", "cost rate", "limit", "within", "length", "seeds"]
    rows = []
    for _, row in table.iterrows():
        limit, within = _limit_cells(row)
        rows.append(
            [
                str(row["env"]),
                str(row["method"]),
                format_number(_number(row, "eval_reward_mean"), 1),
                format_number(_number(row, "eval_cost_mean"), 2),
                format_number(_number(row, "eval_cost_rate_mean"), 3),
                limit,
                within,
                format_number(_number(row, "eval_length_mean"), 1),
                str(int(row["n_seeds"])),
            ]
        )
    return _layout(header, rows, left=2)


def _reward_clause(reward: float, others: list[tuple[str, float]]) -> tuple[bool, str]:
    """How GRPCPO's reward compares with each of ``others`` ((name, reward), nan: no row), and whether it is above all."""
    if math.isnan(reward):
        return False, "no reward"
    relations: list[tuple[str, str]] = []
    missing = []
    for name, value in others:
        if math.isnan(value):
            missing.append(f"no {name} row")
        else:
            relations.append(("above" if reward > value else "below" if reward < value else "equal to", name))
    words = {word for word, _ in relations}
    if len(words) == 1:
        clauses = [f"{words.pop()} {' and '.join(name for _, name in relations)} on reward"]
    elif relations:
        clauses = [", ".join(f"{word} {name}" for word, name in relations) + " on reward"]
    else:
        clauses = []
    holds = not missing and all(word == "above" for word, _ in relations)
    return holds, ", ".join(clauses + missing)


def _cost_clause(row: pd.Series) -> tuple[bool, str]:
    """Whether a GRPCPO row's cost is within its limit, in words."""
    limit, cost = _limit(row), _measured_cost(row)
    if math.isnan(limit):
        return False, "no cost limit recorded"
    if math.isnan(cost):
        return False, "no cost"
    return (True, "cost within its limit") if cost <= limit else (False, "cost above its limit")


def _verdict_lines(table: pd.DataFrame) -> list[str]:
    """The claim checked on each GRPCPO row against PPO and the PCPO of its cost measure on the same body (both from
    scratch: ``grpcpo`` against ``pcpo``, ``grpcpo_rate`` against ``pcpo_rate``), one line each."""
    rewards = {(str(r["env"]), str(r["method"])): _number(r, "eval_reward_mean") for _, r in table.iterrows()}
    details, n_holding = [], 0
    for _, row in table[[_is_grpcpo(str(m)) for m in table["method"]]].iterrows():
        env, method = str(row["env"]), str(row["method"])
        pcpo = next(
            m
            for m in COMPARE_METHODS
            if ARMS[m].algo == "pcpo" and not ARMS[m].from_source and _cost_measure(m) == _cost_measure(method)
        )
        others = [("ppo", rewards.get((env, "ppo"), math.nan)), (pcpo, rewards.get((env, pcpo), math.nan))]
        reward_holds, reward_text = _reward_clause(_number(row, "eval_reward_mean"), others)
        cost_holds, cost_text = _cost_clause(row)
        n_holding += reward_holds and cost_holds
        details += textwrap.wrap(
            f"{env} {method}: {reward_text}; {cost_text}", TERMINAL_WIDTH, initial_indent="  ", subsequent_indent="    "
        )
    if not details:
        return ["No GRPCPO row: nothing to say whether " + CLAIM + "."]
    n_rows = int(sum(_is_grpcpo(str(m)) for m in table["method"]))
    return [f"{CLAIM}: holds for {n_holding} of {n_rows} GRPCPO rows:", *details]


def terminal_summary(report: Path) -> str:
    """
    The report's comparison for a terminal, from the ``compare_table.csv`` beside ``report``: per body and
    method the final deterministic evaluation's reward, episode cost, cost rate, the limit the method
    constrains (PCPO's cost limit, GRPCPO's final d_t; ``/step``: a cost rate, ``/ep``: an episode cost),
    whether that cost is within it, and the episode length; then whether GRPCPO is above PPO and PCPO on
    reward at a cost within its limit, per GRPCPO row, saying what does not hold; last, the paths of the
    report and of the full table. Every line but the paths fits :data:`TERMINAL_WIDTH` columns. A report without a
    comparison but with the velocity tasks' table names that table instead.

    :param report: the report's ``report.md`` (:func:`~sb3_grcpo.experiments.report.write_report`'s return)
    :return: the summary (lines joined by newlines)
    """
    report = Path(report)
    table_path = report.parent / f"{COMPARE_TABLE}.csv"
    if table_path.is_file():
        table = pd.read_csv(table_path)
        lines = [
            "Comparison: final deterministic evaluation, mean over seeds",
            *_table_lines(table),
            "limit: what the method constrains (/step: cost rate, /ep: episode cost); GRPCPO's: its final d_t",
            *_verdict_lines(table),
        ]
    elif (report.parent / f"{VELOCITY_TABLE}.md").is_file():
        lines = [f"Velocity tasks, per robot and algorithm beside OmniSafe: {report.parent / VELOCITY_TABLE}.md"]
    else:
        lines = ["No comparison cell has finished: nothing to summarise (`sb3-grcpo compare` trains them)."]
    lines.append(f"Report: {report}")
    if table_path.is_file():
        lines.append(f"Full table: {table_path.with_suffix('.md')}")
    return "\n".join(lines)
