"""Stage 4 (§7): performer boundaries, the refinement DP, the whole stage."""

import time

import numpy as np
import pytest

from sportsreg.core import pipeline, rotations as rot
from sportsreg.core.body import Body
from sportsreg.core.boundaries import reference_boundaries
from sportsreg.core.errors import InputError, SportsRegError, SportsRegWarning
from sportsreg.core.motion import resample
from sportsreg.core.refine import (RefineParams, Refinement, band_limits, performer_boundaries,
                                   posture_costs, refine, refine_dp, refine_segments,
                                   smooth_deviations)
from sportsreg.core.skeleton import Skeleton

from mocap import take as _take  # tests/core/mocap.py


# ------------------------------------------------------------------ the oracle

def naive_dp(cost, lo, w, lam, step_cost=None):
    """Eqs. 15–17 by plain loops over every (t', t, l) and predecessor (i, k').

    step_cost (w + 2,): added per step C(t') - C(t'-1) (the slope prior)."""
    pay = np.zeros(w + 2) if step_cost is None else step_cost
    nv, nb, k = cost.shape
    D, back = {}, {}
    for r in range(nb):
        for l in range(k):
            D[0, lo[0] + r, l] = cost[0, r, l]
    for tp in range(1, nv):
        for r in range(nb):
            t = lo[tp] + r
            for l in range(k):
                a = cost[tp, r, l]
                best, arg = np.inf, None
                if np.isfinite(a):
                    for i in range(w + 1):
                        s = t - 1 - i
                        if not 0 <= s - lo[tp - 1] < nb:
                            continue
                        for kk in range(k):
                            prev = D[tp - 1, s, kk]
                            if not np.isfinite(prev):
                                continue
                            v = (prev + lam * (a - cost[tp - 1, s - lo[tp - 1], kk]) ** 2
                                 + pay[i + 1])
                            if v < best:
                                best, arg = v, (s, kk)
                D[tp, t, l] = a + best
                back[tp, t, l] = arg
    total, r, l = min((D[nv - 1, lo[nv - 1] + r, l], r, l) for r in range(nb) for l in range(k))
    if not np.isfinite(total):
        return None
    C, S = [lo[nv - 1] + r], [l]
    for tp in range(nv - 1, 0, -1):
        s, kk = back[tp, C[-1], S[-1]]
        C.append(s)
        S.append(kk)
    return np.array(C[::-1]), np.array(S[::-1]), total


# ------------------------------------------------------------ hand-worked DP

def test_dp_two_frames_by_hand():
    # Two video frames, reference frames 0..2, two candidates, w = 1, λ = 0.5.
    # Frame 0 is pinned to t = 0: d_c(0, 0, ·) = [10, 4].
    # Frame 1 may be t = 1 or 2: d_c(1, 1, ·) = [5, 9], d_c(1, 2, ·) = [6, 3].
    # D(1, t, l) = d_c + min_k' [D(0, 0, k') + 0.5 (d_c - d_c(0, 0, k'))^2]:
    #   t=1 l=0: 5 + min(10 + 12.5, 4 + 0.5) = 9.5     t=1 l=1: 9 + min(10.5, 16.5) = 19.5
    #   t=2 l=0: 6 + min(18, 6) = 12                     t=2 l=1: 3 + min(34.5, 4.5) = 7.5
    # so the path is C = [0, 2], candidates [1, 1], total 7.5.
    inf = np.inf
    cost = np.array([[[10, 4], [inf, inf]],
                     [[5, 9], [6, 3]]], dtype=float)
    lo = np.array([0, 1])
    C, sel, total = refine_dp(cost, lo, w=1, lam=0.5)
    assert C.tolist() == [0, 2]
    assert sel.tolist() == [1, 1]
    assert total == pytest.approx(7.5)


def test_dp_smoothness_changes_the_choice():
    # Three frames pinned to t = 0, 1, 2 (w = 0), two candidates.
    # d_c = [[2, 3], [9, 4], [2, 7]]. With λ = 0, each frame takes its lowest:
    # candidates [0, 1, 0], total 2 + 4 + 2 = 8. With λ = 1 the jumps cost:
    #   [0,1,0]: 8 + (4-2)^2 + (2-4)^2 = 16;  [1,1,1]: 3+4+7 + 1 + 9 = 24;
    #   [0,1,1]: 13 + 4 + 9 = 26;  [1,1,0]: 9 + 1 + 4 = 14  <- best
    #   [0,0,0]: 13 + 49 + 49;  the rest are worse.
    cost = np.array([[[2, 3]], [[9, 4]], [[2, 7]]], dtype=float)
    lo = np.array([0, 1, 2])
    C, sel, total = refine_dp(cost, lo, w=0, lam=0.0)
    assert sel.tolist() == [0, 1, 0] and total == pytest.approx(8.0)
    C, sel, total = refine_dp(cost, lo, w=0, lam=1.0)
    assert C.tolist() == [0, 1, 2]
    assert sel.tolist() == [1, 1, 0] and total == pytest.approx(14.0)


def test_dp_window_limits_the_step():
    # Frame 1 would like t = 3 (cost 0) but w = 1 allows only t <= 2.
    inf = np.inf
    cost = np.array([[[0.0], [inf], [inf], [inf]],
                     [[inf], [5.0], [7.0], [0.0]]])
    lo = np.array([0, 0])
    C, _, total = refine_dp(cost, lo, w=1, lam=0.0)
    assert C.tolist() == [0, 1] and total == pytest.approx(5.0)
    C, _, total = refine_dp(cost, lo, w=2, lam=0.0)
    assert C.tolist() == [0, 3] and total == pytest.approx(0.0)


def test_dp_no_path_is_an_error():
    inf = np.inf
    cost = np.array([[[1.0]], [[inf]]])
    with pytest.raises(SportsRegError):
        refine_dp(cost, np.array([0, 1]), w=1, lam=0.1)


@pytest.mark.parametrize("seed", range(40))
def test_dp_matches_naive_oracle(seed):
    rng = np.random.default_rng(seed)
    nv, nb, k = int(rng.integers(2, 6)), int(rng.integers(1, 6)), int(rng.integers(1, 5))
    w = int(rng.integers(0, 3))
    lam = float(rng.choice([0.0, 0.01, 0.3, 2.0]))
    lo = np.cumsum(rng.integers(0, 3, nv))
    cost = rng.random((nv, nb, k)) * 30
    cost[rng.random(cost.shape) < 0.15] = np.inf
    # half the cases with a slope prior (step costs of the size of the costs)
    pay = None if seed % 2 else rng.random(w + 2) * 20
    want = naive_dp(cost, lo, w, lam, pay)
    if want is None:
        with pytest.raises(SportsRegError):
            refine_dp(cost, lo, w=w, lam=lam, step_cost=pay)
        return
    C, sel, total = refine_dp(cost, lo, w=w, lam=lam, step_cost=pay)
    assert C.tolist() == want[0].tolist()
    assert sel.tolist() == want[1].tolist()
    assert total == pytest.approx(want[2], rel=1e-12)


def test_dp_matches_oracle_on_bigger_band():
    rng = np.random.default_rng(7)
    nv, nb, k, w = 6, 12, 6, 3
    lo = np.arange(nv) * 2
    cost = rng.random((nv, nb, k)) * 40
    for lam in (0.0, 0.05, 1.0):
        want = naive_dp(cost, lo, w, lam)
        C, sel, total = refine_dp(cost, lo, w=w, lam=lam)
        assert (C.tolist(), sel.tolist()) == (want[0].tolist(), want[1].tolist())
        assert total == pytest.approx(want[2], rel=1e-12)


@pytest.mark.parametrize("seed", range(5))
def test_envelope_is_the_minimum_over_all_candidates(seed):
    from sportsreg.core.refine import _envelope
    rng = np.random.default_rng(seed)
    rows, k, lam = 30, 40, 0.5
    dc = rng.random((rows, k)) * 30
    D = rng.random((rows, k)) * 60
    D[rng.random(D.shape) < 0.2] = np.inf
    D[:, 5] = D[:, 4]                       # exact twins
    dc[:, 5] = dc[:, 4]
    lines, start = _envelope(dc, D, lam, 3.0, 25.0)
    a = np.linspace(3.0, 25.0, 301)
    every = (D[:, None, :] + lam * (a[None, :, None] - dc[:, None, :]) ** 2).min(axis=2)
    hull = np.take_along_axis(D, lines, 1)[:, None, :] + lam * (
        a[None, :, None] - np.take_along_axis(dc, lines, 1)[:, None, :]) ** 2
    assert np.allclose(hull.min(axis=2), every, rtol=0, atol=1e-9)
    assert lines.shape[1] < k               # most lines are never lowest
    both = np.isfinite(start[:, 1:]) & np.isfinite(start[:, :-1])
    assert np.all(start[:, 1:][both] > start[:, :-1][both])   # left to right


def test_dp_matches_oracle_with_many_candidates():
    rng = np.random.default_rng(11)
    nv, nb, k, w = 5, 7, 14, 2
    lo = np.array([0, 1, 3, 4, 6])
    cost = rng.random((nv, nb, k)) * 25
    cost[rng.random(cost.shape) < 0.1] = np.inf
    for lam in (0.02, 0.5):
        want = naive_dp(cost, lo, w, lam)
        C, sel, total = refine_dp(cost, lo, w=w, lam=lam)
        assert (C.tolist(), sel.tolist()) == (want[0].tolist(), want[1].tolist())
        assert total == pytest.approx(want[2], rel=1e-12)


# ---------------------------------------------------------------- band limits

def test_band_passes_through_pins_and_stays_reachable():
    C = np.array([0, 3, 6, 9, 12, 15, 18])
    rb, vb = np.array([0, 10, 18]), np.array([0, 2, 6])
    lo, hi = band_limits(C, rb, vb, n_ref=19, band=2, w=4)
    assert (lo[vb] == rb).all() and (hi[vb] == rb).all()
    assert (lo <= hi).all()
    # frame 1 is between the pins 0 and 10 with steps 1..5: t in [5, 5]
    assert (lo[1], hi[1]) == (5, 5)
    # segment 2..6 matches 10..18: the centre bends from 10 - 6 = +4 to 0
    assert lo[3] >= 11 and hi[5] <= 17


def test_band_rejects_impossible_segments():
    C = np.arange(5) * 2
    with pytest.raises(SportsRegError, match="segment 0"):
        band_limits(C, np.array([0, 2, 8]), np.array([0, 3, 4]), n_ref=9, band=3, w=3)


# ------------------------------------------------------------- a tiny body

def _arm_skeleton():
    names = ["Hips", "Spine", "RightArm", "RightForeArm", "RightHand"]
    parents = [-1, 0, 1, 2, 3]
    off = np.array([[0, 0, 0], [0, 0, 0.5], [0.2, 0, 0], [0.3, 0, 0], [0.25, 0, 0]])
    tips = np.full((5, 3), np.nan)
    tips[4] = [0.1, 0, 0]
    tips[1] = [0, 0, 0.3]
    return Skeleton(names, parents, off, tips)


def _arm_body():
    pm = {"parts": [
        {"name": "torso", "joint": "Hips", "end": "Spine", "error": "frame",
         "capsules": [["Hips", "Spine", 0.1]]},
        {"name": "upper", "joint": "RightArm", "end": "RightForeArm",
         "capsules": [["RightArm", "RightForeArm", 0.05]]},
        {"name": "fore", "joint": "RightForeArm", "end": "RightHand",
         "capsules": [["RightForeArm", "RightHand", 0.04]]},
    ]}
    return Body.from_skeleton(_arm_skeleton(), pm)


def test_posture_costs_are_mean_part_errors():
    body = _arm_body()
    rng = np.random.default_rng(0)
    ref_rot = rot.axis_angle_to_matrix(rng.normal(size=(6, 3, 3)))
    cand_rot = rot.axis_angle_to_matrix(rng.normal(size=(2, 4, 3, 3)))
    valid = np.array([[1, 1, 0, 1], [1, 1, 1, 1]], bool)
    lo, hi = np.array([0, 2]), np.array([0, 5])
    cost = posture_costs(body, ref_rot, cand_rot, valid, lo, hi)
    assert cost.shape == (2, 4, 4)
    want = body.posture_error(ref_rot[3], cand_rot[1, 2]).mean()
    assert cost[1, 1, 2] == pytest.approx(want)
    assert np.isinf(cost[0, 1:]).all() and np.isinf(cost[0, 0, 2])
    assert np.isfinite(cost[1]).all()


def test_smooth_sequences_by_hand():
    from sportsreg.core.refine import _smooth_sequences
    # step[τ][k, k'] is the cost from candidate k at τ to k' at τ+1.
    # Forward to τ=1: k'=0 costs min(0+0, 0+1) = 0 (from 0), k'=1 min(5, 9) = 5 (from 0).
    # Backward from τ=1: k=0 costs min(2, 0) = 0 (to 1), k=1 min(4, 3) = 3 (to 1).
    # Through candidate 0 at τ=1: 0 + 0 -> [0, 0, 1]; through 1: 5 + 3 -> [0, 1, 1].
    step = np.array([[[0, 5], [1, 9]], [[2, 0], [4, 3]]], dtype=float)
    paths = _smooth_sequences(step, np.ones((3, 2), bool), 1, 5)
    assert paths.tolist() == [[0, 0, 1], [0, 1, 1]]
    assert _smooth_sequences(step, np.ones((3, 2), bool), 1, 1).tolist() == [[0, 0, 1]]


def _two_arm_candidates():
    """Candidate 0: rest pose, hand turns back at frame 12; candidate 1: forearm
    turned 90 degrees, hand turns back at frame 8. 21 frames at 10 fps."""
    body = _arm_body()
    nv = 21
    t = np.arange(nv)
    cand_rot = np.tile(np.eye(3), (nv, 2, 3, 1, 1))
    bent = rot.axis_rotation("Z", np.pi / 2)
    cand_rot[:, 1, 2] = bent
    pos = np.zeros((nv, 2, 5, 3))
    pos[:, 0, 4, 0] = np.where(t <= 12, 0.1 * t, 0.1 * (24 - t))
    pos[:, 1, 4, 0] = np.where(t <= 8, 0.1 * t, 0.1 * (16 - t))
    return body, cand_rot, np.ones((nv, 2), bool), pos, bent


def test_performer_boundary_by_eq12():
    body, cand_rot, valid, pos, bent = _two_arm_candidates()
    C = 2 * np.arange(21)                       # t_b = 20 -> initial estimate t' = 10
    params = RefineParams(smooth=0.0, lag=0.1, min_speed=0.05, alpha_deg=60.0, omega=0.5,
                          sequences=2)
    ref_rot = np.tile(np.eye(3), (41, 3, 1, 1))
    kw = dict(body=body, fps=10.0)
    # both sequences are perfectly smooth; they turn at 12 and at 8. The
    # reference posture at the boundary is candidate 0's: eq. 12 picks 12.
    vb, rb = performer_boundaries([0, 20, 40], C, cand_rot, valid, pos, ref_rot, params=params,
                                  **kw)
    assert vb.tolist() == [0, 12, 20] and rb.tolist() == [0, 20, 40]
    # two reference boundaries one frame apart still get strictly increasing
    # performer boundaries (a video segment may not outrun its reference one)
    with pytest.warns(SportsRegWarning, match="reference.s at frame 21 .* in video frames "
                                              "13..13;"):
        vb, rb = performer_boundaries([0, 20, 21, 40], C, cand_rot, valid, pos, ref_rot,
                                      params=params, **kw)
    assert vb.tolist() == [0, 12, 13, 20] and rb.tolist() == [0, 20, 21, 40]
    # a reference that looks like candidate 1 at the boundary: eq. 12 picks 8
    ref_rot[20, 2] = bent
    vb, _ = performer_boundaries([0, 20, 40], C, cand_rot, valid, pos, ref_rot, params=params,
                                 **kw)
    assert vb.tolist() == [0, 8, 20]
    # with one sequence only (the first smoothest: candidate 0) there is no choice
    one = RefineParams(smooth=0.0, lag=0.1, min_speed=0.05, alpha_deg=60.0, omega=0.5,
                       sequences=1)
    vb, _ = performer_boundaries([0, 20, 40], C, cand_rot, valid, pos, ref_rot, params=one,
                                 **kw)
    assert vb.tolist() == [0, 12, 20]
    # a window of 0.2 s (frames 8..12) still holds both; of 0.1 s (9..11) neither
    narrow = RefineParams(smooth=0.0, lag=0.1, min_speed=0.05, alpha_deg=60.0, omega=0.1,
                          sequences=2)
    with pytest.warns(SportsRegWarning):
        vb, _ = performer_boundaries([0, 20, 40], C, cand_rot, valid, pos, ref_rot,
                                     params=narrow, **kw)
    assert 9 <= vb[1] <= 11


def test_stage2_frame_wins_when_every_turn_is_unlike_the_reference():
    body, cand_rot, valid, pos, bent = _two_arm_candidates()
    t = np.arange(21)
    pos[:, 0, 4, 0] = 0.1 * t                   # candidate 0 never turns; it is at rest
    away = np.abs(t - 10) > 1                   # about frame 10 only, bent elsewhere
    cand_rot[away, 0, 2] = rot.axis_rotation("Y", np.pi / 2)
    C = 2 * np.arange(21)                       # stage 2 puts t_b = 20 at video frame 10
    ref_rot = np.tile(np.eye(3), (41, 3, 1, 1))  # the reference at the boundary: at rest
    kw = dict(body=body, fps=10.0)

    def found(ref, **extra):
        params = RefineParams(smooth=0.0, lag=0.1, min_speed=0.05, alpha_deg=60.0,
                              omega=0.5, sequences=2, **extra)
        return performer_boundaries([0, 20, 40], C, cand_rot, valid, pos, ref, params=params,
                                    **kw)[0].tolist()
    # only candidate 1 turns (at 8), where no candidate is within 30° of the
    # reference posture; frame 10 has the rest pose itself
    assert found(ref_rot, stage2_contender=False) == [0, 8, 20]     # eq. 12 alone
    assert found(ref_rot) == [0, 10, 20]
    # a reference bent as candidate 1 at the boundary: the turn is its posture
    bent_ref = ref_rot.copy()
    bent_ref[20, 2] = bent
    assert found(bent_ref) == [0, 8, 20]


def test_open_ended_correspondence_pins_its_own_ends():
    body, ref_rot, cand_rot, valid, _ = _tiny_inputs()
    C = np.array([3, 6, 9, 12, 14, 16])          # stage 2 left the ends open
    vb, rb = np.array([0, 5]), np.array([3, 16])
    res = refine_segments(ref_rot, cand_rot, valid, C, rb, vb, body=body)
    assert res.C[0] == 3 and res.C[-1] == 16
    from sportsreg.core.refine import _pinned_reference
    assert _pinned_reference(np.array([0, 2, 10, 19]), C).tolist() == [3, 10, 16]


# --------------------------------------------------- round trip on golf takes

def _flip(body, local, g, part, view=np.array([0.0, 1.0, 0.0])):
    """Depth flip of one part about its parent joint (mirror its axis along the view)."""
    r = g[..., body.joint[part], :, :]
    axis = np.einsum("...ab,b->...a", r, body.axis_local()[part])
    flipped = axis - 2 * (axis @ view)[..., None] * view
    want = rot.rotation_between(axis, flipped) @ r
    return body.pose_parts(local, want[..., None, :, :], parts=[part])


def make_candidates(motion, body, k, rng):
    """K candidates per frame: the true posture and K-1 flipped/perturbed ones.

    Returns cand_rot (T', K, P, 3, 3), cand_pos (T', K, J, 3), valid (T', K),
    truth (T',) index of the true posture in each frame.
    """
    sk = motion.skeleton
    nv = motion.n_frames
    local = np.repeat(motion.rotations[:, None], k, axis=1).copy()
    for v in range(1, k):
        parts = rng.choice(np.arange(1, body.n_parts), size=rng.integers(1, 4), replace=False)
        for p in parts:
            g, _ = sk.forward_kinematics(local[:, v], motion.root)
            if rng.random() < 0.5:
                local[:, v] = _flip(body, local[:, v], g, p)
            else:
                j = body.joint[p]
                turn = rot.axis_angle_to_matrix(rng.normal(size=3) * np.radians(35))
                local[:, v, j] = local[:, v, j] @ turn
    # each frame lists the variants in its own order
    perm = np.argsort(rng.random((nv, k)), axis=1)
    local = local[np.arange(nv)[:, None], perm]
    truth = np.argmax(perm == 0, axis=1)
    g, x = sk.forward_kinematics(local, np.repeat(motion.root[:, None], k, axis=1))
    cand_rot, _ = body.part_frames(g, x)
    valid = np.ones((nv, k), bool)
    # a few frames have fewer candidates (never the true one removed)
    for t in rng.choice(nv, size=nv // 5, replace=False):
        drop = [j for j in range(k) if j != truth[t]][: rng.integers(1, k - 1)]
        valid[t, drop] = False
    return cand_rot, x, valid, truth


@pytest.fixture(scope="module")
def golf():
    ref = _take("golf_cmu64_01")
    perf = resample(_take("golf_cmu64_02"), 30.0)
    body = Body.from_skeleton(ref.skeleton)
    rng = np.random.default_rng(3)
    cand_rot, cand_pos, valid, truth = make_candidates(perf, body, 8, rng)
    C = np.round(np.linspace(0, ref.n_frames - 1, perf.n_frames)).astype(np.intp)
    return dict(ref=ref, perf=perf, body=body, cand_rot=cand_rot, cand_pos=cand_pos,
                valid=valid, truth=truth, C=C)


def test_candidates_are_what_they_claim(golf):
    body, perf = golf["body"], golf["perf"]
    g, x = perf.forward_kinematics()
    true_rot, _ = body.part_frames(g, x)
    t = np.arange(perf.n_frames)
    picked = golf["cand_rot"][t, golf["truth"]]
    assert np.allclose(picked, true_rot, atol=1e-9)
    others = np.ones(golf["valid"].shape, bool)
    others[t, golf["truth"]] = False
    d = body.posture_error(true_rot[:, None], golf["cand_rot"]).mean(-1)
    assert d[others].min() > 0.5            # every distractor differs


def test_performer_boundaries_match_the_performers_own(golf):
    ref, perf, body = golf["ref"], golf["perf"], golf["body"]
    params = RefineParams(alpha_deg=90.0)
    rb = reference_boundaries(ref, params=params.boundary_params())
    own = reference_boundaries(perf, params=params.boundary_params())
    assert len(rb) == len(own) == 4          # address, top, finish, end
    g, x = ref.forward_kinematics()
    ref_rot, _ = body.part_frames(g, x)
    # the true postures only, then the true postures among distractors
    t = np.arange(perf.n_frames)
    tr = golf["truth"]
    only = (golf["cand_rot"][t, tr][:, None], np.ones((perf.n_frames, 1), bool),
            golf["cand_pos"][t, tr][:, None])
    mixed = (golf["cand_rot"], golf["valid"], golf["cand_pos"])
    for cr, va, cp in (only, mixed):
        vb, rb_used = performer_boundaries(rb, golf["C"], cr, va, cp, ref_rot, body=body,
                                           fps=perf.fps, params=params)
        assert rb_used.tolist() == rb.tolist()
        assert vb[0] == 0 and vb[-1] == perf.n_frames - 1
        assert np.all(np.diff(vb) > 0)
        assert np.abs(vb[1:-1] - own[1:-1]).max() <= 2, (vb, own)
    # the initial estimates from the linear C are further off than that
    init = [int(np.argmin(np.abs(golf["C"] - b))) for b in rb[1:-1]]
    assert np.abs(np.array(init) - own[1:-1]).max() > 2


def test_refinement_selects_the_true_postures(golf):
    ref, perf, body = golf["ref"], golf["perf"], golf["body"]
    params = RefineParams(alpha_deg=90.0)
    res = refine(ref, golf["C"], golf["cand_rot"], golf["cand_pos"], golf["valid"], body=body,
                 fps=perf.fps, params=params)
    assert isinstance(res, Refinement)
    nv = perf.n_frames
    assert res.C.shape == res.selected.shape == res.error_deg.shape == (nv,)
    assert res.part_error_deg.shape == (nv, body.n_parts)
    assert np.all(np.diff(res.C) >= 1) and res.C[0] == 0 and res.C[-1] == ref.n_frames - 1
    assert np.all(res.C[res.boundaries_video] == res.boundaries_ref)
    assert golf["valid"][np.arange(nv), res.selected].all()
    hit = np.mean(res.selected == golf["truth"])
    assert hit > 0.9, hit
    assert np.allclose(res.error_deg, res.part_error_deg.mean(axis=1))
    with pytest.raises(ValueError):
        res.C[0] = 5                          # results are read-only
    # the refined C fits the postures better than the linear stage-2 C
    g, x = ref.forward_kinematics()
    ref_rot, _ = body.part_frames(g, x)
    g2, x2 = perf.forward_kinematics()
    true_rot, _ = body.part_frames(g2, x2)
    before = body.posture_error(ref_rot[golf["C"]], true_rot).mean()
    after = body.posture_error(ref_rot[res.C], true_rot).mean()
    assert after < before


def test_smoothness_term_rejects_one_frame_spikes(golf):
    # On some frames one distractor is moved 70 % of the way from the true
    # posture to the reference: lower d_c than the truth, but a jump in the
    # error. λ = 0 takes the spikes; a large λ keeps to the smooth truth.
    ref, perf, body = golf["ref"], golf["perf"], golf["body"]
    rng = np.random.default_rng(5)
    g, x = ref.forward_kinematics()
    ref_rot, _ = body.part_frames(g, x)
    nv, k = golf["valid"].shape
    first = refine(ref, golf["C"], golf["cand_rot"], golf["cand_pos"], golf["valid"],
                   body=body, fps=perf.fps, params=RefineParams(lam=0.0))
    spikes = rng.choice(np.arange(1, nv - 1), size=nv // 8, replace=False)
    cand_rot, valid, truth = golf["cand_rot"].copy(), golf["valid"].copy(), golf["truth"]
    for t in spikes:
        slot = (truth[t] + 1) % k
        qa = rot.matrix_to_quat(cand_rot[t, truth[t]])
        qb = rot.matrix_to_quat(ref_rot[first.C[t]])
        cand_rot[t, slot] = rot.quat_to_matrix(rot.slerp(qa, qb, np.full(qa.shape[:-1], 0.7)))
        valid[t, slot] = True
    hits = {}
    for lam in (0.0, 3.0):
        res = refine(ref, golf["C"], cand_rot, golf["cand_pos"], valid, body=body, fps=perf.fps,
                     params=RefineParams(lam=lam))
        hits[lam] = np.mean(res.selected[spikes] == truth[spikes])
    assert hits[0.0] < 0.2 and hits[3.0] > 0.75, hits


def test_fallback_without_turns_warns(golf):
    ref, perf, body = golf["ref"], golf["perf"], golf["body"]
    g, x = ref.forward_kinematics()
    ref_rot, _ = body.part_frames(g, x)
    still = np.broadcast_to(golf["cand_pos"][0, 0], golf["cand_pos"].shape)  # nobody moves
    said = {}
    for offset in (0, 100):                 # frames known by other numbers: the clip's
        frames = None if offset == 0 else np.arange(perf.n_frames) + offset
        with pytest.warns(SportsRegWarning, match="was not found as a turn of the "
                                                  "RightHand") as w:
            vb, rb = performer_boundaries(np.array([0, 258, ref.n_frames - 1]), golf["C"],
                                          golf["cand_rot"], golf["valid"], still, ref_rot,
                                          body=body, fps=perf.fps,
                                          params=RefineParams(alpha_deg=90.0), frames=frames)
        said[offset] = str(w[0].message)
    # the fallback is the frame of the window (omega = 0.5 s around the frame
    # where C is nearest 258) whose best candidate is most like B_258
    t0 = int(np.argmin(np.abs(golf["C"] - 258)))
    lo, hi = t0 - 15, t0 + 15
    assert f"in video frames {lo}..{hi};" in said[0]
    assert f"in video frames {lo + 100}..{hi + 100};" in said[100]
    d = body.posture_error(ref_rot[258], golf["cand_rot"]).mean(-1)
    d = np.where(golf["valid"], d, np.inf).min(axis=1)
    assert vb[1] == lo + int(np.argmin(d[lo:hi + 1]))
    assert vb.tolist() == [0, vb[1], perf.n_frames - 1] and rb.tolist() == [0, 258, 447]


# ------------------------------------------------------------------- timing

def test_speed_of_the_dp():
    # T' = 339, L = 2250 reference frames, K = 25, w = ceil(10 L / L') = 67, band ±100
    rng = np.random.default_rng(0)
    nv, n_ref, k, band = 339, 2250, 25, 100
    C = np.round(np.linspace(0, n_ref - 1, nv)).astype(np.intp)
    from sportsreg.core.temporal import window_size
    w = window_size(nv, n_ref, k=10)
    lo, hi = band_limits(C, np.array([0, n_ref - 1]), np.array([0, nv - 1]), n_ref=n_ref,
                         band=band, w=w)
    # smooth costs, like real ones: a valley along the diagonal plus noise
    t = lo[:, None] + np.arange(hi.max() - lo.min() + 1)[None, : (hi - lo).max() + 1]
    valley = np.abs(t - C[:, None]) / 10.0
    cost = valley[:, :, None] + 5 + 10 * rng.random((nv, t.shape[1], k))
    cost[t > hi[:, None]] = np.inf
    start = time.perf_counter()
    C2, sel, total = refine_dp(cost, lo, w=w, lam=0.05)
    seconds = time.perf_counter() - start
    print(f"refine_dp T'={nv} L={n_ref} K={k} w={w} band=±{band}: {seconds:.2f} s")
    assert np.all(np.diff(C2) >= 1)
    assert seconds < 60


# ---------------------------------------------------------------- bad input

@pytest.mark.parametrize("field, value", [
    ("lam", float("nan")), ("lam", -1.0), ("window", 0.5), ("band", -1), ("band", 2.5),
    ("omega", -3.0), ("omega", float("nan")), ("sequences", 0), ("alpha_deg", float("nan")),
    ("alpha_deg", 200.0), ("slope_weight", -0.5), ("slope_weight", float("nan")),
    ("lag", 0.0), ("smooth", -0.1), ("min_speed", float("inf")), ("joint", ""),
    ("contender_ratio", 0.5), ("contender_ratio", float("nan")), ("stage2_contender", 1),
    ("deviation_smooth", -0.1), ("deviation_smooth", float("nan")),
])
def test_bad_params_name_the_parameter(field, value):
    with pytest.raises(InputError, match=field):
        RefineParams(**{field: value})


def _tiny_inputs():
    body = _arm_body()
    rng = np.random.default_rng(1)
    ref_rot = rot.axis_angle_to_matrix(rng.normal(size=(20, 3, 3)) * 0.3)
    cand_rot = rot.axis_angle_to_matrix(rng.normal(size=(6, 2, 3, 3)) * 0.3)
    valid = np.ones((6, 2), bool)
    C = np.array([0, 4, 8, 12, 16, 19])
    return body, ref_rot, cand_rot, valid, C


def test_refine_segments_bad_input():
    body, ref_rot, cand_rot, valid, C = _tiny_inputs()
    rb, vb = np.array([0, 19]), np.array([0, 5])
    res = refine_segments(ref_rot, cand_rot, valid, C, rb, vb, body=body)
    assert res.C[0] == 0 and res.C[-1] == 19
    with pytest.raises(InputError, match="cand_rot"):
        refine_segments(ref_rot, cand_rot[:, :, :2], valid, C, rb, vb, body=body)
    with pytest.raises(InputError, match="valid"):
        refine_segments(ref_rot, cand_rot, valid[:, :1], C, rb, vb, body=body)
    with pytest.raises(InputError, match="ref_rot"):
        refine_segments(ref_rot[:, :2], cand_rot, valid, C, rb, vb, body=body)
    with pytest.raises(InputError, match="strictly increasing"):
        refine_segments(ref_rot, cand_rot, valid, C[::-1].copy(), rb, vb, body=body)
    with pytest.raises(InputError, match="C must"):
        refine_segments(ref_rot, cand_rot, valid, C[:4], rb, vb, body=body)
    with pytest.raises(InputError, match="boundaries_video must be strictly"):
        refine_segments(ref_rot, cand_rot, valid, C, np.array([0, 9, 19]),
                        np.array([0, 3, 3]), body=body)
    with pytest.raises(InputError, match="boundaries_ref"):
        refine_segments(ref_rot, cand_rot, valid, C, np.array([0, 25]), vb, body=body)
    with pytest.raises(InputError, match="pair up"):
        refine_segments(ref_rot, cand_rot, valid, C, np.array([0, 9, 19]), vb, body=body)
    no = valid.copy()
    no[3] = False
    with pytest.raises(InputError, match="video frame 3"):
        refine_segments(ref_rot, cand_rot, no, C, rb, vb, body=body)
    nan = cand_rot.copy()
    nan[2, :] = np.nan                   # NaN candidates count as missing
    with pytest.raises(InputError, match="video frame 2"):
        refine_segments(ref_rot, nan, valid, C, rb, vb, body=body)


def test_refine_needs_the_reference_body(golf):
    other = _arm_body()
    with pytest.raises(InputError, match="reference's skeleton"):
        refine(golf["ref"], golf["C"], golf["cand_rot"], golf["cand_pos"], golf["valid"],
               body=other, fps=30.0)


def test_performer_boundaries_bad_input():
    body, ref_rot, cand_rot, valid, C = _tiny_inputs()
    pos = np.zeros((6, 2, body.skeleton.n_joints, 3))
    kw = dict(body=body, fps=30.0)
    with pytest.raises(InputError, match="cand_pos"):
        performer_boundaries([0, 19], C, cand_rot, valid, pos[:, :, :3], ref_rot, **kw)
    with pytest.raises(InputError, match="LeftHand"):
        performer_boundaries([0, 19], C, cand_rot, valid, pos, ref_rot, body=body, fps=30.0,
                             params=RefineParams(joint="LeftHand"))
    with pytest.raises(InputError, match="fps"):
        performer_boundaries([0, 19], C, cand_rot, valid, pos, ref_rot, body=body,
                             fps=float("nan"))
    with pytest.raises(InputError, match="boundaries_ref must be strictly"):
        performer_boundaries(np.array([0, 12, 9, 19]), C, cand_rot, valid, pos, ref_rot, **kw)
    # a frame without candidates is named as the clip numbers it
    no = valid.copy()
    no[3] = False
    with pytest.raises(InputError, match="video frame 43 has no valid candidate"):
        performer_boundaries([0, 19], C, cand_rot, no, pos, ref_rot, frames=np.arange(6) + 40,
                             **kw)
    with pytest.raises(InputError, match="video frame 3 has no valid candidate"):
        performer_boundaries([0, 19], C, cand_rot, no, pos, ref_rot, **kw)
    # six frames cannot hold eight segments: said in the user's terms
    with pytest.raises(SportsRegError, match=r"the clip's 6 frames are too few for the "
                                             r"reference's 8 segments \(boundaries \[0, 2, "):
        performer_boundaries([0, 2, 4, 6, 8, 10, 12, 14, 19], C, cand_rot, valid, pos, ref_rot,
                             **kw)
    for bad in (valid, no):     # too few numbers are named before any frame is looked up
        with pytest.raises(InputError, match="one number per video frame"):
            performer_boundaries([0, 19], C, cand_rot, bad, pos, ref_rot, frames=np.arange(2),
                                 **kw)


def test_refine_dp_bad_input():
    with pytest.raises(InputError, match="cost"):
        refine_dp(np.zeros((3, 2)), np.zeros(3, int), w=1, lam=0.1)
    with pytest.raises(InputError, match="lo"):
        refine_dp(np.zeros((3, 2, 2)), np.zeros(2, int), w=1, lam=0.1)
    with pytest.raises(InputError, match="lam"):
        refine_dp(np.zeros((3, 2, 2)), np.zeros(3, int), w=1, lam=float("nan"))
    with pytest.raises(InputError, match="NaN"):
        refine_dp(np.full((3, 2, 2), np.nan), np.zeros(3, int), w=1, lam=0.1)
    with pytest.raises(InputError, match="step_cost must be 3 finite"):
        refine_dp(np.zeros((3, 2, 2)), np.zeros(3, int), w=1, lam=0.1, step_cost=[0.0, 1.0])


# ------------------------------------------------------------------ smooth_deviations

def _turning(n=24, parts=2):
    """(n, parts, 3, 3) reference rotations swinging fast to and fro about z."""
    a = np.radians(60.0) * np.sin(0.5 * np.arange(n))
    r = rot.axis_angle_to_matrix(np.stack([np.zeros(n), np.zeros(n), a], -1))
    return np.repeat(r[:, None], parts, axis=1)


def test_smooth_deviations_follows_a_fast_reference_and_removes_jitter():
    ref = _turning()
    dev = rot.axis_angle_to_matrix(np.array([0.2, -0.1, 0.05]))   # a steady deviation
    exact = dev @ ref
    # a steady deviation survives unchanged however fast the reference swings,
    # where smoothing the postures themselves cuts the swing short
    np.testing.assert_allclose(smooth_deviations(exact, ref, 2.0), exact, atol=1e-9)
    assert rot.rotation_angle(rot.smooth_rotations(exact, 2.0), exact).max() > 15.0
    noise = rot.axis_angle_to_matrix(np.random.default_rng(2).normal(0, 0.06, ref.shape[:2] + (3,)))
    noisy = noise @ exact
    before = rot.rotation_angle(noisy, exact).mean()
    after = rot.rotation_angle(smooth_deviations(noisy, ref, 2.0), exact).mean()
    assert after < 0.6 * before
    np.testing.assert_array_equal(smooth_deviations(noisy, ref, 0.0), noisy)


def test_smooth_deviations_keeps_runs_apart():
    ref = _turning(20, 1)
    a = rot.axis_angle_to_matrix(np.array([0.3, 0.0, 0.0]))
    b = rot.axis_angle_to_matrix(np.array([0.0, -0.3, 0.0]))
    runs = np.r_[np.zeros(12, bool), np.ones(8, bool)]
    post = np.where(runs[:, None, None, None], b @ ref, a @ ref)
    np.testing.assert_allclose(smooth_deviations(post, ref, 3.0, runs=runs), post, atol=1e-9)
    mixed = smooth_deviations(post, ref, 3.0)
    assert rot.rotation_angle(mixed[11], post[11]).max() > 5.0


def test_smooth_deviations_bad_input():
    ref = _turning(6, 2)
    with pytest.raises(InputError, match="both be"):
        smooth_deviations(ref[:, :1], ref, 1.0)
    with pytest.raises(InputError, match="sigma"):
        smooth_deviations(ref, ref, float("nan"))
    with pytest.raises(InputError, match="one label per frame"):
        smooth_deviations(ref, ref, 1.0, runs=np.zeros(5))


def test_stage4_names_frames_as_the_clip_does_around_an_overhang(golf, monkeypatch):
    """Stage 4 refines only the frames inside the reference; its messages still
    number them as the clip does, not from the first frame inside."""
    seen = []
    real = pipeline.refine

    def spy(*args, frames=None, **kw):
        seen.append(frames)
        return real(*args, frames=frames, **kw)

    monkeypatch.setattr(pipeline, "refine", spy)
    n = golf["perf"].n_frames
    inside = np.ones(n, bool)
    inside[:10] = inside[-5:] = False
    clip = np.arange(n) + 40                     # a --frames range starting at 40
    fin = pipeline.stage4(golf["ref"], golf["C"], inside, golf["cand_rot"], golf["cand_pos"],
                          golf["valid"], golf["body"], golf["perf"].fps, pipeline.Config(),
                          clip)
    assert seen[0].tolist() == clip[10:n - 5].tolist()
    assert len(fin.C) == n
    pipeline.stage4(golf["ref"], golf["C"], inside, golf["cand_rot"], golf["cand_pos"],
                    golf["valid"], golf["body"], golf["perf"].fps, pipeline.Config())
    assert seen[1].tolist() == list(range(10, n - 5))
