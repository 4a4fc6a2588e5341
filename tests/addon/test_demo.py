"""``sportsreg demo --quick``: the bundled sample end to end, and what it leaves behind."""

import json
import os

import cv2
import numpy as np

from sportsreg.cli import main
from sportsreg.core.errors import SportsRegError
from sportsreg.sportsreg_addon import demo


def test_picture_frame_is_mid_swing():
    # the downswing: between the first two inner boundaries
    assert demo.picture_frame([0, 72, 95, 111, 123], 124) == 83
    # no inner boundaries: the middle of the clip
    assert demo.picture_frame([0, 15], 16) == 7
    assert demo.picture_frame([0, 8, 15], 16) == 7


def test_demo_quick(tmp_path, capsys):
    import bpy
    out = tmp_path / "demo"
    assert main(["demo", "--quick", "--out", str(out)]) == 0
    said = capsys.readouterr().out
    assert "mean posture error" in said and "frames/s" in said

    for rel in ("performer/video.mp4", "performer/truth.json", "result/result.json",
                "result/errors.csv", "result/errors.png", "sportsreg_demo.blend",
                "result.png"):
        assert (out / rel).is_file(), rel
    assert not (out / "sportsreg_demo.blend1").exists()

    result = json.loads((out / "result" / "result.json").read_text())
    assert result["schema"] == "sportsreg.result/1"
    assert result["video"]["frames"] == len(result["frames"]) == demo.QUICK_FRAMES
    assert [f["t"] for f in result["frames"]] == list(range(demo.QUICK_FRAMES))
    assert result["video"]["size"] == [320, 240]
    assert np.isfinite(result["summary"]["mean_error_deg"])

    # the picture: 640x480, Workbench's, with both body colours in it
    img = cv2.imread(str(out / "result.png"), cv2.IMREAD_COLOR)
    assert img is not None and img.shape == (480, 640, 3)
    assert len(np.unique(img.reshape(-1, 3), axis=0)) > 100
    b, g, r = (img[..., k].astype(int) for k in range(3))
    assert np.count_nonzero((b > r + 40) & (b > g + 10)) > 500      # blue performer
    assert np.count_nonzero((g > r + 30) & (g > b - 10)) > 200      # green ghost (over it)

    # the .blend reopens with the results, keyed over the video's frames at its rate
    bpy.ops.wm.open_mainfile(filepath=str(out / "sportsreg_demo.blend"))
    scene = bpy.context.scene
    coll = bpy.data.collections["SportsReg Results"]
    arms = {ob.name: ob for ob in coll.objects if ob.type == "ARMATURE"}
    performer = next(ob for n, ob in arms.items() if n.endswith(" performer"))
    ghost = next(ob for n, ob in arms.items() if n.endswith(" expert ghost"))
    action = performer.animation_data.action
    curves = [fc for layer in action.layers for strip in layer.strips
              for bag in strip.channelbags for fc in bag.fcurves]
    rot = [fc for fc in curves if fc.data_path.endswith("rotation_quaternion")]
    assert rot and all(len(fc.keyframe_points) == demo.QUICK_FRAMES for fc in rot)
    assert ghost.animation_data.action is not None
    assert scene.render.fps / scene.render.fps_base == 30
    assert (scene.frame_start, scene.frame_end) == (1, demo.QUICK_FRAMES)
    bodies = [ob for ob in coll.objects if ob.type == "MESH" and ob.parent in (performer, ghost)]
    assert {ob.parent.name for ob in bodies} == {performer.name, ghost.name}
    cam = scene.camera
    assert cam is not None and cam.data.type == "ORTHO"
    assert any(bg.clip is not None for bg in cam.data.background_images)
    staging = bpy.context.view_layer.layer_collection.children[demo.PICTURE_COLLECTION]
    assert staging.hide_viewport  # its floor would hide the video behind the camera
    # the reference armature is in the file too, with the results, hidden: it plays on
    # the BVH's own clock, which the ghost shows retimed
    imported = [ob for n, ob in arms.items() if ob not in (performer, ghost)]
    assert len(imported) == 1 and imported[0].hide_get() and imported[0].hide_render

    # run again into the same folder: the earlier demo's output is replaced
    assert main(["demo", "--frames", "6", "--out", str(out)]) == 0
    result = json.loads((out / "result" / "result.json").read_text())
    assert len(result["frames"]) == 6
    assert sorted(p.name for p in out.iterdir()) == [demo.STAMP, "performer", "result",
                                                     "result.png", "sportsreg_demo.blend"]


def test_demo_refuses_a_folder_of_other_files(tmp_path, capsys):
    (tmp_path / "keep.txt").write_text("mine")
    assert main(["demo", "--quick", "--out", str(tmp_path)]) == 1
    assert "--force" in capsys.readouterr().err
    assert sorted(p.name for p in tmp_path.iterdir()) == ["keep.txt"]


def test_demo_names_alone_do_not_make_a_folder_the_demos(tmp_path, capsys):
    # a folder of the user's that happens to hold a performer/ of theirs
    (tmp_path / "performer").mkdir()
    (tmp_path / "performer" / "keep.txt").write_text("mine")
    (tmp_path / "result.png").write_bytes(b"my picture")
    assert main(["demo", "--quick", "--out", str(tmp_path)]) == 1
    assert "did not write (performer, result.png)" in capsys.readouterr().err
    assert (tmp_path / "performer" / "keep.txt").read_text() == "mine"
    assert (tmp_path / "result.png").read_bytes() == b"my picture"


def test_demo_bad_output_paths_are_named_before_any_work(tmp_path, capsys):
    (tmp_path / "afile").write_text("x")
    assert main(["demo", "--quick", "--out", str(tmp_path / "afile" / "sub")]) == 1
    err = capsys.readouterr().err
    assert "cannot make the output folder" in err and "Traceback" not in err
    (tmp_path / "pictures").mkdir()
    assert main(["demo", "--quick", "--out", str(tmp_path / "o"),
                 "--picture", str(tmp_path / "pictures")]) == 1
    assert "--picture must name a file; this is a folder" in capsys.readouterr().err
    assert not (tmp_path / "o").exists()          # refused before the demo wrote anything
    assert main(["demo", "--frames", "1000", "--out", str(tmp_path / "o")]) == 1
    assert "--frames 1000: the sample swing has 124 video frames" in capsys.readouterr().err
    assert not (tmp_path / "o").exists()


def _earlier_demo(out):
    """A folder as an earlier demo left it -> {relative path: bytes}."""
    files = {demo.STAMP: b"written by sportsreg demo\n", "performer/video.mp4": b"old video",
             "result/result.json": b"{}", demo.BLEND_NAME: b"BLENDER old",
             demo.PICTURE_NAME: b"old picture"}
    for rel, data in files.items():
        (out / rel).parent.mkdir(parents=True, exist_ok=True)
        (out / rel).write_bytes(data)
    return files


def _listing(out):
    return {str(p.relative_to(out)): p.read_bytes() for p in out.rglob("*") if p.is_file()}


def test_a_failed_demo_leaves_the_earlier_one_whole(tmp_path, monkeypatch, capsys):
    out = tmp_path / "demo"
    before = _earlier_demo(out)
    ran = []

    def cli(argv):       # synth writes its clip; register fails
        ran.append(argv[0])
        if argv[0] == "synth":
            clip = argv[argv.index("--out") + 1]
            os.makedirs(clip)
            with open(os.path.join(clip, "video.mp4"), "wb") as f:
                f.write(b"new video")
            return
        raise SportsRegError("sportsreg register failed (exit code 1)")

    monkeypatch.setattr(demo, "_cli", cli)
    assert main(["demo", "--quick", "--out", str(out)]) == 1
    assert ran == ["synth", "register"]
    assert "register failed" in capsys.readouterr().err
    assert _listing(out) == before

    # a run killed while its outputs were half written left the earlier ones aside:
    # they are put back before the next run sets them aside again
    (out / demo.ASIDE).mkdir()
    for name in ("performer", demo.BLEND_NAME):
        os.replace(out / name, out / demo.ASIDE / name)
    (out / "performer").mkdir()
    (out / "performer" / "video.mp4").write_bytes(b"half written")
    ran.clear()
    assert main(["demo", "--quick", "--out", str(out)]) == 1
    assert _listing(out) == before


def test_files_of_the_users_in_the_demos_subfolders_are_never_replaced(tmp_path, capsys):
    out = tmp_path / "demo"
    _earlier_demo(out)
    (out / "result" / "my_notes.txt").write_text("mine")
    for force in ([], ["--force"]):
        assert main(["demo", "--quick", "--out", str(out)] + force) == 1
        assert "result/ holds files the demo did not write (my_notes.txt)" in \
            capsys.readouterr().err
    assert (out / "result" / "my_notes.txt").read_text() == "mine"


def test_a_run_stopped_while_removing_the_earlier_outputs_brings_none_back(tmp_path,
                                                                          monkeypatch, capsys):
    # what a finished run had set aside, renamed before its removal was stopped, is
    # removed by the next run, not put back over the finished run's outputs
    out = tmp_path / "demo"
    before = _earlier_demo(out)
    (out / demo.DONE / "performer").mkdir(parents=True)
    (out / demo.DONE / demo.BLEND_NAME).write_bytes(b"BLENDER older still")

    def cli(argv):
        raise SportsRegError(f"sportsreg {argv[0]} failed (exit code 1)")

    monkeypatch.setattr(demo, "_cli", cli)
    assert main(["demo", "--quick", "--out", str(out)]) == 1
    assert _listing(out) == before and not (out / demo.DONE).exists()
