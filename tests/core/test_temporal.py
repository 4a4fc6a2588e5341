"""Tests of core.temporal: stage 2 (§5), the rigid sampler and the DTW baseline."""

import math
import types
import warnings
import time

import numpy as np
import pytest

from sportsreg.core import pipeline, temporal as tp
from sportsreg.core.errors import InputError, SportsRegError, SportsRegWarning

INF = np.inf


# --------------------------------------------------------------------------
# oracles: straight transcriptions, slow on purpose

def naive_eq6(cost, w, *, start_max=0, end_min=None, allow_stay=False, step_cost=None,
              lead=0, trail=0):
    """Eq. 6 cell by cell, O(T' T w); ties to the smallest step. -> (D, back, C).

    step_cost (w + 2,): added per step 0 .. w + 1 (the slope prior).
    lead, trail: rows 1..lead may stay on column 0, the last `trail` rows on
    the last column, free of step cost (overhang)."""
    pay = np.zeros(w + 2) if step_cost is None else np.asarray(step_cost, float)
    n_video, n_ref = cost.shape
    big_d = np.full((n_video, n_ref), INF)
    back = np.full((n_video, n_ref), -1)
    for t in range(start_max + 1):
        big_d[0, t] = cost[0, t]
    for r in range(1, n_video):
        for t in range(n_ref):
            if not np.isfinite(cost[r, t]):
                continue
            best, arg = INF, -1
            for i in range(-1 if allow_stay else 0, w + 1):
                j = t - 1 - i
                if 0 <= j < n_ref and big_d[r - 1, j] + pay[i + 1] < best:
                    best, arg = big_d[r - 1, j] + pay[i + 1], j
            overhang = (t == 0 and r <= lead) or (t == n_ref - 1 and r >= n_video - trail)
            if overhang and big_d[r - 1, t] <= best:
                best, arg = big_d[r - 1, t], t
            if arg >= 0:
                big_d[r, t] = cost[r, t] + best
                back[r, t] = arg
    end_min = n_ref - 1 if end_min is None else end_min
    end = end_min + int(np.argmin(big_d[-1, end_min:]))
    path = [end]
    for r in range(n_video - 1, 0, -1):
        path.append(back[r, path[-1]])
    return big_d, back, np.array(path[::-1])


def naive_dtw_total(cost):
    n, m = cost.shape
    acc = np.full((n + 1, m + 1), INF)
    acc[0, 0] = 0.0
    for i in range(n):
        for j in range(m):
            acc[i + 1, j + 1] = cost[i, j] + min(acc[i, j], acc[i, j + 1], acc[i + 1, j])
    return acc[-1, -1]


def warp(n_video, start, end, wiggle=0.08, phase=0.3):
    """A smooth strictly increasing C_true from start to end."""
    u = np.linspace(0.0, 1.0, n_video)
    phi = u + wiggle * (np.sin(2 * np.pi * u + phase) - np.sin(phase)
                        - u * (np.sin(2 * np.pi + phase) - np.sin(phase))) / (2 * np.pi)
    c = np.rint(start + (end - start) * phi).astype(int)
    assert np.all(np.diff(c) >= 1)
    return c


def warp_cost(c_true, n_ref, rng, noise=0.4):
    t = np.arange(n_ref)
    return np.abs(t[None, :] - c_true[:, None]) + noise * rng.random((c_true.size, n_ref))


def cost_fn_of(matrix, calls=None):
    def fn(tv, tr):
        if calls is not None:
            calls.append((tv.copy(), tr.copy()))
        return matrix[tv, tr]
    return fn


# --------------------------------------------------------------------------
# hand-worked tiny cases

HAND = np.array([[0, 9, 9, 9, 9],
                 [9, 1, 5, 2, 9],
                 [9, 9, 9, 9, 0]], dtype=float)


def test_hand_3x5_window_2():
    # w = 2: C(1) may be 1, 2 or 3 -> the cheapest is 1 (cost 1), and 1 -> 4 is a step of 3 = w + 1
    big_d, back = tp.accumulate(HAND, w=2)
    np.testing.assert_array_equal(big_d[1], [INF, 1, 5, 2, INF])
    assert big_d[2, 4] == 1
    np.testing.assert_array_equal(tp.backtrack(big_d, back), [0, 1, 4])


def test_hand_3x5_window_1():
    # w = 1: steps of 1 or 2 only, so 0 -> C(1) -> 4 forces C(1) = 2 (cost 5)
    big_d, back = tp.accumulate(HAND, w=1)
    np.testing.assert_array_equal(big_d[1], [INF, 1, 5, INF, INF])
    assert big_d[2, 4] == 5
    np.testing.assert_array_equal(tp.backtrack(big_d, back), [0, 2, 4])


OPEN = np.array([[5, 0, 9, 9, 9],
                 [9, 9, 0, 9, 9],
                 [9, 9, 9, 0, 5]], dtype=float)


@pytest.mark.parametrize("start_max, end_min, expected, total", [
    (0, 4, [0, 2, 4], 10),      # closed: C(0) = 0 and C(L') = L cost 5 each
    (4, 4, [1, 2, 4], 5),       # open begin
    (0, 0, [0, 2, 3], 5),       # open end
    (4, 0, [1, 2, 3], 0),       # both open: the zero diagonal
])
def test_hand_3x5_open_ends(start_max, end_min, expected, total):
    big_d, back = tp.accumulate(OPEN, w=2, start_max=start_max)
    c = tp.backtrack(big_d, back, end_min=end_min)
    np.testing.assert_array_equal(c, expected)
    assert OPEN[np.arange(3), c].sum() == total


def test_hand_stay_when_video_is_longer():
    # 3 video frames, 2 reference frames: only possible with a step of 0
    cost = np.array([[0, 9], [1, 0], [9, 0]], dtype=float)
    big_d, back = tp.accumulate(cost, w=1)
    assert not np.isfinite(big_d[-1, -1])
    big_d, back = tp.accumulate(cost, w=1, allow_stay=True)
    np.testing.assert_array_equal(big_d, [[0, INF], [1, 0], [10, 0]])
    np.testing.assert_array_equal(tp.backtrack(big_d, back), [0, 1, 1])


def test_hand_band_mask():
    # L = 4, beta = 0.25 -> half-width 1 frame around the diagonal t = 2 t'
    expected = np.array([[1, 1, 0, 0, 0],
                         [0, 1, 1, 1, 0],
                         [0, 0, 0, 1, 1]], dtype=bool)
    np.testing.assert_array_equal(tp.band_mask(3, 5, beta=0.25), expected)


def test_band_cuts_the_path():
    # the cheap cell (1, 1) lies outside a band of half-width 0.5 around t = 2 t'
    band = tp.band_mask(3, 5, beta=0.125)
    assert not band[1, 1] and band[1, 2]
    big_d, back = tp.accumulate(HAND, w=2, band=band)
    np.testing.assert_array_equal(tp.backtrack(big_d, back), [0, 2, 4])


def test_hand_window_size():
    assert tp.window_size(3, 5, k=1) == 2           # k L / L' = 4 / 2
    assert tp.window_size(340, 2250, k=10) == math.ceil(10 * 2249 / 339)
    assert tp.window_size(101, 11, k=1) == 1        # never below 1
    # never past the reference: a step cannot be longer (k = 1e9 asked for 351 GB)
    assert tp.window_size(40, 448, k=1e9) == 447 == tp.window_size(40, 448, k=1e300)
    assert tp.window_size(3, 5, k=3) == 4 and tp.window_size(2, 5, k=1) == 4


def test_hand_dtw_3x3():
    # the zero cells (0,0) (1,0) (2,1) (2,2): many-to-one at the start, one-to-many at the end
    cost = np.array([[0, 5, 9],
                     [0, 5, 9],
                     [9, 0, 0]], dtype=float)
    c, path = tp.dtw(cost, return_path=True)
    np.testing.assert_array_equal(path, [[0, 0], [1, 0], [2, 1], [2, 2]])
    np.testing.assert_array_equal(c, [0, 0, 1])     # row 2: cells 1 and 2 tie at 0 -> the earliest


def test_hand_feature_cost():
    fv = np.array([[0.0, 0.0], [3.0, 4.0]])
    fr = np.array([[0.0, 0.0], [0.0, 1.0], [6.0, 8.0]])
    np.testing.assert_allclose(tp.feature_cost(fv, fr), [[0, 1, 10], [5, math.sqrt(18), 5]])


# --------------------------------------------------------------------------
# the fast DP against the oracle

@pytest.mark.parametrize("seed", range(6))
@pytest.mark.parametrize("mode", ["full", "band", "open", "stay"])
def test_accumulate_matches_naive(seed, mode):
    rng = np.random.default_rng(seed)
    n_video = int(rng.integers(2, 12))
    n_ref = int(rng.integers(n_video, 40)) if mode != "stay" else int(rng.integers(2, 12))
    w = int(rng.integers(0, 6))
    # integer costs make many ties, so the tie rule is checked too
    cost = rng.integers(0, 4, (n_video, n_ref)).astype(float) if seed % 2 else rng.random((n_video, n_ref))
    start_max, end_min, allow_stay = 0, None, mode == "stay"
    if mode in ("band", "open"):
        if mode == "open":
            start_max = int(rng.integers(0, n_ref))
            end_min = int(rng.integers(0, n_ref))
        band = tp.band_mask(n_video, n_ref, beta=float(rng.uniform(0.05, 0.5)),
                            start_max=start_max, end_min=end_min)
        cost = np.where(band, cost, INF)
    # with and without a slope prior (integer step costs keep the ties)
    step_cost = None if seed < 3 else rng.integers(0, 3, w + 2).astype(float)
    big_d, back = tp.accumulate(cost, w=w, start_max=start_max, allow_stay=allow_stay,
                                step_cost=step_cost)
    nd, nb, nc = naive_eq6(cost, w, start_max=start_max, end_min=end_min, allow_stay=allow_stay,
                           step_cost=step_cost)
    np.testing.assert_array_equal(big_d, nd)
    np.testing.assert_array_equal(back, nb)
    if np.isfinite(nd[-1, (end_min or n_ref - 1):]).any():
        np.testing.assert_array_equal(tp.backtrack(big_d, back, end_min=end_min), nc)
    else:
        with pytest.raises(SportsRegError):
            tp.backtrack(big_d, back, end_min=end_min)


@pytest.mark.parametrize("seed", range(3))
def test_correspondence_matches_naive_on_band(seed):
    rng = np.random.default_rng(100 + seed)
    n_video, n_ref = 15, 47
    matrix = rng.random((n_video, n_ref))
    for kwargs in ({}, {"open_begin": True}, {"open_end": True, "open_fraction": 0.5},
                   {"open_begin": True, "open_end": True, "open_fraction": 1.0}):
        res = tp.correspondence(cost_fn_of(matrix), n_video, n_ref, k=2, beta=0.3, **kwargs)
        reach = math.floor(kwargs.get("open_fraction", 1.0) * (n_ref - 1))
        start_max = reach if kwargs.get("open_begin") else 0
        end_min = n_ref - 1 - reach if kwargs.get("open_end") else n_ref - 1
        band = tp.band_mask(n_video, n_ref, beta=0.3, start_max=start_max, end_min=end_min)
        _, _, c = naive_eq6(np.where(band, matrix, INF), res.window,
                            start_max=start_max, end_min=end_min)
        np.testing.assert_array_equal(res.C, c)
        np.testing.assert_array_equal(res.band, band)
        assert res.total_cost == pytest.approx(matrix[np.arange(n_video), c].sum())
        assert res.mean_cost == pytest.approx(res.total_cost / n_video)
        assert (res.start, res.end) == (c[0], c[-1])


def test_slope_prior_matches_naive_and_scales_with_the_cost():
    rng = np.random.default_rng(7)
    n_video, n_ref = 14, 50
    matrix = rng.random((n_video, n_ref))
    for scale in (1.0, 250.0):
        res = tp.correspondence(cost_fn_of(scale * matrix), n_video, n_ref, k=2, beta=0.3,
                                slope_weight=0.5)
        band = tp.band_mask(n_video, n_ref, beta=0.3)
        typical = np.median(np.where(band, scale * matrix, INF).min(1))
        pay = tp.step_costs(res.window, (n_ref - 1) / (n_video - 1), 0.5 * typical)
        _, _, c = naive_eq6(np.where(band, scale * matrix, INF), res.window, step_cost=pay)
        np.testing.assert_array_equal(res.C, c)
        # the prior is relative to the cost's own level: the same path at any units
        if scale == 1.0:
            first = res.C
        else:
            np.testing.assert_array_equal(res.C, first)


@pytest.mark.parametrize("seed", range(8))
def test_overhang_matches_naive(seed):
    rng = np.random.default_rng(300 + seed)
    n_video, n_ref = int(rng.integers(4, 14)), int(rng.integers(14, 40))
    # integer costs: many ties, so the tie rule (a stay wins) is checked too
    matrix = rng.integers(0, 4, (n_video, n_ref)).astype(float)
    overhang = float(rng.choice([0.2, 0.5, 0.9]))
    kwargs = {"k": 2, "beta": 1.0, "overhang": overhang}
    if seed % 2:
        kwargs["slope_weight"] = 0.5
    res = tp.correspondence(cost_fn_of(matrix), n_video, n_ref, **kwargs)
    lead = math.floor(overhang * (n_video - 1) + 1e-9)
    pay = None
    if seed % 2:
        typical = np.median(matrix.min(1))
        slope = (n_ref - 1) / (n_video - 1 - lead)
        pay = tp.step_costs(res.window, slope, 0.5 * max(typical, 1e-12))
    _, _, c = naive_eq6(matrix, res.window, step_cost=pay, lead=lead, trail=lead)
    np.testing.assert_array_equal(res.C, c)
    assert res.overhang == (lead, lead)


def test_overhang_finds_the_frames_before_and_after_the_reference():
    # the performer stands 8 frames before the move starts and goes on
    # 12 frames after it ends; inside, a warp of 2-4 reference frames a frame
    n_ref = 120
    inner = warp(40, 0, n_ref - 1, wiggle=0.1)
    c_true = np.concatenate([np.zeros(8, int), inner, np.full(12, n_ref - 1)])
    n_video = c_true.size
    t = np.arange(n_ref)
    rng = np.random.default_rng(5)
    matrix = np.minimum(np.abs(t[None, :] - c_true[:, None]), 30.0) / 30.0 \
        + 0.05 * rng.random((n_video, n_ref))
    res = tp.correspondence(cost_fn_of(matrix), n_video, n_ref, beta=0.3, overhang=0.3)
    assert np.abs(res.C - c_true).max() <= 1
    # 7 frames before reference frame 0 is reached, 11 after the last (±1: noise)
    before, after = (~res.inside[:30]).sum(), (~res.inside[30:]).sum()
    assert abs(before - 7) <= 1 and abs(after - 11) <= 1
    assert res.inside[before:n_video - after].all()
    # without it every frame must be inside: the move is stretched over the clip
    plain = tp.correspondence(cost_fn_of(matrix), n_video, n_ref, beta=0.3)
    assert np.abs(plain.C - c_true).max() >= 10
    assert plain.inside.all()


def test_overhang_frames_need_no_reference_frame_of_their_own():
    # 60 video frames on 50 reference frames: with 5 frames allowed outside at each
    # end, the 50 inside match one to one, as stage 4 needs (C was allowed to stay,
    # with a warning, and stage 4 then refused the C stage 2 gave it)
    n_ref, n_video = 50, 60
    target = np.r_[np.zeros(5), np.arange(25), np.full(10, 24), np.arange(25, 50)]
    with warnings.catch_warnings():
        warnings.simplefilter("error", SportsRegWarning)
        res = tp.correspondence(lambda tv, tr: np.abs(tr - target[tv]), n_video, n_ref,
                                overhang=0.1)
    assert np.all(np.diff(res.C[res.inside]) >= 1)
    pipeline.check_clip_length(n_video, types.SimpleNamespace(n_frames=n_ref, fps=120.0),
                               30.0, overhang=0.1)   # the pipeline lets such a clip through


def test_slope_prior_keeps_the_rate_where_the_cost_cannot_tell():
    # reference frames 0..59 look alike (a golfer at address), then the move;
    # the video holds the still part for 20 frames, then moves at 3 frames a frame
    n_ref, n_video = 150, 50
    c_true = np.concatenate([np.rint(np.linspace(0, 57, 20)), 60 + 3 * np.arange(30)])
    c_true[-1] = n_ref - 1
    t = np.arange(n_ref)
    matrix = np.minimum(np.abs(t[None, :] - c_true[:, None]), 20.0) / 20.0
    matrix[:20, :60] = 0.0                       # still: every pairing costs the same
    plain = tp.correspondence(cost_fn_of(matrix), n_video, n_ref, k=10, beta=0.5)
    prior = tp.correspondence(cost_fn_of(matrix), n_video, n_ref, k=10, beta=0.5,
                              slope_weight=0.1)
    still = slice(0, 20)
    # eq. 6 alone creeps through the still part a frame at a time and jumps
    assert np.abs(plain.C[still] - c_true[still]).mean() > 15
    assert np.diff(plain.C).max() > 20
    # the prior walks through it at the clip's rate, and the moving part still fits
    assert np.abs(prior.C[still] - c_true[still]).mean() < 8
    np.testing.assert_array_equal(prior.C[25:], c_true[25:])


@pytest.mark.parametrize("seed", range(3))
def test_sliding_min_matches_brute_force(seed):
    rng = np.random.default_rng(seed)
    x = rng.integers(0, 5, 60).astype(float)
    x[rng.random(60) < 0.2] = INF
    for width in (1, 2, 3, 7, 60, 100):
        vals, idx = tp._sliding_min(x, width)
        for e in range(x.size):
            seg = x[max(0, e - width + 1):e + 1]
            assert vals[e] == seg.min()
            if np.isfinite(vals[e]):
                latest = max(0, e - width + 1) + seg.size - 1 - int(np.argmin(seg[::-1]))
                assert idx[e] == latest


@pytest.mark.parametrize("stay", [0, 1])
def test_window_min_with_steps_matches_brute_force(stay):
    rng = np.random.default_rng(stay)
    for n in (1, 2, 5, 40):
        x = rng.integers(0, 5, n).astype(float)
        x[rng.random(n) < 0.2] = INF
        for w in (0, 1, 3, 60):
            pay = rng.integers(0, 3, w + 2).astype(float)
            vals, idx = tp._window_min_with_steps(x, pay, stay)
            for e in range(n):
                best, arg = INF, None
                for step in range(1 - stay, w + 2):      # smallest step first: ties to it
                    j = e - (step - 1 + stay)
                    if j >= 0 and x[j] + pay[step] < best:
                        best, arg = x[j] + pay[step], j
                assert vals[e] == best
                if arg is not None:
                    assert idx[e] == arg


def test_dtw_total_matches_naive():
    rng = np.random.default_rng(7)
    for shape in ((1, 1), (1, 6), (6, 1), (9, 14), (14, 9)):
        cost = rng.random(shape)
        c, path = tp.dtw(cost, return_path=True)
        assert cost[path[:, 0], path[:, 1]].sum() == pytest.approx(naive_dtw_total(cost))
        steps = np.diff(path, axis=0)
        assert {tuple(s) for s in steps} <= {(0, 1), (1, 0), (1, 1)}
        assert tuple(path[0]) == (0, 0) and tuple(path[-1]) == (shape[0] - 1, shape[1] - 1)
        assert c.shape == (shape[0],) and np.all(np.diff(c) >= 0)


# --------------------------------------------------------------------------
# round trips with known ground truth

def test_recovers_known_warp_closed():
    rng = np.random.default_rng(1)
    n_video, n_ref = 120, 400
    c_true = warp(n_video, 0, n_ref - 1)
    matrix = warp_cost(c_true, n_ref, rng)
    res = tp.correspondence(cost_fn_of(matrix), n_video, n_ref)
    np.testing.assert_array_equal(res.C, c_true)
    assert res.mean_cost == pytest.approx(matrix[np.arange(n_video), c_true].mean())
    assert np.all(res.band[np.arange(n_video), c_true])


def test_recovers_clip_inside_reference_open_ends():
    rng = np.random.default_rng(2)
    n_video, n_ref, start, end = 100, 400, 60, 330
    c_true = warp(n_video, start, end, wiggle=0.1)
    matrix = warp_cost(c_true, n_ref, rng)
    res = tp.correspondence(cost_fn_of(matrix), n_video, n_ref, open_begin=True, open_end=True)
    np.testing.assert_array_equal(res.C, c_true)
    assert (res.start, res.end) == (start, end)
    closed = tp.correspondence(cost_fn_of(matrix), n_video, n_ref)
    assert (closed.start, closed.end) == (0, n_ref - 1)
    assert closed.mean_cost > res.mean_cost + 1


def test_open_begin_only_keeps_the_end():
    rng = np.random.default_rng(3)
    c_true = warp(80, 40, 299)
    matrix = warp_cost(c_true, 300, rng)
    res = tp.correspondence(cost_fn_of(matrix), 80, 300, open_begin=True)
    np.testing.assert_array_equal(res.C, c_true)
    res = tp.correspondence(cost_fn_of(matrix), 80, 300, open_end=True)
    assert res.start == 0                       # begin stays closed


def test_start_outside_open_fraction_is_not_reached():
    rng = np.random.default_rng(4)
    c_true = warp(60, 150, 299)                 # starts at half the reference
    matrix = warp_cost(c_true, 300, rng)
    res = tp.correspondence(cost_fn_of(matrix), 60, 300, open_begin=True, open_fraction=0.25)
    assert res.start <= math.floor(0.25 * 299)
    res = tp.correspondence(cost_fn_of(matrix), 60, 300, open_begin=True, open_fraction=1.0)
    np.testing.assert_array_equal(res.C, c_true)


def test_slope_prior_with_both_ends_open_anywhere_expects_a_real_rate():
    # both ends free over the whole reference: the prior's rate is halfway
    # between the shortest coverage the ends allow (none) and the longest (L),
    # not 0, so where the cost cannot tell frames apart C keeps moving evenly
    # instead of creeping a frame at a time and then jumping
    rng = np.random.default_rng(9)
    c_true = warp(60, 100, 220, wiggle=0.0)
    matrix = warp_cost(c_true, 300, rng)
    matrix[10:50] = 1.0                          # frames 10..49: no information
    res = tp.correspondence(cost_fn_of(matrix), 60, 300, open_begin=True, open_end=True,
                            open_fraction=1.0, slope_weight=0.1)
    assert (res.start, res.end) == (100, 220)
    steps = np.diff(res.C[9:51])
    assert steps.max() - steps.min() <= 1, steps


def test_slope_prior_expects_the_rate_it_is_given_and_correspondence_reports_it():
    # the clip covers reference frames 100..220 (2.03 a frame) and its last 20
    # frames tell nothing: with an open end, C goes on there at the rate the
    # prior expects. The ends alone suggest 2.53 (half the reference over the
    # clip), which overshoots the end; the rate a pass measured does not.
    rng = np.random.default_rng(4)
    c_true = warp(60, 100, 220, wiggle=0.0)
    matrix = warp_cost(c_true, 300, rng)
    matrix[40:] = 1.0
    kwargs = dict(open_begin=True, open_end=True, slope_weight=0.2)
    guessed = tp.correspondence(cost_fn_of(matrix), 60, 300, **kwargs)
    told = tp.correspondence(cost_fn_of(matrix), 60, 300, rate=120 / 59, **kwargs)
    np.testing.assert_array_equal(told.C[:40], guessed.C[:40])
    assert abs(told.end - 220) <= 2, told.end
    assert guessed.end - 220 >= 10, guessed.end
    assert told.rate == pytest.approx((told.end - told.start) / 59)
    # the frames held at an end (overhang) are not part of the rate
    held = tp.correspondence(cost_fn_of(warp_cost(np.r_[[0] * 5, c_true - 100], 300, rng)),
                             65, 300, overhang=0.2, open_end=True)
    first = int(np.argmax(held.inside))
    assert first >= 4
    assert held.rate == pytest.approx((held.end - held.C[first]) / (64 - first))


def test_recovers_warp_with_stays_when_video_is_longer():
    rng = np.random.default_rng(5)
    n_video, n_ref = 90, 40
    c_true = np.rint(np.linspace(0, n_ref - 1, n_video) ** 1.0).astype(int)
    matrix = warp_cost(c_true, n_ref, rng)
    with pytest.warns(SportsRegWarning, match="allow_stay"):
        res = tp.correspondence(cost_fn_of(matrix), n_video, n_ref)
    assert res.allow_stay
    np.testing.assert_array_equal(res.C, c_true)


def test_cost_fn_called_on_band_cells_only_in_batches():
    n_video, n_ref = 30, 200
    calls = []
    matrix = np.random.default_rng(6).random((n_video, n_ref))
    res = tp.correspondence(cost_fn_of(matrix, calls), n_video, n_ref, batch_size=500)
    cells = np.concatenate([np.stack(c, axis=1) for c in calls])
    expected = np.argwhere(res.band)
    np.testing.assert_array_equal(cells, expected)         # each band cell once, row-major
    assert len(calls) == math.ceil(len(expected) / 500)
    assert res.band.sum() < 0.5 * res.band.size
    assert np.all(np.isinf(res.cost[~res.band]))
    np.testing.assert_array_equal(res.cost[res.band], matrix[res.band])


def test_dtw_recovers_one_to_many_warp():
    rng = np.random.default_rng(8)
    # steps of 0 or 1 only: the zero-cost cells then form a DTW path
    steps = np.zeros(69, dtype=int)
    steps[rng.choice(69, 49, replace=False)] = 1
    c_true = np.concatenate([[0], np.cumsum(steps)])
    matrix = warp_cost(c_true, 50, rng, noise=0.0)
    c = tp.dtw(matrix)
    np.testing.assert_array_equal(c, c_true)


def test_dtw_on_features_recovers_time_warp():
    rng = np.random.default_rng(9)
    ref = np.cumsum(rng.normal(size=(200, 3)), axis=0)
    c_true = warp(70, 0, 199)
    video = ref[c_true] + 0.01 * rng.normal(size=(70, 3))
    c = tp.dtw(tp.feature_cost(video, ref))
    assert np.abs(c - c_true).max() <= 1


def test_result_is_frozen_and_read_only():
    res = tp.correspondence(lambda a, b: np.abs(b - 2 * a).astype(float), 10, 19)
    with pytest.raises(AttributeError):
        res.C = None
    with pytest.raises(ValueError):
        res.C[0] = 3
    assert (res.n_video, res.n_ref) == (10, 19)


def test_result_validation():
    ok = tp.correspondence(lambda a, b: np.abs(b - 2 * a).astype(float), 10, 19)
    fields = dict(C=ok.C, frame_cost=ok.frame_cost, total_cost=ok.total_cost,
                  mean_cost=ok.mean_cost, start=ok.start, end=ok.end, window=ok.window,
                  allow_stay=False, n_ref=ok.n_ref, band_span=ok.band_span,
                  band_cost=ok.band_cost)
    tp.Correspondence(**fields)
    bad_c = ok.C.copy()
    bad_c[3] = bad_c[2]                                     # a stay without allow_stay
    with pytest.raises(ValueError, match="temporal order"):
        tp.Correspondence(**{**fields, "C": bad_c, "end": bad_c[-1]})
    with pytest.raises(ValueError, match="start"):
        tp.Correspondence(**{**fields, "start": 1})
    with pytest.raises(ValueError, match="band_cost"):
        tp.Correspondence(**{**fields, "band_cost": ok.band_cost[:-1]})
    narrow = ok.band_span.copy()
    narrow[4] = ok.C[4] + 1, ok.C[4] + 1
    with pytest.raises(ValueError, match="band"):
        tp.Correspondence(**{**fields, "band_span": narrow})


# --------------------------------------------------------------------------
# band geometry

def test_band_open_ends_holds_every_allowed_line():
    n_video, n_ref, start_max, end_min = 25, 120, 30, 80
    band = tp.band_mask(n_video, n_ref, beta=0.05, start_max=start_max, end_min=end_min)
    u = np.arange(n_video) / (n_video - 1)
    for s in (0, 10, start_max):
        for e in (end_min, 100, n_ref - 1):
            line = np.rint(s + (e - s) * u).astype(int)
            assert band[np.arange(n_video), line].all()
    closed = tp.band_mask(n_video, n_ref, beta=0.05)
    assert np.all(band >= closed) and band.sum() > closed.sum()


def test_band_full_at_beta_one():
    assert tp.band_mask(7, 30, beta=1.0).all()
    assert tp.band_mask(7, 30, beta=0.01, start_max=29, end_min=0).sum() > 0.5 * 7 * 30


@pytest.mark.parametrize("n_video, n_ref", [(100, 300), (339, 2250), (51, 250), (40, 41)])
def test_smallest_promised_beta_is_feasible(n_video, n_ref):
    # the error message promises beta >= 0.5 / L always works
    beta = 0.5 / (n_ref - 1)
    res = tp.correspondence(lambda a, b: np.zeros(a.size), n_video, n_ref, beta=beta, k=1)
    assert np.all(np.diff(res.C) >= 1)


# --------------------------------------------------------------------------
# complexity

def test_accumulate_work_is_band_plus_window_per_row(monkeypatch):
    seen = []
    real = tp._sliding_min

    def counting(x, width):
        seen.append(x.size)
        return real(x, width)

    monkeypatch.setattr(tp, "_sliding_min", counting)
    n_video, n_ref, w = 200, 3000, 20
    band = tp.band_mask(n_video, n_ref, beta=40 / (n_ref - 1))
    tp.accumulate(np.zeros((n_video, n_ref)), w=w, band=band)
    widest = band.sum(axis=1).max()
    assert len(seen) == n_video - 1
    assert max(seen) <= widest + w + 1              # never the whole row of 3000
    assert sum(seen) <= (n_video - 1) * (widest + w + 1)


def _best_time(fn, repeat=3):
    best = INF
    for _ in range(repeat):
        t0 = time.perf_counter()
        fn()
        best = min(best, time.perf_counter() - t0)
    return best


def test_time_linear_in_video_at_fixed_band_and_window():
    # T = 4 T', band half-width 60 frames, w = 13: the band grows like T', the matrix like T'^2
    def cheap(a, b):
        return np.abs(b - 4.0 * a) * 0.01 + ((7 * a + 13 * b) % 17) * 0.001

    def run(n_video):
        n_ref = 4 * n_video
        return _best_time(lambda: tp.correspondence(cheap, n_video, n_ref, k=3,
                                                    beta=60 / (n_ref - 1)), repeat=2)

    t_short, t_long = run(250), run(2000)
    assert t_long < 16 * t_short                    # 8x the frames: ~8x, not the ~64x of T' x T


def test_accumulate_time_flat_in_window():
    rng = np.random.default_rng(10)
    n_video, n_ref = 300, 2000
    band = tp.band_mask(n_video, n_ref, beta=50 / (n_ref - 1))
    cost = np.where(band, rng.random((n_video, n_ref)), INF)
    t_narrow = _best_time(lambda: tp.accumulate(cost, w=8))
    t_wide = _best_time(lambda: tp.accumulate(cost, w=400))
    assert t_wide < 4 * t_narrow                    # a loop over the window would be ~50x


# --------------------------------------------------------------------------
# rigid transform by sampling

def bowl(opt, scale=(20.0, 20.0, 0.2, 30.0)):
    opt, scale = np.asarray(opt), np.asarray(scale)

    def score(p):
        return (((p - opt) / scale) ** 2).sum(axis=-1)
    return score


def test_sample_rigid_recovers_known_optimum():
    opt = np.array([6.5, -4.2, math.log(1.1), 12.0])
    params, score = tp.sample_rigid(bowl(opt), rng=0)
    assert np.all(np.abs(params - opt) <= [1.0, 1.0, 0.02, 1.5])     # 5 % of the bowl's scale
    assert score == pytest.approx(bowl(opt)(params))
    assert score < 0.01


def test_sample_rigid_finds_deeper_far_basin():
    # a shallower basin at the identity (where the search starts) and a deeper one far off
    near, far = np.zeros(4), np.array([-15.0, 12.0, math.log(0.85), -25.0])
    width = (10.0, 10.0, 0.15, 15.0)

    def score(p):
        return np.minimum(bowl(near, width)(p) + 0.5, bowl(far, width)(p))
    found = 0
    for seed in range(20):
        params, value = tp.sample_rigid(score, rng=seed)
        found += value < 0.05 and np.all(np.abs(params - far) <= [3.0, 3.0, 0.05, 4.0])
    assert found >= 18


def test_sample_rigid_deterministic_given_rng():
    f = bowl([3.0, 2.0, 0.05, -7.0])
    a = tp.sample_rigid(f, rng=42)
    b = tp.sample_rigid(f, rng=np.random.default_rng(42))
    np.testing.assert_array_equal(a[0], b[0])
    assert a[1] == b[1]
    c = tp.sample_rigid(f, rng=43)
    assert not np.array_equal(a[0], c[0])


def test_sample_rigid_stays_in_box():
    params, _ = tp.sample_rigid(bowl([50.0, 0.0, 0.0, 0.0]), rng=3, translation_px=20.0,
                                scale_range=(0.9, 1.1), yaw_deg=10.0)
    assert params[0] == pytest.approx(20.0, abs=0.5)
    assert abs(params[1]) <= 20 and math.log(0.9) <= params[2] <= math.log(1.1)
    assert abs(params[3]) <= 10


def test_sample_rigid_identity_is_a_sample():
    # a spike at the identity only: the coarse round holds it, so it is found
    def spike(p):
        return np.where(np.all(p == 0, axis=-1), 0.0, 1.0)
    params, value = tp.sample_rigid(spike, rng=5, rounds=1)
    np.testing.assert_array_equal(params, 0.0)
    assert value == 0.0


def test_sample_rigid_batch_solves_each_problem():
    opts = np.array([[5.0, -3.0, 0.1, 10.0], [-8.0, 6.0, -0.1, -20.0], [0.0, 0.0, 0.0, 0.0]])
    scale = np.array([20.0, 20.0, 0.2, 30.0])
    seen = []

    def score(p):
        seen.append(p.shape)
        return (((p - opts[:, None]) / scale) ** 2).sum(axis=-1)
    params, values = tp.sample_rigid(score, rng=0, batch=3, n=200)
    assert params.shape == (3, 4) and values.shape == (3,)
    assert all(s == (3, 200, 4) for s in seen)
    assert np.all(np.abs(params - opts) <= [0.6, 0.6, 0.012, 1.0])


# --------------------------------------------------------------------------
# C and T_t' together

def rigid_world(n_video=40, n_ref=150):
    """A score whose best cell is (t', C_true(t')) moved by P_true(t'), like d_S."""
    c_true = warp(n_video, 0, n_ref - 1)
    p_true = np.column_stack([np.linspace(-8, 8, n_video), 4 * np.sin(np.arange(n_video) / 6),
                              np.full(n_video, math.log(1.08)), np.linspace(10, -10, n_video)])
    scale = np.array([10.0, 10.0, 0.1, 15.0])
    calls = []

    def score(tv, tr, params):
        calls.append(tv.size)
        mismatch = (((params - p_true[tv]) / scale) ** 2).sum(axis=-1)
        noise = ((7 * tv + 13 * tr) % 17) / 1700         # fixed per cell, < 0.01
        return mismatch + 0.05 * np.abs(tr - c_true[tv]) + noise
    return score, c_true, p_true, calls


def test_correspondence_rigid_recovers_warp_and_transforms():
    score, c_true, p_true, calls = rigid_world()
    res = tp.correspondence_rigid(score, 40, 150, rng=0)
    np.testing.assert_array_equal(res.C, c_true)
    assert res.rigid.shape == (40, 4)
    assert np.all(np.abs(res.rigid - p_true) <= [1.5, 1.5, 0.015, 2.0])
    # per iteration: the band in batches, then each sampling round (40 frames x 300) in one call
    assert max(calls) <= 65536
    assert len(calls) == 2 * (math.ceil(res.band_cost.size / 65536) + 4)


def test_correspondence_rigid_respects_batch_size():
    score, c_true, _, calls = rigid_world()
    res = tp.correspondence_rigid(score, 40, 150, rng=0, iterations=1, batch_size=1000,
                                  sampling={"n": 50, "rounds": 2})
    assert max(calls) <= 1000
    assert len(calls) == math.ceil(res.band_cost.size / 1000) + 2 * math.ceil(40 * 50 / 1000)


def test_correspondence_rigid_deterministic_and_options_pass_through():
    score, c_true, _, _ = rigid_world()
    a = tp.correspondence_rigid(score, 40, 150, rng=3, iterations=1, beta=0.3,
                                sampling={"n": 100, "rounds": 3})
    b = tp.correspondence_rigid(score, 40, 150, rng=3, iterations=1, beta=0.3,
                                sampling={"n": 100, "rounds": 3})
    np.testing.assert_array_equal(a.rigid, b.rigid)
    assert a.band.sum() == tp.band_mask(40, 150, beta=0.3).sum()
    with pytest.raises(InputError, match="sampling.*bogus"):
        tp.correspondence_rigid(score, 40, 150, sampling={"bogus": 1})
    with pytest.raises(InputError, match="iterations"):
        tp.correspondence_rigid(score, 40, 150, iterations=0)
    with pytest.raises(InputError, match="score_fn must return"):
        tp.correspondence_rigid(lambda tv, tr, p: np.zeros(tv.size) if p.ndim == 2 and
                                np.all(p == 0) else np.zeros(2), 40, 150)


# --------------------------------------------------------------------------
# bad input

def zero_cost(a, b):
    return np.zeros(a.size)


@pytest.mark.parametrize("kwargs, name", [
    ({"k": float("nan")}, "k"),
    ({"k": 0.5}, "k"),
    ({"k": "ten"}, "k"),
    ({"beta": 0.0}, "beta"),
    ({"beta": -0.2}, "beta"),
    ({"beta": float("nan")}, "beta"),
    ({"beta": float("inf")}, "beta"),
    ({"open_fraction": 0.0, "open_begin": True}, "open_fraction"),
    ({"open_fraction": 1.5}, "open_fraction"),
    ({"open_fraction": float("nan")}, "open_fraction"),
    ({"batch_size": 0}, "batch_size"),
    ({"open_begin": 0.3}, "open_begin.*open_fraction"),
    ({"open_end": "yes"}, "open_end"),
    ({"slope_weight": -0.1}, "slope_weight"),
    ({"slope_weight": float("nan")}, "slope_weight"),
    ({"slope_weight": 0.1, "rate": 0.0}, "rate"),
    ({"slope_weight": 0.1, "rate": float("nan")}, "rate"),
    ({"overhang": 1.0}, "overhang"),
    ({"overhang": -0.1}, "overhang"),
])
def test_bad_parameters(kwargs, name):
    with pytest.raises(InputError, match=name):
        tp.correspondence(zero_cost, 20, 60, **kwargs)


@pytest.mark.parametrize("n_video, n_ref, name", [
    (1, 60, "n_video"), (0, 60, "n_video"), (2.5, 60, "n_video"), (True, 60, "n_video"),
    (20, 1, "n_ref"), (20, float("nan"), "n_ref"),
])
def test_bad_frame_counts(n_video, n_ref, name):
    with pytest.raises(InputError, match=name):
        tp.correspondence(zero_cost, n_video, n_ref)


def test_impossible_band_names_beta():
    with pytest.raises(InputError, match=r"beta=.*video longer than the band allows"):
        tp.correspondence(zero_cost, 100, 300, beta=1e-4)


def test_impossible_band_before_any_cost():
    calls = []
    with pytest.raises(InputError, match="beta"):
        tp.correspondence(cost_fn_of(np.zeros((100, 300)), calls), 100, 300, beta=1e-4)
    assert calls == []


def test_video_longer_than_reference_without_stay():
    with pytest.raises(InputError, match="allow_stay"):
        tp.correspondence(zero_cost, 50, 30, allow_stay=False)


def test_bad_cost_fn_output():
    def nan_at(a, b):
        d = np.zeros(a.size)
        d[(a == 3) & (b == 5)] = np.nan
        return d
    with pytest.raises(InputError, match="video frame 3, reference frame 5"):
        tp.correspondence(nan_at, 20, 60)
    with pytest.raises(InputError, match="cost_fn must return"):
        tp.correspondence(lambda a, b: np.zeros(3), 20, 60)
    with pytest.raises(InputError, match="cost_fn"):
        tp.correspondence("not callable", 20, 60)


def test_infinite_costs_everywhere_is_no_answer():
    with pytest.raises(SportsRegError, match="infinite"):
        tp.correspondence(lambda a, b: np.full(a.size, INF), 20, 60)


def test_bad_accumulate_input():
    with pytest.raises(InputError, match="video frame 1, reference frame 2"):
        nan_cell = np.zeros((3, 5))
        nan_cell[1, 2] = np.nan
        tp.accumulate(nan_cell, w=2)
    with pytest.raises(InputError, match="w"):
        tp.accumulate(HAND, w=-1)
    with pytest.raises(InputError, match="band"):
        tp.accumulate(HAND, w=1, band=np.ones((3, 4), bool))
    with pytest.raises(InputError, match="start_max"):
        tp.accumulate(HAND, w=1, start_max=5)
    with pytest.raises(InputError, match="cost"):
        tp.accumulate(np.zeros(5), w=1)
    with pytest.raises(InputError, match="step_cost must be 3 finite"):
        tp.accumulate(HAND, w=1, step_cost=[0.0, 1.0])
    with pytest.raises(InputError, match="step_cost"):
        tp.accumulate(HAND, w=1, step_cost=[0.0, np.nan, 1.0])
    big_d, back = tp.accumulate(HAND, w=1)
    with pytest.raises(InputError, match="end_min"):
        tp.backtrack(big_d, back, end_min=5)


def test_bad_band_mask_input():
    with pytest.raises(InputError, match="beta"):
        tp.band_mask(10, 20, beta=0)
    with pytest.raises(InputError, match="start_max"):
        tp.band_mask(10, 20, start_max=20)
    with pytest.raises(InputError, match="end_min"):
        tp.band_mask(10, 20, end_min=-1)
    with pytest.raises(InputError, match="n_video"):
        tp.band_mask(1, 20)


@pytest.mark.parametrize("kwargs, name", [
    ({"n": 1}, "n"),
    ({"rounds": 0}, "rounds"),
    ({"elite_fraction": 0.0}, "elite_fraction"),
    ({"translation_px": float("nan")}, "translation_px"),
    ({"translation_px": -1.0}, "translation_px"),
    ({"scale_range": (1.2, 0.8)}, "scale_range"),
    ({"scale_range": (0.0, 1.0)}, "scale_range"),
    ({"yaw_deg": float("nan")}, "yaw_deg"),
    ({"batch": 0}, "batch"),
])
def test_bad_sample_rigid_input(kwargs, name):
    with pytest.raises(InputError, match=name):
        tp.sample_rigid(bowl(np.zeros(4)), rng=0, **kwargs)


def test_bad_score_fn_output():
    with pytest.raises(InputError, match="score_fn"):
        tp.sample_rigid(lambda p: np.zeros(3), rng=0)
    with pytest.raises(InputError, match="NaN"):
        tp.sample_rigid(lambda p: np.full(p.shape[0], np.nan), rng=0)


def test_bad_baseline_input():
    with pytest.raises(InputError, match="feat_ref"):
        tp.feature_cost(np.zeros((4, 3)), np.zeros((5, 2)))
    with pytest.raises(InputError, match="feat_video.*frame 2"):
        tp.feature_cost(np.array([[0.0], [1.0], [np.nan]]), np.zeros((5, 1)))
    with pytest.raises(InputError, match="cost"):
        tp.dtw(np.array([[0.0, np.nan]]))
