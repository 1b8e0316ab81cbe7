"""The Gauss-Newton steps of registration (ICP): residual terms linearized at a pose, the
split of the six directions into those the surface fixes and the free ones, one step, the
iterations over correspondence distances, and the jackknife of the free directions.

A pose update is a twist ``delta = (omega, v)`` about the source centroid (``q -> q + omega x
(q - c) + v``); the six directions are compared in scaled coordinates, rotations times the
source cloud's radius. :mod:`spcp.ingest.registration` drives it and decides what to apply.
"""
from __future__ import annotations

import math

import numpy as np
from scipy.spatial import cKDTree

from spcp.ingest.clouds import Cloud
from spcp.ingest.local_fits import NEIGHBOURS, linear_luminance, luminance_gradient, outline
from spcp.physics.rigid import rodrigues

#: a direction is free when the surface's information there is below this fraction of its
#: largest, the information taken with the shape's normals
#: (:func:`spcp.ingest.local_fits.shape_normals`)
FREE_SHAPE = 1e-3
#: relative eigenvalue below which the outline and color leave a free direction unfixed: a
#: disc's outline tells its spin only through the noise of its edge normals, a few % of what
#: it tells of its slide; a square's tells it a third as well
DEGENERATE = 0.1
#: outline sectors of the jackknife, and the tail of the free directions' significance
JACKKNIFE_SECTORS = 16
FREE_ALPHA = 1e-3
MAX_ITERATIONS = 60
#: Tukey biweight constant, in robust sigmas
TUKEY_C = 4.685


def robust_sigma(r: np.ndarray, floor: float) -> float:
    if len(r) == 0:
        return floor
    return max(1.4826 * float(np.median(np.abs(r - np.median(r)))), floor)


def tukey(r: np.ndarray, sigma: float) -> np.ndarray:
    u = r / (TUKEY_C * sigma)
    return np.where(np.abs(u) < 1.0, (1.0 - u * u) ** 2, 0.0)


class Term:
    """One kind of residual linearized at the current pose: r + J delta, delta = (omega, v)
    about the source centroid; H = J^T W J / sigma^2, g = J^T W r / sigma^2."""

    def __init__(self, r: np.ndarray, dirs: np.ndarray, arm: np.ndarray, floor: float,
                 sigma: float | None = None):
        self.n = len(r)
        self.sigma = robust_sigma(r, floor) if sigma is None else sigma
        w = tukey(r, self.sigma) if self.n else np.zeros(0)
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


def split_directions(h_surface: np.ndarray, scale: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Orthonormal bases (6, c) and (6, 6 - c) of the directions the surface fixes and of the
    free ones, in scaled coordinates (rotations times the cloud's radius): free where the
    surface's information is below :data:`FREE_SHAPE` of its largest."""
    hs = h_surface / np.outer(scale, scale)
    lam, vec = np.linalg.eigh(0.5 * (hs + hs.T))
    free = lam < FREE_SHAPE * max(float(lam[-1]), 1e-300)
    return vec[:, ~free], vec[:, free]


def free_basis(others: list[Term], scale: np.ndarray, basis: tuple[np.ndarray, np.ndarray]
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


def free_jackknife(others: list[Term], scale: np.ndarray, free: np.ndarray,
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


def hotelling_limit(d: int, k: int, alpha: float = FREE_ALPHA) -> float:
    """T^2 above which a d-vector with a k-sample jackknife covariance is significant."""
    from scipy.stats import f as f_dist   # deferred: scipy.stats costs 0.3 s to import

    return d * (k - 1) / (k - d) * float(f_dist.isf(alpha, d, k - d))


def solve_step(surface: Term, others: list[Term], scale: np.ndarray,
           basis: tuple[np.ndarray, np.ndarray]
           ) -> tuple[np.ndarray, np.ndarray, np.ndarray, int]:
    """One Gauss-Newton step: the surface's constrained directions (``basis``: from
    :func:`split_directions`) from the surface alone, the free ones from outline and color. Returns
    delta (6,), its surface and free parts in scaled coordinates, and how many free directions
    the others fix."""
    uc, uf = basis
    inv = 1.0 / scale
    hs = surface.h * np.outer(inv, inv)      # in scaled coordinates x = scale * delta
    gs = surface.g * inv
    xc = np.zeros(6)
    if uc.shape[1]:
        a = np.linalg.lstsq(uc.T @ hs @ uc, -(uc.T @ gs), rcond=None)[0]
        xc = uc @ a
    xf = np.zeros(6)
    free = free_basis(others, scale, basis)
    fixed = free.shape[1]
    if fixed:
        ho = sum(t.h for t in others) * np.outer(inv, inv)
        go = sum(t.g for t in others) * inv
        rhs = -(free.T @ (go + ho @ xc))
        xf = free @ np.linalg.lstsq(free.T @ ho @ free, rhs, rcond=None)[0]
    x = xc + xf
    return x * inv, xc, xf, fixed


class RayIndex:
    """Nearest pre point of query points, along the camera's rays (projective) or in 3-D."""

    def __init__(self, points: np.ndarray, projective: bool):
        self.points = points
        self.projective = projective
        self.tree = cKDTree(rays(points) if projective else points)

    def query(self, q: np.ndarray, distance_upper_bound: float
              ) -> tuple[np.ndarray, np.ndarray]:
        """(n,) 3-D distance (inf beyond the bound) and (n,) index of each query's match."""
        if self.projective and (q[:, 2] > 0).all():
            _, j = self.tree.query(rays(q), distance_upper_bound=distance_upper_bound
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


def rays(points: np.ndarray) -> np.ndarray:
    return points[:, :2] / points[:, 2:3]


class Target:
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
        self.tree = RayIndex(self.points, self.projective)
        mask, edge = outline(self.points, self.normals)
        self.edge_points = self.points[mask]
        self.edge_normals = edge
        self.edge_tree = RayIndex(self.edge_points, self.projective) if len(self.edge_points) \
            else None
        self.free = (np.ones(len(self.points), dtype=bool) if pre_free is None
                     else np.asarray(pre_free, dtype=bool))
        self.lum = linear_luminance(pre.colors)
        self.grad = np.zeros_like(self.points)
        self.textured = textured(self.points, self.lum, self.free)
        if self.textured:
            idx = np.flatnonzero(self.free)
            self.grad[idx] = luminance_gradient(self.points[idx], self.normals[idx],
                                                 self.lum[idx])


def textured(points: np.ndarray, lum: np.ndarray, free: np.ndarray) -> bool:
    """Whether the luminance of the free points varies beyond its noise: their robust spread
    above 3x the noise seen between nearest neighbours. A uniform coat has only noise for a
    gradient, and a color term on it would only add noise to the free directions."""
    idx = np.flatnonzero(free)
    if len(idx) <= NEIGHBOURS + 1:
        return False
    _, nn = cKDTree(points[idx]).query(points[idx], k=2)
    noise = 1.4826 * float(np.median(np.abs(lum[idx] - lum[idx][nn[:, 1]]))) / math.sqrt(2.0)
    v = lum[idx]
    spread = 1.4826 * float(np.median(np.abs(v - np.median(v))))
    return spread > 3.0 * max(noise, 1e-6)


def terms(prob: Target, src: np.ndarray, src_edge: np.ndarray, src_lum: np.ndarray,
           d_max: float, floors: tuple[float, float, float], color: bool,
           sigmas: dict[str, float] | None = None
           ) -> tuple[Term, dict[str, Term], np.ndarray]:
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
    surface = Term(r, n, q - center, floors[0], sig.get("surface"))
    # the same information with the shape's normals: what decides the free directions
    ns = prob.shape[jj]
    js = np.concatenate([np.cross(q - center, ns), ns], axis=1)
    surface.shape_h = (js * surface.w[:, None]).T @ js / surface.sigma ** 2
    others: dict[str, Term] = {}
    if prob.edge_tree is not None and len(src_edge):
        qe = src[src_edge]
        de, je = prob.edge_tree.query(qe, distance_upper_bound=d_max)
        oke = np.isfinite(de)
        m = prob.edge_normals[je[oke]]
        re = np.einsum("ij,ij->i", qe[oke] - prob.edge_points[je[oke]], m)
        others["outline"] = Term(re, m, qe[oke] - center, floors[1], sig.get("outline"))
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
            others["color"] = Term(rc, g, qf - center, floors[2], sig.get("color"))
    return surface, others, ok


def transform(points: np.ndarray, rot: np.ndarray, trans: np.ndarray) -> np.ndarray:
    return points @ rot.T + trans


def iterate(prob: Target, src: np.ndarray, src_edge: np.ndarray, src_lum: np.ndarray,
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
            moved = transform(src, rot, trans)
            surface, others, _ = terms(prob, moved, src_edge, src_lum, d_max, floors, color,
                                        sigmas)
            if sigmas is None:
                sigmas = {"surface": surface.sigma, **{k: t.sigma for k, t in others.items()}}
                basis = split_directions(surface.shape_h, scale)
            iters += 1
            if surface.inliers < 6:
                return rot, trans, iters, False, basis
            delta, _, _, _ = solve_step(surface, list(others.values()), scale, basis)
            if i >= MAX_ITERATIONS // 3:
                # a point entering and leaving a term's weights can flip the step between two
                # poses; ever shorter steps end the see-saw between them
                delta = delta / (2 + i - MAX_ITERATIONS // 3)
            center = moved.mean(axis=0)
            dr = rodrigues(delta[:3])
            rot = dr @ rot
            trans = dr @ (trans - center) + center + delta[3:]
            step = float(np.linalg.norm(delta[:3])) * reach + float(np.linalg.norm(delta[3:]))
            if step < tol_m:
                break
    return rot, trans, iters, step < 10 * tol_m, basis
