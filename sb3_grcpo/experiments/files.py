"""The runner's file I/O in one place: atomic writes (a cell's files are never half-written), the one reader of a
cell's CSV files (``eval.csv``, ``train_episodes.csv`` and SB3's ``progress.csv``, plain as a run writes them or
xz-compressed as a committed snapshot stores them) and the compression a snapshot applies
(:func:`copy_compressed`, which :func:`sb3_grcpo.experiments.studies.snapshot_cells` uses)."""

from __future__ import annotations

import argparse
import io
import json
import lzma
import os
from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd

#: The SB3 logger's CSV file in a cell (or run) folder.
PROGRESS_FILE = "progress.csv"
#: A training cell's periodic deterministic evaluations.
EVAL_FILE = "eval.csv"
#: A training cell's training episodes (stochastic policy): end step, reward, cost, length.
TRAIN_EPISODES_FILE = "train_episodes.csv"
#: A cell's CSV files, which a committed snapshot stores xz-compressed.
CELL_CSV_FILES = (EVAL_FILE, TRAIN_EPISODES_FILE, PROGRESS_FILE)
#: A training cell's logs of its training (beside its evaluations): what a study whose cells a later study remade keeps
#: in the repository's history only (:attr:`~sb3_grcpo.experiments.studies.StudyPlan.logs_at`).
TRAINING_LOG_FILES = (TRAIN_EPISODES_FILE, PROGRESS_FILE)
#: The suffix of a compressed CSV file (``eval.csv.xz``), which pandas reads as it is.
COMPRESSED_SUFFIX = ".xz"


def write_atomic(path: Path, text: str) -> None:
    """Write ``text`` to ``path`` through a temporary file and a rename (never a half-written file)."""
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(f".{path.name}.{os.getpid()}.tmp")
    tmp.write_text(text)
    os.replace(tmp, path)


def write_bytes_atomic(path: Path, data: bytes) -> None:
    """Write ``data`` to ``path`` through a temporary file and a rename (never a half-written file)."""
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(f".{path.name}.{os.getpid()}.tmp")
    tmp.write_bytes(data)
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


def palette_png(png: bytes) -> bytes:
    """A PNG image re-encoded with a palette of at most 256 colours (Pillow's fast octree quantiser, then its
    optimised encoder): a line plot's figure in about a quarter of the bytes, with its look kept.

    :param png: the image, as a PNG file's bytes
    :return: the palette PNG's bytes
    """
    from PIL import Image

    image = Image.open(io.BytesIO(png)).convert("RGBA")
    out = io.BytesIO()
    image.quantize(colors=256, method=Image.Quantize.FASTOCTREE).save(out, format="PNG", optimize=True)
    return out.getvalue()


def save_figure(figure: Any, path: str | Path, **savefig_kwargs: Any) -> None:
    """Write a matplotlib figure as a palette PNG (:func:`palette_png`), through a temporary file and a rename.

    :param figure: the figure
    :param path: the PNG file
    :param savefig_kwargs: passed to ``figure.savefig`` (e.g. ``dpi``, ``bbox_inches``)
    """
    buffer = io.BytesIO()
    figure.savefig(buffer, format="png", **savefig_kwargs)
    write_bytes_atomic(Path(path), palette_png(buffer.getvalue()))


def write_csv(path: Path, frame: pd.DataFrame) -> None:
    write_atomic(path, frame.to_csv(index=False))


def cell_csv(folder: str | Path, name: str) -> Path | None:
    """Where a cell's CSV file is: ``folder/name`` as a run writes it, else its compressed copy ``folder/name.xz``
    (a committed snapshot's).

    :param folder: a cell folder, or a run folder that holds the file
    :param name: the plain file's name, e.g. :data:`EVAL_FILE`
    :return: the path, or None when the folder holds neither
    """
    for path in (Path(folder) / name, Path(folder) / f"{name}{COMPRESSED_SUFFIX}"):
        if path.is_file():
            return path
    return None


def read_cell_csv(folder: str | Path, name: str) -> pd.DataFrame:
    """A cell's CSV file, plain or compressed (:func:`cell_csv`).

    :param folder: a cell folder, or a run folder that holds the file
    :param name: the plain file's name, e.g. :data:`EVAL_FILE`
    :return: the table; an empty one when the file is missing or empty (a run that logged nothing yet)
    """
    path = cell_csv(folder, name)
    if path is None:
        return pd.DataFrame()
    try:
        return pd.read_csv(path)
    except pd.errors.EmptyDataError:
        return pd.DataFrame()


def read_progress(folder: str | Path) -> pd.DataFrame:
    """A folder's ``progress.csv`` (SB3's CSV logger: one row per update, a column per logged key), plain or
    compressed: :func:`read_cell_csv` of :data:`PROGRESS_FILE`.

    :param folder: a cell folder, or a run folder that holds the file
    :return: the table; an empty one when the file is missing or empty (a run that logged nothing yet)
    """
    return read_cell_csv(folder, PROGRESS_FILE)


def compressed_bytes(data: bytes) -> bytes:
    """``data`` xz-compressed (LZMA2 at preset 9, extreme, with a CRC-32 check; ``xz -9e -C crc32`` reads and writes
    the format): the same bytes for the same input, and on the cells' CSV files about 14% smaller than gzip -9."""
    return lzma.compress(data, format=lzma.FORMAT_XZ, check=lzma.CHECK_CRC32, preset=9 | lzma.PRESET_EXTREME)


def compact_json(data: bytes) -> bytes:
    """A JSON document without its indentation (``,`` and ``:`` with no spaces, one line): the same values, keys in the
    same order, floats written as Python's shortest round-trip form, so a reader gets back what the original held."""
    return json.dumps(json.loads(data), separators=(",", ":")).encode() + b"\n"


def copy_compressed(folder: str | Path, name: str, dest: str | Path) -> Path | None:
    """Copy a cell's CSV file into ``dest`` compressed, as a committed snapshot stores it: ``folder/name`` (a run's
    plain file) as ``dest/name.xz`` (:func:`compressed_bytes`), or ``folder/name.xz`` as it is; written through a
    temporary file and a rename.

    :param folder: the cell folder
    :param name: the plain file's name, e.g. :data:`EVAL_FILE`
    :param dest: the snapshot's cell folder (created)
    :return: the written file, or None when ``folder`` holds neither form
    """
    source = cell_csv(folder, name)
    if source is None:
        return None
    data = source.read_bytes()
    target = Path(dest) / f"{name}{COMPRESSED_SUFFIX}"
    write_bytes_atomic(target, data if source.name.endswith(COMPRESSED_SUFFIX) else compressed_bytes(data))
    return target


def labelled_folder(text: str) -> tuple[str, Path]:
    """A command-line ``LABEL=PATH`` of a results or snapshot folder (a bare path is labelled by its name), as the
    benchmark scripts take it (an ``argparse`` type).

    :raises argparse.ArgumentTypeError: when the path is not a folder
    """
    label, _, path = text.rpartition("=")
    folder = Path(path)
    if not folder.is_dir():
        raise argparse.ArgumentTypeError(f"{folder} is not a folder: pass a results folder or a snapshot's cells folder.")
    return label or folder.name, folder
