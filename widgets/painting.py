"""Paint the edited trajectory in the virtual booth and score it: the closed loop's check,
from the editor.

A painter exists only for parts that come from the booth, which knows their true surface and
gun: :class:`CapturePainter` for a booth capture folder (:func:`spcp.booth.paint.paint_capture`
writes a new capture, :func:`spcp.planning.score.score_capture` scores it) and
:class:`SamplePainter` for a lure sample (:func:`spcp.experiments.lure_cases.lure_sample`,
sprayed with :func:`spcp.experiments.lure_cases.paint_in_booth`). Both return a
:class:`Painting`: the measured colors at the editor's points, and f1 (Eq. 26) and the
painted-region IoU against the same target the prediction is scored on. The booth reads its
own truth here, as it does for ``spcp booth paint``; the editor's model never sees it.
"""
from __future__ import annotations

import os
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from spcp._plumbing.errors import InputError
from spcp.booth import protocols
from spcp.booth.paint import paint_capture
from spcp.experiments.lure_cases import paint_in_booth
from spcp.ingest.capture import Capture, load_capture
from spcp.planning.objective import match_target
from spcp.planning.score import score_capture, score_colors
from widgets.state import EditorCase, EditState


@dataclass(frozen=True)
class Painting:
    """A trajectory painted in the booth and scored.

    Attributes:
        state: the painted state.
        colors: (N, 3) measured colors at the editor's points (nearest captured point).
        f1: color RMSE of the painting to the target (Eq. 26, the optimizer's f1).
        iou: painted-region IoU against the target's.
        predicted_f1: what the model predicted for the same state.
        folder: the written capture (None for a lure sample).
    """

    state: EditState
    colors: np.ndarray
    f1: float
    iou: float
    predicted_f1: float
    folder: Path | None = None

    def summary(self) -> str:
        where = f" ({self.folder.name})" if self.folder is not None else ""
        return (f"painted in the booth{where}: f1 {self.f1:.4f} (predicted "
                f"{self.predicted_f1:.4f}), painted-region IoU {self.iou:.2f}")


def _passes(case: EditorCase, state: EditState) -> tuple[list, list[str]]:
    trajs = case.trajectories(state)
    return trajs, list(state.paints)


def is_booth_capture(capture: Capture) -> bool:
    """Whether the booth wrote this capture (it knows its truth and can paint it again)."""
    booth = (capture.meta.extra or {}).get("booth")
    return (isinstance(booth, dict) and booth.get("group") in protocols.GROUPS
            and (capture.path / "truth.npz").is_file())


class CapturePainter:
    """Paints on a booth capture's workpiece in its *pre* state and scores the new capture.

    Args:
        capture_dir: the booth capture the editor's part comes from.
        out_dir: where the paintings go (``painted-1``, ``painted-2``, ...; never replaced).
    """

    def __init__(self, capture_dir: str | os.PathLike, out_dir: str | os.PathLike):
        self.capture_dir = Path(capture_dir)
        self.out_dir = Path(out_dir)

    def _free_folder(self) -> Path:
        n = 1
        while (self.out_dir / f"painted-{n}").exists():
            n += 1
        return self.out_dir / f"painted-{n}"

    def paint(self, case: EditorCase, state: EditState, predicted_f1: float) -> Painting:
        trajs, paints = _passes(case, state)
        used = [(t, p) for t, p in zip(trajs, paints) if t is not None]
        if not used:
            raise InputError("trajectory", "the gun is never on (every confidence below 0.5); "
                                           "nothing to paint")
        self.out_dir.mkdir(parents=True, exist_ok=True)
        out = paint_capture(self.capture_dir, [t for t, _ in used], [p for _, p in used],
                            self._free_folder())
        obj = case.objective
        score = score_capture(out, obj.points_m, obj.target_rgb)
        post = load_capture(out).post
        colors, _ = match_target(obj.points_m, post.points_m, post.colors)
        return Painting(state, colors.astype(np.float32), float(score["f1"]),
                        float(score["iou"]), float(predicted_f1), out)


class SamplePainter:
    """Paints on a lure sample's true surface (the points the editor edits are the sample's).

    Args:
        sample: :func:`spcp.experiments.lure_cases.lure_sample`'s dict.
        stream: the random streams of the spraying (another name is another spraying of the
            same trajectory, as a repeat in the booth would be).
    """

    def __init__(self, sample: dict, stream: str = "editor"):
        self.sample = sample
        self.stream = stream

    def paint(self, case: EditorCase, state: EditState, predicted_f1: float) -> Painting:
        obj = case.objective
        pts = np.asarray(self.sample["points_m"])
        if pts.shape != obj.points_m.shape or not np.allclose(pts, obj.points_m):
            raise InputError("sample", "the editor's points are not the sample's")
        trajs, paints = _passes(case, state)
        rgb, _ = paint_in_booth(self.sample, trajs, paints, stream=self.stream)
        score = score_colors(rgb, obj.base_rgb, obj.target_rgb)
        return Painting(state, np.asarray(rgb, np.float32), float(score["f1"]),
                        float(score["iou"]), float(predicted_f1))
