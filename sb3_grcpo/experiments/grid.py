"""Run a stage's grid of cells on Optuna: a ``GridSampler`` over the cell ids in a shared storage.

One study per stage and cell list; every worker (a local process, or a process on another machine
pointed at the same ``--storage`` RDB URL) runs ``study.optimize`` on it, and the sampler hands out
distinct cells. Optuna does the scheduling; this module only maps a trial to a cell and keeps the
"finished" test on disk:

- a cell is finished when its result file exists (written atomically last), and its trial is then
  skipped in O(1), so a rerun is cheap;
- a killed worker leaves its trial RUNNING: ``GridSampler`` hands such cells out again once every
  other cell has started, and trials that a dead process on this host left behind are failed first;
- a cell whose earlier trial failed (an exception) or whose result file is gone is enqueued again.

The default storage is a ``JournalFileStorage`` file in the results folder.
"""

from __future__ import annotations

import hashlib
import multiprocessing
import os
import socket
import warnings
from collections.abc import Callable
from pathlib import Path

import optuna
from optuna.storages import BaseStorage
from optuna.trial import TrialState

CELL_PARAM = "cell"
OWNER_ATTR = "owner"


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


def _owner() -> str:
    return f"{socket.gethostname()}:{os.getpid()}"


def _pid_alive(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:
        return True
    return True


def _recover(study: optuna.Study, cell_ids: list[str], is_finished: Callable[[str], bool]) -> None:
    """Fail trials that a dead process on this host left RUNNING; enqueue cells whose trials all
    ended without a result on disk (a failure, or a deleted result)."""
    host = socket.gethostname()
    trials = study.get_trials(deepcopy=False)
    for trial in trials:
        owner = trial.user_attrs.get(OWNER_ATTR, "")
        if trial.state == TrialState.RUNNING and owner.startswith(f"{host}:"):
            if not _pid_alive(int(owner.rsplit(":", 1)[1])):
                study._storage.set_trial_state_values(trial._trial_id, TrialState.FAIL)
    trials = study.get_trials(deepcopy=False)
    for cell in cell_ids:
        if is_finished(cell):
            continue
        mine = [
            t
            for t in trials
            if t.params.get(CELL_PARAM) == cell or t.system_attrs.get("fixed_params", {}).get(CELL_PARAM) == cell
        ]
        live = [t for t in mine if t.state in (TrialState.RUNNING, TrialState.WAITING)]
        if mine and not live:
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
    _recover(study, cell_ids, is_finished)

    def objective(trial: optuna.Trial) -> float:
        trial.set_user_attr(OWNER_ATTR, _owner())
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


def _worker_entry(args: tuple) -> None:
    import torch

    torch.set_num_threads(1)
    from sb3_grcpo.experiments.cli import quiet_warnings

    quiet_warnings()
    run_worker(*args)


def run_grid(
    stage: str,
    cell_ids: list[str],
    storage: str,
    run_cell: Callable[[str], None],
    is_finished: Callable[[str], bool],
    workers: int = 1,
) -> None:
    """Run the stage with ``workers`` local processes on one study (1: in this process).

    ``run_cell`` and ``is_finished`` must be picklable (module-level callables or ``functools.partial``)
    when ``workers > 1``.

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
            target=_worker_entry, args=((stage, cell_ids, storage, run_cell, is_finished),), name=f"{stage}-worker-{i}"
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
