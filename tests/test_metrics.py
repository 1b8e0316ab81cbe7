"""Metrics against hand-computed values (Eq. 24, Eq. 25, CIEDE2000 of neutral greys)."""
from __future__ import annotations

import numpy as np
import pytest

from spcp.models.metrics import MRE_FLOOR, color_metrics, de2000, delta_e2000, mre, rmse


def test_rmse_is_eq24_mean_over_all_points():
    pred = np.array([[0.0, 0.0, 0.0], [0.3, 0.4, 0.0], [0.1, 0.1, 0.1]])
    true = np.array([[0.0, 0.0, 0.0], [0.0, 0.0, 0.0], [0.1, 0.1, 0.1]])
    # squared L2 errors 0, 0.25, 0 -> mean over n = 3 points (not from i = j)
    assert rmse(pred, true) == pytest.approx(np.sqrt(0.25 / 3), rel=1e-12)
    # not the per-channel RMSE (that would divide by 3 n)
    assert rmse(pred, true) != pytest.approx(np.sqrt(0.25 / 9))


def test_mre_is_eq25_in_percent():
    true = np.array([[0.3, 0.4, 0.0], [1.0, 0.0, 0.0]])
    pred = np.array([[0.6, 0.8, 0.0], [1.0, 0.0, 0.0]])
    # ||e|| / ||y|| = 0.5 / 0.5 and 0 / 1 -> mean 0.5 -> 50 %
    assert mre(pred, true) == pytest.approx(50.0, rel=1e-12)


def test_mre_of_exact_black_uses_one_8bit_step():
    true = np.zeros((1, 3))
    pred = np.full((1, 3), 1 / 255)
    assert np.isfinite(mre(pred, true))
    assert mre(pred, true) == pytest.approx(np.sqrt(3) * 100, rel=1e-9)
    assert MRE_FLOOR == pytest.approx(1 / 255)


def _lstar_of_grey(v: float) -> float:
    # sRGB transfer function, then CIE L* of the luminance (white Y = 1)
    y = v / 12.92 if v <= 0.04045 else ((v + 0.055) / 1.055) ** 2.4
    f = y ** (1 / 3) if y > (6 / 29) ** 3 else y / (3 * (6 / 29) ** 2) + 4 / 29
    return 116 * f - 16


@pytest.mark.parametrize("v1,v2", [(0.2, 0.3), (0.5, 0.9), (0.05, 0.6)])
def test_de2000_of_neutral_greys_is_lightness_term(v1, v2):
    # for a = b = 0, CIEDE2000 reduces to |dL| / S_L, S_L = 1 + 0.015 (L - 50)^2 /
    # sqrt(20 + (L - 50)^2) at the mean lightness L
    l1, l2 = _lstar_of_grey(v1), _lstar_of_grey(v2)
    lm = (l1 + l2) / 2
    s_l = 1 + 0.015 * (lm - 50) ** 2 / np.sqrt(20 + (lm - 50) ** 2)
    got = de2000(np.full((1, 3), v1), np.full((1, 3), v2))
    assert got == pytest.approx(abs(l1 - l2) / s_l, abs=2e-3)


def test_de2000_white_black_and_identity():
    white, black = np.ones((1, 3)), np.zeros((1, 3))
    assert de2000(white, black) == pytest.approx(100.0, abs=1e-4)
    rgb = np.random.default_rng(0).random((50, 3))
    np.testing.assert_allclose(delta_e2000(rgb, rgb), 0.0, atol=1e-9)
    assert de2000(rgb[::-1], rgb) > 1.0


def test_color_metrics_and_shape_checks():
    rng = np.random.default_rng(1)
    a, b = rng.random((20, 3)), rng.random((20, 3))
    m = color_metrics(a, b)
    assert set(m) == {"rmse", "mre", "de2000", "n"} and m["n"] == 20
    assert m["rmse"] == rmse(a, b) and m["mre"] == mre(a, b)
    with pytest.raises(ValueError):
        rmse(a, b[:5])
    with pytest.raises(ValueError):
        rmse(np.zeros((0, 3)), np.zeros((0, 3)))
