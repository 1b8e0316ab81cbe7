"""Interactive viewers and the trajectory editor (ipywidgets + meshcat).

Names load on first use, so ``python -m widgets.server`` (the meshcat server) and headless
imports stay light.
"""
from __future__ import annotations

import importlib

_EXPORTS = {
    "TrajectoryEditor": "widgets.editor",
    "EditorCase": "widgets.state",
    "get_viewer": "widgets.viewer",
    "stop_viewer": "widgets.viewer",
}

__all__ = sorted(_EXPORTS)


def __getattr__(name: str):
    if name in _EXPORTS:
        return getattr(importlib.import_module(_EXPORTS[name]), name)
    raise AttributeError(f"module 'widgets' has no attribute {name!r}")
