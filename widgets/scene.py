"""The editor's scene: an :class:`widgets.state.Evaluation` sent to a
:class:`widgets.viewer.Viewer`.

:func:`draw_scene` draws everything (:func:`draw_workpiece`, :func:`draw_path`,
:func:`draw_gun`); :func:`move_gun` only moves the spray cone (a time scrub);
:func:`view_colors` colors the workpiece for one of :data:`VIEWS`. Plain functions over a
viewer, so tests run them against a recording window.
"""
from __future__ import annotations

import numpy as np

from spcp.physics.trajectory import slerp
from widgets.state import EditorCase, Evaluation
from widgets.viewer import pose_matrix

VIEWS = ("predicted", "base", "target", "error", "thickness")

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
        viewer.points("workpiece", pts, colors, size_m=POINT_SCALE * case.point_size_m)


def draw_path(viewer, case: EditorCase, ev: Evaluation, selected: int | None = None) -> None:
    """The nozzle path (gun-on spans highlighted) and its control points."""
    seg_on = ev.on[:-1]
    colors = np.where(seg_on[:, None], np.asarray(ON_RGB, np.float32),
                      np.asarray(OFF_RGB, np.float32))
    viewer.polyline("path", ev.motion.position_m, colors)
    knots = case.knot_positions(ev.state.x)
    kc = np.tile(np.asarray(KNOT_RGB, np.float32), (len(knots), 1))
    if selected is not None:
        kc[int(selected)] = SELECTED_RGB
    viewer.points("control_points", knots, kc, size_m=0.08 * float(case.gun.radius_m) + 0.003)


def gun_pose(traj, t_s: float) -> np.ndarray:
    """(4, 4) nozzle pose at time ``t_s`` (clamped to the pass), position and slerped axis."""
    t = float(np.clip(t_s, traj.t_s[0], traj.t_s[-1]))
    i = int(np.clip(np.searchsorted(traj.t_s, t, side="right") - 1, 0, len(traj) - 2))
    u = (t - traj.t_s[i]) / (traj.t_s[i + 1] - traj.t_s[i])
    p = (1 - u) * traj.position_m[i] + u * traj.position_m[i + 1]
    q = slerp(traj.quat_wxyz[i:i + 1], traj.quat_wxyz[i + 1:i + 2], np.array([u]))[0]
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
        viewer.cone("gun", length_m=1.0, radius_m=gun.tan_half_angle, opacity=0.2)
    move_gun(viewer, case, ev, fraction)
    h = _height_at(case, traj)
    idx = np.unique(np.linspace(0, len(traj) - 1, min(len(traj), max_frames)).astype(int))
    viewer.animate("gun", traj.t_s[idx], traj.position_m[idx], traj.quat_wxyz[idx], h[idx])


def _height_at(case: EditorCase, traj) -> np.ndarray:
    """(M,) nozzle height above the raster anchors, m."""
    r = case.path.raster
    return np.einsum("ij,ij->i", traj.position_m - r.anchor_m, r.normal)


def draw_scale_bar(viewer, case: EditorCase) -> None:
    """A :data:`SCALE_BAR_M` bar along camera x just below the workpiece (camera y is down),
    at its mean depth."""
    pts = case.objective.points_m
    y = pts[:, 1].max() + 0.1 * np.ptp(pts[:, 1]) + 0.003
    x0 = pts[:, 0].min()
    z = float(np.median(pts[:, 2]))
    ends = np.array([[x0, y, z], [x0 + SCALE_BAR_M, y, z]])
    ticks = np.array([[[x, y - 0.002, z], [x, y + 0.002, z]] for x in ends[:, 0]])
    starts = np.vstack([ends[:1], ticks[:, 0]])
    stops = np.vstack([ends[1:], ticks[:, 1]])
    viewer.segments("scale_bar", starts, stops, np.tile(np.asarray(SCALE_RGB, np.float32), (3, 1)))


def frame_on_workpiece(viewer, case: EditorCase) -> None:
    """Aim the camera at the workpiece from the capturing camera's side (:data:`VIEW_DIR`)
    with a 30 deg field of view, from where the part fills about two thirds of the view's
    width; the path may run out of it."""
    viewer.frame(case.objective.points_m, view_dir=VIEW_DIR, distance_factor=2.3, fov_deg=30.0)


def draw_scene(viewer, case: EditorCase, ev: Evaluation, view: str, *,
               selected: int | None = None, fraction: float = 0.0,
               create: bool = False) -> None:
    """Everything: workpiece, path, control points, gun. ``create`` also frames the camera,
    sets a neutral background and draws the scale bar."""
    if create:
        frame_on_workpiece(viewer, case)
        viewer.background()
        draw_scale_bar(viewer, case)
    draw_workpiece(viewer, case, ev, view)
    draw_path(viewer, case, ev, selected)
    draw_gun(viewer, case, ev, fraction, create=create)
