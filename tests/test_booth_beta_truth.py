"""The booth's true gun as a plain elliptical beta cone (SprayPattern.profile_beta, no distance
loss): the truth a recovery test can expect the core's EllipticBetaGun to reproduce."""
from __future__ import annotations

import math
from dataclasses import replace

import numpy as np
import pytest

from spcp.booth import deposition as dep
from spcp.booth import protocols, workpieces
from spcp.physics.deposition import thickness_um
from spcp.physics.guns import EllipticBetaGun
from spcp.physics.trajectory import Trajectory, discretize


def matching_gun(pattern: dep.SprayPattern) -> EllipticBetaGun:
    h = pattern.h_ref_m
    assert pattern.profile_beta is not None
    return EllipticBetaGun(rate_um_s=pattern.rate_um_s, radius_m=pattern.tan_major * h,
                           radius_minor_m=pattern.tan_minor * h, roll_deg=pattern.roll_deg,
                           height_m=h, beta=pattern.profile_beta)


def curved_cloud(n, rng):
    """A tilted, curved sheet around z = 0.16 with analytic normals toward the gun (-z)."""
    x, y = rng.uniform(-0.14, 0.14, n), rng.uniform(-0.12, 0.12, n)
    z = 0.16 + 0.25 * y + 0.03 * np.cos(8 * x)
    nrm = np.c_[-0.24 * np.sin(8 * x), 0.25 * np.ones(n), -np.ones(n)]
    nrm /= np.linalg.norm(nrm, axis=1, keepdims=True)
    return np.c_[x, y, z], nrm


def tilted_path():
    """Two passes with tilted, turning spray axes."""
    t = [0.0, 1.0, 1.5, 2.5]
    pos = [[-0.1, -0.04, 0.0], [0.1, -0.04, 0.01], [-0.12, 0.05, 0.0], [0.08, 0.05, 0.0]]
    axis = [[0.2, -0.1, 1.0], [-0.2, 0.1, 1.0], [0.05, 0.3, 1.0], [0.1, -0.2, 1.0]]
    return Trajectory.from_axis(t, pos, axis, [1, 0, 1, 0])


def test_default_pattern_keeps_the_three_gaussian_profile():
    pattern = dep.SprayPattern()
    assert pattern.profile_beta is None and pattern.loss_length_m == 0.40
    rho2 = np.linspace(0, 1.2, 13)
    want = sum(w * np.exp(-rho2 / (2 * s * s)) for w, s in zip(pattern.weights,
                                                                pattern.sigmas))
    np.testing.assert_array_equal(pattern.profile(rho2), want * np.clip(1 - rho2, 0, None) ** 2)
    beta = replace(pattern, profile_beta=3.0).profile(rho2)
    np.testing.assert_allclose(beta, np.clip(1 - rho2, 0, None) ** 2, rtol=1e-15)


@pytest.mark.parametrize("beta, roll", [(2.0, 25.0), (3.0, -60.0)])
def test_beta_truth_equals_the_elliptic_beta_gun(beta, roll):
    pattern = replace(dep.SprayPattern(), profile_beta=beta, roll_deg=roll,
                      loss_length_m=math.inf)
    spray = dep.Spraying("red", tilted_path(), pattern)       # no flow, position, tilt error
    rng = np.random.default_rng(1)
    pts, nrm = curved_cloud(3000, rng)
    gun = matching_gun(pattern)
    step = 1e-3
    truth = dep.true_thickness_um(spray, pts, nrm, step_m=step)
    sim = thickness_um(gun, pts, nrm, discretize(spray.trajectory, step))
    assert truth.max() > 10 and (truth == 0).any() and (truth > 0).mean() > 0.3
    # Same step: the same sums, to rounding.
    np.testing.assert_allclose(sim, truth, rtol=1e-9, atol=1e-12 * truth.max())
    # Each at its default step (booth 0.5 mm, simulator 1 mm): within 1 % where painted.
    fine = dep.true_thickness_um(spray, pts, nrm)
    painted = fine > 0.05 * fine.max()
    np.testing.assert_allclose(sim[painted], fine[painted], rtol=1e-2)


def test_realized_beta_truth_on_a_booth_plate_matches_the_gun():
    # A booth raster over a booth plate, with the errors drawn and then removed (ideal).
    work = workpieces.plate(size_m=0.16)
    pattern = replace(dep.SprayPattern(), profile_beta=2.0, loss_length_m=math.inf)
    spray = dep.ideal(dep.realize("red", protocols.crossed_lines(work, 0.16),
                                  np.random.default_rng(4), pattern))
    rng = np.random.default_rng(5)
    pts = work.center_m + rng.uniform(-0.08, 0.08, (1500, 2)) @ work.axes[:, :2].T
    nrm = np.broadcast_to(work.axes[:, 2], pts.shape)
    truth = dep.true_thickness_um(spray, pts, nrm, step_m=1e-3)
    sim = thickness_um(matching_gun(pattern), pts, nrm, discretize(spray.trajectory, 1e-3))
    assert truth.max() > 10
    np.testing.assert_allclose(sim, truth, rtol=1e-9, atol=1e-12 * truth.max())
