"""``spcp score CAPTURE --target CLOUD [--json]``: f1 (Eq. 26) and painted-region IoU.

Scores any capture (booth or real) against a target cloud with the optimizer's own f1
(:mod:`spcp.planning.score`): the capture's post colors against the target matched by nearest
neighbour. A target may be another capture folder (its post cloud is used). The post cloud is
first registered onto the pre cloud (the frame the target and the trajectory are in) and its
exposure corrected, as ``spcp ingest`` does (``spcp.ingest.rig``; ``--register none``,
``--exposure none``); clouds recorded as frames are averaged (``--frames``). ``--spec MIN
MAX`` (um) adds the share of the target's painted region whose dry film is in spec, too thin
and too thick (``--spec-region CLOUD MIN MAX`` for the post points near a region cloud); the
film is ``--thickness FILE.npy`` (per post point, e.g. ``spcp simulate``'s or a gauge's), else
the booth's answer sheet, else simulated from the capture's trajectories and gun.
"""
from __future__ import annotations

import argparse

from spcp.commands.ingest import add_rig_arguments


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("capture", metavar="CAPTURE", help="an spcp-capture/1 folder")
    parser.add_argument("--target", required=True, metavar="CLOUD",
                        help="target cloud (.ply/.pcd/.bag) or a capture folder (its post)")
    parser.add_argument("--delta", type=float, default=None, metavar="D",
                        help="painted-region threshold, RGB distance 0-1 (default 0.1)")
    parser.add_argument("--spec", type=float, nargs=2, default=None, metavar=("MIN", "MAX"),
                        help="dry film spec over the target's painted region, um")
    parser.add_argument("--spec-region", nargs=3, action="append", default=None,
                        metavar=("CLOUD", "MIN", "MAX"),
                        help="dry film spec over the post points near CLOUD, um (repeatable)")
    parser.add_argument("--thickness", metavar="NPY", default=None,
                        help="the film at each post point, um (.npy; default: the booth's "
                             "truth.npz, else simulated)")
    parser.add_argument("--json", action="store_true", help="print JSON")
    add_rig_arguments(parser)


#: the library's parameter names and the flags they come from (errors name the flag)
FLAGS = {"spec": "--spec", "thickness": "--thickness"}


def run(args: argparse.Namespace) -> int:
    import json
    from pathlib import Path

    from spcp._plumbing.errors import InputError
    from spcp._plumbing.validate import number
    from spcp.ingest.capture import load_capture
    from spcp.ingest.clouds import load_cloud
    from spcp.ingest.rig import check_capture
    from spcp.planning.score import PAINTED_DELTA, score_capture
    from spcp.planning.spec import FilmSpec

    delta = PAINTED_DELTA if args.delta is None else args.delta
    if not 0 < delta < 2:  # (NaN fails this too)
        raise InputError("--delta", f"must be in (0, 2), got {delta}")
    if args.frames < 1:
        raise InputError("--frames", f"must be at least 1, got {args.frames}")
    t = Path(args.target)
    target = load_capture(t, frames=args.frames).post if t.is_dir() else load_cloud(t)
    if len(target.points_m) == 0:
        raise InputError(t, "the target cloud is empty")
    specs = []
    if args.spec is not None:
        specs.append(FilmSpec(args.spec[0], args.spec[1], "target"))
    for cloud, lo, hi in args.spec_region or []:
        specs.append(FilmSpec(number(lo, "MIN", "--spec-region", lo=0.0),
                              number(hi, "MAX", "--spec-region", lo=0.0),
                              load_cloud(cloud).points_m, name=Path(cloud).stem))
    film = None
    if args.thickness is not None:
        if not specs:
            raise InputError("--thickness", "is read to score a --spec; give one")
        film = read_npy(Path(args.thickness))
    cap = check_capture(load_capture(args.capture, frames=args.frames),
                        register=args.register, exposure=args.exposure)
    # the post cloud registered, re-exposed or averaged (spcp.ingest.rig) is scored as checked;
    # a target that does not lie on the capture's part is refused (score_capture checks)
    checked = cap if cap.rig is not None and cap.rig.changed else None
    s = score_capture(args.capture, target.points_m, target.colors, delta=delta,
                      target_source=t, specs=specs, thickness_um=film, capture=checked)
    s["registered"] = bool(cap.rig is not None and cap.rig.to_dict()["registration"]["applied"])
    if args.json:
        print(json.dumps(s, indent=1))
    else:
        line = (f"f1 {s['f1']:.4f}, painted-region IoU {s['iou']:.3f} "
                f"({s['painted_points']} painted, target {s['target_painted_points']}, "
                f"of {s['n']} points)")
        if "noise_floor_f1" in s:
            line += f"; sensor noise floor f1 {s['noise_floor_f1']:.4f}"
        for r in s.get("spec", []):
            line += (f"; {r['name']} {r['min_um']:g}-{r['max_um']:g} um: "
                     f"{100 * r['in_spec']:.1f} % in spec ({100 * r['too_thin']:.1f} % thin, "
                     f"{100 * r['too_thick']:.1f} % thick, median {r['median_um']:.1f} um, "
                     f"{r['n']} points, film: {s['thickness_source']})")
        if s["registered"]:
            line += "; post registered onto pre"
        print(line)
    return 0


def read_npy(path):
    """A (N,) float film array from a .npy file, checked (no pickles, finite, >= 0)."""
    import numpy as np

    from spcp._plumbing.errors import InputError
    from spcp._plumbing.validate import input_stat

    input_stat(path, "a thickness .npy file")
    try:
        arr = np.load(path, allow_pickle=False)
    except (OSError, ValueError, EOFError) as e:
        raise InputError(path, f"not a readable .npy array ({e.__class__.__name__})") from None
    if not isinstance(arr, np.ndarray) or arr.ndim != 1 or arr.dtype.kind not in "fiu":
        raise InputError(path, "expected a 1-D numeric array (um per post point)")
    arr = arr.astype(np.float64)
    if not np.all(np.isfinite(arr)) or (arr < 0).any():
        raise InputError(path, "thicknesses must be finite and >= 0")
    return arr
