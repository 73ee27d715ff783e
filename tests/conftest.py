"""Shared fixtures: the paper's quadrotor designs (built once per session).

Tests are in three folders: ``unit/`` (one part at a time, on tiny systems), ``integration/`` (the
pipeline's parts together, on the paper's quadrotor and textbook models) and ``e2e/`` (the command
line, the README, the examples, the study, sweeps across processes).

The compiled-kernel cache is isolated per test session: a fresh private folder (removed at the end)
is ``$HIERFLAT_CACHE_DIR`` for the session and every process it starts, so that no test reads kernels
another run (or the user's own work) left behind; the session's pytest-xdist workers share it (the
controlling process makes and removes it).  ``HIERFLAT_TEST_CACHE_DIR`` names a folder to reuse instead
(faster local reruns).
"""

import atexit
import os
import shutil
import sys
import tempfile

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))  # (helpers shared by tests: sweep_rows)

_OWN_CACHE = None
if os.environ.get("HIERFLAT_TEST_CACHE_DIR"):
    os.environ["HIERFLAT_CACHE_DIR"] = os.environ["HIERFLAT_TEST_CACHE_DIR"]
elif os.environ.get("PYTEST_XDIST_WORKER") and os.environ.get("HIERFLAT_TEST_SESSION_CACHE"):
    # a pytest-xdist worker: the session's folder, made by the controlling process (which removes it);
    # the cache's writes are atomic, so workers share what they compile
    os.environ["HIERFLAT_CACHE_DIR"] = os.environ["HIERFLAT_TEST_SESSION_CACHE"]
else:
    _OWN_CACHE = tempfile.mkdtemp(prefix="hierflat-test-cache-")
    os.environ["HIERFLAT_CACHE_DIR"] = os.environ["HIERFLAT_TEST_SESSION_CACHE"] = _OWN_CACHE
    atexit.register(shutil.rmtree, _OWN_CACHE, ignore_errors=True)  # (also when pytest stops before configuring)

import numpy as np  # noqa: E402
import pytest  # noqa: E402

from hierflat.abstraction import abstract  # noqa: E402
from hierflat.linearization import feedback_linearize  # noqa: E402
from hierflat.models import quadrotor  # noqa: E402
from hierflat.simfunction import simulation_function  # noqa: E402
from hierflat.systems import LinearSystem  # noqa: E402


def pytest_unconfigure(config):
    if _OWN_CACHE is not None:
        shutil.rmtree(_OWN_CACHE, ignore_errors=True)


#: The paper's interface gains per 4-chain (Section IV-A and IV-B).
KB_LAMBDA3 = 1e3 * np.array([-3.129, -1.678, -0.3294, -0.025])
KB_LAMBDA10 = 1e5 * np.array([-2.13, -0.41, -0.0281, -0.0007])


@pytest.fixture(scope="session")
def quad_design():
    """Small-yaw design linearization (prolong w1 twice), as in the paper."""
    return feedback_linearize(quadrotor.simplified_model(), prolong={"w1": 2})


@pytest.fixture(scope="session")
def quad_exact():
    """Exact linearization of the full model (13)."""
    return feedback_linearize(quadrotor.full_model(), prolong={"w1": 2})


@pytest.fixture(scope="session")
def chains12():
    sys12 = LinearSystem.brunovsky([4, 4, 4])
    return sys12, abstract(sys12)


@pytest.fixture(scope="session")
def paper_sf3(chains12):
    sys12, ab = chains12
    return simulation_function(sys12, ab, decay=3.0, K=np.kron(np.eye(3), KB_LAMBDA3[None, :]), R="min_gamma")


@pytest.fixture(scope="session")
def paper_sf10(chains12):
    sys12, ab = chains12
    return simulation_function(sys12, ab, decay=10.0, K=np.kron(np.eye(3), KB_LAMBDA10[None, :]), R="min_gamma")
