"""core.motion: resampling with slerp, sample_at, retargeting, units, scaling."""

from pathlib import Path

import numpy as np
import pytest

from sportsreg.core import rotations as rot
from sportsreg.core.bvh import read_bvh
from sportsreg.core.errors import InputError
from sportsreg.core.motion import (Motion, guess_units, height_units, resample, retarget,
                                   sample_at, standing_height)
from sportsreg.core.skeleton import Skeleton

REPO = Path(__file__).resolve().parents[2]
SAMPLE = REPO / "data" / "sample" / "golf_cmu64_01.bvh"
CMU = 0.05644


@pytest.fixture(scope="module")
def golf():
    return read_bvh(SAMPLE, scale=CMU)


def _two_joint(r0, r1, root0=(0, 0, 0), root1=(0, 0, 0), fps=10.0):
    sk = Skeleton(("a", "b"), [-1, 0], [[0, 0, 0], [0, 0, 1.0]], np.full((2, 3), np.nan))
    rots = np.stack([np.stack([np.eye(3), r0]), np.stack([np.eye(3), r1])])
    return Motion(sk, rots, np.array([root0, root1], dtype=float), fps)


# ------------------------------------------------------------------ resampling

def test_resample_keeps_coinciding_poses(golf):
    m = golf.frames(slice(0, 121))
    low = resample(m, 30.0)
    assert low.fps == 30.0
    assert low.n_frames == 31            # 1 s at 120 fps: frames 0, 4, ..., 120
    # (the file says 0.0083333333 s, so frame 4k is sampled at 4.00000002 k)
    np.testing.assert_allclose(low.rotations, m.rotations[::4], atol=1e-6)
    np.testing.assert_allclose(low.root, m.root[::4], atol=1e-6)
    np.testing.assert_allclose(low.positions(), m.positions()[::4], atol=1e-6)


def test_resample_up_and_bad_fps(golf):
    m = golf.frames(slice(0, 5))
    up = resample(m, 240.0)
    assert up.n_frames == 9
    np.testing.assert_allclose(up.rotations[::2], m.rotations, atol=1e-9)
    for bad in (0.0, -30.0, float("nan")):
        with pytest.raises(ValueError, match="fps"):
            resample(m, bad)


def test_slerp_midpoint_not_euler_average():
    r0 = rot.axis_rotation("X", np.pi / 2)
    r1 = rot.axis_rotation("Z", np.pi / 2)
    m = _two_joint(r0, r1, root0=(0, 0, 0), root1=(2, 4, 6))
    mid = sample_at(m, [0.5])
    r = mid.rotations[0, 1]
    half = rot.rotation_angle(r0, r1) / 2
    # the geodesic midpoint: half way from both ends
    assert rot.rotation_angle(r0, r) == pytest.approx(half, abs=1e-6)
    assert rot.rotation_angle(r1, r) == pytest.approx(half, abs=1e-6)
    np.testing.assert_allclose(mid.root[0], [1, 2, 3])
    # averaging the Euler angles would give another rotation (the case discriminates)
    e = (rot.matrix_to_euler(r0, "ZYX") + rot.matrix_to_euler(r1, "ZYX")) / 2
    euler_mid = rot.euler_to_matrix(e, "ZYX")
    assert rot.rotation_angle(euler_mid, r) > 5.0
    # a quarter of the way
    q = sample_at(m, [0.25]).rotations[0, 1]
    assert rot.rotation_angle(r0, q) == pytest.approx(half / 2, abs=1e-6)


def test_sample_at_clips(golf):
    m = golf.frames(slice(10, 20))
    s = sample_at(m, [-3.0, 0.0, 9.0, 42.0])
    np.testing.assert_allclose(s.rotations[0], m.rotations[0], atol=1e-9)
    np.testing.assert_allclose(s.rotations[1], m.rotations[0], atol=1e-9)
    np.testing.assert_allclose(s.rotations[2], m.rotations[9], atol=1e-9)
    np.testing.assert_allclose(s.rotations[3], m.rotations[9], atol=1e-9)
    np.testing.assert_allclose(s.root[[0, 3]], m.root[[0, 9]])


# ------------------------------------------------------------------ retargeting

def _target(golf, factor=1.1):
    """The golf skeleton with longer bones, without LThumb, with an extra joint."""
    sk = golf.skeleton
    drop = sk.index("LThumb")
    keep = [j for j in range(sk.n_joints) if j != drop]
    new_index = {j: k for k, j in enumerate(keep)}
    names = [sk.names[j] for j in keep] + ["Extra"]
    parents = [-1 if sk.parents[j] < 0 else new_index[sk.parents[j]] for j in keep]
    parents.append(new_index[sk.index("Head")])
    offsets = np.vstack([sk.offsets[keep] * factor, [[0.0, 0.0, 0.1]]])
    tips = np.vstack([sk.tips[keep] * factor, [[np.nan] * 3]])
    return Skeleton(names, parents, offsets, tips), keep


def test_retarget(golf):
    m = golf.frames(slice(0, 448, 40))
    target, keep = _target(golf)
    out = retarget(m, target)
    assert out.skeleton is target
    np.testing.assert_allclose(out.skeleton.bone_lengths(), target.bone_lengths())
    # rotations copied by name; the extra joint at rest
    for k, name in enumerate(target.names[:-1]):
        np.testing.assert_array_equal(out.rotations[:, k], m.rotations[:, golf.skeleton.index(name)])
    np.testing.assert_allclose(out.rotations[:, -1], np.tile(np.eye(3), (m.n_frames, 1, 1)))
    # every bone 1.1 times longer, the root trajectory scaled by the leg ratio (1.1):
    # every joint where the source's is, times 1.1
    np.testing.assert_allclose(out.root, 1.1 * m.root, rtol=1e-9)
    np.testing.assert_allclose(out.positions()[:, :-1], 1.1 * m.positions()[:, keep], atol=1e-9)


def test_retarget_missing_inner_joint_is_named(golf):
    sk = golf.skeleton
    hand = sk.index("RightHand")
    assert sk.children(hand)        # the fingers hang below it
    names = tuple("RHand" if n == "RightHand" else n for n in sk.names)
    other = Skeleton(names, sk.parents, sk.offsets, sk.tips)
    with pytest.raises(InputError, match="no joint 'RHand' of the performer's skeleton"):
        retarget(golf.frames(slice(0, 3)), other)


def test_retarget_missing_root(golf):
    sk = golf.skeleton
    other = Skeleton(("Pelvis",) + sk.names[1:], sk.parents, sk.offsets, sk.tips)
    with pytest.raises(InputError, match="'Pelvis'"):
        retarget(golf.frames(slice(0, 3)), other)


# ------------------------------------------------------------------ units and scaling

def test_height_units():
    assert height_units(1.75) == (1.0, "metres")
    assert height_units(30.0) == (0.05644, "CMU units")
    assert height_units(0.3) is None and height_units(5.0) is None
    assert standing_height(read_bvh(SAMPLE, scale=CMU).skeleton) == pytest.approx(
        standing_height(read_bvh(SAMPLE).skeleton) * CMU)


def test_guess_units():
    assert guess_units(read_bvh(SAMPLE)) == (0.05644, "CMU units")
    assert guess_units(read_bvh(SAMPLE, scale=CMU)) == (1.0, "metres")
    assert guess_units(read_bvh(SAMPLE, scale=CMU * 100)) == (0.01, "centimetres")
    assert guess_units(read_bvh(SAMPLE, scale=CMU * 1000)) == (0.001, "millimetres")
    assert guess_units(read_bvh(SAMPLE, scale=CMU / 0.0254)) == (0.0254, "inches")


@pytest.mark.parametrize("factor", [10.0, 0.5 / 1.75])
def test_guess_units_absurd_height(factor):
    m = read_bvh(SAMPLE, scale=CMU * factor)
    with pytest.raises(InputError, match="units tall"):
        guess_units(m)


def test_scaled(golf):
    m = golf.frames(slice(0, 448, 50))
    s = m.scaled(2.5)
    np.testing.assert_allclose(s.positions(), 2.5 * m.positions(), atol=1e-12)
    np.testing.assert_array_equal(s.rotations, m.rotations)
    np.testing.assert_allclose(s.skeleton.bone_lengths(), 2.5 * m.skeleton.bone_lengths())
    g0, x0 = m.forward_kinematics()
    g1, x1 = s.forward_kinematics()
    np.testing.assert_allclose(s.skeleton.tip_positions(g1, x1),
                               2.5 * m.skeleton.tip_positions(g0, x0), atol=1e-12)
    assert s.fps == m.fps


def test_motion_bad_shapes(golf):
    sk = golf.skeleton
    with pytest.raises(ValueError, match="rotations"):
        Motion(sk, np.zeros((3, 30, 3, 3)), np.zeros((3, 3)), 30)
    with pytest.raises(ValueError, match="root"):
        Motion(sk, np.zeros((3, 31, 3, 3)), np.zeros((2, 3)), 30)
    with pytest.raises(ValueError, match="fps"):
        Motion(sk, np.zeros((3, 31, 3, 3)), np.zeros((3, 3)), 0)
