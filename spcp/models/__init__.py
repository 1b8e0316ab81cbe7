"""Color prediction models: SPCP-ANN and the six baselines, behind one interface.

``make_model(kind, n_classes, ...)`` builds one of :data:`MODEL_KINDS`; every model has
``fit``, ``predict``, ``n_parameters``, ``save`` and ``predict_painted``; ``load_model(folder)``
reads a saved model back without executing code.
"""
from spcp.models import classical as _classical  # noqa: F401  (registers lr, adaboost, rf, svr)
from spcp.models import networks as _networks  # noqa: F401  (registers spcp-ann, mlp, mlp-pso)
from spcp.models.base import REGISTRY, ColorModel, load_model, make_model
from spcp.models.features import features
from spcp.schema import MODEL_KINDS

__all__ = ["MODEL_KINDS", "REGISTRY", "ColorModel", "features", "load_model", "make_model"]
