"""d_S between every reference frame and every video frame, fast (stage 2, §5).

Stage 2 needs d(t', t) = d_S(P(T_t'(B_t)), S'_t') on every cell of the band,
hundreds of thousands of pairs for a long clip, each under several rigid
transforms. Rendering a mask per pair is too slow, so both sides are reduced
once, at a working resolution: each reference frame's rendered mask becomes a
set of foreground points and edge points plus its edge distance map; each
video mask becomes its foreground, edge distance map and edge points. A pair
under a transform T = (dx, dy, log-scale) about the reference root's image
position is then a few hundred look-ups:

* region: |S xor S'| = |S| + |S'| - 2 |S ∩ S'|, with |S ∩ S'| summed over
  the transformed foreground points of S;
* chamfer: the mean of both directed mean edge distances, as in d_S.
"""

from concurrent.futures import ThreadPoolExecutor

import numpy as np

from . import silhouette as sil
from .checks import whole_number

__all__ = ["FrameCost"]

# points looked up per batch of pairs: a batch's temporaries stay a few tens of
# MB however many pairs a call asks for (65536 pairs of a thousand points each
# made them half a GB apiece)
_BATCH_POINTS = 1 << 21


def _points(mask, count):
    """(H, W) bool -> (count, 2) float32 (x, y) of its pixels, zero-padded, weights (count,)."""
    ys, xs = np.nonzero(mask)
    n = min(len(xs), count)
    out = np.zeros((count, 2), np.float32)
    w = np.zeros(count, np.float32)
    if n:
        # evenly thinned when a silhouette has more pixels than `count`
        pick = np.linspace(0, len(xs) - 1, n).astype(np.intp)
        out[:n] = np.stack([xs[pick], ys[pick]], -1)
        w[:n] = len(xs) / n
    return out, w


def _centroids(pts, w):
    """(T, K, 2) points with (T, K) weights -> (T, 2) weighted means."""
    return (np.einsum("tk,tkx->tx", w, pts) / np.maximum(w.sum(1), 1e-6)[:, None]).astype(
        np.float32)


class FrameCost:
    """Batched d_S between reference frames and video frames.

    Parameters
    ----------
    ref_masks : (T, h, w) bool reference silhouettes at the working resolution.
    ref_anchor : (T, 2) image position (working resolution) of the reference root,
        the centre about which a transform scales.
    video_masks : (T', h, w) bool input silhouettes at the working resolution.
    factor : working resolution / full resolution (distances are reported in
        full-resolution pixels, as d_S is).
    chamfer_weight : γ of d_S.
    max_points : most points kept per silhouette (all of them, at the usual
        working resolution).
    threads : batches of pairs evaluated at once. numpy lets go of the GIL
        in the look-ups and the arithmetic, so two threads on two cores take
        about half the time; every pair is computed on its own, so the
        result does not depend on `threads`.
    """

    def __init__(self, ref_masks, ref_anchor, video_masks, *, factor=1.0, chamfer_weight=0.05,
                 max_points=1500, threads=1):
        self.threads = whole_number("threads", threads, 1)
        self.factor = float(factor)
        self.gamma = float(chamfer_weight)
        self.h, self.w = video_masks.shape[1:]
        self.anchor = np.asarray(ref_anchor, np.float32)
        ref_edges = [sil.mask_edges(m) for m in ref_masks]
        vid_edges = [sil.mask_edges(m) for m in video_masks]

        def points(masks):
            count = min(max_points, max(1, max(int(m.sum()) for m in masks)))
            return map(np.stack, zip(*(_points(m, count) for m in masks)))

        self.ref_fg, self.ref_fg_w = points(ref_masks)
        self.ref_edge, self.ref_edge_w = points(ref_edges)
        self.vid_edge, self.vid_edge_w = points(vid_edges)
        self.ref_centroid = _centroids(self.ref_fg, self.ref_fg_w)
        # each reference silhouette's box over the points kept of it, foreground and
        # edges (each thinned on its own), (T, 2) x, y
        pts = np.concatenate([self.ref_fg, self.ref_edge], 1)
        kept = (np.concatenate([self.ref_fg_w, self.ref_edge_w], 1) > 0)[..., None]
        self.ref_lo = np.where(kept, pts, np.inf).min(1).astype(np.float32)
        self.ref_hi = np.where(kept, pts, -np.inf).max(1).astype(np.float32)
        empty = ~kept.any(1)[:, 0]           # an empty silhouette has no box to leave
        self.ref_lo[empty], self.ref_hi[empty] = 0, 0
        self.vid_fg_pts, vid_w = points(video_masks)
        self.vid_centroid = _centroids(self.vid_fg_pts, vid_w)
        self.ref_area = ref_masks.reshape(len(ref_masks), -1).sum(1).astype(np.float32)
        self.vid_area = np.maximum(video_masks.reshape(len(video_masks), -1).sum(1), 1).astype(
            np.float32)
        # look-up tables, one row per frame: foreground and edge distance
        self.vid_fg = video_masks.reshape(len(video_masks), -1).astype(np.float32)
        self.vid_dt = np.stack([sil._distance_to(e) for e in vid_edges]).reshape(
            len(video_masks), -1)
        self.ref_dt = np.stack([sil._distance_to(e) for e in ref_edges]).reshape(
            len(ref_masks), -1)
        per_pair = self.ref_fg.shape[1] + self.ref_edge.shape[1] + self.vid_edge.shape[1]
        self._batch = max(1, _BATCH_POINTS // per_pair)

    def centroid_shift(self, t_video, t_ref):
        """(N, 3) params (dx, dy, 0) that move each reference silhouette's centroid
        onto the video silhouette's, full-resolution pixels."""
        d = (self.vid_centroid[np.asarray(t_video)] - self.ref_centroid[np.asarray(t_ref)])
        return np.column_stack([d / self.factor, np.zeros(len(d))])

    def _look(self, table, rows, pts):
        x = np.clip(np.rint(pts[..., 0]), 0, self.w - 1).astype(np.intp)
        y = np.clip(np.rint(pts[..., 1]), 0, self.h - 1).astype(np.intp)
        return table.reshape(-1)[rows[:, None] * (self.h * self.w) + y * self.w + x]

    def _outside(self, pts):
        """(N, K, 2) points -> (N, K) bool: those that fall outside the video's frame."""
        x, y = pts[..., 0], pts[..., 1]
        return (x < -0.5) | (x >= self.w - 0.5) | (y < -0.5) | (y >= self.h - 0.5)

    def __call__(self, t_video, t_ref, params=None):
        """d_S of pairs (N,) video frames × (N,) reference frames under (N, >=3) params.

        params rows are (dx, dy, log-scale, ...) in full-resolution pixels; None
        is the identity. Returns (N,) float.
        """
        tv = np.asarray(t_video, np.intp).ravel()
        tr = np.asarray(t_ref, np.intp).ravel()
        n = len(tv)
        if params is None:
            shift = np.zeros((n, 2), np.float32)
            s = np.ones(n, np.float32)
        else:
            params = np.asarray(params, np.float32).reshape(n, -1)
            shift = params[:, :2] * self.factor
            s = np.exp(params[:, 2])
        out = np.empty(n, np.float32)

        def batch(a):
            b = min(a + self._batch, n)
            out[a:b] = self._pairs(tv[a:b], tr[a:b], shift[a:b], s[a:b])

        starts = range(0, n, self._batch)
        if self.threads > 1 and len(starts) > 1:
            with ThreadPoolExecutor(min(self.threads, len(starts))) as pool:
                list(pool.map(batch, starts))
        else:
            for a in starts:
                batch(a)
        return out

    def _pairs(self, tv, tr, shift, s):
        """:meth:`__call__` on (N,) pairs, (N, 2) shifts at the working resolution, (N,) scales."""
        c = self.anchor[tr][:, None, :]
        fg = (self.ref_fg[tr] - c) * s[:, None, None] + c + shift[:, None, :]
        # the reference is scored as the video's frame shows it, as stage 3's renders
        # are: what falls outside counts neither as overlap nor as area (looked up at
        # the frame's edge, a body pushed out of the frame beside a performer touching
        # it overlapped him everywhere, and scored below 0)
        ed = (self.ref_edge[tr] - c) * s[:, None, None] + c + shift[:, None, :]
        w_fg, w_ed = self.ref_fg_w[tr], self.ref_edge_w[tr]   # (copies)
        area = self.ref_area[tr]
        # only pairs whose box reaches out of the frame are looked at point by point
        lo = (self.ref_lo[tr] - c[:, 0]) * s[:, None] + c[:, 0] + shift
        hi = (self.ref_hi[tr] - c[:, 0]) * s[:, None] + c[:, 0] + shift
        cut = np.flatnonzero((lo < -0.5).any(1) | (hi[:, 0] >= self.w - 0.5)
                             | (hi[:, 1] >= self.h - 0.5))
        if cut.size:
            out = self._outside(fg[cut])
            area = area.copy()
            area[cut] -= np.where(out, w_fg[cut], 0).sum(1)
            w_fg[cut] = np.where(out, 0, w_fg[cut])
            w_ed[cut] = np.where(self._outside(ed[cut]), 0, w_ed[cut])
        inter = np.sum(self._look(self.vid_fg, tv, fg) * w_fg, 1) * s * s
        area = area * s * s
        region = (area + self.vid_area[tv] - 2 * inter) / self.vid_area[tv]
        to_obs = np.sum(self._look(self.vid_dt, tv, ed) * w_ed, 1) / np.maximum(
            w_ed.sum(1), 1e-6)
        back = (self.vid_edge[tv] - c - shift[:, None, :]) / s[:, None, None] + c
        to_model = np.sum(self._look(self.ref_dt, tr, back) * self.vid_edge_w[tv], 1) * s \
            / np.maximum(self.vid_edge_w[tv].sum(1), 1e-6)
        return region + self.gamma * 0.5 * (to_obs + to_model) / self.factor
