"""``sb3-grcpo``: the paper's evaluation (section V) as resumable stages on an Optuna grid.

Subcommands::

    sb3-grcpo source     # PPO sources on {Robot}Tilt-v4 (ppo.yml)
    sb3-grcpo zero-shot  # each source unchanged on every variant (Table I)
    sb3-grcpo compare    # PPO / PCPO from scratch, GRPCPO from the source (Fig. 2, 3)
    sb3-grcpo ablate     # the three ablations + PCPO at the reference quantile + the chain form (Fig. 4)
    sb3-grcpo measure    # the cost measures: GRPCPO / PCPO from the source with each, PCPO from scratch with the rate
    sb3-grcpo robust     # PCPO across seeds beside the unconstrained TRPO (HopperLongLeg-v4)
    sb3-grcpo velocity   # PCPO and PPOLag from scratch on Safety-Gymnasium's velocity tasks (HopperVelocity-v4)
    sb3-grcpo report     # tables (mean +- std over seeds), PNG curves, markdown beside the paper's numbers
    sb3-grcpo pipeline   # source -> zero-shot -> compare -> report at a small budget
    sb3-grcpo adopt      # start a results folder from another's sources (and zero-shot cells), not retrained
    sb3-grcpo study NAME # a study of benchmarks/results end to end: its stages, snapshot and reports (--list)
    sb3-grcpo export-source  # write a source that ships with the package as a zip of your own (sb3_grcpo.sources)

The studies (compare, ablate, measure, robust, velocity) are lists of arms (:mod:`sb3_grcpo.experiments.arms`); ``sb3-grcpo
study NAME`` runs a whole study of the results pages, whose stages are such commands
(:mod:`sb3_grcpo.experiments.studies`). Every
stage is a grid of cells (see :mod:`sb3_grcpo.experiments.cells`) run by ``--workers`` Optuna
workers on one study in ``--storage`` (default: a JournalFileStorage file in the results folder; an
RDB URL lets workers on other machines join). Finished cells are kept on disk and skipped.
"""

from __future__ import annotations

import argparse
import functools
import shlex
import sys
import time
from collections.abc import Sequence
from pathlib import Path

from sb3_grcpo import sources
from sb3_grcpo.envs.registration import SOURCE_VARIANT, env_id
from sb3_grcpo.experiments.arms import ARMS, DEPENDENT_ARMS, PAPER_COMPARE_METHODS, STUDIES, Study
from sb3_grcpo.experiments.cells import Cell, Experiment, is_finished, source_cell, source_dir, train_cell, zero_shot_cell
from sb3_grcpo.experiments.config import (
    TASK_ROBOTS,
    TASK_TARGETS,
    VARIANTS,
    check_methods,
    check_robots,
    check_seeds,
    check_variants,
    parse_overrides,
    task_env_id,
)
from sb3_grcpo.experiments.grid import run_grid, storage_spec
from sb3_grcpo.experiments.manifest import MANIFEST_FILE, adopt_cells, check_manifest, read_manifest
from sb3_grcpo.experiments.models import check_cell_budget
from sb3_grcpo.experiments.run import quiet_warnings, run_cell
from sb3_grcpo.experiments.studies import (
    PARTS,
    STUDY_PLANS,
    StudyPlan,
    drop_training_logs,
    logs_needed,
    snapshot_cells,
    snapshot_of,
    study_plan,
)

#: The pipeline's defaults: measured to finish in about 15 min on 2 busy cores (see the README).
PIPELINE_SOURCE_BUDGET = 150_000
PIPELINE_BUDGET = 50_000


def _common(
    parser: argparse.ArgumentParser,
    budget: int | None,
    budget_help: str,
    variants: tuple[str, ...] = VARIANTS,
    workers: int = 1,
    eval_freq: int = 10_000,
    eval_episodes: int = 10,
    final_eval_episodes: int = 50,
    results_dir: str = "runs/evaluation",
    task: str = "transfer",
) -> None:
    parser.add_argument("--budget", type=int, default=budget, help=budget_help)
    parser.add_argument(
        "--robots", nargs="+", default=["Hopper"], help=f"robots ({' '.join(TASK_ROBOTS[task])}); default Hopper"
    )
    what = "target bodies" if task == "transfer" else "tasks"
    parser.add_argument(
        "--variants",
        nargs="+",
        default=list(variants),
        help=f"{what} ({' '.join(TASK_TARGETS[task])}); default {' '.join(variants)}",
    )
    parser.add_argument("--seeds", nargs="+", type=int, default=[0], help="seeds; default 0 (the paper: 0 1 2 3 4)")
    parser.add_argument("--results-dir", default=results_dir, help=f"cells and manifest live here; default {results_dir}")
    parser.add_argument(
        "--workers", type=int, default=workers, help=f"local Optuna worker processes on the stage's study; default {workers}"
    )
    parser.add_argument(
        "--storage",
        default=None,
        help="Optuna storage: an RDB URL, or a journal file path (default <results-dir>/optuna.journal)",
    )
    parser.add_argument(
        "--override",
        action="append",
        default=[],
        metavar="[ALGO:]KEY=VALUE",
        help="hyperparameter on top of hyperparams/*.yml, e.g. n_steps=256 or ppo:batch_size=32 (repeatable)",
    )
    parser.add_argument(
        "--eval-freq", type=int, default=eval_freq, help=f"steps between deterministic evaluations; default {eval_freq}"
    )
    parser.add_argument(
        "--eval-episodes", type=int, default=eval_episodes, help=f"episodes per periodic evaluation; default {eval_episodes}"
    )
    parser.add_argument(
        "--final-eval-episodes",
        type=int,
        default=final_eval_episodes,
        help=f"episodes of the final / zero-shot evaluation; default {final_eval_episodes} (the paper: 50)",
    )
    parser.add_argument(
        "--source-seed", type=int, default=0, help="the source seed the transfer methods start from; default 0"
    )
    parser.add_argument(
        "--hyperparams",
        default=None,
        metavar="DIR",
        help="a folder of your own ppo.yml / pcpo.yml / grpcpo.yml: each file there replaces the package's (as the "
        "zoo's -conf); default: the package's files",
    )


#: One line per study command.
STUDY_HELP: dict[str, str] = {
    "compare": "PPO / PCPO from scratch and GRPCPO from the source, per variant and seed",
    "ablate": "ablations on one variant (default HopperLongLeg-v4)",
    "measure": "the cost measures (episode cost vs cost per step) per variant and seed",
    "robust": "PCPO across seeds beside the unconstrained TRPO with the same settings (default HopperLongLeg-v4)",
    "velocity": "PCPO and PPOLag from scratch on Safety-Gymnasium's velocity tasks, per robot and seed (HopperVelocity-v4)",
}


def _study_description(study: Study) -> str:
    """The arms of a study, one line each, for its ``--help``."""
    lines = "; ".join(f"{name}: {text}" for name, text in study.describe().items())
    notes = (
        f" The package's defaults use the rate measure; the paper's episode form: {' '.join(PAPER_COMPARE_METHODS)}."
        if study.name == "compare"
        else ""
    )
    return (
        f"{STUDY_HELP[study.name]}. Arms: {lines}.{notes} Arms share their cells across studies; an arm whose limit is "
        "a GRPCPO cell's reference quantile runs after that cell."
    )


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="sb3-grcpo", description=__doc__.split("\n\n")[0])
    sub = parser.add_subparsers(dest="command", required=True)

    p = sub.add_parser("source", help="train PPO sources on {Robot}Tilt-v4")
    _common(p, 1_000_000, "steps per source; default 1000000 (the paper)")

    p = sub.add_parser("zero-shot", help="evaluate each source unchanged on every variant (Table I)")
    _common(p, None, "unused (zero-shot trains nothing)")

    for study in STUDIES.values():
        p = sub.add_parser(study.name, help=STUDY_HELP[study.name], description=_study_description(study))
        variants = " ".join(study.default_variants)
        _common(
            p,
            1_000_000,
            "steps per training cell; default 1000000 (the paper)",
            variants=study.default_variants,
            task=study.task,
        )
        p.add_argument(
            "--arms",
            *(["--methods"] if study.name == "compare" else []),
            dest="arms",
            nargs="+",
            default=list(study.default_arms),
            help=f"any of {' '.join(study.runnable_arms)}; default {' '.join(study.default_arms)} (on {variants})",
        )

    p = sub.add_parser("report", help="tables, PNG learning curves and a markdown report from the finished cells")
    _common(p, None, "unused (the report reads what finished)")
    p.add_argument("--out", default=None, help="where the report goes; default <results-dir>/report")
    p.add_argument(
        "--add-results-dir",
        action="append",
        default=[],
        metavar="DIR",
        help="another results folder (repeatable): a robot's cells come from the last folder holding one of them",
    )
    p.add_argument(
        "--clips",
        choices=["mp4", "gif"],
        default=None,
        help="also a short clip per body (the source next to GRPCPO) in <out>/clips; needs MUJOCO_GL=egl headless",
    )

    p = sub.add_parser(
        "adopt",
        help="start --results-dir from the source and zero-shot cells of another folder (of any version)",
    )
    p.add_argument("--from", dest="adopt_from", required=True, metavar="DIR", help="the results folder of the sources")
    p.add_argument("--results-dir", required=True, help="the new results folder (must not hold a run)")
    p.add_argument(
        "--override",
        action="append",
        default=None,
        metavar="[ALGO:]KEY=VALUE",
        help="the new folder's overrides, as its commands will give them: PPO's must be the sources', the others' are "
        "added to the folder's",
    )

    p = sub.add_parser(
        "export-source",
        help="write a PPO source that ships with the package: OUT (the zip) and OUT's stem/vecnormalize.pkl",
        description="Write a PPO source that ships with the package (sb3_grcpo.sources) as OUT, the policy zip, and "
        "<OUT without .zip>/vecnormalize.pkl, its VecNormalize statistics: GRPCPO.load_source(OUT) loads both.",
    )
    p.add_argument("env_id", choices=sources.available(), help="the env the source was trained on")
    p.add_argument("-o", "--out", required=True, help="the zip to write, e.g. ppo_hopper.zip")

    p = sub.add_parser(
        "study",
        help="run a study of benchmarks/results end to end: its stages, its snapshot and its reports",
        description="Run a study of benchmarks/results (sb3_grcpo.experiments.studies) from the repository's root: its "
        "stages in its results folder (resumable: finished cells are skipped), then the snapshot of the finished cells "
        "in its output folder, then its reports from the snapshot alone. --part snapshot starts at the snapshot, "
        "--part report writes only the reports (from the committed snapshot).",
    )
    p.add_argument("name", nargs="?", default=None, help="the study (sb3-grcpo study --list names them)")
    p.add_argument("--list", action="store_true", help="list the studies and exit (also without a name)")
    p.add_argument(
        "--part",
        choices=PARTS,
        default="all",
        help="all (default), snapshot (then the reports), report, or drop-logs (a study with logs_at: its snapshot's "
        "training logs removed, the commit it names holds them)",
    )
    p.add_argument("--workers", type=int, default=1, help="local Optuna worker processes per stage; default 1")
    p.add_argument(
        "--seeds", nargs="+", type=int, default=None, help="the seeds of every training stage; default: each stage's own"
    )
    p.add_argument("--results-dir", default=None, help="the results folder; default the study's (runs/NAME)")
    p.add_argument("--out", default=None, help="the output folder of the snapshot and the reports; default the study's")
    p.add_argument(
        "--storage",
        default=None,
        help="Optuna storage of the stages: an RDB URL, or a journal file path (default <results-dir>/optuna.journal)",
    )
    p.add_argument("--dry-run", action="store_true", help="print the commands the study runs, run none")

    p = sub.add_parser("pipeline", help="source -> zero-shot -> compare -> report at a small budget")
    _common(
        p,
        PIPELINE_BUDGET,
        f"steps per compare cell; default {PIPELINE_BUDGET}",
        workers=2,
        eval_episodes=3,
        final_eval_episodes=20,
        results_dir="runs/pipeline",
    )
    p.add_argument(
        "--source-budget",
        type=int,
        default=PIPELINE_SOURCE_BUDGET,
        help=f"steps of the source; default {PIPELINE_SOURCE_BUDGET}",
    )
    p.add_argument("--out", default=None, help="where the report goes; default <results-dir>/report")
    return parser


def _experiment(args: argparse.Namespace, budget: int | None) -> Experiment:
    for name in ("eval_freq", "eval_episodes", "final_eval_episodes"):
        if getattr(args, name) < 1:
            raise ValueError(f"--{name.replace('_', '-')} must be >= 1, got {getattr(args, name)}.")
    if budget is not None and budget < 1:
        raise ValueError(f"--budget must be a positive number of steps, got {budget}.")
    return Experiment(
        results_dir=str(Path(args.results_dir)),
        budget=int(budget or 0),
        overrides=parse_overrides(args.override),
        eval_freq=args.eval_freq,
        eval_episodes=args.eval_episodes,
        final_eval_episodes=args.final_eval_episodes,
        source_seed=args.source_seed,
        hyperparams_dir=args.hyperparams,
    )


def _by_seed(cells: list[Cell]) -> dict[int, list[Cell]]:
    """The cells grouped by seed, in the order the seeds first appear."""
    groups: dict[int, list[Cell]] = {}
    for cell in cells:
        groups.setdefault(cell.seed, []).append(cell)
    return groups


def configure_process() -> None:
    """One torch thread per process (workers run side by side) and no v4 notice: in the command and in
    every spawned grid worker."""
    import torch

    torch.set_num_threads(1)
    quiet_warnings()


def _run_stage(stage: str, experiment: Experiment, cells: list[Cell], args: argparse.Namespace) -> None:
    done = [c for c in cells if is_finished(experiment, c)]
    print(
        f"[{stage}] {len(cells)} cells, {len(done)} finished (skipped), {len(cells) - len(done)} to run, "
        f"workers={args.workers}",
        flush=True,
    )
    start = time.time()
    run_grid(
        stage,
        [c.id for c in cells],
        storage_spec(args.storage, experiment.root),
        functools.partial(run_cell, experiment),
        functools.partial(is_finished, experiment),
        workers=args.workers,
        setup=configure_process,
    )
    missing = [c.id for c in cells if not is_finished(experiment, c)]
    if missing:
        raise RuntimeError(f"[{stage}] cells without a result after the run: {missing}; rerun the command to resume them.")
    print(f"[{stage}] done in {time.time() - start:.0f} s", flush=True)


def cmd_source(args: argparse.Namespace, experiment: Experiment | None = None) -> list[Cell]:
    robots, seeds = check_robots(args.robots), check_seeds(args.seeds)
    experiment = experiment or _experiment(args, args.budget)
    for robot in robots:
        check_cell_budget(experiment, env_id(robot, SOURCE_VARIANT), source_cell(robot, 0).method)
    check_manifest(experiment, "source")
    cells = [source_cell(robot, seed) for robot in robots for seed in seeds]
    _run_stage("source", experiment, cells, args)
    return cells


def cmd_zero_shot(args: argparse.Namespace, experiment: Experiment | None = None) -> list[Cell]:
    robots, variants = check_robots(args.robots), check_variants(args.variants)
    experiment = experiment or _experiment(args, None)
    check_manifest(experiment, None)
    for robot in robots:
        source_dir(experiment, robot)
    cells = [zero_shot_cell(env_id(robot, v), experiment.source_seed) for robot in robots for v in [SOURCE_VARIANT, *variants]]
    _run_stage("zero-shot", experiment, cells, args)
    return cells


def _train_cells(args: argparse.Namespace, experiment: Experiment, methods: list[str], task: str = "transfer") -> list[Cell]:
    robots, variants = check_robots(args.robots, task), check_variants(args.variants, task)
    seeds = check_seeds(args.seeds)
    envs = [task_env_id(robot, v) for robot in robots for v in variants]
    for env in envs:
        for method in methods:
            check_cell_budget(experiment, env, method)
    if any(ARMS[m].from_source for m in methods):
        for robot in robots:
            source_dir(experiment, robot)
    check_manifest(experiment, "train")
    return [train_cell(env, m, s) for env in envs for m in methods for s in seeds]


def cmd_study(args: argparse.Namespace, experiment: Experiment | None = None) -> list[Cell]:
    """``sb3-grcpo compare|ablate|measure|robust``: :func:`run_study` of the study the command names."""
    return run_study(STUDIES[args.command], args, experiment or _experiment(args, args.budget))


def run_study(study: Study, args: argparse.Namespace, experiment: Experiment) -> list[Cell]:
    """Run ``args.arms`` of ``study`` one seed at a time (one Optuna study each, so that a stage stopped early has
    every arm of the first seeds rather than a random subset of cells); an arm of :data:`DEPENDENT_ARMS` (PCPO at
    the reference quantile) runs in a second stage after the GRPCPO cell it takes its limit from (added to the
    first stage when not asked for)."""
    what = {"compare": "method", "ablate": "ablation arm", "measure": "cost-measure arm"}.get(study.name, f"{study.name} arm")
    arms = check_methods(args.arms, study.runnable_arms, what=what)
    needed = [DEPENDENT_ARMS[a] for a in arms if a in DEPENDENT_ARMS]
    first = list(dict.fromkeys([a for a in arms if a not in DEPENDENT_ARMS] + needed))
    second = [a for a in arms if a in DEPENDENT_ARMS]
    cells = _train_cells(args, experiment, first + second, study.task)
    for seed, seed_cells in _by_seed(cells).items():
        _run_stage(f"{study.name}-seed{seed}", experiment, [c for c in seed_cells if c.method in first], args)
        dependent = [c for c in seed_cells if c.method in second]
        if dependent:
            _run_stage(f"{study.name}-dependent-seed{seed}", experiment, dependent, args)
    return cells


def cmd_report(args: argparse.Namespace, experiment: Experiment | None = None) -> Path:
    from sb3_grcpo.experiments.report import write_report
    from sb3_grcpo.experiments.report.summary import terminal_summary

    experiment = experiment or _experiment(args, None)
    out = Path(args.out) if args.out else experiment.root / "report"
    roots = [experiment.root, *(Path(d) for d in getattr(args, "add_results_dir", []))]
    path = write_report(roots, out, clips=getattr(args, "clips", None))
    print(terminal_summary(path), flush=True)
    return path


def cmd_adopt(args: argparse.Namespace) -> Path:
    """``sb3-grcpo adopt``: :func:`~sb3_grcpo.experiments.manifest.adopt_cells`."""
    overrides = None if args.override is None else parse_overrides(args.override)
    adopt_cells(Path(args.adopt_from), Path(args.results_dir), overrides)
    print(f"[adopt] {args.results_dir}: the sources of {args.adopt_from}", flush=True)
    return Path(args.results_dir)


def cmd_export_source(args: argparse.Namespace) -> Path:
    """``sb3-grcpo export-source``: :func:`~sb3_grcpo.sources.export`."""
    model, statistics = sources.export(args.env_id, args.out)
    print(f"[export-source] {args.env_id}: {model} and {statistics} (GRPCPO.load_source({str(model)!r}))", flush=True)
    return model


def cmd_pipeline(args: argparse.Namespace) -> Path:
    if args.source_budget is None or args.budget is None:
        raise ValueError("pipeline needs --budget and --source-budget.")
    source_experiment = _experiment(args, args.source_budget)
    cmd_source(args, source_experiment)
    cmd_zero_shot(args, _experiment(args, None))
    train_experiment = _experiment(args, args.budget)
    args.arms = list(STUDIES["compare"].default_arms)
    run_study(STUDIES["compare"], args, train_experiment)
    return cmd_report(args)  # ends with the comparison's summary and where the full table is


def list_studies() -> str:
    """The studies of :data:`~sb3_grcpo.experiments.studies.STUDY_PLANS`, three lines each: the name; the snapshot
    folder (the output folder for a study of other studies' snapshots) with the package version that made the
    committed snapshot, where the checkout has it; what the study measures."""
    lines = []
    for plan in STUDY_PLANS.values():
        manifest = read_manifest(plan.snapshot_dir()) if plan.stages else None
        made = f" [committed cells: sb3-grcpo {manifest.get('version')}]" if manifest else ""
        made = made if plan.committed else " [not run yet: no committed cells]"
        where = plan.snapshot_dir() if plan.stages else Path(plan.output)
        lines.append(f"{plan.name}\n    {where}{made}\n    {plan.description}")
    return "\n".join(lines)


def _study_steps(plan: StudyPlan, args: argparse.Namespace) -> list[tuple[str, list[str]]]:
    """The steps of ``sb3-grcpo study`` for ``plan`` and ``args.part``, in order, each as (kind, arguments): "adopt"
    and "stage" and "report" (a runner command's arguments), "snapshot" ([results folder, snapshot folder]), or an
    extra report's kind ([its index in :attr:`~sb3_grcpo.experiments.studies.StudyPlan.extras`, where it goes]). The
    snapshots and reports are named by absolute paths (a report that reads several snapshots writes their paths into
    its text)."""
    out = Path(args.out if args.out is not None else plan.output).resolve()
    results = Path(args.results_dir or plan.results_dir)
    steps: list[tuple[str, list[str]]] = []
    if plan.stages and args.part == "all":
        if plan.sources_from is not None and read_manifest(results) is None:
            steps.append(
                (
                    "adopt",
                    [
                        "adopt",
                        "--from",
                        str(snapshot_of(plan, plan.sources_from)),
                        "--results-dir",
                        str(results),
                        *(item for override in plan.overrides for item in ("--override", override)),
                    ],
                )
            )
        protocol = plan.protocol(results, args.workers, args.storage)
        steps += [("stage", [*stage.argv(args.seeds), *protocol]) for stage in plan.stages]
    if plan.stages and args.part in ("all", "snapshot"):
        steps.append(("snapshot", [str(results), str(plan.snapshot_dir(out))]))
    for report in plan.reports:
        roots = [str(snapshot_of(plan, study, out).resolve()) for study in report.snapshots]
        argv = ["report", "--results-dir", roots[0], *(a for root in roots[1:] for a in ("--add-results-dir", root))]
        steps.append(("report", [*argv, "--out", str(out / report.out)]))
    steps += [(extra.kind, [str(index), str(out / extra.out)]) for index, extra in enumerate(plan.extras)]
    return steps


def _snapshots_exist(plan: StudyPlan, folders: list[Path]) -> None:
    """:raises FileNotFoundError: naming the snapshots of ``folders`` that are not there, and how to make them"""
    missing = [str(folder) for folder in folders if not folder.is_dir()]
    if missing:
        raise FileNotFoundError(
            f"[{plan.name}] no snapshot at {', '.join(missing)}: run `sb3-grcpo study {plan.name} --part snapshot` "
            "(or the study that makes it) from the repository's root, or pass --out."
        )


def _write_extra(plan: StudyPlan, index: int, out: Path, args: argparse.Namespace) -> None:
    """Write ``plan.extras[index]`` to ``out`` from its snapshots."""
    extra = plan.extras[index]
    labelled = [(s.label, snapshot_of(plan, s.study, args.out).resolve(), s.arms) for s in extra.snapshots]
    _snapshots_exist(plan, [folder for _, folder, _ in labelled])
    if extra.kind == "activity":
        from sb3_grcpo.experiments.report.activity import write_activity

        summary = write_activity([(label, folder) for label, folder, _ in labelled], out)
        written = str(out / "summary.md") if not summary.empty else "nothing (no constrained cell with a progress.csv)"
    else:
        from sb3_grcpo.experiments.report.enforcement import write_enforcement_tally

        write_enforcement_tally([(label, folder, list(arms) or None) for label, folder, arms in labelled], out)
        written = str(out)
    print(f"[{plan.name}] {extra.kind}: {written}", flush=True)


def cmd_study_plan(args: argparse.Namespace) -> StudyPlan | None:
    """``sb3-grcpo study NAME``: the steps of :func:`_study_steps`, each as its own command does it (``adopt``, the
    stage commands, :func:`~sb3_grcpo.experiments.studies.snapshot_cells`, ``report``, the extra reports), or printed
    with ``--dry-run``; ``--list`` (or no name) lists the studies.

    :return: the study, None for the list
    """
    if args.list or args.name is None:
        print(list_studies(), flush=True)
        return None
    plan = study_plan(args.name)
    if not plan.stages and (args.seeds is not None or args.results_dir is not None):
        raise ValueError(
            f"Study {plan.name!r} runs no stages (it reads other studies' snapshots): --seeds and --results-dir do not apply."
        )
    if args.workers < 1:
        raise ValueError(f"--workers must be >= 1, got {args.workers}.")
    if args.part == "drop-logs":
        removed = [] if args.dry_run else drop_training_logs(plan, args.out)
        verb = "would remove the training logs of" if args.dry_run else f"removed {len(removed)} training logs from"
        print(f"[{plan.name}] {verb} {plan.snapshot_dir(args.out)} (kept at commit {plan.logs_at})", flush=True)
        return plan
    # (the other parts write the snapshot first, from a results folder that holds the logs)
    if args.part == "report" and not args.dry_run and (why := logs_needed(plan, args.out)) is not None:
        raise FileNotFoundError(f"[{plan.name}] the reports cannot be rebuilt: {why}.")
    for kind, argv in _study_steps(plan, args):
        if args.dry_run:
            text = {"snapshot": f"snapshot {argv[0]} -> {argv[1]}"}.get(kind, f"{kind} -> {argv[-1]}")
            print(shlex.join(["sb3-grcpo", *argv]) if kind in ("adopt", "stage", "report") else text, flush=True)
        elif kind == "snapshot":
            results, dest = Path(argv[0]), Path(argv[1])
            if not (results / MANIFEST_FILE).is_file():
                raise FileNotFoundError(
                    f"[{plan.name}] no results folder {results} (no {MANIFEST_FILE}) to snapshot: run `sb3-grcpo study "
                    f"{plan.name}` first, or pass --results-dir."
                )
            written = snapshot_cells(results, dest, plan.snapshot_kinds)
            print(f"[{plan.name}] snapshot: {len(written)} files in {dest}", flush=True)
        elif kind in ("adopt", "stage", "report"):
            if kind == "report":
                _snapshots_exist(plan, [Path(argv[i + 1]) for i, a in enumerate(argv) if a.endswith("results-dir")])
            command = build_parser().parse_args(argv)
            COMMANDS[command.command](command)
        else:
            _write_extra(plan, int(argv[0]), Path(argv[1]), args)
    return plan


COMMANDS = {
    "source": cmd_source,
    "zero-shot": cmd_zero_shot,
    **{name: cmd_study for name in STUDIES},
    "report": cmd_report,
    "pipeline": cmd_pipeline,
    "adopt": cmd_adopt,
    "export-source": cmd_export_source,
    "study": cmd_study_plan,
}


def main(argv: Sequence[str] | None = None) -> int:
    configure_process()
    args = build_parser().parse_args(argv)
    try:
        COMMANDS[args.command](args)
    except (ValueError, TypeError, FileNotFoundError) as error:
        print(f"sb3-grcpo {args.command}: error: {error}", file=sys.stderr)
        return 2
    return 0


if __name__ == "__main__":
    sys.exit(main())
