"""Model metrics on a dataset split, and the noise floor that no predictor can beat.

The booth knows the noiseless painted color of every post-spray point (``truth.npz``). A
perfect predictor would output exactly that; its error against the *captured* painted color
(sensor noise, 8-bit quantization) is the floor under every model's RMSE / MRE / Delta E.
Dataset rows are matched to the capture's post points by their coordinates (a KD-tree; the
dataset keeps the post points' coordinates, so the distance is ~0).
"""
from __future__ import annotations

import os
from pathlib import Path

import numpy as np
import pandas as pd

from spcp.errors import InputError
from spcp.metrics import color_metrics
from spcp.models.features import PAINTED_COLUMNS, dataset_features
from spcp.schema import ColorModel, Normalization

#: a dataset row farther than this from every post point of its capture is not that capture's
MATCH_TOL_M = 1e-6


def split_rows(df: pd.DataFrame, split: str | None, source=None) -> pd.DataFrame:
    """Rows of one split ("train", "val", "test"; None or "all": every row)."""
    if split in (None, "all"):
        rows = df
    else:
        rows = df[df["split"] == split]
    if len(rows) == 0:
        raise InputError(source, f"dataset has no rows in split '{split}'")
    return rows


def check_palette(model: ColorModel, df: pd.DataFrame, source=None) -> None:
    """The dataset's paints must have the same class codes in the model's palette."""
    for name, code in df.groupby("paint")["paint_class"].first().items():
        if model.palette.paints.get(str(name).lower()) != int(code):
            raise InputError(source, f"paint '{name}' (class {code}) is not class {code} in "
                                     f"the model's palette; was the model trained on another "
                                     f"palette?")


def evaluate_model(model: ColorModel, df: pd.DataFrame, split: str | None = "test", *,
                   source=None) -> dict[str, float | int]:
    """RMSE (Eq. 24), MRE (Eq. 25, %) and mean CIEDE2000 of ``model`` on one split.

    Args:
        model: a fitted ``spcp.models`` model.
        df: dataset rows (``spcp.dataset.COLUMNS``).
        split: "train", "val", "test", or None / "all".
        source: the dataset's path, named in errors.

    Returns:
        ``{"rmse", "mre", "de2000", "n"}``.
    """
    rows = split_rows(df, split, source)
    check_palette(model, rows, source)
    X, Y = dataset_features(rows, model.n_classes)
    return color_metrics(model.predict(X), Y)


def match_truth(df: pd.DataFrame, capture_dirs: list[str | os.PathLike],
                key: str = "painted_rgb") -> np.ndarray:
    """A ``truth.npz`` array (per post point) for each dataset row, matched by coordinates.

    Args:
        df: dataset rows; ``capture`` names the capture id, ``x, y, z`` the post point.
        capture_dirs: booth capture folders (capture.json + post cloud + truth.npz).
        key: ``"painted_rgb"`` (noiseless painted color, (N', 3)) or ``"thickness_um"``
            (true film thickness, (N',)).

    Returns:
        (len(df), 3) or (len(df),) float64, rows in ``df`` order.

    Raises:
        InputError: a capture of ``df`` is not among the folders, has no truth.npz, or a row
            has no post point at its coordinates.
    """
    from scipy.spatial import cKDTree

    from spcp.capture import load_capture

    by_id = {}
    for d in capture_dirs:
        cap = load_capture(d)
        by_id[cap.meta.id] = cap
    if len(df) == 0:
        raise InputError(None, "no dataset rows to match")
    truth: np.ndarray | None = None
    pos = np.arange(len(df))
    for cid, idx in df.groupby("capture", sort=False).indices.items():
        if cid not in by_id:
            raise InputError(None, f"capture '{cid}' of the dataset is not among the captures "
                                   f"given")
        cap = by_id[cid]
        tpath = Path(cap.path) / "truth.npz"
        if not tpath.is_file():
            raise InputError(tpath, "no truth.npz (only booth captures have a noise floor)")
        with np.load(tpath, allow_pickle=False) as z:
            if key not in z:
                raise InputError(tpath, f"no array '{key}'")
            values = np.asarray(z[key], dtype=np.float64)
        if values.shape[0] != len(cap.post.points_m):
            raise InputError(tpath, f"{key} has {values.shape[0]} rows, the post cloud "
                                    f"{len(cap.post.points_m)} points")
        if truth is None:
            truth = np.full((len(df),) + values.shape[1:], np.nan)
        xyz = df.iloc[idx][["x", "y", "z"]].to_numpy(np.float64)
        dist, nearest = cKDTree(cap.post.points_m).query(xyz)
        if np.any(dist > MATCH_TOL_M):
            raise InputError(tpath, f"{int((dist > MATCH_TOL_M).sum())} dataset rows have no "
                                    f"post point at their coordinates")
        truth[pos[idx]] = values[nearest]
    assert truth is not None  # df has rows, so some capture matched
    return truth


def noise_floor(df: pd.DataFrame, capture_dirs: list[str | os.PathLike],
                split: str | None = "test") -> dict[str, float | int]:
    """Metrics of a perfect predictor (truth painted color vs the captured one) on a split.

    Returns:
        ``{"rmse", "mre", "de2000", "n"}``, comparable with :func:`evaluate_model`.
    """
    rows = split_rows(df, split)
    truth = match_truth(rows, capture_dirs)
    return color_metrics(truth, rows[PAINTED_COLUMNS].to_numpy(np.float64))


def with_true_thickness(df: pd.DataFrame, capture_dirs: list[str | os.PathLike]):
    """Diagnostic: the dataset with the booth's *true* film thickness in place of the simulated
    one (re-normalized by Eq. 11 over all rows).

    A model trained on it shows how much of its error comes from the simulated thickness
    (nominal gun vs the booth's true deposition) rather than from the model.

    Returns:
        (frame, Normalization) like ``spcp.dataset.build_dataset``.
    """

    t = match_truth(df, capture_dirs, "thickness_um")
    norm = Normalization(float(t.min()), float(t.max()))
    out = df.copy()
    out["thickness_um"] = t
    out["thickness_norm"] = norm.normalize(t)
    return out, norm
