"""Training, evaluation, the noise floor, and the train / evaluate / predict commands."""
from __future__ import annotations

import json

import numpy as np
import pytest
import torch
from factories import synthetic_dataset

from spcp.cli import main
from spcp.models.features import split_arrays
from spcp.models.fit import evaluate_rmse, fit_network
from spcp.models.networks import SPCPANNNet
from spcp.models.train import train_model


@pytest.fixture(scope="module")
def synth():
    return synthetic_dataset(2000, seed=3)


def _tensors(a):
    return [torch.tensor(x) for x in a]


def test_training_lowers_validation_rmse(synth):
    df, norm, pal = synth
    a = split_arrays(df, pal.n_classes)
    torch.manual_seed(0)
    net = SPCPANNNet(pal.n_classes, width=16, hidden=32, blocks=2)
    before = evaluate_rmse(net, *_tensors(a["val"]))
    res = fit_network(net, *a["train"], *a["val"], epochs=6, lr=1e-3, batch_size=64, seed=0)
    assert len(res.val_rmse) == res.epochs_run == 6 and not res.interrupted
    assert res.best_val_rmse == min(res.val_rmse) == res.val_rmse[res.best_epoch - 1]
    assert res.best_val_rmse < 0.6 * before
    # the net holds the best epoch's weights
    assert evaluate_rmse(net, *_tensors(a["val"])) == pytest.approx(res.best_val_rmse, rel=1e-5)
    assert res.samples_per_s > 0


def test_learning_rate_falls_along_a_cosine_to_lr_final(synth, monkeypatch):
    df, norm, pal = synth
    a = split_arrays(df, pal.n_classes)
    seen: list[float] = []
    step = torch.optim.Adam.step

    def recording(self, *args, **kwargs):
        seen.append(self.param_groups[0]["lr"])
        return step(self, *args, **kwargs)

    monkeypatch.setattr(torch.optim.Adam, "step", recording)
    n_batches = -(-len(a["train"][0]) // 64)
    for lr_final in (0.01, 1.0):
        seen.clear()
        torch.manual_seed(0)
        net = SPCPANNNet(pal.n_classes, width=8, hidden=16, blocks=1)
        fit_network(net, *a["train"], *a["val"], epochs=3, lr=2e-3, lr_final=lr_final,
                    batch_size=64, seed=0)
        assert len(seen) == 3 * n_batches and seen[0] == pytest.approx(2e-3)
        if lr_final == 1.0:                      # the paper's constant rate
            assert set(seen) == {2e-3}
        else:                                    # falls monotonically to about 2e-5
            assert all(x >= y for x, y in zip(seen, seen[1:]))
            assert seen[-1] == pytest.approx(2e-5, rel=0.05)
            half = seen[len(seen) // 2]
            assert half == pytest.approx(2e-3 * (0.01 + 0.99 * 0.5), rel=0.05)
    with pytest.raises(ValueError, match="lr_final"):
        fit_network(net, *a["train"], *a["val"], epochs=1, lr_final=1.5)


def test_same_seed_same_weights(synth):
    df, norm, pal = synth
    hp = {"width": 8, "hidden": 16, "blocks": 1}
    m1, _ = train_model("spcp-ann", df, norm, pal, epochs=2, seed=5, **hp)
    m2, _ = train_model("spcp-ann", df, norm, pal, epochs=2, seed=5, **hp)
    m3, _ = train_model("spcp-ann", df, norm, pal, epochs=2, seed=6, **hp)
    s1, s2, s3 = (m.net.state_dict() for m in (m1, m2, m3))
    assert all(torch.equal(s1[k], s2[k]) for k in s1)
    assert not all(torch.equal(s1[k], s3[k]) for k in s1)
    r1, _ = train_model("rf", df, norm, pal, seed=5, n_estimators=3)
    r2, _ = train_model("rf", df, norm, pal, seed=5, n_estimators=3)
    X = split_arrays(df, pal.n_classes)["test"][0]
    np.testing.assert_array_equal(r1.predict(X), r2.predict(X))


def test_pso_search_is_seeded_and_in_bounds(synth):
    df, norm, pal = synth
    hp = {"pso_pop": 3, "pso_generations": 2, "pso_epochs": 1, "hidden_range": [4, 20],
          "pso_max_train": 500}
    m1, h1 = train_model("mlp-pso", df, norm, pal, epochs=1, seed=2, **hp)
    m2, _ = train_model("mlp-pso", df, norm, pal, epochs=1, seed=2, **hp)
    found = m1.hp["pso_result"]
    assert 4 <= m1.hp["hidden"] <= 20 and 1e-4 <= m1.hp["lr"] <= 1e-1
    assert (m1.hp["hidden"], m1.hp["lr"]) == (m2.hp["hidden"], m2.hp["lr"])
    assert found["n_train"] == 500 and len(found["trials"]) >= 3
    assert m1.n_parameters() == found["n_parameters"]


class _Interrupting(torch.nn.Module):
    """Wraps a net and raises KeyboardInterrupt on the n-th training forward pass."""

    def __init__(self, net, at):
        super().__init__()
        self.net, self.at, self.calls = net, at, 0

    def forward(self, x):
        if self.training:
            self.calls += 1
            if self.calls == self.at:
                raise KeyboardInterrupt
        return self.net(x)


def test_interrupt_keeps_best_so_far(synth):
    df, norm, pal = synth
    a = split_arrays(df, pal.n_classes)
    torch.manual_seed(0)
    n_batches = -(-len(a["train"][0]) // 64)
    net = _Interrupting(SPCPANNNet(pal.n_classes, width=8, hidden=16, blocks=1),
                        at=2 * n_batches + 3)
    res = fit_network(net, *a["train"], *a["val"], epochs=10, batch_size=64, seed=0)
    assert res.interrupted and res.epochs_run == 2 and len(res.val_rmse) == 2
    assert evaluate_rmse(net, *_tensors(a["val"])) == pytest.approx(res.best_val_rmse, rel=1e-5)


# -- noise floor -----------------------------------------------------------------------------
@pytest.mark.parametrize("noise", [0.0, 0.02])
def test_noise_floor_matches_sensor_noise(small_capture, noise):
    from spcp.booth.truth import noise_floor
    from spcp.ingest.capture import load_capture
    from spcp.ingest.dataset import build_dataset

    cap = small_capture(id=f"nf{int(noise * 100)}", noise=noise, seed=1)
    df, _ = build_dataset([load_capture(cap)], seed=0)
    nf = noise_floor(df, [cap], split=None)
    assert nf["n"] == len(df)
    # per-channel Gaussian noise sigma -> RMSE over 3 channels ~ sigma sqrt(3); 8-bit steps
    # alone add ~ sqrt(3) / (255 sqrt(12))
    quant = np.sqrt(3) / (255 * np.sqrt(12))
    assert nf["rmse"] == pytest.approx(np.hypot(noise * np.sqrt(3), quant), rel=0.25)


def test_noise_floor_refuses_unmatched_rows(small_capture, tmp_path):
    from spcp._plumbing.errors import InputError
    from spcp.booth.truth import noise_floor
    from spcp.ingest.capture import load_capture
    from spcp.ingest.dataset import build_dataset

    cap = small_capture(id="nf-move", seed=2)
    df, _ = build_dataset([load_capture(cap)], seed=0)
    moved = df.copy()
    moved["x"] += 1e-3
    with pytest.raises(InputError, match="no post point"):
        noise_floor(moved, [cap], split=None)
    with pytest.raises(InputError, match="not among"):
        noise_floor(df.assign(capture="other"), [cap], split=None)


# -- commands --------------------------------------------------------------------------------
@pytest.fixture(scope="module")
def dataset_file(synth, tmp_path_factory):
    from spcp.ingest.dataset import write_dataset

    df, norm, pal = synth
    path = tmp_path_factory.mktemp("ds") / "synthetic.parquet"
    write_dataset(path, df, norm, pal)
    return path


def test_train_and_evaluate_commands(dataset_file, tmp_path, capsys):
    out = tmp_path / "lr"
    assert main(["train", str(dataset_file), "--model", "lr", "--out", str(out)]) == 0
    assert "validation RMSE" in capsys.readouterr().out
    assert main(["evaluate", str(out), str(dataset_file), "--json"]) == 0
    m = json.loads(capsys.readouterr().out)
    assert set(m) == {"rmse", "mre", "de2000", "n"} and 0 < m["rmse"] < 0.5
    assert main(["evaluate", str(out), str(dataset_file), "--split", "val"]) == 0
    assert "RMSE" in capsys.readouterr().out
    net = tmp_path / "ann"
    assert main(["train", str(dataset_file), "--model", "spcp-ann", "--out", str(net),
                 "--epochs", "1"]) == 0
    assert "best epoch 1 of 1" in capsys.readouterr().out


def test_train_takes_the_networks_film_input(dataset_file, tmp_path, capsys):
    net = tmp_path / "log"
    assert main(["train", str(dataset_file), "--model", "spcp-ann", "--out", str(net),
                 "--epochs", "1", "--thickness-input", "log:0.3"]) == 0
    hp = json.loads((net / "model.json").read_text())["hyperparameters"]
    assert hp["thickness_input"] == "log" and hp["thickness_scale_um"] == 0.3
    capsys.readouterr()
    for bad in (["--model", "spcp-ann", "--thickness-input", "log:0"],
                ["--model", "spcp-ann", "--thickness-input", "cubic"],
                ["--model", "rf", "--thickness-input", "log"]):
        assert main(["train", str(dataset_file), "--out", str(tmp_path / "x"), *bad]) == 2
        assert _one_error_line(capsys).startswith("spcp train: --thickness-input")
    assert not (tmp_path / "x").exists()


def _one_error_line(capsys) -> str:
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "Traceback" not in err[0]
    return err[0]


def test_corrupt_or_foreign_model_exits_2(dataset_file, tmp_path, capsys):
    good = tmp_path / "good"
    assert main(["train", str(dataset_file), "--model", "lr", "--out", str(good)]) == 0
    capsys.readouterr()
    cases = {}
    trunc = tmp_path / "truncated"
    trunc.mkdir()
    (trunc / "model.json").write_bytes((good / "model.json").read_bytes())
    data = (good / "weights.safetensors").read_bytes()
    (trunc / "weights.safetensors").write_bytes(data[: len(data) // 2])
    cases["truncated"] = trunc
    foreign = tmp_path / "foreign"
    foreign.mkdir()
    (foreign / "model.json").write_text(json.dumps({"format": "keras", "kind": "lr"}))
    cases["foreign"] = foreign
    garbage = tmp_path / "garbage"
    garbage.mkdir()
    (garbage / "model.json").write_text("{not json")
    cases["garbage"] = garbage
    # a consistent checksum but arrays of the wrong shape
    from spcp.models.base import file_sha256

    wrong = tmp_path / "wrong"
    wrong.mkdir()
    from safetensors.numpy import save_file

    save_file({"coef": np.zeros((2, 2)), "intercept": np.zeros(3)},
              str(wrong / "weights.safetensors"))
    meta = json.loads((good / "model.json").read_text())
    meta["weights"]["sha256"] = file_sha256(wrong / "weights.safetensors")
    (wrong / "model.json").write_text(json.dumps(meta))
    cases["wrong shapes"] = wrong
    cases["missing"] = tmp_path / "nothing-here"
    for name, folder in cases.items():
        rc = main(["evaluate", str(folder), str(dataset_file)])
        assert rc == 2, name
        assert _one_error_line(capsys).startswith("spcp evaluate: "), name


def test_predict_command(small_capture, dataset_file, tmp_path, capsys):
    from spcp.ingest.capture import load_capture
    from spcp.ingest.clouds import load_cloud
    from spcp.ingest.dataset import capture_thickness_um

    model = tmp_path / "rf"
    assert main(["train", str(dataset_file), "--model", "rf", "--out", str(model)]) == 0
    cap = small_capture(id="predict-me", paint="red")
    out = tmp_path / "predicted.ply"
    assert main(["predict", str(model), str(cap), "--gun", str(cap), "--out", str(out)]) == 0
    assert "painted" in capsys.readouterr().out
    pre = load_capture(cap).pre
    got = load_cloud(out)
    np.testing.assert_allclose(got.points_m, pre.points_m, atol=1e-6)
    t = capture_thickness_um(load_capture(cap), cloud="pre")
    dry = t <= 0
    assert dry.any() and (~dry).any()
    np.testing.assert_allclose(got.colors[dry], pre.colors[dry], atol=1 / 255)
    # red paint: painted points get redder than their grey base
    gain = (got.colors[~dry, 0] - got.colors[~dry, 1]) - (pre.colors[~dry, 0]
                                                           - pre.colors[~dry, 1])
    assert np.median(gain) > 0.1
    # never writes over a capture's own file
    assert main(["predict", str(model), str(cap), "--gun", str(cap), "--out", str(cap / "pre.ply")]) == 2
    assert "capture folder" in _one_error_line(capsys)


def test_with_true_thickness_replaces_the_simulated_one(small_capture):
    from spcp.booth.truth import with_true_thickness
    from spcp.ingest.capture import load_capture
    from spcp.ingest.dataset import build_dataset

    same = small_capture(id="tt-same", seed=4)
    wider = small_capture(id="tt-wider", seed=4, radius_meta_m=0.07)
    for cap, close in ((same, True), (wider, False)):
        df, _ = build_dataset([load_capture(cap)], seed=0)
        true_df, norm = with_true_thickness(df, [cap])
        assert norm.thickness_min_um == true_df["thickness_um"].min()
        assert true_df["thickness_norm"].max() == pytest.approx(1.0)
        r = np.corrcoef(true_df["thickness_um"], df["thickness_um"])[0, 1]
        assert (r > 0.99) if close else (r < 0.99)
        assert true_df["painted_r"].equals(df["painted_r"])


def test_predict_follows_the_given_trajectory(small_capture, dataset_file, tmp_path, capsys):
    import dataclasses

    from spcp.ingest.capture import load_capture
    from spcp.ingest.clouds import load_cloud
    from spcp.physics.trajectory import Trajectory

    model = tmp_path / "lr"
    assert main(["train", str(dataset_file), "--model", "lr", "--out", str(model)]) == 0
    cap = small_capture(id="predict-traj", paint="red", kind="point")
    traj = load_capture(cap).trajectory
    shifted = dataclasses.replace(traj, position_m=traj.position_m + [0.06, 0.0, 0.0])
    Trajectory.to_csv(shifted, tmp_path / "shifted.csv")
    own, moved = tmp_path / "own.ply", tmp_path / "moved.ply"
    assert main(["predict", str(model), str(cap), "--gun", str(cap), "--out", str(own)]) == 0
    assert main(["predict", str(model), str(cap), "--gun", str(cap), "--trajectory", str(tmp_path / "shifted.csv"),
                 "--out", str(moved)]) == 0
    pre = load_capture(cap).pre
    x = pre.points_m[:, 0]
    changed = [np.abs(load_cloud(p).colors - pre.colors).sum(1) > 0.05 for p in (own, moved)]
    # the painted spot moves +6 cm in x with the trajectory
    assert np.mean(x[changed[1]]) - np.mean(x[changed[0]]) == pytest.approx(0.06, abs=0.01)
    bad = tmp_path / "bad.csv"
    bad.write_text("t,x\n0,1\n")
    assert main(["predict", str(model), str(cap), "--gun", str(cap), "--trajectory", str(bad),
                 "--out", str(tmp_path / "x.ply")]) == 2
    assert "bad.csv" in _one_error_line(capsys)
