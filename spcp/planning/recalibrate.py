"""Rescale the gun from a test painting: the measured colors of a sprayed trajectory.

A model learns color against the thickness its dataset's gun simulates. When the
trajectories being optimized deposit differently from the dataset's sprayings (the paper's
dwell spots and slow lines against a fast raster: a nominal cone more peaked than the real
one puts a different share of the paint where the film is counted), the optimizer's
predicted color is off by a nearly constant film factor. One test painting measures it: the
film scale ``s`` whose predicted colors (thickness ``s * simulated``) best match the captured
colors of the painted trajectory, a grid search in ``s`` (log-spaced), one scale per paint
pass (coordinate sweeps). Each pass's gun rate times its ``s`` is then the gun for that pass
in the next optimization. Reads a capture (measured colors), never the
booth's truth.
"""
from __future__ import annotations

from dataclasses import replace
from typing import Any

import numpy as np

from spcp._plumbing.errors import InputError
from spcp.models.protocol import ColorModel
from spcp.physics.guns import Gun
from spcp.planning.objective import rms_color_error
from spcp.planning.prediction import predict_colors

#: searched film scales (log-spaced)
SCALES = np.geomspace(0.2, 10.0, 61)


def fit_film_scale(model: ColorModel, base_rgb: np.ndarray, thickness_um: np.ndarray,
                   paints: list[str], painted_rgb: np.ndarray, scales: np.ndarray = SCALES,
                   sweeps: int = 2) -> tuple[np.ndarray, dict[str, Any]]:
    """The per-pass film scales that make the model's prediction match a measured painting.

    Args:
        model: fitted color model.
        base_rgb: (N, 3) the bare workpiece's colors at the points.
        thickness_um: (L, N) simulated film of each pass at the points, um.
        paints: the L passes' paints, in order.
        painted_rgb: (N, 3) measured colors after the painting.
        scales: candidate scales of each pass.
        sweeps: coordinate sweeps over the passes (one pass: one grid search).

    Returns:
        ((L,) scales, {"rms_before": f1 at scale 1, "rms_after": at the fitted scales,
        "points"}); only points that some pass reaches count.
    """
    t = np.atleast_2d(np.asarray(thickness_um, dtype=np.float64))
    if t.shape[0] != len(paints):
        raise InputError("paints", f"{len(paints)} paints for {t.shape[0]} passes")
    wet = t.sum(axis=0) > 0
    if not wet.any():
        raise InputError("trajectory", "the test painting reaches none of the points")
    base = np.asarray(base_rgb, dtype=np.float64)[wet]
    want = np.asarray(painted_rgb, dtype=np.float64)[wet]

    def err(sc: np.ndarray) -> float:
        c = base
        for j, p in enumerate(paints):
            c = predict_colors(model, c, sc[j] * t[j, wet], p)
        return float(rms_color_error(c, want))

    cur = np.ones(len(paints))
    before = err(cur)
    for _ in range(1 if len(paints) == 1 else int(sweeps)):
        for j in range(len(paints)):
            if not (t[j, wet] > 0).any():
                continue
            trial = [err(np.where(np.arange(len(paints)) == j, s, cur)) for s in scales]
            cur[j] = float(np.asarray(scales)[int(np.argmin(trial))])
    return cur, {"rms_before": before, "rms_after": err(cur), "points": int(wet.sum())}


def scaled_gun(gun: Gun, scale: float) -> Gun:
    """The gun with its rate times ``scale``."""
    if not scale > 0:
        raise InputError("scale", f"must be > 0, got {scale}")
    return replace(gun, rate_um_s=float(gun.rate_um_s) * float(scale))
