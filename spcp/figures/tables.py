"""Tables 3, 4 and 6 and Fig. 13 of the model comparison, with the paper's numbers beside.

These functions only draw: they turn the results of
:func:`spcp.experiments.comparison.run_comparison` into DataFrames, Markdown and a figure. The
tables report what our data shows; the paper's numbers sit in columns marked "(paper)".
"""
from __future__ import annotations

import os
from pathlib import Path

import numpy as np
import pandas as pd

from spcp._plumbing.fileio import atomic_path, write_text

LABELS = {"spcp-ann": "Ours (SPCP-ANN)", "mlp": "Multi-hidden-layer MLP",
          "mlp-pso": "Single-hidden-layer MLP with PSO", "lr": "LR", "adaboost": "AdaBoost",
          "rf": "Random Forest", "svr": "SVR", "km": "Kubelka-Munk layer (km, not the paper's)"}
#: Table 3, 4 and Fig. 13 order: the paper's three networks, then our Kubelka-Munk kind
NETWORKS = ("mlp", "mlp-pso", "spcp-ann", "km")
#: Table 6 order, and the Kubelka-Munk kind beside
CLASSICAL = ("lr", "adaboost", "svr", "rf", "spcp-ann", "km")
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
        final = float(m["hyperparameters"].get("lr_final", 1.0))
        rate = f"{lr:.4g}" if final >= 1.0 else f"{lr:.4g}, cosine to {lr * final:.2g}"
        note = ""
        if kind == "mlp-pso":
            p = m["hyperparameters"]["pso_result"] or {}
            note = (f"PSO: hidden {m['hyperparameters']['hidden']}, {p.get('pop')} particles x "
                    f"{p.get('generations')} generations of {p.get('epochs')}-epoch runs on "
                    f"{p.get('n_train')} rows")
        po, plr, pn = PAPER_TABLE3.get(kind, ("", "", ""))
        rows.append({"Dataset": group, "Model": LABELS[kind], "Optimizer": "Adam", "Learning rate": rate,
                     "Parameters": m["n_parameters"], "Optimizer (paper)": po,
                     "Learning rate (paper)": plr, "Parameters (paper)": pn, "Note": note})
    return pd.DataFrame(rows)


def metrics_table(results: dict[str, dict], kinds: tuple[str, ...]) -> pd.DataFrame:
    """Test-set RMSE (Eq. 24), MRE (Eq. 25) and Delta E 2000 per group and model, the noise
    floor, and the paper's RMSE / MRE (Tables 4 and 6).

    With several seeds (``result["spread"]``), ``RMSE``, ``MRE (%)`` and ``ΔE2000`` are the
    means over the seeds, beside the RMSE's sample standard deviation, min and max and the
    MRE's standard deviation; one seed leaves those empty.
    """
    rows = []
    for group, res in results.items():
        spread = res.get("spread") or {}
        for kind in kinds:
            if kind not in res["metrics"]:
                continue
            m = res["metrics"][kind]
            prmse, pmre = PAPER_METRICS.get((group, kind), (np.nan, np.nan))
            rows.append({"Dataset": group, "Model": LABELS[kind], "RMSE": m["rmse"],
                         **_spread_cells(spread.get(kind)),
                         "MRE (%)": m["mre"], "MRE std": _std(spread.get(kind), "mre"),
                         "ΔE2000": m["de2000"], "n": m["n"],
                         "RMSE (paper)": prmse, "MRE % (paper)": pmre,
                         "Note": res["models"][kind]["history"].get("note", "")})
        nf = res.get("noise_floor")
        if nf:
            nfs = res.get("noise_floor_spread")
            rows.append({"Dataset": group, "Model": FLOOR_LABEL, "RMSE": nf["rmse"],
                         **_spread_cells(nfs), "MRE (%)": nf["mre"], "MRE std": _std(nfs, "mre"),
                         "ΔE2000": nf["de2000"], "n": nf["n"],
                         "RMSE (paper)": np.nan, "MRE % (paper)": np.nan,
                         "Note": "booth truth.npz vs captured color"})
    return pd.DataFrame(rows)


def _spread_cells(spread: dict | None) -> dict[str, float | int]:
    """RMSE std / min / max and the number of seeds, NaN without a spread."""
    r = (spread or {}).get("rmse")
    if not r:
        return {"RMSE std": np.nan, "RMSE min": np.nan, "RMSE max": np.nan, "Seeds": 1}
    std = r["std"] if r["n"] > 1 else np.nan
    return {"RMSE std": std, "RMSE min": r["min"], "RMSE max": r["max"], "Seeds": r["n"]}


def _std(spread: dict | None, metric: str) -> float:
    r = (spread or {}).get(metric)
    return float(r["std"]) if r and r["n"] > 1 else np.nan


def table4(results: dict[str, dict]) -> pd.DataFrame:
    """Table 4: the three networks (and the Kubelka-Munk kind) on each group's test set."""
    return metrics_table(results, NETWORKS)


def table6(results: dict[str, dict]) -> pd.DataFrame:
    """Table 6: LR, AdaBoost, SVR, random forest and SPCP-ANN (and the Kubelka-Munk kind)
    on each group's test set."""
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
    """How each group's dataset simulated its thickness: after the spray-profile calibration
    (aim, flow, footprint and beta fitted to the color change, mean residual and IoU before ->
    after), the coverage calibration of Sec. 2.3 step b (aim shift and R fitted per capture,
    mean IoU before -> after), or with capture.json's gun and trajectory as recorded."""
    lines = []
    for group, res in results.items():
        c = res.get("calibration")
        if c and c.get("mode") == "profile":
            # "spcp.profile" is the module's name before the layer packages (now
            # spcp.ingest.profile); kept until the tables change for other reasons, so that
            # the restructure leaves every reproduced file as it was
            lines.append(f"Group {group}: thickness simulated after the spray-profile "
                         f"calibration (spcp.profile) of {c['calibrated']} of {c['captures']} "
                         f"captures: aim shift (mean {c['shift_mm_mean']:.1f} mm, max "
                         f"{c['shift_mm_max']:.1f} mm), relative flow "
                         f"({c['flow_min']:.2f}-{c['flow_max']:.2f}) and, pooled per gun, the "
                         f"elliptical footprint and beta fitted to the color change; mean "
                         f"color residual of the fit {c['residual_before']:.3f} -> "
                         f"{c['residual_after']:.3f}, footprint IoU {c['iou_before']:.3f} -> "
                         f"{c['iou_after']:.3f}.")
        elif c:
            lines.append(f"Group {group}: thickness simulated after the coverage calibration "
                         f"(Sec. 2.3 step b) of {c['calibrated']} of {c['captures']} captures: "
                         f"aim shift (mean {c['shift_mm_mean']:.1f} mm, max "
                         f"{c['shift_mm_max']:.1f} mm) and R fitted to the color-changed "
                         f"region, mean IoU {c['iou_before']:.3f} -> {c['iou_after']:.3f}.")
        elif "calibration" in res:
            lines.append(f"Group {group}: dataset without calibration (step b): "
                         f"thickness from capture.json's gun on the recorded trajectory.")
        if res.get("overlap_only"):
            lines.append(f"Group {group}: rows only where a crossed spray lies over its "
                         f"gradient base (Fig. 7 g, both layers' simulated films); the "
                         f"gradient sprays themselves give no rows.")
    return "\n\n".join(lines)


# -- Fig. 13 ---------------------------------------------------------------------------------
def fig13(results: dict[str, dict]):
    """Fig. 13: validation RMSE per epoch of the three networks, one panel per group.

    With several seeds (``result["runs"]``) each line is the mean over the seeds and the band
    their min-max range; the dotted line is the noise floor on the validation split when
    known (mean over the seeds' splits).
    """
    import matplotlib.pyplot as plt
    from matplotlib.ticker import MaxNLocator

    groups = list(results)
    fig, axes = plt.subplots(1, len(groups), figsize=(5.5 * len(groups), 4.2), squeeze=False)
    for ax, group in zip(axes[0], groups):
        res = results[group]
        runs = res.get("runs") or [{"models": res["models"]}]
        for kind in NETWORKS:
            curves = [r["models"][kind]["history"]["val_rmse"] for r in runs
                      if kind in r.get("models", {})]
            if not curves:
                continue
            n = min(len(c) for c in curves)
            v = np.asarray([c[:n] for c in curves], dtype=np.float64)
            x = np.arange(1, n + 1)
            line, = ax.plot(x, v.mean(axis=0), marker="." if n < 20 else None,
                            label=LABELS[kind])
            if len(v) > 1:
                ax.fill_between(x, v.min(axis=0), v.max(axis=0), color=line.get_color(),
                                alpha=0.2, lw=0)
        floor = (res.get("noise_floor_val") or {}).get("rmse")
        if floor:
            ax.axhline(floor, color="gray", ls=":", label="noise floor (val)")
        ax.set_yscale("log")
        ax.xaxis.set_major_locator(MaxNLocator(integer=True))
        ax.set_xlabel("epoch")
        ax.set_ylabel("validation RMSE (Eq. 24, normalized RGB)")
        ax.set_title(f"Group {group}" + (f" (mean of {len(runs)} seeds, band: min-max)"
                                         if len(runs) > 1 else ""))
        ax.grid(True, which="both", alpha=0.3)
        ax.legend(fontsize=8)
    fig.suptitle("Fig. 13: validation RMSE during training")
    fig.tight_layout()
    return fig


# -- the new-part protocols (issue 20) ---------------------------------------------------------
def _cell(summary: dict | None, metric: str) -> dict[str, float]:
    r = (summary or {}).get(metric)
    if not r:
        return {"mean": np.nan, "std": np.nan, "min": np.nan, "max": np.nan}
    return {k: float(r[k]) for k in ("mean", "std", "min", "max")}


def new_parts_table(result: dict, protocol: str) -> pd.DataFrame:
    """One protocol of :func:`spcp.experiments.new_parts.run_new_parts` as a table: per model
    kind (and, for the new bases, the same kind trained on captures with those bases) the
    pooled RMSE over the seeds (mean, std, min, max), the physics floor, the ratio, and the
    core RMSE (points where the floor is within 0.02 of the truth) beside the floor's there.
    """
    rows = []
    summary = result.get("summary", {}).get(protocol, {})
    for dataset, label in (("train", ""), ("bases", " trained on those bases")):
        for kind, cell in summary.get(dataset, {}).items():
            r, f, q = _cell(cell, "rmse"), _cell(cell, "floor_rmse"), _cell(cell, "ratio")
            c, cf = _cell(cell, "core_rmse"), _cell(cell, "core_floor_rmse")
            row = {"Model": LABELS.get(kind, kind) + label, "RMSE": r["mean"],
                   "RMSE std": r["std"], "RMSE min": r["min"], "RMSE max": r["max"],
                   "Physics floor": f["mean"], "x floor": q["mean"], "x floor min": q["min"],
                   "x floor max": q["max"], "Core RMSE": c["mean"], "Core RMSE min": c["min"],
                   "Core RMSE max": c["max"], "Core floor": cf["mean"],
                   "Seeds": int((cell.get("rmse") or {}).get("n", 0))}
            if "vs_bases" in cell:
                v = _cell(cell, "vs_bases")
                row.update({"x trained on those bases": v["mean"],
                            "x those bases min": v["min"], "x those bases max": v["max"]})
            rows.append(row)
    return pd.DataFrame(rows)
