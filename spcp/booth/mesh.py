"""The booth paints a mesh workpiece (a CAD part): its true physics on the part's surface.

:func:`paint_mesh` places a :class:`spcp.ingest.mesh.Mesh` (camera frame, metres) in the
booth, scans it with the booth's camera before and after spraying trajectories on it with the
booth's true gun (:mod:`spcp.booth.deposition`: the elliptical three-Gaussian cone, transfer
loss, each spraying's flow / position / tilt errors) and writes an ``spcp-capture/1`` folder
with ``truth.npz``, so that ``spcp score``, ``spcp booth paint`` (again, on the same
workpiece), ``spcp simulate`` and the closed loop use it like any booth capture.

What differs from the plates and the lure:

- the part's faces are flat-shaded (a CAD part's edges are sharp; a box's corner normal is
  not the mean of its three faces), wound outward for a closed solid and toward the camera for
  an open shell (:mod:`spcp.ingest.mesh`);
- the paint needs a line of sight: every (surface point, nozzle pose) pair the cone reaches is
  ray-cast against the part (open3d ``RaycastingScene``), so the back of a part, the inside of
  a solid and a shell's faces behind other faces stay bare (:func:`sight_test`);
- the base coat is uniform (a coat name of the booth, white by default): the booth renders
  spectra, and a mesh's vertex colors have none;
- the answer sheet also holds the film on the whole surface, hidden faces included, sampled
  at the capture's spacing (``all_surface_m``, ``all_normals``, ``all_layers_um``).

The mesh goes into the capture as ``workpiece_mesh.ply`` (metres, oriented), named by
capture.json's ``"workpiece": {"mesh": ...}``.
"""
from __future__ import annotations

import os
import tempfile
from pathlib import Path
from typing import Any, Sequence

import numpy as np

from spcp._plumbing.errors import InputError
from spcp._plumbing.lazy_open3d import import_open3d
from spcp.booth import protocols, spectra
from spcp.booth.deposition import Sight, realize
from spcp.booth.generate import (camera_json, check_painting, layer_thickness_um, npz_bytes,
                                 step_rng, surface_colors)
from spcp.booth.paints import booth_paint
from spcp.booth.sensor import D435I, grid_step_px, raycasting_scene, scan, sense
from spcp.booth.workpieces import Workpiece
from spcp.ingest.capture import CaptureMeta, write_capture
from spcp.ingest.clouds import Cloud
from spcp.ingest.mesh import MESH_KEY, Mesh, sample_mesh
from spcp.physics.trajectory import Trajectory

#: the mesh file inside a mesh capture
MESH_FILE = "workpiece_mesh.ply"
#: default points per mesh capture
DEFAULT_POINTS = 6000


def mesh_workpiece(mesh: Mesh, *, name: str = "mesh") -> Workpiece:
    """The booth's :class:`~spcp.booth.workpieces.Workpiece` of a mesh: flat-shaded (three
    vertices per triangle), faces wound outward (closed) or toward the camera (a shell)."""
    tris = mesh.triangles
    n = mesh.face_normals
    if not mesh.closed:  # a shell: the side the camera at the origin sees
        centre = mesh.vertices_m[tris].mean(axis=1)
        away = np.einsum("ij,ij->i", n, centre) > 0
        tris = np.where(away[:, None], tris[:, ::-1], tris)
        n = np.where(away[:, None], -n, n)
    verts = mesh.vertices_m[tris].reshape(-1, 3)
    flat = np.arange(len(verts), dtype=np.int32).reshape(-1, 3)
    normals = np.repeat(n, 3, axis=0)
    lo, hi = verts.min(axis=0), verts.max(axis=0)
    return Workpiece(name, verts, flat, normals, 0.5 * (lo + hi), np.eye(3))


def sight_test(work: Workpiece, scene: Any = None) -> Sight:
    """A line-of-sight test on a workpiece's mesh (:data:`spcp.booth.deposition.Sight`): a
    ray from each point toward its nozzle that meets the part before the nozzle is blocked
    (the ray starts a hair off the surface, so its own face does not count)."""
    o3d = import_open3d()
    scene = scene if scene is not None else raycasting_scene(work)
    extent = float(np.linalg.norm(np.ptp(work.vertices_m, axis=0)))
    eps = 1e-5 * max(extent, 1e-3)

    def visible(points_m: np.ndarray, nozzle_m: np.ndarray) -> np.ndarray:
        d = nozzle_m - points_m
        dist = np.linalg.norm(d, axis=1)
        u = d / np.maximum(dist, 1e-300)[:, None]
        rays = np.concatenate([points_m + eps * u, u], axis=1).astype(np.float32)
        hit = scene.cast_rays(o3d.core.Tensor(rays), nthreads=1)["t_hit"].numpy()
        return np.asarray(~(hit < dist - 2 * eps))

    return visible


def mesh_bytes(mesh: Mesh) -> bytes:
    """The mesh as a binary PLY (double x y z, int faces): what :func:`load_mesh` reads."""
    v = np.ascontiguousarray(mesh.vertices_m, dtype="<f8")
    t = mesh.triangles.astype("<i4")
    head = ("ply\nformat binary_little_endian 1.0\ncomment spcp mesh workpiece, metres\n"
            f"element vertex {len(v)}\nproperty double x\nproperty double y\nproperty double z\n"
            f"element face {len(t)}\nproperty list uchar int vertex_indices\nend_header\n")
    faces = np.zeros(len(t), dtype=[("n", "u1"), ("i", "<i4", (3,))])
    faces["n"] = 3
    faces["i"] = t
    return head.encode("ascii") + v.tobytes() + faces.tobytes()


def _nominal_height_m(trajectory: Trajectory, surface_m: np.ndarray) -> float:
    """The median distance from the nozzle to the nearest surface point, to the cm (the
    nominal gun's calibration height recorded in capture.json)."""
    from scipy.spatial import cKDTree

    d, _ = cKDTree(surface_m).query(trajectory.position_m[trajectory.on], k=1)
    return float(np.clip(np.round(np.median(d), 2), 0.05, 0.40)) if len(d) else 0.16


def _csv_bytes(traj: Trajectory) -> bytes:
    with tempfile.TemporaryDirectory() as d:
        p = Path(d) / "t.csv"
        traj.to_csv(p)
        return p.read_bytes()


def paint_mesh(mesh: Mesh, trajectories: Sequence[Trajectory], paints: Sequence[str],
               out_dir: str | os.PathLike, *, coat: str = "white", seed: int = 0,
               points: int = DEFAULT_POINTS, capture_id: str = "mesh",
               stream_id: str | None = None,
               surfaces: tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray] | None = None
               ) -> Path:
    """Spray trajectories in order on a mesh part in the booth and write the capture.

    Args:
        mesh: the part, camera frame, metres (:func:`spcp.ingest.mesh.load_mesh`).
        trajectories, paints: one paint per trajectory, sprayed in order.
        out_dir: the new capture folder (must not exist or be empty).
        coat: the part's base coat (a booth coat: white, red, yellow, blue, green, black,
            orange, purple).
        seed: the booth's random streams (sprayings' errors, the scans, the sensor noise).
        points: about how many points the camera sees on the part.
        capture_id: the capture's id.
        stream_id: names the random streams (default ``capture_id``; a repainting of a
            capture uses that capture's, as ``spcp booth paint`` does for any capture).
        surfaces: reuse these scanned (pre points, pre normals, post points, post normals)
            instead of scanning again (repainting a capture's workpiece).

    Returns:
        The written folder.

    Raises:
        InputError: unknown paint or coat, trajectory/paint counts differ, an existing output
            folder, a part the camera does not see.
    """
    out = Path(out_dir)
    check_painting(trajectories, paints, out)
    if coat not in spectra.PATCHES:
        raise InputError("coat", f"unknown base coat {coat!r} (one of "
                                 f"{', '.join(spectra.PATCHES)})")
    for p in paints:
        booth_paint(p)
    sid = stream_id or capture_id
    work = mesh_workpiece(mesh)
    scene = raycasting_scene(work)
    if surfaces is None:
        try:
            step_px = grid_step_px(D435I, work, int(points))
        except ValueError:
            raise InputError(mesh.source, "the booth's camera (at the origin, looking along "
                                          "+z) does not see the part") from None
        pre = scan(D435I, work, step_px, step_rng(seed, "pre", sid), scene)
        post = scan(D435I, work, step_px, step_rng(seed, "post", sid), scene)
        pre_s, pre_n, post_s, post_n = pre.surface_m, pre.normals, post.surface_m, post.normals
    else:
        pre_s, pre_n, post_s, post_n = surfaces
    sight = sight_test(work, scene)
    sprayings = [realize(p, tr, step_rng(seed, "spray", sid if j == 0 else f"{sid}/pass{j + 1}"))
                 for j, (p, tr) in enumerate(zip(paints, trajectories))]
    thick = layer_thickness_um(sprayings, post_s, post_n, sight=sight)
    pre_rgb = surface_colors(coat, [], np.zeros((len(pre_s), 0)))
    base_rgb = surface_colors(coat, [], thick)
    painted_rgb = surface_colors(coat, sprayings, thick)
    noise = step_rng(seed, "sense", sid)
    pre_pts, pre8 = sense(D435I, pre_s, pre_rgb, noise)
    post_pts, post8 = sense(D435I, post_s, painted_rgb, noise)
    # the answer sheet's whole surface, hidden faces included (scoring only)
    spacing = float(np.sqrt(mesh.areas_m2.sum() / max(len(post_s), 100)))
    everywhere = sample_mesh(mesh, spacing_m=spacing, seed=seed, visible_only=False)
    all_layers = layer_thickness_um(sprayings, everywhere.points_m, everywhere.normals,
                                    sight=sight)
    arrays = {"thickness_um": thick.sum(axis=1), "layers_um": thick,
              "painted_rgb": painted_rgb, "base_rgb": base_rgb, "surface_m": post_s,
              "normals": post_n, "pre_rgb": pre_rgb, "pre_surface_m": pre_s,
              "pre_normals": pre_n, "all_surface_m": everywhere.points_m,
              "all_normals": everywhere.normals, "all_layers_um": all_layers,
              "flow_factor": np.float64(sprayings[0].flow_factor),
              "offset_m": sprayings[0].offset_m, "tilt": sprayings[0].tilt}
    extra_files = {"truth.npz": npz_bytes(arrays), MESH_FILE: mesh_bytes(mesh)}
    for j, tr in enumerate(trajectories[1:], start=2):
        extra_files[f"trajectory_pass{j}.csv"] = _csv_bytes(tr)
    height = _nominal_height_m(trajectories[0], post_s)
    meta = CaptureMeta(id=capture_id, paint=paints[-1], base=f"{coat} mesh part",
                       gun=protocols.nominal_gun(height),
                       extra={"camera": camera_json(D435I),
                              "booth": {"group": "mesh", "coat": coat, "seed": int(seed),
                                        "points": int(points), "truth": "truth.npz",
                                        "streams": sid,
                                        "paints": list(paints), "passes": len(paints)},
                              MESH_KEY: {"mesh": MESH_FILE, "units": "m"}})
    return write_capture(out, meta, Cloud(pre_pts, pre8 / 255.0),
                         Cloud(post_pts, post8 / 255.0), trajectories[0],
                         extra_files=extra_files)
