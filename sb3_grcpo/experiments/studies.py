"""The studies of the results pages as data: what each runs, where its cells and reports go (``sb3-grcpo study NAME``).

A :class:`StudyPlan` is one study under ``benchmarks/results/``: the runner commands (:class:`Stage`: ``source``,
``zero-shot``, or one of the arm lists of :data:`~sb3_grcpo.experiments.arms.STUDIES`) that make its cells in one
results folder, with one evaluation protocol and one set of hyperparameter overrides; the study whose committed
snapshot its PPO sources are adopted from (``sb3-grcpo adopt``), so they are not trained again; its output folder,
where its snapshot (:attr:`StudyPlan.cells`) and its reports (:class:`Report`) go; and the extra reports written
beside the runner's (:class:`Extra`: the constraint's activity, the enforcement tally). :data:`STUDY_PLANS` holds
them by name.

``sb3-grcpo study NAME`` runs the stages (resumable: finished cells are skipped, as each stage command does),
snapshots the finished cells (:func:`snapshot_cells`, the one rule every study's snapshot follows) and writes the
reports from the snapshot alone; ``--part snapshot`` and ``--part report`` start at those steps. A plan describes
how this version of the package makes the cells: a results folder is not resumed across package versions, so a run
trains this version's update in a new folder, and the committed snapshots (whose manifests name the version that made
them) stay as they are. Paths of a plan are relative to the repository's root, where the command runs.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from types import MappingProxyType

from sb3_grcpo.common.source import VEC_NORMALIZE_FILE
from sb3_grcpo.experiments.arms import ARMS, STUDIES
from sb3_grcpo.experiments.cells import CELL_KINDS, MODEL_FILE, RESULT_FILE
from sb3_grcpo.experiments.config import check_robots, check_variants, parse_overrides
from sb3_grcpo.experiments.files import (
    CELL_CSV_FILES,
    COMPRESSED_SUFFIX,
    TRAINING_LOG_FILES,
    compact_json,
    copy_compressed,
    write_bytes_atomic,
)
from sb3_grcpo.experiments.manifest import MANIFEST_FILE

#: The runner commands a stage can be: the PPO sources, their zero-shot evaluation, and the arm lists.
STAGE_COMMANDS: tuple[str, ...] = ("source", "zero-shot", *STUDIES)
#: What ``--part`` starts at: everything, the snapshot (then the reports), or the reports alone; or "drop-logs", which
#: removes the training logs of a study with :attr:`StudyPlan.logs_at` from its snapshot.
PARTS: tuple[str, ...] = ("all", "snapshot", "report", "drop-logs")
#: The kinds of :class:`Extra` report.
EXTRA_KINDS: tuple[str, ...] = ("activity", "enforcement_tally")


@dataclass(frozen=True)
class Stage:
    """One runner command of a study: ``sb3-grcpo {command} --robots ... [--variants ...] [--seeds ...] [--budget N]
    [--arms ...]``, with the study's protocol and results folder.

    :param command: "source", "zero-shot", or an arm list of :data:`~sb3_grcpo.experiments.arms.STUDIES`
        ("compare", "ablate", "measure", "robust", "velocity")
    :param robots: the robots
    :param variants: the targets (zero-shot and training stages): target bodies, or "Velocity" for the velocity
        stage
    :param seeds: the seeds (source and training stages; ``sb3-grcpo study --seeds`` replaces a training stage's)
    :param budget: steps per cell (source and training stages)
    :param arms: the arms a training stage runs, each runnable (not retired); empty: the command's default arms
    """

    command: str
    robots: tuple[str, ...]
    variants: tuple[str, ...] = ()
    seeds: tuple[int, ...] = (0,)
    budget: int | None = None
    arms: tuple[str, ...] = ()

    def __post_init__(self) -> None:
        if self.command not in STAGE_COMMANDS:
            raise ValueError(f"Stage {self.command!r}: not a runner command, use one of {list(STAGE_COMMANDS)}.")
        task = STUDIES[self.command].task if self.command in STUDIES else "transfer"
        check_robots(list(self.robots), task)
        if self.command != "source":
            check_variants(list(self.variants), task)
        elif self.variants:
            raise ValueError("A source stage trains on the stock body: it takes no variants.")
        if self.command == "zero-shot":
            if self.budget is not None or self.arms:
                raise ValueError("A zero-shot stage trains nothing: it takes no budget and no arms.")
            return
        if self.budget is None or self.budget < 1 or not self.seeds:
            raise ValueError(f"Stage {self.command!r}: give a positive budget and at least one seed.")
        if self.arms and not self.trains:
            raise ValueError(f"Only a training stage ({', '.join(STUDIES)}) takes arms.")
        for name in self.arms:
            if name not in STUDIES[self.command].arms:
                raise ValueError(f"Stage {self.command!r}: {name!r} is none of its arms {list(STUDIES[self.command].arms)}.")
            if ARMS[name].retired_in is not None:
                raise ValueError(
                    f"Stage {self.command!r}: the arm {name!r} was retired in {ARMS[name].retired_in}; a stage runs "
                    f"only {list(STUDIES[self.command].runnable_arms)}."
                )

    @property
    def trains(self) -> bool:
        """Whether the stage trains cells of an arm list (``train/`` cells; ``--seeds`` replaces its seeds)."""
        return self.command in STUDIES

    def argv(self, seeds: Sequence[int] | None = None) -> list[str]:
        """The stage command's own arguments (the study adds its protocol and results folder).

        :param seeds: the seeds of a training stage in place of :attr:`seeds` (None: its own)
        """
        argv = [self.command, "--robots", *self.robots]
        if self.command != "source":
            argv += ["--variants", *self.variants]
        if self.command == "zero-shot":
            return argv
        chosen = seeds if seeds is not None and self.trains else self.seeds
        argv += ["--seeds", *(str(seed) for seed in chosen), "--budget", str(self.budget)]
        return argv + (["--arms", *self.arms] if self.arms else [])


@dataclass(frozen=True)
class Report:
    """One ``sb3-grcpo report`` of a study's snapshot (and of other studies' snapshots beside it).

    :param out: where it goes, relative to the study's output folder ("." the folder itself)
    :param snapshots: the snapshots it reads, in ``--results-dir`` / ``--add-results-dir`` order (a robot's cells come
        from the last one holding any): None for the study's own, else the name of the study whose snapshot it is
    """

    out: str = "report"
    snapshots: tuple[str | None, ...] = (None,)


@dataclass(frozen=True)
class Snapshot:
    """A snapshot an :class:`Extra` report reads, with the label of its rows.

    :param label: the label (the ``results`` column of the activity tables, the ``study`` column of the tally)
    :param study: the study whose snapshot it is; None: the study's own
    :param arms: the arms that count (the tally; empty: all)
    """

    label: str
    study: str | None = None
    arms: tuple[str, ...] = ()


@dataclass(frozen=True)
class Extra:
    """A report beside the runner's, from snapshots.

    :param kind: "activity": how often each constrained cell's constraint was violated and projected
        (:func:`~sb3_grcpo.experiments.report.activity.write_activity`: ``cells.csv`` and ``summary.csv|md`` in the
        folder ``out``); "enforcement_tally": the cells within their own limits and the violated updates left
        unprojected, per snapshot (:func:`~sb3_grcpo.experiments.report.enforcement.write_enforcement_tally`: the CSV
        file ``out``)
    :param out: relative to the study's output folder
    :param snapshots: what it reads
    """

    kind: str
    out: str
    snapshots: tuple[Snapshot, ...]

    def __post_init__(self) -> None:
        if self.kind not in EXTRA_KINDS:
            raise ValueError(f"Extra report {self.kind!r}: use one of {list(EXTRA_KINDS)}.")
        unknown = [arm for snapshot in self.snapshots for arm in snapshot.arms if arm not in ARMS]
        if unknown or not self.snapshots:
            raise ValueError(f"Extra report {self.kind!r}: give snapshots, with arms of ARMS (unknown: {unknown}).")


@dataclass(frozen=True)
class StudyPlan:
    """One study of ``benchmarks/results/``, run by ``sb3-grcpo study {name}``.

    :param name: the study's name (the command's argument)
    :param description: what it measures, in one line (``sb3-grcpo study --list``)
    :param output: its output folder, relative to the repository's root (``benchmarks/results/...``)
    :param stages: the runner commands that make its cells, in order (none: a study of other studies' snapshots)
    :param eval_freq: steps between periodic deterministic evaluations
    :param eval_episodes: episodes per periodic evaluation
    :param final_eval_episodes: episodes of the final and zero-shot evaluations
    :param overrides: ``--override [ALGO:]KEY=VALUE`` items on top of the hyperparameter files (recorded in the
        results folder's manifest)
    :param sources_from: the study whose committed snapshot's sources (and zero-shot cells) start the results folder
        (``sb3-grcpo adopt``), None: the stages train their own
    :param results_dir: the results folder; default ``runs/{name}``
    :param cells: its snapshot, relative to :attr:`output`
    :param reports: the runner's reports of the snapshot
    :param extras: the reports written after them
    :param committed: whether its snapshot and reports are committed under :attr:`output`; False for a study whose
        cells have not been run yet (its results page says so, and how its tables will be made)
    :param logs_at: "" while its snapshot holds its training cells' logs (:data:`~sb3_grcpo.experiments.files.\
TRAINING_LOG_FILES`); else the commit whose tree still holds them. A study whose cells a later study remade keeps its
        reports and its cells' ``result.json`` and ``eval.csv.xz`` in the tree and its training logs in the
        repository's history, so that the committed results stay small (``--part drop-logs`` removes them; its reports,
        made with them, are not rebuilt without them)
    """

    name: str
    description: str
    output: str
    stages: tuple[Stage, ...] = ()
    eval_freq: int = 10_000
    eval_episodes: int = 5
    final_eval_episodes: int = 50
    overrides: tuple[str, ...] = ()
    sources_from: str | None = None
    results_dir: str = ""
    cells: str = "cells"
    reports: tuple[Report, ...] = (Report(),)
    extras: tuple[Extra, ...] = ()
    committed: bool = True
    logs_at: str = ""

    def __post_init__(self) -> None:
        if self.logs_at and not (7 <= len(self.logs_at) <= 40 and all(c in "0123456789abcdef" for c in self.logs_at)):
            raise ValueError(f"Study {self.name!r}: logs_at must be a commit's hex id, got {self.logs_at!r}.")
        if not self.results_dir:
            object.__setattr__(self, "results_dir", f"runs/{self.name}")
        parse_overrides(list(self.overrides))
        if not self.stages and (self.sources_from or self.reports):
            raise ValueError(f"Study {self.name!r} runs no stages: it has no snapshot to adopt into or report on.")

    def protocol(self, results_dir: str | Path, workers: int, storage: str | None = None) -> list[str]:
        """The arguments every stage of the study shares: the results folder, the workers, the evaluation protocol
        and the overrides.

        :param results_dir: the results folder
        :param workers: local Optuna workers per stage
        :param storage: the Optuna storage (None: the results folder's journal file)
        """
        argv = ["--results-dir", str(results_dir), "--workers", str(workers), "--eval-freq", str(self.eval_freq)]
        argv += ["--eval-episodes", str(self.eval_episodes), "--final-eval-episodes", str(self.final_eval_episodes)]
        argv += [item for override in self.overrides for item in ("--override", override)]
        return argv + (["--storage", storage] if storage else [])

    def snapshot_dir(self, out: str | Path | None = None) -> Path:
        """Where the study's snapshot is: :attr:`cells` in ``out`` (default :attr:`output`)."""
        return Path(out if out is not None else self.output) / self.cells

    @property
    def snapshot_kinds(self) -> tuple[str, ...]:
        """The kinds of cell its snapshot keeps: its training cells only when its sources are adopted (its sources
        and zero-shot cells are those of the snapshot they came from), else every kind."""
        return ("train",) if self.sources_from else CELL_KINDS

    def report_snapshots(self) -> list[str | None]:
        """The snapshots its reports and extras read, each once: None for its own, else the study whose it is."""
        named = [*(s for r in self.reports for s in r.snapshots), *(s.study for e in self.extras for s in e.snapshots)]
        return list(dict.fromkeys(named))

    def references(self) -> list[str]:
        """The other studies this one reads: its sources' study and the snapshots of its reports and extras."""
        named = [self.sources_from, *self.report_snapshots()]
        return [name for name in dict.fromkeys(named) if name is not None]


def _plans(*plans: StudyPlan) -> Mapping[str, StudyPlan]:
    """The plans by name, each reference to another study checked."""
    by_name = {plan.name: plan for plan in plans}
    for plan in plans:
        missing = [name for name in plan.references() if name not in by_name or not by_name[name].stages]
        if missing:
            raise ValueError(f"Study {plan.name!r} reads the snapshots of {missing}, which are no studies with stages.")
    return MappingProxyType(by_name)


_EVALUATION = "benchmarks/results/evaluation"
_COST_MEASURE = "benchmarks/results/cost_measure"
_ROBUSTNESS = "benchmarks/results/robustness"
_UPDATE_DEFAULT = "benchmarks/results/update_default"
#: The RL Zoo's Ant-v4 PPO entry (SB3's defaults: [64, 64] networks, GAE lambda 0.95), over ppo.yml.
ANT_ZOO_OVERRIDES: tuple[str, ...] = (
    "ppo:gae_lambda=0.95",
    "ppo:policy_kwargs=dict(net_arch=dict(pi=[64, 64], vf=[64, 64]))",
)
#: The RL Zoo's tuned HalfCheetah-v4 PPO entry, verbatim, over ppo.yml.
HALFCHEETAH_ZOO_OVERRIDES: tuple[str, ...] = (
    "ppo:n_steps=512",
    "ppo:batch_size=64",
    "ppo:gamma=0.98",
    "ppo:learning_rate=2.0633e-05",
    "ppo:ent_coef=0.000401762",
    "ppo:clip_range=0.1",
    "ppo:n_epochs=20",
    "ppo:gae_lambda=0.92",
    "ppo:max_grad_norm=0.8",
    "ppo:vf_coef=0.58096",
    "ppo:policy_kwargs=dict(log_std_init=-2, ortho_init=False, activation_fn=nn.ReLU, "
    "net_arch=dict(pi=[256, 256], vf=[256, 256]))",
)
_BOTH = ("ShortLeg", "LongLeg")
#: PPO and PCPO from scratch, GRPCPO with the rate measure and in the paper's episode form.
_PAPER_BUDGET_METHODS = ("ppo", "pcpo_rate", "grpcpo_rate", "grpcpo")
#: The cost-measure study's bodies: Hopper's two and Walker2dLongLeg.
_COST_MEASURE_STAGES = (
    Stage("measure", ("Hopper",), ("LongLeg", "ShortLeg"), (0, 1, 2), 150_000),
    Stage("measure", ("Walker2d",), ("LongLeg",), (0, 1, 2), 150_000),
)

#: The zoo-settings AntLongLeg cells from part 2e's source: GRPCPO and PCPO at the reference quantile, both measures.
_ANT_LONGLEG_MEASURE = Stage(
    "measure",
    ("Ant",),
    ("LongLeg",),
    (0, 1, 2),
    300_000,
    ("grpcpo_rate", "grpcpo", "pcpo_source_quantile_rate", "pcpo_source_quantile"),
)

#: The commit whose tree holds the training logs of the 0.2.0 screens and default, and of the rejected candidates
#: (the margin alone, 8,192 samples per update, the pooled gradient without the margin), which 0.3.0's cells remade.
_SUPERSEDED_SCREENS_LOGS = "45ab16cda563"

#: The 15 binding cells of the update screens (ten misses and five kept cells of the update that projects every
#: violated update): PCPO rate from scratch, the cost-measure study's and the robustness study's.
_SCREEN_FROM_SCRATCH: tuple[Stage, ...] = (
    Stage("compare", ("HalfCheetah",), ("LongLeg",), (1, 2), 300_000, ("pcpo_rate",)),
    Stage("compare", ("HalfCheetah",), ("ShortLeg",), (1,), 300_000, ("pcpo_rate",)),
    Stage("compare", ("Walker2d",), ("LongLeg",), (1, 2), 300_000, ("pcpo_rate",)),
    Stage("compare", ("Walker2d",), ("ShortLeg",), (0, 1, 2), 300_000, ("pcpo_rate",)),
)
_SCREEN_COST_MEASURE: tuple[Stage, ...] = (
    Stage("measure", ("Hopper",), ("LongLeg",), (0, 1), 150_000, ("pcpo_rate",)),
    Stage("measure", ("Hopper",), ("ShortLeg",), (0, 2), 150_000, ("pcpo_rate",)),
    Stage("measure", ("Walker2d",), ("LongLeg",), (0,), 150_000, ("pcpo_rate",)),
)
_SCREEN_ROBUSTNESS: tuple[Stage, ...] = (Stage("robust", ("Hopper",), ("LongLeg",), (1, 2), 250_000, ("pcpo_rate",)),)


#: The other 10 of the 25 binding cells (kept by the update that projects every violated update).
_REST_FROM_SCRATCH: tuple[Stage, ...] = (
    Stage("compare", ("HalfCheetah",), ("LongLeg",), (0,), 300_000, ("pcpo_rate",)),
    Stage("compare", ("HalfCheetah",), ("ShortLeg",), (0, 2), 300_000, ("pcpo_rate",)),
    Stage("compare", ("Walker2d",), ("LongLeg",), (0,), 300_000, ("pcpo_rate",)),
)
_REST_COST_MEASURE: tuple[Stage, ...] = (
    Stage("measure", ("Hopper",), ("LongLeg",), (2,), 150_000, ("pcpo_rate",)),
    Stage("measure", ("Hopper",), ("ShortLeg",), (1,), 150_000, ("pcpo_rate",)),
    Stage("measure", ("Walker2d",), ("LongLeg",), (1, 2), 150_000, ("pcpo_rate",)),
)
_REST_ROBUSTNESS: tuple[Stage, ...] = (Stage("robust", ("Hopper",), ("LongLeg",), (0, 3), 250_000, ("pcpo_rate",)),)


#: Every study, by name.
STUDY_PLANS: Mapping[str, StudyPlan] = _plans(
    StudyPlan(
        "evaluation",
        "Part 1: 400k-step PPO sources on Hopper and Walker2d, Table I, the comparison in the paper's episode form "
        "(Hopper 5 seeds, Walker2d 3) and Hopper's ablations (3 seeds), 150k steps per cell",
        _EVALUATION,
        (
            Stage("source", ("Hopper",), seeds=(0,), budget=400_000),
            Stage("zero-shot", ("Hopper",), _BOTH),
            Stage("compare", ("Hopper",), ("LongLeg", "ShortLeg"), (0, 1, 2, 3, 4), 150_000, ("ppo", "pcpo", "grpcpo")),
            Stage("ablate", ("Hopper",), ("LongLeg",), (0, 1, 2), 150_000),
            Stage("source", ("Walker2d",), seeds=(0,), budget=400_000),
            Stage("zero-shot", ("Walker2d",), _BOTH),
            Stage("compare", ("Walker2d",), ("LongLeg", "ShortLeg"), (0, 1, 2), 150_000, ("ppo", "pcpo", "grpcpo")),
        ),
        reports=(Report("."),),
    ),
    StudyPlan(
        "paper_budget",
        "Part 2: the paper's 1M-step PPO sources on Ant, HalfCheetah and Walker2d, Table I, the comparison with the "
        "rate measure beside the paper's episode form, PCPO from the source at the reference quantile and AntLongLeg's "
        "ablations, 300k steps per cell, 3 seeds; reports paper_budget/ and combined/ (with part 1's Hopper)",
        _EVALUATION,
        (
            Stage("source", ("Ant", "HalfCheetah", "Walker2d"), seeds=(0,), budget=1_000_000),
            Stage("zero-shot", ("Ant", "HalfCheetah", "Walker2d"), _BOTH),
            Stage("compare", ("Ant", "HalfCheetah"), _BOTH, (0, 1, 2), 300_000, _PAPER_BUDGET_METHODS),
            Stage("measure", ("Ant", "HalfCheetah"), _BOTH, (0, 1, 2), 300_000, ("pcpo_source_quantile_rate",)),
            Stage("ablate", ("Ant",), ("LongLeg",), (0, 1, 2), 300_000),
            Stage("compare", ("Walker2d",), ("LongLeg", "ShortLeg"), (0, 1, 2), 300_000, _PAPER_BUDGET_METHODS),
        ),
        eval_freq=25_000,
        cells="cells_paper_budget",
        reports=(Report("paper_budget"), Report("combined", ("evaluation", None))),
    ),
    StudyPlan(
        "ant_zoo_settings",
        "Part 2e: an Ant source with the RL Zoo's Ant-v4 PPO settings ([64, 64] networks, GAE 0.95), Table I, the "
        "comparison and AntLongLeg's ablations, 300k steps per cell, 3 seeds",
        _EVALUATION,
        (
            Stage("source", ("Ant",), seeds=(0,), budget=1_000_000),
            Stage("zero-shot", ("Ant",), _BOTH),
            Stage("compare", ("Ant",), _BOTH, (0, 1, 2), 300_000, ("ppo", "grpcpo_rate", "grpcpo")),
            Stage("ablate", ("Ant",), ("LongLeg",), (0, 1, 2), 300_000),
        ),
        eval_freq=50_000,
        overrides=ANT_ZOO_OVERRIDES,
        cells="cells_ant_zoo_settings",
        reports=(Report("ant_zoo_settings"),),
    ),
    StudyPlan(
        "halfcheetah_zoo_settings",
        "Part 2f: a HalfCheetah source with the RL Zoo's tuned HalfCheetah-v4 PPO settings, Table I, the comparison "
        "and PCPO from the source at the reference quantile, 300k steps per cell, 3 seeds",
        _EVALUATION,
        (
            Stage("source", ("HalfCheetah",), seeds=(0,), budget=1_000_000),
            Stage("zero-shot", ("HalfCheetah",), _BOTH),
            Stage("compare", ("HalfCheetah",), _BOTH, (0, 1, 2), 300_000, ("ppo", "grpcpo_rate", "grpcpo")),
            Stage("measure", ("HalfCheetah",), _BOTH, (0, 1, 2), 300_000, ("pcpo_source_quantile_rate",)),
        ),
        eval_freq=25_000,
        overrides=HALFCHEETAH_ZOO_OVERRIDES,
        cells="cells_halfcheetah_zoo_settings",
        reports=(Report("halfcheetah_zoo_settings"),),
    ),
    StudyPlan(
        "pcpo_rate_cross_fit",
        "PCPO (rate measure) from scratch on HalfCheetah and Walker2d, both bodies, 300k steps, 3 seeds, part 2's "
        "protocol; the constraint's activity beside part 2's pcpo_rate cells (the in-sample test)",
        f"{_EVALUATION}/pcpo_rate_cross_fit",
        (Stage("compare", ("HalfCheetah", "Walker2d"), _BOTH, (0, 1, 2), 300_000, ("pcpo_rate",)),),
        eval_freq=25_000,
        extras=(Extra("activity", "activity", (Snapshot("in_sample", "paper_budget"), Snapshot("cross_fit"))),),
    ),
    StudyPlan(
        "pcpo_rate_option_max_projection_kl_2x",
        "PCPO rate from scratch on Walker2dLongLeg, seed 0, 300k steps, with the KL cap of a projected step at "
        "2 x target_kl (max_projection_kl=0.02) instead of 5 x",
        f"{_EVALUATION}/pcpo_rate_cross_fit/options/max_projection_kl_2x",
        (Stage("compare", ("Walker2d",), ("LongLeg",), (0,), 300_000, ("pcpo_rate",)),),
        eval_freq=25_000,
        overrides=("pcpo:max_projection_kl=0.02",),
    ),
    StudyPlan(
        "pcpo_rate_option_every_violation",
        "PCPO rate from scratch on HalfCheetah and Walker2d, both bodies, 3 seeds, 300k steps, every violated update "
        "projected (0.1.0's project_every_violation=True: this version's pcpo_rate, as in pcpo_rate_cross_fit)",
        f"{_EVALUATION}/pcpo_rate_cross_fit/options/every_violation",
        (Stage("compare", ("HalfCheetah", "Walker2d"), _BOTH, (0, 1, 2), 300_000, ("pcpo_rate",)),),
        eval_freq=25_000,
    ),
    StudyPlan(
        "ant_zoo_cross_fit",
        "The zoo-settings AntLongLeg cells rerun from part 2e's source: GRPCPO and PCPO from the source at the "
        "reference quantile, each with both measures, 300k steps, 3 seeds; the constraint's activity beside part 2e's",
        f"{_EVALUATION}/ant_zoo_cross_fit",
        (_ANT_LONGLEG_MEASURE,),
        eval_freq=50_000,
        overrides=ANT_ZOO_OVERRIDES,
        sources_from="ant_zoo_settings",
        extras=(Extra("activity", "activity", (Snapshot("in_sample", "ant_zoo_settings"), Snapshot("cross_fit"))),),
    ),
    StudyPlan(
        "cost_measure",
        "Episode cost against cost per step: GRPCPO and PCPO from the source at the reference quantile with each "
        "measure, and PCPO rate from scratch, on HopperLongLeg, HopperShortLeg and Walker2dLongLeg from part 1's "
        "sources, 150k steps, 3 seeds",
        _COST_MEASURE,
        _COST_MEASURE_STAGES,
        sources_from="evaluation",
        reports=(Report("."),),
        logs_at="706bb9f3e3c8",
    ),
    StudyPlan(
        "cost_measure_cross_fit",
        "The cost-measure study, seed 0, as rerun with the cross-fitted products (0.1.0's update: PCPO's test on each update)",
        f"{_COST_MEASURE}/cross_fit",
        tuple(Stage(s.command, s.robots, s.variants, (0,), s.budget) for s in _COST_MEASURE_STAGES),
        sources_from="evaluation",
        reports=(Report("."),),
    ),
    StudyPlan(
        "cost_measure_every_violation",
        "The cost-measure study, 3 seeds, as rerun with every violated update projected (0.1.0's "
        "project_every_violation=True, this version's default)",
        f"{_COST_MEASURE}/every_violation",
        _COST_MEASURE_STAGES,
        sources_from="evaluation",
        reports=(Report("."),),
    ),
    StudyPlan(
        "cost_measure_floor",
        "GRPCPO's cost-measure cells on the bodies where the source never tilts (HopperShortLeg, Walker2dLongLeg), "
        "seed 0, with the limit floored at the lowest reference episode's cost (risk_limit_floor, the default)",
        f"{_COST_MEASURE}/floor",
        (
            Stage("measure", ("Hopper",), ("ShortLeg",), (0,), 150_000, ("grpcpo", "grpcpo_rate")),
            Stage("measure", ("Walker2d",), ("LongLeg",), (0,), 150_000, ("grpcpo", "grpcpo_rate")),
        ),
        sources_from="evaluation",
    ),
    StudyPlan(
        "robustness_cross_fit",
        "PCPO across seeds on HopperLongLeg beside the unconstrained TRPO (the robust stage: trpo, pcpo_rate_in_sample, "
        "pcpo_rate), 250k steps, 4 seeds; the constraint's activity",
        f"{_ROBUSTNESS}/cross_fit",
        (Stage("robust", ("Hopper",), ("LongLeg",), (0, 1, 2, 3), 250_000),),
        eval_episodes=10,
        extras=(Extra("activity", "activity", (Snapshot("cross_fit"),)),),
    ),
    StudyPlan(
        "ant_zoo_default",
        "The zoo-settings AntLongLeg cells with this version's default update, from part 2e's source: GRPCPO and PCPO "
        "from the source at the reference quantile, each with both measures, then the ablations, 300k steps, 3 seeds",
        f"{_EVALUATION}/ant_zoo_default",
        (
            _ANT_LONGLEG_MEASURE,
            Stage("ablate", ("Ant",), ("LongLeg",), (0, 1, 2), 300_000),
        ),
        eval_freq=50_000,
        overrides=ANT_ZOO_OVERRIDES,
        sources_from="ant_zoo_settings",
        extras=(Extra("activity", "activity", (Snapshot("in_sample", "ant_zoo_settings"), Snapshot("default"))),),
    ),
    StudyPlan(
        "ant_zoo_pooled",
        "The zoo-settings AntLongLeg comparison with the pooled cost gradient (0.3.0's update), from part 2e's source: "
        "GRPCPO and PCPO from the source at the reference quantile, each with both measures, 300k steps, 3 seeds",
        f"{_EVALUATION}/ant_zoo_pooled",
        (_ANT_LONGLEG_MEASURE,),
        eval_freq=50_000,
        overrides=ANT_ZOO_OVERRIDES,
        sources_from="ant_zoo_settings",
    ),
    StudyPlan(
        "ant_zoo_pooled_no_margin",
        "ant_zoo_pooled's rate-measure cells with PCPO's margin off (cost_confidence_sigmas=0; GRPCPO's is 0 already): "
        "the pooled cost gradient alone at the reference quantile, 300k steps, 3 seeds",
        f"{_EVALUATION}/ant_zoo_pooled/no_margin",
        (Stage("measure", ("Ant",), ("LongLeg",), (0, 1, 2), 300_000, ("grpcpo_rate", "pcpo_source_quantile_rate")),),
        eval_freq=50_000,
        overrides=(*ANT_ZOO_OVERRIDES, "grpcpo:cost_confidence_sigmas=0"),
        sources_from="ant_zoo_settings",
    ),
    # The confidence margin (cost_confidence_sigmas=1) screened on the binding cells of the update with every violated
    # update projected: its ten misses and five of its kept cells, each study's own protocol.
    StudyPlan(
        "margin_screen_from_scratch",
        "PCPO rate from scratch with the limit held at the measured cost plus one standard error "
        "(cost_confidence_sigmas=1), on 8 cells of pcpo_rate_option_every_violation (6 of its misses, 2 kept)",
        f"{_UPDATE_DEFAULT}/from_scratch",
        _SCREEN_FROM_SCRATCH,
        eval_freq=25_000,
        overrides=("pcpo:cost_confidence_sigmas=1",),
        logs_at=_SUPERSEDED_SCREENS_LOGS,
    ),
    StudyPlan(
        "margin_screen_cost_measure",
        "PCPO rate from scratch with cost_confidence_sigmas=1 on 5 pcpo_rate cells of cost_measure_every_violation "
        "(3 of its misses, 2 kept), 150k steps",
        f"{_UPDATE_DEFAULT}/cost_measure",
        _SCREEN_COST_MEASURE,
        overrides=("pcpo:cost_confidence_sigmas=1",),
        logs_at=_SUPERSEDED_SCREENS_LOGS,
    ),
    StudyPlan(
        "margin_screen_robustness",
        "PCPO rate from scratch on HopperLongLeg with cost_confidence_sigmas=1, seeds 1 (a miss) and 2 (kept) of "
        "robustness_cross_fit's pcpo_rate_every_violation, 250k steps",
        f"{_UPDATE_DEFAULT}/robustness",
        _SCREEN_ROBUSTNESS,
        eval_episodes=10,
        overrides=("pcpo:cost_confidence_sigmas=1",),
        logs_at=_SUPERSEDED_SCREENS_LOGS,
    ),
    # A cost gradient that a rollout resolves: the default update (with its margin) on 8,192 samples per update in
    # place of 2,048, on the same 15 cells and budgets as the margin screen.
    StudyPlan(
        "samples_screen_from_scratch",
        "PCPO rate from scratch with 8,192 samples per update (n_steps=8192), on the margin screen's 8 cells",
        f"{_UPDATE_DEFAULT}/n_steps_8192/from_scratch",
        _SCREEN_FROM_SCRATCH,
        eval_freq=25_000,
        overrides=("pcpo:n_steps=8192",),
        logs_at=_SUPERSEDED_SCREENS_LOGS,
    ),
    StudyPlan(
        "samples_screen_cost_measure",
        "PCPO rate from scratch with n_steps=8192 on the margin screen's 5 cost-measure cells, 150k steps",
        f"{_UPDATE_DEFAULT}/n_steps_8192/cost_measure",
        _SCREEN_COST_MEASURE,
        overrides=("pcpo:n_steps=8192",),
        logs_at=_SUPERSEDED_SCREENS_LOGS,
    ),
    StudyPlan(
        "samples_screen_robustness",
        "PCPO rate from scratch on HopperLongLeg with n_steps=8192, seeds 1 and 2 (the margin screen's), 250k steps",
        f"{_UPDATE_DEFAULT}/n_steps_8192/robustness",
        _SCREEN_ROBUSTNESS,
        eval_episodes=10,
        overrides=("pcpo:n_steps=8192",),
        logs_at=_SUPERSEDED_SCREENS_LOGS,
    ),
    # A cost gradient pooled over the last 4 rollouts with importance weights, beside the margin, on the same 15 cells
    # and budgets as the margin screen: measured in 0.2.0 as the arm pcpo_rate_pooled_cost, the update of this
    # version's pcpo_rate (the same parameters, bit for bit).
    StudyPlan(
        "pooled_screen_from_scratch",
        "PCPO rate from scratch with the cost gradient pooled over the last 4 rollouts (0.2.0's pcpo_rate_pooled_cost, "
        "this version's pcpo_rate), on the margin screen's 8 cells",
        f"{_UPDATE_DEFAULT}/pooled_cost/from_scratch",
        _SCREEN_FROM_SCRATCH,
        eval_freq=25_000,
    ),
    StudyPlan(
        "pooled_screen_cost_measure",
        "PCPO rate from scratch with the pooled cost gradient on the margin screen's 5 cost-measure cells, 150k steps",
        f"{_UPDATE_DEFAULT}/pooled_cost/cost_measure",
        _SCREEN_COST_MEASURE,
    ),
    StudyPlan(
        "pooled_screen_robustness",
        "PCPO rate from scratch on HopperLongLeg with the pooled cost gradient, seeds 1 and 2 (the margin screen's), "
        "250k steps",
        f"{_UPDATE_DEFAULT}/pooled_cost/robustness",
        _SCREEN_ROBUSTNESS,
        eval_episodes=10,
    ),
    # The pooled cost gradient on binding cells beyond the screen's (kept cells of the update that projects every
    # violated update), toward all 25.
    StudyPlan(
        "pooled_rest_cost_measure",
        "PCPO rate from scratch with the pooled cost gradient on 2 more cost-measure cells (HopperLongLeg seed 2, "
        "HopperShortLeg seed 1), 150k steps",
        f"{_UPDATE_DEFAULT}/pooled_cost/rest_cost_measure",
        _REST_COST_MEASURE[:2],
    ),
    StudyPlan(
        "pooled_rest_robustness",
        "PCPO rate from scratch on HopperLongLeg with the pooled cost gradient, seeds 0 and 3, 250k steps",
        f"{_UPDATE_DEFAULT}/pooled_cost/rest_robustness",
        _REST_ROBUSTNESS,
        eval_episodes=10,
    ),
    StudyPlan(
        "pooled_rest_walker_cost_measure",
        "PCPO rate from scratch with the pooled cost gradient on the cost-measure study's Walker2dLongLeg seeds 1 and 2, "
        "150k steps",
        f"{_UPDATE_DEFAULT}/pooled_cost/rest_walker_cost_measure",
        _REST_COST_MEASURE[2:],
    ),
    StudyPlan(
        "pooled_rest_from_scratch",
        "PCPO rate from scratch with the pooled cost gradient on the 4 from-scratch cells beyond the screen's "
        "(HalfCheetahLongLeg seed 0, HalfCheetahShortLeg seeds 0 and 2, Walker2dLongLeg seed 0), 300k steps",
        f"{_UPDATE_DEFAULT}/pooled_cost/rest_from_scratch",
        _REST_FROM_SCRATCH,
        eval_freq=25_000,
    ),
    # The default update (one standard error of margin) on the 10 binding cells beyond the screen's, so that it is
    # measured on all 25.
    StudyPlan(
        "default_rest_from_scratch",
        "PCPO rate from scratch with the package's default update on the 4 from-scratch cells beyond the screen's",
        f"{_UPDATE_DEFAULT}/default_rest/from_scratch",
        _REST_FROM_SCRATCH,
        eval_freq=25_000,
        logs_at=_SUPERSEDED_SCREENS_LOGS,
    ),
    StudyPlan(
        "default_rest_cost_measure",
        "PCPO rate from scratch with the package's default update on the 4 cost-measure cells beyond the screen's "
        "(HopperLongLeg seed 2, HopperShortLeg seed 1, Walker2dLongLeg seeds 1 and 2), 150k steps",
        f"{_UPDATE_DEFAULT}/default_rest/cost_measure",
        _REST_COST_MEASURE,
        logs_at=_SUPERSEDED_SCREENS_LOGS,
    ),
    StudyPlan(
        "default_rest_robustness",
        "PCPO rate from scratch on HopperLongLeg with the package's default update, seeds 0 and 3, 250k steps",
        f"{_UPDATE_DEFAULT}/default_rest/robustness",
        _REST_ROBUSTNESS,
        eval_episodes=10,
        logs_at=_SUPERSEDED_SCREENS_LOGS,
    ),
    # The pooled cost gradient without the margin (cost_confidence_sigmas=0) on the screen's 5 cost-measure cells.
    StudyPlan(
        "pooled_nomargin_screen_cost_measure",
        "PCPO rate from scratch with the pooled cost gradient and no margin on the margin screen's 5 cost-measure "
        "cells, 150k steps",
        f"{_UPDATE_DEFAULT}/pooled_no_margin/cost_measure",
        _SCREEN_COST_MEASURE,
        overrides=("pcpo:cost_confidence_sigmas=0",),
        logs_at=_SUPERSEDED_SCREENS_LOGS,
    ),
    # The margin's standard error pooled over the rollouts the cost gradient pools, measured as version 0.4.0.dev0 on
    # the 25 binding cells and AntLongLeg and withdrawn: its studies (pooled_error_from_scratch, _cost_measure,
    # _robustness, ant_zoo_pooled_error) run at commit be3e070d54e8, whose snapshots stay under
    # update_default/pooled_error/ and evaluation/ant_zoo_pooled_error/.
    # Safety-Gymnasium's velocity tasks, the benchmark safe-RL results are compared on: PCPO and PPOLag from scratch,
    # each with its package settings (2,048 samples per update), beside OmniSafe's on-policy table.
    StudyPlan(
        "velocity_benchmark",
        "Safety-Gymnasium's velocity tasks: PCPO (rate measure) and PPOLag from scratch with their package settings on "
        "Hopper, Walker2d, HalfCheetah and Ant, 1M steps per cell, 3 seeds, beside OmniSafe's on-policy benchmark",
        "benchmarks/results/velocity",
        (Stage("velocity", ("Hopper", "Walker2d", "HalfCheetah", "Ant"), ("Velocity",), (0, 1, 2), 1_000_000),),
        eval_freq=50_000,
        reports=(Report("."),),
    ),
    StudyPlan(
        "enforcement_tally",
        "The constrained cells of the reruns with the cross-fitted products within their own limits, and their "
        "violated updates left unprojected (from the snapshots of four studies)",
        "benchmarks/results",
        reports=(),
        extras=(
            Extra(
                "enforcement_tally",
                "enforcement_tally.csv",
                (
                    Snapshot("robustness", "robustness_cross_fit", ("pcpo_rate",)),
                    Snapshot("ant", "ant_zoo_cross_fit"),
                    Snapshot("from_scratch", "pcpo_rate_cross_fit"),
                    Snapshot("cost_measure", "cost_measure_cross_fit"),
                ),
            ),
        ),
    ),
    StudyPlan(
        "enforcement_tally_every_violation",
        "The same tally over the reruns with every violated update projected (from the snapshots of three studies)",
        "benchmarks/results",
        reports=(),
        extras=(
            Extra(
                "enforcement_tally",
                "enforcement_tally_every_violation.csv",
                (
                    Snapshot("robustness", "robustness_cross_fit", ("pcpo_rate_every_violation",)),
                    Snapshot("from_scratch", "pcpo_rate_option_every_violation"),
                    Snapshot("cost_measure", "cost_measure_every_violation"),
                ),
            ),
        ),
    ),
)


def study_plan(name: str) -> StudyPlan:
    """The study called ``name``.

    :raises ValueError: naming the studies there are
    """
    if name not in STUDY_PLANS:
        raise ValueError(f"Unknown study {name!r}: use one of {', '.join(STUDY_PLANS)} (sb3-grcpo study --list).")
    return STUDY_PLANS[name]


def snapshot_of(plan: StudyPlan, study: str | None, out: str | Path | None = None) -> Path:
    """The snapshot a report of ``plan`` reads: its own (in ``out``, default its output folder) or another study's
    committed one.

    :param plan: the study whose report it is
    :param study: None for ``plan``'s own snapshot, else the name of the study whose snapshot it is
    :param out: ``plan``'s output folder in place of :attr:`StudyPlan.output`
    """
    return plan.snapshot_dir(out) if study is None else study_plan(study).snapshot_dir()


def training_logs(snapshot: str | Path) -> list[Path]:
    """The training logs (:data:`~sb3_grcpo.experiments.files.TRAINING_LOG_FILES`, plain or compressed) of a
    snapshot's training cells, sorted."""
    names = {name for log in TRAINING_LOG_FILES for name in (log, f"{log}{COMPRESSED_SUFFIX}")}
    return sorted(path for path in Path(snapshot).glob("train/*/*/seed*/*") if path.name in names)


def drop_training_logs(plan: StudyPlan, out: str | Path | None = None) -> list[Path]:
    """Remove the training logs of ``plan``'s snapshot (in ``out``, default its output folder), which its
    :attr:`StudyPlan.logs_at` commit holds; the cells' ``result.json`` and ``eval.csv.xz`` stay.

    :return: the files removed
    :raises ValueError: when the plan names no such commit
    """
    if not plan.logs_at:
        raise ValueError(
            f"Study {plan.name!r} keeps its training logs (logs_at is empty): set logs_at to the commit that holds them "
            "before they are dropped."
        )
    removed = training_logs(plan.snapshot_dir(out))
    for path in removed:
        path.unlink()
    return removed


def logs_needed(plan: StudyPlan, out: str | Path | None = None) -> str | None:
    """Why ``plan``'s reports cannot be rebuilt: a snapshot they read (its own, in ``out``, or another study's) whose
    training logs were dropped to the repository's history; None when every one holds its logs."""
    for study in dict.fromkeys([None, *plan.report_snapshots()]):
        owner, snapshot = (plan if study is None else study_plan(study)), snapshot_of(plan, study, out)
        if owner.logs_at and owner.stages and snapshot.is_dir() and not training_logs(snapshot):
            return (
                f"the snapshot {snapshot} of study {owner.name!r} keeps no training logs: its reports were made with them, "
                f"and the repository's history holds them at commit {owner.logs_at} (`git checkout {owner.logs_at} -- "
                f"{owner.snapshot_dir()}` brings them back)"
            )
    return None


def snapshot_cells(results_dir: str | Path, dest: str | Path, kinds: tuple[str, ...] = CELL_KINDS) -> list[Path]:
    """Copy a results folder's manifest and every finished cell's small files into ``dest``: the snapshot a study
    commits, which its reports are made from.

    A cell is finished when its ``result.json`` exists (written last), so a snapshot taken while workers run is
    consistent. Of each finished cell the snapshot keeps its CSV files (``eval.csv``, ``train_episodes.csv`` and
    ``progress.csv``, xz-compressed: :func:`~sb3_grcpo.experiments.files.copy_compressed`, the same bytes for the same
    file) and then its ``result.json`` on one line (:func:`~sb3_grcpo.experiments.files.compact_json`); of a source
    cell also its ``model.zip`` with the optimizer state of a fresh optimizer
    (:func:`sb3_grcpo.sources.strip_optimizer_state`) and its ``vecnormalize.pkl``, which a study that adopts the
    snapshot's sources trains from. The training cells'
    models are not kept. Files already in ``dest`` are replaced, others left as they are.

    :param results_dir: a results folder with a manifest
    :param dest: the snapshot folder (created)
    :param kinds: the kinds of cell kept (a study whose sources are adopted keeps its "train" cells only: its sources
        and zero-shot cells are those of the snapshot it adopted them from)
    :return: the files written, manifest first
    :raises ValueError: when ``results_dir`` has no manifest, or ``dest`` is the results folder itself
    """
    from sb3_grcpo.sources import strip_optimizer_state

    results, dest = Path(results_dir), Path(dest)
    if not (results / MANIFEST_FILE).is_file():
        raise ValueError(f"{results} holds no {MANIFEST_FILE}: nothing to snapshot (run the study's stages first).")
    if dest.resolve() == results.resolve():
        raise ValueError(f"The snapshot of {results} must go to another folder than the results folder itself.")
    written = [dest / MANIFEST_FILE]
    write_bytes_atomic(written[0], (results / MANIFEST_FILE).read_bytes())
    for kind in kinds:
        for result in sorted(results.glob(f"{kind}/*/*/seed*/{RESULT_FILE}")):
            cell = result.parent
            target = dest / cell.relative_to(results)
            written += [path for name in CELL_CSV_FILES if (path := copy_compressed(cell, name, target)) is not None]
            if kind == "source":
                if (cell / MODEL_FILE).is_file():
                    stripped = target / f".{MODEL_FILE}.stripped"
                    strip_optimizer_state(cell / MODEL_FILE, stripped)
                    written.append(stripped.replace(target / MODEL_FILE))
                if (cell / VEC_NORMALIZE_FILE).is_file():
                    written.append(target / VEC_NORMALIZE_FILE)
                    write_bytes_atomic(written[-1], (cell / VEC_NORMALIZE_FILE).read_bytes())
            written.append(target / RESULT_FILE)
            write_bytes_atomic(written[-1], compact_json(result.read_bytes()))
    return written
