"""``from scipy.spatial import cKDTree`` without what else scipy imports with it, until asked.

The library takes one thing from scipy.spatial, the kd-tree. The package's ``__init__`` also
imports qhull, the Voronoi and plotting helpers, ``distance`` (and with it scipy.special) and
``transform``: about half of what ``import scipy.spatial`` costs (0.15-0.3 s of ``spcp
simulate``, issue 12). After :func:`defer_spatial`, the first ``import scipy.spatial`` gives a
module whose ``cKDTree`` comes from ``scipy.spatial._ckdtree`` alone; reading any other
attribute (``scipy.spatial.Delaunay``, ``dir()``) runs the real ``__init__`` into that same
module object, so code that uses the rest of scipy.spatial sees no difference. Submodules
(``import scipy.spatial.distance``) import as usual.

The kd-tree still imports scipy.sparse, whose array-API layer runs ``from numpy import *``,
and numpy 2 lists ``f2py`` (the Fortran wrapper generator, 0.04-0.1 s to import, with
charset_normalizer) in ``__all__``. :func:`defer_spatial` also puts a stand-in for
``numpy.f2py`` in place that imports the real module on its first attribute read.
"""
from __future__ import annotations

import importlib
import importlib.abc
import importlib.machinery
import sys
import threading
from types import ModuleType

_NAME = "scipy.spatial"
#: attributes served from one submodule without running the package's __init__
_DIRECT = {"cKDTree": "scipy.spatial._ckdtree"}
_LOCK = threading.RLock()


class _DeferredSpatial(ModuleType):
    """``scipy.spatial`` before its ``__init__`` has run (see module doc)."""

    def __getattr__(self, attr: str) -> object:
        if attr.startswith("_") and attr not in _DIRECT:
            # dunders: import machinery probing; private names: ``from . import _qhull``
            # inside a submodule asks the parent first, then imports the submodule
            raise AttributeError(attr)
        where = _DIRECT.get(attr)
        if where is not None:
            value = getattr(importlib.import_module(where), attr)
            setattr(self, attr, value)
            return value
        _materialize(self)
        return getattr(self, attr)

    def __dir__(self) -> list[str]:
        _materialize(self)
        return dir(self)


def _materialize(module: ModuleType) -> None:
    """Run the real ``scipy/spatial/__init__.py`` into ``module`` (once)."""
    with _LOCK:
        loader = module.__dict__.pop("_spcp_real_loader", None)
        if type(module) is _DeferredSpatial:
            module.__class__ = ModuleType  # type: ignore[assignment]
        if loader is not None:
            loader.exec_module(module)


class _Loader(importlib.abc.Loader):
    def __init__(self, real: importlib.abc.Loader) -> None:
        self.real = real

    def create_module(self, spec: importlib.machinery.ModuleSpec) -> None:
        return None  # the default module object

    def exec_module(self, module: ModuleType) -> None:
        module.__dict__["_spcp_real_loader"] = self.real
        module.__class__ = _DeferredSpatial


class _Finder(importlib.abc.MetaPathFinder):
    def find_spec(self, fullname: str, path, target=None):  # type: ignore[no-untyped-def]
        if fullname != _NAME:
            return None
        spec = importlib.machinery.PathFinder.find_spec(fullname, path)
        if spec is None or spec.loader is None:
            return None
        spec.loader = _Loader(spec.loader)  # type: ignore[arg-type]
        return spec


_FINDER = _Finder()
_F2PY = "numpy.f2py"


class _DeferredF2py(ModuleType):
    """``numpy.f2py`` until one of its attributes is read (see module doc)."""

    def _real(self) -> ModuleType:
        with _LOCK:
            if sys.modules.get(_F2PY) is self:
                del sys.modules[_F2PY]
            real = importlib.import_module(_F2PY)
            numpy = sys.modules["numpy"]
            if getattr(numpy, "f2py", None) is self:
                numpy.f2py = real  # type: ignore[attr-defined]
        return real

    def __getattr__(self, attr: str) -> object:
        if attr.startswith("__") and attr.endswith("__"):
            raise AttributeError(attr)
        return getattr(self._real(), attr)

    def __dir__(self) -> list[str]:
        return dir(self._real())


def _defer_f2py() -> None:
    import importlib.util

    import numpy

    if _F2PY in sys.modules or "f2py" in vars(numpy):
        return
    spec = importlib.util.find_spec(_F2PY)  # numpy is imported: this reads no f2py code
    if spec is None:
        return
    stub = _DeferredF2py(_F2PY)
    stub.__spec__ = spec
    stub.__path__ = list(spec.submodule_search_locations or [])
    sys.modules[_F2PY] = stub
    numpy.f2py = stub  # type: ignore[attr-defined]  # so numpy's __getattr__ is not asked


def defer_spatial() -> None:
    """Make the next ``import scipy.spatial`` defer everything but ``cKDTree``, and
    ``numpy.f2py`` wait for its first use (module doc).

    Does nothing for a module imported already; imports numpy, nothing else.
    """
    _defer_f2py()
    if _NAME not in sys.modules and _FINDER not in sys.meta_path:
        sys.meta_path.insert(0, _FINDER)
