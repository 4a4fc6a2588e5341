"""core.skeleton: forward kinematics by hand, batching, bad hierarchies, tips."""

import numpy as np
import pytest

from sportsreg.core import rotations as rot
from sportsreg.core.errors import InputError
from sportsreg.core.skeleton import Skeleton

NAN3 = [np.nan] * 3


def _chain():
    # root at the origin, a 1 m bone along +X, then a 0.5 m bone along +X, end site 0.25 m
    return Skeleton(("root", "mid", "tip"), [-1, 0, 1],
                    [[9.0, 9.0, 9.0], [1.0, 0, 0], [0.5, 0, 0]],
                    [NAN3, NAN3, [0.25, 0, 0]])


def _rz(deg):
    return rot.axis_rotation("Z", np.radians(deg))


def test_fk_rest_pose_by_hand():
    sk = _chain()
    g, p = sk.forward_kinematics(np.tile(np.eye(3), (3, 1, 1)), [0.0, 0.0, 1.0])
    # the root's own offset is not added: position channels are absolute
    np.testing.assert_allclose(p, [[0, 0, 1], [1, 0, 1], [1.5, 0, 1]], atol=1e-12)
    np.testing.assert_allclose(g, np.tile(np.eye(3), (3, 1, 1)))


def test_fk_bent_chain_by_hand():
    sk = _chain()
    # root turned +90° about Z: the first bone points along +Y; mid bends another
    # +90°: the second bone points along -X
    r = np.stack([_rz(90), _rz(90), np.eye(3)])
    g, p = sk.forward_kinematics(r, [1.0, 2.0, 3.0])
    np.testing.assert_allclose(p, [[1, 2, 3], [1, 3, 3], [0.5, 3, 3]], atol=1e-12)
    np.testing.assert_allclose(g[2], _rz(180), atol=1e-12)
    tips = sk.tip_positions(g, p)
    np.testing.assert_allclose(tips[2], [0.25, 3, 3], atol=1e-12)


def test_tip_positions_nan_without_end_site():
    sk = _chain()
    g, p = sk.forward_kinematics(np.tile(np.eye(3), (4, 3, 1, 1)), np.zeros((4, 3)))
    tips = sk.tip_positions(g, p)
    assert tips.shape == (4, 3, 3)
    assert np.all(np.isnan(tips[:, :2]))
    np.testing.assert_allclose(tips[:, 2], np.tile([1.75, 0, 0], (4, 1)))


def test_fk_batched_equals_per_frame_loop():
    rng = np.random.default_rng(0)
    sk = Skeleton([f"j{k}" for k in range(6)], [-1, 0, 1, 1, 0, 4],
                  rng.normal(size=(6, 3)), np.full((6, 3), np.nan))
    rots = rot.quat_to_matrix(rng.normal(size=(2, 5, 6, 4)))
    root = rng.normal(size=(2, 5, 3))
    g, p = sk.forward_kinematics(rots, root)
    assert g.shape == (2, 5, 6, 3, 3) and p.shape == (2, 5, 6, 3)
    for a in range(2):
        for b in range(5):
            ga, pa = sk.forward_kinematics(rots[a, b], root[a, b])
            np.testing.assert_allclose(g[a, b], ga, atol=1e-12)
            np.testing.assert_allclose(p[a, b], pa, atol=1e-12)
            # and by a plain recursion written here
            for j in range(1, 6):
                q = sk.parents[j]
                np.testing.assert_allclose(pa[j], pa[q] + ga[q] @ sk.offsets[j], atol=1e-12)


def test_bone_lengths_children_ancestors():
    sk = _chain()
    np.testing.assert_allclose(sk.bone_lengths()[1:], [1.0, 0.5])
    assert sk.children(0) == [1] and sk.children(2) == []
    assert sk.is_ancestor(0, 2) and sk.is_ancestor(2, 2) and not sk.is_ancestor(2, 0)
    assert sk.index("mid") == 1
    with pytest.raises(InputError, match="'nope'"):
        sk.index("nope")


@pytest.mark.parametrize("names, parents, match", [
    (("a", "b", "c"), [-1, 2, 0], "topological"),      # parent after child
    (("a", "b", "c"), [-1, 1, 1], "topological"),      # own parent (a cycle)
    (("a", "b", "c"), [0, -1, 0], "root"),             # root not first
    (("a", "b", "b"), [-1, 0, 1], "duplicate.*b"),
])
def test_bad_hierarchies(names, parents, match):
    with pytest.raises(ValueError, match=match):
        Skeleton(names, parents, np.zeros((3, 3)), np.full((3, 3), np.nan))


def test_shape_mismatch():
    with pytest.raises(ValueError, match="disagree"):
        Skeleton(("a", "b"), [-1, 0], np.zeros((3, 3)), np.full((2, 3), np.nan))
    with pytest.raises(ValueError, match="disagree"):
        Skeleton(("a", "b"), [-1, 0, 0], np.zeros((2, 3)), np.full((2, 3), np.nan))
    with pytest.raises(ValueError, match="disagree"):
        Skeleton(("a", "b"), [-1, 0], np.zeros((2, 3)), np.full((2, 2), np.nan))
    with pytest.raises(ValueError, match=r"\(\.\.\., 3, 3, 3\)"):
        _chain().forward_kinematics(np.tile(np.eye(3), (2, 1, 1)), np.zeros(3))
