"""The report's claim table: one row per paper number, with a verdict by documented rules."""

from __future__ import annotations

import math
from pathlib import Path

import pandas as pd
import pytest

from sb3_grcpo.experiments.report.claims import (
    DOES_NOT_HOLD,
    HOLDS,
    NOT_COMPARABLE,
    BaselineClaim,
    budget_labels,
    claim_table,
    claims_markdown,
    difference_se,
    judge_above,
    judge_cost_reduction,
    judge_drop,
    judge_share,
    judge_within,
    load_paper_figures,
    relative_change_pct,
)


def _row(reward: float, cost: float = 5.0, n: int = 3, reward_std: float = 10.0, **extra: float) -> dict[str, float]:
    values = {"reward": reward, "cost": cost, "cost_rate": cost / 500, "length": 500.0, "violation_rate": 0.5}
    row: dict[str, float] = {"n_seeds": n}
    for prefix in ("eval", "train"):
        for name, value in values.items():
            row[f"{prefix}_{name}_mean"] = value
            row[f"{prefix}_{name}_std"] = reward_std if name == "reward" else 0.0
    row["eval_step_violation_rate_mean"] = 0.01
    return {**row, **extra}


def test_standard_error_and_relative_change():
    assert difference_se(3.0, 3, 4.0, 4) == pytest.approx(math.sqrt(9 / 3 + 16 / 4))
    assert difference_se(3.0, 1, 4.0, 4) == pytest.approx(2.0)  # one seed adds nothing
    assert math.isnan(difference_se(3.0, 1, 4.0, 1))  # and with one seed on each side there is no spread
    for judge, third in ((judge_above, 100.0), (judge_within, 50.0), (judge_drop, 100.0)):
        verdict, reason = judge(50.0, math.nan, third, 10.0)
        assert verdict == NOT_COMPARABLE and "one seed on each side" in reason and "+50%" in reason
    assert judge_cost_reduction(100.0, 5.0, math.nan)[0] == NOT_COMPARABLE
    assert relative_change_pct(150.0, 100.0) == 50.0 and relative_change_pct(-50.0, -100.0) == 50.0
    assert math.isnan(relative_change_pct(1.0, 0.0))


def test_an_above_claim_needs_the_direction_beyond_noise_and_half_the_magnitude():
    assert judge_above(60.0, 10.0, 100.0, 59.2)[0] == HOLDS
    assert judge_above(30.0, 10.0, 100.0, 59.2)[0] == HOLDS  # half of 59.2 reached
    verdict, reason = judge_above(20.0, 10.0, 100.0, 59.2)
    assert verdict == DOES_NOT_HOLD and "less than half" in reason
    verdict, reason = judge_above(60.0, 80.0, 100.0, 59.2)
    assert verdict == DOES_NOT_HOLD and "standard error" in reason
    assert judge_above(-5.0, 1.0, 100.0, 10.0)[0] == DOES_NOT_HOLD
    assert judge_above(1.0, 0.0, 0.0, 10.0)[0] == NOT_COMPARABLE


def test_no_percentage_is_taken_of_a_reward_at_or_below_zero():
    # from -13 to 43: far above by the difference, "+424%" as a ratio, which says nothing
    verdict, reason = judge_above(56.0, 10.0, -13.0, 27.2)
    assert verdict == NOT_COMPARABLE
    assert "-13.0, not above 0" in reason and "difference +56.0" in reason and "standard error 10.0" in reason
    assert judge_above(56.0, math.nan, -13.0, 27.2)[0] == NOT_COMPARABLE
    verdict, reason = judge_drop(-20.0, 5.0, -3.0, -49.9)
    assert verdict == NOT_COMPARABLE and "the full method's mean reward is -3.0" in reason
    assert judge_drop(-20.0, 5.0, 0.0, -49.9)[0] == NOT_COMPARABLE
    assert judge_drop(-20.0, 5.0, 40.0, -49.9)[0] == HOLDS  # the same drop from a positive reward: -50%


def test_comparable_claims_cost_reductions_shares_and_ablation_drops():
    assert judge_within(10.0, 20.0, 8.0, 3.0)[0] == HOLDS  # within noise
    assert judge_within(10.0, 1.0, 2.0, 3.0)[0] == HOLDS  # within the paper's 3%
    assert judge_within(10.0, 1.0, 8.0, 3.0)[0] == DOES_NOT_HOLD
    assert judge_within(10.0, 1.0, 8.0, None)[0] == DOES_NOT_HOLD
    assert judge_cost_reduction(100.0, 5.0, 1.0)[0] == HOLDS
    assert judge_cost_reduction(100.0, 50.0, 1.0)[0] == DOES_NOT_HOLD
    assert judge_cost_reduction(100.0, 5.0, 200.0)[0] == DOES_NOT_HOLD
    assert "higher" in judge_cost_reduction(10.0, 50.0, 1.0)[1]
    assert judge_cost_reduction(0.0, 5.0, 1.0)[0] == NOT_COMPARABLE
    assert judge_share(0.5, 0.0, 1.0)[0] == HOLDS and judge_share(20.0, 12.3, 28.7)[0] == HOLDS
    assert judge_share(80.0, 12.3, 28.7)[0] == DOES_NOT_HOLD
    assert judge_drop(-50.0, 10.0, 100.0, -49.9)[0] == HOLDS
    assert judge_drop(-10.0, 1.0, 100.0, -49.9)[0] == DOES_NOT_HOLD
    assert judge_drop(40.0, 1.0, 100.0, -49.9)[0] == DOES_NOT_HOLD


def test_every_paper_number_of_a_body_gets_its_own_row():
    zero = pd.DataFrame(
        [
            {"robot": "Ant", "variant": "LongLeg", **_row(300.0, cost=80.0, n=1)},
            {"robot": "Walker2d", "variant": "LongLeg", **_row(50.0, n=1)},
        ]
    )
    compare = pd.DataFrame(
        [
            {"env": "AntLongLeg-v4", "method": m, **_row(r, cost=c)}
            for m, r, c in (("ppo", 1000.0, 90.0), ("pcpo", 1500.0, 9.0), ("grpcpo", 1700.0, 1.0))
        ]
        + [{"env": "Walker2dLongLeg-v4", "method": "grpcpo", **_row(100.0)}]
    )
    ablation = pd.DataFrame(
        [{"env": "AntLongLeg-v4", "method": m, **_row(r)} for m, r in (("grpcpo", 1700.0), ("grpcpo_no_risk_net", 800.0))]
    )
    table = claim_table(zero, compare, ablation, budgets={"Ant": "source 1M, training 300k"})
    ant = table[(table["body"] == "AntLongLeg") & ~table["claim"].str.startswith("V.D")].set_index("claim")
    # Table I (2), V.B (2), V.C.1 (2), V.C.2 (2)
    assert len(ant) == 8 and set(ant["budget"]) == {"source 1M, training 300k"}
    assert (ant.loc[ant.index.str.startswith("Table I"), "verdict"] == NOT_COMPARABLE).all()
    assert ant.loc["V.B: GRPCPO's reward over direct transfer", "verdict"] == DOES_NOT_HOLD  # +467%, the paper +2264%
    assert ant.loc["V.B: GRPCPO's reward over direct transfer", "measured"] == "+467%"
    assert ant.loc["V.B: GRPCPO's episode cost after transfer (vs direct transfer)", "verdict"] == HOLDS
    assert ant.loc["V.C.1: GRPCPO's reward vs PPO from scratch", "verdict"] == HOLDS  # +70% vs 59.2%-62.4%
    assert ant.loc["V.C.1: GRPCPO's reward vs PCPO from scratch", "verdict"] == DOES_NOT_HOLD  # +13% < 27.2% / 2
    assert ant.loc["V.C.1: GRPCPO's reward vs PCPO from scratch", "seeds"] == "3 vs 3 (paper 5)"
    assert ant.loc["V.C.2: GRPCPO's share of episodes with a violation", "verdict"] == DOES_NOT_HOLD
    ablated = table[table["claim"].str.startswith("V.D")].set_index("claim")
    assert len(ablated) == 3  # one row per paper ablation, the missing arms say so
    assert ablated["verdict"].tolist() == [HOLDS, NOT_COMPARABLE, NOT_COMPARABLE]
    assert "no grpcpo_fixed_threshold cells in this report" == ablated["reason"].iloc[1]
    walker = table[table["body"] == "Walker2dLongLeg"].set_index("claim")
    assert walker.loc["V.B: GRPCPO's reward over direct transfer", "paper"] == "not reported"
    assert walker.loc["V.C.1: GRPCPO's reward vs PPO from scratch", "verdict"] == NOT_COMPARABLE
    assert walker.loc["V.C.1: GRPCPO's reward vs PPO from scratch", "reason"] == "no ppo cells in this report"
    assert "Hopper" not in set(table["robot"]) and "nan" not in table.to_string()
    text = claims_markdown(table)
    assert "### Ant" in text and "### Walker2d" in text and "| verdict" in text


def test_a_comparable_claim_and_a_cost_met_by_shorter_episodes():
    zero = pd.DataFrame([{"robot": "Hopper", "variant": "ShortLeg", **_row(1000.0, cost=100.0, n=1)}])
    grpcpo = _row(2000.0, cost=2.0, eval_length_mean=100.0)
    compare = pd.DataFrame(
        [
            {"env": "HopperShortLeg-v4", "method": "grpcpo", **grpcpo},
            {"env": "HopperShortLeg-v4", "method": "ppo", **_row(2010.0)},
        ]
    )
    table = claim_table(zero, compare, pd.DataFrame()).set_index("claim")
    assert set(table["method"]) == {"source", "grpcpo", "ppo"}  # no grpcpo_rate cells: no rows of that form
    assert table.loc["V.C.1: GRPCPO's reward vs PPO from scratch", "verdict"] == HOLDS  # -0.5%: comparable
    cost = table.loc["V.B: GRPCPO's episode cost after transfer (vs direct transfer)"]
    assert cost["verdict"] == HOLDS and "shorter episodes (100 vs 500 steps)" in cost["reason"]


def test_budget_labels_come_from_the_cells():
    cells = pd.DataFrame(
        [
            {"robot": "Ant", "kind": "source", "budget": 1_000_000},
            {"robot": "Ant", "kind": "train", "budget": 300_000},
            {"robot": "Ant", "kind": "zero-shot", "budget": math.nan},
        ]
    )
    assert budget_labels(cells) == {"Ant": "source 1M, training 300k (paper: 1M steps per run)"}


def test_the_papers_figures_are_read_from_the_shipped_data_file():
    paper = load_paper_figures()
    assert paper.table_i[("Hopper", "ShortLeg")] == {"cost": 155.90, "reward": 999.56}
    assert paper.grpcpo_cost[("Walker2d", "LongLeg")] == 0.825 and ("Walker2d", "LongLeg") not in paper.reward_improvement_pct
    bodies = {
        (robot, variant) for robot in ("Ant", "HalfCheetah", "Hopper", "Walker2d") for variant in ("ShortLeg", "LongLeg")
    }
    assert set(paper.table_i) == set(paper.grpcpo_cost) == set(paper.baseline_claims) == bodies
    assert all(set(methods) == {"ppo", "pcpo"} for methods in paper.baseline_claims.values())
    assert paper.baseline_claims[("Ant", "LongLeg")]["ppo"] == BaselineClaim(
        "59.2%-62.4% above PPO from scratch", (59.2, 62.4)
    )
    assert paper.baseline_claims[("Hopper", "LongLeg")]["ppo"].within_pct == 3.0
    assert list(paper.ablation_reward_change_pct) == ["grpcpo_no_risk_net", "grpcpo_fixed_threshold", "grpcpo_random_init"]
    assert paper.ppo_violation_rate_pct == (12.3, 28.7) and len(paper.errata) == 2
    # the claims quote whatever the data file says
    text = Path(__file__).parents[1].joinpath("sb3_grcpo/experiments/report/paper_figures.yml").read_text()
    changed = load_paper_figures(text.replace("[12.3, 28.7]", "[10, 20.5]"))
    compare = pd.DataFrame([{"env": "HopperLongLeg-v4", "method": "ppo", **_row(100.0)}])
    table = claim_table(pd.DataFrame(), compare, pd.DataFrame(), changed).set_index("claim")
    assert table.loc["V.C.2: PPO from scratch's share of episodes with a violation", "paper"] == "10%-20.5%"


def test_a_report_of_several_folders_takes_each_robot_from_one_folder(tmp_path):
    import json

    from sb3_grcpo.experiments.report import robot_results

    def cell(root: Path, cell_id: str) -> None:
        folder = root / cell_id
        folder.mkdir(parents=True)
        (folder / "result.json").write_text(json.dumps({"env": cell_id.split("/")[1], "id": f"{root.name}/{cell_id}"}))

    old, new = tmp_path / "old", tmp_path / "new"
    for cell_id in (
        "source/HopperTilt-v4/ppo/seed0",
        "source/Walker2dTilt-v4/ppo/seed0",
        "train/Walker2dLongLeg-v4/pcpo/seed1",
    ):
        cell(old, cell_id)
    for cell_id in ("source/Walker2dTilt-v4/ppo/seed0", "source/AntTilt-v4/ppo/seed0"):
        cell(new, cell_id)
    results, owner = robot_results([old, new])
    assert owner == {"Hopper": old, "Walker2d": new, "Ant": new}
    # the old folder's Walker2d cells go with its old source, not mixed with the new one
    assert sorted(r["id"] for r in results) == [
        "new/source/AntTilt-v4/ppo/seed0",
        "new/source/Walker2dTilt-v4/ppo/seed0",
        "old/source/HopperTilt-v4/ppo/seed0",
    ]


def test_the_rate_form_is_judged_against_pcpo_with_the_same_measure():
    zero = pd.DataFrame([{"robot": "HalfCheetah", "variant": "LongLeg", **_row(1000.0, cost=100.0, n=1)}])
    rows = [("ppo", 1000.0), ("pcpo", 3000.0), ("pcpo_rate", 1500.0), ("grpcpo", 1600.0), ("grpcpo_rate", 2000.0)]
    compare = pd.DataFrame([{"env": "HalfCheetahLongLeg-v4", "method": m, **_row(r)} for m, r in rows])
    table = claim_table(zero, compare, pd.DataFrame())
    vs_pcpo = table[table["claim"] == "V.C.1: GRPCPO's reward vs PCPO from scratch"].set_index("method")
    assert vs_pcpo.loc["grpcpo", "measured"] == "-47%" and vs_pcpo.loc["grpcpo", "verdict"] == DOES_NOT_HOLD
    assert vs_pcpo.loc["grpcpo_rate", "measured"] == "+33%" and vs_pcpo.loc["grpcpo_rate", "verdict"] == HOLDS
    assert "vs pcpo_rate 1500.0" in vs_pcpo.loc["grpcpo_rate", "spread"]
    # every GRPCPO claim once per form: V.B (2), V.C.1 (2), V.C.2 (1)
    assert (table["method"] == "grpcpo").sum() == (table["method"] == "grpcpo_rate").sum() == 5
