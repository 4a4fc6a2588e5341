"""``sportsreg synth``: render a performer video with ground truth from mocap.

Two ways to get a performer:

* ``--performer TAKE.bvh``: a real take, resampled to the video rate (its true
  C(t') is the resampling itself, in the take's own frames);
* ``--reference REF.bvh --warp-seed N``: the reference played through a smooth
  random time warp (local speed 0.6-1.6), with smooth random joint deviations
  (``--deviation-deg``, the paper's §8.2 uses 20) and optional "coaching"
  deviations on named joints (``--coach-joints``, ``--coach-deg``).

The output folder holds video.mp4, background.png (the clean plate),
masks/00000.png..., truth.json (core.synth schema) and performer.bvh (the
motion rendered). It is written in a temporary folder beside ``--out`` and
renamed at the end, so a failure leaves nothing half-written.

This module must not import bpy at import time (the CLI imports it to build
its arguments); bpy is imported inside :func:`run`.
"""

import os
import shutil
import tempfile
import time
from pathlib import Path

import numpy as np

__all__ = ["add_arguments", "run", "frame_camera"]

_FPS_CHOICES = (25, 30, 50, 60)


def add_arguments(parser):
    src = parser.add_mutually_exclusive_group(required=True)
    src.add_argument("--performer", metavar="TAKE.bvh",
                     help="a real performer take to render as it is")
    src.add_argument("--reference", metavar="REF.bvh",
                     help="a reference take to time-warp and deviate (needs --warp-seed)")
    parser.add_argument("--warp-seed", type=int, metavar="N",
                        help="seed of the time warp and the deviations (with --reference)")
    parser.add_argument("--deviation-deg", type=float, default=20.0, metavar="DEG",
                        help="bound of the smooth random joint deviations, degrees "
                        "(default 20, as the paper's §8.2; 0 for none)")
    parser.add_argument("--deviation-joints", metavar="J1,J2|parts",
                        help="joints that get the random deviations (default: all but the "
                        "root; 'parts': the drive joints of the body parts, the articulations "
                        "the posture error measures)")
    parser.add_argument("--coach-joints", metavar="J1,J2",
                        help="joints that get a systematic 'coaching' deviation")
    parser.add_argument("--coach-deg", type=float, default=25.0, metavar="DEG",
                        help="peak angle of the coaching deviation (default 25)")
    parser.add_argument("--boundaries", metavar="F1,F2,...",
                        help="reference segment boundary frames to map into the truth")
    parser.add_argument("--scale", type=float, default=0.05644,
                        help="BVH units to metres (default 0.05644, CMU; 0.01 for cm)")
    parser.add_argument("--azimuth", type=float, default=30.0, help="camera azimuth, degrees")
    parser.add_argument("--elevation", type=float, default=5.0,
                        help="camera elevation, degrees (positive looks down)")
    parser.add_argument("--size", default="320x240", metavar="WxH", help="image size")
    parser.add_argument("--fps", type=int, default=30, choices=_FPS_CHOICES,
                        help="video frame rate")
    parser.add_argument("--frames", type=int, metavar="N",
                        help="render only the first N video frames (the warp is made for "
                        "the whole take, then cut)")
    parser.add_argument("--margin", type=float, default=0.08,
                        help="image fraction left free on each side (default 0.08)")
    parser.add_argument("--out", required=True, metavar="DIR", help="output folder")
    parser.add_argument("--force", action="store_true",
                        help="replace an existing non-empty output folder")


def _size(text):
    from ..core.errors import InputError
    try:
        w, h = (int(v) for v in text.lower().split("x"))
    except ValueError:
        raise InputError(f"--size must be WIDTHxHEIGHT, e.g. 320x240, got {text!r}") from None
    if w < 16 or h < 16:
        raise InputError(f"--size {text!r} is too small (at least 16x16)")
    return w, h


def frame_camera(points, *, azimuth, elevation, size, margin=0.08, pad=0.15):
    """A core Camera that frames every point with a margin.

    Parameters
    ----------
    points : (..., 3) world points (all joints over all frames), metres.
    azimuth, elevation : float, degrees, keyword-only.
    size : (2,) int (w, h), keyword-only.
    margin : float, keyword-only, image fraction kept free on each side.
    pad : float, keyword-only, metres added around the joints for the body's flesh.

    Returns
    -------
    Camera
    """
    from ..core.camera import Camera
    from ..core.errors import InputError
    p = np.asarray(points, dtype=float).reshape(-1, 3)
    p = p[np.all(np.isfinite(p), axis=1)]
    if not len(p):
        raise InputError("no finite joint positions to frame")
    cam = Camera(azimuth, elevation, 1.0, (0.0, 0.0), size)
    r, u = cam.rotation[0], cam.rotation[1]
    a, b = p @ r, p @ u
    w, h = size
    extent_x = np.ptp(a) + 2 * pad
    extent_y = np.ptp(b) + 2 * pad
    scale = min(w * (1 - 2 * margin) / extent_x, h * (1 - 2 * margin) / extent_y)
    target = (a.min() + a.max()) / 2 * r + (b.min() + b.max()) / 2 * u
    return Camera(azimuth, elevation, float(scale), (0.0, 0.0), size).looking_at(target)


def _names(text):
    return [t.strip() for t in (text or "").split(",") if t.strip()]


def _build(args):
    """Read and synthesise in core (no bpy) -> dict of everything to render and write."""
    from ..core import synth
    from ..core.bvh import read_bvh
    from ..core.errors import InputError

    path = args.performer or args.reference
    if args.frames is not None and args.frames < 1:
        raise InputError(f"--frames must be at least 1, got {args.frames}")
    take = read_bvh(path, scale=args.scale)
    if take.n_frames < 2:
        raise InputError(f"the take has {take.n_frames} frame: no usable frames to "
                         "render (need at least 2)", source=path)
    fps = float(args.fps)
    deviation = {}
    if args.performer:
        if args.warp_seed is not None or args.coach_joints:
            raise InputError("--warp-seed and --coach-joints go with --reference, "
                             "not --performer")
        n = synth.video_frame_count(take.n_frames, reference_fps=take.fps, video_fps=fps)
        warp = np.minimum(np.arange(n) * take.fps / fps, take.n_frames - 1)
        seeds = np.random.SeedSequence(0).spawn(4)
        dev = None
    else:
        if args.warp_seed is None:
            raise InputError("--reference needs --warp-seed N (the seed of the time warp "
                             "and deviations)")
        for name in _names(args.coach_joints):
            if name not in take.skeleton.names:
                raise InputError(f"--coach-joints: the take has no joint {name!r}",
                                 source=path)
        if args.coach_joints is not None and not _names(args.coach_joints):
            raise InputError("--coach-joints names no joint")
        seeds = np.random.SeedSequence(args.warp_seed).spawn(4)
        n = synth.video_frame_count(take.n_frames, reference_fps=take.fps, video_fps=fps)
        warp = synth.time_warp(take.n_frames, n, reference_fps=take.fps, video_fps=fps,
                               rng=seeds[0])
        dev = np.zeros((n, take.skeleton.n_joints, 3))
        if args.deviation_deg > 0:
            joints = None
            if args.deviation_joints == "parts":
                from ..core.body import Body
                body = Body.from_skeleton(take.skeleton)
                joints = [take.skeleton.names[j] for j in body.joint[1:]]
            elif args.deviation_joints:
                joints = _names(args.deviation_joints)
            dev += synth.random_deviations(n, take.skeleton, max_deg=args.deviation_deg,
                                           joints=joints, rng=seeds[1])
            deviation["random_max_deg"] = args.deviation_deg
            deviation["random_joints"] = joints or "all"
        if args.coach_joints:
            joints = _names(args.coach_joints)
            dev += synth.coaching_deviations(n, take.skeleton, joints,
                                             max_deg=args.coach_deg, rng=seeds[2])
            deviation.update(coach_joints=joints, coach_deg=args.coach_deg)
        deviation["seed"] = args.warp_seed
    if args.frames is not None:
        if args.frames > len(warp):
            raise InputError(f"--frames {args.frames}: the take makes only {len(warp)} video "
                             f"frames at {fps:g} fps", source=path)
        warp = warp[:args.frames]
        dev = None if dev is None else dev[:args.frames]
    perf = synth.performer_motion(take, warp, video_fps=fps, deviations=dev)
    try:
        bounds = [float(b) for b in _names(args.boundaries)]
    except ValueError:
        raise InputError(f"--boundaries must be frame numbers, got {args.boundaries!r}") from None
    return {"take": take, "perf": perf, "warp": warp, "fps": fps, "path": path,
            "boundaries": bounds, "deviation": deviation, "seeds": seeds}


def _prepare_out(out, force):
    """-> (final Path, temporary Path beside it); checks before any work is done."""
    from ..core.errors import InputError
    out = Path(out).resolve()
    if out.exists() and not out.is_dir():
        raise InputError("output exists and is not a folder", source=str(out))
    if out.is_dir() and any(out.iterdir()) and not force:
        raise InputError("output folder is not empty (pass --force to replace it)",
                         source=str(out))
    parent = out.parent
    if not parent.is_dir():
        raise InputError("the output folder's parent does not exist", source=str(parent))
    try:
        tmp = Path(tempfile.mkdtemp(prefix=f".{out.name}.tmp-", dir=parent))
    except OSError as e:
        raise InputError(f"cannot write the output folder here: {e.strerror}",
                         source=str(out)) from None
    return out, tmp


def _check_video(path, n, size):
    import cv2
    from ..core.errors import SportsRegError
    cap = cv2.VideoCapture(str(path))
    count = 0
    try:
        while True:
            ok, frame = cap.read()
            if not ok:
                break
            if (frame.shape[1], frame.shape[0]) != tuple(size):
                raise SportsRegError(f"{path}: decoded frame {count} is "
                                     f"{frame.shape[1]}x{frame.shape[0]}, not {size}")
            count += 1
    finally:
        cap.release()
    if count != n:
        raise SportsRegError(f"{path}: decodes to {count} frames, {n} were written")


def run(args):
    import cv2
    import bpy  # noqa: F401  (the rendering needs Blender)
    from ..core import synth
    from ..core.bvh import write_bvh
    from ..core.video import write_video
    from . import blender_io, render

    t_start = time.perf_counter()
    size = _size(args.size)
    out, tmp = _prepare_out(args.out, args.force)
    try:
        job = _build(args)
        perf, warp = job["perf"], job["warp"]
        sk = perf.skeleton
        g, pos = perf.forward_kinematics()
        tips = sk.tip_positions(g, pos)
        camera = frame_camera(np.concatenate([pos, tips], axis=1), azimuth=args.azimuth,
                              elevation=args.elevation, size=size, margin=args.margin)

        # the motion actually rendered, through Blender's own importer
        bvh_path = tmp / "performer.bvh"
        write_bvh(bvh_path, perf, scale=args.scale)
        blender_io.reset_scene()
        arm = blender_io.import_bvh(bvh_path, scale=args.scale)
        frames = np.arange(perf.n_frames) + 1
        seen = blender_io.joint_positions(arm, sk.names, frames)
        err = np.abs(seen - pos).max()
        if err > 1e-4:
            raise RuntimeError(f"Blender's pose differs from core's truth by {err:.2e} m")
        render.make_body(arm)
        render.make_camera(camera)

        times = {}
        t0 = time.perf_counter()
        masks = render.render_masks(frames, times=times)
        rgba = render.render_colour(frames, times=times)
        background = render.background_image(size, rng=job["seeds"][3])
        video = render.composite(rgba, background)
        times["render_s"] = time.perf_counter() - t0

        write_video(tmp / "video.mp4", video, job["fps"])
        _check_video(tmp / "video.mp4", len(video), size)
        cv2.imwrite(str(tmp / "background.png"), cv2.cvtColor(background, cv2.COLOR_RGB2BGR))
        (tmp / "masks").mkdir()
        for k, m in enumerate(masks):
            cv2.imwrite(str(tmp / "masks" / f"{k:05d}.png"), m.astype(np.uint8) * 255)
        take = job["take"]
        truth = synth.truth_dict(
            names=sk.names, positions=pos, warp=warp, camera=camera, fps=job["fps"],
            reference_frames=take.n_frames, reference_fps=take.fps,
            boundaries=job["boundaries"], source=job["path"],
            deviation=job["deviation"])
        truth["mode"] = "performer" if args.performer else "reference"
        truth["bvh_scale"] = args.scale
        truth["render_seconds_per_frame"] = {k: v for k, v in times.items()
                                             if k.endswith("per_frame")}
        synth.write_truth(tmp / "truth.json", truth)

        if out.exists():  # empty, or --force: swap, then drop the old one
            old = Path(tempfile.mkdtemp(prefix=f".{out.name}.old-", dir=out.parent))
            os.replace(out, old)
            os.replace(tmp, out)
            shutil.rmtree(old, ignore_errors=True)
        else:
            os.replace(tmp, out)
    except BaseException:
        shutil.rmtree(tmp, ignore_errors=True)
        raise
    print(f"sportsreg synth: {len(video)} frames {size[0]}x{size[1]} at {job['fps']:g} fps "
          f"-> {out}  (mask {times['mask_s_per_frame']:.3f} s/frame, colour "
          f"{times['colour_s_per_frame']:.3f} s/frame, total "
          f"{time.perf_counter() - t_start:.1f} s)")
    return 0
