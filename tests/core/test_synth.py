"""Synthetic performers: time warps, deviations, truth files (no Blender)."""

import json

import numpy as np
import pytest

from sportsreg.core import rotations as rot
from sportsreg.core import synth
from sportsreg.core.camera import Camera
from sportsreg.core.errors import InputError
from sportsreg.core.motion import Motion
from sportsreg.core.skeleton import Skeleton


def _chain(n=4):
    """A straight chain of n joints along +Z, 0.3 m bones."""
    names = ["Root"] + [f"J{k}" for k in range(1, n)]
    parents = [-1] + list(range(n - 1))
    offsets = np.zeros((n, 3))
    offsets[1:, 2] = 0.3
    tips = np.full((n, 3), np.nan)
    tips[-1] = [0, 0, 0.1]
    return Skeleton(names, parents, offsets, tips)


def _motion(t=50, fps=120.0):
    sk = _chain()
    angles = np.zeros((t, sk.n_joints, 3))
    angles[:, :, 0] = np.linspace(0, 1.0, t)[:, None]  # bend about X over time
    r = rot.euler_to_matrix(angles.reshape(-1, 3), "XYZ").reshape(t, sk.n_joints, 3, 3)
    root = np.stack([np.linspace(0, 1, t), np.zeros(t), np.ones(t)], axis=1)
    return Motion(sk, r, root, fps, "chain")


# --- time warps ------------------------------------------------------------

@pytest.mark.parametrize("seed", range(8))
def test_warp_is_monotone_bounded_and_hits_endpoints(seed):
    n_ref, ref_fps, vid_fps = 448, 120.0, 30.0
    n_vid = synth.video_frame_count(n_ref, reference_fps=ref_fps, video_fps=vid_fps)
    c = synth.time_warp(n_ref, n_vid, reference_fps=ref_fps, video_fps=vid_fps, rng=seed)
    assert c.shape == (n_vid,)
    assert c[0] == 0.0 and c[-1] == n_ref - 1
    s = synth.warp_speeds(c, reference_fps=ref_fps, video_fps=vid_fps)
    assert np.all(s > 0)
    assert s.min() >= 0.6 - 1e-9 and s.max() <= 1.6 + 1e-9
    # it really warps time (not the identity) ...
    assert s.max() - s.min() > 0.05
    # ... and smoothly: the speed changes little from one frame to the next
    assert np.abs(np.diff(s)).max() < 0.1


def test_warp_is_reproducible_and_depends_on_seed():
    a = synth.time_warp(200, 150, rng=3)
    b = synth.time_warp(200, 150, rng=3)
    c = synth.time_warp(200, 150, rng=4)
    np.testing.assert_array_equal(a, b)
    assert np.abs(a - c).max() > 0.5


def test_warp_with_forced_mean_speed_stays_in_bounds():
    # 101 reference frames in 81 video frames at equal fps: mean speed 1.25
    c = synth.time_warp(101, 81, speed=(0.6, 1.6), rng=0)
    s = synth.warp_speeds(c)
    assert s.mean() == pytest.approx(1.25)
    assert s.min() >= 0.6 - 1e-9 and s.max() <= 1.6 + 1e-9


def test_warp_rejects_impossible_lengths_and_bad_bounds():
    with pytest.raises(InputError, match="mean speed"):
        synth.time_warp(400, 100, rng=0)  # needs speed ~4
    with pytest.raises(InputError, match="speed bounds"):
        synth.time_warp(100, 100, speed=(1.5, 0.5), rng=0)
    with pytest.raises(InputError, match="2 video frames"):
        synth.time_warp(100, 1, rng=0)
    with pytest.raises(InputError, match="at least 2 frames"):
        synth.time_warp(1, 10, rng=0)


def test_video_frame_count_matches_duration():
    # 3.725 s at 30 fps -> 112.75 gaps -> 113 gaps, 114 frames
    assert synth.video_frame_count(448, reference_fps=120, video_fps=30) == 113
    assert synth.video_frame_count(121, reference_fps=120, video_fps=60, mean_speed=0.5) == 121


# --- deviations -------------------------------------------------------------

def test_random_deviations_bounded_smooth_and_skip_root():
    sk = _chain(6)
    d = synth.random_deviations(300, sk, max_deg=20, rng=1)
    assert d.shape == (300, 6, 3)
    ang = np.degrees(np.linalg.norm(d, axis=-1))
    assert ang.max() <= 20 + 1e-9
    assert ang[:, 1:].max() > 10  # uses a good part of the range
    assert np.all(d[:, 0] == 0)   # the root is the rigid transform, left alone
    assert np.degrees(np.abs(np.diff(d, axis=0))).max() < 2.0  # smooth per frame


def test_random_deviations_confined_to_named_joints():
    sk = _chain(5)
    d = synth.random_deviations(40, sk, max_deg=15, joints="J2,J4", rng=2)
    moved = np.abs(d).max(axis=(0, 2)) > 0
    assert moved.tolist() == [False, False, True, False, True]


def test_coaching_deviation_peaks_at_max_inside_window_only():
    sk = _chain(5)
    d = synth.coaching_deviations(101, sk, ["J3"], max_deg=25, window=(20, 80), rng=0)
    ang = np.degrees(np.linalg.norm(d, axis=-1))
    assert ang[:, [0, 1, 2, 4]].max() == 0
    assert ang[50, 3] == pytest.approx(25)
    assert ang[:20, 3].max() == pytest.approx(0, abs=1e-12)
    assert ang[80:, 3].max() == pytest.approx(0, abs=1e-12)
    assert ang[:, 3].max() <= 25 + 1e-9


def test_unknown_joint_is_named():
    sk = _chain()
    with pytest.raises(InputError, match="'RightElbow'"):
        synth.coaching_deviations(10, sk, ["J1", "RightElbow"], rng=0)
    with pytest.raises(InputError, match="'Nope'"):
        synth.random_deviations(10, sk, joints=["Nope"], rng=0)
    with pytest.raises(InputError, match="max_deg"):
        synth.random_deviations(10, sk, max_deg=-1, rng=0)


def test_applied_deviation_changes_local_rotation_by_its_angle():
    m = _motion(30)
    d = synth.random_deviations(30, m.skeleton, max_deg=20, rng=5)
    p = synth.apply_deviations(m, d)
    got = rot.rotation_angle(p.rotations, m.rotations)
    np.testing.assert_allclose(got, np.degrees(np.linalg.norm(d, axis=-1)), atol=1e-4)
    with pytest.raises(InputError, match="deviations must be"):
        synth.apply_deviations(m, d[:5])


# --- performer motion and truth --------------------------------------------

def test_performer_follows_the_warp():
    ref = _motion(121, fps=120)
    c = synth.time_warp(121, 31, reference_fps=120, video_fps=30, rng=0)
    perf = synth.performer_motion(ref, c, video_fps=30)
    assert perf.n_frames == 31 and perf.fps == 30
    # at whole reference frames the performer is exactly the reference
    k = np.array([0, 30])
    np.testing.assert_allclose(perf.positions()[k], ref.positions()[np.round(c[k]).astype(int)],
                               atol=1e-9)
    # the root moves linearly in the reference, so it follows C(t') exactly
    np.testing.assert_allclose(perf.root[:, 0], c / 120, atol=1e-9)
    with pytest.raises(InputError, match="leaves the reference"):
        synth.performer_motion(ref, c + 1, video_fps=30)


def test_boundaries_map_through_the_warp():
    c = np.array([0.0, 1.0, 3.0, 6.0, 10.0])
    assert synth.boundaries_to_video([0, 3, 5.9, 10], c).tolist() == [0, 2, 3, 4]
    assert synth.boundaries_to_video([20], c).tolist() == []


def test_truth_round_trip(tmp_path):
    ref = _motion(61, fps=60)
    c = synth.time_warp(61, 41, reference_fps=60, video_fps=40, rng=0)
    perf = synth.performer_motion(ref, c, video_fps=40)
    cam = Camera(30, 10, 150.0, (80.0, 60.0), (160, 120))
    truth = synth.truth_dict(names=perf.skeleton.names, positions=perf.positions(),
                             warp=c, camera=cam, fps=40, reference_frames=61,
                             reference_fps=60, boundaries=[0, 30, 60], source="chain")
    path = tmp_path / "truth.json"
    synth.write_truth(path, truth)
    assert [p.name for p in tmp_path.iterdir()] == ["truth.json"]  # no temp left
    back, pos, warp = synth.read_truth(path)
    np.testing.assert_allclose(pos, perf.positions(), atol=1e-6)
    np.testing.assert_allclose(warp, c)
    assert back["boundaries"]["reference"] == [0, 30, 60]
    assert back["boundaries"]["performer"][0] == 0 and back["boundaries"]["performer"][-1] == 40
    assert Camera.from_dict(back["camera"]) == cam
    assert [f["reference_frame"] for f in back["frames"]] == np.round(c).astype(int).tolist()
    (tmp_path / "bad.json").write_text(json.dumps({"schema": "other"}))
    with pytest.raises(InputError, match="truth"):
        synth.read_truth(tmp_path / "bad.json")
