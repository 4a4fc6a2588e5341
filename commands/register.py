"""``sportsreg register``: register a reference motion against a performer's video.

    sportsreg register --reference REF.bvh --video V.mp4 (--masks DIR | --background BG.png)
                       --out DIR [camera options] [parameters]

Writes DIR/result.json (schema sportsreg.result/1), DIR/errors.csv and
DIR/errors.png; with --blend OUT.blend (needs bpy) also a .blend with the
results as keyframed annotations.
"""

import argparse
import contextlib
import os
import sys
import time

import numpy as np

MIN_SIDE = 64      # --work-size below this leaves a person a few pixels tall


def _floats(text, n, name):
    """`text` as n comma-separated finite numbers (n None: one or more)."""
    try:
        v = [float(x) for x in text.split(",")]
    except ValueError:
        v = []
    if (len(v) != n if n is not None else not v) or not np.all(np.isfinite(v)):
        from ..core.errors import InputError
        count = "numbers" if n is None else f"{n} numbers"
        raise InputError(f"--{name} needs {count} separated by commas, got {text!r}")
    return v


def add_arguments(p):
    from ..core import pipeline
    from ..core.candidates import PRESETS, BPParams
    from ..core.refine import RefineParams
    from ..core.criteria import criteria_files
    from ..core.video import WORK_SHORT_SIDE
    bp, rf = BPParams(), RefineParams()
    io = p.add_argument_group("input and output")
    io.add_argument("--reference", required=True, metavar="REF.bvh",
                    help="the expert's reference motion (BVH)")
    io.add_argument("--reference-scale", type=float, default=None, metavar="M",
                    help="metres per BVH unit (default: guessed from the skeleton's height)")
    # what result.json names as the reference when --reference is a file made for the
    # run (the headless command's @armature: the armature's name, as the panel writes)
    io.add_argument("--reference-source", help=argparse.SUPPRESS)
    io.add_argument("--body", metavar="FILE",
                    help="the body's shape: capsule radii from a body file (sportsreg body "
                         "writes one fitted to a generated body mesh) or from an earlier "
                         "result.json's body, scaled to this skeleton's height (default: the "
                         "standard capsules)")
    io.add_argument("--performer-skeleton", metavar="BVH",
                    help="retarget the reference onto this performer's skeleton (§3.1)")
    io.add_argument("--video", metavar="V.mp4", help="the performer's video (file or image folder)")
    io.add_argument("--masks", metavar="DIR", help="folder of silhouette masks (PNG, one per frame)")
    io.add_argument("--background", metavar="BG.png", help="clean background plate for segmentation")
    io.add_argument("--no-grabcut", action="store_true",
                    help="segment without the GrabCut refinement (faster)")
    io.add_argument("--fps", type=float, help="video frame rate (needed for image folders and masks)")
    io.add_argument("--frames", metavar="START:STOP", help="register only these video frames")
    io.add_argument("--rotate", type=int, choices=[0, 90, 180, 270], default=0,
                    metavar="DEG", help="turn the video's frames (the plate, the masks) "
                                        "clockwise by DEG (90, 180 or 270; 0, the default: "
                                        "as the file's own rotation metadata leaves them) "
                                        "after that metadata: for a clip shot turned that "
                                        "does not say so")
    io.add_argument("--work-size", type=int, default=WORK_SHORT_SIDE, metavar="PX",
                    help="work on video frames shrunk so that their shorter side is at most PX "
                         f"(default {WORK_SHORT_SIDE}, as the paper's 320x240; 0: the video's "
                         "own size). Camera options are in the pixels of the video's own "
                         "frames (as --rotate turns them); result.json's camera is at the "
                         "working size")
    io.add_argument("--out", required=True, metavar="DIR", help="output folder")
    io.add_argument("--criteria", metavar="FILE|NAME",
                    help="domain criteria (paper §10): per-part weights and tolerances and "
                         "tilt rules that map the posture error to what matters in the sport; "
                         "adds each frame's domain_error_deg (a file, or a bundled one by "
                         "name: " + ", ".join(criteria_files()) + ")")
    io.add_argument("--blend", metavar="OUT.blend",
                    help="also write a new .blend with the results (needs bpy; an existing "
                         ".blend is never replaced)")
    cam = p.add_argument_group("camera (scaled orthographic; estimated when not given)")
    cam.add_argument("--camera-json", metavar="FILE",
                     help="take the camera from a truth.json or result.json")
    cam.add_argument("--azimuth", type=float, help="degrees about +Z")
    cam.add_argument("--elevation", type=float, help="degrees, positive looks down")
    cam.add_argument("--camera-scale", type=float, help="pixels per metre")
    cam.add_argument("--offset", metavar="X,Y", help="image position of the world origin")
    st = p.add_argument_group("parameters (the paper's values by default, unless said)")
    fast = PRESETS["fast"]
    st.add_argument("--preset", choices=["paper", "fast"], default="paper",
                    help=f"stage 3's parameters: the paper's (default), or fast ({fast.samples} "
                         f"samples, {fast.iterations} iterations, λ {fast.lam:g}, "
                         f"{fast.candidates} candidates); the options below override them")
    st.add_argument("--samples", type=int, help=f"BP samples per part (paper: {bp.samples})")
    st.add_argument("--iterations", type=int, help=f"BP iterations (paper: {bp.iterations})")
    st.add_argument("--lam", type=float, help=f"BP decreasing factor λ (paper: {bp.lam})")
    st.add_argument("--candidates", type=int,
                    help=f"posture candidates per frame (paper: {bp.candidates}; fast: "
                         f"{fast.candidates})")
    st.add_argument("--k", type=float, default=10.0, help="stage 2 window factor k (paper: 10)")
    st.add_argument("--beta", type=float, default=0.2, help="stage 2 band β/L (paper: 0.2)")
    st.add_argument("--slope-weight", type=float, default=pipeline.Config.slope_weight,
                    help="stage 2 prior on the clip's rate, relative to the frame cost "
                         f"(0: the paper's eq. 6; {pipeline.Config.slope_weight:g})")
    st.add_argument("--open-begin", action="store_true", help="the clip may start inside the reference")
    st.add_argument("--open-end", action="store_true", help="the clip may end inside the reference")
    st.add_argument("--open-fraction", type=float, default=pipeline.Config.open_fraction,
                    metavar="F", help="part of the reference an open begin or end may fall in "
                                      f"(1: anywhere; {pipeline.Config.open_fraction:g})")
    st.add_argument("--overhang", type=float, default=0.0, metavar="F",
                    help="part of the clip that may come before the move's start and (as much "
                         "again) after its end; those frames are flagged in result.json "
                         "(inside_reference false, video.outside_reference_frames)")
    st.add_argument("--free-order", action="store_true",
                    help="the performer may have skipped or repeated segments of the reference: "
                         "find which, and in what order (result.json's segments)")
    st.add_argument("--jump-weight", type=float, default=None,
                    metavar="F", help="with --free-order, what a skip or a repeat costs, in "
                                      f"typical frame costs ({pipeline.Config.jump_weight:g})")
    st.add_argument("--max-jump", type=int, default=None, metavar="N",
                    help="with --free-order, how many segments a skip may leave out (at the "
                         "clip's start and end too) or a repeat go back "
                         f"({pipeline.Config.max_jump}; the reference's segment count: any)")
    st.add_argument("--no-outside-chain", dest="chain_outside", action="store_false",
                    help="start the frames flagged outside from the reference's first / last "
                         "posture only, not also from their neighbour nearer the move")
    st.add_argument("--no-retrieve-lost", dest="retrieve_lost", action="store_false",
                    help="do not search a frame whose result fits its silhouette badly (the "
                         "performer lost) again from the best-fitting reference posture")
    st.add_argument("--alpha", type=float, default=rf.alpha_deg,
                    help=f"segment boundary direction change, degrees ({rf.alpha_deg:g})")
    st.add_argument("--boundary-joint", default=rf.joint, help=f"joint watched for boundaries ({rf.joint})")
    st.add_argument("--boundaries", metavar="F,F,...", help="reference segment boundaries (frames)")
    st.add_argument("--smoothness", type=float, default=rf.lam, help=f"stage 4 λ ({rf.lam})")
    st.add_argument("--deviation-smooth", type=float, default=rf.deviation_smooth,
                    metavar="SECONDS",
                    help=f"s.d. of the smoothing over time of each part's deviation from the "
                         f"expert, after selection (0: none; {rf.deviation_smooth:g})")
    st.add_argument("--seed", type=int, default=0,
                    help="random seed of stages 1-3 (0); one seed, one result")
    st.add_argument("--workers", type=int, default=0,
                    help="processes for the segmentation, stage 1's view search and stage 3, "
                         "and threads for stage 2 (0: all cores)")
    st.add_argument("--quiet", action="store_true", help="no progress bar")


class _Bar:
    """A one-line progress bar on stderr."""

    def __init__(self, enabled):
        self.enabled = enabled and sys.stderr.isatty() or os.environ.get("SPORTSREG_PROGRESS")
        self.start = time.perf_counter()

    def __call__(self, stage, done, total):
        if not self.enabled:
            return
        frac = done / max(total, 1)
        bar = "#" * int(30 * frac)
        sys.stderr.write(f"\r{stage:<8} [{bar:<30}] {done}/{total}  "
                         f"{time.perf_counter() - self.start:6.1f}s")
        if stage == "stage4":
            sys.stderr.write("\n")
        sys.stderr.flush()


def check_reference_scale(motion, scale):
    """InputError when `motion` (in its own units) at `scale` metres per unit is no
    person's height (core.motion.PERSON_HEIGHT_M), naming the unit its height suggests."""
    from ..core.errors import InputError
    from ..core.motion import PERSON_HEIGHT_M, guess_units, standing_height
    height = standing_height(motion.skeleton) * scale
    if PERSON_HEIGHT_M[0] <= height <= PERSON_HEIGHT_M[1]:
        return
    try:
        factor, unit = guess_units(motion)
        hint = f"; its height suggests {unit}: --reference-scale {factor:g}"
    except InputError:
        hint = ""
    raise InputError(f"at --reference-scale {scale:g} the skeleton is {height:.3g} m tall, "
                     f"not a person in metres{hint}", source=motion.source or None)


def load_reference(path, scale=None, performer_skeleton=None, *, say=None):
    """Reference Motion in metres (units guessed when `scale` is None), retargeted.

    say : optional print function, told the unit when it is guessed."""
    from ..core import bvh
    from ..core.motion import guess_units, retarget
    motion = bvh.read_bvh(path)
    if scale is None:
        factor, unit = guess_units(motion)
        if say is not None:
            say(f"reference in {unit} ({factor:g} m per unit), guessed from its height; "
                "--reference-scale gives the unit")
    else:
        check_reference_scale(motion, scale)
        factor = scale
    motion = motion.scaled(factor)
    if performer_skeleton:
        perf = bvh.read_bvh(performer_skeleton)
        perf = perf.scaled(guess_units(perf)[0])
        motion = retarget(motion, perf.skeleton)
    return motion


def camera_from_json(path):
    from ..core.camera import camera_from_dict
    from ..core.errors import InputError
    from ..core.io import read_json
    data = read_json(path, "the camera file")
    if not isinstance(data, dict) or not isinstance(data.get("camera"), dict):
        raise InputError("no \"camera\" object in this file (a result.json, or "
                         "{\"camera\": {...}} as result.json has it)", source=path)
    camera = data["camera"]
    # a result's own camera has T's scale in it: the one it was given registers alike
    given = camera.get("given")
    return camera_from_dict(given if isinstance(given, dict) else camera, source=path)


CAMERA_OPTIONS = ("--azimuth", "--elevation", "--camera-scale", "--offset")


def camera_options_given(args):
    """The camera options (CAMERA_OPTIONS) given on the command line -> list of names."""
    return [o for o in CAMERA_OPTIONS if getattr(args, o[2:].replace("-", "_")) is not None]


def _given_camera(args, size, clip=None):
    """The user's whole camera (--camera-json, or all four camera options), else None.

    size : the working image (w, h); clip : the VideoReader whose frames are
    shrunk to it from its ``source_size``: a camera of that size is shrunk too.
    """
    from ..core.camera import Camera
    camera = None
    if args.camera_json:
        camera = camera_from_json(args.camera_json)
    elif len(camera_options_given(args)) == len(CAMERA_OPTIONS):
        camera = Camera(args.azimuth, args.elevation, args.camera_scale,
                        tuple(_floats(args.offset, 2, "offset")),
                        size if clip is None else clip.source_size)
    return camera if camera is None or clip is None else clip.shrink_camera(camera)


def _fixed(args, clip=None):
    """The camera values the user fixed, for stage 1 -> dict; given in the video's
    own pixels, returned in those of `clip`'s frames (VideoReader, shrunk)."""
    from ..core.camera import Camera
    offset = tuple(_floats(args.offset, 2, "offset")) if args.offset else None
    scale = args.camera_scale
    if clip is not None:
        shrunk = clip.shrink_camera(Camera(0.0, 0.0, scale or 1.0, offset or (0.0, 0.0),
                                           clip.source_size))
        scale = None if scale is None else shrunk.scale
        offset = None if offset is None else shrunk.offset
    return dict(azimuth=args.azimuth, elevation=args.elevation, scale=scale, offset=offset)


def _say_camera(fit, clip=None):
    """Print stage 1's camera as the camera options take it: in the video's own
    pixels (those of `clip`'s source frames when they were shrunk), so that the
    line can be given back to pin the camera."""
    cam = fit.camera if clip is None else clip.source_camera(fit.camera)
    w, h = cam.size
    where = f"the {w}x{h} masks' pixels" if clip is None else f"the video's own {w}x{h} pixels"
    note = " (ambiguous: give --azimuth to be sure)" if fit.ambiguous else ""
    # to 0.001: given back, the camera is the one found to well under a pixel
    print(f"camera estimated: --azimuth {cam.azimuth:.3f} --elevation {cam.elevation:.3f} "
          f"--camera-scale {cam.scale:.3f} --offset {cam.offset[0]:.3f},{cam.offset[1]:.3f} "
          f"(px/m and px in {where}){note}")


class _Stages:
    """Progress of segmentation and stage 1 on the terminal: a line per step, with
    its pass when the clip is segmented more than once (without a plate), and a
    bar over the frames of each segmentation where the bar is shown."""

    def __init__(self, quiet, passes=1):
        self.quiet, self.last, self.passes, self.round = quiet, None, passes, 0
        self.bar, self.drawn, self.done = _Bar(not quiet), False, 0

    def __call__(self, stage, done, total):
        if self.quiet:
            return
        # with the camera given, segmentations follow one another with no camera
        # step between: a count that starts again is the next pass
        again = stage == self.last == "segment" and done < self.done
        self.done = done
        if stage != self.last or again:
            if self.drawn:
                sys.stderr.write("\n")
                self.drawn = False
            self.last = stage
            self.round += stage == "segment"
            n, k = self.passes, self.round
            if stage == "segment":
                line = "segmenting the performer" + (
                    "" if n == 1 else f" (pass {k} of {n})" if k == 1 else
                    f" (pass {k} of {n}: where the last pass found the person is left out "
                    "of the background)")
            else:   # stage 1 runs stage 2 once too: tens of seconds on a long clip
                line = "estimating the camera (stage 1" + ("" if n == 1 else
                                                           f", pass {k} of {n}") + ")"
            print(line + "...", flush=True)
        if stage == "segment" and total > 1 and self.bar.enabled:
            self.bar("segment", done, total)
            self.drawn = done < total
            if not self.drawn:        # the line ends with the last frame
                sys.stderr.write("\n")


def _config(args):
    """The registration's pipeline.Config from the command line."""
    from dataclasses import replace
    from ..core import pipeline
    from ..core.candidates import PRESETS
    from ..core.refine import RefineParams
    bp = PRESETS[args.preset]
    over = {k: getattr(args, k) for k in ("samples", "iterations", "lam", "candidates")
            if getattr(args, k) is not None}
    if over:
        with _as_options({f"BP parameter {k}": f"--{k}" for k in over}):
            bp = replace(bp, **over)
    boundaries = tuple(int(v) for v in _floats(args.boundaries, None, "boundaries")) \
        if args.boundaries is not None else None
    with _as_options({"deviation_smooth": "--deviation-smooth"}):  # the rest: _check_options
        refine = RefineParams(alpha_deg=args.alpha, joint=args.boundary_joint,
                              lam=args.smoothness, deviation_smooth=args.deviation_smooth)
    # (--overhang, --jump-weight and --max-jump are checked by _check_options)
    with _as_options({f"parameter {name}": f"--{name.replace('_', '-')}" for name in
                      ("k", "beta", "slope_weight", "open_fraction")}):
        return pipeline.Config(
            preset=args.preset, bp=bp, k=args.k, beta=args.beta,
            slope_weight=args.slope_weight, open_begin=args.open_begin,
            open_end=args.open_end, open_fraction=args.open_fraction,
            overhang=args.overhang, chain_outside=args.chain_outside,
            retrieve_lost=args.retrieve_lost, free_order=args.free_order,
            jump_weight=(pipeline.Config.jump_weight if args.jump_weight is None
                         else args.jump_weight),
            max_jump=(pipeline.Config.max_jump if args.max_jump is None else args.max_jump),
            workers=args.workers, boundaries=boundaries, refine=refine)


@contextlib.contextmanager
def _as_options(names):
    """InputErrors of core's parameters, reworded with the options that set them:
    names {core's name as its message starts: the option}."""
    from ..core.errors import InputError
    try:
        yield
    except InputError as e:
        message = str(e)
        for name, option in names.items():
            if message.startswith(f"{name} "):
                raise InputError(option + message[len(name):]) from None
        raise


def _within(path, folder):
    """Whether `path` is `folder` or lies inside it (links followed)."""
    path, folder = os.path.realpath(path), os.path.realpath(folder)
    return os.path.commonpath([path, folder]) == folder


def _check_options(args):
    """The options core checks late (after minutes of work) or by its own names:
    InputError naming the option."""
    from ..core import pipeline
    from ..core.camera_fit import ELEVATION_LIMITS
    from ..core.checks import frame_rate
    from ..core.errors import InputError
    from ..core.io import output_folder_problem
    from ..core.report import RESULT_FILES, files_in_the_way

    def number(option, value, low, *, above=True, high=None):
        if value is None:
            return
        ok = np.isfinite(value) and (value > low if above else value >= low)
        if not ok or (high is not None and not value < high):
            span = f"> {low:g}" if above else f">= {low:g}"
            if high is not None:
                span += f" and < {high:g}"
            raise InputError(f"{option} must be a number {span}, got {value!r}")

    # an empty name would be taken as not given (or, for --out, as this folder)
    for option in ("--reference", "--performer-skeleton", "--video", "--masks", "--background",
                   "--out", "--criteria", "--blend", "--camera-json", "--body"):
        value = getattr(args, option[2:].replace("-", "_"))
        if value is not None and not str(value).strip():
            raise InputError(f"{option} must name a file or folder, got an empty name")
    number("--reference-scale", args.reference_scale, 0)
    if args.fps is not None:
        frame_rate("--fps", args.fps)
    number("--camera-scale", args.camera_scale, 0)
    for option, value in (("--azimuth", args.azimuth), ("--elevation", args.elevation)):
        if value is not None and not np.isfinite(value):
            raise InputError(f"{option} must be a finite number of degrees, got {value!r}")
    if args.elevation is not None and not -90.0 <= args.elevation <= 90.0:
        raise InputError(f"--elevation must be within -90 and 90 degrees (positive looks "
                         f"down), got {args.elevation!r}")
    also = camera_options_given(args)
    whole = args.camera_json or len(also) == len(CAMERA_OPTIONS)
    if args.camera_json and also:   # once silently left out
        raise InputError(f"--camera-json gives the whole camera: {', '.join(also)} cannot be "
                         "given with it (edit the camera file, or give the camera options "
                         "alone)")
    low, high = ELEVATION_LIMITS
    if args.elevation is not None and not whole and not low <= args.elevation <= high:
        # fixed for stage 1, which fits views within these
        raise InputError(f"--elevation must be within {low:g} and {high:g} degrees when the "
                         f"camera is fitted (give all four camera options for another), got "
                         f"{args.elevation!r}")
    number("--smoothness", args.smoothness, 0, above=False)
    number("--overhang", args.overhang, 0, above=False, high=1)
    number("--alpha", args.alpha, 0, high=180)
    number("--jump-weight", args.jump_weight, 0)
    if args.jump_weight is not None and not args.free_order:
        raise InputError("--jump-weight is what a skip or a repeat costs with --free-order; "
                         "add --free-order, or leave it out")
    if args.max_jump is not None:
        if args.max_jump < 1:
            raise InputError(f"--max-jump must be a whole number >= 1, got {args.max_jump}")
        if not args.free_order:
            raise InputError("--max-jump is how far a skip or a repeat may reach with "
                             "--free-order; add --free-order, or leave it out")
    if args.work_size != 0 and args.work_size < MIN_SIDE:
        raise InputError(f"--work-size must be 0 (the video's own size) or at least "
                         f"{MIN_SIDE} pixels, got {args.work_size}")
    for option, value in (("--seed", args.seed), ("--workers", args.workers)):
        if value < 0:
            raise InputError(f"{option} must be a whole number >= 0, got {value}")
    if args.workers > pipeline.max_workers():
        raise InputError(f"--workers must be at most {pipeline.max_workers()} (4 per core on "
                         f"this machine), got {args.workers}")
    out = os.fspath(args.out)
    if os.path.exists(out) and not os.path.isdir(out):
        raise InputError("--out must be a folder; this is a file", source=out)
    # the results written among the frames would be read as frames by the next run
    for option in ("--masks", "--video"):
        folder = getattr(args, option[2:])
        if folder and os.path.isdir(folder) and _within(out, folder):
            raise InputError(f"--out is inside the {option} folder: the results would be "
                             "read as frames by the next run; name another folder", source=out)
    # made only when the results are written: a run refused later leaves no folder
    problem = output_folder_problem(out, RESULT_FILES.values())
    if problem:
        raise InputError(f"--out: {problem}", source=out)
    mine = files_in_the_way(out) if os.path.isdir(out) else []
    if mine:   # an earlier result is replaced (and said); a file of the user's is not
        raise InputError(f"--out holds {', '.join(mine)}, not of an earlier sportsreg "
                         "result, which the result would replace: name another folder",
                         source=out)
    if args.blend:
        blend = os.path.abspath(args.blend)
        if os.path.isdir(blend):
            raise InputError("--blend must name a .blend file; this is a folder", source=blend)
        if os.path.exists(blend):
            # the file would be rebuilt from nothing: what the user had in it is theirs
            raise InputError("--blend never replaces a .blend: name a new file, or add the "
                             "results to this one inside Blender (blender -b FILE.blend -c "
                             "sportsreg register ...)", source=blend)
        # its folder is made (as --out's is) when the .blend is saved
        problem = output_folder_problem(os.path.dirname(blend), name="its folder")
        if problem:
            raise InputError(f"--blend: {problem}", source=blend)
        try:
            import bpy  # noqa: F401  (the .blend is written by Blender as a module)
        except ImportError:
            raise InputError("--blend needs Blender as a Python module (pip install bpy)") \
                from None


def _frame_span(text):
    """--frames START:STOP -> (start, stop or None), checked."""
    from ..core.errors import InputError
    if not text:
        return 0, None
    try:
        a, b = text.split(":")
        start, stop = int(a or 0), (int(b) if b else None)
    except ValueError:
        raise InputError(f"--frames must be START:STOP, got {text!r}") from None
    if start < 0 or (stop is not None and stop <= start):
        raise InputError(f"--frames must be START:STOP with 0 <= START < STOP (video frame "
                         f"numbers; STOP may be left out), got {text!r}")
    return start, stop


def body_of_skeleton(skeleton, source):
    """Core's Body of `skeleton`; InputError naming `source` when no bundled part map
    fits it, worded for the commands, which take no part map file."""
    from ..core.body import Body
    from ..core.errors import InputError, NoPartMapError
    try:
        return Body.from_skeleton(skeleton)
    except NoPartMapError as e:   # core's advice names a part map option they lack
        raise InputError(f"not a mocap skeleton whose body parts sportsreg knows "
                         f"({'; '.join(e.tried)}): use a CMU or Neuron skeleton, or name its "
                         "joints as one of them does", source=source) from None


def _check_reference_options(args, reference):
    """--boundary-joint, --boundaries, --criteria and --body against the reference, and
    its body parts, before any work -> (the Criteria or None, the Body)."""
    from ..core.body import read_shape
    from ..core.boundaries import check_boundaries
    from ..core.criteria import load_criteria
    from ..core.errors import InputError
    body = body_of_skeleton(reference.skeleton, args.performer_skeleton or args.reference)
    names = reference.skeleton.names
    if args.boundary_joint not in names:
        raise InputError(f"--boundary-joint {args.boundary_joint!r} is not a joint of the "
                         f"reference (its joints: {', '.join(names[:8])}, ...)",
                         source=args.reference)
    if args.boundaries is not None:   # "" too: not "detect them"
        check_boundaries(_floats(args.boundaries, None, "boundaries"), reference.n_frames,
                         name="--boundaries")
    if args.body:
        try:
            body = read_shape(args.body, body)
        except InputError as e:
            raise InputError(f"--body: {e}") from None
    return (None if args.criteria is None else load_criteria(args.criteria, body.names)), body


def run(args):
    from ..core import pipeline

    t_start = time.perf_counter()
    _check_options(args)
    config = _config(args)
    reference, span, masks, fps, criteria, body = _inputs(args, config)
    # one set of worker processes for the segmentation, stage 1 and stage 3
    with pipeline.worker_pool(config.workers) as pool:
        return _run(args, config, pool, t_start, reference, span, masks, fps, criteria, body)


def _inputs(args, config):
    """The reference, the frame range (start, stop), the masks if given (else
    None), the frame rate if known, the criteria if given and the Body, each checked."""
    from ..core.errors import InputError
    from ..core.pipeline import check_clip_length, check_masks

    if not args.video and not args.masks:
        raise InputError("give --video or --masks (or both)")
    reference = load_reference(args.reference, args.reference_scale, args.performer_skeleton,
                               say=None if args.quiet else print)
    criteria, body = _check_reference_options(args, reference)
    start, stop = _frame_span(args.frames)
    fps, masks = args.fps, None
    if args.masks:
        from ..core.video import MASK_SUFFIXES, list_images, open_video, read_masks, turn_masks
        count = size = None
        if args.video:    # the masks are the video's: one per frame, of its size
            clip = open_video(args.video, fps=args.fps)
            fps, count, size = clip.fps, len(clip), clip.size
        # their files, to word a count unlike the video's and to name a bad mask's file
        # (read_masks refuses a folder that is none, or holds no masks)
        files = list_images(args.masks, MASK_SUFFIXES) if os.path.isdir(args.masks) else []
        if count is not None and files and len(files) != count:
            raise InputError(f"{len(files)} masks where {count} frames were expected: with "
                             f"--video the masks are the video's, one per frame of its {count}"
                             + (f" (--frames {args.frames} then picks among them)"
                                if args.frames else ""), source=args.masks)
        masks = read_masks(args.masks, count=count, size=size)
        if args.background:
            import warnings
            from ..core.errors import SportsRegWarning
            warnings.warn("--background is for segmenting the video; --masks are taken as "
                          "they are, so the plate is not used", SportsRegWarning, stacklevel=2)
        if args.rotate:   # masks of a clip shot turned, as it is stored: turned alike
            masks = turn_masks(masks, args.rotate)
        if start >= len(masks):
            raise InputError(f"--frames starts at {start}, but there are {len(masks)} masks",
                             source=args.masks)
        _warn_cut(args.frames, stop, len(masks), "masks")
        _warn_cut_inside(args.frames, start, stop, len(masks), config)
        masks = masks[start:stop]
        if fps is None:
            raise InputError("--fps is needed with --masks alone (the masks carry no frame "
                             "rate)")
        if len(masks) < 2:
            raise InputError(f"a registration needs at least 2 frames; there are {len(masks)}"
                             + (f" in --frames {args.frames}" if args.frames else ""),
                             source=args.masks)
        check_masks(masks, frames=np.arange(start, start + len(masks)), source=args.masks,
                    files=files[start:start + len(masks)])
        check_clip_length(len(masks), reference, fps, config.overhang)
        _warn_durations(reference, len(masks), fps, config)
    return reference, (start, stop), masks, fps, criteria, body


def _warn_cut(frames, stop, count, what):
    """A warning when --frames' STOP is past the end, which cuts the range short."""
    import warnings
    from ..core.errors import SportsRegWarning
    if stop is not None and count and stop > count:
        warnings.warn(f"--frames {frames}: there are {count} {what}, so the range ends at "
                      f"{count}", SportsRegWarning, stacklevel=2)


def _warn_cut_inside(frames, start, stop, count, config):
    """A warning when --frames leaves out frames of the clip before or after the range
    while the range's ends are taken for the move's: its first frame is matched to
    the reference's first posture, its last to the last (unless open ends, an
    overhang or a free order say otherwise)."""
    import warnings
    from ..core.errors import SportsRegWarning
    if frames is None or not count:
        return
    end = count if stop is None else min(stop, count)
    free = config.overhang > 0 or config.free_order
    cuts, options = [], []
    if start > 0 and not (config.open_begin or free):
        cuts.append(f"frame {start}")
        options.append("--open-begin")
    if end < count and not (config.open_end or free):
        cuts.append(f"frame {end - 1}")
        options.append("--open-end")
    if cuts:
        warnings.warn(f"--frames {frames} cuts the clip at {' and '.join(cuts)}: the range "
                      "is matched as the whole move, from the reference's first posture to "
                      "its last; if the move is under way there, add "
                      f"{' and '.join(options)}", SportsRegWarning, stacklevel=2)


def _warn_durations(reference, n_video, fps, config):
    """A warning when the clip and the reference last very differently (a wrong rate);
    with open ends a clip shorter than the move is expected."""
    import warnings
    from ..core.errors import SportsRegWarning
    from ..core.pipeline import duration_mismatch
    found = duration_mismatch(reference, n_video, fps,
                              part=config.open_begin or config.open_end)
    if found is not None:
        warnings.warn(f"the reference lasts {found[0]:.1f} s at {reference.fps:g} fps, the "
                      f"clip {found[1]:.1f} s at {fps:g} fps: check both rates (--fps, and "
                      "the BVH's Frame Time), as a wrong one makes a wrong registration"
                      + ("" if found[1] > found[0] else
                         "; if the clip holds only part of the move, say so with "
                         "--open-begin / --open-end"), SportsRegWarning, stacklevel=2)


def _warn_frames(source, status, lost, border, start, count, open_ends=(False, False)):
    """Warnings naming the frames a segmentation lost the person in, and those where
    the person touches the image border (frame numbers of the clip: + `start`)."""
    import warnings
    from ..core.errors import SportsRegWarning
    from ..core.segment import FrameStatus, describe_frames
    whole = lost[(np.asarray(status)[lost] & FrameStatus.WHOLE_IMAGE) != 0] if len(lost) \
        else lost
    empty = np.setdiff1d(lost, whole)
    for frames, what in ((empty, "no person was found"),
                         (whole, "nearly the whole image differed from the background (a "
                                 "black or flashed frame?)")):
        if len(frames):
            warnings.warn(f"{source}: {what} in {len(frames)} of {count} frames "
                          f"({describe_frames(frames + start)}): they are left out and "
                          "listed as video.lost_frames in result.json", SportsRegWarning,
                          stacklevel=2)
    # stage 2 pairs the first registered frame with the reference's first (eq. 6)
    kept = np.setdiff1d(np.arange(count), lost)
    ends = [(option, where, first, frame) for option, where, first, frame, lost_end, on in (
        ("--open-begin", "start", "first", kept[:1], 0 in lost, open_ends[0]),
        ("--open-end", "end", "last", kept[-1:], count - 1 in lost, open_ends[1]))
        if lost_end and not on and len(frame)]
    for option, where, first, frame in ends:
        warnings.warn(f"{source}: the person is lost at the clip's {where}, so its {first} "
                      f"registered frame ({int(frame[0]) + start}) is taken as the move's "
                      f"{where}; if the move is under way there, register with {option}",
                      SportsRegWarning, stacklevel=2)
    if len(border):
        warnings.warn(f"{source}: the person touches the image border in {len(border)} "
                      f"frames ({describe_frames(border + start)}) and may be cut off there "
                      "(video.at_border_frames in result.json)", SportsRegWarning,
                      stacklevel=2)


def _run(args, config, pool, t_start, reference, span, masks, fps, criteria, body):
    from ..core import pipeline, report
    from ..core.errors import InputError

    (start, stop), camera, status = span, None, None
    notes = {"rotate": args.rotate} if args.rotate else None    # masks turned by --rotate
    video_source = args.video or args.masks
    if masks is None:
        from ..core.clip import PRIOR_ROUNDS, segment_clip
        from ..core.video import open_video, read_image
        import cv2
        clip = open_video(args.video, fps=args.fps, start=start, stop=stop,
                          short_side=args.work_size or None, rotate=args.rotate)
        fps = clip.fps
        if clip.size != clip.source_size and not args.quiet:
            print(f"working at {clip.size[0]}x{clip.size[1]} (the video is "
                  f"{clip.source_size[0]}x{clip.source_size[1]}; --work-size 0 keeps its size)")
        if len(clip) == 0 and args.frames:
            raise InputError(f"--frames {args.frames}: the video has {clip.source_frames} "
                             "frames", source=args.video)
        if len(clip) == 1 and args.frames:   # before the warnings on the clip's length
            raise InputError(f"a registration needs at least 2 frames; there is 1 in "
                             f"--frames {args.frames}", source=args.video)
        _warn_cut(args.frames, stop, clip.source_frames, "frames in the video")
        _warn_cut_inside(args.frames, start, stop, clip.source_frames, config)
        pipeline.check_clip_length(len(clip), reference, fps, config.overhang)
        _warn_durations(reference, len(clip), fps, config)
        plate = None
        if args.background:
            if os.path.isdir(args.background):
                raise InputError("--background must name an image file; this is a folder",
                                 source=args.background)
            if not os.path.isfile(args.background):
                raise InputError("--background: no such file", source=args.background)
            plate = read_image(args.background, what="the background plate")
            plate = clip.plate(cv2.cvtColor(plate, cv2.COLOR_BGR2RGB), args.background)
        # without a plate the clip's own background model leaves out where the person
        # probably is, and the camera (unless given) is fitted to each segmentation
        # (core.clip)
        size = tuple(clip.size)
        given = _given_camera(args, size, clip)
        if given is not None and tuple(given.size) != size:
            own = tuple(clip.source_size)
            raise InputError(f"the camera image is {given.size[0]}x{given.size[1]}, the video's "
                             f"frames {own[0]}x{own[1]}"
                             + (f" (worked on at {size[0]}x{size[1]}, --work-size)"
                                if size != own else "")
                             + ": the camera must be of the video's size",
                             source=args.camera_json)
        found = segment_clip(clip, reference, fps=fps, plate=plate, camera=given,
                             fixed=_fixed(args, clip),
                             config=config, rng=args.seed, grabcut=not args.no_grabcut,
                             progress=_Stages(args.quiet, 1 if plate is not None
                                              else 1 + PRIOR_ROUNDS), pool=pool, body=body)
        masks, status, camera = found.masks, found.segmentation.status, found.camera
        notes = clip.notes()
        if found.fit is not None:
            _say_camera(found.fit, clip)
    h, w = masks.shape[1:]
    if camera is None:
        camera = _given_camera(args, (w, h))
    if camera is None:
        from ..core.pipeline import fit_camera
        from ..core.segment import person_frames
        _Stages(args.quiet)("camera", 0, 1)
        fit = fit_camera(reference, masks[person_frames(status, len(masks))], fps=fps,
                         source=video_source,
                         config=config, rng=args.seed, pool=pool, body=body, **_fixed(args))
        _say_camera(fit)
        camera = fit.camera
    if tuple(camera.size) != (w, h):
        given = ("--camera-json" if args.camera_json else
                 "the camera of --azimuth, --elevation, --camera-scale and --offset")
        raise InputError(f"the camera image ({given}) is {camera.size[0]}x{camera.size[1]} but "
                         f"the masks are {w}x{h}"
                         + (f" (turned by --rotate {args.rotate})" if args.rotate else "")
                         + ": the camera must be of the masks' size",
                         source=args.camera_json or args.masks)
    # lost frames are left out, and listed; so are those where the person may be cut off
    from ..core.segment import border_frames, person_frames
    keep = person_frames(status, len(masks))
    lost = np.setdiff1d(np.arange(len(masks)), keep)
    border = keep[border_frames(masks[keep])]
    _warn_frames(video_source, status, lost, border, start, len(masks),
                 (config.open_begin, config.open_end))
    reg = pipeline.register(reference, masks[keep], camera=camera, fps=fps, config=config,
                            progress=_Bar(not args.quiet), rng=args.seed, pool=pool,
                            frames=keep + start, source=video_source, body=body)
    earlier = [n for n in report.RESULT_FILES.values()
               if os.path.isfile(os.path.join(args.out, n))]
    # the files by absolute paths: Load Result (in Blender, elsewhere) finds the video
    # summary.seconds is stages 2-4; this is from the command's start (reading, stage 1)
    segmented = args.video and not args.masks     # the plate and working size were used
    run = report.run_settings(config, args.seed, frames=[start, stop],
                              reference_scale=args.reference_scale,   # None: guessed
                              work_size=args.work_size if segmented else None,
                              rotate=args.rotate,
                              background=(os.path.abspath(args.background)
                                          if segmented and args.background else None),
                              seconds_start_to_result=time.perf_counter() - t_start)
    paths = report.write_report(args.out, reg,
                                reference_source=(args.reference_source
                                                  or os.path.abspath(args.reference)),
                                video_source=os.path.abspath(video_source),
                                frame_index=keep + start, lost_frames=lost + start,
                                border_frames=border + start,
                                video_notes=notes, criteria=criteria, run=run)
    if args.blend:
        from ..sportsreg_addon.headless import save_result_blend
        os.makedirs(os.path.dirname(os.path.abspath(args.blend)), exist_ok=True)
        try:
            save_result_blend(paths["result"], args.blend, reference_bvh=args.reference,
                              scale=args.reference_scale, video=args.video)
        except RuntimeError as e:   # Blender's own report of a failed save
            raise InputError(f"Blender could not save the .blend: {e}",
                             source=args.blend) from None
    s, whole = reg.seconds, time.perf_counter() - t_start
    of = f" of {len(masks)}" if len(lost) else ""
    print(f"registered {len(keep)}{of} frames against {reference.n_frames} reference frames: "
          f"mean posture error {reg.mean_error_deg:.1f} deg; "
          f"{len(keep) / s['total']:.2f} frames/s in stages 2-4 ({s['total']:.1f} s), "
          f"{len(keep) / whole:.2f} from start to end ({whole:.1f} s)")
    if criteria is not None:
        found = report.domain_of(reg, criteria)
        print(f"domain error ({criteria.name}): mean {found.total_deg.mean():.1f} deg")
    if reg.order is not None:
        print(report.describe_order(reg.order))
    print(f"wrote {paths['result']}, {paths['csv']}, {paths['plot']}"
          + (f", {os.path.abspath(args.blend)}" if args.blend else "")
          + (f" (replacing the earlier {', '.join(earlier)} there)" if earlier else ""))
    return 0
