"""Optuna storages that survive dead workers: the one place that makes a storage from a ``--storage`` string
and keeps its running trials' heartbeats.

Used by the experiment runner's grid (:mod:`sb3_grcpo.experiments.grid`) and by the RL Zoo plugin's
``-optimize`` (:mod:`zoo_plugin.registration`). An RDB storage (``sqlite:///...``, ``postgresql+psycopg://...``)
gets Optuna's own heartbeat; a journal file, which has none in Optuna, gets a ``heartbeat`` user attribute
renewed by a thread (:func:`journal_heartbeat`). A trial whose heartbeat is older than :func:`grace_seconds`
belongs to a dead worker and is failed (:func:`fail_stale_trials`). The heartbeat interval is
:data:`HEARTBEAT_SECONDS` (``SB3_GRCPO_HEARTBEAT_SECONDS`` sets it for every process started with that
environment; all workers of a study should agree on it).
"""

from __future__ import annotations

import os
import threading
import time
import warnings
from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path

import optuna
from optuna.storages import BaseStorage
from optuna.trial import TrialState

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
