"""The physics floor of a new capture: the booth's own physics driven by the nominal spraying.

A model predicting a capture it has never seen knows the commanded trajectory and the gun,
not this spraying's random flow, nozzle position and tilt errors
(:func:`spcp.booth.deposition.realize`). The best any predictor can then do is the booth's
true deposition (its own spray pattern, the one recorded in ``truth.npz`` or the default)
and its Kubelka-Munk rendering with those errors left out
(:func:`spcp.booth.deposition.ideal`): :func:`floor_colors`. Scored like a model, against
the clean painted color on the truly painted points (:func:`capture_truth`), it is the floor
under every model's error on new captures. The sprayings below a layered capture keep their
realized errors: their result is in the pre cloud a predictor sees.

The booth reads its own answer sheet here (it is the booth); this is for scoring only.
"""
from __future__ import annotations

import json
import os
import zipfile
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from spcp._plumbing.errors import InputError
from spcp.booth import protocols
from spcp.booth.deposition import SprayPattern, ideal
from spcp.booth.generate import PAINTED_EPS_UM, layer_thickness_um, spraying, surface_colors
from spcp.ingest.capture import load_capture


@dataclass(frozen=True)
class CaptureTruth:
    """A booth capture's answer sheet, per post point in file order.

    Attributes:
        painted_rgb: (N', 3) noiseless painted sRGB in [0, 1].
        thickness_um: (N',) this spraying's true film, um.
        painted: (N',) bool, truly painted (film above :data:`PAINTED_EPS_UM`).
        surface_m: (N', 3) true surface points; normals: (N', 3).
        pattern: the true spray pattern (None: the booth's default).
    """

    painted_rgb: np.ndarray
    thickness_um: np.ndarray
    painted: np.ndarray
    surface_m: np.ndarray
    normals: np.ndarray
    pattern: SprayPattern | None


def capture_truth(folder: str | os.PathLike) -> CaptureTruth:
    """Read a booth capture's ``truth.npz``.

    Raises:
        InputError: no readable ``truth.npz`` (not a booth capture).
    """
    path = Path(folder) / "truth.npz"
    try:
        with np.load(path, allow_pickle=False) as z:
            arrays = {k: np.asarray(z[k]) for k in ("painted_rgb", "thickness_um",
                                                     "surface_m", "normals")}
            raw = z["spray_pattern"] if "spray_pattern" in z else None
    except (OSError, KeyError, ValueError, zipfile.BadZipFile):
        raise InputError(path, "no readable booth truth (painted_rgb, thickness_um, "
                               "surface_m, normals)") from None
    pattern = None
    if raw is not None:
        d: dict[str, Any] = json.loads(str(raw.reshape(-1)[0]))
        kw: dict[str, Any] = {k: tuple(v) if isinstance(v, list) else v for k, v in d.items()}
        pattern = SprayPattern(**kw)
    t = arrays["thickness_um"].astype(np.float64)
    return CaptureTruth(arrays["painted_rgb"].astype(np.float64), t, t > PAINTED_EPS_UM,
                        arrays["surface_m"].astype(np.float64),
                        arrays["normals"].astype(np.float64), pattern)


def floor_colors(folder: str | os.PathLike, truth: CaptureTruth | None = None) -> np.ndarray:
    """The physics floor's color of every post point of a booth protocol capture.

    The capture's spraying with its true pattern but without its flow, position and tilt
    errors, over the sprayings below it as they really happened, rendered at the true
    surface points.

    Args:
        folder: a capture written by :func:`spcp.booth.write_group`.
        truth: its :func:`capture_truth`, if already read.
    Returns:
        (N', 3) float64 sRGB in [0, 1], post points in file order.
    Raises:
        InputError: not a booth protocol capture (e.g. one painted by ``spcp booth paint``).
    """
    folder = Path(folder)
    cap = load_capture(folder)
    booth = (cap.meta.extra or {}).get("booth")
    if not isinstance(booth, dict) or booth.get("group") not in protocols.GROUPS \
            or booth.get("painted_from"):
        raise InputError(folder / "capture.json", "not a booth protocol capture (the physics "
                                                  "floor needs its protocol step)")
    truth = capture_truth(folder) if truth is None else truth
    by_id = {s.id: s for s in protocols.steps(booth["group"])}
    step = by_id.get(cap.meta.id)
    if step is None:
        raise InputError(folder / "capture.json", f"capture id {cap.meta.id!r} is not a step "
                                                  f"of booth group {booth['group']}")
    seed = int(booth.get("seed", 0))
    work = protocols.workpiece(step.group)
    below = [spraying(by_id[i], work, seed, truth.pattern) for i in step.below]
    this = ideal(spraying(step, work, seed, truth.pattern))
    thick = layer_thickness_um(below + [this], truth.surface_m, truth.normals)
    return surface_colors(step.coat, below + [this], thick)
