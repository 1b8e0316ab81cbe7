"""What the spray-profile calibration seeing the test rows' colors is worth (issue 20).

The group datasets calibrate the spray profile (:mod:`spcp.ingest.profile`) on each capture's
color change, every post point included, and split the rows afterwards (Sec. 2.4), so the
calibration has seen the colors of the per-point test rows it is later scored on. This
benchmark builds the same dataset twice: as the tables do, and with the calibration's fit
kept off the first dataset's validation and test points (``build_dataset(fit_exclude=...)``),
gives the second the first one's split (rows matched by their post point; a row only the
second has is a training row), trains SPCP-ANN on each (three training seeds, the split
fixed) and scores both on the test rows they share, beside the booth's noise floor there.

    .venv/bin/python benchmarks/bench_clean_calibration.py [--group A] [--points 3000]
        [--seeds 0,1,2] [--epochs 40] [--out /tmp/bench_clean_calibration]
"""
from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

import numpy as np


def _keys(df) -> list[tuple]:
    return list(zip(df["capture"], df["x"].round(9), df["y"].round(9), df["z"].round(9)))


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--group", default="A")
    ap.add_argument("--points", type=int, default=3000)
    ap.add_argument("--booth-seed", type=int, default=0)
    ap.add_argument("--seeds", default="0,1,2", help="training seeds (the split is fixed)")
    ap.add_argument("--epochs", type=int, default=40)
    ap.add_argument("--kind", default="spcp-ann")
    ap.add_argument("--out", default="/tmp/bench_clean_calibration")
    a = ap.parse_args(argv)

    from spcp.booth import write_group
    from spcp.booth.truth import noise_floor
    from spcp.ingest.capture import load_capture
    from spcp.ingest.dataset import build_dataset
    from spcp.ingest.palette import load_palette
    from spcp.models.evaluation import evaluate_model
    from spcp.models.train import train_model

    out = Path(a.out) / f"{a.group}-{a.points}-b{a.booth_seed}"
    caps_dir = out / "captures"
    if not caps_dir.exists():
        write_group(a.group, caps_dir, seed=a.booth_seed, points=a.points)
    dirs = sorted(p for p in caps_dir.iterdir() if (p / "capture.json").is_file())
    pal = load_palette()
    caps = [load_capture(d, pal) for d in dirs]
    t0 = time.perf_counter()
    seen, norm1 = build_dataset(caps, seed=0, calibrate="profile", palette=pal)
    t_seen = time.perf_counter() - t0
    held = seen[seen["split"] != "train"]
    exclude = {}
    for cap in caps:
        rows = held[held["capture"] == cap.meta.id]
        post = {tuple(np.round(p, 9)) for p in rows[["x", "y", "z"]].to_numpy()}
        exclude[cap.meta.id] = np.array([tuple(np.round(p, 9)) in post
                                         for p in cap.post.points_m])
    t0 = time.perf_counter()
    clean, norm2 = build_dataset(caps, seed=0, calibrate="profile", palette=pal,
                                 fit_exclude=exclude)
    t_clean = time.perf_counter() - t0
    split = dict(zip(_keys(seen), seen["split"]))
    clean["split"] = [split.get(k, "train") for k in _keys(clean)]
    common = set(_keys(seen[seen["split"] == "test"])) & set(_keys(clean[clean["split"] == "test"]))
    res: dict = {"group": a.group, "points": a.points, "rows": [len(seen), len(clean)],
                 "test_rows_common": len(common), "dataset_s": [t_seen, t_clean],
                 "excluded_points": int(sum(m.sum() for m in exclude.values())), "runs": []}
    frames = {"seen": (seen, norm1), "clean": (clean, norm2)}
    floor = None
    for s in [int(x) for x in a.seeds.split(",") if x.strip()]:
        for name, (df, norm) in frames.items():
            model, _ = train_model(a.kind, df, norm, pal, seed=s, epochs=a.epochs)
            mask = np.array([k in common for k in _keys(df)]) & (df["split"] == "test").to_numpy()
            rows = df[mask].copy()
            rows["split"] = "test"
            m = evaluate_model(model, rows, "test")
            if floor is None:
                floor = noise_floor(rows, dirs, "test")["rmse"]
            res["runs"].append({"seed": s, "calibration": name, "rmse": m["rmse"], "n": m["n"],
                                "x_floor": m["rmse"] / floor})
            print(f"seed {s} {name}: test RMSE {m['rmse']:.5f} on {m['n']} common test rows "
                  f"({m['rmse'] / floor:.3f}x the noise floor {floor:.5f})", flush=True)
    res["noise_floor"] = floor
    for name in frames:
        v = [r["rmse"] for r in res["runs"] if r["calibration"] == name]
        res[name] = {"mean": float(np.mean(v)), "min": float(min(v)), "max": float(max(v))}
        print(f"{name}: mean {np.mean(v):.5f} ({min(v):.5f}-{max(v):.5f}), "
              f"{np.mean(v) / floor:.3f}x the floor")
    (out / "bench_clean_calibration.json").write_text(json.dumps(res, indent=1))
    print(json.dumps({"bench": "clean_calibration", "seen": res["seen"], "clean": res["clean"],
                      "floor": floor}))
    return 0


if __name__ == "__main__":
    sys.exit(main())
