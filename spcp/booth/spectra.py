"""Measured reflectance spectra and the colorimetry that turns them into sRGB.

Everything here is measured data shipped with colour-science, not modelling:

- paints' masstone reflectances: the *BabelColor Average* ColorChecker spectra
  (``colour.SDS_COLOURCHECKERS["BabelColor Average"]``, 380-730 nm every 10 nm);
- brushed base coats: the *ColorChecker N Ohta* spectra (a second, independently measured
  chart, resampled to the same wavelengths), so that a base coat named "red" is a different
  red from the red paint sprayed over it, as on a real rig;
- the CIE 1931 2 degree standard observer and CIE illuminant D65.

XYZ is computed with the ASTM E308 tristimulus weighting factors that ``colour.sd_to_XYZ``
uses for 10 nm data, gathered once into a (W, 3) matrix so that a (N, W) block of reflectances
becomes (N, 3) XYZ in one product.
"""
from __future__ import annotations

import functools
import warnings

import colour
import numpy as np
from colour.colorimetry import (adjust_tristimulus_weighting_factors_ASTME308,
                                tristimulus_weighting_factors_ASTME2022)

#: The booth's wavelength grid: the BabelColor measurements' own, 380-730 nm every 10 nm.
SHAPE = colour.SpectralShape(380, 730, 10)
#: (W,) wavelengths, nm (W = 36).
WAVELENGTHS_NM = np.asarray(SHAPE.wavelengths, dtype=float)

PAINT_CHART = "BabelColor Average"
BASE_CHART = "ColorChecker N Ohta"

#: palette name -> ColorChecker patch used for it (paints and base coats alike).
PATCHES: dict[str, str] = {
    "white": "white 9.5 (.05 D)",
    "red": "red",
    "yellow": "yellow",
    "blue": "blue",
    "green": "green",
    "black": "black 2 (1.5 D)",
    "orange": "orange",
    "purple": "purple",
}

OBSERVER = "CIE 1931 2 Degree Standard Observer"


def patch_reflectance(patch: str, chart: str = PAINT_CHART) -> np.ndarray:
    """Measured spectral reflectance of one ColorChecker patch on the booth's grid.

    Args:
        patch: patch name as colour-science spells it (e.g. ``"red"``, ``"white 9.5 (.05 D)"``).
        chart: a key of ``colour.SDS_COLOURCHECKERS``.
    Returns:
        (W,) float64 reflectance factor in [0, 1] at :data:`WAVELENGTHS_NM`.
    Raises:
        KeyError: unknown chart or patch.
    """
    sd = colour.SDS_COLOURCHECKERS[chart][patch]
    # Ohta's chart is sampled every 5 nm from 380 to 780 nm: every booth wavelength is one of
    # its samples, so indexing returns measured values, no interpolation.
    return np.asarray(sd[WAVELENGTHS_NM], dtype=float)


def paint_masstone(name: str) -> np.ndarray:
    """(W,) measured masstone reflectance of a paint (BabelColor Average patch)."""
    return patch_reflectance(PATCHES[name], PAINT_CHART)


def base_coat(name: str) -> np.ndarray:
    """(W,) measured reflectance of an opaque brushed base coat (ColorChecker N Ohta patch):
    a palette name (:data:`PATCHES`) or any patch name of the base chart (group C)."""
    return patch_reflectance(PATCHES.get(name, name), BASE_CHART)


def chart_patches(chart: str = BASE_CHART) -> tuple[str, ...]:
    """The patch names of a ColorChecker chart, in the chart's order (24 for both charts)."""
    return tuple(colour.SDS_COLOURCHECKERS[chart].keys())


@functools.lru_cache(maxsize=4)
def _weights(illuminant: str) -> np.ndarray:
    cmfs = colour.MSDS_CMFS[OBSERVER].copy().trim(
        colour.colorimetry.SPECTRAL_SHAPE_ASTME308)
    illum = colour.SDS_ILLUMINANTS[illuminant].copy().align(cmfs.shape)
    full = colour.SpectralShape(cmfs.shape.start, cmfs.shape.end, SHAPE.interval)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        w = tristimulus_weighting_factors_ASTME2022(cmfs, illum, full)
        # Weights of the wavelengths the measurement does not cover go to its end bins.
        w = adjust_tristimulus_weighting_factors_ASTME308(w, full, SHAPE)
    w = np.asarray(w, dtype=float) / 100.0  # Y = 1 for the perfect reflecting diffuser
    w.setflags(write=False)
    return w


def xyz_weights(illuminant: str = "D65") -> np.ndarray:
    """Tristimulus weighting factors of the booth's grid (ASTM E308, CIE 1931 2 degree).

    Args:
        illuminant: a key of ``colour.SDS_ILLUMINANTS`` (the booth lights with ``"D65"``).
    Returns:
        (W, 3) read-only float64 matrix; ``R @ W`` is XYZ with Y = 1 for R = 1.
    """
    return _weights(illuminant)


def reflectance_to_xyz(reflectance: np.ndarray, illuminant: str = "D65") -> np.ndarray:
    """CIE XYZ (Y in [0, 1]) of reflectance spectra.

    Args:
        reflectance: (..., W) float, reflectance factor at :data:`WAVELENGTHS_NM`.
        illuminant: see :func:`xyz_weights`.
    Returns:
        (..., 3) float64 XYZ.
    """
    return np.asarray(reflectance, dtype=float) @ xyz_weights(illuminant)


def xyz_to_srgb(xyz: np.ndarray) -> np.ndarray:
    """Encoded sRGB (IEC 61966-2-1, D65) of D65 XYZ, clipped to [0, 1].

    Args:
        xyz: (..., 3) float, Y in [0, 1], D65 white.
    Returns:
        (..., 3) float64 in [0, 1] (what a camera would quantize to 8 bits).
    """
    rgb = colour.XYZ_to_sRGB(np.asarray(xyz, dtype=float), apply_cctf_encoding=True)
    return np.clip(rgb, 0.0, 1.0)


def reflectance_to_srgb(reflectance: np.ndarray) -> np.ndarray:
    """Encoded sRGB in [0, 1] of reflectance spectra seen under D65 (CIE 1931 2 degree).

    Args:
        reflectance: (..., W) float at :data:`WAVELENGTHS_NM`.
    Returns:
        (..., 3) float64 in [0, 1].
    """
    return xyz_to_srgb(reflectance_to_xyz(reflectance, "D65"))


def luminance_y(reflectance: np.ndarray) -> np.ndarray:
    """CIE Y (luminance factor, [0, 1]) under D65 of reflectance spectra (..., W) -> (...)."""
    return np.asarray(reflectance, dtype=float) @ xyz_weights("D65")[:, 1]
