"""Spray-gun trajectory optimization on predicted color with NSGA-II (Sec. 4.5, Eq. 26).

Given a workpiece, a target sample (how it should look) and an initial trajectory, find the
trajectories that trade color error f1 against spray time f2 (Eq. 26). The problem is
vectorized: pymoo hands the whole population to :class:`TrajectoryProblem`, which evaluates it
with :meth:`spcp.planning.objective.ColorObjective.evaluate` (all individuals' thickness in one
matrix product, then one color-table look-up), locally or in fixed-size chunks on a Dask cluster.

The run is seeded (the initial population is the initial trajectory plus uniform samples drawn
from the seed; pymoo's operators draw from the same seed), so the same seed gives the same
front, locally or on a cluster. Progress comes through a pymoo ``Callback`` (no history
copies). :func:`choose` picks a solution from the front, color first: the lowest f1 (or the
least spray time within ``F1_TOLERANCE`` of it), or the lowest f1 within a spray-time budget.

With film-thickness specs the problem has inequality constraints (``out["G"]``, pymoo's
``n_ieq_constr``; :mod:`spcp.planning.spec`). NSGA-II then ranks by constraint domination
(a feasible individual beats an infeasible one, two infeasible ones compare by their
violation), the front is the non-dominated feasible solutions when any exist (else the
non-dominated ones in f1, f2 and the violation), each with its constraint violation ``CV``
(the sum of the positive ``G``), and the choice is color first among the feasible ones, or
the least violation when none is feasible.
A run's files are written by :mod:`spcp.experiments.run_outputs`; the lure cases of
Figs. 16-18 are :mod:`spcp.experiments.lure_cases`.
"""
from __future__ import annotations

import contextlib
import time
from dataclasses import dataclass, field
from typing import Any, Iterator

import numpy as np
from pymoo.core.callback import Callback
from pymoo.core.problem import Problem

from spcp._plumbing.errors import InputError
from spcp._plumbing.progress import pbar
from spcp.planning.objective import ColorObjective
from spcp.planning.score import painted_mask


def non_dominated(F: np.ndarray) -> np.ndarray:
    """(S,) bool: rows of F (S, M) that no other row dominates (all <=, one <)."""
    F = np.asarray(F, dtype=np.float64)
    le = np.all(F[:, None, :] <= F[None, :, :], axis=2)
    lt = np.any(F[:, None, :] < F[None, :, :], axis=2)
    dominated = np.any(le & lt, axis=0)  # [i, j]: i dominates j
    return np.asarray(~dominated)


class _ChunkRunner:
    """Evaluates a population chunk by chunk, locally or on a Dask cluster."""

    def __init__(self, objective: ColorObjective, client: Any = None):
        self.objective = objective
        self.client = client
        self._remote = None
        if client is not None:
            # one copy of the tables per worker, sent once
            self._remote = client.scatter(objective, broadcast=True, hash=False)

    def __call__(self, X: np.ndarray) -> np.ndarray:
        chunks = self.objective.chunks(X)
        if self.client is None:
            return np.vstack([self.objective.evaluate_chunk(c) for c in chunks])
        futures = [self.client.submit(_evaluate_remote, self._remote, c, pure=False)
                   for c in chunks]
        return np.vstack(self.client.gather(futures))


def _evaluate_remote(objective: ColorObjective, X: np.ndarray) -> np.ndarray:
    return objective.evaluate_chunk(X)


class TrajectoryProblem(Problem):
    """Eq. 26 as a vectorized pymoo problem: ``F = [f1, f2]`` for the whole population.

    Args:
        objective: the :class:`spcp.planning.objective.ColorObjective`.
        client: optional ``dask.distributed.Client``; chunks of the population then run on
            its workers (the same chunks, hence the same F, as locally).
    """

    def __init__(self, objective: ColorObjective, client: Any = None, *,
                 constrained: bool = True):
        self.constrained = bool(constrained and objective.n_constr)
        super().__init__(n_var=objective.n_var, n_obj=2,
                         n_ieq_constr=objective.n_constr if self.constrained else 0,
                         xl=objective.xl, xu=objective.xu)
        self.runner = _ChunkRunner(objective, client)
        self.n_evaluations = 0
        self.evaluation_s = 0.0

    def _evaluate(self, X: np.ndarray, out: dict[str, Any], *args: Any, **kwargs: Any) -> None:
        t0 = time.perf_counter()
        FG = self.runner(np.asarray(X, dtype=np.float64))
        out["F"] = FG[:, :2]
        if self.constrained:
            out["G"] = FG[:, 2:]
        self.evaluation_s += time.perf_counter() - t0
        self.n_evaluations += len(X)

    def __getstate__(self) -> dict[str, Any]:  # pymoo may copy the problem; no Dask client
        state: dict[str, Any] = super().__getstate__()
        state["runner"] = _ChunkRunner(self.runner.objective)
        return state


class ProgressCallback(Callback):
    """A progress bar over generations and a small per-generation record.

    ``records`` holds one dict per generation: ``gen``, ``n_eval``, ``f1_min`` (best color
    error in the population) and ``f2_at_f1_min``.
    """

    def __init__(self, n_gen: int, show: bool = True):
        super().__init__()
        self.records: list[dict[str, float | int]] = []
        self.bar = pbar(total=n_gen, desc="NSGA-II", unit="gen") if show else None
        self.gen_offset = 0  # generations of an earlier phase of the same run

    def notify(self, algorithm: Any) -> None:
        F = algorithm.pop.get("F")
        i = int(np.argmin(F[:, 0]))
        self.records.append({"gen": self.gen_offset + int(algorithm.n_gen),
                             "n_eval": int(algorithm.evaluator.n_eval),
                             "f1_min": float(F[i, 0]), "f2_at_f1_min": float(F[i, 1])})
        if self.bar is not None:
            self.bar.update(1)
            self.bar.set_postfix(f1=f"{F[i, 0]:.4f}")

    def close(self) -> None:
        if self.bar is not None:
            self.bar.close()


#: The default choice is color first: the least spray time among the solutions whose f1 is
#: within this of the front's lowest f1 (RMS color distance on the 0-1 scale; 0.005 is about
#: 1.3 8-bit levels, below what a viewer tells apart and below the booth's sensor noise).
F1_TOLERANCE = 0.005
#: ... and that paint at least as much of the target's painted region as the lowest-f1
#: solution, less this share (so a cheaper solution never leaves the region unpainted).
COVERAGE_SLACK = 0.05


def constraint_violation(G: np.ndarray) -> np.ndarray:
    """(S,) the constraint violation of constraints G (S, C) (``G <= 0`` feasible): the sum of
    the positive parts, pymoo's CV; zeros without constraints."""
    G = np.asarray(G, dtype=np.float64)
    if G.ndim != 2 or G.shape[1] == 0:
        return np.zeros(len(G))
    return np.asarray(np.maximum(G, 0.0).sum(axis=1))


def choose(F: np.ndarray, *, time_budget_s: float | None = None,
           f1_tolerance: float = F1_TOLERANCE, coverage: np.ndarray | None = None,
           cv: np.ndarray | None = None) -> int:
    """Index of the chosen solution of a front F (S, 2) = [f1, f2]: color first.

    With a budget: the lowest f1 among solutions with f2 <= budget (the fastest one if none
    fits). Otherwise the lowest f1, or the least spray time among solutions within
    ``f1_tolerance`` of it that, when ``coverage`` is given, cover the target's painted
    region at least as well as the lowest-f1 solution less :data:`COVERAGE_SLACK`. With
    constraint violations ``cv``, only the feasible solutions (cv 0) are chosen from while
    any exists; with none, the least violation (then the lowest f1).

    Args:
        F: (S, 2) objectives.
        time_budget_s: spray-time budget, s.
        f1_tolerance: f1 slack of the default choice.
        coverage: (S,) optional share of the target's painted region each solution paints
            (:func:`target_coverage`).
        cv: (S,) optional constraint violation of each solution (:func:`constraint_violation`).
    """
    F = np.asarray(F, dtype=np.float64)
    if cv is not None:
        cv = np.asarray(cv, dtype=np.float64)
        feasible = np.flatnonzero(cv <= 0)
        if feasible.size == 0:
            return int(np.lexsort((F[:, 0], cv))[0])
        if feasible.size < len(F):
            sub = choose(F[feasible], time_budget_s=time_budget_s, f1_tolerance=f1_tolerance,
                         coverage=None if coverage is None else np.asarray(coverage)[feasible])
            return int(feasible[sub])
    if time_budget_s is not None:
        ok = np.flatnonzero(F[:, 1] <= time_budget_s)
        if ok.size == 0:
            return int(np.argmin(F[:, 1]))
        return int(ok[np.argmin(F[ok, 0])])
    best = int(np.lexsort((F[:, 1], F[:, 0]))[0])
    ok = F[:, 0] <= F[best, 0] + float(f1_tolerance)
    if coverage is not None:
        cov = np.asarray(coverage, dtype=np.float64)
        ok &= cov >= cov[best] - COVERAGE_SLACK
    ok[best] = True
    idx = np.flatnonzero(ok)
    return int(idx[np.lexsort((F[idx, 0], F[idx, 1]))[0]])


def knee(F: np.ndarray) -> int:
    """The knee of a front F (S, 2): after scaling both objectives to [0, 1] over the front,
    the solution farthest below the line through the two extremes (the former default
    choice; on fronts that reach a near-zero spray it is often "paint almost nothing")."""
    F = np.asarray(F, dtype=np.float64)
    if len(F) <= 2:
        return int(np.argmin(F[:, 0]))
    lo, hi = F.min(axis=0), F.max(axis=0)
    G = (F - lo) / np.where(hi > lo, hi - lo, 1.0)
    a, b = G[np.argmin(G[:, 0])], G[np.argmin(G[:, 1])]  # best f1, best f2
    d = b - a
    if np.linalg.norm(d) == 0:
        return int(np.argmin(F[:, 0]))

    def side(p: np.ndarray) -> np.ndarray:  # signed distance from the chord a -> b
        return np.asarray((d[0] * (p[..., 1] - a[1]) - d[1] * (p[..., 0] - a[0]))
                          / np.linalg.norm(d))

    toward_ideal = np.sign(side(np.zeros(2))) or 1.0
    return int(np.argmax(toward_ideal * side(G)))


def target_coverage(objective: ColorObjective, X: np.ndarray) -> np.ndarray:
    """(S,) share of the target's painted region (color more than ``PAINTED_DELTA`` from the
    base) that each solution's predicted color paints; 1 where the target paints nothing."""
    want = painted_mask(objective.target_rgb, objective.base_rgb)
    if not want.any():
        return np.ones(len(X))
    out = []
    for c in objective.chunks(X):
        _, colors, _ = objective.simulate(c)
        out.append(painted_mask(colors[:, want], objective.base_rgb[want]).mean(axis=1))
    return np.concatenate(out) if out else np.zeros(0)


@dataclass(frozen=True)
class OptimizationResult:
    """The outcome of one NSGA-II run.

    Attributes:
        X: (S, n_var) the non-dominated solutions, by increasing path time.
        F: (S, 2) their [f1, f2] (color RMS, the whole path's time in s).
        x_initial: (n_var,) the initial trajectory's decision vector; F_initial: its (2,).
        chosen: index into X / F of the chosen solution (:func:`choose`).
        n_evaluations: individuals evaluated; wall_s: the run's seconds (tables excluded);
        evaluation_s: seconds spent evaluating.
        history: per-generation records (:class:`ProgressCallback`).
        seed: the seed.
        G: (S, C) the film-thickness constraints of the front (C = 0 without specs);
        G_initial: (C,) the initial trajectory's.
        x_free: with constraints, the lowest-f1 solution of the generations run without them
            (a start for the refinement, :func:`spcp.planning.search.refine_chosen`), or None.
    """

    X: np.ndarray
    F: np.ndarray
    x_initial: np.ndarray
    F_initial: np.ndarray
    chosen: int
    n_evaluations: int
    wall_s: float
    evaluation_s: float
    history: list[dict[str, float | int]] = field(default_factory=list)
    seed: int = 0
    G: np.ndarray = field(default_factory=lambda: np.zeros((0, 0)))
    G_initial: np.ndarray = field(default_factory=lambda: np.zeros(0))
    x_free: np.ndarray | None = None

    def __post_init__(self) -> None:
        if self.G.shape[0] != len(self.F):  # no constraints: (S, 0)
            object.__setattr__(self, "G", np.zeros((len(self.F), 0)))

    @property
    def CV(self) -> np.ndarray:
        """(S,) constraint violation of the front (0: feasible)."""
        return constraint_violation(self.G)

    @property
    def feasible(self) -> np.ndarray:
        """(S,) bool: the front's solutions that meet every spec."""
        return np.asarray(self.CV <= 0)

    @property
    def cv_chosen(self) -> float:
        return float(self.CV[self.chosen])

    @property
    def x_chosen(self) -> np.ndarray:
        return np.asarray(self.X[self.chosen])

    @property
    def F_chosen(self) -> np.ndarray:
        return np.asarray(self.F[self.chosen])

    @property
    def evaluations_per_s(self) -> float:
        return self.n_evaluations / max(self.wall_s, 1e-9)


def _check_run_args(pop_size: int, n_gen: int) -> None:
    if isinstance(pop_size, bool) or int(pop_size) != pop_size or pop_size < 4:
        raise InputError("pop_size", f"population must be an integer >= 4, got {pop_size}")
    if isinstance(n_gen, bool) or int(n_gen) != n_gen or n_gen < 1:
        raise InputError("n_gen", f"generations must be an integer >= 1, got {n_gen}")


def initial_population(objective: ColorObjective, x0: np.ndarray, pop_size: int,
                       seed: int) -> np.ndarray:
    """(pop_size, n_var): the initial trajectory, then individuals uniform in the bounds.

    The sample's painted area lies within what the initial raster reaches, so every second
    random individual keeps the initial trajectory's gun state only on a random share
    (10-60 %) of the control points and has the gun off (confidence < 0.5) elsewhere;
    heights and speeds stay uniform. Drawn from ``seed`` alone.
    """
    rng = np.random.default_rng(seed)
    n = pop_size - 1
    X = objective.xl + rng.random((n, objective.n_var)) * (objective.xu - objective.xl)
    conf = objective.confidence_index
    keep = rng.random((n, conf.size)) < rng.uniform(0.1, 0.6, size=(n, 1))
    sparse = np.where(keep, x0[conf], 0.5 * rng.random((n, conf.size)))
    X[1::2, conf] = sparse[1::2]
    return np.vstack([x0, X])


#: with film-thickness constraints, the share of the generations NSGA-II first runs on color
#: and time alone (chosen on the closed-loop development case, docs/optimization.md)
FREE_SHARE = 0.5


def optimize(objective: ColorObjective, x_initial: np.ndarray, *, pop_size: int = 100,
             n_gen: int = 100, seed: int = 0, client: Any = None,
             time_budget_s: float | None = None,
             show_progress: bool = True, extra_initial: np.ndarray | None = None,
             free_share: float = FREE_SHARE) -> OptimizationResult:
    """Solve Eq. 26 with NSGA-II, starting from an initial trajectory.

    Args:
        objective: the problem's objectives and bounds.
        x_initial: (n_var,) decision vector of the initial trajectory (clipped to the bounds);
            it is one member of the initial population (see :func:`initial_population`).
        pop_size: NSGA-II population (and offspring per generation).
        n_gen: generations (the initial population counts as the first).
        seed: the random seed; the same seed gives the same front.
        client: optional Dask client (see :class:`TrajectoryProblem`).
        time_budget_s: pick the lowest f1 within this spray time (default: color first,
            :func:`choose`).
        show_progress: a progress bar over generations.
        extra_initial: (E, n_var) optional individuals (e.g. seeded from the target,
            :mod:`spcp.planning.search`) that replace the first E random members of the initial
            population (clipped to the bounds; at most pop_size - 1).
        free_share: with film-thickness constraints, the share of the generations run first
            on color and time alone; the rest run on the constrained problem from that
            population, which then holds solutions near the color optimum for constraint
            domination to choose the feasible ones among (from the initial raster alone the
            first feasible solutions found are far from it). Unused without constraints.

    Returns:
        The :class:`OptimizationResult`.
    """
    from pymoo.algorithms.moo.nsga2 import NSGA2
    from pymoo.optimize import minimize

    _check_run_args(pop_size, n_gen)
    x0 = np.clip(np.asarray(x_initial, dtype=np.float64).reshape(-1), objective.xl,
                 objective.xu)
    if x0.shape != (objective.n_var,):
        raise InputError("trajectory", f"initial decision vector has {x0.size} values, "
                                       f"expected {objective.n_var}")
    init = initial_population(objective, x0, int(pop_size), seed)
    if extra_initial is not None and len(extra_initial):
        extra = np.clip(np.atleast_2d(np.asarray(extra_initial, dtype=np.float64)),
                        objective.xl, objective.xu)[:int(pop_size) - 1]
        init[1:1 + len(extra)] = extra
    if not 0 <= free_share < 1:
        raise InputError("free_share", f"must be in [0, 1), got {free_share}")
    n_free = int(round(free_share * int(n_gen))) if objective.n_constr else 0
    n_free = min(n_free, int(n_gen) - 1)
    problem = TrajectoryProblem(objective, client)
    callback = ProgressCallback(int(n_gen), show_progress)
    n_eval, eval_s = 0, 0.0
    x_free = None
    t0 = time.perf_counter()
    try:
        if n_free > 0:
            free = TrajectoryProblem(objective, client, constrained=False)
            first = minimize(free, NSGA2(pop_size=int(pop_size), sampling=init,
                                         eliminate_duplicates=True),
                             ("n_gen", n_free), seed=int(seed), callback=callback,
                             verbose=False, copy_algorithm=False)
            init = np.asarray(first.pop.get("X"))
            F_free = np.asarray(first.pop.get("F"))
            x_free = init[int(np.lexsort((F_free[:, 1], F_free[:, 0]))[0])].copy()
            n_eval, eval_s = free.n_evaluations, free.evaluation_s
            callback.gen_offset = n_free
        res = minimize(problem, NSGA2(pop_size=int(pop_size), sampling=init,
                                      eliminate_duplicates=True),
                       ("n_gen", int(n_gen) - n_free), seed=int(seed), callback=callback,
                       verbose=False, copy_algorithm=False)
    finally:
        callback.close()
    wall = time.perf_counter() - t0
    if objective.n_constr:
        X, F, G = front(res.pop.get("X"), res.pop.get("F"), res.pop.get("G"))
    else:
        X, F, G = front(np.atleast_2d(res.X), np.atleast_2d(res.F), None)
    F0, G0 = objective.evaluate_fg(x0[None])
    cov = None if time_budget_s is not None else target_coverage(objective, X)
    chosen = choose(F, time_budget_s=time_budget_s, coverage=cov,
                    cv=constraint_violation(G) if objective.n_constr else None)
    return OptimizationResult(X, F, x0, F0[0], chosen, n_eval + problem.n_evaluations, wall,
                              eval_s + problem.evaluation_s, callback.records, int(seed), G,
                              G0[0], x_free)


def front(X: np.ndarray, F: np.ndarray, G: np.ndarray | None
          ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The front of a set of solutions, by increasing f2: the non-dominated ones (in F; with
    constraints G, among the feasible ones when any exists, else in F and the violation
    together), each distinct F once.

    Returns:
        (X, F, G) of the front; G is (S, 0) without constraints.
    """
    X, F = np.atleast_2d(X), np.atleast_2d(F)
    G = np.zeros((len(F), 0)) if G is None else np.atleast_2d(np.asarray(G, dtype=np.float64))
    cv = constraint_violation(G)
    if G.shape[1] and (cv <= 0).any():
        ok = cv <= 0
        X, F, G, cv = X[ok], F[ok], G[ok], cv[ok]
    keep = non_dominated(np.column_stack([F, cv]) if (cv > 0).any() else F)
    X, F, G = X[keep], F[keep], G[keep]
    _, first = np.unique(F, axis=0, return_index=True)
    first = np.sort(first)
    X, F, G = X[first], F[first], G[first]
    order = np.lexsort((F[:, 0], F[:, 1]))
    return X[order], F[order], G[order]


@contextlib.contextmanager
def dask_client(scheduler: str | None = None, workers: int | None = None,
                *, processes: bool = True) -> Iterator[Any]:
    """A Dask client for the run: a scheduler's address, a LocalCluster, or None.

    Args:
        scheduler: address of a running scheduler (``tcp://host:8786``).
        workers: start a LocalCluster with this many single-threaded workers instead.
        processes: LocalCluster workers as processes (True) or threads.

    Yields:
        A ``dask.distributed.Client``, or None when neither is given.
    """
    if scheduler and workers:
        raise InputError("scheduler", "give either a scheduler or workers, not both")
    if not scheduler and not workers:
        yield None
        return
    import distributed

    dask: Any = distributed  # its constructors carry no type hints

    if scheduler:
        try:
            client = dask.Client(scheduler, timeout="10s")
        except (OSError, TimeoutError, ValueError) as e:
            raise InputError("scheduler", f"cannot reach Dask scheduler {scheduler} "
                                            f"({e.__class__.__name__})") from None
        try:
            yield client
        finally:
            client.close()
        return
    assert workers is not None
    if int(workers) < 1:
        raise InputError("workers", f"need at least 1 worker, got {workers}")
    import dask as dask_core

    # No dashboard: dashboard_address=None alone still leaves the scheduler's HTTP server on
    # 127.0.0.1:8787 with its /info pages and /metrics. Without routes it serves nothing,
    # and it listens on a free port of 127.0.0.1, not on 8787 (nor on every interface).
    with dask_core.config.set({"distributed.scheduler.http.routes": [],
                               "distributed.worker.http.routes": []}):
        cluster = dask.LocalCluster(n_workers=int(workers), threads_per_worker=1,
                                    processes=processes, dashboard_address=None,
                                    scheduler_kwargs={"dashboard_address": "127.0.0.1:0"})
    with cluster, dask.Client(cluster) as client:
        yield client
