"""The slicing raster (ref. [26]) and Eq. 26's control points."""
from __future__ import annotations

import numpy as np
import pytest
from factories import dome
from scipy.spatial import cKDTree

from spcp._plumbing.errors import InputError
from spcp.planning.raster import ControlPath, hat_weights, path_from_trajectory, slice_cloud


@pytest.fixture(scope="module")
def cloud():
    return dome()


def test_slices_cover_the_cloud_and_alternate(cloud):
    p, n = cloud
    spacing = 0.01
    r = slice_cloud(p, n, spacing_m=spacing, step_m=2e-3)
    # the slice planes are perpendicular to the cloud's second principal axis (here y)
    assert r.n_rows == int(np.ceil(np.ptp(p[:, 1]) / spacing))
    # seen along the view (x, y), every point lies within half a pitch of a slice and within
    # a bin of its ends: the raster covers the cloud
    d, _ = cKDTree(r.anchor_m[:, :2]).query(p[:, :2])
    bin_m = max(2e-3, 3 * np.median(cKDTree(p).query(p, k=2)[0][:, 1]))
    assert d.max() < 0.5 * spacing + bin_m
    # and the slices are planes: a row's anchors share one y (but for the transition to the
    # next row, which the row it leaves owns), one pitch from the next row's
    ys = []
    for k in range(r.n_rows):
        y = r.anchor_m[r.row == k, 1]
        ys.append(np.median(y))
        assert np.mean(np.abs(y - ys[-1]) < 1e-3) > 0.8
    np.testing.assert_allclose(np.abs(np.diff(ys)), spacing, rtol=0.1)
    # each row runs along the longest axis (x) and the direction alternates row to row
    signs = []
    for k in range(r.n_rows):
        x = r.anchor_m[r.row == k, 0]
        assert np.ptp(x) > 0.02
        signs.append(np.sign(x[-1] - x[0]))
    assert all(a == -b for a, b in zip(signs[:-1], signs[1:]))
    # rows together span the cloud's length
    assert r.anchor_m[:, 0].min() < p[:, 0].min() + 0.01
    assert r.anchor_m[:, 0].max() > p[:, 0].max() - 0.01
    # anchors every step of arc length along the slice polylines (chords cut their corners)
    ds = np.diff(r.s_m)
    assert ds.max() <= 2e-3 * (1 + 1e-9) and abs(np.median(ds) - 2e-3) < 1e-4
    np.testing.assert_allclose(np.linalg.norm(r.normal, axis=1), 1.0)


def test_sweep_direction_and_overrun(cloud):
    p, n = cloud
    along_y = slice_cloud(p, n, spacing_m=0.02, sweep=[0.0, 1.0, 0.0])
    first = along_y.anchor_m[along_y.row == 0]
    assert abs(first[-1, 1] - first[0, 1]) > 0.02  # the first row runs along y
    assert along_y.n_rows == int(np.ceil(np.ptp(p[:, 0]) / 0.02))
    plain = slice_cloud(p, n, spacing_m=0.01)
    longer = slice_cloud(p, n, spacing_m=0.01, overrun_m=0.01)
    assert longer.length_m > plain.length_m + 2 * 0.01 * plain.n_rows * 0.9


def test_lever_keeps_nozzle_steps_short(cloud):
    p, n = cloud
    lever, step = 0.1, 2e-3
    plain = slice_cloud(p, n, spacing_m=0.01, step_m=step)
    r = slice_cloud(p, n, spacing_m=0.01, step_m=step, lever_m=lever)
    nozzle = np.diff(r.poses(lever)[0], axis=0)
    # a nozzle `lever` off the surface moves at most about a step between anchors
    assert np.linalg.norm(nozzle, axis=1).max() < 1.1 * step
    assert np.linalg.norm(np.diff(plain.poses(lever)[0], axis=0), axis=1).max() > 2 * step
    assert len(r.s_m) > len(plain.s_m)


def test_bad_slicing_inputs(cloud):
    p, n = cloud
    with pytest.raises(InputError):
        slice_cloud(p, n, spacing_m=0.0)
    with pytest.raises(InputError):
        slice_cloud(p[:2], n[:2], spacing_m=0.01)
    with pytest.raises(InputError):
        slice_cloud(p, n[:-1], spacing_m=0.01)
    bad = p.copy()
    bad[0, 0] = np.nan
    with pytest.raises(InputError):
        slice_cloud(bad, n, spacing_m=0.01)


def test_hat_weights_interpolate_linearly():
    knots = np.array([0.0, 1.0, 3.0])
    s = np.array([0.0, 0.5, 1.0, 2.0, 3.0])
    W = hat_weights(s, knots)
    np.testing.assert_allclose(W.sum(axis=1), 1.0)
    np.testing.assert_allclose(W @ np.array([2.0, 4.0, 0.0]), [2.0, 3.0, 4.0, 2.0, 0.0])


def test_control_path_decodes_population(cloud):
    p, n = cloud
    path = ControlPath(slice_cloud(p, n, spacing_m=0.01), 6)
    k = path.n_control
    X = np.zeros((2, 3 * k))
    X[:, :k] = 0.1
    X[:, k:2 * k] = 0.05
    X[0, 2 * k:] = [1, 1, 1, 0, 0, 0]   # gun on over the first half
    X[1, 2 * k:] = 0.49                 # just below the threshold: always off
    H, v, on = path.at_anchors(X)
    np.testing.assert_allclose(H, 0.1)
    assert on[0, 0] and not on[0, -1] and not on[1].any()
    ps = path.samples(X)
    assert ps.dt_s.shape == (2, path.n_samples)
    assert ps.spray_time_s[1] == 0.0
    # f2 equals the exported trajectory's gun-on time
    traj = path.trajectory(X[0])
    assert abs(traj.on_time_s() - ps.spray_time_s[0]) < 1e-9 * max(1.0, traj.on_time_s())
    # the nozzle stands at its height above the surface, spraying back along the normal
    d = traj.position_m - path.raster.anchor_m
    np.testing.assert_allclose(np.linalg.norm(d, axis=1), 0.1, rtol=1e-9)
    np.testing.assert_allclose(traj.direction(), -path.raster.normal, atol=1e-9)
    with pytest.raises(InputError):
        ControlPath(path.raster, 1)


def test_path_from_trajectory_recovers_heights(cloud):
    p, n = cloud
    raster = slice_cloud(p, n, spacing_m=0.01)
    traj = raster.trajectory(0.12, 0.1, True)
    back, h, v, on = path_from_trajectory(traj, p, step_m=2e-3)
    inside = np.linalg.norm(back.anchor_m - raster.anchor_m.mean(axis=0), axis=1) < 0.03
    # where the axis meets the cloud the recovered height is the commanded one (the cloud is
    # a sampled surface: within a few point spacings)
    assert np.median(np.abs(h[inside] - 0.12)) < 2e-3
    np.testing.assert_allclose(np.median(v), 0.1, rtol=0.05)
    assert on.all()
    far = traj.position_m + 0.5 * np.array([1.0, 0.0, 0.0])
    from spcp.physics.trajectory import Trajectory
    away = Trajectory(traj.t_s, far, traj.quat_wxyz, traj.on)
    with pytest.raises(InputError, match="never meets"):
        path_from_trajectory(away, p)


def test_point_spacing_and_pose_speeds_on_known_geometry():
    from spcp.physics.spacing import point_spacing_m
    from spcp.planning.raster import pose_speeds_m_s

    g = np.stack(np.meshgrid(np.arange(40), np.arange(30)), -1).reshape(-1, 2) * 0.002
    grid = np.column_stack([g, np.full(len(g), 0.3)])
    assert point_spacing_m(grid) == pytest.approx(0.002)
    assert point_spacing_m(grid, max_queries=None) == pytest.approx(0.002)
    assert point_spacing_m(grid[:1]) == 0.0
    # 0.1 m/s, then 0.3 m/s: the middle pose gets the mean of its two segments
    pos = np.array([[0.0, 0, 0], [0.1, 0, 0], [0.4, 0, 0]])
    assert np.allclose(pose_speeds_m_s(pos, [0.0, 1.0, 2.0]), [0.1, 0.2, 0.3])
