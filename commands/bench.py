"""``sportsreg bench``: accuracy and speed, measured on this machine.

``sportsreg bench silhouette`` times the silhouette scoring that stages 2 and 3
spend their time on: part-pose evaluations per second (the vectorised
PartScorer) and full-body d_S evaluations per second (rasterise + d_S), at
320×240, as medians over repeated runs.
"""

import json
import os
import sys
import time

import numpy as np

SAMPLE = os.path.join(os.path.dirname(os.path.dirname(os.path.abspath(__file__))),
                      "data", "sample", "golf_cmu64_01.bvh")


def add_arguments(parser):
    parser.add_argument("suite", nargs="?", default="silhouette", choices=["silhouette"],
                        help="what to measure (default: silhouette)")
    parser.add_argument("--repeat", type=int, default=7, help="timed runs (median is reported)")
    parser.add_argument("--samples", type=int, default=300, help="poses per part per call")
    parser.add_argument("--json", metavar="FILE", help="also write the figures to FILE")


def _median_rate(fn, count, repeat):
    fn()  # warm-up
    times = []
    for _ in range(repeat):
        t = time.perf_counter()
        fn()
        times.append(time.perf_counter() - t)
    return count / float(np.median(times)), float(np.median(times))


def bench_silhouette(*, samples=300, repeat=7, rng=0):
    """-> dict of medians: part-pose and full-body d_S evaluations per second."""
    from ..core import bvh, silhouette as sil
    from ..core.body import Body
    from ..core.camera import Camera

    rng = np.random.default_rng(rng)
    motion = bvh.read_bvh(SAMPLE, scale=0.05644)
    body = Body.from_skeleton(motion.skeleton)
    g, x = motion.forward_kinematics()
    cam = Camera(azimuth=90.0, elevation=5.0, scale=120.0, size=(320, 240)).looking_at(
        x[:, 0].mean(0) + [0, 0, -0.1])
    ends, radius = sil.project_capsules(body, g, x, cam)
    obs = sil.Observation.from_mask(sil.render_mask(ends[200], radius, cam.size))
    scorers, args = [], []
    for p in range(body.n_parts):
        sel = body.cap_part == p
        others = sil.render_mask(ends[100][~sel], radius[~sel], cam.size)
        scorer = sil.PartScorer(radius[sel])
        base = float(np.count_nonzero(others ^ obs.mask))
        poses = ends[100][sel][None] + rng.normal(0, 4, (samples, 1, 2, 2))
        scorers.append(scorer)
        args.append((poses, scorer.maps(obs, others), obs, base))

    def parts():
        for scorer, a in zip(scorers, args):
            scorer.score(*a)

    part_rate, part_t = _median_rate(parts, samples * body.n_parts, repeat)
    frames = rng.integers(0, motion.n_frames, 50)

    def full():
        for t in frames:
            sil.silhouette_distance(sil.render_mask(ends[t], radius, cam.size), obs)

    full_rate, _ = _median_rate(full, len(frames), repeat)
    # the paper's stage 3 setting: 14 parts x 300 samples x 40 iterations
    per_frame = body.n_parts * 300 * 40 / part_rate
    return {"part_pose_evals_per_s": part_rate, "full_body_dS_per_s": full_rate,
            "stage3_paper_seconds_per_frame": per_frame, "size": [320, 240],
            "parts": body.n_parts, "samples": samples, "repeat": repeat}


def run(args):
    figures = bench_silhouette(samples=args.samples, repeat=args.repeat)
    print("silhouette scoring at 320x240 (medians of %d runs)" % figures["repeat"])
    print(f"  part-pose evaluations/s   {figures['part_pose_evals_per_s']:>12,.0f}"
          f"   ({figures['parts']} parts x {figures['samples']} poses per call)")
    print(f"  full-body d_S evals/s     {figures['full_body_dS_per_s']:>12,.0f}"
          "   (rasterise capsules + region + chamfer)")
    print(f"  stage 3 at paper settings {figures['stage3_paper_seconds_per_frame']:>12.3f} s/frame"
          "   (14 parts x 300 samples x 40 iterations, scoring only)")
    if args.json:
        from ..core.io import write_json
        write_json(args.json, figures)
    sys.stdout.flush()
    return 0
