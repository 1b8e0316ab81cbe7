"""Surface normals of a point cloud, oriented toward the camera (open3d's hybrid kd-tree search,
radius from the cloud's point spacing).
"""
from __future__ import annotations

import numpy as np

from spcp._plumbing.lazy_open3d import import_open3d
from spcp.physics.spacing import point_spacing_m


# --------------------------------------------------------------------------- normals
def estimate_normals(points_m: np.ndarray, *, toward: tuple[float, float, float] | np.ndarray
                     = (0.0, 0.0, 0.0), k: int = 30,
                     radius_m: float | None = None) -> np.ndarray:
    """Unit surface normals by local plane fits (open3d, hybrid KD search), facing ``toward``.

    Args:
        points_m: (N, 3) float, metres.
        toward: (3,) the point normals should face, metres; the camera (origin) by default,
            so normals point out of the surface the camera saw.
        k: at most this many neighbours per fit.
        radius_m: search radius; by default 4x the median nearest-neighbour spacing, so a
            regular sampling yields about k neighbours.

    Returns:
        (N, 3) float64 unit normals with ``dot(n, toward - p) >= 0``.
    """
    o3d = import_open3d()


    pts = np.array(points_m, dtype=np.float64, order="C")  # a writeable copy for open3d
    if pts.ndim != 2 or pts.shape[1] != 3:
        raise ValueError(f"points_m must be (N, 3); got {pts.shape}")
    toward_arr = np.asarray(toward, dtype=np.float64).reshape(3)
    if len(pts) == 0:
        return np.zeros((0, 3))
    if radius_m is None:
        spacing = point_spacing_m(pts, max_queries=20000) if len(pts) > 1 else 1.0
        radius_m = 4.0 * spacing if spacing > 0 else 1e-3
    pc = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(pts))
    pc.estimate_normals(o3d.geometry.KDTreeSearchParamHybrid(radius=radius_m, max_nn=k))
    n = np.asarray(pc.normals, dtype=np.float64).copy()
    to_cam = toward_arr - pts
    norm = np.linalg.norm(n, axis=1)
    degenerate = norm < 0.5  # too few neighbours for a plane: face the camera
    if degenerate.any():
        fallback = to_cam[degenerate]
        n[degenerate] = fallback / np.maximum(np.linalg.norm(fallback, axis=1,
                                                             keepdims=True), 1e-12)
    n /= np.linalg.norm(n, axis=1, keepdims=True)
    flip = np.einsum("ij,ij->i", n, to_cam) < 0
    n[flip] *= -1.0
    return n
