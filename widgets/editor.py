"""The trajectory editor: sliders over Eq. 26's control points, a live meshcat view, f1 / f2.

The editor is three layers, the lower two plain functions that tests call directly:

* state: :class:`EditState` (the decision vector ``x = [H_1..H_K, v_1..v_K, conf_1..conf_K]``
  and the paint), :func:`set_control` and :class:`History` (undo, reset);
* evaluation and scene: :class:`EditorCase` evaluates a state with the optimizer's own
  :class:`spcp.objective.ColorObjective` (f1 = color RMSE to the target, f2 = spray time, Eq. 26)
  and :func:`draw_scene` / :func:`draw_gun` send it to a :class:`widgets.viewer.Viewer`;
* :class:`TrajectoryEditor`, the ipywidgets panel, which only wires widgets to those functions:
  it runs its update once on creation and then from ``observe`` callbacks, so a test that sets
  ``editor.height.value`` walks the same path as a person dragging the slider.
"""
from __future__ import annotations

import copy
import functools
import json
import os
import threading
import traceback
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from spcp.errors import InputError
from spcp.objective import PaintPass, rms_color_error

VIEWS = ("predicted", "base", "target", "error", "thickness")
FIELDS = ("height", "speed", "confidence")
CONTROLS_FORMAT = "spcp-controls/1"

ON_RGB = (1.0, 0.45, 0.0)       # gun-on spans of the path
OFF_RGB = (0.55, 0.55, 0.6)     # gun-off spans
KNOT_RGB = (0.1, 0.3, 0.9)      # control points
SELECTED_RGB = (0.0, 0.85, 0.3)  # the control point the sliders edit
PLOT_DELAY_S = 0.3               # redraw the history plot once edits pause this long
PLOT_MAX_WAIT_S = 1.5            # ... or at least this often while a slider is dragged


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
            :class:`spcp.trajectory.Trajectory` with the gun on throughout (a valid
            trajectory needs the gun on somewhere; the real gun states are ``on``).
        on: (M,) bool gun state from anchor i to i + 1.
    """

    state: EditState
    thickness_um: np.ndarray
    colors: np.ndarray
    f1: float
    f2_s: float
    motion: object
    on: np.ndarray

    @property
    def gun_ever_on(self) -> bool:
        return bool(self.on[:-1].any())


@dataclass
class EditorCase:
    """A workpiece, a trained model, a target and a control path, ready to edit.

    Args:
        objective: the optimizer's single-pass :class:`spcp.objective.ColorObjective` (it holds
            the points, normals, base and target colors, the path, the gun and the bounds).
        x0: (3K,) the initial decision vector (e.g. the slicing raster's).
        paints: paints offered by the selector (default: the objective's paint only).
        faces: optional (F, 3) triangles over the points: the workpiece is drawn as a mesh.
        name: shown in the panel's title.
    """

    objective: object
    x0: np.ndarray
    paints: list[str] | None = None
    faces: np.ndarray | None = None
    name: str = "workpiece"
    _by_paint: dict = field(default_factory=dict, repr=False)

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
        ev = self.evaluate(EditState(self.x0, self.paint0))
        # Fixed heat-map scales (from the starting trajectory) so edits compare by eye.
        err = np.linalg.norm(ev.colors - obj.target_rgb, axis=1)
        self.error_scale = max(0.05, float(np.percentile(err, 99)))
        self.thickness_scale_um = max(1.0, 1.5 * float(np.percentile(ev.thickness_um, 99)))

    @property
    def path(self):
        """The :class:`spcp.raster.ControlPath`."""
        return self.objective.passes[0].path

    @property
    def gun(self):
        return self.objective.passes[0].gun

    @property
    def n_control(self) -> int:
        return self.path.n_control

    def initial_state(self) -> EditState:
        return EditState(self.x0, self.paint0)

    def for_paint(self, paint: str):
        """The objective for another paint: same points, path and deposition table, its own
        color table (built on first use, with a progress bar)."""
        if paint not in self._by_paint:
            from spcp.prediction import Predictor
            base = self.objective
            # ColorObjective has no "same problem, other paint" constructor; a shallow copy
            # shares the deposition table (the expensive part) and swaps pass and predictor.
            obj = copy.copy(base)
            obj.passes = [PaintPass(paint, self.path, self.gun)]
            obj.predictor = Predictor(base.model, base.base_rgb, paint,
                                      thickness_max_um=base.predictor.nodes_um[0][-1],
                                      levels=base.predictor.levels)
            self._by_paint[paint] = obj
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
# Scene
# --------------------------------------------------------------------------------------------
def _lut(name: str) -> np.ndarray:
    import matplotlib
    return matplotlib.colormaps[name](np.linspace(0.0, 1.0, 256))[:, :3].astype(np.float32)


_LUTS: dict[str, np.ndarray] = {}


def heat(values: np.ndarray, vmax: float, cmap: str) -> np.ndarray:
    """(N,) values on 0..vmax -> (N, 3) float32 colors of a matplotlib colormap."""
    if cmap not in _LUTS:
        _LUTS[cmap] = _lut(cmap)
    i = np.clip(np.asarray(values, dtype=np.float64) / vmax, 0.0, 1.0) * 255.0
    return _LUTS[cmap][i.astype(np.int64)]


HEAT_MAPS = {"error": "magma", "thickness": "viridis"}


def view_colors(case: EditorCase, ev: Evaluation, view: str) -> np.ndarray:
    """(N, 3) float32 colors of the workpiece for one of :data:`VIEWS`."""
    obj = case.objective
    if view == "predicted":
        return ev.colors
    if view == "base":
        return obj.base_rgb.astype(np.float32)
    if view == "target":
        return obj.target_rgb.astype(np.float32)
    if view == "error":
        return heat(np.linalg.norm(ev.colors - obj.target_rgb, axis=1), case.error_scale,
                    HEAT_MAPS["error"])
    if view == "thickness":
        return heat(ev.thickness_um, case.thickness_scale_um, HEAT_MAPS["thickness"])
    raise ValueError(f"view must be one of {VIEWS}, got {view!r}")


def draw_workpiece(viewer, case: EditorCase, ev: Evaluation, view: str) -> None:
    """The workpiece colored for ``view``: a mesh when the case has faces, else points."""
    colors = view_colors(case, ev, view)
    pts = case.objective.points_m
    if case.faces is not None:
        viewer.mesh("workpiece", pts, case.faces, colors)
    else:
        viewer.points("workpiece", pts, colors, size_m=_point_size_m(case))


def _point_size_m(case: EditorCase) -> float:
    if not hasattr(case, "_point_size"):
        from spcp.raster import _median_spacing
        case._point_size = 1.5 * _median_spacing(case.objective.points_m)
    return case._point_size


def draw_path(viewer, case: EditorCase, ev: Evaluation, selected: int | None = None) -> None:
    """The nozzle path (gun-on spans highlighted) and its control points."""
    seg_on = ev.on[:-1]
    colors = np.where(seg_on[:, None], np.float32(ON_RGB), np.float32(OFF_RGB))
    viewer.polyline("path", ev.motion.position_m, colors)
    knots = case.knot_positions(ev.state.x)
    kc = np.tile(np.float32(KNOT_RGB), (len(knots), 1))
    if selected is not None:
        kc[int(selected)] = SELECTED_RGB
    viewer.points("control_points", knots, kc, size_m=0.08 * float(case.gun.radius_m) + 0.003)


def gun_pose(traj, t_s: float) -> np.ndarray:
    """(4, 4) nozzle pose at time ``t_s`` (clamped to the pass), position and slerped axis."""
    from spcp.trajectory import slerp
    t = float(np.clip(t_s, traj.t_s[0], traj.t_s[-1]))
    i = int(np.clip(np.searchsorted(traj.t_s, t, side="right") - 1, 0, len(traj) - 2))
    u = (t - traj.t_s[i]) / (traj.t_s[i + 1] - traj.t_s[i])
    p = (1 - u) * traj.position_m[i] + u * traj.position_m[i + 1]
    q = slerp(traj.quat_wxyz[i:i + 1], traj.quat_wxyz[i + 1:i + 2], np.array([u]))[0]
    from widgets.viewer import pose_matrix
    return pose_matrix(p, q)


def move_gun(viewer, case: EditorCase, ev: Evaluation, fraction: float) -> None:
    """Put the spray cone at ``fraction`` (0..1) of the pass's duration (a time scrub)."""
    traj = ev.motion
    h = _height_at(case, traj)
    t = traj.t_s[0] + float(np.clip(fraction, 0.0, 1.0)) * (traj.t_s[-1] - traj.t_s[0])
    s = float(np.interp(t, traj.t_s, h))
    viewer.transform("gun", gun_pose(traj, t) @ np.diag([s, s, s, 1.0]))


def draw_gun(viewer, case: EditorCase, ev: Evaluation, fraction: float, *,
             create: bool = False, max_frames: int = 150) -> None:
    """The spray cone at ``fraction`` (0..1) of the pass, and the pass as a meshcat animation.

    Args:
        create: (re)create the cone geometry first (once per scene).
    """
    traj = ev.motion
    gun = case.gun
    if create:
        # Unit length; the pose's scale stretches it to the current nozzle height.
        viewer.cone("gun", length_m=1.0, radius_m=gun.tan_half_angle)
    move_gun(viewer, case, ev, fraction)
    h = _height_at(case, traj)
    idx = np.unique(np.linspace(0, len(traj) - 1, min(len(traj), max_frames)).astype(int))
    viewer.animate("gun", traj.t_s[idx], traj.position_m[idx], traj.quat_wxyz[idx], h[idx])


def _height_at(case: EditorCase, traj) -> np.ndarray:
    """(M,) nozzle height above the raster anchors, m."""
    r = case.path.raster
    return np.einsum("ij,ij->i", traj.position_m - r.anchor_m, r.normal)


def draw_scene(viewer, case: EditorCase, ev: Evaluation, view: str, *,
               selected: int | None = None, fraction: float = 0.0,
               create: bool = False) -> None:
    """Everything: workpiece, path, control points, gun. ``create`` also frames the camera."""
    if create:
        viewer.frame(np.vstack([case.objective.points_m, ev.motion.position_m]))
    draw_workpiece(viewer, case, ev, view)
    draw_path(viewer, case, ev, selected)
    draw_gun(viewer, case, ev, fraction, create=create)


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
    from spcp.fileio import write_text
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
    from spcp.trajectory import Trajectory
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
    dpos = np.linalg.norm(np.diff(pos, axis=0), axis=1)
    v_seg = dpos / np.maximum(np.diff(t), 1e-9)
    v = np.concatenate([[v_seg[0]], 0.5 * (v_seg[1:] + v_seg[:-1]), [v_seg[-1]]])
    W = case.path.weights
    vals = [np.linalg.lstsq(W, y, rcond=None)[0] for y in (h, v, on.astype(float))]
    obj = case.objective
    return np.clip(np.concatenate(vals), obj.xl, obj.xu)


def run_nsga2(case: EditorCase, x: np.ndarray, paint: str, generations: int, seed: int = 0):
    """A few NSGA-II generations of Eq. 26 seeded with ``x`` (see :mod:`spcp.optimize`).

    Returns:
        X (S, 3K) and F (S, 2) of the final non-dominated front.
    """
    from spcp import optimize
    return optimize.run_from(case.for_paint(paint), x, generations=generations, seed=seed)


# --------------------------------------------------------------------------------------------
# The panel
# --------------------------------------------------------------------------------------------
def _callback(method):
    """Run a widget callback under the editor's lock, reporting failures in its status line.

    JupyterLab 4 delivers widget messages on a kernel subshell: callbacks run in their own
    thread, possibly while a cell runs, and an exception raised there is dropped silently.
    So callbacks are serialized, and an error shows in the panel (and in ``last_error``).
    """
    @functools.wraps(method)
    def run(self, *args, **kwargs):
        with self._lock:
            try:
                return method(self, *args, **kwargs)
            except InputError as e:
                self._report(str(e), error=True)
            except Exception as e:
                self.last_error = traceback.format_exc()
                self._report(f"{type(e).__name__}: {e}", error=True)
    return run


def _locked(method):
    """Run a public method under the editor's lock (callbacks may run in another thread)."""
    @functools.wraps(method)
    def run(self, *args, **kwargs):
        with self._lock:
            return method(self, *args, **kwargs)
    return run


class TrajectoryEditor:
    """The ipywidgets editor over an :class:`EditorCase`, with a live meshcat view.

    Display it as the last expression of a cell (``editor`` or ``editor.widget``).

    Args:
        case: what to edit.
        viewer: a :class:`widgets.viewer.Viewer`; default the kernel's live one
            (:func:`widgets.viewer.get_viewer`), which :meth:`close` then stops.
        workdir: default folder for the export / load path box.
        optimizer: ``run(case, x, paint, generations, seed) -> (X (S, 3K), F (S, 2))`` for the
            "optimize" button; default :func:`run_nsga2`.
    """

    def __init__(self, case: EditorCase, *, viewer=None, workdir: str | os.PathLike = ".",
                 optimizer=None, view: str = "predicted"):
        import ipywidgets as W

        from widgets import viewer as viewer_mod
        self.case = case
        self._lock = threading.RLock()
        self.last_error: str | None = None
        self._own_viewer = viewer is None
        self.viewer = viewer_mod.get_viewer() if viewer is None else viewer
        self.history = History(case.initial_state())
        self.f_history: list[tuple[float, float]] = []
        self.optimizer = optimizer or run_nsga2
        self.front: tuple[np.ndarray, np.ndarray] | None = None
        self._syncing = False
        k = case.n_control
        obj = case.objective
        (h_lo, h_hi), (v_lo, v_hi) = obj.bounds.height_m, obj.bounds.speed_m_s
        slider = dict(continuous_update=True, style={"description_width": "110px"},
                      layout=W.Layout(width="98%"))
        self.point = W.IntSlider(1, 1, k, description="control point", **slider)
        self.height = W.FloatSlider(1e3 * h_lo, min=1e3 * h_lo, max=1e3 * h_hi, step=1.0,
                                    description="height (mm)", **slider)
        self.speed = W.FloatSlider(1e3 * v_lo, min=1e3 * v_lo, max=1e3 * v_hi, step=5.0,
                                   description="speed (mm/s)", **slider)
        self.confidence = W.FloatSlider(0.0, min=0.0, max=1.0, step=0.05,
                                        description="on confidence", **slider)
        self.paint = W.Dropdown(options=case.paints, value=case.paint0, description="paint")
        self.view = W.ToggleButtons(options=list(VIEWS), value=view, description="show")
        self.view.style.button_width = "80px"
        self.time = W.IntSlider(0, 0, 200, description="time", readout=False, **slider)
        self.play = W.Play(value=0, min=0, max=200, interval=60, description="play the pass")
        W.jslink((self.play, "value"), (self.time, "value"))
        self.f1_label = W.HTML(layout=W.Layout(margin="0 24px 0 0"))
        self.f2_label = W.HTML()
        self.time_label = W.HTML()
        self.legend = W.HTML()
        self.plot = W.Image(format="png", layout=W.Layout(width="100%"))
        btn = dict(layout=W.Layout(width="auto"))
        self.reset_button = W.Button(description="reset", icon="refresh", **btn)
        self.undo_button = W.Button(description="undo", icon="undo", **btn)
        self.file = W.Text(str(Path(workdir) / "trajectory.csv"), description="file",
                           layout=W.Layout(width="98%"))
        self.load_button = W.Button(description="load", icon="folder-open", **btn)
        self.export_button = W.Button(description="export", icon="save", **btn)
        self.generations = W.BoundedIntText(5, min=1, max=500, description="generations",
                                            layout=W.Layout(width="180px"))
        self.optimize_button = W.Button(description="run NSGA-II", icon="play", **btn)
        self.progress = W.Output()
        self.solutions = W.Dropdown(options=[], description="solution",
                                    layout=W.Layout(width="98%"))
        self.adopt_button = W.Button(description="adopt", icon="check", disabled=True, **btn)
        self.status = W.HTML()
        self.view_html = W.HTML(self.viewer.iframe_html(520))

        self.point.observe(self._on_point, "value")
        for name, w in (("height", self.height), ("speed", self.speed),
                        ("confidence", self.confidence)):
            w.observe(lambda ch, name=name: self._on_slider(name, ch["new"]), "value")
        self.paint.observe(self._on_paint, "value")
        self.view.observe(self._on_view, "value")
        self.time.observe(self._on_time, "value")
        self.reset_button.on_click(self._on_button)
        self.undo_button.on_click(self._on_button)
        self.load_button.on_click(self._on_button)
        self.export_button.on_click(self._on_button)
        self.optimize_button.on_click(self._on_button)
        self.adopt_button.on_click(self._on_button)

        controls = W.VBox([
            W.HTML(f"<b>{case.name}</b>: {k} control points"),
            W.HBox([self.f1_label, self.f2_label]), self.plot,
            self.point, self.height, self.speed, self.confidence, self.paint,
            self.view, self.legend, W.HBox([self.play, self.time_label]), self.time,
            W.HBox([self.reset_button, self.undo_button, self.load_button,
                    self.export_button]), self.file,
            W.HBox([self.generations, self.optimize_button]), self.progress,
            W.HBox([self.solutions, self.adopt_button]), self.status,
        ], layout=W.Layout(width="430px"))
        self.view_html.layout = W.Layout(width="100%")
        self.widget = W.HBox([W.Box([self.view_html], layout=W.Layout(
            flex="1 1 auto", min_width="520px")), controls], layout=W.Layout(width="100%"))
        self._figure = None
        self._plot_call = None
        self._plot_time = 0.0
        self._closed = False
        self.evaluation: Evaluation | None = None
        # The update runs once now, then from the observe callbacks.
        self._sync_sliders()
        self.refresh(create=True)

    # -- what the callbacks do -----------------------------------------------------------
    @property
    def state(self) -> EditState:
        return self.history.current

    @_callback
    def _on_button(self, button) -> None:
        if button is self.reset_button:
            self.apply(self.history.reset())
        elif button is self.undo_button:
            self.apply(self.history.undo())
        elif button is self.load_button:
            self.load(self.file.value)
        elif button is self.export_button:
            self.export(self.file.value)
        elif button is self.optimize_button:
            self.optimize(self.generations.value)
        elif button is self.adopt_button:
            self.adopt(self.solutions.value)

    @_callback
    def _on_point(self, change) -> None:
        self._sync_sliders()
        if self.evaluation is not None:
            draw_path(self.viewer, self.case, self.evaluation, self.point.value - 1)

    @_callback
    def _on_slider(self, name: str, display_value: float) -> None:
        if self._syncing:
            return
        value = display_value * (1.0 if name == "confidence" else 1e-3)
        obj = self.case.objective
        new = set_control(self.state, name, self.point.value - 1, value, obj.xl, obj.xu)
        self.history.push(new, key=(name, self.point.value))
        self.refresh()

    @_callback
    def _on_paint(self, change) -> None:
        if self._syncing:
            return
        self.history.push(EditState(self.state.x, change["new"]))
        self.refresh()

    @_callback
    def _on_view(self, change) -> None:
        draw_workpiece(self.viewer, self.case, self.evaluation, change["new"])
        self._show_legend()

    @_callback
    def _on_time(self, change) -> None:
        self._draw_gun_only()

    @_locked
    def apply(self, state: EditState) -> None:
        """Make ``state`` current (an undo step unless it is the current one) and redraw."""
        self.history.push(state)
        self._sync_sliders()
        self.refresh()

    def _sync_sliders(self) -> None:
        """Move the sliders to the state without triggering edits."""
        i = self.point.value - 1
        self._syncing = True
        try:
            self.height.value = 1e3 * self.state.value("height", i)
            self.speed.value = 1e3 * self.state.value("speed", i)
            self.confidence.value = self.state.value("confidence", i)
            self.paint.value = self.state.paint
        finally:
            self._syncing = False
        self.undo_button.disabled = not self.history.can_undo

    @_locked
    def refresh(self, *, create: bool = False) -> Evaluation:
        """Evaluate the current state, update the scene first, then labels and plot."""
        ev = self.case.evaluate(self.state)
        self.evaluation = ev
        draw_scene(self.viewer, self.case, ev, self.view.value, selected=self.point.value - 1,
                   fraction=self.time.value / self.time.max, create=create)
        self.f_history.append((ev.f1, ev.f2_s))
        self.f1_label.value = f"f1 color RMSE: <b>{ev.f1:.4f}</b>"
        self.f2_label.value = f"f2 spray time: <b>{ev.f2_s:.2f} s</b>"
        self.undo_button.disabled = not self.history.can_undo
        self._show_time()
        self._show_legend()
        self._schedule_plot(now=create)
        return ev

    def _schedule_plot(self, now: bool = False) -> None:
        """Redraw the history plot once edits pause (matplotlib takes ~70 ms here, too long
        for every slider tick); at least every ``PLOT_MAX_WAIT_S`` while dragging. The
        deferred call runs on the kernel's own event loop, in this thread."""
        import asyncio
        import time
        try:
            loop = asyncio.get_running_loop()
        except RuntimeError:  # no event loop (a plain script or test): draw now
            loop = None
        if self._plot_call is not None:
            self._plot_call.cancel()
            self._plot_call = None
        if now or loop is None or time.monotonic() - self._plot_time > PLOT_MAX_WAIT_S:
            self._draw_plot()
        else:
            self._plot_call = loop.call_later(PLOT_DELAY_S, self._draw_plot)

    @_callback
    def _draw_plot(self) -> None:
        import time
        self._plot_call = None
        if not self._closed:
            self.plot.value = history_png(self.f_history, self._figure_cache())
            self._plot_time = time.monotonic()

    def _draw_gun_only(self) -> None:
        move_gun(self.viewer, self.case, self.evaluation, self.time.value / self.time.max)
        self._show_time()

    def _show_time(self) -> None:
        traj = self.evaluation.motion
        total = traj.t_s[-1] - traj.t_s[0]
        self.time_label.value = f"t = {self.time.value / self.time.max * total:.2f} / " \
                                f"{total:.2f} s"

    def _show_legend(self) -> None:
        view = self.view.value
        if view not in HEAT_MAPS:
            self.legend.value = ""
            return
        lut = heat(np.linspace(0, 1, 8), 1.0, HEAT_MAPS[view])
        stops = ",".join(f"rgb({r * 255:.0f},{g * 255:.0f},{b * 255:.0f})" for r, g, b in lut)
        hi = (f"{self.case.error_scale:.2f} (RGB distance)" if view == "error"
              else f"{self.case.thickness_scale_um:.0f} um")
        self.legend.value = (f'<div style="display:flex;gap:6px;align-items:center">0'
                             f'<div style="width:160px;height:10px;background:linear-gradient('
                             f'90deg,{stops})"></div>{hi}</div>')

    def _figure_cache(self):
        if self._figure is None:
            self._figure = _history_figure()
        return self._figure

    # -- buttons -------------------------------------------------------------------------
    def _report(self, message: str, error: bool = False) -> None:
        color = "#b00020" if error else "#1b5e20"
        self.status.value = f'<span style="color:{color}">{message}</span>'

    @_locked
    def export(self, target: str | os.PathLike) -> Path | None:
        """Export the current trajectory.csv; bad paths are reported, not raised."""
        try:
            path = export_trajectory(self.case, self.state, target)
        except InputError as e:
            self._report(str(e), error=True)
            return None
        self._report(f"exported {path}")
        return path

    @_locked
    def load(self, source: str | os.PathLike) -> EditState | None:
        """Load a trajectory.csv (an undoable step); bad files are reported, not raised."""
        try:
            state = load_trajectory(self.case, source, self.state.paint)
            self.case.objective.model.palette.code(state.paint, source=controls_path(source))
            if state.paint not in self.case.paints:
                self.case.paints.append(state.paint)
                self.paint.options = self.case.paints
        except InputError as e:
            self._report(str(e), error=True)
            return None
        self.apply(state)
        self._report(f"loaded {source}")
        return state

    @_locked
    def optimize(self, generations: int, seed: int = 0) -> None:
        """Run a few NSGA-II generations from the current trajectory; list the front by f1
        and preselect its knee (:func:`spcp.optimize.choose`)."""
        from spcp.optimize import choose
        self.progress.clear_output()
        with self.progress:
            X, F = self.optimizer(self.case, self.state.x, self.state.paint, int(generations),
                                  seed)
        order = np.argsort(F[:, 0], kind="stable")
        self.front = (X[order], F[order])
        knee = int(np.flatnonzero(order == choose(F))[0]) if len(order) else None
        self.solutions.options = [
            (f"f1 {f1:.4f}, f2 {f2:.2f} s" + (" (knee)" if i == knee else ""), i)
            for i, (f1, f2) in enumerate(self.front[1])]
        self.solutions.value = knee
        self.adopt_button.disabled = knee is None
        self._report(f"{len(order)} non-dominated solutions after {generations} generations")

    @_locked
    def adopt(self, index: int | None) -> None:
        """Adopt solution ``index`` of the last front as the current trajectory."""
        if self.front is None or index is None:
            return
        self.apply(EditState(self.front[0][int(index)], self.state.paint))

    @_locked
    def save_html(self, target: str | os.PathLike) -> Path:
        """The current scene as a standalone HTML file (for sharing; not for a cell output)."""
        return self.viewer.save_html(target)

    def close(self) -> None:
        """Close the widgets and, if the editor started it, the kernel's meshcat server."""
        self._closed = True
        if self._plot_call is not None:
            self._plot_call.cancel()
        _close_tree(self.widget)
        if self._own_viewer:
            from widgets.viewer import stop_viewer
            stop_viewer()

    def _ipython_display_(self) -> None:
        from IPython.display import display
        display(self.widget)


def _close_tree(widget) -> None:
    """Close a widget and its descendants (``Widget.close_all`` would close every widget of
    the kernel)."""
    for child in getattr(widget, "children", ()):
        _close_tree(child)
    widget.close()


def _history_figure():
    from matplotlib.figure import Figure
    fig = Figure(figsize=(4.2, 1.9), dpi=90)
    fig.subplots_adjust(left=0.17, right=0.83, bottom=0.24, top=0.87)  # fixed: layout is slow
    ax = fig.add_subplot()
    ax2 = ax.twinx()
    (l1,) = ax.plot([], [], "o-", color="tab:red", ms=3, label="f1")
    (l2,) = ax2.plot([], [], "s-", color="tab:blue", ms=3, label="f2")
    from matplotlib.ticker import MaxNLocator
    ax.xaxis.set_major_locator(MaxNLocator(integer=True))
    ax.set_xlabel("update #")
    ax.set_ylabel("f1 color RMSE (RGB)", color="tab:red")
    ax2.set_ylabel("f2 spray time (s)", color="tab:blue")
    ax.set_title("objectives while editing", fontsize=9)
    for a in (ax, ax2):
        a.tick_params(labelsize=7)
        a.yaxis.label.set_size(8)
    ax.xaxis.label.set_size(8)
    return fig, ax, ax2, l1, l2


def history_png(f_history: list[tuple[float, float]], cache=None) -> bytes:
    """A small PNG of f1 and f2 over the edits (matplotlib, Agg)."""
    import io
    fig, ax, ax2, l1, l2 = cache or _history_figure()
    f = np.asarray(f_history, dtype=float).reshape(-1, 2)
    i = np.arange(1, len(f) + 1)
    l1.set_data(i, f[:, 0])
    l2.set_data(i, f[:, 1])
    for a, col in ((ax, f[:, 0]), (ax2, f[:, 1])):
        lo, hi = (col.min(), col.max()) if len(col) else (0.0, 1.0)
        pad = 0.08 * (hi - lo) or 0.05 * abs(hi) or 0.05
        a.set_ylim(lo - pad, hi + pad)
    ax.set_xlim(0.5, max(2, len(f)) + 0.5)
    buf = io.BytesIO()
    fig.savefig(buf, format="png")
    return buf.getvalue()
