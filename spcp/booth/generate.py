"""Run a protocol in the booth and write its captures (``spcp-capture/1`` + ``truth.npz``).

For each step: realize its spraying (and those below it) with the true deposition, scan the
part before and after with the sensor, render the noiseless colors at the scanned surface
points (Kubelka-Munk layers over the base coat), add the sensor's noise, and write the capture
with the nominal gun in ``capture.json`` and the ground truth beside it in ``truth.npz``.

Every random draw comes from a stream seeded by (seed, what, step id), so a capture is the
same whether it is written alone (``only=``) or with its whole group, and the same seed gives
byte-identical files.
"""
from __future__ import annotations

import csv
import io
import json
import os
import zipfile
import zlib
from dataclasses import asdict, dataclass
from collections.abc import Sequence
from pathlib import Path

import numpy as np

from spcp._plumbing.errors import InputError
from spcp._plumbing.fileio import atomic_path
from spcp._plumbing.progress import pbar
from spcp.booth import protocols, spectra
from spcp.booth.deposition import Sight, Spraying, SprayPattern, realize, true_thickness_um
from spcp.booth.paints import booth_paint
from spcp.booth.render import render_srgb
from spcp.booth.rig import RealRig, apply_gains, exposure_gains, moved_workpiece, part_motion, \
    sense_frames
from spcp.booth.sensor import D435I, Camera, grid_step_px, raycasting_scene, scan, sense
from spcp.booth.workpieces import Workpiece
from spcp.ingest.capture import CaptureMeta, write_capture
from spcp.ingest.clouds import Cloud

#: Default points per capture (about what the camera sees of the part at this pitch).
DEFAULT_POINTS = {"A": 6000, "B": 6000, "C": 6000, "lure": 8000}
#: Most points per capture (a grid finer than the camera's pixels already at about 300,000).
MAX_POINTS = 1_000_000
#: Below this true thickness (um) a point counts as unpainted (for IoU and figures).
PAINTED_EPS_UM = 0.01
INDEX_COLUMNS = ("id", "base", "paint", "height_cm", "folder")


def step_rng(seed: int, what: str, step_id: str) -> np.random.Generator:
    """The random stream of one part (``what``: spray, pre, post, sense) of one protocol step:
    independent of every other step and part, so a capture is the same whichever others are
    written."""
    key = [int(seed), zlib.crc32(what.encode()), zlib.crc32(step_id.encode())]
    return np.random.default_rng(np.random.SeedSequence(key))


def spraying(step: protocols.Step, work: Workpiece, seed: int,
             pattern: SprayPattern | None = None) -> Spraying:
    """The realized (true) spraying of a protocol step (with ``pattern``, default the booth's
    own gun :class:`~spcp.booth.deposition.SprayPattern`)."""
    return realize(step.paint, protocols.trajectory(step, work), step_rng(seed, "spray", step.id),
                   pattern)


def layer_thickness_um(sprayings: list[Spraying], points_m: np.ndarray, normals: np.ndarray,
                       *, sight: Sight | None = None) -> np.ndarray:
    """(N, L) true film thickness of each of L sprayings at surface points, um (``sight``:
    a line-of-sight test, :func:`spcp.booth.deposition.true_thickness_um`)."""
    cols = [true_thickness_um(s, points_m, normals, sight=sight) for s in sprayings]
    return np.column_stack(cols) if cols else np.zeros((len(points_m), 0))


def surface_colors(coat: str, sprayings: list[Spraying], thickness_um: np.ndarray
                   ) -> np.ndarray:
    """Noiseless sRGB of a part's surface points after some sprayings.

    Args:
        coat: base coat name (``spectra.base_coat``).
        sprayings: the sprayings in order, bottom first (L of them; only their paints are
            used here).
        thickness_um: (N, >= L) true film thickness of each spraying, um
            (:func:`layer_thickness_um`); columns past L are ignored.
    Returns:
        (N, 3) float64 sRGB in [0, 1].
    """
    n = len(thickness_um)
    layers = [(booth_paint(s.paint), thickness_um[:, i]) for i, s in enumerate(sprayings)]
    rgb = render_srgb(spectra.base_coat(coat), layers)
    return np.broadcast_to(rgb, (n, 3)).copy() if rgb.shape[0] != n else rgb


@dataclass(frozen=True)
class Shot:
    """One simulated capture before it is written.

    Attributes:
        step: the protocol step.
        spraying: its realized spraying.
        pre_points_m, post_points_m: (N, 3), (N', 3) measured points, m.
        pre_rgb8, post_rgb8: (N, 3), (N', 3) uint8 measured colors.
        truth: arrays for ``truth.npz`` (see :func:`simulate_step`).
        pre_frames, post_frames: with a real rig, the frames the camera recorded (then the
            single-frame arrays above are empty).
    """

    step: protocols.Step
    spraying: Spraying
    pre_points_m: np.ndarray
    pre_rgb8: np.ndarray
    post_points_m: np.ndarray
    post_rgb8: np.ndarray
    truth: dict
    pre_frames: list[Cloud] | None = None
    post_frames: list[Cloud] | None = None


def simulate_step(step: protocols.Step, work: Workpiece, step_px: float, *, seed: int = 0,
                  camera: Camera = D435I, scene=None,
                  pattern: SprayPattern | None = None, rig: RealRig | None = None) -> Shot:
    """Spray one protocol step and capture the part before and after.

    ``pattern`` is the true gun of this step's spraying and of those below it (None: the
    booth's default :class:`~spcp.booth.deposition.SprayPattern`).

    ``truth`` holds, per post point in file order: ``thickness_um`` (N',) this spraying's
    true film, ``painted_rgb`` (N', 3) and ``base_rgb`` (N', 3) noiseless colors after and
    before it, ``surface_m`` (N', 3) the true surface point, ``normals`` (N', 3); per pre
    point ``pre_rgb`` (N, 3) and ``pre_surface_m`` (N, 3); and this spraying's realized errors
    ``flow_factor`` (), ``offset_m`` (3,), ``tilt`` (3, 3); with a non-default ``pattern``
    also ``spray_pattern``, its fields as a JSON string (absent by default, so that the
    default captures keep their bytes).
    """
    by_id = {s.id: s for s in protocols.steps(step.group)}
    below = [spraying(by_id[i], work, seed, pattern) for i in step.below]
    this = spraying(step, work, seed, pattern)
    if rig is not None:
        return _real_rig_step(step, work, step_px, seed, camera, scene, pattern, rig, below,
                              this)
    pre = scan(camera, work, step_px, step_rng(seed, "pre", step.id), scene)
    post = scan(camera, work, step_px, step_rng(seed, "post", step.id), scene)
    pre_rgb = surface_colors(step.coat, below,
                             layer_thickness_um(below, pre.surface_m, pre.normals))
    thick = layer_thickness_um(below + [this], post.surface_m, post.normals)
    base_rgb = surface_colors(step.coat, below, thick)
    painted_rgb = surface_colors(step.coat, below + [this], thick)
    noise = step_rng(seed, "sense", step.id)
    pre_pts, pre8 = sense(camera, pre.surface_m, pre_rgb, noise)
    post_pts, post8 = sense(camera, post.surface_m, painted_rgb, noise)
    truth = {"thickness_um": thick[:, -1], "painted_rgb": painted_rgb, "base_rgb": base_rgb,
             "surface_m": post.surface_m, "normals": post.normals, "pre_rgb": pre_rgb,
             "pre_surface_m": pre.surface_m, "flow_factor": np.float64(this.flow_factor),
             "offset_m": this.offset_m, "tilt": this.tilt}
    if pattern is not None:   # the answer sheet says which gun made it (scoring only)
        truth["spray_pattern"] = np.array(json.dumps(asdict(pattern), sort_keys=True))
    return Shot(step, this, pre_pts, pre8, post_pts, post8, truth)


def _real_rig_step(step: protocols.Step, work: Workpiece, step_px: float, seed: int,
                   camera: Camera, scene, pattern: SprayPattern | None, rig: RealRig,
                   below: list[Spraying], this: Spraying) -> Shot:
    """:func:`simulate_step` on a real rig (:mod:`spcp.booth.rig`): the part sprayed where
    the pre capture sees it, then moved; the post capture re-exposed; frames of D435 noise."""
    motion = step_rng(seed, "rig", step.id)
    rot, trans = part_motion(rig, work, motion)
    gains = exposure_gains(rig, motion)
    moved = moved_workpiece(work, rot, trans)
    pre = scan(camera, work, step_px, step_rng(seed, "pre", step.id), scene)
    post = scan(camera, moved, step_px, step_rng(seed, "post", step.id),
                raycasting_scene(moved))
    part_m = (post.surface_m - trans) @ rot          # where each post pixel's point was sprayed
    part_n = post.normals @ rot
    pre_rgb = surface_colors(step.coat, below,
                             layer_thickness_um(below, pre.surface_m, pre.normals))
    thick = layer_thickness_um(below + [this], part_m, part_n)
    base_rgb = surface_colors(step.coat, below, thick)
    painted_rgb = surface_colors(step.coat, below + [this], thick)
    noise = step_rng(seed, "sense", step.id)
    pre_frames = sense_frames(rig, camera, pre, pre_rgb, step_px, noise)
    post_frames = sense_frames(rig, camera, post, apply_gains(painted_rgb, gains), step_px,
                               noise)
    truth = {"thickness_um": thick[:, -1], "painted_rgb": painted_rgb, "base_rgb": base_rgb,
             "surface_m": post.surface_m, "part_m": part_m, "normals": post.normals,
             "pre_rgb": pre_rgb, "pre_surface_m": pre.surface_m,
             "flow_factor": np.float64(this.flow_factor), "offset_m": this.offset_m,
             "tilt": this.tilt, "rig_rotation": rot, "rig_translation_m": trans,
             "rig_gains": gains, "rig": np.array(rig.to_json())}
    if pattern is not None:
        truth["spray_pattern"] = np.array(json.dumps(asdict(pattern), sort_keys=True))
    empty = np.zeros((0, 3))
    return Shot(step, this, empty, empty.astype(np.uint8), empty, empty.astype(np.uint8),
                truth, pre_frames, post_frames)


def npz_bytes(arrays: dict[str, np.ndarray]) -> bytes:
    """An ``.npz`` (readable by ``np.load``) with fixed zip timestamps: same arrays, same bytes.

    ``np.savez`` stamps each member with the current time, which would make two runs with the
    same seed differ.
    """
    buf = io.BytesIO()
    with zipfile.ZipFile(buf, "w", compression=zipfile.ZIP_DEFLATED) as zf:
        for name in sorted(arrays):
            member = io.BytesIO()
            np.lib.format.write_array(member, np.ascontiguousarray(arrays[name]),
                                      allow_pickle=False)
            info = zipfile.ZipInfo(f"{name}.npy", date_time=(1980, 1, 1, 0, 0, 0))
            info.compress_type = zipfile.ZIP_DEFLATED
            info.external_attr = 0o644 << 16
            zf.writestr(info, member.getvalue())
    return buf.getvalue()


def camera_json(camera: Camera) -> dict:
    """capture.json's ``"camera"`` entry (model name and pinhole intrinsics)."""
    return {"model": "virtual D435i (spcp booth)", "width": camera.width,
            "height": camera.height, "fx": camera.fx, "fy": camera.fy, "cx": camera.cx,
            "cy": camera.cy}


def write_shot(shot: Shot, folder: Path, *, seed: int, camera: Camera = D435I) -> Path:
    """Write a simulated capture as a ``spcp-capture/1`` folder with ``truth.npz`` (a real
    rig's as frames ``pre.000.ply``, ...)."""
    st = shot.step
    extra: dict = {"camera": camera_json(camera),
                   "booth": {"group": st.group, "experiment": st.experiment,
                             "height_cm": st.height_cm, "coat": st.coat,
                             "below": list(st.below), "seed": int(seed),
                             "truth": "truth.npz"}}
    if shot.pre_frames is not None:
        extra["camera"]["frames"] = len(shot.pre_frames)
        extra["booth"]["rig"] = "real"
    if st.below:
        # what any rig knows: which of its sprayings lie under this one (Fig. 7's gradient);
        # the dataset keeps only the overlap from it (spcp.ingest.dataset.layers_below)
        extra["layers_below"] = list(st.below)
    meta = CaptureMeta(id=st.id, paint=st.paint, base=st.base,
                       gun=protocols.nominal_gun(st.height_cm / 100.0), extra=extra)
    pre: Cloud | list[Cloud] = Cloud(shot.pre_points_m, shot.pre_rgb8 / 255.0)
    post: Cloud | list[Cloud] = Cloud(shot.post_points_m, shot.post_rgb8 / 255.0)
    if shot.pre_frames is not None and shot.post_frames is not None:
        pre, post = shot.pre_frames, shot.post_frames
    return write_capture(folder, meta, pre, post, shot.spraying.trajectory,
                         extra_files={"truth.npz": npz_bytes(shot.truth)})


def _select(group: str, only) -> list[protocols.Step]:
    all_steps = protocols.steps(group)
    if only is None:
        return all_steps
    wanted = [str(o).strip() for o in only if str(o).strip()]
    if not wanted:
        raise InputError("only", "no capture ids given")
    known = {s.id for s in all_steps} | {s.experiment for s in all_steps}
    unknown = [o for o in wanted if o not in known]
    if unknown:
        raise InputError("only", f"unknown capture id(s) {', '.join(unknown)} for group "
                                 f"{group} (e.g. {all_steps[0].id})")
    return [s for s in all_steps if s.id in wanted or s.experiment in wanted]


def _index_rows(path: Path) -> list[dict]:
    """The rows of an existing ``index.csv`` that ``spcp booth`` wrote; InputError for any
    other file there (the booth never rewrites a file it did not write)."""
    if not os.path.lexists(path):
        return []
    refuse = "; refusing to rewrite it (move it or write the captures to another folder)"
    if path.is_symlink() or not path.is_file():
        raise InputError(path, f"is not a file spcp booth wrote{refuse}")
    try:
        data = path.read_bytes()
        text = data.decode("utf-8")
    except UnicodeDecodeError:
        raise InputError(path, f"is not UTF-8 text, so not an index spcp booth wrote{refuse}") \
            from None
    except OSError as e:
        raise InputError(path, f"cannot read ({e.strerror or type(e).__name__}){refuse}") \
            from None
    rows = list(csv.reader(io.StringIO(text, newline="")))
    header = ",".join(INDEX_COLUMNS)
    if not text.startswith(header + "\n") or not rows or tuple(rows[0]) != INDEX_COLUMNS \
            or any(len(r) != len(INDEX_COLUMNS) for r in rows[1:]) or not text.endswith("\n"):
        raise InputError(path, f"is not an index spcp booth wrote (its header is not "
                               f"{header!r}, or a row has another number of fields){refuse}")
    return [dict(zip(INDEX_COLUMNS, r)) for r in rows[1:]]


def _write_index(out_dir: Path, rows: list[dict]) -> None:
    """Add ``rows`` to ``out_dir/index.csv`` (a row of the same id is replaced)."""
    path = out_dir / "index.csv"
    old = _index_rows(path)
    new_ids = {r["id"] for r in rows}
    merged = [r for r in old if r.get("id") not in new_ids] + rows
    with atomic_path(path) as tmp, open(tmp, "w", newline="", encoding="utf-8") as f:
        w = csv.DictWriter(f, fieldnames=INDEX_COLUMNS, lineterminator="\n",
                           extrasaction="ignore")
        w.writeheader()
        w.writerows(merged)


def write_group(group: str, out_dir: str | os.PathLike, *, seed: int = 0,
                points: int | None = None, only: list[str] | None = None,
                pattern: SprayPattern | None = None, rig: RealRig | None = None
                ) -> list[Path]:
    """Run a protocol in the booth and write one capture folder per spraying step.

    Args:
        group: ``"A"`` (Table 1), ``"B"`` (Table 2) or ``"lure"`` (Fig. 14).
        out_dir: folder for the captures (``out_dir/<id>/``) and ``index.csv``
            (id, base, paint, height_cm, folder); an existing index is extended.
        seed: random seed; the same seed gives byte-identical captures.
        points: points per capture (about; default :data:`DEFAULT_POINTS`).
        only: capture ids (``1-7``, ``2-3b``) or experiment ids (``2-3``: both its steps)
            to write instead of the whole protocol.
        pattern: the booth's true gun for every spraying (None: the default
            :class:`~spcp.booth.deposition.SprayPattern`, the gun of every capture the project
            ships); another one makes captures whose true profile the simulation does not
            share (benchmarks/bench_heldout.py). It is recorded only in ``truth.npz``.
        rig: None (the booth's ideal rig: part still, one exposure, one frame) or a
            :class:`~spcp.booth.rig.RealRig`: the part moved between the captures, the post
            capture re-exposed, D435 depth noise and holes, several frames
            (:mod:`spcp.booth.rig`). Its draws come from their own stream, so the spraying
            is the same as without it.
    Returns:
        The capture folders written, in protocol order.
    Raises:
        InputError: unknown group or id, an empty ``only``, a bad point count or seed, or a
            capture folder that already exists (checked for all before anything is written).
    """
    if group not in protocols.GROUPS:
        raise InputError("group", f"unknown booth group '{group}' "
                                  f"(use one of {', '.join(protocols.GROUPS)})")
    n = DEFAULT_POINTS[group] if points is None else points
    if isinstance(n, bool) or not isinstance(n, (int, np.integer)) or not 10 <= n <= MAX_POINTS:
        raise InputError("points", f"must be an integer from 10 to {MAX_POINTS}, got {points!r}")
    if isinstance(seed, bool) or not isinstance(seed, (int, np.integer)) or seed < 0:
        raise InputError("seed", f"must be a non-negative integer, got {seed!r}")
    out = Path(out_dir)
    if out.exists() and not out.is_dir():
        raise InputError(out, "not a folder")
    todo = _select(group, only)
    for st in todo:
        if os.path.lexists(out / st.id):
            raise InputError(out / st.id, "capture folder already exists; "
                                          "a capture is never overwritten")
    _index_rows(out / "index.csv")  # before anything is written: an index not ours is refused
    try:
        out.mkdir(parents=True, exist_ok=True)
    except OSError as e:
        raise InputError(out, f"cannot create the folder ({e.strerror or e})") from None
    work = protocols.workpiece(group)
    step_px = grid_step_px(D435I, work, int(n))
    scene = raycasting_scene(work)
    written = []
    for st in pbar(todo, total=len(todo), desc=f"booth {group}"):
        shot = simulate_step(st, work, step_px, seed=seed, scene=scene, pattern=pattern,
                             rig=rig)
        written.append(write_shot(shot, out / st.id, seed=seed))
        # After each capture, so that the index lists exactly the captures that exist.
        _write_index(out, [{"id": st.id, "base": st.base, "paint": st.paint,
                            "height_cm": f"{st.height_cm:g}", "folder": st.id}])
    return written


def check_painting(trajectories: Sequence, paints: Sequence[str], out: Path) -> None:
    """One paint per trajectory, and an output folder that is new or empty (a painting of the
    booth's: spcp.booth.paint, spcp.booth.mesh).

    Raises:
        InputError: the counts differ or are zero, or ``out`` exists and is not empty.
    """
    if len(trajectories) != len(paints) or not paints:
        raise InputError("paints", f"give one paint per trajectory ({len(trajectories)} "
                                   f"trajectories, {len(paints)} paints)")
    if out.exists() and (not out.is_dir() or any(out.iterdir())):
        raise InputError(out, "already exists; a capture is never overwritten")
