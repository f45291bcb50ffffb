import os

import numpy as np
import pytest
from hypothesis import settings

# The Ray clusters the tests start live on this machine only: without the token authentication Ray 2.61 on
# turns on by default (read when ray is imported and when `ray start` runs, so set before either)
os.environ.setdefault("RAY_AUTH_MODE", "disabled")

# Deterministic property tests: the same examples on every run and machine.
settings.register_profile("ci", derandomize=True, deadline=None, print_blob=True)
settings.load_profile("ci")


@pytest.fixture(scope="session")
def arm():
    from planning.kinematics import load_ur5

    return load_ur5()


@pytest.fixture(scope="session")
def cell():
    from tossingbot.cell.config import load_cell

    return load_cell()


@pytest.fixture
def rng():
    return np.random.default_rng(12345)
