"""core.report: the sportsreg.result/1 dict, and atomic result files."""

import csv
import dataclasses
import json
import os
from pathlib import Path

import cv2
import numpy as np
import pytest

from sportsreg.core import report
from sportsreg.core.candidates import BPParams
from sportsreg.core.errors import InputError
from sportsreg.core.pipeline import Config, register

from mocap import sample_clip  # tests/core/mocap.py


# DESIGN.md, "Result file": the keys of each level
TOP = {"schema", "reference", "video", "camera", "parts", "joints", "boundaries", "frames",
       "summary"}
EXTRA_TOP = {"body"}
REFERENCE = {"source", "frames", "fps"}
VIDEO = {"source", "frames", "fps", "size"}
FRAME = {"t", "reference_frame", "error_deg", "part_error_deg", "positions",
         "reference_positions", "candidates"}
SUMMARY = {"mean_error_deg", "seconds"}
# keys that report.py adds beyond DESIGN.md (documented in result_dict)
EXTRA_VIDEO = {"lost_frames", "at_border_frames", "outside_reference_frames",
               "decoding_stopped_at", "variable_rate_from", "source_size", "rotate",
               "rotation_metadata"}
EXTRA_FRAME = {"occluded_parts", "inside_reference", "part_tilt_deg", "reference_part_tilt_deg"}
EXTRA_SUMMARY = {"part_mean_error_deg"}


@pytest.fixture(scope="module")
def reg():
    ref, masks, cam = sample_clip(slice(200, 233), scale=60.0, size=(100, 130))
    config = Config(preset="fast", bp=BPParams(samples=20, iterations=3, candidates=6),
                    workers=1)
    return register(ref, masks, camera=cam, fps=30.0, config=config, rng=0)


def _is_xyz(v):
    return isinstance(v, list) and len(v) == 3 and all(isinstance(a, float) for a in v)


def test_result_dict_follows_the_schema(reg):
    d = json.loads(json.dumps(report.result_dict(reg, reference_source="golf.bvh",
                                                 video_source="clip.mp4"), allow_nan=False))
    assert set(d) == TOP | EXTRA_TOP
    assert d["body"]["shape"] == "capsules"   # the part map's, not fitted to a mesh
    assert [c["part"] for c in d["body"]["capsules"]] == [reg.body.names[p]
                                                          for p in reg.body.cap_part]
    np.testing.assert_allclose([c["radius_m"] for c in d["body"]["capsules"]],
                               reg.body.cap_radius)
    assert d["schema"] == "sportsreg.result/1"
    assert set(d["reference"]) == REFERENCE
    assert d["reference"] == {"source": "golf.bvh", "frames": reg.reference.n_frames,
                              "fps": pytest.approx(reg.reference.fps)}
    assert isinstance(d["reference"]["frames"], int) and isinstance(d["reference"]["fps"], float)
    assert set(d["video"]) == VIDEO | EXTRA_VIDEO
    n = len(reg.C)
    assert d["video"]["source"] == "clip.mp4" and d["video"]["frames"] == n
    assert isinstance(d["video"]["fps"], float) and d["video"]["fps"] == 30.0
    assert d["video"]["size"] == list(reg.camera.size)
    assert all(isinstance(v, int) for v in d["video"]["size"])
    assert isinstance(d["camera"], dict) and d["camera"]["model"] == "scaled_orthographic"
    joints, parts = list(reg.reference.skeleton.names), list(reg.body.names)
    assert d["joints"] == joints and d["parts"] == parts
    assert set(d["boundaries"]) == {"reference", "performer"}
    for v in d["boundaries"].values():
        assert isinstance(v, list) and all(isinstance(b, int) for b in v)
    assert d["boundaries"]["performer"] == [int(b) for b in reg.boundaries_video]
    assert len(d["frames"]) == n
    for t, f in enumerate(d["frames"]):
        assert set(f) == FRAME | EXTRA_FRAME
        assert f["t"] == t and isinstance(f["t"], int)
        assert f["reference_frame"] == int(reg.C[t]) and isinstance(f["reference_frame"], int)
        assert isinstance(f["error_deg"], float)
        assert f["error_deg"] == pytest.approx(reg.error_deg[t])
        assert list(f["part_error_deg"]) == parts
        assert all(isinstance(v, float) for v in f["part_error_deg"].values())
        # every joint of the reference, in metres
        for key, want in (("positions", reg.positions[t]),
                          ("reference_positions", reg.reference_positions[t])):
            assert list(f[key]) == joints
            assert all(_is_xyz(v) for v in f[key].values())
            np.testing.assert_allclose([f[key][j] for j in joints], want, atol=1e-6)
        assert isinstance(f["candidates"], int)
        assert f["candidates"] == int(reg.cand_valid[t].sum()) >= 1
    assert set(d["summary"]) == SUMMARY | EXTRA_SUMMARY
    assert d["summary"]["mean_error_deg"] == pytest.approx(np.mean(reg.error_deg))
    assert all(isinstance(v, float) for v in d["summary"]["seconds"].values())


def test_part_tilts_are_the_performers_and_the_experts(reg):
    d = report.result_dict(reg)
    parts = list(reg.body.names)
    for key, rotations in (("part_tilt_deg", reg.part_rotations),
                           ("reference_part_tilt_deg", reg.reference_part_rotations)):
        got = np.array([[f[key][p] for p in parts] for f in d["frames"]])
        np.testing.assert_allclose(got, reg.body.tilt_deg(rotations), atol=1e-3)
    arrays = report.result_arrays(d, d["joints"])
    np.testing.assert_allclose(arrays["part_tilt"], reg.body.tilt_deg(reg.part_rotations),
                               atol=1e-3)


def test_criteria_add_a_domain_error_to_each_frame_and_the_summary(tmp_path, reg):
    from sportsreg.core.criteria import criteria_from_dict, domain_errors
    parts = list(reg.body.names)
    c = criteria_from_dict({"schema": "sportsreg.criteria/1", "name": "upright",
                            "parts": {"torso": {"weight": 4, "tolerance_deg": 1}},
                            "tilt": [{"part": "torso", "range_deg": [0, 5]}]}, parts)
    want = domain_errors(c, reg.part_error_deg, reg.body.tilt_deg(reg.part_rotations))
    d = json.loads(json.dumps(report.result_dict(reg, criteria=c), allow_nan=False))
    got = [f["domain_error_deg"] for f in d["frames"]]
    np.testing.assert_allclose(got, want.total_deg)
    assert want.total_deg.std() > 0          # the frames differ, so the order is checked
    domain = d["summary"]["domain"]
    assert domain["name"] == "upright" and domain["mean_error_deg"] == pytest.approx(np.mean(got))
    assert domain["parts"]["torso"] == {"weight": 4.0, "tolerance_deg": 1.0}
    assert domain["part_mean_excess_deg"]["torso"] == pytest.approx(
        np.maximum(reg.part_error_deg[:, parts.index("torso")] - 1, 0).mean())
    (rule,) = domain["tilt"]
    assert rule["frames_outside"] == int((want.violation_deg[:, 0] > 0).sum())
    report.check_result(d)
    # and without criteria none of it
    plain = report.result_dict(reg)
    assert "domain" not in plain["summary"] and "domain_error_deg" not in plain["frames"][0]
    paths = report.write_report(tmp_path, reg, criteria=c)
    with open(paths["csv"], newline="") as f:
        rows = list(csv.reader(f))
    assert rows[0][:4] == ["t", "reference_frame", "error_deg", "domain_error_deg"]
    np.testing.assert_allclose([float(r[3]) for r in rows[1:]], want.total_deg, atol=1e-3)
    # the plot draws the domain error as a second line
    img = cv2.imread(paths["plot"])
    assert (img == report.DOMAIN_COLOUR).all(-1).sum() > 50
    plain_plot = report.plot_errors(reg.error_deg, reg.boundaries_video)
    assert not (plain_plot == report.DOMAIN_COLOUR).all(-1).any()


@pytest.mark.parametrize("key, value", [("domain_error_deg", "high"),
                                        ("part_tilt_deg", {"torso": None, "pelvis": "x"}),
                                        ("part_tilt_deg", {"torso": 200.0}),
                                        ("reference_part_tilt_deg", [1, 2]),
                                        ("part_error_deg", {"torso": -5.0}),
                                        ("part_error_deg", {"torso": 1e300}),
                                        ("part_error_deg", {"tail": 3.0}),
                                        ("error_deg", -7.0)])
def test_check_result_refuses_bad_tilts_and_domain_errors(reg, key, value):
    d = json.loads(json.dumps(report.result_dict(reg)))
    d["frames"][2][key] = value
    with pytest.raises(InputError, match=f"video frame 2: {key}"):
        report.check_result(d)


@pytest.mark.parametrize("key, value", [("lost_frames", [3, -1]), ("lost_frames", 4),
                                        ("at_border_frames", [1.5]),
                                        ("lost_frames", [True])])
def test_check_result_refuses_frame_lists_that_are_not_frames(reg, key, value):
    d = json.loads(json.dumps(report.result_dict(reg)))
    d["video"][key] = value
    with pytest.raises(InputError, match=f"video.{key} must be a list of whole frame numbers"):
        report.check_result(d)
    d["video"][key] = [5, 2]     # unsorted is fine: the add-on sorts them
    report.check_result(d)


@pytest.mark.parametrize("domain, words", [([1, 2], "'domain' must be an object"),
                                           ({"name": "", "mean_error_deg": 1.0},
                                            "summary.domain.name"),
                                           ({"name": "Taichi", "mean_error_deg": "low"},
                                            "summary.domain.mean_error_deg")])
def test_check_result_refuses_a_bad_domain_summary(reg, domain, words):
    d = json.loads(json.dumps(report.result_dict(reg)))
    d["summary"]["domain"] = domain
    with pytest.raises(InputError, match=words):
        report.check_result(d)


@pytest.mark.parametrize("body, words", [("x", "body: .*a 'capsules' list"),
                                         ({"capsules": [{"part": "tail", "radius_m": 0.1}]},
                                          r"body: capsules of parts the result does not "
                                          r"have: \['tail'\]"),
                                         ({"capsules": [{"part": "torso"}]},
                                          r"body: capsule 0 \(torso\) has no radius_m")])
def test_check_result_refuses_a_bad_body(reg, body, words):
    d = json.loads(json.dumps(report.result_dict(reg)))
    report.check_result(d)
    d["body"] = body
    with pytest.raises(InputError, match=words):
        report.check_result(d)
    del d["body"]                 # a result from before the body was recorded
    report.check_result(d)


def test_criteria_for_other_parts_are_refused(reg):
    from sportsreg.core.criteria import criteria_from_dict
    parts = list(reg.body.names)
    other = criteria_from_dict({"schema": "sportsreg.criteria/1"}, parts[::-1])
    with pytest.raises(ValueError, match="the criteria were read for the parts"):
        report.result_dict(reg, criteria=other)


def test_result_dict_with_lost_frames(reg):
    n = len(reg.C)
    index = np.r_[0, np.arange(2, n + 1)]        # video frame 1 was lost
    d = report.result_dict(reg, frame_index=index, lost_frames=[1], border_frames=[3, 4],
                           video_notes={"decoding_stopped_at": n + 1,
                                        "variable_rate_from": 7,
                                        "source_size": (640, 520), "rotate": 90,
                                        "rotation_metadata": 270})
    assert d["video"]["frames"] == n + 1 and d["video"]["lost_frames"] == [1]
    assert d["video"]["at_border_frames"] == [3, 4]
    assert d["video"]["decoding_stopped_at"] == n + 1 and d["video"]["variable_rate_from"] == 7
    assert d["video"]["source_size"] == [640, 520] and d["video"]["rotate"] == 90
    assert d["video"]["rotation_metadata"] == 270
    plain = report.result_dict(reg)["video"]
    assert plain["decoding_stopped_at"] is None and plain["rotate"] == 0
    assert plain["rotation_metadata"] is None                  # masks: images, not known
    assert plain["variable_rate_from"] is None
    assert plain["source_size"] == plain["size"]
    with pytest.raises(ValueError, match="unknown video notes"):
        report.result_dict(reg, video_notes={"stoped_at": 3})
    assert [f["t"] for f in d["frames"]] == index.tolist()


def _listing(folder):
    return sorted(os.listdir(folder))


def test_write_report(tmp_path, reg):
    out = tmp_path / "run"
    paths = report.write_report(out, reg, reference_source="golf.bvh")
    assert _listing(out) == ["errors.csv", "errors.png", "result.json"]
    assert paths == {"result": str(out / "result.json"), "csv": str(out / "errors.csv"),
                     "plot": str(out / "errors.png")}
    d = json.loads((out / "result.json").read_text())
    assert d["schema"] == "sportsreg.result/1" and len(d["frames"]) == len(reg.C)
    rows = list(csv.reader((out / "errors.csv").open()))
    assert rows[0] == ["t", "reference_frame", "error_deg"] + list(reg.body.names)
    assert len(rows) == len(reg.C) + 1
    assert float(rows[1][2]) == pytest.approx(reg.error_deg[0], abs=1e-3)
    img = cv2.imread(str(out / "errors.png"))
    assert img is not None and img.shape == (300, 800, 3)


def test_failed_json_leaves_the_old_result(tmp_path, reg):
    report.write_report(tmp_path, reg)
    before = (tmp_path / "result.json").read_bytes()
    # a NaN position makes json.dump fail part way through result.json
    positions = reg.positions.copy()
    positions[-1, 3, 0] = np.nan
    bad = dataclasses.replace(reg, positions=positions)
    with pytest.raises(ValueError):
        report.write_report(tmp_path, bad)
    assert (tmp_path / "result.json").read_bytes() == before
    assert _listing(tmp_path) == ["errors.csv", "errors.png", "result.json"]


def _contents(folder):
    return {p: (folder / p).read_bytes() for p in _listing(folder)}


def test_failed_plot_leaves_the_old_set(tmp_path, reg, monkeypatch):
    report.write_report(tmp_path, reg)
    before = _contents(tmp_path)

    def broken_imwrite(path, img):          # writes part of a file, then fails
        Path(path).write_bytes(b"\x89PNG partial")
        return False

    monkeypatch.setattr(report.cv2, "imwrite", broken_imwrite)
    with pytest.raises(InputError, match="errors.png"):
        report.write_report(tmp_path, reg, reference_source="other.bvh")
    # the CSV, written before the plot, is not replaced either: the set stays one run's
    assert _contents(tmp_path) == before


def test_failed_rename_leaves_no_temporary_file(tmp_path, reg, monkeypatch):
    report.write_report(tmp_path, reg)
    real, calls = os.replace, []

    def replace(a, b):                      # the second rename fails (errors.png a folder)
        calls.append(b)
        if len(calls) == 2:
            raise IsADirectoryError(21, "Is a directory", b)
        real(a, b)

    monkeypatch.setattr(os, "replace", replace)
    with pytest.raises(InputError, match="Is a directory"):
        report.write_report(tmp_path, reg)
    assert _listing(tmp_path) == ["errors.csv", "errors.png", "result.json"]


def test_result_files_get_the_umask_mode(tmp_path, reg):
    old = os.umask(0o022)
    try:
        report.write_report(tmp_path, reg)
    finally:
        os.umask(old)
    assert {oct((tmp_path / p).stat().st_mode & 0o777) for p in _listing(tmp_path)} == {"0o644"}


def test_unwritable_folder_is_named(tmp_path, reg):
    (tmp_path / "file").write_text("not a folder")
    with pytest.raises(InputError, match=r"file/out: cannot write the results there"):
        report.write_report(tmp_path / "file" / "out", reg)


def test_plot_errors_marks_boundaries():
    img = report.plot_errors(np.linspace(0, 20, 30), [0, 10, 29], size=(400, 200))
    assert img.shape == (200, 400, 3) and img.dtype == np.uint8
    # a boundary line in the boundary colour at frame 10's x
    x = int(round(50 + (400 - 50 - 15) * 10 / 29))
    col = img[60:140, x]
    assert np.any(np.all(col == (180, 120, 0), axis=-1))


def test_plot_errors_puts_frames_at_their_video_numbers():
    # a clip registered from video frame 10 (--frames 10:40), lost frames 20-24 left out
    frames = np.r_[10:20, 25:40]
    err = np.full(len(frames), 5.0)
    img = report.plot_errors(err, [0, 12, len(frames) - 1], size=(400, 200), frames=frames)

    def x_of(t):
        return int(round(50 + (400 - 50 - 15) * (t - 10) / (39 - 10)))
    blue = np.all(img == (180, 120, 0), axis=-1)
    # boundary index 12 is video frame 27, not 12 (nor 22, its place counting the gap)
    assert blue[60:140, x_of(27)].any()
    assert not blue[60:140, x_of(22)].any() and not blue[60:140, x_of(12)].any()
    # the error line is drawn over frames 10-19 and 25-39 and broken over the lost ones
    red = (img[..., 2] > 150) & (img[..., 0] < 100)
    assert red[:, x_of(15)].any() and red[:, x_of(30)].any()
    assert not red[:, x_of(21):x_of(24)].any()
    with pytest.raises(InputError, match="frames must give one number per error"):
        report.plot_errors(err, [], frames=frames[:-1])
    # a frame without a value breaks the line there too, and nothing else fails
    err[3] = np.nan
    red = report.plot_errors(err, [], size=(400, 200), frames=frames, reverse=err)
    red = (red[..., 2] > 150) & (red[..., 0] < 100)
    assert red[:, x_of(11)].any() and not red[:, x_of(13)].any()
    assert report.plot_errors(np.full(3, np.nan), []).shape == (300, 800, 3)


@pytest.mark.parametrize("peak", [np.nan, 4.0, 9.0, 35.0, 90.0, 250.0, 700.0])
def test_plot_errors_axis_has_three_to_eight_ticks(peak):
    # a clip whose performer was lost everywhere plots no error: its axis still reads
    img = report.plot_errors(np.full(20, peak), [], size=(400, 200))
    tick = np.all(img[15:165, 47] == 0, axis=-1)     # the ticks left of the frame
    n = int(np.count_nonzero(tick[1:] & ~tick[:-1]) + tick[0])
    assert 3 <= n <= 8, n


def test_csv_rows_name_video_frames_like_the_json(tmp_path, reg):
    # frames left out (performer lost) shift the registered frames' video numbers;
    # errors.csv must use the same frame numbers as result.json
    n = len(reg.C)
    index = np.arange(n) * 2 + 5
    report.write_report(tmp_path, reg, frame_index=index, lost_frames=[6, 8])
    d = json.loads((tmp_path / "result.json").read_text())
    rows = list(csv.reader((tmp_path / "errors.csv").open()))[1:]
    assert [int(r[0]) for r in rows] == [f["t"] for f in d["frames"]] == index.tolist()
    assert [int(r[1]) for r in rows] == [f["reference_frame"] for f in d["frames"]]


def test_a_folder_in_a_files_place_leaves_the_old_set_whole(tmp_path, reg):
    """errors.png a folder: no file of the set is replaced (the CSV, renamed
    first, would otherwise be the new run's beside the old result.json), and
    the message names the file in the way."""
    report.write_report(tmp_path, reg)
    (tmp_path / "errors.png").unlink()
    (tmp_path / "errors.png").mkdir()
    before = {p: (tmp_path / p).read_bytes() for p in ("errors.csv", "result.json")}
    with pytest.raises(InputError, match="errors.png.*folder is in the file's place"):
        report.write_report(tmp_path, reg, reference_source="other.bvh")
    assert {p: (tmp_path / p).read_bytes() for p in ("errors.csv", "result.json")} == before
    assert _listing(tmp_path) == ["errors.csv", "errors.png", "result.json"]


def test_output_folder_problem_leaves_no_trace(tmp_path):
    from sportsreg.core.io import output_folder_problem
    assert output_folder_problem(tmp_path / "a" / "b", report.RESULT_FILES.values()) is None
    assert list(tmp_path.iterdir()) == []          # proven by writing there, then undone
    (tmp_path / "file").write_text("mine")
    assert output_folder_problem(tmp_path / "file") == \
        "cannot make the folder: a file is in its place"
    assert output_folder_problem(tmp_path / "file" / "out").startswith("cannot make the folder")
    (tmp_path / "o" / "errors.png").mkdir(parents=True)
    (tmp_path / "o" / "mine.txt").write_text("mine")
    assert output_folder_problem(tmp_path / "o", report.RESULT_FILES.values()) \
        == "errors.png: a folder is in the file's place"
    assert sorted(p.name for p in (tmp_path / "o").iterdir()) == ["errors.png", "mine.txt"]
    assert (tmp_path / "file").read_text() == "mine"


def test_an_output_file_is_checked_as_a_file_of_the_users(tmp_path):
    from sportsreg.core.io import check_output_file
    mine = tmp_path / "mine.json"
    mine.write_text("mine")
    with pytest.raises(InputError, match="--csv is an input of this command"):
        check_output_file(mine, "--csv", inputs=(tmp_path / "other.json", mine))
    (tmp_path / "link.csv").symlink_to(mine)
    os.mkfifo(tmp_path / "pipe.csv")
    for name, kind in (("link.csv", "symbolic link"), ("pipe.csv", "device, pipe or socket")):
        with pytest.raises(InputError, match=f"--csv must name a plain file; this is a .*{kind}"):
            check_output_file(tmp_path / name, "--csv")
    # its folder is made when the file is written, not by the check
    assert check_output_file(tmp_path / "new" / "x.csv", "--csv") == str(tmp_path / "new" / "x.csv")
    assert not (tmp_path / "new").exists()
    assert mine.read_text() == "mine" and os.path.islink(tmp_path / "link.csv")


def test_an_atomic_write_names_the_file_not_its_temporary(tmp_path, monkeypatch):
    from sportsreg.core import io
    def full(tmp, path):
        raise OSError(28, "No space left on device", tmp)
    monkeypatch.setattr(io.os, "replace", full)
    with pytest.raises(OSError) as e:
        io.write_json(tmp_path / "sub" / "deeper" / "x.json", {"a": 1})
    assert e.value.filename == str(tmp_path / "sub" / "deeper" / "x.json")
    assert os.listdir(tmp_path) == []          # the folder made for the write is gone again
