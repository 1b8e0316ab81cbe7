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
import warnings
from pathlib import Path

from spcp._plumbing.errors import InputError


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
    p.add_argument("--control-points", type=int, default=36, metavar="K",
                   help="control points per pass (default 36: on the closed-loop plate cases "
                        "36 painted closer to the target than 24)")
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
                   help="slicing raster pitch, m (default: the gun's cone radius); the "
                        "base pitch of every layout (fine: 3/4 of it)")
    p.add_argument("--time-budget", type=float, metavar="S",
                   help="choose the lowest f1 within this spray time (default: color first, the lowest f1 or the least time "
                        "within 0.005 of it)")
    p.add_argument("--search", choices=("full", "seeded", "nsga"), default="full",
                   help="full (default): a population seeded from the target, knots at its "
                        "edges and a local refinement after NSGA-II; seeded: without the "
                        "refinement; nsga: NSGA-II alone (spcp.planning.search)")
    p.add_argument("--layouts", nargs="+", metavar="NAME", default=None,
                   help="initial paths to search from, the lowest predicted f1 wins: raster "
                        "(the slicing raster), along-target (run along the target's "
                        "stripes), fine (3/4 pitch); default raster fine (spcp.planning.search)")
    p.add_argument("--polish", type=int, default=0, metavar="N",
                   help="further refinement iterations of the chosen solution, with "
                        "--search full (default 0)")
    p.add_argument("--out", required=True, metavar="DIR", help="output folder")


def load_gun(arg: str | None, model_dir: Path):
    """The gun of ``--gun``, else the model folder's ``gun.json``
    (:func:`spcp.models.gun.resolve_gun`; no silent default)."""
    from spcp.models.gun import resolve_gun

    return resolve_gun(model_dir, arg)


def run(args: argparse.Namespace) -> int:
    from spcp._plumbing.fileio import replace_folder
    from spcp._plumbing.validate import number, output_folder, seed_value
    from spcp.experiments.run_outputs import RECOGNISE, RUN_FILES, write_outputs
    from spcp.ingest.clouds import load_cloud
    from spcp.ingest.normals import estimate_normals
    from spcp.models.registry import load_model
    from spcp.physics.trajectory import Trajectory
    from spcp.planning.case import prepare
    from spcp.planning.objective import Bounds
    from spcp.planning.optimize import dask_client
    from spcp.planning.score import check_target_near
    from spcp.planning.search import check_layouts, polish, solve, solve_layouts

    # With a --time-budget no move meets, spcp.planning.search's refinement subtracts inf from
    # inf (the gains are NaN and count as no improvement): not a second stderr line.
    warnings.filterwarnings("ignore", "invalid value encountered in subtract", RuntimeWarning,
                            "spcp.planning.search")
    model_dir = Path(args.model_dir)
    output_folder(args.out, "optimize", recognise=RECOGNISE, legacy=RUN_FILES)
    seed_value(args.seed, "--seed")
    for name, (lo, hi), (vmin, vmax) in (("--height-bounds", args.height_bounds, (1e-3, 10.0)),
                                         ("--speed-bounds", args.speed_bounds, (1e-4, 10.0))):
        number(lo, f"{name} MIN", name, lo=vmin, hi=vmax)
        number(hi, f"{name} MAX", name, lo=vmin, hi=vmax)
        if not lo < hi:
            raise InputError(name, f"MIN must be below MAX, got {lo:g} {hi:g}")
    bounds = Bounds(tuple(args.height_bounds), tuple(args.speed_bounds))
    if not 2 <= args.control_points <= 1000:
        raise InputError("--control-points", f"need 2 to 1000, got {args.control_points}")
    if not 1 <= args.chunk <= 100_000:
        raise InputError("--chunk", f"need 1 to 100000, got {args.chunk}")
    if not 2 <= args.pop <= 100_000:
        raise InputError("--pop", f"need 2 to 100000, got {args.pop}")
    if not 1 <= args.gens <= 1_000_000:
        raise InputError("--gens", f"need 1 to 1000000, got {args.gens}")
    if args.raster_spacing is not None:
        # A raster line costs work per point: below 1 mm the path has no more detail to give.
        number(args.raster_spacing, "spacing", "--raster-spacing", lo=1e-3, hi=10.0, unit="m")
    if args.layouts is not None:
        if args.trajectory:
            raise InputError("--layouts", "comes with the slicing raster; --trajectory gives "
                                          "the path itself")
        check_layouts(args.layouts)
    if not 0 <= args.polish <= 100_000:
        raise InputError("--polish", f"need 0 to 100000, got {args.polish}")
    if args.polish > 0 and args.search != "full":
        raise InputError("--polish", f"refines the full search's choice; --search "
                                     f"{args.search} has no refinement")
    if args.time_budget is not None:
        number(args.time_budget, "time budget", "--time-budget", positive=True, hi=1e6,
               unit="s")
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
    check_target_near(work.points_m, target.points_m, args.target)
    traj = Trajectory.from_csv(args.trajectory) if args.trajectory else None
    normals = estimate_normals(work.points_m, toward=(0.0, 0.0, 0.0))
    def make_case(**layout):
        return prepare(model, work.points_m, normals, work.colors, target.points_m,
                       target.colors, args.paint, gun, bounds=bounds,
                       n_control=args.control_points, trajectory=traj, chunk=args.chunk,
                       **layout)

    with dask_client(args.scheduler, args.workers) as client:
        kw = dict(pop_size=args.pop, n_gen=args.gens, seed=args.seed, strategy=args.search,
                  client=client, time_budget_s=args.time_budget, show_progress=True)
        if traj is not None:  # the user's path: no layouts to compare
            case = make_case(spacing_m=args.raster_spacing)
            res, info = solve(case, **kw)
            res = polish(case.objective, res, info, args.polish, args.time_budget)
        else:
            case, res, info = solve_layouts(make_case, args.raster_spacing or gun.radius_m,
                                            layouts=args.layouts, polish_iter=args.polish,
                                            **kw)
    over = args.time_budget is not None and float(res.F_chosen[1]) > args.time_budget
    extra = {"search": info}
    if args.time_budget is not None:
        extra["time_budget"] = {"budget_s": float(args.time_budget), "met": not over}
    # The run goes into a new folder that replaces --out whole: no stale file of an earlier
    # run (best_trajectory_pass2.csv of a two-paint run) survives beside the new results.
    with replace_folder(args.out, marker="optimize", recognise=RECOGNISE,
                        legacy=RUN_FILES) as staging:
        summary = write_outputs(staging, case, res,
                                title=f"{Path(args.target).name} ({' then '.join(args.paint)})",
                                extra=extra)
    tried = info.get("layouts", {})
    where = (f"from the {info['layout']} path (predicted f1 "
             + ", ".join(f"{k} {v['predicted_f1']:.4f}" for k, v in tried.items()) + "): "
             if len(tried) > 1 else "")
    print(f"{where}f1 {summary['initial']['f1']:.4f} -> {summary['chosen']['f1']:.4f}, "
          f"f2 {summary['initial']['f2']:.2f} s -> {summary['chosen']['f2']:.2f} s; "
          f"{summary['evaluations']} evaluations at {summary['evaluations_per_s']:.0f}/s; "
          f"wrote {args.out}")
    if over:
        print(f"note: no solution found sprays within the time budget of "
              f"{args.time_budget:g} s; chose the fastest, {summary['chosen']['f2']:.2f} s "
              f"(summary.json: time_budget met false)")
    return 0
