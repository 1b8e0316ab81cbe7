"""The paper's figures (11, 12, 14, 15) and the renderer they share."""
from __future__ import annotations

import matplotlib

matplotlib.use("Agg")
import numpy as np
import pytest

from spcp.figures import render


def _plate(n_side: int = 60, z_m: float = 0.3):
    g = np.linspace(-0.03, 0.03, n_side)
    x, y = np.meshgrid(g, g)
    pts = np.c_[x.ravel(), y.ravel(), np.full(x.size, z_m)]
    return pts


def test_render_camera_view_keeps_layout_and_values():
    pts = _plate()
    vals = pts[:, 0] * 10 + 0.5                     # a ramp along camera x
    view = render.fit_view(pts)
    img = render.render(view, pts, vals)
    assert img.shape == view.shape
    inner = img[3:-3, 3:-3]
    assert not np.isnan(inner).any()
    # columns follow camera x, rows camera y: the ramp grows left to right, not top to bottom
    assert np.all(np.diff(np.nanmean(inner, axis=0)) >= 0)
    assert np.ptp(np.nanmean(inner, axis=1)) < 1e-9
    assert np.nanmin(img) >= vals.min() and np.nanmax(img) <= vals.max()


def test_render_zbuffer_keeps_the_nearest_point():
    front = _plate(z_m=0.30)
    back = _plate(z_m=0.35)
    pts = np.r_[back, front]                       # back first: order must not matter
    vals = np.r_[np.zeros(len(back)), np.ones(len(front))]
    view = render.fit_view(pts)
    img = render.render(view, pts, vals)
    assert np.nanmin(img) == 1.0
    img2 = render.render(view, pts[::-1], vals[::-1])
    np.testing.assert_array_equal(img, img2)


def test_render_rgb_and_shared_grid():
    pts = _plate()
    rng = np.random.default_rng(0)
    colors = rng.uniform(size=(len(pts), 3))
    sub = pts[::2]
    view = render.fit_view(pts, sub)
    a = render.render(view, pts, colors)
    b = render.render(view, sub, colors[::2])
    assert a.shape == b.shape == view.shape + (3,)
    assert np.nanmax(a) <= 1 and np.nanmin(a) >= 0


def test_orbit_axes_are_orthonormal_and_default_is_camera():
    r, d, f = render.orbit_axes(0, 0)
    np.testing.assert_allclose(np.stack([r, d, f]), np.eye(3), atol=1e-12)
    r, d, f = render.orbit_axes(35, 25)
    m = np.stack([r, d, f], axis=1)
    np.testing.assert_allclose(m.T @ m, np.eye(3), atol=1e-12)
    assert np.linalg.det(m) == pytest.approx(1.0)
    assert f[1] > 0                                  # elevation > 0 looks down (+y)


def test_show_labels_axes_in_mm():
    import matplotlib.pyplot as plt
    pts = _plate()
    view = render.fit_view(pts)
    fig, ax = plt.subplots()
    im = render.show(ax, view, render.render(view, pts, pts[:, 1] * 1e3), title="ramp",
                     cmap="viridis")
    fig.colorbar(im, ax=ax, label="y (mm)")
    assert ax.get_xlabel() == "camera x (mm)" and ax.get_ylabel() == "camera y (mm)"
    assert ax.get_title() == "ramp"
    left, right, bottom, top = view.extent_mm()
    assert left < -29 and right > 29 and bottom > top
    plt.close(fig)
