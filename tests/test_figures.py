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


# --------------------------------------------------------------------------- Fig. 11, 12
def _axes_are_labelled(fig) -> None:
    assert fig._suptitle is not None and fig._suptitle.get_text()
    for ax in fig.axes:
        if ax.get_label() == "<colorbar>":
            assert ax.get_ylabel() or ax.get_xlabel()
            continue
        assert ax.get_title(), "every panel has a title"
        assert ax.get_xlabel() and ax.get_ylabel(), f"unlabelled axes in {ax.get_title()}"
        for label in (ax.get_xlabel(), ax.get_ylabel()):
            assert "(" in label, f"{label!r} names no unit"


@pytest.fixture(scope="module")
def trained(small_capture):
    """Two small captures, their dataset and a quickly trained linear model."""
    from spcp.ingest.capture import load_capture
    from spcp.ingest.dataset import build_dataset
    from spcp.ingest.palette import load_palette
    from spcp.models.train import train_model

    a = load_capture(small_capture(id="spot", kind="point", paint="red", n_points=2500))
    b = load_capture(small_capture(id="line", kind="line", paint="blue", n_points=2500, seed=1,
                                   base_rgb=(0.2, 0.6, 0.2)))
    df, norm = build_dataset([a, b], seed=0)
    model, _ = train_model("rf", df, norm, load_palette(), seed=0, n_estimators=20)
    return a, b, df, model


def test_section_bins_select_the_band():
    from spcp.figures.cross_section import Section, bin_mean, section_bins

    pts = _plate(n_side=41)                                  # 1.5 mm grid, x, y in +-30 mm
    sec = Section((-0.03, 0.0), (0.03, 0.0), width_m=0.004)
    idx, centres = section_bins(pts, sec, bin_m=0.003)
    inside = idx >= 0
    assert np.all(np.abs(pts[inside, 1]) <= 0.002 + 1e-12)
    assert np.all(np.abs(pts[~inside, 1]) > 0.002 - 1e-12)
    assert len(centres) == 20 and centres[0] == pytest.approx(0.0015)
    # the mean of x in each bin sits in the bin
    mx = bin_mean(pts[:, 0], idx, len(centres)) + 0.03
    assert np.all(np.abs(mx - centres) <= 0.0015 + 1e-12)


def test_linear_baseline_recovers_a_line():
    import pandas as pd

    from spcp.figures.cross_section import fit_linear, predict_linear

    t = np.linspace(0.5, 20, 200)
    df = pd.DataFrame({"capture": "c", "split": "train", "thickness_um": t,
                       "painted_r": 0.9 - 0.01 * t, "painted_g": 0.2 + 0.02 * t,
                       "painted_b": np.full_like(t, 0.4)})
    coef = fit_linear(df, ["c"])
    np.testing.assert_allclose(coef, [[0.9, 0.2, 0.4], [-0.01, 0.02, 0.0]], atol=1e-12)
    base = np.full((3, 3), 0.5)
    out = predict_linear(coef, base, np.array([0.0, 10.0, 1e4]))
    np.testing.assert_allclose(out[0], base[0])              # unpainted keeps its base
    np.testing.assert_allclose(out[1], [0.8, 0.4, 0.4])
    assert out.min() >= 0 and out.max() <= 1                 # clipped far out


def test_paper_linear_baseline_runs_from_the_base_to_the_thickest_color():
    import pandas as pd

    from spcp.figures.cross_section import predict_linear
    from spcp.figures.linear_baseline import interpolation_coef

    rng = np.random.default_rng(0)
    t = np.linspace(0.5, 40, 400)
    sat = 1 - np.exp(-t / 8)                                # a saturating, non-linear color
    base, mass = np.array([0.3, 0.6, 0.3]), np.array([0.7, 0.1, 0.1])
    painted = base + (mass - base) * sat[:, None]
    df = pd.DataFrame({"capture": "c", "split": np.where(np.arange(400) % 10 == 0, "test",
                                                         "train"), "thickness_um": t,
                       "base_r": base[0] + rng.normal(0, 0.004, 400), "base_g": base[1],
                       "base_b": base[2], "painted_r": painted[:, 0],
                       "painted_g": painted[:, 1], "painted_b": painted[:, 2]})
    coef = interpolation_coef(df, "c")
    np.testing.assert_allclose(coef[0], base, atol=2e-3)     # t = 0: the base color
    train = df[df["split"] == "train"]
    t_max = train["thickness_um"].max()
    top = train.nlargest(8, "thickness_um")[["painted_r", "painted_g", "painted_b"]].mean()
    out = predict_linear(coef, np.tile(base, (2, 1)), np.array([0.0, t_max]))
    np.testing.assert_allclose(out[0], base)
    np.testing.assert_allclose(out[1], top.to_numpy(), atol=2e-3)  # t_max: the thickest color
    # a straight line between them: half way at half the thickness
    mid = predict_linear(coef, base[None], np.array([t_max / 2]))[0]
    np.testing.assert_allclose(mid, (coef[0] + out[1]) / 2, atol=1e-9)


def test_fig11_panels_and_errors(trained, tmp_path):
    import matplotlib.pyplot as plt

    from spcp.figures import cross_section

    a, _, df, model = trained
    fig, info = cross_section.fig11(a, model, (df,))
    assert len([ax for ax in fig.axes if ax.get_label() != "<colorbar>"]) == 6
    _axes_are_labelled(fig)
    titles = [ax.get_title() for ax in fig.axes]
    assert any(t.startswith("(b)") for t in titles)
    # (b) has the simulated and the true (dashed) thickness
    b = next(ax for ax in fig.axes if ax.get_title().startswith("(b)"))
    assert {ln.get_linestyle() for ln in b.get_lines()} == {"-", "--"}
    assert 0 <= info["rmse_model"] < 0.5 and 0 <= info["rmse_linear"] < 0.5
    written = render.save(fig, tmp_path / "fig11")
    assert [p.suffix for p in written] == [".png", ".svg"]
    assert all(p.stat().st_size for p in written)
    plt.close(fig)
    # same inputs, same numbers
    _, again = cross_section.fig11(a, model, (df,))
    assert again == info
    plt.close("all")


def test_fig11_section_outside_the_cloud_is_input_error(trained):
    from spcp._plumbing.errors import InputError
    from spcp.figures import cross_section

    a, _, df, model = trained
    far = cross_section.Section((1.0, 1.0), (1.1, 1.0), 0.004)
    with pytest.raises(InputError, match="no point"):
        cross_section.fig11(a, model, (df,), section=far)


def test_fig12_rows_and_shared_error_scale(trained):
    import matplotlib.pyplot as plt

    from spcp.figures import predicted_vs_actual

    a, b, df, model = trained
    fig, info = predicted_vs_actual.fig12([a, b], model, dataset_attrs=df.attrs["spcp"])
    _axes_are_labelled(fig)
    panels = [ax for ax in fig.axes if ax.get_label() != "<colorbar>"]
    assert len(panels) == 8
    images = [ax.get_images()[0] for ax in panels[3::4]]
    assert len({im.get_clim() for im in images}) == 1          # one error scale for all rows
    assert [r["capture"] for r in info["rows"]] == ["spot", "line"]
    for r in info["rows"]:
        assert r["n"] > 0 and 0 <= r["rmse"] < 0.5 and r["de2000"] >= 0
        assert r["rows"] == "unknown"                  # no dataset given: it says so
    assert "not known" in fig._suptitle.get_text()
    plt.close(fig)


def test_fig12_says_which_rows_and_scores_the_test_rows(trained):
    import matplotlib.pyplot as plt

    from spcp.figures import predicted_vs_actual
    from spcp.figures.predicted_vs_actual import post_splits, surface
    from spcp.models.metrics import color_metrics

    a, b, df, model = trained
    fig, info = predicted_vs_actual.fig12([a, b], model, dataset=df)
    for cap, r in zip((a, b), info["rows"]):
        splits = post_splits(cap, df)
        rows = df[df["capture"] == cap.meta.id]
        assert (splits != "").sum() == len(rows)                 # every row found, once
        assert sorted(splits[splits != ""]) == sorted(rows["split"])
        s = surface(cap, model, dataset_attrs=df.attrs["spcp"])
        test = (s.thickness_um > 0) & (splits == "test")
        ref = color_metrics(s.predicted_rgb[test], cap.post.colors[test])
        assert r["rows"] == "test" and r["test"] == pytest.approx(ref)
        assert r["train_share"] == pytest.approx((rows["split"] == "train").mean())
    errors = [ax.get_title() for ax in fig.axes if ax.get_title().startswith("CIEDE2000")]
    assert len(errors) == 2 and all("test rows" in t and "trained on" in t for t in errors)
    assert "test rows did not" in fig._suptitle.get_text()
    plt.close(fig)
    # a capture the dataset does not hold is a held-out capture, and the figure says so
    fig, info = predicted_vs_actual.fig12([a], model, dataset=df[df["capture"] != "spot"])
    assert info["rows"][0]["rows"] == "held-out" and info["rows"][0]["test"] is None
    assert "held-out" in fig._suptitle.get_text()
    plt.close(fig)


def test_post_splits_refuses_rows_of_another_cloud(trained):
    from spcp._plumbing.errors import InputError
    from spcp.figures.predicted_vs_actual import post_splits

    a, _, df, _ = trained
    moved = df.copy()
    moved.loc[moved["capture"] == "spot", "x"] += 1e-3
    with pytest.raises(InputError, match="not points of its post cloud"):
        post_splits(a, moved)


# --------------------------------------------------------------------------- Figs. 14-15
@pytest.fixture(scope="module")
def lure_trained(tmp_path_factory):
    """A small booth lure capture and an SPCP-ANN trained two epochs on it."""
    from spcp.booth import write_group
    from spcp.ingest.capture import load_capture
    from spcp.ingest.dataset import build_dataset
    from spcp.ingest.palette import load_palette
    from spcp.models.train import train_model

    folder = write_group("lure", tmp_path_factory.mktemp("lure"), seed=0, points=900)[0]
    cap = load_capture(folder)
    df, norm = build_dataset([cap], seed=0, calibrate=True)   # the figures must follow it
    model, _ = train_model("spcp-ann", df, norm, load_palette(), epochs=2, seed=0)
    return cap, df, model


def test_fig14_panels(lure_trained):
    import matplotlib.pyplot as plt

    from spcp.figures import lure

    cap, df, model = lure_trained
    fig, info = lure.fig14(cap, model, dataset_attrs=df.attrs["spcp"])
    _axes_are_labelled(fig)
    titles = [ax.get_title() for ax in fig.axes if ax.get_label() != "<colorbar>"]
    assert [t[:3] for t in titles] == ["(a)", "(b)", "(c)", "(d)", "(e)", "(f)"]
    f = next(ax for ax in fig.axes if ax.get_title().startswith("(f)"))
    assert len(f.get_lines()[0].get_xdata()) == 2                 # two epochs of history
    assert 0 < info["painted_points"] <= info["points"] == len(cap.post)
    assert info["thickness_max_um"] > 0
    plt.close(fig)


def test_fig15_metrics_match_the_metrics_module(lure_trained):
    import matplotlib.pyplot as plt

    from spcp.figures import lure
    from spcp.figures.predicted_vs_actual import post_splits, surface
    from spcp.models.metrics import color_metrics

    cap, df, model = lure_trained
    fig, info = lure.fig15(cap, model, dataset=df)
    _axes_are_labelled(fig)
    s = surface(cap, model, dataset_attrs=df.attrs["spcp"])
    wet = s.thickness_um > 0
    ref = color_metrics(s.predicted_rgb[wet], cap.post.colors[wet])
    assert info["rmse"] == pytest.approx(ref["rmse"]) and info["n"] == ref["n"]
    # the numbers say which rows: the test rows (never trained on), beside all painted points
    test = wet & (post_splits(cap, df) == "test")
    assert info["rows"] == "test"
    assert info["test"] == pytest.approx(color_metrics(s.predicted_rgb[test],
                                                       cap.post.colors[test]))
    d = next(ax for ax in fig.axes if ax.get_title().startswith("(d)"))
    assert f"the {int(test.sum())} test rows" in d.get_title()
    assert sum(len(c.get_offsets()) for c in d.collections) == 3 * int(test.sum())
    assert "test rows did not" in fig._suptitle.get_text()
    # the painted points are the dataset's rows: same calibrated gun and path (Eq. 7-9)
    assert info["n"] == len(df)
    np.testing.assert_allclose(s.thickness_um[wet], df["thickness_um"].to_numpy())
    plt.close(fig)


def test_section_through_turns_and_shifts():
    from spcp.figures.cross_section import section_through

    s = section_through((0.01, 0.02, 0.3), angle_deg=90, length_m=0.1, width_m=0.004,
                        offset_m=0.005)
    np.testing.assert_allclose(s.start_m, (0.005, -0.03), atol=1e-15)
    np.testing.assert_allclose(s.end_m, (0.005, 0.07), atol=1e-15)
    assert s.length_m == pytest.approx(0.1) and s.width_m == 0.004


def test_color_vs_thickness_draws_every_model_beside_the_booth(tmp_path):
    """Fig. 11-style curves (issue 20): a line per model and the booth's truth, which starts
    at the base coat's color and ends near the paint's masstone."""
    import matplotlib

    matplotlib.use("Agg")
    from factories import linear_model

    from spcp.booth import spectra
    from spcp.figures.thickness_curves import booth_curve, color_vs_thickness

    green = spectra.reflectance_to_srgb(spectra.base_coat("green"))
    c = booth_curve("green", "red", np.array([0.0, 1e4]))
    np.testing.assert_allclose(c[0], green, atol=1e-9)
    np.testing.assert_allclose(c[1], spectra.reflectance_to_srgb(spectra.paint_masstone("red")),
                               atol=2e-3)
    fig = color_vs_thickness({"linear": linear_model()}, green, "red", base_coat="green")
    assert len(fig.axes) == 6
    assert all(len(ax.lines) == 2 for ax in fig.axes)
