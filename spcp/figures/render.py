"""Point cloud -> orthographic image, shared by the figures (Figs. 11, 12, 14, 15).

A :class:`View` is an orthographic camera: three orthonormal axes (image right, image down,
viewing direction) and a pixel grid in the image plane. :func:`fit_view` frames a set of
clouds, :func:`render` z-buffers per-point values (colors, thickness, errors) into an image
with NaN where no point falls, and :func:`show` draws such an image on matplotlib axes with
millimetre axes. Clouds rendered with one view land on the same pixel grid, so a base, a
predicted and an actual surface compare pixel for pixel.

The default view is the camera's own (RealSense frame: x right, y down, z forward), which is
how a capture looks from the depth camera.
"""
from __future__ import annotations

import os
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
from scipy import ndimage
from scipy.spatial import cKDTree

from spcp._plumbing.fileio import atomic_path

#: Background of empty pixels in shown images (RGB, [0, 1]).
BACKGROUND = (0.93, 0.93, 0.93)


@dataclass(frozen=True)
class View:
    """An orthographic camera and its pixel grid.

    Attributes:
        right: (3,) unit vector, image +u (column direction), camera frame.
        down: (3,) unit vector, image +v (row direction), camera frame.
        forward: (3,) unit vector, viewing direction (depth grows along it).
        origin_m: (2,) (u, v) of the top-left corner of pixel (0, 0), m.
        pixel_m: pixel size, m.
        shape: (H, W) image size, pixels.
        axis_labels: names of the u and v axes (without units), for plots.
        center_m: (3,) point the image coordinates are measured from, m, camera frame (zero
            for the camera's own view, so that u, v are camera x, y).
    """

    right: np.ndarray
    down: np.ndarray
    forward: np.ndarray
    origin_m: np.ndarray
    pixel_m: float
    shape: tuple[int, int]
    axis_labels: tuple[str, str] = ("camera x", "camera y")
    center_m: np.ndarray = field(default_factory=lambda: np.zeros(3))

    def project(self, points_m: np.ndarray) -> np.ndarray:
        """Image-plane coordinates of points.

        Args:
            points_m: (N, 3) float, m, camera frame.
        Returns:
            (N, 3) float, m: u (right), v (down), depth (along ``forward``), from
            ``center_m``.
        """
        p = np.asarray(points_m, dtype=float).reshape(-1, 3) - self.center_m
        return p @ np.stack([self.right, self.down, self.forward], axis=1)

    def extent_mm(self) -> tuple[float, float, float, float]:
        """(left, right, bottom, top) in mm, for ``imshow(extent=...)`` with origin 'upper'."""
        h, w = self.shape
        u0, v0 = self.origin_m * 1e3
        px = self.pixel_m * 1e3
        return (u0, u0 + w * px, v0 + h * px, v0)


def orbit_axes(azimuth_deg: float = 0.0, elevation_deg: float = 0.0
               ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Axes of a view turned away from the camera's own, for a 3D impression of a cloud.

    The viewing direction starts at camera +z, turns by ``azimuth_deg`` about camera y
    (positive: seen from the camera's left, looking towards +x) and then tilts by
    ``elevation_deg`` about the image-right axis (positive: seen from above, i.e. from camera
    -y, looking down towards +y).

    Returns:
        right, down, forward: (3,) unit vectors, camera frame.
    """
    a, e = np.radians(azimuth_deg), np.radians(elevation_deg)
    ry = np.array([[np.cos(a), 0, np.sin(a)], [0, 1, 0], [-np.sin(a), 0, np.cos(a)]])
    rx = np.array([[1, 0, 0], [0, np.cos(e), np.sin(e)], [0, -np.sin(e), np.cos(e)]])
    rot = ry @ rx
    right, down, forward = rot[:, 0], rot[:, 1], rot[:, 2]
    return right, down, forward


def point_spacing_m(points_m: np.ndarray, *, axes: np.ndarray | None = None,
                    sample: int = 5000) -> float:
    """Median distance from a point to its nearest neighbour, in the image plane.

    Args:
        points_m: (N, 3) float, m.
        axes: (3, 2) columns spanning the image plane; None: camera x, y.
        sample: how many points (an even-strided subset, deterministic) the median uses.
    Returns:
        Spacing, m (0 if fewer than two distinct points).
    """
    p = np.asarray(points_m, dtype=float).reshape(-1, 3)
    if axes is None:
        axes = np.eye(3)[:, :2]
    uv = p @ axes
    if len(uv) < 2:
        return 0.0
    tree = cKDTree(uv)
    stride = max(1, len(uv) // sample)
    d, _ = tree.query(uv[::stride], k=2)
    d = d[:, 1]
    d = d[d > 0]
    return float(np.median(d)) if len(d) else 0.0


def fit_view(*clouds_m: np.ndarray, azimuth_deg: float = 0.0, elevation_deg: float = 0.0,
             pixel_m: float | None = None, max_px: int = 480, margin_px: int = 2) -> View:
    """An orthographic view framing every point of the given clouds.

    Args:
        *clouds_m: one or more (N_i, 3) float arrays, m, camera frame.
        azimuth_deg, elevation_deg: turn the view away from the camera's (see
            :func:`orbit_axes`); both 0 gives the camera's own view.
        pixel_m: pixel size, m; None: 1.5 x the coarsest cloud's point spacing, made
            coarser if needed so that the longer image side is at most ``max_px``.
        max_px: the longest image side, pixels, when ``pixel_m`` is None.
        margin_px: empty pixels around the framed points.
    Returns:
        The :class:`View`.
    """
    pts = np.concatenate([np.asarray(c, dtype=float).reshape(-1, 3) for c in clouds_m])
    if len(pts) == 0:
        raise ValueError("fit_view needs at least one point")
    right, down, forward = orbit_axes(azimuth_deg, elevation_deg)
    camera_view = azimuth_deg == 0 and elevation_deg == 0
    # A turned view measures from the middle of the points: its u, v are not camera x, y.
    center = np.zeros(3) if camera_view else 0.5 * (pts.min(axis=0) + pts.max(axis=0))
    uv = (pts - center) @ np.stack([right, down], axis=1)
    lo, hi = uv.min(axis=0), uv.max(axis=0)
    span = float(np.max(hi - lo))
    if pixel_m is None:
        # 1.5 x the nearest-neighbour spacing: about one point per pixel for scattered points
        # as well as for the sensor's grid, so that filling closes the few holes left. Per
        # cloud (two interleaved scans are each rendered alone), the coarsest one.
        plane = np.stack([right, down], axis=1)
        pixel_m = 1.5 * max(point_spacing_m(c, axes=plane) for c in clouds_m)
        if span > 0:
            pixel_m = max(pixel_m, span / max(1, max_px - 2 * margin_px))
        if pixel_m <= 0:
            pixel_m = 1e-3
    if pixel_m <= 0:
        raise ValueError("pixel_m must be positive")
    w, h = (np.floor((hi - lo) / pixel_m).astype(int) + 1 + 2 * margin_px)
    origin = lo - margin_px * pixel_m
    labels = ("camera x", "camera y") if camera_view else ("view u", "view v")
    return View(right, down, forward, origin, float(pixel_m), (int(h), int(w)), labels, center)


def render(view: View, points_m: np.ndarray, values: np.ndarray, *,
           fill_px: float = 2.0) -> np.ndarray:
    """Z-buffer per-point values into the view's pixel grid.

    Each pixel takes the value of its nearest point along the viewing direction (no Python
    loop: one sort). Empty pixels within ``fill_px`` of a filled one take their nearest filled
    neighbour's value, which closes the gaps between scanned points without blurring.

    Args:
        view: the camera.
        points_m: (N, 3) float, m, camera frame.
        values: (N,) or (N, C) float (e.g. RGB in [0, 1], thickness in um).
        fill_px: gap-closing radius, pixels; 0 disables it.
    Returns:
        (H, W) or (H, W, C) float64 image, NaN where no point falls.
    """
    vals = np.asarray(values, dtype=float)
    scalar = vals.ndim == 1
    vals = vals.reshape(len(vals), -1)
    h, w = view.shape
    if len(vals) != len(np.asarray(points_m).reshape(-1, 3)):
        raise ValueError("points_m and values differ in length")
    img: np.ndarray = np.full((h * w, vals.shape[1]), np.nan)
    uvd = view.project(points_m)
    col = np.floor((uvd[:, 0] - view.origin_m[0]) / view.pixel_m).astype(np.int64)
    row = np.floor((uvd[:, 1] - view.origin_m[1]) / view.pixel_m).astype(np.int64)
    inside = (col >= 0) & (col < w) & (row >= 0) & (row < h) & np.all(np.isfinite(vals), axis=1)
    pix = row[inside] * w + col[inside]
    depth = uvd[inside, 2]
    order = np.lexsort((depth, pix))          # by pixel, nearest first
    first = np.ones(len(order), dtype=bool)
    first[1:] = pix[order][1:] != pix[order][:-1]
    keep = order[first]
    img[pix[keep]] = vals[inside][keep]
    img = img.reshape(h, w, -1)
    if fill_px > 0 and len(keep):
        empty = np.isnan(img[..., 0])
        dist, (ri, ci) = ndimage.distance_transform_edt(empty, return_indices=True)
        near = empty & (dist <= fill_px)
        img[near] = img[ri[near], ci[near]]
    return img[..., 0] if scalar else img


def shade(colors: np.ndarray, normals: np.ndarray, view: View, *,
          ambient: float = 0.45) -> np.ndarray:
    """Colors darkened by a headlight (Lambert) for a 3D impression of a reconstruction.

    Args:
        colors: (N, 3) float in [0, 1].
        normals: (N, 3) unit normals (either orientation).
        view: the camera; the light comes from behind it.
        ambient: share of light that reaches every point, in [0, 1].
    Returns:
        (N, 3) float in [0, 1].
    """
    lam = np.abs(np.asarray(normals, dtype=float) @ view.forward)
    return np.clip(np.asarray(colors, dtype=float) * (ambient + (1 - ambient) * lam)[:, None],
                   0.0, 1.0)


def show(ax, view: View, image: np.ndarray, *, title: str, cmap: str | None = None,
         vmin: float | None = None, vmax: float | None = None):
    """Draw a rendered image on matplotlib axes, in mm, empty pixels in light gray.

    Args:
        ax: matplotlib Axes.
        view: the view the image was rendered with.
        image: (H, W, 3) RGB in [0, 1] or (H, W) scalar, NaN where empty.
        title: the axes title.
        cmap, vmin, vmax: for scalar images (colors shared across panels by passing the same
            limits).
    Returns:
        The AxesImage (pass it to ``fig.colorbar`` for scalar images).
    """
    ax.set_facecolor(BACKGROUND)
    if image.ndim == 3:
        rgba = np.ones(image.shape[:2] + (4,))
        rgba[..., :3] = np.clip(np.nan_to_num(image[..., :3]), 0.0, 1.0)
        rgba[..., 3] = ~np.isnan(image[..., 0])
        im = ax.imshow(rgba, extent=view.extent_mm(), origin="upper", interpolation="nearest")
    else:
        im = ax.imshow(np.ma.masked_invalid(image), extent=view.extent_mm(), origin="upper",
                       interpolation="nearest", cmap=cmap, vmin=vmin, vmax=vmax)
    ax.set_xlabel(f"{view.axis_labels[0]} (mm)")
    ax.set_ylabel(f"{view.axis_labels[1]} (mm)")
    ax.set_title(title)
    ax.set_aspect("equal")
    return im


def save(fig, path: str | os.PathLike, *, svg: bool = True, dpi: int = 150,
         close: bool = True) -> list[Path]:
    """Save a figure atomically as PNG and, with ``svg``, as SVG beside it; then close it.

    Args:
        fig: matplotlib Figure.
        path: target name; its suffix is replaced by .png / .svg.
        svg: also write the SVG.
        dpi: PNG resolution.
        close: close the figure afterwards (False where a notebook still shows it).
    Returns:
        The paths written.
    """
    import matplotlib.pyplot as plt


    path = Path(path)
    written = []
    for suffix in (".png", ".svg") if svg else (".png",):
        target = path.with_suffix(suffix)
        with atomic_path(target) as tmp:
            fig.savefig(tmp, dpi=dpi, format=suffix[1:])
        written.append(target)
    if close:
        plt.close(fig)
    return written
