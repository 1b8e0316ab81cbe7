"""The model kinds' classes: making a new model and loading a saved model folder.

Importing this module registers every kind (:mod:`spcp.models.networks`,
:mod:`spcp.models.classical`) in :data:`spcp.models.base.REGISTRY`; ``load_model`` reads a
folder written by :meth:`spcp.models.base.ColorModel.save` without executing code.
"""
from __future__ import annotations

import os
from pathlib import Path
from typing import Any

import numpy as np

from spcp._plumbing.errors import InputError
from spcp._plumbing.validate import clean, read_json
from spcp.ingest.palette import Palette, checked_paints
from spcp.ingest.schema import Normalization
from spcp.models import classical as _classical  # noqa: F401  (registers lr, adaboost, rf, svr)
from spcp.models import km as _km  # noqa: F401  (registers km)
from spcp.models import networks as _networks  # noqa: F401  (registers spcp-ann, mlp, mlp-pso)
from spcp.models.base import (FORMAT, HP_LIMITS, MAX_CLASSES, MAX_NETWORK_PARAMETERS, META,
                              REGISTRY, WEIGHTS, ColorModel, check_normalization, file_sha256)
from spcp.models.protocol import MODEL_KINDS


def make_model(kind: str, n_classes: int, *, normalization: Normalization | None = None,
               palette: Palette | None = None, **hyperparameters: Any) -> ColorModel:
    """A new, unfitted model of ``kind`` (one of ``REGISTRY``: spcp-ann, mlp, mlp-pso, lr,
    adaboost, rf, svr, km)."""
    if kind not in REGISTRY:
        raise InputError("kind", f"unknown model '{kind}' (known: {', '.join(MODEL_KINDS)})")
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
    if not folder.is_dir():
        raise InputError(folder, "no such model folder" if not folder.exists() else
                         "not a model folder (a file)")
    if not meta_path.exists():
        raise InputError(folder, f"not a model folder (no {META})")
    meta = read_json(meta_path, what=f"a {FORMAT} model file", allow_nan=True)
    if not isinstance(meta, dict) or meta.get("format") != FORMAT:
        raise InputError(meta_path, f"not a {FORMAT} model file")
    kind = meta.get("kind")
    if not isinstance(kind, str) or kind not in REGISTRY:
        raise InputError(meta_path, f"unknown model kind {kind!r}")
    n_classes = meta.get("n_classes")
    if isinstance(n_classes, bool) or not isinstance(n_classes, int) \
            or not 1 <= n_classes <= MAX_CLASSES:
        raise InputError(meta_path, f"n_classes must be an integer in [1, {MAX_CLASSES}], "
                                    f"got {n_classes!r}")
    hp = meta.get("hyperparameters")
    if not isinstance(hp, dict):
        raise InputError(meta_path, "hyperparameters must be an object")
    _check_hyperparameters(kind, hp, n_classes, meta_path)
    norm = meta.get("normalization")
    if norm is not None:
        check_normalization(norm, meta_path)
    paints = meta.get("palette", {}).get("paints") if isinstance(meta.get("palette"), dict) \
        else None
    paints = checked_paints(paints, meta_path)
    if max(paints.values()) + 1 > n_classes:
        raise InputError(meta_path, f"palette codes reach {max(paints.values())}, beyond "
                                    f"n_classes {n_classes}")
    weights = folder / WEIGHTS
    if not weights.is_file():
        raise InputError(weights, "missing")
    expected = meta.get("weights", {}).get("sha256") if isinstance(meta.get("weights"), dict) \
        else None
    if not isinstance(expected, str):
        raise InputError(meta_path, "no weights checksum")
    try:
        digest = file_sha256(weights)
    except OSError as e:
        raise InputError(weights, f"cannot read ({e.strerror or type(e).__name__})") from None
    if digest != expected:
        raise InputError(weights, "checksum mismatch (truncated, corrupt or from another model)")
    try:
        arrays = load_file(str(weights))
    except Exception as e:
        raise InputError(weights, f"not a safetensors file ({clean(str(e))[:80]})") from None
    for name, a in arrays.items():
        if a.dtype.kind in "fc" and not np.isfinite(a).all():
            raise InputError(weights, f"array {name} holds NaN or infinite values")
    try:
        model = REGISTRY[kind](n_classes, normalization=_norm_from_dict(norm),
                               palette=Palette(paints), **hp)
        model.load_arrays(arrays)
    except Exception as e:  # any inconsistency in a foreign file is bad input, not a crash
        first = clean(str(e).strip().splitlines()[0] if str(e).strip() else "")[:160]
        raise InputError(folder, f"corrupt model ({type(e).__name__}: {first})") from None
    model.history = meta.get("history") or {}
    model.fitted = True
    return model


def _check_hyperparameters(kind: str, hp: dict, n_classes: int, source: Path) -> None:
    """Refuse unknown keys, non-finite numbers and sizes beyond :data:`HP_LIMITS`."""
    cls = REGISTRY[kind]
    unknown = sorted(set(hp) - set(cls.DEFAULTS))
    if unknown:
        raise InputError(source, f"unknown hyperparameters for {kind}: {', '.join(unknown)}")

    def check(key: str, v: object) -> None:
        if isinstance(v, bool) or v is None or isinstance(v, str):
            return
        if isinstance(v, (int, float)):
            if not np.isfinite(v):
                raise InputError(source, f"hyperparameter {key} is not finite")
            lim = HP_LIMITS.get(key)
            if lim is not None and not 0 <= v <= lim:
                raise InputError(source, f"hyperparameter {key} = {v!r} is outside [0, {lim:g}]")
        elif isinstance(v, list):
            if len(v) > 64:
                raise InputError(source, f"hyperparameter {key} has {len(v)} entries (limit 64)")
            for x in v:
                check(key, x)
        elif isinstance(v, dict):
            for k2, x in v.items():
                check(f"{key}.{k2}", x)
        else:
            raise InputError(source, f"hyperparameter {key} has type {type(v).__name__}")

    for key, v in hp.items():
        check(key, v)
        _check_type(key, v, cls.DEFAULTS[key], source)
    merged = {**cls.DEFAULTS, **hp}
    est = 0.0
    if kind == "spcp-ann":  # Eq. 15-21 layer sizes
        w, h = float(merged["width"]), float(merged["hidden"])
        est = 3 * merged["branch_layers"] * w * w + (2 * w + n_classes) * h \
            + merged["blocks"] * merged["block_layers"] * h * h
    elif isinstance(merged.get("hidden"), list):
        sizes = [4.0 + n_classes] + [float(x) for x in merged["hidden"]] + [3.0]
        est = sum(a * b for a, b in zip(sizes, sizes[1:]))
    if est > MAX_NETWORK_PARAMETERS:
        raise InputError(source, f"hyperparameters ask for about {est:.3g} network weights "
                                 f"(limit {MAX_NETWORK_PARAMETERS:g})")


#: the type of hyperparameters whose default is None (set once a model is fitted)
_NONE_DEFAULT_TYPES: dict[str, type] = {"hidden": int, "lr": float, "max_train": int,
                                        "pso_result": dict}


def _is_int(v: object) -> bool:
    return isinstance(v, int) and not isinstance(v, bool)


def _is_number(v: object) -> bool:
    return isinstance(v, (int, float)) and not isinstance(v, bool)


def _check_type(key: str, v: object, default: object, source: Path) -> None:
    """Refuse a hyperparameter whose type is not its default's (an edited model.json:
    ``"width": [64]`` or ``"blocks": "4"`` would fail deep inside torch or numpy)."""
    if default is None:
        want = _NONE_DEFAULT_TYPES.get(key)
        ok = v is None or want is None or (
            _is_int(v) if want is int else _is_number(v) if want is float
            else isinstance(v, want))
        kind = "null or " + {int: "a whole number", float: "a number",
                             dict: "an object"}.get(want or dict, "a value")
    elif isinstance(default, bool):
        ok, kind = isinstance(v, bool), "true or false"
    elif isinstance(default, int):
        ok, kind = _is_int(v), "a whole number"
    elif isinstance(default, float):
        ok, kind = _is_number(v), "a number"
    elif isinstance(default, str):
        ok, kind = isinstance(v, str), "a string"
    elif isinstance(default, list):
        item_int = all(_is_int(x) for x in default)
        ok = isinstance(v, list) and len(v) in ((len(default),) if len(default) == 2 else
                                                range(1, 65)) \
            and all(_is_int(x) if item_int else _is_number(x) for x in v)
        kind = (f"a list of {'whole numbers' if item_int else 'numbers'}"
                + (" (two)" if len(default) == 2 else ""))
    else:  # pragma: no cover - every default is one of the above
        ok, kind = True, ""
    if not ok:
        raise InputError(source, f"hyperparameter {key} must be {kind}, got {v!r}")


def _norm_from_dict(d: dict | None) -> Normalization | None:
    return None if d is None else Normalization.from_dict(d)
