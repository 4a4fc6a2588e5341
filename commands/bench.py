"""``sportsreg bench``: accuracy and speed, measured on this machine.

``sportsreg bench silhouette`` (the default) times the silhouette scoring that
stages 2 and 3 spend their time on: part-pose evaluations per second (the
vectorised PartScorer) and full-body d_S evaluations per second (rasterise +
d_S), at 320×240, as medians over repeated runs.

``sportsreg bench registration`` (or ``--quick``, ``--case NAME``) runs the
whole pipeline on a fixed suite of cases rendered once by ``sportsreg synth``
and cached (``--cache``, default ``<repo>/bench_cache``, one folder per case
named by a hash of its parameters), and prints per case the paper's measures
(§8.2 best-candidate posture error, Table 1 2-D joint error, Table 2 boundary
error) plus the selected candidate's error, the computed-vs-true error, the
C error, speed per stage, and two baselines (plain DTW on silhouette
features for C; the reference posture itself, "no articulation", for the
posture). All figures also go to bench.json (``--json``), which keeps every case's
latest figures: a run adds its cases', a case run again replacing its own.

The other suites measure one stage alone on the same cases: ``segmentation``
(IoU of the performer segmented from the RGB video), ``camera`` (stage 1's
camera against the true one), ``candidates`` (stage 3 under the paper's §8.2
protocol) and ``reverse`` (§8.4: stage 3 run backwards in time).
"""

import contextlib
import dataclasses
import hashlib
import json
import math
import os
import sys
import time
from dataclasses import dataclass

import numpy as np

REPO = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
SAMPLE = os.path.join(REPO, "data", "sample", "golf_cmu64_01.bvh")


def add_arguments(parser):
    parser.add_argument("suite", nargs="?", default=None,
                        choices=["silhouette", "registration", "segmentation", "camera",
                                 "reverse", "candidates", "workbench", "order"],
                        help="what to measure (default: silhouette; registration with "
                        "--quick or --case)")
    parser.add_argument("--repeat", type=int, default=7,
                        help="silhouette: timed runs (median is reported)")
    parser.add_argument("--samples", type=int, default=300,
                        help="silhouette: poses per part per call")
    parser.add_argument("--json", metavar="FILE", help="also write the figures to FILE "
                        "(registration: default <cache>/bench.json, to which each run adds "
                        "its cases' figures, a case run again replacing its own)")
    reg = parser.add_argument_group("registration suite")
    reg.add_argument("--quick", action="store_true",
                     help=f"only the quick case(s) ({', '.join(QUICK)}): about a minute")
    reg.add_argument("--case", action="append", metavar="NAME",
                     help="run this case (repeatable); cases: " + ", ".join(CASES))
    reg.add_argument("--preset", choices=["paper", "fast"],
                     help="stage 3 preset for every case (default: each case's own)")
    reg.add_argument("--frames", type=int, metavar="N",
                     help="register only the first N video frames of each case (N >= 2; "
                     "all of a case that has fewer; the reference is cut where the true C "
                     "of frame N-1 lies)")
    reg.add_argument("--cache", metavar="DIR", default=os.path.join(REPO, "bench_cache"),
                     help="folder of rendered cases (default <repo>/bench_cache)")
    reg.add_argument("--seed", type=int, default=0, help="seed of the registration")
    reg.add_argument("--list", action="store_true",
                     help="list the suite's cases (* those the run would take) and exit")
    reg.add_argument("--source", choices=["masks", "video", "video-noplate", "core"],
                     default="masks",
                     help="silhouettes from the true masks (default), segmented from the "
                     "RGB video with / without the clean plate, or the truth drawn by core's "
                     "capsule body (which stages 1-3 score by: what is left is not the body "
                     "model's)")
    reg.add_argument("--estimate-camera", action="store_true",
                     help="estimate the camera (stage 1) instead of giving the true one")
    reg.add_argument("--body-shape", choices=["standard", "mesh"], default="standard",
                     help="the capsules the registration scores: the standard ones "
                     "(default), or fitted to the body mesh the case's performer was "
                     "rendered with (sportsreg body over its skeleton; as the add-on fits "
                     "them to a reference armature's mesh). With the true masks and camera")
    reg.add_argument("--descent", type=int, default=0, metavar="N",
                     help="candidates: also take each frame's first candidate N greedy "
                     "steps down the exact d_S, to see what the objective prefers")
    order = parser.add_argument_group("order suite (skipped and repeated segments)")
    order.add_argument("--jump-weight", type=float, default=None, metavar="F",
                       help="what a jump between segments costs (default: register's, "
                       "Config.jump_weight)")
    order.add_argument("--max-jump", type=int, default=None, metavar="N",
                       help="how many segments a skip may leave out or a repeat go back "
                       "(default: register's, Config.max_jump)")
    order.add_argument("--register", action="store_true",
                       help="also register one segment's repeat and skip, with and without "
                       "--free-order, against the truth (with --estimate-camera, under stage "
                       "1's camera)")
    parser.add_argument("--workers", type=int, default=2,
                        help="silhouette: processes scoring at once (default 2, at most 4 "
                             "per core; the registration suites use every core)")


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


# the options each suite reads besides --json; any other given is refused (_check_options)
_CASE_OPTIONS = ("--case", "--cache", "--list")
SUITE_OPTIONS = {
    "silhouette": ("--repeat", "--samples", "--workers"),
    "workbench": (),
    "registration": _CASE_OPTIONS + ("--quick", "--preset", "--frames", "--seed", "--source",
                                     "--estimate-camera", "--body-shape"),
    "segmentation": _CASE_OPTIONS,
    "camera": _CASE_OPTIONS + ("--seed", "--source"),
    "reverse": _CASE_OPTIONS + ("--preset", "--frames", "--seed"),
    "candidates": _CASE_OPTIONS + ("--preset", "--frames", "--seed", "--source", "--descent"),
    "order": _CASE_OPTIONS + ("--seed", "--estimate-camera", "--register", "--jump-weight",
                              "--max-jump"),
}
# the --source values of the suites that take one (None: every choice)
SUITE_SOURCES = {"registration": None, "camera": None, "candidates": ("masks", "core")}


def suite_of(args):
    """The suite a bench command runs: its name, or registration for a bare --quick,
    --case or --list, else silhouette."""
    if args.suite:
        return args.suite
    return "registration" if args.quick or args.case or args.list else "silhouette"


def _given(args):
    """{option: value} of the bench options whose value is not their default (what the
    command line gave, as far as it can be told)."""
    import argparse
    parser = argparse.ArgumentParser()
    add_arguments(parser)
    return {a.option_strings[-1]: getattr(args, a.dest) for a in parser._actions
            if a.option_strings and a.dest != "help"
            and getattr(args, a.dest, a.default) != a.default}


def suite_cases(suite, args):
    """The case names `suite` runs with these options (--case, --quick or its own), checked:
    InputError for a name that is not a case, or that the suite cannot run."""
    if args.case:
        names = list(args.case)
    elif suite == "order":
        from .bench_order import ORDER_CASES
        names = list(ORDER_CASES)
    else:
        names = list(QUICK if args.quick else DEFAULT_CASES[suite])
    check_case_names(names)
    if suite == "candidates":
        for name in names:
            _check_synthetic(CASES[name])
    return names


def _listable(suite):
    """The cases `suite` can run, in CASES' order."""
    if suite == "candidates":
        return [n for n, c in CASES.items() if c.kind in ("warp", "long")]
    return list(CASES)


def _check_cache(cache, names, *, writes):
    """--cache before any work: a folder, or one that can be made; written to when a case
    must be rendered or (`writes`) bench.json goes there -> its absolute path."""
    from ..core.errors import InputError
    from ..core.io import output_folder_problem
    path = os.path.abspath(os.fspath(cache))
    if os.path.exists(path) and not os.path.isdir(path):
        raise InputError("--cache must be a folder; this is a file", source=path)
    rendered = all(os.path.isfile(os.path.join(path, f"{n}-{CASES[n].key()}", "case.json"))
                   for n in names)
    if writes or not rendered:
        problem = output_folder_problem(path, ("bench.json",) if writes else ())
        if problem:
            raise InputError(f"--cache: {problem}", source=path)
    elif not os.access(path, os.R_OK | os.X_OK):
        raise InputError("--cache: the folder cannot be read", source=path)
    return path


def _check_options(args):
    """Bad numbers, options the suite does not use, unknown cases, and a --json or
    --cache that cannot be written, before any measuring: InputError naming the option."""
    from ..core.errors import InputError
    from ..core.io import check_output_file
    from ..core.pipeline import max_workers
    suite = suite_of(args)
    given = _given(args)
    unused = [o for o in given if o != "--json" and o not in SUITE_OPTIONS[suite]]
    if unused:
        how = (" (the suite when none is named, but for --quick, --case or --list)"
               if args.suite is None and suite == "silhouette" else "")
        raise InputError(f"bench {suite}{how} does not use {', '.join(unused)}; it takes "
                         f"{', '.join(SUITE_OPTIONS[suite] + ('--json',))}")
    sources = SUITE_SOURCES.get(suite)
    if "--source" in given and sources is not None and args.source not in sources:
        raise InputError(f"--source must be {' or '.join(sources)} for bench {suite}, got "
                         f"{args.source}")
    if args.quick and args.case:
        raise InputError("--quick runs the quick case(s) and --case the cases named; give "
                         "one of them")
    for option, value, low in (("--repeat", args.repeat, 1), ("--samples", args.samples, 1),
                               ("--workers", args.workers, 1), ("--descent", args.descent, 0)):
        if value < low:
            raise InputError(f"{option} must be a whole number >= {low}, got {value}")
    if args.workers > max_workers():
        raise InputError(f"--workers must be at most {max_workers()} (4 per core on this "
                         f"machine), got {args.workers}")
    if args.frames is not None and args.frames < 2:
        # (a registration needs 2 frames; 0 and negative N are no count of frames)
        raise InputError(f"--frames must be a whole number >= 2, got {args.frames}")
    if args.jump_weight is not None and not (math.isfinite(args.jump_weight)
                                             and args.jump_weight > 0):
        raise InputError(f"--jump-weight must be a finite number > 0, got {args.jump_weight}")
    if args.max_jump is not None and args.max_jump < 1:
        raise InputError(f"--max-jump must be a whole number >= 1, got {args.max_jump}")
    if args.body_shape == "mesh" and (args.estimate_camera or args.source != "masks"):
        raise InputError("--body-shape mesh registers the true masks under the true camera: "
                         "leave out --estimate-camera and --source")
    if suite == "order" and not args.register:
        for option, what in (("--estimate-camera", "fits the camera for"),
                             ("--seed", "seeds")):
            if option in given:
                raise InputError(f"bench order {option} {what} the registrations of "
                                 "--register; add --register, or leave it out")
    if "--case" in SUITE_OPTIONS[suite]:
        names = suite_cases(suite, args)
        if not args.list:
            writes = suite == "registration" and not args.json
            args.cache = _check_cache(args.cache, names, writes=writes)
    if args.json:
        args.json = check_output_file(args.json, "--json")


def _print_cases(suite, names):
    """--list: the cases `suite` can run, * before those `names` (this run's)."""
    print(f"bench {suite}: its cases (* those this run takes; pick others with --case)")
    for name in _listable(suite):
        case = CASES[name]
        preset = f"preset {case.preset:<5} " if "--preset" in SUITE_OPTIONS[suite] else ""
        tag = " (quick)" if name in QUICK else ""
        print(f"{'*' if name in names else ' '} {name:<18} {preset}{case.note}{tag}")


def run(args):
    _check_options(args)
    suite = suite_of(args)
    if args.list:
        _print_cases(suite, suite_cases(suite, args))
        return 0
    if suite == "segmentation":
        return run_segmentation(args)
    if suite == "camera":
        return run_camera(args)
    if suite == "workbench":
        # Blender's Workbench silhouettes of the capsule body vs core's rasteriser
        import argparse
        from ..sportsreg_addon import silhouette_check
        p = argparse.ArgumentParser(prog="sportsreg bench workbench")
        silhouette_check.add_arguments(p)
        return silhouette_check.run(p.parse_args(["--json", args.json] if args.json else []))
    if suite == "reverse":
        return run_reverse(args)
    if suite == "candidates":
        return run_candidates(args)
    if suite == "order":
        from .bench_order import run_order
        return run_order(args)
    if suite == "silhouette":
        return run_silhouette(args)
    run_suite(suite_cases(suite, args), cache=args.cache, preset=args.preset,
              frames=args.frames, json_path=args.json, rng=args.seed, source=args.source,
              estimate=args.estimate_camera, body_shape=args.body_shape)
    sys.stdout.flush()
    return 0


def _silhouette_worker(args):
    samples, repeat, seed = args
    import cv2
    cv2.setNumThreads(1)
    return bench_silhouette(samples=samples, repeat=repeat, rng=seed)


def run_silhouette(args):
    import cv2
    threads = cv2.getNumThreads()
    cv2.setNumThreads(1)  # as in stage 3's worker processes
    try:
        figures = bench_silhouette(samples=args.samples, repeat=args.repeat)
    finally:
        cv2.setNumThreads(threads)
    if args.workers > 1:
        # every core scoring at once, as stage 3's worker processes do
        import multiprocessing
        from concurrent.futures import ProcessPoolExecutor
        with ProcessPoolExecutor(args.workers,
                                 mp_context=multiprocessing.get_context("spawn")) as pool:
            each = list(pool.map(_silhouette_worker,
                                 [(args.samples, args.repeat, k) for k in range(args.workers)]))
        figures["workers"] = args.workers
        figures["part_pose_evals_per_s_all_workers"] = sum(f["part_pose_evals_per_s"]
                                                           for f in each)
    print("silhouette scoring at 320x240 (medians of %d runs)" % figures["repeat"])
    print(f"  part-pose evaluations/s   {figures['part_pose_evals_per_s']:>12,.0f}"
          f"   ({figures['parts']} parts x {figures['samples']} poses per call)")
    if "workers" in figures:
        print(f"  part-pose evaluations/s   {figures['part_pose_evals_per_s_all_workers']:>12,.0f}"
              f"   ({figures['workers']} processes at once, summed)")
    print(f"  full-body d_S evals/s     {figures['full_body_dS_per_s']:>12,.0f}"
          "   (rasterise capsules + region + chamfer)")
    print(f"  stage 3 at paper settings {figures['stage3_paper_seconds_per_frame']:>12.3f} s/frame"
          "   (14 parts x 300 samples x 40 iterations, scoring only)")
    if args.json:
        from ..core.io import write_json
        write_json(args.json, figures)
    sys.stdout.flush()
    return 0


# ==========================================================================
# the registration suite: accuracy against rendered ground truth (§8)

CASE_SCHEMA = "sportsreg.benchcase/1"
BENCH_SCHEMA = "sportsreg.bench/1"
# bump when the way cases are built changes (so cached renders are redone)
CASE_VERSION = 2
CMU_SCALE = 0.05644
# Table 1's twelve joints, as (group, side, CMU / Neuron joint name)
TABLE1_JOINTS = (
    ("ankle", "R", "RightFoot"), ("knee", "R", "RightLeg"), ("hip", "R", "RightUpLeg"),
    ("hip", "L", "LeftUpLeg"), ("knee", "L", "LeftLeg"), ("ankle", "L", "LeftFoot"),
    ("wrist", "R", "RightHand"), ("elbow", "R", "RightForeArm"), ("shoulder", "R", "RightArm"),
    ("shoulder", "L", "LeftArm"), ("elbow", "L", "LeftForeArm"), ("wrist", "L", "LeftHand"),
)
GROUPS = ("ankle", "knee", "hip", "wrist", "elbow", "shoulder")
MOVING_SPEED = 0.2   # m/s, mean root-relative joint speed of a "moving" frame
# lateral (left minus right) joints that fix the frame of a "frame" part across skeletons
_LATERAL = {"pelvis": ("LeftUpLeg", "RightUpLeg")}
_LATERAL_DEFAULT = ("LeftArm", "RightArm")


def shared_dir():
    """The shared data folder: $SPORTSREG_SHARED, default <repo>/../shared."""
    return os.environ.get("SPORTSREG_SHARED", os.path.join(os.path.dirname(REPO), "shared"))


def mocap_path(name):
    """A mocap file: the shared folder's, else the bundled sample's."""
    for folder in (os.path.join(shared_dir(), "data", "mocap"), os.path.dirname(SAMPLE)):
        p = os.path.join(folder, name)
        if os.path.isfile(p):
            return p
    from ..core.errors import InputError
    raise InputError(f"mocap file {name} is in neither {shared_dir()}/data/mocap nor "
                     f"{os.path.dirname(SAMPLE)} (set SPORTSREG_SHARED)")


@dataclass(frozen=True)
class Case:
    """One named bench case; every field but `preset` and `note` is part of the cache key.

    kind : "warp" (the reference time-warped, with smooth random deviations on
        the body parts' drive joints), "take" (a real performer take) or
        "long" (a reference of several takes joined, performer a warped and
        deviated copy of it).
    reference : mocap file(s) of the reference (several for "long").
    performer : mocap file of the performer ("take").
    view : "side" or "face" (found from the performer's shoulder line at
        frame 0), or an azimuth in degrees.
    frames : render only the first N video frames ("warp", "long").
    video_frames : length of the video ("long"; default: the reference's
        duration at speed 1).
    speed : local speed bounds of the time warp.
    config : Config overrides for the pipeline (e.g. open_begin).
    preset : default preset of the case (the command line may override).
    """

    name: str
    kind: str
    reference: tuple
    performer: str = None
    view: object = "side"
    size: tuple = (320, 240)
    fps: int = 30
    seed: int = 1
    deviation_deg: float = 20.0
    frames: int = None
    video_frames: int = None
    speed: tuple = (0.6, 1.6)
    reference_scale: float = CMU_SCALE
    performer_scale: float = CMU_SCALE
    elevation: float = 5.0
    config: tuple = ()
    preset: str = "paper"
    note: str = ""

    def key(self):
        """Hash of the parameters that decide the rendered clip, and of the input files."""
        d = {k: getattr(self, k) for k in ("kind", "reference", "performer", "view", "size",
                                           "fps", "seed", "deviation_deg", "frames",
                                           "video_frames", "speed", "reference_scale",
                                           "performer_scale", "elevation", "config")}
        d["version"] = CASE_VERSION
        h = hashlib.sha256(json.dumps(d, sort_keys=True).encode())
        for name in self.reference + ((self.performer,) if self.performer else ()):
            with open(mocap_path(name), "rb") as f:
                h.update(hashlib.sha256(f.read()).digest())
        return h.hexdigest()[:12]


_GOLF = ("golf_cmu64_01.bvh",)
CASES = {c.name: c for c in [
    Case("golf_warp_side", "warp", _GOLF, view="side",
         note="golf 64_01 time-warped + ±20° deviations, side view"),
    Case("golf_warp_face", "warp", _GOLF, view="face",
         note="golf 64_01 time-warped + ±20° deviations, face-on view"),
    # real takes are untrimmed clips: the performer may stand before the swing
    # or go on after it (overhang)
    *[Case(f"golf_take_0{k}", "take", _GOLF, performer=f"golf_cmu64_0{k}.bvh", view="face",
           config=(("overhang", 0.25),),
           note=f"golf 64_01 vs real take 64_0{k}, face-on") for k in range(2, 7)],
    *[Case(f"kick_take_0{k}", "take", ("kick_cmu10_01.bvh",),
           performer=f"kick_cmu10_0{k}.bvh", view="side",
           config=(("open_begin", True), ("open_end", True), ("overhang", 0.25)),
           note=f"kick 10_01 vs real take 10_0{k} (run-up and finish differ: open begin "
                "and end, and overhang), side view")
      for k in (2, 3)],
    Case("pitch_warp", "warp", ("pitch_cmu124_01.bvh",), view="side",
         note="pitch 124_01 time-warped + ±20° deviations, side view"),
    Case("golf_cross59", "take", _GOLF, performer="golf_cmu64_01_retarget58.bvh",
         view="face", performer_scale=0.01,
         config=(("open_begin", True), ("yaw_range_deg", 180.0)),
         note="golf 64_01 vs the 59-joint retarget of it (trimmed: open begin; it faces "
              "another way: yaw searched over ±180°); parts compared by name"),
    Case("golf_long", "long", tuple(f"golf_cmu64_0{k}.bvh" for k in range(1, 6)),
         view="side", video_frames=340, speed=(1.0, 2.6),
         note="Taichi-length: reference = golf 64_01..05 joined (2376 frames), performer "
              "= it warped (x1.75) + ±20° deviations, 340 frames, side view"),
    Case("golf_warp_quick", "warp", _GOLF, view="side", size=(160, 120), frames=48,
         preset="fast", note="quick: the first 48 frames of golf 64_01 warped + deviated, "
                             "160x120, fast preset"),
]}
QUICK = ("golf_warp_quick",)
SUITE = tuple(n for n in CASES if n not in QUICK)


# --------------------------------------------------------------------------
# building the motions of a case (core only)

def _read(name, scale):
    from ..core.bvh import read_bvh
    return read_bvh(mocap_path(name), scale=scale)


def _join(motions, transition=0.4):
    """Takes played one after another, with a slerp of `transition` seconds between."""
    from ..core import rotations as rot
    from ..core.motion import Motion
    rots, roots = [motions[0].rotations], [motions[0].root]
    fps = motions[0].fps
    n = max(2, int(round(transition * fps)))
    u = (np.arange(1, n + 1) / (n + 1))
    for m in motions[1:]:
        q0 = rot.matrix_to_quat(rots[-1][-1])
        q1 = rot.matrix_to_quat(m.rotations[0])
        uu = np.broadcast_to(u[:, None], (n, q0.shape[0]))
        rots.append(rot.quat_to_matrix(rot.slerp(q0[None], q1[None], uu)))
        roots.append(roots[-1][-1] * (1 - u[:, None]) + m.root[0] * u[:, None])
        rots.append(m.rotations)
        roots.append(m.root)
    return Motion(motions[0].skeleton, np.concatenate(rots), np.concatenate(roots), fps,
                  "+".join(os.path.basename(m.source) for m in motions))


def view_azimuth(motion, view):
    """Camera azimuth (degrees) of a "face" or "side" view of the motion's frame 0.

    The performer faces ``up x (RightArm - LeftArm)``; the face-on camera looks
    against that direction, the side camera 90° from it (for a right-handed
    golfer: down the line, from behind the hands).
    """
    if not isinstance(view, str):
        return float(view)
    names = motion.skeleton.names
    x = motion.positions()[0]
    s = x[names.index("RightArm")] - x[names.index("LeftArm")]
    fwd = np.cross([0.0, 0.0, 1.0], s)
    face = float(np.degrees(np.arctan2(-fwd[0], -fwd[1])))
    az = {"face": face, "side": face + 90.0}[view]
    return float((az + 180.0) % 360.0 - 180.0)


def check_case_names(names):
    """Raise InputError naming the `names` that are not bench cases."""
    from ..core.errors import InputError
    unknown = [n for n in names if n not in CASES]
    if unknown:
        raise InputError(f"no bench case {', '.join(unknown)} (cases: {', '.join(CASES)})")


def _synthetic_performer(case, reference):
    """-> (performer Motion at the video rate, true C (T',)) for "warp" and "long"."""
    from ..core import synth
    from ..core.body import Body
    seeds = np.random.SeedSequence(case.seed).spawn(2)
    n = case.video_frames or synth.video_frame_count(
        reference.n_frames, reference_fps=reference.fps, video_fps=case.fps)
    warp = synth.time_warp(reference.n_frames, n, reference_fps=reference.fps,
                           video_fps=case.fps, speed=case.speed, rng=seeds[0])
    body = Body.from_skeleton(reference.skeleton)
    drive = [reference.skeleton.names[j] for j in body.joint[1:]]
    dev = synth.random_deviations(n, reference.skeleton, max_deg=case.deviation_deg,
                                  joints=drive, rng=seeds[1])
    if case.frames:
        warp, dev = warp[:case.frames], dev[:case.frames]
    perf = synth.performer_motion(reference, warp, video_fps=case.fps, deviations=dev)
    return perf, warp


def _facing_x(motion):
    """(3, 3) turn about +Z that makes the motion face +X at frame 0 (shoulder line)."""
    from ..core import rotations as rot
    x = motion.positions()[0]
    sk = motion.skeleton
    s = x[sk.index("RightArm")] - x[sk.index("LeftArm")]
    fwd = np.cross([0.0, 0.0, 1.0], s)
    return rot.axis_rotation("Z", -np.arctan2(fwd[1], fwd[0]))


def _root_relative(motion, names):
    """(T, len(names) * 3) joint positions minus the root, turned to face +X at frame 0."""
    x = motion.positions()
    p = x[:, [motion.skeleton.index(n) for n in names]] - x[:, :1]
    return (p @ _facing_x(motion).T).reshape(motion.n_frames, -1)


# bone directions that two skeletons of one person share whatever their joint layout
_SEGMENTS = (("LeftArm", "LeftForeArm"), ("LeftForeArm", "LeftHand"),
             ("RightArm", "RightForeArm"), ("RightForeArm", "RightHand"),
             ("LeftUpLeg", "LeftLeg"), ("LeftLeg", "LeftFoot"),
             ("RightUpLeg", "RightLeg"), ("RightLeg", "RightFoot"),
             ("RightArm", "LeftArm"), ("RightUpLeg", "LeftUpLeg"))


def _directions(motion):
    """(T, 30) unit directions of `_SEGMENTS`, turned to face +X at frame 0."""
    x = motion.positions()
    sk = motion.skeleton
    d = np.stack([x[:, sk.index(b)] - x[:, sk.index(a)] for a, b in _SEGMENTS], axis=1)
    d /= np.maximum(np.linalg.norm(d, axis=-1, keepdims=True), 1e-9)
    return (d @ _facing_x(motion).T).reshape(motion.n_frames, -1)


def _common_joints(a, b):
    return [n for n in a.skeleton.names if n in b.skeleton.names]


def _same_layout(a, b):
    return a.skeleton.names == b.skeleton.names


def true_correspondence(performer, reference, *, open_begin=False, open_end=False):
    """Ground-truth C of a real take: 3-D DTW of the performer's joints against the
    reference's.

    Features: root-relative joint positions (both facing +X at frame 0) when
    the skeletons have one joint layout; unit bone directions of `_SEGMENTS`
    across layouts (the bones differ in length and placement). Closed ends
    use :func:`core.temporal.dtw`; with an open begin or end the clip may
    start or stop inside the reference, so the monotone DP of eq. 6 (steps
    of 1..w+1 reference frames, w = ceil(10 L / L')) with a free start or
    end is used instead.

    Returns
    -------
    (T',) ndarray of float, reference frame per video frame.
    """
    from ..core import temporal
    if _same_layout(performer, reference):
        names = reference.skeleton.names
        fv, fr = _root_relative(performer, names), _root_relative(reference, names)
    else:
        fv, fr = _directions(performer), _directions(reference)
    cost = temporal.feature_cost(fv, fr)
    if not (open_begin or open_end):
        return temporal.dtw(cost).astype(float)
    w = temporal.window_size(performer.n_frames, reference.n_frames, k=10)
    big_d, back = temporal.accumulate(cost, w=w,
                                      start_max=reference.n_frames - 1 if open_begin else 0)
    return temporal.backtrack(big_d, back, end_min=0 if open_end else None).astype(float)


def true_yaw(performer, reference, C):
    """Turn about +Z (degrees) that best lays the reference at C onto the performer.

    Least squares over every frame and common joint of the root-relative
    horizontal positions (the rigid transform T of §5 has this turn).
    """
    names = _common_joints(performer, reference)

    def rel(m, frames):
        x = m.positions()[frames]
        idx = [m.skeleton.names.index(n) for n in names]
        return (x[:, idx] - x[:, :1])[..., :2].reshape(-1, 2)

    p = rel(reference, np.round(C).astype(int))
    q = rel(performer, np.arange(performer.n_frames))
    return float(np.degrees(np.arctan2(np.sum(p[:, 0] * q[:, 1] - p[:, 1] * q[:, 0]),
                                       np.sum(p * q))))


def true_boundaries(case_kind, performer, reference, C_true, params):
    """Performer segment boundaries (video frames) of the truth.

    Synthetic performers: the reference's boundaries (velocity-direction rule,
    `params`) mapped through the true C. Real takes: the same rule on the
    performer's own joint track (Table 2's ground truth).
    """
    from ..core import boundaries as bd
    from ..core import synth
    n = performer.n_frames
    if case_kind in ("warp", "long"):
        last = int(np.ceil(C_true[-1] - 1e-9))
        ref = reference.frames(slice(0, last + 1))
        b = synth.boundaries_to_video(bd.reference_boundaries(ref, params=params), C_true)
    else:
        b = bd.reference_boundaries(performer, params=params)
    return np.unique(np.concatenate([[0], np.clip(b, 0, n - 1), [n - 1]])).astype(int)


# --------------------------------------------------------------------------
# rendering and caching

def _render(case, folder, performer_bvh, scale, azimuth, log):
    """Run ``sportsreg synth --performer`` (a subprocess: Blender stays out of this one)."""
    import subprocess
    cmd = [sys.executable, "-m", "sportsreg", "synth", "--performer", performer_bvh,
           "--scale", repr(scale), "--fps", str(case.fps),
           "--size", f"{case.size[0]}x{case.size[1]}", "--azimuth", f"{azimuth:.6f}",
           "--elevation", repr(case.elevation), "--out", str(folder)]
    log(f"  rendering {case.name} with sportsreg synth -> {folder}")
    t = time.perf_counter()
    res = subprocess.run(cmd, capture_output=True, text=True)
    if res.returncode != 0:
        from ..core.errors import SportsRegError
        tail = "\n".join((res.stderr or res.stdout).strip().splitlines()[-8:])
        raise SportsRegError(f"case {case.name}: sportsreg synth failed:\n{tail}")
    return time.perf_counter() - t


def prepare_case(case, cache, *, log=print):
    """Render a case once into `cache` (keyed by its parameters) -> its folder (Path).

    The folder holds sportsreg synth's output (video.mp4, background.png,
    masks/, truth.json, performer.bvh), reference.bvh for a built reference,
    and case.json (schema sportsreg.benchcase/1: the true C, the true
    rigid turn, the true boundaries), written last: a folder without it is
    rendered again.
    """
    from pathlib import Path

    cache = Path(cache)
    cache.mkdir(parents=True, exist_ok=True)
    folder = cache / f"{case.name}-{case.key()}"
    if (folder / "case.json").is_file():
        return folder
    with _case_lock(cache, folder.name, case.name, log):
        if (folder / "case.json").is_file():   # another run rendered it meanwhile
            return folder
        return _render_case(case, cache, folder, log)


@contextlib.contextmanager
def _case_lock(cache, key, name, log):
    """Held while a case is rendered into the cache: a second bench run on the same
    cache waits for it, rather than taking the folder being rendered (without its
    case.json yet) for a stopped render and removing it. POSIX only (fcntl)."""
    try:
        import fcntl
    except ImportError:     # no lock: one run at a time, as before
        yield
        return
    with open(cache / f".{key}.lock", "a") as f:
        try:
            fcntl.flock(f, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except BlockingIOError:
            log(f"  waiting for another bench run rendering {name} in {cache}")
            fcntl.flock(f, fcntl.LOCK_EX)
        try:
            yield
        finally:
            fcntl.flock(f, fcntl.LOCK_UN)


def _render_case(case, cache, folder, log):
    """prepare_case's render of a case not in the cache, under its lock -> folder."""
    import tempfile
    from ..core.bvh import write_bvh
    from ..core.io import write_json
    from ..core.pipeline import Config

    if folder.exists():
        # a render stopped before its case.json: the bench's own folder, made again
        # (synth --force would refuse it for the reference.bvh the bench added)
        import shutil
        shutil.rmtree(folder)
    reference = _build_reference(case)
    with tempfile.TemporaryDirectory(prefix=".src-", dir=cache) as tmp:
        if case.kind == "take":
            src, scale = mocap_path(case.performer), case.performer_scale
            azimuth = view_azimuth(_read(case.performer, scale), case.view)
            warp = None
        else:
            perf, warp = _synthetic_performer(case, reference)
            src, scale = os.path.join(tmp, "performer.bvh"), case.reference_scale
            write_bvh(src, perf, scale=scale)
            azimuth = view_azimuth(perf, case.view)
        seconds = _render(case, folder, src, scale, azimuth, log)
    if case.kind == "long":
        write_bvh(folder / "reference.bvh", reference, scale=case.reference_scale)
    perf = _performer(folder)
    if warp is None:
        cfg = dict(case.config)
        C = true_correspondence(perf, reference, open_begin=bool(cfg.get("open_begin")),
                                open_end=bool(cfg.get("open_end")))
        yaw = true_yaw(perf, reference, C)
    else:
        if len(warp) != perf.n_frames:
            from ..core.errors import SportsRegError
            raise SportsRegError(f"case {case.name}: rendered {perf.n_frames} frames, "
                                 f"the warp has {len(warp)}")
        C, yaw = warp, 0.0
    params = Config().refine.boundary_params()
    bounds = true_boundaries(case.kind, perf, reference, C, params)
    write_json(folder / "case.json", {
        "schema": CASE_SCHEMA, "name": case.name, "key": case.key(), "note": case.note,
        "kind": case.kind, "view": case.view, "azimuth_deg": azimuth,
        "reference": {"files": list(case.reference), "frames": reference.n_frames,
                      "fps": reference.fps, "scale": case.reference_scale},
        "video": {"frames": perf.n_frames, "fps": float(case.fps), "size": list(case.size)},
        "C_true": [float(c) for c in C], "yaw_true_deg": yaw,
        "boundaries_true": {"video": [int(b) for b in bounds], "params": dataclasses.asdict(params)},
        "render_seconds": seconds})
    return folder


def _build_reference(case):
    if case.kind == "long":
        return _join([_read(n, case.reference_scale) for n in case.reference])
    return _read(case.reference[0], case.reference_scale)


def _performer(folder):
    from ..core.bvh import read_bvh
    with open(os.path.join(folder, "truth.json"), encoding="utf-8") as f:
        scale = json.load(f).get("bvh_scale", CMU_SCALE)
    return read_bvh(os.path.join(folder, "performer.bvh"), scale=scale)


def load_masks(folder, n_frames):
    """The silhouettes the registration sees: (T', H, W) bool.

    Today the true masks synth rendered; issue 5 switches this one function to
    segmenting the RGB video.
    """
    from ..core.video import read_masks
    return read_masks(os.path.join(folder, "masks"), count=n_frames)


def load_case(case, folder):
    """-> dict: reference Motion, performer Motion, camera, masks, truth (case.json)."""
    from ..core.bvh import read_bvh
    from ..core.camera import Camera
    from ..core.errors import InputError
    path = os.path.join(folder, "case.json")
    with open(path, encoding="utf-8") as f:
        meta = json.load(f)
    if meta.get("schema") != CASE_SCHEMA:
        raise InputError(f"not a {CASE_SCHEMA} file", source=path)
    with open(os.path.join(folder, "truth.json"), encoding="utf-8") as f:
        truth = json.load(f)
    if case.kind == "long":
        reference = read_bvh(os.path.join(folder, "reference.bvh"), scale=case.reference_scale)
    else:
        reference = _build_reference(case)
    perf = _performer(folder)
    n = perf.n_frames
    if len(meta["C_true"]) != n or truth["video"]["frames"] != n:
        raise InputError(f"case {case.name}: {n} performer frames, {len(meta['C_true'])} in "
                         f"C_true, {truth['video']['frames']} in truth.json", source=path)
    return {"meta": meta, "reference": reference, "performer": perf,
            "camera": Camera.from_dict(truth["camera"]), "masks": load_masks(folder, n),
            "C_true": np.asarray(meta["C_true"], dtype=float),
            "yaw_true_deg": float(meta["yaw_true_deg"]), "fps": float(truth["video"]["fps"])}


# --------------------------------------------------------------------------
# truth in the reference's body parts, baselines

def part_conversion(body_ref, body_perf):
    """(P, 3, 3) Q with R_perf @ Q the performer's part rotation in the reference's convention.

    Parts are paired by name (InputError for a reference part the performer's
    body lacks). For an axis part Q turns the reference's rest axis onto the
    performer's; for a "frame" part it maps the rest frame (long axis, left-
    right line of `_LATERAL` joints) of one onto the other's. For one
    skeleton, every Q is the identity.
    """
    from ..core import rotations as rot
    from ..core.errors import InputError
    missing = [n for n in body_ref.names if n not in body_perf.names]
    if missing:
        raise InputError(f"the performer's body has no part {', '.join(missing)}")
    idx = [body_perf.names.index(n) for n in body_ref.names]
    a_ref, a_perf = body_ref.axis_local(), body_perf.axis_local()[idx]
    q = rot.rotation_between(a_ref, a_perf)

    def rest_frame(body, p, axis):
        sk = body.skeleton
        x = sk.rest_pose()[1]
        left, right = _LATERAL.get(body.names[p], _LATERAL_DEFAULT)
        lat = x[sk.index(left)] - x[sk.index(right)]
        lat = lat - axis * (lat @ axis)
        lat /= np.linalg.norm(lat)
        return np.stack([axis, lat, np.cross(axis, lat)], axis=1)

    for p in range(body_ref.n_parts):
        if body_ref.full_frame[p]:
            f_ref = rest_frame(body_ref, p, a_ref[p])
            f_perf = rest_frame(body_perf, idx[p], a_perf[p])
            q[p] = f_perf @ f_ref.T
    return q


def true_part_rotations(performer, body_ref):
    """(T', P, 3, 3) true part rotations of the performer, in the reference body's parts."""
    from ..core.body import Body
    body = Body.from_skeleton(performer.skeleton)
    rotations = body.part_frames(*performer.forward_kinematics())[0]
    if body.skeleton.names == body_ref.skeleton.names:
        return rotations
    idx = [body.names.index(n) for n in body_ref.names]
    return rotations[:, idx] @ part_conversion(body_ref, body)


def reference_part_rotations(reference, body, C, yaw_deg):
    """(T', P, 3, 3) the reference's parts at (fractional) frames C, turned by yaw about +Z."""
    from ..core import rotations as rot
    from ..core.motion import sample_at
    m = sample_at(reference, np.asarray(C, dtype=float))
    g, x = m.forward_kinematics()
    r = rot.axis_rotation("Z", np.radians(yaw_deg))
    return r @ body.part_frames(g, x)[0]


def _features(masks, grid=24):
    """(N, H, W) bool -> (N, grid*grid) silhouette shape features.

    Each mask is cut to a square about its centroid, 1.2 x its height, and
    averaged down to grid x grid: invariant to where and how big the person is.
    """
    import cv2
    out = np.zeros((len(masks), grid * grid))
    for k, m in enumerate(masks):
        ys, xs = np.nonzero(m)
        if not len(ys):
            continue
        side = 1.2 * (np.ptp(ys) + 1)
        s = grid / side
        cx, cy = xs.mean(), ys.mean()
        a = np.array([[s, 0, grid / 2 - s * cx], [0, s, grid / 2 - s * cy]])
        out[k] = cv2.warpAffine(m.astype(np.float32), a, (grid, grid),
                                flags=cv2.INTER_AREA).ravel()
    return out


def silhouette_dtw(reference, masks, camera):
    """The naive C baseline: plain DTW between the reference's rendered silhouettes
    (core's capsule body, same view) and the video's, on :func:`_features`.

    Returns
    -------
    (T',) ndarray of intp.
    """
    from ..core import silhouette as sil
    from ..core import temporal
    from ..core.body import Body
    body = Body.from_skeleton(reference.skeleton)
    g, x = reference.forward_kinematics()
    ends, radius = sil.project_capsules(body, g, x, camera)
    centre = np.array([(camera.size[0] - 1) / 2.0, (camera.size[1] - 1) / 2.0])
    ends = ends - camera.project(x[:, 0])[:, None, None, :] + centre  # keep it in view
    ref_masks = sil.render_masks(ends, radius, camera.size)
    cost = temporal.feature_cost(_features(masks), _features(ref_masks))
    return temporal.dtw(cost)


# --------------------------------------------------------------------------
# one case: register, measure

def _cut(data, frames, *, open_end=False):
    """The first `frames` video frames (all for None), with the reference cut where
    the true C of the last one lies, so that the closed end C(L') = L holds
    (not with `open_end`: then the pipeline finds the end itself)."""
    out = dict(data)
    n = data["performer"].n_frames
    if frames and frames < n:
        out["C_true"] = data["C_true"][:frames]
        out["masks"] = data["masks"][:frames]
        out["performer"] = data["performer"].frames(slice(0, frames))
    last = int(np.ceil(out["C_true"][-1] - 1e-9))
    if not open_end and last < data["reference"].n_frames - 1:
        out["reference"] = data["reference"].frames(slice(0, last + 1))
    return out


def _reference_for(reference, performer):
    """The reference on the performer's skeleton when both name the same joints (§3.1)."""
    from ..core.motion import retarget
    a, b = reference.skeleton, performer.skeleton
    if a.names == b.names and not np.allclose(a.offsets, b.offsets, atol=1e-6):
        return retarget(reference, b)
    return reference


def _joint_pairs(reg_names, perf_names):
    """[(group, label, index in reg, index in performer)] for Table 1's joints."""
    out = []
    for group, side, name in TABLE1_JOINTS:
        if name in reg_names and name in perf_names:
            out.append((group, side + group[0].upper(), reg_names.index(name),
                        perf_names.index(name)))
    return out


def mesh_body_file(case, folder, data, log=print):
    """The body file of the body synth renders over the skeleton the case is
    registered on (``sportsreg body``, written into the case's folder on every run,
    so that it is the fit of this code) -> its path.

    That skeleton is the performer's, onto which the reference is retargeted
    (:func:`_reference_for`), unless the two name other joints (the 59-joint
    retarget): then the reference's own, whose generated body is not the one
    rendered."""
    import subprocess
    if data["reference"].skeleton.names == data["performer"].skeleton.names:
        path = os.path.join(folder, "body-mesh.json")
        bvh = os.path.join(folder, "performer.bvh")
        with open(os.path.join(folder, "truth.json"), encoding="utf-8") as f:
            scale = json.load(f).get("bvh_scale", CMU_SCALE)
    else:
        path = os.path.join(folder, "body-mesh-reference.json")
        bvh, scale = mocap_path(case.reference[0]), case.reference_scale
    if os.path.lexists(path):   # the bench's own file, of an earlier fit (or damaged)
        os.remove(path)
    cmd = [sys.executable, "-m", "sportsreg", "body", "--reference", bvh,
           "--reference-scale", repr(scale), "--out", path]
    log(f"  fitting the capsules to the rendered body with sportsreg body -> {path}")
    res = subprocess.run(cmd, capture_output=True, text=True)
    if res.returncode != 0:
        from ..core.errors import SportsRegError
        tail = "\n".join((res.stderr or res.stdout).strip().splitlines()[-8:])
        raise SportsRegError(f"sportsreg body failed on {folder}:\n{tail}")
    return path


def evaluate(case, data, *, preset, rng=0, register=None, progress=None, body_file=None):
    """Register one case and measure it against the truth -> dict of figures.

    body_file : optional body file (:func:`mesh_body_file`) the registration scores
    its capsules by, instead of the standard ones."""
    from ..core import metrics as mt
    from ..core.body import Body, read_shape
    from ..core.pipeline import Config
    if register is None:
        from ..core.pipeline import register
    perf, C_true = data["performer"], data["C_true"]
    reference = _reference_for(data["reference"], perf)
    n = perf.n_frames
    config = Config(preset=preset, **dict(case.config))
    shape = {} if body_file is None else {
        "body": read_shape(body_file, Body.from_skeleton(reference.skeleton))}
    reg = register(reference, data["masks"], camera=data.get("register_camera", data["camera"]),
                   fps=data["fps"],
                   config=config, progress=progress, rng=rng, **shape)
    body = reg.body
    yaw = data["yaw_true_deg"]
    true_rot = true_part_rotations(perf, body)

    def err(rot_a):                       # (T', [K,] P, 3, 3) -> (T', [K,] P) degrees
        b = true_rot if rot_a.ndim == 4 else true_rot[:, None]
        return body.posture_error(rot_a, b)

    best, _ = mt.best_candidate_error(err(reg.cand_part_rotations), reg.cand_valid)
    selected = mt.mean_part_error(err(reg.part_rotations))
    candidate = mt.mean_part_error(err(reg.cand_part_rotations[np.arange(n), reg.selected]))
    ref_at_true = reference_part_rotations(reference, body, C_true, yaw)
    true_eps = mt.mean_part_error(err(ref_at_true))
    true_tilt = body.tilt_deg(true_rot)

    def tilt_err(rot_a):                  # (T', P, 3, 3) -> (P,) mean |tilt error|, degrees
        return np.abs(body.tilt_deg(rot_a) - true_tilt).mean(0).tolist()
    C_dtw = silhouette_dtw(reference, data["masks"], data["camera"])
    base_dtw = mt.mean_part_error(err(reference_part_rotations(reference, body, C_dtw, yaw)))

    pairs = _joint_pairs(reference.skeleton.names, perf.skeleton.names)
    true_px = data["camera"].project(perf.positions()[:, [p[3] for p in pairs]])
    est_px = reg.camera.project(reg.positions[:, [p[2] for p in pairs]])
    px = mt.pixel_errors(est_px, true_px)
    placement_px, posture_px = mt.placement_split(est_px, true_px)
    groups = {g: [k for k, p in enumerate(pairs) if p[0] == g] for g in GROUPS}
    groups = {g: v for g, v in groups.items() if v}
    joints_px = {p[1]: float(px[:, k].mean()) for k, p in enumerate(pairs)}

    C_truth = true_posture_C(reference, reg, perf, yaw, data["fps"], config)
    moving = moving_frames(perf)
    params = config.refine.boundary_params()
    b_true = true_boundaries(case.kind, perf, data["reference"], C_true, params)

    return {
        "case": case.name, "note": case.note, "preset": preset, "body_shape": body.shape,
        "video_frames": n, "reference_frames": reference.n_frames,
        "size": list(data["camera"].size), "fps": data["fps"],
        "azimuth_deg": data["meta"]["azimuth_deg"], "config": dict(case.config),
        "candidates_per_frame": float(reg.cand_valid.sum(1).mean()),
        "posture_deg": {
            "best_candidate": mt.summary(best),
            "selected": mt.summary(selected),
            # the selected candidates before their deviation is smoothed over time
            "selected_candidate": mt.summary(candidate),
            "no_articulation_true_C": mt.summary(true_eps),
            "no_articulation_dtw_C": mt.summary(base_dtw),
            # where the clip runs past the reference (overhang), the frames the
            # pipeline flags outside it, which have no expert posture to start from
            **({"selected_inside": mt.summary(selected[reg.inside]),
                "selected_outside": mt.summary(selected[~reg.inside]),
                "no_articulation_true_C_inside": mt.summary(true_eps[reg.inside])}
               if 0 < reg.inside.sum() < n else {}),
        },
        # each part's axis from the up (result.json's part_tilt_deg) against the truth's
        "tilt_error_deg": {"parts": list(body.names),
                           "selected": tilt_err(reg.part_rotations),
                           "no_articulation_true_C": tilt_err(ref_at_true)},
        "computed_vs_true_error": _agreement(reg.error_deg, true_eps),
        # the frames outside the reference pin the truth's C to its end: apart
        **({"computed_vs_true_error_inside": _agreement(reg.error_deg[reg.inside],
                                                        true_eps[reg.inside])}
           if 0 < reg.inside.sum() < n else {}),
        "joint_px": {"groups": mt.group_errors(px, groups), "joints": joints_px,
                     # where the body is put vs the body's own shape (mean offset removed)
                     "placement": float(placement_px.mean()),
                     "posture": float(posture_px.mean())},
        "C_error_frames": {
            "stage2": _drop(mt.correspondence_error(reg.C_stage2, C_true)),
            "stage4": _drop(mt.correspondence_error(reg.C, C_true)),
            # over the frames inside the reference only: outside, it is stage 2's C
            "stage4_true_postures": _C_error(C_truth, C_true, reg.inside),
            "silhouette_dtw": _drop(mt.correspondence_error(C_dtw, C_true)),
        },
        # where the performer is still the true C of a real take is arbitrary
        "C_error_frames_moving": {
            "stage2": _drop(mt.correspondence_error(reg.C_stage2, C_true, moving)),
            "stage4": _drop(mt.correspondence_error(reg.C, C_true, moving)),
            "stage4_true_postures": _C_error(C_truth, C_true, moving & reg.inside),
            "silhouette_dtw": _drop(mt.correspondence_error(C_dtw, C_true, moving)),
            "min_speed_m_s": MOVING_SPEED,
        },
        # interior boundaries only: the clip's ends are pinned, not found (and
        # with overhang the move's ends are not the clip's)
        "boundaries": {**mt.boundary_error(np.asarray(reg.boundaries_video)[1:-1], b_true[1:-1]),
                       "true_frames": b_true.tolist(),
                       "found_frames": np.asarray(reg.boundaries_video).tolist(),
                       "reference_frames": np.asarray(reg.boundaries_reference).tolist()},
        "yaw_deg": {"true": yaw, "found": float(reg.yaw_deg)},
        "seconds": {k: float(v) for k, v in reg.seconds.items()},
        "frames_per_second": mt.throughput(n, reg.seconds),
    }


def true_posture_C(reference, reg, performer, yaw_deg, fps, config):
    """(T',) the C that stage 4 finds with the performer's true posture as each
    frame's one candidate, or None where the performer's skeleton is not the
    reference's (or stage 4 finds no path).

    Stage 4 runs as in the pipeline: in stage 2's band about stage 2's C, on
    the frames the pipeline found inside the reference (outside them C is
    stage 2's), with the true turn. C is, by the paper's definition, where the
    expert is nearest the performer over a smooth path (eqs. 13-17), and a
    performer who deviates from the expert is nearer other moments than the
    true one: this tells how far the definition itself, given perfect
    candidates, puts C from the true moment (candidates nearer the expert than
    the truth can still land closer).
    """
    import warnings
    from ..core.errors import SportsRegError
    from ..core.pipeline import stage4, transform_reference
    if performer.skeleton.names != reference.skeleton.names:
        return None
    turned = transform_reference(reference, yaw_deg, reference.root[0])
    truth = true_part_rotations(performer, reg.body)[:, None]
    try:
        with warnings.catch_warnings():  # the pipeline's own warnings were said already
            warnings.simplefilter("ignore")
            fin = stage4(turned, reg.C_stage2, reg.inside, truth,
                         performer.positions()[:, None], np.ones(truth.shape[:2], dtype=bool),
                         reg.body, fps, config)
    except SportsRegError:
        return None
    return np.asarray(fin.C, dtype=float)


def moving_frames(motion, min_speed=None):
    """(T,) bool: frames where the joints move, relative to the root, faster than
    `min_speed` m/s on average (default MOVING_SPEED)."""
    x = motion.positions()
    x = x - x[:, :1]
    v = np.linalg.norm(np.gradient(x, axis=0), axis=-1).mean(axis=1) * motion.fps
    return v > (MOVING_SPEED if min_speed is None else min_speed)


def _C_error(C, C_true, frames=None):
    """:func:`metrics.correspondence_error` without its per-frame array; NaN for no C."""
    from ..core import metrics as mt
    if C is None:
        return {"mean": float("nan"), "max": float("nan"), "frames": 0}
    return _drop(mt.correspondence_error(C, C_true, frames))


def _drop(d):
    return {k: v for k, v in d.items() if k != "per_frame"}


# --------------------------------------------------------------------------
# printing

def _f(v, fmt="{:6.2f}"):
    return "   n/a" if v is None or not np.isfinite(v) else fmt.format(v)


def _tilt_lines(tilt):
    """The tilt errors' rows: left and right parts together, then the mean over parts."""
    groups = {}
    for k, name in enumerate(tilt["parts"]):
        groups.setdefault(name.removeprefix("left_").removeprefix("right_"), []).append(k)
    head = "".join(f"{g[:9]:>10}" for g in groups) + "      all"
    lines = ["   part tilt from the up, |error| vs truth, deg " + head]
    for label, key in (("selected posture", "selected"),
                       ("no articulation, reference at true C", "no_articulation_true_C")):
        v = np.asarray(tilt[key])
        lines.append(f"     {label:<42}" + "".join(f"{v[i].mean():10.1f}" for i in groups.values())
                     + f"{v.mean():9.1f}")
    return lines


def _agreement(computed, true):
    """ε against the true error, frame by frame (dicts of floats)."""
    from ..core import metrics as mt
    return {**mt.error_agreement(computed, true), "computed_mean": float(np.mean(computed)),
            "true_mean": float(np.mean(true))}


def format_case(fig):
    """One case's figures as the table the bench prints (str)."""
    w, h = fig["size"]
    lines = [f"== {fig['case']}: {fig['note']}",
             f"   {fig['video_frames']} video frames {w}x{h} at {fig['fps']:g} fps, reference "
             f"{fig['reference_frames']} frames, azimuth {fig['azimuth_deg']:.1f}°, preset "
             f"{fig['preset']}, {fig['candidates_per_frame']:.1f} candidates/frame"
             + ("" if fig.get("body_shape", "capsules") == "capsules" else
                f", capsules fitted to the {fig['body_shape']}"),
             "   posture error vs truth, degrees        mean    min    max     sd"]
    rows = [("best candidate (§8.2, Fig. 10)", "best_candidate"),
            ("selected after stage 4", "selected"),
            ("  its candidates, deviation unsmoothed", "selected_candidate"),
            ("no articulation, reference at true C", "no_articulation_true_C"),
            ("no articulation, at silhouette-DTW C", "no_articulation_dtw_C")]
    if "selected_inside" in fig["posture_deg"]:
        inside = fig["posture_deg"]["selected_inside"]["n"]
        rows[3:3] = [(f"  frames flagged inside ({inside})", "selected_inside"),
                     (f"  flagged outside ({fig['posture_deg']['selected_outside']['n']})",
                      "selected_outside")]
        if "no_articulation_true_C_inside" in fig["posture_deg"]:
            rows.insert(6, (f"  frames flagged inside ({inside})",
                            "no_articulation_true_C_inside"))
    for label, key in rows:
        s = fig["posture_deg"][key]
        lines.append(f"     {label:<36}{_f(s['mean'])} {_f(s['min'])} {_f(s['max'])} "
                     f"{_f(s['sd'])}")
    lines.append("     (paper, best candidate on synthetic Taichi: mean 7, range 2-15, s.d. 2.6)")
    if "tilt_error_deg" in fig:            # (not in a bench.json of an older version)
        lines += _tilt_lines(fig["tilt_error_deg"])
    for key, label in (("computed_vs_true_error", ""),
                       ("computed_vs_true_error_inside", "  frames flagged inside: ")):
        if key in fig:
            a = fig[key]
            lines.append(f"   {label or 'computed eps vs true eps: '}mean "
                         f"{a['computed_mean']:.2f}° vs {a['true_mean']:.2f}°, mean |diff| "
                         f"{a['mad']:.2f}°, bias {a['bias']:+.2f}°, Pearson r "
                         f"{_f(a['pearson'], '{:.2f}').strip()}")
    g = fig["joint_px"]["groups"]
    head = "".join(f"{k:>9}" for k in list(g))
    lines.append(f"   2-D joint error, px (Table 1: 2.0-6.1)  {head}")
    lines.append("     selected posture, mean (s.d.)      "
                 + "".join(f"{v['mean']:5.1f}({v['sd']:3.1f})" if v['sd'] < 10 else
                           f"{v['mean']:5.1f}({v['sd']:3.0f})" for v in g.values()))
    j = fig["joint_px"]["joints"]
    lines.append("     per joint (paper's order)          "
                 + " ".join(f"{k} {v:.1f}" for k, v in j.items()))
    lines.append(f"     placement (joints' mean) {fig['joint_px']['placement']:.1f}, posture "
                 f"(mean offset taken away) {fig['joint_px']['posture']:.1f}")
    nm = fig["C_error_frames_moving"]["stage2"]["frames"]
    lines.append(f"   C error, reference frames        mean      max   | {nm} moving frames: "
                 "mean    max")
    for label, key in (("stage 2", "stage2"), ("after stage 4", "stage4"),
                       ("stage 4, true postures", "stage4_true_postures"),
                       ("silhouette DTW baseline", "silhouette_dtw")):
        if key not in fig["C_error_frames"]:  # a bench.json from before the row
            continue
        c, m = fig["C_error_frames"][key], fig["C_error_frames_moving"][key]
        lines.append(f"     {label:<28}{_f(c['mean'], '{:7.1f}')}  {_f(c['max'], '{:7.1f}')}"
                     f"   |                  {_f(m['mean'], '{:7.1f}')}"
                     f"{_f(m['max'], '{:7.1f}')}")
    b = fig["boundaries"]
    lines.append("   performer boundaries, video frames (Table 2: within 2 frames)")
    lines.append(f"     true {b['true_frames']}  found {b['found_frames']}")
    unpaired = abs(b["estimated"] - b["true"])
    lines.append(f"     error mean {_f(b['mean'], '{:.1f}').strip()}, max "
                 f"{_f(b['max'], '{:.0f}').strip()} (interior boundaries paired in order; "
                 f"{b['estimated']} found, {b['true']} true"
                 + (f": {unpaired} {'found' if b['estimated'] > b['true'] else 'true'} "
                    "left unpaired, not in the mean" if unpaired else "") + ")")
    s, r = fig["seconds"], fig["frames_per_second"]
    lines.append("   speed, video frames/s:  " + "  ".join(
        f"{k} {r[k]:.2f} ({s[k]:.1f} s)" for k in ("stage2", "stage3", "stage4", "total")
        if k in r))
    lines.append(f"   rigid turn: true {fig['yaw_deg']['true']:.1f}°, found "
                 f"{fig['yaw_deg']['found']:.1f}°")
    return "\n".join(lines)


def format_summary(cases):
    """One line per case (dict name -> figures) of the headline figures (str)."""
    head = (f"{'case':<16}{'preset':>7}{'frames':>7}{'best':>7}{'sel':>7}{'noart':>7}"
            f"{'px':>6}{'C2':>7}{'C4':>7}{'Cdtw':>7}{'bnd':>6}{'fps':>7}")
    lines = ["== summary (degrees: best candidate, selected, no articulation at true C; "
             "px: 2-D joint error; C: mean error in reference frames at stage 2 / 4 / "
             "silhouette DTW; bnd: mean boundary error, video frames; fps: stages 2-4, "
             "the camera given or fitted apart)", head]
    for name, f in cases.items():
        p, c = f["posture_deg"], f["C_error_frames"]
        lines.append(
            f"{name:<16}{f['preset']:>7}{f['video_frames']:>7}"
            f"{p['best_candidate']['mean']:7.1f}{p['selected']['mean']:7.1f}"
            f"{p['no_articulation_true_C']['mean']:7.1f}"
            f"{f['joint_px']['groups']['all']['mean']:6.1f}{c['stage2']['mean']:7.1f}"
            f"{c['stage4']['mean']:7.1f}{c['silhouette_dtw']['mean']:7.1f}"
            f"{_f(f['boundaries']['mean'], '{:6.1f}')}{f['frames_per_second']['total']:7.2f}"
            + ("  *" if f["boundaries"]["estimated"] != f["boundaries"]["true"] else ""))
    if any(f["boundaries"]["estimated"] != f["boundaries"]["true"] for f in cases.values()):
        lines.append("* found and true boundaries differ in number: bnd is the mean over "
                     "the pairs alone (the case's table says how many are left unpaired)")
    return "\n".join(lines)


def _json_safe(x):
    if isinstance(x, dict):
        return {k: _json_safe(v) for k, v in x.items()}
    if isinstance(x, (list, tuple)):
        return [_json_safe(v) for v in x]
    if isinstance(x, (np.floating, float)):
        return float(x) if np.isfinite(x) else None
    if isinstance(x, np.integer):
        return int(x)
    return x


def _estimated(case, data, rng):
    """Stage 1 on the case's masks, as `sportsreg register` runs it -> CameraFit."""
    from ..core.pipeline import Config, fit_camera
    return fit_camera(data["reference"], data["masks"], fps=data["fps"],
                      config=Config(**dict(case.config)), rng=rng)


def _wrap180(deg):
    return float((deg + 180.0) % 360.0 - 180.0)


def camera_error(est, true):
    """Estimated vs true Camera -> dict: azimuth and elevation error (degrees), scale error (%)."""
    return {"azimuth_error_deg": _wrap180(est.azimuth - true.azimuth),
            "elevation_error_deg": float(est.elevation - true.elevation),
            "scale_error_pct": float(100 * (est.scale / true.scale - 1))}


CAMERA_TARGETS = {"azimuth_error_deg": 5.0, "scale_error_pct": 3.0}   # issue 5


def run_camera(args):
    """Stage 1 alone: the camera estimated from each case's silhouettes vs the true one.

    Stage 1 takes the performer to start in the reference's first posture: a
    clip that truly starts more than a second into the reference (a golfer's
    address may hold its first posture for a while) breaks that assumption and
    is marked, and counted apart. It also takes the performer to face as the
    reference does: a performer turned by ψ about the vertical
    has the silhouettes of the reference seen from the azimuth ψ away, so
    silhouettes fix only the azimuth relative to the performer's facing (stage
    2 finds the turn). Besides the error against the rendering camera, the
    table gives it relative to the true turn ("vs facing": the azimuth error
    minus the turn); the targets are counted on the former.
    """
    from ..core.io import write_json
    names = suite_cases("camera", args)
    out = {"schema": BENCH_SCHEMA, "suite": "camera", "source": args.source,
           "git_commit": _git_commit(), "targets": CAMERA_TARGETS, "cases": {}}
    what = {"core": "core silhouettes"}.get(args.source, args.source)
    print(f"stage 1 (camera) from the {what}, estimated vs true; targets: azimuth "
          f"within {CAMERA_TARGETS['azimuth_error_deg']:g} deg, scale within "
          f"{CAMERA_TARGETS['scale_error_pct']:g} %")
    print(f"  {'case':<16} {'azimuth':>8} {'vs facing':>9} {'elev.':>7} {'scale %':>8} "
          f"{'s':>5}  note   (errors: degrees, %; s: seconds)")
    for name in names:
        case = CASES[name]
        folder = prepare_case(case, args.cache, log=lambda *a: None)
        data = load_case(case, folder)
        t0 = time.perf_counter()
        if args.source == "core":
            data = dict(data, masks=core_silhouettes(data))
        if args.source in ("video", "video-noplate"):
            # the segmentation without a plate needs a camera for its prior: timed too
            data = from_video(case, folder, data, plate=args.source != "video-noplate",
                              estimate=True, rng=args.seed)
            fit = data["register_fit"]
        else:
            fit = _estimated(case, data, args.seed)
        fig = camera_error(fit.camera, data["camera"])
        turn = data["yaw_true_deg"]
        fig.update(seconds=time.perf_counter() - t0, ambiguous=fit.ambiguous, turn_deg=turn,
                   azimuth_vs_facing_deg=_wrap180(fig["azimuth_error_deg"] - turn),
                   start_seconds=float(data["C_true"][0] / data["reference"].fps),
                   met={k: abs(fig[k]) <= v for k, v in CAMERA_TARGETS.items()})
        fig["starts_elsewhere"] = fig["start_seconds"] > 1.0
        out["cases"][name] = fig
        note = [k.split("_")[0] + " missed" for k, ok in fig["met"].items() if not ok]
        if data.get("prior_camera") is not None:
            # the camera the plate-less segmentation's prior was drawn with
            fig["prior_camera"] = camera_error(data["prior_camera"], data["camera"])
            note.append(f"prior's camera: azimuth {fig['prior_camera']['azimuth_error_deg']:+.1f}"
                        f", scale {fig['prior_camera']['scale_error_pct']:+.1f} %")
        if fig["starts_elsewhere"]:
            note.append(f"starts {fig['start_seconds']:.1f} s into the reference")
        if fit.ambiguous:
            note.append("flagged ambiguous")
        if abs(turn) > 20.0:
            note.append(f"performer turned {turn:+.0f} deg from the reference")
        print(f"  {name:<16} {fig['azimuth_error_deg']:>+8.2f} "
              f"{fig['azimuth_vs_facing_deg']:>+9.2f} {fig['elevation_error_deg']:>+7.1f} "
              f"{fig['scale_error_pct']:>+8.2f} {fig['seconds']:>5.1f}  {'; '.join(note)}",
              flush=True)
    for label, group in (("all cases", list(out["cases"].values())),
                         ("cases that start as the reference does",
                          [c for c in out["cases"].values() if not c["starts_elsewhere"]])):
        if group:
            print(f"  {label}: azimuth met on {sum(c['met']['azimuth_error_deg'] for c in group)}"
                  f" of {len(group)}, scale on {sum(c['met']['scale_error_pct'] for c in group)}"
                  f" of {len(group)}")
    if args.json:
        write_json(args.json, out)
    return 0


SEGMENT_CASES = ("golf_take_02", "golf_take_03", "golf_warp_side", "golf_warp_face", "pitch_warp",
                 "kick_take_02")
# the cases a suite runs without --case (order: bench_order.ORDER_CASES)
DEFAULT_CASES = {"registration": SUITE, "segmentation": SEGMENT_CASES, "camera": SUITE,
                 "reverse": ("golf_take_02",), "candidates": ("golf_warp_side", "golf_warp_face")}


def run_segmentation(args):
    """IoU of the performer's segmentation from the RGB video against the true masks."""
    from ..core.io import write_json
    from ..core.pipeline import worker_pool
    names = suite_cases("segmentation", args)
    out = {"schema": BENCH_SCHEMA, "suite": "segmentation", "git_commit": _git_commit(),
           "cases": {}}
    print("segmentation from the RGB video vs the true masks (IoU per frame); bumped: the "
          f"plate moved by {_BUMP[0]:g}, {_BUMP[1]:g} px (a camera bumped after it was shot)")
    print(f"  {'case':<16} {'plate mean':>10} {'min':>6} {'fps':>6}   "
          f"{'no plate mean':>13} {'min':>6} {'fps':>6}   {'bumped mean':>11} {'found':>11}")
    # the worker processes that `sportsreg register` segments in
    with worker_pool() as pool:
        for name in names:
            out["cases"][name] = _segmentation_case(CASES[name], args.cache, pool)
    allp = [c["plate"]["iou_mean"] for c in out["cases"].values()]
    alln = [c["no_plate"]["iou_mean"] for c in out["cases"].values()]
    allb = [c["bumped"]["iou_mean"] for c in out["cases"].values()]
    print(f"  {'mean':<16} {np.mean(allp):>10.3f} {'':>6} {'':>6}   {np.mean(alln):>13.3f} "
          f"{'':>6} {'':>6}   {np.mean(allb):>11.3f}")
    if args.json:
        write_json(args.json, out)
    return 0


_BUMP = (25.0, -3.0)   # px: where the bench moves the plate for its "bumped" column


def _segmentation_case(case, cache, pool):
    """One case of :func:`run_segmentation`: print its row -> its figures."""
    import warnings
    import cv2
    from ..core.clip import segment_clip
    from ..core.segment import mask_iou, plate_offset, segment
    from ..core.video import open_video
    folder = prepare_case(case, cache, log=lambda *a: None)
    data = load_case(case, folder)
    truth = data["masks"]
    frames = np.stack(list(open_video(os.path.join(folder, "video.mp4"))))[:len(truth)]
    plate = cv2.cvtColor(cv2.imread(os.path.join(folder, "background.png")),
                         cv2.COLOR_BGR2RGB)
    row = {}
    t = time.perf_counter()
    with_plate = segment(frames, plate=plate, pool=pool).masks
    row["plate"] = (mask_iou(with_plate, truth), len(truth) / (time.perf_counter() - t))
    t = time.perf_counter()
    # as `sportsreg register` segments without a plate when the camera is given
    no_plate = segment_clip(frames, data["reference"], fps=data["fps"],
                            camera=data["camera"], pool=pool).masks
    row["no_plate"] = (mask_iou(no_plate, truth), len(truth) / (time.perf_counter() - t))
    # the plate from before a bump: the frames are it moved back by _BUMP
    bumped = cv2.warpAffine(plate, np.float32([[1, 0, _BUMP[0]], [0, 1, _BUMP[1]]]),
                            plate.shape[1::-1], borderMode=cv2.BORDER_REFLECT)
    dx, dy, *_ = plate_offset(frames, bumped)
    t = time.perf_counter()
    with warnings.catch_warnings():      # the move is said; here it is measured
        warnings.simplefilter("ignore")
        row["bumped"] = (mask_iou(segment(frames, plate=bumped, pool=pool).masks, truth),
                         len(truth) / (time.perf_counter() - t))
    p, q, b = row["plate"], row["no_plate"], row["bumped"]
    print(f"  {case.name:<16} {p[0].mean():>10.3f} {p[0].min():>6.3f} {p[1]:>6.1f}   "
          f"{q[0].mean():>13.3f} {q[0].min():>6.3f} {q[1]:>6.1f}   {b[0].mean():>11.3f} "
          f"{dx:>+5.1f},{dy:>+5.1f}")
    out = {k: {"iou_mean": float(v[0].mean()), "iou_min": float(v[0].min()),
               "frames_per_s": float(v[1])} for k, v in row.items()}
    out["bumped"]["offset_found_px"] = [dx, dy]
    return out


def _check_synthetic(case):
    from ..core.errors import InputError
    if case.kind not in ("warp", "long"):
        raise InputError(f"case {case.name} is a real take: the §8.2 protocol needs a "
                         "synthetic case (warp or long), whose truth is the reference "
                         "plus known deviations")


def protocol_candidates(case, data, *, preset, rng=0, workers=0, descent=0):
    """The paper's §8.2 protocol on a synthetic case: stage 3 alone on every frame,
    started from the reference at the true moment, so that the start differs from
    the truth by the case's deviations only (stage 2's C plays no part).

    With `descent` > 0, each frame's first candidate is also taken further by a
    greedy search on the exact d_S (`_descent`, that many proposals): whether
    a posture that explains the silhouette better is nearer the truth tells a
    search that stops short from an objective that cannot tell.

    Returns
    -------
    dict of float arrays, degrees against the truth unless noted: (T',)
    "best" (the best candidate), "estimate" (the first candidate, BP's
    estimate), "start"; (T', P) "parts_start", "parts_best" (per part);
    (T', P) "image_start", "image_first": the angle in the image between
    each part's projected axis and the truth's; (T',) "fit_truth",
    "fit_start", "fit_first": d_S of those postures drawn by core's body.
    With `descent`: "descent" (T',), "image_descent" (T', P), "fit_descent".
    """
    from ..core import silhouette as sil
    from ..core.body import Body
    from ..core.motion import sample_at
    from ..core.pipeline import Config, check_masks, stage3
    _check_synthetic(case)
    perf = data["performer"]
    reference = _reference_for(data["reference"], perf)
    body = Body.from_skeleton(reference.skeleton)
    camera = data["camera"]
    masks = check_masks(data["masks"], size=camera.size)
    start = sample_at(reference, data["C_true"])
    config = Config(preset=preset)
    results = stage3(masks, list(zip(start.rotations, start.root)), camera, body,
                     config.bp_params, seed=rng, workers=workers, chunk=config.chunk)
    true_rot = true_part_rotations(perf, body)
    start_rot = body.part_frames(*start.forward_kinematics())[0]
    parts_start = body.posture_error(start_rot, true_rot)
    out = {k: [] for k in ("best", "estimate", "parts_best", "image_first", "fit_truth",
                           "fit_start", "fit_first")}
    if descent:
        out.update(descent=[], image_descent=[], fit_descent=[])
    gen = np.random.default_rng(rng)
    for t, (cands, _) in enumerate(results):
        err = body.posture_error(cands.part_rotations, true_rot[t][None])
        out["best"].append(err.mean(-1).min())
        out["estimate"].append(err[0].mean())
        out["parts_best"].append(err[np.argmin(err.mean(-1))])
        out["image_first"].append(image_angle(body, camera, cands.part_rotations[0],
                                              true_rot[t]))
        obs = sil.Observation.from_mask(masks[t])
        out["fit_first"].append(_fit(body, camera, obs, cands.local_rotations[0],
                                     cands.root[0]))
        out["fit_start"].append(_fit(body, camera, obs, start.rotations[t], start.root[t]))
        out["fit_truth"].append(_fit(body, camera, obs, perf.rotations[t], perf.root[t]))
        if descent:
            local, d = _descent(body, camera, obs, cands.local_rotations[0], cands.root[0],
                                descent, gen)
            rot_d = body.part_frames(*body.skeleton.forward_kinematics(local, cands.root[0]))[0]
            out["descent"].append(body.posture_error(rot_d, true_rot[t]).mean())
            out["image_descent"].append(image_angle(body, camera, rot_d, true_rot[t]))
            out["fit_descent"].append(d)
    out = {k: np.asarray(v, dtype=float) for k, v in out.items()}
    out.update(start=parts_start.mean(-1), parts_start=parts_start,
               image_start=image_angle(body, camera, start_rot, true_rot))
    return out


def image_angle(body, camera, rot_a, rot_b):
    """(..., P) degrees between the image directions of parts' axes, rotations a and b."""
    from ..core import rotations as rot
    view = camera.rotation[:2]
    return rot.direction_angle(body.part_axes(rot_a) @ view.T, body.part_axes(rot_b) @ view.T)


def _fit(body, camera, obs, local, root):
    """d_S of the capsule body at a posture ((J, 3, 3) local rotations, (3,) root)."""
    from ..core import silhouette as sil
    return sil.silhouette_distance(sil.posture_mask(body, local, root, camera), obs)


def _descent(body, camera, obs, local, root, proposals, rng):
    """Greedy search on the exact d_S from a posture -> ((J, 3, 3) local rotations, d_S).

    Each proposal turns one part (with everything below it) about its joint
    by a random rotation, of spread 12° shrinking to 1.5°, and is kept when
    the capsule body's silhouette then scores a lower d_S. Not a stage of the
    pipeline: the candidates suite's measure of what the objective prefers.
    """
    from ..core import rotations as rot
    sk = body.skeleton
    local = np.array(local, dtype=float)
    g, _ = sk.forward_kinematics(local, root)
    best = _fit(body, camera, obs, local, root)
    movable = [int(j) for j in body.joint if sk.parents[j] >= 0]
    for k in range(proposals):
        j = movable[rng.integers(len(movable))]
        spread = np.radians(12.0) * 0.5 ** (3 * k / proposals)
        turn = rot.axis_angle_to_matrix(rng.normal(0, spread, 3))
        trial = local.copy()
        q = sk.parents[j]
        trial[j] = g[q].T @ turn @ g[j]  # the joint's world rotation turned by `turn`
        d = _fit(body, camera, obs, trial, root)
        if d < best:
            local, best = trial, d
            g, _ = sk.forward_kinematics(local, root)
    return local, best


def run_candidates(args):
    """§8.2: the best candidate of stage 3 started at the true moment."""
    from ..core import metrics as mt
    from ..core.body import Body
    from ..core.io import write_json
    # (--source and the cases were checked by _check_options: SUITE_SOURCES, suite_cases)
    names = suite_cases("candidates", args)
    out = {"schema": BENCH_SCHEMA, "suite": "candidates", "git_commit": _git_commit(),
           "cases": {}}
    for name in names:
        case = CASES[name]
        folder = prepare_case(case, args.cache, log=lambda *a: None)
        data = _cut(load_case(case, folder), args.frames)
        if args.source == "core":
            data = dict(data, masks=core_silhouettes(data))
        preset = args.preset or case.preset
        t0 = time.perf_counter()
        err = protocol_candidates(case, data, preset=preset, rng=args.seed,
                                  descent=args.descent)
        parts = Body.from_skeleton(data["reference"].skeleton).names
        fig = {k: mt.summary(v) for k, v in err.items() if v.ndim == 1}
        fig["parts"] = {n: {k: float(v[:, p].mean()) for k, v in err.items() if v.ndim == 2}
                        for p, n in enumerate(parts)}
        fig.update(preset=preset, descent_proposals=args.descent,
                   silhouettes="core" if args.source == "core" else "blender",
                   seconds=time.perf_counter() - t0)
        out["cases"][name] = fig
        _print_candidates(name, fig)
    if args.json:
        write_json(args.json, out)
    return 0


def core_silhouettes(data):
    """The case's true performer drawn by core's capsule body -> (T', H, W) bool masks.

    Stage 3 scores postures by that body, so against these masks the truth's
    d_S is 0: the best candidate's error is then what the search and the
    silhouette leave, with no Blender body to mismatch.
    """
    from ..core import silhouette as sil
    from ..core.body import Body
    perf = data["performer"]
    body = Body.from_skeleton(perf.skeleton)
    return np.stack([sil.posture_mask(body, local, root, data["camera"])
                     for local, root in zip(perf.rotations, perf.root)])


def _print_candidates(name, fig):
    print(f"{name}: stage 3 from the reference at the true moment (§8.2 protocol), "
          f"preset {fig['preset']}, {fig['best']['n']} frames, {fig['silhouettes']}'s "
          f"silhouettes, degrees against the truth:")
    rows = [("best candidate", "best"), ("BP estimate (first candidate)", "estimate"),
            ("start (the reference: the deviations)", "start")]
    if "descent" in fig:
        rows.append((f"first candidate after {fig['descent_proposals']} descent steps",
                     "descent"))
    for label, key in rows:
        s = fig[key]
        print(f"  {label:<40} mean {s['mean']:6.2f}  min {s['min']:6.2f}  max "
              f"{s['max']:6.2f}  sd {s['sd']:5.2f}")
    print("  (paper, synthetic Taichi: mean 7, range 2-15, s.d. 2.6)")
    fits = [("truth", "fit_truth"), ("start", "fit_start"), ("first candidate", "fit_first"),
            ("after descent", "fit_descent")]
    print("  d_S of core's body at:  " + "   ".join(
        f"{label} {fig[key]['mean']:.3f}" for label, key in fits if key in fig))
    image = [k for k in ("image_start", "image_first", "image_descent")
             if k in next(iter(fig["parts"].values()))]
    print(f"  per part, mean:        {'3-D start':>9} {'3-D best':>9}   in the image: "
          + " ".join(f"{k[6:]:>8}" for k in image))
    for part, v in fig["parts"].items():
        print(f"    {part:<20} {v['parts_start']:>9.1f} {v['parts_best']:>9.1f}"
              f"{'':16}" + " ".join(f"{v[k]:>8.1f}" for k in image))
    print(flush=True)


def run_reverse(args):
    """§8.4: the clip and the reference both run backwards must give the forward
    run's per-frame errors; a second seed gives the spread that alone makes."""
    from ..core.io import write_json
    from ..core.pipeline import Config, register
    names = suite_cases("reverse", args)
    out = {"schema": BENCH_SCHEMA, "suite": "reverse", "git_commit": _git_commit(),
           "cases": {}}
    for name in names:
        case = CASES[name]
        folder = prepare_case(case, args.cache, log=lambda *a: None)
        data = _cut(load_case(case, folder), args.frames,
                    open_end=bool(dict(case.config).get("open_end")))
        config = Config(preset=args.preset or case.preset, **dict(case.config))
        reference, masks = data["reference"], data["masks"]

        def errors(reference, masks, config, seed):
            return register(reference, masks, camera=data["camera"], fps=data["fps"],
                            config=config, rng=seed).error_deg

        forward = errors(reference, masks, config, args.seed)
        backward = errors(reference.frames(slice(None, None, -1)),
                          np.ascontiguousarray(masks[::-1]),
                          reversed_config(config, reference.n_frames), args.seed)[::-1]
        reseeded = errors(reference, masks, config, args.seed + 1)
        fig = {"frames": len(forward), "mean_error_deg": {
                   "forward": float(forward.mean()), "reverse": float(backward.mean()),
                   "forward_next_seed": float(reseeded.mean())}}
        for key, other in (("reverse", backward), ("next_seed", reseeded)):
            diff = np.abs(forward - other)
            fig[key] = {"mean_abs_diff_deg": float(diff.mean()),
                        "max_abs_diff_deg": float(diff.max()),
                        "within_1deg": float(np.mean(diff <= 1.0))}
        out["cases"][name] = fig
        r, n = fig["reverse"], fig["next_seed"]
        print(f"{name}: per-frame posture error, {len(forward)} frames: forward "
              f"{forward.mean():.2f} deg, clip and reference run backwards "
              f"{backward.mean():.2f}: mean |diff| {r['mean_abs_diff_deg']:.2f} deg, max "
              f"{r['max_abs_diff_deg']:.2f}, {100 * r['within_1deg']:.0f}% of frames within 1 "
              f"deg (forward with seed {args.seed + 1}: mean |diff| "
              f"{n['mean_abs_diff_deg']:.2f}, max {n['max_abs_diff_deg']:.2f}, "
              f"{100 * n['within_1deg']:.0f}% within 1 deg)")
    if args.json:
        write_json(args.json, out)
    return 0


def reversed_config(config, n_ref):
    """`config` for the clip and a reference of `n_ref` frames both run backwards:
    an open begin is an open end, and given reference boundaries are mirrored."""
    import dataclasses
    bounds = config.boundaries
    if bounds is not None:
        bounds = tuple(sorted(n_ref - 1 - b for b in bounds))
    return dataclasses.replace(config, open_begin=config.open_end, open_end=config.open_begin,
                               boundaries=bounds)


def from_video(case, folder, data, *, plate=True, estimate=False, rng=0):
    """Replace the true masks by a segmentation of the case's RGB video (issue 5), and
    optionally the true camera (kept for the truth) by an estimated one
    (``register_fit``, ``register_camera``).

    The segmentation and the camera come from :func:`.core.clip.segment_clip`, as
    in `sportsreg register`: without the plate, its priors are drawn with the true
    camera when the camera is not estimated, else with the camera fitted to the
    segmentation before; the estimated camera is the one fitted to the final masks.
    """
    import cv2
    from ..core.clip import segment_clip
    from ..core.pipeline import Config, worker_pool
    from ..core.video import open_video
    n = len(data["masks"])
    frames = np.stack(list(open_video(os.path.join(folder, "video.mp4"))))[:n]
    bg = None
    if plate:
        bg = cv2.cvtColor(cv2.imread(os.path.join(folder, "background.png")), cv2.COLOR_BGR2RGB)
    config = Config(**dict(case.config))
    with worker_pool(config.workers) as pool:
        found = segment_clip(frames, data["reference"], fps=data["fps"], plate=bg,
                             camera=None if estimate else data["camera"], config=config,
                             rng=rng, pool=pool)
    data = dict(data, masks=found.masks)
    if estimate:
        data["register_fit"] = found.fit
        data["register_camera"] = found.camera
        if not plate:
            data["prior_camera"] = found.prior_camera
    return data


def run_suite(names, *, cache, preset=None, frames=None, json_path=None, rng=0, log=print,
              register=None, source="masks", estimate=False, body_shape="standard"):
    """Render (once) and register each named case; print its table; add its figures
    to bench.json.

    source : "masks" (the true masks), "video" (segmented from the RGB video with
    the clean plate), "video-noplate", or "core" (the truth drawn by core's body,
    :func:`core_silhouettes`); estimate : estimate the camera. frames : the first
    N >= 2 video frames of each case (None: all; `sportsreg bench` checks --frames).

    `json_path` (default <cache>/bench.json) keeps the figures of every case run
    into it: after each case, its figures replace that case's own from an earlier
    run and the other cases' stay, so a run of a few cases, or one stopped part-way,
    loses none. Each case's "run" says when, at which commit and with which frame
    limit it ran; the top-level "started", "git_commit" and "frames_limit" are the
    latest run's.

    Returns
    -------
    dict, the figures written (schema sportsreg.bench/1): this run's cases and
    those kept from earlier runs.
    """
    from ..core.io import write_json
    check_case_names(names)
    json_path = os.fspath(json_path or os.path.join(cache, "bench.json"))
    _earlier_figures(json_path)  # a file this run cannot add to is refused before any work
    this_run = {"started": time.strftime("%Y-%m-%dT%H:%M:%SZ", time.gmtime()),
                "git_commit": _git_commit(), "frames_limit": frames,
                "cpu_count": os.cpu_count()}
    out = {"schema": BENCH_SCHEMA, "cpu_count": this_run["cpu_count"],
           "cache": os.fspath(cache), "frames_limit": frames,
           "git_commit": this_run["git_commit"], "started": this_run["started"], "cases": {}}
    written = out
    for name in names:
        case = CASES[name]
        t = time.perf_counter()
        folder = prepare_case(case, cache, log=log)
        data = _cut(load_case(case, folder), frames,
                    open_end=bool(dict(case.config).get("open_end")))
        if source in ("video", "video-noplate"):
            data = from_video(case, folder, data, plate=source == "video", estimate=estimate,
                              rng=rng)
        else:
            if source == "core":
                data = dict(data, masks=core_silhouettes(data))
            if estimate:
                data = dict(data, register_camera=_estimated(case, data, rng).camera)
        body_file = mesh_body_file(case, folder, data, log) if body_shape == "mesh" else None
        fig = evaluate(case, data, preset=preset or case.preset, rng=rng, register=register,
                       progress=_progress(), body_file=body_file)
        fig["folder"] = os.fspath(folder)
        fig["source"] = source
        if "register_camera" in data:
            fig["camera_estimate"] = camera_error(data["register_camera"], data["camera"])
            log(f"   camera estimated: azimuth error {fig['camera_estimate']['azimuth_error_deg']:+.1f} "
                f"deg, scale error {fig['camera_estimate']['scale_error_pct']:+.1f}%")
        fig["wall_seconds"] = time.perf_counter() - t
        fig["run"] = this_run
        out["cases"][name] = fig
        log(format_case(fig))
        # after every case: partial runs keep figures. Read again just before: another
        # run into the same file may have added cases since this one started
        written = _json_safe(dict(out, cases={**_earlier_figures(json_path), **out["cases"]}))
        write_json(json_path, written)
    if len(out["cases"]) > 1:
        log(format_summary(out["cases"]))
    others = [n for n in written["cases"] if n not in out["cases"]]
    log(f"figures written to {json_path}"
        + (f", beside those of {', '.join(others)} from earlier runs" if others else ""))
    return written


def _earlier_figures(path):
    """{case: figures} of the registration bench file at `path` ({} when there is none).

    InputError when the file is something else: writing this run's figures over it
    would lose what it holds.
    """
    from ..core.errors import InputError
    from ..core.io import read_json
    if not os.path.exists(path):
        return {}
    old = read_json(path, "the bench's figures")
    if not (isinstance(old, dict) and old.get("schema") == BENCH_SCHEMA
            and old.get("suite", "registration") == "registration"
            and isinstance(old.get("cases"), dict)):
        raise InputError(f"not a {BENCH_SCHEMA} file of the registration suite, to which "
                         "this run would add its cases' figures: name another --json, or "
                         "move this one away", source=path)
    return old["cases"]


def _git_commit():
    """The checkout's commit (None outside git): figures change with the code."""
    import subprocess
    try:
        res = subprocess.run(["git", "-C", REPO, "rev-parse", "HEAD"], capture_output=True,
                             text=True, timeout=10)
    except (OSError, subprocess.SubprocessError):
        return None
    return res.stdout.strip() or None


def _progress():
    last = {}

    def report(stage, done, total):
        now = time.perf_counter()
        if done >= total or now - last.get(stage, 0) > 30:
            last[stage] = now
            print(f"   .. {stage} {done}/{total}", file=sys.stderr, flush=True)
    return report
