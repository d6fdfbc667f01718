"""Run a stage's grid of cells on Optuna: a ``GridSampler`` over the cell ids in a shared storage.

One study per stage and cell list; every worker (a local process, or a process on another machine
pointed at the same ``--storage`` RDB URL) runs ``study.optimize`` on it, and the sampler hands out
distinct cells. Optuna does the scheduling; this module only maps a trial to a cell and keeps the
"finished" test on disk:

- a cell is finished when its result file exists (written atomically last), and its trial is then
  skipped in O(1), so a rerun is cheap;
- every running trial has a heartbeat: Optuna's own on an RDB storage (``RDBStorage(heartbeat_interval=...,
  grace_period=...)``, failed by Optuna before each new trial), and on a journal file (which has no heartbeat
  in Optuna) a ``heartbeat`` user attribute that a thread of the worker renews. A trial whose heartbeat is
  older than :func:`~sb3_grcpo.optuna_storage.grace_seconds` belongs to a dead worker (killed, its machine gone) and is failed
  (:func:`~sb3_grcpo.optuna_storage.fail_stale_trials`), so no stale RUNNING trial stays behind;
- before the grace period is over, ``GridSampler`` hands a dead worker's cell out again once every other cell
  has started (Optuna's own rule for running grid points); the cell's file lock, which the OS released with
  the dead process, lets the new trial run it (see :func:`~sb3_grcpo.experiments.cells.claim_cell`), and a
  cell another live worker holds is waited for, never run twice at once;
- a cell whose trial ended without a result on disk (an exception, a failed stale trial, a deleted or
  truncated result file) is enqueued again, until every cell of the grid is finished.

The default storage is a ``JournalFileStorage`` file in the results folder. The heartbeat interval is
:data:`~sb3_grcpo.optuna_storage.HEARTBEAT_SECONDS` (``SB3_GRCPO_HEARTBEAT_SECONDS`` sets it for every worker started with that
environment; all workers of a study should agree on it).
"""

from __future__ import annotations

import hashlib
import json
import multiprocessing
import os
import signal
import socket
import threading
import warnings
from collections.abc import Callable, Iterator
from contextlib import contextmanager
from pathlib import Path

import optuna
from optuna.storages import BaseStorage
from optuna.trial import FrozenTrial, TrialState

from sb3_grcpo.optuna_storage import (
    fail_stale_trials,
    journal_heartbeat,
    make_storage,
)

CELL_PARAM = "cell"


def storage_spec(storage: str | None, results_dir: Path) -> str:
    """The storage a stage's workers share: ``--storage`` as given, or ``<results_dir>/optuna.journal``."""
    return str(results_dir / "optuna.journal") if storage is None else storage


def study_name(stage: str, cell_ids: list[str]) -> str:
    """One study per stage and cell list (``stage-<hash of the ids>``)."""
    digest = hashlib.sha1("\n".join(cell_ids).encode()).hexdigest()[:10]
    return f"{stage}-{digest}"


def _trial_cell(trial: FrozenTrial) -> str | None:
    """The cell a trial ran or will run: its sampled parameter, or the user attribute an enqueued trial carries
    (:func:`_enqueue_retries` sets both, so no private attribute of Optuna's is read)."""
    return trial.params.get(CELL_PARAM, trial.user_attrs.get(CELL_PARAM))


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
            study.enqueue_trial({CELL_PARAM: cell}, user_attrs={CELL_PARAM: cell}, skip_if_exists=False)


def _unvisited_cells(study: optuna.Study, cell_ids: list[str]) -> list[str]:
    """The cells with no ended trial: those the grid still hands out (never started, or running)."""
    ended = {_trial_cell(t) for t in study.get_trials(deepcopy=False) if t.state.is_finished()}
    return [cell for cell in cell_ids if cell not in ended]


def open_study(stage: str, cell_ids: list[str], storage: str) -> tuple[optuna.Study, BaseStorage]:
    """The stage's study (created when missing, with an RDB's tables) and its storage."""
    optuna.logging.set_verbosity(optuna.logging.WARNING)
    # The same seed in every worker: the grid ids index the sampler's shuffled grid.
    sampler = optuna.samplers.GridSampler({CELL_PARAM: list(cell_ids)}, seed=0)
    try:
        shared = make_storage(storage)
        study = optuna.create_study(
            study_name=study_name(stage, cell_ids), storage=shared, sampler=sampler, load_if_exists=True
        )
    except json.JSONDecodeError as error:  # a journal file damaged before its end
        raise ValueError(
            f"The Optuna journal {storage} is damaged ({error}): it cannot be read. The finished cells are kept on "
            "disk: move the journal away (or pass another --storage) and rerun; finished cells are skipped."
        ) from None
    return study, shared


def run_worker(
    stage: str,
    cell_ids: list[str],
    storage: str,
    run_cell: Callable[[str], None],
    is_finished: Callable[[str], bool],
) -> None:
    """One worker: take cells from the stage's study until every cell of the grid is finished.

    :param stage: the stage name (part of the study name)
    :param cell_ids: every cell of the stage (the grid)
    :param storage: the Optuna storage shared by the workers (see :func:`make_storage`)
    :param run_cell: trains / evaluates one cell and writes its result file
    :param is_finished: whether a cell's result file exists (and is complete)

    :raises RuntimeError: when ``run_cell`` returned but left its cell unfinished
    """
    study, shared = open_study(stage, cell_ids, storage)
    worker = f"{socket.gethostname()}:{os.getpid()}"

    def objective(trial: optuna.Trial) -> float:
        cell = trial.suggest_categorical(CELL_PARAM, list(cell_ids))
        trial.set_user_attr("worker", worker)
        if not is_finished(cell):
            with journal_heartbeat(shared, trial):
                run_cell(cell)
            if not is_finished(cell):
                raise RuntimeError(f"Cell {cell} ran but has no (complete) result file.")
        return 0.0

    with warnings.catch_warnings():
        warnings.filterwarnings("ignore", message=".*GridSampler.*re-evaluating.*")
        fail_stale_trials(study, shared)
        if any(not is_finished(c) for c in _unvisited_cells(study, cell_ids)):
            study.optimize(objective)  # the grid: until every cell has an ended trial
        while True:
            # Cells whose trial ended without a result (a failed or stale trial): their retries, one at a time.
            fail_stale_trials(study, shared)
            missing = [c for c in cell_ids if not is_finished(c)]
            if not missing:
                return
            _enqueue_retries(study, missing, is_finished)
            study.optimize(objective, n_trials=1)


def _exit_on_sigterm(signum: int, frame: object) -> None:
    raise SystemExit(128 + signum)


@contextmanager
def _terminated_with(processes: list[multiprocessing.process.BaseProcess]) -> Iterator[None]:
    """Stop the worker processes when the stage stops: on an exception, and on SIGTERM (``kill PID``), which
    would otherwise end only this process and leave its workers taking cells until the study is done.

    A worker stopped this way leaves its cell unfinished, to be run again by the next run of the stage.
    """
    on_main_thread = threading.current_thread() is threading.main_thread()
    previous = signal.signal(signal.SIGTERM, _exit_on_sigterm) if on_main_thread else None
    try:
        yield
    finally:
        if previous is not None:  # None: not on the main thread, or a handler installed outside Python
            signal.signal(signal.SIGTERM, previous)
        for process in processes:
            if process.is_alive():
                process.terminate()
        for process in processes:
            if process.pid is not None:
                process.join()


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
    # Workers that start together on an empty database would each create its tables: one creates them first.
    open_study(stage, cell_ids, storage)
    context = multiprocessing.get_context("spawn")
    processes = [
        context.Process(
            target=_worker_entry,
            args=(setup, (stage, cell_ids, storage, run_cell, is_finished)),
            name=f"{stage}-worker-{i}",
        )
        for i in range(workers)
    ]
    with _terminated_with(processes):
        for process in processes:
            process.start()
        for process in processes:
            process.join()
    failed = [p.name for p in processes if p.exitcode != 0]
    if failed:
        raise RuntimeError(
            f"Workers {failed} of stage {stage!r} failed (see their traceback above); rerun the command to resume."
        )
