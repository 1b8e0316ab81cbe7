"""Frames of a still part averaged per pixel (spcp.ingest.frames, the readers in clouds/capture)."""
from __future__ import annotations

import json

import numpy as np
import pytest
from conftest import REALSENSE

from spcp._plumbing.errors import InputError
from spcp.ingest.capture import find_frames, load_capture
from spcp.ingest.clouds import Cloud, load_cloud, load_cloud_frames, save_cloud
from spcp.ingest.frames import MIN_FRACTION, average_stack, pixel_stacks


def _stack(seed=0, frames=10, pixels=4000, sigma_rel=0.003, color_sigma=2 / 255):
    """A known surface seen in several frames: depth noise sigma_rel z^2, dropped samples,
    a few gross outliers."""
    rng = np.random.default_rng(seed)
    z_true = rng.uniform(0.3, 0.5, pixels)
    c_true = rng.uniform(0.1, 0.9, (pixels, 3))
    z = z_true + sigma_rel * z_true ** 2 * rng.standard_normal((frames, pixels))
    c = c_true + color_sigma * rng.standard_normal((frames, pixels, 3))
    valid = rng.random((frames, pixels)) > 0.05
    flying = rng.random((frames, pixels)) < 0.01          # flying pixels: 5 cm off
    z = np.where(flying, z + 0.05, z)
    z = np.where(valid, z, 0.0)
    return z_true, c_true, z, np.clip(c, 0, 1), valid, flying


def test_average_rejects_outliers_and_measures_the_noise():
    z_true, c_true, z, c, valid, flying = _stack()
    avg = average_stack(z, c)
    keep = avg.keep
    assert keep.mean() > 0.99
    # every flying sample was rejected (one would move its pixel's mean by 5 mm): the averages
    # are the clean samples' own means, but for the few clean samples in a 4-sigma tail
    clean = valid & ~flying
    ref = (np.where(clean, z, 0).sum(0) / np.maximum(clean.sum(0), 1))
    diff = np.abs(avg.depth_m[keep] - ref[keep])
    assert diff.max() < 1e-3 and (diff < 1e-12).mean() > 0.99
    err = avg.depth_m[keep] - z_true[keep]
    sigma_true = 0.003 * np.median(z_true) ** 2
    assert abs(avg.stats.depth_noise_m / sigma_true - 1) < 0.1
    assert np.std(err) < 1.3 * sigma_true / np.sqrt(9)     # ~9 clean frames per pixel
    assert abs(avg.stats.color_noise / (2 / 255) - 1) < 0.15
    assert np.abs(avg.colors[keep] - c_true[keep]).mean() < 1.5 / 255
    assert 0.005 < avg.stats.rejected < 0.03                 # the 1 % flying samples and a few more
    assert avg.stats.frames == 10 and avg.stats.points == int(keep.sum())


def test_pixels_seen_in_fewer_than_half_the_frames_are_left_out():
    z = np.full((10, 3), 0.4)
    c = np.full((10, 3, 3), 0.5)
    z[:6, 1] = 0.0                  # pixel 1 seen in 4 of 10 frames
    z[:5, 2] = 0.0                  # pixel 2 in exactly half
    avg = average_stack(z, c)
    assert MIN_FRACTION == 0.5
    assert avg.keep.tolist() == [True, False, True]
    # pixel 1 saw the part: left out of the average, it is the stack's fringe (edge fit only)
    assert avg.fringe.tolist() == [False, True, False]
    assert avg.fringe_depth_m.tolist() == [0.0, 0.4, 0.0] and avg.depth_m[1] == 0.0


def test_one_frame_is_read_as_it_is():
    z = np.array([[0.4, 0.0, 0.5]])
    c = np.random.default_rng(0).random((1, 3, 3))
    avg = average_stack(z, c)
    assert avg.keep.tolist() == [True, False, True] and not avg.fringe.any()
    assert avg.colors.dtype == np.float64 and np.array_equal(avg.colors, c[0])
    assert avg.stats.frames == 1 and np.isnan(avg.stats.depth_noise_m)


def test_frames_are_matched_into_pixels_by_their_rays():
    rng = np.random.default_rng(3)
    rays = np.column_stack([rng.uniform(-0.2, 0.2, 500), rng.uniform(-0.15, 0.15, 500)])
    depth = rng.uniform(0.3, 0.4, 500)
    pts, cols, owners = [], [], []
    for f in range(4):
        seen = np.flatnonzero(rng.random(500) > 0.1)
        seen = rng.permutation(seen)                    # any order within a frame
        z = depth[seen] * (1 + 0.001 * rng.standard_normal(len(seen)))
        pts.append(np.column_stack([rays[seen] * z[:, None], z]))
        cols.append(np.full((len(seen), 3), f / 4))
        owners.append(seen)
    found, z, _ = pixel_stacks(pts, cols)
    assert len(found) == len(np.unique(np.concatenate(owners)))
    # each found pixel is one true ray, and every frame's point went to its own ray's pixel
    from scipy.spatial import cKDTree
    d, which = cKDTree(rays).query(found)
    assert d.max() < 1e-12 and len(np.unique(which)) == len(found)
    for f, seen in enumerate(owners):
        got = set(which[z[f] > 0])
        assert got == set(seen)


def _rig_frames(tmp_path, frames=6):
    """Frames of a booth rig scan written as numbered PLYs, and the scan's true surface."""
    from spcp.booth import protocols
    from spcp.booth.rig import RealRig, sense_frames
    from spcp.booth.sensor import D435I, grid_step_px, scan

    work = protocols.workpiece("A")
    step = grid_step_px(D435I, work, 1500)
    s = scan(D435I, work, step, np.random.default_rng(0))
    rgb = np.tile([0.6, 0.3, 0.2], (len(s), 1))
    clouds = sense_frames(RealRig(frames=frames), D435I, s, rgb, step, np.random.default_rng(1))
    for i, c in enumerate(clouds):
        save_cloud(tmp_path / f"pre.{i:03d}.ply", c)
    return s, clouds


def test_frame_files_average_to_the_true_surface(tmp_path):
    s, clouds = _rig_frames(tmp_path)
    files = find_frames(tmp_path, "pre")
    assert [p.name for p in files] == [f"pre.{i:03d}.ply" for i in range(6)]
    cloud, stats = load_cloud_frames(files)
    assert stats.frames == 6 and len(cloud) == stats.points
    assert stats.points > 0.9 * len(s) and stats.pixels >= stats.points
    # each averaged point sits on its pixel's ray, nearer the true surface than one frame
    from scipy.spatial import cKDTree
    rays = s.surface_m[:, :2] / s.surface_m[:, 2:]
    d, j = cKDTree(rays).query(cloud.points_m[:, :2] / cloud.points_m[:, 2:])
    assert d.max() < 1e-6
    err_avg = np.std(cloud.points_m[:, 2] - s.surface_m[j, 2])
    d1, j1 = cKDTree(rays).query(clouds[0].points_m[:, :2] / clouds[0].points_m[:, 2:])
    err_one = np.std(clouds[0].points_m[:, 2] - s.surface_m[j1, 2])
    assert err_avg < 0.55 * err_one                         # sqrt(6) = 2.4x less in theory
    assert abs(stats.depth_noise_m / err_one - 1) < 0.15
    # the color noise of one frame (2 levels in the booth), and its average
    assert abs(255 * stats.color_noise - 2.0) < 0.3
    assert np.abs(cloud.colors - [0.6, 0.3, 0.2]).max() < 4 / 255
    # --frames 2 averages the first two frames only
    two, st2 = load_cloud_frames(files, frames=2)
    assert st2.frames == 2


def test_frame_files_and_a_single_file_do_not_mix(tmp_path):
    _rig_frames(tmp_path, frames=2)
    save_cloud(tmp_path / "pre.ply", Cloud(np.array([[0.0, 0.0, 0.3]] * 20),
                                           np.full((20, 3), 0.5)))
    with pytest.raises(InputError, match="more than one pre cloud"):
        find_frames(tmp_path, "pre")
    (tmp_path / "pre.ply").unlink()
    (tmp_path / "pre.001.ply").rename(tmp_path / "pre.001.pcd")
    with pytest.raises(InputError, match="mix formats"):
        find_frames(tmp_path, "pre")
    with pytest.raises(InputError, match="no such file"):
        find_frames(tmp_path, "post")
    with pytest.raises(InputError, match="frames"):
        load_cloud_frames([tmp_path / "pre.000.ply"], frames=0)


def test_a_real_rig_capture_loads_as_averaged_frames(tmp_path):
    from spcp.booth import write_group
    from spcp.booth.rig import RealRig

    folder = write_group("A", tmp_path / "A", points=800, only=["1-9"],
                         rig=RealRig(frames=4))[0]
    names = sorted(p.name for p in folder.iterdir())
    assert "pre.ply" not in names and "pre.003.ply" in names and "post.003.ply" in names
    assert json.loads((folder / "capture.json").read_text())["camera"]["frames"] == 4
    cap = load_capture(folder)
    assert cap.frames["pre"].frames == 4 and cap.frames["post"].frames == 4
    one = load_capture(folder, frames=1)
    assert one.frames["post"].frames == 1
    assert len(one.post) < len(cap.post) or not np.array_equal(one.post.points_m,
                                                              cap.post.points_m)
    # the pixels seen in 1 of 4 frames are beside the cloud, not in it (one frame: none)
    fringe = cap.pre.fringe_m
    assert fringe is not None and len(fringe) > 0 and one.pre.fringe_m is None
    assert not (np.linalg.norm(fringe[:, None] - cap.pre.points_m[None], axis=2)
                < 1e-9).any()
    # an ideal capture is one frame, as before
    ideal = load_capture(write_group("A", tmp_path / "B", points=800, only=["1-9"])[0])
    assert ideal.frames["pre"].frames == 1 and np.isnan(ideal.frames["pre"].depth_noise_m)


@pytest.mark.skipif(not (REALSENSE / "single_depth_color_640x480.bag").exists(),
                    reason="shared RealSense data not present")
def test_real_bag_averages_the_frames_it_holds():
    bag = REALSENSE / "single_depth_color_640x480.bag"
    one = load_cloud(bag)
    cloud, stats = load_cloud_frames(bag, frames=10)
    assert stats.frames == 1                    # the recording holds a single frame
    assert np.array_equal(cloud.points_m, one.points_m)
    assert np.array_equal(cloud.colors, one.colors)
    assert 1.0 < stats.median_depth_m < 2.0


class _Playback:
    """A bag whose playback drops frames when the reader falls behind: ``empties`` empty frames
    before each real one, as open3d's RSBagReader hands back on a loaded machine."""

    def __init__(self, frames, empties):
        self.queue = []
        for f in frames:
            self.queue += [None] * empties + [f]
        self.metadata = type("Meta", (), {"depth_scale": 1000.0, "intrinsics": type(
            "K", (), {"intrinsic_matrix": [[500.0, 0, 16], [0, 500.0, 12], [0, 0, 1]]})()})()

    def open(self, path):
        return True

    def is_eof(self):
        return not self.queue

    def next_frame(self):
        f = self.queue.pop(0)

        class Frame:
            def is_empty(self):
                return f is None

        fr = Frame()
        if f is not None:
            fr.depth, fr.color = f
        return fr

    def close(self):
        pass


def _fake_open3d(monkeypatch, playback):
    import types

    from spcp.ingest import clouds

    o3d = types.SimpleNamespace(t=types.SimpleNamespace(io=types.SimpleNamespace(
        RSBagReader=lambda: playback)))
    monkeypatch.setattr(clouds, "import_open3d", lambda: o3d)


def _bag_frames(n, seed=0):
    rng = np.random.default_rng(seed)
    depth = np.full((24, 32, 1), 800, dtype=np.uint16)
    return [(depth + rng.integers(-2, 3, depth.shape).astype(np.uint16),
             rng.integers(0, 256, (24, 32, 3), dtype=np.uint8)) for _ in range(n)]


def test_bag_reader_skips_frames_the_playback_dropped(tmp_path, monkeypatch):
    from spcp.ingest.clouds import MAX_EMPTY_FRAMES

    bag = tmp_path / "part.bag"
    bag.write_bytes(b"x")
    frames = _bag_frames(3)
    _fake_open3d(monkeypatch, _Playback(frames, empties=2))
    cloud, stats = load_cloud_frames(bag, frames=3)
    assert stats.frames == 3 and len(cloud) == 24 * 32      # every frame found past the drops
    _fake_open3d(monkeypatch, _Playback(frames[:1], empties=MAX_EMPTY_FRAMES + 1))
    with pytest.raises(InputError, match="bag holds no depth frame"):
        load_cloud_frames(bag, frames=3)                     # a playback that never delivers
