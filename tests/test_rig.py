"""Captures as a real rig records them: the booth's --rig real, ingest's rig check
(spcp.ingest.rig), the rig report, and the commands' options (issue 21)."""
from __future__ import annotations

import hashlib
import json
import math
import shutil
import subprocess
import sys

import numpy as np
import pytest
from conftest import REALSENSE

from spcp.booth import write_group
from spcp.booth.rig import RealRig
from spcp.booth.truth import noise_floor
from spcp.ingest.capture import CaptureMeta, load_capture, meta_to_json, write_capture
from spcp.ingest.clouds import Cloud, load_cloud, save_cloud
from spcp.ingest.dataset import build_dataset, read_dataset
from spcp.ingest.rig import RigCheck, check_capture
from spcp.ingest.rig_report import report_rows, rig_table
from spcp.physics.color import linear_to_srgb, srgb_to_linear
from spcp.physics.guns import BetaGun
from spcp.physics.rigid import rigid_motion, rotation_angle_deg, rotation_vector
from spcp.physics.trajectory import Trajectory

SPCP = [sys.executable, "-m", "spcp.cli"]


def _run(*args, cwd=None):
    return subprocess.run([*SPCP, *map(str, args)], capture_output=True, text=True, cwd=cwd)


@pytest.fixture(scope="module")
def rig_captures(tmp_path_factory):
    """Booth real-rig captures: two plates of group A and the lure (10 frames each)."""
    root = tmp_path_factory.mktemp("rig")
    plates = write_group("A", root / "A", seed=0, only=["1-9", "1-16"], rig=RealRig())
    lure = write_group("lure", root / "lure", seed=0, rig=RealRig())
    return {"plates": plates, "lure": lure[0], "root": root}


def _recovery(folder):
    """The rig check of a real-rig capture against the booth's answer sheet."""
    cap = check_capture(load_capture(folder))
    with np.load(folder / "truth.npz") as z:
        rot, trans, gains = z["rig_rotation"], z["rig_translation_m"], z["rig_gains"]
        part, normals = z["part_m"], z["normals"] @ z["rig_rotation"]
    reg, expo = cap.rig.registration, cap.rig.exposure
    res = reg.rotation @ rot
    n = normals.mean(axis=0)
    n /= np.linalg.norm(n)
    w = rotation_vector(res)
    c = part.mean(axis=0)
    err = reg.rotation @ (rot @ c + trans) + reg.translation_m - c
    return cap, {"rot": rotation_angle_deg(res),
                 "tilt": math.degrees(float(np.linalg.norm(w - (w @ n) * n))),
                 "spin": math.degrees(abs(float(w @ n))),
                 "normal_mm": 1e3 * abs(float(err @ n)),
                 "inplane_mm": 1e3 * float(np.linalg.norm(err - (err @ n) * n)),
                 "trans_mm": 1e3 * float(np.linalg.norm(err)),
                 "gain_err": np.abs(expo.gains * gains - 1.0)}


def test_real_rig_captures_are_deterministic_and_hold_frames(rig_captures, tmp_path):
    folder = rig_captures["plates"][0]
    again = write_group("A", tmp_path / "A", seed=0, only=["1-9"], rig=RealRig())[0]
    names = sorted(p.name for p in folder.iterdir())
    assert names == sorted(p.name for p in again.iterdir())
    assert [n for n in names if n.startswith("post.")] == [f"post.{i:03d}.ply" for i in range(10)]
    for n in names:
        assert hashlib.sha256((folder / n).read_bytes()).digest() == \
            hashlib.sha256((again / n).read_bytes()).digest(), n
    with np.load(folder / "truth.npz") as z:
        assert 0.5 <= rotation_angle_deg(z["rig_rotation"]) <= 1.0
        assert np.all(np.abs(z["rig_gains"] - 1) < 0.2) and not np.allclose(z["rig_gains"], 1)
    # the same spraying as the ideal rig: its draws come from their own stream
    ideal = write_group("A", tmp_path / "I", seed=0, only=["1-9"])[0]
    with np.load(folder / "truth.npz") as r, np.load(ideal / "truth.npz") as i:
        np.testing.assert_array_equal(r["offset_m"], i["offset_m"])
        assert r["flow_factor"] == i["flow_factor"]


def test_ingest_undoes_the_rig_on_the_lure(rig_captures):
    """The lure's surface fixes all six directions: within 0.1 deg and 0.3 mm; gains 1 %. Its
    outline is curved and its surface fixes everything: the plate's edge fits stay out."""
    cap, e = _recovery(rig_captures["lure"])
    assert cap.rig.registration.applied and cap.rig.registration.surface_dof == 6
    assert cap.rig.registration.edge_pairs == 0
    assert e["rot"] < 0.1 and e["trans_mm"] < 0.3, e
    assert e["gain_err"].max() < 0.01, e
    assert cap.rig.exposure.applied


def test_ingest_undoes_the_rig_on_a_plate(rig_captures):
    """A plate's surface fixes its tilt and its normal translation; its spin and in-plane
    shift come from its four straight edges, each fitted to the pixels that saw it
    (spcp.ingest.edges): all within 0.1 deg and 0.3 mm on these two plates, where the
    outline's points alone left 0.42 and 0.08 deg (benchmarks/bench_rig.py gives the
    distribution over 72 plates: docs/capture-format.md)."""
    for folder in rig_captures["plates"]:
        cap, e = _recovery(folder)
        reg = cap.rig.registration
        assert reg.applied and reg.surface_dof == 3 and reg.free_dof_fixed == 3
        assert reg.edge_pairs == 4, (folder.name, reg.to_dict())
        assert e["tilt"] < 0.1 and e["normal_mm"] < 0.3, (folder.name, e)
        assert e["spin"] < 0.1 and e["inplane_mm"] < 0.3, (folder.name, e)
        assert e["gain_err"].max() < 0.01, (folder.name, e)
        assert cap.frames["post"].frames == 10
        assert cap.frames["post"].averaged_depth_noise_m < 0.4 * cap.frames["post"].depth_noise_m


def test_a_plate_whose_edges_have_long_thin_preimages(tmp_path, monkeypatch):
    """Booth seed 1's plate 1-8 (real rig): one pre edge lies 0.05 deg off the pixel rows, so
    the lines its pixels allow form a long thin polygon, flat inside and sharp at its sides.
    Combined through their means and covariances the four pairs of edges put the spin
    0.17 deg off (and claimed 0.05 deg); weighed by the pixels themselves
    (spcp.ingest.edges._exact_motion) it is within 0.1 deg, and at least twice as close."""
    import spcp.ingest.registration as registration

    folder = write_group("A", tmp_path / "A", seed=1, only=["1-8"], rig=RealRig())[0]
    cap, exact = _recovery(folder)
    assert cap.rig.registration.edge_pairs == 4
    assert exact["spin"] < 0.1 and exact["inplane_mm"] < 0.3, exact
    edge_motion = registration.edge_motion
    monkeypatch.setattr(registration, "edge_motion",
                        lambda *a, **k: edge_motion(*a, **{**k, "exact": False}))
    _, summary = _recovery(folder)
    assert exact["spin"] < 0.5 * summary["spin"], (exact, summary)


def test_ideal_captures_go_through_the_check_untouched(small_capture, tmp_path):
    folders = [small_capture(), small_capture(kind="point", paint="blue", id="dot", seed=4)]
    folders += write_group("lure", tmp_path / "lure", points=3000)
    caps = [load_capture(f) for f in folders]
    checked = [check_capture(c) for c in caps]
    for c, k in zip(caps, checked):
        assert isinstance(k.rig, RigCheck) and not k.rig.changed, k.rig.to_dict()
        assert k.post is c.post
    a, _ = build_dataset(caps[:2], calibrate="coverage")
    b, _ = build_dataset(checked[:2], calibrate="coverage")
    assert a.equals(b) and json.dumps(a.attrs, sort_keys=True) == json.dumps(b.attrs,
                                                                             sort_keys=True)


def test_ingest_command_prints_and_writes_the_rig_report(rig_captures, tmp_path):
    plates = rig_captures["plates"]
    out = tmp_path / "ds.parquet"
    r = _run("ingest", *plates, "--out", out, "--calibrate", "coverage")
    assert r.returncode == 0, r.stderr
    assert "rig check" in r.stdout and "1-16" in r.stdout and "corrected" in r.stdout
    doc = json.loads((tmp_path / "ds.rig.json").read_text())
    assert doc["format"] == "spcp-rig-report/1" and set(doc["captures"]) == {"1-9", "1-16"}
    assert doc["captures"]["1-9"]["registration"]["applied"]
    md = (tmp_path / "ds.rig.md").read_text()
    assert md.startswith("# Rig report") and "| 1-9 |" in md
    df, _, _ = read_dataset(out)
    rec = df.attrs["spcp"]["captures"]["1-9"]["rig"]
    assert rec["registration"]["applied"] and rec["frames"]["post"]["frames"] == 10
    # the booth's answer sheet finds every row of the registered, averaged captures
    floor = noise_floor(df, plates, None)
    assert floor["n"] == len(df) and floor["rmse"] < 0.01       # 10 frames: below one frame's
    # without the check: neither registered nor corrected, one frame
    raw = tmp_path / "raw.parquet"
    r = _run("ingest", *plates, "--out", raw, "--calibrate", "coverage", "--register", "none",
             "--exposure", "none", "--frames", "1")
    assert r.returncode == 0, r.stderr
    doc = json.loads((tmp_path / "raw.rig.json").read_text())
    assert not doc["captures"]["1-9"]["registration"]["applied"]
    assert doc["captures"]["1-9"]["frames"]["post"]["frames"] == 1


def test_an_untrustworthy_alignment_stops_ingest_with_one_line(rig_captures, tmp_path):
    """A post cloud that is not the part of the pre cloud (here: the lure's)."""
    folder = tmp_path / "mixed"
    shutil.copytree(rig_captures["plates"][0], folder)
    for p in folder.glob("post.*.ply"):
        p.unlink()
    lure = load_capture(rig_captures["lure"])
    save_cloud(folder / "post.ply", lure.post)
    r = _run("ingest", folder, "--out", tmp_path / "ds.parquet")
    assert r.returncode == 2
    lines = r.stderr.strip().splitlines()
    assert len(lines) == 1 and "not trustworthy" in lines[0] and "post.ply" in lines[0], r.stderr
    assert "Traceback" not in r.stderr and not (tmp_path / "ds.parquet").exists()


def test_score_and_predict_take_the_rig_options(rig_captures, tmp_path):
    folder = rig_captures["plates"][0]
    r = _run("score", folder, "--target", folder, "--json")
    assert r.returncode == 0, r.stderr
    s = json.loads(r.stdout)
    assert s["registered"] and s["f1"] < 0.05
    r = _run("score", folder, "--target", folder, "--register", "none", "--json")
    assert r.returncode == 0 and not json.loads(r.stdout)["registered"]
    r = _run("score", folder, "--target", folder, "--frames", "0")
    assert r.returncode == 2 and "--frames" in r.stderr


def test_rig_table_says_what_was_found(rig_captures):
    caps = [check_capture(load_capture(f)) for f in rig_captures["plates"]]
    rows = report_rows(caps)
    text = rig_table(rows)
    assert text.splitlines()[0].startswith("capture") and len(rows) == 2
    assert all(r["registered"] == "yes" and r["exposure"] == "corrected" for r in rows)
    back = RigCheck.from_dict(caps[0].rig.to_dict())
    assert back.to_dict() == caps[0].rig.to_dict()


@pytest.mark.skipif(not (REALSENSE / "green_object_0p2m.ply").exists(),
                    reason="shared RealSense data not present")
def test_real_recording_goes_through_registration_and_the_report(tmp_path):
    """The real PLY as pre, a moved and re-exposed copy of itself as post, a small spot of it
    sprayed: ingest recovers the known motion and gains, and writes its report."""
    pre = load_cloud(REALSENSE / "green_object_0p2m.ply")
    center = pre.points_m.mean(axis=0)
    rot, trans = rigid_motion(1.5, (0.3, 1.0, -0.2), (1.5e-3, -1e-3, 0.5e-3), center)
    gains = np.array([1.05, 0.97, 0.94])
    post = Cloud(pre.points_m @ rot.T + trans,
                 np.round(linear_to_srgb(srgb_to_linear(pre.colors) * gains) * 255) / 255)
    spot = pre.points_m[0]
    nozzle = [spot[0], spot[1], spot[2] - 0.15]
    traj = Trajectory.from_axis([0.0, 0.5], [nozzle] * 2, [[0.0, 0.0, 1.0]] * 2, [True, False])
    meta = CaptureMeta(id="green", paint="red", base="the real recording",
                       gun=BetaGun(rate_um_s=40.0, radius_m=0.004, height_m=0.15))
    folder = write_capture(tmp_path / "green", meta, pre, post, traj)
    out = tmp_path / "ds.parquet"
    r = _run("ingest", folder, "--out", out, "--calibrate", "none")
    assert r.returncode == 0, r.stderr
    doc = json.loads((tmp_path / "ds.rig.json").read_text())["captures"]["green"]
    reg, expo = doc["registration"], doc["exposure"]
    assert reg["applied"] and expo["applied"]
    r_found = np.asarray(reg["rotation"])
    assert rotation_angle_deg(r_found @ rot) < 0.01
    back = r_found @ (rot @ center + trans) + np.asarray(reg["translation_m"])
    assert 1e3 * np.linalg.norm(back - center) < 0.01
    np.testing.assert_allclose(np.asarray(expo["gains"]) * gains, 1.0, atol=0.01)


@pytest.mark.slow
@pytest.mark.skipif(not (REALSENSE / "single_depth_color_640x480.bag").exists(),
                    reason="shared RealSense data not present")
def test_real_bag_goes_through_registration_and_the_report(tmp_path):
    """The real bag as pre (linked, not copied), a moved and re-exposed copy of its cloud as
    post, a small spot sprayed: ingest recovers the motion and writes the report."""
    bag = REALSENSE / "single_depth_color_640x480.bag"
    pre = load_cloud(bag)
    center = pre.points_m.mean(axis=0)
    rot, trans = rigid_motion(0.8, (1.0, 0.2, -0.3), (3e-3, -2e-3, 1e-3), center)
    gains = np.array([0.95, 1.02, 1.04])
    folder = tmp_path / "bag"
    folder.mkdir()
    (folder / "pre.bag").symlink_to(bag)
    save_cloud(folder / "post.ply", Cloud(pre.points_m @ rot.T + trans,
                                          linear_to_srgb(srgb_to_linear(pre.colors) * gains)))
    spot = pre.points_m[len(pre) // 2]
    nozzle = [spot[0], spot[1], spot[2] - 0.2]
    Trajectory.from_axis([0.0, 0.5], [nozzle] * 2, [[0.0, 0.0, 1.0]] * 2,
                         [True, False]).to_csv(folder / "trajectory.csv")
    meta = CaptureMeta(id="bag", paint="red", base="the real recording",
                       gun=BetaGun(rate_um_s=40.0, radius_m=0.02, height_m=0.2))
    (folder / "capture.json").write_text(meta_to_json(meta))
    r = _run("ingest", folder, "--out", tmp_path / "ds.parquet", "--calibrate", "none")
    assert r.returncode == 0, r.stderr
    doc = json.loads((tmp_path / "ds.rig.json").read_text())["captures"]["bag"]
    reg, expo = doc["registration"], doc["exposure"]
    assert reg["applied"] and expo["applied"] and reg["surface_dof"] == 6
    r_found = np.asarray(reg["rotation"])
    assert rotation_angle_deg(r_found @ rot) < 0.01
    back = r_found @ (rot @ center + trans) + np.asarray(reg["translation_m"])
    assert 1e3 * np.linalg.norm(back - center) < 0.1
    np.testing.assert_allclose(np.asarray(expo["gains"]) * gains, 1.0, atol=0.01)
    assert (tmp_path / "ds.rig.md").read_text().startswith("# Rig report")
