"""``sportsreg demo``: the bundled golf sample, end to end.

    sportsreg demo [--out DIR] [--preset fast|paper] [--frames N] [--quick]

1. ``sportsreg synth`` renders the performer take ``golf_cmu64_02`` (a real
   CMU swing) as a 30 fps, 320x240 side-view clip -> DIR/performer/;
2. ``sportsreg register`` registers it against the reference take
   ``golf_cmu64_01`` (masks and camera from the clip's truth.json)
   -> DIR/result/ (result.json, errors.csv, errors.png), and writes the
   results .blend (the reference armature, the "SportsReg Results"
   collection, the video as the camera background);
3. the demo then gives the performer and the expert's ghost generated bodies
   (:func:`render.make_body`; solid blue performer, translucent green ghost)
   and saves DIR/sportsreg_demo.blend, which opens on the picture's frame
   through the results camera (the video behind);
4. Workbench renders a mid-swing video frame, 640x480, from an oblique camera
   over a checkered floor (both in a "SportsReg Demo Picture" collection,
   hidden in the viewport afterwards) -> DIR/result.png (and ``--picture``).

Only the sample files shipped in the package are used. ``--frames N`` (and
``--quick``, 20 frames) registers only the first N video frames, with an open
end (the clip stops inside the reference).

This module must not import bpy at import time (the CLI imports it to build
its arguments); bpy is imported inside :func:`run`.
"""

import contextlib
import os
import shutil
import sys
import time
from pathlib import Path

import numpy as np

__all__ = ["add_arguments", "run", "SAMPLE_DIR", "picture_frame"]

SAMPLE_DIR = Path(__file__).resolve().parents[1] / "data" / "sample"
REFERENCE = "golf_cmu64_01.bvh"
PERFORMER = "golf_cmu64_02.bvh"
CMU_SCALE = 0.05644  # metres per CMU BVH unit
FPS = 30
SIZE = "320x240"
AZIMUTH = 0.0  # the golfer faces along ±X: azimuth 0 looks along the shoulder line
ELEVATION = 5.0
QUICK_FRAMES = 20
PICTURE_SIZE = (640, 480)
BLEND_NAME = "sportsreg_demo.blend"
PICTURE_COLLECTION = "SportsReg Demo Picture"
PICTURE_NAME = "result.png"
STAMP = ".sportsreg-demo"  # marks a folder the demo wrote: its outputs may be replaced
ASIDE = ".sportsreg-demo-earlier"  # an earlier demo's outputs while a new one runs
DONE = ".sportsreg-demo-replaced"   # ...and once it has written its own, until removed
OUTPUTS = ("performer", "result", BLEND_NAME, PICTURE_NAME)

PERFORMER_COLOUR = (0.12, 0.32, 0.85, 1.0)
GHOST_COLOUR = (0.1, 0.8, 0.25, 0.22)
FLOOR_COLOURS = ((1.0, 1.0, 1.0, 1.0), (0.84, 0.85, 0.86, 1.0))
WORLD_COLOUR = (0.93, 0.94, 0.96)


def add_arguments(parser):
    parser.add_argument("--out", default="sportsreg_demo", metavar="DIR",
                        help="output folder (default ./sportsreg_demo)")
    parser.add_argument("--preset", choices=("fast", "paper"), default="fast",
                        help="registration parameters (default fast; paper is the "
                        "paper's 300 samples x 40 iterations, much slower)")
    parser.add_argument("--frames", type=int, metavar="N",
                        help="register only the first N video frames (the swing has 124)")
    parser.add_argument("--quick", action="store_true",
                        help=f"a short check: the first {QUICK_FRAMES} frames only")
    parser.add_argument("--picture", metavar="PNG",
                        help="also save the result picture here (e.g. docs/demo_result.png)")
    parser.add_argument("--force", action="store_true",
                        help="write into an output folder that holds other files: its "
                        "performer/, result/, sportsreg_demo.blend and result.png are "
                        "replaced (an earlier demo's output folder needs no --force)")


def _check_frames(performer, frames):
    """InputError, before any work, for --frames beyond the sample swing's video frames."""
    from ..core.bvh import read_bvh
    from ..core.errors import InputError
    from ..core.synth import video_frame_count
    take = read_bvh(performer, scale=CMU_SCALE)
    n = video_frame_count(take.n_frames, reference_fps=take.fps, video_fps=FPS)
    if frames > n:
        raise InputError(f"--frames {frames}: the sample swing has {n} video frames")


def _sample(name):
    from ..core.errors import InputError
    path = SAMPLE_DIR / name
    if not path.is_file():
        raise InputError("the bundled sample is missing from the installation",
                         source=str(path))
    return path


def picture_frame(boundaries, n_frames):
    """The video frame the picture shows: mid-swing.

    The middle of the first segment after the first inner performer boundary
    (for the golf swing: top of the backswing -> impact, the downswing), else
    the middle of the clip.

    Parameters
    ----------
    boundaries : sequence of int, the performer's segment boundaries.
    n_frames : int, video frames registered.

    Returns
    -------
    int, a video frame in ``[0, n_frames)``.
    """
    inner = sorted(b for b in boundaries if 0 < b < n_frames - 1)
    if len(inner) >= 2:
        return int((inner[0] + inner[1]) // 2)
    return int((n_frames - 1) // 2)


def _cli(argv):
    from .. import cli
    rc = cli.main(argv)
    if rc:
        from ..core.errors import SportsRegError
        raise SportsRegError(f"sportsreg {argv[0]} failed (exit code {rc})")


@contextlib.contextmanager
def _earlier_kept(out):
    """An earlier demo's outputs in `out` set aside while this one runs: put
    back if it fails (or is stopped), removed once it has written its own.

    A set-aside left by a run that was killed is put back first: it holds the
    last complete outputs, the folder that run's unfinished ones. Once a run has
    written its outputs the set-aside is renamed (one step) before it is
    removed, so a run stopped while removing it leaves nothing to put back.
    """
    aside, done = out / ASIDE, out / DONE

    def remove(path):
        if path.is_dir() and not path.is_symlink():
            shutil.rmtree(path)
        elif path.exists() or path.is_symlink():
            path.unlink()

    def put_back():
        for name in OUTPUTS:
            if (aside / name).exists():
                remove(out / name)
                os.replace(aside / name, out / name)
        aside.rmdir()

    if done.is_dir():
        shutil.rmtree(done)
    if aside.is_dir():
        put_back()
    aside.mkdir()
    for name in OUTPUTS:
        if (out / name).exists():
            os.replace(out / name, aside / name)
    try:
        yield
    except BaseException:
        for name in OUTPUTS:           # this run's unfinished outputs
            remove(out / name)
        put_back()
        raise
    os.replace(aside, done)
    shutil.rmtree(done)


def _check_subfolders(out):
    """InputError when the demo's performer/ or result/ in `out` holds files the
    demo did not write: replacing the folder would delete them, --force or not."""
    from ..core.errors import InputError
    from ..core.report import RESULT_FILES
    from .synth import _not_written
    for name, other in (("performer", _not_written),
                        ("result", lambda f: sorted(p.name for p in f.iterdir()
                                                    if p.name not in RESULT_FILES.values()))):
        folder = out / name
        foreign = other(folder) if folder.is_dir() and not folder.is_symlink() else []
        if foreign:
            raise InputError(f"{name}/ holds files the demo did not write "
                             f"({', '.join(foreign[:3])}): the demo replaces that folder "
                             "whole; move them, or choose another output folder",
                             source=str(folder))


def _prepare(out, force):
    """The output folder, made, and stamped as the demo's -> Path.

    An earlier demo's outputs are replaced only in a folder the demo stamped
    (names alone could be the user's: a folder of theirs called performer/
    would be emptied); any other content needs --force.
    """
    from ..core.errors import InputError
    out = Path(out).resolve()
    if out.exists() and not out.is_dir():
        raise InputError("output exists and is not a folder", source=str(out))
    ours = {*OUTPUTS, STAMP, ASIDE, DONE}
    if out.is_dir() and not force:
        stamped = (out / STAMP).is_file()
        other = [p.name for p in out.iterdir() if not stamped or p.name not in ours]
        if other:
            raise InputError(f"output folder holds files the demo did not write "
                             f"({', '.join(sorted(other)[:3])}): choose another, or pass "
                             "--force to write the demo's performer/, result/, "
                             f"{BLEND_NAME} and {PICTURE_NAME} into it", source=str(out))
    if out.is_dir():
        _check_subfolders(out)
    try:
        out.mkdir(parents=True, exist_ok=True)
        (out / STAMP).write_text("written by sportsreg demo\n")
    except OSError as e:
        raise InputError(f"cannot make the output folder: {e.strerror}", source=str(out)) \
            from None
    return out


def _material(name, colour):
    import bpy
    mat = bpy.data.materials.new(name)
    mat.diffuse_color = colour  # the viewport / Workbench colour
    if colour[3] < 1.0:
        mat.surface_render_method = "BLENDED"
    return mat


def _give_body(armature, colour):
    """A generated body skinned to `armature`, coloured by a material (and object colour)."""
    from . import render
    body = render.make_body(armature)
    body.data.materials.append(_material(f"{armature.name} body", colour))
    body.color = colour
    body.hide_select = True  # clicks select the armature, not its skin
    return body


def _floor(collection, z, centre, *, tile=0.5, tiles=40):
    """A checkered floor (two materials, `tiles` x `tiles` squares of `tile` metres)."""
    import bpy
    n = tiles + 1
    g = (np.arange(n) - tiles / 2) * tile
    x, y = np.meshgrid(g + centre[0], g + centre[1], indexing="ij")
    verts = np.stack([x.ravel(), y.ravel(), np.full(n * n, z)], axis=1)
    i, j = np.meshgrid(np.arange(tiles), np.arange(tiles), indexing="ij")
    a = (i * n + j).ravel()
    quads = np.stack([a, a + n, a + n + 1, a + 1], axis=1)
    mesh = bpy.data.meshes.new("SportsReg Floor")
    mesh.vertices.add(len(verts))
    mesh.vertices.foreach_set("co", verts.astype(np.float32).ravel())
    mesh.loops.add(quads.size)
    mesh.loops.foreach_set("vertex_index", quads.astype(np.int32).ravel())
    mesh.polygons.add(len(quads))
    mesh.polygons.foreach_set("loop_start", np.arange(0, quads.size, 4, dtype=np.int32))
    mesh.update(calc_edges=True)
    for k, colour in enumerate(FLOOR_COLOURS):
        mesh.materials.append(_material(f"SportsReg Floor {k}", colour))
    mesh.polygons.foreach_set("material_index", ((i + j) % 2).astype(np.int32).ravel())
    ob = bpy.data.objects.new("SportsReg Floor", mesh)
    ob.hide_select = True
    collection.objects.link(ob)
    return ob


def _view_camera(collection, points, *, azimuth, elevation, lens=50.0):
    """A perspective camera at (azimuth, elevation), fitted around `points` (N, 3)."""
    import bpy
    from mathutils import Matrix
    from ..core.camera import view_matrix
    r, u, f = view_matrix(azimuth, elevation)
    data = bpy.data.cameras.new("SportsReg Demo View")
    data.lens = lens
    data.sensor_fit = "AUTO"
    ob = bpy.data.objects.new("SportsReg Demo View", data)
    collection.objects.link(ob)
    m = np.eye(4)
    m[:3, 0], m[:3, 1], m[:3, 2] = r, u, -f
    ob.matrix_world = Matrix(m.tolist())
    depsgraph = bpy.context.evaluated_depsgraph_get()
    location, _ = ob.camera_fit_coords(depsgraph, np.asarray(points, dtype=float).ravel())
    m[:3, 3] = location
    ob.matrix_world = Matrix(m.tolist())
    data.clip_start, data.clip_end = 0.05, 100.0
    return ob


def _workbench_colour(scene, size):
    scene.render.engine = "BLENDER_WORKBENCH"
    scene.render.resolution_x, scene.render.resolution_y = size
    scene.render.resolution_percentage = 100
    scene.render.film_transparent = False
    scene.view_settings.view_transform = "Standard"
    scene.view_settings.look = "None"
    scene.display.render_aa = "8"
    sh = scene.display.shading
    sh.light = "STUDIO"
    sh.color_type = "MATERIAL"
    sh.show_object_outline = True
    sh.object_outline_color = (0.05, 0.05, 0.05)
    sh.show_shadows = False  # the legend's shadow volumes would streak the floor
    sh.show_cavity = False
    sh.show_specular_highlight = True
    sh.show_xray = False
    if scene.world is None:
        import bpy
        scene.world = bpy.data.worlds.new("SportsReg World")
    scene.world.color = WORLD_COLOUR
    img = scene.render.image_settings
    img.file_format = "PNG"
    img.color_mode = "RGB"
    img.color_depth = "8"
    img.compression = 100


def _results_objects(collection):
    """-> (performer, ghost, video camera) objects of a results collection."""
    from ..core.errors import SportsRegError
    arms = {ob.name: ob for ob in collection.objects if ob.type == "ARMATURE"}
    performer = next((ob for n, ob in arms.items() if n.endswith(" performer")), None)
    ghost = next((ob for n, ob in arms.items() if n.endswith(" expert ghost")), None)
    camera = next((ob for ob in collection.objects if ob.type == "CAMERA"), None)
    if performer is None or ghost is None:
        raise SportsRegError(f"the results collection {collection.name!r} has no performer "
                             "or ghost armature")
    return performer, ghost, camera


def _legend(camera, lines, *, size):
    """Text objects fixed to `camera`'s bottom-left corner: lines of (text, colour) -> objects."""
    import bpy
    w, h = size
    half_w = np.tan(camera.data.angle / 2) * (1.0 if w >= h else w / h)  # at depth 1
    half_h = half_w * h / w
    line = 0.075 * half_h
    made = []
    for k, (text, colour) in enumerate(lines):
        curve = bpy.data.curves.new(f"SportsReg Legend {k}", "FONT")
        curve.body = text
        curve.size = line
        curve.materials.append(_material(f"SportsReg Legend {k}", colour))
        ob = bpy.data.objects.new(curve.name, curve)
        camera.users_collection[0].objects.link(ob)
        ob.parent = camera
        ob.location = (-0.95 * half_w, (-0.92 + 0.11 * (len(lines) - 1 - k)) * half_h, -1.0)
        made.append(ob)
    return made


def _remove(objects):
    import bpy
    for ob in objects:
        data, mats = ob.data, list(ob.data.materials)
        bpy.data.objects.remove(ob)
        bpy.data.curves.remove(data)
        for m in mats:
            bpy.data.materials.remove(m)


def _decorate_and_render(blend, result, picture, *, size=PICTURE_SIZE):
    """Open the results .blend, add bodies, floor and view; render `picture`; save.

    Returns
    -------
    int, the video frame shown.
    """
    import bpy
    from ..core.errors import SportsRegError
    from ..core import report
    from . import results
    bpy.ops.wm.open_mainfile(filepath=str(blend))
    scene = bpy.context.scene
    collection = bpy.data.collections.get(results.COLLECTION)
    if collection is None:
        raise SportsRegError(f"{blend} has no {results.COLLECTION!r} collection")
    performer, ghost, video_camera = _results_objects(collection)

    n = len(result["frames"])

    _give_body(performer, PERFORMER_COLOUR)
    _give_body(ghost, GHOST_COLOUR).show_in_front = True  # seen through the performer

    arr = report.result_arrays(result, list(result["joints"]))
    pos = arr["positions"]
    ref = arr["reference_positions"] if arr["reference_positions"] is not None else pos
    everything = np.concatenate([pos, ref], axis=1).reshape(-1, 3)
    floor_z = float(np.percentile(everything[:, 2], 0.5)) - 0.03
    # the picture's own things, hidden in the viewport afterwards (the floor
    # would cover the video behind the results camera)
    staging = bpy.data.collections.new(PICTURE_COLLECTION)
    scene.collection.children.link(staging)
    _floor(staging, floor_z, everything.mean(axis=0)[:2])

    k = picture_frame(result["boundaries"]["performer"], n)
    shown = int(arr["t"][k])
    scene.frame_set(scene.frame_start + shown)
    # both bodies at this frame, padded by their flesh, seen from the front-left
    here = np.concatenate([pos[k], ref[k]])
    pad = np.array([[dx, dy, dz] for dx in (-.15, .15) for dy in (-.15, .15) for dz in (-.1, .1)])
    azimuth = float(result["camera"].get("azimuth_deg", 0.0)) - 50.0
    view = _view_camera(staging, (here[:, None] + pad).reshape(-1, 3),
                        azimuth=azimuth, elevation=18.0)
    legend = _legend(view, [
        ("performer: recovered 3-D posture", (0.03, 0.15, 0.7, 1.0)),
        ("expert ghost: reference at C(t')", (0.02, 0.45, 0.1, 1.0)),
        (f"video frame {shown}, reference frame {int(arr['reference_frame'][k])}, "
         f"error {arr['error'][k]:.1f} deg", (0.15, 0.15, 0.15, 1.0))], size=size)

    _workbench_colour(scene, size)
    scene.camera = view
    scene.render.filepath = str(picture)
    bpy.ops.render.render(write_still=True)
    if not Path(picture).is_file():
        raise SportsRegError(f"Workbench wrote no picture {picture}")
    _remove(legend)  # for the picture only
    bpy.context.view_layer.layer_collection.children[staging.name].hide_viewport = True
    # the saved file opens on the shown frame, through the video camera (video behind)
    scene.camera = video_camera or view
    scene.render.filepath = "//render_"
    backup = Path(str(blend) + "1")
    had_backup = backup.exists()
    bpy.ops.file.make_paths_relative()
    bpy.ops.wm.save_as_mainfile(filepath=str(blend), check_existing=False)
    if not had_backup and backup.exists():
        backup.unlink()  # Blender's .blend1 of the file register wrote
    return shown


def run(args):
    import bpy  # noqa: F401  (the demo renders with Blender)
    from ..core.errors import InputError
    from ..core.io import check_output_file

    t_start = time.perf_counter()
    frames = QUICK_FRAMES if args.quick and args.frames is None else args.frames
    if frames is not None and frames < 2:
        raise InputError(f"--frames must be at least 2, got {frames}")
    reference, performer = _sample(REFERENCE), _sample(PERFORMER)
    if frames is not None:
        _check_frames(performer, frames)
    picture_copy = check_output_file(args.picture, "--picture") if args.picture else None
    out = _prepare(args.out, args.force)
    if picture_copy and Path(picture_copy).resolve() == out / PICTURE_NAME:
        picture_copy = None            # it is the demo's own picture
    with _earlier_kept(out):
        return _run(args, out, frames, reference, performer, picture_copy, t_start)


def _run(args, out, frames, reference, performer, picture_copy, t_start):
    from ..core import report
    from ..core.io import atomic_path

    clip_dir, result_dir = out / "performer", out / "result"
    blend, picture = out / BLEND_NAME, out / PICTURE_NAME
    times = {}
    t0 = time.perf_counter()
    synth = ["synth", "--performer", str(performer), "--scale", str(CMU_SCALE),
             "--fps", str(FPS), "--size", SIZE, "--azimuth", str(AZIMUTH),
             "--elevation", str(ELEVATION), "--out", str(clip_dir), "--force"]
    _cli(synth + (["--frames", str(frames)] if frames else []))
    times["synth"] = time.perf_counter() - t0

    t0 = time.perf_counter()
    register = ["register", "--reference", str(reference), "--reference-scale", str(CMU_SCALE),
                "--masks", str(clip_dir / "masks"), "--video", str(clip_dir / "video.mp4"),
                "--fps", str(FPS), "--camera-json", str(clip_dir / "truth.json"),
                "--preset", args.preset, "--out", str(result_dir), "--blend", str(blend)]
    _cli(register + (["--open-end"] if frames else []))
    times["register"] = time.perf_counter() - t0

    t0 = time.perf_counter()
    result = report.load_result(result_dir / "result.json")
    shown = _decorate_and_render(blend, result, picture)
    times["picture"] = time.perf_counter() - t0
    if picture_copy:
        with atomic_path(picture_copy) as tmp:
            shutil.copyfile(picture, tmp)

    n = len(result["frames"])
    reg_s = result["summary"]["seconds"].get("total", times["register"])
    mean = result["summary"]["mean_error_deg"]
    print(f"\nsportsreg demo: registered {n} video frames of {PERFORMER} against "
          f"{REFERENCE} (preset {args.preset})")
    print(f"  mean posture error {mean:.1f} deg; {n / reg_s:.2f} frames/s "
          f"({reg_s:.1f} s registering)")
    print(f"  performer clip   {clip_dir}{os.sep}  (video.mp4, masks/, truth.json)")
    print(f"  result           {result_dir}{os.sep}  (result.json, errors.csv, errors.png)")
    print(f"  Blender file     {blend}")
    print(f"  picture          {picture}  (video frame {shown}: performer blue, "
          "expert ghost green)")
    if args.picture:
        print(f"                   copied to {picture_copy}")
    print(f"  total {time.perf_counter() - t_start:.0f} s (synth {times['synth']:.0f} s, "
          f"register {times['register']:.0f} s, picture {times['picture']:.0f} s)")
    sys.stdout.flush()
    return 0
