"""The comparison's terminal summary (what ``sb3-grcpo report`` and ``pipeline`` print): it fits 100 columns,
its numbers are the report's, and its verdict compares them."""

from pathlib import Path

import pandas as pd
import pytest

from sb3_grcpo.experiments.report.summary import TERMINAL_WIDTH, terminal_summary
from sb3_grcpo.experiments.report.tables import format_number

EVALUATION = Path(__file__).resolve().parents[1] / "benchmarks" / "results" / "evaluation"
#: The committed reports: the Hopper/Walker2d cells' and the one over every committed folder.
COMMITTED_REPORTS = [EVALUATION / "report.md", EVALUATION / "combined" / "report.md"]
CLAIM = "GRPCPO above PPO and PCPO on reward at a cost within its limit"


@pytest.mark.parametrize("report", COMMITTED_REPORTS, ids=lambda p: p.parent.name)
def test_the_committed_reports_summary_fits_100_columns_and_shows_the_tables_numbers(report):
    lines = terminal_summary(report).splitlines()
    assert lines[-2:] == [f"Report: {report}", f"Full table: {report.parent / 'compare_table.md'}"]
    assert max(len(line) for line in lines[:-2]) <= TERMINAL_WIDTH
    table = pd.read_csv(report.parent / "compare_table.csv")
    for _, row in table.iterrows():
        shown = [line.split() for line in lines if line.split()[:2] == [row["env"], row["method"]]]
        assert len(shown) == 1
        assert shown[0][2:5] == [
            format_number(row["eval_reward_mean"], 1),
            format_number(row["eval_cost_mean"], 2),
            format_number(row["eval_cost_rate_mean"], 3),
        ]
        assert shown[0][7:] == [format_number(row["eval_length_mean"], 1), str(row["n_seeds"])]
    n_grpcpo = int(table["method"].str.startswith("grpcpo").sum())
    assert any(line.startswith(CLAIM) and f"of {n_grpcpo} GRPCPO rows" in line for line in lines)


def comparison(tmp_path: Path, rows: list[dict]) -> list[str]:
    """The summary of a report folder whose comparison table holds ``rows`` (on one body)."""
    columns = {"env": "HopperLongLeg-v4", "n_seeds": 2, "eval_cost_mean": 1.0, "eval_length_mean": 500.0}
    pd.DataFrame([{**columns, **row} for row in rows]).to_csv(tmp_path / "compare_table.csv", index=False)
    return terminal_summary(tmp_path / "report.md").splitlines()


def table_rows(lines: list[str]) -> dict[str, list[str]]:
    """method -> the cells of its row in the summary's table."""
    return {line.split()[1]: line.split() for line in lines if line.startswith("HopperLongLeg-v4")}


PPO = {"method": "ppo", "eval_reward_mean": 1000.0, "eval_cost_rate_mean": 0.30}
PCPO = {"method": "pcpo_rate", "eval_reward_mean": 1500.0, "eval_cost_rate_mean": 0.02, "cost_rate_limit": 0.025}


def test_the_verdict_says_the_claim_holds_when_the_numbers_say_so(tmp_path):
    grpcpo = {"method": "grpcpo_rate", "eval_reward_mean": 2000.0, "eval_cost_rate_mean": 0.05, "cost_limit_final": 0.08}
    lines = comparison(tmp_path, [PPO, PCPO, grpcpo])
    assert f"{CLAIM}: holds for 1 of 1 GRPCPO rows:" in lines
    assert "  HopperLongLeg-v4 grpcpo_rate: above ppo and pcpo_rate on reward; cost within its limit" in lines
    rows = table_rows(lines)
    assert rows["ppo"][5:7] == ["none", "–"]
    assert rows["pcpo_rate"][5:7] == ["0.025/step", "yes"]
    assert rows["grpcpo_rate"][5:7] == ["0.080/step", "yes"]


def test_the_verdict_says_what_does_not_hold(tmp_path):
    grpcpo = {"method": "grpcpo_rate", "eval_reward_mean": 1200.0, "eval_cost_rate_mean": 0.09, "cost_limit_final": 0.08}
    lines = comparison(tmp_path, [PPO, PCPO, grpcpo])
    assert f"{CLAIM}: holds for 0 of 1 GRPCPO rows:" in lines
    assert "  HopperLongLeg-v4 grpcpo_rate: above ppo, below pcpo_rate on reward; cost above its limit" in lines
    # the episode measure's GRPCPO is measured against the episode measure's PCPO, and its limit is an episode cost
    episode = {"method": "grpcpo", "eval_reward_mean": 2000.0, "eval_cost_mean": 30.0, "cost_limit_final": 25.0}
    lines = comparison(tmp_path, [PPO, PCPO, episode])
    assert "  HopperLongLeg-v4 grpcpo: above ppo on reward, no pcpo row; cost above its limit" in lines
    assert table_rows(lines)["grpcpo"][5:7] == ["25.00/ep", "no"]


def test_without_comparison_cells_the_summary_says_so(tmp_path):
    lines = terminal_summary(tmp_path / "report.md").splitlines()
    assert lines[0].startswith("No comparison cell has finished") and lines[-1] == f"Report: {tmp_path / 'report.md'}"
