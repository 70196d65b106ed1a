"""Shared fixtures.  Tolerances in the tests say where their numbers come from."""

from __future__ import annotations

import os

import numpy as np
import pytest

# keep probe caches and outputs of the test run away from the user's home
os.environ.setdefault("MIRRORLAB_CACHE_DIR", os.path.join(os.path.dirname(__file__), "..", ".pytest_cache", "mirrorlab"))


@pytest.fixture(scope="session")
def presets():
    from mirrorlab.design import load_design, preset_names

    return {n: load_design(n) for n in preset_names()}


@pytest.fixture
def rng():
    return np.random.default_rng(12345)
