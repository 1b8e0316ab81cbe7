"""Eq. 26's objectives for a population of control vectors: color error f1 and spray time f2.

``f1(x) = sqrt(mean_j ||color_hat(j) - color_sample(j)||^2)`` over the workpiece's points, the
predicted color coming from the trained model applied to (base color, simulated thickness under
``x``, paint); ``f2(x) = sum_k dt_k``, the whole path's time: Eq. 26 sums every dt_k, the
gun-off moves between the painted spans included (the gun-on time alone is reported beside it,
:meth:`ColorObjective.gun_on_time_s`). Several paint passes are optimized jointly: each pass
has its own control vector (the decision vector is their concatenation), its predicted color
is the next pass's base, and f2 adds up all passes (a pass whose gun never opens is not run
and takes no time).

With film-thickness specs (:mod:`spcp.planning.spec`) the objective also gives the
inequality constraints ``G <= 0`` of the total film over the specs' regions
(:meth:`ColorObjective.evaluate_fg`).

Speed comes from two tables built once per optimization, both checked against the direct path:

- :class:`DepositionTable`: the deposition rate of every path sample onto every point at a few
  nozzle heights (via :func:`spcp.physics.deposition.thickness_um`, one unit-time sample at a
  time); a population's thickness is then one matrix product with the samples' residence times,
  linearly interpolated in height (only heights, speeds and on/off change between individuals).
- :class:`spcp.planning.prediction.Predictor`: the model's color as a function of thickness per
point.

:meth:`ColorObjective.evaluate_reference` is the straightforward per-individual evaluation
(trajectory -> :func:`spcp.physics.trajectory.discretize` ->
:func:`spcp.physics.deposition.thickness_um` ->
model) that the fast path is tested and benchmarked against.
"""
from __future__ import annotations

import copy
from dataclasses import dataclass, replace
from typing import Sequence

import numpy as np

from spcp._plumbing.errors import InputError
from spcp.models.protocol import ColorModel
from spcp.physics.deposition import thickness_um
from spcp.physics.guns import Gun
from spcp.physics.trajectory import Samples, discretize
from spcp.planning.prediction import Predictor, predict_colors
from spcp.planning.raster import ControlPath, PathSamples
from spcp.planning.spec import OUTSIDE, FilmSpec, classify, constraint_values, region_mask

#: default number of nozzle heights tabulated between the height bounds
HEIGHT_LEVELS = 9


#: path samples per cone radius: the nozzle moves at most this share of the footprint's
#: radius from one sample to the next
SAMPLE_STEP = 0.15


@dataclass(frozen=True)
class Bounds:
    """Box constraints of Eq. 26 (the confidence is always 0..1).

    Attributes:
        height_m: (H_min, H_max) nozzle height above the surface, metres.
        speed_m_s: (v_min, v_max) nozzle speed, m/s.
    """

    height_m: tuple[float, float] = (0.08, 0.25)
    speed_m_s: tuple[float, float] = (0.05, 0.5)

    def __post_init__(self) -> None:
        for name, (lo, hi) in (("height_bounds", self.height_m),
                               ("speed_bounds", self.speed_m_s)):
            if not (np.isfinite(lo) and np.isfinite(hi)):
                raise InputError(name, f"bounds must be finite, got {lo} {hi}")
            if not 0 < lo < hi:
                raise InputError(name, f"need 0 < MIN < MAX, got {lo} {hi}")
        object.__setattr__(self, "height_m", (float(self.height_m[0]), float(self.height_m[1])))
        object.__setattr__(self, "speed_m_s", (float(self.speed_m_s[0]),
                                               float(self.speed_m_s[1])))

    def box(self, n_control: int) -> tuple[np.ndarray, np.ndarray]:
        """(xl, xu), each (3K,): ``[H_1..H_K, v_1..v_K, conf_1..conf_K]``."""
        k = int(n_control)
        xl = np.concatenate([np.full(k, self.height_m[0]), np.full(k, self.speed_m_s[0]),
                             np.zeros(k)])
        xu = np.concatenate([np.full(k, self.height_m[1]), np.full(k, self.speed_m_s[1]),
                             np.ones(k)])
        return xl, xu


@dataclass(frozen=True)
class PaintPass:
    """One spray pass: the paint, the path it follows and the gun that sprays it."""

    paint: str
    path: ControlPath
    gun: Gun


class DepositionTable:
    """Deposition rate of each path sample onto each point, at a ladder of nozzle heights.

    Args:
        gun: the spray gun (BetaGun or GaussianGun).
        points_m: (N, 3) surface points, metres; normals: (N, 3) unit.
        path: the control path whose per-segment samples are tabulated.
        height_bounds_m: (H_min, H_max); the table spans them with ``levels`` heights,
            equally spaced in 1/H.
        levels: number of tabulated heights (>= 2).

    ``rates_t`` is (N, levels * S) float32, um/s, level-major columns (S = path samples).
    """

    def __init__(self, gun: Gun, points_m: np.ndarray, normals: np.ndarray, path: ControlPath,
                 height_bounds_m: tuple[float, float], levels: int = HEIGHT_LEVELS):
        if levels < 2:
            raise InputError("levels", f"need at least 2 height levels, got {levels}")
        # Levels uniform in 1/H, interpolated linearly in 1/H: the on-axis rate goes as
        # (H0/H)^2 and the footprint as H, so 1/H is much closer to linear than H (measured:
        # half the error of uniform-in-H levels at equal cost, see docs/optimization.md).
        self.inv_heights = np.linspace(1.0 / height_bounds_m[0], 1.0 / height_bounds_m[1],
                                       int(levels))
        self.heights_m = 1.0 / self.inv_heights
        self.n_samples = path.n_samples
        blocks = []
        for h in self.heights_m:
            pos, axis = path.sample_poses(np.full(self.n_samples, h))
            # each sample as its own one-sample "trajectory" of unit time: its rate field
            unit = Samples(pos[:, None, :], axis[:, None, :], np.ones((self.n_samples, 1)))
            blocks.append(thickness_um(gun, points_m, normals, unit).astype(np.float32))
        # points-major (N, L * S): the product below then yields (N, P), the layout the
        # color table is fastest in
        self.rates_t = np.ascontiguousarray(np.concatenate(blocks, axis=0).T)

    def weights(self, samples: PathSamples) -> np.ndarray:
        """(P, L * S) float32: residence time split between the two nearest heights
        (linear in 1/H)."""
        q = np.clip(1.0 / samples.height_m, self.inv_heights[-1], self.inv_heights[0])
        n_lev = len(self.heights_m)
        u = (q - self.inv_heights[0]) / (self.inv_heights[-1] - self.inv_heights[0]) * (n_lev - 1)
        lev = np.clip(np.floor(u).astype(np.int64), 0, n_lev - 2)
        frac = u - lev
        p, s = samples.dt_s.shape
        A = np.zeros((p, n_lev * s), dtype=np.float32)
        rows = np.arange(p)[:, None]
        col = lev * s + np.arange(s)[None, :]
        A[rows, col] = (1.0 - frac) * samples.dt_s
        A[rows, col + s] += frac * samples.dt_s
        return A

    def thickness_um(self, samples: PathSamples) -> np.ndarray:
        """(P, N) float32 film thickness (Eq. 6) of a population's samples, um."""
        return self.thickness_points_first(samples).T

    def thickness_points_first(self, samples: PathSamples) -> np.ndarray:
        """(N, P) float32 film thickness, points-major (C-contiguous), um."""
        return np.asarray(self.rates_t @ self.weights(samples).T)

    def max_thickness_um(self, path: ControlPath, height_bounds_m: tuple[float, float],
                         speed_min_m_s: float) -> float:
        """An upper bound of any point's thickness within the bounds: every sample on, at the
        slowest speed, at its worst height."""
        a, n = path.raster.anchor_m, path.raster.normal
        seg = (np.linalg.norm(np.diff(a, axis=0), axis=1)
               + height_bounds_m[1] * np.linalg.norm(np.diff(n, axis=0), axis=1))
        dt_max = seg / speed_min_m_s
        peak = self.rates_t.reshape(-1, len(self.heights_m), self.n_samples).max(axis=1)
        return float((peak @ dt_max.astype(np.float32)).max())


def _distinct_rows(X: np.ndarray) -> tuple[np.ndarray, np.ndarray | None]:
    """(distinct rows in order of first appearance, (P,) index of each row among them), or
    (X, None) when every row is distinct."""
    if len(X) < 2:
        return X, None
    _, first, inverse = np.unique(X, axis=0, return_index=True, return_inverse=True)
    if len(first) == len(X):
        return X, None
    order = np.argsort(first)
    rank = np.empty(len(order), dtype=np.int64)
    rank[order] = np.arange(len(order))
    return X[first[order]], rank[inverse.reshape(-1)]


def rms_color_error(pred: np.ndarray, target: np.ndarray) -> np.ndarray:
    """f1 of Eq. 26: sqrt(mean_j ||pred_j - target_j||^2).

    Args:
        pred: (..., N, 3) predicted colors; target: (N, 3) sample colors, both in [0, 1].

    Returns:
        (...) float64 RMS color distance.
    """
    pred = np.asarray(pred)
    d = pred - np.asarray(target, dtype=pred.dtype)
    sq = np.einsum("...nc,...nc->...", d, d, dtype=np.float64)
    return np.asarray(np.sqrt(sq / d.shape[-2]))


def match_target(points_m: np.ndarray, target_points_m: np.ndarray,
                 target_rgb: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """The sample's color at each workpiece point, by nearest neighbour.

    Args:
        points_m: (N, 3) workpiece points; target_points_m: (N', 3) sample points, metres.
        target_rgb: (N', 3) sample colors in [0, 1].

    Returns:
        (N, 3) matched colors and (N,) distances to the matched sample point, metres.
    """
    from scipy.spatial import cKDTree

    if len(target_points_m) == 0:
        raise InputError("target", "the target cloud is empty")
    d, i = cKDTree(np.asarray(target_points_m)).query(np.asarray(points_m), k=1)
    return np.asarray(target_rgb, dtype=np.float64)[i], d


class ColorObjective:
    """f1 (color RMS) and f2 (path time) of Eq. 26 for a workpiece, a sample and paint passes.

    Args:
        model: fitted ``spcp.models`` model (see :func:`spcp.planning.prediction.predict_colors`).
        points_m: (N, 3) workpiece points, metres; normals: (N, 3) unit outward normals.
        base_rgb: (N, 3) workpiece colors before painting, in [0, 1].
        target_rgb: (N, 3) sample colors matched to the points (:func:`match_target`).
        passes: the paint passes, sprayed in order.
        bounds: box constraints.
        height_levels: heights tabulated by :class:`DepositionTable`.
        color_levels: thickness nodes of the :class:`Predictor` per pass (None: its default).
        thickness_cap_um: films thicker than this predict the color at this thickness
            (default: the model's dataset maximum, ``model.normalization.thickness_max_um``).
        chunk: individuals per batched evaluation; fixed so that any split of a population
            (local or on a Dask cluster) runs identical arithmetic and gives identical F.
        show_progress: progress bars while tabulating.
        specs: film-thickness specs (:class:`spcp.planning.spec.FilmSpec`): two inequality
            constraints each (:func:`spcp.planning.spec.constraint_values`) on the dry film
            of all passes.
        film_gun: the gun that simulates the dry film as a gauge reads it, for the specs
            (fitted to a test painting's gauge readings,
            :func:`spcp.planning.recalibrate.fit_dft_gun`); None: the passes' own guns.
            Colors always use the passes' guns: the model learned its colors against the
            film its dataset's gun simulated, which need not be the absolute one.
    """

    def __init__(self, model: ColorModel, points_m: np.ndarray, normals: np.ndarray,
                 base_rgb: np.ndarray, target_rgb: np.ndarray, passes: Sequence[PaintPass],
                 bounds: Bounds, *,
                 height_levels: int = HEIGHT_LEVELS, color_levels: int | None = None,
                 thickness_cap_um: float | None = None, chunk: int = 100,
                 show_progress: bool = True, specs: Sequence[FilmSpec] = (),
                 film_gun: Gun | None = None):
        self.points_m = np.asarray(points_m, dtype=np.float64)
        self.normals = np.asarray(normals, dtype=np.float64)
        self.base_rgb = np.asarray(base_rgb, dtype=np.float64)
        self.target_rgb = np.asarray(target_rgb, dtype=np.float64)
        n = len(self.points_m)
        if n == 0:
            raise InputError("workpiece", "the workpiece cloud is empty")
        for name, arr in (("normals", self.normals), ("base_rgb", self.base_rgb),
                          ("target", self.target_rgb)):
            if arr.shape != (n, 3):
                raise InputError(name, f"expected ({n}, 3), got {arr.shape}")
            if not np.all(np.isfinite(arr)):
                raise InputError(name, "contains non-finite values")
        if not passes:
            raise InputError("passes", "no paint pass given")
        self._target32 = self.target_rgb.astype(np.float32)
        self.model = model
        self.passes = list(passes)
        self.bounds = bounds
        self.chunk = int(chunk)
        # one deposition table per distinct (path, gun): passes over the same raster share it
        self._tables: dict[tuple[int, int], DepositionTable] = {}
        for p in self.passes:
            key = (id(p.path), id(p.gun))
            if key not in self._tables:
                self._tables[key] = DepositionTable(p.gun, self.points_m, self.normals, p.path,
                                                    bounds.height_m, height_levels)
        self.tables = [self._tables[(id(p.path), id(p.gun))] for p in self.passes]
        # The model is not trusted beyond its training range: thicker films are taken to
        # show the color at the dataset's largest thickness (the datasets spray to full
        # hiding, where the color has saturated). Below the cap the table spans what the
        # bounds can deposit at most.
        if thickness_cap_um is None:
            norm = getattr(model, "normalization", None)
            thickness_cap_um = (float(norm.thickness_max_um) if norm is not None
                                and norm.thickness_max_um > 0 else np.inf)
        if not thickness_cap_um > 0:
            raise InputError("thickness_cap_um", f"must be > 0, got {thickness_cap_um}")
        self.thickness_cap_um = float(thickness_cap_um)
        t_max = [max(1e-6, min(self.thickness_cap_um,
                               tab.max_thickness_um(p.path, bounds.height_m,
                                                    bounds.speed_m_s[0])))
                 for tab, p in zip(self.tables, self.passes)]
        paints = self.passes[0].paint if len(self.passes) == 1 else [p.paint for p in
                                                                      self.passes]
        self.predictor = Predictor(model, self.base_rgb, paints, thickness_max_um=t_max,
                                   levels=color_levels, show_progress=show_progress)
        bx = [bounds.box(p.path.n_control) for p in self.passes]
        self.xl = np.concatenate([b[0] for b in bx])
        self.xu = np.concatenate([b[1] for b in bx])
        self._offsets = np.cumsum([0] + [p.path.n_var for p in self.passes])
        self.specs = list(specs)
        self.film_gun = film_gun
        # per pass: the dry film as a scale of its color film (a film gun that differs from
        # the pass's gun only in rate), or a deposition table of the film gun on its path
        self._film: list[tuple[float, DepositionTable | None]] = []
        if film_gun is not None:
            film_tabs: dict[int, DepositionTable] = {}
            for p in self.passes:
                if replace(film_gun, rate_um_s=p.gun.rate_um_s) == p.gun:
                    self._film.append((film_gun.rate_um_s / p.gun.rate_um_s, None))
                    continue
                if id(p.path) not in film_tabs:
                    film_tabs[id(p.path)] = DepositionTable(film_gun, self.points_m,
                                                            self.normals, p.path,
                                                            bounds.height_m, height_levels)
                self._film.append((1.0, film_tabs[id(p.path)]))
        self.spec_masks = [region_mask(sp, self.points_m, self.base_rgb, self.target_rgb)
                           for sp in self.specs]

    @property
    def n_var(self) -> int:
        return int(self._offsets[-1])

    @property
    def n_constr(self) -> int:
        """Inequality constraints per individual: two per film-thickness spec."""
        return 2 * len(self.specs)

    def with_paint(self, paint: str) -> "ColorObjective":
        """The same single-pass problem sprayed with another paint (:meth:`with_paints`).

        Raises:
            InputError: the objective has several passes, or the model does not know the paint.
        """
        if len(self.passes) != 1:
            raise InputError("passes", f"with_paint needs one paint pass, got {len(self.passes)}")
        return self.with_paints([paint])

    def with_paints(self, paints: Sequence[str], *,
                    show_progress: bool = True) -> "ColorObjective":
        """The same problem with each pass sprayed in another paint.

        The points, colors, paths, guns, bounds and deposition tables (the expensive part) are
        shared; only the passes and the color table (:class:`Predictor`, same thickness
        ranges and levels, built now) are new.

        Raises:
            InputError: not one paint per pass, or the model does not know a paint.
        """
        paints = list(paints)
        if len(paints) != len(self.passes):
            raise InputError("paints", f"give one paint per pass ({len(self.passes)}), "
                                       f"got {len(paints)}")
        other = copy.copy(self)
        other.passes = [PaintPass(paint, p.path, p.gun) for paint, p in zip(paints, self.passes)]
        t_max = [float(n[-1]) for n in self.predictor.nodes_um]
        other.predictor = Predictor(self.model, self.base_rgb,
                                    paints[0] if len(paints) == 1 else paints,
                                    thickness_max_um=t_max if len(t_max) > 1 else t_max[0],
                                    levels=self.predictor.levels, show_progress=show_progress)
        return other

    @property
    def confidence_index(self) -> np.ndarray:
        """Indices of the confidence variables of all passes in the decision vector."""
        return np.concatenate([np.arange(a + 2 * p.path.n_control, b) for p, a, b in
                               zip(self.passes, self._offsets[:-1], self._offsets[1:])])

    def split(self, X: np.ndarray) -> list[np.ndarray]:
        """(P, n_var) -> one (P, 3K_j) block per pass."""
        X = np.atleast_2d(np.asarray(X, dtype=np.float64))
        if X.shape[1] != self.n_var:
            raise ValueError(f"expected {self.n_var} variables, got {X.shape[1]}")
        return [X[:, a:b] for a, b in zip(self._offsets[:-1], self._offsets[1:])]

    def _simulate_points_first(self, X: np.ndarray, *, dry: bool = False
                               ) -> tuple[np.ndarray, np.ndarray, np.ndarray,
                                          np.ndarray | None]:
        blocks = self.split(X)
        n = len(blocks[0])
        weights, time_s = [], np.zeros(n)
        expand: list[np.ndarray | None] = []
        for p, tab, xb in zip(self.passes, self.tables, blocks):
            # A pass's film is simulated once per distinct control block: in a local search
            # (spcp.planning.search.refine) most candidates change one pass and leave the others'
            # blocks as they were.
            xb, inverse = _distinct_rows(xb)
            ps = p.path.samples(xb)
            weights.append(tab.weights(ps))
            time_s += ps.path_time_s if inverse is None else ps.path_time_s[inverse]  # Eq. 26
            expand.append(inverse)
        t = np.empty((len(self.passes), len(self.points_m), n), dtype=np.float32)
        # passes over the same table share one matrix product (wider is faster in BLAS)
        for tab in {id(tb): tb for tb in self.tables}.values():
            js = [j for j, tb in enumerate(self.tables) if tb is tab]
            prod = tab.rates_t @ np.vstack([weights[j] for j in js]).T  # Eq. 6
            col = 0
            for j in js:
                m, inverse = len(weights[j]), expand[j]
                t[j] = prod[:, col:col + m] if inverse is None else prod[:, col + inverse]
                col += m
        film = self._dry_film(t, weights, expand) if dry else None
        return t, self.predictor.colors_points_first(t), time_s, film

    def _dry_film(self, t: np.ndarray, weights: list[np.ndarray],
                  expand: list[np.ndarray | None]) -> np.ndarray:
        """(N, P) the dry film of all passes (the film gun's, else the color films' sum)."""
        if self.film_gun is None:
            return np.asarray(t.sum(axis=0))
        out = np.zeros(t.shape[1:], dtype=np.float32)
        for j, (scale, tab) in enumerate(self._film):
            if tab is None:
                out += np.float32(scale) * t[j]
            else:  # the same heights and samples as the color table: the same weights
                prod = tab.rates_t @ weights[j].T
                out += prod if expand[j] is None else prod[:, expand[j]]
        return out

    def simulate(self, X: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Thickness (L, P, N) um, colors (P, N, 3) and path time (P,) s, one batch."""
        t, colors, time_s, _ = self._simulate_points_first(X)
        return t.transpose(0, 2, 1), colors.transpose(1, 0, 2), time_s

    def evaluate_chunk(self, X: np.ndarray) -> np.ndarray:
        """(P, 2 + n_constr): [f1, f2] and the specs' constraints of one batch."""
        _, d, time_s, film = self._simulate_points_first(X, dry=bool(self.specs))
        d -= self._target32[:, None, :]  # in place: the colors are not needed after
        f1 = np.sqrt(np.einsum("npc,npc->p", d, d, dtype=np.float64) / len(d))  # Eq. 26
        if film is None:
            return np.column_stack([f1, time_s])
        g = constraint_values(film, self.specs, self.spec_masks)
        return np.column_stack([f1, time_s, g])

    def chunks(self, X: np.ndarray) -> list[np.ndarray]:
        """The fixed-size batches a population is evaluated in."""
        X = np.atleast_2d(np.asarray(X, dtype=np.float64))
        return [X[i:i + self.chunk] for i in range(0, len(X), self.chunk)]

    def evaluate(self, X: np.ndarray) -> np.ndarray:
        """(P, 2) objectives [f1, f2] of a population (P, n_var), vectorized per chunk."""
        return self.evaluate_fg(X)[0]

    def evaluate_fg(self, X: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Objectives (P, 2) and constraints (P, n_constr) (``G <= 0`` is feasible)."""
        out = np.vstack([self.evaluate_chunk(c) for c in self.chunks(X)])
        return out[:, :2], out[:, 2:]

    def gun_on_time_s(self, X: np.ndarray) -> np.ndarray:
        """(P,) the gun-on time of all passes, s (f2 is the whole path's time)."""
        total = np.zeros(len(np.atleast_2d(X)))
        for p, xb in zip(self.passes, self.split(X)):
            total += p.path.samples(xb).spray_time_s
        return total

    def total_thickness_um(self, X: np.ndarray) -> np.ndarray:
        """(P, N) the total simulated film of all passes, um (the model's thickness)."""
        t, _, _ = self.simulate(X)
        return np.asarray(t.sum(axis=0))

    def spec_classes(self, x: np.ndarray) -> np.ndarray:
        """(N,) each point's class against the specs under one decision vector (n_var,):
        :data:`spcp.planning.spec.IN_SPEC`, ``TOO_THIN``, ``TOO_THICK`` or ``OUTSIDE``
        (:func:`spcp.planning.spec.classify` of the predicted dry film; the editor's spec
        view). Without specs every point is ``OUTSIDE``."""
        film = self.dry_film_um(np.asarray(x, dtype=np.float64).reshape(1, -1))[0]
        if not self.specs:
            return np.full(len(film), OUTSIDE, dtype=np.int8)
        return classify(film, self.specs, self.spec_masks)

    def dry_film_um(self, X: np.ndarray) -> np.ndarray:
        """(P, N) the dry film a gauge would read, um (the film gun's, else the total
        simulated film): what the specs constrain."""
        out = [self._simulate_points_first(c, dry=True)[3] for c in self.chunks(X)]
        return np.vstack([np.asarray(f).T for f in out])

    def evaluate_reference(self, x: np.ndarray, *, step_m: float = 1e-3) -> np.ndarray:
        """[f1, f2, *G] of one individual the straightforward way: its trajectories, Eq. 4
        samples, :func:`spcp.physics.deposition.thickness_um` and the model itself (no tables);
        f2 is the trajectories' whole time."""

        colors = self.base_rgb
        time_s = 0.0
        total = np.zeros(len(self.points_m))
        for p, xb in zip(self.passes, self.split(x)):
            _, _, on = p.path.at_anchors(xb)
            if on[0, :-1].any():
                traj = p.path.trajectory(xb[0])
                samples = discretize(traj, step_m)
                t = thickness_um(p.gun, self.points_m, self.normals, samples)
                total += t if self.film_gun is None else thickness_um(
                    self.film_gun, self.points_m, self.normals, samples)
                time_s += traj.duration_s()
            else:  # the gun never opens: no trajectory to build, no paint
                t = np.zeros(len(self.points_m))
            colors = predict_colors(self.model, colors, np.minimum(t, self.thickness_cap_um),
                                    p.paint)
        g = constraint_values(total[:, None], self.specs, self.spec_masks)[0]
        return np.concatenate([[float(rms_color_error(colors, self.target_rgb)), time_s], g])
