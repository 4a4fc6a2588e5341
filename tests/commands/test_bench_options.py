"""`sportsreg bench`: bad options are named before anything is measured."""

import numpy as np
import pytest

from sportsreg import cli
from sportsreg.commands import bench


@pytest.mark.parametrize("argv, message", [
    (["--repeat", "0"], "--repeat must be a whole number >= 1, got 0"),
    (["--samples", "-5"], "--samples must be a whole number >= 1, got -5"),
    (["candidates", "--descent", "-1"], "--descent must be a whole number >= 0, got -1"),
])
def test_bad_numbers_are_named_before_any_measuring(argv, message, capsys, monkeypatch):
    def no_work(*a, **k):
        raise AssertionError("the bench started measuring")

    monkeypatch.setattr(bench, "bench_silhouette", no_work)
    monkeypatch.setattr(bench, "run_candidates", no_work)
    assert cli.main(["bench"] + argv) == 1
    assert message in capsys.readouterr().err


def test_a_json_that_cannot_be_written_is_named_before_any_measuring(tmp_path, capsys,
                                                                       monkeypatch):
    monkeypatch.setattr(bench, "bench_silhouette",
                        lambda **k: pytest.fail("the bench started measuring"))
    (tmp_path / "jdir").mkdir()
    assert cli.main(["bench", "silhouette", "--json", str(tmp_path / "jdir")]) == 1
    assert "--json must name a file; this is a folder" in capsys.readouterr().err
    (tmp_path / "afile").write_text("x")
    assert cli.main(["bench", "silhouette", "--json", str(tmp_path / "afile" / "x.json")]) == 1
    err = capsys.readouterr().err
    assert "--json: cannot make its folder" in err and ".tmp-" not in err


def _no_work(*a, **k):
    raise AssertionError("the bench started measuring")


@pytest.fixture
def no_work(monkeypatch):
    """Every suite's runner, and the rendering of a case, fail the test when reached."""
    for name in ("bench_silhouette", "run_silhouette", "run_segmentation", "run_camera",
                 "run_reverse", "run_candidates", "run_suite", "prepare_case"):
        monkeypatch.setattr(bench, name, _no_work)
    from sportsreg.commands import bench_order
    from sportsreg.sportsreg_addon import silhouette_check
    monkeypatch.setattr(bench_order, "run_order", _no_work)
    monkeypatch.setattr(silhouette_check, "run", _no_work)


# F8: --list for every suite, and its case names checked

@pytest.mark.parametrize("argv, unknown", [
    (["--list", "--case", "nosuch"], "nosuch"),
    (["camera", "--list", "--case", "nosuch"], "nosuch"),
    (["segmentation", "--list", "--case", "nosuch"], "nosuch"),
    (["order", "--list", "--case", "golf_take_02", "--case", "x"], "x")])
def test_list_refuses_an_unknown_case(argv, unknown, no_work, capsys):
    assert cli.main(["bench"] + argv) == 1
    assert f"no bench case {unknown} (cases: golf_warp_side," in capsys.readouterr().err


@pytest.mark.parametrize("suite, default", [
    ("registration", "golf_take_02"), ("segmentation", "golf_take_02"),
    ("camera", "golf_take_02"), ("reverse", "golf_take_02"),
    ("candidates", "golf_warp_side"), ("order", "golf_take_02")])
def test_list_lists_a_suites_cases_without_running_it(suite, default, no_work, capsys):
    assert cli.main(["bench", suite, "--list"]) == 0
    out = capsys.readouterr().out
    assert out.startswith(f"bench {suite}: its cases")
    assert f"* {default} " in out
    assert cli.main(["bench", suite, "--list", "--case", "golf_warp_face"]) == 0
    out = capsys.readouterr().out
    assert "* golf_warp_face " in out and f"  {default} " in out


def test_list_of_the_candidates_suite_names_synthetic_cases_only(no_work, capsys):
    assert cli.main(["bench", "candidates", "--list"]) == 0
    assert "golf_take_02" not in capsys.readouterr().out
    assert cli.main(["bench", "candidates", "--list", "--case", "golf_take_02"]) == 1
    assert "case golf_take_02 is a real take" in capsys.readouterr().err


@pytest.mark.parametrize("suite", ["silhouette", "workbench"])
def test_list_is_refused_by_a_suite_without_cases(suite, no_work, capsys):
    assert cli.main(["bench", suite, "--list"]) == 1
    assert f"bench {suite} does not use --list" in capsys.readouterr().err


# F9: --workers has register's upper bound

def test_workers_beyond_four_per_core_are_refused(no_work, capsys):
    from sportsreg.core.pipeline import max_workers
    assert cli.main(["bench", "--workers", "100000"]) == 1
    assert (f"--workers must be at most {max_workers()} (4 per core on this machine), got "
            "100000") in capsys.readouterr().err
    assert cli.main(["bench", "--workers", str(max_workers() + 1)]) == 1


# F10: --cache checked up front

@pytest.mark.parametrize("suite", ["registration", "camera", "segmentation", "reverse",
                                   "candidates", "order"])
def test_a_cache_that_is_a_file_is_named_before_any_work(suite, tmp_path, no_work, capsys):
    afile = tmp_path / "afile"
    afile.write_text("x")
    case = "golf_warp_side" if suite == "candidates" else "golf_take_02"
    assert cli.main(["bench", suite, "--case", case, "--cache", str(afile)]) == 1
    err = capsys.readouterr().err
    assert f"{afile}: --cache must be a folder; this is a file" in err
    assert cli.main(["bench", suite, "--case", case, "--cache", str(afile / "sub")]) == 1
    err = capsys.readouterr().err
    assert f"{afile / 'sub'}: --cache: cannot make the folder" in err
    assert "Traceback" not in err


def test_a_cache_yet_to_be_made_is_accepted_and_the_check_leaves_no_folder(tmp_path,
                                                                            monkeypatch):
    seen = []
    monkeypatch.setattr(bench, "run_camera", lambda args: seen.append(args.cache) or 0)
    cache = tmp_path / "new" / "cache"
    assert cli.main(["bench", "camera", "--case", "golf_take_02", "--cache", str(cache)]) == 0
    assert seen == [str(cache)] and not (tmp_path / "new").exists()  # made by the render


# F11: bench.json keeps the other cases' figures

def _fake_cases(monkeypatch, tmp_path, interrupt_at=None):
    """The registration suite with each case's work replaced by a fake figure."""
    def evaluate(case, data, **kw):
        if case.name == interrupt_at:
            raise KeyboardInterrupt
        return {"case": case.name, "frames": data["frames"], "preset": kw["preset"]}

    monkeypatch.setattr(bench, "prepare_case", lambda case, cache, log=print: tmp_path)
    monkeypatch.setattr(bench, "load_case", lambda case, folder: {})
    monkeypatch.setattr(bench, "_cut", lambda data, frames, open_end=False:
                        dict(data, frames=frames))
    monkeypatch.setattr(bench, "evaluate", evaluate)
    monkeypatch.setattr(bench, "format_case", lambda fig: "")
    monkeypatch.setattr(bench, "format_summary", lambda cases: "")


def _bench_json(path, cases):
    import json
    path.write_text(json.dumps({"schema": bench.BENCH_SCHEMA, "frames_limit": None,
                                "cases": {n: {"case": n, "old": True} for n in cases}}))


def test_a_run_of_one_case_keeps_the_other_cases_figures(tmp_path, monkeypatch, capsys):
    import json
    cache = tmp_path / "cache"
    cache.mkdir()
    _bench_json(cache / "bench.json", ["golf_take_02", "golf_take_03"])
    _fake_cases(monkeypatch, tmp_path)
    assert cli.main(["bench", "--case", "golf_take_02", "--frames", "2", "--preset", "fast",
                     "--cache", str(cache)]) == 0
    fig = json.loads((cache / "bench.json").read_text())
    assert list(fig["cases"]) == ["golf_take_02", "golf_take_03"]
    new = fig["cases"]["golf_take_02"]
    assert "old" not in new and new["frames"] == 2 and new["preset"] == "fast"
    assert new["run"]["frames_limit"] == 2 and "started" in new["run"]
    assert fig["cases"]["golf_take_03"] == {"case": "golf_take_03", "old": True}
    assert "beside those of golf_take_03 from earlier runs" in capsys.readouterr().out
    assert not [p for p in cache.iterdir() if p.name.startswith(".tmp-")]


def test_a_stopped_run_keeps_the_figures_of_the_cases_it_did_not_reach(tmp_path,
                                                                      monkeypatch):
    import json
    out = tmp_path / "figures.json"
    _bench_json(out, ["golf_take_03", "golf_take_04"])
    _fake_cases(monkeypatch, tmp_path, interrupt_at="golf_take_04")
    assert cli.main(["bench", "--case", "golf_take_02", "--case", "golf_take_04",
                     "--json", str(out)]) == 130
    cases = json.loads(out.read_text())["cases"]
    assert list(cases) == ["golf_take_03", "golf_take_04", "golf_take_02"]
    assert cases["golf_take_04"]["old"] and "old" not in cases["golf_take_02"]


@pytest.mark.parametrize("content", ["not json", '{"schema": "sportsreg.bench/1", '
                                     '"suite": "camera", "cases": {}}'])
def test_a_json_that_holds_no_registration_figures_is_not_written_over(content, tmp_path,
                                                                       monkeypatch, capsys):
    out = tmp_path / "figures.json"
    out.write_text(content)
    _fake_cases(monkeypatch, tmp_path)
    monkeypatch.setattr(bench, "prepare_case", _no_work)
    assert cli.main(["bench", "--case", "golf_take_02", "--json", str(out)]) == 1
    assert str(out) in capsys.readouterr().err
    assert out.read_text() == content


# F12: options a suite does not use are refused, by name

@pytest.mark.parametrize("argv, message", [
    (["silhouette", "--case", "nosuch", "--preset", "paper"],
     "bench silhouette does not use --case, --preset; it takes --repeat, --samples, "
     "--workers, --json"),
    (["reverse", "--source", "video", "--estimate-camera"],
     "bench reverse does not use --source, --estimate-camera"),
    (["--preset", "fast"], "bench silhouette (the suite when none is named, but for "
     "--quick, --case or --list) does not use --preset"),
    (["segmentation", "--frames", "5"], "bench segmentation does not use --frames"),
    (["camera", "--preset", "fast"], "bench camera does not use --preset"),
    (["order", "--source", "core"], "bench order does not use --source"),
    (["workbench", "--case", "golf_take_02"], "bench workbench does not use --case"),
    (["registration", "--workers", "3"], "bench registration does not use --workers"),
    (["candidates", "--source", "video"], "--source must be masks or core for bench "
     "candidates, got video"),
    (["order", "--seed", "3"], "bench order --seed seeds the registrations of --register; "
     "add --register"),
    (["--quick", "--case", "golf_take_02"], "--quick runs the quick case(s) and --case"),
    (["camera", "--body-shape", "mesh"], "bench camera does not use --body-shape"),
    (["--quick", "--body-shape", "mesh", "--estimate-camera"], "--body-shape mesh registers "
     "the true masks under the true camera"),
    (["--quick", "--body-shape", "mesh", "--source", "core"], "leave out --estimate-camera "
     "and --source"),
])
def test_options_a_suite_does_not_use_are_named(argv, message, no_work, capsys):
    assert cli.main(["bench"] + argv) == 1
    assert message in capsys.readouterr().err


@pytest.mark.parametrize("argv, runner", [
    (["reverse", "--case", "golf_take_02", "--frames", "2", "--preset", "fast", "--seed", "1"],
     "run_reverse"),
    (["candidates", "--case", "golf_warp_side", "--source", "core", "--descent", "3",
      "--frames", "9"], "run_candidates"),
    (["camera", "--case", "golf_take_02", "--source", "video-noplate", "--seed", "2"],
     "run_camera"),
    (["--case", "golf_take_02", "--source", "video", "--estimate-camera", "--preset", "fast"],
     "run_suite"),
    (["silhouette", "--repeat", "2", "--samples", "9", "--workers", "1"], "run_silhouette"),
])
def test_the_options_a_suite_uses_reach_it(argv, runner, tmp_path, monkeypatch):
    seen = []
    monkeypatch.setattr(bench, runner, lambda *a, **k: seen.append(a) or 0)
    assert cli.main(["bench"] + argv + (["--cache", str(tmp_path)]
                                        if argv[0] != "silhouette" else [])) == 0
    assert seen


# F13: --frames checked up front, by name

@pytest.mark.parametrize("suite", ["registration", "reverse", "candidates"])
@pytest.mark.parametrize("frames", ["1", "0", "-3"])
def test_frames_below_two_are_named_before_any_work(suite, frames, no_work, capsys):
    case = "golf_warp_side" if suite == "candidates" else "golf_take_02"
    assert cli.main(["bench", suite, "--case", case, "--frames", frames]) == 1
    assert f"--frames must be a whole number >= 2, got {frames}" in capsys.readouterr().err


def test_a_render_stopped_before_its_case_json_is_made_again(tmp_path, monkeypatch):
    # what a stopped run left (synth's outputs and the bench's reference.bvh, no
    # case.json) is the bench's own folder: removed, not handed to synth (whose
    # --force refuses files it did not write)
    case = next(c for c in bench.CASES.values() if c.kind == "take")
    monkeypatch.setattr(type(case), "key", lambda self: "0123")   # (hashes the mocap)
    folder = tmp_path / f"{case.name}-0123"
    folder.mkdir()
    (folder / "reference.bvh").write_text("left by a stopped run")
    seen = []

    def render(case, where, *a, **k):
        seen.append(where.exists())
        raise RuntimeError("stop here")

    monkeypatch.setattr(bench, "_render", render)
    monkeypatch.setattr(bench, "_build_reference", lambda case: None)
    monkeypatch.setattr(bench, "mocap_path", lambda name: name)
    monkeypatch.setattr(bench, "_read", lambda name, scale: None)
    monkeypatch.setattr(bench, "view_azimuth", lambda motion, view: 0.0)
    with pytest.raises(RuntimeError, match="stop here"):
        bench.prepare_case(case, tmp_path, log=lambda *a: None)
    assert seen == [False]


def test_a_second_run_waits_for_the_render_of_another_instead_of_removing_it(tmp_path,
                                                                            monkeypatch):
    """Two bench runs on one cache: the second took the case folder the first was
    still rendering (no case.json yet) for a stopped render and removed it. It
    waits on the case's lock now, and then takes the finished case as it is."""
    import fcntl
    import threading
    case = next(c for c in bench.CASES.values() if c.kind == "take")
    monkeypatch.setattr(type(case), "key", lambda self: "0123")   # (hashes the mocap)
    folder = tmp_path / f"{case.name}-0123"
    folder.mkdir()
    (folder / "masks").mkdir()                         # the other run, half-way
    monkeypatch.setattr(bench, "_render_case",
                        lambda *a: pytest.fail("rendered (or removed) the other run's case"))
    said, done = [], []
    with open(tmp_path / f".{folder.name}.lock", "a") as lock:   # the other run holds it
        fcntl.flock(lock, fcntl.LOCK_EX)
        second = threading.Thread(
            target=lambda: done.append(bench.prepare_case(case, tmp_path, log=said.append)))
        second.start()
        second.join(0.5)
        assert second.is_alive() and (folder / "masks").is_dir()   # waiting, nothing removed
        (folder / "case.json").write_text("{}")                   # the other run finishes
        fcntl.flock(lock, fcntl.LOCK_UN)
    second.join(5)
    assert done == [folder] and (folder / "masks").is_dir()
    assert said and "waiting for another bench run rendering" in said[0]


def test_the_mesh_body_of_a_case_is_fitted_into_its_folder(tmp_path):
    """--body-shape mesh: sportsreg body over the case's performer.bvh, into its folder."""
    import json
    import os
    from sportsreg.core.body import Body, read_shape
    from sportsreg.core.bvh import read_bvh, write_bvh
    sample = bench.SAMPLE
    ref = read_bvh(sample, scale=0.05644)
    write_bvh(tmp_path / "performer.bvh", ref.frames(slice(0, 10)), scale=0.05644)
    (tmp_path / "truth.json").write_text(json.dumps({"bvh_scale": 0.05644}))
    case = bench.CASES["golf_take_02"]
    said = []
    path = bench.mesh_body_file(case, tmp_path, {"reference": ref, "performer": ref},
                                log=said.append)
    assert path == os.path.join(tmp_path, "body-mesh.json") and len(said) == 1
    body = read_shape(path, Body.from_skeleton(ref.skeleton))
    assert body.shape == "mesh performer_body"
    assert not np.allclose(body.cap_radius, Body.from_skeleton(ref.skeleton).cap_radius)
    with open(path, "w") as f:           # an earlier fit's file is made again
        f.write("{}")
    assert bench.mesh_body_file(case, tmp_path, {"reference": ref, "performer": ref},
                                log=said.append) == path
    assert read_shape(path, body).shape == "mesh performer_body"
