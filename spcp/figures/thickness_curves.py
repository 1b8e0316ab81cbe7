"""Color against film thickness, Fig. 11 style: every model's painted color over one base as
the film thickens, beside the booth's own Kubelka-Munk rendering (issue 20).

Each model is asked through :meth:`predict_painted` (the path prediction and the optimizer
use, thin-film handling included) for a base color and a paint over a range of thickness;
the booth's curve is its spectral Kubelka-Munk rendering of the same paint over the measured
base coat (:func:`spcp.booth.render.render_srgb`). The models' thickness is the simulated one
(what their datasets were built on), the booth's the true one; the two scales differ by the
calibration's flow (its mean is anchored at capture.json's rate).
"""
from __future__ import annotations

import numpy as np

from spcp.booth import spectra
from spcp.booth.paints import booth_paint
from spcp.booth.render import render_srgb
from spcp.models.protocol import ColorModel

CHANNELS = ("R", "G", "B")
#: the two thickness ranges drawn, um: the whole film and the thin films a blend would touch
RANGES_UM = ((0.0, 40.0), (0.0, 1.0))


def booth_curve(base_coat: str, paint: str, thickness_um: np.ndarray) -> np.ndarray:
    """(T, 3) the booth's noiseless sRGB of ``paint`` over ``base_coat`` at each thickness."""
    t = np.asarray(thickness_um, dtype=np.float64)
    return render_srgb(spectra.base_coat(base_coat), [(booth_paint(paint), t)])


def model_curves(models: dict[str, ColorModel], base_rgb: np.ndarray, paint: str,
                 thickness_um: np.ndarray) -> dict[str, np.ndarray]:
    """Label -> (T, 3) each model's ``predict_painted`` of ``paint`` over one base color."""
    t = np.asarray(thickness_um, dtype=np.float64)
    base = np.broadcast_to(np.asarray(base_rgb, dtype=np.float64).reshape(1, 3), (len(t), 3))
    return {label: m.predict_painted(base, t, m.palette.code(paint))
            for label, m in models.items()}


def color_vs_thickness(models: dict[str, ColorModel], base_rgb: np.ndarray, paint: str, *,
                       base_coat: str | None = None, ranges_um=RANGES_UM, n: int = 401,
                       title: str | None = None):
    """Figure: one row per thickness range, one column per channel; a line per model and the
    booth's truth dashed black.

    Args:
        models: label -> fitted model (any kind).
        base_rgb: (3,) the unpainted color in [0, 1] (e.g. a capture's median pre color).
        paint: palette name of the paint.
        base_coat: the booth base coat's name for the truth curve (None: no truth).
        ranges_um: (start, end) thickness ranges, um, one row each.
        n: points per curve.
        title: the figure's title.
    Returns:
        The matplotlib Figure.
    """
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(len(ranges_um), 3, figsize=(13, 3.4 * len(ranges_um)),
                             squeeze=False, sharey=True)
    for row, (lo, hi) in zip(axes, ranges_um):
        t = np.linspace(lo, hi, n)
        curves = model_curves(models, base_rgb, paint, t)
        truth = booth_curve(base_coat, paint, t) if base_coat is not None else None
        for j, ax in enumerate(row):
            for label, c in curves.items():
                ax.plot(t, c[:, j], lw=1.2, label=label)
            if truth is not None:
                ax.plot(t, truth[:, j], "k--", lw=1.8, label="booth truth (true thickness)")
            ax.set_xlim(lo, hi)
            ax.set_ylim(-0.02, 1.02)
            ax.set_xlabel("film thickness (µm)")
            ax.set_title(f"{CHANNELS[j]}, {lo:g}-{hi:g} µm", fontsize=9)
            ax.grid(True, alpha=0.3)
        row[0].set_ylabel("painted sRGB (0..1)")
    axes[0][-1].legend(fontsize=7, loc="best")
    fig.suptitle(title or f"{paint} over base {np.round(base_rgb, 3).tolist()}: color against "
                          f"film thickness")
    fig.tight_layout()
    return fig
