"""core.silhouette: capsule rasterising, edges, d_S, and PartScorer against exact rendering."""

from pathlib import Path

import numpy as np
import pytest

from sportsreg.core import silhouette as sil
from sportsreg.core.body import Body
from sportsreg.core.bvh import read_bvh
from sportsreg.core.camera import Camera

REPO = Path(__file__).resolve().parents[2]
SAMPLE = REPO / "data" / "sample" / "golf_cmu64_01.bvh"


# ------------------------------------------------------------------ render_mask

def test_capsule_area():
    r, length = 7.5, 60.0
    mask = sil.render_mask([[[20.3, 30.6], [20.3 + length, 30.6]]], [r], (100, 60))
    assert mask.shape == (60, 100) and mask.dtype == bool
    want = 2 * r * length + np.pi * r * r
    assert mask.sum() == pytest.approx(want, rel=0.03)
    # bounded by the capsule's box
    ys, xs = np.nonzero(mask)
    assert xs.min() >= 20.3 - r and xs.max() <= 20.3 + length + r
    assert ys.min() >= 30.6 - r and ys.max() <= 30.6 + r


def test_pixel_centre_convention_by_hand():
    # a disk of radius 1 about pixel (x=5, y=3): the centre and its 4 neighbours
    # (at distance exactly 1: inside), not the diagonals (sqrt 2)
    mask = sil.render_mask([[[5.0, 3.0], [5.0, 3.0]]], [1.0], (9, 7))
    want = np.zeros((7, 9), bool)
    want[3, 4:7] = True
    want[2:5, 5] = True
    np.testing.assert_array_equal(mask, want)
    # a disk of radius 0.6 half way between pixel centres x=5 and x=6 covers both
    mask = sil.render_mask([[[5.5, 3.0], [5.5, 3.0]]], [0.6], (9, 7))
    assert np.array_equal(np.argwhere(mask), [[3, 5], [3, 6]])
    # a thin horizontal segment along y = 2 from x = 1 to x = 4
    mask = sil.render_mask([[[1.0, 2.0], [4.0, 2.0]]], [0.4], (9, 7))
    assert np.array_equal(np.argwhere(mask), [[2, 1], [2, 2], [2, 3], [2, 4]])


def test_render_mask_clips_and_unions():
    # partly outside the image, and two capsules overlapping
    mask = sil.render_mask([[[-5.0, 5.0], [3.0, 5.0]], [[2.0, 5.0], [2.0, 5.0]]], [2.0, 3.0],
                           (10, 10))
    one = sil.render_mask([[[-5.0, 5.0], [3.0, 5.0]]], [2.0], (10, 10))
    two = sil.render_mask([[[2.0, 5.0], [2.0, 5.0]]], [3.0], (10, 10))
    np.testing.assert_array_equal(mask, one | two)
    assert not sil.render_mask([[[-50.0, -50.0], [-40.0, -50.0]]], [3.0], (10, 10)).any()


def test_render_crop_is_the_mask_in_its_box():
    rng = np.random.default_rng(3)
    for _ in range(20):
        ends = rng.uniform(-15, 45, (3, 2, 2))
        radius = rng.uniform(0.5, 6.0, 3)
        mask = sil.render_mask(ends, radius, (40, 30))
        crop, (x0, y0, x1, y1) = sil.render_crop(ends, radius, (40, 30))
        assert crop.shape == (y1 - y0, x1 - x0)
        np.testing.assert_array_equal(mask[y0:y1, x0:x1], crop)
        assert mask.sum() == crop.sum()
    crop, box = sil.render_crop([[[-50.0, -50.0], [-40.0, -50.0]]], [3.0], (10, 10))
    assert crop.size == 0 and box == (0, 0, 0, 0)
    # a capsule with a non-finite end is not drawn (nor does it stop the others)
    crop, box = sil.render_crop([[[np.nan, 2.0], [3.0, 2.0]], [[5.0, 5.0], [5.0, 5.0]]],
                                [1.0, 1.0], (10, 10))
    assert crop.sum() == 5 and box == (4, 4, 7, 7)


def test_render_crops_is_render_crop_body_by_body(monkeypatch):
    # bodies of many capsules (drawn on shared canvases, several canvases when
    # they are many), of few, wholly or partly off the image, with a capsule
    # that is not finite
    monkeypatch.setattr(sil, "_CANVAS_PIXELS", 3000)
    rng = np.random.default_rng(8)
    for k in range(60):
        nb, nc = int(rng.integers(1, 12)), int(rng.integers(1, 22))
        size = (int(rng.integers(10, 90)), int(rng.integers(10, 70)))
        ends = (rng.uniform(-20, [size[0] + 20, size[1] + 20], (nb, 1, 1, 2))
                + rng.normal(0, 15, (nb, nc, 2, 2)))
        radius = rng.uniform(0.3, 6.0, nc)
        if k % 4 == 0:
            ends[0] += 500.0                     # a body wholly off the image
        if k % 5 == 0:
            ends[-1, 0, 0, 0] = np.nan
        got = sil.render_crops(ends, radius, size)
        assert len(got) == nb
        for e, (crop, box) in zip(ends, got):
            want, want_box = sil.render_crop(e, radius, size)
            assert box == want_box and crop.shape == want.shape
            np.testing.assert_array_equal(crop, want)
    masks = sil.render_masks(ends, radius, size)
    for e, m in zip(ends, masks):
        np.testing.assert_array_equal(m, sil.render_mask(e, radius, size))


def _rule(ends, radius, size):
    """The rasterising rule pixel by pixel over the whole image, capsule by capsule."""
    w, h = size
    yy, xx = np.mgrid[0:h, 0:w].astype(float)
    out = np.zeros((h, w), bool)
    for (a, b), r in zip(np.asarray(ends, float), radius):
        if not np.isfinite([*a, *b, r]).all():
            continue
        d = b - a
        dd = d @ d
        u = np.clip(((xx - a[0]) * d[0] + (yy - a[1]) * d[1]) / dd, 0, 1) if dd > 1e-12 else 0
        out |= (xx - a[0] - u * d[0]) ** 2 + (yy - a[1] - u * d[1]) ** 2 <= r * r
    return out


@pytest.mark.parametrize("count", [1, 3, 6, 21])
def test_many_capsules_follow_the_rule_to_the_pixel(count):
    # from 6 capsules on the mask is drawn row by row from analytic bounds: every
    # pixel must still be the rule's, on ties (whole and half coordinates and
    # radii, a pixel centre exactly on the boundary) and on upright, flat,
    # nearly upright and zero-length capsules
    rng = np.random.default_rng(count)
    size = (60, 50)
    for k in range(300):
        kind = k % 4
        if kind == 0:
            ends, radius = rng.uniform(-10, 70, (count, 2, 2)), rng.uniform(0.2, 12, count)
        elif kind == 1:
            ends = rng.integers(-5, 60, (count, 2, 2)).astype(float)
            radius = rng.integers(1, 8, count).astype(float)
        elif kind == 2:
            ends = rng.integers(0, 50, (count, 2, 2)).astype(float)
            ends[:, 1, rng.integers(0, 2)] = ends[:, 0, rng.integers(0, 2)]
            ends[:, 1] += rng.choice([0, 1e-13, 1e-9, 1e-6], (count, 2))
            radius = rng.choice([0.5, 1.0, np.sqrt(2), 2.5, 5.0], count)
        else:
            ends, radius = rng.integers(-10, 120, (count, 2, 2)) / 2.0, \
                rng.integers(1, 16, count) / 2.0
        if k % 7 == 0:
            ends[0, 0, 0] = np.nan
        np.testing.assert_array_equal(sil.render_mask(ends, radius, size),
                                      _rule(ends, radius, size), err_msg=f"case {k}")


# ------------------------------------------------------------------ edges and d_S

def test_mask_edges_on_a_square():
    m = np.zeros((9, 9), bool)
    m[2:7, 2:7] = True
    e = sil.mask_edges(m)
    want = m.copy()
    want[3:6, 3:6] = False
    np.testing.assert_array_equal(e, want)
    assert e.sum() == 16
    # the image border counts as background: a 4x3 block in the corner of a 4x4
    # image has edges on the border rows and column too, only (1, 1), (2, 1) inside
    block = np.zeros((4, 4), bool)
    block[:, :3] = True
    want = block.copy()
    want[1:3, 1] = False
    np.testing.assert_array_equal(sil.mask_edges(block), want)



def test_edge_distance_is_exact_and_the_same_every_call():
    # OpenCV's exact transform varies by a few 1e-6 px between calls; the maps
    # d_S reads must be the exact Euclidean distance, every time, or one seed
    # gives two results
    from scipy import ndimage
    rng = np.random.default_rng(5)
    for shape in ((80, 107), (240, 320)):
        edges = np.zeros(shape, bool)
        edges[rng.integers(0, shape[0], 80), rng.integers(0, shape[1], 80)] = True
        exact = ndimage.distance_transform_edt(~edges).astype(np.float32)
        for _ in range(20):
            np.testing.assert_array_equal(sil._distance_to(edges), exact)
    # no edge at all: every pixel is as far as the image is long
    np.testing.assert_array_equal(sil._distance_to(np.zeros((4, 6), bool)), 6.0)

def _blob(size=(80, 60)):
    return sil.render_mask([[[30.0, 20.0], [50.0, 40.0]], [[25.0, 40.0], [45.0, 25.0]]],
                           [6.0, 4.0], size)


def test_silhouette_distance_zero_for_identical():
    m = _blob()
    obs = sil.Observation.from_mask(m)
    assert sil.silhouette_distance(m, obs) == 0.0
    assert obs.area == m.sum()
    assert obs.perimeter == sil.mask_edges(m).sum()


def test_silhouette_distance_grows_with_shift():
    m = _blob()
    obs = sil.Observation.from_mask(m)
    d = [sil.silhouette_distance(np.roll(m, s, axis=1), obs) for s in (0, 1, 2, 4, 8, 16)]
    assert d[0] == 0.0
    assert np.all(np.diff(d) > 0), d
    # the region term alone for a shift of 2 is |S xor S'| / |S'|
    shifted = np.roll(m, 2, axis=1)
    region = np.count_nonzero(shifted ^ m) / m.sum()
    assert sil.silhouette_distance(shifted, obs, chamfer_weight=0.0) == pytest.approx(region)


def test_silhouette_distance_chamfer_by_hand():
    # two squares, one 3 px to the right of the other: every edge pixel of one is 3 px
    # or less from the other's edges; the vertical sides are exactly 3 px apart
    a = np.zeros((30, 30), bool)
    a[10:20, 5:15] = True
    b = np.roll(a, 3, axis=1)
    obs = sil.Observation.from_mask(a)
    d = sil.silhouette_distance(b, obs, chamfer_weight=1.0)
    region = np.count_nonzero(a ^ b) / a.sum()
    chamfer = d - region
    assert 0.5 < chamfer <= 3.0


def test_capsule_distance_is_silhouette_distance_to_the_bit():
    # bodies of many capsules and single ones, partly or wholly off the frame,
    # against observed masks that overlap them, are elsewhere, or are empty
    rng = np.random.default_rng(11)
    size = (90, 70)
    for k in range(300):
        n = int(rng.integers(1, 22))
        ends = rng.uniform(-20, [110, 90], (1, 1, 2)) + rng.normal(0, 20, (n, 2, 2))
        radius = rng.uniform(0.5, 9.0, n)
        if k % 3 == 0:
            seen = np.zeros((70, 90), bool)
        else:
            seen = sil.render_mask(ends + rng.normal(0, 4, ends.shape), radius, size)
            if k % 3 == 2:
                seen = seen[::-1]
        obs = sil.Observation.from_mask(seen)
        assert sil.capsule_distance(ends, radius, obs) == sil.silhouette_distance(
            sil.render_mask(ends, radius, size), obs), k
    # a body wholly outside the frame: the model is empty
    obs = sil.Observation.from_mask(_blob())
    far = [[[-50.0, -50.0], [-40.0, -50.0]]]
    assert sil.capsule_distance(far, [3.0], obs) == sil.silhouette_distance(
        np.zeros_like(obs.mask), obs)


# ------------------------------------------------------------------ PartScorer vs exact

@pytest.fixture(scope="module")
def scene():
    m = read_bvh(SAMPLE, scale=0.05644)
    body = Body.from_skeleton(m.skeleton)
    g, x = m.skeleton.forward_kinematics(m.rotations[200], m.root[200])
    cam = Camera(azimuth=0, elevation=0, scale=100.0, size=(200, 240)).looking_at(x[0])
    ends, radius = sil.project_capsules(body, g, x, cam)
    mask = sil.render_mask(ends, radius, cam.size)
    return body, cam, ends, radius, sil.Observation.from_mask(mask)


def _moves(part_ends):
    """The part's 2-D capsules shifted across its first capsule and turned about its start."""
    a, b = part_ends[0, 0], part_ends[0, 1]
    d = (b - a) / np.linalg.norm(b - a)
    n = np.array([-d[1], d[0]])
    out = [part_ends + s * n for s in (0.0, 2.0, 4.0, 7.0, 11.0, 16.0)]
    for deg in (10.0, 25.0):
        t = np.radians(deg)
        r = np.array([[np.cos(t), -np.sin(t)], [np.sin(t), np.cos(t)]])
        out.append((part_ends - a) @ r.T + a)
    return np.stack(out)


@pytest.mark.parametrize("part", ["head", "torso", "right_thigh"])
def test_part_scorer_agrees_with_exact_rendering(scene, part):
    body, cam, ends, radius, obs = scene
    p = body.names.index(part)
    sel = body.cap_part == p
    others = sil.render_mask(ends[~sel], radius[~sel], cam.size)
    base = float(np.count_nonzero(others ^ obs.mask))
    moves = _moves(ends[sel])
    scorer = sil.PartScorer(radius[sel], chamfer_weight=0.0)
    box = scorer.box(moves, radius[sel], obs.size)
    fast = scorer.score(moves, scorer.maps(obs, others, box), obs, base)
    exact = []
    for e in moves:
        every = ends.copy()
        every[sel] = e
        exact.append(np.count_nonzero(sil.render_mask(every, radius, cam.size) ^ obs.mask)
                     / obs.area)
    exact = np.array(exact)
    assert exact[0] == 0.0 and np.all(np.diff(exact[:6]) > 0)     # the case discriminates
    # the same order wherever the exact scores differ by more than 1 % of the
    # body's area (near-ties, like a 4 px shift against a 10° turn of the
    # head, may go either way)
    i, j = np.triu_indices(len(exact), 1)
    clear = np.abs(exact[i] - exact[j]) > 0.01
    assert clear.sum() >= 20
    np.testing.assert_array_equal(np.sign(fast[i] - fast[j])[clear],
                                  np.sign(exact[i] - exact[j])[clear])
    # within 1.5 % of the body's area of the exact region term (the range is ~20 %)
    np.testing.assert_allclose(fast, exact, atol=0.015)


def test_part_scorer_chamfer_term_rewards_edges(scene):
    # with the region term the same, contours lying on the observed edges score lower
    body, cam, ends, radius, obs = scene
    p = body.names.index("head")
    sel = body.cap_part == p
    others = sil.render_mask(ends[~sel], radius[~sel], cam.size)
    base = float(np.count_nonzero(others ^ obs.mask))
    moves = _moves(ends[sel])
    plain = sil.PartScorer(radius[sel], chamfer_weight=0.0)
    edged = sil.PartScorer(radius[sel], chamfer_weight=0.05)
    box = plain.box(moves, radius[sel], obs.size)
    maps = plain.maps(obs, others, box)
    extra = edged.score(moves, maps, obs, base) - plain.score(moves, maps, obs, base)
    assert extra[0] < 0 < extra[5]


def test_posture_mask_is_the_capsule_bodys_render_and_moves_with_the_root():
    from sportsreg.core.body import Body
    from tests.core.mocap import sample_clip
    ref, masks, cam = sample_clip(slice(0, 8), scale=110.0, size=(160, 120))
    body = Body.from_skeleton(ref.skeleton)
    # frame 0 of the 30 fps clip is the reference's frame 0
    mask = sil.posture_mask(body, ref.rotations[0], ref.root[0], cam)
    np.testing.assert_array_equal(mask, masks[0])
    # the root moved 10 px to the right in the image moves the whole mask with it
    right = cam.rotation[0] * 10.0 / cam.scale
    moved = sil.posture_mask(body, ref.rotations[0], ref.root[0] + right, cam)
    ys, xs = np.nonzero(mask)
    ys2, xs2 = np.nonzero(moved)
    assert abs(xs2.mean() - xs.mean() - 10.0) < 0.5 and abs(ys2.mean() - ys.mean()) < 0.5
