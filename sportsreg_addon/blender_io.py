"""Moving motion data between Blender and core: BVH import, joint positions, scene reset.

No UI here. numpy goes in and out of Blender through ``foreach_get`` /
``foreach_set``; the only Python loop is the one over frames that
``scene.frame_set`` makes unavoidable (:func:`at_frames`).
"""

import contextlib
import io
import os

import numpy as np

import bpy

from ..core.errors import InputError

__all__ = ["reset_scene", "import_bvh", "joint_positions", "bone_names",
           "scene_frame_range", "is_marker", "is_numbered_marker", "replace_markers",
           "undone_on_error", "kept_selection", "check_evaluated", "kept_pose", "at_frames"]

_ADDED_KINDS = ("collections", "objects", "armatures", "cameras", "actions", "movieclips")


class undone_on_error:
    """Context manager: when its body raises, the datablocks it added to the
    file are removed again, so a failed step leaves the file as it was."""

    def __enter__(self):
        self.before = {kind: set(getattr(bpy.data, kind)) for kind in _ADDED_KINDS}
        return self

    def __exit__(self, kind, value, tb):
        if kind is None:
            return False
        for name in _ADDED_KINDS:  # users first (objects before their data)
            store = getattr(bpy.data, name)
            for block in [b for b in store if b not in self.before[name]]:
                store.remove(block)
        return False


class kept_selection:
    """Context manager: the view layer's selection and active object as they were
    before its body (an operator such as Blender's BVH importer selects what it
    makes, and deselects the rest), those of them that are still there."""

    def __enter__(self):
        layer = bpy.context.view_layer
        layer.update()   # objects removed since the last update read as None until then
        self.selected = [ob for ob in layer.objects if ob is not None and ob.select_get()]
        self.active = layer.objects.active
        return self

    def __exit__(self, *exc):
        layer = bpy.context.view_layer
        layer.update()
        for ob in layer.objects:
            if ob is not None:
                ob.select_set(ob in self.selected)
        try:
            kept = self.active is None or self.active.name in layer.objects
        except ReferenceError:   # removed in the meantime
            kept = False
        if kept:
            layer.objects.active = self.active
        return False


def check_evaluated(armature):
    """InputError naming `armature` and what to change when Blender does not play
    its action: in Edit Mode, set to Rest Position, or left out of the depsgraph (Disable in Viewports
    on it or on a collection that holds it, or its collection excluded from the
    view layer). Frame by frame it would read as one frozen pose. Hidden with the
    eye it is still evaluated."""
    if armature.mode == "EDIT":
        raise InputError(f"armature {armature.name!r} is in Edit Mode, where Blender does not "
                         "play its action: switch it to Object or Pose Mode")
    if getattr(armature.data, "pose_position", "POSE") == "REST":
        raise InputError(f"armature {armature.name!r} is set to Rest Position, where Blender "
                         "shows the rest pose at every frame: set it to Pose Position "
                         "(Armature properties > Skeleton)")
    depsgraph = bpy.context.evaluated_depsgraph_get()
    if not any(i.original == armature for i in depsgraph.ids):
        raise InputError(f"armature {armature.name!r} is not evaluated by Blender, so its action "
                         "does not play: it is not in this scene, Disable in Viewports is on "
                         "for it or for a collection that holds it, or its collection is "
                         "excluded from the view layer; enable it (hiding it with the eye is "
                         "fine)")


_POSE_CHANNELS = (("location", 3), ("rotation_quaternion", 4), ("rotation_euler", 3),
                  ("rotation_axis_angle", 4), ("scale", 3))


class kept_pose:
    """Context manager: the armature's pose channels as they were before its body
    (which steps through frames, each re-evaluating the action) are put back, so a
    pose the user set and has not keyed is not lost to reading the motion."""

    def __init__(self, armature):
        self.armature = armature
        self.bones = armature.pose.bones

    def __enter__(self):
        self.kept = []
        for name, width in _POSE_CHANNELS:
            buf = np.empty(len(self.bones) * width, dtype=np.float32)
            self.bones.foreach_get(name, buf)
            self.kept.append((name, buf))
        return self

    def __exit__(self, kind, value, tb):
        for name, buf in self.kept:
            self.bones.foreach_set(name, buf)
        self.armature.update_tag()   # and the pose shown follows them
        return False


def is_marker(name, prefix):
    """A timeline marker of this kind: named `prefix`, or `prefix` and a space and
    more ("sportsreg:seg 2"); "sportsreg:segment notes" is not "sportsreg:seg"."""
    return name == prefix or name.startswith(prefix + " ")


def is_numbered_marker(name, prefix):
    """:func:`is_marker`, or `prefix` and a digit right after it: a marker the user
    names by hand ("sportsreg:ref1"); "sportsreg:reference notes" is not one."""
    return is_marker(name, prefix) or (name.startswith(prefix)
                                        and name[len(prefix):len(prefix) + 1].isdigit())


def replace_markers(scene, prefix, frames, *, strict=True):
    """Timeline markers ``"{prefix} k"`` at `frames`, in place of those of this kind
    (:func:`is_marker`: ours from an earlier run; without `strict` also those
    :func:`is_numbered_marker` takes for the user's own); the user's other markers
    stay."""
    markers = scene.timeline_markers
    ours = [m for m in markers
            if (is_marker if strict else is_numbered_marker)(m.name, prefix)]
    for m in ours:
        markers.remove(m)
    for k, f in enumerate(frames):
        markers.new(f"{prefix} {k}", frame=int(f))


def reset_scene():
    """Empty the current file: no objects, no orphan data, default frame range.

    For tests: afterwards ``bpy.context.scene`` is a clean scene at 24 fps.
    """
    bpy.ops.wm.read_factory_settings(use_empty=True)
    scene = bpy.context.scene
    scene.render.fps = 24
    scene.render.fps_base = 1.0
    scene.frame_start = 1
    scene.frame_end = 250
    scene.frame_set(1)
    return scene


def _enable_bvh_importer():
    import addon_utils  # after bpy, as Blender needs
    if "io_anim_bvh" not in bpy.context.preferences.addons:
        addon_utils.enable("io_anim_bvh", default_set=False)


def import_bvh(path, *, scale=1.0, frame_start=1, rotate_mode="NATIVE", update_scene=True):
    """Import a BVH with Blender's own importer into the current scene.

    Parameters
    ----------
    path : str or os.PathLike
    scale : float, keyword-only
        BVH units to metres (CMU: 0.05644).
    frame_start : int, keyword-only
        Scene frame of the file's first frame.
    rotate_mode : str, keyword-only
        Pose-bone rotation mode the importer keys ('NATIVE': the file's order).
    update_scene : bool, keyword-only
        The scene's fps and frame range follow the file (False: a scene of the
        user's keeps its own; the keys are one file frame per scene frame either way).

    Returns
    -------
    bpy.types.Object, the new armature.
    """
    src = os.fspath(path)
    if not os.path.isfile(src):
        raise InputError("no such BVH file", source=src)
    _enable_bvh_importer()
    before = set(bpy.data.objects)
    # what the importer made before it failed goes again; the user's selection stays;
    # its progress lines ("zero length node found: Hips") are not the user's business
    with undone_on_error(), kept_selection(), contextlib.redirect_stdout(io.StringIO()):
        try:
            result = bpy.ops.import_anim.bvh(filepath=src, global_scale=float(scale),
                                             frame_start=int(frame_start), target="ARMATURE",
                                             rotate_mode=rotate_mode,
                                             update_scene_fps=bool(update_scene),
                                             update_scene_duration=bool(update_scene))
        except RuntimeError as e:   # the importer's own exception, passed on by the operator
            said = str(e).strip().splitlines()
            raise InputError(f"Blender's BVH importer cannot read it "
                             f"({said[-1] if said else e})", source=src) from None
    if "FINISHED" not in result:
        raise InputError(f"Blender's BVH importer failed ({result})", source=src)
    new = [ob for ob in bpy.data.objects if ob not in before and ob.type == "ARMATURE"]
    if len(new) != 1:
        raise InputError(f"Blender's BVH importer made {len(new)} armatures", source=src)
    return new[0]


def bone_names(armature):
    """Bone names of `armature` in Blender's pose-bone order (list of str)."""
    return [pb.name for pb in armature.pose.bones]


def scene_frame_range(scene=None):
    """(first, last) scene frames, inclusive."""
    scene = bpy.context.scene if scene is None else scene
    return scene.frame_start, scene.frame_end


def _world_points(armature, attr):
    """(B, 3) world positions of pose-bone `attr` ('head' or 'tail') at the current frame."""
    bones = armature.pose.bones
    buf = np.empty(len(bones) * 3, dtype=np.float32)
    bones.foreach_get(attr, buf)
    m = np.array(armature.matrix_world, dtype=float)
    local = buf.reshape(-1, 3).astype(float)
    return local @ m[:3, :3].T + m[:3, 3]


def joint_positions(armature, names, frames, *, scene=None):
    """World joint positions of an armature over scene frames.

    Parameters
    ----------
    armature : bpy.types.Object of type 'ARMATURE'
    names : sequence of J point names, the order of the output: a bone name
        for its pose-bone head, or ``"Bone.tip"`` for its tail (the end site
        of a leaf bone), as in core's part maps.
    frames : (T,) sequence of int scene frames.
    scene : bpy.types.Scene, keyword-only; default the current scene.

    Returns
    -------
    (T, J, 3) ndarray, world positions, metres (the scene's frame is restored).
    """
    if armature is None or getattr(armature, "type", None) != "ARMATURE":
        raise InputError(f"{getattr(armature, 'name', armature)!r} is not an armature")
    scene = bpy.context.scene if scene is None else scene
    order = {n: k for k, n in enumerate(bone_names(armature))}
    idx, is_tail = [], []
    for n in names:
        bone, tail = n, False
        if n not in order and n.endswith(".tip"):
            bone, tail = n[:-4], True
        if bone not in order:
            raise InputError(f"armature {armature.name!r} has no bone {bone!r}")
        idx.append(order[bone])
        is_tail.append(tail)
    idx, is_tail = np.array(idx, dtype=np.intp), np.array(is_tail, dtype=bool)
    frames = [int(f) for f in frames]
    out = np.empty((len(frames), len(idx), 3))

    def read(k):
        out[k] = _world_points(armature, "head")[idx]
        if is_tail.any():
            out[k, is_tail] = _world_points(armature, "tail")[idx[is_tail]]

    at_frames(armature, scene, frames, read)
    return out


def at_frames(armature, scene, frames, read):
    """Call ``read(k)`` with the scene at each of `frames` (scene frames) in turn,
    the armature's action played there; the scene's frame and the armature's
    unkeyed pose are put back after (:func:`kept_pose`). InputError first when
    Blender does not play the armature (:func:`check_evaluated`)."""
    check_evaluated(armature)
    current = scene.frame_current
    with kept_pose(armature):
        try:
            for k, f in enumerate(frames):
                scene.frame_set(int(f))
                read(k)
        finally:
            scene.frame_set(current)
