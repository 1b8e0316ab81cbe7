"""The Kubelka-Munk kind (km, issue 20): a layer over the base by construction."""
from __future__ import annotations

import json

import numpy as np
import pytest
import torch
from factories import synthetic_dataset

from spcp._plumbing.errors import InputError
from spcp.models.features import split_arrays
from spcp.models.km import km_layer, spectral_matrices
from spcp.models.registry import load_model, make_model
from spcp.physics.kubelka_munk import ks_from_r_inf, layer_reflectance


@pytest.fixture(scope="module", params=["rgb", "spectral"])
def fitted(request):
    df, norm, pal = synthetic_dataset(n=1500, seed=2)
    m = make_model("km", pal.n_classes, normalization=norm, palette=pal, space=request.param,
                   epochs=6)
    m.fit(*split_arrays(df, pal.n_classes)["train"], *split_arrays(df, pal.n_classes)["val"],
          seed=0)
    return m


def test_layer_is_eq_1_and_monotone_in_the_film():
    rng = np.random.default_rng(0)
    r_g, r_inf = rng.uniform(0.01, 0.99, 50), rng.uniform(0.01, 0.99, 50)
    s = 0.3
    t = np.linspace(0.0, 30.0, 301)[:, None]
    want = layer_reflectance(ks_from_r_inf(r_inf) * s, s, t, r_g)
    got = km_layer(torch.tensor(r_g), torch.tensor(r_inf), torch.tensor(s * t)).numpy()
    np.testing.assert_allclose(got, want, atol=1e-12)
    d = np.diff(got, axis=0) * np.sign(r_inf - r_g)       # always toward the masstone
    assert (d >= -1e-12).all()


def test_spectral_recovery_round_trips_the_color():
    to_rgb, to_spec = spectral_matrices()
    np.testing.assert_allclose(to_rgb @ to_spec, np.eye(3), atol=1e-12)


def test_base_at_zero_saturates_and_needs_no_blend(fitted):
    bases = np.array([[0.9, 0.9, 0.9], [0.1, 0.1, 0.1], [0.8, 0.2, 0.2], [0.2, 0.3, 0.7]])
    for paint in (0, 1, 3, 4):
        np.testing.assert_array_equal(fitted.predict_painted(bases, np.zeros(4), paint), bases)
        far = [fitted.predict_painted(bases, np.full(4, t), paint) for t in (1e4, 1e6)]
        np.testing.assert_allclose(far[0], far[1], atol=1e-6)
        # hiding: the thick film's color does not depend on the base
        assert np.ptp(far[0], axis=0).max() < 0.02
    # no linear blend below 0.5 um: the color at 0.25 um is not halfway to the one at 0.5 um
    t = np.array([0.25, 0.5])
    c = fitted.predict_painted(np.repeat(bases[:1], 2, axis=0), t, 1)
    half = bases[0] + 0.5 * (c[1] - bases[0])
    assert np.abs(c[0] - half).max() > 1e-4


def test_rgb_layer_is_monotone_per_channel(fitted):
    if fitted.hp["space"] != "rgb":
        pytest.skip("per channel only for the rgb layer (the spectral one: per wavelength)")
    base = np.repeat([[0.6, 0.4, 0.2]], 2001, axis=0)
    c = fitted.predict_painted(base, np.linspace(0.0, 60.0, 2001), 3)
    d = np.diff(c, axis=0)
    assert ((d >= -1e-6).all(axis=0) | (d <= 1e-6).all(axis=0)).all()


def test_saved_km_reloads_equal_and_a_bad_space_is_refused(fitted, tmp_path):
    fitted.save(tmp_path / "m")
    again = load_model(tmp_path / "m")
    x = np.array([[0.5, 0.5, 0.5]])
    np.testing.assert_array_equal(again.predict_painted(x, np.array([3.0]), 1),
                                  fitted.predict_painted(x, np.array([3.0]), 1))
    meta = json.loads((tmp_path / "m" / "model.json").read_text())
    meta["hyperparameters"]["space"] = "ultraviolet"
    (tmp_path / "m" / "model.json").write_text(json.dumps(meta))
    with pytest.raises(InputError, match="corrupt model"):
        load_model(tmp_path / "m")
