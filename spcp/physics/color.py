"""The sRGB transfer curve (IEC 61966-2-1): 8-bit-style sRGB in [0, 1] to linear light and back.
Kubelka-Munk (:mod:`spcp.physics.kubelka_munk`) works in linear reflectance; the captures and
the datasets hold sRGB.
"""
from __future__ import annotations

import numpy as np


# --------------------------------------------------------------------------- color model
def srgb_to_linear(rgb: np.ndarray) -> np.ndarray:
    """sRGB in [0, 1] -> linear sRGB (IEC 61966-2-1)."""
    c = np.clip(np.asarray(rgb, dtype=np.float64), 0.0, 1.0)
    return np.where(c <= 0.04045, c / 12.92, ((c + 0.055) / 1.055) ** 2.4)


def linear_to_srgb(lin: np.ndarray) -> np.ndarray:
    """Linear sRGB -> sRGB in [0, 1]."""
    c = np.clip(np.asarray(lin, dtype=np.float64), 0.0, 1.0)
    return np.where(c <= 0.0031308, 12.92 * c, 1.055 * c ** (1 / 2.4) - 0.055)
