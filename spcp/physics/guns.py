"""Spray guns: the cone a gun sprays onto a calibration plane square to the nozzle at distance
``height_m`` (Eq. 5's q_H), and their capture.json ``"gun"`` entries.

:class:`BetaGun` is the paper's beta distribution (Eq. 5), :class:`GaussianGun` a Gaussian
cone, :class:`EllipticBetaGun` a beta profile on an elliptical footprint rolled about the spray
axis (:func:`pattern_frame` fixes its axes). :func:`gun_from_dict` / :func:`gun_to_dict` read
and write the JSON entry; :func:`same_gun_entry` compares two entries within a relative
tolerance. How a gun's profile is carried onto a surface is :mod:`spcp.physics.deposition`.
"""
from __future__ import annotations

import math
import numbers
import os
from dataclasses import MISSING, dataclass, fields
from typing import Any, Mapping

import numpy as np

from spcp._plumbing.errors import InputError

GAUSSIAN_CUT_SIGMAS = 3.0   # the Gaussian cone ends at r = 3 sigma (98.9 % of its paint)
KAPPA_MAX = 50.0            # the elliptic beta gun's Gaussian factor, exp(-kappa rho^2)
MAX_KNOTS = 32              # the elliptic beta gun's measured radial factor, knots inside the edge


#: Sane physical ranges of gun parameters (name -> (min, max, unit)); values outside them
#: (1e300, 1e-300) would overflow or underflow Eq. 5 rather than describe a spray gun.
GUN_LIMITS = {"rate_um_s": (1e-6, 1e6, "um/s"), "radius_m": (1e-5, 10.0, "m"),
              "radius_minor_m": (1e-5, 10.0, "m"), "sigma_m": (1e-5, 10.0, "m"),
              "height_m": (1e-4, 100.0, "m"), "beta": (1.0, 1000.0, "")}


def _check_positive(label: str | os.PathLike[str], **values: object) -> None:
    for name, v in values.items():
        if isinstance(v, bool) or not isinstance(v, numbers.Real) or not math.isfinite(v) \
                or v <= 0:
            raise InputError(label, f"{name} must be a positive number, got {v!r}")
        lo, hi, unit = GUN_LIMITS[name]
        if not lo <= float(v) <= hi:
            raise InputError(label, f"{name} must lie in [{lo:g}, {hi:g}] {unit}".rstrip()
                                    + f", got {v!r}")


@dataclass(frozen=True)
class BetaGun:
    """Beta-distribution spray cone (Eq. 5), calibrated on a plane square to the gun.

    On the calibration plane at ``height_m`` the film grows at
    ``rate_um_s * (1 - r^2 / radius_m^2) ** (beta - 1)`` for r <= radius_m.

    Attributes:
        rate_um_s: A, film growth rate on the axis at the calibration distance, um/s.
        radius_m: R, cone radius on the calibration plane, m.
        height_m: H, calibration distance, m.
        beta: beta >= 1 (2 gives the paper's parabolic profile).
    """

    rate_um_s: float
    radius_m: float
    height_m: float
    beta: float = 2.0

    def __post_init__(self) -> None:
        _check_positive("gun", rate_um_s=self.rate_um_s, radius_m=self.radius_m,
                        height_m=self.height_m, beta=self.beta)
        if self.beta < 1:
            raise InputError("gun", f"beta must be >= 1, got {self.beta!r}")

    @property
    def tan_half_angle(self) -> float:
        """tan of the cone's half angle, R / H."""
        return self.radius_m / self.height_m

    @property
    def output_um_m2_s(self) -> float:
        """Paint output as film volume per second, um * m^2 / s: A pi R^2 / beta."""
        return self.rate_um_s * math.pi * self.radius_m ** 2 / self.beta

    def profile_um_s(self, r2_m2: np.ndarray) -> np.ndarray:
        """Calibration-plane rate at squared radius r^2 (m^2), um/s; 0 outside the cone."""
        u = np.asarray(r2_m2, dtype=float) * (-1.0 / self.radius_m ** 2)
        u += 1.0
        if self.beta == 1.0:                   # uniform disc, edge included
            return np.where(u >= 0.0, self.rate_um_s, 0.0)
        np.maximum(u, 0.0, out=u)
        if self.beta != 2.0:                   # beta = 2 (the paper's) needs no power
            u **= self.beta - 1.0
        u *= self.rate_um_s
        return u

    def profile_xy_um_s(self, x_m: np.ndarray, y_m: np.ndarray) -> np.ndarray:
        """Calibration-plane rate at in-plane coordinates (x, y), m, um/s (any frame)."""
        x, y = np.asarray(x_m, dtype=float), np.asarray(y_m, dtype=float)
        return self.profile_um_s(x * x + y * y)

    def shape_of_sec2(self, q: np.ndarray) -> np.ndarray:
        """Profile / A from q = 1 + tan^2(theta), in place (hot loop of thickness_um)."""
        c = (self.height_m / self.radius_m) ** 2    # 1 - r^2/R^2 = (1 + c) - c q
        q *= -c
        q += 1.0 + c
        if self.beta == 1.0:
            return (q >= 0.0).astype(float)
        np.maximum(q, 0.0, out=q)
        if self.beta != 2.0:
            q **= self.beta - 1.0
        return q


@dataclass(frozen=True)
class GaussianGun:
    """Gaussian spray cone, cut at ``GAUSSIAN_CUT_SIGMAS`` sigma, behind the same interface.

    On the calibration plane at ``height_m`` the film grows at
    ``rate_um_s * exp(-r^2 / (2 sigma_m^2))`` for r <= 3 sigma, 0 beyond.

    Attributes:
        rate_um_s: A, film growth rate on the axis at the calibration distance, um/s.
        sigma_m: sigma of the profile on the calibration plane, m.
        height_m: H, calibration distance, m.
    """

    rate_um_s: float
    sigma_m: float
    height_m: float

    def __post_init__(self) -> None:
        _check_positive("gun", rate_um_s=self.rate_um_s, sigma_m=self.sigma_m,
                        height_m=self.height_m)

    @property
    def radius_m(self) -> float:
        """Cone radius on the calibration plane, the cut at 3 sigma, m."""
        return GAUSSIAN_CUT_SIGMAS * self.sigma_m

    @property
    def tan_half_angle(self) -> float:
        return self.radius_m / self.height_m

    @property
    def output_um_m2_s(self) -> float:
        """Paint output, um * m^2 / s: A 2 pi sigma^2 (1 - exp(-cut^2 / 2))."""
        return (self.rate_um_s * 2.0 * math.pi * self.sigma_m ** 2
                * (1.0 - math.exp(-0.5 * GAUSSIAN_CUT_SIGMAS ** 2)))

    def profile_um_s(self, r2_m2: np.ndarray) -> np.ndarray:
        """Calibration-plane rate at squared radius r^2 (m^2), um/s; 0 beyond the cut."""
        r2 = np.asarray(r2_m2, dtype=float)
        q = r2 * (-0.5 / self.sigma_m ** 2)
        np.exp(q, out=q)
        q *= self.rate_um_s
        q[r2 > self.radius_m ** 2] = 0.0
        return q

    def profile_xy_um_s(self, x_m: np.ndarray, y_m: np.ndarray) -> np.ndarray:
        """Calibration-plane rate at in-plane coordinates (x, y), m, um/s (any frame)."""
        x, y = np.asarray(x_m, dtype=float), np.asarray(y_m, dtype=float)
        return self.profile_um_s(x * x + y * y)

    def shape_of_sec2(self, q: np.ndarray) -> np.ndarray:
        """Profile / A from q = 1 + tan^2(theta), in place (hot loop of thickness_um)."""
        c = self.height_m ** 2 / self.sigma_m ** 2   # r^2 / sigma^2 = c (q - 1)
        q -= 1.0
        np.maximum(q, 0.0, out=q)                  # behind the nozzle q = 0: keep exp finite
        cut = q > GAUSSIAN_CUT_SIGMAS ** 2 / c
        q *= -0.5 * c
        np.exp(q, out=q)
        q[cut] = 0.0
        return q


def pattern_frame(axis: np.ndarray, roll_deg: float) -> tuple[np.ndarray, np.ndarray]:
    """Major and minor axis directions of an elliptical spray pattern, (K, 3) each.

    The major axis is the camera-x direction projected square to the spray axis (camera-y
    when the axis lies within ~25 deg of x, |axis_x| > 0.9), rotated by ``roll_deg`` about the
    spray axis; the minor axis is axis x major. The booth's true gun
    (``spcp.booth.deposition``) uses the same convention.

    Args:
        axis: (K, 3) unit spray axes (or (3,)).
        roll_deg: roll of the major axis about the spray axis, deg.
    Returns:
        e1, e2: (K, 3) unit major and minor directions, square to ``axis`` and to each other.
    """
    axis = np.asarray(axis, dtype=float).reshape(-1, 3)
    ref = np.broadcast_to(np.array([1.0, 0.0, 0.0]), axis.shape).copy()
    parallel = np.abs(axis[:, 0]) > 0.9
    ref[parallel] = (0.0, 1.0, 0.0)
    e1 = ref - np.sum(ref * axis, axis=1, keepdims=True) * axis
    e1 /= np.linalg.norm(e1, axis=1, keepdims=True)
    e2 = np.cross(axis, e1)
    c, s = np.cos(np.radians(roll_deg)), np.sin(np.radians(roll_deg))
    return c * e1 + s * e2, -s * e1 + c * e2


@dataclass(frozen=True)
class EllipticBetaGun:
    """Elliptical beta-distribution spray cone, calibrated on a plane square to the gun.

    On the calibration plane at ``height_m`` the film grows at
    ``rate_um_s * (1 - rho^2) ** (beta - 1) * exp(-kappa rho^2) * f(rho)``, rho^2 = (x / a)^2
    + (y / b)^2, inside the ellipse, with (x, y) the in-plane coordinates along the pattern's
    major and minor axes (:func:`pattern_frame`). ``kappa = 0`` (the default) is the plain
    elliptical beta cone; ``kappa > 0`` adds a Gaussian factor, so that a profile can fall fast
    near the axis and still reach a wider edge (a core with a thin skirt, which a beta shape
    can only match by a wrong edge; issue 20). ``knots`` (default none: f = 1) is a measured
    radial factor: f is piecewise linear in rho through (0, 1), (k / (n + 1), knots[k - 1])
    for k = 1..n and (1, 0); with ``beta = 1`` and ``kappa = 0`` it is the whole radial shape
    (the spray-profile calibration's ``profile-radial``, which keeps the knots non-increasing).
    Off the plane the rate is carried along the rays as Eq. 5 does: a ray at s = ray . axis
    with in-plane components (x_ray, y_ray) hits the plane at (x_ray, y_ray) H / s. A major
    radius smaller than the minor one is normalized on construction (the two are swapped and
    the roll turned by 90 deg), so ``radius_m >= radius_minor_m`` always holds.

    Attributes:
        rate_um_s: A, film growth rate on the axis at the calibration distance, um/s.
        radius_m: a, major semi-axis on the calibration plane, m.
        radius_minor_m: b, minor semi-axis on the calibration plane, m.
        roll_deg: angle of the major axis about the spray axis from the frame's reference
            direction (:func:`pattern_frame`), deg, in [-180, 180].
        height_m: H, calibration distance, m.
        beta: beta >= 1 (2 gives the paper's parabolic profile).
        kappa: the Gaussian factor's exponent, >= 0 (0: a plain beta cone).
        knots: the radial factor's values inside the edge, each in [0, 1] (empty: none).
    """

    rate_um_s: float
    radius_m: float
    radius_minor_m: float
    roll_deg: float
    height_m: float
    beta: float = 2.0
    kappa: float = 0.0
    knots: tuple[float, ...] = ()

    def __post_init__(self) -> None:
        _check_positive("gun", rate_um_s=self.rate_um_s, radius_m=self.radius_m,
                        radius_minor_m=self.radius_minor_m, height_m=self.height_m,
                        beta=self.beta)
        roll = self.roll_deg
        if isinstance(roll, bool) or not isinstance(roll, numbers.Real) \
                or not math.isfinite(roll) or not -180.0 <= roll <= 180.0:
            raise InputError("gun", f"roll_deg must be a number in [-180, 180] deg, got {roll!r}")
        k = self.kappa
        if isinstance(k, bool) or not isinstance(k, numbers.Real) or not math.isfinite(k) \
                or not 0.0 <= k <= KAPPA_MAX:
            raise InputError("gun", f"kappa must be a number in [0, {KAPPA_MAX:g}], got {k!r}")
        kn = self.knots
        if isinstance(kn, (str, bytes)) or not isinstance(kn, (tuple, list)) \
                or len(kn) > MAX_KNOTS or not all(
                    not isinstance(v, bool) and isinstance(v, numbers.Real)
                    and math.isfinite(v) and 0.0 <= v <= 1.0 for v in kn):
            raise InputError("gun", f"knots must be at most {MAX_KNOTS} numbers in [0, 1], "
                                    f"got {kn!r}")
        object.__setattr__(self, "knots", tuple(float(v) for v in kn))
        if self.radius_minor_m > self.radius_m:      # the same ellipse, major axis first
            roll = float(roll) + 90.0
            major, minor = self.radius_minor_m, self.radius_m
            object.__setattr__(self, "radius_m", major)
            object.__setattr__(self, "radius_minor_m", minor)
            object.__setattr__(self, "roll_deg", roll - 360.0 if roll > 180.0 else roll)

    @property
    def tan_half_angle(self) -> float:
        """tan of the half angle of the round cone around the pattern, max(a, b) / H (culling
        stays conservative)."""
        return max(self.radius_m, self.radius_minor_m) / self.height_m

    @property
    def output_um_m2_s(self) -> float:
        """Paint output as film volume per second, um * m^2 / s: A pi a b / beta with no
        Gaussian factor, A pi a b int_0^1 (1 - u)^(beta - 1) e^(-kappa u) du with one."""
        if self.kappa == 0.0 and not self.knots:
            return self.rate_um_s * math.pi * self.radius_m * self.radius_minor_m / self.beta
        u = (np.arange(4096) + 0.5) / 4096          # midpoint rule on u = rho^2
        integral = float(np.mean(self.shape_of_rho2(u)))
        return self.rate_um_s * math.pi * self.radius_m * self.radius_minor_m * integral

    def profile_xy_um_s(self, x_m: np.ndarray, y_m: np.ndarray) -> np.ndarray:
        """Calibration-plane rate at in-plane coordinates x (major), y (minor), m, um/s; 0
        outside the ellipse."""
        x = np.asarray(x_m, dtype=float) / self.radius_m
        y = np.asarray(y_m, dtype=float) / self.radius_minor_m
        return self.rate_um_s * self.shape_of_rho2(x * x + y * y)

    def shape_of_rho2(self, q: np.ndarray) -> np.ndarray:
        """Profile / A from rho^2 = (x/a)^2 + (y/b)^2, in place (hot loop of thickness_um)."""
        gauss = np.exp(-self.kappa * q) if self.kappa != 0.0 else None
        if self.knots:
            gauss = self.radial_factor(q) if gauss is None else gauss * self.radial_factor(q)
        q *= -1.0
        q += 1.0
        if self.beta == 1.0:                   # uniform ellipse, edge included
            inside = (q >= 0.0).astype(float)
            return inside if gauss is None else inside * gauss
        np.maximum(q, 0.0, out=q)
        if self.beta != 2.0:
            q **= self.beta - 1.0
        if gauss is not None:
            q *= gauss
        return q

    def radial_factor(self, rho2: np.ndarray) -> np.ndarray:
        """The measured radial factor f at rho^2 (1 with no knots; 0 from the edge on)."""
        rho2 = np.asarray(rho2, dtype=float)
        if not self.knots:
            return np.where(rho2 <= 1.0, 1.0, 0.0)
        n = len(self.knots)
        return np.asarray(np.interp(np.sqrt(np.maximum(rho2, 0.0)), np.linspace(0.0, 1.0, n + 2),
                         (1.0, *self.knots, 0.0), right=0.0))


Gun = BetaGun | GaussianGun | EllipticBetaGun


_MODELS: dict[str, type[Gun]] = {"beta": BetaGun, "gaussian": GaussianGun,
                                 "elliptic-beta": EllipticBetaGun}


def gun_from_dict(d: Mapping[str, Any], source: str | os.PathLike[str] | None = None) -> Gun:
    """The gun of a capture.json ``"gun"`` entry, e.g.
    ``{"model": "beta", "rate_um_s": 20, "radius_m": 0.06, "height_m": 0.15, "beta": 2}``.

    Args:
        d: the entry; ``model`` is ``"beta"``, ``"gaussian"`` or ``"elliptic-beta"``, the other
            keys are the fields of :class:`BetaGun` / :class:`GaussianGun` /
            :class:`EllipticBetaGun` (``beta`` defaults to 2).
        source: the file it came from, named in errors.
    Raises:
        InputError: (source or "gun", problem) for a missing, unknown or bad key or value.
    """
    label = "gun" if source is None else source
    if not isinstance(d, dict):
        raise InputError(label, f"gun must be an object, got {type(d).__name__}")
    model = d.get("model")
    if not isinstance(model, str) or model not in _MODELS:
        raise InputError(label, f"gun model must be one of {', '.join(_MODELS)}, got {model!r}")
    cls = _MODELS[model]
    names = [f.name for f in fields(cls)]
    unknown = sorted(set(d) - set(names) - {"model"})
    if unknown:
        raise InputError(label, f"unknown gun key(s) {', '.join(unknown)} for model {model!r}")
    missing = [f.name for f in fields(cls) if f.name not in d and f.default is MISSING]
    if missing:
        raise InputError(label, f"gun model {model!r} needs {', '.join(missing)}")
    try:
        return cls(**{n: d[n] for n in names if n in d})
    except InputError as e:
        raise InputError(label, e.problem) from None


def gun_to_dict(gun: Gun) -> dict[str, Any]:
    """The capture.json ``"gun"`` entry of a gun (inverse of :func:`gun_from_dict`); an
    elliptic beta gun without a Gaussian factor or knots is written without ``kappa`` /
    ``knots``, as before it had them."""
    model = {cls: name for name, cls in _MODELS.items()}[type(gun)]
    out: dict[str, Any] = {"model": model}
    for f in fields(gun):
        v = getattr(gun, f.name)
        if f.name == "knots":
            if v:
                out["knots"] = [float(x) for x in v]
        elif not (f.name == "kappa" and v == 0.0):
            out[f.name] = float(v)
    return out


#: two guns are the same when their height-independent descriptions agree to this
#: (the booth rounds its nominal guns to 3-6 digits)
SAME_GUN_RTOL = 1e-3


def gun_entry_key(g: Mapping[str, Any]) -> tuple[Any, ...]:
    """A gun entry made independent of its calibration height: Eq. 5 carries the profile
    along the rays, so a gun calibrated at H with rate A and radius R is the same gun as one
    at H' with A (H / H')^2 and R H' / H."""
    gun = gun_from_dict(g, source="gun")
    h = float(gun.height_m)
    if isinstance(gun, BetaGun):
        return ("beta", gun.rate_um_s * h * h, gun.radius_m / h, float(gun.beta))
    if isinstance(gun, EllipticBetaGun):
        # The roll last, modulo 180 deg (an ellipse rolled by 180 deg is the same one).
        return ("elliptic-beta", gun.rate_um_s * h * h, gun.radius_m / h,
                gun.radius_minor_m / h, float(gun.beta), float(gun.kappa),
                *gun.knots, float(gun.roll_deg) % 180.0)
    return ("gaussian", gun.rate_um_s * h * h, gun.sigma_m / h)


def same_gun_entry(a: Mapping[str, Any], b: Mapping[str, Any]) -> bool:
    """Whether two capture.json gun entries describe the same cone (:func:`gun_entry_key`),
    within :data:`SAME_GUN_RTOL`."""
    ca, cb = gun_entry_key(a), gun_entry_key(b)
    if ca[0] != cb[0] or len(ca) != len(cb):
        return False
    values = list(zip(ca[1:], cb[1:]))
    if ca[0] == "elliptic-beta":
        # Rolls agree to SAME_GUN_RTOL of a half turn, across the wrap; irrelevant for a round
        # pattern.
        (ra, rb), values = values[-1], values[:-1]
        round_pattern = abs(ca[2] - ca[3]) <= SAME_GUN_RTOL * ca[2] and abs(cb[2] - cb[3]) <= SAME_GUN_RTOL * cb[2]
        d = abs(ra - rb) % 180.0
        if not round_pattern and min(d, 180.0 - d) > SAME_GUN_RTOL * 180.0:
            return False
    return all(abs(x - y) <= SAME_GUN_RTOL * max(abs(x), abs(y)) for x, y in values)
