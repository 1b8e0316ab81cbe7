"""An optimization case: Eq. 26's objective assembled for a workpiece cloud, a target sample and
a list of paints, with the initial trajectory's decision vector (:func:`make_case`): a
:class:`Part` (points, normals, base colors), a target :class:`~spcp.ingest.clouds.Cloud`, the
paints and the gun; the initial path's layout in :class:`PathOptions`.

The initial path is the slicing raster of the workpiece (or a given trajectory); its sweep
direction may follow the target's stripes (:func:`target_sweep`, from the region where the
target differs from the base, :func:`changed_region`).
"""
from __future__ import annotations

from dataclasses import dataclass
from typing import Sequence

import numpy as np

from spcp._plumbing.errors import InputError
from spcp.models.protocol import ColorModel
from spcp.physics.guns import Gun
from spcp.ingest.clouds import Cloud
from spcp.ingest.mesh import MeshSample
from spcp.ingest.normals import estimate_normals
from spcp.physics.trajectory import Trajectory
from spcp.planning.objective import SAMPLE_STEP, Bounds, ColorObjective, PaintPass, match_target
from spcp.planning.raster import ControlPath, path_from_trajectory, slice_cloud
from spcp.planning.spec import CHANGED_K, FilmSpec, changed_region


@dataclass
class OptimizationCase:
    """Everything a run needs: the objective and the initial trajectory's decision vector.

    Attributes:
        objective: the :class:`ColorObjective`.
        x_initial: (n_var,) the initial trajectory (all passes), clipped to the bounds.
        target_distance_m: (N,) distance of each workpiece point to its matched sample point.
    """

    objective: ColorObjective
    x_initial: np.ndarray
    target_distance_m: np.ndarray

    def trajectories(self, x: np.ndarray) -> list[Trajectory | None]:
        """One :class:`spcp.physics.trajectory.Trajectory` per pass for a decision vector (None
        for a pass whose gun never opens)."""
        out: list[Trajectory | None] = []
        for p, xb in zip(self.objective.passes, self.objective.split(x)):
            _, _, on = p.path.at_anchors(xb)
            out.append(p.path.trajectory(xb[0]) if on[0, :-1].any() else None)
        return out

    def aim_paths(self, x: np.ndarray) -> list[tuple[np.ndarray, np.ndarray]]:
        """Per pass, the anchors (M, 3) the spray axis aims at and the gun state (M,) there."""
        out = []
        for p, xb in zip(self.objective.passes, self.objective.split(x)):
            _, _, on = p.path.at_anchors(xb)
            out.append((p.path.raster.anchor_m, on[0]))
        return out


def initial_decision(path: ControlPath, height_m: float | np.ndarray,
                     speed_m_s: float | np.ndarray, confidence: float | np.ndarray) -> np.ndarray:
    """The (3K,) decision vector sampling anchor-wise heights, speeds and gun states (or
    scalars) at the path's control points."""
    vals = []
    for v in (height_m, speed_m_s, confidence):
        v = np.asarray(v, dtype=np.float64)
        vals.append(np.full(path.n_control, float(v)) if v.ndim == 0 else
                    np.interp(path.knots_m, path.raster.s_m, v))
    return np.concatenate(vals)


#: sweep directions :func:`target_sweep` compares (every 5 degrees)
SWEEP_DIRECTIONS = 36


def target_sweep(points_m: np.ndarray, normals: np.ndarray, base_rgb: np.ndarray,
                 target_rgb: np.ndarray, *, spacing_m: float, step_m: float,
                 lever_m: float) -> np.ndarray:
    """(3,) the sweep direction, of :data:`SWEEP_DIRECTIONS` in the cloud's plane (from its
    longest principal axis), whose raster crosses the target's changed region
    (:func:`changed_region`) the fewest times: a painter runs the gun along a stripe, not
    across it. The count is the total variation along the path of the region's share among
    each anchor's :data:`CHANGED_K` nearest points (a smooth edge count); ties keep the
    direction nearest the longest axis."""
    from scipy.spatial import cKDTree

    tree = cKDTree(points_m)
    changed = changed_region(points_m, base_rgb, target_rgb, tree)
    centre = points_m.mean(axis=0)
    a1, a2 = np.linalg.svd(points_m - centre, full_matrices=False)[2][:2]
    ang = np.pi * np.arange(SWEEP_DIRECTIONS) / SWEEP_DIRECTIONS
    order = np.argsort(np.minimum(ang, np.pi - ang), kind="stable")  # nearest a1 first
    axes = [np.cos(ang[i]) * a1 + np.sin(ang[i]) * a2 for i in order]
    edges = []
    for ax in axes:
        r = slice_cloud(points_m, normals, spacing_m=spacing_m, step_m=step_m,
                        lever_m=lever_m, sweep=ax)
        share = changed[tree.query(r.anchor_m, k=min(CHANGED_K, len(points_m)))[1]]
        edges.append(float(np.abs(np.diff(share.reshape(len(share), -1).mean(axis=1))).sum()))
    best = axes[int(np.argmin(edges))]  # argmin keeps the first (longest) on a tie
    # the slicing raster's sign convention: the same cloud and target give the same raster
    return np.asarray(-best if best[np.argmax(np.abs(best))] < 0 else best)


@dataclass(frozen=True)
class Part:
    """The workpiece as the planner sees it: its surface points, their outward normals and
    their color before painting.

    Attributes:
        points_m: (N, 3) float, metres, camera frame.
        normals: (N, 3) unit outward normals (toward the gun's side).
        base_rgb: (N, 3) colors in [0, 1].
    """

    points_m: np.ndarray
    normals: np.ndarray
    base_rgb: np.ndarray

    def __post_init__(self) -> None:
        pts = np.asarray(self.points_m, dtype=np.float64)
        if pts.ndim != 2 or pts.shape[1] != 3 or len(pts) == 0:
            raise InputError("workpiece", f"expected (N, 3) points, got {pts.shape}")
        for name in ("normals", "base_rgb"):
            arr = np.asarray(getattr(self, name), dtype=np.float64)
            if arr.shape != pts.shape:
                raise InputError("workpiece", f"{name} must be {pts.shape}, got {arr.shape}")
            object.__setattr__(self, name, arr)
        object.__setattr__(self, "points_m", pts)

    @classmethod
    def from_cloud(cls, cloud: Cloud, *,
                   toward: tuple[float, float, float] = (0.0, 0.0, 0.0)) -> "Part":
        """A part from a colored cloud (its colors are the base), normals estimated toward
        ``toward`` (default the camera at the origin; :func:`spcp.ingest.normals.estimate_normals`)."""
        return cls(cloud.points_m, estimate_normals(cloud.points_m, toward=toward),
                   cloud.colors)

    @classmethod
    def from_mesh(cls, sample: MeshSample) -> "Part":
        """A part from a mesh's visible surface samples (:func:`spcp.ingest.mesh.sample_mesh`):
        exact face normals toward the gun's side, the mesh's base colors."""
        return cls(sample.points_m, sample.normals, sample.colors)

    def __len__(self) -> int:
        return len(self.points_m)


@dataclass(frozen=True)
class PathOptions:
    """The initial path's layout and parametrization.

    Attributes:
        n_control: K control points per pass (36: on the closed-loop development plate
            cases they painted closer to the target than 24).
        spacing_m: the slicing raster's pitch, metres (None: the gun's cone radius).
        step_m: path sampling, metres of ``|d anchor| + H_min |d normal|`` (None:
            ``SAMPLE_STEP`` of the cone radius at the lowest height, so that the nozzle moves
            at most that share of the spray footprint from one sample to the next at any
            height, finer where the surface turns).
        sweep: the raster's sweep direction: None (the cloud's longest principal axis),
            ``"target"`` (along the target's stripes, :func:`target_sweep`) or a (3,) vector.
    """

    n_control: int = 36
    spacing_m: float | None = None
    step_m: float | None = None
    sweep: str | tuple[float, float, float] | None = None

    def __post_init__(self) -> None:
        if isinstance(self.n_control, bool) or not 2 <= int(self.n_control) <= 1000 \
                or int(self.n_control) != self.n_control:
            raise InputError("n_control", f"need an integer in 2 to 1000, got {self.n_control}")
        for name in ("spacing_m", "step_m"):
            v = getattr(self, name)
            if v is not None and not (np.isfinite(v) and 0 < v <= 10.0):
                raise InputError(name, f"must be in (0, 10] m, got {v}")
        if isinstance(self.sweep, str) and self.sweep != "target":
            raise InputError("sweep", f"unknown sweep {self.sweep!r} (target or a direction)")


def make_case(model: ColorModel, part: Part, target: Cloud, paints: Sequence[str], gun: Gun,
              *, bounds: Bounds | None = None, path: PathOptions | None = None,
              trajectory: Trajectory | None = None, pass_guns: Sequence[Gun] | None = None,
              chunk: int = 100, show_progress: bool = True,
              specs: Sequence[FilmSpec] = (), film_gun: Gun | None = None
              ) -> OptimizationCase:
    """Set up Eq. 26 for a part, a target sample and a list of paints.

    Without ``trajectory`` the initial path is the slicing raster of the part
    (:func:`spcp.planning.raster.slice_cloud`, laid out by ``path``), gun on everywhere at the
    gun's calibration height and the geometric mean of the speed bounds. With one, its own
    path, heights, speeds and gun states are used
    (:func:`spcp.planning.raster.path_from_trajectory`). Every pass follows the same path and
    starts from the same decision vector.

    Args:
        model: fitted color model.
        part: the workpiece.
        target: the sample (points and colors, matched to the part by nearest neighbour).
        paints: one paint name per pass, in spraying order.
        gun: the spray gun (:mod:`spcp.physics.guns`).
        bounds: box constraints (default :class:`Bounds`).
        path: the initial path's layout (default :class:`PathOptions`).
        trajectory: optional initial :class:`spcp.physics.trajectory.Trajectory`.
        pass_guns: optional gun per pass (e.g. rescaled from a test painting,
            :mod:`spcp.planning.recalibrate`); default ``gun`` for every pass. Equal guns
            share one deposition table.
        chunk, show_progress: as for :class:`ColorObjective`.
        specs: film-thickness specs, the objective's constraints
            (:class:`spcp.planning.spec.FilmSpec`); film_gun: the gun of the dry film they
            constrain (:class:`spcp.planning.objective.ColorObjective`).

    Raises:
        InputError: empty clouds, unknown paints, bad bounds, a trajectory that misses the
            workpiece or a spec whose region covers none of the part.
    """
    bounds = bounds or Bounds()
    path = path or PathOptions()
    # Samples every SAMPLE_STEP of the cone's radius: the footprint radius is
    # tan(half angle) * H, the nozzle's step |d anchor| + H |d normal|, so the lowest
    # height binds for the first term and the angular step for any height.
    h_min = bounds.height_m[0]
    step_m = path.step_m if path.step_m is not None else SAMPLE_STEP * gun.tan_half_angle * h_min
    if not paints:
        raise InputError("paints", "no paint given")
    for p in paints:
        model.palette.code(p, source="paints")
    points_m, normals, base_rgb = part.points_m, part.normals, part.base_rgb
    target_rgb, dist = match_target(points_m, target.points_m, target.colors)
    # per anchor, or one value for all: heights (m), speeds (m/s), gun-on confidences
    h_anchor: float | np.ndarray
    v_anchor: float | np.ndarray
    c_anchor: float | np.ndarray
    if trajectory is None:
        pitch = path.spacing_m or gun.radius_m
        sweep: np.ndarray | None = None
        if isinstance(path.sweep, str):
            sweep = target_sweep(points_m, normals, base_rgb, target_rgb, spacing_m=pitch,
                                 step_m=step_m, lever_m=h_min)
        elif path.sweep is not None:
            sweep = np.asarray(path.sweep, dtype=np.float64)
        raster = slice_cloud(points_m, normals, spacing_m=pitch, step_m=step_m, lever_m=h_min,
                             sweep=sweep)
        h_anchor = gun.height_m
        v_anchor = float(np.sqrt(bounds.speed_m_s[0] * bounds.speed_m_s[1]))
        c_anchor = 1.0
    else:
        raster, h_anchor, v_anchor, on = path_from_trajectory(trajectory, points_m,
                                                              step_m=step_m)
        c_anchor = on.astype(np.float64)
    control = ControlPath(raster, path.n_control)
    x_pass = initial_decision(control, h_anchor, v_anchor, c_anchor)
    guns = list(pass_guns) if pass_guns is not None else [gun] * len(paints)
    if len(guns) != len(paints):
        raise InputError("pass_guns", f"{len(guns)} guns for {len(paints)} passes")
    guns = [next(g0 for g0 in guns if g0 == g) for g in guns]  # equal guns: one object
    passes = [PaintPass(p, control, g) for p, g in zip(paints, guns)]
    obj = ColorObjective(model, points_m, normals, base_rgb, target_rgb, passes, bounds,
                         chunk=chunk, show_progress=show_progress, specs=specs,
                         film_gun=film_gun)
    x0 = np.clip(np.tile(x_pass, len(passes)), obj.xl, obj.xu)
    return OptimizationCase(obj, x0, dist)
