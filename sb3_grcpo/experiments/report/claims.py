"""The paper's claims (section V) next to what was measured, one row per paper number.

The paper's numbers are data: ``paper_figures.yml`` beside this module, read by :func:`load_paper_figures`.
:func:`claim_table` sets each of them beside our figure, the budget, the seeds and their spread, and a
verdict with its reason. The verdict rules (pure functions below, each unit-tested):

- **holds** / **does not hold**, for a claim in the paper's own units:

  - "X% above" (GRPCPO against a baseline or direct transfer): holds when GRPCPO's mean is above the
    other's by more than one standard error of the difference (:func:`difference_se`) *and* the measured
    change reaches at least half of the paper's (lower) figure (:data:`MAGNITUDE_SHARE`);
  - "comparable" (within p%): holds when the difference is within p% or within one standard error;
  - "cost down by X%": holds when GRPCPO's episode cost is below direct transfer's by more than one
    standard error and by at least :data:`COST_REDUCTION_HOLDS_PCT` percent;
  - a violation-rate bound or range: holds when the measured share lies inside it;
  - an ablation's "-X% reward": holds when the arm is below the full method by more than one standard error
    and by at least half of X.
- **not comparable**: absolute figures of the paper's own runs (Table I: another source policy, a cost
  the paper does not define), a percentage of a baseline reward that is 0 or below (no ratio exists: the
  reason gives the difference instead), a difference with one seed on each side (no spread to judge it
  by), a body or cell the paper did not run, or a row this folder lacks the cells for.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from importlib import resources
from typing import Any

import pandas as pd
import yaml

from sb3_grcpo.experiments.arms import ABLATION_ARMS
from sb3_grcpo.experiments.config import split_env_id

PAPER_FIGURES_FILE = "paper_figures.yml"
#: (robot, variant)
Body = tuple[str, str]
#: A relative claim holds when the measured change reaches this share of the paper's figure.
MAGNITUDE_SHARE = 0.5
#: GRPCPO's cost reduction against direct transfer (the paper: 98.8% to 99.5%) that counts as holding.
COST_REDUCTION_HOLDS_PCT = 90.0
#: The paper's runs: seeds and steps per run (section IV).
PAPER_SEEDS = 5
PAPER_BUDGET = "1M steps per run"
HOLDS, DOES_NOT_HOLD, NOT_COMPARABLE = "holds", "does not hold", "not comparable"
#: The columns of :func:`claim_table`.
CLAIM_COLUMNS: tuple[str, ...] = (
    "robot",
    "body",
    "method",
    "claim",
    "paper",
    "measured",
    "spread",
    "seeds",
    "budget",
    "verdict",
    "reason",
)


@dataclass(frozen=True)
class BaselineClaim:
    """V.C.1: GRPCPO's reward against a method from scratch.

    :param text: the claim in the paper's words
    :param above_pct: (low, high) of GRPCPO's reward above the method, in percent, or None
    :param within_pct: "comparable": the largest difference in percent (None: the paper gives none)
    """

    text: str
    above_pct: tuple[float, float] | None = None
    within_pct: float | None = None


@dataclass(frozen=True)
class PaperFigures:
    """The paper's numbers that the report quotes (see ``paper_figures.yml`` for each one's source).

    :param table_i: Table I, (robot, variant) -> ``{"cost": ..., "reward": ...}`` of direct transfer
    :param grpcpo_cost: V.B, GRPCPO's episode cost after transfer
    :param reward_improvement_pct: V.B, GRPCPO's reward over direct transfer, in percent
    :param baseline_claims: V.C.1, (robot, variant) -> {method: :class:`BaselineClaim`}
    :param ppo_violation_rate_pct: V.C.2, the range of PPO's episode violation rate, in percent
    :param grpcpo_violation_rate_below_pct: V.C.2, the bound on GRPCPO's episode violation rate, in percent
    :param ablation_reward_change_pct: V.D, arm -> reward change against the full method, in percent
    :param errata: where the paper's figures contradict themselves or leave the cost undefined
    """

    table_i: dict[Body, dict[str, float]]
    grpcpo_cost: dict[Body, float]
    reward_improvement_pct: dict[Body, float]
    baseline_claims: dict[Body, dict[str, BaselineClaim]]
    ppo_violation_rate_pct: tuple[float, float]
    grpcpo_violation_rate_below_pct: float
    ablation_reward_change_pct: dict[str, float]
    errata: tuple[str, ...]


#: The body of the paper's ablations (V.D).
ABLATION_BODY: Body = ("Ant", "LongLeg")


def _by_body(nested: dict[str, dict[str, Any]]) -> dict[Body, Any]:
    return {(robot, variant): value for robot, variants in nested.items() for variant, value in variants.items()}


def _baseline_claim(data: dict[str, Any]) -> BaselineClaim:
    above = data.get("above_pct")
    return BaselineClaim(
        text=str(data["text"]),
        above_pct=None if above is None else (float(above[0]), float(above[1])),
        within_pct=None if data.get("within_pct") is None else float(data["within_pct"]),
    )


def load_paper_figures(text: str | None = None) -> PaperFigures:
    """The paper's numbers, from the package's ``paper_figures.yml`` (or from ``text`` in that format)."""
    if text is None:
        text = resources.files(__package__).joinpath(PAPER_FIGURES_FILE).read_text(encoding="utf-8")
    data = yaml.safe_load(text)
    low, high = data["ppo_violation_rate_pct"]
    baselines = _by_body(data["baseline_claims"])
    return PaperFigures(
        table_i=_by_body(data["table_i"]),
        grpcpo_cost=_by_body(data["grpcpo_cost"]),
        reward_improvement_pct=_by_body(data["reward_improvement_pct"]),
        baseline_claims={body: {m: _baseline_claim(c) for m, c in claims.items()} for body, claims in baselines.items()},
        ppo_violation_rate_pct=(float(low), float(high)),
        grpcpo_violation_rate_below_pct=float(data["grpcpo_violation_rate_below_pct"]),
        ablation_reward_change_pct={arm: float(v) for arm, v in data["ablation_reward_change_pct"].items()},
        errata=tuple(data["errata"]),
    )


# ------------------------------------------------------------------------------------------ verdicts
def relative_change_pct(new: float, old: float) -> float:
    """``100 (new - old) / |old|``; NaN when ``old`` is 0."""
    return 100.0 * (new - old) / abs(old) if old else math.nan


def difference_se(std_a: float, n_a: int, std_b: float, n_b: int) -> float:
    """The standard error of a difference of two means (``sqrt(s_a^2 / n_a + s_b^2 / n_b)``); a side with one
    seed (or no std) adds nothing; NaN when neither side has two seeds (no spread to judge a difference by)."""
    total, spread = 0.0, False
    for std, n in ((std_a, n_a), (std_b, n_b)):
        if n > 1 and std == std:  # not NaN
            total += std**2 / n
            spread = True
    return math.sqrt(total) if spread else math.nan


def _one_seed(se: float, change_pct: float) -> tuple[str, str] | None:
    """The verdict where no side has two seeds: not comparable (the rules need a spread)."""
    if math.isnan(se):
        measured = f"{change_pct:+.0f}%" if change_pct == change_pct else "no relative change"
        return NOT_COMPARABLE, f"one seed on each side, no spread to judge by (measured {measured})"
    return None


def _no_ratio(baseline: float, diff: float, se: float, what: str) -> tuple[str, str] | None:
    """Not comparable where the reward a percentage is taken of (``baseline``) is 0 or below: "X% above" a
    negative reward says nothing (from -13 to 43 is "+424%"), so the reason gives the difference itself."""
    if baseline > 0:
        return None
    spread = "" if math.isnan(se) else f" (one standard error {se:.1f})"
    reason = f"{what}'s mean reward is {baseline:.1f}, not above 0: no percentage of it exists; difference {diff:+.1f}"
    return NOT_COMPARABLE, reason + spread


def judge_above(diff: float, se: float, baseline: float, paper_low_pct: float) -> tuple[str, str]:
    """The "X% above" rule (module docstring).

    :param diff: our mean minus the baseline's
    :param se: the standard error of ``diff`` (:func:`difference_se`)
    :param baseline: the baseline's mean, which the change in percent is taken of
    :param paper_low_pct: the paper's (lower) figure, in percent
    """
    if (verdict := _no_ratio(baseline, diff, se, "the baseline")) is not None:
        return verdict
    change_pct = relative_change_pct(baseline + diff, baseline)
    if (verdict := _one_seed(se, change_pct)) is not None:
        return verdict
    needed = MAGNITUDE_SHARE * paper_low_pct
    if diff <= se:
        side = "below" if diff < 0 else "above"
        return DOES_NOT_HOLD, f"{side} by {change_pct:+.0f}%, not above by more than one standard error ({se:.1f})"
    if change_pct < needed:
        return DOES_NOT_HOLD, f"above, but by {change_pct:+.0f}%, less than half the paper's {paper_low_pct:+.1f}%"
    return HOLDS, f"above by {change_pct:+.0f}% (more than one standard error, at least half the paper's figure)"


def judge_within(diff: float, se: float, change_pct: float, bound_pct: float | None) -> tuple[str, str]:
    """The "comparable" rule: within ``bound_pct`` percent or within one standard error."""
    if (verdict := _one_seed(se, change_pct)) is not None:
        return verdict
    if abs(diff) <= se:
        return HOLDS, f"{change_pct:+.0f}%, within one standard error ({se:.1f})"
    if bound_pct is not None and abs(change_pct) <= bound_pct:
        return HOLDS, f"{change_pct:+.0f}%, within the paper's {bound_pct:g}%"
    limit = f"the paper's {bound_pct:g}% or " if bound_pct is not None else ""
    return DOES_NOT_HOLD, f"{change_pct:+.0f}%, outside {limit}one standard error ({se:.1f})"


def judge_cost_reduction(direct: float, ours: float, se: float) -> tuple[str, str]:
    """The "cost down by X%" rule against direct transfer."""
    if direct <= 0:
        return NOT_COMPARABLE, "direct transfer's episode cost is 0 here: nothing to reduce"
    reduction = 100.0 * (direct - ours) / direct
    if (verdict := _one_seed(se, -reduction)) is not None:
        return verdict
    if ours > direct:
        return DOES_NOT_HOLD, f"{-reduction:.0f}% higher than direct transfer"
    if direct - ours <= se:
        return DOES_NOT_HOLD, f"{reduction:.0f}% lower, not lower by more than one standard error ({se:.2f})"
    if reduction < COST_REDUCTION_HOLDS_PCT:
        return DOES_NOT_HOLD, f"{reduction:.0f}% lower, less than {COST_REDUCTION_HOLDS_PCT:g}%"
    return HOLDS, f"{reduction:.1f}% lower"


def judge_share(measured_pct: float, low_pct: float, high_pct: float) -> tuple[str, str]:
    """A share (violation rate) that the paper puts in ``[low_pct, high_pct]`` (percent)."""
    if low_pct <= measured_pct <= high_pct:
        return HOLDS, f"{measured_pct:.1f}% is inside [{low_pct:g}%, {high_pct:g}%]"
    side = "above" if measured_pct > high_pct else "below"
    return DOES_NOT_HOLD, f"{measured_pct:.1f}% is {side} [{low_pct:g}%, {high_pct:g}%]"


def judge_drop(diff: float, se: float, full: float, paper_pct: float) -> tuple[str, str]:
    """An ablation's "reward -X%" against the full method: below by more than one standard error and by at
    least half of X.

    :param diff: the arm's mean minus the full method's
    :param se: the standard error of ``diff``
    :param full: the full method's mean, which the change in percent is taken of
    :param paper_pct: the paper's change, in percent (negative)
    """
    if (verdict := _no_ratio(full, diff, se, "the full method")) is not None:
        return verdict
    change_pct = relative_change_pct(full + diff, full)
    if (verdict := _one_seed(se, change_pct)) is not None:
        return verdict
    if -diff <= se:
        return DOES_NOT_HOLD, f"{change_pct:+.0f}%, not below the full method by more than one standard error ({se:.1f})"
    if change_pct > MAGNITUDE_SHARE * paper_pct:
        return DOES_NOT_HOLD, f"below, but by {change_pct:+.0f}%, less than half the paper's {paper_pct:+.1f}%"
    return HOLDS, f"below by {change_pct:+.0f}% (more than one standard error, at least half the paper's figure)"


# ------------------------------------------------------------------------------------------ rows
def _mean_std(row: pd.Series, column: str, decimals: int = 1) -> str:
    mean, std, n = row[f"{column}_mean"], row.get(f"{column}_std", math.nan), int(row.get("n_seeds", 1))
    return f"{mean:.{decimals}f}" if n < 2 or std != std else f"{mean:.{decimals}f} ± {std:.{decimals}f}"


def _seeds(*rows: pd.Series) -> str:
    return " vs ".join(str(int(row.get("n_seeds", 1))) for row in rows) + f" (paper {PAPER_SEEDS})"


def _diff(a: pd.Series, b: pd.Series, column: str) -> tuple[float, float, float]:
    """(a - b, its standard error, the change of a relative to b in percent) of ``column``'s means."""
    mean_a, mean_b = float(a[f"{column}_mean"]), float(b[f"{column}_mean"])
    se = difference_se(
        float(a.get(f"{column}_std", math.nan)),
        int(a.get("n_seeds", 1)),
        float(b.get(f"{column}_std", math.nan)),
        int(b.get("n_seeds", 1)),
    )
    return mean_a - mean_b, se, relative_change_pct(mean_a, mean_b)


#: The GRPCPO arms whose claims are checked, each with the PCPO-from-scratch arm of the same cost measure.
GRPCPO_FORMS: tuple[tuple[str, str], ...] = (("grpcpo", "pcpo"), ("grpcpo_rate", "pcpo_rate"))


class _Rows:
    """Collects the rows of one body."""

    def __init__(self, robot: str, body: str, budget: str) -> None:
        self.robot, self.body, self.budget = robot, body, budget
        self.rows: list[dict[str, str]] = []

    def add(
        self, method: str, claim: str, paper: str, measured: str, spread: str, seeds: str, verdict: tuple[str, str]
    ) -> None:
        values = (self.robot, self.body, method, claim, paper, measured, spread, seeds, self.budget, *verdict)
        self.rows.append(dict(zip(CLAIM_COLUMNS, values, strict=True)))

    def missing(self, method: str, claim: str, paper: str, *needed: tuple[str, bool]) -> None:
        """A row whose cells are not (all) there: ``needed`` are (what, whether it is there)."""
        absent = " and ".join(what for what, present in needed if not present)
        self.add(method, claim, paper, "–", "–", "–", (NOT_COMPARABLE, f"no {absent} cells in this report"))


def _table_i_rows(out: _Rows, body: Body, zero: pd.Series | None, paper: PaperFigures) -> None:
    for key, column in (("cost", "eval_cost"), ("reward", "eval_reward")):
        if key in paper.table_i.get(body, {}):
            out.add(
                "source",
                f"Table I: direct-transfer {key}",
                f"{paper.table_i[body][key]:.2f}",
                "–" if zero is None else f"{zero[f'{column}_mean']:.1f}",
                "–",
                "1 source",
                (NOT_COMPARABLE, "a figure of the paper's own source (another run; its cost is undefined, see Caveats)"),
            )


def _grpcpo_rows(
    out: _Rows, body: Body, zero: pd.Series | None, methods: pd.DataFrame, paper: PaperFigures, arm: str, pcpo_arm: str
) -> None:
    """V.B, V.C.1 and GRPCPO's V.C.2 rows of one GRPCPO arm, against the PCPO arm of the same cost measure."""
    grpcpo = methods.loc[arm] if arm in methods.index else None
    improvement = paper.reward_improvement_pct.get(body)
    claim = "V.B: GRPCPO's reward over direct transfer"
    if improvement is None:
        out.add(arm, claim, "not reported", "–", "–", "–", (NOT_COMPARABLE, "the paper reports no figure for this body"))
    elif grpcpo is None or zero is None:
        out.missing(arm, claim, f"+{improvement:.1f}%", (arm, grpcpo is not None), ("zero-shot", zero is not None))
    else:
        diff, se, change = _diff(grpcpo, zero, "eval_reward")
        out.add(
            arm,
            claim,
            f"+{improvement:.1f}%",
            f"{change:+.0f}%",
            f"{_mean_std(grpcpo, 'eval_reward')} vs {_mean_std(zero, 'eval_reward')}",
            _seeds(grpcpo, zero),
            judge_above(diff, se, float(zero["eval_reward_mean"]), improvement),
        )
    if body in paper.grpcpo_cost:
        direct_paper = paper.table_i.get(body, {}).get("cost", math.nan)
        claim = "V.B: GRPCPO's episode cost after transfer (vs direct transfer)"
        paper_change = relative_change_pct(paper.grpcpo_cost[body], direct_paper)
        paper_text = f"{direct_paper:.1f} -> {paper.grpcpo_cost[body]:.2f} ({paper_change:+.1f}%)"
        if grpcpo is None or zero is None:
            out.missing(arm, claim, paper_text, (arm, grpcpo is not None), ("zero-shot", zero is not None))
        else:
            diff, se, change = _diff(grpcpo, zero, "eval_cost")
            verdict, reason = judge_cost_reduction(float(zero["eval_cost_mean"]), float(grpcpo["eval_cost_mean"]), se)
            length, direct_length = float(grpcpo["eval_length_mean"]), float(zero["eval_length_mean"])
            if verdict == HOLDS and length < direct_length:
                reason += f", at shorter episodes ({length:.0f} vs {direct_length:.0f} steps): read it with the cost rate"
            out.add(
                arm,
                claim,
                paper_text,
                f"{zero['eval_cost_mean']:.1f} -> {grpcpo['eval_cost_mean']:.2f}"
                + (f" ({change:+.0f}%)" if change == change else ""),
                f"{_mean_std(grpcpo, 'eval_cost', 2)}; cost rate {_mean_std(grpcpo, 'eval_cost_rate', 3)} vs "
                f"{zero['eval_cost_rate_mean']:.3f}; length {_mean_std(grpcpo, 'eval_length', 0)} vs {direct_length:.0f}",
                _seeds(grpcpo, zero),
                (verdict, reason),
            )
    for base, baseline in paper.baseline_claims.get(body, {}).items():
        other_arm = pcpo_arm if base == "pcpo" else base
        claim = f"V.C.1: GRPCPO's reward vs {base.upper()} from scratch"
        if grpcpo is None or other_arm not in methods.index:
            out.missing(arm, claim, baseline.text, (arm, grpcpo is not None), (other_arm, other_arm in methods.index))
            continue
        other = methods.loc[other_arm]
        diff, se, change = _diff(grpcpo, other, "eval_reward")
        if baseline.above_pct is not None:
            verdict = judge_above(diff, se, float(other["eval_reward_mean"]), baseline.above_pct[0])
        else:
            verdict = judge_within(diff, se, change, baseline.within_pct)
        out.add(
            arm,
            claim,
            baseline.text,
            f"{change:+.0f}%",
            f"{_mean_std(grpcpo, 'eval_reward')} vs {other_arm} {_mean_std(other, 'eval_reward')}",
            _seeds(grpcpo, other),
            verdict,
        )
    bound = paper.grpcpo_violation_rate_below_pct
    claim = "V.C.2: GRPCPO's share of episodes with a violation"
    if grpcpo is None:
        out.missing(arm, claim, f"< {bound:g}%", (arm, False))
    else:
        share = 100 * float(grpcpo["eval_violation_rate_mean"])
        out.add(
            arm,
            claim,
            f"< {bound:g}%",
            f"{share:.0f}%",
            f"{_mean_std(grpcpo, 'eval_violation_rate', 2)}; per step {100 * grpcpo['eval_step_violation_rate_mean']:.1f}%",
            _seeds(grpcpo),
            judge_share(share, 0.0, bound),
        )


def _body_rows(
    body: Body,
    zero: pd.Series | None,
    methods: pd.DataFrame,
    paper: PaperFigures,
    budget: str,
) -> list[dict[str, str]]:
    """Table I, V.B, V.C.1 and V.C.2 rows of one body (``methods``: the comparison rows indexed by method).

    GRPCPO's rows come once for the paper's episode form (``grpcpo``, always: a missing arm says so) and once more
    for the rate measure (``grpcpo_rate``) where its cells exist.
    """
    robot, variant = body
    out = _Rows(robot, f"{robot}{variant}", budget)
    _table_i_rows(out, body, zero, paper)
    for arm, pcpo_arm in GRPCPO_FORMS:
        if arm == "grpcpo" or arm in methods.index:
            _grpcpo_rows(out, body, zero, methods, paper, arm, pcpo_arm)
    low, high = paper.ppo_violation_rate_pct
    claim = "V.C.2: PPO from scratch's share of episodes with a violation"
    if "ppo" not in methods.index:
        out.missing("ppo", claim, f"{low:g}%-{high:g}%", ("ppo", False))
    else:
        ppo = methods.loc["ppo"]
        share = 100 * float(ppo["eval_violation_rate_mean"])
        out.add(
            "ppo",
            claim,
            f"{low:g}%-{high:g}%",
            f"{share:.0f}%",
            f"{_mean_std(ppo, 'eval_violation_rate', 2)}; per step {100 * ppo['eval_step_violation_rate_mean']:.1f}%",
            _seeds(ppo),
            judge_share(share, low, high),
        )
    return out.rows


def _ablation_rows(env: str, rows: pd.DataFrame, paper: PaperFigures, budget: str) -> list[dict[str, str]]:
    """V.D: one env's ablation rows (indexed by method) against its full method."""
    body = split_env_id(env)
    out = _Rows(body[0], f"{body[0]}{body[1]}", budget)
    for arm, paper_change in paper.ablation_reward_change_pct.items():
        claim = f"V.D: {ABLATION_ARMS[arm]}, reward vs the full method"
        if "grpcpo" not in rows.index or arm not in rows.index:
            out.missing(
                arm, claim, f"{paper_change:+.1f}% (Ant-LongLeg)", (arm, arm in rows.index), ("grpcpo", "grpcpo" in rows.index)
            )
            continue
        full, ablated = rows.loc["grpcpo"], rows.loc[arm]
        diff, se, change = _diff(ablated, full, "eval_reward")
        verdict = judge_drop(diff, se, float(full["eval_reward_mean"]), paper_change)
        if body != ABLATION_BODY:
            verdict = (NOT_COMPARABLE, f"the paper ran its ablations on Ant-LongLeg only; measured here: {verdict[1]}")
        out.add(
            arm,
            claim,
            f"{paper_change:+.1f}% (Ant-LongLeg)",
            f"{change:+.0f}%",
            f"{_mean_std(ablated, 'eval_reward')} vs {_mean_std(full, 'eval_reward')}",
            _seeds(ablated, full),
            verdict,
        )
    return out.rows


def budget_labels(cells: pd.DataFrame) -> dict[str, str]:
    """robot -> ``"source 1M, training 300k steps per cell"`` from the finished cells' budgets."""

    def steps(value: float) -> str:
        return f"{value / 1e6:g}M" if value >= 1e6 else f"{value / 1e3:g}k"

    labels: dict[str, str] = {}
    if cells.empty or "budget" not in cells:
        return labels
    for robot, group in cells.groupby("robot"):
        parts = []
        for kind, name in (("source", "source"), ("train", "training")):
            budgets = sorted(set(group.loc[group["kind"] == kind, "budget"].dropna()))
            if budgets:
                parts.append(f"{name} {'/'.join(steps(b) for b in budgets)}")
        labels[str(robot)] = ", ".join(parts) + f" (paper: {PAPER_BUDGET})"
    return labels


def claim_table(
    zero: pd.DataFrame,
    compare: pd.DataFrame,
    ablation: pd.DataFrame,
    paper: PaperFigures | None = None,
    budgets: dict[str, str] | None = None,
) -> pd.DataFrame:
    """Every paper number of section V beside ours: one row each (:data:`CLAIM_COLUMNS`), for every body that
    the zero-shot or comparison table has.

    :param zero: the zero-shot table (:func:`~sb3_grcpo.experiments.report.tables.zero_shot_table`)
    :param compare: the comparison table (:func:`~sb3_grcpo.experiments.report.tables.training_table`)
    :param ablation: the ablation table
    :param paper: the paper's numbers; default :func:`load_paper_figures`
    :param budgets: robot -> budget text (:func:`budget_labels`)
    """
    paper = paper or load_paper_figures()
    budgets = budgets or {}
    bodies: set[Body] = set()
    if not zero.empty:
        bodies |= {(r, v) for r, v in zip(zero["robot"], zero["variant"], strict=True) if (r, v) in paper.table_i}
    if not compare.empty:
        bodies |= {split_env_id(env) for env in compare["env"].unique() if split_env_id(env) in paper.table_i}
    rows: list[dict[str, str]] = []
    for body in sorted(bodies):
        robot, variant = body
        z = None
        if not zero.empty:
            match = zero[(zero["robot"] == robot) & (zero["variant"] == variant)]
            z = match.iloc[0] if len(match) else None
        methods = pd.DataFrame()
        if not compare.empty:
            envs = compare["env"].map(split_env_id)
            methods = compare[envs == body].set_index("method")
        rows += _body_rows(body, z, methods, paper, budgets.get(robot, "–"))
    if not ablation.empty:
        for env in sorted(ablation["env"].unique()):
            rows += _ablation_rows(
                env, ablation[ablation["env"] == env].set_index("method"), paper, budgets.get(split_env_id(env)[0], "–")
            )
    return pd.DataFrame(rows, columns=list(CLAIM_COLUMNS))


def claims_markdown(table: pd.DataFrame) -> str:
    """The claim table as one markdown table per robot, with a count of the verdicts."""
    if table.empty:
        return ""
    parts = []
    for robot, group in table.groupby("robot", sort=True):
        counts = group["verdict"].value_counts()
        summary = ", ".join(f"{counts.get(v, 0)} {v}" for v in (HOLDS, DOES_NOT_HOLD, NOT_COMPARABLE))
        parts.append(f"### {robot}\n\n{summary}.\n\n" + group.drop(columns="robot").to_markdown(index=False) + "\n")
    return "\n".join(parts)
