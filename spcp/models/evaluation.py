"""Model metrics on a dataset split: RMSE (Eq. 24), MRE (Eq. 25) and CIEDE2000 of a fitted model
on the train, val or test rows, with the paints checked against the model's palette. The noise
floor under them is the booth's (:mod:`spcp.booth.truth`).
"""
from __future__ import annotations

import numpy as np
import pandas as pd

from spcp._plumbing.errors import InputError
from spcp._plumbing.notices import note
from spcp.models.features import dataset_features
from spcp.models.metrics import color_metrics
from spcp.models.protocol import ColorModel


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

    The thickness input is normalized with the model's own normalization (Eq. 11, from the
    rows' ``thickness_um``), as ``predict_painted`` does, not with the dataset's: a dataset
    built from other captures has another min/max (said in one note when they differ).

    Args:
        model: a fitted ``spcp.models`` model.
        df: dataset rows (``spcp.ingest.dataset.COLUMNS``).
        split: "train", "val", "test", or None / "all".
        source: the dataset's path, named in errors.

    Returns:
        ``{"rmse", "mre", "de2000", "n"}``.
    """
    rows = split_rows(df, split, source)
    check_palette(model, rows, source)
    X, Y = dataset_features(rows, model.n_classes)
    if model.normalization is not None:
        # Eq. 11 with the model's own min/max: a dataset normalized over other captures puts
        # the same film at another thickness_norm, which the model would misread.
        mine = model.normalization
        t = np.clip(mine.normalize(rows["thickness_um"].to_numpy(np.float64)), 0.0, 1.0)
        if not np.allclose(t, rows["thickness_norm"].to_numpy(np.float64), rtol=0, atol=1e-9):
            note(f"{source or 'the dataset'}: its thickness normalization differs from the "
                 f"model's; thickness normalized with the model's (min "
                 f"{mine.thickness_min_um:.4g}, max {mine.thickness_max_um:.4g} um)")
            X[:, 3] = t
    return color_metrics(model.predict(X), Y)
