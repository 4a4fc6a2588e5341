"""``sportsreg body``: a body file of the registration's capsules fitted to a mesh.

``sportsreg body --reference REF.bvh --out body.json`` imports the BVH into
Blender, skins to it the body synth renders performers with
(:func:`.render.make_body`), fits core's capsules to that mesh
(:func:`.body_model.mesh_body`) and writes them as a body file (schema
``sportsreg.body/1``) for ``sportsreg register --body``. What it adds to
Blender's data is removed again, and the selection is put back. Inside
Blender, with the panel's Body Shape "Armature's Mesh", a registration (the
panel's, or the headless command's with ``@armature``) fits the capsules to
the armature's own skinned mesh instead.

This module must not import bpy at import time (the CLI imports it to build
its arguments); bpy is imported inside :func:`run`.
"""

__all__ = ["add_arguments", "run", "fitted_body"]


def add_arguments(parser):
    parser.add_argument("--reference", required=True, metavar="REF.bvh",
                        help="the skeleton to generate the body over (a BVH)")
    parser.add_argument("--reference-scale", type=float, default=None, metavar="M",
                        help="metres per BVH unit (default: guessed from the skeleton's "
                             "height)")
    parser.add_argument("--out", required=True, metavar="BODY.json",
                        help="the body file to write (an earlier body file there is "
                             "replaced; any other file is refused)")


def fitted_body(armature, body):
    """`body` (core's Body over `armature`'s joints, in any object) with the capsules
    of the mesh skinned to `armature` -> (Body, warnings)."""
    from ..core.body import Body
    from . import body_model
    own = Body.from_skeleton(body_model.read_skeleton(armature))  # the armature's bone order
    fitted, warnings = body_model.mesh_body(armature, own)
    return body.with_shape(fitted.shape_dict(), source=armature.name), warnings


def run(args):
    import os
    import warnings as _warnings

    import bpy
    import numpy as np

    from ..commands.register import body_of_skeleton, check_reference_scale
    from ..core.body import BODY_SCHEMA, write_shape
    from ..core.bvh import read_bvh
    from ..core.errors import InputError, SportsRegWarning
    from ..core.io import check_output_file, read_json
    from ..core.motion import guess_units
    from . import blender_io, render
    scale = args.reference_scale
    if scale is not None and not (0 < scale < float("inf")):
        raise InputError(f"--reference-scale must be a number > 0, got {scale}")
    out = check_output_file(args.out, "--out", inputs=[args.reference])
    if os.path.exists(out):    # only an earlier body file is replaced
        try:
            earlier = read_json(out, "--out")
        except InputError:
            earlier = None
        if not isinstance(earlier, dict) or earlier.get("schema") != BODY_SCHEMA:
            raise InputError("--out names a file that is not a body file; it is left as it "
                             "is: name a new file", source=out)
    reference = read_bvh(args.reference)
    if scale is None:
        scale, unit = guess_units(reference)
        print(f"reference in {unit} ({scale:g} m per unit), guessed from its height; "
              "--reference-scale gives the unit")
    check_reference_scale(reference, scale)   # a body generated for it would be no person's
    body = body_of_skeleton(reference.scaled(scale).skeleton, args.reference)
    before = {k: set(getattr(bpy.data, k)) for k in ("objects", "meshes", "armatures",
                                                      "actions")}
    with blender_io.kept_selection():
        try:
            arm = blender_io.import_bvh(args.reference, scale=scale, update_scene=False)
            render.make_body(arm)
            fitted, warnings = fitted_body(arm, body)
        finally:   # leave the user's Blender data as it was
            for kind, had in before.items():
                coll = getattr(bpy.data, kind)
                for item in [i for i in coll if i not in had]:
                    coll.remove(item)
    for w in warnings:
        _warnings.warn(w, SportsRegWarning, stacklevel=2)
    write_shape(out, fitted)
    ratio = fitted.cap_radius / body.cap_radius
    n = int(np.count_nonzero(ratio != 1.0))    # the others kept the standard radius
    print(f"wrote {out}: {n} of {len(ratio)} capsules fitted to the generated body, "
          f"{ratio.min():.2f}-{ratio.max():.2f} times the standard radii "
          f"(median {float(np.median(ratio)):.2f})")
    return 0
