"""The one model interface, and the model folder that holds a fitted model without code.

A model folder has two files:

- ``weights.safetensors``: every fitted number as a named array (network weights, tree
  arrays, support vectors), read by ``safetensors.numpy`` (no code runs on load);
- ``model.json``: format tag, model kind, hyperparameters, feature width, the dataset's
  thickness ``Normalization`` (Eq. 11) and ``Palette``, the training history, and the SHA-256
  of the weights file, so a truncated or swapped weights file is refused.

Each model kind turns its fitted state into arrays (``_to_arrays``) and back
(``_from_arrays``, which validates names and shapes); saving and loading are shared here.
"""
from __future__ import annotations

import hashlib
import json
import os
from pathlib import Path
from typing import Any, ClassVar

import numpy as np

from spcp.errors import InputError
from spcp.fileio import atomic_path, write_text
from spcp.palette import Palette

FORMAT = "spcp-model/1"
WEIGHTS = "weights.safetensors"
META = "model.json"

#: Thin-film scale, um: below it ``predict_painted`` blends linearly from the base (t = 0) to
#: the model (t = s). 0.5 um keeps any color within 0.035 of the base at 10 nm and 0.0035 at
#: 1 nm (RGB distances are at most sqrt(3)), while films of a micron and more, where the
#: datasets' rows are, get the model's own color.
THIN_FILM_UM = 0.5

#: kind -> class, filled by ``register``
REGISTRY: dict[str, type["ColorModel"]] = {}


def register(cls: type["ColorModel"]) -> type["ColorModel"]:
    REGISTRY[cls.name] = cls
    return cls


class ColorModel:
    """A painted-color regressor: features (Eq. 14) -> painted color (N, 3) in [0, 1].

    Args:
        n_classes: one-hot width of the paint class (the palette's ``n_classes``).
        normalization: the dataset's ``spcp.dataset.Normalization`` (thickness min/max, um),
            stored with the model so prediction from raw thickness needs only the model folder.
        palette: the dataset's paint palette.
        **hyperparameters: kind-specific settings (see each class's ``DEFAULTS``).
    """

    name: ClassVar[str] = ""
    DEFAULTS: ClassVar[dict[str, Any]] = {}

    def __init__(self, n_classes: int, *, normalization=None, palette: Palette | None = None,
                 **hyperparameters: Any):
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

    def save(self, folder: str | os.PathLike) -> None:
        """Write ``weights.safetensors`` then ``model.json`` into ``folder`` (each atomic).

        Refuses (InputError) a non-empty folder that is not a model folder, so a capture or
        other data is never overwritten.
        """
        from safetensors.numpy import save_file

        if not self.fitted:
            raise ValueError(f"{self.name}: fit the model before saving it")
        folder = Path(folder)
        if folder.exists() and (not folder.is_dir() or (any(folder.iterdir())
                                                        and not (folder / META).exists())):
            raise InputError(folder, "exists and is not a model folder; choose another --out")
        folder.mkdir(parents=True, exist_ok=True)
        arrays = {k: np.ascontiguousarray(v) for k, v in self._to_arrays().items()}
        with atomic_path(folder / WEIGHTS) as tmp:
            save_file(arrays, str(tmp))
            digest = _sha256(tmp)
        meta = {
            "format": FORMAT,
            "kind": self.name,
            "n_classes": self.n_classes,
            "n_features": self.n_features,
            "n_parameters": self.n_parameters(),
            "hyperparameters": self.hp,
            "normalization": _norm_to_dict(self.normalization),
            "palette": json.loads(self.palette.to_json()),
            "weights": {"file": WEIGHTS, "sha256": digest},
            "history": self.history,
        }
        write_text(folder / META, json.dumps(meta, indent=1, default=_json_default) + "\n")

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
        from spcp.models.features import features

        base = np.asarray(base_rgb, dtype=np.float64)
        t = np.asarray(thickness_um, dtype=np.float64).reshape(-1)
        cls = np.broadcast_to(np.asarray(paint_class, dtype=np.int64), t.shape)
        out = base.copy()
        wet = t > 0
        if wet.any():
            X = features(base[wet], self.thickness_norm(t[wet]), cls[wet], self.n_classes)
            w = thin_film_weight(t[wet], self.thin_film_um())[:, None]
            out[wet] = base[wet] + w * (self.predict(X) - base[wet])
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

    def _from_arrays(self, arrays: dict[str, np.ndarray]) -> None:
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


def make_model(kind: str, n_classes: int, *, normalization=None, palette: Palette | None = None,
               **hyperparameters: Any) -> ColorModel:
    """A new, unfitted model of ``kind`` (one of ``REGISTRY``: spcp-ann, mlp, mlp-pso, lr,
    adaboost, rf, svr)."""
    if kind not in REGISTRY:
        raise InputError("--model", f"unknown model '{kind}' (known: {', '.join(REGISTRY)})")
    return REGISTRY[kind](n_classes, normalization=normalization, palette=palette,
                          **hyperparameters)


def load_model(folder: str | os.PathLike) -> ColorModel:
    """Load a model folder written by ``ColorModel.save``; no code is executed.

    Raises:
        InputError: missing, foreign, truncated or corrupt folder.
    """
    from safetensors.numpy import load_file

    folder = Path(folder)
    meta_path = folder / META
    if not meta_path.is_file():
        raise InputError(folder, f"not a model folder (no {META})")
    try:
        meta = json.loads(meta_path.read_text(encoding="utf-8"))
    except (OSError, UnicodeDecodeError, ValueError):
        raise InputError(meta_path, "not valid JSON") from None
    if not isinstance(meta, dict) or meta.get("format") != FORMAT:
        raise InputError(meta_path, f"not a {FORMAT} model file")
    kind = meta.get("kind")
    if kind not in REGISTRY:
        raise InputError(meta_path, f"unknown model kind {kind!r}")
    weights = folder / WEIGHTS
    if not weights.is_file():
        raise InputError(weights, "missing")
    try:
        expected = meta["weights"]["sha256"]
    except (KeyError, TypeError):
        raise InputError(meta_path, "no weights checksum") from None
    if _sha256(weights) != expected:
        raise InputError(weights, "checksum mismatch (truncated, corrupt or from another model)")
    try:
        arrays = load_file(str(weights))
        palette = Palette.from_json(json.dumps(meta["palette"]))
        model = REGISTRY[kind](int(meta["n_classes"]), normalization=_norm_from_dict(
            meta.get("normalization")), palette=palette, **dict(meta["hyperparameters"]))
        model._from_arrays(arrays)
    except Exception as e:  # any inconsistency in a foreign file is bad input, not a crash
        raise InputError(folder, f"corrupt model ({type(e).__name__}: {e})") from None
    model.history = meta.get("history") or {}
    model.fitted = True
    return model


def _sha256(path: Path) -> str:
    h = hashlib.sha256()
    with open(path, "rb") as f:
        for chunk in iter(lambda: f.read(1 << 20), b""):
            h.update(chunk)
    return h.hexdigest()


def _norm_to_dict(norm) -> dict | None:
    if norm is None:
        return None
    return {"thickness_min_um": float(norm.thickness_min_um),
            "thickness_max_um": float(norm.thickness_max_um)}


def _norm_from_dict(d: dict | None):
    if d is None:
        return None
    from spcp.dataset import Normalization

    return Normalization.from_dict(d)


def _json_default(o):
    if isinstance(o, np.generic):
        return o.item()
    if isinstance(o, np.ndarray):
        return o.tolist()
    raise TypeError(f"not JSON serializable: {type(o).__name__}")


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
