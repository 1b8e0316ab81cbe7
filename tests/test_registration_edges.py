"""A flat plate's spin and in-plane position from its straight edges (spcp.ingest.edges, used
by spcp.ingest.registration): edges found against the true ones, a planted motion recovered,
curved outlines and clouds off a pixel grid left to the outline term."""
from __future__ import annotations

import math
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest

from spcp.ingest.clouds import Cloud, load_cloud_frames, save_cloud
from spcp.ingest.edges import pixel_lattice, plate_edges
from spcp.ingest.registration import register_clouds
from spcp.physics.rigid import rigid_motion, rotation_angle_deg, rotation_vector

PITCH = 0.005            # ray units (x/z): 1.75 mm at 0.35 m, about a booth plate's spacing
SIDE = 0.14
CENTER = np.array([0.0, 0.0, 0.35])


def _tilt(ax_deg: float, ay_deg: float) -> np.ndarray:
    ax, ay = math.radians(ax_deg), math.radians(ay_deg)
    rx = np.array([[1, 0, 0], [0, math.cos(ax), -math.sin(ax)], [0, math.sin(ax), math.cos(ax)]])
    ry = np.array([[math.cos(ay), 0, math.sin(ay)], [0, 1, 0], [-math.sin(ay), 0, math.cos(ay)]])
    return ry @ rx


def _plate_frame(motion=None):
    """(center, u, v, n) of the booth-like plate (8 deg and -5 deg tilts), moved by
    ``motion`` ((R, t): p -> R p + t)."""
    rot = _tilt(8.0, -5.0)
    u, v, n = rot @ np.array([1.0, 0, 0]), rot @ np.array([0, 1.0, 0]), rot @ np.array([0, 0, -1.0])
    c = CENTER.copy()
    if motion is not None:
        r, t = motion
        c, u, v, n = r @ c + t, r @ u, r @ v, r @ n
    return c, u, v, n


def _camera_plate(rng, offset, motion=None, drop=0.0, noise_m=1e-4):
    """The plate as a still camera samples it: pixel rays on a grid (``offset`` in pitches),
    a ray hits where it meets the square; outline pixels (fewer than 8 hit neighbours) each
    dropped with probability ``drop`` (a sensor flickering at an edge); depth noise along the
    rays."""
    c, u, v, n = _plate_frame(motion)
    g = np.arange(-80, 81)
    ix, iy = (a.ravel() for a in np.meshgrid(g, g, indexing="ij"))
    rays = np.column_stack([(ix + offset[0]) * PITCH, (iy + offset[1]) * PITCH,
                            np.ones(len(ix))])
    lam = (c @ n) / (rays @ n)
    p = rays * lam[:, None]
    a, b = (p - c) @ u, (p - c) @ v
    hit = (np.abs(a) < SIDE / 2) & (np.abs(b) < SIDE / 2)
    grid = hit.reshape(len(g), len(g))
    padded = np.pad(grid, 1)
    nbrs = sum(np.roll(np.roll(padded, dx, 0), dy, 1) for dx in (-1, 0, 1) for dy in (-1, 0, 1)
               )[1:-1, 1:-1].ravel() - 1
    outline = hit & (nbrs < 8)
    keep = hit & ~(outline & (rng.random(len(hit)) < drop))
    pts = p[keep] * (1.0 + noise_m / p[keep, 2:3] * rng.standard_normal((int(keep.sum()), 1)))
    col = np.full((len(pts), 3), 0.5) + 0.004 * rng.standard_normal((len(pts), 3))
    return Cloud(pts, np.clip(col, 0, 1))


def _true_edges(motion=None):
    c, u, v, _ = _plate_frame(motion)
    h = SIDE / 2
    corners = [c + sa * h * u + sb * h * v for sa, sb in ((-1, -1), (1, -1), (1, 1), (-1, 1))]
    return [(corners[i], corners[(i + 1) % 4]) for i in range(4)]


def _errors(reg, rot, trans, center, normal):
    res = reg.rotation @ rot
    w = rotation_vector(res)
    n = normal / np.linalg.norm(normal)
    err = reg.rotation @ (rot @ center + trans) + reg.translation_m - center
    return {"tilt": math.degrees(float(np.linalg.norm(w - (w @ n) * n))),
            "spin": math.degrees(abs(float(w @ n))),
            "normal_mm": 1e3 * abs(float(err @ n)),
            "inplane_mm": 1e3 * float(np.linalg.norm(err - (err @ n) * n)),
            "rot": rotation_angle_deg(res)}


def _motion():
    """A turn of 0.6 deg, mostly about the plate's normal, and a 1.5 mm shift."""
    _, _, _, n = _plate_frame()
    axis = n + np.array([0.3, -0.2, 0.0])
    return rigid_motion(0.6, axis, (1.2e-3, -0.8e-3, 0.5e-3), CENTER)


@pytest.mark.parametrize("drop", [0.0, 0.38])
def test_edges_are_found_to_a_fraction_of_a_pixel(drop):
    """Each edge found lies on a true edge within four of its own standard deviations, and
    far inside the pixel spacing (1.75 mm) wherever the grid's steps along it pin it."""
    rng = np.random.default_rng(3)
    cloud = _camera_plate(rng, (0.3, 0.7), drop=drop)
    assert pixel_lattice(cloud.points_m) is not None
    edges = plate_edges(cloud.points_m)
    assert edges is not None and len(edges) == 4
    true = _true_edges()
    for e in edges:
        dist = []
        for p, q in true:
            d = (q - p) / np.linalg.norm(q - p)
            off = [float(np.linalg.norm((x - p) - ((x - p) @ d) * d)) for x in e.ends]
            dist.append(off)
        off = np.array(min(dist, key=max))
        assert (off < 4 * e.sd_m + 1e-5).all(), (off, e.sd_m)
        assert off.max() < 0.6e-3, off


def _planted(seed: int, drop: float):
    rot, trans = _motion()
    rng = np.random.default_rng(seed)
    pre = _camera_plate(rng, rng.uniform(0, 1, 2), drop=drop)
    post = _camera_plate(rng, rng.uniform(0, 1, 2), (rot, trans), drop=drop)
    reg = register_clouds(pre, post)
    return reg, _errors(reg, rot, trans, CENTER, _plate_frame()[3])


def test_a_planted_spin_of_a_plate_is_recovered_from_its_edges():
    """A plate turned about its normal (and tilted a little) and shifted between two captures
    of a still camera, sampled on grids offset differently: the spin within 0.1 deg, the
    in-plane shift within 0.3 mm (the outline's points alone: a median 0.26 deg here)."""
    for seed in range(3):
        reg, e = _planted(seed, 0.0)
        assert reg.applied and reg.surface_dof == 3 and reg.edge_pairs == 4, reg.to_dict()
        assert e["spin"] < 0.1 and e["inplane_mm"] < 0.3, (seed, e)
        assert e["tilt"] < 0.05 and e["normal_mm"] < 0.05, (seed, e)


@pytest.mark.slow
def test_edges_with_dropped_pixels_beat_the_outline(monkeypatch):
    """Outline pixels dropped as the booth's real rig drops them (38 % after averaging ten
    frames): over ten plantings the spin is within 0.1 deg on most and the in-plane shift
    within 0.3 mm on all, the spin's median under half the outline term's (edges switched
    off). An edge nearly parallel to the grid's rows is known only to a fraction of a pixel
    over its length, which is what misses remain."""
    found = np.array([[_planted(seed, 0.38)[1][k] for k in ("spin", "inplane_mm")]
                      for seed in range(10)])
    import spcp.ingest.registration as registration

    monkeypatch.setattr(registration, "plate_edges", lambda points, **kw: None)
    outline = np.array([_planted(seed, 0.38)[1]["spin"] for seed in range(10)])
    assert (found[:, 0] < 0.1).sum() >= 7 and found[:, 0].max() < 0.3, found[:, 0]
    assert (found[:, 1] < 0.3).all(), found[:, 1]
    assert np.median(found[:, 0]) < 0.5 * np.median(outline), (found[:, 0], outline)


def _framed_plate(rng, offset, folder: Path, stem: str, motion=None, frames=10):
    """The plate recorded in ``frames`` frames as the booth's real rig records it (each
    outline pixel, one with fewer than 8 hit neighbours, dropped in each frame with
    probability 0.5), written as ``stem.000.ply``, ... and read back averaged (ingest's
    path: :func:`load_cloud_frames`)."""
    full = _camera_plate(rng, offset, motion, noise_m=0.0).points_m
    lat = pixel_lattice(full)
    assert lat is not None
    have = {(int(a), int(b)) for a, b in lat.index.tolist()}
    outline = np.array([sum((a + i, b + j) in have for i in (-1, 0, 1) for j in (-1, 0, 1)) < 9
                        for a, b in lat.index.tolist()])
    files = []
    for f in range(frames):
        keep = ~(outline & (rng.random(len(full)) < 0.5))
        pts = full[keep] * (1.0 + 1e-4 / full[keep, 2:3]
                            * rng.standard_normal((int(keep.sum()), 1)))
        col = np.clip(0.5 + 0.004 * rng.standard_normal((len(pts), 3)), 0, 1)
        files.append(folder / f"{stem}.{f:03d}.ply")
        save_cloud(files[-1], Cloud(pts, col))
    return load_cloud_frames(files)[0], int(outline.sum())


def test_pixels_seen_in_some_frames_pin_the_edges(tmp_path):
    """Ten frames whose outline pixels flicker (half the frames each): about 38 % of them are
    seen too rarely to enter the averaged cloud, but nearly all are seen in some frame; the
    edge fit counts those (Cloud.fringe_m) as hits, and the spin is within 0.1 deg on every
    planting, its median well under that of the averaged cloud's pixels alone (the edges'
    fit before: up to 0.11 deg on these plantings, edges within a degree of the pixel rows)."""
    rot, trans = _motion()
    found, alone = [], []
    for seed in range(6):
        rng = np.random.default_rng(seed)
        d = tmp_path / str(seed)
        d.mkdir()
        pre, n_pre = _framed_plate(rng, rng.uniform(0, 1, 2), d, "pre")
        post, _ = _framed_plate(rng, rng.uniform(0, 1, 2), d, "post", (rot, trans))
        assert pre.fringe_m is not None and post.fringe_m is not None
        assert 0.25 * n_pre < len(pre.fringe_m) < 0.5 * n_pre      # binomial(10, 0.5) < 5
        normal = _plate_frame()[3]
        reg = register_clouds(pre, post)
        assert reg.edge_pairs == 4
        found.append(_errors(reg, rot, trans, CENTER, normal))
        old = register_clouds(replace(pre, fringe_m=None), replace(post, fringe_m=None))
        alone.append(_errors(old, rot, trans, CENTER, normal)["spin"])
    spin = np.array([e["spin"] for e in found])
    assert (spin < 0.1).all(), spin
    assert all(e["inplane_mm"] < 0.3 and e["tilt"] < 0.05 for e in found), found
    assert np.median(spin) < 0.6 * np.median(alone), (spin, alone)


def test_unmoved_plate_on_two_grids_keeps_the_identity():
    """Two captures of a plate that did not move, on differently offset grids: the surface
    sees no motion, so the edges are not asked and the identity is kept."""
    rng = np.random.default_rng(7)
    pre = _camera_plate(rng, (0.2, 0.4), drop=0.38)
    post = _camera_plate(rng, (0.7, 0.9), drop=0.38)
    reg = register_clouds(pre, post)
    assert not reg.applied and reg.edge_pairs == 0
    assert np.array_equal(reg.rotation, np.eye(3)) and not reg.translation_m.any()


def test_curved_or_resampled_outlines_have_no_edges():
    """A disc's outline is not made of straight stretches; a cloud moved off its camera's
    pixel grid (a rigidly moved copy) is not on a lattice: both are left to the outline
    term."""
    rng = np.random.default_rng(0)
    g = np.arange(-0.055, 0.055, 1e-3) + 0.3e-3
    x, y = (a.ravel() for a in np.meshgrid(g, g))
    keep = x ** 2 + y ** 2 < 0.05 ** 2
    disc = np.column_stack([x[keep], y[keep], np.full(int(keep.sum()), 0.35)])
    assert pixel_lattice(disc) is not None
    assert plate_edges(disc) is None
    plate = _camera_plate(rng, (0.3, 0.7)).points_m
    rot, trans = _motion()
    assert pixel_lattice(plate @ rot.T + trans) is None
    assert plate_edges(plate @ rot.T + trans) is None
