"""spcp.ingest.profile with each capture's footprint scaled by its own factor (``size``, the
dataset's ``profile-size``): booth dwells whose sprayings differ in footprint size, the
factors recovered, their geometric mean pinned, the pooled gun the shared shape."""
from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest

from spcp.ingest.profile import SIZE_BOUND, fit_profiles
from spcp.physics.guns import EllipticBetaGun
from test_profile import SPOTS, _booth_spots, _relative

TAN, BETA, ROLL = (0.29, 0.22), 2.6, 25.0
#: each spraying's footprint scale (its geometric mean is 1)
SCALES = {"s-1": 0.93, "s-2": 1.0, "s-3": 1.0 / 0.93}


@pytest.fixture(scope="module")
def sized_spots(tmp_path_factory):
    """Booth dwells of one elliptical beta cone whose footprint is, per spraying, SCALES
    times its size (as a gun's tilt or height error leaves it), simulated by
    spcp.physics.deposition on the true surface; capture.json records the booth's gun."""
    from spcp.physics.deposition import thickness_um
    from spcp.physics.trajectory import discretize

    def film(st, traj, flow, offset, surface, normals):
        h = st.height_cm / 100.0
        k = SCALES[st.id]
        gun = EllipticBetaGun(45.0 * flow, k * TAN[0] * h, k * TAN[1] * h, ROLL, h, BETA)
        s = discretize(traj)
        return thickness_um(gun, surface, normals,
                            dataclasses.replace(s, position_m=s.position_m + offset))

    return _booth_spots(tmp_path_factory.mktemp("booth-sized"), film)


def _radius(fit) -> float:
    return math.sqrt(fit.gun.radius_m * fit.gun.radius_minor_m)


@pytest.mark.slow
def test_each_sprayings_footprint_size_is_recovered(sized_spots):
    fits = fit_profiles(sized_spots, size=True)
    plain = fit_profiles(sized_spots)
    radii = {c: _radius(f) for c, f in fits.items()}
    geo = math.exp(np.mean([math.log(r) for r in radii.values()]))
    flows = _relative({k: v[0] for k, v in SPOTS.items()})
    for cid, k in SCALES.items():
        f = fits[cid]
        # the capture's own scale, within 2 % (the check can fail: 7 % off is outside it)
        assert radii[cid] / geo == pytest.approx(k, rel=0.02), (cid, radii[cid] / geo)
        # the pooled gun is the shared shape, at the geometric mean of the sizes
        pooled = math.sqrt(f.pooled_gun.radius_m * f.pooled_gun.radius_minor_m)
        assert pooled == pytest.approx(geo, rel=1e-6)
        assert f.gun.roll_deg == pytest.approx(f.pooled_gun.roll_deg)
        assert 1.0 / SIZE_BOUND - 1e-9 <= radii[cid] / pooled <= SIZE_BOUND + 1e-9
        # the flows are the true relative flows within 10 % (the film's axis rate; flow and
        # size trade a little; without the sizes a capture's flow takes up its footprint's
        # size instead, to its bound)
        assert f.flow_factor == pytest.approx(flows[cid], rel=0.1), (cid, f.flow_factor)
    # without it every capture has the one footprint, and the colors fit worse
    assert len({round(_radius(f), 12) for f in plain.values()}) == 1
    worse = np.mean([plain[c].residual_after for c in SPOTS])
    better = np.mean([fits[c].residual_after for c in SPOTS])
    assert better < worse, (better, worse)


def test_profile_size_is_a_calibrate_mode_of_the_dataset():
    from spcp.ingest.dataset import CALIBRATE_MODES, PROFILE_MODES, calibrate_mode

    assert calibrate_mode("profile-size") == "profile-size"
    assert "profile-size" in CALIBRATE_MODES and "profile-size" in PROFILE_MODES
