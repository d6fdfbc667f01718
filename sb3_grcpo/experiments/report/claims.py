"""The paper's claims (section V) next to what was measured.

The paper's numbers are data: ``paper_figures.yml`` beside this module, read by :func:`load_paper_figures`.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from importlib import resources
from typing import Any

import pandas as pd
import yaml

from sb3_grcpo.experiments.config import ABLATION_ARMS, split_env_id

PAPER_FIGURES_FILE = "paper_figures.yml"
#: (robot, variant)
Body = tuple[str, str]


@dataclass(frozen=True)
class PaperFigures:
    """The paper's numbers that the report quotes (see ``paper_figures.yml`` for each one's source).

    :param table_i: Table I, (robot, variant) -> ``{"cost": ..., "reward": ...}`` of direct transfer
    :param grpcpo_cost: V.B, GRPCPO's episode cost after transfer
    :param reward_improvement_pct: V.B, GRPCPO's reward over direct transfer, in percent
    :param baseline_claims: V.C.1, (robot, variant) -> {method: the claim in words}
    :param ppo_violation_rate_pct: V.C.2, the range of PPO's episode violation rate, in percent
    :param grpcpo_violation_rate_below_pct: V.C.2, the bound on GRPCPO's episode violation rate, in percent
    :param ablation_reward_change_pct: V.D, arm -> reward change against the full method, in percent
    :param errata: where the paper's figures contradict themselves or leave the cost undefined
    """

    table_i: dict[Body, dict[str, float]]
    grpcpo_cost: dict[Body, float]
    reward_improvement_pct: dict[Body, float]
    baseline_claims: dict[Body, dict[str, str]]
    ppo_violation_rate_pct: tuple[float, float]
    grpcpo_violation_rate_below_pct: float
    ablation_reward_change_pct: dict[str, float]
    errata: tuple[str, ...]


def _by_body(nested: dict[str, dict[str, Any]]) -> dict[Body, Any]:
    return {(robot, variant): value for robot, variants in nested.items() for variant, value in variants.items()}


def load_paper_figures(text: str | None = None) -> PaperFigures:
    """The paper's numbers, from the package's ``paper_figures.yml`` (or from ``text`` in that format)."""
    if text is None:
        text = resources.files(__package__).joinpath(PAPER_FIGURES_FILE).read_text(encoding="utf-8")
    data = yaml.safe_load(text)
    low, high = data["ppo_violation_rate_pct"]
    return PaperFigures(
        table_i=_by_body(data["table_i"]),
        grpcpo_cost=_by_body(data["grpcpo_cost"]),
        reward_improvement_pct=_by_body(data["reward_improvement_pct"]),
        baseline_claims=_by_body(data["baseline_claims"]),
        ppo_violation_rate_pct=(float(low), float(high)),
        grpcpo_violation_rate_below_pct=float(data["grpcpo_violation_rate_below_pct"]),
        ablation_reward_change_pct={arm: float(v) for arm, v in data["ablation_reward_change_pct"].items()},
        errata=tuple(data["errata"]),
    )


def _pct(new: float, old: float) -> str:
    """The relative change as ``"+12%"`` (``"from 0"`` when the old value is 0)."""
    return f"{100.0 * (new - old) / abs(old):+.0f}%" if old else "from 0"


def _transfer_claims(env: str, body: Body, zero: pd.DataFrame, g: pd.Series, paper: PaperFigures) -> list[str]:
    """V.B: GRPCPO against direct transfer (the zero-shot row of the same body)."""
    robot, variant = body
    if zero.empty or not ((zero["robot"] == robot) & (zero["variant"] == variant)).any():
        return []
    z = zero[(zero["robot"] == robot) & (zero["variant"] == variant)].iloc[0]
    paper_pct = paper.reward_improvement_pct.get(body, math.nan)
    paper_cost = paper.table_i.get(body, {}).get("cost", math.nan)
    return [
        f"{env}, GRPCPO vs direct transfer (V.B): reward {z['eval_reward_mean']:.1f} -> {g['eval_reward_mean']:.1f} "
        f"({_pct(g['eval_reward_mean'], z['eval_reward_mean'])}; paper "
        f"{'not reported' if math.isnan(paper_pct) else f'+{paper_pct:.0f}%'}), episode cost "
        f"{z['eval_cost_mean']:.1f} -> {g['eval_cost_mean']:.1f} ({_pct(g['eval_cost_mean'], z['eval_cost_mean'])}; paper "
        f"{paper_cost:.2f} -> {paper.grpcpo_cost.get(body, math.nan):.3f}, >99% less), at episode lengths "
        f"{z['eval_length_mean']:.0f} -> {g['eval_length_mean']:.0f} and step violation shares "
        f"{z['eval_step_violation_rate_mean']:.3f} -> {g['eval_step_violation_rate_mean']:.3f}."
    ]


def _compare_claims(env: str, zero: pd.DataFrame, rows: pd.DataFrame, paper: PaperFigures) -> list[str]:
    """V.B, V.C: one env's comparison rows (indexed by method) against the paper."""
    robot, variant = body = split_env_id(env)
    lines: list[str] = []
    if "grpcpo" in rows.index:
        g = rows.loc["grpcpo"]
        lines += _transfer_claims(env, body, zero, g, paper)
        bound = paper.grpcpo_violation_rate_below_pct
        verdict = "holds" if 100 * g["eval_violation_rate_mean"] < bound else "does not hold"
        lines.append(
            f"{env}, GRPCPO violation rate below {bound:g}% (V.C.2): measured {100 * g['eval_violation_rate_mean']:.0f}% "
            f"of evaluation episodes ({100 * g['train_violation_rate_mean']:.0f}% of the last training episodes), "
            f"{100 * g['eval_step_violation_rate_mean']:.1f}% of evaluation steps: {verdict}."
        )
        for base in ("ppo", "pcpo"):
            claim = paper.baseline_claims.get(body, {}).get(base)
            if base in rows.index and claim is not None:
                b = rows.loc[base]
                lines.append(
                    f"{env}, {robot} reward {claim} (V.C.1): GRPCPO {g['eval_reward_mean']:.1f} vs {base.upper()} "
                    f"{b['eval_reward_mean']:.1f} ({_pct(g['eval_reward_mean'], b['eval_reward_mean'])}); episode cost "
                    f"{g['eval_cost_mean']:.1f} vs {b['eval_cost_mean']:.1f}, "
                    f"violation rate {g['eval_violation_rate_mean']:.2f} vs {b['eval_violation_rate_mean']:.2f}."
                )
    if "ppo" in rows.index:
        p = rows.loc["ppo"]
        low, high = paper.ppo_violation_rate_pct
        lines.append(
            f"{env}, PPO from scratch violates in {low:g}%-{high:g}% of episodes (V.C.2): measured "
            f"{100 * p['eval_violation_rate_mean']:.0f}% (step share {100 * p['eval_step_violation_rate_mean']:.1f}%)."
        )
    return lines


def _ablation_claims(env: str, rows: pd.DataFrame, paper: PaperFigures) -> list[str]:
    """V.D: one env's ablation rows (indexed by method) against the full method and the paper."""
    if "grpcpo" not in rows.index:
        return []
    full = rows.loc["grpcpo"]
    lines: list[str] = []
    for arm, change in paper.ablation_reward_change_pct.items():
        if arm in rows.index:
            a = rows.loc[arm]
            lines.append(
                f"{env}, {ABLATION_ARMS[arm]} (V.D, Ant-LongLeg in the paper: reward {change:+.1f}%): reward "
                f"{_pct(a['eval_reward_mean'], full['eval_reward_mean'])} ({a['eval_reward_mean']:.1f} vs "
                f"{full['eval_reward_mean']:.1f}), episode cost {a['eval_cost_mean']:.1f} vs {full['eval_cost_mean']:.1f}, "
                f"step share {a['eval_step_violation_rate_mean']:.3f} vs {full['eval_step_violation_rate_mean']:.3f}."
            )
    if "pcpo_source_quantile" in rows.index:
        q = rows.loc["pcpo_source_quantile"]
        lines.append(
            f"{env}, the comparison the paper lacks: PCPO from the same source with cost_limit = the reference quantile "
            f"({q['cost_limit']:.1f}) reaches reward {q['eval_reward_mean']:.1f} / cost {q['eval_cost_mean']:.1f} (train cost "
            f"{q['train_cost_mean']:.1f}) vs GRPCPO's {full['eval_reward_mean']:.1f} / {full['eval_cost_mean']:.1f} "
            f"(train {full['train_cost_mean']:.1f})."
        )
    return lines


def claims(zero: pd.DataFrame, compare: pd.DataFrame, ablation: pd.DataFrame, paper: PaperFigures | None = None) -> list[str]:
    """The paper's claims next to what was measured (one line each).

    :param zero: the zero-shot table (:func:`~sb3_grcpo.experiments.report.tables.zero_shot_table`)
    :param compare: the comparison table (:func:`~sb3_grcpo.experiments.report.tables.training_table`)
    :param ablation: the ablation table
    :param paper: the paper's numbers; default :func:`load_paper_figures`
    """
    paper = paper or load_paper_figures()
    lines: list[str] = []
    if not compare.empty:
        for env in compare["env"].unique():
            lines += _compare_claims(env, zero, compare[compare["env"] == env].set_index("method"), paper)
    if not ablation.empty:
        for env in ablation["env"].unique():
            lines += _ablation_claims(env, ablation[ablation["env"] == env].set_index("method"), paper)
    return lines
