"""What the other layers need of a fitted model: the model kinds (:data:`MODEL_KINDS`) and
:class:`ColorModel`, the protocol prediction, the objective and the evaluation type their
``model`` parameters with. Importable with numpy alone (no torch, no scikit-learn).
"""
from __future__ import annotations

from typing import Protocol

import numpy as np

from spcp.ingest.palette import Palette
from spcp.ingest.schema import Normalization

#: every model kind: the paper's seven in the order of its tables, then ours (``km``, the
#: Kubelka-Munk layer, :mod:`spcp.models.km`); each is registered by one class in
#: :mod:`spcp.models` (the registry refuses a kind not listed here)
MODEL_KINDS: tuple[str, ...] = ("spcp-ann", "mlp", "mlp-pso", "lr", "adaboost", "rf", "svr",
                                "km")
#: the paper's seven kinds (Tables 3, 4 and 6)
PAPER_KINDS: tuple[str, ...] = MODEL_KINDS[:7]
#: the kind the product uses unless the user names another (``spcp train``'s default, the
#: shipped reference model): the one that predicted new parts best, chosen on group C's
#: validation captures and bases (docs/models.md, spcp.experiments.new_parts)
PRODUCT_KIND = "km"


class ColorModel(Protocol):
    """A fitted painted-color model, as the core uses it (every :mod:`spcp.models` kind, whose
    base class :class:`spcp.models.base.ColorModel` implements this).

    Attributes:
        name: the model kind.
        n_classes: one-hot width of the paint class.
        palette: the dataset's paints (class codes).
        normalization: the dataset's thickness scaling, None before fitting.
    """

    @property
    def name(self) -> str: ...

    n_classes: int
    palette: "Palette"
    normalization: Normalization | None

    def predict(self, X: np.ndarray) -> np.ndarray:
        """(N, 4 + C) features (Eq. 14) -> (N, 3) painted color in [0, 1]."""
        ...

    def predict_painted(self, base_rgb: np.ndarray, thickness_um: np.ndarray,
                        paint_class: int | np.ndarray) -> np.ndarray:
        """(N, 3) base colors, (N,) film thickness (um), paint -> (N, 3) painted color."""
        ...
