"""A flat part's straight edges, found to a fraction of a pixel from which pixels saw it.

A depth camera samples the part on its pixel grid: a pixel's ray either meets the part or
misses it. Along a straight edge nearly parallel to the grid's rows the outermost hit of each
column stays in one row for a run of columns, then steps to the next: a staircase. Every line
consistent with the staircase (each column's outermost hit inside, the next pixel outside) is
a candidate for the edge; after two or more steps they all lie within a few hundredths of a
pixel of each other (Dorst and Smeulders' preimage of a digital straight segment), far closer
than the pixel spacing to which a point-to-line fit of the boundary points knows the edge.
With fewer steps (an edge within about a degree of the rows, over 80 pixels) they spread over
up to a pixel at the edge's ends, and the fit says so. :func:`plate_edges`:

1. puts the cloud's rays (x/z, y/z) on a regular grid (:func:`pixel_lattice`; a cloud that is
   not on one, a resampled, merged or moved cloud, has no edges here), with the pixels of its
   fringe that touch them (:attr:`spcp.ingest.clouds.Cloud.fringe_m`: an averaged cloud's
   pixels that saw the part in too few of its frames to be kept; at an edge, which a sensor
   sees flickering, 38 % of the pixels on the booth's real rig, 0.1 % of them missing in
   every frame);
2. simplifies the convex hull of the hit pixels to its long straight stretches (at least
   :data:`MIN_EDGE_PX` pixels, together :data:`MIN_STRAIGHT_SHARE` of the perimeter, turning
   by :data:`MIN_TURN_DEG` at least between them, none bowed: a plate's outline; a disc's or
   another curved one is refused);
3. weighs, for each stretch (short of its corners), the lines that keep every column's
   outermost hit inside by how many pixels they leave dropped under them: a sensor loses
   pixels at an edge (the booth's real rig: 38 % of them after averaging ten frames), each
   with an unknown probability q, so a line ``G`` dropped pixels beyond the hits of ``N``
   columns has the likelihood ``q**G (1-q)**N``, over a uniform prior of q
   ``B(G + 1, N + 1)``; their weighted mean and covariance give where the edge crosses its
   first and last column (:func:`_posterior`; with the fringe, few pixels are missing and
   the weights favour the lines that leave none, Dorst and Smeulders' preimage);
4. carries that onto the cloud's plane (a least-squares plane of all its points: flat parts
   only): the edge's ends as 3-D points where their pixels' rays meet the plane, their
   covariance across the edge in m^2.

:func:`edge_motion` turns the edges of the pre and the post cloud into the free part of a
rigid alignment (a plate's spin about its normal and its in-plane position);
:mod:`spcp.ingest.registration` asks it once the surface has seen a flat part move.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy.spatial import ConvexHull, QhullError, cKDTree
from scipy.special import gammaln

from spcp.physics.rigid import rodrigues

#: the cloud's rays lie on a grid when this share of them is within :data:`LATTICE_TOL` of
#: its nodes (pitch units)
LATTICE_SHARE = 0.98
LATTICE_TOL = 0.05
#: a straight stretch of the outline is at least this many pixels long ...
MIN_EDGE_PX = 20
#: ... and the stretches make up at least this share of the outline (a plate's)
MIN_STRAIGHT_SHARE = 0.8
#: the hull is simplified with this tolerance, pixels (a digital edge's hull lies within 1)
SIMPLIFY_PX = 2.5
#: consecutive long stretches turn by at least this much (a corner), deg
MIN_TURN_DEG = 20.0
#: a stretch is straight when its outermost hits leave the best line by less than this much
#: more, on average, in its end thirds than in its middle third (pixels)
MAX_BOW_PX = 0.5
#: columns this share of a stretch from each of its ends are left out (the corners)
CORNER_SHARE = 0.02
#: an end's uncertainty: the candidates' spread plus this share of a pixel
FLOOR_PX = 0.01
#: the candidates: slopes within 4 pixels over the edge of the hull's (this many), offsets up
#: to B_RANGE pixels beyond the outermost hits in steps of B_STEP
T_STEPS = 401
B_RANGE = 3.0
B_STEP = 0.02


@dataclass(frozen=True)
class Lattice:
    """The pixel grid a cloud's rays lie on: ray = offset + index * pitch."""

    pitch: np.ndarray       # (2,) ray units (x/z, y/z)
    offset: np.ndarray      # (2,)
    index: np.ndarray       # (N, 2) int64


@dataclass(frozen=True)
class Edge:
    """One straight edge of a flat cloud, in the camera frame.

    Attributes:
        ends: (2, 3) the edge's ends (the part of it used), on the cloud's plane, m.
        normal: (3,) unit, in the plane, pointing out of the part.
        cov_m2: (2, 2) covariance of the ends' positions along ``normal``, m^2.
        columns: pixel columns the edge was fitted on; counted: those whose next pixel was
            outside (the others' outermost pixel was missing).
    """

    ends: np.ndarray
    normal: np.ndarray
    cov_m2: np.ndarray
    columns: int
    counted: int

    @property
    def direction(self) -> np.ndarray:
        d = self.ends[1] - self.ends[0]
        return d / np.linalg.norm(d)

    @property
    def sd_m(self) -> np.ndarray:
        """(2,) each end's uncertainty across the edge, m."""
        return np.sqrt(np.diag(self.cov_m2))

    @property
    def length_m(self) -> float:
        return float(np.linalg.norm(self.ends[1] - self.ends[0]))


def pixel_lattice(points_m: np.ndarray) -> Lattice | None:
    """The grid of pixel rays a cloud was sampled on (axis-parallel in ray space, as a pinhole
    camera's pixels are), or None when its rays do not lie on one."""
    pts = np.asarray(points_m, dtype=np.float64)
    if len(pts) < 50 or not (pts[:, 2] > 0).all():
        return None
    rays = pts[:, :2] / pts[:, 2:3]
    _, nn = cKDTree(rays).query(rays, k=5)
    d = rays[nn[:, 1:]] - rays[:, None, :]
    d = d.reshape(-1, 2)
    pitch = np.zeros(2)
    for a in range(2):
        along = np.abs(d[:, a]) > 3.0 * np.abs(d[:, 1 - a])
        if along.sum() < 10:
            return None
        pitch[a] = float(np.median(np.abs(d[along, a])))
    if not (pitch > 0).all():
        return None
    frac = rays / pitch
    offset = np.zeros(2)
    for a in range(2):
        phase = 2 * np.pi * frac[:, a]
        offset[a] = float(np.angle(np.mean(np.exp(1j * phase)))) / (2 * np.pi) * pitch[a]
    idx = np.rint((rays - offset) / pitch)
    err = np.abs((rays - offset) / pitch - idx).max(axis=1)
    if float(np.mean(err < LATTICE_TOL)) < LATTICE_SHARE:
        return None
    return Lattice(pitch, offset, idx.astype(np.int64))


def plate_edges(points_m: np.ndarray, lattice: Lattice | None = None,
                fringe_m: np.ndarray | None = None) -> list[Edge] | None:
    """The long straight edges of a flat cloud (see the module), or None when the cloud is
    not on a pixel grid or its outline is not made of long straight stretches.

    ``fringe_m`` (:attr:`spcp.ingest.clouds.Cloud.fringe_m`): pixels that saw the part in
    some of the frames averaged into the cloud but too few to be kept in it; those on the
    cloud's grid next to one of its pixels count as hits too (an edge's pixels flicker: the
    booth's real rig drops 38 % of them from the average, but 0.1 % from every frame).
    """
    pts = np.asarray(points_m, dtype=np.float64)
    lat = pixel_lattice(pts) if lattice is None else lattice
    if lat is None:
        return None
    ij = np.unique(lat.index, axis=0)
    if fringe_m is not None and len(fringe_m):
        ij = np.concatenate([ij, _fringe_pixels(lat, ij, np.asarray(fringe_m, np.float64))])
    try:
        hull = ConvexHull(ij.astype(np.float64))
    except (QhullError, ValueError):
        return None
    poly = ij[hull.vertices].astype(np.float64)        # counterclockwise
    keep = _simplify_closed(poly, SIMPLIFY_PX)
    corners = poly[keep]
    seg = np.roll(corners, -1, axis=0) - corners
    lengths = np.linalg.norm(seg, axis=1)
    long = lengths >= MIN_EDGE_PX
    if not long.any() or lengths[long].sum() < MIN_STRAIGHT_SHARE * lengths.sum():
        return None
    centroid = pts.mean(axis=0)
    _, _, vt = np.linalg.svd(pts - centroid, full_matrices=False)
    plane_n = vt[2]
    # a polygon turns by a corner between its long stretches; a curved outline simplified to
    # stretches turns by little between them
    heading = np.degrees(np.arctan2(seg[long, 1], seg[long, 0]))
    turn = np.abs((np.diff(np.r_[heading, heading[:1]]) + 180.0) % 360.0 - 180.0)
    if len(heading) < 2 or turn.min() < MIN_TURN_DEG:
        return None
    edges = []
    for k in np.flatnonzero(long):
        try:
            e = _fit_edge(ij, corners[k], corners[(k + 1) % len(corners)])
        except _Curved:
            return None
        if e is None:
            continue
        ends_px, cov_px, columns, counted, step_px = e
        ends = np.array([_on_plane(lat, p, centroid, plane_n) for p in ends_px])
        # the outward normal in the plane, and what one pixel across the edge is there
        probe = np.array([_on_plane(lat, p + step_px, centroid, plane_n) for p in ends_px])
        across = probe - ends
        size = np.linalg.norm(across, axis=1)
        d = ends[1] - ends[0]
        normal = np.cross(plane_n, d)
        normal /= np.linalg.norm(normal)
        if normal @ across.mean(axis=0) < 0:
            normal = -normal
        c = np.maximum(np.abs(across @ normal), 1e-9 * size)
        edges.append(Edge(ends, normal, cov_px * np.outer(c, c), columns, counted))
    return edges or None


def _fringe_pixels(lat: Lattice, ij: np.ndarray, fringe_m: np.ndarray) -> np.ndarray:
    """(K, 2) lattice indices of the fringe points on the grid (within :data:`LATTICE_TOL`)
    that are not pixels of ``ij`` and touch one of them (8-neighbours)."""
    f = fringe_m[fringe_m[:, 2] > 0]
    if not len(f):
        return np.zeros((0, 2), dtype=np.int64)
    frac = (f[:, :2] / f[:, 2:3] - lat.offset) / lat.pitch
    idx = np.rint(frac)
    on = np.abs(frac - idx).max(axis=1) < LATTICE_TOL
    idx = np.unique(idx[on].astype(np.int64), axis=0)
    have = {(int(a), int(b)) for a, b in ij.tolist()}
    out = [(a, b) for a, b in idx.tolist() if (a, b) not in have
           and any((a + da, b + db) in have for da in (-1, 0, 1) for db in (-1, 0, 1))]
    return np.array(out, dtype=np.int64).reshape(-1, 2)


class _Curved(Exception):
    """A long stretch of the outline that is not straight."""


def _on_plane(lat: Lattice, index_xy: np.ndarray, point: np.ndarray, normal: np.ndarray
              ) -> np.ndarray:
    """The point of the plane (``point``, ``normal``) on the ray of a (fractional) pixel."""
    ray = np.append(lat.offset + np.asarray(index_xy) * lat.pitch, 1.0)
    return ray * float(point @ normal) / float(ray @ normal)


def _simplify_closed(poly: np.ndarray, tol: float) -> np.ndarray:
    """Indices of the vertices of a closed polygon that Douglas-Peucker keeps."""
    n = len(poly)
    if n <= 3:
        return np.arange(n)
    # start from the two vertices farthest apart
    d = np.linalg.norm(poly[:, None] - poly[None], axis=2)
    i, j = (int(k) for k in np.unravel_index(int(np.argmax(d)), d.shape))
    a, b = min(i, j), max(i, j)
    first = _dp(poly, list(range(a, b + 1)), tol)
    second = _dp(poly, list(range(b, n)) + list(range(0, a + 1)), tol)
    return np.array(sorted(set(first) | set(second)))


def _dp(poly: np.ndarray, chain: list[int], tol: float) -> list[int]:
    if len(chain) <= 2:
        return chain
    p, q = poly[chain[0]], poly[chain[-1]]
    d = q - p
    ln = float(np.linalg.norm(d))
    inner = poly[chain[1:-1]] - p
    dist = np.abs(inner[:, 0] * d[1] - inner[:, 1] * d[0]) / max(ln, 1e-12)
    k = int(np.argmax(dist))
    if dist[k] <= tol:
        return [chain[0], chain[-1]]
    left = _dp(poly, chain[:k + 2], tol)
    right = _dp(poly, chain[k + 1:], tol)
    return left[:-1] + right


def _fit_edge(ij: np.ndarray, a: np.ndarray, b: np.ndarray):
    """The edge along the hull stretch a -> b (counterclockwise: the part on the left): its
    two ends (pixels; the candidates' weighted mean, :func:`_posterior`), their (2, 2)
    covariance along the columns (pixels^2), the columns used and those with no pixel dropped
    at the best line, and the outward step of one pixel along the columns. None when too few
    columns; :class:`_Curved` when the stretch bows."""
    d = b - a
    major = 0 if abs(d[0]) >= abs(d[1]) else 1
    minor = 1 - major
    out = np.array([d[1], -d[0]])                         # right of a -> b: outward
    sign = 1.0 if out[minor] > 0 else -1.0
    lo, hi = sorted((a[major], b[major]))
    margin = max(2.0, CORNER_SHARE * (hi - lo))
    cols = np.arange(int(np.ceil(lo + margin)), int(np.floor(hi - margin)) + 1)
    if len(cols) < MIN_EDGE_PX // 2:
        return None
    slope0 = d[minor] / d[major]
    # each column's outermost hit near the hull line
    y = np.full(len(cols), np.nan)
    by_col: dict[int, list[int]] = {}
    near = np.abs(ij[:, minor] - (a[minor] + slope0 * (ij[:, major] - a[major]))) < 4.0
    for c, m in zip(ij[near, major].tolist(), ij[near, minor].tolist()):
        by_col.setdefault(int(c), []).append(int(m))
    for n, c in enumerate(cols.tolist()):
        if c in by_col:
            y[n] = max(sign * v for v in by_col[c])
    ok = np.isfinite(y)
    if ok.sum() < MIN_EDGE_PX // 2:
        return None
    x = cols[ok].astype(np.float64)
    yv = y[ok]
    xc = 0.5 * (x[0] + x[-1])
    xs = x - xc
    mean, cov, gaps = _posterior(xs, yv, sign * slope0)
    # a straight edge drops pixels alike along its length; an arc touches its tangent in the
    # middle and leaves it at the ends (by 0.44 of its sagitta, on average, more there)
    third = len(gaps) // 3
    bow = float(np.mean(np.r_[gaps[:third], gaps[-third:]]) - np.mean(gaps[third:-third]))
    if bow > MAX_BOW_PX:
        raise _Curved()
    counted = int((gaps == 0).sum())
    ends_x = np.array([xs[0], xs[-1]])
    ends = np.zeros((2, 2))
    ends[:, major] = ends_x + xc
    # the boundary between hit and miss lies between the outermost hit and the next pixel:
    # the candidates' middle is measured in the hits' rows (+0 at the hit, +1 at the miss)
    ends[:, minor] = sign * mean
    step = np.zeros(2)
    step[minor] = sign
    return ends, cov, int(len(x)), counted, step


def _posterior(xs: np.ndarray, y: np.ndarray, t0: float
               ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Where the edge crosses the first and the last column, and how well that is known.

    A candidate line ``b + t xs`` keeps every column's outermost hit ``y`` inside; in a
    column where it passes ``g`` whole pixels beyond that hit, the ``g`` pixels between were
    dropped (a sensor loses pixels at an edge), each with probability ``q``. The likelihood
    of a line is then ``q ** G (1 - q) ** N`` (G the sum of ``g``, N the columns), over a
    uniform prior of the unknown ``q`` the Beta function ``B(G + 1, N + 1)``; with a flat
    prior over (t, b) the candidates' weighted mean and covariance
    give the ends (:data:`FLOOR_PX` added to each end's sd). Without dropped pixels it is
    Dorst and Smeulders' preimage, every consistent line alike. Returns (2,) mean and (2, 2)
    covariance of the ends (pixels along the columns) and each column's ``g`` at the best
    line.
    """
    span = max(float(xs[-1] - xs[0]), 1.0)
    ts = t0 + np.linspace(-4.0, 4.0, T_STEPS) / span
    low = np.max(y[None, :] - ts[:, None] * xs[None, :], axis=1)          # (T,)
    bs = low[:, None] + np.arange(0.0, B_RANGE, B_STEP)[None, :] + 0.5 * B_STEP   # (T, B)
    gap = np.floor(bs[:, :, None] + (ts[:, None] * xs[None, :] - y[None, :])[:, None, :])
    total = gap.sum(axis=2)                                                 # (T, B)
    # q ** G (1 - q) ** N over a uniform prior of q: the Beta function B(G + 1, N + 1)
    n = len(xs)
    logw = gammaln(total + 1) - gammaln(total + n + 2)
    w = np.exp(logw - logw.max())
    w /= w.sum()
    ends_x = np.array([xs[0], xs[-1]])
    pos = bs[:, :, None] + ts[:, None, None] * ends_x[None, None, :]       # (T, B, 2)
    mean = np.einsum("tb,tbk->k", w, pos)
    dev = pos - mean
    cov = np.einsum("tb,tbk,tbl->kl", w, dev, dev) + (B_STEP ** 2 / 12.0 + FLOOR_PX ** 2) \
        * np.eye(2)
    best = np.unravel_index(int(np.argmin(total)), total.shape)
    return mean, cov, gap[best[0], best[1]]


#: a post edge is the pre edge's when, moved by the alignment found, its direction is within
#: this angle of it, its outward normal the same way, and its middle within MATCH_M of it
MATCH_DEG = 10.0
MATCH_M = 0.01
#: Gauss-Newton steps of :func:`edge_motion`, and its Huber constant (whitened residuals)
EDGE_STEPS = 6
HUBER = 1e9


@dataclass(frozen=True)
class EdgeMotion:
    """What the edges say about the free directions of a flat part's motion.

    Attributes:
        rotation, translation_m: the alignment with its free part taken from the edges.
        cov: (d, d) covariance of the free part (in the coordinates of the ``free`` basis
            given, scaled as there), the edges' uncertainties inflated by their misfit.
        pairs: edges matched between the clouds; chi2: their misfit (sum of squared
            residuals over variances) at the result, with ``2 pairs - d`` degrees of freedom.
    """

    rotation: np.ndarray
    translation_m: np.ndarray
    cov: np.ndarray
    pairs: int
    chi2: float


def edge_motion(pre_edges: list[Edge], post_edges: list[Edge], rotation: np.ndarray,
                translation_m: np.ndarray, center: np.ndarray, scale: np.ndarray,
                free: np.ndarray) -> EdgeMotion | None:
    """Refine an alignment ``p_pre = R p_post + t`` in its ``free`` directions ((6, d)
    orthonormal, coordinates scaled by ``scale``: rotations times the cloud's radius, about
    ``center`` of the post cloud) so that the post edges lie on the pre edges.

    Each matched pair gives two residuals: the moved post edge's ends from the pre edge's
    line, along its outward normal, with the variance of both fits there. None when the
    edges matched do not fix every free direction (fewer than two edges across each other).
    """
    rot, trans = np.asarray(rotation, dtype=np.float64), np.asarray(translation_m, dtype=float)
    d = free.shape[1]
    if d == 0 or not pre_edges or not post_edges:
        return None
    pairs = _match(pre_edges, post_edges, rot, trans)
    if len(pairs) < 2:
        return None
    inv = 1.0 / scale
    cov = np.zeros((d, d))
    chi2 = 0.0
    for step in range(EDGE_STEPS):
        jac, res = _residuals(pre_edges, post_edges, pairs, rot, trans, center)
        jf = (jac * inv) @ free
        # Huber weights once the pose is near (a hole at an edge can make its fit confident
        # and wrong); the first steps are plain least squares from the alignment found
        w = np.ones(len(res)) if step < 2 else np.minimum(1.0, HUBER / np.maximum(
            np.abs(res), 1e-12))
        h = jf.T @ (jf * w[:, None])
        lam = np.linalg.eigvalsh(h)
        if lam[0] <= 1e-9 * max(lam[-1], 1e-300):
            return None
        a = -np.linalg.solve(h, jf.T @ (w * res))
        delta = (free @ a) * inv
        moved_center = rot @ center + trans
        dr = rodrigues(delta[:3])
        rot = dr @ rot
        trans = dr @ (trans - moved_center) + moved_center + delta[3:]
        cov = np.linalg.inv(h)
    _, res = _residuals(pre_edges, post_edges, pairs, rot, trans, center)
    chi2 = float(np.sum(res ** 2))
    dof = len(res) - d
    if dof > 0:
        cov = cov * max(1.0, chi2 / dof)
    return EdgeMotion(rot, trans, cov, len(pairs), chi2)


def _match(pre_edges: list[Edge], post_edges: list[Edge], rot: np.ndarray, trans: np.ndarray
           ) -> list[tuple[int, int]]:
    cos = np.cos(np.radians(MATCH_DEG))
    pairs = []
    for k, e in enumerate(post_edges):
        ends = e.ends @ rot.T + trans
        direction = rot @ e.direction
        normal = rot @ e.normal
        mid = ends.mean(axis=0)
        best, best_d = None, MATCH_M
        for i, p in enumerate(pre_edges):
            if abs(float(direction @ p.direction)) < cos or float(normal @ p.normal) < cos:
                continue
            dist = abs(float((mid - p.ends[0]) @ p.normal))
            along = float((mid - p.ends[0]) @ p.direction)
            if dist < best_d and -0.25 * p.length_m < along < 1.25 * p.length_m:
                best, best_d = i, dist
        if best is not None:
            pairs.append((best, k))
    return pairs


def _residuals(pre_edges: list[Edge], post_edges: list[Edge], pairs: list[tuple[int, int]],
               rot: np.ndarray, trans: np.ndarray, center: np.ndarray
               ) -> tuple[np.ndarray, np.ndarray]:
    """(n, 6) Jacobian (twist about the moved center) and (n,) residuals, both whitened by
    the covariance of the two fits (each pair's two residuals are correlated through them)."""
    moved_center = rot @ center + trans
    jac, res = [], []
    for i, k in pairs:
        p, e = pre_edges[i], post_edges[k]
        ends = e.ends @ rot.T + trans
        f = (ends - p.ends[0]) @ p.direction / p.length_m
        a = np.column_stack([1 - f, f])                # pre line's error at the post ends
        cov = e.cov_m2 + a @ p.cov_m2 @ a.T
        chol = np.linalg.cholesky(cov)
        r = (ends - p.ends[0]) @ p.normal
        j = np.column_stack([np.cross(ends - moved_center, p.normal),
                             np.tile(p.normal, (2, 1))])
        res.append(np.linalg.solve(chol, r))
        jac.append(np.linalg.solve(chol, j))
    return np.concatenate(jac), np.concatenate(res)
