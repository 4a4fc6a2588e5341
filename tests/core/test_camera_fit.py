"""Stage 1 camera estimation on masks rendered by core (no Blender)."""

import dataclasses
import os
from pathlib import Path

import numpy as np
import pytest

from sportsreg.core import rotations as rot
from sportsreg.core.body import Body
from sportsreg.core.camera import Camera
from sportsreg.core.camera_fit import (CameraFit, estimate_camera, monotone_path,
                                       refit_camera, twin_azimuth)
from sportsreg.core.errors import InputError, SportsRegError, SportsRegWarning
from sportsreg.core.motion import Motion, sample_at
from sportsreg.core.silhouette import project_capsules, render_mask
from sportsreg.core.skeleton import Skeleton
from sportsreg.core.synth import performer_motion

REPO = Path(__file__).resolve().parents[2]
MOCAP = Path(os.environ.get("SPORTSREG_SHARED", REPO.parent / "shared")) / "data" / "mocap"


def _take(name):
    path = MOCAP / name
    if not path.is_file():
        pytest.skip(f"no {path} (set SPORTSREG_SHARED to the shared folder)")
    from sportsreg.core.bvh import read_bvh
    return read_bvh(path, scale=0.05644)


def _render(motion, camera, body=None, *, fps, n):
    """(n, H, W) core masks of `motion` seen by `camera`, at video rate `fps`."""
    body = body or Body.from_skeleton(motion.skeleton)
    video = sample_at(motion, np.arange(n) * motion.fps / fps)
    g, x = video.forward_kinematics()
    w, h = camera.size
    out = np.zeros((n, h, w), dtype=bool)
    for t in range(n):
        ends, radius = project_capsules(body, g[t], x[t], camera)
        out[t] = render_mask(ends, radius, camera.size)
    return out


def _az_error(a, b):
    return abs((a - b + 180.0) % 360.0 - 180.0)


# --- a symmetric toy body: the twin views are exact ------------------------

_PARTS = {"name": "toy", "parts": [
    {"name": "pelvis", "joint": "Hips", "end": "Spine", "error": "frame",
     "capsules": [["LeftUpLeg", "RightUpLeg", 0.1], ["Hips", "Spine", 0.13]]},
    {"name": "torso", "joint": "Spine", "end": "Head", "error": "frame",
     "capsules": [["Spine", "Head", 0.14], ["LeftArm", "RightArm", 0.06]]},
    {"name": "head", "joint": "Head", "end": "Head.tip",
     "capsules": [["Head", "Head.tip", 0.09]]},
    *[{"name": f"{s}_{p}", "joint": j, "end": e, "capsules": [[j, e, r]]}
      for s, side in (("left", "Left"), ("right", "Right"))
      for p, j, e, r in (("upper_arm", f"{side}Arm", f"{side}ForeArm", 0.05),
                         ("forearm", f"{side}ForeArm", f"{side}ForeArm.tip", 0.04),
                         ("thigh", f"{side}UpLeg", f"{side}Leg", 0.07),
                         ("shank", f"{side}Leg", f"{side}Leg.tip", 0.05))]]}


def _toy_skeleton():
    """A person mirror symmetric in the plane y = 0, facing +X, left side at +Y."""
    j = [("Hips", -1, (0, 0, 0)), ("Spine", 0, (0, 0, 0.25)), ("Head", 1, (0, 0, 0.3)),
         ("LeftArm", 1, (0, 0.2, 0.25)), ("LeftForeArm", 3, (0, 0, -0.3)),
         ("RightArm", 1, (0, -0.2, 0.25)), ("RightForeArm", 5, (0, 0, -0.3)),
         ("LeftUpLeg", 0, (0, 0.1, 0)), ("LeftLeg", 7, (0, 0, -0.45)),
         ("RightUpLeg", 0, (0, -0.1, 0)), ("RightLeg", 9, (0, 0, -0.45))]
    tips = np.full((len(j), 3), np.nan)
    for name, tip in (("Head", 0.2), ("LeftForeArm", -0.28), ("RightForeArm", -0.28),
                      ("LeftLeg", -0.45), ("RightLeg", -0.45)):
        tips[[n for n, _, _ in j].index(name)] = (0, 0, tip)
    return Skeleton([n for n, _, _ in j], [p for _, p, _ in j], [o for _, _, o in j], tips)


def _toy_motion(*, raise_right, raise_left, still=8, moving=22, fps=25.0):
    """Arms hang still for `still` frames, then rise sideways (about ±X) to 100°."""
    sk = _toy_skeleton()
    n = still + moving
    angle = np.radians(100.0) * np.clip((np.arange(n) - still + 1) / moving, 0.0, 1.0)
    axes = np.zeros((n, sk.n_joints, 3))
    axes[:, sk.names.index("RightArm"), 0] = -angle * raise_right   # towards -Y
    axes[:, sk.names.index("LeftArm"), 0] = angle * raise_left      # towards +Y
    # a small forward lean, so that the elevation shows in the silhouette
    axes[:, sk.names.index("Spine"), 1] = np.radians(15.0)
    rotations = rot.axis_angle_to_matrix(axes)
    root = np.tile([0.0, 0.0, 1.0], (n, 1))
    return Motion(sk, rotations, root, fps, "toy")


def _toy_camera(azimuth, elevation=6.0):
    return Camera(azimuth, elevation, 95.0, (0.0, 0.0), (200, 220)).looking_at([0, 0, 0.95])


# --- hand-worked pieces ------------------------------------------------------

def test_twin_azimuth_by_hand():
    # a body facing +X is symmetric in y = 0: the twin of θ is -θ
    assert twin_azimuth(30.0, 0.0) == pytest.approx(-30.0)
    assert twin_azimuth(-90.0, 0.0) == pytest.approx(90.0)   # face-on <-> back view
    assert twin_azimuth(0.0, 0.0) == pytest.approx(0.0)      # a side view is its own twin
    # facing +Y: symmetric in x = 0, the twin of θ is 180 - θ
    assert twin_azimuth(30.0, 90.0) == pytest.approx(150.0)


def test_twin_view_of_a_symmetric_body_is_exact():
    """S(θ, φ) == S(twin θ, -φ) pixel for pixel for a mirror-symmetric posture."""
    m = _toy_motion(raise_right=0, raise_left=0)
    body = Body.from_skeleton(m.skeleton, _PARTS)
    g, x = m.skeleton.forward_kinematics(m.rotations[0], m.root[0])
    for az, el in ((-90.0, 6.0), (30.0, 12.0), (135.0, -5.0)):
        a = _toy_camera(az, el)
        b = _toy_camera(float(twin_azimuth(az, 0.0)), -el)
        ma = render_mask(*project_capsules(body, g, x, a), a.size)
        mb = render_mask(*project_capsules(body, g, x, b), b.size)
        assert ma.sum() > 1000
        assert np.count_nonzero(ma ^ mb) <= 0.002 * ma.sum()
        # and it is not the same view: the image of a point off the plane moves
        assert _az_error(a.azimuth, b.azimuth) > 20 or abs(a.elevation - b.elevation) > 10


def test_monotone_path_by_hand():
    cost = np.array([[0.0, 5.0, 5.0],
                     [4.0, 1.0, 0.0],
                     [9.0, 9.0, 1.0]])
    times = np.array([0.0, 1.0, 2.0])
    # free to jump: 0 -> 2 -> 2
    total, path = monotone_path(cost, times, np.array([5.0, 5.0]))
    assert path.tolist() == [0, 2, 2] and total == pytest.approx(1.0)
    # one column per step at most: 0 -> 1 -> 2
    total, path = monotone_path(cost, times, np.array([1.0, 1.0]))
    assert path.tolist() == [0, 1, 2] and total == pytest.approx(2.0)
    # no step allowed: stays on column 0
    total, path = monotone_path(cost, times, np.array([0.0, 0.0]))
    assert path.tolist() == [0, 0, 0] and total == pytest.approx(13.0)


# --- round trips ---------------------------------------------------------------

@pytest.mark.parametrize("view,azimuth", [("side", 0.0), ("face", -90.0), ("oblique", 135.0)])
def test_recovers_a_known_camera_on_golf(view, azimuth):
    ref = _take("golf_cmu64_01.bvh")
    truth = Camera(azimuth, 5.0, 100.0, (0.0, 0.0), (320, 240)).looking_at(
        ref.root[0] + [0.0, 0.0, -0.15])
    masks = _render(ref, truth, fps=25.0, n=70)   # address, then into the backswing
    fit = estimate_camera(masks, ref, fps=25.0, rng=0)
    assert isinstance(fit, CameraFit)
    cam = fit.camera
    assert _az_error(cam.azimuth, azimuth) < 2.0, fit
    # the least well determined parameter: over seeds 0-3 the fitted elevation
    # scatters 0-10° on these views, with the toes 3 cm thick as with 6 cm
    assert abs(cam.elevation - 5.0) < 5.0, fit
    assert abs(cam.scale / truth.scale - 1) < 0.015, fit
    # the world origin lands where it should (the body is 1-3 m from it)
    assert np.allclose(cam.offset, truth.offset, atol=4.0), fit
    assert cam.size == truth.size
    assert fit.score < 0.06 and not fit.ambiguous
    assert fit.alternatives[0].camera == cam
    assert fit.fixed == ()


@pytest.mark.parametrize("joints,axis,deg,azimuth", [
    (("LeftUpLeg", "RightUpLeg"), 0, 20.0, 0.0),   # legs apart at the start, side on
    (("LowerBack",), 1, 25.0, -90.0),              # the back bent at the start, face-on
])
def test_the_whole_clip_corrects_a_start_unlike_the_reference(joints, axis, deg, azimuth):
    # the performer starts in another posture than the reference's (held for 10
    # frames, gone by frame 20), then moves as the reference does
    ref = _take("golf_cmu64_01.bvh")
    fps = 25.0
    n = int(ref.n_frames / ref.fps * fps)
    t = np.arange(n)
    dev = np.zeros((n, ref.skeleton.n_joints, 3))
    for j in joints:
        dev[:, ref.skeleton.names.index(j), axis] = np.radians(deg) * np.clip((20 - t) / 10, 0, 1)
    perf = performer_motion(ref, t * ref.fps / fps, video_fps=fps, deviations=dev)
    truth = Camera(azimuth, 5.0, 100.0, (0.0, 0.0), (320, 240)).looking_at(
        ref.root[0] + [0.0, 0.0, -0.15])
    masks = _render(perf, truth, fps=fps, n=n)
    first = estimate_camera(masks, ref, fps=fps, rng=0, clip_samples=0).camera
    # from the first frames and the segment alone the view is well off
    assert (_az_error(first.azimuth, azimuth) > 10.0 or abs(first.elevation - 5.0) > 15.0
            or abs(first.scale / truth.scale - 1) > 0.05), first
    cam = estimate_camera(masks, ref, fps=fps, rng=0).camera
    assert _az_error(cam.azimuth, azimuth) < 2.0, cam
    assert abs(cam.elevation - 5.0) < 3.0, cam
    assert abs(cam.scale / truth.scale - 1) < 0.015, cam


def test_twin_is_resolved_by_the_motion_that_follows():
    """Static frames are exactly ambiguous (front vs back); the right arm's rise decides."""
    m = _toy_motion(raise_right=1, raise_left=0)
    body = Body.from_skeleton(m.skeleton, _PARTS)
    truth = _toy_camera(-90.0)
    masks = _render(m, truth, body, fps=25.0, n=m.n_frames)
    # from the still frames alone the twin scores the same: reported ambiguous
    still = estimate_camera(masks[:6], m, body=body, frames=6, rng=1)
    assert still.ambiguous
    views = {round(h.camera.azimuth / 90.0) * 90 % 360 for h in still.alternatives}
    assert {270, 90} <= views
    # with the frames that follow, the front view wins clearly
    fit = estimate_camera(masks, m, body=body, fps=25.0, rng=1)
    assert _az_error(fit.camera.azimuth, -90.0) < 3.0, fit
    assert not fit.ambiguous
    twin = [h for h in fit.alternatives[1:] if _az_error(h.camera.azimuth, 90.0) < 10]
    assert twin and twin[0].follow_score > 1.5 * fit.follow_score


def test_symmetric_motion_leaves_the_twin_ambiguous():
    m = _toy_motion(raise_right=1, raise_left=1)
    body = Body.from_skeleton(m.skeleton, _PARTS)
    masks = _render(m, _toy_camera(-90.0), body, fps=25.0, n=m.n_frames)
    fit = estimate_camera(masks, m, body=body, fps=25.0, rng=1)
    assert fit.ambiguous
    views = sorted(round(h.camera.azimuth) for h in fit.alternatives[:2])
    assert _az_error(views[0], -90) < 5 and _az_error(views[1], 90) < 5


def test_same_seed_same_result():
    m = _toy_motion(raise_right=1, raise_left=0)
    body = Body.from_skeleton(m.skeleton, _PARTS)
    masks = _render(m, _toy_camera(40.0), body, fps=25.0, n=m.n_frames)
    a = estimate_camera(masks, m, body=body, fps=25.0, rng=7)
    b = estimate_camera(masks, m, body=body, fps=25.0, rng=7)
    assert a.camera == b.camera and a.score == b.score


def test_views_scored_in_worker_processes_give_the_same_camera(monkeypatch):
    import multiprocessing
    from concurrent.futures import ProcessPoolExecutor
    from sportsreg.core import camera_fit
    m = _toy_motion(raise_right=1, raise_left=0)
    body = Body.from_skeleton(m.skeleton, _PARTS)
    masks = _render(m, _toy_camera(40.0), body, fps=25.0, n=m.n_frames)
    alone = estimate_camera(masks, m, body=body, fps=25.0, rng=7)
    off = dataclasses.replace(alone.camera, azimuth=alone.camera.azimuth + 9.0)
    matched = np.arange(m.n_frames, dtype=float)
    refit_alone = refit_camera(masks, m, off, matched, body=body)
    here = []                      # the views scored in this process
    view = camera_fit._view
    monkeypatch.setattr(camera_fit, "_view", lambda *a: here.append(a) or view(*a))
    estimate_camera(masks, m, body=body, fps=25.0, rng=7)
    alone_here = len(here)
    here.clear()
    # a pool of its own: worker_pool gives none once bpy is loaded (the add-on's tests)
    with ProcessPoolExecutor(2, mp_context=multiprocessing.get_context("spawn")) as pool:
        # the same views in the same order, whichever process scores them
        shared = estimate_camera(masks, m, body=body, fps=25.0, rng=7, pool=pool)
        refit_shared = refit_camera(masks, m, off, matched, body=body, pool=pool)
    assert shared.camera == alone.camera and shared.score == alone.score
    assert refit_shared == refit_alone
    # the workers scored the batches: this process only the views one at a time
    assert 0 < len(here) < alone_here / 4


class _BrokenPool:
    def map(self, *args):
        from concurrent.futures.process import BrokenProcessPool
        raise BrokenProcessPool("no")


def test_views_are_scored_here_when_the_workers_cannot_start():
    m = _toy_motion(raise_right=1, raise_left=0)
    body = Body.from_skeleton(m.skeleton, _PARTS)
    masks = _render(m, _toy_camera(40.0), body, fps=25.0, n=m.n_frames)
    alone = estimate_camera(masks, m, body=body, fps=25.0, rng=7)
    with pytest.warns(SportsRegWarning, match="could not start"):
        fit = estimate_camera(masks, m, body=body, fps=25.0, rng=7, pool=_BrokenPool())
    assert fit.camera == alone.camera
    m = _toy_motion(raise_right=1, raise_left=0)
    body = Body.from_skeleton(m.skeleton, _PARTS)
    masks = _render(m, _toy_camera(-60.0), body, fps=25.0, n=m.n_frames)
    small = estimate_camera(masks, m, body=body, fps=25.0, rng=2)
    big = masks.repeat(3, axis=1).repeat(3, axis=2)         # a person 3 x taller
    fit = estimate_camera(big, m, body=body, fps=25.0, rng=2, max_height=200)
    assert fit.camera.size == (600, 660)
    assert fit.camera.azimuth == pytest.approx(small.camera.azimuth)
    assert fit.camera.scale == pytest.approx(3 * small.camera.scale)
    # pixel centres: full x = 3 x_small + 1
    assert np.allclose(fit.camera.offset, 3 * np.asarray(small.camera.offset) + 1.0)
    # a fixed offset comes back exactly as given
    fit = estimate_camera(big[:5], m, body=body, offset=(301.25, 400.5), rng=2)
    assert fit.camera.offset == (301.25, 400.5)


# --- the refit on a temporal correspondence ----------------------------------------

def _walk_off_clip(azimuth, *, n_off=30, fps=25.0):
    """Golf 64_01 seen by a known camera, then 30 frames of the golfer turning away
    and walking off -> (reference, camera, masks, (T',) matched frame, NaN off it)."""
    ref = _take("golf_cmu64_01.bvh")
    truth = Camera(azimuth, 5.0, 100.0, (0.0, 0.0), (320, 240)).looking_at(
        ref.root[0] + [0.0, 0.0, -0.15])
    n = int(ref.n_frames / ref.fps * fps)
    last = ref.frames(np.full(n_off, ref.n_frames - 1))
    k = np.linspace(0.0, 1.0, n_off)
    rotations = last.rotations.copy()
    rotations[:, 0] = rot.axis_rotation("Z", np.radians(90.0 * k)) @ rotations[:, 0]
    off = Motion(ref.skeleton, rotations, last.root + np.outer(k, [0.0, 0.6, 0.0]), fps)
    masks = np.concatenate([_render(ref, truth, fps=fps, n=n),
                            _render(off, truth, fps=fps, n=n_off)])
    matched = np.concatenate([np.arange(n) * ref.fps / fps, np.full(n_off, np.nan)])
    return ref, truth, masks, matched


@pytest.mark.parametrize("azimuth", [0.0, -90.0])
def test_refit_finds_the_view_from_the_matched_frames_alone(azimuth):
    ref, truth, masks, matched = _walk_off_clip(azimuth)
    off = Camera(truth.azimuth + 7.0, truth.elevation + 8.0, 0.95 * truth.scale,
                 truth.offset, truth.size)
    cam = refit_camera(masks, ref, off, matched)
    assert _az_error(cam.azimuth, azimuth) < 1.5, cam
    assert abs(cam.elevation - 5.0) < 2.0, cam
    assert abs(cam.scale / truth.scale - 1) < 0.015, cam
    assert np.allclose(cam.offset, truth.offset, atol=4.0), cam
    # the frames marked outside (NaN) play no part: without them, the same camera
    inside = np.isfinite(matched)
    assert refit_camera(masks[inside], ref, off, matched[inside]) == cam


def test_refit_keeps_the_users_values_and_answers_in_full_size():
    ref, truth, masks, matched = _walk_off_clip(0.0)
    off = Camera(truth.azimuth + 7.0, truth.elevation + 8.0, 0.95 * truth.scale,
                 truth.offset, truth.size)
    cam = refit_camera(masks, ref, off, matched, azimuth=3.0, scale=101.5)
    assert cam.azimuth == 3.0 and cam.scale == 101.5
    assert abs(cam.elevation - 5.0) < 3.0, cam
    small = refit_camera(masks, ref, off, matched)
    big = masks[::4].repeat(3, axis=1).repeat(3, axis=2)       # a person 3 x taller
    start = Camera(off.azimuth, off.elevation, 3 * off.scale,
                   tuple(3 * np.asarray(off.offset) + 1.0), (960, 720))
    cam = refit_camera(big, ref, start, matched[::4], max_height=200)
    assert cam.size == (960, 720)
    assert _az_error(cam.azimuth, small.azimuth) < 1.5
    assert abs(cam.scale / (3 * small.scale) - 1) < 0.015


def test_segmented_masks_take_the_scale_from_pairs_topped_by_a_thick_part():
    # a segmentation loses 1-2 px wide hands against the background: here the
    # hands and forearms are gone from every frame where they top the body
    ref, truth, masks, matched = _walk_off_clip(0.0, n_off=0)
    body = Body.from_skeleton(ref.skeleton)
    g, x = sample_at(ref, matched).forward_kinematics()
    thin = np.isin(body.cap_part, [body.names.index(n) for n in body.names
                                   if n.endswith(("hand", "forearm"))])
    lost, up = masks.copy(), np.zeros(len(masks), dtype=bool)
    for t in range(len(masks)):
        ends, radius = project_capsules(body, g[t], x[t], truth)
        if thin[np.argmin(ends[:, :, 1].min(1) - radius)]:
            lost[t] = render_mask(ends[~thin], radius[~thin], truth.size)
            up[t] = True
    # a clip spent mostly with the hands up: only every third of the other
    # frames is matched, so that the hands top most of the refit's pairs
    matched = np.where(up | (np.cumsum(~up) % 3 == 0), matched, np.nan)
    assert 0.55 < up[np.isfinite(matched)].mean() < 0.8, up[np.isfinite(matched)].mean()
    off = Camera(truth.azimuth + 7.0, truth.elevation + 8.0, 0.95 * truth.scale,
                 truth.offset, truth.size)
    given = refit_camera(lost, ref, off, matched)
    segmented = refit_camera(lost, ref, off, matched, segmented=True)
    assert given.scale / truth.scale - 1 < -0.02, given
    assert abs(segmented.scale / truth.scale - 1) < 0.015, segmented
    # the view is searched as before: only the scale (and the offset with it) moves
    assert (segmented.azimuth, segmented.elevation) == (given.azimuth, given.elevation)
    # on whole masks the thick-topped pairs measure the same scale
    whole = refit_camera(masks, ref, off, matched, segmented=True)
    assert abs(whole.scale / truth.scale - 1) < 0.015, whole


def test_refit_without_matched_frames_keeps_the_camera():
    ref, truth, masks, matched = _walk_off_clip(0.0, n_off=2)
    none = np.full(len(masks), np.nan)
    none[5] = 10.0
    assert refit_camera(masks, ref, truth, none) is truth


def test_fit_camera_refits_on_the_frames_stage2_matches_inside(monkeypatch):
    from sportsreg.core import pipeline
    ref, truth, masks, walk_matched = _walk_off_clip(-90.0)
    seen = {}
    real = pipeline.refit_camera

    def spy(masks, reference, camera, matched, **kw):
        if "camera" not in seen:                      # the first round's
            seen.update(camera=camera, matched=matched, fixed=kw)
        return real(masks, reference, camera, matched, **kw)

    monkeypatch.setattr(pipeline, "refit_camera", spy)
    fit = pipeline.fit_camera(ref, masks, fps=25.0, config=pipeline.Config(overhang=0.3),
                              rng=0, refits=1)
    first = estimate_camera(masks, ref, fps=25.0, rng=0)
    assert fit.alternatives[0].camera == first.camera == seen["camera"]
    walk = np.isnan(walk_matched)
    assert np.isnan(seen["matched"][walk]).mean() > 0.8        # stage 2 flags the walk-off
    assert np.isfinite(seen["matched"][~walk]).mean() > 0.9
    assert _az_error(fit.camera.azimuth, -90.0) < 2.0, fit.camera
    assert abs(fit.camera.scale / truth.scale - 1) < 0.015, fit.camera
    # the user's values reach the refit; all four given, stage 1's answer is final
    seen.clear()
    fit = pipeline.fit_camera(ref, masks, fps=25.0, rng=0, elevation=5.0)
    assert fit.camera.elevation == 5.0 and seen["fixed"]["elevation"] == 5.0
    seen.clear()
    fit = pipeline.fit_camera(ref, masks, fps=25.0, rng=0, azimuth=-90.0, elevation=5.0,
                              scale=100.0, offset=truth.offset)
    assert fit.camera == truth and not seen


def _turned(cam, deg):
    return Camera(cam.azimuth + deg, cam.elevation, cam.scale, cam.offset, cam.size)


def test_fit_camera_keeps_the_refit_stage2_matches_best_over_its_rounds(monkeypatch):
    from sportsreg.core import pipeline
    ref, truth, masks, _ = _walk_off_clip(-90.0, n_off=2)
    runs = []
    real_stage2 = pipeline._stage2
    monkeypatch.setattr(pipeline, "_stage2", lambda *a: runs.append(a[3]) or real_stage2(*a))
    monkeypatch.setattr(pipeline, "estimate_camera", lambda *a, **kw: dataclasses.replace(
        estimate_camera(*a, **kw), camera=_turned(truth, 25.0)))
    # each refit turns the view by 15° or more, so every one is matched by
    # stage 2 in its turn: the one under the true view matches best
    answers = [truth, _turned(truth, 15.0), _turned(truth, 30.0)]
    calls = []

    def refit(masks, reference, camera, matched, **kw):
        calls.append(camera)
        return answers[len(calls) - 1]

    monkeypatch.setattr(pipeline, "refit_camera", refit)
    fit = pipeline.fit_camera(ref, masks, fps=25.0, rng=0, refits=3)
    assert calls == [_turned(truth, 25.0)] + answers[:2] and runs == calls + answers[2:]
    assert fit.camera == truth
    # one round: the refit is final, with no run of stage 2 to score it
    runs.clear(), calls.clear()
    assert pipeline.fit_camera(ref, masks, fps=25.0, rng=0, refits=1).camera == truth
    assert len(runs) == 1
    # a refit that turns the view by less than _REFIT_SETTLED_DEG is final
    runs.clear()
    monkeypatch.setattr(pipeline, "refit_camera",
                        lambda m, r, camera, c, **kw: _turned(camera, 1.0))
    fit = pipeline.fit_camera(ref, masks, fps=25.0, rng=0, refits=3)
    assert len(runs) == 1 and fit.camera == _turned(runs[0], 1.0)
    for bad in (0, 1.5, True):
        with pytest.raises(InputError, match="refits"):
            pipeline.fit_camera(ref, masks, fps=25.0, rng=0, refits=bad)


def test_refit_bad_input_names_the_frame_or_parameter():
    ref, truth, masks, matched = _walk_off_clip(0.0, n_off=2)
    with pytest.raises(InputError, match="one reference frame per video frame"):
        refit_camera(masks, ref, truth, matched[:-1])
    bad = matched.copy()
    bad[3] = ref.n_frames + 5
    with pytest.raises(InputError, match="frame 3: matched reference frame"):
        refit_camera(masks, ref, truth, bad)
    with pytest.raises(InputError, match="camera image is 160x120"):
        refit_camera(masks, ref, Camera(0.0, 5.0, 50.0, (0.0, 0.0), (160, 120)), matched)
    with pytest.raises(InputError, match="samples"):
        refit_camera(masks, ref, truth, matched, samples=1)


# --- user overrides --------------------------------------------------------------

def test_user_overrides_are_kept_and_the_rest_is_fitted():
    m = _toy_motion(raise_right=1, raise_left=0)
    body = Body.from_skeleton(m.skeleton, _PARTS)
    truth = _toy_camera(-60.0)
    masks = _render(m, truth, body, fps=25.0, n=m.n_frames)
    # a wrong azimuth is the user's choice: kept exactly
    fit = estimate_camera(masks[:5], m, body=body, azimuth=-50.0, rng=0)
    assert fit.camera.azimuth == -50.0 and fit.fixed == ("azimuth",)
    assert all(h.camera.azimuth == -50.0 for h in fit.alternatives)
    # the true elevation and scale given: azimuth and offset still found
    fit = estimate_camera(masks, m, body=body, elevation=6.0, scale=95.0, fps=25.0, rng=0)
    assert fit.camera.elevation == 6.0 and fit.camera.scale == 95.0
    assert fit.fixed == ("elevation", "scale")
    assert _az_error(fit.camera.azimuth, -60.0) < 3.0
    assert np.allclose(fit.camera.offset, truth.offset, atol=3.0)
    # the offset given: kept exactly, scale still found
    fit = estimate_camera(masks[:5], m, body=body, offset=truth.offset, rng=0)
    assert fit.camera.offset == truth.offset
    assert abs(fit.camera.scale / 95.0 - 1) < 0.03
    # everything given: that camera comes back
    fit = estimate_camera(masks[:5], m, body=body, azimuth=-60.0, elevation=6.0,
                          scale=95.0, offset=truth.offset, rng=0)
    assert fit.camera == truth
    assert fit.score < 0.05


# --- bad input ------------------------------------------------------------------

@pytest.fixture(scope="module")
def toy():
    m = _toy_motion(raise_right=1, raise_left=0)
    body = Body.from_skeleton(m.skeleton, _PARTS)
    masks = _render(m, _toy_camera(-90.0), body, fps=25.0, n=6)
    return m, body, masks


def test_empty_masks_mean_no_person(toy):
    m, body, masks = toy
    with pytest.raises(SportsRegError, match="no person"):
        estimate_camera(np.zeros_like(masks), m, body=body)
    # a person appearing only after the first frames is not at the start
    late = masks.copy()
    late[:3] = False
    with pytest.raises(SportsRegError, match="no person"):
        estimate_camera(late, m, body=body, frames=3)


@pytest.mark.parametrize("bad,word", [
    (lambda mk: mk[0], "masks"),                         # (H, W), not (T', H, W)
    (lambda mk: mk[:, :4, :4], "masks"),                 # too small
    (lambda mk: mk[:0], "masks"),                        # no frames
    (lambda mk: np.where(mk, np.nan, 0.0), "masks"),     # NaN
    (lambda mk: mk.astype(str), "masks"),                # not numbers
])
def test_bad_masks_name_the_parameter(toy, bad, word):
    m, body, masks = toy
    with pytest.raises(InputError, match=word):
        estimate_camera(bad(masks), m, body=body)


def test_nan_masks_name_the_frame(toy):
    m, body, masks = toy
    f = masks.astype(float)
    f[4, 10, 10] = np.nan
    with pytest.raises(InputError, match="frame 4"):
        estimate_camera(f, m, body=body)


@pytest.mark.parametrize("kwargs,word", [
    ({"frames": 0}, "frames"), ({"frames": 2.5}, "frames"),
    ({"azimuth": np.nan}, "azimuth"), ({"elevation": 95.0}, "elevation"),
    ({"scale": -3.0}, "scale"), ({"scale": "big"}, "scale"),
    ({"offset": (1.0,)}, "offset"), ({"offset": (1.0, np.inf)}, "offset"),
    ({"fps": 0.0}, "fps"), ({"body": "capsules"}, "body"),
    ({"clip_samples": 1}, "clip_samples"), ({"clip_samples": -2}, "clip_samples"),
])
def test_bad_options_name_the_parameter(toy, kwargs, word):
    m, body, masks = toy
    kwargs = {"body": body, **kwargs}
    with pytest.raises(InputError, match=word):
        estimate_camera(masks, m, **kwargs)


def test_a_person_cut_by_the_border_is_warned_about(toy):
    m, body, masks = toy
    cut = masks[:, :, 95:]                       # the left half of the body is gone
    assert cut[0, :, 0].any()
    with pytest.warns(SportsRegWarning, match="border"):
        estimate_camera(cut, m, body=body, azimuth=-90.0, elevation=6.0)


def test_reference_must_be_a_motion(toy):
    _, body, masks = toy
    with pytest.raises(InputError, match="reference"):
        estimate_camera(masks, np.zeros((3, 4)), body=body)


def test_body_of_another_skeleton_is_refused(toy):
    m, _, masks = toy
    ref = _take("golf_cmu64_01.bvh")
    with pytest.raises(InputError, match="body"):
        estimate_camera(masks, m, body=Body.from_skeleton(ref.skeleton))
