"""spcp.ingest.capture: cloud loading (ply, pcd, bag, librealsense PLY), validation, writing, normals."""
from __future__ import annotations

import json
import struct
from pathlib import Path

import numpy as np
import pytest
from conftest import REALSENSE
from hostile_files import write_binary_ply

from spcp._plumbing.errors import InputError
from spcp.ingest.capture import load_capture, write_capture
from spcp.ingest.clouds import Cloud, load_cloud, save_cloud
from spcp.ingest.normals import estimate_normals


def _ply_header(n, fmt="ascii", colors=True, faces=0, normals=False, comment=None,
                ctype="uchar"):
    lines = ["ply", f"format {fmt} 1.0"]
    if comment:
        lines.append(f"comment {comment}")
    lines += [f"element vertex {n}", "property float32 x", "property float32 y",
              "property float32 z"]
    if normals:
        lines += ["property float32 nx", "property float32 ny", "property float32 nz"]
    if colors:
        lines += [f"property {ctype} red", f"property {ctype} green", f"property {ctype} blue"]
    if faces:
        lines += [f"element face {faces}", "property list uchar int vertex_indices"]
    return ("\n".join(lines + ["end_header"]) + "\n").encode()


def _grid_cloud(rng, n_side=20, z=0.4):
    g = np.linspace(-0.05, 0.05, n_side)
    x, y = np.meshgrid(g, g)
    pts = np.column_stack([x.ravel(), y.ravel(), z + 0.01 * x.ravel()])
    rgb = rng.integers(0, 256, (len(pts), 3), dtype=np.uint8)
    return pts.astype(np.float32), rgb, n_side


def _grid_faces(n_side):
    faces = []
    for r in range(n_side - 1):
        for c in range(n_side - 1):
            a, b, d = r * n_side + c, r * n_side + c + 1, (r + 1) * n_side + c
            faces += [(a, b, d + 1), (d + 1, d, a)]
    return faces


def write_librealsense_ply(path: Path, pts_cam: np.ndarray, rgb: np.ndarray, n_side: int,
                           *, binary: bool, flip: bool = True, normals: bool = False) -> None:
    """A PLY as librealsense's exporter writes it: (x, -y, -z) since SDK 2.19, with faces."""
    v = pts_cam * np.array([1, -1, -1], dtype=np.float32) if flip else pts_cam
    faces = _grid_faces(n_side)
    head = _ply_header(len(v), "binary_little_endian" if binary else "ascii", faces=len(faces),
                       normals=normals, comment="pointcloud saved from Realsense Viewer")
    nrm = np.tile(np.float32([0, 0, 1]), (len(v), 1))
    if binary:
        body = bytearray()
        for i in range(len(v)):
            body += struct.pack("<3f", *v[i])
            if normals:
                body += struct.pack("<3f", *nrm[i])
            body += struct.pack("<3B", *rgb[i])
        for f in faces:
            body += struct.pack("<B3i", 3, *f)
        path.write_bytes(head + bytes(body))
    else:
        rows = [" ".join([*(repr(float(c)) for c in v[i]),
                          *((repr(float(c)) for c in nrm[i]) if normals else ()),
                          *(str(int(c)) for c in rgb[i])]) for i in range(len(v))]
        rows += [f"3 {a} {b} {c}" for a, b, c in faces]
        path.write_bytes(head + ("\n".join(rows) + "\n").encode())


# --------------------------------------------------------------------------- real captures
@pytest.mark.skipif(not (REALSENSE / "green_object_0p2m.ply").exists(),
                    reason="shared RealSense data not present")
def test_real_ply_keeps_its_colored_points():
    cloud = load_cloud(REALSENSE / "green_object_0p2m.ply")
    assert cloud.points_m.shape == (6905, 3) and cloud.colors.shape == (6905, 3)
    assert cloud.points_m.dtype == np.float64 and cloud.colors.dtype == np.float64
    assert 0.19 < cloud.points_m[:, 2].min() and cloud.points_m[:, 2].max() < 0.22
    # the file's first vertex is "... 56 198 0": 8-bit colors divided by 255
    np.testing.assert_allclose(cloud.colors[0], np.array([56, 198, 0]) / 255.0)
    assert cloud.colors[:, 1].mean() > cloud.colors[:, 0].mean()  # a mostly green object


@pytest.mark.skipif(not (REALSENSE / "single_depth_color_640x480.bag").exists(),
                    reason="shared RealSense data not present")
def test_real_bag_back_projects_to_a_finite_colored_cloud(capfd):
    cloud = load_cloud(REALSENSE / "single_depth_color_640x480.bag")
    assert 280_000 < len(cloud) < 307_200          # ~300k of 640x480 pixels have depth
    assert np.isfinite(cloud.points_m).all()
    z = cloud.points_m[:, 2]
    assert z.min() > 0.1 and z.max() < 10.0 and 0.5 < np.median(z) < 3.0
    assert cloud.colors.min() >= 0 and cloud.colors.max() <= 1 and cloud.colors.std() > 0.02
    # Pinhole back-projection: re-projecting lands every point on a pixel centre.
    fx, fy, cx, cy = 613.20367431640625, 613.4193115234375, 319.9388427734375, 239.18299865722656
    u = fx * cloud.points_m[:, 0] / z + cx
    v = fy * cloud.points_m[:, 1] / z + cy
    assert np.abs(u - np.round(u)).max() < 1e-6 and np.abs(v - np.round(v)).max() < 1e-6
    assert u.min() > -0.5 and u.max() < 639.5 and v.min() > -0.5 and v.max() < 479.5
    # open3d's "File ... opened" chatter does not reach the terminal
    assert capfd.readouterr().out == ""


# --------------------------------------------------------------------------- librealsense PLY
@pytest.mark.parametrize("binary", [True, False], ids=["binary", "ascii"])
def test_librealsense_ply_export_loads_in_camera_frame(tmp_path, binary):
    rng = np.random.default_rng(1)
    pts, rgb, n_side = _grid_cloud(rng)
    path = tmp_path / "rs.ply"
    write_librealsense_ply(path, pts, rgb, n_side, binary=binary, normals=binary)
    cloud = load_cloud(path)
    np.testing.assert_allclose(cloud.points_m, pts, atol=1e-7)
    assert (cloud.points_m[:, 2] > 0).all()
    np.testing.assert_array_equal(np.rint(cloud.colors * 255).astype(int), rgb)


def test_pre_2_19_librealsense_export_with_positive_z_loads_unchanged(tmp_path):
    rng = np.random.default_rng(2)
    pts, rgb, n_side = _grid_cloud(rng)
    path = tmp_path / "old.ply"
    write_librealsense_ply(path, pts, rgb, n_side, binary=True, flip=False)
    np.testing.assert_allclose(load_cloud(path).points_m, pts, atol=1e-7)


# --------------------------------------------------------------------------- round trips
def test_save_cloud_round_trip_is_exact_in_position_and_8_bit_in_color(tmp_path):
    rng = np.random.default_rng(3)
    cloud = Cloud(rng.normal(0, 0.1, (500, 3)) + [0, 0, 0.4], rng.uniform(0, 1, (500, 3)))
    save_cloud(tmp_path / "c.ply", cloud)
    back = load_cloud(tmp_path / "c.ply")
    np.testing.assert_array_equal(back.points_m, cloud.points_m)
    assert np.abs(back.colors - cloud.colors).max() <= 0.5 / 255 + 1e-12
    assert [p.name for p in tmp_path.iterdir()] == ["c.ply"]  # no temporary left behind


def test_pcd_loads(tmp_path):
    import open3d as o3d

    rng = np.random.default_rng(4)
    pts = rng.normal(0, 0.1, (200, 3)) + [0, 0, 0.5]
    rgb = rng.integers(0, 256, (200, 3)) / 255.0
    pc = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(pts))
    pc.colors = o3d.utility.Vector3dVector(rgb)
    o3d.io.write_point_cloud(str(tmp_path / "c.pcd"), pc)
    cloud = load_cloud(tmp_path / "c.pcd")
    np.testing.assert_allclose(cloud.points_m, pts, atol=1e-6)   # pcd stores float32
    np.testing.assert_allclose(cloud.colors, rgb, atol=1e-12)


# --------------------------------------------------------------------------- bad clouds
def _nan_cloud(path):
    pts = np.full((10, 3), 0.4)
    pts[3, 1] = np.nan
    write_binary_ply(path, pts, np.full((10, 3), 128))  # save_cloud refuses NaN


def _inf_cloud(path):
    pts = np.full((10, 3), 0.4)
    pts[7, 2] = np.inf
    write_binary_ply(path, pts, np.full((10, 3), 128))  # save_cloud refuses NaN


BAD_CLOUDS = {
    "garbage": (lambda p: p.write_bytes(b"\x00\x13not a cloud" * 50), "not a readable"),
    "zero bytes": (lambda p: p.write_bytes(b""), "empty file"),
    "no points": (lambda p: p.write_bytes(_ply_header(0)), "empty cloud"),
    "no colors": (lambda p: p.write_bytes(_ply_header(2, colors=False)
                                          + b"0 0 0.4\n0 0.01 0.4\n"), "no colors"),
    "nan": (_nan_cloud, "NaN or infinite"),
    "inf": (_inf_cloud, "NaN or infinite"),
    "float colors > 1": (lambda p: p.write_bytes(_ply_header(1, ctype="float")
                                                 + b"0 0 0.4 2.0 0.5 0.5\n"), "outside [0, 1]"),
}


@pytest.mark.parametrize("case", BAD_CLOUDS, ids=list(BAD_CLOUDS))
def test_bad_cloud_raises_input_error_naming_the_file(tmp_path, capfd, case):
    make, problem = BAD_CLOUDS[case]
    path = tmp_path / "post.ply"
    make(path)
    capfd.readouterr()
    with pytest.raises(InputError) as e:
        load_cloud(path)
    assert e.value.path == str(path) and problem in e.value.problem
    assert capfd.readouterr().out == ""  # RPly / open3d warnings are swallowed


@pytest.mark.parametrize("name", ["missing.ply", "garbage.bag", "cloud.obj"])
def test_missing_bad_bag_and_unsupported_suffix(tmp_path, name):
    path = tmp_path / name
    if name != "missing.ply":
        path.write_bytes(b"xx" * 100)
    with pytest.raises(InputError) as e:
        load_cloud(path)
    assert e.value.path == str(path)


# --------------------------------------------------------------------------- normals
def test_normals_of_a_plate_and_a_sphere_face_the_camera():
    rng = np.random.default_rng(5)
    plate = np.column_stack([rng.uniform(-0.1, 0.1, (3000, 2)), np.full(3000, 0.35)])
    n = estimate_normals(plate)
    np.testing.assert_allclose(n, np.tile([0, 0, -1.0], (3000, 1)), atol=1e-9)
    # front half of a sphere of radius 0.1 centred 0.5 m ahead: outward normal = (p - c) / r
    d = rng.normal(size=(6000, 3))
    d /= np.linalg.norm(d, axis=1, keepdims=True)
    d = d[d[:, 2] < -0.2]
    centre = np.array([0.0, 0.0, 0.5])
    n = estimate_normals(centre + 0.1 * d)
    angle = np.degrees(np.arccos(np.clip(np.einsum("ij,ij->i", n, d), -1, 1)))
    assert np.percentile(angle, 99) < 3.0
    # oriented toward another point: flipped
    np.testing.assert_allclose(estimate_normals(plate, toward=(0, 0, 10)),
                               np.tile([0, 0, 1.0], (3000, 1)), atol=1e-9)


# --------------------------------------------------------------------------- capture folders
def test_capture_round_trip(small_capture):
    folder = small_capture(extra={"camera": {"model": "D435i"}})
    cap = load_capture(folder)
    assert cap.meta.id == "plate" and cap.meta.paint == "red"
    assert cap.meta.gun.radius_m == 0.04 and cap.meta.gun.beta == 2.0
    assert cap.meta.extra["camera"] == {"model": "D435i"}
    assert len(cap.pre) == len(cap.post) == 3600
    assert cap.trajectory.on_time_s() == pytest.approx(0.32 / 0.1)
    assert sorted(p.name for p in folder.iterdir()) == [
        "capture.json", "post.ply", "pre.ply", "trajectory.csv", "truth.npz"]
    assert not [p for p in folder.parent.iterdir() if p.name.startswith(".")]


def test_write_capture_never_overwrites(small_capture):
    folder = small_capture()
    cap = load_capture(folder)
    before = {p.name: p.read_bytes() for p in folder.iterdir()}
    with pytest.raises(InputError, match="never overwritten"):
        write_capture(folder, cap.meta, cap.pre, cap.post, cap.trajectory)
    assert {p.name: p.read_bytes() for p in folder.iterdir()} == before
    with pytest.raises(InputError):
        write_capture(folder.parent / "other", cap.meta, cap.pre, cap.post, cap.trajectory,
                      extra_files={"pre.ply": b"x"})
    assert not (folder.parent / "other").exists()
    assert sorted(p.name for p in folder.parent.iterdir()) == [folder.name]


def _edit_json(folder, **changes):
    path = folder / "capture.json"
    doc = json.loads(path.read_text())
    for k, v in changes.items():
        if v is None:
            doc.pop(k)
        else:
            doc[k] = v
    path.write_text(json.dumps(doc))


BAD_META = {
    "format": ({"format": "spcp-capture/0"}, "'format'"),
    "no id": ({"id": None}, "'id'"),
    "unknown paint": ({"paint": "mauve"}, "unknown paint"),
    "no gun": ({"gun": None}, "'gun'"),
    "bad gun": ({"gun": {"model": "beta", "rate_um_s": -1, "radius_m": 0.04, "height_m": 0.2}},
                "rate_um_s"),
}


@pytest.mark.parametrize("case", BAD_META, ids=list(BAD_META))
def test_bad_capture_json(small_capture, case):
    changes, problem = BAD_META[case]
    folder = small_capture()
    _edit_json(folder, **changes)
    with pytest.raises(InputError) as e:
        load_capture(folder)
    assert e.value.path == str(folder / "capture.json") and problem in e.value.problem


def test_missing_pieces_and_ambiguous_clouds(small_capture, tmp_path):
    with pytest.raises(InputError, match="no such capture folder"):
        load_capture(tmp_path / "nowhere")
    folder = small_capture()
    (folder / "capture.json").write_text("{not json")
    with pytest.raises(InputError, match="not valid JSON"):
        load_capture(folder)
    folder = small_capture()
    (folder / "trajectory.csv").unlink()
    with pytest.raises(InputError) as e:
        load_capture(folder)
    assert e.value.path == str(folder / "trajectory.csv")
    folder = small_capture()
    (folder / "pre.ply").rename(folder / "pre.pcd.bak")
    with pytest.raises(InputError) as e:
        load_capture(folder)
    assert e.value.path == str(folder / "pre.ply") and "no such file" in e.value.problem
    folder = small_capture()
    (folder / "post.pcd").write_bytes((folder / "post.ply").read_bytes())
    with pytest.raises(InputError, match="more than one post cloud"):
        load_capture(folder)


def test_palette_file_adds_a_paint(small_capture, tmp_path):
    from spcp.ingest.palette import load_palette

    folder = small_capture()
    _edit_json(folder, paint="Teal")
    with pytest.raises(InputError, match="unknown paint"):
        load_capture(folder)
    (tmp_path / "pal.json").write_text(json.dumps({"paints": {"teal": 8}}))
    assert load_capture(folder, load_palette(tmp_path / "pal.json")).meta.paint == "teal"


EAGER_SIMULATE = """
import sys
import open3d  # the plain import: open3d.visualization (plotly, dash) loaded eagerly
assert "dash" in sys.modules
from spcp import cli
sys.exit(cli.main(["simulate", sys.argv[1], "--out", sys.argv[2]]))
"""


def test_simulate_with_open3d_deferred_matches_the_eager_import(small_capture, tmp_path):
    """spcp._plumbing.lazy_open3d changes what is imported, never a result: the thickness of
    ``spcp simulate`` in a fresh process that defers open3d's viewer equals the one of a
    process that imported open3d the plain way."""
    import subprocess
    import sys

    folder = small_capture(kind="point", radius_meta_m=0.05)
    lazy = ("import sys; from spcp import cli; "
            "rc = cli.main(['simulate', sys.argv[1], '--out', sys.argv[2]]); "
            "assert 'open3d' in sys.modules and 'dash' not in sys.modules; sys.exit(rc)")
    runs = {"eager": EAGER_SIMULATE, "lazy": lazy}
    for name, code in runs.items():
        r = subprocess.run([sys.executable, "-c", code, str(folder), str(tmp_path / f"{name}.npy")],
                           capture_output=True, text=True, timeout=300)
        assert r.returncode == 0, r.stderr
    eager, lazy_t = np.load(tmp_path / "eager.npy"), np.load(tmp_path / "lazy.npy")
    assert (eager > 0).any() and eager.shape == lazy_t.shape
    np.testing.assert_allclose(lazy_t, eager, rtol=0, atol=1e-9)
    assert np.array_equal(lazy_t, eager)
