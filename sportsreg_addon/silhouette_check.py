"""Workbench silhouettes of the capsule body against core's rasteriser.

Core scores postures by rasterising its capsule body in numpy
(:func:`core.silhouette.render_mask`); the Blender side can render the same
body with Workbench (:func:`sportsreg_addon.render.render_masks`) from the
mesh that "Generate Capsule Body" makes (:func:`body_model.make_capsule_body`).
:func:`compare` renders both for the same postures and cameras and measures
their agreement (IoU), so that one can stand in for the other:

* Blender side: the BVH through Blender's importer, the capsule body skinned
  to the armature, an orthographic camera made from a core Camera, flat
  white-on-black masks without anti-aliasing;
* core side: :func:`core.bvh.read_bvh`, ``Body.from_skeleton``,
  :func:`project_capsules`, :func:`render_mask` at the same postures.

Each view's camera is a core Camera at the view's azimuth and the given
elevation whose scale fits every compared posture into 85 % of the image
height (or width), centred on the postures' joints (``Camera.looking_at``).

bpy is imported inside the functions only.
"""

import numpy as np

__all__ = ["compare", "add_arguments", "run", "DEFAULT_FRAMES"]

DEFAULT_FRAMES = (1, 90, 180, 260, 340, 420)  # scene frames (the file's frame 0 is 1)


def _iou(a, b):
    union = np.count_nonzero(a | b)
    return float(np.count_nonzero(a & b) / union) if union else 1.0


def _framing_camera(azimuth, elevation, points, size, *, fill=0.85):
    """A core Camera whose image holds (N, 3) `points` with a margin."""
    from ..core.camera import Camera
    unit = Camera(azimuth, elevation, 1.0, (0.0, 0.0), size)
    xy = unit.project(points)
    lo, hi = xy.min(0), xy.max(0)
    extent = np.maximum(hi - lo, 1e-6)
    scale = fill * min(size[0] / extent[0], size[1] / extent[1])
    # the centre of the projected box back in 3-D: along the image axes only
    centre = 0.5 * (lo + hi)
    r, u, _ = unit.rotation
    target = centre[0] * r - centre[1] * u
    return Camera(azimuth, elevation, scale, (0.0, 0.0), size).looking_at(target)


def compare(bvh_path, *, scale=0.05644, frames=DEFAULT_FRAMES, azimuths=(0, 90, 45),
            elevation=5, size=(320, 240)):
    """IoU between Workbench and core silhouettes of the capsule body.

    Parameters
    ----------
    bvh_path : str or os.PathLike, the reference motion.
    scale : float, keyword-only; BVH units to metres (CMU: 0.05644).
    frames : sequence of int scene frames, keyword-only (the BVH's first frame
        is scene frame 1).
    azimuths : sequence of float degrees, keyword-only; one view each.
    elevation : float degrees, keyword-only.
    size : (2,) int (width, height), keyword-only.

    Returns
    -------
    dict with ``views``: a list, per azimuth, of ``{"azimuth", "camera",
    "iou": {frame: float}, "mean", "min"}``; ``mean`` and ``min`` over all
    views and frames; ``frames``, ``size``, ``elevation``, ``bvh``,
    ``capsules`` (how many), and the mask areas in pixels
    (``area_workbench`` / ``area_core`` per view and frame, in ``views``).

    The current Blender file is replaced by a fresh one (reset_scene) and
    left holding the imported armature and its capsule body.
    """
    import os

    import bpy

    from ..core.body import Body
    from ..core.bvh import read_bvh
    from ..core.errors import InputError
    from ..core.silhouette import project_capsules, render_mask
    from . import blender_io, body_model, render

    frames = [int(f) for f in frames]
    if not frames or not azimuths:
        raise ValueError("compare needs at least one frame and one azimuth")
    size = (int(size[0]), int(size[1]))
    motion = read_bvh(bvh_path, scale=scale)
    bad = [f for f in frames if not 1 <= f <= motion.n_frames]
    if bad:
        raise InputError(f"frames {bad} are outside the take's 1..{motion.n_frames}",
                         source=os.fspath(bvh_path))
    body = Body.from_skeleton(motion.skeleton)
    g, x = motion.skeleton.forward_kinematics(motion.rotations[np.array(frames) - 1],
                                              motion.root[np.array(frames) - 1])
    ends3 = body.points(g, x, body.cap_points)  # (F, C, 2, 3)

    scene = blender_io.reset_scene()
    armature = blender_io.import_bvh(bvh_path, scale=scale)
    body_model.make_capsule_body(armature)

    views = []
    for az in azimuths:
        cam = _framing_camera(float(az), float(elevation), ends3.reshape(-1, 3), size)
        cam_ob = render.make_camera(cam, scene=scene)
        blender = render.render_masks(frames, scene=scene)
        ious, area_b, area_c = {}, {}, {}
        for k, f in enumerate(frames):
            ends, radius = project_capsules(body, g[k], x[k], cam)
            core_mask = render_mask(ends, radius, size)
            ious[f] = _iou(blender[k], core_mask)
            area_b[f] = int(blender[k].sum())
            area_c[f] = int(core_mask.sum())
        bpy.data.objects.remove(cam_ob)
        v = list(ious.values())
        views.append({"azimuth": float(az), "camera": cam.to_dict(), "iou": ious,
                      "mean": float(np.mean(v)), "min": float(np.min(v)),
                      "area_workbench": area_b, "area_core": area_c})
    every = [i for v in views for i in v["iou"].values()]
    return {"bvh": os.fspath(bvh_path), "scale": float(scale), "frames": frames,
            "size": list(size), "elevation": float(elevation),
            "capsules": int(len(body.cap_radius)), "views": views,
            "mean": float(np.mean(every)), "min": float(np.min(every))}


def add_arguments(parser):
    """Options of ``sportsreg bench workbench``."""
    import os
    repo = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
    parser.add_argument("--bvh", default=os.path.join(repo, "data", "sample",
                                                      "golf_cmu64_01.bvh"),
                        help="reference motion (default: the bundled golf take)")
    parser.add_argument("--scale", type=float, default=0.05644,
                        help="BVH units to metres (default: CMU's 0.05644)")
    parser.add_argument("--frames", type=int, nargs="+", default=list(DEFAULT_FRAMES),
                        metavar="F", help="scene frames to compare (the file's first is 1)")
    parser.add_argument("--azimuths", type=float, nargs="+", default=[0.0, 90.0, 45.0],
                        metavar="DEG", help="one view per azimuth")
    parser.add_argument("--elevation", type=float, default=5.0, help="degrees")
    parser.add_argument("--size", type=int, nargs=2, default=[320, 240],
                        metavar=("W", "H"), help="image size in pixels")
    parser.add_argument("--json", metavar="FILE", help="also write the figures to FILE")


def run(args):
    """Print the IoU table (and write --json); returns 0."""
    out = compare(args.bvh, scale=args.scale, frames=args.frames, azimuths=args.azimuths,
                  elevation=args.elevation, size=tuple(args.size))
    w, h = out["size"]
    print(f"Workbench vs core rasteriser, IoU per view: mean, min "
          f"({len(out['frames'])} frames, {w}x{h}, elevation {out['elevation']:g} deg)")
    print(f"  {'azimuth':>8} {'mean':>7} {'min':>7}")
    for v in out["views"]:
        print(f"  {v['azimuth']:>8g} {v['mean']:>7.4f} {v['min']:>7.4f}")
    print(f"  {'all':>8} {out['mean']:>7.4f} {out['min']:>7.4f}")
    if args.json:
        from ..core.io import write_json
        write_json(args.json, out)
    return 0
