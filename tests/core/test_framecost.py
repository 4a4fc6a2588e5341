"""core.framecost: the batched stage-2 d_S on rendered golf silhouettes."""

from pathlib import Path

import numpy as np
import pytest

from sportsreg.core import silhouette as sil
from sportsreg.core.body import Body
from sportsreg.core.bvh import read_bvh
from sportsreg.core.camera import Camera
from sportsreg.core.errors import InputError
from sportsreg.core.framecost import FrameCost

REPO = Path(__file__).resolve().parents[2]
SAMPLE = REPO / "data" / "sample" / "golf_cmu64_01.bvh"
FRAMES = np.arange(0, 448, 40)


def _render(m, body, cam):
    g, x = m.forward_kinematics()
    ends, radius = sil.project_capsules(body, g, x, cam)
    return sil.render_masks(ends, radius, cam.size), cam.project(x[:, 0])


@pytest.fixture(scope="module")
def golf():
    m = read_bvh(SAMPLE, scale=0.05644).frames(FRAMES)
    body = Body.from_skeleton(m.skeleton)
    cam = Camera(azimuth=20, elevation=5, scale=40.0, size=(96, 80)).looking_at(m.root[0])
    masks, anchor = _render(m, body, cam)
    return m, body, cam, masks, anchor


def test_identical_masks_minimal_on_the_diagonal(golf):
    _, _, _, masks, anchor = golf
    cost = FrameCost(masks, anchor, masks)
    n = len(masks)
    tv, tr = np.meshgrid(np.arange(n), np.arange(n), indexing="ij")
    d = cost(tv.ravel(), tr.ravel()).reshape(n, n)
    np.testing.assert_allclose(np.diag(d), 0.0, atol=1e-6)
    off = d[~np.eye(n, dtype=bool)]
    assert off.min() > 1e-3
    np.testing.assert_array_equal(np.argmin(d, axis=1), np.arange(n))


def test_region_term_is_xor_over_area(golf):
    # with no chamfer term and the identity, d is |S xor S'| / |S'|, pair by pair
    _, _, _, masks, anchor = golf
    cost = FrameCost(masks, anchor, masks, chamfer_weight=0.0)
    pairs = [(0, 3), (5, 2), (7, 7), (1, 10)]
    got = cost([a for a, _ in pairs], [b for _, b in pairs])
    want = [np.count_nonzero(masks[a] ^ masks[b]) / masks[a].sum() for a, b in pairs]
    np.testing.assert_allclose(got, want, rtol=1e-5)


@pytest.mark.parametrize("factor", [1.0, 0.5])
def test_known_shift_is_recovered(golf, factor):
    m, body, cam, masks, anchor = golf
    dx, dy = 6, -4                          # full-resolution pixels
    if factor == 1.0:
        ref, ref_anchor = masks, anchor
        video = np.roll(masks, (dy, dx), axis=(1, 2))
    else:
        # reference at half resolution, the shift given in full-resolution pixels
        half = Camera(cam.azimuth, cam.elevation, cam.scale * factor,
                      tuple((np.asarray(cam.offset) + 0.5) * factor - 0.5), (48, 40))
        ref, ref_anchor = _render(m, body, half)
        video = np.roll(ref, (int(dy * factor), int(dx * factor)), axis=(1, 2))
    cost = FrameCost(ref, ref_anchor, video, factor=factor)
    t = np.arange(len(masks))
    at_truth = cost(t, t, np.tile([dx, dy, 0.0], (len(t), 1)))
    at_identity = cost(t, t)
    assert np.all(at_truth < at_identity)
    np.testing.assert_allclose(at_truth, 0.0, atol=1e-6)
    # and the truth is the best of a grid of shifts
    step = 1 if factor == 1.0 else 2
    grid = np.array([(x, y, 0.0) for x in range(-10, 11, step) for y in range(-10, 11, step)])
    for frame in (2, 8):
        d = cost(np.full(len(grid), frame), np.full(len(grid), frame), grid)
        np.testing.assert_array_equal(grid[np.argmin(d), :2], [dx, dy])


def test_a_performer_cut_by_the_frame_is_scored_as_the_frame_shows_him(golf):
    # the feet cut off by the bottom edge (a phone held too low): the reference is
    # scored as far as the frame shows it, as the exact d_S of its clipped render,
    # and a body pushed out of the frame no longer overlaps him along the edge
    _, _, _, masks, anchor = golf
    frame, drop = 4, 24
    rows = np.flatnonzero(masks[frame].any(1))
    assert rows[-1] + drop >= masks.shape[1]          # the shift does cut him
    video = np.zeros_like(masks[frame:frame + 1])
    video[0, drop:] = masks[frame, :-drop]
    cost = FrameCost(masks[frame:frame + 1], anchor[frame:frame + 1], video)
    obs = sil.Observation.from_mask(video[0])
    shifts = np.arange(0, 81, 4)
    got = cost(np.zeros(len(shifts), int), np.zeros(len(shifts), int),
               np.column_stack([np.zeros(len(shifts)), shifts, np.zeros(len(shifts))]))
    assert got.min() >= 0 and shifts[np.argmin(got)] == drop
    for dy, d in zip(shifts, got):
        if dy <= 40:        # while part of him is in the frame
            moved = np.zeros_like(masks[frame])
            moved[dy:] = masks[frame, :masks.shape[1] - dy]
            assert abs(d - sil.silhouette_distance(moved, obs)) < 0.05, dy
    assert got[-1] > 0.9    # pushed out of the frame: as bad as no body at all


def test_the_box_that_spares_the_point_test_holds_every_point_kept():
    # a body of more pixels than the points kept, its foreground and edges thinned
    # each on its own: a pair is tested point by point only when the box leaves the
    # frame, so the box must hold the edge points too (a thin arm's tip)
    h, w = 120, 160
    ref = np.zeros((1, h, w), bool)
    ref[0, 20:100, 40:80] = True
    ref[0, 57, 30:40] = True
    video = np.zeros((1, h, w), bool)
    video[0, 20:100, 0:40] = True          # cut by the left border
    cost = FrameCost(ref, np.array([[60.0, 60.0]]), video)
    shifts = np.column_stack([np.linspace(-36, -24, 61), np.zeros(61), np.zeros(61)])
    zero = np.zeros(len(shifts), int)
    as_is = cost(zero, zero, shifts)
    cost.ref_lo = np.full_like(cost.ref_lo, -np.inf)     # every pair point by point
    np.testing.assert_array_equal(as_is, cost(zero, zero, shifts))


def test_known_scale_is_recovered(golf):
    m, body, cam, masks, _ = golf
    # the performer 15 % larger about the root's image position
    s = 1.15
    big = Camera(cam.azimuth, cam.elevation, cam.scale * s, cam.offset, cam.size)
    shift = cam.project(m.root[0]) - big.project(m.root[0])
    big = Camera(cam.azimuth, cam.elevation, cam.scale * s,
                 tuple(np.asarray(cam.offset) + shift), cam.size)
    # the reference scales about its root's image position: frame 0's root for all
    video, _ = _render(m, body, big)
    anchor0 = np.tile(cam.project(m.root[0]), (len(masks), 1))
    cost = FrameCost(masks, anchor0, video)
    t = np.arange(len(masks))
    logs = np.log([0.9, 1.0, 1.1, 1.15, 1.2, 1.3])
    d = np.stack([cost(t, t, np.column_stack([np.zeros((len(t), 2)), np.full(len(t), v)]))
                  for v in logs])
    assert np.all(d[3] < d[1])
    assert np.mean(np.argmin(d, axis=0) == 3) >= 0.8


def test_batches_and_threads_give_each_pair_its_own_cost(golf, monkeypatch):
    # a call of many pairs is cut into batches, run on threads: every pair
    # costs what it costs asked alone (to float32 rounding: numpy's sums
    # may group differently), and the threads change nothing at all
    from sportsreg.core import framecost
    _, _, _, masks, anchor = golf
    rng = np.random.default_rng(3)
    n = 200
    tv, tr = rng.integers(0, len(masks), n), rng.integers(0, len(masks), n)
    params = np.column_stack([rng.normal(0, 5, (n, 2)), rng.normal(0, 0.05, n)])
    params[:3, :2] = 1e4                                       # far off the image
    alone = np.array([FrameCost(masks, anchor, masks)(tv[[i]], tr[[i]], params[[i]])[0]
                      for i in range(n)])
    monkeypatch.setattr(framecost, "_BATCH_POINTS", 7000)     # a few pairs a batch
    got = {}
    for threads in (1, 2, 3):
        cost = FrameCost(masks, anchor, masks, threads=threads)
        assert 1 < cost._batch < n
        got[threads] = cost(tv, tr, params)
        assert got[threads].dtype == np.float32
        np.testing.assert_allclose(got[threads], alone, rtol=1e-6)
    np.testing.assert_array_equal(got[2], got[1])
    np.testing.assert_array_equal(got[3], got[1])


@pytest.mark.parametrize("threads", [0, 1.5, True, "two"])
def test_bad_thread_count_is_named(golf, threads):
    _, _, _, masks, anchor = golf
    with pytest.raises(InputError, match="threads"):
        FrameCost(masks, anchor, masks, threads=threads)
