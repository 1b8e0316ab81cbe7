"""Kubelka-Munk layer reflectance (Eq. 1, with coth) and its limits."""
from __future__ import annotations

import numpy as np
import pytest

from spcp.physics.kubelka_munk import ks_from_r_inf, layer_reflectance, r_inf_from_ks

# K and S in 1/um, a spread from weakly to strongly absorbing paints.
K = np.array([0.001, 0.01, 0.05, 0.3, 2.0])
S = np.array([0.02, 0.1, 0.05, 0.6, 0.5])
RG = np.array([0.0, 0.05, 0.35, 0.8, 1.0])


def grid():
    k, s, rg = np.meshgrid(K, S, RG, indexing="ij")
    return k.ravel(), s.ravel(), rg.ravel()


def coth_formula(k, s, x, rg):
    """Eq. 1 written literally with coth(bSX) = 1 / tanh(bSX)."""
    a = 1 + k / s
    b = np.sqrt(a ** 2 - 1)
    coth = 1 / np.tanh(b * s * x)
    return (1 - rg * (a - b * coth)) / (a - rg + b * coth)


def test_zero_thickness_gives_the_background():
    k, s, rg = grid()
    np.testing.assert_allclose(layer_reflectance(k, s, 0.0, rg), rg, rtol=0, atol=1e-15)
    np.testing.assert_allclose(layer_reflectance(k, s, 1e-9, rg), rg, atol=1e-8)


def test_infinite_thickness_gives_the_masstone():
    k, s, rg = grid()
    r_inf = r_inf_from_ks(k / s)
    a = 1 + k / s
    np.testing.assert_allclose(r_inf, a - np.sqrt(a ** 2 - 1), rtol=1e-14)
    for x in (1e4 / np.minimum(k, s), 1e300):
        np.testing.assert_allclose(layer_reflectance(k, s, x, rg), r_inf, rtol=1e-9)
    assert np.isfinite(layer_reflectance(k, s, np.inf, rg)).all()


def test_matches_the_coth_formula():
    k, s, rg = grid()
    for x in (0.5, 5.0, 20.0, 80.0):
        np.testing.assert_allclose(layer_reflectance(k, s, x, rg), coth_formula(k, s, x, rg),
                                   rtol=1e-10)


def test_stacking_two_layers_equals_one_thick_layer():
    # A layer X1 + X2 thick is layer X2 over (layer X1 over Rg): the K-M equations compose.
    k, s, rg = grid()
    x1, x2 = 3.0, 11.0
    under = layer_reflectance(k, s, x1, rg)
    np.testing.assert_allclose(layer_reflectance(k, s, x2, under),
                               layer_reflectance(k, s, x1 + x2, rg), rtol=1e-10)


def test_moves_monotonically_from_background_to_masstone():
    k, s, rg = grid()
    x = np.geomspace(0.01, 1e4, 60)[:, None]
    r = layer_reflectance(k, s, x, rg)
    r_inf = r_inf_from_ks(k / s)
    step = np.diff(r, axis=0) * np.sign(r_inf - rg)
    assert np.all(step >= -1e-15)
    assert r.min() >= 0 and r.max() <= 1


def test_ks_and_masstone_are_inverse():
    r = np.linspace(0.01, 0.99, 99)
    np.testing.assert_allclose(r_inf_from_ks(ks_from_r_inf(r)), r, rtol=1e-12)
    ks = np.geomspace(1e-3, 1e3, 50)
    np.testing.assert_allclose(ks_from_r_inf(r_inf_from_ks(ks)), ks, rtol=1e-9)


def test_broadcasts_over_wavelengths_and_points():
    k = np.linspace(0.01, 0.5, 31)                 # (L,) per wavelength
    s = np.full(31, 0.2)
    x = np.array([[0.0], [4.0], [40.0]])            # (N, 1) per point
    rg = np.linspace(0.2, 0.6, 31)
    r = layer_reflectance(k, s, x, rg)
    assert r.shape == (3, 31)
    np.testing.assert_allclose(r[0], rg, atol=1e-15)
    np.testing.assert_allclose(r[1], coth_formula(k, s, 4.0, rg), rtol=1e-10)


@pytest.mark.parametrize("r_inf", [0.05, 0.5, 0.9])
def test_single_constant_example(r_inf):
    # A layer over its own masstone stays at the masstone, whatever its thickness.
    ks = ks_from_r_inf(r_inf)
    s = 0.1
    np.testing.assert_allclose(layer_reflectance(ks * s, s, [0.3, 3.0, 30.0], r_inf), r_inf,
                               rtol=1e-12)
