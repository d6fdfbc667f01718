"""A cell's CSV files plain (as a run writes them) or xz-compressed (as a committed snapshot stores them): the one
reader takes either, the compression is deterministic, the snapshot compresses, and the report of a compressed
snapshot is the report of the plain one."""

from __future__ import annotations

import json
import lzma
import shutil
from pathlib import Path

import pandas as pd
import pytest

from sb3_grcpo.experiments.files import (
    CELL_CSV_FILES,
    EVAL_FILE,
    PROGRESS_FILE,
    cell_csv,
    compressed_bytes,
    copy_compressed,
    read_cell_csv,
    read_progress,
)
from sb3_grcpo.experiments.studies import snapshot_cells

REPO = Path(__file__).resolve().parents[1]
#: A small committed snapshot (4 GRPCPO cells with their progress.csv): the floored-limit rerun of the cost measures.
FLOOR_CELLS = REPO / "benchmarks/results/cost_measure/floor/cells"


def frame() -> pd.DataFrame:
    return pd.DataFrame({"timesteps": [10, 20, 30], "mean_reward": [1.5, 2.25, -0.125], "note": ["a", "b", "c"]})


def test_a_cell_csv_is_read_plain_or_compressed(tmp_path):
    plain, packed = tmp_path / "plain", tmp_path / "packed"
    plain.mkdir()
    frame().to_csv(plain / EVAL_FILE, index=False)
    assert copy_compressed(plain, EVAL_FILE, packed) == packed / "eval.csv.xz"
    assert not (packed / EVAL_FILE).exists() and copy_compressed(plain, PROGRESS_FILE, packed) is None
    assert copy_compressed(packed, EVAL_FILE, tmp_path / "again").read_bytes() == (packed / "eval.csv.xz").read_bytes()
    assert cell_csv(plain, EVAL_FILE) == plain / EVAL_FILE and cell_csv(packed, EVAL_FILE) == packed / "eval.csv.xz"
    pd.testing.assert_frame_equal(read_cell_csv(plain, EVAL_FILE), frame())
    pd.testing.assert_frame_equal(read_cell_csv(packed, EVAL_FILE), frame())
    (packed / EVAL_FILE).write_text("timesteps\n99\n")  # a plain file (a run's) is read before a compressed one
    assert read_cell_csv(packed, EVAL_FILE)["timesteps"].tolist() == [99]


def test_a_missing_or_empty_cell_csv_reads_as_an_empty_table(tmp_path):
    assert cell_csv(tmp_path, PROGRESS_FILE) is None and read_progress(tmp_path).empty
    (tmp_path / "progress.csv.xz").write_bytes(compressed_bytes(b""))  # a run that logged nothing yet, compressed
    assert cell_csv(tmp_path, PROGRESS_FILE) == tmp_path / "progress.csv.xz" and read_progress(tmp_path).empty


def test_the_compression_is_deterministic_and_plain_xz():
    data = frame().to_csv(index=False).encode() * 50
    packed = compressed_bytes(data)
    assert packed == compressed_bytes(data) and lzma.decompress(packed) == data
    assert packed[:6] == b"\xfd7zXZ\x00"  # the xz magic: xz and pandas read it
    assert len(packed) < len(data) / 5


def test_the_snapshot_stores_a_finished_cells_csvs_compressed_and_no_training_model(tmp_path):
    results, dest = tmp_path / "runs", tmp_path / "snapshot"
    cell = results / "train/HopperLongLeg-v4/grpcpo/seed0"
    cell.mkdir(parents=True)
    (results / "manifest.json").write_text("{}")
    for name in CELL_CSV_FILES:
        frame().to_csv(cell / name, index=False)
    result = {"env": "HopperLongLeg-v4", "seed": 0, "final_eval": {"mean_reward": 1801.81411222, "episode_costs": [2.0, 0.1]}}
    (cell / "result.json").write_text(json.dumps(result, indent=1))
    (cell / "model.zip").write_bytes(b"not copied")
    unfinished = results / "train/HopperLongLeg-v4/grpcpo/seed1"  # no result.json yet: a worker still runs it
    unfinished.mkdir()
    frame().to_csv(unfinished / EVAL_FILE, index=False)
    (tmp_path / "summary.csv").write_text("x\n1\n")
    for _ in range(2):  # a second snapshot over the first gives the same files
        written = snapshot_cells(results, dest)
    assert written[0] == dest / "manifest.json" and written[-1] == dest / "train/HopperLongLeg-v4/grpcpo/seed0/result.json"
    copied = dest / "train/HopperLongLeg-v4/grpcpo/seed0"
    assert sorted(p.name for p in copied.iterdir()) == [
        "eval.csv.xz",
        "progress.csv.xz",
        "result.json",
        "train_episodes.csv.xz",
    ]
    for name in CELL_CSV_FILES:
        assert (copied / f"{name}.xz").read_bytes() == compressed_bytes((cell / name).read_bytes())
    stored = (copied / "result.json").read_text()
    assert json.loads(stored) == result and stored.count("\n") == 1  # the same values, on one line
    assert not (dest / "train/HopperLongLeg-v4/grpcpo/seed1").exists()
    with pytest.raises(ValueError, match="another folder"):
        snapshot_cells(results, results)
    with pytest.raises(ValueError, match="nothing to snapshot"):
        snapshot_cells(tmp_path / "empty", dest)


def test_the_report_of_a_compressed_snapshot_is_that_of_the_plain_one(tmp_path):
    if not FLOOR_CELLS.is_dir():
        pytest.skip("not a checkout: the committed snapshots are not here")
    from sb3_grcpo.experiments.report import write_report

    packed = tmp_path / "packed"
    shutil.copytree(FLOOR_CELLS, packed)
    assert list(packed.rglob("*.csv.xz")) and not list(packed.rglob("eval.csv"))
    plain = tmp_path / "plain"
    shutil.copytree(FLOOR_CELLS, plain)
    for path in plain.rglob("*.csv.xz"):
        path.with_suffix("").write_bytes(lzma.decompress(path.read_bytes()))
        path.unlink()
    write_report(packed, tmp_path / "report_packed")
    write_report(plain, tmp_path / "report_plain")
    written = sorted(p.name for p in (tmp_path / "report_plain").iterdir() if p.suffix in {".md", ".csv"})
    assert {"report.md", "limit_table.csv", "curves_eval.csv", "curves_train.csv"} <= set(written)
    for name in written:
        assert (tmp_path / "report_packed" / name).read_bytes() == (tmp_path / "report_plain" / name).read_bytes(), name
    assert len(pd.read_csv(tmp_path / "report_packed/curves_train.csv")) > 100  # the curves came from the .csv.xz files
    assert "no training log kept" not in (tmp_path / "report_packed/limit_table.md").read_text()  # progress.csv.xz read


def test_a_figure_is_written_as_a_palette_png_that_keeps_its_look(tmp_path):
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    import numpy as np
    from PIL import Image

    from sb3_grcpo.experiments.files import save_figure

    figure, axis = plt.subplots(figsize=(4, 3))
    steps = np.arange(100)
    axis.plot(steps, np.sin(steps / 10), label="reward")
    axis.fill_between(steps, np.sin(steps / 10) - 0.2, np.sin(steps / 10) + 0.2, alpha=0.2)
    axis.legend()
    full = tmp_path / "full.png"
    figure.savefig(full, dpi=80)
    save_figure(figure, tmp_path / "palette.png", dpi=80)
    plt.close(figure)
    original = np.asarray(Image.open(full).convert("RGB"), dtype=float)
    palette = Image.open(tmp_path / "palette.png")
    assert palette.mode == "P" and palette.size == Image.open(full).size
    assert (tmp_path / "palette.png").stat().st_size < 0.6 * full.stat().st_size
    assert np.abs(np.asarray(palette.convert("RGB"), dtype=float) - original).mean() < 2.0  # of 255


def test_a_snapshot_of_adopted_sources_keeps_only_the_training_cells(tmp_path):
    results, dest = tmp_path / "runs", tmp_path / "snapshot"
    for cell in (
        "source/HopperTilt-v4/ppo/seed0",
        "zero-shot/HopperLongLeg-v4/source/seed0",
        "train/HopperLongLeg-v4/grpcpo/seed0",
    ):
        (results / cell).mkdir(parents=True)
        (results / cell / "result.json").write_text("{}")
    (results / "manifest.json").write_text("{}")
    written = snapshot_cells(results, dest, kinds=("train",))
    assert [p.relative_to(dest).as_posix() for p in written] == [
        "manifest.json",
        "train/HopperLongLeg-v4/grpcpo/seed0/result.json",
    ]
    assert not (dest / "source").exists() and not (dest / "zero-shot").exists()


def test_a_labelled_folder_is_label_and_path_and_a_missing_folder_is_named(tmp_path):
    import argparse

    from sb3_grcpo.experiments.files import labelled_folder

    assert labelled_folder(f"pooled={tmp_path}") == ("pooled", tmp_path)
    assert labelled_folder(str(tmp_path)) == (tmp_path.name, tmp_path)
    with pytest.raises(argparse.ArgumentTypeError, match="is not a folder"):
        labelled_folder(f"x={tmp_path / 'missing'}")
