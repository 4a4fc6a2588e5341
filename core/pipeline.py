"""The registration pipeline: stages 2–4 of the paper in order (§4).

``register(reference, masks, camera=..., fps=...)`` runs

2. temporal correspondence C and rigid transform T (§5): a global turn about
   the vertical, then per video frame a translation and scale, found by
   sampling at the matched pairs, with the banded DP run before and after;
3. posture candidates per video frame by belief propagation from the
   reference posture T_t'(B_C(t')) (§6), with §10's fallback on a neighbouring
   frame's result where the reference is far off; frames split over worker
   processes; frames whose result has lost the performer searched again
   from the best-fitting reference posture (:func:`research_lost`); frames
   outside the reference (overhang) then chained outward from the move
   (:func:`chain_outside`);
4. segment boundaries, candidate selection and refined C, posture errors (§7),
   each part's deviation from the reference smoothed over time.

Every stage also runs alone (see the modules); the same inputs and seed give
the same result whatever the number of workers.

``fit_camera(reference, masks, fps=...)`` is stage 1 for a video whose camera
is not given: :func:`.camera_fit.estimate_camera`, then the view fitted again
on the frames stage 2 matches inside the reference under that camera.
"""

import contextlib
import dataclasses
import multiprocessing
import os
import sys
import time
from concurrent.futures import ProcessPoolExecutor
from concurrent.futures.process import BrokenProcessPool
from dataclasses import dataclass, field

import cv2
import numpy as np

from . import rotations as rot
from . import silhouette as sil
from . import order as segment_order
from . import temporal
from .body import Body
from .boundaries import reference_boundaries
from .camera import Camera
from .camera_fit import _wrap, estimate_camera, refit_camera, turned_fit
from .candidates import PRESETS, BPParams, frame_candidates
from .checks import frame_rate
from .errors import InputError, SportsRegError, warn_no_workers
from .framecost import FrameCost
from .motion import Motion
from .refine import RefineParams, Refinement, refine, smooth_deviations
from .report import describe_order
from .segment import FULL_COVER, describe_frames

__all__ = ["Config", "Registration", "register", "fit_camera", "stage3", "stage4",
           "research_lost", "chain_outside", "check_masks", "find_order", "check_upright",
           "sideways_frames", "transform_reference", "max_workers", "check_clip_length",
           "duration_mismatch", "body_of"]

_WORKERS_PER_CORE = 4  # processes; inside Blender `workers` counts stage 2's threads


@dataclass(frozen=True)
class Config:
    """Parameters of the whole pipeline.

    preset : "paper" or "fast": the stage 3 parameters when `bp` is None.
    bp : BPParams, or None for the preset's.
    refine : RefineParams.
    k, beta : stage 2 window factor and band (paper: 10, 20 %).
    slope_weight : stage 2's prior on the rate of C (temporal.step_costs),
        relative to the typical frame cost; 0 is the paper's eq. 6. Beyond the
        paper: where silhouettes cannot tell reference frames apart (address,
        top of the backswing) eq. 6 alone creeps a frame at a time and then
        jumps; on the bench the prior cut the C error of the warped cases by
        half or more, and it changed the real takes' by under 2 frames. 0.2
        rather than 0.1: a ±20° deviation also looks like a moment earlier,
        and the stronger prior took the warped cases' C from 7.1-9.5 to
        5.9-6.6 frames (0.3 moved the side view's boundaries from 2.0 to 4.0
        frames). With an open end the rate it expects is the one the pass
        before found.
    open_begin, open_end : the clip may start / end inside the reference (§10).
    open_fraction : part of the reference an open begin or end may fall in
        (temporal.correspondence). Default 1, anywhere: kick 10_03 starts at
        half its reference: its C error was 73.6 frames with 0.25, 9.0 with 1.
    overhang : part of the clip that may come before the reference's start
        and (as much again) after its end (temporal.correspondence); those
        frames are matched to the reference's first / last frame and flagged
        (Registration.inside).
    yaw_range_deg : the global turn of T is searched within ±this. Off by
        default: the camera's azimuth (stage 1) already turns the reference to the
        performer, and on the bench a free turn took up differences of body
        shape instead (30° found for takes whose true turn is under 5°).
    translation_px : the per-frame translation of T is searched within ±this.
    work_height : image height at which stage 2 compares silhouettes.
    chunk : video frames per stage 3 work unit; the previous-frame fallback
        (§10) works inside a chunk, so results do not depend on `workers`.
    workers : processes for stage 3, and threads for stage 2's costs (0: all
        cores).
    boundaries : the user's reference segment boundaries (None: detect).
    chain_outside : stage 3 again on the frames flagged outside the reference
        (overhang), chained outward from the move (:func:`chain_outside`),
        with at most the fast preset's search (:func:`_chain_params`).
    free_order : beyond the paper (§10, third limitation): the performer may
        have skipped a segment of the reference or repeated one. Before stage
        2, :func:`find_order` finds the segments performed, in order, over
        every video frame against a grid of reference frames; when that is not the
        reference's own order, stages 2-4 run on the reference's frames laid
        out as performed, and C and the boundaries are given back in the
        reference's own frames (Registration.order).
    jump_weight : what a jump between segments costs in :func:`find_order`,
        in typical matched frame costs (the median over video frames of a
        frame's least cost): how many frames' worth a skip or a repeat must
        explain better to be believed.
    max_jump : how many segments a jump in :func:`find_order` may go back
        (a repeat of the segments just done) or ahead (a skip), and so may
        a fixed begin / end skip; the reference's segment count or more:
        any. 1 keeps a reference whose moves recur (five swings, a Taichi
        form) from having its alike segments swapped.
    retrieve_lost : a frame whose result fits its silhouette worse than
        ``_LOST_FIT`` times the median of the frames inside has lost the
        performer (a golfer lowering the club while the expert at C still
        holds the finish, or after it): stage 3 starts it again from the
        reference posture, from anywhere in the move, that fits it best
        (:func:`research_lost`, and in :func:`chain_outside`).
    """

    preset: str = "paper"
    bp: BPParams = None
    refine: RefineParams = field(default_factory=RefineParams)
    k: float = 10.0
    beta: float = 0.2
    open_begin: bool = False
    open_end: bool = False
    open_fraction: float = 1.0
    overhang: float = 0.0
    slope_weight: float = 0.2
    yaw_range_deg: float = 0.0
    translation_px: float = 30.0
    work_height: int = 80
    chunk: int = 8
    workers: int = 0
    boundaries: tuple = None
    chain_outside: bool = True
    retrieve_lost: bool = True
    free_order: bool = False
    jump_weight: float = 2.0
    max_jump: int = 1

    def __post_init__(self):
        if self.preset not in PRESETS:
            raise InputError(f"preset must be one of {', '.join(PRESETS)}, got {self.preset!r}")
        for name in ("k", "beta", "slope_weight", "overhang", "yaw_range_deg",
                     "translation_px", "jump_weight"):
            v = getattr(self, name)
            if not (isinstance(v, (int, float, np.number)) and np.isfinite(v) and v >= 0):
                raise InputError(f"parameter {name} must be a finite number >= 0, got {v!r}")
        # the limits stage 2 sets (temporal.correspondence), said before any work
        if self.k < 1:
            raise InputError(f"parameter k must be >= 1 (the window w = kL/L' must let C "
                             f"step), got {self.k!r}")
        if self.jump_weight <= 0:
            raise InputError(f"parameter jump_weight must be > 0 (what a skip or a repeat "
                             f"costs; at 0 a clip could skip segments for free), got "
                             f"{self.jump_weight!r}")
        if self.beta <= 0:
            raise InputError(f"parameter beta must be > 0 (the band's half-width, a fraction "
                             f"of the reference), got {self.beta!r}")
        if self.overhang >= 1:
            raise InputError(f"parameter overhang must be below 1 (a fraction of the clip "
                             f"at each end), got {self.overhang!r}")
        if not isinstance(self.workers, (int, np.integer)) or isinstance(self.workers, bool) \
                or self.workers < 0:
            raise InputError(f"parameter workers must be a whole number >= 0 (0: one per "
                             f"core), got {self.workers!r}")
        if not _in_blender() and self.workers > max_workers():
            raise InputError(f"parameter workers is {self.workers}, on a machine with "
                             f"{_cores(0)} cores: more than {max_workers()} worker processes "
                             f"only add memory (each holds its own numpy, SciPy and OpenCV)")
        v = self.open_fraction
        if not (isinstance(v, (int, float, np.number)) and 0 < v <= 1):
            raise InputError(f"parameter open_fraction must be a number in (0, 1] (the part of "
                             f"the reference an open begin or end may fall in), got {v!r}")
        for name in ("work_height", "chunk", "max_jump"):
            v = getattr(self, name)
            if not isinstance(v, (int, np.integer)) or isinstance(v, bool) or v < 1:
                raise InputError(f"parameter {name} must be a whole number >= 1, got {v!r}")
        for name in ("chain_outside", "retrieve_lost", "free_order"):
            if not isinstance(getattr(self, name), (bool, np.bool_)):
                raise InputError(f"parameter {name} must be True or False, got "
                                 f"{getattr(self, name)!r}")

    @property
    def bp_params(self):
        return self.bp if self.bp is not None else PRESETS[self.preset]


@dataclass(frozen=True, eq=False)
class Registration:
    """What the pipeline found; shapes use T' video frames, K candidates.

    C : (T',) refined correspondence; C_stage2 : (T',) stage 2's.
    yaw_deg : global turn of T; shift_px : (T', 2) per-frame image shift of T;
    scale : (T',) per-frame scale of T.
    cand_part_rotations : (T', K, P, 3, 3); cand_positions : (T', K, J, 3);
    cand_valid : (T', K) bool.
    selected : (T',) the candidate stage 4 selected; part_rotations : (T', P,
        3, 3), positions : (T', J, 3) and local_rotations : (T', J, 3, 3), root :
        (T', 3) of the posture found (world, including T): the selected
        candidate's, its deviation from the reference smoothed over time
        (RefineParams.deviation_smooth).
    reference_part_rotations : (T', P, 3, 3), reference_positions : (T', J, 3)
        the expert at C(t') under T.
    inside : (T',) bool, False for video frames before the reference's start
        or after its end (Config.overhang): matched to its first / last frame.
    error_deg : (T',), part_error_deg : (T', P) the posture error ε_t'.
    boundaries_reference, boundaries_video : segment boundaries.
    occluded : (T', P) parts found totally occluded.
    seconds : {stage: seconds}.
    order : the segments performed (order.SegmentOrder over
        `segment_boundaries`) when Config.free_order, else None; C and the
        boundaries are then in `reference`'s frames however the clip ordered
        them (C goes back where a segment is repeated).
    segment_boundaries : (S + 1,) the reference's segment boundaries the order
        is over, or None.
    camera : the camera the positions project by: `given_camera` with T's scale
        (about the reference's root at the first frame's C).
    given_camera : the camera the registration was given (stage 1's, or the
        user's): given again, it registers the clip alike.
    """

    body: Body
    camera: Camera
    fps: float
    reference: Motion
    C: np.ndarray
    C_stage2: np.ndarray
    inside: np.ndarray
    yaw_deg: float
    shift_px: np.ndarray
    scale: np.ndarray
    cand_part_rotations: np.ndarray
    cand_positions: np.ndarray
    cand_valid: np.ndarray
    selected: np.ndarray
    part_rotations: np.ndarray
    local_rotations: np.ndarray
    root: np.ndarray
    positions: np.ndarray
    reference_part_rotations: np.ndarray
    reference_positions: np.ndarray
    error_deg: np.ndarray
    part_error_deg: np.ndarray
    boundaries_reference: np.ndarray
    boundaries_video: np.ndarray
    occluded: np.ndarray
    stage2_cost: np.ndarray
    seconds: dict
    order: object = None
    segment_boundaries: np.ndarray = None
    given_camera: Camera = None

    @property
    def mean_error_deg(self):
        return float(np.mean(self.error_deg))


def check_masks(masks, *, size=None, frames=None, source=None, files=None):
    """Validate (T', H, W) silhouettes; InputError naming the frame that is bad.

    frames : optional (T',) the number each mask is known by (a clip's frame
        numbers when the masks are part of it), for the messages.
    source : optional file or folder the masks came from, for the messages.
    files : optional (T',) the masks' file names, for the messages.
    """
    masks = np.asarray(masks)
    if masks.ndim != 3:
        raise InputError(f"masks must be (frames, height, width), got shape {masks.shape}")
    if len(masks) < 2:
        raise InputError(f"a registration needs at least 2 frames, got {len(masks)}",
                         source=source)
    masks = masks.astype(bool, copy=False)
    if size is not None and (masks.shape[2], masks.shape[1]) != tuple(size):
        raise InputError(f"masks are {masks.shape[2]}x{masks.shape[1]} but the camera image "
                         f"is {size[0]}x{size[1]}", source=source)
    name = np.arange(len(masks)) if frames is None else np.asarray(frames)
    if name.shape != (len(masks),):
        raise InputError(f"frames must give one number per mask ({len(masks)}), got shape "
                         f"{name.shape}")
    if files is not None and len(files) != len(masks):
        raise InputError(f"files must give one name per mask ({len(masks)}), got {len(files)}")

    def frame(k):   # "frame 15 (00055.png)"
        return f"frame {int(name[k])}" + ("" if files is None else
                                          f" ({os.path.basename(os.fspath(files[k]))})")
    area = masks.reshape(len(masks), -1).mean(1)
    empty = np.flatnonzero(area == 0)
    if len(empty):
        raise InputError(f"{frame(empty[0])}: the silhouette is empty, as in {len(empty)} of "
                         f"the {len(masks)} frames ({describe_frames(name[empty])}): each "
                         "mask must show the person; give masks that do, or register from "
                         "the video, where frames without the person are left out and listed",
                         source=source)
    full = np.flatnonzero(area > FULL_COVER)
    if len(full):
        raise InputError(f"{frame(full[0])}: the silhouette covers "
                         f"{area[full[0]]:.0%} of the image (foreground everywhere: wrong mask "
                         "polarity or a failed segmentation?)", source=source)
    return masks


_LYING_DEG = 45.0    # a silhouette whose long axis is nearer the horizontal than this...
_LYING_ELONGATION = 1.5  # ...and that is this much longer than wide lies on its side
_STEEP_DEG = 45.0    # a camera looking down more steeply than this sees no one upright
LYING_SHARE = 0.8   # a clip is turned when this share of its frames lie on their side
# ...or upside down when turned by 180° its first frames fit this many times better. On the
# bench's 13 cases, as given they fit 1.09-4.9 times better than turned (the least where
# the performer starts unlike the reference: kick 10_03, 3.4 s into it, elevation given)
_TURNED_RATIO = 1.1


def sideways_frames(masks):
    """(T', H, W) bool -> (T',) bool: the silhouettes that lie on their side.

    From each mask's second moments: its long axis within ``_LYING_DEG`` of the
    image's horizontal, and ``_LYING_ELONGATION`` times its short one. On the
    bench's true masks (golf, kicks, pitch, Taichi) no frame does: the long
    axis stays within 29° of the vertical; turned 90°, every frame of eleven
    cases does, and 96 % of the pitch's.
    """
    out = np.zeros(len(masks), bool)
    for t, m in enumerate(masks):
        mo = cv2.moments(np.asarray(m, np.uint8), binaryImage=True)
        if mo["m00"] < 10:
            continue
        a, b, c = mo["mu20"] / mo["m00"], mo["mu11"] / mo["m00"], mo["mu02"] / mo["m00"]
        half = np.hypot((a - c) / 2.0, b)
        big, small = (a + c) / 2.0 + half, (a + c) / 2.0 - half
        # the long axis's angle from the image's horizontal
        angle = 0.5 * np.degrees(np.arctan2(2.0 * b, a - c))
        out[t] = (abs(angle) < _LYING_DEG
                  and big > _LYING_ELONGATION ** 2 * max(small, 1e-9))
    return out


def check_upright(masks, reference, *, elevation=None, starts_anywhere=False, source=None):
    """InputError when the clip is turned while the reference stands: when
    ``LYING_SHARE`` of the silhouettes lie on their side (turned 90°), or when
    the first silhouettes fit the reference's first posture ``_TURNED_RATIO``
    times better turned by 180° (:func:`.camera_fit.turned_fit`): shot so,
    with the rotation metadata missing or wrong, since the camera model keeps
    the world's up the image's up. Skipped for a camera known to look down
    steeply (``elevation`` degrees, None when not known) or a reference that
    does not stand. ``starts_anywhere`` (an open begin, an overhang or a free
    order: the first frames need not show the reference's first posture)
    skips the test by 180°: a kick's clip started in mid-move, its leg
    raised, fits a standing first posture better upside down.
    source : the video or masks, for the message."""
    if elevation is not None and not np.isfinite(elevation):
        elevation = None     # named by the camera's own checks
    if elevation is not None and abs(elevation) > _STEEP_DEG:
        return
    x = reference.forward_kinematics()[1]
    height = np.ptp(x[..., 2], axis=1)
    width = np.maximum(np.ptp(x[..., 0], axis=1), np.ptp(x[..., 1], axis=1))
    if np.median(height) <= np.median(width):
        return
    lying = sideways_frames(masks)
    if lying.sum() >= LYING_SHARE * len(masks):
        raise InputError(f"the person lies on their side in {lying.sum()} of the {len(masks)} "
                         "frames while the reference stands: the video is probably turned "
                         "90° (shot so, with its rotation metadata missing or wrong); turn it "
                         "upright (sportsreg register "
                         "--rotate 90 or 270, or the add-on's Rotate), or give the camera's "
                         "elevation if it looks down steeply", source=source)
    if starts_anywhere:
        return
    try:
        given, turned = turned_fit(masks[:5], reference, elevation=elevation)
    except SportsRegError:
        return  # no person at the start: said where one is needed
    if turned * _TURNED_RATIO < given:
        raise InputError(f"the person looks upside down: the first frames fit the "
                         f"reference's first posture {given / turned:.2f} times better turned "
                         f"by 180° (d_S {turned:.2f} against {given:.2f}); the video is "
                         "probably upside down (shot so, with its rotation metadata missing or "
                         "wrong): turn it upright (sportsreg register --rotate 180, or the "
                         "add-on's Rotate); if it is upright but starts inside the move, say "
                         "so (--open-begin, or the add-on's Open Ends)", source=source)


def _starts_anywhere(config):
    """Whether a clip registered with `config` may start away from the reference's start."""
    return bool(config.open_begin or config.overhang > 0 or config.free_order)


def check_clip_length(n_video, reference, fps, overhang=0.0):
    """InputError when a clip of `n_video` frames at `fps` has more frames to match
    than the reference has: stage 2's C is one-to-one (eq. 6), and stage 4 needs it so.

    The frames an overhang may leave outside the reference do not count.
    """
    outside = 2 * temporal.overhang_frames(n_video, overhang)
    if n_video - outside > reference.n_frames:
        # a mocap take resampled to the video's rate (Blender's BVH import with Scale
        # FPS) has no frames to spare for a clip a little longer than the move
        slow = reference.fps <= fps * 1.001
        raise InputError(
            f"the clip has {n_video} frames ({n_video / fps:.1f} s at {fps:g} fps) to match "
            f"to a reference of {reference.n_frames} frames ({reference.n_frames / reference.fps:.1f} "
            f"s at {reference.fps:g} fps): each video frame needs a reference frame of its "
            "own (eq. 6); cut the clip to the move (--frames), let frames before and after "
            "it go unmatched (--overhang, the add-on's Overhang), or check both frame rates"
            + ("; a reference at the video's rate or below has no frames to spare: give "
               "the mocap at its own rate (in Blender, imported without Scale FPS, with "
               "Reference Rate set to it)" if slow else ""))


def duration_mismatch(reference, n_video, fps, ratio=2.0, *, part=False):
    """(reference seconds, clip seconds) when one lasts more than `ratio` times the
    other, which usually means a wrong frame rate (of the video or of the
    reference); None when they are alike. Only a warning's matter. `part`: the
    clip may cover part of the move (open ends), so only a clip that lasts
    `ratio` times longer than the reference is a mismatch."""
    ref_s, clip_s = reference.n_frames / reference.fps, n_video / fps
    shorter = ref_s > ratio * clip_s and not part
    return (ref_s, clip_s) if shorter or clip_s > ratio * ref_s else None


def _check_fps(fps):
    frame_rate("fps", fps)


def _check_seed(rng):
    if not isinstance(rng, (int, np.integer)) or isinstance(rng, bool) or rng < 0:
        raise InputError(f"the seed (rng) must be a whole number >= 0, got {rng!r}")


def transform_reference(motion, yaw_deg, pivot):
    """The reference turned by yaw about the vertical through (3,) pivot -> Motion."""
    r = rot.axis_rotation("Z", np.radians(yaw_deg))
    rotations = motion.rotations.copy()
    rotations[:, 0] = r @ rotations[:, 0]
    root = (motion.root - pivot) @ r.T + pivot
    return Motion(motion.skeleton, rotations, root, motion.fps, motion.source)


def _downsample(masks, size):
    return np.stack([cv2.resize(m.astype(np.float32), size, interpolation=cv2.INTER_AREA) > 0.5
                     for m in masks])


def _working_view(masks, camera, config):
    """Stage 2's working size -> (factor, the camera scaled to it, (T', h, w) masks at it)."""
    factor = min(1.0, config.work_height / camera.size[1])
    wcam = camera.scaled(factor)
    return factor, wcam, _downsample(masks, wcam.size)


def _reference_masks(body, motion, camera):
    g, x = motion.forward_kinematics()
    ends, radius = sil.project_capsules(body, g, x, camera)
    return sil.render_masks(ends, radius, camera.size), camera.project(x[:, 0])


def _stage2(reference, body, masks, camera, config, rng, progress):
    """-> (C, inside (T',), yaw, shift (T', 2), scale (T',), frame costs, reference under T)."""
    n_video, n_ref = len(masks), reference.n_frames
    factor, wcam, video_small = _working_view(masks, camera, config)
    pivot = reference.root[0].copy()
    # threads, not processes: the cost's tables are large and shared, and a
    # thread is as welcome inside Blender
    threads = _cores(config.workers)

    def dp(cost, found=None):
        # with an open end the clip's rate is not known until a pass has
        # found where it starts and ends: the later passes' slope prior
        # expects the rate the one before found
        rate = found.rate if found is not None and (config.open_begin or config.open_end) else None
        return temporal.correspondence(cost, n_video, n_ref, k=config.k, beta=config.beta,
                                       open_begin=config.open_begin, open_end=config.open_end,
                                       open_fraction=config.open_fraction,
                                       slope_weight=config.slope_weight, rate=rate,
                                       overhang=config.overhang)

    # pass 1: each pair's silhouettes brought together by their centroids (the
    # performer need not stand where the reference's root is)
    ref_masks, anchor = _reference_masks(body, reference, wcam)
    cost = FrameCost(ref_masks, anchor, video_small, factor=factor, threads=threads)
    corr = dp(lambda tv, tr: cost(tv, tr, cost.centroid_shift(tv, tr)))
    if progress:
        progress("stage2", 1, 4)
    # global turn about the vertical: scored on the matched pairs
    yaw = 0.0
    if config.yaw_range_deg > 0:
        pick = np.unique(np.linspace(0, n_video - 1, min(12, n_video)).astype(int))
        # each pair brought together by its centroids, as in pass 1: a turn
        # about the pivot also moves the silhouette, which is not what is scored
        best = (np.mean(cost(pick, corr.C[pick], cost.centroid_shift(pick, corr.C[pick]))), 0.0)
        own = np.arange(len(pick))
        for y in np.arange(-config.yaw_range_deg, config.yaw_range_deg + 1e-9, 5.0):
            if y == 0:
                continue
            turned = transform_reference(reference.frames(corr.C[pick]), y, pivot)
            m, a = _reference_masks(body, turned, wcam)
            c = FrameCost(m, a, video_small[pick], factor=factor, threads=threads)
            score = np.mean(c(own, own, c.centroid_shift(own, own)))
            best = min(best, (score, float(y)))
        yaw = best[1]
        if yaw != 0.0:
            reference = transform_reference(reference, yaw, pivot)
            ref_masks, anchor = _reference_masks(body, reference, wcam)
            cost = FrameCost(ref_masks, anchor, video_small, factor=factor, threads=threads)
            corr = dp(lambda tv, tr: cost(tv, tr, cost.centroid_shift(tv, tr)), corr)
    if progress:
        progress("stage2", 2, 4)
    # per-frame translation and scale, sampled at the matched pairs (yaw is global)
    tv = np.arange(n_video)
    base = np.zeros((n_video, 4))
    base[:, :2] = cost.centroid_shift(tv, corr.C)[:, :2]  # sampled about this

    def score(params):  # (M, N, 4) -> (M, N)
        m, n = params.shape[:2]
        p = (params + base[:, None, :]).reshape(m * n, 4)
        return cost(np.repeat(tv, n), np.repeat(corr.C, n), p).reshape(m, n)

    params, _ = temporal.sample_rigid(score, rng=rng, n=48, rounds=3, batch=n_video,
                                      translation_px=config.translation_px,
                                      scale_range=(0.9, 1.1), yaw_deg=1.0)
    params = params + base
    # the camera is static and the performer's size does not change: one scale;
    # translations are smoothed over time
    scale = np.full(n_video, float(np.exp(np.median(params[:, 2]))))
    shift = np.stack([_smooth(params[:, 0]), _smooth(params[:, 1])], -1)
    full = np.column_stack([shift, np.log(scale)])

    def cost_t(t_video, t_ref):
        return cost(t_video, t_ref, full[t_video])

    corr = dp(cost_t, corr)
    if progress:
        progress("stage2", 4, 4)
    return corr.C, corr.inside, yaw, shift, scale, corr.frame_cost, reference


def _smooth(x, radius=2):
    """Median filter of a (T',) series, then a small moving average."""
    from scipy.ndimage import median_filter, uniform_filter1d
    return uniform_filter1d(median_filter(x, size=2 * radius + 1, mode="nearest"), 3,
                            mode="nearest")


def _frame_posture(reference, t, shift_px, scale, camera):
    """Local rotations (J, 3, 3) and root (3,) of T_t'(B_t) in world metres.

    The image shift becomes a world translation in the image plane; the scale
    (about the root's image position) is left to the camera.
    """
    view = camera.rotation
    delta = (shift_px[0] * view[0] - shift_px[1] * view[1]) / (camera.scale * scale)
    return reference.rotations[t], reference.root[t] + delta


def _frame_camera(camera, scale, anchor_world):
    """The camera with its scale multiplied about the image position of a world point."""
    if scale == 1.0:
        return camera
    a = camera.project(anchor_world)
    cam = Camera(camera.azimuth, camera.elevation, camera.scale * scale, camera.offset,
                 camera.size)
    off = np.asarray(camera.offset) + (a - cam.project(anchor_world))
    return Camera(camera.azimuth, camera.elevation, camera.scale * scale, tuple(off),
                  camera.size)


def stage3(masks, postures, camera, body, params, *, seed, workers=0, chunk=8, progress=None,
           pool=None):
    """Posture candidates of every video frame, each from its initial posture.

    masks : (T', H, W) bool; postures : T' (local rotations (J, 3, 3), root (3,)).
    workers : processes (0: all cores; 1 inside Blender, whatever is asked).
    chunk : frames per work unit (the results depend on it, not on `workers`).
    pool : running worker processes to use (see :func:`worker_pool`), instead
        of starting `workers` of them.

    Returns
    -------
    list of T' (Candidates, occluded (P,) bool)
    """
    n_video = len(masks)
    chunks = [np.arange(s, min(s + chunk, n_video)) for s in range(0, n_video, chunk)]
    jobs = [(c, masks[c], [postures[t] for t in c], camera, body, params, seed)
            for c in chunks]
    return _run_stage3(jobs, _processes(workers), progress, chunk, n_video, pool=pool)


def max_workers():
    """The largest `workers` setting outside Blender (int): 4 per core."""
    return _WORKERS_PER_CORE * _cores(0)


def _cores(workers):
    """`workers` as a count: 0 is one per core."""
    return workers or os.cpu_count() or 1


def _processes(workers):
    """Worker processes for stage 3: `workers`, 0 for one per core; 1 inside Blender."""
    if _in_blender():
        return 1
    return _cores(workers)


def _in_blender():
    """Inside Blender sys.executable is Blender itself: no worker processes, and
    `workers` counts stage 2's threads only."""
    return "bpy" in sys.modules


def _run_stage3(jobs, workers, progress, chunk, n_video, work=None, pool=None):
    """Run the stage 3 work units, in worker processes when there are several cores.

    work : the function of a unit (default :func:`_stage3_chunk`), returning a list.
    pool : running worker processes to use instead of starting `workers`.
    """
    work = work or _stage3_chunk
    results = []

    def done(k):
        if progress:
            progress("stage3", min((k + 1) * chunk, n_video), n_video)

    if len(jobs) > 1:
        try:
            # workers is a count here (>= 1): one yields no pool, nor does Blender
            with worker_pool(min(workers, len(jobs)), given=pool) as pool:
                if pool is not None:
                    for k, res in enumerate(pool.map(work, jobs)):
                        results.extend(res)
                        done(k)
                    return results
        except BrokenProcessPool:
            warn_no_workers(stacklevel=3)
            results = []
    for k, job in enumerate(jobs):
        results.extend(work(job))
        done(k)
    return results


@contextlib.contextmanager
def worker_pool(workers=0, given=None):
    """Worker processes, started at once -> an executor, or None for one.

    workers : as for :func:`stage3` (0: one per core; 1 inside Blender). The
    processes are spawned now, not at the first work unit, so that their
    start (about a second: each imports numpy, SciPy and OpenCV) overlaps
    whatever the caller does next; and one pool serves every pass of stage 3
    (and the segmentation and stage 1 that come before it).
    given : a caller's running pool, yielded as it is (none is started).
    """
    if given is not None:
        yield given
        return
    count = _processes(workers)
    if count <= 1:
        yield None
        return
    # spawned, not forked: a fork taken while OpenCV's or BLAS's threads hold a
    # lock leaves the child waiting on it for ever
    with _one_blas_thread():
        pool = ProcessPoolExecutor(max_workers=count,
                                   mp_context=multiprocessing.get_context("spawn"),
                                   initializer=_worker_init)
        try:
            for _ in range(count):  # each submission starts a process while none is idle
                pool.submit(os.getpid)
        except BrokenProcessPool:  # they could not start: the first pass says so
            pass
    try:
        yield pool
    finally:
        pool.shutdown(wait=True, cancel_futures=True)


def _worker_init():
    """One thread per worker process: the processes already use every core."""
    cv2.setNumThreads(1)


_BLAS_THREADS = ("OPENBLAS_NUM_THREADS", "OMP_NUM_THREADS", "MKL_NUM_THREADS")


@contextlib.contextmanager
def _one_blas_thread():
    """While the workers are spawned, ask their BLAS for one thread each.

    A spawned process reads its BLAS thread count from the environment when
    numpy loads, before any initializer runs, so the variables are set here
    and put back afterwards; a value the user has set stands. A second BLAS
    thread per worker only contends with the other workers (golf 64_02 at the
    paper's settings: 4 s less system time, about 4 % less wall time).
    """
    saved = {k: os.environ.get(k) for k in _BLAS_THREADS}
    for k in _BLAS_THREADS:
        os.environ.setdefault(k, "1")
    try:
        yield
    finally:
        for k, v in saved.items():
            if v is None:
                os.environ.pop(k, None)
            else:
                os.environ[k] = v


# d_S by which a neighbouring frame's result must fit a frame better than its own
# start to be used (§10's fallback on the previous frame)
_FALLBACK_MARGIN = 0.05
_CHAIN_TURNS = (-10.0, -5.0, 5.0, 10.0)   # degrees a chained start is also turned by
# a chained result fitting its silhouette worse than this times the median fit of
# the frames inside the reference has lost the performer: it is searched again
# from the reference postures, from anywhere in the move, that fit the frame best
_LOST_FIT = 1.5
_RETRIEVE_STRIDE = 4    # reference frames between the postures matched against
_RETRIEVE_STARTS = 1    # the best-fitting postures (apart) that stage 3 starts from


def chain_outside(results, masks, inside, camera, body, params, *, seed, workers=0,
                  turns=_CHAIN_TURNS, reference=None, lost_fit=None, pool=None):
    """Stage 3 again on the frames outside the reference, chained outward from the move.

    A frame before the reference's start or after its end starts from the
    reference's first or last posture, which fits a golfer still at address
    but not one who lowers the arms after the finish or walks off. Each run
    of such frames is taken outward from the move, frame by frame, from the
    result of the frame next to it (nearer the move); a frame keeps its own
    result unless the chained one's first candidate fits its silhouette
    better by ``_FALLBACK_MARGIN`` of d_S. Outward, not in time order: the
    chains have no time direction.

    A performer who walks off turns about the vertical faster than stage 3's
    prior lets a chained posture follow; so the neighbour's posture is also
    turned by each of `turns` (degrees, about the vertical through its root),
    and if one of them fits the frame's silhouette better than the unturned
    one, stage 3 also starts from the best of them and the better-fitting
    first candidate is the chained result.

    A golfer lowering the club after the finish passes back through the
    follow-through's postures, which the chain cannot reach from the finish.
    Given the `reference` (Motion under T), a chained result that fits its
    silhouette worse (d_S) than `lost_fit` (default: ``_LOST_FIT`` times the
    median fit of the frames inside) has lost the performer: stage 3 also
    starts from the reference posture, from anywhere in the move, whose
    silhouette fits the frame best (:func:`_retrieved_starts`), and the
    better-fitting result is kept.

    results : stage3's list of T' (Candidates, occluded); masks : (T', H, W)
    bool; inside : (T',) bool; pool : as for :func:`stage3`. Returns the list
    with some frames replaced.
    """
    idx = np.flatnonzero(inside)
    if len(idx) == 0 or len(idx) == len(inside):
        return results
    runs = [(np.arange(idx[-1] + 1, len(inside)), idx[-1]),
            (np.arange(idx[0] - 1, -1, -1), idx[0])]
    turns = tuple(float(v) for v in turns)
    retrieval = None
    if reference is not None:
        if lost_fit is None:
            lost_fit = _LOST_FIT * float(np.median(_fits(results, masks, idx, body, camera)))
        retrieval = (reference.rotations, lost_fit)
    # the reference frame each run started from: the last one after the move, the first before
    anchors = (-1, 0)
    jobs = [(frames, masks[frames], [results[t] for t in frames], results[start], camera, body,
             params, seed, turns, None if retrieval is None else retrieval + (anchor,))
            for (frames, start), anchor in zip(runs, anchors) if len(frames)]
    out = list(results)
    for (frames, *_), chained in zip(jobs, _run_stage3(jobs, _processes(workers), None, 1,
                                                         len(inside), work=_chain_run,
                                                         pool=pool)):
        for t, res in zip(frames, chained):
            out[t] = res
    return out


def research_lost(results, masks, inside, C, camera, body, params, reference, *, seed,
                  workers=0, chunk=8, pool=None):
    """Stage 3 again on the frames inside the reference whose result has lost the performer.

    A frame whose first candidate fits its silhouette worse than ``_LOST_FIT``
    times the median fit of the frames inside is started again from the
    reference posture, from anywhere in the move, whose silhouette fits it
    best (:func:`_retrieved_starts`), and keeps the better-fitting result: a
    golfer who lowers the club while the expert at C still holds the finish.

    results : stage3's list of T' (Candidates, occluded); masks : (T', H, W)
    bool; inside : (T',) bool; C : (T',) reference frames; reference : Motion
    under T; pool : as for :func:`stage3`. Returns (the list with some frames
    replaced, the lost fit).
    """
    idx = np.flatnonzero(inside)
    if len(idx) == 0:
        return results, np.inf
    fits = _fits(results, masks, idx, body, camera)
    lost_fit = _LOST_FIT * float(np.median(fits))
    lost = idx[fits > lost_fit]
    chunks = [lost[s:s + chunk] for s in range(0, len(lost), chunk)]
    fit_of = dict(zip(idx.tolist(), fits))
    jobs = [(c, masks[c], [results[t] for t in c], [fit_of[t] for t in c], np.asarray(C)[c],
             camera, body, params, seed, reference.rotations) for c in chunks]
    out = list(results)
    for (frames, *_), found in zip(jobs, _run_stage3(jobs, _processes(workers), None, 1,
                                                       len(inside), work=_research_run,
                                                       pool=pool)):
        for t, res in zip(frames, found):
            out[t] = res
    return out, lost_fit


def _research_run(args):
    """One unit of :func:`research_lost` -> [one list of (Candidates, occluded) per frame]."""
    frames, masks, own, own_fits, C, camera, body, params, seed, rotations = args
    out = []
    for t, mask, res, res_fit, c in zip(frames, masks, own, own_fits, C):
        obs = sil.Observation.from_mask(mask)
        res, _ = _try_retrieved(rotations, int(c), res, res_fit, mask, obs, camera, body,
                                params, seed, t)
        out.append(res)
    return [out]


def _chain_params(params):
    """The search of :func:`chain_outside` for stage 3's `params` (BPParams).

    A neighbour's result is a near start: the fast preset's search (or the
    given one, when lighter) follows the motion, and at the paper's settings
    the frames outside do not cost twice as much as the others (on the bench,
    golf 64_03 and 64_06 selected 6.2° and 17.4° with it, 6.0° and 17.1°
    with the paper's search).
    """
    fast = PRESETS["fast"]
    if params.samples * params.iterations <= fast.samples * fast.iterations:
        return params
    return dataclasses.replace(fast, candidates=params.candidates)


def _first(res):
    """A stage 3 result's first candidate as a posture: (local (J, 3, 3), root (3,))."""
    return res[0].local_rotations[0], res[0].root[0]


def _fit(body, camera, posture, obs):
    """d_S of a posture (local rotations, root) against an Observation."""
    g, x = body.skeleton.forward_kinematics(*posture)
    return sil.capsule_distance(*sil.project_capsules(body, g, x, camera), obs)


def _fits(results, masks, frames, body, camera):
    """(F,) d_S of each listed frame's first candidate against its silhouette."""
    return np.array([_fit(body, camera, _first(results[t]), sil.Observation.from_mask(masks[t]))
                     for t in frames])


def _search(posture, obs, camera, body, params, seed, t):
    """Stage 3 on video frame t from one start posture -> (Candidates, occluded)."""
    cands, beliefs = frame_candidates(obs, camera, body, *posture, params, rng=[seed, int(t)])
    return cands, beliefs.occluded


def _try_retrieved(rotations, anchor, res, res_fit, mask, obs, camera, body, params, seed, t):
    """A frame's result and its fit, after stage 3 from the retrieved starts
    (:func:`_retrieved_starts`, about `res`): the better-fitting kept."""
    for begin in _retrieved_starts(rotations, body, camera, _first(res), mask, anchor=anchor):
        found = _search(begin, obs, camera, body, params, seed, t)
        found_fit = _fit(body, camera, _first(found), obs)
        if found_fit < res_fit:
            res, res_fit = found, found_fit
    return res, res_fit


def _retrieved_starts(rotations, body, camera, posture, mask, *, anchor,
                      count=_RETRIEVE_STARTS, stride=_RETRIEVE_STRIDE, work_height=80):
    """The reference postures, from anywhere in the move, that fit one frame best.

    rotations : (T, J, 3, 3) the reference's local rotations; posture : (local
    (J, 3, 3), root (3,)) the frame's current estimate, started from reference
    frame `anchor`. Every reference posture is turned about the vertical by
    as much as the estimate's root has turned from the anchor's (a golfer
    walking off), moved so that its silhouette's centroid is the frame's, and
    ranked by |S xor S'| / |S'| at `work_height`. Returns up to `count`
    postures [(local, root)], at least 2 `stride` reference frames apart.
    """
    factor = min(1.0, work_height / camera.size[1])
    wcam = camera.scaled(factor)
    obs = _downsample(mask[None], wcam.size)[0]
    ys, xs = np.nonzero(obs)
    if len(xs) == 0:
        return []
    frames = np.arange(0, len(rotations), stride)
    local = rotations[frames].copy()                                  # (S, J, 3, 3)
    # the turn about Z that best takes the anchor's root onto the estimate's
    a = posture[0][0] @ rotations[anchor][0].T
    yaw = np.arctan2(a[1, 0] - a[0, 1], a[0, 0] + a[1, 1])
    local[:, 0] = rot.axis_rotation("Z", yaw) @ local[:, 0]
    root = np.broadcast_to(posture[1], (len(frames), 3))
    g, x = body.skeleton.forward_kinematics(local, root)
    ends, radius = sil.project_capsules(body, g, x, wcam)             # (S, C, 2, 2)
    shift = np.zeros((len(frames), 2))
    for i, m in enumerate(sil.render_masks(ends, radius, wcam.size)):
        my, mx = np.nonzero(m)
        if len(mx):
            shift[i] = xs.mean() - mx.mean(), ys.mean() - my.mean()
    moved = sil.render_masks(ends + shift[:, None, None, :], radius, wcam.size)
    score = np.count_nonzero(moved ^ obs, axis=(1, 2))
    view = camera.rotation
    out, taken = [], []
    for i in np.argsort(score, kind="stable"):
        if len(out) == count:
            break
        if any(abs(int(frames[i]) - t) < 2 * stride for t in taken):
            continue
        dx, dy = shift[i] / factor
        out.append((local[i], posture[1] + (dx * view[0] - dy * view[1]) / camera.scale))
        taken.append(int(frames[i]))
    return out


def _chain_run(args):
    """One run of :func:`chain_outside` -> [one list of (Candidates, occluded) per frame]."""
    frames, masks, own, start, camera, body, params, seed, turns, retrieval = args

    def fit(posture, obs):
        return _fit(body, camera, posture, obs)

    def search(posture, obs, t):
        return _search(posture, obs, camera, body, params, seed, t)

    prev, out = start, []
    for t, mask, res in zip(frames, masks, own):
        obs = sil.Observation.from_mask(mask)
        posture = _first(prev)
        chained = search(posture, obs, t)
        score, best = fit(posture, obs), None
        for deg in turns:
            local = posture[0].copy()
            local[0] = rot.axis_rotation("Z", np.radians(deg)) @ local[0]
            f = fit((local, posture[1]), obs)
            if f < score:
                score, best = f, (local, posture[1])
        chained_fit = fit(_first(chained), obs)
        if best is not None:
            turned = search(best, obs, t)
            turned_fit = fit(_first(turned), obs)
            if turned_fit < chained_fit:
                chained, chained_fit = turned, turned_fit
        if retrieval is not None and chained_fit > retrieval[1]:
            chained, chained_fit = _try_retrieved(retrieval[0], retrieval[2], chained,
                                                  chained_fit, mask, obs, camera, body, params,
                                                  seed, t)
        if chained_fit + _FALLBACK_MARGIN < fit(_first(res), obs):
            res = chained
        out.append(res)
        prev = res
    return [out]


def _stage3_chunk(args):
    """Stage 3 over consecutive video frames (one work unit).

    §10's fallback chains the frames: a frame whose neighbour's result fits its
    silhouette better than the reference does (by 0.05 of d_S, both scored on
    this frame) gets that result as a second start. The chain runs outward from
    the frame the reference fits best, so it has no time direction.
    """
    (frames, masks, postures, camera, body, params, seed) = args
    n = len(frames)
    obs = [sil.Observation.from_mask(m) for m in masks]

    def fit(posture, o):
        return _fit(body, camera, posture, o)

    own = [fit(postures[i], obs[i]) for i in range(n)]
    anchor = int(np.argmin(own))
    # (frame, the neighbour it may start from): the anchor, then each side outward
    left = [(i, i + 1) for i in range(anchor - 1, -1, -1)]
    right = [(i, i - 1) for i in range(anchor + 1, n)]
    order = [(anchor, None)] + left + right
    res = [None] * n
    for i, j in order:
        prev = None
        if j is not None:
            est = _first(res[j])
            if own[i] > fit(est, obs[i]) + _FALLBACK_MARGIN:
                prev = est
        cands, beliefs = frame_candidates(obs[i], camera, body, *postures[i], params,
                                          previous=prev, rng=[seed, int(frames[i])])
        res[i] = (cands, beliefs.occluded)
    return res


def stage4(reference, C, inside, cand_rot, cand_pos, valid, body, fps, config, frames=None):
    """Stage 4 on the video frames inside the reference; outside them (overhang)
    each frame takes its candidate nearest the reference frame it stays on.

    reference : the reference Motion as stage 2 turned it; C : (T',) stage 2's
    correspondence; inside : (T',) bool; cand_rot : (T', K, P, 3, 3), cand_pos :
    (T', K, J, 3), valid : (T', K) the candidates; config : Config; frames :
    optional (T',) the number each video frame is known by, for the messages.
    -> Refinement over all T' frames."""
    boundaries = None if config.boundaries is None else list(config.boundaries)
    a = int(np.argmax(inside))
    b = len(inside) - int(np.argmax(inside[::-1]))
    part = slice(a, b)
    frames = np.arange(len(C)) if frames is None else np.asarray(frames)
    fin = refine(reference, C[part], cand_rot[part], cand_pos[part], valid[part], body=body,
                 fps=fps, params=config.refine, boundaries=boundaries, frames=frames[part])
    if a == 0 and b == len(inside):
        return fin
    out = ~inside
    ref_rot, _ = body.part_frames(*reference.frames(C[out]).forward_kinematics())
    parts = body.posture_error(cand_rot[out], ref_rot[:, None])  # (outside, K, P)
    n_parts = parts.shape[-1]
    sel = np.zeros(len(C), dtype=np.intp)
    part_err = np.zeros((len(C), n_parts))
    sel[out] = np.argmin(np.where(valid[out], parts.mean(-1), np.inf), 1)
    part_err[out] = parts[np.arange(len(sel[out])), sel[out]]
    out_C = np.array(C)
    out_C[part], sel[part], part_err[part] = fin.C, fin.selected, fin.part_error_deg
    return Refinement(out_C, sel, part_err.mean(-1), part_err, fin.boundaries_ref,
                      np.asarray(fin.boundaries_video) + a, fin.cost)


_REFIT_SETTLED_DEG = 2.0  # a refit that turns the view less than this is final


def fit_camera(reference, masks, *, fps, config=None, rng=0, azimuth=None, elevation=None,
               scale=None, offset=None, segmented=False, refits=3, pool=None, source=None,
               body=None):
    """Stage 1 for a video without a camera, with stage 2's help -> CameraFit.

    :func:`.camera_fit.estimate_camera` fits the view to the first frames and
    to a coarse DTW over the clip; stage 2 (as :func:`register` runs it, with
    ``config``'s band, open ends and overhang) then matches every frame under
    that camera, and :func:`.camera_fit.refit_camera` fits the view again to
    the frames matched inside the reference. On the bench's true masks
    (``sportsreg bench camera``, with step 4's parabola) this took the azimuth
    error from 8.8° to 3.6° on golf 64_06, whose golfer walks off after the
    finish (frames the coarse DTW had paired with the finish), and from
    3.7-4.7° to 0.9-1.9° on the warped side views.

    While a refit turns the view by ``_REFIT_SETTLED_DEG`` or more, stage 2
    runs again under it and it is refitted again, up to ``refits`` times; the
    refit kept is then the one under which stage 2 matched the frames inside
    the reference at the least mean cost (a golfer walking off after the
    finish costs about as much under any view). A clip that starts far into
    the reference (kick 10_03, half-way) is fitted first to the wrong
    postures, and each round's better C brings the view nearer: −24.9° →
    −20.0 → −10.9 → −4.9°. Run to the end every time, the rounds took 3
    times as long on the bench, moved the azimuth of the other cases by at
    most 2.8° (either way) and their scale by up to 1.6 % (golf 64_02 +1.2 →
    +2.8 %); so a refit that turns the view by less than
    ``_REFIT_SETTLED_DEG`` is final, as it was before the rounds, after one
    run of stage 2. The first camera is not a contender: its cost is as low
    as a refit's within 1-2 % either way (golf side view without a plate:
    +5.6° scored below the refit's +3.4°). The result's
    ``alternatives[0]`` keeps the camera before the refits; its scores are
    those of ``estimate_camera``.

    reference : Motion (retargeted to the performer); masks : (T', H, W) bool;
    fps : the video's frame rate; azimuth, elevation, scale, offset: the
    user's fixed values, kept as given; segmented : the masks were segmented
    from the video (see :func:`.camera_fit.estimate_camera`); refits : int
    >= 1; pool : running worker processes (:func:`worker_pool`) to score the
    views in, instead of starting them here (the result does not depend on
    them); source : the video or masks, for the messages; body : as
    :func:`register`'s.
    """
    config = config or Config()
    _check_fps(fps)
    _check_seed(rng)
    body = body_of(reference, body)
    masks = check_masks(masks, source=source)
    check_clip_length(len(masks), reference, fps, config.overhang)
    check_upright(masks, reference, elevation=elevation,
                  starts_anywhere=_starts_anywhere(config), source=source)
    if not isinstance(refits, (int, np.integer)) or isinstance(refits, bool) or refits < 1:
        raise InputError(f"refits must be a whole number >= 1, got {refits!r}")
    fixed = dict(azimuth=azimuth, elevation=elevation, scale=scale, offset=offset)
    with worker_pool(config.workers, given=pool) as pool:
        return _fit_camera(reference, body, masks, fps, config, rng, fixed, segmented, refits,
                           pool)


def body_of(reference, body=None):
    """The Body a registration of `reference` scores: `body` when it is over
    `reference`'s skeleton (InputError otherwise), else the part map's."""
    if body is None:
        return Body.from_skeleton(reference.skeleton)
    if not isinstance(body, Body):
        raise InputError(f"body must be a Body, got {type(body).__name__}")
    mine, its = reference.skeleton, body.skeleton
    if (its is not mine and (mine.names != its.names
                             or not np.allclose(mine.offsets, its.offsets, atol=1e-6))):
        raise InputError(f"the body ({body.shape}) is over another skeleton than the "
                         "reference's: fit it to the reference's own armature")
    return body


def _fit_camera(reference, body, masks, fps, config, rng, fixed, segmented, refits, pool):
    """:func:`fit_camera`'s work, its arguments checked, in the worker processes `pool`."""
    fit = estimate_camera(masks, reference, body=body, fps=fps, rng=rng, segmented=segmented,
                          pool=pool, **fixed)
    if None not in fixed.values():
        return fit

    def matched(camera):  # -> (stage 2's mean cost inside the reference, C, NaN outside it)
        C, inside, *_, cost, _ = _stage2(reference, body, masks, camera, config, rng, None)
        return float(np.mean(cost[inside])), np.where(inside, C, np.nan)

    camera = fit.camera
    C = matched(camera)[1]
    best = None                           # (cost, camera): the refit stage 2 matched best
    for k in range(refits):
        new = refit_camera(masks, reference, camera, C, body=body, segmented=segmented,
                           pool=pool, **fixed)
        settled = abs(_wrap(new.azimuth - camera.azimuth)) < _REFIT_SETTLED_DEG
        if settled or (k == refits - 1 and best is None):
            # the refit stands, unless an earlier refit matched better
            if best is None or best[1] is camera:
                best = (None, new)
            break
        camera = new
        cost, C = matched(camera)
        if best is None or cost < best[0]:
            best = (cost, camera)
    return dataclasses.replace(fit, camera=best[1])


def _stage3_passes(masks, ref_t, C2, inside, shift, scale, camera, body, config, rng, progress,
                   pool):
    """Stage 3 and its passes on lost frames and on the frames outside the
    reference, as :func:`register` runs them -> (results, the frames' camera)."""
    params = config.bp_params
    cam = _frame_camera(camera, float(scale[0]), ref_t.root[C2[0]])
    postures = [_frame_posture(ref_t, C2[t], shift[t], scale[t], camera)
                for t in range(len(masks))]
    results = stage3(masks, postures, cam, body, params, seed=rng, workers=config.workers,
                     chunk=config.chunk, progress=progress, pool=pool)
    lost_fit, retrieval = None, None
    if config.retrieve_lost:
        retrieval = ref_t
        results, lost_fit = research_lost(results, masks, inside, C2, cam, body, params, ref_t,
                                          seed=rng, workers=config.workers, chunk=config.chunk,
                                          pool=pool)
    if config.chain_outside:
        results = chain_outside(results, masks, inside, cam, body, _chain_params(params),
                                seed=rng, workers=config.workers, reference=retrieval,
                                lost_fit=lost_fit, pool=pool)
    return results, cam


def register(reference, masks, *, camera, fps, config=None, progress=None, rng=0,
             pool=None, frames=None, source=None, body=None):
    """Register a reference motion against a video's silhouettes.

    Parameters
    ----------
    reference : Motion, the expert's motion (already retargeted to the performer).
    masks : (T', H, W) bool silhouettes of the performer.
    camera : Camera (scaled orthographic) of the video.
    fps : float, video frame rate.
    config : Config.
    progress : optional callable(stage: str, done: int, total: int).
    rng : int seed.
    pool : running worker processes (:func:`worker_pool`) for stage 3, instead
        of starting them here (a caller that also fits the camera starts them
        once for both).
    frames : optional (T',) the video frame number of each mask (when the
        masks are a range of the clip, or frames were left out), for the
        messages; source : the video or masks, for the messages.
    body : optional Body over `reference`'s skeleton (e.g. its capsules
        fitted to the armature's mesh, :meth:`.body.Body.fitted_to`); default
        the part map's.

    Returns
    -------
    Registration
    """
    config = config or Config()
    _check_fps(fps)
    _check_seed(rng)
    masks = check_masks(masks, size=camera.size, frames=frames, source=source)
    check_clip_length(len(masks), reference, fps, config.overhang)
    body = body_of(reference, body)
    check_upright(masks, reference, elevation=camera.elevation,
                  starts_anywhere=_starts_anywhere(config), source=source)
    seconds = {}
    given, order, bounds, laid_out = reference, None, None, None
    # started now (unless given): their imports overlap stage 2
    with worker_pool(config.workers, given=pool) as pool:
        t0 = time.perf_counter()
        if config.free_order:
            bounds = reference_boundaries(reference, params=config.refine.boundary_params(),
                                          boundaries=config.boundaries)
            order = find_order(reference, body, masks, camera, config, bounds)
            if not order.in_order:
                laid_out, vb = segment_order.virtual_frames(bounds, order.segments)
                reference = reference.frames(laid_out)
                config = dataclasses.replace(config, boundaries=tuple(int(b) for b in vb))
                try:
                    check_clip_length(len(masks), reference, fps, config.overhang)
                except InputError as e:
                    raise InputError(f"{describe_order(order)}: as performed {e}; or "
                                     "register without free order", source=source) from None
            seconds["order"] = time.perf_counter() - t0
        t_stage2 = time.perf_counter()
        C2, inside, yaw, shift, scale, cost2, ref_t = _stage2(reference, body, masks, camera,
                                                             config, rng, progress)
        seconds["stage2"] = time.perf_counter() - t_stage2
        t1 = time.perf_counter()
        results, cam = _stage3_passes(masks, ref_t, C2, inside, shift, scale, camera, body,
                                      config, rng, progress, pool)
        seconds["stage3"] = time.perf_counter() - t1

    # stage 4
    n_video = len(masks)
    t2 = time.perf_counter()
    kmax = max(len(c.flips) for c, _ in results)
    n_parts, n_joints = body.n_parts, reference.skeleton.n_joints
    cand_rot = np.tile(np.eye(3), (n_video, kmax, n_parts, 1, 1))
    cand_pos = np.zeros((n_video, kmax, n_joints, 3))
    cand_local = np.tile(np.eye(3), (n_video, kmax, n_joints, 1, 1))
    cand_root = np.zeros((n_video, kmax, 3))
    valid = np.zeros((n_video, kmax), dtype=bool)
    occluded = np.zeros((n_video, n_parts), dtype=bool)
    for t, (c, occ) in enumerate(results):
        k = len(c.flips)
        cand_rot[t, :k], cand_pos[t, :k] = c.part_rotations, c.positions
        cand_local[t, :k], cand_root[t, :k] = c.local_rotations, c.root
        valid[t, :k] = True
        occluded[t] = occ
    fin = stage4(ref_t, C2, inside, cand_rot, cand_pos, valid, body, fps, config, frames)
    tv = np.arange(n_video)
    sel = fin.selected
    g, x = ref_t.forward_kinematics()
    ref_rot, _ = body.part_frames(g, x)
    part_rot, local, root = cand_rot[tv, sel], cand_local[tv, sel], cand_root[tv, sel]
    positions, part_err = cand_pos[tv, sel], fin.part_error_deg
    sigma = config.refine.deviation_smooth * fps
    if sigma > 0:
        smoothed = smooth_deviations(part_rot, ref_rot[fin.C], sigma, runs=inside)
        local = body.pose_parts(local, smoothed)
        gs, positions = body.skeleton.forward_kinematics(local, root)
        part_rot = body.part_frames(gs, positions)[0]
        part_err = body.posture_error(ref_rot[fin.C], part_rot)
    seconds["stage4"] = time.perf_counter() - t2
    seconds["total"] = time.perf_counter() - t0
    if progress:
        progress("stage4", 1, 1)

    # the expert at C under T: the same image shift as the performer
    ref_pos = x[fin.C] + np.stack([_frame_posture(ref_t, 0, shift[t], scale[t], camera)[1]
                                   - ref_t.root[0] for t in tv])[:, None, :]
    reg = Registration(
        body=body, camera=cam, fps=float(fps), reference=ref_t, C=fin.C, C_stage2=C2,
        inside=inside,
        yaw_deg=yaw, shift_px=shift, scale=scale, cand_part_rotations=cand_rot,
        cand_positions=cand_pos, cand_valid=valid, selected=sel,
        part_rotations=part_rot, local_rotations=local, root=root, positions=positions,
        reference_part_rotations=ref_rot[fin.C], reference_positions=ref_pos,
        error_deg=part_err.mean(-1), part_error_deg=part_err,
        boundaries_reference=fin.boundaries_ref, boundaries_video=fin.boundaries_video,
        occluded=occluded, stage2_cost=cost2, seconds=seconds, order=order,
        segment_boundaries=bounds, given_camera=camera)
    if laid_out is None:
        return reg
    # back to the reference's own frames, under the same T
    own = given if yaw == 0.0 else transform_reference(given, yaw, reference.root[0].copy())
    return dataclasses.replace(reg, reference=own, C=laid_out[reg.C],
                               C_stage2=laid_out[reg.C_stage2],
                               boundaries_reference=laid_out[reg.boundaries_reference])


def find_order(reference, body, masks, camera, config, boundaries):
    """The reference segments the clip performs, in order (§10) -> order.SegmentOrder.

    Every video frame is scored against a grid of reference frames (every
    ``n_ref // (2 T')``-th, at least every one, and every boundary) by stage
    2's first cost (the silhouettes at the working size, brought together by
    their centroids), and :func:`.order.segment_order` finds the path; the
    order's path is in reference frames. boundaries : (S + 1,) the
    reference's segment boundaries; config : Config (k, slope_weight, the
    open ends, overhang, jump_weight, max_jump, work_height, workers).
    """
    d, grid, w = _order_costs(reference, body, masks, camera, config, boundaries)
    jump = config.jump_weight * float(np.median(d.min(1)))
    found = segment_order.segment_order(d, np.searchsorted(grid, boundaries), w=w,
                                        jump_cost=jump, slope_weight=config.slope_weight,
                                        open_begin=config.open_begin,
                                        overhang=config.overhang > 0,
                                        open_end=config.open_end,
                                        max_jump=int(config.max_jump))
    return dataclasses.replace(found, path=grid[found.path])


def _order_costs(reference, body, masks, camera, config, boundaries):
    """:func:`find_order`'s frame costs -> ((T', M) costs, (M,) the reference frame of
    each column, the longest step of C in columns)."""
    n_video, n_ref = len(masks), reference.n_frames
    factor, wcam, video_small = _working_view(masks, camera, config)
    step = max(1, n_ref // (2 * n_video))
    grid = np.union1d(np.arange(0, n_ref, step), boundaries)
    ref_masks, anchor = _reference_masks(body, reference.frames(grid), wcam)
    cost = FrameCost(ref_masks, anchor, video_small, factor=factor,
                     threads=_cores(config.workers))
    # every pair, brought together by their centroids as in stage 2's first pass
    # (FrameCost batches and threads them itself)
    tv = np.repeat(np.arange(n_video), len(grid))
    tc = np.tile(np.arange(len(grid)), n_video)
    d = cost(tv, tc, cost.centroid_shift(tv, tc)).reshape(n_video, len(grid))
    return d, grid, -(-(temporal.window_size(n_video, n_ref, k=config.k) + 1) // step)
