"""``import open3d`` without its plotly/dash visualizer, until something asks for it.

open3d's ``__init__`` runs ``import open3d.visualization``, whose ``draw_plotly`` imports
plotly and dash: 0.2-0.7 s of every command that reads a cloud or estimates normals, for a
browser viewer the library never opens. :func:`import_open3d` puts a stand-in for
``open3d.visualization`` in ``sys.modules`` first; the first attribute anyone reads from it
(``o3d.visualization.draw_geometries``, Jupyter's WebRTC switch in open3d's own ``__init__``)
imports the real module and answers from it, so nothing changes for code that uses it.
The compiled parts (``open3d.visualization.gui``, ``rendering``) are not behind the stand-in.
"""
from __future__ import annotations

import importlib
import importlib.util
import os
import sys
from types import ModuleType

_VIS = "open3d.visualization"


class _LazyVisualization(ModuleType):
    """Stands in for ``open3d.visualization`` until one of its attributes is read."""

    def _real(self) -> ModuleType:
        real = sys.modules.get(_VIS)
        if real is None or real is self:
            sys.modules.pop(_VIS, None)
            real = importlib.import_module(_VIS)
            parent = sys.modules.get("open3d")
            if parent is not None:
                parent.visualization = real  # type: ignore[attr-defined]
        return real

    def __getattr__(self, attr: str) -> object:
        if attr.startswith("__") and attr.endswith("__"):
            raise AttributeError(attr)  # import machinery probing (__spec__ is set)
        return getattr(self._real(), attr)

    def __dir__(self) -> list[str]:
        return dir(self._real())


def import_open3d() -> ModuleType:
    """The ``open3d`` module, imported with its Python visualizer deferred (see module doc)."""
    if "open3d" not in sys.modules and _VIS not in sys.modules:
        top = importlib.util.find_spec("open3d")
        where = list(top.submodule_search_locations or []) if top is not None else []
        if where:
            folder = os.path.join(where[0], "visualization")
            stub = _LazyVisualization(_VIS)
            stub.__spec__ = importlib.util.spec_from_file_location(
                _VIS, os.path.join(folder, "__init__.py"), submodule_search_locations=[folder])
            stub.__path__ = [folder]
            stub.__file__ = os.path.join(folder, "__init__.py")
            stub.__package__ = _VIS
            sys.modules[_VIS] = stub
            try:
                import open3d
            except BaseException:
                if sys.modules.get(_VIS) is stub:
                    del sys.modules[_VIS]
                raise
            if not isinstance(getattr(open3d, "visualization", None), ModuleType):
                open3d.visualization = sys.modules[_VIS]  # type: ignore[attr-defined]
    import open3d

    return open3d
