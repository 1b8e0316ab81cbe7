"""Plan a trajectory: the one entry point of the planning layer.

``plan(model, part, target, paints, gun, options)`` sets up Eq. 26 for a part and a target
sample (:func:`spcp.planning.case.make_case`), searches it (:mod:`spcp.planning.search`: from
each initial path of ``options.layouts``, or from a given trajectory) and returns a
:class:`Plan`: the winning case, its NSGA-II result and how the search went. ``spcp
optimize``, the closed loop, the lure cases, the notebooks and the editor all plan through
here; :func:`plan_on` searches a case that already exists (the editor's, whose tables are
built once for many edits).
"""
from __future__ import annotations

from dataclasses import dataclass, field, replace
from typing import Any, Sequence

import numpy as np

from spcp._plumbing.errors import InputError
from spcp.ingest.clouds import Cloud
from spcp.models.protocol import ColorModel
from spcp.physics.guns import Gun
from spcp.physics.trajectory import Trajectory
from spcp.planning.case import OptimizationCase, Part, PathOptions, make_case
from spcp.planning.objective import Bounds, ColorObjective
from spcp.planning.optimize import FREE_SHARE, OptimizationResult
from spcp.planning.search import (STRATEGIES, SolveInfo, check_layouts, polish, solve,
                                  solve_layouts)
from spcp.planning.spec import FilmSpec, SpecReport, spec_report
from spcp.planning.spec_raster import plan_spec_start


@dataclass(frozen=True)
class PlanOptions:
    """How a plan is searched. The defaults are ``spcp optimize``'s.

    Attributes:
        bounds: box constraints of Eq. 26.
        path: the initial path's layout (control points, raster pitch, path sampling).
        strategy: ``"full"`` (seeded from the target, knots at its edges, refined after
            NSGA-II), ``"seeded"`` (without the refinement) or ``"nsga"`` (NSGA-II alone).
        layouts: initial paths to search from (names of ``spcp.planning.search.LAYOUTS``;
            None: ``DEFAULT_LAYOUTS``); the lowest predicted f1 wins (with specs, a solution
            that meets them first). Not with a given trajectory, which is the path itself.
        pop_size, n_gen, seed: NSGA-II's population, generations and seed.
        refine_iter: iterations of the full strategy's refinement.
        polish_iter: further refinement iterations of the winner (full strategy only).
        time_budget_s: the lowest f1 within this spray time (None: color first).
        chunk: individuals per batched evaluation.
        show_progress: progress bars.
        specs: film-thickness specs (:class:`spcp.planning.spec.FilmSpec`): constraints of
            the search; the choice meets them when any solution found does.
        free_share: with specs, the share of NSGA-II's generations run on color and time
            alone first (:data:`spcp.planning.optimize.FREE_SHARE`).
        film_gun: the gun that simulates the dry film the specs constrain, fitted to a test
            painting's gauge readings (:func:`spcp.planning.recalibrate.fit_dft_gun`); None:
            the planning gun's own film.
        spec_start: with specs (and no given trajectory), also search from a coating raster
            designed from the specs' regions and the film gun
            (:func:`spcp.planning.spec_raster.plan_spec_start`, the layout ``"spec"``).
    """

    bounds: Bounds = field(default_factory=Bounds)
    path: PathOptions = field(default_factory=PathOptions)
    strategy: str = "full"
    layouts: tuple[str, ...] | None = None
    pop_size: int = 100
    n_gen: int = 100
    seed: int = 0
    refine_iter: int = 40
    polish_iter: int = 0
    time_budget_s: float | None = None
    chunk: int = 100
    show_progress: bool = False
    specs: tuple[FilmSpec, ...] = ()
    free_share: float = FREE_SHARE
    film_gun: Gun | None = None
    spec_start: bool = True

    def __post_init__(self) -> None:
        object.__setattr__(self, "specs", tuple(self.specs))
        for sp in self.specs:
            if not isinstance(sp, FilmSpec):
                raise InputError("specs", f"expected FilmSpec entries, got {type(sp).__name__}")
        if self.strategy not in STRATEGIES:
            raise InputError("strategy", f"unknown strategy {self.strategy!r} "
                                         f"(one of {', '.join(STRATEGIES)})")
        if self.layouts is not None:
            object.__setattr__(self, "layouts", tuple(check_layouts(self.layouts)))
        for name, lo, hi in (("pop_size", 4, 100_000), ("n_gen", 1, 1_000_000),
                             ("refine_iter", 0, 100_000), ("polish_iter", 0, 100_000),
                             ("chunk", 1, 100_000), ("seed", 0, 2 ** 32 - 1)):
            v = getattr(self, name)
            if isinstance(v, bool) or not isinstance(v, (int, np.integer)) or not lo <= v <= hi:
                raise InputError(name, f"need an integer in {lo} to {hi}, got {v!r}")
        if self.polish_iter > 0 and self.strategy != "full":
            raise InputError("polish_iter", f"refines the full search's choice; the "
                                            f"{self.strategy} strategy has no refinement")
        if not (np.isfinite(self.free_share) and 0 <= self.free_share < 1):
            raise InputError("free_share", f"must be in [0, 1), got {self.free_share}")
        b = self.time_budget_s
        if b is not None and not (np.isfinite(b) and 0 < b <= 1e6):
            raise InputError("time_budget_s", f"must be > 0 and at most 1e6 s, got {b}")

    def solve_kwargs(self) -> dict[str, Any]:
        return {"pop_size": self.pop_size, "n_gen": self.n_gen, "seed": self.seed,
                "strategy": self.strategy, "refine_iter": self.refine_iter,
                "time_budget_s": self.time_budget_s, "show_progress": self.show_progress,
                "free_share": self.free_share}


@dataclass
class Plan:
    """A searched plan.

    Attributes:
        case: the winning layout's case (its objective, its initial decision vector).
        result: its NSGA-II result; ``result.x_chosen`` is the chosen solution.
        info: how the search went (:class:`spcp.planning.search.SolveInfo`).
        initial_case: the first layout's case, whose initial decision vector is the gun-on
            slicing raster that reports compare with (the winner's own when one path).
    """

    case: OptimizationCase
    result: OptimizationResult
    info: SolveInfo
    initial_case: OptimizationCase

    @property
    def objective(self) -> ColorObjective:
        return self.case.objective

    def trajectories(self) -> list[Trajectory | None]:
        """The chosen solution's trajectory per pass (None: the gun never opens)."""
        return self.case.trajectories(self.result.x_chosen)

    def predicted_rgb(self) -> np.ndarray:
        """(N, 3) the chosen solution's predicted colors on the part."""
        _, colors, _ = self.objective.simulate(self.result.x_chosen[None])
        return np.asarray(colors[0])

    def thickness_um(self) -> np.ndarray:
        """(N,) the chosen solution's predicted dry film on the part, um (the objective's
        film gun's, else the total simulated film)."""
        return np.asarray(self.objective.dry_film_um(self.result.x_chosen[None])[0])

    def spec_reports(self) -> list[SpecReport]:
        """How the chosen solution's predicted film meets each spec (empty without specs)."""
        obj = self.objective
        return spec_report(self.thickness_um(), obj.specs, obj.spec_masks) if obj.specs else []


def plan(model: ColorModel, part: Part, target: Cloud, paints: Sequence[str], gun: Gun,
         options: PlanOptions | None = None, *, trajectory: Trajectory | None = None,
         pass_guns: Sequence[Gun] | None = None, client: Any = None) -> Plan:
    """Plan the paint passes that make ``part`` look like ``target``.

    Args:
        model: a fitted color model (``spcp.models.registry.load_model``).
        part: the workpiece (points, normals, base colors).
        target: the sample of how it should look (a colored cloud on the part).
        paints: one paint per pass, in spraying order.
        gun: the spray gun (``spcp.models.gun.resolve_gun`` gives a model's own).
        options: how to search (default :class:`PlanOptions`).
        trajectory: an initial trajectory to start from instead of the slicing raster.
        pass_guns: a gun per pass (default ``gun`` for each).
        client: optional ``dask.distributed.Client`` to evaluate on.

    Raises:
        InputError: unknown paints, empty or mismatched clouds, bad options, layouts given
            with a trajectory.
    """
    opts = options or PlanOptions()
    if trajectory is not None and opts.layouts is not None:
        raise InputError("layouts", "come with the slicing raster; a given trajectory is the "
                                    "path itself")

    def build(sweep: str | None, spacing_m: float | None) -> OptimizationCase:
        path = replace(opts.path, sweep=sweep, spacing_m=spacing_m)
        return make_case(model, part, target, paints, gun, bounds=opts.bounds, path=path,
                         trajectory=trajectory, pass_guns=pass_guns, chunk=opts.chunk,
                         show_progress=opts.show_progress, specs=opts.specs,
                         film_gun=opts.film_gun)

    kw = opts.solve_kwargs()
    if trajectory is not None:
        case = build(opts.path.sweep if isinstance(opts.path.sweep, str) else None,
                     opts.path.spacing_m)
        return plan_on(case, opts, client=client)
    spec_case = None
    if opts.specs and opts.spec_start:
        def spec_case() -> OptimizationCase:
            start = plan_spec_start(model, part, target, paints, gun, opts.specs, opts.bounds,
                                    film_gun=opts.film_gun)
            path = replace(opts.path, sweep=None, spacing_m=None)
            return make_case(model, part, target, paints, gun, bounds=opts.bounds, path=path,
                             trajectory=start.trajectory, pass_guns=pass_guns,
                             chunk=opts.chunk, show_progress=opts.show_progress,
                             specs=opts.specs, film_gun=opts.film_gun)
    case, res, info, first = solve_layouts(build, opts.path.spacing_m or gun.radius_m,
                                           layouts=opts.layouts, polish_iter=opts.polish_iter,
                                           client=client, spec_case=spec_case, **kw)
    return Plan(case, res, info, first)


def plan_on(case: OptimizationCase, options: PlanOptions | None = None, *,
            start: np.ndarray | None = None, client: Any = None) -> Plan:
    """Search a case that already exists (its objective's tables are reused).

    Args:
        case: the case (:func:`spcp.planning.case.make_case`).
        options: the search settings (its ``path``, ``layouts`` and ``specs`` do not apply:
            the case's path and its objective's specs are the ones searched).
        start: (n_var,) the decision vector to start from (default the case's initial one).
        client: optional Dask client.
    """
    opts = options or PlanOptions()
    if opts.specs and any(a is not b for a, b in zip(opts.specs, case.objective.specs)) \
            or len(opts.specs) not in (0, len(case.objective.specs)):
        raise InputError("specs", "plan_on searches the case's own specs; give them to "
                                  "make_case")
    if start is not None:
        x = np.clip(np.asarray(start, dtype=np.float64).reshape(-1), case.objective.xl,
                    case.objective.xu)
        if x.shape != case.x_initial.shape:
            raise InputError("start", f"expected {case.x_initial.size} values, got {x.size}")
        case = OptimizationCase(case.objective, x, case.target_distance_m)
    res, info = solve(case, client=client, **opts.solve_kwargs())
    if opts.strategy == "full":
        res = polish(case.objective, res, info, opts.polish_iter, opts.time_budget_s)
    return Plan(case, res, info, case)
