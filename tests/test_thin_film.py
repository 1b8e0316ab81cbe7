"""Physical thin-film limits of ``predict_painted`` for every model kind (issue 14), and SPCP-ANN
with the log film input.

A film of nanometres leaves the base visible (Kubelka-Munk, X -> 0): 1 nm within 0.02 of the
base, 10 nm within 0.05, whatever the regressor learned at its thinnest training rows; the
color is continuous in the thickness and tends to a limit at large thickness.
"""
from __future__ import annotations

import numpy as np
import pytest
from factories import fit_every_kind, synthetic_dataset

from spcp.models.base import THIN_FILM_UM
from spcp.models.protocol import MODEL_KINDS


@pytest.fixture(scope="module")
def fitted():
    # thinnest training film 0.02 um: far below the thin-film scale, so the models' own
    # thinnest prediction is strongly painted (the failure issue 14 measured)
    df, norm, pal = synthetic_dataset(n=1500, seed=1)
    df["thickness_um"] = df["thickness_um"] - df["thickness_um"].min() + 0.02
    from spcp.ingest.dataset import Normalization

    norm = Normalization(float(df.thickness_um.min()), float(df.thickness_um.max()))
    df["thickness_norm"] = norm.normalize(df["thickness_um"].to_numpy())
    models = fit_every_kind(df, norm, pal)
    from spcp.models.train import train_model

    models["spcp-ann log"], _ = train_model("spcp-ann", df, norm, pal, seed=0, epochs=2,
                                            thickness_input="log", thickness_scale_um=0.1)
    return models


#: every kind, and SPCP-ANN with the log film input
KINDS = (*MODEL_KINDS, "spcp-ann log")

#: bases from white to black and saturated colors, every paint of the synthetic set
_BASES = np.array([[1.0, 1.0, 1.0], [0.0, 0.0, 0.0], [0.9, 0.1, 0.1], [0.1, 0.2, 0.8],
                   [0.5, 0.5, 0.5]])


@pytest.mark.parametrize("kind", KINDS)
def test_thin_film_limits(kind, fitted):
    m = fitted[kind]
    for paint in (0, 1, 3, 4):
        for t_um, tol in ((0.001, 0.02), (0.01, 0.05)):
            out = m.predict_painted(_BASES, np.full(len(_BASES), t_um), paint)
            d = np.linalg.norm(out - _BASES, axis=1)
            assert d.max() <= tol, (kind, paint, t_um, d.max())
        np.testing.assert_array_equal(m.predict_painted(_BASES, np.zeros(5), paint), _BASES)


@pytest.mark.parametrize("kind", KINDS)
def test_continuous_and_saturating(kind, fitted):
    m = fitted[kind]
    base = np.repeat(_BASES[:1], 4001, axis=0)
    t = np.linspace(0.0, 2.0, 4001)  # the thin-film ramp, 0.5 nm apart
    c = m.predict_painted(base, t, 1)
    jumps = np.linalg.norm(np.diff(c, axis=0), axis=1)
    # continuous: no jump on the ramp (its slope is at most sqrt(3) / 0.5 um); a tree's
    # steps above the ramp are the model's own thickness dependence, not a jump at 0
    ramp = t[1:] <= THIN_FILM_UM
    assert jumps[ramp].max() <= np.sqrt(3) * (t[1] - t[0]) / THIN_FILM_UM + 1e-9
    big = m.predict_painted(base[:3], np.array([1e3, 1e4, 1e6]) * m.normalization
                            .thickness_max_um, 1)
    np.testing.assert_allclose(big[0], big[1])
    np.testing.assert_allclose(big[1], big[2])
