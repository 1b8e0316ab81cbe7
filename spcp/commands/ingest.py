"""``spcp ingest CAPTURE_DIR... --out dataset.parquet``: the Eq. 7-13 dataset.

Loads the captures, simulates thickness on each post cloud, keeps the painted points, pairs
them with the nearest pre points, normalizes thickness over all captures, splits
0.9 / 0.05 / 0.05 with ``--seed`` and writes one Parquet file. ``--calibrate`` first fits each
capture's aim shift and spray radius to the region whose color changed (step b,
``spcp.coverage``) and prints the fit: spread before and after, shift in mm, IoU before and after.
"""
from __future__ import annotations

import argparse
import math
from pathlib import Path

from spcp.commands.simulate import check_output


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("captures", nargs="+", metavar="CAPTURE_DIR",
                        help="spcp-capture/1 folders")
    parser.add_argument("--out", required=True, metavar="PARQUET",
                        help="output dataset file (.parquet)")
    parser.add_argument("--seed", type=int, default=0,
                        help="seed of the train/val/test split (default 0)")
    parser.add_argument("--calibrate", action="store_true",
                        help="fit each capture's aim shift and spray radius to its changed "
                             "region first")
    parser.add_argument("--overlap-only", action="store_true",
                        help="layered captures as the paper's group B: keep a capture's points "
                             "only where its layers below (capture.json 'layers_below') were "
                             "sprayed too, and no rows of those layers themselves")
    parser.add_argument("--palette", metavar="FILE", default=None,
                        help="palette JSON with extra paint names (default: built-in paints)")


def run(args: argparse.Namespace) -> int:
    from spcp.capture import load_capture
    from spcp.dataset import SPLITS, build_dataset, write_dataset
    from spcp.palette import load_palette

    out = Path(args.out)
    check_output(out, [Path(c) for c in args.captures])
    palette = load_palette(args.palette)
    captures = [load_capture(c, palette) for c in args.captures]
    df, norm = build_dataset(captures, seed=args.seed, calibrate=args.calibrate,
                             palette=palette, overlap_only=args.overlap_only)
    write_dataset(out, df, norm, palette)
    counts = df["split"].value_counts()
    print(f"wrote {out}: {len(df)} painted points from {len(captures)} capture(s)")
    print("rows per split: " + ", ".join(f"{s} {int(counts.get(s, 0))}" for s in SPLITS))
    print(f"thickness normalization (Eq. 11): min {norm.thickness_min_um:.4g} um, "
          f"max {norm.thickness_max_um:.4g} um")
    if args.calibrate:
        for cid, info in df.attrs["spcp"]["captures"].items():
            c = info["calibration"]
            if c is None:
                continue
            shift_mm = [1e3 * float(x) for x in c["shift_m"]]
            print(f"calibrated {cid}: {c['parameter']} {c['value_before']:.4g} -> "
                  f"{c['value_after']:.4g} m, shift ({shift_mm[0]:+.2f}, {shift_mm[1]:+.2f}, "
                  f"{shift_mm[2]:+.2f}) mm (|{math.hypot(*shift_mm):.2f}| mm), "
                  f"IoU {c['iou_before']:.3f} -> {c['iou_after']:.3f}")
    return 0
