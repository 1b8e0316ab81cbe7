"""Predicting a new part (issue 20): the library's capture prediction, the booth's physics
floor and the new-capture / new-base scores of ``spcp evaluate --captures``."""
from __future__ import annotations

import json
import shutil

import numpy as np
import pytest

from spcp.cli import main


@pytest.fixture(scope="module")
def booth(tmp_path_factory):
    """Group C spot sprays (small), a model trained on two of them (lr, profile calibrated),
    and a capture of the same protocol made by a gun without random errors."""
    from spcp.booth import write_group
    from spcp.booth.deposition import SprayPattern

    root = tmp_path_factory.mktemp("new-parts")
    dirs = write_group("C", root / "C", seed=3, points=700, only=["3-1", "3-2", "3-4"])
    exact = write_group("C", root / "exact", seed=3, points=700, only=["3-5"],
                        pattern=SprayPattern(flow_sigma=0.0, position_sigma_m=0.0,
                                             tilt_sigma_deg=0.0))
    data, model = root / "d.parquet", root / "m"
    assert main(["ingest", str(dirs[0]), str(dirs[1]), "--out", str(data)]) == 0
    assert main(["train", str(data), "--model", "lr", "--out", str(model)]) == 0
    return dirs, exact[0], model


def test_floor_is_the_truth_for_a_spraying_without_errors(booth):
    from spcp.booth.floor import capture_truth, floor_colors

    dirs, exact, _ = booth
    truth = capture_truth(exact)
    np.testing.assert_allclose(floor_colors(exact, truth), truth.painted_rgb, atol=1e-12)
    # a spraying with errors: the floor (the nominal spraying) differs where it is painted
    t = capture_truth(dirs[2])
    f = floor_colors(dirs[2], t)
    assert np.abs(f[t.painted] - t.painted_rgb[t.painted]).max() > 0.01


def test_predict_capture_is_spcp_predicts_path(booth, tmp_path):
    from spcp.ingest.capture import load_capture
    from spcp.ingest.clouds import load_cloud
    from spcp.ingest.dataset import simulate_thickness_um
    from spcp.models.gun import resolve_gun
    from spcp.models.registry import load_model
    from spcp.planning.capture_prediction import predict_capture

    dirs, _, model_dir = booth
    cap = load_capture(dirs[2])
    model = load_model(model_dir)
    pre = predict_capture(model_dir, cap)
    out = tmp_path / "p.ply"
    assert main(["predict", str(model_dir), str(dirs[2]), "--out", str(out)]) == 0
    np.testing.assert_allclose(load_cloud(out).colors, pre.colors, atol=0.5 / 255 + 1e-9)
    # a new capture: the model's pooled gun, the recorded trajectory, no shift
    assert pre.shift_m is None
    t = simulate_thickness_um(cap.pre.points_m, resolve_gun(model_dir), cap.trajectory)
    np.testing.assert_array_equal(pre.thickness_um, t)
    post = predict_capture(model_dir, cap, model=model, cloud="post")
    assert post.points_m.shape == cap.post.points_m.shape
    # the post cloud's base is the nearest pre point's color (Eq. 10)
    from spcp.ingest.coverage import nearest_pre_index

    np.testing.assert_array_equal(post.base_rgb,
                                  cap.pre.colors[nearest_pre_index(cap.pre, cap.post.points_m)])


def test_evaluate_captures_pools_the_per_capture_scores(booth, capsys):
    dirs, exact, model = booth
    capsys.readouterr()
    assert main(["evaluate", str(model), "--captures", str(dirs[2]), str(exact),
                 "--json"]) == 0
    res = json.loads(capsys.readouterr().out)
    per = res["per_capture"]
    assert [p["capture"] for p in per] == ["3-4", "3-5"] and all(p["truth"] for p in per)
    n = sum(p["n"] for p in per)
    assert res["n"] == n
    assert res["rmse"] == pytest.approx(np.sqrt(sum(p["n"] * p["rmse"] ** 2 for p in per) / n))
    assert res["ratio"] == pytest.approx(res["rmse"] / res["floor_rmse"])
    assert per[1]["floor_rmse"] == 0.0 and per[1]["core_n"] == per[1]["n"]
    assert 0 < res["core_n"] <= n


def test_evaluate_captures_without_truth_scores_the_captured_colors(booth, tmp_path, capsys):
    dirs, _, model = booth
    bare = tmp_path / "3-4"
    shutil.copytree(dirs[2], bare)
    (bare / "truth.npz").unlink()
    capsys.readouterr()
    assert main(["evaluate", str(model), "--captures", str(bare)]) == 0
    out = capsys.readouterr().out
    assert "no booth truth" in out and "floor" not in out.splitlines()[-1]


def test_evaluate_needs_a_dataset_or_captures(booth, capsys):
    _, _, model = booth
    assert main(["evaluate", str(model)]) == 2
    assert "give a DATASET or --captures" in capsys.readouterr().err
