"""The initial spray path by point-cloud slicing, and the control points that reshape it.

The paper (Sec. 4.5, its ref. [26]) starts the optimization from a raster obtained by slicing
the workpiece's cloud with parallel planes. :func:`slice_cloud` cuts the cloud with planes
``spacing_m`` apart, turns each slice into a polyline of surface points and normals, orders the
slices boustrophedon (every other one reversed) and resamples the whole path every few
millimetres (finer where the surface turns). The result, a :class:`Raster`, is a path *on
the surface*: a nozzle pose is that path offset by a height along the local normal, spraying
back along it.

:class:`ControlPath` is the decision-vector view of Eq. 26: K control points, equally spaced in
arc length, carry a height, a speed and a confidence; every other path point gets them by linear
interpolation in arc length, and the gun is on where the interpolated confidence is >= 0.5.
It turns a population ``X`` (P, 3K) into per-segment spray samples in one batched call.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from spcp._plumbing.errors import InputError
from spcp.physics.spacing import point_spacing_m
from spcp.physics.trajectory import Samples, Trajectory

#: The gun is on where the interpolated confidence reaches this (Sec. 4.5).
ON_THRESHOLD = 0.5


@dataclass(frozen=True)
class Raster:
    """A path over a surface, sampled every few millimetres.

    Attributes:
        anchor_m: (M, 3) float, metres, camera frame: points on (or between) surface slices,
            a few millimetres apart (see :func:`slice_cloud`).
        normal: (M, 3) unit outward normals there; the gun sits along +normal and sprays along
            -normal.
        s_m: (M,) float, metres: arc length along the anchors, ``s_m[0] == 0``.
        row: (M,) int: the slice each anchor belongs to (a transition takes the slice it leaves).
    """

    anchor_m: np.ndarray
    normal: np.ndarray
    s_m: np.ndarray
    row: np.ndarray

    @property
    def length_m(self) -> float:
        return float(self.s_m[-1])

    @property
    def n_rows(self) -> int:
        return int(self.row.max()) + 1

    def poses(self, height_m: float | np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Nozzle positions and spray axes at a height above every anchor.

        Args:
            height_m: scalar or (M,) float, metres along the normal.

        Returns:
            position_m (M, 3) and direction (M, 3) unit (= -normal).
        """
        h = np.broadcast_to(np.asarray(height_m, dtype=np.float64), self.s_m.shape)
        return self.anchor_m + h[:, None] * self.normal, -self.normal

    def trajectory(self, height_m: float | np.ndarray, speed_m_s: float | np.ndarray,
                   on: bool | np.ndarray = True) -> Trajectory:
        """A timed :class:`spcp.physics.trajectory.Trajectory` along the raster.

        Args:
            height_m: scalar or (M,) nozzle height above each anchor, metres.
            speed_m_s: scalar or (M,) nozzle speed at each anchor, m/s (> 0); a segment moves at
                the mean of its two ends.
            on: scalar or (M,) gun state from row i to row i + 1.
        """

        pos, direction = self.poses(height_m)
        v = np.broadcast_to(np.asarray(speed_m_s, dtype=np.float64), self.s_m.shape)
        if not np.all(np.isfinite(v)) or np.any(v <= 0):
            raise InputError("speed_m_s", "speeds must be finite and > 0")
        seg = np.linalg.norm(np.diff(pos, axis=0), axis=1)
        dt = seg / (0.5 * (v[1:] + v[:-1]))
        # A zero-length step (coincident nozzle poses) would break strictly increasing time.
        dt = np.maximum(dt, 1e-9)
        t = np.concatenate([[0.0], np.cumsum(dt)])
        on_arr = np.broadcast_to(np.asarray(on, dtype=bool), self.s_m.shape).copy()
        return Trajectory.from_axis(t, pos, direction, on_arr)


def _smooth(normals: np.ndarray, half: int) -> np.ndarray:
    """Moving average of unit normals over 2 * half + 1 neighbours along a polyline.

    Estimated normals of a sensed cloud are noisy from bin to bin; the spray only sees them
    averaged over its footprint, and the nozzle offset (height x normal) would turn that
    noise into a jittering path.
    """
    if len(normals) < 3:
        return normals
    k = np.ones(2 * half + 1)
    padded = np.pad(normals, ((half, half), (0, 0)), mode="edge")
    out = np.stack([np.convolve(padded[:, i], k, mode="valid") for i in range(3)], axis=1)
    return np.asarray(out / np.maximum(np.linalg.norm(out, axis=1, keepdims=True), 1e-12))


def _resample(poly: np.ndarray, nrm: np.ndarray, row: np.ndarray, step_m: float,
              lever_m: float = 0.0
              ) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Resample a polyline (and its normals, rows) every ``step_m`` of |da| + lever |dn|.

    With a lever the steps shrink where the normal turns, so that a nozzle ``lever_m`` above
    the surface also moves at most about ``step_m`` from one anchor to the next.
    """
    da = np.linalg.norm(np.diff(poly, axis=0), axis=1)
    dn = np.linalg.norm(np.diff(nrm, axis=0), axis=1)
    m = np.concatenate([[0.0], np.cumsum(da + lever_m * dn)])
    keep = np.concatenate([[True], np.diff(m) > 1e-12])
    poly, nrm, row, m = poly[keep], nrm[keep], row[keep], m[keep]
    n_out = max(2, int(np.ceil(m[-1] / step_m)) + 1)
    m_new = np.linspace(0.0, m[-1], n_out)
    anchor = np.stack([np.interp(m_new, m, poly[:, i]) for i in range(3)], axis=1)
    normal = np.stack([np.interp(m_new, m, nrm[:, i]) for i in range(3)], axis=1)
    normal /= np.maximum(np.linalg.norm(normal, axis=1, keepdims=True), 1e-12)
    # A transition takes the row it leaves: the last source vertex at or before m_new.
    idx = np.clip(np.searchsorted(m, m_new, side="right") - 1, 0, len(m) - 1)
    s_new = np.concatenate([[0.0], np.cumsum(np.linalg.norm(np.diff(anchor, axis=0), axis=1))])
    return anchor, normal, s_new, row[idx]


def slice_cloud(points_m: np.ndarray, normals: np.ndarray, *, spacing_m: float,
                step_m: float = 2e-3, sweep: np.ndarray | None = None,
                bin_m: float | None = None, overrun_m: float = 0.0,
                lever_m: float = 0.0) -> Raster:
    """Slice a surface cloud with parallel planes into a boustrophedon raster (ref. [26]).

    The sweep direction (along each slice) defaults to the cloud's longest principal axis; the
    slicing planes are perpendicular to the second one, ``spacing_m`` apart and centred on the
    cloud, so every point lies within ``spacing_m / 2`` of a slice plane. Each slice is the
    band of points within ``spacing_m / 2`` of its plane, binned along the sweep (bins of
    ``bin_m``); a bin's anchor is its points' mean projected onto the plane, its normal their
    mean normal, smoothed along the slice over half a pitch. Slices alternate direction and
    are joined by straight transitions. The path is resampled every ``step_m`` of surface arc
    length, or, with a ``lever_m``, of
    ``|d anchor| + lever_m |d normal|`` (finer where the surface turns, so that a nozzle
    that far off the surface moves about ``step_m`` per anchor too).

    Args:
        points_m: (N, 3) float, metres, camera frame.
        normals: (N, 3) unit outward normals (toward the gun).
        spacing_m: distance between slice planes (the raster pitch), metres, > 0.
        step_m: arc-length spacing of the returned anchors, metres, > 0.
        sweep: (3,) optional direction of travel along the first slice.
        bin_m: bin length along a slice, metres; default max(step_m, 3 x point spacing).
        overrun_m: extend each slice beyond the cloud's edge by this much, metres (>= 0), so
            the spray starts and stops off the part.
        lever_m: nozzle distance the spacing accounts for, metres (>= 0; typically the
            largest height).

    Returns:
        The :class:`Raster`.

    Raises:
        InputError: an empty or non-finite cloud, mismatched normals or bad spacing.
    """
    pts, nrm = _slicing_inputs(points_m, normals, spacing_m, step_m, overrun_m, lever_m)
    centre, u, w = _slicing_axes(pts, sweep)
    if bin_m is None:
        bin_m = max(step_m, 3.0 * point_spacing_m(pts))

    pu, pw = (pts - centre) @ u, (pts - centre) @ w
    w_lo, w_hi = pw.min(), pw.max()
    n_slices = max(1, int(np.ceil((w_hi - w_lo) / spacing_m)))
    w_planes = 0.5 * (w_lo + w_hi) + (np.arange(n_slices) - 0.5 * (n_slices - 1)) * spacing_m

    polys: list[np.ndarray] = []
    nrms: list[np.ndarray] = []
    rows: list[np.ndarray] = []
    for wp in w_planes:  # a loop over slices (a handful), not points
        band = np.abs(pw - wp) <= 0.5 * spacing_m + 1e-12
        if band.sum() < 2:
            continue
        mean_p, mean_n = _slice_polyline(pts[band], nrm[band], pu[band], wp, centre, w,
                                         spacing_m, bin_m, overrun_m)
        if len(polys) % 2 == 1:  # boustrophedon
            mean_p, mean_n = mean_p[::-1], mean_n[::-1]
        polys.append(mean_p)
        nrms.append(mean_n)
        rows.append(np.full(len(mean_p), len(polys) - 1))
    if not polys:
        raise InputError("points_m", "no slice of the cloud has enough points")
    anchor, normal, s, row = _resample(np.vstack(polys), np.vstack(nrms), np.concatenate(rows),
                                       step_m, lever_m)
    return Raster(anchor, normal, s, row.astype(np.int64))


def _slicing_inputs(points_m: np.ndarray, normals: np.ndarray, spacing_m: float, step_m: float,
                    overrun_m: float, lever_m: float) -> tuple[np.ndarray, np.ndarray]:
    """The cloud and its normals as float64 arrays; InputError for what slicing cannot use."""
    pts = np.asarray(points_m, dtype=np.float64)
    nrm = np.asarray(normals, dtype=np.float64)
    if pts.ndim != 2 or pts.shape[1] != 3 or len(pts) < 3:
        raise InputError("points_m", f"need an (N, 3) cloud of at least 3 points, got {pts.shape}")
    if nrm.shape != pts.shape:
        raise InputError("normals", f"shape {nrm.shape} does not match points {pts.shape}")
    if not (np.all(np.isfinite(pts)) and np.all(np.isfinite(nrm))):
        raise InputError("points_m", "cloud has non-finite points or normals")
    for name, val in (("spacing_m", spacing_m), ("step_m", step_m)):
        if not (np.isfinite(val) and val > 0):
            raise InputError(name, f"must be > 0, got {val}")
    for name, val in (("overrun_m", overrun_m), ("lever_m", lever_m)):
        if not (np.isfinite(val) and val >= 0):
            raise InputError(name, f"must be >= 0, got {val}")
    return pts, nrm


def _slicing_axes(pts: np.ndarray, sweep: np.ndarray | None
                  ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The cloud's centre, the sweep direction u and the slicing-plane normal w (unit)."""
    centre = pts.mean(axis=0)
    _, _, vt = np.linalg.svd(pts - centre, full_matrices=False)
    u, w = vt[0], vt[1]
    if sweep is not None:
        sw = np.asarray(sweep, dtype=np.float64).reshape(3)
        sw = sw - np.dot(sw, vt[2]) * vt[2]  # keep the sweep in the cloud's plane
        if np.linalg.norm(sw) < 1e-9:
            raise InputError("sweep", "sweep direction is along the cloud's normal")
        u = sw / np.linalg.norm(sw)
        w = np.cross(vt[2], u)
    elif u[np.argmax(np.abs(u))] < 0:  # a fixed sign: the same cloud gives the same raster
        u = -u
    return centre, u, w


def _slice_polyline(pts: np.ndarray, nrm: np.ndarray, pu: np.ndarray, wp: float,
                    centre: np.ndarray, w: np.ndarray, spacing_m: float, bin_m: float,
                    overrun_m: float) -> tuple[np.ndarray, np.ndarray]:
    """One slice's anchors and normals: its band of points binned along the sweep (bin means
    projected onto the plane at ``wp``, mean normals smoothed over half a pitch), extended by
    ``overrun_m`` at both ends."""
    b = np.floor((pu - pu.min()) / bin_m).astype(np.int64)
    nb = int(b.max()) + 1
    cnt = np.bincount(b, minlength=nb).astype(np.float64)
    ok = cnt > 0
    mean_p: np.ndarray = np.stack([np.bincount(b, pts[:, j], nb) for j in range(3)], 1)[ok]
    mean_n: np.ndarray = np.stack([np.bincount(b, nrm[:, j], nb) for j in range(3)], 1)[ok]
    mean_p /= cnt[ok, None]
    mean_p += ((wp - (mean_p - centre) @ w))[:, None] * w  # onto the slice plane
    mean_n /= np.maximum(np.linalg.norm(mean_n, axis=1, keepdims=True), 1e-12)
    mean_n = _smooth(mean_n, max(1, int(round(0.5 * spacing_m / bin_m))))
    if overrun_m > 0 and len(mean_p) >= 2:
        t0 = mean_p[0] - mean_p[1]
        t1 = mean_p[-1] - mean_p[-2]
        mean_p = np.vstack([mean_p[0] + overrun_m * t0 / np.linalg.norm(t0), mean_p,
                            mean_p[-1] + overrun_m * t1 / np.linalg.norm(t1)])
        mean_n = np.vstack([mean_n[:1], mean_n, mean_n[-1:]])
    return mean_p, mean_n


def hat_weights(s_m: np.ndarray, knots_m: np.ndarray) -> np.ndarray:
    """Linear-interpolation weights of values at ``knots_m`` onto positions ``s_m``.

    Args:
        s_m: (M,) positions; knots_m: (K,) increasing knot positions covering them.

    Returns:
        (M, K) float64 with rows summing to 1: ``values_at_s = W @ values_at_knots``.
    """
    s = np.clip(np.asarray(s_m, dtype=np.float64), knots_m[0], knots_m[-1])
    k = len(knots_m)
    j = np.clip(np.searchsorted(knots_m, s, side="right") - 1, 0, k - 2)
    frac = (s - knots_m[j]) / (knots_m[j + 1] - knots_m[j])
    W = np.zeros((len(s), k))
    rows = np.arange(len(s))
    W[rows, j] = 1.0 - frac
    W[rows, j + 1] += frac
    return W


@dataclass(frozen=True)
class PathSamples:
    """The spray samples of a population of control vectors, one per raster segment (Eq. 4).

    Segment i (anchors i and i + 1) is one sample at the segment's mid-anchor, at the mean
    height of its ends, for the time the nozzle takes to cross it.

    Attributes:
        height_m: (P, M-1) nozzle height of each sample, metres.
        dt_s: (P, M-1) residence time, s; 0 where the gun is off.
        on: (P, M-1) bool gun state.
        move_s: (P, M-1) time the nozzle takes to cross each segment, s, gun on or off.
    """

    height_m: np.ndarray
    dt_s: np.ndarray
    on: np.ndarray
    move_s: np.ndarray

    @property
    def spray_time_s(self) -> np.ndarray:
        """(P,) gun-on time, s (reported beside f2)."""
        return np.asarray(self.dt_s.sum(axis=1))

    @property
    def path_time_s(self) -> np.ndarray:
        """(P,) the whole path's time, s, gun-off moves included: f2 of Eq. 26 (its sum over
        every dt_k). 0 for an individual whose gun never opens: that pass is not run."""
        return np.asarray(np.where(self.on.any(axis=1), self.move_s.sum(axis=1), 0.0))


class ControlPath:
    """Eq. 26's decision vector on a raster: ``x = [H_1..H_K, v_1..v_K, conf_1..conf_K]``.

    Args:
        raster: the surface path.
        n_control: K >= 2 control points, equally spaced in arc length (first and last at the
            ends of the path).
    """

    def __init__(self, raster: Raster, n_control: int):
        if int(n_control) < 2:
            raise InputError("control_points", f"need at least 2 control points, got {n_control}")
        if len(raster.s_m) < 2:
            raise InputError("raster", "the path has fewer than 2 points")
        self.raster = raster
        self.n_control = int(n_control)
        self.knots_m = np.linspace(0.0, raster.length_m, self.n_control)
        self.weights = hat_weights(raster.s_m, self.knots_m)  # (M, K)
        a = raster.anchor_m
        n = raster.normal
        mid_n = n[1:] + n[:-1]
        #: (M-1, 3) sample anchors and unit normals: segment mid-points
        self.sample_anchor_m = 0.5 * (a[1:] + a[:-1])
        self.sample_normal = mid_n / np.maximum(np.linalg.norm(mid_n, axis=1, keepdims=True),
                                                1e-12)

    @property
    def n_var(self) -> int:
        return 3 * self.n_control

    @property
    def n_samples(self) -> int:
        return len(self.raster.s_m) - 1

    def split(self, X: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(P, 3K) or (3K,) -> heights (P, K) m, speeds (P, K) m/s, confidences (P, K)."""
        X = np.atleast_2d(np.asarray(X, dtype=np.float64))
        if X.shape[1] != self.n_var:
            raise ValueError(f"expected {self.n_var} variables per individual, got {X.shape[1]}")
        k = self.n_control
        return X[:, :k], X[:, k:2 * k], X[:, 2 * k:]

    def pack(self, height_m: float | np.ndarray, speed_m_s: float | np.ndarray,
             confidence: float | np.ndarray) -> np.ndarray:
        """Scalars or (K,) arrays -> the (3K,) decision vector."""
        k = self.n_control
        return np.concatenate([np.broadcast_to(np.asarray(a, dtype=np.float64), (k,))
                               for a in (height_m, speed_m_s, confidence)])

    def at_anchors(self, X: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Interpolated heights, speeds (P, M) and gun states (P, M) bool at every anchor."""
        H, v, c = self.split(X)
        W = self.weights.T
        return H @ W, v @ W, (c @ W) >= ON_THRESHOLD

    def samples(self, X: np.ndarray) -> PathSamples:
        """Per-segment spray samples of a population, all individuals in one batched call.

        Args:
            X: (P, 3K) decision vectors (or one (3K,)).
        """
        H, v, on = self.at_anchors(X)
        n = self.raster.normal
        a = self.raster.anchor_m
        # nozzle displacement across each segment: d(a + H n) for every individual
        d = (a[1:] - a[:-1])[None] + H[:, 1:, None] * n[None, 1:] - H[:, :-1, None] * n[None, :-1]
        seg_m = np.linalg.norm(d, axis=2)
        dt = seg_m / (0.5 * (v[:, 1:] + v[:, :-1]))
        on_seg = on[:, :-1]  # Trajectory.on: the state from row i to row i + 1
        return PathSamples(0.5 * (H[:, 1:] + H[:, :-1]), np.where(on_seg, dt, 0.0), on_seg, dt)

    def sample_poses(self, height_m: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Nozzle positions (..., M-1, 3) and axes (M-1, 3) of the samples at given heights."""
        h = np.asarray(height_m, dtype=np.float64)
        return (self.sample_anchor_m + h[..., None] * self.sample_normal, -self.sample_normal)

    def to_samples(self, X: np.ndarray) -> Samples:
        """The batched :class:`spcp.physics.trajectory.Samples` (P, M-1) of a population, for
        :func:`spcp.physics.deposition.thickness_um` (gun-off samples carry dt = 0)."""

        ps = self.samples(X)
        pos, axis = self.sample_poses(ps.height_m)
        return Samples(pos, np.broadcast_to(axis, pos.shape).copy(), ps.dt_s)

    def trajectory(self, x: np.ndarray) -> Trajectory:
        """The timed :class:`spcp.physics.trajectory.Trajectory` of one decision vector (3K,)."""
        H, v, on = self.at_anchors(np.asarray(x, dtype=np.float64).reshape(1, -1))
        return self.raster.trajectory(H[0], v[0], on[0])


def pose_speeds_m_s(position_m: np.ndarray, t_s: np.ndarray, *,
                    min_dt_s: float = 1e-12) -> np.ndarray:
    """Nozzle speed at each of M timed poses from the timing: the mean of the speeds of the
    two segments beside a pose (the one segment's at the ends).

    Args:
        position_m: (M, 3) poses, m, M >= 2.
        t_s: (M,) their times, s, non-decreasing; a segment's duration is floored at
            ``min_dt_s``.
    Returns:
        (M,) speeds, m/s.
    """
    dt = np.maximum(np.diff(np.asarray(t_s, dtype=np.float64)), min_dt_s)
    v_seg = np.linalg.norm(np.diff(np.asarray(position_m, dtype=np.float64), axis=0), axis=1) / dt
    return np.concatenate([[v_seg[0]], 0.5 * (v_seg[1:] + v_seg[:-1]), [v_seg[-1]]])


def path_from_trajectory(traj: Trajectory, points_m: np.ndarray, *, step_m: float = 2e-3,
                         tolerance_m: float | None = None
                         ) -> tuple[Raster, np.ndarray, np.ndarray, np.ndarray]:
    """Turn a given trajectory into a surface path with its heights, speeds and gun states.

    The trajectory is resampled every ``step_m`` of nozzle travel; each pose's spray axis is
    followed to the surface (the nearest cloud point along the axis within ``tolerance_m``
    of it), which gives its height; poses that miss the part take the heights of their
    neighbours. The anchors are the nozzle positions moved along the axis by that height,
    their normals the reversed axes.

    Args:
        traj: a :class:`spcp.physics.trajectory.Trajectory`.
        points_m: (N, 3) the workpiece cloud, metres.
        step_m: resampling step along the nozzle path, metres.
        tolerance_m: how far from the axis a point may lie to count as hit; default three
            times the cloud's point spacing.

    Returns:
        (raster, height_m (M,), speed_m_s (M,), on (M,) bool) at the raster's anchors.

    Raises:
        InputError: a trajectory that does not move or never points at the workpiece.
    """
    pts = np.asarray(points_m, dtype=np.float64)
    pos, t = traj.position_m, traj.t_s
    seg = np.linalg.norm(np.diff(pos, axis=0), axis=1)
    s = np.concatenate([[0.0], np.cumsum(seg)])
    if s[-1] <= 0:
        raise InputError("trajectory", "the trajectory does not move")
    s_new = np.linspace(0.0, s[-1], max(2, int(np.ceil(s[-1] / step_m)) + 1))
    p = np.stack([np.interp(s_new, s, pos[:, i]) for i in range(3)], axis=1)
    axes = traj.direction()
    a = np.stack([np.interp(s_new, s, axes[:, i]) for i in range(3)], axis=1)
    a /= np.maximum(np.linalg.norm(a, axis=1, keepdims=True), 1e-12)
    t_new = np.interp(s_new, s, t)
    row = np.clip(np.searchsorted(s, s_new, side="right") - 1, 0, len(s) - 2)
    on = traj.on[row]
    tol = 3.0 * point_spacing_m(pts) if tolerance_m is None else float(tolerance_m)
    height = np.full(len(p), np.nan)
    for lo in range(0, len(p), 64):  # blocks of poses x all points bound the memory
        d = pts[None, :, :] - p[lo:lo + 64, None, :]
        along = np.einsum("knj,kj->kn", d, a[lo:lo + 64])
        perp2 = np.einsum("knj,knj->kn", d, d) - along ** 2
        hit = (along > 0) & (perp2 <= tol * tol)
        near = np.where(hit, along, np.inf).min(axis=1)
        height[lo:lo + 64] = np.where(np.isfinite(near), near, np.nan)
    ok = np.isfinite(height)
    if not ok.any():
        raise InputError("trajectory", "the spray axis never meets the workpiece")
    height = np.interp(s_new, s_new[ok], height[ok])
    anchor = p + height[:, None] * a
    speed = pose_speeds_m_s(p, t_new)
    s_anchor = np.concatenate([[0.0], np.cumsum(np.linalg.norm(np.diff(anchor, axis=0),
                                                               axis=1))])
    keep = np.concatenate([[True], np.diff(s_anchor) > 1e-9])
    raster = Raster(anchor[keep], -a[keep], s_anchor[keep],
                    np.zeros(int(keep.sum()), dtype=np.int64))
    return raster, height[keep], speed[keep], on[keep]
