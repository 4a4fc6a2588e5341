"""The body model: rigid body parts over a skeleton, their shapes, and d_B.

A part map (JSON data in ``core/data/parts_*.json``, or any file in that form)
names, for each body part, its drive joint (whose world rotation is the part's
orientation), the point that ends its long axis, and its shape as capsules
between points. A point is a joint name, ``Joint.tip`` (the joint's end site)
or ``Joint.tip*f``, the point a fraction f (0 < f <= 1) of the way from the
joint to its end site: a capsule reaches its radius past its end points, so
one whose round end must be where a body's end is (the top of the head) stops
short of the end site. Every joint belongs to the part of its nearest drive
ancestor, and keeps its own local rotation when the part moves (the part is
rigid).
"""

import math
import os
from dataclasses import dataclass, field, replace

import numpy as np

from . import rotations as rot
from .errors import InputError, NoPartMapError
from .io import read_json
from .skeleton import Skeleton

__all__ = ["Body", "ShapeFit", "load_part_map", "part_maps", "find_part_map", "read_shape",
           "write_shape", "check_shape", "segment_distances", "BODY_SCHEMA"]

_DATA = os.path.join(os.path.dirname(__file__), "data")
_NOMINAL_HEIGHT = 1.75  # metres; capsule radii in the maps are for this height
_MIN_FITTED = 0.2  # Body.fitted_to's thinnest capsule, as a share of the part map's radius


def part_maps():
    """Paths of the bundled part maps."""
    return sorted(os.path.join(_DATA, f) for f in os.listdir(_DATA)
                  if f.startswith("parts_") and f.endswith(".json"))


def load_part_map(path):
    """Read a part map JSON file -> dict, with its structure checked."""
    data = read_json(path, "part map")
    parts = data.get("parts") if isinstance(data, dict) else None
    if not parts:
        raise InputError("part map has no 'parts' list", source=path)
    for k, p in enumerate(parts):
        for key in ("name", "joint", "end", "capsules"):
            if key not in p:
                raise InputError(f"part {k} ({p.get('name', '?')}) has no {key!r}", source=path)
    data["_source"] = os.fspath(path)
    return data


def _points_of(part_map):
    names = set()
    for p in part_map["parts"]:
        names.add(p["joint"])
        names.add(p["end"].split(".")[0])
        for a, b, _ in p["capsules"]:
            names.update((a.split(".")[0], b.split(".")[0]))
    return names


def find_part_map(skeleton):
    """The first bundled part map whose joints all exist in `skeleton`."""
    have = set(skeleton.names)
    tried = []
    for path in part_maps():
        pm = load_part_map(path)
        missing = sorted(_points_of(pm) - have)
        if not missing:
            return pm
        tried.append(f"{os.path.basename(path)} lacks {', '.join(missing[:4])}")
    raise NoPartMapError("no bundled part map fits this skeleton (" + "; ".join(tried)
                         + "); pass a part map file", tried=tried)


@dataclass(frozen=True, eq=False)
class Body:
    """Body parts over a skeleton.

    Attributes
    ----------
    skeleton : Skeleton
    names : tuple of str, (P,) part names.
    joint : (P,) intp, drive joint of each part.
    parent : (P,) intp, parent part (-1 for the root part).
    joint_part : (J,) intp, the part each joint belongs to.
    end : (P, 2) intp, (joint, point) of each part's axis end point: point 0
        is the joint itself, 1 its end site, k >= 2 the fraction
        ``tip_fraction[k]`` of the way to its end site.
    full_frame : (P,) bool, parts whose error is their full rotation (else axis).
    bend_range : (P, 2) float degrees, allowed angle between the parent's axis
        and this part's axis (NaN: no limit).
    cap_part : (C,) intp, the part of each capsule.
    cap_points : (C, 2, 2) intp, (joint, point) of each capsule end, as ``end``.
    cap_radius : (C,) float metres.
    shape : str, where the radii come from: "capsules" (the part map's, scaled
        to the skeleton's height) or "mesh <name>" (:meth:`fitted_to`).
    tip_fraction : (K,) float, read-only: the share of its joint's end-site
        offset that point code k adds (0 for the joint, 1 for the end site).
    """

    skeleton: Skeleton
    names: tuple
    joint: np.ndarray
    parent: np.ndarray
    joint_part: np.ndarray
    end: np.ndarray
    full_frame: np.ndarray
    bend_range: np.ndarray
    cap_part: np.ndarray
    cap_points: np.ndarray
    cap_radius: np.ndarray
    tip_fraction: np.ndarray = field(default_factory=lambda: _fractions([0.0, 1.0]))
    shape: str = "capsules"

    @classmethod
    def from_skeleton(cls, skeleton, part_map=None):
        """Resolve a part map (dict, path, or None to pick a bundled one)."""
        if part_map is None:
            part_map = find_part_map(skeleton)
        elif not isinstance(part_map, dict):
            part_map = load_part_map(part_map)
        src = part_map.get("_source", "part map")
        have = {n: k for k, n in enumerate(skeleton.names)}
        fractions = [0.0, 1.0]  # point codes: the joint, its end site, then others

        def point(spec, part):
            if not isinstance(spec, str):
                raise InputError(f"part {part!r}: point {spec!r} must be a string", source=src)
            name, _, tip = spec.partition(".")
            if name not in have:
                raise InputError(f"part {part!r} names joint {name!r}, which the skeleton "
                                 "does not have", source=src)
            j = have[name]
            if not tip:
                return (j, 0)
            what, star, text = tip.partition("*")
            f = 1.0
            if star:
                try:
                    f = float(text)
                except ValueError:
                    f = math.nan
            if what != "tip" or not 0.0 < f <= 1.0:
                raise InputError(f"part {part!r}: point {spec!r} must be a joint, "
                                 "'Joint.tip' or 'Joint.tip*f' with 0 < f <= 1", source=src)
            if np.isnan(skeleton.tips[j, 0]):
                raise InputError(f"part {part!r}: joint {name!r} has no end site",
                                 source=src)
            if f not in fractions:
                fractions.append(f)
            return (j, fractions.index(f))

        parts = part_map["parts"]
        joint = np.array([point(p["joint"], p["name"])[0] for p in parts], dtype=np.intp)
        if len(set(joint.tolist())) != len(joint):
            raise InputError("two parts share a drive joint", source=src)
        if skeleton.parents[joint].min() != -1 or joint.min() != 0:
            raise InputError(f"the root joint {skeleton.names[0]!r} must drive a part",
                             source=src)
        # every joint belongs to the part of its nearest drive ancestor (or itself)
        drive = -np.ones(skeleton.n_joints, dtype=np.intp)
        drive[joint] = np.arange(len(parts))
        joint_part = np.empty(skeleton.n_joints, dtype=np.intp)
        for j in range(skeleton.n_joints):
            joint_part[j] = drive[j] if drive[j] >= 0 else joint_part[skeleton.parents[j]]
        parent = np.array([-1 if skeleton.parents[j] < 0 else joint_part[skeleton.parents[j]]
                           for j in joint], dtype=np.intp)
        end = np.array([point(p["end"], p["name"]) for p in parts], dtype=np.intp)
        caps, cap_part, radius = [], [], []
        for k, p in enumerate(parts):
            for a, b, r in p["capsules"]:
                caps.append((point(a, p["name"]), point(b, p["name"])))
                cap_part.append(k)
                radius.append(float(r))
        height = _height(skeleton)
        bend = np.array([p.get("bend_range", [np.nan, np.nan]) for p in parts], dtype=float)
        full = np.array([p.get("error", "axis") == "frame" for p in parts])
        return cls(skeleton, tuple(p["name"] for p in parts), joint, parent, joint_part,
                   end, full, bend, np.array(cap_part, dtype=np.intp),
                   np.array(caps, dtype=np.intp),
                   np.array(radius) * height / _NOMINAL_HEIGHT, _fractions(fractions))

    @property
    def n_parts(self):
        return len(self.names)

    def points(self, global_rotations, positions, specs):
        """World positions of (..., 2)-int specs (joint, point) as in ``end``: (...)+(3,)."""
        specs = np.asarray(specs)
        j, code = specs[..., 0], specs[..., 1]
        lead = global_rotations.shape[:-3]
        x = positions[..., j, :]
        local = np.nan_to_num(self.skeleton.tips[j]) * self.tip_fraction[code][..., None]
        return x + np.einsum("...kab,kb->...ka",
                             global_rotations[..., j.ravel(), :, :],
                             local.reshape(-1, 3)).reshape(lead + j.shape + (3,))

    def part_frames(self, global_rotations, positions):
        """-> (..., P, 3, 3) part rotations, (..., P, 3) part origins."""
        return global_rotations[..., self.joint, :, :], positions[..., self.joint, :]

    def axis_local(self):
        """(P, 3) unit axis of each part in its own frame, at the rest pose (read-only)."""
        axis = self.__dict__.get("_axis_local")
        if axis is None:  # derived once: posture_error calls this on stage 4's hot path
            g, x = self.skeleton.rest_pose()
            d = self.points(g, x, self.end) - x[self.joint]
            axis = d / np.maximum(np.linalg.norm(d, axis=-1, keepdims=True), 1e-12)
            axis.flags.writeable = False
            object.__setattr__(self, "_axis_local", axis)
        return axis

    def part_axes(self, part_rotations):
        """(..., P, 3, 3) part rotations -> (..., P, 3) unit axis directions, world."""
        return np.einsum("...pab,pb->...pa", part_rotations, self.axis_local())

    def tilt_deg(self, part_rotations):
        """(..., P, 3, 3) part rotations -> (..., P) angle of each part's axis (from
        its joint towards its end) from the world's up, +Z, degrees in [0, 180]."""
        return rot.direction_angle(self.part_axes(part_rotations), np.array([0.0, 0.0, 1.0]))

    def capsules_local(self, global_rotations, positions):
        """(..., C, 2, 3) capsule end points in their own part's frame."""
        r, o = self.part_frames(global_rotations, positions)
        pts = self.points(global_rotations, positions, self.cap_points)
        rp = r[..., self.cap_part, :, :]
        return np.einsum("...cab,...cka->...ckb", rp, pts - o[..., self.cap_part, None, :])

    def part_geometry(self, global_rotations, positions):
        """Shapes of the rigid parts at one posture, each in its own part's frame.

        Returns
        -------
        attach : (..., P, 3) each part's origin in its parent part's frame
            (zeros for the root part).
        end : (..., P, 3) each part's axis end point in its own frame.
        capsules : (..., C, 2, 3) capsule end points in their part's frame.
        """
        r, o = self.part_frames(global_rotations, positions)
        par = np.maximum(self.parent, 0)
        attach = np.einsum("...pba,...pb->...pa", r[..., par, :, :], o - o[..., par, :])
        attach[..., self.parent < 0, :] = 0.0
        ends = self.points(global_rotations, positions, self.end)
        end = np.einsum("...pba,...pb->...pa", r, ends - o)
        return attach, end, self.capsules_local(global_rotations, positions)

    def fitted_to(self, part_vertices, *, name="mesh", min_vertices=8, reach=3.0):
        """The capsule radii fitted to a skinned mesh -> (Body, ShapeFit).

        `part_vertices` maps part names to (N, 3) vertex positions relative to
        the part's drive joint in the rest pose, world-aligned (as
        ``sportsreg_addon.body_model.part_vertices`` reads them). Each vertex
        goes to the part's capsule whose surface is nearest; a capsule's radius
        becomes the median distance of its vertices from its axis segment. The
        median, not an outer envelope: a mesh's inner vertices (a torso hull
        over limb tubes) and its vertex groups' blur would make an envelope
        too wide, and the median's capsules matched Blender's renders of the
        bench's body better (docs/MEASUREMENTS.md, "The body's shape").
        Vertices farther than `reach` times the part map's radius from every
        capsule of their part are left out: a prop skinned to a bone (a club
        to a hand) is not the body. A capsule with fewer than `min_vertices`
        vertices keeps the part map's radius, and none becomes thinner than
        ``_MIN_FITTED`` of it (vertices on the axis are no surface). When no
        capsule is fitted, the Body returned is this one (its shape unchanged).
        """
        unknown = sorted(set(part_vertices) - set(self.names))
        if unknown:
            raise InputError(f"{name}: no body part is named {', '.join(map(repr, unknown))} "
                             f"(the parts are {', '.join(self.names)})")
        sk = self.skeleton
        g, x = sk.rest_pose()
        ends = self.points(g, x, self.cap_points)            # (C, 2, 3) at rest
        radius = self.cap_radius.copy()
        fitted = np.zeros(len(radius), dtype=bool)
        left_out = {}
        for part, verts in part_vertices.items():
            v = np.asarray(verts, dtype=float)
            if v.ndim != 2 or v.shape[1] != 3 or not np.isfinite(v).all():
                raise InputError(f"{name}: the vertices of part {part!r} must be finite "
                                 f"(N, 3) positions, got shape {v.shape}")
            p = self.names.index(part)
            caps = np.flatnonzero(self.cap_part == p)
            if not len(caps) or not len(v):
                continue
            standard = self.cap_radius[caps]
            d = segment_distances(v + x[self.joint[p]], ends[caps])   # (N, k)
            own = np.argmin(d - standard, axis=1)               # the nearest surface's
            near = d[np.arange(len(v)), own]
            body = (d <= reach * standard).any(axis=1)
            if (~body).any():
                left_out[part] = int(np.count_nonzero(~body))
            for k, c in enumerate(caps):
                mine = near[body & (own == k)]
                fitted[c] = len(mine) >= min_vertices
                if fitted[c]:
                    radius[c] = max(float(np.median(mine)), _MIN_FITTED * standard[k])
        fit = ShapeFit(fitted, left_out)
        if not fit.fitted.any():     # no capsule is the mesh's: the part map's body, so named
            return self, fit
        return replace(self, cap_radius=radius, shape=f"mesh {name}"), fit

    def shape_dict(self):
        """The capsules as result.json's ``body`` block and a body file hold them (dict),
        with the skeleton's standing height they were made for."""
        return {"shape": self.shape, "height_m": _height(self.skeleton),
                "capsules": [{"part": self.names[p], "radius_m": float(r)}
                             for p, r in zip(self.cap_part, self.cap_radius)]}

    def with_shape(self, data, *, source=None):
        """This body with the capsule radii of a :meth:`shape_dict` (dict) -> Body.

        The radii are scaled by this skeleton's height over the dict's
        ``height_m`` (when it has one), as the part map's are: a shape made for
        one person is that build on another of about their size. InputError
        naming `source` when the dict is not a shape (:func:`check_shape`), its
        capsules are not this body's (another part map, or edited), or it was
        made for a skeleton less than half or more than twice this one's height.
        """
        parts, radius, shape, height = check_shape(data, source=source)
        mine = [self.names[p] for p in self.cap_part]
        if parts != mine:
            k = next((k for k, (a, b) in enumerate(zip(parts, mine)) if a != b),
                     min(len(parts), len(mine)))
            got = repr(parts[k]) if k < len(parts) else "nothing"
            want = repr(mine[k]) if k < len(mine) else "nothing"
            raise InputError(f"the body shape has {len(parts)} capsules, this skeleton's body "
                             f"{len(mine)}: capsule {k} is of {got} where this body has "
                             f"{want}. It was made for a skeleton of another part map, or "
                             "edited: fit one to this skeleton (sportsreg body --reference "
                             "REF.bvh)", source=source)
        factor = 1.0 if height is None else _height(self.skeleton) / height
        if abs(factor - 1.0) < 1e-6:   # the same skeleton, read through Blender's float32
            factor = 1.0
        if not 0.5 <= factor <= 2.0:
            raise InputError(f"the body shape was made for a skeleton {height:.2f} m tall, "
                             f"this one is {_height(self.skeleton):.2f} m: fit one to this "
                             "skeleton (sportsreg body --reference REF.bvh)", source=source)
        return replace(self, cap_radius=np.array(radius) * factor, shape=shape)

    def posture_error(self, rot_a, rot_b):
        """d_B per part: (..., P, 3, 3) part rotations a, b -> (..., P) degrees.

        Parts marked ``"error": "frame"`` (the torso) compare whole rotations;
        the others compare their long axes, since a limb's twist about its own
        axis is not seen in a silhouette.
        """
        full = rot.rotation_angle(rot_a, rot_b)
        axis = rot.direction_angle(self.part_axes(rot_a), self.part_axes(rot_b))
        return np.where(self.full_frame, full, axis)

    def pose_parts(self, local_rotations, part_rotations, parts=None):
        """Local rotations that put parts at given world rotations.

        Parameters
        ----------
        local_rotations : (..., J, 3, 3) the posture to start from.
        part_rotations : (..., P, 3, 3) wanted world rotations of the parts.
        parts : optional (P2,) indices; only these parts move (then
            part_rotations is (..., P2, 3, 3)).

        Returns
        -------
        (..., J, 3, 3) local rotations: every joint inside a part keeps its
        local rotation, drive joints take the wanted world rotation.
        """
        parts = np.arange(self.n_parts) if parts is None else np.asarray(parts)
        want = {int(self.joint[p]): k for k, p in enumerate(parts)}
        sk = self.skeleton
        g = np.empty(np.broadcast_shapes(local_rotations.shape[:-3],
                                         part_rotations.shape[:-3]) + (sk.n_joints, 3, 3))
        out = np.empty_like(g)
        for j in range(sk.n_joints):
            q = sk.parents[j]
            if j in want:
                g[..., j, :, :] = part_rotations[..., want[j], :, :]
                out[..., j, :, :] = (g[..., j, :, :] if q < 0 else
                                     np.swapaxes(g[..., q, :, :], -1, -2) @ g[..., j, :, :])
            else:
                out[..., j, :, :] = local_rotations[..., j, :, :]
                g[..., j, :, :] = (out[..., j, :, :] if q < 0 else
                                   g[..., q, :, :] @ out[..., j, :, :])
        return out


@dataclass(frozen=True)
class ShapeFit:
    """What :meth:`Body.fitted_to` did: `fitted` (C,) bool per capsule (False: too
    few vertices, the part map's radius kept); `left_out` {part: vertices too far
    from its capsules}."""

    fitted: np.ndarray
    left_out: dict


def segment_distances(points, segments):
    """(N, 3) points, (K, 2, 3) segments -> (N, K) distance of each point to each."""
    a, b = segments[:, 0], segments[:, 1]
    d = b - a
    rel = points[:, None, :] - a[None]
    t = np.clip(np.einsum("nka,ka->nk", rel, d) / np.maximum((d * d).sum(-1), 1e-12), 0.0, 1.0)
    return np.linalg.norm(rel - t[..., None] * d[None], axis=-1)


BODY_SCHEMA = "sportsreg.body/1"


def check_shape(data, *, source=None):
    """A :meth:`Body.shape_dict` checked -> (parts: list of str, radii: list of float,
    shape: str, height: float or None); InputError naming `source` and the first
    problem."""
    caps = data.get("capsules") if isinstance(data, dict) else None
    if not isinstance(caps, list) or not caps or not all(isinstance(c, dict) for c in caps):
        raise InputError("a body shape needs a 'capsules' list of {part, radius_m}",
                         source=source)
    parts, radius = [], []
    for k, c in enumerate(caps):
        part, r = c.get("part"), c.get("radius_m")
        if not isinstance(part, str):
            raise InputError(f"capsule {k}: part must be a body part's name, got {part!r}",
                             source=source)
        if r is None:
            raise InputError(f"capsule {k} ({part}) has no radius_m", source=source)
        if isinstance(r, bool) or not isinstance(r, (int, float)) or not 0 < r < 1:
            raise InputError(f"capsule {k} ({part}): radius_m must be metres, more than 0 "
                             f"and less than 1, got {r!r}", source=source)
        parts.append(part)
        radius.append(float(r))
    shape = data.get("shape", "given")
    if not isinstance(shape, str):
        raise InputError(f"shape must be a text, got {shape!r}", source=source)
    height = data.get("height_m")
    if height is not None and (isinstance(height, bool) or not isinstance(height, (int, float))
                               or not 0.1 < height < 10):
        raise InputError(f"height_m must be a person's height in metres, got {height!r}",
                         source=source)
    return parts, radius, shape, None if height is None else float(height)


def write_shape(path, body):
    """Write `body`'s capsules as a body file (schema ``sportsreg.body/1``), atomically."""
    from .io import write_json
    write_json(path, {"schema": BODY_SCHEMA, "joints": list(body.skeleton.names),
                      **body.shape_dict()})


def read_shape(path, body):
    """`body` with the capsules of a body file or of a result.json's ``body`` block
    (as ``sportsreg register --body`` reads them) -> Body."""
    what = f"a body file ({BODY_SCHEMA}, from sportsreg body) or a result.json with a 'body'"
    try:
        data = read_json(path, "body shape")
    except InputError as e:
        if "not valid JSON" not in str(e):   # a file that cannot be read says so itself
            raise
        raise InputError(f"not {what}: not valid JSON", source=path, line=e.line) from None
    if isinstance(data, dict) and data.get("schema") != BODY_SCHEMA and "body" in data:
        data = data["body"]                        # a result.json: the body it scored
    elif not isinstance(data, dict) or data.get("schema") != BODY_SCHEMA:
        raise InputError(f"not {what}", source=path)
    return body.with_shape(data, source=path)


def _fractions(values):
    out = np.array(values, dtype=float)
    out.flags.writeable = False
    return out


def _height(skeleton):
    g, x = skeleton.rest_pose()
    tips = skeleton.tip_positions(g, x)
    z = np.concatenate([x[:, 2], tips[~np.isnan(tips[:, 0]), 2]])
    return float(z.max() - z.min())
