"""Captures as a real rig records them, against the same captures recorded ideally (issue 21).

For each booth seed (default 0, 1, 2) it writes one booth group (default A) twice with the same
sprayings: ideal (``spcp booth``) and as a real rig (``spcp booth --rig real``: the part moved
between pre and post, the post re-exposed, D435 depth noise, holes, 10 frames;
:mod:`spcp.booth.rig`). Then, through ``spcp ingest``'s path (frames averaged, the rig check
of :mod:`spcp.ingest.rig`, the profile calibration), it builds three datasets per seed:

- ``ideal``: the ideal captures (the rig check must leave every one of them as it was);
- ``rig``: the real-rig captures, checked (registered, exposure corrected);
- ``raw``: the real-rig captures averaged over their frames but neither registered nor
  exposure-corrected (``--register none --exposure none``): what ingest did before issue 21.

and measures, against the booth's answer sheet (``truth.npz``, read here for scoring only):

- registration: per capture, the angle of the residual rotation (applied motion after the
  true one), split into tilt and spin about the part's mean normal, and the residual
  displacement of the part's center, split along and across the normal;
- exposure: the fitted gains against the applied ones (%), and, for every model of
  :data:`spcp.ingest.exposure.MODELS`, the RMSE of the corrected painted colors against the
  noiseless painted truth at the pre exposure (the measurement that chose the default);
- frames: per-frame and averaged depth noise, color noise;
- datasets: rows, mean calibration color residual, the noise floor (a perfect predictor's test
  RMSE, :func:`spcp.booth.truth.noise_floor`).

    .venv/bin/python benchmarks/bench_rig.py [--out results-bench/rig] [--seeds 0,1,2]
        [--group A] [--points N] [--only 1-1,1-9]

Writes ``OUT/bench_rig.json``; the captures and datasets stay in OUT and are reused.

Held-out seeds for the edges' exact posterior (``spcp.ingest.edges._exact_motion``, built on
seeds 0-2 after their one miss, seed 1 plate 1-8, was diagnosed): booth seeds 3, 4 and 5,
fixed in the commit that added it, before any of their captures was written or scored
(``--seeds 3,4,5 --registration-only``); their numbers are reported as they come.

The issue's model criterion (a model trained through ingest on rig captures predicts new
captures within 1.05x of one trained on the ideal captures, three seeds): the product's kind
is trained on each seed's three datasets and scored on group C's seven held-out test captures
(ideal, booth seed 0: whole captures no dataset had; ``compare_models``). ``--no-model`` skips
it.
"""
from __future__ import annotations

import argparse
import json
import math
import sys
import time
from pathlib import Path

import numpy as np


def _captures(root: Path, group: str, seed: int, points: int | None, only, rig: bool
              ) -> list[Path]:
    from spcp.booth import write_group
    from spcp.booth.rig import RealRig

    folder = root / f"{group}-seed{seed}-{'rig' if rig else 'ideal'}"
    if not folder.exists():
        write_group(group, folder, seed=seed, points=points, only=only,
                    rig=RealRig() if rig else None)
    return sorted(p for p in folder.iterdir() if (p / "capture.json").is_file())


def _dataset(root: Path, name: str, dirs: list[Path], seed: int, register: str,
             exposure: str) -> dict:
    """Ingest as ``spcp ingest`` does; the dataset and its rig checks, with timings."""
    from spcp.booth.truth import noise_floor
    from spcp.ingest.capture import load_capture
    from spcp.ingest.dataset import build_dataset, write_dataset
    from spcp.ingest.palette import load_palette
    from spcp.ingest.rig import check_captures

    palette = load_palette()
    t0 = time.perf_counter()
    caps = [load_capture(d, palette) for d in dirs]
    t1 = time.perf_counter()
    caps = check_captures(caps, register=register, exposure=exposure)
    t2 = time.perf_counter()
    df, norm = build_dataset(caps, seed=seed, calibrate="profile", palette=palette,
                             overlap_only=True)
    t3 = time.perf_counter()
    write_dataset(root / f"{name}.parquet", df, norm, palette)
    infos = df.attrs["spcp"]["captures"]
    residuals = [i["calibration"]["residual_after"] for i in infos.values()
                 if i.get("calibration")]
    floor = noise_floor(df, dirs, "test")
    return {"caps": caps, "rows": int(len(df)), "df": df,
            "calibration_residual_mean": float(np.mean(residuals)),
            "noise_floor_test_rmse": float(floor["rmse"]),
            "seconds": {"load": t1 - t0, "rig_check": t2 - t1, "dataset": t3 - t2}}


def _registration_errors(cap) -> dict:
    """The applied registration against the booth's motion, for one real-rig capture."""
    from spcp.physics.rigid import rotation_angle_deg, rotation_vector

    with np.load(Path(cap.path) / "truth.npz", allow_pickle=False) as z:
        rot, trans = z["rig_rotation"], z["rig_translation_m"]
        part = z["part_m"]
        normals = z["normals"]
    reg = cap.rig.registration
    residual = reg.rotation @ rot              # pre -> post -> back onto pre
    n = (normals @ rot).mean(axis=0)           # the part's mean normal where it was sprayed
    n /= np.linalg.norm(n)
    w = rotation_vector(residual)
    center = part.mean(axis=0)
    back = reg.rotation @ (rot @ center + trans) + reg.translation_m
    err = back - center
    return {"capture": cap.meta.id, "applied": bool(reg.applied),
            "true_rotation_deg": rotation_angle_deg(rot),
            "true_shift_mm": 1e3 * float(np.linalg.norm(rot @ center + trans - center)),
            "rotation_err_deg": rotation_angle_deg(residual),
            "tilt_err_deg": math.degrees(float(np.linalg.norm(w - (w @ n) * n))),
            "spin_err_deg": math.degrees(abs(float(w @ n))),
            "translation_err_mm": 1e3 * float(np.linalg.norm(err)),
            "normal_err_mm": 1e3 * abs(float(err @ n)),
            "inplane_err_mm": 1e3 * float(np.linalg.norm(err - (err @ n) * n)),
            "surface_dof": reg.surface_dof}


def _exposure_errors(cap, raw) -> dict:
    """Gains against the applied ones, and each exposure model's corrected painted colors
    against the noiseless truth (``raw``: the same capture registered, exposure uncorrected)."""
    from spcp.booth.generate import PAINTED_EPS_UM
    from spcp.booth.truth import post_truth
    from spcp.ingest.exposure import MODELS, fit_exposure
    from spcp.ingest.rig import unreached_pairs

    with np.load(Path(cap.path) / "truth.npz", allow_pickle=False) as z:
        gains_true = z["rig_gains"]
    expo = cap.rig.exposure
    out = {"capture": cap.meta.id, "applied": bool(expo.applied),
           "gain_err_pct": [100 * float(g * t - 1) for g, t in zip(expo.gains, gains_true)]}
    truth = post_truth(raw, "painted_rgb")
    painted = post_truth(raw, "thickness_um") > PAINTED_EPS_UM
    pre_i, post_i = unreached_pairs(raw)
    rmse = {"none": _rmse(raw.post.colors[painted], truth[painted])}
    for model in MODELS:
        fit = fit_exposure(raw.pre.colors[pre_i], raw.post.colors[post_i], model=model)
        rmse[model] = _rmse(fit.apply(raw.post.colors)[painted], truth[painted])
    out["painted_rmse"] = rmse
    return out


def _rmse(a: np.ndarray, b: np.ndarray) -> float:
    return float(np.sqrt(np.mean(np.sum((a - b) ** 2, axis=1))))   # Eq. 24 norm


def _summary(values: list[float]) -> dict:
    v = np.asarray(values, dtype=np.float64)
    return {"mean": float(v.mean()), "median": float(np.median(v)), "max": float(v.max()),
            "n": int(len(v))}


# ----------------------------------------------------------------------- MODEL COMPARISON
def compare_models(datasets: dict[str, Path], test_dirs: list[Path], out: Path, seed: int
                   ) -> dict:
    """The issue's model criterion: the product's kind (spcp.models.protocol.PRODUCT_KIND)
    trained on each dataset (its seed) and scored on the same new captures with its own
    gun.json (spcp.experiments.new_parts.score_captures: whole captures no dataset had, their
    truly painted points against the clean painted color, beside the booth's physics floor).
    Returns per dataset the pooled RMSE and its floor, and ``rig_over_ideal`` (the goal: at
    most 1.05) and ``raw_over_ideal``."""
    from spcp.experiments.new_parts import score_captures
    from spcp.ingest.dataset import read_dataset
    from spcp.models.gun import write_model_gun
    from spcp.models.protocol import PRODUCT_KIND
    from spcp.models.train import train_model

    res: dict = {"kind": PRODUCT_KIND, "test_captures": [d.name for d in test_dirs]}
    for name, path in datasets.items():
        df, norm, pal = read_dataset(path)
        t0 = time.perf_counter()
        model, _ = train_model(PRODUCT_KIND, df, norm, pal, seed=seed)
        folder = out / f"model-{name}"
        model.save(folder)
        write_model_gun(folder, df.attrs.get("spcp"))
        sc = score_captures(folder, test_dirs, model=model)
        res[name] = {k: sc[k] for k in ("rmse", "floor_rmse", "ratio", "n", "core_rmse",
                                         "core_floor_rmse", "core_n")}
        res[name]["train_s"] = time.perf_counter() - t0
    for name in ("rig", "raw"):
        if name in res and "ideal" in res:
            res[f"{name}_over_ideal"] = res[name]["rmse"] / res["ideal"]["rmse"]
            # the core points (the floor within 0.02 of the truth): where the spraying's
            # random errors matter little, so the model's own error shows
            res[f"{name}_over_ideal_core"] = res[name]["core_rmse"] / res["ideal"]["core_rmse"]
    return res


def _test_captures(root: Path, points: int | None) -> list[Path]:
    """The new captures both models are scored on: group C's held-out test captures (seed 0,
    ideal; development bases, none of them in group A's datasets)."""
    from spcp.booth import protocols
    from spcp.experiments.booth_model import booth_captures

    return booth_captures(root / "booth", {"C": list(protocols.c_split("test-captures"))},
                          points=points)
# ------------------------------------------------------------------------------------------


def _registration_only(a) -> int:
    """The rig check of each seed's ideal and real-rig captures, the applied motion against
    the booth's (what registration changes; minutes instead of the whole benchmark)."""
    from spcp.ingest.capture import load_capture
    from spcp.ingest.rig import check_captures

    root = Path(a.out)
    root.mkdir(parents=True, exist_ok=True)
    only = a.only.split(",") if a.only else None
    report: dict = {"group": a.group, "points": a.points, "seeds": {}}
    for seed in (int(s) for s in a.seeds.split(",")):
        ideal = check_captures([load_capture(d) for d in
                                _captures(root, a.group, seed, a.points, only, rig=False)])
        rig = check_captures([load_capture(d) for d in
                              _captures(root, a.group, seed, a.points, only, rig=True)])
        changed = [c.meta.id for c in ideal if c.rig.changed]
        regs = [_registration_errors(c) | {"edge_pairs": c.rig.registration.edge_pairs}
                for c in rig]
        s = {k: _summary([r[k] for r in regs]) for k in
             ("rotation_err_deg", "tilt_err_deg", "spin_err_deg", "normal_err_mm",
              "inplane_err_mm", "translation_err_mm")}
        report["seeds"][seed] = {"ideal_changed_by_rig_check": changed, "registration": regs,
                                 "summary": s}
        print(f"seed {seed}: ideal captures changed by the rig check: {changed or 'none'}")
        print(f"  spin err median {s['spin_err_deg']['median']:.3f} max "
              f"{s['spin_err_deg']['max']:.3f} deg, within 0.1 deg: "
              f"{sum(r['spin_err_deg'] < 0.1 for r in regs)}/{len(regs)}; tilt max "
              f"{s['tilt_err_deg']['max']:.3f} deg; in-plane err median "
              f"{s['inplane_err_mm']['median']:.3f} max {s['inplane_err_mm']['max']:.3f} mm, "
              f"within 0.3 mm: {sum(r['inplane_err_mm'] < 0.3 for r in regs)}/{len(regs)}; "
              f"along the normal max {s['normal_err_mm']['max']:.3f} mm")
    path = root / "bench_rig_registration.json"
    path.write_text(json.dumps(report, indent=1, default=float) + "\n", encoding="utf-8")
    print(f"wrote {path}")
    return 0


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--out", default="results-bench/rig", help="working folder")
    ap.add_argument("--seeds", default="0,1,2", help="booth seeds (default 0,1,2)")
    ap.add_argument("--group", default="A", choices=("A", "B", "lure"))
    ap.add_argument("--points", type=int, default=None, help="points per capture "
                    "(default: the booth's)")
    ap.add_argument("--only", default=None, help="capture ids, comma-separated")
    ap.add_argument("--no-model", dest="model", action="store_false",
                    help="skip the model comparison (training and scoring)")
    ap.add_argument("--registration-only", action="store_true",
                    help="only the rig check and the recovered motion (no datasets, no "
                         "exposure models, no model); writes OUT/bench_rig_registration.json")
    a = ap.parse_args(argv)
    if a.registration_only:
        return _registration_only(a)
    from spcp.ingest.capture import load_capture
    from spcp.ingest.rig import check_capture

    root = Path(a.out)
    root.mkdir(parents=True, exist_ok=True)
    only = a.only.split(",") if a.only else None
    seeds = [int(s) for s in a.seeds.split(",")]
    report: dict = {"group": a.group, "points": a.points, "seeds": {}}
    for seed in seeds:
        ideal_dirs = _captures(root, a.group, seed, a.points, only, rig=False)
        rig_dirs = _captures(root, a.group, seed, a.points, only, rig=True)
        ideal = _dataset(root, f"{a.group}-seed{seed}-ideal", ideal_dirs, seed, "auto", "gain")
        rig = _dataset(root, f"{a.group}-seed{seed}-rig", rig_dirs, seed, "auto", "gain")
        raw = _dataset(root, f"{a.group}-seed{seed}-raw", rig_dirs, seed, "none", "none")
        changed = [c.meta.id for c in ideal["caps"] if c.rig.changed]
        regs = [_registration_errors(c) for c in rig["caps"]]
        expos = [_exposure_errors(c, check_capture(load_capture(c.path), exposure="none"))
                 for c in rig["caps"]]
        frames = [c.frames["post"].to_dict() for c in rig["caps"]]
        entry = {
            "ideal_changed_by_rig_check": changed,
            "datasets": {k: {kk: vv for kk, vv in d.items() if kk not in ("caps", "df")}
                         for k, d in (("ideal", ideal), ("rig", rig), ("raw", raw))},
            "registration": regs, "exposure": expos, "frames_post": frames,
            "summary": {
                "rotation_err_deg": _summary([r["rotation_err_deg"] for r in regs]),
                "tilt_err_deg": _summary([r["tilt_err_deg"] for r in regs]),
                "spin_err_deg": _summary([r["spin_err_deg"] for r in regs]),
                "normal_err_mm": _summary([r["normal_err_mm"] for r in regs]),
                "inplane_err_mm": _summary([r["inplane_err_mm"] for r in regs]),
                "translation_err_mm": _summary([r["translation_err_mm"] for r in regs]),
                "gain_err_pct_abs": _summary([abs(g) for e in expos for g in e["gain_err_pct"]]),
                "painted_rmse": {m: _summary([e["painted_rmse"][m] for e in expos])
                                 for m in expos[0]["painted_rmse"]},
                "depth_noise_frame_mm": _summary([1e3 * f["depth_noise_m"] for f in frames]),
                "depth_noise_averaged_mm": _summary([1e3 * f["averaged_depth_noise_m"]
                                                     for f in frames]),
            },
        }
        if a.model:
            entry["model"] = compare_models(
                {k: root / f"{a.group}-seed{seed}-{k}.parquet" for k in ("ideal", "rig", "raw")},
                _test_captures(root, a.points), root / f"models-seed{seed}", seed)
        else:
            entry["model"] = "not measured (--no-model)"
        report["seeds"][seed] = entry
        s = entry["summary"]
        print(f"seed {seed}: ideal captures changed by the rig check: {changed or 'none'}")
        print(f"  registration: rotation err median {s['rotation_err_deg']['median']:.3f} max "
              f"{s['rotation_err_deg']['max']:.3f} deg (tilt max {s['tilt_err_deg']['max']:.3f}, "
              f"spin max {s['spin_err_deg']['max']:.3f}); center err along the normal max "
              f"{s['normal_err_mm']['max']:.3f} mm, in-plane median "
              f"{s['inplane_err_mm']['median']:.3f} max {s['inplane_err_mm']['max']:.3f} mm")
        print(f"  exposure: |gain err| max {s['gain_err_pct_abs']['max']:.3f} %; painted RMSE "
              f"vs truth " + ", ".join(f"{m} {v['mean']:.4f}"
                                       for m, v in s["painted_rmse"].items()))
        for k in ("ideal", "rig", "raw"):
            d = entry["datasets"][k]
            print(f"  dataset {k}: {d['rows']} rows, calibration residual "
                  f"{d['calibration_residual_mean']:.4f}, noise floor "
                  f"{d['noise_floor_test_rmse']:.4f}, rig check "
                  f"{d['seconds']['rig_check']:.1f} s")
        m = entry["model"]
        if isinstance(m, dict):
            print(f"  model {m['kind']} on {len(m['test_captures'])} new captures: RMSE "
                  + ", ".join(f"{k} {m[k]['rmse']:.4f}" for k in ("ideal", "rig", "raw"))
                  + f" (floor {m['ideal']['floor_rmse']:.4f}); rig/ideal "
                  f"{m['rig_over_ideal']:.3f}, raw/ideal {m['raw_over_ideal']:.3f}; core "
                  + ", ".join(f"{k} {m[k]['core_rmse']:.4f}" for k in ("ideal", "rig", "raw"))
                  + f" (floor {m['ideal']['core_floor_rmse']:.4f}): rig/ideal "
                  f"{m['rig_over_ideal_core']:.3f}, raw/ideal {m['raw_over_ideal_core']:.3f}")
        else:
            print(f"  model: {m}")
    models = [e["model"] for e in report["seeds"].values() if isinstance(e["model"], dict)]
    if models:
        for key in ("rig_over_ideal", "rig_over_ideal_core"):
            r = [m[key] for m in models]
            report[key] = _summary(r)
            print(f"{key} over {len(r)} seeds: mean {np.mean(r):.3f}, min {min(r):.3f}, "
                  f"max {max(r):.3f} (goal: at most 1.05)")
    path = root / "bench_rig.json"
    path.write_text(json.dumps(report, indent=1, default=float) + "\n", encoding="utf-8")
    print(f"wrote {path}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
