"""Score a painted result against a target: Eq. 26's f1 and the painted-region IoU.

The closed loop's "score it": any capture (from the booth, ``spcp booth paint``, or a real
camera) against a target cloud. f1 is the optimizer's own definition and code
(:func:`spcp.planning.objective.rms_color_error` over the capture's post points, the target matched
to them by nearest neighbour, :func:`spcp.planning.objective.match_target`), so a predicted f1 and
a painted one compare directly. The painted region of a cloud is where its color differs from
the base (the capture's pre color at the nearest pre point, Eq. 10) by more than
:data:`PAINTED_DELTA`; the IoU compares the capture's painted region with the target's on the
capture's points.

With film-thickness specs (:mod:`spcp.planning.spec`) the score also says which share of each
spec's region is in spec, too thin or too thick. The film comes from, in this order: a
thickness given per post point (a gauge's readings, or ``spcp simulate``'s output), the
booth's answer sheet (``truth.npz``: the film the booth laid, what a dry film gauge would
read; for scoring only), or the simulation of the capture's own trajectories with its
capture.json gun (Eq. 3-6; normals from the capture's workpiece mesh when it names one). The
score says which (``thickness_source``).
"""
from __future__ import annotations

import os
from pathlib import Path
from typing import Any, Sequence

import numpy as np

from spcp._plumbing.errors import InputError
from spcp.ingest.capture import Capture, load_capture
from spcp.ingest.coverage import nearest_pre_index, region_iou
from spcp.ingest.dataset import simulate_thickness_um
from spcp.ingest.mesh import capture_mesh, normals_at
from spcp.physics.trajectory import Trajectory
from spcp.planning.objective import match_target, rms_color_error
from spcp.planning.spec import FilmSpec, region_mask, spec_report

#: a point counts as painted where its color is this far (RGB distance, 0-1) from the base
PAINTED_DELTA = 0.1


def painted_mask(colors: np.ndarray, base_rgb: np.ndarray,
                 delta: float = PAINTED_DELTA) -> np.ndarray:
    """(N,) bool: points whose color differs from the base by more than ``delta``."""
    return np.asarray(np.linalg.norm(np.asarray(colors) - np.asarray(base_rgb), axis=-1) > delta)


def score_colors(colors: np.ndarray, base_rgb: np.ndarray, target_rgb: np.ndarray, *,
                 delta: float = PAINTED_DELTA) -> dict[str, float]:
    """f1 and painted-region IoU of colors against target colors on the same points.

    Args:
        colors: (N, 3) painted (or predicted) colors; base_rgb: (N, 3) the bare workpiece;
            target_rgb: (N, 3) the target matched to the same points; all in [0, 1].
        delta: painted-region threshold (RGB distance).

    Returns:
        ``{"f1", "iou", "painted_points", "target_painted_points", "n"}``.
    """
    mine, want = painted_mask(colors, base_rgb, delta), painted_mask(target_rgb, base_rgb, delta)
    return {"f1": float(rms_color_error(np.asarray(colors, np.float64), target_rgb)),
            "iou": region_iou(mine, want), "painted_points": int(mine.sum()),
            "target_painted_points": int(want.sum()), "n": int(len(colors))}


def score_capture(capture_dir: str | os.PathLike[str], target_points_m: np.ndarray,
                  target_rgb: np.ndarray, *, delta: float = PAINTED_DELTA,
                  specs: Sequence[FilmSpec] = (),
                  thickness_um: np.ndarray | None = None) -> dict[str, Any]:
    """Score a capture's post cloud against a target cloud.

    Args:
        capture_dir: the capture.
        target_points_m, target_rgb: the target cloud (matched to the post points).
        delta: the painted-region threshold.
        specs: film-thickness specs to report (their regions on the post points).
        thickness_um: (N',) the film at each post point, um (default: the booth's answer
            sheet, else simulated; the module text).

    Returns:
        :func:`score_colors`'s dict plus ``target_match_median_mm`` (how far the target's
        points lie from the capture's) and, for a booth capture with its ``truth.npz``,
        ``noise_floor_f1``: the f1 of the capture's noiseless colors against its captured
        ones (what sensor noise alone costs; reported, never used to score). With specs,
        ``spec``: a :meth:`spcp.planning.spec.SpecReport.to_dict` per spec, and
        ``thickness_source``.

    Raises:
        InputError: a thickness of the wrong length, a spec region that covers no point.
    """
    cap = load_capture(capture_dir)
    post = cap.post
    base = cap.pre.colors[nearest_pre_index(cap.pre, post.points_m)]
    want, dist = match_target(post.points_m, target_points_m, target_rgb)
    out: dict[str, Any] = dict(score_colors(post.colors, base, want, delta=delta))
    out["target_match_median_mm"] = float(1e3 * np.median(dist))
    truth = Path(capture_dir) / "truth.npz"
    booth_film = None
    if truth.is_file():
        try:
            with np.load(truth, allow_pickle=False) as z:
                clean = z["painted_rgb"]
                booth_film = z["thickness_um"] if "thickness_um" in z else None
            if len(clean) == len(post.colors):
                out["noise_floor_f1"] = float(rms_color_error(post.colors, clean))
        except (OSError, KeyError, ValueError):
            pass
    if specs:
        if thickness_um is not None:
            film, source = np.asarray(thickness_um, dtype=np.float64).reshape(-1), "given"
            if len(film) != len(post.points_m):
                raise InputError("thickness", f"{len(film)} values for the capture's "
                                              f"{len(post.points_m)} post points")
        elif booth_film is not None and len(booth_film) == len(post.points_m):
            film, source = np.asarray(booth_film, dtype=np.float64), "booth truth.npz"
        else:
            film, source = capture_film_um(cap), "simulated (capture.json gun)"
        masks = [region_mask(sp, post.points_m, base, want) for sp in specs]
        out["spec"] = [r.to_dict() for r in spec_report(film, specs, masks)]
        out["thickness_source"] = source
    return out


def capture_film_um(cap: Capture) -> np.ndarray:
    """(N',) the simulated total film on a capture's post points, um: its trajectory and
    ``trajectory_passJ.csv`` files, with its capture.json gun (Eq. 3-6); normals from its
    workpiece mesh when capture.json names one, else estimated toward the camera."""
    pts = cap.post.points_m
    mesh = capture_mesh(cap.path, cap.meta.extra)
    normals = normals_at(mesh, pts) if mesh is not None else None
    trajs = [cap.trajectory]
    j = 2
    while (cap.path / f"trajectory_pass{j}.csv").is_file():
        trajs.append(Trajectory.from_csv(cap.path / f"trajectory_pass{j}.csv"))
        j += 1
    film = np.zeros(len(pts))
    for tr in trajs:
        film += simulate_thickness_um(pts, cap.meta.gun, tr, normals=normals)
    return film
