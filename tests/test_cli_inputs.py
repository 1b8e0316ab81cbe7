"""Bad input to ``spcp simulate`` / ``spcp ingest``: exit 2, one stderr line, no output file."""
from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from spcp import cli

sys.path.insert(0, str(Path(__file__).resolve().parent))
from hostile_files import write_binary_ply  # noqa: E402

HEADER = "t,x,y,z,qw,qx,qy,qz,on\n"


def _garbage(folder):
    (folder / "post.ply").write_bytes(b"\x00\x13garbage bytes" * 64)
    return folder / "post.ply"


def _empty(folder):
    (folder / "post.ply").write_bytes(b"ply\nformat ascii 1.0\nelement vertex 0\n"
                                      b"property float x\nproperty float y\nproperty float z\n"
                                      b"property uchar red\nproperty uchar green\n"
                                      b"property uchar blue\nend_header\n")
    return folder / "post.ply"


def _no_colors(folder):
    (folder / "pre.ply").write_bytes(b"ply\nformat ascii 1.0\nelement vertex 2\n"
                                     b"property float x\nproperty float y\nproperty float z\n"
                                     b"end_header\n0 0 0.35\n0.01 0 0.35\n")
    return folder / "pre.ply"


def _nan(folder):
    pts = np.full((50, 3), 0.35)
    pts[:, 0] = np.linspace(-0.1, 0.1, 50)
    pts[10, 2] = np.nan
    # written by hand: save_cloud refuses to write non-finite points
    write_binary_ply(folder / "post.ply", pts, np.full((50, 3), 128, np.uint8))
    return folder / "post.ply"



def _missing(folder):
    (folder / "pre.ply").unlink()
    return folder / "pre.ply"


def _unknown_paint(folder):
    doc = json.loads((folder / "capture.json").read_text())
    doc["paint"] = "mauve"
    (folder / "capture.json").write_text(json.dumps(doc))
    return folder / "capture.json"


def _bad_format(folder):
    doc = json.loads((folder / "capture.json").read_text())
    doc["format"] = "something-else/2"
    (folder / "capture.json").write_text(json.dumps(doc))
    return folder / "capture.json"


def _trajectory(rows):
    def edit(folder):
        (folder / "trajectory.csv").write_text(HEADER + "".join(r + "\n" for r in rows))
        return folder / "trajectory.csv"
    return edit


def _miss(folder):
    # the gun sweeps a metre away from the plate
    return _trajectory(["0,-0.2,1.0,0.15,1,0,0,0,1", "4,0.2,1.0,0.15,1,0,0,0,0"])(folder)


BAD = {
    "missing file": (_missing, "no such file"),
    "malformed cloud": (_garbage, "not a readable point cloud"),
    "empty cloud": (_empty, "empty cloud"),
    "cloud without colors": (_no_colors, "no colors"),
    "nan coordinates": (_nan, "NaN"),
    "unknown paint": (_unknown_paint, "unknown paint"),
    "format string": (_bad_format, "format"),
    "non-increasing times": (_trajectory(["0,0,0,0.15,1,0,0,0,1", "1,0.1,0,0.15,1,0,0,0,1",
                                          "1,0.2,0,0.15,1,0,0,0,0"]), "does not increase"),
    "non-unit quaternion": (_trajectory(["0,0,0,0.15,1,0,0,0,1",
                                         "1,0.1,0,0.15,0.9,0,0,0,0"]), "unit"),
    "gun never on": (_trajectory(["0,0,0,0.15,1,0,0,0,0", "1,0.1,0,0.15,1,0,0,0,0"]),
                     "never on"),
    "spray misses": (_miss, "misses"),
}


def _run(argv, capsys):
    rc = cli.main(argv)
    out = capsys.readouterr()
    return rc, out.err


@pytest.mark.parametrize("command", ["ingest", "simulate"])
@pytest.mark.parametrize("case", BAD, ids=list(BAD))
def test_bad_input_exits_2_with_one_line(small_capture, tmp_path, capsys, case, command):
    folder = small_capture()
    make, problem = BAD[case]
    bad_file = make(folder)
    out = tmp_path / ("ds.parquet" if command == "ingest" else "t.npy")
    rc, err = _run([command, str(folder), "--out", str(out)], capsys)
    assert rc == 2
    lines = err.splitlines()
    assert len(lines) == 1, err
    assert lines[0].startswith(f"spcp {command}: {bad_file}: ") and problem in lines[0]
    assert "Traceback" not in err
    assert not out.exists() and list(tmp_path.iterdir()) == []


def test_missing_capture_folder_and_bad_palette(tmp_path, capsys, small_capture):
    out = tmp_path / "ds.parquet"
    rc, err = _run(["ingest", str(tmp_path / "nope"), "--out", str(out)], capsys)
    assert rc == 2 and err.count("\n") == 1 and f"{tmp_path / 'nope'}: no such" in err
    (tmp_path / "pal.json").write_text("{broken")
    rc, err = _run(["ingest", str(small_capture()), "--out", str(out), "--palette",
                    str(tmp_path / "pal.json")], capsys)
    assert rc == 2 and err.count("\n") == 1 and "pal.json: not a palette file" in err
    assert not out.exists()


def test_never_overwrites_a_file_inside_a_capture(small_capture, capsys):
    folder = small_capture()
    before = (folder / "pre.ply").read_bytes()
    for argv in (["simulate", str(folder), "--out", str(folder / "pre.ply")],
                 ["ingest", str(folder), "--out", str(folder / "capture.json")]):
        rc, err = _run(argv, capsys)
        assert rc == 2 and err.count("\n") == 1 and "inside a capture folder" in err
    assert (folder / "pre.ply").read_bytes() == before


def test_good_runs_print_where_the_output_went(small_capture, tmp_path, capsys):
    folder = small_capture(radius_meta_m=0.03)
    rc = cli.main(["simulate", str(folder), "--out", str(tmp_path / "t.npy")])
    out = capsys.readouterr().out
    assert rc == 0 and str(tmp_path / "t.npy") in out
    t = np.load(tmp_path / "t.npy")
    assert t.shape == (3600,) and t.dtype == np.float64 and (t > 0).any()
    rc = cli.main(["simulate", str(folder), "--out", str(tmp_path / "pre.npy"), "--cloud", "pre"])
    assert rc == 0 and np.load(tmp_path / "pre.npy").shape == (3600,)
    capsys.readouterr()
    rc = cli.main(["ingest", str(folder), "--out", str(tmp_path / "d.parquet"), "--calibrate", "coverage",
                   "--seed", "2"])
    out = capsys.readouterr().out
    assert rc == 0 and str(tmp_path / "d.parquet") in out
    assert "train" in out and "val" in out and "test" in out
    assert "IoU" in out and "0.03 ->" in out


@pytest.mark.parametrize("case", ["malformed cloud", "nan coordinates"])
def test_subprocess_shows_no_traceback(small_capture, tmp_path, case):
    folder = small_capture()
    bad_file = BAD[case][0](folder)
    out = tmp_path / "ds.parquet"
    env = {**os.environ, "PYTHONPATH": str(Path(cli.__file__).resolve().parents[1])}
    proc = subprocess.run([sys.executable, "-m", "spcp.cli", "ingest", str(folder), "--out",
                           str(out)], capture_output=True, text=True, env=env, timeout=120)
    assert proc.returncode == 2
    assert proc.stderr.splitlines() == [proc.stderr.strip()] and str(bad_file) in proc.stderr
    assert "Traceback" not in proc.stderr and proc.stdout == ""
    assert not out.exists()
