"""``spcp booth {A,B,lure} --out DIR [--seed N] [--points N] [--only IDS]``.

Runs a protocol in the virtual spray booth and writes one ``spcp-capture/1`` folder per
spraying step (with the booth's ``truth.npz``) plus ``DIR/index.csv``. Existing capture
folders are never overwritten.
"""
from __future__ import annotations

import argparse

#: ``spcp.booth.protocols.GROUPS`` and ``spcp.booth.generate.DEFAULT_POINTS``, repeated here so
#: that building the parser does not import the booth (colour-science, scipy, pandas);
#: tests/test_cli_imports.py checks that they agree.
GROUPS = ("A", "B", "lure")
DEFAULT_POINTS = {"A": 6000, "B": 6000, "lure": 8000}


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("group", choices=GROUPS,
                        help="A: Table 1 fixed-point sprays; B: Table 2 gradient bases with "
                             "crossed lines; lure: the lure bait raster (Fig. 14)")
    parser.add_argument("--out", required=True, metavar="DIR",
                        help="folder for the capture folders and index.csv")
    parser.add_argument("--seed", type=int, default=0, help="random seed (default 0)")
    parser.add_argument("--points", type=int, default=None, metavar="N",
                        help="points per capture (default: "
                             + ", ".join(f"{g} {n}" for g, n in DEFAULT_POINTS.items()) + ")")
    parser.add_argument("--only", default=None, metavar="IDS",
                        help="comma-separated capture or experiment ids (e.g. 1-7,2-3)")


def run(args: argparse.Namespace) -> int:
    from spcp.booth.generate import write_group
    from spcp.validate import outside_captures

    outside_captures(args.out)
    only = None if args.only is None else [s for s in args.only.split(",") if s.strip()]
    folders = write_group(args.group, args.out, seed=args.seed, points=args.points, only=only)
    print(f"wrote {len(folders)} capture(s) of group {args.group} to {args.out} "
          f"(index: {args.out}/index.csv)")
    return 0
