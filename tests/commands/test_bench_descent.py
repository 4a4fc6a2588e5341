"""The candidates suite's measuring tools, on core's own renders (no Blender needed)."""

import numpy as np

from sportsreg.commands import bench
from sportsreg.core import rotations as rot
from sportsreg.core import silhouette as sil
from sportsreg.core.body import Body
from tests.core.mocap import sample_clip


def _frame():
    ref, masks, cam = sample_clip(slice(0, 40), scale=110.0, size=(160, 120))
    body = Body.from_skeleton(ref.skeleton)
    return ref, body, cam, sil.Observation.from_mask(masks[0])


def test_descent_finds_a_turned_arm_back_on_an_exact_silhouette():
    ref, body, cam, obs = _frame()
    truth = ref.rotations[0]
    arm = ref.skeleton.names.index("LeftArm")
    turned = truth.copy()
    turned[arm] = rot.axis_angle_to_matrix(np.radians([0.0, 25.0, 0.0])) @ turned[arm]
    start = sil.silhouette_distance(sil.posture_mask(body, turned, ref.root[0], cam), obs)
    local, d = bench._descent(body, cam, obs, turned, ref.root[0], 150,
                              np.random.default_rng(0))
    # the reported d_S is the returned posture's, and it is far below the start's
    again = sil.silhouette_distance(sil.posture_mask(body, local, ref.root[0], cam), obs)
    assert d == again
    assert d < 0.5 * start, (d, start)
    # only the postures' joints move: the root and the given array stay as they were
    assert not np.shares_memory(local, turned)
    np.testing.assert_array_equal(local[0], truth[0])


def test_descent_keeps_a_posture_that_cannot_be_bettered():
    ref, body, cam, obs = _frame()
    local, d = bench._descent(body, cam, obs, ref.rotations[0], ref.root[0], 30,
                              np.random.default_rng(1))
    assert d == 0.0
    np.testing.assert_array_equal(local, ref.rotations[0])


def test_image_angle_reads_a_turn_about_the_view_axis_and_ignores_depth():
    ref, body, cam, _ = _frame()
    g, x = ref.skeleton.forward_kinematics(ref.rotations[0], ref.root[0])
    r = body.part_frames(g, x)[0]
    view = cam.rotation  # rows: right, up, forward
    spin = rot.axis_angle_to_matrix(np.radians(10.0) * view[2])
    a = bench.image_angle(body, cam, spin @ r, r)
    np.testing.assert_allclose(a, 10.0, atol=1e-6)
    # a part turned in the plane of its image direction and the view direction keeps
    # its image direction: depth is not seen
    p = body.names.index("left_forearm")
    d = body.part_axes(r)[p]
    e = d - (d @ view[2]) * view[2]
    k = np.cross(e, view[2])
    tilt = rot.axis_angle_to_matrix(np.radians(20.0) * k / np.linalg.norm(k))
    b = r.copy()
    b[p] = tilt @ r[p]
    assert rot.direction_angle(body.part_axes(b)[p], d) > 19.0
    np.testing.assert_allclose(bench.image_angle(body, cam, b, r), 0.0, atol=1e-6)
