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


SAMPLE = REPO / "data" / "sample" / "golf_cmu64_01.bvh"


def sample_clip(frames, *, scale, size):
    """A slice of the bundled golf take (120 fps) as reference, and the silhouettes
    core renders of it at 30 fps seen side on -> (reference, (T', H, W) masks, camera)."""
    from sportsreg.core import silhouette as sil
    from sportsreg.core.body import Body
    from sportsreg.core.bvh import read_bvh
    from sportsreg.core.camera import Camera
    from sportsreg.core.motion import resample
    m = read_bvh(SAMPLE, scale=0.05644)
    ref = m.frames(frames)
    body = Body.from_skeleton(m.skeleton)
    cam = Camera(azimuth=0, elevation=0, scale=scale, size=size).looking_at(ref.root[0])
    g, x = resample(ref, 30.0).forward_kinematics()
    ends, radius = sil.project_capsules(body, g, x, cam)
    return ref, sil.render_masks(ends, radius, cam.size), cam
