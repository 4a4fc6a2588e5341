"""Segment boundaries from the turn of a joint's velocity (§3.1)."""


import numpy as np
import pytest

from sportsreg.core.boundaries import (BoundaryParams, check_boundaries, detect_boundaries,
                                       direction_change, reference_boundaries, turn_peaks)
from sportsreg.core.errors import InputError
from sportsreg.core.motion import resample

from mocap import take as _take  # tests/core/mocap.py


def _polyline(corners, n_per_leg):
    """Track along straight legs between corners, `n_per_leg` frames a leg (int or list)."""
    legs = np.broadcast_to(n_per_leg, (len(corners) - 1,))
    pts = [np.asarray(corners[0], float)]
    for a, b, n_per_leg in zip(corners[:-1], corners[1:], legs):
        a, b = np.asarray(a, float), np.asarray(b, float)
        for u in np.arange(1, n_per_leg + 1) / n_per_leg:
            pts.append(a + u * (b - a))
    return np.array(pts)


def test_direction_change_by_hand():
    # out along +x for 4 frames, then back along -x: at the corner (frame 4) the
    # displacement before is +x and after is -x, 180 degrees; 1 frame is 0.25 m.
    track = _polyline([[0, 0, 0], [1, 0, 0], [0, 0, 0]], 4)
    angle, speed = direction_change(track, 1.0, smooth=0.0, lag=1.0)
    assert angle[4] == pytest.approx(180.0)
    assert angle[2] == pytest.approx(0.0) and angle[6] == pytest.approx(0.0)
    assert speed[2] == pytest.approx(0.25)
    assert speed[0] == 0.0 and speed[-1] == 0.0        # one side is missing
    # a right-angle corner with a lag of two frames: frame 4 sees 90 degrees,
    # frame 3 sees the angle between +x (0.5) and (0.25, 0.25)
    track = _polyline([[0, 0, 0], [1, 0, 0], [1, 1, 0]], 4)
    angle, _ = direction_change(track, 1.0, smooth=0.0, lag=2.0)
    assert angle[4] == pytest.approx(90.0)
    assert angle[3] == pytest.approx(45.0)


def test_direction_change_is_batched():
    a = _polyline([[0, 0, 0], [1, 0, 0], [0, 0, 0]], 4)
    b = _polyline([[0, 0, 0], [0, 1, 0], [1, 1, 0]], 4)
    angle, speed = direction_change(np.stack([a, b]), 1.0, smooth=0.0, lag=1.0)
    assert angle.shape == speed.shape == (2, 9)
    assert angle[0, 4] == pytest.approx(180.0) and angle[1, 4] == pytest.approx(90.0)


def test_detect_boundaries_finds_the_corners():
    # zig-zag at 1 m/s, 20 frames per 1 m leg at 20 fps: corners at 20 and 40.
    track = _polyline([[0, 0, 0], [1, 0, 0], [1, 1, 0], [2, 1, 0]], 20)
    p = BoundaryParams(alpha_deg=60.0, smooth=0.0, lag=0.2, min_speed=0.1, min_gap=0.25)
    b = detect_boundaries(track, 20.0, params=p)
    assert b.tolist() == [0, 20, 40, 60]
    # 90-degree corners do not pass a 120-degree test
    p = BoundaryParams(alpha_deg=120.0, smooth=0.0, lag=0.2, min_speed=0.1)
    assert detect_boundaries(track, 20.0, params=p).tolist() == [0, 60]


def test_slow_turns_are_ignored_and_close_ones_merged():
    rng = np.random.default_rng(0)
    still = 1e-4 * rng.normal(size=(100, 3))          # jitter at rest: random directions
    p = BoundaryParams(alpha_deg=60.0, smooth=0.0, lag=0.05, min_speed=0.05)
    assert detect_boundaries(still, 100.0, params=p).tolist() == [0, 99]
    # a reversal at frame 8 and a right angle at 12, at 10 fps: a min_gap of
    # 0.6 s keeps the stronger one
    track = _polyline([[0, 0, 0], [1, 0, 0], [0.5, 0, 0], [0.5, 1, 0]], [8, 4, 8])
    p = BoundaryParams(alpha_deg=60.0, smooth=0.0, lag=0.1, min_speed=0.1, min_gap=0.0)
    assert detect_boundaries(track, 10.0, params=p).tolist() == [0, 8, 12, 20]
    p = BoundaryParams(alpha_deg=60.0, smooth=0.0, lag=0.1, min_speed=0.1, min_gap=0.6)
    assert detect_boundaries(track, 10.0, params=p).tolist() == [0, 8, 20]  # 180 beats 90


def test_turn_peaks_keeps_one_frame_per_plateau():
    angle = np.array([0, 100, 100, 20, 170, 10.0])
    speed = np.array([1, 1, 1, 1, 0.01, 1.0])
    peaks = turn_peaks(angle, speed, alpha_deg=60, min_speed=0.1)
    assert peaks.tolist() == [False, True, False, False, False, False]


def test_golf_boundaries_are_stable_across_takes():
    found = {}
    for n in range(1, 7):
        m = _take(f"golf_cmu64_0{n}")
        b = reference_boundaries(m, params=BoundaryParams(alpha_deg=90.0))
        found[n] = b
        assert b[0] == 0 and b[-1] == m.n_frames - 1
        # address, top of the backswing, finish, end
        assert len(b) == 4, (n, b)
        top, finish = b[1] / m.fps, b[2] / m.fps
        assert 1.2 < top < 2.8 and 0.6 < finish - top < 1.6, (n, b)
        # the right hand is high at the top of the backswing and at the finish
        z = m.positions()[:, m.skeleton.index("RightHand"), 2]
        assert z[b[1]] > z[0] + 0.4 and z[b[2]] > z[0] + 0.4
        # the same at 30 fps, within 2 video frames
        b30 = reference_boundaries(resample(m, 30.0), params=BoundaryParams(alpha_deg=90.0))
        assert len(b30) == 4 and np.abs(b30[1:3] * 4 - b[1:3]).max() <= 8
    # the paper's 60 degrees adds an impact-ish turn on most takes
    m = _take("golf_cmu64_01")
    b = reference_boundaries(m)
    assert b.tolist()[1] == found[1][1] and len(b) == 5
    assert found[1][1] < b[2] < found[1][2]


def test_user_boundaries():
    m = _take("golf_cmu64_01")
    assert reference_boundaries(m, boundaries=[100, 250]).tolist() == [0, 100, 250, 447]
    assert reference_boundaries(m, boundaries=[0, 250, 447]).tolist() == [0, 250, 447]
    with pytest.raises(InputError, match="strictly increasing"):
        reference_boundaries(m, boundaries=[250, 100])
    with pytest.raises(InputError, match="outside 0..447"):
        reference_boundaries(m, boundaries=[100, 448])
    with pytest.raises(InputError, match="joint 'RightWrist'"):
        reference_boundaries(m, params=BoundaryParams(joint="RightWrist"))


def test_check_boundaries_bad_input():
    assert check_boundaries(np.array([3.0, 7.0]), 10).tolist() == [0, 3, 7, 9]
    with pytest.raises(InputError, match="whole frame"):
        check_boundaries([2.5], 10)
    with pytest.raises(InputError, match="1-D"):
        check_boundaries([[1, 2]], 10)
    with pytest.raises(InputError, match="strictly increasing: 4 then 4"):
        check_boundaries([4, 4], 10)
    with pytest.raises(InputError, match="outside"):
        check_boundaries([-1], 10)


@pytest.mark.parametrize("field, value", [
    ("alpha_deg", float("nan")), ("alpha_deg", 0.0), ("alpha_deg", 180.0), ("smooth", -1.0),
    ("lag", 0.0), ("min_speed", -0.1), ("min_gap", float("inf")), ("joint", 3),
])
def test_bad_params_name_the_parameter(field, value):
    with pytest.raises(InputError, match=field):
        BoundaryParams(**{field: value})


def test_bad_tracks():
    with pytest.raises(InputError, match="track"):
        direction_change(np.zeros((5, 2)), 10.0)
    with pytest.raises(InputError, match="fps"):
        direction_change(np.zeros((5, 3)), 0.0)
    bad = np.zeros((5, 3))
    bad[3, 1] = np.nan
    with pytest.raises(InputError, match="frame 3"):
        detect_boundaries(bad, 10.0)
