"""core.pipeline: mask checks, and register() end to end on core-rendered golf frames."""

import os
import sys
from dataclasses import fields

import numpy as np
import pytest

from sportsreg.core import report
from sportsreg.core import rotations as rot
from sportsreg.core import silhouette as sil
from sportsreg.core.body import Body
from sportsreg.core.candidates import BPParams
from sportsreg.core.errors import InputError
from sportsreg.core.motion import resample
from sportsreg.core.pipeline import (Config, Registration, _run_stage3, _starts_anywhere,
                                     check_masks, check_upright, find_order, fit_camera,
                                     register, sideways_frames, transform_reference)
from sportsreg.core.refine import RefineParams

from mocap import sample_clip  # tests/core/mocap.py

SMALL = BPParams(samples=30, iterations=4, candidates=8)


# ------------------------------------------------------------------ check_masks

def _masks(n=4, size=(20, 16)):
    m = np.zeros((n, size[1], size[0]), bool)
    m[:, 4:12, 6:14] = True
    return m


def test_check_masks_accepts_and_converts():
    out = check_masks(_masks().astype(np.uint8) * 255, size=(20, 16))
    assert out.dtype == bool and out.shape == (4, 16, 20)


def test_check_masks_empty_frame():
    m = _masks(5)
    m[3] = False
    with pytest.raises(InputError, match=r"^frame 3: .*empty"):
        check_masks(m)


def test_check_masks_names_frames_by_their_given_numbers():
    m = _masks(5)
    m[3] = False
    with pytest.raises(InputError, match=r"^frame 43: .*empty"):
        check_masks(m, frames=np.arange(40, 45))
    with pytest.raises(InputError, match=r"one number per mask \(5\), got shape \(4,\)"):
        check_masks(m, frames=np.arange(4))


def test_check_masks_all_foreground_frame():
    m = _masks(5)
    m[2] = True
    with pytest.raises(InputError, match=r"^frame 2: .*100%"):
        check_masks(m)


def test_check_masks_one_frame():
    with pytest.raises(InputError, match="at least 2 frames, got 1"):
        check_masks(_masks(1))


def test_check_masks_wrong_size_and_shape():
    with pytest.raises(InputError, match="20x16 but the camera image is 32x16"):
        check_masks(_masks(), size=(32, 16))
    with pytest.raises(InputError, match="frames, height, width"):
        check_masks(np.ones((16, 20), bool))


def test_a_clip_turned_on_its_side_is_named_before_any_work():
    ref, masks, cam = sample_clip(slice(200, 248), scale=60.0, size=(130, 130))
    assert not sideways_frames(masks).any()
    check_upright(masks, ref)                                   # upright: nothing said
    turned = np.stack([np.rot90(m) for m in masks])
    assert sideways_frames(turned).all()
    with pytest.raises(InputError, match=r"clip\.mp4: the person lies on their side in "
                                         r"12 of the 12 frames while the reference stands"):
        check_upright(turned, ref, source="clip.mp4")
    with pytest.raises(InputError, match="lies on their side"):
        fit_camera(ref, turned, fps=30.0, config=Config(workers=1))
    check_upright(turned, ref, elevation=80.0)                  # seen from above: no test
    # a third of the frames upright (lying in the rest, a move to the floor): allowed
    mixed = masks.copy()
    mixed[4:] = [np.rot90(m) for m in masks[4:]]
    assert sideways_frames(mixed).sum() == 8
    check_upright(mixed, ref)
    lying = transform_reference(ref, 0.0, ref.root[0])          # the reference lying down
    lying.rotations[:, 0] = rot.axis_rotation("X", np.pi / 2) @ lying.rotations[:, 0]
    check_upright(turned, lying)


def test_a_clip_upside_down_is_named_before_any_work():
    ref, masks, cam = sample_clip(slice(200, 248), scale=60.0, size=(130, 130))
    upside_down = masks[:, ::-1, ::-1]
    assert not sideways_frames(upside_down).any()          # not caught as lying
    check_upright(masks, ref)
    with pytest.raises(InputError, match=r"clip\.mp4: the person looks upside down: the "
                                         r"first frames fit the reference's first posture "
                                         r"[\d.]+ times better turned by 180°"):
        check_upright(upside_down, ref, source="clip.mp4")
    with pytest.raises(InputError, match="--rotate 180"):
        fit_camera(ref, upside_down, fps=30.0, config=Config(workers=1))
    with pytest.raises(InputError, match="looks upside down"):
        register(ref, upside_down, camera=cam, fps=30.0, config=Config(workers=1))
    check_upright(upside_down, ref, elevation=80.0)         # seen from above: no test
    # a clip that may start inside the move need not start in the first posture
    # (a kick from mid-move fits the standing start better upside down): no test
    check_upright(upside_down, ref, starts_anywhere=True)
    assert [_starts_anywhere(Config(**kw)) for kw in
            ({}, {"open_begin": True}, {"overhang": 0.2}, {"free_order": True})] == \
        [False, True, True, True]
    # a NaN elevation is named by the camera's checks, not a ValueError from this one
    with pytest.raises(InputError, match="elevation must be finite"):
        fit_camera(ref, masks, fps=30.0, elevation=float("nan"), config=Config(workers=1))
    lying = transform_reference(ref, 0.0, ref.root[0])      # a reference that does not stand
    lying.rotations[:, 0] = rot.axis_rotation("X", np.pi / 2) @ lying.rotations[:, 0]
    check_upright(upside_down, lying)


# ------------------------------------------------------------------ register

@pytest.fixture(scope="module")
def case():
    """A 45-frame slice of the golf swing (120 fps) and its 12 frames at 30 fps as video."""
    return sample_clip(slice(160, 205), scale=70.0, size=(120, 160))


def _run(case, workers=1, rng=0, refine=None):
    ref, masks, cam = case
    config = Config(preset="fast", bp=SMALL, workers=workers,
                    **({} if refine is None else {"refine": refine}))
    return register(ref, masks, camera=cam, fps=30.0, config=config, rng=rng)


@pytest.fixture(scope="module")
def result(case):
    return _run(case)


def test_register_shapes(case, result):
    ref, masks, _ = case
    r = result
    n = len(masks)
    j, p = ref.skeleton.n_joints, r.body.n_parts
    k = r.cand_valid.shape[1]
    assert 1 <= k <= SMALL.candidates
    assert r.C.shape == (n,) and r.C_stage2.shape == (n,)
    assert r.shift_px.shape == (n, 2) and r.scale.shape == (n,)
    assert r.cand_part_rotations.shape == (n, k, p, 3, 3)
    assert r.cand_positions.shape == (n, k, j, 3)
    assert r.selected.shape == (n,) and np.all(r.cand_valid[np.arange(n), r.selected])
    assert r.part_rotations.shape == (n, p, 3, 3)
    assert r.local_rotations.shape == (n, j, 3, 3) and r.root.shape == (n, 3)
    assert r.positions.shape == (n, j, 3) and r.reference_positions.shape == (n, j, 3)
    assert r.reference_part_rotations.shape == (n, p, 3, 3)
    assert r.error_deg.shape == (n,) and r.part_error_deg.shape == (n, p)
    assert r.occluded.shape == (n, p)
    assert np.all(np.isfinite(r.positions)) and np.all(np.isfinite(r.error_deg))
    assert np.all(r.error_deg >= 0)
    # the posture found is one posture: positions and part rotations its FK,
    # its error its d_B to the reference at C
    g, x = ref.skeleton.forward_kinematics(r.local_rotations, r.root)
    np.testing.assert_allclose(r.positions, x, atol=1e-9)
    np.testing.assert_allclose(r.part_rotations, r.body.part_frames(g, x)[0], atol=1e-9)
    np.testing.assert_allclose(r.part_error_deg, r.body.posture_error(
        r.reference_part_rotations, r.part_rotations), atol=1e-6)
    np.testing.assert_allclose(r.error_deg, r.part_error_deg.mean(-1))
    assert {"stage2", "stage3", "stage4", "total"} <= set(r.seconds)


def test_the_posture_found_is_the_selected_candidate_smoothed_in_its_deviation(case, result):
    """Without the smoothing the posture is the selected candidate itself; with
    it, the same candidates and selection, and a posture that changes by less
    from frame to frame relative to the reference."""
    n = len(case[1])
    raw = _run(case, refine=RefineParams(deviation_smooth=0.0))
    tv = np.arange(n)
    np.testing.assert_array_equal(raw.positions, raw.cand_positions[tv, raw.selected])
    np.testing.assert_array_equal(raw.part_rotations, raw.cand_part_rotations[tv, raw.selected])
    np.testing.assert_array_equal(raw.selected, result.selected)
    np.testing.assert_array_equal(raw.C, result.C)

    def jitter(r):  # mean change of each part's deviation from one frame to the next
        dev = r.part_rotations @ np.swapaxes(r.reference_part_rotations, -1, -2)
        return rot.rotation_angle(dev[1:], dev[:-1]).mean()

    assert jitter(result) < 0.5 * jitter(raw)


def test_register_correspondence(case, result):
    ref, masks, _ = case
    r = result
    for c in (r.C, r.C_stage2):
        assert np.all(np.diff(c) > 0), c
        assert c[0] == 0 and c[-1] == ref.n_frames - 1      # closed ends by default
    # the video is the reference at a quarter of its rate: C(t') is near 4 t'
    truth = 4 * np.arange(len(masks))
    assert np.abs(r.C - truth).max() <= 8 and np.abs(r.C - truth).mean() <= 3, r.C
    assert np.all((0 <= r.boundaries_reference) & (r.boundaries_reference < ref.n_frames))
    assert np.all((0 <= r.boundaries_video) & (r.boundaries_video < len(masks)))
    assert np.all(np.diff(r.boundaries_video) > 0)


@pytest.mark.parametrize("open_end", [False, True])
def test_stage2_expects_the_rate_its_first_pass_found_once_an_end_is_open(
        case, monkeypatch, open_end):
    # the clip is the first 8 of the 12 frames: an open end must be found, and
    # until it is, the ends alone cannot say the clip's rate; the later passes
    # take it from the pass before. With fixed ends the rate is known: none passed.
    from sportsreg.core import pipeline, temporal
    ref, masks, cam = case
    calls = []
    real = temporal.correspondence

    def spy(*a, **k):
        res = real(*a, **k)
        calls.append((k.get("rate"), res.rate))
        return res

    monkeypatch.setattr(temporal, "correspondence", spy)
    config = Config(preset="fast", bp=SMALL, workers=1, open_end=open_end)
    clip = masks[:8] if open_end else masks
    C, inside, *_ = pipeline._stage2(ref, Body.from_skeleton(ref.skeleton), clip, cam,
                                     config, 0, None)
    assert len(calls) >= 2
    asked = [r for r, _ in calls]
    if open_end:
        assert asked[0] is None
        assert asked[1:] == [found for _, found in calls[:-1]]
        assert abs(C[-1] - 28) <= 3 and np.abs(C - 4 * np.arange(8)).mean() <= 3, C
    else:
        assert asked == [None] * len(calls)


def _same(a, b):
    for f in fields(Registration):
        if f.name in ("seconds", "body", "camera", "reference"):
            continue
        x, y = getattr(a, f.name), getattr(b, f.name)
        np.testing.assert_array_equal(x, y, err_msg=f.name)
    assert a.camera == b.camera
    np.testing.assert_array_equal(a.reference.rotations, b.reference.rotations)


def test_register_repeatable(case, result):
    _same(result, _run(case))


def test_register_workers_do_not_change_the_result(case, result):
    _same(result, _run(case, workers=2))


def test_workers_start_with_one_blas_thread_and_the_environment_is_put_back(monkeypatch):
    # each worker reports its own environment: os.getenv pickles by reference
    monkeypatch.delitem(sys.modules, "bpy", raising=False)  # workers, even after Blender tests
    monkeypatch.delenv("OPENBLAS_NUM_THREADS", raising=False)
    monkeypatch.setenv("MKL_NUM_THREADS", "3")  # the user's own value stands
    jobs = ["OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS"]
    assert _run_stage3(jobs, 2, None, 1, 2, work=os.getenv) == ["1", "3"]
    assert "OPENBLAS_NUM_THREADS" not in os.environ
    assert os.environ["MKL_NUM_THREADS"] == "3"


def test_register_bad_input(case):
    ref, masks, cam = case
    with pytest.raises(InputError, match="fps"):
        register(ref, masks, camera=cam, fps=0.0)
    with pytest.raises(InputError, match="rng"):
        register(ref, masks, camera=cam, fps=30.0, rng=np.random.default_rng(0))
    bad = masks.copy()
    bad[4] = False
    with pytest.raises(InputError, match="^frame 4"):
        register(ref, bad, camera=cam, fps=30.0)
    with pytest.raises(InputError, match="preset"):
        Config(preset="slow")
    with pytest.raises(InputError, match="chunk"):
        Config(chunk=0)
    with pytest.raises(InputError, match="chain_outside"):
        Config(chain_outside="yes")
    with pytest.raises(InputError, match="retrieve_lost"):
        Config(retrieve_lost=1)
    for v in (0.0, 1.5, float("nan")):
        with pytest.raises(InputError, match="open_fraction"):
            Config(open_fraction=v)
    for v in (0, 1.5, True):
        with pytest.raises(InputError, match="parameter max_jump must be a whole number >= 1"):
            Config(max_jump=v)
    for v in (1, 1.5):   # said before any work, not at stage 2
        with pytest.raises(InputError, match="parameter overhang must be below 1"):
            Config(overhang=v)


def test_workers_beyond_the_machine_are_refused(monkeypatch):
    from sportsreg.core import pipeline
    monkeypatch.setattr(pipeline.os, "cpu_count", lambda: 2)
    monkeypatch.delitem(sys.modules, "bpy", raising=False)  # the add-on tests import it
    assert Config(workers=8).workers == 8  # oversubscribing a little is allowed
    with pytest.raises(InputError, match="workers is 9, on a machine with 2 cores"):
        Config(workers=9)
    assert pipeline.max_workers() == 8
    # inside Blender workers counts stage 2's threads, and no process is started
    monkeypatch.setitem(sys.modules, "bpy", object())
    assert Config(workers=16).workers == 16


def test_register_overhang_flags_frames_outside_the_reference(case):
    # the performer holds the first posture 3 frames before the move and the
    # last one 4 frames after it: with overhang those frames stay on the
    # reference's first / last frame and are flagged, the rest is registered
    ref, masks, cam = case
    long = np.concatenate([masks[:1].repeat(3, 0), masks, masks[-1:].repeat(4, 0)])
    config = Config(preset="fast", bp=SMALL, workers=1, overhang=0.3)
    r = register(ref, long, camera=cam, fps=30.0, config=config, rng=0)
    n = len(long)
    before, after = int(np.argmax(r.inside)), int(np.argmax(r.inside[::-1]))
    assert abs(before - 3) <= 1 and abs(after - 4) <= 1, r.inside
    assert r.inside[before:n - after].all()
    assert np.all(r.C[:before] == 0) and np.all(r.C[n - after:] == ref.n_frames - 1)
    inner = r.C[before:n - after]
    assert np.all(np.diff(inner) > 0)
    truth = 4 * np.arange(len(masks))
    assert np.abs(r.C[3:3 + len(masks)] - truth).mean() <= 3, r.C
    # frames outside still get a valid candidate and a finite error
    assert np.all(r.cand_valid[np.arange(n), r.selected]) and np.all(np.isfinite(r.error_deg))
    assert np.all((r.boundaries_video >= before) & (r.boundaries_video < n - after))
    d = report.result_dict(r)
    assert d["video"]["outside_reference_frames"] == [t for t in range(n) if not r.inside[t]]
    assert [f["inside_reference"] for f in d["frames"]] == r.inside.tolist()
    # without overhang the same clip is forced inside: no frame is flagged
    plain = register(ref, long, camera=cam, fps=30.0,
                     config=Config(preset="fast", bp=SMALL, workers=1), rng=0)
    assert plain.inside.all()


def test_register_finds_the_global_turn(case):
    # the performer faces 60° away from the reference and stands elsewhere:
    # with the turn searched over ±180° the pipeline finds it (each pair scored
    # with centroids aligned: a turn about the pipeline's pivot, the
    # reference's root, moves the silhouette away from the performer's)
    from sportsreg.core.pipeline import transform_reference
    ref, _, cam = case
    perf = transform_reference(resample(ref, 30.0), -60.0, ref.root[0] + [0.25, 0.25, 0.0])
    body = Body.from_skeleton(ref.skeleton)
    g, x = perf.forward_kinematics()
    ends, radius = sil.project_capsules(body, g, x, cam)
    masks = sil.render_masks(ends, radius, cam.size)
    config = Config(preset="fast", bp=SMALL, workers=1, yaw_range_deg=180.0)
    r = register(ref, masks, camera=cam, fps=30.0, config=config, rng=0)
    assert abs(r.yaw_deg - (-60.0)) <= 5.0, r.yaw_deg
    truth = 4 * np.arange(len(masks))
    assert np.abs(r.C - truth).mean() <= 3, r.C


def _stage3_setup(frames, turns=(0.0, 25.0, 100.0)):
    """Core renders of golf frames, and their postures with the arms turned by
    `turns` (degrees, one per frame) as the reference."""
    from sportsreg.core import rotations
    from sportsreg.core.bvh import read_bvh
    from sportsreg.core.camera import Camera
    from mocap import SAMPLE
    m = read_bvh(SAMPLE, scale=0.05644)
    body = Body.from_skeleton(m.skeleton)
    cam = Camera(azimuth=0, elevation=0, scale=70.0, size=(120, 160)).looking_at(m.root[0])
    g, x = m.frames(frames).forward_kinematics()
    ends, radius = sil.project_capsules(body, g, x, cam)
    masks = sil.render_masks(ends, radius, cam.size)
    off = m.rotations[frames].copy()
    for k, deg in enumerate(turns):
        for name, sign in (("RightArm", 1.0), ("LeftArm", -1.0)):
            j = m.skeleton.names.index(name)
            off[k, j] = off[k, j] @ rotations.axis_rotation("Y", np.radians(sign * deg))
    postures = [(off[k], m.root[frames[k]]) for k in range(len(frames))]
    return masks, postures, cam, body


def _spy_stage3(monkeypatch):
    """-> list that records (frame, fell back?) for each frame_candidates call."""
    from sportsreg.core import pipeline
    seen = []
    real = pipeline.frame_candidates

    def spy(*args, previous=None, rng=None, **kw):
        seen.append((rng[1], previous is not None))
        return real(*args, previous=previous, rng=rng, **kw)
    monkeypatch.setattr(pipeline, "frame_candidates", spy)
    return seen


def test_stage3_falls_back_on_the_neighbour_only_when_it_fits_better_here(monkeypatch):
    from sportsreg.core import pipeline
    frames = np.array([0, 330, 331])             # address, then far into the swing
    masks, postures, cam, body = _stage3_setup(frames)
    seen = _spy_stage3(monkeypatch)
    pipeline._stage3_chunk((frames, masks, postures, cam, body, BPParams(samples=20, iterations=2),
                            0))
    # frame 330: the address result fits it worse than the off reference does
    # (it fitted its own frame well, which is not the question); frame 331: the
    # result at 330, a frame before, fits better than the far-off reference
    assert seen == [(0, False), (330, False), (331, True)]


def test_stage3_chains_outward_from_the_best_fitting_frame(monkeypatch):
    from sportsreg.core import pipeline
    # the reference fits the middle frame exactly (address) and the others worse:
    # the chain starts there and runs to both ends
    frames = np.array([330, 0, 331])
    masks, postures, cam, body = _stage3_setup(frames, turns=(25.0, 0.0, 100.0))
    seen = _spy_stage3(monkeypatch)
    pipeline._stage3_chunk((frames, masks, postures, cam, body,
                            BPParams(samples=20, iterations=2), 0))
    assert [f for f, _ in seen] == [0, 330, 331]


# `_after_the_move`'s reference: the finish of the bundled golf take
_AFTER_REFERENCE = slice(160, 205)


def _after_the_move(azimuth, elevation, turn=0.0):
    """Core-rendered golf finish whose last 10 of 22 frames come after the
    reference's end, the performer turning `turn` degrees a frame about the
    vertical there -> (stage 3's own results, masks, inside, camera, body,
    params, true part rotations (T', P, 3, 3), n_in)."""
    from sportsreg.core.bvh import read_bvh
    from sportsreg.core.camera import Camera
    from sportsreg.core.candidates import PRESETS
    from sportsreg.core.motion import Motion
    from sportsreg.core.pipeline import stage3
    from mocap import SAMPLE
    take = read_bvh(SAMPLE, scale=0.05644)
    video = resample(take.frames(slice(160, 245)), 30.0)     # 22 frames, the last 10 after
    ref = take.frames(_AFTER_REFERENCE)                     # the reference's end
    n, n_in = video.n_frames, 12
    rotations = video.rotations.copy()
    for t in range(n_in, n):
        rotations[t, 0] = rot.axis_rotation("Z", np.radians(turn * (t - n_in + 1))) @ rotations[t, 0]
    video = Motion(video.skeleton, rotations, video.root, video.fps, video.source)
    body = Body.from_skeleton(take.skeleton)
    cam = Camera(azimuth=azimuth, elevation=elevation, scale=70.0,
                 size=(120, 160)).looking_at(ref.root[0])
    g, x = video.forward_kinematics()
    masks = sil.render_masks(*sil.project_capsules(body, g, x, cam), cam.size)
    last = ref.n_frames - 1
    starts = [(ref.rotations[min(4 * t, last)], ref.root[min(4 * t, last)]) for t in range(n)]
    params = PRESETS["fast"]
    own = stage3(masks, starts, cam, body, params, seed=0, workers=1)
    return (own, masks, np.arange(n) < n_in, cam, body, params,
            body.part_frames(g, x)[0], n_in)


def _chained_error(body, res, true_rot, frames):
    """Mean part error in degrees of the results' first candidates against (T', P, 3, 3)."""
    return np.mean([body.posture_error(res[t][0].part_rotations[0], true_rot[t]).mean()
                    for t in frames])


def _last_reference_parts(body):
    """(P, 3, 3) part rotations of `_after_the_move`'s reference at its last frame."""
    from sportsreg.core.bvh import read_bvh
    from mocap import SAMPLE
    last = _AFTER_REFERENCE.stop - 1
    ref = read_bvh(SAMPLE, scale=0.05644).frames(slice(last, last + 1))
    return body.part_frames(*ref.forward_kinematics())[0][0]


def test_frames_after_the_move_are_chained_outward_from_it():
    """A performer who goes on moving after the reference ends: the frames flagged
    outside start from the reference's last posture, and chained outward from
    the move they follow the motion instead (core-rendered, the truth known)."""
    from sportsreg.core.pipeline import chain_outside
    # face-on, where the arms' swing after the reference's end crosses the image
    own, masks, inside, cam, body, params, true_rot, n_in = _after_the_move(-90, 0)
    n = len(own)
    out = chain_outside(own, masks, inside, cam, body, params, seed=0, workers=1)
    assert all(out[t] is own[t] for t in range(n_in))           # inside: untouched
    late = range(n_in + 6, n)  # by then the performer is far from the last posture
    assert all(out[t] is not own[t] for t in late)
    # the reference's last posture, which the frames outside started from
    last = np.repeat(_last_reference_parts(body)[None], n, axis=0)
    # started there, stage 3 stays nearer it than the performer; chained, nearer the performer
    assert _chained_error(body, own, last, late) < _chained_error(body, own, true_rot, late)
    assert _chained_error(body, out, true_rot, late) < 0.85 * _chained_error(body, out, last, late)
    assert _chained_error(body, out, true_rot, late) < _chained_error(body, own, true_rot, late)
    # nothing outside: nothing to chain
    assert chain_outside(own, masks, np.ones(n, bool), cam, body, params, seed=0) is own


def test_a_performer_turning_away_after_the_move_is_followed_by_turned_starts():
    """After the reference's end the performer turns about the vertical, 4 degrees
    a frame (a golfer walking off): chained starts turned by the defaults' turns
    follow the turn better than the neighbour's posture alone does."""
    from sportsreg.core.pipeline import chain_outside
    own, masks, inside, cam, body, params, true_rot, n_in = _after_the_move(-60, 5, turn=4.0)
    turned = chain_outside(own, masks, inside, cam, body, params, seed=0, workers=1)
    plain = chain_outside(own, masks, inside, cam, body, params, seed=0, workers=1, turns=())
    late = range(n_in + 5, len(own))  # 24-40 degrees turned
    assert all(turned[t] is own[t] for t in range(n_in))
    assert (_chained_error(body, turned, true_rot, late)
            < 0.9 * _chained_error(body, plain, true_rot, late))


def _golf_scene():
    """The bundled golf take face-on, core-rendered -> (take, body, camera)."""
    from sportsreg.core.bvh import read_bvh
    from sportsreg.core.camera import Camera
    from mocap import SAMPLE
    take = read_bvh(SAMPLE, scale=0.05644)
    body = Body.from_skeleton(take.skeleton)
    cam = Camera(azimuth=-90, elevation=0, scale=70.0,
                 size=(120, 160)).looking_at(take.root[0])
    return take, body, cam


def _posture_error(body, posture, true):
    """Mean part error in degrees between two (local rotations, root) postures."""
    rots = [body.part_frames(*body.skeleton.forward_kinematics(*p))[0] for p in (posture, true)]
    return float(body.posture_error(*rots).mean())


def test_the_reference_posture_that_fits_a_frame_best_is_found_anywhere_in_the_move():
    """A frame showing the downswing, turned 20 degrees and standing 10 cm off,
    with an estimate that still holds the finish: the retrieved start is the
    downswing's posture, turned to the estimate's heading and moved onto the
    silhouette."""
    from sportsreg.core.pipeline import _retrieved_starts
    take, body, cam = _golf_scene()
    truth = take.rotations[300].copy()
    truth[0] = rot.axis_rotation("Z", np.radians(20.0)) @ truth[0]
    root = take.root[300] + cam.rotation[0] * 0.10
    mask = sil.posture_mask(body, truth, root, cam)
    finish = take.rotations[-1].copy()
    finish[0] = rot.axis_rotation("Z", np.radians(20.0)) @ finish[0]
    estimate = (finish, take.root[-1])
    starts = _retrieved_starts(take.rotations, body, cam, estimate, mask, anchor=-1,
                               count=2)
    assert len(starts) == 2
    assert _posture_error(body, estimate, (truth, root)) > 30.0
    assert _posture_error(body, starts[0], (truth, root)) < 3.0
    found = sil.posture_mask(body, *starts[0], cam)
    assert np.count_nonzero(found & mask) / np.count_nonzero(found | mask) > 0.8
    # the second start is another part of the move
    assert _posture_error(body, starts[1], starts[0]) > 3.0
    # an empty frame retrieves nothing
    assert _retrieved_starts(take.rotations, body, cam, estimate, mask & False,
                             anchor=-1) == []


def test_a_performer_going_back_through_the_move_after_its_end_is_found_again():
    """After the reference's end the performer goes back through the move's
    postures, 15 reference frames a video frame (a golfer lowering the club
    through the follow-through): a chain from the finish loses the performer,
    and the frames searched again from the best-fitting reference posture
    follow it."""
    from sportsreg.core.candidates import PRESETS
    from sportsreg.core.pipeline import chain_outside, stage3
    take, body, cam = _golf_scene()
    ref = take.frames(slice(250, 448))                        # downswing to finish
    frames = np.r_[np.linspace(0, ref.n_frames - 1, 8).round().astype(int),
                   ref.n_frames - 1 - 15 * np.arange(1, 9)]   # 8 inside, 8 back
    inside = np.arange(len(frames)) < 8
    g, x = ref.forward_kinematics()
    masks = sil.render_masks(*sil.project_capsules(body, g[frames], x[frames], cam), cam.size)
    last = ref.n_frames - 1
    starts = [(ref.rotations[f if i else last], ref.root[f if i else last])
              for f, i in zip(frames, inside)]
    params = PRESETS["fast"]
    own = stage3(masks, starts, cam, body, params, seed=0, workers=1)
    plain = chain_outside(own, masks, inside, cam, body, params, seed=0, workers=1)
    found = chain_outside(own, masks, inside, cam, body, params, seed=0, workers=1,
                          reference=ref)
    true_rot = body.part_frames(g[frames], x[frames])[0]
    late = range(11, len(frames))                             # 60-120 frames back
    assert all(found[t] is own[t] for t in range(8))
    assert (_chained_error(body, found, true_rot, late)
            < 0.6 * _chained_error(body, plain, true_rot, late))


def test_frames_inside_where_the_performer_has_left_the_expert_are_found_again():
    """Inside the reference, the performer's last frames go back through the move
    while C stays on the finish (a golfer lowering the club while the expert
    holds the finish): those frames fit their silhouettes badly from the
    expert's posture at C, and searched again from the best-fitting reference
    posture they follow the performer; the frames that fit are left alone."""
    from sportsreg.core.candidates import PRESETS
    from sportsreg.core.pipeline import research_lost, stage3
    take, body, cam = _golf_scene()
    ref = take.frames(slice(250, 448))
    last = ref.n_frames - 1
    frames = np.r_[np.linspace(0, last, 8).round().astype(int), last - 15 * np.arange(4, 8)]
    C = np.r_[frames[:8], [last] * 4]                          # C holds the finish
    g, x = ref.forward_kinematics()
    masks = sil.render_masks(*sil.project_capsules(body, g[frames], x[frames], cam), cam.size)
    starts = [(ref.rotations[c], ref.root[c]) for c in C]
    params = PRESETS["fast"]
    own = stage3(masks, starts, cam, body, params, seed=0, workers=1)
    inside = np.ones(len(frames), bool)
    out, lost_fit = research_lost(own, masks, inside, C, cam, body, params, ref, seed=0,
                                  workers=1)
    true_rot = body.part_frames(g[frames], x[frames])[0]
    left = range(8, len(frames))
    assert all(out[t] is own[t] for t in range(8))
    assert all(out[t] is not own[t] for t in left)
    assert np.isfinite(lost_fit) and lost_fit > 0
    assert (_chained_error(body, out, true_rot, left)
            < 0.5 * _chained_error(body, own, true_rot, left))


def test_the_chained_search_is_never_heavier_than_the_fast_preset():
    from sportsreg.core.candidates import PRESETS
    from sportsreg.core.pipeline import _chain_params
    fast, paper = PRESETS["fast"], PRESETS["paper"]
    light = _chain_params(paper)
    assert (light.samples, light.iterations) == (fast.samples, fast.iterations)
    assert light.candidates == paper.candidates
    assert _chain_params(fast) is fast and _chain_params(SMALL) is SMALL


# ------------------------------------------------------------ segment order (§10)

@pytest.fixture(scope="module")
def order_case():
    """The whole golf take (448 frames at 120 fps; boundaries detected at 258, 336, 408)
    as reference, core's silhouettes of it at 15 fps, and the clip with its second
    segment (the downswing, video frames 32-41) played twice -> (reference, masks,
    masks of the clip with the repeat, the repeat's true C, camera)."""
    ref, masks, cam = sample_clip(slice(0, 448), scale=45.0, size=(90, 120))
    masks = masks[::2]                                    # 56 frames at 15 fps
    played = np.r_[0:42, 32:56]
    true_C = np.rint(np.arange(len(masks)) * 447 / (len(masks) - 1)).astype(int)[played]
    return ref, masks, masks[played], true_C, cam


def _register_order(ref, masks, cam, free):
    config = Config(preset="fast", bp=SMALL, workers=1, free_order=free)
    return register(ref, masks, camera=cam, fps=15.0, config=config)


def test_the_second_play_of_a_segment_starts_where_stage_2_says_on_every_seed(order_case):
    # both plays of the downswing start with the same turn of the wrist: the second
    # play's boundary was found at the first play's turn on some seeds (video frame 34,
    # where C goes back at 42), and stage 4's C then stayed in the first play
    ref, _, masks, true_C, cam = order_case
    config = Config(preset="fast", bp=BPParams(samples=60, iterations=6, candidates=8),
                    workers=1, free_order=True)
    for seed in (0, 1, 2):
        reg = register(ref, masks, camera=cam, fps=15.0, config=config, rng=seed)
        assert 41 <= reg.boundaries_video[2] <= 45, (seed, reg.boundaries_video)
        assert reg.C[42:46].min() < reg.C[38:41].min(), (seed, reg.C[36:48])


def test_a_repeated_segment_is_registered_against_the_reference_played_as_performed(
        order_case):
    ref, _, masks, true_C, cam = order_case
    reg = _register_order(ref, masks, cam, free=True)
    assert reg.order.segments == (0, 1, 1, 2, 3) and reg.order.repeated == (1,)
    # the search has its own time, counted in the total
    assert 0 < reg.seconds["order"] < reg.seconds["total"]
    assert reg.seconds["total"] >= reg.seconds["order"] + reg.seconds["stage2"]
    assert abs(reg.order.starts[2] - 42) <= 2
    assert reg.segment_boundaries.tolist() == [0, 258, 336, 408, 447]
    # C is in the reference's own frames and goes back where the segment starts again
    assert reg.reference.n_frames == ref.n_frames
    assert reg.C.min() >= 0 and reg.C.max() <= ref.n_frames - 1
    assert reg.C[44:47].max() < reg.C[38:41].min()
    assert reg.boundaries_reference.tolist() == [0, 258, 258, 336, 408, 447]
    # the expert at C is the reference's own frame C
    own, _ = reg.body.part_frames(*reg.reference.frames(reg.C).forward_kinematics())
    assert np.allclose(own, reg.reference_part_rotations, atol=1e-9)
    # in order, the clip is matched to the reference once through: further off
    plain = _register_order(ref, masks, cam, free=False)
    assert plain.order is None and np.all(np.diff(plain.C) >= 0)
    again = slice(43, 50)                     # the repeat, after its first frame
    assert np.abs(plain.C - true_C)[again].mean() > 3 * np.abs(reg.C - true_C)[again].mean()
    assert plain.error_deg[again].mean() > 2 * reg.error_deg[again].mean()
    out = report.result_dict(reg, reference_source="ref.bvh", video_source="masks")
    assert out["segments"]["order"] == [0, 1, 1, 2, 3] and out["segments"]["repeated"] == [1]
    assert out["segments"]["reference"] == [0, 258, 336, 408, 447]
    assert [f["reference_frame"] for f in out["frames"]] == reg.C.tolist()
    report.check_result(out)
    assert report.describe_order(reg.order) == "segments performed: 1 2 2 3 4 (repeated 2)"


def test_a_clip_in_order_is_registered_as_without_free_order(order_case):
    ref, masks, _, _, cam = order_case
    reg = _register_order(ref, masks, cam, free=True)
    assert reg.order.in_order and reg.order.segments == (0, 1, 2, 3)
    plain = _register_order(ref, masks, cam, free=False)
    assert np.array_equal(reg.C, plain.C) and np.allclose(reg.error_deg, plain.error_deg)
    out = report.result_dict(reg, reference_source="ref.bvh", video_source="masks")
    assert out["segments"]["in_order"] and out["segments"]["skipped"] == []
    bad = dict(out, segments=dict(out["segments"], order=[0, 5]))
    with pytest.raises(InputError, match=r"segments.order must be a list of segments \(0 .. 3\)"):
        report.check_result(bad)
    bad = dict(out, segments=dict(out["segments"], in_order="yes"))
    with pytest.raises(InputError, match="segments.in_order must be true or false"):
        report.check_result(bad)
    for key, value, message in (
            ("starts", [0, -3, 4, 9], "segments.starts must be a list of video frames, one"),
            ("starts", [0, 3], "segments.starts must be a list of video frames, one"),
            ("order", [], "segments.order must name the segments performed"),
            ("reference", [0, 258, 200, 447], r"segments.reference must be .* increasing")):
        with pytest.raises(InputError, match=message):
            report.check_result(dict(out, segments=dict(out["segments"], **{key: value})))


def test_the_search_reaches_as_many_segments_back_as_max_jump(order_case):
    ref, masks, _, _, cam = order_case
    # the downswing and the follow-through (video frames 32-50) done twice: the jump
    # from the follow-through's end to the downswing's start goes two segments back
    played = np.r_[0:51, 32:56]
    body, b = Body.from_skeleton(ref.skeleton), np.array([0, 258, 336, 408, 447])

    def found(max_jump):
        config = Config(preset="fast", workers=1, free_order=True, max_jump=max_jump)
        return find_order(ref, body, masks[played], cam, config, b)

    two = found(2)
    assert two.segments == (0, 1, 2, 1, 2, 3) and abs(two.starts[3] - 51) <= 2
    assert found(Config.max_jump).segments != two.segments


def test_a_skip_that_leaves_the_reference_shorter_than_the_clip_is_named(order_case):
    ref, masks, _, _, cam = order_case
    # the reference at the clip's 15 fps (56 frames), and a clip that does its first
    # segment at half speed (each frame twice) and then leaves the second out
    slow = resample(ref, 15.0)
    b = (0, 20, 40, 55)
    played = np.r_[np.repeat(np.arange(0, 20), 2), 40:56]
    assert len(played) == slow.n_frames
    config = Config(preset="fast", bp=SMALL, workers=1, free_order=True, boundaries=b)
    with pytest.raises(InputError, match=r"segments performed: 1 3 \(skipped 2\): as performed "
                                         r"the clip has 56 frames .* a reference of 36 frames"):
        register(slow, masks[played], camera=cam, fps=15.0, config=config)


def test_a_clip_longer_than_its_reference_is_named_with_what_to_do():
    from mocap import SAMPLE
    from sportsreg.core import pipeline
    from sportsreg.core.bvh import read_bvh
    ref = read_bvh(SAMPLE, scale=0.05644)              # 448 frames at 120 fps, 3.7 s
    pipeline.check_clip_length(124, ref, 30.0)         # its own rate: frames to spare
    slow = resample(ref, 30.0)                         # as Blender's Scale FPS imports it
    with pytest.raises(InputError, match=r"124 frames \(4\.1 s at 30 fps\) to match to a "
                                         r"reference of 112 frames .*--overhang, the "
                                         r"add-on's Overhang.* imported without Scale FPS"):
        pipeline.check_clip_length(124, slow, 30.0)
    with pytest.raises(InputError) as err:   # at its own 120 fps the rate is no hint
        pipeline.check_clip_length(500, ref, 30.0)
    assert "Scale FPS" not in str(err.value)
    pipeline.check_clip_length(124, slow, 30.0, overhang=0.1)   # 12 frames a side outside


def test_a_given_body_is_the_one_registered_and_another_skeletons_is_refused():
    import dataclasses
    ref, masks, cam = sample_clip(slice(200, 233), scale=60.0, size=(100, 130))
    standard = Body.from_skeleton(ref.skeleton)
    thick = dataclasses.replace(standard, cap_radius=standard.cap_radius * 1.15,
                                shape="mesh Body")
    config = Config(preset="fast", bp=BPParams(samples=20, iterations=3, candidates=6),
                    workers=1)
    reg = register(ref, masks, camera=cam, fps=30.0, config=config, rng=0, body=thick)
    assert reg.body is thick
    assert report.result_dict(reg, reference_source="r.bvh", video_source="v")["body"][
        "shape"] == "mesh Body"
    # a body over a skeleton of other proportions (another armature's) is not scored
    other = dataclasses.replace(ref.skeleton, offsets=ref.skeleton.offsets * 1.1)
    alien = Body.from_skeleton(other)
    with pytest.raises(InputError, match="another skeleton than the reference's"):
        register(ref, masks, camera=cam, fps=30.0, config=config, rng=0, body=alien)
    with pytest.raises(InputError, match="another skeleton than the reference's"):
        fit_camera(ref, masks, fps=30.0, config=config, rng=0, body=alien)
    with pytest.raises(InputError, match="body must be a Body"):
        register(ref, masks, camera=cam, fps=30.0, config=config, rng=0, body="thick")
