"""CAD-like parts for the booth's mesh experiments: a box, a cylinder and an open channel.

Plain triangle meshes in the camera frame (metres), as a CAD export would give them (flat
faces, sharp edges; :func:`spcp.ingest.mesh.save_stl` writes them as STL files). They carry
the cases the mesh workpieces are tested and measured on: a closed box whose back face is
away from the gun, a cylinder whose far half is, and an open U channel (a shell) whose
flanges hide part of its floor from a gun off to the side.
"""
from __future__ import annotations

import numpy as np

from spcp.ingest.mesh import Mesh, mesh_from_arrays


def _rotation(tilt_x_deg: float, tilt_y_deg: float) -> np.ndarray:
    ax, ay = np.radians(tilt_x_deg), np.radians(tilt_y_deg)
    rx = np.array([[1, 0, 0], [0, np.cos(ax), -np.sin(ax)], [0, np.sin(ax), np.cos(ax)]])
    ry = np.array([[np.cos(ay), 0, np.sin(ay)], [0, 1, 0], [-np.sin(ay), 0, np.cos(ay)]])
    return ry @ rx


def _placed(v: np.ndarray, center_m, tilt_x_deg: float, tilt_y_deg: float) -> np.ndarray:
    return np.asarray(center_m, dtype=np.float64) + v @ _rotation(tilt_x_deg, tilt_y_deg).T


def _grid_face(origin: np.ndarray, du: np.ndarray, dv: np.ndarray, n: int
               ) -> tuple[np.ndarray, np.ndarray]:
    """An n x n grid of quads on the parallelogram origin + [0, 1] du + [0, 1] dv, wound so
    that its normal is du x dv."""
    s = np.linspace(0.0, 1.0, n + 1)
    gu, gv = np.meshgrid(s, s, indexing="ij")
    v = origin + gu.reshape(-1, 1) * du + gv.reshape(-1, 1) * dv
    idx = np.arange((n + 1) ** 2).reshape(n + 1, n + 1)
    a, b, c, d = idx[:-1, :-1].ravel(), idx[1:, :-1].ravel(), idx[1:, 1:].ravel(), \
        idx[:-1, 1:].ravel()
    return v, np.concatenate([np.stack([a, b, c], 1), np.stack([a, c, d], 1)])


def box(*, size_m=(0.12, 0.08, 0.04), center_m=(0.0, 0.0, 0.36), tilt_x_deg: float = 8.0,
        tilt_y_deg: float = -6.0, cells: int = 6) -> Mesh:
    """A closed box: its largest face toward the camera (the front, at -z), its back face
    away from it, slightly tilted as a part on a hook hangs.

    Args:
        size_m: (width along x, height along y, depth along z), m.
        center_m: the box's centre, camera frame, m.
        tilt_x_deg, tilt_y_deg: rotation about camera x, then y.
        cells: grid cells per face side (a CAD export's tessellation).
    """
    hx, hy, hz = (0.5 * float(s) for s in size_m)
    corners = []
    faces = []
    # (origin, du, dv) with du x dv outward
    ex, ey, ez = np.eye(3)
    specs = [(np.array([-hx, -hy, -hz]), 2 * hy * ey, 2 * hx * ex),     # front (-z)
             (np.array([-hx, -hy, hz]), 2 * hx * ex, 2 * hy * ey),      # back (+z)
             (np.array([-hx, -hy, -hz]), 2 * hz * ez, 2 * hy * ey),     # -x
             (np.array([hx, -hy, -hz]), 2 * hy * ey, 2 * hz * ez),      # +x
             (np.array([-hx, -hy, -hz]), 2 * hx * ex, 2 * hz * ez),     # -y
             (np.array([-hx, hy, -hz]), 2 * hz * ez, 2 * hx * ex)]      # +y
    off = 0
    for o, du, dv in specs:
        v, t = _grid_face(o, du, dv, cells)
        corners.append(v)
        faces.append(t + off)
        off += len(v)
    v = _placed(np.vstack(corners), center_m, tilt_x_deg, tilt_y_deg)
    return mesh_from_arrays(v, np.vstack(faces), source="box")


def cylinder(*, radius_m: float = 0.04, length_m: float = 0.14, center_m=(0.0, 0.0, 0.38),
             tilt_x_deg: float = 0.0, tilt_y_deg: float = 0.0, segments: int = 64,
             rings: int = 14) -> Mesh:
    """A closed cylinder lying across the view (its axis along camera x, capped): its near
    half faces the camera, its far half is away from the gun.

    Args:
        radius_m, length_m: the cylinder, m.
        center_m: its centre, camera frame, m.
        tilt_x_deg, tilt_y_deg: rotation about camera x, then y.
        segments: facets around; rings: rings along the axis.
    """
    phi = np.linspace(0.0, 2 * np.pi, segments, endpoint=False)
    xs = np.linspace(-0.5 * length_m, 0.5 * length_m, rings + 1)
    ring = np.stack([np.zeros_like(phi), radius_m * np.cos(phi), radius_m * np.sin(phi)], 1)
    v = np.vstack([ring + np.array([x, 0.0, 0.0]) for x in xs])
    idx = np.arange(len(v)).reshape(rings + 1, segments)
    nxt = np.roll(idx, -1, axis=1)
    a, b, c, d = idx[:-1].ravel(), nxt[:-1].ravel(), nxt[1:].ravel(), idx[1:].ravel()
    side = np.concatenate([np.stack([a, c, b], 1), np.stack([a, d, c], 1)])
    caps = []
    centres = np.array([[xs[0], 0.0, 0.0], [xs[-1], 0.0, 0.0]])
    c0, c1 = len(v), len(v) + 1
    caps.append(np.stack([np.full(segments, c0), idx[0], nxt[0]], 1))
    caps.append(np.stack([np.full(segments, c1), nxt[-1], idx[-1]], 1))
    v = _placed(np.vstack([v, centres]), center_m, tilt_x_deg, tilt_y_deg)
    return mesh_from_arrays(v, np.vstack([side, *caps]), source="cylinder")


def channel(*, width_m: float = 0.10, depth_m: float = 0.05, length_m: float = 0.14,
            center_m=(0.0, 0.0, 0.38), tilt_x_deg: float = 0.0, tilt_y_deg: float = 0.0,
            cells: int = 8) -> Mesh:
    """An open U channel (a sheet-metal shell, not a solid): a floor at the back, two flanges
    toward the camera, open toward it and at both ends; its axis along camera y.

    Args:
        width_m: between the flanges (along x); depth_m: flange height (along z, toward the
            camera); length_m: along y, m.
        center_m: the floor's centre, camera frame, m.
    """
    hx, hl = 0.5 * width_m, 0.5 * length_m
    ex, ey, ez = np.eye(3)
    parts = [(np.array([-hx, -hl, 0.0]), 2 * hx * ex, 2 * hl * ey),           # floor
             (np.array([-hx, -hl, -depth_m]), depth_m * ez, 2 * hl * ey),      # left flange
             (np.array([hx, -hl, -depth_m]), 2 * hl * ey, depth_m * ez)]       # right flange
    vs, ts, off = [], [], 0
    for o, du, dv in parts:
        v, t = _grid_face(o, du, dv, cells)
        vs.append(v)
        ts.append(t + off)
        off += len(v)
    v = _placed(np.vstack(vs), center_m, tilt_x_deg, tilt_y_deg)
    return mesh_from_arrays(v, np.vstack(ts), source="channel")
