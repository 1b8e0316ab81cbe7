"""Rigid registration of post onto pre (spcp.ingest.registration): identity below noise, known
motions recovered on a plate, on the lure and on the real RealSense recordings, refusals."""
from __future__ import annotations

import math

import numpy as np
import pytest
from conftest import REALSENSE

from spcp._plumbing.errors import InputError
from spcp.ingest.clouds import Cloud, load_cloud
from spcp.ingest.registration import Registration, register_clouds
from spcp.physics.rigid import invert, rigid_motion, rotation_angle_deg, rotation_vector
from spcp.physics.spacing import point_spacing_m


def _booth(tmp_path_factory, group, ids, points, seed=0, rig=None):
    from spcp.booth import write_group
    from spcp.ingest.capture import load_capture

    folder = tmp_path_factory.mktemp(f"booth-{group}")
    return [load_capture(d) for d in write_group(group, folder, seed=seed, points=points,
                                                   only=ids, rig=rig)]


@pytest.fixture(scope="module")
def ideal(tmp_path_factory):
    """Booth captures of the ideal rig: a plate of group A, one of group B, the lure."""
    return {"A": _booth(tmp_path_factory, "A", ["1-9"], 3000)[0],
            "B": _booth(tmp_path_factory, "B", ["2-1b"], 3000)[0],
            "lure": _booth(tmp_path_factory, "lure", None, None)[0]}


def _errors(reg: Registration, rot, trans, center, normal):
    """Residual rotation (total, tilt off the normal, spin about it, deg) and the residual
    displacement of ``center`` (along the normal, in the plane, mm) after undoing a motion
    ``p -> rot p + trans`` with ``reg``."""
    res = reg.rotation @ rot
    w = rotation_vector(res)
    n = normal / np.linalg.norm(normal)
    err = reg.rotation @ (rot @ center + trans) + reg.translation_m - center
    return {"rot": rotation_angle_deg(res),
            "tilt": math.degrees(float(np.linalg.norm(w - (w @ n) * n))),
            "spin": math.degrees(abs(float(w @ n))),
            "normal_mm": 1e3 * abs(float(err @ n)),
            "inplane_mm": 1e3 * float(np.linalg.norm(err - (err @ n) * n)),
            "trans_mm": 1e3 * float(np.linalg.norm(err))}


def test_unmoved_captures_keep_the_identity_exactly(ideal):
    for cap in ideal.values():
        reg = register_clouds(cap.pre, cap.post)
        assert not reg.applied, (cap.meta.id, reg.to_dict())
        assert np.array_equal(reg.rotation, np.eye(3)) and not reg.translation_m.any()
        assert reg.apply(cap.post.points_m) is cap.post.points_m or np.array_equal(
            reg.apply(cap.post.points_m), cap.post.points_m)
        assert reg.overlap > 0.95 and reg.residual_m < 1.5 * reg.noise_m


@pytest.mark.parametrize("name", ["A", "lure"])
def test_a_moved_post_cloud_is_brought_back(ideal, name):
    """The post cloud moved by 0.8 deg and 1.5 mm about the part's center: the lure's surface
    fixes all six directions; the plate's fixes its tilt and its normal translation to the
    same precision, its outline the in-plane motion to a fraction of the point spacing."""
    cap = ideal[name]
    center = cap.pre.points_m.mean(axis=0)
    rot, trans = rigid_motion(0.8, (0.3, -0.5, 0.8), (1.0e-3, -0.8e-3, 0.7e-3), center)
    moved = Cloud(cap.post.points_m @ rot.T + trans, cap.post.colors)
    reg = register_clouds(cap.pre, moved)
    assert reg.applied and reg.residual_m < 1.5 * reg.noise_m
    normal = np.linalg.svd(cap.pre.points_m - center, full_matrices=False)[2][2]
    e = _errors(reg, rot, trans, center, normal)
    if name == "lure":
        # one frame of the booth's sensor: the roll about the body's axis, which its nearly
        # round cross-section hardly shows, is known to about 0.1 deg (averaged frames of a
        # real rig: test_rig.py)
        assert reg.surface_dof == 6
        assert e["rot"] < 0.3 and e["trans_mm"] < 0.3, e
    else:
        assert reg.surface_dof == 3 and reg.free_dof_fixed == 3
        assert e["tilt"] < 0.05 and e["normal_mm"] < 0.05, e
        # the outline resolves about a point spacing (2.5 mm here): the in-plane part is
        # either its estimate or, below that, left as it was
        s = point_spacing_m(cap.pre.points_m)
        assert e["inplane_mm"] < 1e3 * 1.2 * s and e["spin"] < math.degrees(1.2 * s / 0.07), e


def _disc(rng, motion=None, spacing=1.0e-3, radius=0.05, z=0.35, lum=None):
    """A disc facing the camera, moved by ``motion`` ((R, t) of a turn about its normal and a
    shift), sampled as a camera does: on a jittered grid that stays with the camera, colored
    by ``lum(x, y)`` on the disc (uniform grey by default), with depth and color noise."""
    g = np.arange(-radius - 2e-3, radius + 2e-3, spacing)
    x, y = (a.ravel() for a in np.meshgrid(g, g))
    x = x + rng.uniform(0, spacing)
    y = y + rng.uniform(0, spacing)
    rot, trans = motion if motion is not None else (np.eye(3), np.zeros(3))
    on = np.column_stack([x, y, np.full(len(x), z + trans[2])])
    part = (on - trans) @ rot                 # where each ray meets the disc, on the disc
    keep = part[:, 0] ** 2 + part[:, 1] ** 2 < radius ** 2
    x, y, part = x[keep], y[keep], part[keep]
    v = np.full(len(x), 0.5) if lum is None else lum(part[:, 0], part[:, 1])
    col = np.clip(np.column_stack([v] * 3) + 0.004 * rng.standard_normal((len(x), 3)), 0, 1)
    return Cloud(np.column_stack([x, y, z + trans[2] + 2e-4 * rng.standard_normal(len(x))]),
                 col)


def test_a_flat_plate_without_outline_or_texture_keeps_its_free_directions(ideal):
    """A plate's in-plane motion comes from its outline; a circular disc of one color has
    none for its spin, and the registration says so instead of guessing."""
    rng = np.random.default_rng(0)
    rot, trans = rigid_motion(1.0, (0, 0, 1), (0, 0, 1e-3), (0, 0, 0.35))
    pre, post = _disc(rng), _disc(rng, (rot, trans))
    reg = register_clouds(pre, post)
    assert reg.surface_dof == 3 and reg.free_dof_fixed == 2
    assert any("fixed neither" in w for w in reg.warnings)
    # the surface found the 1 mm lift; the spin it could not see stays as it was
    e = _errors(reg, rot, trans, np.array([0, 0, 0.35]), np.array([0, 0, 1.0]))
    assert reg.applied and e["normal_mm"] < 0.02 and abs(e["spin"] - 1.0) < 0.05, e


def test_color_of_unreached_points_fixes_a_textured_disc(ideal):
    """The same disc with a texture: its spin is fixed by color (colored ICP's term)."""
    rng = np.random.default_rng(1)

    def lum(x, y):
        return 0.5 + 0.3 * np.sin(2 * np.pi * x / 0.02) * np.cos(2 * np.pi * y / 0.025)

    rot, trans = rigid_motion(1.0, (0, 0, 1), (0.4e-3, 0, 0), (0, 0, 0.35))
    pre, moved = _disc(rng, lum=lum), _disc(rng, (rot, trans), lum=lum)
    reg = register_clouds(pre, moved)
    assert reg.free_dof_fixed == 3 and reg.color_points > 1000
    e = _errors(reg, rot, trans, np.array([0, 0, 0.35]), np.array([0, 0, 1.0]))
    assert e["spin"] < 0.1 and e["inplane_mm"] < 0.1, e
    blind = register_clouds(pre, moved, use_color=False)
    assert blind.free_dof_fixed == 2


def test_an_alignment_that_cannot_be_trusted_is_refused(ideal):
    plate, lure = ideal["A"], ideal["lure"]
    with pytest.raises(InputError, match="not trustworthy") as e:
        register_clouds(plate.pre, lure.post, source="post.ply")
    assert str(e.value).startswith("post.ply: ") and "\n" not in str(e.value)
    center = lure.pre.points_m.mean(axis=0)
    rot, trans = rigid_motion(25.0, (1, 0, 0), (0, 0, 0), center)
    with pytest.raises(InputError, match="not trustworthy"):
        register_clouds(lure.pre, Cloud(lure.post.points_m @ rot.T + trans, lure.post.colors))


def test_registration_round_trips_through_json(ideal):
    cap = ideal["lure"]
    center = cap.pre.points_m.mean(axis=0)
    rot, trans = rigid_motion(0.5, (0, 1, 0), (1e-3, 0, 0), center)
    reg = register_clouds(cap.pre, Cloud(cap.post.points_m @ rot.T + trans, cap.post.colors))
    back = Registration.from_dict(reg.to_dict())
    np.testing.assert_array_equal(back.rotation, reg.rotation)
    np.testing.assert_array_equal(back.translation_m, reg.translation_m)
    assert back.to_dict() == reg.to_dict()
    ri, ti = invert(rot, trans)
    assert rotation_angle_deg(reg.rotation @ rot) < 0.3 and rotation_angle_deg(ri) == \
        pytest.approx(0.5, abs=1e-9)


def _moved_copy(cloud: Cloud, angle_deg, axis, shift_m):
    center = cloud.points_m.mean(axis=0)
    rot, trans = rigid_motion(angle_deg, axis, shift_m, center)
    return Cloud(cloud.points_m @ rot.T + trans, cloud.colors), rot, trans, center


@pytest.mark.skipif(not (REALSENSE / "green_object_0p2m.ply").exists(),
                    reason="shared RealSense data not present")
def test_real_ply_and_a_moved_copy_of_itself():
    pre = load_cloud(REALSENSE / "green_object_0p2m.ply")
    post, rot, trans, center = _moved_copy(pre, 2.0, (0.2, 1.0, 0.3), (2e-3, -1e-3, 1.5e-3))
    reg = register_clouds(pre, post)
    normal = np.linalg.svd(pre.points_m - center, full_matrices=False)[2][2]
    e = _errors(reg, rot, trans, center, normal)
    assert reg.applied and e["rot"] < 0.01 and e["trans_mm"] < 0.01, (e, reg.to_dict())


@pytest.mark.slow
@pytest.mark.skipif(not (REALSENSE / "single_depth_color_640x480.bag").exists(),
                    reason="shared RealSense data not present")
def test_real_bag_and_a_moved_copy_of_itself():
    pre = load_cloud(REALSENSE / "single_depth_color_640x480.bag")
    post, rot, trans, center = _moved_copy(pre, 1.0, (1.0, 0.3, -0.2), (5e-3, 2e-3, -3e-3))
    reg = register_clouds(pre, post)
    e = _errors(reg, rot, trans, center, np.array([0, 0, 1.0]))
    assert reg.applied and reg.surface_dof == 6
    assert e["rot"] < 0.01 and e["trans_mm"] < 0.1, (e, reg.to_dict())
