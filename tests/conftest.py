import os

import pytest
import torch as th

# One torch thread per test process: with pytest-xdist on 2 cores, more threads only contend.
th.set_num_threads(1)
os.environ.setdefault("MUJOCO_GL", "egl")


@pytest.fixture(autouse=True)
def _seed_everything():
    import random

    import numpy as np

    random.seed(0)
    np.random.seed(0)
    th.manual_seed(0)
    yield


@pytest.fixture(scope="session", autouse=True)
def _cache_dir(tmp_path_factory):
    """Generated XML goes to a fresh folder, not the user's cache (sb3_grcpo.envs.morphology.cache_dir)."""
    with pytest.MonkeyPatch.context() as patch:
        patch.setenv("SB3_GRCPO_CACHE", str(tmp_path_factory.mktemp("xml_cache")))
        yield


@pytest.fixture
def mujoco_warnings():
    """The messages of MuJoCo's warnings during the test, collected instead of printed and appended to ./MUJOCO_LOG.TXT."""
    import mujoco

    messages: list[str] = []
    previous = mujoco.get_mju_user_warning()
    mujoco.set_mju_user_warning(messages.append)
    yield messages
    mujoco.set_mju_user_warning(previous)


@pytest.fixture(scope="session")
def load_benchmark():
    """A loader of a script of ``benchmarks/`` (not a package) as a module: ``load_benchmark("paired_cells")``."""
    import importlib.util
    from pathlib import Path

    folder = Path(__file__).resolve().parents[1] / "benchmarks"

    def load(name: str):
        spec = importlib.util.spec_from_file_location(name, folder / f"{name}.py")
        module = importlib.util.module_from_spec(spec)
        spec.loader.exec_module(module)
        return module

    return load
