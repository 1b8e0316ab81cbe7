"""Predict a capture: the one path from a model folder and a capture to predicted colors.

``spcp predict``, ``spcp evaluate --captures`` (the new-capture and new-base protocols,
:mod:`spcp.experiments.new_parts`) and anything else that predicts a part call
:func:`predict_capture`. The film thickness is simulated (Eq. 3-6) with the model's gun
(``gun.json`` in the model folder, the pooled gun its dataset was simulated with; another on
request, :func:`spcp.models.gun.resolve_gun`) along the capture's trajectory or another one;
no per-capture fit is made. The capture's own trajectory of one of the model's calibrated
captures is shifted by the aim shift the calibration found (:func:`spcp.models.gun.capture_aim_shift`),
exactly as the dataset simulated it; a new capture or a new trajectory gets none. The points
are recolored with the model's :meth:`predict_painted` for the capture's paint.
"""
from __future__ import annotations

import os
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from spcp._plumbing.errors import InputError
from spcp.ingest.capture import Capture
from spcp.ingest.coverage import nearest_pre_index, shift_trajectory
from spcp.ingest.dataset import capture_thickness_um
from spcp.models.gun import capture_aim_shift, resolve_gun
from spcp.models.protocol import ColorModel
from spcp.physics.guns import Gun
from spcp.physics.trajectory import Trajectory

#: the clouds a capture can be predicted on
CLOUDS = ("pre", "post")


@dataclass(frozen=True)
class CapturePrediction:
    """A capture's predicted colors.

    Attributes:
        cloud: ``"pre"`` (the unpainted part, what ``spcp predict`` writes) or ``"post"``
            (the painted cloud's points, where a booth capture's truth is known).
        points_m: (N, 3) the cloud's points, m, camera frame.
        base_rgb: (N, 3) their unpainted color in [0, 1] (the pre cloud's own colors, or for
            the post cloud the nearest pre point's, Eq. 10).
        thickness_um: (N,) simulated film, um.
        colors: (N, 3) predicted painted color in [0, 1].
        paint: the capture's paint; model: the model kind.
        gun: the gun simulated with; shift_m: the aim shift applied, or None.
        above_max: points whose film is thicker than the model's training maximum.
    """

    cloud: str
    points_m: np.ndarray
    base_rgb: np.ndarray
    thickness_um: np.ndarray
    colors: np.ndarray
    paint: str
    model: str
    gun: Gun
    shift_m: np.ndarray | None
    above_max: int


def predict_capture(model_dir: str | os.PathLike[str], capture: Capture, *,
                    model: ColorModel | None = None, gun: str | None = None,
                    trajectory: Trajectory | None = None,
                    trajectory_source: str | os.PathLike[str] | None = None,
                    cloud: str = "pre", normals: np.ndarray | None = None
                    ) -> CapturePrediction:
    """The painted color a model predicts on one of a capture's clouds.

    Args:
        model_dir: the model folder (its ``gun.json`` gives the gun and the aim shifts).
        capture: a loaded capture (its paint must be in the model's palette).
        model: the model of ``model_dir`` if already loaded.
        gun: an override of the model's gun (:func:`spcp.models.gun.resolve_gun`'s
            ``override``: a JSON file, a capture or model folder, a capture id, ``consensus``).
        trajectory: another path than the capture's own.
        trajectory_source: the file ``trajectory`` came from, named in errors.
        cloud: ``"pre"`` or ``"post"``.
        normals: (N, 3) normals of that cloud if already estimated.

    Returns:
        The :class:`CapturePrediction`.

    Raises:
        InputError: a model without normalization, a paint the model does not know, a gun
            that cannot be resolved, a spray that misses the cloud.
    """
    from spcp.models.registry import load_model  # deferred: torch, scikit-learn

    if cloud not in CLOUDS:
        raise InputError("cloud", f"must be one of {', '.join(CLOUDS)}, got {cloud!r}")
    model = load_model(model_dir) if model is None else model
    if model.normalization is None:
        raise InputError(model_dir, "model has no thickness normalization (train it on a "
                                    "dataset with spcp train)")
    the_gun = resolve_gun(model_dir, gun)
    paint = model.palette.code(capture.meta.paint, source=Path(capture.path) / "capture.json")
    shift = capture_aim_shift(model_dir, capture, trajectory)
    traj = trajectory
    if shift is not None:  # once, onto the recorded path: as the dataset simulated it
        traj = shift_trajectory(traj if traj is not None else capture.trajectory, shift)
    t = capture_thickness_um(capture, cloud=cloud, trajectory=traj,
                             trajectory_source=trajectory_source, gun=the_gun, normals=normals)
    points = (capture.pre if cloud == "pre" else capture.post).points_m
    if cloud == "pre":
        base = capture.pre.colors
    else:
        base = capture.pre.colors[nearest_pre_index(capture.pre, points)]   # Eq. 10
    colors = model.predict_painted(base, t, paint)
    wet = t > 0
    above = int((t[wet] > model.normalization.thickness_max_um).sum())
    return CapturePrediction(cloud=cloud, points_m=points, base_rgb=np.asarray(base),
                             thickness_um=t, colors=colors, paint=capture.meta.paint,
                             model=model.name, gun=the_gun, shift_m=shift, above_max=above)
