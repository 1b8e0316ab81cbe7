"""The paper's data: booth captures of groups A, B and the lure, their datasets, and SPCP-ANN
trained on them. Each is a stage body of the ``spcp reproduce`` chain (:mod:`spcp.experiments.stages`)."""
from __future__ import annotations

from pathlib import Path
from typing import Callable

import numpy as np

from spcp.booth import write_group
from spcp.experiments.settings import GROUP_CALIBRATION, GROUPS, MODEL_ROWS, network_epochs
from spcp.experiments.stages import Context
from spcp.ingest.capture import load_capture
from spcp.ingest.dataset import build_dataset, read_dataset, write_dataset
from spcp.ingest.palette import load_palette
from spcp.ingest.record import DatasetRecord
from spcp.ingest.rig import check_captures
from spcp.models.evaluation import evaluate_model
from spcp.models.train import train_model


def capture_dirs(ctx: Context, group: str) -> list[Path]:
    """The capture folders the ``booth`` stage wrote for ``group``."""
    return [ctx.out / "captures" / group / c for c in ctx.infos["booth"]["captures"][group]]


def _ids(only: tuple[str, ...] | None) -> list[str] | None:
    return None if only is None else list(only)


def booth_stage(ctx: Context) -> dict:
    """The ``booth`` stage: every group's captures under ``captures/<group>/``."""
    root = ctx.fresh("captures")
    captures = {}
    for g in GROUPS:
        dirs = write_group(g, root / g, seed=ctx.seed, points=ctx.sizes.points.get(g),
                           only=_ids(ctx.sizes.only.get(g)))
        captures[g] = [Path(d).name for d in dirs]
    return {"captures": captures}


def datasets_stage(ctx: Context) -> dict:
    """The ``datasets`` stage: one dataset per group and one over every capture."""
    root = ctx.fresh("datasets")
    palette = load_palette()
    # registered and exposure-checked first, as spcp ingest does (spcp.ingest.rig); the
    # booth's own captures come back unchanged
    caps = {g: check_captures([load_capture(d, palette) for d in capture_dirs(ctx, g)])
            for g in GROUPS}
    info = {}
    # One dataset per group (Sec. 2.4; the lure's trains Figs. 14-15's model), and one over
    # everything for the optimization's model (Figs. 16-18): its second case sprays blue, which
    # the lure protocol never does, and the paper aims at one model for the whole line
    # (Sec. 3.2).
    for name, group_caps in [*caps.items(), ("all", [c for g in GROUPS for c in caps[g]])]:
        # The group datasets calibrate (Sec. 2.3 step b: the simulated coverage fitted to the
        # changed region). The optimization simulates with the nominal gun, so its model's
        # dataset does not.
        calibrate = name != "all"
        # Group B as the paper built it (Fig. 7 g): the crossed sprays' points over the
        # gradient only. The optimization's model keeps every painted point of every capture.
        df, norm = build_dataset(group_caps, seed=ctx.seed,
                                 calibrate=GROUP_CALIBRATION if calibrate else "none",
                                 palette=palette, overlap_only=calibrate)
        write_dataset(root / f"{name}.parquet", df, norm, palette)
        info[name] = {"rows": int(len(df)), "captures": len(group_caps),
                      "thickness_max_um": norm.thickness_max_um}
        if calibrate:
            info[name]["calibration_iou_min"] = float(min(
                c["iou_after"] for c in DatasetRecord.of(df.attrs["spcp"]).calibrations()))
    return info


def spcp_ann_stage(dataset: str, rel: str) -> Callable[[Context], dict]:
    """A stage training SPCP-ANN on ``datasets/<dataset>.parquet`` into ``out/<rel>``."""
    def run(ctx: Context) -> dict:

        folder = ctx.fresh(rel)
        df, norm, palette = read_dataset(ctx.out / "datasets" / f"{dataset}.parquet")
        # All captures together are ~3x group A's rows: cap the rows seen rather than the
        # epochs, so that such a stage costs about what one group's SPCP-ANN does.
        n_train = max(1, int((df["split"] == "train").sum()))
        epochs = int(np.clip(round(MODEL_ROWS / n_train), 1, network_epochs(ctx.sizes)))
        model, history = train_model("spcp-ann", df, norm, palette, epochs=epochs,
                                     seed=ctx.seed)
        model.save(folder)
        return {"test": evaluate_model(model, df, "test"), "epochs": len(history["val_rmse"]),
                "seconds": history.get("seconds")}
    return run
