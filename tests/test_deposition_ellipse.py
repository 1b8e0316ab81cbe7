"""The elliptical beta gun (EllipticBetaGun): the culled thickness against the dense reference,
the round limit, paint conservation, the roll convention, dict I/O and bad values."""
from __future__ import annotations

import math

import numpy as np
import pytest
from factories import tilted_plate

from spcp._plumbing.errors import InputError
from spcp.physics.deposition import deposition_rate_um_s, thickness_um
from spcp.physics.guns import BetaGun, EllipticBetaGun, gun_from_dict, gun_to_dict, pattern_frame
from spcp.physics.trajectory import Trajectory, discretize, stack_samples

H = 0.15
ELL = EllipticBetaGun(rate_um_s=20.0, radius_m=0.06, radius_minor_m=0.035, roll_deg=25.0,
                      height_m=H)


def fixed_spray(seconds, nozzle=(0.0, 0.0, 0.0), axis=(0.0, 0.0, 1.0)):
    traj = Trajectory.from_axis([0.0, seconds], [nozzle, nozzle], [axis, axis], [1, 0])
    return discretize(traj)


def curved_cloud(n, rng):
    """Points on a tilted, curved sheet near z = 0.3 (analytic normals, 10 % turned away)."""
    x, y = rng.uniform(-0.2, 0.2, n), rng.uniform(-0.15, 0.15, n)
    z = 0.3 + 0.3 * x + 0.04 * np.sin(9 * x) * np.cos(7 * y)
    dzdx = 0.3 + 0.36 * np.cos(9 * x) * np.cos(7 * y)
    dzdy = -0.28 * np.sin(9 * x) * np.sin(7 * y)
    nrm = np.c_[dzdx, dzdy, -np.ones(n)]
    nrm /= np.linalg.norm(nrm, axis=1, keepdims=True)
    nrm[rng.random(n) < 0.1] *= -1
    return np.c_[x, y, z], nrm


def random_path(rng, rows=6):
    """A path with tilted axes, some nearly along x (the frame's y fallback) and some away."""
    t = np.cumsum(rng.uniform(0.2, 1.0, rows))
    pos = np.c_[rng.uniform(-0.25, 0.25, (rows, 2)), rng.uniform(0.0, 0.15, rows)]
    axis = np.c_[rng.normal(0, 0.5, (rows, 2)), np.ones(rows)]
    axis[1] = (3.0, 0.2, 1.0)                      # |axis_x| > 0.9 after normalizing
    axis[rng.random(rows) < 0.15, 2] *= -1
    on = rng.random(rows) < 0.8
    on[0] = True
    return Trajectory.from_axis(t, pos, axis, on)


@pytest.mark.parametrize("roll, beta", [(25.0, 2.0), (-70.0, 3.0), (180.0, 1.5), (90.0, 1.0)])
def test_culled_equals_the_dense_reference(roll, beta):
    gun = EllipticBetaGun(20.0, 0.06, 0.03, roll, H, beta)
    rng = np.random.default_rng(11)
    pts, nrm = curved_cloud(2500, rng)
    s = discretize(random_path(rng), step_m=2e-3)
    got = thickness_um(gun, pts, nrm, s)
    rate = deposition_rate_um_s(gun, pts, nrm, s.position_m, s.direction)
    want = (rate * s.dt_s[:, None]).sum(axis=0)
    assert (want > 0).mean() > 0.2 and (want == 0).any()
    np.testing.assert_allclose(got, want, rtol=1e-9, atol=1e-12 * want.max())


def test_batched_population_equals_one_trajectory_at_a_time():
    rng = np.random.default_rng(12)
    pts, nrm = curved_cloud(2000, rng)
    singles = [discretize(random_path(rng, rows=int(rng.integers(2, 6))), step_m=3e-3)
               for _ in range(4)]
    batched = thickness_um(ELL, pts, nrm, stack_samples(singles))
    assert batched.max() > 0
    for row, s in zip(batched, singles):
        np.testing.assert_allclose(row, thickness_um(ELL, pts, nrm, s), rtol=1e-12,
                                   atol=1e-13 * batched.max())


@pytest.mark.parametrize("beta", [2.0, 3.0])
def test_a_round_ellipse_is_the_beta_gun(beta):
    rng = np.random.default_rng(13)
    pts, nrm = curved_cloud(2500, rng)
    s = discretize(random_path(rng), step_m=2e-3)
    round_gun = BetaGun(20.0, 0.05, H, beta)
    ell = EllipticBetaGun(20.0, 0.05, 0.05, 37.0, H, beta)
    want = thickness_um(round_gun, pts, nrm, s)
    assert want.max() > 0
    np.testing.assert_allclose(thickness_um(ell, pts, nrm, s), want, rtol=1e-12,
                               atol=1e-12 * want.max())
    assert ell.output_um_m2_s == pytest.approx(round_gun.output_um_m2_s, rel=1e-15)


def test_the_calibration_plane_gives_the_profile():
    # Gun along z at the origin: the frame's major axis is x rolled by roll_deg about z.
    x = np.linspace(-0.07, 0.07, 57)
    xx, yy = np.meshgrid(x, x)
    pts = np.c_[xx.ravel(), yy.ravel(), np.full(xx.size, H)]
    nrm = np.tile([0.0, 0.0, -1.0], (pts.shape[0], 1))
    got = thickness_um(ELL, pts, nrm, fixed_spray(2.0))
    c, s = math.cos(math.radians(ELL.roll_deg)), math.sin(math.radians(ELL.roll_deg))
    u, v = c * pts[:, 0] + s * pts[:, 1], -s * pts[:, 0] + c * pts[:, 1]
    want = 2.0 * ELL.rate_um_s * np.clip(1 - (u / 0.06) ** 2 - (v / 0.035) ** 2, 0, None)
    np.testing.assert_allclose(got, want, rtol=1e-10, atol=1e-12)
    np.testing.assert_allclose(ELL.profile_xy_um_s(u, v) * 2.0, want, rtol=1e-12, atol=1e-12)


@pytest.mark.parametrize("tilt_deg, distance, beta", [(50, 1.4, 2.0), (30, 0.8, 3.0)])
def test_paint_is_conserved_on_a_large_tilted_plate(tilt_deg, distance, beta):
    gun = EllipticBetaGun(20.0, 0.06, 0.03, 60.0, H, beta)
    pts, nrm, area = tilted_plate(gun, distance * H, tilt_deg, 1e-3)
    total = thickness_um(gun, pts, nrm, fixed_spray(2.0)).sum() * area
    # Measured: within 1.2e-5 of the output at 1 mm spacing; the brief asks for 1 %.
    np.testing.assert_allclose(total, gun.output_um_m2_s * 2.0, rtol=1e-3)
    assert gun.output_um_m2_s == pytest.approx(20.0 * math.pi * 0.06 * 0.03 / beta)


def swapped_reference(pts, nrm, s, a, b, roll_deg, beta=2.0, rate=20.0):
    """Independent dense Eq. 5 (own L, theta, gamma) of a pattern with radius ``b`` along the
    major frame direction at ``roll_deg`` and ``a`` along the minor one, summed over dt."""
    e1, e2 = pattern_frame(s.direction, roll_deg)
    axis = s.direction / np.linalg.norm(s.direction, axis=1, keepdims=True)
    ray = pts[None, :, :] - s.position_m[:, None, :]                      # (K, N, 3)
    dist = np.linalg.norm(ray, axis=2)
    z = np.einsum("knj,kj->kn", ray, axis)
    cos_t, cos_g = z / dist, -np.einsum("knj,nj->kn", ray, nrm) / dist
    zs = np.where(z > 0, z, 1.0)
    u = np.einsum("knj,kj->kn", ray, e1) * H / zs
    v = np.einsum("knj,kj->kn", ray, e2) * H / zs
    g = np.clip(1 - (u / b) ** 2 - (v / a) ** 2, 0, None) ** (beta - 1)
    q = rate * g * (H / dist) ** 2 * cos_g / np.where(z > 0, cos_t, 1.0) ** 3
    q = np.where((z > 0) & (cos_g > 0), q, 0.0)
    return s.dt_s @ q


def test_roll_by_90_deg_swaps_the_radii():
    rng = np.random.default_rng(11)
    pts, nrm = curved_cloud(1500, rng)
    s = discretize(random_path(rng), step_m=4e-3)
    rolled = thickness_um(EllipticBetaGun(20.0, 0.06, 0.03, 100.0, H), pts, nrm, s)
    want = swapped_reference(pts, nrm, s, 0.06, 0.03, 10.0)
    assert want.max() > 0
    np.testing.assert_allclose(rolled, want, rtol=1e-9, atol=1e-12 * want.max())
    not_rolled = thickness_um(EllipticBetaGun(20.0, 0.06, 0.03, 10.0, H), pts, nrm, s)
    assert np.abs(not_rolled - rolled).max() > 0.1 * want.max()
    # Radii given the wrong way round are normalized to the same pattern (roll + 90 deg).
    swapped = EllipticBetaGun(20.0, 0.03, 0.06, 10.0, H)
    assert (swapped.radius_m, swapped.radius_minor_m, swapped.roll_deg) == (0.06, 0.03, 100.0)
    assert EllipticBetaGun(20.0, 0.03, 0.06, 170.0, H).roll_deg == -100.0
    # roll -170 deg is the same ellipse as roll 10 deg.
    np.testing.assert_allclose(thickness_um(EllipticBetaGun(20.0, 0.06, 0.03, -170.0, H),
                                            pts, nrm, s), not_rolled, rtol=1e-9,
                               atol=1e-12 * want.max())


def test_frame_is_orthonormal_and_square_to_the_axis():
    rng = np.random.default_rng(15)
    axis = rng.normal(size=(200, 3))
    axis[:20] = np.c_[np.ones(20), rng.normal(0, 0.1, (20, 2))]   # near camera-x
    axis /= np.linalg.norm(axis, axis=1, keepdims=True)
    e1, e2 = pattern_frame(axis, 33.0)
    for u, v in [(e1, e1), (e2, e2)]:
        np.testing.assert_allclose(np.einsum("ij,ij->i", u, v), 1.0, atol=1e-12)
    for u, v in [(e1, e2), (e1, axis), (e2, axis)]:
        np.testing.assert_allclose(np.einsum("ij,ij->i", u, v), 0.0, atol=1e-12)
    np.testing.assert_allclose(np.cross(e1, e2), axis, atol=1e-12)   # right-handed


def test_gun_dict_round_trip():
    d = gun_to_dict(ELL)
    assert d == {"model": "elliptic-beta", "rate_um_s": 20.0, "radius_m": 0.06,
                 "radius_minor_m": 0.035, "roll_deg": 25.0, "height_m": H, "beta": 2.0}
    assert gun_from_dict(d) == ELL
    del d["beta"]
    assert gun_from_dict(d) == ELL


GOOD = {"model": "elliptic-beta", "rate_um_s": 5, "radius_m": 0.05, "radius_minor_m": 0.04,
        "roll_deg": 10, "height_m": 0.2}


@pytest.mark.parametrize("change, problem", [
    ({"radius_minor_m": 0}, "radius_minor_m"),
    ({"radius_minor_m": float("nan")}, "radius_minor_m"),
    ({"radius_minor_m": 50.0}, "radius_minor_m"),
    ({"radius_m": -0.05}, "radius_m"),
    ({"roll_deg": 200.0}, "roll_deg"),
    ({"roll_deg": float("inf")}, "roll_deg"),
    ({"roll_deg": "10"}, "roll_deg"),
    ({"roll_deg": True}, "roll_deg"),
    ({"beta": 0.5}, "beta"),
    ({"roll_deg": None}, "roll_deg"),
    ({"sigma_m": 0.01}, "unknown"),
])
def test_bad_values_are_input_errors(change, problem):
    d = {**GOOD, **change}
    if change.get("roll_deg", 0) is None:
        del d["roll_deg"]
    with pytest.raises(InputError) as e:
        gun_from_dict(d, source="capture.json")
    assert e.value.path == "capture.json" and problem in e.value.problem, e.value.problem


def test_consumers_accept_an_elliptic_gun(small_capture):
    # Step b's coverage fit treats the major radius as the spread (the shape kept), the
    # recalibration rescales the rate, a capture with the gun round-trips through its folder.
    from dataclasses import replace

    from spcp.ingest.capture import load_capture
    from spcp.ingest.coverage import calibrate_coverage
    from spcp.planning.recalibrate import scaled_gun

    cap = load_capture(small_capture(id="ell", radius_true_m=0.04, radius_meta_m=0.03, seed=2))
    ell = EllipticBetaGun(cap.meta.gun.rate_um_s, 0.03, 0.025, 30.0, cap.meta.gun.height_m)
    gun, cal = calibrate_coverage(replace(cap, meta=replace(cap.meta, gun=ell)))
    assert isinstance(gun, EllipticBetaGun) and cal.parameter == "radius_m"
    assert gun.radius_minor_m / gun.radius_m == pytest.approx(0.025 / 0.03)
    assert gun.roll_deg == 30.0 and cal.iou_after > cal.iou_before
    assert scaled_gun(ell, 1.5) == replace(ell, rate_um_s=1.5 * ell.rate_um_s)
