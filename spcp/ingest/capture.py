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
from typing import Protocol

from spcp._plumbing.errors import InputError
from spcp._plumbing.fileio import (current_umask, remove_empty_folders, write_bytes,
                                   write_text)
from spcp._plumbing.validate import describe_os_error, read_json
from spcp.ingest.clouds import CLOUD_SUFFIXES, Cloud, load_cloud_frames, save_cloud
from spcp.ingest.frames import DEFAULT_FRAMES, FrameStats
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


class RigRecord(Protocol):
    """What :func:`spcp.ingest.rig.check_capture` leaves on a capture (its ``RigCheck``)."""

    @property
    def changed(self) -> bool: ...

    def to_dict(self) -> dict: ...


@dataclass(frozen=True)
class Capture:
    """One loaded and validated capture folder.

    ``frames`` says, per cloud (``"pre"``, ``"post"``), how many frames were averaged into it
    and what noise they showed (:class:`~spcp.ingest.frames.FrameStats`); ``rig`` is set by
    :func:`spcp.ingest.rig.check_capture` once the post cloud is registered onto the pre cloud
    and its exposure corrected (a :class:`~spcp.ingest.rig.RigCheck`).
    """

    path: Path
    meta: CaptureMeta
    pre: Cloud
    post: Cloud
    trajectory: Trajectory
    frames: dict[str, FrameStats] = field(default_factory=dict)
    rig: RigRecord | None = None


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
    found = find_frames(folder, stem)
    if len(found) > 1:
        raise InputError(folder, f"{stem} is recorded as {len(found)} frames "
                                 f"({found[0].name}, ...); load the capture to average them")
    return found[0]


def _frame_number(p: Path, stem: str) -> int | None:
    """N of a frame file ``<stem>.<N>.<suffix>``, else None."""
    head = p.name[:len(p.name) - len(p.suffix)]
    if not head.startswith(stem + "."):
        return None
    digits = head[len(stem) + 1:]
    return int(digits) if digits.isdigit() else None


def find_frames(folder: str | os.PathLike, stem: str) -> list[Path]:
    """The cloud files of one stem: ``[<stem>.<suffix>]``, or the frames of a still part
    ``<stem>.000.ply``, ``<stem>.001.ply``, ... in frame order (one suffix for all).

    Raises:
        InputError: no file; two single files; a single file beside frames; frames of
            different formats or two frames with one number.
    """
    folder = Path(folder)
    try:
        files = sorted(p for p in folder.iterdir()
                       if p.suffix.lower() in CLOUD_SUFFIXES and p.is_file())
    except OSError as e:
        raise InputError(folder, f"cannot list the capture folder ({describe_os_error(e)})") \
            from None
    single = [p for p in files if p.stem == stem]
    frames = [(n, p) for p in files if (n := _frame_number(p, stem)) is not None]
    if not single and not frames:
        raise InputError(folder / f"{stem}.ply", f"no such file (capture needs {stem}.ply, "
                                                 f"{stem}.pcd or {stem}.bag)")
    if len(single) > 1 or (single and frames):
        names = [p.name for p in single] + [p.name for _, p in frames[:2]]
        raise InputError(folder, f"more than one {stem} cloud: {', '.join(names)}")
    if single:
        return single
    if len({p.suffix.lower() for _, p in frames}) > 1 or \
            len({n for n, _ in frames}) < len(frames):
        raise InputError(folder, f"the {stem} frames mix formats or repeat a number "
                                 f"({', '.join(p.name for _, p in frames[:4])}, ...)")
    return [p for _, p in sorted(frames)]


def load_capture(folder: str | os.PathLike, palette: Palette | None = None, *,
                 frames: int = DEFAULT_FRAMES) -> Capture:
    """Load and validate a ``spcp-capture/1`` folder.

    Args:
        folder: the capture folder.
        palette: paint registry to check ``paint`` against (default palette if None).
        frames: average at most this many frames of each cloud (a RealSense bag's, or the
            numbered frame files ``pre.000.ply``, ...; :func:`find_frames`); 1 reads the
            first frame only. A single-frame cloud is read as it is.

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
    pre, pre_stats = load_cloud_frames(find_frames(folder, "pre"), frames)
    post, post_stats = load_cloud_frames(find_frames(folder, "post"), frames)
    traj_path = folder / "trajectory.csv"
    if not traj_path.is_file():
        raise InputError(traj_path, "no such file")
    trajectory = Trajectory.from_csv(traj_path)
    return Capture(path=folder, meta=meta, pre=pre, post=post, trajectory=trajectory,
                   frames={"pre": pre_stats, "post": post_stats})


def write_capture(folder: str | os.PathLike, meta: CaptureMeta, pre: Cloud | list[Cloud],
                  post: Cloud | list[Cloud], trajectory: Trajectory, *,
                  extra_files: dict[str, bytes] | None = None) -> Path:
    """Write a ``spcp-capture/1`` folder, all at once.

    The files are written into a hidden sibling folder that is renamed onto ``folder`` at
    the end, so a failure leaves no half capture behind.

    Args:
        folder: the capture folder to create (it may exist only if empty).
        meta: written as ``capture.json``.
        pre, post: written as ``pre.ply`` and ``post.ply`` (:func:`save_cloud`); a list of
            clouds is written as frames ``pre.000.ply``, ``pre.001.ply``, ...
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
        if name in reserved or Path(name).name != name or name.startswith(".") or any(
                _frame_number(Path(name), stem) is not None for stem in ("pre", "post")):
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
        for stem, cloud in (("pre", pre), ("post", post)):
            if isinstance(cloud, Cloud):
                save_cloud(staging / f"{stem}.ply", cloud)
            else:
                for i, frame in enumerate(cloud):
                    save_cloud(staging / f"{stem}.{i:03d}.ply", frame)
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

