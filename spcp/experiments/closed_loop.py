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
import time
from pathlib import Path

import numpy as np

from spcp._plumbing.errors import InputError
from spcp._plumbing.fileio import write_text
from spcp.booth import protocols
from spcp.booth.generate import write_group
from spcp.booth.paint import paint_capture
from spcp.booth.protocols import polyline
from spcp.ingest.capture import load_capture
from spcp.ingest.clouds import Cloud, save_cloud
from spcp.ingest.coverage import nearest_pre_index
from spcp.ingest.dataset import build_dataset, calibrate_mode, simulate_thickness_um
from spcp.ingest.normals import estimate_normals
from spcp.ingest.palette import load_palette
from spcp.models.gun import resolve_gun, write_model_gun
from spcp.models.registry import load_model
from spcp.models.train import train_model
from spcp.planning.case import prepare
from spcp.planning.objective import Bounds, match_target
from spcp.planning.recalibrate import fit_film_scale, scaled_gun
from spcp.planning.score import score_capture, score_colors
from spcp.planning.search import check_layouts, solve_layouts

#: the workpiece: group B's first capture, a bare white 16 cm plate in its pre state
WORKPIECE_ID = "2-1a"


def _plate_path(work, rows_v_m, u_range_m, height_m: float, speed_m_s: float):
    """A serpentine over the plate in its (u, v) frame: one row per ``rows_v_m``."""
    u, v, n = work.axes[:, 0], work.axes[:, 1], work.axes[:, 2]
    c = work.center_m + height_m * n
    pts, on = [], []
    for i, rv in enumerate(rows_v_m):
        a, b = (u_range_m if i % 2 == 0 else u_range_m[::-1])
        pts += [c + a * u + rv * v, c + b * u + rv * v]
        on += [True, False]
    return polyline(pts, speed_m_s, on[:-1], -n)


def target_passes(case: str) -> list[tuple[str, object]]:
    """The target's (paint, trajectory) passes on the plate (our own design, not tuned).

    ``one``: red over the lower-left part of the plate, two rows. ``two``: the same red,
    then a blue stripe along the top edge overlapping its right end. These two were used
    while developing the search; ``held-one`` (blue over the right half) and ``held-two``
    (green on the left, then a red stripe across the top) were fixed before any run and
    measured only at the end. ``held-one-b`` (green over the lower right) and ``held-two-b``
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
    raise InputError("case", f"unknown closed-loop case {case!r} "
                             f"(one, two, held-one, held-two, held-one-b, held-two-b)")


def build_model(folder: str | os.PathLike, *, points: int = 3000, kind: str = "spcp-ann",
                epochs: int | None = None, seed: int = 0, groups=("A", "B"),
                calibrate: bool | str = "profile", show_progress: bool = False) -> Path:
    """Booth captures of ``groups``, their dataset (profile-calibrated by default,
    ``spcp.ingest.dataset.build_dataset``'s ``calibrate``) and a model folder with its ``gun.json``;
    reused when already there. Returns the model folder."""
    folder = Path(folder)

    model_dir = folder / f"model-{kind}-{calibrate_mode(calibrate)}"
    if (model_dir / "gun.json").is_file():
        return model_dir
    caps = []
    for g in groups:
        d = folder / "booth" / g
        if not (d / "index.csv").is_file():
            write_group(g, d, seed=seed, points=points)
        caps += sorted(p for p in d.iterdir() if (p / "capture.json").is_file())
    captures = [load_capture(c) for c in caps]
    df, norm = build_dataset(captures, seed=seed, calibrate=calibrate)
    model, _ = train_model(kind, df, norm, load_palette(), epochs=epochs, seed=seed)
    model.save(model_dir)
    write_model_gun(model_dir, df.attrs.get("spcp"))
    return model_dir


def run_case(out_dir: str | os.PathLike, model_dir: str | os.PathLike, case: str, *,
             pop_size: int = 100, n_gen: int = 100, seed: int = 0, n_control: int = 36,
             strategy: str = "full", gun: str | None = None, rounds: int = 1,
             refine_iter: int | None = None, layouts=None, polish_iter: int = 0,
             show_progress: bool = False) -> dict:
    """One closed-loop case: target, optimize, paint the choice in the booth, score.

    Args:
        out_dir: folder for the target capture, the run and the painted capture.
        model_dir: model folder with ``gun.json`` (:func:`build_model`).
        case: ``one`` or ``two`` (:func:`target_passes`).
        pop_size, n_gen, seed, n_control: the optimizer's settings (36 control points per
            pass: on the development cases ``one`` and ``two`` they painted f1 0.120 and 0.181
            against 0.189 and 0.255 with 24).
        strategy: ``nsga`` (NSGA-II alone) or ``full`` (seeded population + local
            refinement, :mod:`spcp.planning.search`).
        gun: ``--gun`` for :func:`spcp.models.gun.resolve_gun` (``"consensus"`` for a model
            whose calibrated captures' guns differ).
        rounds: optimize-and-paint rounds; after each but the last, the gun's rate is
            rescaled from the painting's measured colors (:mod:`spcp.planning.recalibrate`) and the
            optimization runs again; the last round's choice is the result.
        refine_iter: iterations of the refinement (``spcp.planning.search.solve``'s default if None).
        layouts: the initial paths to search from (names of ``spcp.planning.search.LAYOUTS``; default
            ``spcp.planning.search.DEFAULT_LAYOUTS``); the lowest predicted f1 wins
            (:func:`spcp.planning.search.solve_layouts`). "Initial raster" is the first one's.
        polish_iter: further refinement iterations of the winner (``solve_layouts``).

    Returns:
        The summary (also ``out_dir/closed_loop.json``): f1 and IoU of spraying nothing, the
        initial raster and the chosen trajectory, predicted and painted.
    """
    layouts = check_layouts(layouts, "layouts")  # before anything is painted
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    workpiece = out.parent / "booth" / "B" / WORKPIECE_ID
    if not workpiece.is_dir():
        raise InputError(workpiece, "missing; run build_model first")
    passes = target_passes(case)
    paints = [p for p, _ in passes]
    target_dir = out / "target"
    if not target_dir.exists():
        paint_capture(workpiece, [t for _, t in passes], paints, target_dir,
                      capture_id=f"target-{case}")
    target = load_capture(target_dir)
    work = load_capture(workpiece)
    model = load_model(model_dir)
    model_gun = resolve_gun(model_dir, gun)
    pts = work.pre.points_m
    nrm = estimate_normals(pts, toward=(0.0, 0.0, 0.0))

    bounds = Bounds((0.06, 0.25), (0.03, 0.5))
    nothing = score_colors(work.pre.colors, work.pre.colors,
                           _matched(pts, target.post.points_m, target.post.colors))

    def painted(oc, x, name):
        trajs = oc.trajectories(x)
        use = [(t, p) for t, p in zip(trajs, paints) if t is not None]
        folder = out / name
        if folder.exists():
            import shutil
            shutil.rmtree(folder)
        if not use:  # the gun never opens: the workpiece as it is
            return dict(nothing), None
        paint_capture(workpiece, [t for t, _ in use], [p for _, p in use], folder,
                      capture_id=f"{case}-{name}")
        return score_capture(folder, target.post.points_m, target.post.colors), folder

    rounds_out: list[dict] = []
    init: dict | None = None
    scale = np.ones(len(paints))
    for r in range(int(rounds)):
        built: list = []

        def make_case(**layout):
            c = prepare(model, pts, nrm, work.pre.colors, target.post.points_m,
                        target.post.colors, paints, model_gun, bounds=bounds,
                        n_control=n_control, show_progress=show_progress,
                        pass_guns=[scaled_gun(model_gun, float(sc)) for sc in scale], **layout)
            built.append(c)
            return c

        kw = {} if refine_iter is None else {"refine_iter": int(refine_iter)}
        t0 = time.perf_counter()
        oc, res, info = solve_layouts(make_case, model_gun.radius_m, layouts=layouts,
                                      pop_size=pop_size, n_gen=n_gen, seed=seed,
                                      strategy=strategy, show_progress=show_progress,
                                      polish_iter=polish_iter, **kw)
        setup_s = sum(v["setup_s"] for v in info["layouts"].values())
        info["search_s"] = time.perf_counter() - t0 - setup_s  # all layouts and the polish
        obj = oc.objective
        _, c_pred, _ = obj.simulate(np.vstack([res.x_initial, res.x_chosen]))
        save_cloud(out / f"predicted-chosen-{r + 1}.ply",
                   Cloud(pts, np.clip(c_pred[1], 0.0, 1.0)))
        if init is None:  # the first layout's initial path (the gun on everywhere)
            first = built[0]
            init_scores, _ = painted(first, first.x_initial, "painted-initial")
            _, c_first, _ = first.objective.simulate(first.x_initial[None])
            pred_init = score_colors(c_first[0], obj.base_rgb, obj.target_rgb)
            init = {"predicted_f1": pred_init["f1"], "painted_f1": init_scores["f1"],
                    "predicted_iou": pred_init["iou"], "painted_iou": init_scores["iou"],
                    "f2_s": float(first.objective.evaluate(first.x_initial[None])[0, 1])}
        chosen, folder = painted(oc, res.x_chosen, f"painted-chosen-{r + 1}")
        pred = score_colors(c_pred[1], obj.base_rgb, obj.target_rgb)
        rec = {"round": r + 1, "film_scale": scale.tolist(), "setup_s": setup_s,
               "search": info,
               "predicted_f1": pred["f1"], "painted_f1": chosen["f1"],
               "predicted_iou": pred["iou"], "painted_iou": chosen["iou"],
               "f2_s": float(res.F_chosen[1]),
               "passes_used": [t is not None for t in oc.trajectories(res.x_chosen)]}
        if folder is not None and r + 1 < int(rounds):
            # the next round's gun: rescaled so the model predicts this painting's measured
            # colors (a test spray; the capture's colors, not the booth's truth)
            cap = load_capture(folder)
            trajs = [t for t in oc.trajectories(res.x_chosen)]
            t_sim = np.array([simulate_thickness_um(cap.post.points_m, p.gun, t)
                              if t is not None else np.zeros(len(cap.post.points_m))
                              for p, t in zip(oc.objective.passes, trajs)])
            base = cap.pre.colors[nearest_pre_index(cap.pre, cap.post.points_m)]
            s_fit, fit = fit_film_scale(model, base, t_sim, paints, cap.post.colors)
            rec["film_scale_fit"] = {"scale": s_fit.tolist(), **fit}
            scale *= s_fit
        rounds_out.append(rec)
    last = rounds_out[-1]
    assert init is not None  # set in the first round
    ref = min(nothing["f1"], init["painted_f1"])
    summary = {
        "case": case, "paints": paints, "strategy": strategy, "pop_size": pop_size,
        "n_gen": n_gen, "seed": seed, "n_points": int(len(pts)),
        "nothing": {"f1": nothing["f1"], "iou": nothing["iou"]},
        "initial": init, "rounds": rounds_out, "chosen": last,
        "ratio_to_best_baseline": last["painted_f1"] / ref if ref > 0 else float("inf"),
        "done": bool(last["painted_f1"] <= 0.3 * ref and last["painted_iou"] >= 0.7),
    }
    write_text(out / "closed_loop.json", json.dumps(summary, indent=1) + "\n")
    return summary


def _matched(points_m, target_points_m, target_rgb):

    return match_target(points_m, target_points_m, target_rgb)[0]


def format_summary(s: dict) -> str:
    """One line per result: f1 predicted beside painted, IoU, spray time."""
    c, i = s["chosen"], s["initial"]
    return (f"case {s['case']} ({' then '.join(s['paints'])}, {s['strategy']}, round "
            f"{c['round']}, film scale {'/'.join(f'{x:.2f}' for x in c['film_scale'])}): "
            f"nothing f1 "
            f"{s['nothing']['f1']:.3f}; initial raster f1 {i['painted_f1']:.3f} painted "
            f"(pred. {i['predicted_f1']:.3f}), IoU {i['painted_iou']:.2f}, {i['f2_s']:.1f} s; "
            f"chosen f1 {c['painted_f1']:.3f} painted (pred. {c['predicted_f1']:.3f}), IoU "
            f"{c['painted_iou']:.2f} (pred. {c['predicted_iou']:.2f}), {c['f2_s']:.1f} s, "
            f"passes used {c['passes_used']}; painted/best baseline "
            f"{s['ratio_to_best_baseline']:.2f} -> {'DONE' if s['done'] else 'not done'}")
