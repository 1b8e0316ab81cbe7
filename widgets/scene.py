"""The editor's scene: an :class:`widgets.state.Evaluation` sent to a
:class:`widgets.viewer.Viewer`.

:func:`draw_scene` draws everything (:func:`draw_workpiece`, :func:`draw_target_beside`,
:func:`draw_path`, :func:`draw_gun`); :func:`move_gun` only moves the spray cone (a time
scrub); :func:`frame_view` aims the camera so that the part (and what else is asked) is in
view. The workpiece is colored by one of :data:`VIEWS` (name -> :class:`View`; another view
is one more entry), ``spec`` (in spec / too thin / too thick) offered for a case with a
film-thickness spec (:func:`views_for`). Plain functions over a viewer, so tests run
them against a recording window.
"""
from __future__ import annotations

import html
from dataclasses import dataclass
from typing import Callable

import numpy as np

from spcp.physics.trajectory import slerp
from spcp.planning.spec import CLASS_COLORS, CLASS_NAMES, class_colors
from widgets.state import EditorCase, Evaluation
from widgets.viewer import pose_matrix

ON_RGB = (1.0, 0.45, 0.0)       # gun-on spans of the path
OFF_RGB = (0.55, 0.55, 0.6)     # gun-off spans
KNOT_RGB = (0.1, 0.3, 0.9)      # control points
SELECTED_RGB = (0.0, 0.85, 0.3)  # the control point the sliders edit
SCALE_RGB = (0.1, 0.1, 0.1)     # the scale bar
POINT_SCALE = 2.0               # workpiece points drawn this many times _point_size_m: the
                                # cloud then reads as a closed surface, its paint visible
SCALE_BAR_M = 0.02              # its length
#: Where the editor's camera looks from (meshcat world, z up; -y is the capturing camera's
#: side): nearly square to the painted face, a little from the right and above, so the path
#: between camera and part separates from it.
VIEW_DIR = (0.15, -1.0, 0.35)
#: the 3D view's width / height (the panel keeps its frame at this ratio, so framing knows it)
VIEW_ASPECT = 4.0 / 3.0
#: the camera's vertical field of view, deg: narrow, so that the nozzle path between the camera
#: and the part is not blown up by perspective
VIEW_FOV_DEG = 30.0
#: the target copy sits this many part extents away from the part (beside it, not touching)
BESIDE_GAP = 1.15
#: the spray cone's opacity (it is shown only while the time slider is off the start)
CONE_OPACITY = 0.15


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


def heat_legend(cmap: str, high: str) -> str:
    """HTML of a heat-map legend: 0, the colormap's gradient, ``high``."""
    lut = heat(np.linspace(0, 1, 8), 1.0, cmap)
    stops = ",".join(f"rgb({r * 255:.0f},{g * 255:.0f},{b * 255:.0f})" for r, g, b in lut)
    return (f'<div style="display:flex;gap:6px;align-items:center;flex-wrap:wrap">0'
            f'<div style="width:140px;height:10px;background:linear-gradient('
            f'90deg,{stops})"></div>{high}</div>')


@dataclass(frozen=True)
class View:
    """One way to color the workpiece.

    Attributes:
        colors: ``colors(case, evaluation)`` -> (N, 3) float32 in [0, 1].
        legend: ``legend(case)`` -> HTML shown under the view selector ("" for none).
    """

    colors: Callable[[EditorCase, Evaluation], np.ndarray]
    legend: Callable[[EditorCase], str] = lambda case: ""
    offered: Callable[[EditorCase], bool] = lambda case: True


def views_for(case: EditorCase) -> list[str]:
    """The views the panel offers for a case (the ``spec`` view only with a spec)."""
    return [k for k, v in VIEWS.items() if v.offered(case)]


def _error(case: EditorCase, ev: Evaluation) -> np.ndarray:
    return heat(np.linalg.norm(ev.colors - case.objective.target_rgb, axis=1), case.error_scale,
                "magma")


def _thickness(case: EditorCase, ev: Evaluation) -> np.ndarray:
    return heat(ev.thickness_um, case.thickness_scale_um, "viridis")


def _spec(case: EditorCase, ev: Evaluation) -> np.ndarray:
    obj = case.for_paints(ev.state.paints)
    return class_colors(obj.spec_classes(ev.state.x)).astype(np.float32)


def spec_legend(case: EditorCase) -> str:
    """HTML legend of the spec view: each class's swatch, and the specs' bands."""
    items = "".join(
        f'<span style="display:inline-flex;align-items:center;gap:4px">'
        f'<span style="width:12px;height:12px;background:rgb('
        f'{",".join(f"{255 * c:.0f}" for c in CLASS_COLORS[k])})"></span>{name}</span>'
        for k, name in enumerate(CLASS_NAMES))
    bands = "; ".join(f"{html.escape(str(sp.name))} {sp.min_um:g}-{sp.max_um:g} µm"
                      for sp in case.objective.specs)
    return (f'<div style="display:flex;gap:10px;flex-wrap:wrap">{items}</div>'
            f'<div>predicted dry film against the spec: {bands}</div>')


#: name -> :class:`View`, in the order the panel lists them
VIEWS: dict[str, View] = {
    "predicted": View(lambda case, ev: ev.colors),
    "base": View(lambda case, ev: case.objective.base_rgb.astype(np.float32)),
    "target": View(lambda case, ev: case.objective.target_rgb.astype(np.float32)),
    "error": View(_error, lambda case: heat_legend(
        "magma", f"{case.error_scale:.2f} RGB distance to the target")),
    "thickness": View(_thickness, lambda case: heat_legend(
        "viridis", f"{case.thickness_scale_um:.0f} µm film, all passes")),
    "spec": View(_spec, spec_legend, lambda case: bool(case.objective.specs)),
}
#: the view of the last booth painting (offered once there is one)
PAINTED = "painted"


def view_colors(case: EditorCase, ev: Evaluation, view: str,
                painted_rgb: np.ndarray | None = None) -> np.ndarray:
    """(N, 3) float32 colors of the workpiece for one of :data:`VIEWS` (or :data:`PAINTED`,
    with ``painted_rgb``)."""
    if view == PAINTED and painted_rgb is not None:
        return np.asarray(painted_rgb, dtype=np.float32)
    if view not in VIEWS:
        raise ValueError(f"view must be one of {list(VIEWS)}, got {view!r}")
    return VIEWS[view].colors(case, ev)


def draw_workpiece(viewer, case: EditorCase, ev: Evaluation, view: str,
                   painted_rgb: np.ndarray | None = None) -> None:
    """The workpiece colored for ``view``: a mesh when the case has faces, else points."""
    _draw_cloud(viewer, case, "workpiece", case.objective.points_m,
                view_colors(case, ev, view, painted_rgb))


def _draw_cloud(viewer, case: EditorCase, node: str, points_m: np.ndarray,
                colors: np.ndarray) -> None:
    if case.faces is not None:
        viewer.mesh(node, points_m, case.faces, colors)
    else:
        viewer.points(node, points_m, colors, size_m=POINT_SCALE * case.point_size_m)


def beside_offset_m(case: EditorCase) -> np.ndarray:
    """(3,) where the target copy sits relative to the part, camera frame: below it (camera
    y points down) for a part wider than tall, else to its right."""
    ext = np.ptp(case.objective.points_m, axis=0)
    off = np.zeros(3)
    axis = 1 if ext[0] >= ext[1] else 0
    off[axis] = BESIDE_GAP * max(float(ext[axis]), 1e-3)
    return off


def draw_target_beside(viewer, case: EditorCase, show: bool) -> None:
    """A copy of the part colored by the target, beside it (:func:`beside_offset_m`)."""
    if show:
        _draw_cloud(viewer, case, "target_beside", case.objective.points_m + beside_offset_m(case),
                    case.objective.target_rgb.astype(np.float32))
    else:
        viewer.delete("target_beside")


def draw_path(viewer, case: EditorCase, ev: Evaluation, pass_index: int = 0,
              selected: int | None = None) -> None:
    """The nozzle path of one pass (gun-on spans highlighted) and its control points."""
    seg_on = ev.ons[pass_index][:-1]
    colors = np.where(seg_on[:, None], np.asarray(ON_RGB, np.float32),
                      np.asarray(OFF_RGB, np.float32))
    viewer.polyline("path", ev.motions[pass_index].position_m, colors)
    knots = case.knot_positions(ev.state.x, pass_index)
    kc = np.tile(np.asarray(KNOT_RGB, np.float32), (len(knots), 1))
    if selected is not None:
        kc[int(selected)] = SELECTED_RGB
    viewer.points("control_points", knots, kc,
                  size_m=0.08 * float(case.gun(pass_index).radius_m) + 0.003)


def gun_pose(traj, t_s: float) -> np.ndarray:
    """(4, 4) nozzle pose at time ``t_s`` (clamped to the pass), position and slerped axis."""
    t = float(np.clip(t_s, traj.t_s[0], traj.t_s[-1]))
    i = int(np.clip(np.searchsorted(traj.t_s, t, side="right") - 1, 0, len(traj) - 2))
    u = (t - traj.t_s[i]) / (traj.t_s[i + 1] - traj.t_s[i])
    p = (1 - u) * traj.position_m[i] + u * traj.position_m[i + 1]
    q = slerp(traj.quat_wxyz[i:i + 1], traj.quat_wxyz[i + 1:i + 2], np.array([u]))[0]
    return pose_matrix(p, q)


def move_gun(viewer, case: EditorCase, ev: Evaluation, fraction: float,
             pass_index: int = 0) -> None:
    """Put the spray cone at ``fraction`` (0..1) of the pass's duration (a time scrub); at 0
    it is hidden, so that it does not cover the part's end where the pass starts."""
    traj = ev.motions[pass_index]
    h = _height_at(case, traj, pass_index)
    f = float(np.clip(fraction, 0.0, 1.0))
    t = traj.t_s[0] + f * (traj.t_s[-1] - traj.t_s[0])
    s = float(np.interp(t, traj.t_s, h))
    viewer.transform("gun", gun_pose(traj, t) @ np.diag([s, s, s, 1.0]))
    viewer.visible("gun", f > 0.0)


def draw_gun(viewer, case: EditorCase, ev: Evaluation, fraction: float, *,
             pass_index: int = 0, create: bool = False, max_frames: int = 150) -> None:
    """The spray cone at ``fraction`` (0..1) of the pass, and the pass as a meshcat animation.

    Args:
        create: (re)create the cone geometry first (once per scene, or when the pass changes).
    """
    traj = ev.motions[pass_index]
    gun = case.gun(pass_index)
    if create:
        # Unit length; the pose's scale stretches it to the current nozzle height.
        viewer.cone("gun", length_m=1.0, radius_m=gun.tan_half_angle, opacity=CONE_OPACITY)
    move_gun(viewer, case, ev, fraction, pass_index)
    h = _height_at(case, traj, pass_index)
    idx = np.unique(np.linspace(0, len(traj) - 1, min(len(traj), max_frames)).astype(int))
    viewer.animate("gun", traj.t_s[idx], traj.position_m[idx], traj.quat_wxyz[idx], h[idx])


def _height_at(case: EditorCase, traj, pass_index: int = 0) -> np.ndarray:
    """(M,) nozzle height above the raster anchors, m."""
    r = case.path(pass_index).raster
    return np.einsum("ij,ij->i", traj.position_m - r.anchor_m, r.normal)


def draw_scale_bar(viewer, case: EditorCase) -> None:
    """A :data:`SCALE_BAR_M` bar along camera x just above the workpiece (camera y is down;
    the target copy sits below or to the right), at its mean depth."""
    pts = case.objective.points_m
    y = pts[:, 1].min() - 0.1 * np.ptp(pts[:, 1]) - 0.003
    x0 = pts[:, 0].min()
    z = float(np.median(pts[:, 2]))
    ends = np.array([[x0, y, z], [x0 + SCALE_BAR_M, y, z]])
    ticks = np.array([[[x, y - 0.002, z], [x, y + 0.002, z]] for x in ends[:, 0]])
    starts = np.vstack([ends[:1], ticks[:, 0]])
    stops = np.vstack([ends[1:], ticks[:, 1]])
    viewer.segments("scale_bar", starts, stops, np.tile(np.asarray(SCALE_RGB, np.float32), (3, 1)))


def frame_points(case: EditorCase, ev: Evaluation | None = None, *, beside: bool = False,
                 pass_index: int | None = None, knot: int | None = None) -> np.ndarray:
    """(P, 3) what a framing keeps in view: the part, the target copy when ``beside``, and with
    ``ev`` the nozzle path and control points of pass ``pass_index`` (all of them: ``knot`` =
    None) or just control point ``knot`` of it."""
    pts = case.objective.points_m
    out = [pts]
    if beside:
        out.append(pts + beside_offset_m(case))
    if ev is not None and pass_index is not None:
        knots = case.knot_positions(ev.state.x, pass_index)
        if knot is None:
            out += [ev.motions[pass_index].position_m, knots]
        else:
            out.append(knots[int(knot)][None])
    return np.vstack(out)


def frame_view(viewer, points_m: np.ndarray, aspect: float = VIEW_ASPECT) -> None:
    """Aim the camera from the capturing camera's side (:data:`VIEW_DIR`, a
    :data:`VIEW_FOV_DEG` field of view) so that every point is in view in a frame of this
    aspect (width / height), with a margin."""
    viewer.frame(points_m, view_dir=VIEW_DIR, fov_deg=VIEW_FOV_DEG, aspect=aspect)


def draw_scene(viewer, case: EditorCase, ev: Evaluation, view: str, *, pass_index: int = 0,
               selected: int | None = None, fraction: float = 0.0, beside: bool = True,
               painted_rgb: np.ndarray | None = None, create: bool = False) -> None:
    """Everything: workpiece, target copy, path, control points, gun. ``create`` also frames
    the camera on the part (and the copy), sets a neutral background and draws the scale
    bar."""
    if create:
        frame_view(viewer, frame_points(case, beside=beside))
        viewer.background()
        draw_scale_bar(viewer, case)
        draw_target_beside(viewer, case, beside)
    draw_workpiece(viewer, case, ev, view, painted_rgb)
    draw_path(viewer, case, ev, pass_index, selected)
    draw_gun(viewer, case, ev, fraction, pass_index=pass_index, create=create)
