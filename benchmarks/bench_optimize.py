"""Benchmark: the lure optimization (Sec. 4.5) at full size, as ``spcp reproduce`` runs it, and
the fast evaluation against the straightforward per-individual one.

The goal (issue 14): the two-paint lure case (case 2, green then blue), population 100 for
100 generations on 20k points, within 60 s on a 2-core machine (moonshot 15 s), with the
refinement's cost reported separately. The case is set up and searched exactly as
:func:`spcp.experiments.lure_cases.run_lure_cases` does (:func:`prepare_case`, then
:func:`spcp.planning.plan.plan_on` with the ``full`` strategy and the initial raster's spray time
as
the budget). Printed side by side, measured in one run:

- the stages: set-up (deposition table over heights, color table), seeding from the target,
  NSGA-II, the refinement of the chosen solution (:func:`spcp.planning.search.refine`) and the
  search's total, s; and the whole process from interpreter start (imports and the timing
  model's fit included);
- the CPU seconds of the run and the machine's load average, since on a shared machine the
  wall time also counts other processes' share of the cores;
- evaluations per second of the vectorized path (:meth:`ColorObjective.evaluate`, whole
  population per call) and of the per-individual reference (trajectory -> Eq. 4 samples ->
  ``spcp.physics.deposition.thickness_um`` -> the model,
  :meth:`ColorObjective.evaluate_reference`), and their ratio.

Usage::

    .venv/bin/python benchmarks/bench_optimize.py [--model DIR] [--case case1|case2]
        [--points 20000] [--pop 100] [--gens 100] [--reference 5]

Without ``--model`` an SPCP-ANN (the paper's network, default size) is fitted for two epochs
on Kubelka-Munk rows rendered by the booth; its accuracy is irrelevant here, only its cost.
"""
from __future__ import annotations

import time

_PROCESS_T0 = time.perf_counter()  # before the heavy imports: the whole process is timed

import argparse  # noqa: E402
import os
import sys  # noqa: E402
import tempfile  # noqa: E402
from dataclasses import asdict  # noqa: E402
from pathlib import Path

import numpy as np  # noqa: E402

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from spcp._plumbing import progress


def timing_model():
    """An SPCP-ANN of the default size, briefly fitted on booth-rendered K-M colors."""
    from spcp.booth import spectra
    from spcp.booth.paints import booth_paint
    from spcp.booth.render import render_srgb
    from spcp.ingest.palette import Palette
    from spcp.ingest.schema import Normalization
    from spcp.models.features import features
    from spcp.models.registry import make_model

    pal = Palette()
    rng = np.random.default_rng(0)
    white = spectra.base_coat("white")
    rows = []
    for paint in ("green", "blue"):
        t = 120.0 * rng.random(3000) ** 2
        y = render_srgb(white, [(booth_paint(paint), t)])
        base = np.broadcast_to(render_srgb(white, []), y.shape)
        rows.append((base, t, np.full(len(t), pal.code(paint)), y))
    base, t, c, y = (np.concatenate(a) for a in zip(*rows))
    norm = Normalization(0.0, 120.0)
    X = features(base, norm.normalize(t), c, pal.n_classes)
    model = make_model("spcp-ann", pal.n_classes, normalization=norm, palette=pal)
    model.fit(X, y.astype(np.float32), X[:500], y[:500].astype(np.float32), epochs=2, seed=0)
    return model


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--model", help="trained model folder (default: a timing-only SPCP-ANN)")
    ap.add_argument("--case", default="case2", choices=("case1", "case2"))
    ap.add_argument("--points", type=int, default=20000)
    ap.add_argument("--pop", type=int, default=100)
    ap.add_argument("--gens", type=int, default=100)
    ap.add_argument("--reference", type=int, default=5, help="individuals for the reference")
    ap.add_argument("--strategy", default="full", choices=("nsga", "seeded", "full"),
                    help="spcp.planning.search.solve strategy (default full, as spcp reproduce)")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--save", metavar="NPZ", help="write the front (X, F) and the chosen "
                    "solution, to compare two versions' results for the same seed")
    args = ap.parse_args()
    progress.set_enabled(False)

    from spcp.experiments.lure_cases import lure_sample, prepare_case
    from spcp.models.registry import load_model
    from spcp.planning.plan import PlanOptions, plan_on

    if args.model:
        model = load_model(args.model)
    else:
        with tempfile.TemporaryDirectory() as d:  # through a folder, as the CLI reads it
            timing_model().save(Path(d) / "m")
            model = load_model(Path(d) / "m")
    sample = lure_sample(args.case, n_points=args.points, seed=args.seed)
    pts = sample["points_m"]

    load0 = os.getloadavg()[0]
    t0, c0 = time.perf_counter(), time.process_time()
    case, setup_s = prepare_case(model, sample, show_progress=False)
    obj = case.objective
    f0 = obj.evaluate(case.x_initial[None])[0]
    found = plan_on(case, PlanOptions(pop_size=args.pop, n_gen=args.gens, seed=args.seed,
                                      strategy=args.strategy, time_budget_s=float(f0[1])))
    res, info = found.result, found.info
    total_s = time.perf_counter() - t0
    total_cpu_s = time.process_time() - c0
    process_s = time.perf_counter() - _PROCESS_T0
    ref = (asdict(info.refine) if info.refine is not None
           else {"wall_s": 0.0, "evaluations": 0, "iterations": 0})
    if args.save:
        np.savez(args.save, X=res.X, F=res.F, x_chosen=res.x_chosen, F_chosen=res.F_chosen)

    X = obj.xl + np.random.default_rng(1).random((args.reference, obj.n_var)) * (
        obj.xu - obj.xl)
    t1 = time.perf_counter()
    F_ref = np.array([obj.evaluate_reference(x) for x in X])
    ref_per_s = len(X) / (time.perf_counter() - t1)
    F_fast = obj.evaluate(X)
    t2 = time.perf_counter()
    obj.evaluate(np.repeat(X, max(1, args.pop // len(X)), axis=0))
    fast_per_s = len(X) * max(1, args.pop // len(X)) / (time.perf_counter() - t2)

    n_samples = [p.path.n_samples for p in obj.passes]
    print(f"lure {args.case} ({' then '.join(sample['paints'])}): {len(pts)} points, "
          f"{n_samples} trajectory samples per pass, {obj.n_var} variables, "
          f"model {model.name}")
    print(f"  set-up (deposition + color tables)  {setup_s:8.1f} s")
    print(f"  seeding from the target             {info.seed_s:8.1f} s")
    print(f"  NSGA-II pop {args.pop} x {args.gens} gens       {res.wall_s:8.1f} s  "
          f"({res.n_evaluations - ref['evaluations']} evaluations, "
          f"{res.evaluation_s:.1f} s evaluating)")
    print(f"  refinement (spcp.planning.search.refine)     {ref['wall_s']:8.1f} s  "
          f"({ref['evaluations']} evaluations, {ref['iterations']} iterations)")
    print(f"  total (set-up + search)             {total_s:8.1f} s  (goal: 60 s, moonshot 15 s)"
          f"   CPU {total_cpu_s:.1f} s over {os.cpu_count()} cores; load average "
          f"{load0:.1f} -> {os.getloadavg()[0]:.1f} (other processes share the cores)")
    print(f"  whole process (imports, timing model, sample, search) {process_s:8.1f} s")
    print(f"  evaluations/s  vectorized {fast_per_s:9.1f}   per-individual reference "
          f"{ref_per_s:7.2f}   ratio {fast_per_s / ref_per_s:7.1f}x")
    print(f"  in the run: {res.evaluations_per_s:.1f} evaluations/s including NSGA-II")
    print(f"  |f1 fast - f1 reference| max {np.abs(F_fast[:, 0] - F_ref[:, 0]).max():.4f}, "
          f"|f2 fast - f2 reference| max {np.abs(F_fast[:, 1] - F_ref[:, 1]).max():.2e} s")
    print(f"  f1 initial {res.F_initial[0]:.4f} -> best {res.F[:, 0].min():.4f}, chosen "
          f"{res.F_chosen[0]:.6f} at {res.F_chosen[1]:.4f} s (fingerprint for the same seed)")


if __name__ == "__main__":
    main()
