"""The booth's "actual" color: Kubelka-Munk layers with a Saunderson surface, seen as sRGB.

A surface point carries an opaque base coat and, on top, the paint layers sprayed so far, each
with its own film thickness there. Per wavelength (380-730 nm, :mod:`spcp.booth.spectra`):

1. the base coat's measured reflectance is turned into the reflectance just under the paint
   surface (Saunderson's correction run backwards);
2. each layer, in spraying order, is Kubelka-Munk's finite layer over what lies beneath it
   (Eq. 1 with coth, :func:`spcp.physics.kubelka_munk.layer_reflectance`); layers touch without an
   air gap, so no surface correction sits between them (the paper's assumption 3: dried layers,
   no chemistry);
3. Saunderson's correction at the top air interface gives the reflectance a camera sees;
4. D65 and the CIE 1931 2 degree observer give XYZ, then encoded sRGB in [0, 1].

Saunderson (specular component excluded, as in the 45/0 geometry the ColorChecker spectra were
measured with and as a camera away from the mirror direction sees):

    R_meas = (1 - k1) (1 - k2) R_int / (1 - k2 R_int)

with k1 = 0.04 (Fresnel reflectance of collimated light at normal incidence for a binder of
refractive index 1.5) and k2 = 0.60 (internal reflectance of diffuse light at the same
interface, the usual value for n = 1.5). Because measured masstones and base coats are
converted with the same k1, k2, a zero-thickness layer returns the base coat exactly and an
infinitely thick one the measured masstone.
"""
from __future__ import annotations

from typing import Iterable, Protocol

import numpy as np

from spcp.booth.spectra import reflectance_to_srgb
from spcp.physics.kubelka_munk import layer_reflectance

#: Saunderson k1: external (specular) reflectance at the air-paint interface, n = 1.5.
K1 = 0.04
#: Saunderson k2: internal reflectance of diffuse light at the paint-air interface, n = 1.5.
K2 = 0.60


class _HasKS(Protocol):
    @property
    def k_per_um(self) -> np.ndarray: ...

    @property
    def s_per_um(self) -> np.ndarray: ...


def to_internal(r_measured: np.ndarray) -> np.ndarray:
    """Reflectance under the surface from a measured one (inverse Saunderson).

    Args:
        r_measured: (..., W) measured reflectance factor, [0, 1 - k1).
    Returns:
        (..., W) internal reflectance in [0, 1).
    """
    r = np.asarray(r_measured, dtype=float)
    r_int = r / ((1.0 - K1) * (1.0 - K2) + K2 * r)
    # A measured value at or above 1 - k1 has no internal counterpart below 1; none of the
    # shipped spectra comes close (max 0.933), the clip only guards odd user spectra.
    return np.clip(r_int, 0.0, 1.0 - 1e-9)


def to_external(r_internal: np.ndarray) -> np.ndarray:
    """Measured reflectance from the one under the surface (Saunderson, specular excluded).

    Args:
        r_internal: (..., W) internal reflectance in [0, 1].
    Returns:
        (..., W) measured reflectance factor.
    """
    r = np.asarray(r_internal, dtype=float)
    return (1.0 - K1) * (1.0 - K2) * r / (1.0 - K2 * r)


def layered_reflectance(base: np.ndarray, layers: Iterable[tuple[_HasKS, np.ndarray]]
                        ) -> np.ndarray:
    """Measured spectral reflectance of paint layers over an opaque base coat.

    Args:
        base: (W,) or (N, W) measured reflectance of the base coat.
        layers: (paint, thickness_um) pairs in spraying order (bottom first); ``paint`` has
            ``k_per_um`` and ``s_per_um`` (W,) (a :class:`spcp.booth.paints.Paint`),
            ``thickness_um`` is a scalar or (N,) film thickness, um.
    Returns:
        (N, W) float64 measured reflectance (N = 1 when everything is scalar).
    """
    r = np.atleast_2d(to_internal(base))
    for paint, thickness_um in layers:
        x = np.asarray(thickness_um, dtype=float).reshape(-1, 1)
        r = layer_reflectance(paint.k_per_um, paint.s_per_um, x, r)  # Eq. 1 (coth)
    return to_external(r)


def render_srgb(base: np.ndarray, layers: Iterable[tuple[_HasKS, np.ndarray]]) -> np.ndarray:
    """Noiseless sRGB of paint layers over a base coat under D65.

    Args:
        base, layers: as for :func:`layered_reflectance`.
    Returns:
        (N, 3) float64 encoded sRGB in [0, 1].
    """
    return reflectance_to_srgb(layered_reflectance(base, layers))
