"""The command line inside Blender: ``blender -b FILE.blend -c sportsreg register ...``.

The arguments are those of ``python -m sportsreg`` (``sportsreg.cli``), plus a
few that name things in the open .blend::

    --armature NAME   the reference armature (its action is the reference motion)
    --clip NAME|PATH  the performer's movie clip (a clip in the file or a video
                      path; default the command's --video); the camera background
    --camera NAME     an orthographic camera object of the file, passed on as the
                      command's camera (--camera-json)
    --blend OUT       save the file with the results to OUT, a new file (default:
                      when a .blend is open, save it in place)

An argument ``@armature`` stands for the reference armature's motion: it is
written to a temporary BVH (metres, read back by core) whose path replaces it::

    blender -b golf.blend -c sportsreg register --reference @armature \
        --armature Expert --video swing.mp4 --camera Cam --out result/

``@armature`` without --armature is the panel's Reference. With neither, the
reference BVH is imported into the file (at the scale the registration used).
Before anything runs, the inputs are checked (armature without action,
unreadable clip, non-orthographic camera, scene fps different from the clip's);
a problem is printed as ``sportsreg: error: ...`` and the exit code is non-zero.
After ``register`` succeeds, its result.json is applied to the scene
(:func:`results.apply_result`) and the .blend is saved.

:func:`save_result_blend` is the same last step for ``python -m sportsreg
register ... --blend OUT`` on the bpy module, where no .blend is open.
"""

import argparse
import os
import sys
import tempfile

import numpy as np

import bpy

__all__ = ["cli_command", "armature_bvh", "check_scene_inputs", "register_args",
           "find_result_path", "reference_scale", "import_reference", "apply_and_save",
           "save_result_blend", "register", "unregister"]

ARMATURE_ARG = "@armature"
_handle = None


def _own_parser():
    # no abbreviations: "--arm" would be two of these, and an abbreviation of the
    # command line's own options must reach its parser
    p = argparse.ArgumentParser(prog="sportsreg (in Blender)", add_help=False,
                                allow_abbrev=False)
    p.add_argument("--armature")
    p.add_argument("--armature-fps", type=float)
    p.add_argument("--clip")
    p.add_argument("--camera")
    p.add_argument("--blend")
    return p


def _error(message):
    print(f"sportsreg: error: {message}", file=sys.stderr)


def _resolve_clip(spec):
    """A MovieClip from a name in the file or a path (loaded) -> clip or None."""
    from ..core.errors import InputError
    if not spec:
        return None
    clip = bpy.data.movieclips.get(spec)
    if clip is not None:
        return clip
    path = os.path.abspath(bpy.path.abspath(spec))
    if os.path.isdir(path):  # an image sequence: Blender opens its first image
        from ..core.video import IMAGE_SUFFIXES
        images = sorted(f for f in os.listdir(path) if f.lower().endswith(IMAGE_SUFFIXES))
        if not images:
            raise InputError("no images in the video folder", source=path)
        path = os.path.join(path, images[0])
    if not os.path.isfile(path):
        raise InputError(f"no movie clip {spec!r} in the file and no such video file")
    try:
        return bpy.data.movieclips.load(path, check_existing=True)
    except RuntimeError as e:
        raise InputError(f"Blender cannot open the movie clip: {e}", source=path) from None


def check_scene_inputs(context, *, armature=None, clip=None, camera=None, action=None):
    """Problems with the things named on the command line (list of str).

    Each name given is checked: the armature has an action (or `action` is
    given), the clip can be read and has the scene's frame rate, the camera is
    orthographic.
    """
    from ..core.errors import InputError
    from . import body_model
    from .operators import camera_problems, clip_problems
    problems = []
    scene = context.scene
    if armature is not None:
        ob = bpy.data.objects.get(armature)
        if ob is None:
            problems.append(f"no object {armature!r} in the file")
        else:
            try:
                body_model.armature_action(ob, action)
            except InputError as e:
                problems.append(str(e))
    if clip is not None:
        try:
            problems += clip_problems(_resolve_clip(clip), scene)
        except InputError as e:
            problems.append(str(e))
    if camera is not None:
        ob = bpy.data.objects.get(camera)
        if ob is None or ob.type != "CAMERA":
            # camera_problems speaks of the panel's Camera field
            problems.append(f"--camera: no object {camera!r} in the file" if ob is None else
                            f"--camera: {camera!r} is a {ob.type.lower()} object, not a "
                            "camera (leave --camera out to fit the camera)")
        else:
            problems += camera_problems(ob, scene)
    return problems


def register_args(argv):
    """``sportsreg register ARGV`` parsed by the command line's own parser (None if not)."""
    from .. import cli
    if not argv or argv[0] != "register":
        return None
    import contextlib
    import io
    try:
        # quiet: the command line parses it again and reports the problem once
        with contextlib.redirect_stderr(io.StringIO()):
            return cli._parser(argv).parse_args(argv)
    except SystemExit:
        return None


def find_result_path(argv):
    """Where ``sportsreg register ARGV`` writes its result.json (None if unknown)."""
    args = register_args(argv)
    out = getattr(args, "out", None)
    return os.path.join(os.fspath(out), "result.json") if out else None


def reference_scale(bvh_path, result):
    """Metres per unit of a BVH, from the result's own bone lengths.

    The result's ``reference_positions`` are the expert in metres; their bone
    lengths over the file's raw offsets give the unit the registration used,
    whatever the command line guessed.
    """
    from ..core.bvh import read_bvh
    from ..core.errors import InputError
    motion = read_bvh(bvh_path)
    sk = motion.skeleton
    first = result["frames"][0]["reference_positions"]
    if any(n not in first for n in sk.names):
        raise InputError("the result's joints are not this BVH's", source=os.fspath(bvh_path))
    x = np.array([first[n] for n in sk.names], dtype=float)
    raw = sk.bone_lengths()
    ok = raw > 1e-9 * max(raw.max(), 1e-300)
    ok[0] = False
    got = np.linalg.norm(x - x[np.maximum(sk.parents, 0)], axis=-1)
    return float(np.median(got[ok] / raw[ok]))


def apply_and_save(context, result_path, armature, *, clip=None, blend=None, adopt=False,
                   own_scene=False):
    """Apply a result.json to the scene and save the .blend -> the saved path.

    adopt : the armature was imported for the result (not the user's): it is
        moved into the result collection, so that the file gains that
        collection and nothing else, and hidden: it plays the reference on its
        own clock, which the expert ghost shows retimed to the video.
    own_scene : the scene was made for the result (a new .blend): it looks
        through the result's camera, at the video's size, so that the
        performer sits on the video behind it (numpad 0, or a render).
    """
    from ..core import report
    from . import results
    data = report.load_result(result_path)
    if own_scene and data.get("camera"):
        scene = context.scene
        scene.render.resolution_x, scene.render.resolution_y = results.video_size(data)
        scene.render.resolution_percentage = 100
        scene.render.pixel_aspect_x = scene.render.pixel_aspect_y = 1.0
    info = results.apply_result(context, data, armature, clip=clip, source=result_path)
    if own_scene and info["camera"] is not None:
        context.scene.camera = info["camera"]
    if adopt:
        for col in list(armature.users_collection):
            col.objects.unlink(armature)
        info["collection"].objects.link(armature)
        for layer in context.scene.view_layers:   # the result collection is in each
            armature.hide_set(True, view_layer=layer)
        armature.hide_render = True
    for w in info["warnings"]:
        print(f"sportsreg: warning: {w}", file=sys.stderr)
    target = _blend_path(blend) if blend else bpy.data.filepath
    if not target:
        raise _input_error("no .blend is open: pass --blend OUT.blend")
    target = os.path.abspath(target)
    bpy.ops.wm.save_as_mainfile(filepath=target, check_existing=False, copy=False)
    return target


def _blend_path(blend):
    """--blend's path, absolute; ``//`` is the open .blend's folder, as Blender reads it."""
    return os.path.abspath(bpy.path.abspath(blend))


def _blend_problems(blend):
    """Why --blend OUT cannot be saved to, before any work (list of str), as the
    command line's --blend: a new file in a folder that exists, or the open
    .blend itself (saved in place)."""
    from ..core.errors import InputError
    target = _blend_path(blend)
    if os.path.isdir(target):
        return [str(InputError("--blend must name a .blend file; this is a folder",
                               source=target))]
    if not os.path.isdir(os.path.dirname(target)):
        return [str(InputError("--blend: its folder does not exist", source=target))]
    if os.path.exists(target) and not (bpy.data.filepath and os.path.exists(bpy.data.filepath)
                                       and os.path.samefile(target, bpy.data.filepath)):
        # what the user had in that file is theirs
        return [str(InputError("--blend never replaces a .blend: name a new file, or leave "
                               "--blend out to save the open .blend in place", source=target))]
    return []


def _input_error(message):
    from ..core.errors import InputError
    return InputError(message)


def import_reference(bvh_path, result, *, scale=None, update_scene=True):
    """Import the reference BVH with Blender's importer at the result's scale -> armature.

    update_scene : as for :func:`blender_io.import_bvh`.
    """
    from . import blender_io
    derived = reference_scale(bvh_path, result)
    if scale is not None and abs(scale - derived) > 0.01 * derived:
        print(f"sportsreg: warning: {os.fspath(bvh_path)} was registered at {derived:.6g} m "
              f"per unit, not {scale:g}; importing it at {derived:.6g}", file=sys.stderr)
    return blender_io.import_bvh(bvh_path, scale=derived, update_scene=update_scene)


def save_result_blend(result_path, blend, *, reference_bvh, scale=None, video=None):
    """A new .blend with the reference (imported BVH) and the result applied.

    For ``python -m sportsreg register ... --blend OUT`` on the bpy module. The
    BVH is imported at the scale the registration used (read off the result;
    a different `scale` only warns). The scene plays at the video's frame rate
    over the video's frames, as the results are keyed per video frame (the
    importer leaves it at the BVH's rate and length).
    """
    from ..core import report
    from . import blender_io
    data = report.load_result(result_path)
    scene = blender_io.reset_scene()
    # the scene's rate and range are the video's, set below (the importer would say it
    # set them to the BVH's)
    armature = import_reference(reference_bvh, data, scale=scale, update_scene=False)
    fps = float(data.get("video", {}).get("fps") or 0)
    if fps > 0:
        scene.render.fps = max(1, round(fps))
        scene.render.fps_base = scene.render.fps / fps
    scene.frame_start = 1
    scene.frame_end = 1 + max(int(f["t"]) for f in data["frames"])
    clip = _resolve_clip(video) if video else None
    return apply_and_save(bpy.context, result_path, armature, clip=clip, blend=blend,
                          adopt=True, own_scene=True)


def armature_bvh(armature, folder, *, fps=None, action=None):
    """Write `armature`'s motion as a BVH in `folder` (metres) -> its path.

    `fps`: the motion's frame rate (default the scene's; see body_model.read_motion);
    `action`: the motion when it is not the armature's assigned action.
    """
    from ..core.bvh import write_bvh
    from . import body_model
    path = os.path.join(folder, f"{bpy.path.clean_name(armature.name)}.bvh")
    write_bvh(path, body_model.read_motion(armature, fps=fps, action=action))
    return path


def _gives_body(argv):
    """Whether `argv` gives register's --body (argparse also takes "--bod", "--body=F")."""
    return any(len(o) > 4 and "--body".startswith(o) for o in (a.split("=")[0] for a in argv))


def _body_args(armature, shape, folder, body_file=""):
    """``--body FILE`` of the capsules the panel's Body Shape `shape` gives `armature`
    (:func:`.operators._shaped`): its Body File as it is (the command line reads it),
    or the capsules fitted to the mesh written in `folder`; [] for the standard ones.
    Its warnings are printed."""
    from ..core.body import write_shape
    from ..core.errors import InputError
    from .body_model import read_skeleton
    from .operators import _abs, _body, _shaped, body_file_problems
    if shape == "FILE":
        problems = body_file_problems(shape, body_file)
        if problems:
            raise InputError("; ".join(problems))
        return ["--body", _abs(body_file)]
    body, warnings = _shaped(armature, _body(armature, read_skeleton(armature)), shape)
    for w in warnings:
        print(f"sportsreg: warning: {w}", file=sys.stderr)
    if body.shape == "capsules":
        return []
    path = os.path.join(folder, "body.json")
    write_shape(path, body)
    return ["--body", path]


def _camera_json(name, clip, args, folder):
    """The camera object `name` as a core camera file for --camera-json -> path."""
    import json
    from ..core.errors import InputError
    from .operators import _first_image_size, camera_from_object
    mc = _resolve_clip(clip) if clip else None
    if mc is not None:
        size = tuple(mc.size)
    elif getattr(args, "masks", None):
        size = _first_image_size(args.masks)
    else:
        raise InputError("--camera needs the video's size: give --clip, --video or --masks")
    path = os.path.join(folder, "camera.json")
    with open(path, "w", encoding="utf-8") as f:
        json.dump({"camera": camera_from_object(bpy.data.objects[name], size).to_dict()}, f)
    return path


def cli_command(argv):
    """``blender -b [FILE.blend] -c sportsreg ARGS`` -> exit code."""
    from ..core.errors import InputError, SportsRegError
    argv = list(argv)
    try:
        own, rest = _own_parser().parse_known_args(argv)
    except SystemExit as e:   # argparse's refusal (printed): its code, as a return
        return int(e.code or 0)
    context = bpy.context
    settings = getattr(context.scene, "sportsreg", None)
    armature = own.armature
    # the panel's Reference stands in for --armature only where @armature asks for
    # the file's motion; a --reference BVH is imported (its result is its own)
    if armature is None and ARMATURE_ARG in rest and settings is not None \
            and settings.reference is not None:
        armature = settings.reference.name
    args = register_args(rest)
    to_blend = args is not None and bool(own.blend or bpy.data.filepath)
    clip = own.clip or (getattr(args, "video", None) if to_blend else None)
    # the panel's Action field names the motion of the panel's own reference
    action = None
    if settings is not None and settings.reference is not None and \
            settings.reference.name == armature:
        action = settings.reference_action
    problems = check_scene_inputs(context, armature=armature, clip=clip, camera=own.camera,
                                  action=action)
    if own.blend:
        problems += _blend_problems(own.blend)
    if own.armature_fps is not None and ARMATURE_ARG not in rest:
        problems.append(f"--armature-fps is the frame rate of {ARMATURE_ARG}'s motion: give "
                        f"--reference {ARMATURE_ARG} with it")
    if problems:
        for p in problems:
            _error(p)
        return 1
    with tempfile.TemporaryDirectory(prefix="sportsreg-") as tmp:
        if ARMATURE_ARG in rest:
            try:
                if armature is None:
                    raise InputError(f"{ARMATURE_ARG} needs --armature NAME")
                from .operators import reference_fps
                if own.armature_fps is not None:
                    from ..core.checks import frame_rate
                    fps = frame_rate("--armature-fps", own.armature_fps)
                else:   # the panel's Reference Rate; unset, the scene's rate
                    fps = reference_fps(settings) if settings is not None else None
                bvh = armature_bvh(bpy.data.objects[armature], tmp, fps=fps, action=action)
            except (InputError, SportsRegError) as e:
                _error(e)
                return 1
            as_reference = any(a == "--reference" and b == ARMATURE_ARG
                               for a, b in zip(rest, rest[1:]))
            rest = [bvh if a == ARMATURE_ARG else a for a in rest]
            if as_reference and not any(a.split("=")[0] == "--reference-scale" for a in rest):
                rest += ["--reference-scale", "1"]  # armature_bvh writes metres: no guess
            if as_reference:   # result.json names the armature, not the passing file
                rest += ["--reference-source", armature]
            if as_reference and not _gives_body(rest):
                shape = settings.body_shape if settings is not None else "CAPSULES"
                given = settings.body_file if settings is not None else ""
                try:
                    rest += _body_args(bpy.data.objects[armature], shape, tmp, given)
                except (InputError, SportsRegError) as e:
                    _error(e)
                    return 1
        if own.camera:
            try:
                from ..commands.register import camera_options_given
                given = camera_options_given(args) if args is not None else []
                if given:   # the command line would name its own --camera-json
                    raise InputError(f"--camera gives the whole camera: {', '.join(given)} "
                                     "cannot be given with it (leave the camera object out "
                                     "to fit the camera, or give the camera options alone)")
                if getattr(args, "rotate", 0):
                    raise InputError(f"--camera with --rotate {args.rotate}: the camera object "
                                     "sees the clip as it is stored, unturned; leave the "
                                     "camera to be estimated, or drop --rotate")
                rest += ["--camera-json", _camera_json(own.camera, clip, args, tmp)]
            except (InputError, SportsRegError) as e:
                _error(e)
                return 1
        from .. import cli
        try:
            rc = cli.main(rest)
        except SystemExit as e:   # argparse's refusal (printed): its code, as a return
            rc = e.code if isinstance(e.code, int) else 2
    if rc or not to_blend:
        return rc
    try:
        path = find_result_path(rest)
        if path is None or not os.path.isfile(path):
            raise InputError(f"register wrote no result.json where expected ({path})")
        if armature is not None:
            ob = bpy.data.objects[armature]
        else:  # the reference BVH joins the open file, inside the result collection
            from ..core import report
            ob = import_reference(args.reference, report.load_result(path),
                                  scale=args.reference_scale, update_scene=False)
        saved = apply_and_save(context, path, ob, clip=_resolve_clip(clip), blend=own.blend,
                               adopt=armature is None)
    except (InputError, SportsRegError) as e:
        _error(e)
        return 1
    print(f"sportsreg: saved {saved}")
    return 0


def register():
    global _handle
    _handle = bpy.utils.register_cli_command("sportsreg", cli_command)


def unregister():
    global _handle
    if _handle is not None:
        bpy.utils.unregister_cli_command(_handle)
        _handle = None
