"""core.body: part maps on real skeletons, bad maps, pose_parts, d_B, part geometry."""

import json
import os
from pathlib import Path

import numpy as np
import pytest

from sportsreg.core import rotations as rot
from sportsreg.core.body import Body, load_part_map, part_maps
from sportsreg.core.bvh import read_bvh
from sportsreg.core.errors import InputError

REPO = Path(__file__).resolve().parents[2]
SAMPLE = REPO / "data" / "sample" / "golf_cmu64_01.bvh"
MOCAP = Path(os.environ.get("SPORTSREG_SHARED", REPO.parent / "shared")) / "data" / "mocap"


@pytest.fixture(scope="module")
def golf():
    return read_bvh(SAMPLE, scale=0.05644).frames(slice(0, 448, 16))


@pytest.fixture(scope="module")
def body(golf):
    return Body.from_skeleton(golf.skeleton)


def _cmu_map():
    return next(p for p in part_maps() if p.endswith("parts_cmu31.json"))


def _check_body(body, skeleton):
    assert body.skeleton is skeleton
    p = body.n_parts
    assert body.joint.shape == (p,) and body.parent.shape == (p,)
    assert body.parent[0] == -1 and body.joint[0] == 0
    assert np.all(body.parent[1:] >= 0)
    # a part's parent part holds the drive joint's parent joint
    for k in range(1, p):
        assert body.joint_part[skeleton.parents[body.joint[k]]] == body.parent[k]
    # every joint belongs to its nearest drive ancestor's part
    for j in range(skeleton.n_joints):
        a = j
        while a not in body.joint:
            a = skeleton.parents[a]
        assert body.names[body.joint_part[j]] == body.names[list(body.joint).index(a)]
    assert np.all(body.cap_radius > 0) and len(body.cap_part) == len(body.cap_points)
    axis = body.axis_local()
    np.testing.assert_allclose(np.linalg.norm(axis, axis=1), 1.0)


def test_from_skeleton_cmu(golf, body):
    assert body.n_parts == 15
    assert {"pelvis", "torso", "head", "left_forearm", "right_shank"} <= set(body.names)
    _check_body(body, golf.skeleton)
    # pelvis and torso compare whole rotations, limbs their axes
    assert body.full_frame[body.names.index("pelvis")]
    assert not body.full_frame[body.names.index("left_forearm")]
    # radii scale with the skeleton's height: a twice-as-tall body, twice the radii
    big = Body.from_skeleton(golf.scaled(2.0).skeleton)
    np.testing.assert_allclose(big.cap_radius, 2.0 * body.cap_radius)


def test_from_skeleton_retarget58():
    path = MOCAP / "golf_cmu64_01_retarget58.bvh"
    if not path.is_file():
        pytest.skip(f"no {path} (set SPORTSREG_SHARED to the shared folder)")
    m = read_bvh(path, scale=0.01)
    assert m.skeleton.n_joints == 59
    b = Body.from_skeleton(m.skeleton)
    assert b.n_parts == 15
    _check_body(b, m.skeleton)


def test_part_map_naming_a_missing_joint(tmp_path, golf):
    data = json.loads(Path(_cmu_map()).read_text())
    data["parts"][4]["joint"] = "LeftElbowXYZ"
    path = tmp_path / "parts_bad.json"
    path.write_text(json.dumps(data))
    with pytest.raises(InputError) as e:
        Body.from_skeleton(golf.skeleton, path)
    assert "'LeftElbowXYZ'" in str(e.value)
    assert "parts_bad.json" in str(e.value)
    # a capsule end naming a missing joint, passed as a dict
    data = json.loads(Path(_cmu_map()).read_text())
    data["parts"][2]["capsules"][0][1] = "Nose"
    with pytest.raises(InputError, match="'Nose'"):
        Body.from_skeleton(golf.skeleton, data)


def test_part_map_bad_points(golf):
    data = json.loads(Path(_cmu_map()).read_text())
    data["parts"][3]["end"] = "LeftArm.tip"          # LeftArm has no end site
    with pytest.raises(InputError, match="'LeftArm' has no end site"):
        Body.from_skeleton(golf.skeleton, data)
    data = json.loads(Path(_cmu_map()).read_text())
    data["parts"][3]["end"] = "LeftForeArm.top"
    with pytest.raises(InputError, match="'LeftForeArm.top'"):
        Body.from_skeleton(golf.skeleton, data)
    data = json.loads(Path(_cmu_map()).read_text())
    data["parts"][4]["joint"] = data["parts"][3]["joint"]
    with pytest.raises(InputError, match="share a drive joint"):
        Body.from_skeleton(golf.skeleton, data)
    data = json.loads(Path(_cmu_map()).read_text())
    data["parts"] = data["parts"][1:]               # nothing drives the root
    with pytest.raises(InputError, match="'Hips' must drive a part"):
        Body.from_skeleton(golf.skeleton, data)



def test_fractional_tip_points(golf, body):
    """'Joint.tip*f' is the point a fraction f of the way from the joint to its end site."""
    g, x = golf.forward_kinematics()
    tips = golf.skeleton.tip_positions(g, x)
    sk = golf.skeleton
    head = sk.index("Head")
    data = json.loads(Path(_cmu_map()).read_text())
    data["parts"][2]["capsules"] = [["Head", "Head.tip*0.25", 0.09], ["Head.tip*0.25", "Head.tip", 0.09],
                                    ["Head", "Head.tip*1", 0.09]]
    b = Body.from_skeleton(sk, data)
    caps = b.points(g, x, b.cap_points[b.cap_part == 2])      # (T, 3, 2, 3)
    quarter = x[:, head] + 0.25 * (tips[:, head] - x[:, head])
    np.testing.assert_allclose(caps[:, 0, 1], quarter, atol=1e-12)
    np.testing.assert_allclose(caps[:, 1, 0], quarter, atol=1e-12)
    np.testing.assert_allclose(caps[:, 1, 1], tips[:, head], atol=1e-12)
    np.testing.assert_allclose(caps[:, 2, 1], tips[:, head], atol=1e-12)  # *1 is the tip
    assert b.cap_points[b.cap_part == 2][2, 1, 1] == 1
    with pytest.raises(ValueError):
        b.tip_fraction[0] = 0.5
    for bad in ("Head.tip*0", "Head.tip*1.5", "Head.tip*x", "Head.tip*nan", "Head.top*0.5"):
        data["parts"][2]["capsules"] = [["Head", bad, 0.09]]
        with pytest.raises(InputError, match="0 < f <= 1"):
            Body.from_skeleton(sk, data)
    data["parts"][2]["capsules"] = [["Head", 7, 0.09]]
    with pytest.raises(InputError, match="must be a string"):
        Body.from_skeleton(sk, data)


def test_cmu_head_and_toes_end_where_a_body_does(golf, body):
    """The head capsule's top is a head's vertex, 0.16 m above the head joint for a
    1.75 m adult (not a radius past Head.tip); the toes are 3 cm thick."""
    sk = golf.skeleton
    k = body.cap_radius[0] / 0.095          # the pelvis capsule: 0.095 m at 1.75 m
    eye = np.tile(np.eye(3), (sk.n_joints, 1, 1))
    g, x = sk.forward_kinematics(eye, np.zeros(3))
    head = sk.index("Head")
    axis = sk.tips[head] / np.linalg.norm(sk.tips[head])
    caps = body.points(g, x, body.cap_points)
    c = [i for i in range(len(caps)) if body.cap_points[i, 0, 0] == head][0]
    top = max((caps[c] - x[head]) @ axis) + body.cap_radius[c]
    assert abs(top - 0.16 * k) < 0.003 * k
    assert top < np.linalg.norm(sk.tips[head]) + 0.05 * k
    toe = [i for i in range(len(caps)) if sk.names[body.cap_points[i, 0, 0]] == "LeftToeBase"]
    np.testing.assert_allclose(body.cap_radius[toe], 0.015 * k)

def test_part_map_structure_errors(tmp_path):
    bad = tmp_path / "broken.json"
    bad.write_text('{"parts": [\n  {"name": "x",}\n]}')
    with pytest.raises(InputError) as e:
        load_part_map(bad)
    assert e.value.line == 2
    empty = tmp_path / "empty.json"
    empty.write_text('{"parts": []}')
    with pytest.raises(InputError, match="no 'parts'"):
        load_part_map(empty)
    nojoint = tmp_path / "nojoint.json"
    nojoint.write_text('{"parts": [{"name": "pelvis", "end": "Spine", "capsules": []}]}')
    with pytest.raises(InputError, match="'joint'"):
        load_part_map(nojoint)


def test_pose_parts_with_current_rotations_is_identity(golf, body):
    g, x = golf.forward_kinematics()
    r, _ = body.part_frames(g, x)
    out = body.pose_parts(golf.rotations, r)
    np.testing.assert_allclose(out, golf.rotations, atol=1e-9)


def test_pose_parts_puts_parts_where_wanted(golf, body):
    g, x = golf.forward_kinematics()
    r, _ = body.part_frames(g, x)
    turn = rot.axis_angle_to_matrix(np.random.default_rng(0).normal(0, 0.5, r.shape[:-2] + (3,)))
    want = turn @ r
    out = body.pose_parts(golf.rotations, want)
    g2, x2 = golf.skeleton.forward_kinematics(out, golf.root)
    np.testing.assert_allclose(body.part_frames(g2, x2)[0], want, atol=1e-9)
    # joints inside a part keep their local rotations
    inner = np.setdiff1d(np.arange(golf.skeleton.n_joints), body.joint)
    np.testing.assert_array_equal(out[:, inner], golf.rotations[:, inner])
    # the parts are rigid: their shapes in their own frames do not change
    for a, b in zip(body.part_geometry(g, x), body.part_geometry(g2, x2)):
        np.testing.assert_allclose(a, b, atol=1e-9)


def test_pose_parts_subset_moves_children_along(golf, body):
    g, x = golf.forward_kinematics()
    r, _ = body.part_frames(g, x)
    p = body.names.index("left_upper_arm")
    child = body.names.index("left_forearm")
    turn = rot.axis_rotation("Z", np.radians(30.0))
    out = body.pose_parts(golf.rotations, turn @ r[:, [p]], parts=[p])
    g2, x2 = golf.skeleton.forward_kinematics(out, golf.root)
    r2, _ = body.part_frames(g2, x2)
    np.testing.assert_allclose(r2[:, p], turn @ r[:, p], atol=1e-9)
    # the forearm keeps its local rotation, so it turns with the upper arm
    np.testing.assert_allclose(r2[:, child], turn @ r[:, child], atol=1e-9)
    others = [k for k in range(body.n_parts)
              if not golf.skeleton.is_ancestor(body.joint[p], body.joint[k])]
    np.testing.assert_allclose(r2[:, others], r[:, others], atol=1e-9)


def test_posture_error_identical_is_zero(golf, body):
    g, x = golf.forward_kinematics()
    r, _ = body.part_frames(g, x)
    err = body.posture_error(r, r)
    assert err.shape == (golf.n_frames, body.n_parts)
    np.testing.assert_allclose(err, 0.0, atol=1e-4)


def test_posture_error_hand_worked_90_degrees(body):
    p = body.n_parts
    eye = np.tile(np.eye(3), (p, 1, 1))
    axis = body.axis_local()
    # a quarter turn of every part about its own long axis
    twist = rot.axis_angle_to_matrix(axis * (np.pi / 2))
    err = body.posture_error(eye, twist)
    np.testing.assert_allclose(err[body.full_frame], 90.0, atol=1e-6)   # torso: seen
    np.testing.assert_allclose(err[~body.full_frame], 0.0, atol=1e-4)   # limbs: not seen
    # a quarter turn about an axis perpendicular to the long one
    perp = np.cross(axis, np.where(np.abs(axis[:, :1]) < 0.9, [1.0, 0, 0], [0, 1.0, 0]))
    perp /= np.linalg.norm(perp, axis=1, keepdims=True)
    bend = rot.axis_angle_to_matrix(perp * (np.pi / 2))
    np.testing.assert_allclose(body.posture_error(eye, bend), 90.0, atol=1e-6)
    # 45° bend on one part only: only that part's error moves
    k = body.names.index("right_forearm")
    some = eye.copy()
    some[k] = rot.axis_angle_to_matrix(perp[k] * (np.pi / 4))
    want = np.zeros(p)
    want[k] = 45.0
    np.testing.assert_allclose(body.posture_error(eye, some), want, atol=1e-4)


def test_part_geometry_consistency(golf, body):
    g, x = golf.forward_kinematics()
    attach, end, caps = body.part_geometry(g, x)
    r, o = body.part_frames(g, x)
    n = golf.n_frames
    assert attach.shape == (n, body.n_parts, 3) and end.shape == (n, body.n_parts, 3)
    assert caps.shape == (n, len(body.cap_part), 2, 3)
    np.testing.assert_array_equal(attach[:, 0], 0.0)
    for k in range(1, body.n_parts):
        q = body.parent[k]
        # the child's origin is the parent's origin plus the attach point in its frame
        np.testing.assert_allclose(o[:, q] + np.einsum("nab,nb->na", r[:, q], attach[:, k]),
                                   o[:, k], atol=1e-9)
    # the end point, back in the world, is the named joint or tip
    tips = golf.skeleton.tip_positions(g, x)
    for k in range(body.n_parts):
        j, is_tip = body.end[k]
        world = o[:, k] + np.einsum("nab,nb->na", r[:, k], end[:, k])
        np.testing.assert_allclose(world, tips[:, j] if is_tip else x[:, j], atol=1e-9)


def _capsule_surface(a, b, r, n, rng):
    """(n, 3) points on the capsule of segment a-b and radius r."""
    d = b - a
    u = np.cross(d, [0.3, 0.5, 0.8])
    u /= np.linalg.norm(u)
    w = np.cross(d / np.linalg.norm(d), u)
    t = rng.uniform(-0.2, 1.2, n)   # past either end: the round caps
    phi = rng.uniform(0, 2 * np.pi, n)
    radial = np.cos(phi)[:, None] * u + np.sin(phi)[:, None] * w
    axis = a + np.clip(t, 0, 1)[:, None] * d
    out = (t < 0) | (t > 1)   # on a cap: a point of the half sphere
    cap = rng.normal(size=(n, 3))
    cap /= np.linalg.norm(cap, axis=1, keepdims=True)
    cap *= np.sign(cap @ d)[:, None] * np.where(t < 0, -1, 1)[:, None]
    return axis + np.where(out[:, None], cap, radial) * r


def test_capsules_fitted_to_a_mesh_take_its_radii_and_leave_a_prop_out(body):
    rng = np.random.default_rng(3)
    sk = body.skeleton
    eye = np.tile(np.eye(3), (sk.n_joints, 1, 1))
    g, x = sk.forward_kinematics(eye, np.zeros(3))
    ends = body.points(g, x, body.cap_points)
    verts, want = {}, body.cap_radius.copy()
    for name in ("left_thigh", "right_forearm", "head"):
        p = body.names.index(name)
        pts = []
        for c in np.flatnonzero(body.cap_part == p):
            want[c] = body.cap_radius[c] * (1.3 if name != "head" else 0.8)
            pts.append(_capsule_surface(*ends[c], want[c], 400, rng))
        verts[name] = np.concatenate(pts) - x[body.joint[p]]
    # a club skinned to the right hand: 300 vertices along a shaft 1 m out
    hand = body.names.index("right_hand")
    c = np.flatnonzero(body.cap_part == hand)[0]
    own = _capsule_surface(*ends[c], body.cap_radius[c], 60, rng)
    shaft = ends[c, 1] + np.linspace(0.3, 1.0, 300)[:, None] * np.array([0.0, 0.0, -1.0])
    verts["right_hand"] = np.concatenate([own, shaft]) - x[body.joint[hand]]
    verts["left_hand"] = np.zeros((3, 3))   # too few to fit: the standard radius stays
    same, fit = body.fitted_to({"left_hand": verts["left_hand"]}, name="Body")
    assert same is body and not fit.fitted.any()    # nothing fitted: still "capsules"
    fitted, fit = body.fitted_to(verts, name="Body")
    assert fitted.shape == "mesh Body" and body.shape == "capsules"
    np.testing.assert_allclose(fitted.cap_radius, want, rtol=0.02)
    assert fit.left_out == {"right_hand": 300}
    assert fitted.cap_radius[c] == pytest.approx(body.cap_radius[c], rel=0.02)
    left_hand = body.cap_part == body.names.index("left_hand")
    assert not fit.fitted[left_hand].any() and fit.fitted[body.cap_part == hand].all()
    np.testing.assert_array_equal(fitted.cap_radius[left_hand], body.cap_radius[left_hand])
    assert np.all(body.cap_radius == Body.from_skeleton(sk).cap_radius)   # body unchanged


def test_a_fitted_capsule_keeps_a_floor_and_a_vertex_near_any_of_its_parts_capsules(body):
    sk = body.skeleton
    eye = np.tile(np.eye(3), (sk.n_joints, 1, 1))
    g, x = sk.forward_kinematics(eye, np.zeros(3))
    ends = body.points(g, x, body.cap_points)
    hand = body.names.index("left_hand")
    c = np.flatnonzero(body.cap_part == hand)[0]
    on_axis = np.linspace(ends[c, 0], ends[c, 1], 20) - x[body.joint[hand]]
    fitted, fit = body.fitted_to({"left_hand": on_axis})
    assert fit.fitted[c] and fitted.cap_radius[c] == pytest.approx(0.2 * body.cap_radius[c])
    # points whose nearest capsule surface is the torso's thin shoulder bar, out of its
    # reach, but within reach of a thick spine capsule: body, not a prop
    from sportsreg.core.body import segment_distances
    torso = body.names.index("torso")
    caps = np.flatnonzero(body.cap_part == torso)
    r = body.cap_radius[caps]
    grid = np.stack(np.meshgrid(*[np.linspace(-0.5, 0.5, 21)] * 3), -1).reshape(-1, 3)
    pts = grid + ends[caps].reshape(-1, 3).mean(0)
    d = segment_distances(pts, ends[caps])
    nearest = np.argmin(d - r, axis=1)
    far_from_nearest = d[np.arange(len(d)), nearest] > 3 * r[nearest]
    near_another = (d <= 3 * r).any(axis=1)
    pick = pts[far_from_nearest & near_another]
    assert len(pick) > 10
    _, fit = body.fitted_to({"torso": pick - x[body.joint[torso]]})
    assert fit.left_out == {}
    _, fit = body.fitted_to({"torso": pts[~near_another] - x[body.joint[torso]]})
    assert fit.left_out == {"torso": int((~near_another).sum())}


def test_a_body_shape_round_trips_and_scales_with_the_skeletons_height(golf, body, tmp_path):
    import dataclasses
    from sportsreg.core.body import read_shape, write_shape
    thick = dataclasses.replace(body, cap_radius=body.cap_radius * 1.2, shape="mesh Body")
    write_shape(tmp_path / "body.json", thick)
    back = read_shape(tmp_path / "body.json", body)
    assert back.shape == "mesh Body"
    np.testing.assert_allclose(back.cap_radius, thick.cap_radius, rtol=1e-12)
    taller = dataclasses.replace(golf.skeleton, offsets=golf.skeleton.offsets * 1.1,
                                 tips=golf.skeleton.tips * 1.1)
    np.testing.assert_allclose(read_shape(tmp_path / "body.json",
                                          Body.from_skeleton(taller)).cap_radius,
                               thick.cap_radius * 1.1, rtol=1e-9)
    data = thick.shape_dict()
    for change, message in ((dict(capsules=[dict(data["capsules"][0], part=["pelvis"])]
                                  + data["capsules"][1:]), r"capsule 0: part must be"),
                            (dict(shape={"a": 1}), "shape must be a text"),
                            (dict(height_m=0), "height_m must be a person's height"),
                            (dict(capsules=data["capsules"][:-1]), "has 20 capsules")):
        with pytest.raises(InputError, match=message):
            body.with_shape({**data, **change}, source="b.json")
    with pytest.raises(InputError, match="not a body file"):
        (tmp_path / "other.json").write_text('{"schema": "sportsreg.criteria/1"}')
        read_shape(tmp_path / "other.json", body)


@pytest.mark.parametrize("verts, message", [
    ({"tail": np.zeros((10, 3))}, "no body part is named 'tail'"),
    ({"head": np.full((10, 3), np.nan)}, "part 'head' must be finite"),
    ({"head": np.zeros((10, 2))}, r"part 'head' must be finite \(N, 3\)"),
])
def test_fitting_to_a_mesh_names_what_is_wrong(body, verts, message):
    with pytest.raises(InputError, match=message):
        body.fitted_to(verts, name="Body")
