"""The closed loop on a booth case: target -> optimize -> paint in the booth -> score.

The paper's promise is that a trajectory optimized on *predicted* color paints the target
when a gun really sprays it. This experiment checks it end to end on a case the optimizer
never saw: the booth paints a target of its own on a plate (a partial raster, one paint, or
two paints), the optimizer starts from a full raster of the plate, and the chosen trajectory
is sprayed in the booth with its true physics (:mod:`spcp.booth.paint`) and scored with the
optimizer's own f1 (:mod:`spcp.planning.score`) beside spraying nothing and the initial raster.

Wiring only (booth, core, scoring); an experiment in the sense of docs/ARCHITECTURE.md.
The model is trained on booth groups A and B (never on the target); the target painting is a
raster of our own making on group B's plate (capture 2-1a's workpiece, a white plate).
"""
from __future__ import annotations

import json
import os
import shutil
import time
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Any, Sequence

import numpy as np

from spcp._plumbing.errors import InputError
from spcp._plumbing.fileio import write_text
from spcp.booth import protocols
from spcp.booth.deposition import HELD_OUT_PATTERN, SprayPattern
from spcp.booth.paint import paint_capture
from spcp.booth.protocols import polyline
from spcp.booth.workpieces import Workpiece
from spcp.experiments.booth_model import booth_captures, build_booth_model
from spcp.ingest.capture import load_capture
from spcp.ingest.clouds import Cloud, save_cloud
from spcp.ingest.coverage import nearest_pre_index
from spcp.ingest.dataset import calibrate_mode, simulate_thickness_um
from spcp.ingest.normals import estimate_normals
from spcp.models.gun import resolve_gun
from spcp.models.protocol import PRODUCT_KIND
from spcp.models.registry import load_model
from spcp.physics.trajectory import Trajectory
from spcp.planning.case import OptimizationCase, Part, PathOptions
from spcp.planning.objective import Bounds, match_target
from spcp.planning.plan import PlanOptions, plan
from spcp.planning.recalibrate import fit_film_scale, scaled_gun
from spcp.planning.score import score_capture, score_colors
from spcp.planning.search import SolveInfo

#: the workpiece: group B's first capture, a bare white 16 cm plate in its pre state
WORKPIECE_ID = "2-1a"
#: the new-base case's workpiece base: a group C test base (spcp.booth.protocols.C_TEST_BASES),
#: no color of the closed loop's training captures (groups A and B)
NEW_BASE = "orange yellow"
#: points per booth capture of the closed loop (its model's captures and its workpieces)
LOOP_POINTS = 3000


def _plate_path(work: Workpiece, rows_v_m: Sequence[float],
                u_range_m: tuple[float, float], height_m: float, speed_m_s: float) -> Trajectory:
    """A serpentine over the plate in its (u, v) frame: one row per ``rows_v_m``."""
    u, v, n = work.axes[:, 0], work.axes[:, 1], work.axes[:, 2]
    c = work.center_m + height_m * n
    pts, on = [], []
    for i, rv in enumerate(rows_v_m):
        a, b = (u_range_m if i % 2 == 0 else u_range_m[::-1])
        pts += [c + a * u + rv * v, c + b * u + rv * v]
        on += [True, False]
    return polyline(pts, speed_m_s, on[:-1], -n)


def target_passes(case: str) -> list[tuple[str, Trajectory]]:
    """The target's (paint, trajectory) passes on the plate (our own design, not tuned).

    ``one``: red over the lower-left part of the plate, two rows. ``two``: the same red,
    then a blue stripe along the top edge overlapping its right end. These two were used
    while developing the search; ``held-one`` (blue over the right half) and ``held-two``
    (green on the left, then a red stripe across the top) were fixed before any run and
    measured only at the end; ``coat`` (green in three overlapping rows: a full coat, the
    development case of the film-thickness spec) was added with the spec. ``held-one-b``
    (green over the lower right) and ``held-two-b``
    (blue across the middle, then a green stripe above its left part, overlapping it) were
    fixed after those had been measured, before the search was changed in response to them,
    and measured only after that change.
    """
    work = protocols.workpiece("B")
    red = ("red", _plate_path(work, (-0.035, -0.010), (-0.075, 0.025), 0.12, 0.08))
    if case == "one":
        return [red]
    if case == "two":
        blue = ("blue", _plate_path(work, (0.035,), (-0.02, 0.085), 0.12, 0.06))
        return [red, blue]
    if case == "coat":  # development case of the film-thickness spec (issue 22): a full coat
        return [("green", _plate_path(work, (-0.03, -0.005, 0.02), (-0.06, 0.04), 0.12, 0.06))]
    # held out: fixed before any measurement on them, never used while developing
    if case == "held-one":
        return [("blue", _plate_path(work, (0.0, 0.03), (-0.01, 0.075), 0.14, 0.07))]
    if case == "held-two":
        green = ("green", _plate_path(work, (-0.04, -0.015, 0.01), (-0.07, -0.02), 0.12, 0.07))
        return [green, ("red", _plate_path(work, (0.03,), (-0.06, 0.06), 0.10, 0.09))]
    # a second held-out pair, fixed (2026-12-16) after held-one/held-two had been measured and
    # before any change made in response to them, and before any run on these two
    if case == "held-one-b":
        return [("green", _plate_path(work, (-0.05, -0.025), (-0.02, 0.07), 0.13, 0.075))]
    if case == "held-two-b":
        blue = ("blue", _plate_path(work, (-0.03, -0.005), (-0.03, 0.07), 0.12, 0.07))
        return [blue, ("green", _plate_path(work, (0.02,), (-0.07, 0.01), 0.11, 0.08))]
    # fixed 2026-12-19 before any run on it, for the foreign-gun case (loop_case): red over
    # the upper left of the plate
    if case == "foreign-gun":
        return [("red", _plate_path(work, (0.02, 0.045), (-0.075, 0.0), 0.13, 0.075))]
    # fixed 2026-12-20 before any run on it, for the new-base case (loop_case): blue in two
    # rows across the middle of a 14 cm orange-yellow plate (group C's frame)
    if case == "new-base":
        plate_c = protocols.workpiece("C")
        return [("blue", _plate_path(plate_c, (-0.02, 0.005), (-0.05, 0.04), 0.12, 0.07))]
    # fixed 2026-12-20 before any run on it, a held-out case of the film-thickness spec (issue
    # 22): blue in three overlapping rows over the plate's upper middle, its coat area
    # (spec_loop.COAT_AREAS) between the outer rows' centre lines, 1 cm inside the rows' ends
    if case == "held-coat":
        return [("blue", _plate_path(work, (-0.01, 0.015, 0.04), (-0.04, 0.06), 0.13, 0.06))]
    raise InputError("case", f"unknown closed-loop case {case!r} (one of {', '.join(CASES)})")


def remove_painting(folder: Path, capture_id: str) -> None:
    """Remove an earlier run's booth painting before it is painted again: only a capture the
    booth painted under this id (its capture.json's id, its ``truth.npz``) and nothing else.

    Raises:
        InputError: the folder holds anything else (a capture is never removed).
    """
    if not folder.exists():
        return
    try:
        meta = json.loads((folder / "capture.json").read_text(encoding="utf-8"))
    except (OSError, ValueError):
        meta = None
    if not isinstance(meta, dict) or meta.get("id") != capture_id \
            or not (folder / "truth.npz").is_file() or not folder.is_dir():
        raise InputError(folder, f"is in the way of the painting {capture_id!r} and is not "
                                 f"an earlier one; a capture is never removed (move it)")
    shutil.rmtree(folder)


#: the closed-loop cases (:func:`target_passes`)
CASES = ("one", "two", "coat", "held-one", "held-two", "held-one-b", "held-two-b", "foreign-gun",
         "new-base", "held-coat")


@dataclass(frozen=True)
class LoopCase:
    """A closed-loop case: the target's passes and the booth's true gun.

    Attributes:
        name: the case (:data:`CASES`).
        passes: the target's (paint, trajectory) passes on the plate.
        pattern: the booth's true gun for the target and every painting (None: its usual
            one, the gun the booth's captures and so the model's calibration come from).
        workpiece: the booth capture (group, id) whose bare part is painted.
    """

    name: str
    passes: tuple[tuple[str, Trajectory], ...]
    pattern: SprayPattern | None = None
    workpiece: tuple[str, str] = ("B", WORKPIECE_ID)


def loop_case(case: str) -> LoopCase:
    """The case ``case``: ``foreign-gun`` is sprayed (target and paintings) by the held-out
    gun :data:`spcp.booth.deposition.HELD_OUT_PATTERN`, a single tapered Gaussian the model
    was never calibrated on; every other case by the booth's usual gun. ``new-base`` paints
    the bare plate of group C's first capture on :data:`NEW_BASE`, a base color none of the
    model's captures has; every other case the white plate :data:`WORKPIECE_ID`."""
    pattern = HELD_OUT_PATTERN if case == "foreign-gun" else None
    passes = tuple(target_passes(case))
    if case == "new-base":
        first = next(r.id for r in protocols.table_c().itertuples() if r.base == NEW_BASE)
        return LoopCase(case, passes, pattern, ("C", first))
    return LoopCase(case, passes, pattern)


def build_model(folder: str | os.PathLike, *, points: int = LOOP_POINTS,
                kind: str = PRODUCT_KIND,
                epochs: int | None = None, seed: int = 0, groups: Sequence[str] = ("A", "B"),
                calibrate: bool | str = "profile") -> Path:
    """The closed loop's model: booth captures of ``groups`` (``folder/booth/``), their dataset
    (profile-calibrated by default) and a model folder with its ``gun.json``
    (:func:`spcp.experiments.booth_model.build_booth_model`); reused when already there.
    Returns the model folder."""
    folder = Path(folder)
    model_dir = folder / f"model-{kind}-{calibrate_mode(calibrate)}"
    if (model_dir / "gun.json").is_file():
        return model_dir
    caps = [c for g in groups
            for c in sorted(booth_captures(folder / "booth", {g: None}, points=points,
                                           seed=seed))]
    build_booth_model(model_dir, caps, kind=kind, seed=seed, calibrate=calibrate,
                      epochs=epochs)
    return model_dir


#: the closed loop's search settings (bounds, 36 control points per pass: on the development
#: cases ``one`` and ``two`` they painted f1 0.120 and 0.181 against 0.189 and 0.255 with 24)
LOOP_OPTIONS = PlanOptions(bounds=Bounds((0.06, 0.25), (0.03, 0.5)),
                           path=PathOptions(n_control=36))


@dataclass(frozen=True)
class Painted:
    """A coloring scored against the target: predicted and (when sprayed) painted.

    Attributes:
        predicted_f1, predicted_iou: of the model's prediction (Eq. 26's f1, region IoU).
        painted_f1, painted_iou: of the booth's painting.
        f2_s: its path time, s (Eq. 26's f2).
        predicted_in_spec, painted_in_spec: per film-thickness spec of the run, the share of
            its region in spec, predicted and as the booth laid it (empty without specs).
    """

    predicted_f1: float
    painted_f1: float
    predicted_iou: float
    painted_iou: float
    f2_s: float
    predicted_in_spec: tuple[float, ...] = ()
    painted_in_spec: tuple[float, ...] = ()


@dataclass(frozen=True)
class LoopRound:
    """One optimize-and-paint round of :func:`run_case`.

    Attributes:
        round: 1, 2, ...
        film_scale: the per-pass film scale the round's guns had (1 in the first round).
        setup_s, search_s: seconds building the cases and searching (all layouts, polish).
        search: how the search went.
        scores: the chosen solution, predicted and painted.
        passes_used: per pass, whether the chosen solution opens the gun.
        film_scale_fit: the test painting's rescale for the next round
            (:func:`spcp.planning.recalibrate.fit_film_scale`), None in the last round.
    """

    round: int
    film_scale: tuple[float, ...]
    setup_s: float
    search_s: float
    search: SolveInfo
    scores: Painted
    passes_used: tuple[bool, ...]
    film_scale_fit: dict[str, Any] | None = None

    def to_dict(self) -> dict[str, Any]:
        search = {**self.search.to_dict(), "search_s": self.search_s}
        out: dict[str, Any] = {"round": self.round, "film_scale": list(self.film_scale),
                               "setup_s": self.setup_s, "search": search,
                               **{k: getattr(self.scores, k) for k in (
                                   "predicted_f1", "painted_f1", "predicted_iou",
                                   "painted_iou", "f2_s")},
                               "passes_used": list(self.passes_used)}
        # the last round has no fit: its key is left out, as closed_loop.json always had it
        fit = {} if self.film_scale_fit is None else {"film_scale_fit": self.film_scale_fit}
        return out | fit


@dataclass(frozen=True)
class LoopSummary:
    """The outcome of one closed-loop case (``closed_loop.json``, :meth:`to_dict`).

    Attributes:
        case, paints, strategy, pop_size, n_gen, seed, n_points: what ran.
        nothing_f1, nothing_iou: spraying nothing, against the target.
        initial: the initial raster (the first layout's, gun on everywhere).
        rounds: every round; the last one's choice is the result.
        repeat_f1, repeat_iou: the target's own trajectories painted again, in a session of
            their own: the best any trajectory can paint (spray errors and sensor noise).
        foreign_gun: the booth sprayed with a gun the model was not calibrated on.
    """

    case: str
    paints: tuple[str, ...]
    strategy: str
    pop_size: int
    n_gen: int
    seed: int
    n_points: int
    nothing_f1: float
    nothing_iou: float
    initial: Painted
    rounds: tuple[LoopRound, ...]
    repeat_f1: float
    repeat_iou: float
    foreign_gun: bool = False

    @property
    def chosen(self) -> LoopRound:
        return self.rounds[-1]

    @property
    def ratio_to_best_baseline(self) -> float:
        """The painted f1 over the better of spraying nothing and the initial raster."""
        ref = min(self.nothing_f1, self.initial.painted_f1)
        return self.chosen.scores.painted_f1 / ref if ref > 0 else float("inf")

    @property
    def done(self) -> bool:
        """The goal: at most 0.3 of the best baseline and a painted IoU of 0.7 or more."""
        c = self.chosen.scores
        return bool(self.ratio_to_best_baseline <= 0.3 and c.painted_iou >= 0.7)

    @property
    def ratio_to_repeat(self) -> float:
        """The painted f1 over the target's own trajectories painted again (1: as good as
        the trajectory that made the target)."""
        return self.chosen.scores.painted_f1 / self.repeat_f1 if self.repeat_f1 > 0 \
            else float("inf")

    def to_dict(self) -> dict[str, Any]:
        return {"case": self.case, "paints": list(self.paints), "strategy": self.strategy,
                "pop_size": self.pop_size, "n_gen": self.n_gen, "seed": self.seed,
                "n_points": self.n_points,
                "nothing": {"f1": self.nothing_f1, "iou": self.nothing_iou},
                "initial": asdict(self.initial),
                "rounds": [r.to_dict() for r in self.rounds],
                "chosen": self.chosen.to_dict(),
                "repeat": {"painted_f1": self.repeat_f1, "painted_iou": self.repeat_iou},
                "foreign_gun": self.foreign_gun,
                "ratio_to_best_baseline": self.ratio_to_best_baseline,
                "ratio_to_repeat": self.ratio_to_repeat, "done": self.done}


def run_case(out_dir: str | os.PathLike, model_dir: str | os.PathLike, case: str,
             options: PlanOptions = LOOP_OPTIONS, *, gun: str | None = None,
             rounds: int = 1, points: int = LOOP_POINTS) -> LoopSummary:
    """One closed-loop case: target, optimize, paint the choice in the booth, score.

    Every painting is a session of its own (``spcp.booth.paint.paint_capture``'s ``stream``):
    the target, the initial raster, each round's choice and a repeat of the target's own
    trajectories draw their spray errors and sensor noise independently, so no result shares
    the target's luck.

    Args:
        out_dir: folder for the target capture, the run and the painted capture.
        model_dir: model folder with ``gun.json`` (:func:`build_model`).
        case: a case of :data:`CASES` (:func:`loop_case`).
        options: the search (default :data:`LOOP_OPTIONS`; its ``layouts``, default
            ``spcp.planning.search.DEFAULT_LAYOUTS``: the lowest predicted f1 wins, and
            "initial raster" is the first one's).
        gun: the gun to plan with (``spcp.models.gun.resolve_gun``'s override, e.g.
            ``"consensus"`` for a model whose calibrated captures' guns differ).
        rounds: optimize-and-paint rounds; after each but the last, the gun's rate is
            rescaled from the painting's measured colors (:mod:`spcp.planning.recalibrate`)
            and the optimization runs again; the last round's choice is the result.
        points: points per capture of a workpiece the case writes (``new-base``'s plate;
            as many as :func:`build_model`'s captures).

    Returns:
        The :class:`LoopSummary` (also ``out_dir/closed_loop.json``).
    """
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    spec = loop_case(case)
    group, work_id = spec.workpiece
    workpiece = out.parent / "booth" / group / work_id
    if group != "B":  # written beside the model's captures (the booth's seed 0)
        booth_captures(out.parent / "booth", {group: [work_id]}, points=points)
    if not workpiece.is_dir():
        raise InputError(workpiece, "missing; run build_model first")
    paints = [p for p, _ in spec.passes]
    target_dir = out / "target"
    if not target_dir.exists():
        paint_capture(workpiece, [t for _, t in spec.passes], paints, target_dir,
                      capture_id=f"target-{case}", stream="target", pattern=spec.pattern)
    target = load_capture(target_dir).post
    work = load_capture(workpiece)
    model = load_model(model_dir)
    model_gun = resolve_gun(model_dir, gun)
    part = Part(work.pre.points_m, estimate_normals(work.pre.points_m, toward=(0.0, 0.0, 0.0)),
                work.pre.colors)
    nothing = score_colors(part.base_rgb, part.base_rgb,
                           match_target(part.points_m, target.points_m, target.colors)[0])

    def paint(trajectories: Sequence[Trajectory | None], name: str
              ) -> tuple[dict[str, Any], Path | None]:
        use = [(t, p) for t, p in zip(trajectories, paints) if t is not None]
        folder = out / name
        remove_painting(folder, f"{case}-{name}")
        if not use:  # the gun never opens: the workpiece as it is
            return dict(nothing), None
        paint_capture(workpiece, [t for t, _ in use], [p for _, p in use], folder,
                      capture_id=f"{case}-{name}", stream=name, pattern=spec.pattern)
        return score_capture(folder, target.points_m, target.colors,
                             specs=options.specs), folder

    def painted(oc: OptimizationCase, x: np.ndarray, name: str
                ) -> tuple[dict[str, Any], Path | None]:
        return paint(oc.trajectories(x), name)

    repeat, _ = paint([t for _, t in spec.passes], "painted-repeat")

    done: list[LoopRound] = []
    initial: Painted | None = None
    scale = np.ones(len(paints))
    for r in range(int(rounds)):
        t0 = time.perf_counter()
        found = plan(model, part, target, paints, model_gun, options,
                     pass_guns=[scaled_gun(model_gun, float(sc)) for sc in scale])
        setup_s = sum(v.setup_s for v in found.info.layouts.values())
        search_s = time.perf_counter() - t0 - setup_s  # all layouts and the polish
        obj, res = found.objective, found.result
        _, c_pred, _ = obj.simulate(np.vstack([res.x_initial, res.x_chosen]))
        save_cloud(out / f"predicted-chosen-{r + 1}.ply",
                   Cloud(part.points_m, np.clip(c_pred[1], 0.0, 1.0)))
        if initial is None:  # the first layout's initial path (the gun on everywhere)
            first = found.initial_case
            init_scores, _ = painted(first, first.x_initial, "painted-initial")
            _, c_first, _ = first.objective.simulate(first.x_initial[None])
            pred_init = score_colors(c_first[0], obj.base_rgb, obj.target_rgb)
            initial = Painted(pred_init["f1"], init_scores["f1"], pred_init["iou"],
                              init_scores["iou"],
                              float(first.objective.evaluate(first.x_initial[None])[0, 1]))
        chosen, folder = painted(found.case, res.x_chosen, f"painted-chosen-{r + 1}")
        pred = score_colors(c_pred[1], obj.base_rgb, obj.target_rgb)
        in_spec = (tuple(rep.in_spec for rep in found.spec_reports()),
                   tuple(float(d["in_spec"]) for d in chosen.get("spec", [])))
        fit = None
        if folder is not None and r + 1 < int(rounds):
            # the next round's gun: rescaled so the model predicts this painting's measured
            # colors (a test spray; the capture's colors, not the booth's truth)
            cap = load_capture(folder)
            t_sim = np.array([simulate_thickness_um(cap.post.points_m, p.gun, t)
                              if t is not None else np.zeros(len(cap.post.points_m))
                              for p, t in zip(obj.passes, found.trajectories())])
            base = cap.pre.colors[nearest_pre_index(cap.pre, cap.post.points_m)]
            s_fit, fit_info = fit_film_scale(model, base, t_sim, paints, cap.post.colors)
            fit = {"scale": s_fit.tolist(), **fit_info}
        done.append(LoopRound(r + 1, tuple(float(v) for v in scale), setup_s, search_s,
                              found.info,
                              Painted(pred["f1"], chosen["f1"], pred["iou"], chosen["iou"],
                                      float(res.F_chosen[1]), *in_spec),
                              tuple(t is not None for t in found.trajectories()), fit))
        if fit is not None:
            scale = scale * np.asarray(fit["scale"])
    assert initial is not None  # set in the first round
    summary = LoopSummary(case, tuple(paints), options.strategy, options.pop_size,
                          options.n_gen, options.seed, len(part), nothing["f1"],
                          nothing["iou"], initial, tuple(done), repeat["f1"], repeat["iou"],
                          spec.pattern is not None)
    write_text(out / "closed_loop.json", json.dumps(summary.to_dict(), indent=1) + "\n")
    return summary


def format_summary(s: LoopSummary) -> str:
    """One line per result: f1 predicted beside painted, IoU, spray time."""
    c, i = s.chosen, s.initial
    return (f"case {s.case} ({' then '.join(s.paints)}, {s.strategy}, round {c.round}, "
            f"film scale {'/'.join(f'{x:.2f}' for x in c.film_scale)}): nothing f1 "
            f"{s.nothing_f1:.3f}; initial raster f1 {i.painted_f1:.3f} painted "
            f"(pred. {i.predicted_f1:.3f}), IoU {i.painted_iou:.2f}, {i.f2_s:.1f} s; "
            f"chosen f1 {c.scores.painted_f1:.3f} painted (pred. {c.scores.predicted_f1:.3f}), "
            f"IoU {c.scores.painted_iou:.2f} (pred. {c.scores.predicted_iou:.2f}), "
            f"{c.scores.f2_s:.1f} s, passes used {list(c.passes_used)}; the target's own "
            f"trajectories repainted f1 {s.repeat_f1:.3f}; painted/best baseline "
            f"{s.ratio_to_best_baseline:.2f} -> {'DONE' if s.done else 'not done'}")
