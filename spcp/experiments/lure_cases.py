"""The lure optimization cases of Figs. 16-18: the booth paints a sample on the lure, NSGA-II
(:mod:`spcp.planning.optimize`) searches Eq. 26 for trajectories that reproduce it.

:func:`lure_sample` is the booth's lure as the camera sees it before and after a case's sample
spraying; :func:`paint_in_booth` sprays any trajectories on it with the booth's true physics
and :func:`painted_scores` scores the optimized ones painted so; :func:`run_lure_case` runs the
cases end to end and writes Figs. 16-18; :func:`optimize_stage` is its stage of
``spcp reproduce``.
"""
from __future__ import annotations

import json
import os
import time
from pathlib import Path
from typing import Sequence

import numpy as np

from spcp._plumbing import progress
from spcp._plumbing.errors import InputError
from spcp._plumbing.fileio import atomic_path, write_text
from spcp.booth import protocols
from spcp.booth.deposition import realize
from spcp.booth.generate import layer_thickness_um, surface_colors
from spcp.booth.sensor import D435I, grid_step_px, scan, sense
from spcp.booth.workpieces import lure
from spcp.experiments.run_outputs import write_outputs
from spcp.experiments.stages import Context
from spcp.figures import optimization as figs
from spcp.figures import render
from spcp.ingest.clouds import Cloud
from spcp.ingest.coverage import region_iou
from spcp.ingest.normals import estimate_normals
from spcp.models.base import ColorModel
from spcp.models.registry import load_model
from spcp.physics.trajectory import Trajectory
from spcp.planning.case import OptimizationCase, Part, PathOptions, make_case
from spcp.planning.objective import Bounds
from spcp.planning.optimize import OptimizationResult
from spcp.planning.plan import PlanOptions, plan_on
from spcp.planning.score import PAINTED_DELTA, painted_mask, score_colors

#: The lure cases of Figs. 17-18: each is the sample's paint passes, every pass a booth lure
#: raster (keywords of ``spcp.booth.protocols.lure_raster``).
LURE_CASES: dict[str, tuple[tuple[str, dict], ...]] = {
    # case 1: green over the back of the front part, on a raster of its own (not L-1's own
    # path: L-1 is one of the optimizer's model's training captures)
    "case1": (("green", {"x_range_m": (-0.06, 0.0), "dorsal_m": (0.021, 0.012)}),),
    # case 2: green over the back, then blue along the top: a dark back over the white belly
    # with a green gradient between
    "case2": (("green", {"x_range_m": (-0.065, 0.045), "dorsal_m": (0.022, 0.010)}),
              ("blue", {"x_range_m": (-0.065, 0.045), "dorsal_m": (0.030,)})),
}
LURE_BOUNDS = Bounds(height_m=(0.05, 0.14), speed_m_s=(0.03, 0.30))


def _rng(seed: int, what: str) -> np.random.Generator:
    return np.random.default_rng(np.random.SeedSequence([int(seed), len(what),
                                                         sum(map(ord, what)), 8]))


def lure_sample(case: str, *, n_points: int = 20000, seed: int = 0) -> dict:
    """The booth's lure as the camera sees it, before and after a case's sample spraying.

    Returns:
        dict with ``points_m`` (N, 3) measured points, ``base_rgb`` and ``target_rgb`` (N, 3)
        measured colors before and after (8-bit levels / 255), ``thickness_um`` (N, L) the
        true film of each pass, ``paints`` and ``trajectories`` (the sample's passes), ``gun``
        (the booth's nominal gun), and for :func:`paint_in_booth` only (the booth's truth,
        never the optimizer's) ``surface_m`` / ``normals`` (N, 3) the true surface points
        and normals, ``case`` and ``seed``.
    """
    if case not in LURE_CASES:
        raise InputError("case", f"unknown lure case {case!r} (use {', '.join(LURE_CASES)})")
    work = lure()
    surf = scan(D435I, work, grid_step_px(D435I, work, int(n_points)), _rng(seed, "scan"))
    passes = LURE_CASES[case]
    trajs = [protocols.lure_raster(work, **kw) for _, kw in passes]
    base = surface_colors(protocols.LURE_COAT, [], np.zeros((len(surf.surface_m), 0)))
    pts, base8 = sense(D435I, surf.surface_m, base, _rng(seed, "pre" + case))
    sample = {"points_m": pts, "base_rgb": base8 / 255.0, "paints": [p for p, _ in passes],
              "trajectories": trajs, "gun": protocols.nominal_gun(protocols.LURE_HEIGHT_M),
              "surface_m": surf.surface_m, "normals": surf.normals, "case": case,
              "seed": int(seed)}
    sample["target_rgb"], sample["thickness_um"] = paint_in_booth(sample, trajs,
                                                                  sample["paints"])
    return sample


def paint_in_booth(sample: dict, trajectories: Sequence[Trajectory | None],
                   paints: Sequence[str], *, stream: str = "") -> tuple[np.ndarray, np.ndarray]:
    """Spray trajectories in order on a lure sample's surface with the booth's true physics.

    The same pieces as ``spcp booth paint`` (:mod:`spcp.booth.paint`) on the lure of
    :func:`lure_sample` (which has no capture folder): each pass is a fresh spraying of the
    booth's true gun (:func:`spcp.booth.deposition.realize`: the three-Gaussian cone, transfer
    loss, this spraying's flow / position / tilt errors) with a random stream of its own, the
    film is rendered with Kubelka-Munk layers over the lure's coat and the sensor reports it.

    Args:
        sample: :func:`lure_sample`'s dict (its true surface, case and seed are used).
        trajectories: per pass, a :class:`spcp.physics.trajectory.Trajectory` in the camera frame,
        or
            None for a pass whose gun never opens (not sprayed; the others keep their streams).
        paints: the paint of each pass.
        stream: names the random streams of the sprayings and of the sensor. ``""`` is the
            sample's own (painting the sample's trajectories then gives its target exactly);
            another name is another spraying of the same trajectories, as a repeat in the
            booth would be.

    Returns:
        ``(rgb, thickness_um)``: (N, 3) measured colors (8-bit levels / 255) at the sample's
        points, and (N, L) the true film of each sprayed pass.
    """
    if len(trajectories) != len(paints):
        raise InputError("paints", f"give one paint per trajectory ({len(trajectories)} "
                                   f"trajectories, {len(paints)} paints)")
    case, seed = sample["case"], sample["seed"]
    sprayings = [realize(p, tr, _rng(seed, f"{stream}spray{j}{case}"))
                 for j, (p, tr) in enumerate(zip(paints, trajectories)) if tr is not None]
    thick = layer_thickness_um(sprayings, sample["surface_m"], sample["normals"])
    painted = surface_colors(protocols.LURE_COAT, sprayings, thick)
    _, post8 = sense(D435I, sample["surface_m"], painted, _rng(seed, f"{stream}post{case}"))
    return post8 / 255.0, thick


def prepare_case(model: ColorModel, sample: dict, *,
                 show_progress: bool = True) -> tuple[OptimizationCase, float]:
    """The optimization case of a lure sample, from the slicing raster of the whole visible
    flank with the gun on everywhere; and the seconds the set-up took."""
    pts = sample["points_m"]
    part = Part(pts, estimate_normals(pts, toward=(0.0, 0.0, 0.0)), sample["base_rgb"])
    t0 = time.perf_counter()
    case = make_case(model, part, Cloud(pts, sample["target_rgb"]), sample["paints"],
                     sample["gun"], bounds=LURE_BOUNDS,
                     path=PathOptions(n_control=24, spacing_m=0.010),
                     show_progress=show_progress)
    return case, time.perf_counter() - t0


def region_scores(case: OptimizationCase, res: OptimizationResult,
                  true_thickness_um: np.ndarray) -> dict:
    """IoU of the sample's painted region (by color) with the initial and the chosen
    prediction's, and with the sample's true film (>= 1 um)."""
    obj = case.objective
    _, c_opt, _ = obj.simulate(res.x_chosen[None])
    _, c_init, _ = obj.simulate(res.x_initial[None])
    # the painted region by color (the sample's true film is only known here, not to the
    # optimizer: its >= 1 um region is the reference)
    truth = true_thickness_um.sum(axis=1) >= 1.0
    target = painted_mask(obj.target_rgb, obj.base_rgb)
    return {"painted_delta": PAINTED_DELTA,
            "iou_initial": region_iou(target, painted_mask(c_init[0], obj.base_rgb)),
            "iou_chosen": region_iou(target, painted_mask(c_opt[0], obj.base_rgb)),
            "iou_target_vs_true_film": region_iou(target, truth)}


#: the random streams of the booth's repeat sprayings (not the sample's own, see
#: :func:`paint_in_booth`)
PAINT_STREAM = "painted/"


def painted_scores(case: OptimizationCase, res: OptimizationResult,
                   sample: dict) -> tuple[dict, np.ndarray]:
    """Spray the initial raster, the chosen solution and the sample's own trajectories in the
    booth (:func:`paint_in_booth`, repeat streams) and score each painted result against the
    sample with the optimizer's f1 and the painted-region IoU
    (:func:`spcp.planning.score.score_colors`).

    Returns:
        ``(scores, chosen_rgb)``: scores ``{"initial" | "chosen": {"predicted_f1",
        "painted_f1", "painted_iou"}, "sample_trajectories": {"painted_f1", "painted_iou"}}``
        (the last is what a repeat of the sample's own spraying scores, on the same repeat
        streams as the others: the booth's repeatability floor; ``chosen`` also has
        ``painted_f1_sample_streams``, the chosen solution sprayed on the sample's own
        streams), and (N, 3) the chosen solution's painted colors (repeat streams).
    """
    obj = case.objective
    if len(obj.points_m) != len(sample["points_m"]):
        raise InputError("sample", "the optimization case's points are not the sample's")
    paints = sample["paints"]

    def paint(trajs: Sequence[Trajectory | None]) -> tuple[dict, np.ndarray]:
        rgb, _ = paint_in_booth(sample, trajs, paints, stream=PAINT_STREAM)
        sc = score_colors(rgb, obj.base_rgb, obj.target_rgb)
        return {"painted_f1": sc["f1"], "painted_iou": sc["iou"]}, rgb

    out: dict = {}
    rgb_chosen = np.zeros(0)
    for key, x, f in (("initial", res.x_initial, res.F_initial),
                      ("chosen", res.x_chosen, res.F_chosen)):
        sc, rgb = paint(case.trajectories(x))
        out[key] = {"predicted_f1": float(f[0]), **sc}
        rgb_chosen = rgb
    # the chosen solution with the sample's own sprayings' errors and sensor noise: what
    # the trajectory alone costs, without the booth's spraying-to-spraying variation
    same, _ = paint_in_booth(sample, case.trajectories(res.x_chosen), paints)
    out["chosen"]["painted_f1_sample_streams"] = score_colors(same, obj.base_rgb,
                                                              obj.target_rgb)["f1"]
    out["sample_trajectories"], _ = paint(sample["trajectories"])
    out["stream"] = PAINT_STREAM
    return out, rgb_chosen


def run_lure_case(out_dir: str | os.PathLike, *, model_dir: str | os.PathLike,
                  quick: bool = False, seed: int = 0,
                  cases: tuple[str, ...] = ("case1", "case2"), pop_size: int | None = None,
                  n_gen: int | None = None, n_points: int | None = None,
                  show_progress: bool = True) -> dict:
    """The lure optimization cases end to end: Figs. 16-18 and one folder per case.

    For each case the booth paints a sample on the lure (:func:`lure_sample`); the
    optimizer starts from the slicing raster of the whole visible flank, gun on everywhere
    (which does not match the sample's painted area), and :func:`spcp.planning.search.solve`
    (NSGA-II seeded from the sample, then refined) searches Eq. 26. The chosen
    solution is the lowest f1 that sprays no longer than the initial raster. The painted
    region (color more than ``PAINTED_DELTA`` from the base) of the prediction is compared
    with the sample's (IoU, :func:`region_scores`). The initial raster and the chosen
    solution are then sprayed in the booth with its true physics (:func:`painted_scores`):
    the summary's ``painted_in_booth`` holds predicted and painted f1 side by side and the
    painted IoU, and Figs. 17-18 show the painted result beside the predicted one.

    Args:
        out_dir: output folder (``fig16_pareto.png``, ``fig17_before_after.png``,
            ``fig18_before_after.png``, ``<case>/`` with each run's files, ``summary.json``).
        model_dir: trained model folder (must know the cases' paints: green and blue).
        quick: a small run (fewer points, population 32, 12 generations).
        seed: the seed of the booth and of NSGA-II.
        cases, pop_size, n_gen, n_points: override the defaults (100, 100, 20000).

    Returns:
        ``{"cases": {case: summary}, "figures": [paths]}``.
    """
    model = load_model(model_dir)
    pop = pop_size or (32 if quick else 100)
    gens = n_gen or (12 if quick else 100)
    npts = n_points or (6000 if quick else 20000)
    out = Path(out_dir)
    summaries, results, written = {}, [], []
    for i, name in enumerate(cases):
        sample = lure_sample(name, n_points=npts, seed=seed)
        case, setup_s = prepare_case(model, sample, show_progress=show_progress)
        f0 = case.objective.evaluate(case.x_initial[None])[0]
        # the search of spcp.planning.search (seeded from the sample, knots at its edges, refined),
        # so that every pass the sample needs is used
        found = plan_on(case, PlanOptions(pop_size=pop, n_gen=gens, seed=seed,
                                          time_budget_s=float(f0[1]),
                                          show_progress=show_progress))
        res, search_info = found.result, found.info.to_dict()
        t0 = time.perf_counter()
        booth, painted_rgb = painted_scores(case, res, sample)
        booth["paint_wall_s"] = time.perf_counter() - t0
        extra = {"case": name, "setup_s": setup_s, "search": search_info,
                 "passes_used": [t is not None for t in case.trajectories(res.x_chosen)],
                 **region_scores(case, res, sample["thickness_um"]),
                 "painted_in_booth": booth}
        fig_no = 17 + i
        summaries[name] = write_outputs(out / name, case, res, extra=extra,
                                        title=f"Fig. {fig_no}: lure {name} "
                                              f"({' then '.join(sample['paints'])})",
                                        figure_stem=f"fig{fig_no}_before_after",
                                        painted_rgb=painted_rgb,
                                        painted_f1=booth["chosen"]["painted_f1"])
        results.append(res)
        written.append(_copy(out / name / f"fig{fig_no}_before_after.png",
                             out / f"fig{fig_no}_before_after.png"))
    fig = figs.pareto_front(results, [f"lure {c}" for c in cases])
    written += render.save(fig, out / "fig16_pareto.png", svg=False)
    summary = {"cases": summaries, "figures": [str(p) for p in written]}
    write_text(out / "summary.json", json.dumps(summary, indent=2) + "\n")
    return summary


def _copy(src: Path, dst: Path) -> Path:
    with atomic_path(dst) as tmp:
        tmp.write_bytes(src.read_bytes())
    return dst


def optimize_stage(ctx: Context) -> dict:
    """The ``optimize`` stage of ``spcp reproduce``: :func:`run_lure_case` and its entries."""
    folder = ctx.fresh("optimize")
    res = run_lure_case(folder, model_dir=ctx.out / "models" / "spcp-ann",
                        quick=ctx.sizes.quick, seed=ctx.seed, show_progress=progress.enabled(),
                        pop_size=ctx.sizes.optimize.get("pop_size"),
                        n_gen=ctx.sizes.optimize.get("n_gen"),
                        n_points=ctx.sizes.optimize.get("n_points"))
    cases = res["cases"]

    def case_sentence(name: str) -> str:
        c = cases[name]
        return (f"f1 (RMSE to the sample) {c['initial']['f1']:.4f} -> {c['chosen']['f1']:.4f}, "
                f"spraying time {c['initial']['f2']:.1f} -> {c['chosen']['f2']:.1f} s, painted "
                f"region IoU with the sample {c.get('iou_initial', float('nan')):.2f} -> "
                f"{c.get('iou_chosen', float('nan')):.2f}; painted in the booth, f1 "
                f"{c['painted_in_booth']['initial']['painted_f1']:.4f} -> "
                f"{c['painted_in_booth']['chosen']['painted_f1']:.4f} and painted IoU "
                f"{c['painted_in_booth']['initial']['painted_iou']:.2f} -> "
                f"{c['painted_in_booth']['chosen']['painted_iou']:.2f}")

    entries = [{"label": "Fig. 16", "image": "optimize/fig16_pareto.png",
                "title": "Pareto fronts found by NSGA-II (Eq. 26)",
                "sentence": "Predicted-color error f1 against spraying time f2 of the final "
                            "NSGA-II populations of both lure cases."}]
    for k, name in enumerate(sorted(cases)):
        entries.append({"label": f"Fig. {17 + k}",
                        "image": f"optimize/fig{17 + k}_before_after.png",
                        "title": f"Optimization case {k + 1}: before and after",
                        "sentence": f"Lure {name} ({' then '.join(cases[name]['paints'])}): "
                                    f"{case_sentence(name)}."})
    return {"cases": {n: {k: cases[n].get(k) for k in ("initial", "chosen", "iou_initial",
                                                       "iou_chosen", "painted_in_booth",
                                                       "wall_s")}
                      for n in cases}, "entries": entries}
