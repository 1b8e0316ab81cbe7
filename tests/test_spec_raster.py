"""The constrained search's start built from a film-thickness spec (spcp.planning.spec_raster):
a coating raster over the spec's region, from the region and the film gun alone, its film in
the band, and the plan that searches from it feasible."""
from __future__ import annotations

import numpy as np
import pytest
from factories import OPT_BOUNDS, OPT_K, km_model, opt_gun

from spcp._plumbing.errors import InputError
from spcp.ingest.clouds import Cloud
from spcp.physics.deposition import thickness_um
from spcp.physics.trajectory import discretize
from spcp.planning.case import Part, PathOptions
from spcp.planning.plan import PlanOptions, plan
from spcp.planning.prediction import predict_colors
from spcp.planning.search import SPEC_LAYOUT
from spcp.planning.spec import FilmSpec, region_mask
from spcp.planning.spec_raster import (OVERRUN_SHARES, coat_raster, footprint_radius_m,
                                       spec_band, spec_start)


def _plate(step_m: float = 0.002):
    """A flat 10 x 7 cm plate 0.3 m in front of the camera, normals toward it; a 5 x 2.4 cm
    coat area off its centre, long along y (the cross axis of the plate)."""
    gx, gy = np.meshgrid(np.arange(-0.05, 0.05 + 1e-9, step_m),
                         np.arange(-0.035, 0.035 + 1e-9, step_m), indexing="ij")
    pts = np.c_[gx.ravel(), gy.ravel(), np.full(gx.size, 0.3)]
    nrm = np.tile([0.0, 0.0, -1.0], (len(pts), 1))
    area = pts[(np.abs(pts[:, 0] - 0.01) <= 0.012) & (np.abs(pts[:, 1] + 0.004) <= 0.025)]
    return pts, nrm, area


def test_spec_start_is_a_raster_over_the_region_with_its_film_in_the_band():
    pts, nrm, area = _plate()
    spec = FilmSpec(10, 30, area, margin=0.2, margin_max=0.15)
    mask = region_mask(spec, pts, np.ones_like(pts), None)
    gun = opt_gun()
    st = spec_start(pts, nrm, mask, spec.plan_band_um, gun, OPT_BOUNDS)
    lo, hi = spec.plan_band_um
    # its reported share in the band is the film the film gun lays along it
    film = thickness_um(gun, pts, nrm, discretize(st.trajectory, 5e-4))
    in_band = np.mean((film[mask] >= lo) & (film[mask] <= hi))
    assert in_band == pytest.approx(st.in_band, abs=0.02)
    assert in_band >= 0.95
    assert st.designs > 10 and np.isnan(st.color_error)
    assert OPT_BOUNDS.height_m[0] <= st.height_m <= OPT_BOUNDS.height_m[1]
    assert OPT_BOUNDS.speed_m_s[0] <= st.speed_m_s <= OPT_BOUNDS.speed_m_s[1]
    traj = st.trajectory
    pos, on = traj.position_m, traj.on
    seg = np.diff(pos, axis=0)
    # the rows run along the region's long axis (y here), the turns between them are off
    along = seg[on[:-1]]
    assert np.all(np.abs(along[:, 0]) < 1e-9) and np.all(np.abs(along[:, 1]) > 0)
    assert (~on[:-1]).sum() == st.rows - 1
    rows_x = np.unique(np.round(pos[:, 0], 6))
    assert len(rows_x) == st.rows
    # the outer rows at the region's edge (less the inset), the rows just past its ends
    area = pts[mask]  # the part's points the spec covers
    assert rows_x.min() == pytest.approx(area[:, 0].min() + st.inset_m, abs=1e-6)
    assert rows_x.max() == pytest.approx(area[:, 0].max() - st.inset_m, abs=1e-6)
    r = footprint_radius_m(gun, st.height_m)
    assert pos[:, 1].max() <= area[:, 1].max() + max(OVERRUN_SHARES) * r + 1e-6
    assert pos[:, 1].min() >= area[:, 1].min() - max(OVERRUN_SHARES) * r - 1e-6
    assert pos[:, 1].max() > area[:, 1].max()  # past the region's end
    # the nozzle at the standoff above the plate, spraying straight at it
    np.testing.assert_allclose(pos[:, 2], 0.3 - st.height_m, atol=1e-9)
    np.testing.assert_allclose(traj.direction(), np.tile([0, 0, 1.0], (len(pos), 1)),
                               atol=1e-9)
    # little paint lands off the region: far less than on it
    assert st.outside_um < 0.2 * float(np.median(film[mask]))


def test_coat_raster_and_band_reject_what_they_cannot_use():
    pts, nrm, _ = _plate()
    with pytest.raises(InputError):
        coat_raster(pts, nrm, np.zeros(len(pts), dtype=bool), height_m=0.1, rows=2,
                    inset_m=0.0, overrun_m=0.0, speed_m_s=0.1)
    with pytest.raises(InputError):
        coat_raster(pts, nrm, np.ones(len(pts), dtype=bool), height_m=0.1, rows=0,
                    inset_m=0.0, overrun_m=0.0, speed_m_s=0.1)
    a, b = FilmSpec(10, 30), FilmSpec(20, 50)
    assert spec_band([a, b]) == (20.0, 30.0)  # the overlap
    assert spec_band([FilmSpec(1, 5), b]) == (1.0, 5.0)  # none: the first spec's band


def test_a_plan_with_a_spec_searches_from_the_spec_start_and_meets_the_spec():
    pts, nrm, area = _plate(0.0025)
    base = np.tile([0.85, 0.82, 0.75], (len(pts), 1))
    model = km_model()
    spec = FilmSpec(10, 30, area, margin=0.2, margin_max=0.15)
    mask = region_mask(spec, pts, base, None)
    target = predict_colors(model, base, np.where(mask, 20.0, 0.0), "green")
    opts = PlanOptions(bounds=OPT_BOUNDS, path=PathOptions(n_control=OPT_K, spacing_m=0.012),
                       layouts=("raster",), pop_size=12, n_gen=4, refine_iter=5,
                       specs=(spec,))
    part = Part(pts, nrm, base)
    found = plan(model, part, Cloud(pts, np.clip(target, 0, 1)), ["green"], opt_gun(), opts)
    assert set(found.info.layouts) == {"raster", SPEC_LAYOUT}
    assert found.result.cv_chosen == 0.0
    rep = found.spec_reports()[0]
    assert rep.in_spec == 1.0
    # the spec start reaches better color than the whole-plate raster in the same search
    trials = found.info.layouts
    assert trials[SPEC_LAYOUT].cv == 0.0
    assert found.info.layout == SPEC_LAYOUT
    assert trials[SPEC_LAYOUT].predicted_f1 < trials["raster"].predicted_f1 or \
        trials["raster"].cv > 0
    # without the spec start the layouts are the named ones only
    bare = plan(model, part, Cloud(pts, np.clip(target, 0, 1)), ["green"], opt_gun(),
                PlanOptions(**{**opts.__dict__, "spec_start": False}))
    assert set(bare.info.layouts) == {"raster"}
