"""Does the spray-profile calibration help? Coverage vs profile calibration on a booth group.

Builds the booth group's captures once, then the dataset with ``calibrate="coverage"`` (step b
today) and ``calibrate="profile"`` (:mod:`spcp.ingest.profile`), trains the same fast model(s) on
each and reports, side by side: test RMSE against the booth's noise floor on the same rows, the
calibration's wall time per capture, its IoU and color residual, and the spread of the true /
simulated thickness ratio on the dataset's rows (the booth's truth is read HERE, for scoring
only; the calibration never sees it).

    .venv/bin/python benchmarks/bench_profile.py --group A [--points 6000] [--kinds rf,spcp-ann]
"""
from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

import numpy as np


def _ratio_spread(df, dirs) -> dict:
    from spcp.booth.truth import match_truth

    true = match_truth(df, dirs, "thickness_um")
    sim = df["thickness_um"].to_numpy(np.float64)
    ok = (sim > 0.05) & (true > 0.05)          # where both films are more than 50 nm
    r = true[ok] / sim[ok]
    q = np.percentile(r, [5, 25, 50, 75, 95])
    return {"p5": q[0], "p25": q[1], "median": q[2], "p75": q[3], "p95": q[4],
            "std_log": float(np.std(np.log(r))), "rows": int(ok.sum()),
            "rows_true_zero": int((true <= 0.01).sum())}


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--group", default="A", choices=("A", "B"))
    ap.add_argument("--points", type=int, default=None, help="points per capture "
                    "(default: the booth's full size)")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--kinds", default="rf", help="comma-separated model kinds")
    ap.add_argument("--epochs", type=int, default=None, help="network epochs")
    ap.add_argument("--out", default="/tmp/bench_profile", help="work folder")
    a = ap.parse_args(argv)

    from spcp.booth import write_group
    from spcp.booth.truth import noise_floor, with_true_thickness
    from spcp.experiments.settings import comparison_settings
    from spcp.ingest.capture import load_capture
    from spcp.ingest.dataset import build_dataset, read_dataset, write_dataset
    from spcp.ingest.palette import load_palette
    from spcp.ingest.record import DatasetRecord
    from spcp.models.evaluation import evaluate_model
    from spcp.models.train import train_model

    out = Path(a.out) / f"{a.group}-{a.points or 'full'}-s{a.seed}"
    caps_dir = out / "captures"
    if not caps_dir.exists():
        write_group(a.group, caps_dir, seed=a.seed, points=a.points)
    dirs = sorted((p for p in caps_dir.iterdir() if (p / "capture.json").is_file()),
                  key=lambda p: p.name)
    palette = load_palette()
    caps = [load_capture(d, palette) for d in dirs]
    kinds = [k for k in a.kinds.split(",") if k]
    settings = comparison_settings(False, a.epochs)
    overlap = a.group == "B"
    result: dict = {"group": a.group, "points": a.points or "full", "seed": a.seed,
                    "captures": len(caps), "modes": {}}
    frames = {}
    for mode in ("coverage", "profile"):
        path = out / f"dataset-{mode}.parquet"
        if path.exists():   # reused: the timing is the one recorded when it was built
            df, norm, _ = read_dataset(path)
            seconds = float(df.attrs["spcp"].get("bench_seconds", float("nan")))
        else:
            t0 = time.perf_counter()
            df, norm = build_dataset(caps, seed=a.seed, calibrate=mode, palette=palette,
                                     overlap_only=overlap)
            seconds = time.perf_counter() - t0
            df.attrs["spcp"]["bench_seconds"] = seconds
            write_dataset(path, df, norm, palette)
        frames[mode] = (df, norm)
        cals = DatasetRecord.of(df.attrs["spcp"]).calibrations()
        res: dict = {"dataset_s": seconds, "dataset_s_per_capture": seconds / len(caps),
                     "rows": len(df), "iou_after": float(np.mean([c["iou_after"]
                                                                  for c in cals])),
                     "iou_before": float(np.mean([c["iou_before"] for c in cals])),
                     "ratio": _ratio_spread(df, dirs),
                     "floor": noise_floor(df, dirs, "test"), "models": {}}
        if mode == "profile":
            res["residual_before"] = float(np.mean([c["residual_before"] for c in cals]))
            res["residual_after"] = float(np.mean([c["residual_after"] for c in cals]))
            g = cals[0]["pooled_gun"]
            res["pooled_gun"] = g
            res["flow_factors"] = [c["flow_factor"] for c in cals]
        for kind in kinds:
            t0 = time.perf_counter()
            model, _ = train_model(kind, df, norm, palette, seed=a.seed, **settings[kind])
            m = evaluate_model(model, df, "test")
            m["train_s"] = time.perf_counter() - t0
            m["x_floor"] = m["rmse"] / res["floor"]["rmse"]
            res["models"][kind] = m
        result["modes"][mode] = res
    # the ceiling: the same model given the booth's true thickness (coverage rows)
    df_true, norm_true = with_true_thickness(*[frames["coverage"][0]], dirs)
    floor = noise_floor(df_true, dirs, "test")
    result["true_thickness"] = {}
    for kind in kinds:
        model, _ = train_model(kind, df_true, norm_true, palette, seed=a.seed, **settings[kind])
        m = evaluate_model(model, df_true, "test")
        m["x_floor"] = m["rmse"] / floor["rmse"]
        result["true_thickness"][kind] = m

    print(f"group {a.group}, {len(caps)} captures, points {a.points or 'full'}, seed {a.seed}")
    print(f"{'':<10}{'s/capture':>10}{'rows':>8}{'IoU':>14}{'ratio p5/p50/p95':>22}"
          f"{'std ln':>8}{'floor':>8}" + "".join(f"{k + ' RMSE (x floor)':>24}" for k in kinds))
    for mode, r in result["modes"].items():
        q = r["ratio"]
        print(f"{mode:<10}{r['dataset_s_per_capture']:>10.2f}{r['rows']:>8}"
              f"{r['iou_before']:>7.3f}>{r['iou_after']:.3f}"
              f"{q['p5']:>8.2f}/{q['median']:.2f}/{q['p95']:.2f}{q['std_log']:>8.3f}"
              f"{r['floor']['rmse']:>8.4f}"
              + "".join(f"{r['models'][k]['rmse']:>16.4f} ({r['models'][k]['x_floor']:.2f}x)"
                        for k in kinds))
    print(f"{'true t':<10}{'':>10}{'':>8}{'':>14}{'':>22}{'':>8}{floor['rmse']:>8.4f}"
          + "".join(f"{result['true_thickness'][k]['rmse']:>16.4f} "
                    f"({result['true_thickness'][k]['x_floor']:.2f}x)" for k in kinds))
    p = result["modes"]["profile"]
    print(f"profile color residual {p['residual_before']:.4f} -> {p['residual_after']:.4f}; "
          f"pooled gun {p['pooled_gun']}")
    (out / "bench_profile.json").write_text(json.dumps(result, indent=1, default=float))
    print(f"wrote {out / 'bench_profile.json'}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
