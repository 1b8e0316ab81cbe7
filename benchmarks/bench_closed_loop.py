"""Closed loop on booth plate cases: NSGA-II alone vs seeded vs seeded + refinement at the
same wall time, each choice painted in the booth and scored (issue 14).

    python benchmarks/bench_closed_loop.py --root /tmp/closed-loop [--case one] [--pop 100]
        [--gens 50] [--rounds 1] [--points 1500] [--model KIND] [--calibrate profile]

``--model`` defaults to the product's kind (spcp.models.protocol.PRODUCT_KIND, ``km``).

The budget of ``full`` (seeding + NSGA-II + refinement) sets the others': ``nsga`` and
``seeded`` get as many more generations as its refinement's evaluations are worth (equal
evaluations, the machine-independent stand-in for equal wall time, since evaluating
dominates every stage; the measured search seconds are printed beside).
Prints predicted f1 beside painted f1 for each.
"""
from __future__ import annotations

import argparse
import json
import os
import time
from pathlib import Path


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--root", required=True)
    ap.add_argument("--case", default="one")
    ap.add_argument("--pop", type=int, default=100)
    ap.add_argument("--gens", type=int, default=50)
    ap.add_argument("--rounds", type=int, default=1)
    ap.add_argument("--points", type=int, default=1500)
    ap.add_argument("--model", default=None, help="model kind (default: the product's)")
    ap.add_argument("--strategies", default="full,seeded,nsga")
    ap.add_argument("--refine-iter", type=int, default=None)
    ap.add_argument("--layouts", default=None, help="comma-separated spcp.planning.search.LAYOUTS")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--polish-iter", type=int, default=0)
    ap.add_argument("--calibrate", default="profile", help="profile, coverage or none")
    a = ap.parse_args()
    from dataclasses import replace

    from spcp.experiments.closed_loop import LOOP_OPTIONS, build_model, format_summary, run_case
    from spcp.models.protocol import PRODUCT_KIND

    root = Path(a.root)
    t = time.perf_counter()
    model = build_model(root, points=a.points, kind=a.model or PRODUCT_KIND,
                        calibrate=a.calibrate)
    print(f"model {model} ({time.perf_counter() - t:.0f} s)", flush=True)
    budget = None
    rows = []
    for strat in a.strategies.split(","):
        gens = a.gens
        if strat != "full" and budget is not None:
            gens = a.gens + int(round(budget / a.pop))
        name = f"{a.case}-{strat}-{a.pop}x{gens}-r{a.rounds}"
        name += f"-ri{a.refine_iter}" if a.refine_iter is not None else ""
        name += f"-L{a.layouts.replace(',', '+')}" if a.layouts else ""
        name += (f"-s{a.seed}" if a.seed else "") + (f"-p{a.polish_iter}" if a.polish_iter else "")
        options = replace(LOOP_OPTIONS, pop_size=a.pop, n_gen=gens, strategy=strat,
                          seed=a.seed, polish_iter=a.polish_iter,
                          layouts=tuple(a.layouts.split(",")) if a.layouts else None,
                          **({"refine_iter": a.refine_iter} if a.refine_iter is not None
                             else {}))
        s = run_case(root / name, model, a.case, options, rounds=a.rounds, points=a.points)
        first = s.rounds[0]
        if strat == "full" and first.search.refine is not None:
            budget = first.search.refine.evaluations
        rows.append((strat, gens, first.search_s, s))
        print(format_summary(s), flush=True)
    print(f"\n{'strategy':8s} {'gens':>5s} {'search s':>9s} {'pred f1':>8s} {'painted f1':>10s} "
          f"{'IoU':>5s} {'f2 s':>6s}  (case {a.case}, pop {a.pop}, {os.cpu_count()} cpus)")
    for strat, gens, wall, s in rows:
        c = s.chosen.scores
        print(f"{strat:8s} {gens:5d} {wall:9.1f} {c.predicted_f1:8.3f} {c.painted_f1:10.3f} "
              f"{c.painted_iou:5.2f} {c.f2_s:6.1f}")
    print(json.dumps({"nothing_f1": rows[0][3].nothing_f1,
                      "initial_painted_f1": rows[0][3].initial.painted_f1}))


if __name__ == "__main__":
    main()
