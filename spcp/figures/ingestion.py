"""The dataset-building flow of Figs. 6-7, step by step (Sec. 2.3-2.4, Eq. 3-13).

One function per step, each returning a matplotlib Figure drawn from a capture (and what the
library computed from it): the pre and post clouds, the simulated thickness and the Eq. 7
filter, the coverage calibration (step b), the nearest-neighbour correspondences of Eq. 10, and
the normalized dataset. Views are the camera's own (x right, y down), in mm.
"""
from __future__ import annotations

import matplotlib.pyplot as plt
import numpy as np
import pandas as pd
from matplotlib.patches import Patch
from scipy.spatial import cKDTree

from spcp.figures import render as rd
from spcp.ingest.capture import Capture
from spcp.ingest.coverage import Calibration, color_change, nearest_pre_index
from spcp.physics.trajectory import Trajectory, discretize

_BOTH, _CHANGED, _SIMULATED, _NEITHER = (0.15, 0.6, 0.25), (0.85, 0.3, 0.2), \
    (0.2, 0.4, 0.85), (0.88, 0.88, 0.88)
_DROPPED = (0.8, 0.8, 0.8)


def _view(capture: Capture) -> rd.View:
    return rd.fit_view(capture.pre.points_m, capture.post.points_m)


def clouds(capture: Capture):
    """Pre and post clouds of a capture, seen from the camera, in their measured colors."""
    view = _view(capture)
    fig, axes = plt.subplots(1, 2, figsize=(10, 4.6), constrained_layout=True)
    for ax, cloud, name in zip(axes, (capture.pre, capture.post), ("pre", "post")):
        rd.show(ax, view, rd.render(view, cloud.points_m, cloud.colors),
                title=f"{name} cloud ({len(cloud):,} points)")
    fig.suptitle(f"Capture {capture.meta.id}: {capture.meta.paint} paint on "
                 f"{capture.meta.base}")
    return fig


def thickness(capture: Capture, thickness_um: np.ndarray):
    """Simulated thickness on the post cloud (Eq. 6) and the points Eq. 7-9 keep.

    Args:
        capture: the capture.
        thickness_um: (N',) simulated thickness on its post points, um.
    """
    post = capture.post
    view = _view(capture)
    keep = thickness_um > 0
    fig, axes = plt.subplots(1, 2, figsize=(10.5, 4.6), constrained_layout=True)
    # Render zeros, then blank them: NaN values would be gap-filled from painted neighbours.
    t_img = rd.render(view, post.points_m, thickness_um)
    t_img[t_img <= 0] = np.nan
    im = rd.show(axes[0], view, t_img, title="simulated film thickness (Eq. 3-6)",
                 cmap="viridis", vmin=0.0)
    fig.colorbar(im, ax=axes[0], label="thickness (um)", shrink=0.85)
    shown = np.where(keep[:, None], post.colors, _DROPPED)
    rd.show(axes[1], view, rd.render(view, post.points_m, shown),
            title=f"kept: thickness > 0 (Eq. 7-9), {keep.sum():,} of {len(post):,}")
    axes[1].legend(handles=[Patch(color=_DROPPED, label="dropped (thickness = 0)")],
                   loc="lower right", fontsize=8)
    fig.suptitle(f"Capture {capture.meta.id}: spraying simulation and filtering")
    return fig


def calibration(capture: Capture, calib: Calibration, thickness_before_um: np.ndarray,
                thickness_after_um: np.ndarray):
    """Coverage calibration (step b): color change, and footprints before / after the fit.

    The footprint panels also draw the aim (nozzle + H along the spray axis, for the gun-on
    part of the path) as recorded and, on the fitted panel, moved by the fitted shift.

    Args:
        capture: the capture.
        calib: :func:`spcp.ingest.coverage.calibrate_coverage`'s result.
        thickness_before_um, thickness_after_um: (N',) post-cloud thickness with the gun and
            trajectory of the capture as recorded, and with the fitted gun and the shifted
            trajectory (``calib.apply(capture.trajectory)``), um.
    """
    post = capture.post
    view = _view(capture)
    change = color_change(capture.pre, post)
    changed = change > calib.color_threshold
    shift_mm = 1000.0 * np.asarray(calib.shift_m)
    recorded = _aim_mm(view, capture.trajectory, capture.meta.gun.height_m)
    shifted = _aim_mm(view, calib.apply(capture.trajectory), capture.meta.gun.height_m)
    fig, axes = plt.subplots(1, 3, figsize=(15, 5.0), constrained_layout=True)
    im = rd.show(axes[0], view, rd.render(view, post.points_m, change),
                 title=f"color change, threshold {calib.color_threshold:.3f}",
                 cmap="magma", vmin=0.0)
    fig.colorbar(im, ax=axes[0], label="RGB distance to nearest pre point", shrink=0.85)
    for ax, t, value, iou, when in ((axes[1], thickness_before_um, calib.value_before,
                                     calib.iou_before, "capture.json, path as recorded"),
                                    (axes[2], thickness_after_um, calib.value_after,
                                     calib.iou_after,
                                     f"fitted, path shifted {np.linalg.norm(shift_mm):.1f} mm")):
        cat = _categories(t > 0, changed)
        rd.show(ax, view, rd.render(view, post.points_m, cat),
                title=f"{when}\n{calib.parameter} = {1000 * value:.1f} mm, IoU {iou:.3f}")
        as_recorded = _draw_aim(ax, recorded, "k", "--", "aim as recorded")
    aims = [as_recorded, _draw_aim(axes[2], shifted, "m", "-",
                                   "aim shifted by ({:+.1f}, {:+.1f}, {:+.1f}) mm"
                                   .format(*shift_mm))]
    axes[2].legend(handles=[Patch(color=_BOTH, label="simulated and changed"),
                            Patch(color=_CHANGED, label="changed only"),
                            Patch(color=_SIMULATED, label="simulated only"),
                            *aims],
                   loc="lower right", fontsize=8, framealpha=0.85)
    fig.suptitle(f"Capture {capture.meta.id}: simulated coverage fitted to the changed region "
                 f"(aim shift {np.linalg.norm(shift_mm):.1f} mm, {calib.parameter} "
                 f"{1000 * calib.value_before:.1f} -> {1000 * calib.value_after:.1f} mm)")
    return fig


def _aim_mm(view: rd.View, trajectory: Trajectory, height_m: float) -> np.ndarray:
    """(K', 2) image coordinates, mm, of the points H ahead of the nozzle while spraying.

    A NaN row separates gun-on runs, so a gun-off move is not drawn.
    """
    step_m = 1e-3
    samples = discretize(trajectory, step_m)
    aim = 1000.0 * view.project(samples.position_m + height_m * samples.direction)[:, :2]
    gap = np.linalg.norm(np.diff(samples.position_m, axis=0), axis=1) > 2 * step_m
    return np.insert(aim, np.flatnonzero(gap) + 1, np.nan, axis=0)


def _draw_aim(ax, aim_mm: np.ndarray, color, style: str, label: str):
    # A dwell is one sample: the marker at the first sample keeps it visible.
    left, right, bottom, top = ax.get_xlim() + ax.get_ylim()
    (line,) = ax.plot(aim_mm[:, 0], aim_mm[:, 1], color=color, ls=style, lw=1.4, marker="+",
                      ms=11, mew=1.8, markevery=[0], label=label)
    ax.set_xlim(left, right)   # a path that runs off the part does not reframe the view
    ax.set_ylim(bottom, top)
    return line


def _categories(sim: np.ndarray, changed: np.ndarray) -> np.ndarray:
    out = np.tile(np.asarray(_NEITHER), (len(sim), 1))
    out[sim & changed] = _BOTH
    out[changed & ~sim] = _CHANGED
    out[sim & ~changed] = _SIMULATED
    return out


def correspondences(capture: Capture, thickness_um: np.ndarray, *, window_mm: float = 12.0,
                    links: int = 40, seed: int = 0):
    """Eq. 10 up close: painted post points linked to their nearest pre points.

    A window of ``window_mm`` on the edge of the painted region (painted and unpainted):
    pre points as circles and painted post points as triangles, each in its measured color,
    ``links`` of the post points joined to the pre point they take their base color from.

    Args:
        capture: the capture.
        thickness_um: (N',) simulated thickness on its post points, um.
        window_mm: side of the window, mm.
        links: how many links to draw (a seeded random choice).
        seed: seed of that choice.
    """
    post, pre = capture.post, capture.pre
    keep = thickness_um > 0
    painted = post.points_m[keep]
    half = window_mm / 2000.0
    # Window centre: the point of the painted region's edge nearest the cloud's middle, so
    # that the window shows painted points and their unpainted surroundings.
    middle = post.points_m.mean(axis=0)
    if (~keep).any():
        gap, _ = cKDTree(post.points_m[~keep]).query(painted)
        edge = painted[gap <= np.quantile(gap, 0.05)]
        centre = edge[np.argmin(np.linalg.norm(edge - middle, axis=1))]
    else:
        centre = painted[np.argmin(np.linalg.norm(painted - middle, axis=1))]

    def inside(p):
        return np.all(np.abs(p[:, :2] - centre[:2]) <= half, axis=1)

    in_pre, in_post = inside(pre.points_m), inside(painted)
    idx = nearest_pre_index(pre, painted[in_post])
    rng = np.random.default_rng(seed)
    pick = rng.choice(in_post.sum(), size=min(links, int(in_post.sum())), replace=False)
    fig, ax = plt.subplots(figsize=(6.4, 6.6), constrained_layout=True)
    mm = 1000.0
    a, b = painted[in_post][pick], pre.points_m[idx[pick]]
    for p, q in zip(a, b):
        ax.plot([p[0] * mm, q[0] * mm], [p[1] * mm, q[1] * mm], color="k", lw=0.8, zorder=1)
    ax.scatter(pre.points_m[in_pre, 0] * mm, pre.points_m[in_pre, 1] * mm, s=46,
               c=pre.colors[in_pre], edgecolors="k", linewidths=0.4, marker="o", zorder=2,
               label="pre point (unpainted color)")
    ax.scatter(painted[in_post, 0] * mm, painted[in_post, 1] * mm, s=34,
               c=post.colors[keep][in_post], edgecolors="k", linewidths=0.4, marker="^",
               zorder=3, label="painted post point")
    ax.plot([], [], color="k", lw=0.8, label="nearest pre point (Eq. 10)")
    ax.set_xlim((centre[0] - half) * mm, (centre[0] + half) * mm)
    ax.set_ylim((centre[1] + half) * mm, (centre[1] - half) * mm)  # camera y points down
    ax.set_aspect("equal")
    ax.set_xlabel("camera x (mm)")
    ax.set_ylabel("camera y (mm)")
    ax.set_title(f"Capture {capture.meta.id}: base color from the nearest pre point")
    ax.legend(loc="upper center", bbox_to_anchor=(0.5, -0.1), ncol=3, fontsize=8)
    return fig


def dataset(df: pd.DataFrame):
    """The normalized dataset (Eq. 11-13): distributions of its inputs and targets."""
    fig, axes = plt.subplots(2, 2, figsize=(11, 7.5), constrained_layout=True)
    ax = axes[0, 0]
    for cid, g in df.groupby("capture", sort=False):
        ax.hist(g["thickness_um"], bins=40, histtype="step", lw=1.6,
                label=f"{cid} ({len(g):,})")
    ax.set_xlabel("simulated thickness (um)")
    ax.set_ylabel("points")
    ax.set_title("thickness per capture (Eq. 9)")
    ax.legend(fontsize=8)
    ax = axes[0, 1]
    for split in ("train", "val", "test"):
        g = df[df["split"] == split]
        ax.hist(g["thickness_norm"], bins=40, range=(0, 1), alpha=0.6, density=True,
                label=f"{split} ({len(g):,})")
    ax.set_xlabel("normalized thickness (Eq. 11, 1)")
    ax.set_ylabel("density (1)")
    ax.set_title("min-max normalized thickness, by split")
    ax.legend(fontsize=8)
    for ax, prefix, title in ((axes[1, 0], "base", "unpainted color (Eq. 10, 12)"),
                              (axes[1, 1], "painted", "painted color (Eq. 8, 13)")):
        for ch, color in zip("rgb", ("tab:red", "tab:green", "tab:blue")):
            ax.hist(df[f"{prefix}_{ch}"], bins=50, range=(0, 1), histtype="step", lw=1.6,
                    color=color, label=ch.upper())
        ax.set_xlabel(f"{prefix} channel value (sRGB / 255, 1)")
        ax.set_ylabel("points")
        ax.set_title(title)
        ax.legend(fontsize=8)
    fig.suptitle(f"Dataset: {len(df):,} painted points from {df['capture'].nunique()} "
                 f"capture(s)")
    return fig
