"""Training: a dataset's ``train`` split -> a fitted model of any kind (the layer above the
models). The networks' Adam loop is :mod:`spcp.models.fit`."""
from __future__ import annotations

from typing import Any

import pandas as pd

from spcp._plumbing.errors import InputError
from spcp.ingest.palette import Palette
from spcp.ingest.schema import Normalization
from spcp.models.base import ColorModel
from spcp.models.features import split_arrays
from spcp.models.registry import make_model


def train_model(kind: str, df: pd.DataFrame, normalization: Normalization, palette: Palette, *,
                epochs: int | None = None, seed: int = 0,
                **hyperparameters: Any) -> tuple[ColorModel, dict]:
    """Fit a model of ``kind`` on a dataset's ``train`` split, validating on ``val``.

    Args:
        kind: spcp-ann, mlp, mlp-pso, lr, adaboost, rf or svr.
        df: dataset rows (``spcp.ingest.dataset.COLUMNS``), from ``read_dataset``.
        normalization, palette: the dataset's, stored in the model.
        epochs: network epochs (default: the kind's own default); ignored by scikit-learn kinds.
        seed: weights, batch order, subsamples and ensembles are all seeded from it.
        **hyperparameters: overrides of the kind's ``DEFAULTS``.

    Returns:
        (fitted model, history dict).
    """
    arrays = split_arrays(df, palette.n_classes)
    for s in ("train", "val"):
        if arrays[s][0].shape[0] == 0:
            raise InputError(None, f"dataset has no '{s}' rows")
    model = make_model(kind, palette.n_classes, normalization=normalization, palette=palette,
                       **hyperparameters)
    (Xtr, Ytr), (Xva, Yva) = arrays["train"], arrays["val"]
    history = model.fit(Xtr, Ytr, Xva, Yva, epochs=epochs, seed=seed)
    return model, history
