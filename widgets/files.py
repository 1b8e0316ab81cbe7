"""The editor's files: trajectories out and in, and parts (a capture or a cloud file) in.

* Export formats are entries of :data:`EXPORT_FORMATS` (name -> :class:`ExportFormat`):
  ``trajectory.csv`` per pass with a ``.controls.json`` sidecar that keeps the exact decision
  vector (:func:`export_trajectory`), and robot programs (ABB RAPID, KUKA KRL, the
  ``spcp-robot-path/1`` JSON; :mod:`spcp.export`); another format is one more entry.
  Nothing is overwritten unless asked: :func:`free_target` picks the next free name.
* :func:`load_trajectory` reads a trajectory.csv back (its sidecar when present, else fitted).
* :func:`load_part` opens a workpiece: a capture folder (its *pre* cloud is the part, its
  *post* cloud the default target) or a cloud file with a target cloud.

Headless (no ipywidgets); the panel is :mod:`widgets.editor`.
"""
from __future__ import annotations

import json
import os
from dataclasses import dataclass
from pathlib import Path
from typing import Callable

import numpy as np

from spcp._plumbing.errors import InputError
from spcp._plumbing.fileio import write_text
from spcp.export import write_program
from spcp.ingest.capture import Capture, load_capture
from spcp.ingest.clouds import CLOUD_SUFFIXES, Cloud, load_cloud
from spcp.ingest.normals import estimate_normals
from spcp.physics.trajectory import Trajectory
from spcp.planning.case import Part
from spcp.planning.raster import pose_speeds_m_s
from widgets.state import EditorCase, EditState

CONTROLS_FORMAT = "spcp-controls/1"


# --------------------------------------------------------------------------------------------
# Names
# --------------------------------------------------------------------------------------------
def controls_path(csv_path: str | os.PathLike) -> Path:
    """The sidecar beside an exported trajectory.csv that keeps the exact decision vector."""
    p = Path(csv_path)
    return p.with_name(p.stem + ".controls.json")


def pass_path(target: str | os.PathLike, pass_index: int) -> Path:
    """The file of pass ``pass_index`` (0-based): the target itself for the first pass,
    ``<stem>_pass2<suffix>`` and so on for the others (as ``spcp optimize`` names them)."""
    p = Path(target)
    return p if pass_index == 0 else p.with_name(f"{p.stem}_pass{pass_index + 1}{p.suffix}")


def numbered(target: str | os.PathLike, n: int, sep: str = "-") -> Path:
    """``trajectory.csv`` -> ``trajectory-<n>.csv`` (n >= 2; n = 1 is the name itself)."""
    p = Path(target)
    return p if n <= 1 else p.with_name(f"{p.stem}{sep}{n}{p.suffix}")


# --------------------------------------------------------------------------------------------
# Export
# --------------------------------------------------------------------------------------------
@dataclass(frozen=True)
class ExportFormat:
    """One way to write the edited trajectory.

    Attributes:
        suffix: the file suffix the target gets (``.csv``).
        outputs: ``outputs(case, state, target)``: the files a write would create (checked
            against existing files before anything is written).
        write: ``write(case, state, target)``: writes them atomically and returns them; raises
            :class:`spcp._plumbing.errors.InputError` for a state it cannot write.
        sep: what joins a free name's number to the stem (``_`` where the name is a program
            identifier, as a KRL ``DEF``).
    """

    suffix: str
    outputs: Callable[[EditorCase, EditState, Path], list[Path]]
    write: Callable[[EditorCase, EditState, Path], list[Path]]
    sep: str = "-"


def _csv_outputs(case: EditorCase, state: EditState, target: Path) -> list[Path]:
    on = [t is not None for t in case.trajectories(state)]
    return [pass_path(target, j) for j in range(case.n_passes) if on[j]] + [controls_path(target)]


def _write_csv(case: EditorCase, state: EditState, target: Path) -> list[Path]:
    trajectories = case.trajectories(state)
    if all(t is None for t in trajectories):
        raise InputError(target, "the gun is never on (every confidence below 0.5); "
                                 "nothing to export")
    written = []
    for j, traj in enumerate(trajectories):
        if traj is not None:  # a pass whose gun never opens has no trajectory to write
            traj.to_csv(pass_path(target, j))
            written.append(pass_path(target, j))
    side = controls_path(target)
    write_text(side, json.dumps(
        {"format": CONTROLS_FORMAT, "paint": state.paints[0], "paints": list(state.paints),
         "n_control": case.n_control(0),
         "passes": [{"paint": p, "n_control": case.n_control(j),
                     "file": pass_path(target, j).name if trajectories[j] is not None else None}
                    for j, p in enumerate(state.paints)],
         "x": [float(v) for v in state.x]}, indent=1))
    return written + [side]


def _program_outputs(case: EditorCase, state: EditState, target: Path) -> list[Path]:
    on = [t is not None for t in case.trajectories(state)]
    return [pass_path(target, j) for j in range(case.n_passes) if on[j]]


def _program_writer(fmt: str) -> Callable[[EditorCase, EditState, Path], list[Path]]:
    """A writer of robot programs in ``fmt`` (:func:`spcp.export.write_program`): one program
    per pass whose gun opens, ``<stem>_pass2`` for the second, with the exporter's default
    frames and stand-off (``spcp export`` takes the robot's; :mod:`spcp.export.program`)."""

    def write(case: EditorCase, state: EditState, target: Path) -> list[Path]:
        trajectories = case.trajectories(state)
        if all(t is None for t in trajectories):
            raise InputError(target, "the gun is never on (every confidence below 0.5); "
                                     "nothing to export")
        return [write_program(t, pass_path(target, j), fmt)
                for j, t in enumerate(trajectories) if t is not None]

    return write


#: name -> format; the panel's format dropdown lists these (another format is one more entry)
EXPORT_FORMATS: dict[str, ExportFormat] = {
    "trajectory.csv": ExportFormat(".csv", _csv_outputs, _write_csv),
    "ABB RAPID (.mod)": ExportFormat(".mod", _program_outputs, _program_writer("rapid"), "_"),
    "KUKA KRL (.src)": ExportFormat(".src", _program_outputs, _program_writer("krl"), "_"),
    "robot path (.json)": ExportFormat(".json", _program_outputs, _program_writer("json")),
}


def _check_target(target: Path, fmt: ExportFormat) -> None:
    if target.suffix.lower() != fmt.suffix:
        raise InputError(target, f"export to a {fmt.suffix} file")
    if (target.parent / "capture.json").exists():
        raise InputError(target, "this folder is a capture; export somewhere else")


def free_target(case: EditorCase, state: EditState, target: str | os.PathLike,
                format_name: str = "trajectory.csv") -> Path:
    """``target`` when none of the files an export would write exists, else the first free
    ``<stem>-2``, ``<stem>-3``, ... (so a save never replaces an earlier one)."""
    fmt = EXPORT_FORMATS[format_name]
    for n in range(1, 10_000):
        cand = numbered(target, n, fmt.sep)
        if not any(p.exists() for p in fmt.outputs(case, state, cand)):
            return cand
    raise InputError(target, "no free file name left beside it")


def export_trajectory(case: EditorCase, state: EditState, target: str | os.PathLike, *,
                      format_name: str = "trajectory.csv", overwrite: bool = False) -> list[Path]:
    """Write the state in one of :data:`EXPORT_FORMATS`, atomically.

    Returns:
        The written files (for trajectory.csv: one CSV per pass whose gun opens, the first
        at ``target``, then the controls sidecar).

    Raises:
        InputError: the target is inside a capture folder (never overwrite a capture), has the
            wrong suffix, one of its files exists and ``overwrite`` is False, or the state
            cannot be written (the gun never opens).
    """
    fmt = EXPORT_FORMATS[format_name]
    target = Path(target)
    _check_target(target, fmt)
    if not overwrite:
        there = [p for p in fmt.outputs(case, state, target) if p.exists()]
        if there:
            raise InputError(there[0], "already exists (export under another name, or "
                                       "overwrite=True)")
    return fmt.write(case, state, target)


# --------------------------------------------------------------------------------------------
# Load a trajectory
# --------------------------------------------------------------------------------------------
def load_trajectory(case: EditorCase, source: str | os.PathLike,
                    paints: tuple[str, ...] | None = None) -> EditState:
    """A state from a trajectory.csv: its controls sidecar when present, else fitted.

    With the sidecar every pass comes back exactly. Without it, each pass whose file exists
    (``source``, ``<stem>_pass2.csv``, ...) is fitted: the nozzle height above the raster along
    each normal, the speed from the timing and the gun state, resampled to the raster by arc
    length, then least-squares control values through the path's interpolation weights; the
    other passes keep the case's initial values.

    Args:
        paints: the paints when the file does not say (default: the case's).

    Raises:
        InputError: unreadable file, or a trajectory that does not follow this raster.
    """
    source = Path(source)
    traj = Trajectory.from_csv(source)
    side = controls_path(source)
    obj = case.objective
    paints = tuple(paints or case.paints0)
    if side.exists():
        try:
            d = json.loads(side.read_text(encoding="utf-8"))
            x = np.asarray(d["x"], dtype=np.float64)
            names = tuple(d.get("paints") or [d.get("paint", paints[0])])
            ok = (d.get("format") == CONTROLS_FORMAT and x.shape == (obj.n_var,)
                  and len(names) == case.n_passes and all(isinstance(n, str) for n in names))
        except (ValueError, KeyError, TypeError):
            ok = False
        if not ok:
            raise InputError(side, f"not a {CONTROLS_FORMAT} file for {case.n_passes} pass(es) "
                             f"of {case.n_control(0)} control points")
        if not np.all(np.isfinite(x)):
            raise InputError(side, "control values are not finite")
        return EditState(np.clip(x, obj.xl, obj.xu), names)
    x = case.x0.copy()
    for j in range(case.n_passes):
        path = pass_path(source, j)
        if j == 0 or path.exists():
            t = traj if j == 0 else Trajectory.from_csv(path)
            sl = slice(case.offsets[j], case.offsets[j + 1])
            x[sl] = _fit_controls(case, j, t, path)
    if len(paints) != case.n_passes:
        raise InputError("paints", f"give one paint per pass ({case.n_passes})")
    return EditState(np.clip(x, obj.xl, obj.xu), paints)


def _fit_controls(case: EditorCase, pass_index: int, traj: Trajectory, source: Path
                  ) -> np.ndarray:
    path = case.path(pass_index)
    r = path.raster
    seg = np.linalg.norm(np.diff(traj.position_m, axis=0), axis=1)
    s = np.concatenate([[0.0], np.cumsum(seg)])
    if s[-1] <= 0:
        raise InputError(source, "the trajectory does not move")
    u = r.s_m / r.length_m * s[-1]  # raster arc length -> trajectory arc length
    pos = np.stack([np.interp(u, s, traj.position_m[:, i]) for i in range(3)], 1)
    t = np.interp(u, s, traj.t_s)
    on = traj.on[np.clip(np.searchsorted(s, u, side="right") - 1, 0, len(traj) - 1)]
    off = pos - r.anchor_m
    h = np.einsum("ij,ij->i", off, r.normal)
    lateral = np.linalg.norm(off - h[:, None] * r.normal, axis=1)
    if np.median(lateral) > 0.5 * max(np.median(np.abs(h)), 1e-3):
        raise InputError(source, "the trajectory does not follow this workpiece's raster")
    v = pose_speeds_m_s(pos, t, min_dt_s=1e-9)
    W = path.weights
    vals = [np.linalg.lstsq(W, y, rcond=None)[0] for y in (h, v, on.astype(float))]
    return np.concatenate(vals)


# --------------------------------------------------------------------------------------------
# Open a part
# --------------------------------------------------------------------------------------------
@dataclass(frozen=True)
class PartFiles:
    """A workpiece opened from files.

    Attributes:
        part: the points, normals (toward the camera) and base colors, thinned.
        target: the target cloud.
        name: for the panel's title.
        paint: the capture's paint (None for a cloud file).
        capture: the capture, when the part is one (its folder is ``capture.path``).
    """

    part: Part
    target: Cloud
    name: str
    paint: str | None = None
    capture: Capture | None = None


def _thin(cloud: Cloud, max_points: int) -> Cloud:
    """Every k-th point, evenly over the cloud, deterministic."""
    n = len(cloud)
    if n <= max_points:
        return cloud
    keep = np.unique(np.linspace(0, n - 1, int(max_points)).round().astype(np.int64))
    return Cloud(cloud.points_m[keep], cloud.colors[keep])


def _target_cloud(source: Path) -> Cloud:
    if source.is_dir():
        return load_capture(source).post
    return load_cloud(source)


def load_part(source: str | os.PathLike, target: str | os.PathLike | None = None, *,
              max_points: int = 20000) -> PartFiles:
    """Open a workpiece from a capture folder or a cloud file.

    Args:
        source: a ``spcp-capture/1`` folder (the part is its *pre* cloud, before painting) or
            a colored cloud file (``.ply``, ``.pcd``, ``.bag``, ...; its colors are the base).
        target: the target: a cloud file or a capture folder (its *post* cloud). Default for
            a capture: its own *post* cloud (paint it as the capture shows); a cloud file
            needs one.
        max_points: thin the part to at most this many points (evenly, deterministic).

    Raises:
        InputError: missing or bad files, a cloud file without a target.
    """
    source = Path(source)
    if source.is_dir():
        cap = load_capture(source)
        cloud, paint, name = cap.pre, cap.meta.paint, f"capture {cap.meta.id}"
        want = cap.post if target is None or str(target) == "" else _target_cloud(Path(target))
    else:
        if not source.exists():
            raise InputError(source, "no such capture folder or cloud file")
        if source.suffix.lower() not in CLOUD_SUFFIXES:
            raise InputError(source, f"not a capture folder or a cloud file "
                                     f"({', '.join(CLOUD_SUFFIXES)})")
        if target is None or str(target) == "":
            raise InputError("target", f"a cloud file ({source.name}) needs a target cloud "
                                       "(or open a capture folder)")
        cap, cloud, paint, name = None, load_cloud(source), None, source.name
        want = _target_cloud(Path(target))
    cloud = _thin(cloud, max_points)
    part = Part(cloud.points_m, estimate_normals(cloud.points_m, toward=(0.0, 0.0, 0.0)),
                cloud.colors)
    return PartFiles(part, want, name, paint, cap)
