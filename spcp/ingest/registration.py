"""Rigid alignment of a capture's post cloud onto its pre cloud (issue 21).

The paper assumes the part does not move between the two captures (its Assumption 1). On a
real rig it does: the part is taken out to be sprayed and put back, or the camera is bumped.
:func:`register_clouds` finds the rigid motion ``p_pre = R p_post + t`` by Gauss-Newton
iterations over nearest-neighbour correspondences (ICP), with three kinds of residual:

- **surface**: point-to-plane distance of every post point to the pre surface (Chen and
  Medioni's ICP). Paint changes the color, not the shape, so every point counts.
- **outline**: where the surface leaves a motion free (a flat plate fixes only its normal
  translation and two tilts; a cylinder leaves its axis), the cloud's outline does the rest:
  post boundary points against the pre outline, measured along the outline's in-plane normal
  (point-to-line). The outline of a plate is its physical edge.
- **color**: also only in those free directions, the luminance of post points that the spray
  cannot have reached against the pre cloud's luminance and its gradient in the tangent plane
  (the color term of Park, Zhou and Koltun's colored ICP, 2017), so that a textured surface is
  registered even where its shape is flat. The painted region never enters.

The surface decides every direction it constrains (its 6x6 information matrix, rotations
scaled by the cloud's radius, has an eigenvalue above :data:`DEGENERATE` of the largest);
outline and color decide only the rest, because an occluding contour (the silhouette of a
curved part) slides over the surface when the part turns and would bias what the surface
already knows.

The result keeps the identity when the motion is below noise: unless the surface's
information says the estimate is significant (its chi-square above the 1e-4 tail) or the
free directions move some point by more than half the point spacing (what an outline can
resolve), ``R = I, t = 0`` is returned and :attr:`Registration.applied` is False. So a capture
that did not move (the booth's captures) is left exactly as it was.

It refuses (:class:`InputError`) an alignment it cannot trust: less than
:data:`MIN_OVERLAP` of the post points near the pre surface, a residual above
:data:`MAX_RESIDUAL_SIGMAS` times the clouds' own depth noise, no convergence, or a motion
beyond :data:`MAX_ROTATION_DEG` / :data:`MAX_TRANSLATION_M` (a local alignment is not made
for those). Before refusing, a global start from FPFH features and RANSAC (open3d's
registration pipeline) is tried once.
"""
from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np
from scipy.spatial import cKDTree

from spcp._plumbing.errors import InputError
from spcp._plumbing.lazy_open3d import import_open3d
from spcp.ingest.clouds import Cloud
from spcp.ingest.normals import estimate_normals
from spcp.physics.color import srgb_to_linear
from spcp.physics.spacing import point_spacing_m

#: at most this many post points enter the iterations (a fixed, seeded subsample above it)
MAX_SOURCE_POINTS = 30_000
#: neighbours of the local fits (noise, boundary, color gradient)
NEIGHBOURS = 12
#: a direction is free when the surface's information there is below this fraction of its
#: largest, the information taken with the shape's normals (:func:`shape_normals`)
FREE_SHAPE = 1e-3
#: relative eigenvalue below which the outline and color leave a free direction unfixed
DEGENERATE = 1e-2
#: the shape's normals: plane fits over this many neighbours, within this many spacings or
#: this fraction of the depth (16 pixels of a D435 at 640 px), whichever is larger
SHAPE_NEIGHBOURS = 80
SHAPE_SPACINGS = 6.0
SHAPE_DEPTH_FRACTION = 0.025
#: chi-square tail of "significant": 1e-4, for 1..6 constrained directions
CHI2_1E4 = (15.14, 18.42, 21.11, 23.51, 25.74, 27.86)
#: outline sectors of the jackknife, and the tail of the free directions' significance
JACKKNIFE_SECTORS = 16
FREE_ALPHA = 1e-3
#: and a free-direction motion must move some point by more than this many point spacings:
#: a pixel grid parallel to a plate's edges samples each edge at one inset, two captures'
#: insets differ by up to a spacing along each in-plane axis, coherently (no jackknife sees
#: that), and a step of the grid along an edge turns it by up to a spacing over its length:
#: unmoved booth plates showed up to 1.55 spacings (500 to 6,000 points, seeds 0-1)
FREE_RESOLUTION = 2.0
#: refusal thresholds
MIN_OVERLAP = 0.5
MAX_RESIDUAL_SIGMAS = 3.0
MAX_ROTATION_DEG = 10.0
MAX_TRANSLATION_M = 0.03
MAX_ITERATIONS = 60
#: Tukey biweight constant, in robust sigmas
TUKEY_C = 4.685


@dataclass(frozen=True)
class Registration:
    """Rigid motion of the post cloud onto the pre cloud: ``p_pre = rotation @ p_post +
    translation_m``.

    Attributes:
        rotation: (3, 3) applied rotation (identity when not applied).
        translation_m: (3,) applied translation, m.
        applied: False when the estimate was below noise and the identity was kept.
        estimate_rotation, estimate_translation_m: what the alignment found, applied or not.
        residual_m: robust RMS point-to-plane distance after alignment (Tukey inliers), m.
        residual_before_m: the same at the identity, m.
        noise_m: the clouds' own depth noise (local plane fits of pre and post combined), m.
        overlap: fraction of post points with a pre point within the final correspondence
            distance after alignment.
        surface_dof: how many of the 6 directions the surface fixes (a plate 3, the lure 6).
        free_dof_fixed: how many of the others the outline and color fixed.
        significance: chi-square of the surface's estimate (against its 1e-4 tail
            ``CHI2_1E4[surface_dof - 1]``); free_motion_m: the largest point displacement of
            the free directions' part of the estimate, m; free_sd_m: its jackknife standard
            deviation (the largest, at one cloud radius), m; free_significance: Hotelling's
            T^2 of that part against the jackknife covariance.
        outline_points: post boundary points used; color_points: post points used for color.
        iterations: Gauss-Newton iterations over all correspondence levels.
        method: ``"local"`` (from the identity) or ``"fpfh"`` (global start, then local).
        warnings: what the report should say.
    """

    rotation: np.ndarray
    translation_m: np.ndarray
    applied: bool
    estimate_rotation: np.ndarray
    estimate_translation_m: np.ndarray
    residual_m: float
    residual_before_m: float
    noise_m: float
    overlap: float
    surface_dof: int
    free_dof_fixed: int
    significance: float
    free_motion_m: float
    free_sd_m: float
    free_significance: float
    outline_points: int
    color_points: int
    iterations: int
    method: str = "local"
    warnings: tuple[str, ...] = field(default_factory=tuple)

    @property
    def rotation_deg(self) -> float:
        """Angle of the applied rotation, degrees."""
        return rotation_angle_deg(self.rotation)

    @property
    def estimate_rotation_deg(self) -> float:
        return rotation_angle_deg(self.estimate_rotation)

    def apply(self, points_m: np.ndarray) -> np.ndarray:
        """(N, 3) post points in the pre cloud's frame."""
        if not self.applied:
            return np.asarray(points_m, dtype=np.float64)
        return np.asarray(points_m, dtype=np.float64) @ self.rotation.T + self.translation_m

    def to_dict(self) -> dict:
        return {"applied": bool(self.applied),
                "rotation": np.asarray(self.rotation).tolist(),
                "translation_m": [float(x) for x in self.translation_m],
                "rotation_deg": self.rotation_deg,
                "estimate_rotation": np.asarray(self.estimate_rotation).tolist(),
                "estimate_translation_m": [float(x) for x in self.estimate_translation_m],
                "estimate_rotation_deg": self.estimate_rotation_deg,
                "residual_m": float(self.residual_m),
                "residual_before_m": float(self.residual_before_m),
                "noise_m": float(self.noise_m), "overlap": float(self.overlap),
                "surface_dof": int(self.surface_dof), "free_dof_fixed": int(self.free_dof_fixed),
                "significance": float(self.significance),
                "free_motion_m": float(self.free_motion_m),
                "free_sd_m": float(self.free_sd_m),
                "free_significance": float(self.free_significance),
                "outline_points": int(self.outline_points),
                "color_points": int(self.color_points), "iterations": int(self.iterations),
                "method": self.method, "warnings": list(self.warnings)}

    @classmethod
    def from_dict(cls, d: dict) -> "Registration":
        return cls(rotation=np.asarray(d["rotation"], dtype=np.float64),
                   translation_m=np.asarray(d["translation_m"], dtype=np.float64),
                   applied=bool(d["applied"]),
                   estimate_rotation=np.asarray(d["estimate_rotation"], dtype=np.float64),
                   estimate_translation_m=np.asarray(d["estimate_translation_m"],
                                                     dtype=np.float64),
                   residual_m=float(d["residual_m"]),
                   residual_before_m=float(d["residual_before_m"]),
                   noise_m=float(d["noise_m"]), overlap=float(d["overlap"]),
                   surface_dof=int(d["surface_dof"]), free_dof_fixed=int(d["free_dof_fixed"]),
                   significance=float(d["significance"]),
                   free_motion_m=float(d["free_motion_m"]),
                   free_sd_m=float(d["free_sd_m"]),
                   free_significance=float(d["free_significance"]),
                   outline_points=int(d["outline_points"]),
                   color_points=int(d["color_points"]), iterations=int(d["iterations"]),
                   method=str(d.get("method", "local")),
                   warnings=tuple(d.get("warnings", ())))


def identity(noise_m: float = float("nan"), warnings: tuple[str, ...] = ()) -> Registration:
    """The registration of a capture that was not registered (``register="none"``)."""
    eye, zero = np.eye(3), np.zeros(3)
    return Registration(eye, zero, False, eye, zero, float("nan"), float("nan"), noise_m,
                        float("nan"), 0, 0, 0.0, 0.0, float("nan"), 0.0, 0, 0, 0, "none",
                        warnings)


# --------------------------------------------------------------------------- small geometry
def rotation_angle_deg(rotation: np.ndarray) -> float:
    """The angle of a rotation matrix, degrees."""
    c = (float(np.trace(rotation)) - 1.0) / 2.0
    return math.degrees(math.acos(min(1.0, max(-1.0, c))))


def rodrigues(omega: np.ndarray) -> np.ndarray:
    """(3, 3) rotation of the rotation vector ``omega`` (axis * angle, rad)."""
    theta = float(np.linalg.norm(omega))
    if theta < 1e-15:
        return np.eye(3)
    k = np.asarray(omega, dtype=np.float64) / theta
    kx = np.array([[0.0, -k[2], k[1]], [k[2], 0.0, -k[0]], [-k[1], k[0], 0.0]])
    return np.eye(3) + math.sin(theta) * kx + (1.0 - math.cos(theta)) * (kx @ kx)


def rigid_motion(rotation_deg: float, axis, translation_m, center_m=(0.0, 0.0, 0.0)
                 ) -> tuple[np.ndarray, np.ndarray]:
    """``(R, t)`` of a turn by ``rotation_deg`` about ``axis`` through ``center_m`` followed by
    a translation: ``p -> R (p - c) + c + translation``."""
    a = np.asarray(axis, dtype=np.float64)
    r = rodrigues(math.radians(rotation_deg) * a / np.linalg.norm(a))
    c = np.asarray(center_m, dtype=np.float64)
    return r, c - r @ c + np.asarray(translation_m, dtype=np.float64)


def invert(rotation: np.ndarray, translation_m: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """The inverse of ``p -> R p + t``."""
    return rotation.T, -rotation.T @ translation_m


def linear_luminance(colors: np.ndarray) -> np.ndarray:
    """(N,) relative luminance (Rec. 709 weights) of sRGB colors in [0, 1], linear light."""
    return srgb_to_linear(colors) @ np.array([0.2126, 0.7152, 0.0722])


# --------------------------------------------------------------------------- local fits
def _neighbours(tree: cKDTree, points: np.ndarray, k: int) -> np.ndarray:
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
    nbr = _neighbours(cKDTree(pts), pts[::stride], k)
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
    nbr = _neighbours(cKDTree(pts), pts, k + 1)[:, 1:]
    n = np.asarray(normals, dtype=np.float64)
    e1, e2 = _tangent_basis(n)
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
    kb = min(7, len(bpts))
    bn_idx = _neighbours(cKDTree(bpts), bpts, kb)
    db = bpts[bn_idx] - bpts[bn_idx].mean(axis=1, keepdims=True)
    cov = np.einsum("nki,nkj->nij", db, db)
    tangent = np.linalg.eigh(cov)[1][:, :, -1]            # the edge's direction
    m = np.cross(bn, tangent)
    m /= np.maximum(np.linalg.norm(m, axis=1, keepdims=True), 1e-12)
    m *= np.sign(np.einsum("ij,ij->i", m, out))[:, None]
    return mask, m


def _tangent_basis(normals: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(N, 3), (N, 3) unit vectors spanning each point's tangent plane."""
    n = np.asarray(normals, dtype=np.float64)
    helper = np.where(np.abs(n[:, :1]) < 0.9, np.array([[1.0, 0.0, 0.0]]),
                      np.array([[0.0, 1.0, 0.0]]))
    e1 = np.cross(n, helper)
    e1 /= np.linalg.norm(e1, axis=1, keepdims=True)
    return e1, np.cross(n, e1)


def _luminance_gradient(points: np.ndarray, normals: np.ndarray, lum: np.ndarray,
                        k: int = NEIGHBOURS) -> np.ndarray:
    """(N, 3) gradient of luminance in each point's tangent plane (least squares over k
    neighbours): colored ICP's d_p."""
    nbr = _neighbours(cKDTree(points), points, k + 1)[:, 1:]
    e1, e2 = _tangent_basis(normals)
    d = points[nbr] - points[:, None, :]
    a = np.stack([np.einsum("nkj,nj->nk", d, e1), np.einsum("nkj,nj->nk", d, e2)], axis=2)
    dl = lum[nbr] - lum[:, None]
    ata = np.einsum("nki,nkj->nij", a, a) + 1e-12 * np.eye(2)
    atb = np.einsum("nki,nk->ni", a, dl)
    g2 = np.linalg.solve(ata, atb[..., None])[..., 0]
    return g2[:, :1] * e1 + g2[:, 1:] * e2


# --------------------------------------------------------------------------- the solver
def _robust_sigma(r: np.ndarray, floor: float) -> float:
    if len(r) == 0:
        return floor
    return max(1.4826 * float(np.median(np.abs(r - np.median(r)))), floor)


def _tukey(r: np.ndarray, sigma: float) -> np.ndarray:
    u = r / (TUKEY_C * sigma)
    return np.where(np.abs(u) < 1.0, (1.0 - u * u) ** 2, 0.0)


class _Term:
    """One kind of residual linearized at the current pose: r + J delta, delta = (omega, v)
    about the source centroid; H = J^T W J / sigma^2, g = J^T W r / sigma^2."""

    def __init__(self, r: np.ndarray, dirs: np.ndarray, arm: np.ndarray, floor: float,
                 sigma: float | None = None):
        self.n = len(r)
        self.sigma = _robust_sigma(r, floor) if sigma is None else sigma
        w = _tukey(r, self.sigma) if self.n else np.zeros(0)
        jac = np.concatenate([np.cross(arm, dirs), dirs], axis=1) if self.n else np.zeros((0, 6))
        self.w, self.r, self.jac, self.arm = w, r, jac, arm
        s2 = self.sigma ** 2
        self.h = (jac * w[:, None]).T @ jac / s2
        self.g = (jac * w[:, None]).T @ r / s2
        self.inliers = int((w > 0).sum())
        self.shape_h = self.h

    def rms(self) -> float:
        keep = self.w > 0
        return float(np.sqrt(np.mean(self.r[keep] ** 2))) if keep.any() else float("nan")


def _split(h_surface: np.ndarray, scale: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Orthonormal bases (6, c) and (6, 6 - c) of the directions the surface fixes and of the
    free ones, in scaled coordinates (rotations times the cloud's radius): free where the
    surface's information is below :data:`FREE_SHAPE` of its largest."""
    hs = h_surface / np.outer(scale, scale)
    lam, vec = np.linalg.eigh(0.5 * (hs + hs.T))
    free = lam < FREE_SHAPE * max(float(lam[-1]), 1e-300)
    return vec[:, ~free], vec[:, free]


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


def _free_basis(others: list[_Term], scale: np.ndarray, basis: tuple[np.ndarray, np.ndarray]
                ) -> np.ndarray:
    """(6, d) orthonormal free directions that outline and color fix (scaled coordinates):
    the free ones where their information is above :data:`DEGENERATE` of their largest."""
    uc, uf = basis
    if not uf.shape[1] or not others:
        return np.zeros((6, 0))
    inv = 1.0 / scale
    ho = sum(t.h for t in others) * np.outer(inv, inv)
    hff = uf.T @ ho @ uf
    lam, vec = np.linalg.eigh(0.5 * (hff + hff.T))
    top = max(float(lam[-1]), 0.0)
    ok = lam > DEGENERATE * top if top > 0 else np.zeros(len(lam), dtype=bool)
    return uf @ vec[:, ok]


def _free_jackknife(others: list[_Term], scale: np.ndarray, free: np.ndarray,
                    sectors: int = JACKKNIFE_SECTORS) -> np.ndarray | None:
    """(d, d) jackknife covariance of the free directions' estimate (scaled coordinates),
    leaving out one angular sector of the outline (and color) points at a time.

    An outline sampled on a pixel grid nearly parallel to an edge leaves whole runs of
    boundary points at one inset, so its residuals are correlated along the edge and the
    least-squares information overstates what it knows; sectors hold such runs together.
    """
    if not free.shape[1] or not others:
        return None
    inv = 1.0 / scale
    jac = np.concatenate([t.jac for t in others]) * inv
    wr = np.concatenate([t.w / t.sigma ** 2 for t in others])
    r = np.concatenate([t.r for t in others])
    arm = np.concatenate([t.arm for t in others])
    jf = jac @ free
    if len(arm) < 3:
        return None
    cov = np.cov(arm.T)
    axes = np.linalg.eigh(cov)[1][:, ::-1][:, :2]
    ang = np.arctan2(arm @ axes[:, 1], arm @ axes[:, 0])
    sector = np.minimum(((ang + math.pi) / (2 * math.pi) * sectors).astype(int), sectors - 1)
    h = (jf * wr[:, None]).T @ jf
    g = (jf * wr[:, None]).T @ r
    full = -np.linalg.lstsq(h, g, rcond=None)[0]
    reps = []
    for k in np.unique(sector):
        sel = sector == k
        hk = (jf[sel] * wr[sel, None]).T @ jf[sel]
        gk = (jf[sel] * wr[sel, None]).T @ r[sel]
        reps.append(-np.linalg.lstsq(h - hk, g - gk, rcond=None)[0] - full)
    k_eff = len(reps)
    if k_eff <= free.shape[1] + 1:
        return None
    reps_a = np.array(reps)
    dev = reps_a - reps_a.mean(axis=0)
    return (k_eff - 1) / k_eff * dev.T @ dev


def _hotelling_limit(d: int, k: int, alpha: float = FREE_ALPHA) -> float:
    """T^2 above which a d-vector with a k-sample jackknife covariance is significant."""
    from scipy.stats import f as f_dist   # deferred: scipy.stats costs 0.3 s to import

    return d * (k - 1) / (k - d) * float(f_dist.isf(alpha, d, k - d))


def _solve(surface: _Term, others: list[_Term], scale: np.ndarray,
           basis: tuple[np.ndarray, np.ndarray]
           ) -> tuple[np.ndarray, np.ndarray, np.ndarray, int]:
    """One Gauss-Newton step: the surface's constrained directions (``basis``: from
    :func:`_split`) from the surface alone, the free ones from outline and color. Returns
    delta (6,), its surface and free parts in scaled coordinates, and how many free directions
    the others fix."""
    uc, uf = basis
    inv = 1.0 / scale
    hs = surface.h * np.outer(inv, inv)      # in scaled coordinates x = scale * delta
    gs = surface.g * inv
    xc = np.zeros(6)
    if uc.shape[1]:
        a = np.linalg.solve(uc.T @ hs @ uc, -(uc.T @ gs))
        xc = uc @ a
    xf = np.zeros(6)
    free = _free_basis(others, scale, basis)
    fixed = free.shape[1]
    if fixed:
        ho = sum(t.h for t in others) * np.outer(inv, inv)
        go = sum(t.g for t in others) * inv
        rhs = -(free.T @ (go + ho @ xc))
        xf = free @ np.linalg.solve(free.T @ ho @ free, rhs)
    x = xc + xf
    return x * inv, xc, xf, fixed


class _Index:
    """Nearest pre point of query points, along the camera's rays (projective) or in 3-D."""

    def __init__(self, points: np.ndarray, projective: bool):
        self.points = points
        self.projective = projective
        self.tree = cKDTree(_rays(points) if projective else points)

    def query(self, q: np.ndarray, distance_upper_bound: float
              ) -> tuple[np.ndarray, np.ndarray]:
        """(n,) 3-D distance (inf beyond the bound) and (n,) index of each query's match."""
        if self.projective and (q[:, 2] > 0).all():
            _, j = self.tree.query(_rays(q), distance_upper_bound=distance_upper_bound
                                   / float(np.min(q[:, 2])))
        else:
            _, j = cKDTree(self.points).query(q, distance_upper_bound=distance_upper_bound) \
                if self.projective else self.tree.query(q,
                                                        distance_upper_bound=distance_upper_bound)
        found = j < len(self.points)
        dist = np.full(len(q), np.inf)
        dist[found] = np.linalg.norm(q[found] - self.points[j[found]], axis=1)
        dist[dist > distance_upper_bound] = np.inf
        return dist, np.where(found, j, 0)


def _rays(points: np.ndarray) -> np.ndarray:
    return points[:, :2] / points[:, 2:3]


class _Problem:
    """The pre cloud as a target: kd-trees of its points and outline, its normals, outline
    normals and (on unreached points) luminance with its tangent-plane gradient."""

    def __init__(self, pre: Cloud, pre_normals: np.ndarray, shape: np.ndarray,
                 pre_free: np.ndarray | None):
        self.points = pre.points_m
        self.normals = pre_normals
        self.shape = shape
        # projective association where the cloud lies in front of the camera: a depth camera
        # measures along its rays, so a point's ray (x/z, y/z) carries no depth noise, and the
        # nearest pre point along rays is not picked for its noise (in 3-D it would be: on a
        # plate tilted 9 deg to the rays the nearest neighbour sits ~0.15 sigma closer)
        self.projective = bool((self.points[:, 2] > 0).all())
        self.tree = _Index(self.points, self.projective)
        mask, edge = outline(self.points, self.normals)
        self.edge_points = self.points[mask]
        self.edge_normals = edge
        self.edge_tree = _Index(self.edge_points, self.projective) if len(self.edge_points) \
            else None
        self.free = (np.ones(len(self.points), dtype=bool) if pre_free is None
                     else np.asarray(pre_free, dtype=bool))
        self.lum = linear_luminance(pre.colors)
        self.grad = np.zeros_like(self.points)
        if self.free.sum() > NEIGHBOURS + 1:
            idx = np.flatnonzero(self.free)
            self.grad[idx] = _luminance_gradient(self.points[idx], self.normals[idx],
                                                 self.lum[idx])


def _terms(prob: _Problem, src: np.ndarray, src_edge: np.ndarray, src_lum: np.ndarray,
           d_max: float, floors: tuple[float, float, float], color: bool,
           sigmas: dict[str, float] | None = None
           ) -> tuple[_Term, dict[str, _Term], np.ndarray]:
    """The surface term, the others ("outline", "color") and which source points found a pre
    point within ``d_max``; ``sigmas`` fixes the terms' robust sigmas (else from the data)."""
    sig = sigmas or {}
    center = src.mean(axis=0)
    dist, j = prob.tree.query(src, distance_upper_bound=d_max)
    ok = np.isfinite(dist)
    jj = j[ok]
    q = src[ok]
    n = prob.normals[jj]
    r = np.einsum("ij,ij->i", q - prob.points[jj], n)
    surface = _Term(r, n, q - center, floors[0], sig.get("surface"))
    # the same information with the shape's normals: what decides the free directions
    ns = prob.shape[jj]
    js = np.concatenate([np.cross(q - center, ns), ns], axis=1)
    surface.shape_h = (js * surface.w[:, None]).T @ js / surface.sigma ** 2
    others: dict[str, _Term] = {}
    if prob.edge_tree is not None and len(src_edge):
        qe = src[src_edge]
        de, je = prob.edge_tree.query(qe, distance_upper_bound=d_max)
        oke = np.isfinite(de)
        m = prob.edge_normals[je[oke]]
        re = np.einsum("ij,ij->i", qe[oke] - prob.edge_points[je[oke]], m)
        others["outline"] = _Term(re, m, qe[oke] - center, floors[1], sig.get("outline"))
    if color:
        free = ok.copy()
        free[ok] = prob.free[jj]
        if free.sum() > 50:
            jf = j[free]
            qf = src[free]
            lp = prob.lum[jf]
            gain = float(lp.sum() / max(src_lum[free].sum(), 1e-12))   # overall exposure
            g = prob.grad[jf]
            rc = lp + np.einsum("ij,ij->i", g, qf - prob.points[jf]) - gain * src_lum[free]
            others["color"] = _Term(rc, g, qf - center, floors[2], sig.get("color"))
    return surface, others, ok


def _transform(points: np.ndarray, rot: np.ndarray, trans: np.ndarray) -> np.ndarray:
    return points @ rot.T + trans


def _iterate(prob: _Problem, src: np.ndarray, src_edge: np.ndarray, src_lum: np.ndarray,
             rot: np.ndarray, trans: np.ndarray, levels: list[float],
             floors: tuple[float, float, float], color: bool, scale: np.ndarray, tol_m: float
             ) -> tuple[np.ndarray, np.ndarray, int, bool, tuple[np.ndarray, np.ndarray]]:
    """Gauss-Newton over correspondence distances ``levels`` (coarse to fine); converged when
    the last step at the finest level moved no point by more than ``tol_m``."""
    iters, step = 0, math.inf
    basis = (np.eye(6), np.zeros((6, 0)))
    arm = src - src.mean(axis=0)
    reach = float(np.max(np.linalg.norm(arm, axis=1)))
    for d_max in levels:
        # weights and the split into fixed and free directions are set at a level's first
        # iteration and kept: no see-saw between two sets of them
        sigmas: dict[str, float] | None = None
        for i in range(MAX_ITERATIONS):
            moved = _transform(src, rot, trans)
            surface, others, _ = _terms(prob, moved, src_edge, src_lum, d_max, floors, color,
                                        sigmas)
            if sigmas is None:
                sigmas = {"surface": surface.sigma, **{k: t.sigma for k, t in others.items()}}
                basis = _split(surface.shape_h, scale)
            iters += 1
            if surface.inliers < 6:
                return rot, trans, iters, False, basis
            delta, _, _, _ = _solve(surface, list(others.values()), scale, basis)
            if i >= MAX_ITERATIONS // 3:   # correspondences flipping between two sets: damp
                delta = delta * 0.5
            center = moved.mean(axis=0)
            dr = rodrigues(delta[:3])
            rot = dr @ rot
            trans = dr @ (trans - center) + center + delta[3:]
            step = float(np.linalg.norm(delta[:3])) * reach + float(np.linalg.norm(delta[3:]))
            if step < tol_m:
                break
    return rot, trans, iters, step < 10 * tol_m, basis


def _fpfh_start(pre: Cloud, post: Cloud, voxel_m: float) -> tuple[np.ndarray, np.ndarray]:
    """A global first guess: FPFH features matched by RANSAC (open3d's pipeline), seeded."""
    o3d = import_open3d()
    reg = o3d.pipelines.registration

    def prepared(points):
        pc = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(np.ascontiguousarray(points)))
        pc = pc.voxel_down_sample(voxel_m)
        pc.estimate_normals(o3d.geometry.KDTreeSearchParamHybrid(radius=2 * voxel_m, max_nn=30))
        pc.orient_normals_towards_camera_location(np.zeros(3))
        feat = reg.compute_fpfh_feature(
            pc, o3d.geometry.KDTreeSearchParamHybrid(radius=5 * voxel_m, max_nn=100))
        return pc, feat

    src, fs = prepared(post.points_m)
    tgt, ft = prepared(pre.points_m)
    o3d.utility.random.seed(0)
    dist = 1.5 * voxel_m
    res = reg.registration_ransac_based_on_feature_matching(
        src, tgt, fs, ft, True, dist, reg.TransformationEstimationPointToPoint(False), 3,
        [reg.CorrespondenceCheckerBasedOnEdgeLength(0.9),
         reg.CorrespondenceCheckerBasedOnDistance(dist)],
        reg.RANSACConvergenceCriteria(100000, 0.999))
    t = np.asarray(res.transformation, dtype=np.float64)
    return t[:3, :3].copy(), t[:3, 3].copy()


def register_clouds(pre: Cloud, post: Cloud, *, pre_free: np.ndarray | None = None,
                    pre_normals: np.ndarray | None = None, use_color: bool = True,
                    source: str | None = None) -> Registration:
    """Align the post cloud onto the pre cloud (rigid), keeping the identity below noise.

    Args:
        pre: the cloud before spraying (the target; the trajectory's frame).
        post: the cloud after spraying (moved onto ``pre``).
        pre_free: (N,) bool, pre points the spray cannot have reached (their color may enter);
            None: every point (a cloud pair without spraying).
        pre_normals: (N, 3) unit normals of ``pre`` if already estimated.
        use_color: let the unreached points' luminance fix what shape and outline leave free.
        source: what refusals name (the capture's post cloud file).

    Returns:
        The :class:`Registration`.

    Raises:
        InputError: naming ``source``: the alignment cannot be trusted (see the module).
    """
    if len(pre) < NEIGHBOURS + 1 or len(post) < NEIGHBOURS + 1:
        raise InputError(source, f"registration: too few points ({len(pre)} pre, {len(post)} "
                                 f"post)")
    spacing = max(point_spacing_m(pre.points_m), point_spacing_m(post.points_m))
    pre_normals = estimate_normals(pre.points_m) if pre_normals is None else pre_normals
    noise = math.hypot(surface_noise_m(pre.points_m), surface_noise_m(post.points_m))
    if not np.isfinite(noise):
        noise = spacing
    prob = _Problem(pre, pre_normals, shape_normals(pre.points_m, spacing), pre_free)
    src_all = post.points_m
    pick = np.arange(len(src_all))
    if len(src_all) > MAX_SOURCE_POINTS:
        pick = np.sort(np.random.default_rng(0).choice(len(src_all), MAX_SOURCE_POINTS,
                                                       replace=False))
    edge_mask, _ = outline(src_all, shape_normals(src_all, spacing))
    src = src_all[pick]
    src_edge = np.flatnonzero(edge_mask[pick])
    src_lum = linear_luminance(post.colors[pick])
    center = src.mean(axis=0)
    radius = float(np.sqrt(np.mean(np.sum((src - center) ** 2, axis=1))))
    scale = np.array([radius] * 3 + [1.0] * 3)
    floors = (max(1e-6, 0.05 * noise), max(1e-6, 0.05 * spacing), 1e-4)
    d_final = max(3.0 * spacing, 6.0 * noise)
    levels = []
    d = max(8.0 * spacing, 0.01)
    while d > d_final:
        levels.append(d)
        d /= 2.0
    levels.append(d_final)
    color = use_color and int(prob.free.sum()) > 50
    setup = _Setup(prob, src, src_edge, src_lum, floors, color, scale, noise, spacing, d_final)

    def attempt(rot0, trans0, method):
        rot, trans, iters, conv, basis = _iterate(prob, src, src_edge, src_lum, rot0, trans0,
                                                  levels, floors, color, scale,
                                                  tol_m=5e-3 * spacing)
        return _assess(setup, rot, trans, iters, conv, method, basis)

    reg = attempt(np.eye(3), np.zeros(3), "local")
    if _refusal(reg) is not None:
        try:
            rot0, trans0 = _fpfh_start(pre, post, voxel_m=max(2.0 * spacing, 1e-3))
            alt = attempt(rot0, trans0, "fpfh")
        except RuntimeError:
            alt = reg
        if _refusal(alt) is None or alt.overlap > reg.overlap:
            reg = alt
    problem = _refusal(reg)
    if problem is not None:
        raise InputError(source, f"registration of post onto pre is not trustworthy: {problem} "
                                 f"(turn it off with register='none' / --register none if the "
                                 f"part did not move)")
    return reg


@dataclass(frozen=True)
class _Setup:
    prob: _Problem
    src: np.ndarray
    src_edge: np.ndarray
    src_lum: np.ndarray
    floors: tuple[float, float, float]
    color: bool
    scale: np.ndarray
    noise: float
    spacing: float
    d_final: float


def _assess(st: _Setup, rot: np.ndarray, trans: np.ndarray, iters: int, converged: bool,
            method: str, basis: tuple[np.ndarray, np.ndarray]) -> Registration:
    """Residuals, overlap, the identity decision and warnings of a finished alignment."""
    moved = _transform(st.src, rot, trans)
    surface, others, ok = _terms(st.prob, moved, st.src_edge, st.src_lum, st.d_final,
                                 st.floors, st.color)
    before, _, _ = _terms(st.prob, st.src, st.src_edge, st.src_lum, st.d_final, st.floors,
                          st.color)
    overlap = float(ok.mean()) if len(ok) else 0.0
    if not converged:
        return _unconverged(rot, trans, surface, st.noise, overlap, iters, method)
    uc, uf = basis
    # significance: the score test at the identity (the surface's gradient there against its
    # information), so that what the outline found in the free directions does not leak in
    n_c = uc.shape[1]
    chi2 = 0.0
    if n_c:
        hb = before.h / np.outer(st.scale, st.scale)
        gb = uc.T @ (before.g / st.scale)
        chi2 = float(gb @ np.linalg.solve(uc.T @ hb @ uc, gb))
    center = st.src.mean(axis=0)
    x = np.concatenate([_rotvec(rot), rot @ center + trans - center]) * st.scale
    xc = uc @ (uc.T @ x) if uc.shape[1] else np.zeros(6)
    free_motion, free_sd, free_t2 = 0.0, float("nan"), 0.0
    olist = list(others.values())
    free = _free_basis(olist, st.scale, basis)
    fixed = free.shape[1]
    free_sig = False
    if uf.shape[1]:
        d_free = (x - xc) / st.scale
        disp = np.cross(d_free[:3], st.src - center) + d_free[3:]
        free_motion = float(np.max(np.linalg.norm(disp, axis=1)))
        cov = _free_jackknife(olist, st.scale, free)
        if cov is not None:
            b = free.T @ x
            free_sd = float(np.sqrt(max(np.linalg.eigvalsh(cov)[-1], 0.0)))
            free_t2 = float(b @ np.linalg.lstsq(cov, b, rcond=None)[0])
            k_eff = JACKKNIFE_SECTORS
            free_sig = (free_t2 > _hotelling_limit(fixed, k_eff)
                        and free_motion > FREE_RESOLUTION * st.spacing)
    significant = n_c > 0 and chi2 > CHI2_1E4[n_c - 1]
    applied = bool(significant or free_sig)
    warnings = []
    if uf.shape[1] and fixed < uf.shape[1]:
        warnings.append(f"{uf.shape[1] - fixed} of 6 directions fixed neither by the surface "
                        f"nor by its outline or color: kept as they were")
    if fixed and applied and np.isfinite(free_sd) and free_sd > 0.3e-3:
        warnings.append(f"the in-plane position is known to +-{1e3 * free_sd:.2f} mm only "
                        f"(from the outline; the calibration's aim shift takes the rest)")
    eye, zero = np.eye(3), np.zeros(3)
    return Registration(rotation=rot if applied else eye,
                        translation_m=trans if applied else zero, applied=applied,
                        estimate_rotation=rot, estimate_translation_m=trans,
                        residual_m=surface.rms(), residual_before_m=before.rms(),
                        noise_m=float(st.noise), overlap=overlap, surface_dof=int(uc.shape[1]),
                        free_dof_fixed=int(fixed), significance=chi2,
                        free_motion_m=free_motion, free_sd_m=free_sd,
                        free_significance=free_t2,
                        outline_points=int(others["outline"].n) if "outline" in others else 0,
                        color_points=int(others["color"].n) if "color" in others else 0,
                        iterations=int(iters), method=method, warnings=tuple(warnings))


def _unconverged(rot, trans, surface, noise, overlap, iters, method) -> Registration:
    eye, zero = np.eye(3), np.zeros(3)
    return Registration(eye, zero, False, rot, trans, surface.rms(), float("nan"), float(noise),
                        overlap, 0, 0, 0.0, 0.0, float("nan"), 0.0, 0, 0, int(iters), method,
                        ("did not converge",))


def _rotvec(rot: np.ndarray) -> np.ndarray:
    """The rotation vector (axis * angle, rad) of a rotation matrix."""
    angle = math.radians(rotation_angle_deg(rot))
    if angle < 1e-12:
        return 0.5 * np.array([rot[2, 1] - rot[1, 2], rot[0, 2] - rot[2, 0],
                               rot[1, 0] - rot[0, 1]])
    w = np.array([rot[2, 1] - rot[1, 2], rot[0, 2] - rot[2, 0], rot[1, 0] - rot[0, 1]])
    return angle * w / (2.0 * math.sin(angle))


def _refusal(reg: Registration) -> str | None:
    """Why an alignment cannot be trusted, or None."""
    if "did not converge" in reg.warnings:
        return f"the alignment did not converge in {reg.iterations} iterations"
    if not reg.overlap >= MIN_OVERLAP:
        return (f"only {100 * reg.overlap:.0f} % of the post points lie on the pre surface "
                f"after alignment (at least {100 * MIN_OVERLAP:.0f} % needed)")
    if not reg.residual_m <= MAX_RESIDUAL_SIGMAS * reg.noise_m:
        return (f"the aligned surfaces differ by {1e3 * reg.residual_m:.2f} mm RMS, "
                f"{reg.residual_m / reg.noise_m:.1f}x the clouds' depth noise "
                f"{1e3 * reg.noise_m:.2f} mm")
    if reg.estimate_rotation_deg > MAX_ROTATION_DEG or \
            float(np.linalg.norm(reg.estimate_translation_m)) > MAX_TRANSLATION_M:
        return (f"the motion found ({reg.estimate_rotation_deg:.1f} deg, "
                f"{1e3 * float(np.linalg.norm(reg.estimate_translation_m)):.0f} mm) is beyond "
                f"what a local alignment is made for ({MAX_ROTATION_DEG:g} deg, "
                f"{1e3 * MAX_TRANSLATION_M:g} mm)")
    return None
