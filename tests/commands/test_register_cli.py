"""`sportsreg register` from the command line: outputs and bad input (no Blender needed)."""

import json
import os

import cv2
import numpy as np
import pytest

from sportsreg import cli
from sportsreg.core import bvh, silhouette as sil
from sportsreg.core.body import Body
from sportsreg.core.camera import Camera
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


def test_bad_parameter_is_named_and_nothing_is_written(clip, tmp_path, capsys):
    folder, ref = clip
    out = tmp_path / "out"
    assert _run(_common(folder, ref) + ["--out", out, "--beta", "nan"]) == 1
    err = capsys.readouterr().err
    assert "beta" in err
    assert not out.exists() or not os.listdir(out)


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
    assert "320x240" in capsys.readouterr().err


def test_an_empty_mask_names_its_frame(clip, tmp_path, capsys):
    folder, ref = clip
    bad = tmp_path / "masks"
    os.makedirs(bad)
    for name in sorted(os.listdir(folder / "masks")):
        img = cv2.imread(str(folder / "masks" / name), cv2.IMREAD_GRAYSCALE)
        if name == "00003.png":
            img[:] = 0
        cv2.imwrite(str(bad / name), img)
    args = _common(folder, ref)
    args[args.index("--masks") + 1] = bad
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
    i = args.index("--masks")
    args[i:i + 2] = ["--video", video / "clip.avi"]
    if with_plate:
        args += ["--background", video / "plate.png"]
    out = tmp_path / "out"
    assert _run(args + ["--out", out]) == 0
    data = json.loads((out / "result.json").read_text())
    assert len(data["frames"]) + len(data["video"]["lost_frames"]) == 12
    assert data["video"]["source"].endswith("clip.avi")


def test_reference_prior_covers_the_performer(clip):
    """The prior for plate-less segmentation contains the true silhouette (same take)."""
    from sportsreg.commands.register import camera_from_json, reference_prior
    folder, _ = clip
    ref = bvh.read_bvh(SAMPLE, scale=0.05644)
    perf = resample(ref, 30.0).frames(slice(40, 52))
    cam = camera_from_json(folder / "camera.json")
    prior = reference_prior(perf, cam, 12)
    masks = np.stack([cv2.imread(str(folder / "masks" / n), cv2.IMREAD_GRAYSCALE) > 127
                      for n in sorted(os.listdir(folder / "masks"))])
    inside = (prior & masks).sum() / masks.sum()
    assert inside > 0.99 and prior.sum() < 4 * masks.sum()
