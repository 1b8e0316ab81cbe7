"""The booth's paints: two-constant Kubelka-Munk K and S from a measured masstone and a hiding.

The masstone (an opaque film's reflectance) is measured data (:mod:`spcp.booth.spectra`). It
fixes only the ratio K/S per wavelength (single-constant Kubelka-Munk, under the surface):

    K/S = (1 - R_inf)^2 / (2 R_inf)

The magnitude is a modelling choice. The scattering spectrum has the smooth form

    S(lambda) = s_550 (550 nm / lambda)^p,   p = :data:`S_EXPONENT`

(scattering by pigment particles of about the wavelength's size falls with wavelength), and
``s_550`` is set so that the paint *hides* at a chosen dry film thickness: the contrast ratio
of ISO 6504-1, C = Y_over_black / Y_over_white, reaches :data:`HIDING_CONTRAST` = 0.98 there.
The black and white substrates are the booth's black and white base coats. Since Eq. 1 depends
on K and S only through K/S and S X, scaling S (and K with it) by c divides the hiding
thickness by c exactly, so the calibration is one root search at s_550 = 1/um and a rescale.

The chosen hiding thicknesses (:data:`HIDING_UM`) follow how pigments hide in practice: carbon
black and phthalocyanine blue/green hide in thin films, white in a medium one, organic reds,
oranges and yellows need the thickest films.
"""
from __future__ import annotations

import functools
from dataclasses import dataclass

import numpy as np
from scipy.optimize import brentq

from spcp._plumbing.errors import InputError
from spcp.booth import spectra
from spcp.booth.render import layered_reflectance, to_internal
from spcp.physics.kubelka_munk import ks_from_r_inf

#: ISO 6504-1 hiding: the film whose contrast ratio over black and white reaches this.
HIDING_CONTRAST = 0.98
#: Exponent p of the scattering spectrum S ~ (550 nm / lambda)^p.
S_EXPONENT = 1.0
#: Dry film thickness at which each paint hides (contrast ratio 0.98), um. Modelling choice.
HIDING_UM: dict[str, float] = {
    "white": 45.0,
    "red": 55.0,
    "yellow": 60.0,
    "blue": 25.0,
    "green": 30.0,
    "black": 15.0,
    "orange": 50.0,
    "purple": 35.0,
}


@dataclass(frozen=True)
class Paint:
    """A paint of the booth.

    Attributes:
        name: palette name.
        k_per_um: (W,) absorption coefficient K, 1/um, at ``spectra.WAVELENGTHS_NM``.
        s_per_um: (W,) scattering coefficient S, 1/um.
        masstone: (W,) measured reflectance of an opaque film (what it was built from).
        hiding_um: film thickness with contrast ratio 0.98, um.
    """

    name: str
    k_per_um: np.ndarray
    s_per_um: np.ndarray
    masstone: np.ndarray
    hiding_um: float


def scattering_shape(exponent: float = S_EXPONENT) -> np.ndarray:
    """(W,) relative scattering spectrum (550 nm / lambda)^p, 1 at 550 nm."""
    return (550.0 / spectra.WAVELENGTHS_NM) ** exponent


def hiding_substrates() -> tuple[np.ndarray, np.ndarray]:
    """(W,) measured reflectances of the black and the white substrate of the hiding test."""
    return spectra.base_coat("black"), spectra.base_coat("white")


def contrast_ratio(paint: Paint, thickness_um: np.ndarray) -> np.ndarray:
    """ISO 6504-1 contrast ratio Y_black / Y_white of a film of the paint.

    Args:
        paint: the paint (or anything with ``k_per_um``, ``s_per_um``).
        thickness_um: scalar or (T,) film thickness, um.
    Returns:
        (T,) float64 contrast ratio in (0, 1].
    """
    black, white = hiding_substrates()
    x = np.atleast_1d(np.asarray(thickness_um, dtype=float))
    y_black = spectra.luminance_y(layered_reflectance(black, [(paint, x)]))
    y_white = spectra.luminance_y(layered_reflectance(white, [(paint, x)]))
    return y_black / y_white


def hiding_thickness_um(paint: Paint, contrast: float = HIDING_CONTRAST) -> float:
    """Film thickness at which the paint's contrast ratio reaches ``contrast``, um.

    The contrast ratio rises monotonically with thickness (the film over black brightens and
    the film over white darkens toward the masstone), so a bracketing root search finds it.
    """
    def gap(log_x: float) -> float:
        return float(contrast_ratio(paint, np.exp(log_x))[0]) - contrast

    lo, hi = np.log(1e-6), np.log(1e7)
    if gap(hi) < 0:
        raise ValueError(f"paint '{paint.name}' never reaches contrast ratio {contrast}")
    return float(np.exp(brentq(gap, lo, hi, xtol=1e-12, rtol=1e-12)))


def paint_from_spectrum(name: str, masstone: np.ndarray, hiding_um: float, *,
                        s_exponent: float = S_EXPONENT) -> Paint:
    """Build a paint from a measured masstone and the thickness at which it should hide.

    Args:
        name: palette name for the paint.
        masstone: (W,) measured reflectance of an opaque film, at ``spectra.WAVELENGTHS_NM``.
        hiding_um: thickness at which the contrast ratio reaches 0.98, um, > 0.
        s_exponent: exponent p of the scattering spectrum.
    Returns:
        The :class:`Paint`, with ``hiding_thickness_um(paint) == hiding_um``.
    """
    masstone = np.asarray(masstone, dtype=float)
    if masstone.shape != spectra.WAVELENGTHS_NM.shape:
        raise ValueError(f"masstone must be ({spectra.WAVELENGTHS_NM.size},), "
                         f"got {masstone.shape}")
    if not hiding_um > 0:
        raise ValueError(f"hiding_um must be positive, got {hiding_um}")
    ks = ks_from_r_inf(to_internal(masstone))  # under the surface, where K-M holds
    s_unit = scattering_shape(s_exponent)
    unit = Paint(name, ks * s_unit, s_unit, masstone, float("nan"))
    scale = hiding_thickness_um(unit) / hiding_um  # hiding thickness ~ 1 / S exactly
    return Paint(name, ks * s_unit * scale, s_unit * scale, masstone, float(hiding_um))


@functools.lru_cache(maxsize=None)
def booth_paint(name: str) -> Paint:
    """The booth's paint of a palette name (BabelColor masstone, :data:`HIDING_UM`).

    Raises:
        InputError: ("paint", ...) for a name the booth has no spectrum for.
    """
    key = str(name).strip().lower()
    if key not in spectra.PATCHES:
        raise InputError("paint", f"the booth has no paint '{name}' "
                                  f"(known: {', '.join(spectra.PATCHES)})")
    return paint_from_spectrum(key, spectra.paint_masstone(key), HIDING_UM[key])


def paint_table() -> "list[dict]":
    """One row per booth paint: name, patch, hiding thickness, S and K at 550 nm (1/um)."""
    i550 = int(np.argmin(np.abs(spectra.WAVELENGTHS_NM - 550.0)))
    rows = []
    for name in spectra.PATCHES:
        p = booth_paint(name)
        rows.append({"paint": name, "patch": spectra.PATCHES[name],
                     "hiding_um": p.hiding_um, "s_550_per_um": float(p.s_per_um[i550]),
                     "k_550_per_um": float(p.k_per_um[i550]),
                     "masstone_Y": float(spectra.luminance_y(p.masstone))})
    return rows
