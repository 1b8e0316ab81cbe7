"""What the dataset writes and the models read, importable with numpy alone: the dataset's
splits (:data:`SPLITS`) and its thickness :class:`Normalization` (Eq. 11).

The dataset (:mod:`spcp.ingest.dataset`) writes them, the models (:mod:`spcp.models`) store
and read them; both import this small module, so a model never pulls in the dataset's
point-cloud stack (open3d).
"""
from __future__ import annotations

from dataclasses import asdict, dataclass
from typing import TYPE_CHECKING

import numpy as np

if TYPE_CHECKING:
    pass


#: the dataset's splits (Sec. 2.4), in this order
SPLITS = ("train", "val", "test")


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
