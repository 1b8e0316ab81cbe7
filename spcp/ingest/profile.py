"""Spray-profile calibration: the gun that leaves the film the colors show (step b, further).

:func:`spcp.ingest.coverage.calibrate_coverage` matches only the footprint (an aim shift and the
cone's radius). Here the whole film is fitted to the color change between pre and post: per capture
the aim (an in-plane shift of the path, as :func:`spcp.ingest.coverage.shift_trajectory`), and per
gun the footprint's two radii and orientation (:class:`spcp.physics.guns.EllipticBetaGun`; one
radius, a round :class:`~spcp.physics.guns.BetaGun`, with ``elliptic=False``) and the profile
exponent beta of Eq. 5 (or, with ``knots``, a measured non-increasing radial profile in its
place; :mod:`spcp.ingest.profile_shape` lays the shape parameters out). The film enters through a nuisance color model, per paint and per
channel, on linearized sRGB (Eq. 1 with coth)::

    R_c(t) = KM(R_g,c, R_inf,c, S_c t)

with R_g,c the nearest pre point's color (Eq. 10), R_inf,c the masstone and S_c the
scattering; K_c / S_c follows from R_inf,c. Only S_c t enters, so S and the absolute flow are
exactly degenerate: **absolute flow is not identifiable from color alone, relative flows are**.
Hence

- :func:`fit_profile` (one capture): the flow is capture.json's rate; S absorbs any error.
- :func:`fit_profiles` (pooled): captures whose capture.json guns are the same gun
  (:func:`spcp.physics.guns.same_gun_entry`, independent of the calibration height) share the
  footprint's shape and exponent; each keeps its own aim and flow; the paint model is shared per
  paint. Within each set of captures sharing a gun and a paint, the geometric-mean flow is anchored
  at capture.json's rate, so only relative flows are fitted. With ``size`` (the dataset's
  ``profile-size``) each capture's footprint also takes a scale of its own, their geometric
  mean over the gun pinned at 1.

The fits are scipy's ``least_squares`` (trust-region reflective, bounds, x_scale), starting
from the coverage calibration's aim and radius, with a slightly elliptical footprint at one or
more starts of its orientation (:data:`ROLL_STARTS_DEG`). Points are subsampled: the changed region (up to
:data:`MAX_CHANGED`), a ring around it and some far points.
"""
from __future__ import annotations

import math
from dataclasses import dataclass, replace
from typing import Sequence

import numpy as np

from spcp._plumbing.progress import pbar
from spcp.ingest.capture import Capture
from spcp.ingest.coverage import (STEP_M, calibrate_coverage, color_change, nearest_pre_index,
                                  plane_basis, region_iou, shift_trajectory)
from spcp.ingest.normals import estimate_normals
from spcp.ingest.profile_shape import RADIAL_KNOTS, ShapeLayout
from spcp.physics.color import linear_to_srgb, srgb_to_linear
from spcp.physics.deposition import thickness_um
from spcp.physics.guns import BetaGun, GaussianGun, Gun, gun_from_dict, gun_to_dict, same_gun_entry
from spcp.physics.kubelka_munk import layer_reflectance
from spcp.physics.trajectory import Samples, Trajectory, discretize

MAX_CHANGED = 6000            # changed points kept for the fit (random, seeded)


MAX_RING = 1500               # unchanged points inside the nominal cone widened by half


MAX_FAR = 500                 # points beyond it (the film must stay zero there)


AIM_BOUND_MM = 6.0            # aim refined within +-6 mm of the coverage calibration's


FLOW_BOUNDS = (0.5, 2.0)      # relative flow of one capture in a pooled fit


#: with ``size`` (the dataset's ``profile-size``): each capture's footprint scaled by a factor
#: of its own within this bound (their geometric mean pinned at 1 per gun)
SIZE_BOUND = 1.15


#: starts of the footprint's orientation. One suffices with the doubled-angle parametrization
#: (measured: 0, 60 and 120 deg gave the same fit, to 0.8 deg of roll, on 7 booth captures of
#: groups A and B, at 3x the time); pass more to fit_profiles for a harder case.
ROLL_STARTS_DEG: tuple[float, ...] = (0.0,)


_ANCHOR_WEIGHT = 100.0        # residual weight pinning the geometric-mean flow (pooled)


# --------------------------------------------------------------------------- record
@dataclass(frozen=True)
class ProfileFit:
    """Result of fitting one capture's film to its color change.

    Attributes:
        capture: capture id.
        gun: the fitted gun, this capture's flow included (rate = capture.json's rate times
            :attr:`flow_factor`); what the dataset simulates the capture with.
        pooled_gun: the shape shared by the captures of its gun, at capture.json's rate (the
            anchor) and this capture's calibration height; the model's gun.
        flow_factor: fitted flow relative to the anchor (1.0 in a per-capture fit).
        shift_m: (3,) translation of every nozzle position, m, camera frame, perpendicular to
            the mean spray axis.
        iou_before, iou_after: IoU of the simulated footprint (film > 0) and the changed
            region (as :mod:`spcp.ingest.coverage`), with capture.json's gun and path, and fitted.
        residual_before, residual_after: color RMS of the nuisance model (Eq. 24 norm, sRGB in
            [0, 1]) over the fit points, with capture.json's gun (the paint model fitted to
            it) and with the fitted gun.
        fit_points: points used in the fit; changed_points: post points counted as changed.
        color_threshold: the changed threshold, [0, 1] RGB distance.
        r_inf, s_per_um: the paint model, per channel (R_inf on linear sRGB, S in 1/um).
        pooled_with: ids of the captures that share the gun's shape (itself included).
    """

    capture: str
    gun: Gun
    pooled_gun: Gun
    flow_factor: float
    shift_m: tuple[float, float, float]
    iou_before: float
    iou_after: float
    residual_before: float
    residual_after: float
    fit_points: int
    changed_points: int
    color_threshold: float
    r_inf: tuple[float, float, float]
    s_per_um: tuple[float, float, float]
    pooled_with: tuple[str, ...] = ()

    def apply(self, trajectory: Trajectory) -> Trajectory:
        """The trajectory moved by :attr:`shift_m` (what the dataset's thickness used)."""
        return shift_trajectory(trajectory, self.shift_m)

    def to_dict(self) -> dict:
        return {"mode": "profile", "capture": self.capture, "gun": gun_to_dict(self.gun),
                "pooled_gun": gun_to_dict(self.pooled_gun),
                "flow_factor": float(self.flow_factor),
                "shift_m": [float(x) for x in self.shift_m],
                "iou_before": float(self.iou_before), "iou_after": float(self.iou_after),
                "residual_before": float(self.residual_before),
                "residual_after": float(self.residual_after),
                "fit_points": int(self.fit_points), "changed_points": int(self.changed_points),
                "color_threshold": float(self.color_threshold),
                "r_inf": [float(x) for x in self.r_inf],
                "s_per_um": [float(x) for x in self.s_per_um],
                "pooled_with": list(self.pooled_with)}

    @classmethod
    def from_dict(cls, d: dict) -> "ProfileFit":
        def three(v) -> tuple[float, float, float]:
            return (float(v[0]), float(v[1]), float(v[2]))

        return cls(capture=str(d["capture"]), gun=gun_from_dict(d["gun"], "profile gun"),
                   pooled_gun=gun_from_dict(d["pooled_gun"], "pooled gun"),
                   flow_factor=float(d["flow_factor"]), shift_m=three(d["shift_m"]),
                   iou_before=float(d["iou_before"]), iou_after=float(d["iou_after"]),
                   residual_before=float(d["residual_before"]),
                   residual_after=float(d["residual_after"]),
                   fit_points=int(d["fit_points"]), changed_points=int(d["changed_points"]),
                   color_threshold=float(d["color_threshold"]), r_inf=three(d["r_inf"]),
                   s_per_um=three(d["s_per_um"]),
                   pooled_with=tuple(str(i) for i in d.get("pooled_with", ())))


_R_LO, _R_HI = 1e-4, 1.0 - 1e-4


def paint_color(base_lin: np.ndarray, thickness_um: np.ndarray, r_inf: np.ndarray,
                s_per_um: np.ndarray) -> np.ndarray:
    """The nuisance model's sRGB of a layer over a base (Eq. 1 with coth, per channel).

    Args:
        base_lin: (N, 3) linear sRGB of the base (R_g).
        thickness_um: (N,) film, um.
        r_inf: (3,) masstone, linear sRGB, in (0, 1).
        s_per_um: (3,) scattering S, 1/um.
    Returns:
        (N, 3) sRGB in [0, 1].
    """
    r_inf = np.clip(np.asarray(r_inf, dtype=np.float64), _R_LO, _R_HI)
    ks = (1.0 - r_inf) ** 2 / (2.0 * r_inf)
    s = np.asarray(s_per_um, dtype=np.float64)
    rg = np.clip(base_lin, 0.0, 1.0)
    r = layer_reflectance(ks * s, s, np.asarray(thickness_um)[:, None], rg)
    return linear_to_srgb(r)


def _color_x0(obs_srgb: np.ndarray, thickness: np.ndarray) -> np.ndarray:
    """Start of the paint model: R_inf from the most covered points' color, S t ~ 1 at them."""
    top = thickness >= np.quantile(thickness, 0.95) if (thickness > 0).any() else \
        np.ones(len(thickness), dtype=bool)
    r_inf = np.clip(srgb_to_linear(obs_srgb[top]).mean(axis=0), 0.01, 0.99)
    t_ref = max(float(np.median(thickness[top])), 1e-6)
    return np.concatenate([np.log(r_inf / (1 - r_inf)), np.full(3, np.log(1.0 / t_ref))])


def _color_params(x: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(6,) unconstrained -> R_inf (3,) via a logistic, S (3,) via exp."""
    return 1.0 / (1.0 + np.exp(-x[:3])), np.exp(x[3:6])


_COLOR_BOUNDS = (np.array([-9.0] * 3 + [-25.0] * 3), np.array([9.0] * 3 + [10.0] * 3))


# --------------------------------------------------------------------------- one capture's data
@dataclass
class _Data:
    """One capture prepared for the fit: the subsampled points, their colors and the path."""

    capture: Capture
    normals: np.ndarray          # (N', 3) post normals
    samples: Samples
    basis: np.ndarray            # (2, 3) in-plane directions
    changed: np.ndarray          # (N',) bool
    threshold: float
    start_shift: np.ndarray      # (3,) coverage calibration's shift
    start_radius_m: float        # coverage calibration's radius (cut radius for a Gaussian)
    idx: np.ndarray              # fit point indices into post
    base_lin: np.ndarray         # (n, 3)
    obs: np.ndarray              # (n, 3) sRGB
    cache: dict

    @property
    def gun0(self):
        return self.capture.meta.gun

    @property
    def height_m(self) -> float:
        return float(self.gun0.height_m)

    def film(self, gun, shift: np.ndarray, idx: np.ndarray | None = None) -> np.ndarray:
        """Simulated film (um) on the fit points, or on the post points ``idx``."""
        pts = self.capture.post.points_m
        moved = replace(self.samples, position_m=self.samples.position_m + shift)
        sel = self.idx if idx is None else idx
        return thickness_um(gun, pts[sel], self.normals[sel], moved)

    def footprint_iou(self, gun, shift: np.ndarray) -> float:
        full = np.arange(len(self.capture.post))
        return region_iou(self.film(gun, shift, full) > 0, self.changed)


def _prepare(capture: Capture, normals: np.ndarray | None, seed: int,
             exclude: np.ndarray | None = None) -> _Data:
    normals = estimate_normals(capture.post.points_m) if normals is None else normals
    cov_gun, cal = calibrate_coverage(capture, normals=normals)
    post = capture.post
    change = color_change(capture.pre, post)
    changed = change > cal.color_threshold
    samples = discretize(capture.trajectory, STEP_M)
    shift = np.asarray(cal.shift_m, dtype=np.float64)
    moved = replace(samples, position_m=samples.position_m + shift)
    wide = BetaGun(rate_um_s=1.0, radius_m=1.5 * cov_gun.radius_m, height_m=cov_gun.height_m)
    near = thickness_um(wide, post.points_m, normals, moved) > 0
    rng = np.random.default_rng(seed)

    def pick(mask: np.ndarray, n: int) -> np.ndarray:
        i = np.flatnonzero(mask)
        return np.sort(rng.choice(i, n, replace=False)) if len(i) > n else i

    keep = np.ones(len(post), dtype=bool) if exclude is None else ~np.asarray(exclude, bool)
    idx = np.concatenate([pick(changed & keep, MAX_CHANGED),
                          pick(near & ~changed & keep, MAX_RING),
                          pick(~near & ~changed & keep, MAX_FAR)])
    base = capture.pre.colors[nearest_pre_index(capture.pre, post.points_m[idx])]   # Eq. 10
    return _Data(capture, normals, samples, plane_basis(samples), changed,
                 float(cal.color_threshold), shift, float(cov_gun.radius_m), idx,
                 srgb_to_linear(base), post.colors[idx], {})


def _start_beta(gun) -> float:
    if isinstance(gun, GaussianGun):   # R = 3 sigma: (1 - r^2/R^2)^(b-1) ~ exp(-r^2/2 sigma^2)
        return 1.0 + 4.5
    return float(getattr(gun, "beta", 2.0))


# --------------------------------------------------------------------------- the fit
class _Problem:
    """The residual of one gun group: shape (shared), per capture aim (2, mm), ln flow and
    (with ``size``, pooled only) ln footprint scale, per paint the color model (6);
    residuals are sRGB differences of the fit points."""

    def __init__(self, data: list[_Data], elliptic: bool, fit_flow: bool,
                 kappa: bool = False, knots: int = 0, size: bool = False):
        self.data = data
        self.elliptic, self.kappa = elliptic, kappa and elliptic
        self.layout = ShapeLayout(elliptic, self.kappa, knots if elliptic else 0)
        self.n_shape = self.layout.n
        self.fit_flow = fit_flow
        self.paints = sorted({d.capture.meta.paint for d in data})
        self.size = bool(size and fit_flow and len(data) > 1)
        self.n_cap = (3 if fit_flow else 2) + (1 if self.size else 0)
        self.o_cap = self.n_shape
        self.o_paint = self.o_cap + self.n_cap * len(data)
        self.n = self.o_paint + 6 * len(self.paints)
        self.rows = [3 * len(d.idx) for d in data]
        self.n_anchor = len(self.paints) if fit_flow and len(data) > 1 else 0
        self.n_anchor_rows = self.n_anchor + (1 if self.size else 0)

    def split(self, x: np.ndarray):
        shape = x[:self.n_shape]
        caps = x[self.o_cap:self.o_paint].reshape(len(self.data), self.n_cap)
        colors = {p: x[self.o_paint + 6 * i:self.o_paint + 6 * i + 6]
                  for i, p in enumerate(self.paints)}
        return shape, caps, colors

    def flows(self, caps: np.ndarray) -> np.ndarray:
        """Relative flows with each paint's geometric mean pinned at 1."""
        if not self.fit_flow:
            return np.ones(len(self.data))
        lf = caps[:, 2].copy()
        for p in self.paints:
            m = np.array([d.capture.meta.paint == p for d in self.data])
            lf[m] -= lf[m].mean()
        return np.exp(lf)

    def sizes(self, caps: np.ndarray) -> np.ndarray:
        """ln footprint scale per capture, their mean over the group pinned at 0."""
        if not self.size:
            return np.zeros(len(self.data))
        return caps[:, 3] - caps[:, 3].mean()

    def capture_shape(self, shape: np.ndarray, ln_size: float) -> np.ndarray:
        """The shape with its mean radius scaled by exp(ln_size) (its first parameter is
        ln tan of the mean radius)."""
        if not ln_size:
            return shape
        out = np.array(shape, dtype=np.float64)
        out[0] += ln_size
        return out

    def capture_film(self, i: int, shape: np.ndarray, caps: np.ndarray) -> np.ndarray:
        """Capture i's film at flow 1: the shared shape at its own scale, its own aim."""
        return self.film(i, self.capture_shape(shape, float(self.sizes(caps)[i])), caps[i, :2])

    def shift(self, d: _Data, uv_mm: np.ndarray) -> np.ndarray:
        return d.start_shift + (uv_mm / 1e3) @ d.basis

    def film(self, i: int, shape: np.ndarray, uv_mm: np.ndarray) -> np.ndarray:
        """Film at capture.json's rate (flow 1) on the fit points, cached per parameters."""
        d = self.data[i]
        key = tuple(np.round(np.concatenate([shape, uv_mm]), 12))
        hit = d.cache.get(key)
        if hit is None:
            hit = d.film(self.layout.gun(shape, d.height_m, float(d.gun0.rate_um_s)),
                         self.shift(d, uv_mm))
            if len(d.cache) > 8:
                d.cache.clear()
            d.cache[key] = hit
        return hit

    def residual(self, x: np.ndarray) -> np.ndarray:
        shape, caps, colors = self.split(x)
        flows = self.flows(caps)
        out = []
        for i, d in enumerate(self.data):
            t = flows[i] * self.capture_film(i, shape, caps)
            r_inf, s = _color_params(colors[d.capture.meta.paint])
            out.append((paint_color(d.base_lin, t, r_inf, s) - d.obs).ravel())
        if self.n_anchor:   # the raw ln flows' mean per paint near 0 (the gauge), weakly
            for p in self.paints:
                m = np.array([d.capture.meta.paint == p for d in self.data])
                out.append(np.array([_ANCHOR_WEIGHT * caps[m, 2].mean()]))
        if self.size:       # the same for the raw ln scales over the group
            out.append(np.array([_ANCHOR_WEIGHT * caps[:, 3].mean()]))
        return np.concatenate(out)

    def sparsity(self):
        from scipy.sparse import lil_matrix

        rows = sum(self.rows) + self.n_anchor_rows
        sp = lil_matrix((rows, self.n), dtype=np.int8)
        r0 = 0
        for i, d in enumerate(self.data):
            r1 = r0 + self.rows[i]
            sp[r0:r1, :self.n_shape] = 1
            sp[r0:r1, self.o_cap + self.n_cap * i:self.o_cap + self.n_cap * (i + 1)] = 1
            j = self.o_paint + 6 * self.paints.index(d.capture.meta.paint)
            sp[r0:r1, j:j + 6] = 1
            r0 = r1
        for k, p in enumerate(self.paints[:self.n_anchor]):
            for i, d in enumerate(self.data):
                if d.capture.meta.paint == p:
                    sp[r0 + k, self.o_cap + self.n_cap * i + 2] = 1
        if self.size:
            for i in range(len(self.data)):
                sp[r0 + self.n_anchor, self.o_cap + self.n_cap * i + 3] = 1
        return sp

    def bounds(self, tan_start: float) -> tuple[np.ndarray, np.ndarray]:
        s_lo, s_hi = self.layout.bounds(tan_start)
        c_lo = [-AIM_BOUND_MM] * 2 + ([math.log(FLOW_BOUNDS[0])] if self.fit_flow else []) \
            + ([-math.log(SIZE_BOUND)] if self.size else [])
        c_hi = [AIM_BOUND_MM] * 2 + ([math.log(FLOW_BOUNDS[1])] if self.fit_flow else []) \
            + ([math.log(SIZE_BOUND)] if self.size else [])
        lo = np.concatenate([s_lo, np.tile(c_lo, len(self.data)),
                             np.tile(_COLOR_BOUNDS[0], len(self.paints))])
        hi = np.concatenate([s_hi, np.tile(c_hi, len(self.data)),
                             np.tile(_COLOR_BOUNDS[1], len(self.paints))])
        return lo, hi

    def x_scale(self) -> np.ndarray:
        s = self.layout.x_scale()
        c = [0.5, 0.5] + ([0.03] if self.fit_flow else []) + ([0.03] if self.size else [])
        return np.concatenate([s, np.tile(c, len(self.data)), np.tile([0.5] * 6,
                                                                      len(self.paints))])


def _lsq(fun, x0, lo, hi, x_scale, sparsity=None, max_nfev: int = 200):
    from scipy.optimize import least_squares

    x0 = np.clip(x0, lo + 1e-9 * (hi - lo), hi - 1e-9 * (hi - lo))
    return least_squares(fun, x0, bounds=(lo, hi), x_scale=x_scale, method="trf",
                         diff_step=1e-4, jac_sparsity=sparsity, max_nfev=max_nfev,
                         xtol=1e-8, ftol=1e-9)


def _rms(res: np.ndarray, n_rows: int) -> float:
    """Eq. 24's norm over the colour rows of a residual: sqrt(mean_n |d_n|^2)."""
    return float(np.sqrt(np.sum(res[:n_rows] ** 2) / (n_rows / 3)))


def _colors_only(prob: _Problem, x: np.ndarray) -> np.ndarray:
    """The paint models fitted with the geometry held at ``x`` (cheap: the film is cached)."""
    lo, hi = _COLOR_BOUNDS
    for k in range(len(prob.paints)):
        j = prob.o_paint + 6 * k

        def fun(c, j=j):
            y = x.copy()
            y[j:j + 6] = c
            return prob.residual(y)

        x = x.copy()
        x[j:j + 6] = _lsq(fun, x[j:j + 6], lo, hi, np.full(6, 0.5), max_nfev=100).x
    return x


def _initial_colors(prob: _Problem, x: np.ndarray) -> np.ndarray:
    shape, caps, _ = prob.split(x)
    for k, p in enumerate(prob.paints):
        members = [i for i, d in enumerate(prob.data) if d.capture.meta.paint == p]
        t = np.concatenate([prob.capture_film(i, shape, caps) for i in members])
        obs = np.concatenate([prob.data[i].obs for i in members])
        x[prob.o_paint + 6 * k:prob.o_paint + 6 * k + 6] = _color_x0(obs, t)
    return _colors_only(prob, x)


def _solve(prob: _Problem, x_start: list[np.ndarray], tan_start: float,
           max_nfev: int) -> np.ndarray:
    """The best of least_squares from each start (colors fitted to each start first)."""
    lo, hi = prob.bounds(tan_start)
    sparsity = prob.sparsity() if len(prob.data) > 1 else None
    best = None
    for x0 in x_start:
        x0 = _initial_colors(prob, np.clip(x0, lo, hi))
        res = _lsq(prob.residual, x0, lo, hi, prob.x_scale(), sparsity, max_nfev)
        if best is None or res.cost < best.cost:
            best = res
    assert best is not None
    return best.x


def _group_records(prob: _Problem, x: np.ndarray, before: dict[str, tuple[float, float]]
                   ) -> dict[str, ProfileFit]:
    shape, caps, colors = prob.split(x)
    flows = prob.flows(caps)
    sizes = prob.sizes(caps)
    res = prob.residual(x)
    out, r0 = {}, 0
    ids = tuple(d.capture.meta.id for d in prob.data)
    for i, d in enumerate(prob.data):
        n = prob.rows[i]
        rate0 = float(d.gun0.rate_um_s)
        gun = prob.layout.gun(prob.capture_shape(shape, float(sizes[i])), d.height_m,
                              rate0 * float(flows[i]))
        pooled = prob.layout.gun(shape, d.height_m, rate0)
        shift = prob.shift(d, caps[i, :2])
        r_inf, s = _color_params(colors[d.capture.meta.paint])
        cid = d.capture.meta.id
        out[cid] = ProfileFit(
            capture=cid, gun=gun, pooled_gun=pooled, flow_factor=float(flows[i]),
            shift_m=(float(shift[0]), float(shift[1]), float(shift[2])),
            iou_before=before[cid][0], iou_after=d.footprint_iou(gun, shift),
            residual_before=before[cid][1], residual_after=_rms(res[r0:r0 + n], n),
            fit_points=len(d.idx), changed_points=int(d.changed.sum()),
            color_threshold=d.threshold, r_inf=(float(r_inf[0]), float(r_inf[1]),
                                                float(r_inf[2])),
            s_per_um=(float(s[0]), float(s[1]), float(s[2])),
            pooled_with=ids if len(ids) > 1 else ())
        r0 += n
    return out


def _before(d: _Data) -> tuple[float, float]:
    """IoU and nuisance-model residual with capture.json's gun and path as recorded."""
    gun0 = d.gun0
    t = thickness_um(gun0, d.capture.post.points_m[d.idx], d.normals[d.idx], d.samples)
    x = _color_x0(d.obs, t)

    def fun(c):
        return (paint_color(d.base_lin, t, *_color_params(c)) - d.obs).ravel()

    c = _lsq(fun, x, *_COLOR_BOUNDS, np.full(6, 0.5), max_nfev=100).x
    return d.footprint_iou(gun0, np.zeros(3)), _rms(fun(c), 3 * len(d.idx))


def _starts(prob: _Problem, data: list[_Data], shapes: Sequence[np.ndarray] | None,
            roll_starts_deg: Sequence[float] = ROLL_STARTS_DEG
            ) -> tuple[list[np.ndarray], float]:
    tans = [d.start_radius_m / d.height_m for d in data]
    tan_start = float(np.median(tans))
    beta = float(np.median([_start_beta(d.gun0) for d in data]))
    elliptic = prob.elliptic
    if shapes is None:
        rolls = tuple(roll_starts_deg) if elliptic else (0.0,)
        shapes = [prob.layout.x0(tan_start, 1.0, beta, r) for r in rolls]
    starts = []
    for s in shapes:
        x = np.zeros(prob.n)
        x[:prob.n_shape] = s
        starts.append(x)
    return starts, tan_start


def fit_profile(capture: Capture, *, normals: np.ndarray | None = None,
                elliptic: bool = True, seed: int = 0, max_nfev: int = 200,
                roll_starts_deg: Sequence[float] = ROLL_STARTS_DEG,
                kappa: bool = False, knots: int = 0) -> ProfileFit:
    """Fit one capture's aim, footprint shape and exponent to its color change.

    The flow is capture.json's rate (S absorbs any error in it; see the module text).

    Args:
        capture: a loaded capture.
        normals: (N', 3) post-cloud normals if already estimated.
        elliptic: fit an elliptical cone (default) or a round one.
        seed: seed of the point subsample.
        max_nfev: most residual evaluations per start of ``least_squares``.
        roll_starts_deg: starts of the footprint's orientation (the best fit is kept).
    Returns:
        The :class:`ProfileFit`.
    Raises:
        InputError: nothing changed color beyond sensor noise (from the coverage step).
    """
    return fit_profiles([capture], normals=None if normals is None else [normals],
                        elliptic=elliptic, seed=seed, max_nfev=max_nfev, pooled=False,
                        roll_starts_deg=roll_starts_deg, kappa=kappa,
                        knots=knots)[capture.meta.id]


def gun_groups(captures: Sequence[Capture]) -> list[list[int]]:
    """Indices of the captures whose capture.json guns are the same gun
    (:func:`spcp.physics.guns.same_gun_entry`, independent of the calibration height), first-seen order."""
    groups: list[list[int]] = []
    entries = [gun_to_dict(c.meta.gun) for c in captures]
    for i, e in enumerate(entries):
        for g in groups:
            if same_gun_entry(entries[g[0]], e):
                g.append(i)
                break
        else:
            groups.append([i])
    return groups


def fit_profiles(captures: Sequence[Capture], *, normals: Sequence[np.ndarray] | None = None,
                 elliptic: bool = True, seed: int = 0, max_nfev: int = 200,
                 pooled: bool = True, roll_starts_deg: Sequence[float] = ROLL_STARTS_DEG,
                 exclude: dict[str, np.ndarray] | None = None,
                 kappa: bool = False, knots: int = 0, size: bool = False
                 ) -> dict[str, ProfileFit]:
    """Fit the film of several captures, pooled per gun.

    Each capture is first fitted alone (:func:`fit_profile`'s problem); with ``pooled``,
    the captures of one gun (:func:`gun_groups`) are then refitted together from the median
    of their shapes: one footprint shape and exponent, per capture an aim and a relative
    flow, per paint a color model, and per (gun, paint) the geometric-mean flow anchored at
    capture.json's rate (absolute flow is not identifiable from color; relative flows are).

    Args:
        captures: loaded captures (unique ids).
        normals: per capture, (N', 3) post-cloud normals if already estimated.
        elliptic: fit an elliptical cone (default) or a round one.
        seed: seed of the point subsample.
        max_nfev: most residual evaluations per start of ``least_squares``.
        pooled: refit per gun (False: every capture alone, flow at capture.json's rate).
        roll_starts_deg: starts of the footprint's orientation in the per-capture fits.
        exclude: capture id -> (N',) bool, post points the fit must not use (e.g. the rows
            a model will be scored on, so that the calibration never sees their colors);
            the changed region itself (and so the start of the fit) still uses every point.
        kappa: (elliptic only) fit the flexible radial profile, the beta cone times a
            Gaussian factor exp(-kappa rho^2) (:class:`spcp.physics.guns.EllipticBetaGun`'s
            ``kappa``), for sprays whose profile a beta shape cannot follow.
        knots: (elliptic only) with n > 0, fit the measured radial profile instead of the
            beta exponent: a non-increasing piecewise-linear function of the normalized
            elliptical radius rho through n knots evenly spaced inside the edge
            (:class:`spcp.physics.guns.EllipticBetaGun`'s ``knots``, with beta 1), by the same
            color-residual least squares (pooled per gun like the shape; :data:`RADIAL_KNOTS`
            is the dataset's ``profile-radial``).
        size: (pooled only) each capture's footprint scaled by a factor of its own, within
            :data:`SIZE_BOUND`, their geometric mean over the gun pinned at 1 (as the flows'
            per paint): a spraying whose rim lies farther out or nearer in than its gun's
            (the dataset's ``profile-size``). The pooled gun (the model's) is the shared shape.
    Returns:
        Capture id -> :class:`ProfileFit`, in the order given.
    Raises:
        InputError: a capture with no changed point (from the coverage step).
    """
    data = [_prepare(c, None if normals is None else normals[i], seed,
                     None if exclude is None else exclude.get(c.meta.id))
            for i, c in enumerate(pbar(captures, desc="profile: prepare", leave=False))]
    before = {d.capture.meta.id: _before(d) for d in data}
    single: dict[str, ProfileFit] = {}
    shapes: dict[str, np.ndarray] = {}
    for d in pbar(data, desc="profile: per capture", leave=False):
        prob = _Problem([d], elliptic, fit_flow=False, kappa=kappa, knots=knots)
        starts, tan_start = _starts(prob, [d], None, roll_starts_deg)
        x = _solve(prob, starts, tan_start, max_nfev)
        shapes[d.capture.meta.id] = x[:prob.n_shape]
        single.update(_group_records(prob, x, before))
    if not pooled:
        return single
    out: dict[str, ProfileFit] = {}
    for g in gun_groups(captures):
        members = [data[i] for i in g]
        if len(members) == 1:
            out.update({members[0].capture.meta.id: single[members[0].capture.meta.id]})
            continue
        prob = _Problem(members, elliptic, fit_flow=True, kappa=kappa, knots=knots, size=size)
        s = np.stack([shapes[d.capture.meta.id] for d in members])
        starts, tan_start = _starts(prob, members, [np.median(s, axis=0)])
        for i, d in enumerate(members):   # each capture's own aim as its start
            sh = single[d.capture.meta.id].shift_m
            starts[0][prob.o_cap + prob.n_cap * i:prob.o_cap + prob.n_cap * i + 2] = \
                1e3 * (d.basis @ (np.asarray(sh) - d.start_shift))
        x = _solve(prob, starts, tan_start, max_nfev)
        out.update(_group_records(prob, x, before))
    return {c.meta.id: out[c.meta.id] for c in captures}
