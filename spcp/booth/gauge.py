"""The booth's dry film gauge: readings of the film a booth painting laid, at a few points.

Color tells the film's shape but not its absolute thickness (a fitted flow is only relative,
:mod:`spcp.ingest.profile`), so a line that must meet a film-thickness spec measures a test
painting with a gauge (magnetic induction or eddy current, ISO 2178 / ISO 2360) and scales
its flow to the readings (:func:`spcp.planning.recalibrate.fit_flow_scale`). This is that
gauge for booth captures: ``n`` readings at post points chosen at random among the ones the
capture shows painted (its own colors changed from the pre scan, as an operator places the
probe where the paint is), each the booth's true film there (its answer sheet: the gauge is
part of the booth, like the camera) with the gauge's error, ``(2 % + 1 um)`` per reading
(one sigma of a typical gauge's stated accuracy), never below 0. The readings are what a
calibration may read; the answer sheet is not.

The readings are a :class:`spcp.ingest.dft.GaugeReadings`; ``dft.csv``
(:func:`spcp.ingest.dft.write_readings`) is their file.
"""
from __future__ import annotations

import os
from pathlib import Path

import numpy as np

from spcp._plumbing.errors import InputError
from spcp.ingest.capture import load_capture
from spcp.ingest.coverage import nearest_pre_index
from spcp.ingest.dft import GaugeReadings

#: a reading's error: relative and absolute sigma
GAUGE_REL_SIGMA = 0.02
GAUGE_ABS_SIGMA_UM = 1.0
#: color change (RGB distance) above which the operator takes a point as painted
PAINTED_DELTA = 0.1


def read_gauge(capture_dir: str | os.PathLike, n: int = 30, *, seed: int = 0
               ) -> GaugeReadings:
    """``n`` gauge readings on a booth capture's painted region (see the module text).

    Raises:
        InputError: not a booth capture with its truth, fewer than ``n`` painted points.
    """
    folder = Path(capture_dir)
    cap = load_capture(folder)
    try:
        with np.load(folder / "truth.npz", allow_pickle=False) as z:
            film = np.asarray(z["thickness_um"], dtype=np.float64)
    except (OSError, KeyError, ValueError):
        raise InputError(folder / "truth.npz", "no booth film to gauge (a booth capture?)") \
            from None
    post = cap.post
    if len(film) != len(post.points_m):
        raise InputError(folder / "truth.npz", "its film does not match the post cloud")
    base = cap.pre.colors[nearest_pre_index(cap.pre, post.points_m)]
    painted = np.flatnonzero(np.linalg.norm(post.colors - base, axis=1) > PAINTED_DELTA)
    if len(painted) < n:
        raise InputError(folder, f"only {len(painted)} painted points to gauge, {n} wanted")
    rng = np.random.default_rng(np.random.SeedSequence([int(seed), 2178, len(painted)]))
    pick = np.sort(rng.choice(painted, size=int(n), replace=False))
    true = film[pick]
    reading = true * (1 + GAUGE_REL_SIGMA * rng.standard_normal(n)) \
        + GAUGE_ABS_SIGMA_UM * rng.standard_normal(n)
    return GaugeReadings(post.points_m[pick].copy(), np.maximum(reading, 0.0))
