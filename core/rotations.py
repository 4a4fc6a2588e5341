"""Rotation matrices, Euler angles, quaternions and their interpolation.

All functions are batched over any leading shape ``...``.
"""

import numpy as np
from scipy.ndimage import gaussian_filter1d

__all__ = [
    "axis_rotation", "euler_to_matrix", "matrix_to_euler", "matrix_to_quat",
    "quat_to_matrix", "slerp", "rotation_angle", "direction_angle",
    "axis_angle_to_matrix", "dot_last", "matrix_to_axis_angle", "rotation_between",
    "smooth_rotations", "rigid_rotation",
]

_AXES = {"X": 0, "Y": 1, "Z": 2}


def axis_rotation(axis, angle):
    """(...,) angles in radians about axis 'X'|'Y'|'Z' -> (..., 3, 3) matrices."""
    angle = np.asarray(angle, dtype=float)
    c, s = np.cos(angle), np.sin(angle)
    out = np.zeros(angle.shape + (3, 3))
    i = _AXES[axis]
    j, k = (i + 1) % 3, (i + 2) % 3
    out[..., i, i] = 1.0
    out[..., j, j] = c
    out[..., k, k] = c
    out[..., j, k] = -s
    out[..., k, j] = s
    return out


def euler_to_matrix(angles, order):
    """(..., 3) angles in degrees, listed in `order` (e.g. 'ZYX') -> (..., 3, 3).

    BVH convention: the channels compose left to right, R = R_order[0] @ R_order[1] @ R_order[2].
    """
    angles = np.radians(np.asarray(angles, dtype=float))
    r = axis_rotation(order[0], angles[..., 0])
    for n in range(1, len(order)):
        r = r @ axis_rotation(order[n], angles[..., n])
    return r


def matrix_to_euler(r, order):
    """(..., 3, 3) -> (..., 3) degrees such that euler_to_matrix(result, order) == r.

    Only proper Tait-Bryan orders (three different axes) are supported.
    """
    r = np.asarray(r, dtype=float)
    i, j, k = (_AXES[a] for a in order)
    if len({i, j, k}) != 3:
        raise ValueError(f"order {order!r} must name three different axes")
    # R = Ri(a) Rj(b) Rk(c); sign is +1 for cyclic orders (XYZ, YZX, ZXY).
    sign = 1.0 if (j - i) % 3 == 1 else -1.0
    b = np.arcsin(np.clip(sign * r[..., i, k], -1.0, 1.0))
    a = np.arctan2(-sign * r[..., j, k], r[..., k, k])
    c = np.arctan2(-sign * r[..., i, j], r[..., i, i])
    # gimbal lock: cos(b) ~ 0, put everything in a
    lock = np.abs(np.cos(b)) < 1e-9
    if np.any(lock):
        a = np.where(lock, np.arctan2(sign * r[..., k, j], r[..., j, j]), a)
        c = np.where(lock, 0.0, c)
    return np.degrees(np.stack([a, b, c], axis=-1))


def matrix_to_quat(r):
    """(..., 3, 3) -> (..., 4) unit quaternions (w, x, y, z), w >= 0."""
    r = np.asarray(r, dtype=float)
    m00, m11, m22 = r[..., 0, 0], r[..., 1, 1], r[..., 2, 2]
    q = np.stack([
        1.0 + m00 + m11 + m22,
        1.0 + m00 - m11 - m22,
        1.0 - m00 + m11 - m22,
        1.0 - m00 - m11 + m22,
    ], axis=-1)
    best = np.argmax(q, axis=-1)
    w = np.empty(r.shape[:-2] + (4,))
    # Shepperd's method: build from the largest diagonal term for stability.
    t = np.sqrt(np.maximum(np.take_along_axis(q, best[..., None], -1)[..., 0], 1e-300))
    cases = [
        (t, (r[..., 2, 1] - r[..., 1, 2]) / t, (r[..., 0, 2] - r[..., 2, 0]) / t,
         (r[..., 1, 0] - r[..., 0, 1]) / t),
        ((r[..., 2, 1] - r[..., 1, 2]) / t, t, (r[..., 0, 1] + r[..., 1, 0]) / t,
         (r[..., 0, 2] + r[..., 2, 0]) / t),
        ((r[..., 0, 2] - r[..., 2, 0]) / t, (r[..., 0, 1] + r[..., 1, 0]) / t, t,
         (r[..., 1, 2] + r[..., 2, 1]) / t),
        ((r[..., 1, 0] - r[..., 0, 1]) / t, (r[..., 0, 2] + r[..., 2, 0]) / t,
         (r[..., 1, 2] + r[..., 2, 1]) / t, t),
    ]
    for n, case in enumerate(cases):
        sel = best == n
        w[sel] = np.stack(case, axis=-1)[sel]
    w *= 0.5
    w /= np.linalg.norm(w, axis=-1, keepdims=True)
    return np.where(w[..., :1] < 0, -w, w)


def quat_to_matrix(q):
    """(..., 4) quaternions (w, x, y, z), any norm -> (..., 3, 3)."""
    q = np.asarray(q, dtype=float)
    q = q / np.linalg.norm(q, axis=-1, keepdims=True)
    w, x, y, z = np.moveaxis(q, -1, 0)
    return np.stack([
        np.stack([1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)], -1),
        np.stack([2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)], -1),
        np.stack([2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)], -1),
    ], -2)


def slerp(q0, q1, u):
    """Spherical interpolation of (..., 4) quaternions at fractions (...,) -> (..., 4)."""
    q0 = np.asarray(q0, dtype=float)
    q1 = np.asarray(q1, dtype=float)
    u = np.asarray(u, dtype=float)[..., None]
    dot = np.sum(q0 * q1, axis=-1, keepdims=True)
    q1 = np.where(dot < 0, -q1, q1)  # shortest arc
    dot = np.abs(dot)
    theta = np.arccos(np.clip(dot, -1.0, 1.0))
    sin = np.sin(theta)
    small = sin < 1e-8
    safe = np.where(small, 1.0, sin)
    a = np.where(small, 1.0 - u, np.sin((1.0 - u) * theta) / safe)
    b = np.where(small, u, np.sin(u * theta) / safe)
    out = a * q0 + b * q1
    return out / np.linalg.norm(out, axis=-1, keepdims=True)


def smooth_rotations(r, sigma):
    """Gaussian smoothing of a rotation sequence along its first axis: (T, ..., 3, 3) -> same.

    The quaternions are made sign-consistent along the sequence (q and -q are
    one rotation), averaged with Gaussian weights of s.d. `sigma` samples
    (the end samples repeat past the ends) and normalised: the chordal mean,
    within a small fraction of a degree of the geodesic one for the spread a
    window of a smooth sequence holds. `sigma` 0 returns the rotations as
    they are.
    """
    r = np.asarray(r, dtype=float)
    if sigma <= 0 or len(r) < 2:
        return r.copy()
    q = matrix_to_quat(r)
    flip = np.sum(q[1:] * q[:-1], axis=-1) < 0
    sign = np.concatenate([np.ones((1,) + flip.shape[1:]), np.cumprod(np.where(flip, -1.0, 1.0),
                                                                      axis=0)])
    q = gaussian_filter1d(q * sign[..., None], sigma, axis=0, mode="nearest")
    return quat_to_matrix(q)


def rotation_angle(r0, r1):
    """Angle in degrees of the relative rotation r0^T r1; (..., 3, 3) pairs -> (...,)."""
    rel_trace = np.einsum("...ij,...ij->...", np.asarray(r0), np.asarray(r1))
    return np.degrees(np.arccos(_clip_unit((rel_trace - 1.0) / 2.0)))


def direction_angle(a, b):
    """Angle in degrees between (..., 3) vectors a and b -> (...,)."""
    a = np.asarray(a, dtype=float)
    b = np.asarray(b, dtype=float)
    cos = dot_last(a, b) / np.maximum(np.sqrt(dot_last(a, a) * dot_last(b, b)), 1e-300)
    return np.degrees(np.arccos(_clip_unit(cos)))


def dot_last(a, b):
    """Dot products of (..., K) vectors along the last axis -> (...,).

    As one product with a vector of ones: numpy reduces a short last axis
    slowly, and this is hot in stage 3.
    """
    prod = a * b
    return prod @ np.ones(prod.shape[-1])


def _clip_unit(x):
    """np.clip(x, -1, 1) for numbers, as two ufuncs (np.clip's wrapper costs more)."""
    return np.minimum(np.maximum(x, -1.0), 1.0)


def axis_angle_to_matrix(v):
    """(..., 3) rotation vectors (axis * angle in radians) -> (..., 3, 3) (Rodrigues)."""
    v = np.asarray(v, dtype=float)
    # component by component: numpy reduces and broadcasts over a last axis of 3 slowly
    vx, vy, vz = v[..., 0], v[..., 1], v[..., 2]
    theta = np.sqrt(vx * vx + vy * vy + vz * vz)
    inv = 1.0 / np.where(theta < 1e-12, 1.0, theta)
    kx, ky, kz = vx * inv, vy * inv, vz * inv
    c, s = np.cos(theta), np.sin(theta)
    # cos(θ) I + sin(θ) [k]x + (1 - cos(θ)) k k^T, entry by entry: stage 3 turns
    # 4500 samples at once, and a stack of 3x3 products costs more than this
    one_c = 1.0 - c
    xc, yc, zc = kx * one_c, ky * one_c, kz * one_c
    xs, ys, zs = kx * s, ky * s, kz * s
    xyc, xzc, yzc = kx * yc, kx * zc, ky * zc
    out = np.empty(v.shape[:-1] + (3, 3))
    out[..., 0, 0] = c + kx * xc
    out[..., 0, 1] = xyc - zs
    out[..., 0, 2] = xzc + ys
    out[..., 1, 0] = xyc + zs
    out[..., 1, 1] = c + ky * yc
    out[..., 1, 2] = yzc - xs
    out[..., 2, 0] = xzc - ys
    out[..., 2, 1] = yzc + xs
    out[..., 2, 2] = c + kz * zc
    return out


def matrix_to_axis_angle(r):
    """(..., 3, 3) -> (..., 3) rotation vectors (axis * angle in radians)."""
    q = matrix_to_quat(r)
    s = np.linalg.norm(q[..., 1:], axis=-1)
    angle = 2.0 * np.arctan2(s, q[..., 0])
    scale = np.where(s < 1e-12, 2.0, angle / np.where(s < 1e-12, 1.0, s))
    return q[..., 1:] * scale[..., None]


def rotation_between(a, b):
    """Smallest rotation taking (..., 3) directions a onto b -> (..., 3, 3)."""
    a = np.asarray(a, dtype=float)
    b = np.asarray(b, dtype=float)
    a = a / np.linalg.norm(a, axis=-1, keepdims=True)
    b = b / np.linalg.norm(b, axis=-1, keepdims=True)
    axis = np.cross(a, b)
    s = np.linalg.norm(axis, axis=-1)
    c = np.sum(a * b, axis=-1)
    angle = np.arctan2(s, c)
    # opposite vectors: any axis perpendicular to a
    perp = np.cross(a, np.where(np.abs(a[..., :1]) < 0.9, [1.0, 0, 0], [0, 1.0, 0]))
    axis = np.where((s < 1e-12)[..., None] & (c < 0)[..., None], perp, axis)
    n = np.linalg.norm(axis, axis=-1, keepdims=True)
    axis = axis / np.where(n < 1e-300, 1.0, n)
    return axis_angle_to_matrix(axis * angle[..., None])


def rigid_rotation(a, b, *, singular_values=False):
    """(T, 3, 3) rotations R minimising sum_j |R a_j - b_j|^2 (Kabsch), for (T, J, 3) a, b;
    with `singular_values` also (T, 3) those of sum_j b_j a_j^T, largest first (the
    second near 0: the points are collinear, and R's turn about their line is free)."""
    h = np.einsum("tja,tjb->tab", np.asarray(b, dtype=float), np.asarray(a, dtype=float))
    u, s, vt = np.linalg.svd(h)
    d = np.sign(np.linalg.det(u @ vt))
    u[:, :, 2] *= d[:, None]
    return (u @ vt, s) if singular_values else u @ vt
