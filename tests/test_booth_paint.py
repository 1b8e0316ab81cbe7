"""spcp booth paint and spcp score: the closed loop's "paint it" and "score it" (issue 14)."""
from __future__ import annotations

import json

import numpy as np
import pytest

from spcp.cli import main


@pytest.fixture(scope="module")
def booth_capture(tmp_path_factory):
    from spcp.booth.generate import write_group

    d = tmp_path_factory.mktemp("booth")
    return write_group("A", d, only=["1-2"], points=700)[0]


def _one_line(capsys) -> str:
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "Traceback" not in err[0], err
    return err[0]


def test_paint_own_trajectory_reproduces_the_capture(booth_capture, tmp_path, capsys):
    from spcp.ingest.capture import load_capture

    cap = load_capture(booth_capture)
    out = tmp_path / "again"
    assert main(["booth", "paint", str(booth_capture), "--trajectory",
                 str(booth_capture / "trajectory.csv"), "--paint", cap.meta.paint,
                 "--out", str(out)]) == 0
    with np.load(booth_capture / "truth.npz") as a, np.load(out / "truth.npz") as b:
        for k in ("thickness_um", "painted_rgb", "base_rgb", "pre_rgb"):
            np.testing.assert_allclose(b[k], a[k], rtol=1e-6, atol=1e-9, err_msg=k)
        assert a["thickness_um"].max() > 1.0
    new = load_capture(out)
    np.testing.assert_array_equal(new.post.colors, cap.post.colors)
    np.testing.assert_array_equal(new.pre.colors, cap.pre.colors)
    assert new.meta.extra["booth"]["painted_from"] == cap.meta.id
    # the same workpiece with another paint, and a second pass on top
    two = tmp_path / "two"
    traj = str(booth_capture / "trajectory.csv")
    assert main(["booth", "paint", str(booth_capture), "--trajectory", traj, traj,
                 "--paint", "blue", "green", "--out", str(two)]) == 0
    with np.load(two / "truth.npz") as z:
        assert z["layers_um"].shape[1] == 2
        assert not np.allclose(z["painted_rgb"], np.load(out / "truth.npz")["painted_rgb"])
    assert (two / "trajectory_pass2.csv").is_file()
    # never over a capture; a non-booth capture or an unknown paint is one line, exit 2
    capsys.readouterr()
    assert main(["booth", "paint", str(booth_capture), "--trajectory", traj, "--paint",
                 "red", "--out", str(out)]) == 2
    assert "capture folder" in _one_line(capsys)
    assert main(["booth", "paint", str(booth_capture), "--trajectory", traj, "--paint",
                 "chartreuse", "--out", str(tmp_path / "x")]) == 2
    assert "chartreuse" in _one_line(capsys)
    assert main(["booth", "paint", str(booth_capture), "--trajectory", traj, "--paint",
                 "red", "blue", "--out", str(tmp_path / "y")]) == 2
    assert "one paint per trajectory" in _one_line(capsys)


def test_paint_needs_a_booth_capture(small_capture, tmp_path, capsys):
    cap = small_capture(id="not-booth", n_points=400)
    assert main(["booth", "paint", str(cap), "--trajectory", str(cap / "trajectory.csv"),
                 "--paint", "red", "--out", str(tmp_path / "z")]) == 2
    assert "booth" in _one_line(capsys)
    assert not (tmp_path / "z").exists()


def test_score_against_itself_is_its_noise_floor(booth_capture, tmp_path, capsys):
    from spcp.booth.truth import capture_noise_floor as noise_floor
    from spcp.ingest.capture import load_capture
    from spcp.planning.score import score_capture

    cap = load_capture(booth_capture)
    s = score_capture(booth_capture, cap.post.points_m, cap.post.colors)
    assert s["f1"] == 0.0 and s["iou"] == 1.0 and s["target_match_median_mm"] == 0.0
    assert s["target_painted_points"] > 50
    # the sensor noise a perfect painting could not beat (over all points; the booth's own
    # noise floor is over the painted ones)
    assert 0 < s["noise_floor_f1"] < 3 * noise_floor(booth_capture)["rmse"] + 0.01
    # against the bare workpiece: the painted region is missed entirely
    s0 = score_capture(booth_capture, cap.pre.points_m, cap.pre.colors)
    assert s0["iou"] < 0.1 and s0["f1"] > 0.05
    assert main(["score", str(booth_capture), "--target", str(booth_capture / "pre.ply"),
                 "--json"]) == 0
    got = json.loads(capsys.readouterr().out)
    assert got["f1"] == pytest.approx(s0["f1"])
    assert main(["score", str(booth_capture), "--target", str(booth_capture)]) == 0
    assert "f1 0.0000" in capsys.readouterr().out
    assert main(["score", str(booth_capture), "--target", str(tmp_path / "no.ply")]) == 2
    assert "no.ply" in _one_line(capsys)


def test_a_named_session_shares_no_luck_with_the_capture(booth_capture, tmp_path):
    """A named stream is a painting session of its own: other spray errors and sensor noise
    than the capture's and than another name's, the same ones again for the same name; a
    true gun other than the booth's usual one is recorded in the answer sheet."""
    from spcp.booth.deposition import HELD_OUT_PATTERN
    from spcp.booth.paint import paint_capture
    from spcp.ingest.capture import load_capture

    cap = load_capture(booth_capture)
    own = [cap.trajectory], [cap.meta.paint]
    a = paint_capture(booth_capture, *own, tmp_path / "a", stream="a")
    a2 = paint_capture(booth_capture, *own, tmp_path / "a2", stream="a")
    b = paint_capture(booth_capture, *own, tmp_path / "b", stream="b")
    post = {k: load_capture(f).post.colors for k, f in (("a", a), ("a2", a2), ("b", b))}
    np.testing.assert_array_equal(post["a"], post["a2"])            # deterministic
    for other in (post["b"], cap.post.colors):                     # independent noise
        assert np.mean(np.any(post["a"] != other, axis=1)) > 0.5
    with np.load(a / "truth.npz") as za, np.load(b / "truth.npz") as zb, \
            np.load(booth_capture / "truth.npz") as z0:
        flows = {float(np.ravel(z["flow_factor"])[0]) for z in (za, zb, z0)}
        assert len(flows) == 3
        assert "spray_pattern" not in za
    assert load_capture(a).meta.extra["booth"]["stream"] == "a"
    g = paint_capture(booth_capture, *own, tmp_path / "g", stream="a", pattern=HELD_OUT_PATTERN)
    with np.load(g / "truth.npz") as zg, np.load(a / "truth.npz") as za:
        assert json.loads(zg["spray_pattern"].reshape(-1)[0])["sigmas"] == [0.45]
        assert not np.allclose(zg["thickness_um"], za["thickness_um"])   # another gun's film
