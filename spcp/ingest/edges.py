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
rigid alignment (a plate's spin about its normal and its in-plane position): a Gauss-Newton
fit of the edges' Gaussian summaries (their ends' means and covariances) gives a start, and
the result is the posterior mean of the motion under the pixels' own likelihoods
(:func:`_exact_motion`: each matched pair's pre candidates carried onto the post cloud and
weighed by its pixels, a cross-correlation on a grid of lines 0.005 pixels fine, the pairs'
product evaluated on a grid of motions). A preimage is a polygon of lines, flat inside and
sharp at its sides, long and thin for an edge within a degree of the pixel rows; its mean
and covariance lose the sides, and the summaries' fit of four such edges can land where
none of them allows. :mod:`spcp.ingest.registration` asks it once the surface has seen a
flat part move.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy.ndimage import map_coordinates
from scipy.signal import fftconvolve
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
class EdgePixels:
    """The pixels an edge was fitted on, so that any line can be weighed against them
    (:func:`_line_loglik`): a line ``minor = sign * (b + t * (major - xc))`` on the pixel
    grid, ``y`` each column's outermost hit (times ``sign``) at ``xs = major - xc``.

    Attributes:
        pitch, offset: the cloud's :class:`Lattice` (ray = offset + index * pitch).
        major: the pixel axis the columns run along (0 or 1); sign: +1 when the part lies
            towards smaller ``minor``.
        xc: the columns' middle; xs, y: (n,) the columns and their outermost hits.
        slope0: the hull stretch's slope (in ``sign`` units).
        plane_point, plane_normal: the cloud's plane.
    """

    pitch: np.ndarray
    offset: np.ndarray
    major: int
    sign: float
    xc: float
    xs: np.ndarray
    y: np.ndarray
    slope0: float
    plane_point: np.ndarray
    plane_normal: np.ndarray

    @property
    def span(self) -> float:
        return max(float(self.xs[-1] - self.xs[0]), 1.0)

    def line_params(self, p0: np.ndarray, p1: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """(t, b) of the lines through 3-D points ``p0``, ``p1`` ((K, 3) each, camera frame)
        as this edge's pixels see them."""
        q0 = (p0[:, :2] / p0[:, 2:3] - self.offset) / self.pitch
        q1 = (p1[:, :2] / p1[:, 2:3] - self.offset) / self.pitch
        mj, mn = self.major, 1 - self.major
        slope = (q1[:, mn] - q0[:, mn]) / (q1[:, mj] - q0[:, mj])
        at_xc = q0[:, mn] + slope * (self.xc - q0[:, mj])
        return self.sign * slope, self.sign * at_xc

    def line_points(self, t: np.ndarray, b: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """The lines (t, b) on the cloud's plane: their points at the first and the last
        column, (K, 3) each."""
        out = []
        for x in (float(self.xs[0]), float(self.xs[-1])):
            idx = np.zeros((len(t), 2))
            idx[:, self.major] = x + self.xc
            idx[:, 1 - self.major] = self.sign * (b + t * x)
            ray = np.column_stack([self.offset + idx * self.pitch, np.ones(len(t))])
            out.append(ray * float(self.plane_point @ self.plane_normal)
                       / (ray @ self.plane_normal)[:, None])
        return out[0], out[1]


@dataclass(frozen=True)
class Edge:
    """One straight edge of a flat cloud, in the camera frame.

    Attributes:
        ends: (2, 3) the edge's ends (the part of it used), on the cloud's plane, m.
        normal: (3,) unit, in the plane, pointing out of the part.
        cov_m2: (2, 2) covariance of the ends' positions along ``normal``, m^2.
        columns: pixel columns the edge was fitted on; counted: those whose next pixel was
            outside (the others' outermost pixel was missing).
        pixels: what it was fitted on (:func:`edge_motion` weighs lines against them).
    """

    ends: np.ndarray
    normal: np.ndarray
    cov_m2: np.ndarray
    columns: int
    counted: int
    pixels: EdgePixels | None = None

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
        ends_px, cov_px, columns, counted, step_px, px = e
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
        major, sign, xc, xs, yv, slope = px
        pixels = EdgePixels(lat.pitch, lat.offset, major, sign, xc, xs, yv, slope, centroid,
                            plane_n)
        edges.append(Edge(ends, normal, cov_px * np.outer(c, c), columns, counted, pixels))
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
    at the best line, the outward step of one pixel along the columns, and the columns'
    data (:class:`EdgePixels`' major, sign, xc, xs, y, slope0). None when too few columns;
    :class:`_Curved` when the stretch bows."""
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
    return ends, cov, int(len(x)), counted, step, (major, sign, xc, xs, yv, sign * slope0)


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
    ts, bs = _candidates(xs, y, t0)
    logw, total = _line_loglik(xs, y, ts, bs)
    w = np.exp(logw - logw.max())
    w /= w.sum()
    ends_x = np.array([xs[0], xs[-1]])
    pos = bs[:, :, None] + ts[:, None, None] * ends_x[None, None, :]       # (T, B, 2)
    mean = np.einsum("tb,tbk->k", w, pos)
    dev = pos - mean
    cov = np.einsum("tb,tbk,tbl->kl", w, dev, dev) + (B_STEP ** 2 / 12.0 + FLOOR_PX ** 2) \
        * np.eye(2)
    best = np.unravel_index(int(np.argmin(total)), total.shape)
    return mean, cov, np.floor(bs[best] + ts[best[0]] * xs - y)


def _candidates(xs: np.ndarray, y: np.ndarray, t0: float, t_steps: int = T_STEPS,
                b_step: float = B_STEP) -> tuple[np.ndarray, np.ndarray]:
    """The candidate lines' slopes (T,) and offsets (T, B): every column's outermost hit
    inside, up to :data:`B_RANGE` pixels beyond the outermost of them."""
    span = max(float(xs[-1] - xs[0]), 1.0)
    ts = t0 + np.linspace(-4.0, 4.0, t_steps) / span
    low = np.max(y[None, :] - ts[:, None] * xs[None, :], axis=1)          # (T,)
    bs = low[:, None] + np.arange(0.0, B_RANGE, b_step)[None, :] + 0.5 * b_step   # (T, B)
    return ts, bs


def _line_loglik(xs: np.ndarray, y: np.ndarray, ts: np.ndarray, bs: np.ndarray
                 ) -> tuple[np.ndarray, np.ndarray]:
    """Log-likelihood of the lines ``b + t xs`` (slopes ``ts`` (T,), offsets ``bs`` (T, B)
    per slope) given the columns' outermost hits ``y`` (see :func:`_posterior`): -inf where
    a hit lies outside, else ``log B(G + 1, N + 1)``, G the pixels dropped between the hits
    and the line (also returned, (T, B)). G is counted as ``sum over m >= 1 of the columns
    with y - t xs <= b - m``, by sorted search, not column by column."""
    ts = np.asarray(ts, dtype=np.float64)
    bs = np.asarray(bs, dtype=np.float64)
    n = len(xs)
    r = np.sort(y[None, :] - ts[:, None] * xs[None, :], axis=1)          # (T, n)
    inside = bs >= r[:, -1:]
    # every row's values in its own band of the line, so that one search serves all rows
    big = 2.0 * (float(np.abs(r).max()) + float(np.abs(bs).max())) + 16.0
    rows = np.arange(len(ts), dtype=np.float64)[:, None] * big
    flat = (r + rows).ravel()
    base = np.arange(len(ts))[:, None] * n
    total = np.zeros(bs.shape)
    m_max = int(np.ceil(float(np.max(bs - r[:, :1])))) if bs.size else 0
    for m in range(1, max(m_max, 0) + 1):
        total += np.searchsorted(flat, (bs - m + rows).ravel(), side="right"
                                 ).reshape(bs.shape) - base
    total = np.where(inside, total, 0.0)
    # q ** G (1 - q) ** N over a uniform prior of q: the Beta function B(G + 1, N + 1)
    logw = np.where(inside, gammaln(total + 1) - gammaln(total + n + 2), -np.inf)
    return logw, total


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
                free: np.ndarray, exact: bool = True) -> EdgeMotion | None:
    """Refine an alignment ``p_pre = R p_post + t`` in its ``free`` directions ((6, d)
    orthonormal, coordinates scaled by ``scale``: rotations times the cloud's radius, about
    ``center`` of the post cloud) so that the post edges lie on the pre edges.

    Each matched pair gives two residuals: the moved post edge's ends from the pre edge's
    line, along its outward normal, with the variance of both fits there; their Gauss-Newton
    fit is the start. With ``exact`` (the default) the result is then the posterior mean
    of the edges' pixel likelihoods themselves (:func:`_exact_motion`), where every edge
    carries its pixels. None when the edges matched do not fix every free direction (fewer
    than two edges across each other).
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
        rot, trans = _moved(rot, trans, center, free, inv, a)
        cov = np.linalg.inv(h)
    _, res = _residuals(pre_edges, post_edges, pairs, rot, trans, center)
    chi2 = float(np.sum(res ** 2))
    dof = len(res) - d
    if dof > 0:
        cov = cov * max(1.0, chi2 / dof)
    if exact:
        found = _exact_motion(pre_edges, post_edges, pairs, rot, trans, center, free, inv,
                              cov)
        if found is not None:
            rot, trans, cov = found
            _, res = _residuals(pre_edges, post_edges, pairs, rot, trans, center)
            chi2 = float(np.sum(res ** 2))
    return EdgeMotion(rot, trans, cov, len(pairs), chi2)


def _moved(rot: np.ndarray, trans: np.ndarray, center: np.ndarray, free: np.ndarray,
           inv: np.ndarray, a: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """The alignment moved by ``a`` in the ``free`` directions (scaled by ``1 / inv``; the
    rotation about ``center`` of the post cloud where the alignment puts it)."""
    delta = (free @ a) * inv
    moved_center = rot @ center + trans
    dr = rodrigues(delta[:3])
    return dr @ rot, dr @ (trans - moved_center) + moved_center + delta[3:]


#: the pre edge's candidate lines kept for :func:`_pair_table`: within this much of the best
#: log-likelihood
KEEP_LOG = 12.0
#: :func:`_pair_table`'s grid of lines: offsets in steps of PAIR_STEP pixels, slopes that
#: move the edge's ends by PAIR_STEP
PAIR_STEP = 0.005
#: a pair's likelihood is floored at this share of its best (an edge that no motion fits,
#: a part's notch or a mismatch, then weighs alike everywhere instead of vetoing the rest)
LIK_FLOOR = 1e-12
#: :func:`_exact_motion`: grid points per free direction, passes, half-width in sd
GRID_POINTS = 21
GRID_PASSES = 5
GRID_SD = 5.0


@dataclass(frozen=True)
class _PairTable:
    """One matched pair's likelihood of the post edge's line shifted by (slope, offset)
    cells from where the alignment found puts the pre edge's candidates, and how a motion
    ``a`` in the free directions shifts it: ``cells = jac @ a``."""

    loglik: np.ndarray      # (T, B) cells of shift, log LIK_FLOOR at least
    jac: np.ndarray         # (2, d) cells per unit of a
    zero: np.ndarray        # (2,) the index of no shift


def _support(px: EdgePixels) -> tuple[float, float, float]:
    """The lines an edge's pixels leave likely (within :data:`KEEP_LOG` of the best, on
    :func:`_posterior`'s grid, a step wider): slopes from, to, and offsets up to how far
    beyond the outermost hits (pixels)."""
    ts, bs = _candidates(px.xs, px.y, px.slope0)
    lw, _ = _line_loglik(px.xs, px.y, ts, bs)
    sel = lw > lw.max() - KEEP_LOG
    ti = np.flatnonzero(sel.any(axis=1))
    bi = np.flatnonzero(sel.any(axis=0))
    return (float(ts[max(ti[0] - 1, 0)]), float(ts[min(ti[-1] + 1, len(ts) - 1)]),
            float((bi[-1] + 2) * B_STEP))


def _fine(px: EdgePixels, dt: float, db: float, lo: float, hi: float, beyond: float
          ) -> tuple[np.ndarray, np.ndarray]:
    """Slopes (T,) from ``lo`` to ``hi`` in steps of ``dt`` and, per slope, offsets (T, B)
    from the outermost hits to ``beyond`` them in steps of ``db``."""
    ts = np.arange(lo, hi + 0.5 * dt, dt)
    low = np.max(px.y[None, :] - ts[:, None] * px.xs[None, :], axis=1)
    return ts, low[:, None] + np.arange(0.0, beyond, db)[None, :] + 0.5 * db


def _pair_table(p: EdgePixels, e: EdgePixels, rot: np.ndarray, trans: np.ndarray,
                center: np.ndarray, free: np.ndarray, inv: np.ndarray) -> _PairTable | None:
    """The pair's likelihood as a function of the post line's shift: the pre edge's
    candidate lines (weighed by its pixels), moved onto the post cloud by the alignment
    ``p_pre = R p_post + t``, and weighed there by the post edge's pixels, summed over the
    candidates: a cross-correlation of the two on the post edge's grid of lines (cells of
    :data:`PAIR_STEP` pixels: a preimage after a few steps is a few hundredths wide)."""
    db = PAIR_STEP
    lo, hi, beyond = _support(p)
    t_pre, b_pre = _fine(p, 2.0 * db / p.span, db, lo, hi, beyond)
    lw, _ = _line_loglik(p.xs, p.y, t_pre, b_pre)
    keep = lw > lw.max() - KEEP_LOG
    t_pre = np.broadcast_to(t_pre[:, None], b_pre.shape)[keep]
    b_pre = b_pre[keep]
    w = np.exp(lw[keep] - lw.max())

    def on_post(rot_, trans_, t, b):
        p0, p1 = p.line_points(t, b)
        return e.line_params((p0 - trans_) @ rot_, (p1 - trans_) @ rot_)

    tq, bq = on_post(rot, trans, t_pre, b_pre)
    if not (np.isfinite(tq).all() and np.isfinite(bq).all()):
        return None
    dt = 2.0 * db / e.span
    # the pre candidates on the post grid of cells (absolute indices: cell k is
    # [k, k + 1) * step)
    it, ib = np.floor(tq / dt).astype(np.int64), np.floor(bq / db).astype(np.int64)
    i0 = np.array([it.min(), ib.min()])
    hist = np.zeros((int(it.max() - i0[0]) + 1, int(ib.max() - i0[1]) + 1))
    np.add.at(hist, (it - i0[0], ib - i0[1]), w)
    # the post edge's likely lines on the same cells
    lo_q, hi_q, beyond_q = _support(e)
    t_cells = np.arange(int(np.floor(lo_q / dt)), int(np.ceil(hi_q / dt)) + 1)
    tg = (t_cells + 0.5) * dt
    low = np.max(e.y[None, :] - tg[:, None] * e.xs[None, :], axis=1)
    b_cells = np.arange(int(np.floor(low.min() / db)),
                        int(np.ceil((low.max() + beyond_q) / db)) + 1)
    bg = np.broadcast_to((b_cells + 0.5) * db, (len(tg), len(b_cells)))
    post, _ = _line_loglik(e.xs, e.y, tg, bg)
    if not np.isfinite(post).any():
        return None
    post = np.exp(post - post[np.isfinite(post)].max())
    corr = fftconvolve(post, hist[::-1, ::-1], mode="full")
    top = float(corr.max())
    if not top > 0:
        return None
    loglik = np.log(np.maximum(corr / top, LIK_FLOOR))
    # index of shift 0 (cells): out[k] = sum_i hist[i] post[i + k - (n_hist - 1)]
    zero = np.array(hist.shape, dtype=np.float64) - 1.0 + i0 - np.array([t_cells[0],
                                                                           b_cells[0]])
    # the shift a unit motion in each free direction gives, at the candidates' mean line
    tm, bm = np.array([np.average(t_pre, weights=w)]), np.array([np.average(b_pre, weights=w)])
    t0, b0 = on_post(rot, trans, tm, bm)
    eps = 1e-6
    jac = np.zeros((2, free.shape[1]))
    for j in range(free.shape[1]):
        step = np.zeros(free.shape[1])
        step[j] = eps
        r1, tr1 = _moved(rot, trans, center, free, inv, step)
        t1, b1 = on_post(r1, tr1, tm, bm)
        jac[:, j] = [float(t1[0] - t0[0]) / dt / eps, float(b1[0] - b0[0]) / db / eps]
    return _PairTable(loglik, jac, zero)


def _exact_motion(pre_edges: list[Edge], post_edges: list[Edge],
                  pairs: list[tuple[int, int]], rot: np.ndarray, trans: np.ndarray,
                  center: np.ndarray, free: np.ndarray, inv: np.ndarray, cov0: np.ndarray
                  ) -> tuple[np.ndarray, np.ndarray, np.ndarray] | None:
    """The free part of the motion from the edges' pixels themselves rather than their
    Gaussian summaries: the posterior of the motion ``a`` (flat prior) is the product of
    the pairs' likelihoods (:func:`_pair_table`), evaluated on a grid around the Gaussian
    fit's result (``cov0`` its covariance) and narrowed onto the posterior's mass in a few
    passes; its mean and covariance. A preimage is a polygon of lines, flat inside and
    sharp at its sides, and an edge within a degree of the pixel rows has a long thin one:
    its mean and covariance lose the sides, and the Gaussian fit of several such edges can
    land where none of them can be (0.17 deg off on a booth plate whose exact posterior
    is 0.035 deg off). None when an edge lacks its pixels or no pair fits anywhere."""
    tables = []
    for i, k in pairs:
        pp, pq = pre_edges[i].pixels, post_edges[k].pixels
        if pp is None or pq is None:
            return None
        tab = _pair_table(pp, pq, rot, trans, center, free, inv)
        if tab is None:
            return None
        tables.append(tab)
    d = free.shape[1]
    lam, vec = np.linalg.eigh(0.5 * (cov0 + cov0.T))
    half = GRID_SD * np.sqrt(np.maximum(lam, 1e-30))
    mid = np.zeros(d)
    g = np.linspace(-1.0, 1.0, GRID_POINTS)
    mesh = np.stack(np.meshgrid(*([g] * d), indexing="ij"), axis=-1).reshape(-1, d)
    edge_of_grid = (np.abs(mesh) == 1.0).any(axis=1)
    mean, cov = np.zeros(d), np.asarray(cov0, dtype=np.float64)
    for _ in range(GRID_PASSES):
        pts = mid + (mesh * half) @ vec.T                      # (M, d)
        logp = np.zeros(len(pts))
        for tab in tables:
            cells = pts @ tab.jac.T + tab.zero                   # (M, 2)
            logp += map_coordinates(tab.loglik, cells.T, order=1, mode="constant",
                                    cval=float(np.log(LIK_FLOOR)))
        if not (logp.max() > len(tables) * np.log(LIK_FLOOR) + 1.0):
            return None                                          # every point at the floor
        w = np.exp(logp - logp.max())
        w /= w.sum()
        mean = w @ pts
        dev = pts - mean
        cov = (dev * w[:, None]).T @ dev
        if float(w[edge_of_grid].sum()) > 1e-3:
            half = half * 2.0                                    # mass at the border: widen
            continue
        step = 2.0 / (GRID_POINTS - 1) * half.min()
        lam, vec = np.linalg.eigh(cov)
        half = np.maximum(GRID_SD * np.sqrt(np.maximum(lam, 0.0)), 1.25 * step)
        mid = mean
    rot_e, trans_e = _moved(rot, trans, center, free, inv, mean)
    return rot_e, trans_e, cov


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
