"""The ``spcp-capture/1`` folder: colored point clouds before and after one spraying.

A capture is a folder holding ``capture.json`` (paint, base, calibrated gun), ``pre.*`` and
``post.*`` (colored point clouds in one camera frame, metres) and ``trajectory.csv`` (the timed
nozzle poses). The format is described in ``docs/capture-format.md``.

Clouds load from anything open3d reads (``.ply``, ``.pcd``, ``.xyzrgb``, ``.pts``) and from a
RealSense ``.bag`` (the first frame, back-projected with the intrinsics recorded in the bag).
A PLY whose points lie behind the camera (``z < 0``), as librealsense's exporter writes them
since SDK 2.19, is turned back into the camera frame.
"""
from __future__ import annotations

import json
import os
import shutil
import tempfile
from dataclasses import dataclass, field
from pathlib import Path

from spcp._plumbing.errors import InputError
from spcp._plumbing.fileio import (current_umask, remove_empty_folders, write_bytes,
                                   write_text)
from spcp._plumbing.validate import describe_os_error, read_json
from spcp.ingest.clouds import CLOUD_SUFFIXES, Cloud, load_cloud, save_cloud
from spcp.ingest.palette import Palette, load_palette
from spcp.physics.guns import Gun, gun_from_dict, gun_to_dict
from spcp.physics.trajectory import Trajectory

FORMAT = "spcp-capture/1"


_RESERVED = ("format", "id", "paint", "base", "gun")


@dataclass(frozen=True)
class CaptureMeta:
    """The contents of ``capture.json``.

    Attributes:
        id: the capture's name.
        paint: palette name of the sprayed paint.
        base: free text describing the unpainted surface.
        gun: the spray cone as calibrated (``spcp.physics.deposition`` gun).
        extra: every other key of ``capture.json`` (``camera``, ``notes``, ...), kept as read.
    """

    id: str
    paint: str
    base: str
    gun: Gun
    extra: dict = field(default_factory=dict)


@dataclass(frozen=True)
class Capture:
    """One loaded and validated capture folder."""

    path: Path
    meta: CaptureMeta
    pre: Cloud
    post: Cloud
    trajectory: Trajectory


# --------------------------------------------------------------------------- capture.json
def _parse_meta(path: Path, palette: Palette) -> CaptureMeta:
    doc = read_json(path, what="a capture.json file")
    if not isinstance(doc, dict):
        raise InputError(path, "expected a JSON object")
    if doc.get("format") != FORMAT:
        raise InputError(path, f"'format' must be \"{FORMAT}\" (found {doc.get('format')!r})")
    for key in ("id", "paint", "base"):
        if not isinstance(doc.get(key), str) or (key != "base" and not doc[key].strip()):
            raise InputError(path, f"'{key}' must be a non-empty string")
    if not isinstance(doc.get("gun"), dict):
        raise InputError(path, "'gun' must be an object "
                               "({\"model\": \"beta\", \"rate_um_s\": ..., ...})")
    palette.code(doc["paint"], source=path)
    gun = gun_from_dict(doc["gun"], source=path)
    extra = {k: v for k, v in doc.items() if k not in _RESERVED}
    return CaptureMeta(id=doc["id"], paint=doc["paint"].strip().lower(), base=doc["base"],
                       gun=gun, extra=extra)


def meta_to_json(meta: CaptureMeta) -> str:
    """The ``capture.json`` text of ``meta`` (reserved keys first, then ``extra``)."""
    clash = sorted(set(meta.extra) & set(_RESERVED))
    if clash:
        raise ValueError(f"extra keys clash with reserved capture.json keys: {clash}")
    doc = {"format": FORMAT, "id": meta.id, "paint": meta.paint, "base": meta.base,
           "gun": gun_to_dict(meta.gun), **meta.extra}
    return json.dumps(doc, indent=2) + "\n"


def find_cloud(folder: str | os.PathLike, stem: str) -> Path:
    """The one file ``<stem>.<suffix>`` of a capture folder (suffix in CLOUD_SUFFIXES)."""
    folder = Path(folder)
    try:
        found = sorted(p for p in folder.iterdir() if p.stem == stem
                       and p.suffix.lower() in CLOUD_SUFFIXES and p.is_file())
    except OSError as e:
        raise InputError(folder, f"cannot list the capture folder ({describe_os_error(e)})") \
            from None
    if not found:
        raise InputError(folder / f"{stem}.ply", f"no such file (capture needs {stem}.ply, "
                                                 f"{stem}.pcd or {stem}.bag)")
    if len(found) > 1:
        raise InputError(folder, f"more than one {stem} cloud: "
                                 f"{', '.join(p.name for p in found)}")
    return found[0]


def load_capture(folder: str | os.PathLike, palette: Palette | None = None) -> Capture:
    """Load and validate a ``spcp-capture/1`` folder.

    Args:
        folder: the capture folder.
        palette: paint registry to check ``paint`` against (default palette if None).

    Raises:
        InputError: naming the offending file: missing folder or file, bad ``capture.json``
            (format, keys, unknown paint, gun), bad clouds, bad ``trajectory.csv``.
    """
    folder = Path(folder)
    if not folder.exists():
        raise InputError(folder, "no such capture folder")
    if not folder.is_dir():
        raise InputError(folder, "not a folder (a capture is a folder with capture.json)")
    meta = _parse_meta(folder / "capture.json", palette or load_palette())
    pre = load_cloud(find_cloud(folder, "pre"))
    post = load_cloud(find_cloud(folder, "post"))
    traj_path = folder / "trajectory.csv"
    if not traj_path.is_file():
        raise InputError(traj_path, "no such file")
    trajectory = Trajectory.from_csv(traj_path)
    return Capture(path=folder, meta=meta, pre=pre, post=post, trajectory=trajectory)


def write_capture(folder: str | os.PathLike, meta: CaptureMeta, pre: Cloud, post: Cloud,
                  trajectory: Trajectory, *, extra_files: dict[str, bytes] | None = None
                  ) -> Path:
    """Write a ``spcp-capture/1`` folder, all at once.

    The files are written into a hidden sibling folder that is renamed onto ``folder`` at
    the end, so a failure leaves no half capture behind.

    Args:
        folder: the capture folder to create (it may exist only if empty).
        meta: written as ``capture.json``.
        pre, post: written as ``pre.ply`` and ``post.ply`` (:func:`save_cloud`).
        trajectory: written as ``trajectory.csv``.
        extra_files: more files for the folder, name -> bytes (e.g. ``truth.npz``).

    Returns:
        The folder's path.

    Raises:
        InputError: if ``folder`` exists and is not empty (a capture is never overwritten),
            or an extra file name would replace a capture file or leave the folder.
    """
    folder = Path(folder)
    extra_files = dict(extra_files or {})
    if folder.exists() and (not folder.is_dir() or any(folder.iterdir())):
        raise InputError(folder, "already exists; a capture is never overwritten")
    reserved = {"capture.json", "pre.ply", "post.ply", "trajectory.csv"}
    for name in extra_files:
        if name in reserved or Path(name).name != name or name.startswith("."):
            raise InputError(name, "not allowed as an extra file name in a capture")
    text = meta_to_json(meta)
    created = [p for p in (folder.parent, *folder.parent.parents) if not p.exists()]
    try:
        folder.parent.mkdir(parents=True, exist_ok=True)
        staging = Path(tempfile.mkdtemp(prefix=f".{folder.name}.", suffix=".part",
                                        dir=folder.parent))
    except OSError as e:
        remove_empty_folders(created)
        raise InputError(folder, f"cannot write ({describe_os_error(e)})") from None
    try:
        write_text(staging / "capture.json", text)
        save_cloud(staging / "pre.ply", pre)
        save_cloud(staging / "post.ply", post)
        trajectory.to_csv(staging / "trajectory.csv")
        for name, data in extra_files.items():
            write_bytes(staging / name, data)
        os.chmod(staging, 0o777 & ~current_umask())  # mkdtemp's 0700 otherwise: as mkdir would make it
        if folder.exists():
            folder.rmdir()  # empty, checked above
        os.rename(staging, folder)
    except BaseException as e:
        shutil.rmtree(staging, ignore_errors=True)
        remove_empty_folders(created)
        if isinstance(e, InputError) and e.path and e.path.startswith(str(staging)):
            # name the capture folder asked for, not the staging folder
            raise InputError(str(folder) + e.path[len(str(staging)):], e.problem) from None
        if isinstance(e, OSError):
            raise InputError(folder, f"cannot write ({describe_os_error(e)})") from None
        raise
    return folder

