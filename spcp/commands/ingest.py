"""``spcp ingest CAPTURE_DIR... --out dataset.parquet``: the Eq. 7-13 dataset.

Loads the captures, simulates thickness on each post cloud, keeps the painted points, pairs
them with the nearest pre points, normalizes thickness over all captures, splits
0.9 / 0.05 / 0.05 with ``--seed`` and writes one Parquet file. By default (``--calibrate``,
``--calibrate profile``) it first fits the spray profile to the color change
(``spcp.ingest.profile``: aim, relative flow, the footprint's radii and roll, beta; pooled per gun)
and prints per capture what was fitted, the IoU and the color residual before and after: on booth
group A it brings SPCP-ANN from about 6x the sensor's noise floor to about 1.2x (README).
``--calibrate coverage`` fits only each capture's aim shift and spray radius to the region whose
color changed (step b as the paper does it, ``spcp.ingest.coverage``); ``--calibrate none``
simulates with capture.json's gun and trajectory as recorded.

Before any of that, as a real rig needs (``spcp.ingest.rig``): each cloud is averaged over up
to ``--frames`` frames, the post cloud is registered onto the pre cloud (``--register none``
turns it off) and its exposure fitted to the pre cloud's where the spray cannot have reached
(``--exposure``); a table says per capture what was found, and ``<out stem>.rig.json`` /
``.rig.md`` beside the dataset hold the rig report.
"""
from __future__ import annotations

import argparse
import math
from pathlib import Path

from spcp.commands.simulate import check_output


def add_arguments(parser: argparse.ArgumentParser) -> None:
    # nargs="*": a bare --calibrate written before the folders takes the first one as its
    # value; run() gives it back (see _calibrate_mode)
    parser.add_argument("captures", nargs="*", metavar="CAPTURE_DIR",
                        help="spcp-capture/1 folders")
    parser.add_argument("--out", required=True, metavar="PARQUET",
                        help="output dataset file (.parquet)")
    parser.add_argument("--seed", type=int, default=0,
                        help="seed of the train/val/test split (default 0)")
    parser.add_argument("--calibrate", nargs="?", const="profile", default="profile",
                        metavar="MODE",
                        help="calibrate the simulation first: 'profile' (default: aim, flow, footprint "
                             "radii, roll and beta fitted to the color change, pooled per gun), "
                             "'profile-gauss' (the same, the beta profile times a Gaussian "
                             "factor), 'profile-radial' (the same, a measured non-increasing "
                             "piecewise-linear radial profile in place of beta), "
                             "'profile-size' (the profile fit, each capture's footprint "
                             "scaled by its own factor within 15 %%), "
                             "'coverage' (each capture's aim shift and spray radius fitted to "
                             "its changed region) or 'none' (capture.json's gun as recorded)")
    parser.add_argument("--overlap-only", action="store_true",
                        help="layered captures as the paper's group B: keep a capture's points "
                             "only where its layers below (capture.json 'layers_below') were "
                             "sprayed too, and no rows of those layers themselves")
    parser.add_argument("--palette", metavar="FILE", default=None,
                        help="palette JSON with extra paint names (default: built-in paints)")
    add_rig_arguments(parser)


def add_rig_arguments(parser: argparse.ArgumentParser) -> None:
    """--register, --exposure and --frames: how a real rig's captures are checked
    (``spcp.ingest.rig``; spcp ingest and spcp score)."""
    parser.add_argument("--register", choices=("auto", "none"), default="auto",
                        help="align each post cloud onto its pre cloud first (auto, the "
                             "default: kept as it is when the motion is below noise) or not")
    parser.add_argument("--exposure", choices=("gain", "gain-offset", "matrix", "none"),
                        default="gain",
                        help="fit the post exposure to the pre exposure where the spray cannot "
                             "have reached: per-channel gain in linear light (default), gain "
                             "and offset, a 3x3 matrix, or none")
    parser.add_argument("--frames", type=int, default=10, metavar="N",
                        help="average up to N frames of each cloud (a RealSense .bag's, or "
                             "pre.000.ply, pre.001.ply, ...; default 10)")


def _calibrate_mode(args: argparse.Namespace) -> tuple[str, list[str]]:
    """The calibration mode and the capture folders: a bare ``--calibrate`` before the
    folders took the first folder as its value, which is a folder and not a mode."""
    from spcp._plumbing.errors import InputError
    from spcp.ingest.dataset import CALIBRATE_MODES

    mode, folders = args.calibrate, list(args.captures)
    if mode not in CALIBRATE_MODES:
        if not Path(mode).exists():
            raise InputError("--calibrate", f"must be one of {', '.join(CALIBRATE_MODES)}, "
                                            f"got {mode!r}")
        mode, folders = "profile", [mode, *folders]
    if not folders:
        raise InputError("ingest", "no CAPTURE_DIR given")
    return mode, folders


#: the library's parameter names and the flags they come from (errors name the flag)
FLAGS = {"calibrate": "--calibrate"}


def run(args: argparse.Namespace) -> int:
    from spcp._plumbing.errors import InputError
    from spcp.ingest.capture import load_capture
    from spcp.ingest.dataset import SPLITS, build_dataset, write_dataset
    from spcp.ingest.palette import load_palette
    from spcp.ingest.record import DatasetRecord
    from spcp.ingest.rig import check_captures
    from spcp.ingest.rig_report import report_paths, report_rows, rig_table, write_rig_report
    from spcp._plumbing.validate import clean, seed_value

    seed_value(args.seed, "--seed")
    mode, folders = _calibrate_mode(args)
    out = Path(args.out)
    check_output(out, [Path(c) for c in folders])
    for p in report_paths(out):
        check_output(p, [Path(c) for c in folders])
    if args.frames < 1:
        raise InputError("--frames", f"must be at least 1, got {args.frames}")
    palette = load_palette(args.palette)
    captures = [load_capture(c, palette, frames=args.frames) for c in folders]
    captures = check_captures(captures, register=args.register, exposure=args.exposure)
    df, norm = build_dataset(captures, seed=args.seed, calibrate=mode,
                             palette=palette, overlap_only=args.overlap_only)
    write_dataset(out, df, norm, palette)
    report = write_rig_report(out, captures, df.attrs["spcp"])
    counts = df["split"].value_counts()
    print(f"wrote {out}: {len(df)} painted points from {len(captures)} capture(s)")
    print("rows per split: " + ", ".join(f"{s} {int(counts.get(s, 0))}" for s in SPLITS))
    print(f"thickness normalization (Eq. 11): min {norm.thickness_min_um:.4g} um, "
          f"max {norm.thickness_max_um:.4g} um")
    for cid, record in DatasetRecord.of(df.attrs["spcp"]).captures.items():
        cid = clean(cid)  # an id from capture.json: no terminal control reaches the terminal
        c = record.calibration
        if c is None:
            continue
        if c.get("mode") == "profile":
            print(_profile_line(cid, c))
        else:
            shift_mm = [1e3 * float(x) for x in c["shift_m"]]
            print(f"calibrated {cid}: {c['parameter']} {c['value_before']:.4g} -> "
                  f"{c['value_after']:.4g} m, shift ({shift_mm[0]:+.2f}, {shift_mm[1]:+.2f}, "
                  f"{shift_mm[2]:+.2f}) mm (|{math.hypot(*shift_mm):.2f}| mm), "
                  f"IoU {c['iou_before']:.3f} -> {c['iou_after']:.3f}")
    print("rig check (post onto pre, exposure, noise):")
    print(rig_table(report_rows(captures, df.attrs["spcp"])))
    print(f"rig report: {report[0]}, {report[1]}")
    return 0


def _profile_line(cid: str, c: dict) -> str:
    """One line per profile-calibrated capture: what was fitted and how well."""
    g = c["gun"]
    h = float(g["height_m"])
    shape = (f"tan {g['radius_m'] / h:.3f}/{g['radius_minor_m'] / h:.3f} roll "
             f"{g['roll_deg']:+.0f} deg" if "radius_minor_m" in g
             else f"tan {g['radius_m'] / h:.3f}")
    shift_mm = [1e3 * float(x) for x in c["shift_m"]]
    prof = (f"radial profile {'/'.join(f'{v:.2f}' for v in g['knots'])}" if g.get("knots")
            else f"beta {g.get('beta', float('nan')):.2f}")
    return (f"profile {cid}: {shape}, {prof}, flow "
            f"x{c['flow_factor']:.3f}, shift |{math.hypot(*shift_mm):.2f}| mm, "
            f"IoU {c['iou_before']:.3f} -> {c['iou_after']:.3f}, color residual "
            f"{c['residual_before']:.4f} -> {c['residual_after']:.4f}"
            f"{'' if c.get('pooled_with') else ' (alone)'}")
