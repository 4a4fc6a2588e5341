"""The add-on's settings: one property group on the scene, ``scene.sportsreg``."""

import bpy
from bpy.props import (BoolProperty, CollectionProperty, EnumProperty, FloatProperty,
                       IntProperty, PointerProperty, StringProperty)

__all__ = ["SPORTSREG_PG_part_result", "SPORTSREG_PG_scene", "PRESETS", "PATH_OPTIONS",
           "settings_config", "classes", "register", "unregister"]

# Options of a path property: from 4.5 Blender warns on a '//' (relative to the
# .blend) value unless the property says it takes one; older Blender rejects the flag.
PATH_OPTIONS = ({"PATH_SUPPORTS_BLEND_RELATIVE"} if bpy.app.version >= (4, 5, 0)
                else set())

# core.checks.MAX_FPS (a test keeps them equal; core is not imported here so
# that enabling the add-on stays fast)
MAX_FPS = 10000.0

# The paper's values (§8) and a quicker setting for a first look; the same as
# core.candidates.PRESETS (a test keeps them equal, as above).
PRESETS = {
    "PAPER": {"samples": 300, "iterations": 40, "lam": 0.9, "candidates": 30},
    "FAST": {"samples": 80, "iterations": 12, "lam": 0.75, "candidates": 24},
}


def _is_armature(self, ob):
    return ob.type == "ARMATURE"


def _is_camera(self, ob):
    return ob.type == "CAMERA"


def _apply_preset(self, context):
    values = PRESETS.get(self.preset)
    if values:
        for key, value in values.items():
            setattr(self, key, value)


def _reference_changed(self, context):
    """The Action follows the Reference: its own action, else the Action field
    only while it moves the new armature's bones (not the last rig's motion)."""
    from .body_model import animates_bones
    ob = self.reference
    ad = ob.animation_data if ob is not None else None
    if ad is not None and ad.action is not None:
        self.reference_action = ad.action
    elif self.reference_action is not None and (
            ob is None or not animates_bones(self.reference_action, ob)):
        self.reference_action = None


def _jump_to_worst(self, context):
    if 0 <= self.results_index < len(self.results):
        context.scene.frame_set(self.results[self.results_index].worst_frame)


class SPORTSREG_PG_part_result(bpy.types.PropertyGroup):
    """One row of the results list: a body part's error over the clip."""

    mean_deg: FloatProperty(name="Mean", description="Mean posture error of the part",
                            unit="NONE", precision=1)
    worst_deg: FloatProperty(name="Worst", description="Largest posture error of the part",
                             precision=1)
    worst_frame: IntProperty(name="Worst frame",
                             description="Scene frame of the part's largest error")
    # -1 in a list saved before it was kept: the panel shows the scene frame then
    worst_t: IntProperty(name="Worst video frame", default=-1,
                         description="Video frame of the part's largest error, as "
                                     "result.json's and errors.csv's t number it")


class SPORTSREG_PG_scene(bpy.types.PropertyGroup):
    """Settings of a registration, on ``scene.sportsreg``."""

    # reference (the expert)
    reference: PointerProperty(
        name="Reference", type=bpy.types.Object, poll=_is_armature,
        update=_reference_changed,
        description="Armature animated with the expert's reference motion, in metres "
                    "(import a BVH at the scale that makes it metres: CMU 0.056444)")
    reference_action: PointerProperty(
        name="Action", type=bpy.types.Action,
        description="The reference motion (defaults to the armature's action)")
    reference_fps: FloatProperty(
        name="Reference Rate", default=0.0, min=0.0, max=MAX_FPS, soft_max=240.0,
        description="Frame rate of the reference motion, frames per second (0: the "
                    "scene's). Blender's BVH importer keys one file frame per scene frame "
                    "unless its Scale FPS is on: a 120 fps mocap take imported without "
                    "Scale FPS needs 120 here")

    body_shape: EnumProperty(
        name="Body Shape", default="CAPSULES",
        items=[("MESH", "Armature's Mesh", "Fit the capsules the registration scores to the "
                "mesh skinned to the reference armature (its vertex groups); the standard "
                "capsules when no mesh is skinned to it"),
               ("CAPSULES", "Standard Capsules", "The standard capsules of the body parts, "
                "scaled to the skeleton's height, whatever mesh the armature has"),
               ("FILE", "Body File", "The capsules of a body file (from sportsreg body) or "
                "of a result.json's body, scaled to the skeleton's height")])
    body_file: StringProperty(
        name="Body File", subtype="FILE_PATH", options=PATH_OPTIONS,
        description="With Body Shape Body File: a body file (sportsreg body --out) or a "
                    "result.json whose body's capsules the registration scores")

    # performer (the video)
    source: EnumProperty(
        name="Performer", default="CLIP",
        items=[("CLIP", "Movie Clip", "Segment the performer from a movie clip"),
               ("MASKS", "Mask Folder", "Read foreground masks (one image a frame)")])
    clip: PointerProperty(name="Clip", type=bpy.types.MovieClip,
                          description="The performer's single-camera video")
    mask_dir: StringProperty(
        name="Masks", subtype="DIR_PATH", options=PATH_OPTIONS,
        description="Folder of foreground mask images, in frame order; they play at the "
                    "scene's frame rate")
    background: StringProperty(
        name="Background", subtype="FILE_PATH", options=PATH_OPTIONS,
        description="An image of the empty scene, for background subtraction "
                    "(estimated from the clip when empty)")
    rotate: EnumProperty(
        name="Rotate", default="0",
        description="Turn the clip's frames (its background image, the masks) for a clip "
                    "shot turned whose file does not say so; Blender already shows a file's "
                    "own rotation metadata, and so does the registration",
        items=[("0", "None", "The frames as Blender shows them"),
               ("90", "90° Clockwise", "Turn the frames a quarter clockwise"),
               ("180", "180°", "Turn the frames upside down"),
               ("270", "90° Counter-Clockwise", "Turn the frames a quarter counter-clockwise")])

    # camera
    camera_mode: EnumProperty(
        name="Camera", default="ESTIMATE",
        items=[("ESTIMATE", "Estimate", "Fit a scaled orthographic camera to the first "
                "frames (paper §4)"),
               ("OBJECT", "Camera Object", "Use an orthographic camera object")])
    camera: PointerProperty(name="Camera Object", type=bpy.types.Object, poll=_is_camera,
                            description="Orthographic camera that views the performer")

    # segment boundaries
    boundaries: EnumProperty(
        name="Boundaries", default="DETECT",
        items=[("DETECT", "Detect", "Detect the reference's segment boundaries (§3.1)"),
               ("MARKERS", "Markers", "Use the 'sportsreg:ref' timeline markers as the "
                "reference's segment boundaries")])
    alpha_deg: FloatProperty(
        name="α", default=60.0, min=1.0, max=179.0,
        description="Turn of the watched joint's motion direction that marks a boundary, "
                    "degrees (paper: 60 for Tai Chi, 120 for golf)")
    boundary_joint: StringProperty(name="Joint", default="RightHand",
                                   description="Joint whose change of direction marks "
                                               "segment boundaries (paper: right wrist)")
    free_order: BoolProperty(
        name="Free Order", default=False,
        description="The performer may have skipped or repeated segments of the reference: "
                    "find which, and register against the reference as performed")
    jump_weight: FloatProperty(
        name="Jump Weight", default=2.0, min=0.01, soft_max=10.0,  # core.pipeline.Config's
        description="With Free Order: what a skip or a repeat costs, in typical frame costs "
                    "(how many frames' worth it must explain better to be believed)")
    max_jump: IntProperty(
        name="Max Jump", default=1, min=1, soft_max=5,  # core.pipeline.Config's
        description="With Free Order: how many segments a skip may leave out (at the clip's "
                    "start and end too), or a repeat go back; the reference's segment count: "
                    "any (1 keeps a reference whose moves recur from swapping them)")

    # parameters
    preset: EnumProperty(
        name="Preset", default="PAPER", update=_apply_preset,
        items=[("PAPER", "Paper", "The paper's parameters (300 samples, 40 iterations)"),
               ("FAST", "Fast", "Fewer samples and iterations, for a first look"),
               ("CUSTOM", "Custom", "The advanced parameters below")])
    samples: IntProperty(name="Samples", default=300, min=10, soft_max=1000, max=10000,
                         description="Samples per body part in belief propagation")
    iterations: IntProperty(name="Iterations", default=40, min=1, soft_max=100, max=1000,
                            description="Belief propagation iterations")
    lam: FloatProperty(name="λ", default=0.9, min=0.01, max=1.0,  # core: (0, 1]
                       description="Belief propagation annealing: the sample spread and "
                                   "the joint tolerance shrink by this each iteration")
    k: FloatProperty(name="k", default=10.0, min=1.0, soft_max=50.0,
                   description="Temporal window factor: w = kL/L'")
    beta: FloatProperty(name="β", default=0.2, min=0.01, max=1.0, subtype="FACTOR",
                        description="Band of the temporal DP, as a fraction of L")
    slope_weight: FloatProperty(
        name="Rate Prior", default=0.2, min=0.0, soft_max=1.0,
        description="Stage 2: how strongly the correspondence keeps to the clip's mean rate "
                    "where the silhouettes cannot tell frames apart (0: the paper's DP)")
    candidates: IntProperty(name="Candidates", default=30, min=1, soft_max=100, max=1000,
                            description="Posture candidates kept per frame")
    smoothness: FloatProperty(
        name="Smoothness", default=0.5, min=0.0, soft_max=1.0,
        description="Stage 4 λ: weight of posture smoothness against closeness to the "
                    "expert when candidates are selected (eq. 13)")
    deviation_smooth: FloatProperty(
        name="Deviation Smoothing (s)", default=0.067, min=0.0, soft_max=0.5,
        description="Stage 4: s.d. in seconds of the smoothing over time of each part's "
                    "deviation from the expert, once candidates are selected (0: none)")
    seed: IntProperty(name="Seed", default=0, min=0, description="Random seed")
    workers: IntProperty(
        name="Workers", default=1, min=0, soft_max=16, max=64,
        description="Threads for stage 2 (0: one per core). Inside Blender the other "
                    "stages run in this process (from the command line they use worker "
                    "processes as well)")
    open_ends: BoolProperty(name="Open Ends", default=False,
                            description="The clip may start or stop off the reference")
    open_fraction: FloatProperty(
        name="Open Fraction", default=1.0, min=0.01, max=1.0, subtype="FACTOR",
        description="With Open Ends: part of the reference the clip may start or stop in "
                    "(1: anywhere)")
    overhang: FloatProperty(
        name="Overhang", default=0.0, min=0.0, max=0.9, subtype="FACTOR",
        description="Part of the clip that may come before the move starts and (as much "
                    "again) after it ends; those frames are flagged, not registered")

    output_dir: StringProperty(name="Output", subtype="DIR_PATH", default="//sportsreg/",
                             options=PATH_OPTIONS,
                               description="Folder for result.json, the CSV and plots")
    criteria: StringProperty(
        name="Criteria", subtype="FILE_PATH", options=PATH_OPTIONS,
        description="Domain criteria (paper §10): per-part weights and tolerances and tilt "
                    "rules that map the posture error to what matters in the sport; a "
                    "criteria JSON file, or a bundled one by name (taichi). Empty: none")

    # results
    result_path: StringProperty(name="Result", subtype="FILE_PATH", options=PATH_OPTIONS,
                                description="The result.json last applied")
    result_collection: PointerProperty(name="Result Collection", type=bpy.types.Collection,
                                       description="The collection of the result last "
                                                   "applied")
    results: CollectionProperty(type=SPORTSREG_PG_part_result)
    results_index: IntProperty(name="Part", default=0, update=_jump_to_worst)
    mean_error_deg: FloatProperty(name="Mean Error", precision=1)
    domain_name: StringProperty(name="Criteria Applied",
                                description="The criteria of the result last applied "
                                            "(empty: none)")
    domain_error_deg: FloatProperty(name="Mean Domain Error", precision=1)
    order_text: StringProperty(name="Segment Order",
                               description="The segments the result last applied performs, "
                                           "with Free Order (empty: registered without)")


def decimal(value):
    """A FloatProperty's value as the decimal it was set to (float).

    Blender keeps these in single precision, so 0.2 reads back as 0.20000000298;
    seven significant digits give the number typed (or core's default) back, so
    that the panel's run and the command line's match on the same settings."""
    return float(f"{value:.7g}")


def settings_config(settings):
    """The settings as a plain dict of pipeline parameters (for core and the CLI)."""
    f = decimal
    return {"preset": settings.preset.lower(), "samples": settings.samples, "iterations": settings.iterations,
            "lam": f(settings.lam), "k": f(settings.k), "beta": f(settings.beta),
            "slope_weight": f(settings.slope_weight),
            "candidates": settings.candidates, "seed": settings.seed,
            "alpha_deg": f(settings.alpha_deg), "boundary_joint": settings.boundary_joint,
            "open_ends": settings.open_ends, "open_fraction": f(settings.open_fraction),
            "overhang": f(settings.overhang), "workers": settings.workers,
            "free_order": settings.free_order, "jump_weight": f(settings.jump_weight),
            "max_jump": settings.max_jump,
            "smoothness": f(settings.smoothness),
            "deviation_smooth": f(settings.deviation_smooth)}


classes = (SPORTSREG_PG_part_result, SPORTSREG_PG_scene)


def register():
    for cls in classes:
        bpy.utils.register_class(cls)
    bpy.types.Scene.sportsreg = PointerProperty(type=SPORTSREG_PG_scene)


def unregister():
    del bpy.types.Scene.sportsreg
    for cls in reversed(classes):
        bpy.utils.unregister_class(cls)
