"""Stage 4 (§7): performer segment boundaries, candidate selection, refined C.

Inputs are the outputs of the earlier stages, as arrays: the approximate
correspondence ``C`` of stage 2 (:mod:`.temporal`) and, per video frame, the
posture candidates of stage 3 as part rotations with a validity mask (frames
may have different candidate counts) and their joint positions.

The pieces, each usable alone:

* :func:`performer_boundaries` (§7.1, eq. 12): for each reference boundary,
  smooth candidate sequences in a window around the initial estimate, the
  frames where they turn (the test of :mod:`.boundaries`), and eq. 12.
* :func:`band_limits`: the reference frames each video frame may match: a
  band of ``band`` frames around stage 2's ``C``, bent so that it passes
  through the pinned segment end points.
* :func:`posture_costs`: ``d_c(t', t, l) = d_B(B_t, B'_t'l)`` (mean over
  parts, :meth:`Body.posture_error`) on the band.
* :func:`refine_dp` (eqs. 13–17): the DP over ``(t', t, l)``.
* :func:`refine_segments` runs the last three; :func:`refine` the whole stage.

Frame numbering is zero-based (``L' = T' - 1``, ``L = T - 1``). As in stage 2,
``C`` is strictly increasing with steps ``C(t') - C(t'-1)`` in ``[1, w + 1]``,
``w = ceil(k L / L')``.

Choices the paper leaves open
-----------------------------
* The segments are solved in one DP over the whole clip with every boundary
  pinned (``C(t'_b) = t_b``). Inside a segment this is eqs. 13–17; across a
  boundary it means the boundary frame has one selected candidate (not one
  per neighbouring segment) and ``d_s`` is also charged across it. The sum
  of eq. 13 is minimised over the clip (not the per-segment average; the
  segment lengths are fixed, so inside one segment both agree).
* Reference boundaries outside ``[C(0), C(T'-1)]`` are dropped and the clip
  ends are pinned to ``C(0)`` and ``C(T'-1)``, so an open-begin/open-end
  stage 2 result is handled.
* Eq. 17 is evaluated exactly but not by brute force: for each previous
  reference frame ``s`` the K terms ``D(t'-1, s, k') + λ (a - d_c(t'-1, s, k'))²``
  are parabolas in ``a = d_c(t', t, l)`` with equal curvature, so their
  minimum is a lower envelope of K lines (plus ``λ a²``), built once per ``s``
  in O(K²), cut to the range of the frame's ``a`` values, and queried for all
  ``(t, i, l)`` by one ``np.searchsorted`` over every row's breakpoints. Cost
  per video frame: O(band · (w + 1) · K · log(band · K) + band · K²) instead
  of O(band · (w + 1) · K²). The chosen term is then evaluated as eq. 17
  writes it, so the result equals the naive loops' (tests/core/test_refine.py).
"""

import math
import warnings
from dataclasses import dataclass

import numpy as np

from .boundaries import (MAX_SMOOTH_S, BoundaryParams, _lag_frames,
                         direction_change, reference_boundaries, turn_peaks)
from . import checks
from .errors import InputError, SportsRegError, SportsRegWarning
from .rotations import smooth_rotations
from .temporal import relative_step_costs, window_size

__all__ = ["RefineParams", "Refinement", "performer_boundaries", "band_limits",
           "posture_costs", "refine_dp", "refine_segments", "refine", "smooth_deviations"]


@dataclass(frozen=True)
class RefineParams:
    """Parameters of stage 4.

    Attributes
    ----------
    lam : float >= 0
        λ of eq. 13, the weight of ``d_s`` (squared degrees) against ``d_c``
        (degrees). The paper gives no value; at 0.5 a change of the error by
        1.4° between frames costs as much as 1° of error.
    slope_weight : float >= 0
        Stage 2's prior on the rate of C (:func:`.temporal.step_costs`),
        relative to the typical ``d_c`` of a frame (0: eqs. 13–17 alone).
        Beyond the paper: without it, candidates that fit poorly let the
        refined C wander off stage 2's (golf_warp_side: 8.8 -> 13.2 reference
        frames of error).
    window : float >= 1
        k of the window ``w = ceil(k L / L')`` (as stage 2; paper §5: 10).
    band : int >= 0
        Half-width, in reference frames, of the band around stage 2's C in
        which the refined C is searched.
    omega : float >= 0
        ω of §7.1 in seconds: the window reaches ``round(omega * fps)``
        video frames either side of the initial boundary estimate.
    sequences : int >= 1
        How many smooth candidate sequences are tried per boundary (§7.1
        step 2): the best path through each candidate at the initial
        estimate, the smoothest ``sequences`` of them.
    alpha_deg, joint, smooth, lag, min_speed, min_gap
        The turn test of :class:`.boundaries.BoundaryParams`, used for the
        reference boundaries and (as α') for the performer's.
    stage2_contender, contender_ratio : bool, float >= 1
        Beyond the paper: where every turning frame is unlike the reference
        boundary's posture, the frame stage 2 matched to the boundary is
        taken instead: when the turning frames' candidates nearest the
        reference posture are all more than `contender_ratio` times as far
        from it (d_B) as stage 2's frame's nearest. Where the candidates'
        wrist track is noisy (an arm over the torso, seen side on) the
        sequences can turn only away from the true boundary; eq. 12 then
        takes a wrong turn (golf_warp_side's top of the backswing: 14 frames
        late and 56° unlike the reference posture, against 4 frames and
        6.6° at stage 2's frame; on the bench's real takes the ratio stays
        under 2.5). False: eq. 12 over the turns only.
    deviation_smooth : float >= 0
        Beyond the paper: the s.d., in seconds, of the Gaussian that smooths
        each part's deviation from the reference at C over time once the
        candidates are selected (:func:`smooth_deviations`; 0: the selected
        candidates as they are). Constraint C asks for posture errors that
        change slowly; candidates are a discrete choice, and the one picked
        carries its frame's own BP noise. On the bench (fast preset, 12
        cases) 1/15 s (2 frames at 30 fps) lowered the selected posture's
        error on every case, by 0.1-0.3°.
    """

    lam: float = 0.5
    slope_weight: float = 0.1
    window: float = 10.0
    band: int = 100
    omega: float = 0.5
    sequences: int = 3
    alpha_deg: float = BoundaryParams.alpha_deg
    joint: str = BoundaryParams.joint
    smooth: float = BoundaryParams.smooth
    lag: float = BoundaryParams.lag
    min_speed: float = BoundaryParams.min_speed
    min_gap: float = BoundaryParams.min_gap
    stage2_contender: bool = True
    contender_ratio: float = 3.0
    deviation_smooth: float = 0.067

    def __post_init__(self):
        if not isinstance(self.stage2_contender, (bool, np.bool_)):
            raise InputError(f"stage2_contender must be True or False, got "
                             f"{self.stage2_contender!r}")
        checks.number("lam", self.lam, minimum=0.0)
        checks.number("slope_weight", self.slope_weight, minimum=0.0)
        checks.number("window", self.window, minimum=1.0)
        checks.number("omega", self.omega, minimum=0.0)
        checks.number("contender_ratio", self.contender_ratio, minimum=1.0)
        checks.number("deviation_smooth", self.deviation_smooth, minimum=0.0,
                      maximum=MAX_SMOOTH_S)
        for name in ("band", "sequences"):
            v = getattr(self, name)
            if isinstance(v, bool) or not isinstance(v, (int, np.integer)):
                raise InputError(f"{name} must be a whole number, got {v!r}")
        if self.band < 0:
            raise InputError(f"band must be >= 0, got {self.band!r}")
        if self.sequences < 1:
            raise InputError(f"sequences must be >= 1, got {self.sequences!r}")
        self.boundary_params()

    def boundary_params(self):
        """The turn test as :class:`.boundaries.BoundaryParams`."""
        return BoundaryParams(alpha_deg=self.alpha_deg, joint=self.joint, smooth=self.smooth,
                              lag=self.lag, min_speed=self.min_speed, min_gap=self.min_gap)


@dataclass(frozen=True, eq=False)
class Refinement:
    """Result of stage 4.

    Attributes
    ----------
    C : (T',) ndarray of intp
        Refined correspondence, strictly increasing.
    selected : (T',) ndarray of intp
        ℓ(t'): index of the selected candidate in each frame.
    error_deg : (T',) ndarray
        ε_t' = d_B(B_C(t'), B'_t'ℓ(t')), mean over parts, degrees.
    part_error_deg : (T', P) ndarray
        The same per body part.
    boundaries_ref : (B,) ndarray of intp
        Reference segment boundaries used (first C(0), last C(T'-1)).
    boundaries_video : (B,) ndarray of intp
        Matching performer boundaries (first 0, last T'-1).
    cost : float
        Σ over frames of d_c + λ d_s (eq. 13 times T').
    """

    C: np.ndarray
    selected: np.ndarray
    error_deg: np.ndarray
    part_error_deg: np.ndarray
    boundaries_ref: np.ndarray
    boundaries_video: np.ndarray
    cost: float

    @property
    def mean_error_deg(self):
        """E_D of eq. 2."""
        return float(np.mean(self.error_deg))


# --------------------------------------------------------------------------- input

def _candidates(cand_rot, valid, n_parts=None, frames=None):
    """frames : (T',) numbers the video frames in messages (default 0, 1, ...)."""
    r = np.asarray(cand_rot, dtype=float)
    if r.ndim != 5 or r.shape[-2:] != (3, 3):
        raise InputError(f"cand_rot must be (T', K, P, 3, 3), got {r.shape}")
    if n_parts is not None and r.shape[2] != n_parts:
        raise InputError(f"cand_rot has {r.shape[2]} parts, the body has {n_parts}")
    v = np.asarray(valid)
    if v.shape != r.shape[:2]:
        raise InputError(f"valid must be (T', K) = {r.shape[:2]}, got {v.shape}")
    v = v.astype(bool) & np.all(np.isfinite(r), axis=(2, 3, 4))
    empty = ~v.any(axis=1)
    if np.any(empty):
        first = int(np.argmax(empty))
        number = first if frames is None else int(np.asarray(frames)[first])
        raise InputError(f"video frame {number} has no valid candidate")
    return r, v


def _reference(ref_rot, n_parts):
    r = np.asarray(ref_rot, dtype=float)
    if r.ndim != 4 or r.shape[1:] != (n_parts, 3, 3):
        raise InputError(f"ref_rot must be (T, {n_parts}, 3, 3), got {r.shape}")
    if not np.all(np.isfinite(r)):
        bad = int(np.argwhere(~np.all(np.isfinite(r), axis=(1, 2, 3)))[0, 0])
        raise InputError(f"ref_rot is not finite at reference frame {bad}")
    return r


def _correspondence(C, n_video, n_ref):
    c = np.asarray(C)
    if n_video < 2:
        raise InputError(f"stage 4 needs at least 2 video frames, got {n_video}")
    if c.shape != (n_video,):
        raise InputError(f"C must be (T',) = ({n_video},), got {c.shape}")
    if not np.issubdtype(c.dtype, np.integer):
        raise InputError(f"C must hold whole reference frames, got dtype {c.dtype}")
    c = c.astype(np.intp)
    if c.min() < 0 or c.max() > n_ref - 1:
        raise InputError(f"C must lie in 0..{n_ref - 1}, got {c.min()}..{c.max()}")
    if np.any(np.diff(c) <= 0):
        k = int(np.argmax(np.diff(c) <= 0))
        raise InputError(f"C must be strictly increasing: C({k}) = {c[k]}, "
                         f"C({k + 1}) = {c[k + 1]}")
    return c


def _frames(name, b, n):
    b = np.asarray(b)
    if b.ndim != 1 or b.size < 2 or not np.issubdtype(b.dtype, np.integer):
        raise InputError(f"{name} must be a 1-D integer array of >= 2 frames, got {b!r}")
    b = b.astype(np.intp)
    if b.min() < 0 or b.max() > n - 1:
        raise InputError(f"{name} must lie in 0..{n - 1}, got {b.min()}..{b.max()}")
    if np.any(np.diff(b) <= 0):
        k = int(np.argmax(np.diff(b) <= 0))
        raise InputError(f"{name} must be strictly increasing: {b[k]} then {b[k + 1]}")
    return b


def _pinned_reference(boundaries_ref, C):
    """Reference boundaries inside [C(0), C(-1)], with those two as the ends."""
    b = np.asarray(boundaries_ref, dtype=np.intp)
    inner = b[(b > C[0]) & (b < C[-1])]
    return np.concatenate([[C[0]], inner, [C[-1]]]).astype(np.intp)


def _mean_db(body, a, b):
    """d_B mean over parts of broadcast part rotations -> (...)."""
    return body.posture_error(a, b).mean(axis=-1)


# --------------------------------------------------------------- §7.1 boundaries

def _smooth_sequences(step, valid, centre, count):
    """Smoothest candidate paths through each candidate at `centre`.

    Parameters
    ----------
    step : (n-1, K, K) cost between candidate k at τ and k' at τ+1.
    valid : (n, K) bool.
    centre : int in [0, n-1].
    count : int.

    Returns
    -------
    (S, n) intp paths, S <= count, in order of total cost.
    """
    n, k = valid.shape
    big = np.where(valid, 0.0, np.inf)
    fwd = np.empty((n, k))
    fwd_back = np.zeros((n, k), dtype=np.intp)
    fwd[0] = big[0]
    for t in range(1, n):
        tot = fwd[t - 1][:, None] + step[t - 1]
        fwd_back[t] = np.argmin(tot, axis=0)
        fwd[t] = tot[fwd_back[t], np.arange(k)] + big[t]
    bwd = np.empty((n, k))
    bwd_next = np.zeros((n, k), dtype=np.intp)
    bwd[n - 1] = big[n - 1]
    for t in range(n - 2, -1, -1):
        tot = step[t] + bwd[t + 1][None, :]
        bwd_next[t] = np.argmin(tot, axis=1)
        bwd[t] = tot[np.arange(k), bwd_next[t]] + big[t]
    total = fwd[centre] + bwd[centre]
    order = [int(j) for j in np.argsort(total, kind="stable") if np.isfinite(total[j])]
    paths = []
    for j in order[:count]:
        p = np.empty(n, dtype=np.intp)
        p[centre] = j
        for t in range(centre, 0, -1):
            p[t - 1] = fwd_back[t, p[t]]
        for t in range(centre, n - 1):
            p[t + 1] = bwd_next[t, p[t]]
        paths.append(p)
    return np.array(paths, dtype=np.intp).reshape(len(paths), n)


def performer_boundaries(boundaries_ref, C, cand_rot, valid, cand_pos, ref_rot, *, body,
                         fps, params=None, frames=None):
    """Performer segment boundaries matching the reference ones (§7.1, eq. 12).

    For each inner reference boundary ``t_b``, in order:

    1. the initial estimate ``t'_0`` is the frame whose ``C`` is nearest
       ``t_b``; the window is ``[t'_0 - ω, t'_0 + ω]`` (``ω = omega * fps``
       frames), cut so that the
       boundaries stay strictly increasing and every segment can be matched
       (``n' <= n <= (w+1) n'`` frames);
    2. smooth candidate sequences through the window (minimum summed d_B
       between consecutive candidates): the best through each candidate at
       ``t'_0``, the ``params.sequences`` smoothest;
    3. in each sequence, the frames where the watched joint's track (from
       ``cand_pos``) turns by more than α' (:func:`.boundaries.turn_peaks`);
    4. eq. 12: of those, the one whose candidate is closest by d_B to the
       reference posture ``B_t_b``; with ``params.stage2_contender``, ``t'_0``
       instead when every turning frame is far less like ``B_t_b``.

    When no sequence turns inside the window, the frame of the window whose
    closest candidate is closest to ``B_t_b`` is taken, with a
    :class:`SportsRegWarning`.

    Parameters
    ----------
    boundaries_ref : (B,) array of int
        Reference boundaries (from :func:`.boundaries.reference_boundaries`).
    C : (T',) array of int
        Stage 2 correspondence, strictly increasing.
    cand_rot : (T', K, P, 3, 3) ndarray
        Part rotations of the candidates.
    valid : (T', K) array of bool
        Which candidates exist.
    cand_pos : (T', K, J, 3) ndarray
        Joint positions of the candidates (world, metres, the rigid
        transform included).
    ref_rot : (T, P, 3, 3) ndarray
        Part rotations of the reference.
    body : Body, keyword-only
        Gives d_B and the index of ``params.joint`` in ``cand_pos``.
    fps : float, keyword-only
        Video frame rate (the turn test is in seconds).
    params : RefineParams, keyword-only
    frames : (T',) array of int, optional, keyword-only
        The number each video frame is known by, for the warning.

    Returns
    -------
    boundaries_video : (B2,) ndarray of intp
        Strictly increasing, 0 first and T'-1 last.
    boundaries_ref : (B2,) ndarray of intp
        The reference boundaries they match: those inside ``[C(0), C(T'-1)]``
        with ``C(0)`` and ``C(T'-1)`` as the ends.
    """
    p = RefineParams() if params is None else params
    nv = np.shape(valid)[0] if np.ndim(valid) else 0
    number = np.arange(nv) if frames is None else np.asarray(frames)
    if number.shape != (nv,):
        raise InputError(f"frames must give one number per video frame ({nv}), got shape "
                         f"{number.shape}")
    cand_rot, valid = _candidates(cand_rot, valid, body.n_parts, number)
    ref_rot = _reference(ref_rot, body.n_parts)
    nv, k = valid.shape
    n_ref = ref_rot.shape[0]
    C = _correspondence(C, nv, n_ref)
    pos = np.asarray(cand_pos, dtype=float)
    if pos.ndim != 4 or pos.shape[:2] != (nv, k) or pos.shape[-1] != 3:
        raise InputError(f"cand_pos must be (T', K, J, 3) with (T', K) = ({nv}, {k}), "
                         f"got {pos.shape}")
    if pos.shape[2] != body.skeleton.n_joints:
        raise InputError(f"cand_pos has {pos.shape[2]} joints, the body's skeleton has "
                         f"{body.skeleton.n_joints}")
    if p.joint not in body.skeleton.names:
        raise InputError(f"boundary joint {p.joint!r} is not in the skeleton; set joint to "
                         "one of its joints")
    joint = body.skeleton.index(p.joint)
    fps = checks.number("fps", fps, above=0.0)
    rb = _pinned_reference(_frames("boundaries_ref", boundaries_ref, n_ref), C)
    w = window_size(nv, n_ref, k=p.window)
    h = _lag_frames(p.lag, fps) + int(math.ceil(3 * p.smooth * fps)) + 1
    omega = int(round(p.omega * fps))
    vb = [0]
    for b in range(1, len(rb) - 1):
        tb, prev_t, prev_v = int(rb[b]), int(rb[b - 1]), vb[-1]
        remaining = len(rb) - 1 - b          # segments after this boundary
        end_span = int(rb[-1]) - tb
        lo = max(prev_v + max(1, -(-(tb - prev_t) // (w + 1))),
                 nv - 1 - end_span)
        hi = min(prev_v + (tb - prev_t), nv - 1 - max(remaining, -(-end_span // (w + 1))))
        if lo > hi:
            raise SportsRegError(f"no performer frame can match reference boundary {tb}: "
                                 f"the clip's {nv} frames are too few for the reference's "
                                 f"{len(rb) - 1} segments (boundaries {list(map(int, rb))}): "
                                 "register a longer clip, or give fewer boundaries")
        t0 = int(np.argmin(np.abs(C - tb)))
        # the segment before is at least half as long as C makes it: a segment
        # played twice has the same turn at the start of each play
        before = max(1, (t0 - int(np.argmin(np.abs(C - prev_t)))) // 2)
        a, e = max(t0 - omega, lo, prev_v + before), min(t0 + omega, hi)
        if a > e:
            a = e = min(max(t0, lo), hi)
        centre = min(max(t0, a), e)
        xa, xe = max(0, a - h), min(nv - 1, e + h)
        seg_rot, seg_valid = cand_rot[xa:xe + 1], valid[xa:xe + 1]
        step = _mean_db(body, seg_rot[:-1, :, None], seg_rot[1:, None, :])
        step = np.where(seg_valid[:-1, :, None] & seg_valid[1:, None, :], step, np.inf)
        paths = _smooth_sequences(step, seg_valid, centre - xa, p.sequences)
        frames = np.arange(xa, xe + 1)
        track = pos[frames[None, :], paths, joint]             # (S, n, 3)
        angle, speed = direction_change(track, fps, smooth=p.smooth, lag=p.lag)
        turns = turn_peaks(angle, speed, alpha_deg=p.alpha_deg, min_speed=p.min_speed)
        turns &= (frames >= a) & (frames <= e)
        s_idx, f_idx = np.nonzero(turns)
        if s_idx.size:
            picked = cand_rot[frames[f_idx], paths[s_idx, f_idx]]
            d = _mean_db(body, ref_rot[tb], picked)
            found = int(frames[f_idx[np.argmin(d)]])         # eq. 12
            if p.stage2_contender and found != centre:
                # each frame by its candidate nearest the reference posture
                turned = np.unique(frames[f_idx])
                near = np.where(valid[turned], _mean_db(body, ref_rot[tb], cand_rot[turned]),
                                np.inf).min(axis=1)
                d0 = np.where(valid[centre], _mean_db(body, ref_rot[tb], cand_rot[centre]),
                              np.inf).min()
                if near.min() > p.contender_ratio * d0:
                    found = int(centre)
            vb.append(found)
        else:
            win = np.arange(a, e + 1)
            d = _mean_db(body, ref_rot[tb], cand_rot[win])
            d = np.where(valid[win], d, np.inf).min(axis=1)
            vb.append(int(win[np.argmin(d)]))
            warnings.warn(f"the performer's segment boundary for the reference's at frame "
                          f"{tb} was not found as a turn of the {p.joint} in video frames "
                          f"{int(number[a])}..{int(number[e])}; it is put at the frame whose "
                          "posture is most like the reference's there: check it on the "
                          "error plot", SportsRegWarning, stacklevel=2)
    vb.append(nv - 1)
    return np.array(vb, dtype=np.intp), rb


# ----------------------------------------------------------------- §7.2 the DP

def band_limits(C, boundaries_ref, boundaries_video, *, n_ref, band, w):
    """Reference frames each video frame may match in the refinement DP.

    Inside each segment ``[t'_b, t'_e] x [t_b, t_e]`` the band's centre is
    stage 2's ``C`` plus an offset that goes linearly from ``t_b - C(t'_b)``
    to ``t_e - C(t'_e)``, so it passes through the pinned end points; it is
    cut to the frames a strictly increasing path with steps ``<= w + 1``
    can reach from both ends. Where the band misses that range it shrinks
    to the reachable frame nearest its centre.

    Parameters
    ----------
    C : (T',) array of int
    boundaries_ref, boundaries_video : (B,) array of int
        Matching boundaries, first and last are the clip ends.
    n_ref : int, keyword-only
        T.
    band : int, keyword-only
        Half-width in reference frames.
    w : int, keyword-only

    Returns
    -------
    lo, hi : (T',) ndarray of intp
        Inclusive limits; ``lo == hi`` at boundary frames.
    """
    C = np.asarray(C, dtype=np.intp)
    nv = C.shape[0]
    rb = _frames("boundaries_ref", boundaries_ref, n_ref)
    vb = _frames("boundaries_video", boundaries_video, nv)
    if rb.shape != vb.shape:
        raise InputError(f"boundaries_ref ({rb.size}) and boundaries_video ({vb.size}) "
                         "must pair up")
    if vb[0] != 0 or vb[-1] != nv - 1:
        raise InputError(f"boundaries_video must start at 0 and end at {nv - 1}, "
                         f"got {vb[0]}..{vb[-1]}")
    lo = np.empty(nv, dtype=np.intp)
    hi = np.empty(nv, dtype=np.intp)
    for b in range(len(vb) - 1):
        vb0, vb1, rb0, rb1 = int(vb[b]), int(vb[b + 1]), int(rb[b]), int(rb[b + 1])
        nvs, nrs = vb1 - vb0, rb1 - rb0
        if not nvs <= nrs <= (w + 1) * nvs:
            raise SportsRegError(
                f"segment {b}: video frames {vb0}..{vb1} cannot match reference frames "
                f"{rb0}..{rb1} with a strictly increasing C of steps <= {w + 1}")
        t = np.arange(vb0, vb1 + 1)
        u = (t - vb0) / nvs
        centre = np.rint(C[t] + (1 - u) * (rb0 - C[vb0]) + u * (rb1 - C[vb1])).astype(np.intp)
        f_lo = np.maximum(rb0 + (t - vb0), rb1 - (w + 1) * (vb1 - t))
        f_hi = np.minimum(rb1 - (vb1 - t), rb0 + (w + 1) * (t - vb0))
        l = np.maximum(centre - band, f_lo)
        h = np.minimum(centre + band, f_hi)
        miss = l > h
        near = np.clip(centre, f_lo, f_hi)
        lo[t] = np.where(miss, near, l)
        hi[t] = np.where(miss, near, h)
    return lo, hi


def posture_costs(body, ref_rot, cand_rot, valid, lo, hi):
    """``d_c(t', t, l)`` on the band (eq. 13).

    Parameters
    ----------
    body : Body
    ref_rot : (T, P, 3, 3) ndarray
    cand_rot : (T', K, P, 3, 3) ndarray
    valid : (T', K) array of bool
    lo, hi : (T',) array of int
        Band limits (:func:`band_limits`).

    Returns
    -------
    (T', N, K) ndarray
        ``cost[t', r, l] = d_B(B_{lo[t'] + r}, B'_{t' l})``, mean over parts,
        degrees; ``inf`` beyond ``hi[t']`` and for invalid candidates.
        ``N = max(hi - lo) + 1``.
    """
    cand_rot, valid = _candidates(cand_rot, valid, body.n_parts)
    ref_rot = _reference(ref_rot, body.n_parts)
    lo, hi = np.asarray(lo, dtype=np.intp), np.asarray(hi, dtype=np.intp)
    nv, k = valid.shape
    width = hi - lo + 1
    out = np.full((nv, int(width.max()), k), np.inf)
    for t in range(nv):
        d = _mean_db(body, ref_rot[lo[t]:hi[t] + 1, None], cand_rot[t][None])
        out[t, :width[t]] = np.where(valid[t][None], d, np.inf)
    return out


def _envelope(dc, D, lam, a_min, a_max):
    """Lower envelope, per row, of the parabolas ``D_j + lam (a - dc_j)^2``.

    Less the common ``lam a^2`` they are lines ``c_j + m_j a``; a line is kept
    when it is the lowest somewhere in ``[a_min, a_max]`` (the query values).

    Parameters
    ----------
    dc, D : (R, K) ndarray
        Previous frame's d_c and accumulated cost (inf: no such state).
    lam, a_min, a_max : float

    Returns
    -------
    lines : (R, H) intp
        The envelope's lines of each row from left to right (H: the largest
        count; padded with lines that never win).
    start : (R, H)
        Where each starts (``-inf`` for the first, ``+inf`` for padding).
    """
    r, k = D.shape
    ok = np.isfinite(D)
    b = np.where(ok, dc, 0.0)
    m = -2.0 * lam * b
    c = np.where(ok, D + lam * b * b, np.inf)
    # a line that is nowhere lower than another one at both ends of the
    # domain is never lowest inside it: keep the Pareto front of the values
    # at (a_min, a_max) only (ties: the lowest index), then pair those up
    u, v = c + m * a_min, c + m * a_max
    order = np.lexsort((np.broadcast_to(np.arange(k), u.shape), v, u), axis=-1)
    vs = np.take_along_axis(v, order, axis=1)
    best_before = np.concatenate([np.full((r, 1), np.inf),
                                  np.minimum.accumulate(vs, axis=1)[:, :-1]], axis=1)
    front = vs < best_before
    f = max(int(front.sum(axis=1).max()), 1)
    pick = np.argsort(~front, axis=1, kind="stable")[:, :f]
    sel = np.take_along_axis(order, pick, axis=1)            # (R, f) line indices
    ok = np.take_along_axis(front, pick, axis=1)
    m = np.take_along_axis(m, sel, axis=1)
    c = np.where(ok, np.take_along_axis(c, sel, axis=1), np.inf)
    mi, mj = m[:, :, None], m[:, None, :]
    ci, cj = c[:, :, None], c[:, None, :]
    okj = ok[:, None, :]
    with np.errstate(divide="ignore", invalid="ignore"):
        x = (cj - ci) / (mi - mj)
    steeper = okj & (mj > mi)   # line i is below line j for a >= x
    flatter = okj & (mj < mi)   # line i is below line j for a <= x
    start = np.where(steeper, x, -np.inf).max(axis=-1)
    stop = np.where(flatter, x, np.inf).min(axis=-1)
    earlier = sel[:, None, :] < sel[:, :, None]
    twin = okj & (mj == mi) & ((cj < ci) | ((cj == ci) & earlier))   # same slope, lower
    on = (ok & ~twin.any(axis=-1) & (start < stop) & (start <= a_max) & (stop >= a_min))
    h = max(int(on.sum(axis=1).max()), 1)
    start = np.where(on, start, np.inf)
    hull = np.argsort(start, axis=1, kind="stable")[:, :h]
    return np.take_along_axis(sel, hull, axis=1), np.take_along_axis(start, hull, axis=1)


def refine_dp(cost, lo, *, w, lam, step_cost=None):
    """The DP of eqs. 13–17 over (t', t, l) on a band.

    ``D(0, t, l) = d_c(0, t, l)`` and::

        D(t', t, l) = d_c(t', t, l) + min_{i=0..w, k'} [D(t'-1, t-1-i, k')
                      + λ (d_c(t', t, l) - d_c(t'-1, t-1-i, k'))²]

    Pins are expressed by the band (one reference frame at a pinned t').

    Parameters
    ----------
    cost : (T', N, K) ndarray
        ``d_c`` on the band, ``cost[t', r, l]`` for reference frame
        ``lo[t'] + r``; ``inf`` where not allowed (:func:`posture_costs`).
    lo : (T',) array of int
        First reference frame of each row of the band.
    w : int, keyword-only
        ``C(t') - C(t'-1)`` is in ``[1, w + 1]``.
    lam : float, keyword-only
        λ.
    step_cost : (w + 2,) array of float, optional, keyword-only
        Added for each step ``C(t') - C(t'-1)`` = 0 .. w + 1 (entry 0
        unused): the slope prior of stage 2 (:func:`.temporal.step_costs`).

    Returns
    -------
    C : (T',) ndarray of intp
    selected : (T',) ndarray of intp
    total : float
        ``D`` at the end of the least cost path.

    Raises
    ------
    SportsRegError
        When no path fits the band.
    """
    cost = np.asarray(cost, dtype=float)
    if cost.ndim != 3:
        raise InputError(f"cost must be (T', N, K), got {cost.shape}")
    lo = np.asarray(lo, dtype=np.intp)
    nv, nb, k = cost.shape
    if lo.shape != (nv,):
        raise InputError(f"lo must be ({nv},), got {lo.shape}")
    if isinstance(w, bool) or int(w) != w or w < 0:
        raise InputError(f"w must be a whole number >= 0, got {w!r}")
    lam = checks.number("lam", lam, minimum=0.0)
    if np.any(np.isnan(cost)):
        raise InputError("cost has NaN (use inf for cells that are not allowed)")
    w = int(w)
    pay = np.zeros(w + 1)
    if step_cost is not None:
        step_cost = np.asarray(step_cost, dtype=float)
        if step_cost.shape != (w + 2,) or not np.all(np.isfinite(step_cost)):
            raise InputError(f"step_cost must be {w + 2} finite numbers (steps 0 .. w + 1), "
                             f"got shape {step_cost.shape}")
        pay = step_cost[1:]                                    # steps 1 .. w + 1
    back_row = np.zeros((nv, nb, k), dtype=np.int32)
    back_cand = np.zeros((nv, nb, k), dtype=np.int32)
    finite = np.isfinite(cost)
    safe = np.where(finite, cost, 0.0)
    D = cost[0].copy()
    steps = np.arange(w + 1)
    r_idx = np.arange(nb)
    for t in range(1, nv):
        fin = finite[t]
        qa = safe[t]                                           # (nb, K) queries a
        a_min, a_max = (float(qa[fin].min()), float(qa[fin].max())) if fin.any() else (0., 0.)
        lines, start = _envelope(safe[t - 1], D, lam, a_min, a_max)
        # previous row of each (row, step i); rows off the band point at an
        # extra row nb whose cost is inf
        rows = (lo[t] - 1 - lo[t - 1] + r_idx)[:, None, None] - steps[None, None, :]
        rows = np.where((rows >= 0) & (rows < nb), rows, nb)   # (nb, 1, w+1)
        # which envelope line of each previous row is lowest at each query:
        # one sorted search over every row's breakpoints, rows kept apart by
        # an offset of `span` each
        span = a_max - a_min + 4.0
        keys = (np.clip(start, a_min - 1.0, a_max + 1.0) - a_min + 1.0
                + span * r_idx[:, None]).ravel()
        keys = np.append(keys, span * (nb + 1))
        query = (qa[:, :, None] - a_min + 1.0) + span * rows   # (nb, K, w+1)
        pos = np.searchsorted(keys, query, side="right") - 1
        line = np.append(lines.ravel(), 0)[pos]
        flat = np.minimum(rows, nb) * k + line
        d_prev = np.append(D.ravel(), np.full(k, np.inf))[flat]
        b_prev = np.append(safe[t - 1].ravel(), np.zeros(k))[flat]
        diff = qa[:, :, None] - b_prev
        val = d_prev + lam * diff * diff + pay                 # eq. 17, as written
        best = np.argmin(val, axis=2)[:, :, None]              # (nb, K, 1)
        back_row[t] = np.take_along_axis(np.broadcast_to(rows, val.shape), best, 2)[:, :, 0]
        back_cand[t] = np.take_along_axis(line, best, 2)[:, :, 0]
        D = np.where(fin, qa + np.take_along_axis(val, best, 2)[:, :, 0], np.inf)
    if not np.any(np.isfinite(D)):
        raise SportsRegError("no strictly increasing C with steps <= w + 1 fits the band; "
                             "widen the band or the window")
    r, l = np.unravel_index(int(np.argmin(D)), D.shape)
    total = float(D[r, l])
    C = np.empty(nv, dtype=np.intp)
    sel = np.empty(nv, dtype=np.intp)
    for t in range(nv - 1, -1, -1):
        C[t], sel[t] = lo[t] + r, l
        if t:
            r, l = int(back_row[t, r, l]), int(back_cand[t, r, l])
    return C, sel, total


def refine_segments(ref_rot, cand_rot, valid, C, boundaries_ref, boundaries_video, *, body,
                    params=None):
    """Candidate selection and refined C within matched segments (§7.2).

    Parameters
    ----------
    ref_rot : (T, P, 3, 3) ndarray
        Reference part rotations (``body.part_frames`` of the reference).
    cand_rot : (T', K, P, 3, 3) ndarray
    valid : (T', K) array of bool
    C : (T',) array of int
        Stage 2 correspondence (the band's centre).
    boundaries_ref, boundaries_video : (B,) array of int
        Matching boundaries (:func:`performer_boundaries`), pinned in the DP.
    body : Body, keyword-only
    params : RefineParams, keyword-only

    Returns
    -------
    Refinement
    """
    p = RefineParams() if params is None else params
    cand_rot, valid = _candidates(cand_rot, valid, body.n_parts)
    ref_rot = _reference(ref_rot, body.n_parts)
    nv, n_ref = valid.shape[0], ref_rot.shape[0]
    C = _correspondence(C, nv, n_ref)
    w = window_size(nv, n_ref, k=p.window)
    rb = _frames("boundaries_ref", boundaries_ref, n_ref)
    vb = _frames("boundaries_video", boundaries_video, nv)
    lo, hi = band_limits(C, rb, vb, n_ref=n_ref, band=p.band, w=w)
    cost = posture_costs(body, ref_rot, cand_rot, valid, lo, hi)
    step_cost = None
    if p.slope_weight > 0:
        step_cost = relative_step_costs(w, (n_ref - 1) / (nv - 1), p.slope_weight,
                                        np.min(cost.reshape(nv, -1), axis=1))
    Cr, sel, total = refine_dp(cost, lo, w=w, lam=p.lam, step_cost=step_cost)
    parts = body.posture_error(ref_rot[Cr], cand_rot[np.arange(nv), sel])
    arrays = [Cr, sel, parts.mean(axis=-1), parts, rb.copy(), vb.copy()]
    for a in arrays:
        a.flags.writeable = False
    return Refinement(*arrays, total)


def refine(reference, C, cand_rot, cand_pos, valid, *, body, fps, params=None,
           boundaries=None, frames=None):
    """Stage 4 whole: boundaries, performer boundaries, selection, refined C.

    Parameters
    ----------
    reference : Motion
        The (retargeted) reference motion; ``body`` is over its skeleton.
    C : (T',) array of int
        Stage 2 correspondence.
    cand_rot : (T', K, P, 3, 3) ndarray
    cand_pos : (T', K, J, 3) ndarray
    valid : (T', K) array of bool
    body : Body, keyword-only
    fps : float, keyword-only
        Video frame rate.
    params : RefineParams, keyword-only
    boundaries : sequence of int, optional, keyword-only
        The user's reference boundaries instead of detected ones.
    frames : (T',) array of int, optional, keyword-only
        The number each video frame is known by (its frame in the clip), for
        the messages.

    Returns
    -------
    Refinement
    """
    p = RefineParams() if params is None else params
    if reference.skeleton.names != body.skeleton.names:
        raise InputError("body must be built on the reference's skeleton "
                         "(Body.from_skeleton(reference.skeleton))",
                         source=reference.source or None)
    g, x = reference.forward_kinematics()
    ref_rot, _ = body.part_frames(g, x)
    rb = reference_boundaries(reference, params=p.boundary_params(), boundaries=boundaries)
    vb, rb = performer_boundaries(rb, C, cand_rot, valid, cand_pos, ref_rot, body=body,
                                  fps=fps, params=p, frames=frames)
    return refine_segments(ref_rot, cand_rot, valid, C, rb, vb, body=body, params=p)


def smooth_deviations(part_rotations, reference_rotations, sigma, *, runs=None):
    """Each part's deviation from the reference, smoothed over time -> (T', P, 3, 3).

    part_rotations, reference_rotations : (T', P, 3, 3) world rotations of the
    selected posture and of the reference at C; sigma : s.d. in video frames
    (0: unchanged); runs : optional (T',) labels, each contiguous run of equal
    labels smoothed on its own (frames inside the reference apart from those
    before or after it).

    The deviation D = R R_ref^T is smoothed, not R itself: a golf downswing
    turns the arms by tens of degrees a frame, which smoothing the postures
    would blur, while how far the performer is from the expert changes slowly.
    """
    part_rotations = np.asarray(part_rotations, dtype=float)
    reference_rotations = np.asarray(reference_rotations, dtype=float)
    if part_rotations.shape != reference_rotations.shape or part_rotations.shape[-2:] != (3, 3):
        raise InputError(f"part and reference rotations must both be (T', P, 3, 3), got "
                         f"{part_rotations.shape} and {reference_rotations.shape}")
    checks.number("sigma", sigma, minimum=0.0)
    n = len(part_rotations)
    labels = np.zeros(n) if runs is None else np.asarray(runs)
    if labels.shape != (n,):
        raise InputError(f"runs must give one label per frame ({n}), got shape {labels.shape}")
    if sigma == 0:
        return part_rotations.copy()
    deviation = part_rotations @ np.swapaxes(reference_rotations, -1, -2)
    cuts = np.flatnonzero(labels[1:] != labels[:-1]) + 1
    out = np.empty_like(part_rotations)
    for a, b in zip(np.r_[0, cuts], np.r_[cuts, n]):
        out[a:b] = smooth_rotations(deviation[a:b], sigma) @ reference_rotations[a:b]
    return out
