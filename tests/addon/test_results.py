"""Results as keyframed annotations, the body model from Blender, overlays, headless saving.

The result files are built from a real take: 20 performer frames made from the
golf reference (every 3rd frame, each joint bent by a random rotation, the
whole body turned and moved), so the true postures, C and errors are known.
"""

import hashlib
import os
import warnings
import json

import numpy as np
import pytest

import bpy

from sportsreg.core import rotations as rot
from sportsreg.core.body import Body
from sportsreg.core.bvh import read_bvh
from sportsreg.core.errors import InputError

TAKE = "golf_cmu64_01.bvh"
SCALE = 0.05644
T2 = 20
TOL = 1e-3  # metres


def _result(motion, c, rotations, root, *, camera=None):
    sk = motion.skeleton
    body = Body.from_skeleton(sk)
    g, pos = sk.forward_kinematics(rotations, root)
    gr, rpos = motion.forward_kinematics()
    err = body.posture_error(body.part_frames(g, pos)[0],
                             body.part_frames(gr[c], rpos[c])[0])
    cam = camera or {"model": "scaled_orthographic", "azimuth_deg": 10.0,
                     "elevation_deg": 5.0, "scale_px_per_m": 80.0,
                     "offset_px": [160.0, 200.0], "size": [320, 240]}
    frames = [{"t": t, "reference_frame": int(c[t]), "error_deg": float(err[t].mean()),
               "part_error_deg": {p: float(err[t, k]) for k, p in enumerate(body.names)},
               "positions": {n: pos[t, j].tolist() for j, n in enumerate(sk.names)},
               "reference_positions": {n: rpos[c[t], j].tolist()
                                       for j, n in enumerate(sk.names)},
               "candidates": 20} for t in range(len(c))]
    return {"schema": "sportsreg.result/1",
            "reference": {"source": TAKE, "frames": motion.n_frames, "fps": motion.fps},
            "video": {"source": "performer.mp4", "frames": len(c), "fps": 30.0,
                      "size": cam["size"]},
            "camera": cam, "parts": list(body.names), "joints": list(sk.names),
            "boundaries": {"reference": [0, 60], "performer": [0, 7, 19]},
            "frames": frames,
            "summary": {"mean_error_deg": float(err.mean()), "seconds": {}}}, pos, err, body


@pytest.fixture
def take(mocap_dir, clean_scene):
    """(armature, core motion, result dict, true positions, part errors, body, rotations)."""
    from sportsreg.sportsreg_addon import blender_io
    path = mocap_dir / TAKE
    if not path.is_file():
        pytest.skip(f"{path} is missing")
    motion = read_bvh(path, scale=SCALE)
    arm = blender_io.import_bvh(path, scale=SCALE)
    rng = np.random.default_rng(7)
    c = np.arange(T2) * 3
    r = motion.rotations[c] @ rot.axis_angle_to_matrix(
        rng.normal(scale=0.25, size=(T2, motion.skeleton.n_joints, 3)))
    yaw = rot.axis_angle_to_matrix(np.array([0.0, 0.0, 0.4]))
    r[:, 0] = yaw @ r[:, 0]
    root = motion.root[c] @ yaw.T + np.array([0.6, -0.3, 0.0])
    result, pos, err, body = _result(motion, c, r, root)
    return arm, motion, result, pos, err, body, r


def _bag(ob):
    ad = ob.animation_data
    return ad.action.layers[0].strips[0].channelbag(ad.action_slot)


def _keys(fc):
    co = np.empty(2 * len(fc.keyframe_points), dtype=np.float32)
    fc.keyframe_points.foreach_get("co", co)
    return co.reshape(-1, 2)


def _file_state():
    """A digest of everything a registration might touch in the file."""
    h = hashlib.sha1()
    for name in ("objects", "actions", "collections", "meshes", "armatures", "cameras",
                 "movieclips", "images"):
        h.update(f"{name}:{sorted(x.name for x in getattr(bpy.data, name))}".encode())
    scene = bpy.context.scene
    h.update(repr([(m.name, m.frame) for m in scene.timeline_markers]).encode())
    h.update(repr((scene.frame_current, scene.frame_start, scene.frame_end,
                   scene.render.fps)).encode())
    for ob in bpy.data.objects:
        h.update(np.array(ob.matrix_world).tobytes())
        if ob.type == "ARMATURE":
            n = len(ob.pose.bones)
            buf = np.empty(4 * n, dtype=np.float32)
            ob.pose.bones.foreach_get("rotation_quaternion", buf)
            h.update(buf.tobytes())
            ad = ob.animation_data
            if ad and ad.action:
                for layer in ad.action.layers:
                    for strip in layer.strips:
                        for bag in strip.channelbags:
                            for fc in bag.fcurves:
                                h.update(fc.data_path.encode())
                                h.update(_keys(fc).tobytes())
    return h.hexdigest()


# --- apply_result -----------------------------------------------------------

def test_apply_result_keys_the_recovered_posture(take):
    from sportsreg.sportsreg_addon import blender_io, results
    arm, motion, result, pos, err, body, _ = take
    names = list(motion.skeleton.names)
    render = bpy.context.scene.render
    assert (render.resolution_x, render.resolution_y) == (1920, 1080)   # Blender's own
    info = results.apply_result(bpy.context, result, arm)
    # the result's camera frames the 4:3 video's width; Blender would fit the clip
    # behind it into the 16:9 output: said, and the user's scene left as it is
    assert len(info["warnings"]) == 1
    assert info["warnings"][0].startswith("the scene's output is 1920x1080, the video "
                                          "320x240: set Output > Format > Resolution")
    assert (render.resolution_x, render.resolution_y) == (1920, 1080)
    render.resolution_x, render.resolution_y, render.resolution_percentage = 640, 480, 50
    assert results.view_problems(bpy.context.scene, result) == []
    col = info["collection"]
    assert col.name == "SportsReg Results"
    assert {info["performer"], info["ghost"], info["camera"]} <= set(col.objects)

    perf = info["performer"]
    bag = _bag(perf)
    rot_curves = [fc for fc in bag.fcurves if fc.data_path.endswith("rotation_quaternion")]
    assert len(rot_curves) == 4 * len(names)
    for fc in bag.fcurves:  # one key per video frame, at scene frames 1..20
        co = _keys(fc)
        assert len(co) == T2
        np.testing.assert_array_equal(co[:, 0], np.arange(T2) + bpy.context.scene.frame_start)

    heads = blender_io.joint_positions(perf, names, np.arange(T2) + 1)
    off = np.linalg.norm(heads - pos, axis=-1)
    assert off.max() < TOL, f"joint {names[np.argmax(off.max(0))]} off by {off.max():.2e} m"
    # the performer differs from the reference, so the check is not vacuous
    assert np.linalg.norm(pos - motion.positions()[np.arange(T2) * 3], axis=-1).max() > 0.05

    ghost = blender_io.joint_positions(info["ghost"], names, np.arange(T2) + 1)
    ref = np.array([[f["reference_positions"][n] for n in names] for f in result["frames"]])
    assert np.abs(ghost - ref).max() < TOL


def test_apply_result_error_curves_and_boundaries(take):
    from sportsreg.sportsreg_addon import results
    arm, motion, result, pos, err, body, _ = take
    bpy.context.scene.timeline_markers.new("mine", frame=3)
    info = results.apply_result(bpy.context, result, arm)
    perf = info["performer"]
    curves = {fc.data_path: fc for fc in _bag(perf).fcurves}
    sk = motion.skeleton
    for j, name in enumerate(sk.names):
        fc = curves[f'pose.bones["{name}"]["sportsreg_error_deg"]']
        p = body.joint_part[j]
        np.testing.assert_allclose(_keys(fc)[:, 1], err[:, p], atol=1e-3)
        assert fc.group.name == f"Error: {body.names[p]}"   # which part, in the Graph Editor
    assert info["collection"][results.FRAME_START_PROP] == bpy.context.scene.frame_start
        # and Blender evaluates it: the property follows the frame
    total = curves['["sportsreg_error_deg"]']
    np.testing.assert_allclose(_keys(total)[:, 1], err.mean(1), atol=1e-3)
    bpy.context.scene.frame_set(6)
    assert perf["sportsreg_error_deg"] == pytest.approx(err[5].mean(), abs=1e-3)
    hand = sk.names.index("RightHand")
    assert perf.pose.bones["RightHand"]["sportsreg_error_deg"] == pytest.approx(
        err[5, body.joint_part[hand]], abs=1e-3)
    assert "sportsreg_domain_error_deg" not in perf       # registered without criteria

    # the boundaries stay with the result; the timeline gets markers only on request
    assert info["markers"] == [1, 8, 20]
    assert list(info["collection"]["sportsreg_boundaries"]) == [1, 8, 20]
    assert [(m.name, m.frame) for m in bpy.context.scene.timeline_markers] == [("mine", 3)]
    # bones coloured: the worst part is redder than the best
    mean = err.mean(0)
    worst = sk.names[body.joint[np.argmax(mean)]]
    best = sk.names[body.joint[np.argmin(mean)]]
    cw = perf.pose.bones[worst].color
    cb = perf.pose.bones[best].color
    assert cw.palette == "CUSTOM"
    assert cw.custom.normal[0] - cw.custom.normal[1] > cb.custom.normal[0] - cb.custom.normal[1]


def test_a_result_longer_than_the_scene_is_said_and_the_scene_left_alone(take):
    from sportsreg.sportsreg_addon import results
    arm, motion, result, *_ = take
    scene = bpy.context.scene
    scene.frame_start, scene.frame_end = 1, 12
    info = results.apply_result(bpy.context, result, arm)
    assert (f"the result covers scene frames 1..{T2}, beyond the scene's frame range 1..12: "
            "set the scene's Start and End to play all of it") in info["warnings"]
    assert (scene.frame_start, scene.frame_end) == (1, 12)
    scene.frame_end = T2
    assert not any("beyond" in w for w in results.apply_result(bpy.context, result,
                                                                arm)["warnings"])


def test_frames_where_the_performer_was_lost_are_flagged_and_held_not_invented(take):
    """Video frames 8-11 lost: the keys used to ramp smoothly through them, as if
    registered. Now the curves hold frame 7, sportsreg_lost is 1 there, and the
    run says so."""
    from sportsreg.sportsreg_addon import results
    arm, motion, result, pos, err, body, _ = take
    lost = [8, 9, 10, 11]
    result["frames"] = [f for f in result["frames"] if f["t"] not in lost]
    result["video"]["lost_frames"] = [10, 8, 11, 9]   # as listed, not sorted: held all the same
    info = results.apply_result(bpy.context, result, arm)
    assert any("lost on 4 video frame(s)" in w for w in info["warnings"])
    perf, ghost, scene = info["performer"], info["ghost"], bpy.context.scene
    start = scene.frame_start
    for t in range(T2):
        scene.frame_set(start + t)
        assert perf[results.LOST_PROP] == (1 if t in lost else 0), t
        held = 7 if t in lost else t
        assert perf["sportsreg_error_deg"] == pytest.approx(err[held].mean(), abs=1e-3), t
    # every curve of both armatures holds its key before the gap
    for ob in (perf, ghost):
        for fc in _bag(ob).fcurves:
            if fc.data_path == f'["{results.LOST_PROP}"]':
                continue
            modes = [k.interpolation for k in fc.keyframe_points]
            assert modes[7] == "CONSTANT" and modes.count("CONSTANT") == 1, fc.data_path


def test_apply_result_leaves_the_users_data_alone(take):
    from sportsreg.sportsreg_addon import results
    arm, motion, result, *_ = take
    for ob in bpy.data.objects:
        ob.select_set(False)
    arm.select_set(True)
    bpy.context.view_layer.objects.active = arm
    action = arm.animation_data.action
    keys = [_keys(fc).copy() for fc in _bag(arm).fcurves]
    frame = bpy.context.scene.frame_current
    info = results.apply_result(bpy.context, result, arm)
    # the copies are not selected, nor active: the user's selection is as it was
    assert [ob for ob in bpy.context.view_layer.objects if ob.select_get()] == [arm]
    assert bpy.context.view_layer.objects.active == arm
    assert not info["performer"].select_get() and not info["ghost"].select_get()
    assert arm.animation_data.action == action
    after = [_keys(fc) for fc in _bag(arm).fcurves]
    assert all(np.array_equal(a, b) for a, b in zip(keys, after)) and len(keys) == len(after)
    assert bpy.context.scene.frame_current == frame
    assert arm.data.users == 1  # the copies have their own armature data
    # a second apply makes a second collection, never overwrites the first
    info = results.apply_result(bpy.context, result, arm)
    assert info["collection"].name == "SportsReg Results.001"


def test_apply_result_with_explicit_rotations(take):
    from sportsreg.sportsreg_addon import blender_io, results
    arm, motion, result, pos, err, body, r = take
    for f, rt in zip(result["frames"], r):
        f["rotations"] = {n: rt[j].tolist() for j, n in enumerate(motion.skeleton.names)}
    info = results.apply_result(bpy.context, result, arm)
    heads = blender_io.joint_positions(info["performer"], motion.skeleton.names,
                                       np.arange(T2) + 1)
    assert np.abs(heads - pos).max() < TOL
    # the twist is the given one: bone rotations equal the given local rotations
    from sportsreg.sportsreg_addon import body_model
    back = body_model.read_motion(info["performer"], frames=np.arange(T2) + 1)
    assert rot.rotation_angle(back.rotations, r).max() < 0.05  # degrees


def test_apply_result_bad_input(take):
    from sportsreg.sportsreg_addon import results
    arm, motion, result, *_ = take
    with pytest.raises(InputError, match="schema"):
        results.apply_result(bpy.context, {**result, "schema": "other/1"}, arm)
    bad = json.loads(json.dumps(result))
    bad["joints"][3] = "NoSuchBone"
    for f in bad["frames"]:
        f["positions"]["NoSuchBone"] = [0, 0, 0]
    with pytest.raises(InputError, match="NoSuchBone"):
        results.apply_result(bpy.context, bad, arm)
    arm.animation_data.action = None
    with pytest.raises(InputError, match="no action"):
        results.apply_result(bpy.context, result, arm)
    assert "SportsReg Results" not in bpy.data.collections


def test_load_result_operator_and_file_roundtrip(take, tmp_path):
    import sportsreg
    from sportsreg.core import report
    arm, motion, result, pos, err, body, _ = take
    path = tmp_path / "result.json"
    path.write_text(json.dumps(result))
    assert report.load_result(path)["joints"] == result["joints"]
    sportsreg.register()
    try:
        bpy.context.scene.sportsreg.reference = arm
        assert bpy.ops.sportsreg.load_result(filepath=str(path)) == {"FINISHED"}
        assert "SportsReg Results" in bpy.data.collections
        out = tmp_path / "copy.json"
        assert bpy.ops.sportsreg.export_result(filepath=str(out)) == {"FINISHED"}
        assert json.loads(out.read_text())["frames"][3] == result["frames"][3]
        rows = bpy.context.scene.sportsreg.results
        assert len(rows) == len(result["parts"])
        row = rows[list(body.names).index("right_hand")]
        k = list(body.names).index("right_hand")
        assert row.name == "right_hand"
        assert row.mean_deg == pytest.approx(err[:, k].mean(), abs=1e-3)
        assert row.worst_frame == 1 + int(np.argmax(err[:, k]))
        # the panel reads the video frame as errors.csv numbers it, not the scene's
        assert row.worst_t == result["frames"][int(np.argmax(err[:, k]))]["t"]
        from sportsreg.sportsreg_addon.panels import worst_label
        assert worst_label(row) == f"{row.worst_deg:.0f}° @ t'{row.worst_t}"
        old = rows.add()                 # a row saved before t' was kept has -1
        old.worst_deg, old.worst_frame = 12.0, 7
        assert worst_label(old) == "12° @ 7"
        rows.remove(len(rows) - 1)
        bpy.context.scene.sportsreg.results_index = 0
        bpy.ops.sportsreg.jump_to_frame()       # the selected row's worst frame
        assert bpy.context.scene.frame_current == rows[0].worst_frame
        # a row's button goes to its own worst frame, a negative one too (a clip's
        # Frame Offset can put results there): it went to the selected row's
        rows[k].worst_frame = -9
        bpy.ops.sportsreg.jump_to_frame(row=k)
        assert bpy.context.scene.frame_current == -9
        bpy.ops.sportsreg.jump_to_frame(frame=-12)
        assert bpy.context.scene.frame_current == -12
    finally:
        sportsreg.unregister()



def test_a_result_with_segments_shows_the_order_performed(take, tmp_path):
    import sportsreg
    from sportsreg.core import report
    from sportsreg.core.order import SegmentOrder
    arm, motion, result, *_ = take
    found = SegmentOrder(segments=(0, 1, 1, 2), starts=(0, 5, 10, 15), path=np.zeros(T2),
                         n_segments=3)
    performed = json.loads(json.dumps(result))
    performed["segments"] = {"reference": [0, 20, 40, 60], "order": [0, 1, 1, 2],
                             "starts": [0, 5, 10, 15], "skipped": [], "repeated": [1],
                             "in_order": False}
    sportsreg.register()
    try:
        s = bpy.context.scene.sportsreg
        s.reference = arm
        for data, want in ((performed, report.describe_order(found)), (result, "")):
            path = tmp_path / "result.json"
            path.write_text(json.dumps(data))
            assert bpy.ops.sportsreg.load_result(filepath=str(path)) == {"FINISHED"}
            assert s.order_text == want   # the second, without segments, clears the first's
        assert report.describe_order(found) == "segments performed: 1 2 2 3 (repeated 2)"
        skipped = dict(performed["segments"], order=[0, 2], starts=[0, 9], skipped=[1],
                       repeated=[])
        from sportsreg.sportsreg_addon import results
        assert results.order_text({"segments": skipped}) == \
            "segments performed: 1 3 (skipped 2)"
        assert results.order_text({"segments": dict(skipped, order=[0, 1, 2], skipped=[],
                                                    in_order=True)}) == \
            "segments performed in the reference's order: 1 2 3"
    finally:
        sportsreg.unregister()


def _damaged(result, change):
    bad = json.loads(json.dumps(result))
    change(bad)
    return bad


@pytest.mark.parametrize("change, message", [
    (lambda r: r["frames"][2].update(t="abc"), "frame entry 2: t must be a whole number"),
    (lambda r: r["frames"][4].update(t=r["frames"][3]["t"]), "a second entry for video frame 3"),
    (lambda r: r["frames"][1]["positions"].update(Hips=[0.0, 1.0]),
     "video frame 1: positions of joint 'Hips' must be 3 numbers"),
    (lambda r: r["frames"][0].update(reference_frame=99999),
     "reference_frame must be a whole number >= 0 below reference.frames"),
    (lambda r: r["frames"][5].update(error_deg=None), "video frame 5: error_deg must be a number"),
    (lambda r: r["reference"].update(frames="many"), "reference.frames must be a whole number"),
    (lambda r: r["boundaries"].update(performer=["x"]), "boundaries.performer must be a list"),
    (lambda r: r["summary"].update(mean_error_deg="n/a"), "summary.mean_error_deg"),
    (lambda r: r["summary"].update(mean_error_deg=None), "summary.mean_error_deg"),
    (lambda r: r.update(video=None), "'video' must be an object"),
    (lambda r: r["video"].update(rotate="x"), "video.rotate must be 0, 90, 180 or 270"),
    (lambda r: r["video"].update(rotation_metadata=45),
     "video.rotation_metadata must be 0, 90, 180 or 270"),
    (lambda r: r["joints"].append(3), "joints must be distinct names"),
    (lambda r: r["camera"].pop("size"), "the camera has no 'size'"),
    (lambda r: r["frames"][1]["positions"].update(Hips=[[0.0, 1.0, 2.0]]),
     "positions of joint 'Hips' must be 3 numbers"),
    (lambda r: [f.update(rotations={j: [1.0, 0.0, 0.0, 0.0] for j in r["joints"]})
                for f in r["frames"]] and r["frames"][2]["rotations"].update(
                    Hips=[[1.0, 0.0, 0.0], [0.0, 1.0, 0.0], [0.0, 0.0, 1.0]]),
     "video frame 2: rotations of joint 'Hips' must be a quaternion"),
    # past Blender's last frame: an OverflowError from the markers, or keys no one sees
    (lambda r: r["frames"][0].update(t=10 ** 12), r"t must be a whole number >= 0 \(at most "
     r"1048574, Blender's last frame\), got 1000000000000"),
    (lambda r: r["boundaries"].update(performer=[3, 10 ** 12]),
     r"boundaries.performer must be a list of frames \(whole numbers >= 0, at most 1048574"),
    (lambda r: r["video"].update(lost_frames=[10 ** 12]),
     r"video.lost_frames must be a list of whole frame numbers >= 0 \(at most 1048574"),
    # finite but no pose: they loaded as infinite or arbitrary keys
    (lambda r: r["frames"][1]["positions"].update(Hips=[1e300, 0.0, 0.0]),
     "video frame 1: positions of joint 'Hips' must lie within 10000 m of the origin"),
    (lambda r: [f.update(rotations={j: [1.0, 0.0, 0.0, 0.0] for j in r["joints"]})
                for f in r["frames"]] and r["frames"][2]["rotations"].update(
                    Hips=[1e-300, 0.0, 0.0, 0.0]),
     "video frame 2: rotations of joint 'Hips' must be a quaternion"),
    (lambda r: [f.update(rotations={j: [[1.0, 0.0, 0.0], [0.0, 1.0, 0.0], [0.0, 0.0, 1.0]]
                                    for j in r["joints"]}) for f in r["frames"]]
     and r["frames"][3]["rotations"].update(Hips=[[0.0] * 3] * 3),
     "video frame 3: rotations of joint 'Hips' must be a quaternion .* or a 3x3 rotation"),
])
def test_a_damaged_result_is_refused_before_the_scene_changes(take, change, message):
    """Types and shapes are checked as well as keys; a refused result adds
    nothing to the file, nor changes the panel's list."""
    from sportsreg.sportsreg_addon import results
    arm, motion, result, *_ = take
    before = _file_state()
    with pytest.raises(InputError, match=message):
        results.apply_result(bpy.context, _damaged(result, change), arm, source="r.json")
    assert _file_state() == before


def test_a_failure_while_adding_a_result_removes_what_it_added(take, monkeypatch):
    """Whatever goes wrong once the collection is made (here: the camera's
    maker), the file is left as it was."""
    from sportsreg.sportsreg_addon import results
    arm, motion, result, *_ = take
    before = _file_state()

    def broken(*args, **kwargs):
        raise RuntimeError("made to fail")
    monkeypatch.setattr(results, "_camera_object", broken)
    with pytest.raises(RuntimeError, match="made to fail"):
        results.apply_result(bpy.context, result, arm)
    assert _file_state() == before
    assert "SportsReg Results" not in bpy.data.collections


def test_file_operators_report_bad_paths_without_a_traceback(take, tmp_path):
    """Export onto a folder, under a file, or with no name; Load with no name."""
    import sportsreg
    arm, motion, result, *_ = take
    path = tmp_path / "result.json"
    path.write_text(json.dumps(result))
    (tmp_path / "plain").write_text("a file")
    sportsreg.register()
    try:
        bpy.context.scene.sportsreg.reference = arm
        with pytest.raises(RuntimeError, match="no file chosen"):
            bpy.ops.sportsreg.load_result(filepath="")
        assert bpy.ops.sportsreg.load_result(filepath=str(path)) == {"FINISHED"}
        for target, message in ((tmp_path, "must name a file; this is a folder"),
                                (tmp_path / "plain" / "x.json", "cannot make its folder"),
                                ("", "no file chosen")):
            with pytest.raises(RuntimeError, match=message) as err:
                bpy.ops.sportsreg.export_result(filepath=str(target))
            assert "Traceback" not in str(err.value)
    finally:
        sportsreg.unregister()


def test_segment_markers_replace_only_their_own(take):
    """Mark Segments replaces 'sportsreg:seg N' markers, not a user's marker
    whose name merely begins with the same letters."""
    from sportsreg.sportsreg_addon import results
    arm, motion, result, *_ = take
    scene = bpy.context.scene
    scene.timeline_markers.new("sportsreg:segment notes", frame=3)
    scene.timeline_markers.new("sportsreg:seg 9", frame=4)   # an earlier run's
    info = results.apply_result(bpy.context, result, arm)
    frames = results.mark_segments(scene, info["collection"])
    names = sorted(m.name for m in scene.timeline_markers)
    assert names == sorted(["sportsreg:segment notes"]
                           + [f"sportsreg:seg {k}" for k in range(len(frames))])


# --- pure parts -------------------------------------------------------------

def test_solve_rotations_recovers_positions_and_keeps_reference(mocap_dir):
    from sportsreg.core.skeleton import solve_rotations
    motion = read_bvh(mocap_dir / TAKE, scale=SCALE).frames(slice(0, 30))
    sk = motion.skeleton
    # the reference itself: rotations come back (up to the twist of leaf-less joints)
    same = solve_rotations(sk, motion.positions(), motion.rotations)
    assert rot.rotation_angle(same, motion.rotations).max() < 1e-3
    rng = np.random.default_rng(1)
    other = motion.rotations @ rot.axis_angle_to_matrix(rng.normal(scale=0.4,
                                                                   size=(30, sk.n_joints, 3)))
    _, want = sk.forward_kinematics(other, motion.root)
    solved = solve_rotations(sk, want, motion.rotations)
    _, got = sk.forward_kinematics(solved, motion.root)
    assert np.abs(got - want).max() < 1e-9


def test_draw_overlay_draws_both_skeletons():
    from sportsreg.core.overlay import draw_overlay
    img = np.zeros((60, 80, 3), dtype=np.uint8)
    parents = np.array([-1, 0, 1])
    perf = np.array([[10, 10], [40, 10], [40, 50]], dtype=float)
    ghost = perf + [20, 0]
    out = draw_overlay(img, perf, parents, ghost_xy=ghost, performer_colour=(0, 0, 255),
                       ghost_colour=(255, 0, 0))
    assert img.max() == 0  # the input is untouched
    # lines are anti-aliased: test the dominant channel
    b, g, r = out[10, 25]                          # on the performer's first bone
    assert r > 150 and b == g == 0
    b, g, r = out[30, 60]                          # on the ghost's second bone
    assert b > 150 and g == r == 0
    assert out[30, 20].max() == 0                  # between: nothing
    # a missing joint (NaN) drops its bones, not the frame
    perf2 = perf.copy()
    perf2[2] = np.nan
    out2 = draw_overlay(img, perf2, parents)
    assert out2[30, 40].max() == 0 and out2[10, 25].max() > 0


def _grey_video(path):
    """T2 grey 320x240 frames at 30 fps as an mp4 -> its path."""
    import cv2
    w = cv2.VideoWriter(str(path), cv2.VideoWriter_fourcc(*"mp4v"), 30, (320, 240))
    for _ in range(T2):
        w.write(np.full((240, 320, 3), 30, np.uint8))
    w.release()
    return path


def test_write_overlay_video(take, tmp_path):
    import cv2
    from sportsreg.core.overlay import write_overlay_video
    arm, motion, result, *_ = take
    video = _grey_video(tmp_path / "in.mp4")
    out = tmp_path / "overlay.mp4"
    sk = motion.skeleton
    n = write_overlay_video(result, video, out, sk.parents, list(sk.names))
    assert n == T2
    cap = cv2.VideoCapture(str(out))
    ok, frame = cap.read()
    cap.release()
    assert ok and (np.abs(frame.astype(int) - 30).max(axis=2) > 60).sum() > 100


def test_overlay_video_never_overwrites_its_source_nor_a_file_half_way(take, tmp_path):
    """Written over the clip it draws on, it is refused; a failure while
    drawing leaves the file that was there as it was, and no temporary file."""
    from sportsreg.core.overlay import write_overlay_video
    arm, motion, result, *_ = take
    video = _grey_video(tmp_path / "in.mp4")
    sk = motion.skeleton
    size = video.stat().st_size
    with pytest.raises(InputError, match="over the video it is drawn on"):
        write_overlay_video(result, video, video, sk.parents, list(sk.names))
    assert video.stat().st_size == size
    out = tmp_path / "overlay.mp4"
    out.write_bytes(b"the user's earlier overlay")
    broken = {**result, "camera": {"model": "scaled_orthographic"}}   # no scale: fails
    with pytest.raises(Exception):
        write_overlay_video(broken, video, out, sk.parents, list(sk.names))
    assert out.read_bytes() == b"the user's earlier overlay"
    assert sorted(p.name for p in tmp_path.iterdir()) == ["in.mp4", "overlay.mp4"]

def test_overlay_video_of_a_video_larger_than_it_was_registered_at(take, tmp_path):
    """Registered shrunk (result.json's camera at the working size), drawn on the
    video's own frames: the skeleton lands where the camera, scaled up, puts it."""
    import cv2
    from sportsreg.core.camera import Camera
    from sportsreg.core.overlay import write_overlay_video
    from sportsreg.core.report import result_arrays
    arm, motion, result, *_ = take
    cam = Camera.from_dict(result["camera"])
    w, h = cam.size
    video = tmp_path / "big.avi"
    out = cv2.VideoWriter(str(video), cv2.VideoWriter_fourcc(*"MJPG"), 30, (2 * w, 2 * h))
    for _ in range(T2):
        out.write(np.full((2 * h, 2 * w, 3), 30, np.uint8))
    out.release()
    sk = motion.skeleton
    write_overlay_video(result, video, tmp_path / "overlay.mp4", sk.parents, list(sk.names))
    cap = cv2.VideoCapture(str(tmp_path / "overlay.mp4"))
    ok, frame = cap.read()
    cap.release()
    drawn = np.abs(frame.astype(int) - 30).max(axis=2) > 60
    drawn[:30] = False                                    # the label
    assert ok and frame.shape[:2] == (2 * h, 2 * w)
    positions = result_arrays(result, list(sk.names))["positions"][0]
    near = cv2.dilate(drawn.astype(np.uint8), np.ones((5, 5), np.uint8)) > 0

    def hit(camera):                                      # joints with ink within 2 px
        xy = np.round(camera.project(positions)).astype(int)
        inside = (xy[:, 0] >= 0) & (xy[:, 0] < 2 * w) & (xy[:, 1] >= 30) & (xy[:, 1] < 2 * h)
        return np.mean(near[xy[inside, 1], xy[inside, 0]]) if inside.any() else 0.0
    assert hit(cam.scaled(2.0)) == 1.0 and hit(cam) < 0.5


def test_overlay_video_refuses_a_clip_the_result_is_not_from(take, tmp_path):
    """Frames of another shape, or fewer frames than the result has: named, and
    nothing written."""
    import cv2
    from sportsreg.core.overlay import write_overlay_video
    arm, motion, result, *_ = take
    sk = motion.skeleton
    square = tmp_path / "square.avi"
    out = cv2.VideoWriter(str(square), cv2.VideoWriter_fourcc(*"MJPG"), 30, (240, 240))
    for _ in range(T2):
        out.write(np.full((240, 240, 3), 30, np.uint8))
    out.release()
    with pytest.raises(InputError, match=r"square\.avi: the result was registered on "
                                         r"320x240 frames, this video's are 240x240"):
        write_overlay_video(result, square, tmp_path / "a.mp4", sk.parents, list(sk.names))
    short = tmp_path / "short.avi"
    out = cv2.VideoWriter(str(short), cv2.VideoWriter_fourcc(*"MJPG"), 30, (320, 240))
    for _ in range(T2 - 3):
        out.write(np.full((240, 320, 3), 30, np.uint8))
    out.release()
    with pytest.raises(InputError, match=rf"frames up to {T2 - 1}, this video only {T2 - 3}"):
        write_overlay_video(result, short, tmp_path / "b.mp4", sk.parents, list(sk.names))
    assert sorted(p.name for p in tmp_path.iterdir()) == ["short.avi", "square.avi"]


# --- body model ---------------------------------------------------------------

def test_read_motion_matches_pose_bones_under_an_object_transform(take):
    from sportsreg.sportsreg_addon import blender_io, body_model
    arm, motion, *_ = take
    arm.location = (1.0, -2.0, 0.3)
    arm.rotation_euler = (0.0, 0.0, 0.8)
    bpy.context.view_layer.update()
    got = body_model.read_motion(arm, frames=range(1, 31))
    assert got.skeleton.names == motion.skeleton.names
    assert got.fps == pytest.approx(motion.fps)
    heads = blender_io.joint_positions(arm, got.skeleton.names, range(1, 31))
    assert np.abs(got.positions() - heads).max() < 1e-5
    # the motion moves and the transform matters
    assert np.abs(got.positions() - motion.positions()[:30]).max() > 0.5


def test_capsule_body_and_part_vertices(take):
    from sportsreg.sportsreg_addon import body_model
    arm, motion, *_ = take
    with pytest.raises(InputError, match="no mesh is skinned"):
        body_model.part_vertices(arm, Body.from_skeleton(body_model.read_skeleton(arm)))
    ob = body_model.make_capsule_body(arm)
    assert ob.parent == arm and ob.modifiers[0].object == arm
    assert len(ob.data.polygons) > 100 and ob.data.validate() is False
    assert body_model.skinned_meshes(arm) == [ob]
    md = ob.modifiers[0]
    md.show_viewport = md.show_render = False     # switched off: not the body
    assert body_model.skinned_meshes(arm) == []
    md.show_render = True
    assert body_model.skinned_meshes(arm) == [ob]
    collections = list(ob.users_collection)        # out of the scene, kept by a fake user
    ob.use_fake_user = True
    for c in collections:
        c.objects.unlink(ob)
    assert body_model.skinned_meshes(arm) == []
    for c in collections:
        c.objects.link(ob)
    ob.use_fake_user = False
    assert body_model.skinned_meshes(arm) == [ob]
    body = Body.from_skeleton(body_model.read_skeleton(arm))
    parts = body_model.part_vertices(arm, body)
    assert set(parts) == set(body.names)
    assert all(len(v) > 0 for v in parts.values())
    # the head's vertices sit around the head joint, in its (rest) frame
    head = parts["head"]
    assert np.linalg.norm(head.mean(0)) < 0.3
    # a mesh without vertex groups is refused with a clear message
    me = bpy.data.meshes.new("plain")
    me.from_pydata([(0, 0, 0), (1, 0, 0), (0, 1, 0)], [], [(0, 1, 2)])
    plain = bpy.data.objects.new("plain", me)
    bpy.context.scene.collection.objects.link(plain)
    plain.modifiers.new("Armature", "ARMATURE").object = arm
    with pytest.raises(InputError, match="no vertex groups"):
        body_model.part_vertices(arm, body, meshes=[plain])


def test_body_model_bad_input(clean_scene):
    from sportsreg.sportsreg_addon import body_model
    data = bpy.data.armatures.new("rig")
    ob = bpy.data.objects.new("rig", data)
    clean_scene.collection.objects.link(ob)
    with pytest.raises(InputError, match="no bones"):
        body_model.read_motion(ob)
    bpy.context.view_layer.objects.active = ob
    bpy.ops.object.mode_set(mode="EDIT")
    data.edit_bones.new("root").tail = (0, 0, 1)
    bpy.ops.object.mode_set(mode="OBJECT")
    with pytest.raises(InputError, match="has no action"):
        body_model.read_motion(ob)
    # an action without keys is refused, not read as a motion of one frame
    ob.animation_data_create().action = bpy.data.actions.new("empty")
    with pytest.raises(InputError, match="'empty' has no keyframes"):
        body_model.read_motion(ob)
    cam = bpy.data.objects.new("cam", bpy.data.cameras.new("cam"))
    with pytest.raises(InputError, match="not an armature"):
        body_model.read_motion(cam)


# --- headless -----------------------------------------------------------------

def test_headless_saves_a_blend_that_reopens_with_the_results(take, tmp_path):
    from sportsreg.sportsreg_addon import headless
    arm, motion, result, pos, *_ = take
    path = tmp_path / "result.json"
    path.write_text(json.dumps(result))
    blend = tmp_path / "out.blend"
    saved = headless.apply_and_save(bpy.context, str(path), arm, blend=str(blend))
    assert saved == str(blend) and blend.is_file()
    from sportsreg.sportsreg_addon import blender_io
    blender_io.reset_scene()
    assert "SportsReg Results" not in bpy.data.collections
    bpy.ops.wm.open_mainfile(filepath=str(blend))
    col = bpy.data.collections["SportsReg Results"]
    perf = next(ob for ob in col.objects if ob.name.endswith("performer"))
    heads = blender_io.joint_positions(perf, motion.skeleton.names, [1, 10, 20])
    assert np.abs(heads - pos[[0, 9, 19]]).max() < TOL


def _black_clip(path):
    """A 5-frame 64x48 black mp4 at 30 fps -> its path."""
    from sportsreg.core.video import write_video
    write_video(path, [np.zeros((48, 64, 3), np.uint8)] * 5, 30.0)
    return path


def test_headless_command_checks_inputs(take, tmp_path, capsys):
    from sportsreg.sportsreg_addon import headless
    arm, *_ = take
    scene = bpy.context.scene
    video = _black_clip(tmp_path / "clip.mp4")
    persp = bpy.data.objects.new("persp", bpy.data.cameras.new("persp"))
    still = bpy.data.objects.new("still", arm.data)
    scene.render.fps = 120
    rc = headless.cli_command(["--armature", "still", "--clip", str(video),
                               "--camera", "persp", "register", "x.bvh", "y.mp4"])
    err = capsys.readouterr().err
    assert rc == 1
    assert "'still' has no action" in err
    assert "differs from the clip's 30 fps" in err
    assert "not orthographic" in err
    rc = headless.cli_command(["--clip", str(tmp_path / "missing.mp4"), "register"])
    assert rc == 1 and "no such video file" in capsys.readouterr().err
    # a camera object sees the clip as stored: refused with --rotate, before any work
    ortho = bpy.data.objects.new("ortho", bpy.data.cameras.new("ortho"))
    ortho.data.type = "ORTHO"
    scene.render.fps = 30
    rc = headless.cli_command(["--clip", str(video), "--camera", "ortho", "register",
                               "--reference", "x.bvh", "--video", str(video), "--rotate", "180",
                               "--out", str(tmp_path / "o")])
    assert rc == 1 and "--camera with --rotate 180: the camera object sees the clip as it " \
        "is stored" in capsys.readouterr().err
    assert not (tmp_path / "o").exists()
    # --blend names a new file, as on the command line: an existing one was replaced
    other = tmp_path / "precious.blend"
    other.write_bytes(b"the user's")
    rc = headless.cli_command(["--clip", str(video), "--blend", str(other), "register",
                               "--reference", "x.bvh", "--video", str(video),
                               "--out", str(tmp_path / "o")])
    assert rc == 1 and f"{other}: --blend never replaces a .blend" in capsys.readouterr().err
    assert other.read_bytes() == b"the user's" and not (tmp_path / "o").exists()
    # a folder that is not there was found only by the save, after the whole run
    rc = headless.cli_command(["--clip", str(video), "--blend", str(tmp_path / "no" / "x.blend"),
                               "register", "--reference", "x.bvh", "--video", str(video),
                               "--out", str(tmp_path / "o")])
    assert rc == 1 and "x.blend: --blend: its folder does not exist" in capsys.readouterr().err
    del persp, still


def test_headless_blend_paths_are_read_as_blender_reads_them(take, tmp_path, capsys):
    """'//' is the open .blend's folder (it was saved at the filesystem root), and
    the open file itself, by any path to it, is saved in place."""
    from sportsreg.sportsreg_addon import headless
    opened = tmp_path / "open.blend"
    bpy.ops.wm.save_as_mainfile(filepath=str(opened))
    link = tmp_path / "link.blend"
    link.symlink_to(opened)
    assert headless._blend_problems("//new.blend") == []
    assert headless._blend_path("//new.blend") == str(tmp_path / "new.blend")
    assert headless._blend_problems(str(link)) == []          # the open file: in place
    (tmp_path / "other.blend").write_bytes(b"x")
    assert headless._blend_problems("//other.blend") == [
        f"{tmp_path / 'other.blend'}: --blend never replaces a .blend: name a new file, or "
        "leave --blend out to save the open .blend in place"]
    assert "this is a folder" in headless._blend_problems("//")[0]


def test_a_result_registered_turned_gets_a_camera_without_the_unturned_clip(take, tmp_path,
                                                                         capsys):
    """--blend (or the headless command) with --rotate: Blender shows the clip as stored,
    so the result's camera goes without it, and says why."""
    from sportsreg.sportsreg_addon import headless
    arm, motion, result, *_ = take
    video = _black_clip(tmp_path / "clip.mp4")
    clip = bpy.data.movieclips.load(str(video))
    for turn, blend in ((0, tmp_path / "upright.blend"), (90, tmp_path / "turned.blend")):
        data = json.loads(json.dumps(result))
        data["video"].update(source=str(video), rotate=turn)
        path = tmp_path / f"result{turn}.json"
        path.write_text(json.dumps(data))
        headless.apply_and_save(bpy.context, str(path), arm, clip=clip, blend=str(blend))
        err = capsys.readouterr().err
        cam = bpy.data.objects["SportsReg Camera" if turn == 0 else "SportsReg Camera.001"]
        if turn:
            assert len(cam.data.background_images) == 0
            assert "the clip was turned 90° for the registration" in err
        else:
            assert cam.data.background_images[0].clip == clip and "turned" not in err


def test_results_are_keyed_where_the_clip_shows_each_video_frame(take, tmp_path):
    # Blender shows file frame t of a clip at scene frame Start + t - Frame Offset
    from sportsreg.sportsreg_addon import results
    arm, motion, result, *_ = take
    clip = bpy.data.movieclips.load(str(_black_clip(tmp_path / "clip.mp4")))
    clip.frame_start, clip.frame_offset = 10, 3
    info = results.apply_result(bpy.context, result, arm, clip=clip)
    assert info["collection"][results.FRAME_START_PROP] == 7
    clip.frame_offset = 0
    info = results.apply_result(bpy.context, result, arm, clip=clip)
    assert info["collection"][results.FRAME_START_PROP] == 10


def test_a_result_without_a_clip_is_keyed_where_its_loaded_video_shows_it(take, tmp_path):
    """Load Result with no clip given loads the result's video behind the camera: the
    keys went to the scene's start while a new clip shows frame 0 at scene frame 1, and
    a clip of that file already in the .blend shows it at its own Start less Offset."""
    from sportsreg.sportsreg_addon import results
    arm, motion, result, *_ = take
    scene = bpy.context.scene
    scene.frame_start, scene.frame_end = 101, 400
    video = _black_clip(tmp_path / "clip.mp4")
    data = json.loads(json.dumps(result))
    data["video"]["source"] = str(video)
    info = results.apply_result(bpy.context, data, arm)
    clip = info["camera"].data.background_images[0].clip
    assert clip.filepath == str(video)
    start = info["collection"][results.FRAME_START_PROP]
    assert start == clip.frame_start - clip.frame_offset == 101   # a new clip: the scene's
    # the user's own clip of the file, shifted: the keys follow it
    clip.frame_start, clip.frame_offset = 30, 4
    info = results.apply_result(bpy.context, data, arm)
    assert info["camera"].data.background_images[0].clip == clip
    assert info["collection"][results.FRAME_START_PROP] == 26 and clip.frame_start == 30


def test_read_motion_follows_the_armature_objects_own_animation(take):
    """Keys on the armature object (or its parent) move the whole skeleton: they were
    read once, at the current frame, and silently dropped."""
    import warnings
    from sportsreg.core.errors import InputError
    from sportsreg.sportsreg_addon import body_model
    arm, *_ = take
    frames = [1, 40, 80]
    still = body_model.read_motion(arm, frames=frames)
    parent = bpy.data.objects.new("dolly", None)
    bpy.context.scene.collection.objects.link(parent)
    arm.parent = parent
    for f, x, turn in ((1, 0.0, 0.0), (80, 3.0, np.pi / 2)):
        parent.location.x, parent.rotation_euler.z = x, turn
        parent.keyframe_insert("location", frame=f)
        parent.keyframe_insert("rotation_euler", frame=f)
    bpy.context.scene.frame_set(1)
    with warnings.catch_warnings():
        warnings.simplefilter("error")        # Blender's heads are reproduced
        moved = body_model.read_motion(arm, frames=frames)
    heads = []
    for f in frames:
        bpy.context.scene.frame_set(f)
        heads.append([arm.matrix_world @ pb.head for pb in arm.pose.bones])
    names = [pb.name for pb in arm.pose.bones]
    order = [names.index(n) for n in moved.skeleton.names]
    np.testing.assert_allclose(moved.positions(), np.array(heads)[:, order], atol=1e-4)
    assert moved.root[-1, 0] - still.root[-1, 0] > 2.0        # carried off by the dolly
    # its posture, relative to the body, is the same
    np.testing.assert_allclose(moved.rotations[:, 1:], still.rotations[:, 1:], atol=1e-6)
    parent.scale = (1.0, 1.0, 1.0)
    parent.keyframe_insert("scale", frame=1)
    parent.scale = (1.5, 1.5, 1.5)
    parent.keyframe_insert("scale", frame=80)
    with pytest.raises(InputError, match="changes size over its frames"):
        body_model.read_motion(arm, frames=frames)
    # one size over the frames read, another at the scene's frame, where the
    # skeleton is read: refused too
    parent.animation_data_clear()
    for f, size in ((0, 1.0), (1, 1.5), (80, 1.5)):
        parent.scale = (size,) * 3
        parent.keyframe_insert("scale", frame=f)
    bpy.context.scene.frame_set(0)
    with pytest.raises(InputError, match=r"scaled 1 at frame 0 and 1\.5 at frame 1"):
        body_model.read_motion(arm, frames=frames)


def test_read_motion_warns_when_bones_are_not_rigid(take):
    from sportsreg.core.errors import SportsRegWarning
    from sportsreg.sportsreg_addon import body_model
    arm, *_ = take
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        body_model.read_motion(arm, frames=[1, 2])  # a BVH rig is rigid: no warning
    arm.pose.bones["LeftForeArm"].location = (0.0, 0.05, 0.0)  # not keyed on this bone
    with pytest.warns(SportsRegWarning, match="LeftForeArm"):
        body_model.read_motion(arm, frames=[1, 2])


def test_copies_ignore_the_references_constraints(take):
    from sportsreg.sportsreg_addon import blender_io, results
    arm, motion, result, pos, *_ = take
    con = arm.pose.bones["RightForeArm"].constraints.new("COPY_ROTATION")
    con.target = arm
    con.subtarget = "Hips"
    info = results.apply_result(bpy.context, result, arm)
    assert len(arm.pose.bones["RightForeArm"].constraints) == 1  # the user's stays
    assert not info["performer"].pose.bones["RightForeArm"].constraints
    heads = blender_io.joint_positions(info["performer"], motion.skeleton.names, [1, 5])
    assert np.abs(heads - pos[[0, 4]]).max() < TOL


def test_headless_passes_the_armature_as_a_bvh(take, monkeypatch, tmp_path, capsys):
    from sportsreg import cli
    from sportsreg.sportsreg_addon import headless
    arm, motion, *_ = take
    seen = {}

    def fake_main(argv):
        seen["argv"] = list(argv)
        seen["motion"] = read_bvh(argv[argv.index("--reference") + 1])  # while it exists
        return 0

    monkeypatch.setattr(cli, "main", fake_main)
    argv = ["register", "--reference", "@armature", "--masks", str(tmp_path), "--fps", "30",
            "--out", str(tmp_path / "out")]
    assert headless.cli_command(argv + ["--armature", arm.name]) == 0
    assert seen["argv"][:2] == ["register", "--reference"] and "@armature" not in seen["argv"]
    got = seen["motion"]
    assert got.n_frames == motion.n_frames and got.skeleton.names == motion.skeleton.names
    assert np.abs(got.positions() - motion.positions()).max() < 1e-4
    assert headless.cli_command(argv) == 1  # no armature named
    # a take keyed one file frame per scene frame: its own rate given
    named = argv + ["--armature", arm.name]
    assert got.fps == pytest.approx(bpy.context.scene.render.fps)
    assert headless.cli_command(named + ["--armature-fps", "120"]) == 0
    assert seen["motion"].fps == pytest.approx(120.0)
    assert "--armature-fps" not in seen["argv"]
    assert headless.cli_command(named + ["--armature-fps", "0"]) == 1
    assert "--armature-fps must be > 0" in capsys.readouterr().err
    assert headless.cli_command(named + ["--armature-fps=60"]) == 0
    assert seen["motion"].fps == pytest.approx(60.0)
    # argparse's refusal is a return code, not an exit out of Blender's command
    assert headless.cli_command(named + ["--armature-fps", "abc"]) == 2
    assert "--armature-fps: invalid float value: 'abc'" in capsys.readouterr().err
    plain = [a if a != "@armature" else "expert.bvh" for a in named]
    assert headless.cli_command(plain + ["--armature-fps", "120"]) == 1
    assert "--armature-fps is the frame rate of @armature's motion" in capsys.readouterr().err


def test_headless_fits_the_body_to_the_armatures_mesh(take, monkeypatch, tmp_path, capsys):
    """@armature with a mesh skinned to it and the panel's Body Shape "Armature's Mesh":
    the command line is given the capsules fitted to that mesh (--body)."""
    from sportsreg import cli
    from sportsreg.core.body import read_shape
    from sportsreg.sportsreg_addon import body_model, headless, render
    arm, motion, *_ = take
    seen = {}

    def fake_main(argv):
        seen["argv"] = list(argv)
        if "--body" in argv:   # read while the temporary file exists
            seen["body"] = read_shape(argv[argv.index("--body") + 1],
                                      Body.from_skeleton(motion.skeleton))
        return 0

    import sportsreg
    monkeypatch.setattr(cli, "main", fake_main)
    argv = ["register", "--reference", "@armature", "--masks", str(tmp_path), "--fps", "30",
            "--out", str(tmp_path / "out"), "--armature", arm.name]
    sportsreg.register()
    try:
        settings = bpy.context.scene.sportsreg
        settings.body_shape = "MESH"
        assert headless.cli_command(argv) == 0
        assert "--body" not in seen["argv"]            # no mesh: the standard capsules, said
        assert "no mesh is skinned to" in capsys.readouterr().err
        render.make_body(arm)
        assert headless.cli_command(argv) == 0
        want, _ = body_model.mesh_body(arm, Body.from_skeleton(body_model.read_skeleton(arm)))
        np.testing.assert_allclose(seen["body"].cap_radius, want.cap_radius)
        assert seen["body"].shape == want.shape == f"mesh {arm.name}_body"
        assert not np.allclose(want.cap_radius, Body.from_skeleton(motion.skeleton).cap_radius)
        from sportsreg.core.body import write_shape     # the user's own body file is kept
        mine = tmp_path / "mine.json"
        write_shape(mine, Body.from_skeleton(motion.skeleton))
        for given in (["--body", str(mine)], [f"--body={mine}"], ["--bod", str(mine)]):
            seen.clear()
            assert headless.cli_command(argv + given) == 0
            got = seen["argv"]
            assert [a for a in got if headless._gives_body([a])] == given[:1]
        from dataclasses import replace       # the panel's Body File, passed on
        stout = Body.from_skeleton(motion.skeleton)
        stout = replace(stout, cap_radius=stout.cap_radius * 1.2, shape="given")
        write_shape(mine, stout)
        settings.body_shape, settings.body_file = "FILE", str(mine)
        assert headless.cli_command(argv) == 0
        np.testing.assert_allclose(seen["body"].cap_radius, stout.cap_radius, rtol=1e-5)
        settings.body_file = ""
        assert headless.cli_command(argv) == 1
        assert "Body Shape is Body File, but no body file is given" in capsys.readouterr().err
        settings.body_shape = "CAPSULES"   # the panel's setting (the default) is followed
        assert headless.cli_command(argv) == 0
        assert "--body" not in seen["argv"]
    finally:
        sportsreg.unregister()
    assert headless.cli_command(argv) == 0   # no panel settings: the standard capsules
    assert "--body" not in seen["argv"]


def silhouettes(motion, folder, picked, *, size=(160, 120)):
    """Write capsule silhouettes of `motion` at frames `picked` -> the core Camera."""
    import cv2
    from sportsreg.core import silhouette as sil
    from sportsreg.core.camera import Camera
    body = Body.from_skeleton(motion.skeleton)
    cam = Camera(0.0, 0.0, 50.0, (80.0, 110.0), size).looking_at(motion.root[0])
    g, x = motion.frames(picked).forward_kinematics()
    ends, radius = sil.project_capsules(body, g, x, cam)
    folder.mkdir(exist_ok=True)
    for f in folder.iterdir():
        f.unlink()
    for k, e in enumerate(ends):
        cv2.imwrite(str(folder / f"{k:03d}.png"),
                    sil.render_mask(e, radius, cam.size).astype(np.uint8) * 255)
    return cam


def _performer(collection):
    return next(ob for ob in bpy.data.collections[collection].objects
                if ob.name.endswith("performer"))


def test_headless_registers_into_the_open_blend(take, tmp_path):
    """blender -b golf.blend -c sportsreg register --reference @armature ... (the real CLI)."""
    from sportsreg.sportsreg_addon import blender_io, headless, results
    from sportsreg.core import report
    arm, motion, *_ = take
    picked = np.arange(0, 72, 12)
    cam = silhouettes(motion, tmp_path / "masks", picked)
    results._camera_object(cam.to_dict(), None, bpy.context.scene.collection, "Cam")
    bpy.context.scene.render.fps = 10
    blend = tmp_path / "golf.blend"
    bpy.ops.wm.save_as_mainfile(filepath=str(blend))
    rc = headless.cli_command([
        "register", "--reference", "@armature", "--masks", str(tmp_path / "masks"),
        "--fps", "10", "--out", str(tmp_path / "out"), "--preset", "fast", "--open-end",
        "--workers", "1", "--quiet", "--armature", arm.name, "--camera", "Cam"])
    assert rc == 0
    data = report.load_result(tmp_path / "out" / "result.json")
    # the file's camera object reached the command line (not estimated)
    assert data["camera"]["azimuth_deg"] == pytest.approx(cam.azimuth, abs=1e-3)
    assert data["camera"]["elevation_deg"] == pytest.approx(cam.elevation, abs=1e-3)
    assert data["camera"]["scale_px_per_m"] == pytest.approx(cam.scale, rel=0.05)
    blender_io.reset_scene()
    bpy.ops.wm.open_mainfile(filepath=str(blend))  # saved in place
    perf = _performer("SportsReg Results")
    names = data["joints"]
    heads = blender_io.joint_positions(perf, names, [1, 5])
    pos = np.array([[data["frames"][k]["positions"][n] for n in names] for k in (0, 4)])
    assert np.abs(heads - pos).max() < TOL


def test_headless_import_into_an_open_blend_adds_only_the_result_collection(take, tmp_path,
                                                                             mocap_dir):
    """blender -b mine.blend -c sportsreg register --reference REF.bvh ... (no --armature)."""
    from sportsreg.sportsreg_addon import blender_io, headless, results
    arm, motion, *_ = take
    cam = silhouettes(motion, tmp_path / "masks", np.arange(0, 72, 12))
    results._camera_object(cam.to_dict(), None, bpy.context.scene.collection, "Cam")
    scene = bpy.context.scene
    scene.render.fps, scene.frame_start, scene.frame_end = 25, 3, 77
    scene.view_layers.new("Second")
    layer, mine = bpy.context.view_layer, {"Cam", arm.name}
    layer.update()   # the camera made above joins the layer's objects
    for ob in layer.objects:   # the user's selection, which the importer would take
        ob.select_set(ob.name in mine)
    layer.objects.active = bpy.data.objects["Cam"]
    blend = tmp_path / "mine.blend"
    bpy.ops.wm.save_as_mainfile(filepath=str(blend))
    before = {ob.name for ob in bpy.data.objects}
    rc = headless.cli_command([
        "register", "--reference", str(mocap_dir / TAKE), "--reference-scale", str(SCALE),
        "--masks", str(tmp_path / "masks"), "--fps", "10", "--out", str(tmp_path / "out"),
        "--preset", "fast", "--open-end", "--workers", "1", "--quiet", "--camera", "Cam"])
    assert rc == 0
    blender_io.reset_scene()
    bpy.ops.wm.open_mainfile(filepath=str(blend))
    scene = bpy.context.scene
    assert (scene.render.fps, scene.frame_start, scene.frame_end) == (25, 3, 77)
    col = bpy.data.collections["SportsReg Results"]
    outside = {ob.name for ob in bpy.data.objects if col not in ob.users_collection}
    assert outside == before                       # the imported armature is in the result
    imported = [ob for ob in col.objects if ob.type == "ARMATURE" and ob.animation_data
                and ob.animation_data.action and not ob.name.endswith(("performer", "ghost"))]
    # hidden in every view layer: the ghost shows the expert retimed to the video
    assert len(imported) == 1 and imported[0].hide_render
    assert all(imported[0].hide_get(view_layer=v) for v in scene.view_layers)
    assert len(scene.view_layers) == 2
    layer = bpy.context.view_layer
    assert {ob.name for ob in layer.objects if ob.select_get()} == mine
    assert layer.objects.active.name == "Cam"


def test_save_result_blend_imports_the_reference_at_the_registered_scale(take, tmp_path,
                                                                          mocap_dir):
    from sportsreg.sportsreg_addon import blender_io, headless
    arm, motion, result, pos, *_ = take
    result = json.loads(json.dumps(result))
    w0, h0 = result["camera"]["size"]
    result["video"]["source_size"] = [2 * w0, 2 * h0]   # worked on at half its size
    path = tmp_path / "result.json"
    path.write_text(json.dumps(result))
    assert headless.reference_scale(mocap_dir / TAKE, result) == pytest.approx(SCALE, rel=1e-4)
    blend = tmp_path / "new.blend"
    # python -m sportsreg register ... --blend: a wrong scale only warns
    headless.save_result_blend(str(path), str(blend), reference_bvh=mocap_dir / TAKE,
                               scale=1.0)
    blender_io.reset_scene()
    bpy.ops.wm.open_mainfile(filepath=str(blend))
    heads = blender_io.joint_positions(_performer("SportsReg Results"),
                                       motion.skeleton.names, [1, 20])
    assert np.abs(heads - pos[[0, 19]]).max() < TOL
    # the new file looks through the result's camera at the video's size, so the
    # performer is drawn where core's camera puts it on the video
    from bpy_extras.object_utils import world_to_camera_view
    from mathutils import Vector
    from sportsreg.core.camera import Camera
    scene = bpy.context.scene
    assert scene.camera is not None and scene.camera.name == "SportsReg Camera"
    cam = Camera.from_dict(result["camera"])
    w, h = cam.size
    # the video's own size, of the camera's aspect
    assert (scene.render.resolution_x, scene.render.resolution_y) == (2 * w, 2 * h)
    assert scene.render.resolution_percentage == 100
    px = cam.project(heads.reshape(-1, 3))
    seen = np.array([world_to_camera_view(scene, scene.camera, Vector(p))[:2]
                     for p in heads.reshape(-1, 3)])
    np.testing.assert_allclose(seen[:, 0] * w, px[:, 0] + 0.5, atol=0.05)
    np.testing.assert_allclose((1 - seen[:, 1]) * h, px[:, 1] + 0.5, atol=0.05)
    # the imported reference, on the BVH's own clock, is kept in the result but hidden:
    # the ghost shows it retimed
    col = bpy.data.collections["SportsReg Results"]
    imported = [ob for ob in col.objects if ob.type == "ARMATURE"
                and not ob.name.endswith(("performer", "ghost"))]
    assert len(imported) == 1 and imported[0].hide_get() and imported[0].hide_render
    assert not any(ob.type == "ARMATURE" for ob in scene.collection.objects)


def test_register_blend_inside_a_new_out_is_saved(tmp_path, monkeypatch, capsys):
    """--out and --blend both in a folder not made yet: the check had made --out, then
    left --blend's folder to the save; both are made when the results are written."""
    import cv2
    from sportsreg import cli
    from sportsreg.core import silhouette as sil
    from sportsreg.core.camera import Camera
    from sportsreg.core.motion import resample
    from sportsreg.sportsreg_addon import headless
    sample = __file__.rsplit("/tests/", 1)[0] + "/data/sample/golf_cmu64_01.bvh"
    ref = read_bvh(sample, scale=0.05644)
    perf = resample(ref, 30.0).frames(slice(40, 46))
    body = Body.from_skeleton(ref.skeleton)
    g, x = perf.forward_kinematics()
    cam = Camera(azimuth=0, elevation=5, scale=90.0, size=(160, 120)).looking_at(x[0, 0])
    (tmp_path / "masks").mkdir()
    ends, radius = sil.project_capsules(body, g, x, cam)
    for t, e in enumerate(ends):
        cv2.imwrite(str(tmp_path / "masks" / f"{t:05d}.png"),
                    sil.render_mask(e, radius, cam.size).astype(np.uint8) * 255)
    (tmp_path / "cam.json").write_text(json.dumps({"camera": cam.to_dict()}))
    saved = []
    monkeypatch.setattr(headless, "save_result_blend",
                        lambda result, blend, **k: saved.append(os.path.isdir(
                            os.path.dirname(blend))))
    new = tmp_path / "new"
    assert cli.main(["register", "--reference", sample, "--reference-scale", "0.05644",
                     "--masks", str(tmp_path / "masks"), "--fps", "30", "--camera-json",
                     str(tmp_path / "cam.json"), "--preset", "fast", "--samples", "10",
                     "--iterations", "2", "--workers", "1", "--quiet", "--out", str(new),
                     "--blend", str(new / "blend" / "r.blend")]) == 0
    assert saved == [True] and (new / "result.json").is_file()
    # the closing line names the .blend too (it named only the three result files)
    assert f"errors.png, {new / 'blend' / 'r.blend'}" in capsys.readouterr().out
