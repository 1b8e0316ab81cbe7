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
    and returns (argv, the file the line must name or None, a phrase the line must hold)."""

    name: str
    cls: str
    make: Callable[[Path], tuple[list, Path | str | None, str]]


def C(name, cls, make):  # noqa: N802 - table shorthand
    return Case(name, cls, make)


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


def _run_case(case: Case, base: Path, world: Path) -> dict:
    d = base / case.name.replace(" ", "_").replace("/", "_").replace(",", "")
    shutil.copytree(world, d, symlinks=True)
    argv, bad, phrase = case.make(d)
    before = snapshot(d)
    t0 = time.perf_counter()
    proc = spcp(*argv)
    return {"proc": proc, "bad": bad, "phrase": phrase, "before": before,
            "after": snapshot(d), "argv": [str(a) for a in argv],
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
    assert len(CASES) >= 60 and len({c.name for c in CASES}) == len(CASES)
    assert {c.cls for c in CASES} >= {"capture-out", "device-out", "cloud", "json", "numbers",
                                      "bounds", "dataset", "model", "palette", "unreadable",
                                      "trajectory"}


@pytest.mark.slow  # about 2.5 s of interpreter start and imports per case
@pytest.mark.parametrize("case", CASES, ids=[c.name for c in CASES])
def test_hostile_input(case: Case, results):
    r = results[case.name]
    proc = r["proc"]
    command = r["argv"][0]
    err = proc.stderr
    context = f"argv {r['argv']}\nstdout {proc.stdout!r}\nstderr {err!r}"
    assert proc.returncode == 2, context
    assert "Traceback" not in err and "\x1b" not in err, context
    lines = err.splitlines()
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


@pytest.mark.parametrize("what", ["simulate", "ingest", "train"])
def test_full_disk_leaves_nothing(world, small_mount, what, tmp_path):
    src = tmp_path / "w"
    shutil.copytree(world, src)
    _fill(small_mount)
    out = {"simulate": small_mount / "sub" / "t.npy", "ingest": small_mount / "d.parquet",
           "train": small_mount / "m" / "model"}[what]
    argv = {"simulate": ["simulate", src / "cap", "--out", out],
            "ingest": ["ingest", src / "cap", "--out", out],
            "train": ["train", src / "ds.parquet", "--model", "lr", "--out", out]}[what]
    before = snapshot(src)
    proc = spcp(*argv)
    _one_line_exit_2(proc, what, out)
    assert "space" in proc.stderr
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


def test_unreadable_file_when_not_root(world, tmp_path):
    if os.geteuid() == 0:
        pytest.skip("root reads files whatever their mode (the folder cases cover it)")
    src = tmp_path / "w"
    shutil.copytree(world, src)
    (src / "cap" / "capture.json").chmod(0)
    proc = spcp("simulate", src / "cap", "--out", tmp_path / "t.npy")
    _one_line_exit_2(proc, "simulate", src / "cap" / "capture.json")
    assert "permission" in proc.stderr.lower()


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
