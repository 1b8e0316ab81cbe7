"""A film-thickness spec on a closed-loop development case: the chosen trajectory painted in
the booth, its dry film against the spec and its f1 beside the unconstrained run's (issue 22).

    python benchmarks/bench_spec.py --root /tmp/spec [--case one] [--spec 15 40]
        [--variants m0:s1:f0.5,m0.1:s1:f0.5] [--pop 100] [--gens 100] [--points 1500]
        [--model spcp-ann]

The README's measurement: ``--case coat --model spcp-ann --variants area:m0.2:M0.15:f0.5``
with ``--seed 0`` and ``--seed 1``.

Runs the closed loop (:mod:`spcp.experiments.closed_loop`: the booth paints the case's target
on a plate, the search plans on predicted color from the default layouts, the chosen
trajectory is painted in the booth and scored) once without a spec and once per variant with
the spec over the target's painted region (:func:`spcp.experiments.spec_loop.run_spec_case`:
a film gun fitted to a gauged test painting gives the dry film; the "gauge" column is its
relative misfit to the readings). A variant
``[area:]eE:mM:sS:fF[:nocal]`` is the region (``area``: the case's coat area,
:data:`spcp.experiments.spec_loop.COAT_AREAS`; else the target's painted region), its edge
allowance E (mm), ``gG``: the coat area grown by G mm for planning (scored over the area
itself), the planning margin M (``MX``: X at the band's top), the required share S,
NSGA-II's free share F, with ``nocal`` no gauge calibration and with ``nostart`` no search
from the spec's coating raster (:mod:`spcp.planning.spec_raster`). Prints per run the
predicted and painted f1, the share of the target's region within the spec as predicted and
as the booth laid it (its answer sheet: scoring only), the path time and, per layout, its
predicted f1 and violation.
"""
from __future__ import annotations

import argparse
import json
import time
from pathlib import Path


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--root", required=True)
    ap.add_argument("--case", default="one")
    ap.add_argument("--spec", type=float, nargs=2, default=(15.0, 40.0))
    ap.add_argument("--variants", default="m0:s1:f0.5")
    ap.add_argument("--pop", type=int, default=100)
    ap.add_argument("--gens", type=int, default=100)
    ap.add_argument("--points", type=int, default=1500)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--model", default=None, help="model kind (default: the product's)")
    ap.add_argument("--skip-free", action="store_true", help="no unconstrained run")
    a = ap.parse_args()
    from dataclasses import replace

    from spcp.experiments.closed_loop import LOOP_OPTIONS, build_model, format_summary, run_case
    from spcp.experiments.spec_loop import coat_area, run_spec_case
    from spcp.ingest.capture import load_capture
    from spcp.models.protocol import PRODUCT_KIND
    from spcp.planning.score import score_capture
    from spcp.planning.spec import FilmSpec

    root = Path(a.root)
    t = time.perf_counter()
    model = build_model(root, points=a.points, kind=a.model or PRODUCT_KIND)
    print(f"model {model} ({time.perf_counter() - t:.0f} s)", flush=True)
    base = replace(LOOP_OPTIONS, pop_size=a.pop, n_gen=a.gens, seed=a.seed)
    tag = f"{a.pop}x{a.gens}-s{a.seed}"
    rows = []
    if not a.skip_free:
        t = time.perf_counter()
        s = run_case(root / f"{a.case}-free-{tag}", model, a.case, base)
        rows.append(("free", time.perf_counter() - t, s, None))
        print(format_summary(s), flush=True)
    for v in a.variants.split(","):
        flags = v.split(":")
        parts = dict((p[0], p[1:]) for p in flags if p and p not in ("nocal", "area",
                                                                       "nostart"))
        margin, share, free, edge_mm, grow_mm = (float(parts.get(k, d)) for k, d in (
            ("m", 0), ("s", 1), ("f", 0.5), ("e", 0), ("g", 0)))
        margin_max = float(parts["M"]) if "M" in parts else None
        region = coat_area(a.case, grow_m=grow_mm * 1e-3) if "area" in v.split(":") \
            else "target"
        spec = FilmSpec(a.spec[0], a.spec[1], region, name="coat area" if "area" in v else "",
                        margin=margin, margin_max=margin_max, share=share,
                        edge_m=edge_mm * 1e-3)
        t = time.perf_counter()
        s, cal = run_spec_case(root / f"{a.case}-spec-{v.replace(':', '_')}-{tag}", model,
                               a.case, spec, replace(base, free_share=free,
                                                     spec_start="nostart" not in flags),
                               calibrate="nocal" not in v)
        if grow_mm > 0:  # planned over a grown area: scored over the coat area itself
            folder = root / f"{a.case}-spec-{v.replace(':', '_')}-{tag}" / "painted-chosen-1"
            target = load_capture(folder.parent / "target").post
            rep = score_capture(folder, target.points_m, target.colors,
                                specs=[FilmSpec(a.spec[0], a.spec[1], coat_area(a.case))])
            c = s.chosen
            s = replace(s, rounds=s.rounds[:-1] + (replace(c, scores=replace(
                c.scores, painted_in_spec=(float(rep["spec"][0]["in_spec"]),))),))
        rows.append((v, time.perf_counter() - t, s, cal))
        print(format_summary(s), f"film gun {cal['film_gun']}", flush=True)
        print(f"  layouts: " + ", ".join(
            f"{k} pred f1 {t.predicted_f1:.3f} cv {t.cv:.2g} ({t.search_s:.0f} s)"
            for k, t in s.chosen.search.layouts.items()) + f"; won: {s.chosen.search.layout}",
            flush=True)
    print(f"\ncase {a.case}, spec {a.spec[0]:g}-{a.spec[1]:g} um over the target's region, "
          f"pop {a.pop} x {a.gens}, seed {a.seed}")
    print(f"{'run':16s} {'wall s':>7s} {'gauge':>6s} {'pred f1':>8s} {'painted f1':>10s} "
          f"{'IoU':>5s} {'f2 s':>6s} {'pred in spec':>12s} {'painted in spec':>15s}")
    free_f1 = rows[0][2].chosen.scores.painted_f1 if not a.skip_free else None
    out = {}
    for name, wall, s, cal in rows:
        c = s.chosen.scores
        pis = ",".join(f"{v:.3f}" for v in c.predicted_in_spec) or "-"
        gis = ",".join(f"{v:.3f}" for v in c.painted_in_spec) or "-"
        sc = "-" if cal is None or cal.get("rms_rel_after") is None \
            else f"{cal['rms_rel_after']:.3f}"
        print(f"{name:16s} {wall:7.0f} {sc:>6s} {c.predicted_f1:8.3f} {c.painted_f1:10.3f} "
              f"{c.painted_iou:5.2f} {c.f2_s:6.1f} {pis:>12s} {gis:>15s}")
        out[name] = {"predicted_f1": c.predicted_f1, "painted_f1": c.painted_f1,
                     "painted_iou": c.painted_iou, "f2_s": c.f2_s,
                     "predicted_in_spec": list(c.predicted_in_spec),
                     "painted_in_spec": list(c.painted_in_spec), "wall_s": wall,
                     "calibration": cal}
        if free_f1 and name != "free":
            print(f"  {name}: painted f1 {c.painted_f1 / free_f1:.3f}x the unconstrained "
                  f"run's")
    print(json.dumps(out))


if __name__ == "__main__":
    main()
