"""Motions: a skeleton with per-frame rotations; resampling, time warps, retargeting."""

from dataclasses import dataclass

import numpy as np

from . import rotations as rot
from .skeleton import Skeleton

__all__ = ["Motion", "sample_at", "resample", "retarget", "guess_units", "standing_height",
           "height_units"]


@dataclass(frozen=True, eq=False)
class Motion:
    """A skeleton animated over T frames.

    Attributes
    ----------
    skeleton : Skeleton
    rotations : (T, J, 3, 3) local joint rotations.
    root : (T, 3) root positions, metres, world (+Z up).
    fps : float
    source : str, where it came from (a file name), for messages.
    """

    skeleton: Skeleton
    rotations: np.ndarray
    root: np.ndarray
    fps: float
    source: str = ""

    def __post_init__(self):
        r = np.asarray(self.rotations, dtype=float)
        p = np.asarray(self.root, dtype=float)
        j = self.skeleton.n_joints
        if r.ndim != 4 or r.shape[1:] != (j, 3, 3):
            raise ValueError(f"rotations must be (T, {j}, 3, 3), got {r.shape}")
        if p.shape != (r.shape[0], 3):
            raise ValueError(f"root must be ({r.shape[0]}, 3), got {p.shape}")
        if not (np.isfinite(self.fps) and self.fps > 0):
            raise ValueError(f"fps must be positive, got {self.fps!r}")
        object.__setattr__(self, "rotations", r)
        object.__setattr__(self, "root", p)
        object.__setattr__(self, "fps", float(self.fps))

    @property
    def n_frames(self):
        return self.rotations.shape[0]

    def forward_kinematics(self):
        """-> ((T, J, 3, 3) global rotations, (T, J, 3) joint positions)."""
        return self.skeleton.forward_kinematics(self.rotations, self.root)

    def positions(self):
        """(T, J, 3) world joint positions."""
        return self.forward_kinematics()[1]

    def frames(self, index):
        """A Motion of the frames picked by a slice or (T2,) index array."""
        return Motion(self.skeleton, self.rotations[index], self.root[index], self.fps,
                      self.source)

    def scaled(self, factor):
        """This motion with every length multiplied by `factor`."""
        sk = self.skeleton
        return Motion(Skeleton(sk.names, sk.parents, sk.offsets * factor, sk.tips * factor),
                      self.rotations, self.root * factor, self.fps, self.source)

    def converted(self, m):
        """This motion expressed in a frame rotated by (3, 3) matrix `m`."""
        m = np.asarray(m, dtype=float)
        sk = self.skeleton
        tips = np.where(np.isnan(sk.tips), np.nan, np.nan_to_num(sk.tips) @ m.T)
        skeleton = Skeleton(sk.names, sk.parents, sk.offsets @ m.T, tips)
        rotations = m @ self.rotations @ m.T
        return Motion(skeleton, rotations, self.root @ m.T, self.fps, self.source)


def sample_at(motion, times):
    """Motion sampled at fractional frame indices (T2,) -> Motion of T2 frames.

    Rotations are interpolated by slerp, root positions linearly; times are
    clipped to [0, T-1].
    """
    times = np.clip(np.asarray(times, dtype=float), 0.0, motion.n_frames - 1)
    lo = np.floor(times).astype(np.intp)
    hi = np.minimum(lo + 1, motion.n_frames - 1)
    u = times - lo
    q = rot.matrix_to_quat(motion.rotations)
    qs = rot.slerp(q[lo], q[hi], np.broadcast_to(u[:, None], (len(u), q.shape[1])))
    root = motion.root[lo] * (1 - u[:, None]) + motion.root[hi] * u[:, None]
    return Motion(motion.skeleton, rot.quat_to_matrix(qs), root, motion.fps, motion.source)


def resample(motion, fps):
    """The same motion at another frame rate (slerp between frames)."""
    if not (np.isfinite(fps) and fps > 0):
        raise ValueError(f"fps must be positive, got {fps!r}")
    duration = (motion.n_frames - 1) / motion.fps
    # BVH frame times are rounded (0.0083333333 s is 120.0000005 fps): a last frame
    # that falls a hair past the end is still in
    n = int(np.floor(duration * fps + 1e-6)) + 1
    out = sample_at(motion, np.arange(n) * motion.fps / fps)
    return Motion(out.skeleton, out.rotations, out.root, fps, motion.source)


def retarget(motion, skeleton):
    """The reference motion on a performer's skeleton (paper §3.1).

    Joint rotations are copied by name; the performer's bone lengths are used;
    the root trajectory is scaled by the ratio of leg lengths (hip height) so
    that feet stay on the ground. End joints of `skeleton` that the reference
    lacks (a finger tip, a toe) keep their rest rotation; InputError naming them
    when a joint with joints below it is missing, since everything below would
    stand still in its rest pose.
    """
    from .errors import InputError
    src = motion.skeleton
    idx = [src.names.index(n) if n in src.names else -1 for n in skeleton.names]
    if idx[0] < 0:
        raise InputError(f"cannot retarget: the reference has no root joint "
                         f"{skeleton.names[0]!r}", source=motion.source)
    inner = set(int(q) for q in skeleton.parents if q >= 0)
    missing = [skeleton.names[k] for k, i in enumerate(idx) if i < 0 and k in inner]
    if missing:
        more = f" and {len(missing) - 4} more" if len(missing) > 4 else ""
        raise InputError(f"cannot retarget: the reference has no joint "
                         f"{', '.join(repr(n) for n in missing[:4])}{more} of the performer's "
                         "skeleton (joints are paired by name)", source=motion.source)
    rotations = np.tile(np.eye(3), (motion.n_frames, skeleton.n_joints, 1, 1))
    for k, i in enumerate(idx):
        if i >= 0:
            rotations[:, k] = motion.rotations[:, i]
    ratio = _leg_length(skeleton) / max(_leg_length(src), 1e-9)
    root = motion.root * ratio
    return Motion(skeleton, rotations, root, motion.fps, motion.source)


def _leg_length(skeleton):
    """Length of the longest root-to-leaf chain below the root that goes down."""
    _, p = skeleton.rest_pose()
    return float(max(p[0, 2] - p[:, 2].min(), 1e-9))


# BVH length units and a standing adult's height in them
# a person of any age standing, metres: what a skeleton at a scale the user gives must be
PERSON_HEIGHT_M = (0.5, 2.5)
# units a standing adult's height tells apart (the guess, when no scale is given)
_UNITS = (("metres", 1.0, 1.2, 2.3), ("CMU units", 0.05644, 21.0, 41.0),
          ("centimetres", 0.01, 120.0, 230.0), ("inches", 0.0254, 47.0, 91.0),
          ("millimetres", 0.001, 1200.0, 2300.0))


def standing_height(skeleton):
    """The skeleton's height at its rest pose (largest extent of joints and end
    sites), in its own units."""
    g, x = skeleton.rest_pose()
    tips = skeleton.tip_positions(g, x)
    pts = np.concatenate([x, tips[~np.isnan(tips[:, 0])]])
    return float(np.ptp(pts, axis=0).max())


def height_units(height):
    """-> (metres per unit, unit name) in which a standing adult is `height` tall,
    or None when no known unit fits."""
    for name, factor, lo, hi in _UNITS:
        if lo <= height <= hi:
            return factor, name
    return None


def guess_units(motion):
    """-> (metres per unit, unit name) from the skeleton's standing height.

    Raises InputError when the height fits no known unit.
    """
    from .errors import InputError
    height = standing_height(motion.skeleton)
    found = height_units(height)
    if found is not None:
        return found
    raise InputError(f"cannot tell the length unit: the skeleton is {height:.3g} units tall; "
                     "give the scale (metres per unit) explicitly", source=motion.source or None)
