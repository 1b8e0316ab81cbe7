"""`spcp --help` and building a command's parser import none of the heavy libraries.

Each subcommand imports what it uses inside ``run``; cli.py imports only the module of the
command named on the line. Checked in a fresh interpreter (sys.modules), not by timing.
"""
from __future__ import annotations

import json
import subprocess
import sys

import pytest

HEAVY = ("torch", "open3d", "matplotlib", "dask", "pandas", "colour", "scipy", "sklearn",
         "pymoo", "meshcat", "ipywidgets")

PROBE = """
import json, runpy, sys
sys.argv = ["spcp"] + json.loads(sys.argv[1])
try:
    runpy.run_module("spcp.cli", run_name="__main__")
except SystemExit:
    pass
print(json.dumps(sorted(m for m in sys.modules if m.split(".")[0] in json.loads(sys.argv[-1]))),
      file=sys.stderr)
"""


def _heavy_modules_after(argv: list[str]) -> list[str]:
    r = subprocess.run([sys.executable, "-c", PROBE.replace("json.loads(sys.argv[-1])",
                                                             repr(list(HEAVY))),
                        json.dumps(argv)], capture_output=True, text=True, timeout=120)
    assert "usage: spcp" in r.stdout, r.stdout + r.stderr
    return json.loads(r.stderr.strip().splitlines()[-1])


def test_help_imports_no_heavy_library() -> None:
    assert _heavy_modules_after(["--help"]) == []


@pytest.mark.parametrize("command", ["simulate", "ingest", "booth", "train", "evaluate",
                                     "predict", "tables", "reproduce", "optimize"])
def test_command_help_imports_no_heavy_library(command: str) -> None:
    assert _heavy_modules_after([command, "--help"]) == []


def test_booth_parser_constants_match_the_booth() -> None:
    from spcp.booth.generate import DEFAULT_POINTS
    from spcp.booth.protocols import GROUPS
    from spcp.commands import booth, train
    from spcp.models.protocol import MODEL_KINDS

    assert booth.GROUPS == tuple(GROUPS) and booth.DEFAULT_POINTS == DEFAULT_POINTS
    assert set(train.KINDS) == set(MODEL_KINDS)


def test_every_command_still_builds_its_parser() -> None:
    from spcp import cli

    parser, mods = cli.build_parser()
    assert set(mods) == set(cli.COMMANDS)
    args = parser.parse_args(["booth", "A", "--out", "x"])
    assert args.group == "A"


LAZY_PROBE = """
import sys
from spcp._plumbing.lazy_open3d import import_open3d
o3d = import_open3d()
before = sorted(m for m in sys.modules if m.split(".")[0] in ("dash", "plotly"))
import numpy as np
pc = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(np.random.default_rng(0).random((50, 3))))
pc.estimate_normals(o3d.geometry.KDTreeSearchParamHybrid(radius=0.5, max_nn=10))
assert np.asarray(pc.normals).shape == (50, 3)
assert callable(o3d.t.io.read_point_cloud)
during = sorted(m for m in sys.modules if m.split(".")[0] in ("dash", "plotly"))
assert callable(o3d.visualization.draw_plotly)   # the real module, loaded on first use
import open3d.visualization as vis
from open3d.visualization import draw_plotly
assert vis.draw_plotly is draw_plotly is o3d.visualization.draw_plotly
assert callable(vis.draw_geometries) and vis.gui is not None
after = sorted(m for m in sys.modules if m.split(".")[0] == "dash")
print(before, during, bool(after))
"""


def test_open3d_imports_without_its_dash_viewer_until_asked() -> None:
    """spcp._plumbing.lazy_open3d defers open3d.visualization (plotly/dash); reading it still works."""
    r = subprocess.run([sys.executable, "-c", LAZY_PROBE], capture_output=True, text=True,
                       timeout=120)
    assert r.returncode == 0, r.stderr
    assert r.stdout.strip().splitlines()[-1] == "[] [] True"
