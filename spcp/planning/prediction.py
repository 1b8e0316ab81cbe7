"""Fast predicted color for fixed base colors: the model tabulated over thickness.

While a trajectory is optimized (or edited) the base color and the paint of every point stay
fixed; only the simulated thickness changes. :class:`Predictor` therefore asks the model once
per distinct base color for its color at a ladder of thicknesses and afterwards answers any
number of thickness fields (a whole population at once) by linear interpolation in that table.

The ladder is placed where the model's color bends: nodes are added one at a time where
linear interpolation of the model (for a few representative bases, on a fine grid) errs most.
A Kubelka-Munk-like curve bends near zero thickness and saturates beyond the hiding
thickness, so most nodes land in the first microns; a ReLU network's kinks get a node each.
Measured against the model this is an order of magnitude more accurate than a fixed
quadratic ladder of the same size (see docs/optimization.md).

Several paint passes (a sequence of paints, each pass's predicted color the base of the next)
tabulate jointly: the table of pass ``j`` is indexed by the thicknesses of passes ``1..j`` and
interpolated multilinearly, so the color of a stack of layers is one table look-up too.

:func:`predict_colors` is the direct (untabulated) path: features (Eq. 14) from base color,
thickness normalized with the model's dataset ``Normalization`` (Eq. 11) and the paint's class,
then ``model.predict``. The table is built with it and tested against it.
"""
from __future__ import annotations

import os
import threading
from concurrent.futures import ThreadPoolExecutor
from typing import Any, Sequence

import numpy as np

from spcp._plumbing.errors import InputError
from spcp._plumbing.progress import pbar
from spcp.models.protocol import ColorModel

#: rows per model call while tabulating (bounds the feature matrix to a few tens of MB)
_CHUNK_ROWS = 262_144
#: tabulate every distinct base color directly up to this many model rows ...
EXACT_ROWS = 200_000
#: ... beyond that, on a lattice in RGB with this spacing, interpolated trilinearly
RGB_STEP = 1.0 / 32.0
#: bins of the look-up grid that turns a thickness into its table cell
_LUT_BINS = 1 << 16
#: the per-cell coefficient layout (fastest) while it needs at most this much memory
_COEF_BYTES = 512 * 2 ** 20
_POOL: ThreadPoolExecutor | None = None
_POOL_LOCK = threading.Lock()


def _look_up_threads() -> int:
    """Threads for the blocked color look-up: ``OMP_NUM_THREADS`` when set (as the BLAS
    products use), else the machine's cores."""
    cores = os.cpu_count() or 1
    try:
        wanted = int(os.environ.get("OMP_NUM_THREADS") or cores)
    except ValueError:
        wanted = cores
    return max(1, min(wanted, cores))


def _pool() -> ThreadPoolExecutor:
    global _POOL
    with _POOL_LOCK:
        if _POOL is None:
            _POOL = ThreadPoolExecutor(max_workers=_look_up_threads(),
                                       thread_name_prefix="spcp-colors")
        return _POOL


#: thickness values (points x individuals) per block of the coefficient look-up: its
#: gathered (block, 4 x 3) float32 coefficients then fit in a core's L2 cache
_BLOCK_ELEMENTS = 16384
#: fine grid (points, quadratically spaced) and representative bases for node placement
_FINE = 1001
_REPRESENTATIVES = 16
#: the second node, as a share of the table's span (``predict_painted`` is continuous from the
#: bare base at 0, linear up to the model's thin-film scale, so this node costs nothing)
_FIRST_FILM = 1e-9


def _paint_class(model: ColorModel, paint: str | int) -> int:
    if isinstance(paint, (int, np.integer)):
        if not 0 <= int(paint) < model.n_classes:
            raise InputError("paint", f"paint class {paint} outside [0, {model.n_classes})")
        return int(paint)
    return model.palette.code(paint, source="paint")


def predict_colors(model: ColorModel, base_rgb: np.ndarray, thickness_um: np.ndarray,
                   paint: str | int) -> np.ndarray:
    """The model's painted color, directly (no table).

    Uses the model's own ``predict_painted``: features (Eq. 14) with the thickness normalized
    by the dataset's min/max (Eq. 11) and clipped to the training range (a film thicker than
    any the model saw shows the color at the largest one), and the base color itself where
    the thickness is 0.

    Args:
        model: a fitted ``spcp.models`` model.
        base_rgb: (N, 3) base color in [0, 1].
        thickness_um: (N,) simulated thickness, um.
        paint: paint name (looked up in the model's palette) or class code.

    Returns:
        (N, 3) float64 predicted color in [0, 1].
    """
    if getattr(model, "normalization", None) is None:
        raise InputError("model", "the model carries no thickness normalization")
    code = _paint_class(model, paint)
    base = np.asarray(base_rgb, dtype=np.float64).reshape(-1, 3)
    t = np.asarray(thickness_um, dtype=np.float64).reshape(-1)
    return np.asarray(model.predict_painted(base, t, code), dtype=np.float64)


def _predict_rows(model: ColorModel, base: np.ndarray, nodes_um: np.ndarray, paint: str | int,
                  bar: Any) -> np.ndarray:
    """(B, G, 3): the model at every (base, node) pair, in bounded chunks."""
    g = len(nodes_um)
    n_rows = len(base) * g
    out = np.empty((n_rows, 3))
    t_all = np.tile(nodes_um, len(base))
    for lo in range(0, n_rows, _CHUNK_ROWS):
        hi = min(n_rows, lo + _CHUNK_ROWS)
        out[lo:hi] = predict_colors(model, base[np.arange(lo, hi) // g], t_all[lo:hi], paint)
        if bar is not None:
            bar.update(hi - lo)
    return out.reshape(len(base), g, 3)


def _lattice(base: np.ndarray, rgb_step: float) -> tuple[np.ndarray, np.ndarray]:
    """The lattice's low corner (3,) and its nodes per axis (3,) over the bases' box."""
    lo = np.floor(base.min(axis=0) / rgb_step) * rgb_step
    n_ax = np.maximum(np.ceil((base.max(axis=0) - lo) / rgb_step - 1e-9).astype(int), 1) + 1
    return lo, n_ax


def _direct(base: np.ndarray, g: int, n_ax: np.ndarray, exact_rows: int) -> bool:
    return len(base) * g <= exact_rows or int(np.prod(n_ax)) >= len(base)


def tabulated_rows(base_rgb: np.ndarray, n_nodes: int, *, rgb_step: float = RGB_STEP,
                   exact_rows: int = EXACT_ROWS) -> int:
    """How many model rows :func:`tabulate` asks for (a progress bar's total)."""
    base = np.asarray(base_rgb, dtype=np.float64).reshape(-1, 3)
    _, n_ax = _lattice(base, rgb_step)
    return int((len(base) if _direct(base, n_nodes, n_ax, exact_rows) else int(np.prod(n_ax)))
               * n_nodes)


def tabulate(model: ColorModel, base_rgb: np.ndarray, nodes_um: np.ndarray, paint: str | int, *,
             rgb_step: float = RGB_STEP, exact_rows: int = EXACT_ROWS, bar: Any = None
             ) -> np.ndarray:
    """The model's color for each base color at each tabulated thickness.

    Few bases (``B * G <= exact_rows``) are tabulated directly. Many bases (a noisy capture,
    or the colors a previous pass can leave) are tabulated on a lattice of spacing
    ``rgb_step`` spanning their bounding box and interpolated trilinearly; whichever of the
    two needs fewer model rows is used. The lattice keeps the cost independent of the number
    of points; its error against the model is measured in ``tests/test_prediction.py``.

    Args:
        model: fitted model (see :func:`predict_colors`).
        base_rgb: (B, 3) base colors in [0, 1].
        nodes_um: (G,) thicknesses, um.
        paint: paint name or class code.
        rgb_step: lattice spacing, in color units.
        exact_rows: the direct-tabulation budget, model rows.
        bar: optional tqdm bar advanced by model rows.

    Returns:
        (B, G, 3) float64 colors.
    """
    base = np.asarray(base_rgb, dtype=np.float64)
    g = len(nodes_um)
    lo, n_ax = _lattice(base, rgb_step)
    if _direct(base, g, n_ax, exact_rows):
        return _predict_rows(model, base, nodes_um, paint, bar)
    axes = [lo[i] + rgb_step * np.arange(n_ax[i]) for i in range(3)]
    grid = np.stack(np.meshgrid(*axes, indexing="ij"), axis=-1).reshape(-1, 3)
    lattice = _predict_rows(model, grid, nodes_um, paint, bar).reshape(*n_ax, g, 3)
    from scipy import sparse

    u = (base - lo) / rgb_step
    i = np.clip(np.floor(u).astype(np.int64), 0, n_ax - 2)
    f = np.clip(u - i, 0.0, 1.0)
    # trilinear weights as a sparse (B, lattice) matrix: 8 entries per base
    cols, vals = [], []
    for corner in range(8):
        bits = [(corner >> a) & 1 for a in range(3)]
        vals.append(np.prod([f[:, a] if bits[a] else 1.0 - f[:, a] for a in range(3)], axis=0))
        cols.append(np.ravel_multi_index(tuple(i[:, a] + bits[a] for a in range(3)), n_ax))
    W = sparse.csr_matrix((np.concatenate(vals), (np.tile(np.arange(len(base)), 8),
                                                  np.concatenate(cols))),
                          shape=(len(base), int(np.prod(n_ax))))
    return np.asarray(W @ lattice.reshape(-1, g * 3)).reshape(len(base), g, 3)


def adaptive_nodes(model: ColorModel, base_rgb: np.ndarray, paint: str | int,
                   thickness_max_um: float, levels: int) -> np.ndarray:
    """A ladder of ``levels`` thicknesses 0..max where linear interpolation errs least.

    Greedy refinement on a fine grid (quadratically spaced, denser toward thin films): start
    from the ends and repeatedly add the fine-grid thickness where the interpolated color of
    the representative bases is farthest from the model's. The result follows the model's
    bends, including a ReLU network's kinks (a node on a kink removes its error), and spends
    few nodes where the color has saturated. The first node is 0 (the bare base color), the
    second the grid's thinnest film (``_FIRST_FILM`` of the span).

    Args:
        model: fitted model; base_rgb: (R, 3) representative base colors.
        paint: paint name or class code; thickness_max_um: the last node, um.
        levels: number of nodes (>= 3).

    Returns:
        (levels,) float64 increasing thicknesses, first 0, last ``thickness_max_um``.
    """
    u = np.linspace(0.0, 1.0, _FINE) ** 2
    t = thickness_max_um * (_FIRST_FILM + (1.0 - _FIRST_FILM) * u)
    c = _predict_rows(model, np.asarray(base_rgb, dtype=np.float64), t, paint, None)
    chosen = np.zeros(len(t), dtype=bool)
    chosen[[0, -1]] = True
    for _ in range(max(0, levels - 3)):  # a loop over nodes (tens), each vectorized
        idx = np.flatnonzero(chosen)
        j = np.clip(np.searchsorted(idx, np.arange(len(t)), side="right") - 1, 0,
                    len(idx) - 2)
        lo, hi = idx[j], idx[j + 1]
        w = ((t - t[lo]) / (t[hi] - t[lo]))[None, :, None]
        err = np.abs(c[:, lo] + w * (c[:, hi] - c[:, lo]) - c).max(axis=(0, 2))
        err[chosen] = -1.0
        if err.max() <= 0:
            break
        chosen[int(np.argmax(err))] = True
    nodes = np.concatenate([[0.0], t[chosen]])
    if len(nodes) < levels:  # a model linear in thickness: pad uniformly
        extra = np.linspace(t[0], thickness_max_um, levels - len(nodes) + 2)[1:-1]
        nodes = np.sort(np.concatenate([nodes, extra]))
    nodes[-1] = thickness_max_um
    return nodes


def _representatives(colors: np.ndarray, k: int) -> np.ndarray:
    """Up to ``k`` colors spread over the set (quantiles of brightness), deterministic."""
    order = np.argsort(colors.sum(axis=1), kind="stable")
    pick = order[np.unique(np.linspace(0, len(order) - 1, min(k, len(order))).astype(int))]
    return np.asarray(colors[pick])


class Predictor:
    """Predicted color of fixed points as a function of their film thickness(es).

    Args:
        model: a fitted ``spcp.models`` model (see :func:`predict_colors`).
        base_rgb: (N, 3) base (unpainted) color of every point, in [0, 1].
        paints: one paint name, or a sequence of paints sprayed in order (passes).
        thickness_max_um: the largest thickness tabulated, per pass (scalar or one per pass);
            larger thicknesses are clamped to it.
        levels: table nodes per pass; default 33 for one pass, 25 per pass for several.
        rgb_step: lattice spacing in base-color space when the bases are too many to ask the
            model about each one (see :func:`tabulate`).
        exact_rows: ask the model about every base color directly up to this many rows.
        show_progress: a progress bar while tabulating.

    Calling it with ``thickness_um`` of shape (..., N) (one paint) or (L, ..., N) (L passes)
    returns (..., N, 3) float32 colors.
    """

    def __init__(self, model: ColorModel, base_rgb: np.ndarray,
                 paints: str | int | Sequence[str | int],
                 *, thickness_max_um: float | Sequence[float], levels: int | None = None,
                 rgb_step: float = RGB_STEP, exact_rows: int = EXACT_ROWS,
                 show_progress: bool = True):
        self.single = isinstance(paints, (str, int, np.integer))
        self.paints: list[str | int] = ([paints] if isinstance(paints, (str, int, np.integer))
                                        else list(paints))
        if not self.paints:
            raise InputError("paints", "no paint given")
        n_pass = len(self.paints)
        for p in self.paints:
            _paint_class(model, p)  # unknown paint -> InputError before any work
        base = np.asarray(base_rgb, dtype=np.float64)
        if base.ndim != 2 or base.shape[1] != 3 or len(base) == 0:
            raise InputError("base_rgb", f"need (N, 3) base colors, got {base.shape}")
        if not np.all(np.isfinite(base)):
            raise InputError("base_rgb", "base colors are not finite")
        t_max = np.broadcast_to(np.asarray(thickness_max_um, dtype=np.float64), (n_pass,))
        if not np.all(np.isfinite(t_max)) or np.any(t_max <= 0):
            raise InputError("thickness_max_um", f"must be > 0, got {thickness_max_um}")
        if levels is None:
            levels = 33 if n_pass == 1 else 25
        if levels < 3:
            raise InputError("levels", f"need at least 3 table levels, got {levels}")
        if not 0 < rgb_step <= 1:
            raise InputError("rgb_step", f"must be in (0, 1], got {rgb_step}")
        self.rgb_step = float(rgb_step)
        self.exact_rows = int(exact_rows)
        self.n_points = len(base)
        self.levels = int(levels)
        # one table row per distinct base color
        self.base_unique, self.inverse = np.unique(base, axis=0, return_inverse=True)
        self.inverse = self.inverse.reshape(-1).astype(np.int64)
        self.nodes_um: list[np.ndarray] = []
        self.table = self._tabulate(model, t_max, show_progress)  # (U, G, .., G, 3) float32
        self._prepare_lookup()

    def _tabulate(self, model: ColorModel, t_max: np.ndarray, show_progress: bool) -> np.ndarray:
        u, g = len(self.base_unique), self.levels
        colors = self.base_unique.astype(np.float64)  # (U * G^j, 3): bases of the next pass
        reps = _representatives(colors, _REPRESENTATIVES)
        bar = pbar(desc="tabulating colors", unit="row") if show_progress else None
        try:
            for j, paint in enumerate(self.paints):
                nodes = adaptive_nodes(model, reps, paint, float(t_max[j]), g)
                self.nodes_um.append(nodes)
                if bar is not None:  # a later pass's rows are known once the one before ran
                    bar.total = (bar.total or 0) + tabulated_rows(
                        colors, g, rgb_step=self.rgb_step, exact_rows=self.exact_rows)
                    bar.refresh()
                nxt = tabulate(model, colors, nodes, paint, rgb_step=self.rgb_step,
                               exact_rows=self.exact_rows, bar=bar)
                # the next pass's representatives: this pass's colors over its ladder
                reps = _representatives(_predict_rows(model, reps, nodes[::4], paint, None)
                                        .reshape(-1, 3), _REPRESENTATIVES)
                colors = nxt.reshape(-1, 3)
        finally:
            if bar is not None:
                bar.close()
        return colors.reshape((u,) + (g,) * len(self.paints) + (3,)).astype(np.float32)

    def _prepare_lookup(self) -> None:
        g = self.levels
        # Each thickness's fractional cell coordinate u = i + frac comes from a uniform fine
        # grid of _LUT_BINS bins over the table's span, linear within a bin: exact except in
        # the few bins a node falls inside, whose width is 1/_LUT_BINS of the span (the
        # first of them blends the bare base into the thinnest film).
        self._u_lut, self._du_lut, self._lut_scale = [], [], []
        for nodes in self.nodes_um:
            edges = np.linspace(0.0, nodes[-1], _LUT_BINS + 1)
            i = np.clip(np.searchsorted(nodes, edges, side="right") - 1, 0, g - 2)
            u = i + np.clip((edges - nodes[i]) / np.maximum(nodes[i + 1] - nodes[i], 1e-300),
                            0.0, 1.0)
            self._u_lut.append(u[:-1].astype(np.float32))
            self._du_lut.append(np.diff(u).astype(np.float32))
            self._lut_scale.append(np.float32(_LUT_BINS / nodes[-1]))
        t = self.table
        n_pass = len(self.paints)
        cells = (g - 1) ** n_pass
        if n_pass <= 2 and len(t) * cells * 3 * 2 ** n_pass * 4 <= _COEF_BYTES:
            # per cell, the multilinear form's coefficient colors, gathered at once:
            # one pass [c0, c1 - c0]; two passes [c00, c10 - c00, c01 - c00, c11 - c10 - c01
            # + c00] (first index: pass 1)
            if n_pass == 1:
                coef = [t[:, :-1], t[:, 1:] - t[:, :-1]]
            else:
                c00, c10 = t[:, :-1, :-1], t[:, 1:, :-1]
                c01, c11 = t[:, :-1, 1:], t[:, 1:, 1:]
                coef = [c00, c10 - c00, c01 - c00, c11 - c10 - c01 + c00]
            self._coef: np.ndarray | None = np.ascontiguousarray(np.stack(coef, axis=-2)).reshape(
                len(t) * cells, -1)
        else:
            self._coef = None

    def _locate(self, j: int, t: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        # The same float32 operations, in the same order, as written plainly
        #   b = clip(t * scale, 0, hi); u = u_lut[b] + (b - int(b)) * du_lut[b]
        #   i = min(int(u), G - 2); frac = min(u - i, 1)
        # but in place: fewer (N, P) temporaries (bitwise the same result).
        b = np.multiply(t.astype(np.float32, copy=False), self._lut_scale[j])
        np.clip(b, 0.0, np.float32(_LUT_BINS * (1 - 1e-7)), out=b)
        bi = b.astype(np.int32)
        # (float32 - int32 would promote to float64: subtract float32 copies)
        frac = bi.astype(np.float32)
        np.subtract(b, frac, out=frac)
        frac *= np.take(self._du_lut[j], bi)
        u = np.take(self._u_lut[j], bi)
        u += frac
        i = u.astype(np.int32)
        np.minimum(i, self.levels - 2, out=i)
        np.subtract(u, i.astype(np.float32), out=frac)
        np.minimum(frac, np.float32(1.0), out=frac)
        return i, frac

    def __call__(self, thickness_um: np.ndarray) -> np.ndarray:
        """Colors (..., N, 3) float32 for thickness (..., N) um, or (L, ..., N) for L passes."""
        t = np.asarray(thickness_um)
        if self.single:
            t = t[None]
        if t.ndim < 2 or t.shape[0] != len(self.paints) or t.shape[-1] != self.n_points:
            raise ValueError(f"thickness shape {np.shape(thickness_um)} does not match "
                             f"{len(self.paints)} pass(es) over {self.n_points} points")
        lead = t.shape[1:-1]
        flat = t.reshape(len(self.paints), -1, self.n_points)
        out = self.colors_points_first(np.ascontiguousarray(flat.transpose(0, 2, 1)))
        return np.ascontiguousarray(out.transpose(1, 0, 2)).reshape(lead + (self.n_points, 3))

    def colors_points_first(self, thickness_um: np.ndarray) -> np.ndarray:
        """The same look-up in points-major layout, for callers that keep it (the optimizer).

        Args:
            thickness_um: (L, N, P) um (L passes; L = 1 for one paint), C-contiguous.

        Returns:
            (N, P, 3) float32 colors. Walking the table point by point keeps each point's
            block in cache while all P individuals read it (about twice as fast as (P, N)).
        """
        t = thickness_um
        n_pass = len(self.paints)
        if self._coef is not None:
            # in blocks of points, so that each block's gathered coefficients stay in cache
            # (elementwise: the same arithmetic as one pass over all points)
            # (elementwise, so the blocks run on the pool's threads, numpy releasing the
            # GIL, with the same result as one after another)
            n = t.shape[1]
            out = np.empty(t.shape[1:] + (3,), dtype=np.float32)
            step = max(1, _BLOCK_ELEMENTS // max(1, int(np.prod(t.shape[2:]))))

            def block(a: int) -> None:
                self._coef_colors(t[:, a:a + step], self.inverse[a:a + step], out[a:a + step])

            starts = range(0, n, step)
            if len(starts) > 1 and _look_up_threads() > 1:
                list(_pool().map(block, starts))
            else:
                for a in starts:
                    block(a)
            return out
        located = [self._locate(j, t[j]) for j in range(n_pass)]
        row = self.inverse[:, None]
        return self._corner_colors(located, row, t.shape[1:])

    def _coef_colors(self, t: np.ndarray, inverse: np.ndarray, out: np.ndarray) -> None:
        """Colors (n, P, 3) into ``out`` for thickness (L, n, P) of points with table rows
        ``inverse`` (n,), from the per-cell coefficients (one or two passes)."""
        g = self.levels
        n_pass = len(self.paints)
        assert self._coef is not None
        located = [self._locate(j, t[j]) for j in range(n_pass)]
        cell = located[0][0] if n_pass == 1 else located[0][0] * (g - 1) + located[1][0]
        cell += (inverse * (g - 1) ** n_pass)[:, None].astype(cell.dtype)
        c = np.take(self._coef, cell, axis=0)
        f1 = located[0][1][..., None]
        # c0 + f1 c1 (+ f2 (c2 + f1 c3)), operation for operation, in place
        np.multiply(f1, c[..., 3:6], out=out)
        out += c[..., :3]
        if n_pass == 2:
            f2 = located[1][1][..., None]
            tmp = np.multiply(f1, c[..., 9:])
            tmp += c[..., 6:9]
            tmp *= f2
            out += tmp

    def _corner_colors(self, located: Any, row: np.ndarray, shape: tuple[int, ...]
                       ) -> np.ndarray:
        g = self.levels
        n_pass = len(self.paints)
        table = self.table.reshape(-1, 3)
        stride = [g ** (n_pass - 1 - j) for j in range(n_pass)]
        base_idx = row * g ** n_pass + sum(i * s for (i, _), s in zip(located, stride))
        out = np.zeros(shape + (3,), dtype=np.float32)
        for corner in range(2 ** n_pass):  # multilinear: 2 corners per pass
            offset = 0
            w = np.ones(shape, dtype=np.float32)
            for j, (_, frac) in enumerate(located):
                if (corner >> j) & 1:
                    offset += stride[j]
                    w *= frac
                else:
                    w *= 1.0 - frac
            out += w[..., None] * np.take(table, base_idx + offset, axis=0)
        return out
