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
  older than :func:`grace_seconds` belongs to a dead worker (killed, its machine gone) and is failed
  (:func:`fail_stale_trials`), so no stale RUNNING trial stays behind;
- before the grace period is over, ``GridSampler`` hands a dead worker's cell out again once every other cell
  has started (Optuna's own rule for running grid points); the cell's file lock, which the OS released with
  the dead process, lets the new trial run it (see :func:`~sb3_grcpo.experiments.cells.claim_cell`), and a
  cell another live worker holds is waited for, never run twice at once;
- a cell whose trial ended without a result on disk (an exception, a failed stale trial, a deleted or
  truncated result file) is enqueued again, until every cell of the grid is finished.

The default storage is a ``JournalFileStorage`` file in the results folder. The heartbeat interval is
:data:`HEARTBEAT_SECONDS` (``SB3_GRCPO_HEARTBEAT_SECONDS`` sets it for every worker started with that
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
import time
import warnings
from collections.abc import Callable, Iterator
from contextlib import contextmanager
from pathlib import Path

import optuna
from optuna.storages import BaseStorage
from optuna.trial import FrozenTrial, TrialState

CELL_PARAM = "cell"
#: Seconds between two heartbeats of a running trial (default of ``SB3_GRCPO_HEARTBEAT_SECONDS``).
HEARTBEAT_SECONDS = 60
#: A running trial without a heartbeat for this many intervals is a dead worker's.
GRACE_INTERVALS = 3
#: The user attribute that carries a journal trial's last heartbeat (seconds since the epoch).
HEARTBEAT_ATTR = "heartbeat"


def heartbeat_seconds() -> int:
    """The heartbeat interval: ``SB3_GRCPO_HEARTBEAT_SECONDS`` or :data:`HEARTBEAT_SECONDS`.

    :raises ValueError: when the variable is not a positive integer
    """
    text = os.environ.get("SB3_GRCPO_HEARTBEAT_SECONDS", str(HEARTBEAT_SECONDS))
    if not text.isdigit() or int(text) < 1:
        raise ValueError(f"SB3_GRCPO_HEARTBEAT_SECONDS must be a positive integer of seconds, got {text!r}.")
    return int(text)


def grace_seconds() -> int:
    """How long a running trial may go without a heartbeat before it counts as a dead worker's."""
    return GRACE_INTERVALS * heartbeat_seconds()


def storage_spec(storage: str | None, results_dir: Path) -> str:
    """The storage a stage's workers share: ``--storage`` as given, or ``<results_dir>/optuna.journal``."""
    return str(results_dir / "optuna.journal") if storage is None else storage


def make_storage(storage: str) -> BaseStorage:
    """An RDB URL (``sqlite:///...``, ``postgresql+psycopg://...``; anything with ``://``) becomes an
    ``RDBStorage`` with Optuna's heartbeat; any other string is the path of a JournalFileStorage file
    (created when missing)."""
    if "://" in storage:
        with warnings.catch_warnings():
            warnings.simplefilter("ignore", optuna.exceptions.ExperimentalWarning)
            return optuna.storages.RDBStorage(storage, heartbeat_interval=heartbeat_seconds(), grace_period=grace_seconds())
    path = Path(storage)
    path.parent.mkdir(parents=True, exist_ok=True)
    repair_journal(path)
    return optuna.storages.JournalStorage(optuna.storages.journal.JournalFileBackend(str(path)))


def repair_journal(path: Path) -> str | None:
    """Drop a record cut off at the end of a journal file (a worker killed while writing, a full disk).

    Optuna ignores such a record when it reads the file, but the next record written would be glued to it
    and the file unreadable. Under the journal's own lock (writers hold it while they append), the cut
    record is copied to ``<path>.cut-<time>`` and removed; what it recorded (at most one trial's last
    update) is lost, the cells' result files are not: a trial left RUNNING by it is failed once stale.

    :return: the message printed, or None when the file ends with a complete record
    """
    if not path.is_file() or path.stat().st_size == 0:
        return None
    lock = optuna.storages.journal.JournalFileSymlinkLock(str(path))
    lock.acquire()
    try:
        data = path.read_bytes()
        if data.endswith(b"\n"):
            return None
        end = data.rfind(b"\n") + 1
        backup = path.with_name(f"{path.name}.cut-{int(time.time())}")
        backup.write_bytes(data[end:])
        with path.open("r+b") as handle:
            handle.truncate(end)
    finally:
        lock.release()
    message = f"The Optuna journal {path} ended in a cut record ({len(data) - end} bytes, kept in {backup}): removed it."
    print(message, flush=True)
    return message


def has_optuna_heartbeat(storage: BaseStorage) -> bool:
    """Whether Optuna records the heartbeat of the trials in ``storage`` itself (an RDB storage)."""
    return isinstance(storage, optuna.storages.RDBStorage)


def study_name(stage: str, cell_ids: list[str]) -> str:
    """One study per stage and cell list (``stage-<hash of the ids>``)."""
    digest = hashlib.sha1("\n".join(cell_ids).encode()).hexdigest()[:10]
    return f"{stage}-{digest}"


def _trial_cell(trial: FrozenTrial) -> str | None:
    """The cell a trial ran or will run: its sampled parameter, or the fixed one of an enqueued trial."""
    return trial.params.get(CELL_PARAM, trial.system_attrs.get("fixed_params", {}).get(CELL_PARAM))


def fail_stale_trials(study: optuna.Study, storage: BaseStorage, now: float | None = None) -> list[int]:
    """Fail the running trials of dead workers: Optuna's ``fail_stale_trials`` on an RDB storage, and on a
    journal file the trials whose :data:`HEARTBEAT_ATTR` (or, before the first, their start) is older than
    :func:`grace_seconds`.

    :param storage: the study's storage (as :func:`make_storage` made it)
    :return: the numbers of the journal trials failed here (Optuna's own are not reported)
    """
    if has_optuna_heartbeat(storage):
        with warnings.catch_warnings():
            warnings.simplefilter("ignore", optuna.exceptions.ExperimentalWarning)
            optuna.storages.fail_stale_trials(study)
        return []
    now = time.time() if now is None else now
    failed = []
    for trial in study.get_trials(deepcopy=False, states=(TrialState.RUNNING,)):
        start = trial.datetime_start.timestamp() if trial.datetime_start is not None else now
        if now - float(trial.user_attrs.get(HEARTBEAT_ATTR, start)) > grace_seconds():
            failed.append(trial.number)
    if failed:
        # Told through a plain sampler: GridSampler's after_trial may stop the study, outside of optimize an error.
        teller = optuna.load_study(study_name=study.study_name, storage=storage, sampler=optuna.samplers.RandomSampler())
        for number in failed:
            teller.tell(number, state=TrialState.FAIL, skip_if_finished=True)
    return failed


@contextmanager
def journal_heartbeat(storage: BaseStorage, trial: optuna.Trial) -> Iterator[None]:
    """Renew ``trial``'s :data:`HEARTBEAT_ATTR` every :func:`heartbeat_seconds` while the block runs (a thread);
    nothing on an RDB storage, where Optuna's own heartbeat thread does it."""
    if has_optuna_heartbeat(storage):
        yield
        return
    interval = heartbeat_seconds()
    stop = threading.Event()

    def beat() -> None:
        while not stop.wait(interval):
            trial.set_user_attr(HEARTBEAT_ATTR, time.time())

    trial.set_user_attr(HEARTBEAT_ATTR, time.time())
    thread = threading.Thread(target=beat, name=f"heartbeat-{trial.number}", daemon=True)
    thread.start()
    try:
        yield
    finally:
        stop.set()
        thread.join()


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
