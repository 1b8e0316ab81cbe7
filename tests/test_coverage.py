"""spcp.ingest.coverage: step b, the simulated footprint fitted to the changed region (aim shift, R)."""
from __future__ import annotations

import numpy as np
import pytest

from spcp.ingest.capture import load_capture
from spcp.ingest.coverage import calibrate_coverage, color_change
from spcp.ingest.dataset import build_dataset, capture_thickness_um, read_dataset, write_dataset
from spcp.ingest.palette import load_palette


@pytest.fixture(scope="module")
def halves(small_capture):
    """A line spray over a plate whose left and right halves differ in base color."""
    return load_capture(small_capture(id="halves", base_rgb=(0.85, 0.85, 0.82),
                                      base_right_rgb=(0.30, 0.55, 0.30), paint="blue"))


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
    from spcp.ingest.coverage import change_threshold, pre_noise_change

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
    from spcp.ingest.coverage import STEP_M, footprint_radius_m
    from spcp.ingest.normals import estimate_normals
    from spcp.physics.deposition import deposition_rate_um_s
    from spcp.physics.guns import BetaGun, GaussianGun
    from spcp.physics.trajectory import discretize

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
    from spcp.ingest.dataset import dataset_simulation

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
    from spcp.figures.tables import dataset_note
    from spcp.ingest.coverage import calibration_summary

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
    assert "Group B: dataset without calibration" in note
    assert s["mode"] == "coverage" and "residual_after" not in s


def test_profile_calibration_summary_and_note(aimed):
    """A profile-calibrated dataset's summary carries the color fit's residual and the
    relative flows, and the tables' note names the profile calibration with them."""
    from spcp.figures.tables import dataset_note
    from spcp.ingest.coverage import calibration_summary

    cap = aimed("aim-prof", (0.002, -0.001), 0.04)
    df, _ = build_dataset([cap], calibrate="profile")
    s = calibration_summary(df.attrs["spcp"])
    (c,) = [i["calibration"] for i in df.attrs["spcp"]["captures"].values()]
    assert s["mode"] == "profile" and s["calibrated"] == 1
    assert s["residual_after"] == pytest.approx(c["residual_after"])
    assert s["residual_after"] < s["residual_before"]
    assert s["flow_min"] == s["flow_max"] == pytest.approx(c["flow_factor"])
    note = dataset_note({"A": {"calibration": s}})
    assert "spray-profile calibration" in note and f"{s['residual_after']:.3f}" in note
    assert "coverage" not in note


def test_ingest_prints_the_fitted_shift_in_mm(aimed, tmp_path, capsys):
    from spcp import cli

    cap = aimed("aim-cli", (0.0035, -0.0025), 0.045)
    out = tmp_path / "d.parquet"
    assert cli.main(["ingest", str(cap.path), "--out", str(out), "--calibrate", "coverage"]) == 0
    line = [s for s in capsys.readouterr().out.splitlines() if s.startswith("calibrated")]
    cal = read_dataset(out)[0].attrs["spcp"]["captures"]["aim-cli"]["calibration"]
    sx, sy, sz = (1e3 * v for v in cal["shift_m"])
    assert len(line) == 1 and f"shift ({sx:+.2f}, {sy:+.2f}, {sz:+.2f}) mm" in line[0]
    assert f"|{np.linalg.norm([sx, sy, sz]):.2f}| mm" in line[0] and "IoU" in line[0]
    assert abs(sx - 3.5) < 0.5 and abs(sy + 2.5) < 0.5   # the shift is the real one, in mm


def test_calibration_figure_draws_the_aim_moved_by_the_fitted_shift(aimed):
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from spcp.figures import ingestion

    cap = aimed("aim-fig", (-0.004, 0.003), 0.045)
    gun, cal = calibrate_coverage(cap)
    before = capture_thickness_um(cap)
    after = capture_thickness_um(cap, gun=gun, trajectory=cal.apply(cap.trajectory))
    fig = ingestion.calibration(cap, cal, before, after)
    try:
        lines = {ln.get_label().split(" by ")[0]: np.column_stack(ln.get_data())
                 for ln in fig.axes[2].get_lines()}
        sx, sy, sz = (1e3 * v for v in cal.shift_m)
        assert f"({sx:+.1f}, {sy:+.1f}, {sz:+.1f}) mm" in fig.axes[2].get_legend().texts[-1] \
            .get_text()
        # the camera's own view: image (u, v) = camera (x, y), so the aim moves by (sx, sy)
        np.testing.assert_allclose(lines["aim shifted"] - lines["aim as recorded"],
                                   np.broadcast_to([sx, sy], lines["aim shifted"].shape),
                                   atol=1e-9)
        assert f"shifted {np.linalg.norm([sx, sy, sz]):.1f} mm" in fig.axes[2].get_title()
    finally:
        plt.close(fig)
