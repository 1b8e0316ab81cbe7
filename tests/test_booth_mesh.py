"""The booth paints a mesh workpiece (spcp.booth.mesh): a closed box's back face, a cylinder's
far half and an open channel's shadowed floor stay bare; the capture repaints, simulates and
scores like any booth capture; ``spcp booth paint PART.stl --units mm``."""
from __future__ import annotations

import json

import numpy as np
import pytest

from spcp.booth import cad
from spcp.booth.deposition import realize, true_thickness_um
from spcp.booth.generate import step_rng
from spcp.booth.mesh import mesh_workpiece, paint_mesh, sight_test
from spcp.booth.protocols import polyline
from spcp.cli import main
from spcp.experiments.mesh_loop import facing_frame
from spcp.ingest.mesh import sample_mesh, save_stl


def _front_pass(mesh, *, height=0.12, speed=0.08, rows=(-0.02, 0.0, 0.02)):
    """A serpentine square to the part's face the camera sees most of."""
    c, u, v, n = facing_frame(mesh)
    c = c + height * n
    pts, on = [], []
    for i, r in enumerate(rows):
        a, b = (-0.05, 0.05) if i % 2 == 0 else (0.05, -0.05)
        pts += [c + a * u + r * v, c + b * u + r * v]
        on += [True, False]
    return polyline(pts, speed, on[:-1], -n)


@pytest.fixture(scope="module")
def box_capture(tmp_path_factory):
    d = tmp_path_factory.mktemp("mesh")
    box = cad.box()
    traj = _front_pass(box)
    return paint_mesh(box, [traj], ["red"], d / "box", points=2500, capture_id="box"), box, traj


def test_box_back_face_stays_bare_and_the_front_is_painted(box_capture):
    folder, box, _ = box_capture
    with np.load(folder / "truth.npz") as z:
        _, nrm, film = z["all_surface_m"], z["all_normals"], z["all_layers_um"].sum(axis=1)
        seen_film = z["thickness_um"]
    centre = box.vertices_m.mean(axis=0)
    n_back = box.face_normals[np.argmax(box.face_normals @ centre)]
    back = nrm @ n_back > 0.99
    front = nrm @ -n_back > 0.99
    assert back.sum() > 50 and front.sum() > 50
    assert film[back].max() == 0.0
    assert np.percentile(film[front], 90) > 5.0 and seen_film.max() > 5.0
    meta = json.loads((folder / "capture.json").read_text())
    assert meta["workpiece"]["mesh"] == "workpiece_mesh.ply" and meta["booth"]["group"] == "mesh"


def test_cylinder_far_half_stays_bare(tmp_path):
    cyl = cad.cylinder(center_m=(0.0, 0.0, 0.38))
    folder = paint_mesh(cyl, [_front_pass(cyl, rows=(-0.02, 0.02))], ["blue"], tmp_path / "c",
                        points=1500)
    with np.load(folder / "truth.npz") as z:
        pts, film = z["all_surface_m"], z["all_layers_um"].sum(axis=1)
    far = pts[:, 2] > 0.38 + 0.005
    assert far.sum() > 50 and film[far].max() == 0.0
    assert film[pts[:, 2] < 0.38 - 0.02].max() > 5.0


def test_the_line_of_sight_keeps_a_shadowed_floor_bare():
    # a channel turned 30 degrees, sprayed from straight ahead: its left flange stands
    # between the nozzle and a strip of its floor, which faces the nozzle all the same
    ch = cad.channel(tilt_y_deg=30.0)
    work = mesh_workpiece(ch)
    pts = sample_mesh(ch, spacing_m=0.003, visible_only=False)
    nozzle = np.array([0.0, 0.0, 0.38 - 0.15])
    traj = polyline([nozzle + [-0.06, 0, 0], nozzle + [0.06, 0, 0]], 0.05, [True],
                    np.array([0.0, 0.0, 1.0]))
    spraying = realize("green", traj, step_rng(0, "spray", "channel"))
    free = true_thickness_um(spraying, pts.points_m, pts.normals)
    seen = true_thickness_um(spraying, pts.points_m, pts.normals, sight=sight_test(work))
    shadowed = (free > 0) & (seen == 0)
    print(f"{shadowed.sum()} of {(free > 0).sum()} reached points are hidden by the part")
    assert shadowed.sum() > 20
    assert np.all(seen <= free + 1e-12)
    # most points the cone reaches see every nozzle pose: their film is the same
    reached = free > 0
    assert np.mean(np.isclose(seen[reached], free[reached], rtol=1e-12)) > 0.5


def test_a_mesh_capture_repaints_simulates_and_scores(box_capture, tmp_path, capsys):
    from spcp.ingest.capture import load_capture

    folder, box, traj = box_capture
    out = tmp_path / "again"
    assert main(["booth", "paint", str(folder), "--trajectory", str(folder / "trajectory.csv"),
                 "--paint", "red", "--out", str(out)]) == 0
    with np.load(folder / "truth.npz") as a, np.load(out / "truth.npz") as b:
        for k in ("thickness_um", "painted_rgb", "all_layers_um"):
            np.testing.assert_allclose(b[k], a[k], rtol=1e-9, atol=1e-12, err_msg=k)
    np.testing.assert_array_equal(load_capture(out).post.colors, load_capture(folder).post.colors)
    # spcp simulate takes the mesh's face normals
    assert main(["simulate", str(folder), "--out", str(tmp_path / "t.npy")]) == 0
    t = np.load(tmp_path / "t.npy")
    with np.load(folder / "truth.npz") as z:
        truth = z["thickness_um"]
    assert np.corrcoef(t, truth)[0, 1] > 0.9
    # spcp score with a spec over the target's painted region
    capsys.readouterr()
    assert main(["score", str(out), "--target", str(folder), "--spec", "5", "200",
                 "--json"]) == 0
    s = json.loads(capsys.readouterr().out)
    assert s["f1"] < 0.05 and s["thickness_source"] == "booth truth.npz"
    assert s["spec"][0]["in_spec"] > 0.8


def test_cli_paints_an_stl_in_millimetres(tmp_path, capsys):
    save_stl(tmp_path / "box.stl", cad.box(), units="mm")
    _front_pass(cad.box()).to_csv(tmp_path / "t.csv")
    assert main(["booth", "paint", str(tmp_path / "box.stl"), "--units", "mm", "--trajectory",
                 str(tmp_path / "t.csv"), "--paint", "green", "--coat", "yellow", "--points",
                 "800", "--out", str(tmp_path / "cap")]) == 0
    meta = json.loads((tmp_path / "cap" / "capture.json").read_text())
    assert meta["booth"]["coat"] == "yellow"
    capsys.readouterr()
    assert main(["booth", "paint", str(tmp_path / "box.stl"), "--trajectory",
                 str(tmp_path / "t.csv"), "--paint", "green", "--out", str(tmp_path / "m")]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "mm" in err[0]  # read as metres: 163 m across
    assert main(["booth", "paint", str(tmp_path / "box.stl"), "--units", "mm", "--trajectory",
                 str(tmp_path / "t.csv"), "--paint", "green", "--coat", "plaid", "--out",
                 str(tmp_path / "n")]) == 2
    assert "plaid" in capsys.readouterr().err
