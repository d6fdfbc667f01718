"""The markdown report of a results folder: every table, figure and claim, written by :func:`write_report`
(what each file holds: :mod:`sb3_grcpo.experiments.report`)."""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path
from typing import Any

import pandas as pd

from sb3_grcpo.experiments.arms import ABLATION_ARMS, COMPARE_METHODS, COST_MEASURE_ARMS, ROBUSTNESS_ARMS
from sb3_grcpo.experiments.config import VELOCITY_TARGET, split_env_id
from sb3_grcpo.experiments.files import write_atomic, write_csv
from sb3_grcpo.experiments.manifest import read_manifest
from sb3_grcpo.experiments.report.activity import diagnosis_table, miss_reason, results_activity
from sb3_grcpo.experiments.report.claims import (
    PaperFigures,
    budget_labels,
    claim_table,
    claims_markdown,
    load_paper_figures,
)
from sb3_grcpo.experiments.report.figures import curves_frames, write_figures
from sb3_grcpo.experiments.report.tables import (
    COLLAPSE_SHARE,
    Column,
    ablation_cells,
    aggregate,
    cells_frame,
    cost_measure_cells,
    limit_table,
    load_results,
    markdown_table,
    metric_columns,
    robustness_cells,
    robustness_table,
    training_table,
    write_table,
    zero_shot_table,
)
from sb3_grcpo.experiments.report.velocity import describe_arms, write_velocity_report
from sb3_grcpo.experiments.results import LAST_TRAIN_EPISODES


def _settings_section(manifest: dict[str, Any]) -> str:
    budgets = manifest.get("budgets", {})
    return (
        f"Settings (manifest): package {manifest.get('package')} {manifest.get('version')}, MuJoCo "
        f"{manifest.get('env_version')} envs; budgets {budgets} steps per cell (the paper: 1M); periodic deterministic "
        f"evaluation every {manifest.get('eval_freq')} steps with {manifest.get('eval_episodes')} episodes, final and "
        f"zero-shot evaluation {manifest.get('final_eval_episodes')} episodes (the paper: 50); source seed "
        f"{manifest.get('source_seed')}; overrides {manifest.get('overrides') or 'none'}. Training-rollout columns "
        f"(`train`) average the last {LAST_TRAIN_EPISODES} training episodes of the stochastic policy; `eval` columns "
        "are the final deterministic evaluation. Mean ± std over the seeds that finished (population std; no ± with one "
        "seed). Cost = tilted steps per episode; `cost rate` = mean over episodes of cost / length; `step violation "
        "rate` = sum of costs / sum of lengths; `violation rate` = share of episodes with any violation.\n"
    )


def _velocity_settings_section(manifest: dict[str, Any]) -> str:
    """The settings of a results folder of velocity tasks, from its manifest."""
    return (
        f"Settings (manifest): package {manifest.get('package')} {manifest.get('version')}, Safety-Gymnasium's velocity "
        f"cost (version-1 thresholds) on the stock MuJoCo {manifest.get('env_version')} bodies; budgets "
        f"{manifest.get('budgets', {})} steps per cell; every arm from scratch with its hyperparameter file's settings; "
        f"periodic deterministic evaluation every {manifest.get('eval_freq')} steps with {manifest.get('eval_episodes')} "
        f"episodes; final evaluation {manifest.get('final_eval_episodes')} deterministic and as many stochastic episodes; "
        f"overrides {manifest.get('overrides') or 'none'}. Cost = steps above the robot's velocity threshold per "
        "episode.\n"
    )


def _caveats_section(cells: pd.DataFrame, budgets: dict[str, Any], paper: PaperFigures) -> str:
    rates = cells["eval_violation_rate"].dropna()
    saturated, n_evaluations = int((rates >= 1.0).sum()), len(rates)
    measured = [
        f"The episode violation rate is 1.00 in {saturated} of {n_evaluations} evaluations here (the source on its own "
        "body included), so it cannot carry a comparison alone: read it with the episode cost, the episode length (a "
        'policy that falls early "meets" an episode-cost limit) and the per-step share.',
        f"Budgets here ({budgets}) are far below the paper's 1M steps per run (the paper: 5 seeds; `n_seeds` says how "
        "many each row has); the results state what was measured at this budget.",
    ]
    return "## Caveats\n\n" + "".join(f"- {line}\n" for line in [*paper.errata, *measured])


def _robustness_section(out: Path, table: pd.DataFrame, diagnosis: pd.DataFrame) -> list[str]:
    """The robustness study's table (``robustness_table.csv|md``) and its runs' update statistics
    (``robustness_diagnosis.csv``, from the cells' ``progress.csv``), as report sections."""
    write_csv(out / "robustness_table.csv", table)
    markdown = table.to_markdown(index=False, floatfmt=".4g") + "\n"
    write_atomic(out / "robustness_table.md", markdown)
    lines = [
        "## Robustness across seeds\n",
        "\n".join(f"- `{arm}`: {text}" for arm, text in ROBUSTNESS_ARMS.items()) + "\n",
        "The spread of the final deterministic return over seeds, the mean episode cost, cost rate and episode length, "
        f"and the seeds that collapsed (a return below {COLLAPSE_SHARE:g} times the arm's median).\n",
        markdown,
    ]
    if not diagnosis.empty:
        write_csv(out / "robustness_diagnosis.csv", diagnosis)
        lines.append(
            "Each run's logged update statistics over its first and last quarter of updates, and the share of rejected "
            "updates: `robustness_diagnosis.csv`.\n"
        )
    return lines


def with_miss_reasons(limits: pd.DataFrame, activity: pd.DataFrame) -> pd.DataFrame:
    """The limit table with a ``why_missed`` column: for each cell above its limit, :func:`.activity.miss_reason`
    of its training's constraint activity, after "a limit at or below zero" where its limit is (a relative limit
    from a source that never incurs the cost on the new body); empty for the cells within their limits."""
    keys = ["env", "method", "seed"]
    by_cell = {tuple(row[k] for k in keys): row for row in activity.to_dict("records")} if not activity.empty else {}
    reasons = []
    for row in limits.to_dict("records"):
        if row["within_limit"] is not False:
            reasons.append("")
            continue
        reason = miss_reason(by_cell.get(tuple(row[k] for k in keys)))
        if row["final_limit"] <= 0.0:  # the reference quantile of a source that (nearly) never incurs the cost
            reason = f"a limit at or below zero (the source never incurs this cost on this body); {reason}"
        reasons.append(reason)
    return limits.assign(why_missed=reasons)


def _limit_section(out: Path, table: pd.DataFrame) -> list[str]:
    """Each constrained cell's stochastic final cost against its own final limit (``limit_table.csv|md``)."""
    write_csv(out / "limit_table.csv", table)
    markdown = table.to_markdown(index=False, floatfmt=".4g") + "\n"
    write_atomic(out / "limit_table.md", markdown)
    judged = table["within_limit"].dropna()
    return [
        "## Constrained cells against their own limits\n",
        f"{int(judged.sum())} of {len(judged)} constrained cells end at or below their own final limit within one "
        "standard error of the stochastic final evaluation (the policy the constraint is on); PCPO's limit is its "
        "`cost_limit` or `cost_rate_limit`, GRPCPO's its last d_t, each in its cost measure's units (a rate as it is "
        "constrained: pooled, the episodes' costs over their steps; `mean_episode_rate` is the mean of per-episode "
        "rates). `why_missed`: for a cell above its limit, every cause its training log shows (violated updates "
        "left unprojected, a cost gradient that the rollouts do not resolve, corrections beyond the step cap, or a "
        "first-order model that failed).\n",
        markdown,
    ]


def _robot_key(env: str) -> str:
    """Whose cells a result is, for :func:`robot_results`: its robot (``Hopper``) on the transfer's bodies, its
    robot and task (``HopperVelocity``) on a velocity task."""
    robot, target = split_env_id(env)
    return f"{robot}{target}" if target == VELOCITY_TARGET else robot


def robot_results(roots: Sequence[Path]) -> tuple[list[dict[str, Any]], dict[str, Path]]:
    """The finished cells of several results folders, each robot's from one folder: the last of ``roots``
    that holds a cell of it (so a folder with a newer source replaces an older folder's robot whole). A robot's
    velocity-task cells count apart from its transfer cells (as ``{Robot}Velocity``).

    :return: the results, and robot -> the folder its cells come from
    """
    unique: dict[Path, Path] = {}  # a folder named twice counts once, where it was first named
    for root in roots:
        unique.setdefault(Path(root).resolve(), Path(root))
    by_root = [(root, load_results(root)) for root in unique.values()]
    owner: dict[str, Path] = {}
    for root, results in by_root:
        for result in results:
            owner[_robot_key(result["env"])] = root
    kept = [result for root, results in by_root for result in results if owner[_robot_key(result["env"])] == root]
    return kept, owner


def _write_velocity_only(
    out: Path, manifests: dict[Path, dict[str, Any]], owner: dict[str, Path], velocity_sections: list[str]
) -> Path:
    """``report.md`` of results that hold velocity-task cells alone: the settings, the arms and the velocity
    sections (:func:`~sb3_grcpo.experiments.report.velocity.write_velocity_report`).

    :return: its path
    """
    sections = ["# sb3-grcpo velocity benchmark report\n"]
    for folder, settings in manifests.items():
        keys = sorted(key for key, r in owner.items() if r == folder)
        prefix = f"`{folder}` ({', '.join(keys)}): " if len(manifests) > 1 else ""
        sections.append(prefix + _velocity_settings_section(settings))
    sections += ["The arms:\n", describe_arms(), *velocity_sections]
    path = out / "report.md"
    write_atomic(path, "\n".join(sections))
    return path


def write_report(root: Path | Sequence[Path], out: Path, clips: str | None = None) -> Path:
    """Build every table, figure and the markdown report of the finished cells in ``root``.

    The velocity tasks' cells get their own tables and figure (:func:`.velocity.write_velocity_report`), and the
    transfer's tables are made of the other cells; a report of velocity cells alone is only those.

    :param root: a results folder, or several: each robot's cells then come from the last folder holding
        one of its cells (:func:`robot_results`), and the settings of each folder are listed
    :param clips: ``"mp4"`` or ``"gif"``: a clip per body as well (:mod:`.clips`, one results folder only);
        None: none
    :return: the path of ``report.md``
    :raises FileNotFoundError: when no folder holds a finished cell
    :raises ValueError: clips asked for with several folders
    """
    roots = [Path(root)] if isinstance(root, (str, Path)) else [Path(r) for r in root]
    if clips is not None and len({r.resolve() for r in roots}) > 1:
        raise ValueError("Clips read the models of one results folder: pass one --results-dir with --clips.")
    results, owner = robot_results(roots)
    if not results:
        folders = " ".join(str(r) for r in roots)
        raise FileNotFoundError(
            f"No finished cell in {folders}: run `sb3-grcpo source` / `compare` with --results-dir {roots[0]} first."
        )
    out.mkdir(parents=True, exist_ok=True)
    manifests = {r: read_manifest(r) or {} for r in dict.fromkeys(owner.values())}
    paper = load_paper_figures()
    cells = cells_frame(results)
    evals, trains = curves_frames(results)
    write_csv(out / "cells.csv", cells)
    if not evals.empty:
        write_csv(out / "curves_eval.csv", evals)
    if not trains.empty:
        write_csv(out / "curves_train.csv", trains)
    bin_width = min(int(m.get("eval_freq", 10_000)) for m in manifests.values())
    velocity_sections: list[str] = []
    is_velocity = cells["variant"] == VELOCITY_TARGET
    if is_velocity.any():  # the velocity tasks' tables and figure; the transfer's below, on its own cells
        episodes = " or ".join(str(n) for n in sorted({m.get("final_eval_episodes") for m in manifests.values()}, key=str))
        velocity_sections = write_velocity_report(out, cells, evals, trains, bin_width, episodes)
        if is_velocity.all():
            return _write_velocity_only(out, manifests, owner, velocity_sections)
        cells = cells[~is_velocity].reset_index(drop=True)

    zero = zero_shot_table(cells, paper.table_i)
    compare = training_table(cells, list(COMPARE_METHODS))
    ablation_subset = ablation_cells(cells)
    ablation = training_table(ablation_subset, list(ABLATION_ARMS))
    measures = training_table(cost_measure_cells(cells), list(COST_MEASURE_ARMS))
    robustness_subset = robustness_cells(cells)
    robustness = robustness_table(robustness_subset)
    ablation_runs, robustness_runs = (
        set(zip(subset.get("env", []), subset.get("method", []), subset.get("seed", []), strict=True))
        for subset in (ablation_subset, robustness_subset)
    )

    sections = ["# sb3-grcpo evaluation report\n"]
    for folder, settings in manifests.items():
        robots = sorted(robot for robot, r in owner.items() if r == folder)
        prefix = f"`{folder}` ({', '.join(robots)}): " if len(manifests) > 1 else ""
        sections.append(prefix + _settings_section(settings))
    sections.append(
        f"Finished cells: {len(cells)} ({', '.join(f'{k}: {v}' for k, v in cells['kind'].value_counts().items())}); the list "
        "is `cells.csv`.\n"
    )
    sources = cells[cells["kind"] == "source"]
    if not sources.empty:
        columns = metric_columns(("eval", "train"))
        sections.append("## Sources (PPO on the stock body)\n")
        sections.append(markdown_table(aggregate(sources, ["env"], [c for c, _, _ in columns]), ["env"], columns))
    # (file stem, table, key columns, metric prefixes, extra columns, the texts before the table)
    tables: list[tuple[str, pd.DataFrame, list[str], tuple[str, ...], list[Column], list[str]]] = [
        (
            "zero_shot_table",
            zero,
            ["robot", "variant"],
            ("eval", "stoch"),
            [("paper_cost", "paper cost", 2), ("paper_reward", "paper reward", 2)],
            [
                "## Table I: zero-shot transfer (the source unchanged)\n",
                "Deterministic (`eval`, the paper's protocol) and stochastic (`stochastic`, what GRPCPO's Phase 1 and "
                "training rollouts see) evaluation of the source; `Tilt` is its own body. Paper columns: Table I.\n",
            ],
        ),
        (
            "compare_table",
            compare,
            ["env", "method"],
            ("eval", "train"),
            [
                ("reference_quantile", "ref. quantile", 3),
                ("cost_limit_final", "final d_t", 3),
                ("delta_final", "final delta_t", 2),
            ],
            [
                "## Comparison with PPO and PCPO from scratch (Fig. 2, 3 end points)\n",
                "`ppo`, `pcpo`: from scratch on the target body; `grpcpo`: from the source. `ref. quantile`: the reference "
                "cost at delta_target (GRPCPO's Phase 1, h_psi^-1), in the method's measure (`_rate`: cost per step, "
                "otherwise episode cost); `final d_t`: the cost limit its last threshold stood for; `final delta_t`: that "
                "threshold.\n",
            ],
        ),
        (
            "ablation_table",
            ablation,
            ["env", "method"],
            ("eval", "train"),
            [("cost_limit", "PCPO cost limit", 1), ("reference_quantile", "ref. quantile", 1)],
            [
                "## Ablations (Fig. 4)\n",
                "\n".join(f"- `{arm}`: {text}" for arm, text in ABLATION_ARMS.items()) + "\n",
                "`pcpo_source_quantile` takes its cost_limit from the matching `grpcpo` cell (same env and seed): "
                "`model.constraint.risk_map.cost_quantile(delta_target)` after that cell's Phase 1, i.e. exactly the "
                "limit GRPCPO's quantile form starts from.\n",
            ],
        ),
        (
            "cost_measure_table",
            measures,
            ["env", "method"],
            ("eval", "train"),
            [
                ("cost_limit", "PCPO cost limit", 1),
                ("cost_rate_limit", "PCPO cost-rate limit", 4),
                ("reference_quantile", "ref. quantile", 4),
                ("delta_final", "final delta_t", 3),
            ],
            [
                "## Cost measures: episode cost vs cost per step\n",
                "\n".join(f"- `{arm}`: {text}" for arm, text in COST_MEASURE_ARMS.items()) + "\n",
                "The episode measure constrains the mean episode cost (a policy can meet it by ending its episodes "
                "sooner); the rate measure the mean cost per step of the policy's own steps. `ref. quantile`: the "
                "reference quantile at delta_target in the arm's measure (episode cost, or cost per step); `final "
                "delta_t`: GRPCPO's last risk threshold.\n",
            ],
        ),
    ]
    for stem, table, keys, prefixes, extra, texts in tables:
        if not table.empty:
            sections += [*texts, write_table(out / stem, table, keys, prefixes, extra)]
    if not robustness.empty:
        sections += _robustness_section(out, robustness, diagnosis_table(results, robustness_subset))
    limits = limit_table(cells)
    if not limits.empty:
        sections += _limit_section(out, with_miss_reasons(limits, results_activity(results)))
    sections += velocity_sections

    figures = write_figures(out, cells, evals, trains, ablation_runs, bin_width, robustness_runs)
    if figures:
        sections.append("## Learning curves\n")
        sections.append(
            "Mean over seeds, shaded ± std; training curves bin the training episodes by the step they ended at.\n"
        )
        sections += [f"![{name}]({name})\n" for name in figures]

    claims = claim_table(zero, compare, ablation, paper, budget_labels(cells))
    if not claims.empty:
        write_csv(out / "claims.csv", claims)
        sections.append("## The paper's claims against these measurements\n")
        sections.append(
            "One row per number of the paper's section V (`claims.csv`): our figure, its spread over seeds (± std), the "
            "seeds and budget behind it, and a verdict. The rules (`sb3_grcpo/experiments/report/claims.py`): a relative "
            "claim holds when the difference points the paper's way by more than one standard error of the difference "
            "and reaches at least half the paper's figure; a cost reduction holds at 90% or more; a violation share "
            "holds inside the paper's range; a difference with one seed on each side and absolute figures of the paper's own "
            "runs are not comparable.\n"
        )
        sections.append(claims_markdown(claims))
    if clips is not None:
        from sb3_grcpo.experiments.report.clips import write_clips

        clip_lines = write_clips(roots[0], out, results, clips)
        if clip_lines:
            sections += ["## Clips\n", "\n".join(clip_lines) + "\n"]
    budgets: dict[str, Any] = {str(f): m.get("budgets", {}) for f, m in manifests.items()}
    sections.append(_caveats_section(cells, budgets if len(budgets) > 1 else next(iter(budgets.values())), paper))
    path = out / "report.md"
    write_atomic(path, "\n".join(sections))
    return path
