"""Names the layers agree on, importable with numpy alone: the dataset's splits and thickness
:class:`Normalization` (Eq. 11), the model kinds, and :class:`ColorModel`, what prediction,
the objective and the evaluation need of a fitted model.

The dataset (:mod:`spcp.dataset`) writes them, the models (:mod:`spcp.models`) read them; both
import this small module, so a model never pulls in the dataset's point-cloud stack (open3d).
"""
from __future__ import annotations

from dataclasses import asdict, dataclass
from typing import TYPE_CHECKING, Protocol

import numpy as np

if TYPE_CHECKING:
    from spcp.palette import Palette

#: the dataset's splits (Sec. 2.4), in this order
SPLITS = ("train", "val", "test")

#: every model kind, in the order of the paper's tables; each is registered by one class in
#: :mod:`spcp.models` (the registry refuses a kind not listed here)
MODEL_KINDS: tuple[str, ...] = ("spcp-ann", "mlp", "mlp-pso", "lr", "adaboost", "rf", "svr")


@dataclass(frozen=True)
class Normalization:
    """Min-max scaling of the simulated thickness (Eq. 11), fixed by the training dataset.

    Attributes:
        thickness_min_um: smallest painted-point thickness over all captures, um.
        thickness_max_um: largest, um.
    """

    thickness_min_um: float
    thickness_max_um: float

    def normalize(self, thickness_um: np.ndarray) -> np.ndarray:
        """Eq. 11: (t - min) / (max - min); not clipped, so thicker films map above 1.

        Args:
            thickness_um: (...,) film thickness, um.
        Returns:
            (...,) float64 normalized thickness (0 everywhere if max == min).
        """
        t = np.asarray(thickness_um, dtype=np.float64)
        span = self.thickness_max_um - self.thickness_min_um
        if span <= 0:
            return np.zeros_like(t)
        return (t - self.thickness_min_um) / span

    def to_dict(self) -> dict:
        return {k: float(v) for k, v in asdict(self).items()}

    @classmethod
    def from_dict(cls, d: dict) -> "Normalization":
        return cls(float(d["thickness_min_um"]), float(d["thickness_max_um"]))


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
