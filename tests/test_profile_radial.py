"""spcp.ingest.profile with a measured radial profile (``knots``, the dataset's
``profile-radial``): the gun's radial factor, the monotone parametrization, and the fit's
recovery of a spray the beta cone cannot follow."""
from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest

from spcp.ingest.normals import estimate_normals
from spcp.ingest.profile import fit_profiles
from spcp.ingest.profile_shape import RADIAL_KNOTS, ShapeLayout
from spcp.physics.guns import EllipticBetaGun, gun_from_dict, gun_to_dict, same_gun_entry
from test_profile import _booth_spots


def _gun(**kw) -> EllipticBetaGun:
    return EllipticBetaGun(rate_um_s=10.0, radius_m=0.05, radius_minor_m=0.04, roll_deg=10.0,
                           height_m=0.2, **kw)


def test_radial_factor_is_piecewise_linear_in_rho_and_zero_from_the_edge():
    g = _gun(beta=1.0, knots=(0.9, 0.5, 0.2))       # knots at rho = 1/4, 1/2, 3/4
    rho = np.array([0.0, 0.125, 0.25, 0.5, 0.625, 0.75, 0.875, 1.0, 1.5])
    want = [1.0, 0.95, 0.9, 0.5, 0.35, 0.2, 0.1, 0.0, 0.0]
    np.testing.assert_allclose(g.radial_factor(rho ** 2), want, atol=1e-12)
    np.testing.assert_allclose(g.profile_xy_um_s(rho * 0.05, 0 * rho), 10.0 * np.array(want),
                               atol=1e-12)
    # the output is the profile's integral over the ellipse: pi a b int_0^1 f(rho) 2 rho drho
    r = (np.arange(200000) + 0.5) / 200000
    integral = float(np.mean(g.radial_factor(r ** 2) * 2 * r))
    assert g.output_um_m2_s == pytest.approx(10.0 * math.pi * 0.05 * 0.04 * integral, rel=1e-3)
    # with a beta exponent the factor multiplies the beta cone
    b = _gun(beta=3.0, knots=(0.9, 0.5, 0.2))
    np.testing.assert_allclose(b.shape_of_rho2(rho ** 2),
                               np.clip(1 - rho ** 2, 0, None) ** 2 * np.array(want), atol=1e-12)


def test_knots_round_trip_and_tell_guns_apart():
    from spcp._plumbing.errors import InputError

    g = _gun(beta=1.0, knots=[0.9, 0.5, 0.2])
    assert g.knots == (0.9, 0.5, 0.2)
    d = gun_to_dict(g)
    assert d["knots"] == [0.9, 0.5, 0.2] and gun_from_dict(d) == g
    assert "knots" not in gun_to_dict(_gun())
    assert not same_gun_entry(d, gun_to_dict(_gun(beta=1.0)))
    assert not same_gun_entry(d, gun_to_dict(_gun(beta=1.0, knots=(0.9, 0.5, 0.3))))
    assert same_gun_entry(d, gun_to_dict(g))
    for bad in ((1.2,), (float("nan"),), "0.5", (True,)):
        with pytest.raises(InputError, match="knots"):
            _gun(knots=bad)  # type: ignore[arg-type]


def test_radial_layout_is_monotone_everywhere_inside_its_bounds():
    lay = ShapeLayout(elliptic=True, knots=RADIAL_KNOTS)
    lo, hi = lay.bounds(0.3)
    assert lay.n == 3 + RADIAL_KNOTS == len(lo) == len(hi) == len(lay.x_scale())
    rng = np.random.default_rng(0)
    for _ in range(50):
        g = lay.gun(rng.uniform(lo, hi), 0.16, 20.0)
        assert isinstance(g, EllipticBetaGun) and g.beta == 1.0 and g.kappa == 0.0
        k = np.asarray(g.knots)
        assert len(k) == RADIAL_KNOTS and np.all(np.diff(k) <= 0) and k.min() >= 0
    # it starts as the beta cone of the start's exponent
    x0 = lay.x0(0.3, 1.0, 2.5, 20.0)
    g = lay.gun(x0, 0.16, 20.0)
    rho = np.linspace(0, 1, RADIAL_KNOTS + 2)[1:-1]
    np.testing.assert_allclose(g.knots, (1 - rho ** 2) ** 1.5, rtol=1e-9)
    assert g.roll_deg == pytest.approx(20.0)


# --------------------------------------------------------------------------- measured radial profile
#: a true spray the beta cone cannot follow (a narrow dense core with a faint wide skirt,
#: tapered to zero at the edge): the booth's three-Gaussian family, no distance loss, no tilt
NON_BETA = {"weights": (0.75, 0.25), "sigmas": (0.2, 0.7)}


@pytest.mark.slow
def test_measured_radial_profile_follows_a_non_beta_spray_better_than_the_beta_cone(
        tmp_path_factory):
    """Booth dwells painted by a non-beta elliptical spray: the measured radial profile
    (``knots``) leaves a film closer in shape to the true one (read here only, to score) than
    the beta cone, its knots are non-increasing, and its gun round-trips through capture.json's
    entry."""
    from spcp.booth.deposition import Spraying, SprayPattern, true_thickness_um
    from spcp.ingest.profile_shape import RADIAL_KNOTS
    from spcp.physics.deposition import thickness_um
    from spcp.physics.guns import gun_from_dict, gun_to_dict
    from spcp.physics.trajectory import discretize

    pattern = SprayPattern(tan_major=0.28, tan_minor=0.23, roll_deg=-30.0,
                           loss_length_m=math.inf, **NON_BETA)  # type: ignore[arg-type]
    truth: dict[str, np.ndarray] = {}

    def film(st, traj, flow, offset, surface, normals):
        truth[st.id] = true_thickness_um(Spraying(st.paint, traj, pattern, flow, offset,
                                                  np.eye(3)), surface, normals)
        return truth[st.id]

    caps = _booth_spots(tmp_path_factory.mktemp("booth-non-beta"), film)
    errors = {}
    for knots in (0, RADIAL_KNOTS):
        fits = fit_profiles(caps, knots=knots, pooled=False)   # each capture alone: cheaper
        sq, n = 0.0, 0
        for cap in caps:
            f = fits[cap.meta.id]
            s = discretize(cap.trajectory)
            moved = dataclasses.replace(s, position_m=s.position_m + np.asarray(f.shift_m))
            t = thickness_um(f.gun, cap.post.points_m, estimate_normals(cap.post.points_m),
                             moved)
            true = truth[cap.meta.id]
            # absolute flow is not identifiable from color (spcp.ingest.profile): the film's
            # shape is scored, at its best scale against the truth
            t = t * float(t @ true) / float(t @ t)
            sq += float(np.sum((t - true) ** 2))
            n += len(t)
            if knots:
                k = np.asarray(f.gun.knots)
                assert len(k) == RADIAL_KNOTS and f.gun.beta == 1.0
                assert np.all(np.diff(k) <= 1e-12) and 0.0 <= k.min() and k.max() <= 1.0
                assert gun_from_dict(gun_to_dict(f.gun)) == f.gun
        errors[knots] = math.sqrt(sq / n)
    # the measured profile's film error is well below the beta cone's (the check can fail:
    # a profile no better than the cone's gives a ratio near 1)
    print(f"film RMSE against the truth, um: beta cone {errors[0]:.4f}, measured radial "
          f"profile {errors[RADIAL_KNOTS]:.4f}")
    assert errors[RADIAL_KNOTS] < 0.8 * errors[0], errors


def test_profile_radial_is_a_calibrate_mode_of_the_dataset_and_the_ingest_command():
    from spcp.commands import ingest
    from spcp.ingest.dataset import CALIBRATE_MODES, PROFILE_MODES, calibrate_mode

    assert calibrate_mode("profile-radial") == "profile-radial"
    assert "profile-radial" in CALIBRATE_MODES and "profile-radial" in PROFILE_MODES
    g = gun_to_dict(_gun(beta=1.0, knots=(0.9, 0.5, 0.2)))
    line = ingest._profile_line("c", {"gun": g, "shift_m": [0.0, 0.0, 0.0], "flow_factor": 1.0,
                                      "iou_before": 0.8, "iou_after": 0.9,
                                      "residual_before": 0.1, "residual_after": 0.02})
    assert "radial profile 0.90/0.50/0.20" in line and "beta" not in line
