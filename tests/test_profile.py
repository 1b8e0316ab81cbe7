"""spcp.ingest.profile: the spray-profile calibration recovers a known gun from the color change."""
from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest

from spcp.ingest.capture import load_capture
from spcp.ingest.profile import ProfileFit, fit_profile, fit_profiles, paint_color
from spcp.physics.guns import EllipticBetaGun


def _in_plane(v: np.ndarray, axis=(0.0, 0.0, 1.0)) -> np.ndarray:
    a = np.asarray(axis, dtype=float) / np.linalg.norm(axis)
    return np.asarray(v, dtype=float) - (np.asarray(v) @ a) * a


# --------------------------------------------------------------------------- nuisance model
def test_paint_color_is_the_base_at_zero_and_the_masstone_when_thick():
    base = np.array([[0.2, 0.5, 0.8], [0.9, 0.1, 0.3]])
    r_inf, s = np.array([0.05, 0.6, 0.3]), np.array([0.2, 0.5, 1.0])
    from spcp.physics.color import linear_to_srgb

    np.testing.assert_allclose(paint_color(base, np.zeros(2), r_inf, s), linear_to_srgb(base),
                               atol=1e-12)
    np.testing.assert_allclose(paint_color(base, np.full(2, 1e4), r_inf, s),
                               np.tile(linear_to_srgb(r_inf), (2, 1)), atol=1e-9)


# --------------------------------------------------------------------------- booth captures
#: three sprayings of group A's 1-8 (red over white at 16 cm): capture id -> (true flow
#: factor, true nozzle offset m, in the plate's plane). One paint over one base: the relative
#: flows are what the nuisance color model can tell apart (over different bases its
#: per-channel Kubelka-Munk only approximates the booth's spectral rendering, which biases
#: them; see the report of issue 11).
SPOTS = {"s-1": (0.93, (0.0012, -0.0008, 0.0)),
         "s-2": (1.02, (-0.0009, 0.0011, 0.0)),
         "s-3": (1.07, (0.0004, 0.0013, 0.0))}


def _booth_spots(root, true_film) -> list:
    """Booth captures of :data:`SPOTS` (booth scan, spectral render and sensor noise; 3,000
    points) whose true film is ``true_film(step, trajectory, flow, offset, surface, normals)``;
    capture.json records the booth's nominal gun."""
    from spcp.booth import protocols
    from spcp.booth.deposition import Spraying
    from spcp.booth.generate import Shot, step_rng, surface_colors, write_shot
    from spcp.booth.sensor import D435I, grid_step_px, raycasting_scene, scan, sense

    work = protocols.workpiece("A")
    step_px = grid_step_px(D435I, work, 3000)
    scene = raycasting_scene(work)
    step = {s.id: s for s in protocols.steps("A")}["1-8"]
    caps = []
    for cid, (flow, offset) in SPOTS.items():
        st = dataclasses.replace(step, id=cid, experiment=cid)
        traj = protocols.trajectory(st, work)
        this = Spraying(st.paint, traj, flow_factor=flow, offset_m=np.asarray(offset))
        pre = scan(D435I, work, step_px, step_rng(0, "pre", cid), scene)
        post = scan(D435I, work, step_px, step_rng(0, "post", cid), scene)
        pre_rgb = surface_colors(st.coat, [], np.zeros((len(pre.surface_m), 0)))
        thick = true_film(st, traj, flow, np.asarray(offset), post.surface_m, post.normals)
        painted = surface_colors(st.coat, [this], thick[:, None])
        noise = step_rng(0, "sense", cid)
        pre_pts, pre8 = sense(D435I, pre.surface_m, pre_rgb, noise)
        post_pts, post8 = sense(D435I, post.surface_m, painted, noise)
        truth = {"thickness_um": thick, "painted_rgb": painted,
                 "flow_factor": np.float64(flow), "offset_m": np.asarray(offset)}
        shot = Shot(st, this, pre_pts, pre8, post_pts, post8, truth)
        caps.append(load_capture(write_shot(shot, root / cid, seed=0)))
    return caps


def _spray_axis(cap) -> np.ndarray:
    from spcp.physics.trajectory import discretize

    return discretize(cap.trajectory).direction[0]


def _relative(flows: dict) -> dict:
    geo = math.exp(np.mean([math.log(f) for f in flows.values()]))
    return {k: f / geo for k, f in flows.items()}


# --------------------------------------------------------------------------- round beta truth
ROUND_TAN, ROUND_BETA = 0.25, 3.0


@pytest.fixture(scope="module")
def round_spots(tmp_path_factory):
    """Booth dwells painted by a round beta cone (tan 0.25, beta 3; capture.json: tan 0.28,
    beta 2) with known flows and offsets, simulated by spcp.physics.deposition on the true surface."""
    from spcp.physics.deposition import thickness_um
    from spcp.physics.guns import BetaGun
    from spcp.physics.trajectory import discretize

    def film(st, traj, flow, offset, surface, normals):
        h = st.height_cm / 100.0
        gun = BetaGun(45.0 * flow, ROUND_TAN * h, h, ROUND_BETA)
        s = discretize(traj)
        return thickness_um(gun, surface, normals,
                            dataclasses.replace(s, position_m=s.position_m + offset))

    return _booth_spots(tmp_path_factory.mktemp("booth-round"), film)


def test_round_fit_recovers_aim_radius_beta_and_relative_flow(round_spots):
    fits = fit_profiles(round_spots, elliptic=False)
    for cap in round_spots:
        f = fits[cap.meta.id]
        _, offset = SPOTS[cap.meta.id]
        h = cap.meta.gun.height_m
        err = _in_plane(np.asarray(f.shift_m) - offset, _spray_axis(cap))
        assert np.linalg.norm(err) < 0.5e-3
        assert f.gun.radius_m / h == pytest.approx(ROUND_TAN, rel=0.05)
        # beta comes out ~12-19 % low on the booth (the per-channel nuisance model vs the
        # spectral render), measured for true beta 2, 3, 5
        assert f.gun.beta == pytest.approx(ROUND_BETA, rel=0.2)
        assert f.residual_after < f.residual_before
        assert f.pooled_with == tuple(SPOTS)
    want = _relative({k: v[0] for k, v in SPOTS.items()})
    for cid, rel in want.items():
        assert fits[cid].flow_factor == pytest.approx(rel, rel=0.05)
    # the geometric mean of one gun and paint is anchored at capture.json's rate
    assert _relative({k: f.flow_factor for k, f in fits.items()}) == pytest.approx(
        {k: f.flow_factor for k, f in fits.items()})
    cap = round_spots[0]
    f = fits[cap.meta.id]
    assert f.pooled_gun.rate_um_s == cap.meta.gun.rate_um_s
    assert f.gun.rate_um_s == pytest.approx(cap.meta.gun.rate_um_s * f.flow_factor)
    # the check can fail: a truth 10 % off in radius or flow is not within the tolerance
    assert f.gun.radius_m / cap.meta.gun.height_m != pytest.approx(1.1 * ROUND_TAN, rel=0.05)
    assert f.flow_factor != pytest.approx(1.1 * want[cap.meta.id], rel=0.05)


def test_single_capture_fit_keeps_the_recorded_rate_and_round_trips(round_spots):
    cap = round_spots[1]
    f = fit_profile(cap, elliptic=False)
    assert f.flow_factor == 1.0 and f.gun.rate_um_s == cap.meta.gun.rate_um_s
    assert f.gun.radius_m / cap.meta.gun.height_m == pytest.approx(ROUND_TAN, rel=0.05)
    assert f.pooled_with == ()
    assert ProfileFit.from_dict(f.to_dict()) == f
    assert fit_profile(cap, elliptic=False) == f          # same capture, same fit
    moved = f.apply(cap.trajectory)
    np.testing.assert_allclose(moved.position_m - cap.trajectory.position_m,
                               np.tile(f.shift_m, (len(moved.position_m), 1)))


# --------------------------------------------------------------------------- elliptical truth
TRUE_BETA, TRUE_TAN, TRUE_ROLL = 2.6, (0.30, 0.22), 25.0


def _check_elliptic(fits, caps, flow_rel: float, roll_deg: float = TRUE_ROLL) -> None:
    for cap in caps:
        f = fits[cap.meta.id]
        _, offset = SPOTS[cap.meta.id]
        h = cap.meta.gun.height_m
        err = _in_plane(np.asarray(f.shift_m) - offset, _spray_axis(cap))
        assert np.linalg.norm(err) < 0.5e-3
        assert f.gun.radius_m / h == pytest.approx(TRUE_TAN[0], rel=0.05)
        assert f.gun.radius_minor_m / h == pytest.approx(TRUE_TAN[1], rel=0.05)
        assert abs((f.gun.roll_deg - roll_deg + 90.0) % 180.0 - 90.0) < 10.0
        # beta comes out ~11 % low (the nuisance color model vs the booth's spectral render)
        assert f.gun.beta == pytest.approx(TRUE_BETA, rel=0.2)
        assert f.iou_after > f.iou_before
    for cid, rel in _relative({k: v[0] for k, v in SPOTS.items()}).items():
        assert fits[cid].flow_factor == pytest.approx(rel, rel=flow_rel)


@pytest.mark.parametrize("roll_deg", [TRUE_ROLL, 100.0])   # 100: far from the one roll start
def test_elliptical_gun_is_recovered(tmp_path_factory, roll_deg):
    """Booth dwells painted by an elliptical beta cone (spcp.physics.deposition's, on the true
    surface): the fit finds its radii, roll, exponent, the aims and the relative flows."""
    from spcp.physics.deposition import thickness_um
    from spcp.physics.trajectory import discretize

    def film(st, traj, flow, offset, surface, normals):
        h = st.height_cm / 100.0
        gun = EllipticBetaGun(45.0 * flow, TRUE_TAN[0] * h, TRUE_TAN[1] * h, roll_deg, h,
                           TRUE_BETA)
        s = discretize(traj)
        return thickness_um(gun, surface, normals,
                            dataclasses.replace(s, position_m=s.position_m + offset))

    caps = _booth_spots(tmp_path_factory.mktemp("booth-ellipse-dep"), film)
    _check_elliptic(fit_profiles(caps), caps, flow_rel=0.06, roll_deg=roll_deg)


# --------------------------------------------------------------------------- booth, elliptical
def _booth_has_beta_profile() -> bool:
    from spcp.booth.deposition import SprayPattern

    return "profile_beta" in {
        f.name for f in dataclasses.fields(SprayPattern)}


@pytest.fixture(scope="module")
def booth_spots(tmp_path_factory):
    """Booth dwells whose TRUE gun is the booth's elliptical beta cone with no distance loss
    (``profile_beta``), known flows and nozzle offsets and no tilt."""
    from spcp.booth.deposition import Spraying, SprayPattern, true_thickness_um

    pattern = SprayPattern(tan_major=TRUE_TAN[0], tan_minor=TRUE_TAN[1], roll_deg=TRUE_ROLL,
                           profile_beta=TRUE_BETA, loss_length_m=math.inf)  # type: ignore

    def film(st, traj, flow, offset, surface, normals):
        return true_thickness_um(Spraying(st.paint, traj, pattern, flow, offset, np.eye(3)),
                                 surface, normals)

    return _booth_spots(tmp_path_factory.mktemp("booth-ellipse"), film)


@pytest.mark.slow
@pytest.mark.skipif(not _booth_has_beta_profile(),
                    reason="needs EllipticBetaGun and the booth's profile_beta (profile-cal)")
def test_booth_elliptical_beta_gun_is_recovered(booth_spots):
    _check_elliptic(fit_profiles(booth_spots), booth_spots, flow_rel=0.06)


# --------------------------------------------------------------------------- dataset, ingest
def test_profile_dataset_records_fitted_and_pooled_guns(round_spots, tmp_path, capsys):
    from spcp import cli
    from spcp.ingest.dataset import build_dataset, dataset_simulation, read_dataset, write_dataset
    from spcp.ingest.palette import load_palette
    from spcp.models.gun import resolve_gun, write_model_gun
    from spcp.physics.guns import gun_to_dict

    df, norm = build_dataset(round_spots, calibrate="profile")
    attrs = df.attrs["spcp"]
    assert attrs["calibrate"] == "profile"
    for cap in round_spots:
        info = attrs["captures"][cap.meta.id]
        fit = ProfileFit.from_dict(info["calibration"])
        assert info["gun"] == gun_to_dict(fit.gun) and info["pooled_gun"] == gun_to_dict(
            fit.pooled_gun)
        assert fit.pooled_with == tuple(SPOTS)
        gun, traj = dataset_simulation(cap, attrs)   # the dataset's simulation, given back
        assert gun == fit.gun
        np.testing.assert_allclose(traj.position_m, fit.apply(cap.trajectory).position_m)
    write_dataset(tmp_path / "d.parquet", df, norm, load_palette())
    back, _, _ = read_dataset(tmp_path / "d.parquet")
    # the model's gun is the pooled one: per-spraying flows differ by design
    doc = write_model_gun(tmp_path, back.attrs["spcp"])
    assert doc["gun"] == attrs["captures"][round_spots[0].meta.id]["pooled_gun"]
    assert len({json_key(g) for g in doc["captures"].values()}) == len(round_spots)
    assert gun_to_dict(resolve_gun(tmp_path)) == doc["gun"]

    # spcp ingest: the mode is a value; the bare flag (and no flag) means profile
    folders = [str(c.path) for c in round_spots]
    assert cli.main(["ingest", *folders, "--out", str(tmp_path / "p.parquet"),
                     "--calibrate", "profile"]) == 0
    lines = [ln for ln in capsys.readouterr().out.splitlines() if ln.startswith("profile ")]
    assert len(lines) == 3 and all("IoU" in ln and "color residual" in ln for ln in lines)
    assert cli.main(["ingest", "--calibrate", *folders, "--out",
                     str(tmp_path / "c.parquet")]) == 0
    out = capsys.readouterr().out
    assert out.count("\nprofile ") == 3 and "wrote" in out
    assert cli.main(["ingest", *folders, "--out", str(tmp_path / "v.parquet"),
                     "--calibrate", "coverage"]) == 0
    out = capsys.readouterr().out
    assert out.count("calibrated ") == 3 and "profile " not in out
    assert cli.main(["ingest", *folders, "--out", str(tmp_path / "x.parquet"),
                     "--calibrate", "elliptic"]) == 2
    err = capsys.readouterr().err
    assert "--calibrate" in err and "elliptic" in err and len(err.strip().splitlines()) == 1


def json_key(g: dict) -> str:
    import json

    return json.dumps(g, sort_keys=True)


def test_gun_groups_pool_one_gun_across_calibration_heights():
    from types import SimpleNamespace

    from spcp.booth.protocols import nominal_gun
    from spcp.ingest.profile import gun_groups
    from spcp.physics.guns import BetaGun

    def cap(gun):
        return SimpleNamespace(meta=SimpleNamespace(gun=gun))

    caps = [cap(nominal_gun(0.12)), cap(nominal_gun(0.16)), cap(BetaGun(45.0, 0.05, 0.16)),
            cap(nominal_gun(0.16))]
    assert gun_groups(caps) == [[0, 1, 3], [2]]   # Eq. 5 carries one cone to any height


def test_flexible_profile_gun_is_the_beta_cone_at_kappa_zero_and_conserves_paint():
    """The elliptic beta gun's Gaussian factor (issue 20): kappa = 0 is the plain cone (and is
    written without the key), kappa > 0 narrows the profile at the same edge, and its paint
    output is the integral of its profile."""
    import numpy as np

    from spcp.physics.guns import EllipticBetaGun, gun_from_dict, gun_to_dict, same_gun_entry

    g0 = EllipticBetaGun(rate_um_s=40.0, radius_m=0.05, radius_minor_m=0.04, roll_deg=10.0,
                         height_m=0.16, beta=3.0)
    gk = EllipticBetaGun(rate_um_s=40.0, radius_m=0.05, radius_minor_m=0.04, roll_deg=10.0,
                         height_m=0.16, beta=3.0, kappa=4.0)
    assert "kappa" not in gun_to_dict(g0) and gun_from_dict(gun_to_dict(gk)) == gk
    assert not same_gun_entry(gun_to_dict(g0), gun_to_dict(gk))
    rho2 = np.linspace(0.0, 1.2, 13)
    np.testing.assert_allclose(gk.shape_of_rho2(rho2.copy()),
                               g0.shape_of_rho2(rho2.copy()) * np.exp(-4.0 * rho2))
    assert gk.shape_of_rho2(np.array([1.0, 1.1]))[0] == 0.0
    # output: the profile integrated over the calibration plane (fine grid)
    x, y = np.meshgrid(np.linspace(-0.05, 0.05, 801), np.linspace(-0.04, 0.04, 801))
    cell = (x[0, 1] - x[0, 0]) * (y[1, 0] - y[0, 0])
    total = gk.profile_xy_um_s(x, y).sum() * cell
    assert total == pytest.approx(gk.output_um_m2_s, rel=2e-3)
