"""``spcp score CAPTURE --target CLOUD [--json]``: f1 (Eq. 26) and painted-region IoU.

Scores any capture (booth or real) against a target cloud with the optimizer's own f1
(:mod:`spcp.planning.score`): the capture's post colors against the target matched by nearest
neighbour. A target may be another capture folder (its post cloud is used). The post cloud is
first registered onto the pre cloud (the frame the target and the trajectory are in) and its
exposure corrected, as ``spcp ingest`` does (``spcp.ingest.rig``; ``--register none``,
``--exposure none``); clouds recorded as frames are averaged (``--frames``).
"""
from __future__ import annotations

import argparse


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("capture", metavar="CAPTURE", help="an spcp-capture/1 folder")
    parser.add_argument("--target", required=True, metavar="CLOUD",
                        help="target cloud (.ply/.pcd/.bag) or a capture folder (its post)")
    parser.add_argument("--delta", type=float, default=None, metavar="D",
                        help="painted-region threshold, RGB distance 0-1 (default 0.1)")
    parser.add_argument("--json", action="store_true", help="print JSON")
    parser.add_argument("--register", choices=("auto", "none"), default="auto",
                        help="align the post cloud onto the pre cloud first (auto, the "
                             "default: kept as it is when the motion is below noise) or not")
    parser.add_argument("--exposure", choices=("gain", "gain-offset", "matrix", "none"),
                        default="gain",
                        help="fit the post exposure to the pre exposure where the spray "
                             "cannot have reached (default gain) or not")
    parser.add_argument("--frames", type=int, default=10, metavar="N",
                        help="average up to N frames of each cloud (default 10)")


def run(args: argparse.Namespace) -> int:
    import json
    from pathlib import Path

    from spcp._plumbing.errors import InputError
    import numpy as np

    from spcp.ingest.capture import load_capture
    from spcp.ingest.clouds import load_cloud
    from spcp.ingest.coverage import nearest_pre_index
    from spcp.ingest.rig import check_capture
    from spcp.planning.objective import match_target
    from spcp.planning.score import PAINTED_DELTA, score_capture, score_colors

    delta = PAINTED_DELTA if args.delta is None else args.delta
    if not 0 < delta < 2:
        raise InputError("--delta", f"must be in (0, 2), got {delta}")
    if args.frames < 1:
        raise InputError("--frames", f"must be at least 1, got {args.frames}")
    t = Path(args.target)
    target = load_capture(t, frames=args.frames).post if t.is_dir() else load_cloud(t)
    if len(target.points_m) == 0:
        raise InputError(t, "the target cloud is empty")
    cap = check_capture(load_capture(args.capture, frames=args.frames),
                        register=args.register, exposure=args.exposure)
    if cap.rig is None or not cap.rig.changed:
        s = score_capture(args.capture, target.points_m, target.colors, delta=delta)
    else:
        # the post cloud registered, re-exposed or averaged (spcp.ingest.rig): scored as
        # score_capture scores a capture's files (its base from the nearest pre point, the
        # target matched to its points), on the checked clouds; the booth's per-point noise
        # floor does not apply to them
        post = cap.post
        base = cap.pre.colors[nearest_pre_index(cap.pre, post.points_m)]
        want, dist = match_target(post.points_m, target.points_m, target.colors)
        s = score_colors(post.colors, base, want, delta=delta)
        s["target_match_median_mm"] = float(1e3 * np.median(dist))
    s["registered"] = bool(cap.rig is not None and cap.rig.to_dict()["registration"]["applied"])
    if args.json:
        print(json.dumps(s, indent=1))
    else:
        line = (f"f1 {s['f1']:.4f}, painted-region IoU {s['iou']:.3f} "
                f"({s['painted_points']} painted, target {s['target_painted_points']}, "
                f"of {s['n']} points)")
        if "noise_floor_f1" in s:
            line += f"; sensor noise floor f1 {s['noise_floor_f1']:.4f}"
        if s["registered"]:
            line += "; post registered onto pre"
        print(line)
    return 0
