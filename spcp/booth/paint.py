"""Spray any trajectories onto a booth capture's workpiece with the booth's true physics.

``spcp booth paint WORKPIECE_CAPTURE --trajectory CSV [CSV ...] --paint NAME [NAME ...]
--out DIR``: the closed loop's "paint it". The workpiece is the booth capture's part in its
*pre* state (its base coat and the sprayings below that capture); each trajectory is sprayed
in order with its paint by the booth's true gun (:mod:`spcp.booth.deposition`: the elliptical
three-Gaussian cone, transfer loss, this spraying's flow / position / tilt errors), the film
is rendered with Kubelka-Munk layers and the sensor reports it. The result is a new
``spcp-capture/1`` folder (with ``truth.npz``), so ``spcp score`` or a dataset can use it like
any capture.

The same scanned surface points (``truth.npz``'s ``surface_m`` / ``pre_surface_m``) are
reused. By default so are the booth's random streams for the original capture: the first pass
draws its spraying errors from the capture's own spraying stream, further passes from streams
of their own, and the sensor noise is the capture's. Painting a capture's own trajectory with
its own paint therefore reproduces that capture (its truth and its clouds). A named
``stream`` is another painting session instead: every pass's spraying errors and the
sensor's noise come from streams of that name, independent of the capture's and of every
other stream, so two paintings share no luck (the closed loop paints its target and each
trajectory it scores on streams of their own). ``pattern`` is the booth's true gun for the new
passes (default the booth's usual one). The booth reads its truth here (it is the booth);
nothing in the core does.
"""
from __future__ import annotations

import json
import os
import tempfile
from dataclasses import asdict
from pathlib import Path

import numpy as np

from spcp._plumbing.errors import InputError
from spcp._plumbing.validate import MAX_SEED, input_stat
from spcp.booth import protocols
from spcp.booth.deposition import SprayPattern, realize
from spcp.booth.generate import (camera_json, check_painting, layer_thickness_um, npz_bytes,
                                 spraying, step_rng, surface_colors)
from spcp.booth.mesh import paint_mesh
from spcp.booth.paints import booth_paint
from spcp.booth.sensor import D435I, sense
from spcp.ingest.capture import CaptureMeta, load_capture, write_capture
from spcp.ingest.clouds import Cloud
from spcp.ingest.mesh import capture_mesh


def _truth(folder: Path, extra: tuple[str, ...] = ()) -> dict:
    path = folder / "truth.npz"
    try:
        input_stat(path, "the booth's truth.npz")
        with np.load(path, allow_pickle=False) as z:
            out = {k: np.asarray(z[k]) for k in ("surface_m", "normals", "pre_surface_m",
                                                 "pre_rgb", *extra)}
    except InputError:
        raise
    except Exception:  # noqa: BLE001 - any damage: a zip, a member's header, a pickle
        raise InputError(path, "no readable booth truth (surface_m, normals, pre_surface_m, pre_rgb); "
                               "booth paint needs a capture written by spcp booth") from None
    n_post, n_pre = len(out["surface_m"]), len(out["pre_surface_m"])
    for key, n in (("surface_m", n_post), ("normals", n_post), ("pre_surface_m", n_pre),
                   ("pre_rgb", n_pre)):
        a = out[key]
        if a.dtype.kind != "f" or a.shape != (n, 3) or n == 0 or not np.isfinite(a).all():
            raise InputError(path, f"damaged booth truth: {key} is not ({n}, 3) finite "
                                   f"numbers (shape {a.shape}, dtype {a.dtype})")
    if out["pre_rgb"].min() < 0 or out["pre_rgb"].max() > 1:
        raise InputError(path, "damaged booth truth: pre_rgb outside [0, 1]")
    return out


def _csv_bytes(traj) -> bytes:
    with tempfile.TemporaryDirectory() as d:
        p = Path(d) / "t.csv"
        traj.to_csv(p)
        return p.read_bytes()


def paint_capture(capture_dir: str | os.PathLike, trajectories: list, paints: list[str],
                  out_dir: str | os.PathLike, *, capture_id: str | None = None,
                  stream: str | None = None, pattern: SprayPattern | None = None) -> Path:
    """Spray trajectories in order on a booth capture's workpiece and write the new capture.

    Args:
        capture_dir: a booth capture folder (``spcp booth``; needs its ``truth.npz``).
        trajectories: the :class:`spcp.physics.trajectory.Trajectory` of each pass, in order.
        paints: the paint of each pass (palette names the booth knows).
        out_dir: the new capture folder (must not exist or be empty).
        capture_id: the new capture's id (default ``<id>+painted``).
        stream: None: the capture's own random streams (its own trajectory and paint
            reproduce it); a name: a painting session of its own (spraying errors and sensor
            noise independent of the capture's and of other names').
        pattern: the booth's true gun for these passes (default :class:`SprayPattern`).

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
    check_painting(trajectories, paints, out)
    cap = load_capture(folder)
    booth = (cap.meta.extra or {}).get("booth")
    if isinstance(booth, dict) and booth.get("group") == "mesh":
        # a mesh part (spcp.booth.mesh): its own mesh, scans and streams, repainted bare
        mesh = capture_mesh(folder, cap.meta.extra)
        if mesh is None:
            raise InputError(folder / "capture.json", "a mesh booth capture without its "
                                                      "'workpiece' mesh")
        if pattern is not None:
            raise InputError("pattern", "a mesh part is sprayed by the booth's usual gun only")
        t = _truth(folder, ("pre_normals",))
        return paint_mesh(mesh, trajectories, paints, out,
                          coat=str(booth.get("coat", "white")), seed=int(booth.get("seed", 0)),
                          points=int(booth.get("points", 6000)),
                          capture_id=capture_id or f"{cap.meta.id}+painted",
                          stream_id=str(booth.get("streams", cap.meta.id))
                          + ("" if stream is None else f"/{stream}"),
                          surfaces=(t["pre_surface_m"], t["pre_normals"], t["surface_m"],
                                    t["normals"]))
    if not isinstance(booth, dict) or booth.get("group") not in protocols.GROUPS:
        raise InputError(folder / "capture.json", "not a booth capture (no 'booth' entry)")
    if booth.get("rig") == "real":
        raise InputError(folder / "capture.json", "a real-rig capture (spcp booth --rig real): "
                                                  "booth paint sprays the ideal rig's "
                                                  "captures only")
    for p in paints:
        booth_paint(p)  # InputError for a paint the booth has no spectrum for
    truth = _truth(folder)
    seed = booth.get("seed", 0)
    if isinstance(seed, bool) or not isinstance(seed, int) or not 0 <= seed <= MAX_SEED:
        raise InputError(folder / "capture.json", f"booth seed must be a whole number in "
                                                  f"[0, {MAX_SEED}], got {seed!r}")
    by_id = {s.id: s for s in protocols.steps(booth["group"])}
    if cap.meta.id not in by_id:
        raise InputError(folder / "capture.json", f"capture id {cap.meta.id!r} is not a step "
                                                  f"of booth group {booth['group']}")
    step = by_id[cap.meta.id]
    work = protocols.workpiece(step.group)
    below = [spraying(by_id[i], work, seed) for i in step.below]
    session = step.id if stream is None else f"{step.id}/{stream}"

    def spray_stream(j: int) -> str:  # the capture's own first pass, unless a session is named
        return step.id if j == 0 and stream is None else f"{session}/pass{j + 1}"

    new = [realize(p, tr, step_rng(seed, "spray", spray_stream(j)), pattern)
           for j, (p, tr) in enumerate(zip(paints, trajectories))]
    pre_s, post_s, post_n = truth["pre_surface_m"], truth["surface_m"], truth["normals"]
    pre_rgb = truth["pre_rgb"]  # the workpiece before painting: unchanged
    thick = layer_thickness_um(below + new, post_s, post_n)
    base_rgb = surface_colors(step.coat, below, thick)
    painted_rgb = surface_colors(step.coat, below + new, thick)
    noise = step_rng(seed, "sense", session)
    pre_pts, pre8 = sense(D435I, pre_s, pre_rgb, noise)
    post_pts, post8 = sense(D435I, post_s, painted_rgb, noise)
    layers = thick[:, len(below):]
    arrays = {"thickness_um": layers.sum(axis=1), "layers_um": layers,
              "painted_rgb": painted_rgb, "base_rgb": base_rgb, "surface_m": post_s,
              "normals": post_n, "pre_rgb": pre_rgb, "pre_surface_m": pre_s,
              "flow_factor": np.float64(new[0].flow_factor), "offset_m": new[0].offset_m,
              "tilt": new[0].tilt}
    if pattern is not None:   # the answer sheet says which gun made it (scoring only)
        arrays["spray_pattern"] = np.array(json.dumps(asdict(pattern), sort_keys=True))
    extra_files = {"truth.npz": npz_bytes(arrays)}
    for j, tr in enumerate(trajectories[1:], start=2):
        extra_files[f"trajectory_pass{j}.csv"] = _csv_bytes(tr)
    meta = CaptureMeta(id=capture_id or f"{cap.meta.id}+painted", paint=paints[-1],
                       base=cap.meta.base, gun=cap.meta.gun,
                       extra={"camera": camera_json(D435I),
                              "booth": {**booth, "truth": "truth.npz",
                                        "painted_from": cap.meta.id, "paints": list(paints),
                                        "passes": len(paints),
                                        **({} if stream is None else {"stream": stream})}})
    return write_capture(out, meta, Cloud(pre_pts, pre8 / 255.0), Cloud(post_pts, post8 / 255.0),
                         trajectories[0], extra_files=extra_files)
