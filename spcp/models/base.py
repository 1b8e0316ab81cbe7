"""The one model interface, and the model folder that holds a fitted model without code.

A model folder has two files:

- ``weights.safetensors``: every fitted number as a named array (network weights, tree
  arrays, support vectors), read by ``safetensors.numpy`` (no code runs on load);
- ``model.json``: format tag, model kind, hyperparameters, feature width, the dataset's
  thickness ``Normalization`` (Eq. 11) and ``Palette``, the training history, and the SHA-256
  of the weights file, so a truncated or swapped weights file is refused.

Each model kind turns its fitted state into arrays (``_to_arrays``) and back
(``load_arrays``, which validates names and shapes); saving and loading are shared here.
"""
from __future__ import annotations

import hashlib
import json
import os
import re
from pathlib import Path
from typing import Any, Callable, ClassVar

import numpy as np

from spcp._plumbing.errors import InputError
from spcp._plumbing.fileio import atomic_path, replace_folder, write_text
from spcp._plumbing.jsonable import jsonable
from spcp._plumbing.validate import output_folder
from spcp.ingest.palette import Palette
from spcp.ingest.schema import Normalization
from spcp.models.features import features
from spcp.models.protocol import MODEL_KINDS

#: Sane upper limits of size hyperparameters, checked in model.json before anything is built
#: (a model.json asking for a million residual blocks would allocate gigabytes first).
HP_LIMITS: dict[str, float] = {
    "width": 4096, "hidden": 4096, "blocks": 64, "block_layers": 16, "branch_layers": 16,
    "epochs": 100_000, "batch_size": 1 << 20, "n_estimators": 10_000, "max_depth": 64,
    "max_train": 100_000_000, "pso_pop": 1000, "pso_generations": 1000, "pso_epochs": 10_000,
    "pso_max_train": 100_000_000, "lr_final": 1.0,
}
#: most weights a network built from model.json may have
MAX_NETWORK_PARAMETERS = 50_000_000
MAX_CLASSES = 256

FORMAT = "spcp-model/1"
WEIGHTS = "weights.safetensors"
META = "model.json"
#: every file a model folder holds (``gun.json``: :mod:`spcp.models.gun`); a folder of these
#: names only, without a marker listing its files, is a model folder of an earlier version
MODEL_FILES = (META, WEIGHTS, "gun.json")

#: Thin-film scale, um: below it ``predict_painted`` blends linearly from the base (t = 0) to
#: the model (t = s). 0.5 um keeps any color within 0.035 of the base at 10 nm and 0.0035 at
#: 1 nm (RGB distances are at most sqrt(3)), while films of a micron and more, where the
#: datasets' rows are, get the model's own color.
THIN_FILM_UM = 0.5

#: kind -> class, filled by ``register`` (the kinds are listed once, in
#: spcp.models.protocol.MODEL_KINDS)
REGISTRY: dict[str, type["ColorModel"]] = {}


def register(cls: type["ColorModel"]) -> type["ColorModel"]:
    """Class decorator: make ``cls`` the model of kind ``cls.name`` (one of ``MODEL_KINDS``)."""
    if cls.name not in MODEL_KINDS:
        raise ValueError(f"model kind {cls.name!r} is not in spcp.models.protocol.MODEL_KINDS")
    REGISTRY[cls.name] = cls
    return cls


class ColorModel:
    """A painted-color regressor: features (Eq. 14) -> painted color (N, 3) in [0, 1].

    Args:
        n_classes: one-hot width of the paint class (the palette's ``n_classes``).
        normalization: the dataset's :class:`spcp.ingest.schema.Normalization` (thickness min/max,
        um),
            stored with the model so prediction from raw thickness needs only the model folder.
        palette: the dataset's paint palette.
        **hyperparameters: kind-specific settings (see each class's ``DEFAULTS``).
    """

    name: ClassVar[str] = ""
    DEFAULTS: ClassVar[dict[str, Any]] = {}

    def __init__(self, n_classes: int, *, normalization: Normalization | None = None,
                 palette: Palette | None = None, **hyperparameters: Any):
        unknown = set(hyperparameters) - set(self.DEFAULTS)
        if unknown:
            raise ValueError(f"{self.name}: unknown hyperparameters {sorted(unknown)}")
        self.n_classes = int(n_classes)
        self.n_features = 4 + self.n_classes
        self.normalization = normalization
        self.palette = palette if palette is not None else Palette()
        self.hp: dict[str, Any] = {**self.DEFAULTS, **hyperparameters}
        self.history: dict[str, Any] = {}
        self.fitted = False

    # -- the interface ------------------------------------------------------------------
    def fit(self, X_train: np.ndarray, Y_train: np.ndarray, X_val: np.ndarray,
            Y_val: np.ndarray, *, epochs: int | None = None, seed: int = 0) -> dict:
        """Fit on (N, 4+C) features and (N, 3) colors; returns the training history."""
        raise NotImplementedError

    def predict(self, X: np.ndarray) -> np.ndarray:
        """(N, 4+C) features -> (N, 3) float64 painted color, clipped to [0, 1]."""
        X = self._check_X(X)
        return np.clip(self._predict(X), 0.0, 1.0)

    def n_parameters(self) -> int:
        """Count of fitted numbers: network weights and biases; for scikit-learn models, the
        numbers of the exported arrays (coefficients, tree nodes, support vectors)."""
        return int(sum(a.size for a in self._to_arrays().values()))

    def save(self, folder: str | os.PathLike, *,
             also: Callable[[Path], object] | None = None,
             required: tuple[str, ...] = ()) -> None:
        """Write the model folder (``weights.safetensors`` and ``model.json``) as one unit.

        Both files, and whatever ``also(staging)`` writes beside them (``spcp train``: the
        model's ``gun.json``), go into a new folder beside ``folder`` that replaces it at the
        end once every file is there (``required``, besides the two) and read back whole
        (:func:`spcp._plumbing.fileio.replace_folder`), so a failure midway keeps the previous
        model whole. Refuses (InputError) a folder that is not wholly an earlier model
        folder (a file in it that no ``save`` wrote, a capture at any depth), so a capture
        or other data is never overwritten; non-finite weights or normalization are refused
        before anything is written.
        """
        from safetensors.numpy import save_file


        if not self.fitted:
            raise ValueError(f"{self.name}: fit the model before saving it")
        folder = Path(folder)
        if folder.exists() and not folder.is_dir():
            raise InputError(folder, "exists and is not a model folder; choose another folder")
        output_folder(folder, "train", recognise=(META,), legacy=MODEL_FILES)
        arrays = {k: np.ascontiguousarray(v) for k, v in self._to_arrays().items()}
        for k, v in arrays.items():
            if v.dtype.kind in "fc" and not np.isfinite(v).all():
                raise InputError(folder, f"weights {k} are not finite (training diverged); "
                                         f"nothing written")
        if self.normalization is not None:
            check_normalization(self.normalization.to_dict(), folder)
        with replace_folder(folder, marker="train", recognise=(META,), legacy=MODEL_FILES,
                            required=(META, WEIGHTS, *required)) as staging:
            self._save_into(staging, arrays, save_file)
            if also is not None:
                also(staging)

    def _save_into(self, folder: Path, arrays: dict[str, np.ndarray], save_file) -> None:
        with atomic_path(folder / WEIGHTS) as tmp:
            try:
                save_file(arrays, str(tmp))
            except Exception as e:  # safetensors reports a full disk as its own error type
                m = re.search(r"os error (\d+)", str(e))
                if m is None:
                    raise
                code = int(m.group(1))
                raise OSError(code, os.strerror(code), str(tmp)) from None
            digest = file_sha256(tmp)
        meta = {
            "format": FORMAT,
            "kind": self.name,
            "n_classes": self.n_classes,
            "n_features": self.n_features,
            "n_parameters": self.n_parameters(),
            "hyperparameters": self.hp,
            "normalization": (None if self.normalization is None
                              else self.normalization.to_dict()),
            "palette": json.loads(self.palette.to_json()),
            "weights": {"file": WEIGHTS, "sha256": digest},
            "history": self.history,
        }
        write_text(folder / META, json.dumps(meta, indent=1, default=jsonable) + "\n")

    # -- prediction from raw inputs -----------------------------------------------------
    def thickness_norm(self, thickness_um: np.ndarray) -> np.ndarray:
        """Eq. 11 with the training data's min/max, clipped to [0, 1].

        Thickness above the training maximum is clipped to 1 (the models never saw thicker
        films; K-M says the color has saturated toward the masstone there anyway).
        """
        if self.normalization is None:
            raise ValueError(f"{self.name}: model has no thickness normalization")
        t = np.asarray(thickness_um, dtype=np.float64)
        return np.clip(self.normalization.normalize(t), 0.0, 1.0)

    def predict_painted(self, base_rgb: np.ndarray, thickness_um: np.ndarray,
                        paint_class: int | np.ndarray) -> np.ndarray:
        """Painted color of points from their base color, raw film thickness and paint.

        Physically consistent in the film thickness for every model kind: continuous in t,
        the base itself at t = 0 and a limit at large t. Below the thin-film scale
        ``s = thin_film_um()`` the color is blended linearly from the base (t = 0) to the
        model's own prediction (:func:`thin_film_weight`), as Kubelka-Munk's color moves
        linearly away from the base for X -> 0; at and above ``s`` it is the model's (whose
        thickness input is clipped to the training range, so it saturates there). A film of
        nanometres therefore leaves the base visible whatever the regressor learned at its
        thinnest training rows (issue 14: a 10 nm film predicted fully red let the optimizer
        spray whiskers).

        Args:
            base_rgb: (N, 3) unpainted color in [0, 1].
            thickness_um: (N,) simulated film thickness, um. Points with thickness <= 0 are
                unpainted and keep their base color.
            paint_class: class code (scalar or (N,)) in this model's palette.

        Returns:
            (N, 3) float64 color in [0, 1].
        """
        def blended(base: np.ndarray, t: np.ndarray, cls: np.ndarray) -> np.ndarray:
            X = features(base, self.thickness_norm(t), cls, self.n_classes)
            w = thin_film_weight(t, self.thin_film_um())[:, None]
            return base + w * (self.predict(X) - base)

        return self._paint_wet(base_rgb, thickness_um, paint_class, blended)

    @staticmethod
    def _paint_wet(base_rgb: np.ndarray, thickness_um: np.ndarray,
                   paint_class: int | np.ndarray,
                   paint: Callable[[np.ndarray, np.ndarray, np.ndarray], np.ndarray]
                   ) -> np.ndarray:
        """(N, 3) float64: the base where the film is <= 0, ``paint(base, t, class)`` of the
        wet points elsewhere (a kind's predict_painted)."""
        base = np.asarray(base_rgb, dtype=np.float64)
        t = np.asarray(thickness_um, dtype=np.float64).reshape(-1)
        cls = np.broadcast_to(np.asarray(paint_class, dtype=np.int64), t.shape)
        out = base.copy()
        wet = t > 0
        if wet.any():
            out[wet] = paint(base[wet], t[wet], cls[wet])
        return out

    def thin_film_um(self) -> float:
        """The thin-film scale s, um: :data:`THIN_FILM_UM`, or the dataset's thinnest film
        when that is thicker (below it the model saw no data)."""
        t_min = 0.0 if self.normalization is None else float(self.normalization.thickness_min_um)
        return max(THIN_FILM_UM, t_min)

    # -- per-kind hooks -----------------------------------------------------------------
    def _predict(self, X: np.ndarray) -> np.ndarray:
        raise NotImplementedError

    def _to_arrays(self) -> dict[str, np.ndarray]:
        raise NotImplementedError

    def load_arrays(self, arrays: dict[str, np.ndarray]) -> None:
        """Restore the fitted state; raise ValueError/KeyError if the arrays do not fit."""
        raise NotImplementedError

    def _check_X(self, X: np.ndarray) -> np.ndarray:
        if not self.fitted:
            raise ValueError(f"{self.name}: model is not fitted")
        X = np.asarray(X, dtype=np.float32)
        if X.ndim != 2 or X.shape[1] != self.n_features:
            raise ValueError(f"{self.name}: expected features (N, {self.n_features}), "
                             f"got {X.shape}")
        return X


def thin_film_weight(thickness_um: np.ndarray, scale_um: float) -> np.ndarray:
    """w(t) = clip(t / scale, 0, 1): continuous, 0 at t = 0, 1 from ``scale_um`` on."""
    t = np.asarray(thickness_um, dtype=np.float64)
    return np.clip(t / float(scale_um), 0.0, 1.0)


def check_normalization(d: object, source: Path) -> None:
    """A finite, ordered thickness normalization, else InputError naming ``source``."""
    if not isinstance(d, dict):
        raise InputError(source, "normalization must be an object")
    vals = []
    for key in ("thickness_min_um", "thickness_max_um"):
        v = d.get(key)
        if isinstance(v, bool) or not isinstance(v, (int, float)) or not -1e9 <= v <= 1e9:
            # (the range test first: np.isfinite refuses a Python int beyond 64 bits; NaN
            # fails the range test too)
            raise InputError(source, f"normalization {key} must be a finite number, got {v!r}")
        vals.append(float(v))
    if vals[1] < vals[0]:
        raise InputError(source, f"normalization thickness_max_um {vals[1]:g} is below "
                                 f"thickness_min_um {vals[0]:g}")


def file_sha256(path: Path) -> str:
    h = hashlib.sha256()
    with open(path, "rb") as f:
        for chunk in iter(lambda: f.read(1 << 20), b""):
            h.update(chunk)
    return h.hexdigest()


def expect(arrays: dict[str, np.ndarray], name: str, shape: tuple | None = None,
           dtype=None) -> np.ndarray:
    """Fetch array ``name`` and check its shape (None entries match any size)."""
    a = arrays[name]
    if shape is not None and (a.ndim != len(shape) or any(
            s is not None and s != d for s, d in zip(shape, a.shape))):
        raise ValueError(f"array {name} has shape {a.shape}, expected {shape}")
    if dtype is not None:
        a = a.astype(dtype)
    return a
