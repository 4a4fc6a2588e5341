"""``sportsreg synth``: bad options and inputs are named before any work, and
--force replaces only what synth wrote."""

import os
import shutil

import numpy as np
import pytest

from sportsreg.cli import _parser, main
from sportsreg.sportsreg_addon import synth
from sportsreg.sportsreg_addon.demo import SAMPLE_DIR

TAKE = SAMPLE_DIR / "golf_cmu64_01.bvh"  # 448 frames at 120 fps
TINY = ["--frames", "2", "--size", "16x16"]


@pytest.fixture
def no_work(monkeypatch):
    """Blender's import and the renders fail the test: a refusal must come before them."""
    from sportsreg.sportsreg_addon import blender_io, render

    def work(*a, **kw):
        raise AssertionError("synth started its work")
    for module, name in ((blender_io, "import_bvh"), (render, "render_masks"),
                         (render, "render_colour")):
        monkeypatch.setattr(module, name, work)


def _take_with_root(tmp_path, frame, x):
    """The sample take with the root at x (BVH units) on one frame -> its path."""
    text = TAKE.read_text().splitlines()
    k = text.index("MOTION") + 3 + frame
    values = text[k].split()
    values[0] = x
    text[k] = " ".join(values)
    path = tmp_path / "broken.bvh"
    path.write_text("\n".join(text) + "\n")
    return path


def _refused(argv, capsys):
    """Run synth; it must fail with a one-line message -> the message."""
    assert main(["synth"] + argv) == 1
    err = capsys.readouterr().err
    assert "Traceback" not in err
    return err


PERFORMER = ["--performer", str(TAKE)]
REFERENCE = ["--reference", str(TAKE), "--warp-seed", "1"]


@pytest.mark.parametrize("argv,message", [
    # F14: the camera's options, in their own names, not core/camera.py's
    (PERFORMER + ["--margin", "0.5"], "--margin must be a number >= 0 and < 0.5"),
    (PERFORMER + ["--margin", "0.7"], "--margin must be a number >= 0 and < 0.5"),
    (PERFORMER + ["--margin", "nan"], "--margin must be a number >= 0 and < 0.5"),
    (PERFORMER + ["--margin", "-2"], "got -2.0"),
    (PERFORMER + ["--azimuth", "nan"], "--azimuth must be a finite number of degrees"),
    (PERFORMER + ["--elevation", "inf"], "--elevation must be a finite number of degrees"),
    (PERFORMER + ["--elevation", "200"], "--elevation must be within -90 and 90 degrees"),
    (PERFORMER + ["--scale", "0"], "--scale must be a positive number"),
    # F15: beyond Blender's GPU buffers / MPEG-4, and odd sides the writer would cut
    (PERFORMER + ["--size", "70000x16"], "--size must be from 16 to 4096 pixels a side, "
                                         "got '70000x16'"),
    (PERFORMER + ["--size", "321x241"], "--size must have an even width and height"),
    (PERFORMER + ["--size", "320x241"], "got '320x241'"),
    # F16
    (["--reference", str(TAKE), "--warp-seed", "-1"], "--warp-seed must be a whole number "
                                                       ">= 0, got -1"),
    # F17: not quietly none, nor a turn of a billion degrees
    (REFERENCE + ["--deviation-deg", "-20"], "--deviation-deg must be from 0 to 180 degrees"),
    (REFERENCE + ["--deviation-deg", "nan"], "--deviation-deg must be from 0 to 180 degrees"),
    (REFERENCE + ["--deviation-deg", "1e9"], "turned less the other way round"),
    # F24: the option, not core's "coaching max_deg"
    (REFERENCE + ["--coach-joints", "LeftArm", "--coach-deg", "nan"],
     "--coach-deg must be from 0 to 180 degrees"),
    (REFERENCE + ["--coach-deg", "10"], "--coach-deg is the peak angle of the coaching "
                                        "deviation of --coach-joints"),
    # an empty list is not the default list
    (REFERENCE + ["--deviation-joints", ""], "--deviation-joints names no joint"),
    (REFERENCE + ["--deviation-joints", " , "], "--deviation-joints names no joint"),
    (REFERENCE + ["--deviation-joints", "Nope"], "--deviation-joints: the take has no "
                                                 "joint 'Nope'"),
    (REFERENCE + ["--deviation-joints", "LeftArm", "--deviation-deg", "0"],
     "--deviation-deg 0 makes none"),
    # F18: the reference-warping options are not quietly dropped with --performer
    (PERFORMER + ["--deviation-deg", "5"], "--deviation-deg: only for --reference"),
    (PERFORMER + ["--deviation-joints", "LeftArm"], "--deviation-joints: only for --reference"),
    (PERFORMER + ["--coach-deg", "10"], "--coach-deg: only for --reference"),
    (PERFORMER + ["--coach-joints", "LeftArm"], "--coach-joints: only for --reference"),
    (PERFORMER + ["--warp-seed", "3", "--coach-deg", "10"],
     "--warp-seed, --coach-deg: only for --reference"),
    # F19: frames of the take, whole, increasing
    (PERFORMER + ["--boundaries", "99999,-5"], f"{TAKE}: --boundaries: frame 99999 is "
                                               "outside 0..447"),
    (PERFORMER + ["--boundaries", "300,100,nan"], "--boundaries must be whole frame numbers "
                                                  "separated by commas, got '300,100,nan'"),
    (PERFORMER + ["--boundaries", "300,100"], "--boundaries must be strictly increasing"),
    (PERFORMER + ["--boundaries", "10.5"], "--boundaries must be whole frame numbers"),
    (PERFORMER + ["--boundaries", ""], "--boundaries must be whole frame numbers"),
])
def test_bad_option_is_named_before_any_work(argv, message, tmp_path, capsys, no_work):
    err = _refused(TINY + argv + ["--out", str(tmp_path / "clip")], capsys)
    assert message in err, err
    assert "max_deg" not in err
    assert list(tmp_path.iterdir()) == []  # no output, no temporary folder


@pytest.mark.parametrize("argv", [
    PERFORMER + ["--margin", "0", "--elevation", "90", "--azimuth", "-400"],
    PERFORMER + ["--elevation", "-90", "--size", "4096x16", "--boundaries", "0,447"],
    REFERENCE + ["--deviation-deg", "180", "--coach-joints", "LeftArm", "--coach-deg", "0"],
    REFERENCE[:-1] + ["0", "--deviation-deg", "0"],
    REFERENCE + ["--deviation-joints", "parts", "--boundaries", "5"],
])
def test_options_at_their_limits_are_accepted(argv):
    args = _parser(["synth"]).parse_args(["synth"] + argv + ["--out", "o"])
    assert synth._check_options(args) in ((16, 16), (320, 240), (4096, 16))


def test_odd_sizes_are_cut_by_the_video_writer(tmp_path):
    # why --size must be even: OpenCV's MPEG-4 writer stores 4:2:0 colour and
    # drops the odd row and column (the video then disagrees with the masks)
    import cv2
    from sportsreg.core.video import write_video
    write_video(tmp_path / "v.mp4", [np.full((25, 35, 3), 90, np.uint8)] * 2, 30)
    cap = cv2.VideoCapture(str(tmp_path / "v.mp4"))
    ok, frame = cap.read()
    cap.release()
    assert ok and frame.shape[:2] == (24, 34)


def test_absurd_positions_are_refused_naming_the_take(tmp_path, capsys, no_work):
    # F21: a root at 1e308 on frame 0 framed every body under a pixel, exit 0
    huge = _take_with_root(tmp_path, 0, "1e308")
    err = _refused(["--performer", str(huge)] + TINY + ["--out", str(tmp_path / "o")], capsys)
    assert f"{huge}: joint positions reach 5.64e+306 m at video frame 0" in err
    # within the 1 km Blender holds well, but a frame that far shrinks the body to nothing
    far = _take_with_root(tmp_path, 4, "15000")  # 847 m on the take's frame 4 (video 1)
    err = _refused(["--performer", str(far), "--margin", "0.45"] + TINY +
                   ["--out", str(tmp_path / "o")], capsys)
    assert f"{far}: the performer would be drawn under a pixel across" in err
    assert sorted(p.name for p in tmp_path.iterdir()) == ["broken.bvh"]


def test_no_frame_showing_the_performer_is_refused(tmp_path, capsys, monkeypatch):
    from sportsreg.sportsreg_addon import render
    monkeypatch.setattr(render, "render_masks", lambda frames, **kw: np.zeros(
        (len(frames), 16, 16), bool))
    err = _refused(PERFORMER + TINY + ["--out", str(tmp_path / "o")], capsys)
    assert f"{TAKE}: no frame shows the performer" in err
    assert list(tmp_path.iterdir()) == []


@pytest.mark.parametrize("where", ["folder", "parent"])
@pytest.mark.parametrize("mode", ["--performer", "--reference"])
def test_out_holding_an_input_is_refused(tmp_path, capsys, no_work, where, mode):
    # F20: --force swapped the folder out and deleted it, the take and all
    user = tmp_path / "user"
    user.mkdir()
    take = user / "take.bvh"
    shutil.copyfile(TAKE, take)
    (user / "notes.txt").write_text("mine")
    out = user if where == "folder" else tmp_path
    argv = [mode, str(take)] + (["--warp-seed", "1"] if mode == "--reference" else [])
    err = _refused(argv + TINY + ["--out", str(out), "--force"], capsys)
    assert f"{out}: --out must not hold the input files; it holds the {mode} file " \
           "take.bvh" in err
    assert sorted(p.name for p in user.iterdir()) == ["notes.txt", "take.bvh"]
    assert take.read_bytes() == TAKE.read_bytes()
    assert sorted(p.name for p in tmp_path.iterdir()) == ["user"]


def test_force_replaces_only_what_synth_wrote(tmp_path, capsys, no_work):
    # a folder of the user's, even one named like synth's output, is not synth's
    theirs = tmp_path / "theirs"
    (theirs / "masks").mkdir(parents=True)
    (theirs / "video.mp4").write_text("my video")
    (theirs / "masks" / "00000.png").write_text("my mask")
    err = _refused(PERFORMER + TINY + ["--out", str(theirs), "--force"], capsys)
    assert "not written by sportsreg synth" in err
    # synth's stamped folder with a file of the user's added
    (theirs / synth.STAMP).write_text("")
    (theirs / "masks" / "keep.txt").write_text("mine")
    err = _refused(PERFORMER + TINY + ["--out", str(theirs), "--force"], capsys)
    assert "holds files synth did not write (masks/keep.txt)" in err
    assert (theirs / "masks" / "keep.txt").read_text() == "mine"
    assert (theirs / "video.mp4").read_text() == "my video"
    assert sorted(p.name for p in tmp_path.iterdir()) == ["theirs"]


def test_synth_output_modes_and_stamp(tmp_path):
    # mkdtemp's 0700 (and mkstemp's 0600 truth.json) are not the output's modes
    old = os.umask(0o027)
    try:
        out = tmp_path / "clip"
        assert main(["synth"] + PERFORMER + TINY + ["--out", str(out)]) == 0
        assert out.stat().st_mode & 0o777 == 0o750
        assert (out / "truth.json").stat().st_mode & 0o777 == 0o640
        assert sorted(p.name for p in out.iterdir()) == sorted(synth.OUTPUTS)
        # the stamped output is replaced with --force, and only it
        assert main(["synth"] + PERFORMER + ["--frames", "3", "--size", "16x16",
                                             "--out", str(out), "--force"]) == 0
        assert len(list((out / "masks").iterdir())) == 3
        assert sorted(p.name for p in tmp_path.iterdir()) == ["clip"]
    finally:
        os.umask(old)


def test_force_keeps_a_file_added_to_the_old_output_while_it_rendered(tmp_path, capsys,
                                                                      monkeypatch):
    """--force checked the old folder before rendering and replaced it after: a file
    added to it meanwhile was deleted with it. It is checked again at the swap."""
    from sportsreg.core import synth as core_synth
    out = tmp_path / "clip"
    assert main(["synth"] + PERFORMER + TINY + ["--out", str(out)]) == 0
    before = sorted(p.name for p in (out / "masks").iterdir())
    write_truth = core_synth.write_truth

    def meanwhile(path, truth):   # the render's last step: the user saves a note there
        (out / "notes.txt").write_text("mine")
        write_truth(path, truth)

    monkeypatch.setattr(core_synth, "write_truth", meanwhile)
    err = _refused(PERFORMER + ["--frames", "3", "--size", "16x16", "--out", str(out),
                                "--force"], capsys)
    assert "gained files synth did not write while it rendered (notes.txt)" in err
    assert (out / "notes.txt").read_text() == "mine"
    assert sorted(p.name for p in (out / "masks").iterdir()) == before   # the old output
    assert sorted(p.name for p in tmp_path.iterdir()) == ["clip"]        # no leftovers
