"""`sportsreg register` from the command line: outputs and bad input (no Blender needed)."""

import json
import os
import re
import shutil
import warnings

import cv2
import numpy as np
import pytest

from sportsreg import cli
from sportsreg.core import bvh, pipeline, silhouette as sil
from sportsreg.core.body import Body
from sportsreg.core.camera import Camera
from sportsreg.core.errors import SportsRegWarning
from sportsreg.core.motion import resample

HERE = os.path.dirname(os.path.abspath(__file__))
SAMPLE = os.path.join(HERE, "..", "..", "data", "sample", "golf_cmu64_01.bvh")


@pytest.fixture(scope="module")
def clip(tmp_path_factory):
    """12 core-rendered mask frames of the golf sample at 30 fps, and their camera."""
    folder = tmp_path_factory.mktemp("clip")
    ref = bvh.read_bvh(SAMPLE, scale=0.05644)
    perf = resample(ref, 30.0).frames(slice(40, 52))
    body = Body.from_skeleton(ref.skeleton)
    g, x = perf.forward_kinematics()
    cam = Camera(azimuth=0, elevation=5, scale=90.0, size=(160, 120)).looking_at(x[0, 0])
    ends, radius = sil.project_capsules(body, g, x, cam)
    os.makedirs(folder / "masks")
    for t, e in enumerate(ends):
        cv2.imwrite(str(folder / "masks" / f"{t:05d}.png"),
                    sil.render_mask(e, radius, cam.size).astype(np.uint8) * 255)
    with open(folder / "camera.json", "w") as f:
        json.dump({"camera": cam.to_dict()}, f)
    short = folder / "ref.bvh"
    bvh.write_bvh(short, ref.frames(slice(150, 220)), scale=0.05644)
    return folder, short


def _run(args):
    return cli.main(["register"] + [str(a) for a in args])


def _common(folder, ref):
    return ["--reference", ref, "--masks", folder / "masks", "--fps", 30,
            "--camera-json", folder / "camera.json", "--preset", "fast", "--samples", 20,
            "--iterations", 3, "--candidates", 6, "--workers", 1, "--quiet"]


def _from_video(args, *given):
    """`args` with --masks FOLDER replaced by `given` (--video V, a plate...), in place."""
    i = args.index("--masks")
    args[i:i + 2] = list(given)


def test_register_writes_result_csv_and_plot(clip, tmp_path):
    folder, ref = clip
    out = tmp_path / "out"
    assert _run(_common(folder, ref) + ["--out", out]) == 0
    data = json.loads((out / "result.json").read_text())
    assert data["schema"] == "sportsreg.result/1"
    assert len(data["frames"]) == 12 and data["video"]["fps"] == 30
    c = [f["reference_frame"] for f in data["frames"]]
    assert all(b > a for a, b in zip(c, c[1:]))
    rows = (out / "errors.csv").read_text().splitlines()
    assert len(rows) == 13 and rows[0].startswith("t,reference_frame,error_deg")
    img = cv2.imread(str(out / "errors.png"))
    assert img is not None and img.std() > 0
    assert not [f for f in os.listdir(out) if f.startswith(".tmp")]
    # how the run was made (once not recorded), and the files by absolute paths
    run = data["run"]
    assert run["seed"] == 0 and run["frames"] == [0, None]
    assert run["config"]["bp"]["samples"] == 20 and run["config"]["bp"]["iterations"] == 3
    assert run["config"]["preset"] == "fast" and run["config"]["open_begin"] is False
    assert run["seconds_start_to_result"] > data["summary"]["seconds"]["total"] > 0
    assert data["reference"]["source"] == os.path.abspath(ref)
    assert data["video"]["source"] == os.path.abspath(folder / "masks")


def test_free_order_says_which_segments_were_performed(clip, tmp_path, capsys):
    folder, ref = clip
    out = tmp_path / "out"
    assert _run(_common(folder, ref) + ["--out", out, "--free-order",
                                        "--boundaries", "20,45"]) == 0
    assert "segments performed in the reference's order: 1 2 3" in capsys.readouterr().out
    data = json.loads((out / "result.json").read_text())
    assert data["segments"]["reference"] == [0, 20, 45, 69]
    assert data["segments"]["order"] == [0, 1, 2] and data["segments"]["in_order"]
    # without the option the result has no segments block
    assert _run(_common(folder, ref) + ["--out", tmp_path / "plain"]) == 0
    assert "segments" not in json.loads((tmp_path / "plain" / "result.json").read_text())
    # a jump weight means nothing without it
    assert _run(_common(folder, ref) + ["--out", tmp_path / "jw", "--jump-weight", "3"]) == 1
    assert "--jump-weight is what a skip or a repeat costs with --free-order" in \
        capsys.readouterr().err
    # and so does a reach
    assert _run(_common(folder, ref) + ["--out", tmp_path / "mj", "--max-jump", "2"]) == 1
    assert "--max-jump is how far a skip or a repeat may reach with --free-order" in \
        capsys.readouterr().err
    assert _run(_common(folder, ref) + ["--out", tmp_path / "mj", "--free-order",
                                        "--max-jump", "0"]) == 1
    assert "--max-jump must be a whole number >= 1, got 0" in capsys.readouterr().err
    assert not (tmp_path / "mj").exists()


@pytest.mark.parametrize("option, value, name", [("--beta", "nan", "--beta must be"),
                                                 ("--deviation-smooth", "-1", "--deviation-smooth"),
                                                 ("--open-fraction", "0", "--open-fraction must"),
                                                 ("--jump-weight", "nan", "--jump-weight")])
def test_bad_parameter_is_named_and_nothing_is_written(clip, tmp_path, capsys, option, value,
                                                       name):
    folder, ref = clip
    out = tmp_path / "out"
    assert _run(_common(folder, ref) + ["--out", out, option, value]) == 1
    err = capsys.readouterr().err
    assert name in err
    assert not out.exists() or not os.listdir(out)


def test_criteria_reach_the_result_and_the_criteria_command_maps_it_again(clip, tmp_path,
                                                                          capsys):
    import csv
    folder, ref = clip
    out = tmp_path / "out"
    assert _run(_common(folder, ref) + ["--out", out, "--criteria", "taichi"]) == 0
    assert "domain error (Taichi" in capsys.readouterr().out
    data = json.loads((out / "result.json").read_text())
    assert data["summary"]["domain"]["name"].startswith("Taichi")
    written = [f["domain_error_deg"] for f in data["frames"]]
    assert data["summary"]["domain"]["mean_error_deg"] == pytest.approx(np.mean(written))
    assert "domain_error_deg" in (out / "errors.csv").read_text().splitlines()[0]

    def criteria(*args):
        assert cli.main(["criteria", str(out / "result.json"), *map(str, args)]) == 0
        return capsys.readouterr().out

    # the same criteria from the result alone give what register wrote
    criteria("taichi", "--csv", tmp_path / "taichi.csv")
    with open(tmp_path / "taichi.csv", newline="") as f:
        rows = list(csv.DictReader(f))
    np.testing.assert_allclose([float(r["domain_error_deg"]) for r in rows], written, atol=1e-3)
    # its columns: each part's error beyond its tolerance, the torso's tilt beyond 10 deg
    frames = sorted(data["frames"], key=lambda f: f["t"])
    np.testing.assert_allclose([float(r["excess:left_shank"]) for r in rows],
                               [max(f["part_error_deg"]["left_shank"] - 20, 0) for f in frames],
                               atol=1e-3)
    np.testing.assert_allclose([float(r["excess:torso"]) for r in rows],
                               [f["part_error_deg"]["torso"] for f in frames], atol=1e-3)
    np.testing.assert_allclose([float(r["tilt:torso"]) for r in rows],
                               [max(f["part_tilt_deg"]["torso"] - 10, 0) for f in frames],
                               atol=1e-3)
    outside = sum(f["part_tilt_deg"]["torso"] > 10 for f in frames)
    assert data["summary"]["domain"]["tilt"][0]["frames_outside"] == outside
    # a criteria file that tolerates everything: no domain error anywhere
    lenient = tmp_path / "lenient.json"
    lenient.write_text(json.dumps({"schema": "sportsreg.criteria/1", "name": "lenient",
                                   "default": {"tolerance_deg": 180}}))
    printed = criteria(lenient, "--csv", tmp_path / "lenient.csv")
    assert "mean domain error 0.0 deg over 12 frames" in printed and "worst frames" in printed
    with open(tmp_path / "lenient.csv", newline="") as f:
        assert [float(r["domain_error_deg"]) for r in csv.DictReader(f)] == [0.0] * 12
    # --csv naming one of the command's inputs would write the CSV over it
    for given in (out / "result.json", lenient):
        before = given.read_bytes()
        assert cli.main(["criteria", str(out / "result.json"), str(lenient), "--csv",
                         str(given)]) == 1
        assert "--csv is an input of this command" in capsys.readouterr().err
        assert given.read_bytes() == before


def test_bad_criteria_are_named_before_any_work(clip, tmp_path, capsys):
    folder, ref = clip
    mine = tmp_path / "mine.json"
    mine.write_text(json.dumps({"schema": "sportsreg.criteria/1",
                                "parts": {"spine": {"weight": 2}}}))
    out = tmp_path / "out"
    assert _run(_common(folder, ref) + ["--out", out, "--criteria", mine]) == 1
    err = capsys.readouterr().err
    assert "mine.json" in err and "no part 'spine'" in err and "torso" in err
    assert not out.exists() or not os.listdir(out)


def test_the_criteria_command_refuses_a_result_without_tilts(clip, tmp_path, capsys):
    folder, ref = clip
    out = tmp_path / "out"
    assert _run(_common(folder, ref) + ["--out", out]) == 0
    data = json.loads((out / "result.json").read_text())
    for f in data["frames"]:      # as a result written before the tilts were
        del f["part_tilt_deg"]
    (out / "old.json").write_text(json.dumps(data))
    capsys.readouterr()
    assert cli.main(["criteria", str(out / "old.json"), "taichi"]) == 1
    err = capsys.readouterr().err
    assert "old.json" in err and "no part_tilt_deg for part 'torso'" in err
    assert "register again" in err
    # criteria without tilt rules need none
    plain = tmp_path / "plain.json"
    plain.write_text(json.dumps({"schema": "sportsreg.criteria/1"}))
    assert cli.main(["criteria", str(out / "old.json"), str(plain)]) == 0
    assert "mean domain error" in capsys.readouterr().out
    assert cli.main(["criteria", str(out / "old.json"), str(plain), "--worst", "-1"]) == 1
    assert "--worst must be a whole number >= 0" in capsys.readouterr().err


def test_stage3_and_stage4_options_reach_the_config():
    from sportsreg.commands.register import _config
    args = cli._parser(["register"]).parse_args(
        ["register", "--reference", "r.bvh", "--masks", "m", "--out", "o",
         "--smoothness", "0.3", "--deviation-smooth", "0", "--no-outside-chain",
         "--no-retrieve-lost", "--open-begin", "--open-fraction", "0.4", "--free-order",
         "--jump-weight", "3.5", "--max-jump", "3"])
    config = _config(args)
    assert config.open_begin is True and config.open_fraction == pytest.approx(0.4)
    assert config.free_order is True and config.jump_weight == pytest.approx(3.5)
    assert config.max_jump == 3
    assert config.refine.lam == pytest.approx(0.3) and config.refine.deviation_smooth == 0.0
    assert config.chain_outside is False and config.retrieve_lost is False
    default = _config(cli._parser(["register"]).parse_args(
        ["register", "--reference", "r.bvh", "--masks", "m", "--out", "o"]))
    assert default.chain_outside is True and default.retrieve_lost is True
    assert default.free_order is False and default.max_jump == pipeline.Config.max_jump


def test_missing_reference_names_the_file(clip, tmp_path, capsys):
    folder, _ = clip
    assert _run(_common(folder, tmp_path / "nope.bvh") + ["--out", tmp_path / "o"]) == 1
    assert "nope.bvh" in capsys.readouterr().err


def test_masks_of_the_wrong_size_are_refused(clip, tmp_path, capsys):
    folder, ref = clip
    cam = json.loads((folder / "camera.json").read_text())
    cam["camera"]["size"] = [320, 240]
    other = tmp_path / "camera.json"
    other.write_text(json.dumps(cam))
    args = _common(folder, ref)
    args[args.index("--camera-json") + 1] = other
    assert _run(args + ["--out", tmp_path / "o"]) == 1
    err = capsys.readouterr().err
    # the camera's file is named, and what it was checked against
    assert f"{other}: the camera image (--camera-json) is 320x240 but the masks are" in err


def test_an_elevation_stage_1_cannot_fit_is_named_unless_the_camera_is_whole(
        clip, tmp_path, capsys, monkeypatch):
    """Fixed for stage 1 (the camera fitted) it must lie in the views stage 1
    fits; it was refused there under core's name ('elevation must be within')."""
    from sportsreg.core import pipeline
    folder, ref = clip
    args = _common(folder, ref)
    at = args.index("--camera-json")
    del args[at:at + 2]

    def no_work(*a, **k):
        raise AssertionError("the registration started")

    monkeypatch.setattr(pipeline, "register", no_work)
    monkeypatch.setattr(pipeline, "fit_camera", no_work)
    assert _run(args + ["--out", tmp_path / "o", "--elevation", "85"]) == 1
    err = capsys.readouterr().err
    assert "--elevation must be within -60 and 80 degrees when the camera is fitted" in err
    whole = ["--azimuth", "0", "--camera-scale", "80", "--offset", "80,120"]
    with pytest.raises(AssertionError, match="the registration started"):   # taken as given
        _run(args + ["--out", tmp_path / "o", "--elevation", "85"] + whole)


@pytest.mark.parametrize("frames", [None, "0:1"])
def test_one_mask_is_refused_naming_the_folder(clip, tmp_path, capsys, frames):
    folder, ref = clip
    args = _common(folder, ref)
    if frames is None:
        one = tmp_path / "one"
        one.mkdir()
        first = sorted(os.listdir(folder / "masks"))[0]
        shutil.copy(folder / "masks" / first, one / first)
        args[args.index("--masks") + 1] = one
    else:
        args += ["--frames", frames]
    assert _run(args + ["--out", tmp_path / "o"]) == 1
    err = capsys.readouterr().err
    where = tmp_path / "one" if frames is None else folder / "masks"
    assert f"{where}: a registration needs at least 2 frames; there are 1" in err
    assert ("--frames 0:1" in err) == (frames is not None)


def _masks_blanked(folder, out, blank):
    """The clip's masks copied to `out`, file `blank` emptied -> `out`."""
    os.makedirs(out)
    for name in sorted(os.listdir(folder / "masks")):
        img = cv2.imread(str(folder / "masks" / name), cv2.IMREAD_GRAYSCALE)
        if name == blank:
            img[:] = 0
        cv2.imwrite(str(out / name), img)
    return out


def test_frames_where_the_person_touches_the_border_are_listed(clip, tmp_path):
    folder, ref = clip
    masks = tmp_path / "masks"
    os.makedirs(masks)
    for k, name in enumerate(sorted(os.listdir(folder / "masks"))):
        img = cv2.imread(str(folder / "masks" / name), cv2.IMREAD_GRAYSCALE)
        img[[0, -1]], img[:, [0, -1]] = 0, 0         # the clip's feet reach the last row
        if k == 4:                                   # a hand out of the picture
            rows = np.flatnonzero(img.any(1))
            img[rows[len(rows) // 2], :np.flatnonzero(img[rows[len(rows) // 2]])[0] + 1] = 255
        cv2.imwrite(str(masks / name), img)
    args = _common(folder, ref)
    args[args.index("--masks") + 1] = masks
    assert _run(args + ["--frames", "2:12", "--out", tmp_path / "o"]) == 0
    data = json.loads((tmp_path / "o" / "result.json").read_text())
    assert data["video"]["at_border_frames"] == [4]      # numbered as the video's frames


def test_an_empty_mask_names_its_frame(clip, tmp_path, capsys):
    folder, ref = clip
    args = _common(folder, ref)
    args[args.index("--masks") + 1] = _masks_blanked(folder, tmp_path / "masks", "00003.png")
    assert _run(args + ["--out", tmp_path / "o"]) == 1
    assert "frame 3" in capsys.readouterr().err


def test_existing_results_survive_a_failed_run(clip, tmp_path):
    folder, ref = clip
    out = tmp_path / "out"
    os.makedirs(out)
    (out / "result.json").write_text('{"keep": true}')
    assert _run(_common(folder, ref) + ["--out", out, "--k", "0.5"]) == 1
    assert json.loads((out / "result.json").read_text()) == {"keep": True}


@pytest.fixture(scope="module")
def video(clip, tmp_path_factory):
    """The same frames as an RGB video: a textured wall, the body in a flat colour."""
    folder, _ = clip
    out = tmp_path_factory.mktemp("video")
    rng = np.random.default_rng(0)
    h, w = 120, 160
    yy, xx = np.mgrid[0:h, 0:w]
    plate = np.stack([120 + 40 * np.sin(xx / 5.0), 110 + 30 * np.cos(yy / 7.0),
                      90 + 20 * np.sin((xx + yy) / 9.0)], -1)
    plate = np.clip(plate + rng.normal(0, 3, plate.shape), 0, 255).astype(np.uint8)
    frames = []
    for name in sorted(os.listdir(folder / "masks")):
        m = cv2.imread(str(folder / "masks" / name), cv2.IMREAD_GRAYSCALE) > 127
        f = plate.copy()
        f[m] = (200, 60, 40)
        frames.append(f)
    from sportsreg.core.video import write_video
    write_video(out / "clip.avi", frames, 30.0, fourcc="FFV1")
    cv2.imwrite(str(out / "plate.png"), cv2.cvtColor(plate, cv2.COLOR_RGB2BGR))
    return out


@pytest.mark.parametrize("with_plate", [True, False])
def test_register_from_rgb_video(clip, video, tmp_path, with_plate):
    folder, ref = clip
    args = _common(folder, ref)
    _from_video(args, "--video", video / "clip.avi")
    if with_plate:
        args += ["--background", video / "plate.png"]
    out = tmp_path / "out"
    assert _run(args + ["--out", out]) == 0
    data = json.loads((out / "result.json").read_text())
    assert len(data["frames"]) + len(data["video"]["lost_frames"]) == 12
    assert data["video"]["source"].endswith("clip.avi")
    assert data["video"]["decoding_stopped_at"] is None


def test_a_video_cut_short_is_registered_up_to_the_cut_and_says_so(clip, video, tmp_path):
    folder, ref = clip
    whole = (video / "clip.avi").read_bytes()
    cut = tmp_path / "cut.avi"
    cut.write_bytes(whole[: len(whole) * 3 // 4])
    args = _common(folder, ref)
    _from_video(args, "--video", cut, "--background", video / "plate.png")
    with pytest.warns(SportsRegWarning, match="decoding stopped at frame") as said:
        assert _run(args + ["--out", tmp_path / "out"]) == 0
    data = json.loads((tmp_path / "out" / "result.json").read_text())
    stopped = data["video"]["decoding_stopped_at"]
    assert 2 <= stopped < 12
    assert data["video"]["frames"] == stopped == len(data["frames"]) + len(
        data["video"]["lost_frames"])
    assert any(f"decoding stopped at frame {stopped}," in str(w.message) for w in said)


def _clip_changed(clip, video, path, changes):
    """The RGB clip written to `path` with frames replaced ({frame: "plate" | "black"})
    -> register's arguments for it, with the plate."""
    from sportsreg.core.video import open_video, write_video
    folder, ref = clip
    frames = list(open_video(video / "clip.avi"))
    plate = cv2.cvtColor(cv2.imread(str(video / "plate.png")), cv2.COLOR_BGR2RGB)
    for t, what in changes.items():
        frames[t] = plate if what == "plate" else np.zeros_like(plate)
    write_video(path, frames, 30.0, fourcc="FFV1")
    args = _common(folder, ref)
    _from_video(args, "--video", path, "--background", video / "plate.png")
    return args


def test_frames_without_the_person_are_named_and_left_out(clip, video, tmp_path):
    # frames 3 and 4 the empty scene (the person left), frame 8 black (a failed frame):
    # each is named on the terminal and in result.json, and none gets a posture
    args = _clip_changed(clip, video, tmp_path / "gaps.avi",
                         {3: "plate", 4: "plate", 8: "black"})
    with pytest.warns(SportsRegWarning) as said:
        assert _run(args + ["--out", tmp_path / "out"]) == 0
    said = [str(w.message) for w in said]
    assert f"{tmp_path / 'gaps.avi'}: no person was found in 2 of 12 frames (3..4)" in "".join(said)
    assert any("whole image differed from the background (a black or flashed frame?) in 1 of "
               "12 frames (8)" in w for w in said)
    assert not any("--open-begin" in w or "--open-end" in w for w in said)
    data = json.loads((tmp_path / "out" / "result.json").read_text())
    assert data["video"]["lost_frames"] == [3, 4, 8]
    assert not {3, 4, 8} & {f["t"] for f in data["frames"]} and len(data["frames"]) == 9


def test_a_clip_whose_start_is_lost_suggests_an_open_begin(clip, video, tmp_path):
    args = _clip_changed(clip, video, tmp_path / "late.avi", {0: "plate", 1: "plate"})
    with pytest.warns(SportsRegWarning) as said:
        assert _run(args + ["--out", tmp_path / "out"]) == 0
    assert any("the person is lost at the clip's start, so its first registered frame (2) is "
               "taken as the move's start; if the move is under way there, register with "
               "--open-begin" in str(w.message) for w in said)
    with warnings.catch_warnings(record=True) as again:
        warnings.simplefilter("always")
        assert _run(args + ["--out", tmp_path / "open", "--open-begin"]) == 0
    assert not any("--open-begin" in str(w.message) for w in again)


def test_describe_frames_gives_runs():
    from sportsreg.core.segment import describe_frames
    assert describe_frames([40, 41, 42, 70, 5]) == "5, 40..42, 70"
    assert describe_frames(range(0, 20, 2), most=3) == "0, 2, 4, and 7 more runs"
    assert describe_frames([]) == "none"


@pytest.fixture(scope="module")
def big_video(video, tmp_path_factory):
    """The RGB clip and its plate at twice the size (320x240)."""
    from sportsreg.core.video import open_video, write_video
    out = tmp_path_factory.mktemp("big")
    frames = [cv2.resize(f, (320, 240), interpolation=cv2.INTER_NEAREST)
              for f in open_video(video / "clip.avi")]
    write_video(out / "clip.avi", frames, 30.0, fourcc="FFV1")
    plate = cv2.imread(str(video / "plate.png"))
    cv2.imwrite(str(out / "plate.png"), cv2.resize(plate, (320, 240),
                                                   interpolation=cv2.INTER_NEAREST))
    return out


@pytest.mark.parametrize("how", ["camera-json", "options"])
def test_a_large_video_is_worked_on_shrunk_with_the_camera_given_at_its_own_size(
        clip, video, big_video, tmp_path, capsys, how):
    """Twice the clip's size (each pixel doubled), shrunk back to it: the same
    registration as the clip's own, from a camera given in the large video's pixels."""
    from sportsreg.commands.register import camera_from_json
    folder, ref = clip
    own = camera_from_json(folder / "camera.json").scaled(2.0)
    args = _common(folder, ref)
    i = args.index("--masks")
    args[i:i + 2] = ["--video", video / "clip.avi", "--background", video / "plate.png"]
    assert _run(args + ["--out", tmp_path / "small"]) == 0
    args[i:i + 4] = ["--video", big_video / "clip.avi", "--background", big_video / "plate.png"]
    i = args.index("--camera-json")
    if how == "camera-json":
        (tmp_path / "own.json").write_text(json.dumps({"camera": own.to_dict()}))
        args[i + 1] = tmp_path / "own.json"
    else:
        args[i:i + 2] = ["--azimuth", own.azimuth, "--elevation", own.elevation,
                         "--camera-scale", own.scale, "--offset", "%r,%r" % own.offset]
    args.remove("--quiet")
    capsys.readouterr()
    assert _run(args + ["--work-size", 120, "--out", tmp_path / "big"]) == 0
    assert "working at 160x120 (the video is 320x240" in capsys.readouterr().out
    small, big = (json.loads((tmp_path / o / "result.json").read_text())
                  for o in ("small", "big"))
    assert big["video"]["size"] == [160, 120]
    for key in ("azimuth_deg", "elevation_deg", "scale_px_per_m", "offset_px", "size"):
        np.testing.assert_allclose(big["camera"][key], small["camera"][key], atol=1e-6)
    assert big["frames"] == small["frames"]


def test_a_clip_shot_turned_is_named_and_rotate_turns_it_back(clip, video, tmp_path,
                                                              capsys):
    from sportsreg.core.video import open_video, write_video
    folder, ref = clip
    sideways = tmp_path / "sideways"
    sideways.mkdir()
    write_video(sideways / "clip.avi", [np.rot90(f) for f in open_video(video / "clip.avi")],
                30.0, fourcc="FFV1")                  # turned a quarter anticlockwise
    plate = cv2.imread(str(video / "plate.png"))
    cv2.imwrite(str(sideways / "plate.png"), np.ascontiguousarray(np.rot90(plate)))
    args = _common(folder, ref)
    _from_video(args, "--background", video / "plate.png", "--video", video / "clip.avi")
    i = args.index("--camera-json")
    del args[i:i + 2]                                 # the camera is estimated
    assert _run(args + ["--out", tmp_path / "upright"]) == 0
    args[args.index("--video") + 1] = sideways / "clip.avi"
    args[args.index("--background") + 1] = sideways / "plate.png"
    assert _run(args + ["--out", tmp_path / "o"]) == 1
    err = capsys.readouterr().err
    assert "the person lies on their side in 12 of the 12 frames" in err
    assert "--rotate 90 or 270" in err and not (tmp_path / "o" / "result.json").exists()
    assert _run(args + ["--rotate", 90, "--out", tmp_path / "turned"]) == 0
    upright, turned = (json.loads((tmp_path / o / "result.json").read_text())
                       for o in ("upright", "turned"))
    assert turned["camera"] == upright["camera"] and turned["frames"] == upright["frames"]


def test_rotate_turns_masks_too_and_is_recorded(clip, tmp_path, capsys):
    folder, ref = clip
    turned = tmp_path / "turned"
    turned.mkdir()
    for name in sorted(os.listdir(folder / "masks")):
        m = cv2.imread(str(folder / "masks" / name), cv2.IMREAD_GRAYSCALE)
        cv2.imwrite(str(turned / name), np.ascontiguousarray(np.rot90(m)))
    args = _common(folder, ref)
    assert _run(args + ["--out", tmp_path / "upright"]) == 0
    args[args.index("--masks") + 1] = turned
    assert _run(args + ["--rotate", 90, "--out", tmp_path / "back"]) == 0
    upright, back = (json.loads((tmp_path / o / "result.json").read_text())
                     for o in ("upright", "back"))
    assert back["frames"] == upright["frames"]
    assert (back["video"]["rotate"], upright["video"]["rotate"]) == (90, 0)

    assert not (tmp_path / "r.blend").exists()


def test_reference_prior_covers_the_performer(clip):
    """The prior for plate-less segmentation contains the true silhouette (same take)."""
    from sportsreg.commands.register import camera_from_json
    from sportsreg.core.clip import reference_prior
    folder, _ = clip
    ref = bvh.read_bvh(SAMPLE, scale=0.05644)
    perf = resample(ref, 30.0).frames(slice(40, 52))
    cam = camera_from_json(folder / "camera.json")
    prior = reference_prior(perf, cam, 12)
    masks = np.stack([cv2.imread(str(folder / "masks" / n), cv2.IMREAD_GRAYSCALE) > 127
                      for n in sorted(os.listdir(folder / "masks"))])
    inside = (prior & masks).sum() / masks.sum()
    assert inside > 0.99 and prior.sum() < 4 * masks.sum()


# -- core.clip.segment_clip: segmentation and stage 1 together ---------------------

class _Fits:
    """Stands in for pipeline.fit_camera: hands out given cameras in turn, records calls."""

    def __init__(self, *cameras):
        self.cameras, self.calls = list(cameras), []

    def __call__(self, reference, masks, **kw):
        from sportsreg.core.camera_fit import CameraFit
        self.calls.append((np.array(masks), kw))
        return CameraFit(self.cameras[len(self.calls) - 1], 0.0, float("nan"), (), False)


def _turned(cam, deg):
    return Camera(cam.azimuth + deg, cam.elevation, cam.scale, cam.offset, cam.size)


@pytest.fixture()
def spies(monkeypatch, clip):
    """(fits, priors, truth, segs): fit_camera answering the true camera turned 20, then
    10 deg, then the true camera; the cameras reference_prior drew its priors with; the
    (prior, masks) of every segmentation core.clip ran."""
    from sportsreg.commands.register import camera_from_json
    from sportsreg.core import clip as core_clip, pipeline
    truth = camera_from_json(clip[0] / "camera.json")
    fits = _Fits(_turned(truth, 20.0), _turned(truth, 10.0), truth)
    priors, segs = [], []
    real_prior, real_segment = core_clip.reference_prior, core_clip.segment

    def prior(reference, camera, n, **kw):
        priors.append(camera)
        return real_prior(reference, camera, n, **kw)

    def segment(frames, **kw):
        out = real_segment(frames, **kw)
        segs.append((kw.get("prior"), out.masks))
        return out

    monkeypatch.setattr(pipeline, "fit_camera", fits)
    monkeypatch.setattr(core_clip, "reference_prior", prior)
    monkeypatch.setattr(core_clip, "segment", segment)
    return fits, priors, truth, segs


def _reference(clip):
    return resample(bvh.read_bvh(SAMPLE, scale=0.05644), 30.0).frames(slice(40, 52))


def _frames(video):
    from sportsreg.core.video import open_video
    return open_video(video / "clip.avi")


def test_without_plate_or_camera_each_round_fits_the_camera_to_its_masks(clip, video, spies):
    from sportsreg.core.clip import reference_prior, segment_clip
    fits, priors, truth, segs = spies
    fixed = dict(azimuth=None, elevation=7.5, scale=None, offset=None)
    reference = _reference(clip)
    found = segment_clip(_frames(video), reference, fps=30.0, fixed=fixed, rounds=2)
    # three segmentations: without a prior, then two rounds with one; a fit after each
    assert len(segs) == 3 and segs[0][0] is None and len(fits.calls) == 3
    for k in range(3):
        keep = found.keep if k == 2 else np.flatnonzero(segs[k][1].any((1, 2)))
        np.testing.assert_array_equal(fits.calls[k][0], segs[k][1][keep])
    # each round's prior: the reference under the last fit's camera, and the last masks
    assert priors == fits.cameras[:2]
    for k in (1, 2):
        np.testing.assert_array_equal(
            segs[k][0], reference_prior(reference, fits.cameras[k - 1], 12) | segs[k - 1][1])
    assert not np.array_equal(segs[0][1], segs[1][1])
    np.testing.assert_array_equal(found.masks, segs[2][1])
    assert found.camera == truth and found.fit.camera == truth
    assert found.prior_camera == fits.cameras[1]
    # the user's fixed values reach every fit, the unset ones do not; every fit
    # is told its masks were segmented (stage 1 then reads the scale without
    # the frames topped by hands a segmentation loses)
    assert all(kw["elevation"] == 7.5 and "azimuth" not in kw for _, kw in fits.calls)
    assert all(kw["segmented"] is True for _, kw in fits.calls)
    # the cameras that only draw a prior are refitted once; the last fully
    assert [kw.get("refits") for _, kw in fits.calls] == [1, 1, None]


def test_a_given_camera_draws_every_prior_and_nothing_is_fitted(clip, video, spies):
    from sportsreg.core.clip import segment_clip
    fits, priors, truth, segs = spies
    found = segment_clip(_frames(video), _reference(clip), fps=30.0, camera=truth, rounds=3)
    assert fits.calls == [] and priors == [truth] * 3 and len(segs) == 4
    assert found.camera == truth and found.fit is None and found.prior_camera == truth


def test_segment_clip_refuses_bad_rounds(clip, video):
    from sportsreg.core.clip import segment_clip
    from sportsreg.core.errors import InputError
    for bad in (0, 1.5, True):
        with pytest.raises(InputError, match="rounds must be a whole number >= 1"):
            segment_clip(_frames(video), _reference(clip), fps=30.0, rounds=bad)


def test_with_a_plate_there_is_no_prior_and_one_fit(clip, video, spies):
    from sportsreg.core.clip import segment_clip
    from sportsreg.core.segment import segment
    fits, priors, _, segs = spies
    plate = cv2.cvtColor(cv2.imread(str(video / "plate.png")), cv2.COLOR_BGR2RGB)
    # a one-shot iterator is read more than once: it is held
    found = segment_clip(iter(list(_frames(video))), _reference(clip), fps=30.0, plate=plate)
    assert priors == [] and len(fits.calls) == 1 and found.prior_camera is None
    assert fits.calls[0][1]["segmented"] is True
    assert len(segs) == 1 and segs[0][0] is None
    np.testing.assert_array_equal(found.masks, segment(_frames(video), plate=plate).masks)
    assert found.camera == fits.cameras[0]


def test_camera_values_fixed_in_a_large_videos_pixels_reach_stage_1_at_the_working_size(
        clip, big_video, spies, tmp_path):
    folder, ref = clip
    fits, *_ = spies
    args = _common(folder, ref)
    _from_video(args, "--video", big_video / "clip.avi", "--background", big_video / "plate.png")
    i = args.index("--camera-json")
    args[i:i + 2] = ["--camera-scale", 180.0, "--offset", "100,80", "--azimuth", 3.0]
    assert _run(args + ["--work-size", 120, "--out", tmp_path / "o"]) == 0
    kw = fits.calls[0][1]                                 # the video is shrunk by half
    assert kw["scale"] == pytest.approx(90.0) and kw["azimuth"] == 3.0
    assert kw["offset"] == pytest.approx((49.75, 39.75))  # pixel centres: (x + 0.5) / 2 - 0.5
    assert "elevation" not in kw                          # left to stage 1


def test_the_estimated_camera_is_printed_as_options_in_the_videos_own_pixels(
        clip, big_video, spies, tmp_path, capsys):
    # the video (320x240) is worked on at 160x120: the printed camera is the video's,
    # so that given back it pins the camera stage 1 found
    folder, ref = clip
    fits, *_ = spies
    args = _common(folder, ref)
    _from_video(args, "--video", big_video / "clip.avi", "--background", big_video / "plate.png")
    i = args.index("--camera-json")
    del args[i:i + 2]
    args.remove("--quiet")
    capsys.readouterr()
    assert _run(args + ["--work-size", 120, "--out", tmp_path / "o"]) == 0
    line = next(x for x in capsys.readouterr().out.splitlines()
                if x.startswith("camera estimated:"))
    assert "in the video's own 320x240 pixels" in line
    words = line.split()
    given = {w: words[k + 1] for k, w in enumerate(words)
             if w in ("--azimuth", "--elevation", "--camera-scale", "--offset")}
    found = fits.cameras[len(fits.calls) - 1]             # at the working size
    assert float(given["--camera-scale"]) == pytest.approx(2 * found.scale, abs=0.01)
    ox, oy = map(float, given["--offset"].split(","))
    assert (ox, oy) == pytest.approx(tuple((np.asarray(found.offset) + 0.5) * 2 - 0.5), abs=0.06)
    assert float(given["--azimuth"]) == pytest.approx(found.azimuth, abs=0.06)
    # given back, stage 1 is not run and the registration has that camera
    args += [o for kv in given.items() for o in kv]
    n = len(fits.calls)
    assert _run(args + ["--work-size", 120, "--out", tmp_path / "again"]) == 0
    assert len(fits.calls) == n
    used = json.loads((tmp_path / "again" / "result.json").read_text())["camera"]
    assert used["azimuth_deg"] == pytest.approx(found.azimuth, abs=0.06)
    assert used["elevation_deg"] == pytest.approx(found.elevation, abs=0.06)


def test_a_performer_who_never_moves_without_a_plate_is_told_to_bring_one(clip, video):
    from sportsreg.core.clip import segment_clip
    from sportsreg.core.errors import SportsRegError
    still = np.stack([next(iter(_frames(video)))] * 12)    # the first frame, held
    with pytest.raises(SportsRegError, match="no person found in any frame of the clip "
                                             "without a plate: a performer who barely moves"):
        segment_clip(still, _reference(clip), fps=30.0)
    # with a plate the same clip has its person
    plate = cv2.cvtColor(cv2.imread(str(video / "plate.png")), cv2.COLOR_BGR2RGB)
    assert segment_clip(still, _reference(clip), fps=30.0, plate=plate).masks.any()


def test_segment_clip_refuses_a_camera_that_is_not_one(clip, video):
    from sportsreg.core.clip import segment_clip
    from sportsreg.core.errors import InputError
    with pytest.raises(InputError, match="camera must be a Camera"):
        segment_clip(_frames(video), _reference(clip), fps=30.0, camera={"azimuth": 0})


def test_register_without_plate_or_camera_registers_with_the_last_fit(clip, video, spies,
                                                                     tmp_path, capsys):
    folder, ref = clip
    fits, priors, truth, _ = spies
    args = _common(folder, ref)
    _from_video(args, "--video", video / "clip.avi")
    i = args.index("--camera-json")
    del args[i:i + 2]
    out = tmp_path / "out"
    assert _run(args + ["--out", out]) == 0
    assert len(fits.calls) == 3 and priors == fits.cameras[:2]
    used = Camera.from_dict(json.loads((out / "result.json").read_text())["camera"])
    # (the earlier fits' cameras are turned; the scale recorded includes T's)
    assert used.azimuth == pytest.approx(truth.azimuth)
    assert used.elevation == pytest.approx(truth.elevation)
    assert capsys.readouterr().out.count("camera estimated") == 1


def test_given_masks_are_fitted_as_given_not_as_segmented(clip, spies, tmp_path):
    folder, ref = clip
    fits, priors, truth, segs = spies
    args = _common(folder, ref)
    i = args.index("--camera-json")
    del args[i:i + 2]
    assert _run(args + ["--out", tmp_path / "out"]) == 0
    assert len(fits.calls) == 1 and priors == [] and segs == []
    assert not fits.calls[0][1].get("segmented", False)


def test_a_person_in_fewer_than_two_frames_is_named_with_the_file(clip, video, tmp_path):
    from sportsreg.core.clip import segment_clip
    from sportsreg.core.errors import InputError
    from sportsreg.core.video import open_video, write_video
    plate = cv2.cvtColor(cv2.imread(str(video / "plate.png")), cv2.COLOR_BGR2RGB)
    frames = [plate] * 5 + [next(iter(_frames(video)))]
    write_video(tmp_path / "empty.avi", frames, 30.0, fourcc="FFV1")
    with pytest.raises(InputError, match=r"empty\.avi: a person was found in 1 of the 6 frames "
                                         r"\(against the plate\)"):
        segment_clip(open_video(tmp_path / "empty.avi"), _reference(clip), fps=30.0,
                     plate=plate)


def test_a_plate_of_another_scene_is_named_as_such(clip, video):
    from sportsreg.core.clip import segment_clip
    from sportsreg.core.errors import InputError
    from sportsreg.core.video import open_video
    plate = cv2.cvtColor(cv2.imread(str(video / "plate.png")), cv2.COLOR_BGR2RGB)
    other = (255 - plate)[::-1].copy()                 # nothing like this clip's scene
    with pytest.raises(InputError, match=r"clip\.avi: against the background plate the person "
                                         r"covers \d+% of the image: check that the plate"):
        segment_clip(open_video(video / "clip.avi"), _reference(clip), fps=30.0, plate=other)


def test_a_person_filling_the_frame_upright_is_no_sign_of_a_wrong_plate(clip, video):
    # a close, upright figure covering 23 % of the image (a portrait clip framed on
    # the person) against the scene's own plate: segmented, not refused as another
    # scene's plate (a limit of 20 % had refused it)
    from sportsreg.core.camera import camera_from_dict
    from sportsreg.core.clip import segment_clip
    plate = cv2.cvtColor(cv2.imread(str(video / "plate.png")), cv2.COLOR_BGR2RGB)
    frames = []
    for k in range(6):
        f = plate.copy()
        f[5:115, 55 + k:95 + k] = (200, 60, 40)
        frames.append(f)
    cam = camera_from_dict(json.loads((clip[0] / "camera.json").read_text())["camera"])
    found = segment_clip(frames, _reference(clip), fps=30.0, plate=plate, camera=cam)
    assert np.median(found.masks.mean(axis=(1, 2))) > 0.2


def test_a_clip_of_one_frame_is_named_so_with_or_without_a_plate(clip, video):
    """Without a plate it had been 'no person found', the segmentation's own failure."""
    from sportsreg.core.clip import segment_clip
    from sportsreg.core.errors import InputError
    from sportsreg.core.video import open_video
    plate = cv2.cvtColor(cv2.imread(str(video / "plate.png")), cv2.COLOR_BGR2RGB)
    for given in (None, plate):
        with pytest.raises(InputError, match=r"clip\.avi: the clip has 1 frame\(s\); a "
                                             r"registration needs at least 2"):
            segment_clip(open_video(video / "clip.avi", stop=1), _reference(clip), fps=30.0,
                         plate=given)


# --- options checked before any work, by their own names -------------------------

@pytest.mark.parametrize("option, value, message", [
    ("--reference-scale", "0", "--reference-scale must be a number > 0"),
    ("--reference-scale", "nan", "--reference-scale must be a number > 0"),
    # once registered as a 29 m, or a 1.6 cm, person without a word
    ("--reference-scale", "1", "at --reference-scale 1 the skeleton is 29.1 m tall, not a "
     "person in metres; its height suggests CMU units: --reference-scale 0.05644"),
    ("--reference-scale", "0.0005644", "the skeleton is 0.0164 m tall, not a person"),
    ("--fps", "-1", "--fps must be > 0"),
    ("--fps", "1e300", "--fps must be <= 10000"),   # once a traceback from the smoothing
    ("--deviation-smooth", "1e300", "--deviation-smooth must be <= 10"),   # the same
    ("--samples", "0", "--samples must be a whole number >= 1"),   # core's own names, reworded
    ("--samples", "2147483647", "--samples must be at most 10000"),   # once a MemoryError
    ("--iterations", "5000", "--iterations must be at most 1000"),
    ("--lam", "2", "--lam must be in (0, 1]"),
    ("--seed", "-1", "--seed must be a whole number >= 0"),
    ("--workers", "-1", "--workers must be a whole number >= 0"),
    ("--workers", "100000", "--workers must be at most"),
    ("--work-size", "10", "--work-size must be 0 (the video's own size) or at least 64"),
    ("--smoothness", "nan", "--smoothness must be a number >= 0"),
    ("--alpha", "180", "--alpha must be a number > 0 and < 180"),
    ("--camera-scale", "0", "--camera-scale must be a number > 0"),
    # once a traceback when all four camera options were given, and 200 was taken
    ("--azimuth", "nan", "--azimuth must be a finite number of degrees"),
    ("--elevation", "nan", "--elevation must be a finite number of degrees"),
    ("--elevation", "200", "--elevation must be within -90 and 90 degrees"),
    ("--k", "0", "--k must be >= 1"),           # core's own names, reworded
    ("--beta", "0", "--beta must be > 0"),
    ("--slope-weight", "-1", "--slope-weight must be a finite number >= 0"),
    ("--open-fraction", "0", "--open-fraction must be a number in (0, 1]"),
    ("--overhang", "1", "--overhang must be a number >= 0 and < 1"),
    ("--overhang", "-1", "--overhang must be a number >= 0 and < 1"),
    ("--frames", "-3:", "--frames must be START:STOP with 0 <= START < STOP"),
    ("--frames", "10:2", "--frames must be START:STOP with 0 <= START < STOP"),
    ("--boundary-joint", "NoSuchJoint", "--boundary-joint 'NoSuchJoint' is not a joint"),
    ("--boundaries", "5,1000", "--boundaries: frame 1000 is outside 0..69"),
    # once "needs 2 numbers", though one is enough
    ("--boundaries", "a,b", "--boundaries needs numbers separated by commas, got 'a,b'"),
    ("--boundaries", "", "--boundaries needs numbers separated by commas, got ''"),  # once: detect
])
def test_bad_option_is_named_before_any_work(clip, tmp_path, capsys, monkeypatch, option,
                                             value, message):
    from sportsreg.core import pipeline
    folder, ref = clip

    def no_work(*a, **k):
        raise AssertionError("the registration started")

    monkeypatch.setattr(pipeline, "register", no_work)
    monkeypatch.setattr(pipeline, "fit_camera", no_work)
    assert _run(_common(folder, ref) + ["--out", tmp_path / "o", f"{option}={value}"]) == 1
    err = capsys.readouterr().err
    assert message in err and "Traceback" not in err


def test_a_negative_frame_range_given_apart_is_named_not_taken_for_an_option(clip, tmp_path,
                                                                             capsys):
    """`--frames -5:10` (not `--frames=-5:10`): argparse took "-5:10" for an option
    and refused it as a missing value, exit 2; the command names the range now."""
    folder, ref = clip
    assert _run(_common(folder, ref) + ["--out", tmp_path / "o", "--frames", "-5:10"]) == 1
    err = capsys.readouterr().err
    assert "--frames must be START:STOP with 0 <= START < STOP" in err and "'-5:10'" in err
    assert not (tmp_path / "o").exists()


def test_an_offset_left_of_the_image_given_apart_is_taken(clip, tmp_path, monkeypatch):
    """`--offset -20,30` (the world origin left of the image, a good value) was
    refused by argparse as a missing value; it reaches stage 1 now."""
    from sportsreg.core import pipeline
    folder, ref = clip
    seen = {}

    def stop(*a, **k):
        seen.update(k)
        raise AssertionError("stopped here")

    monkeypatch.setattr(pipeline, "fit_camera", stop)
    args = _common(folder, ref)
    del args[args.index("--camera-json"):args.index("--camera-json") + 2]
    with pytest.raises(AssertionError, match="stopped here"):
        _run(args + ["--out", tmp_path / "o", "--offset", "-20,30"])
    assert seen["offset"] == (-20.0, 30.0)


def test_a_bare_double_dash_still_ends_the_options(tmp_path, capsys, monkeypatch):
    """`sportsreg criteria -- -take,2.json golf`: a first fix for negative values
    merged `--` with the word after it, and argparse refused the merged option."""
    from sportsreg.cli import main
    monkeypatch.chdir(tmp_path)
    assert main(["criteria", "--", "-take,2.json", "golf"]) == 1
    err = capsys.readouterr().err
    assert "-take,2.json" in err and "ambiguous option" not in err


def test_camera_options_beside_a_camera_file_are_refused(clip, tmp_path, capsys):
    """--camera-json with --offset (or another camera option) once left the option
    out without a word."""
    folder, ref = clip
    assert _run(_common(folder, ref) + ["--out", tmp_path / "o", "--offset=-20,30",
                                        "--azimuth", "10"]) == 1
    err = capsys.readouterr().err
    assert ("--camera-json gives the whole camera: --azimuth, --offset cannot be given with "
            "it") in err
    assert not (tmp_path / "o").exists()



def test_a_clip_that_lasts_unlike_the_reference_is_warned_of(clip, tmp_path, monkeypatch):
    """--fps 1 makes the clip last many times as long as the move: said at once,
    naming both durations and both rates (before, nothing was said)."""
    from sportsreg.core import pipeline
    folder, ref = clip
    seen = {}

    def stop(*a, fps, **k):
        seen["fps"] = fps
        raise AssertionError("stopped here")

    monkeypatch.setattr(pipeline, "register", stop)
    monkeypatch.setattr(pipeline, "fit_camera", stop)
    args = _common(folder, ref)
    args[args.index("--fps") + 1] = 1
    with pytest.warns(SportsRegWarning, match=r"the reference lasts 0\.6 s at 120 fps, the "
                                              r"clip 12\.0 s at 1 fps"):
        with pytest.raises(AssertionError, match="stopped here"):
            _run(args + ["--out", tmp_path / "o"])
    assert seen["fps"] == 1.0


def test_frames_that_cut_the_clip_without_open_ends_are_warned_of(clip, tmp_path,
                                                                   monkeypatch):
    """--frames 40:80 of a whole swing, closed ends: the range was registered as the
    whole move (frames of the downswing matched to the finish), with nothing said."""
    import warnings
    from sportsreg.core import pipeline
    folder, ref = clip

    def stop(*a, **k):
        raise AssertionError("stopped here")

    monkeypatch.setattr(pipeline, "register", stop)
    monkeypatch.setattr(pipeline, "fit_camera", stop)

    def said(*extra):
        with warnings.catch_warnings(record=True) as got:
            warnings.simplefilter("always")
            with pytest.raises(AssertionError, match="stopped here"):
                _run(_common(folder, ref) + ["--out", tmp_path / "o", *extra])
        return [str(w.message) for w in got if "cuts the clip" in str(w.message)]

    assert said("--frames", "3:9") == [
        "--frames 3:9 cuts the clip at frame 3 and frame 8: the range is matched as the "
        "whole move, from the reference's first posture to its last; if the move is under "
        "way there, add --open-begin and --open-end"]
    assert said("--frames", "0:9") == [
        "--frames 0:9 cuts the clip at frame 8: the range is matched as the whole move, "
        "from the reference's first posture to its last; if the move is under way there, "
        "add --open-end"]
    assert said("--frames", "3:9", "--open-begin", "--open-end") == []
    assert said("--frames", "0:12") == said("--frames", "0:99") == said() == []


def test_a_plate_beside_masks_and_one_frame_of_a_video_are_said_plainly(clip, video, tmp_path,
                                                                         capsys, monkeypatch):
    """A plate with --masks was dropped without a word; --frames 5:6 of a video was
    refused naming the video (and after the warnings on the clip's length)."""
    import warnings
    from sportsreg.core import pipeline
    folder, ref = clip

    def stop(*a, **k):
        raise AssertionError("stopped here")

    monkeypatch.setattr(pipeline, "register", stop)
    monkeypatch.setattr(pipeline, "fit_camera", stop)
    with pytest.warns(SportsRegWarning, match="--background is for segmenting the video; "
                                              "--masks are taken as they are"):
        with pytest.raises(AssertionError, match="stopped here"):
            _run(_common(folder, ref) + ["--background", video / "plate.png",
                                         "--out", tmp_path / "o"])
    args = _common(folder, ref)
    _from_video(args, "--video", video / "clip.avi", "--background", video / "plate.png")
    with warnings.catch_warnings(record=True) as said:
        warnings.simplefilter("always")
        assert _run(args + ["--frames", "5:6", "--out", tmp_path / "o"]) == 1
    assert "a registration needs at least 2 frames; there is 1 in --frames 5:6" in \
        capsys.readouterr().err
    assert not [w for w in said if "lasts" in str(w.message)]


def test_each_segmentation_and_camera_pass_is_named_with_its_number(capsys):
    from sportsreg.commands.register import _Stages
    said = _Stages(False, passes=3)
    for _ in range(3):
        for done in range(4):
            said("segment", done, 4)
        said("camera", 0, 1)
    assert capsys.readouterr().out.splitlines() == [
        "segmenting the performer (pass 1 of 3)...",
        "estimating the camera (stage 1, pass 1 of 3)...",
        "segmenting the performer (pass 2 of 3: where the last pass found the person is "
        "left out of the background)...",
        "estimating the camera (stage 1, pass 2 of 3)...",
        "segmenting the performer (pass 3 of 3: where the last pass found the person is "
        "left out of the background)...",
        "estimating the camera (stage 1, pass 3 of 3)..."]
    one = _Stages(False)                       # with a plate: one of each, no numbers
    one("segment", 0, 4)
    one("camera", 0, 1)
    assert capsys.readouterr().out.splitlines() == ["segmenting the performer...",
                                                    "estimating the camera (stage 1)..."]
    _Stages(True, passes=3)("segment", 0, 4)
    assert capsys.readouterr().out == ""
    given = _Stages(False, passes=3)           # the camera given: segmentations alone
    for _ in range(3):
        for done in range(1, 5):
            given("segment", done, 4)
    assert [x.split(":")[0] for x in capsys.readouterr().out.splitlines()] == [
        "segmenting the performer (pass 1 of 3)...", "segmenting the performer (pass 2 of 3",
        "segmenting the performer (pass 3 of 3"]


def test_a_guessed_reference_unit_is_said(clip, tmp_path, monkeypatch, capsys):
    from sportsreg.core import pipeline
    folder, ref = clip

    def stop(*a, **k):
        raise AssertionError("stopped here")

    monkeypatch.setattr(pipeline, "register", stop)
    args = [a for a in _common(folder, ref) if a != "--quiet"] + ["--out", tmp_path / "o"]
    with pytest.raises(AssertionError, match="stopped here"):
        _run(args)
    assert ("reference in CMU units (0.05644 m per unit), guessed from its height; "
            "--reference-scale gives the unit") in capsys.readouterr().out
    with pytest.raises(AssertionError, match="stopped here"):
        _run(args + ["--reference-scale", 0.05644])
    assert "guessed" not in capsys.readouterr().out


def test_a_results_camera_given_back_registers_the_clip_alike(clip, tmp_path):
    """--camera-json run1/result.json took the result's camera, which has stage 2's
    scale in it, and applied that scale again (89.78 -> 89.23 px/m)."""
    folder, ref = clip
    first, again = tmp_path / "first", tmp_path / "again"
    assert _run(_common(folder, ref) + ["--out", first]) == 0
    args = _common(folder, ref)
    args[args.index("--camera-json") + 1] = first / "result.json"
    assert _run(args + ["--out", again]) == 0
    a, b = (json.loads((d / "result.json").read_text()) for d in (first, again))
    given = json.loads((folder / "camera.json").read_text())["camera"]
    assert a["camera"]["given"]["scale_px_per_m"] == pytest.approx(given["scale_px_per_m"],
                                                                   rel=1e-12)
    assert a["camera"]["scale_px_per_m"] != pytest.approx(given["scale_px_per_m"],
                                                          rel=1e-6)   # T's scale in it
    assert b["camera"] == a["camera"]
    assert [f["error_deg"] for f in b["frames"]] == [f["error_deg"] for f in a["frames"]]


def test_a_reference_source_given_is_what_the_result_names(clip, tmp_path):
    folder, ref = clip
    out = tmp_path / "out"
    assert _run(_common(folder, ref) + ["--out", out, "--reference-source", "Expert"]) == 0
    assert json.loads((out / "result.json").read_text())["reference"]["source"] == "Expert"


def test_files_of_the_users_in_out_are_not_replaced(clip, tmp_path, capsys, monkeypatch):
    """An errors.csv of the user's in --out, with no earlier result there, was replaced
    (and said so only afterwards); now refused before any work."""
    from sportsreg.core import pipeline
    folder, ref = clip

    def no_work(*a, **k):
        raise AssertionError("the registration started")

    monkeypatch.setattr(pipeline, "register", no_work)
    monkeypatch.setattr(pipeline, "fit_camera", no_work)
    out = tmp_path / "mine"
    out.mkdir()
    (out / "errors.csv").write_text("my own table")
    (out / "result.json").write_text('{"schema": "someone.elses/1"}')
    assert _run(_common(folder, ref) + ["--out", out]) == 1
    err = capsys.readouterr().err
    assert "--out holds result.json, errors.csv, not of an earlier sportsreg result" in err
    assert (out / "errors.csv").read_text() == "my own table"
    (out / "result.json").unlink()
    assert _run(_common(folder, ref) + ["--out", out]) == 1
    assert "--out holds errors.csv, not of" in capsys.readouterr().err


def test_a_result_written_over_an_earlier_one_says_so(clip, tmp_path, capsys):
    folder, ref = clip
    out = tmp_path / "out"
    assert _run(_common(folder, ref) + ["--out", out]) == 0
    assert "replacing" not in capsys.readouterr().out
    (out / "errors.png").unlink()
    assert _run(_common(folder, ref) + ["--out", out]) == 0
    assert "(replacing the earlier result.json, errors.csv there)" in capsys.readouterr().out


def test_a_clip_shorter_than_the_move_is_warned_of_only_without_open_ends():
    # a 1.7 s clip of a 3.7 s reference: part of the move, which open ends say
    import warnings
    from sportsreg.commands.register import _warn_durations
    from sportsreg.core.pipeline import Config
    ref = bvh.read_bvh(SAMPLE, scale=0.05644)
    n = int(round(ref.n_frames / ref.fps * 30 / 2.2))
    with pytest.warns(SportsRegWarning, match=r"lasts 3\.7 s at 120 fps, the clip 1\.7 s "
                                              r"at 30 fps: check both rates .* say so with "
                                              r"--open-begin / --open-end"):
        _warn_durations(ref, n, 30.0, Config())
    for open_ends in (dict(open_end=True), dict(open_begin=True)):
        with warnings.catch_warnings():
            warnings.simplefilter("error")
            _warn_durations(ref, n, 30.0, Config(**open_ends))
    # a clip far longer than the move is still a wrong rate, open ends or not
    with pytest.warns(SportsRegWarning, match=r"the clip 8\.2 s at 30 fps: check both "
                                              r"rates[^;]*$"):
        _warn_durations(ref, int(round(ref.n_frames / ref.fps * 30 * 2.2)), 30.0,
                        Config(open_end=True))


def test_a_skeleton_without_known_body_parts_is_named_without_an_option_register_lacks(
        clip, tmp_path, capsys):
    folder, ref = clip
    renamed = tmp_path / "renamed.bvh"
    renamed.write_text(open(ref).read().replace("LeftUpLeg", "LeftThighBone"))
    args = _common(folder, ref)
    args[args.index("--reference") + 1] = renamed
    assert _run(args + ["--out", tmp_path / "o"]) == 1
    err = capsys.readouterr().err
    assert f"{renamed}: not a mocap skeleton whose body parts sportsreg knows" in err
    assert "LeftUpLeg" in err and "part map file" not in err and "Traceback" not in err
    assert not (tmp_path / "o" / "result.json").exists()


def test_frames_stopping_past_the_end_are_warned_of(clip, tmp_path, monkeypatch):
    from sportsreg.core import pipeline
    folder, ref = clip
    seen = {}

    def stop(reference, masks, **k):
        seen["frames"] = len(masks)
        raise AssertionError("stopped here")

    monkeypatch.setattr(pipeline, "register", stop)
    with pytest.warns(SportsRegWarning, match="--frames 5:100: there are 12 masks, so the "
                                              "range ends at 12"):
        with pytest.raises(AssertionError, match="stopped here"):
            _run(_common(folder, ref) + ["--frames", "5:100", "--out", tmp_path / "o"])
    assert seen["frames"] == 7


@pytest.mark.parametrize("content, message", [
    ("{", ":1: not valid JSON"),          # the line named
    ('{"frames": []}', ': no "camera" object in this file'),
    ('{"camera": {"azimuth_deg": 0, "elevation_deg": 0, "scale_px_per_m": 90, '
     '"offset_px": [0, 0]}}', ": the camera has no 'size'"),
    ('{"camera": {"azimuth_deg": NaN, "elevation_deg": 0, "scale_px_per_m": 90, '
     '"offset_px": [0, 0], "size": [160, 120]}}', ": the camera is not usable: camera azimuth"),
    ('{"camera": {"azimuth_deg": 0, "elevation_deg": 0, "scale_px_per_m": "big", '
     '"offset_px": [0, 0], "size": [160, 120]}}',
     ": the camera is not usable: camera scale must be a number, got 'big'"),
    ('{"camera": {"azimuth_deg": 0, "elevation_deg": 400, "scale_px_per_m": 90, '
     '"offset_px": [0, 0], "size": [160, 120]}}',
     ": the camera is not usable: camera elevation must be within -90 and 90 degrees"),
    ('{"camera": {"azimuth_deg": 0, "elevation_deg": 0, "scale_px_per_m": 90, '
     '"offset_px": 5, "size": [160, 120]}}',
     ": the camera is not usable: camera offset must be two finite numbers, got 5"),
    ('{"camera": {"azimuth_deg": 0, "elevation_deg": 0, "scale_px_per_m": 90, '
     '"offset_px": [0, 0], "size": [1e999, 120]}}',     # once an OverflowError
     ": the camera is not usable: camera size must be two whole numbers (width, height) > 0, got [inf, 120]"),
    ('{"camera": {"azimuth_deg": 0, "elevation_deg": 0, "scale_px_per_m": 90, '
     '"offset_px": [0, 0], "size": [160.9, 120]}}',     # once cut to 160 unsaid
     ": the camera is not usable: camera size must be two whole numbers (width, height) > 0, got [160.9, 120]"),
])
def test_a_camera_file_is_told_apart_from_a_bad_camera_in_it(clip, tmp_path, capsys, content,
                                                             message):
    folder, ref = clip
    cam = tmp_path / "cam.json"
    cam.write_text(content)
    args = _common(folder, ref)
    args[args.index("--camera-json") + 1] = cam
    assert _run(args + ["--out", tmp_path / "o"]) == 1
    err = capsys.readouterr().err
    assert f"{cam}{message}" in err and "Traceback" not in err

def test_out_that_is_a_file_is_refused_before_any_work(clip, tmp_path, capsys):
    folder, ref = clip
    (tmp_path / "o").write_text("mine")
    assert _run(_common(folder, ref) + ["--out", tmp_path / "o"]) == 1
    assert "--out must be a folder" in capsys.readouterr().err
    assert (tmp_path / "o").read_text() == "mine"


@pytest.mark.parametrize("option", ["--out", "--background", "--blend", "--camera-json",
                                    "--masks"])
def test_an_empty_path_is_not_taken_as_none_given(clip, tmp_path, capsys, monkeypatch, option):
    folder, ref = clip
    monkeypatch.chdir(tmp_path)            # --out "" had been this folder, after the run
    args = _common(folder, ref) + ["--out", tmp_path / "o"]
    if option in args:
        args[args.index(option) + 1] = ""
    else:
        args += [option, ""]
    assert _run(args) == 1
    assert f"{option} must name a file or folder, got an empty name" in capsys.readouterr().err
    assert list(tmp_path.iterdir()) == []


def test_out_inside_the_masks_folder_is_refused(clip, tmp_path, capsys):
    folder, ref = clip
    before = sorted(os.listdir(folder / "masks"))
    for out in (folder / "masks", folder / "masks" / "result"):
        assert _run(_common(folder, ref) + ["--out", out]) == 1
        assert "--out is inside the --masks folder" in capsys.readouterr().err
    assert sorted(os.listdir(folder / "masks")) == before


def test_a_cut_short_plate_is_refused(clip, video, tmp_path, capsys):
    # libjpeg decodes it grey past the cut: that grey would be read as the person
    folder, ref = clip
    plate = cv2.imread(str(video / "plate.png"))
    cv2.imwrite(str(tmp_path / "plate.jpg"), plate)
    data = (tmp_path / "plate.jpg").read_bytes()
    (tmp_path / "cut.jpg").write_bytes(data[:len(data) // 2])
    args = _common(folder, ref)
    _from_video(args, "--video", video / "clip.avi", "--background", tmp_path / "cut.jpg")
    assert _run(args + ["--out", tmp_path / "o"]) == 1
    assert f"{tmp_path / 'cut.jpg'}: the background plate: cannot read image: the file is cut " \
        "short" in capsys.readouterr().err


def test_a_folder_given_as_background_is_named_so(clip, video, tmp_path, capsys):
    folder, ref = clip
    args = _common(folder, ref)
    _from_video(args, "--video", video / "clip.avi", "--background", tmp_path)
    assert _run(args + ["--out", tmp_path / "o"]) == 1
    assert "--background must name an image file; this is a folder" in capsys.readouterr().err


def test_out_is_made_only_once_the_results_are_written(clip, tmp_path, capsys):
    # a run refused after the options are checked (here: masks that are not there)
    # leaves no empty --out behind, nor the folders it would have made for it
    folder, ref = clip
    args = _common(folder, ref)
    args[args.index("--masks") + 1] = tmp_path / "no_masks"
    assert _run(args + ["--out", tmp_path / "new" / "o"]) == 1
    assert "no_masks" in capsys.readouterr().err
    assert sorted(p.name for p in tmp_path.iterdir()) == []


def test_a_folder_where_a_result_goes_is_named_before_any_work(clip, tmp_path, capsys,
                                                                monkeypatch):
    from sportsreg.core import pipeline
    folder, ref = clip
    (tmp_path / "o" / "errors.png").mkdir(parents=True)
    monkeypatch.setattr(pipeline, "register", lambda *a, **k: pytest.fail("registered"))
    assert _run(_common(folder, ref) + ["--out", tmp_path / "o"]) == 1
    assert f"{tmp_path / 'o'}: --out: errors.png: a folder is in the file's place" \
        in capsys.readouterr().err
    assert [p.name for p in (tmp_path / "o").iterdir()] == ["errors.png"]


def test_an_existing_blend_is_never_replaced(clip, tmp_path, capsys):
    folder, ref = clip
    blend = tmp_path / "mine.blend"
    blend.write_bytes(b"BLENDER-v500 the user's scene")
    assert _run(_common(folder, ref) + ["--out", tmp_path / "o", "--blend", blend]) == 1
    assert "--blend never replaces a .blend" in capsys.readouterr().err
    assert blend.read_bytes() == b"BLENDER-v500 the user's scene"
    assert not (tmp_path / "o" / "result.json").exists()


def test_masks_must_match_the_video_they_come_with(clip, video, tmp_path, capsys):
    folder, ref = clip
    fewer = tmp_path / "masks"
    os.makedirs(fewer)
    for name in sorted(os.listdir(folder / "masks"))[:10]:
        os.link(folder / "masks" / name, fewer / name)
    args = _common(folder, ref)
    args[args.index("--masks") + 1] = fewer
    assert _run(args + ["--video", video / "clip.avi", "--out", tmp_path / "o"]) == 1
    assert f"{fewer}: 10 masks where 12 frames were expected: with --video the masks are " \
        "the video's, one per frame of its 12" in capsys.readouterr().err
    # masks of a cut of the video are not that: --frames picks among the video's
    assert _run(args + ["--video", video / "clip.avi", "--frames", "0:10",
                        "--out", tmp_path / "o"]) == 1
    assert "one per frame of its 12 (--frames 0:10 then picks among them)" in \
        capsys.readouterr().err


def test_video_frames_and_plate_are_checked_against_the_video(clip, video, tmp_path, capsys):
    folder, ref = clip
    args = _common(folder, ref)
    _from_video(args, "--video", video / "clip.avi")
    assert _run(args + ["--frames", "100:130", "--out", tmp_path / "o"]) == 1
    assert "--frames 100:130: the video has 12 frames" in capsys.readouterr().err
    plate = cv2.imread(str(video / "plate.png"))
    cv2.imwrite(str(tmp_path / "big.png"), cv2.resize(plate, None, fx=2, fy=2))
    assert _run(args + ["--background", tmp_path / "big.png", "--out", tmp_path / "o"]) == 1
    err = capsys.readouterr().err
    assert "big.png: the background plate is" in err and "at the video's size" in err
    assert _run(args + ["--background", tmp_path / "none.png", "--out", tmp_path / "o"]) == 1
    assert "none.png: --background: no such file" in capsys.readouterr().err
    assert not (tmp_path / "o" / "result.json").exists()


def test_a_bad_mask_is_named_by_its_video_frame_under_frames(clip, tmp_path, capsys):
    folder, ref = clip
    args = _common(folder, ref)
    args[args.index("--masks") + 1] = _masks_blanked(folder, tmp_path / "masks", "00007.png")
    assert _run(args + ["--frames", "5:12", "--out", tmp_path / "o"]) == 1
    # the file too, every empty frame, and what to do (once only "5 empty frames in all")
    assert (f"{tmp_path / 'masks'}: frame 7 (00007.png): the silhouette is empty, as in 1 of "
            "the 7 frames (7): each mask must show the person; give masks that do, or "
            "register from the video, where frames without the person are left out and "
            "listed") in capsys.readouterr().err


def test_a_clip_longer_than_its_reference_is_refused_up_front(clip, tmp_path, capsys):
    folder, _ = clip
    ref = bvh.read_bvh(SAMPLE, scale=0.05644)
    short = tmp_path / "short.bvh"
    bvh.write_bvh(short, ref.frames(slice(150, 158)), scale=0.05644)   # 8 frames, 12 masks
    assert _run(_common(folder, short) + ["--out", tmp_path / "o"]) == 1
    err = capsys.readouterr().err
    assert "the clip has 12 frames" in err and "reference of 8 frames" in err


def test_a_body_file_shapes_the_registration_and_a_wrong_one_is_named(clip, tmp_path, capsys):
    """sportsreg body fits the capsules to the generated body (Blender); register --body
    scores those, records them, and takes them back from its own result.json."""
    import bpy
    folder, ref = clip
    body_file = tmp_path / "body.json"
    mine = bpy.data.objects.new("mine", None)       # the user's data and selection stay
    bpy.context.scene.collection.objects.link(mine)
    mine.select_set(True)
    bpy.context.view_layer.objects.active = mine
    had = {k: set(getattr(bpy.data, k)) for k in ("objects", "meshes", "armatures", "actions")}
    assert cli.main(["body", "--reference", str(ref), "--reference-scale", "0.05644",
                     "--out", str(body_file)]) == 0
    assert {k: set(getattr(bpy.data, k)) for k in had} == had
    assert mine.select_get() and bpy.context.view_layer.objects.active == mine
    bpy.data.objects.remove(mine)
    assert "21 capsules fitted to the generated body" in capsys.readouterr().out
    shape = json.loads(body_file.read_text())
    assert shape["schema"] == "sportsreg.body/1" and shape["shape"].startswith("mesh ")
    standard = Body.from_skeleton(bvh.read_bvh(ref, scale=0.05644).skeleton)
    radii = np.array([c["radius_m"] for c in shape["capsules"]])
    assert not np.allclose(radii, standard.cap_radius, rtol=0.05)
    out = tmp_path / "out"
    assert _run(_common(folder, ref) + ["--out", out, "--body", body_file]) == 0
    result = json.loads((out / "result.json").read_text())
    assert result["body"] == {k: v for k, v in shape.items() if k not in ("schema", "joints")}
    again = tmp_path / "again"
    assert _run(_common(folder, ref) + ["--out", again, "--body", out / "result.json"]) == 0
    assert json.loads((again / "result.json").read_text())["body"] == result["body"]
    # a body of another part layout, or with a radius that is no body's
    for change, message in ((lambda d: d["capsules"].pop(3),
                             r"--body: .*has 20 capsules, this skeleton's body 21: capsule 4 "
                             r"is of 'head' where this body has 'torso'.*sportsreg body"),
                            (lambda d: d["capsules"][2].update(radius_m=-0.1),
                             r"capsule 2 \(torso\): radius_m must be metres"),
                            (lambda d: d.update(height_m=0.5),   # made for a child of 0.5 m
                             r"made for a skeleton 0.50 m tall, this one is 1.59 m")):
        bad = json.loads(body_file.read_text())
        change(bad)
        wrong = tmp_path / "wrong.json"
        wrong.write_text(json.dumps(bad))
        capsys.readouterr()
        assert _run(_common(folder, ref) + ["--out", tmp_path / "no", "--body", wrong]) == 1
        err = capsys.readouterr().err
        assert "wrong.json" in err and re.search(message, err), err
        assert not (tmp_path / "no").exists()
    # a BVH, a likely guess at what --body takes, is named as not a body file
    assert _run(_common(folder, ref) + ["--out", tmp_path / "no", "--body", ref]) == 1
    assert re.search(r"--body: .*ref.bvh:1: not a body file .*from sportsreg body.* or a "
                     r"result.json", capsys.readouterr().err)


def test_the_body_command_names_a_skeleton_it_has_no_parts_for(tmp_path, capsys):
    stick = tmp_path / "stick.bvh"
    stick.write_text("HIERARCHY\nROOT Base\n{\n OFFSET 0 0 0\n CHANNELS 6 Xposition Yposition "
                     "Zposition Zrotation Xrotation Yrotation\n JOINT Top\n {\n  OFFSET 0 170 0\n"
                     "  CHANNELS 3 Zrotation Xrotation Yrotation\n  End Site\n  {\n   OFFSET 0 "
                     "10 0\n  }\n }\n}\nMOTION\nFrames: 1\nFrame Time: 0.0333\n"
                     + " ".join(["0"] * 9) + "\n")
    out = tmp_path / "body.json"
    assert cli.main(["body", "--reference", str(stick), "--reference-scale", "0.01",
                     "--out", str(out)]) == 1
    err = capsys.readouterr().err
    assert "stick.bvh" in err and "body parts sportsreg knows" in err
    assert "pass a part map" not in err and not out.exists()


def test_the_body_command_refuses_a_skeleton_of_no_persons_size_and_a_file_not_its_own(
        clip, tmp_path, capsys):
    folder, ref = clip
    out = tmp_path / "body.json"
    assert cli.main(["body", "--reference", str(ref), "--reference-scale", "1",
                     "--out", str(out)]) == 1
    assert re.search(r"ref.bvh: at --reference-scale 1 the skeleton is 29.1 m tall, not a "
                     r"person in metres; its height suggests CMU units: --reference-scale "
                     r"0.05644", capsys.readouterr().err)
    mine = tmp_path / "result.json"        # a file of the user's is not replaced
    mine.write_text('{"schema": "sportsreg.result/1"}')
    assert cli.main(["body", "--reference", str(ref), "--reference-scale", "0.05644",
                     "--out", str(mine)]) == 1
    assert "not a body file; it is left as it is" in capsys.readouterr().err
    assert mine.read_text() == '{"schema": "sportsreg.result/1"}'
    assert cli.main(["body", "--reference", str(ref), "--reference-scale", "0.05644",
                     "--out", str(out)]) == 0
    assert cli.main(["body", "--reference", str(ref), "--reference-scale", "0.05644",
                     "--out", str(out)]) == 0        # an earlier body file is replaced
