"""Figures and tables of the virtual booth (Sec. 2.2, Tables 1-2, Figs. 4 and 14).

- :func:`paint_spectra`: measured masstones of the paints and the brushed base coats.
- :func:`hiding_curves`: contrast ratio over black and white vs. film thickness (ISO 6504-1).
- :func:`color_ramps`: the color of a paint over a base coat as the film grows.
- :func:`capture_views`: one capture as camera images (pre, post, true thickness) and as
  shaded 3D views of the pre and post clouds.
- :func:`lure_views`: the lure mesh, its raster and the capture sprayed with it (Fig. 14).
- :func:`experiments_table`: the protocol's steps beside the paper's Table 1 / 2.
"""
from __future__ import annotations

import os
from pathlib import Path

import numpy as np
import pandas as pd

from spcp.booth import paints, protocols, spectra
from spcp.booth.generate import PAINTED_EPS_UM
from spcp.booth.render import render_srgb
from spcp.figures import render as rnd
from spcp.ingest.capture import load_capture
from spcp.ingest.normals import estimate_normals


def _plt():
    import matplotlib.pyplot as plt

    return plt


def _line_color(reflectance: np.ndarray) -> np.ndarray:
    """The color's own sRGB as a line color, darkened enough that white shows on white."""
    return np.clip(spectra.reflectance_to_srgb(reflectance), 0, 0.75)


def paint_spectra(names: list[str] | None = None):
    """Masstone reflectance of each paint (solid) and base coat (dashed) vs. wavelength.

    Args:
        names: palette names (default: every paint the booth has).
    Returns:
        matplotlib Figure.
    """
    plt = _plt()
    names = list(names or spectra.PATCHES)
    fig, ax = plt.subplots(figsize=(9.5, 4.2))
    wl = spectra.WAVELENGTHS_NM
    for n in names:
        r, b = spectra.paint_masstone(n), spectra.base_coat(n)
        c = _line_color(r)
        ax.plot(wl, r, color=c, lw=2, label=f"{n} ({spectra.PATCHES[n]})")
        ax.plot(wl, b, color=c, lw=1.2, ls="--")
    ax.plot([], [], "k--", lw=1.2, label=f"base coats\n({spectra.BASE_CHART})")
    ax.set_xlabel("wavelength (nm)")
    ax.set_ylabel("reflectance factor (-)")
    ax.set_title(f"Measured spectra: paint masstones ({spectra.PAINT_CHART}, solid) "
                 f"and base coats (dashed)")
    ax.set_xlim(wl[0], wl[-1])
    ax.set_ylim(0, 1)
    ax.legend(fontsize=7, loc="upper left", bbox_to_anchor=(1.01, 1.0))
    fig.tight_layout()
    return fig


def hiding_curves(names: list[str] | None = None, *, max_um: float = 100.0):
    """ISO 6504-1 contrast ratio vs. dry film thickness, with each paint's hiding marked.

    Args:
        names: palette names (default: every booth paint).
        max_um: thickness axis limit, um.
    Returns:
        matplotlib Figure.
    """
    plt = _plt()
    names = list(names or spectra.PATCHES)
    x = np.linspace(0.0, max_um, 401)
    fig, ax = plt.subplots(figsize=(7.5, 4.2))
    for n in names:
        p = paints.booth_paint(n)
        c = _line_color(p.masstone)
        ax.plot(x, paints.contrast_ratio(p, x), color=c, lw=2,
                label=f"{n}: hides at {p.hiding_um:g} um")
        ax.plot([p.hiding_um], [paints.HIDING_CONTRAST], "o", color=c, mec="k", ms=5)
    ax.axhline(paints.HIDING_CONTRAST, color="k", lw=0.8, ls=":")
    ax.set_xlabel("dry film thickness (um)")
    ax.set_ylabel("contrast ratio Y_black / Y_white (-)")
    ax.set_title("Hiding of the booth paints (contrast ratio 0.98 = hidden, ISO 6504-1)")
    ax.set_xlim(0, max_um)
    ax.set_ylim(0, 1.02)
    ax.legend(fontsize=7, loc="lower right", ncol=2)
    fig.tight_layout()
    return fig


def color_ramps(pairs: list[tuple[str, str]] | None = None, *, max_um: float = 80.0):
    """Noiseless color of a paint film over a base coat as the film grows (Kubelka-Munk).

    Args:
        pairs: (base coat, paint) names, one strip each (default: Table 1's twelve pairs).
        max_um: the thickest film shown, um.
    Returns:
        matplotlib Figure: one strip per pair, film thickness along x.
    """
    plt = _plt()
    if pairs is None:
        pairs = list(dict.fromkeys((b, p) for b, p, _ in protocols.TABLE_1))
    x = np.linspace(0.0, max_um, 321)
    strips = np.stack([render_srgb(spectra.base_coat(b), [(paints.booth_paint(p), x)])
                       for b, p in pairs])
    fig, ax = plt.subplots(figsize=(8, 0.32 * len(pairs) + 1.2))
    ax.imshow(strips, aspect="auto", extent=(0, max_um, len(pairs) - 0.5, -0.5),
              interpolation="nearest")
    ax.set_yticks(range(len(pairs)), [f"{p} over {b}" for b, p in pairs], fontsize=8)
    ax.set_xlabel("dry film thickness (um)")
    ax.set_title("Painted color vs. film thickness (K-M over the base coat, D65, sRGB)")
    fig.tight_layout()
    return fig


def _truth(folder: Path) -> dict | None:
    path = folder / "truth.npz"
    if not path.is_file():
        return None
    with np.load(path, allow_pickle=False) as z:
        return {k: z[k] for k in z.files}


def capture_views(folder: str | os.PathLike, *, azimuth_deg: float = 35.0,
                  elevation_deg: float = 25.0):
    """One capture as camera images and as 3D views of its clouds.

    Top row: the pre and post clouds seen from the camera, and the booth's true film
    thickness (from ``truth.npz``, when present). Bottom row: the pre and post clouds from an
    orbiting viewpoint, shaded by their estimated normals (a 3D reconstruction, Fig. 14 d-e).

    Args:
        folder: a capture folder.
        azimuth_deg, elevation_deg: the 3D views' viewpoint (see ``render.orbit_axes``).
    Returns:
        matplotlib Figure.
    """
    plt = _plt()
    cap = load_capture(folder)
    truth = _truth(Path(folder))
    fig, axes = plt.subplots(2, 3, figsize=(13, 8))
    view = rnd.fit_view(cap.pre.points_m, cap.post.points_m)
    for ax, cloud, what in ((axes[0, 0], cap.pre, "pre"), (axes[0, 1], cap.post, "post")):
        rnd.show(ax, view, rnd.render(view, cloud.points_m, cloud.colors),
                 title=f"{cap.meta.id} {what}: {len(cloud)} points")
    ax = axes[0, 2]
    if truth is not None:
        im = rnd.show(ax, view, rnd.render(view, cap.post.points_m, truth["thickness_um"]),
                      title="true film thickness (truth.npz)", cmap="viridis", vmin=0)
        fig.colorbar(im, ax=ax, label="thickness (um)", shrink=0.8)
    else:
        ax.set_axis_off()
        ax.set_title("no truth.npz (a real capture)")
    orbit = rnd.fit_view(cap.pre.points_m, cap.post.points_m, azimuth_deg=azimuth_deg,
                         elevation_deg=elevation_deg)
    for ax, cloud, what in ((axes[1, 0], cap.pre, "pre"), (axes[1, 1], cap.post, "post")):
        normals = estimate_normals(cloud.points_m)
        rgb = rnd.shade(cloud.colors, normals, orbit)
        rnd.show(ax, orbit, rnd.render(orbit, cloud.points_m, rgb),
                 title=f"{what} cloud, 3D view (az {azimuth_deg:g}, el {elevation_deg:g} deg)")
    ax = axes[1, 2]
    traj = cap.trajectory
    # Where the gun aims: each pose carried along its spray axis by the gun's height.
    aim = traj.position_m + cap.meta.gun.height_m * traj.direction()
    uv = view.project(aim)
    pts = view.project(cap.post.points_m)
    ax.scatter(pts[:, 0] * 1e3, pts[:, 1] * 1e3, s=1, c=cap.post.colors, rasterized=True)
    for i in range(len(traj) - 1):
        on = bool(traj.on[i])
        ax.plot(uv[i:i + 2, 0] * 1e3, uv[i:i + 2, 1] * 1e3, color="k" if on else "0.5",
                ls="-" if on else ":", lw=1.5)
    ax.plot(uv[:, 0] * 1e3, uv[:, 1] * 1e3, "k.", ms=6)
    ax.invert_yaxis()
    ax.set_aspect("equal")
    ax.set_xlabel("camera x (mm)")
    ax.set_ylabel("camera y (mm)")
    ax.set_title(f"aim of the gun (solid: on), {traj.on_time_s():.1f} s on")
    fig.suptitle(f"Capture {cap.meta.id}: {cap.meta.paint} over {cap.meta.base}, "
                 f"gun {100 * cap.meta.gun.height_m:g} cm")
    fig.tight_layout()
    return fig


def lure_views(case: "protocols.LureCase | None" = None, folder: str | os.PathLike | None = None):
    """The lure bait (Fig. 14): the mesh with its raster, and a capture sprayed with it.

    Args:
        case: the lure case (default :func:`spcp.booth.protocols.lure_workpiece`).
        folder: a lure capture folder to show beside it (optional).
    Returns:
        matplotlib Figure.
    """
    plt = _plt()
    case = case or protocols.lure_workpiece()
    work = case.workpiece
    ncols = 3 if folder is not None else 1
    fig, axes = plt.subplots(1, ncols, figsize=(5.0 * ncols, 3.0), squeeze=False)
    ax = axes[0, 0]
    view = rnd.fit_view(work.points_m, azimuth_deg=0, elevation_deg=0)
    base = np.broadcast_to(spectra.reflectance_to_srgb(spectra.base_coat(case.coat)),
                           work.points_m.shape)
    # The mesh seen from the camera: vertices shaded by their normals, facing side only.
    front = work.normals[:, 2] < 0
    rgb = rnd.shade(base, work.normals, view)
    rnd.show(ax, view, rnd.render(view, work.points_m[front], rgb[front], fill_px=3),
             title=f"lure mesh ({len(work.triangles)} triangles) and raster")
    traj = case.trajectory
    uv = view.project(traj.position_m)
    for i in range(len(traj) - 1):
        on = bool(traj.on[i])
        ax.plot(uv[i:i + 2, 0] * 1e3, uv[i:i + 2, 1] * 1e3, color="k" if on else "0.5",
                ls="-" if on else ":", lw=1.5)
    if folder is not None:

        cap = load_capture(folder)
        v2 = rnd.fit_view(cap.pre.points_m, cap.post.points_m)
        for ax, cloud, what in ((axes[0, 1], cap.pre, "before"), (axes[0, 2], cap.post, "after")):
            rgb = rnd.shade(cloud.colors, estimate_normals(cloud.points_m), v2, ambient=0.6)
            rnd.show(ax, v2, rnd.render(v2, cloud.points_m, rgb),
                     title=f"{cap.meta.id} {what} spraying (shaded cloud)")
    fig.suptitle(f"Lure bait: {case.paint} raster over a {case.coat} base coat "
                 f"(Fig. 14), gun {100 * case.gun.height_m:g} cm")
    fig.tight_layout()
    return fig


def experiments_table(group: str, out_dir: str | os.PathLike | None = None) -> pd.DataFrame:
    """The protocol's captures: the paper's Table 1 (A) / Table 2 (B) rows and our steps.

    Args:
        group: ``"A"``, ``"B"`` or ``"lure"``.
        out_dir: a folder written by ``write_group`` (adds points and painted points per
            capture from its ``truth.npz``), optional.
    Returns:
        DataFrame: capture, experiment, base, paint, height_cm, coat, trajectory
        [, points, painted_points].
    """
    rows = []
    for st in protocols.steps(group):
        kind = {"A": "fixed point", "lure": "raster"}.get(
            group, "crossed lines" if st.below else "straight line")
        row = {"capture": st.id, "experiment": st.experiment, "base": st.base,
               "paint": st.paint, "height_cm": st.height_cm, "coat": st.coat,
               "trajectory": kind}
        if out_dir is not None:
            t = _truth(Path(out_dir) / st.id)
            if t is not None:
                row["points"] = len(t["thickness_um"])
                row["painted_points"] = int((t["thickness_um"] > PAINTED_EPS_UM).sum())
        rows.append(row)
    return pd.DataFrame(rows)
