"""The closed loop on mesh workpieces (issue 22): plan on a CAD part's visible surface, paint
in the booth, score, and check that the faces hidden from the gun stay bare.

    python benchmarks/bench_mesh_loop.py --root /tmp/mesh [--cases box-one,cylinder-one]
        [--pop 100] [--gens 100] [--points 1500] [--spacing 0.002]

The model is the closed loop's (SPCP-ANN on profile-calibrated booth groups A and B,
:func:`spcp.experiments.closed_loop.build_model`, reused from ``--root``); each case is
:func:`spcp.experiments.mesh_loop.run_mesh_case` with the closed loop's search settings.
"""
from __future__ import annotations

import argparse
import json
import time
from dataclasses import replace
from pathlib import Path


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--root", required=True)
    ap.add_argument("--cases", default="box-one,cylinder-one")
    ap.add_argument("--pop", type=int, default=100)
    ap.add_argument("--gens", type=int, default=100)
    ap.add_argument("--points", type=int, default=1500, help="points per model capture")
    ap.add_argument("--spacing", type=float, default=0.002, help="the planner's mesh spacing")
    ap.add_argument("--booth-points", type=int, default=4000)
    a = ap.parse_args()
    from spcp.experiments.closed_loop import LOOP_OPTIONS, build_model
    from spcp.experiments.mesh_loop import format_mesh_summary, run_mesh_case

    root = Path(a.root)
    model = build_model(root, points=a.points)
    options = replace(LOOP_OPTIONS, pop_size=a.pop, n_gen=a.gens)
    rows = {}
    for case in a.cases.split(","):
        t = time.perf_counter()
        s = run_mesh_case(root / f"mesh-{case}-{a.pop}x{a.gens}", model, case, options,
                          spacing_m=a.spacing, points=a.booth_points)
        print(format_mesh_summary(s), f"({time.perf_counter() - t:.0f} s)", flush=True)
        rows[case] = s.to_dict() | {"wall_s": time.perf_counter() - t}
    print(json.dumps(rows))


if __name__ == "__main__":
    main()
