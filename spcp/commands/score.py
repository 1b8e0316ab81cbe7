"""``spcp score CAPTURE --target CLOUD [--json]``: f1 (Eq. 26) and painted-region IoU.

Scores any capture (booth or real) against a target cloud with the optimizer's own f1
(:mod:`spcp.planning.score`): the capture's post colors against the target matched by nearest
neighbour. A target may be another capture folder (its post cloud is used).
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


def run(args: argparse.Namespace) -> int:
    import json
    from pathlib import Path

    from spcp._plumbing.errors import InputError
    from spcp.ingest.capture import load_capture
    from spcp.ingest.clouds import load_cloud
    from spcp.planning.score import PAINTED_DELTA, score_capture

    delta = PAINTED_DELTA if args.delta is None else args.delta
    if not 0 < delta < 2:  # (NaN fails this too)
        raise InputError("--delta", f"must be in (0, 2), got {delta}")
    t = Path(args.target)
    target = load_capture(t).post if t.is_dir() else load_cloud(t)
    if len(target.points_m) == 0:
        raise InputError(t, "the target cloud is empty")
    # a target that does not lie on the capture's part is refused (score_capture checks)
    s = score_capture(args.capture, target.points_m, target.colors, delta=delta,
                      target_source=t)
    if args.json:
        print(json.dumps(s, indent=1))
    else:
        line = (f"f1 {s['f1']:.4f}, painted-region IoU {s['iou']:.3f} "
                f"({s['painted_points']} painted, target {s['target_painted_points']}, "
                f"of {s['n']} points)")
        if "noise_floor_f1" in s:
            line += f"; sensor noise floor f1 {s['noise_floor_f1']:.4f}"
        print(line)
    return 0
