"""The studies of benchmarks/results as data (sb3_grcpo.experiments.studies) and ``sb3-grcpo study``: every entry
names arms that run, its committed folders exist, the list and a bad name, the commands a study runs, and its report
part rebuilding the committed report from a copy of its cells."""

from __future__ import annotations

import shutil
import subprocess
from pathlib import Path

import pytest

from sb3_grcpo.experiments.arms import ARMS, STUDIES
from sb3_grcpo.experiments.cli import main
from sb3_grcpo.experiments.config import parse_overrides
from sb3_grcpo.experiments.studies import STAGE_COMMANDS, STUDY_PLANS, Stage, StudyPlan, snapshot_of, study_plan

REPO = Path(__file__).resolve().parents[1]
IN_CHECKOUT = (REPO / ".git").exists() and (REPO / "benchmarks/results").is_dir()


def test_every_study_runs_arms_that_exist_and_are_not_retired():
    for plan in STUDY_PLANS.values():
        assert plan.results_dir == f"runs/{plan.name}" and parse_overrides(list(plan.overrides)) is not None
        for stage in plan.stages:
            assert stage.command in STAGE_COMMANDS
            if stage.trains:
                arms = stage.arms or STUDIES[stage.command].default_arms
                assert set(arms) <= set(STUDIES[stage.command].runnable_arms), (plan.name, stage)
                assert all(ARMS[arm].retired_in is None for arm in arms), (plan.name, stage)
        for extra in plan.extras:  # an extra report may count a retired arm's committed cells
            assert all(arm in ARMS for snapshot in extra.snapshots for arm in snapshot.arms)
        for name in plan.references():
            assert STUDY_PLANS[name].stages, (plan.name, name)


def test_a_stage_refuses_a_retired_or_foreign_arm_and_a_study_without_stages_has_no_report():
    with pytest.raises(ValueError, match="retired in 0.2.0"):
        Stage("robust", ("Hopper",), ("LongLeg",), (0,), 1000, ("pcpo_rate_every_violation",))
    with pytest.raises(ValueError, match="none of its arms"):
        Stage("compare", ("Hopper",), ("LongLeg",), (0,), 1000, ("grpcpo_chain",))
    with pytest.raises(ValueError, match="not a runner command"):
        Stage("train", ("Hopper",), ("LongLeg",), (0,), 1000)
    with pytest.raises(ValueError, match="takes no budget"):
        Stage("zero-shot", ("Hopper",), ("LongLeg",), budget=1000)
    with pytest.raises(ValueError, match="runs no stages"):
        StudyPlan("empty", "nothing", "benchmarks/results")


@pytest.mark.skipif(not IN_CHECKOUT, reason="not a checkout: the committed studies are not here")
def test_every_study_has_its_committed_output_folder_snapshot_and_reports():
    for plan in STUDY_PLANS.values():
        output = REPO / plan.output
        if not plan.committed:  # not run yet: nothing of it is committed until its cells are
            assert not (REPO / plan.snapshot_dir()).exists(), f"{plan.name}: mark the study committed=True"
            continue
        assert output.is_dir(), plan.name
        if plan.stages:
            assert (REPO / plan.snapshot_dir() / "manifest.json").is_file(), plan.name
        for report in plan.reports:
            assert (output / report.out / "report.md").is_file(), (plan.name, report.out)
        for extra in plan.extras:
            assert (output / extra.out).exists(), (plan.name, extra.out)


def test_study_list_names_every_study(capsys):
    for argv in (["study", "--list"], ["study"]):
        assert main(argv) == 0
        listing = capsys.readouterr().out
        assert all(f"{name}\n" in listing for name in STUDY_PLANS), listing


def test_a_bad_study_name_is_an_error_naming_the_studies(capsys):
    assert main(["study", "evaluaton"]) == 2
    error = capsys.readouterr().err
    assert "Unknown study 'evaluaton'" in error and all(name in error for name in STUDY_PLANS) and "--list" in error
    with pytest.raises(ValueError, match="use one of evaluation"):
        study_plan("evaluaton")


def test_a_dry_run_prints_the_adoption_the_stages_with_their_protocol_the_snapshot_and_the_reports(tmp_path, capsys):
    results = tmp_path / "cost"
    assert main(["study", "cost_measure", "--dry-run", "--seeds", "0", "--workers", "2", "--results-dir", str(results)]) == 0
    lines = capsys.readouterr().out.splitlines()
    assert lines[0] == f"sb3-grcpo adopt --from benchmarks/results/evaluation/cells --results-dir {results}"
    protocol = f"--results-dir {results} --workers 2 --eval-freq 10000 --eval-episodes 5 --final-eval-episodes 50"
    assert lines[1] == f"sb3-grcpo measure --robots Hopper --variants LongLeg ShortLeg --seeds 0 --budget 150000 {protocol}"
    assert lines[2].startswith("sb3-grcpo measure --robots Walker2d --variants LongLeg --seeds 0 ")
    out = (Path.cwd() / "benchmarks/results/cost_measure").resolve()
    assert lines[3] == f"snapshot {results} -> {out / 'cells'}"
    assert lines[4] == f"sb3-grcpo report --results-dir {out / 'cells'} --out {out}" and len(lines) == 5
    # the zoo settings' overrides, quoted as a shell takes them; a report part runs no stage
    assert main(["study", "ant_zoo_settings", "--dry-run"]) == 0
    assert "--override 'ppo:policy_kwargs=dict(net_arch=dict(pi=[64, 64], vf=[64, 64]))'" in capsys.readouterr().out
    assert main(["study", "paper_budget", "--dry-run", "--part", "report", "--out", str(tmp_path)]) == 0
    reports = capsys.readouterr().out.splitlines()
    evaluation = (Path.cwd() / "benchmarks/results/evaluation/cells").resolve()
    assert reports == [
        f"sb3-grcpo report --results-dir {tmp_path / 'cells_paper_budget'} --out {tmp_path / 'paper_budget'}",
        f"sb3-grcpo report --results-dir {evaluation} --add-results-dir {tmp_path / 'cells_paper_budget'} "
        f"--out {tmp_path / 'combined'}",
    ]


def test_a_study_without_stages_refuses_seeds_and_a_missing_snapshot_is_named(tmp_path, capsys):
    assert main(["study", "enforcement_tally", "--seeds", "0"]) == 2
    assert "runs no stages" in capsys.readouterr().err
    assert main(["study", "cost_measure_floor", "--part", "snapshot", "--results-dir", str(tmp_path / "none")]) == 2
    assert "to snapshot" in capsys.readouterr().err
    assert main(["study", "cost_measure_floor", "--part", "report", "--out", str(tmp_path / "out")]) == 2
    assert "no snapshot at" in capsys.readouterr().err


@pytest.mark.skipif(not IN_CHECKOUT, reason="not a checkout: the committed studies are not here")
def test_the_report_part_rebuilds_a_committed_report_byte_for_byte(tmp_path):
    plan = study_plan("cost_measure_floor")
    out = tmp_path / "floor"
    shutil.copytree(REPO / plan.snapshot_dir(), snapshot_of(plan, None, out))
    assert main(["study", plan.name, "--part", "report", "--out", str(out)]) == 0
    committed = subprocess.run(
        ["git", "ls-files", f"{plan.output}/report"], cwd=REPO, capture_output=True, text=True, check=True
    ).stdout.split()
    assert len(committed) >= 5
    for path in committed:
        name = Path(path).relative_to(plan.output)
        assert (out / name).read_bytes() == (REPO / path).read_bytes(), name


def test_a_study_with_adopted_sources_snapshots_its_training_cells_only():
    assert study_plan("ant_zoo_default").snapshot_kinds == ("train",)
    assert set(study_plan("evaluation").snapshot_kinds) == {"source", "zero-shot", "train"}


@pytest.mark.skipif(not IN_CHECKOUT, reason="not a checkout: the committed studies are not here")
def test_a_study_whose_logs_went_to_history_keeps_its_numbers_and_the_commit_holds_the_logs():
    from sb3_grcpo.experiments.studies import training_logs

    dropped = [plan for plan in STUDY_PLANS.values() if plan.logs_at]
    assert dropped
    for plan in dropped:
        snapshot = REPO / plan.snapshot_dir()
        assert not training_logs(snapshot), plan.name
        results = sorted(snapshot.glob("train/*/*/seed*/result.json"))
        assert results and all((path.parent / "eval.csv.xz").is_file() for path in results), plan.name
        tracked = subprocess.run(
            ["git", "ls-tree", "-r", "--name-only", plan.logs_at, str(plan.snapshot_dir())],
            cwd=REPO,
            capture_output=True,
            text=True,
            check=True,
        ).stdout.split()
        held = [path for path in tracked if Path(path).name in ("train_episodes.csv.xz", "progress.csv.xz")]
        assert len(held) == 2 * len(results), plan.name  # each cell's two logs, at the commit the plan names


def test_dropping_logs_keeps_the_evaluations_and_a_report_without_them_names_the_commit(tmp_path, capsys):
    from sb3_grcpo.experiments.studies import drop_training_logs, logs_needed, training_logs

    plan = StudyPlan("logged", "a study", "out", (Stage("compare", ("Hopper",), ("LongLeg",), (0,), 1000),), logs_at="abc1234")
    cell = tmp_path / "cells/train/HopperLongLeg-v4/ppo/seed0"
    cell.mkdir(parents=True)
    for name in ("eval.csv.xz", "train_episodes.csv.xz", "progress.csv.xz", "result.json"):
        (cell / name).write_text("x")
    assert logs_needed(plan, tmp_path) is None
    assert [path.name for path in drop_training_logs(plan, tmp_path)] == ["progress.csv.xz", "train_episodes.csv.xz"]
    assert sorted(path.name for path in cell.iterdir()) == ["eval.csv.xz", "result.json"]
    assert not training_logs(tmp_path / "cells")
    assert "git checkout abc1234 -- out/cells" in logs_needed(plan, tmp_path)
    with pytest.raises(ValueError, match="keeps its training logs"):
        drop_training_logs(study_plan("cost_measure_floor"), tmp_path)
    with pytest.raises(ValueError, match="hex id"):
        StudyPlan("bad", "a study", "out", plan.stages, logs_at="HEAD")
    if IN_CHECKOUT:  # the committed study whose logs went to history: its report part says where they are
        assert main(["study", "cost_measure", "--part", "report", "--out", str(tmp_path / "cost_measure")]) == 2
        assert "no snapshot at" in capsys.readouterr().err  # a copy elsewhere: its snapshot is named first
        shutil.copytree(REPO / study_plan("cost_measure").snapshot_dir(), tmp_path / "cost_measure/cells")
        assert main(["study", "cost_measure", "--part", "report", "--out", str(tmp_path / "cost_measure")]) == 2
        assert f"git checkout {study_plan('cost_measure').logs_at}" in capsys.readouterr().err
