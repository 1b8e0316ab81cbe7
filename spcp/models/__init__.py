"""Color prediction models: SPCP-ANN and the six baselines, behind one interface.

``make_model(kind, n_classes, ...)`` builds one of :data:`MODEL_KINDS`; every model has
``fit``, ``predict``, ``n_parameters``, ``save`` and ``predict_painted``; ``load_model(folder)``
reads a saved model back without executing code.
"""
from spcp.models import classical as _classical  # noqa: F401  (registers lr, adaboost, rf, svr)
from spcp.models import networks as _networks  # noqa: F401  (registers spcp-ann, mlp, mlp-pso)
from spcp.models.base import REGISTRY, ColorModel, load_model, make_model
from spcp.models.features import features

#: every model kind, in the order of the paper's tables
MODEL_KINDS: tuple[str, ...] = ("spcp-ann", "mlp", "mlp-pso", "lr", "adaboost", "rf", "svr")

__all__ = ["MODEL_KINDS", "REGISTRY", "ColorModel", "features", "load_model", "make_model"]
