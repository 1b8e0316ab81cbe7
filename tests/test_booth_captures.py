"""Booth captures: format, ground truth, determinism, noise floor, ingestion, the command."""
from __future__ import annotations

import csv
import hashlib
from pathlib import Path

import numpy as np
import pytest

from spcp._plumbing.errors import InputError
from spcp.booth import generate, write_group
from spcp.booth.sensor import D435I
from spcp.ingest.capture import load_capture

POINTS = 1500


def _hashes(folder: Path) -> dict[str, str]:
    return {str(p.relative_to(folder)): hashlib.sha256(p.read_bytes()).hexdigest()
            for p in sorted(folder.rglob("*")) if p.is_file()}


@pytest.fixture(scope="module")
def booth(tmp_path_factory) -> Path:
    """A few small captures of every group, written once."""
    out = tmp_path_factory.mktemp("booth")
    write_group("A", out / "A", points=POINTS, only=["1-1", "1-8", "1-13", "1-24"])
    write_group("B", out / "B", points=POINTS, only=["2-1"])
    write_group("lure", out / "lure", points=POINTS)
    return out


def _truth(folder: Path) -> dict:
    with np.load(folder / "truth.npz", allow_pickle=False) as z:
        return {k: z[k] for k in z.files}


def test_captures_load_and_match_the_protocol(booth):
    cap = load_capture(booth / "A" / "1-8")
    assert (cap.meta.id, cap.meta.base, cap.meta.paint) == ("1-8", "white", "red")
    assert cap.meta.gun.height_m == pytest.approx(0.16)
    assert cap.meta.extra["booth"]["group"] == "A"
    assert abs(len(cap.pre) - POINTS) < 0.05 * POINTS
    assert abs(len(cap.pre) - len(cap.post)) < 0.03 * POINTS
    # same camera frame, ~0.35 m away; colors are 8-bit levels
    assert 0.3 < np.median(cap.post.points_m[:, 2]) < 0.4
    assert np.allclose(cap.post.colors * 255, np.rint(cap.post.colors * 255))
    b = load_capture(booth / "B" / "2-1b")
    assert (b.meta.base, b.meta.paint) == ("white-red gradient", "green")
    with open(booth / "B" / "index.csv", newline="") as f:
        rows = list(csv.DictReader(f))
    assert [r["id"] for r in rows] == ["2-1a", "2-1b"]
    assert list(rows[0]) == ["id", "base", "paint", "height_cm", "folder"]
    assert rows[1] == {"id": "2-1b", "base": "white-red gradient", "paint": "green",
                       "height_cm": "16", "folder": "2-1b"}


def test_truth_is_per_post_point_and_consistent(booth):
    for folder in [booth / "A" / "1-1", booth / "B" / "2-1b", booth / "lure" / "L-1"]:
        cap, t = load_capture(folder), _truth(folder)
        n = len(cap.post)
        assert t["thickness_um"].shape == (n,) and t["painted_rgb"].shape == (n, 3)
        assert t["base_rgb"].shape == (n, 3) and t["pre_rgb"].shape == (len(cap.pre), 3)
        assert 0 <= t["painted_rgb"].min() and t["painted_rgb"].max() <= 1
        bare = t["thickness_um"] == 0
        assert bare.any() and (~bare).any()
        assert np.allclose(t["painted_rgb"][bare], t["base_rgb"][bare], rtol=0, atol=1e-12)
        # the capture's points are the true surface points plus noise along the rays
        err = np.linalg.norm(cap.post.points_m - t["surface_m"], axis=1)
        assert np.sqrt(np.mean(err ** 2)) < 2e-3


def test_group_a_spot_hides_in_the_centre_and_fades_at_the_rim(booth):
    from spcp.booth.paints import booth_paint

    t = _truth(booth / "A" / "1-8")
    th = t["thickness_um"]
    assert th.max() > 2 * booth_paint("red").hiding_um
    painted = th > generate.PAINTED_EPS_UM
    thin = painted & (th < 5.0)
    assert thin.sum() > 0.2 * painted.sum()                      # a gradient at the rim
    masstone = t["painted_rgb"][np.argmax(th)]
    from spcp.booth import spectra

    assert np.abs(masstone - spectra.reflectance_to_srgb(booth_paint("red").masstone)
                  ).max() < 2e-3


def test_gradient_base_is_the_previous_step(booth):
    t_a, t_b = _truth(booth / "B" / "2-1a"), _truth(booth / "B" / "2-1b")
    cap_a = load_capture(booth / "B" / "2-1a")
    # pre of step b shows step a's result: its colors span white to red as step a's post does
    pre_b = load_capture(booth / "B" / "2-1b").pre.colors
    assert pre_b[:, 1].min() < 0.3 and pre_b[:, 1].max() > 0.9   # green channel: red vs white
    assert np.abs(np.sort(pre_b[:, 1])[::50].mean()
                  - np.sort(cap_a.post.colors[:, 1])[::50].mean()) < 0.03
    assert np.array_equal(t_b["pre_rgb"].shape, (len(pre_b), 3))
    assert t_a["thickness_um"].max() > 0 and t_b["thickness_um"].max() > 0


def test_group_b_rows_are_the_overlap_of_gradient_and_cross(booth):
    """Fig. 7 (g): group B's rows are 2-Nb's points over the 2-Na gradient, none of 2-Na's."""
    from scipy.spatial import cKDTree

    from spcp.booth import protocols
    from spcp.booth.deposition import true_thickness_um
    from spcp.ingest.dataset import build_dataset

    caps = [load_capture(booth / "B" / i) for i in ("2-1a", "2-1b")]
    assert caps[1].meta.extra["layers_below"] == ["2-1a"]
    df, _ = build_dataset(caps, calibrate=True, overlap_only=True)
    assert set(df["capture"]) == {"2-1b"}                      # 2-Na gives no rows
    info = df.attrs["spcp"]["captures"]
    assert info["2-1a"]["painted_points"] == 0 and info["2-1a"]["base_of"] == ["2-1b"]
    assert info["2-1a"]["calibration"] is not None             # its fit still shapes the base
    # scored with the booth's truth (the selection itself never reads it)
    t = _truth(booth / "B" / "2-1b")
    step_a = next(s for s in protocols.steps("B") if s.id == "2-1a")
    gradient = true_thickness_um(generate.spraying(step_a, protocols.workpiece("B"), 0),
                                 t["surface_m"], t["normals"])
    _, idx = cKDTree(caps[1].post.points_m).query(df[["x", "y", "z"]].to_numpy())
    eps = generate.PAINTED_EPS_UM
    overlap = (gradient > eps) & (t["thickness_um"] > eps)
    print(f"B rows {len(df)}, inside the true overlap {overlap[idx].mean():.4f}, "
          f"true overlap points {int(overlap.sum())}")
    # the simulated films' edges are not the true ones (the booth's gun is not the nominal
    # one): a few rows sit one point beside the true overlap, on its rim, none farther
    assert overlap[idx].mean() > 0.97
    from spcp.physics.spacing import point_spacing_m

    pts = caps[1].post.points_m
    off, _ = cKDTree(pts[overlap]).query(pts[idx[~overlap[idx]]])
    assert (off < 1.5 * point_spacing_m(pts)).all()
    assert len(df) > 0.6 * overlap.sum()                      # most of the overlap is kept
    # every base is the gradient, not the plain white coat
    white = t["pre_rgb"].max(axis=0)
    base = df[["base_r", "base_g", "base_b"]].to_numpy()
    assert np.median(np.linalg.norm(base - white, axis=1)) > 0.05
    # without the selection, most of 2-1b and all of 2-1a would be rows
    plain, _ = build_dataset(caps, calibrate=True)
    assert set(plain["capture"]) == {"2-1a", "2-1b"} and len(plain) > 1.5 * len(df)


def test_noise_floor_matches_the_injected_color_noise(booth):
    # RMSE (Eq. 24 norm) of a perfect predictor against the captured colors: sigma levels per
    # channel plus 8-bit rounding, sqrt(3 (sigma^2 + 1/12)) / 255.
    expected = np.sqrt(3 * (D435I.color_sigma ** 2 + 1 / 12)) / 255
    errs = []
    for folder in sorted((booth / "A").iterdir()):
        if folder.is_dir():
            t, cap = _truth(folder), load_capture(folder)
            painted = t["thickness_um"] > generate.PAINTED_EPS_UM
            errs.append(cap.post.colors[painted] - t["painted_rgb"][painted])
    err = np.concatenate(errs)
    floor = np.sqrt(np.mean(np.sum(err ** 2, axis=1)))
    assert floor > 0
    assert floor == pytest.approx(expected, rel=0.06)


def test_ingested_painted_region_agrees_with_the_true_one(booth):
    from scipy.spatial import cKDTree

    from spcp.ingest.dataset import build_dataset

    caps = [load_capture(booth / "A" / i) for i in ("1-1", "1-8", "1-13", "1-24")]
    caps.append(load_capture(booth / "lure" / "L-1"))
    df, _ = build_dataset(caps)
    ious = []
    for cap in caps:
        true = _truth(cap.path)["thickness_um"] > generate.PAINTED_EPS_UM
        rows = df.loc[df.capture == cap.meta.id, ["x", "y", "z"]].to_numpy()
        d, idx = cKDTree(cap.post.points_m).query(rows)
        assert d.max() < 1e-12
        sim = np.zeros(len(true), dtype=bool)
        sim[idx] = True
        ious.append((sim & true).sum() / (sim | true).sum())
    print("IoU simulated vs true painted region:", np.round(ious, 3))
    assert np.mean(ious) > 0.8 and min(ious) > 0.7
    assert max(ious) < 0.995  # the nominal gun is not the true one


def test_same_seed_gives_identical_bytes_other_seed_differs(tmp_path):
    write_group("B", tmp_path / "s0", points=400, only=["2-2"])
    write_group("B", tmp_path / "s0bis", points=400, only=["2-2b"])
    write_group("B", tmp_path / "s1", points=400, only=["2-2"], seed=1)
    h0, h1 = _hashes(tmp_path / "s0"), _hashes(tmp_path / "s1")
    assert set(h0) == set(h1) and len(h0) == 11          # 2 captures x 5 files + index
    # a step written alone equals the same step written with its experiment
    alone = _hashes(tmp_path / "s0bis" / "2-2b")
    assert alone == {k[len("2-2b/"):]: v for k, v in h0.items() if k.startswith("2-2b/")}
    write_group("B", tmp_path / "s0again", points=400, only=["2-2"])
    assert _hashes(tmp_path / "s0again") == h0
    differ = [k for k in h0 if h0[k] != h1[k]]
    assert {"2-2a/pre.ply", "2-2a/post.ply", "2-2b/truth.npz"} <= set(differ)


def test_existing_captures_are_never_overwritten(tmp_path):
    write_group("A", tmp_path, points=300, only=["1-3"])
    before = _hashes(tmp_path)
    with pytest.raises(InputError, match="already exists"):
        write_group("A", tmp_path, points=300, only=["1-2", "1-3"])
    assert _hashes(tmp_path) == before                   # nothing written, not even 1-2
    write_group("A", tmp_path, points=300, only=["1-2"])  # a new id extends the index
    with open(tmp_path / "index.csv", newline="") as f:
        assert [r["id"] for r in csv.DictReader(f)] == ["1-3", "1-2"]


@pytest.mark.parametrize("kwargs, problem", [
    ({"group": "D"}, "unknown booth group"),
    ({"only": ["1-99"]}, "unknown capture id"),
    ({"points": 5}, "integer from 10"),
    ({"points": 2.5}, "integer from 10"),
    ({"points": 10 ** 8}, "integer from 10"),
    ({"seed": -1}, "non-negative integer"),
    ({"only": [" "]}, "no capture ids"),
])
def test_bad_arguments_are_input_errors(tmp_path, kwargs, problem):
    args = {"group": "A", "out_dir": tmp_path / "x", "points": 200, **kwargs}
    with pytest.raises(InputError, match=problem):
        write_group(args.pop("group"), args.pop("out_dir"), **args)
    assert not (tmp_path / "x").exists()


def test_command_line(tmp_path, capsys):
    from spcp.cli import main

    out = tmp_path / "caps"
    assert main(["booth", "lure", "--out", str(out), "--points", "300", "--seed", "2"]) == 0
    assert (out / "L-1" / "truth.npz").is_file()
    assert "wrote 1 capture" in capsys.readouterr().out
    assert main(["booth", "lure", "--out", str(out), "--points", "300"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and err[0].startswith("spcp booth: ") and "never overwritten" in err[0]
    assert main(["booth", "A", "--out", str(out), "--only", "2-1"]) == 2
    assert "unknown capture id" in capsys.readouterr().err


def test_npz_bytes_roundtrip_and_fixed():
    arrays = {"b": np.arange(5.0), "a": np.eye(2, dtype=np.float32)}
    blob = generate.npz_bytes(arrays)
    assert blob == generate.npz_bytes(dict(arrays))
    import io

    with np.load(io.BytesIO(blob), allow_pickle=False) as z:
        assert sorted(z.files) == ["a", "b"]
        assert np.array_equal(z["a"], arrays["a"]) and z["a"].dtype == np.float32


def test_noise_floor_function_and_figures(booth, tmp_path):
    import matplotlib

    matplotlib.use("Agg")
    from spcp.booth import noise_floor
    from spcp.figures import booth as fb

    nf = noise_floor(booth / "A" / "1-1")
    assert nf["points"] > 100 and 0.01 < nf["rmse"] < 0.02 and nf["mre"] > 0
    # MRE in percent (Eq. 25), as spcp.models.metrics.mre gives it: a 0.014 RMSE on colors of norm
    # about 0.3-1.7 is a few percent, not a few hundredths
    assert 0.5 < nf["mre"] < 20
    with pytest.raises(InputError, match="truth"):
        noise_floor(tmp_path)
    table = fb.experiments_table("A", booth / "A")
    assert len(table) == 24 and table.painted_points.notna().sum() == 4
    fig = fb.capture_views(booth / "B" / "2-1b")
    assert len(fig.axes) >= 6 and all(ax.get_title() for ax in fig.axes[:6])
