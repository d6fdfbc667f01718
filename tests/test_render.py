"""Headless rendering (MUJOCO_GL=egl, see conftest.py): every robot's ShortLeg and LongLeg bodies on screen,
``python -m rl_zoo3.record_video --algo grpcpo``, and ``sb3-grcpo report --clips`` (sb3_grcpo.videos)."""

from __future__ import annotations

import json
import os
import shutil
import subprocess
import sys
from pathlib import Path

import imageio.v3 as iio
import numpy as np
import pytest
from zoo_runs import TIMEOUT, ZOO_TINY, zoo_env, zoo_source

from sb3_grcpo import sources
from sb3_grcpo.envs import ROBOTS
from sb3_grcpo.videos import body_frame, side_by_side, write_clip

REPO = Path(__file__).resolve().parents[1]
#: The committed evaluation's cells: the report's clip test takes their results (the tables' rows) from there.
COMMITTED = REPO / "benchmarks/results/evaluation/cells"


@pytest.fixture(scope="module", autouse=True)
def headless_gl():
    """Skips (fails in CI) where MuJoCo gets no OpenGL context: Debian's EGL packages, see .ci/run and the README."""
    try:
        body_frame("HopperTilt-v4", width=16, height=16)
    except Exception as error:  # noqa: BLE001 - any failure to render means no usable GL here
        reason = f"no headless OpenGL for MuJoCo (MUJOCO_GL={os.environ.get('MUJOCO_GL')}): {type(error).__name__}: {error}"
        if os.environ.get("CI", "").lower() == "true":
            pytest.fail(f"CI must run the rendering tests: {reason}")
        pytest.skip(reason.splitlines()[0])


@pytest.mark.parametrize("robot", ROBOTS)
def test_short_and_long_leg_bodies_render_and_differ(robot):
    short, long = (
        body_frame(f"{robot}{variant}-v4", width=128, height=128).astype(int) for variant in ("ShortLeg", "LongLeg")
    )
    for frame in (short, long):
        assert frame.shape == (128, 128, 3)
        assert frame.std() > 20 and len(np.unique(frame.reshape(-1, 3), axis=0)) > 100  # not blank: a scene with a body
    changed = (np.abs(short - long).max(axis=2) > 40).sum()
    assert changed > 50, f"{robot}'s ShortLeg and LongLeg frames differ in {changed} pixels only"
    assert np.array_equal(short, body_frame(f"{robot}ShortLeg-v4", width=128, height=128))  # and only by the body


def test_clips_are_written_as_gif_and_mp4_side_by_side(tmp_path):
    a = [np.full((8, 6, 3), 10 * (i + 1), dtype=np.uint8) for i in range(3)]  # distinct (a GIF merges equal frames)
    b = [np.full((8, 4, 3), 200, dtype=np.uint8)] * 2
    frames = side_by_side([a, b], gap=2)
    assert len(frames) == 3 and frames[0].shape == (8, 12, 3) and (frames[2][:, 8:] == 200).all()  # b holds its last frame
    gif = iio.imread(write_clip(tmp_path / "c.gif", frames), index=None)
    assert gif.shape[:3] == (3, 8, 12)
    mp4 = write_clip(tmp_path / "c.mp4", [np.zeros((16, 16, 3), dtype=np.uint8)] * 5)
    assert mp4.read_bytes()[4:8] == b"ftyp"
    with pytest.raises(ValueError, match="use .mp4 or .gif"):
        write_clip(tmp_path / "c.avi", frames)
    with pytest.raises(ValueError, match="different heights"):
        side_by_side([a, [np.zeros((4, 4, 3), dtype=np.uint8)]])


def test_record_video_of_grpcpo_and_report_clips(tmp_path):
    env = zoo_env(tmp_path)
    env["MUJOCO_GL"] = "egl"
    zoo_source(tmp_path, env)
    train = ["-m", "rl_zoo3.train", "--algo", "grpcpo", "--env", "HopperShortLeg-v4", "-n", "512", "--seed", "0"]
    train += ["--num-threads", "1", "--eval-freq", "-1", "--hyperparams", *ZOO_TINY, "n_reference_episodes:3"]
    subprocess.run([sys.executable, *train], cwd=tmp_path, env=env, check=True, capture_output=True, timeout=TIMEOUT)
    record = ["-m", "rl_zoo3.record_video", "--algo", "grpcpo", "--env", "HopperShortLeg-v4", "-f", "logs", "-n", "20"]
    result = subprocess.run([sys.executable, *record], cwd=tmp_path, env=env, capture_output=True, text=True, timeout=TIMEOUT)
    assert result.returncode == 0, result.stderr[-3000:]
    run = tmp_path / "logs/grpcpo/HopperShortLeg-v4_1"
    (video,) = (run / "videos").glob("*.mp4")
    assert iio.imread(video).shape[0] >= 20

    # the report's clip: the shipped source unchanged next to a GRPCPO model (the zoo's, as that body's cell), in a
    # results folder with the committed evaluation's results of those cells
    root = tmp_path / "cells"
    source = root / "source/HopperTilt-v4/ppo/seed0"
    shutil.copytree(sources.path("HopperTilt-v4"), source)
    shutil.copyfile(COMMITTED / "source/HopperTilt-v4/ppo/seed0/result.json", source / "result.json")
    shutil.copytree(COMMITTED / "zero-shot/HopperShortLeg-v4/source/seed0", root / "zero-shot/HopperShortLeg-v4/source/seed0")
    shutil.copyfile(COMMITTED / "manifest.json", root / "manifest.json")
    grpcpo = root / "train/HopperShortLeg-v4/grpcpo/seed0"
    shutil.copytree(COMMITTED / "train/HopperShortLeg-v4/grpcpo/seed0", grpcpo)
    shutil.copyfile(run / "HopperShortLeg-v4.zip", grpcpo / "model.zip")
    shutil.copyfile(run / "HopperShortLeg-v4/vecnormalize.pkl", grpcpo / "vecnormalize.pkl")
    from sb3_grcpo.experiments.report import clips, write_report

    clips.CLIP_STEPS = 10
    try:
        report = write_report(root, tmp_path / "report", clips="gif").read_text()
    finally:
        clips.CLIP_STEPS = 100
    frames = iio.imread(tmp_path / "report/clips/HopperShortLeg-v4.gif", index=None)
    assert 1 < frames.shape[0] <= 11 and frames.shape[2] == 2 * 240 + 4  # source | GRPCPO
    assert "## Clips" in report and "HopperShortLeg-v4: the source unchanged (left) and GRPCPO (right)" in report
    assert json.loads((grpcpo / "result.json").read_text())["env"] == "HopperShortLeg-v4"
