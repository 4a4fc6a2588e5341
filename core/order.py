"""Which of the reference's segments the performer did, and in what order (paper §10).

The paper's third limitation: "the user may forget to perform a motion segment or
repeat some motion segments". Stage 2's C passes through the reference's segments
once, in order, inside a band about the diagonal, so a repeated segment is matched
to whatever comes next, and a skipped one is rushed through or pushes C off its
band. Here a dynamic programme over (video frame, reference column) pairs (the
pipeline's columns are a grid of reference frames) lets C step forward as stage
2's does and, at the end of a segment, jump back to repeat the segments just
done or ahead over the next ones, at a cost; the segments its path visits are
the order. :func:`virtual_frames` then lays the reference's frames out in that
order, so stages 2-4 run unchanged on a reference the performer did follow.
"""

from dataclasses import dataclass

import numpy as np

from .errors import InputError, SportsRegError
from .temporal import _sliding_min, _window_min_with_steps, relative_step_costs

__all__ = ["SegmentOrder", "segment_order", "order_of_path", "virtual_frames"]


@dataclass(frozen=True)
class SegmentOrder:
    """The segments a clip performs.

    segments : the reference segments performed (0 is the one that starts at
        the reference's first boundary), in the order performed.
    starts : the video frame where each of them starts (the first is 0).
    path : (T',) the reference column matched to each video frame.
    n_segments : how many segments the reference has.
    open_begin, open_end : the clip was allowed to start / end anywhere, so
        the segments before the first / after the last performed are not
        counted as skipped.
    """

    segments: tuple
    starts: tuple
    path: np.ndarray
    n_segments: int
    open_begin: bool = False
    open_end: bool = False

    @property
    def in_order(self):
        """True when every segment is performed once, in the reference's order."""
        lo = self.segments[0] if self.open_begin else 0
        hi = self.segments[-1] if self.open_end else self.n_segments - 1
        return self.segments == tuple(range(lo, hi + 1))

    @property
    def skipped(self):
        """The segments not performed (within the clip's reach, with open ends)."""
        lo = min(self.segments) if self.open_begin else 0
        hi = max(self.segments) if self.open_end else self.n_segments - 1
        return tuple(s for s in range(lo, hi + 1) if s not in self.segments)

    @property
    def repeated(self):
        """The segments performed more than once."""
        return tuple(s for s in range(self.n_segments) if self.segments.count(s) > 1)


def _columns(name, boundaries, n_columns):
    b = np.asarray(boundaries)
    if b.ndim != 1 or len(b) < 2 or not np.issubdtype(b.dtype, np.integer):
        raise InputError(f"{name} must be 2 or more whole-number columns, got {boundaries!r}")
    if b[0] != 0 or b[-1] != n_columns - 1 or np.any(np.diff(b) < 1):
        raise InputError(f"{name} must rise from 0 to the last column ({n_columns - 1}), "
                         f"got {b.tolist()}")
    return b.astype(np.intp)


def segment_order(cost, boundaries, *, w, jump_cost, slope_weight=0.2, open_begin=False,
                  open_end=False, overhang=False, min_share=0.4, max_jump=1):
    """The segment order that matches the clip best -> SegmentOrder.

    cost : (T', M) frame costs of every video frame against M reference
        columns (reference frames, or a grid of them), finite.
    boundaries : (S + 1,) the columns of the reference's segment boundaries,
        0 first and M - 1 last; segment s is the columns boundaries[s] ..
        boundaries[s + 1] - 1 (the last one also holds M - 1).
    w : C steps forward by 0 .. w columns a video frame, as in stage 2.
    jump_cost : what a jump costs (in the units of `cost`): from the end of a
        segment to the start of a segment other than the next (within
        `max_jump`), and, with a fixed begin / end, a clip that starts after
        the first segment or ends before the last.
    slope_weight : stage 2's prior on the rate of C (temporal.step_costs)
        at the clip's mean rate, relative to the typical least cost of a
        frame: without it the path rushes through a segment as readily as
        it jumps over it, and idles where the silhouettes cannot tell
        frames apart.
    open_begin, open_end : the clip may start / end at any column, without
        the jump's cost.
    overhang : the clip may go on before the reference's first frame and
        after its last (stage 2's overhang): C stays on the first / last
        column without the slope prior's cost, rather than repeating the
        segments that look most like the performer standing there.
    min_share : a segment the path passes through in fewer than this share
        of the video frames it would take at the clip's own rate is skipped,
        not performed: C may step by up to w columns, so a performer who goes
        from the end of segment s straight to the start of s + 2 is matched
        by a rush through s + 1 as well as by a jump. (Not for a first / last
        segment cut by an open begin / end.)
    max_jump : a jump repeats at most this many of the segments just done, or
        skips at most this many (so does a fixed begin / end): a performer
        forgets or repeats a move, not a third of the form, and a reference
        whose moves recur (five swings, a Taichi form) otherwise has the path
        jump between its alike segments wherever another fits a little
        better. A whole number >= 1; the reference's segment count or more
        lifts the limit.

    A segment is exited from its last columns only (as many as C covers in
    two video frames at the clip's mean rate), so a jump back does not cut a
    segment short. O(T' (M w + S²)).
    """
    cost = np.asarray(cost, dtype=float)
    if cost.ndim != 2 or cost.shape[0] < 1 or cost.shape[1] < 3:
        raise InputError(f"cost must be (video frames, reference columns >= 3), got "
                         f"shape {cost.shape}")
    if not np.isfinite(cost).all():
        raise InputError("cost must be finite")
    n_video, m = cost.shape
    b = _columns("boundaries", boundaries, m)
    if not (isinstance(w, (int, np.integer)) and w >= 1):
        raise InputError(f"w must be a whole number >= 1, got {w!r}")
    if not (np.isfinite(jump_cost) and jump_cost >= 0):
        raise InputError(f"jump_cost must be a finite number >= 0, got {jump_cost!r}")
    if not (isinstance(max_jump, (int, np.integer)) and not isinstance(max_jump, bool)
            and max_jump >= 1):
        raise InputError(f"max_jump must be a whole number >= 1, got {max_jump!r}")
    starts, ends = b[:-1], b[1:]
    n_seg = len(starts)
    # the last column of each segment (the last segment also holds column M - 1)
    last = np.append(ends[:-1] - 1, m - 1)
    exit_width = min(w + 1, max(1, int(np.ceil(2.0 * (m - 1) / max(n_video - 1, 1)))))
    # segments shorter than that window: their exit is searched in their own columns,
    # or a jump "from" one would leave from the segment before it
    short = np.flatnonzero(last - starts + 1 < exit_width)
    step_cost = relative_step_costs(w - 1, (m - 1) / max(n_video - 1, 1), slope_weight,
                                    cost.min(1))        # steps 0 .. w

    first = np.full(m, np.inf)
    if open_begin:
        first[:] = 0.0
    else:
        first[starts[:max_jump + 1]] = jump_cost
        first[0] = 0.0
    big_d = cost[0] + first
    back = np.zeros((n_video, m), dtype=np.intp)
    back[0] = -1
    # into segment s from the end of segment k: k + 1 is a step, not a jump; the rest
    # within max_jump of it
    gap = np.arange(n_seg)[:, None] - (np.arange(n_seg)[None, :] + 1)     # [s, k]
    may_jump = (gap != 0) & (np.abs(gap) <= max_jump)
    for t in range(1, n_video):
        vals, idx = _window_min_with_steps(big_d, step_cost, 1)   # from m - w .. m: a step
        if overhang:
            for c in (0, m - 1):
                if big_d[c] < vals[c]:
                    vals[c], idx[c] = big_d[c], c
        # a segment's exit: the best of its last columns
        near, near_idx = _sliding_min(big_d, exit_width)
        exit_val, exit_idx = near[last], near_idx[last]
        for k in short:
            j = starts[k] + int(np.argmin(big_d[starts[k]:last[k] + 1]))
            exit_val[k], exit_idx[k] = big_d[j], j
        # into each segment's start from the best exit it may jump from (every row may
        # jump: a segment may repeat itself), where that beats the step
        k = np.argmin(np.where(may_jump, exit_val, np.inf), axis=1)
        jump = exit_val[k] + jump_cost
        better = jump < vals[starts]
        vals[starts[better]] = jump[better]
        idx[starts[better]] = exit_idx[k[better]]
        big_d = cost[t] + vals
        back[t] = idx
    final = big_d
    if not open_end:
        final = np.full(m, np.inf)
        ends_near = last[max(0, n_seg - 1 - max_jump):]     # at most max_jump skipped
        final[ends_near] = big_d[ends_near] + jump_cost
        final[m - 1] = big_d[m - 1]
    if not np.isfinite(final).any():
        raise SportsRegError(f"no path of steps of at most w = {w} columns reaches the "
                             f"reference's end in {n_video} video frames")
    path = np.empty(n_video, dtype=np.intp)
    path[-1] = int(np.argmin(final))
    for t in range(n_video - 1, 0, -1):
        path[t - 1] = back[t, path[t]]
    return order_of_path(path, b, open_begin=open_begin, open_end=open_end,
                         min_share=min_share)


def order_of_path(path, boundaries, *, open_begin=False, open_end=False, min_share=0.4):
    """The segments a path of C performs -> SegmentOrder (see :func:`segment_order`).

    path : (T',) the reference column of each video frame; boundaries : (S + 1,)
    columns. A new entry starts wherever the path steps back (a repeat) or
    enters another segment; an entry that lasts fewer than `min_share` of
    the frames its segment takes at the path's mean rate is a segment
    skipped. That rate is the columns the path covers inside its entries
    over the frames it moves in: frames held on the first column before the
    move or on the last after it (an overhang) do not count, nor the part of
    a first / last segment an open begin / end leaves out.
    """
    path = np.asarray(path, dtype=np.intp)
    b = np.asarray(boundaries, dtype=np.intp)
    starts, ends = b[:-1], b[1:]
    n_video = len(path)
    seg_of = np.clip(np.searchsorted(starts, path, side="right") - 1, 0, len(starts) - 1)
    step = np.diff(path)
    moved = seg_of[1:] != seg_of[:-1]
    # back is always a jump (a repeat); forward only into another segment
    new = np.concatenate([[True], (step < 0) | moved])
    at = np.flatnonzero(new)
    spent = np.diff(np.append(at, n_video))
    seg = seg_of[at]
    stop = np.append(at[1:], n_video) - 1
    covered = np.sum(np.maximum(path[stop] - path[at], 0) + 1)
    held = np.argmax(path != 0) if path[0] == 0 else 0         # before the move
    last_col = ends[-1]
    if path[-1] == last_col:                                   # after it
        held += np.argmax(path[::-1] != last_col) if (path != last_col).any() else n_video
    rate = covered / max(n_video - held, 1)                    # columns per video frame
    keep = spent >= min_share * (ends[seg] - starts[seg]) / max(rate, 1e-9)
    if open_begin:
        keep[0] = True
    if open_end:
        keep[-1] = True
    if not keep.any():
        keep[np.argmax(spent)] = True
    first = at[keep]
    first[0] = 0                                     # what came before was a rush
    return SegmentOrder(tuple(int(v) for v in seg[keep]), tuple(int(t) for t in first),
                        path, len(starts), bool(open_begin), bool(open_end))


def virtual_frames(boundaries, segments):
    """The reference's frames laid out in the order performed.

    boundaries : (S + 1,) reference segment boundaries (frames, 0 first and T - 1
    last); segments : the segments performed, in order.
    -> ((V,) the reference frame of each frame of the laid-out reference,
        (len(segments) + 1,) its segment boundaries)
    """
    b = np.asarray(boundaries, dtype=np.intp)
    pieces, bounds = [], [0]
    for k, s in enumerate(segments):
        if not 0 <= s < len(b) - 1:
            raise InputError(f"segment {s} is not one of the reference's {len(b) - 1}")
        # each segment up to the next one's start; the last one with its end frame
        stop = b[s + 1] + (1 if k == len(segments) - 1 else 0)
        pieces.append(np.arange(b[s], stop))
        bounds.append(bounds[-1] + len(pieces[-1]))
    bounds[-1] -= 1
    return np.concatenate(pieces), np.asarray(bounds, dtype=np.intp)
