"""The settings of the paper's experiments on the booth, in one place: how the group datasets
calibrate their simulation, the groups, and the model comparison's training budget (full or
quick mode). The data stages (:mod:`spcp.experiments.data`) and the model comparison
(:mod:`spcp.experiments.comparison`) both read them.
"""
from __future__ import annotations

from spcp.experiments.stages import Sizes

#: How the group datasets (and the model comparison's) calibrate the simulation before their
#: rows are taken (``spcp.ingest.dataset.build_dataset(calibrate=...)``): "coverage" (Sec. 2.3 step
#: b,
#: aim shift and R) or "profile" (``spcp.ingest.profile``: aim, flow, elliptical footprint, beta).
GROUP_CALIBRATION = "profile"

GROUPS = ("A", "B", "lure")

#: training rows a `model*` stage's SPCP-ANN sees in all (epochs x rows), at most
MODEL_ROWS = 2_000_000


def comparison_settings(quick: bool = False, epochs: int | None = None) -> dict[str, dict]:
    """Hyperparameter overrides per model kind for the comparison (full or quick).

    Full mode trains the networks 40 epochs (Fig. 13 runs past the paper's epoch 30) and gives
    PSO 8 particles x 6 generations of 4-epoch runs on 20k rows; quick mode is a smoke run.
    The scikit-learn kinds keep the Table 5 settings in both modes; the Kubelka-Munk kind
    (``km``, not the paper's) its own defaults in full mode.
    """
    n = epochs if epochs is not None else (4 if quick else 40)
    pso = ({"pso_pop": 4, "pso_generations": 2, "pso_epochs": 1, "pso_max_train": 4000}
           if quick else {"pso_pop": 8, "pso_generations": 6, "pso_epochs": 4,
                          "pso_max_train": 20000})
    return {"spcp-ann": {"epochs": n}, "mlp": {"epochs": n}, "mlp-pso": {"epochs": n, **pso},
            "lr": {}, "adaboost": {}, "rf": {}, "svr": {},
            # the Kubelka-Munk kind keeps its own epochs (and rate) in full mode
            "km": {} if not quick and epochs is None else {"epochs": n}}


def network_epochs(sizes: Sizes) -> int:
    """SPCP-ANN's epochs in the comparison at these sizes."""
    return int(comparison_settings(sizes.quick, sizes.epochs)["spcp-ann"]["epochs"])
