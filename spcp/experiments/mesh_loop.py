"""The closed loop on a mesh workpiece: a CAD part's target, planned, painted, scored.

The same loop as :mod:`spcp.experiments.closed_loop`, on a triangle mesh instead of a booth
plate: the booth paints a target on a CAD part (:func:`spcp.booth.mesh.paint_mesh`), the
planner samples the mesh into the surface the gun can see (:func:`spcp.ingest.mesh.sample_mesh`,
exact face normals; the base colors are the bare part's scan, the target capture's pre cloud),
plans on it (:func:`spcp.planning.plan.plan`), the booth paints the chosen trajectory on the
same bare part and the capture is scored against the target (:mod:`spcp.planning.score`).
The booth's answer sheet then says how much paint reached the faces hidden from the gun (the
part's back; a closed solid's inside has no surface): it must be none.

Wiring only (booth, core, scoring). The cases are of our own design, fixed before their first
run: ``box-one`` (red over the lower part of a closed box's front face) and
``cylinder-one`` (blue along a lying cylinder's near side).
"""
from __future__ import annotations

import json
import os
import time
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from spcp._plumbing.errors import InputError
from spcp._plumbing.fileio import write_text
from spcp.booth import cad
from spcp.booth.mesh import paint_mesh
from spcp.booth.paint import paint_capture
from spcp.booth.protocols import polyline
from spcp.experiments.closed_loop import LOOP_OPTIONS, Painted, remove_painting
from spcp.ingest.capture import load_capture
from spcp.ingest.coverage import nearest_pre_index
from spcp.ingest.mesh import Mesh, sample_mesh, visible_from
from spcp.models.gun import resolve_gun
from spcp.models.registry import load_model
from spcp.physics.trajectory import Trajectory
from spcp.planning.case import Part
from spcp.planning.objective import match_target
from spcp.planning.plan import PlanOptions, plan
from spcp.planning.score import score_capture, score_colors

#: the cases: (mesh factory, paint, rows as offsets along the face's v axis (m), the rows'
#: extent along u (m), nozzle height (m), speed (m/s))
MESH_CASES: dict[str, tuple[str, str, tuple[float, ...], tuple[float, float], float, float]] = {
    "box-one": ("box", "red", (-0.022, 0.0), (-0.05, 0.035), 0.12, 0.08),
    "cylinder-one": ("cylinder", "blue", (0.0,), (-0.06, 0.02), 0.12, 0.07),
}


def case_mesh(case: str) -> Mesh:
    """The mesh of a case (:mod:`spcp.booth.cad`)."""
    if case not in MESH_CASES:
        raise InputError("case", f"unknown mesh case {case!r} (one of {', '.join(MESH_CASES)})")
    return cad.box() if MESH_CASES[case][0] == "box" else cad.cylinder()


def facing_frame(mesh: Mesh, *, spacing_m: float = 0.004) -> tuple[np.ndarray, np.ndarray,
                                                                    np.ndarray, np.ndarray]:
    """(centre, u, v, n) of the part's face that looks most straight at the camera: n the
    visible samples' normal nearest the direction from the part to the camera, the centre
    the mean of the samples within 8 degrees of it, u the camera's x made square to n,
    v = n x u (a box's front face, a cylinder's facet facing the camera)."""
    s = sample_mesh(mesh, spacing_m=spacing_m)
    toward = -s.points_m.mean(axis=0)
    toward /= np.linalg.norm(toward)
    n = s.normals[int(np.argmax(s.normals @ toward))]
    front = s.normals @ n > np.cos(np.radians(8.0))
    c = s.points_m[front].mean(axis=0)
    u = np.array([1.0, 0.0, 0.0]) - n[0] * n
    u /= np.linalg.norm(u)
    return c, u, np.cross(n, u), n


def target_passes(case: str, mesh: Mesh) -> list[tuple[str, Trajectory]]:
    """The case's target passes: serpentine rows over the part's facing side."""
    _, paint, rows, (a, b), height, speed = MESH_CASES[case]
    c, u, v, n = facing_frame(mesh)
    nozzle = c + height * n
    pts, on = [], []
    for i, rv in enumerate(rows):
        lo, hi = (a, b) if i % 2 == 0 else (b, a)
        pts += [nozzle + lo * u + rv * v, nozzle + hi * u + rv * v]
        on += [True, False]
    return [(paint, polyline(pts, speed, on[:-1], -n))]


@dataclass(frozen=True)
class MeshLoopSummary:
    """The outcome of one mesh case (``mesh_loop.json``).

    Attributes:
        case, paints, n_points: what ran (n_points: the planner's visible samples).
        hidden_samples: samples of the mesh the planner dropped as hidden from the gun.
        nothing_f1: spraying nothing, against the target.
        chosen: the chosen trajectory, predicted and painted (:class:`Painted`).
        hidden_points: points of the booth's whole-surface answer sheet hidden from the gun.
        hidden_max_um: the largest film the booth laid on them (0: none).
        back_max_um: the largest film on the faces turned away from the camera.
        search_s: seconds of the search.
        spec: the painted film against the run's specs (``spcp score``'s reports).
    """

    case: str
    paints: tuple[str, ...]
    n_points: int
    hidden_samples: int
    nothing_f1: float
    chosen: Painted
    hidden_points: int
    hidden_max_um: float
    back_max_um: float
    search_s: float
    spec: list[dict[str, Any]] = field(default_factory=list)

    def to_dict(self) -> dict[str, Any]:
        out = asdict(self)
        out["paints"] = list(self.paints)
        return out


def hidden_film(painted_dir: str | os.PathLike, mesh: Mesh) -> tuple[int, float, float]:
    """From a mesh capture's answer sheet (scoring only): how many whole-surface points are
    hidden from the camera-side gun, the largest film on them, and the largest film on the
    faces turned away from the camera."""
    with np.load(Path(painted_dir) / "truth.npz", allow_pickle=False) as z:
        pts, nrm, layers = z["all_surface_m"], z["all_normals"], z["all_layers_um"]
    film = layers.sum(axis=1)
    facing = np.einsum("ij,ij->i", nrm, -pts) > 0
    seen = facing & visible_from(mesh, pts, np.zeros(3))
    away = ~facing
    return (int((~seen).sum()), float(film[~seen].max(initial=0.0)),
            float(film[away].max(initial=0.0)))


def run_mesh_case(out_dir: str | os.PathLike, model_dir: str | os.PathLike,
                  case: str = "box-one", options: PlanOptions = LOOP_OPTIONS, *,
                  gun: str | None = None, spacing_m: float = 0.002, seed: int = 0,
                  points: int = 4000) -> MeshLoopSummary:
    """One mesh case: target, plan on the sampled mesh, paint in the booth, score.

    Args:
        out_dir: folder for the target capture and the painted one.
        model_dir: a model folder with ``gun.json``
            (:func:`spcp.experiments.closed_loop.build_model`).
        case: a key of :data:`MESH_CASES`.
        options: the search (its ``specs`` are constraints and reported on the painting).
        gun: ``spcp.models.gun.resolve_gun``'s override.
        spacing_m: the planner's mesh sampling.
        seed: the booth's seed.
        points: points the booth's camera sees on the part.
    """
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    mesh = case_mesh(case)
    passes = target_passes(case, mesh)
    paints = [p for p, _ in passes]
    target_dir = out / "target"
    if not target_dir.exists():
        paint_mesh(mesh, [t for _, t in passes], paints, target_dir, seed=seed, points=points,
                   capture_id=f"target-{case}")
    tcap = load_capture(target_dir)
    target = tcap.post
    sample = sample_mesh(mesh, spacing_m=spacing_m)
    # the bare part's colors as the camera saw them (the target capture's pre scan)
    base = tcap.pre.colors[nearest_pre_index(tcap.pre, sample.points_m)]
    part = Part(sample.points_m, sample.normals, base)
    model = load_model(model_dir)
    t0 = time.perf_counter()
    found = plan(model, part, target, paints, resolve_gun(model_dir, gun), options)
    search_s = time.perf_counter() - t0
    want = match_target(part.points_m, target.points_m, target.colors)[0]
    nothing = score_colors(part.base_rgb, part.base_rgb, want)
    pred = score_colors(found.predicted_rgb(), part.base_rgb, want)
    trajs = found.trajectories()
    use = [(t, p) for t, p in zip(trajs, paints) if t is not None]
    painted_dir = out / "painted-chosen"
    remove_painting(painted_dir, f"{case}-chosen")
    if not use:
        raise InputError("case", f"the chosen solution of {case} never opens the gun")
    paint_capture(target_dir, [t for t, _ in use], [p for _, p in use], painted_dir,
                  capture_id=f"{case}-chosen", stream="chosen")  # not the target's luck
    sc = score_capture(painted_dir, target.points_m, target.colors, specs=options.specs)
    hidden, hidden_max, back_max = hidden_film(painted_dir, mesh)
    summary = MeshLoopSummary(
        case, tuple(paints), len(part), sample.hidden, float(nothing["f1"]),
        Painted(float(pred["f1"]), float(sc["f1"]), float(pred["iou"]), float(sc["iou"]),
                float(found.result.F_chosen[1])),
        hidden, hidden_max, back_max, search_s, list(sc.get("spec", [])))
    write_text(out / "mesh_loop.json", json.dumps(summary.to_dict(), indent=1) + "\n")
    for j, t in enumerate(trajs):
        if t is not None:
            t.to_csv(out / ("best_trajectory.csv" if j == 0 else f"best_trajectory_pass{j + 1}.csv"))
    return summary


def format_mesh_summary(s: MeshLoopSummary) -> str:
    """One line: predicted beside painted f1, IoU, the hidden faces' film."""
    c = s.chosen
    return (f"mesh case {s.case} ({' then '.join(s.paints)}, {s.n_points} visible samples, "
            f"{s.hidden_samples} hidden dropped): nothing f1 {s.nothing_f1:.3f}; chosen f1 "
            f"{c.painted_f1:.3f} painted (pred. {c.predicted_f1:.3f}), IoU {c.painted_iou:.2f}, "
            f"{c.f2_s:.1f} s; film on the {s.hidden_points} hidden answer-sheet points at most "
            f"{s.hidden_max_um:.3g} um (faces turned away: {s.back_max_um:.3g} um)")
