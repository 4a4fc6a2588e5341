"""Stage 1 (§4): the scaled orthographic camera, fitted from the first video frames.

The paper assumes a scaled orthographic camera and skips its estimation. Here
the camera's scale (pixels per metre), image offset, azimuth and elevation
(conventions of :mod:`.camera`) are fitted to the first video masks, taking
the performer to start like the reference (a golfer at address, a fighter
on guard):

1. *Static fit.* The first ``frames`` masks are merged by a per-pixel
   majority into one silhouette S'. For a grid of views (azimuth every
   ``azimuth_step`` degrees, a few elevations) the scale comes in closed form
   from the heights of S' and of the projected capsule body of the reference's
   first posture, and the offset from the centres of their bounding boxes;
   each view is scored by d_S (:func:`.silhouette.silhouette_distance`).
2. *Refinement.* The best local minima of the grid (over azimuth), and the
   mirror twin of the best one (below), are refined by a small stochastic
   local search over the free parameters, scored by d_S against S'.
3. *The segment that follows.* Hypotheses whose static scores are close are
   told apart on the following video frames: each is scored by a monotone
   DTW of the video masks against the reference's frames from C(0) = 0 under
   a speed bound, and the lowest mean d_S along the path wins. The chosen
   view is refined over the first posture and pairs matched on that path.
4. *The whole clip.* Frames spread over the whole clip are matched by the
   same DTW under the chosen view, and the view is fitted again to all of
   them: azimuth within ±30° of it, elevation over the grid's range widened
   by 10° each side, each pair placed on its own (box centre, then centroid)
   and the scale taken as the median ratio of mask to model height. One
   start posture decides steps 1-3; here every moment of the move has a
   say, so a performer who starts unlike the reference (legs wider, back
   more bent) no longer tilts the whole camera. The scale is measured by
   height rather than by d_S: over the clip d_S prefers a model 5-9 % too
   small wherever postures differ (a smaller body overlaps a mismatched one
   less), while the median height ratio at the true view is within 1-4 % on
   every bench case. For masks segmented from the video (``segmented``) the
   view's final scale leaves out the pairs whose model is topped by a thin
   part: a segmentation loses hands held above the head against the
   background, and with those pairs the scale came out 0.6-2.8 % lower on
   the golf cases (with the plate). The azimuth is the vertex of a parabola
   fitted to the profile about the best view found: the clip's mean d_S is
   flat and bumpy there, and the best grid point alone moved by up to 5°
   with the number of pairs.
5. *Stage 2's correspondence* (:func:`refit_camera`, run by
   :func:`.pipeline.fit_camera`). Step 4's coarse DTW also pairs the frames
   a performer spends outside the reference (walking off after the finish)
   with its last postures; stage 2, run under the camera of steps 1-4, matches
   every frame and flags those outside, and the view is fitted once more, as
   in step 4, to frames spread over those matched inside.

What a silhouette can and cannot tell
-------------------------------------
* *Exact:* under a scaled orthographic camera the view (θ + 180°, -φ) sees
  the body from exactly the opposite direction, so its silhouette is the exact
  left-right mirror image of the one at (θ, φ). The two are confused only when
  the silhouette is itself mirror symmetric.
* *Twin (approximate):* a body that is mirror symmetric in a vertical plane
  containing its facing direction has, at (θ, φ), the same silhouette as at
  (θ', -φ) with θ' the azimuth reflected through that plane (θ' = -θ for a
  body facing ±X, as the CMU golfer; the plane is estimated from the
  reference's first posture). Front view and back view are such twins. A
  static, nearly symmetric start (address) cannot separate them; motion that
  is not symmetric (which arm swings back, and towards which side) can, and
  that is what step 3 uses. A motion that stays symmetric (a standing jump)
  leaves the twin unresolved and the fit is flagged ``ambiguous``.
* Near a side view the twin is nearly the same camera (θ' ≈ θ), so nothing
  needs resolving but the sign of a small elevation, which changes the
  silhouette little; the elevation is the least well determined parameter.
* Scale and elevation trade against each other through the body's height
  in the image (cos φ): an elevation error of 10° near φ = 10° moves the
  scale by about 3 %.
* The scale is that of the reference's body: if the performer is taller
  than the reference by x %, the scale comes out x % higher. The body model
  must end where a body ends: core's head capsule once reached a radius past
  the CMU head's end site, 5 cm above a head's vertex, and its 6 cm thick
  toes below the Blender body's, so it stood 2.1 % taller than the Blender
  body of ``sportsreg synth`` and the scale came out 2.2-3.0 % low on every
  view of the same take; the part map now puts the head's top at the vertex
  (0.16 m above the skull base for a 1.75 m adult) and the toes at 3 cm,
  within 0.3 % of that body's height.
* d_S counts pixels, so a model thicker than the performer's silhouette also
  biases the scale low (and a thinner one high). Core's capsules have an
  adult's girths; the Blender body's limbs are about 10 % thinner (median
  skin-to-bone distance 0.068 m at the thigh, 0.047 m at the shank, against
  core's 0.075 and 0.052 m, at 1.75 m), which costs about 1 % of scale on
  every view, and on face-on views about 1 % more through an elevation
  fitted 3-4° low (with capsules 10 % thinner: -1.2 to -1.4 % instead of
  -2.8 to -3.0 % there).
* The elevation trades against the performer's posture on face-on views: a
  performer bent a little more than the reference, or standing a little
  wider, looks like a camera a little higher or lower. Across takes of the
  same golfer this moved the elevation by up to 16° (and the scale by up to
  5 %). Neither a width (elevation-free, but 10-16 % apart across takes'
  address postures) nor the silhouette's height at the fitted view (4-7 %
  high when the elevation is 10-14° off) measures the scale better than d_S
  does there.
* Steps 1-3 need the performer to start in the reference's first posture;
  step 4 needs the performer's postures over the clip to scatter about the
  reference's. A performer whose postures differ by up to 20° at every joint
  all along (the ``--deviation-deg 20`` videos of ``sportsreg synth
  --reference``) still gets azimuth errors of 8-19° on core renders of
  golf 64_01, side and face-on, three seeds (10-46° without step 4), and
  one of the six was taken from behind with or without it. One who differs
  throughout in one way (golf 64_06 against 64_01, face-on) gets an
  elevation 20-24° low from step 4 where the start alone was 8° low: give
  the camera, or at least its azimuth and elevation, in such cases.

Measured on ``sportsreg synth`` videos of golf 64_01, 64_02 and 64_03
(Workbench, 320×240, 25 fps, 70 frames, elevation 5°), references 64_01 to
64_06: azimuth error at most 2° on side and face-on views of the same
take, at most 4.5° across takes; scale error -1.4 to -2.2 % on side views of
the same take (-3.4 to +0.1 % across takes), -2.4 to -3.2 % face-on (-4.7 to
+2.5 % across takes); on oblique views (30°, 60°, 135°, 200°) azimuth error at
most 1.4° and scale error -1.0 to -2.2 % on the same take, at most 11.5° and
-3.0 % across takes. About 2-5 s an estimate on the shared 2-core machine
before step 4, which adds about 1.5 s (24 pairs, about 85 views scored; 4 s
before the pairs were scored in boxes and drawn together,
:func:`.silhouette.render_crops`).

On the bench's cases (``sportsreg bench camera``, Blender renders, steps 1-5;
the README has the figures) the azimuth comes within 5° and the scale within
3 % on most cases that face as the reference does. The misses are within
about 2° or 2 % of the targets: kick 10_02's azimuth (and, from segmented
masks, the pitch's), and the scale of the deviated pitch and Taichi-length
cases (lower still from segmented masks). They move by that much with how
stage 2 pairs the frames. The 59-joint retarget (another skeleton,
turned 110°) is outside its assumptions.
"""

import os
import warnings
from concurrent.futures.process import BrokenProcessPool
from dataclasses import dataclass, field

import numpy as np

from .body import Body
from .camera import Camera
from .checks import number, whole_number
from .errors import InputError, SportsRegError, SportsRegWarning, warn_no_workers
from .motion import Motion
from .silhouette import (Observation, capsule_distance, crop_distance, observation_distance,
                         project_capsules,
                         render_crops, render_mask)

__all__ = ["CameraHypothesis", "CameraFit", "estimate_camera", "refit_camera", "twin_azimuth",
           "monotone_path", "turned_fit", "ELEVATION_LIMITS"]

_ELEVATIONS = (-10.0, 0.0, 10.0, 20.0, 30.0)
_MIN_PIXELS = 20          # fewer foreground pixels than this is "no person"
ELEVATION_LIMITS = (-60.0, 80.0)  # degrees: the views stage 1 fits (and a user may fix)


@dataclass(frozen=True)
class CameraHypothesis:
    """One view tried by :func:`estimate_camera`.

    Attributes
    ----------
    camera : Camera
    score : float, d_S of the reference's first posture against the merged
        first masks (the static fit).
    follow_score : float, mean d_S along the best DTW path over the
        following frames (NaN when the hypothesis was not a contender).
    origin : str, how it was found: ``"grid"`` (a local minimum of the grid)
        or ``"twin"`` (the mirror twin of the best grid view).
    """

    camera: Camera
    score: float
    follow_score: float = float("nan")
    origin: str = "grid"


@dataclass(frozen=True)
class CameraFit:
    """Result of :func:`estimate_camera`.

    Attributes
    ----------
    camera : Camera, the chosen camera.
    score : float, its static d_S (first posture against the merged first masks).
    follow_score : float, its mean d_S over the following frames (NaN if the
        following frames were not needed or not available).
    alternatives : tuple of CameraHypothesis, every refined hypothesis, the
        chosen one first, then by the score that decided.
    ambiguous : bool, True when a hypothesis with a clearly different view
        (azimuth or elevation) scores within ``margin`` of the chosen one.
    fixed : tuple of str, the parameters the user fixed.
    """

    camera: Camera
    score: float
    follow_score: float
    alternatives: tuple
    ambiguous: bool
    fixed: tuple = field(default=())

    def __post_init__(self):
        if not isinstance(self.camera, Camera):
            raise ValueError(f"camera must be a Camera, got {type(self.camera).__name__}")
        object.__setattr__(self, "alternatives", tuple(self.alternatives))
        object.__setattr__(self, "fixed", tuple(self.fixed))


# --------------------------------------------------------------------------
# input checks

def _finite(name, value, *, positive=False):
    return number(name, value, above=0.0 if positive else None)


def _whole(name, value, minimum):
    if not isinstance(value, (int, np.integer)) or isinstance(value, (bool, np.bool_)):
        raise InputError(f"{name} must be a whole number, got {value!r}")
    return whole_number(name, value, minimum)


def _overrides(azimuth, elevation, scale, offset):
    """The user's fixed camera values, checked -> dict of the given ones."""
    fixed = {}
    if azimuth is not None:
        fixed["azimuth"] = _finite("azimuth", azimuth)
    if elevation is not None:
        fixed["elevation"] = _finite("elevation", elevation)
        if not ELEVATION_LIMITS[0] <= fixed["elevation"] <= ELEVATION_LIMITS[1]:
            raise InputError(f"elevation must be within {ELEVATION_LIMITS} degrees, "
                             f"got {elevation!r}")
    if scale is not None:
        fixed["scale"] = _finite("scale", scale, positive=True)
    if offset is not None:
        off = np.asarray(offset, dtype=float) if np.ndim(offset) == 1 else None
        if off is None or off.shape != (2,) or not np.all(np.isfinite(off)):
            raise InputError(f"offset must be two finite numbers (x, y), got {offset!r}")
        fixed["offset"] = (float(off[0]), float(off[1]))
    return fixed


def _elevations(elevations):
    elevations = np.atleast_1d(np.asarray(elevations, dtype=float))
    if elevations.ndim != 1 or not len(elevations) or not np.all(np.isfinite(elevations)):
        raise InputError(f"elevations must be a non-empty list of finite degrees, "
                         f"got {elevations!r}")
    return elevations


def _check_masks(masks):
    """(T', H, W) bool, bool-like or numeric (person > 0.5) -> (T', H, W) bool."""
    try:
        m = np.asarray(masks)
    except (TypeError, ValueError) as e:
        raise InputError(f"masks must be a (T', H, W) array: {e}") from None
    if m.ndim != 3:
        raise InputError(f"masks must be a (T', H, W) array, got shape {m.shape}")
    if m.shape[0] < 1 or m.shape[1] < 8 or m.shape[2] < 8:
        raise InputError(f"masks must hold at least one 8x8 frame, got shape {m.shape}")
    if m.dtype == bool:
        return m
    if not np.issubdtype(m.dtype, np.number):
        raise InputError(f"masks must be boolean or numeric, got dtype {m.dtype}")
    if np.issubdtype(m.dtype, np.floating) or np.issubdtype(m.dtype, np.complexfloating):
        bad = ~np.isfinite(m)
        if bad.any():
            t = int(np.argwhere(bad)[0][0])
            raise InputError(f"masks: frame {t} holds NaN or infinite values")
    return np.real(m) > 0.5


def _check_reference(reference):
    if not isinstance(reference, Motion):
        raise InputError(f"reference must be a Motion, got {type(reference).__name__}")
    if reference.n_frames < 1:
        raise InputError("reference has no frames", source=reference.source or None)
    return reference


# --------------------------------------------------------------------------
# geometry

def twin_azimuth(azimuth, facing):
    """The azimuth that sees a mirror-symmetric body as `azimuth` does.

    Parameters
    ----------
    azimuth : float or ndarray, degrees.
    facing : float, the body's facing direction in the ground plane, degrees
        from +X towards +Y (0 for a body facing +X).

    Returns
    -------
    float or ndarray, degrees in [-180, 180): reflect the camera through the
    vertical plane of the facing direction. With the elevation negated it
    gives the twin view of the module notes.
    """
    # the reflection maps the image axes (right, up) of view (θ, φ) onto those
    # of view (-θ - 2·facing, -φ), which looks from the other side of the plane
    return _wrap(-np.asarray(azimuth, dtype=float) - 2.0 * facing)


def _wrap(a):
    return (np.asarray(a, dtype=float) + 180.0) % 360.0 - 180.0


def _facing(positions, skeleton):
    """Ground-plane facing of a posture, degrees from +X (0 when unknown).

    The body's left-right axis is the sum of the hip line and the shoulder
    line (left minus right joint, whichever pairs the skeleton names); the
    facing direction is perpendicular to it. Only the vertical plane through
    it matters here, so its sign is immaterial.
    """
    names = [n.lower() for n in skeleton.names]

    def pick(*keys):
        for k, n in enumerate(names):
            if all(key in n for key in keys) and "hand" not in n and "fore" not in n:
                return k
        return None
    lr = np.zeros(2)
    for a, b in ((pick("left", "upleg"), pick("right", "upleg")),
                 (pick("left", "arm"), pick("right", "arm"))):
        if a is not None and b is not None:
            d = positions[a, :2] - positions[b, :2]
            lr += d / max(np.linalg.norm(d), 1e-9)
    if np.linalg.norm(lr) < 1e-6:
        return 0.0
    return float(np.degrees(np.arctan2(-lr[0], lr[1])))   # lr turned by -90°


def _extent(ends, radius):
    """(C, 2, 2) ends, (C,) radii -> (lo (2,), hi (2,)) bounding box of the capsules."""
    r = np.asarray(radius, dtype=float)[:, None, None]
    return (ends - r).reshape(-1, 2).min(0), (ends + r).reshape(-1, 2).max(0)


def _mask_box(mask):
    ys, xs = np.nonzero(mask)
    return np.array([xs.min(), ys.min()], float), np.array([xs.max(), ys.max()], float)


class _Window:
    """The part of the image that scoring looks at: the person's box with a margin.

    Renders and d_S are computed inside it only (pixels outside are ignored),
    which is several times faster than the whole frame for a person that fills
    a fraction of it.
    """

    def __init__(self, masks, size, *, margin=0.3):
        lo, hi = _mask_box(np.any(masks, axis=0))
        pad = margin * max(hi[1] - lo[1], hi[0] - lo[0]) + 4.0
        w, h = size
        self.x0, self.y0 = int(max(lo[0] - pad, 0)), int(max(lo[1] - pad, 0))
        self.x1, self.y1 = int(min(hi[0] + pad, w - 1)), int(min(hi[1] + pad, h - 1))
        self.shift = np.array([self.x0, self.y0], dtype=float)
        self.size = (self.x1 - self.x0 + 1, self.y1 - self.y0 + 1)

    def observe(self, mask):
        return Observation.from_mask(mask[self.y0:self.y1 + 1, self.x0:self.x1 + 1])

    def render(self, ends, radius):
        """Capsules (C, 2, 2) px, (C,) px -> the model's Observation in the window."""
        return Observation.from_mask(render_mask(ends - self.shift, radius, self.size))


class _Problem:
    """Postures paired with observed silhouettes, and the user's fixed values.

    Parameter vector: [azimuth, elevation, log scale, anchor x, anchor y],
    the anchor being the image position of the first posture's root (so that
    turning or scaling the camera does not move the body off the mask).
    """

    def __init__(self, body, anchor, window, size, fixed, box):
        self.body, self.anchor, self.window, self.size = body, anchor, window, size
        self.fixed = fixed                    # name -> value
        self.box = box                        # the static mask's bounding box
        self.pairs = []                       # (G (J,3,3), X (J,3), Observation)
        self.evaluations = 0

    def camera(self, p):
        az = self.fixed.get("azimuth", p[0])
        el = float(np.clip(self.fixed.get("elevation", p[1]), *ELEVATION_LIMITS))
        s = self.fixed.get("scale", float(np.exp(p[2])))
        if "offset" in self.fixed:
            off = self.fixed["offset"]
        else:
            m = Camera(az, el, s, (0.0, 0.0), self.size).matrix
            off = (p[3], p[4]) - m @ self.anchor
        return Camera(float(_wrap(az)), el, s, tuple(off), self.size)

    def params(self, camera):
        """The (5,) parameters of a Camera (the inverse of :meth:`camera`)."""
        anchor = camera.matrix @ self.anchor + np.asarray(camera.offset)
        return np.array([camera.azimuth, camera.elevation, np.log(camera.scale), *anchor])

    def initial(self, az, el):
        """Closed-form log scale and anchor position for a view -> (5,) parameters.

        The scale makes the first posture's projected height equal the static
        mask's; the anchor puts the centres of their bounding boxes together.
        """
        g, x, _ = self.pairs[0]
        unit = Camera(az, el, 1.0, (0.0, 0.0), self.size)
        ends, radius = project_capsules(self.body, g, x, unit)
        lo, hi = _extent(ends, radius)
        mlo, mhi = self.box
        s = self.fixed.get("scale")
        if s is None:
            s = (mhi[1] - mlo[1] + 1.0) / max(hi[1] - lo[1], 1e-6)
        a0 = unit.matrix @ self.anchor                     # anchor at unit scale
        if "offset" in self.fixed:
            anchor_img = np.asarray(self.fixed["offset"]) + s * a0
        else:
            anchor_img = (mlo + mhi) / 2.0 - s * ((lo + hi) / 2.0 - a0)
        return np.array([az, el, np.log(s), anchor_img[0], anchor_img[1]])

    def score(self, p):
        """Mean d_S over the pairs for parameters p (5,) -> float."""
        self.evaluations += 1
        cam = self.camera(p)
        total = 0.0
        for g, x, obs in self.pairs:
            ends, radius = project_capsules(self.body, g, x, cam)
            total += capsule_distance(ends - self.window.shift, radius, obs)
        return total / len(self.pairs)


def _grid(problem, azs, els):
    """Step 1's grid -> ((A, E) d_S, (A, E, 5) parameters), each view in closed form."""
    grid = np.empty((len(azs), len(els)))
    params = np.empty((len(azs), len(els), 5))
    for a, az in enumerate(azs):
        for e, el in enumerate(els):
            params[a, e] = problem.initial(az, el)
            grid[a, e] = problem.score(params[a, e])
    return grid, params


def _static_mask(first):
    """(F, H, W) bool first masks -> (H, W) bool, their per-pixel majority
    (the first with a person when the majority is too small)."""
    present = first.reshape(len(first), -1).sum(1) >= _MIN_PIXELS
    if not present.any():
        raise SportsRegError(f"no person in the first {len(first)} masks "
                             f"(fewer than {_MIN_PIXELS} foreground pixels each)")
    static = first[present].mean(0) >= 0.5
    return static if static.sum() >= _MIN_PIXELS else first[present][0]


def turned_fit(masks, reference, *, body=None, frames=5, azimuth=None, elevation=None,
               elevations=_ELEVATIONS, max_height=200):
    """How well the first masks fit the reference's first posture as they are
    and turned by 180° -> (d_S as given, d_S turned), each the best of step 1's grid.

    A clip shot upside down (a phone's rotation metadata of 180° lost, or a
    camera hung so) keeps the world's vertical, so no view of the scaled
    orthographic camera explains it: its best view scores worse than that of
    the same masks turned the right way up. On the bench's 13 cases the
    turned masks score 1.14-4.70 times worse than the given ones with the
    elevation free, 1.09-4.88 with the true one (the least where the clip
    starts 3.4 s into the reference, then where the performer deviates from
    it by ±20° at every joint). Mid-move starting postures can fit better
    turned: the first masks must show the reference's first posture.

    masks : (T', H, W) bool; reference : Motion; body : Body, optional;
    frames : first masks merged, as in :func:`estimate_camera`; azimuth,
    elevation : degrees, the view when known (each fixes its axis of the
    grid); elevations : the grid's elevations (degrees); max_height : as in
    :func:`estimate_camera`.
    """
    m = _check_masks(masks)
    reference = _check_reference(reference)
    body = body or Body.from_skeleton(reference.skeleton)
    static = _static_mask(m[:_whole("frames", frames, 1)])
    lo, hi = _mask_box(static)
    factor = max(1, int(np.ceil((hi[1] - lo[1] + 1) / _whole("max_height", max_height, 16))))
    if factor > 1:
        static = _shrink(static[None], factor)[0]
    size = (static.shape[1], static.shape[0])
    g, x = reference.skeleton.forward_kinematics(reference.rotations[0], reference.root[0])
    azs = [float(azimuth)] if azimuth is not None else list(np.arange(-180.0, 180.0, 10.0))
    els = [float(elevation)] if elevation is not None else list(elevations)
    best = []
    for mask in (static, static[::-1, ::-1]):
        window = _Window(mask[None], size)
        problem = _Problem(body, x[0], window, size, {}, _mask_box(mask))
        problem.pairs = [(g, x, window.observe(mask))]
        best.append(float(_grid(problem, azs, els)[0].min()))
    return best[0], best[1]


def _free_mask(fixed):
    """(5,) bool: which parameters the local search may move."""
    free = np.ones(5, dtype=bool)
    free[0] = "azimuth" not in fixed
    free[1] = "elevation" not in fixed
    free[2] = "scale" not in fixed
    free[3:] = "offset" not in fixed
    return free


def _local_search(problem, p, score, *, rng, rounds=8, samples=12, shrink=0.65, spread=1.0):
    """Stochastic local search around p: Gaussian steps that shrink after a round
    without improvement. Returns the best (5,) parameters and their score.
    """
    free = _free_mask(problem.fixed)
    if not free.any():
        return p, score
    height = problem.box[1][1] - problem.box[0][1] + 1.0
    sigma = spread * np.array([6.0, 6.0, 0.04, 0.02 * height, 0.02 * height]) * free
    best, best_score = np.array(p, dtype=float), score
    for _ in range(rounds):
        improved = False
        for step in rng.normal(size=(samples, 5)) * sigma:
            q = best + step
            q[1] = np.clip(q[1], *ELEVATION_LIMITS)
            s = problem.score(q)
            if s < best_score:
                best, best_score, improved = q, s, True
        if not improved:
            sigma = sigma * shrink
    return best, best_score


def _polish_scale(problem, p, *, span=0.05, steps=11):
    """The log scale of p set to the vertex of a parabola fitted to d_S around it.

    d_S is flat over about a pixel of body height (it counts pixels), so the
    random search leaves the scale anywhere on a ±1 % plateau; the vertex of
    a least-squares parabola over ±`span` is the middle of it.
    """
    if "scale" in problem.fixed:
        return p
    u = np.linspace(-span, span, steps)
    d = np.array([problem.score(p + [0.0, 0.0, v, 0.0, 0.0]) for v in u])
    a, b, _ = np.polyfit(u, d, 2)
    if a <= 0:
        return p + [0.0, 0.0, u[int(np.argmin(d))], 0.0, 0.0]
    return p + [0.0, 0.0, float(np.clip(-b / (2 * a), -span, span)), 0.0, 0.0]


# --------------------------------------------------------------------------
# the segment that follows

class _Segment:
    """Video samples of the following frames and the reference frames they may match.

    Video samples spread over the first ``seconds`` of the clip are matched
    to reference frames by a DTW that starts at C(0) = 0, never goes back,
    and advances at most ``max_speed`` reference seconds per video second.
    """

    def __init__(self, masks, reference, window, *, fps, samples=None, seconds=None,
                 max_speed, frames=None):
        # either the first `seconds` of (T', H, W) masks in `samples` frames, or
        # given (M,) video `frames` with masks the (M, H, W) stack of just those
        if frames is None:
            last = min(masks.shape[0] - 1, int(round(seconds * fps)))
            frames = np.unique(np.round(np.linspace(0, last, samples)).astype(int))
            masks = masks[frames]
        present = masks.reshape(len(frames), -1).sum(1) >= _MIN_PIXELS
        self.vi, masks = np.asarray(frames)[present], masks[present]
        r_last = min(reference.n_frames - 1,
                     int(np.ceil(max_speed * self.vi[-1] / fps * reference.fps))
                     if len(self.vi) else 0)
        self.ri = np.unique(np.round(np.linspace(0, r_last, 2 * len(self.vi))).astype(int))
        self.obs = [window.observe(mk) for mk in masks]
        self.g, self.x = reference.skeleton.forward_kinematics(
            reference.rotations[self.ri], reference.root[self.ri])
        self.times = self.ri / reference.fps
        step = self.times[1] - self.times[0] if len(self.ri) > 1 else 0.0
        self.reach = max_speed * np.diff(self.vi) / fps + 0.5 * step

    @property
    def usable(self):
        return len(self.vi) >= 2 and len(self.ri) >= 2

    def match(self, camera, body, window):
        """-> (mean d_S along the best path, (M,) reference sample of each video sample)."""
        cost = np.empty((len(self.vi), len(self.ri)))
        for j in range(len(self.ri)):
            ends, radius = project_capsules(body, self.g[j], self.x[j], camera)
            model = window.render(ends, radius)
            for i, o in enumerate(self.obs):
                cost[i, j] = observation_distance(model, o)
        total, path = monotone_path(cost, self.times, self.reach)
        return total / len(self.vi), path


def monotone_path(cost, times, reach):
    """Cheapest path through a cost matrix that starts at column 0 and never goes back.

    Parameters
    ----------
    cost : (M, N) float, rows are video samples, columns reference samples.
    times : (N,) float, increasing times of the columns.
    reach : (M-1,) float, the most the path may advance (in ``times`` units)
        from row i to row i + 1; it may always stay.

    Returns
    -------
    total : float, the sum of the costs on the path.
    path : (M,) intp, the column of each row; ``path[0] == 0``.
    """
    cost = np.asarray(cost, dtype=float)
    times = np.asarray(times, dtype=float)
    m, n = cost.shape
    acc = np.full(n, np.inf)
    acc[0] = cost[0, 0]
    back = np.zeros((m, n), dtype=np.intp)
    for i in range(1, m):
        lo = np.searchsorted(times, times - reach[i - 1] - 1e-9, side="left")
        nxt = np.full(n, np.inf)
        for j in range(n):
            k = lo[j] + int(np.argmin(acc[lo[j]:j + 1]))
            back[i, j] = k
            nxt[j] = cost[i, j] + acc[k]
        acc = nxt
    path = np.empty(m, dtype=np.intp)
    path[-1] = int(np.argmin(acc))
    for i in range(m - 1, 0, -1):
        path[i - 1] = back[i, path[i]]
    return float(acc[path[-1]]), path


# --------------------------------------------------------------------------
# the whole clip

# a capsule at least this share of the thickest one's radius is thick (pelvis,
# torso, head, thighs; not the arms, shanks or feet); the clip's scale is read
# from at least this many pairs topped by a thick capsule when there are as many
_THICK_TOP = 0.5
_MIN_THICK_TOPS = 6


class _Clip:
    """Matched (video, reference) pairs spread over the whole clip, scored under a view.

    Each pair is placed on its own: the model's bounding box centre onto the
    mask's, then its centroid onto the mask's (a performer need not stand
    where the reference's root is, nor stay there). The scale of a view is
    the median over the pairs of the ratio of the mask's height to the
    projected model's, from pairs whose mask keeps clear of the image border.
    """

    def __init__(self, g, x, obs, body, window, size):
        # (M, J, 3, 3), (M, J, 3) the reference posture of each pair; (M,) Observations
        self.body, self.window, self.size = body, window, size
        self.g, self.x, self.obs = g, x, obs
        # per pair, in window pixels: the mask's box centre and centroid; its
        # height; whether it keeps clear of the image border (in image pixels)
        self.centre, self.centroid, self.height, clear = [], [], [], []
        for o in self.obs:
            lo, hi = _mask_box(o.mask)
            ys, xs = np.nonzero(o.mask)
            self.centre.append((lo + hi) / 2.0)
            self.centroid.append(np.array([xs.mean(), ys.mean()]))
            self.height.append(hi[1] - lo[1] + 1.0)
            lo, hi = lo + window.shift, hi + window.shift
            clear.append(lo.min() > 0 and hi[0] < size[0] - 1 and hi[1] < size[1] - 1)
        self.clear = np.array(clear)
        self.thick = body.cap_radius >= _THICK_TOP * body.cap_radius.max()    # (C,) capsules

    def _projected(self, az, el, scale):
        cam = Camera(az, el, scale, (0.0, 0.0), self.size)
        return [project_capsules(self.body, g, x, cam) for g, x in zip(self.g, self.x)]

    def scale(self, az, el, *, thick_tops=False):
        """Median height ratio at view (az, el) -> pixels per metre (needs a clear pair).

        With `thick_tops`, pairs whose model is topped by a thin part (hands
        above the head at the top of a swing) count only when fewer than
        `_MIN_THICK_TOPS` are topped by a thick one: a segmentation loses a
        1-2 px wide hand against the background far more often than a head,
        and its silhouette then ends lower than the model's.
        """
        ratio, on_thick = [], []
        for (ends, radius), height, ok in zip(self._projected(az, el, 1.0), self.height,
                                              self.clear):
            if ok:
                lo, hi = _extent(ends, radius)
                ratio.append(height / max(hi[1] - lo[1], 1e-6))
                if thick_tops:
                    on_thick.append(self.thick[np.argmin(ends[:, :, 1].min(1) - radius)])
        ratio = np.array(ratio)
        if thick_tops and sum(on_thick) >= _MIN_THICK_TOPS:
            ratio = ratio[np.array(on_thick)]
        return float(np.median(ratio))

    def score(self, az, el, scale):
        """-> (mean d_S over the pairs, (2,) median image offset of the world origin)."""
        projected = self._projected(az, el, scale)
        ends = np.array([e for e, _ in projected])                     # (M, C, 2, 2)
        radius = projected[0][1]
        shift = []
        for (e, r), centre in zip(projected, self.centre):
            lo, hi = _extent(e, r)
            shift.append(centre - (lo + hi) / 2.0)
        shift = np.array(shift)
        size = self.window.size
        for i, (crop, (x0, y0, _, _)) in enumerate(render_crops(ends + shift[:, None, None],
                                                                radius, size)):
            ys, xs = np.nonzero(crop)
            if len(xs):
                shift[i] = shift[i] + self.centroid[i] - ((xs + x0).mean(), (ys + y0).mean())
        total = 0.0
        for (crop, box), obs in zip(render_crops(ends + shift[:, None, None], radius, size),
                                    self.obs):
            total += crop_distance(crop, box, obs)
        return total / len(self.obs), np.median(shift + self.window.shift, axis=0)


def _view(clip, scale, az, el):
    """One view of :func:`_clip_view`'s search -> (mean d_S, az, el, scale, offset)."""
    el = float(np.clip(el, *ELEVATION_LIMITS))
    s = scale or clip.scale(az, el)
    d, off = clip.score(az, el, s)
    return d, az, el, s, off


def _views(args):
    """A work unit of :func:`_clip_view` in a worker process: (clip, scale,
    [(az, el)]) -> [its views], in order."""
    clip, scale, pairs = args
    return [_view(clip, scale, az, el) for az, el in pairs]


def _clip_view(clip, camera, fixed, elevations, *, span=30.0, step=10.0, segmented=False,
               pool=None):
    """The view that fits the whole clip best, searched about `camera` -> Camera or None.

    A grid of azimuths within ±`span` of the camera's and of elevations over
    `elevations` widened by a step each side, then a pattern search that
    halves its step three times, then the vertex of a parabola fitted to the
    azimuth profile within a step either side; the scale is the clip's height
    ratio at each view (or the user's), the offset the pairs' median placement
    (or the user's); for `segmented` masks the view's final scale leaves out
    the pairs topped by a thin part (:meth:`_Clip.scale`). None when no pair
    keeps clear of the image border and the scale is not fixed.

    pool : worker processes (:func:`.pipeline.worker_pool`) that score each
    batch of views (the grid, each round of the pattern search, the profile)
    between them, the clip sent once per process and batch; the views and
    the one chosen are the same as in this process.
    """
    if "scale" not in fixed and not clip.clear.any():
        return None
    scale = fixed.get("scale")

    def view(az, el):
        return _view(clip, scale, az, el)

    def views(pairs):  # -> [view(az, el)] in order
        units = min(len(pairs), os.cpu_count() or 1) if pool is not None else 1
        if units < 2:
            return [view(az, el) for az, el in pairs]
        cut = np.linspace(0, len(pairs), units + 1).astype(int)
        jobs = [(clip, scale, pairs[a:b]) for a, b in zip(cut[:-1], cut[1:])]
        try:
            return [v for done in pool.map(_views, jobs) for v in done]
        except BrokenProcessPool:
            warn_no_workers(stacklevel=4)
            return [view(az, el) for az, el in pairs]

    def first_best(found):  # the first of the least d_S, as min() over them in turn
        return min(found, key=lambda v: v[0])

    azs = ([fixed["azimuth"]] if "azimuth" in fixed
           else list(camera.azimuth + np.arange(-span, span + 1e-9, step)))
    els = ([fixed["elevation"]] if "elevation" in fixed
           else list(np.arange(min(elevations) - step, max(elevations) + step + 1e-9, step)))
    best = first_best(views([(a, e) for a in azs for e in els]))
    h = step / 2.0
    for _ in range(3):
        moves_a = (0.0,) if "azimuth" in fixed else (-h, 0.0, h)
        moves_e = (0.0,) if "elevation" in fixed else (-h, 0.0, h)
        centre = best
        moves = [(centre[1] + sa, centre[2] + se) for sa in moves_a for se in moves_e
                 if sa or se]
        best = first_best([best] + views(moves))
        h /= 2.0
    if "azimuth" not in fixed:
        # the clip's mean d_S is flat and bumpy in azimuth near its minimum (a
        # few degrees either way score within noise of each other, and which
        # grid point wins moved by up to 5° with the number of pairs): the
        # vertex of a parabola fitted to the profile about the pattern
        # search's best is the steadier answer
        offsets = np.arange(-step, step + 1e-9, step / 4)
        found = iter(views([(best[1] + o, best[2]) for o in offsets if o != 0]))
        profile = [best[0] if o == 0 else next(found)[0] for o in offsets]
        a, b, _ = np.polyfit(offsets, profile, 2)
        o = (float(np.clip(-b / (2 * a), offsets[0], offsets[-1])) if a > 0
             else float(offsets[int(np.argmin(profile))]))
        best = view(best[1] + o, best[2])
    _, az, el, s, off = best
    if segmented and "scale" not in fixed:
        # the view is searched with every pair's height (the thin-topped pairs
        # left out moved the azimuth by up to 9°); only its scale leaves them out
        s = clip.scale(az, el, thick_tops=True)
        off = clip.score(az, el, s)[1]
    off = fixed.get("offset", tuple(off))
    return Camera(float(_wrap(az)), el, s, tuple(off), camera.size)


# --------------------------------------------------------------------------

def _shrink(masks, k):
    """(T, H, W) bool -> (T, ceil(H/k), ceil(W/k)) bool: k x k blocks, majority.

    Block (i, j) covers full pixels k·i .. k·i + k - 1, so a full-image x is
    k·x_small + (k - 1)/2 (:func:`_enlarged`).
    """
    t, h, w = masks.shape
    hh, ww = -(-h // k), -(-w // k)
    pad = np.zeros((t, hh * k, ww * k), dtype=np.float32)
    pad[:, :h, :w] = masks
    return pad.reshape(t, hh, k, ww, k).mean(axis=(2, 4)) >= 0.5


def _shrunk(values, k):
    """Camera values (a dict with any of scale, offset) for images shrunk by k."""
    out = dict(values)
    if "scale" in out:
        out["scale"] = out["scale"] / k
    if "offset" in out:
        out["offset"] = tuple((np.asarray(out["offset"], dtype=float) - (k - 1) / 2.0) / k)
    return out


def _enlarged(camera, k, size, user):
    """A camera fitted in images shrunk by k, for the full (W, H) `size`.

    Values the user fixed are put back exactly as given.
    """
    if k == 1:
        return camera
    scale = user.get("scale", camera.scale * k)
    offset = user.get("offset", tuple(np.asarray(camera.offset) * k + (k - 1) / 2.0))
    return Camera(camera.azimuth, camera.elevation, scale, offset, size)


def _different_view(a, b):
    return (abs(_wrap(a.azimuth - b.azimuth)) > 20.0
            or abs(a.elevation - b.elevation) > 15.0)


def estimate_camera(masks, reference, *, body=None, frames=5, azimuth=None, elevation=None,
                    scale=None, offset=None, fps=None, azimuth_step=10.0,
                    elevations=_ELEVATIONS, candidates=3, contender_ratio=1.3,
                    follow_samples=16, follow_seconds=3.0, max_speed=2.5, pairs=6, margin=0.05,
                    clip_samples=24, max_height=200, segmented=False, rng=None, pool=None):
    """Fit the scaled orthographic camera of a video to a reference motion (§4 stage 1).

    Parameters
    ----------
    masks : (T', H, W) bool (or numeric, person > 0.5) ndarray
        The video's silhouettes. The first ``frames`` are taken to show the
        performer in the reference's first posture; the frames after them
        (up to ``follow_seconds``) resolve mirror ambiguities.
    reference : Motion
        The expert's motion; its frame 0 is the posture of the first masks.
    body : Body, optional
        Capsule body over the reference's skeleton (default
        ``Body.from_skeleton(reference.skeleton)``).
    frames : int, >= 1
        How many first masks are merged (per-pixel majority) for the static fit.
    azimuth, elevation : float, optional
        Degrees; when given, fixed (the user's override).
    scale : float, optional
        Pixels per metre; when given, fixed.
    offset : (2,) float, optional
        Image position of the world origin, pixels; when given, fixed.
    fps : float, optional
        The video's frame rate; the following frames are matched under a
        speed bound (``max_speed`` times the reference's tempo), which is
        what keeps a mirrored backswing from matching the follow-through.
        Without it the clip is taken to span the whole reference (stage 2's
        default, C(L') = L); pass it whenever it is known.
    azimuth_step : float
        Grid step of the static fit, degrees.
    elevations : sequence of float
        Grid elevations of the static fit, degrees.
    candidates : int, >= 1
        Grid local minima refined (the best view's twin is added).
    contender_ratio : float, >= 1
        Hypotheses whose static score is within this factor of the best are
        scored over the following frames.
    follow_samples : int, >= 2
        Video frames sampled from the following segment.
    follow_seconds : float
        Length of the following segment, seconds (with ``fps``).
    max_speed : float
        Fastest performer tempo relative to the reference's, for the match.
    pairs : int, >= 1
        Matched (video, reference) frame pairs added to the first posture
        for the final refinement of the chosen view.
    margin : float
        Relative score difference under which two different views are
        reported ``ambiguous``.
    clip_samples : int, >= 0
        Video frames spread over the whole clip to which the chosen view is
        finally fitted (0: fit to the first frames and the segment only).
    max_height : int, >= 16
        A person taller than this (pixels, in the first masks) is fitted in
        masks shrunk by a whole factor, for speed; the camera is returned
        for the full image.
    segmented : bool
        The masks were segmented from the video rather than given: step 4's
        scale then leaves out the pairs whose model is topped by a thin part
        (hands above the head), which a segmentation loses against the
        background and so measures short.
    rng : None, int or numpy.random.Generator
        For the local search.
    pool : optional worker processes (:func:`.pipeline.worker_pool`) that
        step 4 scores its views in; the result does not depend on it.

    Returns
    -------
    CameraFit

    Raises
    ------
    InputError
        Bad masks (shape, NaN), reference, body or overrides.
    SportsRegError
        No person in the first ``frames`` masks.

    Warns
    -----
    SportsRegWarning
        The person touches the image border in the first masks.
    """
    m = _check_masks(masks)
    reference = _check_reference(reference)
    frames = _whole("frames", frames, 1)
    candidates = _whole("candidates", candidates, 1)
    follow_samples = _whole("follow_samples", follow_samples, 2)
    pairs = _whole("pairs", pairs, 1)
    clip_samples = _whole("clip_samples", clip_samples, 0)
    if clip_samples == 1:
        raise InputError("clip_samples must be 0 (off) or at least 2, got 1")
    max_height = _whole("max_height", max_height, 16)
    contender_ratio = _finite("contender_ratio", contender_ratio, positive=True)
    margin = _finite("margin", margin)
    max_speed = _finite("max_speed", max_speed, positive=True)
    follow_seconds = _finite("follow_seconds", follow_seconds, positive=True)
    azimuth_step = _finite("azimuth_step", azimuth_step, positive=True)
    if fps is not None:
        fps = _finite("fps", fps, positive=True)
    if body is None:
        body = Body.from_skeleton(reference.skeleton)
    elif not isinstance(body, Body):
        raise InputError(f"body must be a Body, got {type(body).__name__}")
    elif body.skeleton.n_joints != reference.skeleton.n_joints:
        raise InputError(f"body has {body.skeleton.n_joints} joints, the reference "
                         f"{reference.skeleton.n_joints}")
    fixed = _overrides(azimuth, elevation, scale, offset)
    elevations = _elevations(elevations)
    gen = np.random.default_rng(rng)

    static = _static_mask(m[:frames])
    lo, hi = _mask_box(static)
    if lo.min() <= 0 or hi[0] >= m.shape[2] - 1 or hi[1] >= m.shape[1] - 1:
        warnings.warn("the person touches the image border in the first masks: part of "
                      "the body may be cut off, and the scale and offset with it",
                      SportsRegWarning, stacklevel=2)
    if fps is None:  # as stage 2's default: the clip spans the whole reference
        fps = reference.fps * (m.shape[0] - 1) / max(reference.n_frames - 1, 1)
    follow_last = min(m.shape[0] - 1, int(round(follow_seconds * fps))) if fps > 0 else 0
    # a tall person is fitted in images shrunk by a whole factor k (exact mapping)
    full_size, user = (m.shape[2], m.shape[1]), dict(fixed)
    whole = m
    factor = max(1, int(np.ceil((hi[1] - lo[1] + 1) / max_height)))
    if factor > 1:
        m = _shrink(m[:follow_last + 1], factor)
        static = _shrink(static[None], factor)[0]
        fixed = _shrunk(fixed, factor)
    size = (m.shape[2], m.shape[1])
    window = _Window(np.concatenate([static[None], m[:follow_last + 1]]), size)
    g, x = reference.skeleton.forward_kinematics(reference.rotations[0], reference.root[0])
    problem = _Problem(body, x[0], window, size, fixed, _mask_box(static))
    problem.pairs = [(g, x, window.observe(static))]

    # 1. grid
    azs = ([fixed["azimuth"]] if "azimuth" in fixed
           else list(np.arange(-180.0, 180.0, azimuth_step)))
    els = [fixed["elevation"]] if "elevation" in fixed else list(elevations)
    grid, params = _grid(problem, azs, els)
    profile = grid.min(1)
    if len(azs) > 2:
        minima = [a for a in range(len(azs))
                  if profile[a] <= profile[a - 1] and profile[a] <= profile[(a + 1) % len(azs)]]
    else:
        minima = list(range(len(azs)))
    minima = sorted(minima, key=lambda a: profile[a])[:candidates]
    # minima far worse than the best cannot win the refinement: not refined
    minima = [a for a in minima if profile[a] <= 1.5 * profile[minima[0]]]
    starts = [(params[a, int(grid[a].argmin())], grid[a].min(), "grid") for a in minima]

    # 2. refine each start; the best view's twin joins as one more start
    refined = []
    for p, score, origin in starts:  # (`starts` may grow by the twin)
        refined.append((*_local_search(problem, p, score, rng=gen), origin))
        if len(refined) == 1 and not {"azimuth", "elevation"} & set(fixed):
            facing = _facing(x, reference.skeleton)
            best = refined[0][0]
            # the twin keeps the refined scale and anchor: for a symmetric body
            # it starts exactly as good as the best view
            tp = best.copy()
            tp[0], tp[1] = float(twin_azimuth(best[0], facing)), -best[1]
            tcam = problem.camera(tp)
            if _different_view(tcam, problem.camera(best)):
                # it takes the place of a grid start in the same basin
                starts[1:] = [st for st in starts[1:]
                              if _different_view(tcam, problem.camera(st[0]))]
                starts.append((tp, problem.score(tp), "twin"))
    refined.sort(key=lambda r: r[1])
    if not {"azimuth", "elevation"} & set(fixed):
        # the exact mirror of the best refined view competes with its twin's
        # own refinement, so that twins of a symmetric start tie exactly
        facing = _facing(x, reference.skeleton)
        mp = refined[0][0].copy()
        mp[0], mp[1] = float(twin_azimuth(mp[0], facing)), -mp[1]
        mcam = problem.camera(mp)
        if _different_view(mcam, problem.camera(refined[0][0])):
            ms = problem.score(mp)
            same = [k for k in range(1, len(refined))
                    if not _different_view(mcam, problem.camera(refined[k][0]))]
            if not same:
                refined.append((mp, ms, "twin"))
            elif ms <= refined[same[0]][1]:
                refined[same[0]] = (mp, ms, refined[same[0]][2])
            refined.sort(key=lambda r: r[1])

    # 3. the segment that follows: contenders matched over the following frames
    segment = None
    if m.shape[0] > frames:
        segment = _Segment(m, reference, window, fps=fps, samples=follow_samples,
                           seconds=follow_seconds, max_speed=max_speed)
        if not segment.usable:
            segment = None
    best_static = refined[0][1]
    follow = [None] * len(refined)
    if segment is not None:
        for k, (p, score, _) in enumerate(refined):
            if k == 0 or score <= best_static * contender_ratio:
                follow[k] = segment.match(problem.camera(p), body, window)
    decide = [f[0] if f is not None else np.inf for f in follow] if segment is not None \
        else [r[1] for r in refined]
    order = sorted(range(len(refined)), key=lambda k: (decide[k], refined[k][1]))
    chosen = order[0]

    # (3, end) the chosen view refined over the first posture and the matched pairs
    p, _, origin = refined[chosen]
    if segment is not None:
        # one video sample per reference frame reached, past the start (the
        # address is already the first pair), spread evenly along the path
        path = follow[chosen][1]
        moved = np.flatnonzero(np.r_[False, np.diff(path) > 0])
        keep = moved[np.unique(np.linspace(0, len(moved) - 1, min(pairs, len(moved)))
                               .round().astype(int))] if len(moved) else moved
        problem.pairs += [(segment.g[path[i]], segment.x[path[i]], segment.obs[i])
                          for i in keep]
        p, _ = _local_search(problem, p, problem.score(p), rng=gen, rounds=5, samples=8,
                             spread=0.5)
    p = _polish_scale(problem, p)
    del problem.pairs[1:]
    camera = problem.camera(p)

    # 4. the whole clip: pairs spread over it, matched under the chosen view,
    # then the view fitted to all of them
    if clip_samples and whole.shape[0] > frames:
        vi = np.unique(np.round(np.linspace(0, whole.shape[0] - 1, clip_samples)).astype(int))
        stack = _shrink(whole[vi], factor) if factor > 1 else whole[vi]
        clip_window = _Window(stack, size)
        spread = _Segment(stack, reference, clip_window, fps=fps, frames=vi,
                          max_speed=max_speed)
        if spread.usable:
            _, path = spread.match(camera, body, clip_window)
            clip = _Clip(spread.g[path], spread.x[path], spread.obs, body, clip_window, size)
            better = _clip_view(clip, camera, fixed, elevations, segmented=segmented,
                                pool=pool)
            if better is not None:
                camera = better
                p = problem.params(camera)
    final = CameraHypothesis(_enlarged(camera, factor, full_size, user), float(problem.score(p)),
                             segment.match(camera, body, window)[0] if segment is not None
                             else float("nan"), origin)

    hyps = [final] + [CameraHypothesis(_enlarged(problem.camera(refined[n][0]), factor,
                                                 full_size, user),
                                       float(refined[n][1]),
                                       float(follow[n][0]) if follow[n] is not None
                                       else float("nan"), refined[n][2])
                      for n in order[1:]]
    camera = final.camera
    mine = decide[chosen]
    ambiguous = any(_different_view(hyps[n].camera, camera)
                    and decide[j] <= mine * (1.0 + margin)
                    for n, j in enumerate(order[1:], start=1))
    return CameraFit(camera, final.score, final.follow_score, tuple(hyps), bool(ambiguous),
                     tuple(sorted(user)))


def refit_camera(masks, reference, camera, matched, *, body=None, samples=24, azimuth=None,
                 elevation=None, scale=None, offset=None, elevations=_ELEVATIONS,
                 max_height=200, segmented=False, pool=None):
    """Step 4 again, on the video frames a temporal correspondence matched -> Camera.

    Step 4 pairs its clip samples with reference frames by a coarse DTW of
    its own, which also pairs the frames a performer spends outside the
    reference (a golfer walking off after the finish) with the reference's
    last postures. Stage 2's correspondence, found under the camera of
    steps 1-4, is finer and says which frames are outside; the view is
    fitted again (as in step 4: about ``camera``, azimuth within ±30°) to
    ``samples`` frames spread over those matched inside.

    Parameters
    ----------
    masks : (T', H, W) bool ndarray, the video's silhouettes.
    reference : Motion, the reference ``matched`` refers to.
    camera : Camera, the camera to search about (``estimate_camera``'s).
    matched : (T',) float, the reference frame matched to each video frame;
        NaN for a frame outside the reference, which is not used.
    body : Body, optional (default ``Body.from_skeleton(reference.skeleton)``).
    samples : int, >= 2, matched frames used.
    azimuth, elevation, scale, offset : optional, the user's fixed values
        (as in :func:`estimate_camera`), kept as given.
    elevations : the grid elevations of step 1 (the search spans them and
        10° beyond).
    max_height : int, >= 16; a taller person is fitted in shrunk masks.
    segmented : bool, the masks were segmented from the video (as in
        :func:`estimate_camera`).
    pool : as for :func:`estimate_camera`.

    Returns
    -------
    Camera, ``camera`` itself when fewer than 2 frames are matched or no
    matched frame keeps clear of the image border (and the scale is free).
    """
    m = _check_masks(masks)
    reference = _check_reference(reference)
    if not isinstance(camera, Camera):
        raise InputError(f"camera must be a Camera, got {type(camera).__name__}")
    if tuple(camera.size) != (m.shape[2], m.shape[1]):
        raise InputError(f"masks are {m.shape[2]}x{m.shape[1]} but the camera image is "
                         f"{camera.size[0]}x{camera.size[1]}")
    samples = _whole("samples", samples, 2)
    max_height = _whole("max_height", max_height, 16)
    user = _overrides(azimuth, elevation, scale, offset)
    elevations = _elevations(elevations)
    body = body or Body.from_skeleton(reference.skeleton)
    matched = np.asarray(matched, dtype=float)
    if matched.shape != (len(m),):
        raise InputError(f"matched must give one reference frame per video frame "
                         f"({len(m)}), got shape {matched.shape}")
    inside = np.isfinite(matched)
    bad = np.flatnonzero(inside & ((matched < 0) | (matched > reference.n_frames - 1)))
    if len(bad):
        raise InputError(f"frame {int(bad[0])}: matched reference frame "
                         f"{matched[bad[0]]:g} is outside 0..{reference.n_frames - 1}")
    idx = np.flatnonzero(inside & (m.reshape(len(m), -1).sum(1) >= _MIN_PIXELS))
    if len(idx) < 2:
        return camera
    vi = idx[np.unique(np.round(np.linspace(0, len(idx) - 1, samples)).astype(int))]
    stack = m[vi]
    boxes = [_mask_box(mk) for mk in stack]
    height = np.median([hi[1] - lo[1] + 1 for lo, hi in boxes])
    factor = max(1, int(np.ceil(height / max_height)))
    full_size = camera.size
    fixed, start = user, camera
    if factor > 1:
        stack = _shrink(stack, factor)
        fixed = _shrunk(user, factor)
        small = _shrunk({"scale": camera.scale, "offset": camera.offset}, factor)
        start = Camera(camera.azimuth, camera.elevation, small["scale"], small["offset"],
                       (stack.shape[2], stack.shape[1]))
    size = (stack.shape[2], stack.shape[1])
    window = _Window(stack, size)
    ci = np.round(matched[vi]).astype(int)
    g, x = reference.skeleton.forward_kinematics(reference.rotations[ci], reference.root[ci])
    clip = _Clip(g, x, [window.observe(mk) for mk in stack], body, window, size)
    better = _clip_view(clip, start, fixed, elevations, segmented=segmented, pool=pool)
    return camera if better is None else _enlarged(better, factor, full_size, user)
