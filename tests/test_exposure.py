"""The post capture's exposure fitted to the pre capture's (spcp.ingest.exposure)."""
from __future__ import annotations

import numpy as np
import pytest

from spcp._plumbing.errors import InputError
from spcp.ingest.exposure import MIN_POINTS, Exposure, fit_exposure
from spcp.physics.color import linear_to_srgb, srgb_to_linear

GAINS = np.array([1.06, 0.97, 1.03])


def _pairs(rng, pre, noise=0.003, gains=GAINS):
    """Post colors of the same surfaces with the exposure changed: linear post = pre / gain."""
    post = linear_to_srgb(srgb_to_linear(pre) / gains)
    return np.clip(pre + noise * rng.standard_normal(pre.shape), 0, 1), \
        np.clip(post + noise * rng.standard_normal(pre.shape), 0, 1)


@pytest.mark.parametrize("colors", ["varied", "one"])
@pytest.mark.parametrize("model", ["gain", "gain-offset", "matrix"])
def test_each_model_recovers_a_changed_exposure(model, colors):
    rng = np.random.default_rng(0)
    pre = (rng.uniform(0.1, 0.9, (3000, 3)) if colors == "varied"
           else np.tile([0.6, 0.3, 0.25], (3000, 1)))
    a, b = _pairs(rng, pre)
    e = fit_exposure(a, b, model=model)
    assert e.applied and e.model == model
    np.testing.assert_allclose(e.gains, GAINS, rtol=2e-3)
    assert e.residual < e.residual_before
    # the correction carries other colors of the post capture onto the pre exposure; from one
    # surface color an offset or a cross term is a guess of the prior, so they carry them less
    # well than a gain does (what chose the default: docs/capture-format.md)
    test = rng.uniform(0.05, 0.95, (500, 3))
    err = e.apply(linear_to_srgb(srgb_to_linear(test) / GAINS)) - test
    limit = 0.002 if colors == "varied" or model == "gain" else 0.01
    assert np.sqrt(np.mean(np.sum(err ** 2, axis=1))) < limit


def test_gain_against_an_independent_least_squares():
    """With varied colors the 3x3 model is plain least squares: numpy's lstsq agrees."""
    rng = np.random.default_rng(1)
    a, b = _pairs(rng, rng.uniform(0.1, 0.9, (4000, 3)), noise=0.0005)
    e = fit_exposure(a, b, model="matrix")
    ref = np.linalg.lstsq(srgb_to_linear(b), srgb_to_linear(a), rcond=None)[0].T
    np.testing.assert_allclose(e.matrix, ref, atol=2e-3)


def test_an_unchanged_exposure_is_left_alone():
    rng = np.random.default_rng(2)
    pre = np.tile([0.5, 0.4, 0.3], (3000, 1))
    a, b = _pairs(rng, pre, gains=np.ones(3))
    e = fit_exposure(a, b)
    assert not e.applied and e.significance < 21.11
    colors = rng.random((10, 3))
    assert e.apply(colors) is colors or np.array_equal(e.apply(colors), colors)
    np.testing.assert_allclose(e.gains, 1.0, atol=1e-3)


def test_too_few_pairs_and_clipped_colors_are_not_fitted():
    rng = np.random.default_rng(3)
    a, b = _pairs(rng, rng.uniform(0.2, 0.8, (MIN_POINTS - 1, 3)))
    e = fit_exposure(a, b)
    assert not e.applied and e.model == "none" and "not fitted" in e.warnings[0]
    white = np.ones((500, 3))             # saturated: says nothing about the gain
    assert not fit_exposure(white, white * 0.95).applied
    with pytest.raises(InputError, match="exposure"):
        fit_exposure(a, b, model="curve")


def test_outliers_among_the_pairs_do_not_move_the_gains():
    rng = np.random.default_rng(4)
    a, b = _pairs(rng, rng.uniform(0.2, 0.8, (3000, 3)))
    b[:150] = rng.uniform(0, 1, (150, 3))            # a missed fleck of paint, glints
    e = fit_exposure(a, b)
    np.testing.assert_allclose(e.gains, GAINS, rtol=3e-3)
    assert e.points < 2900


def test_exposure_round_trips_through_json():
    rng = np.random.default_rng(5)
    e = fit_exposure(*_pairs(rng, rng.uniform(0.2, 0.8, (1000, 3))), model="gain-offset")
    back = Exposure.from_dict(e.to_dict())
    assert back.to_dict() == e.to_dict()
    np.testing.assert_array_equal(back.apply(np.full((2, 3), 0.4)), e.apply(np.full((2, 3), 0.4)))
