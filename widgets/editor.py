"""The trajectory editor: sliders over Eq. 26's control points, a live meshcat view, f1 / f2.

The editor is layers, the lower ones plain functions that tests call directly:

* :mod:`widgets.state`: :class:`~widgets.state.EditState` (the decision vector over every
  paint pass and each pass's paint), ``set_control``, ``History`` (undo, redo, reset) and
  :class:`~widgets.state.EditorCase`, which evaluates a state with the optimizer's own
  :class:`spcp.planning.objective.ColorObjective` (f1 = color RMSE to the target, f2 = spray
  time, Eq. 26); :mod:`widgets.files` (trajectories out and in, parts in) and
  :mod:`widgets.painting` (paint in the booth and score);
* :mod:`widgets.scene`: ``draw_scene`` / ``move_gun`` / ``frame_view`` send an evaluation to a
  :class:`widgets.viewer.Viewer`;
* here, :class:`TrajectoryEditor`, the ipywidgets panel, which only wires widgets to those
  functions: it runs its update once on creation and then from ``observe`` callbacks, so a test
  that sets ``editor.height.value`` walks the same path as a person dragging the slider.

Nothing the panel shows goes stale: a paint switch clears the NSGA-II solutions (they were
found for the old paints), a message about a file or a booth painting goes once the trajectory
changes, and an export never replaces an existing file (it picks the next free name).
"""
from __future__ import annotations

import functools
import html
import os
import threading
import time
import traceback
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

from spcp._plumbing.errors import InputError
from spcp.planning.objective import rms_color_error
from spcp.planning.optimize import choose
from widgets import viewer as viewer_mod
from widgets.files import EXPORT_FORMATS, export_trajectory, free_target, load_part, \
    load_trajectory
from widgets.panel import EditorPanel, close_tree, lines, scene_legend_html
from widgets.plots import history_figure, history_png
from widgets.scene import (PAINTED, VIEWS, draw_gun, draw_path, draw_scene, draw_target_beside,
                           draw_workpiece, frame_points, frame_view, move_gun, views_for)
from widgets.state import EditorCase, EditState, Evaluation, History, gun_text, run_nsga2, \
    set_control
from widgets.viewer import stop_viewer

if TYPE_CHECKING:
    from widgets.painting import Painting

PLOT_DELAY_S = 0.3             # redraw the history plot once edits pause this long
PLOT_MAX_WAIT_S = 1.5          # ... or at least this often while a slider is dragged
#: display units of the sliders per SI unit: mm, mm/s, % (integers on the sliders)
SCALES = {"height": 1e3, "speed": 1e3, "confidence": 100.0}
DEFAULT_EXPORT = "edited_trajectory.csv"   # not a name a notebook cell writes
#: follow reframes when the edited point is this share of the half frame from its edge
#: (a framing leaves 0.08: the point then sits well inside again)
FOLLOW_MARGIN = 0.04


def on_grid(value: float, lo: int, hi: int, step: int) -> int:
    """``value`` rounded to an integer slider's grid ``lo + k * step`` within ``[lo, hi]``."""
    k = round((float(value) - lo) / step)
    return int(min(max(lo + k * step, lo), hi))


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


class TrajectoryEditor(EditorPanel):
    """The ipywidgets editor over an :class:`EditorCase`, with a live meshcat view.

    Display it as the last expression of a cell (``editor`` or ``editor.widget``).

    Args:
        case: what to edit.
        viewer: a :class:`widgets.viewer.Viewer`; default the kernel's live one
            (:func:`widgets.viewer.get_viewer`), which :meth:`close` then stops.
        workdir: default folder for exports, loads and booth paintings.
        optimizer: ``run(case, x, paints, generations, seed) -> (X (S, n_var), F (S, 2))``
            for the "run NSGA-II" button; default :func:`widgets.state.run_nsga2`.
        view: the first coloring of the part (a key of :data:`widgets.scene.VIEWS`).
    """

    def __init__(self, case: EditorCase, *, viewer=None, workdir: str | os.PathLike = ".",
                 optimizer=None, view: str = "predicted"):
        self.case = case
        self.workdir = Path(workdir)
        self._lock = threading.RLock()
        self.last_error: str | None = None
        self._own_viewer = viewer is None
        self.viewer = viewer_mod.get_viewer() if viewer is None else viewer
        self.history = History(case.initial_state())
        self.f_history: list[tuple[float, float]] = []
        self.optimizer = optimizer or run_nsga2
        #: the last NSGA-II front: X (S, n_var), F (S, 2) and the paints it was found for
        self.front: tuple[np.ndarray, np.ndarray, tuple[str, ...]] | None = None
        self.painting: "Painting | None" = None
        self._status_state: EditState | None = None
        self._syncing = False
        self._shown: dict[str, int] = {}   # what each slider shows (display units)
        self._figure = None
        self._plot_call: Any = None  # an asyncio.TimerHandle while a redraw is pending
        self._plot_time = 0.0
        self._closed = False
        self.evaluation: Evaluation | None = None
        self._make_widgets(view)
        self._wire()
        self.widget = self._layout()
        self._show_case()
        # The update runs once now, then from the observe callbacks.
        self._sync_sliders()
        self.refresh(create=True)

    def _wire(self) -> None:
        """Connect the widgets to the callbacks."""
        self.pass_select.observe(self._on_pass, "value")
        self.point.observe(self._on_point, "value")
        for name, w in (("height", self.height), ("speed", self.speed),
                        ("confidence", self.confidence)):
            w.observe(lambda ch, name=name: self._on_slider(name, ch["new"]), "value")
        self.paint.observe(self._on_paint, "value")
        self.view.observe(self._on_view, "value")
        self.time.observe(self._on_time, "value")
        self.beside.observe(self._on_beside, "value")
        for b in (self.reset_button, self.undo_button, self.redo_button, self.reframe_button,
                  self.load_button, self.export_button, self.open_button,
                  self.optimize_button, self.adopt_button, self.booth_button):
            b.on_click(self._on_button)

    def _show_case(self) -> None:
        """Ranges, options and words that follow the case (on creation and on a new part)."""
        case = self.case
        obj = case.objective
        (h_lo, h_hi), (v_lo, v_hi) = obj.bounds.height_m, obj.bounds.speed_m_s
        self._syncing = True
        try:
            for w, lo, hi in ((self.height, h_lo, h_hi), (self.speed, v_lo, v_hi)):
                scale = SCALES["height"]  # mm and mm/s alike
                lo_i, hi_i = int(np.ceil(scale * lo - 1e-6)), int(np.floor(scale * hi + 1e-6))
                w.max = max(hi_i, w.min)
                w.min = lo_i
                w.max = hi_i
            self.pass_select.options = [(self._pass_label(j, p), j)
                                        for j, p in enumerate(case.paints0)]
            self.pass_select.value = 0
            self.pass_select.layout.display = None if case.n_passes > 1 else "none"
            self.point.max = case.n_control(0)
            self.paint.options = case.paint_options
            views = views_for(case)  # "spec" only for a case with a film-thickness spec
            if list(self.view.options) != views:
                keep = self.view.value if self.view.value in views else views[0]
                self.view.options = views
                self.view.value = keep
        finally:
            self._syncing = False
        passes = (f"{case.n_passes} paint passes, " if case.n_passes > 1 else "")
        self.title.value = lines(f"<b>{html.escape(case.name)}</b>: {passes}"
                            f"{case.n_control(0)} control points"
                            + (" per pass" if case.n_passes > 1 else ""))
        gun = f"gun: {gun_text(case.gun(0))}"
        if case.gun_source:
            gun += f"; {html.escape(case.gun_source)}"
        self.gun_label.value = lines(f"<small>{gun}</small>")
        self.booth_button.layout.display = None if case.painter is not None else "none"
        # f1's scale: the color error of the unpainted part against the target
        self.f1_unpainted = float(rms_color_error(obj.base_rgb, obj.target_rgb))
        self.scene_legend.value = scene_legend_html(case, self.beside.value)
        if not self.file.value or Path(self.file.value).parent != self.workdir:
            self.file.value = str(self.workdir / DEFAULT_EXPORT)
        self.file.value = str(free_target(case, case.initial_state(), self.file.value))

    @staticmethod
    def _pass_label(j: int, paint: str) -> str:
        return f"{j + 1}: {paint}"

    # -- what the callbacks do -----------------------------------------------------------
    @property
    def state(self) -> EditState:
        return self.history.current

    @property
    def pass_index(self) -> int:
        return int(self.pass_select.value or 0)

    @_callback
    def _on_button(self, button) -> None:
        if button is self.reset_button:
            self.apply(self.history.reset())
        elif button is self.undo_button:
            self.apply(self.history.undo())
        elif button is self.redo_button:
            self.apply(self.history.redo())
        elif button is self.reframe_button:
            self.reframe()
        elif button is self.load_button:
            self.load(self.file.value)
        elif button is self.export_button:
            self.export(self.file.value)
        elif button is self.open_button:
            self.open_part(self.part_file.value, self.target_file.value or None)
        elif button is self.optimize_button:
            self.optimize(self.generations.value)
        elif button is self.adopt_button:
            self.adopt(self.solutions.value)
        elif button is self.booth_button:
            self.paint_in_booth()

    @_callback
    def _on_pass(self, change) -> None:
        if self._syncing:
            return
        self.point.value = min(self.point.value, self.case.n_control(self.pass_index))
        self._sync_sliders()
        self.time.value = 0
        assert self.evaluation is not None  # evaluated on creation
        draw_path(self.viewer, self.case, self.evaluation, self.pass_index,
                  self.point.value - 1)
        self._draw_gun(create=True)

    @_callback
    def _on_point(self, change) -> None:
        self._sync_sliders()
        if self.evaluation is not None:
            draw_path(self.viewer, self.case, self.evaluation, self.pass_index,
                      self.point.value - 1)
            self._follow()

    @_callback
    def _on_slider(self, name: str, display_value: int) -> None:
        if self._syncing:
            return
        if display_value == self._shown.get(name):
            return  # what the slider shows already (an off-grid value, snapped): not an edit
        self._shown[name] = display_value
        value = display_value / SCALES[name]
        obj = self.case.objective
        new = set_control(self.state, name, self.point.value - 1, value, obj.xl, obj.xu,
                          **self.case.block(self.pass_index))
        self.history.push(new, key=(name, self.pass_index, self.point.value))
        self.refresh()
        self._follow()

    @_callback
    def _on_paint(self, change) -> None:
        if self._syncing or change["new"] is None:
            return
        self.history.push(self.state.with_paint(self.pass_index, change["new"]))
        self._sync_sliders()
        self._step(self.refresh)  # a new paint tabulates its colors: the bar shows in the panel

    @_callback
    def _on_view(self, change) -> None:
        assert self.evaluation is not None  # evaluated on creation
        draw_workpiece(self.viewer, self.case, self.evaluation, change["new"],
                       self._painted_rgb())
        self._show_legend()

    @_callback
    def _on_time(self, change) -> None:
        assert self.evaluation is not None
        move_gun(self.viewer, self.case, self.evaluation, self.time.value / self.time.max,
                 self.pass_index)
        self._show_time()

    @_callback
    def _on_beside(self, change) -> None:
        draw_target_beside(self.viewer, self.case, bool(change["new"]))
        frame_view(self.viewer, frame_points(self.case, beside=self.beside.value))
        self.scene_legend.value = scene_legend_html(self.case, self.beside.value)

    @_locked
    def apply(self, state: EditState) -> None:
        """Make ``state`` current (an undo step unless it is the current one) and redraw."""
        self.history.push(state)
        self._sync_sliders()
        self._step(self.refresh)

    def _step(self, fn, *args, **kwargs):
        """Run a possibly long step with its progress bars in the panel, removed when done."""
        self.progress.clear_output()
        try:
            with self.progress:
                return fn(*args, **kwargs)
        finally:
            self.progress.clear_output()

    def _sync_sliders(self) -> None:
        """Move the sliders to the state without triggering edits."""
        i, j = self.point.value - 1, self.pass_index
        blk = self.case.block(j)
        self._syncing = True
        try:
            self.point.max = blk["n_control"]
            # on the sliders' step grid, where the browser keeps a value as it is (off the
            # grid it would snap it and send the snapped value back as an edit)
            # on the sliders' integer grid: the state keeps its exact values
            for name, w in (("height", self.height), ("speed", self.speed),
                            ("confidence", self.confidence)):
                w.value = self._shown[name] = on_grid(
                    SCALES[name] * self.state.value(name, i, **blk), w.min, w.max, w.step)
            if self.state.paints[j] not in self.paint.options:
                self.paint.options = list(self.paint.options) + [self.state.paints[j]]
            self.paint.value = self.state.paints[j]
            self.pass_select.options = [(self._pass_label(k, p), k)
                                        for k, p in enumerate(self.state.paints)]
            self.pass_select.value = j
        finally:
            self._syncing = False
        self.undo_button.disabled = not self.history.can_undo
        self.redo_button.disabled = not self.history.can_redo

    @_locked
    def refresh(self, *, create: bool = False) -> Evaluation:
        """Evaluate the current state, update the scene first, then labels and plot; drop
        what the new state makes stale (solutions of other paints, messages and a booth
        painting of an earlier trajectory)."""
        ev = self.case.evaluate(self.state)
        self.evaluation = ev
        if self.front is not None and self.front[2] != self.state.paints:
            self._clear_front()
        if self.painting is not None and not self.painting.state.same(self.state):
            self._clear_painting()
        if self._status_state is not None and not self._status_state.same(self.state):
            self.status.value = ""
            self._status_state = None
        draw_scene(self.viewer, self.case, ev, self.view.value, pass_index=self.pass_index,
                   selected=self.point.value - 1, fraction=self.time.value / self.time.max,
                   beside=self.beside.value, painted_rgb=self._painted_rgb(), create=create)
        self.f_history.append((ev.f1, ev.f2_s))
        self.f1_label.value = lines(
            f"f1 color RMSE to the target: <b>{ev.f1:.4f}</b> <small>(RGB in 0..1, Eq. 26; "
            f"0 = the target, unpainted part {self.f1_unpainted:.4f})</small>")
        self.f2_label.value = lines(f"f2 spray time (gun on): <b>{ev.f2_s:.2f} s</b>")
        self.undo_button.disabled = not self.history.can_undo
        self.redo_button.disabled = not self.history.can_redo
        self._show_time()
        self._show_legend()
        self._schedule_plot(now=create)
        return ev

    def _follow(self) -> None:
        """Keep the edited control point in view: reframe when it comes within
        :data:`FOLLOW_MARGIN` of the frame's edge (a marker on the edge is half cut)."""
        if not self.follow.value or self.evaluation is None:
            return
        knot = self.case.knot_positions(self.state.x, self.pass_index)[self.point.value - 1]
        if not self.viewer.in_view(knot, margin=FOLLOW_MARGIN):
            frame_view(self.viewer, frame_points(self.case, self.evaluation,
                                                 beside=self.beside.value,
                                                 pass_index=self.pass_index,
                                                 knot=self.point.value - 1))

    @_locked
    def reframe(self) -> None:
        """Frame the part (and the target copy), the pass's path and its control points."""
        assert self.evaluation is not None
        frame_view(self.viewer, frame_points(self.case, self.evaluation,
                                             beside=self.beside.value,
                                             pass_index=self.pass_index))

    def _schedule_plot(self, now: bool = False) -> None:
        """Redraw the history plot once edits pause (matplotlib takes ~70 ms here, too long
        for every slider tick); at least every ``PLOT_MAX_WAIT_S`` while dragging. The
        deferred call runs on the kernel's own event loop, in this thread."""
        import asyncio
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
        self._plot_call = None
        if not self._closed:
            if self._figure is None:
                self._figure = history_figure()
            self.plot.value = history_png(self.f_history, self._figure)
            self._plot_time = time.monotonic()

    def _draw_gun(self, create: bool = False) -> None:
        assert self.evaluation is not None
        draw_gun(self.viewer, self.case, self.evaluation, self.time.value / self.time.max,
                 pass_index=self.pass_index, create=create)
        self._show_time()

    def _show_time(self) -> None:
        assert self.evaluation is not None  # evaluated on creation
        traj = self.evaluation.motions[self.pass_index]
        total = traj.t_s[-1] - traj.t_s[0]
        self.time_label.value = f"t = {self.time.value / self.time.max * total:.2f} / " \
                                f"{total:.2f} s"

    def _show_legend(self) -> None:
        view = self.view.value
        self.legend.value = VIEWS[view].legend(self.case) if view in VIEWS else \
            "<small>the last booth painting, as the sensor measured it</small>"

    def _painted_rgb(self) -> np.ndarray | None:
        return None if self.painting is None else self.painting.colors

    # -- stale state -----------------------------------------------------------------------
    def _clear_front(self) -> None:
        self.front = None
        self.solutions.options = []
        self.adopt_button.disabled = True

    def _clear_painting(self) -> None:
        self.painting = None
        self.painted_label.value = ""
        if self.view.value == PAINTED:
            self.view.value = "predicted"
        self.view.options = views_for(self.case)

    def _report(self, message: str, error: bool = False) -> None:
        """A message in the status line; it goes once the trajectory changes."""
        color = "#b00020" if error else "#1b5e20"
        self.status.value = (f'<div style="color:{color};overflow-wrap:anywhere;'
                             f'line-height:1.3">{html.escape(message)}</div>')
        self._status_state = self.state

    # -- buttons -------------------------------------------------------------------------
    @_locked
    def export(self, target: str | os.PathLike | None = None, *, overwrite: bool = False,
               format_name: str | None = None) -> Path | None:
        """Export the current trajectory (the file box's name by default) in the format
        chosen; an existing file is never replaced unless ``overwrite`` (the next free name
        is used and said). Bad paths are reported, not raised. Returns the first file."""
        fmt = format_name or self.format.value
        asked = Path(target if target is not None else self.file.value)
        if target is None and fmt in EXPORT_FORMATS:  # the file box follows the format
            asked = asked.with_suffix(EXPORT_FORMATS[fmt].suffix)
        try:
            path = asked if overwrite else free_target(self.case, self.state, asked, fmt)
            written = export_trajectory(self.case, self.state, path, format_name=fmt,
                                        overwrite=overwrite)
        except InputError as e:
            self._report(str(e), error=True)
            return None
        more = f" (+ {', '.join(p.name for p in written[1:])})" if len(written) > 1 else ""
        kept = f"; {asked.name} exists and was kept" if path != asked else ""
        self._report(f"exported {written[0]}{more}{kept}")
        self.file.value = str(path)
        return written[0]

    @_locked
    def load(self, source: str | os.PathLike) -> EditState | None:
        """Load a trajectory.csv (an undoable step); bad files are reported, not raised."""
        try:
            state = load_trajectory(self.case, source, self.state.paints)
            for p in state.paints:
                self.case.objective.model.palette.code(p, source=str(source))
        except InputError as e:
            self._report(str(e), error=True)
            return None
        self.apply(state)
        self._report(f"loaded {source}")
        return state

    @_locked
    def open_part(self, source: str | os.PathLike, target: str | os.PathLike | None = None
                  ) -> EditorCase | None:
        """Edit another part: a capture folder (its pre cloud; the target defaults to its
        post cloud) or a cloud file with a target cloud, with this case's model, gun, bounds
        and path layout. A booth capture can then be painted in the booth. Bad files are
        reported, not raised."""
        try:
            files = load_part(source, target, max_points=self.case.recipe.max_points
                              if self.case.recipe is not None else 20000)
            painter = None
            from widgets.painting import (  # deferred: colour-science (spcp.booth), seconds
                CapturePainter, is_booth_capture)
            if files.capture is not None and is_booth_capture(files.capture):
                painter = CapturePainter(files.capture.path, self.workdir / "booth-paintings")
            paints = [files.paint] * self.case.n_passes if files.paint and \
                self.case.n_passes == 1 else list(self.state.paints)
            case = self._step(self.case.with_part, files.part, files.target, paints,
                              name=files.name, painter=painter)
        except InputError as e:
            self._report(str(e), error=True)
            return None
        self.set_case(case)
        self._report(f"opened {files.name}: {len(files.part)} points"
                     + ("; it can be painted in the booth" if painter is not None else ""))
        return case

    @_locked
    def set_case(self, case: EditorCase) -> None:
        """Edit another case from its initial state (history, solutions and painting go)."""
        self.case = case
        self.history = History(case.initial_state())
        self.f_history = []
        self._clear_front()
        self._clear_painting()
        self.time.value = 0
        self.point.value = 1
        self._show_case()
        self._sync_sliders()
        self.refresh(create=True)

    @_locked
    def optimize(self, generations: int, seed: int = 0) -> None:
        """Run a few NSGA-II generations from the current trajectory (every pass); list the
        front by f1 and preselect the color-first choice
        (:func:`spcp.planning.optimize.choose`)."""
        paints = self.state.paints
        X, F = self._step(self.optimizer, self.case, self.state.x, paints, int(generations),
                          seed)
        order = np.argsort(F[:, 0], kind="stable")
        self.front = (X[order], F[order], paints)
        chosen = int(np.flatnonzero(order == choose(F))[0]) if len(order) else None
        self.solutions.options = [
            (f"f1 {f1:.4f}, f2 {f2:.2f} s" + (" (chosen)" if i == chosen else ""), i)
            for i, (f1, f2) in enumerate(self.front[1])]
        self.solutions.value = chosen
        self.adopt_button.disabled = chosen is None
        self._report(f"{len(order)} non-dominated solutions after {generations} generations")

    @_locked
    def adopt(self, index: int | None) -> None:
        """Adopt solution ``index`` of the last front as the current trajectory."""
        if self.front is None or index is None:
            return
        X, _, paints = self.front
        if paints != self.state.paints:  # cleared on a paint switch; never adopt across one
            self._clear_front()
            return
        self.apply(EditState(X[int(index)], paints))

    @_locked
    def paint_in_booth(self) -> "Painting | None":
        """Spray the current trajectory in the booth (a booth part only) and score it; the
        painting is shown as the "painted" view until the trajectory changes."""
        if self.case.painter is None:
            self._report("this part does not come from the booth; nothing can paint it",
                         error=True)
            return None
        assert self.evaluation is not None
        try:
            painting = self._step(self.case.painter.paint, self.case, self.state,
                                  self.evaluation.f1)
        except InputError as e:
            self._report(str(e), error=True)
            return None
        self.painting = painting
        self.painted_label.value = lines(f"<small>{html.escape(painting.summary())}</small>")
        self.view.options = views_for(self.case) + [PAINTED]
        self.view.value = PAINTED
        self._report(painting.summary())
        return painting

    @_locked
    def save_html(self, target: str | os.PathLike) -> Path:
        """The current scene as a standalone HTML file (for sharing; not for a cell output)."""
        return self.viewer.save_html(target)

    def close(self) -> None:
        """Close the widgets and, if the editor started it, the kernel's meshcat server."""
        self._closed = True
        if self._plot_call is not None:
            self._plot_call.cancel()
        close_tree(self.widget)
        if self._own_viewer:
            stop_viewer()

    def _ipython_display_(self) -> None:
        from IPython.display import display
        display(self.widget)
