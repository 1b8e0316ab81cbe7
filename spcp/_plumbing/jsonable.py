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
