"""Models: features, parameter counts, the gate, safe save/load of every kind, sklearn parity."""
from __future__ import annotations

import json

import numpy as np
import pytest
import torch
from factories import fit_every_kind, synthetic_dataset

from spcp._plumbing.errors import InputError
from spcp.models.features import features, split_arrays
from spcp.models.networks import SPCPANNNet
from spcp.models.protocol import MODEL_KINDS
from spcp.models.registry import load_model, make_model


@pytest.fixture(scope="module")
def data():
    df, norm, pal = synthetic_dataset()
    return split_arrays(df, pal.n_classes), norm, pal


@pytest.fixture(scope="module")
def fitted():
    return fit_every_kind(*synthetic_dataset())


def test_features_layout():
    X = features(np.array([[0.1, 0.2, 0.3], [1, 1, 1]]), np.array([0.5, 0.0]),
                 np.array([2, 0]), 4)
    assert X.dtype == np.float32 and X.shape == (2, 8)
    np.testing.assert_allclose(X[0], [0.1, 0.2, 0.3, 0.5, 0, 0, 1, 0], rtol=1e-6)
    np.testing.assert_allclose(X[1], [1, 1, 1, 0, 1, 0, 0, 0])
    with pytest.raises(ValueError):
        features(np.zeros((1, 3)), np.zeros(1), np.array([4]), 4)


def test_parameter_counts():
    # SPCP-ANN with the default palette (8 classes, 12 features), layer by layer:
    # base/gate/thickness branches 3 x (in*64+64 + 64*64+64), link (136*124+124),
    # 4 residual blocks of 2 x (124*124+124), output 124*3+3.
    expect = (3 * 64 + 64 + 4160) + 2 * (64 + 64 + 4160) + (136 * 124 + 124) \
        + 8 * (124 * 124 + 124) + 375
    ann = make_model("spcp-ann", 8)
    assert ann.n_parameters() == expect == 154_355
    assert make_model("mlp", 8).n_parameters() == 12 * 194 + 194 + 4 * (194 * 194 + 194) \
        + 194 * 3 + 3 == 154_427
    assert make_model("mlp-pso", 8, hidden=62, lr=0.01).n_parameters() == 62 * 13 + 62 * 3 + 3
    assert abs(ann.n_parameters() - 155_000) < 5_000  # Table 3: about 155k


def test_gate_really_gates():
    torch.manual_seed(0)
    net = SPCPANNNet(4, width=8, hidden=16, blocks=2).eval()
    x = torch.rand(64, 8)
    x[:, 4:] = torch.nn.functional.one_hot(torch.randint(0, 4, (64,)), 4).float()
    # the gate is a function of the thickness column alone and changes with it
    g_thin = net.gate_values(torch.cat([x[:, :3], torch.zeros(64, 1), x[:, 4:]], 1))
    g_thick = net.gate_values(torch.cat([x[:, :3], torch.ones(64, 1), x[:, 4:]], 1))
    assert (g_thin > 0).all() and (g_thin < 1).all()
    assert not torch.allclose(g_thin, g_thick)
    x_other_base = x.clone()
    x_other_base[:, :3] = torch.rand(64, 3)
    with torch.no_grad():
        assert torch.allclose(net.gate_values(x), net.gate_values(x_other_base))
        # gate open: the base color matters; gate closed (zero): it has no influence at all
        assert not torch.allclose(net(x), net(x_other_base))
        zero = torch.zeros(64, 8)
        torch.testing.assert_close(net(x, gate_override=zero), net(x_other_base, zero))
        # and the gate multiplies the base features element-wise (Eq. 19)
        half = torch.full((64, 8), 0.5)
        base_feat = net.base(x[:, :3])
        z_half = net.link(torch.cat([base_feat * 0.5, net.thick(x[:, 3:4]), x[:, 4:]], 1))
        torch.testing.assert_close(net(x, half), net.out(net.trunk(z_half)))


@pytest.mark.parametrize("kind", MODEL_KINDS)
def test_save_load_predicts_identically(kind, fitted, data, tmp_path):
    arrays, norm, pal = data
    m = fitted[kind]
    X = arrays["test"][0]
    m.save(tmp_path / kind)
    meta = json.loads((tmp_path / kind / "model.json").read_text())
    assert meta["kind"] == kind and meta["normalization"]["thickness_max_um"] == \
        norm.thickness_max_um and meta["palette"]["paints"]["blue"] == 3
    back = load_model(tmp_path / kind)
    assert type(back) is type(m) and back.n_parameters() == m.n_parameters()
    np.testing.assert_array_equal(back.predict(X), m.predict(X))
    assert back.normalization.thickness_min_um == norm.thickness_min_um
    assert back.history["best_val_rmse"] == m.history["best_val_rmse"]


@pytest.mark.parametrize("kind", ["lr", "adaboost", "rf", "svr"])
def test_numpy_prediction_equals_sklearn(kind, fitted, data):
    X = data[0]["test"][0]
    m = fitted[kind]
    ours = m._predict(X)  # before clipping to [0, 1]
    np.testing.assert_allclose(ours, m.sk.predict(X), rtol=1e-10, atol=1e-12)


def test_predict_painted_keeps_unpainted_and_clips(fitted, data):
    _, norm, _ = data
    m = fitted["rf"]
    base = np.array([[0.2, 0.3, 0.4], [0.2, 0.3, 0.4], [0.2, 0.3, 0.4]])
    t = np.array([0.0, norm.thickness_max_um, 50 * norm.thickness_max_um])
    out = m.predict_painted(base, t, 3)
    np.testing.assert_array_equal(out[0], base[0])  # zero thickness keeps its color
    np.testing.assert_array_equal(out[1], out[2])   # beyond the training max: clipped to 1
    assert not np.allclose(out[1], base[1])


def test_refuses_unfitted_and_foreign_folders(tmp_path):
    with pytest.raises(ValueError):
        make_model("lr", 8).save(tmp_path / "m")
    capture = tmp_path / "capture"
    capture.mkdir()
    (capture / "capture.json").write_text("{}")
    df, norm, pal = synthetic_dataset(400)
    a = split_arrays(df, pal.n_classes)
    m = make_model("lr", pal.n_classes, normalization=norm, palette=pal)
    m.fit(*a["train"], *a["val"])
    with pytest.raises(InputError):
        m.save(capture)  # never write a model over someone's data
    with pytest.raises(InputError):
        make_model("gpt", 8)


def test_one_list_of_kinds():
    from spcp.commands.train import KINDS
    from spcp.models.base import ColorModel, register
    from spcp.models.registry import REGISTRY

    assert KINDS is MODEL_KINDS and sorted(REGISTRY) == sorted(MODEL_KINDS)

    class Stray(ColorModel):
        name = "gpt"
    with pytest.raises(ValueError):
        register(Stray)
