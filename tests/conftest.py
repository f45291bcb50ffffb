import numpy as np
import pytest
from hypothesis import settings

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
