"""Benchmark: the lure optimization (Sec. 4.5) at full size, and the fast evaluation against
the straightforward per-individual one.

The goal: population 100 for 100 generations on a cloud of >= 20k points with >= 200
trajectory samples finishes within 60 s on a 2-core machine. Printed side by side, measured in
one run:

- set-up (deposition table over heights, color table), the NSGA-II run and the total, s;
- the CPU seconds of the run and the machine's load average, since on a shared machine the
  wall time also counts other processes' share of the cores;
- evaluations per second of the vectorized path (:meth:`ColorObjective.evaluate`, whole
  population per call) and of the per-individual reference (trajectory -> Eq. 4 samples ->
  ``spcp.deposition.thickness_um`` -> the model, :meth:`ColorObjective.evaluate_reference`),
  and their ratio.

Usage::

    .venv/bin/python benchmarks/bench_optimize.py [--model DIR] [--case case1|case2]
        [--points 20000] [--pop 100] [--gens 100] [--reference 5]

Without ``--model`` an SPCP-ANN (the paper's network, default size) is fitted for two epochs
on Kubelka-Munk rows rendered by the booth; its accuracy is irrelevant here, only its cost.
"""
from __future__ import annotations

import argparse
import os
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from spcp import progress  # noqa: E402


def timing_model():
    """An SPCP-ANN of the default size, briefly fitted on booth-rendered K-M colors."""
    from spcp.booth import spectra
    from spcp.booth.paints import booth_paint
    from spcp.booth.render import render_srgb
    from spcp.schema import Normalization
    from spcp.models import make_model
    from spcp.models.features import features
    from spcp.palette import Palette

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
    args = ap.parse_args()
    progress.set_enabled(False)

    from spcp.capture import estimate_normals
    from spcp.models import load_model
    from spcp.objective import prepare
    from spcp.experiments.lure_cases import LURE_BOUNDS, lure_sample
    from spcp.optimize import optimize

    if args.model:
        model = load_model(args.model)
    else:
        with tempfile.TemporaryDirectory() as d:  # through a folder, as the CLI reads it
            timing_model().save(Path(d) / "m")
            model = load_model(Path(d) / "m")
    sample = lure_sample(args.case, n_points=args.points, seed=0)
    pts = sample["points_m"]
    nrm = estimate_normals(pts, toward=(0.0, 0.0, 0.0))

    load0 = os.getloadavg()[0]
    t0, c0 = time.perf_counter(), time.process_time()
    case = prepare(model, pts, nrm, sample["base_rgb"], pts, sample["target_rgb"],
                   sample["paints"], sample["gun"], bounds=LURE_BOUNDS, n_control=24,
                   spacing_m=0.010, show_progress=False)
    setup_s = time.perf_counter() - t0
    obj = case.objective
    res = optimize(obj, case.x_initial, pop_size=args.pop, n_gen=args.gens, seed=0,
                   show_progress=False)
    total_s = time.perf_counter() - t0
    total_cpu_s = time.process_time() - c0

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
    print(f"  NSGA-II pop {args.pop} x {args.gens} gens       {res.wall_s:8.1f} s  "
          f"({res.n_evaluations} evaluations, {res.evaluation_s:.1f} s evaluating)")
    print(f"  total                               {total_s:8.1f} s  (goal: 60 s)   "
          f"CPU {total_cpu_s:.1f} s over {os.cpu_count()} cores; load average "
          f"{load0:.1f} -> {os.getloadavg()[0]:.1f} (other processes share the cores)")
    print(f"  evaluations/s  vectorized {fast_per_s:9.1f}   per-individual reference "
          f"{ref_per_s:7.2f}   ratio {fast_per_s / ref_per_s:7.1f}x")
    print(f"  in the run: {res.evaluations_per_s:.1f} evaluations/s including NSGA-II")
    print(f"  |f1 fast - f1 reference| max {np.abs(F_fast[:, 0] - F_ref[:, 0]).max():.4f}, "
          f"|f2 fast - f2 reference| max {np.abs(F_fast[:, 1] - F_ref[:, 1]).max():.2e} s")
    print(f"  f1 initial {res.F_initial[0]:.4f} -> best {res.F[:, 0].min():.4f}")


if __name__ == "__main__":
    main()
