"""Run a stage's grid of cells on Optuna: a ``GridSampler`` over the cell ids in a shared storage.

One study per stage and cell list; every worker (a local process, or a process on another machine
pointed at the same ``--storage`` RDB URL) runs ``study.optimize`` on it, and the sampler hands out
distinct cells. Optuna does the scheduling; this module only maps a trial to a cell and keeps the
"finished" test on disk:

- a cell is finished when its result file exists (written atomically last), and its trial is then
  skipped in O(1), so a rerun is cheap;
- a killed worker leaves its trial RUNNING: ``GridSampler`` hands such cells out again once every
  other cell has started (Optuna's own rule for running grid points); the cell's file lock, which the
  OS released with the dead process, lets the new trial run it (see
  :func:`~sb3_grcpo.experiments.cells.claim_cell`);
- a cell whose earlier trial ended without a result on disk (an exception, or a deleted result file)
  is enqueued again.

The default storage is a ``JournalFileStorage`` file in the results folder.
"""

from __future__ import annotations

import hashlib
import multiprocessing
import warnings
from collections.abc import Callable
from pathlib import Path

import optuna
from optuna.storages import BaseStorage
from optuna.trial import FrozenTrial, TrialState

CELL_PARAM = "cell"


def storage_spec(storage: str | None, results_dir: Path) -> str:
    """The storage a stage's workers share: ``--storage`` as given, or ``<results_dir>/optuna.journal``."""
    return str(results_dir / "optuna.journal") if storage is None else storage


def make_storage(storage: str) -> BaseStorage | str:
    """An RDB URL (``sqlite:///...``, ``postgresql://...``; anything with ``://``) is passed to Optuna
    as is; any other string is the path of a JournalFileStorage file (created when missing)."""
    if "://" in storage:
        return storage
    path = Path(storage)
    path.parent.mkdir(parents=True, exist_ok=True)
    return optuna.storages.JournalStorage(optuna.storages.journal.JournalFileBackend(str(path)))


def study_name(stage: str, cell_ids: list[str]) -> str:
    """One study per stage and cell list (``stage-<hash of the ids>``)."""
    digest = hashlib.sha1("\n".join(cell_ids).encode()).hexdigest()[:10]
    return f"{stage}-{digest}"


def _trial_cell(trial: FrozenTrial) -> str | None:
    """The cell a trial ran or will run: its sampled parameter, or the fixed one of an enqueued trial."""
    return trial.params.get(CELL_PARAM, trial.system_attrs.get("fixed_params", {}).get(CELL_PARAM))


def _enqueue_retries(study: optuna.Study, cell_ids: list[str], is_finished: Callable[[str], bool]) -> None:
    """Enqueue each cell that has no result on disk although a trial of it ended (``GridSampler``
    counts it as visited and would not hand it out again), unless a retry already waits."""
    ended: set[str] = set()
    waiting: set[str] = set()
    for trial in study.get_trials(deepcopy=False):
        cell = _trial_cell(trial)
        if trial.state.is_finished():
            ended.add(cell)
        elif trial.state == TrialState.WAITING:
            waiting.add(cell)
    for cell in cell_ids:
        if cell in ended and cell not in waiting and not is_finished(cell):
            study.enqueue_trial({CELL_PARAM: cell}, skip_if_exists=False)


def run_worker(
    stage: str,
    cell_ids: list[str],
    storage: str,
    run_cell: Callable[[str], None],
    is_finished: Callable[[str], bool],
) -> None:
    """One worker: take cells from the stage's study until the grid is done.

    :param stage: the stage name (part of the study name)
    :param cell_ids: every cell of the stage (the grid)
    :param storage: the Optuna storage shared by the workers (see :func:`make_storage`)
    :param run_cell: trains / evaluates one cell and writes its result file
    :param is_finished: whether a cell's result file exists
    """
    optuna.logging.set_verbosity(optuna.logging.WARNING)
    # The same seed in every worker: the grid ids index the sampler's shuffled grid.
    sampler = optuna.samplers.GridSampler({CELL_PARAM: list(cell_ids)}, seed=0)
    study = optuna.create_study(
        study_name=study_name(stage, cell_ids), storage=make_storage(storage), sampler=sampler, load_if_exists=True
    )
    _enqueue_retries(study, cell_ids, is_finished)

    def objective(trial: optuna.Trial) -> float:
        cell = trial.suggest_categorical(CELL_PARAM, list(cell_ids))
        if not is_finished(cell):
            run_cell(cell)
        return 0.0

    with warnings.catch_warnings():
        warnings.filterwarnings("ignore", message=".*GridSampler.*re-evaluating.*")
        if not all(is_finished(c) for c in cell_ids):
            study.optimize(objective)
        # Enqueued retries left waiting because the grid's own stop came first.
        while study.get_trials(deepcopy=False, states=(TrialState.WAITING,)):
            study.optimize(objective, n_trials=1)


def _worker_entry(setup: Callable[[], None] | None, args: tuple) -> None:
    if setup is not None:
        setup()
    run_worker(*args)


def run_grid(
    stage: str,
    cell_ids: list[str],
    storage: str,
    run_cell: Callable[[str], None],
    is_finished: Callable[[str], bool],
    workers: int = 1,
    setup: Callable[[], None] | None = None,
) -> None:
    """Run the stage with ``workers`` local processes on one study (1: in this process).

    ``run_cell``, ``is_finished`` and ``setup`` must be picklable (module-level callables or
    ``functools.partial``) when ``workers > 1``.

    :param setup: called first in each spawned worker process (thread count, warning filters)

    :raises RuntimeError: when a worker process failed
    """
    if workers < 1:
        raise ValueError(f"--workers must be >= 1, got {workers}.")
    if not cell_ids:
        return
    workers = min(workers, sum(1 for c in cell_ids if not is_finished(c)) or 1)
    if workers == 1:
        run_worker(stage, cell_ids, storage, run_cell, is_finished)
        return
    context = multiprocessing.get_context("spawn")
    processes = [
        context.Process(
            target=_worker_entry,
            args=(setup, (stage, cell_ids, storage, run_cell, is_finished)),
            name=f"{stage}-worker-{i}",
        )
        for i in range(workers)
    ]
    for process in processes:
        process.start()
    for process in processes:
        process.join()
    failed = [p.name for p in processes if p.exitcode != 0]
    if failed:
        raise RuntimeError(
            f"Workers {failed} of stage {stage!r} failed (see their traceback above); rerun the command to resume."
        )
