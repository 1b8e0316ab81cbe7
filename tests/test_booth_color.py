"""The booth's color physics: colorimetry against colour-science, Kubelka-Munk limits, hiding."""
from __future__ import annotations

import warnings

import colour
import numpy as np
import pytest

from spcp.booth import paints, render, spectra

BABEL = colour.SDS_COLOURCHECKERS["BabelColor Average"]
CMFS = colour.MSDS_CMFS["CIE 1931 2 Degree Standard Observer"]


def _srgb8(rgb):
    return np.rint(np.clip(rgb, 0, 1) * 255).astype(int)


def test_srgb_matches_colour_science_sd_to_xyz_under_d65():
    # Every BabelColor patch, through colour-science's own sd_to_XYZ (ASTM E308) and sRGB.
    names = list(BABEL)
    refl = np.stack([spectra.patch_reflectance(n) for n in names])
    ours = spectra.reflectance_to_srgb(refl)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        ref = np.stack([colour.XYZ_to_sRGB(
            colour.sd_to_XYZ(BABEL[n], CMFS, colour.SDS_ILLUMINANTS["D65"]) / 100)
            for n in names])
    assert np.abs(_srgb8(ours) - _srgb8(ref)).max() <= 1
    assert np.abs(ours - np.clip(ref, 0, 1)).max() < 1e-6


def test_xyz_reproduces_published_babelcolor_chromaticities():
    # BabelColor publishes the patches' xyY under D50; our weights with D50 must give them,
    # and the sRGB derived from both (Bradford to D65) must agree within 1 8-bit level.
    ref = colour.CCS_COLOURCHECKERS["BabelColor Average"]
    names = list(ref.data)
    xyz_pub = colour.xyY_to_XYZ(np.stack([ref.data[n] for n in names]))
    xyz = spectra.reflectance_to_xyz(np.stack([spectra.patch_reflectance(n) for n in names]),
                                     "D50")
    assert np.abs(xyz - xyz_pub).max() < 5e-4
    kw = dict(illuminant=ref.illuminant, chromatic_adaptation_transform="Bradford")
    diff = _srgb8(colour.XYZ_to_sRGB(xyz, **kw)) - _srgb8(colour.XYZ_to_sRGB(xyz_pub, **kw))
    assert np.abs(diff).max() <= 1


def test_base_coats_are_measured_ohta_values():
    ohta = colour.SDS_COLOURCHECKERS["ColorChecker N Ohta"]["red"]
    assert np.allclose(spectra.base_coat("red"), [ohta[w] for w in spectra.WAVELENGTHS_NM])
    assert not np.allclose(spectra.base_coat("red"), spectra.paint_masstone("red"))


def test_saunderson_round_trip():
    r = np.linspace(0.0, 0.95, 50)
    assert np.allclose(render.to_external(render.to_internal(r)), r, atol=1e-12)


@pytest.mark.parametrize("paint", list(spectra.PATCHES))
def test_zero_thickness_gives_base_thick_layer_gives_masstone(paint):
    p = paints.booth_paint(paint)
    bases = np.stack([spectra.base_coat(b) for b in ("red", "green", "blue", "white")])
    at_zero = render.layered_reflectance(bases, [(p, np.zeros(4))])
    assert np.allclose(at_zero, bases, atol=1e-12)
    thick = render.layered_reflectance(bases, [(p, np.full(4, 1e4))])
    assert np.allclose(thick, np.broadcast_to(p.masstone, bases.shape), atol=1e-9)
    # and in 8-bit sRGB the thick film is the masstone's color whatever the base
    srgb = render.render_srgb(bases, [(p, np.full(4, 1e4))])
    assert np.abs(srgb - spectra.reflectance_to_srgb(p.masstone)).max() < 1e-6


def test_two_coats_of_one_paint_equal_one_coat_of_their_sum():
    # Kubelka-Munk composition: X1 over (X2 over base) = (X1 + X2) over base.
    p, base = paints.booth_paint("green"), spectra.base_coat("red")
    x1, x2 = np.array([0.5, 3.0, 12.0]), np.array([2.0, 7.0, 30.0])
    two = render.layered_reflectance(base, [(p, x2), (p, x1)])
    one = render.layered_reflectance(base, [(p, x1 + x2)])
    assert np.allclose(two, one, atol=1e-12)


def test_layer_order_matters():
    red, blue = paints.booth_paint("red"), paints.booth_paint("blue")
    base = spectra.base_coat("white")
    a = render.render_srgb(base, [(red, 10.0), (blue, 10.0)])
    b = render.render_srgb(base, [(blue, 10.0), (red, 10.0)])
    assert np.abs(a - b).max() > 0.05


@pytest.mark.parametrize("paint", list(spectra.PATCHES))
def test_hiding_thickness_has_contrast_ratio_098(paint):
    p = paints.booth_paint(paint)
    assert 15.0 <= p.hiding_um <= 60.0
    assert paints.hiding_thickness_um(p) == pytest.approx(p.hiding_um, rel=1e-6)
    cr = paints.contrast_ratio(p, [0.9 * p.hiding_um, p.hiding_um, 1.1 * p.hiding_um])
    assert cr[0] < 0.98 < cr[2]
    assert cr[1] == pytest.approx(0.98, abs=1e-6)
    curve = paints.contrast_ratio(p, np.linspace(0, 200, 201))
    assert np.all(np.diff(curve) >= -1e-12)          # monotone; strictly until it saturates
    assert np.all(np.diff(curve)[curve[:-1] < 0.999] > 0)
    assert curve[0] == pytest.approx(spectra.luminance_y(spectra.base_coat("black"))
                                     / spectra.luminance_y(spectra.base_coat("white")))


def test_paint_from_spectrum_scales_to_any_hiding():
    m = spectra.paint_masstone("orange")
    a = paints.paint_from_spectrum("orange", m, 20.0)
    b = paints.paint_from_spectrum("orange", m, 40.0)
    assert paints.hiding_thickness_um(a) == pytest.approx(20.0, rel=1e-6)
    assert np.allclose(a.k_per_um / a.s_per_um, b.k_per_um / b.s_per_um)  # same masstone
    assert np.allclose(a.s_per_um, 2 * b.s_per_um)


def test_unknown_paint_is_input_error():
    from spcp._plumbing.errors import InputError

    with pytest.raises(InputError, match="no paint 'teal'"):
        paints.booth_paint("teal")
