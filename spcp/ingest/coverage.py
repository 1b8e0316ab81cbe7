"""Coverage calibration: fit the simulated footprint to the region whose color changed.

Step b of Sec. 2.3. The paper adjusts the spraying simulation by hand until the simulated
coating range coincides with the painted one; here that is a search. A post point counts as
changed when its color, median-filtered, differs from the nearest pre point's (the pairing of
Eq. 10) by more than the sensor noise; the fit then maximizes the IoU of that region and the
simulated footprint (thickness > 0, Eq. 3-6) over an in-plane shift of the whole path (the
camera-to-robot registration and aim error) and the cone's spread (R, or sigma). The result is
a :class:`Calibration`; ``spcp.ingest.dataset`` simulates the dataset's thickness with its gun and
shifted trajectory.
"""
from __future__ import annotations

from dataclasses import asdict, dataclass, replace
from typing import Any, cast

import numpy as np
from scipy.spatial import cKDTree

from spcp._plumbing.errors import InputError
from spcp._plumbing.progress import pbar
from spcp.ingest.capture import Capture
from spcp.ingest.clouds import Cloud
from spcp.ingest.normals import estimate_normals
from spcp.ingest.record import DatasetRecord
from spcp.physics.deposition import thickness_um
from spcp.physics.guns import EllipticBetaGun, GaussianGun, Gun
from spcp.physics.spacing import point_spacing_m
from spcp.physics.trajectory import Samples, Trajectory, discretize

STEP_M = 1e-3                        # Eq. 4 arc-length step d (the dataset's simulation too)
CHANGE_NEIGHBOURS = 16               # color change is median-filtered over this many points
CHANGE_SIGMAS = 6.0                  # changed = above the far-field median + 6 robust sigmas
CHANGE_FLOOR = 0.5 / 255             # never below half an 8-bit level (noiseless data)
MAX_SHIFT_M = 0.012                  # aim search +-12 mm: hand-eye 1-3 mm + aim error
SHIFT_COARSE_M = 2e-3                # shift grid, then a finer one around its best node
SHIFT_FINE_M = 0.5e-3
SEARCH_STEP_M = 3e-3                 # path samples kept for the footprint search
REACH_CANDIDATES = 32                # samples per point in that search (+-48 mm of a line)
SHIFT_PRIOR = 0.01                   # IoU given up for a shift of MAX_SHIFT_M (ties -> small)


def region_iou(a: np.ndarray, b: np.ndarray) -> float:
    """Intersection over union of two (N,) bool masks (regions of one cloud).

    Two empty regions agree: their IoU is 1.0 (the one convention of the project; the coverage
    calibration never meets it, it refuses a capture with no changed point).
    """
    a, b = np.asarray(a, dtype=bool), np.asarray(b, dtype=bool)
    union = np.count_nonzero(a | b)
    return float(np.count_nonzero(a & b) / union) if union else 1.0


@dataclass(frozen=True)
class Calibration:
    """Result of fitting the simulated coverage to the changed region of one capture (step b).

    Attributes:
        capture: capture id.
        parameter: the fitted spread, ``radius_m`` (BetaGun) or ``sigma_m`` (GaussianGun).
        value_before, value_after: that parameter in capture.json and fitted, m.
        rate_um_s_before, rate_um_s_after: A before and after (changes only when fitted).
        iou_before, iou_after: IoU of simulated footprint and changed region, with the
            capture as recorded and with the fitted gun and shift.
        color_threshold: color distance above which a point counts as changed, [0, 1] RGB.
        changed_points: number of post points counted as changed.
        shift_m: (3,) fitted translation of every nozzle position, m, camera frame,
            perpendicular to the mean spray axis (registration and aim error).
    """

    capture: str
    parameter: str
    value_before: float
    value_after: float
    rate_um_s_before: float
    rate_um_s_after: float
    iou_before: float
    iou_after: float
    color_threshold: float
    changed_points: int
    shift_m: tuple[float, float, float] = (0.0, 0.0, 0.0)

    def apply(self, trajectory: Trajectory) -> Trajectory:
        """The trajectory moved by :attr:`shift_m` (what the dataset's thickness used)."""
        return shift_trajectory(trajectory, self.shift_m)

    def to_dict(self) -> dict:
        return {**asdict(self), "shift_m": [float(x) for x in self.shift_m]}

    @classmethod
    def from_dict(cls, d: dict) -> "Calibration":
        return cls(**{**d, "shift_m": tuple(float(x) for x in d.get("shift_m", (0, 0, 0)))})


# --------------------------------------------------------------------------- color change
def nearest_pre_index(pre: Cloud, points_m: np.ndarray) -> np.ndarray:
    """Eq. 10's t(j): index of the pre point nearest (Euclidean) to each given point.

    Args:
        pre: the unpainted cloud.
        points_m: (n, 3) float, m (the painted post points).
    Returns:
        (n,) int64 indices into ``pre``.
    """
    _, idx = cKDTree(pre.points_m).query(np.asarray(points_m, dtype=np.float64))
    return np.asarray(idx, dtype=np.int64)


def color_change(pre: Cloud, post: Cloud, *, k: int = CHANGE_NEIGHBOURS) -> np.ndarray:
    """How much each post point's color differs from the nearest pre point's (Eq. 10 pairing).

    The per-channel difference is median-filtered over the ``k`` nearest post points, which
    suppresses sensor noise without moving a sharp coverage edge (half the neighbours of an
    edge point lie on each side).

    Returns:
        (N',) float64 Euclidean RGB distance, [0, 1] units.
    """
    diff = post.colors - pre.colors[nearest_pre_index(pre, post.points_m)]
    k = min(k, len(post))
    _, nbr = cKDTree(post.points_m).query(post.points_m, k=k)
    nbr = nbr.reshape(len(post), k)
    return np.linalg.norm(np.median(diff[nbr], axis=1), axis=1)


def pre_noise_change(pre: Cloud, *, k: int = CHANGE_NEIGHBOURS, seed: int = 0) -> np.ndarray:
    """:func:`color_change` between two random halves of the pre cloud: sensor noise only.

    Two independent samplings of one unchanged surface, as pre and post are where the spray
    did not reach; the reference for the changed threshold when no region is far from it.

    Returns:
        (M,) float64 RGB distances for the points of one half.
    """
    half = np.random.default_rng(seed).random(len(pre)) < 0.5
    a = Cloud(pre.points_m[half], pre.colors[half])
    b = Cloud(pre.points_m[~half], pre.colors[~half])
    return color_change(b, a, k=k)


def change_threshold(change: np.ndarray, far: np.ndarray) -> float:
    """Noise-robust threshold: median + CHANGE_SIGMAS robust sigmas of the far-field change."""
    ref = change[far]
    med = float(np.median(ref))
    sigma = 1.4826 * float(np.median(np.abs(ref - med)))
    return max(med + CHANGE_SIGMAS * sigma, CHANGE_FLOOR)


# --------------------------------------------------------------------------- footprint fit
def shift_trajectory(trajectory: Trajectory, shift_m) -> Trajectory:
    """The trajectory with every nozzle position moved by ``shift_m`` ((3,) m, camera frame)."""
    return replace(trajectory,
                   position_m=trajectory.position_m + np.asarray(shift_m, dtype=np.float64))


def _best(values: np.ndarray, scores: np.ndarray) -> float:
    # IoU is piecewise constant over a cloud; take the middle of the best plateau.
    top = np.flatnonzero(scores >= scores.max() - 1e-12)
    return float(values[top[len(top) // 2]])


def plane_basis(samples: Samples) -> np.ndarray:
    """(2, 3) orthonormal vectors perpendicular to the dt-weighted mean spray axis."""
    axis = (samples.direction * samples.dt_s[:, None]).sum(axis=0)
    axis /= np.linalg.norm(axis)
    helper = np.eye(3)[int(np.argmin(np.abs(axis)))]   # the camera axis least along the spray
    e1 = helper - (helper @ axis) * axis
    e1 /= np.linalg.norm(e1)
    return np.stack([e1, np.cross(axis, e1)])


def _thin(samples: Samples, step_m: float) -> Samples:
    """One sample per ``step_m`` of arc length, plus the ends of every gun-on run.

    The footprint is the union of the samples' cones; keeping one 1 mm sample in three moves
    its side edges by (1.5 mm)^2 / 2R, a few um. Dwells are single samples and stay.
    """
    pos = samples.position_m
    if len(pos) < 3:
        return samples
    step = np.linalg.norm(np.diff(pos, axis=0), axis=1)
    arc = np.concatenate([[0.0], np.cumsum(step)])
    keep = np.ones(len(pos), dtype=bool)
    keep[1:] = np.floor(arc[1:] / step_m) != np.floor(arc[:-1] / step_m)
    jump = (step > 2 * STEP_M) | (step < 0.5 * STEP_M)   # gun-off gap, dwell or turn
    keep[:-1] |= jump
    keep[1:] |= jump
    keep[-1] = True
    return Samples(pos[keep], samples.direction[keep], samples.dt_s[keep])


class _Reach:
    """q of :func:`footprint_radius_m` for many shifts of one path (setup done once)."""

    def __init__(self, points_m, normals, samples: Samples, height_m: float,
                 candidates: int | None = REACH_CANDIDATES):
        live = samples.dt_s > 0
        origin = points_m.mean(axis=0)   # centred: the dot-product expansions stay accurate
        p, self.normals = points_m - origin, normals
        c = samples.position_m[live] - origin
        a = samples.direction[live] / np.linalg.norm(samples.direction[live], axis=1)[:, None]
        k = c.shape[0] if candidates is None else min(candidates, c.shape[0])
        if k < c.shape[0]:   # each point's k best samples, by the unshifted tan^2(theta)
            best = np.empty((len(p), k), dtype=np.int64)
            step = max(1, (1 << 18) // c.shape[0])
            for i in range(0, len(p), step):
                d = p[None, i:i + step] - c[:, None]                       # (K, n, 3)
                along = np.einsum("knj,kj->kn", d, a)
                ok = (along > 1e-12) & (np.einsum("knj,nj->kn", d, normals[i:i + step]) < 0)
                t2 = np.where(ok, np.einsum("knj,knj->kn", d, d) / np.where(ok, along, 1) ** 2,
                              np.inf)
                best[i:i + step] = np.argpartition(t2, k - 1, axis=0)[:k].T
        else:
            best = np.broadcast_to(np.arange(k), (len(p), k))
        best = np.ascontiguousarray(best.T)                                 # (k, N)
        d = p[None] - c[best]                                               # (k, N, 3)
        ax = a[best]

        def f32(x):  # q only ranks points against R: float32 is far finer than that
            return np.ascontiguousarray(x, dtype=np.float32)

        self.da = f32(np.einsum("knj,knj->kn", d, ax))
        self.dd = f32(np.einsum("knj,knj->kn", d, d))
        self.dn = f32(np.einsum("knj,nj->kn", d, normals))
        self.d, self.ax = f32(np.moveaxis(d, 2, 0)), f32(np.moveaxis(ax, 2, 0))  # (3, k, N)
        self.height_m = height_m

    def __call__(self, shifts_m: np.ndarray) -> np.ndarray:
        sh = np.atleast_2d(np.asarray(shifts_m, dtype=np.float64))
        out = np.empty((len(sh), self.da.shape[1]))
        for i, s in enumerate(sh):      # over shifts; (k, N) arrays, all points at once
            # ray = d - s: its part along the axis, its squared length, facing if -ray.n > 0.
            # Written out per component: BLAS is slow for a (3,) x (3, N k) product.
            s32 = s.astype(np.float32)
            along = self.da - (s32[0] * self.ax[0] + s32[1] * self.ax[1] + s32[2] * self.ax[2])
            l2 = self.dd - 2.0 * (s32[0] * self.d[0] + s32[1] * self.d[1] + s32[2] * self.d[2])
            l2 += s32 @ s32
            sn = s[0] * self.normals[:, 0] + s[1] * self.normals[:, 1] + s[2] * self.normals[:, 2]
            bad = (along <= 1e-9) | (self.dn >= sn)
            along *= along
            l2 /= along                                                   # 1 + tan^2
            np.copyto(l2, np.float32(np.inf), where=bad)
            out[i] = self.height_m * np.sqrt(np.maximum(l2.min(axis=0) - 1.0, 0.0))
        return out


def footprint_radius_m(points_m: np.ndarray, normals: np.ndarray, samples: Samples,
                       height_m: float, shifts_m: np.ndarray, *,
                       candidates: int | None = REACH_CANDIDATES) -> np.ndarray:
    """Per shifted path, the smallest cone radius R at which each point gets paint.

    A sample paints a point (Eq. 5 > 0) when the point is in front of the nozzle, faces it,
    and ``H tan(theta) < R`` (R = ``gun.radius_m``, the cut for a Gaussian gun). So the
    footprint ``thickness > 0`` of any spread is ``{q < R}``, q the minimum of
    ``H tan(theta)`` over the samples: one q per path answers every R.

    Args:
        points_m: (N, 3) points, m, camera frame.
        normals: (N, 3) unit normals.
        samples: unbatched path samples.
        height_m: H of the gun, m.
        shifts_m: (S, 3) translations of all nozzle positions, m.
        candidates: per point, only the samples with the smallest ``tan(theta)`` on the
            unshifted path count (a shift of a few mm moves the minimum to a neighbour);
            None: every sample (exact for any shift, K / candidates times the work).
    Returns:
        (S, N) float64 q, m; inf where no candidate sample reaches the point.
    """
    return _Reach(points_m, normals, samples, height_m, candidates)(shifts_m)


def _prefix_iou(q: np.ndarray, changed: np.ndarray, r_lo: float, r_hi: float
                ) -> tuple[np.ndarray, np.ndarray]:
    """Best IoU of ``{q < R}`` with ``changed`` over R in [r_lo, r_hi], per row of q (S, N).

    Sorting q, the footprints are the prefixes; IoU of each prefix is a cumulative count. The
    R returned is the middle of the winning prefix's interval (the middle of the plateau).
    """
    order = np.argsort(q, axis=1, kind="stable")
    qs = np.take_along_axis(q, order, axis=1)
    inter = np.cumsum(changed[order], axis=1)
    size = np.arange(1, q.shape[1] + 1)
    iou = inter / (size + np.count_nonzero(changed) - inter)
    nxt = np.concatenate([qs[:, 1:], np.full((len(q), 1), np.inf)], axis=1)
    iou[~(np.isfinite(qs) & (qs < r_hi) & (nxt > r_lo))] = -1.0
    best = np.argmax(iou, axis=1)
    rows = np.arange(len(q))
    lo, hi = qs[rows, best], nxt[rows, best]
    hi = np.where(np.isfinite(hi), hi, 1.1 * lo)
    return iou[rows, best], np.clip(0.5 * (lo + hi), r_lo, r_hi)


def _shift_search(q_of, changed: np.ndarray, r0: float, max_shift_m: float,
                  spacing_m: float) -> list[tuple[np.ndarray, float]]:
    """Grid over the in-plane shift with the exact best R at each node, then Nelder-Mead.

    ``q_of(uv)`` maps (S, 2) in-plane shifts (m) to (S, N) footprint radii. The grid's score
    is the IoU less a weak prior ``SHIFT_PRIOR (|uv| / max_shift_m)^2``, which
    decides between near-ties (a shift along a straight pass that runs off the part changes
    nothing); the local refinement, bounded to +- one coarse step, has none, so it does not
    pull a real shift toward zero.

    Returns:
        Candidates (shift (2,) m, cut radius R m): the grid's best and Nelder-Mead's.
    """
    from scipy.optimize import minimize
    from scipy.special import expit

    r_lo, r_hi = r0 / 3.0, 3.0 * r0

    def prior(uv):
        return SHIFT_PRIOR * (np.linalg.norm(uv, axis=-1) / max_shift_m) ** 2

    centre = np.zeros(2)
    for half, step in ((max_shift_m, SHIFT_COARSE_M), (SHIFT_COARSE_M / 2, SHIFT_FINE_M)):
        g = np.arange(-half, half + 1e-12, step)
        uv = centre + np.stack(np.meshgrid(g, g, indexing="ij"), axis=-1).reshape(-1, 2)
        iou, r = _prefix_iou(q_of(uv), changed, r_lo, r_hi)
        i = int(np.argmax(iou - prior(uv)))
        centre, radius = uv[i], float(r[i])

    # A smooth IoU (membership a logistic of R - q over the point spacing) has an optimum
    # between grid nodes; Nelder-Mead steps in units of 1 mm and 1 % of R.
    c = changed.astype(np.float64)
    n_changed = c.sum()

    def unpack(x):
        return centre + x[:2] / 1e3, radius * np.exp(x[2] / 100.0)

    def loss(x):
        uv, r = unpack(x)
        if np.abs(x[:2]).max() > 1e3 * SHIFT_COARSE_M or abs(x[2]) > 10.0:
            return 1.0                                     # stay near the grid's answer
        m = expit((r - q_of(uv[None])[0]) / spacing_m)
        inter = m @ c
        return float(-inter / (m.sum() + n_changed - inter))

    res = minimize(loss, np.zeros(3), method="Nelder-Mead",
                   options={"initial_simplex": np.vstack([np.zeros(3), 0.5 * np.eye(3)]),
                            "xatol": 1e-3, "fatol": 1e-7, "maxiter": 300})
    return [(centre, radius), unpack(res.x)]


def _with_spread(gun: Gun, param: str, value: float
                 ) -> Gun:
    """The gun with its spread parameter (``radius_m`` or ``sigma_m``) set to ``value``; an
    elliptic gun's spread is its major radius, the minor one scaled with it (same shape)."""
    if isinstance(gun, EllipticBetaGun) and param == "radius_m":
        return replace(gun, radius_m=float(value),
                       radius_minor_m=float(gun.radius_minor_m * value / gun.radius_m))
    return replace(cast(Any, gun), **{param: value})


def calibrate_coverage(capture: Capture, *, normals: np.ndarray | None = None,
                       fit_rate: bool = False, min_thickness_um: float = 0.0,
                       fit_shift: bool = True, max_shift_m: float = MAX_SHIFT_M
                       ) -> tuple[Gun, Calibration]:
    """Fit the spray's aim and spread so the simulated footprint matches the changed region.

    Step b of Sec. 2.3: the paper adjusts the simulation by hand until the simulated coating
    range coincides with the real one. Here the fit maximizes the IoU between the simulated
    footprint (``thickness > min_thickness_um``) and the points whose color changed, over

    - an in-plane shift of the whole trajectory (2 parameters, perpendicular to the mean
      spray axis, within ``max_shift_m``): the camera-to-robot registration and aim errors
      that on a real rig displace the painted spot by a few mm, and
    - the spread: R, or sigma for a Gaussian gun.

    The changed threshold comes from the change far from the spray (points the nominal cone
    widened by half does not reach) or, where the spray covers nearly everything, from two
    random halves of the pre cloud (:func:`pre_noise_change`). The footprint of every R is
    read off one :func:`footprint_radius_m` per shift, so the search is a grid over the
    shift (2 mm over +- ``max_shift_m``, then 0.5 mm) with the exact best R at each node,
    refined by Nelder-Mead on a smooth IoU; deterministic, no random starts.

    A only moves the footprint when ``min_thickness_um > 0``; then R is searched again on the
    film thickness (log grid from R/3 to 3R, then finer) and, with ``fit_rate``, a scale factor
    of A (0.01 to 100) is searched next and R refitted. A thin film at the footprint's edge
    may not change color visibly, so R comes out at most a few % small for paints that
    saturate slowly.

    Args:
        capture: a loaded capture.
        normals: (N', 3) post-cloud normals if already estimated.
        fit_rate: also fit A (only meaningful with ``min_thickness_um > 0``).
        min_thickness_um: footprint threshold, um (Eq. 7 uses 0).
        fit_shift: fit the in-plane shift (False: the trajectory as recorded).
        max_shift_m: the largest shift searched per in-plane axis, m.
    Returns:
        The calibrated gun and a :class:`Calibration`; its :meth:`Calibration.apply` moves a
        trajectory by the fitted shift.
    Raises:
        InputError: nothing changed color beyond sensor noise.
    """
    gun0 = capture.meta.gun
    fit = _CoverageFit(capture, normals, min_thickness_um)
    threshold = _changed_threshold(capture, fit)
    changed = fit.change > threshold
    if not changed.any():
        raise InputError(capture.path / "capture.json", "coverage calibration: no point of the "
                                                        "post cloud changed color beyond sensor "
                                                        "noise")
    fit.changed = changed
    iou_before = fit.iou(gun0)
    gun, shift, iou = _fit_footprint(fit, fit_shift, max_shift_m, iou_before)
    if min_thickness_um > 0:
        gun, iou = _fit_film(fit, shift, fit_rate)
    return gun, Calibration(capture=capture.meta.id, parameter=fit.param, value_before=fit.v0,
                            value_after=float(getattr(gun, fit.param)),
                            rate_um_s_before=float(gun0.rate_um_s),
                            rate_um_s_after=float(gun.rate_um_s), iou_before=iou_before,
                            iou_after=iou, color_threshold=threshold,
                            changed_points=int(changed.sum()),
                            shift_m=(float(shift[0]), float(shift[1]), float(shift[2])))


class _CoverageFit:
    """One capture's simulation for step b: the post cloud, its normals, the recorded path, the
    nominal gun's spread parameter, the color change and (once thresholded) the changed
    region; the footprint of a gun (with an in-plane shift of the path) scored by its IoU."""

    def __init__(self, capture: Capture, normals: np.ndarray | None, min_thickness_um: float):
        self.capture = capture
        self.gun0 = capture.meta.gun
        self.post = capture.post
        self.normals = estimate_normals(self.post.points_m) if normals is None else normals
        self.samples = discretize(capture.trajectory, STEP_M)
        self.param = "sigma_m" if isinstance(self.gun0, GaussianGun) else "radius_m"
        self.v0 = float(getattr(self.gun0, self.param))
        self.cut_per_value = self.gun0.radius_m / self.v0   # R / sigma = 3 for the Gaussian's cut
        self.min_thickness_um = float(min_thickness_um)
        self.change = color_change(capture.pre, self.post)
        self.changed = np.zeros(len(self.post.points_m), dtype=bool)

    def thick(self, gun: Gun, shift: np.ndarray | None = None) -> np.ndarray:
        """(N',) simulated film on the post cloud, um, with the path moved by ``shift``."""
        moved = self.samples if shift is None else replace(
            self.samples, position_m=self.samples.position_m + shift)
        return thickness_um(gun, self.post.points_m, self.normals, moved)

    def iou(self, gun: Gun, shift: np.ndarray | None = None) -> float:
        """IoU of the simulated footprint (film > ``min_thickness_um``) and the changed region."""
        return float(region_iou(self.thick(gun, shift) > self.min_thickness_um, self.changed))

    def with_spread(self, gun: Gun, value: float) -> Gun:
        return _with_spread(gun, self.param, value)


def _changed_threshold(capture: Capture, fit: _CoverageFit) -> float:
    """The color change above which a post point counts as changed: from the change far from
    the spray (where the nominal cone widened by half does not reach), or, where the spray
    covers nearly everything, from two random halves of the pre cloud."""
    n_post = len(fit.post)
    far = fit.thick(fit.with_spread(fit.gun0, 1.5 * fit.v0)) <= 0
    if far.sum() < max(50, 0.05 * n_post):
        far = fit.thick(fit.gun0) <= 0
    if far.sum() >= max(50, 0.05 * n_post):
        return change_threshold(fit.change, far)
    noise = pre_noise_change(capture.pre)
    return change_threshold(noise, np.ones(len(noise), dtype=bool))


def _fit_footprint(fit: _CoverageFit, fit_shift: bool, max_shift_m: float, iou_before: float
                   ) -> tuple[Gun, np.ndarray, float]:
    """Step 1: the shift and the spread from the footprint geometry (thickness > 0 for every R
    at once); returns the gun, the shift (3,) m and its IoU."""
    gun0 = fit.gun0
    basis = plane_basis(fit.samples)
    reach = _Reach(fit.post.points_m, fit.normals, _thin(fit.samples, SEARCH_STEP_M),
                   gun0.height_m)

    def q_of(uv: np.ndarray) -> np.ndarray:
        return reach(uv @ basis)

    if fit_shift:
        spacing = point_spacing_m(fit.post.points_m, max_queries=None)
        found = _shift_search(q_of, fit.changed, gun0.radius_m, max_shift_m, spacing)
    else:
        found = [(np.zeros(2), float(_prefix_iou(q_of(np.zeros((1, 2))), fit.changed,
                                                 gun0.radius_m / 3, 3 * gun0.radius_m)[1][0]))]
    # The refined fit, unless the real simulation says it matches worse than capture.json
    # (then the grid's node, then capture.json itself): the sharp IoU is too coarse to rank
    # fits a fraction of the point spacing apart, so it only guards.
    gun, shift, iou = gun0, np.zeros(3), iou_before
    for uv, r_cut in found[::-1]:
        g = fit.with_spread(gun0, r_cut / fit.cut_per_value)
        score = fit.iou(g, uv @ basis)
        if score >= iou_before:
            gun, shift, iou = g, uv @ basis, score
            break
    return gun, shift, iou


def _fit_film(fit: _CoverageFit, shift: np.ndarray, fit_rate: bool
              ) -> tuple[Gun, float]:
    """Step 2, when the footprint is a film level: the spread (and, with ``fit_rate``, A)
    searched on the thickness; returns the gun and its IoU."""
    def search(values: np.ndarray, make) -> tuple[float, float]:
        scores = np.array([fit.iou(make(v), shift)
                           for v in pbar(values, desc=f"calibrate {fit.capture.meta.id}",
                                         leave=False)])
        return _best(values, scores), float(scores.max())

    def fit_spread(g: Gun) -> tuple[float, float]:
        coarse_v = np.geomspace(fit.v0 / 3, fit.v0 * 3, 41)
        v, _ = search(coarse_v, lambda x: fit.with_spread(g, x))
        step = coarse_v[1] / coarse_v[0]
        return search(np.geomspace(v / step, v * step, 21), lambda x: fit.with_spread(g, x))

    v, iou = fit_spread(fit.gun0)
    gun = fit.with_spread(fit.gun0, v)
    if fit_rate:
        base = fit.thick(gun, shift)  # thickness is linear in A: rescale one simulation
        scales = np.geomspace(0.01, 100, 161)
        scores = np.array([region_iou(base * s > fit.min_thickness_um, fit.changed)
                           for s in scales])
        if scores.max() > iou:
            gun = replace(gun, rate_um_s=gun.rate_um_s * _best(scales, scores))
            v, iou = fit_spread(gun)
            gun = fit.with_spread(gun, v)
    return gun, iou


# --------------------------------------------------------------------------- over a dataset
def calibration_summary(dataset_attrs: DatasetRecord | dict | None) -> dict | None:
    """Step b over a dataset's captures, for notes and captions.

    Args:
        dataset_attrs: a dataset's :class:`~spcp.ingest.record.DatasetRecord` (or its
            ``df.attrs["spcp"]``), or None.
    Returns:
        ``{"captures", "calibrated", "mode", "iou_before", "iou_after", "shift_mm_mean",
        "shift_mm_max"}`` (IoU means over the calibrated captures; |shift| in mm; mode
        "coverage" or "profile"), for the profile calibration also ``residual_before``,
        ``residual_after`` (mean color RMS of its Kubelka-Munk fit, nominal gun and fitted) and
        ``flow_min`` / ``flow_max`` (relative flows); or None when no capture was calibrated.
    """
    rec = DatasetRecord.of(dataset_attrs)
    cals = rec.calibrations()
    if not cals:
        return None
    shift_mm = [1e3 * float(np.linalg.norm(c.get("shift_m", (0.0, 0.0, 0.0)))) for c in cals]
    out = {"captures": len(rec.captures), "calibrated": len(cals),
           "mode": str(cals[0].get("mode", "coverage")),
           "iou_before": float(np.mean([c["iou_before"] for c in cals])),
           "iou_after": float(np.mean([c["iou_after"] for c in cals])),
           "shift_mm_mean": float(np.mean(shift_mm)), "shift_mm_max": float(max(shift_mm))}
    if all("residual_after" in c for c in cals):       # the profile calibration's color fit
        out |= {"residual_before": float(np.mean([c["residual_before"] for c in cals])),
                "residual_after": float(np.mean([c["residual_after"] for c in cals])),
                "flow_min": float(min(c["flow_factor"] for c in cals)),
                "flow_max": float(max(c["flow_factor"] for c in cals))}
    return out
