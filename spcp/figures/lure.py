"""Figs. 14-15: the lure bait, its data collection and the model's prediction on it.

Fig. 14 (collecting data and training the model on a lure bait): (a) the lure before and
(b) after spraying, as the camera sees them; (c) the spraying simulation, i.e. the simulated
film thickness (Eq. 5-6) on the scanned surface with the gun's raster drawn over it; (d) the 3D
reconstruction after and (e) before spraying (the clouds from an orbiting viewpoint, shaded by
their estimated normals); (f) the model's validation RMSE while it trained on the lure dataset.

Fig. 15 (predicted vs. real effect on the lure): the model's predicted painted color and the
real one, from the camera and in 3D, the CIEDE2000 difference per point, and predicted against
actual per channel over the painted points.
"""
from __future__ import annotations

import numpy as np

from spcp.figures import render
from spcp.figures.predicted_vs_actual import (MIN_ERROR_SCALE, load_captures, load_model_arg,
                                              post_splits, rows_said, split_metrics, surface)
from spcp.ingest.capture import Capture
from spcp.ingest.normals import estimate_normals
from spcp.models.metrics import delta_e2000

#: the 3D views' viewpoint: from above the lure's back and a little from its head
ORBIT: dict[str, float] = {"azimuth_deg": 25.0, "elevation_deg": 35.0}
#: behind the lure: darker than the default so that its white base coat stands out
BEHIND = "0.55"


def _one(capture) -> Capture:
    return load_captures([capture])[0]


def _orbit(cap: Capture, ax, cloud_points, colors, title: str, view=None):
    view = view or render.fit_view(cap.pre.points_m, cap.post.points_m,
                                   azimuth_deg=ORBIT["azimuth_deg"],
                                   elevation_deg=ORBIT["elevation_deg"])
    rgb = render.shade(colors, estimate_normals(cloud_points), view)
    render.show(ax, view, render.render(view, cloud_points, rgb), title=title)
    ax.set_facecolor(BEHIND)
    return view


def _draw_path(ax, view: render.View, trajectory) -> None:
    uv = view.project(trajectory.position_m) * 1e3
    for i in range(len(trajectory) - 1):
        on = bool(trajectory.on[i])
        ax.plot(uv[i:i + 2, 0], uv[i:i + 2, 1], color="k" if on else "0.45",
                ls="-" if on else ":", lw=1.4,
                label=("nozzle path, gun on" if on else "gun off") if i < 2 else None)
    ax.plot(uv[:1, 0], uv[:1, 1], "k^", ms=6, label="start")


def fig14(capture, model, *, dataset_attrs: dict | None = None,
          trained_on: str = "the lure dataset"):
    """Fig. 14 for a lure capture and the model trained on the lure dataset.

    Args:
        capture: the lure capture (loaded or its folder).
        model: the fitted model (or its folder); its training history gives panel (f).
        dataset_attrs: ``df.attrs["spcp"]`` of the lure dataset (the gun used per capture).
        trained_on: what the model was trained on, for panel (f)'s title.
    Returns:
        (figure, info) with the painted point count and the thickness range, um.
    """
    import matplotlib.pyplot as plt

    cap = _one(capture)
    model = load_model_arg(model)
    surf = surface(cap, model, dataset_attrs=dataset_attrs)
    fig, axes = plt.subplots(3, 2, figsize=(14, 11), constrained_layout=True)
    axes = axes.ravel()
    cam = render.fit_view(cap.pre.points_m, cap.post.points_m)
    render.show(axes[0], cam, render.render(cam, cap.pre.points_m, cap.pre.colors),
                title=f"(a) lure before spraying ({cap.meta.base} base)")
    render.show(axes[1], cam, render.render(cam, cap.post.points_m, cap.post.colors),
                title=f"(b) lure after spraying ({cap.meta.paint} paint)")
    for ax in axes[:2]:
        ax.set_facecolor(BEHIND)
    ax = axes[2]
    # the unpainted surface in gray under the thickness map, so the part's outline shows
    silhouette = np.full((len(cap.post), 3), 0.75)
    render.show(ax, cam, render.render(cam, cap.post.points_m, silhouette), title="")
    t = np.where(surf.thickness_um > 0, surf.thickness_um, np.nan)
    im = render.show(ax, cam, render.render(cam, cap.post.points_m, t),
                     title="(c) spraying simulation (Eq. 5-6) and gun path", cmap="viridis",
                     vmin=0.0)
    fig.colorbar(im, ax=ax, label="simulated film thickness (um)", shrink=0.85)
    _draw_path(ax, cam, cap.trajectory)
    ax.autoscale()
    ax.invert_yaxis() if not ax.yaxis_inverted() else None
    ax.legend(loc="lower right", fontsize="small")
    view = _orbit(cap, axes[3], cap.post.points_m, cap.post.colors,
                  "(d) 3D reconstruction after spraying")
    _orbit(cap, axes[4], cap.pre.points_m, cap.pre.colors,
           "(e) 3D reconstruction before spraying", view)
    ax = axes[5]
    hist = getattr(model, "history", None) or {}
    val = hist.get("val_rmse") or []
    if val:
        ax.plot(np.arange(1, len(val) + 1), val, marker="." if len(val) < 30 else None,
                label="validation")
        if hist.get("train_rmse"):
            ax.plot(np.arange(1, len(hist["train_rmse"]) + 1), hist["train_rmse"], "--",
                    label="training")
        ax.legend(fontsize="small")
        ax.set_yscale("log")
    else:
        ax.text(0.5, 0.5, f"{model.name}: no per-epoch history", ha="center",
                transform=ax.transAxes)
    ax.set_xlabel("epoch (passes over the training rows)")
    ax.set_ylabel("RMSE (Eq. 24, normalized RGB)")
    ax.set_title(f"(f) training {model.name} on {trained_on}")
    ax.grid(True, which="both", alpha=0.3)
    fig.suptitle(f"Fig. 14: collecting data on the lure bait (capture {cap.meta.id}) and "
                 f"training the model")
    wet = surf.thickness_um > 0
    info = {"capture": cap.meta.id, "painted_points": int(wet.sum()),
            "points": len(cap.post), "thickness_max_um": float(surf.thickness_um.max()),
            "final_val_rmse": float(val[-1]) if val else None}
    return fig, info


def fig15(capture, model, *, dataset_attrs: dict | None = None, dataset=None):
    """Fig. 15: predicted vs. real painted color on the lure.

    The views show every post point; the numbers and panel (d) say which points they cover:
    the capture's test rows of ``dataset`` (never trained on) where it has some, all painted
    points of a held-out capture, and all painted points (most of them training rows) beside.

    Args:
        capture: the lure capture (loaded or its folder).
        model: fitted model (or its folder), SPCP-ANN in the paper.
        dataset_attrs: ``df.attrs["spcp"]`` of the lure dataset; by default ``dataset``'s.
        dataset: the model's training dataset frame, to tell training from test rows; None:
            the figure says it does not know.
    Returns:
        (figure, info): info holds Eq. 24-25 and CIEDE2000 over the painted points, and
        :func:`~spcp.figures.predicted_vs_actual.split_metrics`'s ``rows``, ``test`` and
        ``train_share``.
    """
    import matplotlib.pyplot as plt

    cap = _one(capture)
    model = load_model_arg(model)
    if dataset_attrs is None and dataset is not None:
        dataset_attrs = dataset.attrs.get("spcp")
    surf = surface(cap, model, dataset_attrs=dataset_attrs)
    splits = None if dataset is None else post_splits(cap, dataset)
    m = split_metrics(surf, splits)
    err = delta_e2000(surf.predicted_rgb, cap.post.colors)
    fig, axes = plt.subplots(3, 2, figsize=(14, 11), constrained_layout=True)
    axes = axes.ravel()
    cam = render.fit_view(cap.post.points_m)
    render.show(axes[0], cam, render.render(cam, cap.post.points_m, surf.predicted_rgb),
                title=f"(a) predicted effect ({model.name})")
    render.show(axes[1], cam, render.render(cam, cap.post.points_m, cap.post.colors),
                title="(b) real effect (post cloud)")
    for ax in axes[:2]:
        ax.set_facecolor(BEHIND)
    view = _orbit(cap, axes[2], cap.post.points_m, surf.predicted_rgb,
                  "(a') predicted, 3D view")
    _orbit(cap, axes[3], cap.post.points_m, cap.post.colors, "(b') real, 3D view", view)
    vmax = max(MIN_ERROR_SCALE, float(np.percentile(err, 99)))
    im = render.show(axes[4], cam, render.render(cam, cap.post.points_m, err),
                     title=f"(c) CIEDE2000 difference, mean {rows_said(m)}",
                     cmap="magma", vmin=0.0, vmax=vmax)
    fig.colorbar(im, ax=axes[4], label="Delta E 2000 (CIEDE2000 units)", shrink=0.85)
    ax = axes[5]
    wet = surf.thickness_um > 0
    # (d) shows the points the model never trained on where there are any
    test = m["test"] is not None
    pick = wet & (splits == "test") if test else wet
    which = (f"the {m['test']['n']} test rows" if test else
             "all painted points (held-out capture)" if m["rows"] == "held-out" else
             "all painted points (training rows among them)")
    for c, color in enumerate(("tab:red", "tab:green", "tab:blue")):
        ax.scatter(cap.post.colors[pick, c], surf.predicted_rgb[pick, c], s=4 if test else 2,
                   alpha=0.5 if test else 0.3, color=color, label="RGB"[c], rasterized=True)
    ax.plot([0, 1], [0, 1], "k--", lw=1, label="prediction = actual")
    ax.set_xlim(0, 1)
    ax.set_ylim(0, 1)
    ax.set_aspect("equal")
    ax.set_xlabel("actual color (normalized RGB, 0-1)")
    ax.set_ylabel("predicted color (normalized RGB, 0-1)")
    mm = m["test"] if test else m
    ax.set_title(f"(d) {which}:\nRMSE {mm['rmse']:.4f}, MRE {mm['mre']:.2f} %")
    ax.legend(fontsize="small", markerscale=4)
    rows = {"test": f"{100 * (m['train_share'] or 0):.0f} % of its painted points trained "
                    f"the model, its test rows did not",
            "held-out": "a capture the model never trained on",
            "unknown": "which points trained the model is not known here"}[m["rows"]]
    fig.suptitle(f"Fig. 15: predicted vs. real {cap.meta.paint} spray on the lure bait "
                 f"(capture {cap.meta.id}, {m['n']} painted points; {rows})")
    return fig, {**m, "error_scale_max": vmax}
