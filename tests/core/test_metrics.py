"""Tests of core.metrics: every measure on tiny cases worked by hand, and bad input."""

import math

import numpy as np
import pytest

from sportsreg.core import metrics as mt
from sportsreg.core.errors import InputError


def test_summary_by_hand():
    s = mt.summary([2.0, 4.0, 4.0, 4.0, 5.0, 5.0, 7.0, 9.0])
    assert s == {"mean": 5.0, "min": 2.0, "max": 9.0, "sd": 2.0, "n": 8}


def test_summary_bad_input():
    with pytest.raises(InputError, match="empty"):
        mt.summary([])
    with pytest.raises(InputError, match="not finite at index"):
        mt.summary([1.0, np.nan])


def test_mean_part_error_and_part_subset():
    e = np.array([[[0.0, 10.0, 20.0]], [[3.0, 3.0, 9.0]]])   # (2, 1, 3)
    np.testing.assert_allclose(mt.mean_part_error(e), [[10.0], [5.0]])
    np.testing.assert_allclose(mt.mean_part_error(e, [0, 2]), [[10.0], [6.0]])
    with pytest.raises(InputError, match="no parts"):
        mt.mean_part_error(e, [])


def test_best_candidate_error_by_hand():
    # frame 0: candidate means 10, 4, 1 (but candidate 2 is invalid) -> 4 at k=1
    # frame 1: candidate means 6, 6, 2 -> 2 at k=2
    e = np.array([[[10, 10], [2, 6], [1, 1]],
                  [[6, 6], [0, 12], [1, 3]]], dtype=float)
    valid = np.array([[True, True, False], [True, True, True]])
    err, best = mt.best_candidate_error(e, valid)
    np.testing.assert_allclose(err, [4.0, 2.0])
    assert best.tolist() == [1, 2]
    # without the mask the invalid one wins frame 0
    err, best = mt.best_candidate_error(e)
    assert best.tolist() == [2, 2] and err[0] == 1.0


def test_best_candidate_error_ignores_nan_of_invalid_candidates():
    e = np.array([[[np.nan, np.nan], [4.0, 2.0]]])
    err, best = mt.best_candidate_error(e, [[False, True]])
    assert err.tolist() == [3.0] and best.tolist() == [1]
    with pytest.raises(InputError, match="candidate 0 of video frame 0"):
        mt.best_candidate_error(e, [[True, True]])


def test_best_candidate_error_bad_input():
    with pytest.raises(InputError, match="no valid candidate"):
        mt.best_candidate_error(np.zeros((2, 2, 3)), [[True, False], [False, False]])
    with pytest.raises(InputError, match=r"\(T', K, P\)"):
        mt.best_candidate_error(np.zeros((2, 3)))
    with pytest.raises(InputError, match="valid must be"):
        mt.best_candidate_error(np.zeros((2, 2, 3)), np.ones((2, 3), bool))


def test_pearson_by_hand():
    assert mt.pearson([1, 2, 3], [2, 4, 6]) == pytest.approx(1.0)
    assert mt.pearson([1, 2, 3], [3, 2, 1]) == pytest.approx(-1.0)
    # a = (-1, 0, 1), b = (1, -2, 1) centred: sum ab = 0 -> 0
    assert mt.pearson([1, 2, 3], [2, -1, 2]) == pytest.approx(0.0)
    # (1,2,3,4) vs (1,3,2,4): sum ab = 4, sqrt(5 * 5) = 5 -> 0.8
    assert mt.pearson([1, 2, 3, 4], [1, 3, 2, 4]) == pytest.approx(0.8)
    assert math.isnan(mt.pearson([1, 1, 1], [1, 2, 3]))
    assert math.isnan(mt.pearson([1.0], [2.0]))
    with pytest.raises(InputError, match="length"):
        mt.pearson([1, 2], [1, 2, 3])


def test_error_agreement_by_hand():
    a = mt.error_agreement([10.0, 12.0, 14.0], [9.0, 13.0, 12.0])
    assert a["mad"] == pytest.approx((1 + 1 + 2) / 3)
    assert a["bias"] == pytest.approx((1 - 1 + 2) / 3)
    # centred (-2, 0, 2) and (-2.33, 1.67, 0.67): r = 3 / sqrt(8 * 8.667)
    assert a["pearson"] == pytest.approx(6.0 / math.sqrt(8.0 * (26.0 / 3.0)))
    with pytest.raises(InputError, match="frames"):
        mt.error_agreement([1.0, 2.0], [1.0])


def test_pixel_and_group_errors_by_hand():
    est = np.array([[[0.0, 0.0], [3.0, 4.0], [1.0, 1.0]],
                    [[0.0, 1.0], [6.0, 8.0], [1.0, 1.0]]])
    true = np.zeros_like(est)
    true[:, 2] = [1.0, 1.0]
    d = mt.pixel_errors(est, true)
    np.testing.assert_allclose(d, [[0, 5, 0], [1, 10, 0]])
    g = mt.group_errors(d, {"a": [0], "b": [1, 2]})
    assert g["a"] == {"mean": 0.5, "sd": 0.5}
    assert g["b"]["mean"] == pytest.approx(15 / 4)
    assert g["all"]["mean"] == pytest.approx(16 / 6)
    with pytest.raises(InputError, match="empty"):
        mt.group_errors(d, {"none": []})
    with pytest.raises(InputError, match="outside"):
        mt.group_errors(d, {"x": [3]})
    with pytest.raises(InputError, match="must both be"):
        mt.pixel_errors(est, true[:, :2])


def test_placement_split_tells_a_shifted_body_from_a_bent_one():
    rng = np.random.default_rng(3)
    true = rng.uniform(0, 100, (4, 6, 2))
    # the whole body moved: all placement, no posture
    place, pose = mt.placement_split(true + [3.0, -4.0], true)
    np.testing.assert_allclose(place, 5.0)
    np.testing.assert_allclose(pose, 0.0, atol=1e-9)
    # the body turned in the image about its joints' mean: no placement, all posture
    c = true.mean(axis=1, keepdims=True)
    turn = np.array([[0.0, -1.0], [1.0, 0.0]])
    turned = c + (true - c) @ turn.T
    place, pose = mt.placement_split(turned, true)
    np.testing.assert_allclose(place, 0.0, atol=1e-9)
    np.testing.assert_allclose(pose, mt.pixel_errors(turned, true))
    # one joint off by (6, 0) among three: the mean moves by 2, that joint is 4 off
    est = np.zeros((1, 3, 2))
    est[0, 0] = [6.0, 0.0]
    place, pose = mt.placement_split(est, np.zeros_like(est))
    np.testing.assert_allclose(place, [2.0])
    np.testing.assert_allclose(pose, [[4.0, 2.0, 2.0]])
    with pytest.raises(InputError, match="must both be"):
        mt.placement_split(est, np.zeros((1, 2, 2)))


def test_correspondence_error_by_hand():
    c = mt.correspondence_error([0, 4, 9, 12], [0.0, 4.5, 8.0, 12.0])
    assert c["mean"] == pytest.approx(1.5 / 4)
    assert c["max"] == 1.0
    np.testing.assert_allclose(c["per_frame"], [0, 0.5, 1, 0])
    assert c["frames"] == 4
    with pytest.raises(InputError, match="agree"):
        mt.correspondence_error([0, 1], [0.0])


def test_correspondence_error_on_chosen_frames():
    c = mt.correspondence_error([0, 4, 9, 12], [0.0, 4.5, 8.0, 12.0],
                                [False, True, True, False])
    assert c["mean"] == pytest.approx(0.75) and c["max"] == 1.0 and c["frames"] == 2
    none = mt.correspondence_error([0, 4], [1.0, 4.0], [False, False])
    assert none["frames"] == 0 and math.isnan(none["mean"])
    with pytest.raises(InputError, match="frames must be"):
        mt.correspondence_error([0, 4], [1.0, 4.0], [True])


def test_match_boundaries_equal_counts_pairs_in_order():
    p = mt.match_boundaries([0, 10, 30], [0, 25, 31])
    assert p.tolist() == [[0, 0], [1, 1], [2, 2]]


def test_match_boundaries_extra_estimate_is_left_out():
    # estimate has a spurious boundary at 12; the best order-keeping pairing skips it
    p = mt.match_boundaries([0, 12, 20, 40], [0, 21, 40])
    assert p.tolist() == [[0, 0], [2, 1], [3, 2]]
    # and the other way round: a missed boundary
    p = mt.match_boundaries([0, 21, 40], [0, 12, 20, 40])
    assert p.tolist() == [[0, 0], [1, 2], [2, 3]]


def test_match_boundaries_against_brute_force():
    from itertools import combinations
    rng = np.random.default_rng(3)
    for _ in range(30):
        e = np.sort(rng.choice(60, rng.integers(1, 6), replace=False))
        t = np.sort(rng.choice(60, rng.integers(1, 6), replace=False))
        p = mt.match_boundaries(e, t)
        short, long_ = (e, t) if len(e) <= len(t) else (t, e)
        best = min(sum(abs(short[i] - long_[j]) for i, j in enumerate(c))
                   for c in combinations(range(len(long_)), len(short)))
        assert len(p) == len(short)
        assert np.all(np.diff(p, axis=0) > 0)
        assert np.abs(e[p[:, 0]] - t[p[:, 1]]).sum() == best


def test_boundary_error_by_hand():
    b = mt.boundary_error([0, 60, 90, 143, 228, 261, 338], [0, 60, 91, 145, 227, 262, 338])
    assert b["per_boundary"] == [0, 0, 1, 2, 1, 1, 0]     # the paper's Table 2, PSBF1 row
    assert b["max"] == 2 and b["mean"] == pytest.approx(5 / 7)
    assert b["estimated"] == b["true"] == 7
    with pytest.raises(InputError, match="increasing"):
        mt.boundary_error([5, 3], [0, 1])


def test_throughput():
    t = mt.throughput(120, {"stage2": 2.0, "total": 8.0, "none": 0.0})
    assert t == {"stage2": 60.0, "total": 15.0, "none": math.inf}
    with pytest.raises(InputError, match="whole number"):
        mt.throughput(0, {})
    with pytest.raises(InputError, match="non-negative"):
        mt.throughput(10, {"x": -1.0})
