"""The scaled orthographic camera of the paper's stage 1 (§4).

Conventions (shared with the Blender side, which builds an orthographic
camera object from the same numbers):

* azimuth θ, elevation φ in degrees. Image right r = (cos θ, -sin θ, 0), image
  up u = (sin θ sin φ, cos θ sin φ, cos φ), viewing direction (into the scene)
  f = (sin θ cos φ, cos θ cos φ, -sin φ). At θ = φ = 0 the camera looks along +Y
  with +X to the right and +Z up; positive φ looks down from above.
* pixel coordinates (x, y): x to the right, y down, pixel centres at whole
  numbers, so the image spans [-0.5, W - 0.5] × [-0.5, H - 0.5].
* x = scale · (p·r) + offset[0],  y = -scale · (p·u) + offset[1]; scale in
  pixels per metre, offset the image position of the world origin.
"""

from dataclasses import dataclass

import numpy as np

__all__ = ["Camera", "view_matrix", "scaled_size", "camera_from_dict"]


def scaled_size(size, factor):
    """(w, h) of a picture resampled by `factor`, rounded, at least 1 pixel each."""
    return tuple(max(1, int(round(v * factor))) for v in size)


def view_matrix(azimuth, elevation):
    """(3, 3) rows (right, up, forward) for angles in degrees."""
    t, e = np.radians(azimuth), np.radians(elevation)
    right = [np.cos(t), -np.sin(t), 0.0]
    up = [np.sin(t) * np.sin(e), np.cos(t) * np.sin(e), np.cos(e)]
    fwd = [np.sin(t) * np.cos(e), np.cos(t) * np.cos(e), -np.sin(e)]
    return np.array([right, up, fwd])


def _numbers(values, kind):
    """tuple of `kind` (float, or int for whole numbers) of a sequence of numbers,
    None when it is not one (a size of 160.9 is not cut to 160)."""
    try:
        if any(isinstance(v, (bool, str, bytes)) for v in values):
            return None
        if kind is int and not all(float(v).is_integer() for v in values):
            return None
        return tuple(kind(v) for v in values)
    except (TypeError, ValueError, OverflowError):
        return None


@dataclass(frozen=True)
class Camera:
    """Scaled orthographic camera.

    Attributes
    ----------
    azimuth, elevation : float, degrees.
    scale : float, pixels per metre.
    offset : (2,) image position of the world origin, pixels.
    size : (2,) image (width, height), pixels.
    """

    azimuth: float = 0.0
    elevation: float = 0.0
    scale: float = 100.0
    offset: tuple = (160.0, 120.0)
    size: tuple = (320, 240)

    def __post_init__(self):
        for name in ("azimuth", "elevation", "scale"):
            v = getattr(self, name)
            if isinstance(v, bool) or not isinstance(v, (int, float, np.number)):
                raise ValueError(f"camera {name} must be a number, got {v!r}")
            if not np.isfinite(v):
                raise ValueError(f"camera {name} must be finite, got {v!r}")
        if not -90.0 <= self.elevation <= 90.0:  # beyond, the camera is upside down
            raise ValueError(f"camera elevation must be within -90 and 90 degrees (positive "
                             f"looks down), got {self.elevation!r}")
        if self.scale <= 0:
            raise ValueError(f"camera scale must be positive, got {self.scale!r}")
        offset, size = _numbers(self.offset, float), _numbers(self.size, int)
        if offset is None or len(offset) != 2 or not np.all(np.isfinite(offset)):
            raise ValueError(f"camera offset must be two finite numbers, got {self.offset!r}")
        if size is None or len(size) != 2 or min(size) < 1:
            raise ValueError(f"camera size must be two whole numbers (width, height) > 0, "
                             f"got {self.size!r}")
        object.__setattr__(self, "offset", offset)
        object.__setattr__(self, "size", size)
        r = view_matrix(self.azimuth, self.elevation)
        r.flags.writeable = False
        m = self.scale * np.stack([r[0], -r[1]])
        m.flags.writeable = False
        object.__setattr__(self, "_rotation", r)  # derived once: project() is hot
        object.__setattr__(self, "_matrix", m)

    @property
    def rotation(self):
        """(3, 3) rows (right, up, forward)."""
        return self._rotation

    @property
    def matrix(self):
        """(2, 3) linear part of the projection: pixels per metre along x and y."""
        return self._matrix

    def project(self, points):
        """(..., 3) world points -> (..., 2) pixel coordinates."""
        points = np.asarray(points, dtype=float)
        # one (M, 3) @ (3, 2) product: matmul over leading axes makes one per 2-D slice
        flat = points.reshape(-1, 3) @ self._matrix.T
        return flat.reshape(points.shape[:-1] + (2,)) + self.offset

    def depth(self, points):
        """(..., 3) world points -> (...,) depth along the viewing direction, metres."""
        return np.asarray(points, dtype=float) @ self.rotation[2]

    def looking_at(self, target):
        """This camera re-centred so that world point (3,) `target` is the image centre."""
        w, h = self.size
        centre = np.array([(w - 1) / 2.0, (h - 1) / 2.0])
        shift = centre - (self.matrix @ np.asarray(target, dtype=float))
        return Camera(self.azimuth, self.elevation, self.scale, tuple(shift), self.size)

    def scaled(self, factor):
        """This camera for its picture resampled by `factor` -> Camera.

        The size is rounded (at least 1 pixel); pixel centres map as
        ``x' + 0.5 = (x + 0.5) * factor`` (as cv2.resize's INTER_AREA does
        where the rounded size is exact).
        """
        if not (np.isfinite(factor) and factor > 0):
            raise ValueError(f"factor must be a positive number, got {factor!r}")
        offset = tuple((np.asarray(self.offset) + 0.5) * factor - 0.5)
        return Camera(self.azimuth, self.elevation, self.scale * factor, offset,
                      scaled_size(self.size, factor))

    def to_dict(self):
        return {"model": "scaled_orthographic", "azimuth_deg": self.azimuth,
                "elevation_deg": self.elevation, "scale_px_per_m": self.scale,
                "offset_px": list(self.offset), "size": list(self.size)}

    @classmethod
    def from_dict(cls, d):
        return cls(d["azimuth_deg"], d["elevation_deg"], d["scale_px_per_m"], d["offset_px"],
                   d["size"])


def camera_from_dict(d, *, source=None):
    """:meth:`Camera.from_dict` of a file's camera -> Camera; InputError naming the
    key it lacks or what is wrong with a value, and `source`, the file."""
    from .errors import InputError
    try:
        return Camera.from_dict(d)
    except KeyError as e:
        raise InputError(f"the camera has no {e.args[0]!r}", source=source) from None
    except (TypeError, ValueError) as e:
        raise InputError(f"the camera is not usable: {e}", source=source) from None
