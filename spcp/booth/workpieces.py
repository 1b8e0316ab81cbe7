"""Workpieces of the booth as triangle meshes in the camera frame: a flat plate and a lure.

Both are closed-form shapes tessellated into triangles with smooth (area-weighted) vertex
normals pointing out of the part. The sensor ray-casts the mesh; the vertices with their
normals double as the workpiece's point set (for a simulator or an optimizer that wants the
whole surface rather than what one camera sees).

Camera frame: x right, y down, z forward (RealSense), metres.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np


@dataclass(frozen=True)
class Workpiece:
    """A triangle mesh with outward vertex normals and a local frame.

    Attributes:
        name: ``"plate"`` or ``"lure"``.
        vertices_m: (V, 3) float64, m, camera frame.
        triangles: (F, 3) int32 vertex indices, counter-clockwise seen from outside.
        vertex_normals: (V, 3) float64 unit outward normals.
        center_m: (3,) the part's reference point, m.
        axes: (3, 3) columns: the part's own x, y, z axes in the camera frame (plate: in-plane
            u, in-plane v, outward normal; lure: head-to-tail, lateral, dorsal).
    """

    name: str
    vertices_m: np.ndarray
    triangles: np.ndarray
    vertex_normals: np.ndarray
    center_m: np.ndarray
    axes: np.ndarray

    @property
    def points_m(self) -> np.ndarray:
        """(V, 3) the mesh vertices as a point set, m."""
        return self.vertices_m

    @property
    def normals(self) -> np.ndarray:
        """(V, 3) unit outward normals of :attr:`points_m`."""
        return self.vertex_normals


def vertex_normals(vertices: np.ndarray, triangles: np.ndarray) -> np.ndarray:
    """Area-weighted vertex normals of a mesh (follow the triangles' winding).

    Args:
        vertices: (V, 3) float.
        triangles: (F, 3) int.
    Returns:
        (V, 3) unit normals (zero for vertices in no triangle).
    """
    v = np.asarray(vertices, dtype=float)
    t = np.asarray(triangles)
    face = np.cross(v[t[:, 1]] - v[t[:, 0]], v[t[:, 2]] - v[t[:, 0]])  # |face| = 2 area
    acc = np.zeros_like(v)
    for j in range(3):
        np.add.at(acc, t[:, j], face)
    norm = np.linalg.norm(acc, axis=1, keepdims=True)
    return np.divide(acc, norm, out=np.zeros_like(acc), where=norm > 0)


def signed_volume_m3(vertices: np.ndarray, triangles: np.ndarray) -> float:
    """Volume enclosed by a closed mesh, positive when its triangles wind outward."""
    v = np.asarray(vertices, dtype=float)[np.asarray(triangles)]
    return float(np.einsum("ij,ij->i", v[:, 0], np.cross(v[:, 1], v[:, 2])).sum() / 6.0)


def _rot_xy(tilt_x_deg: float, tilt_y_deg: float) -> np.ndarray:
    ax, ay = np.radians(tilt_x_deg), np.radians(tilt_y_deg)
    rx = np.array([[1, 0, 0], [0, np.cos(ax), -np.sin(ax)], [0, np.sin(ax), np.cos(ax)]])
    ry = np.array([[np.cos(ay), 0, np.sin(ay)], [0, 1, 0], [-np.sin(ay), 0, np.cos(ay)]])
    return ry @ rx


def plate(*, size_m: float = 0.12, center_m=(0.0, 0.0, 0.35), tilt_x_deg: float = 8.0,
          tilt_y_deg: float = -5.0, cells: int = 8) -> Workpiece:
    """A square flat plate facing the camera, slightly tilted as a hand-placed part is.

    Args:
        size_m: side length, m.
        center_m: (3,) plate center, m, camera frame.
        tilt_x_deg, tilt_y_deg: rotation about camera x, then y, of a plate square to the
            optical axis.
        cells: grid cells per side of the tessellation.
    Returns:
        The plate; ``axes[:, 2]`` is its outward normal (toward the camera).
    """
    rot = _rot_xy(tilt_x_deg, tilt_y_deg)
    # Part frame (u, v, n) right-handed with n toward the camera (about -z): u is about
    # camera +x, so v = n x u is about camera -y (up in the image).
    n = rot @ np.array([0.0, 0.0, -1.0])
    u = rot @ np.array([1.0, 0.0, 0.0])
    v = np.cross(n, u)
    s = np.linspace(-0.5 * size_m, 0.5 * size_m, cells + 1)
    gu, gv = np.meshgrid(s, s, indexing="ij")
    c = np.asarray(center_m, dtype=float)
    verts = c + gu.reshape(-1, 1) * u + gv.reshape(-1, 1) * v
    idx = np.arange((cells + 1) ** 2).reshape(cells + 1, cells + 1)
    a, b = idx[:-1, :-1].ravel(), idx[1:, :-1].ravel()
    cc, d = idx[1:, 1:].ravel(), idx[:-1, 1:].ravel()
    tris = np.concatenate([np.stack([a, b, cc], 1), np.stack([a, cc, d], 1)])
    # Wind so that the face normal is +n (outward, toward the camera).
    f0 = np.cross(verts[tris[0, 1]] - verts[tris[0, 0]], verts[tris[0, 2]] - verts[tris[0, 0]])
    if f0 @ n < 0:
        tris = tris[:, ::-1]
    normals = np.broadcast_to(n, verts.shape).copy()
    return Workpiece("plate", verts, tris.astype(np.int32), normals, c,
                     np.stack([u, v, n], axis=1))


def lure_profile(s: np.ndarray, *, head: float = 0.5, tail: float = 0.9) -> np.ndarray:
    """Body outline along the length, 1 at the widest point: s^head (1 - s)^tail, normalized.

    ``s`` runs from the nose (0) to the tail (1); ``head`` < 1 gives a blunt, rounded head,
    ``tail`` near 1 a long taper.
    """
    s = np.asarray(s, dtype=float)
    s_max = head / (head + tail)
    return (s ** head * (1 - s) ** tail) / (s_max ** head * (1 - s_max) ** tail)


def lure(*, length_m: float = 0.10, height_m: float = 0.030, width_m: float = 0.018,
         squareness: float = 2.5, center_m=(0.0, 0.0, 0.32), n_length: int = 140,
         n_around: int = 96) -> Workpiece:
    """A fishing-lure body: blunt head, tapered tail, flattened sides (a crankbait's shape).

    Cross-sections are superellipses |y / w|^e + |z / h|^e = 1 (e = ``squareness``: 2 is an
    ellipse, larger is boxier) whose half-width w and half-height h follow
    :func:`lure_profile` along the body. The lure lies on its side with one flank toward the
    camera: head at camera -x, back (dorsal) up (camera -y).

    Args:
        length_m: nose to tail, m (about 10 cm).
        height_m: largest back-to-belly depth, m.
        width_m: largest flank-to-flank width, m.
        squareness: superellipse exponent of the cross-sections.
        center_m: (3,) middle of the body's length on its axis, m, camera frame.
        n_length, n_around: tessellation rings along the body and vertices per ring.
    Returns:
        The closed lure mesh (positive volume: triangles wind outward).
    """
    s = np.linspace(0.0, 1.0, n_length + 2)[1:-1]           # rings; nose and tail are apices
    phi = np.linspace(0.0, 2 * np.pi, n_around, endpoint=False)
    f = lure_profile(s)
    c, sn = np.cos(phi), np.sin(phi)
    ex = 2.0 / squareness
    ring_y = np.sign(c) * np.abs(c) ** ex                     # superellipse, unit size
    ring_z = np.sign(sn) * np.abs(sn) ** ex
    bx = (s - 0.5) * length_m
    by = 0.5 * width_m * f[:, None] * ring_y[None, :]
    bz = 0.5 * height_m * f[:, None] * ring_z[None, :]
    body = np.stack([np.broadcast_to(bx[:, None], by.shape), by, bz], axis=-1).reshape(-1, 3)
    body = np.concatenate([body, [[-0.5 * length_m, 0, 0], [0.5 * length_m, 0, 0]]])
    # Part axes in the camera frame: length along +x, lateral along +z (away from the
    # camera), dorsal along -y (up); x cross y = z keeps the frame right-handed.
    axes = np.array([[1.0, 0.0, 0.0], [0.0, 0.0, 1.0], [0.0, -1.0, 0.0]]).T
    center = np.asarray(center_m, dtype=float)
    verts = center + body @ axes.T
    ring = np.arange(n_length * n_around).reshape(n_length, n_around)
    nxt = np.roll(ring, -1, axis=1)
    a, b = ring[:-1].ravel(), nxt[:-1].ravel()
    cc, d = nxt[1:].ravel(), ring[1:].ravel()
    nose, tail = n_length * n_around, n_length * n_around + 1
    tris = np.concatenate([
        np.stack([a, b, cc], 1), np.stack([a, cc, d], 1),
        np.stack([np.full(n_around, nose), nxt[0], ring[0]], 1),
        np.stack([np.full(n_around, tail), ring[-1], nxt[-1]], 1),
    ]).astype(np.int32)
    if signed_volume_m3(verts, tris) < 0:
        tris = tris[:, ::-1].copy()
    return Workpiece("lure", verts, tris, vertex_normals(verts, tris), center, axes)
