"""`sportsreg bench order`: skipped and repeated segments found (paper §10, third limitation).

No take in the mocap data skips or repeats a segment, so the clips are made from
the bench's Blender renders of real takes: the performer's frames of one segment
(where the true C crosses the reference's boundaries) left out, or played twice.
Every such clip, and the clip as it is, goes through :func:`.pipeline.find_order`;
the order found is compared with the order the edit made. With ``--register`` the
repeat and the skip of one segment are also registered, with and without
``--free-order``, and measured against the truth.
"""

import time

import numpy as np

# the real golf takes and kick 10_02 (open ends), the warped golf and pitch renders
ORDER_CASES = ("golf_take_02", "golf_take_03", "golf_take_04", "golf_take_05",
               "golf_take_06", "golf_warp_side", "golf_warp_face", "kick_take_02", "pitch_warp")


def segment_frames(C_true, boundaries):
    """(S + 1,) the video frame each reference segment starts at under the true C, and
    the clip's length last."""
    C_true = np.asarray(C_true, dtype=float)
    out = [0] + [int(np.argmax(C_true >= b)) if np.any(C_true >= b) else len(C_true)
                 for b in boundaries[1:-1]]
    return np.array(out + [len(C_true)])


def edits(C_true, boundaries, *, min_frames=3):
    """{name: ((T2,) video frames kept, in order, (T2,) bool the frames the edit moves,
    the segments the clip performs)}: the clip as it is, each segment of at least
    `min_frames` frames played twice ('repeat s': its second play moves) and left out
    ('skip s': what comes after it moves). Names number segments from 1. The clip as
    it is performs the segments from the one its true C starts in to the one it ends
    in (with open ends a clip may cover part of the reference), each once."""
    b = segment_frames(C_true, boundaries)
    n = len(C_true)
    seg_of = np.searchsorted(boundaries[1:-1], np.asarray(C_true)[[0, -1]], side="right")
    base = tuple(range(int(seg_of[0]), int(seg_of[1]) + 1))
    out = {"as is": (np.arange(n), np.zeros(n, dtype=bool), base)}
    for s in range(len(b) - 1):
        length = b[s + 1] - b[s]
        if length < min_frames or s not in base:
            continue
        at = base.index(s)
        keep = np.concatenate([np.arange(b[s + 1]), np.arange(b[s], n)])
        out[f"repeat {s + 1}"] = (keep, np.isin(np.arange(len(keep)),
                                                np.arange(b[s + 1], b[s + 1] + length)),
                                  base[:at + 1] + base[at:])
        if n - length >= 8:
            keep = np.concatenate([np.arange(b[s]), np.arange(b[s + 1], n)])
            out[f"skip {s + 1}"] = (keep, np.arange(len(keep)) >= b[s],
                                    base[:at] + base[at + 1:])
    return out


def _case_data(name, cache):
    from . import bench
    case = bench.CASES[name]
    folder = bench.prepare_case(case, cache, log=lambda *a: None)
    data = bench.load_case(case, folder)
    data["reference"] = bench._reference_for(data["reference"], data["performer"])
    return case, data


def _clip(data, keep):
    out = dict(data)
    out["masks"] = data["masks"][keep]
    out["performer"] = data["performer"].frames(keep)
    out["C_true"] = data["C_true"][keep]
    return out


def run_order(args):
    """The suite: one line per clip, a summary per case and over all."""
    from ..core.body import Body
    from ..core.boundaries import reference_boundaries
    from ..core.io import write_json
    from ..core.pipeline import Config, find_order
    from . import bench
    names = list(args.case or ORDER_CASES)
    bench.check_case_names(names)
    jump = Config.jump_weight if args.jump_weight is None else args.jump_weight
    reach = Config.max_jump if args.max_jump is None else args.max_jump
    out = {"schema": bench.BENCH_SCHEMA, "suite": "order", "git_commit": bench._git_commit(),
           "jump_weight": jump, "max_jump": reach, "cases": {}}
    print(f"segment order (--free-order, jump weight {jump:g}, max jump {reach}) on clips made "
          "from the bench's renders: a segment played twice or left out; found vs the true C's "
          "order")
    total = {"as is": [0, 0], "repeat": [0, 0], "skip": [0, 0]}
    for name in names:
        case, data = _case_data(name, args.cache)
        config = Config(preset="fast", jump_weight=jump, max_jump=reach, free_order=True,
                        **dict(case.config))
        reference = data["reference"]
        body = Body.from_skeleton(reference.skeleton)
        rb = reference_boundaries(reference, params=config.refine.boundary_params())
        rows = []
        print(f"{name}: {len(rb) - 1} reference segments (boundaries {rb.tolist()})")
        for label, (keep, _, want) in edits(data["C_true"], rb).items():
            t0 = time.perf_counter()
            got = find_order(reference, body, data["masks"][keep], data["camera"], config, rb)
            seconds = time.perf_counter() - t0
            ok = got.segments == want
            kind = label if label == "as is" else label.split()[0]
            total[kind][0] += ok
            total[kind][1] += 1
            rows.append({"clip": label, "frames": len(keep), "true": list(want),
                         "found": list(got.segments), "correct": bool(ok),
                         "C_error_frames": float(np.mean(np.abs(got.path - data["C_true"][keep]))),
                         "seconds": seconds})
            print(f"  {label:<10} {len(keep):4d} frames  true {_seq(want):<22} found "
                  f"{_seq(got.segments):<22} {'ok' if ok else 'MISSED'}  ({seconds:.1f} s)")
        out["cases"][name] = {"boundaries": rb.tolist(), "clips": rows}
        if args.register:
            out["cases"][name]["registration"] = _register_pair(case, data, rb, args, jump, reach)
    print("correct: " + ", ".join(f"{k} {v[0]} of {v[1]}" for k, v in total.items()))
    out["correct"] = {k: {"correct": v[0], "clips": v[1]} for k, v in total.items()}
    if args.json:
        write_json(args.json, out)
    return 0


def _seq(segments):
    return " ".join(str(s + 1) for s in segments)


def _register_pair(case, data, rb, args, jump, reach):
    """Register one segment's repeat and skip with and without --free-order, under the
    true camera or (--estimate-camera) stage 1's -> figures."""
    from ..core import metrics as mt
    from ..core.pipeline import Config, fit_camera, register
    from . import bench
    clips = edits(data["C_true"], rb)
    # the second segment (the first one holds the address a golfer may hold at will)
    s = 2 if len(rb) > 3 else 1
    found = {}
    for label in (f"repeat {s}", f"skip {s}"):
        if label not in clips:
            continue
        keep, moved, _ = clips[label]
        clip = _clip(data, keep)
        perf = clip["performer"]
        camera, fit = clip["camera"], {}
        if args.estimate_camera:
            # stage 1 as `sportsreg register` runs it (in the reference's order either way)
            camera = fit_camera(clip["reference"], clip["masks"], fps=clip["fps"],
                                config=Config(preset="fast", **dict(case.config)),
                                rng=args.seed).camera
            fit = {"camera": bench.camera_error(camera, clip["camera"])}
            print(f"    {label:<9} camera estimated: azimuth "
                  f"{fit['camera']['azimuth_error_deg']:+.1f} deg, scale "
                  f"{fit['camera']['scale_error_pct']:+.1f} %")
        for free in (False, True):
            config = Config(preset="fast", free_order=free, jump_weight=jump,
                            max_jump=reach, **dict(case.config))
            reg = register(clip["reference"], clip["masks"], camera=camera,
                           fps=clip["fps"], config=config, rng=args.seed)
            true_rot = bench.true_part_rotations(perf, reg.body)
            selected = mt.mean_part_error(reg.body.posture_error(reg.part_rotations, true_rot))
            ref_true = bench.reference_part_rotations(clip["reference"], reg.body,
                                                      clip["C_true"], clip["yaw_true_deg"])
            true_eps = mt.mean_part_error(reg.body.posture_error(ref_true, true_rot))
            c_err = np.abs(reg.C - clip["C_true"])
            fig = {"selected_deg": float(np.mean(selected)),
                   "C_error_frames": float(np.mean(c_err)),
                   "computed_vs_true_error": mt.error_agreement(reg.error_deg, true_eps),
                   # over the frames the edit moved (the second play; what follows a skip)
                   "moved": {"frames": int(moved.sum()),
                             "selected_deg": float(np.mean(selected[moved])),
                             "C_error_frames": float(np.mean(c_err[moved])),
                             "computed_deg": float(np.mean(reg.error_deg[moved])),
                             "true_deg": float(np.mean(true_eps[moved]))},
                   "order": None if reg.order is None else list(reg.order.segments), **fit}
            found[f"{label}, {'free' if free else 'in order'}"] = fig
            m = fig["moved"]
            print(f"    {label:<9} {'--free-order' if free else 'in order':<12} selected "
                  f"{fig['selected_deg']:5.1f} deg, C error {fig['C_error_frames']:5.1f} "
                  f"frames, eps vs true mean |diff| {fig['computed_vs_true_error']['mad']:4.1f}"
                  f" deg; on the {m['frames']} frames moved: C error {m['C_error_frames']:5.1f},"
                  f" eps {m['computed_deg']:4.1f} against a true {m['true_deg']:4.1f} deg")
    return found
