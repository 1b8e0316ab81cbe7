"""The paper's model comparison: Tables 3, 4 and 6 and Fig. 13, with the paper's numbers beside.

:func:`run_comparison` does one booth group end to end (captures -> dataset -> seven models ->
test metrics and the noise floor -> tables and figure) and writes everything under one folder;
:func:`write_combined` puts groups A and B side by side as the paper prints them. The tables
report what our data shows; the paper's numbers sit in columns marked "(paper)".
"""
from __future__ import annotations

import json
import os
import time
from pathlib import Path

import numpy as np
import pandas as pd

from spcp.errors import InputError
from spcp.fileio import atomic_path, write_text
from spcp.progress import pbar

LABELS = {"spcp-ann": "Ours (SPCP-ANN)", "mlp": "Multi-hidden-layer MLP",
          "mlp-pso": "Single-hidden-layer MLP with PSO", "lr": "LR", "adaboost": "AdaBoost",
          "rf": "Random Forest", "svr": "SVR"}
NETWORKS = ("mlp", "mlp-pso", "spcp-ann")                     # Table 3, 4 and Fig. 13 order
CLASSICAL = ("lr", "adaboost", "svr", "rf", "spcp-ann")       # Table 6 order
ALL_KINDS = ("spcp-ann", "mlp", "mlp-pso", "lr", "adaboost", "rf", "svr")
FLOOR_LABEL = "Noise floor (perfect predictor)"

#: Table 3 of the paper: optimizer, learning rate, parameter count
PAPER_TABLE3 = {"mlp-pso": ("Adam", "0.0087 (after PSO)", "≈1k (after PSO)"),
                "mlp": ("Adam", "0.001", "≈155k"), "spcp-ann": ("Adam", "0.001", "≈155k")}
#: Tables 4 and 6 of the paper: (group, model) -> (test RMSE, test MRE %)
PAPER_METRICS = {
    ("A", "mlp"): (0.0840, 21.10), ("A", "mlp-pso"): (0.0464, 11.64),
    ("A", "spcp-ann"): (0.0288, 7.743), ("B", "mlp"): (0.0584, 28.01),
    ("B", "mlp-pso"): (0.0258, 12.35), ("B", "spcp-ann"): (0.0177, 6.814),
    ("A", "lr"): (0.1655, 42.65), ("A", "adaboost"): (0.0942, 23.20),
    ("A", "svr"): (0.0597, 15.39), ("A", "rf"): (0.0476, 12.30),
    ("B", "lr"): (0.0753, 36.28), ("B", "adaboost"): (0.0509, 24.62),
    ("B", "svr"): (0.0498, 23.84), ("B", "rf"): (0.0228, 10.93),
}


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


# -- tables ----------------------------------------------------------------------------------
def table3(results: dict[str, dict]) -> pd.DataFrame:
    """Table 3: optimizer, learning rate and parameter count of the three networks, per group
    (PSO picks the single-hidden-layer network's size and rate on each group's data)."""
    rows = []
    for (group, result), kind in ((g, k) for g in results.items() for k in NETWORKS):
        m = result["models"].get(kind)
        if m is None:
            continue
        lr = m["lr"]
        note = ""
        if kind == "mlp-pso":
            p = m["hyperparameters"]["pso_result"] or {}
            note = (f"PSO: hidden {m['hyperparameters']['hidden']}, {p.get('pop')} particles x "
                    f"{p.get('generations')} generations of {p.get('epochs')}-epoch runs on "
                    f"{p.get('n_train')} rows")
        po, plr, pn = PAPER_TABLE3[kind]
        rows.append({"Dataset": group, "Model": LABELS[kind], "Optimizer": "Adam", "Learning rate": f"{lr:.4g}",
                     "Parameters": m["n_parameters"], "Optimizer (paper)": po,
                     "Learning rate (paper)": plr, "Parameters (paper)": pn, "Note": note})
    return pd.DataFrame(rows)


def metrics_table(results: dict[str, dict], kinds: tuple[str, ...]) -> pd.DataFrame:
    """Test-set RMSE (Eq. 24), MRE (Eq. 25) and Delta E 2000 per group and model, the noise
    floor, and the paper's RMSE / MRE (Tables 4 and 6)."""
    rows = []
    for group, res in results.items():
        for kind in kinds:
            if kind not in res["metrics"]:
                continue
            m = res["metrics"][kind]
            prmse, pmre = PAPER_METRICS.get((group, kind), (np.nan, np.nan))
            rows.append({"Dataset": group, "Model": LABELS[kind], "RMSE": m["rmse"],
                         "MRE (%)": m["mre"], "ΔE2000": m["de2000"], "n": m["n"],
                         "RMSE (paper)": prmse, "MRE % (paper)": pmre,
                         "Note": res["models"][kind]["history"].get("note", "")})
        nf = res.get("noise_floor")
        if nf:
            rows.append({"Dataset": group, "Model": FLOOR_LABEL, "RMSE": nf["rmse"],
                         "MRE (%)": nf["mre"], "ΔE2000": nf["de2000"], "n": nf["n"],
                         "RMSE (paper)": np.nan, "MRE % (paper)": np.nan,
                         "Note": "booth truth.npz vs captured color"})
    return pd.DataFrame(rows)


def table4(results: dict[str, dict]) -> pd.DataFrame:
    """Table 4: the three networks on each group's test set."""
    return metrics_table(results, NETWORKS)


def table6(results: dict[str, dict]) -> pd.DataFrame:
    """Table 6: LR, AdaBoost, SVR, random forest and SPCP-ANN on each group's test set."""
    return metrics_table(results, CLASSICAL)


def to_markdown(df: pd.DataFrame) -> str:
    """A GitHub Markdown table (4 significant digits; empty for missing values)."""
    def cell(v) -> str:
        if isinstance(v, (float, np.floating)):
            return "" if np.isnan(v) else f"{v:.4g}"
        return str(v).replace("|", "\\|")
    lines = ["| " + " | ".join(df.columns) + " |", "|" + "---|" * len(df.columns)]
    lines += ["| " + " | ".join(cell(v) for v in row) + " |" for row in df.itertuples(False)]
    return "\n".join(lines) + "\n"


def write_table(df: pd.DataFrame, out_dir: str | os.PathLike, stem: str,
                note: str = "") -> list[Path]:
    """``stem.csv`` and ``stem.md`` in ``out_dir`` (atomic); ``note`` goes under the
    Markdown table."""
    out = Path(out_dir)
    with atomic_path(out / f"{stem}.csv") as tmp:
        df.to_csv(tmp, index=False)
    write_text(out / f"{stem}.md", to_markdown(df) + (f"\n{note}\n" if note else ""))
    return [out / f"{stem}.csv", out / f"{stem}.md"]


def dataset_note(results: dict[str, dict]) -> str:
    """How each group's dataset simulated its thickness: with the coverage calibration of
    Sec. 2.3 step b (aim shift and R fitted per capture, mean IoU before -> after) or with
    capture.json's gun and trajectory as recorded."""
    lines = []
    for group, res in results.items():
        c = res.get("calibration")
        if c:
            lines.append(f"Group {group}: thickness simulated after the coverage calibration "
                         f"(Sec. 2.3 step b) of {c['calibrated']} of {c['captures']} captures: "
                         f"aim shift (mean {c['shift_mm_mean']:.1f} mm, max "
                         f"{c['shift_mm_max']:.1f} mm) and R fitted to the color-changed "
                         f"region, mean IoU {c['iou_before']:.3f} -> {c['iou_after']:.3f}.")
        elif "calibration" in res:
            lines.append(f"Group {group}: dataset without coverage calibration (step b): "
                         f"thickness from capture.json's gun on the recorded trajectory.")
    return "\n\n".join(lines)


# -- Fig. 13 ---------------------------------------------------------------------------------
def fig13(results: dict[str, dict]):
    """Fig. 13: validation RMSE per epoch of the three networks, one panel per group.

    The dotted line is the noise floor on the validation split when known.
    """
    import matplotlib.pyplot as plt
    from matplotlib.ticker import MaxNLocator

    groups = list(results)
    fig, axes = plt.subplots(1, len(groups), figsize=(5.5 * len(groups), 4.2), squeeze=False)
    for ax, group in zip(axes[0], groups):
        res = results[group]
        for kind in NETWORKS:
            if kind in res["models"]:
                v = res["models"][kind]["history"]["val_rmse"]
                ax.plot(np.arange(1, len(v) + 1), v, marker="." if len(v) < 20 else None,
                        label=LABELS[kind])
        floor = (res.get("noise_floor_val") or {}).get("rmse")
        if floor:
            ax.axhline(floor, color="gray", ls=":", label="noise floor (val)")
        ax.set_yscale("log")
        ax.xaxis.set_major_locator(MaxNLocator(integer=True))
        ax.set_xlabel("epoch")
        ax.set_ylabel("validation RMSE (Eq. 24, normalized RGB)")
        ax.set_title(f"Group {group}")
        ax.grid(True, which="both", alpha=0.3)
        ax.legend(fontsize=8)
    fig.suptitle("Fig. 13: validation RMSE during training")
    fig.tight_layout()
    return fig


def save_figure(fig, path: str | os.PathLike, *, close: bool = True) -> Path:
    """Write ``fig`` as PNG (atomic); close it unless a notebook still shows it."""
    import matplotlib.pyplot as plt

    with atomic_path(path) as tmp:
        fig.savefig(tmp, dpi=120)
    if close:
        plt.close(fig)
    return Path(path)


# -- the end-to-end run ----------------------------------------------------------------------
def _booth_captures(group: str, folder: Path, seed: int, points: int | None) -> list[Path]:
    """Write (or reuse, when written with the same options) the group's booth captures."""
    from spcp.booth import write_group

    stamp = folder / "booth.json"
    options = {"group": group, "seed": int(seed), "points": points}
    if stamp.is_file():
        old = json.loads(stamp.read_text(encoding="utf-8"))
        if old.get("options") == options:
            return [folder / c for c in old["captures"]]
        raise InputError(folder, f"holds booth captures made with {old.get('options')}; "
                                 f"use another --out for {options}")
    if folder.exists() and any(folder.iterdir()):
        raise InputError(folder, "exists and is not empty; use another --out")
    dirs = write_group(group, folder, seed=seed, points=points)
    write_text(stamp, json.dumps({"options": options,
                                  "captures": [Path(d).name for d in dirs]}, indent=1))
    return [Path(d) for d in dirs]


def run_comparison(group: str, out_dir: str | os.PathLike, *,
                   dataset_path: str | os.PathLike | None = None, quick: bool = False,
                   seed: int = 0, epochs: int | None = None,
                   capture_dirs: list[str | os.PathLike] | None = None,
                   kinds: tuple[str, ...] = ALL_KINDS) -> dict:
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
        :func:`spcp.dataset.calibration_summary`, or None), ``models`` (per kind: folder,
        n_parameters, lr, hyperparameters, history, seconds),
        ``metrics`` (per kind: rmse, mre, de2000, n on the test split), ``noise_floor`` and
        ``noise_floor_val`` (or None), ``ranking`` (kinds by test RMSE), ``files``.
    """
    from spcp.capture import load_capture
    from spcp.dataset import build_dataset, calibration_summary, read_dataset, write_dataset
    from spcp.evaluation import evaluate_model, noise_floor
    from spcp.palette import load_palette
    from spcp.train import train_model

    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    if dataset_path is None:
        capture_dirs = _booth_captures(group, out / "captures", seed, 1500 if quick else None)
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
                                                 for s in ("train", "val", "test")},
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
    write_text(out / "comparison.json", json.dumps(result, indent=1, default=_jsonable))
    return result


def write_outputs(results: dict[str, dict], out_dir: str | os.PathLike) -> list[str]:
    """Tables 3, 4 and 6 as CSV + Markdown, and Fig. 13 as PNG."""
    out = Path(out_dir)
    files = []
    note = dataset_note(results)
    for stem, df, n in (("table3", table3(results), ""), ("table4", table4(results), note),
                        ("table6", table6(results), note)):
        files += write_table(df, out, stem, n)
    files.append(save_figure(fig13(results), out / "fig13.png"))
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


def _jsonable(o):
    if isinstance(o, np.generic):
        return o.item()
    if isinstance(o, (Path, np.ndarray)):
        return str(o) if isinstance(o, Path) else o.tolist()
    raise TypeError(type(o).__name__)
