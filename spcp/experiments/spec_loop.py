"""The closed loop with a film-thickness spec: gauge a test painting, plan to the spec, paint,
check the film.

A spec needs the gun's absolute flow, which color cannot tell (:mod:`spcp.ingest.profile`
fits it only relative; the model's gun keeps capture.json's rate). So, as a paint line does,
the booth first sprays a test painting on the bare workpiece (the part's slicing raster, gun
on everywhere, at the gun's height and the middle of the speed bounds: a path any plan starts
from, chosen without the target), a dry film gauge reads it at a few points
(:mod:`spcp.booth.gauge`, ``dft.csv``), a film gun is fitted to the readings (its rate,
footprint size and profile exponent, :func:`spcp.planning.recalibrate.fit_dft_gun`: the
planner's ``film_gun`` for the spec; colors keep the model's own gun and thickness unit), and
the closed loop (:func:`spcp.experiments.closed_loop.run_case`) plans to the spec, paints the
choice and reports the share of the target's region in spec as the booth laid it.

Wiring only (booth, core, scoring).
"""
from __future__ import annotations

import json
import os
from dataclasses import replace
from pathlib import Path
from typing import Any

import numpy as np

from spcp._plumbing.errors import InputError
from spcp._plumbing.fileio import write_text
from spcp.booth import protocols
from spcp.booth.gauge import read_gauge
from spcp.booth.paint import paint_capture
from spcp.experiments.closed_loop import (LOOP_OPTIONS, WORKPIECE_ID, LoopSummary, run_case,
                                          target_passes)
from spcp.ingest.capture import load_capture
from spcp.ingest.dft import write_readings
from spcp.ingest.normals import estimate_normals
from spcp.models.gun import resolve_gun
from spcp.physics.guns import Gun, gun_to_dict
from spcp.physics.trajectory import Trajectory
from spcp.planning.objective import SAMPLE_STEP, Bounds
from spcp.planning.plan import PlanOptions
from spcp.planning.raster import slice_cloud
from spcp.planning.recalibrate import fit_dft_gun
from spcp.planning.spec import FilmSpec

#: gauge readings of the test painting
GAUGE_READINGS = 40

#: the coat areas of the closed-loop cases the spec is measured on: (u_min, u_max, v_min,
#: v_max) in the plate's frame, m. A spec applies where the part is to be coated, as a CAD
#: drawing marks it, not to the tinted fringe a spray leaves around it (the film there falls
#: to nothing while the color still changes): "coat" is the area between its outer rows'
#: centre lines, 1 cm in from the rows' ends, fixed with the case before its first run.
COAT_AREAS = {"coat": (-0.05, 0.03, -0.03, 0.02),
              "held-coat": (-0.03, 0.05, -0.01, 0.04)}  # held out: fixed before its first run


def coat_area(case: str, *, step_m: float = 0.002, grow_m: float = 0.0) -> np.ndarray:
    """(R, 3) a grid of points over a case's coat area on the plate (the spec's region
    cloud, :class:`spcp.planning.spec.FilmSpec`), camera frame, m; ``grow_m`` widens it by
    that much on every side (a planning region larger than the one a spec is scored on)."""

    if case not in COAT_AREAS:
        raise InputError("case", f"no coat area for case {case!r} (one of "
                                 f"{', '.join(COAT_AREAS)})")
    if not (np.isfinite(grow_m) and 0 <= grow_m <= 0.05):
        raise InputError("grow_m", f"must be in [0, 0.05] m, got {grow_m}")
    u0, u1, v0, v1 = COAT_AREAS[case]
    u0, u1, v0, v1 = u0 - grow_m, u1 + grow_m, v0 - grow_m, v1 + grow_m
    work = protocols.workpiece("B")
    gu, gv = np.meshgrid(np.arange(u0, u1 + 1e-9, step_m), np.arange(v0, v1 + 1e-9, step_m),
                         indexing="ij")
    return np.asarray(work.center_m + gu.reshape(-1, 1) * work.axes[:, 0]
                      + gv.reshape(-1, 1) * work.axes[:, 1])


def gauge_raster(points_m: np.ndarray, normals: np.ndarray, gun: Gun, bounds: Bounds
                ) -> Trajectory:
    """The test painting: the part's slicing raster at the gun's cone radius, gun on
    everywhere, at the gun's height and the geometric mean of the speed bounds (the initial
    path of :func:`spcp.planning.case.make_case`, without a target)."""
    h_min = bounds.height_m[0]
    raster = slice_cloud(points_m, normals, spacing_m=gun.radius_m,
                         step_m=SAMPLE_STEP * gun.tan_half_angle * h_min, lever_m=h_min)
    speed = float(np.sqrt(bounds.speed_m_s[0] * bounds.speed_m_s[1]))
    return raster.trajectory(gun.height_m, speed, True)


def calibrate_film(out_dir: str | os.PathLike, workpiece_dir: str | os.PathLike, gun: Gun,
                   paint: str, bounds: Bounds, *, readings: int = GAUGE_READINGS,
                   seed: int = 0) -> tuple[Gun, dict[str, Any]]:
    """Paint the test raster on a booth workpiece, gauge it, fit the film gun.

    Writes ``out_dir/test-painting`` (the capture) and ``out_dir/dft.csv`` (the readings).

    Returns:
        (the film gun, the fit's info with the test painting's path).
    """
    out = Path(out_dir)
    work = load_capture(workpiece_dir)
    pts = work.pre.points_m
    normals = estimate_normals(pts, toward=(0.0, 0.0, 0.0))
    traj = gauge_raster(pts, normals, gun, bounds)
    panel = out / "test-painting"
    if not panel.exists():
        paint_capture(workpiece_dir, [traj], [paint], panel, capture_id="test-painting")
    gauge = read_gauge(panel, readings, seed=seed)
    write_readings(out / "dft.csv", gauge)
    from scipy.spatial import cKDTree
    near = cKDTree(pts).query(gauge.points_m, k=1)[1]
    film_gun, info = fit_dft_gun(gauge, normals[near], [traj], gun)
    return film_gun, {**info, "film_gun": gun_to_dict(film_gun), "test_painting": str(panel),
                      "test_path_s": traj.duration_s()}


def run_spec_case(out_dir: str | os.PathLike, model_dir: str | os.PathLike, case: str,
                  spec: FilmSpec, options: PlanOptions = LOOP_OPTIONS, *,
                  gun: str | None = None, readings: int = GAUGE_READINGS,
                  calibrate: bool = True) -> tuple[LoopSummary, dict[str, Any]]:
    """One closed-loop case planned to a spec, its dry film from a film gun fitted to a
    gauged test painting first (``calibrate``; without it the model's gun as it is).

    Returns:
        (the :class:`spcp.experiments.closed_loop.LoopSummary`, the calibration's info);
        ``out_dir/spec_loop.json`` holds both.
    """
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    workpiece = out.parent / "booth" / "B" / WORKPIECE_ID
    if not workpiece.is_dir():
        raise InputError(workpiece, "missing; run spcp.experiments.closed_loop.build_model first")
    paints = [p for p, _ in target_passes(case)]
    model_gun = resolve_gun(model_dir, gun)
    film_gun: Gun | None = None
    info: dict[str, Any] = {"film_gun": None}
    if calibrate:
        film_gun, info = calibrate_film(out, workpiece, model_gun, paints[0], options.bounds,
                                        readings=readings, seed=options.seed)
    summary = run_case(out, model_dir, case, replace(options, specs=(spec,), film_gun=film_gun),
                       gun=gun)
    doc = {"spec": spec.to_dict(), "calibration": info, "loop": summary.to_dict()}
    write_text(out / "spec_loop.json", json.dumps(doc, indent=1) + "\n")
    return summary, info
