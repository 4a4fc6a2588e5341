"""Domain criteria: the posture error mapped to what matters in a sport (paper §10).

The paper's posture error weighs every part alike and counts every degree. Its
§10 asks for the error to be mapped by domain knowledge: in Taichi the torso
should be upright, so a small error there is a major one, while the knees may
bend more or less ("high stance" or "low stance"). A criteria file says so:

* per part, a ``weight`` and a ``tolerance_deg``: the part's error counts only
  beyond its tolerance, weighted;
* ``tilt`` rules: a part's axis (from its joint towards its end) must stay
  within a range of angles from the world's up, whatever the expert does
  (0° is upright, 90° level, 180° pointing down).

The domain error of a frame is the weighted mean of the parts' excess errors
and the tilt rules' violations, in degrees (0 where every part is within its
tolerance and every rule is kept)::

    {"schema": "sportsreg.criteria/1",
     "name": "Taichi",
     "default": {"weight": 1, "tolerance_deg": 0},
     "parts": {"torso": {"weight": 3}, "left_shank": {"tolerance_deg": 20}},
     "tilt": [{"part": "torso", "range_deg": [0, 10], "weight": 3}]}

Part names are the body's (``result.json``'s ``parts``). Bundled files are
``core/data/criteria_*.json`` and are named by their name alone (``taichi``),
which is looked up there before anywhere else.
"""

import math
import os
from dataclasses import dataclass

import numpy as np

from .errors import InputError
from .io import read_json

__all__ = ["SCHEMA", "Criteria", "DomainErrors", "criteria_files", "criteria_path",
           "load_criteria", "criteria_from_dict", "domain_errors"]

SCHEMA = "sportsreg.criteria/1"
_DATA = os.path.join(os.path.dirname(__file__), "data")
_KEYS = {"schema", "name", "description", "default", "parts", "tilt"}
_PART_KEYS = {"weight", "tolerance_deg"}
_TILT_KEYS = {"part", "range_deg", "weight"}
_MAX_WEIGHT = 1e6   # a sum of weights stays finite


def criteria_files():
    """{name: path} of the bundled criteria files (``criteria_NAME.json``)."""
    return {f[len("criteria_"):-len(".json")]: os.path.join(_DATA, f)
            for f in sorted(os.listdir(_DATA))
            if f.startswith("criteria_") and f.endswith(".json")}


def criteria_path(text):
    """The file of a criteria argument: a bundled name's file, else `text` as given."""
    text = os.fspath(text)
    return criteria_files().get(text, text)


@dataclass(frozen=True, eq=False)
class Criteria:
    """Criteria resolved against a body's parts.

    Attributes
    ----------
    name : str; source : the file.
    parts : (P,) part names, in the body's order.
    weight, tolerance_deg : (P,) per part.
    tilt_part : (U,) intp part of each tilt rule; tilt_range_deg : (U, 2) its
        allowed angles from the world's up; tilt_weight : (U,).
    """
    name: str
    source: str
    parts: tuple
    weight: np.ndarray
    tolerance_deg: np.ndarray
    tilt_part: np.ndarray
    tilt_range_deg: np.ndarray
    tilt_weight: np.ndarray

    def to_dict(self):
        """The rules as result.json's ``summary.domain`` carries them."""
        return {"name": self.name, "source": self.source,
                "parts": {p: {"weight": float(w), "tolerance_deg": float(t)}
                          for p, w, t in zip(self.parts, self.weight, self.tolerance_deg)},
                "tilt": [{"part": self.parts[p], "range_deg": [float(lo), float(hi)],
                          "weight": float(w)}
                         for p, (lo, hi), w in zip(self.tilt_part, self.tilt_range_deg,
                                                   self.tilt_weight)]}


@dataclass(frozen=True, eq=False)
class DomainErrors:
    """What :func:`domain_errors` finds.

    total_deg : (T,) the domain error of each frame.
    excess_deg : (T, P) each part's error beyond its tolerance (unweighted).
    violation_deg : (T, U) how far each tilt rule's part is outside its range.
    tilt_deg : (T, U) the rule's part's angle from the world's up.
    """
    total_deg: np.ndarray
    excess_deg: np.ndarray
    violation_deg: np.ndarray
    tilt_deg: np.ndarray


def _number(value, what, source, *, low=0.0, high=math.inf):
    try:
        ok = not isinstance(value, bool) and isinstance(value, (int, float)) \
            and math.isfinite(value) and low <= value <= high
    except OverflowError:          # an integer of hundreds of digits
        ok = False
    if not ok:
        span = f">= {low:g}" if high == math.inf else f"in [{low:g}, {high:g}]"
        shown = repr(value) if len(repr(value)) <= 40 else repr(value)[:37] + "..."
        raise InputError(f"{what} must be a number {span}, got {shown}", source=source)
    return float(value)


def _unknown(keys, allowed, where, source):
    extra = sorted(set(keys) - allowed)
    if extra:
        raise InputError(f"{where} has unknown key {extra[0]!r} (known: "
                         f"{', '.join(sorted(allowed))})", source=source)


def load_criteria(path, parts):
    """Read a criteria file (or a bundled one by name) for parts (P,) -> Criteria.

    InputError naming the file and the entry when it is not valid, or names a
    part the body does not have.
    """
    path = criteria_path(path)
    if not os.path.exists(path):
        raise InputError("no such criteria file (bundled: "
                         f"{', '.join(criteria_files()) or 'none'})", source=path)
    return criteria_from_dict(read_json(path, "criteria", unique_keys=True), parts, source=path)


def criteria_from_dict(data, parts, *, source="criteria"):
    """A criteria dict (the file's content) for parts (P,) -> Criteria."""
    if not isinstance(data, dict) or data.get("schema") != SCHEMA:
        got = data.get("schema") if isinstance(data, dict) else type(data).__name__
        raise InputError(f"not a {SCHEMA} file (schema {got!r})", source=source)
    _unknown(data, _KEYS, "the file", source)
    parts = tuple(parts)
    index = {p: k for k, p in enumerate(parts)}

    def part_index(name, where):
        if not isinstance(name, str) or name not in index:
            raise InputError(f"{where}: no part {name!r} in this body (its parts: "
                             f"{', '.join(parts)})", source=source)
        return index[name]

    def rule(entry, where, base):
        if not isinstance(entry, dict):
            raise InputError(f"{where} must be an object, got {entry!r}", source=source)
        _unknown(entry, _PART_KEYS, where, source)
        return (_number(entry.get("weight", base[0]), f"{where}.weight", source,
                        high=_MAX_WEIGHT),
                _number(entry.get("tolerance_deg", base[1]), f"{where}.tolerance_deg",
                        source, high=180.0))

    default = rule(data.get("default", {}), "default", (1.0, 0.0))
    weight = np.full(len(parts), default[0])
    tolerance = np.full(len(parts), default[1])
    given = data.get("parts", {})
    if not isinstance(given, dict):
        raise InputError(f"parts must be an object of part names, got {given!r}",
                         source=source)
    for name, entry in given.items():
        p = part_index(name, f"parts.{name}")
        weight[p], tolerance[p] = rule(entry, f"parts.{name}", default)
    tilts = data.get("tilt", [])
    if not isinstance(tilts, list):
        raise InputError(f"tilt must be a list of rules, got {tilts!r}", source=source)
    tilt_part, tilt_range, tilt_weight = [], [], []
    for k, entry in enumerate(tilts):
        where = f"tilt[{k}]"
        if not isinstance(entry, dict):
            raise InputError(f"{where} must be an object, got {entry!r}", source=source)
        _unknown(entry, _TILT_KEYS, where, source)
        for key in ("part", "range_deg"):
            if key not in entry:
                raise InputError(f"{where} has no {key!r}", source=source)
        p = part_index(entry["part"], where)
        if p in tilt_part:
            raise InputError(f"{where}: a second tilt rule for part {entry['part']!r} (one "
                             "range per part)", source=source)
        tilt_part.append(p)
        span = entry["range_deg"]
        if not isinstance(span, list) or len(span) != 2:
            raise InputError(f"{where}.range_deg must be [low, high] degrees from the up, got "
                             f"{span!r}", source=source)
        lo, hi = (_number(v, f"{where}.range_deg", source, high=180.0) for v in span)
        if lo > hi:
            raise InputError(f"{where}.range_deg must be [low, high] with low <= high, got "
                             f"{span!r}", source=source)
        tilt_range.append((lo, hi))
        tilt_weight.append(_number(entry.get("weight", 1.0), f"{where}.weight", source,
                                   high=_MAX_WEIGHT))
    if weight.sum() + sum(tilt_weight) <= 0:
        raise InputError("every weight is 0: nothing would count", source=source)
    name = data.get("name", os.path.splitext(os.path.basename(source))[0])
    if not isinstance(name, str) or not name.strip():
        raise InputError(f"name must be a non-empty string, got {name!r}", source=source)
    if not isinstance(data.get("description", ""), str):
        raise InputError(f"description must be a string, got {data['description']!r}",
                         source=source)
    return Criteria(name=name, source=source, parts=parts, weight=weight,
                    tolerance_deg=tolerance, tilt_part=np.array(tilt_part, dtype=np.intp),
                    tilt_range_deg=np.array(tilt_range, dtype=float).reshape(-1, 2),
                    tilt_weight=np.array(tilt_weight, dtype=float))


def domain_errors(criteria, part_error_deg, tilt_deg):
    """Criteria, (T, P) part errors, (T, P) parts' angles from the up -> DomainErrors.

    A part's error (or a tilt rule's tilt) that is NaN, not known on that
    frame, leaves its excess (violation) NaN, and the frame's total NaN
    unless its weight is 0.
    """
    part_error_deg = np.asarray(part_error_deg, dtype=float)
    tilt_deg = np.asarray(tilt_deg, dtype=float)
    n_parts = len(criteria.parts)
    if part_error_deg.ndim != 2 or part_error_deg.shape[1] != n_parts \
            or tilt_deg.shape != part_error_deg.shape:
        raise ValueError(f"part errors and tilts must be (T, {n_parts}), got "
                         f"{part_error_deg.shape} and {tilt_deg.shape}")
    excess = np.maximum(part_error_deg - criteria.tolerance_deg, 0.0)
    tilt = tilt_deg[:, criteria.tilt_part]
    lo, hi = criteria.tilt_range_deg.T
    violation = np.maximum(np.maximum(lo - tilt, tilt - hi), 0.0)
    parts, rules = criteria.weight > 0, criteria.tilt_weight > 0
    total = ((excess[:, parts] * criteria.weight[parts]).sum(1)
             + (violation[:, rules] * criteria.tilt_weight[rules]).sum(1)) \
        / (criteria.weight.sum() + criteria.tilt_weight.sum())
    return DomainErrors(total_deg=total, excess_deg=excess, violation_deg=violation,
                        tilt_deg=tilt)
