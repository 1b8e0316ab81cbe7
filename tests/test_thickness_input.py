"""The networks' film input (spcp.models.networks.THICKNESS_INPUTS): Eq. 11's min-max, the
paper's and the default, or the log-scaled film that spreads the thin films."""
from __future__ import annotations

import json

import numpy as np
import pandas as pd
import pytest
from factories import _MASS

from spcp._plumbing.errors import InputError
from spcp.ingest.palette import Palette
from spcp.ingest.schema import Normalization
from spcp.models.evaluation import evaluate_model
from spcp.models.features import features
from spcp.models.registry import load_model, make_model
from spcp.models.train import train_model


def _thin_rows(n: int = 4000, seed: int = 0):
    """Films log-uniform over 0.01-100 um whose color moves within the first micron
    (hide = 1 - exp(-t / 0.4 um)), as a spray's thin edge does: min-max puts every film
    below 1 um into the bottom 1 % of its input."""
    rng = np.random.default_rng(seed)
    paint = rng.choice([1, 3], size=n)
    base = np.clip(_MASS[rng.choice([0, 2, 4], size=n)] + rng.normal(0, 0.03, (n, 3)), 0, 1)
    t = 10 ** rng.uniform(-2, 2, n)
    norm = Normalization(float(t.min()), float(t.max()))
    hide = (1.0 - np.exp(-t / 0.4))[:, None]
    painted = np.clip(base * (1 - hide) + _MASS[paint] * hide + rng.normal(0, 0.005, (n, 3)),
                      0, 1)
    pal = Palette()
    df = pd.DataFrame({
        "capture": "thin", "x": 0.0, "y": 0.0, "z": 0.5,
        "base_r": base[:, 0], "base_g": base[:, 1], "base_b": base[:, 2], "thickness_um": t,
        "thickness_norm": norm.normalize(t), "paint": [pal.name(c) for c in paint],
        "paint_class": paint, "painted_r": painted[:, 0], "painted_g": painted[:, 1],
        "painted_b": painted[:, 2],
        "split": rng.choice(["train", "val", "test"], p=[0.8, 0.1, 0.1], size=n)})
    return df, norm, pal


def test_the_log_input_maps_zero_to_zero_the_thickest_to_one_and_spreads_thin_films():
    norm = Normalization(0.0, 100.0)
    m = make_model("spcp-ann", 8, normalization=norm, thickness_input="log",
                   thickness_scale_um=1.0)
    t = np.array([0.0, 0.1, 1.0, 10.0, 100.0])
    X = features(np.full((5, 3), 0.5), norm.normalize(t), np.zeros(5, int), 8)
    u = m._inputs(X)[:, 3]
    assert u[0] == 0.0 and u[-1] == pytest.approx(1.0)
    assert np.all(np.diff(u) > 0)
    assert u[2] == pytest.approx(np.log(2) / np.log(101), rel=1e-6)     # 0.15, min-max 0.01
    assert np.array_equal(m._inputs(X)[:, [0, 1, 2, 4]], X[:, [0, 1, 2, 4]])
    plain = make_model("spcp-ann", 8, normalization=norm)
    assert plain.hp["thickness_input"] == "minmax" and plain._inputs(X) is X   # the paper's


@pytest.mark.parametrize("hp", [{"thickness_input": "cubic"}, {"thickness_scale_um": 0.0},
                                {"thickness_scale_um": -1.0}, {"thickness_scale_um": "1"}])
def test_a_bad_input_setting_is_refused(hp):
    with pytest.raises(ValueError, match="thickness_"):
        make_model("spcp-ann", 8, normalization=Normalization(0.0, 10.0), **hp)


def test_the_log_input_learns_thin_films_min_max_cannot_resolve(tmp_path):
    df, norm, pal = _thin_rows()
    thin = df[(df.thickness_um < 1.0)]
    scores = {}
    for how in ("minmax", "log"):
        model, _ = train_model("spcp-ann", df, norm, pal, seed=0, epochs=25,
                               thickness_input=how, thickness_scale_um=0.1)
        scores[how] = (evaluate_model(model, df, "test")["rmse"],
                       evaluate_model(model, thin, "test")["rmse"])
        if how == "log":
            model.save(tmp_path / "m")
            again = load_model(tmp_path / "m")
            assert again.hp["thickness_input"] == "log"
            X = features(df[["base_r", "base_g", "base_b"]].to_numpy(),
                         df.thickness_norm.to_numpy(), df.paint_class.to_numpy(), pal.n_classes)
            assert np.array_equal(again.predict(X), model.predict(X))
    assert scores["log"][1] < 0.6 * scores["minmax"][1]      # the films under a micron
    assert scores["log"][0] < scores["minmax"][0]


def test_a_model_file_with_an_unknown_input_is_refused(tmp_path):
    df, norm, pal = _thin_rows(600)
    model, _ = train_model("spcp-ann", df, norm, pal, seed=0, epochs=1, thickness_input="log")
    model.save(tmp_path / "m")
    meta = json.loads((tmp_path / "m" / "model.json").read_text())
    meta["hyperparameters"]["thickness_input"] = "cubic"
    (tmp_path / "m" / "model.json").write_text(json.dumps(meta))
    with pytest.raises(InputError, match="model"):
        load_model(tmp_path / "m")
