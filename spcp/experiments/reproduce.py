"""``spcp reproduce``: regenerate every table and figure of the paper into one folder.

The work is a chain of stages (booth captures -> datasets -> model comparison -> figures ->
optimization), each writing its own sub-folder of ``out``; this module only orders them. The
stages' bodies are the paper's experiments (:mod:`spcp.experiments`); finished stages are
reused through their stamps (:mod:`spcp.experiments.stages`); ``index.html`` and ``README.md`` list
every table and figure in the paper's order (:mod:`spcp.experiments.index`). See docs/reproduce.md.
"""
from __future__ import annotations

import os
import time
from typing import Callable

from spcp._plumbing.errors import InputError
from spcp.experiments.comparison import comparison_stage, tables_stage
from spcp.experiments.data import booth_stage, datasets_stage, spcp_ann_stage
from spcp.experiments.index import write_index
from spcp.experiments.lure_cases import optimize_stage
from spcp.experiments.new_parts import c_subset, new_parts_stage
from spcp.experiments.paper_figures import FIG12_IDS, fig11_stage, fig12_stage, fig14_15_stage
from spcp.experiments.settings import GROUPS
from spcp.experiments.stages import Sizes, Stage, StageReport, run_stages, select

#: network epochs in --quick
QUICK_EPOCHS = 20

SIZES: dict[str, Sizes] = {
    # The whole protocols at the booth's default sampling, every model at its default size.
    # Group C (the new-part protocols) at half the booth's points per capture.
    "full": Sizes("full", points={"C": 3000}, only={**{g: None for g in GROUPS}, "C": None}),
    # Both heights of Fig. 12's three pairs, two of group B's six experiments, fewer points,
    # the comparison's and the optimization's quick modes; on these few rows the networks
    # can afford QUICK_EPOCHS (the comparison's own quick mode, 4 epochs, leaves them far
    # from converged, which would make Figs. 11-15 show an untrained model).
    "quick": Sizes("quick", points={"A": 1500, "B": 1500, "C": 1500, "lure": 3000},
                   only={"A": ("1-9", "1-10", "1-17", "1-18", "1-19", "1-20"),
                         "B": ("2-1", "2-4"), "C": c_subset(8, 3, 2), "lure": None},
                   epochs=QUICK_EPOCHS, quick=True),
    # Smoke test of the whole chain (tests/test_reproduce.py).
    "tiny": Sizes("tiny", points={"A": 500, "B": 500, "C": 500, "lure": 800},
                  only={"A": FIG12_IDS, "B": ("2-1",), "C": c_subset(2, 1, 1), "lure": None},
                  epochs=2, quick=True,
                  optimize={"pop_size": 8, "n_gen": 2, "n_points": 1200}),
}




def stages() -> list[Stage]:
    """The reproduce chain, in order."""
    return [
        Stage("booth", "booth captures of groups A, B and the lure (Tables 1-2, Fig. 14)",
              ("captures",), (), booth_stage),
        Stage("datasets", "Eq. 7-13 datasets per group and over all captures",
              ("datasets/A.parquet", "datasets/B.parquet", "datasets/lure.parquet",
               "datasets/all.parquet"), ("booth",), datasets_stage),
        Stage("compare-A", "seven models on group A", ("comparison/A/comparison.json",),
              ("booth", "datasets"), comparison_stage("A")),
        Stage("compare-B", "seven models on group B", ("comparison/B/comparison.json",),
              ("booth", "datasets"), comparison_stage("B")),
        Stage("tables", "Tables 3, 4, 6 and Fig. 13", ("tables/table4.md",),
              ("compare-A", "compare-B"), tables_stage),
        Stage("model-lure", "SPCP-ANN on the lure dataset (Figs. 14-15)",
              ("models/lure/model.json",), ("datasets",), spcp_ann_stage("lure", "models/lure")),
        Stage("model", "SPCP-ANN on every capture (the optimization, Figs. 16-18)",
              ("models/spcp-ann/model.json",), ("datasets",),
              spcp_ann_stage("all", "models/spcp-ann")),
        Stage("fig11", "Fig. 11 cross-section", ("figures/fig11/fig11.png",),
              ("booth", "datasets", "compare-A"), fig11_stage),
        Stage("fig12", "Fig. 12 predicted vs actual", ("figures/fig12/fig12.png",),
              ("booth", "datasets", "compare-A"), fig12_stage),
        Stage("fig14-15", "Figs. 14-15 lure bait", ("figures/lure/fig15.png",),
              ("booth", "datasets", "model-lure"), fig14_15_stage),
        Stage("optimize", "Figs. 16-18 trajectory optimization on the lure",
              ("optimize/fig16_pareto.png",), ("model",), optimize_stage),
        Stage("new-parts", "new captures and new base colors (group C): the two protocols",
              ("new_parts/new_captures.md", "new_parts/new_bases.md"), ("booth",),
              new_parts_stage),
    ]


def reproduce(out: str | os.PathLike, *, quick: bool = False, force: bool = False,
              seed: int = 0, sizes: Sizes | str | None = None,
              only: list[str] | tuple[str, ...] | None = None,
              log: Callable[[str], None] | None = None) -> list[StageReport]:
    """Generate the captures, train every model, write every table and figure and the index.

    Args:
        out: output folder (new, empty, or an earlier run to resume).
        quick: the reduced sizes (:data:`SIZES` ``"quick"``) instead of the full ones.
        force: redo every stage.
        seed: seed of every random step (booth, splits, weights, NSGA-II).
        sizes: a :class:`Sizes` or a key of :data:`SIZES`, overriding ``quick``.
        only: run just these stages and what they depend on (the notebooks prepare their
            inputs this way); None: every stage.
        log: called with one line per stage.
    Returns:
        One :class:`StageReport` per stage; ``out/index.html`` and ``out/README.md`` list the
        outputs.
    """
    if sizes is None:
        sizes = SIZES["quick" if quick else "full"]
    elif isinstance(sizes, str):
        if sizes not in SIZES:
            raise InputError("sizes", f"unknown sizes {sizes!r} (use {', '.join(SIZES)})")
        sizes = SIZES[sizes]
    t0 = time.perf_counter()
    reports = run_stages(out, select(stages(), only), sizes=sizes, seed=seed, force=force,
                         log=log)
    write_index(out, reports, sizes=sizes, seed=seed, wall_s=time.perf_counter() - t0)
    return reports


__all__ = ["FIG12_IDS", "SIZES", "Sizes", "Stage", "StageReport", "reproduce",
           "run_stages", "select", "stages"]
