"""Ground-truth rendering with Blender: a body mesh, a camera from core, Workbench passes.

The body here is deliberately *not* core's capsule model (the synthetic
videos are ground truth for core, so they must come from another shape): a
Skin-modifier body whose radius varies joint by joint (torso wide, limbs
tapering, fingers thin) smoothed by subdivision, plus a sphere for the head,
converted to one mesh with a vertex group per bone and an Armature modifier.

Two Workbench passes per clip, each rendered as one animation into a
temporary folder and read back into numpy:

* colour: studio-lit body on a transparent film, composited in numpy over a
  static background image (the clean plate) -> (T', H, W, 3) uint8 RGB;
* mask: flat white body on black, no anti-aliasing -> (T', H, W) bool.
"""

import os
import tempfile
import time

import cv2
import numpy as np

import bpy

from ..core.body import segment_distances
from ..core.camera import Camera
from ..core.errors import InputError

__all__ = ["make_body", "make_camera", "background_image", "render_masks",
           "render_colour", "composite", "RenderTimes", "body_radius"]

# radius (metres, for a 1.75 m adult) by the first keyword found in a bone's
# lower-case name; order matters ('forearm' before 'arm', 'upleg' before 'leg')
_RADII = (
    (("thumb", "index", "middle", "ring", "pinky", "finger", "handindex"), 0.012),
    (("hipjoint",), 0.1),
    (("hips", "pelvis", "root"), 0.11),
    (("lowerback", "abdomen"), 0.095),
    (("spine3", "spine2", "chest", "spine1"), 0.095),
    (("spine",), 0.09),
    (("neck",), 0.055),
    (("head",), 0.06),
    (("shoulder", "clavicle", "collar"), 0.06),
    (("forearm", "lowerarm", "elbow"), 0.045),
    (("upperarm", "arm"), 0.055),
    (("hand", "wrist"), 0.036),
    (("upleg", "thigh"), 0.09),
    (("toe",), 0.03),
    (("foot", "ankle"), 0.042),
    (("leg", "shin", "calf", "knee"), 0.06),
)
_NOMINAL_HEIGHT = 1.75


def body_radius(name, *, height=_NOMINAL_HEIGHT):
    """Skin radius (metres) of the body at the head of bone `name` (float)."""
    low = name.lower()
    for keys, r in _RADII:
        if any(k in low for k in keys):
            return r * height / _NOMINAL_HEIGHT
    return 0.04 * height / _NOMINAL_HEIGHT


# ---------------------------------------------------------------------------
# body mesh

def _rest_bones(armature):
    """Rest heads/tails (B, 3) in armature space, parent indices (B,), names."""
    bones = armature.data.bones
    n = len(bones)
    heads = np.empty(n * 3, dtype=np.float32)
    tails = np.empty(n * 3, dtype=np.float32)
    bones.foreach_get("head_local", heads)
    bones.foreach_get("tail_local", tails)
    names = [b.name for b in bones]
    index = {b: k for k, b in enumerate(names)}
    parents = np.array([index[b.parent.name] if b.parent else -1 for b in bones])
    return heads.reshape(n, 3).astype(float), tails.reshape(n, 3).astype(float), parents, names


def _segments(heads, tails, parents):
    """Body segments: (S, 2, 3) end points and (S,) owning bone.

    A bone owns the segments from its head to each child's head (it moves
    them rigidly), or to its own tail (the end site) when it has no child.
    """
    ends, owner = [], []
    for b in range(len(heads)):
        kids = np.flatnonzero(parents == b)
        targets = heads[kids] if len(kids) else tails[b:b + 1]
        for t in targets:
            ends.append((heads[b], t))
            owner.append(b)
    return np.array(ends), np.array(owner)


def _uv_sphere(centre, radius, *, rings=10, segments=16):
    """Vertices (V, 3) and quad/triangle faces as (loops, sizes) of a UV sphere."""
    th = np.linspace(0, np.pi, rings + 1)[1:-1]
    ph = np.linspace(0, 2 * np.pi, segments, endpoint=False)
    ring = np.stack([np.sin(th)[:, None] * np.cos(ph), np.sin(th)[:, None] * np.sin(ph),
                     np.cos(th)[:, None] * np.ones_like(ph)], axis=-1).reshape(-1, 3)
    verts = np.concatenate([[[0, 0, 1]], ring, [[0, 0, -1]]]) * radius + centre
    loops, sizes = [], []
    s = segments
    for k in range(s):  # top cap
        loops += [0, 1 + (k + 1) % s, 1 + k]
        sizes.append(3)
    for r in range(rings - 2):
        base = 1 + r * s
        for k in range(s):
            loops += [base + k, base + (k + 1) % s, base + s + (k + 1) % s, base + s + k]
            sizes.append(4)
    bottom = len(verts) - 1
    base = 1 + (rings - 2) * s
    for k in range(s):
        loops += [bottom, base + k, base + (k + 1) % s]
        sizes.append(3)
    return verts, np.array(loops), np.array(sizes)


_TORSO = ("hips", "pelvis", "lowerback", "abdomen", "spine", "chest")


def _torso_hull(heads, parents, names, height):
    """Convex hull of balls around the torso joints -> (V, 3), loops, sizes (triangles)."""
    from scipy.spatial import ConvexHull
    k = height / _NOMINAL_HEIGHT
    low = [n.lower() for n in names]
    centres, radii = [], []
    for b, n in enumerate(low):
        parent = low[parents[b]] if parents[b] >= 0 else ""
        if any(t in n for t in _TORSO):
            centres.append(heads[b]); radii.append(0.095 * k)
        elif any(t in n for t in ("upleg", "thigh")):
            centres.append(heads[b]); radii.append(0.085 * k)
        elif any(t in n for t in ("upperarm", "arm")) and not any(
                t in n for t in ("forearm", "lowerarm")):
            centres.append(heads[b]); radii.append(0.06 * k)
        elif "neck" in n and "neck" not in parent:
            centres.append(heads[b]); radii.append(0.06 * k)
    if len(centres) < 4:
        return np.empty((0, 3)), np.empty(0, np.intp), np.empty(0, np.intp)
    g = np.random.default_rng(0).normal(size=(48, 3))  # fixed directions: deterministic
    g /= np.linalg.norm(g, axis=1, keepdims=True)
    pts = (np.asarray(centres)[:, None] + np.asarray(radii)[:, None, None] * g[None]).reshape(-1, 3)
    hull = ConvexHull(pts)
    used = np.unique(hull.simplices)
    remap = np.full(len(pts), -1)
    remap[used] = np.arange(len(used))
    tri = hull.simplices.copy()
    # wind every triangle counter-clockwise seen from outside
    a, b, c = pts[tri[:, 0]], pts[tri[:, 1]], pts[tri[:, 2]]
    flip = np.einsum("ij,ij->i", np.cross(b - a, c - a), hull.equations[:, :3]) < 0
    tri[flip] = tri[flip][:, ::-1]
    verts, tri = pts[used], remap[tri]
    for _ in range(2):  # vertices across the long faces, so the torso can bend
        verts, tri = _subdivide(verts, tri)
    return verts, tri.ravel(), np.full(len(tri), 3)


def _subdivide(verts, tri):
    """Midpoint subdivision: (V, 3), (F, 3) triangles -> four triangles each."""
    e = np.sort(np.stack([tri[:, [0, 1]], tri[:, [1, 2]], tri[:, [2, 0]]], 1), -1)
    uniq, inv = np.unique(e.reshape(-1, 2), axis=0, return_inverse=True)
    mid = len(verts) + inv.reshape(-1, 3)  # (F, 3) midpoints of edges 01, 12, 20
    verts = np.concatenate([verts, verts[uniq].mean(axis=1)])
    a, b, c = tri.T
    m01, m12, m20 = mid.T
    tri = np.concatenate([np.stack([a, m01, m20], 1), np.stack([m01, b, m12], 1),
                          np.stack([m20, m12, c], 1), np.stack([m01, m12, m20], 1)])
    return verts, tri


def _mesh_arrays(mesh):
    """A bpy mesh -> (V, 3) vertices, (L,) loop vertex indices, (F,) face sizes."""
    nv, nl, nf = len(mesh.vertices), len(mesh.loops), len(mesh.polygons)
    co = np.empty(nv * 3, dtype=np.float32)
    mesh.vertices.foreach_get("co", co)
    loops = np.empty(nl, dtype=np.int32)
    mesh.loops.foreach_get("vertex_index", loops)
    sizes = np.empty(nf, dtype=np.int32)
    mesh.polygons.foreach_get("loop_total", sizes)
    return co.reshape(nv, 3).astype(float), loops, sizes


def _new_mesh(name, verts, loops, sizes):
    """A bpy mesh from arrays, through foreach_set."""
    mesh = bpy.data.meshes.new(name)
    mesh.vertices.add(len(verts))
    mesh.vertices.foreach_set("co", np.asarray(verts, dtype=np.float32).ravel())
    mesh.loops.add(len(loops))
    mesh.loops.foreach_set("vertex_index", np.asarray(loops, dtype=np.int32))
    mesh.polygons.add(len(sizes))
    starts = np.concatenate([[0], np.cumsum(sizes)[:-1]]).astype(np.int32)
    mesh.polygons.foreach_set("loop_start", starts)
    mesh.update(calc_edges=True)
    mesh.validate()
    return mesh


def _skin_graph(heads, tails, parents, names, height):
    """Skin-modifier skeleton: vertices (N, 3), edges (E, 2), radii (N,), root index.

    Joints closer than 5 mm (zero-length CMU bones) share one vertex.
    """
    points, radii, where = [], [], {}

    def vertex(p, r):
        for k, q in enumerate(points):
            if np.linalg.norm(q - p) < 0.005:
                radii[k] = max(radii[k], r)
                return k
        points.append(np.array(p))
        radii.append(r)
        return len(points) - 1

    for b in range(len(heads)):
        where[b] = vertex(heads[b], body_radius(names[b], height=height))
    edges = []
    for b in range(len(heads)):
        if not np.any(parents == b):  # leaf: skin out to the end site
            r = 0.8 * body_radius(names[b], height=height)
            t = vertex(tails[b], r)
            if t != where[b]:
                edges.append((where[b], t))
        if parents[b] >= 0 and where[parents[b]] != where[b]:
            edges.append((where[parents[b]], where[b]))
    edges = sorted({tuple(sorted(e)) for e in edges})
    return np.array(points), np.array(edges), np.array(radii), where[0]


def _height(heads, tails):
    pts = np.concatenate([heads, tails])
    return float(max(np.ptp(pts[:, 2]), 0.5))


def make_body(armature, *, name=None, subdivisions=1, blend=0.015):
    """Generate a skinned human body mesh for an armature that has none.

    Parameters
    ----------
    armature : bpy.types.Object of type 'ARMATURE', in its rest pose data.
    name : str, keyword-only; default '<armature>_body'.
    subdivisions : int, keyword-only; Subdivision levels over the skin.
    blend : float, keyword-only
        Metres (in the world) over which a vertex's weight passes from one
        bone to the next: an armature scaled as an object (a take in other
        units) gets the body of the same skeleton imported in metres.

    Returns
    -------
    bpy.types.Object, a mesh parented to `armature` with one vertex group per
    bone and an Armature modifier; linked to the armature's collections.
    """
    if armature is None or armature.type != "ARMATURE":
        raise InputError(f"{getattr(armature, 'name', armature)!r} is not an armature")
    name = name or f"{armature.name}_body"
    heads, tails, parents, names = _rest_bones(armature)
    height = _height(heads, tails)
    pts, edges, radii, root = _skin_graph(heads, tails, parents, names, height)

    # 1. a skin-modifier body over the bone graph, evaluated and converted
    skel = bpy.data.meshes.new(name + "_skeleton")
    skel.vertices.add(len(pts))
    skel.vertices.foreach_set("co", pts.astype(np.float32).ravel())
    skel.edges.add(len(edges))
    skel.edges.foreach_set("vertices", edges.astype(np.int32).ravel())
    skel.update()
    tmp = bpy.data.objects.new(name + "_skin", skel)
    bpy.context.scene.collection.objects.link(tmp)
    skin = tmp.modifiers.new("skin", "SKIN")
    skin.use_smooth_shade = True
    layer = skel.skin_vertices[0].data
    layer.foreach_set("radius", np.repeat(radii, 2).astype(np.float32))
    use_root = np.zeros(len(pts), dtype=bool)
    use_root[root] = True
    layer.foreach_set("use_root", use_root)
    if subdivisions > 0:
        sub = tmp.modifiers.new("subsurf", "SUBSURF")
        sub.levels = sub.render_levels = int(subdivisions)
    depsgraph = bpy.context.evaluated_depsgraph_get()
    converted = bpy.data.meshes.new_from_object(tmp.evaluated_get(depsgraph))
    verts, loops, sizes = _mesh_arrays(converted)
    bpy.data.objects.remove(tmp)
    bpy.data.meshes.remove(skel)
    bpy.data.meshes.remove(converted)

    # 2. a sphere for the head, on the head bone's axis
    head_bone = next((k for k, n in enumerate(names) if n.lower() == "head"), None)
    if head_bone is None:
        head_bone = next((k for k, n in enumerate(names) if "head" in n.lower()
                          and not any(s in n.lower() for s in ("end", "top"))), None)
    if head_bone is not None:
        axis = tails[head_bone] - heads[head_bone]
        r = max(0.095 * height / _NOMINAL_HEIGHT, 0.45 * np.linalg.norm(axis))
        centre = heads[head_bone] + 0.55 * axis
        sv, sl, ss = _uv_sphere(centre, r)
        head_verts = slice(len(verts), len(verts) + len(sv))
        loops = np.concatenate([loops, sl + len(verts)])
        sizes = np.concatenate([sizes, ss])
        verts = np.concatenate([verts, sv])

    # 3. a torso wider than deep: the convex hull of balls at the pelvis,
    # spine, hips and shoulders (the skin alone would leave an X of tubes)
    hv, hl, hs = _torso_hull(heads, parents, names, height)
    if len(hv):
        loops = np.concatenate([loops, hl + len(verts)])
        sizes = np.concatenate([sizes, hs])
        verts = np.concatenate([verts, hv])

    mesh = _new_mesh(name, verts, loops, sizes)
    mesh.shade_smooth()
    body = bpy.data.objects.new(name, mesh)
    for coll in armature.users_collection:
        coll.objects.link(body)
    body.parent = armature
    body.matrix_parent_inverse.identity()
    mod = body.modifiers.new("armature", "ARMATURE")
    mod.object = armature

    # 4. weights: nearest bone segments, blended across joints
    seg, owner = _segments(heads, tails, parents)
    d = segment_distances(verts, seg)
    n_bones = len(names)
    per_bone = np.full((len(verts), n_bones), np.inf)
    for b in range(n_bones):  # loop over bones, not vertices
        cols = owner == b
        if cols.any():
            per_bone[:, b] = d[:, cols].min(axis=1)
    if head_bone is not None:
        per_bone[head_verts, :] = np.inf
        per_bone[head_verts, head_bone] = 0.0
    best = per_bone.min(axis=1, keepdims=True)
    # the bones are in the armature's units, `blend` in the world's metres
    unit = float(np.mean(np.abs(armature.matrix_world.to_scale())))
    w = np.exp(-(per_bone - best) / max(blend / max(unit, 1e-9), 1e-9))
    w[w < 0.05] = 0.0
    w /= w.sum(axis=1, keepdims=True)
    # vertex_groups.add takes one weight per call: quantise to 1/20, and give
    # the nearest bone what the others leave so that every vertex sums to 1
    levels = np.round(w * 20) / 20
    top = np.argmax(w, axis=1)
    levels[np.arange(len(w)), top] = 0.0
    levels[np.arange(len(w)), top] = np.round((1.0 - levels.sum(axis=1)) * 20) / 20
    for b, bone in enumerate(names):
        group = body.vertex_groups.new(name=bone)
        col = levels[:, b]
        for value in np.unique(col[col > 0]):
            group.add(np.flatnonzero(col == value).tolist(), float(value), "REPLACE")
    return body


# ---------------------------------------------------------------------------
# camera

def make_camera(camera, *, name="sportsreg_camera", distance=50.0, scene=None):
    """An orthographic Blender camera that renders what core `camera` projects.

    Follows core.camera's conventions exactly: the camera's local +X is the
    image right r, +Y the image up u and -Z the viewing direction f; the
    orthographic width is W / scale metres (sensor fit horizontal); the image
    centre ((W-1)/2, (H-1)/2) in core pixels lies on the optical axis. Sets the
    scene's resolution to ``camera.size`` and makes this the scene camera.

    Returns
    -------
    bpy.types.Object
    """
    if not isinstance(camera, Camera):
        raise InputError(f"expected a core Camera, got {type(camera).__name__}")
    scene = bpy.context.scene if scene is None else scene
    w, h = camera.size
    r, u, f = camera.rotation
    a = ((w - 1) / 2.0 - camera.offset[0]) / camera.scale  # centre . r
    b = (camera.offset[1] - (h - 1) / 2.0) / camera.scale  # centre . u
    position = a * r + b * u - distance * f
    m = np.eye(4)
    m[:3, 0], m[:3, 1], m[:3, 2], m[:3, 3] = r, u, -f, position
    data = bpy.data.cameras.new(name)
    data.type = "ORTHO"
    data.sensor_fit = "HORIZONTAL"
    data.ortho_scale = w / camera.scale
    data.shift_x = data.shift_y = 0.0
    data.clip_start = 0.01
    data.clip_end = 2 * distance
    ob = bpy.data.objects.new(name, data)
    scene.collection.objects.link(ob)
    from mathutils import Matrix
    ob.matrix_world = Matrix(m.tolist())
    scene.camera = ob
    scene.render.resolution_x, scene.render.resolution_y = w, h
    scene.render.resolution_percentage = 100
    scene.render.pixel_aspect_x = scene.render.pixel_aspect_y = 1.0
    return ob


# ---------------------------------------------------------------------------
# background (clean plate)

def background_image(size=(320, 240), *, rng=None):
    """A static textured scene behind the performer: wall, skirting, tiled floor.

    Parameters
    ----------
    size : (2,) int, (width, height).
    rng : seed or Generator, keyword-only.

    Returns
    -------
    (H, W, 3) uint8 RGB.
    """
    rng = np.random.default_rng(rng)
    w, h = (int(v) for v in size)
    ss = 3  # drawn supersampled, then averaged down: no aliasing at the horizon
    y, x = np.mgrid[0:h * ss, 0:w * ss].astype(float) / ss
    horizon = int(h * rng.uniform(0.55, 0.7))
    wall_col = rng.uniform(0.45, 0.75, 3)
    floor_col = rng.uniform(0.25, 0.5, 3)
    # wall: vertical wooden panels with a soft grain
    panel = w / rng.uniform(5, 9)
    grain = 0.06 * np.sin(2 * np.pi * x / panel * 7 + 3 * np.sin(y / 17.0))
    seams = (np.abs(((x / panel) % 1.0) - 0.5) > 0.47) * -0.18
    wall = wall_col * (1.0 + grain + seams)[..., None]
    # floor: checker tiles in perspective (rows shrink towards the horizon)
    depth = 1.0 / np.maximum(y - horizon + 1, 1) * h * 0.15
    fx = (x - w / 2) * depth / (h * 0.15) * 4
    checker = ((np.floor(fx) + np.floor(depth * 3)) % 2) * 0.22 - 0.11
    floor = floor_col * (1.0 + checker)[..., None]
    img = np.where((y < horizon)[..., None], wall, floor)
    img[np.abs(y - horizon + 0.5) < 1.5] *= 0.5  # skirting board shadow
    # blotches of light, then fine noise
    for _ in range(4):
        cx, cy, s = rng.uniform(0, w), rng.uniform(0, h), rng.uniform(0.15, 0.4) * w
        img *= (1.0 + 0.12 * np.exp(-((x - cx) ** 2 + (y - cy) ** 2) / (2 * s * s)))[..., None]
    img = cv2.resize(img, (w, h), interpolation=cv2.INTER_AREA)
    img += rng.normal(0.0, 0.015, img.shape)
    return (np.clip(img, 0.0, 1.0) * 255 + 0.5).astype(np.uint8)


# ---------------------------------------------------------------------------
# Workbench passes

class RenderTimes(dict):
    """Seconds per pass and per frame, filled in by the render functions."""


def _workbench(scene, *, mask, aa="5"):
    scene.render.engine = "BLENDER_WORKBENCH"
    scene.view_settings.view_transform = "Standard"
    scene.view_settings.look = "None"
    scene.view_settings.exposure = 0.0
    scene.view_settings.gamma = 1.0
    scene.display_settings.display_device = "sRGB"
    sh = scene.display.shading
    sh.color_type = "SINGLE"
    sh.show_xray = False
    sh.show_backface_culling = False
    sh.show_object_outline = False
    sh.show_cavity = False
    sh.show_shadows = False
    if scene.world is None:
        scene.world = bpy.data.worlds.new("sportsreg_world")
    if mask:
        sh.light = "FLAT"
        sh.single_color = (1.0, 1.0, 1.0)
        sh.show_specular_highlight = False
        scene.display.render_aa = "OFF"
        scene.render.film_transparent = False
        scene.world.color = (0.0, 0.0, 0.0)
    else:
        sh.light = "STUDIO"
        sh.single_color = (0.55, 0.33, 0.22)
        sh.show_specular_highlight = True
        scene.display.render_aa = aa
        scene.render.film_transparent = True
    s = scene.render.image_settings
    s.file_format = "PNG"
    s.color_mode = "RGBA"
    s.color_depth = "8"
    s.compression = 0
    scene.render.use_file_extension = True


class _quiet_stdout:
    """Blender prints a "Saved: ..." line per rendered frame on the C-level stdout;
    send that stream to /dev/null while rendering (stderr, and errors, stay)."""

    def __enter__(self):
        import sys
        sys.stdout.flush()
        self.saved = os.dup(1)
        null = os.open(os.devnull, os.O_WRONLY)
        os.dup2(null, 1)
        os.close(null)

    def __exit__(self, *exc):
        os.dup2(self.saved, 1)
        os.close(self.saved)
        return False


def _render_frames(scene, frames, folder):
    """Render scene frames as one animation into `folder`; -> list of (H, W, 4) uint8 RGBA."""
    frames = [int(f) for f in frames]
    if not frames:
        raise InputError("no frames to render")
    start, end = scene.frame_start, scene.frame_end
    step = scene.frame_step
    out = []
    try:
        contiguous = frames == list(range(frames[0], frames[-1] + 1))
        scene.render.filepath = os.path.join(folder, "f_####")
        if contiguous:
            scene.frame_start, scene.frame_end, scene.frame_step = frames[0], frames[-1], 1
            with _quiet_stdout():
                bpy.ops.render.render(animation=True)
            files = [scene.render.frame_path(frame=f) for f in frames]
        else:
            files = []
            for f in frames:
                scene.frame_set(f)
                scene.render.filepath = os.path.join(folder, f"f_{f:04d}")
                with _quiet_stdout():
                    bpy.ops.render.render(write_still=True)
                files.append(scene.render.filepath + ".png")
        for path in files:
            img = cv2.imread(path, cv2.IMREAD_UNCHANGED)
            if img is None:
                raise RuntimeError(f"Workbench wrote no image {path}")
            out.append(cv2.cvtColor(img, cv2.COLOR_BGRA2RGBA))
            os.unlink(path)
    finally:
        scene.frame_start, scene.frame_end, scene.frame_step = start, end, step
    return out


def render_masks(frames, *, scene=None, times=None):
    """Silhouette masks of the scene's meshes: (T', H, W) bool, one per scene frame."""
    scene = bpy.context.scene if scene is None else scene
    _workbench(scene, mask=True)
    t0 = time.perf_counter()
    with tempfile.TemporaryDirectory(prefix="sportsreg_mask_") as folder:
        imgs = _render_frames(scene, frames, folder)
    if times is not None:
        times["mask_s_per_frame"] = (time.perf_counter() - t0) / len(imgs)
    return np.stack([img[..., :3].max(axis=-1) >= 128 for img in imgs])


def render_colour(frames, *, scene=None, times=None):
    """Studio-lit colour renders on a transparent film: (T', H, W, 4) uint8 RGBA."""
    scene = bpy.context.scene if scene is None else scene
    _workbench(scene, mask=False)
    t0 = time.perf_counter()
    with tempfile.TemporaryDirectory(prefix="sportsreg_rgb_") as folder:
        imgs = _render_frames(scene, frames, folder)
    if times is not None:
        times["colour_s_per_frame"] = (time.perf_counter() - t0) / len(imgs)
    return np.stack(imgs)


def composite(rgba, background):
    """(..., H, W, 4) uint8 renders over an (H, W, 3) uint8 background -> (..., H, W, 3) uint8."""
    rgba = np.asarray(rgba)
    a = rgba[..., 3:4].astype(np.uint32)
    bg = np.asarray(background, dtype=np.uint32)
    out = rgba[..., :3] * a + bg * (255 - a) + 127  # rounded, in integers
    return (out // 255).astype(np.uint8)
