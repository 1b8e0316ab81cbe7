"""``spcp booth {A,B,C,lure} --out DIR [--seed N] [--points N] [--only IDS] [--rig real
[--frames N]]`` and
``spcp booth paint WORKPIECE --trajectory CSV [CSV ...] --paint NAME [NAME ...] --out DIR``.

The first runs a protocol in the virtual spray booth and writes one ``spcp-capture/1`` folder
per spraying step (with the booth's ``truth.npz``) plus ``DIR/index.csv``; ``--rig real``
records them as a real rig would (:mod:`spcp.booth.rig`). ``paint`` sprays
trajectories (in order, one paint each) on a booth capture's workpiece with the booth's true
physics and writes one new capture folder ``DIR`` (:mod:`spcp.booth.paint`). WORKPIECE may
also be a triangle mesh (STL, OBJ, OFF, PLY with faces; ``--units mm`` for CAD files in
millimetres), in the camera frame: the booth scans it, sprays it with a line-of-sight test
and writes a capture that later paintings can repaint (:mod:`spcp.booth.mesh`). Existing
capture folders are never overwritten.
"""
from __future__ import annotations

import argparse

#: ``spcp.booth.protocols.GROUPS`` and ``spcp.booth.generate.DEFAULT_POINTS``, repeated here so
#: that building the parser does not import the booth (colour-science, scipy, pandas);
#: tests/test_cli_imports.py checks that they agree.
GROUPS = ("A", "B", "C", "lure")
DEFAULT_POINTS = {"A": 6000, "B": 6000, "C": 6000, "lure": 8000}


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("group", choices=(*GROUPS, "paint"),
                        help="A: Table 1 fixed-point sprays; B: Table 2 gradient bases with "
                             "crossed lines; C: spot sprays on the 24 ColorChecker bases; "
                             "lure: the lure bait raster (Fig. 14); paint: "
                             "spray trajectories on a booth capture's workpiece")
    parser.add_argument("workpiece", nargs="?", metavar="WORKPIECE",
                        help="(paint) the booth capture whose workpiece is painted, or a "
                             "mesh (.stl/.obj/.off/.ply with faces) in the camera frame")
    parser.add_argument("--out", required=True, metavar="DIR",
                        help="folder for the capture folders and index.csv (paint: the new "
                             "capture folder)")
    parser.add_argument("--seed", type=int, default=0, help="random seed (default 0)")
    parser.add_argument("--points", type=int, default=None, metavar="N",
                        help="points per capture (default: "
                             + ", ".join(f"{g} {n}" for g, n in DEFAULT_POINTS.items()) + ")")
    parser.add_argument("--only", default=None, metavar="IDS",
                        help="comma-separated capture or experiment ids (e.g. 1-7,2-3)")
    parser.add_argument("--trajectory", nargs="+", metavar="CSV",
                        help="(paint) trajectories, sprayed in order")
    parser.add_argument("--paint", nargs="+", metavar="NAME",
                        help="(paint) the paint of each trajectory")
    parser.add_argument("--rig", choices=("ideal", "real"), default="ideal",
                        help="ideal (default: the paper's assumptions, the part still, one "
                             "exposure, one frame) or real: the part moved between pre and "
                             "post, the post re-exposed, D435 depth noise and holes, several "
                             "frames (docs/booth.md)")
    parser.add_argument("--frames", type=int, default=None, metavar="N",
                        help="(--rig real) frames per cloud (default 10)")
    parser.add_argument("--units", default="m", choices=("m", "cm", "mm", "in"),
                        help="(paint, mesh) the mesh file's length unit (default m)")
    parser.add_argument("--coat", default="white", metavar="NAME",
                        help="(paint, mesh) the part's base coat (default white)")


#: the library's parameter names and the flags they come from (errors name the flag)
FLAGS = {"paints": "--paint", "coat": "--coat", "units": "--units"}


def run(args: argparse.Namespace) -> int:
    from spcp._plumbing.errors import InputError
    from spcp._plumbing.validate import outside_captures, seed_value

    seed_value(args.seed, "--seed")
    outside_captures(args.out)
    if args.group == "paint":
        from spcp.booth.paint import paint_capture
        from spcp.physics.trajectory import Trajectory

        if not args.workpiece:
            raise InputError("booth paint", "give the WORKPIECE_CAPTURE folder")
        if not args.trajectory or not args.paint:
            raise InputError("booth paint", "give --trajectory CSV ... and --paint NAME ...")
        trajs = [Trajectory.from_csv(p) for p in args.trajectory]
        from spcp.ingest.mesh import is_mesh_file

        if is_mesh_file(args.workpiece):
            from pathlib import Path

            from spcp.booth.mesh import DEFAULT_POINTS, paint_mesh
            from spcp.ingest.mesh import load_mesh

            mesh = load_mesh(args.workpiece, units=args.units)
            folder = paint_mesh(mesh, trajs, list(args.paint), args.out, coat=args.coat,
                                seed=args.seed, points=args.points or DEFAULT_POINTS,
                                capture_id=Path(args.out).name or "mesh")
        else:
            folder = paint_capture(args.workpiece, trajs, list(args.paint), args.out)
        print(f"wrote {folder}: {' then '.join(args.paint)} on the workpiece of "
              f"{args.workpiece} (booth truth in truth.npz)")
        return 0
    if args.workpiece or args.trajectory or args.paint:
        raise InputError(args.group, "WORKPIECE_CAPTURE, --trajectory and --paint are for "
                                     "'spcp booth paint'")
    if args.frames is not None and args.rig != "real":
        raise InputError("--frames", "only with --rig real (the ideal rig records one frame)")
    from spcp.booth.generate import write_group
    from spcp.booth.rig import RealRig

    rig = None
    if args.rig == "real":
        frames = RealRig().frames if args.frames is None else args.frames
        if not 1 <= frames <= 100:
            raise InputError("--frames", f"must be from 1 to 100, got {frames}")
        rig = RealRig(frames=frames)
    only = None if args.only is None else [s for s in args.only.split(",") if s.strip()]
    folders = write_group(args.group, args.out, seed=args.seed, points=args.points, only=only,
                          rig=rig)
    print(f"wrote {len(folders)} capture(s) of group {args.group} to {args.out} "
          f"(index: {args.out}/index.csv)"
          + (f"; real rig: part moved, re-exposed, {rig.frames} frames per cloud"
             if rig is not None else ""))
    return 0
