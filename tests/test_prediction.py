"""The color table (spcp.planning.prediction.Predictor) against the model's direct prediction."""
from __future__ import annotations

import numpy as np
import pytest
from factories import T_MAX_UM, km_model

from spcp._plumbing.errors import InputError
from spcp.planning.prediction import Predictor, adaptive_nodes, predict_colors, tabulate


@pytest.fixture(scope="module")
def model():
    return km_model()


def _bases(n: int, seed: int = 0) -> np.ndarray:
    rng = np.random.default_rng(seed)
    return np.clip(np.array([0.85, 0.8, 0.7]) + 0.03 * rng.standard_normal((n, 3)), 0, 1)


def _films(shape, rng) -> np.ndarray:
    """Thicknesses over the table, denser toward thin films; none in the look-up's first
    bin (1/65536 of the span, where the table blends the bare base into the model's thinnest
    film)."""
    return T_MAX_UM * np.maximum(rng.random(shape) ** 2, 1e-4)


def test_table_matches_direct_prediction_one_pass(model):
    base = _bases(300)
    pred = Predictor(model, base, "green", thickness_max_um=T_MAX_UM, show_progress=False)
    rng = np.random.default_rng(1)
    t = _films((5, len(base)), rng)
    direct = predict_colors(model, np.tile(base, (5, 1)), t.reshape(-1), "green")
    err = np.abs(pred(t) - direct.reshape(5, -1, 3)).max(axis=-1)
    print(f"one pass, {pred.levels} levels: |table - model| max {err.max():.2e}, "
          f"99th percentile {np.percentile(err, 99):.2e}")
    # the largest errors sit at the ReLU network's kinks, which linear interpolation rounds
    assert err.max() < 1e-2 and np.percentile(err, 99) < 4e-3


def test_table_matches_direct_prediction_two_passes(model):
    base = _bases(120)
    pred = Predictor(model, base, ["green", "blue"], thickness_max_um=T_MAX_UM,
                     show_progress=False)
    rng = np.random.default_rng(2)
    t = _films((2, 3, len(base)), rng)
    first = predict_colors(model, np.tile(base, (3, 1)), t[0].reshape(-1), "green")
    direct = predict_colors(model, first, t[1].reshape(-1), "blue").reshape(3, -1, 3)
    err = np.abs(pred(t) - direct).max(axis=-1)
    print(f"two passes, {pred.levels}^2 levels: |table - model| max {err.max():.2e}, "
          f"99th percentile {np.percentile(err, 99):.2e}")
    assert err.max() < 3e-2 and np.percentile(err, 99) < 2e-2


def test_lattice_tabulation_matches_direct(model):
    """Many distinct bases go through an RGB lattice; it stays close to the model."""
    base = _bases(2000, seed=3)
    nodes = adaptive_nodes(model, base[:8], "blue", T_MAX_UM, 17)
    direct = tabulate(model, base, nodes, "blue", exact_rows=10 ** 9)
    lattice = tabulate(model, base, nodes, "blue", exact_rows=100, rgb_step=1 / 32)
    err = np.abs(direct - lattice).max()
    print(f"RGB lattice 1/32: max |lattice - model| = {err:.2e}")
    assert err < 5e-3
    assert not np.array_equal(direct, lattice)  # the lattice path did run


def test_progress_total_is_the_rows_tabulated(model):
    """The bar's total (tabulated_rows) is what tabulate asks the model for, both ways."""
    from spcp.planning.prediction import tabulated_rows

    class Counter:
        n = 0

        def update(self, k):
            self.n += k

    base = _bases(2000, seed=4)
    nodes = adaptive_nodes(model, base[:8], "blue", T_MAX_UM, 9)
    for kw in ({"exact_rows": 10 ** 9}, {"exact_rows": 100, "rgb_step": 1 / 16}):
        bar = Counter()
        tabulate(model, base, nodes, "blue", bar=bar, **kw)
        assert bar.n == tabulated_rows(base, len(nodes), **kw) > 0


def test_zero_thickness_is_the_base_and_beyond_max_saturates(model):
    base = _bases(50)
    pred = Predictor(model, base, "blue", thickness_max_um=T_MAX_UM, show_progress=False)
    np.testing.assert_allclose(pred(np.zeros(len(base))), base, atol=1e-6)
    np.testing.assert_allclose(pred(np.full(len(base), 3 * T_MAX_UM)),
                               pred(np.full(len(base), T_MAX_UM)), atol=1e-6)


def test_shapes_and_layouts_agree(model):
    base = _bases(40)
    pred = Predictor(model, base, "green", thickness_max_um=T_MAX_UM, show_progress=False)
    t = np.random.default_rng(4).random((2, 3, len(base))) * T_MAX_UM
    c = pred(t)
    assert c.shape == (2, 3, len(base), 3) and c.dtype == np.float32
    np.testing.assert_array_equal(c[1, 2], pred(t[1, 2]))
    pf = pred.colors_points_first(np.ascontiguousarray(t.reshape(1, 6, -1).transpose(0, 2, 1)))
    np.testing.assert_array_equal(pf.transpose(1, 0, 2).reshape(c.shape), c)
    with pytest.raises(ValueError):
        pred(np.zeros(len(base) + 1))


def test_coefficient_and_corner_layouts_agree(model, monkeypatch):
    import spcp.planning.prediction as prediction

    base = _bases(60)
    t = _films((2, 4, len(base)), np.random.default_rng(5))
    for paints, tt in (("green", t[0]), (["green", "blue"], t)):
        fast = Predictor(model, base, paints, thickness_max_um=T_MAX_UM, show_progress=False)
        monkeypatch.setattr(prediction, "_COEF_BYTES", 0)
        corners = Predictor(model, base, paints, thickness_max_um=T_MAX_UM,
                            show_progress=False)
        monkeypatch.undo()
        assert fast._coef is not None and corners._coef is None
        np.testing.assert_allclose(fast(tt), corners(tt), atol=2e-6)


def test_blocked_threaded_look_up_is_the_plain_formula(model, monkeypatch):
    """The coefficient look-up in point blocks on several threads gives, bit for bit, the
    one-shot formula c0 + f1 c1 (+ f2 (c2 + f1 c3)) over all points."""
    import spcp.planning.prediction as prediction

    base = _bases(900)
    rng = np.random.default_rng(7)
    for paints in ("green", ["green", "blue"]):
        pred = Predictor(model, base, paints, thickness_max_um=T_MAX_UM, show_progress=False)
        n_pass = len(pred.paints)
        t = np.ascontiguousarray(_films((n_pass, len(base), 24), rng).astype(np.float32))
        g = pred.levels
        loc = [pred._locate(j, t[j]) for j in range(n_pass)]
        cell = loc[0][0] if n_pass == 1 else loc[0][0] * (g - 1) + loc[1][0]
        c = np.take(pred._coef, pred.inverse[:, None] * (g - 1) ** n_pass + cell, axis=0)
        f1 = loc[0][1][..., None]
        want = (c[..., :3] + f1 * c[..., 3:] if n_pass == 1 else
                c[..., :3] + f1 * c[..., 3:6] + loc[1][1][..., None] * (c[..., 6:9]
                                                                       + f1 * c[..., 9:]))
        monkeypatch.setattr(prediction, "_BLOCK_ELEMENTS", 1000)  # 22 blocks
        for threads in (1, 2):
            monkeypatch.setattr(prediction, "_look_up_threads", lambda: threads)
            np.testing.assert_array_equal(pred.colors_points_first(t), want)
        monkeypatch.undo()


def test_nodes_follow_the_bend(model):
    nodes = adaptive_nodes(model, _bases(4), "green", 200.0, 33)
    assert nodes[0] == 0 and nodes[-1] == 200.0 and np.all(np.diff(nodes) >= 0)
    # the color changes in the first tens of microns and saturates after: nodes crowd there
    assert np.count_nonzero(nodes < 50.0) > 16


def test_bad_inputs(model):
    with pytest.raises(InputError, match="unknown paint"):
        Predictor(model, _bases(5), "chartreuse", thickness_max_um=10.0)
    with pytest.raises(InputError):
        Predictor(model, _bases(5), "green", thickness_max_um=-1.0)
    with pytest.raises(InputError):
        Predictor(model, np.zeros((0, 3)), "green", thickness_max_um=10.0)
