"""``spcp optimize``: NSGA-II trajectory optimization on predicted color (Sec. 4.5, Eq. 26).

Writes into ``--out``: ``pareto.csv`` (f1, f2, then the decision vector of every solution on
the front), ``best_trajectory.csv`` (the chosen solution in trajectory.csv format; further
paint passes in ``best_trajectory_pass2.csv``, ...), ``fig16_pareto.png``,
``fig17_before_after.png`` and ``summary.json``.

The workpiece cloud's colors are the base colors; its normals are estimated toward the camera
(the origin). A mesh workpiece (STL, OBJ, OFF, a PLY with faces; ``--units mm`` for CAD in
millimetres) is sampled every ``--mesh-spacing`` into the points the gun can see from
``--view-from`` (default the camera at the origin), with its face normals and a uniform
``--base-color`` or its vertex colors (:mod:`spcp.ingest.mesh`). ``--spec MIN MAX`` (um) makes
the total dry film over the target's painted region a constraint (``--spec-region CLOUD MIN
MAX`` over the part's points near a region cloud, repeatable); the choice meets the specs when
any solution found does, and ``thickness_spec.png`` shows the chosen film against them. The gun comes from ``--gun`` (a JSON file holding a capture.json ``"gun"``
entry, or a whole capture.json, or a capture folder, or the id of one of the model's
captures), else from ``gun.json`` in the model folder (written by ``spcp train``: the gun the
model's dataset simulated its captures with). There is no default gun: a model without
``gun.json``, or whose captures used different guns, needs ``--gun`` (exit 2 otherwise).
"""
from __future__ import annotations

import argparse
from pathlib import Path

from spcp._plumbing.errors import InputError


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("model_dir", metavar="MODEL_DIR", help="trained model folder")
    p.add_argument("--workpiece", required=True, metavar="CLOUD_OR_MESH",
                   help="the unpainted workpiece: a cloud (.ply/.pcd/.bag; its colors are the "
                        "base) or a mesh (.stl/.obj/.off/.ply with faces)")
    p.add_argument("--units", default="m", choices=("m", "cm", "mm", "in"),
                   help="a mesh workpiece's length unit (default m)")
    p.add_argument("--mesh-spacing", type=float, default=None, metavar="M",
                   help="distance between a mesh workpiece's surface samples, m (default "
                        "0.002)")
    p.add_argument("--view-from", type=float, nargs=3, default=(0.0, 0.0, 0.0),
                   metavar=("X", "Y", "Z"),
                   help="the gun's side of a mesh workpiece: only the surface visible from "
                        "this point is painted, m (default the camera, 0 0 0)")
    p.add_argument("--base-color", type=float, nargs=3, default=None, metavar=("R", "G", "B"),
                   help="a mesh workpiece's uniform base color in [0, 1] (default its vertex "
                        "colors, else 0.8 grey)")
    p.add_argument("--spec", type=float, nargs=2, default=None, metavar=("MIN", "MAX"),
                   help="dry film spec over the target's painted region, um: a constraint "
                        "of the search (e.g. 15 40)")
    p.add_argument("--spec-region", nargs=3, action="append", default=None,
                   metavar=("CLOUD", "MIN", "MAX"),
                   help="dry film spec over the part's points near CLOUD, um (repeatable)")
    p.add_argument("--spec-margin", type=float, nargs="+", default=None, metavar="F",
                   help="plan to the spec narrowed by this share of the thickness at its "
                        "lower end (and a second value at its upper end; default 0.2 0.15)")
    p.add_argument("--spec-edge", type=float, default=0.0, metavar="M",
                   help="leave the spec region's points within this distance of its edge "
                        "out, m (default 0)")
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


#: the library's parameter names and the flags they come from (errors name the flag)
FLAGS = {"paints": "--paint", "pop_size": "--pop", "n_gen": "--gens", "seed": "--seed",
         "layouts": "--layouts", "polish_iter": "--polish", "time_budget_s": "--time-budget",
         "n_control": "--control-points", "chunk": "--chunk", "spacing_m": "--raster-spacing",
         "height_bounds": "--height-bounds", "speed_bounds": "--speed-bounds", "gun": "--gun",
         "strategy": "--search", "scheduler": "--scheduler", "workers": "--workers",
         "workpiece": "--workpiece", "target": "--target", "trajectory": "--trajectory",
         "spec": "--spec", "spec_margin": "--spec-margin", "spec_edge": "--spec-edge",
         "spec_share": "--spec", "spacing": "--mesh-spacing",
         "view_from": "--view-from", "base_color": "--base-color", "units": "--units"}


def specs_from_args(args: argparse.Namespace) -> tuple:
    """The film-thickness specs the flags state (:class:`spcp.planning.spec.FilmSpec`)."""
    from spcp._plumbing.validate import number
    from spcp.ingest.clouds import load_cloud
    from spcp.planning.spec import DEFAULT_MARGIN, DEFAULT_MARGIN_MAX, FilmSpec

    given = args.spec_margin
    if given is not None and len(given) > 2:
        raise InputError("--spec-margin", "give one or two margins (lower end, upper end)")
    margin = DEFAULT_MARGIN if given is None else given[0]
    top = DEFAULT_MARGIN_MAX if given is None else given[-1]
    kw = {"margin": margin, "margin_max": top, "edge_m": args.spec_edge}
    specs = []
    if args.spec is not None:
        specs.append(FilmSpec(args.spec[0], args.spec[1], "target", **kw))
    for cloud, lo, hi in args.spec_region or []:
        lo_v = number(lo, "MIN", "--spec-region", lo=0.0)
        hi_v = number(hi, "MAX", "--spec-region", lo=0.0)
        region = load_cloud(cloud).points_m
        specs.append(FilmSpec(lo_v, hi_v, region, name=Path(cloud).stem, **kw))
    return tuple(specs)


def run(args: argparse.Namespace) -> int:
    from spcp._plumbing.fileio import replace_folder
    from spcp._plumbing.validate import number, output_folder, seed_value
    from spcp.experiments.run_outputs import RECOGNISE, RUN_FILES, write_outputs
    from spcp.ingest.clouds import load_cloud
    from spcp.ingest.mesh import DEFAULT_SPACING_M, is_mesh_file, load_mesh, sample_mesh
    from spcp.models.gun import resolve_gun
    from spcp.models.registry import load_model
    from spcp.physics.trajectory import Trajectory
    from spcp.planning.case import Part, PathOptions
    from spcp.planning.objective import Bounds
    from spcp.planning.optimize import dask_client
    from spcp.planning.plan import PlanOptions, plan
    from spcp.planning.score import check_target_near

    model_dir = Path(args.model_dir)
    output_folder(args.out, "optimize", recognise=RECOGNISE, legacy=RUN_FILES)
    seed_value(args.seed, "--seed")
    for name, (lo, hi), (vmin, vmax) in (("--height-bounds", args.height_bounds, (1e-3, 10.0)),
                                         ("--speed-bounds", args.speed_bounds, (1e-4, 10.0))):
        number(lo, f"{name} MIN", name, lo=vmin, hi=vmax)
        number(hi, f"{name} MAX", name, lo=vmin, hi=vmax)
        if not lo < hi:
            raise InputError(name, f"MIN must be below MAX, got {lo:g} {hi:g}")
    if args.raster_spacing is not None:
        # A raster line costs work per point: below 1 mm the path has no more detail to give.
        number(args.raster_spacing, "spacing", "--raster-spacing", lo=1e-3, hi=10.0, unit="m")
    if args.time_budget is not None:
        number(args.time_budget, "time budget", "--time-budget", positive=True, hi=1e6,
               unit="s")
    if args.layouts is not None and args.trajectory:
        raise InputError("--layouts", "comes with the slicing raster; --trajectory gives "
                                      "the path itself")
    options = PlanOptions(
        bounds=Bounds(tuple(args.height_bounds), tuple(args.speed_bounds)),
        path=PathOptions(n_control=args.control_points, spacing_m=args.raster_spacing),
        strategy=args.search, layouts=tuple(args.layouts) if args.layouts else None,
        pop_size=args.pop, n_gen=args.gens, seed=args.seed, polish_iter=args.polish,
        time_budget_s=args.time_budget, chunk=args.chunk, show_progress=True,
        specs=specs_from_args(args))
    model = load_model(model_dir)
    for paint in args.paint:
        model.palette.code(paint, source="--paint")
    gun = resolve_gun(model_dir, args.gun)
    mesh_sample = None
    if is_mesh_file(args.workpiece):
        spacing = DEFAULT_SPACING_M if args.mesh_spacing is None else args.mesh_spacing
        number(spacing, "spacing", "--mesh-spacing", lo=2e-4, hi=1.0, unit="m")
        mesh_sample = sample_mesh(load_mesh(args.workpiece, units=args.units),
                                  spacing_m=spacing, view_from_m=args.view_from,
                                  base_rgb=args.base_color)
        work_points = mesh_sample.points_m
    else:
        for flag, given in (("--mesh-spacing", args.mesh_spacing),
                            ("--base-color", args.base_color)):
            if given is not None:
                raise InputError(flag, "is for a mesh workpiece")
        work = load_cloud(args.workpiece)
        work_points = work.points_m
    target = load_cloud(args.target)
    if len(work_points) < 3:
        raise InputError(args.workpiece, "the workpiece has fewer than 3 points")
    if len(target.points_m) == 0:
        raise InputError(args.target, "the target cloud is empty")
    check_target_near(work_points, target.points_m, args.target)
    traj = Trajectory.from_csv(args.trajectory) if args.trajectory else None
    part = Part.from_mesh(mesh_sample) if mesh_sample is not None else Part.from_cloud(work)
    with dask_client(args.scheduler, args.workers) as client:
        result = plan(model, part, target, args.paint, gun, options,
                      trajectory=traj, client=client)
    res = result.result
    over = args.time_budget is not None and float(res.F_chosen[1]) > args.time_budget
    extra: dict[str, object] = {"search": result.info.to_dict()}
    if args.time_budget is not None:
        extra["time_budget"] = {"budget_s": float(args.time_budget), "met": not over}
    # The run goes into a new folder that replaces --out whole: no stale file of an earlier
    # run (best_trajectory_pass2.csv of a two-paint run) survives beside the new results.
    with replace_folder(args.out, marker="optimize", recognise=RECOGNISE,
                        legacy=RUN_FILES) as staging:
        summary = write_outputs(staging, result.case, res,
                                title=f"{Path(args.target).name} ({' then '.join(args.paint)})",
                                extra=extra)
    tried = result.info.layouts
    where = (f"from the {result.info.layout} path (predicted f1 "
             + ", ".join(f"{k} {v.predicted_f1:.4f}" for k, v in tried.items()) + "): "
             if len(tried) > 1 else "")
    spec = ""
    if "spec" in summary:
        sp = summary["spec"]
        spec = (f"; spec {'met' if sp['chosen_feasible'] else 'NOT met'} by the choice "
                f"(predicted in spec: " + ", ".join(f"{r['name']} {100 * r['in_spec']:.1f} %"
                                                    for r in sp["chosen"])
                + f"; {sp['feasible_on_front']} of {summary['front_size']} on the front "
                  f"feasible)")
    print(f"{where}f1 {summary['initial']['f1']:.4f} -> {summary['chosen']['f1']:.4f}, "
          f"f2 {summary['initial']['f2']:.2f} s -> {summary['chosen']['f2']:.2f} s "
          f"(gun on {summary['chosen']['gun_on_s']:.2f} s){spec}; "
          f"{summary['evaluations']} evaluations at {summary['evaluations_per_s']:.0f}/s; "
          f"wrote {args.out}")
    if over:
        print(f"note: no solution found sprays within the time budget of "
              f"{args.time_budget:g} s; chose the fastest, {summary['chosen']['f2']:.2f} s "
              f"(summary.json: time_budget met false)")
    return 0
