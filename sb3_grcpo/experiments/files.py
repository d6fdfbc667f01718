"""The runner's file I/O in one place: atomic writes (a cell's files are never half-written) and the one
reader of SB3's ``progress.csv`` (the per-update log every training cell keeps)."""

from __future__ import annotations

import json
import os
from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd

#: The SB3 logger's CSV file in a cell (or run) folder.
PROGRESS_FILE = "progress.csv"


def write_atomic(path: Path, text: str) -> None:
    """Write ``text`` to ``path`` through a temporary file and a rename (never a half-written file)."""
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(f".{path.name}.{os.getpid()}.tmp")
    tmp.write_text(text)
    os.replace(tmp, path)


def write_json(path: Path, data: dict[str, Any]) -> None:
    write_atomic(path, json.dumps(data, indent=1, default=_json_default))


def _json_default(value: Any) -> Any:
    if isinstance(value, (np.floating, np.integer)):
        return value.item()
    if isinstance(value, np.ndarray):
        return value.tolist()
    if isinstance(value, Path):
        return str(value)
    return str(value)


def write_csv(path: Path, frame: pd.DataFrame) -> None:
    write_atomic(path, frame.to_csv(index=False))


def read_progress(folder: str | Path) -> pd.DataFrame:
    """A folder's ``progress.csv`` (SB3's CSV logger: one row per update, a column per logged key).

    :param folder: a cell folder, or a run folder that holds the file
    :return: the table; an empty one when the file is missing or empty (a run that logged nothing yet)
    """
    path = Path(folder) / PROGRESS_FILE
    if not path.is_file() or path.stat().st_size == 0:
        return pd.DataFrame()
    return pd.read_csv(path)
