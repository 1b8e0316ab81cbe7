"""Fig. 11: the color across a spray spot, actual vs. SPCP-ANN vs. linear in thickness.

Along a line through a sprayed capture (a band of points of chosen width, averaged in bins):
(a) the actual painted RGB, (b) the simulated film thickness (Eq. 5-6; the booth's true
thickness dashed where ``truth.npz`` has it), (c) the model's predicted RGB, (d) RGB linear in
the simulated thickness, (e) the painted surface with the section drawn on it, and (f) the three
colors as strips.

The linear baseline (d) is read from the paper's "linear interpolation with the thickness as
the independent variable, the RGB the dependent variable respectively", one way everywhere
(this figure, ``spcp reproduce`` and notebook 03): per capture, a straight line in simulated
thickness from the base color at t = 0 to the color at the capture's largest thickness, from
its *training* rows only (:func:`spcp.figures.linear_baseline.interpolation_coef`). Points the
simulation leaves unpainted (thickness 0) keep their base color in both predictions. Where the simulated thickness changes at another rate than the real one
(the booth's deposition differs from the nominal gun on purpose), (d) puts the color gradient in
the wrong place; the model learns the mapping from simulated thickness to color from the data.
"""
from __future__ import annotations

import os
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import pandas as pd

from spcp._plumbing.errors import InputError
from spcp.figures import render
from spcp.figures.linear_baseline import interpolation_coef
from spcp.figures.predicted_vs_actual import Surface, surface
from spcp.ingest.capture import Capture, load_capture
from spcp.ingest.dataset import read_dataset
from spcp.models.metrics import rmse

CHANNELS = ("r", "g", "b")
_LINE = {"r": "tab:red", "g": "tab:green", "b": "tab:blue"}


@dataclass(frozen=True)
class Section:
    """A band across a capture, in the camera's x-y plane (the default render view).

    Attributes:
        start_m, end_m: (x, y) ends of the centre line, m, camera frame.
        width_m: width of the band of points averaged, m.
    """

    start_m: tuple[float, float]
    end_m: tuple[float, float]
    width_m: float

    @property
    def length_m(self) -> float:
        return float(np.hypot(self.end_m[0] - self.start_m[0], self.end_m[1] - self.start_m[1]))


def default_section(points_m: np.ndarray, thickness_um: np.ndarray,
                    width_m: float | None = None) -> Section:
    """A line along camera x through the thickness-weighted centre of the spot, edge to edge.

    Args:
        points_m: (N, 3) post points, m.
        thickness_um: (N,) simulated thickness, um (> 0 somewhere).
        width_m: band width, m; None: 4 x the point spacing (bins of half of it then hold a
            few points each).
    """
    centre = spot_center_m(points_m, thickness_um)
    if width_m is None:
        width_m = 4.0 * render.point_spacing_m(points_m)
    x = points_m[:, 0]
    return Section((float(x.min()), float(centre[1])), (float(x.max()), float(centre[1])),
                   float(width_m))


def section_through(center_m, *, angle_deg: float = 0.0, length_m: float, width_m: float,
                    offset_m: float = 0.0) -> Section:
    """A section of a given length centred on a point, turned and shifted sideways.

    Args:
        center_m: (2,) or (3,) point the line passes through (before ``offset_m``), m; only
            camera x, y are used.
        angle_deg: direction of the line from camera +x toward camera +y, degrees.
        length_m: line length, m.
        width_m: band width, m.
        offset_m: shift of the whole line perpendicular to itself, m.
    """
    c = np.asarray(center_m, dtype=float)[:2]
    a = np.radians(angle_deg)
    d = np.array([np.cos(a), np.sin(a)])
    c = c + offset_m * np.array([-d[1], d[0]])
    s, e = c - 0.5 * length_m * d, c + 0.5 * length_m * d
    return Section((float(s[0]), float(s[1])), (float(e[0]), float(e[1])), float(width_m))


def spot_center_m(points_m: np.ndarray, thickness_um: np.ndarray) -> np.ndarray:
    """(2,) thickness-weighted centre (camera x, y) of the sprayed area, m."""
    w = np.clip(thickness_um, 0, None)
    return (np.asarray(points_m)[:, :2] * w[:, None]).sum(axis=0) / w.sum()


def section_bins(points_m: np.ndarray, section: Section, bin_m: float
                 ) -> tuple[np.ndarray, np.ndarray]:
    """Bin index of each point along the section (-1 outside the band).

    Returns:
        idx: (N,) int, bin of each point or -1; centres_m: (B,) distance along the line, m.
    """
    a = np.asarray(section.start_m, dtype=float)
    d = np.asarray(section.end_m, dtype=float) - a
    length = float(np.linalg.norm(d))
    if length <= 0 or section.width_m <= 0 or bin_m <= 0:
        raise InputError("section", "needs distinct start and end and a positive width")
    d /= length
    rel = np.asarray(points_m, dtype=float)[:, :2] - a
    s = rel @ d
    off = rel @ np.array([-d[1], d[0]])
    n_bins = max(1, int(np.ceil(length / bin_m)))
    idx = np.floor(s / length * n_bins).astype(np.int64)
    idx[(np.abs(off) > section.width_m / 2) | (s < 0) | (s > length)] = -1
    idx = np.minimum(idx, n_bins - 1)
    return idx, (np.arange(n_bins) + 0.5) * length / n_bins


def bin_mean(values: np.ndarray, idx: np.ndarray, n_bins: int) -> np.ndarray:
    """(B,) or (B, C) mean of per-point values in each bin; NaN for empty bins."""
    v = np.asarray(values, dtype=float)
    flat = v.reshape(len(v), -1)
    inside = idx >= 0
    count = np.bincount(idx[inside], minlength=n_bins).astype(float)
    sums = np.stack([np.bincount(idx[inside], weights=flat[inside, c], minlength=n_bins)
                     for c in range(flat.shape[1])], axis=1)
    with np.errstate(invalid="ignore", divide="ignore"):
        mean = sums / count[:, None]
    return mean[:, 0] if v.ndim == 1 else mean


def pair_ids(captures_dir: str | os.PathLike, capture_id: str) -> list[str]:
    """Ids of the captures of a booth folder (its ``index.csv``) with the same base and paint.

    Raises:
        InputError: no index.csv, or ``capture_id`` not in it.
    """
    path = Path(captures_dir) / "index.csv"
    try:
        index = pd.read_csv(path, dtype=str)
    except FileNotFoundError:
        raise InputError(path, "no such file (not a folder written by "
                               "spcp.booth.write_group)") from None
    row = index[index["id"] == capture_id]
    if row.empty:
        raise InputError(path, f"no capture '{capture_id}'")
    same = (index["base"] == row["base"].iloc[0]) & (index["paint"] == row["paint"].iloc[0])
    return list(index.loc[same, "id"])


def fit_linear(df: pd.DataFrame, capture_ids: list[str]) -> np.ndarray:
    """Per channel least squares ``c = a + b * thickness_um`` on training rows of the captures
    (a regression, not Fig. 11's baseline, which is
    :func:`spcp.figures.linear_baseline.interpolation_coef`).

    Returns:
        (2, 3) coefficients: row 0 intercepts a, row 1 slopes b (per um).
    Raises:
        InputError: fewer than two training rows among those captures.
    """
    rows = df[(df["split"] == "train") & df["capture"].isin(list(capture_ids))]
    if len(rows) < 2:
        raise InputError("dataset", f"no training rows of capture(s) {', '.join(capture_ids)} "
                                    "for the linear baseline")
    t = rows["thickness_um"].to_numpy(float)
    A = np.column_stack([np.ones_like(t), t])
    Y = rows[["painted_r", "painted_g", "painted_b"]].to_numpy(float)
    coef, *_ = np.linalg.lstsq(A, Y, rcond=None)
    return coef


def predict_linear(coef: np.ndarray, base_rgb: np.ndarray, thickness_um: np.ndarray
                   ) -> np.ndarray:
    """(N, 3) the linear baseline; base color where the film thickness is 0."""
    t = np.asarray(thickness_um, dtype=float)
    out = np.clip(coef[0] + t[:, None] * coef[1], 0.0, 1.0)
    return np.where((t > 0)[:, None], out, base_rgb)


@dataclass(frozen=True)
class Profile:
    """Fig. 11's curves: means over the band in bins along the section.

    Attributes:
        s_mm: (B,) distance along the section, mm.
        count: (B,) points per bin.
        actual_rgb, predicted_rgb, linear_rgb: (B, 3) in [0, 1].
        thickness_um: (B,) simulated; true_thickness_um: (B,) or None.
        rmse_model, rmse_linear: Eq. 24 of the binned curves against the actual one.
    """

    s_mm: np.ndarray
    count: np.ndarray
    actual_rgb: np.ndarray
    predicted_rgb: np.ndarray
    linear_rgb: np.ndarray
    thickness_um: np.ndarray
    true_thickness_um: np.ndarray | None
    rmse_model: float
    rmse_linear: float


def profile(surf: Surface, section: Section, coef: np.ndarray, *, bin_m: float | None = None
            ) -> Profile:
    """Average every per-point quantity of ``surf`` along ``section``.

    Args:
        surf: the capture's :class:`Surface`.
        section: the band.
        coef: the linear baseline (:func:`fit_linear`).
        bin_m: bin length along the line, m; None: :func:`default_bin_m`.
    """
    pts = surf.capture.post.points_m
    idx, centres = section_bins(pts, section, bin_m or default_bin_m(pts, section.width_m))
    if not (idx >= 0).any():
        raise InputError("section", "no point of the capture lies in the band")
    n = len(centres)
    lin = predict_linear(coef, surf.base_rgb, surf.thickness_um)
    actual = bin_mean(surf.capture.post.colors, idx, n)
    pred = bin_mean(surf.predicted_rgb, idx, n)
    linb = bin_mean(lin, idx, n)
    count = np.bincount(idx[idx >= 0], minlength=n)
    ok = count > 0
    true_t = (None if surf.true_thickness_um is None
              else bin_mean(surf.true_thickness_um, idx, n))
    return Profile(centres * 1e3, count, actual, pred, linb, bin_mean(surf.thickness_um, idx, n),
                   true_t, rmse(pred[ok], actual[ok]), rmse(linb[ok], actual[ok]))


def default_bin_m(points_m: np.ndarray, width_m: float) -> float:
    """Bin length along a section: half the band width, but long enough that a bin of the
    band holds about two points on average (a narrow band on a sparse cloud would otherwise
    leave most bins empty and the curves as scattered dots)."""
    spacing = render.point_spacing_m(points_m)
    return float(max(width_m / 2, 2.0 * spacing ** 2 / width_m))


def _curve(ax, s_mm: np.ndarray, y: np.ndarray, style: str = "-", **kw) -> None:
    """A binned curve: lines between neighbouring bins, a gap where a bin is empty (NaN), and
    a dot on each bin so that one standing alone still shows."""
    ax.plot(s_mm, y, style, marker="o", ms=2.5, **kw)


def _rgb_axes(ax, prof: Profile, rgb: np.ndarray, title: str, painted: np.ndarray) -> None:
    for c, ch in enumerate(CHANNELS):
        _curve(ax, prof.s_mm, rgb[:, c], color=_LINE[ch], label=ch.upper())
    _shade_painted(ax, prof.s_mm, painted)
    ax.set_ylim(-0.02, 1.02)
    ax.set_xlabel("distance along section (mm)")
    ax.set_ylabel("color (normalized RGB, 0-1)")
    ax.set_title(title)
    ax.legend(loc="best", fontsize="small")


def _shade_painted(ax, s_mm: np.ndarray, painted: np.ndarray) -> None:
    if painted.any() and len(s_mm) > 1:
        half = 0.5 * (s_mm[1] - s_mm[0])
        lo, hi = s_mm[painted].min() - half, s_mm[painted].max() + half
        ax.axvspan(lo, hi, color="0.85", zorder=0, label="simulated footprint")


def plot(surf: Surface, section: Section, prof: Profile):
    """Draw Fig. 11 (six panels) and return the matplotlib Figure."""
    import matplotlib.pyplot as plt

    cap = surf.capture
    painted = np.nan_to_num(prof.thickness_um) > 0
    fig, axes = plt.subplots(2, 3, figsize=(15, 8.5), constrained_layout=True)
    (a, b, c), (d, e, f) = axes
    _rgb_axes(a, prof, prof.actual_rgb, "(a) actual painted color", painted)
    _curve(b, prof.s_mm, prof.thickness_um, color="k", label="simulated (nominal gun, Eq. 5-6)")
    if prof.true_thickness_um is not None:
        _curve(b, prof.s_mm, prof.true_thickness_um, "--", color="0.4",
               label="true (booth truth.npz)")
    b.set_xlabel("distance along section (mm)")
    b.set_ylabel("film thickness (µm)")
    b.set_title("(b) film thickness")
    b.legend(loc="best", fontsize="small")
    _rgb_axes(c, prof, prof.predicted_rgb,
              f"(c) model prediction, RMSE {prof.rmse_model:.4f}", painted)
    _rgb_axes(d, prof, prof.linear_rgb,
              f"(d) linear in thickness, RMSE {prof.rmse_linear:.4f}", painted)
    view = render.fit_view(cap.post.points_m)
    render.show(e, view, render.render(view, cap.post.points_m, cap.post.colors),
                title="(e) actual painted surface and section")
    _draw_band(e, section)
    strips = np.stack([prof.actual_rgb, prof.predicted_rgb, prof.linear_rgb])
    rgba = np.ones(strips.shape[:2] + (4,))
    rgba[..., :3] = np.clip(np.nan_to_num(strips), 0, 1)
    rgba[..., 3] = ~np.isnan(strips[..., 0])
    half = 0.5 * (prof.s_mm[1] - prof.s_mm[0]) if len(prof.s_mm) > 1 else 0.5
    f.imshow(rgba, aspect="auto", interpolation="nearest",
             extent=(prof.s_mm[0] - half, prof.s_mm[-1] + half, 2.5, -0.5))
    f.set_yticks([0, 1, 2], ["actual", "model", "linear"])
    f.set_xlabel("distance along section (mm)")
    f.set_ylabel("color source (categorical)")
    f.set_title("(f) the three colors along the section")
    fig.suptitle(f"Fig. 11: cross-section of capture {cap.meta.id} ({cap.meta.paint} paint on "
                 f"{cap.meta.base} base), band {section.width_m * 1e3:.1f} mm wide, "
                 f"{int((prof.count > 0).sum())} of {len(prof.count)} bins of "
                 f"{np.diff(prof.s_mm).mean() if len(prof.s_mm) > 1 else 0:.1f} mm hold points "
                 "(gaps: no point in the band)")
    return fig


def _draw_band(ax, section: Section) -> None:
    (x0, y0), (x1, y1) = np.asarray(section.start_m) * 1e3, np.asarray(section.end_m) * 1e3
    ax.plot([x0, x1], [y0, y1], color="k", lw=1.2)
    d = np.array([x1 - x0, y1 - y0])
    n = np.array([-d[1], d[0]]) / max(np.linalg.norm(d), 1e-12) * section.width_m * 1e3 / 2
    for sgn in (-1, 1):
        ax.plot([x0 + sgn * n[0], x1 + sgn * n[0]], [y0 + sgn * n[1], y1 + sgn * n[1]],
                color="k", lw=0.6, ls=":")
    ax.annotate("start", (x0, y0), textcoords="offset points", xytext=(2, 4), fontsize="small")


def fig11(capture: Capture | str | os.PathLike, model, dataset, *,
          section: Section | None = None, pair_ids: list[str] | None = None,
          bin_m: float | None = None):
    """Fig. 11 for one capture.

    Args:
        capture: a loaded capture or its folder.
        model: fitted model or model folder (SPCP-ANN in the paper).
        dataset: the training dataset, as a path or ``(df, ...)`` from ``read_dataset``; gives
            the linear baseline's training rows and the per-capture gun.
        section: the band; None: :func:`default_section` through the spot.
        pair_ids: ignored (kept for earlier callers): the linear baseline is this capture's
            own (:func:`spcp.figures.linear_baseline.interpolation_coef`).
        bin_m: bin length along the section, m (None: :func:`default_bin_m`).
    Returns:
        (figure, info): the Figure and a dict with the section and both RMSEs.
    """
    df = read_dataset(dataset)[0] if isinstance(dataset, (str, os.PathLike)) else dataset[0]
    cap = capture if isinstance(capture, Capture) else load_capture(capture)
    surf = surface(cap, model, dataset_attrs=df.attrs.get("spcp"))
    if section is None:
        section = default_section(cap.post.points_m, surf.thickness_um)
    coef = interpolation_coef(df, cap.meta.id)   # the paper's (d): per capture, base -> t_max
    prof = profile(surf, section, coef, bin_m=bin_m)
    info = {"capture": cap.meta.id, "paint": cap.meta.paint, "base": cap.meta.base,
            "section": {"start_m": list(section.start_m), "end_m": list(section.end_m),
                        "width_m": section.width_m},
            "linear_fit_ids": [cap.meta.id],
            "rmse_model": prof.rmse_model, "rmse_linear": prof.rmse_linear}
    return plot(surf, section, prof), info
