"""Film thickness from a gun's poses: the rate of Eq. 5 carried onto any surface, summed over
a trajectory's samples (Eq. 6), with spatial culling.

On any surface point, at distance L from the nozzle, at angle theta off the nozzle axis and
with incidence angle gamma between the point's normal and the ray back to the nozzle, the rate
is the gun's calibration profile (:mod:`spcp.physics.guns`) at ``r = H tan(theta)`` (for the
elliptic gun: where the ray meets the calibration plane) carried along the ray:

    q = q_H(r) * (H / L)^2 * cos(gamma) / cos(theta)^3                          # Eq. 5

(The paper prints cos(theta) / cos(gamma)^3. The two agree on a plate square to the gun, but only
the form above keeps the paint flux per solid angle and so conserves paint on a tilted plate:
the calibration plane's area per solid angle is H^2 / cos^3(theta), the surface's L^2 / cos(gamma).)

:func:`thickness_um` sums ``q_k dt_k`` over trajectory samples (Eq. 6) with spatial culling;
:func:`deposition_rate_um_s` is the plain dense reference of the same formula.
"""
from __future__ import annotations

import math
from typing import Iterable

import numpy as np
from numpy.typing import ArrayLike
from scipy.spatial import cKDTree

from spcp._plumbing.progress import pbar
from spcp.physics.guns import EllipticBetaGun, Gun, pattern_frame
from spcp.physics.trajectory import Samples

_CELL_POINTS = 128          # points per culling cell (bench_deposition: 128 best of 64-256)


_GROUP_CELLS = 16           # cells per group in the first culling pass


_TILE_ELEMENTS = 1 << 15    # (points x samples) per tile: small enough to stay in cache


_PBAR_ELEMENTS = 2e8        # show a progress bar above this much work (a few seconds)


def _as_cloud(points_m: ArrayLike, normals: ArrayLike) -> tuple[np.ndarray, np.ndarray]:
    p = np.asarray(points_m, dtype=float)
    n = np.asarray(normals, dtype=float)
    if p.ndim != 2 or p.shape[1] != 3 or n.shape != p.shape:
        raise ValueError(f"points_m and normals must both be (N, 3), got {p.shape} and {n.shape}")
    length = np.linalg.norm(n, axis=1, keepdims=True)
    if not (np.isfinite(p).all() and np.isfinite(length).all() and (length > 0).all()):
        raise ValueError("points_m and normals must be finite, normals non-zero")
    return p, n / length


def deposition_rate_um_s(gun: Gun, points_m: np.ndarray, normals: np.ndarray,
                         nozzle_m: np.ndarray, axis: np.ndarray) -> np.ndarray:
    """Dense reference: film growth rate of each nozzle pose onto each point (Eq. 5).

    Evaluates every (pose, point) pair literally from L, theta and gamma; use it to check
    :func:`thickness_um` and for small problems only (memory: about a dozen (K, N) float
    arrays).

    Args:
        gun: BetaGun, GaussianGun or EllipticBetaGun.
        points_m: (N, 3) surface points, m.
        normals: (N, 3) unit surface normals.
        nozzle_m: (K, 3) nozzle positions, m.
        axis: (K, 3) unit spray axes.
    Returns:
        (K, N) rates, um/s; 0 outside the cone, behind the nozzle or for points facing away.
    """
    p, nrm = _as_cloud(points_m, normals)
    nozzle = np.asarray(nozzle_m, dtype=float).reshape(-1, 3)
    a = np.asarray(axis, dtype=float).reshape(-1, 3)
    a = a / np.linalg.norm(a, axis=1, keepdims=True)
    # Components of the ray nozzle -> point, (K, N) each.
    dx, dy, dz = (p[None, :, j] - nozzle[:, j, None] for j in range(3))
    dist = np.sqrt(dx * dx + dy * dy + dz * dz)                # L
    safe = np.where(dist > 0, dist, 1.0)
    cos_theta = (dx * a[:, 0, None] + dy * a[:, 1, None] + dz * a[:, 2, None]) / safe
    cos_gamma = -(dx * nrm[:, 0] + dy * nrm[:, 1] + dz * nrm[:, 2]) / safe  # normal vs ray back
    ok = (dist > 0) & (cos_theta > 0) & (cos_gamma > 0)
    ct = np.where(ok, cos_theta, 1.0)
    if isinstance(gun, EllipticBetaGun):
        # Where the ray meets the calibration plane: its in-plane components times H / s.
        e1, e2 = pattern_frame(a, gun.roll_deg)
        h_over_s = gun.height_m / (safe * ct)
        x = (dx * e1[:, 0, None] + dy * e1[:, 1, None] + dz * e1[:, 2, None]) * h_over_s
        y = (dx * e2[:, 0, None] + dy * e2[:, 1, None] + dz * e2[:, 2, None]) * h_over_s
        profile = gun.profile_xy_um_s(x, y)
    else:
        profile = gun.profile_um_s(gun.height_m ** 2 * (1.0 - ct ** 2) / ct ** 2)  # r = H tan
    rate = profile * (gun.height_m / safe) ** 2 * cos_gamma / ct ** 3  # Eq. 5
    return np.where(ok, rate, 0.0)


def _partition(points: np.ndarray, leaf: int) -> tuple[np.ndarray, np.ndarray]:
    """Split points into compact cells of at most ``leaf`` points: the leaves of a kd-tree.

    Returns:
        perm: (N,) point indices, cell after cell; starts: (C + 1,) cell bounds in ``perm``.
    """
    tree = cKDTree(points, leafsize=leaf, balanced_tree=True, compact_nodes=True)
    bounds, stack = [], [tree.tree]
    while stack:                                   # over tree nodes (~2 N / leaf), not points
        node = stack.pop()
        if node.split_dim == -1:
            bounds.append(node.start_idx)
        else:
            stack += [node.greater, node.lesser]
    starts = np.append(np.sort(np.asarray(bounds, dtype=np.int64)), points.shape[0])
    return tree.indices, starts


def _spheres(p: np.ndarray, starts: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Bounding spheres (centre (C, 3), radius (C,)) of consecutive slices of ``p``."""
    count = np.diff(starts)
    centre = np.add.reduceat(p, starts[:-1], axis=0) / count[:, None]
    d2 = ((p - np.repeat(centre, count, axis=0)) ** 2).sum(axis=1)
    return centre, np.sqrt(np.maximum.reduceat(d2, starts[:-1]))


def _cone_hits(centre: np.ndarray, radius: np.ndarray, nozzle: np.ndarray, axis: np.ndarray,
               na: np.ndarray, nn: np.ndarray, tan_half: float) -> np.ndarray:
    """(K, C) True where a sample's cone may meet a cell's bounding sphere (conservative).

    ``na``, ``nn``: (K,) nozzle . axis and nozzle . nozzle.
    """
    cos_a = 1.0 / math.sqrt(1.0 + tan_half ** 2)
    sin_a = tan_half * cos_a
    s = axis @ centre.T - na[:, None]                       # along the axis
    dist2 = (nn[:, None] - 2.0 * (nozzle @ centre.T)) + np.einsum("cj,cj->c", centre, centre)
    dist2 = np.maximum(dist2, 0.0)
    perp = np.sqrt(np.maximum(dist2 - s * s, 0.0))
    # Distance from the sphere centre to the (one-sided, solid) cone, in the axis half-plane.
    beyond_apex = s * cos_a + perp * sin_a <= 0.0
    gap = np.where(beyond_apex, np.sqrt(dist2), np.maximum(perp * cos_a - s * sin_a, 0.0))
    # The margin covers rounding in the expansions above (about 1e-8 m near the apex).
    return np.asarray(gap <= radius[None, :] * (1.0 + 1e-9) + 1e-7)


def _tile_rate(gun: Gun, cell_p: np.ndarray, cell_n: np.ndarray, samp_sl: np.ndarray,
               samp_w: np.ndarray) -> np.ndarray:
    """Eq. 5 for a tile of m samples x B points, without the constant A H^2; (m, B).

    With ray = point - nozzle, s = ray . axis = L cos(theta) and w = -ray . normal =
    L cos(gamma), the factor (H/L)^2 cos(gamma) / cos^3(theta) is H^2 w / s^3 and
    1 + tan^2(theta) = L^2 / s^2. s, L^2 and w come out of small matrix products:
    ``cell_p`` (5, B) rows x, y, z, 1, |p|^2; ``cell_n`` (4, B) rows normal, p . normal;
    ``samp_sl`` (2m, 5) rows (axis, -nozzle . axis, 0) then (-2 nozzle, |nozzle|^2, 1);
    ``samp_w`` (m, 4) rows (nozzle, -1). For an elliptic gun ``samp_sl`` is (3m, 5): the s
    rows, then (e1, -nozzle . e1, 0) H / a and (e2, -nozzle . e2, 0) H / b, which give
    x_ray H / a and y_ray H / b, so that rho^2 = ((x_ray H / a)^2 + (y_ray H / b)^2) / s^2.
    This is the hot loop: tiles stay cache-sized and operations work in place.
    """
    m = samp_w.shape[0]
    sl = samp_sl @ cell_p
    s = sl[:m]
    w = samp_w @ cell_n
    inv = np.zeros_like(s)
    # Behind the nozzle (s <= 0) no paint; the tiny floor only keeps 1/s^3 finite.
    np.divide(1.0, s, out=inv, where=s > 1e-30)
    if isinstance(gun, EllipticBetaGun):
        x, y = sl[m:2 * m], sl[2 * m:]
        x *= inv
        x *= x
        y *= inv
        y *= y
        x += y                                        # rho^2
        rate = gun.shape_of_rho2(x)
    else:
        l2 = sl[m:]
        l2 *= inv
        l2 *= inv                                     # L^2 / s^2
        rate = gun.shape_of_sec2(l2)
    np.maximum(w, 0.0, out=w)                         # facing away: no paint
    w *= inv
    w *= inv
    w *= inv
    rate *= w                                         # Eq. 5 / (A H^2)
    return rate


def _live_samples(samples: Samples, n_pop: int
                  ) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Nozzle positions (K', 3), unit axes (K', 3), residence times (K',) s and population
    index (K',) of the samples that spray (dt > 0), flattened over the population."""
    dt = samples.dt_s.reshape(-1)
    pop = np.repeat(np.arange(n_pop), samples.dt_s.shape[-1])
    keep = dt > 0.0
    nozzle = samples.position_m.reshape(-1, 3)[keep]
    axis = samples.direction.reshape(-1, 3)[keep]
    axis = axis / np.linalg.norm(axis, axis=1, keepdims=True)
    return nozzle, axis, dt[keep], pop[keep]


def _group_samples(p: np.ndarray, g_starts: np.ndarray, nozzle: np.ndarray, axis: np.ndarray,
                   na: np.ndarray, nn: np.ndarray, tan_half: float) -> list[np.ndarray]:
    """Per group of cells (points ``g_starts[g]:g_starts[g + 1]``), the samples whose cone
    meets the group's bounding sphere."""
    g_centre, g_radius = _spheres(p, g_starts)
    n_groups = g_starts.size - 1
    chunk = max(1, _TILE_ELEMENTS // nozzle.shape[0])
    group_samples = []
    for g0 in range(0, n_groups, chunk):
        hit = _cone_hits(g_centre[g0:g0 + chunk], g_radius[g0:g0 + chunk], nozzle, axis, na,
                         nn, tan_half)
        group_samples += [np.flatnonzero(h) for h in hit.T]
    return group_samples


def _cell_thickness(gun: Gun, cell_p: np.ndarray, cell_n: np.ndarray, ks_all: np.ndarray,
                    ray_aug: np.ndarray, w_aug: np.ndarray, dt: np.ndarray,
                    pop: np.ndarray, n_pop: int) -> np.ndarray:
    """(P, n) Eq. 6 sums over the samples ``ks_all`` (ascending) of one cell's n points, in
    tiles, without Eq. 5's constant factor. ``ray_aug``: (J, K, 5), the per-sample row blocks
    of :func:`_tile_rate`'s ``samp_sl``."""
    out = np.zeros((n_pop, cell_p.shape[1]))
    step = max(1, _TILE_ELEMENTS // cell_p.shape[1])
    for j0 in range(0, ks_all.size, step):
        ks = ks_all[j0:j0 + step]
        rate = _tile_rate(gun, cell_p, cell_n, ray_aug[:, ks].reshape(-1, 5), w_aug[ks])
        # Eq. 6: weight by dt and sum within each trajectory of the population.
        pk = pop[ks]
        if pk[0] == pk[-1]:
            out[pk[0]] += dt[ks] @ rate
        else:
            rate *= dt[ks][:, None]
            first = np.flatnonzero(pk[1:] != pk[:-1]) + 1
            first = np.concatenate([[0], first])
            out[pk[first]] += np.add.reduceat(rate, first, axis=0)
    return out


def thickness_um(gun: Gun, points_m: np.ndarray, normals: np.ndarray,
                 samples: Samples) -> np.ndarray:
    """Film thickness sum_k q_k dt_k on each point (Eq. 6), for one or a population of paths.

    The points are split into compact cells; only (sample, cell) pairs whose cone and bounding
    sphere meet are evaluated, for all samples of all trajectories at once, so the cost follows
    the points actually inside each cone. Same formula as :func:`deposition_rate_um_s`, summed.

    Args:
        gun: BetaGun, GaussianGun or EllipticBetaGun.
        points_m: (N, 3) surface points, m.
        normals: (N, 3) unit surface normals (e.g. from ``spcp.ingest.normals.estimate_normals``).
        samples: Samples of one trajectory (K, ...) or stacked (P, K, ...) by
            :func:`spcp.physics.trajectory.stack_samples`.
    Returns:
        (N,) thickness, um, or (P, N) for stacked samples.
    """
    p, nrm = _as_cloud(points_m, normals)
    n_points = p.shape[0]
    n_pop = samples.dt_s.shape[0] if samples.batched else 1
    nozzle, axis, dt, pop = _live_samples(samples, n_pop)
    out = np.zeros((n_pop, n_points))
    if n_points == 0 or dt.size == 0:
        return out if samples.batched else out[0]

    # Centred coordinates keep the dot-product expansions of L^2 and s accurate; points are
    # reordered cell by cell so that each cell is a contiguous slice.
    origin = p.mean(axis=0)
    perm, starts = _partition(p - origin, _CELL_POINTS)
    p, nrm = p[perm] - origin, nrm[perm]
    nozzle = nozzle - origin
    na = np.einsum("kj,kj->k", nozzle, axis)
    nn = np.einsum("kj,kj->k", nozzle, nozzle)
    n_cells = starts.size - 1
    centre, radius = _spheres(p, starts)
    # Two-level culling: groups of neighbouring cells (consecutive kd-tree leaves) first, then
    # the cells of each group against the samples that reached the group.
    g_starts = np.append(starts[:-1:_GROUP_CELLS], n_points)
    group_samples = _group_samples(p, g_starts, nozzle, axis, na, nn, gun.tan_half_angle)
    n_groups = g_starts.size - 1

    ones = np.ones(n_points)
    pts_aug = np.vstack([p.T, ones, np.einsum("ij,ij->i", p, p)])         # (5, N)
    nrm_aug = np.vstack([nrm.T, np.einsum("ij,ij->i", p, nrm)])           # (4, N)
    ones = np.ones(dt.size)
    s_aug = np.c_[axis, -na, np.zeros(dt.size)]                           # (K, 5)
    if isinstance(gun, EllipticBetaGun):
        # In-plane ray components along the pattern's axes, scaled by H / a and H / b.
        ray_aug = [s_aug]
        for e, semi_m in zip(pattern_frame(axis, gun.roll_deg),
                             (gun.radius_m, gun.radius_minor_m)):
            k = gun.height_m / semi_m
            ray_aug.append(np.c_[k * e, -k * np.einsum("kj,kj->k", nozzle, e),
                                 np.zeros(dt.size)])                      # (K, 5)
    else:
        ray_aug = [s_aug, np.c_[-2.0 * nozzle, nn, ones]]                 # (K, 5) each
    ray_stack = np.stack(ray_aug)                     # (J, K, 5): one gather per tile
    w_aug = np.c_[nozzle, -ones]                                          # (K, 4)

    work = sum(float(ks.size) * (g_starts[g + 1] - g_starts[g])
               for g, ks in enumerate(group_samples))                     # an upper bound
    loop: Iterable[int] = range(n_groups)
    if work > _PBAR_ELEMENTS:
        loop = pbar(loop, total=n_groups, desc="thickness", unit="cell group")
    for g in loop:
        ks_group = group_samples[g]
        if ks_group.size == 0:
            continue
        c0, c1 = g * _GROUP_CELLS, min((g + 1) * _GROUP_CELLS, n_cells)
        fine = _cone_hits(centre[c0:c1], radius[c0:c1], nozzle[ks_group], axis[ks_group],
                          na[ks_group], nn[ks_group], gun.tan_half_angle)
        for c in range(c0, c1):
            ks_all = ks_group[fine[:, c - c0]]          # ascending, so pops are sorted too
            if ks_all.size == 0:
                continue
            a, b = starts[c], starts[c + 1]
            out[:, a:b] += _cell_thickness(gun, pts_aug[:, a:b], nrm_aug[:, a:b], ks_all,
                                           ray_stack, w_aug, dt, pop, n_pop)
    out *= gun.rate_um_s * gun.height_m ** 2                # the constants of Eq. 5
    result = np.empty_like(out)
    result[:, perm] = out
    return result if samples.batched else result[0]
