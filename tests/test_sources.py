"""The PPO source that ships with the package (``sb3_grcpo.sources``): it loads with ``GRPCPO.load_source`` and acts
as the committed source it was made from, ``sb3-grcpo export-source`` writes the zip of the design card, and
``strip_optimizer_state`` keeps the policy and drops the optimizer's moments."""

from __future__ import annotations

import zipfile
from pathlib import Path

import numpy as np
import pytest
from stable_baselines3 import PPO

from sb3_grcpo import GRPCPO, sources
from sb3_grcpo.experiments.cli import main

REPO = Path(__file__).resolve().parents[1]
#: The source cell of the committed evaluation the shipped source was made from.
COMMITTED = REPO / "benchmarks/results/evaluation/cells/source/HopperTilt-v4/ppo/seed0"
TARGET = "HopperLongLeg-v4"


def observations(n: int = 256) -> np.ndarray:
    """A fixed batch of (normalised) Hopper observations."""
    return np.random.default_rng(0).normal(scale=2.0, size=(n, 11)).astype(np.float32)


def actions_and_statistics(model: GRPCPO) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The deterministic actions of ``model`` on :func:`observations` and its env's VecNormalize mean and variance."""
    vec_normalize = model.get_vec_normalize_env()
    assert vec_normalize is not None, "the source's VecNormalize statistics did not come with it"
    actions, _ = model.predict(observations(), deterministic=True)
    return actions, vec_normalize.obs_rms.mean, vec_normalize.obs_rms.var


def test_the_shipped_source_acts_as_the_committed_one():
    if not COMMITTED.is_dir():
        pytest.skip("not a checkout: the committed evaluation's cells are not here")
    assert sources.available() == ["HopperTilt-v4"]
    shipped = GRPCPO.load_source(sources.path("HopperTilt-v4"), env=TARGET)
    committed = GRPCPO.load_source(COMMITTED, env=TARGET)
    for ours, theirs in zip(actions_and_statistics(shipped), actions_and_statistics(committed), strict=True):
        np.testing.assert_array_equal(ours, theirs)
    assert np.abs(actions_and_statistics(shipped)[0]).max() > 0.1  # a trained policy acts, it does not sit at zero


def test_export_source_writes_the_cards_zip_and_its_statistics(tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    assert main(["export-source", "HopperTilt-v4", "-o", "ppo_hopper.zip"]) == 0
    assert (tmp_path / "ppo_hopper.zip").is_file() and (tmp_path / "ppo_hopper/vecnormalize.pkl").is_file()
    exported = GRPCPO.load_source("ppo_hopper.zip", env=TARGET)  # the design card's line
    shipped = GRPCPO.load_source(sources.path("HopperTilt-v4"), env=TARGET)
    for ours, theirs in zip(actions_and_statistics(exported), actions_and_statistics(shipped), strict=True):
        np.testing.assert_array_equal(ours, theirs)
    model, statistics = sources.export("HopperTilt-v4", tmp_path / "again" / "hopper")  # ".zip" is added
    assert model == tmp_path / "again/hopper.zip" and statistics == tmp_path / "again/hopper/vecnormalize.pkl"
    assert model.read_bytes() == (sources.path("HopperTilt-v4") / sources.MODEL_FILE).read_bytes()


def test_a_source_that_does_not_ship_is_refused_with_the_ones_that_do(capsys):
    with pytest.raises(ValueError, match=r"No shipped source for 'AntTilt-v4': the package ships \['HopperTilt-v4'\]"):
        sources.path("AntTilt-v4")
    with pytest.raises(SystemExit):
        main(["export-source", "AntTilt-v4", "-o", "ppo_ant.zip"])
    assert "invalid choice: 'AntTilt-v4'" in capsys.readouterr().err


def test_strip_optimizer_state_keeps_the_policy_and_drops_the_moments(tmp_path):
    ppo = PPO("MlpPolicy", "Pendulum-v1", n_steps=64, batch_size=32, n_epochs=1, seed=0, policy_kwargs=dict(net_arch=[8]))
    ppo.learn(64)  # one update: Adam has moments now
    assert ppo.policy.optimizer.state_dict()["state"]
    ppo.save(tmp_path / "full.zip")
    stripped = sources.strip_optimizer_state(tmp_path / "full.zip", tmp_path / "policy.zip")
    loaded, full = PPO.load(stripped), PPO.load(tmp_path / "full.zip")
    assert loaded.policy.optimizer.state_dict()["state"] == {}
    assert loaded.policy.optimizer.param_groups[0]["lr"] == full.policy.optimizer.param_groups[0]["lr"]
    batch = np.random.default_rng(1).normal(size=(32, 3)).astype(np.float32)
    np.testing.assert_array_equal(loaded.predict(batch, deterministic=True)[0], full.predict(batch, deterministic=True)[0])
    with zipfile.ZipFile(stripped) as ours, zipfile.ZipFile(tmp_path / "full.zip") as theirs:
        assert ours.namelist() == theirs.namelist()
        assert ours.read("policy.pth") == theirs.read("policy.pth")
        assert len(ours.read("policy.optimizer.pth")) < len(theirs.read("policy.optimizer.pth"))


def test_strip_optimizer_state_refuses_what_is_no_checkpoint(tmp_path):
    (tmp_path / "notes.zip").write_text("not a zip")
    with pytest.raises(ValueError, match="not an SB3 checkpoint"):
        sources.strip_optimizer_state(tmp_path / "notes.zip", tmp_path / "out.zip")
    with zipfile.ZipFile(tmp_path / "other.zip", "w") as archive:
        archive.writestr("data", "{}")
    with pytest.raises(ValueError, match="has no policy.optimizer.pth"):
        sources.strip_optimizer_state(tmp_path / "other.zip", tmp_path / "out.zip")
    with pytest.raises(ValueError, match="writes a copy"):
        sources.strip_optimizer_state(tmp_path / "other.zip", tmp_path / "other.zip")

