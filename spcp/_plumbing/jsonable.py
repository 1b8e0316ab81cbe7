"""One JSON encoding fallback for the project's records (stamps, comparison.json, model.json).

``json.dumps(obj, default=jsonable)`` writes numpy scalars as numbers, arrays as lists and
paths as strings; anything else is a programming error and raises TypeError, so no record
silently holds an object's ``repr``.
"""
from __future__ import annotations

from pathlib import PurePath
from typing import Any

import numpy as np


def jsonable(o: Any) -> Any:
    """``default=`` hook of ``json.dumps``: numpy scalars, arrays and paths; TypeError else."""
    if isinstance(o, np.generic):
        return o.item()
    if isinstance(o, np.ndarray):
        return o.tolist()
    if isinstance(o, PurePath):
        return str(o)
    raise TypeError(f"not JSON serializable: {type(o).__name__}")


def finite_or_none(o: Any) -> Any:
    """``o`` (dicts, lists, tuples, numbers) with every NaN or infinite float as None, so that
    the JSON is strict (no NaN / Infinity literals, which the project's readers refuse)."""
    if isinstance(o, dict):
        return {k: finite_or_none(v) for k, v in o.items()}
    if isinstance(o, (list, tuple)):
        return [finite_or_none(v) for v in o]
    if isinstance(o, (float, np.floating)) and not np.isfinite(o):
        return None
    return o
