"""The editor's widgets and their arrangement: every control of the trajectory editor's panel,
laid out so that it fits from a 1280 px JupyterLab window up (what each control does is
:mod:`widgets.editor`).

The 3D view and the controls sit in a row that wraps: the view is flexible and keeps the
:data:`widgets.scene.VIEW_ASPECT` (so framing knows its shape), the controls take about
370 px and may shrink to 300; below both, the controls go under the view. No container hides
what overflows it. The controls are grouped in tabs (edit, optimize, files) under the
objectives, the view selector and undo / redo.
"""
from __future__ import annotations

from typing import Any

import numpy as np

from widgets.files import EXPORT_FORMATS
from widgets.scene import (KNOT_RGB, OFF_RGB, ON_RGB, SCALE_BAR_M, SELECTED_RGB, VIEW_ASPECT,
                           VIEWS, beside_offset_m)
from widgets.state import EditorCase

CONTROLS_WIDTH_PX = 370        # the column of controls beside the view (it may shrink to 300)
VIEW_MIN_WIDTH_PX = 360        # the 3D view; below both, the controls wrap under the view


def full(**kw):
    """A full-width layout. Every widget has a 2 px margin by default, which a 100 % width
    pushes out of its box (and an ``overflow: auto`` box then scrolls): none sideways here."""
    import ipywidgets as W

    return W.Layout(width="100%", margin=kw.pop("margin", "2px 0"), **kw)


def lines(text: str) -> str:
    """HTML text that wraps at a reading line height (an HTML widget's own line height is a
    control's, 28 px)."""
    return f'<div style="line-height:1.35;padding:2px 0">{text}</div>'


class EditorPanel:
    """The widgets of :class:`widgets.editor.TrajectoryEditor` (built by
    :meth:`_make_widgets`, arranged by :meth:`_layout`); the editor adds the behaviour."""

    viewer: Any

    def _make_widgets(self, view: str) -> None:
        """Every control of the panel (their ranges follow the case: :meth:`_show_case`)."""
        import ipywidgets as W

        desc = {"description_width": "122px"}
        def slider(**kw):
            return dict(continuous_update=True, style=desc, layout=full(), **kw)

        self.title = W.HTML(layout=full())
        self.gun_label = W.HTML(layout=full())
        self.f1_label = W.HTML(layout=full())
        self.f2_label = W.HTML(layout=full())
        self.painted_label = W.HTML(layout=full())
        self.plot = W.Image(format="png", layout=full(height="auto"))
        self.pass_select = W.Dropdown(description="pass", style=desc,
                                      layout=full())
        self.point = W.IntSlider(1, 1, 2, description="control point", **slider())
        # Integer sliders in display units (mm, mm/s, %): a browser slider reproduces an
        # integer exactly, where a float one can snap a value sent to it by a rounding error
        # and send that back as a change (measured: it then lands late, as a stale edit).
        self.height = W.IntSlider(0, step=1, description="height (mm)", **slider())
        self.speed = W.IntSlider(0, step=5, description="speed (mm/s)", **slider())
        self.confidence = W.IntSlider(0, min=0, max=100, step=5,
                                      description="on confidence (%)", **slider())
        self.paint = W.Dropdown(description="paint", style=desc, layout=full())
        self.view = W.Dropdown(options=list(VIEWS), value=view, description="show", style=desc,
                               layout=full())
        self.legend = W.HTML(layout=full())
        self.time = W.IntSlider(0, 0, 200, description="time", readout=False, **slider())
        self.play = W.Play(value=0, min=0, max=200, interval=60, description="play the pass")
        W.jslink((self.play, "value"), (self.time, "value"))
        self.time_label = W.HTML()
        self.scene_legend = W.HTML(layout=full())
        def btn():
            return dict(layout=W.Layout(width="auto", min_width="64px", margin="2px"))

        self.reset_button = W.Button(description="reset", icon="refresh", **btn())
        self.undo_button = W.Button(description="undo", icon="undo", **btn())
        self.redo_button = W.Button(description="redo", icon="repeat", **btn())
        self.reframe_button = W.Button(description="reframe", icon="expand",
                                       tooltip="frame the part, the path and its control "
                                               "points", **btn())
        def check():
            return dict(indent=False, layout=W.Layout(width="auto", margin="2px 10px 2px 2px"))

        self.follow = W.Checkbox(True, description="follow the edited point", **check())
        self.beside = W.Checkbox(True, description="target beside the part", **check())
        def wide():
            return dict(layout=full())

        self.file = W.Text(description="file", style={"description_width": "40px"}, **wide())
        self.format = W.Dropdown(options=list(EXPORT_FORMATS), description="format",
                                 style={"description_width": "50px"},
                                 layout=W.Layout(flex="1 1 150px", width="auto", margin="2px"))
        self.export_button = W.Button(description="export", icon="save", **btn())
        self.load_button = W.Button(description="load", icon="folder-open", **btn())
        self.part_file = W.Text(description="part", placeholder="capture folder or cloud file",
                                style={"description_width": "50px"}, **wide())
        self.target_file = W.Text(description="target",
                                  placeholder="cloud file (a capture: its post cloud)",
                                  style={"description_width": "50px"}, **wide())
        self.open_button = W.Button(description="open part", icon="cube", **btn())
        self.generations = W.BoundedIntText(5, min=1, max=500, description="generations",
                                            style={"description_width": "80px"},
                                            layout=W.Layout(width="150px", margin="2px"))
        self.optimize_button = W.Button(description="run NSGA-II", icon="play", **btn())
        self.solutions = W.Dropdown(options=[], description="solution",
                                    style={"description_width": "60px"},
                                    layout=W.Layout(flex="1 1 200px", width="auto",
                                                    margin="2px"))
        self.adopt_button = W.Button(description="adopt", icon="check", disabled=True, **btn())
        self.booth_button = W.Button(description="paint in the booth and score", icon="tint",
                                     layout=W.Layout(width="auto", margin="2px"))
        self.progress = W.Output(layout=full())
        self.status = W.HTML(layout=full())
        self.view_html = W.HTML(self.viewer.iframe_html(aspect=VIEW_ASPECT),
                                layout=full())

    def _layout(self):
        """The 3D view with its legend (left, flexible) and the controls (right), in a row
        that wraps: from about 700 px of output width up both sit side by side (JupyterLab
        at 1280 px gives a notebook about 850 px beside the file browser), below that the
        controls go under the view. Nothing is hidden by an overflow rule."""
        import ipywidgets as W

        def row(*children):
            return W.HBox(list(children), layout=full(flex_flow="row wrap",
                                                          align_items="center"))

        edit = W.VBox([self.pass_select, self.point, self.height, self.speed, self.confidence,
                       self.paint, row(self.play, self.time_label), self.time], layout=full())
        optimize = W.VBox([row(self.generations, self.optimize_button),
                           row(self.solutions, self.adopt_button), row(self.booth_button)],
                          layout=full())
        files = W.VBox([self.file, row(self.format, self.export_button, self.load_button),
                        W.HTML(lines("<small>open another part (a booth capture can be "
                                     "painted in the booth)</small>"), layout=full()),
                        self.part_file, self.target_file, row(self.open_button)],
                       layout=full())
        self.tabs = W.Tab([edit, optimize, files], titles=("edit", "optimize", "files"),
                          layout=full())
        controls = W.VBox([
            self.title, self.gun_label, self.f1_label, self.f2_label, self.painted_label,
            self.plot, self.view, self.legend,
            row(self.reset_button, self.undo_button, self.redo_button),
            self.tabs, self.progress, self.status,
        ], layout=W.Layout(flex=f"0 1 {CONTROLS_WIDTH_PX}px", width=f"{CONTROLS_WIDTH_PX}px",
                           min_width="300px", margin="0"))
        view = W.VBox([self.view_html,
                       row(self.reframe_button, self.follow, self.beside),
                       self.scene_legend],
                      layout=W.Layout(flex=f"1 1 {VIEW_MIN_WIDTH_PX}px",
                                      min_width="300px", width="auto", margin="0 12px 0 0"))
        panel = W.HBox([view, controls], layout=full(flex_flow="row wrap", margin="0",
                                                         align_items="flex-start"))
        panel.add_class("spcp-editor")
        return panel


def scene_legend_html(case: EditorCase, beside: bool = True) -> str:
    """What the 3D view's colors and the scale bar mean (HTML, under the view)."""
    def swatch(rgb, label: str, round_: bool = False) -> str:
        css = "rgb({:.0f},{:.0f},{:.0f})".format(*(255 * np.asarray(rgb)))
        shape = "border-radius:50%;width:10px;height:10px" if round_ else "width:18px;height:4px"
        return (f'<span style="display:inline-flex;align-items:center;gap:4px;'
                f'margin-right:12px"><span style="display:inline-block;background:{css};'
                f'{shape}"></span>{label}</span>')
    where = "below" if beside_offset_m(case)[1] > 0 else "to the right of"
    copy = f"; {where} it, the target" if beside else ""
    return ('<div style="font-size:12px;line-height:1.8">'
            + swatch(ON_RGB, "path, gun on") + swatch(OFF_RGB, "path, gun off")
            + swatch(KNOT_RGB, "control point", True)
            + swatch(SELECTED_RGB, "control point being edited", True)
            + swatch((0.1, 0.1, 0.1), f"scale bar {SCALE_BAR_M * 1e3:.0f} mm")
            + f"<br>the part as the view colors it{copy}; seen from the camera's side; "
              "drag to orbit, scroll to zoom</div>")


def close_tree(widget) -> None:
    """Close a widget and its descendants (``Widget.close_all`` would close every widget of
    the kernel)."""
    for child in getattr(widget, "children", ()):
        close_tree(child)
    widget.close()
