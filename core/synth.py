"""Synthetic performers with ground truth: time warps, joint deviations, truth files.

The pure half of ``sportsreg synth``: a performer motion is the reference
played through a smooth monotone time warp C(t') (the true temporal
registration) with smooth joint-angle deviations on top (the true posture
error). Rendering it is the Blender side's job.

Speeds are in reference seconds per video second: 1 is the expert's tempo,
0.6 is a slower performer, 1.6 a faster one.
"""

import json
import os

import numpy as np

from . import rotations as rot
from .errors import InputError
from .io import atomic_path
from .motion import Motion, sample_at

__all__ = ["time_warp", "warp_speeds", "video_frame_count", "random_deviations",
           "coaching_deviations", "apply_deviations", "performer_motion",
           "boundaries_to_video", "truth_dict", "write_truth", "read_truth",
           "TRUTH_SCHEMA"]

TRUTH_SCHEMA = "sportsreg.truth/1"


def _smooth_noise(n, dims, *, cycles, rng):
    """(n, dims) smooth random curves with values in [-1, 1].

    A sum of sinusoids of up to `cycles` periods over the n samples, with
    amplitudes normalised so that |value| <= 1 by construction.
    """
    rng = np.random.default_rng(rng)
    u = np.linspace(0.0, 1.0, n)[:, None, None]               # (n, 1, 1)
    k = np.arange(1, max(int(cycles), 1) + 1)[None, None, :]  # (1, 1, K)
    amp = rng.uniform(0.0, 1.0, (1, dims, k.shape[-1])) / k   # falls with frequency
    phase = rng.uniform(0.0, 2 * np.pi, (1, dims, k.shape[-1]))
    s = np.sum(amp * np.sin(np.pi * k * u + phase), axis=-1)  # half periods: cycles/2
    return s / np.maximum(np.sum(amp, axis=-1), 1e-12)


def video_frame_count(n_reference, *, reference_fps, video_fps, mean_speed=1.0):
    """Video frames that play `n_reference` reference frames at `mean_speed` (int)."""
    if n_reference < 2:
        raise InputError(f"the reference needs at least 2 frames, it has {n_reference}")
    for name, v in (("reference_fps", reference_fps), ("video_fps", video_fps),
                    ("mean_speed", mean_speed)):
        if not (np.isfinite(v) and v > 0):
            raise InputError(f"{name} must be a positive number, got {v!r}")
    duration = (n_reference - 1) / reference_fps / mean_speed
    return int(round(duration * video_fps)) + 1


def time_warp(n_reference, n_video, *, reference_fps=1.0, video_fps=1.0,
              speed=(0.6, 1.6), cycles=4, rng=None):
    """A smooth monotone random time warp: the true C(t') of a synthetic video.

    Parameters
    ----------
    n_reference : int, reference frames T.
    n_video : int, video frames T'.
    reference_fps, video_fps : float, keyword-only.
    speed : (2,) float, keyword-only
        Bounds of the local speed (reference seconds per video second) between
        consecutive video frames.
    cycles : int, keyword-only
        How wiggly the speed profile may be (number of half periods of its
        fastest component over the clip).
    rng : seed or numpy Generator, keyword-only.

    Returns
    -------
    (T',) ndarray of float, the fractional reference frame shown at each video
    frame; increasing, C[0] = 0 and C[-1] = T - 1.
    """
    lo, hi = (float(v) for v in speed)
    if not (0 < lo <= hi and np.isfinite(hi)):
        raise InputError(f"speed bounds must satisfy 0 < low <= high, got {speed!r}")
    if n_video < 2:
        raise InputError(f"a time warp needs at least 2 video frames, got {n_video}")
    video_frame_count(n_reference, reference_fps=reference_fps, video_fps=video_fps)
    rng = np.random.default_rng(rng)
    gaps = n_video - 1
    # mean speed the endpoints force: the whole reference over the whole video
    mean = (n_reference - 1) / reference_fps / (gaps / video_fps)
    if not lo - 1e-9 <= mean <= hi + 1e-9:
        raise InputError(
            f"{n_reference} reference frames at {reference_fps:g} fps in {n_video} video "
            f"frames at {video_fps:g} fps need a mean speed of {mean:.3f}, outside the "
            f"speed bounds [{lo:g}, {hi:g}]; choose another video length")
    # speeds on the gaps between video frames: mean * exp(a g) / average, with
    # the amplitude a shrunk until every speed is inside the bounds
    g = _smooth_noise(gaps, 1, cycles=cycles, rng=rng)[:, 0]
    a = np.log(hi / lo) * rng.uniform(0.5, 1.0)
    for _ in range(60):
        s = np.exp(a * g)
        s *= mean / s.mean()
        if s.min() >= lo and s.max() <= hi:
            break
        a *= 0.8
    else:
        s = np.full(gaps, mean)
    step = s * reference_fps / video_fps  # reference frames per video frame
    c = np.concatenate([[0.0], np.cumsum(step)])
    c *= (n_reference - 1) / c[-1]  # exact endpoint despite rounding
    c[-1] = n_reference - 1
    return c


def warp_speeds(warp, *, reference_fps=1.0, video_fps=1.0):
    """(T'-1,) local speeds of a warp (T',), reference seconds per video second."""
    warp = np.asarray(warp, dtype=float)
    return np.diff(warp) / reference_fps * video_fps


def _joint_indices(skeleton, joints, what):
    if joints is None:
        return np.arange(1, skeleton.n_joints)  # every joint but the root
    if isinstance(joints, str):
        joints = [j.strip() for j in joints.split(",") if j.strip()]
    idx = []
    for name in joints:
        if name not in skeleton.names:
            raise InputError(f"{what}: the skeleton has no joint {name!r} (it has "
                             f"{', '.join(skeleton.names[:8])}, ...)")
        idx.append(skeleton.names.index(name))
    if not idx:
        raise InputError(f"{what}: no joints named")
    return np.array(idx, dtype=np.intp)


def random_deviations(n_frames, skeleton, *, max_deg=20.0, joints=None, cycles=3,
                      rng=None):
    """Smooth random joint-rotation offsets, each at most `max_deg` degrees.

    Parameters
    ----------
    n_frames : int, T'.
    skeleton : Skeleton (J joints).
    max_deg : float, keyword-only; the paper's §8.2 uses 20.
    joints : list of joint names or comma-separated str, keyword-only; default
        every joint but the root (the root's rotation is the rigid transform).
    cycles : int, keyword-only; how fast the offsets change over the clip.
    rng : seed or Generator, keyword-only.

    Returns
    -------
    (T', J, 3) rotation vectors in radians (axis times angle) in each joint's
    parent frame; zero for joints not named.
    """
    if not (np.isfinite(max_deg) and max_deg >= 0):
        raise InputError(f"max_deg must be a non-negative number, got {max_deg!r}")
    idx = _joint_indices(skeleton, joints, "deviation")
    rng = np.random.default_rng(rng)
    v = _smooth_noise(n_frames, 3 * len(idx), cycles=cycles, rng=rng)
    v = v.reshape(n_frames, len(idx), 3)
    norm = np.linalg.norm(v, axis=-1, keepdims=True)
    v = v / np.maximum(norm, 1.0)  # inside the unit ball
    out = np.zeros((n_frames, skeleton.n_joints, 3))
    out[:, idx] = np.radians(max_deg) * v
    return out


def coaching_deviations(n_frames, skeleton, joints, *, max_deg=25.0, window=None,
                        rng=None):
    """A systematic posture error on chosen joints, as a coach would point out.

    Each named joint is turned about one random fixed axis (in its parent's
    frame) by an angle that rises smoothly from 0 to `max_deg` and back over
    `window` (a raised cosine); every other joint is untouched.

    Parameters
    ----------
    n_frames : int, T'.
    skeleton : Skeleton.
    joints : list of joint names or comma-separated str.
    max_deg : float, keyword-only, peak angle.
    window : (start, stop) video frames, keyword-only; default a random stretch
        of between a third and all of the clip.
    rng : seed or Generator, keyword-only.

    Returns
    -------
    (T', J, 3) rotation vectors in radians; zero outside `joints`.
    """
    if not (np.isfinite(max_deg) and max_deg >= 0):
        raise InputError(f"coaching max_deg must be a non-negative number, got {max_deg!r}")
    idx = _joint_indices(skeleton, joints, "coaching deviation")
    rng = np.random.default_rng(rng)
    if window is None:
        length = rng.uniform(1 / 3, 1.0) * (n_frames - 1)
        start = rng.uniform(0.0, n_frames - 1 - length)
        window = (start, start + length)
    start, stop = (float(w) for w in window)
    if not 0 <= start < stop:
        raise InputError(f"coaching window must be 0 <= start < stop, got {window!r}")
    t = np.arange(n_frames, dtype=float)
    u = np.clip((t - start) / (stop - start), 0.0, 1.0)
    envelope = 0.5 - 0.5 * np.cos(2 * np.pi * u)  # 0 at both ends, 1 in the middle
    axis = rng.normal(size=(len(idx), 3))
    axis /= np.linalg.norm(axis, axis=-1, keepdims=True)
    out = np.zeros((n_frames, skeleton.n_joints, 3))
    out[:, idx] = np.radians(max_deg) * envelope[:, None, None] * axis[None]
    return out


def apply_deviations(motion, deviations):
    """Motion with local rotations R'_j = exp(v_j) R_j, for (T, J, 3) rotation vectors v."""
    dev = np.asarray(deviations, dtype=float)
    shape = (motion.n_frames, motion.skeleton.n_joints, 3)
    if dev.shape != shape:
        raise InputError(f"deviations must be {shape}, got {dev.shape}",
                         source=motion.source)
    r = rot.axis_angle_to_matrix(dev) @ motion.rotations
    return Motion(motion.skeleton, r, motion.root, motion.fps, motion.source)


def performer_motion(reference, warp, *, video_fps, deviations=None):
    """The reference played through `warp` (T',), at `video_fps`, plus deviations.

    Returns a Motion of T' frames; `deviations` is (T', J, 3) rotation vectors
    (the sum of random and coaching ones) or None.
    """
    warp = np.asarray(warp, dtype=float)
    if warp.ndim != 1 or len(warp) < 1:
        raise InputError(f"warp must be a (T',) array, got shape {warp.shape}")
    if warp.min() < 0 or warp.max() > reference.n_frames - 1 + 1e-9:
        raise InputError(f"warp leaves the reference's frames [0, {reference.n_frames - 1}]",
                         source=reference.source)
    out = sample_at(reference, warp)
    out = Motion(out.skeleton, out.rotations, out.root, video_fps, reference.source)
    return out if deviations is None else apply_deviations(out, deviations)


def boundaries_to_video(boundaries, warp):
    """Reference boundary frames (B,) -> the video frames (B,) intp showing them.

    Each boundary maps to the video frame whose C(t') is nearest; boundaries
    outside the warp's range are dropped.
    """
    warp = np.asarray(warp, dtype=float)
    b = np.asarray(list(boundaries), dtype=float)
    b = b[(b >= warp[0] - 0.5) & (b <= warp[-1] + 0.5)]
    t = np.interp(b, warp, np.arange(len(warp), dtype=float))
    return np.round(t).astype(np.intp)


def truth_dict(*, names, positions, warp, camera, fps, reference_frames,
               reference_fps, boundaries=(), source="", deviation=None):
    """The ground truth of a synthetic clip as a JSON-ready dict (schema below).

    Parameters
    ----------
    names : (J,) joint names.
    positions : (T', J, 3) true performer joint world positions, metres.
    warp : (T',) true C(t'), fractional reference frames.
    camera : core Camera.
    fps : video frame rate.
    reference_frames, reference_fps : the reference's length and rate.
    boundaries : reference segment boundary frames, mapped through `warp`.
    deviation : dict, optional description of the deviations applied.
    """
    positions = np.asarray(positions, dtype=float)
    warp = np.asarray(warp, dtype=float)
    if positions.shape != (len(warp), len(names), 3):
        raise InputError(f"positions must be ({len(warp)}, {len(names)}, 3), "
                         f"got {positions.shape}")
    ref_b = [int(round(b)) for b in boundaries]
    frames = []
    for t in range(len(warp)):
        frames.append({
            "t": t,
            "reference_frame": int(round(warp[t])),
            "reference_frame_float": float(warp[t]),
            "positions": {n: [round(float(v), 6) for v in positions[t, j]]
                          for j, n in enumerate(names)},
        })
    return {
        "schema": TRUTH_SCHEMA,
        "reference": {"source": os.fspath(source), "frames": int(reference_frames),
                      "fps": float(reference_fps)},
        "video": {"frames": len(warp), "fps": float(fps), "size": list(camera.size)},
        "camera": camera.to_dict(),
        "joints": list(names),
        "boundaries": {"reference": ref_b,
                       "performer": boundaries_to_video(ref_b, warp).tolist()},
        "deviation": deviation or {},
        "frames": frames,
    }


def write_truth(path, truth):
    """Write a truth dict as JSON atomically (temporary file, then rename), with
    the mode a plain ``open`` gives (not mkstemp's 0600)."""
    with atomic_path(path, ".json") as tmp:
        with open(tmp, "w", encoding="utf-8") as f:
            json.dump(truth, f, indent=1)
            f.write("\n")


def read_truth(path):
    """Read truth.json -> (dict, (T', J, 3) positions, (T',) warp)."""
    path = os.fspath(path)
    try:
        with open(path, encoding="utf-8") as f:
            truth = json.load(f)
    except OSError as e:
        raise InputError(f"cannot read truth file: {e.strerror}", source=path) from None
    except json.JSONDecodeError as e:
        raise InputError(f"not valid JSON: {e.msg}", source=path, line=e.lineno) from None
    if not isinstance(truth, dict) or truth.get("schema") != TRUTH_SCHEMA:
        raise InputError(f"not a {TRUTH_SCHEMA} file", source=path)
    names = truth["joints"]
    pos = np.array([[fr["positions"][n] for n in names] for fr in truth["frames"]])
    warp = np.array([fr["reference_frame_float"] for fr in truth["frames"]])
    return truth, pos.reshape(len(warp), len(names), 3), warp
