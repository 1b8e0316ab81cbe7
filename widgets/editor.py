"""The trajectory editor: sliders over Eq. 26's control points, a live meshcat view, f1 / f2.

The editor is three layers, the lower two plain functions that tests call directly:

* :mod:`widgets.state`: :class:`~widgets.state.EditState` (the decision vector
  ``x = [H_1..H_K, v_1..v_K, conf_1..conf_K]`` and the paint), ``set_control``, ``History``
  (undo, reset), the trajectory.csv files, and :class:`~widgets.state.EditorCase`, which
  evaluates a state with the optimizer's own :class:`spcp.planning.objective.ColorObjective`
  (f1 = color RMSE to the target, f2 = spray time, Eq. 26);
* :mod:`widgets.scene`: ``draw_scene`` / ``move_gun`` send an evaluation to a
  :class:`widgets.viewer.Viewer`;
* here, :class:`TrajectoryEditor`, the ipywidgets panel, which only wires widgets to those
  functions: it runs its update once on creation and then from ``observe`` callbacks, so a test
  that sets ``editor.height.value`` walks the same path as a person dragging the slider.
"""
from __future__ import annotations

import functools
import html
import os
import threading
import traceback
from pathlib import Path
from typing import Any

import numpy as np

from spcp._plumbing.errors import InputError
from spcp.planning.objective import rms_color_error
from spcp.planning.optimize import choose
from widgets import viewer as viewer_mod
from widgets.scene import (HEAT_MAPS, KNOT_RGB, OFF_RGB, ON_RGB, SCALE_BAR_M, SELECTED_RGB, VIEWS,
                           draw_path, draw_scene, draw_workpiece, heat, move_gun)
from widgets.state import (EditorCase, EditState, Evaluation, History, controls_path,
                           export_trajectory, load_trajectory, run_nsga2, set_control)
from widgets.viewer import stop_viewer

VIEW_HEIGHT_PX = 520           # the meshcat view
CONTROLS_WIDTH_PX = 440        # the column of controls beside it
PLOT_DELAY_S = 0.3               # redraw the history plot once edits pause this long
PLOT_MAX_WAIT_S = 1.5            # ... or at least this often while a slider is dragged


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
        self._figure = None
        self._plot_call: Any = None  # an asyncio.TimerHandle while a redraw is pending
        self._plot_time = 0.0
        self._closed = False
        self.evaluation: Evaluation | None = None
        obj = case.objective
        # f1's scale: the color error of the unpainted part against the target
        self.f1_unpainted = float(rms_color_error(obj.base_rgb, obj.target_rgb))
        self._make_widgets(view, Path(workdir))
        self._wire()
        self.widget = self._layout()
        # The update runs once now, then from the observe callbacks.
        self._sync_sliders()
        self.refresh(create=True)

    def _make_widgets(self, view: str, workdir: Path) -> None:
        """Every control of the panel, at the case's bounds."""
        import ipywidgets as W

        obj = self.case.objective
        (h_lo, h_hi), (v_lo, v_hi) = obj.bounds.height_m, obj.bounds.speed_m_s
        slider = dict(continuous_update=True, style={"description_width": "105px"},
                      layout=W.Layout(width="100%"))
        self.point = W.IntSlider(1, 1, self.case.n_control, description="control point",
                                 **slider)
        self.height = W.FloatSlider(1e3 * h_lo, min=1e3 * h_lo, max=1e3 * h_hi, step=1.0,
                                    description="height (mm)", **slider)
        self.speed = W.FloatSlider(1e3 * v_lo, min=1e3 * v_lo, max=1e3 * v_hi, step=5.0,
                                   description="speed (mm/s)", **slider)
        self.confidence = W.FloatSlider(0.0, min=0.0, max=1.0, step=0.05,
                                        description="on confidence", **slider)
        short = dict(style={"description_width": "105px"}, layout=W.Layout(width="100%"))
        self.paint = W.Dropdown(options=self.case.paints, value=self.case.paint0,
                                description="paint", **short)
        self.view = W.Dropdown(options=list(VIEWS), value=view, description="show", **short)
        self.time = W.IntSlider(0, 0, 200, description="time", readout=False, **slider)
        self.play = W.Play(value=0, min=0, max=200, interval=60, description="play the pass")
        W.jslink((self.play, "value"), (self.time, "value"))
        self.f1_label = W.HTML()
        self.f2_label = W.HTML()
        self.time_label = W.HTML()
        self.legend = W.HTML()
        self.scene_legend = W.HTML(scene_legend_html(self.case))
        self.plot = W.Image(format="png", layout=W.Layout(width="100%"))
        btn = dict(layout=W.Layout(width="auto", min_width="70px"))
        self.reset_button = W.Button(description="reset", icon="refresh", **btn)
        self.undo_button = W.Button(description="undo", icon="undo", **btn)
        self.file = W.Text(str(workdir / "trajectory.csv"), description="file",
                           style={"description_width": "40px"}, layout=W.Layout(width="100%"))
        self.load_button = W.Button(description="load", icon="folder-open", **btn)
        self.export_button = W.Button(description="export", icon="save", **btn)
        self.generations = W.BoundedIntText(5, min=1, max=500, description="generations",
                                            style={"description_width": "80px"},
                                            layout=W.Layout(width="150px"))
        self.optimize_button = W.Button(description="run NSGA-II", icon="play", **btn)
        self.progress = W.Output(layout=W.Layout(width="100%", overflow="hidden"))
        self.solutions = W.Dropdown(options=[], description="solution",
                                    style={"description_width": "60px"},
                                    layout=W.Layout(flex="1 1 auto", width="auto"))
        self.adopt_button = W.Button(description="adopt", icon="check", disabled=True, **btn)
        self.status = W.HTML(layout=W.Layout(width="100%"))
        self.view_html = W.HTML(self.viewer.iframe_html(VIEW_HEIGHT_PX),
                                layout=W.Layout(width="100%"))

    def _wire(self) -> None:
        """Connect the widgets to the callbacks."""
        self.point.observe(self._on_point, "value")
        for name, w in (("height", self.height), ("speed", self.speed),
                        ("confidence", self.confidence)):
            w.observe(lambda ch, name=name: self._on_slider(name, ch["new"]), "value")
        self.paint.observe(self._on_paint, "value")
        self.view.observe(self._on_view, "value")
        self.time.observe(self._on_time, "value")
        for b in (self.reset_button, self.undo_button, self.load_button, self.export_button,
                  self.optimize_button, self.adopt_button):
            b.on_click(self._on_button)

    def _layout(self):
        """The panel: the 3D view with its legend (left, flexible), the controls (right,
        fixed width); about 1,000 px wide in all, so it fits a 1,500 px JupyterLab window
        beside the file browser without scrolling sideways."""
        import ipywidgets as W

        row = dict(layout=W.Layout(width="100%", flex_flow="row wrap", align_items="center"))
        controls = W.VBox([
            W.HTML(f"<b>{self.case.name}</b>: {self.case.n_control} control points"
                   + (f"; gun from <code>{html.escape(self.case.gun_source)}</code>"
                      if self.case.gun_source else "")),
            self.f1_label, self.f2_label, self.plot,
            self.point, self.height, self.speed, self.confidence, self.paint,
            self.view, self.legend, W.HBox([self.play, self.time_label], **row), self.time,
            W.HBox([self.reset_button, self.undo_button, self.load_button,
                    self.export_button], **row), self.file,
            W.HBox([self.generations, self.optimize_button], **row), self.progress,
            W.HBox([self.solutions, self.adopt_button], **row), self.status,
        ], layout=W.Layout(width=f"{CONTROLS_WIDTH_PX}px", min_width=f"{CONTROLS_WIDTH_PX}px",
                           overflow="hidden"))
        view = W.VBox([self.view_html, self.scene_legend], layout=W.Layout(
            flex="1 1 auto", min_width="420px", width="auto"))
        return W.HBox([view, controls], layout=W.Layout(width="100%", overflow="hidden"))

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
        self.progress.clear_output()
        with self.progress:  # a new paint tabulates its colors: the bar shows in the panel
            self.refresh()

    @_callback
    def _on_view(self, change) -> None:
        assert self.evaluation is not None  # evaluated on creation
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
        self.f1_label.value = (
            f"f1 color RMSE to the target: <b>{ev.f1:.4f}</b> <small>(RGB in 0..1, Eq. 26; "
            f"0 = the target, unpainted part {self.f1_unpainted:.4f})</small>")
        self.f2_label.value = (f"f2 spray time (gun on): <b>{ev.f2_s:.2f} s</b>")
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
        assert self.evaluation is not None  # evaluated on creation
        move_gun(self.viewer, self.case, self.evaluation, self.time.value / self.time.max)
        self._show_time()

    def _show_time(self) -> None:
        assert self.evaluation is not None  # evaluated on creation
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
              else f"{self.case.thickness_scale_um:.0f} µm")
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
        self.status.value = (f'<div style="color:{color};overflow-wrap:anywhere;'
                             f'line-height:1.3">{message}</div>')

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
        and preselect the color-first choice (:func:`spcp.planning.optimize.choose`)."""
        self.progress.clear_output()
        with self.progress:
            X, F = self.optimizer(self.case, self.state.x, self.state.paint, int(generations),
                                  seed)
        order = np.argsort(F[:, 0], kind="stable")
        self.front = (X[order], F[order])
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
            stop_viewer()

    def _ipython_display_(self) -> None:
        from IPython.display import display
        display(self.widget)


def scene_legend_html(case: EditorCase) -> str:
    """What the 3D view's colors and the scale bar mean (HTML, under the view)."""
    def swatch(rgb, label: str, round_: bool = False) -> str:
        css = "rgb({:.0f},{:.0f},{:.0f})".format(*(255 * np.asarray(rgb)))
        shape = "border-radius:50%;width:10px;height:10px" if round_ else "width:18px;height:4px"
        return (f'<span style="display:inline-flex;align-items:center;gap:4px;'
                f'margin-right:12px"><span style="display:inline-block;background:{css};'
                f'{shape}"></span>{label}</span>')
    return ('<div style="font-size:12px;line-height:1.8">'
            + swatch(ON_RGB, "path, gun on") + swatch(OFF_RGB, "path, gun off")
            + swatch(KNOT_RGB, "control point", True)
            + swatch(SELECTED_RGB, "control point being edited", True)
            + swatch((0.1, 0.1, 0.1), f"scale bar {SCALE_BAR_M * 1e3:.0f} mm")
            + "<br>seen from the camera's side; drag to orbit, scroll to zoom</div>")


def _close_tree(widget) -> None:
    """Close a widget and its descendants (``Widget.close_all`` would close every widget of
    the kernel)."""
    for child in getattr(widget, "children", ()):
        _close_tree(child)
    widget.close()


def _history_figure():
    from matplotlib.figure import Figure
    fig = Figure(figsize=(4.6, 2.1), dpi=90)
    fig.subplots_adjust(left=0.17, right=0.83, bottom=0.22, top=0.86)  # fixed: layout is slow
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
        a.ticklabel_format(axis="y", useOffset=False)  # plain values, no "1e-8+7.3788e-1"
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
