"""What every front end writes: result.json (schema sportsreg.result/1), a CSV of
per-frame per-part errors, and a plot of error over time with the segment
boundaries (like the paper's Fig. 14). All files are written atomically. And
result.json read back, checked, as arrays (:func:`load_result`)."""

import csv
import os

import cv2
import numpy as np

from . import rotations as rot
from .camera import camera_from_dict
from .criteria import domain_errors
from .errors import InputError
from .io import dump_json, atomic_paths, read_json

__all__ = ["SCHEMA", "result_dict", "domain_of", "domain_summary", "plot_errors",
           "write_report", "load_result", "check_result", "result_arrays"]

SCHEMA = "sportsreg.result/1"


def _xyz(p):
    return [round(float(v), 6) for v in p]


def result_dict(reg, *, reference_source="", video_source="", frame_index=None,
                lost_frames=(), border_frames=(), video_notes=None, criteria=None, run=None):
    """Registration -> dict in the DESIGN.md result schema, plus the extras the
    README lists (``body``: the capsules the silhouettes were scored with,
    :meth:`.body.Body.shape_dict`).

    frame_index : optional (T',) video frame number of each registered frame
        (when frames where the performer was lost were left out).
    lost_frames : video frames where the performer was lost: listed under
        ``video.lost_frames``, never given an invented posture.
    border_frames : video frames whose silhouette touches the image border (the
        person may be cut off): listed under ``video.at_border_frames``.
    video_notes : optional dict of the video block's ``decoding_stopped_at``
        (the frame where a cut-short or damaged file stopped decoding, else
        None), ``variable_rate_from`` (the first frame whose timestamp showed
        a variable frame rate, else None), ``source_size`` (the video's own
        frames, as turned, before they were shrunk to the camera's size) and
        ``rotate`` (the user's turn, degrees clockwise, after the file's metadata),
        ``rotation_metadata`` (the turn of the video file's own rotation
        metadata, degrees clockwise, that the reader applied first, or of an
        image folder's first JPEG's EXIF orientation; None when not known):
        :meth:`.video.VideoReader.notes`. Without it: None, the camera's
        size, 0, None.
    criteria : optional :class:`.criteria.Criteria` for the body's parts: each
        frame gets its ``domain_error_deg`` and the summary a ``domain`` block.
    run : optional dict, how the registration was made (:func:`run_settings`),
        recorded as ``run``.
    """
    names = reg.reference.skeleton.names
    parts = list(reg.body.names)
    tilt = reg.body.tilt_deg(reg.part_rotations)
    ref_tilt = reg.body.tilt_deg(reg.reference_part_rotations)
    domain = domain_of(reg, criteria, tilt)
    index = np.arange(len(reg.C)) if frame_index is None else np.asarray(frame_index)
    frames = []
    for t in range(len(reg.C)):
        f = {"t": int(index[t]), "reference_frame": int(reg.C[t]),
             "error_deg": float(reg.error_deg[t]),
             "part_error_deg": {p: float(v) for p, v in zip(parts, reg.part_error_deg[t])},
             # each part's axis from the world's up: the performer's, the expert's at C
             "part_tilt_deg": {p: float(v) for p, v in zip(parts, tilt[t])},
             "reference_part_tilt_deg": {p: float(v) for p, v in zip(parts, ref_tilt[t])},
             "positions": {n: _xyz(p) for n, p in zip(names, reg.positions[t])},
             "reference_positions": {n: _xyz(p) for n, p in zip(names, reg.reference_positions[t])},
             "candidates": int(np.count_nonzero(reg.cand_valid[t])),
             # False before the reference's start / after its end (overhang)
             "inside_reference": bool(reg.inside[t]),
             "occluded_parts": [parts[p] for p in np.flatnonzero(reg.occluded[t])]}
        if domain is not None:
            f["domain_error_deg"] = float(domain.total_deg[t])
        frames.append(f)
    w, h = reg.camera.size
    camera = reg.camera.to_dict()
    camera["rigid_transform"] = {"yaw_deg": float(reg.yaw_deg),
                                 "shift_px": [[float(a), float(b)] for a, b in reg.shift_px],
                                 "scale": [float(s) for s in reg.scale]}
    if reg.given_camera is not None:   # what --camera-json takes back, to register alike
        camera["given"] = reg.given_camera.to_dict()
    summary = {"mean_error_deg": reg.mean_error_deg,
               "part_mean_error_deg": {p: float(v) for p, v in
                                       zip(parts, reg.part_error_deg.mean(0))},
               "seconds": {k: float(v) for k, v in reg.seconds.items()}}
    if domain is not None:
        summary["domain"] = domain_summary(criteria, domain)
    out = {
        "schema": SCHEMA,
        "reference": {"source": os.fspath(reference_source), "frames": reg.reference.n_frames,
                      "fps": reg.reference.fps},
        "video": {"source": os.fspath(video_source), "frames": len(reg.C) + len(lost_frames),
                  "fps": reg.fps, "size": [w, h],
                  "lost_frames": [int(t) for t in lost_frames],
                  "at_border_frames": [int(t) for t in border_frames],
                  **_video_notes(video_notes, (w, h)),
                  "outside_reference_frames": [int(index[t]) for t in
                                               np.flatnonzero(~np.asarray(reg.inside))]},
        "camera": camera,
        "parts": parts,
        # the capsules the silhouettes were scored with: the part map's, or fitted
        # to the armature's mesh (Body.fitted_to)
        "body": reg.body.shape_dict(),
        "joints": list(names),
        "boundaries": {"reference": [int(b) for b in reg.boundaries_reference],
                       "performer": [int(index[b]) for b in reg.boundaries_video]},
        "frames": frames,
        "summary": summary,
    }
    if run is not None:
        out["run"] = run
    if reg.order is not None:
        # Config.free_order: the reference's segments as the clip performed them
        o = reg.order
        out["segments"] = {"reference": [int(b) for b in reg.segment_boundaries],
                           "order": list(o.segments),
                           "starts": [int(index[t]) for t in o.starts],
                           "skipped": list(o.skipped), "repeated": list(o.repeated),
                           "in_order": bool(o.in_order)}
    return out


def describe_order(order):
    """One line on an order.SegmentOrder: the segments performed, and which were
    skipped or repeated (segments numbered from 1, as a coach counts them)."""
    done = " ".join(str(s + 1) for s in order.segments)
    if order.in_order:
        return f"segments performed in the reference's order: {done}"
    notes = [f"{what} {', '.join(str(s + 1) for s in which)}"
             for what, which in (("skipped", order.skipped), ("repeated", order.repeated))
             if which]
    return f"segments performed: {done} ({'; '.join(notes) or 'out of order'})"


def domain_of(reg, criteria, tilt=None):
    """A Registration's :class:`.criteria.DomainErrors` under `criteria` (None: None);
    tilt : optional (T', P) its parts' tilts, when already at hand."""
    if criteria is None:
        return None
    if tuple(criteria.parts) != tuple(reg.body.names):
        raise ValueError(f"the criteria were read for the parts {list(criteria.parts)}, "
                         f"the registration's are {list(reg.body.names)}")
    if tilt is None:
        tilt = reg.body.tilt_deg(reg.part_rotations)
    return domain_errors(criteria, reg.part_error_deg, tilt)


def domain_summary(criteria, domain):
    """Criteria and their DomainErrors -> result.json's ``summary.domain`` block: the
    rules, the mean domain error, each part's mean excess and each tilt rule's
    mean violation and the number of frames that break it."""
    out = criteria.to_dict()
    out["mean_error_deg"] = float(np.mean(domain.total_deg))
    out["part_mean_excess_deg"] = {p: float(v) for p, v in
                                   zip(criteria.parts, domain.excess_deg.mean(0))}
    for rule, v in zip(out["tilt"], domain.violation_deg.T):
        rule["mean_violation_deg"] = float(v.mean())
        rule["frames_outside"] = int(np.count_nonzero(v > 0))
    return out


_VIDEO_NOTES = ("decoding_stopped_at", "variable_rate_from", "source_size", "rotate",
                "rotation_metadata")


def _video_notes(notes, size):
    notes = dict(notes or {})
    unknown = set(notes) - set(_VIDEO_NOTES)
    if unknown:
        raise ValueError(f"unknown video notes {sorted(unknown)}; known: {_VIDEO_NOTES}")
    stopped, variable = notes.get("decoding_stopped_at"), notes.get("variable_rate_from")
    return {"decoding_stopped_at": None if stopped is None else int(stopped),
            "variable_rate_from": None if variable is None else int(variable),
            "source_size": [int(v) for v in notes.get("source_size", size)],
            "rotate": int(notes.get("rotate", 0)),
            "rotation_metadata": (None if notes.get("rotation_metadata") is None
                                  else int(notes["rotation_metadata"]))}


def _csv_rows(path, reg, frame_index, domain=None):
    """domain : optional (T',) domain errors, a column after the total."""
    index = np.arange(len(reg.C)) if frame_index is None else np.asarray(frame_index)
    domain = [] if domain is None else [domain]
    with open(path, "w", newline="", encoding="utf-8") as f:
        out = csv.writer(f)
        out.writerow(["t", "reference_frame", "error_deg"]
                     + ["domain_error_deg"] * len(domain) + list(reg.body.names))
        for t in range(len(reg.C)):
            out.writerow([int(index[t]), int(reg.C[t]), f"{reg.error_deg[t]:.3f}"]
                         + [f"{d[t]:.3f}" for d in domain]
                         + [f"{v:.3f}" for v in reg.part_error_deg[t]])


# BGR colour of the domain error's line
DOMAIN_COLOUR = (170, 40, 150)


def plot_errors(error_deg, boundaries, *, size=(800, 300), reverse=None, algorithmic=None,
                domain=None, frames=None):
    """(T',) errors -> (H, W, 3) uint8 BGR plot; vertical lines at boundaries.

    boundaries : indices into the T' registered frames.
    reverse : optional (T',) errors of a reverse-time run, drawn dotted.
    algorithmic : optional level (degrees) drawn as a horizontal line.
    domain : optional (T',) domain errors (:mod:`.criteria`), drawn in DOMAIN_COLOUR.
    frames : optional (T',) increasing video frame number of each registered
        frame (default 0..T'-1): the x axis is in these numbers, as errors.csv's
        and result.json's ``t`` are, and a line breaks where frames are missing
        (lost frames left out of the middle of the clip).
    """
    w, h = size
    img = np.full((h, w, 3), 255, np.uint8)
    left, right, top, bottom = 50, 15, 15, 35
    e = np.asarray(error_deg, float)
    n = len(e)
    number = np.arange(n) if frames is None else np.asarray(frames, dtype=float)
    if number.shape != (n,):
        raise InputError(f"frames must give one number per error ({n}), got shape "
                         f"{number.shape}")
    first, last = (float(number[0]), float(number[-1])) if n else (0.0, 0.0)

    def peak(v):           # the largest finite value, 0 for none
        v = np.asarray(v, float)
        v = v[np.isfinite(v)]
        return float(v.max()) if v.size else 0.0

    top_val = max(10.0, peak(e) * 1.1)
    for other in (reverse, domain):
        if other is not None:
            top_val = max(top_val, peak(other) * 1.1)

    def xy(t, v):
        x = left + (w - left - right) * ((t - first) / max(last - first, 1.0))
        y = h - bottom - (h - top - bottom) * (v / top_val)
        return int(round(x)), int(round(y))

    def runs(values):      # point lists of consecutive frame numbers with a value
        values = np.asarray(values, float)
        idx = np.flatnonzero(np.isfinite(values))
        pts = np.array([xy(number[i], values[i]) for i in idx], np.int32).reshape(-1, 2)
        cuts = np.flatnonzero((np.diff(number[idx]) > 1) | (np.diff(idx) > 1)) + 1
        return [r for r in np.split(pts, cuts) if len(r)]

    cv2.rectangle(img, (left, top), (w - right, h - bottom), (0, 0, 0), 1)
    for v in np.arange(0, top_val, _tick_step(top_val)):
        _, y = xy(first, v)
        cv2.line(img, (left - 4, y), (left, y), (0, 0, 0), 1)
        cv2.putText(img, f"{v:g}", (5, y + 4), cv2.FONT_HERSHEY_SIMPLEX, 0.4, (0, 0, 0), 1,
                    cv2.LINE_AA)
    span = last - first + 1
    xstep = next((s for s in (5, 10, 20, 50, 100, 200, 500, 1000, 2000, 5000, 10000,
                              20000, 50000, 100000, 200000, 500000) if span / s <= 12), 1000000)
    for t in range(int(-(-first // xstep) * xstep), int(last) + 1, xstep):
        x, y = xy(t, 0)
        cv2.line(img, (x, y), (x, y + 4), (0, 0, 0), 1)
        cv2.putText(img, str(t), (x - 8, y + 16), cv2.FONT_HERSHEY_SIMPLEX, 0.35, (0, 0, 0), 1,
                    cv2.LINE_AA)
    for b in boundaries:
        x, _ = xy(number[int(b)], 0)
        cv2.line(img, (x, top), (x, h - bottom), (180, 120, 0), 1)
    if algorithmic is not None:
        y = xy(first, algorithmic)[1]
        cv2.line(img, (left, y), (w - right, y), (120, 120, 120), 1)
    if domain is not None and n:
        cv2.polylines(img, runs(domain), False, DOMAIN_COLOUR, 2, cv2.LINE_AA)
        cv2.putText(img, "domain error", (w - right - 100, top + 14), cv2.FONT_HERSHEY_SIMPLEX,
                    0.45, DOMAIN_COLOUR, 1, cv2.LINE_AA)
    if n:
        cv2.polylines(img, runs(e), False, (0, 0, 200), 2, cv2.LINE_AA)
    if reverse is not None:
        for k, (t, v) in enumerate(zip(number, reverse)):
            if k % 2 == 0 and np.isfinite(v):
                cv2.circle(img, xy(t, v), 1, (0, 140, 0), -1)
    cv2.putText(img, "video frame", (w // 2 - 40, h - 4), cv2.FONT_HERSHEY_SIMPLEX, 0.45,
                (0, 0, 0), 1, cv2.LINE_AA)
    cv2.putText(img, "posture error (deg)", (left + 5, top + 14), cv2.FONT_HERSHEY_SIMPLEX, 0.45,
                (0, 0, 0), 1, cv2.LINE_AA)
    return img


def _tick_step(top):
    """The step of the error axis's ticks (degrees) up to `top`: three to eight ticks."""
    return next((s for s in (2, 5, 10, 20, 30, 45, 90) if top / s <= 8), 180)


def _png(path, img, name):
    if not cv2.imwrite(path, img):
        raise OSError(f"OpenCV could not write {os.path.basename(name)}")


# what write_report writes into its folder
RESULT_FILES = {"result": "result.json", "csv": "errors.csv", "plot": "errors.png"}


def files_in_the_way(folder):
    """The files of `folder` that writing a result there would replace, and that are
    not an earlier result's (list of names): RESULT_FILES' names it holds, unless its
    result.json is a result (schema ``sportsreg.result/1``)."""
    present = [n for n in RESULT_FILES.values() if os.path.isfile(os.path.join(folder, n))]
    if not present:
        return []
    try:
        ours = read_json(os.path.join(folder, RESULT_FILES["result"]), "result")
    except (InputError, OSError):
        ours = None
    return [] if isinstance(ours, dict) and ours.get("schema") == SCHEMA else present


def run_settings(config, seed, **extra):
    """How a registration was made, for result.json's ``run`` -> dict: the pipeline
    Config's values (its stage 3 parameters as used, the preset's or given), the
    seed, and `extra` (the front end's own: the frame range, the reference's
    scale...)."""
    import dataclasses
    values = dataclasses.asdict(config)
    values["bp"] = dataclasses.asdict(config.bp_params)
    return {"config": values, "seed": int(seed), **extra}


def write_report(out_dir, reg, *, reference_source="", video_source="", frame_index=None,
                 lost_frames=(), border_frames=(), video_notes=None, criteria=None,
                 run=None):
    """Write result.json, errors.csv and errors.png into `out_dir` -> dict of paths.

    The three are written under temporary names and renamed together once all
    are written, so a failure leaves the folder's earlier set whole (and no
    temporary file behind). InputError naming the file in the way, or the
    folder, when they cannot be written. The keywords are :func:`result_dict`'s.
    """
    paths = {key: os.path.join(out_dir, name) for key, name in RESULT_FILES.items()}
    try:
        os.makedirs(out_dir, exist_ok=True)     # first: an unusable folder fails first
        data = result_dict(reg, reference_source=reference_source, video_source=video_source,
                           frame_index=frame_index, lost_frames=lost_frames,
                           border_frames=border_frames, video_notes=video_notes,
                           criteria=criteria, run=run)
        # the CSV and the plot show the domain errors the JSON holds
        domain = None if criteria is None else np.array([f["domain_error_deg"]
                                                         for f in data["frames"]])
        img = plot_errors(reg.error_deg, reg.boundaries_video, domain=domain,
                          frames=frame_index)
        with atomic_paths([paths["csv"], paths["plot"], paths["result"]]) as (csv_, png, js):
            _csv_rows(csv_, reg, frame_index, domain)
            _png(png, img, paths["plot"])
            dump_json(js, data)
    except OSError as e:
        # the file the error is about, if it is one of ours (not a temporary name)
        named = e.filename if e.filename in paths.values() else out_dir
        raise InputError(f"cannot write the results there: {e.strerror or e}",
                         source=os.fspath(named)) from None
    return paths


# ---------------------------------------------------------------------------
# result.json read back

def load_result(path):
    """Read and check a result.json -> dict."""
    data = read_json(path, "result")
    check_result(data, source=os.fspath(path))
    return data


def check_result(data, *, source="result"):
    """InputError naming the first problem of a result dict.

    Checks everything the front ends read (the add-on's Load Result, the
    overlay video), types and shapes included, so that a damaged file is
    refused before anything is made of it.
    """
    if not isinstance(data, dict) or data.get("schema") != SCHEMA:
        got = data.get("schema") if isinstance(data, dict) else type(data).__name__
        raise InputError(f"not a {SCHEMA} file (schema {got!r})", source=source)
    for key in ("joints", "parts", "frames"):
        if not data.get(key) or not isinstance(data[key], list):
            raise InputError(f"result has no list {key!r}", source=source)
    for key in ("joints", "parts"):
        names = data[key]
        if not all(isinstance(n, str) for n in names) or len(set(names)) != len(names):
            raise InputError(f"{key} must be distinct names, got {names!r}", source=source)
    joints, parts = data["joints"], set(data["parts"])
    if "body" in data:   # the capsules scored (results before it was kept have none)
        from .body import check_shape
        try:
            capsule_parts = check_shape(data["body"])[0]
        except InputError as e:
            raise InputError(f"body: {e}", source=source) from None
        if not set(capsule_parts) <= parts:
            raise InputError(f"body: capsules of parts the result does not have: "
                             f"{sorted(set(capsule_parts) - parts)}", source=source)
    n_ref = _section(data, "reference", source).get("frames")
    if n_ref is not None and not _whole(n_ref, 1):
        raise InputError(f"reference.frames must be a whole number >= 1, got {n_ref!r}",
                         source=source)
    video = _section(data, "video", source)
    n_video = video.get("frames")
    if n_video is not None and not _whole(n_video, 1):
        raise InputError(f"video.frames must be a whole number >= 1, got {n_video!r}",
                         source=source)
    for key, unknown in (("rotate", ()), ("rotation_metadata", (None,))):
        value = video.get(key, 0)
        if (value not in (0, 90, 180, 270) + unknown) or isinstance(value, bool):
            raise InputError(f"video.{key} must be 0, 90, 180 or 270"
                             + (" or null" if unknown else "") + f", got {value!r}",
                             source=source)
    if not isinstance(video.get("source", ""), str):
        raise InputError(f"video.source must be a path, got {video['source']!r}",
                         source=source)
    for key in ("lost_frames", "at_border_frames"):   # lists of video frames, if there
        listed = video.get(key, [])
        if not isinstance(listed, list) or not all(_frame(t) for t in listed):
            raise InputError(f"video.{key} must be a list of whole frame numbers >= 0 (at "
                             f"most {MAX_FRAME}, Blender's last frame), got {listed!r}",
                             source=source)
    camera = _section(data, "camera", source)
    if camera:
        camera_from_dict(camera, source=source)
        if "given" in camera:
            if not isinstance(camera["given"], dict):
                raise InputError("camera.given must be a camera object", source=source)
            camera_from_dict(camera["given"], source=source)
    seen, layout = set(), {}
    for k, fr in enumerate(data["frames"]):
        if not isinstance(fr, dict):
            raise InputError(f"frame entry {k} is not an object", source=source)
        for key in ("t", "reference_frame", "error_deg", "positions"):
            if key not in fr:
                raise InputError(f"frame entry {k} has no {key!r}", source=source)
        t = fr["t"]  # a video frame: with a frame range, not below video.frames
        if not _frame(t):
            raise InputError(f"frame entry {k}: t must be a whole number >= 0 (at most "
                             f"{MAX_FRAME}, Blender's last frame), got {t!r}", source=source)
        if t in seen:
            raise InputError(f"frame entry {k}: a second entry for video frame {t}",
                             source=source)
        seen.add(t)
        c = fr["reference_frame"]
        if not _frame(c) or (n_ref is not None and c >= n_ref):
            span = "" if n_ref is None else f" below reference.frames ({n_ref})"
            raise InputError(f"video frame {t}: reference_frame must be a whole number >= 0"
                             f"{span}, got {c!r}", source=source)
        # every angle here is one between two directions or rotations: 0..180 degrees
        if not (_finite(fr["error_deg"]) and 0.0 <= fr["error_deg"] <= 180.0):
            raise InputError(f"video frame {t}: error_deg must be a number in [0, 180], got "
                             f"{fr['error_deg']!r}", source=source)
        for key in ("part_error_deg", "part_tilt_deg", "reference_part_tilt_deg"):
            errors = fr.get(key, {})
            if not isinstance(errors, dict):
                raise InputError(f"video frame {t}: {key} must map parts to numbers in "
                                 f"[0, 180], got {errors!r}", source=source)
            for part, v in errors.items():
                if part not in parts:
                    raise InputError(f"video frame {t}: {key} names {part!r}, which is not "
                                     "in the result's parts", source=source)
                if v is not None and not (_finite(v) and 0.0 <= v <= 180.0):
                    raise InputError(f"video frame {t}: {key} of {part!r} must be a number "
                                     f"in [0, 180], got {v!r}", source=source)
        if "domain_error_deg" in fr and not _finite(fr["domain_error_deg"]):
            raise InputError(f"video frame {t}: domain_error_deg must be a number, got "
                             f"{fr['domain_error_deg']!r}", source=source)
        for key in ("positions", "reference_positions", "rotations"):
            if key not in fr and key != "positions":
                continue
            where = fr[key]
            if not isinstance(where, dict):
                raise InputError(f"video frame {t}: {key} is not an object", source=source)
            missing = [j for j in joints if j not in where]
            if missing:
                raise InputError(f"video frame {t}: {key} has no entry for joint "
                                 f"{missing[0]!r}", source=source)
            for j in joints:
                shape = _shape(where[j])
                # positions [x, y, z]; rotations [w, x, y, z] or 3x3, one way in all the file
                allowed = ((3,),) if key != "rotations" else ((4,), (3, 3), (9,))
                if shape not in allowed or layout.setdefault(key, shape) != shape or (
                        key == "rotations" and not _rotation(where[j], shape)):
                    want = ("3 numbers" if key != "rotations" else
                            "a quaternion [w, x, y, z] (not all 0) or a 3x3 rotation matrix, "
                            "one form in all the file")
                    raise InputError(f"video frame {t}: {key} of joint {j!r} must be {want}, "
                                     f"got {where[j]!r}", source=source)
                if key != "rotations" and max(map(abs, where[j])) > MAX_METRES:
                    raise InputError(f"video frame {t}: {key} of joint {j!r} must lie within "
                                     f"{MAX_METRES:g} m of the origin, got {where[j]!r}",
                                     source=source)
    bounds = _section(data, "boundaries", source)
    for side in ("reference", "performer"):
        values = bounds.get(side, [])
        if not isinstance(values, list) or not all(_frame(v) for v in values):
            raise InputError(f"boundaries.{side} must be a list of frames (whole numbers "
                             f">= 0, at most {MAX_FRAME}), got {values!r}", source=source)
    if "segments" in data:
        seg = _section(data, "segments", source)
        bounds = seg.get("reference")
        if not (isinstance(bounds, list) and len(bounds) >= 2
                and all(_whole(v, 0) for v in bounds)
                and all(b > a for a, b in zip(bounds, bounds[1:]))):
            raise InputError(f"segments.reference must be the reference's segment boundaries "
                             f"(2 or more frames, increasing), got {bounds!r}", source=source)
        for key in ("order", "skipped", "repeated"):
            values = seg.get(key)
            if not isinstance(values, list) or not all(
                    _whole(v, 0) and v < len(bounds) - 1 for v in values):
                raise InputError(f"segments.{key} must be a list of segments (0 .. "
                                 f"{len(bounds) - 2}), got {values!r}", source=source)
        if not seg["order"]:
            raise InputError("segments.order must name the segments performed, got []",
                             source=source)
        starts = seg.get("starts", [0] * len(seg["order"]))
        if not (isinstance(starts, list) and all(_whole(v, 0) for v in starts)
                and len(starts) == len(seg["order"])):
            raise InputError(f"segments.starts must be a list of video frames, one per entry "
                             f"of segments.order, got {starts!r}", source=source)
        if not isinstance(seg.get("in_order", False), bool):
            raise InputError(f"segments.in_order must be true or false, got "
                             f"{seg['in_order']!r}", source=source)
    summary = _section(data, "summary", source)
    if "mean_error_deg" in summary and not _finite(summary["mean_error_deg"]):
        raise InputError(f"summary.mean_error_deg must be a number, got "
                         f"{summary['mean_error_deg']!r}", source=source)
    if "domain" in summary:
        domain = _section(summary, "domain", source)
        if not isinstance(domain.get("name"), str) or not domain["name"].strip():
            raise InputError(f"summary.domain.name must be the criteria's name, got "
                             f"{domain.get('name')!r}", source=source)
        if not _finite(domain.get("mean_error_deg")):
            raise InputError(f"summary.domain.mean_error_deg must be a number, got "
                             f"{domain.get('mean_error_deg')!r}", source=source)


def _section(data, key, source):
    """data[key], a dict ({} when absent); InputError when it is anything else (null too:
    the readers take a missing section, not a null one)."""
    value = data.get(key, {})
    if not isinstance(value, dict):
        raise InputError(f"{key!r} must be an object, got {value!r}", source=source)
    return value


MAX_FRAME = 1048574   # Blender's last frame (MAXFRAME): a key cannot go past it
MAX_METRES = 1e4      # a joint further from the origin is no capture of a person


def _frame(v):
    """Whether v is a frame number a result may hold: whole, 0 .. MAX_FRAME."""
    return _whole(v, 0) and v <= MAX_FRAME


def _rotation(v, shape):
    """Whether a checked-shape rotation entry is one: a quaternion of length
    well above 0 (it is normalised), or a matrix of determinant near 1."""
    m = np.asarray(v, dtype=float)
    if shape == (4,):
        return float(np.linalg.norm(m)) > 1e-6
    return abs(float(np.linalg.det(m.reshape(3, 3))) - 1.0) < 0.1


def _whole(v, least):
    """v is an int (not a bool) >= least."""
    return isinstance(v, int) and not isinstance(v, bool) and v >= least


def _finite(v):
    """v is a finite int or float (not a bool)."""
    return isinstance(v, (int, float)) and not isinstance(v, bool) and np.isfinite(v)


def _shape(v):
    """The shape of a list of finite numbers, or of a list of such lists of one
    length; None for anything else."""
    if isinstance(v, list) and v and all(_finite(x) for x in v):
        return (len(v),)
    if isinstance(v, list) and v and all(isinstance(r, list) and r and all(_finite(x) for x in r)
                                         for r in v) and len({len(r) for r in v}) == 1:
        return (len(v), len(v[0]))
    return None


def result_arrays(data, names):
    """Arrays of a result over joints `names` (in that order).

    Returns
    -------
    dict with t (T',) int, reference_frame (T',) int, error (T',),
    part_error (T', P) (NaN where missing), part_tilt (T', P) the parts' angles
    from the up (NaN where missing; all NaN in a result written before they
    were), domain (T',) the domain error or None (registered without
    criteria), positions (T', J, 3),
    reference_positions (T', J, 3) or None, rotations (T', J, 3, 3) or None
    (from an optional per-frame ``"rotations": {joint: 3x3 or [w, x, y, z]}``).
    """
    frames = sorted(data["frames"], key=lambda f: f["t"])
    parts = data["parts"]
    t = np.array([f["t"] for f in frames], dtype=np.intp)   # unique: check_result
    pos = np.array([[f["positions"][n] for n in names] for f in frames], dtype=float)
    ref = None
    if all("reference_positions" in f for f in frames):
        ref = np.array([[f["reference_positions"][n] for n in names] for f in frames],
                       dtype=float)
    rots = None
    if all("rotations" in f for f in frames):
        raw = np.array([[f["rotations"][n] for n in names] for f in frames], dtype=float)
        rots = rot.quat_to_matrix(raw) if raw.shape[-1] == 4 else raw.reshape(
            raw.shape[:2] + (3, 3))
    part_error = np.array([[f.get("part_error_deg", {}).get(p, np.nan) for p in parts]
                           for f in frames], dtype=float)
    part_tilt = np.array([[f.get("part_tilt_deg", {}).get(p, np.nan) for p in parts]
                          for f in frames], dtype=float)
    domain = None
    if all("domain_error_deg" in f for f in frames):
        domain = np.array([f["domain_error_deg"] for f in frames], dtype=float)
    return {"t": t, "reference_frame": np.array([f["reference_frame"] for f in frames],
                                                 dtype=np.intp), "part_tilt": part_tilt,
            "domain": domain,
            "error": np.array([f["error_deg"] for f in frames], dtype=float),
            "part_error": part_error, "positions": pos, "reference_positions": ref,
            "rotations": rots}
