"""The kinematic skeleton and batched forward kinematics."""

from dataclasses import dataclass

import numpy as np

from . import rotations as rot
from .errors import InputError

__all__ = ["Skeleton", "solve_rotations"]


@dataclass(frozen=True, eq=False)
class Skeleton:
    """A joint hierarchy in topological order.

    Attributes
    ----------
    names : tuple of str, (J,)
    parents : (J,) ndarray of intp; -1 for the root, otherwise ``parents[j] < j``.
    offsets : (J, 3) ndarray; rest offset of each joint from its parent, in the
        parent's frame, metres. Rest orientations are the identity (as in BVH).
    tips : (J, 3) ndarray; end-site offset in each joint's frame, NaN where none.
    """

    names: tuple
    parents: np.ndarray
    offsets: np.ndarray
    tips: np.ndarray

    def __post_init__(self):
        names = tuple(str(n) for n in self.names)
        parents = np.asarray(self.parents, dtype=np.intp)
        offsets = np.asarray(self.offsets, dtype=float)
        tips = np.asarray(self.tips, dtype=float)
        j = len(names)
        if parents.shape != (j,) or offsets.shape != (j, 3) or tips.shape != (j, 3):
            raise ValueError(
                f"skeleton arrays disagree: {j} names, parents {parents.shape}, "
                f"offsets {offsets.shape}, tips {tips.shape}")
        if j == 0 or parents[0] != -1:
            raise ValueError("skeleton needs a root joint first (parent -1)")
        bad = [names[k] for k in range(1, j) if not 0 <= parents[k] < k]
        if bad:
            raise ValueError(f"joints not in topological order: {', '.join(bad)}")
        if len(set(names)) != j:
            dup = sorted({n for n in names if names.count(n) > 1})
            raise ValueError(f"duplicate joint names: {', '.join(dup)}")
        object.__setattr__(self, "names", names)
        object.__setattr__(self, "parents", parents)
        object.__setattr__(self, "offsets", offsets)
        object.__setattr__(self, "tips", tips)

    @property
    def n_joints(self):
        return len(self.names)

    def index(self, name):
        """Index of joint `name`; InputError naming it when missing."""
        try:
            return self.names.index(name)
        except ValueError:
            raise InputError(f"skeleton has no joint {name!r}") from None

    def children(self, j):
        """Indices of the joints whose parent is `j`."""
        return [k for k in range(self.n_joints) if self.parents[k] == j]

    def is_ancestor(self, a, b):
        """True when joint a is b or an ancestor of b."""
        while b >= 0:
            if a == b:
                return True
            b = self.parents[b]
        return False

    def bone_lengths(self):
        """(J,) length of each joint's offset from its parent (0 for the root)."""
        return np.linalg.norm(self.offsets, axis=-1)

    def rest_pose(self, root=(0.0, 0.0, 0.0)):
        """Global frames at the rest pose (every local rotation the identity), the
        root at `root` (3,) -> (J, 3, 3) rotations, (J, 3) positions."""
        return self.forward_kinematics(np.tile(np.eye(3), (self.n_joints, 1, 1)),
                                       np.asarray(root, dtype=float))

    def forward_kinematics(self, rotations, root):
        """Global frames of every joint.

        Parameters
        ----------
        rotations : (..., J, 3, 3) local joint rotations (parent frame).
        root : (..., 3) root joint position, world (the root's offset is not added,
            as in Blender's BVH importer).

        Returns
        -------
        global_rotations : (..., J, 3, 3)
        positions : (..., J, 3)
        """
        rotations = np.asarray(rotations, dtype=float)
        root = np.asarray(root, dtype=float)
        lead = rotations.shape[:-3]
        if rotations.shape[-3:] != (self.n_joints, 3, 3):
            raise ValueError(
                f"rotations must be (..., {self.n_joints}, 3, 3), got {rotations.shape}")
        g = np.empty(lead + (self.n_joints, 3, 3))
        p = np.empty(lead + (self.n_joints, 3))
        g[..., 0, :, :] = rotations[..., 0, :, :]
        p[..., 0, :] = root  # as Blender: position channels are absolute
        # one step per joint, batched over every leading axis
        for j in range(1, self.n_joints):
            q = self.parents[j]
            g[..., j, :, :] = g[..., q, :, :] @ rotations[..., j, :, :]
            p[..., j, :] = p[..., q, :] + g[..., q, :, :] @ self.offsets[j]
        return g, p

    def tip_positions(self, global_rotations, positions):
        """(..., J, 3) end-site positions (NaN for joints without one)."""
        tips = positions + np.einsum("...jab,jb->...ja", global_rotations,
                                     np.nan_to_num(self.tips))
        tips[..., np.isnan(self.tips[:, 0]), :] = np.nan
        return tips


def solve_rotations(skeleton, positions, reference_local, *, eps=1e-6):
    """Local rotations that put `skeleton`'s joints at `positions`.

    Each bone is aimed at its child (the smallest rotation from the reference's
    bone direction, so the reference's twist is kept); a joint with several
    non-collinear children takes the rotation that best fits all of them
    (Kabsch); a leaf keeps the reference's local rotation.

    Parameters
    ----------
    skeleton : core Skeleton (J joints)
    positions : (T, J, 3) wanted world joint positions.
    reference_local : (T, J, 3, 3) the reference's local rotations at the
        matching frames (for twist and leaves).

    Returns
    -------
    (T, J, 3, 3) local rotations; with ``positions[:, 0]`` as root, forward
    kinematics gives back `positions` wherever the bone lengths agree.
    """
    positions = np.asarray(positions, dtype=float)
    ref = np.asarray(reference_local, dtype=float)
    sk = skeleton
    g_ref, _ = sk.forward_kinematics(ref, positions[:, 0])
    g = np.empty_like(ref)
    local = np.empty_like(ref)
    length = sk.bone_lengths()
    for j in range(sk.n_joints):
        q = sk.parents[j]
        kids = [c for c in sk.children(j) if length[c] > eps]
        if not kids:
            g[:, j] = ref[:, j] if q < 0 else g[:, q] @ ref[:, j]
        else:
            want = positions[:, kids] - positions[:, j, None]          # (T, C, 3)
            have = np.einsum("tab,cb->tca", g_ref[:, j], sk.offsets[kids])  # ref dirs
            # Kabsch: rotation R with R have ~ want, for several children
            kabsch, s = rot.rigid_rotation(have, want, singular_values=True)
            # one child (or collinear children): aim the mean direction
            aim = rot.rotation_between(have.sum(1), want.sum(1))
            multi = (len(kids) > 1) & (s[:, 1] > 1e-3 * np.maximum(s[:, 0], 1e-300))
            r = np.where(multi[:, None, None], kabsch, aim)
            g[:, j] = r @ g_ref[:, j]
        local[:, j] = g[:, j] if q < 0 else np.swapaxes(g[:, q], -1, -2) @ g[:, j]
    return local
