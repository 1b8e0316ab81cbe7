"""The paper's model comparison: seven models per booth group, Tables 3, 4 and 6 and Fig. 13.

:func:`run_comparison` does one booth group end to end (captures -> dataset -> seven models ->
test metrics and the noise floor -> tables and figure) and writes everything under one folder;
:func:`write_combined` puts groups A and B side by side as the paper prints them. The tables
and the figure are drawn by :mod:`spcp.figures.tables`. Booth captures made here are reused
through the stage stamps of :mod:`spcp.experiments.stages`, the same scheme as ``spcp reproduce``.
"""
from __future__ import annotations

import hashlib
import json
import os
import time
from pathlib import Path
from typing import Callable

from spcp._plumbing.errors import InputError
from spcp._plumbing.fileio import write_text
from spcp._plumbing.jsonable import jsonable
from spcp._plumbing.progress import pbar
from spcp.booth import write_group
from spcp.booth.truth import noise_floor
from spcp.experiments.data import capture_dirs
from spcp.experiments.settings import GROUP_CALIBRATION, comparison_settings
from spcp.experiments.spread import ranking_sentence, summarize
from spcp.experiments.stages import Context, Sizes, Stage, run_stages
from spcp.figures import render
from spcp.figures.tables import (CLASSICAL, LABELS, NETWORKS, dataset_note, fig13, table3, table4,
                                 table6, write_table)
from spcp.ingest.capture import load_capture
from spcp.ingest.coverage import calibration_summary
from spcp.ingest.dataset import build_dataset, read_dataset, split_labels, write_dataset
from spcp.ingest.rig import check_captures
from spcp.ingest.palette import load_palette
from spcp.ingest.schema import SPLITS
from spcp.models.evaluation import evaluate_model
from spcp.models.protocol import MODEL_KINDS
from spcp.models.train import train_model

#: the test metrics every run reports (spcp.models.metrics.color_metrics)
METRICS = ("rmse", "mre", "de2000")


def _booth_captures(group: str, out: Path, seed: int, points: int | None) -> list[Path]:
    """The group's booth captures in ``out/captures`` (reused when made with the same options).

    The captures are a :mod:`spcp.experiments.stages` stage of ``out``, so a rerun with the same
    options reuses them and another seed or size writes them again.
    """
    def booth(ctx: Context) -> dict:
        dirs = write_group(group, ctx.fresh("captures"), seed=ctx.seed, points=points)
        return {"captures": [Path(d).name for d in dirs]}

    sizes = Sizes(f"comparison-{group}", points={group: points}, only={group: None})
    reports = run_stages(out, [Stage("booth", f"booth captures of group {group}",
                                     ("captures",), (), booth)], sizes=sizes, seed=seed)
    return [out / "captures" / c for c in reports[0].info["captures"]]


#: seeds per model in the comparison (split and training): the tables show their spread
N_SEEDS = 3


def run_comparison(group: str, out_dir: str | os.PathLike, *,
                   dataset_path: str | os.PathLike | None = None, quick: bool = False,
                   seed: int = 0, epochs: int | None = None,
                   capture_dirs: list[str | os.PathLike] | None = None,
                   kinds: tuple[str, ...] = MODEL_KINDS, n_seeds: int = N_SEEDS,
                   points: int | None = None,
                   calibrate: bool | str = GROUP_CALIBRATION) -> dict:
    """Train and test every model on one group, on ``n_seeds`` seeds, and write Tables 3, 4, 6
    and Fig. 13 with the spread over the seeds.

    Seed ``seed + i`` sets run i's train/val/test split (run 0 keeps the dataset's own split,
    which is ``seed``'s when the dataset is generated here) and its training (weights, batch
    order, subsamples, ensembles). Each run is a :mod:`spcp.experiments.stages` stage of
    ``out_dir`` (``runs/seed<s>/``), reused on a rerun with the same dataset bytes, settings and
    kinds.

    Args:
        group: "A" or "B" (the booth protocol of Table 1 or 2).
        out_dir: output folder: ``captures/`` (when generated), ``dataset.parquet``,
            ``models/<kind>/`` (the first seed's models), ``runs/seed<s>/`` (the other seeds'
            models and every run's ``run.json``), ``table3|4|6.csv|md``, ``fig13.png``,
            ``comparison.json``.
        dataset_path: an existing dataset; None generates booth captures and the dataset,
            calibrated with ``calibrate`` (by default as the group datasets are: the spray
            profile), and for group B only the crossed sprays' points over the gradient (Fig. 7 g).
        quick: smoke-test sizes (fewer booth points and epochs, a tiny PSO budget).
        seed: booth and the first run's split and training; run i uses ``seed + i``.
        epochs: network epochs (overrides the mode's default).
        capture_dirs: booth captures of ``dataset_path`` for the noise floor (None: none,
            unless the captures were generated here).
        kinds: the model kinds to run.
        n_seeds: runs per model (at least 1; the spread needs 2, the tables' default is 3).
        points: points per generated booth capture (None: 1500 in quick mode, the booth's
            default otherwise); unused with ``dataset_path``.
        calibrate: the generated dataset's calibration (``build_dataset(calibrate=...)``;
            default the group datasets' ``GROUP_CALIBRATION``); unused with ``dataset_path``.

    Returns:
        The JSON-able result, also written to ``comparison.json``: ``group``, ``dataset``,
        ``seeds``, ``captures`` (folders, when known), ``calibration`` (the dataset's step b,
        :func:`spcp.ingest.coverage.calibration_summary`, or None), ``models`` (per kind, the first
        seed's: folder, n_parameters, lr, hyperparameters, history, seconds), ``runs`` (per
        seed: seed, split_seed, metrics, models, noise floors), ``metrics`` (per kind: the mean
        over the seeds of rmse, mre, de2000, and n, on the test split), ``spread`` (per kind
        and metric: :func:`spcp.experiments.spread.summarize` of the per-seed values),
        ``noise_floor`` / ``noise_floor_val`` (means over the seeds' splits, or None),
        ``ranking`` (kinds by mean test RMSE), ``ranking_sentence`` (what the spread lets one
        say, :func:`spcp.experiments.spread.ranking_sentence`), ``files``.
    """
    if isinstance(n_seeds, bool) or not isinstance(n_seeds, int) or n_seeds < 1:
        raise InputError("n_seeds", f"must be a positive integer, got {n_seeds!r}")
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    if dataset_path is None:
        n = points if points is not None else (1500 if quick else None)
        capture_dirs = list(_booth_captures(group, out, seed, n))
        palette = load_palette()
        # Sec. 2.3 step b, taken further (GROUP_CALIBRATION): each capture's simulated film is
        # fitted to its color change (spcp.ingest.profile: aim, flow, footprint, beta) before the
        # rows are taken.
        # Group B keeps only the crossed sprays' points over the gradient (Fig. 7 g).
        # registered and exposure-checked first, as spcp ingest does (spcp.ingest.rig); the
        # booth's own captures come back unchanged
        caps = check_captures([load_capture(d, palette) for d in capture_dirs])
        df, norm = build_dataset(caps, seed=seed,
                                 calibrate=calibrate, palette=palette,
                                 overlap_only=True)
        dataset_path = out / "dataset.parquet"
        write_dataset(dataset_path, df, norm, palette)
    df, norm, palette = read_dataset(dataset_path)
    settings = comparison_settings(quick, epochs)
    seeds = [int(seed) + i for i in range(n_seeds)]
    dirs: list[str | os.PathLike] = [str(d) for d in capture_dirs or []]
    # what a run depends on beyond its seed: the dataset's bytes, the settings, the kinds and
    # the captures of the noise floor
    key = hashlib.sha256(Path(dataset_path).read_bytes() + json.dumps(
        [settings, list(kinds), dirs], sort_keys=True, default=jsonable).encode()).hexdigest()
    stages = [Stage(f"seed-{s}", f"{len(kinds)} models on group {group}, seed {s}",
                    _run_outputs(i, s), (), _seed_run(group, df, norm, palette, settings, kinds,
                                                      dirs, i, s))
              for i, s in enumerate(seeds)]
    run_stages(out, stages, sizes=Sizes(f"comparison-{group}-{key[:16]}", epochs=epochs,
                                        quick=quick), seed=seed)
    runs = [json.loads((out / _run_json(s)).read_text(encoding="utf-8")) for s in seeds]
    result: dict = {"group": group, "dataset": str(dataset_path), "quick": bool(quick),
                    "seed": int(seed), "seeds": seeds,
                    "n_rows": {s: int((df["split"] == s).sum()) for s in SPLITS},
                    "captures": dirs, "calibration": calibration_summary(df.attrs.get("spcp")),
                    "overlap_only": bool((df.attrs.get("spcp") or {}).get("overlap_only")),
                    "models": runs[0]["models"], "runs": runs}
    result.update(aggregate(runs, kinds))
    result["ranking_sentence"] = ranking_sentence(
        {k: result["spread"][k]["rmse"] for k in kinds}, LABELS)
    result["files"] = write_outputs({group: result}, out)
    write_text(out / "comparison.json", json.dumps(result, indent=1, default=jsonable))
    return result


def _run_json(seed: int) -> str:
    return f"runs/seed{seed}/run.json"


def _run_outputs(i: int, seed: int) -> tuple[str, ...]:
    return (("models",) if i == 0 else ()) + (_run_json(seed),)


def _seed_run(group: str, df, norm, palette, settings: dict, kinds: tuple[str, ...],
              capture_dirs: list[str | os.PathLike], i: int, seed: int
              ) -> Callable[[Context], dict]:
    """The stage body of run i: split with its seed, train and test every kind, save them."""
    def run(ctx: Context) -> dict:

        folder = ctx.fresh(f"runs/seed{seed}")
        models_dir = ctx.fresh("models") if i == 0 else folder / "models"
        rows = df
        if i > 0:   # run 0 keeps the dataset's split; the others draw their own
            rows = df.copy()
            rows["split"] = split_labels(len(df), seed)
        res: dict = {"seed": seed, "split_seed": "dataset" if i == 0 else seed,
                     "models": {}, "metrics": {}, "noise_floor": None, "noise_floor_val": None}
        if capture_dirs:
            res["noise_floor"] = noise_floor(rows, capture_dirs, "test")
            res["noise_floor_val"] = noise_floor(rows, capture_dirs, "val")
        for kind in pbar(kinds, desc=f"models (group {group}, seed {seed})"):
            t0 = time.perf_counter()
            model, history = train_model(kind, rows, norm, palette, seed=seed,
                                         **settings[kind])
            seconds = time.perf_counter() - t0
            model.save(models_dir / kind)
            res["models"][kind] = {"folder": str(models_dir / kind),
                                   "n_parameters": model.n_parameters(),
                                   "lr": model.hp.get("lr"), "hyperparameters": model.hp,
                                   "history": history, "seconds": seconds}
            res["metrics"][kind] = evaluate_model(model, rows, "test")
        write_text(folder / "run.json", json.dumps(res, indent=1, default=jsonable))
        return {"metrics": res["metrics"]}
    return run


def aggregate(runs: list[dict], kinds: tuple[str, ...] | list[str]) -> dict:
    """Means and spreads over per-seed runs (each with ``metrics`` and ``noise_floor``).

    Returns:
        ``{"metrics", "spread", "noise_floor", "noise_floor_val", "noise_floor_spread",
        "ranking"}``: per kind the mean of each metric over the runs (``n`` of the first run),
        :func:`spcp.experiments.spread.summarize` of each metric, the noise floors likewise,
        and the kinds by mean test RMSE.
    """
    out: dict = {"metrics": {}, "spread": {}, "noise_floor": None, "noise_floor_val": None,
                 "noise_floor_spread": None}
    for kind in kinds:
        per = [r["metrics"][kind] for r in runs]
        out["spread"][kind] = {m: summarize([p[m] for p in per]) for m in METRICS}
        out["metrics"][kind] = {**{m: out["spread"][kind][m]["mean"] for m in METRICS},
                                "n": int(per[0]["n"])}
    for key in ("noise_floor", "noise_floor_val"):
        floors: list[dict] = [r[key] for r in runs if r.get(key)]
        if floors and len(floors) == len(runs):
            spread = {m: summarize([f[m] for f in floors]) for m in METRICS}
            out[key] = {**{m: spread[m]["mean"] for m in METRICS}, "n": int(floors[0]["n"])}
            if key == "noise_floor":
                out["noise_floor_spread"] = spread
    out["ranking"] = sorted(out["metrics"], key=lambda k: out["metrics"][k]["rmse"])
    return out


def write_outputs(results: dict[str, dict], out_dir: str | os.PathLike) -> list[str]:
    """Tables 3, 4 and 6 as CSV + Markdown, and Fig. 13 as PNG."""
    out = Path(out_dir)
    files = []
    note = dataset_note(results)
    said = {kinds: "\n\n".join(f"Group {g}: {table_ranking(res, kinds)}"
                                for g, res in results.items())
            for kinds in (NETWORKS, CLASSICAL)}
    for stem, df, n in (("table3", table3(results), ""),
                        ("table4", table4(results), _paragraphs(note, said[NETWORKS])),
                        ("table6", table6(results), _paragraphs(note, said[CLASSICAL]))):
        files += write_table(df, out, stem, n)
    files += render.save(fig13(results), out / "fig13.png", svg=False, dpi=120)
    return [str(f) for f in files]


def table_ranking(result: dict, kinds: tuple[str, ...]) -> str:
    """The ranking sentence of one group's result over some kinds (a table's models)."""
    spread = result.get("spread") or {}
    have = [k for k in kinds if k in spread]
    if not have:
        return "no per-seed spread recorded (an older comparison.json), so no ranking is stated."
    return ranking_sentence({k: spread[k]["rmse"] for k in have}, LABELS)


def _paragraphs(*texts: str) -> str:
    return "\n\n".join(t for t in texts if t)


def load_comparison(out_dir: str | os.PathLike) -> dict:
    """The result of an earlier :func:`run_comparison` (its ``comparison.json``)."""
    p = Path(out_dir) / "comparison.json"
    try:
        return json.loads(p.read_text(encoding="utf-8"))
    except FileNotFoundError:
        raise InputError(p, "no such file (run the comparison first)") from None
    except ValueError:
        raise InputError(p, "not valid JSON") from None


def write_combined(results: dict[str, dict], out_dir: str | os.PathLike) -> list[str]:
    """Groups side by side (e.g. ``{"A": load_comparison(a), "B": load_comparison(b)}``):
    Tables 3, 4, 6 and the two-panel Fig. 13, as the paper prints them."""
    return write_outputs(results, out_dir)


# --------------------------------------------------------------------------- reproduce stages
def comparison_stage(group: str) -> Callable[[Context], dict]:
    """The ``compare-<group>`` stage: :func:`run_comparison` on the chain's dataset."""
    def run(ctx: Context) -> dict:

        folder = ctx.fresh(f"comparison/{group}")
        dataset = ctx.out / "datasets" / f"{group}.parquet"
        res = run_comparison(group, folder, dataset_path=dataset,
                             quick=ctx.sizes.quick, seed=ctx.seed, epochs=ctx.sizes.epochs,
                             capture_dirs=list(capture_dirs(ctx, group)))
        return {"ranking": res["ranking"], "metrics": res["metrics"],
                "rmse_spread": {k: v["rmse"] for k, v in res["spread"].items()},
                "seeds": res["seeds"], "ranking_sentence": res["ranking_sentence"],
                "noise_floor": res["noise_floor"],
                "seconds": {k: m["seconds"] for k, m in res["models"].items()}}
    return run


def tables_stage(ctx: Context) -> dict:
    """The ``tables`` stage: groups A and B side by side, with the index's entries."""
    folder = ctx.fresh("tables")
    results = {g: load_comparison(ctx.out / "comparison" / g) for g in ("A", "B")}
    write_combined(results, folder)
    m = {g: results[g]["metrics"] for g in results}
    ann = {g: m[g]["spcp-ann"] for g in m}
    nets = ", ".join(f"{g}: {results[g]['models']['spcp-ann']['n_parameters']:,}" for g in m)
    seeds = {g: len(results[g].get("seeds", [results[g].get("seed")])) for g in results}
    said = {t: " ".join(f"Group {g}: {table_ranking(results[g], kinds)}" for g in results)
            for t, kinds in (("4", NETWORKS), ("6", CLASSICAL))}
    entries = [
        {"label": "Table 3", "table": "tables/table3.md", "csv": "tables/table3.csv",
         "title": "Training consumption of the three networks",
         "sentence": f"Optimizer, learning rate and parameter count of the three networks "
                     f"(SPCP-ANN has {nets} parameters; the paper's has about 155k)."},
        {"label": "Fig. 13", "image": "tables/fig13.png",
         "title": "Validation RMSE during training, groups A and B",
         "sentence": "Validation RMSE (Eq. 24) per epoch of the multi-hidden-layer MLP, the "
                     "PSO-tuned single-hidden-layer MLP and SPCP-ANN on each group."},
        {"label": "Table 4", "table": "tables/table4.md", "csv": "tables/table4.csv",
         "title": "Test-set RMSE and MRE of the three networks",
         "sentence": "Test RMSE / MRE of the networks, means over "
                     + ", ".join(f"{seeds[g]} seeds ({g})" for g in seeds) + "; SPCP-ANN: "
                     + "; ".join(f"{g} {ann[g]['rmse']:.4f} / {ann[g]['mre']:.2f} %" for g in ann)
                     + " (paper: A 0.0288 / 7.743 %, B 0.0177 / 6.814 %). " + said["4"]},
        {"label": "Table 6", "table": "tables/table6.md", "csv": "tables/table6.csv",
         "title": "Test-set RMSE and MRE of LR, AdaBoost, SVR, RF and SPCP-ANN",
         "sentence": "SPCP-ANN against the classical regressors. " + said["6"]},
    ]
    return {"entries": entries}
