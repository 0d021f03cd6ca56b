"""Shared test fixtures.

Tests that need the benchmark meshes read them from ``OTSIL_DATA_DIR`` (CI sets
it to ``../shared/meshes``) and skip with a clear reason when it is unset.
"""

from __future__ import annotations

import os
from pathlib import Path

import pytest
from hypothesis import settings

# Property tests draw the same examples on every run (a fresh CI clone has no example
# database, so random draws would make a red run depend on luck). HYPOTHESIS_PROFILE=explore
# draws new ones.
settings.register_profile("deterministic", derandomize=True)
settings.register_profile("explore", derandomize=False)
settings.load_profile(os.environ.get("HYPOTHESIS_PROFILE", "deterministic"))

os.environ.setdefault("MPLBACKEND", "Agg")
# otsil uses POT on numpy only; keep POT from importing torch when it happens to be installed
os.environ.setdefault("POT_BACKEND_DISABLE_PYTORCH", "1")


@pytest.fixture
def data_dir() -> Path:
    """The benchmark-mesh folder, or skip the test when it is not configured."""
    value = os.environ.get("OTSIL_DATA_DIR")
    if not value:
        pytest.skip("OTSIL_DATA_DIR is not set: benchmark meshes unavailable (CI sets it)")
    path = Path(value)
    if not path.is_dir():
        pytest.skip(f"OTSIL_DATA_DIR={value} is not a folder")
    return path
