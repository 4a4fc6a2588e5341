"""``sportsreg synth`` end to end on a short piece of a real take."""

import json

import cv2
import numpy as np
import pytest

from sportsreg.cli import main
from sportsreg.core.camera import Camera
from sportsreg.core.synth import read_truth
from sportsreg.core.video import read_masks

N = 20


@pytest.fixture(scope="module")
def golf(mocap_dir):
    path = mocap_dir / "golf_cmu64_01.bvh"
    if not path.is_file():
        pytest.skip(f"{path} is missing")
    return path


def _check_output(out, n, size):
    for name in ("video.mp4", "background.png", "truth.json", "performer.bvh"):
        assert (out / name).is_file(), name
    masks = read_masks(out / "masks", size=size)
    cap = cv2.VideoCapture(str(out / "video.mp4"))
    frames = 0
    while cap.read()[0]:
        frames += 1
    cap.release()
    truth, pos, warp = read_truth(out / "truth.json")
    assert len(masks) == frames == len(truth["frames"]) == n
    assert [p.name for p in out.parent.iterdir() if p.name.startswith(f".{out.name}.tmp")] == []
    # every mask holds a body well inside the image (the camera frames it)
    w, h = size
    for m in masks:
        ys, xs = np.nonzero(m)
        assert 0.01 * w * h < len(xs) < 0.5 * w * h
        assert xs.min() > 0 and xs.max() < w - 1 and ys.min() > 0 and ys.max() < h - 1
    # the true joints, projected with core's camera, fall on the rendered body
    cam = Camera.from_dict(truth["camera"])
    uv = np.round(cam.project(pos)).astype(int)
    assert uv[..., 0].min() >= 0 and uv[..., 0].max() < w
    assert uv[..., 1].min() >= 0 and uv[..., 1].max() < h
    t = np.arange(n)[:, None]
    hit = masks[t, uv[..., 1], uv[..., 0]]
    assert hit.mean() > 0.9, hit.mean(axis=0)
    return truth, pos, warp, masks


def test_synth_performer_take(golf, tmp_path):
    out = tmp_path / "clip"
    rc = main(["synth", "--performer", str(golf), "--frames", str(N), "--fps", "30",
               "--size", "160x120", "--out", str(out)])
    assert rc == 0
    truth, pos, warp, masks = _check_output(out, N, (160, 120))
    np.testing.assert_allclose(warp, np.arange(N) * 4.0)  # 120 fps take at 30 fps
    assert truth["video"]["fps"] == 30
    # the clean plate is what the video shows where there is no body
    bg = cv2.cvtColor(cv2.imread(str(out / "background.png")), cv2.COLOR_BGR2RGB)
    cap = cv2.VideoCapture(str(out / "video.mp4"))
    frame = cv2.cvtColor(cap.read()[1], cv2.COLOR_BGR2RGB)
    cap.release()
    away = cv2.dilate(masks[0].astype(np.uint8), np.ones((7, 7), np.uint8)) == 0
    diff = np.abs(frame.astype(int) - bg)
    assert diff[away].mean() < 8 and diff[masks[0]].mean() > 20


def test_synth_reference_with_warp_and_coaching(golf, tmp_path):
    out = tmp_path / "warped"
    rc = main(["synth", "--reference", str(golf), "--warp-seed", "7", "--frames", "12",
               "--coach-joints", "RightArm,RightForeArm", "--boundaries", "0,20,40",
               "--size", "96x96", "--out", str(out)])
    assert rc == 0
    truth, pos, warp, _ = _check_output(out, 12, (96, 96))
    assert np.all(np.diff(warp) > 0) and warp[0] == 0
    assert truth["deviation"]["coach_joints"] == ["RightArm", "RightForeArm"]
    assert truth["boundaries"]["reference"] == [0, 20, 40]
    assert truth["boundaries"]["performer"] == sorted(truth["boundaries"]["performer"])
    # the existing folder is refused without --force, and replaced with it
    assert main(["synth", "--performer", str(golf), "--frames", "3", "--size", "64x64",
                 "--out", str(out)]) == 1
    assert json.loads((out / "truth.json").read_text())["video"]["frames"] == 12
    assert main(["synth", "--performer", str(golf), "--frames", "3", "--size", "64x64",
                 "--out", str(out), "--force"]) == 0
    assert json.loads((out / "truth.json").read_text())["video"]["frames"] == 3


def test_failing_synth_leaves_no_output(golf, tmp_path, capsys):
    out = tmp_path / "bad"
    rc = main(["synth", "--reference", str(golf), "--warp-seed", "1",
               "--coach-joints", "RightArm,RightElbow", "--out", str(out)])
    assert rc == 1
    assert "'RightElbow'" in capsys.readouterr().err
    assert list(tmp_path.iterdir()) == []

    one = tmp_path / "one_frame.bvh"
    text = golf.read_text().splitlines()
    k = text.index("MOTION")
    one.write_text("\n".join(text[:k] + ["MOTION", "Frames: 1", text[k + 2], text[k + 3]]) + "\n")
    assert main(["synth", "--performer", str(one), "--out", str(out)]) == 1
    assert "one_frame.bvh" in capsys.readouterr().err
    assert sorted(p.name for p in tmp_path.iterdir()) == ["one_frame.bvh"]

    # more frames than the take makes is named, not quietly cut to what there is
    assert main(["synth", "--performer", str(golf), "--frames", "100000",
                 "--out", str(out)]) == 1
    assert "--frames 100000: the take makes only" in capsys.readouterr().err
    assert sorted(p.name for p in tmp_path.iterdir()) == ["one_frame.bvh"]

    blocker = tmp_path / "a_file"
    blocker.write_text("not a folder")
    assert main(["synth", "--performer", str(golf), "--out", str(blocker / "clip")]) == 1
    assert str(blocker) in capsys.readouterr().err
    assert sorted(p.name for p in tmp_path.iterdir()) == ["a_file", "one_frame.bvh"]


def test_synth_module_imports_bpy_only_inside_run():
    import ast
    import inspect
    import sportsreg.sportsreg_addon.synth as mod
    tree = ast.parse(inspect.getsource(mod))
    top = [n for n in tree.body if isinstance(n, (ast.Import, ast.ImportFrom))]
    names = [a.name for n in top for a in n.names] + [n.module or "" for n in top
                                                     if isinstance(n, ast.ImportFrom)]
    assert not [n for n in names if n.split(".")[0] in ("bpy", "mathutils", "addon_utils")]
    assert not [n for n in top if isinstance(n, ast.ImportFrom) and n.level and
                n.module in ("blender_io", "render")]


def test_synth_arguments_build_without_bpy():
    # the CLI imports the command module to build its parser; that must not need bpy
    import subprocess
    import sys
    code = ("import sys; sys.modules['bpy'] = None\n"
            "from sportsreg.cli import _parser\n"
            "p = _parser(['synth'])\n"
            "a = p.parse_args(['synth', '--performer', 'x.bvh', '--out', 'o'])\n"
            "assert a.fps == 30 and a.size == '320x240'\n"
            "import sportsreg.sportsreg_addon.synth as s\n"
            "assert 'bpy' not in [m for m in sys.modules if sys.modules[m] is not None]\n")
    res = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True)
    assert res.returncode == 0, res.stderr


@pytest.mark.parametrize("az,el", [(0, 0), (30, 5), (-100, 40)])
def test_frame_camera_fits_points_with_margin(az, el):
    from sportsreg.sportsreg_addon.synth import frame_camera
    rng = np.random.default_rng(0)
    pts = rng.normal(size=(50, 3)) * [0.3, 0.8, 0.5] + [2.0, -1.0, 1.0]
    cam = frame_camera(pts, azimuth=az, elevation=el, size=(160, 120), margin=0.1, pad=0.0)
    uv = cam.project(pts)
    lo, hi = uv.min(0), uv.max(0)
    # the image spans [-0.5, W - 0.5]: 10 % of 160 px = 16 px free on each side
    assert np.all(lo >= [15.5 - 1e-6, 11.5 - 1e-6]) and np.all(hi <= [143.5 + 1e-6, 107.5 + 1e-6])
    # tight along one axis, centred on both
    assert np.isclose(hi[0] - lo[0], 128) or np.isclose(hi[1] - lo[1], 96)
    np.testing.assert_allclose((lo + hi) / 2, [79.5, 59.5], atol=1e-6)
