"""``spcp simulate``'s fast path gives the same numbers: clouds read without open3d, and only
the kd-tree of scipy.spatial.

Issue 12 asks ``spcp simulate`` for 10x the dense loop (benchmarks/bench_simulate.py). Binary
PLYs are read with numpy (no open3d import unless normals need it) and scipy.spatial's
``__init__`` is deferred (:mod:`spcp._plumbing.lazy_scipy`); both must leave every number as it
was, so each is checked against the path it replaced, bit for bit, on synthetic, booth and real
RealSense clouds.
"""
from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
from conftest import REALSENSE

import spcp.ingest.clouds as capture_mod
from spcp.ingest.capture import load_capture
from spcp.ingest.clouds import Cloud, load_cloud
from spcp.ingest.dataset import capture_thickness_um
from spcp.physics.trajectory import Trajectory


def _by_open3d(path: Path, monkeypatch) -> Cloud:
    with monkeypatch.context() as m:
        m.setattr(capture_mod, "_read_direct_ply", lambda p: None)
        return load_cloud(path)


def _ply(path: Path, fields: list[tuple[str, str, np.ndarray]], fmt: str = "binary_little_endian",
         tail: bytes = b"", tail_header: str = "") -> Path:
    """A PLY of one vertex element with these (type, name, values) scalar properties."""
    codes = {"float": "f4", "double": "f8", "uchar": "u1", "ushort": "u2", "int": "i4"}
    order = ">" if fmt == "binary_big_endian" else "<"
    n = len(fields[0][2])
    rows = np.zeros(n, dtype=[(name, order + codes[t]) for t, name, _ in fields])
    for _, name, values in fields:
        rows[name] = values
    head = "\n".join(["ply", f"format {fmt} 1.0", "comment made by test_simulate",
                      f"element vertex {n}", *[f"property {t} {name}" for t, name, _ in fields]])
    head += ("\n" + tail_header if tail_header else "") + "\nend_header\n"
    path.write_bytes(head.encode() + rows.tobytes() + tail)
    return path


def _xyz_rgb(n: int = 500, seed: int = 0, z: float = 0.3):
    rng = np.random.default_rng(seed)
    pts = np.column_stack([rng.uniform(-0.05, 0.05, (n, 2)), z + rng.normal(0, 1e-3, n)])
    return pts, rng.integers(0, 256, (n, 3))


LAYOUTS = {
    "double, as save_cloud writes": dict(xyz="double"),
    "float32": dict(xyz="float"),
    "big endian": dict(xyz="float", fmt="binary_big_endian"),
    "alpha and normals too": dict(xyz="float", extra=True),
    "faces after the vertices": dict(xyz="double", faces=True),
    "librealsense frame (z < 0)": dict(xyz="float", flip=True),
}


@pytest.mark.parametrize("layout", list(LAYOUTS))
def test_binary_ply_read_with_numpy_equals_open3d(tmp_path, monkeypatch, layout):
    o = LAYOUTS[layout]
    pts, rgb = _xyz_rgb()
    if o.get("flip"):
        pts = pts * np.array([1.0, -1.0, -1.0])
    fields = [(o["xyz"], k, pts[:, i]) for i, k in enumerate("xyz")]
    if o.get("extra"):
        fields += [("float", f"n{k}", np.full(len(pts), 0.5)) for k in "xyz"]
    fields += [("uchar", k, rgb[:, i]) for i, k in enumerate(("red", "green", "blue"))]
    if o.get("extra"):
        fields.append(("uchar", "alpha", np.full(len(pts), 200)))
    tail, tail_header = b"", ""
    if o.get("faces"):
        tail_header = "element face 1\nproperty list uchar int vertex_indices"
        tail = bytes([3]) + np.array([0, 1, 2], "<i4").tobytes()
    path = _ply(tmp_path / "c.ply", fields, o.get("fmt", "binary_little_endian"), tail,
                tail_header)
    assert capture_mod._read_direct_ply(path) is not None          # the numpy path took it
    mine, theirs = load_cloud(path), _by_open3d(path, monkeypatch)
    assert np.array_equal(mine.points_m, theirs.points_m)
    assert np.array_equal(mine.colors, theirs.colors)
    assert mine.points_m.dtype == theirs.points_m.dtype == np.float64


def test_other_plys_are_left_to_open3d(tmp_path):
    pts, rgb = _xyz_rgb(50)
    rgb_f = [("float", k, rgb[:, i] / 255) for i, k in enumerate(("red", "green", "blue"))]
    xyz = [("float", k, pts[:, i]) for i, k in enumerate("xyz")]
    rgb_u = [("uchar", k, rgb[:, i]) for i, k in enumerate(("red", "green", "blue"))]
    assert capture_mod._read_direct_ply(_ply(tmp_path / "f.ply", xyz + rgb_f)) is None
    assert capture_mod._read_direct_ply(_ply(tmp_path / "a.ply", xyz + rgb_u, "ascii")) is None
    assert capture_mod._read_direct_ply(_ply(tmp_path / "n.ply", xyz)) is None   # no colors
    other_first = _ply(tmp_path / "o.ply", xyz + rgb_u)
    other_first.write_bytes(other_first.read_bytes().replace(
        b"element vertex", b"element camera 0\nelement vertex", 1))
    assert capture_mod._read_direct_ply(other_first) is None


@pytest.mark.skipif(not (REALSENSE / "green_object_0p2m.ply").exists(),
                    reason="real RealSense captures not present")
def test_real_ascii_ply_still_reads_through_open3d(monkeypatch):
    path = REALSENSE / "green_object_0p2m.ply"
    assert capture_mod._read_direct_ply(path) is None
    mine, theirs = load_cloud(path), _by_open3d(path, monkeypatch)
    assert np.array_equal(mine.points_m, theirs.points_m)
    assert np.array_equal(mine.colors, theirs.colors)


def test_reading_a_saved_capture_does_not_import_open3d(small_capture):
    folder = small_capture(n_points=400)
    code = ("import sys; from spcp.ingest.capture import load_capture; "
            f"c = load_capture({str(folder)!r}); "
            "print(len(c.post), 'open3d' in sys.modules)")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                         check=True).stdout.split()
    assert out == [str(len(load_cloud(folder / "post.ply"))), "False"]


def _raster_over(points: np.ndarray, height_m: float = 0.15) -> Trajectory:
    """Four passes across the cloud's extent, looking down +z at it from ``height_m``."""
    lo, hi = points.min(axis=0), points.max(axis=0)
    z = float(np.median(points[:, 2])) - height_m
    rows, t = [], 0.0
    for i, y in enumerate(np.linspace(lo[1], hi[1], 4)):
        xs = (lo[0], hi[0]) if i % 2 == 0 else (hi[0], lo[0])
        rows += [(t, xs[0], y), (t + 0.8, xs[1], y)]
        t += 1.0
    t_s, x, y = np.array(rows).T
    pos = np.c_[x, y, np.full_like(x, z)]
    return Trajectory.from_axis(t_s, pos, np.tile([0.0, 0.0, 1.0], (len(t_s), 1)),
                                np.tile([1, 0], 4))


def _simulate_process(folder: Path, out: Path) -> np.ndarray:
    subprocess.run([sys.executable, "-m", "spcp.cli", "simulate", str(folder), "--out",
                    str(out)], check=True, capture_output=True)
    return np.load(out)


def _as_before(folder: Path, monkeypatch) -> np.ndarray:
    """The thickness as the code before issue 12's changes made it: clouds read by open3d."""
    with monkeypatch.context() as m:
        m.setattr(capture_mod, "_read_direct_ply", lambda p: None)
        cap = load_capture(folder)
    return capture_thickness_um(cap)


def test_simulate_on_a_booth_capture_is_unchanged(tmp_path, monkeypatch):
    from spcp.booth import write_group

    folder = write_group("A", tmp_path / "booth", seed=0, points=3000, only=["1-9"])[0]
    assert capture_mod._read_direct_ply(folder / "post.ply") is not None   # the numpy path
    t = _simulate_process(folder, tmp_path / "t.npy")
    assert (t > 0).sum() > 100 and np.array_equal(t, _as_before(folder, monkeypatch))


@pytest.mark.skipif(not (REALSENSE / "green_object_0p2m.ply").exists(),
                    reason="real RealSense captures not present")
def test_simulate_on_a_real_capture_is_unchanged(small_capture, tmp_path, monkeypatch):
    import shutil

    folder = small_capture(id="real", n_points=400)
    for stem in ("pre", "post"):                  # the real cloud, in a throwaway copy
        shutil.copyfile(REALSENSE / "green_object_0p2m.ply", folder / f"{stem}.ply")
    (folder / "trajectory.csv").unlink()
    _raster_over(load_cloud(folder / "post.ply").points_m).to_csv(folder / "trajectory.csv")
    t = _simulate_process(folder, tmp_path / "t.npy")
    assert (t > 0).sum() > 1000 and np.array_equal(t, _as_before(folder, monkeypatch))


def test_simulate_takes_only_the_kd_tree_from_scipy_spatial(small_capture, tmp_path):
    """`spcp simulate` loads scipy.spatial's kd-tree only (spcp._plumbing.lazy_scipy) and no tqdm for a
    short run, and writes the thickness the library gives."""
    folder = small_capture(n_points=900)
    out = tmp_path / "t.npy"
    code = ("import sys; from spcp.cli import main; "
            f"sys.argv = ['spcp', 'simulate', {str(folder)!r}, '--out', {str(out)!r}]; "
            "rc = main(); "
            "print(rc, *(m in sys.modules for m in ('scipy.spatial._ckdtree', "
            "'scipy.spatial.distance', 'scipy.spatial._qhull', 'tqdm', "
            "'numpy.f2py.crackfortran')))")
    said = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                          check=True).stdout.split()
    assert said[-6:] == ["0", "True", "False", "False", "False", "False"]
    assert np.array_equal(np.load(out), capture_thickness_um(load_capture(folder)))


def test_deferred_scipy_spatial_is_the_real_one_when_asked():
    code = """
import sys
from spcp._plumbing.lazy_scipy import defer_spatial
defer_spatial()
from scipy.spatial import cKDTree
import scipy.spatial as sp
assert 'scipy.spatial.distance' not in sys.modules
import scipy.spatial.distance as d            # a submodule imports as usual
assert d.cdist([[0.0, 0.0]], [[3.0, 4.0]])[0, 0] == 5.0
hull = sp.ConvexHull([[0, 0], [1, 0], [0, 1], [0.2, 0.2]])   # the rest of the package runs
assert sorted(hull.vertices) == [0, 1, 2] and sp.cKDTree is cKDTree
assert 'Delaunay' in dir(sp) and type(sp).__name__ == 'module'
from scipy.spatial.transform import Rotation
import numpy, numpy.f2py                      # numpy.f2py: a stand-in until first used
assert 'numpy.f2py.crackfortran' not in sys.modules
assert callable(numpy.f2py.run_main) and type(sys.modules['numpy.f2py']).__name__ == 'module'
from numpy.f2py import crackfortran
print('ok', Rotation.identity().as_quat()[-1])
"""
    said = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                          check=True).stdout.split()
    assert said == ["ok", "1.0"]


def test_simulate_writes_the_library_thickness_on_pre_too(small_capture, tmp_path):
    folder = small_capture(n_points=900, seed=5)
    out = tmp_path / "pre.npy"
    subprocess.run([sys.executable, "-m", "spcp.cli", "simulate", str(folder), "--cloud", "pre",
                    "--out", str(out)], check=True, capture_output=True)
    assert np.array_equal(np.load(out), capture_thickness_um(load_capture(folder), cloud="pre"))
