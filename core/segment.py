"""Segmentation of the performer: the body region S_t' of each video frame (§3.2).

The paper separates the body interactively; here it is automatic, in order of
preference:

(a) masks given (an array or a folder, read by
    :func:`sportsreg.core.video.read_masks`): only checked against the frames;
(b) a clean background plate given: :func:`segment_with_plate`;
(c) neither: :func:`estimate_background` builds a plate from the clip itself
    (a temporal median over a spread of frames, leaving out a caller's prior
    of where the person probably is, or OpenCV's MOG2), then (b).

:func:`segment` picks (a), (b) or (c) and reports per-frame status
(:class:`FrameStatus`: no person, or touching the image border). With no
plate and no prior, whatever does not move over the clip is background: a
golfer who stands still at address for most of it loses the still parts, so
the pipeline should pass the projected reference posture as ``prior``.

How a frame is compared with the plate (all per pixel, vectorised)
-----------------------------------------------------------------
Both images are lightly blurred. With ``I`` the frame's and ``E`` the plate's
RGB colour, the *brightness ratio* ``α = I·E / E·E`` is how much darker or
brighter ``I`` is than ``E`` along ``E``'s own colour, and the *chroma
distortion* ``c = |I − αE| / (α|E| + c0)`` is how far ``I`` is from any
scaled version of ``E`` (the tangent of the colour angle, damped in the dark). A
lighting flicker scales the whole frame: ``α`` is divided by its median over
the frame. A cast shadow darkens the plate without changing its colour: ``c``
stays small and ``α`` drops below 1. So the difference ``d`` (in units of the
noise) is the largest of ``c / chroma_sigma``, ``(α − 1) / bright_sigma``
(brighter) and ``(shadow_min − α) / dark_sigma`` (darker than any shadow).

Colour alone cannot tell a shadow from a body of the background's hue but
darker (a brown golfer before a beige wall): both have ``α`` between
``shadow_min`` and 1 and plate chroma. Texture can: a shadow only dims the
light, so the surface under it, and the plate's texture with it, stays
visible, and the shadow's brightness ratio varies smoothly; a body hides the
texture. In the log of the brightness a shadow adds a smooth field (and a
flicker a constant), so a fine band-pass (the log image minus its Gaussian
blur of sigma ``texture_scale``) of the frame equals the plate's under a
shadow, soft or hard-edged (but for the thin line of a hard edge, too thin to
move the count below), and not under a body. Where the plate's band-pass
stands out of the noise (more than 6 robust sigmas of the frame-minus-plate
band-pass, over the frame), the plate is *textured*, and a textured pixel
*keeps* its texture when the frame's band-pass is within 3 sigmas plus 30 % of
the plate's. Around each pixel (a Gaussian window of sigma ``texture_window``)
the fraction of the textured plate pixels that lost their texture is counted,
with a pseudo-count of kept ones so that a flat plate gives no evidence. Near
``texture_loss`` of them lost (a ramp ±0.2), the shadow exemption is
withdrawn: ``d`` also takes ``(1 − α) / dark_sigma``. So ``α`` between
``shadow_min`` and 1 with plate chroma counts as shadow, never body, unless
the plate's texture is gone there. The price: over an untextured background (a
plain painted wall, a grey floor) a body part that is just a darker version of
it, between ``shadow_min`` and 1, is still lost to the shadow rule; the
silhouette score of later stages tolerates small holes better than a shadow
glued to the feet.

The mask is ``d`` above a hysteresis pair of thresholds (the high one by Otsu
on ``d`` with a floor, the low one a fraction of it but at most the floor),
opened and closed, small holes filled, then reduced to the largest component
plus the components near it that are big enough (a limb can come apart from
the body). GrabCut then
refines it on a crop around the person, seeded from ``d``: sure foreground
where ``d`` is high inside the mask eroded by the band's width and, with a
clean plate, also inside the limbs too thin for that erosion (eroded by one
pixel, the mixed edge; without such seeds GrabCut's smoothness can cut a
shin or a forearm off), probable foreground in the mask, probable background
in a band around it, sure background elsewhere and wherever the pixel
matches the plate or its shadow. With a plate estimated from the clip
without a prior, a high ``d`` next to the person may be a remnant of the
person in the plate, so thin parts get no sure seeds there. GrabCut's
k-means draws on OpenCV's thread-local RNG, which is reseeded before each
frame so that the same frame always gives the same mask.
"""

import collections
import enum
import os
import warnings
from concurrent.futures.process import BrokenProcessPool
from dataclasses import dataclass

import cv2
import numpy as np

from .errors import InputError, SportsRegError, SportsRegWarning, warn_no_workers
from .video import read_masks

__all__ = ["SegmentParams", "Segmentation", "FrameStatus", "segment", "segment_with_plate",
           "estimate_background", "difference", "clean_mask", "frame_status", "person_frames",
           "border_frames", "mask_iou", "plate_offset", "align_plate", "describe_frames"]


class FrameStatus(enum.IntFlag):
    """Per-frame flags of a segmentation (``0`` means a person well inside the image)."""

    OK = 0
    NO_PERSON = 1        # empty mask: nothing big enough differed from the background
    AT_BORDER = 2        # the person touches the image border (may be cut off)
    WHOLE_IMAGE = 4      # nearly all the image differed (a black or flashed frame): no person


# a silhouette covering more than this share of the image is no person's: given
# masks that do are refused (wrong polarity), segmented frames that do are lost
FULL_COVER = 0.9


@dataclass(frozen=True)
class SegmentParams:
    """Options of background-difference segmentation.

    Attributes
    ----------
    chroma_sigma : float
        Chroma distortion (tangent of the colour angle) that counts as one unit of ``d``.
    bright_sigma : float
        Relative brightening that counts as one unit of ``d``.
    shadow_min : float
        Darkest brightness ratio a shadow can have; darker pixels are body.
    dark_sigma : float
        Brightness ratio below ``shadow_min`` that counts as one unit of ``d``.
    dark_level : float
        ``c0``, grey levels added to the chroma denominator to damp noise in the dark.
    blur : float
        Gaussian sigma (pixels) of the pre-blur; 0 for none.
    floor : float
        Lowest allowed high threshold on ``d`` (Otsu can only raise it).
    low_ratio : float
        Low hysteresis threshold as a fraction of the high one (at most ``floor``).
    min_area : float
        Smallest person, as a fraction of the image area; less is "no person".
    keep_ratio : float
        Other components are kept if at least this fraction of the largest...
    keep_gap : float
        ...and no farther from the largest one's bounding box than this
        fraction of that box's diagonal.
    hole_area : float
        Holes smaller than this fraction of the person's area are filled.
    grabcut_iterations : int
        GrabCut iterations (0 disables refinement).
    grabcut_band : float
        Width of the probable-background band, as a fraction of the person's
        bounding-box diagonal (at least 3 pixels).
    texture_scale : float
        Gaussian sigma (pixels) of the fine-scale band-pass in which the plate's
        texture is compared; 0 turns the texture check off (every darker pixel
        with the plate's chroma is then shadow).
    texture_window : float
        Gaussian sigma (pixels) of the neighbourhood over which the plate's
        textured pixels are counted.
    texture_loss : float
        Fraction of the neighbourhood's textured plate pixels a darker pixel
        must have lost to be body rather than shadow (the middle of a ramp
        ±0.2 wide).
    sure_level, sure_area : float
        A frame's mask is a person only if at least ``sure_area`` of the image
        differs from the plate by more than ``sure_level`` (in ``d``): a frame
        of the empty scene, re-encoded, leaves a mask of compression noise
        along the plate's edges, as large as a person but nowhere far above
        the floor (on the bench's golf clip, none of it above 3 where the
        golfer has some 900 pixels).
    """

    chroma_sigma: float = 0.05
    bright_sigma: float = 0.12
    shadow_min: float = 0.4
    dark_sigma: float = 0.1
    dark_level: float = 12.0
    blur: float = 0.5
    floor: float = 1.0
    low_ratio: float = 0.4
    min_area: float = 0.002
    keep_ratio: float = 0.02
    keep_gap: float = 0.15
    hole_area: float = 0.01
    grabcut_iterations: int = 3
    grabcut_band: float = 0.04
    texture_scale: float = 1.0
    texture_window: float = 3.0
    texture_loss: float = 0.5
    sure_level: float = 3.0
    sure_area: float = 0.0005

    def __post_init__(self):
        for name in ("chroma_sigma", "bright_sigma", "dark_sigma", "floor"):
            if not getattr(self, name) > 0:
                raise ValueError(f"{name} must be positive, got {getattr(self, name)!r}")
        for name in ("shadow_min", "low_ratio", "min_area", "keep_ratio", "hole_area",
                     "grabcut_band"):
            if not 0 < getattr(self, name) <= 1:
                raise ValueError(f"{name} must be in (0, 1], got {getattr(self, name)!r}")
        if self.dark_level < 0 or self.blur < 0 or self.keep_gap < 0 or self.texture_scale < 0 \
                or not self.sure_level >= 0 or not 0 <= self.sure_area <= 1:
            raise ValueError("dark_level, blur, keep_gap, texture_scale and sure_level must not "
                             "be negative, and sure_area must be in [0, 1]")
        if not self.texture_window > 0:
            raise ValueError(f"texture_window must be positive, got {self.texture_window!r}")
        if not 0 < self.texture_loss < 1:
            raise ValueError(f"texture_loss must be in (0, 1), got {self.texture_loss!r}")
        if int(self.grabcut_iterations) != self.grabcut_iterations or self.grabcut_iterations < 0:
            raise ValueError("grabcut_iterations must be a non-negative integer, "
                             f"got {self.grabcut_iterations!r}")


@dataclass(frozen=True)
class Segmentation:
    """Result of :func:`segment`.

    Attributes
    ----------
    masks : (T', H, W) ndarray of bool
        Person pixels.
    status : (T',) ndarray of uint8
        :class:`FrameStatus` flags per frame.
    background : (H, W, 3) ndarray of uint8 or None
        The plate used (given or estimated), RGB; None when masks were given.
    """

    masks: np.ndarray
    status: np.ndarray
    background: np.ndarray

    def __post_init__(self):
        if self.masks.ndim != 3 or self.status.shape != self.masks.shape[:1]:
            raise ValueError("masks must be (T', H, W) and status (T',)")


# -- inputs -------------------------------------------------------------------
def _source(frames):
    return getattr(frames, "source", None)


def _check_frame(frame, t, shape, source):
    frame = np.asarray(frame)
    if frame.dtype != np.uint8 or frame.ndim != 3 or frame.shape[2] != 3:
        raise InputError(f"frame {t}: expected (H, W, 3) uint8, got {frame.dtype} "
                         f"{frame.shape}", source=source)
    if shape is not None and frame.shape != shape:
        raise InputError(f"frame {t}: size {frame.shape[1]}x{frame.shape[0]} differs from "
                         f"the background's {shape[1]}x{shape[0]}", source=source)
    return frame


def _check_plate(plate):
    plate = np.asarray(plate)
    if plate.dtype != np.uint8 or plate.ndim != 3 or plate.shape[2] != 3:
        raise ValueError(f"plate must be (H, W, 3) uint8, got {plate.dtype} {plate.shape}")
    return plate


def _disk(radius):
    r = max(0, int(round(radius)))
    return cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (2 * r + 1, 2 * r + 1))


# -- the difference -----------------------------------------------------------
_TEX_STRONG = 6.0     # plate band-pass above this many noise sigmas: textured
_TEX_AGREE = 3.0      # frame within this many noise sigmas of the plate...
_TEX_SLACK = 0.3      # ...plus this fraction of the plate's band-pass: texture kept
_TEX_PRIOR = 0.1      # pseudo-count of kept texture: no texture, no evidence
_TEX_NOISE_MIN = 1e-3  # log-brightness sigma of 8-bit rounding near full scale


class _Plate:
    """Per-plate quantities computed once for all frames."""

    def __init__(self, plate, params):
        self.params = params
        self.e = self._prep(plate) + 1.0
        self.ee = np.einsum("ijk,ijk->ij", self.e, self.e)
        self.norm = np.sqrt(self.ee)
        if params.texture_scale > 0:
            self.band = self._band(self.e - 1.0)
            self.band_abs = np.abs(self.band)

    def _prep(self, img):
        s = self.params.blur
        if s > 0:
            img = cv2.GaussianBlur(img, (0, 0), s)
        return img.astype(np.float32)

    def _band(self, img):
        """(H, W, 3) float32 -> (H, W) float32 fine-scale band-pass of log brightness."""
        mean = cv2.transform(img, np.full((1, 3), 1 / 3, np.float32))    # of R, G, B
        log = np.log(mean + np.float32(self.params.dark_level + 1.0))
        return log - cv2.GaussianBlur(log, (0, 0), self.params.texture_scale)

    def texture_lost(self, i):
        """(H, W) float32 fraction of the nearby textured plate pixels whose texture
        the (prepared) frame ``i`` does not show; about 0 where the plate is flat."""
        p = self.params
        diff = np.abs(self._band(i) - self.band)
        noise = max(1.4826 * float(np.median(diff[::2, ::2])), _TEX_NOISE_MIN)  # robust sigma
        strong = (self.band_abs > _TEX_STRONG * noise).astype(np.float32)
        kept = strong * (diff < _TEX_AGREE * noise + _TEX_SLACK * self.band_abs)
        n_strong = cv2.GaussianBlur(strong, (0, 0), p.texture_window)
        n_kept = cv2.GaussianBlur(kept, (0, 0), p.texture_window)
        return (n_strong - n_kept) / (n_strong + _TEX_PRIOR)

    def difference(self, frame):
        """(H, W) float32 difference ``d`` of a frame from the plate."""
        p = self.params
        i = self._prep(frame)
        e = self.e
        alpha = np.einsum("ijk,ijk->ij", i, e) / self.ee
        gain = float(np.median(alpha[::4, ::4]))
        if not gain > 0:
            gain = 1.0
        resid = i - alpha[..., None] * e
        chroma = np.sqrt(np.einsum("ijk,ijk->ij", resid, resid)) / (alpha * self.norm
                                                                      + p.dark_level)
        rel = alpha / gain
        d = chroma / p.chroma_sigma
        np.maximum(d, (rel - 1.0) / p.bright_sigma, out=d)
        np.maximum(d, (p.shadow_min - rel) / p.dark_sigma, out=d)
        if p.texture_scale > 0:                      # a shadow keeps the plate's texture
            body = np.clip((self.texture_lost(i) - p.texture_loss) / 0.4 + 0.5, 0, 1)
            np.maximum(d, body * (1.0 - rel) / p.dark_sigma, out=d)
        return d


def difference(frame, plate, *, params=SegmentParams()):
    """Shadow- and flicker-tolerant difference of a frame from a background plate.

    Parameters
    ----------
    frame, plate : (H, W, 3) ndarray of uint8
        RGB images of one size.
    params : SegmentParams

    Returns
    -------
    (H, W) ndarray of float32
        ``d`` in noise units (see the module notes): about 0 on the plate and
        on its shadows, 1 at the default floor, large on the person.
    """
    plate = _check_plate(plate)
    frame = _check_frame(frame, 0, plate.shape, None)
    return _Plate(plate, params).difference(frame)


# -- cleaning -----------------------------------------------------------------
def _thresholds(d, params):
    """Hysteresis thresholds on d -> (high, low).

    High by Otsu, at least ``floor``; low ``low_ratio`` of it but never above
    ``floor``. A body seen partly against a background it stands out from
    and partly against one it barely does (legs before a blue floor, a brown
    torso before a beige wall) gives d two populations, and Otsu puts the
    high threshold between them: on the bench's pitch, at 3.2 with the torso
    at a median d of 1.3, and the low one at 1.3 cut the torso and head off
    (IoU 0.60). What would be sure body at the lowest high threshold may
    always join the body it touches.
    """
    scale = 255.0 / (8.0 * params.floor)          # d in [0, 8 floor] -> [0, 255]
    u8 = np.clip(d * scale, 0, 255).astype(np.uint8)
    otsu, _ = cv2.threshold(u8, 0, 255, cv2.THRESH_BINARY | cv2.THRESH_OTSU)
    high = max(params.floor, otsu / scale)
    return high, min(params.low_ratio * high, params.floor)


def _hysteresis(d, high, low):
    weak = (d > low).astype(np.uint8)
    n, labels = cv2.connectedComponents(weak, connectivity=8)
    if n <= 1:
        return np.zeros(d.shape, bool)
    keep = np.zeros(n, bool)
    keep[np.unique(labels[d > high])] = True
    keep[0] = False
    return keep[labels]


def _fill_small_holes(mask, max_area):
    inv = (~mask).astype(np.uint8)
    n, labels, stats, _ = cv2.connectedComponentsWithStats(inv, connectivity=4)
    if n <= 1:
        return mask
    h, w = mask.shape
    x, y, bw, bh, area = stats.T
    on_border = (x == 0) | (y == 0) | (x + bw == w) | (y + bh == h)
    fill = (area < max_area) & ~on_border
    fill[0] = False                                  # label 0 is the mask itself
    return mask | fill[labels]


def _select_components(mask, params):
    """Keep the largest component and the big-enough ones near it; [] if too small."""
    n, labels, stats, _ = cv2.connectedComponentsWithStats(mask.astype(np.uint8),
                                                           connectivity=8)
    if n <= 1:
        return np.zeros(mask.shape, bool)
    area = stats[1:, cv2.CC_STAT_AREA]
    big = int(np.argmax(area))
    if area[big] < params.min_area * mask.size:
        return np.zeros(mask.shape, bool)
    x0, y0, bw, bh = stats[1 + big, :4]
    gap = params.keep_gap * np.hypot(bw, bh)
    x, y, w, h = stats[1:, 0], stats[1:, 1], stats[1:, 2], stats[1:, 3]
    dx = np.maximum(0, np.maximum(x0 - (x + w), x - (x0 + bw)))
    dy = np.maximum(0, np.maximum(y0 - (y + h), y - (y0 + bh)))
    keep = (area >= params.keep_ratio * area[big]) & (np.hypot(dx, dy) <= gap)
    keep[big] = True
    return np.concatenate([[False], keep])[labels]


def clean_mask(mask, *, params=SegmentParams()):
    """Open, close, fill small holes and keep the person's components.

    Parameters
    ----------
    mask : (H, W) array_like of bool
    params : SegmentParams

    Returns
    -------
    (H, W) ndarray of bool
        Empty if no component reaches ``params.min_area``.
    """
    m = np.asarray(mask, dtype=np.uint8)
    m = cv2.morphologyEx(m, cv2.MORPH_OPEN, _disk(1))
    m = cv2.morphologyEx(m, cv2.MORPH_CLOSE, _disk(2)).astype(bool)
    m = _select_components(m, params)
    if m.any():
        m = _fill_small_holes(m, params.hole_area * m.sum())
    return m


def _grabcut_labels(m, d, high, low, band, limbs):
    """GrabCut's initial labels: (H, W) uint8 mask, (H, W) d -> (H, W) uint8 ``cv2.GC_*``.

    Sure foreground is ``d > high`` deep inside the mask (eroded by ``band``)
    and, if ``limbs``, also inside the parts too thin to hold that erosion
    (eroded by one pixel, the mixed edge).
    """
    gc = np.full(m.shape, cv2.GC_BGD, np.uint8)
    gc[cv2.dilate(m, _disk(band)) > 0] = cv2.GC_PR_BGD
    gc[m > 0] = cv2.GC_PR_FGD
    plate_like = (d < 0.5 * low) & (m == 0)          # plate or its shadow: never body
    gc[plate_like] = cv2.GC_BGD
    inner = cv2.erode(m, _disk(band)) > 0
    if limbs:
        thin = (m > 0) & ~(cv2.dilate(inner.astype(np.uint8), _disk(band)) > 0)
        inner |= thin & (cv2.erode(m, _disk(1)) > 0)
    gc[inner & (d > high)] = cv2.GC_FGD
    return gc


def _grabcut(frame, d, mask, high, low, params, limbs=True):
    """Refine ``mask`` with GrabCut on a crop around it."""
    ys, xs = np.nonzero(mask)
    y0, y1, x0, x1 = ys.min(), ys.max() + 1, xs.min(), xs.max() + 1
    diag = np.hypot(y1 - y0, x1 - x0)
    band = max(3, int(round(params.grabcut_band * diag)))
    pad = band + 4                                    # the band plus a ring of sure background
    h, w = mask.shape
    y0, y1 = max(0, y0 - pad), min(h, y1 + pad)
    x0, x1 = max(0, x0 - pad), min(w, x1 + pad)
    gc = _grabcut_labels(mask[y0:y1, x0:x1].astype(np.uint8), d[y0:y1, x0:x1], high, low,
                         band, limbs)
    n_fg = np.count_nonzero((gc == cv2.GC_FGD) | (gc == cv2.GC_PR_FGD))
    n_bg = gc.size - n_fg
    if n_fg < 50 or n_bg < 50 or not np.any(gc == cv2.GC_FGD):
        return mask
    bgd, fgd = np.zeros((1, 65), np.float64), np.zeros((1, 65), np.float64)
    crop = np.ascontiguousarray(frame[y0:y1, x0:x1])
    # GrabCut seeds its GMMs by k-means with OpenCV's (thread-local) RNG: reseed it per
    # frame so that a frame's mask does not depend on what ran before.
    cv2.setRNGSeed(0x5EED)
    cv2.grabCut(crop, gc, None, bgd, fgd, int(params.grabcut_iterations),
                cv2.GC_INIT_WITH_MASK)
    refined = np.zeros_like(mask)
    refined[y0:y1, x0:x1] = (gc == cv2.GC_FGD) | (gc == cv2.GC_PR_FGD)
    refined = clean_mask(refined, params=params)
    if mask_iou(refined, mask) < 0.5:                # refinement ran away: keep the coarse mask
        return mask
    return refined


def _segment_frame(plate, frame, grabcut, estimated):
    p = plate.params
    d = plate.difference(frame)
    high, low = _thresholds(d, p)
    mask = clean_mask(_hysteresis(d, high, low), params=p)
    if np.count_nonzero(d[mask] > p.sure_level) < p.sure_area * d.size:
        return np.zeros(mask.shape, bool)            # no person: noise of the empty scene
    if grabcut and p.grabcut_iterations > 0 and mask.any():
        mask = _grabcut(frame, d, mask, high, low, p, limbs=not estimated)
    return mask


def _segment_frames(args):
    """A work unit of :func:`segment_with_plate` in a worker process:
    (plate, params, [frames], grabcut, estimated) -> [their masks]."""
    plate, params, frames, grabcut, estimated = args
    model = _Plate(plate, params)
    return [_segment_frame(model, f, grabcut, estimated) for f in frames]


# frames per work unit of segment_with_plate in worker processes, and units
# read ahead per process (the frames stream: at most this many are held)
_SEGMENT_CHUNK = 8
_SEGMENT_AHEAD = 2


def _masks_in_workers(pool, plate, params, checked, grabcut, estimated):
    """segment_with_plate's masks, frame by frame in order, from work units in
    `pool`; `checked` yields the checked frames."""
    pending = collections.deque()
    ahead = _SEGMENT_AHEAD * (os.cpu_count() or 1)

    def units():
        chunk = []
        for frame in checked:
            chunk.append(frame)
            if len(chunk) == _SEGMENT_CHUNK:
                yield chunk
                chunk = []
        if chunk:
            yield chunk

    for chunk in units():
        pending.append(pool.submit(_segment_frames, (plate, params, chunk, grabcut, estimated)))
        while len(pending) >= ahead:
            yield from pending.popleft().result()
    while pending:
        yield from pending.popleft().result()


def segment_with_plate(frames, plate, *, grabcut=True, estimated=False, params=SegmentParams(),
                       progress=None, pool=None):
    """Segment the person in each frame against a clean background plate.

    Parameters
    ----------
    frames : (T', H, W, 3) uint8 ndarray or iterable of (H, W, 3) uint8
        RGB frames, e.g. a :class:`sportsreg.core.video.VideoReader` (streamed).
    plate : (H, W, 3) ndarray of uint8
        The empty scene, RGB, from the same camera.
    grabcut : bool
        Refine each mask with GrabCut (slower, better edges where the colour
        difference is weak).
    estimated : bool
        The plate was estimated from the clip (:func:`estimate_background`)
        without a prior rather than shot empty: a large difference next to
        the person may then be a remnant of the person in the plate, so
        GrabCut takes it as sure foreground only deep inside the mask, not
        along thin limbs.
    params : SegmentParams
    progress : callable, optional
        Called as ``progress(done, total)`` after each frame; ``total`` is
        None for an iterable without a length.
    pool : optional worker processes (:func:`.pipeline.worker_pool`) that
        segment the frames in units of a few, read ahead of them (the masks
        are the same: each frame is segmented on its own).

    Returns
    -------
    (T', H, W) ndarray of bool
        Empty for frames without a person (see :func:`frame_status`).

    Raises
    ------
    InputError
        A frame that is not ``(H, W, 3) uint8`` of the plate's size.
    SportsRegError
        No person in any frame.
    """
    plate = _check_plate(plate)
    source = _source(frames)
    total = len(frames) if hasattr(frames, "__len__") else None
    out = [] if total is None else np.zeros((total,) + plate.shape[:2], bool)
    n = 0
    checked = (_check_frame(frame, t, plate.shape, source) for t, frame in enumerate(frames))
    if pool is not None:
        try:  # workers that cannot start say so before a frame is read
            pool.submit(os.getpid).result()
        except BrokenProcessPool:
            warn_no_workers(stacklevel=2)
            pool = None
    if pool is None:
        model = _Plate(plate, params)   # the workers make their own
        found = (_segment_frame(model, frame, grabcut, estimated) for frame in checked)
    else:
        found = _masks_in_workers(pool, plate, params, checked, grabcut, estimated)
    for t, mask in enumerate(found):
        if total is None:
            out.append(mask)
        elif t < total:
            out[t] = mask
        else:
            raise InputError(f"more frames than the {total} stated", source=source)
        n = t + 1
        if progress is not None:
            progress(n, total)
    if n == 0:
        raise InputError("no frames to segment", source=source)
    masks = np.stack(out) if total is None else out[:n]
    if not masks.any():
        grey = plate.ndim == 3 and all(np.array_equal(plate[..., 0], plate[..., c])
                                       for c in (1, 2))
        raise SportsRegError(f"no person found in any frame of {source or 'the clip'}"
                             + (" (its background is grey: with no colour to tell the "
                                "person from it, only a large difference in brightness shows; "
                                "give masks)" if grey else ""))
    return masks


# -- a plate from a camera that moved -------------------------------------------
_SHIFT_PX = 1.0        # a plate offset by more than this is moved onto the frames
_SHIFT_MATCH = 0.1     # phase-correlation peak below this: the frame does not match
# the plate at the offset found differs from the frames by less than this fraction of
# its difference 3 px away: it is of this scene (golf 64_02's plate moved by (3, -2)
# px: 0.59, 0.79 with noise of 16 grey levels on the frames; mirrored, a scene much
# like its own: 0.91-1.00)
_MATCH_RATIO = 0.85
_MATCH_PROBE = 3.0
_MOVING_PX = 2.0       # frames apart by more than this from the median: the camera moves


def _grey(rgb):
    return cv2.cvtColor(rgb, cv2.COLOR_RGB2GRAY).astype(np.float32)


def plate_offset(frames, plate, *, samples=9):
    """Where the clip's frames sit against a background plate -> (dx, dy, offsets, picked).

    Phase correlation of the plate with up to `samples` frames spread over
    the clip: the scene fills most of each frame, so its peak is the
    camera's move between the plate and the frame (the person shifts it by
    a fraction of a pixel: 0.1-0.2 on the bench's golf frames). dx, dy is
    the median over the frames (pixels: the frame is the plate moved by
    it), or (0, 0) when no frame matches the plate; offsets (K, 2) and
    picked (K,) the frames' own, NaN where a frame does not match.
    """
    plate = _check_plate(plate)
    looked, picked, _ = _sample_frames(frames, samples)
    return _offsets(looked, plate) + (picked,)


def _offsets(looked, plate):
    window = cv2.createHanningWindow(plate.shape[1::-1], cv2.CV_32F)
    p = _grey(plate)
    offsets = np.full((len(looked), 2), np.nan)
    for k, f in enumerate(looked):
        if f.shape != plate.shape:
            continue                # named by the segmentation that follows
        # copies: OpenCV 4.11's phaseCorrelate windows its inputs in place
        (dx, dy), peak = cv2.phaseCorrelate(p.copy(), _grey(f), window)
        if peak >= _SHIFT_MATCH:
            offsets[k] = dx, dy
    found = ~np.isnan(offsets[:, 0])
    dx, dy = np.median(offsets[found], axis=0) if found.any() else (0.0, 0.0)
    return float(dx), float(dy), offsets


def _moved(img, dx, dy, **border):
    """`img` moved by (dx, dy) px, bilinear; its uncovered edge repeats it, or is
    what `border` (cv2.warpAffine's borderMode, borderValue) says."""
    move = np.float32([[1, 0, dx], [0, 1, dy]])
    return cv2.warpAffine(img, move, img.shape[1::-1], flags=cv2.INTER_LINEAR,
                          **({"borderMode": cv2.BORDER_REPLICATE} | border))


def _matches(frames, plate, dx, dy):
    """Whether the plate moved by (dx, dy) is the frames' scene: its difference
    from them (grey, each image standardised, so that a change of light does
    not count) well below that of the plate moved ``_MATCH_PROBE`` px further."""
    margin = int(np.ceil(max(abs(dx), abs(dy)) + _MATCH_PROBE)) + 2

    def z(grey):
        inner = grey[margin:-margin, margin:-margin]
        return (inner - inner.mean()) / max(float(inner.std()), 1e-6)

    looked = [z(_grey(f)) for f in frames]

    def score(ddx, ddy):
        p = z(_grey(_moved(plate, ddx, ddy)))
        return np.median([np.abs(p - f).mean() for f in looked])

    off = min(score(dx + _MATCH_PROBE, dy), score(dx, dy + _MATCH_PROBE))
    return score(dx, dy) < _MATCH_RATIO * off


def align_plate(frames, plate, *, source=None, samples=9):
    """The plate moved onto the clip's frames when the camera moved between them.

    frames : the clip (ndarray or a reader with a length: it is read once
    more); plate : (H, W, 3) uint8 -> (H, W, 3) uint8, the plate itself when
    it is within ``_SHIFT_PX`` of the frames, or when no more than half the
    frames looked at (`samples`, see :func:`plate_offset`) match it at one
    offset. The strip the move uncovers is the median of those frames. Warns
    (naming `source`) when it moves the plate, and when frames stand apart
    from the rest by more than ``_MOVING_PX`` (the camera moves during the
    clip, which the segmentation does not follow).
    """
    plate = _check_plate(plate)
    looked, picked, _ = _sample_frames(frames, samples)
    dx, dy, offsets = _offsets(looked, plate)
    name = f"{source}: " if source else ""
    found = ~np.isnan(offsets[:, 0])
    near = np.zeros(len(picked), bool)
    near[found] = np.abs(offsets[found] - (dx, dy)).max(axis=1) <= _MOVING_PX
    same = [f for f, ok in zip(looked, near) if ok]
    if 2 * len(same) <= len(picked) or not _matches(same, plate, dx, dy):
        return plate        # not this scene, or no still camera: the masks will say
    apart = found & ~near
    if apart.any():
        # a reader of part of a clip numbers its frames as the clip does
        number = getattr(frames, "frame_indices", range(len(frames)))
        listed = ", ".join(str(number[int(t)]) for t in picked[apart])
        warnings.warn(f"{name}the camera moves during the clip: frames {listed} are offset "
                      f"from the others by more than {_MOVING_PX:g} px; the segmentation "
                      "assumes a still camera", SportsRegWarning, stacklevel=3)
    if max(abs(dx), abs(dy)) <= _SHIFT_PX:
        return plate
    # said in the video's own pixels, as the camera options are, for a reader that
    # shrinks the frames (and the plate with them)
    scale = float(getattr(frames, "scale", 1.0) or 1.0)
    own = " of the video's own" if abs(scale - 1.0) > 1e-9 else ""
    warnings.warn(f"{name}the clip's frames are the background plate moved by "
                  f"({dx / scale:+.1f}, {dy / scale:+.1f}) px{own} (x right, y down; the camera "
                  "moved between them); the plate was moved to match, the strip it uncovers "
                  "taken from the frames", SportsRegWarning, stacklevel=3)
    moved = _moved(plate, dx, dy)
    covered = _moved(np.ones(plate.shape[:2], np.float32), dx, dy,
                     borderMode=cv2.BORDER_CONSTANT, borderValue=0.0)
    strip = covered < 1.0 - 1e-6
    moved[strip] = np.median(np.stack(same)[:, strip], axis=0).round().astype(np.uint8)
    return moved


# -- background from the clip -------------------------------------------------
def _spread(n, k):
    return np.unique(np.linspace(0, n - 1, min(n, k)).round().astype(int))


def _sample_frames(frames, k):
    """Up to k frames evenly spread over the clip, with their indices."""
    source = _source(frames)
    if isinstance(frames, np.ndarray) or hasattr(frames, "__len__"):
        n = len(frames)
        pick = _spread(n, k)
        if isinstance(frames, np.ndarray) or hasattr(frames, "__getitem__"):
            return [_check_frame(frames[i], i, None, source) for i in pick], pick, n
        wanted = set(pick.tolist())
        got = [_check_frame(f, t, None, source) for t, f in enumerate(frames) if t in wanted]
        return got, pick[:len(got)], n
    every = [_check_frame(f, t, None, source) for t, f in enumerate(frames)]
    pick = _spread(len(every), k)
    return [every[i] for i in pick], pick, len(every)


def _masked_median(stack, exclude):
    """Per-pixel median over frames not excluded; NaN where every frame is excluded.

    stack (K, H, W, 3) uint8, exclude (K, H, W) bool -> (H, W, 3) float32. Excluded
    values sort last (+inf), so the median of the n valid ones sits at (n - 1) // 2
    and n // 2 of the sorted column.
    """
    k, h, w, c = stack.shape
    out = np.empty((h, w, c), np.float32)
    rows = max(1, (1 << 22) // (k * w * c))          # about 16 MB of float32 at a time
    for r in range(0, h, rows):
        s = stack[:, r:r + rows].astype(np.float32)
        ex = exclude[:, r:r + rows]
        s[np.broadcast_to(ex[..., None], s.shape)] = np.inf
        s.sort(axis=0)
        n = np.maximum(k - ex.sum(axis=0), 1)[None, ..., None]   # valid counts
        shape = (1,) + s.shape[1:]
        lo = np.take_along_axis(s, np.broadcast_to((n - 1) // 2, shape), axis=0)[0]
        hi = np.take_along_axis(s, np.broadcast_to(n // 2, shape), axis=0)[0]
        med = 0.5 * (lo + hi)
        med[np.isinf(med)] = np.nan                  # no valid frame at this pixel
        out[r:r + rows] = med
    return out


def _fill_rows(plate, hole):
    """Fill the hole of a plate along its rows: (H, W, 3) uint8, (H, W) bool -> (H, W, 3) uint8.

    Each row's hole pixels are interpolated linearly between that row's known
    pixels (held constant past the last one). A person covers the same pixels
    in every frame mostly where they stand, in front of a wall-floor scene
    whose structure runs along the rows for a level camera; an isotropic
    inpainting (``cv2.inpaint``) smears the horizon there into a band, which
    then reads as body in every frame (golf 64_02 without a plate: IoU 0.941
    with Telea, 0.954 along the rows). Rows with no known pixel are left to
    ``cv2.inpaint``.
    """
    out = plate.copy()
    xs = np.arange(plate.shape[1])
    empty = np.zeros(hole.shape, bool)
    for y in np.nonzero(hole.any(axis=1))[0]:
        known = ~hole[y]
        if not known.any():
            empty[y] = True
            continue
        for c in range(plate.shape[2]):
            out[y, :, c] = np.interp(xs, xs[known], plate[y, known, c]).round()
    if empty.any():
        out = cv2.inpaint(out, empty.astype(np.uint8), 5, cv2.INPAINT_TELEA)
    return out


def estimate_background(frames, *, prior=None, method="median", samples=40, prior_margin=3):
    """A background plate from the clip itself.

    Parameters
    ----------
    frames : (T', H, W, 3) uint8 ndarray or iterable of (H, W, 3) uint8
        RGB frames. A :class:`~sportsreg.core.video.VideoReader` is read twice
        at most; a one-shot iterator is held in memory.
    prior : (T', H, W) or (H, W) array_like of bool, optional
        Where the person probably is (e.g. the projected reference posture),
        per frame or one for all. Those pixels, grown by ``prior_margin``, are
        left out of the median; a pixel covered in every sampled frame is
        filled in from its row's nearest uncovered pixels (:func:`_fill_rows`).
    method : {"median", "mog2"}
        Temporal median over ``samples`` frames spread over the clip, or
        OpenCV's MOG2 background model run over the whole clip (no prior).
    samples : int
        Number of frames for the median.
    prior_margin : int
        Pixels by which the prior is grown.

    Returns
    -------
    (H, W, 3) ndarray of uint8
        RGB plate.
    """
    if method not in ("median", "mog2"):
        raise ValueError(f"method must be 'median' or 'mog2', got {method!r}")
    if int(samples) != samples or samples < 3:
        raise ValueError(f"samples must be an integer >= 3, got {samples!r}")
    source = _source(frames)
    if method == "mog2":
        if prior is not None:
            raise ValueError("prior is only used by method='median'")
        mog = cv2.createBackgroundSubtractorMOG2(history=500, detectShadows=True)
        n = 0
        for t, f in enumerate(frames):
            mog.apply(_check_frame(f, t, None, source))
            n += 1
        if n == 0:
            raise InputError("no frames", source=source)
        return mog.getBackgroundImage()
    picked, idx, n = _sample_frames(frames, samples)
    if not picked:
        raise InputError("no frames", source=source)
    shape = picked[0].shape
    for t, f in zip(idx, picked):
        _check_frame(f, t, shape, source)
    stack = np.stack(picked)
    if prior is None:
        return np.median(stack, axis=0).round().astype(np.uint8)
    prior = np.asarray(prior, dtype=bool)
    if prior.shape == shape[:2]:
        prior = np.broadcast_to(prior, (len(idx),) + shape[:2])
    elif prior.shape == (n,) + shape[:2]:
        prior = prior[idx]
    else:
        raise ValueError(f"prior must be (H, W) or (T', H, W) = {(n,) + shape[:2]}, "
                         f"got {prior.shape}")
    if prior_margin > 0:
        k = _disk(prior_margin)
        prior = np.stack([cv2.dilate(p.astype(np.uint8), k) > 0 for p in prior])
    med = _masked_median(stack, prior)
    hole = np.isnan(med[..., 0])
    plate = np.nan_to_num(med).round().clip(0, 255).astype(np.uint8)
    if hole.all():
        raise SportsRegError(f"the prior covers the whole image in every frame of "
                             f"{source or 'the clip'}: no background to see")
    if hole.any():
        plate = _fill_rows(plate, hole)
    return plate


# -- front door -----------------------------------------------------------------
def frame_status(masks, *, segmented=False):
    """Per-frame :class:`FrameStatus` flags of a mask stack.

    Parameters
    ----------
    masks : (T', H, W) array_like of bool
    segmented : the masks are a segmentation's, whose frames covering more than
        FULL_COVER of the image found no person (given masks are checked by
        ``pipeline.check_masks`` instead, which names the polarity)

    Returns
    -------
    (T',) ndarray of uint8
        ``NO_PERSON`` for an empty mask, ``WHOLE_IMAGE`` (segmented) for one
        covering nearly all of it, ``AT_BORDER`` for a mask touching the
        outermost row or column.
    """
    m = np.asarray(masks, dtype=bool)
    if m.ndim != 3:
        raise ValueError(f"masks must be (T', H, W), got shape {m.shape}")
    status = np.zeros(m.shape[0], np.uint8)
    status[~m.any(axis=(1, 2))] |= np.uint8(FrameStatus.NO_PERSON)  # numpy 2: no int64 |= into uint8
    if segmented:
        status[m.mean(axis=(1, 2)) > FULL_COVER] |= np.uint8(FrameStatus.WHOLE_IMAGE)
    border = (m[:, 0].any(1) | m[:, -1].any(1) | m[:, :, 0].any(1) | m[:, :, -1].any(1))
    status[border] |= np.uint8(FrameStatus.AT_BORDER)
    return status


def border_frames(masks):
    """(K,) indices of the frames whose (T', H, W) mask touches the image border:
    the person may be cut off there, and the posture found is less sure."""
    return np.flatnonzero(frame_status(masks) & FrameStatus.AT_BORDER)


def describe_frames(frames, most=5):
    """Frame numbers (K,) -> "40..60, 70" (runs of consecutive frames; after `most`
    runs, how many more)."""
    f = np.unique(np.asarray(frames, dtype=int))
    if not len(f):
        return "none"
    starts = np.flatnonzero(np.diff(f, prepend=f[0] - 2) != 1)
    ends = np.append(starts[1:], len(f)) - 1
    runs = [f"{f[a]}" if a == b else f"{f[a]}..{f[b]}" for a, b in zip(starts, ends)]
    more = f", and {len(runs) - most} more runs" if len(runs) > most else ""
    return ", ".join(runs[:most]) + more


def person_frames(status, n):
    """(K,) indices of the frames with a person: all n when `status` (T',) is None."""
    if status is None:
        return np.arange(n)
    lost = FrameStatus.NO_PERSON | FrameStatus.WHOLE_IMAGE
    return np.flatnonzero((np.asarray(status) & lost) == 0)


def _frames_size(frames):
    """(w, h) of a frame stack or reader, None if unknown."""
    if isinstance(frames, np.ndarray) and frames.ndim == 4:
        return (frames.shape[2], frames.shape[1])
    return getattr(frames, "size", None)


def _given_masks(masks, frames):
    """Validate caller-supplied masks (a stack or a folder) against the frames."""
    source = None
    size = _frames_size(frames)
    if isinstance(masks, (str, os.PathLike)):
        source = str(masks)
        count = len(frames) if frames is not None and hasattr(frames, "__len__") else None
        return read_masks(masks, size=size, count=count), source
    m = np.asarray(masks)
    if m.ndim != 3:
        raise InputError(f"masks must be (T', H, W), got shape {m.shape}", source=source)
    if m.dtype != bool:
        values = np.unique(m)
        if not (set(values.tolist()) <= {0, 1} or set(values.tolist()) <= {0, 255}):
            raise InputError("masks must be bool, 0/1 or 0/255, got values "
                             f"{values[:6].tolist()}...", source=source)
        m = m > 0
    if frames is not None:
        if hasattr(frames, "__len__") and len(frames) != len(m):
            raise InputError(f"{len(m)} masks for {len(frames)} frames", source=_source(frames))
        if size is not None and tuple(size) != (m.shape[2], m.shape[1]):
            raise InputError(f"masks are {m.shape[2]}x{m.shape[1]}, frames "
                             f"{size[0]}x{size[1]}", source=_source(frames))
    return m, source


def segment(frames, *, masks=None, plate=None, prior=None, grabcut=True, method="median",
            params=SegmentParams(), progress=None, pool=None):
    """Segment the performer in a clip: given masks, else a plate, else the clip's own.

    Parameters
    ----------
    frames : (T', H, W, 3) uint8 ndarray or iterable of (H, W, 3) uint8, or None
        RGB frames (a :class:`~sportsreg.core.video.VideoReader` streams). May
        be None when ``masks`` are given.
    masks : (T', H, W) array_like or path of a mask folder, optional
        Ready-made masks (bool, 0/1 or 0/255; a folder is read with
        :func:`~sportsreg.core.video.read_masks`); they are only checked
        against the frames' count and size.
    plate : (H, W, 3) ndarray of uint8, optional
        Clean background; estimated from the clip when missing.
    prior : (T', H, W) or (H, W) array_like of bool, optional
        Where the person probably is; only used to estimate the background.
    grabcut : bool
        GrabCut refinement.
    method : {"median", "mog2"}
        Background estimation when there is no plate.
    params : SegmentParams
    progress : callable, optional
        ``progress(done, total)`` after each segmented frame.
    pool : optional worker processes for the frames (see :func:`segment_with_plate`).

    Returns
    -------
    Segmentation
        Masks, per-frame status and the plate used (None for given masks): a
        given plate offset from the frames is moved onto them first, with a
        warning (:func:`align_plate`).

    Raises
    ------
    InputError
        Masks of the wrong count, size or values; bad frames.
    SportsRegError
        No person found in any frame.
    """
    if masks is not None:
        m, source = _given_masks(masks, frames)
        if not m.any():
            where = source or _source(frames) or "the clip"
            raise SportsRegError(f"no person in any mask of {where}")
        return Segmentation(masks=m, status=frame_status(m), background=None)
    if frames is None:
        raise ValueError("segment needs frames, or masks")
    estimated = plate is None
    if not (isinstance(frames, np.ndarray) or hasattr(frames, "__len__")):
        frames = list(frames)           # a one-shot iterator: two passes need it held
    if estimated:
        plate = estimate_background(frames, prior=prior, method=method)
    else:                               # a camera bumped after the plate was shot
        plate = align_plate(frames, plate, source=_source(frames))
    # a plate from the clip with the person's likely place left out holds no
    # remnants worth guarding against: the thin limbs keep their sure seeds
    # (`sportsreg bench segmentation` without a plate: mean IoU 0.946 -> 0.951,
    # the worst frame of kick 10_02 0.75 -> 0.92, its feet no longer cut off)
    m = segment_with_plate(frames, plate, grabcut=grabcut,
                           estimated=estimated and prior is None, params=params,
                           progress=progress, pool=pool)
    return Segmentation(masks=m, status=frame_status(m, segmented=True),
                        background=np.asarray(plate))


def mask_iou(a, b):
    """Intersection over union of masks, per frame for stacks.

    Parameters
    ----------
    a, b : (..., H, W) array_like of bool
        Same shape.

    Returns
    -------
    float or (...) ndarray of float
        1.0 where both masks are empty.
    """
    a, b = np.asarray(a, dtype=bool), np.asarray(b, dtype=bool)
    if a.shape != b.shape or a.ndim < 2:
        raise ValueError(f"masks must have one (..., H, W) shape, got {a.shape} and {b.shape}")
    inter = np.logical_and(a, b).sum(axis=(-2, -1))
    union = np.logical_or(a, b).sum(axis=(-2, -1))
    iou = np.where(union > 0, inter / np.maximum(union, 1), 1.0)
    return float(iou) if iou.ndim == 0 else iou
