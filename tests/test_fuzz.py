"""Hostile input through the real ``spcp`` command (issue 13): one row per case.

Every case runs ``python -m spcp.cli ...`` in a subprocess on its own copy of a small world
(two captures, a dataset, a model folder, clouds for optimize) and must give exit code 2,
exactly one stderr line ``spcp <command>: ...`` naming the file and the problem, no traceback,
and leave every file and folder of the case's tree exactly as it was (sha256 of every file,
the list of folders): nothing overwritten, nothing half-written, nothing left behind.

The cases run two at a time in a thread pool (the cost is the interpreter start and the
imports of each subprocess); each row is then checked by its own test.
"""
from __future__ import annotations

import hashlib
import json
import os
import shutil
import signal
import stat
import subprocess
import sys
import time
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass
from pathlib import Path
from typing import Callable

import numpy as np
import pytest

sys.path.insert(0, str(Path(__file__).resolve().parent))
from capture_factory import make_capture  # noqa: E402
from hostile_files import write_ascii_ply, write_binary_ply  # noqa: E402

from spcp.ingest.clouds import Cloud, save_cloud  # noqa: E402

ROOT = Path(__file__).resolve().parents[1]
HEADER = "t,x,y,z,qw,qx,qy,qz,on\n"
ENV = {**os.environ, "PYTHONPATH": str(ROOT), "OMP_NUM_THREADS": "1", "MKL_NUM_THREADS": "1",
       "OPENBLAS_NUM_THREADS": "1", "MPLBACKEND": "Agg"}


def spcp(*argv, timeout=240, **kw) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-m", "spcp.cli", *map(str, argv)],
                          capture_output=True, text=True, env=ENV, timeout=timeout, **kw)


# --------------------------------------------------------------------------- the world
@pytest.fixture(scope="module")
def world(tmp_path_factory) -> Path:
    """Inputs every case copies: cap/, cap2/, ds.parquet, model/ (lr), work.ply, target.ply."""
    from spcp.ingest.capture import load_capture
    from spcp.ingest.clouds import Cloud, save_cloud
    from spcp.ingest.dataset import build_dataset, write_dataset
    from spcp.ingest.palette import load_palette
    from spcp.models.gun import write_model_gun
    from spcp.models.train import train_model

    w = tmp_path_factory.mktemp("fuzz-world")
    make_capture(w / "cap", n_points=900, radius_true_m=0.05)
    make_capture(w / "cap2", n_points=400, id="other", seed=1)
    cap = load_capture(w / "cap")
    palette = load_palette()
    df, norm = build_dataset([cap], seed=0, palette=palette)
    write_dataset(w / "ds.parquet", df, norm, palette)
    model, _ = train_model("lr", df, norm, palette)
    model.save(w / "model")
    write_model_gun(w / "model", df.attrs["spcp"])  # as spcp train does: the gun travels along
    save_cloud(w / "work.ply", cap.pre)
    target = Cloud(cap.pre.points_m, np.tile([0.8, 0.1, 0.1], (len(cap.pre), 1)))
    save_cloud(w / "target.ply", target)
    mlp, _ = train_model("mlp", df, norm, palette, epochs=1)   # a network, for model.json rows
    mlp.save(w / "mlp")
    proc = spcp("booth", "A", "--out", w / "booth", "--only", "1-1", "--points", "200")
    assert proc.returncode == 0, proc.stderr                    # a booth capture and its index
    return w


def snapshot(root: Path) -> dict[str, str]:
    """Every path under root -> sha256 of a regular file, or its kind."""
    out = {}
    for dirpath, dirnames, filenames in os.walk(root):
        for name in dirnames:
            out[os.path.join(dirpath, name)] = "dir"
        for name in filenames:
            p = os.path.join(dirpath, name)
            st = os.lstat(p)
            if stat.S_ISREG(st.st_mode):
                out[p] = hashlib.sha256(Path(p).read_bytes()).hexdigest()
            else:
                out[p] = f"mode {stat.S_IFMT(st.st_mode):o}"
    return out


# --------------------------------------------------------------------------- case helpers
def edit_json(path: Path, change: Callable[[dict], object]) -> Path:
    doc = json.loads(path.read_text())
    res = change(doc)
    path.write_text(json.dumps(doc if res is None else res))
    return path


def nested(depth: int) -> str:
    return "[" * depth + "]" * depth


def deep_json(path: Path, depth: int) -> Path:
    """Add a key nested ``depth`` lists deep to a JSON object file."""
    text = path.read_text().rstrip()
    path.write_text(text[:-1] + ', "deep": ' + nested(depth) + "}")
    return path


def gun(**values):
    def change(doc):
        doc["gun"].update(values)
    return change


def traj(d: Path, rows: list[str], name="cap/trajectory.csv") -> Path:
    p = d / name
    p.write_text(HEADER + "".join(r + "\n" for r in rows))
    return p


def plate(n=100, z=0.35):
    pts = np.full((n, 3), z)
    pts[:, 0] = np.linspace(-0.1, 0.1, n)
    pts[:, 1] = np.linspace(-0.1, 0.1, n)[::-1]
    return pts


def post(d: Path) -> Path:
    p = d / "cap" / "post.ply"
    p.unlink()
    return p


def set_post(d: Path, writer) -> Path:
    p = post(d)
    writer(p)
    return p


def rewrite_dataset(d: Path, change_df=None, change_meta=None) -> Path:
    import pyarrow as pa
    import pyarrow.parquet as pq

    p = d / "ds.parquet"
    table = pq.read_table(p)
    meta = json.loads(table.schema.metadata[b"spcp"])
    df = table.to_pandas()
    if change_df:
        change_df(df)
    if change_meta:
        change_meta(meta)
    t = pa.Table.from_pandas(df, preserve_index=False)
    t = t.replace_schema_metadata({b"spcp": json.dumps(meta).encode()})
    pq.write_table(t, p)
    return p


def model_json(d: Path, change) -> Path:
    return edit_json(d / "model" / "model.json", change)


def nan_weights(d: Path) -> Path:
    from safetensors.numpy import load_file, save_file

    w = d / "model" / "weights.safetensors"
    arrays = load_file(str(w))
    k = sorted(arrays)[0]
    arrays[k] = arrays[k].astype(np.float64) * np.nan
    save_file(arrays, str(w))
    digest = hashlib.sha256(w.read_bytes()).hexdigest()
    model_json(d, lambda m: m["weights"].update(sha256=digest))
    return w


def mkfifo(p: Path) -> Path:
    os.mkfifo(p)
    return p


def sim(d, out="out.npy", *extra):
    return ["simulate", d / "cap", "--out", d / out, *extra]


def opt(d, *extra, out="run"):
    return ["optimize", d / "model", "--workpiece", d / "work.ply", "--target",
            d / "target.ply", "--paint", "red", "--pop", "4", "--gens", "1", "--out", d / out,
            *extra]


@dataclass(frozen=True)
class Case:
    """One hostile input: ``make(d)`` prepares the case folder ``d`` (a copy of the world)
    and returns (argv, the file the line must name or None, a phrase the line must hold).

    A case with ``ok`` expects a correct result instead of a refusal: exit 0, at most one
    stderr line (a note, holding the phrase, naming the file), every file but ``outputs``
    (paths relative to ``d``) unchanged, and ``ok(d, proc)`` holds."""

    name: str
    cls: str
    make: Callable[[Path], tuple[list, Path | str | None, str]]
    ok: Callable[[Path, subprocess.CompletedProcess], None] | None = None
    outputs: tuple[str, ...] = ()


#: what spcp ingest writes: the dataset and its rig report beside it
INGEST_OUTPUTS = ("x.parquet", "x.rig.json", "x.rig.md")


def C(name, cls, make, ok=None, outputs=()):  # noqa: N802 - table shorthand
    return Case(name, cls, make, ok, tuple(outputs))


CASES = [
    # 1. outputs that would touch a capture folder
    C("simulate into another capture's post.ply", "capture-out",
      lambda d: (sim(d, "cap2/post.ply"), d / "cap2/post.ply", "capture")),
    C("simulate onto another capture's capture.json", "capture-out",
      lambda d: (sim(d, "cap2/capture.json"), d / "cap2/capture.json", "capture")),
    C("simulate new file in its own capture", "capture-out",
      lambda d: (sim(d, "cap/new.npy"), d / "cap/new.npy", "capture")),
    C("simulate new file in another capture", "capture-out",
      lambda d: (sim(d, "cap2/new.npy"), d / "cap2/new.npy", "capture")),
    C("simulate into a new subfolder of a capture", "capture-out",
      lambda d: (sim(d, "cap2/sub/deeper/t.npy"), d / "cap2/sub/deeper/t.npy", "capture")),
    C("ingest onto another capture's pre.ply", "capture-out",
      lambda d: (["ingest", d / "cap", "--out", d / "cap2/pre.ply"], d / "cap2/pre.ply",
                 "capture")),
    C("ingest via a symlink into a capture", "capture-out",
      lambda d: ((d / "link").symlink_to(d / "cap2"),
                 ["ingest", d / "cap", "--out", d / "link/ds.parquet"])[1:] +
      (d / "link/ds.parquet", "capture")),
    C("predict onto another capture's post.ply", "capture-out",
      lambda d: (["predict", d / "model", d / "cap", "--out", d / "cap2/post.ply"],
                 d / "cap2/post.ply", "capture")),
    C("booth into an existing capture", "capture-out",
      lambda d: (["booth", "A", "--out", d / "cap2", "--only", "1-1", "--points", "50"],
                 d / "cap2", "capture")),
    C("booth into a folder inside a capture", "capture-out",
      lambda d: (["booth", "A", "--out", d / "cap2/inner", "--only", "1-1", "--points", "50"],
                 d / "cap2/inner", "capture")),
    C("train into a capture folder", "capture-out",
      lambda d: (["train", d / "ds.parquet", "--model", "lr", "--out", d / "cap2"], d / "cap2",
                 "capture")),
    C("optimize into a capture folder", "capture-out",
      lambda d: (opt(d, out="cap2"), d / "cap2", "capture")),
    C("reproduce into a capture folder", "capture-out",
      lambda d: (["reproduce", "--out", d / "cap2", "--quick"], d / "cap2", "capture")),
    # 2. outputs that are not a (new or regular) file, or a run folder of another kind
    C("simulate onto a FIFO", "device-out",
      lambda d: (sim(d, mkfifo(d / "fifo.npy").name), d / "fifo.npy", "not a regular file")),
    C("simulate onto a folder", "device-out",
      lambda d: ((d / "afolder.npy").mkdir(), sim(d, "afolder.npy"))[1:] +
      (d / "afolder.npy", "folder")),
    C("simulate under a path through a file", "device-out",
      lambda d: (sim(d, "ds.parquet/t.npy"), d / "ds.parquet/t.npy", "not a folder")),
    C("train into a non-empty folder of something else", "device-out",
      lambda d: ((d / "notes").mkdir(), (d / "notes/a.txt").write_text("mine"),
                 ["train", d / "ds.parquet", "--model", "lr", "--out", d / "notes"])[2:] +
      (d / "notes", "not empty")),
    C("train onto a file", "device-out",
      lambda d: (["train", d / "ds.parquet", "--model", "lr", "--out", d / "work.ply"],
                 d / "work.ply", "not a folder")),
    C("optimize into a model folder", "device-out",
      lambda d: (opt(d, out="model"), d / "model", "not written by spcp optimize")),
    # 3. damaged clouds
    C("binary PLY cut short", "cloud",
      lambda d: (sim(d), set_post(d, lambda p: write_binary_ply(p, plate(), np.full((100, 3), 99),
                                                               cut_bytes=700)), "cut short")),
    C("binary PLY header claims more vertices", "cloud",
      lambda d: (sim(d), set_post(d, lambda p: write_binary_ply(p, plate(), np.full((100, 3), 9),
                                                               declared=150)), "cut short")),
    C("PLY header claims 10^12 vertices", "cloud",
      lambda d: (sim(d), set_post(d, lambda p: write_binary_ply(
          p, plate(), np.full((100, 3), 9), declared=10 ** 12)), "vertices")),
    C("ASCII PLY with a non-numeric row", "cloud",
      lambda d: (sim(d), set_post(d, lambda p: write_ascii_ply(
          p, ["0 0 0.35 200 10 10", "0.01 0 0.35 200 10 10", "0.02 abc 0.35 200 10 10"])),
          "not numeric")),
    C("ASCII PLY with fewer rows than declared", "cloud",
      lambda d: (sim(d), set_post(d, lambda p: write_ascii_ply(
          p, ["0 0 0.35 200 10 10", "0.01 0 0.35 200 10 10"], declared=40)), "vertices")),
    C("ASCII PLY with a short row", "cloud",
      lambda d: (sim(d), set_post(d, lambda p: write_ascii_ply(
          p, ["0 0 0.35 200 10 10", "0.01 0 0.35"])), "values")),
    C("PLY without end_header", "cloud",
      lambda d: (sim(d), set_post(d, lambda p: p.write_bytes(b"ply\nformat ascii 1.0\n"
                                                              b"element vertex 3\n")),
          "end_header")),
    C("garbage bytes as a cloud", "cloud",
      lambda d: (sim(d), set_post(d, lambda p: p.write_bytes(b"\x00\x13garbage" * 64)),
          "not a readable point cloud")),
    C("zero-byte cloud", "cloud",
      lambda d: (sim(d), set_post(d, lambda p: p.write_bytes(b"")), "empty")),
    C("cloud with zero vertices", "cloud",
      lambda d: (sim(d), set_post(d, lambda p: write_ascii_ply(p, [])), "empty")),
    C("NaN point", "cloud",
      lambda d: (sim(d), set_post(d, lambda p: write_binary_ply(
          p, np.where(np.arange(100)[:, None] == 7, np.nan, plate()), np.full((100, 3), 9))),
          "NaN")),
    C("infinite point", "cloud",
      lambda d: (sim(d), set_post(d, lambda p: write_binary_ply(
          p, np.where(np.arange(100)[:, None] == 3, np.inf, plate()), np.full((100, 3), 9))),
          "infinite")),
    C("two post clouds", "cloud",
      lambda d: (sim(d), (shutil.copy(d / "cap/post.ply", d / "cap/post.pcd"), d / "cap")[1],
                 "more than one post cloud")),
    C("missing pre cloud", "cloud",
      lambda d: (sim(d), ((d / "cap/pre.ply").unlink(), d / "cap/pre.ply")[1], "no such file")),
    C("workpiece is a damaged PLY", "cloud",
      lambda d: (opt(d), write_binary_ply(d / "work.ply", plate(), np.full((100, 3), 9),
                                          cut_bytes=1), "cut short")),
    # 4. capture.json: nesting, numbers, BOM-free damage
    C("capture.json nested 100000 deep", "json",
      lambda d: (sim(d), deep_json(d / "cap/capture.json", 100000), "nested")),
    C("gun rate 1e300", "numbers",
      lambda d: (sim(d), edit_json(d / "cap/capture.json", gun(rate_um_s=1e300)), "rate_um_s")),
    C("gun radius 1e-300", "numbers",
      lambda d: (sim(d), edit_json(d / "cap/capture.json", gun(radius_m=1e-300)), "radius_m")),
    C("gun height 1e300", "numbers",
      lambda d: (sim(d), edit_json(d / "cap/capture.json", gun(height_m=1e300)), "height_m")),
    C("gun beta 0.5", "numbers",
      lambda d: (sim(d), edit_json(d / "cap/capture.json", gun(beta=0.5)), "beta")),
    C("gun NaN literal", "numbers",
      lambda d: (sim(d), ((d / "cap/capture.json").write_text(
          (d / "cap/capture.json").read_text().replace('"rate_um_s": 40.0', '"rate_um_s": NaN')),
          d / "cap/capture.json")[1], "NaN")),
    C("gun rate as a string", "numbers",
      lambda d: (sim(d), edit_json(d / "cap/capture.json", gun(rate_um_s="fast")),
                 "rate_um_s")),
    C("unknown paint", "json",
      lambda d: (sim(d), edit_json(d / "cap/capture.json", lambda m: m.update(paint="mauve")),
                 "unknown paint")),
    C("wrong format tag", "json",
      lambda d: (sim(d), edit_json(d / "cap/capture.json", lambda m: m.update(format="x/2")),
                 "format")),
    C("capture.json not JSON", "json",
      lambda d: (sim(d), ((d / "cap/capture.json").write_text("{oops"),
                          d / "cap/capture.json")[1], "not valid JSON")),
    C("capture.json is a list", "json",
      lambda d: (sim(d), edit_json(d / "cap/capture.json", lambda m: [m]), "object")),
    C("capture.json is a folder (unreadable even as root)", "unreadable",
      lambda d: (sim(d), ((d / "cap/capture.json").unlink(), (d / "cap/capture.json").mkdir(),
                          d / "cap/capture.json")[2], "directory")),
    # trajectories
    C("trajectory time 1e308", "numbers",
      lambda d: (sim(d), traj(d, ["0,-0.1,0,0.15,1,0,0,0,1", "1e308,0.1,0,0.15,1,0,0,0,0"]),
                 "time")),
    C("trajectory segment of 10,000 km", "bounds",
      lambda d: (sim(d), traj(d, ["0,0,0,0.15,1,0,0,0,1", "1,1e7,0,0.15,1,0,0,0,0"]),
                 "position")),
    C("trajectory NaN time", "numbers",
      lambda d: (sim(d), traj(d, ["0,0,0,0.15,1,0,0,0,1", "nan,0.1,0,0.15,1,0,0,0,0"]),
                 "not finite")),
    C("trajectory non-numeric cell", "trajectory",
      lambda d: (sim(d), traj(d, ["0,0,0,0.15,1,0,0,0,1", "1,zero,0,0.15,1,0,0,0,0"]),
                 "not a number")),
    C("trajectory wrong header", "trajectory",
      lambda d: (sim(d), ((d / "cap/trajectory.csv").write_text("a,b\n1,2\n"),
                          d / "cap/trajectory.csv")[1], "header")),
    C("trajectory times do not increase", "trajectory",
      lambda d: (sim(d), traj(d, ["0,0,0,0.15,1,0,0,0,1", "0,0.1,0,0.15,1,0,0,0,0"]),
                 "does not increase")),
    C("trajectory non-unit quaternion", "trajectory",
      lambda d: (sim(d), traj(d, ["0,0,0,0.15,1,0,0,0,1", "1,0.1,0,0.15,2,0,0,0,0"]), "unit")),
    C("trajectory gun never on", "trajectory",
      lambda d: (sim(d), traj(d, ["0,0,0,0.15,1,0,0,0,0", "1,0.1,0,0.15,1,0,0,0,0"]),
                 "never on")),
    C("spray misses the cloud", "trajectory",
      lambda d: (sim(d), traj(d, ["0,-0.2,1.0,0.15,1,0,0,0,1", "4,0.2,1.0,0.15,1,0,0,0,0"]),
                 "misses")),
    C("--trajectory is a folder", "unreadable",
      lambda d: (sim(d, "out.npy", "--trajectory", d / "cap2"), d / "cap2", "directory")),
    C("--trajectory through a file", "unreadable",
      lambda d: (sim(d, "out.npy", "--trajectory", d / "work.ply/t.csv"), d / "work.ply/t.csv",
                 "not a directory")),
    # palettes
    C("palette nested deeply", "json",
      lambda d: (sim(d, "out.npy", "--palette", d / "pal.json"),
                 ((d / "pal.json").write_text('{"paints": ' + nested(50000) + "}"),
                  d / "pal.json")[1], "nested")),
    C("palette code 1e9", "palette",
      lambda d: (sim(d, "out.npy", "--palette", d / "pal.json"),
                 ((d / "pal.json").write_text('{"paints": {"teal": 1000000000}}'),
                  d / "pal.json")[1], "code")),
    C("palette code a string", "palette",
      lambda d: (sim(d, "out.npy", "--palette", d / "pal.json"),
                 ((d / "pal.json").write_text('{"paints": {"teal": "8"}}'), d / "pal.json")[1],
                 "code")),
    C("palette paints a list", "palette",
      lambda d: (sim(d, "out.npy", "--palette", d / "pal.json"),
                 ((d / "pal.json").write_text('{"paints": ["teal"]}'), d / "pal.json")[1],
                 "palette")),
    C("palette moves a paint", "palette",
      lambda d: (sim(d, "out.npy", "--palette", d / "pal.json"),
                 ((d / "pal.json").write_text('{"paints": {"red": 5}}'), d / "pal.json")[1],
                 "already has")),
    # datasets
    C("dataset colors of 1e6", "dataset",
      lambda d: (["train", d / "ds.parquet", "--model", "lr", "--out", d / "m2"],
                 rewrite_dataset(d, lambda df: df.__setitem__("painted_r", 1e6)), "outside")),
    C("dataset NaN paint_class", "dataset",
      lambda d: (["train", d / "ds.parquet", "--model", "lr", "--out", d / "m2"],
                 rewrite_dataset(d, lambda df: df.__setitem__(
                     "paint_class", np.where(np.arange(len(df)) == 2, np.nan, 1.0))), "NaN")),
    C("dataset paint_class 99", "dataset",
      lambda d: (["train", d / "ds.parquet", "--model", "lr", "--out", d / "m2"],
                 rewrite_dataset(d, lambda df: df.__setitem__("paint_class", 99)), "paint_class")),
    C("dataset NaN thickness", "dataset",
      lambda d: (["evaluate", d / "model", d / "ds.parquet"],
                 rewrite_dataset(d, lambda df: df.__setitem__("thickness_norm", np.nan)), "NaN")),
    C("dataset NaN normalization", "dataset",
      lambda d: (["train", d / "ds.parquet", "--model", "lr", "--out", d / "m2"],
                 rewrite_dataset(d, change_meta=lambda m: m["normalization"].update(
                     thickness_max_um=float("nan"))), "normalization")),
    C("dataset without val rows names the file", "dataset",
      lambda d: (["train", d / "ds.parquet", "--model", "lr", "--out", d / "m2"],
                 rewrite_dataset(d, lambda df: df.__setitem__("split", "train")), "'val' rows")),
    C("dataset not Parquet", "dataset",
      lambda d: (["evaluate", d / "model", d / "work.ply"], d / "work.ply", "not a Parquet")),
    # model folders
    C("model.json nested deeply", "model",
      lambda d: (["evaluate", d / "model", d / "ds.parquet"],
                 deep_json(d / "model/model.json", 5000), "nested")),
    C("model.json NaN normalization", "model",
      lambda d: (["evaluate", d / "model", d / "ds.parquet"], model_json(
          d, lambda m: m["normalization"].update(thickness_min_um=float("nan"))),
          "normalization")),
    C("model.json a million residual blocks", "bounds",
      lambda d: (["evaluate", d / "model", d / "ds.parquet"], model_json(
          d, lambda m: m.update(kind="spcp-ann", hyperparameters={"blocks": 1000000})),
          "blocks")),
    C("model.json huge hidden layer list", "bounds",
      lambda d: (["evaluate", d / "model", d / "ds.parquet"], model_json(
          d, lambda m: m.update(kind="mlp", hyperparameters={"hidden": [4000] * 60})),
          "weights")),
    C("model.json n_classes 10^9", "model",
      lambda d: (["evaluate", d / "model", d / "ds.parquet"], model_json(
          d, lambda m: m.update(n_classes=10 ** 9)), "n_classes")),
    C("NaN weights with a valid checksum", "model",
      lambda d: (["evaluate", d / "model", d / "ds.parquet"], nan_weights(d), "NaN")),
    C("weights checksum mismatch", "model",
      lambda d: (["evaluate", d / "model", d / "ds.parquet"],
                 ((d / "model/weights.safetensors").write_bytes(b"x" * 64),
                  d / "model/weights.safetensors")[1], "checksum")),
    C("model folder without model.json", "model",
      lambda d: (["predict", d / "cap2", d / "cap", "--out", d / "p.ply"], d / "cap2",
                 "not a model folder")),
    # optimize's arguments and clouds
    C("optimize --raster-spacing 1e-9", "bounds",
      lambda d: (opt(d, "--raster-spacing", "1e-9"), "--raster-spacing", "spacing")),
    C("optimize negative --time-budget", "bounds",
      lambda d: (opt(d, "--time-budget", "-5"), "--time-budget", "> 0")),
    C("optimize height bounds reversed", "bounds",
      lambda d: (opt(d, "--height-bounds", "0.2", "0.1"), "--height-bounds", "below")),
    C("optimize speed bound inf", "bounds",
      lambda d: (opt(d, "--speed-bounds", "0.1", "inf"), "--speed-bounds", "finite")),
    C("optimize target 1 km from the workpiece", "bounds",
      lambda d: (opt(d), (d / "target.ply").unlink() or save_cloud(
                 d / "target.ply", Cloud(plate() + [1000.0, 0, 0], np.full((100, 3), 0.5)))
                 or d / "target.ply",
                 "from the workpiece")),
    C("optimize --gun with rate 1e300", "numbers",
      lambda d: (opt(d, "--gun", d / "gun.json"), ((d / "gun.json").write_text(
          '{"model": "beta", "rate_um_s": 1e300, "radius_m": 0.04, "height_m": 0.2}'),
          d / "gun.json")[1], "rate_um_s")),
]


# --------------------------------------------------------------------------- issue 24
# Whose folder it is, writes that really happened, every reader checked, geometry, metadata
# values, and the smaller things (terminal control, leftovers, the time budget).
def mark_file(d: Path, rel: str, text: str = "mine") -> Path:
    p = d / rel
    p.parent.mkdir(parents=True, exist_ok=True)
    p.write_text(text)
    return p


def unmark(folder: Path) -> Path:
    (folder / ".spcp-run").unlink()
    return folder


def fake_run(d: Path, name: str = "run") -> Path:
    """An earlier optimize run folder (its marker lists its files)."""
    from spcp._plumbing.fileio import replace_folder

    with replace_folder(d / name, marker="optimize") as staging:
        (staging / "pareto.csv").write_text("f1,f2\n0.1,1.0\n")
        (staging / "summary.json").write_text("{}\n")
    return d / name


def gun_json(d: Path, change, model="model") -> Path:
    return edit_json(d / model / "gun.json", change)


def booth_json(d: Path, change) -> Path:
    return edit_json(d / "booth/1-1/capture.json", change)


def paint_argv(d: Path, out="painted"):
    return ["booth", "paint", d / "booth/1-1", "--trajectory", d / "booth/1-1/trajectory.csv",
            "--paint", "red", "--out", d / out]


def pred(d, *extra):
    return ["predict", d / "model", d / "cap", "--out", d / "p.ply", *extra]


def score_argv(d, target="t.ply"):
    return ["score", d / "cap", "--target", d / target]


def target_cloud(d: Path, points, name="t.ply") -> Path:
    save_cloud(d / name, Cloud(np.asarray(points, float), np.full((len(points), 3), 0.5)))
    return d / name


def post_points(d: Path) -> np.ndarray:
    from spcp.ingest.clouds import load_cloud

    return load_cloud(d / "cap/post.ply").points_m


def with_outlier(d: Path, far: float) -> Path:
    """Keep a clean copy of cap/ as clean/, then add one point ``far`` m away to its post."""
    from spcp.ingest.clouds import load_cloud

    shutil.copytree(d / "cap", d / "clean")
    c = load_cloud(d / "cap/post.ply")
    p = post(d)
    write_binary_ply(p, np.vstack([c.points_m, [[far, 0.0, 0.35]]]),
                     np.rint(np.vstack([c.colors, [[0.5, 0.5, 0.5]]]) * 255))
    return p


def simulated_as_clean(d: Path, proc) -> None:
    """The thickness of every kept point equals the clean capture's; 0 at the outlier."""
    from spcp.ingest.capture import load_capture
    from spcp.ingest.dataset import capture_thickness_um

    got = np.load(d / "out.npy")
    want = capture_thickness_um(load_capture(d / "clean"))
    assert got.shape == (len(want) + 1,) and got[-1] == 0.0
    assert np.array_equal(got[:-1], want)
    assert "1 outlier" in proc.stdout


def rows_as_clean(d: Path, proc) -> None:
    import pandas as pd

    from spcp.ingest.capture import load_capture
    from spcp.ingest.dataset import build_dataset, read_dataset

    got, _, _ = read_dataset(d / "x.parquet")
    want, _ = build_dataset([load_capture(d / "clean")], seed=0)
    cols = [c for c in want.columns if c != "split"]
    pd.testing.assert_frame_equal(got[cols].reset_index(drop=True),
                                  want[cols].reset_index(drop=True))


def ply16(d: Path, ascii_: bool = False, bad: bool = False) -> Path:
    """cap/post.ply rewritten with 16-bit colors (the 8-bit ones times 257: the same colors)."""
    from spcp.ingest.clouds import load_cloud

    c = load_cloud(d / "cap/post.ply")
    rgb16 = np.rint(c.colors * 65535).astype(np.uint16)
    p = post(d)
    props = "".join(f"property double {k}\n" for k in "xyz") + "".join(
        f"property ushort {k}\n" for k in ("red", "green", "blue"))
    head = (f"ply\nformat {'ascii' if ascii_ else 'binary_little_endian'} 1.0\n"
            f"element vertex {len(c)}\n{props}end_header\n").encode()
    if ascii_:
        rows = [f"{x!r} {y!r} {z!r} {r} {g} {b}" for (x, y, z), (r, g, b)
                in zip(c.points_m.tolist(), rgb16.tolist())]
        if bad:
            rows[3] = rows[3].rsplit(" ", 1)[0] + " 70000"
        p.write_bytes(head + ("\n".join(rows) + "\n").encode())
    else:
        rec = np.zeros(len(c), dtype=[("x", "<f8"), ("y", "<f8"), ("z", "<f8"), ("r", "<u2"),
                                      ("g", "<u2"), ("b", "<u2")])
        rec["x"], rec["y"], rec["z"] = c.points_m.T
        rec["r"], rec["g"], rec["b"] = rgb16.T
        p.write_bytes(head + rec.tobytes())
    (d / "rgb16.npy").write_bytes(b"")   # a marker file of the case: unchanged by the run
    np.save(d / "expect16.npy", rgb16.astype(np.float64) / 65535.0)
    return p


def colors16_scaled(d: Path, proc) -> None:
    from spcp.ingest.dataset import read_dataset

    got, _, _ = read_dataset(d / "x.parquet")
    want = np.load(d / "expect16.npy")
    pts = post_points(d)
    idx = {tuple(p): i for i, p in enumerate(pts.tolist())}
    rows = [idx[tuple(p)] for p in got[["x", "y", "z"]].to_numpy().tolist()]
    assert np.allclose(got[["painted_r", "painted_g", "painted_b"]].to_numpy(), want[rows],
                       rtol=0, atol=1e-12)


def renormalized(d: Path) -> Path:
    """ds.parquet normalized over another range (twice the max): another dataset's scale."""
    def meta(m):
        m["normalization"]["thickness_max_um"] *= 2.0

    def df(frame):
        lo = frame["thickness_um"].min()
        frame["thickness_norm"] = (frame["thickness_um"] - lo) / (2 * frame["thickness_um"].max()
                                                                 - lo)
    return rewrite_dataset(d, df, meta)


def evaluated_with_model_norm(d: Path, proc) -> None:
    from spcp.ingest.dataset import read_dataset
    from spcp.models.evaluation import evaluate_model
    from spcp.models.registry import load_model

    df, _, _ = read_dataset(d / "ds_orig.parquet")
    want = evaluate_model(load_model(d / "model"), df, "test")
    got = json.loads(proc.stdout)
    assert got["rmse"] == pytest.approx(want["rmse"], rel=1e-6), (got, want)


def index_appended(d: Path, proc) -> None:
    old = (d / "index_before.csv").read_bytes()
    new = (d / "booth/index.csv").read_bytes()
    assert new.startswith(old) and new[len(old):].startswith(b"1-2,")
    assert (d / "booth/1-2/capture.json").is_file()


def model_replaced(d: Path, proc) -> None:
    from spcp._plumbing.runs import read_marker
    from spcp.models.registry import load_model

    kind, files = read_marker(d / "model")
    assert kind == "train" and sorted(files) == ["gun.json", "model.json", "weights.safetensors"]
    load_model(d / "model")


def over_budget_said(d: Path, proc) -> None:
    summary = json.loads((d / "run/summary.json").read_text())
    assert summary["time_budget"] == {"budget_s": 0.001, "met": False}
    assert summary["chosen"]["f2"] > 0.001


def no_floor(d: Path, proc) -> None:
    assert "noise floor" not in proc.stdout and "f1" in proc.stdout


def garbage(p: Path) -> Path:
    p.write_bytes(b"PK\x03\x04 not really a zip" * 10)
    return p


def bad_truth_shapes(d: Path) -> Path:
    from spcp.booth.generate import npz_bytes

    p = d / "booth/1-1/truth.npz"
    with np.load(p) as z:
        arrays = {k: z[k] for k in z.files}
    arrays["surface_m"] = arrays["surface_m"][:, :2]
    p.write_bytes(npz_bytes(arrays))
    return p


def escaped(d: Path) -> Path:
    """Two copies of cap whose id carries terminal control sequences."""
    evil = "plate\x1b]0;owned\x07\x1b[2J\x1b[31m"
    edit_json(d / "cap/capture.json", lambda m: m.update(id=evil))
    shutil.copytree(d / "cap", d / "cap3")
    return d / "cap3/capture.json"


def layers(d: Path, mine: list, other: list) -> Path:
    """layers_below of cap (id plate) and cap2 (id other); the file named: the one that
    closes a cycle (cap2, found second), else cap's."""
    edit_json(d / "cap/capture.json", lambda m: m.update(layers_below=mine))
    edit_json(d / "cap2/capture.json", lambda m: m.update(layers_below=other))
    return d / ("cap2" if other else "cap") / "capture.json"


def hp(d: Path, **values) -> Path:
    return edit_json(d / "mlp/model.json", lambda m: m["hyperparameters"].update(values))


def ds_meta(d: Path, change) -> Path:
    return rewrite_dataset(d, change_meta=change)


def train(d, *extra, out="m2", ds="ds.parquet"):
    return ["train", d / ds, "--model", "lr", "--out", d / out, *extra]


def boo(d, *extra, out="b"):
    return ["booth", "A", "--out", d / out, "--only", "1-2", "--points", "50", *extra]


CASES += [
    # 1. ownership: a folder is replaced only when wholly an earlier output of the command
    C("train into a model folder holding the user's notes", "ownership",
      lambda d: (train(d, out="model"), (mark_file(d, "model/notes.txt"), d / "model")[1],
                 "holds notes.txt")),
    C("train into an unmarked model folder holding the user's notes", "ownership",
      lambda d: (train(d, out="model"), (unmark(d / "model"), mark_file(d, "model/notes.txt"),
                                         d / "model")[2], "holds notes.txt")),
    C("train into a folder that merely holds a model.json", "ownership",
      lambda d: (train(d, out="u"), (mark_file(d, "u/model.json", "{}"),
                                     mark_file(d, "u/data.csv", "a,b\n"), d / "u")[2],
                 "holds data.csv")),
    C("optimize into a folder holding summary.json and the user's file", "ownership",
      lambda d: (opt(d, out="r"), (mark_file(d, "r/summary.json", "{}"),
                                   mark_file(d, "r/mine.txt"), d / "r")[2], "holds mine.txt")),
    C("optimize into an earlier run with a capture nested two deep", "ownership",
      lambda d: (opt(d), (fake_run(d), shutil.copytree(d / "cap2", d / "run/sub/deep"),
                          d / "run")[2], "capture folder sub/deep")),
    C("train into an earlier model folder whose model.json was edited", "ownership",
      lambda d: (train(d, out="model"), (edit_json(d / "model/model.json", lambda m: None),
                                         d / "model")[1], "changed since spcp train")),
    C("train into an earlier model folder holding the user's empty folder", "ownership",
      lambda d: (train(d, out="model"), ((d / "model/extra").mkdir(), d / "model")[1],
                 "holds extra")),
    C("train into a model folder whose weights are a link", "ownership",
      lambda d: (train(d, out="model"), (os.replace(d / "model/weights.safetensors",
                                                    d / "w.safetensors"),
                                         (d / "model/weights.safetensors").symlink_to(
                                             d / "w.safetensors"), d / "model")[2],
                 "holds weights.safetensors")),
    C("optimize into a folder train wrote", "ownership",
      lambda d: (opt(d, out="model"), d / "model", "not written by spcp optimize")),
    C("booth into a folder holding the user's index.csv", "ownership",
      lambda d: (boo(d), mark_file(d, "b/index.csv", "name,value\na,1\n"), "index.csv")),
    C("booth into a folder holding a non-UTF-8 index.csv", "ownership",
      lambda d: (boo(d), ((d / "b").mkdir(), (d / "b/index.csv").write_bytes(
          b"id,base,paint,height_cm,folder\n\xff\xfe,x,red,15,a\n"), d / "b/index.csv")[2],
          "UTF-8")),
    C("booth into a folder whose index.csv is a link", "ownership",
      lambda d: (boo(d, out="booth"), ((d / "idx.csv").write_bytes(
          (d / "booth/index.csv").read_bytes()), (d / "booth/index.csv").unlink(),
          (d / "booth/index.csv").symlink_to(d / "idx.csv"), d / "booth/index.csv")[3],
          "not a file")),
    C("booth adds its row to its own index", "ownership",
      lambda d: (boo(d, out="booth"), (shutil.copy(d / "booth/index.csv",
                                                   d / "index_before.csv"), None)[1], "wrote 1"),
      ok=index_appended, outputs=("booth/index.csv", "booth/1-2")),
    C("train replaces an unmarked model folder of its own names", "ownership",
      lambda d: (train(d, out="model"), (unmark(d / "model"), None)[1], "wrote"),
      ok=model_replaced, outputs=("model",)),
    C("train replaces its own earlier model folder", "ownership",
      lambda d: (train(d, out="model"), None, "wrote"), ok=model_replaced, outputs=("model",)),
    # 3. every file argument through the checked readers; inputs that cannot be compared
    C("predict --gun a FIFO", "reader",
      lambda d: (pred(d, "--gun", mkfifo(d / "gun.fifo")), d / "gun.fifo",
                 "not a regular file")),
    C("predict --gun /dev/zero", "reader",
      lambda d: (pred(d, "--gun", "/dev/zero"), "/dev/zero", "not a regular file")),
    C("optimize --gun a 20 MB file", "reader",
      lambda d: (opt(d, "--gun", d / "big.json"), (open(d / "big.json", "wb").truncate(20 << 20),
                                                  d / "big.json")[1], "too large")),
    C("predict with gun.json a FIFO", "reader",
      lambda d: (pred(d), ((d / "model/gun.json").unlink(), mkfifo(d / "model/gun.json"))[1],
                 "not a regular file")),
    C("simulate --trajectory a FIFO", "reader",
      lambda d: (sim(d, "out.npy", "--trajectory", mkfifo(d / "t.csv")), d / "t.csv",
                 "not a regular file")),
    C("simulate --palette /dev/zero", "reader",
      lambda d: (sim(d, "out.npy", "--palette", "/dev/zero"), "/dev/zero",
                 "not a regular file")),
    C("score a target 1 km away", "reader",
      lambda d: (score_argv(d), target_cloud(d, post_points(d) + [1000.0, 0, 0]), "lies")),
    C("score a target of a part beside this one", "reader",
      lambda d: (score_argv(d), target_cloud(d, post_points(d) + [0.6, 0, 0]), "lies")),
    C("score a target of a corner of the part", "reader",
      lambda d: (score_argv(d), target_cloud(d, (lambda p: p[(p[:, 0] < p[:, 0].min() + 0.02)
                                                           & (p[:, 1] < p[:, 1].min() + 0.02)])(
          post_points(d))), "covers little")),
    C("evaluate a dataset normalized over another range", "reader",
      lambda d: (["evaluate", d / "model", d / "ds.parquet", "--json"],
                 (shutil.copy(d / "ds.parquet", d / "ds_orig.parquet"), renormalized(d))[1],
                 "normalized with the model's"), ok=evaluated_with_model_norm),
    # 4. geometry: stray far points dropped, said, and without effect on the others
    C("post point 1e10 m away is dropped", "geometry",
      lambda d: (sim(d), with_outlier(d, 1e10), "dropped 1 of 901"), ok=simulated_as_clean,
      outputs=("out.npy",)),
    C("post point 1e200 m away is dropped", "geometry",
      lambda d: (sim(d), with_outlier(d, 1e200), "dropped 1 of 901"), ok=simulated_as_clean,
      outputs=("out.npy",)),
    C("post point 2 km away leaves the dataset's rows as they were", "geometry",
      lambda d: (["ingest", d / "cap", "--out", d / "x.parquet", "--calibrate", "none"],
                 with_outlier(d, 2000.0), "dropped 1 of 901"), ok=rows_as_clean,
      outputs=INGEST_OUTPUTS),
    C("cloud in millimetres", "geometry",
      lambda d: (sim(d), set_post(d, lambda p: write_binary_ply(p, plate() * 1000,
                                                               np.full((100, 3), 9))),
                 "metres")),
    C("16-bit binary PLY colors are scaled", "geometry",
      lambda d: (["ingest", d / "cap", "--out", d / "x.parquet", "--calibrate", "none"],
                 (ply16(d), None)[1], "wrote"), ok=colors16_scaled, outputs=INGEST_OUTPUTS),
    C("16-bit ASCII PLY colors are scaled", "geometry",
      lambda d: (["ingest", d / "cap", "--out", d / "x.parquet", "--calibrate", "none"],
                 (ply16(d, ascii_=True), None)[1], "wrote"), ok=colors16_scaled,
      outputs=INGEST_OUTPUTS),
    C("16-bit ASCII PLY color 70000", "geometry",
      lambda d: (sim(d), ply16(d, ascii_=True, bad=True), "0 to 65535")),
    # 5. metadata values checked by type and range where they are read
    C("layers_below in a cycle", "metadata",
      lambda d: (["ingest", d / "cap", d / "cap2", "--out", d / "x.parquet", "--calibrate",
                  "none", "--overlap-only"], layers(d, ["other"], ["plate"]), "cycle")),
    C("layers_below names the capture itself", "metadata",
      lambda d: (["ingest", d / "cap", d / "cap2", "--out", d / "x.parquet", "--calibrate",
                  "none", "--overlap-only"], layers(d, ["plate"], []), "itself")),
    C("gun.json shift_m not numbers", "metadata",
      lambda d: (pred(d), gun_json(d, lambda g: g.update(shift_m={"plate": "abc"})),
                 "shift_m")),
    C("gun.json captures a list", "metadata",
      lambda d: (pred(d, "--gun", "plate"), gun_json(d, lambda g: g.update(captures=["plate"])),
                 "'captures'")),
    C("gun.json gun a number", "metadata",
      lambda d: (pred(d), gun_json(d, lambda g: g.update(gun=7)), "'gun'")),
    C("capture.json gun model a list", "metadata",
      lambda d: (sim(d), edit_json(d / "cap/capture.json", gun(model=["beta"])), "gun model")),
    C("model.json hidden a string", "metadata",
      lambda d: (["evaluate", d / "mlp", d / "ds.parquet"], hp(d, hidden="194"), "hidden")),
    C("model.json hidden of fractions", "metadata",
      lambda d: (["evaluate", d / "mlp", d / "ds.parquet"], hp(d, hidden=[1.5, 2.5]),
                 "hidden")),
    C("model.json epochs 40.5", "metadata",
      lambda d: (["evaluate", d / "mlp", d / "ds.parquet"], hp(d, epochs=40.5), "epochs")),
    C("model.json lr a list", "metadata",
      lambda d: (["evaluate", d / "mlp", d / "ds.parquet"], hp(d, lr=[0.001]), "lr")),
    C("booth seed -1 in capture.json", "metadata",
      lambda d: (paint_argv(d), booth_json(d, lambda m: m["booth"].update(seed=-1)), "seed")),
    C("booth seed a string in capture.json", "metadata",
      lambda d: (paint_argv(d), booth_json(d, lambda m: m["booth"].update(seed="zero")),
                 "seed")),
    C("booth truth.npz damaged", "metadata",
      lambda d: (paint_argv(d), garbage(d / "booth/1-1/truth.npz"), "truth")),
    C("booth truth.npz arrays of the wrong shape", "metadata",
      lambda d: (paint_argv(d), bad_truth_shapes(d), "damaged booth truth")),
    C("score a capture whose truth.npz is damaged", "metadata",
      lambda d: (["score", d / "cap", "--target", d / "target.ply"],
                 (garbage(d / "cap/truth.npz"), None)[1], "f1"), ok=no_floor),
    C("train --seed -1", "metadata",
      lambda d: (train(d, "--seed", "-1"), "--seed", "must be in")),
    C("ingest --seed -5", "metadata",
      lambda d: (["ingest", d / "cap", "--out", d / "x.parquet", "--seed", "-5"], "--seed",
                 "must be in")),
    C("optimize --seed -1", "metadata", lambda d: (opt(d, "--seed", "-1"), "--seed", "must be in")),
    C("booth --seed -2", "metadata", lambda d: (boo(d, "--seed", "-2"), "--seed", "must be in")),
    C("dataset metadata: a capture's gun a string", "metadata",
      lambda d: (train(d), ds_meta(d, lambda m: m["captures"]["plate"].update(gun="beta")),
                 "metadata gun")),
    C("dataset metadata: shift_m of two numbers", "metadata",
      lambda d: (train(d), ds_meta(d, lambda m: m["captures"]["plate"].update(
          calibration={"shift_m": [0.0, 1.0]})), "shift_m")),
    C("dataset metadata: captures a list", "metadata",
      lambda d: (train(d), ds_meta(d, lambda m: m.update(captures=["plate"])), "'captures'")),
    # 6. the smaller class
    C("terminal control in a paint name", "terminal",
      lambda d: (sim(d), edit_json(d / "cap/capture.json", lambda m: m.update(
          paint="mauve\x1b]0;owned\x07\x1b[2J")), "unknown paint")),
    C("terminal control in a capture id", "terminal",
      lambda d: (["ingest", d / "cap", d / "cap3", "--out", d / "x.parquet", "--calibrate",
                  "none"], escaped(d), "appears twice")),
    C("booth --seed 1.5 is one line", "usage",
      lambda d: (boo(d, "--seed", "1.5"), "--seed", "invalid int value")),
    C("train --model unknown is one line", "usage",
      lambda d: (["train", d / "ds.parquet", "--model", "nope", "--out", d / "m2"], "--model",
                 "invalid choice")),
    C("tables with a missing dataset leaves no --out", "leftover",
      lambda d: (["tables", "--group", "A", "--out", d / "new/tables", "--dataset",
                  d / "missing.parquet", "--quick"], d / "missing.parquet", "no such file")),
    C("ingest into new folders with a damaged capture leaves none", "leftover",
      lambda d: (["ingest", d / "cap", "--out", d / "new/sub/x.parquet"],
                 ((d / "cap/pre.ply").unlink(), d / "cap/pre.ply")[1], "no such file")),
    C("--time-budget that nothing meets is said", "budget",
      lambda d: (opt(d, "--time-budget", "0.001", "--layouts", "raster"), None,
                 "note: no solution"),
      ok=over_budget_said, outputs=("run",)),
]


def _run_case(case: Case, base: Path, world: Path) -> dict:
    d = base / case.name.replace(" ", "_").replace("/", "_").replace(",", "")
    shutil.copytree(world, d, symlinks=True)
    argv, bad, phrase = case.make(d)
    before = snapshot(d)
    t0 = time.perf_counter()
    proc = spcp(*argv)
    return {"proc": proc, "bad": bad, "phrase": phrase, "before": before,
            "after": snapshot(d), "argv": [str(a) for a in argv], "dir": d,
            "seconds": time.perf_counter() - t0}


class LazyResults(dict):
    """A case's outcome computed when first asked for."""

    def __init__(self, base: Path, world: Path):
        super().__init__()
        self.base, self.world = base, world

    def __missing__(self, name: str) -> dict:
        case = next(c for c in CASES if c.name == name)
        self[name] = _run_case(case, self.base, self.world)
        return self[name]


@pytest.fixture(scope="module")
def results(world, tmp_path_factory, request) -> dict:
    """The outcome of every selected case; cases run two at a time."""
    selected = {item.callspec.params["case"].name for item in request.session.items
                if getattr(item, "callspec", None) and "case" in item.callspec.params
                and item.module is request.module}
    base = tmp_path_factory.mktemp("fuzz-cases")
    if os.environ.get("PYTEST_XDIST_WORKER"):
        # pytest-xdist already runs two workers, each on its own share of the rows: run each
        # case when its row comes (LazyResults), not every case on every worker.
        return LazyResults(base, world)
    t0 = time.perf_counter()
    with ThreadPoolExecutor(max_workers=2) as pool:
        futures = {c.name: pool.submit(_run_case, c, base, world) for c in CASES
                   if c.name in selected}
        out = {name: f.result() for name, f in futures.items()}
    wall = time.perf_counter() - t0
    slowest = sorted(out.items(), key=lambda kv: -kv[1]["seconds"])[:3]
    print(f"\n{len(out)} fuzz cases in {wall:.1f} s wall (2 at a time); slowest: "
          + ", ".join(f"{k} {v['seconds']:.1f} s" for k, v in slowest))
    return out


def test_table_covers_every_class():
    assert len(CASES) >= 124 and len({c.name for c in CASES}) == len(CASES)
    assert {c.cls for c in CASES} >= {"capture-out", "device-out", "cloud", "json", "numbers",
                                      "bounds", "dataset", "model", "palette", "unreadable",
                                      "trajectory", "ownership", "reader", "geometry",
                                      "metadata", "terminal", "usage", "leftover", "budget"}


def _outside(snap: dict[str, str], d: Path, outputs: tuple[str, ...]) -> dict[str, str]:
    roots = [str(d / o) for o in outputs]
    return {k: v for k, v in snap.items()
            if not any(k == r or k.startswith(r + os.sep) for r in roots)}


@pytest.mark.slow  # about 2.5 s of interpreter start and imports per case
@pytest.mark.parametrize("case", CASES, ids=[c.name for c in CASES])
def test_hostile_input(case: Case, results):
    r = results[case.name]
    proc = r["proc"]
    command = r["argv"][0]
    err = proc.stderr
    context = f"argv {r['argv']}\nstdout {proc.stdout!r}\nstderr {err!r}"
    assert "Traceback" not in err and "\x1b" not in err and "\x07" not in err, context
    assert ".part" not in err and ".old" not in err, context  # no staging path named
    lines = err.splitlines()
    if case.ok is not None:
        assert proc.returncode == 0, context
        assert len(lines) <= 1, context
        if lines:
            assert lines[0].startswith(f"spcp {command}: note: "), context
        assert r["phrase"] in (lines[0] if lines else proc.stdout), context
        if r["bad"] is not None:
            assert str(r["bad"]) in err, context
        before, after = (_outside(r[k], r["dir"], case.outputs) for k in ("before", "after"))
        assert after == before, \
            f"files changed: {sorted(set(after.items()) ^ set(before.items()))}\n{context}"
        case.ok(r["dir"], proc)
        return
    assert proc.returncode == 2, context
    assert len(lines) == 1, context
    line = lines[0]
    assert line.startswith(f"spcp {command}: "), context
    if r["bad"] is not None:
        assert str(r["bad"]) in line, context
    assert r["phrase"] in line, context
    assert r["after"] == r["before"], \
        f"files changed: {sorted(set(r['after'].items()) ^ set(r['before'].items()))}\n{context}"


# --------------------------------------------------------------------------- full, read-only
@pytest.fixture
def small_mount(tmp_path):
    """A 1 MiB tmpfs at tmp_path/mnt (skipped where mounting is not allowed)."""
    mnt = tmp_path / "mnt"
    mnt.mkdir()
    if subprocess.run(["mount", "-t", "tmpfs", "-o", "size=1m", "tmpfs", str(mnt)],
                      capture_output=True).returncode != 0:
        pytest.skip("cannot mount a tmpfs here")
    try:
        yield mnt
    finally:
        subprocess.run(["umount", "-l", str(mnt)], capture_output=True)


def _one_line_exit_2(proc, command, where):
    lines = proc.stderr.splitlines()
    assert proc.returncode == 2 and len(lines) == 1, proc.stderr
    assert lines[0].startswith(f"spcp {command}: ") and str(where) in lines[0], proc.stderr
    assert "Traceback" not in proc.stderr


def _fill(mnt: Path) -> None:
    with open(mnt / "filler", "wb") as f:
        try:
            while True:
                f.write(b"\0" * 65536)
        except OSError:
            pass


@pytest.mark.parametrize("what", ["simulate", "ingest", "train", "predict", "booth",
                                  "booth paint", "optimize"])
def test_full_disk_leaves_nothing(world, small_mount, what, tmp_path):
    """A full disk: exit 2 naming the output, never "wrote" (issue 24: open3d's PLY writer
    reported a 0-byte file as written; every write is read back before its rename)."""
    src = tmp_path / "w"
    shutil.copytree(world, src)
    _fill(small_mount)
    out = {"simulate": small_mount / "sub" / "t.npy", "ingest": small_mount / "d.parquet",
           "train": small_mount / "m" / "model", "predict": small_mount / "p.ply",
           "booth": small_mount / "b", "booth paint": small_mount / "painted",
           "optimize": small_mount / "run"}[what]
    argv = {"simulate": ["simulate", src / "cap", "--out", out],
            "ingest": ["ingest", src / "cap", "--out", out],
            "train": ["train", src / "ds.parquet", "--model", "lr", "--out", out],
            "predict": ["predict", src / "model", src / "cap", "--out", out],
            "booth": ["booth", "A", "--out", out, "--only", "1-2", "--points", "50"],
            "booth paint": paint_argv(src, out=out),
            "optimize": opt(src, out=out)}[what]
    before = snapshot(src)
    proc = spcp(*argv)
    _one_line_exit_2(proc, what.split()[0], out)
    assert "space" in proc.stderr or "disk full" in proc.stderr, proc.stderr
    assert ".part" not in proc.stderr and "wrote" not in proc.stdout
    assert sorted(p.name for p in small_mount.iterdir()) == ["filler"]
    assert snapshot(src) == before


def test_read_only_folder_leaves_nothing(world, small_mount, tmp_path):
    if subprocess.run(["mount", "-o", "remount,ro", str(small_mount)],
                      capture_output=True).returncode != 0:
        pytest.skip("cannot remount read-only here")
    for argv, out in ((["simulate", world / "cap", "--out", small_mount / "a" / "t.npy"],
                       small_mount / "a" / "t.npy"),
                      (["train", world / "ds.parquet", "--model", "lr", "--out",
                        small_mount / "model"], small_mount / "model")):
        proc = spcp(*argv)
        _one_line_exit_2(proc, argv[0], out)
        assert "read-only" in proc.stderr
    assert list(small_mount.iterdir()) == []


# --------------------------------------------------------------------------- as a normal user
def _as_user() -> list[str] | None:
    """The argv prefix that runs a command as an unprivileged user: nothing when not root,
    ``setpriv`` to nobody as root (CI runs as root), None when neither works."""
    if os.geteuid() != 0:
        return []
    import pwd

    setpriv = shutil.which("setpriv")
    try:
        nobody = pwd.getpwnam("nobody")
    except KeyError:
        return None
    if setpriv is None:
        return None
    prefix = [setpriv, f"--reuid={nobody.pw_uid}", f"--regid={nobody.pw_gid}", "--clear-groups"]
    probe = subprocess.run([*prefix, sys.executable, "-c", "import spcp"], env=ENV,
                           capture_output=True)
    return prefix if probe.returncode == 0 else None


@pytest.fixture
def user_world(world):
    """(a copy of the world owned by the unprivileged user in a folder it can reach, the argv
    prefix that runs as that user); skipped where no unprivileged user can be had."""
    prefix = _as_user()
    if prefix is None:
        pytest.skip("no unprivileged user to run as (needs setpriv and 'nobody' as root)")
    import tempfile

    top = Path(tempfile.mkdtemp(prefix="spcp-user-", dir="/tmp"))
    os.chmod(top, 0o755)
    w = top / "w"
    shutil.copytree(world, w, symlinks=True)
    if prefix:
        import pwd

        nobody = pwd.getpwnam("nobody")
        for dirpath, dirnames, filenames in os.walk(top):
            for name in [dirpath, *(os.path.join(dirpath, n) for n in dirnames + filenames)]:
                os.lchown(name, nobody.pw_uid, nobody.pw_gid)
    try:
        yield w, prefix
    finally:
        shutil.rmtree(top, ignore_errors=True)


def spcp_as(prefix: list[str], *argv, umask: int | None = None) -> subprocess.CompletedProcess:
    cmd = [*prefix, sys.executable, "-m", "spcp.cli", *map(str, argv)]
    pre = (lambda: os.umask(umask)) if umask is not None else None
    return subprocess.run(cmd, capture_output=True, text=True, env=ENV, timeout=240,
                          preexec_fn=pre)


def test_unreadable_file_as_a_normal_user(user_world):
    w, prefix = user_world
    (w / "cap" / "capture.json").chmod(0)
    before = snapshot(w)
    proc = spcp_as(prefix, "simulate", w / "cap", "--out", w / "t.npy")
    _one_line_exit_2(proc, "simulate", w / "cap" / "capture.json")
    assert "permission" in proc.stderr.lower()
    assert snapshot(w) == before


@pytest.mark.parametrize("what", ["simulate", "train"])
def test_unwritable_folder_as_a_normal_user(user_world, what):
    """An output folder the user may not write: exit 2 naming the output, nothing left (as
    root the same command succeeds: root writes whatever the mode)."""
    w, prefix = user_world
    ro = w / "ro"
    ro.mkdir()
    if prefix:
        os.lchown(ro, *(lambda p: (p.pw_uid, p.pw_gid))(__import__("pwd").getpwnam("nobody")))
    ro.chmod(0o555)
    out = ro / ("t.npy" if what == "simulate" else "model")
    argv = (["simulate", w / "cap", "--out", out] if what == "simulate" else
            ["train", w / "ds.parquet", "--model", "lr", "--out", out])
    before = snapshot(w)
    proc = spcp_as(prefix, *argv)
    _one_line_exit_2(proc, what, out)
    assert "permission denied" in proc.stderr.lower()
    assert snapshot(w) == before and list(ro.iterdir()) == []


def test_unreadable_file_in_an_earlier_run_as_a_normal_user(user_world):
    """A file of an earlier model folder the user cannot read: not known to be the run's,
    so the folder is not replaced (root reads it, finds it unchanged and replaces it)."""
    w, prefix = user_world
    (w / "model" / "model.json").chmod(0)
    before = snapshot(w)
    proc = spcp_as(prefix, "train", w / "ds.parquet", "--model", "lr", "--out", w / "model")
    _one_line_exit_2(proc, "train", w / "model")
    assert "cannot read model.json" in proc.stderr
    assert snapshot(w) == before


@pytest.mark.parametrize("mask", [0o022, 0o077])
def test_capture_folders_honour_the_umask(user_world, mask):
    """Capture folders get the umask's permissions, as root and as a normal user (issue 24:
    they were 0700 whatever the umask)."""
    w, prefix = user_world
    for who, pre in (("root", []), ("user", prefix)) if prefix else (("self", []),):
        out = w / f"b-{who}"
        proc = spcp_as(pre, "booth", "A", "--out", out, "--only", "1-2", "--points", "50",
                       umask=mask)
        assert proc.returncode == 0, proc.stderr
        assert stat.S_IMODE((out / "1-2").stat().st_mode) == 0o777 & ~mask, who
        assert stat.S_IMODE((out / "1-2" / "post.ply").stat().st_mode) == 0o666 & ~mask, who


# --------------------------------------------------------------------------- what is accepted
def test_bom_is_accepted_in_capture_json_and_trajectory(world, tmp_path):
    src = tmp_path / "w"
    shutil.copytree(world, src)
    for name in ("capture.json", "trajectory.csv"):
        p = src / "cap" / name
        p.write_bytes(b"\xef\xbb\xbf" + p.read_bytes())
    proc = spcp("simulate", src / "cap", "--out", tmp_path / "t.npy")
    assert proc.returncode == 0, proc.stderr
    assert np.isfinite(np.load(tmp_path / "t.npy")).all()


def test_outputs_honour_the_umask(world, tmp_path):
    proc = subprocess.run(f"umask 022 && {sys.executable} -m spcp.cli simulate "
                          f"{world / 'cap'} --out {tmp_path / 't.npy'}", shell=True,
                          capture_output=True, text=True, env=ENV, timeout=240)
    assert proc.returncode == 0, proc.stderr
    assert stat.S_IMODE((tmp_path / "t.npy").stat().st_mode) == 0o644


def _wait_for_library(pid: int, name: str, timeout_s: float = 60.0) -> bool:
    """Wait until process ``pid`` has mapped a shared library whose path holds ``name``."""
    t0 = time.perf_counter()
    while time.perf_counter() - t0 < timeout_s:
        try:
            if name in Path(f"/proc/{pid}/maps").read_text():
                return True
        except OSError:
            return False
        time.sleep(0.005)
    return False


@pytest.mark.parametrize("moment", ["importing numpy", "importing open3d", "working"])
def test_ctrl_c_at_any_moment(world, tmp_path, moment):
    """SIGINT during the imports or during the work: exit 130, one line, nothing written."""
    if not Path("/proc/self/maps").exists():
        pytest.skip("needs /proc to time the interrupt")
    out = tmp_path / "d.parquet"
    before = snapshot(world)
    proc = subprocess.Popen([sys.executable, "-m", "spcp.cli", "ingest", str(world / "cap"),
                             "--calibrate", "--out", str(out)], env=ENV,
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    lib = {"importing numpy": "numpy", "importing open3d": "open3d",
           "working": "_ckdtree"}[moment]
    found = _wait_for_library(proc.pid, lib)
    if moment == "working":
        time.sleep(0.5)
    proc.send_signal(signal.SIGINT)
    stdout, stderr = proc.communicate(timeout=120)
    if proc.returncode == 0 or not found:
        pytest.skip(f"the run finished before the interrupt ({moment})")
    assert proc.returncode == 130, stderr
    assert len(stderr.splitlines()) == 1 and "interrupted" in stderr, stderr
    assert "Traceback" not in stderr
    assert list(tmp_path.iterdir()) == [] and snapshot(world) == before


# --------------------------------------------------------------------------- whole folders
def test_a_run_folder_holds_one_run(tmp_path):
    """replace_folder: stale files of an earlier run do not survive; a failure keeps it."""
    from spcp._plumbing.fileio import replace_folder
    from spcp._plumbing.validate import output_folder, run_kind

    out = tmp_path / "run"
    with replace_folder(out, marker="optimize") as d:
        (d / "best_trajectory.csv").write_text("one")
        (d / "best_trajectory_pass2.csv").write_text("two")
    assert run_kind(out) == "optimize" and output_folder(out, "optimize") == out
    with pytest.raises(RuntimeError):
        with replace_folder(out, marker="optimize") as d:
            (d / "best_trajectory.csv").write_text("half")
            raise RuntimeError("midway")
    assert sorted(p.name for p in out.iterdir()) == [".spcp-run", "best_trajectory.csv",
                                                     "best_trajectory_pass2.csv"]
    assert sorted(p.name for p in tmp_path.iterdir()) == ["run"]  # no staging left
    with replace_folder(out, marker="optimize") as d:
        (d / "best_trajectory.csv").write_text("new")
    assert sorted(p.name for p in out.iterdir()) == [".spcp-run", "best_trajectory.csv"]
    with pytest.raises(Exception, match="not written by spcp train"):
        output_folder(out, "train")


def test_replacing_a_model_folder_is_atomic(world, tmp_path, monkeypatch):
    """A failure between writing the weights and model.json keeps the previous model whole."""
    import spcp.models.base as base
    from spcp.models.registry import load_model

    folder = tmp_path / "model"
    shutil.copytree(world / "model", folder)
    before = snapshot(folder)
    model = load_model(folder)
    model.normalization = type(model.normalization)(0.0, 123.0)  # a different model

    def fail(*a, **k):
        raise OSError(28, "No space left on device")
    monkeypatch.setattr(base, "write_text", fail)
    with pytest.raises(Exception, match="no space left"):
        model.save(folder)
    assert snapshot(folder) == before
    assert sorted(p.name for p in tmp_path.iterdir()) == ["model"]
    load_model(folder)
    monkeypatch.undo()
    model.save(folder)
    assert load_model(folder).normalization.thickness_max_um == 123.0


def test_a_model_folder_is_swapped_in_complete(world, tmp_path):
    """gun.json is written into the new model folder before it replaces the old one: a
    failure while writing it keeps the previous model whole (issue 24: the folder was swapped
    in first, and a failure left a model predict refuses, the old one gone)."""
    from spcp.models.registry import load_model

    folder = tmp_path / "model"
    shutil.copytree(world / "model", folder)
    before = snapshot(folder)
    model = load_model(folder)

    def fail(staging):
        (staging / "gun.json").write_text("{")   # half written, then the disk fills
        raise OSError(28, "No space left on device")
    with pytest.raises(Exception, match="no space left"):
        model.save(folder, also=fail, required=("gun.json",))
    assert snapshot(folder) == before
    assert sorted(p.name for p in tmp_path.iterdir()) == ["model"]
    with pytest.raises(Exception, match="gun.json not written"):
        model.save(folder, also=lambda staging: None, required=("gun.json",))
    assert snapshot(folder) == before


def test_written_files_are_read_back(tmp_path):
    """check_written: a file cut short or empty is refused for every format the project
    writes; the whole file passes."""
    from spcp._plumbing.errors import InputError
    from spcp._plumbing.fileio import atomic_path, write_bytes, write_text
    from spcp._plumbing.written import check_written
    import matplotlib.pyplot as plt
    from safetensors.numpy import save_file

    from spcp.booth.generate import npz_bytes

    whole = {}
    save_cloud(tmp_path / "c.ply", Cloud(plate(), np.full((100, 3), 0.5)))
    whole["c.ply"] = (tmp_path / "c.ply").read_bytes()
    save_file({"w": np.ones((4, 4), np.float32)}, str(tmp_path / "w.safetensors"))
    whole["w.safetensors"] = (tmp_path / "w.safetensors").read_bytes()
    np.save(tmp_path / "t.npy", np.arange(50.0))
    whole["t.npy"] = (tmp_path / "t.npy").read_bytes()
    whole["t.npz"] = npz_bytes({"a": np.arange(1000.0)})
    import pandas as pd

    pd.DataFrame({"a": np.arange(10)}).to_parquet(tmp_path / "d.parquet")
    whole["d.parquet"] = (tmp_path / "d.parquet").read_bytes()
    fig = plt.figure()
    for suffix in ("png", "svg"):
        fig.savefig(tmp_path / f"f.{suffix}", format=suffix)
        whole[f"f.{suffix}"] = (tmp_path / f"f.{suffix}").read_bytes()
    plt.close(fig)
    whole["s.json"] = b'{"a": [1, 2, 3]}\n'
    whole["p.csv"] = b"f1,f2\n0.1,2.5\n0.2,3.75\n"
    for name, data in whole.items():
        p = tmp_path / ("whole-" + name)
        p.write_bytes(data)
        check_written(p)
        for cut in (0, len(data) // 2, len(data) - 8):
            bad = tmp_path / f"cut{cut}-{name}"
            bad.write_bytes(data[:cut])
            with pytest.raises(InputError, match="cannot write"):
                check_written(bad, name="target." + name.rsplit(".", 1)[1])
    with pytest.raises(InputError, match="3 were written"):
        check_written(tmp_path / "whole-c.ply", count=3)
    # through atomic_path: the target keeps its old bytes, no temporary file is left
    write_text(tmp_path / "keep.json", "{}\n")
    with pytest.raises(InputError, match="keep.json: cannot write"):
        with atomic_path(tmp_path / "keep.json") as tmp:
            tmp.write_text('{"half": ')
    assert (tmp_path / "keep.json").read_text() == "{}\n"
    assert not [p for p in tmp_path.iterdir() if ".part" in p.name]
    write_bytes(tmp_path / "ok.csv", b"a\n")


def test_foreign_entries_are_named(tmp_path):
    """foreign_entry names what is in the way, for each way a folder can be not wholly ours."""
    from spcp._plumbing.fileio import replace_folder
    from spcp._plumbing.runs import foreign_entry

    out = tmp_path / "run"
    with replace_folder(out, marker="optimize") as d:
        (d / "pareto.csv").write_text("f1,f2\n")
        (d / "sub").mkdir()
        (d / "sub" / "x.csv").write_text("1\n")
    assert foreign_entry(out, "optimize") is None
    assert "not written by spcp train" in foreign_entry(out, "train")
    (out / "sub" / "y.txt").write_text("mine")
    assert "holds sub/y.txt" in foreign_entry(out, "optimize")
    (out / "sub" / "y.txt").unlink()
    (out / "pareto.csv").write_text("f1,f2\n0,0\n")
    assert "changed since" in foreign_entry(out, "optimize")
    legacy = tmp_path / "old"
    legacy.mkdir()
    (legacy / "pareto.csv").write_text("x")
    (legacy / "best_trajectory_pass3.csv").write_text("x")
    assert foreign_entry(legacy, "optimize", recognise=("pareto.csv",),
                         legacy=("pareto.csv", "best_trajectory_pass*.csv")) is None
    (legacy / ".spcp-run").write_text("optimize\n")   # an older marker: names only
    assert foreign_entry(legacy, "optimize", legacy=("pareto.csv",)) is not None
    nested = legacy / "a" / "b"
    nested.mkdir(parents=True)
    (nested / "capture.json").write_text("{}")
    assert "capture folder a/b" in foreign_entry(legacy, "optimize", legacy=("*",))


# --------------------------------------------------------------------------- one writer per output
def _lock_case(world: Path, tmp_path: Path, what: str):
    src = tmp_path / "w"
    shutil.copytree(world, src, symlinks=True)
    out = {"simulate": src / "t.npy", "train": src / "model", "optimize": src / "run",
           "booth": src / "booth", "ingest": src / "d.parquet"}[what]
    argv = {"simulate": sim(src, "t.npy"), "train": train(src, out="model"),
            "optimize": opt(src), "booth": boo(src, out="booth"),
            "ingest": ["ingest", src / "cap", "--out", out, "--calibrate", "none"]}[what]
    return src, out, argv


@pytest.mark.slow
@pytest.mark.parametrize("what", ["simulate", "ingest", "train", "optimize", "booth"])
def test_a_second_writer_is_refused(world, tmp_path, what):
    """While one command writes an output (its lock held), another one aimed at it gets one
    line and exit 2, and changes nothing (issue 24: two runs on one --out both said "wrote",
    two booth runs into one folder lost an index row)."""
    from spcp._plumbing.locks import output_lock

    src, out, argv = _lock_case(world, tmp_path, what)
    before = snapshot(src)
    with output_lock(out):
        proc = spcp(*argv)
    _one_line_exit_2(proc, what, out)
    assert "another spcp command is writing it" in proc.stderr
    assert f"process {os.getpid()}" in proc.stderr
    assert snapshot(src) == before
    assert not any(p.name.endswith(".lock") for p in out.parent.iterdir())  # released


@pytest.mark.slow
def test_two_booth_runs_into_one_folder(world, tmp_path):
    """Started together: one writes, the other is refused or comes after it; index.csv lists
    exactly the capture folders there, none lost."""
    out = tmp_path / "b"
    argv = [[sys.executable, "-m", "spcp.cli", "booth", "A", "--out", str(out), "--only", only,
             "--points", "50"] for only in ("1-1", "1-2")]
    procs = [subprocess.Popen(a, env=ENV, stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                              text=True) for a in argv]
    outs = [p.communicate(timeout=240) for p in procs]
    codes = [p.returncode for p in procs]
    assert sorted(codes) in ([0, 0], [0, 2]), (codes, outs)
    for code, (_, err) in zip(codes, outs):
        if code == 2:
            assert len(err.splitlines()) == 1 and "another spcp command" in err, err
    folders = sorted(p.name for p in out.iterdir() if (p / "capture.json").is_file())
    rows = (out / "index.csv").read_text().splitlines()[1:]
    assert sorted(r.split(",")[0] for r in rows) == folders
    assert sorted(p.name for p in out.iterdir()) == sorted(folders + ["index.csv"])


@pytest.mark.slow
def test_two_trains_on_one_out(world, tmp_path):
    out = tmp_path / "model"
    argv = [sys.executable, "-m", "spcp.cli", "train", str(world / "ds.parquet"), "--model",
            "mlp", "--epochs", "3", "--out", str(out)]
    procs = [subprocess.Popen(argv, env=ENV, stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                              text=True) for _ in range(2)]
    outs = [p.communicate(timeout=240) for p in procs]
    codes = sorted(p.returncode for p in procs)
    assert codes in ([0, 0], [0, 2]), (codes, outs)
    assert sum("wrote" in o for o, _ in outs) == codes.count(0)
    from spcp.models.registry import load_model

    load_model(out)
    assert sorted(p.name for p in tmp_path.iterdir()) == ["model"]


# --------------------------------------------------------------------------- Ctrl-C, installed
@pytest.mark.slow
@pytest.mark.parametrize("moment", ["importing numpy", "working", "working, twice"])
def test_ctrl_c_of_the_installed_script(world, tmp_path, moment):
    """The console script (`.venv/bin/spcp`, not `python -m`): exit 130, one line, nothing
    written (issue 24: it sometimes exited 1)."""
    script = Path(sys.executable).parent / "spcp"
    if not script.is_file() or not Path("/proc/self/maps").exists():
        pytest.skip("needs the installed spcp script and /proc")
    out = tmp_path / "d.parquet"
    before = snapshot(world)
    proc = subprocess.Popen([str(script), "ingest", str(world / "cap"), "--out", str(out)],
                            env=ENV, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    found = _wait_for_library(proc.pid, "numpy" if moment == "importing numpy" else "_ckdtree")
    if moment.startswith("working"):
        time.sleep(0.5)
    proc.send_signal(signal.SIGINT)
    if moment.endswith("twice"):
        time.sleep(0.05)
        proc.send_signal(signal.SIGINT)
    stdout, stderr = proc.communicate(timeout=120)
    if proc.returncode == 0 or not found:
        pytest.skip(f"the run finished before the interrupt ({moment})")
    assert proc.returncode == 130, stderr
    assert len(stderr.splitlines()) == 1 and "interrupted" in stderr, stderr
    assert list(tmp_path.iterdir()) == [] and snapshot(world) == before


# --------------------------------------------------------------------------- the Dask dashboard
@pytest.mark.slow
def test_local_cluster_serves_no_dashboard():
    """dask_client(workers=...) asks for no dashboard: nothing on port 8787, and the
    scheduler's HTTP server (which Dask always starts) serves none of its pages."""
    import urllib.error
    import urllib.request

    from spcp.planning.optimize import dask_client

    with dask_client(None, 1, processes=False) as client:
        server = client.cluster.scheduler.http_server
        bound = [sock.getsockname()[:2] for sock in server._sockets.values()]
        assert bound and all(host == "127.0.0.1" and port != 8787 for host, port in bound), bound
        base = f"http://127.0.0.1:{bound[0][1]}"
        for page in ("/status", "/info/main/workers.html", "/metrics", "/health"):
            with pytest.raises(urllib.error.HTTPError) as e:
                urllib.request.urlopen(base + page, timeout=5)
            assert e.value.code == 404, page
