"""Names the layers agree on, importable without numpy-heavy dependencies beyond numpy: the
dataset's splits and thickness :class:`Normalization` (Eq. 11) and the model kinds.

The dataset (:mod:`spcp.dataset`) writes them, the models (:mod:`spcp.models`) read them; both
import this small module, so a model never pulls in the dataset's point-cloud stack (open3d).
"""
from __future__ import annotations

from dataclasses import asdict, dataclass

import numpy as np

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
