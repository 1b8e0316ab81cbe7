"""Figs. 16-18: the NSGA-II Pareto front and the before/after comparison of an optimization.

Fig. 16 (Pareto front of the solutions NSGA-II finds): color error f1 against spray time f2
(Eq. 26) for each case, with the initial trajectory and the chosen solution marked.

Figs. 17-18 (optimization effect of cases 1 and 2): the target sample, the predicted color
under the initial and under the optimized trajectory, and the per-point color distance to the
sample for both, on one pixel grid; the gun-on spans of both trajectories are drawn over the
workpiece (where the spray axis meets it). For the lure cases a fourth column shows the
optimized trajectory as the booth paints it (its true physics) and that result's error.
"""
from __future__ import annotations

from typing import Sequence

import numpy as np

from spcp.figures import render

ON_COLOR = "#ff7f0e"
OFF_COLOR = "#7f7f7f"


def pareto_front(results: Sequence, titles: Sequence[str]):
    """Fig. 16: one panel per case, f1 against f2, initial and chosen solutions marked.

    Args:
        results: :class:`spcp.planning.optimize.OptimizationResult` per case.
        titles: a panel title per case.

    Returns:
        The matplotlib Figure.
    """
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(1, len(results), figsize=(5.2 * len(results), 4.2), squeeze=False)
    for ax, res, title in zip(axes[0], results, titles):
        ax.scatter(res.F[:, 1], res.F[:, 0], s=16, color="#1f77b4",
                   label=f"Pareto front ({len(res.F)} solutions)")
        ax.scatter([res.F_initial[1]], [res.F_initial[0]], marker="*", s=160, color="#d62728",
                   label=f"initial: f1 {res.F_initial[0]:.3f}, f2 {res.F_initial[1]:.1f} s")
        c = res.F_chosen
        ax.scatter([c[1]], [c[0]], s=120, facecolors="none", edgecolors="black", linewidths=1.5,
                   label=f"chosen: f1 {c[0]:.3f}, f2 {c[1]:.1f} s")
        ax.set_xlabel("spray time f2 (s)")
        ax.set_ylabel("color error f1 (RMS RGB distance, 0-1 scale)")
        ax.set_title(title)
        ax.grid(alpha=0.3)
        ax.legend(fontsize=8, loc="best", framealpha=0.8)
    fig.suptitle("Fig. 16: Pareto fronts found by NSGA-II (Eq. 26)")
    fig.tight_layout()
    return fig


def _draw_path(ax, view: render.View, path) -> None:
    """The spray axis' aim points along a path: thick where the gun is on, thin where off."""
    from matplotlib.collections import LineCollection

    if path is None:
        return
    aim_m, on = path
    uv = view.project(aim_m)[:, :2] * 1e3
    seg = np.stack([uv[:-1], uv[1:]], axis=1)
    on = np.asarray(on, dtype=bool)[:-1]
    lim = ax.get_xlim(), ax.get_ylim()
    ax.add_collection(LineCollection(seg[on], colors=ON_COLOR, linewidths=1.5,
                                     label="gun on (aim point)"))
    ax.add_collection(LineCollection(seg[~on], colors=OFF_COLOR, linewidths=0.6, alpha=0.8,
                                     linestyles="--", label="gun off"))
    ax.set_xlim(*lim[0])
    ax.set_ylim(*lim[1])


def before_after(points_m: np.ndarray, base_rgb: np.ndarray, target_rgb: np.ndarray,
                 initial_rgb: np.ndarray, optimized_rgb: np.ndarray, *, title: str,
                 f_initial: Sequence[float] | np.ndarray,
                 f_optimized: Sequence[float] | np.ndarray,
                 initial_paths: Sequence = (), optimized_paths: Sequence = (),
                 painted_rgb: np.ndarray | None = None, painted_f1: float | None = None):
    """Figs. 17-18: sample, predictions before and after, error maps, trajectories.

    Args:
        points_m: (N, 3) workpiece points, m, camera frame.
        base_rgb, target_rgb, initial_rgb, optimized_rgb: (N, 3) colors in [0, 1]: the
            unpainted workpiece, the sample matched to it, and the predictions under the
            initial and the optimized trajectory.
        title: the figure title.
        f_initial, f_optimized: (f1, f2) of the two trajectories.
        initial_paths, optimized_paths: per pass, ``(aim_m (M, 3), on (M,) bool)``: where the
            spray axis meets the surface along the path, and the gun state there.
        painted_rgb: (N, 3) the optimized trajectory painted in the booth, or None (then the
            figure has three columns); painted_f1: its f1 against the sample.

    Returns:
        The matplotlib Figure.
    """
    import matplotlib.pyplot as plt

    view = render.fit_view(points_m)
    err0 = np.linalg.norm(np.asarray(initial_rgb) - target_rgb, axis=1)
    err1 = np.linalg.norm(np.asarray(optimized_rgb) - target_rgb, axis=1)
    errs = [err0, err1]
    if painted_rgb is not None:
        errs.append(np.linalg.norm(np.asarray(painted_rgb) - target_rgb, axis=1))
    vmax = max(float(np.percentile(np.concatenate(errs), 99.5)), 0.05)
    h, w = view.shape
    ncol = 3 if painted_rgb is None else 4
    fig, axes = plt.subplots(2, ncol, figsize=(5 * ncol,
                                               1.6 + 2 * 4.6 * min(1.0, max(0.35, h / w))))
    panels = [
        (target_rgb, "(a) target sample", ()),
        (initial_rgb, f"(b) predicted, initial path (f1 {f_initial[0]:.3f})", initial_paths),
        (optimized_rgb, f"(c) predicted, optimized path (f1 {f_optimized[0]:.3f})",
         optimized_paths),
    ]
    if painted_rgb is not None:
        f1 = "" if painted_f1 is None else f" (f1 {painted_f1:.3f})"
        panels.append((painted_rgb, f"(d) painted in the booth, optimized path{f1}",
                       optimized_paths))
    for ax, (rgb, name, paths) in zip(axes[0], panels):
        render.show(ax, view, render.render(view, points_m, rgb), title=name)
        for path in paths:
            _draw_path(ax, view, path)
    handles, labels = axes[0, 2].get_legend_handles_labels()
    if handles:
        uniq = dict(zip(labels, handles))
        axes[0, 2].legend(uniq.values(), uniq.keys(), fontsize=7, loc="lower right")
    letters = "defgh"[ncol - 3:]
    render.show(axes[1, 0], view, render.render(view, points_m, base_rgb),
                title=f"({letters[0]}) workpiece before painting")
    pred = "" if painted_rgb is None else "predicted "
    sep = " " if painted_rgb is None else "\n"  # four columns: no room on one line
    rows = [(err0, f"({letters[1]}) color error, {pred}initial", f_initial[1], "predicted"),
            (err1, f"({letters[2]}) color error, {pred}optimized", f_optimized[1], "predicted")]
    if painted_rgb is not None:
        rows.append((errs[2], f"({letters[3]}) color error, painted optimized", f_optimized[1],
                     "painted"))
    for ax, (err, name, f2, what) in zip(axes[1, 1:], rows):
        im = render.show(ax, view, render.render(view, points_m, err),
                         title=f"{name}{sep}(spray {f2:.1f} s)", cmap="magma", vmin=0.0,
                         vmax=vmax)
        fig.colorbar(im, ax=ax, shrink=0.8, label=f"|{what} - sample| (RGB, 0-1)")
    fig.suptitle(title)
    fig.tight_layout()
    return fig
