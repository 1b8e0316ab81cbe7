"""The editor's state and its evaluation: what the trajectory editor edits, headless.

* :class:`EditState` (the decision vector of Eq. 26 over every paint pass,
  ``x = [H_1..H_K, v_1..v_K, conf_1..conf_K]`` per pass, concatenated, and each pass's paint),
  :func:`set_control` and :class:`History` (undo, redo, reset);
* :class:`EditorCase` evaluates a state with the optimizer's own
  :class:`spcp.planning.objective.ColorObjective` (f1 = color RMSE to the target, f2 = the
  whole path's time, Eq. 26; several passes are sprayed in order, each one's predicted color the next one's
  base) into an :class:`Evaluation`; :meth:`EditorCase.from_model` sets one up from a model
  folder with the model's own gun (``gun.json``, :func:`spcp.models.gun.resolve_gun`, with an
  optional ``gun`` override; never a default gun) and keeps the recipe
  (:class:`CaseRecipe`) that opens another part the same way;
* :func:`run_nsga2`, a short NSGA-II run from a state; :func:`gun_text`, a gun in words.

Files (trajectory.csv, parts) are :mod:`widgets.files`; painting in the booth is
:mod:`widgets.painting`. No ipywidgets or meshcat here: :mod:`widgets.scene` draws an
evaluation and :mod:`widgets.editor` is the panel.
"""
from __future__ import annotations

import dataclasses
import os
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Callable, Sequence

import numpy as np

from spcp._plumbing.errors import InputError
from spcp.ingest.clouds import Cloud
from spcp.models.gun import GUN_FILE, resolve_gun
from spcp.models.registry import load_model
from spcp.physics.guns import Gun
from spcp.physics.spacing import point_spacing_m
from spcp.physics.trajectory import Trajectory
from spcp.planning.case import OptimizationCase, Part, PathOptions, make_case
from spcp.planning.objective import Bounds, ColorObjective, rms_color_error
from spcp.planning.plan import PlanOptions, plan_on
from spcp.planning.raster import ControlPath
from spcp.planning.spec import FilmSpec

FIELDS = ("height", "speed", "confidence")


# --------------------------------------------------------------------------------------------
# State
# --------------------------------------------------------------------------------------------
@dataclass(frozen=True)
class EditState:
    """What the editor edits: one decision vector over every pass, and each pass's paint.

    Attributes:
        x: (n_var,) float: per pass, heights (m), speeds (m/s), confidences (0..1) of its K
            control points, the passes concatenated in spraying order.
        paints: one paint name per pass (a single name is one pass).
    """

    x: np.ndarray
    paints: tuple[str, ...]

    def __post_init__(self) -> None:
        x = np.array(self.x, dtype=np.float64).reshape(-1)
        x.setflags(write=False)
        object.__setattr__(self, "x", x)
        paints = (self.paints,) if isinstance(self.paints, str) else tuple(self.paints)
        if not paints:
            raise InputError("paints", "no paint given")
        object.__setattr__(self, "paints", paints)

    def same(self, other: "EditState") -> bool:
        return self.paints == other.paints and np.array_equal(self.x, other.x)

    def value(self, field_name: str, index: int, *, start: int = 0,
              n_control: int | None = None) -> float:
        """One control value (SI units): ``field_name`` in :data:`FIELDS`, ``index`` 0..K-1 of
        the pass whose block starts at ``start`` with ``n_control`` points (default: the whole
        vector is one pass)."""
        k = len(self.x) // 3 if n_control is None else int(n_control)
        return float(self.x[start + FIELDS.index(field_name) * k + int(index)])

    def with_paint(self, pass_index: int, paint: str) -> "EditState":
        """The same trajectory with pass ``pass_index`` sprayed in ``paint``."""
        paints = list(self.paints)
        paints[int(pass_index)] = paint
        return EditState(self.x, tuple(paints))


def set_control(state: EditState, field_name: str, index: int, value: float,
                xl: np.ndarray, xu: np.ndarray, *, start: int = 0,
                n_control: int | None = None) -> EditState:
    """A new state with one control value changed, clipped into the box [xl, xu] of Eq. 26.

    Args:
        state: the current state.
        field_name: "height" (m), "speed" (m/s) or "confidence" (0..1).
        index: control point of the pass, 0..K-1.
        value: the new value, SI units.
        xl, xu: (n_var,) bounds.
        start, n_control: where the edited pass's block starts in ``x`` and its K (default:
            ``x`` is one pass).
    """
    k = len(state.x) // 3 if n_control is None else int(n_control)
    if field_name not in FIELDS:
        raise ValueError(f"field must be one of {FIELDS}, got {field_name!r}")
    if not 0 <= int(index) < k:
        raise ValueError(f"control point {index} outside 0..{k - 1}")
    j = start + FIELDS.index(field_name) * k + int(index)
    x = state.x.copy()
    x[j] = float(np.clip(value, xl[j], xu[j]))
    return EditState(x, state.paints)


class History:
    """Undo / redo history of edit states.

    Consecutive pushes with the same ``key`` (e.g. one slider being dragged) merge into one undo
    step; a new step drops what could be redone; :meth:`reset` goes back to the initial state as
    a new, undoable step.
    """

    def __init__(self, initial: EditState):
        self.initial = initial
        self._states = [initial]
        self._redo: list[EditState] = []
        self._last_key: object = None

    @property
    def current(self) -> EditState:
        return self._states[-1]

    @property
    def can_undo(self) -> bool:
        return len(self._states) > 1

    @property
    def can_redo(self) -> bool:
        return bool(self._redo)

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
        self._redo.clear()
        self._last_key = key
        return state

    def undo(self) -> EditState:
        """Drop the current state (it can be redone); returns the one before (the initial one
        stays)."""
        if self.can_undo:
            self._redo.append(self._states.pop())
        self._last_key = None
        return self.current

    def redo(self) -> EditState:
        """Bring back the state the last undo dropped (no-op when there is none)."""
        if self._redo:
            self._states.append(self._redo.pop())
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
        layers_um: (L, N) float32 simulated film thickness of each pass, um (Eq. 6).
        colors: (N, 3) float32 predicted color in [0, 1] after every pass.
        f1: color RMSE to the target (Eq. 26).
        f2_s: the whole path's time of all passes, gun-off moves included, s (Eq. 26).
        motions: per pass, the nozzle's timed poses along its raster, as a
            :class:`spcp.physics.trajectory.Trajectory` with the gun on throughout (a valid
            trajectory needs the gun on somewhere; the real gun states are ``ons``).
        ons: per pass, (M,) bool gun state from anchor i to i + 1.
    """

    state: EditState
    layers_um: np.ndarray
    colors: np.ndarray
    f1: float
    f2_s: float
    motions: tuple[Trajectory, ...]
    ons: tuple[np.ndarray, ...]

    @property
    def thickness_um(self) -> np.ndarray:
        """(N,) the total film of all passes, um."""
        return self.layers_um[0] if len(self.layers_um) == 1 else self.layers_um.sum(axis=0)

    def gun_ever_on(self, pass_index: int | None = None) -> bool:
        """Whether the gun opens at all (in pass ``pass_index``, or in any pass)."""
        ons = self.ons if pass_index is None else (self.ons[int(pass_index)],)
        return any(bool(on[:-1].any()) for on in ons)


@dataclass(frozen=True)
class CaseRecipe:
    """How :meth:`EditorCase.from_model` built a case, so that another part opens the same way
    (:meth:`EditorCase.with_part`).

    Attributes:
        model_dir: the model folder.
        gun: the gun override (None: the model's ``gun.json``).
        bounds, path: Eq. 26's box and the initial path's layout.
        start: the optional ``start(path, x)`` of each pass's initial decision vector.
        max_points: parts with more points are thinned to this many (evenly, deterministic).
        specs: the film-thickness specs (:class:`spcp.planning.spec.FilmSpec`).
    """

    model_dir: Path
    gun: str | None = None
    bounds: Bounds | None = None
    path: PathOptions | None = None
    start: Callable[[ControlPath, np.ndarray], np.ndarray] | None = None
    max_points: int = 20000
    specs: tuple[FilmSpec, ...] = ()


@dataclass
class EditorCase:
    """A workpiece, a trained model, a target and one control path per pass, ready to edit.

    Args:
        objective: the optimizer's :class:`spcp.planning.objective.ColorObjective` (it holds
            the points, normals, base and target colors, the passes' paths and guns, the
            bounds).
        x0: (n_var,) the initial decision vector (e.g. the slicing raster's), every pass.
        paint_options: paints offered by the selector (empty: the objective's paints).
        faces: optional (F, 3) triangles over the points: the workpiece is drawn as a mesh.
        name: shown in the panel's title.
        point_size_m: size of the drawn points when there are no faces, m (0: 1.5 times
            the cloud's point spacing, :func:`spcp.physics.spacing.point_spacing_m`).
        gun_source: where the gun came from, in words (shown in the panel).
        target_distance_m: (N,) distance of each point to its matched target point, m.
        painter: what paints a trajectory in the booth and scores it
            (:mod:`widgets.painting`); None when the part does not come from the booth.
        recipe: how to open another part the same way (set by :meth:`from_model`).

    An editor for a trained model is made with :meth:`from_model`, which takes the gun from
    the model folder (the gun the model's thickness was simulated with); constructing one from
    an objective uses that objective's guns as they are.
    """

    objective: ColorObjective
    x0: np.ndarray
    paint_options: list[str] = field(default_factory=list)
    faces: np.ndarray | None = None
    name: str = "workpiece"
    point_size_m: float = 0.0
    gun_source: str = ""
    target_distance_m: np.ndarray | None = None
    painter: Any = None
    recipe: CaseRecipe | None = None
    _by_paints: dict = field(default_factory=dict, repr=False)

    @classmethod
    def from_model(cls, model_dir: str | os.PathLike, part: Part, target: Cloud,
                   paints: str | Sequence[str], *, gun: str | None = None,
                   start: Callable[[ControlPath, np.ndarray], np.ndarray] | None = None,
                   paint_options: Sequence[str] | None = None, faces: np.ndarray | None = None,
                   name: str = "workpiece", point_size_m: float = 0.0,
                   bounds: Bounds | None = None, path: PathOptions | None = None,
                   painter: Any = None, max_points: int = 20000,
                   show_progress: bool = True, specs: Sequence[FilmSpec] = ()
                   ) -> "EditorCase":
        """The editor's case for a model folder, sprayed with the model's own gun.

        The gun is :func:`spcp.models.gun.resolve_gun` of the folder: its ``gun.json`` (the gun
        the model's dataset simulated its captures with), or ``gun`` when given (a gun JSON,
        a capture folder, one of the model's capture ids or ``consensus``). The problem is
        :func:`spcp.planning.case.make_case`'s, one pass per paint over the same raster.

        Args:
            model_dir: trained model folder (``model.json``, ``gun.json``).
            part: the workpiece (points, normals, base colors).
            target: the target sample (a colored cloud on the part).
            paints: the sprayed paint, or one paint per pass in spraying order.
            gun: optional override of the model's gun.
            start: optional ``start(path, x)`` of the control path and a pass's initial
                raster decision vector (3K,), giving that pass's starting one (default: the
                initial raster itself); ``path.split`` / ``path.pack`` read and build it.
            paint_options, faces, name, point_size_m, painter: as for :class:`EditorCase`.
            bounds, path, show_progress: as for :func:`spcp.planning.case.make_case`.
            specs: film-thickness specs (:class:`spcp.planning.spec.FilmSpec`): the
                objective's constraints and the panel's ``spec`` view (in spec / too thin /
                too thick).
            max_points: kept in the recipe for parts opened later (this part is used as is).

        Raises:
            InputError: the folder has no ``gun.json`` and no ``gun`` is given, its captures
                used different guns, a bad override, or a bad model folder.
        """
        paints = [paints] if isinstance(paints, str) else list(paints)
        the_gun = resolve_gun(model_dir, gun)  # before the (slow) tables: refuse early
        model = load_model(model_dir)
        problem = make_case(model, part, target, paints, the_gun, bounds=bounds, path=path,
                            show_progress=show_progress, specs=tuple(specs))
        obj = problem.objective
        blocks = obj.split(problem.x_initial)
        x0 = np.concatenate([b[0] if start is None else start(p.path, b[0].copy())
                             for p, b in zip(obj.passes, blocks)])
        recipe = CaseRecipe(Path(model_dir), gun, bounds, path, start, int(max_points),
                            tuple(specs))
        return cls(obj, x0, paint_options=list(paint_options or []), faces=faces, name=name,
                   point_size_m=point_size_m, gun_source=gun_source_text(model_dir, gun),
                   target_distance_m=problem.target_distance_m, painter=painter,
                   recipe=recipe)

    def with_part(self, part: Part, target: Cloud, paints: Sequence[str], *, name: str,
                  painter: Any = None, show_progress: bool = True) -> "EditorCase":
        """Another part (and target) edited the same way: this case's model, gun, bounds,
        path layout and paint options (:class:`CaseRecipe`).

        Raises:
            InputError: this case was not made by :meth:`from_model` (no recipe), or what
                :meth:`from_model` raises.
        """
        r = self.recipe
        if r is None:
            raise InputError("recipe", "this editor case was built from an objective; "
                                       "build it with EditorCase.from_model to open parts")
        options = list(dict.fromkeys([*self.paint_options, *paints]))
        return EditorCase.from_model(r.model_dir, part, target, list(paints), gun=r.gun,
                                     start=r.start, paint_options=options, name=name,
                                     bounds=r.bounds, path=r.path, painter=painter,
                                     max_points=r.max_points, show_progress=show_progress,
                                     specs=r.specs)

    def __post_init__(self) -> None:
        obj = self.objective
        self.x0 = np.clip(np.asarray(self.x0, dtype=np.float64).reshape(-1), obj.xl, obj.xu)
        if self.x0.shape != (obj.n_var,):
            raise InputError("x0", f"expected {obj.n_var} values, got {self.x0.shape}")
        self.paints0 = tuple(p.paint for p in obj.passes)
        self.paint_options = list(dict.fromkeys([*self.paints0, *(self.paint_options or [])]))
        for p in self.paint_options:
            obj.model.palette.code(p, source="paint")  # unknown paint: InputError up front
        self._by_paints = {self.paints0: obj}
        sizes = [p.path.n_var for p in obj.passes]
        self.offsets = np.concatenate([[0], np.cumsum(sizes)]).astype(int)
        if not self.point_size_m:
            self.point_size_m = 1.5 * point_spacing_m(obj.points_m)
        ev = self.evaluate(self.initial_state())
        # Fixed heat-map scales (from the starting trajectory) so edits compare by eye.
        err = np.linalg.norm(ev.colors - obj.target_rgb, axis=1)
        self.error_scale = max(0.05, float(np.percentile(err, 99)))
        self.thickness_scale_um = max(1.0, 1.5 * float(np.percentile(ev.thickness_um, 99)))

    # -- the passes ------------------------------------------------------------------------
    @property
    def n_passes(self) -> int:
        return len(self.objective.passes)

    def path(self, pass_index: int = 0) -> ControlPath:
        """The :class:`spcp.planning.raster.ControlPath` of a pass."""
        return self.objective.passes[int(pass_index)].path

    def gun(self, pass_index: int = 0) -> Gun:
        return self.objective.passes[int(pass_index)].gun

    def n_control(self, pass_index: int = 0) -> int:
        return self.path(pass_index).n_control

    def block(self, pass_index: int) -> dict[str, int]:
        """``start`` and ``n_control`` of a pass's block in the decision vector (the keyword
        arguments of :func:`set_control` and :meth:`EditState.value`)."""
        j = int(pass_index)
        return {"start": int(self.offsets[j]), "n_control": self.n_control(j)}

    def pass_x(self, x: np.ndarray, pass_index: int) -> np.ndarray:
        """(3K,) the decision vector of one pass."""
        j = int(pass_index)
        return np.asarray(x)[self.offsets[j]:self.offsets[j + 1]]

    def initial_state(self) -> EditState:
        return EditState(self.x0, self.paints0)

    def for_paints(self, paints: Sequence[str]) -> ColorObjective:
        """The objective with each pass in another paint: same points, paths and deposition
        tables, its own color table (built on first use, with a progress bar)."""
        key = tuple(paints)
        if key not in self._by_paints:
            self._by_paints[key] = self.objective.with_paints(list(key))
        return self._by_paints[key]

    def evaluate(self, state: EditState) -> Evaluation:
        """Simulate a state: thickness, predicted color, f1, f2 and each pass's motion."""
        obj = self.for_paints(state.paints)
        thickness, colors, time_s = obj.simulate(state.x[None])
        f1 = float(rms_color_error(colors[0], obj.target_rgb))
        motions, ons = [], []
        for p, xb in zip(obj.passes, obj.split(state.x)):
            H, v, on = p.path.at_anchors(xb)
            motions.append(p.path.raster.trajectory(H[0], v[0], True))
            ons.append(on[0])
        return Evaluation(state, thickness[:, 0], colors[0], f1, float(time_s[0]),
                          tuple(motions), tuple(ons))

    def trajectories(self, state: EditState) -> list[Trajectory | None]:
        """Each pass's timed trajectory with its real gun states (None: the gun never opens)."""
        out: list[Trajectory | None] = []
        for j in range(self.n_passes):
            xb = self.pass_x(state.x, j)
            _, _, on = self.path(j).at_anchors(xb[None])
            out.append(self.path(j).trajectory(xb) if on[0, :-1].any() else None)
        return out

    def knot_positions(self, x: np.ndarray, pass_index: int = 0) -> np.ndarray:
        """(K, 3) nozzle positions of a pass's control points, metres."""
        path = self.path(pass_index)
        r = path.raster
        kn = path.knots_m
        anchor = np.stack([np.interp(kn, r.s_m, r.anchor_m[:, i]) for i in range(3)], 1)
        normal = np.stack([np.interp(kn, r.s_m, r.normal[:, i]) for i in range(3)], 1)
        normal /= np.linalg.norm(normal, axis=1, keepdims=True)
        xb = self.pass_x(x, pass_index)
        return anchor + xb[: path.n_control, None] * normal


# --------------------------------------------------------------------------------------------
# Words for the panel
# --------------------------------------------------------------------------------------------
def gun_source_text(model_dir: str | os.PathLike, gun: str | None) -> str:
    """Where a model's gun comes from, in words (no command-line flags)."""
    model_dir = Path(model_dir)
    if gun is None:
        return f"the model's own gun ({model_dir.name}/{GUN_FILE})"
    if gun == "consensus":
        return f"the median gun of the model's captures ({model_dir.name}/{GUN_FILE})"
    if not Path(gun).exists():
        return f"the model's calibrated gun of capture {gun} ({model_dir.name}/{GUN_FILE})"
    return f"the gun file {gun}"


_GUN_KINDS = {"BetaGun": "beta cone", "EllipticBetaGun": "elliptical beta cone",
              "GaussianGun": "Gaussian cone"}


def gun_text(gun: Gun) -> str:
    """A gun in words, rounded with units: ``beta cone, 180 µm/s, radius 20.0 mm at 120 mm,
    beta 2.00``."""
    parts = [_GUN_KINDS.get(type(gun).__name__, type(gun).__name__)]
    values = {f.name: getattr(gun, f.name) for f in dataclasses.fields(gun)}  # type: ignore
    for name, v in values.items():
        if name == "height_m":
            continue
        if isinstance(v, tuple):  # a measured radial profile's knots (empty: none)
            if v:
                parts.append(f"measured radial profile ({len(v)} knots)")
            continue
        if name.endswith("_um_s"):
            parts.append(f"{v:.0f} µm/s")
        elif name.endswith("_m"):
            label = name[:-2].replace("_", " ")
            parts.append(f"{label} {1e3 * v:.1f} mm")
        elif name.endswith("_deg"):
            parts.append(f"{name[:-4]} {v:.1f}°")
        else:
            parts.append(f"{name} {v:.2f}")
    if "height_m" in values:
        parts.append(f"at {1e3 * values['height_m']:.0f} mm")
    return ", ".join(parts)


# --------------------------------------------------------------------------------------------
# A short NSGA-II run
# --------------------------------------------------------------------------------------------
def run_nsga2(case: EditorCase, x: np.ndarray, paints: Sequence[str], generations: int,
              seed: int = 0) -> tuple[np.ndarray, np.ndarray]:
    """A few NSGA-II generations of Eq. 26 from ``x`` over every pass
    (:func:`spcp.planning.plan.plan_on`, NSGA-II alone, population 40).

    Returns:
        X (S, n_var) and F (S, 2) of the final non-dominated front.
    """
    obj = case.for_paints(paints)
    dist = case.target_distance_m if case.target_distance_m is not None \
        else np.zeros(len(obj.points_m))
    found = plan_on(OptimizationCase(obj, np.asarray(x, dtype=np.float64), dist),
                    PlanOptions(strategy="nsga", n_gen=int(generations), pop_size=40,
                                seed=int(seed), show_progress=True))
    return found.result.X, found.result.F
