"""The command line inside Blender: ``blender -b FILE.blend -c sportsreg register ...``.

The arguments are those of ``python -m sportsreg`` (``sportsreg.cli``), plus a
few that name things in the open .blend::

    --armature NAME   the reference armature (its action is the reference motion)
    --clip NAME|PATH  the performer's movie clip (a clip in the file or a video path)
    --camera NAME     an orthographic camera object of the file
    --blend OUT       save the file with the results to OUT (default: when a
                      .blend is open, save it in place)

An argument ``@armature`` stands for the reference armature's motion: it is
written to a temporary BVH (metres, read back by core) whose path replaces it,
e.g. ``blender -b golf.blend -c sportsreg register @armature swing.mp4 ...
--armature Expert``.

Before anything runs, the inputs are checked (armature without action,
unreadable clip, non-orthographic camera, scene fps different from the
clip's); a problem is printed as ``sportsreg: error: ...`` and the exit code is
non-zero. After ``register`` succeeds, its result.json is applied to the scene
(:func:`results.apply_result`) and the .blend is saved.

:func:`save_result_blend` is the same last step for ``python -m sportsreg
register ... --blend OUT`` on the bpy module, where no .blend is open.
"""

import argparse
import os
import sys
import tempfile

import bpy

__all__ = ["cli_command", "armature_bvh", "check_scene_inputs", "find_result_path", "apply_and_save",
           "save_result_blend", "register", "unregister"]

ARMATURE_ARG = "@armature"
_handle = None


def _own_parser():
    p = argparse.ArgumentParser(add_help=False)
    p.add_argument("--armature")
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
    if not os.path.isfile(path):
        raise InputError(f"no movie clip {spec!r} in the file and no such video file")
    try:
        return bpy.data.movieclips.load(path, check_existing=True)
    except RuntimeError as e:
        raise InputError(f"Blender cannot open the movie clip: {e}", source=path) from None


def check_scene_inputs(context, *, armature=None, clip=None, camera=None):
    """Problems with the things named on the command line (list of str).

    Each name given is checked: the armature has an action, the clip can be
    read and has the scene's frame rate, the camera is orthographic.
    """
    from ..core.errors import InputError
    from . import body_model
    problems = []
    scene = context.scene
    if armature is not None:
        ob = bpy.data.objects.get(armature)
        if ob is None:
            problems.append(f"no object {armature!r} in the file")
        else:
            try:
                body_model.armature_action(ob)
            except InputError as e:
                problems.append(str(e))
    if clip is not None:
        try:
            mc = _resolve_clip(clip)
        except InputError as e:
            problems.append(str(e))
        else:
            if mc.frame_duration <= 0 or mc.size[0] == 0:
                problems.append(f"movie clip {mc.name!r}: Blender cannot decode "
                                f"{bpy.path.abspath(mc.filepath)!r}")
            else:
                fps = scene.render.fps / scene.render.fps_base
                if abs(mc.fps - fps) > 1e-3 * max(mc.fps, 1.0):
                    problems.append(f"scene frame rate {fps:g} fps differs from the clip's "
                                    f"{mc.fps:g} fps: set the scene's frame rate to the "
                                    "clip's")
    if camera is not None:
        ob = bpy.data.objects.get(camera)
        if ob is None or ob.type != "CAMERA":
            problems.append(f"no camera object {camera!r} in the file")
        elif ob.data.type != "ORTHO":
            problems.append(f"camera {camera!r} is {ob.data.type.lower()}, not orthographic: "
                            "the method's camera is scaled orthographic")
    return problems


def find_result_path(argv):
    """Where ``sportsreg register ARGV`` writes its result.json (None if unknown).

    Parses `argv` with the command line's own parser and looks for its output
    option (a folder -> ``folder/result.json``, or a ``.json`` file).
    """
    from .. import cli
    try:
        args = cli._parser(argv).parse_args(argv)
    except SystemExit:
        return None
    for key in ("out", "output", "out_dir", "output_dir", "result"):
        value = getattr(args, key, None)
        if value:
            value = os.fspath(value)
            return value if value.endswith(".json") else os.path.join(value, "result.json")
    return None


def apply_and_save(context, result_path, armature, *, clip=None, blend=None):
    """Apply a result.json to the scene and save the .blend -> the saved path."""
    from . import results
    data = results.load_result(result_path)
    info = results.apply_result(context, data, armature, clip=clip, source=result_path)
    for w in info["warnings"]:
        print(f"sportsreg: warning: {w}", file=sys.stderr)
    target = blend or bpy.data.filepath
    if not target:
        raise _input_error("no .blend is open: pass --blend OUT.blend")
    target = os.path.abspath(target)
    bpy.ops.wm.save_as_mainfile(filepath=target, check_existing=False, copy=False)
    return target


def _input_error(message):
    from ..core.errors import InputError
    return InputError(message)


def save_result_blend(result_path, blend, *, reference_bvh, scale=1.0, video=None):
    """A new .blend with the reference (imported BVH) and the result applied.

    For ``python -m sportsreg register ... --blend OUT`` on the bpy module.
    """
    from . import blender_io
    blender_io.reset_scene()
    armature = blender_io.import_bvh(reference_bvh, scale=scale)
    clip = _resolve_clip(video) if video else None
    return apply_and_save(bpy.context, result_path, armature, clip=clip, blend=blend)


def armature_bvh(armature, folder):
    """Write `armature`'s motion as a BVH in `folder` (metres) -> its path."""
    from ..core.bvh import write_bvh
    from . import body_model
    path = os.path.join(folder, f"{bpy.path.clean_name(armature.name)}.bvh")
    write_bvh(path, body_model.read_motion(armature))
    return path


def cli_command(argv):
    """``blender -b [FILE.blend] -c sportsreg ARGS`` -> exit code."""
    from ..core.errors import InputError, SportsRegError
    argv = list(argv)
    own, rest = _own_parser().parse_known_args(argv)
    context = bpy.context
    settings = getattr(context.scene, "sportsreg", None)
    armature = own.armature
    if armature is None and settings is not None and settings.reference is not None:
        armature = settings.reference.name
    problems = check_scene_inputs(context, armature=armature, clip=own.clip,
                                  camera=own.camera)
    if problems:
        for p in problems:
            _error(p)
        return 1
    with tempfile.TemporaryDirectory(prefix="sportsreg-") as tmp:
        if ARMATURE_ARG in rest:
            try:
                if armature is None:
                    raise InputError(f"{ARMATURE_ARG} needs --armature NAME")
                bvh = armature_bvh(bpy.data.objects[armature], tmp)
            except (InputError, SportsRegError) as e:
                _error(e)
                return 1
            rest = [bvh if a == ARMATURE_ARG else a for a in rest]
        from .. import cli
        rc = cli.main(rest)
    if rc or not rest or rest[0] != "register":
        return rc
    if not (own.blend or bpy.data.filepath):
        return 0
    try:
        if armature is None:
            raise InputError("name the reference armature with --armature NAME to put "
                             "the results in the .blend")
        path = find_result_path(rest)
        if path is None or not os.path.isfile(path):
            raise InputError(f"register wrote no result.json where expected ({path})")
        saved = apply_and_save(context, path, bpy.data.objects[armature],
                               clip=_resolve_clip(own.clip), blend=own.blend)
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
