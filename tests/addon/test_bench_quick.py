"""``sportsreg bench --quick`` end to end, and the bench's truth and measuring chain.

The quick bench renders its case with Blender (``sportsreg synth``), so these
tests live with the add-on tests. They check that the figures exist and are
finite and that the truth files agree with each other, not that the stages
are accurate; one test feeds the measures the truth itself and expects zeros.
"""

import json
import math
import time
from types import SimpleNamespace

import numpy as np
import pytest

from sportsreg.cli import main
from sportsreg.commands import bench
from sportsreg.core.body import Body
from sportsreg.core.camera import Camera
from sportsreg.core.synth import read_truth
from sportsreg.core.video import read_masks


@pytest.fixture(scope="module")
def quick(tmp_path_factory, mocap_dir):
    cache = tmp_path_factory.mktemp("bench_cache")
    out = cache / "figures.json"
    t = time.perf_counter()
    rc = main(["bench", "--quick", "--cache", str(cache), "--json", str(out)])
    seconds = time.perf_counter() - t
    assert rc == 0
    return SimpleNamespace(cache=cache, json=out, seconds=seconds,
                           figures=json.loads(out.read_text()))


def _numbers(x, path=""):
    if isinstance(x, dict):
        for k, v in x.items():
            yield from _numbers(v, f"{path}.{k}")
    elif isinstance(x, list):
        for k, v in enumerate(x):
            yield from _numbers(v, f"{path}[{k}]")
    elif isinstance(x, (int, float)) and not isinstance(x, bool):
        yield path, x


def test_quick_bench_figures_are_finite(quick):
    fig = quick.figures
    assert fig["schema"] == "sportsreg.bench/1"
    assert list(fig["cases"]) == list(bench.QUICK)
    case = fig["cases"][bench.QUICK[0]]
    for key in ("best_candidate", "selected", "selected_candidate", "no_articulation_true_C",
                "no_articulation_dtw_C"):
        s = case["posture_deg"][key]
        assert all(math.isfinite(s[k]) for k in ("mean", "min", "max", "sd")), key
        assert 0 <= s["min"] <= s["mean"] <= s["max"] <= 180
    # the best candidate can never be worse than the selected one (the posture
    # found, its deviation smoothed, is not a candidate and may be better)
    assert case["posture_deg"]["best_candidate"]["mean"] <= \
        case["posture_deg"]["selected_candidate"]["mean"] + 1e-9
    a = case["computed_vs_true_error"]
    assert math.isfinite(a["mad"]) and a["mad"] >= 0
    assert a["pearson"] is None or -1 <= a["pearson"] <= 1
    groups = case["joint_px"]["groups"]
    assert set(groups) == set(bench.GROUPS) | {"all"}
    assert all(math.isfinite(g["mean"]) and g["mean"] >= 0 for g in groups.values())
    # the split of the 2-D error: each part at most the whole plus the other part
    place, pose = case["joint_px"]["placement"], case["joint_px"]["posture"]
    assert 0 <= place and 0 <= pose
    assert groups["all"]["mean"] <= place + pose + 1e-9
    assert pose <= groups["all"]["mean"] + place + 1e-9
    for key in ("stage2", "stage4", "stage4_true_postures", "silhouette_dtw"):
        c = case["C_error_frames"][key]
        assert 0 <= c["mean"] <= c["max"] <= case["reference_frames"]
    rate = case["frames_per_second"]
    assert set(rate) >= {"stage2", "stage3", "stage4", "total"}
    assert all(math.isfinite(v) and v > 0 for v in rate.values())
    assert rate["total"] <= min(rate["stage2"], rate["stage3"], rate["stage4"])
    # only the Pearson r may be missing (a constant series); every other number is finite
    bad = [p for p, v in _numbers(case) if not math.isfinite(v)]
    assert bad == []
    assert quick.seconds < 180, f"--quick took {quick.seconds:.0f} s"


def test_quick_bench_truth_files_are_consistent(quick):
    case = bench.CASES[bench.QUICK[0]]
    folders = [p for p in quick.cache.iterdir() if p.is_dir() and p.name.startswith(case.name)]
    assert len(folders) == 1 and folders[0].name == f"{case.name}-{case.key()}"
    folder = folders[0]
    meta = json.loads((folder / "case.json").read_text())
    truth, pos, warp = read_truth(folder / "truth.json")
    perf = bench._performer(folder)
    masks = read_masks(folder / "masks")
    n = case.frames
    assert meta["schema"] == bench.CASE_SCHEMA
    assert len(meta["C_true"]) == truth["video"]["frames"] == perf.n_frames == len(masks) == n
    assert meta["video"]["size"] == truth["video"]["size"] == list(case.size)
    assert masks.shape[1:] == (case.size[1], case.size[0])
    # the true C is monotone, starts at 0 and stays in the reference
    C = np.array(meta["C_true"])
    assert C[0] == 0 and np.all(np.diff(C) > 0) and C[-1] <= meta["reference"]["frames"] - 1
    # boundaries: increasing, in range, first and last frame included
    b = meta["boundaries_true"]["video"]
    assert b[0] == 0 and b[-1] == n - 1 and np.all(np.diff(b) > 0)
    # the BVH the bench reads is the posture Blender rendered (truth.json)
    np.testing.assert_allclose(perf.positions(), pos, atol=1e-4)
    # and its projection lies on the masks
    cam = Camera.from_dict(truth["camera"])
    uv = np.round(cam.project(pos)).astype(int)
    assert masks[np.arange(n)[:, None], uv[..., 1], uv[..., 0]].mean() > 0.9
    # the synthetic performer is the reference warped by C_true, deviated by at most
    # 20° on each drive joint of a body part below the root, and nowhere else
    from sportsreg.core.motion import sample_at
    data = bench.load_case(case, folder)
    ref = data["reference"]
    body = Body.from_skeleton(ref.skeleton)
    e = body.posture_error(bench.reference_part_rotations(ref, body, C, 0.0),
                           bench.true_part_rotations(perf, body))
    depth = np.zeros(body.n_parts, int)       # deviated drive joints from the root part down
    for p in range(1, body.n_parts):
        depth[p] = depth[body.parent[p]] + 1
    assert 1.0 < e.mean()
    assert np.all(e <= 20.0 * depth + 1e-3)
    assert e[:, 0].max() < 1e-3                # the root part is the rigid transform's
    warped = sample_at(ref, C)
    other = np.setdiff1d(np.arange(ref.skeleton.n_joints), body.joint)
    np.testing.assert_allclose(perf.rotations[:, other], warped.rotations[:, other], atol=1e-4)
    moved = np.abs(perf.rotations[:, body.joint[1:]] - warped.rotations[:, body.joint[1:]])
    assert moved.max() > 0.05


def test_cache_is_reused_and_keyed_by_parameters(quick, capsys):
    case = bench.CASES[bench.QUICK[0]]
    folder = bench.prepare_case(case, quick.cache, log=print)
    assert "rendering" not in capsys.readouterr().out
    assert folder.name.endswith(case.key())
    other = bench.Case(**{**case.__dict__, "seed": case.seed + 1})
    assert other.key() != case.key()
    assert bench.Case(**{**case.__dict__, "note": "another text"}).key() == case.key()


def _oracle(quick, outside=0):
    """The quick case and a stand-in registration that returns the truth, but for
    the reference's posture on its last `outside` frames, flagged outside it."""
    case = bench.CASES[bench.QUICK[0]]
    folder = bench.prepare_case(case, quick.cache)
    data = bench._cut(bench.load_case(case, folder), None)
    perf = data["performer"]

    def oracle(reference, masks, *, camera, fps, config, progress, rng):
        body = Body.from_skeleton(reference.skeleton)
        true_rot = bench.true_part_rotations(perf, body)
        ref_rot = bench.reference_part_rotations(reference, body, data["C_true"], 0.0)
        C = np.round(data["C_true"]).astype(int)
        n = len(masks)
        inside = np.arange(n) < n - outside
        sel_rot = np.where(inside[:, None, None, None], true_rot, ref_rot)
        return SimpleNamespace(
            body=body, camera=camera, C=C, C_stage2=C, inside=inside, yaw_deg=0.0,
            cand_part_rotations=np.stack([ref_rot, true_rot], 1),
            cand_valid=np.ones((n, 2), bool), selected=inside.astype(int), part_rotations=sel_rot,
            positions=perf.positions(), error_deg=body.posture_error(ref_rot, true_rot).mean(-1),
            boundaries_video=np.array([0, n - 1]), boundaries_reference=np.array([0, C[-1]]),
            seconds={"stage2": 1.0, "stage3": 2.0, "stage4": 1.0, "total": 4.0})
    return case, data, oracle


def test_measures_read_zero_on_the_truth(quick):
    """A stand-in registration that returns the truth scores (near) zero everywhere
    but the no-articulation baselines, which measure the deviations put in."""
    case, data, oracle = _oracle(quick)
    ref = data["reference"]
    fig = bench.evaluate(case, data, preset="fast", register=oracle)
    assert "selected_inside" not in fig["posture_deg"]
    assert fig["posture_deg"]["best_candidate"]["max"] < 1e-3
    assert fig["posture_deg"]["selected"]["max"] < 1e-3
    assert fig["posture_deg"]["selected_candidate"]["max"] < 1e-3
    assert fig["joint_px"]["groups"]["all"]["mean"] < 1e-6
    assert fig["joint_px"]["placement"] < 1e-6 and fig["joint_px"]["posture"] < 1e-6
    assert fig["C_error_frames"]["stage4"]["max"] <= 0.5
    assert fig["computed_vs_true_error"]["mad"] < 1e-6
    assert fig["computed_vs_true_error"]["pearson"] == pytest.approx(1.0)
    # the reference at the true C differs from the performer by the deviations only
    assert 3.0 < fig["posture_deg"]["no_articulation_true_C"]["mean"] < 20.0
    # and so do the parts' tilts from the up
    tilt = fig["tilt_error_deg"]
    assert max(tilt["selected"]) < 1e-3 and np.mean(tilt["no_articulation_true_C"]) > 1.0
    text = bench.format_case(fig)
    assert "part tilt from the up" in text and "thigh" in text and "upper_arm" in text
    assert fig["frames_per_second"]["total"] == pytest.approx(len(data["masks"]) / 4.0)
    assert fig["reference_frames"] == ref.n_frames == int(np.ceil(data["C_true"][-1])) + 1


def test_true_posture_C_is_the_true_C_for_a_performer_who_is_the_expert(quick):
    # stage 4 given the true postures: with no deviations the expert is nearest
    # at the true moment, so the C it finds is the true one (within a frame),
    # here for a performer turned 30° about the vertical, as stage 4 is told
    from sportsreg.core.motion import sample_at
    from sportsreg.core.pipeline import Config, transform_reference
    case = bench.CASES[bench.QUICK[0]]
    data = bench._cut(bench.load_case(case, bench.prepare_case(case, quick.cache)), None)
    ref, C_true = data["reference"], data["C_true"]
    expert = transform_reference(sample_at(ref, C_true), 30.0, ref.root[0])
    n = len(C_true)
    C2 = np.round(C_true).astype(int)
    C2[1:-1] += 3                                  # stage 2 late, its ends pinned (eq. 6)
    reg = SimpleNamespace(body=Body.from_skeleton(ref.skeleton), inside=np.ones(n, bool),
                          C_stage2=C2)
    config = Config(preset="fast")
    C = bench.true_posture_C(ref, reg, expert, 30.0, data["fps"], config)
    assert C.shape == (n,) and np.abs(C - C_true).max() <= 1.0
    # told the wrong turn, the truth is no longer the expert at its moment
    wrong = bench.true_posture_C(ref, reg, expert, 0.0, data["fps"], config)
    assert np.abs(wrong - C_true).max() > 1.0
    # frames flagged outside the reference keep stage 2's C (and the last one
    # inside is pinned where stage 2 put it, as the pipeline pins its ends)
    reg.inside = np.arange(n) < n - 3
    C = bench.true_posture_C(ref, reg, expert, 30.0, data["fps"], config)
    assert np.array_equal(C[-4:], C2[-4:]) and np.abs(C - C_true)[:-4].max() <= 1.0
    # a performer on another skeleton has no such figure
    other = SimpleNamespace(skeleton=SimpleNamespace(names=("a", "b")), n_frames=n)
    assert bench.true_posture_C(ref, reg, other, 0.0, data["fps"], config) is None


def test_selected_error_is_split_where_frames_are_flagged_outside(quick):
    # the stand-in keeps the expert's posture on the 6 frames it flags outside
    # the reference: the split puts all of the error there
    case, data, oracle = _oracle(quick, outside=6)
    fig = bench.evaluate(case, data, preset="fast", register=oracle)
    p = fig["posture_deg"]
    n = len(data["masks"])
    assert (p["selected_inside"]["n"], p["selected_outside"]["n"]) == (n - 6, 6)
    assert p["selected_inside"]["max"] < 1e-3 and p["selected_outside"]["mean"] > 3.0
    assert p["selected"]["mean"] == pytest.approx(6 * p["selected_outside"]["mean"] / n)
    text = bench.format_case(fig)
    assert f"frames flagged inside ({n - 6})" in text and "flagged outside (6)" in text
    # the baseline and eps's agreement are given over the frames inside too, where the
    # truth's C is not pinned to the reference's end
    assert p["no_articulation_true_C_inside"]["n"] == n - 6
    inside = fig["computed_vs_true_error_inside"]
    assert inside["true_mean"] == pytest.approx(p["no_articulation_true_C_inside"]["mean"])
    assert inside["computed_mean"] != fig["computed_vs_true_error"]["computed_mean"]
    assert "  frames flagged inside: mean" in text
    assert text.count(f"frames flagged inside ({n - 6})") == 2


def test_boundaries_left_unpaired_are_said(quick):
    # the mean pairs min(found, true) boundaries: those left over are named, not hidden
    case, data, oracle = _oracle(quick)
    fig = bench.evaluate(case, data, preset="fast", register=oracle)
    assert "unpaired" not in bench.format_case(fig)
    assert "*" not in bench.format_summary({"a": fig, "b": fig})
    fig["boundaries"] = dict(fig["boundaries"], estimated=7, true=4)
    assert "7 found, 4 true: 3 found left unpaired, not in the mean" in bench.format_case(fig)
    summary = bench.format_summary({"a": fig})
    assert summary.splitlines()[2].endswith("*") and "differ in number" in summary


def test_registration_on_core_silhouettes_registers_the_truth_drawn_by_core(quick, tmp_path):
    case, data, oracle = _oracle(quick)
    seen = []

    def register(reference, masks, **kw):
        seen.append((np.array(masks), kw["camera"]))
        return oracle(reference, masks, **kw)

    out = bench.run_suite([case.name], cache=quick.cache, json_path=tmp_path / "b.json",
                          source="core", register=register, log=lambda *a: None)
    (masks, camera), = seen
    np.testing.assert_array_equal(masks, bench.core_silhouettes(data))
    assert not np.array_equal(masks, data["masks"]) and camera == data["camera"]
    assert out["cases"][case.name]["source"] == "core"


def test_face_and_side_views_from_the_shoulder_line(mocap_dir):
    golf = bench._read("golf_cmu64_01.bvh", bench.CMU_SCALE)
    # the CMU golfer faces +X: the face-on camera looks along -X (azimuth -90),
    # the side camera 90° on
    face = bench.view_azimuth(golf, "face")
    side = bench.view_azimuth(golf, "side")
    assert abs(face + 90) < 10
    assert abs((side - face) % 360 - 90) < 1e-9
    assert bench.view_azimuth(golf, 33.0) == 33.0


def test_cross_skeleton_truth_by_part_name(mocap_dir):
    """The 59-joint retarget of 64_01, turned into 64_01's parts, is close to 64_01."""
    from sportsreg.core.motion import resample
    ref = bench._read("golf_cmu64_01.bvh", bench.CMU_SCALE)
    p59 = resample(bench._read("golf_cmu64_01_retarget58.bvh", 0.01), 30)
    body = Body.from_skeleton(ref.skeleton)
    C = bench.true_correspondence(p59, ref, open_begin=True)
    assert np.all(np.diff(C) > 0) and C[-1] > 400
    # the file is 64_01 from about frame 48 on, at the same rate: 4 frames per video frame
    assert np.median(np.diff(C)) == 4
    yaw = bench.true_yaw(p59, ref, C)
    assert 60 < abs(yaw) < 150                     # it faces another way
    e = body.posture_error(bench.reference_part_rotations(ref, body, C, yaw),
                           bench.true_part_rotations(p59, body)).mean(0)
    legs = [body.names.index(n) for n in ("left_thigh", "right_thigh", "left_shank",
                                          "right_shank", "pelvis")]
    assert e[legs].max() < 8.0, dict(zip(body.names, e.round(1)))
    assert e.mean() < 12.0
    # without the turn the same comparison is far off
    e0 = body.posture_error(bench.reference_part_rotations(ref, body, C, 0.0),
                            bench.true_part_rotations(p59, body)).mean()
    assert e0 > 2 * e.mean()


def test_part_conversion_is_identity_on_one_skeleton(mocap_dir):
    golf = bench._read("golf_cmu64_01.bvh", bench.CMU_SCALE)
    body = Body.from_skeleton(golf.skeleton)
    np.testing.assert_allclose(bench.part_conversion(body, body),
                               np.tile(np.eye(3), (body.n_parts, 1, 1)), atol=1e-9)


def test_protocol_starts_at_the_true_moment_and_reads_zero_on_the_truth(quick, monkeypatch):
    # §8.2 protocol: stage 3 is handed the reference at the true moment; a stand-in
    # that returns the truth as the only candidate scores zero, the start scores
    # the deviations put in
    case = bench.CASES[bench.QUICK[0]]
    data = bench._cut(bench.load_case(case, bench.prepare_case(case, quick.cache)), None)
    perf = data["performer"]
    body = Body.from_skeleton(data["reference"].skeleton)
    true_rot = bench.true_part_rotations(perf, body)
    want = bench.reference_part_rotations(data["reference"], body, data["C_true"], 0.0)
    seen = []

    def stand_in(jobs, workers, progress, chunk, n_video, work=None, pool=None):
        out = []
        for frames, _, postures, *_ in jobs:
            for t, (local, root) in zip(frames, postures):
                g, x = body.skeleton.forward_kinematics(local, root)
                seen.append(np.abs(body.part_frames(g, x)[0] - want[t]).max())
                out.append((SimpleNamespace(part_rotations=true_rot[t][None],
                                            local_rotations=perf.rotations[t][None],
                                            root=perf.root[t][None]), None))
        return out
    monkeypatch.setattr("sportsreg.core.pipeline._run_stage3", stand_in)
    err = bench.protocol_candidates(case, data, preset="fast")
    assert len(seen) == len(data["masks"]) and max(seen) < 1e-6
    assert err["best"].max() < 1e-3 and err["estimate"].max() < 1e-3
    assert 3.0 < err["start"].mean() < 20.0
    # per part and in the image, the same: zero for the truth, the deviations at the start
    assert err["parts_best"].shape == err["parts_start"].shape == (len(seen), body.n_parts)
    assert err["parts_best"].max() < 1e-3 and err["image_first"].max() < 1e-3
    np.testing.assert_allclose(err["parts_start"].mean(-1), err["start"])
    assert err["image_start"].mean() > 1.0
    # the truth as the first candidate fits as the truth does, and better than the start
    np.testing.assert_allclose(err["fit_first"], err["fit_truth"])
    assert np.mean(err["fit_truth"]) < np.mean(err["fit_start"]) - 0.05
    assert "descent" not in err


def test_protocol_stage3_corrects_part_of_the_deviations(quick):
    case = bench.CASES[bench.QUICK[0]]
    data = bench._cut(bench.load_case(case, bench.prepare_case(case, quick.cache)), None)
    err = bench.protocol_candidates(case, data, preset="fast", workers=1)
    assert np.all(err["best"] <= err["estimate"] + 1e-9)
    # started at the true moment, the best candidate is nearer the truth than the start
    assert err["best"].mean() < err["start"].mean() - 0.5, (err["best"].mean(),
                                                             err["start"].mean())


def test_protocol_descent_only_ever_lowers_the_silhouette_distance(quick):
    case = bench.CASES[bench.QUICK[0]]
    data = bench._cut(bench.load_case(case, bench.prepare_case(case, quick.cache)), 6)
    err = bench.protocol_candidates(case, data, preset="fast", workers=1, descent=40)
    assert err["descent"].shape == err["fit_descent"].shape == (6,)
    assert err["image_descent"].shape == err["image_first"].shape
    assert np.all(err["fit_descent"] <= err["fit_first"] + 1e-12)
    assert err["fit_descent"].mean() < err["fit_first"].mean()


def test_protocol_refuses_a_real_take():
    from sportsreg.core.errors import InputError
    with pytest.raises(InputError, match="golf_take_02 is a real take"):
        bench.protocol_candidates(bench.CASES["golf_take_02"], None, preset="fast")


def test_core_silhouettes_make_the_truth_fit_exactly(quick, tmp_path, capsys):
    case = bench.CASES[bench.QUICK[0]]
    data = bench._cut(bench.load_case(case, bench.prepare_case(case, quick.cache)), 3)
    core = bench.core_silhouettes(data)
    assert core.shape == data["masks"].shape
    # the same person, drawn by another body
    iou = (core & data["masks"]).sum((1, 2)) / (core | data["masks"]).sum((1, 2))
    assert np.all((0.6 < iou) & (iou < 0.97)), iou
    out = tmp_path / "candidates.json"
    rc = main(["bench", "candidates", "--case", bench.QUICK[0], "--frames", "3",
               "--source", "core", "--cache", str(quick.cache), "--json", str(out)])
    assert rc == 0
    fig = json.loads(out.read_text())["cases"][bench.QUICK[0]]
    assert fig["silhouettes"] == "core" and fig["best"]["n"] == 3
    assert fig["fit_truth"]["max"] < 1e-9 < fig["fit_start"]["min"]
    assert "core's silhouettes" in capsys.readouterr().out
    # the protocol has no video path: it says so rather than run on the masks
    assert main(["bench", "candidates", "--case", bench.QUICK[0], "--source", "video",
                 "--cache", str(quick.cache)]) == 1
    assert "--source must be masks or core for bench candidates" in capsys.readouterr().err


@pytest.mark.parametrize("suite", [[], ["reverse"], ["candidates"], ["segmentation"],
                                   ["camera"]])
def test_unknown_case_is_named(tmp_path, capsys, suite):
    rc = main(["bench", *suite, "--case", "no_such_case", "--cache", str(tmp_path)])
    assert rc == 1
    assert "no bench case no_such_case" in capsys.readouterr().err
    assert not any(tmp_path.iterdir())  # nothing rendered


def test_camera_error_wraps_the_azimuth_and_is_relative_in_scale():
    true = Camera(azimuth=358.0, elevation=5.0, scale=100.0, size=(320, 240))
    est = Camera(azimuth=3.0, elevation=-2.5, scale=97.0, size=(320, 240))
    err = bench.camera_error(est, true)
    assert err["azimuth_error_deg"] == pytest.approx(5.0)
    assert err["elevation_error_deg"] == pytest.approx(-7.5)
    assert err["scale_error_pct"] == pytest.approx(-3.0)
    assert bench.camera_error(true, est)["azimuth_error_deg"] == pytest.approx(-5.0)


def test_camera_suite_measures_stage1_against_the_rendered_camera(quick, tmp_path, capsys):
    out = tmp_path / "camera.json"
    rc = main(["bench", "camera", "--case", bench.QUICK[0], "--cache", str(quick.cache),
               "--json", str(out)])
    assert rc == 0
    fig = json.loads(out.read_text())["cases"][bench.QUICK[0]]
    # the quick case is the side view of the reference itself, warped and
    # deviated: stage 1 must find the view, if not to the 5 degrees
    assert abs(fig["azimuth_error_deg"]) < 15.0
    assert abs(fig["scale_error_pct"]) < 10.0
    assert fig["met"]["azimuth_error_deg"] == (abs(fig["azimuth_error_deg"]) <= 5.0)
    assert not fig["starts_elsewhere"]
    printed = capsys.readouterr().out
    assert f"{fig['azimuth_error_deg']:+.2f}" in printed
    assert "cases that start as the reference does" in printed


def test_camera_suite_without_a_plate_seeds_the_segmentation_with_an_estimate(quick, tmp_path,
                                                                             camera_spies):
    # stage 1 must not see the true camera: the priors of the segmentation
    # without a plate come from cameras fitted to the segmentation before, and
    # the camera reported is the one fitted to the final masks, as
    # `sportsreg register` runs it (core.clip.segment_clip)
    seen, fitted = camera_spies
    out = tmp_path / "camera.json"
    rc = main(["bench", "camera", "--source", "video-noplate", "--case", bench.QUICK[0],
               "--cache", str(quick.cache), "--json", str(out)])
    assert rc == 0
    case = bench.CASES[bench.QUICK[0]]
    truth = bench.load_case(case, bench.prepare_case(case, quick.cache))["camera"]
    assert len(fitted) == 3 and seen == [f.camera for f in fitted[:2]]
    assert truth not in seen
    fig = json.loads(out.read_text())["cases"][bench.QUICK[0]]
    assert fig["azimuth_error_deg"] == pytest.approx(
        bench.camera_error(fitted[2].camera, truth)["azimuth_error_deg"])
    assert fig["prior_camera"]["azimuth_error_deg"] == pytest.approx(
        bench.camera_error(fitted[1].camera, truth)["azimuth_error_deg"])


def test_protocol_refuses_a_real_take_before_rendering(tmp_path, capsys):
    rc = main(["bench", "candidates", "--case", "golf_take_03", "--cache", str(tmp_path)])
    assert rc == 1
    assert "golf_take_03 is a real take" in capsys.readouterr().err
    assert not any(tmp_path.iterdir())


def test_frames_limit_cuts_video_truth_and_reference(quick):
    case = bench.CASES[bench.QUICK[0]]
    data = bench.load_case(case, bench.prepare_case(case, quick.cache))
    cut = bench._cut(data, 10)
    assert len(cut["masks"]) == cut["performer"].n_frames == len(cut["C_true"]) == 10
    last = int(np.ceil(data["C_true"][9]))
    assert cut["reference"].n_frames == last + 1 < data["reference"].n_frames
    np.testing.assert_array_equal(cut["reference"].rotations, data["reference"].rotations[:last + 1])
    # with an open end the pipeline must find the end itself: the reference stays whole
    assert bench._cut(data, 10, open_end=True)["reference"].n_frames == data["reference"].n_frames
