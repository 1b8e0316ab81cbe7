"""The shape parameters of the spray-profile calibration's gun (:mod:`spcp.ingest.profile`).

:class:`ShapeLayout` maps the least-squares vector of one gun's shape to a
:class:`spcp.physics.guns.BetaGun` (round) or :class:`~spcp.physics.guns.EllipticBetaGun`:
the mean radius, the exponent beta, the ellipse, optionally the Gaussian factor (``kappa``,
``profile-gauss``) or, in place of beta, a measured radial profile (``knots``,
``profile-radial``): a non-increasing piecewise-linear function of the normalized elliptical
radius through :data:`RADIAL_KNOTS` knots evenly spaced inside the edge, parametrized by the
ratios of consecutive knots in [0, 1] so that every vector inside the bounds is monotone.
"""
from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from spcp.physics.guns import BetaGun, EllipticBetaGun, Gun

RADIUS_BOUNDS = (0.5, 2.0)    # mean radius within this factor of the coverage radius


MAX_ELLIPTICITY = 0.7         # |ln(major / minor)| at most this (2:1)


BETA_BOUNDS = (1.05, 12.0)


KAPPA_BOUNDS = (0.0, 12.0)    # the Gaussian factor exp(-kappa rho^2) of a flexible profile


#: knots of the measured radial profile (``knots`` of fit_profiles; the dataset's
#: ``profile-radial``), evenly spaced in rho inside the edge; fixed before any comparison
RADIAL_KNOTS = 8


START_ELLIPTICITY = 0.08


@dataclass(frozen=True)
class ShapeLayout:
    """The layout of a gun's shape parameters: ln(tan of the mean radius), then beta (none with
    knots), [e1, e2] with (e1, e2) = eps (cos 2 roll, sin 2 roll), eps = ln(major / minor) (no
    roll singularity away from the round cone, and roll's 180 deg period built in), [kappa],
    [the knots' ratios r_k = f_k / f_(k-1) in [0, 1], f_0 = 1: a non-increasing radial
    profile by construction, which replaces the beta exponent]."""

    elliptic: bool
    kappa: bool = False
    knots: int = 0

    @property
    def n(self) -> int:
        return 1 + (0 if self.knots else 1) + (2 if self.elliptic else 0) + \
            (1 if self.kappa else 0) + self.knots

    @property
    def _o_ell(self) -> int:
        return 1 if self.knots else 2

    def x0(self, radius_m: float, height_m: float, beta: float, roll_deg: float
           ) -> np.ndarray:
        x = [math.log(radius_m / height_m)]
        if not self.knots:
            x += [beta]
        if self.elliptic:
            a = math.radians(2 * roll_deg)
            x += [START_ELLIPTICITY * math.cos(a), START_ELLIPTICITY * math.sin(a)]
        if self.kappa:   # the flexible profile starts as the beta cone, at the footprint's edge
            x += [0.0]
        if self.knots:   # the measured profile starts as the beta cone of the start's beta
            rho = np.linspace(0.0, 1.0, self.knots + 2)[:-1]
            f = np.maximum(1.0 - rho ** 2, 1e-6) ** (beta - 1.0)
            x += list(np.clip(f[1:] / f[:-1], 0.0, 1.0))
        return np.array(x)

    def bounds(self, tan_start: float) -> tuple[np.ndarray, np.ndarray]:
        lo = [math.log(tan_start * RADIUS_BOUNDS[0])]
        hi = [math.log(tan_start * RADIUS_BOUNDS[1])]
        if not self.knots:
            lo += [BETA_BOUNDS[0]]
            hi += [BETA_BOUNDS[1]]
        if self.elliptic:
            lo += [-MAX_ELLIPTICITY] * 2
            hi += [MAX_ELLIPTICITY] * 2
        if self.kappa:
            lo += [KAPPA_BOUNDS[0]]
            hi += [KAPPA_BOUNDS[1]]
        lo += [0.0] * self.knots
        hi += [1.0] * self.knots
        return np.array(lo), np.array(hi)

    def x_scale(self) -> list[float]:
        return [0.05] + ([] if self.knots else [0.3]) + ([0.05, 0.05] if self.elliptic else []) \
            + ([0.5] if self.kappa else []) + [0.05] * self.knots

    def gun(self, shape: np.ndarray, height_m: float, rate_um_s: float) -> Gun:
        """The deposition gun of shape parameters at a calibration height and rate."""
        tan = math.exp(shape[0])
        beta = 1.0 if self.knots else float(shape[1])
        if not self.elliptic:
            return BetaGun(rate_um_s=rate_um_s, radius_m=tan * height_m, height_m=height_m,
                           beta=beta)
        e = shape[self._o_ell:self._o_ell + 2]
        eps = math.hypot(e[0], e[1])
        roll = 0.5 * math.degrees(math.atan2(e[1], e[0]))
        kappa = float(shape[self._o_ell + 2]) if self.kappa else 0.0
        knots: tuple[float, ...] = ()
        if self.knots:
            ratios = np.clip(shape[self.n - self.knots:], 0.0, 1.0)
            knots = tuple(float(v) for v in np.cumprod(ratios))
        r = tan * height_m
        return EllipticBetaGun(rate_um_s=rate_um_s, radius_m=r * math.exp(eps / 2),
                               radius_minor_m=r * math.exp(-eps / 2), roll_deg=roll,
                               height_m=height_m, beta=beta, kappa=max(kappa, 0.0),
                               knots=knots)
