"""Mesh workpieces (spcp.ingest.mesh): reading STL / OBJ / PLY meshes, checks, orientation,
sampling at a spacing, and the hidden-face rule (only the surface the gun can see is kept),
on a closed box, a closed cylinder and an open channel."""
from __future__ import annotations

import numpy as np
import pytest

from spcp._plumbing.errors import InputError
from spcp.booth import cad
from spcp.ingest.mesh import (is_mesh_file, load_mesh, mesh_from_arrays, sample_mesh, save_stl,
                              visible_from)


def _ray_hits(orig: np.ndarray, dest: np.ndarray, tri: np.ndarray, eps: float) -> np.ndarray:
    """(N,) bool: the segment orig -> dest crosses a triangle (Moller-Trumbore, numpy), an
    independent reference for the visibility test; the first and last eps of it ignored."""
    d = dest - orig
    length = np.linalg.norm(d, axis=1)
    u = d / length[:, None]
    v0, v1, v2 = tri[:, 0], tri[:, 1], tri[:, 2]
    e1, e2 = v1 - v0, v2 - v0
    hit = np.zeros(len(orig), dtype=bool)
    for k in range(0, len(orig), 256):  # blocks of rays x all triangles
        o, w, L = orig[k:k + 256, None], u[k:k + 256, None], length[k:k + 256, None]
        p = np.cross(w, e2[None])
        det = np.einsum("rtj,tj->rt", p, e1)
        ok = np.abs(det) > 1e-15
        inv = np.where(ok, 1.0 / np.where(ok, det, 1.0), 0.0)
        s = o - v0[None]
        a = np.einsum("rtj,rtj->rt", s, p) * inv
        q = np.cross(s, e1[None])
        b = np.einsum("rtj,rtj->rt", np.broadcast_to(w, q.shape), q) * inv
        t = np.einsum("rtj,tj->rt", q, e2) * inv
        inside = ok & (a >= 0) & (b >= 0) & (a + b <= 1) & (t > eps) & (t < L - eps)
        hit[k:k + 256] = inside.any(axis=1)
    return hit


def test_box_keeps_the_faces_the_camera_sees_and_never_the_back():
    box = cad.box()
    assert box.closed
    s = sample_mesh(box, spacing_m=0.003)
    centre = box.vertices_m.mean(axis=0)
    # outward normals: every face's normal points away from the box's centre
    c = box.vertices_m[box.triangles].mean(axis=1)
    assert np.all(np.einsum("ij,ij->i", box.face_normals, c - centre) > 0)
    # the back face (the one whose outward normal points most away from the camera)
    n_back = box.face_normals[np.argmax(box.face_normals @ centre)]
    assert len(s) > 500 and s.hidden > len(s) // 2
    assert not np.any(s.normals @ n_back > 0.99)  # no sample on the back face
    assert np.all(np.einsum("ij,ij->i", s.normals, -s.points_m) > 0)  # all face the camera
    # the front face is sampled at about the spacing
    from scipy.spatial import cKDTree
    front = s.points_m[s.normals @ -n_back > 0.99]
    d, _ = cKDTree(front).query(front, k=2)
    assert 0.6 * 0.003 < np.median(d[:, 1]) < 1.4 * 0.003
    # the same seed gives the same points; another seed other points
    np.testing.assert_array_equal(sample_mesh(box, spacing_m=0.003).points_m, s.points_m)
    assert not np.array_equal(sample_mesh(box, spacing_m=0.003, seed=1).points_m, s.points_m)


def test_visibility_matches_an_independent_ray_test():
    for mesh in (cad.box(), cad.cylinder(), cad.channel(tilt_y_deg=30.0)):
        every = sample_mesh(mesh, spacing_m=0.006, visible_only=False)
        sub = slice(None, None, max(1, len(every) // 600))
        p = every.points_m[sub]
        eps = 1e-6
        d = -p / np.linalg.norm(p, axis=1, keepdims=True)
        blocked = _ray_hits(p + eps * d, np.zeros_like(p), mesh.vertices_m[mesh.triangles],
                            1e-6)
        mine = visible_from(mesh, p, np.zeros(3))
        agree = np.mean(mine == ~blocked)
        print(mesh.source, f"{len(p)} points, agreement {agree:.4f}")
        assert agree > 0.995  # float32 ray casting may differ at grazing edges


def test_cylinder_far_half_and_channel_shadow_stay_unsampled():
    cyl = cad.cylinder(center_m=(0.0, 0.0, 0.38))
    s = sample_mesh(cyl, spacing_m=0.003)
    # the side's far half (beyond the axis, seen from the camera) is never sampled
    side = np.abs(s.normals[:, 0]) < 0.5
    assert np.all(s.points_m[side, 2] < 0.38 + 1e-3)
    # a channel turned 30 degrees: its left flange hides a strip of its floor
    ch = cad.channel(tilt_y_deg=30.0)
    every = sample_mesh(ch, spacing_m=0.003, visible_only=False)
    seen = sample_mesh(ch, spacing_m=0.003)
    assert not ch.closed and 0 < seen.hidden < len(every)
    assert np.all(np.einsum("ij,ij->i", seen.normals, -seen.points_m) > 0)


def test_reading_stl_obj_and_ply_meshes(tmp_path):
    box = cad.box()
    save_stl(tmp_path / "box.stl", box, units="mm")
    m = load_mesh(tmp_path / "box.stl", units="mm")
    assert m.closed and len(m.triangles) == len(box.triangles)
    np.testing.assert_allclose(np.sort(m.vertices_m, axis=0), np.sort(box.vertices_m, axis=0),
                               atol=1e-6)
    # an OBJ of a tetrahedron, half its faces wound inward: oriented outward on reading
    v = np.array([[0, 0, 0.4], [0.05, 0, 0.4], [0, 0.05, 0.4], [0, 0, 0.45]])
    faces = [[1, 3, 2], [1, 2, 4], [1, 4, 3], [2, 3, 4]]  # 1-based, mixed winding
    obj = "\n".join([*(f"v {a} {b} {c}" for a, b, c in v), *(f"f {a} {b} {c}" for a, b, c in faces)])
    (tmp_path / "tet.obj").write_text(obj + "\n")
    t = load_mesh(tmp_path / "tet.obj")
    c = t.vertices_m.mean(axis=0)
    fc = t.vertices_m[t.triangles].mean(axis=1)
    assert t.closed and np.all(np.einsum("ij,ij->i", t.face_normals, fc - c) > 0)
    # a PLY mesh with vertex colors; a PLY cloud is not a mesh
    import open3d as o3d
    om = box.to_open3d()
    om.vertex_colors = o3d.utility.Vector3dVector(np.tile([0.2, 0.6, 0.4], (len(box.vertices_m), 1)))
    o3d.io.write_triangle_mesh(str(tmp_path / "box.ply"), om)
    assert is_mesh_file(tmp_path / "box.ply") and is_mesh_file(tmp_path / "box.stl")
    pm = load_mesh(tmp_path / "box.ply")
    s = sample_mesh(pm, spacing_m=0.004)
    np.testing.assert_allclose(s.colors, np.tile([0.2, 0.6, 0.4], (len(s), 1)), atol=0.01)
    s = sample_mesh(pm, spacing_m=0.004, base_rgb=(0.9, 0.1, 0.1))
    assert np.all(s.colors == [0.9, 0.1, 0.1])
    pc = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(box.vertices_m))
    o3d.io.write_point_cloud(str(tmp_path / "cloud.ply"), pc)
    assert not is_mesh_file(tmp_path / "cloud.ply")


def _file(d, name: str, data: bytes):
    (d / name).write_bytes(data)
    return d / name


@pytest.mark.parametrize("make, units, message", [
    (lambda d: d / "missing.stl", "m", "no such file"),
    (lambda d: _file(d, "empty.stl", b""), "m", "empty"),
    (lambda d: _file(d, "cut.stl", b"x" * 80 + (1000).to_bytes(4, "little") + b"\0" * 500),
     "m", "damaged STL"),
    (lambda d: _file(d, "junk.obj", b"hello\nworld\n"), "m", ""),
    (lambda d: _file(d, "pts.obj", b"v 0 0 0\nv 1 0 0\nv 0 1 0\n"), "m", "no triangles"),
    (lambda d: d / "box.stl", "m", "millimetres"),      # a CAD file in mm read as metres
    (lambda d: d / "box.stl", "furlong", "unknown units"),
])
def test_bad_meshes_raise_input_error(tmp_path, make, units, message):
    save_stl(tmp_path / "box.stl", cad.box(size_m=(0.6, 0.5, 0.4)), units="mm")
    with pytest.raises(InputError) as e:
        load_mesh(make(tmp_path), units=units)
    assert message in str(e.value)


def test_bad_arrays_and_sampling_raise_input_error():
    v = np.array([[0, 0, 0.4], [0.05, 0, 0.4], [0, 0.05, 0.4]], dtype=float)
    with pytest.raises(InputError, match="NaN"):
        mesh_from_arrays(np.vstack([v, [[np.nan, 0, 0]]]), np.array([[0, 1, 2], [0, 1, 3]]))
    with pytest.raises(InputError, match="out of range"):
        mesh_from_arrays(v, np.array([[0, 1, 5]]))
    with pytest.raises(InputError, match="degenerate"):
        mesh_from_arrays(np.vstack([v, v[:1]]), np.array([[0, 0, 1], [0, 3, 0]]))
    box = cad.box()
    with pytest.raises(InputError, match="inside"):
        sample_mesh(box, spacing_m=0.003, view_from_m=box.vertices_m.mean(axis=0))
    with pytest.raises(InputError, match="coarser"):
        sample_mesh(box, spacing_m=1e-5)
    with pytest.raises(InputError, match="base_color|three"):
        sample_mesh(box, spacing_m=0.003, base_rgb=(2, 0, 0))
