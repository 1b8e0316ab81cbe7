"""Model inputs (Eq. 14): base color, normalized simulated thickness and the paint class.

Every model sees the same feature matrix, ``[base_r, base_g, base_b, thickness_norm,
one-hot(paint_class)]``; the one-hot width is the palette's ``n_classes``, so a model trained
with one palette keeps its class codes.
"""
from __future__ import annotations

import numpy as np
import pandas as pd

from spcp.ingest.schema import SPLITS

BASE_COLUMNS = ["base_r", "base_g", "base_b"]
PAINTED_COLUMNS = ["painted_r", "painted_g", "painted_b"]


def features(base_rgb: np.ndarray, thickness_norm: np.ndarray, paint_class: np.ndarray,
             n_classes: int) -> np.ndarray:
    """Feature matrix of Eq. 14.

    Args:
        base_rgb: (N, 3) unpainted color in [0, 1] (Eq. 12).
        thickness_norm: (N,) simulated thickness normalized by Eq. 11 (0..1 on the training data).
        paint_class: (N,) integer class codes, 0 <= code < n_classes.
        n_classes: one-hot width (``Palette.n_classes``).

    Returns:
        (N, 4 + n_classes) float32: ``[r, g, b, thickness_norm, one-hot]``.
    """
    base = np.asarray(base_rgb, dtype=np.float32)
    t = np.asarray(thickness_norm, dtype=np.float32).reshape(-1)
    cls = np.asarray(paint_class)
    if base.ndim != 2 or base.shape[1] != 3:
        raise ValueError(f"base_rgb must be (N, 3), got {base.shape}")
    if t.shape[0] != base.shape[0] or cls.reshape(-1).shape[0] != base.shape[0]:
        raise ValueError("base_rgb, thickness_norm and paint_class must have the same length")
    cls = cls.reshape(-1)
    if cls.size and (not np.issubdtype(cls.dtype, np.integer) or cls.min() < 0
                     or cls.max() >= n_classes):
        raise ValueError(f"paint_class must be integers in [0, {n_classes})")
    X = np.zeros((base.shape[0], 4 + int(n_classes)), dtype=np.float32)
    X[:, :3] = base
    X[:, 3] = t
    X[np.arange(base.shape[0]), 4 + cls.astype(np.int64)] = 1.0
    return X


def dataset_features(df: pd.DataFrame, n_classes: int) -> tuple[np.ndarray, np.ndarray]:
    """Features and targets of dataset rows (columns of ``spcp.ingest.dataset.COLUMNS``).

    Returns:
        X: (N, 4 + n_classes) float32; Y: (N, 3) float32 painted color in [0, 1] (Eq. 13).
    """
    X = features(df[BASE_COLUMNS].to_numpy(np.float32), df["thickness_norm"].to_numpy(np.float32),
                 df["paint_class"].to_numpy(np.int64), n_classes)
    Y = df[PAINTED_COLUMNS].to_numpy(np.float32)
    return X, Y


def split_arrays(df: pd.DataFrame, n_classes: int) -> dict[str, tuple[np.ndarray, np.ndarray]]:
    """``{"train": (X, Y), "val": (X, Y), "test": (X, Y)}`` from the dataset's ``split`` column."""
    return {s: dataset_features(df[df["split"] == s], n_classes) for s in SPLITS}
