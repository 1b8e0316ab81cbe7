"""spcp.ingest.dataset: Eq. 7-13 rows, normalization, splits, Parquet (step b: test_coverage)."""
from __future__ import annotations

import json

import numpy as np
import pandas as pd
import pytest

from spcp._plumbing.errors import InputError
from spcp.ingest.capture import load_capture
from spcp.ingest.dataset import (COLUMNS, SPLITS, Normalization, build_dataset,
                                 capture_thickness_um, read_dataset, write_dataset)
from spcp.ingest.palette import load_palette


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


def test_overlap_only_checks_the_layers_below(two):
    from dataclasses import replace

    halves, point = two
    # a capture without layers is unaffected
    plain, _ = build_dataset([halves], overlap_only=True)
    assert len(plain) == len(build_dataset([halves])[0])
    bad = replace(point, meta=replace(point.meta, extra={"layers_below": "halves"}))
    with pytest.raises(InputError, match="layers_below"):
        build_dataset([halves, bad], overlap_only=True)
    lonely = replace(point, meta=replace(point.meta, extra={"layers_below": ["nowhere"]}))
    with pytest.raises(InputError, match="nowhere"):
        build_dataset([halves, lonely], overlap_only=True)
    # the dot over the line: rows only where the line's film lies too, none of the line's
    over = replace(point, meta=replace(point.meta, extra={"layers_below": ["halves"]}))
    df, _ = build_dataset([halves, over], overlap_only=True)
    assert set(df["capture"]) <= {"dot"}
    alone = build_dataset([point])[0]
    assert len(df) <= len(alone)
    info = df.attrs["spcp"]["captures"]
    assert info["halves"]["painted_points"] == 0 and info["halves"]["base_of"] == ["dot"]
    assert info["dot"]["overlap"]["kept_points"] == len(df)
