"""Notebook 03's interactive section: lines at its defaults and at every angle on a sparse
booth capture (fast mode's 500 points), gaps only where the band holds no point."""
from __future__ import annotations

import numpy as np
import pytest


@pytest.fixture(scope="module")
def sparse_surface(tmp_path_factory):
    from spcp.booth import write_group
    from spcp.experiments.reference import reference_model
    from spcp.figures.predicted_vs_actual import surface

    folder = write_group("A", tmp_path_factory.mktemp("booth"), points=500, only=["1-9"])[0]
    return surface(folder, reference_model())


def _segments(y: np.ndarray) -> int:
    """Line pieces matplotlib draws between neighbouring finite bins."""
    ok = np.isfinite(y)
    return int((ok[1:] & ok[:-1]).sum())


@pytest.mark.parametrize("angle_deg", [0.0, 15.0, 30.0, 45.0, 60.0, 90.0, -45.0])
def test_section_draws_lines_at_every_angle(sparse_surface, angle_deg: float) -> None:
    from spcp.figures import cross_section as xs

    s = sparse_surface
    pts = s.capture.post.points_m
    sec = xs.section_through(xs.spot_center_m(pts, s.thickness_um), angle_deg=angle_deg,
                             length_m=float(np.ptp(pts[:, 0])), width_m=0.006)   # 03's defaults
    prof = xs.profile(s, sec, np.array([[0.5, 0.5, 0.5], [0.0, 0.0, 0.0]]))
    filled = prof.count > 0
    # bins outside the plate are empty at any width; inside it most hold points
    on_plate = np.flatnonzero(filled)
    span = slice(on_plate.min(), on_plate.max() + 1)
    assert filled[span].mean() > 0.7, prof.count
    assert _segments(prof.actual_rgb[:, 0]) >= 0.6 * (span.stop - span.start), prof.count
    for curve in (prof.actual_rgb, prof.predicted_rgb, prof.linear_rgb):
        assert np.isnan(curve[~filled]).all() and np.isfinite(curve[filled]).all()


def test_default_bin_is_half_the_band_on_a_dense_cloud() -> None:
    from spcp.figures.cross_section import default_bin_m

    g = np.stack(np.meshgrid(np.arange(100), np.arange(100)), -1).reshape(-1, 2) * 1e-3
    pts = np.c_[g, np.full(len(g), 0.3)]                      # 1 mm grid
    assert default_bin_m(pts, 0.006) == pytest.approx(0.003)
    sparse = pts[(np.round(g * 1e3) % 4 == 0).all(axis=1)]     # 4 mm grid
    assert default_bin_m(sparse, 0.006) == pytest.approx(2 * 0.004 ** 2 / 0.006)
