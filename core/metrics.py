"""Accuracy and speed measures of a registration against ground truth (§8).

Pure reductions over arrays, so that every figure the bench prints can be
checked by hand:

* :func:`summary` -- mean / min / max / s.d. of a series (Fig. 10 reports
  mean 7°, range 2–15°, s.d. 2.6° for the best candidate);
* :func:`best_candidate_error` -- the §8.2 measure: per video frame, the least
  mean-over-parts d_B among the valid posture candidates;
* :func:`error_agreement` -- computed error eps_t' against the true one
  (mean absolute difference, Pearson correlation);
* :func:`pixel_errors`, :func:`group_errors` -- Table 1's 2-D joint position
  errors, per joint and per joint group;
* :func:`correspondence_error` -- |C - C_true| in reference frames;
* :func:`match_boundaries`, :func:`boundary_error` -- Table 2's segment
  boundary error in video frames, boundaries paired in order;
* :func:`throughput` -- video frames per second per stage.

d_B itself (per part, in degrees) is the body model's
(:meth:`sportsreg.core.body.Body.posture_error`); this module only reduces it.
"""

import numpy as np

from .errors import InputError

__all__ = ["summary", "mean_part_error", "best_candidate_error", "pearson",
           "error_agreement", "pixel_errors", "group_errors", "correspondence_error",
           "match_boundaries", "boundary_error", "throughput"]


def _finite(name, a, ndim=None):
    a = np.asarray(a, dtype=float)
    if ndim is not None and a.ndim != ndim:
        raise InputError(f"{name} must be {ndim}-D, got shape {a.shape}")
    if not np.all(np.isfinite(a)):
        bad = np.argwhere(~np.isfinite(a))[0]
        raise InputError(f"{name} is not finite at index {tuple(int(i) for i in bad)}")
    return a


def summary(values):
    """Mean, min, max and standard deviation of a series.

    Parameters
    ----------
    values : (N,) array_like of float, N >= 1, all finite.

    Returns
    -------
    dict with float ``mean``, ``min``, ``max``, ``sd`` (population standard
    deviation, ddof = 0) and int ``n``.
    """
    v = _finite("values", values).ravel()
    if v.size == 0:
        raise InputError("summary of an empty series")
    return {"mean": float(v.mean()), "min": float(v.min()), "max": float(v.max()),
            "sd": float(v.std()), "n": int(v.size)}


def mean_part_error(part_error, parts=None):
    """d_B of whole postures: the mean over body parts.

    Parameters
    ----------
    part_error : (..., P) array_like, per-part d_B in degrees.
    parts : (P2,) int or bool, optional; only these parts count.

    Returns
    -------
    (...,) ndarray of float, degrees.
    """
    e = np.asarray(part_error, dtype=float)
    if e.ndim < 1 or e.shape[-1] < 1:
        raise InputError(f"part_error must be (..., P) with P >= 1, got shape {e.shape}")
    if parts is not None:
        sel = np.asarray(parts)
        sel = sel if sel.dtype == bool else sel.astype(np.intp)
        e = e[..., sel]
        if e.shape[-1] < 1:
            raise InputError("no parts selected")
    return e.mean(axis=-1)


def best_candidate_error(part_error, valid=None):
    """The §8.2 algorithmic error: the candidate closest to the truth, per frame.

    Parameters
    ----------
    part_error : (T', K, P) array_like
        d_B per part (degrees) between each posture candidate and the true
        posture; entries of invalid candidates are ignored (may be NaN).
    valid : (T', K) bool, optional
        Which candidates exist (default: all).

    Returns
    -------
    error : (T',) ndarray of float
        min over valid k of the mean over parts, degrees.
    best : (T',) ndarray of intp
        The index k attaining it.

    Raises
    ------
    InputError
        A frame without any valid candidate, or a valid candidate with a
        non-finite error (the frame is named).
    """
    e = np.asarray(part_error, dtype=float)
    if e.ndim != 3:
        raise InputError(f"part_error must be (T', K, P), got shape {e.shape}")
    v = np.ones(e.shape[:2], dtype=bool) if valid is None else np.asarray(valid, dtype=bool)
    if v.shape != e.shape[:2]:
        raise InputError(f"valid must be {e.shape[:2]}, got {v.shape}")
    empty = ~v.any(axis=1)
    if empty.any():
        raise InputError(f"video frame {int(np.argmax(empty))} has no valid candidate")
    m = e.mean(axis=2)
    bad = v & ~np.isfinite(m)
    if bad.any():
        t, k = np.argwhere(bad)[0]
        raise InputError(f"candidate {k} of video frame {t} has a non-finite error")
    m = np.where(v, m, np.inf)
    best = np.argmin(m, axis=1).astype(np.intp)
    return m[np.arange(len(m)), best], best


def pearson(a, b):
    """Pearson correlation of two (N,) series; NaN when either is constant or N < 2."""
    a = _finite("a", a, 1)
    b = _finite("b", b, 1)
    if a.shape != b.shape:
        raise InputError(f"series differ in length: {a.shape[0]} and {b.shape[0]}")
    if a.size < 2:
        return float("nan")
    da, db = a - a.mean(), b - b.mean()
    den = np.sqrt(np.sum(da * da) * np.sum(db * db))
    scale = max(np.abs(a).max(), np.abs(b).max(), 1.0)
    if den <= 1e-12 * scale * scale * a.size:
        return float("nan")
    return float(np.clip(np.sum(da * db) / den, -1.0, 1.0))


def error_agreement(computed, true):
    """How well the computed posture error eps_t' follows the true one.

    Parameters
    ----------
    computed : (T',) degrees, the registration's eps_t'.
    true : (T',) degrees, d_B between the true posture and the reference
        posture at the true C(t').

    Returns
    -------
    dict: ``mad`` mean |computed - true|, ``bias`` mean (computed - true),
    ``pearson`` correlation (NaN when either series is constant).
    """
    c = _finite("computed", computed, 1)
    t = _finite("true", true, 1)
    if c.shape != t.shape:
        raise InputError(f"computed has {c.size} frames, true {t.size}")
    if c.size == 0:
        raise InputError("no frames")
    return {"mad": float(np.abs(c - t).mean()), "bias": float((c - t).mean()),
            "pearson": pearson(c, t)}


def pixel_errors(estimated, true):
    """Image distances between estimated and true joint projections.

    Parameters
    ----------
    estimated, true : (T', J, 2) pixel coordinates (e.g. ``Camera.project``).

    Returns
    -------
    (T', J) ndarray of float, pixels.
    """
    e = _finite("estimated", estimated)
    t = _finite("true", true)
    if e.shape != t.shape or e.shape[-1:] != (2,):
        raise InputError(f"estimated {e.shape} and true {t.shape} must both be (T', J, 2)")
    return np.linalg.norm(e - t, axis=-1)


def placement_split(estimated, true):
    """Split 2-D joint errors into the body's placement and its posture.

    The placement error of a frame is the distance between the mean of its
    estimated joints and the mean of the true ones (where the whole body is
    put in the image); the posture error of a joint is its distance once
    that mean offset is taken away (how the body's own shape differs).

    Parameters
    ----------
    estimated, true : (T', J, 2) pixel coordinates.

    Returns
    -------
    placement : (T',) ndarray of float, pixels.
    posture : (T', J) ndarray of float, pixels.
    """
    pixel_errors(estimated, true)                    # checks shapes and values
    d = np.asarray(estimated, dtype=float) - np.asarray(true, dtype=float)
    offset = d.mean(axis=1, keepdims=True)
    return np.linalg.norm(offset[:, 0], axis=-1), np.linalg.norm(d - offset, axis=-1)


def group_errors(errors, groups):
    """Mean and s.d. of per-joint errors over groups of joints (Table 1).

    Parameters
    ----------
    errors : (T', J) array_like, e.g. from :func:`pixel_errors`.
    groups : dict str -> sequence of int
        Joint indices of each group; an empty group is an error.

    Returns
    -------
    dict str -> {"mean": float, "sd": float}, one entry per group (all of the
    group's joints over all frames pooled), plus ``"all"`` over every joint.
    """
    e = _finite("errors", errors, 2)
    out = {}
    for name, idx in groups.items():
        idx = np.asarray(list(idx), dtype=np.intp)
        if idx.size == 0:
            raise InputError(f"joint group {name!r} is empty")
        if idx.min() < 0 or idx.max() >= e.shape[1]:
            raise InputError(f"joint group {name!r} has an index outside 0..{e.shape[1] - 1}")
        v = e[:, idx]
        out[name] = {"mean": float(v.mean()), "sd": float(v.std())}
    out["all"] = {"mean": float(e.mean()), "sd": float(e.std())}
    return out


def correspondence_error(C, C_true, frames=None):
    """|C(t') - C_true(t')| in reference frames.

    Parameters
    ----------
    C : (T',) estimated reference frame per video frame.
    C_true : (T',) true (possibly fractional) reference frames.
    frames : (T',) bool, optional
        Frames that count (e.g. those where the performer moves: where a
        still performer matches a still reference, the true C is arbitrary).

    Returns
    -------
    dict: ``mean``, ``max`` (floats; NaN when no frame counts), ``frames``
    (int, how many counted), ``per_frame`` ((T',) ndarray, every frame).
    """
    c = _finite("C", C, 1)
    t = _finite("C_true", C_true, 1)
    if c.shape != t.shape or c.size == 0:
        raise InputError(f"C has {c.size} frames, C_true {t.size}; they must agree (>= 1)")
    d = np.abs(c - t)
    use = np.ones(d.shape, dtype=bool) if frames is None else np.asarray(frames, dtype=bool)
    if use.shape != d.shape:
        raise InputError(f"frames must be ({d.size},) bool, got shape {use.shape}")
    if not use.any():
        return {"mean": float("nan"), "max": float("nan"), "frames": 0, "per_frame": d}
    return {"mean": float(d[use].mean()), "max": float(d[use].max()),
            "frames": int(use.sum()), "per_frame": d}


def _frames_1d(name, b):
    b = _finite(name, b, 1)
    if np.any(np.diff(b) < 0):
        raise InputError(f"{name} must be in increasing order, got {b.tolist()}")
    return b


def match_boundaries(estimated, true):
    """Pair boundaries in order.

    Equal counts pair the k-th with the k-th. Otherwise every boundary of the
    shorter list is paired with one of the longer list, keeping the order,
    so that the sum of |differences| is least (a small DP); the rest stay
    unpaired.

    Parameters
    ----------
    estimated, true : (B1,), (B2,) increasing video frames.

    Returns
    -------
    (M, 2) ndarray of intp: indices (into estimated, into true) of the pairs,
    M = min(B1, B2), increasing in both columns.
    """
    e = _frames_1d("estimated", estimated)
    t = _frames_1d("true", true)
    if e.size == t.size:
        k = np.arange(e.size, dtype=np.intp)
        return np.stack([k, k], axis=1)
    swap = e.size > t.size
    short, long_ = (t, e) if swap else (e, t)
    n, m = short.size, long_.size
    # D[i, j]: least cost pairing short[:i] into long_[:j]
    big_d = np.full((n + 1, m + 1), np.inf)
    big_d[0, :] = 0.0
    for i in range(1, n + 1):
        for j in range(i, m + 1):
            big_d[i, j] = min(big_d[i, j - 1],
                              big_d[i - 1, j - 1] + abs(short[i - 1] - long_[j - 1]))
    pairs = []
    i, j = n, m
    while i > 0:
        if j > i and big_d[i, j] == big_d[i, j - 1]:
            j -= 1
        else:
            pairs.append((i - 1, j - 1))
            i, j = i - 1, j - 1
    pairs = np.array(pairs[::-1], dtype=np.intp).reshape(-1, 2)
    return pairs[:, ::-1].copy() if swap else pairs


def boundary_error(estimated, true):
    """Segment boundary error in video frames (Table 2), boundaries paired in order.

    Parameters
    ----------
    estimated, true : increasing video frames (B1,), (B2,).

    Returns
    -------
    dict: ``per_boundary`` (M,) list of |est - true| of the pairs,
    ``mean``, ``max`` (NaN when nothing pairs), ``estimated``, ``true`` (the
    counts B1, B2).
    """
    e = _frames_1d("estimated", estimated)
    t = _frames_1d("true", true)
    pairs = match_boundaries(e, t)
    d = np.abs(e[pairs[:, 0]] - t[pairs[:, 1]]) if len(pairs) else np.zeros(0)
    return {"per_boundary": d.tolist(),
            "mean": float(d.mean()) if d.size else float("nan"),
            "max": float(d.max()) if d.size else float("nan"),
            "estimated": int(e.size), "true": int(t.size)}


def throughput(n_frames, seconds):
    """Video frames registered per second, per stage.

    Parameters
    ----------
    n_frames : int >= 1, video frames T'.
    seconds : dict str -> float, wall time of each stage (and ``"total"``).

    Returns
    -------
    dict str -> float frames per second (inf for a stage that took no time).
    """
    if int(n_frames) != n_frames or n_frames < 1:
        raise InputError(f"n_frames must be a whole number >= 1, got {n_frames!r}")
    out = {}
    for name, s in seconds.items():
        s = float(s)
        if not (np.isfinite(s) and s >= 0):
            raise InputError(f"seconds[{name!r}] must be a non-negative number, got {s!r}")
        out[name] = float(n_frames) / s if s > 0 else float("inf")
    return out
