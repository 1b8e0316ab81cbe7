"""Color prediction models: SPCP-ANN and the six baselines, behind one interface, with their
training (:mod:`~spcp.models.train`), metrics (:mod:`~spcp.models.metrics`, Eq. 24-25) and
evaluation (:mod:`~spcp.models.evaluation`).

``make_model(kind, n_classes, ...)`` builds one of :data:`MODEL_KINDS`; every model has
``fit``, ``predict``, ``n_parameters``, ``save`` and ``predict_painted``; ``load_model(folder)``
reads a saved model back without executing code. Names load on first use, so importing a
light module of the package (:mod:`~spcp.models.protocol`, :mod:`~spcp.models.gun`) does
not import torch or scikit-learn.
"""
from __future__ import annotations

import importlib
from typing import Any

_EXPORTS = {
    "MODEL_KINDS": "spcp.models.protocol",
    "ColorModel": "spcp.models.base",
    "REGISTRY": "spcp.models.registry",
    "make_model": "spcp.models.registry",
    "load_model": "spcp.models.registry",
}

__all__ = sorted(_EXPORTS)


def __getattr__(name: str) -> Any:
    if name in _EXPORTS:
        return getattr(importlib.import_module(_EXPORTS[name]), name)
    raise AttributeError(f"module 'spcp.models' has no attribute {name!r}")
