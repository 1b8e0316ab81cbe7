"""The paper's model comparison: seven models per booth group, Tables 3, 4 and 6 and Fig. 13.

:func:`run_comparison` does one booth group end to end (captures -> dataset -> seven models ->
test metrics and the noise floor -> tables and figure) and writes everything under one folder;
:func:`write_combined` puts groups A and B side by side as the paper prints them. The tables
and the figure are drawn by :mod:`spcp.figures.tables`. Booth captures made here are reused
through the stage stamps of :mod:`spcp.stages`, the same scheme as ``spcp reproduce``.
"""
from __future__ import annotations

import json
import os
import time
from pathlib import Path
from typing import Callable

from spcp.errors import InputError
from spcp.fileio import write_text
from spcp.figures import render
from spcp.figures.tables import (LABELS, dataset_note, fig13, table3, table4, table6,
                                 write_table)
from spcp.jsonable import jsonable
from spcp.progress import pbar
from spcp.schema import MODEL_KINDS, SPLITS
from spcp.stages import Context, Sizes, Stage, run_stages


def comparison_settings(quick: bool = False, epochs: int | None = None) -> dict[str, dict]:
    """Hyperparameter overrides per model kind for the comparison (full or quick).

    Full mode trains the networks 40 epochs (Fig. 13 runs past the paper's epoch 30) and gives
    PSO 8 particles x 6 generations of 4-epoch runs on 20k rows; quick mode is a smoke run.
    The scikit-learn kinds keep the Table 5 settings in both modes.
    """
    n = epochs if epochs is not None else (4 if quick else 40)
    pso = ({"pso_pop": 4, "pso_generations": 2, "pso_epochs": 1, "pso_max_train": 4000}
           if quick else {"pso_pop": 8, "pso_generations": 6, "pso_epochs": 4,
                          "pso_max_train": 20000})
    return {"spcp-ann": {"epochs": n}, "mlp": {"epochs": n}, "mlp-pso": {"epochs": n, **pso},
            "lr": {}, "adaboost": {}, "rf": {}, "svr": {}}


def network_epochs(sizes: Sizes) -> int:
    """SPCP-ANN's epochs in the comparison at these sizes."""
    return int(comparison_settings(sizes.quick, sizes.epochs)["spcp-ann"]["epochs"])


def _booth_captures(group: str, out: Path, seed: int, points: int | None) -> list[Path]:
    """The group's booth captures in ``out/captures`` (reused when made with the same options).

    The captures are a :mod:`spcp.stages` stage of ``out``, so a rerun with the same options
    reuses them and another seed or size writes them again.
    """
    from spcp.booth import write_group

    def booth(ctx: Context) -> dict:
        dirs = write_group(group, ctx.fresh("captures"), seed=ctx.seed, points=points)
        return {"captures": [Path(d).name for d in dirs]}

    sizes = Sizes(f"comparison-{group}", points={group: points}, only={group: None})
    reports = run_stages(out, [Stage("booth", f"booth captures of group {group}",
                                     ("captures",), (), booth)], sizes=sizes, seed=seed)
    return [out / "captures" / c for c in reports[0].info["captures"]]


def run_comparison(group: str, out_dir: str | os.PathLike, *,
                   dataset_path: str | os.PathLike | None = None, quick: bool = False,
                   seed: int = 0, epochs: int | None = None,
                   capture_dirs: list[str | os.PathLike] | None = None,
                   kinds: tuple[str, ...] = MODEL_KINDS) -> dict:
    """Train and test every model on one group and write Tables 3, 4, 6 and Fig. 13.

    Args:
        group: "A" or "B" (the booth protocol of Table 1 or 2).
        out_dir: output folder: ``captures/`` (when generated), ``dataset.parquet``,
            ``models/<kind>/``, ``table3|4|6.csv|md``, ``fig13.png``, ``comparison.json``.
        dataset_path: an existing dataset; None generates booth captures and the dataset,
            with the coverage calibration of step b (Sec. 2.3) as the paper always does it.
        quick: smoke-test sizes (fewer booth points and epochs, a tiny PSO budget).
        seed: booth, split, weights and ensembles.
        epochs: network epochs (overrides the mode's default).
        capture_dirs: booth captures of ``dataset_path`` for the noise floor (None: none,
            unless the captures were generated here).
        kinds: the model kinds to run.

    Returns:
        The JSON-able result, also written to ``comparison.json``: ``group``, ``dataset``,
        ``captures`` (folders, when known), ``calibration`` (the dataset's step b,
        :func:`spcp.coverage.calibration_summary`, or None), ``models`` (per kind: folder,
        n_parameters, lr, hyperparameters, history, seconds),
        ``metrics`` (per kind: rmse, mre, de2000, n on the test split), ``noise_floor`` and
        ``noise_floor_val`` (or None), ``ranking`` (kinds by test RMSE), ``files``.
    """
    from spcp.capture import load_capture
    from spcp.coverage import calibration_summary
    from spcp.dataset import build_dataset, read_dataset, write_dataset
    from spcp.evaluation import evaluate_model, noise_floor
    from spcp.palette import load_palette
    from spcp.train import train_model

    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    if dataset_path is None:
        capture_dirs = list(_booth_captures(group, out, seed, 1500 if quick else None))
        palette = load_palette()
        # Sec. 2.3 step b, as the paper always does: each capture's simulated coverage is
        # fitted to its color-changed region (aim shift and R) before the rows are taken.
        df, norm = build_dataset([load_capture(d, palette) for d in capture_dirs], seed=seed,
                                 calibrate=True, palette=palette)
        dataset_path = out / "dataset.parquet"
        write_dataset(dataset_path, df, norm, palette)
    df, norm, palette = read_dataset(dataset_path)
    settings = comparison_settings(quick, epochs)
    result: dict = {"group": group, "dataset": str(dataset_path), "quick": bool(quick),
                    "seed": int(seed), "n_rows": {s: int((df["split"] == s).sum())
                                                 for s in SPLITS},
                    "captures": [str(d) for d in capture_dirs or []],
                    "calibration": calibration_summary(df.attrs.get("spcp")),
                    "models": {}, "metrics": {}, "noise_floor": None, "noise_floor_val": None}
    if capture_dirs:
        result["noise_floor"] = noise_floor(df, capture_dirs, "test")
        result["noise_floor_val"] = noise_floor(df, capture_dirs, "val")
    for kind in pbar(kinds, desc=f"models (group {group})"):
        t0 = time.perf_counter()
        model, history = train_model(kind, df, norm, palette, seed=seed, **settings[kind])
        seconds = time.perf_counter() - t0
        folder = out / "models" / kind
        model.save(folder)
        result["models"][kind] = {"folder": str(folder), "n_parameters": model.n_parameters(),
                                  "lr": model.hp.get("lr"),
                                  "hyperparameters": model.hp, "history": history,
                                  "seconds": seconds}
        result["metrics"][kind] = evaluate_model(model, df, "test")
    result["ranking"] = sorted(result["metrics"], key=lambda k: result["metrics"][k]["rmse"])
    result["files"] = write_outputs({group: result}, out)
    write_text(out / "comparison.json", json.dumps(result, indent=1, default=jsonable))
    return result


def write_outputs(results: dict[str, dict], out_dir: str | os.PathLike) -> list[str]:
    """Tables 3, 4 and 6 as CSV + Markdown, and Fig. 13 as PNG."""
    out = Path(out_dir)
    files = []
    note = dataset_note(results)
    for stem, df, n in (("table3", table3(results), ""), ("table4", table4(results), note),
                        ("table6", table6(results), note)):
        files += write_table(df, out, stem, n)
    files += render.save(fig13(results), out / "fig13.png", svg=False, dpi=120)
    return [str(f) for f in files]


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
        from spcp.experiments.data import capture_dirs

        folder = ctx.fresh(f"comparison/{group}")
        dataset = ctx.out / "datasets" / f"{group}.parquet"
        res = run_comparison(group, folder, dataset_path=dataset,
                             quick=ctx.sizes.quick, seed=ctx.seed, epochs=ctx.sizes.epochs,
                             capture_dirs=list(capture_dirs(ctx, group)))
        return {"ranking": res["ranking"], "metrics": res["metrics"],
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
    best = {g: LABELS[results[g]["ranking"][0]] for g in results}
    nets = ", ".join(f"{g}: {results[g]['models']['spcp-ann']['n_parameters']:,}" for g in m)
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
         "sentence": "Test RMSE / MRE of the networks; SPCP-ANN: "
                     + "; ".join(f"{g} {ann[g]['rmse']:.4f} / {ann[g]['mre']:.2f} %" for g in ann)
                     + " (paper: A 0.0288 / 7.743 %, B 0.0177 / 6.814 %)."},
        {"label": "Table 6", "table": "tables/table6.md", "csv": "tables/table6.csv",
         "title": "Test-set RMSE and MRE of LR, AdaBoost, SVR, RF and SPCP-ANN",
         "sentence": "SPCP-ANN against the classical regressors; lowest test RMSE here: "
                     + ", ".join(f"{g} {best[g]}" for g in best) + "."},
    ]
    return {"entries": entries}
