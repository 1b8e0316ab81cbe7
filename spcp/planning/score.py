"""Score a painted result against a target: Eq. 26's f1 and the painted-region IoU.

The closed loop's "score it": any capture (from the booth, ``spcp booth paint``, or a real
camera) against a target cloud. f1 is the optimizer's own definition and code
(:func:`spcp.planning.objective.rms_color_error` over the capture's post points, the target matched
to them by nearest neighbour, :func:`spcp.planning.objective.match_target`), so a predicted f1 and
a painted one compare directly. The painted region of a cloud is where its color differs from
the base (the capture's pre color at the nearest pre point, Eq. 10) by more than
:data:`PAINTED_DELTA`; the IoU compares the capture's painted region with the target's on the
capture's points.
"""
from __future__ import annotations

import os
from pathlib import Path

import numpy as np

from spcp.ingest.capture import load_capture
from spcp.ingest.coverage import nearest_pre_index, region_iou
from spcp.planning.objective import match_target, rms_color_error

#: a point counts as painted where its color is this far (RGB distance, 0-1) from the base
PAINTED_DELTA = 0.1


def painted_mask(colors: np.ndarray, base_rgb: np.ndarray,
                 delta: float = PAINTED_DELTA) -> np.ndarray:
    """(N,) bool: points whose color differs from the base by more than ``delta``."""
    return np.asarray(np.linalg.norm(np.asarray(colors) - np.asarray(base_rgb), axis=-1) > delta)


def score_colors(colors: np.ndarray, base_rgb: np.ndarray, target_rgb: np.ndarray, *,
                 delta: float = PAINTED_DELTA) -> dict[str, float]:
    """f1 and painted-region IoU of colors against target colors on the same points.

    Args:
        colors: (N, 3) painted (or predicted) colors; base_rgb: (N, 3) the bare workpiece;
            target_rgb: (N, 3) the target matched to the same points; all in [0, 1].
        delta: painted-region threshold (RGB distance).

    Returns:
        ``{"f1", "iou", "painted_points", "target_painted_points", "n"}``.
    """
    mine, want = painted_mask(colors, base_rgb, delta), painted_mask(target_rgb, base_rgb, delta)
    return {"f1": float(rms_color_error(np.asarray(colors, np.float64), target_rgb)),
            "iou": region_iou(mine, want), "painted_points": int(mine.sum()),
            "target_painted_points": int(want.sum()), "n": int(len(colors))}


def score_capture(capture_dir: str | os.PathLike[str], target_points_m: np.ndarray,
                  target_rgb: np.ndarray, *, delta: float = PAINTED_DELTA) -> dict[str, float]:
    """Score a capture's post cloud against a target cloud.

    Returns:
        :func:`score_colors`'s dict plus ``target_match_median_mm`` (how far the target's
        points lie from the capture's) and, for a booth capture with its ``truth.npz``,
        ``noise_floor_f1``: the f1 of the capture's noiseless colors against its captured
        ones (what sensor noise alone costs; reported, never used to score).
    """
    cap = load_capture(capture_dir)
    post = cap.post
    base = cap.pre.colors[nearest_pre_index(cap.pre, post.points_m)]
    want, dist = match_target(post.points_m, target_points_m, target_rgb)
    out = score_colors(post.colors, base, want, delta=delta)
    out["target_match_median_mm"] = float(1e3 * np.median(dist))
    truth = Path(capture_dir) / "truth.npz"
    if truth.is_file():
        try:
            with np.load(truth, allow_pickle=False) as z:
                clean = z["painted_rgb"]
            if len(clean) == len(post.colors):
                out["noise_floor_f1"] = float(rms_color_error(post.colors, clean))
        except (OSError, KeyError, ValueError):
            pass
    return out
