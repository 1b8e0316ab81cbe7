"""From captures to the machine-learning dataset (Sec. 2.3-2.4, Eq. 7-13).

For each capture: the film thickness the nominal gun leaves on the post cloud (Eq. 3-6, normals
estimated on the post cloud), optionally after fitting the simulated coverage (an in-plane
shift of the path for the registration and aim error, and the cone's spread) to the region
whose color changed (step b), the points with thickness > 0 (Eq. 7-9), their base color from the
nearest pre point (Eq. 10) and their painted color. Over all captures together the thickness is
min-max normalized (Eq. 11) and the rows are split 0.9 / 0.05 / 0.05 at random (Sec. 2.4).
Colors are already floats in [0, 1] (``spcp.capture``), which is Eq. 12-13's ``/ 255``.

The dataset is one Parquet file, a row per painted point, with the :class:`Normalization`, the
palette and per-capture details (gun used, calibration) in the schema metadata (key ``spcp``).
"""
from __future__ import annotations

import json
import os
from dataclasses import asdict, dataclass, replace
from pathlib import Path

import numpy as np
import pandas as pd
from scipy.spatial import cKDTree

from spcp.capture import Capture, Cloud, estimate_normals
from spcp.deposition import BetaGun, GaussianGun, gun_to_dict, thickness_um
from spcp.errors import InputError
from spcp.fileio import atomic_path
from spcp.palette import Palette, load_palette
from spcp.progress import pbar
from spcp.trajectory import Samples, Trajectory, discretize

FORMAT = "spcp-dataset/1"
COLUMNS = ["capture", "x", "y", "z", "base_r", "base_g", "base_b", "thickness_um",
           "thickness_norm", "paint", "paint_class", "painted_r", "painted_g", "painted_b",
           "split"]
SPLITS = ("train", "val", "test")
SPLIT_FRACTIONS = (0.9, 0.05, 0.05)  # Sec. 2.4
STEP_M = 1e-3                        # Eq. 4 arc-length step d
CHANGE_NEIGHBOURS = 16               # color change is median-filtered over this many points
CHANGE_SIGMAS = 6.0                  # changed = above the far-field median + 6 robust sigmas
CHANGE_FLOOR = 0.5 / 255             # never below half an 8-bit level (noiseless data)
MAX_SHIFT_M = 0.012                  # aim search +-12 mm: hand-eye 1-3 mm + aim error
SHIFT_COARSE_M = 2e-3                # shift grid, then a finer one around its best node
SHIFT_FINE_M = 0.5e-3
SEARCH_STEP_M = 3e-3                 # path samples kept for the footprint search
REACH_CANDIDATES = 32                # samples per point in that search (+-48 mm of a line)
SHIFT_PRIOR = 0.01                   # IoU given up for a shift of MAX_SHIFT_M (ties -> small)


@dataclass(frozen=True)
class Normalization:
    """Min-max scaling of the simulated thickness (Eq. 11), fixed by the training dataset.

    Attributes:
        thickness_min_um: smallest painted-point thickness over all captures, um.
        thickness_max_um: largest, um.
    """

    thickness_min_um: float
    thickness_max_um: float

    def normalize(self, thickness_um: np.ndarray) -> np.ndarray:
        """Eq. 11: (t - min) / (max - min); not clipped, so thicker films map above 1.

        Args:
            thickness_um: (...,) film thickness, um.
        Returns:
            (...,) float64 normalized thickness (0 everywhere if max == min).
        """
        t = np.asarray(thickness_um, dtype=np.float64)
        span = self.thickness_max_um - self.thickness_min_um
        if span <= 0:
            return np.zeros_like(t)
        return (t - self.thickness_min_um) / span

    def to_dict(self) -> dict:
        return asdict(self)

    @classmethod
    def from_dict(cls, d: dict) -> "Normalization":
        return cls(float(d["thickness_min_um"]), float(d["thickness_max_um"]))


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


# --------------------------------------------------------------------------- thickness
def simulate_thickness_um(points_m: np.ndarray, gun: BetaGun | GaussianGun,
                          trajectory: Trajectory, *, normals: np.ndarray | None = None,
                          step_m: float = STEP_M) -> np.ndarray:
    """Simulated film thickness on cloud points (Eq. 3-6).

    Args:
        points_m: (N, 3) float, m, camera frame.
        gun: the spray cone.
        trajectory: the gun's path (discretized with ``step_m``, Eq. 4).
        normals: (N, 3) unit normals; estimated toward the camera when None.
        step_m: arc-length step d, m.
    Returns:
        (N,) float64 thickness, um.
    """
    if normals is None:
        normals = estimate_normals(points_m)
    return thickness_um(gun, points_m, normals, discretize(trajectory, step_m))


def capture_thickness_um(capture: Capture, *, cloud: str = "post",
                         trajectory: Trajectory | None = None,
                         trajectory_source: str | os.PathLike | None = None,
                         gun: BetaGun | GaussianGun | None = None,
                         normals: np.ndarray | None = None) -> np.ndarray:
    """Thickness on one of a capture's clouds, in file order; the spray must reach the cloud.

    Args:
        capture: a loaded capture.
        cloud: ``"post"`` (the dataset's points) or ``"pre"``.
        trajectory: another path than the capture's own (``spcp simulate --trajectory``).
        trajectory_source: file named in errors (default: the capture's trajectory.csv).
        gun: another gun than capture.json's (e.g. a calibrated one).
        normals: (N, 3) normals of that cloud if already estimated.
    Returns:
        (N,) float64 thickness, um.
    Raises:
        InputError: the spray misses the cloud (thickness zero at every point).
    """
    if cloud not in ("post", "pre"):
        raise InputError("--cloud", f"must be 'post' or 'pre', got {cloud!r}")
    pts = (capture.post if cloud == "post" else capture.pre).points_m
    traj = trajectory if trajectory is not None else capture.trajectory
    t = simulate_thickness_um(pts, gun or capture.meta.gun, traj, normals=normals)
    if not (t > 0).any():
        source = trajectory_source or capture.path / "trajectory.csv"
        raise InputError(source, f"the spray misses the {cloud} cloud of capture "
                                 f"'{capture.meta.id}' (simulated thickness is 0 at all "
                                 f"{len(pts)} points)")
    return t


# --------------------------------------------------------------------------- step b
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


def shift_trajectory(trajectory: Trajectory, shift_m) -> Trajectory:
    """The trajectory with every nozzle position moved by ``shift_m`` ((3,) m, camera frame)."""
    return replace(trajectory,
                   position_m=trajectory.position_m + np.asarray(shift_m, dtype=np.float64))


def _iou(a: np.ndarray, b: np.ndarray) -> float:
    union = np.count_nonzero(a | b)
    return np.count_nonzero(a & b) / union if union else 0.0


def _best(values: np.ndarray, scores: np.ndarray) -> float:
    # IoU is piecewise constant over a cloud; take the middle of the best plateau.
    top = np.flatnonzero(scores >= scores.max() - 1e-12)
    return float(values[top[len(top) // 2]])


def _plane_basis(samples: Samples) -> np.ndarray:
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


def calibrate_coverage(capture: Capture, *, normals: np.ndarray | None = None,
                       fit_rate: bool = False, min_thickness_um: float = 0.0,
                       fit_shift: bool = True, max_shift_m: float = MAX_SHIFT_M
                       ) -> tuple[BetaGun | GaussianGun, Calibration]:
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
    post = capture.post
    if normals is None:
        normals = estimate_normals(post.points_m)
    samples = discretize(capture.trajectory, STEP_M)
    param = "sigma_m" if isinstance(gun0, GaussianGun) else "radius_m"
    v0 = float(getattr(gun0, param))
    cut_per_value = gun0.radius_m / v0          # R / sigma = 3 for the Gaussian's cut
    source = capture.path / "capture.json"

    def thick(gun, shift=None):
        moved = samples if shift is None else replace(
            samples, position_m=samples.position_m + shift)
        return thickness_um(gun, post.points_m, normals, moved)

    change = color_change(capture.pre, post)
    far = thick(replace(gun0, **{param: 1.5 * v0})) <= 0
    if far.sum() < max(50, 0.05 * len(post)):
        far = thick(gun0) <= 0
    if far.sum() >= max(50, 0.05 * len(post)):
        threshold = change_threshold(change, far)
    else:  # the spray covers (nearly) everything: learn the noise from the pre cloud
        noise = pre_noise_change(capture.pre)
        threshold = change_threshold(noise, np.ones(len(noise), dtype=bool))
    changed = change > threshold
    if not changed.any():
        raise InputError(source, "coverage calibration: no point of the post cloud changed "
                                 "color beyond sensor noise")
    iou_before = float(_iou(thick(gun0) > min_thickness_um, changed))

    # 1. shift and spread from the footprint geometry (thickness > 0 for every R at once)
    basis = _plane_basis(samples)
    reach = _Reach(post.points_m, normals, _thin(samples, SEARCH_STEP_M), gun0.height_m)

    def q_of(uv):
        return reach(uv @ basis)

    if fit_shift:
        spacing = float(np.median(cKDTree(post.points_m).query(post.points_m, k=2)[0][:, 1]))
        found = _shift_search(q_of, changed, gun0.radius_m, max_shift_m, spacing)
    else:
        found = [(np.zeros(2), float(_prefix_iou(q_of(np.zeros((1, 2))), changed,
                                                 gun0.radius_m / 3, 3 * gun0.radius_m)[1][0]))]
    # The refined fit, unless the real simulation says it matches worse than capture.json
    # (then the grid's node, then capture.json itself): the sharp IoU is too coarse to rank
    # fits a fraction of the point spacing apart, so it only guards.
    gun, shift, iou = gun0, np.zeros(3), iou_before
    for uv, r_cut in found[::-1]:
        g = replace(gun0, **{param: r_cut / cut_per_value})
        score = float(_iou(thick(g, uv @ basis) > min_thickness_um, changed))
        if score >= iou_before:
            gun, shift, iou = g, uv @ basis, score
            break

    if min_thickness_um > 0:
        # 2. the footprint is now a film level: search the spread (and A) on the thickness
        def search(values, make):
            scores = np.array([_iou(thick(make(v), shift) > min_thickness_um, changed)
                               for v in pbar(values, desc=f"calibrate {capture.meta.id}",
                                             leave=False)])
            return _best(values, scores), float(scores.max())

        def fit_spread(g):
            coarse_v = np.geomspace(v0 / 3, v0 * 3, 41)
            v, _ = search(coarse_v, lambda x: replace(g, **{param: x}))
            step = coarse_v[1] / coarse_v[0]
            return search(np.geomspace(v / step, v * step, 21),
                          lambda x: replace(g, **{param: x}))

        v, iou = fit_spread(gun0)
        gun = replace(gun0, **{param: v})
        if fit_rate:
            base = thick(gun, shift)  # thickness is linear in A: rescale one simulation
            scales = np.geomspace(0.01, 100, 161)
            scores = np.array([_iou(base * s > min_thickness_um, changed) for s in scales])
            if scores.max() > iou:
                gun = replace(gun, rate_um_s=gun.rate_um_s * _best(scales, scores))
                v, iou = fit_spread(gun)
                gun = replace(gun, **{param: v})
    return gun, Calibration(capture=capture.meta.id, parameter=param, value_before=v0,
                            value_after=float(getattr(gun, param)),
                            rate_um_s_before=float(gun0.rate_um_s),
                            rate_um_s_after=float(gun.rate_um_s), iou_before=iou_before,
                            iou_after=iou, color_threshold=threshold,
                            changed_points=int(changed.sum()),
                            shift_m=tuple(float(x) for x in shift))


# --------------------------------------------------------------------------- dataset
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


def _capture_rows(capture: Capture, palette: Palette, calibrate: bool
                  ) -> tuple[dict, dict]:
    post = capture.post
    normals = estimate_normals(post.points_m)
    gun, calib, traj = capture.meta.gun, None, capture.trajectory
    if calibrate:
        gun, calib = calibrate_coverage(capture, normals=normals)
        traj = calib.apply(traj)
    t = capture_thickness_um(capture, gun=gun, trajectory=traj, normals=normals)
    keep = t > 0                                                        # Eq. 7-9
    pts = post.points_m[keep]
    base = capture.pre.colors[nearest_pre_index(capture.pre, pts)]      # Eq. 10
    painted = post.colors[keep]
    n = int(keep.sum())
    cols = {"capture": np.full(n, capture.meta.id, dtype=object),
            "x": pts[:, 0], "y": pts[:, 1], "z": pts[:, 2],
            "base_r": base[:, 0], "base_g": base[:, 1], "base_b": base[:, 2],
            "thickness_um": t[keep],
            "paint": np.full(n, capture.meta.paint, dtype=object),
            "paint_class": np.full(n, palette.code(capture.meta.paint,
                                                   source=capture.path / "capture.json"),
                                   dtype=np.int64),
            "painted_r": painted[:, 0], "painted_g": painted[:, 1], "painted_b": painted[:, 2]}
    info = {"path": str(capture.path), "post_points": len(post), "painted_points": n,
            "gun": gun_to_dict(gun), "calibration": calib.to_dict() if calib else None}
    return cols, info


def dataset_simulation(capture: Capture, dataset_attrs: dict | None
                       ) -> tuple[BetaGun | GaussianGun, Trajectory]:
    """The gun and trajectory a dataset simulated this capture with (step b applied, if it
    was calibrated); capture.json's gun and the recorded trajectory when the dataset does not
    know the capture.

    Args:
        capture: a loaded capture.
        dataset_attrs: ``df.attrs["spcp"]`` of a :func:`build_dataset` / :func:`read_dataset`
            frame, or None.
    """
    from spcp.deposition import gun_from_dict

    info = ((dataset_attrs or {}).get("captures") or {}).get(capture.meta.id) or {}
    gun = capture.meta.gun
    if info.get("gun"):
        gun = gun_from_dict(info["gun"], source=f"dataset gun of {capture.meta.id}")
    calib = info.get("calibration") or {}
    return gun, shift_trajectory(capture.trajectory, calib.get("shift_m", (0.0, 0.0, 0.0)))


def calibration_summary(dataset_attrs: dict | None) -> dict | None:
    """Step b over a dataset's captures, for notes and captions.

    Args:
        dataset_attrs: ``df.attrs["spcp"]`` of a dataset frame, or None.
    Returns:
        ``{"captures", "calibrated", "iou_before", "iou_after", "shift_mm_mean",
        "shift_mm_max"}`` (IoU means over the calibrated captures; |shift| in mm), or None
        when no capture was calibrated.
    """
    infos = ((dataset_attrs or {}).get("captures") or {}).values()
    cals = [i["calibration"] for i in infos if i.get("calibration")]
    if not cals:
        return None
    shift_mm = [1e3 * float(np.linalg.norm(c.get("shift_m", (0.0, 0.0, 0.0)))) for c in cals]
    return {"captures": len(infos), "calibrated": len(cals),
            "iou_before": float(np.mean([c["iou_before"] for c in cals])),
            "iou_after": float(np.mean([c["iou_after"] for c in cals])),
            "shift_mm_mean": float(np.mean(shift_mm)), "shift_mm_max": float(max(shift_mm))}


def split_labels(n: int, seed: int) -> np.ndarray:
    """Seeded random 0.9 / 0.05 / 0.05 train / val / test labels for n rows (Sec. 2.4)."""
    n_train = int(round(SPLIT_FRACTIONS[0] * n))
    n_val = int(round(SPLIT_FRACTIONS[1] * n))
    labels = np.empty(n, dtype=object)
    order = np.random.default_rng(seed).permutation(n)
    labels[order[:n_train]] = SPLITS[0]
    labels[order[n_train:n_train + n_val]] = SPLITS[1]
    labels[order[n_train + n_val:]] = SPLITS[2]
    return labels


def build_dataset(captures: list[Capture], *, seed: int = 0, calibrate: bool = False,
                  palette: Palette | None = None) -> tuple[pd.DataFrame, Normalization]:
    """The Eq. 7-13 dataset of one or more captures.

    Args:
        captures: loaded captures (ids must be unique).
        seed: seed of the train/val/test split (numpy ``default_rng``).
        calibrate: fit each capture's coverage first (:func:`calibrate_coverage`: the aim
            shift and the spread); the thickness then comes from the fitted gun and the
            shifted trajectory (:func:`dataset_simulation` gives both back).
        palette: paint registry for ``paint_class`` (default palette if None).
    Returns:
        The frame (columns :data:`COLUMNS`, a row per painted post point, captures in the
        order given, points in file order) and the thickness normalization over all of them.
        ``df.attrs["spcp"]`` holds the seed and per-capture details (gun used, calibration
        with shift and IoU before and after), which :func:`write_dataset` stores.
    Raises:
        InputError: duplicate capture ids, a spray that misses its cloud, calibration failure.
    """
    palette = palette or load_palette()
    if not captures:
        raise InputError(None, "no captures given")
    parts, infos = [], {}
    for cap in pbar(captures, desc="captures", unit="capture"):
        if cap.meta.id in infos:
            raise InputError(cap.path / "capture.json",
                             f"capture id '{cap.meta.id}' appears twice in the dataset")
        cols, infos[cap.meta.id] = _capture_rows(cap, palette, calibrate)
        parts.append(cols)
    merged = {k: np.concatenate([p[k] for p in parts]) for k in parts[0]}
    thick = merged["thickness_um"]
    norm = Normalization(float(thick.min()), float(thick.max()))
    merged["thickness_norm"] = norm.normalize(thick)                    # Eq. 11
    merged["split"] = split_labels(len(thick), seed)
    df = pd.DataFrame({c: merged[c] for c in COLUMNS})
    for c in ("capture", "paint", "split"):
        df[c] = df[c].astype(str)
    df.attrs["spcp"] = {"seed": int(seed), "captures": infos}
    return df, norm


def write_dataset(path: str | os.PathLike, df: pd.DataFrame, norm: Normalization,
                  palette: Palette) -> None:
    """Write the dataset as one Parquet file, atomically.

    The schema metadata key ``b"spcp"`` holds JSON: format, normalization, palette, and
    ``df.attrs["spcp"]`` (seed, per-capture gun and calibration).
    """
    import pyarrow as pa
    import pyarrow.parquet as pq

    missing = [c for c in COLUMNS if c not in df.columns]
    if missing:
        raise ValueError(f"dataset frame lacks columns {missing}")
    frame = df[COLUMNS].copy()
    frame.attrs = {}
    table = pa.Table.from_pandas(frame, preserve_index=False)
    meta = {"format": FORMAT, "normalization": norm.to_dict(),
            "palette": json.loads(palette.to_json()), **df.attrs.get("spcp", {})}
    schema_meta = dict(table.schema.metadata or {})
    schema_meta[b"spcp"] = json.dumps(meta, sort_keys=True).encode("utf-8")
    table = table.replace_schema_metadata(schema_meta)
    with atomic_path(path) as tmp:
        pq.write_table(table, tmp)


def read_dataset(path: str | os.PathLike) -> tuple[pd.DataFrame, Normalization, Palette]:
    """Read a dataset written by :func:`write_dataset`.

    Returns:
        The frame (``attrs["spcp"]`` restored), its normalization and palette.
    Raises:
        InputError: missing file, not Parquet, not an spcp dataset, columns missing.
    """
    import pyarrow as pa
    import pyarrow.parquet as pq

    p = Path(path)
    if not p.is_file():
        raise InputError(p, "no such file")
    try:
        table = pq.read_table(p)
    except (pa.ArrowException, OSError) as e:
        raise InputError(p, f"not a Parquet file ({str(e).splitlines()[0][:80]})") from None
    raw = (table.schema.metadata or {}).get(b"spcp")
    try:
        meta = json.loads(raw)
        if meta.get("format") != FORMAT:
            raise ValueError(meta.get("format"))
        norm = Normalization.from_dict(meta["normalization"])
        palette = Palette.from_json(json.dumps(meta["palette"]))
    except (TypeError, ValueError, KeyError, AttributeError):
        raise InputError(p, f"not an spcp dataset (no valid '{FORMAT}' metadata)") from None
    missing = [c for c in COLUMNS if c not in table.column_names]
    if missing:
        raise InputError(p, f"dataset lacks columns {', '.join(missing)}")
    df = table.select(COLUMNS).to_pandas()
    df.attrs["spcp"] = {k: v for k, v in meta.items()
                        if k not in ("format", "normalization", "palette")}
    return df, norm, palette
