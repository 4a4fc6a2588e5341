"""Add-on tests run on the bpy module; the whole folder is skipped without it."""

import os
from pathlib import Path

import pytest

bpy = pytest.importorskip("bpy", reason="the add-on tests need the bpy module (pip install bpy)")

REPO = Path(__file__).resolve().parents[2]


def shared_dir():
    """The shared data folder: $SPORTSREG_SHARED, default <repo>/../shared."""
    return Path(os.environ.get("SPORTSREG_SHARED", REPO.parent / "shared"))


def mocap_files():
    """Names of the BVH files in the shared mocap folder (empty when it is missing)."""
    d = shared_dir() / "data" / "mocap"
    return sorted(p.name for p in d.glob("*.bvh")) if d.is_dir() else []


def pytest_generate_tests(metafunc):
    # one test per shared BVH file for tests that take `bvh_name`
    if "bvh_name" in metafunc.fixturenames:
        metafunc.parametrize("bvh_name", mocap_files() or ["<no mocap data>"])


@pytest.fixture(scope="session")
def mocap_dir():
    d = shared_dir() / "data" / "mocap"
    if not d.is_dir() or not list(d.glob("*.bvh")):
        pytest.skip(f"no mocap data in {d} (set SPORTSREG_SHARED to the shared folder)")
    return d


@pytest.fixture
def clean_scene():
    """A fresh, empty Blender scene for each test that asks for it."""
    from sportsreg.sportsreg_addon import blender_io
    scene = blender_io.reset_scene()
    yield scene
    blender_io.reset_scene()


@pytest.fixture
def camera_spies(monkeypatch):
    """(priors, fits): the cameras core.clip.reference_prior drew its prior with and the
    CameraFits pipeline.fit_camera returned, in call order (both still run)."""
    from sportsreg.core import clip, pipeline
    priors, fits = [], []
    real_prior, real_fit = clip.reference_prior, pipeline.fit_camera

    def prior(reference, camera, n, **kw):
        priors.append(camera)
        return real_prior(reference, camera, n, **kw)

    def fit(*a, **kw):
        fits.append(real_fit(*a, **kw))
        return fits[-1]

    monkeypatch.setattr(clip, "reference_prior", prior)
    monkeypatch.setattr(pipeline, "fit_camera", fit)
    return priors, fits
