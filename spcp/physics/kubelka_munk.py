"""Kubelka-Munk reflectance of a paint layer over a background (Eq. 1), and its limits.

All functions are elementwise over numpy arrays (broadcasting), typically per wavelength.
Units: K and S in 1/um and X in um (any consistent length unit works).
"""
from __future__ import annotations

import numpy as np
from numpy.typing import ArrayLike


def ks_from_r_inf(r_inf: ArrayLike) -> np.ndarray:
    """Single-constant K/S of an opaque layer from its masstone reflectance (Kubelka-Munk)."""
    r_inf = np.asarray(r_inf, dtype=float)
    return np.asarray((1.0 - r_inf) ** 2 / (2.0 * r_inf))


def r_inf_from_ks(ks: ArrayLike) -> np.ndarray:
    """Masstone reflectance R_inf = a - b of an infinitely thick layer with K/S = ``ks``."""
    a = 1.0 + np.asarray(ks, dtype=float)
    return np.asarray(a - np.sqrt(a * a - 1.0))


def layer_reflectance(k: ArrayLike, s: ArrayLike, thickness: ArrayLike, r_g: ArrayLike
                      ) -> np.ndarray:
    """Reflectance of a layer of thickness X over a background of reflectance Rg (Eq. 1).

    Eq. 1 as printed uses cosh(bSX); Kubelka's finite-layer formula has coth(bSX), which is
    what is implemented. With coth, X -> 0 gives Rg and X -> inf gives R_inf = a - b.

        R = (1 - Rg (a - b coth(bSX))) / (a - Rg + b coth(bSX)),  a = 1 + K/S, b = sqrt(a^2-1)

    Args:
        k: absorption coefficient K, 1/um, > 0.
        s: scattering coefficient S, 1/um, > 0.
        thickness: layer thickness X, um, >= 0.
        r_g: background reflectance, [0, 1].
    Returns:
        Reflectance, broadcast shape of the inputs.
    """
    k, s, x, r_g = np.broadcast_arrays(*(np.asarray(v, dtype=float) for v in (k, s, thickness, r_g)))
    a = 1.0 + k / s
    b = np.sqrt(a * a - 1.0)
    bsx = b * s * x
    # Written with 1/coth = tanh so that X = 0 is exact and large X cannot overflow:
    # multiply numerator and denominator by tanh(bSX).
    th = np.tanh(bsx)
    num = th * (1.0 - r_g * a) + r_g * b
    den = th * (a - r_g) + b
    return np.asarray(num / den)
