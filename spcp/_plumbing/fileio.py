"""Atomic file writing: write to a temporary file beside the target, check it, then rename.

Nothing half-written is ever left under the target name, and an interrupted or failed write
leaves the previous file (if any) untouched; folders created for the write are removed again
when it fails. Every temporary file is read back before the rename
(:func:`spcp._plumbing.written.check_written`: size, header and end per format), so a writer
that reports success for a file a full disk cut short is caught. Files get the permissions
the umask allows (as ``open`` would create them), not ``mkstemp``'s 0600.
:func:`replace_folder` does the same for a whole folder (a model folder, an optimization
run): the new folder is written beside the old one, checked complete, and swapped in at the
end, and only over a folder that is wholly an earlier output of the same command
(:mod:`spcp._plumbing.runs`).
"""
from __future__ import annotations

import contextlib
import os
import shutil
import stat
import tempfile
from pathlib import Path
from typing import Callable, Iterator

from spcp._plumbing.errors import InputError
from spcp._plumbing.runs import (RUN_MARKER, folder_records, foreign_entry, marker_text,
                                 read_marker)
from spcp._plumbing.validate import clean
from spcp._plumbing.written import check_written


def current_umask() -> int:
    """The process umask (read without changing it for longer than a call)."""
    mask = os.umask(0o022)
    os.umask(mask)
    return mask


def _write_error(e: OSError, target: Path, temp: Path | None = None) -> Exception:
    """A failed write (full disk, read-only or unwritable folder) as an InputError naming the
    target, never the temporary name; the temporary files are gone by then."""
    what = e.strerror or clean(str(e)) or type(e).__name__
    if temp is not None:  # a library's own message (pyarrow's) may quote the temporary path
        what = what.replace(str(temp), str(target)).replace(temp.name, target.name)
    return InputError(target, f"cannot write ({what[0].lower() + what[1:]})")


def _make_parents(folder: Path) -> list[Path]:
    """mkdir -p ``folder``; return the folders created, deepest first."""
    missing = []
    p = folder
    while not p.exists():
        missing.append(p)
        if p.parent == p:
            break
        p = p.parent
    for d in reversed(missing):
        with contextlib.suppress(FileExistsError):
            d.mkdir()
    return missing


def remove_empty_folders(folders: list[Path]) -> None:
    """rmdir each of ``folders`` (deepest first) until one is not empty."""
    for d in folders:  # deepest first; stop at the first one someone else filled
        try:
            d.rmdir()
        except OSError:
            break


def _beside(target: Path, make: Callable[[], Path]) -> tuple[Path, list[Path]]:
    """Create the target's missing parent folders, then a temporary file or folder beside it
    (``make``); on failure remove the folders it created and raise the write error. Returns
    the temporary path and the created folders (to remove if the write fails later)."""
    created: list[Path] = []
    try:
        created = _make_parents(target.parent)
        return make(), created
    except OSError as e:
        remove_empty_folders(created)
        raise _write_error(e, target) from None
    except BaseException:
        remove_empty_folders(created)
        raise


@contextlib.contextmanager
def atomic_path(target: str | os.PathLike, *, overwrite: bool = True,
                count: int | None = None) -> Iterator[Path]:
    """Yield a temporary path in the target's folder; check what was written there
    (:func:`spcp._plumbing.written.check_written`) and rename it onto ``target``.

    Args:
        target: the final file name.
        overwrite: when False, refuse (FileExistsError) if ``target`` already exists.
        count: for a PLY, the vertices written (checked against the file's header).

    The temporary file keeps the target's suffix so that writers that pick a format from the
    extension (open3d, pyarrow, numpy) behave as for the final name. A target that exists and
    is not a regular file (a folder, a device, a pipe) is refused (IsADirectoryError /
    FileExistsError): renaming onto it would replace the node.
    """
    target = Path(target)
    if not overwrite and target.exists():
        raise FileExistsError(target)
    with contextlib.suppress(FileNotFoundError):
        mode = os.stat(target).st_mode
        if stat.S_ISDIR(mode):
            raise IsADirectoryError(21, "Is a directory", str(target))
        if not stat.S_ISREG(mode):
            raise FileExistsError(17, "Exists and is not a regular file", str(target))
    def make_temp() -> Path:
        fd, tmp = tempfile.mkstemp(prefix=f".{target.stem}.", suffix=target.suffix + ".part"
                                   if target.suffix == "" else ".part" + target.suffix,
                                   dir=target.parent)
        os.close(fd)
        return Path(tmp)

    tmp_path, created = _beside(target, make_temp)
    try:
        yield tmp_path
        check_written(tmp_path, name=target, count=count)
        with contextlib.suppress(FileNotFoundError):
            os.chmod(tmp_path, 0o666 & ~current_umask())
        os.replace(tmp_path, target)
    except BaseException as e:
        with contextlib.suppress(OSError):
            tmp_path.unlink()
        remove_empty_folders(created)
        if isinstance(e, OSError):
            raise _write_error(e, target, tmp_path) from None
        if isinstance(e, InputError) and e.path == str(tmp_path):
            raise InputError(target, e.problem) from None
        raise


def write_text(target: str | os.PathLike, text: str) -> None:
    """Write ``text`` to ``target`` atomically (UTF-8)."""
    with atomic_path(target) as tmp:
        tmp.write_text(text, encoding="utf-8")


def write_bytes(target: str | os.PathLike, data: bytes) -> None:
    """Write ``data`` to ``target`` atomically."""
    with atomic_path(target) as tmp:
        tmp.write_bytes(data)


def record_files(folder: str | os.PathLike, names: list[str]) -> None:
    """Add files written into a finished run folder to its marker (``write_model_gun`` into
    a model folder that ``save`` wrote), so that the next run still finds the folder wholly
    its own. A folder without a file-listing marker is left as it is."""
    folder = Path(folder)
    kind, files = read_marker(folder)
    if kind is None or files is None:
        return
    now = folder_records(folder)
    files = {**files, **{n: now[n] for n in names if n in now}}
    write_text(folder / RUN_MARKER, marker_text(kind, dict(sorted(files.items()))))


def _refuse_foreign(target: Path, folder: Path, kind: str, recognise: tuple[str, ...],
                    legacy: tuple[str, ...]) -> None:
    problem = foreign_entry(folder, kind, recognise=recognise, legacy=legacy)
    if problem is not None:
        raise InputError(target, problem)


@contextlib.contextmanager
def replace_folder(target: str | os.PathLike, *, marker: str,
                   recognise: tuple[str, ...] = (), legacy: tuple[str, ...] = (),
                   required: tuple[str, ...] = ()) -> Iterator[Path]:
    """Yield a new empty folder beside ``target``; on success it replaces ``target`` whole.

    The old folder (if any) is renamed aside, the new one renamed onto ``target``, then the
    old one deleted; a failure before the swap deletes the new folder and leaves the old one
    as it was. So an output folder always holds exactly one run: no stale files of an earlier
    run survive beside the new results.

    Args:
        target: the output folder.
        marker: the command kind (``train``, ``optimize``), written into the new folder's
            marker ``.spcp-run`` with every file the run wrote (:mod:`spcp._plumbing.runs`).
        recognise, legacy: how an older folder without a file list is recognised as this
            command's (:func:`spcp._plumbing.runs.foreign_entry`).
        required: files the new folder must hold before it is swapped in (a model folder's
            ``model.json``, ``weights.safetensors``, ``gun.json``); missing, nothing is
            replaced.

    Raises:
        InputError: ``target`` holds anything this command did not write (checked again
            just before the swap, on the folder as renamed aside), a required file is
            missing, or a write failed.
    """
    target = Path(target)
    staging, created = _beside(target, lambda: Path(tempfile.mkdtemp(
        prefix=f".{target.name}.", suffix=".part", dir=target.parent)))
    try:
        yield staging
        missing = [n for n in required if not (staging / n).is_file()]
        if missing:
            raise InputError(target, f"incomplete: {', '.join(missing)} not written; the "
                                     f"folder was not replaced")
        with open(staging / RUN_MARKER, "w", encoding="utf-8") as f:
            f.write(marker_text(marker, folder_records(staging)))
        check_written(staging / RUN_MARKER, name=target / RUN_MARKER)
        os.chmod(staging, 0o777 & ~current_umask())
        old = None
        if os.path.lexists(target):
            if not target.is_dir() or target.is_symlink():
                raise InputError(target, "exists and is not a folder")
            _refuse_foreign(target, target, marker, recognise, legacy)
            old = Path(tempfile.mkdtemp(prefix=f".{target.name}.", suffix=".old",
                                        dir=target.parent))
            os.replace(target, old / target.name)
            try:  # again, as renamed aside: nothing can have slipped in since
                _refuse_foreign(target, old / target.name, marker, recognise, legacy)
            except BaseException:
                os.replace(old / target.name, target)
                old.rmdir()
                raise
        try:
            os.rename(staging, target)
        except BaseException:
            if old is not None:  # put the previous folder back
                os.replace(old / target.name, target)
                shutil.rmtree(old, ignore_errors=True)
            raise
        if old is not None:
            shutil.rmtree(old, ignore_errors=True)
    except BaseException as e:
        shutil.rmtree(staging, ignore_errors=True)
        remove_empty_folders(created)
        if isinstance(e, OSError):
            raise _write_error(e, target, staging) from None
        if isinstance(e, InputError) and e.path and e.path.startswith(str(staging)):
            # name the folder the user asked for, not our staging folder
            raise InputError(str(target) + e.path[len(str(staging)):], e.problem) from None
        raise
