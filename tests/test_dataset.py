"""spcp.dataset: Eq. 7-13 rows, normalization, splits, Parquet, coverage calibration."""
from __future__ import annotations

import json

import numpy as np
import pandas as pd
import pytest

from spcp.capture import load_capture
from spcp.dataset import (COLUMNS, SPLITS, Normalization, build_dataset, calibrate_coverage,
                          capture_thickness_um, color_change, read_dataset, write_dataset)
from spcp.errors import InputError
from spcp.palette import load_palette


@pytest.fixture(scope="module")
def halves(small_capture):
    """A line spray over a plate whose left and right halves differ in base color."""
    return load_capture(small_capture(id="halves", base_rgb=(0.85, 0.85, 0.82),
                                      base_right_rgb=(0.30, 0.55, 0.30), paint="blue"))


@pytest.fixture(scope="module")
def two(small_capture, halves):
    point = load_capture(small_capture(id="dot", kind="point", paint="red", dwell_s=1.5,
                                       seed=7))
    return [halves, point]


def test_columns_and_dtypes(two):
    df, _ = build_dataset(two)
    assert list(df.columns) == COLUMNS
    floats = [c for c in COLUMNS if c not in ("capture", "paint", "paint_class", "split")]
    assert all(df[c].dtype == np.float64 for c in floats)
    assert df["paint_class"].dtype == np.int64
    assert all(pd.api.types.is_string_dtype(df[c]) for c in ("capture", "paint", "split"))
    colors = df[["base_r", "base_g", "base_b", "painted_r", "painted_g", "painted_b"]]
    assert colors.min().min() >= 0 and colors.max().max() <= 1
    assert set(df["split"]) == set(SPLITS)
    assert df.groupby("capture")["paint"].first().to_dict() == {"halves": "blue", "dot": "red"}
    assert df.groupby("paint")["paint_class"].first().to_dict() == {"blue": 3, "red": 1}


def test_rows_are_the_painted_post_points(halves):
    truth = np.load(halves.path / "truth.npz")["thickness_um"]
    df, _ = build_dataset([halves])
    keep = truth > 0                                                    # Eq. 7-9
    assert len(df) == keep.sum() and 0 < len(df) < len(halves.post)
    np.testing.assert_array_equal(df[["x", "y", "z"]].to_numpy(), halves.post.points_m[keep])
    np.testing.assert_array_equal(df[["painted_r", "painted_g", "painted_b"]].to_numpy(),
                                  halves.post.colors[keep])
    # estimated normals on the flat plate reproduce the analytic-normal thickness
    np.testing.assert_allclose(df["thickness_um"], truth[keep], rtol=1e-9)
    assert (df["thickness_um"] > 0).all()


def test_base_color_comes_from_the_nearest_pre_point(halves):
    df, _ = build_dataset([halves])
    pts = df[["x", "y", "z"]].to_numpy()
    d2 = ((pts[:, None, :] - halves.pre.points_m[None, :, :]) ** 2).sum(axis=2)  # brute force
    np.testing.assert_array_equal(df[["base_r", "base_g", "base_b"]].to_numpy(),
                                  halves.pre.colors[d2.argmin(axis=1)])             # Eq. 10
    # away from the seam the base is that half's color (noise 0.01, 8-bit)
    base = df[["base_r", "base_g", "base_b"]].to_numpy()
    left, right = pts[:, 0] < -0.006, pts[:, 0] > 0.006
    assert np.abs(base[left] - [0.85, 0.85, 0.82]).max() < 0.06
    assert np.abs(base[right] - [0.30, 0.55, 0.30]).max() < 0.06


def test_normalization_spans_all_captures_together(two):
    df, norm = build_dataset(two)
    per = df.groupby("capture")["thickness_um"]
    assert norm.thickness_min_um == per.min().min() and norm.thickness_max_um == per.max().max()
    # the two captures reach different maxima: one scaling for both (Eq. 11)
    assert per.max()["dot"] != pytest.approx(per.max()["halves"], rel=0.05)
    np.testing.assert_allclose(df["thickness_norm"], (df["thickness_um"] - norm.thickness_min_um)
                               / (norm.thickness_max_um - norm.thickness_min_um))
    assert df["thickness_norm"].min() == 0.0 and df["thickness_norm"].max() == 1.0


def test_normalize_is_eq_11_and_not_clipped():
    norm = Normalization(2.0, 12.0)
    np.testing.assert_allclose(norm.normalize([2.0, 7.0, 12.0, 17.0]), [0, 0.5, 1.0, 1.5])
    assert Normalization.from_dict(norm.to_dict()) == norm


def test_split_ratios_and_seeds(two):
    df, _ = build_dataset(two, seed=3)
    n = len(df)
    counts = df["split"].value_counts()
    assert counts["train"] == round(0.9 * n) and counts["val"] == round(0.05 * n)
    assert counts["test"] == n - counts["train"] - counts["val"]
    again, _ = build_dataset(two, seed=3)
    pd.testing.assert_frame_equal(df, again)
    other, _ = build_dataset(two, seed=4)
    assert (other["split"] != df["split"]).mean() > 0.05
    pd.testing.assert_frame_equal(other.drop(columns="split"), df.drop(columns="split"))


def test_same_seed_gives_byte_identical_parquet(two, tmp_path):
    palette = load_palette()
    for name in ("a.parquet", "b.parquet"):
        df, norm = build_dataset(two, seed=11)
        write_dataset(tmp_path / name, df, norm, palette)
    assert (tmp_path / "a.parquet").read_bytes() == (tmp_path / "b.parquet").read_bytes()


def test_parquet_round_trip_and_metadata(two, tmp_path):
    import pyarrow.parquet as pq

    palette = load_palette()
    df, norm = build_dataset(two, seed=5)
    path = tmp_path / "ds.parquet"
    write_dataset(path, df, norm, palette)
    back, norm2, pal2 = read_dataset(path)
    pd.testing.assert_frame_equal(back, df)
    assert norm2 == norm and pal2 == palette
    meta = json.loads(pq.read_schema(path).metadata[b"spcp"])
    assert meta["normalization"] == norm.to_dict() and meta["seed"] == 5
    assert set(meta["captures"]) == {"halves", "dot"}
    assert meta["captures"]["dot"]["gun"]["radius_m"] == 0.04
    assert back.attrs["spcp"]["captures"]["halves"]["painted_points"] == \
        (back["capture"] == "halves").sum()
    assert sorted(p.name for p in tmp_path.iterdir()) == ["ds.parquet"]


def test_read_dataset_rejects_other_files(tmp_path):
    pd.DataFrame({"a": [1, 2]}).to_parquet(tmp_path / "plain.parquet")
    (tmp_path / "junk.parquet").write_bytes(b"PAR1 not really")
    for name, problem in [("plain.parquet", "not an spcp dataset"),
                          ("junk.parquet", "not a Parquet file"), ("none.parquet", "no such")]:
        with pytest.raises(InputError) as e:
            read_dataset(tmp_path / name)
        assert e.value.path == str(tmp_path / name) and problem in e.value.problem


def test_spray_that_misses_and_duplicate_ids(small_capture, halves):
    miss = load_capture(small_capture(id="miss", offset_m=(0.0, 1.0)))
    with pytest.raises(InputError) as e:
        build_dataset([miss])
    assert e.value.path == str(miss.path / "trajectory.csv") and "misses" in e.value.problem
    with pytest.raises(InputError, match="appears twice"):
        build_dataset([halves, halves])


def test_thickness_on_pre_cloud_and_another_trajectory(halves, small_capture):
    pre = capture_thickness_um(halves, cloud="pre")
    assert pre.shape == (len(halves.pre),) and (pre > 0).any()
    shifted = load_capture(small_capture(id="shift", offset_m=(0.0, 0.05)))
    t = capture_thickness_um(halves, trajectory=shifted.trajectory)
    y = halves.post.points_m[t > 0, 1]
    assert y.min() > 0.05 - 0.04 - 1e-9  # footprint moved with the path


# --------------------------------------------------------------------------- calibration
@pytest.mark.parametrize("kind,radius_meta", [("line", 0.03), ("line", 0.055), ("point", 0.06)])
def test_calibration_recovers_the_true_radius(small_capture, kind, radius_meta):
    r_true = 0.04
    cap = load_capture(small_capture(id=f"cal-{kind}", kind=kind, radius_true_m=r_true,
                                     radius_meta_m=radius_meta, seed=2))
    gun, cal = calibrate_coverage(cap)
    assert cal.value_before == radius_meta and cal.parameter == "radius_m"
    assert cal.iou_after > cal.iou_before + 0.1 and cal.iou_after > 0.9
    assert gun.radius_m == cal.value_after
    assert abs(cal.value_after / r_true - 1) < 0.04
    assert gun.rate_um_s == cap.meta.gun.rate_um_s  # A does not move a thickness > 0 footprint


def test_changed_region_tracks_the_true_footprint(small_capture):
    cap = load_capture(small_capture(id="chg", radius_meta_m=0.05, seed=4))
    truth = np.load(cap.path / "truth.npz")["thickness_um"] > 0
    _, cal = calibrate_coverage(cap)
    changed = color_change(cap.pre, cap.post) > cal.color_threshold
    assert cal.changed_points == changed.sum()
    assert (changed & truth).sum() / (changed | truth).sum() > 0.95


def test_calibrated_dataset_stores_iou_and_uses_the_fitted_gun(small_capture, tmp_path):
    cap = load_capture(small_capture(id="wrong-r", radius_meta_m=0.03, seed=1))
    df, norm = build_dataset([cap], calibrate=True)
    info = df.attrs["spcp"]["captures"]["wrong-r"]
    assert info["calibration"]["iou_after"] > info["calibration"]["iou_before"]
    assert info["gun"]["radius_m"] == info["calibration"]["value_after"]
    truth = np.load(cap.path / "truth.npz")["thickness_um"]
    assert abs(len(df) / (truth > 0).sum() - 1) < 0.06  # rows follow the fitted footprint
    write_dataset(tmp_path / "d.parquet", df, norm, load_palette())
    back, _, _ = read_dataset(tmp_path / "d.parquet")
    assert back.attrs["spcp"]["captures"]["wrong-r"]["calibration"] == info["calibration"]


def test_rate_is_fitted_only_where_it_matters(small_capture):
    # capture.json says A is 100x too small: no film reaches 2 um at any R in the search.
    cap = load_capture(small_capture(id="rate", rate_um_s=40.0, rate_meta_um_s=0.4, seed=3))
    _, plain = calibrate_coverage(cap, min_thickness_um=2.0)
    gun, fitted = calibrate_coverage(cap, min_thickness_um=2.0, fit_rate=True)
    assert plain.iou_after < 0.05 and plain.rate_um_s_after == 0.4
    assert fitted.iou_after > 0.9 and fitted.rate_um_s_after > 4.0
    assert gun.rate_um_s == fitted.rate_um_s_after
    _, zero = calibrate_coverage(cap, fit_rate=True)  # thickness > 0: A is irrelevant
    assert zero.rate_um_s_after == 0.4 and zero.iou_after > 0.9


def test_noise_threshold_without_an_unsprayed_region(small_capture):
    from spcp.dataset import change_threshold, pre_noise_change

    cap = load_capture(small_capture(id="noise", seed=6))
    truth = np.load(cap.path / "truth.npz")["thickness_um"] > 0
    far = change_threshold(color_change(cap.pre, cap.post), ~truth)
    noise = pre_noise_change(cap.pre)
    split = change_threshold(noise, np.ones(len(noise), dtype=bool))
    assert abs(split / far - 1) < 0.3  # two halves of pre see the same sensor noise
    # a plate the nominal spray covers entirely still calibrates, from the pre-cloud noise
    full = load_capture(small_capture(id="full", plate_m=0.07, n_points=1600,
                                      radius_meta_m=0.05, seed=6))
    _, cal = calibrate_coverage(full)
    assert cal.iou_before > 0.95 and cal.iou_after > 0.95
    assert cal.color_threshold == pytest.approx(split, rel=0.3)


# --------------------------------------------------------------------------- aim shift (step b)
@pytest.mark.parametrize("gun_kind", ["beta", "gaussian"])
def test_footprint_radius_is_where_the_dense_reference_paints(halves, gun_kind):
    from spcp.capture import estimate_normals
    from spcp.dataset import STEP_M, footprint_radius_m
    from spcp.deposition import BetaGun, GaussianGun, deposition_rate_um_s
    from spcp.trajectory import discretize

    gun = BetaGun(40.0, 0.04, 0.2) if gun_kind == "beta" else GaussianGun(40.0, 0.013, 0.2)
    pts = halves.post.points_m
    normals = estimate_normals(pts)
    samples = discretize(halves.trajectory, STEP_M)
    shifts = np.array([[0.0, 0.0, 0.0], [0.003, -0.002, 0.0], [-0.001, 0.004, 0.002]])
    exact = footprint_radius_m(pts, normals, samples, gun.height_m, shifts, candidates=None)
    nearest = footprint_radius_m(pts, normals, samples, gun.height_m, shifts)
    for s, q_exact, q_near in zip(shifts, exact, nearest):
        rate = deposition_rate_um_s(gun, pts, normals, samples.position_m + s, samples.direction)
        painted = (rate * samples.dt_s[:, None]).sum(axis=0) > 0      # Eq. 6, densely
        assert 0 < painted.sum() < len(pts)
        np.testing.assert_array_equal(q_exact < gun.radius_m, painted)
        np.testing.assert_allclose(q_near, q_exact, rtol=1e-5, atol=1e-7)  # float32 search


@pytest.fixture(scope="module")
def aimed(small_capture):
    """Point sprays whose gun really sprayed off the recorded aim, with a wrong R."""
    def make(name, aim, radius_meta, kind="point", seed=2):
        return load_capture(small_capture(id=name, kind=kind, aim_offset_m=aim,
                                          radius_meta_m=radius_meta, plate_m=0.16,
                                          n_points=6400, seed=seed))
    return make


@pytest.mark.parametrize("aim,radius_meta", [((0.0035, -0.0025), 0.045),
                                             ((-0.006, 0.0042), 0.036)])
def test_calibration_recovers_a_known_aim_shift(aimed, aim, radius_meta):
    cap = aimed(f"aim-{aim[0]}", aim, radius_meta)
    gun, cal = calibrate_coverage(cap)
    np.testing.assert_allclose(cal.shift_m, [*aim, 0.0], atol=0.5e-3)  # axis +z: shift in xy
    assert abs(cal.value_after / 0.04 - 1) < 0.03 and gun.radius_m == cal.value_after
    assert cal.iou_after > cal.iou_before + 0.1 and cal.iou_after > 0.95
    # without the shift, R alone cannot make up for the aim error
    _, r_only = calibrate_coverage(cap, fit_shift=False)
    assert r_only.shift_m == (0.0, 0.0, 0.0) and r_only.iou_after < cal.iou_after - 0.05
    again = calibrate_coverage(cap)[1]
    assert again == cal                                                # deterministic


def test_shift_along_a_pass_that_leaves_the_plate_stays_small(aimed):
    # A sweep along x past both edges: only the y part of the aim error is visible.
    cap = aimed("aim-line", (0.0, 0.003), 0.046, kind="line")
    _, cal = calibrate_coverage(cap)
    assert abs(cal.shift_m[1] - 0.003) < 0.5e-3 and abs(cal.shift_m[0]) < 2e-3
    assert abs(cal.value_after / 0.04 - 1) < 0.03 and cal.iou_after > cal.iou_before + 0.05


def test_calibrated_dataset_uses_the_shifted_trajectory(aimed, tmp_path):
    from spcp.dataset import dataset_simulation

    cap = aimed("aim-ds", (0.004, 0.003), 0.04)
    truth = np.load(cap.path / "truth.npz")["thickness_um"] > 0
    plain, _ = build_dataset([cap])
    df, norm = build_dataset([cap], calibrate=True)
    cal = df.attrs["spcp"]["captures"]["aim-ds"]["calibration"]
    assert np.hypot(cal["shift_m"][0] - 0.004, cal["shift_m"][1] - 0.003) < 0.5e-3

    def rows_iou(frame):
        rows = np.isin(cap.post.points_m[:, 0], frame["x"].to_numpy())
        return (rows & truth).sum() / (rows | truth).sum()
    assert rows_iou(df) > 0.97 and rows_iou(df) > rows_iou(plain) + 0.05
    write_dataset(tmp_path / "d.parquet", df, norm, load_palette())
    back, _, _ = read_dataset(tmp_path / "d.parquet")
    assert back.attrs["spcp"]["captures"]["aim-ds"]["calibration"] == cal
    # what the dataset simulated can be simulated again from its metadata alone
    gun, traj = dataset_simulation(cap, back.attrs["spcp"])
    t = capture_thickness_um(cap, gun=gun, trajectory=traj)
    np.testing.assert_allclose(t[t > 0], df["thickness_um"], rtol=1e-12)
    gun0, traj0 = dataset_simulation(cap, None)
    assert gun0 == cap.meta.gun
    np.testing.assert_array_equal(traj0.position_m, cap.trajectory.position_m)


def test_calibration_summary_and_the_tables_note(aimed, halves):
    from spcp.dataset import calibration_summary
    from spcp.figures.tables import dataset_note

    cap = aimed("aim-sum", (-0.003, 0.002), 0.04)
    df, _ = build_dataset([cap, halves], calibrate=True)
    s = calibration_summary(df.attrs["spcp"])
    cals = [i["calibration"] for i in df.attrs["spcp"]["captures"].values()]
    assert s["captures"] == s["calibrated"] == 2
    assert s["iou_after"] == pytest.approx(np.mean([c["iou_after"] for c in cals]))
    assert s["iou_after"] > s["iou_before"]
    assert s["shift_mm_max"] == pytest.approx(1e3 * max(np.linalg.norm(c["shift_m"])
                                                          for c in cals))
    assert 3.0 < s["shift_mm_max"] < 4.2
    assert calibration_summary(build_dataset([halves])[0].attrs["spcp"]) is None
    note = dataset_note({"A": {"calibration": s}, "B": {"calibration": None}})
    assert "Group A" in note and "step b" in note and f"{s['iou_after']:.3f}" in note
    assert "Group B: dataset without coverage calibration" in note
