"""The booth's geometry: workpieces, the true deposition, the sensor, the protocols."""
from __future__ import annotations

from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest

from spcp.booth import deposition as dep
from spcp.booth import protocols, sensor, workpieces
from spcp.physics.trajectory import Trajectory, discretize

REALSENSE = Path(__file__).resolve().parents[2] / "shared" / "data" / "realsense"


# --------------------------------------------------------------------------- workpieces
def test_lure_is_a_closed_outward_mesh_of_lure_size():
    lure = workpieces.lure()
    tri = lure.triangles
    edges = np.sort(np.concatenate([tri[:, [0, 1]], tri[:, [1, 2]], tri[:, [2, 0]]]), axis=1)
    _, counts = np.unique(edges, axis=0, return_counts=True)
    assert np.all(counts == 2)                                   # watertight, manifold
    assert workpieces.signed_volume_m3(lure.vertices_m, tri) > 0
    ext = (lure.vertices_m - lure.center_m) @ lure.axes          # part frame
    size = ext.max(axis=0) - ext.min(axis=0)
    assert size == pytest.approx([0.10, 0.018, 0.030], rel=0.02)
    radial = ext.copy()
    radial[:, 0] = 0.0
    outward = np.einsum("ij,ij->i", radial, lure.vertex_normals @ lure.axes) > 0
    assert outward.mean() > 0.99
    assert np.allclose(np.linalg.norm(lure.normals, axis=1), 1.0)
    # blunt head, tapered tail: the body is deepest in its front half
    x_deepest = ext[np.argmax(ext[:, 2]), 0]
    assert -0.05 < x_deepest < 0.0


def test_plate_faces_the_camera():
    p = workpieces.plate()
    n = p.axes[:, 2]
    assert n @ p.center_m < 0                                    # normal toward the origin
    assert np.allclose(p.axes.T @ p.axes, np.eye(3), atol=1e-12)
    assert np.linalg.det(p.axes) == pytest.approx(1.0)


# --------------------------------------------------------------------------- deposition
def _line(work, height_m=0.16, speed=0.03):
    return protocols.gradient_line(work, height_m, speed)


def test_culled_thickness_equals_dense_sum():
    work = workpieces.plate(size_m=0.16)
    rng = np.random.default_rng(3)
    spray = dep.realize("red", protocols.crossed_lines(work, 0.16), rng)
    pts = work.center_m + rng.uniform(-0.08, 0.08, (700, 2)) @ work.axes[:, :2].T
    nrm = np.broadcast_to(work.axes[:, 2], pts.shape)
    s = discretize(spray.trajectory, dep.TRUE_STEP_M)
    dense = (s.dt_s * spray.flow_factor) @ dep.true_rate_um_s(
        spray.pattern, pts, nrm, s.position_m + spray.offset_m, s.direction @ spray.tilt.T)
    culled = dep.true_thickness_um(spray, pts, nrm)
    assert dense.max() > 10
    assert np.allclose(culled, dense, rtol=1e-12, atol=1e-12)


@pytest.mark.parametrize("tilt_deg", [0.0, 30.0, 50.0])
def test_true_deposition_conserves_paint_on_a_tilted_plane(tilt_deg):
    # Without the distance loss the flux per solid angle is fixed, so the volume of film on
    # any plane that catches the whole cone is the same (the consistent Eq. 5 geometry).
    pattern = replace(dep.SprayPattern(), loss_length_m=1e12)
    a = np.radians(tilt_deg)
    n = np.array([0.0, np.sin(a), -np.cos(a)])                     # plane normal (to gun)
    u = np.array([1.0, 0.0, 0.0])
    v = np.cross(n, u)
    g = np.linspace(-0.12, 0.12, 601)
    gu, gv = np.meshgrid(g, g)
    pts = np.array([0, 0, 0.16]) + gu.reshape(-1, 1) * u + gv.reshape(-1, 1) * v
    q = dep.true_rate_um_s(pattern, pts, np.broadcast_to(n, pts.shape),
                           np.zeros((1, 3)), np.array([[0.0, 0.0, 1.0]]))[0]
    volume = q.sum() * (g[1] - g[0]) ** 2
    # reference: the square plane at h_ref, where q = A g(rho)
    flat = dep.true_rate_um_s(pattern, np.array([0, 0, 0.16]) + np.stack(
        [gu.ravel(), gv.ravel(), np.zeros(gu.size)], 1), np.broadcast_to([0, 0, -1.0], pts.shape),
        np.zeros((1, 3)), np.array([[0.0, 0.0, 1.0]]))[0]
    assert q[np.abs(pts[:, 0]) > 0.115].max() == 0.0            # the cone fits on the plane
    assert volume == pytest.approx(flat.sum() * (g[1] - g[0]) ** 2, rel=5e-3)


def test_true_pattern_is_elliptical_compact_and_not_the_nominal_gun():
    from spcp.physics.deposition import deposition_rate_um_s

    pattern = dep.SprayPattern()
    h = pattern.h_ref_m
    r = np.linspace(0, 0.06, 241)
    ang = np.radians(pattern.roll_deg)
    major = np.stack([np.cos(ang) * r, np.sin(ang) * r, np.full_like(r, h)], 1)
    minor = np.stack([-np.sin(ang) * r, np.cos(ang) * r, np.full_like(r, h)], 1)
    down = np.broadcast_to([0, 0, -1.0], major.shape)
    axis = np.array([[0.0, 0.0, 1.0]])
    qa = dep.true_rate_um_s(pattern, major, down, np.zeros((1, 3)), axis)[0]
    qb = dep.true_rate_um_s(pattern, minor, down, np.zeros((1, 3)), axis)[0]
    edge_a, edge_b = r[qa > 0].max(), r[qb > 0].max()
    assert edge_a == pytest.approx(pattern.tan_major * h, abs=1e-3)
    assert edge_b == pytest.approx(pattern.tan_minor * h, abs=1e-3)
    assert qa[0] == pytest.approx(pattern.rate_um_s)
    nominal = protocols.nominal_gun(h)
    qn = deposition_rate_um_s(nominal, major, down, np.zeros((1, 3)), axis)[0]
    # Same reach on average, different profile: the booth's world is not the simulator's.
    assert edge_b < nominal.radius_m < edge_a
    assert np.abs(qa / qa[0] - qn / qn[0]).max() > 0.1


def test_realized_errors_are_seeded_and_scale_the_film():
    work = workpieces.plate()
    traj = protocols.fixed_point(work, 0.12, 1.5)
    a = dep.realize("red", traj, np.random.default_rng(7))
    b = dep.realize("red", traj, np.random.default_rng(7))
    c = dep.realize("red", traj, np.random.default_rng(8))
    assert a.flow_factor == b.flow_factor and np.array_equal(a.offset_m, b.offset_m)
    assert a.flow_factor != c.flow_factor
    assert 0.8 < a.flow_factor < 1.2 and np.linalg.norm(a.offset_m) < 0.01
    pts = work.vertices_m
    nrm = work.vertex_normals
    ideal = dep.ideal(a)
    doubled = replace(ideal, flow_factor=2.0)
    assert np.allclose(dep.true_thickness_um(doubled, pts, nrm),
                       2 * dep.true_thickness_um(ideal, pts, nrm))
    # a dwell deposits its time's worth on the axis: rate at 12 cm x dwell
    centre = work.center_m[None, :]
    expect = (dep.SprayPattern().rate_um_s * (0.16 / 0.12) ** 2
              * np.exp(0.04 / dep.SprayPattern().loss_length_m) * 1.5)
    assert dep.true_thickness_um(ideal, centre, work.axes[:, 2][None, :])[0] == \
        pytest.approx(expect, rel=1e-9)


# --------------------------------------------------------------------------- sensor
def _flat_plate_at(z_m):
    return workpieces.plate(size_m=0.10, center_m=(0, 0, z_m), tilt_x_deg=0, tilt_y_deg=0)


@pytest.mark.parametrize("z_m", [0.30, 0.40])
def test_depth_noise_grows_with_z_squared(z_m):
    cam = sensor.D435I
    work = _flat_plate_at(z_m)
    sc = sensor.scan(cam, work, 1.0, np.random.default_rng(0))
    pts, _ = sensor.sense(cam, sc.surface_m, np.full((len(sc), 3), 0.5),
                          np.random.default_rng(1))
    rms = np.sqrt(np.mean((pts[:, 2] - sc.surface_m[:, 2]) ** 2))
    assert rms == pytest.approx(0.3e-3 * (z_m / 0.3) ** 2, rel=0.03)
    # noise lies along the rays: measured points stay on their pixel
    assert np.allclose(cam.project(pts), sc.pixels, atol=1e-6)


def test_scans_lie_on_the_surface_and_never_repeat_a_point():
    cam = sensor.D435I
    work = workpieces.plate()
    step = sensor.grid_step_px(cam, work, 3000)
    a = sensor.scan(cam, work, step, np.random.default_rng(0))
    b = sensor.scan(cam, work, step, np.random.default_rng(1))
    assert abs(len(a) - 3000) < 150 and abs(len(a) - len(b)) < 0.03 * len(a)
    n = work.axes[:, 2]
    assert np.abs((a.surface_m - work.center_m) @ n).max() < 1e-12   # on the plane
    assert np.allclose(a.normals, n)
    shared = set(map(tuple, np.round(a.surface_m, 9))) & set(map(tuple, np.round(b.surface_m, 9)))
    assert not shared


def test_lure_scan_sees_only_the_camera_facing_flank():
    cam = sensor.D435I
    work = workpieces.lure()
    sc = sensor.scan(cam, work, 1.5, np.random.default_rng(0))
    assert len(sc) > 1000
    assert np.all(np.einsum("ij,ij->i", sc.normals, sc.surface_m) < 0)
    lateral = (sc.surface_m - work.center_m) @ work.axes[:, 1]
    assert lateral.max() < 0.002                                   # the near side only


@pytest.mark.skipif(not (REALSENSE / "single_depth_color_640x480.bag").exists(),
                    reason="real RealSense recording not available")
def test_intrinsics_match_a_real_realsense_color_stream():
    import open3d as o3d

    reader = o3d.t.io.RSBagReader()
    assert reader.open(str(REALSENSE / "single_depth_color_640x480.bag"))
    try:
        k = np.asarray(reader.metadata.intrinsics.intrinsic_matrix)
        w, h = reader.metadata.width, reader.metadata.height
    finally:
        reader.close()
    cam = sensor.D435I
    assert (w, h) == (cam.width, cam.height)
    assert [cam.fx, cam.fy, cam.cx, cam.cy] == pytest.approx(
        [k[0, 0], k[1, 1], k[0, 2], k[1, 2]], rel=2e-3)


# --------------------------------------------------------------------------- protocols
def test_tables_follow_the_paper():
    t1, t2 = protocols.table_1(), protocols.table_2()
    assert list(t1.id) == [f"1-{i}" for i in range(1, 25)]
    assert tuple(t1.iloc[0]) == ("1-1", "red", "white", 12)
    assert tuple(t1.iloc[8]) == ("1-9", "green", "red", 12)
    assert tuple(t1.iloc[23]) == ("1-24", "white", "blue", 16)
    assert (t1.paint.value_counts() == 6).all() and set(t1.height_cm) == {12, 16}
    assert not (t1.base == t1.paint).any()
    assert list(t2.base) == ["White-Red gradient", "White-Red gradient", "White-Green gradient",
                             "White-Green gradient", "White-Blue gradient", "White-Blue gradient"]
    assert list(t2.paint) == ["green", "blue", "red", "blue", "red", "green"]
    assert set(t2.height_cm) == {16}


def test_group_b_steps_build_on_each_other():
    st = protocols.steps("B")
    assert [s.id for s in st[:2]] == ["2-1a", "2-1b"] and len(st) == 12
    a, b = st[0], st[1]
    assert (a.base, a.paint, a.below) == ("white", "red", ())
    assert (b.base, b.paint, b.below) == ("white-red gradient", "green", ("2-1a",))
    work = protocols.workpiece("B")
    cross = protocols.trajectory(b, work)
    assert list(cross.on) == [True, False, True, False]
    line = protocols.trajectory(a, work)
    assert line.on_time_s() == pytest.approx(2 * protocols.LINE_HALF_M
                                             / protocols.GRADIENT_SPEED_M_S)


def test_lure_workpiece_exposes_mesh_points_and_raster():
    case = protocols.lure_workpiece()
    assert case.points_m.shape == case.normals.shape == case.workpiece.vertices_m.shape
    assert isinstance(case.trajectory, Trajectory) and case.trajectory.on_time_s() > 0.5
    assert case.gun.height_m == pytest.approx(protocols.LURE_HEIGHT_M)
    # the raster is on the camera side of the lure, spraying into its flank
    lat = case.workpiece.axes[:, 1]
    assert np.all((case.trajectory.position_m - case.workpiece.center_m) @ lat < -0.05)
    assert np.allclose(case.trajectory.direction(), lat)
    other = protocols.lure_workpiece(dorsal_m=(0.0,), x_range_m=(-0.06, 0.06))
    assert len(other.trajectory) == 2
    with pytest.raises(ValueError):
        protocols.steps("D")
