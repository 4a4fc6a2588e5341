"""core.order: the segment order a clip performs (paper §10, third limitation)."""

import numpy as np
import pytest

from sportsreg.core import order
from sportsreg.core.errors import InputError, SportsRegError

BOUNDS = np.array([0, 30, 60, 99])          # three segments over 100 columns


def _path(*pieces):
    """A clip's true columns: each piece (first, last, frames) walked evenly."""
    return np.concatenate([np.rint(np.linspace(a, b, n)) for a, b, n in pieces]).astype(int)


def _cost(path, m=100, seed=0):
    """(T', m) costs with a valley along `path`: |column - path| plus noise."""
    rng = np.random.default_rng(seed)
    cols = np.arange(m)
    d = np.minimum(np.abs(cols[None, :] - path[:, None]) / 10.0, 1.0)
    return d + 0.05 + 0.02 * rng.random(d.shape)


def _order(path, **kw):
    kw.setdefault("jump_cost", 0.5)
    return order.segment_order(_cost(path), BOUNDS, w=8, **kw)


def test_a_clip_in_the_reference_order_is_found_in_order():
    found = _order(_path((0, 29, 15), (30, 59, 15), (60, 99, 20)))
    assert found.segments == (0, 1, 2) and found.in_order
    assert found.skipped == () and found.repeated == ()
    assert found.starts[0] == 0 and abs(found.starts[1] - 15) <= 1 and abs(found.starts[2] - 30) <= 1


def test_a_repeated_segment_is_found_with_where_it_starts_again():
    true = _path((0, 29, 15), (30, 59, 15), (30, 59, 15), (60, 99, 20))
    found = _order(true)
    assert found.segments == (0, 1, 1, 2) and not found.in_order
    assert found.repeated == (1,) and found.skipped == ()
    assert abs(found.starts[2] - 30) <= 1
    assert np.abs(found.path - true).mean() < 2.0


def test_a_skipped_segment_is_found():
    found = _order(_path((0, 29, 15), (60, 99, 20)))
    assert found.segments == (0, 2) and found.skipped == (1,)


def test_a_clip_that_starts_after_the_first_segment_is_said_to_skip_it():
    found = _order(_path((30, 59, 15), (60, 99, 20)))
    assert found.segments == (1, 2) and found.skipped == (0,)
    # with an open begin a clip may start anywhere: nothing was skipped
    found = _order(_path((30, 59, 15), (60, 99, 20)), open_begin=True)
    assert found.segments == (1, 2) and found.skipped == () and found.in_order


def test_a_jump_that_costs_more_than_it_explains_is_not_taken():
    true = _path((0, 29, 15), (30, 59, 15), (30, 59, 15), (60, 99, 20))
    assert _order(true, jump_cost=100.0).segments == (0, 1, 2)


def test_a_segment_rushed_through_in_a_frame_or_two_counts_as_skipped():
    # a path that crosses segment 1 in 2 frames, where the others take 15-20
    path = _path((0, 29, 15), (34, 56, 2), (60, 99, 20))
    assert order.order_of_path(path, BOUNDS).segments == (0, 2)
    assert order.order_of_path(path, BOUNDS, min_share=0.0).segments == (0, 1, 2)
    # stepping back inside a segment is a repeat of it
    back = _path((0, 29, 15), (30, 59, 15), (35, 59, 12), (60, 99, 20))
    assert order.order_of_path(back, BOUNDS).segments == (0, 1, 1, 2)


def test_the_reference_laid_out_as_performed():
    b = [0, 3, 6, 9]
    idx, vb = order.virtual_frames(b, (0, 1, 1, 2))
    assert idx.tolist() == [0, 1, 2, 3, 4, 5, 3, 4, 5, 6, 7, 8, 9]
    assert vb.tolist() == [0, 3, 6, 9, 12]
    idx, vb = order.virtual_frames(b, (0, 2))
    assert idx.tolist() == [0, 1, 2, 6, 7, 8, 9] and vb.tolist() == [0, 3, 6]
    with pytest.raises(InputError, match="segment 3 is not one of the reference's 3"):
        order.virtual_frames(b, (0, 3))


def test_bad_input_is_named():
    cost = _cost(_path((0, 99, 30)))
    with pytest.raises(InputError, match="boundaries must rise from 0"):
        order.segment_order(cost, [1, 50, 99], w=8, jump_cost=1.0)
    with pytest.raises(InputError, match=r"boundaries must rise .* to the last column \(99\)"):
        order.segment_order(cost, [0, 50, 98], w=8, jump_cost=1.0)
    bad = cost.copy()
    bad[3, 4] = np.nan
    with pytest.raises(InputError, match="cost must be finite"):
        order.segment_order(bad, BOUNDS, w=8, jump_cost=1.0)
    with pytest.raises(InputError, match="jump_cost must be a finite number >= 0"):
        order.segment_order(cost, BOUNDS, w=8, jump_cost=float("nan"))
    with pytest.raises(InputError, match="w must be a whole number >= 1"):
        order.segment_order(cost, BOUNDS, w=0, jump_cost=1.0)


def test_frames_held_before_and_after_the_move_do_not_make_a_segment_look_rushed():
    # 20 frames held on the first column and 20 on the last (an overhang), and the
    # middle segment done in 7 frames where the others take 15-20
    true = _path((0, 0, 20), (0, 29, 15), (30, 59, 7), (60, 99, 20), (99, 99, 20))
    found = _order(true, overhang=True)
    assert found.segments == (0, 1, 2)
    assert np.abs(found.path - true).mean() < 1.5
    # the same cost without free stays: holding costs the rate prior's step 0
    held = _order(true, jump_cost=0.5)
    assert held.segments == (0, 1, 2)


def test_a_clip_cut_by_open_ends_is_judged_by_the_part_it_covers():
    # the clip covers the last 10 columns of segment 0, all of 1 (in 3 frames: a rush)
    # and 20 columns of 2; with the cut segments at full length the rush was missed
    path = _path((20, 29, 5), (30, 59, 3), (60, 79, 10))
    assert order.order_of_path(path, BOUNDS, open_begin=True, open_end=True).segments == (0, 2)
    found = _order(_path((30, 59, 15), (60, 80, 10)), open_end=True)
    assert found.segments == (1, 2) and found.skipped == (0,)
    assert abs(int(found.path[-1]) - 80) <= 3


def test_a_clip_that_stops_before_the_last_segment_pays_a_jump():
    true = _path((0, 29, 15), (30, 59, 15))
    found = _order(true)
    assert found.segments == (0, 1) and found.skipped == (2,)
    # unless a jump costs more than the rest of the reference explains
    assert _order(true, jump_cost=100.0).segments[-1] == 2


def test_the_first_start_is_the_clip_start_when_a_rushed_first_entry_is_dropped():
    path = _path((20, 29, 1), (30, 59, 15), (60, 99, 20))
    found = order.order_of_path(path, BOUNDS)
    assert found.segments == (1, 2) and found.starts == (0, 16)


def test_no_path_to_the_end_is_said():
    with pytest.raises(SportsRegError, match="no path of steps of at most w = 2 columns"):
        order.segment_order(_cost(_path((0, 99, 10))), BOUNDS, w=2, jump_cost=1.0)


def test_an_overhang_holds_on_the_first_and_last_column_for_free():
    # with a strong rate prior, holding still costs every frame unless the clip may
    # overhang the reference: then C stays at the ends and the move is found in place
    true = _path((0, 0, 20), (0, 29, 15), (30, 59, 15), (60, 99, 20), (99, 99, 20))
    free = _order(true, overhang=True, slope_weight=2.0)
    held = _order(true, slope_weight=2.0)
    assert np.abs(free.path - true).mean() < 1.0
    assert np.abs(held.path - true).mean() > 2 * np.abs(free.path - true).mean()


def test_an_open_end_keeps_a_last_segment_the_clip_only_begins():
    path = _path((0, 29, 15), (30, 59, 15), (60, 62, 2))
    assert order.order_of_path(path, BOUNDS, open_end=True).segments == (0, 1, 2)
    # with a fixed end two frames of a 40-column segment are a rush, not a performance
    assert order.order_of_path(path, BOUNDS).segments == (0, 1)


def test_the_rate_prior_keeps_C_moving_where_the_frames_cannot_be_told_apart():
    true = _path((0, 29, 15), (30, 59, 15), (60, 99, 20))
    cost = _cost(true)
    cost[:15, :30] = 0.06                 # the first segment's frames all look alike
    kw = dict(w=8, jump_cost=0.5)
    with_prior = order.segment_order(cost, BOUNDS, **kw)
    without = order.segment_order(cost, BOUNDS, slope_weight=0.0, **kw)
    assert np.abs(with_prior.path[:15] - true[:15]).mean() < 4.0
    assert np.abs(without.path[:15] - true[:15]).mean() > 8.0


FIVE = np.array([0, 20, 40, 60, 80, 99])    # five segments over 100 columns


def _five(path, cost=None, **kw):
    kw.setdefault("jump_cost", 0.5)
    return order.segment_order(_cost(path) if cost is None else cost, FIVE, w=8, **kw)


def test_a_jump_goes_back_or_ahead_by_at_most_max_jump_segments():
    # segments 1 and 2 done twice: the jump back from 2's end to 1's start is two back
    true = _path((0, 19, 10), (20, 39, 10), (40, 59, 10), (20, 39, 10), (40, 59, 10),
                 (60, 79, 10), (80, 99, 10))
    assert _five(true, max_jump=2).segments == (0, 1, 2, 1, 2, 3, 4)
    assert _five(true).segments != (0, 1, 2, 1, 2, 3, 4)
    # segments 1 and 2 left out: two ahead, or, within one, a rush through segment 1
    # and a jump over 2, which the rush rule still reads as both skipped
    skip = _path((0, 19, 10), (60, 79, 10), (80, 99, 10))
    two, one = _five(skip, max_jump=2), _five(skip)
    assert two.segments == (0, 3, 4) and one.segments == (0, 3, 4)
    in_1 = (FIVE[1] <= one.path) & (one.path < FIVE[2])
    assert in_1.any() and not ((FIVE[1] <= two.path) & (two.path < FIVE[3])).any()


def test_a_recurring_move_does_not_pull_the_path_to_its_other_performance():
    # the reference's segment 3 looks like its segment 1, and fits the performer's
    # segment 1 a little better: with jumps anywhere the path goes 0 -> 3 -> back to 2
    true = _path((0, 19, 10), (20, 39, 10), (40, 59, 10), (60, 79, 10), (80, 99, 10))
    cost = _cost(true)
    cost[10:20, 60:80] = cost[10:20, 20:40] - 0.1
    assert _five(true, cost, max_jump=4).segments == (0, 3, 2, 3, 4)
    limited = _five(true, cost)
    assert limited.segments == (0, 1, 2, 3, 4) and limited.in_order


def test_a_fixed_begin_and_end_skip_at_most_max_jump_segments():
    # a clip that starts at segment 2 starts, within one, at segment 1's start
    late = _path((40, 59, 10), (60, 79, 10), (80, 99, 10))
    assert _five(late, max_jump=2).path[0] == FIVE[2]
    assert _five(late).path[0] == FIVE[1]
    # one that ends with segment 2 ends, within one, in segment 3
    early = _path((0, 19, 10), (20, 39, 10), (40, 59, 10))
    assert _five(early, max_jump=2).path[-1] == FIVE[3] - 1
    assert FIVE[3] <= _five(early).path[-1] < FIVE[4]
    # the reference's segment count or more: any
    assert _five(early, max_jump=5).path[-1] == FIVE[3] - 1
    # an open begin / end may start / stop anywhere, whatever the limit
    assert _five(late, open_begin=True).path[0] == FIVE[2]
    assert _five(early, open_end=True).path[-1] == FIVE[3] - 1


def test_a_jump_leaves_a_short_segment_from_its_own_columns():
    # segment 3 has 4 columns, fewer than the exit window (w + 1 = 5): a jump labelled
    # from segment 3 must not leave from segment 2 and so skip two segments in one
    b = np.array([0, 8, 39, 42, 46, 61, 62])
    path = _path((0, 7, 2), (8, 41, 2), (61, 62, 3))
    cost = _cost(path, m=63)
    found = order.segment_order(cost, b, w=4, jump_cost=0.5)
    seg = np.searchsorted(b[1:-1], found.path, side="right")
    back = np.diff(found.path) < 0
    forward = np.diff(seg)
    assert not back.any() and forward.max() <= 2        # at most one segment skipped


def test_a_bad_max_jump_is_named():
    cost = _cost(_path((0, 99, 30)))
    for bad in (0, -1, 1.5, True, None):
        with pytest.raises(InputError, match="max_jump must be a whole number >= 1"):
            order.segment_order(cost, FIVE, w=8, jump_cost=0.5, max_jump=bad)


def test_the_next_segment_is_entered_by_a_step_not_a_jump():
    # C may step w columns a frame; a "jump" into the next segment would let it go
    # further at a segment's end (from its exit window to the next start) for the jump's
    # cost alone. Two segments, so no skip can stand in for it; the clip outruns C.
    b = np.array([0, 50, 99])
    true = _path((0, 40, 30), (43, 60, 6), (61, 99, 30))   # 3.4 columns a frame at 50
    found = order.segment_order(_cost(true), b, w=2, jump_cost=0.01)
    assert found.segments == (0, 1) and np.diff(found.path).max() <= 2


def test_a_jump_back_leaves_from_the_segments_last_columns():
    # the first play of segment 1 stops 10 columns short of its end: C runs on to the
    # segment's last columns (as many as it covers in two frames at the clip's rate)
    # before it goes back, so a jump back never cuts a segment short
    true = _path((0, 29, 15), (30, 49, 10), (30, 59, 15), (60, 99, 20))
    found = _order(true)
    assert found.segments == (0, 1, 1, 2)
    back = int(np.flatnonzero(np.diff(found.path) < 0)[0])
    rate = 99 / (len(true) - 1)
    assert found.path[back] >= BOUNDS[2] - np.ceil(2 * rate)
