"""Silhouettes of the capsule body and the difference measure d_S (§3.4).

Under a scaled orthographic camera a 3-D capsule (a sphere swept along a
segment) projects exactly onto a 2-D capsule with the projected end points and
the radius times the scale, so the body's mask is a union of 2-D capsules.

d_S(S, S') = |S xor S'| / |S'|  +  γ · (chamfer distance between the edges of
S and S') / c, with the chamfer distance the mean of both directed mean
distances, in pixels, and c = 1 px (a parameter). This is the "amount of
overlap plus chamfer matching distance" of the paper.

Part scoring evaluates many poses of one part at once against one frame. The
part's 2-D capsules are integrated by fixed quadrature: area points carry the
change that the part makes to |S xor S'| (+1 for a pixel outside S', -1 inside,
0 where the other parts already cover it), contour points look up the distance
to the observed edges. All points of all poses are looked up in one gather.
"""

import functools
import math
from dataclasses import dataclass

import cv2
import numpy as np

__all__ = [
    "project_capsules", "posture_mask", "render_mask", "render_masks", "render_crop",
    "render_crops",
    "mask_edges", "Observation", "silhouette_distance", "observation_distance",
    "capsule_distance", "crop_distance",
    "PartScorer",
]


def project_capsules(body, global_rotations, positions, camera):
    """-> (..., C, 2, 2) capsule end points in pixels, (C,) radii in pixels."""
    ends = body.points(global_rotations, positions, body.cap_points)
    return camera.project(ends), body.cap_radius * camera.scale


def posture_mask(body, local_rotations, root, camera):
    """The capsule body's silhouette: (J, 3, 3) local rotations, (3,) root -> (H, W) bool."""
    g, x = body.skeleton.forward_kinematics(local_rotations, root)
    ends, radius = project_capsules(body, g, x, camera)
    return render_mask(ends, radius, camera.size)


def render_mask(ends, radius, size):
    """Rasterise 2-D capsules: (C, 2, 2) ends, (C,) radii, (W, H) -> (H, W) bool.

    A pixel (centre at whole coordinates) is inside when its distance to a
    capsule's segment is at most the capsule's radius.
    """
    w, h = int(size[0]), int(size[1])
    out = np.zeros((h, w), dtype=bool)
    crop, (x0, y0, x1, y1) = render_crop(ends, radius, size)
    out[y0:y1, x0:x1] = crop
    return out


def render_masks(ends, radius, size):
    """:func:`render_mask` frame by frame: (T, C, 2, 2) ends -> (T, H, W) bool."""
    ends = np.asarray(ends, dtype=float)
    out = np.zeros((len(ends), int(size[1]), int(size[0])), dtype=bool)
    for m, (crop, (x0, y0, x1, y1)) in zip(out, render_crops(ends, radius, size)):
        m[y0:y1, x0:x1] = crop
    return out


def render_crop(ends, radius, size):
    """`render_mask` cut to the pixels' box: -> ((y1 - y0, x1 - x0) bool, (x0, y0, x1, y1)).

    The box is the union of the capsules' boxes inside the image; (0, 0, 0, 0)
    when no capsule reaches the image.
    """
    w, h = int(size[0]), int(size[1])
    ends = np.asarray(ends, dtype=float)
    spans = []
    for (a, b), r in zip(ends, np.asarray(radius, dtype=float)):
        (ax, ay), (bx, by), r = a.tolist(), b.tolist(), float(r)  # scalar bounds in Python
        if not math.isfinite(ax + ay + bx + by + r):
            continue
        x0, y0 = max(math.floor(min(ax, bx) - r), 0), max(math.floor(min(ay, by) - r), 0)
        x1, y1 = min(math.ceil(max(ax, bx) + r), w - 1), min(math.ceil(max(ay, by) + r), h - 1)
        if x0 <= x1 and y0 <= y1:
            spans.append((a, b, r, x0, y0, x1, y1))
    if not spans:
        return np.zeros((0, 0), dtype=bool), (0, 0, 0, 0)
    bx0, by0 = min(s[3] for s in spans), min(s[4] for s in spans)
    bx1, by1 = max(s[5] for s in spans) + 1, max(s[6] for s in spans) + 1
    if len(spans) >= _ROW_SPANS_FROM:
        a = np.array([s[0] for s in spans])
        d = np.array([s[1] for s in spans]) - a
        r, x0, y0, x1, y1 = (np.array(v) for v in list(zip(*spans))[2:])
        n = len(spans)
        out = _render_rows(a, d, r, x0, y0, x1, y1, np.full(n, -bx0), np.full(n, -by0),
                           (by1 - by0, bx1 - bx0))
        return out, (bx0, by0, bx1, by1)
    out = np.zeros((by1 - by0, bx1 - bx0), dtype=bool)
    for a, b, r, x0, y0, x1, y1 in spans:
        xs = np.arange(x0, x1 + 1, dtype=float)
        ys = np.arange(y0, y1 + 1, dtype=float)[:, None]
        d = b - a
        out[y0 - by0:y1 - by0 + 1, x0 - bx0:x1 - bx0 + 1] |= _within(
            xs - a[0], ys - a[1], d[0], d[1], float(d @ d), r * r)
    return out, (bx0, by0, bx1, by1)


def render_crops(ends, radius, size):
    """:func:`render_crop` of B bodies: (B, C, 2, 2) ends, (C,) or (B, C) radii -> a
    list of B (crop, box), each the same to the bit as render_crop's.

    The bodies' runs are drawn in one pass over a canvas that stacks their
    boxes (in batches of about `_CANVAS_PIXELS`), so numpy's cost per call is
    paid once a canvas, not once a body: about a third of the time for 24
    bodies of 21 capsules. The geometry is computed in image coordinates, as
    render_crop's is; only where each pixel lands in the canvas differs.
    """
    w, h = int(size[0]), int(size[1])
    ends = np.asarray(ends, dtype=float)
    if ends.ndim != 4 or ends.shape[2:] != (2, 2):
        raise ValueError(f"ends must be (B, C, 2, 2), got shape {ends.shape}")
    nb, nc = ends.shape[:2]
    radius = np.broadcast_to(np.asarray(radius, dtype=float), (nb, nc))
    if nc < _ROW_SPANS_FROM:
        return [render_crop(e, r, size) for e, r in zip(ends, radius)]
    a, b = ends[:, :, 0], ends[:, :, 1]                              # (B, C, 2)
    # render_crop's bounds, in arrays: clipped before the cast, so a capsule far
    # outside cannot overflow it (clipping to whole bounds commutes with floor
    # and ceil)
    with np.errstate(invalid="ignore", over="ignore"):
        ok = np.isfinite(a.sum(-1) + b.sum(-1) + radius)
        lo = np.where(ok[..., None], np.minimum(a, b) - radius[..., None], 0.0)
        hi = np.where(ok[..., None], np.maximum(a, b) + radius[..., None], -1.0)
    x0 = np.floor(np.clip(lo[..., 0], 0, w)).astype(np.intp)
    y0 = np.floor(np.clip(lo[..., 1], 0, h)).astype(np.intp)
    x1 = np.ceil(np.clip(hi[..., 0], -1, w - 1)).astype(np.intp)
    y1 = np.ceil(np.clip(hi[..., 1], -1, h - 1)).astype(np.intp)
    keep = ok & (x0 <= x1) & (y0 <= y1)
    out = [None] * nb
    rows = np.flatnonzero(keep.sum(1) >= _ROW_SPANS_FROM)
    for i in np.setdiff1d(np.arange(nb), rows):    # few capsules in the image: as one
        out[i] = render_crop(ends[i], radius[i], size)
    if not len(rows):
        return out
    far = np.iinfo(np.intp).max
    kb = keep[rows]
    bx0 = np.where(kb, x0[rows], far).min(1)
    by0 = np.where(kb, y0[rows], far).min(1)
    bx1 = np.where(kb, x1[rows], -1).max(1) + 1
    by1 = np.where(kb, y1[rows], -1).max(1) + 1
    heights, widths = by1 - by0, bx1 - bx0
    start = 0
    while start < len(rows):
        # bodies [start, stop) share a canvas of at most _CANVAS_PIXELS (one at least)
        area = np.cumsum(heights[start:] * (widths[start:].max() + 1))
        stop = start + max(1, int(np.searchsorted(area, _CANVAS_PIXELS, side="right")))
        top = np.concatenate([[0], np.cumsum(heights[start:stop])])
        bi, ci = np.nonzero(kb[start:stop])              # body in the canvas, capsule
        body = rows[start:stop][bi]
        canvas = _render_rows(a[body, ci], b[body, ci] - a[body, ci], radius[body, ci],
                              x0[body, ci], y0[body, ci], x1[body, ci], y1[body, ci],
                              -bx0[start:stop][bi], top[bi] - by0[start:stop][bi],
                              (int(top[-1]), int(widths[start:stop].max())))
        for j in range(stop - start):
            g = start + j
            box = (int(bx0[g]), int(by0[g]), int(bx1[g]), int(by1[g]))
            out[rows[g]] = canvas[top[j]:top[j + 1], :widths[g]], box
        start = stop
    return out


# render_crops' canvas, in pixels: its counts (8 bytes a pixel) stay in a core's
# cache (1 MB of L2 here); 24 bodies of golf 64_02 took 6-8 ms so, against 14 ms
# on one canvas of 2^19 and 23 ms body by body
_CANVAS_PIXELS = 1 << 16


# from this many capsules on, render_crop works row by row over all of them at
# once (a whole body: 21 capsules in 0.4 ms, not 0.8); below, capsule by capsule
# over its box (one capsule: 0.04 ms, not 0.23)
_ROW_SPANS_FROM = 6
# a row's analytic bounds are trusted this far (px) from a pixel centre; the
# pixel, if any, nearer a bound than that is decided by `_within`
_BOUND_SLACK = 1e-3


def _within(px, py, dx, dy, dd, r2):
    """The rasterising rule: pixels at offsets (px, py) from a capsule's first
    end, which is (dx, dy) (|d|² = dd) from its second, lie within radius² r2
    of the segment -> bool, broadcast."""
    # clip by minimum/maximum: np.clip's wrapper costs more than the work here
    if np.ndim(dd) == 0:  # one capsule (stage 3 draws its parts so, thousands a frame)
        u = np.minimum(np.maximum((px * dx + py * dy) / dd, 0.0), 1.0) if dd > 1e-12 else 0.0
    else:
        with np.errstate(divide="ignore", invalid="ignore"):
            u = np.minimum(np.maximum((px * dx + py * dy) / dd, 0.0), 1.0)
        u = np.where(dd > 1e-12, u, 0.0)
    return (px - u * dx) ** 2 + (py - u * dy) ** 2 <= r2


def _render_rows(a, d, r, x0, y0, x1, y1, ox, oy, shape):
    """Capsules drawn row by row, all at once, into a (rows, cols) bool canvas of
    `shape`: (N, 2) first ends `a`, (N, 2) vectors `d` to the second, (N,)
    radii, (N,) int pixel boxes x0..x1, y0..y1 (inclusive, inside the image);
    capsule n's pixel (x, y) lands at canvas (y + oy[n], x + ox[n]), and its
    box must land inside the canvas, apart from other bodies' boxes.

    A capsule is convex, so each row crosses it in one run of pixels: the
    hull of the runs through its two end discs and the strip between them,
    solved for x. The runs are drawn by a cumulative sum of +1 at their
    starts and -1 past their ends; the one pixel each side of a run that
    lies within `_BOUND_SLACK` of its bound gets `_within`'s exact test, so
    the mask is `_within`'s to the pixel.
    """
    rows = y1 - y0 + 1
    c = np.repeat(np.arange(len(a)), rows)              # one entry per (capsule, row)
    yi = np.arange(len(c)) + np.repeat(y0 - (np.cumsum(rows) - rows), rows)
    (ax, ay), (dx, dy), r = a[c].T, d[c].T, r[c]
    r2, dd, ry = r * r, dx * dx + dy * dy, yi - ay
    # the end discs: x = cx ± sqrt(r² - (y - cy)²)
    sa, sb = r2 - ry * ry, r2 - (ry - dy) ** 2
    ha, hb = np.sqrt(np.maximum(sa, 0.0)), np.sqrt(np.maximum(sb, 0.0))
    inf = np.inf
    lo = np.minimum(np.where(sa >= 0, ax - ha, inf), np.where(sb >= 0, ax + dx - hb, inf))
    hi = np.maximum(np.where(sa >= 0, ax + ha, -inf), np.where(sb >= 0, ax + dx + hb, -inf))
    # the strip: 0 <= (p - a).d <= |d|² and |(p - a) x d| <= r |d|, each a range
    # of x along the row (all of it or none where d is upright, or flat)
    t, n, rl = ry * dy, ry * dx, r * np.sqrt(dd)
    with np.errstate(divide="ignore", invalid="ignore"):
        p1, p2 = ax - t / dx, ax + (dd - t) / dx
        q1, q2 = ax + (n - rl) / dy, ax + (n + rl) / dy
    along, across = (t >= 0) & (t <= dd), np.abs(n) <= rl
    s_lo = np.maximum(np.where(dx != 0, np.minimum(p1, p2), np.where(along, -inf, inf)),
                      np.where(dy != 0, np.minimum(q1, q2), np.where(across, -inf, inf)))
    s_hi = np.minimum(np.where(dx != 0, np.maximum(p1, p2), np.where(along, inf, -inf)),
                      np.where(dy != 0, np.maximum(q1, q2), np.where(across, inf, -inf)))
    strip = (dd > 1e-12) & (s_lo <= s_hi)
    lo = np.where(strip, np.minimum(lo, s_lo), lo)
    hi = np.where(strip, np.maximum(hi, s_hi), hi)
    # the pixels surely inside, within the capsule's box
    xlo, xhi = x0[c], x1[c]
    sure_l, sure_r = np.ceil(lo + _BOUND_SLACK), np.floor(hi - _BOUND_SLACK)
    left, right = np.maximum(sure_l, xlo), np.minimum(sure_r, xhi)
    run = np.flatnonzero(left <= right)
    oy, ox = oy[c], ox[c]                                # per (capsule, row)
    width = shape[1] + 1                                 # a column past the box for the -1s
    base = (yi[run] + oy[run]) * width + ox[run]
    n_flat = shape[0] * width
    step = np.bincount(base + left[run].astype(np.intp), minlength=n_flat) \
        - np.bincount(base + right[run].astype(np.intp) + 1, minlength=n_flat)
    out = np.cumsum(step.reshape(shape[0], width), axis=1)[:, :-1] > 0
    # the unsure pixels, one at most each side of a run
    xs = np.concatenate([np.ceil(lo - _BOUND_SLACK), np.floor(hi + _BOUND_SLACK)])
    k = np.flatnonzero(np.concatenate([xs[:len(c)] < sure_l, xs[len(c):] > sure_r])
                       & (xs >= np.tile(xlo, 2)) & (xs <= np.tile(xhi, 2)))
    xs, k = xs[k], k % len(c)
    hit = _within(xs - ax[k], ry[k], dx[k], dy[k], dd[k], r2[k])
    k = k[hit]
    out[yi[k] + oy[k], xs[hit].astype(np.intp) + ox[k]] = True
    return out


def mask_edges(mask):
    """(H, W) bool -> (H, W) bool: foreground pixels with a background 4-neighbour."""
    m = np.asarray(mask, dtype=np.uint8)
    eroded = cv2.erode(m, np.array([[0, 1, 0], [1, 1, 1], [0, 1, 0]], np.uint8),
                       borderType=cv2.BORDER_CONSTANT, borderValue=0)
    return (m > 0) & (eroded == 0)


def _distance_to(edges):
    """(H, W) bool edges -> (H, W) float32 distance of each pixel to the nearest edge."""
    if not edges.any():
        return np.full(edges.shape, float(max(edges.shape)), dtype=np.float32)
    d = cv2.distanceTransform((~edges).astype(np.uint8), cv2.DIST_L2, cv2.DIST_MASK_PRECISE)
    # OpenCV's exact transform comes out a few 1e-6 px either way from one call
    # to the next (OpenCV 4.11), which made runs with one seed differ; the
    # square of an exact distance is a whole number of pixels², so rounding it
    # there gives the same exact distance every time
    np.multiply(d, d, out=d)
    np.rint(d, out=d)
    return np.sqrt(d, out=d)


@dataclass(frozen=True, eq=False)
class Observation:
    """One input frame's silhouette, with the maps that scoring looks up.

    Attributes
    ----------
    mask : (H, W) bool, the performer's body region S'.
    edges : (H, W) bool.
    distance : (H, W) float32, distance of every pixel to the nearest edge of S'.
    area : float, |S'| in pixels.
    """

    mask: np.ndarray
    edges: np.ndarray
    distance: np.ndarray
    area: float

    @classmethod
    def from_mask(cls, mask):
        mask = np.asarray(mask, dtype=bool)
        if mask.ndim != 2:
            raise ValueError(f"mask must be (H, W), got shape {mask.shape}")
        edges = mask_edges(mask)
        return cls(mask, edges, _distance_to(edges), float(max(mask.sum(), 1)))

    @functools.cached_property
    def sign(self):
        """(H, W) float32: -1 inside S', +1 outside (a pixel's change to |S xor S'|)."""
        return np.where(self.mask, -1.0, 1.0).astype(np.float32)

    def edge_cost(self, near, far):
        """(H, W) float32 min(distance to the observed edges, far) - near (kept)."""
        cache = self.__dict__.setdefault("_edge_cost", {})  # frozen: no attribute set
        if (near, far) not in cache:
            cache[(near, far)] = (np.minimum(self.distance, far) - near).astype(np.float32)
        return cache[(near, far)]

    @functools.cached_property
    def perimeter(self):
        """Number of edge pixels of S' (at least 1)."""
        return float(max(np.count_nonzero(self.edges), 1))

    @property
    def size(self):
        """(W, H)."""
        return (self.mask.shape[1], self.mask.shape[0])

    @functools.cached_property
    def count(self):
        """|S'|, the number of its pixels (0 for an empty mask; `area` is at least 1)."""
        return int(np.count_nonzero(self.mask))

    @functools.cached_property
    def edge_box(self):
        """(x0, y0, x1, y1), x1 and y1 past the end: the box of the edge pixels, or None."""
        ys, xs = np.nonzero(self.edges)
        if not len(xs):
            return None
        return int(xs.min()), int(ys.min()), int(xs.max()) + 1, int(ys.max()) + 1


def silhouette_distance(mask, obs, *, chamfer_weight=0.05):
    """d_S between a rendered (H, W) bool mask and an Observation -> float."""
    return observation_distance(Observation.from_mask(mask), obs,
                                chamfer_weight=chamfer_weight)


def observation_distance(model, obs, *, chamfer_weight=0.05):
    """d_S between a rendered model's Observation and the input's -> float: for a
    model scored against many frames, its edge distance map made once."""
    region = np.count_nonzero(model.mask ^ obs.mask) / obs.area
    if not model.edges.any():
        return region + chamfer_weight * float(max(model.mask.shape))
    to_obs = float(obs.distance[model.edges].mean())
    to_model = float(model.distance[obs.edges].mean()) if obs.edges.any() else 0.0
    return region + chamfer_weight * 0.5 * (to_obs + to_model)


def capsule_distance(ends, radius, obs, *, chamfer_weight=0.05):
    """d_S of 2-D capsules (C, 2, 2) px, (C,) px against an Observation -> float.

    The same number, to the bit, as ``silhouette_distance(render_mask(ends,
    radius, obs.size), obs)``, worked out in boxes rather than the whole
    frame: the model's pixels and edges in its own box, and the distance to
    its edges in the box that holds them and the observed edges (an exact
    distance transform is the same there as over the frame, since every edge
    it measures to lies inside). About twice as fast for a body that fills a
    fraction of the frame.
    """
    return crop_distance(*render_crop(ends, radius, obs.size), obs,
                         chamfer_weight=chamfer_weight)


def crop_distance(crop, box, obs, *, chamfer_weight=0.05):
    """:func:`capsule_distance` of a model already drawn: `crop` and `box` as
    :func:`render_crop` (or :func:`render_crops`) gives them -> float."""
    x0, y0, x1, y1 = box
    edges = mask_edges(crop) if crop.size else crop
    if not edges.any():
        region = obs.count / obs.area           # a model without pixels: S' alone
        return region + chamfer_weight * float(max(obs.mask.shape))
    # |S xor S'| = |S| + |S'| - 2 |S and S'|, S lying inside its box
    both = np.count_nonzero(crop & obs.mask[y0:y1, x0:x1])
    region = (np.count_nonzero(crop) + obs.count - 2 * both) / obs.area
    to_obs = float(obs.distance[y0:y1, x0:x1][edges].mean())
    to_model = 0.0
    if obs.edge_box is not None:
        ex0, ey0, ex1, ey1 = obs.edge_box
        u0, v0, u1, v1 = min(x0, ex0), min(y0, ey0), max(x1, ex1), max(y1, ey1)
        model = np.zeros((v1 - v0, u1 - u0), dtype=bool)
        model[y0 - v0:y1 - v0, x0 - u0:x1 - u0] = edges
        to_model = float(_distance_to(model)[obs.edges[v0:v1, u0:u1]].mean())
    return region + chamfer_weight * 0.5 * (to_obs + to_model)


@functools.lru_cache(maxsize=8)
def _capsule_template(n_along, n_across, n_cap):
    """Quadrature of a unit 2-D capsule in the basis (a, b, rho*n, rho*d).

    Returns area coefficients (Ka, 4) with per-point kind (0 rectangle, 1 cap),
    and contour coefficients (Kc, 4) with kind (0 side, 1 arc); read-only, as
    they are cached (every frame of stage 3 builds its scorers anew).
    """
    u = (np.arange(n_along) + 0.5) / n_along
    v = (np.arange(n_across) + 0.5) / n_across * 2.0 - 1.0
    uu, vv = np.meshgrid(u, v, indexing="ij")
    rect = np.stack([1 - uu.ravel(), uu.ravel(), vv.ravel(), 0 * uu.ravel()], -1)
    # equal-area polar grid on each half disk
    n_r = max(1, int(round(np.sqrt(n_cap / 2))))
    n_t = max(1, n_cap // n_r)
    r = np.sqrt((np.arange(n_r) + 0.5) / n_r)
    t = (np.arange(n_t) + 0.5) / n_t * np.pi + np.pi / 2  # away from b at end a
    rr, tt = np.meshgrid(r, t, indexing="ij")
    cs, sn = (rr * np.cos(tt)).ravel(), (rr * np.sin(tt)).ravel()
    one, zero = np.ones_like(cs), np.zeros_like(cs)
    cap_a = np.stack([one, zero, sn, cs], -1)
    cap_b = np.stack([zero, one, -sn, -cs], -1)
    area = np.concatenate([rect, cap_a, cap_b])
    area_kind = np.r_[np.zeros(len(rect)), np.ones(2 * len(cap_a))]
    # contour: two sides and two arcs
    s = (np.arange(n_along) + 0.5) / n_along
    side = np.concatenate([
        np.stack([1 - s, s, np.ones_like(s), 0 * s], -1),
        np.stack([1 - s, s, -np.ones_like(s), 0 * s], -1)])
    ta = (np.arange(n_t) + 0.5) / n_t * np.pi + np.pi / 2
    arc_a = np.stack([np.ones_like(ta), 0 * ta, np.sin(ta), np.cos(ta)], -1)
    arc_b = np.stack([0 * ta, np.ones_like(ta), -np.sin(ta), -np.cos(ta)], -1)
    contour = np.concatenate([side, arc_a, arc_b])
    contour_kind = np.r_[np.zeros(len(side)), np.ones(2 * len(arc_a))]
    out = (area, area_kind, contour, contour_kind)
    for a in out:
        a.flags.writeable = False
    return out


class PartScorer:
    """Scores many poses of one body part against one frame in one call.

    Parameters
    ----------
    radius : (Cp,) radii in pixels of the part's capsules.
    n_along, n_across, n_cap : quadrature resolution per capsule.
    chamfer_weight : γ of d_S.
    """

    def __init__(self, radius, *, n_along=8, n_across=4, n_cap=6, chamfer_weight=0.05):
        self.radius = np.asarray(radius, dtype=np.float32)
        self.chamfer_weight = float(chamfer_weight)
        area, area_kind, contour, contour_kind = _capsule_template(n_along, n_across, n_cap)
        self._area = area.astype(np.float32)
        self._area_kind = area_kind.astype(bool)
        self._contour = contour.astype(np.float32)
        self._contour_kind = contour_kind.astype(bool)
        self._n_rect = int((~self._area_kind).sum())
        self._n_cap = int(self._area_kind.sum())
        self._n_side = int((~self._contour_kind).sum())
        self._n_arc = int(self._contour_kind.sum())

    @staticmethod
    def maps(obs, others, box=None, *, blur=1.0, edge_near=1.5, edge_far=6.0):
        """Per-frame lookup image for a part, given the other parts' (H, W) mask
        (or that mask already cut to the box).

        Returns ((h, w) float32 G, (h, w) float32 E, (x0, y0)) over the pixel
        box (x0, y0, x1, y1) (default: the whole image); points outside the box
        read its border. G = (1 - 2·S') where no other part covers the pixel,
        else 0, blurred by `blur` pixels so that the quadrature sum is smooth
        in the pose; E = min(distance to the observed edges, edge_far) -
        edge_near where no other part covers, else 0, so a visible contour on
        an observed edge lowers the score and a contour hidden inside the
        other parts neither gains nor loses (a mean distance over the visible
        contour would reward hiding).
        """
        w, h = obs.size
        x0, y0, x1, y1 = (0, 0, w, h) if box is None else box
        others = np.asarray(others, dtype=bool)
        if others.shape != (y1 - y0, x1 - x0):
            others = others[y0:y1, x0:x1]
        free = ~others
        g = obs.sign[y0:y1, x0:x1] * free
        if blur > 0:
            g = cv2.GaussianBlur(g, (0, 0), blur, borderType=cv2.BORDER_REPLICATE)
        e = obs.edge_cost(edge_near, edge_far)[y0:y1, x0:x1] * free
        return g, e, (x0, y0)

    @staticmethod
    def box(ends, radius, size, margin=4):
        """Pixel box (x0, y0, x1, y1) around (..., 2, 2) capsule ends of radius (Cp,)."""
        pts = np.asarray(ends).reshape(-1, 2)
        r = float(max(radius)) + margin
        # one 1-D reduction per coordinate (pts.min(0) takes ten times longer),
        # the rest in Python numbers
        xs, ys = pts[:, 0], pts[:, 1]
        bounds = float(xs.min()), float(ys.min()), float(xs.max()), float(ys.max())
        w, h = size
        if not all(map(math.isfinite, bounds)):
            return 0, 0, w, h
        lo_x, lo_y = math.floor(bounds[0] - r), math.floor(bounds[1] - r)
        hi_x, hi_y = math.ceil(bounds[2] + r) + 1, math.ceil(bounds[3] + r) + 1
        x0, y0 = min(max(lo_x, 0), w - 1), min(max(lo_y, 0), h - 1)
        return x0, y0, max(min(hi_x, w), x0 + 1), max(min(hi_y, h), y0 + 1)

    def score(self, ends, maps, obs, base_xor):
        """d_S of the whole body for N poses of this part.

        Parameters
        ----------
        ends : (N, Cp, 2, 2) the part's capsule end points in pixels.
        maps : (lookup image, (x0, y0)) from `maps(obs, others, box)`.
        obs : Observation.
        base_xor : float, |S_others xor S'| in pixels.

        Returns
        -------
        (N,) float d_S: region term of the whole body plus the chamfer term of
        this part's visible edges.
        """
        ends = np.asarray(ends, dtype=np.float32)
        g_map, e_map, (x0, y0) = maps
        # numpy >= 2 promotes float32 - int64 to float64, which remap refuses
        x0, y0 = np.float32(x0), np.float32(y0)
        n, cp = ends.shape[:2]
        # every array below is capsule-major and pose-minor, (..., Cp, N): numpy
        # loops fast over long contiguous rows, and the poses are the long axis
        ends = ends.transpose(1, 2, 3, 0)                  # (Cp, 2 ends, 2 xy, N)
        ax, ay, bx, by = ends[:, 0, 0], ends[:, 0, 1], ends[:, 1, 0], ends[:, 1, 1]
        dx, dy = bx - ax, by - ay
        length = np.sqrt(dx * dx + dy * dy)                # (Cp, N)
        short = length <= 1e-3
        scale = self.radius[:, None] / np.maximum(length, 1e-3)
        ux, uy = dx * scale, dy * scale                    # radius times the unit axis
        if short.any():
            ux[short], uy[short] = np.broadcast_to(self.radius[:, None], short.shape)[short], 0.0
        # x and y of every quadrature point in the basis (a, b, rho*normal, rho*unit):
        # one matrix product each, the area points looked up in G and the contour
        # points in E, one remap each
        basis = np.empty((2, 4, cp, n), dtype=np.float32)
        np.subtract(ax, x0, out=basis[0, 0])
        np.subtract(bx, x0, out=basis[0, 1])
        np.negative(uy, out=basis[0, 2])
        basis[0, 3] = ux
        np.subtract(ay, y0, out=basis[1, 0])
        np.subtract(by, y0, out=basis[1, 1])
        basis[1, 2] = ux
        basis[1, 3] = uy
        xs, ys = basis.reshape(2, 4, -1)
        px, py = self._area @ xs, self._area @ ys              # (Ka, Cp N)
        qx, qy = self._contour @ xs, self._contour @ ys        # (Kc, Cp N)
        ga = cv2.remap(g_map, px, py, cv2.INTER_NEAREST, borderMode=cv2.BORDER_REPLICATE)
        ec = cv2.remap(e_map, qx, qy, cv2.INTER_NEAREST, borderMode=cv2.BORDER_REPLICATE)
        ga = ga.reshape(-1, cp, n)
        ec = ec.reshape(-1, cp, n)
        nr, ns = self._n_rect, self._n_side
        if cp > 1:  # points of one capsule inside another of the same part
            ends_2d = (basis[:, 0], basis[:, 1])               # a, b: (2, Cp, N) each
            ga *= self._outside_siblings(px.reshape(-1, cp, n), py.reshape(-1, cp, n),
                                         *ends_2d, earlier_only=True)
            ec *= self._outside_siblings(qx.reshape(-1, cp, n), qy.reshape(-1, cp, n),
                                         *ends_2d, earlier_only=False)
        r = self.radius[:, None]
        region = (2.0 / nr) * length * r * ga[:nr].sum(0) \
            + (np.pi / self._n_cap) * r * r * ga[nr:].sum(0)
        edge = (ec[:ns].sum(0) * (length / ns)
                + ec[ns:].sum(0) * (2.0 * np.pi * r / self._n_arc)).sum(0)
        region = (base_xor + region.sum(0)) / obs.area
        # the part's share of the body's mean edge distance
        return region + self.chamfer_weight * edge / obs.perimeter

    def _outside_siblings(self, xs, ys, a, b, *, earlier_only):
        """(K, Cp, N) 1 where a point of capsule c lies outside the part's others.

        xs, ys (K, Cp, N) points of each capsule; a, b (2, Cp, N) capsule ends
        (x, y). With `earlier_only`, only capsules before c count (area is
        counted once).
        """
        k, cp, n = xs.shape
        keep = np.ones((k, cp, n), dtype=bool)
        r2 = (self.radius ** 2).astype(np.float32)
        # (points x, y, the other capsule's ends a, b, its radius², where to write)
        if earlier_only:  # capsule c against each capsule before it
            tests = [(xs[:, c], ys[:, c], a[:, o], b[:, o], r2[o], keep[:, c])
                     for c in range(cp) for o in range(c)]
        else:  # every capsule against the one j places on, all capsules at once
            flat = (k, cp * n)
            tests = [(xs.reshape(flat), ys.reshape(flat), a[:, o].reshape(2, -1),
                      b[:, o].reshape(2, -1), np.repeat(r2[o], n), keep.reshape(flat))
                     for o in ((np.arange(cp) + j) % cp for j in range(1, cp))]
        shape = tests[0][0].shape if tests else (0, 0)
        qx, qy, u, t = (np.empty(shape, dtype=np.float32) for _ in range(4))
        for px, py, (ax, ay), (bx, by), r2o, out in tests:
            dx, dy = bx - ax, by - ay
            dd = np.maximum(dx * dx + dy * dy, np.float32(1e-9))
            # u = clip((q . d) / |d|^2, 0, 1) and q -= u d, in place
            np.subtract(px, ax, out=qx)
            np.subtract(py, ay, out=qy)
            np.multiply(qx, dx, out=u)
            np.multiply(qy, dy, out=t)
            u += t
            u /= dd
            np.maximum(u, 0.0, out=u)
            np.minimum(u, 1.0, out=u)
            qx -= np.multiply(u, dx, out=t)
            qy -= np.multiply(u, dy, out=t)
            qx *= qx
            qy *= qy
            qx += qy
            out &= qx >= r2o
        return keep.astype(np.float32)
