"""A result drawn on the video it was registered from (pure: OpenCV).

The recovered posture and the expert's ghost as skeletons on each frame
(:func:`write_overlay_video`), and the error colour scale the add-on also
gives the bones (:func:`error_colours`).
"""

import os

import cv2
import numpy as np

from .camera import Camera
from .errors import InputError
from .io import atomic_path, check_output_file
from .report import result_arrays
from .video import open_video

__all__ = ["error_colours", "draw_overlay", "write_overlay_video"]


def error_colours(error_deg, *, worst=30.0):
    """(...,) degrees -> (..., 3) RGB in [0, 1]: green (0) via yellow to red (>= worst)."""
    u = np.clip(np.nan_to_num(np.asarray(error_deg, dtype=float)) / worst, 0.0, 1.0)
    return np.stack([np.clip(2 * u, 0, 1), np.clip(2 - 2 * u, 0, 1), np.full_like(u, 0.1)],
                    -1)


def draw_overlay(image, performer_xy, parents, *, ghost_xy=None, label=None,
                 performer_colour=(40, 220, 255), ghost_colour=(255, 160, 60),
                 thickness=2):
    """Draw skeletons on a BGR image (a copy is returned).

    Parameters
    ----------
    image : (H, W, 3) uint8 BGR (a (H, W) mask is converted).
    performer_xy : (J, 2) pixel positions of the recovered posture.
    parents : (J,) intp parent indices (-1 for the root).
    ghost_xy : (J, 2), optional, the expert's posture, drawn beneath.
    label : str, optional, written in the top-left corner.
    """
    img = np.asarray(image)
    if img.ndim == 2:
        img = cv2.cvtColor(img.astype(np.uint8), cv2.COLOR_GRAY2BGR)
    out = np.ascontiguousarray(img, dtype=np.uint8).copy()
    parents = np.asarray(parents)
    child = np.flatnonzero(parents >= 0)
    for xy, colour, thick in ((ghost_xy, ghost_colour, max(1, thickness - 1)),
                              (performer_xy, performer_colour, thickness)):
        if xy is None:
            continue
        xy = np.asarray(xy, dtype=float)
        ok = np.all(np.isfinite(xy), axis=1)
        pts = np.round(np.nan_to_num(xy)).astype(np.int32)
        for c in child[ok[child] & ok[parents[child]]]:
            cv2.line(out, tuple(pts[parents[c]]), tuple(pts[c]), colour, thick, cv2.LINE_AA)
        for p in pts[ok]:
            cv2.circle(out, tuple(p), thick + 1, colour, -1, cv2.LINE_AA)
    if label:
        cv2.putText(out, label, (8, 20), cv2.FONT_HERSHEY_SIMPLEX, 0.5, (255, 255, 255), 1,
                    cv2.LINE_AA)
    return out


def write_overlay_video(data, video_path, out_path, parents, names):
    """Write `video_path`'s frames with the result's skeletons drawn -> frame count.

    The recovered posture and the expert's ghost (``reference_positions``) are
    projected with the result's camera, taken from the size the video was
    registered at to its own frames (read as the registration read them: the
    file's rotation metadata, then the result's ``video.rotate``).
    """
    out_path = check_output_file(out_path, "the overlay video")
    if os.path.exists(out_path) and os.path.exists(video_path) \
            and os.path.samefile(out_path, video_path):
        raise InputError("the overlay video would be written over the video it is drawn "
                         "on: choose another file", source=out_path)
    if not data.get("camera"):
        raise InputError("the result has no camera, so it cannot be drawn on a video",
                         source=out_path)
    video = data.get("video", {})
    clip = open_video(video_path, fps=video.get("fps"), rotate=int(video.get("rotate", 0)))
    cam, arr = Camera.from_dict(data["camera"]), result_arrays(data, names)
    _check_same_clip(cam, arr["t"], clip, video_path)
    with atomic_path(out_path) as tmp:  # the user's file, if any, stays until the end
        n = _write_overlay(clip, cam, arr, tmp, out_path, parents)
        if n == 0:
            raise InputError("the video has no frames", source=os.fspath(video_path))
    return n


def _check_same_clip(cam, t, clip, video_path):
    """Refuse a clip a result (its Camera, (T',) video frames t) cannot have been
    registered from: frames of another shape, or fewer frames than the result
    has. (A clip of the same shape and length, or longer, cannot be told from
    the one registered.)"""
    w, h = cam.size
    cw, ch = clip.size
    if abs((cw / ch) / (w / h) - 1.0) > _SHAPE_TOLERANCE:
        raise InputError(f"the result was registered on {w}x{h} frames, this video's are "
                         f"{cw}x{ch}, of another shape: it was not registered from this "
                         "video", source=os.fspath(video_path))
    last = int(t.max()) if len(t) else -1
    if last >= len(clip):
        raise InputError(f"the result has frames up to {last}, this video only "
                         f"{len(clip)} (0..{len(clip) - 1}): it was not registered from "
                         "this video", source=os.fspath(video_path))


# a working size rounds each side to whole pixels (1920x1080 worked at 427x240)
_SHAPE_TOLERANCE = 0.01


def _write_overlay(clip, cam, arr, tmp, out_path, parents):
    """:func:`write_overlay_video`'s frames, from an open clip into the file `tmp`
    that becomes `out_path`, with the result's Camera and :func:`result_arrays`
    -> their count."""
    if tuple(clip.size) != tuple(cam.size):
        cam = cam.scaled(clip.size[0] / cam.size[0])
    perf = cam.project(arr["positions"])
    ghost = None if arr["reference_positions"] is None else cam.project(
        arr["reference_positions"])
    by_t = {int(t): k for k, t in enumerate(arr["t"])}
    writer, n = None, 0
    try:
        for t, rgb in enumerate(clip):
            frame = cv2.cvtColor(rgb, cv2.COLOR_RGB2BGR)
            k = by_t.get(t)
            if k is not None:
                frame = draw_overlay(frame, perf[k], parents,
                                     ghost_xy=None if ghost is None else ghost[k],
                                     label=f"t'={t}  C={arr['reference_frame'][k]}  "
                                           f"err={arr['error'][k]:.1f} deg")
            if writer is None:
                h, w = frame.shape[:2]
                writer = cv2.VideoWriter(tmp, cv2.VideoWriter_fourcc(*"mp4v"), clip.fps, (w, h))
                if not writer.isOpened():
                    raise InputError("cannot write the video", source=os.fspath(out_path))
            writer.write(frame)
            n += 1
    finally:
        if writer is not None:
            writer.release()
    return n
