"""Colored point clouds: :class:`Cloud` and the readers and writer of every format a capture may
hold (binary PLY, and ASCII PLY with 16-bit colors, read by numpy; other ASCII PLY, PCD,
XYZRGB, PTS by open3d; RealSense ``.bag`` by open3d's librealsense reader), each checked
before anything is allocated (:func:`spcp._plumbing.validate.check_ply`) and refused with one
:class:`InputError` line. Stray far points are dropped on reading and said in one line
(:func:`drop_outliers`); the writer reads its file back before it takes the target's name.
:func:`load_cloud_frames` averages several frames of a still part (a bag's, or one file per
frame) into one cloud (:mod:`spcp.ingest.frames`).
"""
from __future__ import annotations

import contextlib
import ctypes
import io
import os
import sys
import tempfile
from dataclasses import dataclass, replace
from pathlib import Path
from typing import Iterator

import numpy as np

from spcp._plumbing.errors import InputError
from spcp._plumbing.fileio import atomic_path
from spcp._plumbing.lazy_open3d import import_open3d
from spcp._plumbing.notices import note
from spcp._plumbing.validate import check_ply, clean, describe_os_error, finite_array, input_stat
from spcp.ingest.frames import (DEFAULT_FRAMES, FrameStats, average_stack, pixel_stacks,
                                single_frame)

#: cloud file suffixes accepted under the stems ``pre`` and ``post`` (lower case)
CLOUD_SUFFIXES = (".ply", ".pcd", ".xyzrgb", ".pts", ".bag")
#: largest cloud file read (50 million points as ASCII; a ``.bag`` is read for its first
#: frame only and has no limit)
MAX_CLOUD_BYTES = 8 << 30


@dataclass(frozen=True)
class Cloud:
    """A colored point cloud.

    Attributes:
        points_m: (N, 3) float64, metres, camera frame (x right, y down, z forward).
        colors: (N, 3) float64 RGB in [0, 1] (8-bit sources divided by 255).
    """

    points_m: np.ndarray
    colors: np.ndarray
    #: (N_file,) bool over the points of the file it was read from, True where the point was
    #: kept, when stray far points were dropped on reading (:func:`drop_outliers`); None
    #: when every point was kept
    kept: np.ndarray | None = None
    #: (K, 3) m: pixels that saw the part in some of the averaged frames but too few to be
    #: kept (:attr:`spcp.ingest.frames.StackAverage.fringe`, mostly its outline), at their
    #: mean depth; only the plate-edge fit reads them (:mod:`spcp.ingest.edges`), never a
    #: dataset. None: one frame, or a cloud made otherwise
    fringe_m: np.ndarray | None = None

    def __len__(self) -> int:
        return len(self.points_m)


# --------------------------------------------------------------------------- native output
@contextlib.contextmanager
def native_output() -> Iterator[list[str]]:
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


def quote_native(lines: list[str]) -> str:
    said = [clean(line) for line in lines[-2:]]
    said = [line for line in said if line]
    return f" ({'; '.join(said)})" if said else ""


# --------------------------------------------------------------------------- geometry
#: A point farther than this many times the cloud's robust radius from its median point is
#: a stray (a flying pixel, a unit slip in one row): dropped on reading. Measured, the
#: farthest point of every booth capture lies within 1.51 robust radii and of the two real
#: RealSense recordings within 1.37 (the masked PLY) and 1.95 (the whole bag scene).
OUTLIER_RADII = 10.0
#: the robust radius counts as at least this (m), so a tiny cloud's own points stay
MIN_ROBUST_RADIUS_M = 0.01
#: a cloud whose robust radius exceeds this (m) is not a workpiece in front of a camera (a
#: RealSense sees to about 10 m): refused (a cloud written in millimetres lands here)
MAX_ROBUST_RADIUS_M = 20.0


def drop_outliers(path: str | os.PathLike | None, points_m: np.ndarray
                  ) -> np.ndarray | None:
    """The points to keep of a cloud with stray far points, or None to keep them all.

    The rule: the robust radius R is the 90th percentile (of the points themselves, not
    interpolated) of the points' distances from the per-axis median point, at least
    :data:`MIN_ROBUST_RADIUS_M`. A point farther than :data:`OUTLIER_RADII` R from the median
    point is an outlier and dropped; at most 10 % of the points can be. The other points are
    used exactly as they are, so an outlier never changes anything computed for them
    (normals, thickness, the spatial cells of the deposition). A cloud whose R exceeds
    :data:`MAX_ROBUST_RADIUS_M` is refused.

    Args:
        path: the file, named in the note and the error.
        points_m: (N, 3) finite points, m.

    Returns:
        (N,) bool, True for the points kept, or None when all are kept.

    Raises:
        InputError: the cloud's robust radius is implausible for a workpiece.
    """
    if len(points_m) < 2:
        return None
    center = np.median(points_m, axis=0)
    with np.errstate(over="ignore", invalid="ignore"):  # a point at 1e200 m: r = inf, dropped
        r = np.linalg.norm(points_m - center, axis=1)
    r = np.where(np.isnan(r), np.inf, r)
    radius = max(float(np.quantile(r, 0.9, method="inverted_cdf")), MIN_ROBUST_RADIUS_M)
    if radius > MAX_ROBUST_RADIUS_M:
        raise InputError(path, f"90 % of the points spread {radius:.3g} m from their median "
                               f"point, beyond {MAX_ROBUST_RADIUS_M:g} m: not a workpiece in "
                               f"front of a camera (coordinates must be metres)")
    far = r > OUTLIER_RADII * radius
    if not far.any():
        return None
    note(f"{path}: dropped {int(far.sum())} of {len(points_m)} points lying more than "
         f"{OUTLIER_RADII * radius:.3g} m from the cloud's median point (outliers: 90 % of "
         f"the points lie within {radius:.3g} m)")
    return ~far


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
    kept = drop_outliers(path, points)
    if kept is not None:
        points, colors = points[kept], colors[kept]
    points = np.ascontiguousarray(points, dtype=np.float64)
    colors = np.ascontiguousarray(colors, dtype=np.float64)
    return Cloud(points, colors, kept)


def _colors_unit(raw: np.ndarray) -> np.ndarray:
    """Colors as float64 in [0, 1]: 8-bit by /255 (Eq. 12-13), 16-bit by /65535."""
    if raw.dtype == np.uint8:
        return raw.astype(np.float64) / 255.0
    if raw.dtype == np.uint16:
        return raw.astype(np.float64) / 65535.0
    return raw.astype(np.float64)


#: numpy dtypes of the PLY scalar types the direct reader takes (others go to open3d)
_PLY_NUMPY = {"char": "i1", "int8": "i1", "uchar": "u1", "uint8": "u1", "short": "i2",
              "int16": "i2", "ushort": "u2", "uint16": "u2", "int": "i4", "int32": "i4",
              "uint": "u4", "uint32": "u4", "float": "f4", "float32": "f4", "double": "f8",
              "float64": "f8"}


def _ply_layout(head: bytes) -> tuple[str, int, list[tuple[str, str]], int] | None:
    """(format, vertex count, [(property, type)], body offset) of a PLY whose first element
    is the vertices, every vertex property a scalar; None for any other layout."""
    end = head.find(b"end_header")
    nl = head.find(b"\n", end) if end >= 0 else -1
    if not head.startswith(b"ply") or nl < 0:
        return None
    fmt, count, fields = "", -1, []
    for line in head[:end].decode("ascii", "replace").splitlines()[1:]:
        tok = line.split()
        if not tok or tok[0] in ("comment", "obj_info"):
            continue
        if tok[0] == "format" and len(tok) >= 2:
            fmt = tok[1]
        elif tok[0] == "element" and len(tok) == 3 and tok[2].isdigit():
            if count >= 0:
                break                        # elements after the vertices: not needed
            if tok[1] != "vertex":
                return None
            count = int(tok[2])
        elif (tok[0] == "property" and count >= 0 and len(tok) == 3
              and tok[1] in _PLY_NUMPY):
            fields.append((tok[2], tok[1]))
        else:
            return None
    names = [name for name, _ in fields]
    if count <= 0 or len(set(names)) != len(names):
        return None
    return fmt, count, fields, nl + 1


_FLOATS = ("float", "float32", "double", "float64")
_COLOR_TYPES = {"uchar": np.uint8, "uint8": np.uint8, "ushort": np.uint16, "uint16": np.uint16}


def _read_direct_ply(path: Path) -> tuple[np.ndarray, np.ndarray] | None:
    """Points and 8- or 16-bit colors of the common PLY layouts, read with numpy; None
    otherwise.

    Taken here: binary (either byte order), the vertex element first, every vertex property a
    scalar, float or double ``x y z`` and uchar or ushort ``red green blue`` (what
    ``save_cloud``, the booth and librealsense write, and 16-bit cameras); and ASCII files of
    that layout with ushort colors (open3d drops 16-bit colors; its reader keeps the ASCII
    files with 8-bit ones). These files need no open3d at all, which costs ~0.4 s to import;
    every other layout returns None and open3d reads it. Call after ``check_ply``, which has
    checked the header against the file size.
    """
    with open(path, "rb") as f:
        layout = _ply_layout(f.read(1 << 16))
        if layout is None:
            return None
        fmt, count, fields, body = layout
        types = dict(fields)
        if (any(types.get(k) not in _FLOATS for k in "xyz")
                or len({types.get(k) for k in ("red", "green", "blue")}) != 1
                or types.get("red") not in _COLOR_TYPES):
            return None
        color_type = _COLOR_TYPES[types["red"]]
        order = {"binary_little_endian": "<", "binary_big_endian": ">"}.get(fmt, "")
        f.seek(body)
        if order:
            dtype = np.dtype([(name, order + _PLY_NUMPY[t]) for name, t in fields])
            data = f.read(count * dtype.itemsize)
            if len(data) < count * dtype.itemsize:
                return None                      # check_ply has said so already
            rows = np.frombuffer(data, dtype=dtype, count=count)
            cols = {name: rows[name] for name, _ in fields}
        elif fmt == "ascii" and color_type is np.uint16:
            # check_ply has checked that the rows hold this many numbers
            text = b" ".join(b" ".join(f.readline().split()[:len(fields)])
                             for _ in range(count))
            try:
                table = np.array(text.split(), dtype=np.float64).reshape(count, len(fields))
            except ValueError:
                return None
            rgb = table[:, [i for i, (name, _) in enumerate(fields)
                            if name in ("red", "green", "blue")]]
            if (rgb < 0).any() or (rgb > 65535).any() or (rgb != np.rint(rgb)).any():
                raise InputError(path, "ushort colors must be whole numbers from 0 to 65535")
            cols = {name: table[:, i].astype(_PLY_NUMPY[t]) for i, (name, t) in enumerate(fields)}
        else:
            return None
    points = np.column_stack([cols[k].astype(np.float64) for k in "xyz"])
    colors = np.column_stack([cols[k].astype(color_type) for k in ("red", "green", "blue")])
    return points, colors


def _read_open3d(path: Path) -> Cloud:
    if path.suffix.lower() == ".ply":
        check_ply(path)  # header against body and file size, before open3d allocates
        direct = _read_direct_ply(path)
        if direct is not None:
            return _from_file(path, direct[0], _colors_unit(direct[1]))
    o3d = import_open3d()

    with native_output() as said:
        try:
            pc = o3d.t.io.read_point_cloud(str(path))
        except RuntimeError as e:  # open3d raises for some unreadable files
            said.append(str(e).strip().splitlines()[-1] if str(e).strip() else "")
            pc = None
    if pc is None:
        raise InputError(path, f"not a readable point cloud{quote_native(said)}")
    if "positions" not in pc.point or pc.point.positions.shape[0] == 0:
        if said:
            raise InputError(path, f"not a readable point cloud{quote_native(said)}")
        raise InputError(path, "empty cloud (no points)")
    points = pc.point.positions.numpy().astype(np.float64)
    colors = _colors_unit(pc.point.colors.numpy()) if "colors" in pc.point else None
    if colors is not None and colors.ndim == 2 and colors.shape[1] > 3:  # RGBA
        colors = colors[:, :3]
    return _from_file(path, points, colors)


def _from_file(path: Path, points: np.ndarray, colors: np.ndarray | None) -> Cloud:
    """A cloud as read from ``path``, in the camera frame and validated."""
    finite = np.isfinite(points).all(axis=1)
    if path.suffix.lower() == ".ply" and finite.any() and np.median(points[finite, 2]) < 0:
        # librealsense >= 2.19 exports (x, -y, -z): OpenGL's x right, y up, looking down -z.
        # Rotating 180 deg about x brings it back to the camera frame (x right, y down,
        # z forward) and keeps the frame right-handed.
        points = points * np.array([1.0, -1.0, -1.0])
    return _validated(path, points, colors)


#: empty frames in a row a bag's playback may return before the reader gives up: librealsense's
#: playback thread drops frames when the reader falls behind (a loaded machine), and open3d's
#: RSBagReader then hands back an empty frame before the end of the file
MAX_EMPTY_FRAMES = 20


def _read_bag(path: Path, frames: int = 1) -> tuple[Cloud, FrameStats]:
    """The first ``frames`` frames of a RealSense bag, averaged per pixel
    (:func:`spcp.ingest.frames.average_stack`) and back-projected with the recorded
    intrinsics.

    open3d's RSBagReader aligns depth to the color stream (rs2::align to color), so the
    intrinsics it reports are the color camera's and both images share its pixel grid.
    """
    o3d = import_open3d()

    reader = o3d.t.io.RSBagReader()
    with native_output() as said:
        try:
            opened = reader.open(str(path))
        except RuntimeError:
            opened = False
    if not opened:
        raise InputError(path, f"not a readable RealSense bag{quote_native(said)}")
    depths: list[np.ndarray] = []
    colors: list[np.ndarray] = []
    try:
        with native_output() as said:
            meta = reader.metadata
            empty = 0
            while len(depths) < max(1, frames) and not reader.is_eof():
                frame = reader.next_frame()
                if frame.is_empty():     # playback fell behind the reader: a dropped frame
                    empty += 1
                    if empty > MAX_EMPTY_FRAMES:
                        break
                    continue
                empty = 0
                depth = np.asarray(frame.depth)
                depths.append(depth.reshape(depth.shape[0], depth.shape[1]) if depth.size
                              else depth)
                colors.append(np.asarray(frame.color))
    except RuntimeError:
        raise InputError(path, f"not a readable RealSense bag{quote_native(said)}") from None
    finally:
        with native_output():
            reader.close()
    if not depths or depths[0].size == 0:
        raise InputError(path, "bag holds no depth frame")
    for depth, color in zip(depths, colors):
        if color.ndim != 3 or color.shape[:2] != depths[0].shape or depth.shape != depths[0].shape:
            raise InputError(path, "bag holds no color frame aligned to its depth frame")
    k = np.asarray(meta.intrinsics.intrinsic_matrix, dtype=np.float64)
    fx, fy, cx, cy = k[0, 0], k[1, 1], k[0, 2], k[1, 2]
    # zero depth = no measurement; only pixels measured in some frame enter the stack
    seen = np.flatnonzero(np.any([d.ravel() > 0 for d in depths], axis=0))
    z = np.stack([d.ravel()[seen] for d in depths]).astype(np.float64) / float(meta.depth_scale)
    rgb = np.stack([_colors_unit(c[..., :3].reshape(-1, 3)[seen]) for c in colors])
    avg = average_stack(z, rgb)
    v, u = np.divmod(seen[avg.keep], depths[0].shape[1])
    zk = avg.depth_m[avg.keep]
    points = np.column_stack([(u - cx) * zk / fx, (v - cy) * zk / fy, zk])
    vf, uf = np.divmod(seen[avg.fringe], depths[0].shape[1])
    zf = avg.fringe_depth_m[avg.fringe]
    fringe = np.column_stack([(uf - cx) * zf / fx, (vf - cy) * zf / fy, zf])
    return _with_fringe(_validated(path, points, avg.colors[avg.keep]), fringe), avg.stats


def load_cloud_frames(paths: str | os.PathLike | list, frames: int = DEFAULT_FRAMES
                      ) -> tuple[Cloud, FrameStats]:
    """One cloud from several frames of a still part: a RealSense bag (its first ``frames``
    frames) or a list of cloud files, one frame each (the first ``frames`` of them), averaged
    per pixel with outliers rejected (:mod:`spcp.ingest.frames`). A single cloud file is read
    as it is (one frame).

    Returns:
        The averaged cloud and its :class:`~spcp.ingest.frames.FrameStats`.

    Raises:
        InputError: as :func:`load_cloud`, naming the file; frames of different formats.
    """
    if isinstance(frames, bool) or not isinstance(frames, (int, np.integer)) or frames < 1:
        raise InputError("frames", f"must be a whole number >= 1, got {frames!r}")
    files = [Path(p) for p in paths] if isinstance(paths, (list, tuple)) else [Path(paths)]
    if len(files) == 1:
        p = files[0]
        if p.suffix.lower() == ".bag":
            return _read_bag(_checked(p), int(frames))
        cloud = load_cloud(p)
        return cloud, single_frame(len(cloud), float(np.median(cloud.points_m[:, 2])))
    files = files[:int(frames)]
    if any(p.suffix.lower() == ".bag" for p in files):
        raise InputError(files[0], "a bag holds its own frames; give one bag, not several")
    clouds = [load_cloud(p) for p in files]
    behind = [p for p, c in zip(files, clouds) if (c.points_m[:, 2] <= 0).any()]
    if behind:
        raise InputError(behind[0], "frame has points at or behind the camera (z <= 0); "
                                    "frames are matched by their pixel rays")
    if len(clouds) == 1:
        c = clouds[0]
        return c, single_frame(len(c), float(np.median(c.points_m[:, 2])))
    rays, depth, cols = pixel_stacks([c.points_m for c in clouds], [c.colors for c in clouds])
    avg = average_stack(depth, cols)
    zk = avg.depth_m[avg.keep]
    points = np.column_stack([rays[avg.keep] * zk[:, None], zk])
    zf = avg.fringe_depth_m[avg.fringe]
    fringe = np.column_stack([rays[avg.fringe] * zf[:, None], zf])
    return _with_fringe(_validated(files[0], points, avg.colors[avg.keep]), fringe), avg.stats


def _with_fringe(cloud: Cloud, fringe_m: np.ndarray) -> Cloud:
    """``cloud`` with the averaged frames' fringe pixels (:attr:`Cloud.fringe_m`) beside it."""
    return replace(cloud, fringe_m=np.ascontiguousarray(fringe_m, dtype=np.float64))


def _checked(p: Path) -> Path:
    """The path of a cloud file that exists, has a known suffix and can be read."""
    st = input_stat(p, "a point cloud")
    if p.suffix.lower() not in CLOUD_SUFFIXES:
        raise InputError(p, f"unsupported cloud format '{p.suffix}' "
                            f"(use {', '.join(CLOUD_SUFFIXES)})")
    if st.st_size == 0:
        raise InputError(p, "empty file")
    if st.st_size > MAX_CLOUD_BYTES and p.suffix.lower() != ".bag":  # a bag: its first frame
        raise InputError(p, f"too large for a point cloud ({st.st_size} bytes, limit "
                            f"{MAX_CLOUD_BYTES})")
    try:
        with open(p, "rb") as f:
            f.read(1)
    except OSError as e:
        raise InputError(p, f"cannot read ({describe_os_error(e)})") from None
    return p


def load_cloud(path: str | os.PathLike) -> Cloud:
    """Load a colored point cloud.

    Args:
        path: ``.ply`` / ``.pcd`` / ``.xyzrgb`` / ``.pts`` (read by open3d) or a RealSense
            ``.bag`` (first frame, zero-depth pixels dropped; :func:`load_cloud_frames`
            averages several).

    Returns:
        The cloud: ``points_m`` (N, 3) float64 metres in the camera frame, ``colors`` (N, 3)
        float64 in [0, 1].

    Raises:
        InputError: missing file, unreadable or empty cloud, no colors, NaN/inf coordinates.
    """
    p = _checked(Path(path))
    return _read_bag(p)[0] if p.suffix.lower() == ".bag" else _read_open3d(p)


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
    with atomic_path(path, count=len(points)) as tmp:  # read back: open3d may report a
        with native_output() as said:                  # 0-byte file on a full disk as written
            ok = o3d.t.io.write_point_cloud(str(tmp), pc, write_ascii=False)
        if not ok:
            raise OSError(f"{path}: open3d could not write the cloud{quote_native(said)}")
