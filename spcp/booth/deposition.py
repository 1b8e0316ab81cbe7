"""The booth's *true* film deposition: the paint that actually lands, unlike the nominal model.

``capture.json`` records a nominal :class:`spcp.physics.guns.BetaGun` (the paper's Eq. 5, a
round cone with a parabolic profile). The booth's gun sprays something else, as a real one
does, so that the simulated thickness of a capture never equals the actual one:

- an **elliptical** cone (edge half-angle tangents 0.30 and 0.26, major axis rolled 25 deg
  about the spray axis) with a **three-Gaussian** profile (a dense core, a skirt and a thin
  overspray mist) tapered smoothly to zero at the edge, so the painted region has a rim;
- a transfer efficiency that falls with distance (overspray and solvent loss),
  ``exp(-(L - h_ref) / 0.4 m)``, which the nominal inverse-square law ignores;
- per spraying, a **flow rate** off by a few percent (sigma 4 %), a **nozzle position** error
  (sigma 1 mm per axis) and an **axis tilt** (sigma 1 deg), constant during that spraying.

The geometry is the same flux-per-solid-angle transport as Eq. 5 in its consistent form:
a point at distance L, angle theta off the axis and incidence gamma receives

    q = A g(rho) (h_ref / L)^2 cos(gamma) / cos(theta)^3 exp(-(L - h_ref) / l_loss)

with rho the elliptical off-axis coordinate (1 at the cone's edge). On a plane square to the
gun at h_ref this is A g(rho). For recovery tests a pattern may instead be a plain elliptical
beta cone (``profile_beta``) without distance loss (``loss_length_m=math.inf``): then it is
exactly :class:`spcp.physics.guns.EllipticBetaGun` (tests/test_booth_beta_truth.py). Film thickness
is the sum of q dt over the trajectory's samples (Eq. 6), all points at once.
"""
from __future__ import annotations

from dataclasses import dataclass, field, replace
from typing import Callable

import numpy as np

from spcp.physics.guns import pattern_frame
from spcp.physics.trajectory import Trajectory, discretize

#: Arc-length step of the true integration, m (finer than the simulator's default 1 mm).
TRUE_STEP_M = 0.5e-3
_CHUNK_SAMPLES = 32        # poses per culling block (16 mm of path at TRUE_STEP_M)
_CHUNK_ELEMENTS = 1 << 19  # poses x points per numpy block


@dataclass(frozen=True)
class SprayPattern:
    """The booth gun's actual spray cone (a modelling choice, see the module text).

    Attributes:
        rate_um_s: A, film rate on the axis on a plane square to the gun at ``h_ref_m``, um/s.
        h_ref_m: reference distance of ``rate_um_s``, m.
        tan_major, tan_minor: tangents of the cone edge's half angles along its two axes.
        roll_deg: angle of the major axis about the spray axis from the camera-x direction.
        weights, sigmas: the Gaussians of the profile g(rho) = sum w exp(-rho^2 / 2 s^2)
            (1 - rho^2)^2, rho = 1 at the edge; the weights add up to 1.
        loss_length_m: transfer efficiency exp(-(L - h_ref) / loss_length_m); ``math.inf``
            for no distance loss.
        flow_sigma: relative sigma of the flow rate from spraying to spraying.
        position_sigma_m: sigma of the nozzle position error per axis, m.
        tilt_sigma_deg: sigma of the spray axis error, deg.
        profile_beta: None (the default) for the three-Gaussian profile above; a number
            beta >= 1 for a plain beta cone instead, g(rho) = (1 - rho^2)^(beta - 1) with no
            taper (the profile of :class:`spcp.physics.guns.EllipticBetaGun`; for recovery tests
            whose true gun the nominal model family can express).
    """

    rate_um_s: float = 50.0
    h_ref_m: float = 0.16
    tan_major: float = 0.30
    tan_minor: float = 0.26
    roll_deg: float = 25.0
    weights: tuple[float, ...] = (0.62, 0.30, 0.08)
    sigmas: tuple[float, ...] = (0.20, 0.42, 1.0)
    loss_length_m: float = 0.40
    flow_sigma: float = 0.04
    position_sigma_m: float = 1.0e-3
    tilt_sigma_deg: float = 1.0
    profile_beta: float | None = None

    def profile(self, rho2: np.ndarray) -> np.ndarray:
        """g(rho) in [0, 1] at squared elliptical radius rho^2; 0 from the edge (rho = 1) on."""
        rho2 = np.asarray(rho2, dtype=float)
        if self.profile_beta is not None:
            inside = np.clip(1.0 - rho2, 0.0, None)
            return np.where(rho2 < 1.0, inside ** (self.profile_beta - 1.0), 0.0)
        g = sum(w * np.exp(-rho2 / (2.0 * s * s)) for w, s in zip(self.weights, self.sigmas))
        taper = np.clip(1.0 - rho2, 0.0, None) ** 2
        return g * taper


@dataclass(frozen=True)
class Spraying:
    """One spraying as it really happened.

    Attributes:
        paint: palette name of the paint.
        trajectory: the commanded path (what ``trajectory.csv`` records).
        pattern: the gun's actual cone.
        flow_factor: this spraying's flow rate relative to ``pattern.rate_um_s``.
        offset_m: (3,) nozzle position error, m, camera frame.
        tilt: (3, 3) rotation applied to the commanded spray axes.
    """

    paint: str
    trajectory: Trajectory
    pattern: SprayPattern = field(default_factory=SprayPattern)
    flow_factor: float = 1.0
    offset_m: np.ndarray = field(default_factory=lambda: np.zeros(3))
    tilt: np.ndarray = field(default_factory=lambda: np.eye(3))


def _rotation(rotvec: np.ndarray) -> np.ndarray:
    """Rodrigues: (3,) rotation vector, rad -> (3, 3) matrix."""
    angle = float(np.linalg.norm(rotvec))
    if angle == 0.0:
        return np.eye(3)
    k = rotvec / angle
    kx = np.array([[0, -k[2], k[1]], [k[2], 0, -k[0]], [-k[1], k[0], 0]])
    return np.eye(3) + np.sin(angle) * kx + (1 - np.cos(angle)) * kx @ kx


#: A true gun the project's simulation does not share: one tapered Gaussian (sigma 0.45 of
#: the edge radius) on an ellipse of edge tangents 0.28 x 0.25 rolled -40 deg; distance loss,
#: flow, aim and tilt errors as the default gun's. Fixed before it was first measured
#: (benchmarks/bench_heldout.py, the closed loop's foreign-gun case).
HELD_OUT_PATTERN = SprayPattern(weights=(1.0,), sigmas=(0.45,), tan_major=0.28, tan_minor=0.25,
                                roll_deg=-40.0)


def realize(paint: str, trajectory: Trajectory, rng: np.random.Generator,
            pattern: SprayPattern | None = None) -> Spraying:
    """Draw one spraying's flow, position and tilt errors.

    Args:
        paint: palette name.
        trajectory: the commanded path.
        rng: the random stream of this spraying.
        pattern: the gun (default :class:`SprayPattern`).
    Returns:
        The :class:`Spraying`.
    """
    pattern = pattern or SprayPattern()
    flow = 1.0 + pattern.flow_sigma * rng.standard_normal()
    offset = pattern.position_sigma_m * rng.standard_normal(3)
    tilt = _rotation(np.radians(pattern.tilt_sigma_deg) * rng.standard_normal(3))
    return Spraying(paint, trajectory, pattern, float(max(flow, 0.5)), offset, tilt)


def ideal(spraying: Spraying) -> Spraying:
    """The same spraying without flow, position or tilt error (for comparisons)."""
    return replace(spraying, flow_factor=1.0, offset_m=np.zeros(3), tilt=np.eye(3))


def _rate_pairs(pattern: SprayPattern, p: np.ndarray, n: np.ndarray, c: np.ndarray,
                a: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(pose index, point index, rate um/s) of every pose-point pair the cone reaches."""
    e1, e2 = pattern_frame(a, pattern.roll_deg)   # the core's axis convention
    # Coordinates of every point in every pose's frame, as (K, N) via matrix products.
    z = p @ a.T - np.sum(c * a, axis=1)
    x = p @ e1.T - np.sum(c * e1, axis=1)
    y = p @ e2.T - np.sum(c * e2, axis=1)
    with np.errstate(divide="ignore", invalid="ignore"):
        rho2 = ((x / z) / pattern.tan_major) ** 2 + ((y / z) / pattern.tan_minor) ** 2
    # The rest only where the cone reaches (a fraction of the N x K pairs).
    nn, kk = np.nonzero((z > 0) & (rho2 < 1.0))
    zk, r2 = z[nn, kk], rho2[nn, kk]
    dist2 = zk * zk + x[nn, kk] ** 2 + y[nn, kk] ** 2
    dist = np.sqrt(dist2)
    # cos(gamma): the normal against the ray back to the nozzle, (c - p) . n / L
    cos_gamma = np.einsum("ij,ij->i", c[kk] - p[nn], n[nn]) / dist
    cos_theta = zk / dist
    q = (pattern.rate_um_s * pattern.profile(r2) * (pattern.h_ref_m ** 2 / dist2)
         * cos_gamma / cos_theta ** 3
         * np.exp(-(dist - pattern.h_ref_m) / pattern.loss_length_m))
    return kk, nn, np.where(cos_gamma > 0, q, 0.0)  # faces turned away get nothing


def true_rate_um_s(pattern: SprayPattern, points_m: np.ndarray, normals: np.ndarray,
                   nozzle_m: np.ndarray, axis: np.ndarray) -> np.ndarray:
    """Actual film growth rate of each nozzle pose onto each point (dense reference).

    Args:
        pattern: the gun's cone.
        points_m: (N, 3) surface points, m.
        normals: (N, 3) unit outward normals.
        nozzle_m: (K, 3) nozzle positions, m.
        axis: (K, 3) unit spray axes.
    Returns:
        (K, N) float64 rate, um/s (0 outside the cone and on faces turned away).
    """
    p = np.asarray(points_m, dtype=float).reshape(-1, 3)
    c = np.asarray(nozzle_m, dtype=float).reshape(-1, 3)
    kk, nn, q = _rate_pairs(pattern, p, np.asarray(normals, dtype=float).reshape(-1, 3), c,
                            np.asarray(axis, dtype=float).reshape(-1, 3))
    out = np.zeros((len(c), len(p)))
    out[kk, nn] = q
    return out


#: a line-of-sight test: (n, 3) surface points, (n, 3) nozzle positions -> (n,) bool, True
#: where the spray reaches the point unobstructed (:mod:`spcp.booth.mesh` for a mesh part)
Sight = Callable[[np.ndarray, np.ndarray], np.ndarray]


def true_thickness_um(spraying: Spraying, points_m: np.ndarray, normals: np.ndarray, *,
                      step_m: float = TRUE_STEP_M, sight: Sight | None = None) -> np.ndarray:
    """Film thickness a spraying actually leaves at surface points (Eq. 6 with the true q).

    Args:
        spraying: the realized spraying.
        points_m: (N, 3) surface points, m, camera frame.
        normals: (N, 3) unit outward normals.
        step_m: arc-length step of the integration, m.
        sight: optional line-of-sight test of every (point, nozzle pose) pair the cone
            reaches: paint reaches no point that the part itself hides from the nozzle (a
            mesh part's other faces). None: faces turned away get nothing, nothing else is
            hidden (the plates and the lure, convex toward the gun).
    Returns:
        (N,) float64 thickness, um.
    """
    points_m = np.asarray(points_m, dtype=float).reshape(-1, 3)
    samples = discretize(spraying.trajectory, step_m)
    # The realized pose: commanded axes tilted, nozzle shifted (about the commanded nozzle).
    axis = samples.direction @ spraying.tilt.T
    nozzle = samples.position_m + spraying.offset_m
    dt = samples.dt_s * spraying.flow_factor
    out = np.zeros(len(points_m))
    if len(points_m) == 0:
        return out
    normals = np.asarray(normals, dtype=float).reshape(-1, 3)
    t_max = max(spraying.pattern.tan_major, spraying.pattern.tan_minor)
    for k0 in range(0, len(dt), _CHUNK_SAMPLES):  # blocks of samples, never a loop on points
        k = slice(k0, k0 + _CHUNK_SAMPLES)
        idx = _in_reach(points_m, nozzle[k], axis[k], t_max)
        if idx.size == 0:
            continue
        for j0 in range(0, idx.size, max(1, _CHUNK_ELEMENTS // len(dt[k]))):
            j = idx[j0:j0 + _CHUNK_ELEMENTS // len(dt[k])]
            kk, nn, q = _rate_pairs(spraying.pattern, points_m[j], normals[j], nozzle[k],
                                    axis[k])
            if sight is not None:
                lit = q > 0
                seen = np.zeros(len(q), dtype=bool)
                seen[lit] = sight(points_m[j][nn[lit]], nozzle[k][kk[lit]])
                q = np.where(seen, q, 0.0)
            out[j] += np.bincount(nn, weights=q * dt[k][kk], minlength=len(j))
    return out


def _in_reach(points_m: np.ndarray, nozzle_m: np.ndarray, axis: np.ndarray, t_max: float
              ) -> np.ndarray:
    """Indices of the points that a block of poses' cones can reach (a conservative cull).

    With the block's mean apex c and axis a, apex spread r_c and axis spread delta, a point
    inside any pose's cone (off-axis distance <= t z) satisfies, for d = p - c,
    |d_perp| <= t (d . a) + (1 + t)(r_c + |d| sin(delta)).
    """
    c = nozzle_m.mean(axis=0)
    a = axis.mean(axis=0)
    a /= np.linalg.norm(a)
    r_c = float(np.max(np.linalg.norm(nozzle_m - c, axis=1)))
    sin_delta = float(np.max(np.linalg.norm(np.cross(axis, a), axis=1)))
    d = points_m - c
    z = d @ a
    dist = np.linalg.norm(d, axis=1)
    perp = np.sqrt(np.maximum(dist * dist - z * z, 0.0))
    reach = t_max * z + (1.0 + t_max) * (r_c + dist * sin_delta) + 1e-9
    return np.flatnonzero(perp <= reach)
