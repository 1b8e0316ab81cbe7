"""Fig. 11 (d): the paper's linear baseline, color linear in thickness per capture.

The paper predicts the cross-section's color "using the linear interpolation method with the
thickness as the independent variable (the RGB is the dependent variable)". Read as an
interpolation, per capture: the color runs in a straight line from the base color at zero
film to the color the capture shows at its largest thickness,

    c(t) = c_base + (c_max - c_base) t / t_max        (per channel)

with ``c_base`` the median base color of the capture's rows (Eq. 10's paired pre colors; a
brushed single base, group A), ``t_max`` its largest simulated thickness and ``c_max`` the mean
painted color of its thickest rows (the top :data:`TOP_FRACTION`, at least :data:`MIN_TOP`
rows: one point's color carries the sensor's noise). Only training rows are used, so the line
knows nothing of the test points. The coefficients have the ``(2, 3)`` form of
:func:`spcp.figures.cross_section.predict_linear` (row 0 intercept, row 1 slope per um).
"""
from __future__ import annotations

import numpy as np
import pandas as pd

from spcp._plumbing.errors import InputError

#: share of a capture's thickest training rows whose mean color is the color at t_max
TOP_FRACTION = 0.02
#: ... but at least this many rows
MIN_TOP = 5


def interpolation_coef(df: pd.DataFrame, capture_id: str) -> np.ndarray:
    """The paper's linear baseline for one capture, from its training rows.

    Args:
        df: dataset rows (``spcp.ingest.dataset.COLUMNS``).
        capture_id: the capture whose rows define the line.
    Returns:
        (2, 3) float64: row 0 the base color (the intercept at t = 0), row 1 the slope per um,
        ``(c_max - c_base) / t_max``.
    Raises:
        InputError: fewer than two training rows of the capture, or no positive thickness.
    """
    rows = df[(df["split"] == "train") & (df["capture"] == capture_id)]
    t = rows["thickness_um"].to_numpy(np.float64)
    if len(rows) < 2 or not (t > 0).any():
        raise InputError("dataset", f"no training rows with a film of capture {capture_id} "
                                    f"for the linear baseline")
    base = np.median(rows[["base_r", "base_g", "base_b"]].to_numpy(np.float64), axis=0)
    painted = rows[["painted_r", "painted_g", "painted_b"]].to_numpy(np.float64)
    k = max(MIN_TOP, int(np.ceil(TOP_FRACTION * len(rows))))
    top = np.argsort(t)[-k:]
    t_max = float(t.max())
    c_max = painted[top].mean(axis=0)
    return np.stack([base, (c_max - base) / t_max])
