"""From an RGB clip to silhouettes and a camera: §3.2's segmentation with stage 1.

With a clean plate the segmentation needs nothing else. Without one, the
background model is the clip's own (:func:`.segment.estimate_background`), and
a part of the body that stays still (a golfer's legs and head) goes into it
unless the model knows where the person probably is: the reference posture
under the camera (:func:`reference_prior`). When no camera is given either,
:func:`segment_clip` therefore runs

1. a segmentation without that prior (it sees mostly what moves),
2. stage 1 (:func:`.pipeline.fit_camera`) on those masks,
3. the segmentation again, with the prior from that camera,
4. stage 1 again, on the final masks: the camera the registration uses.

The first camera is fitted to masks that miss the still parts, the second to
what the registration will be scored on. On the bench's golf 64_02 without a
plate the first camera was 11.6° off in azimuth and the second 0.8°
(``sportsreg bench camera --source video-noplate``, which runs this).
"""

from dataclasses import dataclass, replace

import numpy as np

from . import silhouette as sil
from .body import Body
from .camera import Camera
from .errors import InputError
from .segment import Segmentation, person_frames, segment

__all__ = ["ClipMasks", "reference_prior", "segment_clip"]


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
    the camera was given); prior_camera : the camera the no-plate prior was
    drawn with (None with a plate).
    """

    segmentation: Segmentation
    keep: np.ndarray
    camera: Camera
    fit: object = None
    prior_camera: Camera = None

    @property
    def masks(self):
        return self.segmentation.masks


def segment_clip(frames, reference, *, fps, plate=None, camera=None, fixed=None, config=None,
                 rng=0, grabcut=True, progress=None):
    """Silhouettes of a clip and, unless given, its camera -> ClipMasks.

    frames : (T', H, W, 3) uint8 or a VideoReader (read two or three times
    without a plate); reference : Motion (retargeted to the performer);
    plate : (H, W, 3) uint8 clean background, or None; camera : the user's
    Camera, or None to estimate it; fixed : the user's fixed camera values
    (azimuth, elevation, scale, offset), passed to every fit; config :
    pipeline.Config for stage 1's run of stage 2; progress : optional
    ``progress(stage, done, total)`` with stage "segment" or "camera".
    """
    from .pipeline import fit_camera
    if camera is not None and not isinstance(camera, Camera):
        raise InputError(f"camera must be a Camera, got {type(camera).__name__}")
    fixed = {k: v for k, v in (fixed or {}).items() if v is not None}
    if not (isinstance(frames, np.ndarray) or hasattr(frames, "__len__")):
        frames = list(frames)           # a one-shot iterator: read up to four times here

    def seg(prior):
        cb = None if progress is None else (lambda done, total: progress("segment", done, total))
        s = segment(frames, plate=plate, prior=prior, grabcut=grabcut, progress=cb)
        keep = person_frames(s.status, len(s.masks))
        if len(keep) < 2:
            how = "against the plate" if plate is not None else "without a plate"
            raise InputError(f"a person was found in {len(keep)} of the {len(s.masks)} frames "
                             f"({how}); at least 2 are needed: give a background plate or "
                             f"masks", source=getattr(frames, "source", None))
        return s, keep

    def fit(s, keep):
        if progress is not None:
            progress("camera", 0, 1)
        return fit_camera(reference, s.masks[keep], fps=fps, config=config, rng=rng, **fixed)

    s, keep = seg(None)
    prior_camera = None
    if plate is None:
        prior_camera = camera if camera is not None else fit(s, keep).camera
        s, keep = seg(reference_prior(reference, prior_camera, len(s.masks)))
    if camera is not None:
        return ClipMasks(s, keep, camera, None, prior_camera)
    f = fit(s, keep)
    return ClipMasks(s, keep, f.camera, f, prior_camera)
