"""Figs. 11, 12, 14 and 15 from the chain's captures, datasets and models: the stage bodies of
``spcp reproduce`` that draw them (with :mod:`spcp.figures`) and write the index's entries."""
from __future__ import annotations

from spcp.experiments.data import capture_dirs
from spcp.experiments.stages import Context
from spcp.figures import cross_section, lure, predicted_vs_actual, render
from spcp.ingest.dataset import read_dataset

#: Fig. 12's captures (Table 1: green base + red paint, red + blue, white + green; 12 cm)
FIG12_IDS = ("1-9", "1-19", "1-17")
#: Fig. 11's capture: green base, red paint, 12 cm
FIG11_ID = "1-9"


def fig11_stage(ctx: Context) -> dict:

    folder = ctx.fresh("figures/fig11")
    fig, info = cross_section.fig11(
        ctx.out / "captures" / "A" / FIG11_ID, ctx.out / "comparison" / "A" / "models" / "spcp-ann",
        read_dataset(ctx.out / "datasets" / "A.parquet"),
        pair_ids=cross_section.pair_ids(ctx.out / "captures" / "A", FIG11_ID))
    render.save(fig, folder / "fig11.png")
    info["entries"] = [{
        "label": "Fig. 11", "image": "figures/fig11/fig11.png", "svg": "figures/fig11/fig11.svg",
        "title": "Cross-section of a spray spot: actual, SPCP-ANN and linear-in-thickness RGB",
        "sentence": f"Across capture {FIG11_ID} ({info['paint']} on {info['base']}) the RMSE "
                    f"of SPCP-ANN's color against the actual one is {info['rmse_model']:.4f}, "
                    f"that of the paper's linear baseline (the color linear in simulated "
                    f"thickness from the base color to the capture's thickest point) "
                    f"{info['rmse_linear']:.4f}; the dashed true thickness shows where the "
                    f"simulated one puts the gradient off."}]
    return info


def fig12_stage(ctx: Context) -> dict:

    folder = ctx.fresh("figures/fig12")
    df = read_dataset(ctx.out / "datasets" / "A.parquet")[0]
    ids = [i for i in FIG12_IDS if i in ctx.infos["booth"]["captures"]["A"]]
    # Every group A capture is in the model's dataset (rows split at random), so no capture
    # is held out from it: the figure tells the test rows from the training rows instead.
    fig, info = predicted_vs_actual.fig12([ctx.out / "captures" / "A" / i for i in ids],
                                          ctx.out / "comparison" / "A" / "models" / "spcp-ann",
                                          dataset=df)
    render.save(fig, folder / "fig12.png")
    info["entries"] = [{
        "label": "Fig. 12", "image": "figures/fig12/fig12.png", "svg": "figures/fig12/fig12.svg",
        "title": "Base, predicted and actual painted surfaces, with the error map",
        "sentence": f"Base, SPCP-ANN-predicted and actual surfaces of group A captures "
                    f"{', '.join(ids)}, rendered on one grid; every post point is shown and "
                    f"the model trained on group A's training rows, so the error is given on "
                    f"each capture's test rows (never trained on) and on all its painted "
                    f"points: mean CIEDE2000 {_rows_sentence(info['rows'])}."}]
    return info


def _rows_sentence(rows: list[dict]) -> str:
    """Per capture: mean CIEDE2000 on its test rows and on all its painted points."""
    said = []
    for r in rows:
        if r["rows"] == "test" and r["test"] is not None:
            said.append(f"{r['paint']} on {r['base']} {r['test']['de2000']:.2f} on "
                        f"{r['test']['n']} test rows, {r['de2000']:.2f} on all "
                        f"{r['n']} painted ({100 * r['train_share']:.0f} % training rows)")
        elif r["rows"] == "held-out":
            said.append(f"{r['paint']} on {r['base']} {r['de2000']:.2f} (held-out capture)")
        else:
            said.append(f"{r['paint']} on {r['base']} {r['de2000']:.2f} on all {r['n']} "
                        f"painted (no test row among them)")
    return "; ".join(said)


def fig14_15_stage(ctx: Context) -> dict:

    folder = ctx.fresh("figures/lure")
    df = read_dataset(ctx.out / "datasets" / "lure.parquet")[0]
    attrs = df.attrs["spcp"]
    cap = capture_dirs(ctx, "lure")[0]
    model = ctx.out / "models" / "lure"
    fig, i14 = lure.fig14(cap, model, dataset_attrs=attrs, trained_on="the lure dataset")
    render.save(fig, folder / "fig14.png")
    # The lure model trained on this capture's training rows (the lure protocol has no second
    # capture to hold out): Fig. 15's numbers and scatter are its test rows.
    fig, i15 = lure.fig15(cap, model, dataset=df)
    render.save(fig, folder / "fig15.png")
    entries = [
        {"label": "Fig. 14", "image": "figures/lure/fig14.png", "svg": "figures/lure/fig14.svg",
         "title": "Collecting data and training the model on the lure bait",
         "sentence": f"The lure before and after the green raster, its spraying simulation "
                     f"({i14['painted_points']} of {i14['points']} points painted, up to "
                     f"{i14['thickness_max_um']:.0f} um), both 3D reconstructions and the "
                     f"model's training curve."},
        {"label": "Fig. 15", "image": "figures/lure/fig15.png", "svg": "figures/lure/fig15.svg",
         "title": "Predicted vs. real painted color on the lure bait",
         "sentence": f"SPCP-ANN's predicted lure colors beside the captured ones, every post "
                     f"point shown; the model trained on this capture's training rows, so "
                     f"the numbers are its {_test_said(i15)}"},
    ]
    return {"fig14": i14, "fig15": i15, "entries": entries}


def _test_said(m: dict) -> str:
    """Fig. 15's numbers: on the test rows, then on all painted points."""
    every = (f"RMSE {m['rmse']:.4f}, MRE {m['mre']:.2f} %, mean CIEDE2000 {m['de2000']:.2f} "
             f"on all {m['n']} painted points")
    if m["test"] is None:
        return f"painted points (no test row among them): {every}."
    t = m["test"]
    return (f"{t['n']} test rows (never trained on): RMSE {t['rmse']:.4f}, MRE {t['mre']:.2f} "
            f"%, mean CIEDE2000 {t['de2000']:.2f}; {every} "
            f"({100 * m['train_share']:.0f} % training rows).")
