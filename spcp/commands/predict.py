"""``spcp predict MODEL_DIR CAPTURE_DIR [--trajectory CSV] --out predicted.ply``.

Simulates the film thickness that the trajectory (default: the capture's own) leaves on the
capture's pre-spray cloud (Eq. 3-6) with the model's gun (``gun.json`` in the model folder,
the gun its dataset was simulated with; ``--gun`` overrides it; see :mod:`spcp.models.gun`),
then recolors every point with the model's predicted painted color for the capture's paint.
When the capture is one of the model's own captures that its dataset coverage-calibrated
(``spcp ingest --calibrate``), and the trajectory is the capture's own (no ``--trajectory``,
or the same rows), the trajectory is shifted by the aim shift the calibration found, exactly
as the dataset simulated it (recorded in ``gun.json``, :func:`spcp.models.gun.capture_aim_shift`);
captures are matched by id. A new trajectory gets no shift. Thickness is normalized with
the model's own dataset normalization (Eq. 11); thicker films than the model was trained on
are clipped to 1, and points the spray does not reach keep their color. A pre cloud recorded
as several frames is averaged over up to ``--frames`` of them (``spcp.ingest.frames``); the
post cloud plays no part, so predict has nothing to register.
"""
from __future__ import annotations

import argparse
from pathlib import Path


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("model", metavar="MODEL_DIR", help="model folder (spcp train)")
    parser.add_argument("capture", metavar="CAPTURE_DIR", help="an spcp-capture/1 folder")
    parser.add_argument("--trajectory", metavar="CSV", default=None,
                        help="trajectory to predict for (default: the capture's own; the "
                             "capture's own trajectory of one of the model's calibrated "
                             "captures is shifted by its calibrated aim shift, as the "
                             "dataset did; a new trajectory gets no shift)")
    parser.add_argument("--gun", metavar="JSON", default=None,
                        help="gun: a JSON file, a capture folder or one of the model's capture "
                             "ids (default: MODEL_DIR/gun.json)")
    parser.add_argument("--out", required=True, metavar="PLY",
                        help="output cloud (.ply): pre points, predicted colors")
    parser.add_argument("--frames", type=int, default=10, metavar="N",
                        help="average up to N frames of the pre cloud (a RealSense .bag's, or "
                             "pre.000.ply, ...; default 10)")


def run(args: argparse.Namespace) -> int:

    from spcp._plumbing.errors import InputError
    from spcp.commands.simulate import check_output
    from spcp.ingest.capture import load_capture
    from spcp.ingest.clouds import Cloud, save_cloud
    from spcp.ingest.coverage import shift_trajectory
    from spcp.ingest.dataset import capture_thickness_um
    from spcp.models.gun import capture_aim_shift, resolve_gun
    from spcp.models.registry import load_model
    from spcp.physics.trajectory import Trajectory

    out = Path(args.out)
    check_output(out, [Path(args.capture)])
    model = load_model(args.model)
    if model.normalization is None:
        raise InputError(args.model, "model has no thickness normalization (train it on a "
                                     "dataset with spcp train)")
    gun = resolve_gun(args.model, args.gun)
    if args.frames < 1:
        raise InputError("--frames", f"must be at least 1, got {args.frames}")
    # the prediction is made on the pre cloud, the frame the trajectory is recorded in: the
    # post cloud takes no part, so there is nothing to register (spcp ingest and spcp score do)
    capture = load_capture(args.capture, model.palette, frames=args.frames)
    paint = model.palette.code(capture.meta.paint, source=Path(args.capture) / "capture.json")
    traj = Trajectory.from_csv(args.trajectory) if args.trajectory else None
    shift = capture_aim_shift(args.model, capture, traj)
    if shift is not None:  # once, onto the recorded path: as the dataset simulated it
        traj = shift_trajectory(traj if traj is not None else capture.trajectory, shift)
    t = capture_thickness_um(capture, cloud="pre", trajectory=traj,
                             trajectory_source=args.trajectory, gun=gun)
    colors = model.predict_painted(capture.pre.colors, t, paint)
    save_cloud(out, Cloud(points_m=capture.pre.points_m, colors=colors))
    wet = t > 0
    clipped = int((model.normalization.normalize(t[wet]) > 1).sum())
    print(f"wrote {out}: {len(t)} points, {int(wet.sum())} painted ({capture.meta.paint}, "
          f"{model.name}), max thickness {t.max():.3g} um"
          + (f", {clipped} above the training maximum (clipped)" if clipped else "")
          + (f"; aim shifted by ({', '.join(f'{1e3 * v:+.1f}' for v in shift)}) mm as the "
             f"model's dataset calibrated capture {capture.meta.id}" if shift is not None
             else ""))
    return 0
