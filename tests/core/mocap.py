"""The shared CMU mocap for tests: found through SPORTSREG_SHARED, skipped when absent."""

import os
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[2]
MOCAP = Path(os.environ.get("SPORTSREG_SHARED", REPO.parent / "shared")) / "data" / "mocap"


def take(name):
    """The CMU take `name` (no .bvh) in metres; skips the test when it is not there."""
    path = MOCAP / f"{name}.bvh"
    if not path.is_file():
        pytest.skip(f"no {path} (set SPORTSREG_SHARED to the shared folder)")
    from sportsreg.core.bvh import read_bvh
    return read_bvh(path, scale=0.05644)
