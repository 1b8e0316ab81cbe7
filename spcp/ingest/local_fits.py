"""Local fits over a point's neighbours: what a cloud's neighbourhoods say about it.

The depth noise of a cloud (:func:`surface_noise_m`), its outline and the outline's outward
normals (:func:`outline`), normals at the scale of the part's shape rather than its noise
(:func:`shape_normals`) and the gradient of luminance in the tangent plane
(:func:`luminance_gradient`). Registration (:mod:`spcp.ingest.registration`) and the rig check
(:mod:`spcp.ingest.rig`) use them.
"""
from __future__ import annotations

import math

import numpy as np
from scipy.spatial import cKDTree

from spcp.ingest.normals import estimate_normals
from spcp.physics.color import srgb_to_linear

#: neighbours of the local fits (noise, outline, color gradient)
NEIGHBOURS = 12
#: boundary points whose principal axis gives an edge's direction
EDGE_NEIGHBOURS = 15
#: the shape's normals: plane fits over this many neighbours, within this many spacings or
#: this fraction of the depth (16 pixels of a D435 at 640 px), whichever is larger
SHAPE_NEIGHBOURS = 80
SHAPE_SPACINGS = 6.0
SHAPE_DEPTH_FRACTION = 0.025


def linear_luminance(colors: np.ndarray) -> np.ndarray:
    """(N,) relative luminance (Rec. 709 weights) of sRGB colors in [0, 1], linear light."""
    return srgb_to_linear(colors) @ np.array([0.2126, 0.7152, 0.0722])


# --------------------------------------------------------------------------- local fits
def neighbours(tree: cKDTree, points: np.ndarray, k: int) -> np.ndarray:
    k = min(k, len(points))
    _, idx = tree.query(points, k=k)
    return np.asarray(idx, dtype=np.int64).reshape(len(points), k)


def surface_noise_m(points_m: np.ndarray, *, k: int = NEIGHBOURS,
                    max_points: int = 5000) -> float:
    """A cloud's depth noise: the median RMS distance of points to their local plane fit, m.

    The smallest eigenvalue of each neighbourhood's covariance (k points) is the plane fit's
    mean squared residual; a fit of 3 parameters to k points leaves (k - 3) / k of sigma^2,
    which is undone. Curvature at the scale of k neighbours adds little on the project's parts.
    """
    pts = np.asarray(points_m, dtype=np.float64)
    if len(pts) < k + 1:
        return float("nan")
    stride = max(1, len(pts) // max_points)
    nbr = neighbours(cKDTree(pts), pts[::stride], k)
    d = pts[nbr] - pts[nbr].mean(axis=1, keepdims=True)
    cov = np.einsum("nki,nkj->nij", d, d) / k
    lam = np.linalg.eigvalsh(cov)[:, 0]
    return float(np.sqrt(np.median(np.maximum(lam, 0.0)) * k / (k - 3)))


def outline(points_m: np.ndarray, normals: np.ndarray, *, k: int = NEIGHBOURS,
            gap_rad: float = math.pi / 2, corner_rad: float = 1.25 * math.pi
            ) -> tuple[np.ndarray, np.ndarray]:
    """Boundary points of a cloud along its straight-ish edges, and their outward normals.

    A point is on the outline when its neighbours, seen in its tangent plane, leave an angular
    gap wider than ``gap_rad`` (a straight edge leaves about 180 deg); corners (a gap wider
    than ``corner_rad``, 270 deg at a square corner) are left out, their edge direction being
    undefined. The edge's direction is the principal axis of the k nearest boundary points,
    its outward normal the in-plane perpendicular on the side of the widest gap.

    Returns:
        mask: (N,) bool boundary points; edge_normals: (M, 3) unit, tangent to the surface,
        pointing out of the cloud, for the M boundary points.
    """
    pts = np.asarray(points_m, dtype=np.float64)
    if len(pts) < k + 1:
        return np.zeros(len(pts), dtype=bool), np.zeros((0, 3))
    nbr = neighbours(cKDTree(pts), pts, k + 1)[:, 1:]
    n = np.asarray(normals, dtype=np.float64)
    e1, e2 = tangent_basis(n)
    d = pts[nbr] - pts[:, None, :]
    ang = np.sort(np.arctan2(np.einsum("nkj,nj->nk", d, e2), np.einsum("nkj,nj->nk", d, e1)),
                  axis=1)
    gaps = np.diff(np.concatenate([ang, ang[:, :1] + 2 * math.pi], axis=1), axis=1)
    widest = np.argmax(gaps, axis=1)
    rows = np.arange(len(pts))
    gap = gaps[rows, widest]
    mask = (gap > gap_rad) & (gap < corner_rad)
    mid = ang[rows, widest] + 0.5 * gap
    out = (np.cos(mid)[:, None] * e1 + np.sin(mid)[:, None] * e2)[mask]
    bpts, bn = pts[mask], n[mask]
    if len(bpts) < 3:
        return mask, out
    kb = min(EDGE_NEIGHBOURS, len(bpts))
    bn_idx = neighbours(cKDTree(bpts), bpts, kb)
    db = bpts[bn_idx] - bpts[bn_idx].mean(axis=1, keepdims=True)
    cov = np.einsum("nki,nkj->nij", db, db)
    tangent = np.linalg.eigh(cov)[1][:, :, -1]            # the edge's direction
    m = np.cross(bn, tangent)
    m /= np.maximum(np.linalg.norm(m, axis=1, keepdims=True), 1e-12)
    m *= np.sign(np.einsum("ij,ij->i", m, out))[:, None]
    return mask, m


def tangent_basis(normals: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(N, 3), (N, 3) unit vectors spanning each point's tangent plane."""
    n = np.asarray(normals, dtype=np.float64)
    helper = np.where(np.abs(n[:, :1]) < 0.9, np.array([[1.0, 0.0, 0.0]]),
                      np.array([[0.0, 1.0, 0.0]]))
    e1 = np.cross(n, helper)
    e1 /= np.linalg.norm(e1, axis=1, keepdims=True)
    return e1, np.cross(n, e1)


def luminance_gradient(points: np.ndarray, normals: np.ndarray, lum: np.ndarray,
                        k: int = NEIGHBOURS) -> np.ndarray:
    """(N, 3) gradient of luminance in each point's tangent plane (least squares over k
    neighbours): colored ICP's d_p."""
    nbr = neighbours(cKDTree(points), points, k + 1)[:, 1:]
    e1, e2 = tangent_basis(normals)
    d = points[nbr] - points[:, None, :]
    a = np.stack([np.einsum("nkj,nj->nk", d, e1), np.einsum("nkj,nj->nk", d, e2)], axis=2)
    dl = lum[nbr] - lum[:, None]
    ata = np.einsum("nki,nkj->nij", a, a) + 1e-12 * np.eye(2)
    atb = np.einsum("nki,nk->ni", a, dl)
    g2 = np.linalg.solve(ata, atb[..., None])[..., 0]
    return g2[:, :1] * e1 + g2[:, 1:] * e2


# --------------------------------------------------------------------------- the solver
def shape_normals(points_m: np.ndarray, spacing_m: float) -> np.ndarray:
    """Normals of the part's shape, not of its noise: plane fits over a wide neighbourhood
    (:data:`SHAPE_NEIGHBOURS` points within ``max(SHAPE_SPACINGS spacings,
    SHAPE_DEPTH_FRACTION z)``).

    A depth camera's fixed-pattern noise (sub-millimetre undulations a few pixels across)
    stays with the camera when the part moves; normals that follow it would let the pattern
    hold a flat part's in-plane motion at zero. Normals at the scale of the part's shape carry
    only its shape.
    """
    z = float(np.median(points_m[:, 2])) if len(points_m) else 0.0
    radius = max(SHAPE_SPACINGS * spacing_m, SHAPE_DEPTH_FRACTION * abs(z))
    return estimate_normals(points_m, k=SHAPE_NEIGHBOURS, radius_m=radius)
