"""The extension: registration, manifest, build and install, operators, the modal run."""

import json
import os
import re
import subprocess
import sys
import threading
import time
import tomllib
from pathlib import Path

import numpy as np
import pytest

import bpy

from .conftest import REPO
from .test_results import SCALE, TAKE, _file_state, _result, silhouettes

sys.path.insert(0, str(REPO / "tools"))
import build_extension  # noqa: E402


@pytest.fixture
def addon():
    import sportsreg
    sportsreg.register()
    yield sportsreg
    sportsreg.unregister()


@pytest.fixture
def golf(mocap_dir, clean_scene, addon, tmp_path):
    """The golf reference in the scene, settings pointing at it, a mask folder."""
    import cv2
    from sportsreg.core.bvh import read_bvh
    from sportsreg.sportsreg_addon import blender_io
    arm = blender_io.import_bvh(mocap_dir / TAKE, scale=SCALE)
    masks = tmp_path / "masks"
    masks.mkdir()
    for i in range(4):
        cv2.imwrite(str(masks / f"{i:03d}.png"), np.zeros((48, 64), np.uint8))
    s = clean_scene.sportsreg
    s.reference = arm
    s.source = "MASKS"
    s.mask_dir = str(masks)
    s.output_dir = str(tmp_path / "out")
    # the output frame of the masks' and clips' shape (4:3), as a camera object needs
    clean_scene.render.resolution_x, clean_scene.render.resolution_y = 640, 480
    return arm, read_bvh(mocap_dir / TAKE, scale=SCALE), s


def _fake_result(motion, n=12):
    c = np.arange(n) * 2
    result, *_ = _result(motion, c, motion.rotations[c], motion.root[c])
    return result


# --- registration -------------------------------------------------------------

def test_register_unregister_register():
    import sportsreg
    for _ in range(2):
        sportsreg.register()
        assert hasattr(bpy.types.Scene, "sportsreg")
        assert bpy.context.scene.sportsreg.samples == 300
        for name in ("SPORTSREG_OT_register_video", "SPORTSREG_PT_register",
                     "SPORTSREG_PT_results", "SPORTSREG_UL_results"):
            assert hasattr(bpy.types, name), name
        assert bpy.ops.sportsreg.register_video.get_rna_type().name == "Register Video"
        from sportsreg.sportsreg_addon import headless
        assert headless._handle is not None  # `blender -c sportsreg` is registered
        sportsreg.unregister()
        assert headless._handle is None
        assert not hasattr(bpy.types.Scene, "sportsreg")
        assert not hasattr(bpy.types, "SPORTSREG_PT_register")
        assert not hasattr(bpy.types, "SPORTSREG_OT_register_video")


def test_register_twice_and_unregister_twice_are_harmless():
    import sportsreg
    sportsreg.register()
    try:
        bpy.context.scene.sportsreg.samples = 77
        sportsreg.register()              # afresh: the classes replaced, nothing raised
        assert bpy.ops.sportsreg.register_video.get_rna_type().name == "Register Video"
        assert hasattr(bpy.types, "SPORTSREG_PT_register")
        assert bpy.context.scene.sportsreg.samples == 77   # the scene's settings kept
    finally:
        sportsreg.unregister()
    sportsreg.unregister()                # not registered: nothing to do
    assert not hasattr(bpy.types.Scene, "sportsreg")


def test_presets_are_cores(addon):
    from sportsreg.core.candidates import PRESETS
    s = bpy.context.scene.sportsreg
    for name in ("FAST", "PAPER"):
        s.preset = name
        want = PRESETS[name.lower()]
        assert (s.samples, s.iterations, s.candidates) == (want.samples, want.iterations,
                                                           want.candidates)
        assert s.lam == pytest.approx(want.lam)
    assert s.samples == 300  # the paper's N_l


def test_reference_rate_is_held_to_cores_frame_rate_limit(addon):
    from sportsreg.core.checks import MAX_FPS
    from sportsreg.sportsreg_addon import props
    assert props.MAX_FPS == MAX_FPS
    s = bpy.context.scene.sportsreg
    s.reference_fps = 1e9      # a mistyped rate: once a kernel of gigabytes in stage 4
    assert s.reference_fps == MAX_FPS


def test_load_result_puts_only_the_results_own_video_behind_its_camera(tmp_path):
    from sportsreg.core.video import write_video
    from sportsreg.sportsreg_addon.operators import _clip_of_result
    for name in ("mine.avi", "other.avi"):
        write_video(tmp_path / name, [np.zeros((48, 64, 3), np.uint8)] * 3, 30.0,
                    fourcc="MJPG")
    clip = bpy.data.movieclips.load(str(tmp_path / "other.avi"))
    result = {"video": {"source": str(tmp_path / "mine.avi")}}
    got, said = _clip_of_result(clip, result)
    assert got is None and len(said) == 1 and "is not the result's video" in said[0]
    assert _clip_of_result(clip, {"video": {"source": str(tmp_path / "other.avi")}}) \
        == (clip, [])
    # a result whose video is not there (moved): the panel's clip is the user's word
    assert _clip_of_result(clip, {"video": {"source": str(tmp_path / "gone.avi")}}) \
        == (clip, [])
    assert _clip_of_result(None, result) == (None, [])
    bpy.data.movieclips.remove(clip)


def test_the_status_bar_names_the_stage_and_only_an_esc_press_cancels():
    from types import SimpleNamespace as E
    from sportsreg.sportsreg_addon.operators import cancels, status_text
    assert status_text("stage3", 0.06) == ("SportsReg: posture candidates (stage 3) 6% "
                                           "(Esc to cancel)")
    assert status_text("segment", 0.5).startswith("SportsReg: segmenting the performer 50%")
    assert cancels(E(type="ESC", value="PRESS"))
    assert not cancels(E(type="ESC", value="RELEASE"))
    assert not cancels(E(type="TIMER", value="NOTHING"))


def test_a_clip_shorter_than_the_move_is_warned_of_unless_open_ends():
    from sportsreg.core import bvh
    from sportsreg.sportsreg_addon.operators import duration_problems
    ref = bvh.read_bvh(REPO / "data" / "sample" / "golf_cmu64_01.bvh", scale=0.05644)
    short = int(ref.n_frames / ref.fps * 30 / 2.5)       # 1.5 s of a 3.7 s move
    said = duration_problems(ref, short, 30.0)
    assert len(said) == 1 and said[0].endswith("turn on Open Ends")
    assert duration_problems(ref, short, 30.0, open_ends=True) == []
    long = duration_problems(ref, int(ref.n_frames / ref.fps * 30 * 2.5), 30.0, open_ends=True)
    assert len(long) == 1 and "Open Ends" not in long[0]


def test_settings_become_the_pipelines_config(addon):
    from sportsreg.sportsreg_addon.operators import pipeline_config
    from sportsreg.sportsreg_addon.props import settings_config
    s = bpy.context.scene.sportsreg
    s.preset, s.beta, s.open_ends, s.seed, s.alpha_deg = "FAST", 0.3, True, 7, 120.0
    config, seed = pipeline_config(settings_config(s))
    assert config.preset == "fast" and config.bp is None and seed == 7
    assert config.beta == pytest.approx(0.3) and config.open_begin and config.open_end
    assert config.refine.alpha_deg == pytest.approx(120.0)
    from sportsreg.core.pipeline import Config
    assert s.open_fraction == pytest.approx(Config.open_fraction)  # core's default
    assert s.slope_weight == pytest.approx(Config.slope_weight)
    s.slope_weight = 0.35
    assert pipeline_config(settings_config(s))[0].slope_weight == pytest.approx(0.35)
    s.open_fraction = 0.4
    assert pipeline_config(settings_config(s))[0].open_fraction == pytest.approx(0.4)
    from sportsreg.core.refine import RefineParams
    assert s.smoothness == pytest.approx(RefineParams().lam)  # core's default
    s.smoothness = 0.8
    assert pipeline_config(settings_config(s))[0].refine.lam == pytest.approx(0.8)
    assert s.deviation_smooth == pytest.approx(RefineParams().deviation_smooth)
    s.deviation_smooth = 0.0
    assert pipeline_config(settings_config(s))[0].refine.deviation_smooth == 0.0
    s.preset = "CUSTOM"
    s.samples = 55
    config, _ = pipeline_config(settings_config(s))
    assert config.bp.samples == 55 and config.bp_params.samples == 55
    # Blender keeps these in single precision: the numbers typed reach core, so that
    # the panel's run is the command line's on the same settings
    s.slope_weight, s.deviation_smooth, s.reference_fps = 0.2, 0.067, 120.0
    assert s.slope_weight != 0.2                      # 0.20000000298...
    config, _ = pipeline_config(settings_config(s))
    assert config.slope_weight == Config.slope_weight == 0.2
    assert config.refine.deviation_smooth == RefineParams().deviation_smooth == 0.067
    from sportsreg.sportsreg_addon.operators import reference_fps
    assert reference_fps(s) == 120.0


def test_free_order_reaches_the_pipelines_config(addon):
    from sportsreg.core.pipeline import Config
    from sportsreg.sportsreg_addon.operators import pipeline_config
    from sportsreg.sportsreg_addon.props import settings_config
    s = bpy.context.scene.sportsreg
    assert s.free_order is False and s.jump_weight == pytest.approx(Config.jump_weight)
    config, _ = pipeline_config(settings_config(s))
    assert config.free_order is False   # the paper's single pass through the reference
    assert s.max_jump == Config.max_jump
    s.free_order, s.jump_weight, s.max_jump = True, 3.5, 3
    config, _ = pipeline_config(settings_config(s))
    assert config.free_order is True and config.jump_weight == pytest.approx(3.5)
    assert config.max_jump == 3


def test_path_settings_take_blend_relative_paths(addon):
    import warnings
    s = bpy.context.scene.sportsreg
    paths = [p.identifier for p in s.bl_rna.properties
             if getattr(p, "subtype", "") in ("FILE_PATH", "DIR_PATH")]
    assert {"mask_dir", "background", "output_dir", "result_path"} <= set(paths)
    for name in paths:
        assert s.bl_rna.properties[name].is_path_supports_blend_relative, name
        with warnings.catch_warnings():
            warnings.simplefilter("error")  # Blender warns on '//' for other paths
            setattr(s, name, "//somewhere/")
        assert getattr(s, name) == "//somewhere/"
    op = bpy.ops.sportsreg.load_result.get_rna_type().properties["filepath"]
    assert op.is_path_supports_blend_relative


def test_settings_ranges_are_cores(addon):
    from sportsreg.sportsreg_addon.operators import pipeline_config
    from sportsreg.sportsreg_addon.props import settings_config
    s = bpy.context.scene.sportsreg
    s.preset = "CUSTOM"
    s.lam = 0.0  # core's λ is in (0, 1]: the field stops above 0
    assert 0 < s.lam <= 0.01
    s.smoothness = 3.0  # core and --smoothness take any value >= 0
    s.k = 2.5  # --k is a float
    config, _ = pipeline_config(settings_config(s))
    assert config.bp.lam == pytest.approx(s.lam)
    assert config.refine.lam == pytest.approx(3.0)
    assert config.k == pytest.approx(2.5)


# --- manifest, build, install -----------------------------------------------

def _ext(*args, **kw):
    return subprocess.run([sys.executable, str(build_extension.blender_ext_script()), *args],
                          capture_output=True, text=True, **kw)


def test_manifest_validates():
    # with Blender's own tag list, as `blender -c extension validate` and the
    # Extensions Platform check it ("Motion Tracking" was refused there)
    tags = build_extension.valid_tags_file()
    assert tags.is_file()
    r = _ext("validate", str(REPO), f"--valid-tags={tags}")
    assert r.returncode == 0, r.stdout + r.stderr


def test_manifest_wheels_fit_blender_5():
    with open(REPO / "blender_manifest.toml", "rb") as f:
        m = tomllib.load(f)
    assert m["id"] == "sportsreg" and m["blender_version_min"] == "5.0.0"
    assert "files" in m["permissions"]
    names = {Path(w).name.split("-")[0]: Path(w).name for w in m["wheels"]}
    assert set(names) == {"scipy", "opencv_python_headless"}
    for wheel in names.values():
        assert "cp311" in wheel or "abi3" in wheel
        assert "manylinux" in wheel and "x86_64" in wheel
    # numpy is Blender's own, never bundled
    assert not any("numpy" in w for w in m["wheels"])
    excluded = m["build"]["paths_exclude_pattern"]
    for p in ("/tests/", "/.venv/", "/build/", "/.ci/", "/bench_cache/"):
        assert p in excluded


@pytest.fixture(scope="module")
def built_zip(tmp_path_factory):
    out = tmp_path_factory.mktemp("dist")
    try:
        build_extension.download_wheels()
    except (subprocess.CalledProcessError, SystemExit) as e:
        pytest.skip(f"the wheels could not be downloaded here: {e}")
    zips = build_extension.build(out, download=False)
    assert len(zips) == 1 and zips[0].name == "sportsreg-0.1.0-linux_x64.zip"
    return zips[0]


def test_built_zip_has_the_code_and_wheels_not_the_tests(built_zip):
    import zipfile
    names = zipfile.ZipFile(built_zip).namelist()
    assert "blender_manifest.toml" in names and "sportsreg_addon/operators.py" in names
    assert "core/skeleton.py" in names
    assert sum(n.startswith("wheels/") for n in names) == 2
    assert not any(n.startswith(("tests/", ".venv/", "build/", "tools/", ".git/"))
                   for n in names)


_INSTALL = r"""
import json, sys, glob, os
import bpy
zip_path, bvh = sys.argv[1], sys.argv[2]
r = bpy.ops.extensions.package_install_files(filepath=zip_path, repo="user_default",
                                             enable_on_install=True)
out = {"install": sorted(r), "addons": sorted(bpy.context.preferences.addons.keys())}
out["core_module"] = [m for m in sys.modules if m.endswith("sportsreg.core.skeleton")]
import addon_utils
addon_utils.enable("io_anim_bvh", default_set=False)
bpy.ops.import_anim.bvh(filepath=bvh, global_scale=0.05644)
bpy.context.scene.sportsreg.reference = bpy.context.object
n_meshes = len(bpy.data.meshes)
out["capsules"] = sorted(bpy.ops.sportsreg.generate_capsule_body())
out["meshes"] = len(bpy.data.meshes) - n_meshes
out["after"] = [m for m in sys.modules if m.startswith("bl_ext.") and m.endswith(".core.body")]
root = os.environ["BLENDER_USER_RESOURCES"]
out["scipy"] = glob.glob(os.path.join(root, "**", "site-packages", "scipy"), recursive=True,
                         include_hidden=True)
out["cv2"] = glob.glob(os.path.join(root, "**", "site-packages", "cv2"), recursive=True,
                       include_hidden=True)
# the headless command of the installed copy, with the checkout's package hidden
# (in a real Blender there is no top-level `sportsreg`)
sys.modules["sportsreg"] = None
headless = sys.modules["bl_ext.user_default.sportsreg.sportsreg_addon.headless"]
try:
    out["cli"] = headless.cli_command(["register", "--reference", "missing.bvh", "--masks",
                                       root, "--fps", "10", "--out", root])
except Exception as e:
    out["cli"] = f"{type(e).__name__}: {e}"
print("RESULT " + json.dumps(out))
"""


@pytest.fixture(scope="module")
def installed(built_zip, tmp_path_factory, mocap_dir):
    """Install the zip into a temporary user folder in a fresh process -> its findings."""
    tmp_path = tmp_path_factory.mktemp("install")
    env = dict(os.environ, BLENDER_USER_RESOURCES=str(tmp_path / "user"))
    script = tmp_path / "install.py"
    script.write_text(_INSTALL)
    r = subprocess.run([sys.executable, str(script), str(built_zip), str(mocap_dir / TAKE)],
                       capture_output=True, text=True, env=env, timeout=300,
                       cwd=str(tmp_path))
    line = [x for x in r.stdout.splitlines() if x.startswith("RESULT ")]
    assert line, r.stdout[-2000:] + r.stderr[-2000:]
    return json.loads(line[0][7:]), tmp_path


def test_install_zip_and_run_an_operator(installed):
    out, tmp_path = installed
    assert out["install"] == ["FINISHED"]
    assert "bl_ext.user_default.sportsreg" in out["addons"]
    assert out["capsules"] == ["FINISHED"] and out["meshes"] == 1
    # the operator ran the installed copy of core, not the checkout's
    assert out["after"] == ["bl_ext.user_default.sportsreg.core.body"]
    assert out["scipy"] and out["cv2"]  # wheels unpacked into the temporary user folder
    assert all(p.startswith(str(tmp_path)) for p in out["scipy"])


def test_headless_command_runs_inside_the_installed_extension(installed):
    out, _ = installed
    assert out["cli"] == 1  # missing.bvh reported as an input error, not an ImportError


# --- operators ----------------------------------------------------------------

def test_register_video_reports_bad_input_and_changes_nothing(golf):
    arm, motion, s = golf
    cam = bpy.data.objects.new("persp", bpy.data.cameras.new("persp"))
    bpy.context.scene.collection.objects.link(cam)
    s.camera_mode = "OBJECT"
    s.camera = cam
    arm.animation_data.action = None
    s.reference_action = None  # (the Action field alone would name the motion)
    before = _file_state()
    with pytest.raises(RuntimeError) as e:
        bpy.ops.sportsreg.register_video()
    assert "has no action" in str(e.value) and "not orthographic" in str(e.value)
    assert _file_state() == before
    assert not os.path.exists(s.output_dir)


def test_bad_criteria_are_named_and_change_nothing(golf, tmp_path):
    arm, motion, s = golf
    silhouettes(motion, Path(s.mask_dir), np.arange(0, 72, 12))
    mine = tmp_path / "mine.json"
    mine.write_text('{"schema": "sportsreg.criteria/1", "tilt": [{"part": "torso"}]}')
    s.criteria = str(mine)
    before = _file_state()
    with pytest.raises(RuntimeError) as e:
        bpy.ops.sportsreg.register_video()
    assert "mine.json" in str(e.value) and "tilt[0] has no 'range_deg'" in str(e.value)
    assert _file_state() == before
    assert not os.path.exists(Path(s.output_dir) / "result.json")


def test_an_image_sequence_clip_is_registered_at_the_scenes_rate(golf, tmp_path):
    """Blender gives an image-sequence clip 0 fps; it plays at the scene's rate, and was
    refused as one Blender "cannot decode"."""
    import cv2
    from sportsreg.core import report
    from sportsreg.sportsreg_addon import operators, results
    arm, motion, s = golf
    picked = np.arange(0, 72, 12)
    cam = silhouettes(motion, tmp_path / "truth", picked)
    _swing_movie(tmp_path)      # for its plate.png; the frames as images, below
    plate = cv2.imread(str(tmp_path / "plate.png"))
    frames = tmp_path / "frames"
    frames.mkdir()
    for f in sorted((tmp_path / "truth").iterdir()):
        frame = plate.copy()
        frame[cv2.imread(str(f), cv2.IMREAD_GRAYSCALE) > 127] = (200, 170, 150)
        cv2.imwrite(str(frames / f.name), frame)
    bpy.context.scene.render.fps = 10
    clip = bpy.data.movieclips.load(str(frames / "000.png"))
    assert clip.source == "SEQUENCE" and clip.fps == 0 and clip.frame_duration == len(picked)
    assert operators.clip_problems(clip, bpy.context.scene) == []
    s.source, s.clip, s.background = "CLIP", clip, str(tmp_path / "plate.png")
    s.preset, s.open_ends, s.camera_mode = "FAST", True, "OBJECT"
    s.camera = results._camera_object(cam.to_dict(), None, bpy.context.scene.collection,
                                      "video camera")
    inputs = operators.registration_inputs(bpy.context, s)
    assert inputs["video"] == str(frames) and inputs["fps"] == 10
    assert bpy.ops.sportsreg.register_video() == {"FINISHED"}
    data = report.load_result(Path(s.output_dir) / "result.json")
    assert len(data["frames"]) == len(picked) and data["video"]["fps"] == 10
    # the registration reads the folder: a clip that is not all of it would be keyed
    # against other frames than it shows
    later = bpy.data.movieclips.load(str(frames / "002.png"))
    assert later.frame_duration == len(picked) - 2
    said = operators.clip_problems(later, bpy.context.scene)
    assert said == [f"movie clip {later.name!r}: its 4 frames from 002.png are not the 6 "
                    f"images of {str(frames)!r} from 000.png, which the registration reads: "
                    "put the clip's frames alone in a folder"]
    cv2.imwrite(str(frames / "notes.png"), plate)       # an image that is no frame
    assert "are not the 7 images" in operators.clip_problems(clip, bpy.context.scene)[0]


def test_an_empty_mask_in_the_add_on_is_named_by_its_file(golf):
    from sportsreg.core.errors import InputError
    from sportsreg.sportsreg_addon import operators
    arm, motion, s = golf             # its four masks are empty
    inputs = operators.registration_inputs(bpy.context, s)
    with pytest.raises(InputError, match=r"frame 0 \(000\.png\): the silhouette is empty, "
                                         r"as in 4 of the 4 frames \(0\.\.3\)"):
        operators.run_registration(inputs, lambda *a: None)


def test_modal_run_reports_progress_and_finishes(golf):
    from sportsreg.sportsreg_addon import operators
    arm, motion, s = golf
    result = _fake_result(motion)
    go = threading.Event()

    def work(progress):
        progress("candidates", 0.25)
        go.wait(5)
        progress("refine", 0.75)
        return result

    run = operators.ModalRun(operators.RegistrationJob(work))
    run.begin(bpy.context, bpy.context.window_manager.windows[0])
    deadline = time.time() + 5
    while run.job.stage != "candidates" and time.time() < deadline:
        assert run.tick() is None
        time.sleep(0.01)
    assert run.job.fraction == 0.25
    go.set()
    done = None
    while done is None and time.time() < deadline:
        done = run.tick()
        time.sleep(0.01)
    assert done == ("FINISHED", result)


def test_cancel_leaves_the_file_unchanged(golf):
    from sportsreg.sportsreg_addon import operators
    arm, motion, s = golf
    bpy.context.scene.frame_set(17)
    before = _file_state()
    inputs = operators.registration_inputs(bpy.context, s)  # reads bpy: frame loop
    steps = []

    def work(progress):
        while True:
            progress("candidates", len(steps) / 1000)
            steps.append(1)
            time.sleep(0.005)

    run = operators.ModalRun(operators.RegistrationJob(work))
    run.begin(bpy.context, bpy.context.window_manager.windows[0])
    time.sleep(0.1)
    assert run.tick() is None
    run.cancel()
    assert run.job.wait(5)
    n = len(steps)
    time.sleep(0.05)
    assert len(steps) == n > 0  # the worker stopped
    assert run.job.result is None and run.job.error is None
    assert _file_state() == before
    assert inputs["motion"].n_frames == motion.n_frames
    assert not os.path.exists(s.output_dir)


def test_one_registration_runs_at_a_time_and_unregistering_ends_it(golf):
    """A second Register Video while one ran shared the cores and applied both results;
    disabling the add-on during a run left its worker, timer and progress bar going."""
    from sportsreg.sportsreg_addon import operators
    arm, motion, s = golf
    go = threading.Event()

    def work(progress):
        while not go.is_set():
            progress("stage3", 0.5)
            time.sleep(0.005)

    assert bpy.ops.sportsreg.register_video.poll()
    run = operators.ModalRun(operators.RegistrationJob(work))
    run.begin(bpy.context, bpy.context.window_manager.windows[0])
    assert not bpy.ops.sportsreg.register_video.poll()
    operators.unregister()
    try:
        assert run.job.cancelled and run.job.wait(5) and run._wm is None
        assert operators._RUNNING == []
    finally:
        go.set()
        operators.register()
    assert bpy.ops.sportsreg.register_video.poll()
    # not in the repeatable operators: Repeat Last ran the whole registration blocking
    assert "REGISTER" not in operators.SPORTSREG_OT_register_video.bl_options


def test_worker_errors_come_back_to_the_main_thread():
    from sportsreg.core.errors import InputError
    from sportsreg.sportsreg_addon import operators

    def work(progress):
        raise InputError("no person in frame 3")

    job = operators.RegistrationJob(work).start()
    assert job.wait(5) and job.poll()
    assert isinstance(job.error, InputError)


def test_detect_boundaries_makes_editable_markers(golf):
    arm, motion, s = golf
    s.alpha_deg = 60.0
    assert bpy.ops.sportsreg.detect_boundaries() == {"FINISHED"}
    frames = sorted(m.frame for m in bpy.context.scene.timeline_markers
                    if m.name.startswith("sportsreg:ref"))
    assert frames[0] == 1 and frames[-1] == motion.n_frames and len(frames) >= 3
    assert s.boundaries == "MARKERS"
    # the run again replaces its own markers, keeps the user's
    bpy.context.scene.timeline_markers.new("mine", frame=5)
    bpy.ops.sportsreg.detect_boundaries()
    names = [m.name for m in bpy.context.scene.timeline_markers]
    assert names.count("mine") == 1 and len(names) == len(frames) + 1
    from sportsreg.sportsreg_addon import operators
    inputs = operators.registration_inputs(bpy.context, s)
    assert inputs["config"]["reference_boundaries"] == [f - 1 for f in frames]


def test_generate_capsule_body_operator(golf):
    arm, motion, s = golf
    assert bpy.ops.sportsreg.generate_capsule_body() == {"FINISHED"}
    ob = next(o for o in bpy.data.objects if o.type == "MESH")
    assert ob.find_armature() == arm
    assert {vg.name for vg in ob.vertex_groups} <= set(motion.skeleton.names)
    # a second run stacked a second body, both then read as the body's shape
    with pytest.raises(RuntimeError, match=f"already has a body mesh, {ob.name!r}"):
        bpy.ops.sportsreg.generate_capsule_body()
    assert [o for o in bpy.data.objects if o.type == "MESH"] == [ob]


def test_the_body_shape_setting_fits_the_capsules_to_the_armatures_mesh(golf, monkeypatch):
    import types
    from sportsreg.core.camera import Camera
    from sportsreg.sportsreg_addon import operators
    arm, motion, s = golf
    s.body_shape = "MESH"
    inputs = operators.registration_inputs(bpy.context, s)   # asked for, but no mesh: said
    assert inputs["body"].shape == "capsules"
    assert f"no mesh is skinned to {arm.name!r}: the standard capsules" in inputs["warnings"][0]
    s.property_unset("body_shape")
    bpy.ops.sportsreg.generate_capsule_body()
    ob = next(o for o in bpy.data.objects if o.type == "MESH")
    assert s.body_shape == "CAPSULES"    # the default: the mesh does not count
    assert operators.registration_inputs(bpy.context, s)["body"].shape == "capsules"
    s.body_shape = "MESH"
    inputs = operators.registration_inputs(bpy.context, s)
    body = inputs["body"]
    assert body.shape == f"mesh {ob.name}"
    standard = operators._body(arm, motion.skeleton)
    # the standard capsules' own mesh gives their radii back (its n-gons are widened
    # to the circle's mean width, so a little over)
    ratio = body.cap_radius / standard.cap_radius
    assert np.all((ratio > 0.97) & (ratio < 1.05)), ratio
    # a body 2 cm stouter is read so, and the standard shape ignores the mesh
    co = np.empty(3 * len(ob.data.vertices))
    normals = np.empty_like(co)
    ob.data.vertices.foreach_get("co", co)
    ob.data.vertices.foreach_get("normal", normals)
    ob.data.vertices.foreach_set("co", co + 0.02 * normals)
    ob.data.update()
    grown = operators.registration_inputs(bpy.context, s)["body"].cap_radius
    limbs = np.isin(standard.cap_part, [standard.names.index(n) for n in
                                        ("left_upper_arm", "right_thigh", "left_shank")])
    np.testing.assert_allclose(grown[limbs] - body.cap_radius[limbs], 0.02, atol=0.004)
    s.body_shape = "CAPSULES"
    assert operators.registration_inputs(bpy.context, s)["body"].shape == "capsules"
    # and the run scores that body in every stage: camera, registration
    from sportsreg.core import pipeline
    seen = {}

    class Stop(Exception):
        pass

    def spy(name):
        def fake(*args, body=None, **kwargs):
            seen[name] = body
            if name == "register":
                raise Stop
            return types.SimpleNamespace(camera=Camera(0, 0, 50.0, (32, 24), (64, 48)))
        return fake

    monkeypatch.setattr(pipeline, "fit_camera", spy("fit_camera"))
    monkeypatch.setattr(pipeline, "register", spy("register"))
    silhouettes(motion, Path(s.mask_dir), np.arange(0, 72, 12))   # masks that pass the check
    s.body_shape = "MESH"
    inputs = operators.registration_inputs(bpy.context, s)
    with pytest.raises(Stop):
        operators.run_registration(inputs, lambda *a: None)
    assert seen == {"fit_camera": inputs["body"], "register": inputs["body"]}


def test_the_body_shape_setting_reads_a_body_file(golf, tmp_path):
    from dataclasses import replace
    from sportsreg.core.body import write_shape
    from sportsreg.core.errors import InputError
    from sportsreg.sportsreg_addon import operators
    arm, motion, s = golf
    s.body_shape = "FILE"
    assert any("no body file is given" in p for p in operators.check_inputs(bpy.context, s))
    s.body_file = str(tmp_path / "nowhere.json")
    assert any("nowhere.json' does not exist" in p
               for p in operators.check_inputs(bpy.context, s))
    standard = operators._body(arm, motion.skeleton)
    stout = replace(standard, cap_radius=standard.cap_radius * 1.2, shape="mesh stout")
    write_shape(tmp_path / "stout.json", stout)
    s.body_file = str(tmp_path / "stout.json")
    assert not any("body file" in p for p in operators.check_inputs(bpy.context, s))
    body = operators.registration_inputs(bpy.context, s)["body"]
    assert body.shape == "mesh stout"
    np.testing.assert_allclose(body.cap_radius, stout.cap_radius, rtol=1e-6)
    s.body_shape = "CAPSULES"       # the file is read only when asked for
    np.testing.assert_allclose(operators.registration_inputs(bpy.context, s)["body"].cap_radius,
                               standard.cap_radius)
    (tmp_path / "bad.json").write_text('{"schema": "sportsreg.body/1", "capsules": []}')
    s.body_shape, s.body_file = "FILE", str(tmp_path / "bad.json")
    with pytest.raises(InputError, match="bad.json.*capsules"):
        operators.registration_inputs(bpy.context, s)


def test_camera_object_round_trip(golf):
    from sportsreg.core.camera import Camera
    from sportsreg.sportsreg_addon import operators, results
    col = bpy.data.collections.new("c")
    bpy.context.scene.collection.children.link(col)
    cam = Camera(25.0, 12.0, 90.0, (150.0, 190.0), (320, 240))
    ob = results._camera_object(cam.to_dict(), None, col, "cam")
    back = operators.camera_from_object(ob, (320, 240))
    pts = np.random.default_rng(0).normal(size=(10, 3))
    np.testing.assert_allclose(back.project(pts), cam.project(pts), atol=1e-3)  # float32


def _ortho_camera(name, *, fit="AUTO", shift=(0.0, 0.0), roll_deg=0.0):
    import math
    from mathutils import Euler, Matrix
    data = bpy.data.cameras.new(name)
    data.type, data.ortho_scale, data.sensor_fit = "ORTHO", 4.0, fit
    data.shift_x, data.shift_y = shift
    ob = bpy.data.objects.new(name, data)
    bpy.context.scene.collection.objects.link(ob)
    level = Euler((math.radians(80), 0.0, math.radians(50))).to_matrix().to_4x4()
    # rolled about its own view axis (local z)
    ob.matrix_world = (Matrix.Translation((6.0, -5.0, 2.5)) @ level
                       @ Matrix.Rotation(math.radians(roll_deg), 4, "Z"))
    bpy.context.view_layer.update()
    return ob


@pytest.mark.parametrize("size, fit, shift", [
    ((320, 240), "AUTO", (0.0, 0.0)), ((240, 320), "AUTO", (0.0, 0.0)),
    ((240, 320), "VERTICAL", (0.0, 0.0)), ((320, 240), "VERTICAL", (0.0, 0.0)),
    ((240, 320), "HORIZONTAL", (0.0, 0.0)), ((320, 240), "AUTO", (0.1, 0.0)),
    ((240, 320), "AUTO", (0.1, -0.2)), ((320, 240), "VERTICAL", (-0.1, 0.1))])
def test_camera_object_projects_as_blender_frames_it(clean_scene, addon, size, fit, shift):
    from bpy_extras.object_utils import world_to_camera_view
    from mathutils import Vector
    from sportsreg.sportsreg_addon import operators
    ob = _ortho_camera("cam", fit=fit, shift=shift)
    w, h = size
    render = clean_scene.render
    render.resolution_x, render.resolution_y, render.resolution_percentage = w, h, 100
    pts = np.random.default_rng(0).uniform(-1, 1, (20, 3)) + [0, 0, 1]
    # Blender's view: (0, 0) bottom left to (1, 1) top right; pixel centres at i + 0.5
    ndc = np.array([tuple(world_to_camera_view(clean_scene, ob, Vector(p)))[:2] for p in pts])
    want = np.stack([ndc[:, 0] * w - 0.5, (1 - ndc[:, 1]) * h - 0.5], axis=1)
    assert operators.camera_problems(ob, clean_scene) == []
    got = operators.camera_from_object(ob, size).project(pts)
    assert np.abs(got - want).max() < 0.01


def test_camera_object_roll_and_pixel_aspect_are_problems(clean_scene, addon):
    from sportsreg.sportsreg_addon import operators
    rolled = _ortho_camera("rolled", roll_deg=10.0)
    assert operators.camera_problems(rolled, clean_scene) == [
        "camera 'rolled' is rolled 10.0° about its view axis; core's camera has no roll: "
        "level it"]
    assert operators.camera_problems(_ortho_camera("level", roll_deg=0.3), clean_scene) == []
    clean_scene.render.pixel_aspect_x = 2.0
    problems = operators.camera_problems(_ortho_camera("level2"), clean_scene)
    assert len(problems) == 1 and "pixel aspect is 2:1" in problems[0]


def test_a_camera_object_of_zero_scale_is_a_problem_not_a_traceback(clean_scene, addon):
    """A camera scaled to 0 on an axis gave NaN view axes, passed the roll test
    and raised a ValueError from the camera model inside Register Video."""
    from sportsreg.sportsreg_addon import operators
    flat = _ortho_camera("flat")
    flat.scale = (0.0, 1.0, 1.0)
    bpy.context.view_layer.update()
    assert operators.camera_problems(flat, clean_scene) == [
        "camera 'flat' has a zero or invalid scale: its view cannot be read (apply or reset "
        "its scale, Object > Clear > Scale)"]


def test_stage_3_settings_are_bounded_in_the_panel(clean_scene, addon):
    """Samples of 2**31 - 1 passed the panel and ran out of memory in stage 3 (a
    240 GB array); the panel's limits are core's."""
    from sportsreg.core.candidates import BP_LIMITS
    s = clean_scene.sportsreg
    for name in ("samples", "iterations", "candidates"):
        setattr(s, name, 2 ** 31 - 1)
        assert getattr(s, name) == BP_LIMITS[name]
    s.workers = 2 ** 31 - 1
    assert s.workers == 64


def test_undo_restores_the_file_after_loading_a_result(golf, tmp_path):
    arm, motion, s = golf
    path = tmp_path / "result.json"
    path.write_text(json.dumps(_fake_result(motion)))
    bpy.context.preferences.edit.undo_steps = 32
    window = bpy.context.window_manager.windows[0]
    before = _file_state()
    with bpy.context.temp_override(window=window):
        bpy.ops.ed.undo_push(message="before SportsReg")
        assert bpy.ops.sportsreg.load_result(filepath=str(path)) == {"FINISHED"}
        assert "SportsReg Results" in bpy.data.collections
        assert _file_state() != before
        # the UI pushes the step of an UNDO operator after it finishes; a script
        # call in background Blender does not, so push it as the UI would
        bpy.ops.ed.undo_push(message="Load Result")
        bpy.ops.ed.undo()
    assert "SportsReg Results" not in bpy.data.collections
    assert _file_state() == before


def test_reading_another_action_restores_the_assignment(golf):
    from sportsreg.sportsreg_addon import body_model
    arm, motion, s = golf
    first = arm.animation_data.action
    other = first.copy()
    # move the copy's root by 1 m (along the root bone's z) so the motions differ
    bag = other.layers[0].strips[0].channelbag(other.slots[0])
    fc = bag.fcurves.find('pose.bones["Hips"].location', index=2)
    co = np.empty(2 * len(fc.keyframe_points), np.float32)
    fc.keyframe_points.foreach_get("co", co)
    co[1::2] += 1.0
    fc.keyframe_points.foreach_set("co", co)
    fc.update()
    a = body_model.read_motion(arm, frames=[1, 2])
    b = body_model.read_motion(arm, frames=[1, 2], action=other)
    assert arm.animation_data.action == first
    assert arm.animation_data.action_slot == first.slots[0]
    np.testing.assert_allclose(np.linalg.norm(b.root - a.root, axis=-1), 1.0, atol=1e-5)
    np.testing.assert_allclose(b.rotations, a.rotations, atol=1e-6)


def _park(arm, how):
    """Leave `arm` where Blender stops playing its action -> what undoes that."""
    scene = bpy.context.scene
    if how == "edit":
        bpy.context.view_layer.objects.active = arm
        bpy.ops.object.mode_set(mode="EDIT")
        return lambda: bpy.ops.object.mode_set(mode="OBJECT")
    if how == "disabled":
        arm.hide_viewport = True
        return lambda: setattr(arm, "hide_viewport", False)
    if how == "rest":
        arm.data.pose_position = "REST"
        return lambda: setattr(arm.data, "pose_position", "POSE")
    col = bpy.data.collections.new("parked")
    scene.collection.children.link(col)
    col.objects.link(arm)
    scene.collection.objects.unlink(arm)
    layer = bpy.context.view_layer.layer_collection.children["parked"]
    if how == "collection disabled":
        col.hide_viewport = True
        return lambda: setattr(col, "hide_viewport", False)
    layer.exclude = True
    return lambda: setattr(layer, "exclude", False)


@pytest.mark.parametrize("how, says", [
    ("edit", "is in Edit Mode, where Blender does not play its action"),
    ("rest", "is set to Rest Position, where Blender shows the rest pose at every frame"),
    ("disabled", "is not evaluated by Blender"),
    ("collection disabled", "is not evaluated by Blender"),
    ("excluded", "is not evaluated by Blender")])
def test_a_reference_blender_does_not_play_is_refused_not_read_frozen(golf, how, says):
    """Read there, every frame gave the same pose (0.000 m of motion) and the run
    went ahead on it."""
    from sportsreg.core.errors import InputError
    from sportsreg.sportsreg_addon import blender_io, body_model, operators
    arm, _, s = golf
    moving = body_model.read_motion(arm, frames=[1, 200]).positions()
    assert np.ptp(moving, axis=0).max() > 0.3
    arm.hide_set(True)   # the eye: still evaluated, read as it moves
    np.testing.assert_allclose(body_model.read_motion(arm, frames=[1, 200]).positions(),
                               moving, atol=1e-6)
    arm.hide_set(False)
    undo = _park(arm, how)
    message = f"armature {arm.name!r} {says}"
    with pytest.raises(InputError, match=re.escape(message)):
        body_model.read_motion(arm, frames=[1, 200])
    with pytest.raises(InputError, match=re.escape(message)):
        blender_io.joint_positions(arm, ["Hips"], [1, 200])
    assert any(message in p for p in operators.check_inputs(bpy.context, s))
    undo()
    np.testing.assert_allclose(body_model.read_motion(arm, frames=[1, 200]).positions(),
                               moving, atol=1e-6)


def test_reading_the_motion_keeps_a_pose_the_user_has_not_keyed(golf):
    from sportsreg.sportsreg_addon import blender_io, body_model
    arm, _, _ = golf
    scene = bpy.context.scene
    scene.frame_set(20)
    bone = arm.pose.bones["LeftArm"]
    keyed = tuple(bone.rotation_euler)
    bone.rotation_euler = (1.0, 0.5, 0.2)
    hips = arm.pose.bones["Hips"]   # the one bone that moves by location
    hips.location = (0.01, 0.02, 0.03)
    bpy.context.view_layer.update()
    shown = np.array(arm.pose.bones["LeftArm"].matrix)   # the pose Blender shows
    body_model.read_motion(arm, frames=range(1, 60))
    blender_io.joint_positions(arm, ["Hips"], [1, 2])
    assert scene.frame_current == 20
    bpy.context.view_layer.update()
    np.testing.assert_allclose(np.array(arm.pose.bones["LeftArm"].matrix), shown, atol=1e-6)
    np.testing.assert_allclose(tuple(bone.rotation_euler), (1.0, 0.5, 0.2), atol=1e-7)
    np.testing.assert_allclose(tuple(hips.location), (0.01, 0.02, 0.03), atol=1e-7)
    scene.frame_set(21)   # Blender's own frame change plays the action over it, as ever
    assert not np.allclose(tuple(bone.rotation_euler), (1.0, 0.5, 0.2))
    assert keyed != (1.0, 0.5, 0.2)


def test_settings_a_run_cannot_use_are_named_by_their_labels_before_it_starts(golf):
    """NaN typed into a field passes its limits; it was refused once the run had
    started, under core's names (Smoothness as 'lam'), or ignored (Reference Rate).
    A Joint that is no bone was found only by the run too."""
    from sportsreg.sportsreg_addon import operators
    arm, _, s = golf
    assert operators.check_inputs(bpy.context, s) == []
    s.smoothness = float("nan")
    s.reference_fps = float("nan")
    s.boundary_joint = "RightWrist"
    problems = operators.check_inputs(bpy.context, s)
    assert "Smoothness is nan: type a number" in problems
    assert "Reference Rate is nan: type a number" in problems
    assert any(p.startswith(f"Joint 'RightWrist' is not a bone of armature {arm.name!r}")
               for p in problems)
    with pytest.raises(RuntimeError, match="Reference Rate is nan"):
        bpy.ops.sportsreg.detect_boundaries()
    s.smoothness, s.reference_fps, s.boundary_joint = 0.5, 0.0, "RightHand"
    s.alpha_deg = float("nan")
    with pytest.raises(RuntimeError, match="α is nan: type a number"):
        bpy.ops.sportsreg.detect_boundaries()
    assert not any(m.name.startswith("sportsreg:ref") for m in bpy.context.scene.timeline_markers)
    # stage 4 reads the performer's boundaries by the Joint with markers too
    s.alpha_deg, s.boundary_joint, s.boundaries = 60.0, "RightWrist", "MARKERS"
    assert any(p.startswith("Joint 'RightWrist' is not a bone")
               for p in operators.check_inputs(bpy.context, s))


def _grey_clip(tmp_path):
    """A 12-frame grey 320x240 mp4 loaded as a movie clip."""
    import cv2
    video = tmp_path / "clip.mp4"
    w = cv2.VideoWriter(str(video), cv2.VideoWriter_fourcc(*"mp4v"), 30, (320, 240))
    for _ in range(12):
        w.write(np.full((240, 320, 3), 20, np.uint8))
    w.release()
    return bpy.data.movieclips.load(str(video))


def test_a_background_image_that_is_not_there_is_named_before_the_run(golf, tmp_path):
    from sportsreg.sportsreg_addon import operators
    arm, _, s = golf
    s.clip = _grey_clip(tmp_path)
    s.source = "CLIP"
    before = operators.check_inputs(bpy.context, s)
    s.background = str(tmp_path / "plate.png")
    assert operators.check_inputs(bpy.context, s) == before + [
        f"background image {s.background!r} does not exist: pick the image of the empty "
        "scene, or leave Background empty"]


def test_an_action_that_moves_none_of_the_references_bones_is_refused(golf):
    """A cube's action picked as the Action read as a static reference, and Detect
    Boundaries went ahead on it."""
    from sportsreg.sportsreg_addon import operators
    arm, _, s = golf
    mesh = bpy.data.meshes.new("cube")
    cube = bpy.data.objects.new("Cube", mesh)
    bpy.context.scene.collection.objects.link(cube)
    cube.keyframe_insert("location", frame=1)
    cube.location.x = 1.0
    cube.keyframe_insert("location", frame=10)
    s.reference_action = cube.animation_data.action
    message = (f"action {cube.animation_data.action.name!r} keys none of the bones of "
               f"armature {arm.name!r}")
    assert any(message in p for p in operators.check_inputs(bpy.context, s))
    with pytest.raises(RuntimeError, match=re.escape(message)):
        bpy.ops.sportsreg.detect_boundaries()
    # another rig with no action of its own: the cube's action is not kept for it
    rig = bpy.data.objects.new("rig", bpy.data.armatures.new("rig"))
    bpy.context.scene.collection.objects.link(rig)
    s.reference = rig
    assert s.reference_action is None
    s.reference = arm     # its own action again
    assert s.reference_action == arm.animation_data.action


@pytest.mark.parametrize("unassign", ["action", "animation_data"])
def test_the_action_field_alone_names_the_reference(golf, unassign):
    from sportsreg.sportsreg_addon import operators
    arm, motion, s = golf
    act = arm.animation_data.action
    want = operators.registration_inputs(bpy.context, s)["motion"].positions()
    if unassign == "action":
        arm.animation_data.action = None
    else:
        arm.animation_data_clear()
    s.reference_action = act
    assert operators.check_inputs(bpy.context, s) == []
    got = operators.registration_inputs(bpy.context, s)["motion"]
    np.testing.assert_allclose(got.positions(), want, atol=1e-6)
    assert bpy.ops.sportsreg.detect_boundaries() == {"FINISHED"}
    # what was made to read it is gone again
    if unassign == "action":
        assert arm.animation_data.action is None
    else:
        assert arm.animation_data is None


def test_reference_rate_reads_a_120_fps_take_in_a_30_fps_scene(golf, monkeypatch, tmp_path):
    """Blender's importer keys one BVH frame per scene frame: the take plays 4x slow in a
    30 fps scene unless Reference Rate says 120."""
    from sportsreg import cli
    from sportsreg.core.boundaries import reference_boundaries
    from sportsreg.core.bvh import read_bvh
    from sportsreg.sportsreg_addon import headless, operators
    arm, motion, s = golf
    assert motion.fps == pytest.approx(120.0)
    want = [int(b) for b in reference_boundaries(motion)]
    bpy.context.scene.render.fps = 30

    def detected():
        bpy.ops.sportsreg.detect_boundaries()
        return sorted(m.frame - 1 for m in bpy.context.scene.timeline_markers
                      if m.name.startswith("sportsreg:ref"))

    s.alpha_deg = 60.0
    assert detected() != want  # at the scene's 30 fps the thresholds are off
    s.reference_fps = 120.0
    assert detected() == want
    assert operators.registration_inputs(bpy.context, s)["motion"].fps == pytest.approx(120)
    seen = {}

    def fake_main(argv):
        seen["motion"] = read_bvh(argv[argv.index("--reference") + 1])
        seen["argv"] = list(argv)
        return 0

    monkeypatch.setattr(cli, "main", fake_main)
    assert headless.cli_command(["register", "--reference", "@armature", "--masks",
                                 s.mask_dir, "--fps", "30", "--out", str(tmp_path)]) == 0
    assert seen["motion"].fps == pytest.approx(120.0)
    assert seen["motion"].n_frames == motion.n_frames
    # the motion is written in metres: its unit is said, not guessed from its height
    argv = seen["argv"]
    assert argv[argv.index("--reference-scale") + 1] == "1"
    # and result.json names the armature, not the temporary file it was passed as
    assert argv[argv.index("--reference-source") + 1] == arm.name


def test_a_clip_with_more_frames_than_the_reference_is_refused_before_any_work(golf, tmp_path):
    import cv2
    from sportsreg.core.errors import InputError
    from sportsreg.sportsreg_addon import operators
    arm, motion, s = golf
    masks = tmp_path / "many"
    masks.mkdir()
    for i in range(460):             # the take has 448 frames
        cv2.imwrite(str(masks / f"{i:03d}.png"), np.zeros((48, 64), np.uint8))
    s.mask_dir = str(masks)
    bpy.context.scene.render.fps = 30
    with pytest.raises(InputError, match=r"the clip has 460 frames .* to match to a "
                                         r"reference of 448 frames"):
        operators.registration_inputs(bpy.context, s)
    s.overhang = 0.9                 # most of the clip may lie outside the move
    operators.registration_inputs(bpy.context, s)


def test_reference_much_longer_than_the_clip_is_a_warning(golf, tmp_path, monkeypatch):
    import cv2
    from sportsreg.sportsreg_addon import operators
    arm, motion, s = golf
    masks = tmp_path / "long"
    masks.mkdir()
    for i in range(110):  # 3.7 s at 30 fps, as long as the take at its 120 fps
        cv2.imwrite(str(masks / f"{i:03d}.png"), np.zeros((48, 64), np.uint8))
    s.mask_dir = str(masks)
    bpy.context.scene.render.fps = 30
    warned = operators.registration_inputs(bpy.context, s)["warnings"]
    assert len(warned) == 1
    assert "14.9 s" in warned[0] and "3.7 s" in warned[0] and "Reference Rate" in warned[0]
    s.reference_fps = 120.0
    assert operators.registration_inputs(bpy.context, s)["warnings"] == []
    # the operator says it when it starts and again in its last report
    s.reference_fps = 0.0
    reports = []

    class Op:
        _finish = operators.SPORTSREG_OT_register_video._finish

        def report(self, kind, message):
            reports.append((kind, message))

    monkeypatch.setattr(operators, "run_registration", lambda inputs, progress: {
        "frame_index": np.arange(3)})
    monkeypatch.setattr(operators, "_write_and_apply",
                        lambda *a: ("result.json", {"warnings": []}))
    assert operators.SPORTSREG_OT_register_video.execute(Op(), bpy.context) == {"FINISHED"}
    kinds = [k for k, m in reports if m == warned[0]]
    assert kinds == [{"WARNING"}, {"WARNING"}]
    assert reports.index(({"WARNING"}, warned[0])) == 0


def test_scale_fps_import_reads_whole_frames_up_to_the_last_key(clean_scene, addon,
                                                                 mocap_dir):
    """An import with Scale FPS keys at quarter frames and ends at 112.75."""
    import addon_utils
    from sportsreg.core.bvh import read_bvh
    from sportsreg.sportsreg_addon import body_model
    clean_scene.render.fps = 30
    addon_utils.enable("io_anim_bvh", default_set=False)
    bpy.ops.import_anim.bvh(filepath=str(mocap_dir / TAKE), global_scale=SCALE,
                            frame_start=1, use_fps_scale=True, update_scene_fps=False,
                            update_scene_duration=False)
    arm = next(o for o in bpy.data.objects if o.type == "ARMATURE")
    end = arm.animation_data.action.frame_range[1]
    assert end != int(end)  # the case: a fractional last frame
    got = body_model.read_motion(arm)
    assert got.n_frames == int(end) and got.fps == pytest.approx(30.0)
    core = read_bvh(mocap_dir / TAKE, scale=SCALE)
    # scene frame f is file frame 4 (f - 1); the last one read is a key, not past it
    np.testing.assert_allclose(got.positions()[-1], core.positions()[4 * (int(end) - 1)],
                               atol=1e-3)


def _fake_run(monkeypatch, motion, **sections):
    """A finished run (what run_registration returns), its report written by a stand-in
    for core.report.write_report (the result of :func:`_fake_result`, with `sections`
    added)."""
    from sportsreg.core import report
    result = dict(_fake_result(motion), **sections)

    def write_report(out_dir, reg, **kw):
        os.makedirs(out_dir, exist_ok=True)
        path = os.path.join(out_dir, "result.json")
        with open(path, "w", encoding="utf-8") as f:
            json.dump(result, f)
        return {"result": path}

    monkeypatch.setattr(report, "write_report", write_report)
    return {"registration": None, "video_source": "performer.mp4",
            "frame_index": np.arange(len(result["frames"])), "lost_frames": [],
            "border_frames": [], "video_notes": None}


class _Reports:
    """A stand-in for the operator: records its reports."""

    def __init__(self):
        self.reports = []

    def report(self, kind, message):
        self.reports.append((kind, message))


def test_settings_edited_during_a_run_change_nothing_of_its_result(golf, monkeypatch,
                                                                  tmp_path, mocap_dir):
    from sportsreg.sportsreg_addon import blender_io, operators
    arm, motion, s = golf
    started = s.output_dir
    inputs = operators.registration_inputs(bpy.context, s)
    run = _fake_run(monkeypatch, motion)
    # the user picks another armature (and action) and output folder while it runs
    other = blender_io.import_bvh(mocap_dir / "golf_cmu64_02.bvh", scale=SCALE)
    s.reference, s.output_dir = other, str(tmp_path / "changed")
    s.reference_action = other.animation_data.action
    op = _Reports()
    finish = operators.SPORTSREG_OT_register_video._finish
    assert finish(op, bpy.context, inputs, run) == {"FINISHED"}
    assert os.path.isfile(os.path.join(started, "result.json"))
    assert not os.path.exists(tmp_path / "changed")
    col = bpy.data.collections["SportsReg Results"]
    assert {ob.name for ob in col.objects} >= {f"{arm.name} performer",
                                               f"{arm.name} expert ghost"}
    # the Reference cleared, then the armature deleted: an error naming both, no traceback
    s.reference = None
    assert finish(op, bpy.context, inputs, run) == {"FINISHED"}
    name = arm.name
    bpy.data.objects.remove(arm)
    assert finish(op, bpy.context, inputs, run) == {"CANCELLED"}
    kind, message = op.reports[-1]
    assert kind == {"ERROR"} and f"armature {name!r} was deleted" in message
    assert started in message and "result.json" in message


def test_a_run_finished_in_another_scene_is_not_applied_there(golf, monkeypatch):
    """The user switched scenes during the run: the result went to the scene shown."""
    from sportsreg.sportsreg_addon import operators
    arm, motion, s = golf
    scene = bpy.context.scene
    inputs = operators.registration_inputs(bpy.context, s)
    run = _fake_run(monkeypatch, motion)
    window = bpy.context.window_manager.windows[0]
    other = bpy.data.scenes.new("Other")
    other.collection.objects.link(arm)   # the reference plays there too
    window.scene = other
    try:
        op = _Reports()
        with bpy.context.temp_override(window=window, scene=other):
            assert operators.SPORTSREG_OT_register_video._finish(
                op, bpy.context, inputs, run) == {"CANCELLED"}
    finally:
        window.scene = scene
    kind, message = op.reports[-1]
    assert kind == {"ERROR"} and f"started in scene {scene.name!r}" in message
    assert "'Other' is shown now" in message and "result.json" in message
    assert "SportsReg Results" not in bpy.data.collections
    assert os.path.isfile(os.path.join(s.output_dir, "result.json"))


def test_a_run_writes_beside_a_users_file_of_a_result_files_name(golf, monkeypatch):
    """An errors.png of the user's in the output folder, with no result there, was
    replaced by the run's."""
    from sportsreg.sportsreg_addon import operators
    arm, motion, s = golf
    inputs = operators.registration_inputs(bpy.context, s)
    run = _fake_run(monkeypatch, motion)
    out = Path(s.output_dir)
    out.mkdir(parents=True)
    (out / "errors.png").write_bytes(b"the user's")
    op = _Reports()
    assert operators.SPORTSREG_OT_register_video._finish(op, bpy.context, inputs,
                                                        run) == {"FINISHED"}
    assert op.reports[-1][1].endswith(str(out / "run-2" / "result.json"))
    assert (out / "errors.png").read_bytes() == b"the user's"


def test_a_second_run_writes_beside_the_first_never_over_it(golf, monkeypatch):
    from sportsreg.sportsreg_addon import operators
    arm, motion, s = golf
    inputs = operators.registration_inputs(bpy.context, s)
    run = _fake_run(monkeypatch, motion)
    out = Path(s.output_dir)
    op = _Reports()
    finish = operators.SPORTSREG_OT_register_video._finish
    paths = []
    for k in range(3):
        assert finish(op, bpy.context, inputs, run) == {"FINISHED"}
        paths.append(op.reports[-1][1].rsplit(": ", 1)[1])  # the report ends with the path
    assert paths == [str(out / "result.json"), str(out / "run-2" / "result.json"),
                     str(out / "run-3" / "result.json")]
    # each collection points at its own file
    sources = [bpy.data.collections[n]["sportsreg_source"] for n in
               ("SportsReg Results", "SportsReg Results.001", "SportsReg Results.002")]
    assert sources == paths and s.result_path == paths[-1]


def test_a_free_order_run_shows_the_segments_performed(golf, monkeypatch):
    from sportsreg.sportsreg_addon import operators
    arm, motion, s = golf
    s.free_order = True
    inputs = operators.registration_inputs(bpy.context, s)
    assert inputs["config"]["free_order"] is True
    run = _fake_run(monkeypatch, motion, segments={
        "reference": [0, 20, 40, 60], "order": [0, 2], "starts": [0, 6], "skipped": [1],
        "repeated": [], "in_order": False})
    finish = operators.SPORTSREG_OT_register_video._finish
    assert finish(_Reports(), bpy.context, inputs, run) == {"FINISHED"}
    assert s.order_text == "segments performed: 1 3 (skipped 2)"


def test_mark_segments_puts_the_last_results_boundaries_on_the_timeline(golf, tmp_path):
    arm, motion, s = golf
    markers = bpy.context.scene.timeline_markers
    markers.new("mine", frame=5)
    path = tmp_path / "result.json"
    path.write_text(json.dumps(_fake_result(motion)))
    assert not bpy.ops.sportsreg.mark_segments.poll()  # no result yet
    assert bpy.ops.sportsreg.load_result(filepath=str(path)) == {"FINISHED"}
    assert [m.name for m in markers] == ["mine"]  # loading adds none
    for _ in range(2):  # the second time replaces its own, keeps the user's
        assert bpy.ops.sportsreg.mark_segments() == {"FINISHED"}
        assert sorted((m.name, m.frame) for m in markers) == [
            ("mine", 5), ("sportsreg:seg 0", 1), ("sportsreg:seg 1", 8),
            ("sportsreg:seg 2", 20)]
    assert s.result_collection == bpy.data.collections["SportsReg Results"]


def test_an_unusable_output_folder_is_an_input_problem(golf, tmp_path):
    from sportsreg.sportsreg_addon import operators
    arm, motion, s = golf
    afile = tmp_path / "a_file"
    afile.write_text("")
    s.output_dir = str(afile / "out")
    problems = operators.check_inputs(bpy.context, s)
    assert len(problems) == 1 and str(afile / "out") in problems[0]
    with pytest.raises(RuntimeError, match="cannot make the folder"):
        bpy.ops.sportsreg.register_video()
    # a usable folder that is missing passes, and checking it leaves no trace
    s.output_dir = str(tmp_path / "new" / "out")
    assert operators.check_inputs(bpy.context, s) == []
    assert not (tmp_path / "new").exists()


def test_an_output_folder_lost_during_the_run_is_a_reported_error(golf, tmp_path):
    from sportsreg.sportsreg_addon import operators
    arm, motion, s = golf
    inputs = operators.registration_inputs(bpy.context, s)
    Path(s.output_dir).write_text("")  # a file where the folder was to be
    op = _Reports()
    run = {"registration": None, "video_source": "", "frame_index": np.arange(3),
           "lost_frames": [], "border_frames": [], "video_notes": None}
    finish = operators.SPORTSREG_OT_register_video._finish
    assert finish(op, bpy.context, inputs, run) == {"CANCELLED"}
    kind, message = op.reports[-1]
    assert kind == {"ERROR"} and message.startswith(s.output_dir)
    assert "cannot write the result" in message


def test_an_armature_not_in_metres_is_an_input_problem(clean_scene, addon, mocap_dir):
    """Blender's BVH importer scales by 1.0 by default: a CMU skeleton ~30 m tall."""
    from sportsreg.sportsreg_addon import blender_io, operators
    arm = blender_io.import_bvh(mocap_dir / TAKE, scale=1.0)
    s = clean_scene.sportsreg
    s.reference = arm
    problems = [p for p in operators.check_inputs(bpy.context, s) if "tall" in p]
    assert len(problems) == 1 and repr(arm.name) in problems[0]
    assert " m tall" in problems[0] and "0.056444" in problems[0]
    height = float(problems[0].split(" is ")[1].split(" m tall")[0])
    assert 21 < height < 41  # CMU units
    with pytest.raises(RuntimeError, match="m tall"):
        bpy.ops.sportsreg.detect_boundaries()
    assert not [m for m in clean_scene.timeline_markers]
    arm.scale = (SCALE,) * 3  # in metres in world space: fine
    bpy.context.view_layer.update()
    assert not [p for p in operators.check_inputs(bpy.context, s) if "tall" in p]


def test_a_skeleton_without_a_part_map_is_worded_for_the_panel(golf):
    from sportsreg.core.errors import InputError
    from sportsreg.sportsreg_addon import operators
    arm, motion, s = golf
    # no bundled part map fits now (RightHand, the default Joint, would be named as that)
    arm.data.bones["LeftHand"].name = "lhand"
    with pytest.raises(InputError) as e:
        operators.registration_inputs(bpy.context, s)
    message = str(e.value)
    assert f"armature {arm.name!r} is not a mocap skeleton" in message
    assert "lacks LeftHand" in message and "part map file" not in message


def test_markers_mode_without_markers_is_an_input_problem(golf):
    from sportsreg.core.errors import InputError
    from sportsreg.sportsreg_addon import operators
    arm, motion, s = golf
    s.boundaries = "MARKERS"
    bpy.context.scene.timeline_markers.new("mine", frame=3)
    assert operators.check_inputs(bpy.context, s) == [
        "no 'sportsreg:ref' markers: run Detect Boundaries or choose Boundaries > Detect"]
    bpy.ops.sportsreg.detect_boundaries()
    assert operators.check_inputs(bpy.context, s) == []
    # a marker outside the take is named by its own name and scene frame
    bpy.context.scene.timeline_markers.new("sportsreg:ref early", frame=-50)
    with pytest.raises(InputError, match=r"marker 'sportsreg:ref early' is at scene frame "
                                         r"-50, outside the reference's frames 1\.\.448"):
        operators.registration_inputs(bpy.context, s)
    # a name the user gave by hand counts, and Detect Boundaries replaces it with the rest
    markers = bpy.context.scene.timeline_markers
    markers.remove(markers["sportsreg:ref early"])
    markers.new("sportsreg:ref1", frame=11)
    # the user's notes whose names merely start so are neither read nor removed
    markers.new("sportsreg:reference notes", frame=-40)
    markers.new("sportsreg:refine here", frame=30)
    boundaries = operators.registration_inputs(bpy.context, s)["config"]["reference_boundaries"]
    assert 10 in boundaries and 29 not in boundaries
    bpy.ops.sportsreg.detect_boundaries()
    assert "sportsreg:ref1" not in markers and "mine" in markers
    assert "sportsreg:reference notes" in markers and "sportsreg:refine here" in markers


class _Layout:
    """Records what a panel's draw() asks for, to check the names exist."""

    def __init__(self, calls):
        self.calls = calls

    def __getattr__(self, name):
        if name in ("row", "column", "box", "split"):
            return lambda *a, **k: _Layout(self.calls)
        return self._record(name)

    def __setattr__(self, name, value):
        if name != "calls":           # a layout's enabled / active, recorded as set
            self.calls.append(("set", (name, value), {}))
        object.__setattr__(self, name, value)

    def _record(self, name):
        def call(*args, **kw):
            self.calls.append((name, args, kw))
            return _Layout(self.calls)
        return call


def test_panels_draw_existing_settings_and_operators(golf):
    from sportsreg.sportsreg_addon import panels
    arm, motion, s = golf
    calls = []
    for source, camera in (("CLIP", "OBJECT"), ("MASKS", "ESTIMATE")):
        s.source, s.camera_mode = source, camera
        for cls in panels.classes:
            if hasattr(cls, "draw") and issubclass(cls, bpy.types.Panel):
                cls.draw(type("P", (), {"layout": _Layout(calls)})(), bpy.context)
    props = {a[1] for n, a, k in calls if n == "prop"}
    ops = {a[0] for n, a, k in calls if n == "operator"}
    assert "sportsreg.mark_segments" in ops and "reference_fps" in props
    assert {"reference", "clip", "mask_dir", "camera", "samples", "seed"} <= props
    for p in props:
        assert p in s.bl_rna.properties, p
    for op in ops:
        group, name = op.split(".")
        assert hasattr(getattr(bpy.ops, group), name) and \
            getattr(getattr(bpy.ops, group), name).get_rna_type(), op


def test_background_is_drawn_only_for_a_movie_clip(golf):
    from sportsreg.sportsreg_addon import panels
    arm, motion, s = golf
    drawn = {}
    for source in ("CLIP", "MASKS"):
        s.source = source
        calls = []
        panels.SPORTSREG_PT_register.draw(type("P", (), {"layout": _Layout(calls)})(),
                                          bpy.context)
        drawn[source] = {a[1] for n, a, k in calls if n == "prop"}
    assert "background" in drawn["CLIP"] and "background" not in drawn["MASKS"]
    assert "mask_dir" in drawn["MASKS"]


def test_segment_order_is_drawn_beside_registration_and_only_when_found(golf):
    from sportsreg.sportsreg_addon import panels
    arm, motion, s = golf

    def drawn(panel):
        calls = []
        panel.draw(type("P", (), {"layout": _Layout(calls)})(), bpy.context)
        return calls

    assert ("prop", (s, "free_order"), {}) in drawn(panels.SPORTSREG_PT_register)
    assert ("prop", (s, "jump_weight"), {}) in drawn(panels.SPORTSREG_PT_advanced)
    assert ("prop", (s, "max_jump"), {}) in drawn(panels.SPORTSREG_PT_advanced)
    # the free-order weights are greyed while Free Order is off
    for free in (False, True):
        s.free_order = free
        calls = drawn(panels.SPORTSREG_PT_advanced)
        at = calls.index(("prop", (s, "jump_weight"), {}))
        active = [a[1] for n, a, _ in calls[:at] if n == "set" and a[0] == "active"]
        assert active and active[-1] is free
    s.free_order = False
    s.results.add().name = "torso"
    labels = [k.get("text") for n, a, k in drawn(panels.SPORTSREG_PT_results) if n == "label"]
    assert labels and not any("segments" in t for t in labels)
    s.order_text = "segments performed: 1 3 (skipped 2)"
    labels = [k.get("text") for n, a, k in drawn(panels.SPORTSREG_PT_results) if n == "label"]
    assert s.order_text in labels


def test_export_overlay_operator(golf, tmp_path):
    import cv2
    arm, motion, s = golf
    s.clip = _grey_clip(tmp_path)
    s.source = "CLIP"
    path = tmp_path / "result.json"
    path.write_text(json.dumps(_fake_result(motion)))
    assert bpy.ops.sportsreg.load_result(filepath=str(path)) == {"FINISHED"}
    cam = bpy.data.objects["SportsReg Camera"]
    assert cam.data.type == "ORTHO" and cam.data.background_images[0].clip == s.clip
    out = tmp_path / "overlay.mp4"
    assert bpy.ops.sportsreg.export_overlay(filepath=str(out)) == {"FINISHED"}
    cap = cv2.VideoCapture(str(out))
    assert int(cap.get(cv2.CAP_PROP_FRAME_COUNT)) == 12
    cap.release()


def test_registration_inputs_take_an_orthographic_camera_object(golf):
    from sportsreg.core.camera import Camera
    from sportsreg.sportsreg_addon import operators, results
    arm, motion, s = golf
    cam = Camera(-30.0, 8.0, 40.0, (30.0, 40.0), (64, 48))
    ob = results._camera_object(cam.to_dict(), None, bpy.context.scene.collection, "ortho")
    s.camera_mode, s.camera = "OBJECT", ob
    inputs = operators.registration_inputs(bpy.context, s)
    got = inputs["camera"]
    assert got.size == (64, 48)  # from the mask images
    assert got.azimuth == pytest.approx(-30.0, abs=1e-3)
    assert got.elevation == pytest.approx(8.0, abs=1e-3)
    assert got.scale == pytest.approx(40.0, rel=1e-5)


def test_a_camera_object_over_an_output_of_another_shape_is_a_problem(golf):
    """A camera object frames the scene's output, with the clip stretched into it: with a
    16:9 output over 4:3 frames its view of the frames was read a third off vertically."""
    from sportsreg.core.camera import Camera
    from sportsreg.sportsreg_addon import operators, results
    arm, motion, s = golf
    cam = Camera(-30.0, 8.0, 40.0, (30.0, 40.0), (64, 48))
    s.camera_mode = "OBJECT"
    s.camera = results._camera_object(cam.to_dict(), None, bpy.context.scene.collection, "o")
    assert not [p for p in operators.check_inputs(bpy.context, s) if "output" in p]
    render = bpy.context.scene.render
    render.resolution_x, render.resolution_y = 1920, 1080
    problems = [p for p in operators.check_inputs(bpy.context, s) if "output" in p]
    assert problems == ["the scene's output is 1920x1080 and the masks 64x48: a camera "
                        "object frames the output, so its view of frames of another shape "
                        "cannot be read; set Output > Format > Resolution to 64x48 (or its "
                        "shape)"]
    render.resolution_x, render.resolution_y = 128, 96     # the shape is what counts
    assert not [p for p in operators.check_inputs(bpy.context, s) if "output" in p]
    s.camera_mode = "ESTIMATE"     # no object: any output
    render.resolution_x, render.resolution_y = 1920, 1080
    assert not [p for p in operators.check_inputs(bpy.context, s) if "output" in p]


def test_register_video_end_to_end_with_core(golf, monkeypatch):
    """The real pipeline (fast preset) on silhouettes of the reference itself."""
    from sportsreg.core import report
    from sportsreg.sportsreg_addon import blender_io, operators, results
    arm, motion, s = golf
    picked = np.arange(0, 72, 12)
    cam = silhouettes(motion, Path(s.mask_dir), picked)
    s.preset, s.open_ends, s.camera_mode = "FAST", True, "OBJECT"
    s.camera = results._camera_object(cam.to_dict(), None, bpy.context.scene.collection,
                                      "video camera")
    s.criteria = "taichi"   # a bundled one, by name
    bpy.context.scene.render.fps = 10
    seen, stages = {}, []
    real = operators.run_registration

    def spy(inputs, progress):
        seen.update(inputs)
        return real(inputs, lambda stage, *a: stages.append(stage))

    monkeypatch.setattr(operators, "run_registration", spy)
    assert bpy.ops.sportsreg.register_video() == {"FINISHED"}
    assert seen["motion"].n_frames == motion.n_frames and seen["masks"] == s.mask_dir
    assert seen["fps"] == 10 and seen["config"]["preset"] == "fast"
    assert {"stage2", "stage3", "stage4"} <= set(stages)
    path = Path(s.output_dir) / "result.json"
    assert s.result_path == str(path)
    assert (Path(s.output_dir) / "errors.csv").is_file()
    data = report.load_result(path)
    assert len(data["frames"]) == len(picked) and data["joints"] == list(motion.skeleton.names)
    assert data["run"]["config"]["preset"] == "fast" and data["run"]["config"]["open_end"]
    domain = data["summary"]["domain"]
    assert s.domain_name == domain["name"] and domain["name"].startswith("Taichi")
    assert s.domain_error_deg == pytest.approx(domain["mean_error_deg"], abs=1e-4)
    assert domain["mean_error_deg"] == pytest.approx(
        np.mean([f["domain_error_deg"] for f in data["frames"]]))
    # the domain error keyed per frame on the performer, beside the total error
    perf_ob = next(ob for ob in bpy.data.collections["SportsReg Results"].objects
                   if ob.name.endswith("performer"))
    keyed = []
    for k in range(len(picked)):
        bpy.context.scene.frame_set(bpy.context.scene.frame_start + k)
        keyed.append(perf_ob[results.DOMAIN_PROP])
    np.testing.assert_allclose(keyed, [f["domain_error_deg"] for f in data["frames"]],
                               atol=1e-4)
    c = [f["reference_frame"] for f in data["frames"]]
    assert all(b >= a for a, b in zip(c, c[1:]))  # C is monotone
    perf = bpy.data.collections["SportsReg Results"].objects
    perf = next(ob for ob in perf if ob.name.endswith("performer"))
    pos = np.array([[f["positions"][n] for n in motion.skeleton.names] for f in data["frames"]])
    heads = blender_io.joint_positions(perf, motion.skeleton.names,
                                       np.arange(len(picked)) + bpy.context.scene.frame_start)
    assert np.abs(heads - pos).max() < 1e-3
    ghost = next(ob for ob in bpy.data.collections["SportsReg Results"].objects
                 if ob.name.endswith("ghost"))
    ref = np.array([[f["reference_positions"][n] for n in motion.skeleton.names]
                    for f in data["frames"]])
    heads = blender_io.joint_positions(ghost, motion.skeleton.names,
                                       np.arange(len(picked)) + bpy.context.scene.frame_start)
    assert np.abs(heads - ref).max() < 1e-3


def _swing_movie(tmp_path):
    """tmp_path/truth's silhouettes as an MJPG movie over a plate (written as plate.png)."""
    import cv2
    plate = np.full((120, 160, 3), 60, np.uint8)
    plate[:, :, 1] = np.linspace(40, 120, 160).astype(np.uint8)  # some texture
    cv2.imwrite(str(tmp_path / "plate.png"), plate)
    video = tmp_path / "swing.avi"
    w = cv2.VideoWriter(str(video), cv2.VideoWriter_fourcc(*"MJPG"), 10, (160, 120))
    for f in sorted((tmp_path / "truth").iterdir()):
        m = cv2.imread(str(f), cv2.IMREAD_GRAYSCALE) > 127
        frame = plate.copy()
        frame[m] = (200, 170, 150)
        w.write(frame)
    w.release()
    return video


def test_register_video_from_a_movie_clip_with_an_estimated_camera(golf, tmp_path):
    """Movie clip -> core segmentation against the plate -> camera fit -> pipeline."""
    from sportsreg.core import report
    arm, motion, s = golf
    cam = silhouettes(motion, tmp_path / "truth", np.arange(0, 72, 12))
    video = _swing_movie(tmp_path)
    s.source = "CLIP"
    s.clip = bpy.data.movieclips.load(str(video))
    s.background = str(tmp_path / "plate.png")
    s.preset, s.open_ends, s.camera_mode = "FAST", True, "ESTIMATE"
    bpy.context.scene.render.fps = 10
    assert bpy.ops.sportsreg.register_video() == {"FINISHED"}
    data = report.load_result(Path(s.output_dir) / "result.json")
    assert len(data["frames"]) == 6 and data["video"]["source"] == str(video)
    assert abs(data["camera"]["azimuth_deg"] - cam.azimuth) < 10.0
    assert data["camera"]["scale_px_per_m"] == pytest.approx(cam.scale, rel=0.15)
    camera = bpy.data.objects["SportsReg Camera"]
    assert camera.data.background_images[0].clip == s.clip


def test_a_large_movie_clip_is_registered_shrunk_as_the_command_line_does(golf, tmp_path,
                                                                         monkeypatch):
    """The clip at twice its size (each pixel doubled), with the camera object and the
    plate at that size: shrunk to the working size, the same registration as the clip's."""
    import cv2
    from sportsreg.core import video as core_video
    from sportsreg.sportsreg_addon import operators, props, results
    arm, motion, s = golf
    cam = silhouettes(motion, tmp_path / "truth", np.arange(0, 72, 12))
    small = _swing_movie(tmp_path)
    big = tmp_path / "big"
    big.mkdir()
    frames = [cv2.resize(f, (320, 240), interpolation=cv2.INTER_NEAREST)
              for f in core_video.open_video(small)]
    core_video.write_video(big / "swing.avi", frames, 10.0, fourcc="FFV1")
    cv2.imwrite(str(big / "plate.png"), cv2.resize(cv2.imread(str(tmp_path / "plate.png")),
                                                   (320, 240), interpolation=cv2.INTER_NEAREST))
    monkeypatch.setattr(core_video, "WORK_SHORT_SIDE", 120)
    s.source, s.preset, s.open_ends, s.camera_mode = "CLIP", "FAST", True, "OBJECT"
    bpy.context.scene.render.fps = 10
    regs = []
    for video, plate, c in ((small, tmp_path / "plate.png", cam),
                            (big / "swing.avi", big / "plate.png", cam.scaled(2.0))):
        s.clip = bpy.data.movieclips.load(str(video))
        s.background = str(plate)
        s.camera = results._camera_object(c.to_dict(), None, bpy.context.scene.collection,
                                          "video camera")
        inputs = operators.registration_inputs(bpy.context, s)
        assert inputs["camera"].size == tuple(s.clip.size)
        regs.append(operators.run_registration(inputs, lambda *a: None)["registration"])
    a, b = regs
    assert b.camera.size == (160, 120)
    for key in ("azimuth", "elevation", "scale", "offset"):
        np.testing.assert_allclose(getattr(b.camera, key), getattr(a.camera, key), atol=1e-4)
    np.testing.assert_array_equal(b.C, a.C)
    np.testing.assert_allclose(b.error_deg, a.error_deg, atol=1e-6)


def test_blender_shows_a_movie_clip_by_its_rotation_metadata_as_core_reads_it(tmp_path):
    """What makes the result's camera background right for a phone clip: Blender turns a
    clip by its track matrix as core.video does, so only the user's Rotate needs telling."""
    from sportsreg.core.video import open_video
    from tests.core.test_video import _grey_frames, _patch_rotation, _write_cv2
    phone = _patch_rotation(_write_cv2(tmp_path / "clip.mp4", _grey_frames()),
                            tmp_path / "phone.mp4", 90)
    core = next(iter(open_video(phone)))
    clip = bpy.data.movieclips.load(str(phone))
    assert tuple(clip.size) == core.shape[1::-1] != tuple(open_video(phone, auto_rotate=False)
                                                          .size)
    image = bpy.data.images.load(str(phone))  # the same decoder, whose pixels bpy gives
    px = np.array(image.pixels[:]).reshape(image.size[1], image.size[0], 4)[::-1, :, :3]
    assert np.abs(px * 255 - core).mean() < 8   # the same picture, bottom row first in bpy


def test_a_clip_shot_turned_is_named_and_rotate_turns_it_back(golf, tmp_path):
    """The clip and its plate stored a quarter turn anticlockwise, with no metadata: refused
    with the way out named; with Rotate 90° the registration is the upright clip's, the
    result says so, and its camera has no background (Blender shows the clip unturned)."""
    import cv2
    from sportsreg.core import video as core_video
    from sportsreg.core.errors import InputError
    from sportsreg.sportsreg_addon import operators, results
    from sportsreg.core import report
    arm, motion, s = golf
    silhouettes(motion, tmp_path / "truth", np.arange(0, 72, 12))
    upright = _swing_movie(tmp_path)
    side = tmp_path / "side"
    side.mkdir()
    core_video.write_video(side / "swing.avi", [np.rot90(f) for f in
                                                core_video.open_video(upright)], 10.0,
                           fourcc="FFV1")
    cv2.imwrite(str(side / "plate.png"), np.rot90(cv2.imread(str(tmp_path / "plate.png"))))
    s.source, s.preset, s.open_ends, s.camera_mode = "CLIP", "FAST", True, "ESTIMATE"
    bpy.context.scene.render.fps = 10
    runs = {}
    for name, video, plate, rotate in (("upright", upright, tmp_path / "plate.png", "0"),
                                       ("side", side / "swing.avi", side / "plate.png", "0"),
                                       ("turned", side / "swing.avi", side / "plate.png", "90")):
        s.clip = bpy.data.movieclips.load(str(video))
        s.background, s.rotate = str(plate), rotate
        inputs = operators.registration_inputs(bpy.context, s)
        try:
            runs[name] = operators.run_registration(inputs, lambda *a: None)
        except InputError as e:
            runs[name] = str(e)
    assert "lies on their side in 6 of the 6 frames" in runs["side"]
    assert "the add-on's Rotate" in runs["side"]
    a, b = runs["upright"]["registration"], runs["turned"]["registration"]
    assert b.camera.size == a.camera.size == (160, 120)
    for key in ("azimuth", "elevation", "scale", "offset"):
        np.testing.assert_allclose(getattr(b.camera, key), getattr(a.camera, key), atol=1e-4)
    np.testing.assert_array_equal(b.C, a.C)
    np.testing.assert_allclose(b.error_deg, a.error_deg, atol=1e-6)
    assert runs["turned"]["video_notes"]["rotate"] == 90
    # through the operator: result.json records the turn, the camera shows no sideways clip
    assert bpy.ops.sportsreg.register_video() == {"FINISHED"}
    data = report.load_result(Path(s.output_dir) / "result.json")
    assert data["video"]["rotate"] == 90
    camera = bpy.data.objects["SportsReg Camera"]
    assert len(camera.data.background_images) == 0
    # a camera object sees the clip as stored: refused with Rotate, by name
    s.camera_mode = "OBJECT"
    s.camera = results._camera_object(a.camera.to_dict(), None, bpy.context.scene.collection,
                                      "video camera")
    assert any("Rotate 90° with a camera object" in p
               for p in operators.check_inputs(bpy.context, s))
    s.rotate = "0"
    assert not any("Rotate" in p for p in operators.check_inputs(bpy.context, s))
    # masks of the turned clip are turned alike, and the turn is recorded
    turned = tmp_path / "turned_masks"
    turned.mkdir()
    for f in sorted((tmp_path / "truth").iterdir()):
        cv2.imwrite(str(turned / f.name), np.rot90(cv2.imread(str(f), cv2.IMREAD_GRAYSCALE)))
    s.source, s.camera_mode, s.mask_dir, s.rotate = "MASKS", "ESTIMATE", str(turned), "90"
    m = operators.run_registration(operators.registration_inputs(bpy.context, s),
                                   lambda *a: None)
    s.mask_dir, s.rotate = str(tmp_path / "truth"), "0"
    u = operators.run_registration(operators.registration_inputs(bpy.context, s),
                                   lambda *a: None)
    assert m["video_notes"] == {"rotate": 90} and u["video_notes"] is None
    np.testing.assert_array_equal(m["registration"].C, u["registration"].C)


def _spy_progress(monkeypatch):
    """Record what the next run_registration is given and reports -> (inputs, events):
    filled in as it runs; events are (stage, done / total)."""
    from sportsreg.sportsreg_addon import operators
    real, events = operators.run_registration, [None, []]

    def spy(inputs, progress):
        events[0] = inputs

        def seen(stage, done=0.0, total=1.0):
            events[1].append((stage, float(done) / max(float(total), 1e-12)))
            return progress(stage, done, total)
        return real(inputs, seen)

    monkeypatch.setattr(operators, "run_registration", spy)
    return events


def _assert_progress_covers_the_run(steps, reported):
    """RunProgress over `steps`, fed what a run reported: it never goes back, passes
    every planned step in order and ends full."""
    from sportsreg.sportsreg_addon import operators
    bar = operators.RunProgress(steps)
    fractions, visited = [], []
    for stage, fraction in reported:
        fractions.append(bar.update(stage, fraction).fraction)
        if not visited or visited[-1] != bar._step:
            visited.append(bar._step)
    assert visited == list(range(len(steps))), (visited, reported)
    assert np.all(np.diff(fractions) >= 0) and fractions[-1] == pytest.approx(1.0)


def test_the_progress_bar_counts_a_stage_run_again_as_the_next_step():
    """With the camera given and no plate the clip is segmented three times in a row:
    each count that starts again is the next segmentation, not the same one."""
    from sportsreg.sportsreg_addon import operators
    steps = [("segment", 1.0)] * 3 + [("stage2", 1.0), ("stage3", 4.0), ("stage4", 1.0)]
    bar = operators.RunProgress(steps)
    seen = [bar.update(st, f).fraction for st, f in
            [("segment", 0.0), ("segment", 1.0), ("segment", 0.1), ("segment", 1.0),
             ("segment", 0.0), ("segment", 0.5)]]
    np.testing.assert_allclose(seen, np.array([0.0, 1.0, 1.1, 2.0, 2.0, 2.5]) / 9)
    # a stage not planned next (or at all) leaves the bar where it is
    assert bar.update("camera", 1.0).fraction == pytest.approx(2.5 / 9)
    assert bar.update("stage3", 0.5).fraction == pytest.approx(6.0 / 9)
    assert bar.update("stage2", 1.0).fraction == pytest.approx(6.0 / 9)  # never back
    assert bar.update("stage4", 1.0).fraction == pytest.approx(1.0)


def test_stage_3_takes_the_bar_by_its_samples_and_iterations(golf):
    from sportsreg.sportsreg_addon import operators
    arm, motion, s = golf
    s.camera_mode = "ESTIMATE"
    weights = {}
    for preset in ("FAST", "PAPER"):
        s.preset = preset
        steps = operators.run_steps(operators.registration_inputs(bpy.context, s))
        assert [st for st, _ in steps] == ["camera", "stage2", "stage3", "stage4"]
        weights[preset] = dict(steps)["stage3"]
    # measured: the paper's settings took about 4 times as long as the fast preset's
    assert 3.5 < weights["PAPER"] / weights["FAST"] < 4.5


def test_register_video_without_a_plate_fits_the_camera_to_the_final_masks(golf, tmp_path,
                                                                          camera_spies,
                                                                          monkeypatch):
    """No plate: the clip's own background, its prior drawn with the last camera fit, the
    registration run under the camera fitted to the final masks (core.clip)."""
    from sportsreg.core import report
    from sportsreg.sportsreg_addon import operators
    arm, motion, s = golf
    # the whole swing: without a plate the clip's own background needs the motion
    silhouettes(motion, tmp_path / "truth", np.linspace(0, motion.n_frames - 1, 16).astype(int))
    video = _swing_movie(tmp_path)
    seen, fitted = camera_spies
    s.source = "CLIP"
    s.clip = bpy.data.movieclips.load(str(video))
    s.background = ""
    s.preset, s.open_ends, s.camera_mode = "FAST", True, "ESTIMATE"
    bpy.context.scene.render.fps = 10
    events = _spy_progress(monkeypatch)
    assert bpy.ops.sportsreg.register_video() == {"FINISHED"}
    # a fit on the first segmentation, then one after each of the two rounds with a prior
    assert len(fitted) == 3 and seen == [f.camera for f in fitted[:2]]
    # the progress bar goes once over the whole run, three segmentations and fits
    inputs, reported = events
    steps = operators.run_steps(inputs)
    assert [st for st, _ in steps] == ["segment", "camera"] * 3 + ["stage2", "stage3", "stage4"]
    _assert_progress_covers_the_run(steps, reported)
    data = report.load_result(Path(s.output_dir) / "result.json")
    assert data["camera"]["azimuth_deg"] == pytest.approx(fitted[2].camera.azimuth)
    assert data["camera"]["elevation_deg"] == pytest.approx(fitted[2].camera.elevation)


def test_headless_reference_bvh_is_imported_even_with_a_panel_reference(golf, tmp_path,
                                                                       monkeypatch):
    """The panel's Reference stood in for --armature whenever it was set, so a
    --reference BVH's result was keyed onto that other armature."""
    from sportsreg import cli
    from sportsreg.sportsreg_addon import headless
    arm, motion, s = golf      # the panel's Reference is set
    result = _fake_result(motion)
    out = tmp_path / "o"

    def fake_main(argv):   # the registration, as its result.json
        out.mkdir()
        (out / "result.json").write_text(json.dumps(result))
        return 0

    imported = []

    def fake_import(path, data, **kw):
        imported.append(path)
        return arm

    monkeypatch.setattr(cli, "main", fake_main)
    monkeypatch.setattr(headless, "import_reference", fake_import)
    rc = headless.cli_command(["--blend", str(tmp_path / "r.blend"), "register", "--reference",
                               "expert.bvh", "--masks", str(tmp_path), "--fps", "30",
                               "--out", str(out)])
    assert rc == 0 and imported == ["expert.bvh"]


def test_headless_register_takes_a_negative_offset_and_applies_the_result(golf, tmp_path,
                                                                          monkeypatch):
    """`--offset -20,30` passed the command line but not the headless command's own
    parse of it, which then ran the registration and exited 0 without applying the
    result or saving the .blend."""
    from sportsreg import cli
    from sportsreg.sportsreg_addon import headless
    arm, motion, s = golf
    result = _fake_result(motion)
    out = tmp_path / "o"
    argv = ["register", "--reference", "expert.bvh", "--masks", str(tmp_path), "--fps", "30",
            "--offset", "-20,30", "--out", str(out)]
    assert headless.register_args(argv).offset == "-20,30"
    assert headless.find_result_path(argv) == str(out / "result.json")

    def fake_main(argv):
        out.mkdir()
        (out / "result.json").write_text(json.dumps(result))
        return 0

    monkeypatch.setattr(cli, "main", fake_main)
    monkeypatch.setattr(headless, "import_reference", lambda path, data, **kw: arm)
    blend = tmp_path / "r.blend"
    assert headless.cli_command(["--blend", str(blend)] + argv) == 0
    assert blend.is_file()


def test_headless_camera_object_with_camera_options_is_refused_by_its_own_name(
        golf, tmp_path, monkeypatch, capsys):
    """--camera with --azimuth was refused by the command line as "--camera-json
    gives the whole camera", an option the user never typed."""
    from sportsreg import cli
    from sportsreg.sportsreg_addon import headless
    monkeypatch.setattr(cli, "main", lambda argv: pytest.fail("the registration started"))
    cam = _ortho_camera("SportsregCam36")
    rc = headless.cli_command(["--camera", cam.name, "register", "--reference", "expert.bvh",
                               "--masks", str(tmp_path), "--fps", "30", "--azimuth", "10",
                               "--out", str(tmp_path / "o")])
    err = capsys.readouterr().err
    assert rc == 1 and "--camera gives the whole camera: --azimuth cannot be given" in err
    assert "--camera-json" not in err
    bpy.data.objects.remove(cam)


def test_headless_names_a_missing_camera_and_reports_a_bad_command_once(golf, tmp_path,
                                                                          capsys):
    """--camera naming no object said "'nothing' is not a camera object: pick one or
    choose Camera > Estimate" (the panel's words); a register without its required
    options printed argparse's usage and error twice."""
    from sportsreg.sportsreg_addon import headless
    arm, motion, s = golf
    base = ["register", "--reference", "expert.bvh", "--masks", str(tmp_path), "--fps", "30",
            "--out", str(tmp_path / "o")]
    assert headless.cli_command(["--camera", "Nope"] + base) == 1
    assert "--camera: no object 'Nope' in the file" in capsys.readouterr().err
    assert headless.cli_command(["--camera", arm.name] + base) == 1
    assert f"--camera: {arm.name!r} is a armature object, not a camera" in \
        capsys.readouterr().err
    assert headless.cli_command(["register", "--fps", "30"]) == 2
    err = capsys.readouterr().err
    assert err.count("the following arguments are required") == 1


def test_a_result_of_another_skeleton_with_the_same_bone_names_is_refused(golf, mocap_dir):
    """A result registered against another person's take (CMU's bone names) passed the
    names check and loaded with 480 non-finite keys onto the golf armature."""
    from sportsreg.core.bvh import read_bvh
    from sportsreg.core.errors import InputError
    from sportsreg.sportsreg_addon import results
    take = mocap_dir / "jump_cmu13_39.bvh"
    if not take.is_file():
        pytest.skip(f"{take} is missing")
    arm, motion, s = golf
    before = _file_state()
    other = _fake_result(read_bvh(take, scale=0.05644))
    with pytest.raises(InputError, match=r"the result's expert has other proportions than "
                                         r"armature .*: \d+ of its bones differ in length by "
                                         r"more than 10%"):
        results.apply_result(bpy.context, other, arm)
    assert _file_state() == before
    # its own result, and one in other units (every bone alike), still load
    own = _fake_result(motion)
    for f in own["frames"]:
        f["reference_positions"] = {j: [2.0 * v for v in p]
                                    for j, p in f["reference_positions"].items()}
    results._check_proportions(own, arm, *_bone_order(arm))


def _bone_order(arm):
    from sportsreg.sportsreg_addon import body_model
    names, parents, _ = body_model.bone_order(arm)
    return names, parents


def test_headless_armature_bvh_is_the_panels_action(golf, monkeypatch, tmp_path):
    from sportsreg import cli
    from sportsreg.core.bvh import read_bvh
    from sportsreg.sportsreg_addon import body_model, headless
    arm, motion, s = golf
    other = arm.animation_data.action.copy()        # the panel's Action, not assigned
    bag = other.layers[0].strips[0].channelbag(arm.animation_data.action_slot)
    fc = next(fc for fc in bag.fcurves if fc.data_path.endswith("location"))
    for k in fc.keyframe_points:
        k.co[1] += 0.5                              # the root moved: another motion
    s.reference_action = other
    seen = {}

    def fake_main(argv):
        seen["motion"] = read_bvh(argv[argv.index("--reference") + 1])
        return 0

    monkeypatch.setattr(cli, "main", fake_main)
    assigned, slot = arm.animation_data.action, arm.animation_data.action_slot
    arm.animation_data.action = None                # the Action field alone names it
    try:
        assert headless.cli_command(["register", "--reference", "@armature", "--masks",
                                     str(tmp_path), "--fps", "30", "--out",
                                     str(tmp_path / "out")]) == 0
    finally:
        arm.animation_data.action, arm.animation_data.action_slot = assigned, slot
    want = body_model.read_motion(arm, action=other)
    assert np.abs(seen["motion"].root - want.root).max() < 1e-4
    assert np.abs(seen["motion"].root - motion.root).max() > 0.1
