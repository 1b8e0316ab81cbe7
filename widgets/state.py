"""The editor's state and its evaluation: what the trajectory editor edits, headless.

* :class:`EditState` (the decision vector ``x = [H_1..H_K, v_1..v_K, conf_1..conf_K]`` of
  Eq. 26 and the paint), :func:`set_control` and :class:`History` (undo, reset);
* :class:`EditorCase` evaluates a state with the optimizer's own
  :class:`spcp.planning.objective.ColorObjective` (f1 = color RMSE to the target, f2 = spray time,
  Eq. 26) into an :class:`Evaluation`; :meth:`EditorCase.from_model` sets one up from a model
  folder with the model's own gun (``gun.json``, :func:`spcp.models.gun.resolve_gun`, with an
  optional ``gun`` override as ``--gun`` on the CLI; never a default gun);
* files: :func:`export_trajectory` / :func:`load_trajectory` of a trajectory.csv and its
  ``.controls.json`` sidecar (:func:`controls_path`), and :func:`run_nsga2`, a short NSGA-II
  run from a state.

No ipywidgets or meshcat here: :mod:`widgets.scene` draws an evaluation and
:mod:`widgets.editor` is the panel.
"""
from __future__ import annotations

import json
import os
from dataclasses import dataclass, field
from pathlib import Path
from typing import Callable

import numpy as np

from spcp._plumbing.errors import InputError
from spcp._plumbing.fileio import write_text
from spcp.ingest.clouds import Cloud
from spcp.models.gun import GUN_FILE, resolve_gun
from spcp.models.registry import load_model
from spcp.physics.guns import Gun
from spcp.physics.spacing import point_spacing_m
from spcp.physics.trajectory import Trajectory
from spcp.planning.case import OptimizationCase, Part, PathOptions, make_case
from spcp.planning.objective import Bounds, ColorObjective, rms_color_error
from spcp.planning.plan import PlanOptions, plan_on
from spcp.planning.raster import ControlPath, pose_speeds_m_s

FIELDS = ("height", "speed", "confidence")
CONTROLS_FORMAT = "spcp-controls/1"

# --------------------------------------------------------------------------------------------
# State
# --------------------------------------------------------------------------------------------
@dataclass(frozen=True)
class EditState:
    """What the editor edits: one decision vector and the paint.

    Attributes:
        x: (3K,) float: heights (m), speeds (m/s), confidences (0..1) of the K control points.
        paint: paint name.
    """

    x: np.ndarray
    paint: str

    def __post_init__(self) -> None:
        x = np.array(self.x, dtype=np.float64).reshape(-1)
        x.setflags(write=False)
        object.__setattr__(self, "x", x)

    def same(self, other: "EditState") -> bool:
        return self.paint == other.paint and np.array_equal(self.x, other.x)

    def value(self, field_name: str, index: int) -> float:
        """One control value (SI units): ``field_name`` in :data:`FIELDS`, ``index`` 0..K-1."""
        k = len(self.x) // 3
        return float(self.x[FIELDS.index(field_name) * k + int(index)])


def set_control(state: EditState, field_name: str, index: int, value: float,
                xl: np.ndarray, xu: np.ndarray) -> EditState:
    """A new state with one control value changed, clipped into the box [xl, xu] of Eq. 26.

    Args:
        state: the current state.
        field_name: "height" (m), "speed" (m/s) or "confidence" (0..1).
        index: control point, 0..K-1.
        value: the new value, SI units.
        xl, xu: (3K,) bounds.
    """
    k = len(state.x) // 3
    if field_name not in FIELDS:
        raise ValueError(f"field must be one of {FIELDS}, got {field_name!r}")
    if not 0 <= int(index) < k:
        raise ValueError(f"control point {index} outside 0..{k - 1}")
    j = FIELDS.index(field_name) * k + int(index)
    x = state.x.copy()
    x[j] = float(np.clip(value, xl[j], xu[j]))
    return EditState(x, state.paint)


class History:
    """Undo history of edit states.

    Consecutive pushes with the same ``key`` (e.g. one slider being dragged) merge into one undo
    step; :meth:`reset` goes back to the initial state as a new, undoable step.
    """

    def __init__(self, initial: EditState):
        self.initial = initial
        self._states = [initial]
        self._last_key: object = None

    @property
    def current(self) -> EditState:
        return self._states[-1]

    @property
    def can_undo(self) -> bool:
        return len(self._states) > 1

    def __len__(self) -> int:
        return len(self._states)

    def push(self, state: EditState, key: object = None) -> EditState:
        """Make ``state`` current; no-op when it equals the current one."""
        if state.same(self.current):
            return self.current
        if key is not None and key == self._last_key and len(self._states) > 1:
            self._states[-1] = state
        else:
            self._states.append(state)
        self._last_key = key
        return state

    def undo(self) -> EditState:
        """Drop the current state; returns the one before (the initial one stays)."""
        if self.can_undo:
            self._states.pop()
        self._last_key = None
        return self.current

    def reset(self) -> EditState:
        self._last_key = None
        return self.push(self.initial)


# --------------------------------------------------------------------------------------------
# Evaluation
# --------------------------------------------------------------------------------------------
@dataclass(frozen=True)
class Evaluation:
    """A state simulated over the workpiece.

    Attributes:
        state: what was evaluated.
        thickness_um: (N,) float32 simulated film thickness, um (Eq. 6).
        colors: (N, 3) float32 predicted color in [0, 1].
        f1: color RMSE to the target (Eq. 26).
        f2_s: spray (gun-on) time, s (Eq. 26).
        motion: the nozzle's timed poses along the raster, as a
            :class:`spcp.physics.trajectory.Trajectory` with the gun on throughout (a valid
            trajectory needs the gun on somewhere; the real gun states are ``on``).
        on: (M,) bool gun state from anchor i to i + 1.
    """

    state: EditState
    thickness_um: np.ndarray
    colors: np.ndarray
    f1: float
    f2_s: float
    motion: Trajectory
    on: np.ndarray

    @property
    def gun_ever_on(self) -> bool:
        return bool(self.on[:-1].any())


@dataclass
class EditorCase:
    """A workpiece, a trained model, a target and a control path, ready to edit.

    Args:
        objective: the optimizer's single-pass :class:`spcp.planning.objective.ColorObjective` (it
        holds
            the points, normals, base and target colors, the path, the gun and the bounds).
        x0: (3K,) the initial decision vector (e.g. the slicing raster's).
        paints: paints offered by the selector (empty or None: the objective's paint only).
        faces: optional (F, 3) triangles over the points: the workpiece is drawn as a mesh.
        name: shown in the panel's title.
        point_size_m: size of the drawn points when there are no faces, m (0: 1.5 times
            the cloud's point spacing, :func:`spcp.physics.spacing.point_spacing_m`).
        gun_source: where the gun came from (shown in the panel), set by :meth:`from_model`.

    An editor for a trained model is made with :meth:`from_model`, which takes the gun from
    the model folder (the gun the model's thickness was simulated with); constructing one from
    an objective uses that objective's gun as it is.
    """

    objective: ColorObjective
    x0: np.ndarray
    paints: list[str] = field(default_factory=list)
    faces: np.ndarray | None = None
    name: str = "workpiece"
    point_size_m: float = 0.0
    gun_source: str = ""
    target_distance_m: np.ndarray | None = None
    _by_paint: dict = field(default_factory=dict, repr=False)

    @classmethod
    def from_model(cls, model_dir: str | os.PathLike, part: Part, target: Cloud, paint: str, *,
                   gun: str | None = None,
                   start: Callable[[ControlPath, np.ndarray], np.ndarray] | None = None,
                   paints: list[str] | None = None, faces: np.ndarray | None = None,
                   name: str = "workpiece", point_size_m: float = 0.0,
                   bounds: Bounds | None = None, path: PathOptions | None = None,
                   show_progress: bool = True) -> "EditorCase":
        """The editor's case for a model folder, sprayed with the model's own gun.

        The gun is :func:`spcp.models.gun.resolve_gun` of the folder: its ``gun.json`` (the gun
        the model's dataset simulated its captures with), or ``gun`` when given (a gun JSON,
        a capture folder, one of the model's capture ids or ``consensus``). The problem is
        :func:`spcp.planning.case.make_case`'s single-pass one.

        Args:
            model_dir: trained model folder (``model.json``, ``gun.json``).
            part: the workpiece (points, normals, base colors).
            target: the target sample (a colored cloud on the part).
            paint: the sprayed paint.
            gun: optional override of the model's gun.
            start: optional ``start(path, x)`` of the control path and the initial raster's
                decision vector (3K,), giving the editor's starting one (default: the
                initial raster itself); ``path.split`` / ``path.pack`` read and build it.
            paints, faces, name, point_size_m: as for :class:`EditorCase`.
            bounds, path, show_progress: as for :func:`spcp.planning.case.make_case`.

        Raises:
            InputError: the folder has no ``gun.json`` and no ``gun`` is given, its captures
                used different guns, a bad override, or a bad model folder.
        """
        the_gun = resolve_gun(model_dir, gun)  # before the (slow) tables: refuse early
        model = load_model(model_dir)
        problem = make_case(model, part, target, [paint], the_gun, bounds=bounds, path=path,
                            show_progress=show_progress)
        path0 = problem.objective.passes[0].path
        x0 = problem.x_initial if start is None else start(path0, problem.x_initial.copy())
        source = f"the gun named {gun}" if gun is not None else str(Path(model_dir) / GUN_FILE)
        return cls(problem.objective, x0, paints=list(paints or []), faces=faces, name=name,
                   point_size_m=point_size_m, gun_source=source,
                   target_distance_m=problem.target_distance_m)

    def __post_init__(self) -> None:
        obj = self.objective
        if len(obj.passes) != 1:
            raise InputError("passes", f"the editor edits one paint pass, got {len(obj.passes)}")
        self.x0 = np.clip(np.asarray(self.x0, dtype=np.float64).reshape(-1), obj.xl, obj.xu)
        if self.x0.shape != (obj.n_var,):
            raise InputError("x0", f"expected {obj.n_var} values, got {self.x0.shape}")
        self.paint0 = obj.passes[0].paint
        self.paints = list(self.paints or [self.paint0])
        if self.paint0 not in self.paints:
            self.paints.insert(0, self.paint0)
        for p in self.paints:
            obj.model.palette.code(p, source="paint")  # unknown paint: InputError up front
        self._by_paint = {self.paint0: obj}
        if not self.point_size_m:
            self.point_size_m = 1.5 * point_spacing_m(obj.points_m)
        ev = self.evaluate(EditState(self.x0, self.paint0))
        # Fixed heat-map scales (from the starting trajectory) so edits compare by eye.
        err = np.linalg.norm(ev.colors - obj.target_rgb, axis=1)
        self.error_scale = max(0.05, float(np.percentile(err, 99)))
        self.thickness_scale_um = max(1.0, 1.5 * float(np.percentile(ev.thickness_um, 99)))

    @property
    def path(self) -> ControlPath:
        """The :class:`spcp.planning.raster.ControlPath`."""
        return self.objective.passes[0].path

    @property
    def gun(self) -> Gun:
        return self.objective.passes[0].gun

    @property
    def n_control(self) -> int:
        return self.path.n_control

    def initial_state(self) -> EditState:
        return EditState(self.x0, self.paint0)

    def for_paint(self, paint: str) -> ColorObjective:
        """The objective for another paint: same points, path and deposition table, its own
        color table (built on first use, with a progress bar)."""
        if paint not in self._by_paint:
            self._by_paint[paint] = self.objective.with_paint(paint)
        return self._by_paint[paint]

    def evaluate(self, state: EditState) -> Evaluation:
        """Simulate a state: thickness, predicted color, f1, f2 and its trajectory."""
        obj = self.for_paint(state.paint)
        thickness, colors, time_s = obj.simulate(state.x[None])
        colors = colors[0]
        f1 = float(rms_color_error(colors, obj.target_rgb))
        H, v, on = self.path.at_anchors(state.x[None])
        motion = self.path.raster.trajectory(H[0], v[0], True)
        return Evaluation(state, thickness[0, 0], colors, f1, float(time_s[0]), motion, on[0])

    def knot_positions(self, x: np.ndarray) -> np.ndarray:
        """(K, 3) nozzle positions of the control points, metres."""
        r = self.path.raster
        kn = self.path.knots_m
        anchor = np.stack([np.interp(kn, r.s_m, r.anchor_m[:, i]) for i in range(3)], 1)
        normal = np.stack([np.interp(kn, r.s_m, r.normal[:, i]) for i in range(3)], 1)
        normal /= np.linalg.norm(normal, axis=1, keepdims=True)
        return anchor + np.asarray(x)[: self.n_control, None] * normal


# --------------------------------------------------------------------------------------------
# Files
# --------------------------------------------------------------------------------------------
def controls_path(csv_path: str | os.PathLike) -> Path:
    """The sidecar beside an exported trajectory.csv that keeps the exact decision vector."""
    p = Path(csv_path)
    return p.with_name(p.stem + ".controls.json")


def export_trajectory(case: EditorCase, state: EditState, target: str | os.PathLike) -> Path:
    """Write the state's trajectory.csv (and its controls sidecar), atomically.

    Raises:
        InputError: the target is inside a capture folder (never overwrite a capture).
    """
    target = Path(target)
    if target.suffix.lower() != ".csv":
        raise InputError(target, "export to a .csv file")
    if (target.parent / "capture.json").exists():
        raise InputError(target, "this folder is a capture; export somewhere else")
    _, _, on = case.path.at_anchors(state.x[None])
    if not on[0, :-1].any():
        raise InputError(target, "the gun is never on (every confidence below 0.5); "
                                 "nothing to export")
    case.path.trajectory(state.x).to_csv(target)
    write_text(controls_path(target), json.dumps(
        {"format": CONTROLS_FORMAT, "paint": state.paint, "n_control": case.n_control,
         "x": [float(v) for v in state.x]}, indent=1))
    return target


def load_trajectory(case: EditorCase, source: str | os.PathLike, paint: str) -> EditState:
    """A state from a trajectory.csv: its controls sidecar when present, else fitted.

    Fitting reads the nozzle height above the raster along each normal, the speed from the
    timing and the gun state, resampled to the raster by arc length, then least-squares
    control values through the path's interpolation weights.

    Raises:
        InputError: unreadable file, or a trajectory that does not follow this raster.
    """
    source = Path(source)
    traj = Trajectory.from_csv(source)
    side = controls_path(source)
    obj = case.objective
    if side.exists():
        try:
            d = json.loads(side.read_text(encoding="utf-8"))
            x = np.asarray(d["x"], dtype=np.float64)
            ok = d.get("format") == CONTROLS_FORMAT and x.shape == (obj.n_var,)
        except (ValueError, KeyError, TypeError):
            ok = False
        if not ok:
            raise InputError(side, f"not a {CONTROLS_FORMAT} file for {case.n_control} "
                             "control points")
        if not np.all(np.isfinite(x)):
            raise InputError(side, "control values are not finite")
        return EditState(np.clip(x, obj.xl, obj.xu), str(d.get("paint", paint)))
    return EditState(_fit_controls(case, traj, source), paint)


def _fit_controls(case: EditorCase, traj, source: Path) -> np.ndarray:
    r = case.path.raster
    seg = np.linalg.norm(np.diff(traj.position_m, axis=0), axis=1)
    s = np.concatenate([[0.0], np.cumsum(seg)])
    if s[-1] <= 0:
        raise InputError(source, "the trajectory does not move")
    u = r.s_m / r.length_m * s[-1]  # raster arc length -> trajectory arc length
    pos = np.stack([np.interp(u, s, traj.position_m[:, i]) for i in range(3)], 1)
    t = np.interp(u, s, traj.t_s)
    on = traj.on[np.clip(np.searchsorted(s, u, side="right") - 1, 0, len(traj) - 1)]
    off = pos - r.anchor_m
    h = np.einsum("ij,ij->i", off, r.normal)
    lateral = np.linalg.norm(off - h[:, None] * r.normal, axis=1)
    if np.median(lateral) > 0.5 * max(np.median(np.abs(h)), 1e-3):
        raise InputError(source, "the trajectory does not follow this workpiece's raster")
    v = pose_speeds_m_s(pos, t, min_dt_s=1e-9)
    W = case.path.weights
    vals = [np.linalg.lstsq(W, y, rcond=None)[0] for y in (h, v, on.astype(float))]
    obj = case.objective
    return np.clip(np.concatenate(vals), obj.xl, obj.xu)


def run_nsga2(case: EditorCase, x: np.ndarray, paint: str, generations: int,
              seed: int = 0) -> tuple[np.ndarray, np.ndarray]:
    """A few NSGA-II generations of Eq. 26 from ``x`` (:func:`spcp.planning.plan.plan_on`,
    NSGA-II alone, population 40).

    Returns:
        X (S, 3K) and F (S, 2) of the final non-dominated front.
    """
    obj = case.for_paint(paint)
    dist = case.target_distance_m if case.target_distance_m is not None \
        else np.zeros(len(obj.points_m))
    found = plan_on(OptimizationCase(obj, np.asarray(x, dtype=np.float64), dist),
                    PlanOptions(strategy="nsga", n_gen=int(generations), pop_size=40,
                                seed=int(seed), show_progress=True))
    return found.result.X, found.result.F
