"""Deposition (Eq. 5, generalized) and thickness (Eq. 6): invariants, closed forms, references."""
from __future__ import annotations

import math

import numpy as np
import pytest
from factories import tilted_plate
from scipy.special import gamma as gamma_fn

from spcp._plumbing.errors import InputError
from spcp.physics.deposition import deposition_rate_um_s, thickness_um
from spcp.physics.guns import GAUSSIAN_CUT_SIGMAS, BetaGun, GaussianGun, gun_from_dict, gun_to_dict
from spcp.physics.trajectory import Samples, Trajectory, discretize, stack_samples

H = 0.15
GUNS = {
    "beta2": BetaGun(rate_um_s=20.0, radius_m=0.06, height_m=H),
    "beta3": BetaGun(rate_um_s=20.0, radius_m=0.06, height_m=H, beta=3.0),
    "gauss": GaussianGun(rate_um_s=20.0, sigma_m=0.02, height_m=H),
}


def fixed_spray(seconds, nozzle=(0.0, 0.0, 0.0), axis=(0.0, 0.0, 1.0)):
    """Samples of a gun held still for ``seconds`` (two rows at the same pose)."""
    traj = Trajectory.from_axis([0.0, seconds], [nozzle, nozzle], [axis, axis], [1, 0])
    return discretize(traj)


def sweep(speed_m_s, half_length_m=0.2, z=0.0):
    """Samples of a straight pass along x, centred on x = 0, at constant speed."""
    traj = Trajectory.from_axis([0.0, 2 * half_length_m / speed_m_s],
                                [[-half_length_m, 0, z], [half_length_m, 0, z]],
                                [[0, 0, 1], [0, 0, 1]], [1, 0])
    return discretize(traj)


@pytest.mark.parametrize("name", sorted(GUNS))
@pytest.mark.parametrize("tilt_deg", [0, 30, 60])
@pytest.mark.parametrize("distance", [1.0, 1.5])
def test_paint_is_conserved_on_a_tilted_plate(name, tilt_deg, distance):
    gun = GUNS[name]
    seconds = 2.0
    pts, nrm, area = tilted_plate(gun, distance * H, tilt_deg, 1e-3)
    total = thickness_um(gun, pts, nrm, fixed_spray(seconds)).sum() * area
    # Measured: within 1.3e-4 of the output at 1 mm spacing; the brief asks for 1 %.
    np.testing.assert_allclose(total, gun.output_um_m2_s * seconds, rtol=1e-3)


def test_cone_output_closed_forms():
    assert GUNS["beta2"].output_um_m2_s == pytest.approx(20.0 * math.pi * 0.06 ** 2 / 2)
    assert GUNS["beta3"].output_um_m2_s == pytest.approx(20.0 * math.pi * 0.06 ** 2 / 3)
    assert GUNS["gauss"].output_um_m2_s == pytest.approx(
        20.0 * 2 * math.pi * 0.02 ** 2 * (1 - math.exp(-4.5)))
    assert GUNS["gauss"].radius_m == pytest.approx(GAUSSIAN_CUT_SIGMAS * 0.02)


@pytest.mark.parametrize("name", sorted(GUNS))
@pytest.mark.parametrize("distance", [1.0, 1.5, 0.7])
def test_fixed_spray_on_a_square_plate_matches_the_closed_form(name, distance):
    gun = GUNS[name]
    d = distance * H
    rng = np.random.default_rng(3)
    big = gun.radius_m * d / H                    # the cone scales with distance
    rho = np.r_[0.0, rng.uniform(0, 1.3 * big, 400)]
    ang = rng.uniform(0, 2 * np.pi, rho.size)
    pts = np.c_[rho * np.cos(ang), rho * np.sin(ang), np.full(rho.size, d)]
    nrm = np.tile([0.0, 0.0, -1.0], (rho.size, 1))
    seconds = 1.7
    got = thickness_um(gun, pts, nrm, fixed_spray(seconds))
    x = rho / big
    if isinstance(gun, BetaGun):
        shape = np.where(x <= 1, np.clip(1 - x ** 2, 0, None) ** (gun.beta - 1), 0.0)
    else:
        shape = np.where(x <= 1, np.exp(-0.5 * (x * GAUSSIAN_CUT_SIGMAS) ** 2), 0.0)
    want = gun.rate_um_s * seconds * (H / d) ** 2 * shape
    np.testing.assert_allclose(got, want, rtol=1e-10, atol=1e-12)
    assert got[0] == pytest.approx(gun.rate_um_s * seconds * (H / d) ** 2)


@pytest.mark.parametrize("beta", [2.0, 3.0, 1.5])
def test_a_pass_at_constant_speed_gives_the_closed_form_cross_profile(beta):
    gun = BetaGun(rate_um_s=20.0, radius_m=0.06, height_m=H, beta=beta)
    speed = 0.25
    y = np.linspace(-0.9, 0.9, 19) * gun.radius_m
    pts = np.c_[np.zeros_like(y), y, np.full_like(y, H)]
    nrm = np.tile([0.0, 0.0, -1.0], (y.size, 1))
    got = thickness_um(gun, pts, nrm, sweep(speed))
    # (A / v) * integral over x of (1 - (x^2 + y^2) / R^2)^(beta - 1), c^2 = R^2 - y^2.
    c = np.sqrt(gun.radius_m ** 2 - y ** 2)
    want = (gun.rate_um_s / speed * c * (c / gun.radius_m) ** (2 * (beta - 1))
            * math.sqrt(math.pi) * gamma_fn(beta) / gamma_fn(beta + 0.5))
    np.testing.assert_allclose(got, want, rtol=2e-3)


def test_half_the_speed_deposits_twice_the_paint():
    gun = GUNS["beta2"]
    rng = np.random.default_rng(4)
    pts = np.c_[rng.uniform(-0.25, 0.25, 2000), rng.uniform(-0.08, 0.08, 2000), np.full(2000, H)]
    nrm = np.tile([0.0, 0.0, -1.0], (2000, 1))
    fast = thickness_um(gun, pts, nrm, sweep(0.4))
    slow = thickness_um(gun, pts, nrm, sweep(0.2))
    assert fast.max() > 0
    np.testing.assert_allclose(slow, 2 * fast, rtol=1e-12)


def test_a_dwell_deposits_its_duration_at_the_pose():
    gun = GUNS["beta2"]
    pts = np.array([[0.05, 0.0, H], [0.05, 0.01, H]])
    nrm = np.tile([0.0, 0.0, -1.0], (2, 1))
    # Move 5 cm in 1 s, dwell 3 s over the points, move on: the dwell alone is A * 3 s on the
    # point under the nozzle; the moves add what a pass of those lengths adds.
    pose = [[0, 0, 0], [0.05, 0, 0], [0.05, 0, 0], [0.1, 0, 0]]
    with_dwell = Trajectory.from_axis([0, 1, 4, 5], pose, [[0, 0, 1]] * 4, [1, 1, 1, 0])
    without = Trajectory.from_axis([0, 1, 4, 5], pose, [[0, 0, 1]] * 4, [1, 0, 1, 0])
    a = thickness_um(gun, pts, nrm, discretize(with_dwell))
    b = thickness_um(gun, pts, nrm, discretize(without))
    dwell = a - b
    np.testing.assert_allclose(dwell[0], gun.rate_um_s * 3.0, rtol=1e-12)
    np.testing.assert_allclose(dwell[1], gun.rate_um_s * 3.0 * (1 - (0.01 / 0.06) ** 2),
                               rtol=1e-12)


def test_gun_off_spans_deposit_nothing():
    gun = GUNS["beta2"]
    x = np.linspace(-0.1, 0.9, 201)
    pts = np.c_[x, np.zeros_like(x), np.full_like(x, H)]
    nrm = np.tile([0.0, 0.0, -1.0], (x.size, 1))
    pose = [[0, 0, 0], [0.1, 0, 0], [0.7, 0, 0], [0.8, 0, 0]]
    traj = Trajectory.from_axis([0, 1, 2, 3], pose, [[0, 0, 1]] * 4, [1, 0, 1, 0])
    th = thickness_um(gun, pts, nrm, discretize(traj))
    gap = (x > 0.1 + gun.radius_m) & (x < 0.7 - gun.radius_m)
    assert np.all(th[gap] == 0)
    assert th[(x >= 0) & (x <= 0.1)].min() > 0 and th[(x >= 0.7) & (x <= 0.8)].min() > 0


def test_no_paint_behind_the_nozzle_or_on_faces_turned_away():
    gun = GUNS["beta2"]
    pts = np.array([[0.0, 0.0, H], [0.0, 0.0, -H], [0.01, 0.0, H], [0.0, 0.0, H]])
    nrm = np.array([[0.0, 0.0, -1.0], [0.0, 0.0, 1.0], [1.0, 0.0, 0.0], [0.0, 0.0, 1.0]])
    # Point 2's normal is square to the ray from the nozzle: gamma = 90 deg, no paint.
    pts[2] = [H, 0.0, H]
    rate = deposition_rate_um_s(gun, pts, nrm, np.zeros((1, 3)), np.array([[0.0, 0.0, 1.0]]))
    np.testing.assert_array_equal(rate[0, 1:], 0.0)
    assert rate[0, 0] == pytest.approx(gun.rate_um_s)
    np.testing.assert_array_equal(thickness_um(gun, pts, nrm, fixed_spray(1.0))[1:], 0.0)
    # A narrow cone far from its calibration height: exp() must not overflow behind the gun.
    narrow = GaussianGun(rate_um_s=20.0, sigma_m=1e-3, height_m=1.0)
    th = thickness_um(narrow, pts, nrm, fixed_spray(1.0))
    assert np.isfinite(th).all() and th[0] > 0
    np.testing.assert_array_equal(th[1:], 0.0)


def wavy_surface(n, rng):
    """Random points on a wavy sheet near z = 0.3, analytic normals, 10 % flipped away."""
    x, y = rng.uniform(-0.2, 0.2, n), rng.uniform(-0.15, 0.15, n)
    z = 0.3 + 0.03 * np.sin(10 * x) * np.cos(8 * y)
    dzdx = 0.3 * np.cos(10 * x) * np.cos(8 * y)
    dzdy = -0.24 * np.sin(10 * x) * np.sin(8 * y)
    nrm = np.c_[dzdx, dzdy, -np.ones(n)]
    nrm /= np.linalg.norm(nrm, axis=1, keepdims=True)
    nrm[rng.random(n) < 0.1] *= -1
    return np.c_[x, y, z], nrm


def random_path(rng, rows=6):
    t = np.cumsum(rng.uniform(0.2, 1.0, rows))
    pos = np.c_[rng.uniform(-0.25, 0.25, (rows, 2)), rng.uniform(0.05, 0.2, rows)]
    axis = np.c_[rng.normal(0, 0.4, (rows, 2)), np.ones(rows)]
    axis[rng.random(rows) < 0.15, 2] *= -1         # some spray away from the surface
    on = rng.random(rows) < 0.8
    on[0] = True
    return Trajectory.from_axis(t, pos, axis, on)


@pytest.mark.parametrize("gun", [*GUNS.values(), BetaGun(20.0, 0.05, 0.12, beta=1.0)],
                         ids=[*GUNS, "beta1"])
def test_culled_equals_the_dense_reference(gun):
    rng = np.random.default_rng(5)
    pts, nrm = wavy_surface(3000, rng)
    s = discretize(random_path(rng), step_m=2e-3)
    got = thickness_um(gun, pts, nrm, s)
    rate = deposition_rate_um_s(gun, pts, nrm, s.position_m, s.direction)
    want = (rate * s.dt_s[:, None]).sum(axis=0)
    assert (want > 0).mean() > 0.3 and (want == 0).any()
    np.testing.assert_allclose(got, want, rtol=1e-9, atol=1e-12 * want.max())


def test_far_from_the_origin_gives_the_same_thickness():
    gun = GUNS["beta3"]
    rng = np.random.default_rng(6)
    pts, nrm = wavy_surface(2000, rng)
    s = discretize(random_path(rng), step_m=2e-3)
    here = thickness_um(gun, pts, nrm, s)
    offset = np.array([40.0, -25.0, 10.0])
    there = thickness_um(gun, pts + offset, nrm,
                         Samples(s.position_m + offset, s.direction, s.dt_s))
    assert here.max() > 0
    np.testing.assert_allclose(there, here, rtol=1e-6, atol=1e-9 * here.max())


def test_batched_population_equals_one_trajectory_at_a_time():
    gun = GUNS["beta2"]
    rng = np.random.default_rng(7)
    pts, nrm = wavy_surface(4000, rng)
    singles = [discretize(random_path(rng, rows=int(rng.integers(2, 7))), step_m=3e-3)
               for _ in range(6)]
    assert len({len(s) for s in singles}) > 1                    # padding is exercised
    batched = thickness_um(gun, pts, nrm, stack_samples(singles))
    assert batched.shape == (6, 4000)
    for row, s in zip(batched, singles):
        np.testing.assert_allclose(row, thickness_um(gun, pts, nrm, s), rtol=1e-12,
                                   atol=1e-13 * batched.max())
    assert np.ptp(batched.sum(axis=1)) > 0


def test_shapes_and_empty_inputs():
    gun = GUNS["gauss"]
    pts, nrm = wavy_surface(50, np.random.default_rng(8))
    s = fixed_spray(1.0, nozzle=(0.0, 0.0, 0.1))
    assert thickness_um(gun, pts, nrm, s).shape == (50,)
    assert thickness_um(gun, pts[:0], nrm[:0], s).shape == (0,)
    with pytest.raises(ValueError):
        thickness_um(gun, pts, nrm[:10], s)
    with pytest.raises(ValueError):
        thickness_um(gun, pts, np.zeros_like(nrm), s)


def test_gun_dict_round_trip_and_defaults():
    for gun in GUNS.values():
        assert gun_from_dict(gun_to_dict(gun)) == gun
    g = gun_from_dict({"model": "beta", "rate_um_s": 5, "radius_m": 0.05, "height_m": 0.2})
    assert g == BetaGun(5.0, 0.05, 0.2, 2.0)


@pytest.mark.parametrize("d, problem", [
    ({"rate_um_s": 5, "radius_m": 0.05, "height_m": 0.2}, "model"),
    ({"model": "cone", "rate_um_s": 5}, "model"),
    ({"model": "beta", "rate_um_s": 5, "radius_m": 0.05}, "needs height_m"),
    ({"model": "beta", "rate_um_s": 5, "radius_m": 0.05, "height_m": 0.2, "x": 1}, "unknown"),
    ({"model": "beta", "rate_um_s": -5, "radius_m": 0.05, "height_m": 0.2}, "rate_um_s"),
    ({"model": "beta", "rate_um_s": "5", "radius_m": 0.05, "height_m": 0.2}, "rate_um_s"),
    ({"model": "beta", "rate_um_s": 5, "radius_m": float("nan"), "height_m": 0.2}, "radius_m"),
    ({"model": "beta", "rate_um_s": 5, "radius_m": 0.05, "height_m": True}, "height_m"),
    ({"model": "beta", "rate_um_s": 5, "radius_m": 0.05, "height_m": 0.2, "beta": 0.5}, "beta"),
    ({"model": "gaussian", "rate_um_s": 5, "sigma_m": 0, "height_m": 0.2}, "sigma_m"),
    ("beta", "object"),
])
def test_bad_gun_dicts_name_the_source(d, problem):
    with pytest.raises(InputError) as e:
        gun_from_dict(d, source="capture.json")
    assert e.value.path == "capture.json" and problem in e.value.problem, e.value.problem


def test_progress_bar_path_gives_the_same_result(monkeypatch):
    import spcp.physics.deposition as dep

    gun = GUNS["beta2"]
    rng = np.random.default_rng(9)
    pts, nrm = wavy_surface(1500, rng)
    s = discretize(random_path(rng), step_m=5e-3)
    quiet = thickness_um(gun, pts, nrm, s)
    monkeypatch.setattr(dep, "_PBAR_ELEMENTS", 0)
    np.testing.assert_array_equal(thickness_um(gun, pts, nrm, s), quiet)
