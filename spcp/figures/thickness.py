"""The thickness view of an optimization: the dry film against its spec band.

One row per film (predicted for the chosen trajectory, and painted in the booth where there
is one): (a) the film on the part (um), (b) each point in spec, too thin, too thick or
outside every spec's region (:func:`spcp.planning.spec.classify`, the same classes the editor
shows), (c) the film's histogram over the specs' regions with each spec's band shaded and the
shares in and out of it. The color view of the same run is Figs. 17-18
(:mod:`spcp.figures.optimization`).
"""
from __future__ import annotations

from typing import Sequence

import numpy as np

from spcp.figures import render
from spcp.planning.spec import (CLASS_COLORS, CLASS_NAMES, FilmSpec, classify, class_colors,
                                spec_report)


def spec_view(points_m: np.ndarray, films: Sequence[tuple[str, np.ndarray]],
              specs: Sequence[FilmSpec], masks: Sequence[np.ndarray], *, title: str):
    """The thickness-spec figure.

    Args:
        points_m: (N, 3) the part's points, m, camera frame.
        films: ``(label, thickness_um (N,))`` per row (e.g. "predicted", "painted in the
            booth").
        specs: the specs; masks: their (N,) bool regions on the points.
        title: the figure's title.

    Returns:
        The matplotlib Figure.
    """
    import matplotlib.pyplot as plt
    from matplotlib.patches import Patch

    view = render.fit_view(points_m)
    region = np.any(np.stack([np.asarray(m, dtype=bool) for m in masks]), axis=0)
    top = max(max(float(np.percentile(t[region], 99.5)) for _, t in films),
              max(s.max_um for s in specs) * 1.25)
    h, w = view.shape
    fig, axes = plt.subplots(len(films), 3, squeeze=False,
                             figsize=(16, 0.6 + len(films) * 4.8 * min(1.0, max(0.4, h / w))))
    for row, (label, t) in zip(axes, films):
        t = np.asarray(t, dtype=np.float64)
        im = render.show(row[0], view, render.render(view, points_m, t),
                         title=f"(a) dry film, {label}", cmap="viridis", vmin=0.0, vmax=top)
        fig.colorbar(im, ax=row[0], shrink=0.8, label="dry film thickness (um)")
        cls = classify(t, specs, masks)
        render.show(row[1], view, render.render(view, points_m, class_colors(cls)),
                    title=f"(b) against the spec, {label}")
        counts = np.bincount(cls, minlength=len(CLASS_NAMES))
        handles = [Patch(color=CLASS_COLORS[k], label=f"{CLASS_NAMES[k]} ({counts[k]})")
                   for k in range(len(CLASS_NAMES)) if counts[k]]
        row[1].legend(handles=handles, fontsize=7, loc="lower right", framealpha=0.85)
        ax = row[2]
        bins = np.linspace(0.0, top, 60)
        for spec, mask in zip(specs, masks):
            ax.hist(np.clip(t[mask], 0, top), bins=bins, alpha=0.6,
                    label=f"{spec.name} region ({int(np.sum(mask))} points)")
        reports = spec_report(t, specs, masks)
        for spec, rep in zip(specs, reports):
            ax.axvspan(spec.min_um, spec.max_um, color=CLASS_COLORS[0], alpha=0.12)
            for v in (spec.min_um, spec.max_um):
                ax.axvline(v, color=CLASS_COLORS[0], lw=1.2)
            lo, hi = spec.plan_band_um
            if spec.margin > 0:
                for v in (lo, hi):
                    ax.axvline(v, color=CLASS_COLORS[0], lw=0.8, ls="--")
        text = "\n".join(f"{r.name} {r.min_um:g}-{r.max_um:g} um: {100 * r.in_spec:.1f} % in "
                         f"spec, {100 * r.too_thin:.1f} % thin, {100 * r.too_thick:.1f} % thick"
                         for r in reports)
        ax.set_title(f"(c) film over the spec's region, {label}", fontsize=10)
        ax.text(0.98, 0.97, text, transform=ax.transAxes, ha="right", va="top", fontsize=7,
                bbox={"facecolor": "white", "alpha": 0.85, "edgecolor": "none"})
        ax.set_xlabel("dry film thickness (um); band: the spec"
                      + (" (dashed: planned to)" if any(s.margin > 0 for s in specs) else ""))
        ax.set_ylabel("points")
        ax.legend(fontsize=7, loc="center right")
        ax.grid(alpha=0.3)
    fig.suptitle(title)
    fig.tight_layout()
    return fig
