"""The body model from Blender data: an armature's skeleton and motion, its skinned mesh.

Conventions between Blender and core. A core joint frame is world-aligned at
the rest pose (as in BVH); a Blender bone has its own rest orientation
``Rest`` (``bone.matrix_local``) in armature space. With ``A`` the rotation of
the armature object, a pose bone's armature-space matrix ``Pm`` and core's
world rotation ``G`` of the same joint are related by::

    G = A Pm Rest⁻¹ A⁻¹            (world-aligned core frame)
    basis = Rest⁻¹ A⁻¹ L A Rest     (pose bone rotation from core local L)

so :func:`read_motion` and :func:`pose_channels` are inverses. Bones move only
by rotation, except the root, which also moves by location (as BVH does).

numpy goes in and out of Blender through ``foreach_get`` / ``foreach_set``;
the only Python loop over frames is the one ``scene.frame_set`` needs.
"""

import numpy as np

import bpy

from ..core import rotations as rot
from ..core.errors import InputError
from ..core.motion import Motion
from ..core.skeleton import Skeleton
from .blender_io import at_frames

__all__ = ["armature_action", "action_frames", "bone_order", "rest_matrices", "read_skeleton",
           "unit_problems", "animates_bones",
           "read_motion", "pose_channels", "skinned_meshes", "part_vertices",
           "mesh_body",
           "capsule_mesh", "make_capsule_body"]


def _check_armature(armature):
    if armature is None or getattr(armature, "type", None) != "ARMATURE":
        raise InputError(f"{getattr(armature, 'name', armature)!r} is not an armature: "
                         "pick the armature that carries the reference motion")
    if len(armature.data.bones) == 0:
        raise InputError(f"armature {armature.name!r} has no bones")


def armature_action(armature, action=None):
    """The reference motion of `armature`: `action` when given, else the action
    assigned to it; InputError that says what to do when there is none."""
    _check_armature(armature)
    if action is None:
        ad = armature.animation_data
        if ad is None or ad.action is None:
            raise InputError(f"armature {armature.name!r} has no action: import a BVH "
                             "(File > Import > Motion Capture) or pick the reference action")
        action = ad.action
    if _has_keys(action) and not animates_bones(action, armature):  # keyless: action_frames
        raise InputError(f"action {action.name!r} keys none of the bones of armature "
                         f"{armature.name!r}: pick the action that holds its motion")
    return action


def _fcurves(action):
    """Every F-curve of an action (slotted actions of Blender 4.4+, or legacy)."""
    if not hasattr(action, "layers"):
        return list(action.fcurves)
    return [fc for layer in action.layers for strip in layer.strips
            for bag in strip.channelbags for fc in bag.fcurves]


def animates_bones(action, armature):
    """Whether `action` has a curve of a pose bone of `armature` (an object's
    own action, or another rig's, moves none of its bones). The bones are the
    armature data's: an armature Blender has not evaluated yet has no pose."""
    # a bone's curves start 'pose.bones["NAME"]', NAME escaped as Blender writes it
    prefixes = tuple(f'pose.bones["{bpy.utils.escape_identifier(b.name)}"]'
                     for b in armature.data.bones)
    return bool(prefixes) and any(fc.data_path.startswith(prefixes)
                                  for fc in _fcurves(action))


def action_frames(action):
    """The whole scene frames of an action's keys, first to last (a range).

    An import with Scale FPS keys at fractional frames and its frame range can
    end at one (112.75): rounding would read a frame past the last key.
    """
    if not _has_keys(action):  # Blender gives a keyless action a range of one frame
        raise InputError(f"action {action.name!r} has no keyframes: import the reference's "
                         "motion into it, or pick the action that holds it")
    a, b = action.frame_range
    return range(int(np.ceil(a - 1e-6)), int(np.floor(b + 1e-6)) + 1)


def _has_keys(action):
    """Whether an action holds a keyframe (slotted actions of Blender 4.4+, or legacy)."""
    return any(len(fc.keyframe_points) for fc in _fcurves(action))


def bone_order(armature):
    """Bones in topological order (parents first).

    Returns
    -------
    names : list of str, (J,)
    parents : (J,) intp, -1 for the root
    index : (J,) intp, each joint's position in ``armature.pose.bones``
    """
    _check_armature(armature)
    bones = armature.data.bones
    pos = {b.name: k for k, b in enumerate(bones)}
    children = {}
    roots = []
    for b in bones:
        (children.setdefault(b.parent.name, []) if b.parent else roots).append(b.name)
    if len(roots) != 1:
        raise InputError(f"armature {armature.name!r} has {len(roots)} root bones "
                         f"({', '.join(roots[:4])}); core needs one skeleton with one root")
    names, stack = [], [roots[0]]
    while stack:  # depth-first, children in Blender's order
        n = stack.pop()
        names.append(n)
        stack.extend(reversed(children.get(n, [])))
    order = {n: k for k, n in enumerate(names)}
    parents = np.array([order[bones[n].parent.name] if bones[n].parent else -1
                        for n in names], dtype=np.intp)
    return names, parents, np.array([pos[n] for n in names], dtype=np.intp)


def _matrices(collection, attr, n):
    buf = np.empty(n * 16, dtype=np.float32)
    collection.foreach_get(attr, buf)
    # foreach_get gives Blender's column-major 4x4 storage
    return buf.reshape(n, 4, 4).transpose(0, 2, 1).astype(float)


def _vectors(collection, attr, n):
    buf = np.empty(n * 3, dtype=np.float32)
    collection.foreach_get(attr, buf)
    return buf.reshape(n, 3).astype(float)


def _nearest_rotation(m):
    """(..., 3, 3) matrices -> the rotations nearest them (scale and float32 noise gone)."""
    u, _, vt = np.linalg.svd(m)
    return u @ vt


def _object_frame(ob):
    """(4, 4) world matrix and (3, 3) pure rotation A of an object."""
    m = np.array(ob.matrix_world, dtype=float)
    return m, _nearest_rotation(m[:3, :3])


def rest_matrices(armature):
    """(B, 3, 3) rest rotations and (B, 3) heads, (B, 3) tails, armature space,
    in ``armature.data.bones`` order."""
    bones = armature.data.bones
    n = len(bones)
    rest = _nearest_rotation(_matrices(bones, "matrix_local", n)[:, :3, :3])
    return rest, _vectors(bones, "head_local", n), _vectors(bones, "tail_local", n)


def read_skeleton(armature):
    """The armature's rest skeleton as a core Skeleton, in world space (metres).

    Offsets are rest head minus parent rest head; leaf bones get their tail as
    end site; the root's offset is its rest head (as a BVH root's OFFSET).
    """
    names, parents, idx = bone_order(armature)
    m, _ = _object_frame(armature)
    _, heads, tails = rest_matrices(armature)
    hw = heads[idx] @ m[:3, :3].T + m[:3, 3]
    tw = tails[idx] @ m[:3, :3].T + m[:3, 3]
    offsets = hw - np.where(parents[:, None] >= 0, hw[np.maximum(parents, 0)], 0.0)
    leaf = np.ones(len(names), dtype=bool)
    leaf[parents[parents >= 0]] = False
    tips = np.where(leaf[:, None], tw - hw, np.nan)
    return Skeleton(names, parents, offsets, tips)


def unit_problems(armature):
    """Why `armature`, at its rest pose in world space, is not a person in metres
    (list of str): core's thresholds and the camera's scale are in metres.

    The units a height fits are core's (core.motion.height_units), as the command
    line's guess.
    """
    from ..core.motion import height_units, standing_height
    height = standing_height(read_skeleton(armature))
    if height_units(height) == (1.0, "metres"):
        return []
    return [f"armature {armature.name!r} is {height:.3g} m tall, not a "
            "person in metres: import the BVH at the scale that makes it metres (File > "
            "Import > Motion Capture > Scale; CMU files: 0.056444)"]


def _scene_fps(scene):
    return scene.render.fps / scene.render.fps_base


def read_motion(armature, *, frames=None, scene=None, action=None, fps=None):
    """The armature's animation as a core Motion.

    Parameters
    ----------
    armature : bpy.types.Object, an armature with an action.
    frames : sequence of int scene frames, keyword-only; default every frame
        of the action's frame range.
    scene : bpy.types.Scene, keyword-only; default the current scene.
    action : bpy.types.Action, keyword-only; another action to read than the
        assigned one, or the one to read when none is assigned (assigned while
        reading, then the assignment, or the lack of animation data, is restored).
    fps : float, keyword-only; the motion's frame rate; default the scene's.
        (Blender's BVH importer keys one file frame per scene frame unless its
        Scale FPS is on, so a 120 fps take in a 30 fps scene needs 120 here.)

    Returns
    -------
    Motion whose joint world positions equal Blender's pose-bone heads.
    """
    ad = armature.animation_data
    if action is not None and (ad is None or action != ad.action):
        with _assigned(armature, action):
            return read_motion(armature, frames=frames, scene=scene, fps=fps)
    action = armature_action(armature)
    scene = bpy.context.scene if scene is None else scene
    if fps is not None and not (np.isfinite(fps) and fps > 0):
        raise InputError(f"reference frame rate must be positive, got {fps!r}")
    if frames is None:
        frames = action_frames(action)
    frames = [int(f) for f in frames]
    if not frames:
        raise InputError(f"action {action.name!r} has no frames")
    skeleton = read_skeleton(armature)   # its offsets turned by the object as it is now
    names, parents, idx = bone_order(armature)
    now, a0 = _object_frame(armature)
    rest, _, _ = rest_matrices(armature)
    rest = rest[idx]
    n = len(armature.pose.bones)
    pose = np.empty((len(frames), n, 4, 4))
    world = np.empty((len(frames), 4, 4))   # the object's own (keyed, or by a parent)

    def read(k):
        pose[k] = _matrices(armature.pose.bones, "matrix", n)
        world[k] = np.array(armature.matrix_world, dtype=float)

    at_frames(armature, scene, frames, read)
    _check_object_scale(armature, now, world, frames, scene.frame_current)
    pose = pose[:, idx]
    a = _nearest_rotation(world[:, :3, :3])              # (T, 3, 3) the object's turn
    # G = A_t Pm Rest^T A0^T, then local = G_parent^T G
    g = _nearest_rotation(a[:, None] @ pose[..., :3, :3] @ np.swapaxes(rest, -1, -2) @ a0.T)
    local = g.copy()
    child = parents >= 0
    local[:, child] = np.swapaxes(g[:, parents[child]], -1, -2) @ g[:, child]
    heads = (np.einsum("tab,tjb->tja", world[:, :3, :3], pose[..., :3, 3])
             + world[:, None, :3, 3])
    rate = _scene_fps(scene) if fps is None else float(fps)
    motion = Motion(skeleton, local, heads[:, 0], rate, source=armature.name)
    _check_rigid(motion, heads, frames)
    return motion


def _check_object_scale(armature, now, world, frames, current, tol=1e-4):
    """InputError when the armature object's size at `frames` ((T, 4, 4) world
    matrices) is not its size `now` ((4, 4), at scene frame `current`), which the
    skeleton is read at: core's skeleton has one size."""
    size = np.cbrt(np.abs(np.linalg.det(world[:, :3, :3])))
    size_now = float(np.cbrt(abs(np.linalg.det(now[:3, :3]))))
    k = int(np.argmax(np.abs(size / size_now - 1.0)))
    if abs(size[k] / size_now - 1.0) > tol:
        raise InputError(f"armature {armature.name!r} changes size over its frames (its "
                         f"object, or a parent, is scaled {size_now:.4g} at frame {current} "
                         f"and {size[k]:.4g} at frame {frames[k]}): a skeleton has one size; "
                         "key its scale constant")


def _check_rigid(motion, heads, frames, tol=1e-4):
    """Warn when core's skeleton does not reproduce Blender's bone heads.

    That happens when bones other than the root move by location or scale, or
    do not inherit their parent's rotation; core models none of these.
    """
    off = np.linalg.norm(motion.positions() - heads, axis=-1)
    if off.max() > tol:
        import warnings
        from ..core.errors import SportsRegWarning
        t, j = np.unravel_index(np.argmax(off), off.shape)
        warnings.warn(f"{motion.source}: bone {motion.skeleton.names[j]!r} is "
                      f"{off[t, j]:.3g} m away from where its parent's rotation puts it at "
                      f"frame {frames[t]} (it moves by location or scale, or does not "
                      "inherit rotation); the registration treats bones as rigid",
                      SportsRegWarning, stacklevel=3)


class _assigned:
    """Assign `action` to `armature` for a while; restore action and slot after,
    or remove the animation data when it was made for this."""

    def __init__(self, armature, action):
        self.armature, self.action = armature, action

    def __enter__(self):
        self.created = self.armature.animation_data is None
        ad = self.armature.animation_data_create()
        # action slots exist from Blender 4.4
        self.old = (ad.action, getattr(ad, "action_slot", None))
        ad.action = self.action
        if getattr(ad, "action_slot", False) is None and len(self.action.slots):
            ad.action_slot = self.action.slots[0]

    def __exit__(self, *exc):
        if self.created:
            self.armature.animation_data_clear()
            return False
        ad = self.armature.animation_data
        ad.action = self.old[0]
        if self.old[0] is not None and hasattr(ad, "action_slot"):
            ad.action_slot = self.old[1]
        return False


def pose_channels(armature, local_rotations, root):
    """Pose-bone channels that put `armature` in given core postures.

    Parameters
    ----------
    armature : bpy.types.Object
    local_rotations : (T, J, 3, 3) core local rotations, joints in
        :func:`bone_order`.
    root : (T, 3) root joint world positions.

    Returns
    -------
    quaternions : (T, J, 4) ``rotation_quaternion`` (w, x, y, z), sign-continuous
        over time so that Blender's per-component interpolation is sound.
    location : (T, 3) the root bone's ``location``.
    """
    _, parents, idx = bone_order(armature)
    m, a = _object_frame(armature)
    rest, heads, _ = rest_matrices(armature)
    rest = rest[idx]
    basis = (np.swapaxes(rest, -1, -2) @ a.T @ np.asarray(local_rotations, dtype=float)
             @ a @ rest)
    q = rot.matrix_to_quat(basis)
    # keep each channel's sign continuous along time
    flip = np.sign(np.einsum("tjk,tjk->tj", q[1:], q[:-1]))
    flip = np.cumprod(np.where(flip == 0, 1.0, flip), axis=0)
    q[1:] *= flip[..., None]
    inv = np.linalg.inv(m)
    arm_root = np.asarray(root, dtype=float) @ inv[:3, :3].T + inv[:3, 3]
    location = (arm_root - heads[idx[0]]) @ rest[0]
    return q, location


def skinned_meshes(armature):
    """Mesh objects of the armature's scenes deformed by `armature` (an Armature
    modifier that is on, in the viewport or the render, or an armature parent).

    A mesh in no scene of the armature's (kept only by a fake user, or in another
    scene) or whose modifier is switched off is not its body.
    """
    scenes = set(armature.users_scene)
    out = []
    for ob in bpy.data.objects:
        if ob.type != "MESH" or not scenes & set(ob.users_scene):
            continue
        mod = any(md.type == "ARMATURE" and md.object == armature
                  and (md.show_viewport or md.show_render) for md in ob.modifiers)
        if mod or (ob.parent == armature and ob.parent_type == "ARMATURE"):
            out.append(ob)
    return out


def _group_vertices(ob, group, threshold, depsgraph):
    """(N, 3) world rest positions of `ob`'s vertices whose weight in `group` > threshold.

    Blender has no bulk read of vertex weights, so a temporary object with only
    a Mask modifier is evaluated (no Python loop per vertex); it is removed
    before returning.
    """
    tmp = bpy.data.objects.new("~sportsreg_mask", ob.data)
    try:
        tmp.matrix_world = ob.matrix_world
        bpy.context.scene.collection.objects.link(tmp)
        # vertex group names live on the mesh, so `tmp` shares them
        md = tmp.modifiers.new("mask", "MASK")
        md.vertex_group = group
        md.threshold = threshold
        depsgraph.update()
        ev = tmp.evaluated_get(depsgraph)
        me = ev.to_mesh()
        try:
            co = _vectors(me.vertices, "co", len(me.vertices))
        finally:
            ev.to_mesh_clear()
        m = np.array(ob.matrix_world, dtype=float)
        return co @ m[:3, :3].T + m[:3, 3]
    finally:
        bpy.data.objects.remove(tmp)


def part_vertices(armature, body, *, meshes=None, threshold=0.5):
    """Per-part vertex sets of the skinned mesh, in each part's bone frame.

    Parameters
    ----------
    armature : bpy.types.Object
    body : core Body over :func:`read_skeleton` (names in its order).
    meshes : list of mesh objects, keyword-only; default :func:`skinned_meshes`.
    threshold : float, keyword-only; a vertex belongs to a bone when its weight
        in the bone's vertex group exceeds this.

    Returns
    -------
    dict part name -> (N, 3) ndarray, vertex positions relative to the part's
    drive joint in its rest frame (world-aligned at rest, as core's frames).
    InputError when a mesh has no vertex groups named after bones.
    """
    meshes = skinned_meshes(armature) if meshes is None else list(meshes)
    if not meshes:
        raise InputError(f"no mesh is skinned to armature {armature.name!r}: generate a "
                         "capsule body (SportsReg > Body) or add an Armature modifier")
    sk = body.skeleton
    m = np.array(armature.matrix_world, dtype=float)
    _, heads, _ = rest_matrices(armature)
    _, _, idx = bone_order(armature)
    joint_world = heads[idx] @ m[:3, :3].T + m[:3, 3]
    depsgraph = bpy.context.evaluated_depsgraph_get()
    out = {name: [] for name in body.names}
    for ob in meshes:
        groups = [vg.name for vg in ob.vertex_groups if vg.name in sk.names]
        if not groups:
            raise InputError(f"mesh {ob.name!r} has no vertex groups named after the bones "
                             f"of {armature.name!r}: skin it (Ctrl+P > With Automatic "
                             "Weights) or generate a capsule body")
        for g in groups:
            p = body.joint_part[sk.index(g)]
            pts = _group_vertices(ob, g, threshold, depsgraph)
            out[body.names[p]].append(pts - joint_world[body.joint[p]])
    return {k: (np.concatenate(v) if v else np.empty((0, 3))) for k, v in out.items()}


def mesh_body(armature, body, *, meshes=None):
    """`body` with its capsules fitted to the mesh skinned to `armature` (core's
    ``Body.fitted_to`` over :func:`part_vertices`) -> (Body, warnings: list of str).

    `body` is core's Body over :func:`read_skeleton` of the armature (its joint
    order and rest pose: :func:`part_vertices` reads the vertices so; for a
    skeleton core read otherwise, a BVH's, carry the result over with
    ``Body.with_shape``). InputError as :func:`part_vertices` when no mesh with
    vertex groups is skinned to it.
    """
    meshes = skinned_meshes(armature) if meshes is None else list(meshes)
    name = ", ".join(ob.name for ob in meshes)
    fitted, fit = body.fitted_to(part_vertices(armature, body, meshes=meshes), name=name)
    warnings = []
    kept = [p for p in body.names if not fit.fitted[body.cap_part == body.names.index(p)].all()]
    if not fit.fitted.any():
        warnings.append(f"mesh {name}: no part has vertices enough near its bones to fit "
                        "(is the mesh on the skeleton, in its rest pose?); the standard "
                        "capsules")
    elif kept:
        warnings.append(f"mesh {name}: too few vertices of {', '.join(kept)} to fit; the "
                        "standard capsules there")
    for part, n in fit.left_out.items():
        warnings.append(f"mesh {name}: {n} vertices of {part} lie far from the body (a prop "
                        "skinned to it?) and do not shape it")
    return fitted, warnings


def capsule_mesh(p0, p1, radius, *, segments=12, rings=4):
    """Triangle/quad mesh of capsules, vectorised over C capsules.

    Parameters
    ----------
    p0, p1 : (C, 3) end points; radius : (C,)

    Returns
    -------
    verts : (C*V, 3), faces : (C*F, 4) vertex indices (triangles repeat their
    last index), capsule : (C*V,) intp, the capsule of each vertex, end :
    (C*V,) intp, the end (0 at p0, 1 at p1) whose half-capsule holds the vertex.

    Vertices sit at ``radius * pi / (n sin(pi/n))`` from the axis (n =
    `segments`): a regular n-gon of that size has the circle's mean width, so
    the mesh's silhouette matches the capsule's on average instead of always
    falling short of it (as an inscribed polygon does).
    """
    p0, p1 = np.atleast_2d(p0).astype(float), np.atleast_2d(p1).astype(float)
    radius = np.broadcast_to(np.asarray(radius, dtype=float), (len(p0),))
    # unit capsule along +z: rings of latitude over two hemispheres
    lat = np.concatenate([np.linspace(-np.pi / 2, 0, rings + 1)[1:],
                          np.linspace(0, np.pi / 2, rings + 1)[:-1]])
    top = np.concatenate([np.zeros(rings), np.ones(rings)])  # shifted to the far end
    lon = np.linspace(0, 2 * np.pi, segments, endpoint=False)
    ring = np.stack([np.cos(lat)[:, None] * np.cos(lon), np.cos(lat)[:, None] * np.sin(lon),
                     np.broadcast_to(np.sin(lat)[:, None], (len(lat), segments))], -1)
    unit = np.concatenate([[[0, 0, -1]], ring.reshape(-1, 3), [[0, 0, 1]]])
    is_top = np.concatenate([[0.0], np.repeat(top, segments), [1.0]])
    nv = len(unit)
    # faces: bottom fan, quads between rings, top fan
    r = np.arange(len(lat))[:, None] * segments + 1
    s = np.arange(segments)
    quads = np.stack([r[:-1] + s, r[:-1] + (s + 1) % segments, r[1:] + (s + 1) % segments,
                      r[1:] + s], -1).reshape(-1, 4)
    bottom = np.stack([np.zeros(segments, int), 1 + (s + 1) % segments, 1 + s, 1 + s], -1)
    last = r[-1, 0]
    topf = np.stack([last + s, last + (s + 1) % segments, np.full(segments, nv - 1),
                     np.full(segments, nv - 1)], -1)
    faces = np.concatenate([bottom, quads, topf])
    # place each capsule: axis z along p1 - p0
    d = p1 - p0
    length = np.linalg.norm(d, axis=-1)
    z = d / np.maximum(length, 1e-9)[:, None]
    z[length < 1e-9] = (0.0, 0.0, 1.0)
    helper = np.where(np.abs(z[:, 2:3]) < 0.9, [[0.0, 0.0, 1.0]], [[1.0, 0.0, 0.0]])
    x = np.cross(helper, z)
    x /= np.linalg.norm(x, axis=-1, keepdims=True)
    y = np.cross(z, x)
    frame = np.stack([x, y, z], -1)  # columns
    # rings are n-gons: widen the unit capsule to the circle's mean width
    widen = np.pi / (segments * np.sin(np.pi / segments))
    local = unit[None] * (widen * radius)[:, None, None]
    local[..., 2] += is_top[None] * length[:, None]
    verts = np.einsum("cab,cvb->cva", frame, local) + p0[:, None]
    c = len(p0)
    faces = (faces[None] + (np.arange(c) * nv)[:, None, None]).reshape(-1, 4)
    return (verts.reshape(-1, 3), faces, np.repeat(np.arange(c), nv),
            np.tile(is_top.astype(np.intp), c))


def _end_bones(skeleton, cap_points):
    """(C, 2) intp: the bone that carries each end of each capsule.

    Core places a capsule's ends at their own points, each moving with its
    joint. A point is rigid in two bones' frames: a joint's head in the joint's
    bone and its parent's, a tip in its joint's bone only. Each end goes to the
    bone of the first step along the skeleton towards the other end (the
    joint's own bone when the other end lies below it, else its parent), so a
    capsule whose ends share a bone moves rigidly with it, and one spanning
    more joints (shoulder to shoulder, hips to spine) keeps both ends where
    core puts them.
    """
    out = np.empty(cap_points.shape[:2], dtype=np.intp)
    for c, ((a, tip_a), (b, tip_b)) in enumerate(cap_points):
        for e, (j, tip, k) in enumerate(((a, tip_a, b), (b, tip_b, a))):
            down = tip or skeleton.is_ancestor(j, k) or skeleton.parents[j] < 0
            out[c, e] = j if down else skeleton.parents[j]
    return out


def _capsules(armature, skeleton):
    """(C, 3) p0, (C, 3) p1, (C,) radius, (C, 2) bone of each end, world rest."""
    from ..core.body import Body
    g, x = skeleton.rest_pose(skeleton.offsets[0])
    try:
        body = Body.from_skeleton(skeleton)
    except InputError:
        body = None
    if body is not None:
        pts = body.points(g, x, body.cap_points)
        return pts[:, 0], pts[:, 1], body.cap_radius, _end_bones(skeleton, body.cap_points)
    # no part map fits: one capsule per bone, head to tail
    _, heads, tails = rest_matrices(armature)
    _, _, idx = bone_order(armature)
    m = np.array(armature.matrix_world, dtype=float)
    h = heads[idx] @ m[:3, :3].T + m[:3, 3]
    t = tails[idx] @ m[:3, :3].T + m[:3, 3]
    length = np.linalg.norm(t - h, axis=-1)
    own = np.repeat(np.arange(len(h))[:, None], 2, axis=1)
    return h, t, np.clip(0.15 * length, 0.02, 0.12), own


def make_capsule_body(armature, *, collection=None, name=None):
    """A capsule mesh skinned to `armature`, each half-capsule rigidly to one bone.

    Capsules follow the core part map when one fits the skeleton (the same end
    points and radii as core's ``Body``; each end moves with a bone that keeps
    it where core's forward kinematics puts it), else one per bone. Returns
    the new mesh object, parented to the armature with an Armature modifier,
    linked into `collection` (default: the armature's first collection).
    """
    skeleton = read_skeleton(armature)
    p0, p1, radius, end_bone = _capsules(armature, skeleton)
    verts, faces, cap, end = capsule_mesh(p0, p1, radius)
    bone = end_bone[cap, end]
    m = np.array(armature.matrix_world, dtype=float)
    inv = np.linalg.inv(m)
    verts = verts @ inv[:3, :3].T + inv[:3, 3]  # armature object space
    name = name or f"{armature.name} capsules"
    me = bpy.data.meshes.new(name)
    tri = faces[:, 2] == faces[:, 3]
    sizes = np.where(tri, 3, 4)
    # polygons in their original order, each with 3 or 4 loops
    keep = np.ones(faces.shape, dtype=bool)
    keep[tri, 3] = False
    loops = faces[keep]
    me.vertices.add(len(verts))
    me.vertices.foreach_set("co", verts.astype(np.float32).ravel())
    me.loops.add(len(loops))
    me.loops.foreach_set("vertex_index", loops.astype(np.int32))
    me.polygons.add(len(faces))
    starts = np.concatenate([[0], np.cumsum(sizes)[:-1]]).astype(np.int32)
    me.polygons.foreach_set("loop_start", starts)
    me.update(calc_edges=True)
    me.validate()
    ob = bpy.data.objects.new(name, me)
    ob.matrix_world = armature.matrix_world
    cols = [collection] if collection is not None else list(armature.users_collection)
    (cols[0] if cols else bpy.context.scene.collection).objects.link(ob)
    ob.parent = armature
    ob.matrix_parent_inverse.identity()
    ob.matrix_basis.identity()
    names = skeleton.names
    vertex_ids = np.arange(len(verts))
    for j in np.unique(bone):
        vg = ob.vertex_groups.new(name=names[j])
        vg.add(vertex_ids[bone == j].tolist(), 1.0, "REPLACE")
    md = ob.modifiers.new("Armature", "ARMATURE")
    md.object = armature
    return ob
