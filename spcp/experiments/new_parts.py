"""Predicting a new part: a model scored on whole captures it never saw (issue 20).

The paper's per-point split tests single points whose neighbours on the same capture are
training rows. A user calibrates on a few plates and then predicts another capture, with
another spraying's flow and aim errors and often another base color. Two protocols measure
that, both through the path of ``spcp predict``
(:func:`spcp.planning.capture_prediction.predict_capture`: the model folder's pooled gun, no
per-capture fit), on the post cloud's points:

- **new captures**: whole captures held out of training, on base colors training had;
- **new base colors**: every capture of some base colors held out.

:func:`score_captures` scores a model on such captures. On booth captures the score is on the
truly painted points against the clean painted color (``truth.npz``: scoring only), beside
the *physics floor* (:func:`spcp.booth.floor.floor_colors`: the booth's own physics driven by
the nominal spraying, the best any predictor can do without knowing this spraying's errors),
and their ratio. Where this spraying's errors move the color little (the floor within
:data:`CORE_TOL` of the truth: mostly away from the spot's rim) the same scores are kept as
the *core* ones, which show the color model's own error. A capture without booth truth is scored against its captured post colors on
the points the model paints or whose color changed beyond sensor noise.
"""
from __future__ import annotations

import json
import os
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Sequence

import numpy as np

from spcp._plumbing.fileio import write_text
from spcp._plumbing.jsonable import jsonable
from spcp._plumbing.progress import pbar
from spcp.booth import write_group
from spcp.booth.floor import capture_truth, floor_colors
from spcp.booth.protocols import c_split
from spcp.experiments.data import capture_dirs
from spcp.experiments.settings import comparison_settings
from spcp.experiments.spread import summarize
from spcp.figures.tables import new_parts_table, to_markdown, write_table
from spcp.ingest.capture import load_capture
from spcp.ingest.coverage import change_threshold, color_change, pre_noise_change
from spcp.ingest.dataset import build_dataset, read_dataset, split_labels, write_dataset
from spcp.ingest.palette import load_palette
from spcp.models.gun import write_model_gun
from spcp.models.protocol import ColorModel
from spcp.models.registry import load_model
from spcp.models.train import train_model
from spcp.planning.capture_prediction import predict_capture

#: the core points of a booth capture: where the physics floor is within this of the truth
#: (RGB distance, [0, 1] units), so the spraying's random errors matter little there
CORE_TOL = 0.02


@dataclass(frozen=True)
class CaptureScore:
    """One capture's score.

    Attributes:
        capture: its id; base: its base text; paint: its paint.
        n: points scored (truly painted, or painted / changed without truth).
        rmse: the model's Eq. 24 RMSE on them.
        floor_rmse: the physics floor's RMSE on them (None without booth truth).
        ratio: rmse / floor_rmse (None without booth truth).
        truth: whether the score is against booth truth.
        core_n, core_rmse, core_floor_rmse: the same on the core points (:data:`CORE_TOL`;
            None without booth truth).
    """

    capture: str
    base: str
    paint: str
    n: int
    rmse: float
    floor_rmse: float | None
    ratio: float | None
    truth: bool
    core_n: int | None = None
    core_rmse: float | None = None
    core_floor_rmse: float | None = None


def _rmse(a: np.ndarray, b: np.ndarray) -> float:
    return float(np.sqrt(np.mean(np.sum((a - b) ** 2, axis=1)))) if len(a) else float("nan")


def score_capture(model_dir: str | os.PathLike, capture_dir: str | os.PathLike, *,
                  model: ColorModel | None = None, gun: str | None = None) -> CaptureScore:
    """Score a model's prediction of one capture (see the module text)."""

    model = load_model(model_dir) if model is None else model
    cap = load_capture(capture_dir, model.palette)
    pred = predict_capture(model_dir, cap, model=model, gun=gun, cloud="post")
    has_truth = (Path(capture_dir) / "truth.npz").is_file()
    if has_truth:
        truth = capture_truth(capture_dir)
        m = truth.painted
        floor = floor_colors(capture_dir, truth)
        rmse = _rmse(pred.colors[m], truth.painted_rgb[m])
        f = _rmse(floor[m], truth.painted_rgb[m])
        core = m & (np.linalg.norm(floor - truth.painted_rgb, axis=1) <= CORE_TOL)
        return CaptureScore(cap.meta.id, cap.meta.base, cap.meta.paint, int(m.sum()), rmse, f,
                            rmse / f if f > 0 else None, True, int(core.sum()),
                            _rmse(pred.colors[core], truth.painted_rgb[core]),
                            _rmse(floor[core], truth.painted_rgb[core]))
    change = color_change(cap.pre, cap.post)
    noise = pre_noise_change(cap.pre)
    m = (pred.thickness_um > 0) | (change > change_threshold(noise, np.ones(len(noise), bool)))
    return CaptureScore(cap.meta.id, cap.meta.base, cap.meta.paint, int(m.sum()),
                        _rmse(pred.colors[m], cap.post.colors[m]), None, None, False)


def pooled(scores: list[CaptureScore]) -> dict:
    """Eq. 24 over every scored point of several captures: ``{"n", "rmse", "floor_rmse",
    "ratio", "captures", "core_n", "core_rmse", "core_floor_rmse"}`` (the floor, ratio and
    core None unless every capture has truth)."""
    n = sum(s.n for s in scores)
    sse = sum(s.n * s.rmse ** 2 for s in scores)
    out: dict = {"captures": len(scores), "n": int(n),
                 "rmse": float(np.sqrt(sse / n)) if n else float("nan"),
                 "floor_rmse": None, "ratio": None, "core_n": None, "core_rmse": None,
                 "core_floor_rmse": None}
    if scores and all(s.truth for s in scores):
        fsse = sum(s.n * (s.floor_rmse or 0.0) ** 2 for s in scores)
        out["floor_rmse"] = float(np.sqrt(fsse / n)) if n else float("nan")
        out["ratio"] = out["rmse"] / out["floor_rmse"] if out["floor_rmse"] else None
        cn = sum(s.core_n or 0 for s in scores)
        if cn:
            out["core_n"] = int(cn)
            out["core_rmse"] = float(np.sqrt(sum((s.core_n or 0) * (s.core_rmse or 0.0) ** 2
                                                 for s in scores if s.core_n) / cn))
            out["core_floor_rmse"] = float(np.sqrt(sum(
                (s.core_n or 0) * (s.core_floor_rmse or 0.0) ** 2 for s in scores if s.core_n)
                / cn))
    return out


def score_captures(model_dir: str | os.PathLike, capture_dirs: Sequence[str | os.PathLike], *,
                   model: ColorModel | None = None, gun: str | None = None) -> dict:
    """Score a model on whole captures: per capture and pooled (:func:`pooled`).

    Returns:
        ``{"model", "per_capture": [CaptureScore as dict, ...], **pooled}``.
    """

    model = load_model(model_dir) if model is None else model
    scores = [score_capture(model_dir, d, model=model, gun=gun)
              for d in pbar(capture_dirs, desc="captures", leave=False)]
    return {"model": model.name, "per_capture": [asdict(s) for s in scores], **pooled(scores)}


# --------------------------------------------------------------------------- the protocols
#: the held-out parts of group C each protocol scores (:func:`spcp.booth.protocols.c_split`),
#: per stage of the design: ``validation`` while a design is chosen, ``test`` once
PROTOCOLS = ("new captures", "new bases")
_ROLES: dict[str, dict] = {"validation": {"train": ("train",), "new captures": "validation-captures",
                         "new bases": "validation-bases",
                         "bases-train": "validation-bases-train"},
          "test": {"train": ("train", "validation-captures", "validation-bases",
                             "validation-bases-train"),
                   "new captures": "test-captures", "new bases": "test-bases",
                   "bases-train": "test-bases-train"}}
#: the kinds the protocols compare by default: the paper's SPCP-ANN and the Kubelka-Munk kind
PROTOCOL_KINDS = ("spcp-ann", "km")


def protocol_captures(stage: str, c_dirs: dict[str, Path]) -> dict[str, list[Path]]:
    """Group C's capture folders of each part of a protocol stage.

    Args:
        stage: ``"validation"`` or ``"test"``.
        c_dirs: capture id -> folder of the group C captures written (a subset is fine).
    Returns:
        ``{"train", "new captures", "new bases", "bases-train"}`` -> folders (those written).
    """

    roles = _ROLES[stage]
    out = {"train": [c_dirs[i] for r in roles["train"] for i in c_split(r) if i in c_dirs]}
    for part in ("new captures", "new bases", "bases-train"):
        out[part] = [c_dirs[i] for i in c_split(str(roles[part])) if i in c_dirs]
    return out


def run_new_parts(out_dir: str | os.PathLike, a_dirs: list[Path], c_dirs: dict[str, Path], *,
                  stage: str = "test", kinds: tuple[str, ...] = PROTOCOL_KINDS,
                  seeds: tuple[int, ...] = (0, 1, 2), settings: dict[str, dict] | None = None,
                  calibrate: str = "profile") -> dict:
    """The new-capture and new-base protocols, end to end.

    Two datasets are built (spray profile calibrated, as the group datasets): ``train``
    from group A and the training part of group C, and ``bases`` from the same plus one
    capture of each held-out base (never one that is scored). Each kind is trained on each
    on every seed (seed i > 0 draws its own split, as the comparison's runs), saved with its
    ``gun.json``, and scored (:func:`score_captures`) on the held-out captures of seen bases
    (``new captures``) and on those of the held-out bases (``new bases``; also by the models
    of ``bases``, the comparison "trained on those bases").

    Args:
        out_dir: folder for ``datasets/``, ``models/<dataset>/<kind>/seed<s>/`` and
            ``new_parts.json``; a dataset already in ``datasets/`` is read, not rebuilt (a
            long measurement resumed; :mod:`spcp.experiments.stages` clears the folder).
        a_dirs: group A capture folders; c_dirs: group C capture id -> folder.
        stage: ``"validation"`` (choosing a design) or ``"test"``.
        kinds: model kinds; seeds: split and training seeds (the first keeps the dataset's).
        settings: per kind, hyperparameter overrides (e.g. the comparison's).
        calibrate: the datasets' calibration mode.
    Returns:
        ``{"stage", "kinds", "seeds", "datasets": {name: rows}, "runs": [{"dataset", "kind",
        "seed", "protocol", "score": pooled score, "per_capture"}...], "summary": ...}``
        (:func:`summarize_runs`).
    """

    out = Path(out_dir)
    parts = protocol_captures(stage, c_dirs)
    pal = load_palette()
    caps = {"train": [*a_dirs, *parts["train"]],
            "bases": [*a_dirs, *parts["train"], *parts["bases-train"]]}
    settings = settings or {}
    result: dict = {"stage": stage, "kinds": list(kinds), "seeds": list(seeds),
                    "captures": {k: [Path(d).name for d in v] for k, v in parts.items()},
                    "datasets": {}, "runs": []}
    for name, dirs in caps.items():
        if name == "bases" and not parts["bases-train"]:
            continue
        path = out / "datasets" / f"{name}.parquet"
        if path.is_file():
            df, norm, _ = read_dataset(path)
        else:
            df, norm = build_dataset([load_capture(d, pal) for d in dirs], seed=seeds[0],
                                     calibrate=calibrate, palette=pal)
            write_dataset(path, df, norm, pal)
        result["datasets"][name] = int(len(df))
        scored = ("new captures", "new bases") if name == "train" else ("new bases",)
        for i, s in enumerate(seeds):
            rows = df
            if i > 0:
                rows = df.copy()
                rows["split"] = split_labels(len(df), s)
            for kind in kinds:
                model, _ = train_model(kind, rows, norm, pal, seed=s, **settings.get(kind, {}))
                folder = out / "models" / name / kind / f"seed{s}"
                model.save(folder)
                write_model_gun(folder, df.attrs.get("spcp"))
                for protocol in scored:
                    if not parts[protocol]:
                        continue
                    res = score_captures(folder, parts[protocol], model=model)
                    result["runs"].append({"dataset": name, "kind": kind, "seed": s,
                                           "protocol": protocol,
                                           "score": {k: v for k, v in res.items()
                                                     if k != "per_capture"},
                                           "per_capture": res["per_capture"]})
    result["summary"] = summarize_runs(result["runs"])
    write_text(out / "new_parts.json", json.dumps(result, indent=1, default=jsonable))
    return result


def summarize_runs(runs: list[dict]) -> dict:
    """Per protocol, dataset and kind: the spread over seeds of the pooled RMSE, floor, ratio
    and core RMSE (:func:`spcp.experiments.spread.summarize`); for the new bases scored by
    the ``train`` models also ``vs_bases``, per seed the RMSE over that of the same kind and
    seed trained on those bases (dataset ``bases``)."""

    out: dict = {}
    for r in runs:
        key = (r["protocol"], r["dataset"], r["kind"])
        out.setdefault(key, []).append(r["score"])
    summary: dict = {}
    for (protocol, dataset, kind), scores in out.items():
        cell = {m: summarize([float(s[m]) for s in scores])
                for m in ("rmse", "floor_rmse", "ratio", "core_rmse", "core_floor_rmse")
                if all(s.get(m) is not None for s in scores)}
        summary.setdefault(protocol, {}).setdefault(dataset, {})[kind] = cell
    by = {(r["protocol"], r["dataset"], r["kind"], r["seed"]): r["score"]["rmse"] for r in runs}
    for (protocol, dataset, kind, seed), v in by.items():
        ref = by.get((protocol, "bases", kind, seed))
        if protocol == "new bases" and dataset == "train" and ref:
            summary[protocol][dataset][kind].setdefault("_vs", []).append(v / ref)
    for kind, cell in summary.get("new bases", {}).get("train", {}).items():
        if "_vs" in cell:
            cell["vs_bases"] = summarize(cell.pop("_vs"))
    return summary


# --------------------------------------------------------------------------- reproduce stage
def c_subset(n_train: int, n_captures: int, n_bases: int) -> tuple[str, ...]:
    """Group C capture ids for a reduced run: the first ``n_train`` training captures, the
    first ``n_captures`` held-out captures and every capture of the first ``n_bases``
    held-out bases (test roles only)."""

    return (c_split("train")[:n_train] + c_split("test-captures")[:n_captures]
            + c_split("test-bases")[:2 * n_bases] + c_split("test-bases-train")[:n_bases])


def new_parts_stage(ctx) -> dict:
    """The ``new-parts`` stage of ``spcp reproduce``: group C's booth captures, then
    :func:`run_new_parts` (test stage) with group A's captures of the chain, and the two
    protocols' tables with the index's entries."""

    folder = ctx.fresh("new_parts")
    only = ctx.sizes.only.get("C")
    dirs = write_group("C", folder / "captures" / "C", seed=ctx.seed,
                       points=ctx.sizes.points.get("C"), only=None if only is None else list(only))
    c_dirs = {Path(d).name: Path(d) for d in dirs}
    settings = comparison_settings(ctx.sizes.quick, ctx.sizes.epochs)
    seeds = tuple(ctx.seed + i for i in range(3))
    res = run_new_parts(folder, list(capture_dirs(ctx, "A")), c_dirs, stage="test",
                        seeds=seeds, settings={k: settings[k] for k in PROTOCOL_KINDS})
    entries, info = [], {"summary": res["summary"], "datasets": res["datasets"]}
    for protocol, stem, title in (
            ("new captures", "new_captures",
             "whole held-out captures on base colors training had"),
            ("new bases", "new_bases",
             "every capture of base colors no training capture had")):
        table = new_parts_table(res, protocol)
        write_table(table, folder, stem, "")
        n = len(res["captures"][protocol])
        best = table.sort_values("RMSE").iloc[0]["Model"] if len(table) else "-"
        entries.append({"label": protocol.capitalize(), "title": title,
                        "table": f"new_parts/{stem}.md", "csv": f"new_parts/{stem}.csv",
                        "sentence": f"{n} group C captures predicted whole through spcp "
                                    f"predict's path (the model's pooled gun, no per-capture "
                                    f"fit), scored on the truly painted points against the "
                                    f"clean color, beside the physics floor (the booth's own "
                                    f"physics without this spraying's errors), over "
                                    f"{len(seeds)} seeds; lowest mean RMSE: {best}."})
        info[stem] = to_markdown(table)
    info["entries"] = entries
    return info
