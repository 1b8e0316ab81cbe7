"""The typical distance between neighbouring points of a cloud, written once.

The normals' search radius (:mod:`spcp.ingest.capture`), the smooth IoU of the coverage fit
(:mod:`spcp.ingest.coverage`), the slicing raster's bins (:mod:`spcp.planning.raster`) and the
editor's point size all scale with it.
"""
from __future__ import annotations

import numpy as np
from scipy.spatial import cKDTree


def point_spacing_m(points_m: np.ndarray, *, max_queries: int | None = 5000) -> float:
    """Median distance from a point to its nearest neighbour, m.

    Args:
        points_m: (N, 3) points, m.
        max_queries: the median is taken over every ``N // max_queries``-th point (all points
            are neighbours), so large clouds cost a bounded number of queries; None: all.
    Returns:
        The spacing; 0.0 for fewer than two points.
    """
    pts = np.asarray(points_m, dtype=np.float64)
    if len(pts) < 2:
        return 0.0
    stride = 1 if max_queries is None else max(1, len(pts) // int(max_queries))
    d, _ = cKDTree(pts).query(pts[::stride], k=2)
    return float(np.median(d[:, 1]))
