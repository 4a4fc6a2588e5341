"""How the size a video is worked at changes the registration (docs/MEASUREMENTS.md,
"Working size").

    SPORTSREG_SHARED=../shared python tools/working_size.py [--case golf_take_02]
        [--scale 4] [--frames 60] [--sizes 240,480,0]

A bench case's video and plate are enlarged `--scale` times (bicubic, mp4v), then
`sportsreg register` (fast preset, camera estimated, the plate given) runs on the
first `--frames` frames at each `--work-size`. Printed per size: the working size,
the seconds and peak memory of the run, and the mean angle between each bone of the
selected posture and of the true one (result.json's positions against the case's
truth.json), which needs no rotation of either.
"""

import argparse
import json
import os
import resource
import subprocess
import sys
import tempfile
import time

import cv2
import numpy as np

from sportsreg.commands import bench
from sportsreg.core.bvh import read_bvh


def enlarge(folder, out, scale):
    """The case's video.mp4 and background.png, `scale` times larger, into `out`."""
    cap = cv2.VideoCapture(os.path.join(folder, "video.mp4"))
    writer = None
    while True:
        ok, frame = cap.read()
        if not ok:
            break
        big = cv2.resize(frame, None, fx=scale, fy=scale, interpolation=cv2.INTER_CUBIC)
        if writer is None:
            writer = cv2.VideoWriter(os.path.join(out, "video.mp4"),
                                     cv2.VideoWriter_fourcc(*"mp4v"), 30.0, big.shape[1::-1])
        writer.write(big)
    cap.release()
    writer.release()
    plate = cv2.imread(os.path.join(folder, "background.png"))
    cv2.imwrite(os.path.join(out, "background.png"),
                cv2.resize(plate, None, fx=scale, fy=scale, interpolation=cv2.INTER_CUBIC))


def bone_error(result, truth, skeleton):
    """Mean angle (degrees) between the result's bones and the truth's."""
    angles = []
    for f in result["frames"]:
        true = truth["frames"][f["t"]]["positions"]
        for j, name in enumerate(skeleton.names):
            p = skeleton.parents[j]
            if p < 0:
                continue
            a = np.subtract(f["positions"][name], f["positions"][skeleton.names[p]])
            b = np.subtract(true[name], true[skeleton.names[p]])
            na, nb = np.linalg.norm(a), np.linalg.norm(b)
            if min(na, nb) > 1e-4:
                angles.append(np.degrees(np.arccos(np.clip(a @ b / (na * nb), -1.0, 1.0))))
    return float(np.mean(angles))


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--case", default="golf_take_02")
    ap.add_argument("--scale", type=float, default=4.0)
    ap.add_argument("--frames", type=int, default=60)
    ap.add_argument("--sizes", default="240,480,0", help="--work-size values (0: full)")
    args = ap.parse_args()
    case = bench.CASES[args.case]
    folder = bench.prepare_case(case, os.path.join(bench.REPO, "bench_cache"),
                                log=lambda *a: None)
    with open(os.path.join(folder, "truth.json"), encoding="utf-8") as f:
        truth = json.load(f)
    if case.kind != "take":
        raise SystemExit(f"{args.case}: a real take is needed (its truth is its own mocap)")
    ref_file = bench.mocap_path(case.reference[0])
    skeleton = read_bvh(ref_file, scale=case.reference_scale).skeleton
    with tempfile.TemporaryDirectory() as tmp:
        enlarge(folder, tmp, args.scale)
        for size in (int(v) for v in args.sizes.split(",")):
            out = os.path.join(tmp, f"out{size}")
            cmd = [sys.executable, "-m", "sportsreg", "register", "--reference", ref_file,
                   "--reference-scale", str(case.reference_scale), "--video",
                   os.path.join(tmp, "video.mp4"), "--background",
                   os.path.join(tmp, "background.png"), "--frames", f"0:{args.frames}",
                   "--preset", "fast", "--work-size", str(size), "--out", out, "--quiet"]
            t = time.perf_counter()
            before = resource.getrusage(resource.RUSAGE_CHILDREN).ru_maxrss
            subprocess.run(cmd, check=True, stdout=subprocess.DEVNULL)
            seconds = time.perf_counter() - t
            peak = resource.getrusage(resource.RUSAGE_CHILDREN).ru_maxrss
            with open(os.path.join(out, "result.json"), encoding="utf-8") as f:
                result = json.load(f)
            w, h = result["video"]["size"]
            print(f"--work-size {size:>4}: {w}x{h}, {seconds:6.1f} s, "
                  f"{max(peak, before) / 1024:5.0f} MB peak (largest run so far), "
                  f"bone error {bone_error(result, truth, skeleton):5.1f} deg")


if __name__ == "__main__":
    main()
