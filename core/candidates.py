"""Stage 3: posture candidates by nonparametric belief propagation (§6).

Each body part i is a rigid body with pose b_i = (R_i, x_i): world rotation of
its drive joint and world position of its origin. Its belief is a weighted
sample set {(s_il, π_il)}; contributions (eq. 9) and beliefs (eqs. 10–11) are
kept in log space. The similarity φ(b_i, S') = exp(-d_S / τ) is computed with
part i drawn together with the other parts at their poses from the previous
iteration (so partial self-occlusion is handled, §6.1); the joint constraint
ψ(b_j, b_i) = J · exp(-|x_i - x_j|² / σ²) ties a part's origin to its parent's
attachment point, with J = a outside the joint's bend range; σ and a are
annealed (step 1): σ_k = λ σ_{k-1}, a_k = a_{k-1}^{1/λ}.

The posture candidates (§6.3) all share one frontal projection: the first puts
each part's axis where its samples project, with the reference's depth sign;
the others flip the depth of n parts about their parent joints, n = 1, 2, ...
"""

import dataclasses
import itertools
from dataclasses import dataclass
from types import MappingProxyType

import cv2
import numpy as np

from . import rotations as rot
from . import silhouette as sil
from .errors import InputError

__all__ = ["BPParams", "BP_LIMITS", "PartBeliefs", "Candidates", "estimate_parts", "posture_candidates",
           "frame_candidates", "widened_prior", "PRESETS"]


# the largest whole-number settings of stage 3: 10-30 times the paper's; at the
# limits a frame's sample arrays take about 30 MB (2**31 samples asked for 240 GB)
BP_LIMITS = MappingProxyType({"samples": 10000, "iterations": 1000, "candidates": 1000,
                              "message_samples": 10000, "chain_samples": 10000,
                              "chain_rounds": 100})


@dataclass(frozen=True)
class BPParams:
    """Parameters of stage 3; defaults are the paper's where it gives them.

    samples, iterations, lam : N_l = 300, N_k = 40, λ = 0.9 (§8.2).
    sigma0 : joint-constraint σ at the first iteration, metres.
    a0 : joint-angle-limit factor a at the first iteration.
    rot_std0, rot_std_min : sampling noise of part rotations, degrees; it
        shrinks with λ like σ.
    temperature : τ of φ = exp(-d_S / τ).
    neighbour_fraction : share of samples whose origin is proposed from a
        connected part's belief rather than the part's own.
    chamfer_weight : γ of d_S.
    candidates : posture candidates per frame (paper: 20 to 50).
    flip_min_deg : parts closer than this to the image plane are not flipped.
    occluded_visible : a part with less than this visible fraction of its area
        is totally occluded and kept at its initial (reference) pose (§10),
        unless that pose fits the image worse than the estimate.
    message_samples : the contribution sum of eq. 9 runs over this many of
        the sending part's heaviest samples (the rest weigh next to nothing).
    chain_samples, chain_deg, chain_rounds : before BP, each part turns
        together with the parts below it: this many random turns, of this
        spread halved every round (0 samples: off; beyond the paper, see
        `_chain_search`).
    min_gain : a part's estimate replaces its initial pose only when it fits
        the image better by this many nats of φ (0: always; see
        `_keep_unless_better`).
    prior_deg : s.d. of a Gaussian prior on each part's turn away from its
        initial pose (beyond the paper: it seeks the smallest correction that
        explains the image, in the spirit of minimising E_D; 0 disables it).
    prior_widen, prior_widen_max : the prior widens for a frame whose initial
        posture fits its silhouette badly: prior_deg is multiplied by the
        region mismatch |S xor S'| / |S'| of the initial posture over
        `prior_widen`, between 1 and `prior_widen_max` (0: a fixed prior).
        A tight prior is right for a performer close to the expert and wrong
        for one far from it; the mismatch tells them apart (on the bench, at
        the true C, a median of 0.27-0.31 on the real golf takes and
        0.56-0.65 on the ±20° deviated renders).
    prior_follow : share, 0 to 1, of the prior's centre that follows the
        part's parent: 0 centres a part's prior on its initial world pose;
        1 on its initial pose relative to the parent, carried by the
        parent's current estimate (the reference's joint angle), so that a
        hand follows a forearm that BP has turned. Set per frame by
        `widened_prior` (0 for a frame the reference fits, up to
        `prior_follow_max` for one it fits badly); a full-frame part takes
        the nearer of the two centres (follow >= 0.5: the parent's).
    prior_follow_max : the share at the widest prior (`prior_widen_max`).
        A performer far from the expert differs in joint angles, which the
        parent-relative centre keeps; one close to the expert is closer in
        world directions. On the fast bench 0.5 lowered the selected posture
        on seven of the twelve cases (the deviated golf views 16.8 -> 16.5°
        and 13.7 -> 13.4°, kick 10_03 13.6 -> 12.8°) and left the rest
        within 0.1°; 1.0 gained more on the deviated views (16.4°, 13.2°)
        but lost 0.3° on golf 64_03 and moved the face-on view's C and
        boundaries later (6.4 -> 7.4 and 1.7 -> 2.3 frames). At the paper's
        settings 0.5 also moves the side view's C and boundaries later, by
        half a frame over three seeds (docs/MEASUREMENTS.md).
    """

    samples: int = 300
    iterations: int = 40
    lam: float = 0.9
    sigma0: float = 0.08
    a0: float = 0.5
    rot_std0: float = 6.0
    rot_std_min: float = 0.4
    temperature: float = 0.03
    neighbour_fraction: float = 0.6
    chamfer_weight: float = 0.05
    candidates: int = 30
    flip_min_deg: float = 6.0
    occluded_visible: float = 0.05
    prior_deg: float = 12.0
    prior_widen: float = 0.3
    prior_widen_max: float = 2.0
    chain_samples: int = 150
    chain_deg: float = 15.0
    chain_rounds: int = 2
    min_gain: float = 0.0
    message_samples: int = 64
    prior_follow: float = 0.0
    prior_follow_max: float = 0.5

    def __post_init__(self):
        for name in ("samples", "iterations", "candidates", "message_samples", "chain_samples",
                     "chain_rounds"):
            v = getattr(self, name)
            if not isinstance(v, (int, np.integer)) or v < (0 if name.startswith("chain") else 1):
                raise InputError(f"BP parameter {name} must be a whole number >= 1, got {v!r}")
            if v > BP_LIMITS[name]:   # before any work: beyond, memory or time runs out
                raise InputError(f"BP parameter {name} must be at most {BP_LIMITS[name]}, got "
                                 f"{v!r}")
        checks = {"lam": (0, 1), "a0": (0, 1), "neighbour_fraction": (0, 1),
                  "occluded_visible": (0, 1), "prior_follow": (0, 1),
                  "prior_follow_max": (0, 1)}
        for name, (lo, hi) in checks.items():
            v = getattr(self, name)
            if not (np.isfinite(v) and lo <= v <= hi) or (name in ("lam", "a0") and v == 0):
                raise InputError(f"BP parameter {name} must be in ({lo}, {hi}], got {v!r}")
        for name in ("sigma0", "rot_std0", "rot_std_min", "temperature", "chamfer_weight",
                     "flip_min_deg", "prior_deg", "chain_deg", "min_gain", "prior_widen"):
            v = getattr(self, name)
            if not (np.isfinite(v) and v >= 0) or (name in ("sigma0", "temperature") and v == 0):
                raise InputError(f"BP parameter {name} must be a positive number, got {v!r}")
        if not (np.isfinite(self.prior_widen_max) and self.prior_widen_max >= 1):
            raise InputError(f"BP parameter prior_widen_max must be a number >= 1, got "
                             f"{self.prior_widen_max!r}")


PRESETS = MappingProxyType({
    "paper": BPParams(),
    "fast": BPParams(samples=80, iterations=12, lam=0.75, candidates=24),
})


@dataclass(frozen=True, eq=False)
class PartBeliefs:
    """Final sample sets of every part.

    rotations : (P, N, 3, 3); origins : (P, N, 3); log_weights : (P, N) normalised.
    estimate_rotations : (P, 3, 3), estimate_origins : (P, 3) the pose
        estimate of each part: its heaviest sample.
    occluded : (P,) bool, parts found totally occluded.
    history : (2,) d_S of the estimate after the first and the last iteration.
    """

    rotations: np.ndarray
    origins: np.ndarray
    log_weights: np.ndarray
    estimate_rotations: np.ndarray
    estimate_origins: np.ndarray
    occluded: np.ndarray
    history: np.ndarray


@dataclass(frozen=True, eq=False)
class Candidates:
    """Posture candidates of one frame; they share one frontal projection.

    part_rotations : (K, P, 3, 3); local_rotations : (K, J, 3, 3);
    root : (K, 3); positions : (K, J, 3); flips : tuple of K tuples of parts.
    """

    part_rotations: np.ndarray
    local_rotations: np.ndarray
    root: np.ndarray
    positions: np.ndarray
    flips: tuple


class _Frame:
    """Everything about one frame that stays fixed during BP."""

    def __init__(self, body, camera, obs, geometry, params):
        self.body, self.camera, self.obs, self.params = body, camera, obs, params
        self.attach, self.end, caps = geometry
        self.order = np.argsort(body.joint, kind="stable")  # parents before children
        radius = body.cap_radius * camera.scale
        self.caps = [caps[body.cap_part == p] for p in range(body.n_parts)]
        # (3, 2 Cp) each part's capsule end points as columns, for part_ends
        self.cap_columns = [np.ascontiguousarray(c.reshape(-1, 3).T) for c in self.caps]
        self.radius = [radius[body.cap_part == p] for p in range(body.n_parts)]
        self.scorers = [sil.PartScorer(r, chamfer_weight=params.chamfer_weight)
                        for r in self.radius]
        self.children = [np.flatnonzero(body.parent == p) for p in range(body.n_parts)]
        self.neighbours = [([body.parent[p]] if body.parent[p] >= 0 else [])
                           + list(self.children[p]) for p in range(body.n_parts)]
        # the messages q -> p of BP: from parent to child, and from child to parent
        self.down = [(int(body.parent[p]), p) for p in range(body.n_parts) if body.parent[p] >= 0]
        self.up = [(int(q), p) for p in range(body.n_parts) for q in self.children[p]]
        # (L, M, N) float32 for each direction's messages, made once per frame:
        # an array of a megabyte made anew each iteration costs its page faults again
        self.psi_scratch = {}
        self.axis = body.axis_local()
        # the bend limits as bounds on the cosine of the angle between the axes
        lo, hi = body.bend_range.T
        self.bend_cos = [None if np.isnan(lo[c]) else
                         (np.cos(np.radians(lo[c])) + 1e-6, np.cos(np.radians(hi[c])) - 1e-6)
                         for c in range(body.n_parts)]
        # each part with all parts below it, and a scorer for their capsules together
        below = [[p] for p in range(body.n_parts)]
        for p in self.order[::-1]:
            if body.parent[p] >= 0:
                below[body.parent[p]].extend(below[p])
        self.subtree = [np.array(sorted(b)) for b in below]
        self.subtree_scorers = [sil.PartScorer(np.concatenate([self.radius[q] for q in b]),
                                               chamfer_weight=params.chamfer_weight)
                                for b in self.subtree]

    def part_ends(self, p, rotations, origins):
        """(N, 3, 3), (N, 3) poses of part p -> (N, Cp, 2, 2) capsule ends in pixels."""
        n = len(rotations)
        # R c for every pose and end point c in one (3N, 3) @ (3, 2 Cp) product
        turned = (rotations.reshape(-1, 3) @ self.cap_columns[p]).reshape(n, 3, -1)
        world = origins[:, None, :] + turned.transpose(0, 2, 1)
        return self.camera.project(world).reshape(n, -1, 2, 2)


class _PartMasks:
    """Every part's mask at one pose each, and how many parts cover each pixel.

    `update` re-renders only the parts whose pose changed (BP keeps most
    estimates from one iteration to the next); `others` and `others_xor` give
    the mask of the parts not listed, working inside the listed parts' boxes.
    """

    def __init__(self, frame):
        self.frame = frame
        w, h = frame.obs.size
        n = frame.body.n_parts
        self.count = np.zeros((h, w), dtype=np.uint8)
        self.crops = [np.zeros((0, 0), dtype=bool)] * n   # each part's mask in its box
        self.boxes = [(0, 0, 0, 0)] * n                  # (x0, y0, x1, y1)
        self.poses = [None] * n
        self.union_xor = int(np.count_nonzero(frame.obs.mask))  # |union xor S'|

    def update(self, rotations, origins):
        """Poses (P, 3, 3), (P, 3) of every part -> self."""
        changed = False
        for p, pose in enumerate(self.poses):
            if (pose is not None and np.array_equal(pose[0], rotations[p])
                    and np.array_equal(pose[1], origins[p])):
                continue
            x0, y0, x1, y1 = self.boxes[p]
            self.count[y0:y1, x0:x1] -= self.crops[p]
            ends = self.frame.part_ends(p, rotations[p:p + 1], origins[p:p + 1])[0]
            crop, box = sil.render_crop(ends, self.frame.radius[p], self.frame.obs.size)
            x0, y0, x1, y1 = box
            self.count[y0:y1, x0:x1] += crop
            self.crops[p], self.boxes[p] = crop, box
            self.poses[p] = (rotations[p].copy(), origins[p].copy())
            changed = True
        if changed:
            self.union_xor = int(np.count_nonzero((self.count > 0) ^ self.frame.obs.mask))
        return self

    def others(self, parts, box):
        """(y1 - y0, x1 - x0) bool over box (x0, y0, x1, y1): covered by a part not in `parts`."""
        x0, y0, x1, y1 = box
        count = self.count[y0:y1, x0:x1]
        left = None
        for q in parts:
            qx0, qy0, qx1, qy1 = self.boxes[q]
            ix0, iy0, ix1, iy1 = max(x0, qx0), max(y0, qy0), min(x1, qx1), min(y1, qy1)
            if ix0 >= ix1 or iy0 >= iy1:
                continue
            if left is None:
                left = count.copy()
            left[iy0 - y0:iy1 - y0, ix0 - x0:ix1 - x0] -= \
                self.crops[q][iy0 - qy0:iy1 - qy0, ix0 - qx0:ix1 - qx0]
        return (count if left is None else left) > 0

    def others_in(self, parts, box):
        """(`others(parts, box)`, `others_xor(parts)`); the count comes from the
        mask when the box holds every listed part, as it mostly does."""
        mask = self.others(parts, box)
        x0, y0, x1, y1 = box
        if all(not self.crops[q].size or (x0 <= self.boxes[q][0] and y0 <= self.boxes[q][1]
                                          and self.boxes[q][2] <= x1 and self.boxes[q][3] <= y1)
               for q in parts):
            obs = self.frame.obs.mask[y0:y1, x0:x1]
            before = np.count_nonzero((self.count[y0:y1, x0:x1] > 0) ^ obs)
            return mask, self.union_xor - before + int(np.count_nonzero(mask ^ obs))
        return mask, self.others_xor(parts)

    def others_xor(self, parts):
        """|others xor S'| in pixels, others the mask of the parts not in `parts`."""
        boxes = [self.boxes[q] for q in parts if self.crops[q].size]
        if not boxes:
            return self.union_xor
        box = (min(b[0] for b in boxes), min(b[1] for b in boxes),
               max(b[2] for b in boxes), max(b[3] for b in boxes))
        x0, y0, x1, y1 = box
        obs = self.frame.obs.mask[y0:y1, x0:x1]
        before = np.count_nonzero((self.count[y0:y1, x0:x1] > 0) ^ obs)
        return self.union_xor - before + int(np.count_nonzero(self.others(parts, box) ^ obs))

    def union(self):
        """(H, W) bool, the whole body's mask."""
        return self.count > 0

    def visible(self, p):
        """(pixels of part p that no other part covers, pixels of part p)."""
        crop = self.crops[p]
        x0, y0, x1, y1 = self.boxes[p]
        return (np.count_nonzero(crop & (self.count[y0:y1, x0:x1] == 1)),
                np.count_nonzero(crop))


def logsumexp(a, axis=None):
    """log(sum(exp(a))) along `axis`, stable; -inf where every term is -inf."""
    m = np.max(a, axis=axis, keepdims=True)
    m = np.where(np.isfinite(m), m, 0.0)
    out = np.log(np.sum(np.exp(a - m), axis=axis, keepdims=True)) + m
    return out.squeeze(axis) if axis is not None else float(out.squeeze())


def _logsumexp_blocks(a):
    """(L, M, N) C-contiguous float32 -> (L, N) log(sum(exp)) over M, using `a`
    as scratch space; OpenCV's float32 exp, 4 times as fast as numpy's (it
    agrees to 4e-7). Stage 3's messages are most of such sums."""
    if a.dtype != np.float32 or a.ndim != 3 or not a.flags.c_contiguous:
        raise ValueError("_logsumexp_blocks needs a C-contiguous (L, M, N) float32 array")
    m = a.max(axis=1)                                       # (L, N)
    m[~np.isfinite(m)] = 0.0
    a -= m[:, None]
    flat = a.reshape(-1, a.shape[2])
    cv2.exp(flat, flat)
    with np.errstate(divide="ignore"):  # a column of -inf: log 0 = -inf, as it should
        return np.log(a.sum(axis=1)) + m


def _cumulative(log_w):
    """(..., N) log weights -> (..., N) cumulative normalised weights, the last exactly 1."""
    c = np.cumsum(np.exp(log_w - logsumexp(log_w, axis=-1)[..., None]), axis=-1)
    c[..., -1] = 1.0
    return c


def _systematic(cumulative, n, rng):
    """n indices drawn by systematic resampling from each row of (..., N)
    cumulative weights -> (..., n)."""
    if cumulative.ndim == 1:
        return np.searchsorted(cumulative, (rng.random() + np.arange(n)) / n)
    rows = cumulative.reshape(-1, cumulative.shape[-1])
    u = (rng.random((len(rows), 1)) + np.arange(n)) / n                  # (R, n) in [0, 1)
    # one search over the rows laid end to end, row r shifted to (r, r + 1]
    shift = np.arange(len(rows))[:, None]
    idx = np.searchsorted((rows + shift).ravel(), (u + shift).ravel()).reshape(len(rows), n)
    idx -= shift * rows.shape[1]
    np.clip(idx, 0, rows.shape[1] - 1, out=idx)   # u = 0 exactly finds the row before
    return idx.reshape(cumulative.shape[:-1] + (n,))


def _score_all(frame, masks, rots, origs, prior, temperature):
    """log φ + log prior of sample poses of every part, the others at `masks`' poses.

    masks : _PartMasks at the estimate; rots : (P, N, 3, 3), origs : (P, N, 3) -> (P, N).
    """
    out = np.empty(rots.shape[:2])
    for p in range(frame.body.n_parts):
        out[p] = _score_part(frame, masks, p, rots[p], origs[p], prior, temperature)
    return out


def _score_part(frame, masks, p, rots, origs, prior, temperature):
    """(N,) log φ + log prior of poses (N, 3, 3), (N, 3) of part p, the others at `masks`."""
    obs = frame.obs
    scorer = frame.scorers[p]
    ends = frame.part_ends(p, rots, origs)
    box = scorer.box(ends, frame.radius[p], obs.size)
    others, base = masks.others_in((p,), box)
    d = scorer.score(ends, scorer.maps(obs, others, box), obs, float(base))
    return -d / temperature + prior(p, rots)


def _chain_search(frame, masks, est_r, est_o, prior, params, rng):
    """Turn whole limbs before BP: each part with everything below it (§10 spirit).

    BP moves one part at a time, so a leg that must swing as a whole (thigh,
    shank and foot) is slow to find. Here, parents first, each part's subtree
    turns rigidly about the part's origin by `chain_samples` random turns
    (spread `chain_deg`, halved each of `chain_rounds` rounds), scored with the capsules of the
    whole subtree against the other parts; the best turn is kept. `masks`
    (_PartMasks) follows the estimates. Returns new (P, 3, 3), (P, 3) estimates.

    The trunk turns too, with the head and both arms: a torso bent or turned
    away from the reference's otherwise carries the shoulders, and with them
    the arms' origins, to the wrong place, which BP's part-by-part moves do
    not undo (on the bench this took 0.1-0.5 px off the 2-D joint error of
    the cases tried and up to 0.3 deg off the posture error, and lost on none).
    """
    est_r, est_o = est_r.copy(), est_o.copy()
    n = params.chain_samples
    masks.update(est_r, est_o)
    for spread in params.chain_deg * 0.5 ** np.arange(params.chain_rounds):
        for p in frame.order[1:]:
            sub = frame.subtree[p]
            turn = rot.axis_angle_to_matrix(rng.normal(0, np.radians(spread), (n, 3)))
            turn[0] = np.eye(3)
            o = est_o[p]
            # world capsule ends of the subtree at its current pose, then turned
            pts = np.concatenate([est_o[q] + np.einsum("ab,ckb->cka", est_r[q], frame.caps[q])
                                  for q in sub])                       # (Cs, 2, 3)
            # every turn times every point in one (3N, 3) @ (3, 2 Cs) product
            moved = o + (turn.reshape(-1, 3) @ (pts - o).reshape(-1, 3).T).reshape(
                n, 3, -1).transpose(0, 2, 1).reshape(n, -1, 2, 3)        # (N, Cs, 2, 3)
            ends = frame.camera.project(moved)
            scorer = frame.subtree_scorers[p]
            box = scorer.box(ends, scorer.radius, frame.obs.size)
            others, base = masks.others_in(sub, box)
            d = scorer.score(ends, scorer.maps(frame.obs, others, box), frame.obs, float(base))
            score = -d / params.temperature + prior(p, turn @ est_r[p])
            best = int(np.argmax(score))
            if best:
                r = turn[best]
                for q in sub:
                    est_r[q] = r @ est_r[q]
                    est_o[q] = o + r @ (est_o[q] - o)
                masks.update(est_r, est_o)
    return est_r, est_o


def _keep_unless_better(frame, masks, est_r, est_o, init_r, params):
    """Each part keeps its initial rotation unless its estimate fits the image better.

    The smallest correction that explains the image (the spirit of E_D): a
    part whose estimated pose beats the initial (reference) pose by less than
    `min_gain` nats of φ, scored with the other parts at their estimates, goes
    back to the initial rotation. Returns (P, 3, 3).
    """
    est_r = est_r.copy()
    masks.update(est_r, est_o)
    for p in frame.order:
        s = _estimate_vs_initial(frame, masks, p, est_r, est_o, init_r, params)
        if s[0] - s[1] < params.min_gain:
            est_r[p] = init_r[p]
    return est_r


def _estimate_vs_initial(frame, masks, p, est_r, est_o, init_r, params):
    """(2,) log φ of part p at its estimate and at its initial rotation (both
    at the estimate's origin), the other parts at `masks`, no prior."""
    return _score_part(frame, masks, p, np.stack([est_r[p], init_r[p]]),
                       np.stack([est_o[p]] * 2), lambda q, r: 0.0, params.temperature)


def _occluded(frame, masks, est_r, est_o, init_r, params):
    """(P,) bool: the parts totally occluded at their estimates (§10).

    A part with less than `occluded_visible` of its area uncovered by the
    others is hidden, and its estimate is not held by the image: it is kept
    at its initial (reference) pose, unless that pose fits the image worse
    than the estimate does (scored with the other parts at their estimates).
    A raised arm that the performer has lowered in front of the body is
    hidden where it is, and sticks out of the silhouette where the reference
    has it. On the fast bench this took 0.1-0.2 px off the 2-D error of golf
    64_06, the kicks, the pitch and the Taichi-length case, and the selected
    posture was lower on nine of twelve cases (by up to 0.3 deg, 64_06) and
    at most 0.06 deg higher on three; asking the initial pose to fit worse
    by a margin (0.1 nat) did as well on the posture and worse on the
    side view's boundaries (2.3 -> 2.7 frames).
    """
    masks.update(est_r, est_o)
    occluded = np.zeros(frame.body.n_parts, dtype=bool)
    for p in range(frame.body.n_parts):
        visible, area = masks.visible(p)
        if area and visible / area < params.occluded_visible:
            s = _estimate_vs_initial(frame, masks, p, est_r, est_o, init_r, params)
            occluded[p] = s[1] >= s[0]
    return occluded


def _turned(r, v):
    """(N, 3, 3) rotations times one (3,) vector -> (N, 3), as one (3N, 3) @ (3,) product."""
    return (r.reshape(-1, 3) @ v).reshape(-1, 3)


def _log_psi(frame, links, down, sender, receiver, sigma, log_a, weights):
    """(L, M, N) float32 log ψ + the (L, M) weights of the senders' M samples,
    for L links (q, p) at once, against the receivers' N samples.

    sender, receiver : (rotations (L, M|N, 3, 3), origins (L, M|N, 3)) of
    each link's two sides; down : the senders are the receivers' parents.
    log ψ = -|joint - origin|² / σ², plus log a where the bend is out of the
    child's range, the joint being the parent's attachment point of the
    child, the origin the child's. The array is the frame's scratch space for
    that direction: the next call overwrites it.
    """
    (sr, so), (rr, ro) = sender, receiver
    child = [p if down else q for q, p in links]
    # one (3M, 3) @ (3,) product per link: as fast as one einsum over all, and
    # the same digits as a link at a time
    if down:
        a = so + np.stack([_turned(r, frame.attach[c]) for r, c in zip(sr, child)])
        b = ro
    else:
        a = so
        b = ro + np.stack([_turned(r, frame.attach[c]) for r, c in zip(rr, child)])
    # -s|a - b|² = a·(2s b) - s|a|² - s|b|²: one matrix product of (M, 5) and
    # (5, N) per link; about the receiver's first sample, so that float32
    # keeps the digits
    centre = b[:, :1]
    a, b = a - centre, b - centre
    s = 1.0 / (sigma * sigma)
    n_links, m, n = len(links), a.shape[1], b.shape[1]
    left = np.empty((n_links, m, 5), dtype=np.float32)
    left[..., :3] = a
    left[..., 3] = weights - s * rot.dot_last(a, a)
    left[..., 4] = 1.0
    right = np.empty((n_links, 5, n), dtype=np.float32)
    right[:, :3] = (2.0 * s) * b.transpose(0, 2, 1)
    right[:, 3] = 1.0
    right[:, 4] = -s * rot.dot_last(b, b)
    shape = (n_links, m, n)
    if frame.psi_scratch.get(down, np.empty(0)).shape != shape:
        frame.psi_scratch[down] = np.empty(shape, dtype=np.float32)
    out = np.matmul(left, right, out=frame.psi_scratch[down])
    for i, ((q, p), c) in enumerate(zip(links, child)):
        bounds = frame.bend_cos[c]
        if bounds is not None:
            # the angle between the axes in [lo, hi]  <=>  its cosine in [cos hi, cos lo]
            cos = _turned(sr[i], frame.axis[q]).astype(np.float32) \
                @ _turned(rr[i], frame.axis[p]).astype(np.float32).T
            np.add(out[i], np.float32(log_a), out=out[i],
                   where=(cos > bounds[0]) | (cos < bounds[1]))
    return out


def _messages(frame, msgs, log_phi, rots, orig, new_r, new_o, sigma, log_a, m):
    """Contributions (eq. 9) to the new samples, from the old samples and messages.

    msgs : {(q, p): (N,) log contribution of q to p's old samples}; log_phi :
    (P, N) old similarities; rots, orig the old samples, new_r, new_o the new
    ones; m : message_samples. Returns the same dict for the new samples.
    """
    out = {}
    for links in (frame.down, frame.up):
        if not links:  # a body of one part
            continue
        # q -> p: a sum over q's old samples, weighted by q's other incoming messages
        inc = np.empty((len(links), log_phi.shape[1]))
        for i, (q, p) in enumerate(links):
            inc[i] = log_phi[q]
            for h in frame.neighbours[q]:
                if h != p and (h, q) in msgs:
                    inc[i] += msgs[(h, q)]
        # eq. 9's sum is carried by q's heaviest samples: keep those
        tops = _top(inc, m)
        incs = np.take_along_axis(inc, tops, axis=1)                        # (L, M)
        q, p = (np.array(side) for side in zip(*links))
        lp = _log_psi(frame, links, links is frame.down, (rots[q[:, None], tops],
                      orig[q[:, None], tops]), (new_r[p], new_o[p]), sigma, log_a, incs)
        for link, total in zip(links, _logsumexp_blocks(lp)):
            out[link] = total
    return out


def _top(weights, m):
    """(L, min(m, N)) indices of the m largest entries of each row of (L, N) weights."""
    if weights.shape[1] <= m:
        return np.broadcast_to(np.arange(weights.shape[1]), weights.shape)
    return np.argpartition(weights, -m, axis=1)[:, -m:]


def _prior_centre(body, axis, init_r, est_r, p, follow):
    """Centre of part p's prior (BPParams.prior_follow): (3, 3) rotation for a
    full-frame part, else (3,) unit axis direction. axis : (P, 3) local part
    axes; init_r, est_r : (P, 3, 3) initial and current part rotations."""
    q = body.parent[p]
    own = init_r[p] if body.full_frame[p] else init_r[p] @ axis[p]
    if follow == 0 or q < 0:  # the world centre, as on most frames: nothing to carry
        return own if body.full_frame[p] else own / np.linalg.norm(own)
    # the parent's turn from its initial pose, which a following centre takes on
    carry = est_r[q] @ init_r[q].T
    if body.full_frame[p]:
        return carry @ own if follow >= 0.5 else own
    centre = (1.0 - follow) * own + follow * (carry @ own)
    return centre / np.linalg.norm(centre)


def estimate_parts(obs, camera, body, init_rotations, init_origins, geometry, params=None, *,
                   rng=None):
    """Belief propagation over the body parts of one frame (§6.1–6.2).

    Parameters
    ----------
    obs : silhouette.Observation of the frame.
    camera : Camera.
    body : Body.
    init_rotations : (M, P, 3, 3) initial part rotations (M initial postures:
        the reference at C(t'), and optionally the previous frame's result).
    init_origins : (M, P, 3) initial part origins.
    geometry : (attach, end, capsules) from Body.part_geometry at the reference.
    params : BPParams.
    rng : seed or Generator.

    Returns
    -------
    PartBeliefs
    """
    params = params or BPParams()
    rng = np.random.default_rng(rng)
    frame = _Frame(body, camera, obs, geometry, params)
    n, n_parts = params.samples, body.n_parts
    init_rotations = np.asarray(init_rotations, float).reshape(-1, n_parts, 3, 3)
    init_origins = np.asarray(init_origins, float).reshape(-1, n_parts, 3)
    log_b = np.full((n_parts, n), -np.log(n))
    msgs = {}  # (j, i) -> (N,) log contribution of j to the samples of i
    sigma, log_a = params.sigma0, np.log(params.a0)
    history = []

    est_r = init_rotations[0]  # the parents' estimates the prior follows (see BPParams)

    def prior(p, r):
        """(N,) log prior of part p's sample rotations (N, 3, 3)."""
        if params.prior_deg <= 0:
            return 0.0
        centre = _prior_centre(body, frame.axis, init_rotations[0], est_r, p,
                               params.prior_follow)
        if body.full_frame[p]:
            ang = rot.rotation_angle(r, centre)
        else:
            ang = rot.direction_angle(_turned(r, frame.axis[p]), centre)
        return -0.5 * (ang / params.prior_deg) ** 2

    masks = _PartMasks(frame)  # the parts at the current estimate
    starts_r, starts_o = init_rotations, init_origins
    if params.chain_samples:
        cr, co = _chain_search(frame, masks, init_rotations[0], init_origins[0], prior, params,
                               rng)
        starts_r = np.concatenate([cr[None], init_rotations])
        starts_o = np.concatenate([co[None], init_origins])
    # iteration 0: every starting posture, jittered (as many as there are samples)
    m = min(len(starts_r), n)
    pick = np.arange(n) % m
    rots = np.swapaxes(starts_r[pick], 0, 1).copy()  # (P, N, 3, 3)
    orig = np.swapaxes(starts_o[pick], 0, 1).copy()  # (P, N, 3)
    rot_std = np.radians(params.rot_std0)
    rots[:, m:] = rot.axis_angle_to_matrix(rng.normal(0, rot_std, (n_parts, n - m, 3))) \
        @ rots[:, m:]
    est_r, est_o = starts_r[0].copy(), starts_o[0].copy()
    for k in range(params.iterations):
        if k > 0:
            # step 1: harden the constraints
            sigma *= params.lam
            log_a /= params.lam
            rot_std = max(rot_std * params.lam, np.radians(params.rot_std_min))
            # step 2: new samples from the own belief and the neighbours' beliefs;
            # first every random draw, in a fixed order
            cum = _cumulative(log_b)
            sel = _systematic(cum, n, rng)                                  # (P, N)
            rot_noise = rng.normal(0, rot_std, (n_parts, n, 3))
            pos_noise = rng.normal(0, sigma * 0.5, (n_parts, n, 2))
            use = rng.random((n_parts, n)) < params.neighbour_fraction
            use[:, 0] = False
            which = rng.random((n_parts, n))  # which neighbour, if any, proposes the origin
            proposals = []  # (p, q, samples of p whose origin comes from q, q's samples)
            for p in range(n_parts):
                nb = frame.neighbours[p]
                src = (which[p] * len(nb)).astype(np.intp)
                for i, q in enumerate(nb):
                    take = use[p] & (src == i)
                    count = int(np.count_nonzero(take))
                    if count:
                        proposals.append((p, q, take, _systematic(cum[q], count, rng)))
            parts = np.arange(n_parts)[:, None]
            new_r = rot.axis_angle_to_matrix(rot_noise) @ rots[parts, sel]
            # position noise in the image plane only: depth is not seen, and
            # noise there would pull connected parts (through ψ) at random
            new_o = orig[parts, sel] + pos_noise @ frame.camera.rotation[:2]
            # the current estimate survives unchanged, so no iteration loses it
            new_r[:, 0], new_o[:, 0] = est_r, est_o
            for p, q, take, sq in proposals:
                if q == body.parent[p]:  # parent's attachment point
                    new_o[p, take] = orig[q, sq] + _turned(rots[q, sq], frame.attach[p])
                else:                    # a child's origin, back along it
                    new_o[p, take] = orig[q, sq] - _turned(new_r[p, take], frame.attach[q])
            # step 3: contributions (eq. 9), from the previous iteration's samples
            msgs = _messages(frame, msgs, log_phi, rots, orig, new_r, new_o, sigma, log_a,
                             params.message_samples)
            rots, orig = new_r, new_o
        # similarity of every sample, the other parts at the current estimate
        masks.update(est_r, est_o)
        log_phi = _score_all(frame, masks, rots, orig, prior, params.temperature)
        # step 4: beliefs (eqs. 10-11)
        log_b = log_phi.copy()
        for p in range(n_parts):
            for q in frame.neighbours[p]:
                if (q, p) in msgs:
                    log_b[p] += msgs[(q, p)]
        log_b -= logsumexp(log_b, axis=1)[:, None]
        best = np.argmax(log_b, axis=1)
        est_r = rots[np.arange(n_parts), best]
        est_o = orig[np.arange(n_parts), best]
        if k in (0, params.iterations - 1):
            history.append(sil.silhouette_distance(masks.update(est_r, est_o).union(), obs,
                                                   chamfer_weight=params.chamfer_weight))
    if params.min_gain > 0:
        est_r = _keep_unless_better(frame, masks, est_r, est_o, init_rotations[0], params)
    occluded = _occluded(frame, masks, est_r, est_o, init_rotations[0], params)
    return PartBeliefs(rots, orig, log_b, est_r, est_o, occluded, np.array(history))


def posture_candidates(beliefs, body, camera, init_rotations, init_origins, init_local,
                       geometry, *, count=30, flip_min_deg=6.0, length_sigma_px=1.5,
                       depth_prior_deg=4.0):
    """Posture candidates from part beliefs (§6.3).

    Parameters
    ----------
    beliefs : PartBeliefs.
    init_rotations : (P, 3, 3), init_origins : (P, 3) the initial (reference)
        part poses, whose depth signs the first candidate keeps.
    init_local : (J, 3, 3) the initial posture's local rotations (internal
        joints of rigid parts keep them).
    geometry : (attach, end, capsules) as for estimate_parts.
    count : number of candidates K.
    length_sigma_px, depth_prior_deg : how a part's depth is read from its
        projected length (see `_depth`).

    The root part takes the direction of its estimate's axis but keeps the
    initial pose's twist about that axis, and a part's depth stays close to
    the initial pose's unless its projected length says clearly otherwise
    (`depth_prior_deg` 4°): a silhouette shows neither well, and BP's values
    for them were further from the truth than the reference's on the bench
    (at 15° and with BP's twist, golf 64_02's selected posture was 4.96° off
    on the frames inside the reference, with these 4.64°; the deviated golf
    cases' best candidate at the true moment moved by -0.1°).

    Returns
    -------
    Candidates
    """
    attach, end, _ = geometry
    n_parts = body.n_parts
    view = camera.rotation  # rows right, up, forward
    order = np.argsort(body.joint, kind="stable")
    # each part's projected axis, from its estimate (occluded: the initial pose)
    use_r = np.where(beliefs.occluded[:, None, None], init_rotations, beliefs.estimate_rotations)
    e2d = np.einsum("pab,pb->pa", use_r, end) @ view[:2].T
    root = order[0]
    root_r, root_o = init_rotations[root], init_origins[root]
    if not beliefs.occluded[root]:
        root_o = beliefs.estimate_origins[root]
        root_r = rot.rotation_between(init_rotations[root] @ end[root],
                                      beliefs.estimate_rotations[root] @ end[root]) @ root_r
    # the out-of-image-plane component of each axis, and the reference's sign
    length = np.linalg.norm(end, axis=1)
    ref_depth = np.einsum("pab,pb->pa", init_rotations, end) @ view[2]
    sign = np.where(ref_depth >= 0, 1.0, -1.0)
    depth = _depth(np.linalg.norm(e2d, axis=1), length, np.abs(ref_depth),
                   length_px=camera.scale, sigma_px=length_sigma_px, sigma_deg=depth_prior_deg)
    inplane = np.linalg.norm(e2d, axis=1)
    e2d = e2d * (np.sqrt(np.maximum(length ** 2 - depth ** 2, 0.0))
                 / np.maximum(inplane, 1e-12))[:, None]
    out_of_plane = np.degrees(np.arcsin(np.clip(depth / np.maximum(length, 1e-12), 0, 1)))
    # a flip about the parent joint keeps the projection only when the part's
    # children hang on its axis (not the torso, whose arms attach off it)
    on_axis = np.ones(n_parts, dtype=bool)
    unit = end / np.maximum(length, 1e-12)[:, None]
    for c in range(n_parts):
        p = body.parent[c]
        if p >= 0:
            a = attach[c]
            on_axis[p] &= np.linalg.norm(a - (a @ unit[p]) * unit[p]) < 0.02
    flippable = [p for p in np.argsort(-out_of_plane)
                 if p != root and on_axis[p] and out_of_plane[p] >= flip_min_deg]
    flips = [()]
    for k in range(1, len(flippable) + 1):
        if len(flips) >= count:
            break
        combos = sorted(itertools.combinations(flippable, k),
                        key=lambda c: -sum(out_of_plane[list(c)]))
        flips.extend(combos[:count - len(flips)])
    signs = np.tile(sign, (len(flips), 1))
    for c, flip in enumerate(flips):
        signs[c, list(flip)] *= -1
    want = (e2d @ view[:2])[None] + (signs * depth)[..., None] * view[2]   # (K, P, 3)
    have = np.einsum("pab,pb->pa", init_rotations, end)
    part_r = rot.rotation_between(np.broadcast_to(have, want.shape), want) @ init_rotations
    part_r[:, root] = root_r
    local = body.pose_parts(init_local[None], part_r)
    roots = np.tile(root_o, (len(flips), 1))
    _, positions = body.skeleton.forward_kinematics(local, roots)
    return Candidates(part_r, local, roots, positions, tuple(tuple(int(v) for v in f)
                                                             for f in flips))


def _depth(projected, length, ref_depth, *, length_px, sigma_px, sigma_deg):
    """Depth extent of each part's axis from its projected length, (P,) metres.

    Foreshortening tells depth badly for a part near the image plane (a 40 px
    limb turned 13° in depth is 1 px shorter), so the depth is the MAP value
    between the projected length (noise `sigma_px` pixels) and the initial
    posture's depth (prior s.d. `sigma_deg` of turn), on a grid.
    """
    u = np.linspace(0.0, 1.0, 129)                          # depth / length
    d = length[:, None] * u[None, :]                        # (P, G)
    proj = np.sqrt(np.maximum(length[:, None] ** 2 - d ** 2, 0.0))
    fit = ((proj - projected[:, None]) * length_px / sigma_px) ** 2
    ang = np.arcsin(u)[None, :] - np.arcsin(np.clip(ref_depth / np.maximum(length, 1e-12),
                                                    0, 1))[:, None]
    prior = (ang / np.radians(sigma_deg)) ** 2
    return d[np.arange(len(length)), np.argmin(fit + prior, axis=1)]


def widened_prior(params, obs, camera, body, local_rotations, root):
    """`params` with prior_deg widened by the initial posture's mismatch, and
    prior_follow set by it (BPParams)."""
    if params.prior_widen <= 0 or params.prior_deg <= 0:
        return params
    mask = sil.posture_mask(body, local_rotations, root, camera)
    mismatch = np.count_nonzero(mask ^ obs.mask) / obs.area
    factor = float(np.clip(mismatch / params.prior_widen, 1.0, params.prior_widen_max))
    share = (factor - 1.0) / (params.prior_widen_max - 1.0) if params.prior_widen_max > 1 else 0.0
    if factor == 1.0 and params.prior_follow == 0.0:
        return params
    return dataclasses.replace(params, prior_deg=params.prior_deg * factor,
                               prior_follow=params.prior_follow_max * share)


def frame_candidates(obs, camera, body, local_rotations, root, params=None, *, previous=None,
                     rng=None):
    """Stage 3 for one frame: BP from the reference posture, then candidates.

    Parameters
    ----------
    obs : Observation; camera : Camera; body : Body.
    local_rotations : (J, 3, 3), root : (3,) the initial posture T(B_C(t')).
    previous : optional (J, 3, 3), (3,) the previous frame's selected posture,
        used as a second initial estimate (§10: when the reference is far off).

    Returns
    -------
    (Candidates, PartBeliefs)
    """
    params = widened_prior(params or BPParams(), obs, camera, body, local_rotations, root)
    g, x = body.skeleton.forward_kinematics(local_rotations, root)
    geometry = body.part_geometry(g, x)
    r0, o0 = body.part_frames(g, x)
    inits_r, inits_o = [r0], [o0]
    if previous is not None:
        gp, xp = body.skeleton.forward_kinematics(*previous)
        rp, op = body.part_frames(gp, xp)
        inits_r.append(rp)
        inits_o.append(op)
    beliefs = estimate_parts(obs, camera, body, np.stack(inits_r), np.stack(inits_o), geometry,
                             params, rng=rng)
    cands = posture_candidates(beliefs, body, camera, r0, o0, local_rotations, geometry,
                               count=params.candidates, flip_min_deg=params.flip_min_deg)
    return cands, beliefs
