"""core.bvh: the sample, write/read round trip, a hand-written file, bad input."""

from pathlib import Path

import numpy as np
import pytest

from sportsreg.core.bvh import read_bvh, write_bvh
from sportsreg.core.errors import InputError

REPO = Path(__file__).resolve().parents[2]
SAMPLE = REPO / "data" / "sample" / "golf_cmu64_01.bvh"
CMU = 0.05644

# Root channels Y, X, Z and the joint's X, Z, Y: neither is BVH's usual ZYX.
TINY = [
    "HIERARCHY",                                                                  # 1
    "ROOT root",                                                                  # 2
    "{",                                                                          # 3
    "  OFFSET 0 0 0",                                                             # 4
    "  CHANNELS 6 Xposition Yposition Zposition Yrotation Xrotation Zrotation",   # 5
    "  JOINT arm",                                                                # 6
    "  {",                                                                        # 7
    "    OFFSET 1 0 0",                                                           # 8
    "    CHANNELS 3 Xrotation Zrotation Yrotation",                               # 9
    "    End Site",                                                               # 10
    "    {",                                                                      # 11
    "      OFFSET 0 2 0",                                                         # 12
    "    }",                                                                      # 13
    "  }",                                                                        # 14
    "}",                                                                          # 15
    "MOTION",                                                                     # 16
    "Frames: 2",                                                                  # 17
    "Frame Time: 0.04",                                                           # 18
    # root x y z, root Y X Z, arm X Z Y
    "1 2 3 90 0 0 0 90 0",                                                        # 19
    "0 0 0 0 0 0 90 90 0",                                                        # 20
]


def _write(tmp_path, lines, name="tiny.bvh", eol="\r\n"):
    path = tmp_path / name
    path.write_bytes((eol.join(lines) + eol).encode())
    return path


def _z_up(p):
    p = np.asarray(p, dtype=float)
    return np.stack([p[..., 0], -p[..., 2], p[..., 1]], -1)


# ------------------------------------------------------------------ the sample

def test_read_sample():
    m = read_bvh(SAMPLE, scale=CMU)
    assert m.n_frames == 448
    assert m.fps == pytest.approx(120.0, rel=1e-6)
    assert m.skeleton.n_joints == 31
    assert m.skeleton.names[0] == "Hips"
    assert m.rotations.shape == (448, 31, 3, 3) and m.root.shape == (448, 3)
    x = m.positions()
    head, hips = m.skeleton.index("Head"), m.skeleton.index("Hips")
    foot = m.skeleton.index("LeftFoot")
    # Z up, metres: head above hips above feet, a person's size
    assert np.all(x[:, head, 2] > x[:, hips, 2])
    assert np.all(x[:, hips, 2] > x[:, foot, 2])
    assert 1.2 < np.median(x[:, head, 2] - x[:, foot, 2]) < 2.1
    # rotations are proper rotations
    r = m.rotations[::50]
    np.testing.assert_allclose(r @ np.swapaxes(r, -1, -2), np.broadcast_to(np.eye(3), r.shape),
                               atol=1e-9)


def test_z_up_is_blender_axis_conversion():
    up = read_bvh(SAMPLE, scale=CMU).positions()
    raw = read_bvh(SAMPLE, scale=CMU, z_up=False).positions()
    np.testing.assert_allclose(up, _z_up(raw), atol=1e-9)


def test_scale_and_fps_override():
    a = read_bvh(SAMPLE)
    b = read_bvh(SAMPLE, scale=2.0, fps=30)
    assert b.fps == 30.0
    np.testing.assert_allclose(b.positions(), 2.0 * a.positions(), atol=1e-9)


def test_write_read_round_trip(tmp_path):
    m = read_bvh(SAMPLE, scale=CMU).frames(slice(0, 448, 7))
    out = tmp_path / "round.bvh"
    write_bvh(out, m, scale=CMU)
    back = read_bvh(out, scale=CMU)
    assert back.skeleton.names == m.skeleton.names
    np.testing.assert_array_equal(back.skeleton.parents, m.skeleton.parents)
    assert back.n_frames == m.n_frames
    assert back.fps == pytest.approx(m.fps, rel=1e-8)
    np.testing.assert_allclose(back.positions(), m.positions(), atol=1e-6)
    g0, x0 = m.forward_kinematics()
    g1, x1 = back.forward_kinematics()
    np.testing.assert_allclose(back.skeleton.tip_positions(g1, x1),
                               m.skeleton.tip_positions(g0, x0), atol=1e-6)
    assert not list(tmp_path.glob("*.tmp"))


@pytest.mark.parametrize("order", ["XYZ", "YZX"])
def test_write_other_orders(tmp_path, order):
    m = read_bvh(SAMPLE, scale=CMU).frames(slice(100, 110))
    out = tmp_path / f"{order}.bvh"
    write_bvh(out, m, scale=CMU, order=order)
    assert f"Xposition Yposition Zposition {' '.join(a + 'rotation' for a in order)}" \
        in out.read_text()
    np.testing.assert_allclose(read_bvh(out, scale=CMU).positions(), m.positions(), atol=1e-6)


# ------------------------------------------------------------------ a hand-worked file

def test_tiny_file_by_hand(tmp_path):
    m = read_bvh(_write(tmp_path, TINY))    # CRLF line ends
    assert m.skeleton.names == ("root", "arm")
    assert m.fps == pytest.approx(25.0)
    g, x = m.forward_kinematics()
    tips = m.skeleton.tip_positions(g, x)
    # frame 0 (BVH Y-up): root at (1, 2, 3) turned +90° about Y, which takes +X to -Z:
    # arm at (1, 2, 2). The arm's Z 90° takes its end site (0, 2, 0) to (-2, 0, 0),
    # the root's Y 90° to (0, 0, 2): tip at (1, 2, 4).
    np.testing.assert_allclose(x[0], _z_up([[1, 2, 3], [1, 2, 2]]), atol=1e-9)
    np.testing.assert_allclose(tips[0, 1], _z_up([1, 2, 4]), atol=1e-9)
    # frame 1: arm X 90° then Z 90° composed as Rx @ Rz: Rz takes (0, 2, 0) to
    # (-2, 0, 0), which Rx leaves; tip at (-1, 0, 0). (Rz @ Rx would give (1, 0, 2).)
    np.testing.assert_allclose(x[1], _z_up([[0, 0, 0], [1, 0, 0]]), atol=1e-9)
    np.testing.assert_allclose(tips[1, 1], _z_up([-1, 0, 0]), atol=1e-9)
    assert np.isnan(tips[0, 0]).all()


def test_tiny_file_line_ends_agree(tmp_path):
    a = read_bvh(_write(tmp_path, TINY, "crlf.bvh", "\r\n")).positions()
    b = read_bvh(_write(tmp_path, TINY, "lf.bvh", "\n")).positions()
    np.testing.assert_array_equal(a, b)


# ------------------------------------------------------------------ bad input

def _replace(lines, number, text):
    out = list(lines)
    out[number - 1] = text
    return out


def _delete(lines, number):
    return lines[:number - 1] + lines[number:]


BAD = {
    # name: (lines, line the error must name, words in the message)
    "truncated": (_replace(TINY, 17, "Frames: 3"), 20, "truncated"),
    "frame too short": (_replace(TINY, 20, "0 0 0 0 0 0 90 90"), 20, "8 values"),
    "frame too long": (_replace(TINY, 19, "1 2 3 90 0 0 0 90 0 0"), 19, "10 values"),
    "non-numeric": (_replace(TINY, 19, "1 2 3 90 0 zero 0 90 0"), 19, "'zero'"),
    "nan": (_replace(TINY, 20, "0 0 0 0 nan 0 90 90 0"), 20, "NaN"),
    "zero frames": (_replace(TINY, 17, "Frames: 0")[:18], 17, "zero frames"),
    # the End Site's '}' missing: the braces below close the wrong blocks and the
    # root is still open at MOTION (now line 15)
    "unclosed joint": (_delete(TINY, 13), 15, "not closed"),
    "channels count": (_replace(TINY, 9, "    CHANNELS 2 Xrotation Zrotation Yrotation"), 9,
                       "CHANNELS says 2"),
    "position on non-root": (
        _replace(_replace(_replace(TINY, 9, "    CHANNELS 4 Xposition Xrotation Zrotation "
                                            "Yrotation"),
                          19, "1 2 3 90 0 0 0 0 90 0"), 20, "0 0 0 0 0 0 0 90 90 0"),
        6, "position channels"),
    "bad offset": (_replace(TINY, 8, "    OFFSET 1 0"), 8, "OFFSET"),
    # a joint or another End Site opened inside an End Site (it crashed)
    "joint in an end site": (TINY[:11] + ["      JOINT hand", "      {", "      }"] + TINY[11:],
                             12, "JOINT inside the End Site of line 10"),
    "end site in an end site": (TINY[:11] + ["      End Site", "      {", "      }"]
                                + TINY[11:], 12, "End Site inside the End Site of line 10"),
    "extra frame lines": (TINY + ["0 0 0 0 0 0 0 0 0"], 21, "more frame lines"),
    "no hierarchy": (_replace(TINY, 1, "HIERARCH"), 1, "HIERARCHY"),
    # a billion frames a second: stage 4's smoothing would ask for a kernel of gigabytes
    "frame time too small": (_replace(TINY, 18, "Frame Time: 1e-9"), 18,
                             "1e+09 frames per second, above 10000"),
}


@pytest.mark.parametrize("kwargs,words", [({"scale": "1"}, "scale must be a number"),
                                          ({"scale": 0}, "scale must be > 0"),
                                          ({"fps": float("nan")}, "fps must be finite"),
                                          ({"fps": 0}, "fps must be > 0")])
def test_bad_scale_or_rate_names_the_file(tmp_path, kwargs, words):
    path = _write(tmp_path, TINY)
    with pytest.raises(InputError, match=words) as e:
        read_bvh(path, **kwargs)
    assert str(path) in str(e.value)


@pytest.mark.parametrize("case", sorted(BAD))
def test_bad_input_names_file_and_line(tmp_path, case):
    lines, line, words = BAD[case]
    path = _write(tmp_path, lines, name=f"bad_{case.replace(' ', '_')}.bvh")
    with pytest.raises(InputError) as e:
        read_bvh(path)
    assert e.value.line == line, str(e.value)
    assert e.value.source == str(path)
    assert path.name in str(e.value)
    assert f":{line}:" in str(e.value)
    assert words in str(e.value)


def test_missing_file(tmp_path):
    with pytest.raises(InputError, match="missing.bvh"):
        read_bvh(tmp_path / "missing.bvh")


def test_bad_scale():
    with pytest.raises(InputError, match="scale"):
        read_bvh(SAMPLE, scale=0.0)
    with pytest.raises(InputError, match="scale"):
        read_bvh(SAMPLE, scale=float("nan"))


def test_round_trip_names_with_spaces_and_non_dfs_order(tmp_path):
    # joints listed breadth first (not the file's depth-first order), one name with a space
    from sportsreg.core.motion import Motion
    from sportsreg.core.skeleton import Skeleton
    from sportsreg.core import rotations as rot
    nan = [np.nan] * 3
    sk = Skeleton(("Hips", "Left Leg", "Spine", "Left Foot"), [-1, 0, 0, 1],
                  [[0, 0, 0], [0.1, 0, -0.4], [0, 0, 0.3], [0, 0, -0.4]],
                  [nan, nan, [0, 0, 0.2], [0, 0.1, 0]])
    rng = np.random.default_rng(0)
    m = Motion(sk, rot.quat_to_matrix(rng.normal(size=(5, 4, 4))), rng.normal(size=(5, 3)), 30.0)
    out = tmp_path / "spaces.bvh"
    write_bvh(out, m)
    back = read_bvh(out)
    assert set(back.skeleton.names) == set(sk.names)
    x0, x1 = m.positions(), back.positions()
    for j, name in enumerate(sk.names):
        np.testing.assert_allclose(x1[:, back.skeleton.index(name)], x0[:, j], atol=1e-6)
