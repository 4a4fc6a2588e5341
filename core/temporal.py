"""Stage 2 (§5): approximate temporal correspondence C by banded one-to-one DP.

The DP of eq. 6 is cut into pieces that are each usable alone, like tslearn's
DTW: a band mask (:func:`band_mask`), an accumulated cost with back-pointers
(:func:`accumulate`), and a backtracked path (:func:`backtrack`).
:func:`correspondence` runs them in order, evaluates the costs ``d(t', t)``
only on the band cells through a caller's vectorised cost function, and
keeps only the band (one run of reference frames per video frame), so time
and memory grow with T' x band, not T' x T. :func:`correspondence_rigid`
adds the rigid transform T_t' of §5: it alternates that DP with batched
sampling (:func:`sample_rigid`) of T_t' at the matched pairs.

Frame numbering is zero-based: video frames ``t' = 0 .. T'-1`` and reference
frames ``t = 0 .. T-1``, so the paper's ``L' = T' - 1`` and ``L = T - 1``.

Eq. 6 with window ``w``::

    D(t', t) = d(t', t) + min_{i=0..w} D(t'-1, t-1-i)

so ``C`` is strictly increasing with ``C(t'+1) - C(t')`` in ``[1, w+1]``. With
``allow_stay`` the step ``i = -1`` is also allowed (``C`` may stay on a
reference frame), which is needed when the video has more frames than the
reference. Ties are broken towards the smallest step (largest predecessor).

:func:`dtw` and :func:`feature_cost` are the naive baseline for the bench:
plain DTW on a full cost matrix of feature distances.
"""

import math
import warnings
from dataclasses import dataclass

import numpy as np
from scipy.spatial.distance import cdist

from .checks import number, whole_number
from .errors import InputError, SportsRegError, SportsRegWarning

__all__ = [
    "Correspondence",
    "window_size",
    "overhang_frames",
    "band_mask",
    "accumulate",
    "backtrack",
    "correspondence",
    "correspondence_rigid",
    "sample_rigid",
    "step_costs",
    "relative_step_costs",
    "dtw",
    "feature_cost",
]


# --------------------------------------------------------------------------
# input checks

_count = whole_number
_number = number


def _cost_matrix(cost, name="cost"):
    """(T', T) float array; +inf allowed (forbidden cell), NaN and -inf not."""
    c = np.asarray(cost, dtype=float)
    if c.ndim != 2 or min(c.shape) < 1:
        raise InputError(f"{name} must be a non-empty 2-D (T', T) array, got shape {c.shape}")
    bad = np.isnan(c) | (c == -np.inf)
    if bad.any():
        tv, tr = np.argwhere(bad)[0]
        raise InputError(f"{name} has NaN or -inf at video frame {tv}, reference frame {tr}")
    return c


# --------------------------------------------------------------------------
# the pieces of eq. 6

def overhang_frames(n_video, overhang):
    """Video frames an overhang (a fraction of the clip) may leave before the
    reference's start, and as many after its end (int)."""
    return int(math.floor(overhang * (n_video - 1) + 1e-9))


def window_size(n_video, n_ref, *, k=10):
    """The temporal window ``w = ceil(k L / L')`` of §5.

    Parameters
    ----------
    n_video, n_ref : int
        Frame counts T' = L' + 1 and T = L + 1, both >= 2.
    k : float, >= 1
        Window factor (paper: k = 10).

    Returns
    -------
    int
        w >= 1: a path step ``C(t'+1) - C(t')`` is at most ``w + 1``; at most L.
    """
    n_video = _count("n_video", n_video, 2)
    n_ref = _count("n_ref", n_ref, 2)
    k = _number("k", k, minimum=1.0)
    ratio = k * (n_ref - 1) / (n_video - 1)
    # a step past the whole reference cannot be taken: a larger k changes nothing (and
    # once asked for hundreds of GB)
    if ratio >= n_ref - 1:
        return max(1, n_ref - 1)
    return max(1, math.ceil(ratio - 1e-9))


def _band_span(n_video, n_ref, beta, start_max, end_min, lead=0, trail=0):
    """(T', 2) first and last reference frame of the band in each row (checked input).

    lead, trail: video frames that may come before the reference's first
    frame / after its last (overhang); the extreme lines then start at
    video frame ``lead`` and end at ``T' - 1 - trail``.
    """
    big_l, small_l = n_ref - 1, n_video - 1
    half = beta * big_l
    u = np.arange(n_video) / small_l
    u0, u1 = lead / small_l, 1.0 - trail / small_l
    lower = np.clip((u - u0) / max(1.0 - u0, 1e-12), 0.0, 1.0) * end_min - half
    upper = start_max + (big_l - start_max) * np.minimum(u / max(u1, 1e-12), 1.0) + half
    eps = 1e-9 * big_l
    first = np.maximum(0, np.ceil(lower - eps)).astype(np.intp)
    last = np.minimum(big_l, np.floor(upper + eps)).astype(np.intp)
    empty = first > last
    first[empty], last[empty] = 0, -1
    return np.stack([first, last], axis=1)


def _check_band_args(n_video, n_ref, beta, start_max, end_min):
    n_video = _count("n_video", n_video, 2)
    n_ref = _count("n_ref", n_ref, 2)
    beta = _number("beta", beta, above=0.0)
    big_l = n_ref - 1
    start_max = _count("start_max", start_max, 0)
    end_min = big_l if end_min is None else _count("end_min", end_min, 0)
    if start_max > big_l:
        raise InputError(f"start_max must be <= {big_l} (the last reference frame), got {start_max}")
    if end_min > big_l:
        raise InputError(f"end_min must be <= {big_l} (the last reference frame), got {end_min}")
    return n_video, n_ref, beta, start_max, end_min


def band_mask(n_video, n_ref, *, beta=0.2, start_max=0, end_min=None):
    """Cells of the correspondence matrix within the band (§5, Fig. 2).

    The band holds every cell within ``beta * L`` reference frames
    (horizontally, as in Fig. 2) of the straight diagonal from ``(0, 0)`` to
    ``(T'-1, T-1)``. With open ends it holds every cell within that distance
    of some straight line from an allowed start ``(0, s)``, ``s <= start_max``,
    to an allowed end ``(T'-1, e)``, ``e >= end_min`` (the region between the
    two extreme lines, widened by ``beta * L``). Each row of the band is one
    run of reference frames.

    Parameters
    ----------
    n_video, n_ref : int
        T' and T, both >= 2.
    beta : float, > 0
        Half-width of the band as a fraction of ``L = T - 1`` (the paper's
        normalised bandwidth β/L; default 20 %). ``beta >= 1`` gives the
        full matrix.
    start_max : int
        Latest reference frame the clip may start at (0: closed begin).
    end_min : int, optional
        Earliest reference frame the clip may end at (default ``T - 1``:
        closed end).

    Returns
    -------
    (T', T) ndarray of bool
    """
    args = _check_band_args(n_video, n_ref, beta, start_max, end_min)
    return _span_mask(_band_span(*args), args[1])


def _span_mask(span, n_ref):
    """(T', 2) row runs -> (T', T) bool."""
    t = np.arange(n_ref)
    return (t >= span[:, :1]) & (t <= span[:, 1:])


def _span_offsets(span):
    """(T'+1,) start of each row's cells in the row-major flat storage."""
    off = np.zeros(span.shape[0] + 1, dtype=np.intp)
    np.cumsum(np.maximum(span[:, 1] - span[:, 0] + 1, 0), out=off[1:])
    return off


def _span_cells(span):
    """Row-major (video, reference) frame of every cell of the runs, (N,) intp each."""
    off = _span_offsets(span)
    widths = np.diff(off)
    rows = np.repeat(np.arange(span.shape[0]), widths)
    cols = np.arange(off[-1]) - np.repeat(off[:-1] - span[:, 0], widths)
    return rows, cols


def _sliding_min(x, width):
    """Trailing-window minimum and its argmin (van Herk / Gil-Werman).

    ``vals[e] = min(x[max(0, e - width + 1) : e + 1])`` and ``idx[e]`` is the
    latest position attaining it, in O(len(x) + width) whatever the width.
    """
    n = x.size
    pad = width - 1
    blocks = -(-(n + pad) // width)
    y = np.full(blocks * width, np.inf)
    y[pad:pad + n] = x
    yb = y.reshape(blocks, width)
    pos = np.arange(width)
    base = (np.arange(blocks) * width)[:, None]
    # prefix minimum within each block; latest argmin among ties
    g = np.minimum.accumulate(yb, axis=1)
    gi = np.maximum.accumulate(np.where(yb == g, pos, -1), axis=1) + base
    # suffix minimum within each block; latest argmin = first strict minimum
    # seen when walking the block backwards
    z = yb[:, ::-1]
    hz = np.minimum.accumulate(z, axis=1)
    new = np.ones(z.shape, dtype=bool)
    new[:, 1:] = z[:, 1:] < hz[:, :-1]
    hzi = np.maximum.accumulate(np.where(new, pos, -1), axis=1)
    h = hz[:, ::-1]
    hi = (width - 1 - hzi)[:, ::-1] + base
    g, gi, h, hi = g.ravel(), gi.ravel(), h.ravel(), hi.ravel()
    # the window of output e is y[e : e + width]: suffix of one block + prefix of the next
    a = np.arange(n)
    b = a + pad
    take_prefix = g[b] <= h[a]          # prefix side holds the later positions
    vals = np.where(take_prefix, g[b], h[a])
    idx = np.where(take_prefix, gi[b], hi[a]) - pad
    return vals, idx


def _window_min_with_steps(x, step_cost, stay):
    """The trailing-window minimum of :func:`_sliding_min` with a cost per step.

    Output ``e`` looks at ``x[e - w - 1 + stay .. e]`` where position
    ``e - j`` is the predecessor of a step ``j + 1 - stay``; each candidate
    pays ``step_cost[step]``. Ties go to the latest position (smallest step),
    as in :func:`_sliding_min`. O(len(x) w): one vectorised pass per step.
    """
    n = x.size
    steps = np.arange(1 - stay, step_cost.size)
    vals = np.full(n, np.inf)
    idx = np.zeros(n, dtype=np.intp)
    a = np.arange(n)
    for j, step in enumerate(steps[:n]):  # j = e - predecessor position
        cand = np.full(n, np.inf)
        cand[j:] = x[:n - j] + step_cost[step]
        better = cand < vals
        vals[better] = cand[better]
        idx[better] = a[better] - j
    return vals, idx


def step_costs(w, slope, weight):
    """(w + 2,) slope prior on the steps 0 .. w + 1 of C: ``weight * log²(step / slope)``.

    Where the silhouettes cannot tell reference frames apart (a golfer at
    address, the top of the backswing) eq. 6 alone is indifferent between a
    run of single steps and a jump, and takes whichever the noise prefers;
    the prior makes it keep to the clip's mean rate ``slope = L / L'`` unless
    the silhouettes say otherwise. Step 0 (``allow_stay``) pays as a step of
    one half.
    """
    steps = np.maximum(np.arange(w + 2, dtype=float), 0.5)
    return weight * np.log(steps / slope) ** 2


def relative_step_costs(w, slope, weight, row_min):
    """:func:`step_costs` with `weight` relative to the typical cost of a matched
    pair: the median of the finite (T',) least costs of the rows, so that the
    prior means the same whatever the cost's units. -> (w + 2,)"""
    row_min = np.asarray(row_min, dtype=float)
    row_min = row_min[np.isfinite(row_min)]
    typical = float(np.median(row_min)) if row_min.size else 0.0
    return step_costs(w, max(slope, 0.5), weight * max(typical, 1e-12))


def _accumulate(span, values, w, start_max, allow_stay, step_cost=None, lead=0, trail=0):
    """Eq. 6 on banded storage.

    ``span`` (T', 2) is each row's run of reference frames and ``values``
    the cell costs row-major (+inf allowed). ``step_cost`` (w + 2,), when
    given, is added for each step 0 .. w + 1 (its entry 0 is unused without
    ``allow_stay``). ``lead`` / ``trail``: the first ``lead`` video frames
    may stay on reference frame 0 and the last ``trail`` on the last one
    (overhang; such stays pay no step cost), the band's last column being
    that frame. Returns D and back in the same
    flat storage; back holds the predecessor's reference frame (-1: none).
    """
    n_video = span.shape[0]
    off = _span_offsets(span)
    stay = 1 if allow_stay else 0
    width = w + 1 + stay
    big_d = np.full(values.size, np.inf)
    back = np.full(values.size, -1, dtype=np.intp)
    lo, hi = span[0]
    n0 = min(hi, start_max) - lo + 1
    if n0 > 0:
        big_d[off[0]:off[0] + n0] = values[off[0]:off[0] + n0]
    ok = np.isfinite(big_d[off[0]:off[1]])
    if not ok.any():
        return big_d, back
    p_lo, p_hi = lo + int(ok.argmax()), lo + ok.size - 1 - int(ok[::-1].argmax())
    last_col = int(span[:, 1].max())
    for r in range(1, n_video):
        lo, hi = span[r]
        prev = off[r - 1] - span[r - 1, 0]
        here = off[r] - lo
        # overhang: stay on the first / last reference frame
        stays = []
        if r <= lead and p_lo == 0 and lo == 0:
            stays.append(0)
        if r >= n_video - trail and p_hi == last_col and lo <= last_col <= hi:
            stays.append(last_col)
        # columns with a cell and a reachable predecessor
        c_lo = max(int(lo), p_lo + 1 - stay)
        c_hi = min(int(hi), p_hi + 1 + w)
        if stays:
            c_lo, c_hi = min(c_lo, stays[0]), max(c_hi, stays[-1])
        elif c_lo > c_hi:
            break
        # the previous row over the predecessors of c_lo .. c_hi (overlaps [p_lo, p_hi])
        s_lo = max(0, c_lo - 1 - w)
        s_hi = c_hi - 1 + stay
        seg = np.full(max(s_hi - s_lo + 1, 0), np.inf)
        a, b = max(s_lo, p_lo), min(s_hi, p_hi)
        seg[a - s_lo:b - s_lo + 1] = big_d[prev + a:prev + b + 1]
        if step_cost is None:
            vals, idx = _sliding_min(seg, width)
        else:
            vals, idx = _window_min_with_steps(seg, step_cost, stay)
        p = np.arange(c_lo, c_hi + 1) - 1 + stay - s_lo
        # a stay column may have no ordinary predecessor: point it past the end
        p = np.where((p >= 0) & (p < vals.size), p, vals.size)
        d_row = values[here + c_lo:here + c_hi + 1] + np.append(vals, np.inf)[p]
        b_row = np.append(idx + s_lo, -1)[p]
        for col in stays:            # a stay wins ties (the smallest step)
            stay_d = values[here + col] + big_d[prev + col]
            if stay_d <= d_row[col - c_lo]:
                d_row[col - c_lo], b_row[col - c_lo] = stay_d, col
        ok = np.isfinite(d_row)
        if not ok.any():
            break
        big_d[here + c_lo:here + c_hi + 1] = d_row
        back[here + c_lo:here + c_hi + 1] = np.where(ok, b_row, -1)
        p_lo = c_lo + int(ok.argmax())
        p_hi = c_hi - int(ok[::-1].argmax())
    return big_d, back


def _backtrack(span, big_d, back, end_min):
    """Best end in [end_min, T-1] and the path to it, on banded storage."""
    off = _span_offsets(span)
    lo, hi = span[-1]
    first = max(int(lo), end_min)
    last = big_d[off[-2] + first - lo:off[-1]]
    if last.size == 0 or not np.isfinite(last.min()):
        raise SportsRegError(f"no path of finite cost ends at reference frame {end_min} or later")
    path = np.empty(span.shape[0], dtype=np.intp)
    path[-1] = first + int(np.argmin(last))
    for r in range(span.shape[0] - 1, 0, -1):
        path[r - 1] = back[off[r] + path[r] - span[r, 0]]
    return path


def accumulate(cost, *, w, band=None, start_max=0, allow_stay=False, step_cost=None):
    """Accumulated cost and back-pointers of eq. 6.

    ``D(0, t) = d(0, t)`` for the allowed starts ``t <= start_max`` (only
    ``t = 0`` by default) and ``D(t', t) = d(t', t) + min D(t'-1, j)`` over
    predecessors ``j = t-1-w .. t-1`` (``.. t`` with ``allow_stay``). The
    work is a loop over t' only; each row is one sliding-window minimum over
    the columns the band and the previous row leave open, so the Python
    work is O(T' (band width + w)), independent of w beyond that. (This
    dense front end also copies the (T', T) arrays once at C speed;
    :func:`correspondence` keeps only the band.)

    Parameters
    ----------
    cost : (T', T) array_like of float
        ``d(t', t)``; +inf marks a forbidden cell (outside the band).
    w : int, >= 0
        Window: a step ``C(t'+1) - C(t')`` is at most ``w + 1``.
    band : (T', T) array_like of bool, optional
        Cells allowed; the others are treated as +inf.
    start_max : int
        Latest reference frame the path may start at.
    allow_stay : bool
        Also allow the step 0 (``i = -1``): C non-decreasing instead of
        strictly increasing.
    step_cost : (w + 2,) array_like of float, optional
        Added to ``D`` for each step 0 .. w + 1 of C (a slope prior, see
        :func:`step_costs`); then each row costs O(columns x w).

    Returns
    -------
    D : (T', T) ndarray of float
        Least cost from an allowed start up to each cell (+inf: unreachable).
    back : (T', T) ndarray of intp
        Reference frame of the predecessor in row ``t' - 1`` (-1: none).
    """
    c = _cost_matrix(cost)
    w = _count("w", w, 0)
    start_max = _count("start_max", start_max, 0)
    if start_max >= c.shape[1]:
        raise InputError(f"start_max must be < {c.shape[1]} (the reference frames), got {start_max}")
    if band is not None:
        m = np.asarray(band)
        if m.shape != c.shape or m.dtype != bool:
            raise InputError(f"band must be a bool array of shape {c.shape}, got {m.dtype} {m.shape}")
        c = np.where(m, c, np.inf)
    finite = np.isfinite(c)
    has = finite.any(axis=1)
    # each row's run from its first to its last finite cell (holes stay +inf)
    span = np.stack([np.where(has, finite.argmax(axis=1), 0),
                     np.where(has, c.shape[1] - 1 - finite[:, ::-1].argmax(axis=1), -1)],
                    axis=1).astype(np.intp)
    if step_cost is not None:
        step_cost = np.asarray(step_cost, dtype=float)
        if step_cost.shape != (w + 2,) or not np.all(np.isfinite(step_cost)):
            raise InputError(f"step_cost must be {w + 2} finite numbers (steps 0 .. w + 1), "
                             f"got shape {step_cost.shape}")
    rows, cols = _span_cells(span)
    flat_d, flat_back = _accumulate(span, c[rows, cols], w, start_max, bool(allow_stay),
                                    step_cost)
    big_d = np.full(c.shape, np.inf)
    back = np.full(c.shape, -1, dtype=np.intp)
    big_d[rows, cols] = flat_d
    back[rows, cols] = flat_back
    return big_d, back


def backtrack(D, back, *, end_min=None):
    """The least-cost path C from the accumulated cost of :func:`accumulate`.

    Parameters
    ----------
    D : (T', T) array_like of float
    back : (T', T) array_like of intp
    end_min : int, optional
        Earliest reference frame the path may end at; the best end in
        ``[end_min, T-1]`` is taken, the earliest among ties (default
        ``T - 1``: closed end, as in the paper's ``C(L') = L``).

    Returns
    -------
    (T',) ndarray of intp
        ``C(t')`` for every video frame.

    Raises
    ------
    SportsRegError
        If no allowed end is reachable at finite cost.
    """
    big_d = np.asarray(D, dtype=float)
    back = np.asarray(back)
    if big_d.ndim != 2 or back.shape != big_d.shape:
        raise InputError(f"D and back must be 2-D arrays of one shape, got {big_d.shape} and {back.shape}")
    n_video, n_ref = big_d.shape
    end_min = n_ref - 1 if end_min is None else _count("end_min", end_min, 0)
    if end_min >= n_ref:
        raise InputError(f"end_min must be < {n_ref} (the reference frames), got {end_min}")
    last = big_d[-1, end_min:]
    end = end_min + int(np.argmin(last))
    if not np.isfinite(big_d[-1, end]):
        raise SportsRegError(
            f"no path of finite cost ends at reference frames {end_min}..{n_ref - 1}")
    path = np.empty(n_video, dtype=np.intp)
    path[-1] = end
    for r in range(n_video - 1, 0, -1):
        j = back[r, path[r]]
        if j < 0:
            raise InputError(f"back has no predecessor at video frame {r}, reference frame {path[r]}")
        path[r - 1] = j
    return path


# --------------------------------------------------------------------------
# the whole stage

def _readonly(a, dtype):
    a = np.array(a, dtype=dtype)
    a.setflags(write=False)
    return a


@dataclass(frozen=True, eq=False)
class Correspondence:
    """Result of :func:`correspondence`.

    The searched band is kept as one run of reference frames per video
    frame (``band_span``) with the costs of its cells (``band_cost``), so
    memory grows with the band, not with T' x T; :attr:`band` and
    :attr:`cost` expand it to dense matrices for plotting (Fig. 6).

    Attributes
    ----------
    C : (T',) ndarray of intp
        Reference frame matched to each video frame.
    frame_cost : (T',) ndarray of float
        ``d(t', C(t'))``.
    total_cost : float
        Sum of ``frame_cost``.
    mean_cost : float
        ``E_C`` of eq. 5 (``total_cost / T'``).
    start, end : int
        Where the clip starts and ends in the reference (``C[0]``, ``C[-1]``).
    window : int
        The window w used.
    allow_stay : bool
        Whether step 0 was allowed (C non-decreasing rather than increasing).
    n_ref : int
        T.
    band_span : (T', 2) ndarray of intp
        First and last reference frame of the band in each row.
    band_cost : (N,) ndarray of float
        ``d(t', t)`` of the band cells, row by row (+inf: forbidden cell).
    rigid : (T', 4) ndarray of float, optional
        T_t' as (dx, dy, log-scale, yaw) at ``(t', C(t'))``, when found by
        :func:`correspondence_rigid`.
    overhang : (int, int)
        How many first / last video frames were allowed to stay on the
        reference's first / last frame (see :attr:`inside`).
    """

    C: np.ndarray
    frame_cost: np.ndarray
    total_cost: float
    mean_cost: float
    start: int
    end: int
    window: int
    allow_stay: bool
    n_ref: int
    band_span: np.ndarray
    band_cost: np.ndarray
    rigid: np.ndarray = None
    overhang: tuple = (0, 0)

    def __post_init__(self):
        c = _readonly(self.C, np.intp)
        span = _readonly(self.band_span, np.intp)
        cost = _readonly(self.band_cost, float)
        fc = _readonly(self.frame_cost, float)
        n_ref = int(self.n_ref)
        if c.ndim != 1 or c.size < 2:
            raise ValueError(f"C must be (T',) with T' >= 2, got shape {c.shape}")
        if span.shape != (c.size, 2) or span.min() < -1 or span.max() >= n_ref:
            raise ValueError(f"band_span must be ({c.size}, 2) within [0, {n_ref - 1}]")
        if cost.shape != (_span_offsets(span)[-1],):
            raise ValueError("band_cost must hold one cost per band cell")
        if fc.shape != c.shape or not np.all(np.isfinite(fc)):
            raise ValueError("frame_cost must be finite and shaped like C")
        if np.any(c < span[:, 0]) or np.any(c > span[:, 1]):
            raise ValueError("C must lie in the band")
        steps = np.diff(c)
        lead, trail = (int(v) for v in self.overhang)
        at_end = np.zeros(steps.size, dtype=bool)
        at_end[:lead] = c[1:lead + 1] == 0
        at_end[steps.size - trail:] |= c[c.size - trail:] == n_ref - 1
        lowest = 0 if self.allow_stay else 1
        if np.any(steps[~at_end] < lowest) or steps.min() < 0 or steps.max() > self.window + 1:
            raise ValueError("C breaks the temporal order or the window")
        object.__setattr__(self, "overhang", (lead, trail))
        if self.start != c[0] or self.end != c[-1]:
            raise ValueError("start and end must be C[0] and C[-1]")
        if self.rigid is not None:
            rigid = _readonly(self.rigid, float)
            if rigid.shape != (c.size, 4) or not np.all(np.isfinite(rigid)):
                raise ValueError(f"rigid must be finite ({c.size}, 4), got shape {rigid.shape}")
            object.__setattr__(self, "rigid", rigid)
        for name, v in (("C", c), ("band_span", span), ("band_cost", cost), ("frame_cost", fc)):
            object.__setattr__(self, name, v)
        for name in ("total_cost", "mean_cost"):
            object.__setattr__(self, name, float(getattr(self, name)))
        for name in ("start", "end", "window", "n_ref"):
            object.__setattr__(self, name, int(getattr(self, name)))
        object.__setattr__(self, "allow_stay", bool(self.allow_stay))

    @property
    def n_video(self):
        """T'."""
        return self.C.size

    @property
    def inside(self):
        """(T',) bool: video frames matched inside the reference, not stayed
        on its first or last frame before or after it (overhang)."""
        c = self.C
        out = np.ones(c.size, dtype=bool)
        lead, trail = self.overhang
        if lead:
            k = int(np.argmax(c != 0)) if np.any(c != 0) else c.size
            out[:max(0, min(k, lead + 1) - 1)] = False
        if trail:
            last = self.n_ref - 1
            k = int(np.argmax(c[::-1] != last)) if np.any(c != last) else c.size
            out[c.size - max(0, min(k, trail + 1) - 1):] = False
        return out

    @property
    def rate(self):
        """Mean step of C over the frames inside the reference (reference frames per video
        frame), or None when fewer than two frames are inside or C does not move there."""
        tv = np.flatnonzero(self.inside)
        if tv.size < 2:
            return None
        return float(self.C[tv[-1]] - self.C[tv[0]]) / float(tv[-1] - tv[0]) or None

    @property
    def band(self):
        """(T', T) ndarray of bool: the searched cells (built on each access)."""
        return _span_mask(self.band_span, self.n_ref)

    @property
    def cost(self):
        """(T', T) ndarray of float: ``d(t', t)``, +inf off the band (built on each access)."""
        full = np.full((self.n_video, self.n_ref), np.inf)
        full[_span_cells(self.band_span)] = self.band_cost
        return full


def correspondence(cost_fn, n_video, n_ref, *, k=10, beta=0.2, open_begin=False,
                   open_end=False, open_fraction=1.0, allow_stay=None, slope_weight=0.0,
                   rate=None, overhang=0.0, batch_size=65536):
    """Temporal correspondence C of §5 (eqs. 5–6), costs evaluated on the band only.

    Parameters
    ----------
    cost_fn : callable
        ``cost_fn(t_video, t_ref) -> d``, with ``t_video`` and ``t_ref``
        (N,) intp and ``d`` (N,) float: the cost ``d(t', t)`` of each pair.
        Called on the band cells only, row-major, in batches of at most
        ``batch_size`` cells. +inf forbids a cell; NaN is an error.
    n_video, n_ref : int
        T' video frames and T reference frames, both >= 2.
    k : float, >= 1
        Window factor, ``w = ceil(k L / L')`` (paper: 10).
    beta : float, > 0
        Band half-width as a fraction of L (paper: β/L = 20 %).
    open_begin, open_end : bool
        Let the clip start in the first / end in the last ``open_fraction``
        of the reference instead of at its first / last frame (§10, first
        limitation); the best start and end are found by the DP.
    open_fraction : float, in (0, 1]
        Part of the reference an open begin or end may fall in; 1 means
        anywhere.
    allow_stay : bool, optional
        Allow C to stay on a reference frame (step 0). Default: only when
        the video has more frames than the reference (T' > T) once the
        frames an overhang may leave outside are left out, where a
        one-to-one C cannot exist; a SportsRegWarning says so.
    slope_weight : float, >= 0
        Weight of the slope prior (:func:`step_costs`) on each step of C,
        relative to the typical cost of a matched pair (the median over
        video frames of the least cost in the row's band), so that it means
        the same whatever the units of ``cost_fn``. 0 is the paper's eq. 6
        (and its O(T' band) sliding minimum); above 0 each row costs
        O(band w).
    rate : float, > 0, optional
        The rate of C the slope prior expects, reference frames per video
        frame. Default: the clip's mean rate, L / (T' - 1) between fixed
        ends; with open ends, halfway between the shortest and the longest
        coverage the ends allow (a pass that has found the ends can say).
    overhang : float, in [0, 1)
        Part of the clip that may lie before the reference's first frame and
        (as much again) after its last: a performer still at address before
        the move, or going on after the finish (§10, first limitation, from
        the other side). Those video frames are matched to the reference's
        first / last frame (C stays there, without the slope prior's cost);
        the DP finds how many. 0: every video frame is inside the reference.
    batch_size : int
        Most cells per ``cost_fn`` call.

    Returns
    -------
    Correspondence

    Raises
    ------
    InputError
        Bad parameters, or a band too narrow for any path (names ``beta``),
        or ``allow_stay=False`` with T' > T (the overhang's frames left out).
    SportsRegError
        If every path meets a +inf cost.
    """
    if not callable(cost_fn):
        raise InputError(f"cost_fn must be callable, got {type(cost_fn).__name__}")
    n_video = _count("n_video", n_video, 2)
    n_ref = _count("n_ref", n_ref, 2)
    w = window_size(n_video, n_ref, k=k)
    beta = _number("beta", beta, above=0.0)
    open_fraction = _number("open_fraction", open_fraction, above=0.0, maximum=1.0)
    batch_size = _count("batch_size", batch_size, 1)
    slope_weight = _number("slope_weight", slope_weight, minimum=0.0)
    if rate is not None:
        rate = _number("rate", rate, above=0.0)
    overhang = _number("overhang", overhang, minimum=0.0)
    if overhang >= 1.0:
        raise InputError(f"overhang must be below 1 (a fraction of the clip), got {overhang:g}")
    for name, flag in (("open_begin", open_begin), ("open_end", open_end)):
        if not isinstance(flag, (bool, np.bool_)):
            raise InputError(f"{name} must be True or False, got {flag!r} "
                             "(how far it may reach is open_fraction)")
    lead = trail = overhang_frames(n_video, overhang)
    # the frames an overhang may leave outside need no reference frame of their own
    n_inside = n_video - lead - trail
    if allow_stay is None:
        allow_stay = n_inside > n_ref
        if allow_stay:
            warnings.warn(
                f"the video has more frames ({n_video}) than the reference ({n_ref}): "
                "C may stay on a reference frame (allow_stay=True); resample the reference "
                "to a higher frame rate for a one-to-one correspondence",
                SportsRegWarning, stacklevel=2)
    elif not allow_stay and n_inside > n_ref:
        raise InputError(
            f"allow_stay=False needs n_video <= n_ref for a one-to-one C, got "
            f"{n_video} video frames"
            + (f" ({n_inside} once the overhang's {lead + trail} are left out)" if lead else "")
            + f" and {n_ref} reference frames; pass allow_stay=True")
    allow_stay = bool(allow_stay)
    big_l = n_ref - 1
    reach = int(math.floor(open_fraction * big_l + 1e-9))
    start_max = reach if open_begin else 0
    end_min = big_l - reach if open_end else big_l

    span = _band_span(n_video, n_ref, beta, start_max, end_min, lead, trail)
    tv, tr = _span_cells(span)
    ends = {"lead": lead, "trail": trail}
    free_d, free_back = _accumulate(span, np.zeros(tv.size), w, start_max, allow_stay, **ends)
    try:
        _backtrack(span, free_d, free_back, end_min)
    except SportsRegError:
        raise InputError(
            f"beta={beta:g} gives a band of half-width {beta * big_l:.2f} reference frames, too "
            f"narrow for any path of {n_video} video frames (video longer than the band allows); "
            f"raise beta (beta >= {0.5 / big_l:.3g} always works)") from None

    values = np.empty(tv.size)
    for a in range(0, tv.size, batch_size):
        b = min(a + batch_size, tv.size)
        d = np.asarray(cost_fn(tv[a:b], tr[a:b]), dtype=float)
        if d.shape != (b - a,):
            raise InputError(f"cost_fn must return ({b - a},) costs, got shape {d.shape}")
        bad = np.isnan(d) | (d == -np.inf)
        if bad.any():
            i = a + int(bad.argmax())
            raise InputError(f"cost_fn returned {d[i - a]} at video frame {tv[i]}, "
                             f"reference frame {tr[i]}")
        values[a:b] = d

    step_cost = None
    if slope_weight > 0:
        row_min = np.minimum.reduceat(values, _span_offsets(span)[:-1])
        slope = rate
        if slope is None:
            slope = (0.5 * (big_l + max(end_min - start_max, 0))
                     / (n_video - 1 - 0.5 * (lead + trail)))
        step_cost = relative_step_costs(w, slope, slope_weight, row_min)
    big_d, back = _accumulate(span, values, w, start_max, allow_stay, step_cost, **ends)
    try:
        path = _backtrack(span, big_d, back, end_min)
    except SportsRegError:
        raise SportsRegError("every path in the band meets an infinite cost_fn value") from None
    frame_cost = values[_span_offsets(span)[:-1] + path - span[:, 0]]
    total = float(frame_cost.sum())
    return Correspondence(C=path, frame_cost=frame_cost, total_cost=total,
                          mean_cost=total / n_video, start=int(path[0]), end=int(path[-1]),
                          window=w, allow_stay=allow_stay, n_ref=n_ref, band_span=span,
                          band_cost=values, overhang=(lead, trail))


def correspondence_rigid(score_fn, n_video, n_ref, *, rng=None, iterations=2, sampling=None,
                         **options):
    """C and the rigid transforms T_t' together (§5), alternating DP and sampling.

    Sampling T for every band cell would multiply the cost of the stage by
    the samples per cell. Instead each pass runs the DP with one T per video
    frame (the identity at first: stage 1's camera already places the
    body), then samples T_t' afresh at the matched pairs ``(t', C(t'))``, all
    video frames in one batched :func:`sample_rigid` call. ``score_fn`` sees
    at most ``batch_size`` pairs a call, in the DP and in the sampling.

    Parameters
    ----------
    score_fn : callable
        ``score_fn(t_video, t_ref, params) -> d``: t_video and t_ref (N,)
        intp, params (N, 4) as in :func:`sample_rigid`, d (N,) float, the
        silhouette difference of reference frame t_ref moved by params
        against video frame t_video.
    n_video, n_ref : int
        T' and T.
    rng : None, int or numpy.random.Generator
        For the sampling.
    iterations : int, >= 1
        DP passes; each is followed by sampling T_t' at its C.
    sampling : dict, optional
        Keyword options of :func:`sample_rigid` (n, rounds, elite_fraction,
        translation_px, scale_range, yaw_deg).
    **options
        Keyword options of :func:`correspondence` (k, beta, open_begin,
        open_end, open_fraction, allow_stay, batch_size).

    Returns
    -------
    Correspondence
        With ``rigid`` (T', 4) sampled at the returned C; ``frame_cost``
        and the costs are those of the last DP pass.
    """
    if not callable(score_fn):
        raise InputError(f"score_fn must be callable, got {type(score_fn).__name__}")
    iterations = _count("iterations", iterations, 1)
    sampling = dict(sampling or {})
    unknown = set(sampling) - {"n", "rounds", "elite_fraction", "translation_px",
                               "scale_range", "yaw_deg"}
    if unknown:
        raise InputError(f"sampling has unknown options: {', '.join(sorted(unknown))}")
    n_video = _count("n_video", n_video, 2)
    chunk = _count("batch_size", options.get("batch_size", 65536), 1)
    gen = np.random.default_rng(rng)
    frames = np.arange(n_video)
    rigid = np.zeros((n_video, 4))
    for _ in range(iterations):
        def cost_fn(tv, tr, rigid=rigid):
            return score_fn(tv, tr, rigid[tv])
        result = correspondence(cost_fn, n_video, n_ref, **options)
        options["allow_stay"] = result.allow_stay       # warn once at most
        c = result.C

        def batch_score(params, c=c):
            n = params.shape[1]
            tv, tr, flat = np.repeat(frames, n), np.repeat(c, n), params.reshape(-1, 4)
            d = np.empty(tv.size)
            for a in range(0, tv.size, chunk):
                b = min(a + chunk, tv.size)
                part = np.asarray(score_fn(tv[a:b], tr[a:b], flat[a:b]), dtype=float)
                if part.shape != (b - a,):
                    raise InputError(f"score_fn must return ({b - a},) scores, got shape {part.shape}")
                d[a:b] = part
            return d.reshape(n_video, n)
        rigid, _ = sample_rigid(batch_score, rng=gen, batch=n_video, **sampling)
    fields = {name: getattr(result, name) for name in result.__dataclass_fields__}
    fields["rigid"] = rigid
    return Correspondence(**fields)


# --------------------------------------------------------------------------
# rigid transform by sampling

_SPREAD = 0.7     # resampling noise relative to the elite's spread (tuned on two-basin scores)


def _box(translation_px, scale_range, yaw_deg):
    """(4,) lower and upper corners of the (dx, dy, log-scale, yaw) box."""
    t = np.broadcast_to(np.asarray(translation_px, dtype=float), (2,)) \
        if np.ndim(translation_px) <= 1 and np.size(translation_px) in (1, 2) else None
    if t is None or not np.all(np.isfinite(t)) or np.any(t < 0):
        raise InputError(f"translation_px must be one or two finite numbers >= 0, got {translation_px!r}")
    try:
        s_lo, s_hi = (float(v) for v in scale_range)
    except (TypeError, ValueError):
        raise InputError(f"scale_range must be (low, high), got {scale_range!r}") from None
    if not (math.isfinite(s_lo) and math.isfinite(s_hi) and 0 < s_lo <= s_hi):
        raise InputError(f"scale_range must be finite with 0 < low <= high, got {scale_range!r}")
    yaw = _number("yaw_deg", yaw_deg, minimum=0.0)
    lo = np.array([-t[0], -t[1], math.log(s_lo), -yaw])
    hi = np.array([t[0], t[1], math.log(s_hi), yaw])
    return lo, hi


def sample_rigid(score_fn, *, rng=None, n=300, rounds=4, elite_fraction=0.05,
                 translation_px=20.0, scale_range=(0.8, 1.25), yaw_deg=30.0, batch=None):
    """Rigid transform T minimising a score by sampling (§5), cross-entropy style.

    Round 0 draws ``n`` stratified (Latin hypercube) samples over the box,
    one of them the identity. Each later round keeps the elite (the best
    ``elite_fraction`` of all samples so far) and draws ``n`` new samples,
    each an elite sample picked at random plus normal noise of 0.7 times
    the elite's spread in each parameter, clipped to the box. The spread
    shrinks as the elite gathers in the best basin; drawing around elite
    samples rather than around their mean keeps separate basins alive
    until one wins. The best sample ever seen is returned.

    Parameters
    ----------
    score_fn : callable
        ``score_fn(params) -> scores`` to minimise; ``params`` (N, 4) as
        (dx, dy, log-scale, yaw) with dx, dy in pixels, yaw in degrees about
        the vertical, scores (N,). With ``batch=M``: (M, N, 4) -> (M, N),
        M independent problems solved together.
    rng : None, int or numpy.random.Generator
        Passed to ``np.random.default_rng``; same rng, same result.
    n : int, >= 2
        Samples per round.
    rounds : int, >= 1
        Rounds, the first one coarse.
    elite_fraction : float, in (0, 1]
    translation_px : float or (2,) float
        Half-range of dx (and dy), pixels.
    scale_range : (2,) float
        Lowest and highest scale factor.
    yaw_deg : float
        Half-range of yaw, degrees.
    batch : int, optional
        Number of problems M (see ``score_fn``).

    Returns
    -------
    params : (4,) ndarray, or (M, 4) with ``batch``
    score : float, or (M,) ndarray with ``batch``
    """
    if not callable(score_fn):
        raise InputError(f"score_fn must be callable, got {type(score_fn).__name__}")
    n = _count("n", n, 2)
    rounds = _count("rounds", rounds, 1)
    elite_fraction = _number("elite_fraction", elite_fraction, above=0.0, maximum=1.0)
    lo, hi = _box(translation_px, scale_range, yaw_deg)
    m = 1 if batch is None else _count("batch", batch, 1)
    gen = np.random.default_rng(rng)
    span = hi - lo
    n_elite = max(2, math.ceil(elite_fraction * n))

    def score(x):
        s = np.asarray(score_fn(x[0] if batch is None else x), dtype=float)
        want = (n,) if batch is None else (m, n)
        if s.shape != want:
            raise InputError(f"score_fn must return {want} scores, got shape {s.shape}")
        if np.isnan(s).any():
            raise InputError("score_fn returned NaN")
        return s.reshape(m, n)

    # round 0: Latin hypercube over the box, the identity first
    strata = np.argsort(gen.random((m, n, 4)), axis=1)
    x = lo + span * (strata + gen.random((m, n, 4))) / n
    x[:, 0] = np.clip(0.0, lo, hi)
    s = score(x)
    pool_x, pool_s = x, s
    rows = np.arange(m)[:, None]
    for _ in range(rounds - 1):
        order = np.argsort(pool_s, axis=1, kind="stable")[:, :n_elite]
        elite = pool_x[rows, order]
        std = np.maximum(elite.std(axis=1, keepdims=True), 1e-3 * span)
        parents = elite[rows, gen.integers(0, n_elite, (m, n))]
        x = np.clip(parents + _SPREAD * std * gen.standard_normal((m, n, 4)), lo, hi)
        s = score(x)
        pool_x = np.concatenate([elite, x], axis=1)
        pool_s = np.concatenate([pool_s[rows, order], s], axis=1)
    best = np.argmin(pool_s, axis=1)
    params = pool_x[np.arange(m), best]
    values = pool_s[np.arange(m), best]
    if batch is None:
        return params[0], float(values[0])
    return params, values


# --------------------------------------------------------------------------
# naive baseline

def feature_cost(feat_video, feat_ref):
    """Euclidean distances between per-frame features.

    Parameters
    ----------
    feat_video : (T', F) array_like
    feat_ref : (T, F) array_like
        (T',) and (T,) are read as F = 1.

    Returns
    -------
    (T', T) ndarray of float
    """
    fv = np.asarray(feat_video, dtype=float)
    fr = np.asarray(feat_ref, dtype=float)
    fv = fv[:, None] if fv.ndim == 1 else fv
    fr = fr[:, None] if fr.ndim == 1 else fr
    for name, f in (("feat_video", fv), ("feat_ref", fr)):
        if f.ndim != 2 or f.shape[0] < 1:
            raise InputError(f"{name} must be (frames, F), got shape {f.shape}")
        if not np.all(np.isfinite(f)):
            raise InputError(f"{name} has NaN or infinite values at frame "
                             f"{int(np.argwhere(~np.isfinite(f))[0, 0])}")
    if fv.shape[1] != fr.shape[1]:
        raise InputError(f"feat_video has {fv.shape[1]} features per frame, feat_ref {fr.shape[1]}")
    return cdist(fv, fr)


def dtw(cost, *, return_path=False):
    """Plain dynamic time warping from (0, 0) to (T'-1, T-1).

    Steps (1, 0), (0, 1) and (1, 1), so one-to-many and many-to-one are
    allowed (unlike eq. 6). The path is reduced to one reference frame per
    video frame: of the path's cells in row t', the one of least cost (the
    earliest among ties). C is non-decreasing.

    Parameters
    ----------
    cost : (T', T) array_like of float
        +inf forbids a cell.
    return_path : bool
        Also return the full warping path.

    Returns
    -------
    C : (T',) ndarray of intp
    path : (K, 2) ndarray of intp
        Only with ``return_path``: the (t', t) cells from (0, 0) on.
    """
    c = _cost_matrix(cost)
    n_video, n_ref = c.shape
    acc = np.full((n_video + 1, n_ref + 1), np.inf)
    acc[0, 0] = 0.0
    move = np.zeros((n_video, n_ref), dtype=np.int8)     # 0 diagonal, 1 from above, 2 from left
    for s in range(n_video + n_ref - 1):
        i = np.arange(max(0, s - n_ref + 1), min(s, n_video - 1) + 1)
        j = s - i
        options = np.stack([acc[i, j], acc[i, j + 1], acc[i + 1, j]])
        pick = np.argmin(options, axis=0)
        acc[i + 1, j + 1] = c[i, j] + options[pick, np.arange(i.size)]
        move[i, j] = pick
    if not np.isfinite(acc[-1, -1]):
        raise SportsRegError("no warping path of finite cost")
    cells = [(n_video - 1, n_ref - 1)]
    i, j = cells[0]
    while (i, j) != (0, 0):
        mv = move[i, j]
        i, j = (i - 1, j - 1) if mv == 0 else (i - 1, j) if mv == 1 else (i, j - 1)
        cells.append((i, j))
    path = np.array(cells[::-1], dtype=np.intp)
    path_cost = c[path[:, 0], path[:, 1]]
    order = np.lexsort((path[:, 1], path_cost, path[:, 0]))
    first = np.ones(order.size, dtype=bool)
    first[1:] = path[order[1:], 0] != path[order[:-1], 0]
    mapped = path[order[first], 1].astype(np.intp)
    return (mapped, path) if return_path else mapped
