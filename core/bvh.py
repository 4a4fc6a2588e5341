"""BVH motion files: reading and writing, without Blender.

The reader accepts any channel order, any joint count, end sites and CRLF line
ends. Like Blender's importer (``io_anim_bvh``) it converts the file's Y-up
frame to Z-up, (x, y, z) -> (x, -z, y), and treats the root's position channels
as the root's absolute position.
"""

import os

import numpy as np

from . import rotations as rot
from .checks import MAX_FPS, frame_rate, number
from .errors import InputError
from .io import atomic_path
from .motion import Motion
from .skeleton import Skeleton

__all__ = ["read_bvh", "write_bvh", "Y_UP_TO_Z_UP"]

# BVH (Y up, -Z forward) -> Blender (Z up, +Y forward), as axis_conversion does.
Y_UP_TO_Z_UP = np.array([[1.0, 0.0, 0.0], [0.0, 0.0, -1.0], [0.0, 1.0, 0.0]])

_ROT = {"Xrotation": "X", "Yrotation": "Y", "Zrotation": "Z"}
_POS = {"Xposition": 0, "Yposition": 1, "Zposition": 2}


class _Joint:
    __slots__ = ("name", "parent", "offset", "channels", "tip", "line")

    def __init__(self, name, parent, line):
        self.name, self.parent, self.line = name, parent, line
        self.offset = None
        self.channels = []
        self.tip = None


def _numbers(tokens, count, src, line, what):
    if len(tokens) != count:
        raise InputError(f"{what} needs {count} numbers, got {len(tokens)}", source=src, line=line)
    try:
        values = [float(t) for t in tokens]
    except ValueError:
        raise InputError(f"{what} has a non-numeric value in {' '.join(tokens)!r}",
                         source=src, line=line) from None
    if not np.all(np.isfinite(values)):
        raise InputError(f"{what} has a NaN or infinite value", source=src, line=line)
    return values


def _parse_hierarchy(lines, src):
    """-> (joints, index of the MOTION line)."""
    joints, stack = [], []
    pending_end = None  # the joint whose End Site block is open
    n = 0
    if not lines or lines[0].split()[:1] != ["HIERARCHY"]:
        raise InputError("file does not start with HIERARCHY", source=src, line=1)
    n = 1
    expect_brace = False
    while n < len(lines):
        tokens = lines[n].split()
        lineno = n + 1
        n += 1
        if not tokens:
            continue
        key = tokens[0]
        if key in ("ROOT", "JOINT", "End") and stack and isinstance(stack[-1], list):
            raise InputError(f"{'End Site' if key == 'End' else key} inside the End Site of "
                             f"line {stack[-1][2]}: an End Site ends a chain and holds only "
                             "its OFFSET", source=src, line=lineno)
        if key in ("ROOT", "JOINT"):
            if (key == "ROOT") != (not stack):
                raise InputError(f"{key} in the wrong place", source=src, line=lineno)
            if key == "ROOT" and joints:
                raise InputError("more than one ROOT: only one skeleton per file is read",
                                 source=src, line=lineno)
            if len(tokens) < 2:
                raise InputError(f"{key} without a name", source=src, line=lineno)
            parent = stack[-1] if stack else None
            j = _Joint(" ".join(tokens[1:]), parent, lineno)
            joints.append(j)
            stack.append(j)
            expect_brace = True
        elif key == "End":
            if not stack:
                raise InputError("End Site outside any joint", source=src, line=lineno)
            pending_end = [stack[-1], None, lineno]
            stack.append(pending_end)
            expect_brace = True
        elif key == "{":
            if not expect_brace:
                raise InputError("unexpected '{'", source=src, line=lineno)
            expect_brace = False
        elif key == "}":
            if not stack:
                raise InputError("unbalanced '}'", source=src, line=lineno)
            top = stack.pop()
            if isinstance(top, list):
                if top[1] is None:
                    raise InputError("End Site without OFFSET", source=src, line=top[2])
                top[0].tip = top[1]
            elif top.offset is None:
                raise InputError(f"joint {top.name!r} has no OFFSET", source=src, line=top.line)
        elif key == "OFFSET":
            if not stack:
                raise InputError("OFFSET outside any joint", source=src, line=lineno)
            values = _numbers(tokens[1:], 3, src, lineno, "OFFSET")
            if isinstance(stack[-1], list):
                stack[-1][1] = values
            else:
                stack[-1].offset = values
        elif key == "CHANNELS":
            if not stack or isinstance(stack[-1], list):
                raise InputError("CHANNELS outside a joint", source=src, line=lineno)
            try:
                count = int(tokens[1])
            except (IndexError, ValueError):
                raise InputError("CHANNELS needs a count", source=src, line=lineno) from None
            names = tokens[2:]
            if len(names) != count:
                raise InputError(f"CHANNELS says {count} but lists {len(names)}",
                                 source=src, line=lineno)
            unknown = [c for c in names if c not in _ROT and c not in _POS]
            if unknown:
                raise InputError(f"unknown channel {unknown[0]!r}", source=src, line=lineno)
            stack[-1].channels = names
        elif key == "MOTION":
            if stack:
                raise InputError(f"joint {stack[-1].name if not isinstance(stack[-1], list) else 'End Site'!r} "
                                 "is not closed before MOTION", source=src, line=lineno)
            return joints, n - 1
        else:
            raise InputError(f"unexpected {key!r} in HIERARCHY", source=src, line=lineno)
    raise InputError("file ends before MOTION (truncated?)", source=src, line=len(lines))


def read_bvh(path, *, scale=1.0, z_up=True, fps=None):
    """Read a BVH file into a Motion.

    Parameters
    ----------
    path : str or os.PathLike
    scale : float, keyword-only
        Multiplies every length (CMU files: 0.05644 for metres).
    z_up : bool, keyword-only
        Convert Y-up to Z-up as Blender's importer does.
    fps : float, optional
        Override the file's frame rate.

    Returns
    -------
    Motion with (T, J, 3, 3) local rotations and (T, 3) root positions.
    """
    src = os.fspath(path)
    try:
        scale = number("scale", scale, above=0)
        fps = None if fps is None else frame_rate("fps", fps)
    except InputError as e:
        raise InputError(str(e), source=src) from None
    try:
        with open(src, "r", encoding="utf-8", errors="replace", newline=None) as f:
            text = f.read()
    except OSError as e:
        raise InputError(f"cannot read: {e.strerror}", source=src) from None
    lines = text.splitlines()
    joints, m = _parse_hierarchy(lines, src)
    if not joints:
        raise InputError("no joints in HIERARCHY", source=src, line=1)

    # MOTION header
    def header(k, prefix):
        if k >= len(lines):
            raise InputError(f"file ends before '{prefix}' (truncated?)", source=src, line=k)
        s = lines[k].strip()
        if not s.startswith(prefix):
            raise InputError(f"expected '{prefix}', got {s[:40]!r}", source=src, line=k + 1)
        return s[len(prefix):].strip()

    try:
        n_frames = int(header(m + 1, "Frames:"))
    except ValueError:
        raise InputError("'Frames:' is not a whole number", source=src, line=m + 2) from None
    try:
        frame_time = float(header(m + 2, "Frame Time:"))
    except ValueError:
        raise InputError("'Frame Time:' is not a number", source=src, line=m + 3) from None
    if n_frames <= 0:
        raise InputError("the file has zero frames", source=src, line=m + 2)
    if not np.isfinite(frame_time) or frame_time <= 0:
        raise InputError("'Frame Time:' must be positive", source=src, line=m + 3)
    if fps is None and 1.0 / frame_time > MAX_FPS:
        raise InputError(f"'Frame Time:' {frame_time:g} s is {1.0 / frame_time:g} frames per "
                         f"second, above {MAX_FPS:g}", source=src, line=m + 3)

    n_channels = sum(len(j.channels) for j in joints)
    first = m + 3
    body = lines[first:first + n_frames]
    if len(body) < n_frames:
        raise InputError(f"'Frames:' says {n_frames} but the file ends after "
                         f"{len(body)} frame lines (truncated?)",
                         source=src, line=first + len(body))
    data = np.empty((n_frames, n_channels))
    for k, row in enumerate(body):
        tokens = row.split()
        lineno = first + k + 1
        if len(tokens) != n_channels:
            raise InputError(f"frame {k} has {len(tokens)} values, the hierarchy has "
                             f"{n_channels} channels", source=src, line=lineno)
        try:
            data[k] = [float(t) for t in tokens]
        except ValueError:
            bad = next(t for t in tokens if not _is_float(t))
            raise InputError(f"frame {k}: non-numeric value {bad!r}", source=src,
                             line=lineno) from None
        if not np.all(np.isfinite(data[k])):
            raise InputError(f"frame {k}: NaN or infinite value", source=src, line=lineno)
    extra = [ln for ln in lines[first + n_frames:] if ln.strip()]
    if extra:
        raise InputError(f"more frame lines than 'Frames: {n_frames}'", source=src,
                         line=first + n_frames + 1)

    names = [j.name for j in joints]
    index = {id(j): k for k, j in enumerate(joints)}
    parents = [-1 if j.parent is None else index[id(j.parent)] for j in joints]
    offsets = np.array([j.offset for j in joints]) * scale
    tips = np.array([j.tip if j.tip is not None else [np.nan] * 3 for j in joints]) * scale

    n_j = len(joints)
    local = np.tile(np.eye(3), (n_frames, n_j, 1, 1))
    root = np.tile(offsets[0], (n_frames, 1))
    col = 0
    for k, j in enumerate(joints):
        chans = j.channels
        rot_idx = [i for i, c in enumerate(chans) if c in _ROT]
        pos_idx = [i for i, c in enumerate(chans) if c in _POS]
        if pos_idx:
            if k != 0:
                raise InputError(f"joint {j.name!r} has position channels; only the root "
                                 "may (bone translation is not supported)", source=src, line=j.line)
            for i in pos_idx:
                root[:, _POS[chans[i]]] = data[:, col + i] * scale
        if rot_idx:
            order = "".join(_ROT[chans[i]] for i in rot_idx)
            local[:, k] = rot.euler_to_matrix(data[:, [col + i for i in rot_idx]], order)
        col += len(chans)

    skeleton = Skeleton(names, parents, offsets, tips)
    motion = Motion(skeleton, local, root, fps=1.0 / frame_time if fps is None else fps,
                    source=src)
    return motion.converted(Y_UP_TO_Z_UP) if z_up else motion


def _is_float(token):
    try:
        float(token)
        return True
    except ValueError:
        return False


def write_bvh(path, motion, *, scale=1.0, order="ZYX", y_up=True):
    """Write a Motion as BVH (atomically: a temporary file, then a rename).

    Lengths are divided by `scale`; with `y_up` the Z-up frame is converted back
    so that read_bvh(path, scale=scale) returns the same motion. A BVH lists the
    joints depth-first (children in index order): a skeleton in another order
    (parents first, but not depth-first) is read back in that order.
    """
    src = os.fspath(path)
    m = motion.converted(Y_UP_TO_Z_UP.T) if y_up else motion
    sk = m.skeleton
    chan = " ".join(f"{a}rotation" for a in order)
    out = ["HIERARCHY"]
    written = []  # joints in the file's (depth-first) order

    def emit(j, depth):
        written.append(j)
        pad = "  " * depth
        kind = "ROOT" if j == 0 else "JOINT"
        out.append(f"{pad}{kind} {sk.names[j]}")
        out.append(pad + "{")
        o = sk.offsets[j] / scale
        out.append(f"{pad}  OFFSET {o[0]:.6f} {o[1]:.6f} {o[2]:.6f}")
        if j == 0:
            out.append(f"{pad}  CHANNELS 6 Xposition Yposition Zposition {chan}")
        else:
            out.append(f"{pad}  CHANNELS 3 {chan}")
        kids = sk.children(j)
        for c in kids:
            emit(c, depth + 1)
        if not np.isnan(sk.tips[j, 0]):
            t = sk.tips[j] / scale
            out.extend([f"{pad}  End Site", pad + "  {",
                    f"{pad}    OFFSET {t[0]:.6f} {t[1]:.6f} {t[2]:.6f}", pad + "  }"])
        out.append(pad + "}")

    emit(0, 0)
    # the frame lines list the joints in the order the hierarchy wrote them
    angles = rot.matrix_to_euler(m.rotations[:, written], order)
    values = np.concatenate([m.root / scale, angles.reshape(len(m.root), -1)], axis=1)
    out += ["MOTION", f"Frames: {m.n_frames}", f"Frame Time: {1.0 / m.fps:.10f}"]
    body = "\n".join(" ".join(f"{v:.6f}" for v in row) for row in values)
    with atomic_path(src, ".bvh") as tmp:
        with open(tmp, "w", encoding="utf-8") as f:
            f.write("\n".join(out) + "\n" + body + "\n")
