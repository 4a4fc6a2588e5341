"""A registration result as keyframed annotations in Blender, and back.

:func:`apply_result` reads a ``sportsreg.result/1`` dict (DESIGN.md) and adds,
in a new collection "SportsReg Results" and without touching anything of the
user's:

* a performer armature (a copy of the reference's) keyframed with the
  recovered posture per video frame, its bones coloured by error;
* the expert's ghost (another copy) retimed by C: the reference action sampled
  at C(t') per video frame, its root placed where the result's
  ``reference_positions`` put it (the expert under the rigid transform T);
* ``sportsreg_error_deg`` on every pose bone of the performer (its part's
  error) and on the performer object (the total), keyframed per frame; with
  criteria (``sportsreg register --criteria``) also ``sportsreg_domain_error_deg``
  on the performer object;
* where the performer was lost (``video.lost_frames``: no posture was
  registered there), ``sportsreg_lost`` on the performer object keyed 1 (else
  0), and every curve of the performer and the ghost holds its last registered
  key over those frames instead of ramping through them;
* the scene frame of video frame 0 (result.json's and errors.csv's ``t``
  count from it) in the collection's ``sportsreg_frame_start``, and the error
  curves grouped by body part in the Graph Editor ("Error: pelvis");
* the performer's segment boundaries, as scene frames, in the collection's
  ``sportsreg_boundaries`` (:func:`mark_segments` puts them on the timeline as
  markers ``sportsreg:seg N`` when the user asks: the timeline is the scene's);
* an orthographic camera with the video as background image;
* the per-part rows of the panel's results list, and its summary lines (the
  mean error, the criteria's, the segments performed with Free Order).

Keys are written through Blender 5.0's slotted actions (layer > keyframe strip >
channelbag), in bulk: ``keyframe_points.add(n)`` + ``foreach_set("co", ...)``.

Video frame t' is scene frame ``frame_start + t'``; reference frame t is
scene frame ``reference_start + t`` (the reference action's first frame).

The file itself is core's (:mod:`..core.report`: read and checked), and so
are the pure parts this draws on: the postures from joint positions
(:func:`..core.skeleton.solve_rotations`), the error colours and the overlay
video (:mod:`..core.overlay`).
"""

import os
import warnings as warnings_module
from types import SimpleNamespace

import numpy as np

from ..core.errors import InputError
from ..core.overlay import error_colours
from ..core.report import check_result, describe_order, result_arrays
from ..core.rotations import rigid_rotation
from ..core.segment import describe_frames
from ..core.skeleton import solve_rotations

__all__ = ["COLLECTION", "ERROR_PROP", "DOMAIN_PROP", "LOST_PROP", "FRAME_START_PROP",
           "BOUNDARIES_PROP", "MARKER_PREFIX", "mark_segments", "apply_result", "order_text",
           "write_fcurves"]

COLLECTION = "SportsReg Results"
ERROR_PROP = "sportsreg_error_deg"
DOMAIN_PROP = "sportsreg_domain_error_deg"   # with criteria (core.criteria)
LOST_PROP = "sportsreg_lost"                 # 1 on the frames where the performer was lost
FRAME_START_PROP = "sportsreg_frame_start"   # the scene frame of video frame 0
MARKER_PREFIX = "sportsreg:seg"
BOUNDARIES_PROP = "sportsreg_boundaries"


def order_text(result):
    """core.report.describe_order's line on a result's ``segments`` (Free Order), or ""
    for a result without them."""
    seg = result.get("segments")
    if seg is None:
        return ""
    # the file's own skipped and in_order: they hang on the open ends, which it does
    # not hold, so a SegmentOrder could not be rebuilt from it
    return describe_order(SimpleNamespace(
        segments=tuple(seg["order"]), skipped=tuple(seg["skipped"]),
        repeated=tuple(seg["repeated"]), in_order=seg.get("in_order") is True))


def _slotted_action(ob, name):
    """A new action with one layer, keyframe strip and slot for `ob`, assigned to it.

    -> (action, channelbag). (Blender 4.2/4.3 have no slotted actions; there
    the legacy action's F-curves stand in for the channelbag.)
    """
    import bpy
    action = bpy.data.actions.new(name)
    ad = ob.animation_data or ob.animation_data_create()
    if not hasattr(action, "layers"):  # Blender < 4.4
        ad.action = action
        return action, _LegacyBag(action)
    slot = action.slots.new(id_type="OBJECT", name=ob.name)
    layer = action.layers.new("Layer")
    strip = layer.strips.new(type="KEYFRAME")
    bag = strip.channelbag(slot, ensure=True)
    ad.action = action
    ad.action_slot = slot
    return action, bag


class _LegacyBag:
    """The channelbag interface write_fcurves uses, over a Blender 4.2/4.3 action."""

    def __init__(self, action):
        self.fcurves = self
        self._fcurves = action.fcurves

    def new(self, data_path, index=0, group_name=""):
        return self._fcurves.new(data_path, index=index, action_group=group_name)


def write_fcurves(bag, frames, channels, *, interpolation="LINEAR"):
    """Bulk keyframes: one F-curve per channel, one key per frame.

    Parameters
    ----------
    bag : bpy.types.ActionChannelbag
    frames : (N,) scene frames.
    channels : iterable of (data_path, index, group, (N,) values).
    interpolation : "CONSTANT", "LINEAR" or "BEZIER", or (N,) of them, key by key.
    """
    frames = np.asarray(frames, dtype=np.float32)
    n = len(frames)
    codes = {"CONSTANT": 0, "LINEAR": 1, "BEZIER": 2}
    modes = np.array([codes[m] for m in np.broadcast_to(np.asarray(interpolation), (n,))],
                     dtype=np.int32)
    for path, index, group, values in channels:
        fc = bag.fcurves.new(path, index=index, group_name=group)
        fc.keyframe_points.add(n)
        co = np.empty((n, 2), dtype=np.float32)
        co[:, 0] = frames
        co[:, 1] = values
        fc.keyframe_points.foreach_set("co", co.ravel())
        fc.keyframe_points.foreach_set("interpolation", modes)
        fc.update()


def _pose_channels(ob, names, quats, location, extra=()):
    """Channels (for write_fcurves) of quaternion rotations + root location."""
    for j, name in enumerate(names):
        path = f'pose.bones["{_escape(name)}"]'
        for i in range(4):
            yield f"{path}.rotation_quaternion", i, name, quats[:, j, i]
    root = f'pose.bones["{_escape(names[0])}"].location'
    for i in range(3):
        yield root, i, names[0], location[:, i]
    yield from extra


def _escape(name):
    return name.replace("\\", "\\\\").replace('"', '\\"')


def _copy_armature(reference, name, collection):
    """A copy of the reference armature object and data, unanimated, rest pose."""
    ob = reference.copy()
    ob.data = reference.data.copy()
    ob.data.name = name
    ob.name = name
    ob.animation_data_clear()
    ob.parent = None
    ob.matrix_world = reference.matrix_world
    for key in list(ob.keys()):
        del ob[key]
    for pb in ob.pose.bones:  # the keys alone drive the copy (no IK, no drivers)
        for con in list(pb.constraints):
            pb.constraints.remove(con)
    ob.constraints.clear()
    collection.objects.link(ob)
    ob.select_set(False)  # the copy took the reference's selection
    n = len(ob.pose.bones)
    ob.pose.bones.foreach_set("rotation_mode", np.zeros(n, dtype=np.int32))  # QUATERNION
    ob.pose.bones.foreach_set("location", np.zeros(3 * n, dtype=np.float32))
    ob.pose.bones.foreach_set("scale", np.ones(3 * n, dtype=np.float32))
    ob.show_in_front = True
    return ob


def mark_segments(scene, collection):
    """Markers ``sportsreg:seg N`` at the segment boundaries of a result's collection,
    in place of those of an earlier one -> the frames."""
    from .blender_io import replace_markers
    if collection is None or BOUNDARIES_PROP not in collection:
        raise InputError(f"{getattr(collection, 'name', collection)!r} is not a SportsReg "
                         "result collection: load or register a result first")
    frames = [int(f) for f in collection[BOUNDARIES_PROP]]
    replace_markers(scene, MARKER_PREFIX, frames)
    return frames


def _camera_object(cam_dict, clip, collection, name, distance=50.0):
    """An orthographic camera following core.camera's conventions, video as background.

    (render.make_camera does the same but links into the scene and makes it the
    scene camera; here nothing of the scene changes.)
    """
    import bpy
    from mathutils import Matrix
    from ..core.camera import Camera
    cam = Camera.from_dict(cam_dict)
    w, h = cam.size
    r, u, f = cam.rotation
    a = ((w - 1) / 2.0 - cam.offset[0]) / cam.scale
    b = (cam.offset[1] - (h - 1) / 2.0) / cam.scale
    m = np.eye(4)
    m[:3, 0], m[:3, 1], m[:3, 2], m[:3, 3] = r, u, -f, a * r + b * u - distance * f
    data = bpy.data.cameras.new(name)
    data.type = "ORTHO"
    data.sensor_fit = "HORIZONTAL"
    data.ortho_scale = w / cam.scale
    data.clip_start, data.clip_end = 0.01, 2 * distance
    ob = bpy.data.objects.new(name, data)
    ob.matrix_world = Matrix(m.tolist())
    collection.objects.link(ob)
    if clip is not None:
        bg = data.background_images.new()
        bg.source = "MOVIE_CLIP"
        bg.clip = clip
        bg.use_camera_clip = False
        bg.alpha = 1.0
        data.show_background_images = True
    return ob


def video_size(result):
    """(w, h) of a result's video in its own pixels (before it was shrunk to the
    working size), of the camera's aspect; the camera's size in older results."""
    return tuple(int(v) for v in (result.get("video", {}).get("source_size")
                                  or result["camera"]["size"]))


def frame_fits(scene, size):
    """Whether the scene's output frame (which a camera frames, and into which Blender
    fits the clip behind it) has the shape of images of `size` (w, h), within 1 %."""
    r = scene.render
    out_w, out_h = r.resolution_x * r.pixel_aspect_x, r.resolution_y * r.pixel_aspect_y
    return abs((out_w / out_h) / (size[0] / size[1]) - 1.0) <= 0.01


def view_problems(scene, result):
    """Warnings (list of str) when the scene's output frame has another shape than
    the video: the result's camera frames the video's width, and Blender fits
    the clip behind it into the output frame, so the performer would be drawn
    larger or smaller than the person in the video. The scene is the user's and
    is left as it is."""
    w, h = video_size(result)
    if frame_fits(scene, (w, h)):
        return []
    r = scene.render
    return [f"the scene's output is {r.resolution_x}x{r.resolution_y}, the video {w}x{h}: "
            "set Output > Format > Resolution to the video's size (and Pixel Aspect to 1) "
            "for the SportsReg Camera to show the performer on the video behind it"]


def _holds(frames, lost):
    """(N,) key interpolations: CONSTANT for a key that a lost frame follows
    before the next key (the curve holds it, not ramps through the gap), else
    LINEAR."""
    frames = np.asarray(frames)
    nxt = np.r_[frames[1:], np.inf]
    # lost frames before the next key outnumber those up to this one
    gap = np.searchsorted(lost, nxt, side="left") > np.searchsorted(lost, frames, side="right")
    return np.where(gap, "CONSTANT", "LINEAR")


def _error_property(owner, description, prop=ERROR_PROP):
    owner[prop] = 0.0
    owner.id_properties_ui(prop).update(description=f"SportsReg: {description}, "
                                        "degrees", min=0.0, soft_max=90.0)


def _part_of_joints(skeleton, parts):
    """(J,) index into `parts` of each joint's body part (-1 where unknown)."""
    from ..core.body import Body
    try:
        body = Body.from_skeleton(skeleton)
    except InputError:
        return -np.ones(skeleton.n_joints, dtype=np.intp)
    where = {p: k for k, p in enumerate(parts)}
    return np.array([where.get(body.names[p], -1) for p in body.joint_part], dtype=np.intp)


def _check_proportions(result, armature, names, parents, tolerance=0.1):
    """InputError when the result's expert has other proportions than `armature`:
    a result registered against another person's take with the same bone names
    (CMU's) passes the names check and gave non-finite keys where a bone of
    the armature has no length in the result. Bone lengths are compared as
    ratios to their median, so a uniform scale (another import unit) passes."""
    first = next((f["reference_positions"] for f in result["frames"]
                  if "reference_positions" in f), None)
    if first is None:
        return
    rest = {b.name: np.array(b.head_local, dtype=float) for b in armature.data.bones}
    pairs = [(n, names[p]) for n, p in zip(names, parents) if p >= 0]
    want = np.array([np.linalg.norm(rest[n] - rest[q]) for n, q in pairs])
    got = np.array([np.linalg.norm(np.subtract(first[n], first[q])) for n, q in pairs])
    ok = want > 0.02 * want.max()
    if not ok.any():
        return
    ratio = got[ok] / want[ok]
    off = np.abs(ratio / max(np.median(ratio), 1e-12) - 1.0)
    if off.max() > tolerance:
        worst = [n for (n, _), keep in zip(pairs, ok) if keep][int(np.argmax(off))]
        raise InputError(f"the result's expert has other proportions than armature "
                         f"{armature.name!r}: {int((off > tolerance).sum())} of its bones "
                         f"differ in length by more than {tolerance:.0%} (bone {worst!r} by "
                         f"{off.max():.0%}): it was registered against another skeleton; "
                         "apply it to the armature it was registered against")


def apply_result(context, result, reference_armature, *, clip=None, frame_start=None,
                 rotations=None, action=None, load_video=True, collection_name=COLLECTION,
                 source=""):
    """Add a result to the file as keyframed annotations (see the module notes).

    Parameters
    ----------
    context : bpy.types.Context
    result : dict, ``sportsreg.result/1``.
    reference_armature : bpy.types.Object, the expert's armature with its action;
        joint names of the result must be its bones.
    clip : bpy.types.MovieClip, optional; the video for the camera background.
    load_video : bool; without `clip`, load the result's video file (when it
        exists) as a new movie clip for the background.
    frame_start : int, optional; scene frame of video frame 0 (default where the
        clip shows it: its Start Frame less its Frame Offset; else the scene's start).
    rotations : (T', J, 3, 3), optional; performer local rotations in the
        result's frame order and joint order of :func:`body_model.bone_order`.
        Default: the result's own ``rotations`` when it has them, else solved
        from ``positions`` (:func:`solve_rotations`).
    action : bpy.types.Action, optional; the reference motion when it is not the
        armature's assigned action.
    collection_name : str; a new collection of this name (Blender adds .001...).

    Returns
    -------
    dict: collection, performer, ghost, camera (objects), markers (scene
    frames of the performer's segment boundaries), warnings (list of str).
    """
    from . import body_model

    check_result(result, source=source or "result")
    scene = context.scene
    names, parents, _ = body_model.bone_order(reference_armature)
    have = set(names)
    missing = [j for j in result["joints"] if j not in have]
    if missing:
        raise InputError(f"the result's joint {missing[0]!r} is not a bone of "
                         f"{reference_armature.name!r}: apply it to the armature it was "
                         "registered against")
    extra = [n for n in names if n not in set(result["joints"])]
    if extra:
        raise InputError(f"armature {reference_armature.name!r} has bones the result does "
                         f"not ({', '.join(extra[:4])}): apply it to the armature it was "
                         "registered against")
    _check_proportions(result, reference_armature, names, parents)
    action = body_model.armature_action(reference_armature, action)
    ref_frames = body_model.action_frames(action)
    ref_start = ref_frames.start
    arr = result_arrays(result, names)
    warnings = []
    n_ref = (result.get("reference") or {}).get("frames") or len(ref_frames)
    if n_ref != len(ref_frames):
        warnings.append(f"the result was registered against a reference of {n_ref} frames; "
                        f"action {action.name!r} has {len(ref_frames)}: the expert ghost "
                        "may be out of step")
    c = np.clip(arr["reference_frame"], 0, len(ref_frames) - 1)
    # the expert at C(t'), read from Blender (the keys of the reference action)
    ref_motion = body_model.read_motion(reference_armature, frames=ref_start + c,
                                        scene=scene, action=action)
    skeleton = ref_motion.skeleton
    if rotations is None:
        rotations = arr["rotations"]
    if rotations is None:
        rotations = solve_rotations(skeleton, arr["positions"], ref_motion.rotations)
    rotations = np.asarray(rotations, dtype=float)
    if rotations.shape != ref_motion.rotations.shape:
        raise InputError(f"rotations must be {ref_motion.rotations.shape}, got "
                         f"{rotations.shape}")

    from .blender_io import undone_on_error
    with undone_on_error():
        return _add_result(context, result, reference_armature, names, skeleton, arr,
                           frame_start, rotations, ref_motion, clip, load_video,
                           collection_name, source, warnings)


def _add_result(context, result, reference_armature, names, skeleton, arr, frame_start,
                rotations, ref_motion, clip, load_video, collection_name, source, warnings):
    """:func:`apply_result`'s additions to the file, its inputs checked -> its dict."""
    import bpy
    from . import body_model
    scene = context.scene
    # the video: its clip sets where the keys go, and is behind the camera
    video = result.get("video", {}).get("source", "")
    turned = int(result.get("video", {}).get("rotate") or 0)
    if turned:  # registered on frames turned by the user, which Blender shows unturned
        warnings.append(f"the clip was turned {turned}° for the registration, and Blender "
                        "shows it as stored: the camera has no background; Export Overlay "
                        "Video draws the result on the turned clip")
    elif clip is None and load_video and video and os.path.isfile(video):
        had = list(bpy.data.movieclips)
        try:
            clip = bpy.data.movieclips.load(video, check_existing=True)
        except RuntimeError as e:
            warnings.append(f"video not loaded as background: {e}")
        else:
            if clip not in had:   # a clip of ours starts where the scene does
                clip.frame_start = scene.frame_start
    if frame_start is None:
        # a clip shows its file's frame t at scene frame start + t - offset (Blender's
        # Frame Offset), and the registration numbers the file's frames from 0
        frame_start = (clip.frame_start - clip.frame_offset if clip is not None
                       else scene.frame_start)
    frames = frame_start + arr["t"]
    first, last = int(frames.min()), int(frames.max())
    if first < scene.frame_start or last > scene.frame_end:
        # the scene is the user's: said, not changed
        warnings.append(f"the result covers scene frames {first}..{last}, beyond the scene's "
                        f"frame range {scene.frame_start}..{scene.frame_end}: set the scene's "
                        "Start and End to play all of it")

    collection = bpy.data.collections.new(collection_name)
    scene.collection.children.link(collection)
    collection["sportsreg_source"] = source
    # video frame t (result.json's and errors.csv's t) is scene frame frame_start + t
    collection[FRAME_START_PROP] = int(frame_start)

    # performer: recovered posture + error properties
    performer = _copy_armature(reference_armature, f"{reference_armature.name} performer",
                               collection)
    part_index = _part_of_joints(skeleton, result["parts"])
    if (part_index < 0).all():
        warnings.append("no part map matches the result's parts: per-bone errors not set")
    bone_err = np.where(part_index[None] >= 0,
                        arr["part_error"][:, np.maximum(part_index, 0)], np.nan)
    error_channels = []
    for j, name in enumerate(names):
        if part_index[j] >= 0:
            _error_property(performer.pose.bones[name],
                            f"posture error of part {result['parts'][part_index[j]]!r}")
            # grouped by part: the Graph Editor lists the bones of one part (which
            # hold one curve) under its name
            error_channels.append((f'pose.bones["{_escape(name)}"]["{ERROR_PROP}"]', 0,
                                   f"Error: {result['parts'][part_index[j]]}",
                                   np.nan_to_num(bone_err[:, j])))
    _error_property(performer, "total posture error of the frame")
    error_channels.append((f'["{ERROR_PROP}"]', 0, "Error", arr["error"]))
    if arr["domain"] is not None:
        name = result.get("summary", {}).get("domain", {}).get("name", "the criteria")
        _error_property(performer, f"domain error of the frame under {name}", DOMAIN_PROP)
        error_channels.append((f'["{DOMAIN_PROP}"]', 0, "Error", arr["domain"]))
    q, loc = body_model.pose_channels(performer, rotations, arr["positions"][:, 0])
    _, bag = _slotted_action(performer, f"{performer.name} (SportsReg)")
    lost = frame_start + np.unique(np.asarray(result.get("video", {}).get("lost_frames")
                                              or [], int))
    hold = _holds(frames, lost)
    write_fcurves(bag, frames, _pose_channels(performer, names, q, loc, error_channels),
                  interpolation=hold)
    if len(lost):
        # a flag the user can key on (drivers, the Graph Editor): no posture here
        performer[LOST_PROP] = 0
        performer.id_properties_ui(LOST_PROP).update(
            description="SportsReg: 1 where the performer was lost and nothing was "
                        "registered (the curves hold the last registered frame)", min=0, max=1)
        every = np.union1d(frames, lost)
        write_fcurves(bag, every, [(f'["{LOST_PROP}"]', 0, "Error",
                                    np.isin(every, lost).astype(float))],
                      interpolation="CONSTANT")
        warnings.append(f"the performer was lost on {len(lost)} video frame(s) (scene "
                        f"frames {describe_frames(lost)}): nothing is registered there; "
                        f"{LOST_PROP} is 1 on them and the result holds the registered "
                        "frame before (before the first, the first)")

    # bone colours by each part's mean error
    performer.data.show_bone_colors = True
    with warnings_module.catch_warnings():
        warnings_module.simplefilter("ignore", RuntimeWarning)  # a part without values
        mean_part = np.nanmean(arr["part_error"], axis=0)
    colours = error_colours(np.where(part_index >= 0, mean_part[np.maximum(part_index, 0)],
                                     np.nan))
    for j, name in enumerate(names):
        if part_index[j] >= 0:
            col = performer.pose.bones[name].color
            col.palette = "CUSTOM"
            col.custom.normal = colours[j]
            col.custom.select = np.minimum(colours[j] + 0.3, 1.0)
            col.custom.active = (1.0, 1.0, 1.0)

    # ghost: the reference motion retimed by C
    ghost = _copy_armature(reference_armature, f"{reference_armature.name} expert ghost",
                           collection)
    ghost.display_type = "WIRE"
    ghost_rot, ghost_root = ref_motion.rotations, ref_motion.root
    if arr["reference_positions"] is not None:
        # placed where the result puts the expert (under the rigid transform T,
        # beside the performer); every other joint keeps the action's rotation
        want = arr["reference_positions"]
        turn = rigid_rotation(ref_motion.positions() - ref_motion.root[:, None],
                              want - want[:, :1])
        ghost_rot = ghost_rot.copy()
        ghost_rot[:, 0] = turn @ ghost_rot[:, 0]
        ghost_root = want[:, 0]
    gq, gloc = body_model.pose_channels(ghost, ghost_rot, ghost_root)
    _, gbag = _slotted_action(ghost, f"{ghost.name} (SportsReg)")
    write_fcurves(gbag, frames, _pose_channels(ghost, names, gq, gloc), interpolation=hold)

    # camera with the video behind
    camera = None
    if result.get("camera"):
        try:
            camera = _camera_object(result["camera"], None if turned else clip, collection,
                                    "SportsReg Camera")
        except (KeyError, TypeError, ValueError) as e:
            warnings.append(f"camera not made: {e}")
    if camera is not None:
        warnings += view_problems(scene, result)

    # segment boundaries: kept with the result, on the timeline only on request
    markers = [int(frame_start + b) for b in result.get("boundaries", {}).get("performer", [])]
    collection[BOUNDARIES_PROP] = markers

    # the panel's list
    settings = getattr(scene, "sportsreg", None)
    if settings is not None:
        settings.results.clear()
        pe = arr["part_error"]
        for p, part in enumerate(result["parts"]):
            col = pe[:, p]
            if not np.isfinite(col).any():
                continue
            row = settings.results.add()
            row.name = part
            row.mean_deg = float(np.nanmean(col))
            worst = int(np.nanargmax(col))
            row.worst_deg = float(col[worst])
            row.worst_frame = int(frames[worst])
            row.worst_t = int(arr["t"][worst])
        settings.mean_error_deg = float(result.get("summary", {}).get(
            "mean_error_deg", np.mean(arr["error"])))
        domain = result.get("summary", {}).get("domain") or {}
        settings.domain_name = str(domain.get("name", ""))
        settings.domain_error_deg = float(domain.get("mean_error_deg", 0.0))
        settings.order_text = order_text(result)
        settings.result_path = source
        settings.result_collection = collection
    return {"collection": collection, "performer": performer, "ghost": ghost,
            "camera": camera, "markers": markers, "warnings": warnings}
