"""``spcp optimize``: NSGA-II trajectory optimization on predicted color (Sec. 4.5, Eq. 26).

Writes into ``--out``: ``pareto.csv`` (f1, f2, then the decision vector of every solution on
the front), ``best_trajectory.csv`` (the chosen solution in trajectory.csv format; further
paint passes in ``best_trajectory_pass2.csv``, ...), ``fig16_pareto.png``,
``fig17_before_after.png`` and ``summary.json``.

The workpiece cloud's colors are the base colors; its normals are estimated toward the camera
(the origin). The gun comes from ``--gun`` (a JSON file holding a capture.json ``"gun"``
entry, or a whole capture.json, or a capture folder, or the id of one of the model's
captures), else from ``gun.json`` in the model folder (written by ``spcp train``: the gun the
model's dataset simulated its captures with). There is no default gun: a model without
``gun.json``, or whose captures used different guns, needs ``--gun`` (exit 2 otherwise).
"""
from __future__ import annotations

import argparse
import json
from pathlib import Path

from spcp.errors import InputError

def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("model_dir", metavar="MODEL_DIR", help="trained model folder")
    p.add_argument("--workpiece", required=True, metavar="CLOUD",
                   help="the unpainted workpiece (.ply/.pcd/.bag); its colors are the base")
    p.add_argument("--target", required=True, metavar="CLOUD",
                   help="the sample: a colored cloud of how the workpiece should look")
    p.add_argument("--paint", required=True, nargs="+", metavar="NAME",
                   help="paint of each pass, in spraying order (one or more)")
    p.add_argument("--trajectory", metavar="CSV",
                   help="initial trajectory (default: the slicing raster of the workpiece)")
    p.add_argument("--control-points", type=int, default=24, metavar="K",
                   help="control points per pass (default 24)")
    p.add_argument("--pop", type=int, default=100, metavar="N", help="population (100)")
    p.add_argument("--gens", type=int, default=100, metavar="N", help="generations (100)")
    p.add_argument("--seed", type=int, default=0, metavar="N", help="random seed (0)")
    p.add_argument("--scheduler", metavar="ADDRESS", help="Dask scheduler to evaluate on")
    p.add_argument("--workers", type=int, metavar="N",
                   help="evaluate on a local Dask cluster of N worker processes")
    p.add_argument("--chunk", type=int, default=100, metavar="N",
                   help="individuals per batched evaluation (100); on a cluster, smaller "
                        "chunks spread a generation over the workers; the same chunk gives "
                        "the same front locally and on a cluster")
    p.add_argument("--height-bounds", type=float, nargs=2, default=(0.05, 0.25),
                   metavar=("MIN", "MAX"), help="nozzle height bounds, m (0.05 0.25)")
    p.add_argument("--speed-bounds", type=float, nargs=2, default=(0.03, 0.5),
                   metavar=("MIN", "MAX"), help="nozzle speed bounds, m/s (0.03 0.5)")
    p.add_argument("--gun", metavar="JSON", help="gun: a JSON file, a capture folder or one of the model's capture ids "
                   "(default: MODEL_DIR/gun.json)")
    p.add_argument("--raster-spacing", type=float, metavar="M",
                   help="slicing raster pitch, m (default: the gun's cone radius)")
    p.add_argument("--time-budget", type=float, metavar="S",
                   help="choose the lowest f1 within this spray time (default: color first, the lowest f1 or the least time "
                        "within 0.005 of it)")
    p.add_argument("--search", choices=("full", "seeded", "nsga"), default="full",
                   help="full (default): a population seeded from the target, knots at its "
                        "edges and a local refinement after NSGA-II; seeded: without the "
                        "refinement; nsga: NSGA-II alone (spcp.search)")
    p.add_argument("--out", required=True, metavar="DIR", help="output folder")


def load_gun(arg: str | None, model_dir: Path):
    """The gun of ``--gun``, else the model folder's ``gun.json``
    (:func:`spcp.model_gun.resolve_gun`; no silent default)."""
    from spcp.model_gun import resolve_gun

    return resolve_gun(model_dir, arg)


def run(args: argparse.Namespace) -> int:
    from spcp.capture import estimate_normals, load_cloud
    from spcp.models import load_model
    from spcp.objective import Bounds, prepare
    from spcp.optimize import _check_run_args, dask_client, write_outputs
    from spcp.search import solve
    from spcp.trajectory import Trajectory

    model_dir = Path(args.model_dir)
    if (Path(args.out) / "capture.json").exists():
        raise InputError(args.out, "is a capture folder; write the optimization elsewhere")
    bounds = Bounds(tuple(args.height_bounds), tuple(args.speed_bounds))
    if args.control_points < 2:
        raise InputError("--control-points", f"need at least 2, got {args.control_points}")
    if args.chunk < 1:
        raise InputError("--chunk", f"need at least 1, got {args.chunk}")
    if args.raster_spacing is not None and not args.raster_spacing > 0:
        raise InputError("--raster-spacing", f"must be > 0, got {args.raster_spacing}")
    model = load_model(model_dir)
    for paint in args.paint:
        model.palette.code(paint, source="--paint")
    gun = load_gun(args.gun, model_dir)
    work = load_cloud(args.workpiece)
    target = load_cloud(args.target)
    if len(work.points_m) < 3:
        raise InputError(args.workpiece, "the workpiece cloud has fewer than 3 points")
    if len(target.points_m) == 0:
        raise InputError(args.target, "the target cloud is empty")
    traj = Trajectory.from_csv(args.trajectory) if args.trajectory else None
    normals = estimate_normals(work.points_m, toward=(0.0, 0.0, 0.0))
    case = prepare(model, work.points_m, normals, work.colors, target.points_m, target.colors,
                   args.paint, gun, bounds=bounds, n_control=args.control_points,
                   trajectory=traj, spacing_m=args.raster_spacing, chunk=args.chunk)
    _check_run_args(args.pop, args.gens)
    with dask_client(args.scheduler, args.workers) as client:
        res, info = solve(case, pop_size=args.pop, n_gen=args.gens, seed=args.seed,
                          strategy=args.search, client=client, time_budget_s=args.time_budget,
                          show_progress=True)
    summary = write_outputs(args.out, case, res,
                            title=f"{Path(args.target).name} ({' then '.join(args.paint)})",
                            extra={"search": info})
    print(f"f1 {summary['initial']['f1']:.4f} -> {summary['chosen']['f1']:.4f}, "
          f"f2 {summary['initial']['f2']:.2f} s -> {summary['chosen']['f2']:.2f} s; "
          f"{summary['evaluations']} evaluations at {summary['evaluations_per_s']:.0f}/s; "
          f"wrote {args.out}")
    return 0
