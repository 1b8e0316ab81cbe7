"""A RealSense D435i-like depth camera: pixel rays onto the workpiece, noisy depth and color.

The camera sits at the origin of the camera frame (x right, y down, z forward) with the
pinhole intrinsics of a D435 color stream at 640 x 480 (depth aligned to color), rounded from
a real camera's (librealsense's unit-test recording: fx 613.20, fy 613.42, cx 319.94,
cy 239.18 px). Every capture shares this frame. A capture:

1. casts one ray per sampled pixel (open3d ``RaycastingScene``; hit points re-solved in
   float64 on the hit triangle) and keeps rays that hit the workpiece;
2. samples pixels on a regular grid whose pitch (``step_px``) sets the number of points
   (a coarser grid is what RealSense's decimation filter gives; a pitch below 1 px would be a
   finer camera). Each capture shifts the grid by a random sub-pixel offset, the camera's
   jitter between captures, so pre and post clouds never repeat a surface point and
   N is close to, but not equal to, N';
3. adds depth noise along each ray, sigma_z = 0.3 mm (z / 0.3 m)^2 (stereo depth error grows
   with the square of distance), drops 0.5 % of the points (invalid depth), and
4. adds color noise of sigma 2 8-bit levels per channel to the noiseless sRGB, rounds to 8 bits
   and clips.

Lighting is taken as stable and uniform (the paper's assumptions 1-2): the color of a point is
its surface's reflectance under D65, independent of where it is.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from spcp._plumbing.lazy_open3d import import_open3d
from spcp.booth.workpieces import Workpiece


@dataclass(frozen=True)
class Camera:
    """Pinhole intrinsics and noise of the booth's depth camera.

    Attributes:
        width, height: image size, pixels.
        fx, fy: focal lengths, pixels; cx, cy: principal point, pixels (pixel centers at
            integer coordinates).
        depth_rms_m: depth noise sigma at ``depth_ref_m``, m; it grows with (z / ref)^2.
        depth_ref_m: reference distance of ``depth_rms_m``, m.
        color_sigma: color noise sigma per channel, 8-bit levels.
        dropout: fraction of valid rays that return no depth.
    """

    width: int = 640
    height: int = 480
    fx: float = 613.2
    fy: float = 613.4
    cx: float = 319.9
    cy: float = 239.2
    depth_rms_m: float = 0.3e-3
    depth_ref_m: float = 0.30
    color_sigma: float = 2.0
    dropout: float = 0.005

    def depth_sigma_m(self, z_m: np.ndarray) -> np.ndarray:
        """Depth noise sigma at depth z, m: depth_rms (z / depth_ref)^2."""
        return self.depth_rms_m * (np.asarray(z_m, dtype=float) / self.depth_ref_m) ** 2

    def project(self, points_m: np.ndarray) -> np.ndarray:
        """(N, 2) pixel coordinates (u, v) of camera-frame points (N, 3)."""
        p = np.asarray(points_m, dtype=float)
        return np.column_stack([self.fx * p[:, 0] / p[:, 2] + self.cx,
                                self.fy * p[:, 1] / p[:, 2] + self.cy])


D435I = Camera()


@dataclass(frozen=True)
class Scan:
    """The surface points one capture sees, before sensor noise.

    Attributes:
        surface_m: (N, 3) float64 true surface points, m, camera frame.
        normals: (N, 3) float64 unit outward normals there.
        pixels: (N, 2) float64 (u, v) pixel coordinates of the rays.
    """

    surface_m: np.ndarray
    normals: np.ndarray
    pixels: np.ndarray

    def __len__(self) -> int:
        return len(self.surface_m)


def raycasting_scene(work: Workpiece):
    """An open3d ``RaycastingScene`` of the workpiece's mesh, to reuse across scans."""
    o3d = import_open3d()

    scene = o3d.t.geometry.RaycastingScene()
    scene.add_triangles(o3d.core.Tensor(work.vertices_m.astype(np.float32)),
                        o3d.core.Tensor(work.triangles.astype(np.uint32)))
    return scene


def pixel_grid(camera: Camera, step_px: float, offset_px=(0.0, 0.0)) -> np.ndarray:
    """Pixel coordinates of a regular sampling grid over the image.

    Args:
        camera: the camera.
        step_px: grid pitch, pixels (> 0).
        offset_px: (2,) shift of the grid, pixels, in [0, step_px).
    Returns:
        (M, 2) float64 (u, v) within the image.
    """
    u = np.arange(offset_px[0] - 0.5, camera.width - 0.5, step_px)
    v = np.arange(offset_px[1] - 0.5, camera.height - 0.5, step_px)
    gu, gv = np.meshgrid(u, v, indexing="xy")
    return np.column_stack([gu.ravel(), gv.ravel()])


def raycast(camera: Camera, work: Workpiece, pixels: np.ndarray, scene=None) -> Scan:
    """Surface points and normals where pixel rays first hit the workpiece.

    Args:
        camera: the camera (at the origin).
        work: the workpiece.
        pixels: (M, 2) float (u, v).
        scene: a prebuilt open3d scene of ``work`` (built here if None).
    Returns:
        The :class:`Scan` of the rays that hit the part (in ``pixels`` order) on its side
        facing the camera.
    """
    o3d = import_open3d()

    scene = scene if scene is not None else raycasting_scene(work)
    px = np.asarray(pixels, dtype=float).reshape(-1, 2)
    d = np.column_stack([(px[:, 0] - camera.cx) / camera.fx,
                         (px[:, 1] - camera.cy) / camera.fy, np.ones(len(px))])
    rays = np.concatenate([np.zeros_like(d), d], axis=1).astype(np.float32)
    hit = scene.cast_rays(o3d.core.Tensor(rays), nthreads=1)
    tri_id = hit["primitive_ids"].numpy().astype(np.int64)
    ok = np.isfinite(hit["t_hit"].numpy())
    d, px, tri = d[ok], px[ok], work.triangles[tri_id[ok]]
    # Re-solve each hit on its triangle in float64 (open3d answers in float32).
    v0, v1, v2 = (work.vertices_m[tri[:, j]] for j in range(3))
    e1, e2 = v1 - v0, v2 - v0
    fn = np.cross(e1, e2)
    t = np.einsum("ij,ij->i", v0, fn) / np.einsum("ij,ij->i", d, fn)
    p = d * t[:, None]
    # Barycentric coordinates of p for the smooth (interpolated) normal.
    w = p - v0
    d11, d12, d22 = (np.einsum("ij,ij->i", a, b) for a, b in ((e1, e1), (e1, e2), (e2, e2)))
    dw1, dw2 = np.einsum("ij,ij->i", w, e1), np.einsum("ij,ij->i", w, e2)
    den = d11 * d22 - d12 * d12
    b1 = np.clip((d22 * dw1 - d12 * dw2) / den, 0.0, 1.0)
    b2 = np.clip((d11 * dw2 - d12 * dw1) / den, 0.0, 1.0 - b1)
    vn = work.vertex_normals
    n = ((1 - b1 - b2)[:, None] * vn[tri[:, 0]] + b1[:, None] * vn[tri[:, 1]]
         + b2[:, None] * vn[tri[:, 2]])
    n /= np.linalg.norm(n, axis=1, keepdims=True)
    front = np.einsum("ij,ij->i", n, p) < 0  # facing the camera at the origin
    return Scan(p[front], n[front], px[front])


def grid_step_px(camera: Camera, work: Workpiece, n_points: int) -> float:
    """Grid pitch that puts about ``n_points`` rays on the workpiece.

    Counts the hits of a full-resolution grid once and scales the pitch by the square root
    of the ratio (the visible area does not change).
    """
    if n_points < 1:
        raise ValueError(f"n_points must be >= 1, got {n_points}")
    full = len(raycast(camera, work, pixel_grid(camera, 1.0, (0.5, 0.5))))
    if full == 0:
        raise ValueError(f"the camera does not see the {work.name}")
    return float(np.sqrt(full / n_points))


def scan(camera: Camera, work: Workpiece, step_px: float, rng: np.random.Generator,
         scene=None) -> Scan:
    """The surface points of one capture: the grid shifted by a random sub-pixel offset.

    Args:
        camera: the camera.
        work: the workpiece.
        step_px: grid pitch, pixels.
        rng: this capture's random stream (jitter and dropout).
        scene: prebuilt open3d scene of ``work``, optional.
    Returns:
        The :class:`Scan`, with ``camera.dropout`` of the hits removed.
    """
    offset = rng.uniform(0.0, step_px, size=2)
    s = raycast(camera, work, pixel_grid(camera, step_px, offset), scene)
    keep = rng.random(len(s)) >= camera.dropout
    return Scan(s.surface_m[keep], s.normals[keep], s.pixels[keep])


def sense(camera: Camera, surface_m: np.ndarray, rgb: np.ndarray, rng: np.random.Generator
          ) -> tuple[np.ndarray, np.ndarray]:
    """What the camera reports for true surface points of known color.

    Args:
        camera: the camera.
        surface_m: (N, 3) true surface points, m, camera frame.
        rgb: (N, 3) noiseless sRGB in [0, 1].
        rng: this capture's random stream.
    Returns:
        points_m: (N, 3) float64 measured points (depth noise along each ray), m.
        rgb8: (N, 3) uint8 measured colors.
    """
    p = np.asarray(surface_m, dtype=float)
    z = p[:, 2]
    z_meas = z + camera.depth_sigma_m(z) * rng.standard_normal(len(z))
    points = p * (z_meas / z)[:, None]  # along the ray through the camera center
    levels = np.asarray(rgb, dtype=float) * 255.0 + camera.color_sigma * rng.standard_normal(
        (len(p), 3))
    rgb8 = np.clip(np.rint(levels), 0, 255).astype(np.uint8)
    return points, rgb8
