"""Shared fixtures: small synthetic captures (see tests/capture_factory.py)."""
from __future__ import annotations

import sys
from pathlib import Path
from typing import Callable

import pytest

sys.path.insert(0, str(Path(__file__).resolve().parent))

from capture_factory import CaptureSpec, make_capture  # noqa: E402

#: Real RealSense captures, beside the clone (shared/data/realsense); tests skip without them.
REALSENSE = Path(__file__).resolve().parents[2] / "shared" / "data" / "realsense"


@pytest.fixture(scope="session")
def small_capture(tmp_path_factory) -> Callable[..., Path]:
    """Factory writing a fresh small spcp-capture/1 folder per call.

    ``small_capture()`` is a red line spray over a 3,600-point plate at 0.35 m; keyword
    arguments override :class:`capture_factory.CaptureSpec` fields, e.g.
    ``small_capture(kind="point", paint="blue", radius_meta_m=0.06, seed=3)``.
    Returns the capture folder's path.
    """
    def make(**changes) -> Path:
        name = str(changes.get("id", CaptureSpec.id))
        return make_capture(tmp_path_factory.mktemp("capture") / name, **changes)
    return make
