"""Triangle-mesh workpieces: a CAD part (STL, OBJ, OFF or a PLY with faces) sampled into a cloud.

A paint-line engineer has a CAD model of the part, not a capture. :func:`load_mesh` reads it
with open3d (in metres, or ``units="mm"`` / ``"cm"`` / ``"in"`` for CAD files in other
units), checks it (a missing or damaged file, no triangles, NaN vertices, an absurd size:
:class:`~spcp._plumbing.errors.InputError`), merges duplicated vertices and orients it: a
closed solid (every edge shared by two triangles) winds outward, an open shell is left as
wound and each of its faces is taken from the side the gun sees. :func:`sample_mesh` turns it
into surface points at a chosen spacing (open3d's Poisson-disk sampling, seeded), with
normals and base colors (uniform, or the mesh's vertex colors interpolated).

Hidden faces get no paint because **the sampling keeps only the surface the gun can see**: a
sampled point is kept when the straight line from it to the viewpoint (``view_from_m``, by
default the camera at the origin of the camera frame, the side every capture and every
optimization sprays from) crosses no other part of the mesh (open3d ``RaycastingScene``) and
its face turns toward the viewpoint. The back of a part, the inside of a closed solid and
the parts of a shell behind another part of it are not sampled, so the planner never paints
them; its normals point toward the gun's side. The booth, which paints the whole mesh with
its true physics, checks the line of sight from every surface point to every nozzle pose
(:mod:`spcp.booth.mesh`).
"""
from __future__ import annotations

import os
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from spcp._plumbing.errors import InputError
from spcp._plumbing.fileio import write_bytes
from spcp._plumbing.lazy_open3d import import_open3d
from spcp._plumbing.validate import check_ply, describe_os_error, input_stat
from spcp.ingest.clouds import native_output, quote_native

#: file suffixes read as meshes (a ``.ply`` is a mesh when its header declares faces)
MESH_SUFFIXES = (".stl", ".obj", ".off", ".ply")
#: length units of a mesh file, in metres
UNITS = {"m": 1.0, "cm": 1e-2, "mm": 1e-3, "in": 0.0254}
#: most triangles a mesh may have (a paint part, not a city)
MAX_TRIANGLES = 5_000_000
#: most bytes a mesh file may have
MAX_MESH_BYTES = 1 << 30
#: a part's bounding-box diagonal must lie within these, metres (a paint booth's parts)
EXTENT_LIMITS_M = (1e-3, 20.0)
#: most surface points a sampling may produce
MAX_SAMPLES = 2_000_000
#: capture.json's key naming a capture's workpiece mesh: ``{"mesh": FILE, "units": "m"}``
MESH_KEY = "workpiece"
#: the default distance between surface samples, m (a booth capture's plate: about 1.6 mm)
DEFAULT_SPACING_M = 0.002


@dataclass(frozen=True, eq=False)
class Mesh:
    """A triangle mesh in metres, oriented (see the module text).

    Attributes:
        vertices_m: (V, 3) float64, metres.
        triangles: (F, 3) int64 vertex indices (degenerate triangles removed).
        vertex_colors: (V, 3) float64 in [0, 1], or None.
        closed: whether every edge is shared by exactly two triangles (a solid; then the
            triangles wind outward).
        source: the file it came from (for messages).
    """

    vertices_m: np.ndarray
    triangles: np.ndarray
    vertex_colors: np.ndarray | None
    closed: bool
    source: str = "mesh"

    @property
    def face_normals(self) -> np.ndarray:
        """(F, 3) unit normals by the triangles' winding (outward for a closed mesh)."""
        v = self.vertices_m[self.triangles]
        n = np.cross(v[:, 1] - v[:, 0], v[:, 2] - v[:, 0])
        return np.asarray(n / np.maximum(np.linalg.norm(n, axis=1, keepdims=True), 1e-300))

    @property
    def areas_m2(self) -> np.ndarray:
        """(F,) triangle areas, m^2."""
        v = self.vertices_m[self.triangles]
        return np.asarray(0.5 * np.linalg.norm(np.cross(v[:, 1] - v[:, 0], v[:, 2] - v[:, 0]),
                                               axis=1))

    @property
    def extent_m(self) -> float:
        """The bounding box's diagonal, m."""
        return float(np.linalg.norm(np.ptp(self.vertices_m, axis=0)))

    def to_open3d(self) -> object:
        """The legacy ``open3d.geometry.TriangleMesh`` of this mesh."""
        o3d = import_open3d()
        m = o3d.geometry.TriangleMesh(o3d.utility.Vector3dVector(self.vertices_m),
                                      o3d.utility.Vector3iVector(self.triangles.astype(np.int32)))
        if self.vertex_colors is not None:
            m.vertex_colors = o3d.utility.Vector3dVector(self.vertex_colors)
        return m

    def scene(self) -> object:
        """An open3d ``RaycastingScene`` of the mesh (float32, as open3d casts)."""
        o3d = import_open3d()
        scene = o3d.t.geometry.RaycastingScene()
        scene.add_triangles(o3d.core.Tensor(self.vertices_m.astype(np.float32)),
                            o3d.core.Tensor(self.triangles.astype(np.uint32)))
        return scene


def ply_has_faces(path: str | os.PathLike[str]) -> bool:
    """Whether a PLY file's header declares at least one face (a mesh, not a cloud)."""
    try:
        with open(path, "rb") as f:
            head = f.read(1 << 16)
    except OSError:
        return False
    if not head.startswith(b"ply"):
        return False
    end = head.find(b"end_header")
    for line in head[:end if end >= 0 else len(head)].decode("ascii", "replace").splitlines():
        tok = line.split()
        if len(tok) >= 3 and tok[0] == "element" and tok[1] == "face":
            try:
                return int(tok[2]) > 0
            except ValueError:
                return True  # a damaged header: the mesh reader says so
    return False


def is_mesh_file(path: str | os.PathLike[str]) -> bool:
    """Whether ``path`` names a mesh (STL, OBJ, OFF, or a PLY with faces), not a cloud."""
    suffix = Path(path).suffix.lower()
    if suffix == ".ply":
        return ply_has_faces(path)
    return suffix in MESH_SUFFIXES


def _check_stl(path: Path, size: int) -> None:
    """Refuse a binary STL whose triangle count disagrees with its size (ASCII STL passes)."""
    try:
        with open(path, "rb") as f:
            head = f.read(84)
    except OSError as e:
        raise InputError(path, f"cannot read ({describe_os_error(e)})") from None
    if len(head) < 84:
        if head.lstrip().startswith(b"solid"):
            return
        raise InputError(path, f"damaged STL: {size} bytes, not even a header")
    n = int.from_bytes(head[80:84], "little")
    if size == 84 + 50 * n:
        if n > MAX_TRIANGLES:
            raise InputError(path, f"{n} triangles (limit {MAX_TRIANGLES})")
        return
    if head.lstrip().startswith(b"solid"):
        return  # ASCII STL
    raise InputError(path, f"damaged STL: the header claims {n} triangles ({84 + 50 * n} "
                           f"bytes), the file has {size}")


def _edges_closed(triangles: np.ndarray) -> bool:
    """Every undirected edge in exactly two triangles."""
    e = np.sort(np.concatenate([triangles[:, [0, 1]], triangles[:, [1, 2]],
                                triangles[:, [2, 0]]]), axis=1)
    _, counts = np.unique(e, axis=0, return_counts=True)
    return bool(len(counts) and np.all(counts == 2))


def _signed_volume(v: np.ndarray, t: np.ndarray) -> float:
    p = v[t]
    return float(np.einsum("ij,ij->i", p[:, 0], np.cross(p[:, 1], p[:, 2])).sum() / 6.0)


def mesh_from_arrays(vertices_m: np.ndarray, triangles: np.ndarray,
                     vertex_colors: np.ndarray | None = None, *, source: str = "mesh") -> Mesh:
    """A checked, oriented :class:`Mesh` from arrays (metres).

    Duplicated vertices are merged (an STL stores three per triangle), degenerate and
    repeated triangles dropped; a closed mesh is wound consistently and outward.

    Raises:
        InputError: (source, problem) for no triangles, bad indices, non-finite vertices or
            colors, or a size outside :data:`EXTENT_LIMITS_M`.
    """
    v = np.asarray(vertices_m, dtype=np.float64)
    t = np.asarray(triangles)
    if v.ndim != 2 or v.shape[1] != 3 or len(v) < 3:
        raise InputError(source, f"a mesh needs (V, 3) vertices, got {v.shape}")
    if t.ndim != 2 or t.shape[1] != 3 or len(t) == 0:
        raise InputError(source, "the mesh has no triangles (a point cloud? give it as a "
                                 "cloud)")
    if len(t) > MAX_TRIANGLES:
        raise InputError(source, f"{len(t)} triangles (limit {MAX_TRIANGLES})")
    if not np.issubdtype(t.dtype, np.integer) or t.min() < 0 or t.max() >= len(v):
        raise InputError(source, "triangle vertex indices out of range")
    if not np.all(np.isfinite(v)):
        raise InputError(source, f"{int((~np.isfinite(v).all(axis=1)).sum())} vertices have "
                                 f"NaN or infinite coordinates")
    colors = None
    if vertex_colors is not None and len(vertex_colors):
        colors = np.asarray(vertex_colors, dtype=np.float64)[:, :3]
        if colors.shape != v.shape or not np.all(np.isfinite(colors)) \
                or colors.min() < 0 or colors.max() > 1:
            raise InputError(source, "vertex colors must be (V, 3) in [0, 1]")
    extent = float(np.linalg.norm(np.ptp(v[np.unique(t)], axis=0)))
    lo, hi = EXTENT_LIMITS_M
    if not lo <= extent <= hi:
        hint = (" (a CAD file in millimetres? give units='mm')" if extent > hi
                else " (in metres already? check the units)")
        raise InputError(source, f"the part is {extent:.4g} m across, outside {lo:g}-{hi:g} m"
                                 f"{hint}")
    # merge vertices that coincide (to 1e-9 of the part's size): STL repeats them per face
    key = np.round(v / (extent * 1e-9)).astype(np.int64)
    _, first, inverse = np.unique(key, axis=0, return_index=True, return_inverse=True)
    inverse = inverse.reshape(-1)
    v = v[first]
    colors = colors[first] if colors is not None else None
    t = inverse[t]
    ok = (t[:, 0] != t[:, 1]) & (t[:, 1] != t[:, 2]) & (t[:, 2] != t[:, 0])
    p = v[t]
    area2 = np.linalg.norm(np.cross(p[:, 1] - p[:, 0], p[:, 2] - p[:, 0]), axis=1)
    ok &= area2 > (extent * 1e-9) ** 2
    t = t[ok]
    if len(t) == 0:
        raise InputError(source, "every triangle of the mesh is degenerate")
    _, keep = np.unique(np.sort(t, axis=1), axis=0, return_index=True)
    t = t[np.sort(keep)]
    closed = _edges_closed(t)
    if closed:
        t = _wind_consistently(v, t)
        if _signed_volume(v, t) < 0:
            t = t[:, ::-1]
    return Mesh(np.ascontiguousarray(v), np.ascontiguousarray(t, dtype=np.int64), colors,
                closed, source)


def _wind_consistently(v: np.ndarray, t: np.ndarray) -> np.ndarray:
    """The triangles of a closed mesh flipped so that neighbours traverse their shared edge in
    opposite directions (open3d's ``orient_triangles``; unchanged where it cannot)."""
    o3d = import_open3d()
    m = o3d.geometry.TriangleMesh(o3d.utility.Vector3dVector(v),
                                  o3d.utility.Vector3iVector(t.astype(np.int32)))
    with native_output():
        ok = m.orient_triangles()
    return np.asarray(m.triangles, dtype=np.int64) if ok else t


def load_mesh(path: str | os.PathLike[str], *, units: str = "m") -> Mesh:
    """Read a triangle mesh file (STL, OBJ, OFF, PLY with faces) with open3d.

    Args:
        path: the file.
        units: the file's length unit, a key of :data:`UNITS` (``"mm"`` for most CAD).

    Raises:
        InputError: (path, problem) for a missing, unreadable, damaged or empty file, a
            mesh without triangles, NaN vertices, an absurd size, unknown units.
    """
    p = Path(path)
    if units not in UNITS:
        raise InputError("units", f"unknown units {units!r} (one of {', '.join(UNITS)})")
    st = input_stat(p, "a mesh file")
    suffix = p.suffix.lower()
    if suffix not in MESH_SUFFIXES:
        raise InputError(p, f"not a mesh file suffix (one of {', '.join(MESH_SUFFIXES)})")
    if st.st_size > MAX_MESH_BYTES:
        raise InputError(p, f"{st.st_size} bytes (limit {MAX_MESH_BYTES})")
    if st.st_size == 0:
        raise InputError(p, "empty file")
    if suffix == ".ply":
        check_ply(p)
    elif suffix == ".stl":
        _check_stl(p, st.st_size)
    o3d = import_open3d()
    with native_output() as said:
        try:
            m = o3d.io.read_triangle_mesh(str(p), enable_post_processing=False,
                                          print_progress=False)
        except RuntimeError as e:
            said.append(str(e).strip().splitlines()[-1] if str(e).strip() else "")
            m = None
    if m is None:
        raise InputError(p, f"not a readable mesh{quote_native(said)}")
    v = np.asarray(m.vertices, dtype=np.float64)
    t = np.asarray(m.triangles, dtype=np.int64)
    if len(t) == 0:
        what = "no triangles (a point cloud? give it as a cloud)" if len(v) else \
            "no triangles: not a readable mesh"
        raise InputError(p, f"{what}{quote_native(said)}")
    colors = np.asarray(m.vertex_colors, dtype=np.float64) if m.has_vertex_colors() else None
    return mesh_from_arrays(v * UNITS[units], t, colors, source=str(p))


@dataclass(frozen=True, eq=False)
class MeshSample:
    """Surface points of a mesh that the gun can see.

    Attributes:
        points_m: (N, 3) float64, metres.
        normals: (N, 3) unit normals of their faces, toward the viewpoint's side.
        colors: (N, 3) base colors in [0, 1].
        hidden: how many sampled points were dropped as hidden.
        view_from_m: (3,) the viewpoint, metres.
    """

    points_m: np.ndarray
    normals: np.ndarray
    colors: np.ndarray
    hidden: int
    view_from_m: np.ndarray

    def __len__(self) -> int:
        return len(self.points_m)


def visible_from(mesh: Mesh, points_m: np.ndarray, view_from_m: np.ndarray,
                 scene: object = None) -> np.ndarray:
    """(N,) bool: surface points whose straight line to ``view_from_m`` crosses no triangle
    of the mesh (other than where it starts: the ray leaves the surface by a hair)."""
    o3d = import_open3d()
    scene = scene if scene is not None else mesh.scene()
    p = np.asarray(points_m, dtype=np.float64)
    d = np.asarray(view_from_m, dtype=np.float64)[None] - p
    dist = np.linalg.norm(d, axis=1)
    u = d / np.maximum(dist, 1e-300)[:, None]
    eps = 1e-5 * max(mesh.extent_m, 1e-3)
    rays = np.concatenate([p + eps * u, u], axis=1).astype(np.float32)
    hit = scene.cast_rays(o3d.core.Tensor(rays), nthreads=1)["t_hit"].numpy()  # type: ignore
    return np.asarray(~(hit < dist - 2 * eps))


def face_normals_at(mesh: Mesh, points_m: np.ndarray, scene: object = None) -> np.ndarray:
    """(N, 3) the normal of the triangle nearest each point (outward for a closed mesh)."""
    o3d = import_open3d()
    scene = scene if scene is not None else mesh.scene()
    q = o3d.core.Tensor(np.asarray(points_m, dtype=np.float32))
    ids = scene.compute_closest_points(q)["primitive_ids"].numpy().astype(np.int64)  # type: ignore
    return mesh.face_normals[ids]


def normals_at(mesh: Mesh, points_m: np.ndarray, view_from_m=(0.0, 0.0, 0.0)) -> np.ndarray:
    """(N, 3) a cloud's normals from its part's mesh: the nearest face's, outward on a closed
    mesh, toward ``view_from_m`` on a shell (what :func:`sample_mesh` gives its points)."""
    p = np.asarray(points_m, dtype=np.float64)
    n = face_normals_at(mesh, p)
    if not mesh.closed:
        toward = np.asarray(view_from_m, dtype=np.float64)[None] - p
        n = np.where((np.einsum("ij,ij->i", n, toward) < 0)[:, None], -n, n)
    return n


def capture_mesh(folder: str | os.PathLike[str], extra: dict | None) -> Mesh | None:
    """The workpiece mesh a capture names (capture.json ``"workpiece": {"mesh": FILE,
    "units": ...}``, a file in the capture folder), or None when it names none.

    Raises:
        InputError: a bad entry or an unreadable mesh file.
    """
    entry = (extra or {}).get(MESH_KEY)
    if entry is None:
        return None
    where = Path(folder) / "capture.json"
    if not isinstance(entry, dict) or not isinstance(entry.get("mesh"), str):
        raise InputError(where, f"'{MESH_KEY}' must be {{\"mesh\": FILE, \"units\": \"m\"}}")
    name = entry["mesh"]
    if Path(name).name != name or name.startswith("."):
        raise InputError(where, f"the workpiece mesh {name!r} must be a file in the capture "
                                f"folder")
    return load_mesh(Path(folder) / name, units=str(entry.get("units", "m")))


def sample_mesh(mesh: Mesh, *, spacing_m: float, view_from_m=(0.0, 0.0, 0.0),
                base_rgb=None, seed: int = 0, visible_only: bool = True) -> MeshSample:
    """Surface points of a mesh at about ``spacing_m`` apart, those the gun can see.

    Points are Poisson-disk samples of the whole surface (open3d, seeded: the same seed and
    mesh give the same points), as many as a hexagonal packing at ``spacing_m`` puts on the
    mesh's area; those hidden from ``view_from_m`` are dropped (the module text).

    Args:
        mesh: the part (:func:`load_mesh`).
        spacing_m: distance between neighbouring points, metres.
        view_from_m: (3,) the gun's side: the viewpoint the visibility is judged from,
            metres (default the camera at the origin).
        base_rgb: (3,) a uniform base color in [0, 1]; None: the mesh's vertex colors, or
            light grey (0.8) without them.
        seed: the sampling's seed.
        visible_only: False keeps the hidden points too (normals still by the faces'
            winding; for tests and the booth's answer sheet).

    Raises:
        InputError: a spacing that gives too many or too few points, a viewpoint inside the
            part's bounding box, a bad base color, or no visible point.
    """
    o3d = import_open3d()
    view = np.asarray(view_from_m, dtype=np.float64).reshape(-1)
    if view.shape != (3,) or not np.all(np.isfinite(view)):
        raise InputError("view_from", f"expected a finite (3,) point, got {view_from_m!r}")
    lo, hi = mesh.vertices_m.min(axis=0), mesh.vertices_m.max(axis=0)
    if visible_only and np.all(view > lo) and np.all(view < hi):
        raise InputError("view_from", f"the viewpoint {view.tolist()} m lies inside the "
                                      f"part's bounding box; place the part in front of the "
                                      f"camera (the camera frame) or give view_from")
    if not (np.isfinite(spacing_m) and spacing_m > 0):
        raise InputError("spacing", f"must be > 0, got {spacing_m}")
    area = float(mesh.areas_m2.sum())
    n = int(np.ceil(area / (spacing_m ** 2 * np.sqrt(3.0) / 2.0)))
    if n > MAX_SAMPLES:
        raise InputError("spacing", f"{spacing_m:g} m on {area:.4g} m^2 gives {n} points "
                                    f"(limit {MAX_SAMPLES}); give a coarser spacing")
    if n < 10:
        raise InputError("spacing", f"{spacing_m:g} m gives only {n} points on the part's "
                                    f"{area:.4g} m^2; give a finer spacing")
    if base_rgb is not None:
        c = np.asarray(base_rgb, dtype=np.float64).reshape(-1)
        if c.shape != (3,) or not np.all(np.isfinite(c)) or c.min() < 0 or c.max() > 1:
            raise InputError("base_color", f"expected three values in [0, 1], got {base_rgb!r}")
    m = mesh.to_open3d()
    m.compute_triangle_normals()  # type: ignore[attr-defined]
    o3d.utility.random.seed(int(seed))
    with native_output():
        pc = m.sample_points_poisson_disk(n, init_factor=5,  # type: ignore[attr-defined]
                                          use_triangle_normal=True)
    pts = np.asarray(pc.points, dtype=np.float64)
    scene = mesh.scene()
    # the face normal of each sample, from its nearest triangle (float64, by the winding)
    nrm = face_normals_at(mesh, pts, scene)
    if base_rgb is not None:
        colors = np.broadcast_to(np.asarray(base_rgb, dtype=np.float64), pts.shape).copy()
    elif mesh.vertex_colors is not None and pc.has_colors():
        colors = np.clip(np.asarray(pc.colors, dtype=np.float64), 0.0, 1.0)
    else:
        colors = np.full(pts.shape, 0.8)
    toward = view[None] - pts
    facing = np.einsum("ij,ij->i", nrm, toward) > 0
    if not mesh.closed:  # a shell is seen from the viewpoint's side
        nrm = np.where(facing[:, None], nrm, -nrm)
        facing = np.ones(len(pts), dtype=bool)
    keep = facing & visible_from(mesh, pts, view, scene)
    if not visible_only:
        keep = np.ones(len(pts), dtype=bool)
    if not keep.any():
        raise InputError(mesh.source, f"no surface point is visible from {view.tolist()} m")
    return MeshSample(pts[keep], nrm[keep], colors[keep], int((~keep).sum()), view)


def save_stl(path: str | os.PathLike[str], mesh: Mesh, *, units: str = "m") -> Path:
    """Write a mesh as a binary STL (atomically), its lengths in ``units``.

    Returns:
        The path written.
    """
    if units not in UNITS:
        raise InputError("units", f"unknown units {units!r} (one of {', '.join(UNITS)})")
    v = mesh.vertices_m[mesh.triangles] / UNITS[units]
    rec = np.zeros(len(v), dtype=[("n", "<f4", (3,)), ("v", "<f4", (3, 3)), ("a", "<u2")])
    rec["n"] = mesh.face_normals
    rec["v"] = v
    head = b"spcp mesh".ljust(80, b" ")
    data = head + np.uint32(len(v)).tobytes() + rec.tobytes()
    write_bytes(Path(path), data)
    return Path(path)
