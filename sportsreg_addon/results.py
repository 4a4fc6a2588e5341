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
  error) and on the performer object (the total), keyframed per frame;
* the performer's segment boundaries, as scene frames, in the collection's
  ``sportsreg_boundaries`` (:func:`mark_segments` puts them on the timeline as
  markers ``sportsreg:seg N`` when the user asks: the timeline is the scene's);
* an orthographic camera with the video as background image;
* the per-part rows of the panel's results list.

Keys are written through Blender 5.0's slotted actions (layer > keyframe strip >
channelbag), in bulk: ``keyframe_points.add(n)`` + ``foreach_set("co", ...)``.

Video frame t' is scene frame ``frame_start + t'``; reference frame t is
scene frame ``reference_start + t`` (the reference action's first frame).

The pure parts (posture solving, overlay drawing) need no bpy.
"""

import json
import os
import warnings as warnings_module

import numpy as np

from ..core import rotations as rot
from ..core.errors import InputError

__all__ = ["SCHEMA", "COLLECTION", "ERROR_PROP", "BOUNDARIES_PROP", "MARKER_PREFIX",
           "load_result", "check_result", "mark_segments",
           "result_arrays", "solve_rotations", "rigid_rotation", "error_colours", "draw_overlay",
           "write_overlay_video", "apply_result", "write_fcurves"]

SCHEMA = "sportsreg.result/1"
COLLECTION = "SportsReg Results"
ERROR_PROP = "sportsreg_error_deg"
MARKER_PREFIX = "sportsreg:seg"
BOUNDARIES_PROP = "sportsreg_boundaries"


# ---------------------------------------------------------------------------
# the result file (pure)

def load_result(path):
    """Read and check a result.json -> dict."""
    try:
        with open(path, encoding="utf-8") as f:
            data = json.load(f)
    except OSError as e:
        raise InputError(f"cannot read result: {e.strerror}", source=os.fspath(path)) from None
    except json.JSONDecodeError as e:
        raise InputError(f"not valid JSON: {e.msg}", source=os.fspath(path),
                         line=e.lineno) from None
    check_result(data, source=os.fspath(path))
    return data


def check_result(data, *, source="result"):
    """InputError naming the first problem of a result dict.

    Checks what :func:`apply_result` reads, types and shapes included, so that
    a damaged file is refused before anything is added to the scene.
    """
    if not isinstance(data, dict) or data.get("schema") != SCHEMA:
        got = data.get("schema") if isinstance(data, dict) else type(data).__name__
        raise InputError(f"not a {SCHEMA} file (schema {got!r})", source=source)
    for key in ("joints", "parts", "frames"):
        if not data.get(key) or not isinstance(data[key], list):
            raise InputError(f"result has no list {key!r}", source=source)
    joints = data["joints"]
    n_ref = _section(data, "reference", source).get("frames")
    if n_ref is not None and not _whole(n_ref, 1):
        raise InputError(f"reference.frames must be a whole number >= 1, got {n_ref!r}",
                         source=source)
    n_video = _section(data, "video", source).get("frames")
    if n_video is not None and not _whole(n_video, 1):
        raise InputError(f"video.frames must be a whole number >= 1, got {n_video!r}",
                         source=source)
    seen = set()
    for k, fr in enumerate(data["frames"]):
        if not isinstance(fr, dict):
            raise InputError(f"frame entry {k} is not an object", source=source)
        for key in ("t", "reference_frame", "error_deg", "positions"):
            if key not in fr:
                raise InputError(f"frame entry {k} has no {key!r}", source=source)
        t = fr["t"]  # a video frame: with a frame range, not below video.frames
        if not _whole(t, 0):
            raise InputError(f"frame entry {k}: t must be a whole number >= 0, got {t!r}",
                             source=source)
        if t in seen:
            raise InputError(f"frame entry {k}: a second entry for video frame {t}",
                             source=source)
        seen.add(t)
        c = fr["reference_frame"]
        if not _whole(c, 0) or (n_ref is not None and c >= n_ref):
            span = "" if n_ref is None else f" below reference.frames ({n_ref})"
            raise InputError(f"video frame {t}: reference_frame must be a whole number >= 0"
                             f"{span}, got {c!r}", source=source)
        if not _finite(fr["error_deg"]):
            raise InputError(f"video frame {t}: error_deg must be a number, got "
                             f"{fr['error_deg']!r}", source=source)
        errors = fr.get("part_error_deg", {})
        bad = ([None] if not isinstance(errors, dict) else
               [p for p, v in errors.items() if v is not None and not _finite(v)])
        if bad:
            raise InputError(f"video frame {t}: part_error_deg must map parts to numbers",
                             source=source)
        for key in ("positions", "reference_positions", "rotations"):
            if key not in fr and key != "positions":
                continue
            where = fr[key]
            if not isinstance(where, dict):
                raise InputError(f"video frame {t}: {key} is not an object", source=source)
            missing = [j for j in joints if j not in where]
            if missing:
                raise InputError(f"video frame {t}: {key} has no entry for joint "
                                 f"{missing[0]!r}", source=source)
            sizes = (3,) if key != "rotations" else (4, 9)
            for j in joints:
                if not _numbers(where[j], sizes):
                    raise InputError(f"video frame {t}: {key} of joint {j!r} must be "
                                     f"{' or '.join(map(str, sizes))} numbers, got "
                                     f"{where[j]!r}", source=source)
    bounds = _section(data, "boundaries", source)
    for side in ("reference", "performer"):
        values = bounds.get(side, [])
        if not isinstance(values, list) or not all(_whole(v, 0) for v in values):
            raise InputError(f"boundaries.{side} must be a list of frames (whole numbers "
                             f">= 0), got {values!r}", source=source)
    mean = _section(data, "summary", source).get("mean_error_deg")
    if mean is not None and not _finite(mean):
        raise InputError(f"summary.mean_error_deg must be a number, got {mean!r}",
                         source=source)


def _section(data, key, source):
    """data[key] as a dict ({} when absent); InputError when it is something else."""
    value = data.get(key, {})
    if value is None:
        return {}
    if not isinstance(value, dict):
        raise InputError(f"{key!r} must be an object, got {type(value).__name__}", source=source)
    return value


def _whole(v, least):
    """v is an int (not a bool) >= least."""
    return isinstance(v, int) and not isinstance(v, bool) and v >= least


def _finite(v):
    """v is a finite int or float (not a bool)."""
    return isinstance(v, (int, float)) and not isinstance(v, bool) and np.isfinite(v)


def _numbers(v, sizes):
    """v is a list of finite numbers, of one of the lengths `sizes` (nested lists flattened)."""
    flat = v
    if isinstance(v, list) and v and all(isinstance(r, list) for r in v):
        flat = [x for r in v for x in r]
    return isinstance(flat, list) and len(flat) in sizes and all(_finite(x) for x in flat)


def result_arrays(data, names):
    """Arrays of a result over joints `names` (in that order).

    Returns
    -------
    dict with t (T',) int, reference_frame (T',) int, error (T',),
    part_error (T', P) (NaN where missing), positions (T', J, 3),
    reference_positions (T', J, 3) or None, rotations (T', J, 3, 3) or None
    (from an optional per-frame ``"rotations": {joint: 3x3 or [w, x, y, z]}``).
    """
    frames = sorted(data["frames"], key=lambda f: f["t"])
    parts = data["parts"]
    t = np.array([f["t"] for f in frames], dtype=np.intp)   # unique: check_result
    pos = np.array([[f["positions"][n] for n in names] for f in frames], dtype=float)
    ref = None
    if all("reference_positions" in f for f in frames):
        ref = np.array([[f["reference_positions"][n] for n in names] for f in frames],
                       dtype=float)
    rots = None
    if all("rotations" in f for f in frames):
        raw = np.array([[f["rotations"][n] for n in names] for f in frames], dtype=float)
        rots = rot.quat_to_matrix(raw) if raw.shape[-1] == 4 else raw.reshape(
            raw.shape[:2] + (3, 3))
    part_error = np.array([[f.get("part_error_deg", {}).get(p, np.nan) for p in parts]
                           for f in frames], dtype=float)
    return {"t": t, "reference_frame": np.array([f["reference_frame"] for f in frames],
                                                 dtype=np.intp),
            "error": np.array([f["error_deg"] for f in frames], dtype=float),
            "part_error": part_error, "positions": pos, "reference_positions": ref,
            "rotations": rots}


# ---------------------------------------------------------------------------
# postures from joint positions (pure)

def solve_rotations(skeleton, positions, reference_local, *, eps=1e-6):
    """Local rotations that put `skeleton`'s joints at `positions`.

    Each bone is aimed at its child (the smallest rotation from the reference's
    bone direction, so the reference's twist is kept); a joint with several
    non-collinear children takes the rotation that best fits all of them
    (Kabsch); a leaf keeps the reference's local rotation.

    Parameters
    ----------
    skeleton : core Skeleton (J joints)
    positions : (T, J, 3) wanted world joint positions.
    reference_local : (T, J, 3, 3) the reference's local rotations at the
        matching frames (for twist and leaves).

    Returns
    -------
    (T, J, 3, 3) local rotations; with ``positions[:, 0]`` as root, forward
    kinematics gives back `positions` wherever the bone lengths agree.
    """
    positions = np.asarray(positions, dtype=float)
    ref = np.asarray(reference_local, dtype=float)
    sk = skeleton
    g_ref, _ = sk.forward_kinematics(ref, positions[:, 0])
    g = np.empty_like(ref)
    local = np.empty_like(ref)
    length = sk.bone_lengths()
    for j in range(sk.n_joints):
        q = sk.parents[j]
        kids = [c for c in sk.children(j) if length[c] > eps]
        if not kids:
            g[:, j] = ref[:, j] if q < 0 else g[:, q] @ ref[:, j]
        else:
            want = positions[:, kids] - positions[:, j, None]          # (T, C, 3)
            have = np.einsum("tab,cb->tca", g_ref[:, j], sk.offsets[kids])  # ref dirs
            # Kabsch: rotation R with R have ~ want, for several children
            h = np.einsum("tca,tcb->tab", want, have)
            u, s, vt = np.linalg.svd(h)
            d = np.sign(np.linalg.det(u @ vt))
            fix = np.ones_like(s)
            fix[:, 2] = d
            kabsch = (u * fix[:, None, :]) @ vt
            # one child (or collinear children): aim the mean direction
            aim = rot.rotation_between(have.sum(1), want.sum(1))
            multi = (len(kids) > 1) & (s[:, 1] > 1e-3 * np.maximum(s[:, 0], 1e-300))
            r = np.where(multi[:, None, None], kabsch, aim)
            g[:, j] = r @ g_ref[:, j]
        local[:, j] = g[:, j] if q < 0 else np.swapaxes(g[:, q], -1, -2) @ g[:, j]
    return local


def rigid_rotation(a, b):
    """(T, 3, 3) rotations R minimising sum_j |R a_j - b_j|^2 (Kabsch), for (T, J, 3) a, b."""
    h = np.einsum("tja,tjb->tab", np.asarray(b, dtype=float), np.asarray(a, dtype=float))
    u, _, vt = np.linalg.svd(h)
    d = np.sign(np.linalg.det(u @ vt))
    u[:, :, 2] *= d[:, None]
    return u @ vt


def error_colours(error_deg, *, worst=30.0):
    """(...,) degrees -> (..., 3) RGB in [0, 1]: green (0) via yellow to red (>= worst)."""
    u = np.clip(np.nan_to_num(np.asarray(error_deg, dtype=float)) / worst, 0.0, 1.0)
    return np.stack([np.clip(2 * u, 0, 1), np.clip(2 - 2 * u, 0, 1), np.full_like(u, 0.1)],
                    -1)


# ---------------------------------------------------------------------------
# overlay video (pure: OpenCV)

def draw_overlay(image, performer_xy, parents, *, ghost_xy=None, label=None,
                 performer_colour=(40, 220, 255), ghost_colour=(255, 160, 60),
                 thickness=2):
    """Draw skeletons on a BGR image (a copy is returned).

    Parameters
    ----------
    image : (H, W, 3) uint8 BGR (a (H, W) mask is converted).
    performer_xy : (J, 2) pixel positions of the recovered posture.
    parents : (J,) intp parent indices (-1 for the root).
    ghost_xy : (J, 2), optional, the expert's posture, drawn beneath.
    label : str, optional, written in the top-left corner.
    """
    import cv2
    img = np.asarray(image)
    if img.ndim == 2:
        img = cv2.cvtColor(img.astype(np.uint8), cv2.COLOR_GRAY2BGR)
    out = np.ascontiguousarray(img, dtype=np.uint8).copy()
    parents = np.asarray(parents)
    child = np.flatnonzero(parents >= 0)
    for xy, colour, thick in ((ghost_xy, ghost_colour, max(1, thickness - 1)),
                              (performer_xy, performer_colour, thickness)):
        if xy is None:
            continue
        xy = np.asarray(xy, dtype=float)
        ok = np.all(np.isfinite(xy), axis=1)
        pts = np.round(np.nan_to_num(xy)).astype(np.int32)
        for c in child[ok[child] & ok[parents[child]]]:
            cv2.line(out, tuple(pts[parents[c]]), tuple(pts[c]), colour, thick, cv2.LINE_AA)
        for p in pts[ok]:
            cv2.circle(out, tuple(p), thick + 1, colour, -1, cv2.LINE_AA)
    if label:
        cv2.putText(out, label, (8, 20), cv2.FONT_HERSHEY_SIMPLEX, 0.5, (255, 255, 255), 1,
                    cv2.LINE_AA)
    return out


def write_overlay_video(data, video_path, out_path, parents, names):
    """Write `video_path`'s frames with the result's skeletons drawn -> frame count.

    The recovered posture and the expert's ghost (``reference_positions``) are
    projected with the result's camera, taken from the size the video was
    registered at to its own frames (read as the registration read them: the
    file's rotation metadata, then the result's ``video.rotate``).
    """
    from ..core.io import atomic_path, check_output_file
    from ..core.video import open_video
    out_path = check_output_file(out_path, "the overlay video")
    if os.path.exists(out_path) and os.path.exists(video_path) \
            and os.path.samefile(out_path, video_path):
        raise InputError("the overlay video would be written over the video it is drawn "
                         "on: choose another file", source=out_path)
    video = data["video"]
    clip = open_video(video_path, fps=video.get("fps"), rotate=int(video.get("rotate", 0)))
    with atomic_path(out_path) as tmp:  # the user's file, if any, stays until the end
        n = _write_overlay(clip, data, tmp, out_path, parents, names)
        if n == 0:
            raise InputError("the video has no frames", source=os.fspath(video_path))
    return n


def _write_overlay(clip, data, tmp, out_path, parents, names):
    """:func:`write_overlay_video`'s frames, from an open clip into the file `tmp`
    that becomes `out_path` -> their count."""
    import cv2
    from ..core.camera import Camera
    cam = Camera.from_dict(data["camera"])
    if tuple(clip.size) != tuple(cam.size):
        cam = cam.scaled(clip.size[0] / cam.size[0])
    arr = result_arrays(data, names)
    perf = cam.project(arr["positions"])
    ghost = None if arr["reference_positions"] is None else cam.project(
        arr["reference_positions"])
    by_t = {int(t): k for k, t in enumerate(arr["t"])}
    writer, n = None, 0
    try:
        for t, rgb in enumerate(clip):
            frame = cv2.cvtColor(rgb, cv2.COLOR_RGB2BGR)
            k = by_t.get(t)
            if k is not None:
                frame = draw_overlay(frame, perf[k], parents,
                                     ghost_xy=None if ghost is None else ghost[k],
                                     label=f"t'={t}  C={arr['reference_frame'][k]}  "
                                           f"err={arr['error'][k]:.1f} deg")
            if writer is None:
                h, w = frame.shape[:2]
                writer = cv2.VideoWriter(tmp, cv2.VideoWriter_fourcc(*"mp4v"), clip.fps, (w, h))
                if not writer.isOpened():
                    raise InputError("cannot write the video", source=os.fspath(out_path))
            writer.write(frame)
            n += 1
    finally:
        if writer is not None:
            writer.release()
    return n


# ---------------------------------------------------------------------------
# Blender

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
    """
    frames = np.asarray(frames, dtype=np.float32)
    n = len(frames)
    interp = {"CONSTANT": 0, "LINEAR": 1, "BEZIER": 2}[interpolation]
    modes = np.full(n, interp, dtype=np.int32)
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


def _error_property(owner, description):
    owner[ERROR_PROP] = 0.0
    owner.id_properties_ui(ERROR_PROP).update(description=f"SportsReg: {description}, "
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
    frame_start : int, optional; scene frame of video frame 0 (default the
        clip's frame_start, else the scene's).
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
    if frame_start is None:
        frame_start = clip.frame_start if clip is not None else scene.frame_start
    frames = frame_start + arr["t"]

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

    with _undone_on_error():
        return _add_result(context, result, reference_armature, names, skeleton, arr, frames,
                           frame_start, rotations, ref_motion, clip, load_video,
                           collection_name, source, warnings)


_ADDED_KINDS = ("collections", "objects", "armatures", "cameras", "actions", "movieclips")


class _undone_on_error:
    """Context manager: when its body raises, the datablocks it added to the
    file are removed again, so a failed load leaves the file as it was."""

    def __enter__(self):
        import bpy
        self.before = {kind: set(getattr(bpy.data, kind)) for kind in _ADDED_KINDS}
        return self

    def __exit__(self, kind, value, tb):
        if kind is None:
            return False
        import bpy
        for name in _ADDED_KINDS:  # users first (objects before their data)
            store = getattr(bpy.data, name)
            for block in [b for b in store if b not in self.before[name]]:
                store.remove(block)
        return False


def _add_result(context, result, reference_armature, names, skeleton, arr, frames,
                frame_start, rotations, ref_motion, clip, load_video, collection_name,
                source, warnings):
    """:func:`apply_result`'s additions to the file, its inputs checked -> its dict."""
    import bpy
    from . import body_model
    scene = context.scene
    collection = bpy.data.collections.new(collection_name)
    scene.collection.children.link(collection)
    collection["sportsreg_source"] = source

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
            error_channels.append((f'pose.bones["{_escape(name)}"]["{ERROR_PROP}"]', 0,
                                   "Error", np.nan_to_num(bone_err[:, j])))
    _error_property(performer, "total posture error of the frame")
    error_channels.append((f'["{ERROR_PROP}"]', 0, "Error", arr["error"]))
    q, loc = body_model.pose_channels(performer, rotations, arr["positions"][:, 0])
    _, bag = _slotted_action(performer, f"{performer.name} (SportsReg)")
    write_fcurves(bag, frames, _pose_channels(performer, names, q, loc, error_channels))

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
    write_fcurves(gbag, frames, _pose_channels(ghost, names, gq, gloc))

    # camera with the video behind
    video = result.get("video", {}).get("source", "")
    turned = int(result.get("video", {}).get("rotate") or 0)
    if turned:  # registered on frames turned by the user, which Blender shows unturned
        warnings.append(f"the clip was turned {turned}° for the registration, and Blender "
                        "shows it as stored: the camera has no background; Export Overlay "
                        "Video draws the result on the turned clip")
        clip, load_video = None, False
    if clip is None and load_video and video and os.path.isfile(video):
        try:
            clip = bpy.data.movieclips.load(video, check_existing=True)
        except RuntimeError as e:
            warnings.append(f"video not loaded as background: {e}")
    camera = None
    if result.get("camera"):
        try:
            camera = _camera_object(result["camera"], clip, collection, "SportsReg Camera")
        except (KeyError, TypeError, ValueError) as e:
            warnings.append(f"camera not made: {e}")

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
        settings.mean_error_deg = float(result.get("summary", {}).get(
            "mean_error_deg", np.mean(arr["error"])))
        settings.result_path = source
        settings.result_collection = collection
    return {"collection": collection, "performer": performer, "ghost": ghost,
            "camera": camera, "markers": markers, "warnings": warnings}
