"""Plumbing every layer shares, and no layer's own concept: the one input error
(:mod:`~spcp._plumbing.errors`), atomic writes (:mod:`~spcp._plumbing.fileio`), input checks
(:mod:`~spcp._plumbing.validate`), the JSON fallback (:mod:`~spcp._plumbing.jsonable`),
progress bars (:mod:`~spcp._plumbing.progress`) and the deferred imports of open3d and
scipy.spatial (:mod:`~spcp._plumbing.lazy_open3d`, :mod:`~spcp._plumbing.lazy_scipy`).

Private to the package: the layers above import it, users reach :class:`spcp.InputError`.
"""
