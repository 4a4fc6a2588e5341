"""core.candidates: BP parameters, frame_candidates on core-rendered golf frames."""

import dataclasses
from pathlib import Path

import numpy as np
import pytest

from sportsreg.core import rotations as rot
from sportsreg.core import silhouette as sil
from sportsreg.core.body import Body
from sportsreg.core.bvh import read_bvh
from sportsreg.core.camera import Camera
from sportsreg.core.candidates import BPParams, frame_candidates, widened_prior
from sportsreg.core.errors import InputError

REPO = Path(__file__).resolve().parents[2]
SAMPLE = REPO / "data" / "sample" / "golf_cmu64_01.bvh"
SMALL = BPParams(samples=40, iterations=6)
# parts with no joint of their own off their axis, whose child attaches at their end:
# flipping them cannot move anything else in the image
LIMBS = {"left_upper_arm", "left_forearm", "right_upper_arm", "right_forearm",
         "left_thigh", "left_shank", "right_thigh", "right_shank"}


# ------------------------------------------------------------------ parameters

def test_defaults_are_the_papers():
    p = BPParams()
    assert (p.samples, p.iterations, p.lam) == (300, 40, 0.9)


@pytest.mark.parametrize("name, value", [
    ("samples", 0), ("samples", 2.5), ("iterations", 0), ("candidates", -1),
    ("lam", 0.0), ("lam", 1.5), ("lam", float("nan")), ("lam", -0.1),
    ("a0", 0.0), ("neighbour_fraction", 1.2),
    ("sigma0", 0.0), ("temperature", float("nan")), ("rot_std0", -1.0),
    ("prior_deg", float("inf")), ("prior_widen", -0.1), ("prior_widen_max", 0.5),
    ("prior_follow", 1.5), ("prior_follow_max", -0.1),
])
def test_bad_parameters_name_themselves(name, value):
    with pytest.raises(InputError, match=name):
        BPParams(**{name: value})


def test_lam_one_is_allowed():
    assert BPParams(lam=1.0).lam == 1.0


# ------------------------------------------------------------------ one frame

@pytest.fixture(scope="module")
def golf():
    m = read_bvh(SAMPLE, scale=0.05644)
    body = Body.from_skeleton(m.skeleton)
    cam = Camera(azimuth=0, elevation=0, scale=80.0, size=(160, 200)).looking_at(m.root[0])
    return m, body, cam


def _frame(golf, t):
    m, body, cam = golf
    local, root = m.rotations[t], m.root[t]
    g, x = m.skeleton.forward_kinematics(local, root)
    ends, radius = sil.project_capsules(body, g, x, cam)
    obs = sil.Observation.from_mask(sil.render_mask(ends, radius, cam.size))
    return obs, local, root, body.part_frames(g, x)[0]


def _turned(rng, truth, deg, *, signs=False):
    """(P, 3, 3) part rotations: each of `truth` turned by `deg` about a random axis."""
    axis = rng.normal(size=(len(truth), 3))
    axis /= np.linalg.norm(axis, axis=1, keepdims=True)
    if signs:
        axis *= rng.choice([-1.0, 1.0], len(truth))[:, None]
    return rot.axis_angle_to_matrix(axis * np.radians(deg)) @ truth


@pytest.fixture(scope="module")
def run330(golf):
    obs, local, root, truth = _frame(golf, 330)
    cands, beliefs = frame_candidates(obs, golf[2], golf[1], local, root, SMALL, rng=1)
    return cands, beliefs, truth


def test_candidate_shapes_and_count(golf, run330):
    m, body, _ = golf
    cands, beliefs, _ = run330
    k = len(cands.flips)
    assert 1 < k <= SMALL.candidates
    assert cands.part_rotations.shape == (k, body.n_parts, 3, 3)
    assert cands.local_rotations.shape == (k, m.skeleton.n_joints, 3, 3)
    assert cands.positions.shape == (k, m.skeleton.n_joints, 3) and cands.root.shape == (k, 3)
    assert cands.flips[0] == ()
    assert len(set(cands.flips)) == k
    assert beliefs.rotations.shape == (body.n_parts, SMALL.samples, 3, 3)
    np.testing.assert_allclose(np.exp(beliefs.log_weights).sum(1), 1.0, atol=1e-9)
    # positions are the candidates' own forward kinematics
    _, x = m.skeleton.forward_kinematics(cands.local_rotations, cands.root)
    np.testing.assert_allclose(cands.positions, x, atol=1e-12)


@pytest.mark.parametrize("samples", [1, 2])
def test_fewer_samples_than_starts_keep_the_first_starts(golf, samples):
    """The chained search's start, the reference and the previous frame's posture
    are three starts: with fewer samples BP keeps the first ones (it raised)."""
    obs, local, root, _ = _frame(golf, 330)
    params = BPParams(samples=samples, iterations=2, candidates=4)
    cands, beliefs = frame_candidates(obs, golf[2], golf[1], local, root, params,
                                      previous=(local, root), rng=0)
    assert beliefs.rotations.shape[1] == samples
    assert np.isfinite(beliefs.log_weights).all() and len(cands.flips) >= 1


def test_fewer_candidates_when_asked(golf):
    obs, local, root, _ = _frame(golf, 330)
    params = BPParams(samples=20, iterations=2, candidates=4)
    cands, _ = frame_candidates(obs, golf[2], golf[1], local, root, params, rng=0)
    assert len(cands.flips) <= 4


def test_limb_flips_share_one_frontal_projection(golf, run330):
    _, body, cam = golf
    cands, _, _ = run330
    px = cam.project(cands.positions)
    limb_only = [k for k, f in enumerate(cands.flips)
                 if f and all(body.names[p] in LIMBS for p in f)]
    assert limb_only, cands.flips
    for k in limb_only:
        np.testing.assert_allclose(px[k], px[0], atol=1e-6, err_msg=str(cands.flips[k]))
    # and the flipped limbs really changed in depth
    for k in limb_only:
        p = cands.flips[k][0]
        d0, d1 = cam.depth(cands.part_rotations[[0, k], p] @ body.axis_local()[p])
        assert np.sign(d0) == -np.sign(d1) and abs(d0) > 0.05


def test_every_candidate_shares_one_frontal_projection(golf, run330):
    # Flips turn only parts whose children hang on their axis (not the torso),
    # so every joint that connects two parts projects to the same pixel in
    # every candidate; a rigid flip cannot keep off-axis points inside a part
    # (the head's Neck1, the fingers), which move by well under 2 px.
    _, body, cam = golf
    cands, _, _ = run330
    px = cam.project(cands.positions)
    drive = body.joint
    np.testing.assert_allclose(px[:, drive], np.broadcast_to(px[:1, drive], px[:, drive].shape),
                               atol=1e-6)
    assert np.abs(px - px[:1]).max() < 2.0
    assert 1 not in {p for f in cands.flips for p in f}  # the torso is never flipped


def test_first_candidate_keeps_the_reference_depth_signs(golf, run330):
    _, body, cam = golf
    cands, _, truth = run330
    ref_depth = cam.depth(body.part_axes(truth))
    first = cam.depth(body.part_axes(cands.part_rotations[0]))
    clear = (np.abs(ref_depth) > 0.1) & (np.abs(first) > 1e-6)
    clear[0] = False                       # the root part takes its estimate's axis
    assert clear.sum() >= 4
    np.testing.assert_array_equal(np.sign(first[clear]), np.sign(ref_depth[clear]))


def test_the_root_takes_its_estimates_axis_but_keeps_the_initial_twist(golf):
    # the pelvis estimate turned 25 deg about its own axis and tilted by 10 deg: the
    # first candidate's pelvis has the tilted axis and the initial twist about it
    from sportsreg.core.candidates import PartBeliefs, posture_candidates
    m, body, cam = golf
    obs, local, root, truth = _frame(golf, 330)
    g, x = m.skeleton.forward_kinematics(local, root)
    r0, o0 = body.part_frames(g, x)
    geometry = body.part_geometry(g, x)
    axis = r0[0] @ geometry[1][0]  # the axis to its end point, at this posture
    axis /= np.linalg.norm(axis)
    side = np.cross(axis, [1.0, 0.0, 0.0])
    side /= np.linalg.norm(side)
    tilt = rot.axis_angle_to_matrix(np.radians(10.0) * side)
    twist = rot.axis_angle_to_matrix(np.radians(25.0) * axis)
    est = r0.copy()
    est[0] = tilt @ twist @ r0[0]
    beliefs = PartBeliefs(None, None, None, est, o0 + [0.01, 0.0, 0.0],
                          np.zeros(body.n_parts, bool), None)
    cands = posture_candidates(beliefs, body, cam, r0, o0, local, geometry, count=4)
    np.testing.assert_allclose(cands.part_rotations[0, 0], tilt @ r0[0], atol=1e-9)
    np.testing.assert_allclose(cands.root[0], o0[0] + [0.01, 0.0, 0.0])
    # marked occluded, the root stays where it started
    beliefs = dataclasses.replace(beliefs, occluded=np.eye(body.n_parts, dtype=bool)[0])
    cands = posture_candidates(beliefs, body, cam, r0, o0, local, geometry, count=4)
    np.testing.assert_allclose(cands.part_rotations[0, 0], r0[0], atol=1e-12)
    np.testing.assert_allclose(cands.root[0], o0[0])


def test_part_masks_bookkeeping_matches_full_images(golf):
    # _PartMasks works inside the parts' boxes; the same masks drawn whole, moved about
    from sportsreg.core.candidates import _Frame, _PartMasks
    m, body, cam = golf
    obs, local, root, _ = _frame(golf, 330)
    g, x = body.skeleton.forward_kinematics(local, root)
    frame = _Frame(body, cam, obs, body.part_geometry(g, x), SMALL)
    masks = _PartMasks(frame)
    r0, o0 = body.part_frames(g, x)
    rng = np.random.default_rng(0)
    for step in range(4):
        r, o = r0.copy(), o0.copy()
        moved = rng.choice(body.n_parts, 4, replace=False)
        r[moved] = rot.axis_angle_to_matrix(rng.normal(0, 0.4, (4, 3))) @ r[moved]
        o[moved] += rng.normal(0, 0.3, (4, 3)) * (step + 1)  # some leave the image
        masks.update(r, o)
        whole = [sil.render_mask(frame.part_ends(p, r[p:p + 1], o[p:p + 1])[0],
                                 frame.radius[p], obs.size) for p in range(body.n_parts)]
        np.testing.assert_array_equal(masks.union(), np.any(whole, axis=0))
        for parts in ([0], [3], [9, 10, 11], list(moved)):
            others = np.any([whole[q] for q in range(body.n_parts) if q not in parts], axis=0)
            assert masks.others_xor(parts) == np.count_nonzero(others ^ obs.mask)
            box = (20, 30, 120, 170)
            np.testing.assert_array_equal(masks.others(parts, box), others[30:170, 20:120])
        for p in range(body.n_parts):
            alone = whole[p] & ~np.any([whole[q] for q in range(body.n_parts) if q != p], axis=0)
            assert masks.visible(p) == (alone.sum(), whole[p].sum())


def _bp_frame(golf):
    """A _Frame on golf frame 330, its part poses, and a sampler of poses near them."""
    from sportsreg.core.candidates import _Frame
    m, body, cam = golf
    obs, local, root, _ = _frame(golf, 330)
    g, x = body.skeleton.forward_kinematics(local, root)
    frame = _Frame(body, cam, obs, body.part_geometry(g, x), SMALL)
    r0, o0 = body.part_frames(g, x)
    rng = np.random.default_rng(3)

    def samples(p, n):  # poses of part p turned by ~35° and moved a few cm
        turn = rot.axis_angle_to_matrix(rng.normal(0, 0.6, (n, 3)))
        return turn @ r0[p], o0[p] + rng.normal(0, 0.03, (n, 3))

    return frame, body, samples, rng


def _psi_by_definition(frame, body, q, p, down, sender, receiver, sigma, log_a):
    """(M, N) log ψ of one link from its definition, the bend from body.bend_range."""
    sr, rr = sender[0], receiver[0]
    child = p if down else q
    (pr, po), (_, co) = (sender, receiver) if down else (receiver, sender)
    joint = po + pr @ frame.attach[child]              # the parent's attachment point
    d2 = ((joint[:, None] - co[None]) ** 2).sum(-1) if down \
        else ((co[:, None] - joint[None]) ** 2).sum(-1)
    out = -d2 / sigma ** 2
    lo, hi = body.bend_range[child]
    if np.isfinite(lo):
        cos = (sr @ frame.axis[q]) @ (rr @ frame.axis[p]).T
        angle = np.degrees(np.arccos(np.clip(cos, -1, 1)))
        bent = (angle < lo) | (angle > hi)
        assert bent.any() and not bent.all()       # the test reaches both sides of the limit
        out = out + np.where(bent, log_a, 0.0)
    return out


def _folded(frame, pose_r, other_r, part, other):
    """Pose rotations (N, 3, 3) of `part` with sample 0 turned so that its axis
    points against `other`'s sample 0 axis: a bend of 180°, beyond any limit."""
    have = pose_r[0] @ frame.axis[part]
    want = -(other_r[0] @ frame.axis[other])
    out = pose_r.copy()
    out[0] = rot.rotation_between(have, want) @ pose_r[0]
    return out


def test_joint_constraint_of_all_links_at_once_is_eq_psi_link_by_link(golf):
    # _log_psi scores every link of one direction together; each entry must be
    # ψ's definition: -|attachment point - child's origin|² / σ², plus log a
    # where the child's bend leaves its range, plus the sender's weight
    from sportsreg.core.candidates import _log_psi
    frame, body, samples, rng = _bp_frame(golf)
    n_m, n_n, sigma, log_a = 5, 7, 0.05, np.log(0.2)
    for down, links in ((True, frame.down), (False, frame.up)):
        assert any(np.isfinite(body.bend_range[p if down else q, 0]) for q, p in links)
        send = [samples(q, n_m) for q, _ in links]
        recv = [samples(p, n_n) for _, p in links]
        for i, (q, p) in enumerate(links):  # one sample pair of each link folded back
            recv[i] = (_folded(frame, recv[i][0], send[i][0], p, q), recv[i][1])
        weights = rng.normal(0, 1, (len(links), n_m))
        got = _log_psi(frame, links, down, (np.stack([s[0] for s in send]),
                                            np.stack([s[1] for s in send])),
                       (np.stack([r[0] for r in recv]), np.stack([r[1] for r in recv])),
                       sigma, log_a, weights)
        assert got.shape == (len(links), n_m, n_n)
        for i, (q, p) in enumerate(links):
            want = weights[i][:, None] + _psi_by_definition(frame, body, q, p, down, send[i],
                                                            recv[i], sigma, log_a)
            np.testing.assert_allclose(got[i], want, rtol=1e-5, atol=1e-3)


@pytest.mark.parametrize("m", [3, 64])  # fewer senders kept than samples, and all of them
def test_messages_are_eq_9_sums_over_the_heaviest_senders(golf, m):
    from scipy.special import logsumexp
    from sportsreg.core.candidates import _messages
    frame, body, samples, rng = _bp_frame(golf)
    n, sigma, log_a = 6, 0.05, np.log(0.2)
    old = [samples(p, n) for p in range(body.n_parts)]
    new = [samples(p, n) for p in range(body.n_parts)]
    rots, orig = (np.stack([o[k] for o in old]) for k in (0, 1))
    new_r, new_o = (np.stack([o[k] for o in new]) for k in (0, 1))
    log_phi = rng.normal(0, 3, (body.n_parts, n))
    # the first pass has no incoming messages: a sender's weight is its own log φ
    got = _messages(frame, {}, log_phi, rots, orig, new_r, new_o, sigma, log_a, m)
    assert set(got) == set(frame.down) | set(frame.up)
    for (q, p), total in got.items():
        down = (q, p) in frame.down
        top = np.argsort(log_phi[q])[::-1][:m]
        psi = [[_psi_one(frame, body, q, p, down, (rots[q, j], orig[q, j]),
                         (new_r[p, i], new_o[p, i]), sigma, log_a) for i in range(n)]
               for j in top]
        want = logsumexp(log_phi[q][top][:, None] + np.array(psi), axis=0)
        np.testing.assert_allclose(total, want, rtol=1e-5, atol=1e-3)


def _psi_one(frame, body, q, p, down, sender, receiver, sigma, log_a):
    """log ψ of one sender pose and one receiver pose, from the definition."""
    sr, rr = sender[0], receiver[0]
    (pr, po), (_, co) = (sender, receiver) if down else (receiver, sender)
    child = p if down else q
    out = -np.sum((po + pr @ frame.attach[child] - co) ** 2) / sigma ** 2
    lo, hi = body.bend_range[child]
    angle = np.degrees(np.arccos(np.clip((sr @ frame.axis[q]) @ (rr @ frame.axis[p]), -1, 1)))
    return out + (log_a if np.isfinite(lo) and not lo <= angle <= hi else 0.0)


def test_block_log_sum_exp_is_the_definition():
    from sportsreg.core.candidates import _logsumexp_blocks
    rng = np.random.default_rng(0)
    a = rng.normal(0, 30, (3, 6, 4)).astype(np.float32)
    a[1, :, 2] = -np.inf                              # a receiver no sample reaches
    with np.errstate(divide="ignore"):
        want = np.log(np.exp(a.astype(float)).sum(axis=1))
    np.testing.assert_allclose(_logsumexp_blocks(a.copy()), want, rtol=1e-5)
    with pytest.raises(ValueError, match="float32"):
        _logsumexp_blocks(a.astype(float))


def test_same_seed_same_result(golf, run330):
    obs, local, root, _ = _frame(golf, 330)
    cands, beliefs, _ = run330
    again, b2 = frame_candidates(obs, golf[2], golf[1], local, root, SMALL, rng=1)
    assert again.flips == cands.flips
    np.testing.assert_array_equal(again.local_rotations, cands.local_rotations)
    np.testing.assert_array_equal(b2.log_weights, beliefs.log_weights)
    other, b3 = frame_candidates(obs, golf[2], golf[1], local, root, SMALL, rng=2)
    assert not np.array_equal(b3.rotations, beliefs.rotations)


def test_deviated_init_is_corrected(golf):
    m, body, cam = golf
    rng = np.random.default_rng(5)
    init_err, best_err = [], []
    for t in (100, 250, 330):
        obs, local, root, truth = _frame(golf, t)
        start = _turned(rng, truth, 15.0, signs=True)
        init_local = body.pose_parts(local, start)
        cands, _ = frame_candidates(obs, cam, body, init_local, root, SMALL, rng=1)
        init_err.append(body.posture_error(start, truth).mean())
        best_err.append(body.posture_error(cands.part_rotations, truth[None]).mean(-1).min())
    init_err, best_err = np.array(init_err), np.array(best_err)
    assert np.all(best_err < init_err), (init_err, best_err)
    assert np.mean(init_err - best_err) > 1.0, (init_err, best_err)


def test_a_bent_trunk_is_turned_back_with_the_arms(golf):
    # the initial posture has the trunk bent 20° in the image plane, carrying the
    # head and both arms with it; the rest is the truth
    m, body, cam = golf
    torso = body.names.index("torso")
    j = body.joint[torso]
    bend = rot.axis_angle_to_matrix(cam.rotation[2] * np.radians(20.0))
    init_err, torso_err, err = [], [], []
    for t in (100, 250, 330):
        obs, local, root, truth = _frame(golf, t)
        g, _ = m.skeleton.forward_kinematics(local, root)
        init_local = local.copy()
        init_local[j] = g[m.skeleton.parents[j]].T @ bend @ g[j]
        gi, xi = m.skeleton.forward_kinematics(init_local, root)
        init_err.append(body.posture_error(body.part_frames(gi, xi)[0], truth).mean())
        cands, _ = frame_candidates(obs, cam, body, init_local, root, SMALL, rng=1)
        e = body.posture_error(cands.part_rotations[0], truth)
        torso_err.append(e[torso])
        err.append(e.mean())
    # moving the trunk alone (BP's part-by-part moves) left it 13-17° off
    assert np.mean(torso_err) < 8.0, torso_err
    assert np.mean(init_err) - np.mean(err) > 1.5, (init_err, err)


def test_the_prior_widens_only_for_a_posture_that_fits_badly(golf):
    m, body, cam = golf
    obs, local, root, truth = _frame(golf, 250)
    params = BPParams(samples=40, iterations=6, prior_widen=0.3, prior_widen_max=2.0)
    # the initial posture is the truth: it fits, the prior stays
    assert widened_prior(params, obs, cam, body, local, root) is params
    # every part turned 20°: it fits badly, the prior widens up to the cap
    start = _turned(np.random.default_rng(2), truth, 20.0)
    wide = widened_prior(params, obs, cam, body, body.pose_parts(local, start), root)
    assert params.prior_deg < wide.prior_deg <= 2.0 * params.prior_deg
    # and its centre follows the parents as far as it widens
    assert wide.prior_follow == pytest.approx(params.prior_follow_max
                                              * (wide.prior_deg / params.prior_deg - 1.0))
    assert dataclasses.replace(wide, prior_deg=params.prior_deg, prior_follow=0.0) == params
    full = dataclasses.replace(params, prior_follow_max=1.0)
    assert widened_prior(full, obs, cam, body, body.pose_parts(local, start),
                         root).prior_follow == pytest.approx(wide.prior_follow
                                                             / params.prior_follow_max)
    # off: never
    off = dataclasses.replace(params, prior_widen=0.0)
    assert widened_prior(off, obs, cam, body, body.pose_parts(local, start), root) is off


def test_the_prior_centre_follows_the_parents_estimate_by_its_share(golf):
    from sportsreg.core.candidates import _prior_centre
    m, body, cam = golf
    g, x = m.skeleton.forward_kinematics(m.rotations[100], m.root[100])
    init, _ = body.part_frames(g, x)
    axis = body.axis_local()
    upper, fore = body.names.index("left_upper_arm"), body.names.index("left_forearm")
    assert body.parent[fore] == upper and not body.full_frame[fore]
    turn = rot.axis_angle_to_matrix(np.array([0.0, 0.0, np.radians(30.0)]))
    est = init.copy()
    est[upper] = turn @ init[upper]                    # BP turned the upper arm by 30°
    own = init[fore] @ axis[fore]
    np.testing.assert_allclose(_prior_centre(body, axis, init, est, fore, 0.0), own)
    np.testing.assert_allclose(_prior_centre(body, axis, init, est, fore, 1.0), turn @ own,
                               atol=1e-12)
    half = _prior_centre(body, axis, init, est, fore, 0.5)   # half way, on the unit sphere
    assert rot.direction_angle(half, own) == pytest.approx(
        rot.direction_angle(half, turn @ own), abs=1e-9)
    # a full-frame part takes the nearer of the two whole rotations; the root, its own
    full = next(p for p in range(body.n_parts) if body.full_frame[p] and body.parent[p] >= 0)
    est[body.parent[full]] = turn @ init[body.parent[full]]
    np.testing.assert_allclose(_prior_centre(body, axis, init, est, full, 0.4), init[full])
    np.testing.assert_allclose(_prior_centre(body, axis, init, est, full, 0.6),
                               turn @ init[full], atol=1e-12)
    root = int(np.flatnonzero(body.parent < 0)[0])
    est[root] = turn @ init[root]
    assert np.allclose(_prior_centre(body, axis, init, est, root, 1.0),
                       init[root] if body.full_frame[root] else init[root] @ axis[root])


def test_a_widened_prior_corrects_a_badly_fitting_start_further(golf):
    m, body, cam = golf
    rng = np.random.default_rng(5)
    fixed, widened = [], []
    for t in (100, 250, 330):
        obs, local, root, truth = _frame(golf, t)
        init_local = body.pose_parts(local, _turned(rng, truth, 20.0))
        for out, widen in ((fixed, 0.0), (widened, 0.3)):
            # the widening alone (its centre following the parents is the bench's to judge)
            params = BPParams(samples=40, iterations=6, prior_widen=widen, prior_follow_max=0.0)
            cands, _ = frame_candidates(obs, cam, body, init_local, root, params, rng=1)
            out.append(body.posture_error(cands.part_rotations, truth[None]).mean(-1).min())
    assert np.mean(widened) < np.mean(fixed) - 0.3, (fixed, widened)


def test_a_hidden_part_keeps_its_initial_pose_only_where_the_image_allows_it(golf):
    """§10: a part hidden behind the others is kept at its initial pose; not when
    that pose sticks out of the silhouette (an arm the performer lowered in front
    of the body that the reference still raises)."""
    from sportsreg.core.candidates import _Frame, _occluded, _PartMasks
    m, body, _ = golf
    cam = Camera(azimuth=-90, elevation=0, scale=80.0, size=(160, 200)).looking_at(m.root[0])
    g, x = m.skeleton.forward_kinematics(m.rotations[200], m.root[200])
    obs = sil.Observation.from_mask(sil.render_mask(*sil.project_capsules(body, g, x, cam),
                                                    cam.size))
    params = BPParams()
    frame = _Frame(body, cam, obs, body.part_geometry(g, x), params)
    est_r, est_o = body.part_frames(g, x)          # the estimate: the truth itself
    forearm = body.names.index("left_forearm")
    masks = _PartMasks(frame)

    def init(axis, deg):                            # the forearm turned about a camera axis
        r = est_r.copy()
        r[forearm] = rot.axis_angle_to_matrix(cam.rotation[axis] * np.radians(deg)) @ r[forearm]
        return r

    def outside(r):                                 # its pixels off the silhouette
        ends = frame.part_ends(forearm, r[forearm][None], est_o[forearm][None])[0]
        crop, (x0, y0, x1, y1) = sil.render_crop(ends, frame.radius[forearm], obs.size)
        return np.count_nonzero(crop & ~obs.mask[y0:y1, x0:x1])

    # hidden at the estimate (the truth, behind the torso face-on) ...
    visible, area = masks.update(est_r, est_o).visible(forearm)
    assert visible / area < params.occluded_visible
    # ... and at a start hidden too (turned in depth about the vertical): kept there
    assert outside(init(1, 90.0)) == 0
    assert _occluded(frame, masks, est_r, est_o, init(1, 90.0), params)[forearm]
    assert _occluded(frame, masks, est_r, est_o, est_r, params)[forearm]
    # a start the silhouette contradicts (turned in the image plane): the estimate stands
    assert outside(init(2, 90.0)) > 10
    assert not _occluded(frame, masks, est_r, est_o, init(2, 90.0), params)[forearm]
    assert not _occluded(frame, masks, est_r, est_o, init(0, 90.0), params)[forearm]
