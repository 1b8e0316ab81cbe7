"""Dry film gauge readings: ``dft.csv``, the film measured at a few points of a painted part.

A line meets a film-thickness spec by measuring test paintings with a gauge (magnetic
induction or eddy current, ISO 2178 / ISO 2360). ``dft.csv`` holds such readings: a header
``x,y,z,dft_um``, then one row per reading, the probed point in the camera frame (metres) and
the dry film there (um). A real gauge's log converts to it; the booth writes one for its
paintings (:mod:`spcp.booth.gauge`); :func:`spcp.planning.recalibrate.fit_flow_scale` scales a
gun's flow to it.
"""
from __future__ import annotations

import csv
import io
import os
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from spcp._plumbing.errors import InputError
from spcp._plumbing.fileio import write_text
from spcp._plumbing.validate import read_text


@dataclass(frozen=True)
class GaugeReadings:
    """Dry film readings at points of a painted part.

    Attributes:
        points_m: (n, 3) the probed points, camera frame, m.
        dft_um: (n,) the readings, um.
    """

    points_m: np.ndarray
    dft_um: np.ndarray


def write_readings(path: str | os.PathLike, readings: GaugeReadings) -> Path:
    """Write ``dft.csv`` (``x,y,z,dft_um``), atomically."""
    buf = io.StringIO()
    w = csv.writer(buf, lineterminator="\n")
    w.writerow(["x", "y", "z", "dft_um"])
    for p, d in zip(readings.points_m, readings.dft_um):
        w.writerow([f"{p[0]:.6f}", f"{p[1]:.6f}", f"{p[2]:.6f}", f"{d:.3f}"])
    write_text(Path(path), buf.getvalue())
    return Path(path)


def load_readings(path: str | os.PathLike) -> GaugeReadings:
    """Read ``dft.csv``; InputError naming the file for a bad header, row or value."""
    p = Path(path)
    rows = list(csv.reader(read_text(p, what="a dft.csv file").splitlines()))
    if not rows or [c.strip() for c in rows[0]] != ["x", "y", "z", "dft_um"]:
        raise InputError(p, "expected the header x,y,z,dft_um")
    try:
        vals = np.array([[float(c) for c in r] for r in rows[1:] if any(c.strip() for c in r)])
    except ValueError:
        raise InputError(p, "non-numeric value") from None
    if vals.ndim != 2 or vals.shape[1] != 4 or len(vals) == 0:
        raise InputError(p, "expected rows of four numbers")
    if not np.all(np.isfinite(vals)) or (vals[:, 3] < 0).any():
        raise InputError(p, "values must be finite and readings >= 0")
    return GaugeReadings(vals[:, :3], vals[:, 3])
