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
