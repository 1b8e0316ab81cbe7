"""Color prediction metrics: RMSE (Eq. 24), MRE (Eq. 25) and CIEDE2000.

All take predicted and true colors as (N, 3) arrays in [0, 1] (normalized 8-bit sRGB,
Eq. 12-13).
"""
from __future__ import annotations

import numpy as np

#: MRE denominators are floored at one 8-bit step, so an exactly black true color (norm 0,
#: where Eq. 25 is undefined) does not make the mean infinite; every other 8-bit color has
#: norm >= 1/255 and is unaffected.
MRE_FLOOR = 1.0 / 255.0


def _pair(pred: np.ndarray, true: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    p = np.asarray(pred, dtype=np.float64)
    t = np.asarray(true, dtype=np.float64)
    if p.shape != t.shape or p.ndim != 2 or p.shape[1] != 3:
        raise ValueError(f"expected two (N, 3) arrays, got {p.shape} and {t.shape}")
    if p.shape[0] == 0:
        raise ValueError("no points")
    return p, t


def rmse(pred: np.ndarray, true: np.ndarray) -> float:
    """Eq. 24: sqrt of the mean over all n points of the squared L2 error over r, g, b.

    (The printed sum starts at i = j; it is the mean over all n points.)
    """
    p, t = _pair(pred, true)
    return float(np.sqrt(np.mean(np.sum((p - t) ** 2, axis=1))))


def mre(pred: np.ndarray, true: np.ndarray) -> float:
    """Eq. 25: mean over points of ||pred - true|| / ||true||, in percent."""
    p, t = _pair(pred, true)
    num = np.linalg.norm(p - t, axis=1)
    den = np.maximum(np.linalg.norm(t, axis=1), MRE_FLOOR)
    return float(np.mean(num / den) * 100.0)


def srgb_to_lab(rgb: np.ndarray) -> np.ndarray:
    """(N, 3) sRGB in [0, 1] -> (N, 3) CIE L*a*b* (D65, 2 degree observer), colour-science."""
    import colour

    with colour.utilities.suppress_warnings(colour_usage_warnings=True):
        xyz = colour.sRGB_to_XYZ(np.asarray(rgb, dtype=np.float64))
        return colour.XYZ_to_Lab(xyz, colour.CCS_ILLUMINANTS[
            "CIE 1931 2 Degree Standard Observer"]["D65"])


def delta_e2000(pred: np.ndarray, true: np.ndarray) -> np.ndarray:
    """(N,) CIEDE2000 color difference of each point (``colour.delta_E``, "CIE 2000")."""
    import colour

    p, t = _pair(pred, true)
    return np.asarray(colour.delta_E(srgb_to_lab(p), srgb_to_lab(t), method="CIE 2000"),
                      dtype=np.float64)


def de2000(pred: np.ndarray, true: np.ndarray) -> float:
    """Mean CIEDE2000 over points."""
    return float(np.mean(delta_e2000(pred, true)))


def color_metrics(pred: np.ndarray, true: np.ndarray) -> dict[str, float | int]:
    """``{"rmse", "mre" (percent), "de2000" (mean), "n"}``."""
    p, t = _pair(pred, true)
    return {"rmse": rmse(p, t), "mre": mre(p, t), "de2000": de2000(p, t), "n": int(len(p))}
