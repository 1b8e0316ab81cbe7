"""The layers import downward only: the core never imports the booth, the figures or the
experiments, and the models never pull in the dataset's point-cloud stack.

The modules are imported in a fresh interpreter, so what another test imported earlier cannot
hide an upward import. All of the core is imported in one interpreter: the modules loaded then
are the union of what each core module loads, so it holds none of the upper layers exactly
when no core module imports one.
"""
from __future__ import annotations

import json
import subprocess
import sys

#: the core that computes (docs/ARCHITECTURE.md), including each model module
CORE = ("spcp.capture", "spcp.trajectory", "spcp.deposition", "spcp.coverage", "spcp.dataset",
        "spcp.schema", "spcp.models", "spcp.models.base", "spcp.models.features",
        "spcp.models.fit", "spcp.models.layers", "spcp.models.pso", "spcp.models.networks",
        "spcp.models.classical", "spcp.train", "spcp.metrics", "spcp.evaluation",
        "spcp.prediction", "spcp.raster", "spcp.objective", "spcp.optimize", "spcp.stages",
        "spcp.spacing", "spcp.jsonable")
UPPER = ("spcp.booth", "spcp.figures", "spcp.experiments", "spcp.reproduce", "spcp.commands",
         "widgets")


def _loaded_after_import(*modules: str) -> list[str]:
    code = (f"import sys, json; import {', '.join(modules)}; "
            "print(json.dumps(sorted(sys.modules)))")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                         check=True)
    return json.loads(out.stdout.strip().splitlines()[-1])


def _upward(loaded: list[str], packages: tuple[str, ...]) -> list[str]:
    return [m for m in loaded if any(m == p or m.startswith(p + ".") for p in packages)]


def test_the_core_imports_nothing_above_it():
    assert _upward(_loaded_after_import(*CORE), UPPER) == []


def test_models_do_not_import_the_dataset_stack():
    loaded = _loaded_after_import("spcp.models")
    assert _upward(loaded, ("open3d", "spcp.dataset", "spcp.coverage", "spcp.capture")) == []


def test_the_check_sees_an_upward_import():
    # a figures module is above the core: the check must notice it
    assert "spcp.figures" in _upward(_loaded_after_import("spcp.figures.tables"), UPPER)


def test_figures_only_draw():
    figures = ("spcp.figures.booth", "spcp.figures.cross_section", "spcp.figures.ingestion",
               "spcp.figures.lure", "spcp.figures.optimization",
               "spcp.figures.predicted_vs_actual", "spcp.figures.render", "spcp.figures.tables")
    loaded = _loaded_after_import(*figures)
    assert _upward(loaded, ("spcp.experiments", "spcp.reproduce", "spcp.commands",
                            "widgets")) == []
