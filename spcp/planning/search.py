"""A search that reaches the target: seeding from the target, knots at its edges, and a local
refinement after NSGA-II (issue 14).

NSGA-II from a uniform population spends most of its budget finding *where* to spray. The
target already says so: where its color differs from the base, and how deep. Three pieces,
each measured against NSGA-II alone at the same wall time (docs/optimization.md):

- :func:`desired_films`: per point and pass, the film the model says reproduces the target
  best (a grid search in thickness through the objective's own color table, then a median
  over each point's neighbours against sensor noise).
- :func:`place_knots`: the control points re-placed along the path so that every on/off
  edge the desired films ask for gets a knot on each side, the rest spread evenly.
- :func:`seed_population`: individuals with the gun on where the passes' desired films are,
  speeds from the film depth they need (residence time ~ film), at a few heights and
  thresholds.
- :func:`refine`: a vectorized compass (pattern) search on f1 from the chosen solution: every
  variable's +/- step evaluated in one population call, the best move (or the sum of all
  improving moves, when better) taken, steps halved when nothing improves.

:func:`solve` chains them: ``strategy="nsga"`` is NSGA-II alone, ``"seeded"`` adds the seeds
and knots, ``"full"`` adds the refinement.
"""
from __future__ import annotations

import time
from dataclasses import asdict, dataclass, field, replace
from typing import Any, Callable, Sequence

import numpy as np

from spcp._plumbing.errors import InputError
from spcp.planning.case import OptimizationCase
from spcp.planning.objective import ColorObjective
from spcp.planning.optimize import (FREE_SHARE, OptimizationResult, choose,
                                    constraint_violation, front, optimize, target_coverage)
from spcp.planning.raster import ON_THRESHOLD, ControlPath, hat_weights

@dataclass(frozen=True)
class RefineInfo:
    """What a :func:`refine` run did.

    Attributes:
        iterations: compass iterations run.
        evaluations: individuals evaluated.
        wall_s: seconds.
        f_start, f_end: the score ``f1 + time_weight * f2`` before and after.
    """

    iterations: int
    evaluations: int
    wall_s: float
    f_start: float
    f_end: float


@dataclass(frozen=True)
class LayoutTrial:
    """One initial path :func:`solve_layouts` searched from.

    Attributes:
        setup_s: seconds to build its case (tables); search_s: seconds of its search.
        samples: path samples of its first pass.
        predicted_f1, f2_s: its chosen solution's predicted f1 and path time (s).
        cv: its constraint violation (0: it meets every film-thickness spec).
    """

    setup_s: float
    search_s: float
    samples: int
    predicted_f1: float
    f2_s: float
    cv: float = 0.0


@dataclass
class SolveInfo:
    """How a search went: the stages' wall times and, from several layouts, which won.

    Attributes:
        strategy: ``"nsga"``, ``"seeded"`` or ``"full"``.
        seed_s: seconds seeding from the target (0 for ``nsga``).
        nsga_s: seconds of NSGA-II; nsga_chosen_f1: its choice's f1 before refinement.
        total_s: seconds of the whole search (polish included).
        refine: the refinement of the ``full`` strategy (None otherwise).
        layout: the winning initial path's name (None when one path was given).
        layouts: per initial path searched, its :class:`LayoutTrial`.
        polish: the further refinement of the winner (None without ``polish_iter``).
    """

    strategy: str
    seed_s: float = 0.0
    nsga_s: float = 0.0
    nsga_chosen_f1: float = float("nan")
    total_s: float = 0.0
    refine: RefineInfo | None = None
    layout: str | None = None
    layouts: dict[str, LayoutTrial] = field(default_factory=dict)
    polish: RefineInfo | None = None

    def to_dict(self) -> dict[str, Any]:
        """The JSON form (``summary.json``'s ``"search"``): absent parts left out."""
        out: dict[str, Any] = {"strategy": self.strategy, "seed_s": self.seed_s,
                               "nsga_s": self.nsga_s, "nsga_chosen_f1": self.nsga_chosen_f1}
        if self.refine is not None:
            out["refine"] = asdict(self.refine)
        out["total_s"] = self.total_s
        if self.layout is not None:
            out["layout"] = self.layout
        if self.layouts:
            out["layouts"] = {k: asdict(v) for k, v in self.layouts.items()}
        if self.polish is not None:
            out["polish"] = asdict(self.polish)
        return out


#: thickness grid of :func:`desired_films`, per pass (log-spaced up to the table's maximum)
FILM_LEVELS = 14
#: neighbours of the median that smooths the desired film against sensor noise
SMOOTH_K = 12


def _sample_s(path: ControlPath) -> np.ndarray:
    s = path.raster.s_m
    return np.asarray(0.5 * (s[1:] + s[:-1]))


def desired_films(objective: ColorObjective, levels: int = FILM_LEVELS,
                  x_ref: np.ndarray | None = None) -> np.ndarray:
    """(L, N) film thickness per pass and point that best reproduces the target, um.

    Every combination of per-pass films on a grid (0 and ``levels - 1`` log-spaced films up
    to each pass's tabulated maximum) is looked up in the objective's color table; each
    point takes the combination nearest its target color, then the median over its
    :data:`SMOOTH_K` nearest neighbours. Inside a film-thickness spec's region the passes'
    films are then scaled together so that their total lies in the spec's planning band
    (converted to the color gun's film by the objective's dry-to-color film ratio under
    ``x_ref``, when it has a film gun).
    """
    from scipy.spatial import cKDTree

    pred = objective.predictor
    n_pass, n = len(objective.passes), len(objective.points_m)
    grids = []
    for nodes in pred.nodes_um:
        top = float(nodes[-1])
        grids.append(np.concatenate([[0.0], np.geomspace(top / 200.0, top, levels - 1)]))
    mesh = np.stack(np.meshgrid(*grids, indexing="ij"), axis=0).reshape(n_pass, -1)  # (L, C)
    best_err = np.full(n, np.inf)
    best = np.zeros((n_pass, n))
    for lo in range(0, mesh.shape[1], 32):
        combo = mesh[:, lo:lo + 32]
        t = np.broadcast_to(combo[:, :, None], (n_pass, combo.shape[1], n)).astype(np.float32)
        colors = pred(t if n_pass > 1 else t[0])  # (C, N, 3)
        err = np.linalg.norm(colors - objective.target_rgb[None].astype(np.float32), axis=2)
        i = np.argmin(err, axis=0)
        e = err[i, np.arange(n)]
        better = e < best_err
        best_err[better] = e[better]
        best[:, better] = combo[:, i[better]]
    nb = cKDTree(objective.points_m).query(objective.points_m, k=min(SMOOTH_K, n))[1]
    films = np.median(best[:, nb.reshape(n, -1)], axis=2)
    film_ratio = 1.0
    if objective.specs and objective.film_gun is not None and x_ref is not None:
        # dry film per um of color film, over the points the reference sprays
        dry = objective.dry_film_um(x_ref[None])[0]
        sim = objective.total_thickness_um(x_ref[None])[0]
        wet = sim > 0.05 * max(float(sim.max()), 1e-12)
        film_ratio = float(np.median(dry[wet] / sim[wet])) if wet.any() else 1.0
    for spec, mask in zip(objective.specs, objective.spec_masks):
        # the band in simulated film (the desired films are the color gun's)
        band_lo, band_hi = (v / film_ratio for v in spec.plan_band_um)
        total = films.sum(axis=0)
        none = mask & (total <= 0)
        films[:, none] = 0.5 * (band_lo + band_hi) / n_pass  # wanted in spec, not by color
        total = films.sum(axis=0)
        scale = np.where(mask, np.clip(total, band_lo, band_hi) / np.maximum(total, 1e-12), 1.0)
        films *= scale[None]
    return np.asarray(films)


def _sample_rates(objective: ColorObjective, j: int, height_m: float) -> np.ndarray:
    """(N, S) deposition rate of pass j's samples at the tabulated height nearest height_m."""
    tab = objective.tables[j]
    lev = int(np.argmin(np.abs(tab.heights_m - height_m)))
    s = tab.n_samples
    return tab.rates_t[:, lev * s:(lev + 1) * s]


def sample_wishes(objective: ColorObjective, films: np.ndarray, x_ref: np.ndarray
                  ) -> tuple[np.ndarray, np.ndarray]:
    """Per pass and path sample: the share of its spray that lands where that pass's film is
    wanted (L, S), and the speed factor that would deposit the wanted depth there (L, S):
    >1 means faster than ``x_ref`` (thinner film), <1 slower.

    Args:
        films: (L, N) desired films (:func:`desired_films`), um.
        x_ref: (n_var,) a reference decision vector (gun on everywhere) whose film the
            factors are relative to.
    """
    t_ref, _, _ = objective.simulate(x_ref[None])  # (L, 1, N)
    wish, factor = [], []
    for j, (p, xb) in enumerate(zip(objective.passes, objective.split(x_ref))):
        H, _, _ = p.path.split(xb)
        R = _sample_rates(objective, j, float(np.median(H)))  # (N, S)
        want = films[j] > 0
        total = R.sum(axis=0) + 1e-12
        wish.append((R[want].sum(axis=0)) / total)
        # wanted over reference film, weighted by where each sample sprays (wanted points)
        num = (R[want] * films[j][want, None]).sum(axis=0)
        den = (R[want] * np.maximum(t_ref[j, 0][want, None], 1e-6)).sum(axis=0)
        ratio = np.where(den > 0, num / np.maximum(den, 1e-12), 1.0)
        factor.append(1.0 / np.clip(ratio, 1e-3, 1e3))
    return np.array(wish), np.array(factor)


def place_knots(path: ControlPath, on_samples: np.ndarray, n_control: int, *,
                guard_m: float) -> np.ndarray:
    """(K,) knot arc lengths: two knots (``guard_m`` either side) at each on/off edge of the
    wanted gun state (any pass), as many as K allows, the rest evenly in between.

    Args:
        path: the :class:`spcp.planning.raster.ControlPath`.
        on_samples: (L, S) bool wanted gun state per pass and sample.
        n_control: K.
        guard_m: distance of the two knots from an edge, metres.
    """
    s = _sample_s(path)
    length = path.raster.length_m
    found: list[float] = []
    for on in np.atleast_2d(on_samples):
        flips = np.flatnonzero(np.diff(on.astype(np.int8)) != 0)
        found += list(0.5 * (s[flips] + s[flips + 1]))
    edges = np.unique(np.round(np.asarray(found, dtype=np.float64), 6))
    room = max(0, (n_control - 2) // 2 - 1)
    if len(edges) > room:  # keep edges spread over the path
        edges = edges[np.unique(np.linspace(0, len(edges) - 1, room).round().astype(int))]
    pairs = np.concatenate([edges - guard_m, edges + guard_m]) if len(edges) else np.zeros(0)
    pairs = np.clip(pairs, 0.0, length)
    knots = np.unique(np.concatenate([[0.0, length], pairs]))
    while len(knots) < n_control:  # fill the widest gaps
        g = int(np.argmax(np.diff(knots)))
        knots = np.insert(knots, g + 1, 0.5 * (knots[g] + knots[g + 1]))
    if len(knots) > n_control:
        keep = np.unique(np.linspace(0, len(knots) - 1, n_control).round().astype(int))
        knots = knots[keep]
    return knots


def _set_knots(path: ControlPath, knots_m: np.ndarray) -> None:
    """Move a ControlPath's knots in place (the deposition tables depend only on its samples,
    not on its knots, so an objective built on it stays valid)."""
    path.knots_m = np.asarray(knots_m, dtype=np.float64)
    path.weights = hat_weights(path.raster.s_m, path.knots_m)


def _at_knots(path: ControlPath, values_per_sample: np.ndarray) -> np.ndarray:
    """(K,) hat-weighted means of per-sample values at the knots."""
    W = hat_weights(_sample_s(path), path.knots_m)  # (S, K)
    return np.asarray((W.T @ values_per_sample) / np.maximum(W.sum(axis=0), 1e-12))


def retarget(case: OptimizationCase, *, guard_share: float = 0.5,
             move_knots: bool = True) -> dict[str, np.ndarray]:
    """Re-place the knots of the case's path at the target's edges; returns the wishes.

    The initial decision vector is re-sampled at the new knots (its anchor values kept);
    ``move_knots=False`` keeps the knots and the initial vector as they are.

    Returns:
        ``{"films", "wish", "factor", "knots_m"}`` for :func:`seed_population`.
    """
    obj = case.objective
    films = desired_films(obj, x_ref=case.x_initial)
    wish, factor = sample_wishes(obj, films, case.x_initial)
    path = obj.passes[0].path
    same_path = all(p.path is path for p in obj.passes)
    out = {"films": films, "wish": wish, "factor": factor, "knots_m": path.knots_m}
    if not same_path or not move_knots:
        return out
    gun = obj.passes[0].gun
    H0 = float(np.median(path.split(obj.split(case.x_initial)[0])[0]))
    guard = guard_share * float(gun.tan_half_angle) * H0
    old = [p.path.at_anchors(xb) for p, xb in zip(obj.passes, obj.split(case.x_initial))]
    knots = place_knots(path, wish >= 0.5, path.n_control, guard_m=guard)
    _set_knots(path, knots)
    xs = []
    for (H, v, on) in old:
        s = path.raster.s_m
        xs.append(np.concatenate([np.interp(knots, s, H[0]), np.interp(knots, s, v[0]),
                                  np.interp(knots, s, on[0].astype(float))]))
    case.x_initial = np.clip(np.concatenate(xs), obj.xl, obj.xu)
    out["knots_m"] = knots
    return out


def seed_population(case: OptimizationCase, wishes: dict[str, np.ndarray], n: int, seed: int = 0
                    ) -> np.ndarray:
    """(n, n_var) individuals built from the target: gun on where a pass's spray lands on
    wanted film (share above a threshold), speed scaled by the wanted depth, at the initial
    height and a few others; thresholds, speed scales and heights vary over the seeds."""
    obj = case.objective
    rng = np.random.default_rng(seed)
    lo_h, hi_h = obj.bounds.height_m
    lo_v, hi_v = obj.bounds.speed_m_s
    blocks0 = obj.split(case.x_initial)
    out = []
    for i in range(n):
        thr = (0.5, 0.35, 0.65)[i % 3] + (0.0 if i < 3 else rng.uniform(-0.1, 0.1))
        vscale = 1.0 if i < 3 else float(np.exp(rng.normal(0.0, 0.3)))
        xs = []
        for j, (p, xb) in enumerate(zip(obj.passes, blocks0)):
            H, v, _ = p.path.split(xb)
            h = H[0] if i < 6 else np.full_like(H[0], rng.uniform(lo_h, hi_h))
            conf = _at_knots(p.path, (wishes["wish"][j] >= thr).astype(float))
            conf = np.where(conf >= 0.5, 0.5 + 0.5 * conf, 0.5 * conf)
            logf = _at_knots(p.path, np.log(wishes["factor"][j]))
            speed = np.clip(v[0] * np.exp(logf) * vscale, lo_v, hi_v)
            xs.append(np.concatenate([np.clip(h, lo_h, hi_h), speed, conf]))
        out.append(np.concatenate(xs))
    return np.asarray(np.clip(np.array(out), obj.xl, obj.xu))


def refine(objective: ColorObjective, x: np.ndarray, *, max_iter: int = 40,
           time_s: float | None = None, time_weight: float = 1e-4,
           time_budget_s: float | None = None, cv_penalty: float | None = None
           ) -> tuple[np.ndarray, RefineInfo]:
    """Vectorized compass search on ``f1 + time_weight * f2`` from ``x``.

    Each iteration evaluates, in one population call, every height and speed moved by
    +/- its step and every control point's gun state flipped (its confidence mirrored to
    0.25 or 0.75 on the other side of the threshold). It takes the sum of all improving
    moves when that is better than the best single one, else the best single one; with no
    improvement the height and speed steps halve (flips stay), and it stops when they are
    below 0.1 % of their ranges. Candidates already scored (a move clipped back onto x, and
    the flips again after an iteration without improvement) are not evaluated again, which
    leaves the search's path as it was (the scores are the same). ``time_s`` bounds its own
    wall time; with
    ``time_budget_s`` moves that spray longer than the budget count as no improvement. With
    film-thickness specs the score adds :data:`CV_PENALTY` times the constraint violation:
    from an infeasible start the search first reduces the violation, and from a feasible one
    it never leaves the feasible set.

    Returns:
        (refined x, :class:`RefineInfo`).
    """
    t0 = time.perf_counter()
    penalty = CV_PENALTY if cv_penalty is None else float(cv_penalty)
    x = np.clip(np.asarray(x, dtype=np.float64), objective.xl, objective.xu)
    span = objective.xu - objective.xl
    conf = objective.confidence_index
    cont = np.setdiff1d(np.arange(len(x)), conf)
    step = 0.15 * span

    def score(X: np.ndarray) -> np.ndarray:
        F, G = objective.evaluate_fg(X)
        f = F[:, 0] + time_weight * F[:, 1] + penalty * constraint_violation(G)
        if time_budget_s is not None:
            f = np.where(F[:, 1] <= time_budget_s, f, np.inf)
        return np.asarray(f)

    f = float(score(x[None])[0])
    f_start, n_eval, it = f, 1, 0
    nc = len(cont)
    flips = 2 * nc + np.arange(len(conf))
    flip_f: np.ndarray | None = None  # the flips' scores while x stays where it is
    for it in range(1, max_iter + 1):
        if time_s is not None and time.perf_counter() - t0 > time_s:
            break
        moves = np.zeros((2 * nc + len(conf), len(x)))
        moves[np.arange(nc), cont] = step[cont]
        moves[nc + np.arange(nc), cont] = -step[cont]
        on = x[conf] >= ON_THRESHOLD
        moves[flips, conf] = np.where(on, 0.25, 0.75) - x[conf]
        cand = np.clip(x[None] + moves, objective.xl, objective.xu)
        # Only the candidates that are new are evaluated: a move clipped back onto x (a
        # variable at its bound) scores f (gain 0, never taken), and after an iteration
        # without improvement x and so the flips are unchanged (only the steps halved).
        fc = np.full(len(cand), f)
        todo = ~np.all(cand == x[None], axis=1)
        if flip_f is not None:
            fc[flips] = flip_f
            todo[flips] = False
        if todo.any():
            fc[todo] = score(cand[todo])
        n_eval += int(todo.sum())
        # a move kept over the time budget (inf) gains nothing, also from a start over it
        # (inf - inf would be NaN)
        with np.errstate(invalid="ignore"):
            gain = np.where(np.isfinite(fc), f - fc, -np.inf)
        if gain.max() <= 1e-7:
            flip_f = fc[flips]
            step[cont] *= 0.5
            if np.all(step[cont] < 1e-3 * span[cont]):
                break
            continue
        flip_f = None
        best = int(np.argmax(gain))
        # the sum of every variable's best improving move
        d = np.zeros(len(x))
        var = np.argmax(np.abs(moves), axis=1)
        order = np.argsort(gain)
        for r in order[gain[order] > 1e-7]:  # ascending: a variable keeps its best move
            d[var[r]] = moves[r, var[r]]
        combo = np.clip(x + d, objective.xl, objective.xu)
        f_combo = float(score(combo[None])[0])
        n_eval += 1
        if f_combo < fc[best]:
            x, f = combo, f_combo
        else:
            x, f = cand[best], float(fc[best])
    return x, RefineInfo(it, n_eval, time.perf_counter() - t0, f_start, f)


#: weight of the constraint violation in :func:`refine`'s score: f1 is at most about 1, so a
#: violation of 1e-6 (one point in a thousand short by 0.1 % of the band's end) outweighs any
#: f1 gain, and a refinement that starts feasible stays so
CV_PENALTY = 1e6
#: the violation's weights :func:`refine_chosen` steps through with constraints: the last
#: closes what is left of the violation (a weight of 1e3 leaves a few 1e-6 against f1)
PENALTY_STEPS = (1.0, 10.0, 100.0, 1e3, CV_PENALTY)
#: the uniform speed factors :func:`film_scaled` tries (film ~ 1 / speed)
FILM_FACTORS = np.geomspace(0.4, 2.5, 21)


def film_scaled(objective: ColorObjective, x: np.ndarray) -> np.ndarray:
    """``x`` with every pass's speeds divided by the one factor of :data:`FILM_FACTORS` (film
    times the factor; speeds clipped to their bounds) that leaves the least constraint
    violation (then the lowest f1): a start near the film the specs ask for that keeps the
    path's shape, where the color optimum sprays too much or too little paint."""
    x = np.clip(np.asarray(x, dtype=np.float64), objective.xl, objective.xu)
    index = objective.split(np.arange(objective.n_var, dtype=np.float64))
    speed = np.concatenate([p.path.split(b)[1][0] for p, b in
                            zip(objective.passes, index)]).astype(np.int64)
    X = np.repeat(x[None], len(FILM_FACTORS), axis=0)
    X[:, speed] /= FILM_FACTORS[:, None]
    X = np.clip(X, objective.xl, objective.xu)
    F, G = objective.evaluate_fg(X)
    return np.asarray(X[int(np.lexsort((F[:, 0], constraint_violation(G)))[0])])


def solve(case: OptimizationCase, *, pop_size: int = 100, n_gen: int = 100, seed: int = 0,
          strategy: str = "full", n_seeds: int | None = None, refine_iter: int = 40,
          client: Any = None, time_budget_s: float | None = None,
          show_progress: bool = False, free_share: float = FREE_SHARE,
          from_initial: bool = False) -> tuple[OptimizationResult, SolveInfo]:
    """NSGA-II on the case, optionally seeded from the target and refined afterwards.

    Args:
        strategy: ``"nsga"`` (NSGA-II alone), ``"seeded"`` (knots at the target's edges and
            a seeded population) or ``"full"`` (seeded, then :func:`refine` of the chosen
            solution, which joins the front before the final choice).
        n_seeds: seeded individuals (default a quarter of the population).
        client, time_budget_s, free_share: as for :func:`spcp.planning.optimize.optimize`
            (with a budget the refinement keeps to it: solutions over the budget are not
            refined into).
        from_initial: the case's initial path is a designed start (a spec's coating raster,
            :mod:`spcp.planning.spec_raster`): its knots stay where they are, and with
            constraints the refinement also starts from its initial decision vector.

    Returns:
        (:class:`spcp.planning.optimize.OptimizationResult`, :class:`SolveInfo`).
    """
    if strategy not in STRATEGIES:
        raise InputError("strategy", f"unknown strategy {strategy!r} "
                                     f"(one of {', '.join(STRATEGIES)})")
    info = SolveInfo(strategy)
    extra = None
    t0 = time.perf_counter()
    if strategy != "nsga":
        wishes = retarget(case, move_knots=not from_initial)
        extra = seed_population(case, wishes, n_seeds or max(2, pop_size // 4), seed)
    info.seed_s = time.perf_counter() - t0
    obj = case.objective
    res = optimize(obj, case.x_initial, pop_size=pop_size, n_gen=n_gen, seed=seed,
                   show_progress=show_progress, extra_initial=extra, client=client,
                   time_budget_s=time_budget_s, free_share=free_share)
    info.nsga_s = res.wall_s
    info.nsga_chosen_f1 = float(res.F_chosen[0])
    if strategy == "full":
        res, info.refine = refine_chosen(obj, res, max_iter=refine_iter,
                                         time_budget_s=time_budget_s,
                                         starts=(case.x_initial,) if from_initial else ())
    info.total_s = time.perf_counter() - t0
    return res, info


def refine_chosen(objective: ColorObjective, res: OptimizationResult, *, max_iter: int = 40,
                  time_budget_s: float | None = None, starts: Sequence[np.ndarray] = ()
                  ) -> tuple[OptimizationResult, RefineInfo]:
    """:func:`refine` from a result's chosen solution; the refined solution joins the front
    and the choice is made again. Returns (the new result, the refinement's info).

    With film-thickness constraints the refinement also starts from the lowest-f1 solution
    of NSGA-II's unconstrained generations (``res.x_free``, first refined on color and time
    alone for ``max_iter`` iterations), as it is and with its film brought to the specs by
    one speed factor (:func:`film_scaled`), and from each start it raises the violation's
    weight step by step (:data:`PENALTY_STEPS`, ``max_iter`` iterations each): a start that
    misses the spec first trades a little color for much of the violation, and only the last
    step insists on meeting it; ``starts`` are further such starts (a spec's coating
    raster, :func:`solve`'s ``from_initial``). Every refined solution joins the front; the
    info is the best one's (feasible first, then the score)."""
    if not objective.n_constr:
        x_ref, r = refine(objective, res.x_chosen, max_iter=max_iter,
                          time_budget_s=time_budget_s)
        refined = [x_ref]
    else:
        starts_: list[tuple[np.ndarray, list[RefineInfo]]] = [(res.x_chosen, [])]
        if res.x_free is not None:  # the color-first start: refined on color and time alone
            x_color, ri = refine(objective, res.x_free, max_iter=max_iter,
                                 time_budget_s=time_budget_s, cv_penalty=0.0)
            # ... as it is, and its film brought to the specs by one speed factor
            starts_ += [(x_color, [ri]), (film_scaled(objective, x_color), [])]
        starts_ += [(np.asarray(x0, dtype=np.float64), []) for x0 in starts]
        refined, infos = [], []
        per = max(3, int(max_iter))
        for x0, first in starts_:
            x, steps = np.asarray(x0, dtype=np.float64), list(first)
            for lam in PENALTY_STEPS:
                x, ri = refine(objective, x, max_iter=per, time_budget_s=time_budget_s,
                               cv_penalty=lam)
                steps.append(ri)
            refined.append(x)
            infos.append(RefineInfo(sum(s.iterations for s in steps),
                                    sum(s.evaluations for s in steps),
                                    sum(s.wall_s for s in steps), steps[0].f_start,
                                    steps[-1].f_end))
        Fr, Gr = objective.evaluate_fg(np.vstack(refined))
        cvr = constraint_violation(Gr)
        best = int(np.lexsort((Fr[:, 0] + 1e-4 * Fr[:, 1], cvr > 0))[0])
        r = RefineInfo(sum(i.iterations for i in infos), sum(i.evaluations for i in infos),
                       sum(i.wall_s for i in infos), infos[best].f_start, infos[best].f_end)
    F_ref, G_ref = objective.evaluate_fg(np.vstack(refined))
    X, F, G = front(np.vstack([res.X, *[x[None] for x in refined]]), np.vstack([res.F, F_ref]),
                    np.vstack([res.G, G_ref]))
    chosen = choose(F, time_budget_s=time_budget_s,
                    coverage=None if time_budget_s is not None
                    else target_coverage(objective, X),
                    cv=constraint_violation(G) if objective.n_constr else None)
    return replace(res, X=X, F=F, G=G, chosen=chosen,
                   n_evaluations=res.n_evaluations + r.evaluations), r


#: the search strategies of :func:`solve`, from NSGA-II alone to the full search
STRATEGIES = ("full", "seeded", "nsga")

#: The initial paths :func:`solve_layouts` can try: ``(name, sweep, pitch as a share of the
#: base pitch)``: the slicing raster (along the cloud's longest axis), the raster run along
#: the target (:func:`spcp.planning.case.target_sweep`) and one at 3/4 pitch. Which one paints a
#: target best depends on how its rows fall on the target's edges, and the search's predicted
#: f1 tells: on the development plate cases the layout with the lowest predicted f1 also
#: painted best (docs/optimization.md).
LAYOUTS: tuple[tuple[str, str | None, float], ...] = (
    ("raster", None, 1.0), ("along-target", "target", 1.0), ("fine", None, 0.75))
#: the layouts tried by default: on the development cases "raster" won one and "fine" the
#: other; "along-target" won neither (docs/optimization.md)
DEFAULT_LAYOUTS = ("raster", "fine")


def layout_names() -> list[str]:
    return [name for name, _, _ in LAYOUTS]


def check_layouts(layouts: Sequence[str] | None, source: str = "layouts") -> list[str]:
    """The layout names to try, in order, each once (default :data:`DEFAULT_LAYOUTS`).

    Raises:
        InputError: none given, or a name not in :data:`LAYOUTS` (named by ``source``).
    """
    names = list(dict.fromkeys(layouts if layouts is not None else DEFAULT_LAYOUTS))
    known = layout_names()
    unknown = [n for n in names if n not in known]
    if unknown or not names:
        raise InputError(source, f"unknown layout {repr(unknown[0]) if unknown else '(none)'}"
                                 f" (one or more of {', '.join(known)})")
    return names


def polish(objective: ColorObjective, res: OptimizationResult, info: SolveInfo,
           polish_iter: int, time_budget_s: float | None = None) -> OptimizationResult:
    """``polish_iter`` further :func:`refine_chosen` iterations of a full search's result;
    the info gains ``polish`` and the time in ``total_s``. Returns the new result."""
    if polish_iter <= 0:
        return res
    t0 = time.perf_counter()
    res, info.polish = refine_chosen(objective, res, max_iter=int(polish_iter),
                                     time_budget_s=time_budget_s)
    info.total_s += time.perf_counter() - t0
    return res


def _rank(f_chosen: np.ndarray, budget_s: float | None, cv: float = 0.0
          ) -> tuple[float, bool, float]:
    """Sort key of a layout's chosen (f1, f2) and its constraint violation: meeting the specs
    first (the lower violation), then within the time budget, then f1."""
    return (float(cv), budget_s is not None and float(f_chosen[1]) > budget_s,
            float(f_chosen[0]))


#: builds a layout's case: (sweep, raster pitch in metres) -> a fresh case
CaseBuilder = Callable[[str | None, float], OptimizationCase]


#: the name under which :func:`solve_layouts` reports a spec's coating raster
SPEC_LAYOUT = "spec"


def solve_layouts(build: CaseBuilder, radius_m: float, *, layouts: Sequence[str] | None = None,
                  polish_iter: int = 0,
                  spec_case: Callable[[], OptimizationCase] | None = None, **solve_kw: Any
                  ) -> tuple[OptimizationCase, OptimizationResult, SolveInfo, OptimizationCase]:
    """:func:`solve` from each initial path of ``layouts`` (names of :data:`LAYOUTS`, default
    :data:`DEFAULT_LAYOUTS`); the result whose chosen solution has the lowest predicted f1
    wins (with a ``time_budget_s``, a choice within the budget beats any over it; with
    film-thickness specs, one that meets them beats any that does not).

    Args:
        build: ``build(sweep, spacing_m)`` -> a fresh
            :class:`spcp.planning.case.OptimizationCase` of that layout
            (:func:`spcp.planning.case.make_case` with the rest of its arguments bound).
        radius_m: the base pitch the layouts' pitches are shares of (the slicing raster's,
            by default the gun's cone radius), metres.
        polish_iter: with the ``full`` strategy, further :func:`refine` iterations of the
            winner's chosen solution (:func:`refine_chosen`); its info as ``polish``.
        spec_case: builds one more case, searched after the layouts as
            :data:`SPEC_LAYOUT` with :func:`solve`'s ``from_initial``: its initial path is a
            film-thickness spec's coating raster (:mod:`spcp.planning.spec_raster`).
        **solve_kw: passed to :func:`solve`.

    Returns:
        (the winning case, its :class:`spcp.planning.optimize.OptimizationResult`, the
        winner's :class:`SolveInfo` with ``layout`` and every layout's :class:`LayoutTrial`,
        the first layout's case: its initial decision vector is "the initial raster").
    """
    names = check_layouts(layouts)
    table = {name: (sweep, share) for name, sweep, share in LAYOUTS}
    budget = solve_kw.get("time_budget_s")
    best: tuple[OptimizationCase, OptimizationResult, SolveInfo] | None = None
    first: OptimizationCase | None = None
    tried: dict[str, LayoutTrial] = {}
    def layout_case(name: str) -> Callable[[], OptimizationCase]:
        sweep, share = table[name]
        return lambda: build(sweep, share * float(radius_m))

    runs = [(name, layout_case(name)) for name in names]
    if spec_case is not None:
        runs.append((SPEC_LAYOUT, spec_case))
    for name, make in runs:
        t0 = time.perf_counter()
        case = make()
        first = case if first is None else first
        setup_s = time.perf_counter() - t0
        res, info = solve(case, from_initial=name == SPEC_LAYOUT, **solve_kw)
        f = res.F_chosen
        tried[name] = LayoutTrial(setup_s, info.total_s,
                                  int(case.objective.passes[0].path.n_samples), float(f[0]),
                                  float(f[1]), res.cv_chosen)
        if best is None or (_rank(f, budget, res.cv_chosen)
                            < _rank(best[1].F_chosen, budget, best[1].cv_chosen)):
            info.layout = name
            best = (case, res, info)
    assert best is not None and first is not None  # check_layouts gives at least one
    case, res, info = best
    info.layouts = tried
    if solve_kw.get("strategy", "full") == "full":
        res = polish(case.objective, res, info, polish_iter, budget)
    return case, res, info, first
