"""Figs. 11, 12, 14 and 15 from the chain's captures, datasets and models: the stage bodies of
``spcp reproduce`` that draw them (with :mod:`spcp.figures`) and write the index's entries."""
from __future__ import annotations

from spcp.experiments.data import capture_dirs
from spcp.stages import Context

#: Fig. 12's captures (Table 1: green base + red paint, red + blue, white + green; 12 cm)
FIG12_IDS = ("1-9", "1-19", "1-17")
#: Fig. 11's capture: green base, red paint, 12 cm
FIG11_ID = "1-9"


def fig11_stage(ctx: Context) -> dict:
    from spcp.dataset import read_dataset
    from spcp.figures import cross_section, render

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
    from spcp.dataset import read_dataset
    from spcp.figures import predicted_vs_actual, render

    folder = ctx.fresh("figures/fig12")
    df = read_dataset(ctx.out / "datasets" / "A.parquet")[0]
    ids = [i for i in FIG12_IDS if i in ctx.infos["booth"]["captures"]["A"]]
    fig, info = predicted_vs_actual.fig12([ctx.out / "captures" / "A" / i for i in ids],
                                          ctx.out / "comparison" / "A" / "models" / "spcp-ann",
                                          dataset_attrs=df.attrs["spcp"])
    render.save(fig, folder / "fig12.png")
    rows = "; ".join(f"{r['paint']} on {r['base']} {r['de2000']:.2f}" for r in info["rows"])
    info["entries"] = [{
        "label": "Fig. 12", "image": "figures/fig12/fig12.png", "svg": "figures/fig12/fig12.svg",
        "title": "Base, predicted and actual painted surfaces, with the error map",
        "sentence": f"Base, SPCP-ANN-predicted and actual surfaces of group A captures "
                    f"{', '.join(ids)}, rendered on one grid; mean CIEDE2000 over the painted "
                    f"points: {rows}."}]
    return info


def fig14_15_stage(ctx: Context) -> dict:
    from spcp.dataset import read_dataset
    from spcp.figures import lure, render

    folder = ctx.fresh("figures/lure")
    attrs = read_dataset(ctx.out / "datasets" / "lure.parquet")[0].attrs["spcp"]
    cap = capture_dirs(ctx, "lure")[0]
    model = ctx.out / "models" / "lure"
    fig, i14 = lure.fig14(cap, model, dataset_attrs=attrs, trained_on="the lure dataset")
    render.save(fig, folder / "fig14.png")
    fig, i15 = lure.fig15(cap, model, dataset_attrs=attrs)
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
         "sentence": f"SPCP-ANN's predicted lure colors beside the captured ones: RMSE "
                     f"{i15['rmse']:.4f}, MRE {i15['mre']:.2f} %, mean CIEDE2000 "
                     f"{i15['de2000']:.2f} over the painted points."},
    ]
    return {"fig14": i14, "fig15": i15, "entries": entries}
