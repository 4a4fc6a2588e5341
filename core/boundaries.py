"""Segment boundaries from the change of motion direction of one joint (§3.1, §3.4 D).

The paper marks a reference segment boundary at frame ``t`` when the velocity
direction ``v_t`` of a chosen body part (the right wrist) turns sharply:
``v_t · v_{t+1} < α`` with ``α = cos(angle)`` (60° for Tai Chi, 120° for golf).

Taken literally on 120 fps motion capture the test never fires: from one
frame to the next the direction changes by a few degrees even at the top of
a golf backswing, and at rest it is noise. So, as a careful reading of the
paper's intent (a turn of the motion), this module

1. smooths the joint track with a Gaussian of ``smooth`` seconds,
2. measures the turn at ``t`` as the angle between the displacement over
   the ``lag`` seconds before ``t`` and the ``lag`` seconds after it
   (at ``lag = 1/(2 fps)`` this is the paper's ``v_t · v_{t+1}``),
3. ignores frames where the slower of those two displacements is below
   ``min_speed`` m/s (the direction of a joint at rest is meaningless),
4. keeps local maxima of the turn angle above ``alpha_deg``, and of those
   closer than ``min_gap`` seconds keeps the strongest (so does frame 0 and
   the last frame, which are always boundaries).

Everything is in seconds and metres, so the same parameters serve the
120 fps reference and a 30 fps video (``core/refine.py`` runs the same test
on the performer's posture candidates).
"""

from dataclasses import dataclass

import numpy as np
from scipy.ndimage import gaussian_filter1d

from . import rotations as rot
from .checks import number
from .errors import InputError

__all__ = ["BoundaryParams", "direction_change", "turn_peaks", "detect_boundaries",
           "reference_boundaries", "check_boundaries"]


# the longest Gaussian smoothing over time, seconds (s.d.): beyond a few seconds a
# motion's track is flat; a s.d. of 1e300 s once made scipy ask for a kernel that long
MAX_SMOOTH_S = 10.0


@dataclass(frozen=True)
class BoundaryParams:
    """How segment boundaries are found from a joint's change of direction.

    Attributes
    ----------
    alpha_deg : float in (0, 180)
        A boundary needs a turn of more than this many degrees (the paper's
        α = cos(alpha_deg); paper: 60° for Tai Chi, 120° for golf).
    joint : str
        Name of the joint whose direction is watched (paper: right wrist,
        ``"RightHand"`` in CMU naming).
    smooth : float >= 0
        Standard deviation of the Gaussian smoothing of the track, seconds.
    lag : float > 0
        Time over which the velocity before and after a frame is measured,
        seconds (at least one frame is used).
    min_speed : float >= 0
        Frames where the joint is slower than this (m/s, over ``lag``) on
        either side are never boundaries.
    min_gap : float >= 0
        Detections closer than this (seconds) are merged, keeping the
        strongest turn; frame 0 and the last frame always win.
    """

    alpha_deg: float = 60.0
    joint: str = "RightHand"
    smooth: float = 0.025
    lag: float = 0.15
    min_speed: float = 0.15
    min_gap: float = 0.25

    def __post_init__(self):
        number("alpha_deg", self.alpha_deg, above=0.0, below=180.0)
        if not isinstance(self.joint, str) or not self.joint:
            raise InputError(f"joint must be a joint name, got {self.joint!r}")
        number("smooth", self.smooth, minimum=0.0, maximum=MAX_SMOOTH_S)
        number("lag", self.lag, above=0.0)
        number("min_speed", self.min_speed, minimum=0.0)
        number("min_gap", self.min_gap, minimum=0.0)


def _lag_frames(lag, fps):
    return max(1, int(round(lag * fps)))


def direction_change(track, fps, *, smooth=BoundaryParams.smooth, lag=BoundaryParams.lag):
    """Turn angle and speed of a point track at every frame.

    Parameters
    ----------
    track : (..., T, 3) ndarray
        Positions in metres, T >= 2, batched over any leading shape.
    fps : float
        Frame rate of the track.
    smooth : float, keyword-only
        Gaussian smoothing, seconds (0: none).
    lag : float, keyword-only
        Seconds over which the velocity before and after each frame is
        measured; ``h = max(1, round(lag * fps))`` frames.

    Returns
    -------
    angle : (..., T) ndarray
        Degrees between the displacement over ``[t-h, t]`` and over
        ``[t, t+h]`` (clipped at the ends, where one of them is zero).
    speed : (..., T) ndarray
        The slower of the two displacements, m/s.
    """
    x = np.asarray(track, dtype=float)
    if x.ndim < 2 or x.shape[-1] != 3 or x.shape[-2] < 2:
        raise InputError(f"track must be (..., T, 3) with T >= 2, got {x.shape}")
    fps = number("fps", fps, above=0.0)
    sigma = smooth * fps
    if sigma > 0.05:
        x = gaussian_filter1d(x, sigma, axis=-2, mode="nearest")
    n = x.shape[-2]
    h = _lag_frames(lag, fps)
    t = np.arange(n)
    before = x - x[..., np.maximum(t - h, 0), :]
    after = x[..., np.minimum(t + h, n - 1), :] - x
    angle = rot.direction_angle(before, after)
    speed = np.minimum(np.linalg.norm(before, axis=-1),
                       np.linalg.norm(after, axis=-1)) * (fps / h)
    return angle, speed


def turn_peaks(angle, speed, *, alpha_deg, min_speed):
    """Frames that satisfy the boundary condition: local maxima of the turn.

    Parameters
    ----------
    angle, speed : (..., T) ndarray
        From :func:`direction_change`.
    alpha_deg, min_speed : float, keyword-only

    Returns
    -------
    (..., T) ndarray of bool
        True where the turn exceeds ``alpha_deg``, the joint moves at least
        ``min_speed`` on both sides, and the turn is not smaller than at either
        neighbour (the first frame of a plateau).
    """
    s = np.where(np.asarray(speed) >= min_speed, np.asarray(angle, dtype=float), 0.0)
    left = np.concatenate([np.full(s.shape[:-1] + (1,), -np.inf), s[..., :-1]], axis=-1)
    right = np.concatenate([s[..., 1:], np.full(s.shape[:-1] + (1,), -np.inf)], axis=-1)
    return (s > alpha_deg) & (s > left) & (s >= right)


def detect_boundaries(track, fps, *, params=None):
    """Segment boundaries of one point track (§3.1).

    Parameters
    ----------
    track : (T, 3) ndarray
        Positions of the watched joint, metres.
    fps : float
    params : BoundaryParams, keyword-only

    Returns
    -------
    (B,) ndarray of intp
        Strictly increasing frames, ``0`` first and ``T - 1`` last.
    """
    p = BoundaryParams() if params is None else params
    x = np.asarray(track, dtype=float)
    if x.ndim != 2:
        raise InputError(f"track must be (T, 3), got {x.shape}")
    if not np.all(np.isfinite(x)):
        bad = int(np.argwhere(~np.isfinite(x))[0, 0])
        raise InputError(f"track is not finite at frame {bad}")
    angle, speed = direction_change(x, fps, smooth=p.smooth, lag=p.lag)
    peaks = np.flatnonzero(turn_peaks(angle, speed, alpha_deg=p.alpha_deg,
                                      min_speed=p.min_speed))
    return _merge(peaks, angle[peaks], x.shape[0], int(round(p.min_gap * fps)))


def _merge(frames, strength, n, gap):
    """Greedy non-maximum suppression; 0 and n-1 always kept. -> (B,) intp."""
    keep = [0, n - 1]
    for k in np.argsort(-np.asarray(strength), kind="stable"):
        f = int(frames[k])
        if all(abs(f - g) >= max(gap, 1) for g in keep):
            keep.append(f)
    return np.array(sorted(set(keep)), dtype=np.intp)


def reference_boundaries(motion, *, params=None, boundaries=None):
    """Segment boundaries of a reference Motion (§3.1).

    Parameters
    ----------
    motion : Motion
    params : BoundaryParams, keyword-only
        ``params.joint`` names the watched joint (InputError if the skeleton
        lacks it).
    boundaries : sequence of int, optional, keyword-only
        The user's own boundaries; then nothing is detected, they are only
        checked by :func:`check_boundaries` (0 and T-1 are added).

    Returns
    -------
    (B,) ndarray of intp
        Strictly increasing reference frames, ``0`` first and ``T - 1`` last.
    """
    p = BoundaryParams() if params is None else params
    n = motion.n_frames
    if boundaries is not None:
        return check_boundaries(boundaries, n, name="boundaries")
    if p.joint not in motion.skeleton.names:
        raise InputError(f"boundary joint {p.joint!r} is not in the reference skeleton "
                         f"({', '.join(motion.skeleton.names[:6])}, ...); "
                         "set joint to one of its joints", source=motion.source or None)
    if n < 2:
        raise InputError("the reference needs at least 2 frames", source=motion.source or None)
    j = motion.skeleton.index(p.joint)
    return detect_boundaries(motion.positions()[:, j], motion.fps, params=p)


def check_boundaries(boundaries, n_frames, *, name="boundaries"):
    """Validate user-given boundary frames.

    Parameters
    ----------
    boundaries : sequence of int
        Strictly increasing frames in ``[0, n_frames - 1]``.
    n_frames : int
    name : str, keyword-only
        Used in the error message.

    Returns
    -------
    (B,) ndarray of intp
        The frames with 0 and ``n_frames - 1`` added when missing.
    """
    b = np.asarray(boundaries)
    if b.ndim != 1:
        raise InputError(f"{name} must be a 1-D list of frames, got shape {b.shape}")
    if b.size and not (np.issubdtype(b.dtype, np.integer)
                       or (np.issubdtype(b.dtype, np.floating) and np.all(np.isfinite(b))
                           and np.all(b == np.round(b)))):
        raise InputError(f"{name} must be whole frame numbers, got {boundaries!r}")
    b = b.astype(np.intp)
    out = (b < 0) | (b > n_frames - 1)
    if np.any(out):
        raise InputError(f"{name}: frame {int(b[np.argmax(out)])} is outside "
                         f"0..{n_frames - 1}")
    if np.any(np.diff(b) <= 0):
        k = int(np.argmax(np.diff(b) <= 0))
        raise InputError(f"{name} must be strictly increasing: {int(b[k])} then "
                         f"{int(b[k + 1])}")
    return np.unique(np.concatenate([[0], b, [n_frames - 1]])).astype(np.intp)
