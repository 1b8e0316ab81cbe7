"""``spcp predict MODEL_DIR CAPTURE_DIR [--trajectory CSV] --out predicted.ply``.

Simulates the film thickness that the trajectory (default: the capture's own) leaves on the
capture's pre-spray cloud (Eq. 3-6) with the model's gun (``gun.json`` in the model folder,
the gun its dataset was simulated with; ``--gun`` overrides it; see :mod:`spcp.models.gun`),
then recolors every point with the model's predicted painted color for the capture's paint.
The prediction path is the library's :func:`spcp.planning.capture_prediction.predict_capture`
(the protocols of ``spcp evaluate --captures`` use the same). When the capture is one of the
model's own captures that its dataset calibrated
(``spcp ingest --calibrate``), and the trajectory is the capture's own (no ``--trajectory``,
or the same rows), the trajectory is shifted by the aim shift the calibration found, exactly
as the dataset simulated it (recorded in ``gun.json``, :func:`spcp.models.gun.capture_aim_shift`);
captures are matched by id. A new trajectory gets no shift. Points the spray does not
reach keep their color; how a kind treats films thicker than its training data is its own
(:meth:`spcp.models.base.ColorModel.predict_painted`). A pre cloud recorded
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


#: the library's parameter names and the flags they come from (errors name the flag)
FLAGS = {"gun": "--gun"}


def run(args: argparse.Namespace) -> int:
    from spcp._plumbing.errors import InputError
    from spcp._plumbing.validate import clean
    from spcp.commands.simulate import check_output
    from spcp.ingest.capture import load_capture
    from spcp.ingest.clouds import Cloud, save_cloud
    from spcp.models.registry import load_model
    from spcp.physics.trajectory import Trajectory
    from spcp.planning.capture_prediction import predict_capture

    out = Path(args.out)
    check_output(out, [Path(args.capture)])
    model = load_model(args.model)
    if args.frames < 1:
        raise InputError("--frames", f"must be at least 1, got {args.frames}")
    # the prediction is made on the pre cloud, the frame the trajectory is recorded in: the
    # post cloud takes no part, so there is nothing to register (spcp ingest and spcp score do)
    capture = load_capture(args.capture, model.palette, frames=args.frames)
    traj = Trajectory.from_csv(args.trajectory) if args.trajectory else None
    pred = predict_capture(args.model, capture, model=model, gun=args.gun, trajectory=traj,
                           trajectory_source=args.trajectory)
    save_cloud(out, Cloud(points_m=pred.points_m, colors=pred.colors))
    t, shift = pred.thickness_um, pred.shift_m
    print(f"wrote {out}: {len(t)} points, {int((t > 0).sum())} painted ({capture.meta.paint}, "
          f"{model.name}), max thickness {t.max():.3g} um"
          + (f", {pred.above_max} above the training maximum" if pred.above_max else "")
          + (f"; aim shifted by ({', '.join(f'{1e3 * v:+.1f}' for v in shift)}) mm as the "
             f"model's dataset calibrated capture {clean(capture.meta.id)}" if shift is not None
             else ""))
    return 0
