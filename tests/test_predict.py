"""``spcp predict`` of a capture the model's dataset coverage-calibrated simulates with the
calibrated aim shift, once, as the dataset did (issue 14); a new trajectory gets none."""
from __future__ import annotations

import json

import numpy as np
import pytest

from spcp.cli import main

#: the written cloud stores 8-bit colors
PLY_ATOL = 0.5 / 255 + 1e-9


@pytest.fixture(scope="module")
def calibrated(small_capture, tmp_path_factory):
    """A point spray whose gun sprayed 5 mm off its recorded aim, ingested with --calibrate
    and trained (lr); returns (capture folder, dataset, model folder)."""
    cap = small_capture(id="aimed", kind="point", aim_offset_m=(0.005, -0.003),
                        radius_meta_m=0.045, plate_m=0.16, n_points=2500, seed=2)
    tmp = tmp_path_factory.mktemp("predict-shift")
    data, model = tmp / "d.parquet", tmp / "m"
    assert main(["ingest", str(cap), "--calibrate", "--out", str(data)]) == 0
    assert main(["train", str(data), "--model", "lr", "--out", str(model)]) == 0
    return cap, data, model


def _predicted(model, cap, out, *extra) -> np.ndarray:
    from spcp.ingest.clouds import load_cloud

    assert main(["predict", str(model), str(cap), "--out", str(out), *extra]) == 0
    return load_cloud(out).colors


def _expected(model_dir, cap, traj, gun=None) -> np.ndarray:
    from spcp.ingest.dataset import simulate_thickness_um
    from spcp.models.gun import resolve_gun
    from spcp.models.registry import load_model

    model = load_model(model_dir)
    t = simulate_thickness_um(cap.pre.points_m, gun or resolve_gun(model_dir), traj)
    return model.predict_painted(cap.pre.colors, t, model.palette.code(cap.meta.paint))


def test_gun_json_records_the_calibrated_shift(calibrated) -> None:
    from spcp.ingest.dataset import read_dataset

    _, data, model = calibrated
    df = read_dataset(data)[0]
    shift = df.attrs["spcp"]["captures"]["aimed"]["calibration"]["shift_m"]
    assert np.linalg.norm(np.subtract(shift, [0.005, -0.003, 0.0])) < 1e-3  # it found the aim
    assert json.loads((model / "gun.json").read_text())["shift_m"] == {"aimed": shift}


def test_predict_of_a_calibrated_capture_is_the_datasets_simulation(calibrated, tmp_path,
                                                                    capsys) -> None:
    from spcp.ingest.capture import load_capture
    from spcp.ingest.coverage import shift_trajectory
    from spcp.ingest.dataset import dataset_simulation, read_dataset

    cap_dir, data, model = calibrated
    cap = load_capture(cap_dir)
    df = read_dataset(data)[0]
    gun_ds, traj_ds = dataset_simulation(cap, df.attrs["spcp"])
    capsys.readouterr()
    got = _predicted(model, cap_dir, tmp_path / "p.ply")
    assert "aim shifted by" in capsys.readouterr().out
    want = _expected(model, cap, traj_ds, gun_ds)
    np.testing.assert_allclose(got, want, atol=PLY_ATOL)
    # the dataset's own rows: the same simulation on its post cloud gives its thickness column
    from spcp.ingest.dataset import simulate_thickness_um

    t_post = simulate_thickness_um(cap.post.points_m, gun_ds, traj_ds)
    np.testing.assert_array_equal(t_post[t_post > 0], df["thickness_um"].to_numpy())
    # once, not twice, and not zero times: both differ visibly from what predict wrote
    shift = np.asarray(df.attrs["spcp"]["captures"]["aimed"]["calibration"]["shift_m"])
    for wrong in (cap.trajectory, shift_trajectory(traj_ds, shift)):
        assert np.abs(_expected(model, cap, wrong, gun_ds) - got).max() > 0.02
    # the capture's own trajectory given as a file is the capture's trajectory: shifted too
    again = _predicted(model, cap_dir, tmp_path / "p2.ply", "--trajectory",
                       str(cap_dir / "trajectory.csv"))
    np.testing.assert_array_equal(again, got)


def test_a_new_trajectory_gets_no_shift(calibrated, tmp_path, capsys) -> None:
    from spcp.ingest.capture import load_capture
    from spcp.ingest.coverage import shift_trajectory

    cap_dir, _, model = calibrated
    cap = load_capture(cap_dir)
    moved = shift_trajectory(cap.trajectory, (0.01, 0.0, 0.0))
    moved.to_csv(tmp_path / "new.csv")
    capsys.readouterr()
    got = _predicted(model, cap_dir, tmp_path / "p.ply", "--trajectory",
                     str(tmp_path / "new.csv"))
    assert "aim shifted" not in capsys.readouterr().out
    np.testing.assert_allclose(got, _expected(model, cap, moved), atol=PLY_ATOL)


def test_uncalibrated_model_and_old_gun_json_apply_no_shift(calibrated, small_capture,
                                                            tmp_path) -> None:
    from spcp.ingest.capture import load_capture
    from spcp.models.gun import capture_aim_shift

    cap_dir, _, model = calibrated
    cap = load_capture(cap_dir)
    assert capture_aim_shift(model, cap) is not None
    old = json.loads((model / "gun.json").read_text())
    del old["shift_m"]  # a gun.json written before shifts were recorded
    (tmp_path / "gun.json").write_text(json.dumps(old))
    assert capture_aim_shift(tmp_path, cap) is None
    plain = small_capture(id="plain", n_points=900)
    data, m2 = tmp_path / "d.parquet", tmp_path / "m2"
    assert main(["ingest", str(plain), "--out", str(data), "--calibrate", "none"]) == 0
    assert main(["train", str(data), "--model", "lr", "--out", str(m2)]) == 0
    assert json.loads((m2 / "gun.json").read_text())["shift_m"] == {}
    assert capture_aim_shift(m2, load_capture(plain)) is None
