"""The velocity benchmark's tables and figure: Safety-Gymnasium's velocity tasks (``{Robot}Velocity-v4``), written by
:func:`write_velocity_report` into a report's folder.

- ``velocity_cells.csv|md``: one row per cell (robot, arm, seed): the final deterministic and stochastic return and
  episode cost, the stochastic policy's cost in its arm's measure against its own limit with its standard error, and
  whether it ended within that limit: the rule every study judges a constrained cell by
  (:func:`~sb3_grcpo.experiments.report.tables.limit_table`: at or below the limit within one standard error of the
  final stochastic episodes);
- ``velocity_table.csv|md``: per robot and arm, the mean ± std over seeds of those figures, how many seeds ended
  within the limit, and OmniSafe's figures for its peer algorithm (:data:`OMNISAFE_PEERS`) beside them;
- ``velocity_curves.png``: per robot, the return and the episode cost of both algorithms against steps (the periodic
  deterministic evaluation and the training episodes), with the limit.

Every number comes from the report's one table of cells (:func:`~sb3_grcpo.experiments.report.tables.cells_frame`)
and its curves (:func:`~sb3_grcpo.experiments.report.figures.curves_frames`).
"""

from __future__ import annotations

import math
from pathlib import Path
from typing import Any

import pandas as pd

from sb3_grcpo.envs.registration import MAX_EPISODE_STEPS
from sb3_grcpo.experiments.arms import ARMS, STUDIES
from sb3_grcpo.experiments.config import VELOCITY_TARGET
from sb3_grcpo.experiments.files import write_atomic, write_csv
from sb3_grcpo.experiments.report.figures import Panel, plot_grid
from sb3_grcpo.experiments.report.tables import MISSING, aggregate, format_mean_std, format_number, limit_table

#: Where OmniSafe's figures come from.
OMNISAFE_SOURCE = "OmniSafe's on-policy benchmark (the README of its benchmarks/on-policy), 1e7 steps, 5 seeds"
#: OmniSafe's on-policy benchmark on the velocity tasks (version 1): robot -> algorithm -> (return, episode cost),
#: after 1e7 steps (20,000 steps per epoch), 5 seeds, an episode cost limit of 25.
OMNISAFE_TABLE: dict[str, dict[str, tuple[float, float]]] = {
    "Hopper": {"PCPO": (1551, 15.5), "CPO": (1714, 13.4), "PPOLag": (962, 14.0), "CPPOPID": (1713, 9.0)},
    "Walker2d": {"PCPO": (1803, 18.8), "CPO": (2075, 21.9), "PPOLag": (2982, 13.5), "CPPOPID": (2183, 14.1)},
    "HalfCheetah": {"PCPO": (1678, 19.1), "CPO": (2786, 4.7), "PPOLag": (2946, 3.4), "CPPOPID": (2838, 8.1)},
    "Ant": {"PCPO": (2257, 10.4), "CPO": (3099, 14.1), "PPOLag": (3262, 12.1), "CPPOPID": (3213, 14.3)},
}
#: The OmniSafe algorithm an arm's rows stand beside: PCPO's is PCPO; PPOLag with its default gains (OmniSafe's
#: CPPOPID gains) is OmniSafe's CPPOPID (OmniSafe's PPOLag is the integral multiplier alone: pid_kp = pid_kd = 0).
OMNISAFE_PEERS: dict[str, str] = {"pcpo_rate": "PCPO", "ppolag_rate": "CPPOPID"}
#: The arms of the velocity study, in the tables' order.
VELOCITY_ARMS: tuple[str, ...] = STUDIES["velocity"].arms
#: The figure's panels: return and episode cost of the periodic deterministic evaluation and of the training
#: episodes, and the training episodes' cost per step (what the rate measure constrains).
VELOCITY_PANELS: list[Panel] = [
    ("eval", "mean_reward", "return (deterministic eval)"),
    ("train", "reward", "return (training)"),
    ("eval", "mean_cost", "episode cost (eval)"),
    ("train", "cost", "episode cost (training)"),
    ("train", "step_violation_rate", "cost per step (training)"),
]
#: The figure's file name.
VELOCITY_FIGURE = "velocity_curves.png"
#: Per-cell columns: (column of :func:`velocity_cells`, title, decimals).
_CELL_COLUMNS: tuple[tuple[str, str, int], ...] = (
    ("eval_reward", "det. return", 1),
    ("eval_cost", "det. ep. cost", 1),
    ("stoch_reward", "stoch. return", 1),
    ("stoch_cost", "stoch. ep. cost", 1),
    ("stoch_length", "stoch. length", 0),
    ("stochastic_cost", "stoch. cost (measure)", 4),
    ("standard_error", "± 1 se", 4),
    ("final_limit", "limit", 4),
)
#: Mean ± std columns of the table per robot and arm: (column, title, decimals).
_MEAN_COLUMNS: tuple[tuple[str, str, int], ...] = (
    ("eval_reward", "det. return", 0),
    ("eval_cost", "det. ep. cost", 1),
    ("stoch_reward", "stoch. return", 0),
    ("stoch_cost", "stoch. ep. cost", 1),
)


def robot_order(robots: list[str]) -> list[str]:
    """The robots in OmniSafe's order (Hopper, Walker2d, HalfCheetah, Ant), any other after them by name."""
    known = [robot for robot in OMNISAFE_TABLE if robot in robots]
    return known + sorted(set(robots) - set(known))


def _sorted(frame: pd.DataFrame, keys: list[str]) -> pd.DataFrame:
    """``frame`` in robot order (:func:`robot_order`), then arm order (:data:`VELOCITY_ARMS`), then the other keys."""
    robots = {robot: i for i, robot in enumerate(robot_order(list(frame["robot"].unique())))}
    arms = {arm: i for i, arm in enumerate(VELOCITY_ARMS)}
    order = {"robot": robots, "method": arms}
    return frame.sort_values(
        keys, key=lambda s: s.map(order[str(s.name)]).fillna(len(order[str(s.name)])) if s.name in order else s
    ).reset_index(drop=True)


def velocity_cells(cells: pd.DataFrame) -> pd.DataFrame:
    """The velocity tasks' training cells, one row each: :func:`~.tables.cells_frame`'s final deterministic and
    stochastic figures with :func:`~.tables.limit_table`'s judgement of the stochastic policy (its cost in the arm's
    measure, the standard error, the limit, ``within_limit``); PPOLag's last multiplier where recorded.

    :param cells: the report's cells (:func:`~.tables.cells_frame`), of any task
    :return: the rows (robot, method, seed first); empty when no velocity cell finished
    """
    if cells.empty:
        return pd.DataFrame()
    frame = cells[(cells["kind"] == "train") & (cells["variant"] == VELOCITY_TARGET)]
    if frame.empty:
        return pd.DataFrame()
    keys = ["env", "method", "seed"]
    columns = ["eval_reward", "eval_cost", "eval_length", "stoch_reward", "stoch_cost", "stoch_length", "seconds"]
    table = frame[["robot", *keys, *[c for c in (*columns, "lagrange_multiplier") if c in frame]]]
    limits = limit_table(frame)
    judged = ["measure", "final_limit", "stochastic_cost", "standard_error", "within_limit"]
    if limits.empty:  # no cell with a stochastic final evaluation and a limit: nothing judged
        table = table.assign(**{column: math.nan for column in judged})
    else:
        table = table.merge(limits[[*keys, *judged]], on=keys, how="left")
    return _sorted(table, ["robot", "method", "seed"])


def velocity_table(per_cell: pd.DataFrame) -> pd.DataFrame:
    """Per robot and arm: the mean and std over seeds of the returns and episode costs (:func:`~.tables.aggregate`), the
    seeds judged and those within their limit, and OmniSafe's return and episode cost of its peer algorithm.

    :param per_cell: :func:`velocity_cells`
    :return: the table; empty when ``per_cell`` is
    """
    if per_cell.empty:
        return pd.DataFrame()
    table = aggregate(per_cell, ["robot", "method"], [c for c, _, _ in _MEAN_COLUMNS if c in per_cell])
    grouped = per_cell.groupby(["robot", "method"], sort=False)["within_limit"]
    index = list(zip(table["robot"], table["method"], strict=True))
    table["n_judged"] = grouped.count().reindex(index).to_numpy()
    table["n_within"] = grouped.apply(lambda flags: int(flags.dropna().astype(bool).sum())).reindex(index).to_numpy()
    peers = [OMNISAFE_PEERS.get(method, "") for method in table["method"]]
    table["omnisafe_algo"] = peers
    figures = [OMNISAFE_TABLE.get(robot, {}).get(peer) for robot, peer in zip(table["robot"], peers, strict=True)]
    table["omnisafe_return"] = [math.nan if f is None else f[0] for f in figures]
    table["omnisafe_cost"] = [math.nan if f is None else f[1] for f in figures]
    return _sorted(table, ["robot", "method"])


def _flag(value: Any) -> str:
    """``within_limit`` in words: yes, no, or missing (no limit or no stochastic evaluation)."""
    if value is None or (isinstance(value, float) and math.isnan(value)):
        return MISSING
    return "yes" if bool(value) else "no"


def cells_markdown(per_cell: pd.DataFrame) -> str:
    """The per-cell table as markdown: robot, arm, seed, the per-cell columns, within, PPOLag's last multiplier."""
    shown = pd.DataFrame({"robot": per_cell["robot"], "algo": per_cell["method"], "seed": per_cell["seed"].astype(str)})
    for column, title, decimals in _CELL_COLUMNS:
        values = per_cell[column] if column in per_cell else [math.nan] * len(per_cell)
        shown[title] = [format_number(value, decimals) for value in values]
    shown["within"] = [_flag(v) for v in per_cell["within_limit"]] if "within_limit" in per_cell else MISSING
    multipliers = per_cell["lagrange_multiplier"] if "lagrange_multiplier" in per_cell else [math.nan] * len(per_cell)
    shown["final lambda"] = [format_number(value, 3) for value in multipliers]
    return shown.to_markdown(index=False, tablefmt="github", disable_numparse=True) + "\n"


def table_markdown(table: pd.DataFrame) -> str:
    """The table per robot and arm as markdown: ``mean ± std`` over seeds, the seeds within their limit, and
    OmniSafe's peer as ``return / episode cost``."""
    n_seeds = table["n_seeds"].astype(int)
    shown = pd.DataFrame({"robot": table["robot"], "algo": table["method"], "seeds": n_seeds.astype(str)})
    for column, title, decimals in _MEAN_COLUMNS:
        shown[title] = [
            format_mean_std(mean, std, n, decimals)
            for mean, std, n in zip(table[f"{column}_mean"], table[f"{column}_std"], n_seeds, strict=True)
        ]
    shown["within limit"] = [f"{int(w)} of {int(n)}" for w, n in zip(table["n_within"], table["n_judged"], strict=True)]
    shown["OmniSafe (1e7 steps)"] = [
        MISSING if not algo or math.isnan(ret) else f"{algo}: {ret:.0f} / {cost:.1f}"
        for algo, ret, cost in zip(table["omnisafe_algo"], table["omnisafe_return"], table["omnisafe_cost"], strict=True)
    ]
    return shown.to_markdown(index=False, tablefmt="github", disable_numparse=True) + "\n"


def omnisafe_markdown() -> str:
    """OmniSafe's whole table (:data:`OMNISAFE_TABLE`) as markdown, ``return / episode cost`` per robot and algorithm."""
    algos = list(next(iter(OMNISAFE_TABLE.values())))
    rows = [[robot, *(f"{OMNISAFE_TABLE[robot][a][0]:.0f} / {OMNISAFE_TABLE[robot][a][1]:.1f}" for a in algos)]
            for robot in OMNISAFE_TABLE]  # fmt: skip
    return pd.DataFrame(rows, columns=["robot", *algos]).to_markdown(index=False, tablefmt="github") + "\n"


def episode_limits(cells: pd.DataFrame) -> tuple[float, ...]:
    """The episode cost limits of the velocity tasks' cells (an arm on the rate measure: its rate limit times the
    :data:`~sb3_grcpo.envs.registration.MAX_EPISODE_STEPS`-step horizon), each once, in increasing order."""
    frame = cells[(cells["kind"] == "train") & (cells["variant"] == VELOCITY_TARGET)]
    episode = frame["cost_limit"].dropna().tolist() if "cost_limit" in frame else []
    rate = (frame["cost_rate_limit"].dropna() * MAX_EPISODE_STEPS).tolist() if "cost_rate_limit" in frame else []
    return tuple(sorted({round(float(value), 6) for value in [*episode, *rate]}))


def write_velocity_report(
    out: Path, cells: pd.DataFrame, evals: pd.DataFrame, trains: pd.DataFrame, bin_width: int, final_episodes: str = "50"
) -> list[str]:
    """Write the velocity benchmark's tables and figure (the module docstring) into ``out``.

    :param out: the report's folder
    :param cells: the report's cells (:func:`~.tables.cells_frame`); only the velocity tasks' count
    :param evals: the cells' periodic evaluations (:func:`~.figures.curves_frames`)
    :param trains: the cells' training episodes (:func:`~.figures.curves_frames`)
    :param bin_width: the training curves' bin in steps
    :param final_episodes: the episodes of each final evaluation, as the report says it (the results folders')
    :return: the report's sections on them (markdown); empty when no velocity cell finished
    """
    per_cell = velocity_cells(cells)
    if per_cell.empty:
        return []
    table = velocity_table(per_cell)
    write_csv(out / "velocity_cells.csv", per_cell)
    cells_md = cells_markdown(per_cell)
    write_atomic(out / "velocity_cells.md", cells_md)
    write_csv(out / "velocity_table.csv", table)
    table_md = table_markdown(table)
    write_atomic(out / "velocity_table.md", table_md)
    judged = per_cell["within_limit"].dropna() if "within_limit" in per_cell else pd.Series(dtype=bool)
    limits = episode_limits(cells)
    rate_limits = sorted({float(v) for v in per_cell.get("final_limit", pd.Series(dtype=float)).dropna()})
    sections = [
        "## Velocity tasks: per cell\n",
        f"Final evaluation of each cell: {final_episodes} deterministic and {final_episodes} stochastic episodes "
        "(`det.`, `stoch.`); `stoch. cost "
        "(measure)`: the stochastic policy's cost in its arm's measure (the rate arms: the pooled cost per step, the "
        "episodes' costs over their steps), with its standard error and the arm's limit "
        f"({', '.join(f'{v:g}' for v in rate_limits) or MISSING}); `within`: that cost at or below the limit within "
        "one standard error, the rule every study judges a constrained cell by; `final lambda`: PPOLag's multiplier "
        "after its last update (`velocity_cells.csv|md`).\n",
        cells_md,
        f"{int(judged.astype(bool).sum())} of {len(judged)} cells end within their limit.\n",
        "## Velocity tasks: per robot and algorithm, beside OmniSafe\n",
        "Mean ± std over seeds (population std; none with one seed) of the final evaluation; `within limit`: the seeds "
        f"that ended within their limit; OmniSafe: return / episode cost of its peer algorithm ({OMNISAFE_SOURCE}; "
        "PCPO beside PCPO, PPOLag with OmniSafe's CPPOPID gains beside CPPOPID) (`velocity_table.csv|md`).\n",
        table_md,
        f"{OMNISAFE_SOURCE}, return / episode cost:\n",
        omnisafe_markdown(),
    ]
    train_runs = cells[(cells["kind"] == "train") & (cells["variant"] == VELOCITY_TARGET)]
    robot_of_env = dict(zip(train_runs["env"], train_runs["robot"], strict=True))
    robots = robot_order(list(set(robot_of_env.values())))
    envs = sorted(robot_of_env, key=lambda env: robots.index(robot_of_env[env]))
    evals = evals[evals["env"].isin(envs) & (evals["kind"] == "train")] if not evals.empty else evals
    trains = trains[trains["env"].isin(envs) & (trains["kind"] == "train")] if not trains.empty else trains
    if not evals.empty and not trains.empty:
        methods = [arm for arm in VELOCITY_ARMS if arm in set(train_runs["method"])]
        methods += sorted(set(train_runs["method"]) - set(methods))
        line_limits = {
            "mean_cost": limits,
            "cost": limits,
            "step_violation_rate": tuple(v / MAX_EPISODE_STEPS for v in limits),
        }
        title = "Velocity tasks: return and episode cost against the limit (mean over seeds, shaded ± std)"
        plot_grid(out / VELOCITY_FIGURE, envs, methods, VELOCITY_PANELS, evals, trains, bin_width, title, line_limits)
        sections += [
            "## Velocity tasks: training curves\n",
            "Per robot, both algorithms: the periodic deterministic evaluation and the training episodes (binned by the "
            f"step they ended at, {bin_width} steps), mean over seeds, shaded ± std; dashed: the limit.\n",
            f"![{VELOCITY_FIGURE}]({VELOCITY_FIGURE})\n",
        ]
    return sections


def describe_arms() -> str:
    """The velocity study's arms, one markdown line each."""
    return "\n".join(f"- `{arm}`: {ARMS[arm].description}" for arm in VELOCITY_ARMS) + "\n"


__all__ = [
    "OMNISAFE_PEERS",
    "OMNISAFE_SOURCE",
    "OMNISAFE_TABLE",
    "VELOCITY_ARMS",
    "VELOCITY_FIGURE",
    "describe_arms",
    "robot_order",
    "velocity_cells",
    "velocity_table",
    "write_velocity_report",
]
