"""core.rotations: Euler, quaternions, slerp, angles, axis-angle, rotation_between, smoothing."""

import itertools

import numpy as np
import pytest

from sportsreg.core import rotations as rot

ORDERS = ["".join(p) for p in itertools.permutations("XYZ")]


def _random_rotations(n, seed=0):
    q = np.random.default_rng(seed).normal(size=(n, 4))
    return rot.quat_to_matrix(q)


def _rz(deg):
    t = np.radians(deg)
    return np.array([[np.cos(t), -np.sin(t), 0], [np.sin(t), np.cos(t), 0], [0, 0, 1.0]])


# ------------------------------------------------------------------ hand-worked

def test_axis_rotation_by_hand():
    # +90° about Z takes +X to +Y, +Y to -X (right-handed)
    r = rot.axis_rotation("Z", np.pi / 2)
    np.testing.assert_allclose(r @ [1, 0, 0], [0, 1, 0], atol=1e-12)
    np.testing.assert_allclose(r @ [0, 1, 0], [-1, 0, 0], atol=1e-12)
    # +90° about X takes +Y to +Z; about Y takes +Z to +X
    np.testing.assert_allclose(rot.axis_rotation("X", np.pi / 2) @ [0, 1, 0], [0, 0, 1],
                               atol=1e-12)
    np.testing.assert_allclose(rot.axis_rotation("Y", np.pi / 2) @ [0, 0, 1], [1, 0, 0],
                               atol=1e-12)


def test_euler_composes_left_to_right():
    # BVH: R = R_Z(a) R_Y(b) R_X(c) for 'ZYX'
    a, b, c = 30.0, -40.0, 75.0
    want = (rot.axis_rotation("Z", np.radians(a)) @ rot.axis_rotation("Y", np.radians(b))
            @ rot.axis_rotation("X", np.radians(c)))
    np.testing.assert_allclose(rot.euler_to_matrix([a, b, c], "ZYX"), want, atol=1e-12)


# ------------------------------------------------------------------ round trips

@pytest.mark.parametrize("order", ORDERS)
def test_euler_round_trip_every_order(order):
    rng = np.random.default_rng(1)
    angles = np.column_stack([rng.uniform(-179, 179, 200), rng.uniform(-89, 89, 200),
                              rng.uniform(-179, 179, 200)])
    r = rot.euler_to_matrix(angles, order)
    back = rot.matrix_to_euler(r, order)
    # away from gimbal lock the angles themselves come back
    np.testing.assert_allclose(back, angles, atol=1e-8)
    # and any rotation survives matrix -> angles -> matrix
    m = _random_rotations(300, seed=2)
    np.testing.assert_allclose(rot.euler_to_matrix(rot.matrix_to_euler(m, order), order), m,
                               atol=1e-9)


@pytest.mark.parametrize("order", ORDERS)
@pytest.mark.parametrize("middle", [90.0, -90.0])
def test_euler_gimbal_lock(order, middle):
    rng = np.random.default_rng(3)
    angles = np.column_stack([rng.uniform(-170, 170, 50), np.full(50, middle),
                              rng.uniform(-170, 170, 50)])
    r = rot.euler_to_matrix(angles, order)
    back = rot.matrix_to_euler(r, order)
    assert np.all(np.isfinite(back))
    np.testing.assert_allclose(back[:, 1], middle, atol=1e-5)
    np.testing.assert_allclose(rot.euler_to_matrix(back, order), r, atol=1e-7)


def test_matrix_to_euler_refuses_repeated_axes():
    with pytest.raises(ValueError, match="three different axes"):
        rot.matrix_to_euler(np.eye(3), "ZXZ")


def test_quaternion_round_trip_and_sign():
    m = _random_rotations(500, seed=4)
    q = rot.matrix_to_quat(m)
    assert q.shape == (500, 4)
    np.testing.assert_allclose(np.linalg.norm(q, axis=-1), 1.0, atol=1e-12)
    assert np.all(q[:, 0] >= 0)
    np.testing.assert_allclose(rot.quat_to_matrix(q), m, atol=1e-12)
    # q and -q are the same rotation; the canonical one has w >= 0
    q0 = np.random.default_rng(5).normal(size=(50, 4))
    q0 /= np.linalg.norm(q0, axis=-1, keepdims=True)
    np.testing.assert_allclose(rot.quat_to_matrix(q0), rot.quat_to_matrix(-q0), atol=1e-12)
    back = rot.matrix_to_quat(rot.quat_to_matrix(q0))
    np.testing.assert_allclose(back, q0 * np.sign(q0[:, :1]), atol=1e-12)


def test_quaternion_by_hand():
    # 90° about Z: (cos 45°, 0, 0, sin 45°)
    h = np.sqrt(0.5)
    np.testing.assert_allclose(rot.matrix_to_quat(_rz(90)), [h, 0, 0, h], atol=1e-12)
    # 180° about X: w = 0 (Shepperd's other branches)
    np.testing.assert_allclose(np.abs(rot.matrix_to_quat(np.diag([1.0, -1, -1]))), [0, 1, 0, 0],
                               atol=1e-12)
    # quat_to_matrix normalises
    np.testing.assert_allclose(rot.quat_to_matrix([2 * h, 0, 0, 2 * h]), _rz(90), atol=1e-12)


def test_batching_over_leading_shape():
    m = _random_rotations(24, seed=6).reshape(2, 3, 4, 3, 3)
    q = rot.matrix_to_quat(m)
    assert q.shape == (2, 3, 4, 4)
    np.testing.assert_allclose(q.reshape(-1, 4), rot.matrix_to_quat(m.reshape(-1, 3, 3)))
    assert rot.matrix_to_euler(m, "XYZ").shape == (2, 3, 4, 3)


# ------------------------------------------------------------------ slerp

def test_slerp_endpoints_and_midpoint():
    q0 = rot.matrix_to_quat(np.eye(3))
    q1 = rot.matrix_to_quat(_rz(100))
    np.testing.assert_allclose(rot.slerp(q0, q1, 0.0), q0, atol=1e-12)
    np.testing.assert_allclose(rot.slerp(q0, q1, 1.0), q1, atol=1e-12)
    np.testing.assert_allclose(rot.quat_to_matrix(rot.slerp(q0, q1, 0.5)), _rz(50), atol=1e-12)
    np.testing.assert_allclose(rot.quat_to_matrix(rot.slerp(q0, q1, 0.25)), _rz(25), atol=1e-12)


def test_slerp_takes_the_shortest_arc():
    # from 170° to -170° about Z the short way passes 180°, not 0°
    q0 = rot.matrix_to_quat(_rz(170))
    q1 = rot.matrix_to_quat(_rz(-170))
    mid = rot.quat_to_matrix(rot.slerp(q0, q1, 0.5))
    np.testing.assert_allclose(mid, _rz(180), atol=1e-12)
    # the sign of the second quaternion does not matter
    np.testing.assert_allclose(rot.quat_to_matrix(rot.slerp(q0, -q1, 0.5)), mid, atol=1e-12)


def test_slerp_identical_quaternions():
    q = rot.matrix_to_quat(_random_rotations(5, seed=7))
    np.testing.assert_allclose(rot.slerp(q, q, np.full(5, 0.3)), q, atol=1e-12)


# ------------------------------------------------------------------ angles

def test_rotation_angle_by_hand():
    assert rot.rotation_angle(np.eye(3), _rz(37)) == pytest.approx(37.0)
    assert rot.rotation_angle(_rz(10), _rz(-20)) == pytest.approx(30.0)
    assert rot.rotation_angle(np.eye(3), np.diag([1.0, -1, -1])) == pytest.approx(180.0)
    assert rot.rotation_angle(_rz(33), _rz(33)) == pytest.approx(0.0, abs=1e-5)
    # batched
    np.testing.assert_allclose(rot.rotation_angle(np.eye(3), np.stack([_rz(5), _rz(90)])),
                               [5, 90])


def test_direction_angle_by_hand():
    assert rot.direction_angle([1, 0, 0], [0, 2, 0]) == pytest.approx(90.0)
    assert rot.direction_angle([1, 0, 0], [-3, 0, 0]) == pytest.approx(180.0)
    assert rot.direction_angle([1, 1, 0], [1, 0, 0]) == pytest.approx(45.0)
    assert rot.direction_angle([0, 0, 5], [0, 0, 1]) == pytest.approx(0.0, abs=1e-6)


# ------------------------------------------------------------------ axis-angle

def test_axis_angle_by_hand():
    np.testing.assert_allclose(rot.axis_angle_to_matrix([0, 0, np.pi / 2]), _rz(90), atol=1e-12)
    np.testing.assert_allclose(rot.axis_angle_to_matrix([0, 0, 0]), np.eye(3), atol=0)
    np.testing.assert_allclose(rot.matrix_to_axis_angle(np.eye(3)), [0, 0, 0], atol=1e-12)
    np.testing.assert_allclose(rot.matrix_to_axis_angle(_rz(-60)), [0, 0, -np.pi / 3],
                               atol=1e-12)


def test_axis_angle_round_trip():
    rng = np.random.default_rng(8)
    axis = rng.normal(size=(300, 3))
    axis /= np.linalg.norm(axis, axis=-1, keepdims=True)
    angle = rng.uniform(0, np.pi - 1e-3, 300)
    v = axis * angle[:, None]
    r = rot.axis_angle_to_matrix(v)
    np.testing.assert_allclose(r @ np.swapaxes(r, -1, -2), np.broadcast_to(np.eye(3), r.shape),
                               atol=1e-12)
    np.testing.assert_allclose(np.linalg.det(r), 1.0, atol=1e-12)
    np.testing.assert_allclose(rot.matrix_to_axis_angle(r), v, atol=1e-9)


def test_axis_angle_180_degrees():
    for axis in ([1.0, 0, 0], [0, 1.0, 0], [0, 0, 1.0], [1.0, 2.0, -2.0]):
        a = np.asarray(axis) / np.linalg.norm(axis)
        r = rot.axis_angle_to_matrix(a * np.pi)
        v = rot.matrix_to_axis_angle(r)
        assert np.linalg.norm(v) == pytest.approx(np.pi)
        # the axis comes back up to its sign (both are the same rotation)
        assert abs(v @ a) == pytest.approx(np.pi)
        np.testing.assert_allclose(rot.axis_angle_to_matrix(v), r, atol=1e-12)


# ------------------------------------------------------------------ rotation_between

def test_rotation_between():
    r = rot.rotation_between([1.0, 0, 0], [0, 3.0, 0])
    np.testing.assert_allclose(r, _rz(90), atol=1e-12)
    rng = np.random.default_rng(9)
    a, b = rng.normal(size=(2, 100, 3))
    r = rot.rotation_between(a, b)
    bn = b / np.linalg.norm(b, axis=-1, keepdims=True)
    an = a / np.linalg.norm(a, axis=-1, keepdims=True)
    np.testing.assert_allclose(np.einsum("nij,nj->ni", r, an), bn, atol=1e-12)
    # smallest rotation: its angle is the angle between the vectors
    np.testing.assert_allclose(rot.rotation_angle(np.eye(3), r), rot.direction_angle(a, b),
                               atol=1e-6)
    # equal directions: identity
    np.testing.assert_allclose(rot.rotation_between([0, 0, 2.0], [0, 0, 1.0]), np.eye(3),
                               atol=1e-12)


@pytest.mark.parametrize("a", [[1.0, 0, 0], [0, 1.0, 0], [0, 0, 1.0], [0.3, -0.5, 0.8]])
def test_rotation_between_opposite_vectors(a):
    a = np.asarray(a)
    r = rot.rotation_between(a, -a)
    assert np.all(np.isfinite(r))
    np.testing.assert_allclose(r @ r.T, np.eye(3), atol=1e-12)
    np.testing.assert_allclose(np.linalg.det(r), 1.0, atol=1e-12)
    np.testing.assert_allclose(r @ (a / np.linalg.norm(a)), -a / np.linalg.norm(a), atol=1e-12)
    assert rot.rotation_angle(np.eye(3), r) == pytest.approx(180.0)


# ------------------------------------------------------------------ smoothing

def test_smooth_rotations_keeps_a_constant_sequence_whatever_the_quaternion_signs():
    r = np.repeat(_random_rotations(3)[None], 10, axis=0)  # (10, 3, 3, 3)
    out = rot.smooth_rotations(r, 2.0)
    np.testing.assert_allclose(out, r, atol=1e-12)
    # a rotation near 180° has q and -q on either side of w = 0 from one frame
    # to the next: averaged naively they cancel
    half = np.stack([rot.axis_angle_to_matrix([0, 0, np.pi + (0.01 if t % 2 else -0.01)])
                     for t in range(10)])
    out = rot.smooth_rotations(half, 2.0)
    assert rot.rotation_angle(out, _rz(180.0)).max() < 0.6
    np.testing.assert_array_equal(rot.smooth_rotations(half, 0.0), half)


def test_smooth_rotations_brings_noisy_turns_nearer_their_path():
    t = np.arange(60)
    path = rot.axis_angle_to_matrix(np.stack([np.zeros(60), 0.01 * t, 0.02 * t], -1))
    noise = rot.axis_angle_to_matrix(np.random.default_rng(0).normal(0, 0.05, (60, 3)))
    noisy = noise @ path
    before = rot.rotation_angle(noisy, path).mean()
    after = rot.rotation_angle(rot.smooth_rotations(noisy, 2.0), path).mean()
    assert after < 0.6 * before
