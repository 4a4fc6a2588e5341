"""core.camera: the documented conventions by hand, looking_at, dict round trip, bad input."""

import json

import cv2
import numpy as np
import pytest

from sportsreg.core.camera import Camera, view_matrix


def _cam(az, el):
    return Camera(azimuth=az, elevation=el, scale=100.0, offset=(160.0, 120.0), size=(320, 240))


@pytest.mark.parametrize("az, el, point, pixel, depth", [
    # looking along +Y, +X right, +Z up
    (0, 0, (1, 5, 2), (260, -80), 5),
    # azimuth 90: looking along +X, image right is -Y
    (90, 0, (5, 1, 2), (60, -80), 5),
    # elevation 90: looking straight down (-Z), +X right, image up is +Y
    (0, 90, (1, 2, 5), (260, -80), -5),
    # both: looking down, image right -Y, image up +X
    (90, 90, (1, 2, 5), (-40, 20), -5),
    # azimuth 180: looking along -Y, image right is -X
    (180, 0, (1, -3, -0.5), (60, 170), 3),
])
def test_projection_by_hand(az, el, point, pixel, depth):
    cam = _cam(az, el)
    np.testing.assert_allclose(cam.project(point), pixel, atol=1e-9)
    assert cam.depth(point) == pytest.approx(depth)


def test_world_origin_at_offset_and_batching():
    cam = Camera(azimuth=33, elevation=12, scale=80.0, offset=(10.0, 20.0), size=(64, 48))
    np.testing.assert_allclose(cam.project([0, 0, 0]), [10, 20])
    pts = np.random.default_rng(0).normal(size=(4, 5, 3))
    out = cam.project(pts)
    assert out.shape == (4, 5, 2)
    np.testing.assert_allclose(out[2, 3], cam.project(pts[2, 3]))
    assert cam.depth(pts).shape == (4, 5)


def test_view_matrix_rows_orthonormal():
    for az, el in [(0, 0), (37, -20), (-120, 75)]:
        v = view_matrix(az, el)
        np.testing.assert_allclose(v @ v.T, np.eye(3), atol=1e-12)
        # moving along the viewing direction does not move the image point
        cam = _cam(az, el)
        np.testing.assert_allclose(cam.project(v[2] * 3.0), cam.project([0, 0, 0]), atol=1e-9)
        # positive elevation looks down
        if el > 0:
            assert v[2, 2] < 0


def test_looking_at_centres_the_target():
    cam = Camera(azimuth=25, elevation=10, scale=150.0, offset=(0.0, 0.0), size=(321, 200))
    target = np.array([0.4, -1.2, 0.9])
    c = cam.looking_at(target)
    np.testing.assert_allclose(c.project(target), [160.0, 99.5], atol=1e-9)
    assert (c.azimuth, c.elevation, c.scale, c.size) == (25, 10, 150.0, (321, 200))
    # only the offset changes: another point moves by the same shift
    p = np.array([1.0, 2.0, 3.0])
    np.testing.assert_allclose(c.project(p) - cam.project(p), c.project(target)
                               - cam.project(target), atol=1e-9)


def test_scaled_camera_sees_what_opencv_resizing_shows():
    """A spot drawn where the camera puts a point, shrunk as the video reader
    shrinks frames (INTER_AREA), has its centroid where the scaled camera puts it."""
    cam = Camera(azimuth=30, elevation=8, scale=400.0, offset=(700.0, 500.0), size=(1440, 1080))
    small = cam.scaled(4 / 9)
    assert small.size == (640, 480) and small.scale == pytest.approx(400.0 * 4 / 9)
    assert (small.azimuth, small.elevation) == (30, 8)
    yy, xx = np.mgrid[0:1080, 0:1440]
    for point in ([0.3, 0.1, 0.5], [-1.1, 0.4, -0.6]):
        x, y = cam.project(point)
        spot = (((xx - x) ** 2 + (yy - y) ** 2) < 20.0 ** 2).astype(np.float32)
        shrunk = cv2.resize(spot, (640, 480), interpolation=cv2.INTER_AREA)
        sy, sx = np.mgrid[0:480, 0:640]
        centroid = [(shrunk * sx).sum() / shrunk.sum(), (shrunk * sy).sum() / shrunk.sum()]
        np.testing.assert_allclose(small.project(point), centroid, atol=0.02)
    for bad in (0.0, -1.0, float("nan")):
        with pytest.raises(ValueError, match="factor must be a positive number"):
            cam.scaled(bad)


def test_dict_round_trip():
    cam = Camera(azimuth=-12.5, elevation=7.25, scale=123.4, offset=(99.5, 77.25), size=(640, 360))
    d = json.loads(json.dumps(cam.to_dict()))
    assert d["model"] == "scaled_orthographic"
    back = Camera.from_dict(d)
    assert back == cam
    np.testing.assert_array_equal(back.project([0.3, 0.2, 1.0]), cam.project([0.3, 0.2, 1.0]))


@pytest.mark.parametrize("kwargs, match", [
    ({"azimuth": float("nan")}, "azimuth"),
    ({"elevation": float("inf")}, "elevation"),
    ({"scale": 0.0}, "scale"),
    ({"scale": -5.0}, "scale"),
    ({"scale": float("nan")}, "scale"),
    ({"offset": (1.0, 2.0, 3.0)}, "offset"),
    ({"offset": (1.0, float("nan"))}, "offset"),
    ({"size": (0, 240)}, "size"),
    ({"size": (320,)}, "size"),
])
def test_bad_parameters(kwargs, match):
    with pytest.raises(ValueError, match=match):
        Camera(**kwargs)
