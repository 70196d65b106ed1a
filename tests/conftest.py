"""Shared fixtures.  Tolerances in the tests say where their numbers come from."""

from __future__ import annotations

import os

# One thread per library in every test worker (`make test` runs `pytest -n 2` on 2 cores), set
# before numpy is imported: OpenBLAS picks its summation order by thread count (the calibration's
# normal equations differ in the last bits between 1 and 2 threads), numba and drjit split work
# per pixel (their results do not depend on it); see README "Determinism".  A value already in the
# environment wins, so the suite can be run under other settings on purpose.
for _k in ("OPENBLAS_NUM_THREADS", "OMP_NUM_THREADS", "MKL_NUM_THREADS", "NUMBA_NUM_THREADS",
           "MIRRORLAB_RENDER_THREADS", "OPENCV_FOR_THREADS_NUM"):
    os.environ.setdefault(_k, "1")

import numpy as np  # noqa: E402
import pytest  # noqa: E402

# keep probe caches and outputs of the test run away from the user's home
os.environ.setdefault("MIRRORLAB_CACHE_DIR", os.path.join(os.path.dirname(__file__), "..", ".pytest_cache", "mirrorlab"))


@pytest.fixture(scope="session", autouse=True)
def _one_opencv_thread():
    import cv2

    n = cv2.getNumThreads()
    cv2.setNumThreads(int(os.environ["OPENCV_FOR_THREADS_NUM"]))
    yield
    cv2.setNumThreads(n)


@pytest.fixture(scope="session")
def presets():
    from mirrorlab.design import load_design, preset_names

    return {n: load_design(n) for n in preset_names()}


@pytest.fixture
def rng():
    return np.random.default_rng(12345)
