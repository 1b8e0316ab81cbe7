"""Spray any trajectories onto a booth capture's workpiece with the booth's true physics.

``spcp booth paint WORKPIECE_CAPTURE --trajectory CSV [CSV ...] --paint NAME [NAME ...]
--out DIR``: the closed loop's "paint it". The workpiece is the booth capture's part in its
*pre* state (its base coat and the sprayings below that capture); each trajectory is sprayed
in order with its paint by the booth's true gun (:mod:`spcp.booth.deposition`: the elliptical
three-Gaussian cone, transfer loss, this spraying's flow / position / tilt errors), the film
is rendered with Kubelka-Munk layers and the sensor reports it. The result is a new
``spcp-capture/1`` folder (with ``truth.npz``), so ``spcp score`` or a dataset can use it like
any capture.

The same scanned surface points (``truth.npz``'s ``surface_m`` / ``pre_surface_m``) and the
same random streams as the booth used for the original capture are reused: the first pass
draws its spraying errors from the capture's own spraying stream, further passes from streams
of their own, and the sensor noise is the capture's. Painting a capture's own trajectory with
its own paint therefore reproduces that capture (its truth and its clouds); painting another
trajectory differs from it only where the paint differs. The booth reads its truth here (it
is the booth); nothing in the core does.
"""
from __future__ import annotations

import os
import tempfile
import zipfile
from pathlib import Path

import numpy as np

from spcp._plumbing.errors import InputError
from spcp.booth import protocols
from spcp.booth.deposition import realize
from spcp.booth.generate import (camera_json, layer_thickness_um, npz_bytes, spraying, step_rng,
                                 surface_colors)
from spcp.booth.paints import booth_paint
from spcp.booth.sensor import D435I, sense
from spcp.ingest.capture import CaptureMeta, load_capture, write_capture
from spcp.ingest.clouds import Cloud


def _truth(folder: Path) -> dict:
    path = folder / "truth.npz"
    try:
        with np.load(path, allow_pickle=False) as z:
            return {k: z[k] for k in ("surface_m", "normals", "pre_surface_m", "pre_rgb")}
    except (OSError, KeyError, ValueError, zipfile.BadZipFile):
        raise InputError(path, "no readable booth truth (surface_m, normals, pre_surface_m, pre_rgb); "
                               "booth paint needs a capture written by spcp booth") from None


def _csv_bytes(traj) -> bytes:
    with tempfile.TemporaryDirectory() as d:
        p = Path(d) / "t.csv"
        traj.to_csv(p)
        return p.read_bytes()


def paint_capture(capture_dir: str | os.PathLike, trajectories: list, paints: list[str],
                  out_dir: str | os.PathLike, *, capture_id: str | None = None) -> Path:
    """Spray trajectories in order on a booth capture's workpiece and write the new capture.

    Args:
        capture_dir: a booth capture folder (``spcp booth``; needs its ``truth.npz``).
        trajectories: the :class:`spcp.physics.trajectory.Trajectory` of each pass, in order.
        paints: the paint of each pass (palette names the booth knows).
        out_dir: the new capture folder (must not exist or be empty).
        capture_id: the new capture's id (default ``<id>+painted``).

    Returns:
        The written folder. ``truth.npz`` holds, per post point, ``thickness_um`` (the new
        passes' total film), ``layers_um`` (N', L) per pass, ``painted_rgb``, ``base_rgb``,
        ``surface_m``, ``normals``, and per pre point ``pre_rgb`` and ``pre_surface_m``.

    Raises:
        InputError: not a booth capture, unknown paint, trajectory/paint counts differ, an
            existing output folder.
    """
    folder = Path(capture_dir)
    out = Path(out_dir)
    if len(trajectories) != len(paints) or not paints:
        raise InputError("--paint", f"give one paint per trajectory ({len(trajectories)} "
                                    f"trajectories, {len(paints)} paints)")
    if out.exists() and (not out.is_dir() or any(out.iterdir())):
        raise InputError(out, "already exists; a capture is never overwritten")
    cap = load_capture(folder)
    booth = (cap.meta.extra or {}).get("booth")
    if not isinstance(booth, dict) or booth.get("group") not in protocols.GROUPS:
        raise InputError(folder / "capture.json", "not a booth capture (no 'booth' entry)")
    if booth.get("rig") == "real":
        raise InputError(folder / "capture.json", "a real-rig capture (spcp booth --rig real): "
                                                  "booth paint sprays the ideal rig's "
                                                  "captures only")
    for p in paints:
        booth_paint(p)  # InputError for a paint the booth has no spectrum for
    truth = _truth(folder)
    seed = int(booth.get("seed", 0))
    by_id = {s.id: s for s in protocols.steps(booth["group"])}
    if cap.meta.id not in by_id:
        raise InputError(folder / "capture.json", f"capture id {cap.meta.id!r} is not a step "
                                                  f"of booth group {booth['group']}")
    step = by_id[cap.meta.id]
    work = protocols.workpiece(step.group)
    below = [spraying(by_id[i], work, seed) for i in step.below]
    new = [realize(p, tr, step_rng(seed, "spray", step.id if j == 0 else f"{step.id}/pass{j + 1}"))
           for j, (p, tr) in enumerate(zip(paints, trajectories))]
    pre_s, post_s, post_n = truth["pre_surface_m"], truth["surface_m"], truth["normals"]
    pre_rgb = truth["pre_rgb"]  # the workpiece before painting: unchanged
    thick = layer_thickness_um(below + new, post_s, post_n)
    base_rgb = surface_colors(step.coat, below, thick)
    painted_rgb = surface_colors(step.coat, below + new, thick)
    noise = step_rng(seed, "sense", step.id)
    pre_pts, pre8 = sense(D435I, pre_s, pre_rgb, noise)
    post_pts, post8 = sense(D435I, post_s, painted_rgb, noise)
    layers = thick[:, len(below):]
    arrays = {"thickness_um": layers.sum(axis=1), "layers_um": layers,
              "painted_rgb": painted_rgb, "base_rgb": base_rgb, "surface_m": post_s,
              "normals": post_n, "pre_rgb": pre_rgb, "pre_surface_m": pre_s,
              "flow_factor": np.float64(new[0].flow_factor), "offset_m": new[0].offset_m,
              "tilt": new[0].tilt}
    extra_files = {"truth.npz": npz_bytes(arrays)}
    for j, tr in enumerate(trajectories[1:], start=2):
        extra_files[f"trajectory_pass{j}.csv"] = _csv_bytes(tr)
    meta = CaptureMeta(id=capture_id or f"{cap.meta.id}+painted", paint=paints[-1],
                       base=cap.meta.base, gun=cap.meta.gun,
                       extra={"camera": camera_json(D435I),
                              "booth": {**booth, "truth": "truth.npz",
                                        "painted_from": cap.meta.id, "paints": list(paints),
                                        "passes": len(paints)}})
    return write_capture(out, meta, Cloud(pre_pts, pre8 / 255.0), Cloud(post_pts, post8 / 255.0),
                         trajectories[0], extra_files=extra_files)
