"""From an RGB clip to silhouettes and a camera: §3.2's segmentation with stage 1.

With a clean plate the segmentation needs nothing else. Without one, the
background model is the clip's own (:func:`.segment.estimate_background`), and
a part of the body that stays still (a golfer's legs and head) goes into it
unless the model knows where the person probably is. :func:`segment_clip`
therefore runs

1. a segmentation without a prior (it sees mostly what moves, and a ghost of
   the still posture where the body has moved away from it),
2. stage 1 (:func:`.pipeline.fit_camera`) on those masks, unless the camera
   is given,
3. ``rounds`` times: the segmentation again, leaving out of the background
   model the reference posture under the camera (:func:`reference_prior`)
   and the previous segmentation's masks, then stage 1 again on the new
   masks (when the camera is estimated).

The last camera is the one the registration uses. The previous masks matter
as much as the reference: where they are is either the person in that frame
or a ghost of the person that the background model holds, and both are
better left out of the median; the reference covers what they missed. On
the warped golf case seen side on (``sportsreg bench camera --source
video-noplate``) the first camera is 17° off in azimuth; a second
segmentation with the reference prior alone gave a camera 23.8° off, with
the previous masks as well 0.1° off.
"""

from dataclasses import dataclass, replace

import numpy as np

from . import silhouette as sil
from .body import Body
from .camera import Camera
from .errors import InputError, SportsRegError
from .segment import Segmentation, person_frames, segment

__all__ = ["ClipMasks", "PRIOR_ROUNDS", "reference_prior", "segment_clip"]

# without a plate, the segmentations after the first, each with the person left out of
# the background where the last one (and the reference under its camera) put them
PRIOR_ROUNDS = 2

# a person covering more than this share of the image, on the median frame, against a
# plate: the plate is not of this scene (the bench's clips: 3-6 %; a whole body filling
# a portrait frame, 22 %)...
_PLATE_COVER = 0.5
# ...or more than this share, lying on their side: a wrong plate's differences (the
# scene's plate mirrored: 25 %, wall stripes and floor), not a turned clip's person
_PLATE_COVER_SIDEWAYS = 0.2


def reference_prior(reference, camera, n_video, *, margin_m=0.12):
    """(T', H, W) bool: where the performer probably is, from the reference.

    The reference at a linear time mapping, rendered with capsules widened by
    `margin_m` metres, so that a segmentation without a plate can leave those
    pixels out of its background model.
    """
    body = Body.from_skeleton(reference.skeleton)
    body = replace(body, cap_radius=body.cap_radius + margin_m)
    t = np.round(np.linspace(0, reference.n_frames - 1, n_video)).astype(int)
    g, x = reference.frames(t).forward_kinematics()
    ends, radius = sil.project_capsules(body, g, x, camera)
    return sil.render_masks(ends, radius, camera.size)


@dataclass(frozen=True, eq=False)
class ClipMasks:
    """What :func:`segment_clip` found.

    segmentation : Segmentation of every frame; keep : (N,) int, the frames
    with a person (:func:`.segment.person_frames`); camera : Camera, the one
    given or the last one fitted; fit : CameraFit of that last fit (None when
    the camera was given); prior_camera : the camera the last no-plate prior
    was drawn with (None with a plate).
    """

    segmentation: Segmentation
    keep: np.ndarray
    camera: Camera
    fit: object = None
    prior_camera: Camera = None

    @property
    def masks(self):
        return self.segmentation.masks


def _too_few(count, source):
    """The InputError of a clip with fewer than 2 frames."""
    return InputError(f"the clip has {count} frame(s); a registration needs at least 2",
                      source=source)


def segment_clip(frames, reference, *, fps, plate=None, camera=None, fixed=None, config=None,
                 rng=0, grabcut=True, rounds=PRIOR_ROUNDS, progress=None, pool=None, body=None):
    """Silhouettes of a clip and, unless given, its camera -> ClipMasks.

    frames : (T', H, W, 3) uint8 or a VideoReader (read twice per segmentation
    without a plate); reference : Motion (retargeted to the performer);
    plate : (H, W, 3) uint8 clean background, or None; camera : the user's
    Camera, or None to estimate it; fixed : the user's fixed camera values
    (azimuth, elevation, scale, offset), passed to every fit; config :
    pipeline.Config for stage 1's run of stage 2; rounds : int >= 1, the
    segmentations with a prior (without a plate); progress : optional
    ``progress(stage, done, total)`` with stage "segment" or "camera"; pool :
    running worker processes for the segmentations and the camera fits (see
    :func:`.segment.segment` and :func:`.pipeline.fit_camera`); body : the
    camera fits' Body (:func:`.pipeline.register`'s `body`).
    """
    from .pipeline import fit_camera
    if camera is not None and not isinstance(camera, Camera):
        raise InputError(f"camera must be a Camera, got {type(camera).__name__}")
    if isinstance(rounds, bool) or not isinstance(rounds, (int, np.integer)) or rounds < 1:
        raise InputError(f"rounds must be a whole number >= 1, got {rounds!r}")
    fixed = {k: v for k, v in (fixed or {}).items() if v is not None}
    if not (isinstance(frames, np.ndarray) or hasattr(frames, "__len__")):
        frames = list(frames)           # a one-shot iterator: it is read several times
    if len(frames) < 2:   # before the segmentation, which without a plate finds no person
        raise _too_few(len(frames), getattr(frames, "source", None))

    def seg(prior):
        cb = None if progress is None else (lambda done, total: progress("segment", done, total))
        s = segment(frames, plate=plate, prior=prior, grabcut=grabcut, progress=cb, pool=pool)
        return s, person_frames(s.status, len(s.masks))

    def enough(s, keep):
        # over every frame: those where nearly all of a wrong plate differs are lost
        from .pipeline import LYING_SHARE, sideways_frames
        cover = float(np.median(s.masks.mean(axis=(1, 2))))
        if plate is not None and (cover > _PLATE_COVER or (
                cover > _PLATE_COVER_SIDEWAYS
                and sideways_frames(s.masks).mean() >= LYING_SHARE)):
            raise InputError(f"against the background plate the person covers {cover:.0%} of "
                             "the image: check that the plate is a frame of this clip's empty "
                             "scene, from the same camera", source=getattr(frames, "source", None))
        if len(keep) < 2:
            source = getattr(frames, "source", None)
            if len(s.masks) < 2:   # a damaged file that decodes fewer frames than it states
                raise _too_few(len(s.masks), source)
            how, hint = (("against the plate", "check that the plate is of this clip's "
                          "empty scene, or give masks") if plate is not None else
                         ("without a plate", "give a background plate or masks"))
            raise InputError(f"a person was found in {len(keep)} of the {len(s.masks)} frames "
                             f"({how}); at least 2 are needed: {hint}", source=source)

    def fit(s, keep, last):
        enough(s, keep)
        if progress is not None:
            progress("camera", 0, 1)
        # a camera that only draws the next round's prior gets one refit; the
        # last, which the clip is registered under, all of fit_camera's
        return fit_camera(reference, s.masks[keep], fps=fps, config=config, rng=rng,
                          segmented=True, pool=pool, source=getattr(frames, "source", None),
                          body=body, **fixed,
                          **({} if last else {"refits": 1}))

    n_rounds = 0 if plate is not None else rounds
    try:
        s, keep = seg(None)
    except SportsRegError as e:
        if plate is not None:
            raise
        # the clip's own background holds whoever never moves out of it
        raise SportsRegError(f"{e} without a plate: a performer who barely moves is part of "
                             "the clip's own background; give a background plate "
                             "(--background) or masks") from None
    f = None if camera is not None else fit(s, keep, n_rounds == 0)
    prior_camera = None
    for k in range(n_rounds):
        prior_camera = camera if camera is not None else f.camera
        s, keep = seg(reference_prior(reference, prior_camera, len(s.masks)) | s.masks)
        if camera is None:
            f = fit(s, keep, k == n_rounds - 1)
    enough(s, keep)
    return ClipMasks(s, keep, camera if camera is not None else f.camera, f, prior_camera)
