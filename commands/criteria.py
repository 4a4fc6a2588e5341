"""``sportsreg criteria``: a result's posture errors mapped by domain criteria (§10),
without registering again: a coach can try other weights, tolerances and tilt
rules on the same result."""

import csv

import numpy as np


def add_arguments(p):
    from ..core.criteria import criteria_files
    p.add_argument("result", metavar="RESULT.json", help="a result written by sportsreg register")
    p.add_argument("criteria", metavar="FILE|NAME",
                   help="a criteria file, or a bundled one by name: "
                        + ", ".join(criteria_files()))
    p.add_argument("--csv", metavar="OUT.csv",
                   help="also write per frame the domain error, each part's error beyond its "
                        "tolerance (excess:PART) and each tilt rule's violation (tilt:PART), "
                        "degrees")
    p.add_argument("--worst", type=int, default=5, metavar="N",
                   help="frames to name with the largest domain error (5)")


def run(args):
    from ..core.criteria import domain_errors, load_criteria
    from ..core.errors import InputError
    from ..core.io import atomic_path, check_output_file
    from ..core.report import domain_summary, load_result, result_arrays

    if args.worst < 0:
        raise InputError(f"--worst must be a whole number >= 0, got {args.worst}")
    if args.csv is not None and not args.csv.strip():
        raise InputError("--csv must name a file, got an empty name")
    out = (check_output_file(args.csv, "--csv", inputs=(args.result, args.criteria))
           if args.csv is not None else None)
    data = load_result(args.result)
    criteria = load_criteria(args.criteria, data["parts"])
    arrays = result_arrays(data, data["joints"])
    part_error, tilt = arrays["part_error"], arrays["part_tilt"]
    counted = [(part_error, np.flatnonzero(criteria.weight > 0), ""),
               (tilt, criteria.tilt_part[criteria.tilt_weight > 0],
                " (a result written before part tilts were recorded: register again)")]
    for name, (table, parts, hint) in zip(("part_error_deg", "part_tilt_deg"), counted):
        gaps = np.argwhere(np.isnan(table[:, parts]))
        if len(gaps):
            frame, k = gaps[0]
            raise InputError(f"video frame {arrays['t'][frame]} has no {name} for part "
                             f"{data['parts'][parts[k]]!r}{hint}", source=args.result)
    found = domain_errors(criteria, part_error, tilt)
    summary = domain_summary(criteria, found)
    _print(summary, found, arrays, args.worst)
    if out:
        with atomic_path(out, ".csv") as tmp:
            _write_csv(tmp, criteria, found, arrays)
        print(f"wrote {out}")
    return 0


def _print(summary, found, arrays, worst):
    n = len(found.total_deg)
    print(f"{summary['name']} ({summary['source']})")
    print(f"mean domain error {summary['mean_error_deg']:.1f} deg over {n} frames "
          f"(posture error {np.mean(arrays['error']):.1f} deg)")
    parts = sorted(summary["part_mean_excess_deg"].items(), key=lambda kv: -kv[1])
    shown = [f"{p} {v:.1f}" + (f" (x{summary['parts'][p]['weight']:g})"
                               if summary["parts"][p]["weight"] != 1 else "")
             for p, v in parts if v > 0.05 and summary["parts"][p]["weight"] > 0]
    print("mean error beyond tolerance, deg: " + (", ".join(shown) or "none"))
    for rule in summary["tilt"]:
        lo, hi = rule["range_deg"]
        print(f"tilt rule: {rule['part']} within {lo:g}-{hi:g} deg of the up: outside on "
              f"{rule['frames_outside']} of {n} frames (mean violation "
              f"{rule['mean_violation_deg']:.1f} deg)")
    if worst:
        order = np.argsort(-found.total_deg, kind="stable")[:worst]
        print("worst frames: " + ", ".join(f"{arrays['t'][k]} ({found.total_deg[k]:.1f} deg)"
                                          for k in order))


def _write_csv(path, criteria, found, arrays):
    # one tilt rule per part (load_criteria), so the columns' names are distinct
    columns = ([f"excess:{p}" for p in criteria.parts]
               + [f"tilt:{criteria.parts[p]}" for p in criteria.tilt_part])
    with open(path, "w", newline="", encoding="utf-8") as f:
        out = csv.writer(f)
        out.writerow(["t", "reference_frame", "domain_error_deg"] + columns)
        for k, t in enumerate(arrays["t"]):
            out.writerow([int(t), int(arrays["reference_frame"][k]),
                          f"{found.total_deg[k]:.3f}"]
                         + [f"{v:.3f}" for v in found.excess_deg[k]]
                         + [f"{v:.3f}" for v in found.violation_deg[k]])
