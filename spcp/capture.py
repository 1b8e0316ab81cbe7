"""The ``spcp-capture/1`` folder: colored point clouds before and after one spraying.

A capture is a folder holding ``capture.json`` (paint, base, calibrated gun), ``pre.*`` and
``post.*`` (colored point clouds in one camera frame, metres) and ``trajectory.csv`` (the timed
nozzle poses). The format is described in ``docs/capture-format.md``.

Clouds load from anything open3d reads (``.ply``, ``.pcd``, ``.xyzrgb``, ``.pts``) and from a
RealSense ``.bag`` (the first frame, back-projected with the intrinsics recorded in the bag).
A PLY whose points lie behind the camera (``z < 0``), as librealsense's exporter writes them
since SDK 2.19, is turned back into the camera frame.
"""
from __future__ import annotations

import contextlib
import ctypes
import io
import json
import os
import shutil
import sys
import tempfile
from dataclasses import dataclass, field
from pathlib import Path
from typing import Iterator

import numpy as np

from spcp.deposition import Gun, gun_from_dict, gun_to_dict
from spcp.errors import InputError
from spcp.fileio import atomic_path, write_bytes, write_text
from spcp.lazy_open3d import import_open3d
from spcp.palette import Palette, load_palette
from spcp.trajectory import Trajectory
from spcp.validate import (check_ply, clean, describe_os_error, finite_array, input_stat,
                           read_json)

FORMAT = "spcp-capture/1"
#: cloud file suffixes accepted under the stems ``pre`` and ``post`` (lower case)
CLOUD_SUFFIXES = (".ply", ".pcd", ".xyzrgb", ".pts", ".bag")
_RESERVED = ("format", "id", "paint", "base", "gun")


@dataclass(frozen=True)
class Cloud:
    """A colored point cloud.

    Attributes:
        points_m: (N, 3) float64, metres, camera frame (x right, y down, z forward).
        colors: (N, 3) float64 RGB in [0, 1] (8-bit sources divided by 255).
    """

    points_m: np.ndarray
    colors: np.ndarray

    def __len__(self) -> int:
        return len(self.points_m)


@dataclass(frozen=True)
class CaptureMeta:
    """The contents of ``capture.json``.

    Attributes:
        id: the capture's name.
        paint: palette name of the sprayed paint.
        base: free text describing the unpainted surface.
        gun: the spray cone as calibrated (``spcp.deposition`` gun).
        extra: every other key of ``capture.json`` (``camera``, ``notes``, ...), kept as read.
    """

    id: str
    paint: str
    base: str
    gun: Gun
    extra: dict = field(default_factory=dict)


@dataclass(frozen=True)
class Capture:
    """One loaded and validated capture folder."""

    path: Path
    meta: CaptureMeta
    pre: Cloud
    post: Cloud
    trajectory: Trajectory


# --------------------------------------------------------------------------- native output
@contextlib.contextmanager
def _native_output() -> Iterator[list[str]]:
    """Capture what open3d and its C readers print on fds 1 and 2.

    Their warnings ("RPly: Wrong magic number", "[Open3D INFO] File ... opened") would
    otherwise reach the terminal beside our one-line error; the captured text is yielded
    (filled in on exit) so that an error can quote it.
    """
    lines: list[str] = []
    for stream in (sys.stdout, sys.stderr):
        with contextlib.suppress(Exception):
            stream.flush()
    try:
        saved = [os.dup(1), os.dup(2)]
    except OSError:  # no usable fds (embedded interpreter): let the output through
        yield lines
        return
    libc = None
    with contextlib.suppress(OSError):
        libc = ctypes.CDLL(None)
    # open3d's Python logger prints through Python's sys.stdout; its C parts write to fds.
    py_sink = io.StringIO()
    with tempfile.TemporaryFile() as sink, contextlib.redirect_stdout(py_sink), \
            contextlib.redirect_stderr(py_sink):
        try:
            os.dup2(sink.fileno(), 1)
            os.dup2(sink.fileno(), 2)
            yield lines
        finally:
            if libc is not None:
                libc.fflush(None)
            os.dup2(saved[0], 1)
            os.dup2(saved[1], 2)
            for fd in saved:
                os.close(fd)
            sink.seek(0)
            text = sink.read().decode("utf-8", "replace") + py_sink.getvalue()
            # strip ANSI color codes and open3d's level tags
            for raw in text.splitlines():
                line = raw
                while "\x1b[" in line:
                    start = line.index("\x1b[")
                    end = line.find("m", start)
                    line = line[:start] + (line[end + 1:] if end >= 0 else "")
                line = line.replace("[Open3D WARNING]", "").replace("[Open3D INFO]", "")
                line = line.replace("[Open3D ERROR]", "").strip()
                if line:
                    lines.append(line)


def _quote(lines: list[str]) -> str:
    said = [clean(line) for line in lines[-2:]]
    said = [line for line in said if line]
    return f" ({'; '.join(said)})" if said else ""


# --------------------------------------------------------------------------- clouds
def _validated(path: Path, points: np.ndarray, colors: np.ndarray | None) -> Cloud:
    if len(points) == 0:
        raise InputError(path, "empty cloud (no points)")
    if colors is None or len(colors) != len(points):
        raise InputError(path, "cloud has no colors (need RGB per point)")
    bad = ~np.isfinite(points).all(axis=1)
    if bad.any():
        raise InputError(path, f"{int(bad.sum())} of {len(points)} points have NaN or "
                               f"infinite coordinates")
    if not np.isfinite(colors).all() or colors.min() < 0.0 or colors.max() > 1.0:
        raise InputError(path, "colors outside [0, 1] (or not finite)")
    points = np.ascontiguousarray(points, dtype=np.float64)
    colors = np.ascontiguousarray(colors, dtype=np.float64)
    return Cloud(points, colors)


def _colors_unit(raw: np.ndarray) -> np.ndarray:
    """Colors as float64 in [0, 1]: 8-bit by /255 (Eq. 12-13), 16-bit by /65535."""
    if raw.dtype == np.uint8:
        return raw.astype(np.float64) / 255.0
    if raw.dtype == np.uint16:
        return raw.astype(np.float64) / 65535.0
    return raw.astype(np.float64)


def _read_open3d(path: Path) -> Cloud:
    if path.suffix.lower() == ".ply":
        check_ply(path)  # header against body and file size, before open3d allocates
    o3d = import_open3d()

    with _native_output() as said:
        try:
            pc = o3d.t.io.read_point_cloud(str(path))
        except RuntimeError as e:  # open3d raises for some unreadable files
            said.append(str(e).strip().splitlines()[-1] if str(e).strip() else "")
            pc = None
    if pc is None:
        raise InputError(path, f"not a readable point cloud{_quote(said)}")
    if "positions" not in pc.point or pc.point.positions.shape[0] == 0:
        if said:
            raise InputError(path, f"not a readable point cloud{_quote(said)}")
        raise InputError(path, "empty cloud (no points)")
    points = pc.point.positions.numpy().astype(np.float64)
    colors = _colors_unit(pc.point.colors.numpy()) if "colors" in pc.point else None
    if colors is not None and colors.ndim == 2 and colors.shape[1] > 3:  # RGBA
        colors = colors[:, :3]
    finite = np.isfinite(points).all(axis=1)
    if path.suffix.lower() == ".ply" and finite.any() and np.median(points[finite, 2]) < 0:
        # librealsense >= 2.19 exports (x, -y, -z): OpenGL's x right, y up, looking down -z.
        # Rotating 180 deg about x brings it back to the camera frame (x right, y down,
        # z forward) and keeps the frame right-handed.
        points = points * np.array([1.0, -1.0, -1.0])
    return _validated(path, points, colors)


def _read_bag(path: Path) -> Cloud:
    """First frame of a RealSense bag, back-projected with the recorded intrinsics.

    open3d's RSBagReader aligns depth to the color stream (rs2::align to color), so the
    intrinsics it reports are the color camera's and both images share its pixel grid.
    """
    o3d = import_open3d()

    reader = o3d.t.io.RSBagReader()
    with _native_output() as said:
        try:
            opened = reader.open(str(path))
        except RuntimeError:
            opened = False
    if not opened:
        raise InputError(path, f"not a readable RealSense bag{_quote(said)}")
    try:
        with _native_output() as said:
            meta = reader.metadata
            frame = reader.next_frame()
            depth = np.asarray(frame.depth) if not frame.is_empty() else np.zeros((0, 0))
            color = np.asarray(frame.color) if not frame.is_empty() else np.zeros((0, 0, 3))
    except RuntimeError:
        raise InputError(path, f"not a readable RealSense bag{_quote(said)}") from None
    finally:
        with _native_output():
            reader.close()
    depth = depth.reshape(depth.shape[0], depth.shape[1]) if depth.size else depth
    if depth.size == 0:
        raise InputError(path, "bag holds no depth frame")
    if color.ndim != 3 or color.shape[:2] != depth.shape:
        raise InputError(path, "bag holds no color frame aligned to its depth frame")
    k = np.asarray(meta.intrinsics.intrinsic_matrix, dtype=np.float64)
    fx, fy, cx, cy = k[0, 0], k[1, 1], k[0, 2], k[1, 2]
    v, u = np.nonzero(depth)  # zero depth = no measurement: dropped
    z = depth[v, u].astype(np.float64) / float(meta.depth_scale)  # depth units per metre
    points = np.column_stack([(u - cx) * z / fx, (v - cy) * z / fy, z])
    colors = _colors_unit(color[v, u, :3])
    return _validated(path, points, colors)


def load_cloud(path: str | os.PathLike) -> Cloud:
    """Load a colored point cloud.

    Args:
        path: ``.ply`` / ``.pcd`` / ``.xyzrgb`` / ``.pts`` (read by open3d) or a RealSense
            ``.bag`` (first frame, zero-depth pixels dropped).

    Returns:
        The cloud: ``points_m`` (N, 3) float64 metres in the camera frame, ``colors`` (N, 3)
        float64 in [0, 1].

    Raises:
        InputError: missing file, unreadable or empty cloud, no colors, NaN/inf coordinates.
    """
    p = Path(path)
    st = input_stat(p, "a point cloud")
    if p.suffix.lower() not in CLOUD_SUFFIXES:
        raise InputError(p, f"unsupported cloud format '{p.suffix}' "
                            f"(use {', '.join(CLOUD_SUFFIXES)})")
    if st.st_size == 0:
        raise InputError(p, "empty file")
    try:
        with open(p, "rb") as f:
            f.read(1)
    except OSError as e:
        raise InputError(p, f"cannot read ({describe_os_error(e)})") from None
    return _read_bag(p) if p.suffix.lower() == ".bag" else _read_open3d(p)


def save_cloud(path: str | os.PathLike, cloud: Cloud) -> None:
    """Write a cloud atomically as binary PLY: double x, y, z and uchar red, green, blue.

    Colors are rounded to 8 bits, as a camera delivers them; ``load_cloud`` divides by 255.
    """
    o3d = import_open3d()

    points = np.asarray(cloud.points_m, dtype=np.float64)
    colors = np.asarray(cloud.colors, dtype=np.float64)
    if points.ndim != 2 or points.shape[1] != 3 or colors.shape != points.shape:
        raise ValueError(f"cloud arrays must both be (N, 3); got {points.shape}, {colors.shape}")
    finite_array(points, "cloud points", path)
    finite_array(colors, "cloud colors", path)
    pc = o3d.t.geometry.PointCloud()
    pc.point.positions = o3d.core.Tensor(np.ascontiguousarray(points))
    rgb8 = np.clip(np.rint(colors * 255.0), 0, 255).astype(np.uint8)
    pc.point.colors = o3d.core.Tensor(np.ascontiguousarray(rgb8))
    with atomic_path(path) as tmp:
        with _native_output() as said:
            ok = o3d.t.io.write_point_cloud(str(tmp), pc, write_ascii=False)
        if not ok:
            raise OSError(f"{path}: open3d could not write the cloud{_quote(said)}")


# --------------------------------------------------------------------------- normals
def estimate_normals(points_m: np.ndarray, *, toward: tuple[float, float, float] | np.ndarray
                     = (0.0, 0.0, 0.0), k: int = 30,
                     radius_m: float | None = None) -> np.ndarray:
    """Unit surface normals by local plane fits (open3d, hybrid KD search), facing ``toward``.

    Args:
        points_m: (N, 3) float, metres.
        toward: (3,) the point normals should face, metres; the camera (origin) by default,
            so normals point out of the surface the camera saw.
        k: at most this many neighbours per fit.
        radius_m: search radius; by default 4x the median nearest-neighbour spacing, so a
            regular sampling yields about k neighbours.

    Returns:
        (N, 3) float64 unit normals with ``dot(n, toward - p) >= 0``.
    """
    o3d = import_open3d()

    from spcp.spacing import point_spacing_m

    pts = np.array(points_m, dtype=np.float64, order="C")  # a writeable copy for open3d
    if pts.ndim != 2 or pts.shape[1] != 3:
        raise ValueError(f"points_m must be (N, 3); got {pts.shape}")
    toward_arr = np.asarray(toward, dtype=np.float64).reshape(3)
    if len(pts) == 0:
        return np.zeros((0, 3))
    if radius_m is None:
        spacing = point_spacing_m(pts, max_queries=20000) if len(pts) > 1 else 1.0
        radius_m = 4.0 * spacing if spacing > 0 else 1e-3
    pc = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(pts))
    pc.estimate_normals(o3d.geometry.KDTreeSearchParamHybrid(radius=radius_m, max_nn=k))
    n = np.asarray(pc.normals, dtype=np.float64).copy()
    to_cam = toward_arr - pts
    norm = np.linalg.norm(n, axis=1)
    degenerate = norm < 0.5  # too few neighbours for a plane: face the camera
    if degenerate.any():
        fallback = to_cam[degenerate]
        n[degenerate] = fallback / np.maximum(np.linalg.norm(fallback, axis=1,
                                                             keepdims=True), 1e-12)
    n /= np.linalg.norm(n, axis=1, keepdims=True)
    flip = np.einsum("ij,ij->i", n, to_cam) < 0
    n[flip] *= -1.0
    return n


# --------------------------------------------------------------------------- capture.json
def _parse_meta(path: Path, palette: Palette) -> CaptureMeta:
    doc = read_json(path, what="a capture.json file")
    if not isinstance(doc, dict):
        raise InputError(path, "expected a JSON object")
    if doc.get("format") != FORMAT:
        raise InputError(path, f"'format' must be \"{FORMAT}\" (found {doc.get('format')!r})")
    for key in ("id", "paint", "base"):
        if not isinstance(doc.get(key), str) or (key != "base" and not doc[key].strip()):
            raise InputError(path, f"'{key}' must be a non-empty string")
    if not isinstance(doc.get("gun"), dict):
        raise InputError(path, "'gun' must be an object "
                               "({\"model\": \"beta\", \"rate_um_s\": ..., ...})")
    palette.code(doc["paint"], source=path)
    gun = gun_from_dict(doc["gun"], source=path)
    extra = {k: v for k, v in doc.items() if k not in _RESERVED}
    return CaptureMeta(id=doc["id"], paint=doc["paint"].strip().lower(), base=doc["base"],
                       gun=gun, extra=extra)


def meta_to_json(meta: CaptureMeta) -> str:
    """The ``capture.json`` text of ``meta`` (reserved keys first, then ``extra``)."""
    clash = sorted(set(meta.extra) & set(_RESERVED))
    if clash:
        raise ValueError(f"extra keys clash with reserved capture.json keys: {clash}")
    doc = {"format": FORMAT, "id": meta.id, "paint": meta.paint, "base": meta.base,
           "gun": gun_to_dict(meta.gun), **meta.extra}
    return json.dumps(doc, indent=2) + "\n"


def find_cloud(folder: str | os.PathLike, stem: str) -> Path:
    """The one file ``<stem>.<suffix>`` of a capture folder (suffix in CLOUD_SUFFIXES)."""
    folder = Path(folder)
    try:
        found = sorted(p for p in folder.iterdir() if p.stem == stem
                       and p.suffix.lower() in CLOUD_SUFFIXES and p.is_file())
    except OSError as e:
        raise InputError(folder, f"cannot list the capture folder ({describe_os_error(e)})") \
            from None
    if not found:
        raise InputError(folder / f"{stem}.ply", f"no such file (capture needs {stem}.ply, "
                                                 f"{stem}.pcd or {stem}.bag)")
    if len(found) > 1:
        raise InputError(folder, f"more than one {stem} cloud: "
                                 f"{', '.join(p.name for p in found)}")
    return found[0]


def load_capture(folder: str | os.PathLike, palette: Palette | None = None) -> Capture:
    """Load and validate a ``spcp-capture/1`` folder.

    Args:
        folder: the capture folder.
        palette: paint registry to check ``paint`` against (default palette if None).

    Raises:
        InputError: naming the offending file: missing folder or file, bad ``capture.json``
            (format, keys, unknown paint, gun), bad clouds, bad ``trajectory.csv``.
    """
    folder = Path(folder)
    if not folder.exists():
        raise InputError(folder, "no such capture folder")
    if not folder.is_dir():
        raise InputError(folder, "not a folder (a capture is a folder with capture.json)")
    meta = _parse_meta(folder / "capture.json", palette or load_palette())
    pre = load_cloud(find_cloud(folder, "pre"))
    post = load_cloud(find_cloud(folder, "post"))
    traj_path = folder / "trajectory.csv"
    if not traj_path.is_file():
        raise InputError(traj_path, "no such file")
    trajectory = Trajectory.from_csv(traj_path)
    return Capture(path=folder, meta=meta, pre=pre, post=post, trajectory=trajectory)


def write_capture(folder: str | os.PathLike, meta: CaptureMeta, pre: Cloud, post: Cloud,
                  trajectory: Trajectory, *, extra_files: dict[str, bytes] | None = None
                  ) -> Path:
    """Write a ``spcp-capture/1`` folder, all at once.

    The files are written into a hidden sibling folder that is renamed onto ``folder`` at
    the end, so a failure leaves no half capture behind.

    Args:
        folder: the capture folder to create (it may exist only if empty).
        meta: written as ``capture.json``.
        pre, post: written as ``pre.ply`` and ``post.ply`` (:func:`save_cloud`).
        trajectory: written as ``trajectory.csv``.
        extra_files: more files for the folder, name -> bytes (e.g. ``truth.npz``).

    Returns:
        The folder's path.

    Raises:
        InputError: if ``folder`` exists and is not empty (a capture is never overwritten),
            or an extra file name would replace a capture file or leave the folder.
    """
    folder = Path(folder)
    extra_files = dict(extra_files or {})
    if folder.exists() and (not folder.is_dir() or any(folder.iterdir())):
        raise InputError(folder, "already exists; a capture is never overwritten")
    reserved = {"capture.json", "pre.ply", "post.ply", "trajectory.csv"}
    for name in extra_files:
        if name in reserved or Path(name).name != name or name.startswith("."):
            raise InputError(name, "not allowed as an extra file name in a capture")
    text = meta_to_json(meta)
    folder.parent.mkdir(parents=True, exist_ok=True)
    staging = Path(tempfile.mkdtemp(prefix=f".{folder.name}.", suffix=".part",
                                    dir=folder.parent))
    try:
        write_text(staging / "capture.json", text)
        save_cloud(staging / "pre.ply", pre)
        save_cloud(staging / "post.ply", post)
        trajectory.to_csv(staging / "trajectory.csv")
        for name, data in extra_files.items():
            write_bytes(staging / name, data)
        if folder.exists():
            folder.rmdir()  # empty, checked above
        os.rename(staging, folder)
    except BaseException:
        shutil.rmtree(staging, ignore_errors=True)
        raise
    return folder
