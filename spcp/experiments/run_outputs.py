"""The files of one optimization run: the front, the chosen trajectories, Figs. 16-17 style
figures, the thickness-spec view when the run has film-thickness specs, and a summary
(``spcp optimize``, the lure cases, the editor's export)."""
from __future__ import annotations

import json
import os
from pathlib import Path

import numpy as np
import pandas as pd

from spcp._plumbing.errors import InputError
from spcp._plumbing.fileio import atomic_path, write_text
from spcp.figures import optimization as figs
from spcp.figures import render, thickness
from spcp.planning.case import OptimizationCase
from spcp.physics.guns import gun_to_dict
from spcp.planning.optimize import OptimizationResult
from spcp.planning.spec import spec_report

#: the names of every file :func:`write_outputs` writes (patterns), and those one of which
#: marks a run folder written before run folders listed their files
#: (:func:`spcp._plumbing.runs.foreign_entry`)
RUN_FILES = ("pareto.csv", "summary.json", "best_trajectory.csv", "best_trajectory_pass*.csv",
             "fig16_pareto.png", "fig17_before_after.png")
RECOGNISE = ("summary.json", "pareto.csv")


def _pareto_frame(case: OptimizationCase, res: OptimizationResult) -> pd.DataFrame:
    cols = []
    for j, p in enumerate(case.objective.passes):
        pre = "" if len(case.objective.passes) == 1 else f"pass{j + 1}_{p.paint}_"
        k = p.path.n_control
        cols += [f"{pre}{name}_{i + 1}" for name in ("height_m", "speed_m_s", "conf")
                 for i in range(k)]
    df = pd.DataFrame(res.X, columns=cols)
    if case.objective.n_constr:
        df.insert(0, "cv", res.CV)
    df.insert(0, "f2", res.F[:, 1])
    df.insert(0, "f1", res.F[:, 0])
    return df


def write_outputs(out_dir: str | os.PathLike, case: OptimizationCase, res: OptimizationResult,
                  *, title: str = "optimization", figure_stem: str = "fig17_before_after",
                  extra: dict | None = None, figures: bool = True,
                  painted_rgb: np.ndarray | None = None,
                  painted_f1: float | None = None,
                  painted_thickness_um: np.ndarray | None = None) -> dict:
    """Write a run's files: pareto.csv, best_trajectory*.csv, figures and summary.json.

    ``painted_rgb`` (N, 3), with its f1 ``painted_f1``: the chosen solution as sprayed in the
    booth (the lure cases), shown beside the prediction in the before/after figure;
    ``painted_thickness_um`` (N,): its film there, shown and scored against the specs.

    ``pareto.csv`` has columns f1, f2 (the whole path's time, s), ``cv`` (the constraint
    violation, 0 where every film-thickness spec is met; only with specs), then the decision
    vector (``height_m_k``, ``speed_m_s_k``, ``conf_k``; prefixed ``passJ_<paint>_`` when
    there are several passes). summary.json's ``initial`` and ``chosen`` hold f1, f2 and
    ``gun_on_s`` (the gun-on time, s); with specs its ``spec`` entry holds the specs, the
    choice's violation and feasibility, how many of the front are feasible and how the
    chosen film meets each spec (predicted, and painted when given).
    ``best_trajectory.csv`` is the chosen solution's first pass in trajectory.csv format;
    further passes go to ``best_trajectory_pass2.csv``, ... (a pass whose gun never opens
    has no file).

    Returns:
        The summary dict (also written to summary.json).
    """
    out = Path(out_dir)
    if (out / "capture.json").exists():
        raise InputError(out, "is a capture folder; write the optimization elsewhere")
    out.mkdir(parents=True, exist_ok=True)
    obj = case.objective
    with atomic_path(out / "pareto.csv") as tmp:
        _pareto_frame(case, res).to_csv(tmp, index=False, float_format="%.9g")
    names = {}
    best = case.trajectories(res.x_chosen)
    for j, (p, traj) in enumerate(zip(obj.passes, best)):
        name = "best_trajectory.csv" if j == 0 else f"best_trajectory_pass{j + 1}.csv"
        if traj is not None:
            traj.to_csv(out / name)
        names[f"{j + 1}:{p.paint}"] = name if traj is not None else None
    written = []
    if figures:
        _, c0, _ = obj.simulate(res.x_initial[None])
        _, c1, _ = obj.simulate(res.x_chosen[None])
        fig = figs.pareto_front([res], [title])
        written += render.save(fig, out / "fig16_pareto.png", svg=False)
        fig = figs.before_after(obj.points_m, obj.base_rgb, obj.target_rgb, c0[0], c1[0],
                                title=title, f_initial=res.F_initial, f_optimized=res.F_chosen,
                                initial_paths=case.aim_paths(res.x_initial),
                                optimized_paths=case.aim_paths(res.x_chosen),
                                painted_rgb=painted_rgb, painted_f1=painted_f1)
        written += render.save(fig, out / f"{figure_stem}.png", svg=False)
    spec: dict | None = None
    if obj.specs:
        t_chosen = obj.dry_film_um(res.x_chosen[None])[0]
        films = [("predicted, chosen", t_chosen)]
        if painted_thickness_um is not None:
            films.append(("painted in the booth", np.asarray(painted_thickness_um)))
        spec = {"specs": [sp.to_dict() for sp in obj.specs],
                "film_gun": None if obj.film_gun is None else gun_to_dict(obj.film_gun),
                "chosen_cv": res.cv_chosen, "chosen_feasible": bool(res.cv_chosen <= 0),
                "initial_cv": float(np.maximum(res.G_initial, 0).sum()),
                "feasible_on_front": int(res.feasible.sum()),
                "chosen": [r.to_dict() for r in spec_report(t_chosen, obj.specs,
                                                            obj.spec_masks)]}
        if painted_thickness_um is not None:
            spec["painted"] = [r.to_dict() for r in spec_report(
                painted_thickness_um, obj.specs, obj.spec_masks)]
        if figures:
            fig = thickness.spec_view(obj.points_m, films, obj.specs, obj.spec_masks,
                                      title=f"{title}: dry film against the spec")
            written += render.save(fig, out / "thickness_spec.png", svg=False)
    on_s = obj.gun_on_time_s(np.vstack([res.x_initial, res.x_chosen]))
    summary = {
        "initial": {"f1": float(res.F_initial[0]), "f2": float(res.F_initial[1]),
                    "gun_on_s": float(on_s[0])},
        "chosen": {"f1": float(res.F_chosen[0]), "f2": float(res.F_chosen[1]),
                   "gun_on_s": float(on_s[1])},
        "evaluations": int(res.n_evaluations),
        "evaluations_per_s": float(res.evaluations_per_s),
        "wall_s": float(res.wall_s),
        "front_size": int(len(res.F)),
        "best_f1": float(res.F[:, 0].min()),
        "seed": int(res.seed),
        "paints": [p.paint for p in obj.passes],
        "n_points": int(len(obj.points_m)),
        "n_samples": [int(p.path.n_samples) for p in obj.passes],
        "n_control": [int(p.path.n_control) for p in obj.passes],
        "trajectories": names,
        "target_match_median_mm": float(1e3 * np.median(case.target_distance_m)),
        "figures": [p.name for p in written],
        **({"spec": spec} if spec is not None else {}),
        **(extra or {}),
    }
    write_text(out / "summary.json", json.dumps(summary, indent=2) + "\n")
    return summary
