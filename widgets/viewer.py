"""The meshcat adapter: the only module in SPCP that touches meshcat (meshcat-python 0.3.2).

It hides meshcat's rules from the rest of the code:

* one visualizer per kernel, created lazily by :func:`get_viewer` and stopped by
  :func:`stop_viewer` (``Visualizer.close()`` is broken in 0.3.2, so the adapter starts and
  kills the server process itself);
* every scene function clears its own path first, so a redraw never leaves stale children;
* point clouds go out as float32 ``(3, N)`` positions and colors in [0, 1]; meshes as
  ``(N, 3)`` vertices with ``vertexColors=True`` on the material;
* the server is a child process on 127.0.0.1 only (:mod:`widgets.server`).

Scene coordinates are SPCP's camera frame (x right, y down, z forward, metres). The adapter
puts everything under one root node whose transform turns the camera frame into meshcat's
z-up world and centres the workpiece at the origin, so the default orbit camera looks at it.
"""
from __future__ import annotations

import atexit
import os
import threading
from pathlib import Path
from typing import Any

import numpy as np

from spcp._plumbing.fileio import write_text
from widgets.server import Server, Window

ROOT = "spcp"

#: Camera frame (x right, y down, z forward) -> meshcat world (z up): x -> x, z -> y, -y -> z.
CAMERA_TO_WORLD = np.array([[1.0, 0.0, 0.0], [0.0, 0.0, 1.0], [0.0, -1.0, 0.0]])


# --------------------------------------------------------------------------------------------
# The adapter
# --------------------------------------------------------------------------------------------
def _rgb_hex(rgb) -> int:
    r, g, b = (int(round(255 * float(np.clip(c, 0.0, 1.0)))) for c in rgb)
    return (r << 16) | (g << 8) | b


def _as_points(a, name: str) -> np.ndarray:
    a = np.asarray(a, dtype=np.float32)
    if a.ndim != 2 or a.shape[1] != 3:
        raise ValueError(f"{name} must have shape (N, 3), got {a.shape}")
    return a


def _as_colors(colors, n: int) -> np.ndarray:
    c = np.asarray(colors, dtype=np.float32)
    if c.shape == (3,):
        c = np.broadcast_to(c, (n, 3))
    if c.shape != (n, 3):
        raise ValueError(f"colors must have shape ({n}, 3) or (3,), got {c.shape}")
    return np.clip(c, 0.0, 1.0)


def pose_matrix(position_m, quat_wxyz) -> np.ndarray:
    """Homogeneous transforms from positions and unit quaternions.

    Args:
        position_m: (3,) or (F, 3) float, metres.
        quat_wxyz: (4,) or (F, 4) unit quaternions (w, x, y, z).

    Returns:
        (4, 4) or (F, 4, 4) float64.
    """
    p = np.asarray(position_m, dtype=float)
    q = np.asarray(quat_wxyz, dtype=float)
    single = p.ndim == 1
    p, q = np.atleast_2d(p), np.atleast_2d(q)
    q = q / np.linalg.norm(q, axis=1, keepdims=True)
    w, x, y, z = q.T
    m = np.zeros((len(p), 4, 4))
    m[:, 0, 0] = 1 - 2 * (y * y + z * z)
    m[:, 0, 1] = 2 * (x * y - w * z)
    m[:, 0, 2] = 2 * (x * z + w * y)
    m[:, 1, 0] = 2 * (x * y + w * z)
    m[:, 1, 1] = 1 - 2 * (x * x + z * z)
    m[:, 1, 2] = 2 * (y * z - w * x)
    m[:, 2, 0] = 2 * (x * z - w * y)
    m[:, 2, 1] = 2 * (y * z + w * x)
    m[:, 2, 2] = 1 - 2 * (x * x + y * y)
    m[:, :3, 3] = p
    m[:, 3, 3] = 1.0
    return m[0] if single else m


def fit_distance(q: np.ndarray, view_dir: np.ndarray, fov_deg: float, aspect: float,
                 margin: float) -> float:
    """The camera distance along ``view_dir`` (unit, world) from the origin at which every
    point ``q`` (P, 3, world, relative to the origin the camera looks at) projects inside a
    perspective frame of vertical field of view ``fov_deg`` and ``aspect`` (width / height),
    ``margin`` of the half frame from its edges. The camera's up is world z (meshcat's orbit
    camera)."""
    u = np.asarray(view_dir, dtype=float)
    fwd = -u
    right = np.cross(fwd, [0.0, 0.0, 1.0])
    right /= max(np.linalg.norm(right), 1e-12)
    up = np.cross(right, fwd)
    tan_v = np.tan(np.radians(fov_deg) / 2) * (1.0 - margin)
    tan_h = tan_v * aspect
    q = np.atleast_2d(q)
    # a point at depth (d - q.u) in front of the camera is inside where |x| <= tan_h * depth
    need = q @ u + np.maximum(np.abs(q @ right) / tan_h, np.abs(q @ up) / tan_v)
    return float(max(need.max(), 1e-3))


class Viewer:
    """Draws SPCP scenes in meshcat. Use :func:`get_viewer` for the kernel's live one.

    Every method takes a ``path`` relative to the adapter's root (e.g. ``"workpiece"``) and
    replaces whatever was there. Coordinates are camera-frame metres.

    Args:
        window: where commands go: a live server's window (what :func:`get_viewer` passes) or a
            :class:`RecordingWindow` for headless use.
    """

    def __init__(self, window: Any):
        import meshcat
        self._meshcat = meshcat
        self._g = meshcat.geometry
        self.window = window
        self._vis = meshcat.Visualizer(window=window)
        self.closed = False
        self.camera: dict | None = None  # what the last frame() set up
        # meshcat's own grid and axes sit at the world origin, i.e. through the centred workpiece.
        for node in ("/Grid", "/Axes"):
            self._vis[node].set_property("visible", False)

    # -- plumbing ----------------------------------------------------------------------------
    def _node(self, path: str):
        if self.closed:
            raise RuntimeError("this viewer was closed; call widgets.viewer.get_viewer() again")
        return self._vis[f"{ROOT}/{path}".rstrip("/")]

    def _fresh(self, path: str):
        node = self._node(path)
        node.delete()
        return node

    @property
    def url(self) -> str:
        """The viewer page served on 127.0.0.1."""
        return self.window.web_url

    def iframe_html(self, height_px: int | None = 480, *, aspect: float | None = None) -> str:
        """An HTML snippet that shows the live viewer (for an ipywidgets.HTML): the full
        width, ``height_px`` tall, or with ``aspect`` (width / height) kept at any width."""
        size = (f"aspect-ratio:{float(aspect):.4f}" if aspect is not None
                else f"height:{int(height_px or 480)}px")
        return (f'<div class="spcp-meshcat" style="{size};width:100%;overflow:hidden">'
                f'<iframe src="{self.url}" style="width:100%;height:100%;border:none;'
                f'display:block"></iframe></div>')

    # -- framing -----------------------------------------------------------------------------
    def frame(self, points_m, *, view_dir=(0.8, -1.0, 0.6),
              distance_factor: float = 1.2, fov_deg: float | None = None,
              aspect: float | None = None, margin: float = 0.08) -> None:
        """Centre the scene on ``points_m`` and aim the orbit camera at them.

        Args:
            points_m: (N, 3) float, camera-frame metres: what must be in view (the workpiece
                and the nozzle path).
            view_dir: (3,) direction from the scene centre to the camera in meshcat's world
                (z up; -y is toward the capturing camera, so the default looks at the painted
                face obliquely, from the right and above).
            distance_factor: camera distance as a multiple of the points' extent (without
                ``aspect``).
            fov_deg: the camera's vertical field of view (meshcat's default 75 deg); a narrower
                one from farther away frames the same with less perspective, so that what
                lies between the camera and the points (a nozzle path) is not blown up.
            aspect: the view's width / height: the camera then backs off just far enough
                that every point projects inside the frame, ``margin`` (a share of the half
                width / height) from its edges.
        """
        p = np.asarray(points_m, dtype=float)
        centre = 0.5 * (p.min(axis=0) + p.max(axis=0))
        extent = float(np.max(p.max(axis=0) - p.min(axis=0))) or 0.1
        root = np.eye(4)
        root[:3, :3] = CAMERA_TO_WORLD
        root[:3, 3] = -CAMERA_TO_WORLD @ centre
        self._node("").set_transform(root)
        u = np.asarray(view_dir, dtype=float) / np.linalg.norm(view_dir)
        if aspect is None:
            dist = distance_factor * extent
        else:
            dist = fit_distance((p - centre) @ CAMERA_TO_WORLD.T, u,
                                fov_deg if fov_deg is not None else 75.0, aspect, margin)
        d = dist * u
        self.camera = {"centre_m": centre, "view_dir": u, "distance_m": dist,
                       "fov_deg": fov_deg if fov_deg is not None else 75.0, "aspect": aspect,
                       "margin": margin}
        # The default camera sits in meshcat's y-up "rotated" frame: world (x, y, z) is
        # (x, z, -y) there.
        cam = self._vis["/Cameras/default/rotated/<object>"]
        cam.set_property("position", [float(d[0]), float(d[2]), float(-d[1])])
        if fov_deg is not None:  # the viewer updates the projection on every render
            cam.set_property("fov", float(fov_deg))

    def in_view(self, points_m, margin: float = 0.0) -> bool:
        """Whether points (camera frame) project inside the frame the last :meth:`frame`
        with an ``aspect`` set up, ``margin`` (a share of the half frame) from its edges
        (False when none did; a person may have orbited since)."""
        cam = getattr(self, "camera", None)
        if not cam or cam["aspect"] is None:
            return False
        q = (np.atleast_2d(np.asarray(points_m, dtype=float)) - cam["centre_m"]) \
            @ CAMERA_TO_WORLD.T
        need = fit_distance(q, cam["view_dir"], cam["fov_deg"], cam["aspect"], margin)
        return bool(need <= cam["distance_m"])

    def background(self, top_rgb=(0.74, 0.75, 0.76), bottom_rgb=(0.56, 0.57, 0.58)) -> None:
        """A neutral grey background (meshcat's default is a sky-blue gradient), dark enough
        that a white part stands out and light enough for dark paint."""
        bg = self._vis["/Background"]
        bg.set_property("top_color", [float(c) for c in top_rgb])
        bg.set_property("bottom_color", [float(c) for c in bottom_rgb])

    # -- scene objects -----------------------------------------------------------------------
    def points(self, path: str, points_m, colors, *, size_m: float = 0.002) -> None:
        """A point cloud, colored per point.

        Args:
            path: scene path under the root.
            points_m: (N, 3) float, metres.
            colors: (N, 3) or (3,) float in [0, 1] (sRGB, drawn unlit).
            size_m: point size, metres.
        """
        p = _as_points(points_m, "points_m")
        c = _as_colors(colors, len(p))
        # meshcat packs (3, N) arrays column by column: x, y, z of each point in turn.
        self._fresh(path).set_object(self._g.PointCloud(p.T, c.T, size=float(size_m)))

    def mesh(self, path: str, vertices_m, faces, colors, *, opacity: float = 1.0) -> None:
        """A triangle mesh, colored per vertex (unlit, so colors show as given).

        Args:
            vertices_m: (V, 3) float, metres.
            faces: (F, 3) int vertex indices.
            colors: (V, 3) or (3,) float in [0, 1].
        """
        v = _as_points(vertices_m, "vertices_m")
        f = np.asarray(faces, dtype=np.uint32)
        if f.ndim != 2 or f.shape[1] != 3 or (f.size and f.max() >= len(v)):
            raise ValueError("faces must be (F, 3) indices into vertices_m")
        c = _as_colors(colors, len(v))
        geom = self._g.TriangularMeshGeometry(v, f, color=c)
        mat = self._g.MeshBasicMaterial(vertexColors=True, opacity=float(opacity))
        self._fresh(path).set_object(geom, mat)

    def segments(self, path: str, starts_m, ends_m, colors) -> None:
        """Line segments, each with its own color (e.g. a path, gun-on spans highlighted).

        Args:
            starts_m, ends_m: (S, 3) float, metres.
            colors: (S, 3) or (3,) float in [0, 1], one per segment.
        """
        a, b = _as_points(starts_m, "starts_m"), _as_points(ends_m, "ends_m")
        if a.shape != b.shape:
            raise ValueError("starts_m and ends_m differ in shape")
        c = _as_colors(colors, len(a))
        pos = np.empty((2 * len(a), 3), np.float32)
        pos[0::2], pos[1::2] = a, b
        col = np.repeat(c, 2, axis=0)
        obj = self._g.LineSegments(self._g.PointsGeometry(pos.T, col.T),
                                   self._g.LineBasicMaterial(vertexColors=True))
        self._fresh(path).set_object(obj)

    def polyline(self, path: str, points_m, colors) -> None:
        """A polyline through ``points_m``; ``colors`` (M-1, 3) color each segment."""
        p = _as_points(points_m, "points_m")
        self.segments(path, p[:-1], p[1:], colors)

    def cone(self, path: str, *, length_m: float, radius_m: float, color=(0.55, 0.6, 0.7),
             opacity: float = 0.3) -> None:
        """A spray cone with its apex at the node's origin, opening along the node's +z.

        Place it with :meth:`transform` (or :meth:`animate`) using the nozzle pose.
        """
        node = self._fresh(path)
        # three.js cylinders run along y with the top (radius 0 here) at +h/2. Rx(-90 deg)
        # turns +y into -z; shifting by h/2 puts the apex at the origin, the base at z = h.
        cyl = self._g.Cylinder(float(length_m), radiusTop=0.0, radiusBottom=float(radius_m))
        mat = self._g.MeshLambertMaterial(color=_rgb_hex(color), opacity=float(opacity))
        t = np.eye(4)
        t[:3, :3] = [[1, 0, 0], [0, 0, 1], [0, -1, 0]]
        t[2, 3] = 0.5 * float(length_m)
        node["cone"].set_object(cyl, mat)
        node["cone"].set_transform(t)
        nozzle = self._g.Sphere(0.03 * float(length_m))
        node["nozzle"].set_object(nozzle, self._g.MeshLambertMaterial(color=0x303030))

    def transform(self, path: str, matrix) -> None:
        """Set a node's pose: (4, 4) homogeneous transform in the root (camera) frame."""
        self._node(path).set_transform(np.asarray(matrix, dtype=float))

    def visible(self, path: str, flag: bool) -> None:
        """Show or hide a node."""
        self._node(path).set_property("visible", bool(flag))

    def animate(self, path: str, t_s, position_m, quat_wxyz, scale=None, *,
                fps: int = 30) -> None:
        """An animation of a node's pose, played from meshcat's "Animations" panel.

        Replaces the previous animation (meshcat keeps one). It does not autoplay, so live
        :meth:`transform` calls (a time slider) keep working until someone presses play.

        Args:
            t_s: (F,) float, increasing key times, s.
            position_m: (F, 3) node positions in the root (camera) frame, metres.
            quat_wxyz: (F, 4) unit quaternions (w, x, y, z).
            scale: optional (F,) uniform scale of the node.
        """
        anim = self._meshcat.animation
        t = np.asarray(t_s, dtype=float)
        frames = [int(f) for f in np.round((t - t[0]) * fps)]
        q = np.asarray(quat_wxyz, dtype=float)
        tracks = {
            "position": anim.AnimationTrack("position", "vector3", frames,
                                            np.asarray(position_m, dtype=float).tolist()),
            # three.js quaternions are (x, y, z, w)
            "quaternion": anim.AnimationTrack("quaternion", "quaternion", frames,
                                              q[:, [1, 2, 3, 0]].tolist()),
        }
        if scale is not None:
            s = np.repeat(np.asarray(scale, dtype=float)[:, None], 3, axis=1)
            tracks["scale"] = anim.AnimationTrack("scale", "vector3", frames, s.tolist())
        node = self._node(path)
        a = anim.Animation(default_framerate=fps)
        a.clips[node.path] = anim.AnimationClip(tracks=tracks, fps=fps)
        node.set_animation(a, play=False)

    def delete(self, path: str = "") -> None:
        """Remove a node and its children (the whole SPCP scene for ``""``)."""
        self._node(path).delete()

    # -- export ------------------------------------------------------------------------------
    def static_html(self) -> str:
        """The current scene as one standalone HTML page (a few MB; never put it in a cell)."""
        self._node("")
        return self._vis.static_html()

    def save_html(self, target: str | os.PathLike) -> Path:
        """Write :meth:`static_html` to ``target`` atomically; returns the path."""
        target = Path(target)
        write_text(target, self.static_html())
        return target

    def close(self) -> None:
        """Forget this viewer's connection (the server is stopped by :func:`stop_viewer`)."""
        if not self.closed:
            self.closed = True
            self.window.close()


# --------------------------------------------------------------------------------------------
# One viewer per kernel
# --------------------------------------------------------------------------------------------
_server: Server | None = None
_viewer: Viewer | None = None
_singleton_lock = threading.RLock()


def get_viewer(*, timeout_s: float = 30.0) -> Viewer:
    """The kernel's one live viewer, starting its loopback meshcat server on first use.

    A server that died (or was stopped) is replaced by a fresh one with an empty scene.
    """
    global _server, _viewer
    with _singleton_lock:
        if _viewer is not None and not _viewer.closed and _server is not None and _server.alive:
            return _viewer
        stop_viewer()
        _server = Server(timeout_s=timeout_s)
        try:
            _viewer = Viewer(Window(_server.zmq_url, _server.web_url))
        except BaseException:
            stop_viewer()
            raise
        return _viewer


def server_pid() -> int | None:
    """Process id of the running meshcat server, or None."""
    return _server.proc.pid if _server is not None and _server.alive else None


def stop_viewer() -> None:
    """Stop the kernel's meshcat server and forget its viewer. Safe to call any time, twice."""
    global _server, _viewer
    with _singleton_lock:
        if _viewer is not None:
            _viewer.close()
            _viewer = None
        if _server is not None:
            _server.stop()
            _server = None


atexit.register(stop_viewer)
