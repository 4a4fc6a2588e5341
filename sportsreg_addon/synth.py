"""``sportsreg synth``: render a performer video with ground truth from mocap.

Two ways to get a performer:

* ``--performer TAKE.bvh``: a real take, resampled to the video rate (its true
  C(t') is the resampling itself, in the take's own frames);
* ``--reference REF.bvh --warp-seed N``: the reference played through a smooth
  random time warp (local speed 0.6-1.6), with smooth random joint deviations
  (``--deviation-deg``, the paper's §8.2 uses 20) and optional "coaching"
  deviations on named joints (``--coach-joints``, ``--coach-deg``).

The output folder holds video.mp4, background.png (the clean plate),
masks/00000.png..., truth.json (core.synth schema), performer.bvh (the
motion rendered) and the stamp .sportsreg-synth. It is written in a temporary
folder beside ``--out`` and renamed at the end, so a failure leaves nothing
half-written. ``--force`` replaces only a folder synth stamped that holds
nothing else: never a folder of the user's, nor one holding an input.

This module must not import bpy at import time (the CLI imports it to build
its arguments); bpy is imported inside :func:`run`.
"""

import os
import re
import shutil
import tempfile
import time
from pathlib import Path

import numpy as np

__all__ = ["add_arguments", "run", "frame_camera"]

_FPS_CHOICES = (25, 30, 50, 60)
DEVIATION_DEG, COACH_DEG = 20.0, 25.0  # used with --reference when not given
MIN_SIDE, MAX_SIDE = 16, 4096  # --size, pixels a side
MAX_DEG = 180.0  # a joint turned further is turned less the other way round
FAR = 1000.0  # metres: beyond, Blender's float32 is coarser than the 0.1 mm pose check
STAMP = ".sportsreg-synth"  # marks a folder synth wrote: --force may replace it
OUTPUTS = ("video.mp4", "background.png", "masks", "truth.json", "performer.bvh", STAMP)


def add_arguments(parser):
    src = parser.add_mutually_exclusive_group(required=True)
    src.add_argument("--performer", metavar="TAKE.bvh",
                     help="a real performer take to render as it is")
    src.add_argument("--reference", metavar="REF.bvh",
                     help="a reference take to time-warp and deviate (needs --warp-seed)")
    parser.add_argument("--warp-seed", type=int, metavar="N",
                        help="seed of the time warp and the deviations (with --reference)")
    parser.add_argument("--deviation-deg", type=float, metavar="DEG",
                        help="bound of the smooth random joint deviations, degrees, 0 to "
                        f"180 (default {DEVIATION_DEG:g}, as the paper's §8.2; 0 for none)")
    parser.add_argument("--deviation-joints", metavar="J1,J2|parts",
                        help="joints that get the random deviations (default: all but the "
                        "root; 'parts': the drive joints of the body parts, the articulations "
                        "the posture error measures)")
    parser.add_argument("--coach-joints", metavar="J1,J2",
                        help="joints that get a systematic 'coaching' deviation")
    parser.add_argument("--coach-deg", type=float, metavar="DEG",
                        help="peak angle of the coaching deviation, degrees, 0 to 180 "
                        f"(default {COACH_DEG:g})")
    parser.add_argument("--boundaries", metavar="F1,F2,...",
                        help="segment boundary frames of the take (increasing whole "
                        "numbers) to map into the truth")
    parser.add_argument("--scale", type=float, default=0.05644,
                        help="BVH units to metres (default 0.05644, CMU; 0.01 for cm)")
    parser.add_argument("--azimuth", type=float, default=30.0, help="camera azimuth, degrees")
    parser.add_argument("--elevation", type=float, default=5.0,
                        help="camera elevation, degrees (positive looks down)")
    parser.add_argument("--size", default="320x240", metavar="WxH",
                        help=f"image size, even numbers from {MIN_SIDE} to {MAX_SIDE} "
                        "(default 320x240)")
    parser.add_argument("--fps", type=int, default=30, choices=_FPS_CHOICES,
                        help="video frame rate")
    parser.add_argument("--frames", type=int, metavar="N",
                        help="render only the first N video frames (the warp is made for "
                        "the whole take, then cut)")
    parser.add_argument("--margin", type=float, default=0.08,
                        help="image fraction left free on each side, 0 to below 0.5 "
                        "(default 0.08)")
    parser.add_argument("--out", required=True, metavar="DIR", help="output folder")
    parser.add_argument("--force", action="store_true",
                        help="replace an earlier synth output folder (one holding only "
                        "what synth writes)")


def _size(text):
    from ..core.errors import InputError
    try:
        w, h = (int(v) for v in text.lower().split("x"))
    except ValueError:
        raise InputError(f"--size must be WIDTHxHEIGHT, e.g. 320x240, got {text!r}") from None
    if not (MIN_SIDE <= w <= MAX_SIDE and MIN_SIDE <= h <= MAX_SIDE):
        # beyond, Blender's GPU buffers (16384 a side where measured) or MPEG-4
        # (8191) give out, and every frame is held in memory
        raise InputError(f"--size must be from {MIN_SIDE} to {MAX_SIDE} pixels a side, "
                         f"got {text!r}")
    if w % 2 or h % 2:
        # the MPEG-4 video is 4:2:0: OpenCV's writer would cut an odd side by a pixel
        raise InputError(f"--size must have an even width and height (the video stores "
                         f"its colour at half resolution), got {text!r}")
    return w, h


def _check_options(args):
    """The options, checked before any work -> (w, h) image size.

    InputError naming the option; what needs the take is checked in :func:`_build`.
    """
    from ..core.errors import InputError
    size = _size(args.size)
    if args.frames is not None and args.frames < 1:
        raise InputError(f"--frames must be at least 1, got {args.frames}")
    if not (np.isfinite(args.scale) and args.scale > 0):
        raise InputError(f"--scale must be a positive number (metres per BVH unit), "
                         f"got {args.scale!r}")
    for option, value in (("--azimuth", args.azimuth), ("--elevation", args.elevation)):
        if not np.isfinite(value):
            raise InputError(f"{option} must be a finite number of degrees, got {value!r}")
    if not -90.0 <= args.elevation <= 90.0:
        raise InputError(f"--elevation must be within -90 and 90 degrees (positive looks "
                         f"down), got {args.elevation!r}")
    if not 0.0 <= args.margin < 0.5:  # NaN fails too
        raise InputError(f"--margin must be a number >= 0 and < 0.5 (the image fraction "
                         f"left free on each side), got {args.margin!r}")
    _frames(args.boundaries)
    warping = (("--warp-seed", args.warp_seed), ("--deviation-deg", args.deviation_deg),
               ("--deviation-joints", args.deviation_joints),
               ("--coach-joints", args.coach_joints), ("--coach-deg", args.coach_deg))
    if args.performer:
        given = [option for option, value in warping if value is not None]
        if given:
            raise InputError(f"{', '.join(given)}: only for --reference (the time warp and "
                             "deviations of a reference), not --performer")
        return size
    if args.warp_seed is None:
        raise InputError("--reference needs --warp-seed N (the seed of the time warp "
                         "and deviations)")
    if args.warp_seed < 0:
        raise InputError(f"--warp-seed must be a whole number >= 0, got {args.warp_seed}")
    for option, value in (("--deviation-deg", args.deviation_deg),
                          ("--coach-deg", args.coach_deg)):
        if value is not None and not 0.0 <= value <= MAX_DEG:
            raise InputError(f"{option} must be from 0 to {MAX_DEG:g} degrees (a joint "
                             f"turned further is turned less the other way round), "
                             f"got {value!r}")
    for option, text in (("--deviation-joints", args.deviation_joints),
                         ("--coach-joints", args.coach_joints)):
        if text is not None and not _names(text):
            raise InputError(f"{option} names no joint")
    if args.deviation_joints is not None and args.deviation_deg == 0:
        raise InputError("--deviation-joints picks the joints of the random deviations, "
                         "and --deviation-deg 0 makes none; leave one out")
    if args.coach_deg is not None and args.coach_joints is None:
        raise InputError("--coach-deg is the peak angle of the coaching deviation of "
                         "--coach-joints; add --coach-joints, or leave it out")
    return size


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
    if not 0.0 <= margin < 0.5:
        raise InputError(f"margin must be a number >= 0 and < 0.5, got {margin!r}")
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
    if not (np.isfinite(scale) and scale > 0):
        raise InputError(f"the points span {max(extent_x, extent_y):.3g} m: too far apart "
                         "to frame")
    target = (a.min() + a.max()) / 2 * r + (b.min() + b.max()) / 2 * u
    return Camera(azimuth, elevation, float(scale), (0.0, 0.0), size).looking_at(target)


def _names(text):
    return [t.strip() for t in (text or "").split(",") if t.strip()]


def _frames(text):
    """--boundaries -> list of int (empty when not given); InputError unless whole numbers."""
    from ..core.errors import InputError
    if text is None:
        return []
    try:
        frames = [float(b) for b in _names(text)]
    except ValueError:
        frames = [np.nan]
    if not frames or not all(np.isfinite(b) and b == round(b) for b in frames):
        raise InputError(f"--boundaries must be whole frame numbers separated by commas, "
                         f"got {text!r}")
    return [int(b) for b in frames]


def _build(args):
    """Read and synthesise in core (no bpy) -> dict of everything to render and write.

    The options are checked already (:func:`_check_options`); here what needs the take.
    """
    from ..core import synth
    from ..core.boundaries import check_boundaries
    from ..core.bvh import read_bvh
    from ..core.errors import InputError

    path = args.performer or args.reference
    take = read_bvh(path, scale=args.scale)
    if take.n_frames < 2:
        raise InputError(f"the take has {take.n_frames} frame: no usable frames to "
                         "render (need at least 2)", source=path)
    bounds = _frames(args.boundaries)
    if bounds:
        try:
            check_boundaries(bounds, take.n_frames, name="--boundaries")
        except InputError as e:  # the frames are the take's: name it
            raise InputError(str(e), source=path) from None
    fps = float(args.fps)
    deviation = {}
    n = synth.video_frame_count(take.n_frames, reference_fps=take.fps, video_fps=fps)
    if args.performer:
        warp = np.minimum(np.arange(n) * take.fps / fps, take.n_frames - 1)
        seeds = np.random.SeedSequence(0).spawn(4)
        dev = None
    else:
        max_deg = DEVIATION_DEG if args.deviation_deg is None else args.deviation_deg
        coach_deg = COACH_DEG if args.coach_deg is None else args.coach_deg
        joints = None
        if args.deviation_joints == "parts":
            from ..core.body import Body
            body = Body.from_skeleton(take.skeleton)
            joints = [take.skeleton.names[j] for j in body.joint[1:]]
        elif args.deviation_joints is not None:
            joints = _names(args.deviation_joints)
        for option, names in (("--deviation-joints", joints),
                              ("--coach-joints", _names(args.coach_joints))):
            for name in names or ():
                if name not in take.skeleton.names:
                    raise InputError(f"{option}: the take has no joint {name!r}",
                                     source=path)
        seeds = np.random.SeedSequence(args.warp_seed).spawn(4)
        warp = synth.time_warp(take.n_frames, n, reference_fps=take.fps, video_fps=fps,
                               rng=seeds[0])
        dev = np.zeros((n, take.skeleton.n_joints, 3))
        if max_deg > 0:
            dev += synth.random_deviations(n, take.skeleton, max_deg=max_deg,
                                           joints=joints, rng=seeds[1])
            deviation["random_max_deg"] = max_deg
            deviation["random_joints"] = joints or "all"
        if args.coach_joints:
            coach = _names(args.coach_joints)
            dev += synth.coaching_deviations(n, take.skeleton, coach,
                                             max_deg=coach_deg, rng=seeds[2])
            deviation.update(coach_joints=coach, coach_deg=coach_deg)
        deviation["seed"] = args.warp_seed
    if args.frames is not None:
        if args.frames > len(warp):
            raise InputError(f"--frames {args.frames}: the take makes only {len(warp)} video "
                             f"frames at {fps:g} fps", source=path)
        warp = warp[:args.frames]
        dev = None if dev is None else dev[:args.frames]
    perf = synth.performer_motion(take, warp, video_fps=fps, deviations=dev)
    return {"take": take, "perf": perf, "warp": warp, "fps": fps, "path": path,
            "boundaries": bounds, "deviation": deviation, "seeds": seeds}


def _check_positions(pos, warp, path, scale):
    """InputError naming the take when its (T', J, 3) positions, metres, are not a body's."""
    from ..core.errors import InputError
    bad = ~np.all(np.isfinite(pos), axis=(1, 2))
    far = np.abs(np.where(np.isfinite(pos), pos, 0.0)).max(axis=(1, 2))
    if bad.any():
        t = int(np.argmax(bad))
        raise InputError(f"joint positions are not finite at video frame {t} (the take's "
                         f"frame {warp[t]:.0f})", source=path)
    if far.max() > FAR:
        t = int(np.argmax(far))
        raise InputError(f"joint positions reach {far[t]:.3g} m at video frame {t} (the "
                         f"take's frame {warp[t]:.0f}), more than {FAR:g} m from the origin: "
                         f"not a body at --scale {scale:g}", source=path)


def _prepare_out(out, force, inputs=()):
    """-> (final Path, temporary Path beside it); checks before any work is done.

    `inputs` are (option, path) of the files read: --out may not hold one.
    """
    from ..core.errors import InputError
    out = Path(out).resolve()
    for option, path in inputs:
        path = Path(path).resolve()
        if path == out or out in path.parents:
            raise InputError(f"--out must not hold the input files; it holds the {option} "
                             f"file {path.name}: choose another output folder",
                             source=str(out))
    if out.exists() and not out.is_dir():
        raise InputError("output exists and is not a folder", source=str(out))
    if out.is_dir() and any(out.iterdir()):
        if not force:
            raise InputError("output folder is not empty (pass --force to replace an "
                             "earlier synth output)", source=str(out))
        if not (out / STAMP).is_file():
            raise InputError(f"output folder was not written by sportsreg synth (it has no "
                             f"{STAMP}): --force replaces only synth's own output; choose "
                             "another folder", source=str(out))
        other = _not_written(out)
        if other:
            raise InputError(f"output folder holds files synth did not write "
                             f"({', '.join(other[:3])}): --force would delete them; "
                             "choose another folder", source=str(out))
    parent = out.parent
    if not parent.is_dir():
        raise InputError("the output folder's parent does not exist", source=str(parent))
    try:
        tmp = Path(tempfile.mkdtemp(prefix=f".{out.name}.tmp-", dir=parent))
    except OSError as e:
        raise InputError(f"cannot write the output folder here: {e.strerror}",
                         source=str(out)) from None
    return out, tmp


def _not_written(folder):
    """Sorted names in a synth output `folder` that synth does not write (masks/X for
    a file in its masks/ folder)."""
    other = []
    for p in folder.iterdir():
        if p.name not in OUTPUTS or p.is_symlink() or p.is_dir() != (p.name == "masks"):
            other.append(p.name)
        elif p.name == "masks":
            other += [f"masks/{q.name}" for q in p.iterdir()
                      if not (re.fullmatch(r"\d{5}\.png", q.name) and q.is_file()
                              and not q.is_symlink())]
    return sorted(other)


def _folder_mode():
    """The permissions os.mkdir gives a folder: 0o777 less the umask."""
    umask = os.umask(0o022)
    os.umask(umask)
    return 0o777 & ~umask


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
    from ..core.errors import InputError
    from ..core.video import write_video
    from . import blender_io, render

    t_start = time.perf_counter()
    size = _check_options(args)
    inputs = [(o, p) for o, p in (("--performer", args.performer),
                                  ("--reference", args.reference)) if p]
    out, tmp = _prepare_out(args.out, args.force, inputs)
    try:
        job = _build(args)
        perf, warp = job["perf"], job["warp"]
        sk = perf.skeleton
        g, pos = perf.forward_kinematics()
        _check_positions(pos, warp, job["path"], args.scale)
        tips = sk.tip_positions(g, pos)
        body = np.concatenate([pos, tips], axis=1)
        camera = frame_camera(body, azimuth=args.azimuth, elevation=args.elevation,
                              size=size, margin=args.margin)
        uv = camera.project(body)  # (T', 2J, 2), NaN for joints without an end site
        widest = np.nanmax(np.nanmax(uv, axis=1) - np.nanmin(uv, axis=1))
        if not widest >= 1.0:  # the picture frames the whole take's travel
            raise InputError(f"the performer would be drawn under a pixel across "
                             f"({widest:.3g} px) in {size[0]}x{size[1]}: it travels too far "
                             "for the picture", source=job["path"])

        # the motion actually rendered, through Blender's own importer
        bvh_path = tmp / "performer.bvh"
        write_bvh(bvh_path, perf, scale=args.scale)
        blender_io.reset_scene()
        arm = blender_io.import_bvh(bvh_path, scale=args.scale)
        frames = np.arange(perf.n_frames) + 1
        seen = blender_io.joint_positions(arm, sk.names, frames)
        err = np.abs(seen - pos).max()
        if not err <= 1e-4:  # NaN too
            raise RuntimeError(f"Blender's pose differs from core's truth by {err:.2e} m")
        render.make_body(arm)
        render.make_camera(camera)

        times = {}
        t0 = time.perf_counter()
        masks = render.render_masks(frames, times=times)
        if not masks.any():
            raise InputError("no frame shows the performer (every rendered mask is empty)",
                             source=job["path"])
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
        (tmp / STAMP).write_text("written by sportsreg synth\n")
        os.chmod(tmp, _folder_mode())  # mkdtemp's 0o700 is for the temporary folder only

        if out.exists():  # empty, or --force: swap, then drop the old one
            old = Path(tempfile.mkdtemp(prefix=f".{out.name}.old-", dir=out.parent))
            os.replace(out, old)
            # checked before the render, and again now it is out of the way: a file
            # added to it meanwhile would go with it
            added = (_not_written(old) if (old / STAMP).is_file()
                     else sorted(p.name for p in old.iterdir()))
            if added:
                os.replace(old, out)
                raise InputError(f"the output folder gained files synth did not write while "
                                 f"it rendered ({', '.join(added[:3])}): left as it was, and "
                                 "this render dropped; choose another folder",
                                 source=str(out))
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
