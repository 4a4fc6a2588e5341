"""Operators: gather settings, call one Blender I/O function or core, write back, report.

Core and the heavy modules are imported inside ``execute`` / ``invoke``, so
enabling the add-on is fast and a missing wheel gives a readable report.
Domain errors (:class:`InputError`, :class:`SportsRegError`) become
``self.report({'ERROR'}, ...)`` + ``{'CANCELLED'}``; anything else is a bug
and keeps its traceback.
"""

import os
import queue
import threading

import bpy
from bpy.props import BoolProperty, IntProperty, StringProperty

from .blender_io import check_evaluated, is_numbered_marker
from .props import PATH_OPTIONS

__all__ = ["RegistrationJob", "ModalRun", "Cancelled", "check_inputs", "clip_problems",
           "camera_problems", "duration_problems", "output_problems", "reference_fps",
           "registration_inputs", "run_registration", "settings_problems", "classes"]

REF_MARKER = "sportsreg:ref"


def _domain_errors():
    from ..core.errors import InputError, SportsRegError
    return (InputError, SportsRegError)


def _abs(path):
    return os.path.abspath(bpy.path.abspath(path)) if path else ""


def clip_video(clip):
    """The file or image folder core reads for a movie clip -> absolute path."""
    path = _abs(clip.filepath)
    return os.path.dirname(path) if clip.source == "SEQUENCE" else path


def _clip_of_result(clip, result):
    """The panel's `clip` when it can be the result's video, else None, and a warning
    (list of str): a result's own video that is there and is another file is not
    drawn over by another clip."""
    video = result.get("video", {}).get("source", "")
    if clip is None or not video or not os.path.exists(video):
        return clip, []
    mine = clip_video(clip)
    if os.path.exists(mine) and os.path.samefile(mine, video):
        return clip, []
    return None, [f"the panel's Clip {clip.name!r} ({mine}) is not the result's video, "
                  f"{video}: that one is behind the result's camera"]


def _scene_fps(scene):
    return scene.render.fps / scene.render.fps_base


# ---------------------------------------------------------------------------
# checks shared by the UI and the headless command line

def clip_fps(clip, scene):
    """A movie clip's frame rate: the file's, or for an image sequence (which Blender
    gives 0 fps) the scene's, at which Blender plays it."""
    return _scene_fps(scene) if clip.source == "SEQUENCE" else clip.fps


def clip_problems(clip, scene):
    """Why a movie clip cannot be registered in `scene` (list of str, empty if it can)."""
    path = _abs(clip.filepath)
    if not os.path.isfile(path) and not os.path.isdir(path):
        return [f"movie clip {clip.name!r}: cannot read {path!r}"]
    fps = clip_fps(clip, scene)
    if clip.frame_duration <= 0 or clip.size[0] == 0 or fps <= 0:
        return [f"movie clip {clip.name!r}: Blender cannot decode {path!r}"]
    if clip.source == "SEQUENCE":   # core reads the folder: it must hold the clip's frames
        from ..core.video import IMAGE_SUFFIXES, list_images
        folder = clip_video(clip)
        images = list_images(folder, IMAGE_SUFFIXES)
        first = os.path.basename(images[0]) if images else None
        if first != os.path.basename(path) or len(images) != clip.frame_duration:
            return [f"movie clip {clip.name!r}: its {clip.frame_duration} frames from "
                    f"{os.path.basename(path)} are not the {len(images)} images of "
                    f"{folder!r} from {first}, which the registration reads: put the "
                    "clip's frames alone in a folder"]
    if abs(fps - _scene_fps(scene)) > 1e-3 * max(fps, 1.0):
        return [f"scene frame rate {_scene_fps(scene):g} fps differs from the clip's "
                f"{clip.fps:g} fps: set Output > Frame Rate to the clip's"]
    return []


def _camera_axes(ob):
    """(right, up, forward) unit vectors of a camera object, world space."""
    import numpy as np
    m = np.array(ob.matrix_world, dtype=float)
    r, u, back = (m[:3, k] / np.linalg.norm(m[:3, k]) for k in range(3))
    return r, u, -back


def _camera_roll_deg(ob):
    """Turn of a camera about its view axis from level, degrees (0 looking straight
    up or down, where level means nothing)."""
    import numpy as np
    r, _, f = _camera_axes(ob)
    level = np.cross(f, (0.0, 0.0, 1.0))
    if np.linalg.norm(level) < 1e-6:
        return 0.0
    level /= np.linalg.norm(level)
    return float(np.degrees(np.arctan2(r @ np.cross(level, f), r @ level)))


def camera_problems(ob, scene=None):
    """Why an object cannot be the registration's camera (list of str).

    Core's camera (azimuth, elevation, scale, offset) has no roll and square
    pixels, so a rolled camera or a render pixel aspect other than 1 of `scene`
    (default the current one) cannot be handed over.
    """
    if ob is None or ob.type != "CAMERA":
        return [f"{getattr(ob, 'name', 'nothing')!r} is not a camera object: pick one or "
                "choose Camera > Estimate"]
    if ob.data.type != "ORTHO":
        return [f"camera {ob.name!r} is {ob.data.type.lower()}, not orthographic: the "
                "method's camera is scaled orthographic (§4)"]
    import numpy as np
    axes = np.array(ob.matrix_world, dtype=float)[:3, :3]
    if not np.isfinite(axes).all() or min(np.linalg.norm(axes, axis=0)) < 1e-9:
        return [f"camera {ob.name!r} has a zero or invalid scale: its view cannot be read "
                "(apply or reset its scale, Object > Clear > Scale)"]
    problems = []
    roll = _camera_roll_deg(ob)
    if abs(roll) > 0.5:
        problems.append(f"camera {ob.name!r} is rolled {abs(roll):.1f}° about its view axis; "
                        "core's camera has no roll: level it")
    render = (scene or bpy.context.scene).render
    if abs(render.pixel_aspect_x - render.pixel_aspect_y) > 1e-6:
        problems.append(f"the render's pixel aspect is {render.pixel_aspect_x:g}:"
                        f"{render.pixel_aspect_y:g}; core's camera has square pixels: set "
                        "Output > Format > Aspect to 1:1")
    return problems


def output_problems(folder):
    """Why results cannot be written into `folder` (list of str); checked by
    writing there, leaving no trace (core.io.output_folder_problem)."""
    from ..core.io import output_folder_problem
    from ..core.report import RESULT_FILES
    problem = output_folder_problem(folder, RESULT_FILES.values())
    return [] if problem is None else [f"output folder {folder!r}: {problem}: choose another"]


def settings_problems(settings):
    """The panel's settings a run cannot use, named by their labels (list of str):
    a number that is not one (NaN, typed into a field whose limits it passes), and
    a Joint that is not a bone of the reference (stage 4 reads the performer's
    boundaries by it, with the reference's from markers too)."""
    import math
    from .props import settings_config
    problems = []
    # the settings a run reads as numbers: settings_config's (named as the
    # properties) and the reference's rate
    numbers = [k for k, v in settings_config(settings).items() if isinstance(v, float)]
    for name in ["reference_fps"] + numbers:
        value = getattr(settings, name)
        if not math.isfinite(value):
            label = settings.bl_rna.properties[name].name
            problems.append(f"{label} is {value}: type a number")
    ref = settings.reference
    if ref is not None and getattr(ref, "type", None) == "ARMATURE" \
            and settings.boundary_joint not in ref.data.bones:
        problems.append(f"Joint {settings.boundary_joint!r} is not a bone of armature "
                        f"{ref.name!r}: name the bone whose change of direction marks the "
                        "segment boundaries (paper: the right wrist, RightHand)")
    return problems


def check_inputs(context, settings):
    """Problems that stop a registration, as messages that say what to do (list of str)."""
    from . import body_model
    problems = settings_problems(settings)
    try:
        if settings.reference is not None:   # (armature_action names a missing one)
            check_evaluated(settings.reference)
        body_model.armature_action(settings.reference, settings.reference_action)
        problems += body_model.unit_problems(settings.reference)
    except _domain_errors() as e:
        problems.append(str(e) if settings.reference is not None else
                        "no reference armature: pick the armature with the expert's motion")
    problems += body_file_problems(settings.body_shape, settings.body_file)
    if settings.source == "CLIP":
        if settings.clip is None:
            problems.append("no movie clip: open the performer's video in the Movie Clip "
                            "editor and pick it")
        else:
            problems += clip_problems(settings.clip, context.scene)
        if settings.background and not os.path.isfile(_abs(settings.background)):
            problems.append(f"background image {settings.background!r} does not exist: pick "
                            "the image of the empty scene, or leave Background empty")
    elif not os.path.isdir(_abs(settings.mask_dir)):
        what = "is a file, not a folder" if os.path.isfile(_abs(settings.mask_dir)) else \
            "does not exist"
        problems.append(f"mask folder {settings.mask_dir!r} {what}")
    if settings.output_dir.startswith("//") and not bpy.data.filepath:
        problems.append("the output folder is relative to the .blend, which is not saved: "
                        "save the file or choose an absolute output folder")
    elif not settings.output_dir:
        problems.append("no output folder")
    else:
        problems += output_problems(_abs(settings.output_dir))
    if settings.camera_mode == "OBJECT":
        problems += camera_problems(settings.camera, context.scene)
        problems += _framing_problems(context.scene, settings)
        if settings.rotate != "0":
            problems.append(f"Rotate {settings.rotate}° with a camera object: the object sees "
                            "the clip as it is stored, unturned; set Camera to Estimate, or "
                            "Rotate to None")
    if settings.boundaries == "MARKERS" and not any(
            is_numbered_marker(m.name, REF_MARKER) for m in context.scene.timeline_markers):
        problems.append(f"no {REF_MARKER!r} markers: run Detect Boundaries or choose "
                        "Boundaries > Detect")
    return problems


def _framing_problems(scene, settings):
    """A camera object frames the scene's output, with the clip fitted into it: of
    another shape than the clip's (or the masks'), the object's view of the images
    cannot be read (list of str)."""
    from . import results
    size, what = None, None
    if settings.source == "CLIP" and settings.clip is not None and settings.clip.size[0]:
        size, what = tuple(settings.clip.size), f"the clip {settings.clip.name!r}"
    elif settings.source == "MASKS" and os.path.isdir(_abs(settings.mask_dir)):
        try:
            size, what = _first_image_size(_abs(settings.mask_dir)), "the masks"
        except _domain_errors():
            return []   # said where the masks are read
    r = scene.render
    if size is None or results.frame_fits(scene, size) or r.pixel_aspect_x != r.pixel_aspect_y:
        return []     # (a pixel aspect other than 1 is camera_problems')
    return [f"the scene's output is {r.resolution_x}x{r.resolution_y} and {what} "
            f"{size[0]}x{size[1]}: a camera object frames the output, so its view of "
            "frames of another shape cannot be read; set Output > Format > Resolution to "
            f"{size[0]}x{size[1]} (or its shape)"]


def camera_from_object(ob, size):
    """The core Camera of an orthographic camera object, for images of `size` (w, h).

    As Blender frames it: Ortho Scale spans the width (sensor fit Horizontal),
    the height (Vertical) or the larger of the two (Auto), and the lens shift
    moves the image by that span times shift_x / shift_y. (Roll and pixel
    aspect: :func:`camera_problems`.)
    """
    import numpy as np
    from ..core.camera import Camera
    r, u, f = _camera_axes(ob)
    elevation = np.degrees(-np.arcsin(np.clip(f[2], -1, 1)))
    azimuth = np.degrees(np.arctan2(f[0], f[1]))
    w, h = size
    cam = ob.data
    span = {"HORIZONTAL": w, "VERTICAL": h}.get(cam.sensor_fit, max(w, h))
    scale = span / cam.ortho_scale
    p = np.array(ob.matrix_world.translation, dtype=float)
    offset = ((w - 1) / 2.0 - span * cam.shift_x - scale * (p @ r),
              (h - 1) / 2.0 + span * cam.shift_y + scale * (p @ u))
    return Camera(float(azimuth), float(elevation), float(scale), offset, (int(w), int(h)))


def _reference_markers(scene, frames):
    """The reference boundary markers as reference frames (from 0); InputError
    naming a marker outside `frames`, the scene frames of the reference action."""
    from ..core.errors import InputError
    # a marker the user names "sportsreg:ref1" or "sportsreg:ref top" counts too;
    # "sportsreg:reference notes" does not
    found = sorted((m.frame, m.name) for m in scene.timeline_markers
                   if is_numbered_marker(m.name, REF_MARKER))
    for frame, name in found:
        if frame not in frames:
            raise InputError(f"marker {name!r} is at scene frame {frame}, outside the "
                             f"reference's frames {frames.start}..{frames.stop - 1}")
    return [frame - frames.start for frame, _ in found]


def _first_image_size(folder):
    """(w, h) of the first mask of a folder."""
    import cv2
    from ..core.errors import InputError
    from ..core.video import MASK_SUFFIXES, list_images
    files = list_images(folder, MASK_SUFFIXES)
    img = cv2.imread(str(files[0]), cv2.IMREAD_UNCHANGED) if files else None
    if img is None:
        raise InputError("no readable image in the mask folder", source=folder)
    return img.shape[1], img.shape[0]


def reference_fps(settings):
    """The reference motion's frame rate the settings ask for (None: the scene's)."""
    from .props import decimal
    return decimal(settings.reference_fps) if settings.reference_fps > 0 else None


def duration_problems(motion, frames, fps, *, open_ends=False):
    """Warnings (list of str) when the reference lasts much longer or shorter than the
    video of `frames` frames at `fps`, which usually means a wrong reference rate.

    Only a warning; with Open Ends a clip shorter than the move is expected.
    """
    from ..core.pipeline import duration_mismatch
    found = duration_mismatch(motion, frames, fps, part=open_ends)
    if found is None:
        return []
    ref_s, clip_s = found
    return [f"the reference lasts {ref_s:.1f} s at {motion.fps:g} fps, the clip "
            f"{clip_s:.1f} s: if the mocap take has another frame rate (Blender's BVH importer keys one file "
            "frame per scene frame unless Scale FPS is on), set Reference Rate to it"
            + ("" if clip_s > ref_s else "; if the clip holds only part of the move, "
               "turn on Open Ends")]


def _body(armature, skeleton):
    """Core's Body of the armature's skeleton; InputError worded for the panel when
    no bundled part map fits (the panel has no part map file to pass)."""
    from ..core.body import Body
    from ..core.errors import InputError, NoPartMapError
    try:
        return Body.from_skeleton(skeleton)
    except NoPartMapError as e:
        raise InputError(f"armature {armature.name!r} is not a mocap skeleton the add-on "
                         f"knows the body parts of ({'; '.join(e.tried)}): use a CMU or "
                         "Neuron skeleton (import its BVH) or name the bones as one of "
                         "them does") from None


def body_file_problems(shape, body_file):
    """Why Body Shape `shape` with Body File `body_file` cannot be read (list of str)."""
    if shape != "FILE" or os.path.isfile(_abs(body_file)):
        return []
    return [f"body file {body_file!r} does not exist: pick one written by sportsreg body, "
            "or set Body Shape to Standard Capsules" if body_file else
            "Body Shape is Body File, but no body file is given: pick one written by "
            "sportsreg body"]


def _shaped(armature, body, shape, body_file=""):
    """(Body, warnings): with Body Shape "MESH", `body` fitted to the mesh skinned to
    `armature` (:func:`body_model.mesh_body`) when one is; with "FILE", `body` with
    the capsules of `body_file` (InputError naming it when they are not this body's);
    else `body`."""
    from . import body_model
    if shape == "FILE":
        from ..core.body import read_shape
        return read_shape(_abs(body_file), body), []
    if shape != "MESH":
        return body, []
    if not body_model.skinned_meshes(armature):
        return body, [f"Body Shape is Armature's Mesh, but no mesh is skinned to "
                      f"{armature.name!r}: the standard capsules"]
    return body_model.mesh_body(armature, body)


def registration_inputs(context, settings):
    """Everything the pipeline needs, read from bpy on the main thread (a dict).

    Also what applying the result needs, as names and paths (``inputs["apply"]``:
    armature, action, clip (None for masks), output_dir, and the criteria loaded), so
    that edits to the settings during a run change nothing of it. InputError
    with every problem of :func:`check_inputs`, or naming the criteria file.
    """
    from ..core.errors import InputError
    from . import body_model
    from .props import settings_config
    problems = check_inputs(context, settings)
    if problems:
        raise InputError("; ".join(problems))
    ref = settings.reference
    action = body_model.armature_action(ref, settings.reference_action)
    motion = body_model.read_motion(ref, scene=context.scene, action=action,
                                    fps=reference_fps(settings))
    body = _body(ref, motion.skeleton)
    body, shape_warnings = _shaped(ref, body, settings.body_shape, settings.body_file)
    criteria = None
    if settings.criteria:   # a bundled name, or a path (relative to the .blend with //)
        from ..core.criteria import criteria_path, load_criteria
        path = criteria_path(settings.criteria)
        criteria = load_criteria(_abs(path) if path == settings.criteria else path, body.names)
    config = settings_config(settings)
    if settings.boundaries == "MARKERS":
        config["reference_boundaries"] = _reference_markers(context.scene,
                                                            body_model.action_frames(action))
    inputs = {"motion": motion, "config": config, "body": body,
              "apply": {"scene": (context.scene.session_uid, context.scene.name),
                        "armature": ref.name,
                        "action": action.name, "clip": None,
                        "output_dir": _abs(settings.output_dir), "criteria": criteria}}
    if settings.source == "CLIP":
        clip = settings.clip
        inputs["video"] = clip_video(clip)  # an image sequence as its folder
        if clip.source == "SEQUENCE":       # a folder has no rate of its own
            inputs["fps"] = clip_fps(clip, context.scene)
        inputs["apply"]["clip"] = clip.name
        size = tuple(clip.size)
        video_frames, video_fps = clip.frame_duration, clip_fps(clip, context.scene)
    else:
        from ..core.video import MASK_SUFFIXES, list_images
        inputs["masks"] = _abs(settings.mask_dir)
        inputs["fps"] = _scene_fps(context.scene)  # a mask folder has no frame rate
        size = None
        video_frames = len(list_images(inputs["masks"], MASK_SUFFIXES))
        video_fps = inputs["fps"]
    inputs["warnings"] = shape_warnings
    if video_frames and video_fps > 0:
        from ..core.pipeline import check_clip_length
        # before the clip is segmented, as the command line checks it
        check_clip_length(video_frames, motion, video_fps, settings.overhang)
        inputs["warnings"] += duration_problems(motion, video_frames, video_fps,
                                               open_ends=settings.open_ends)
    inputs["background"] = _abs(settings.background) or None
    inputs["rotate"] = int(settings.rotate)
    if settings.camera_mode == "OBJECT":
        if size is None:
            size = _first_image_size(inputs["masks"])
        inputs["camera"] = camera_from_object(settings.camera, size)
    return inputs


class Cancelled(Exception):
    """Raised inside the worker by the progress callback once the user cancels."""


def pipeline_config(config):
    """Settings dict (:func:`props.settings_config`) -> (core Config, seed)."""
    from ..core import pipeline
    from ..core.candidates import BPParams
    from ..core.refine import RefineParams
    bp = None
    if config["preset"] == "custom":
        bp = BPParams(samples=config["samples"], iterations=config["iterations"],
                      lam=config["lam"], candidates=config["candidates"])
    refine = RefineParams(alpha_deg=config["alpha_deg"], joint=config["boundary_joint"],
                          lam=config["smoothness"],
                          deviation_smooth=float(config.get("deviation_smooth",
                                                            RefineParams.deviation_smooth)))
    boundaries = config.get("reference_boundaries")
    return pipeline.Config(
        preset="paper" if config["preset"] == "custom" else config["preset"], bp=bp,
        refine=refine, k=float(config["k"]), beta=float(config["beta"]),
        slope_weight=float(config.get("slope_weight", pipeline.Config.slope_weight)),
        open_begin=config["open_ends"], open_end=config["open_ends"],
        open_fraction=float(config.get("open_fraction", pipeline.Config.open_fraction)),
        overhang=float(config.get("overhang", 0.0)),
        workers=config["workers"],
        free_order=bool(config.get("free_order", False)),
        jump_weight=float(config.get("jump_weight", pipeline.Config.jump_weight)),
        max_jump=int(config.get("max_jump", pipeline.Config.max_jump)),
        boundaries=None if boundaries is None else tuple(boundaries)), config["seed"]


def _read_plate(path):
    import cv2
    from ..core.video import read_image
    return cv2.cvtColor(read_image(path, what="the background image"), cv2.COLOR_BGR2RGB)


def run_registration(inputs, progress):
    """Run core on `inputs` (from :func:`registration_inputs`).

    Pure: no bpy, so it runs in a worker thread. ``progress(stage, done, total)``
    is called between steps (and raises :class:`Cancelled` to stop). Segments
    the clip (or reads the masks), leaves out frames where the performer is
    lost, estimates the camera unless one is given, runs
    ``core.pipeline.register``.

    Returns
    -------
    dict: registration (core Registration), frame_index (video frame of each
    registered frame), lost_frames, border_frames (frames whose mask touches
    the image border), video_notes (the video reader's notes for result.json;
    for masks None, or the turn when Rotate is set), video_source.
    """
    import numpy as np
    from ..core import pipeline
    from ..core.clip import segment_clip
    from ..core.segment import border_frames, person_frames
    from ..core.video import (MASK_SUFFIXES, WORK_SHORT_SIDE, list_images, open_video,
                              read_masks, turn_masks)
    config, seed = pipeline_config(inputs["config"])
    rotate = int(inputs.get("rotate", 0))
    motion = inputs["motion"]
    camera = inputs.get("camera")
    body = inputs.get("body")   # None: the part map's capsules
    if "video" in inputs:
        # without a plate, the clip's own background model leaves out where the
        # person probably is (core.clip), and the camera is fitted there too
        # shrunk as the command line does by default; the camera object was read
        # at the clip's own size
        frames = open_video(inputs["video"], fps=inputs.get("fps"), short_side=WORK_SHORT_SIDE,
                            rotate=rotate)
        fps = frames.fps
        if camera is not None:
            camera = frames.shrink_camera(camera)
        plate = None
        if inputs.get("background"):  # of the same camera: turned alike
            plate = frames.plate(_read_plate(inputs["background"]), inputs["background"])
        progress("segment", 0, max(len(frames), 1))
        found = segment_clip(frames, motion, fps=fps, plate=plate, camera=camera,
                             config=config, rng=seed, progress=progress, body=body)
        masks, keep, camera, source = found.masks, found.keep, found.camera, inputs["video"]
        notes = frames.notes()
    else:
        masks = turn_masks(read_masks(inputs["masks"]), rotate)
        fps, source = inputs["fps"], inputs["masks"]
        # first, so that a bad mask is named by its file
        pipeline.check_masks(masks, source=source,
                             files=list_images(source, MASK_SUFFIXES))
        notes = {"rotate": rotate} if rotate else None
        keep = person_frames(None, len(masks))
        if camera is None:
            progress("camera", 0, 1)
            camera = pipeline.fit_camera(motion, masks[keep], fps=fps, config=config,
                                         rng=seed, body=body).camera
    lost = np.setdiff1d(np.arange(len(masks)), keep)
    progress("stage2", 0, 1)
    reg = pipeline.register(motion, masks[keep], camera=camera, fps=fps, config=config,
                            progress=progress, rng=seed, frames=keep, source=source,
                            body=body)
    from ..core.report import run_settings
    return {"registration": reg, "frame_index": keep, "lost_frames": lost,
            "border_frames": keep[border_frames(masks[keep])], "video_notes": notes,
            "video_source": source,
            "run": run_settings(config, seed, rotate=rotate,
                                background=inputs.get("background"))}


class RegistrationJob:
    """A function run in a worker thread, reporting progress through a queue.

    ``fn(progress)`` is called in the thread; ``progress(stage, done, total)``
    queues a message and raises :class:`Cancelled` once :meth:`cancel` was
    called. The main thread calls :meth:`poll` (e.g. from a modal timer).
    The worker never touches bpy.
    """

    def __init__(self, fn, steps=()):
        self._fn = fn
        self._queue = queue.Queue()
        self._cancel = threading.Event()
        self._thread = threading.Thread(target=self._run, name="sportsreg", daemon=True)
        self.result = None
        self.error = None
        self.stage, self.fraction = "start", 0.0   # the step running, and its own share done
        self.overall = RunProgress(steps)         # the whole run's (`steps`: run_steps)

    def _progress(self, stage, done=0.0, total=1.0):
        if self._cancel.is_set():
            raise Cancelled()
        self._queue.put((str(stage), float(done) / max(float(total), 1e-12)))

    def _run(self):
        try:
            self.result = self._fn(self._progress)
        except Cancelled:
            pass
        except BaseException as e:  # handed to the main thread, which reports it
            self.error = e
        finally:
            self._queue.put(None)

    def start(self):
        self._thread.start()
        return self

    def cancel(self):
        self._cancel.set()

    @property
    def cancelled(self):
        return self._cancel.is_set()

    def poll(self):
        """Drain the queue -> True when the worker has finished."""
        finished = False
        while True:
            try:
                item = self._queue.get_nowait()
            except queue.Empty:
                break
            if item is None:
                finished = True
            else:
                self.stage, self.fraction = item
                self.overall.update(*item)
        return finished

    def wait(self, timeout=None):
        self._thread.join(timeout)
        return not self._thread.is_alive()


# the status bar's words for the pipeline's progress stages
_STAGE_NAMES = {"start": "starting", "segment": "segmenting the performer",
                "camera": "estimating the camera (stage 1)",
                "stage2": "temporal correspondence (stage 2)",
                "stage3": "posture candidates (stage 3)",
                "stage4": "refinement (stage 4)"}


# seconds each step took on golf 64_02 (124 frames) run in one process, as Blender
# runs it, at the fast preset: the share of the progress bar a step gets
_STEP_SECONDS = {"segment": 5.0, "camera": 9.0, "stage2": 5.0, "stage3": 30.0, "stage4": 0.5}
_FAST_WORK = 80 * 12       # the fast preset's samples times iterations


def run_steps(inputs):
    """The steps a run of `inputs` (:func:`registration_inputs`) takes, in order ->
    [(stage, weight)]: as :func:`run_registration` reports them.

    Without a plate the clip is segmented ``1 + PRIOR_ROUNDS`` times, the camera
    (unless given) fitted after each. Stage 3's weight grows with its samples
    times iterations as measured: the paper's settings (12.5 times the fast
    preset's) took about 4 times as long.
    """
    from ..core.clip import PRIOR_ROUNDS
    config, _ = pipeline_config(inputs["config"])
    fit = inputs.get("camera") is None
    steps = []
    if "video" in inputs:
        passes = 1 if inputs.get("background") else 1 + PRIOR_ROUNDS
        for _ in range(passes):
            steps += [("segment", _STEP_SECONDS["segment"])] + (
                [("camera", _STEP_SECONDS["camera"])] if fit else [])
    elif fit:
        steps.append(("camera", _STEP_SECONDS["camera"]))
    bp = config.bp_params
    work = bp.samples * bp.iterations / _FAST_WORK
    steps += [("stage2", _STEP_SECONDS["stage2"]),
              ("stage3", _STEP_SECONDS["stage3"] * work ** 0.55),
              ("stage4", _STEP_SECONDS["stage4"])]
    return steps


class RunProgress:
    """A run's progress over all its steps, from each step's own -> `fraction` in [0, 1].

    steps : [(stage, weight)] in the order they run (:func:`run_steps`); a stage
    may come more than once. A step ends where another stage reports, or where
    its own stage's count starts again (the next segmentation, when the camera
    is given). A stage not planned next keeps the bar where it is; the bar never
    goes back.
    """

    def __init__(self, steps):
        self.steps = [(str(stage), float(weight)) for stage, weight in steps]
        self._total = sum(w for _, w in self.steps) or 1.0
        self._step, self._last, self.fraction = -1, 0.0, 0.0

    def update(self, stage, fraction):
        """A step's own progress (its stage, `fraction` of it done) -> self."""
        k = self._step
        if k < 0 or stage != self.steps[k][0] or fraction < self._last:
            k = next((i for i in range(k + 1, len(self.steps)) if self.steps[i][0] == stage),
                     k)
        self._step = k
        if k >= 0 and self.steps[k][0] == stage:   # a stage not planned leaves all as is
            self._last = fraction
            before = sum(w for _, w in self.steps[:k])
            done = (before + self.steps[k][1] * min(max(fraction, 0.0), 1.0)) / self._total
            self.fraction = max(self.fraction, min(done, 1.0))
        return self


def status_text(stage, fraction):
    """The status bar's line for a running registration at `stage`, `fraction` done."""
    return (f"SportsReg: {_STAGE_NAMES.get(stage, stage)} {100 * fraction:.0f}% "
            "(Esc to cancel)")


def cancels(event):
    """Whether a modal event cancels the running registration: an Esc pressed, not
    the release of an Esc that ended something else (a grab) as the run started."""
    return event.type == "ESC" and event.value == "PRESS"


def _free_output_folder(folder):
    """`folder`, or when it holds a result already (or a file of the user's of a result
    file's name) its first subfolder ``run-2``, ``run-3``... that holds none (an
    earlier result stays whole, and its collection keeps pointing at it)."""
    from ..core.report import RESULT_FILES
    path, k = folder, 1
    while any(os.path.exists(os.path.join(path, n)) for n in RESULT_FILES.values()):
        k += 1
        path = os.path.join(folder, f"run-{k}")
    return path


def _write_and_apply(context, inputs, run):
    """Write the report (result.json, CSV, plot) and apply it -> (path, apply_result info).

    `run` is what :func:`run_registration` returns. Only the names and paths of
    ``inputs["apply"]`` are used (looked up in bpy.data now), never the settings,
    which the user may have changed during the run.
    """
    from ..core.errors import InputError
    from ..core.report import load_result, write_report
    from . import results
    snap = inputs["apply"]
    folder = _free_output_folder(snap["output_dir"])
    # an InputError naming the folder when it is no longer writable
    paths = write_report(folder, run["registration"], reference_source=snap["armature"],
                         video_source=run["video_source"],
                         frame_index=run["frame_index"], lost_frames=run["lost_frames"],
                         border_frames=run["border_frames"], video_notes=run["video_notes"],
                         criteria=snap.get("criteria"), run=run.get("run"))
    armature = bpy.data.objects.get(snap["armature"])
    action = bpy.data.actions.get(snap["action"])
    for what, name, found in (("armature", snap["armature"], armature),
                              ("action", snap["action"], action)):
        if found is None:
            raise InputError(f"the reference {what} {name!r} was deleted (or renamed) during "
                             f"the run; the result is in {paths['result']}")
    uid, name = snap["scene"]
    if context.scene.session_uid != uid:   # the result is that scene's, not this one's
        raise InputError(f"the run was started in scene {name!r} and scene "
                         f"{context.scene.name!r} is shown now: the result is in "
                         f"{paths['result']}; Load Result adds it to a scene")
    clip = bpy.data.movieclips.get(snap["clip"]) if snap["clip"] else None
    data = load_result(paths["result"])
    info = results.apply_result(context, data, armature, clip=clip, action=action,
                                source=paths["result"])
    return paths["result"], info


_RUNNING = []   # the ModalRuns begun and not yet ended: one at a time, ended on unregister


class ModalRun:
    """The main-thread side of a registration in a worker: timer, progress bar, status.

    :meth:`begin` starts the job; :meth:`tick` (on each timer event) updates the
    progress and returns None while running, else ``("FINISHED", result)`` or
    ``("ERROR", exception)``; :meth:`cancel` stops. Nothing of the file is
    touched until the caller applies the result, so a cancelled run leaves the
    file as it was. (Kept apart from the operator so that it can be tested:
    background Blender never invokes operators.)
    """

    def __init__(self, job):
        self.job = job
        self._timer = None
        self._wm = None
        self._workspace = None

    def begin(self, context, window):
        self._wm = context.window_manager
        self._workspace = getattr(context, "workspace", None)
        self.job.start()
        self._timer = self._wm.event_timer_add(0.2, window=window)
        self._wm.progress_begin(0, 100)
        self._status("SportsReg: starting (Esc to cancel)")
        _RUNNING.append(self)
        return self

    def _status(self, text):
        if self._workspace is not None:
            self._workspace.status_text_set(text)

    def end(self):
        if self in _RUNNING:
            _RUNNING.remove(self)
        if self._wm is None:
            return
        if self._timer is not None:
            self._wm.event_timer_remove(self._timer)
            self._timer = None
        self._wm.progress_end()
        self._status(None)
        self._wm = None

    def tick(self):
        job = self.job
        finished = job.poll()
        if self._wm is not None:   # the whole run's; the status line names the step's
            self._wm.progress_update(int(100 * job.overall.fraction))
        self._status(status_text(job.stage, job.fraction))
        if not finished:
            return None
        self.end()
        if job.error is not None:
            return "ERROR", job.error
        return "FINISHED", job.result

    def cancel(self):
        self.job.cancel()
        self.end()


class SPORTSREG_OT_register_video(bpy.types.Operator):
    """Register the reference motion against the performer's video (Esc cancels)"""

    bl_idname = "sportsreg.register_video"
    bl_label = "Register Video"
    # not REGISTER: Repeat Last would run execute(), the whole registration blocking
    # Blender with no progress bar and no Esc
    bl_options = {"UNDO"}

    _run = None
    _inputs = None

    @classmethod
    def poll(cls, context):
        if _RUNNING:   # two runs would share the cores, and both apply their results
            cls.poll_message_set("a registration is running (Esc cancels it)")
            return False
        return getattr(context.scene, "sportsreg", None) is not None

    def _finish(self, context, inputs, result):
        settings = context.scene.sportsreg
        try:
            path, info = _write_and_apply(context, inputs, result)
        except _domain_errors() as e:
            self.report({"ERROR"}, str(e))
            return {"CANCELLED"}
        for w in inputs["warnings"] + info["warnings"]:
            self.report({"WARNING"}, w)
        self.report({"INFO"}, f"registered {len(result['frame_index'])} frames, mean error "
                              f"{settings.mean_error_deg:.1f}°: {path}")
        return {"FINISHED"}

    def execute(self, context):
        # synchronous (background Blender, scripts): the same steps, no thread
        try:
            inputs = registration_inputs(context, context.scene.sportsreg)
        except _domain_errors() as e:
            self.report({"ERROR"}, str(e))
            return {"CANCELLED"}
        for w in inputs["warnings"]:  # said at the start and again in the last report
            self.report({"WARNING"}, w)
        try:
            result = run_registration(inputs, lambda stage, done=0, total=1: None)
        except _domain_errors() as e:
            self.report({"ERROR"}, str(e))
            return {"CANCELLED"}
        return self._finish(context, inputs, result)

    def invoke(self, context, event):
        if context.window is None:
            return self.execute(context)
        try:
            inputs = registration_inputs(context, context.scene.sportsreg)
        except _domain_errors() as e:
            self.report({"ERROR"}, str(e))
            return {"CANCELLED"}
        for w in inputs["warnings"]:
            self.report({"WARNING"}, w)
        self._inputs = inputs
        job = RegistrationJob(lambda progress: run_registration(inputs, progress),
                              run_steps(inputs))
        self._run = ModalRun(job).begin(context, context.window)
        context.window_manager.modal_handler_add(self)
        return {"RUNNING_MODAL"}

    def modal(self, context, event):
        if cancels(event):
            self._run.cancel()
            self.report({"WARNING"}, "registration cancelled; nothing was changed")
            return {"CANCELLED"}
        if event.type != "TIMER":
            return {"PASS_THROUGH"}
        done = self._run.tick()
        if done is None:
            return {"RUNNING_MODAL"}
        kind, value = done
        if kind == "ERROR":
            if isinstance(value, _domain_errors()):
                self.report({"ERROR"}, str(value))
                return {"CANCELLED"}
            raise value
        return self._finish(context, self._inputs, value)

    def cancel(self, context):
        if self._run is not None:
            self._run.cancel()


class SPORTSREG_OT_detect_boundaries(bpy.types.Operator):
    """Detect the reference's segment boundaries (§3.1) as 'sportsreg:ref' timeline markers"""

    bl_idname = "sportsreg.detect_boundaries"
    bl_label = "Detect Boundaries"
    bl_options = {"REGISTER", "UNDO"}

    def execute(self, context):
        from ..core.boundaries import BoundaryParams, reference_boundaries
        from ..core.errors import InputError
        from . import body_model
        settings = context.scene.sportsreg
        try:
            action = body_model.armature_action(settings.reference,
                                                settings.reference_action)
            problems = settings_problems(settings) + body_model.unit_problems(settings.reference)
            if problems:
                raise InputError(problems[0])
            motion = body_model.read_motion(settings.reference, scene=context.scene,
                                            action=action, fps=reference_fps(settings))
            params = BoundaryParams(alpha_deg=settings.alpha_deg,
                                    joint=settings.boundary_joint)
            found = reference_boundaries(motion, params=params)
            start = body_model.action_frames(action).start
        except _domain_errors() as e:
            self.report({"ERROR"}, str(e))
            return {"CANCELLED"}
        from .blender_io import replace_markers
        # every marker read as a boundary is replaced (_reference_markers reads them all)
        replace_markers(context.scene, REF_MARKER, [start + b for b in found], strict=False)
        settings.boundaries = "MARKERS"
        self.report({"INFO"}, f"{len(found)} reference boundaries; move the markers to edit")
        return {"FINISHED"}


class SPORTSREG_OT_generate_capsule_body(bpy.types.Operator):
    """Generate a mesh of the standard capsule body the registration scores silhouettes
    with, skinned to the reference armature, to see it in the viewport and in renders
    (with Body Shape set to the armature's mesh, the registration fits its capsules to
    whatever mesh is skinned to the armature)"""

    bl_idname = "sportsreg.generate_capsule_body"
    bl_label = "Generate Capsule Body"
    bl_options = {"REGISTER", "UNDO"}

    def execute(self, context):
        from . import body_model
        from ..core.errors import InputError
        reference = context.scene.sportsreg.reference
        try:
            skinned = body_model.skinned_meshes(reference) if reference is not None else []
            if skinned:   # a second body would be read as part of the first
                raise InputError(f"armature {reference.name!r} already has a body mesh, "
                                 f"{skinned[0].name!r}: delete it first to make a new one")
            ob = body_model.make_capsule_body(reference)
        except _domain_errors() as e:
            self.report({"ERROR"}, str(e))
            return {"CANCELLED"}
        self.report({"INFO"}, f"made {ob.name!r} ({len(ob.data.vertices)} vertices)")
        return {"FINISHED"}


class _FileOperator:
    filepath: StringProperty(subtype="FILE_PATH", options=PATH_OPTIONS)
    filter_glob: StringProperty(default="*.json", options={"HIDDEN"})

    def invoke(self, context, event):
        if not self.filepath:
            self.filepath = getattr(self, "default_name", "")
        context.window_manager.fileselect_add(self)
        return {"RUNNING_MODAL"}

    def chosen(self):
        """The chosen file's absolute path; InputError when none is chosen."""
        from ..core.errors import InputError
        if not self.filepath.strip():
            raise InputError(f"{self.bl_label}: no file chosen")
        return _abs(self.filepath)


class _ExportOperator(_FileOperator):
    # the file browser marks a name that exists (Blender's own exporters do so)
    check_existing: BoolProperty(default=True, options={"HIDDEN", "SKIP_SAVE"})


class SPORTSREG_OT_load_result(_FileOperator, bpy.types.Operator):
    """Load a result.json as keyframed annotations in a new collection"""

    bl_idname = "sportsreg.load_result"
    bl_label = "Load Result"
    bl_options = {"REGISTER", "UNDO"}

    def execute(self, context):
        from ..core import report
        from . import results
        settings = context.scene.sportsreg
        try:
            path = self.chosen()
            data = report.load_result(path)
            if settings.reference is None:
                from ..core.errors import InputError
                raise InputError("pick the reference armature the result was made with")
            clip, said = _clip_of_result(settings.clip, data)
            info = results.apply_result(context, data, settings.reference,
                                        clip=clip, action=settings.reference_action,
                                        source=path)
        except _domain_errors() as e:
            self.report({"ERROR"}, str(e))
            return {"CANCELLED"}
        for w in said + info["warnings"]:
            self.report({"WARNING"}, w)
        self.report({"INFO"}, f"loaded {len(data['frames'])} frames into "
                              f"{info['collection'].name!r}")
        return {"FINISHED"}


class SPORTSREG_OT_export_result(_ExportOperator, bpy.types.Operator):
    """Save a copy of the current result.json"""

    bl_idname = "sportsreg.export_result"
    bl_label = "Export Result"
    default_name = "result.json"

    @classmethod
    def poll(cls, context):
        s = getattr(context.scene, "sportsreg", None)
        return s is not None and bool(s.result_path)

    def execute(self, context):
        from ..core import report
        from ..core.errors import InputError
        from ..core.io import check_output_file, write_json
        try:
            data = report.load_result(context.scene.sportsreg.result_path)
            path = check_output_file(self.chosen(), "the export file")
            try:
                write_json(path, data)
            except OSError as e:
                raise InputError(f"cannot write: {e.strerror}", source=path) from None
        except _domain_errors() as e:
            self.report({"ERROR"}, str(e))
            return {"CANCELLED"}
        self.report({"INFO"}, f"wrote {self.filepath}")
        return {"FINISHED"}


class SPORTSREG_OT_export_overlay(_ExportOperator, bpy.types.Operator):
    """Write the video with the recovered skeleton and the expert's ghost drawn on it"""

    bl_idname = "sportsreg.export_overlay"
    bl_label = "Export Overlay Video"
    filter_glob: StringProperty(default="*.mp4", options={"HIDDEN"})
    default_name = "overlay.mp4"

    @classmethod
    def poll(cls, context):
        s = getattr(context.scene, "sportsreg", None)
        return s is not None and bool(s.result_path) and s.clip is not None

    def execute(self, context):
        from ..core import overlay, report
        from . import body_model
        settings = context.scene.sportsreg
        try:
            data = report.load_result(settings.result_path)
            names, parents, _ = body_model.bone_order(settings.reference)
            n = overlay.write_overlay_video(data, clip_video(settings.clip),
                                            self.chosen(), parents, names)
        except _domain_errors() as e:
            self.report({"ERROR"}, str(e))
            return {"CANCELLED"}
        self.report({"INFO"}, f"wrote {n} frames to {self.filepath}")
        return {"FINISHED"}


class SPORTSREG_OT_mark_segments(bpy.types.Operator):
    """Put the last result's performer segment boundaries on the timeline as markers"""

    bl_idname = "sportsreg.mark_segments"
    bl_label = "Mark Segments"
    bl_options = {"REGISTER", "UNDO"}

    @classmethod
    def poll(cls, context):
        s = getattr(context.scene, "sportsreg", None)
        return s is not None and s.result_collection is not None

    def execute(self, context):
        from . import results
        try:
            frames = results.mark_segments(context.scene,
                                           context.scene.sportsreg.result_collection)
        except _domain_errors() as e:
            self.report({"ERROR"}, str(e))
            return {"CANCELLED"}
        self.report({"INFO"}, f"{len(frames)} segment markers")
        return {"FINISHED"}


class SPORTSREG_OT_jump_to_frame(bpy.types.Operator):
    """Go to a frame of the results (a part's worst frame)"""

    bl_idname = "sportsreg.jump_to_frame"
    bl_label = "Jump to Frame"

    # Blender's own frame limits (MINAFRAME, MAXFRAME): a clip's Frame Offset can put
    # results at negative scene frames
    frame: IntProperty(name="Frame", min=-1048574, max=1048574,
                       description="Scene frame to go to (default: a results row's worst "
                                   "frame)")
    row: IntProperty(name="Row", default=-1, min=-1,
                     description="Results row whose worst frame to go to; -1: the selected "
                                 "row")

    def execute(self, context):
        settings = context.scene.sportsreg
        if self.properties.is_property_set("frame"):
            frame = self.frame
        else:
            row = settings.results_index if self.row < 0 else self.row
            if not 0 <= row < len(settings.results):
                self.report({"ERROR"}, "no result row selected")
                return {"CANCELLED"}
            frame = settings.results[row].worst_frame
        context.scene.frame_set(frame)
        return {"FINISHED"}


classes = (
    SPORTSREG_OT_register_video,
    SPORTSREG_OT_detect_boundaries,
    SPORTSREG_OT_generate_capsule_body,
    SPORTSREG_OT_load_result,
    SPORTSREG_OT_export_result,
    SPORTSREG_OT_export_overlay,
    SPORTSREG_OT_mark_segments,
    SPORTSREG_OT_jump_to_frame,
)


def register():
    for cls in classes:
        bpy.utils.register_class(cls)


def unregister():
    # Blender frees a running modal operator of a class it unregisters without
    # calling its cancel(): its worker, timer and progress bar are ended here
    for run in list(_RUNNING):
        run.cancel()
    for cls in reversed(classes):
        bpy.utils.unregister_class(cls)
