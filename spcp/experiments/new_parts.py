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

import os
from dataclasses import asdict, dataclass
from pathlib import Path

import numpy as np

from spcp._plumbing.progress import pbar
from spcp.booth.floor import capture_truth, floor_colors
from spcp.ingest.capture import load_capture
from spcp.ingest.coverage import change_threshold, color_change, pre_noise_change
from spcp.models.protocol import ColorModel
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
    from spcp.models.registry import load_model  # deferred: torch, scikit-learn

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


def score_captures(model_dir: str | os.PathLike, capture_dirs: list[str | os.PathLike], *,
                   model: ColorModel | None = None, gun: str | None = None) -> dict:
    """Score a model on whole captures: per capture and pooled (:func:`pooled`).

    Returns:
        ``{"model", "per_capture": [CaptureScore as dict, ...], **pooled}``.
    """
    from spcp.models.registry import load_model  # deferred: torch, scikit-learn

    model = load_model(model_dir) if model is None else model
    scores = [score_capture(model_dir, d, model=model, gun=gun)
              for d in pbar(capture_dirs, desc="captures", leave=False)]
    return {"model": model.name, "per_capture": [asdict(s) for s in scores], **pooled(scores)}
