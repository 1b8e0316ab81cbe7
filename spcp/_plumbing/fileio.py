"""Atomic file writing: write to a temporary file beside the target, then rename.

Nothing half-written is ever left under the target name, and an interrupted or failed write
leaves the previous file (if any) untouched; folders created for the write are removed again
when it fails. Files get the permissions the umask allows (as ``open`` would create them), not
``mkstemp``'s 0600. :func:`replace_folder` does the same for a whole folder (a model folder, an
optimization run): the new folder is written beside the old one and swapped in at the end.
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
from spcp._plumbing.validate import RUN_MARKER, clean


def _umask() -> int:
    mask = os.umask(0o022)
    os.umask(mask)
    return mask


def _write_error(e: OSError, target: Path) -> Exception:
    """A failed write (full disk, read-only or unwritable folder) as an InputError naming the
    target; the temporary files are gone by then."""
    what = e.strerror or clean(str(e)) or type(e).__name__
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


def _remove_empty(folders: list[Path]) -> None:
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
        _remove_empty(created)
        raise _write_error(e, target) from None
    except BaseException:
        _remove_empty(created)
        raise


@contextlib.contextmanager
def atomic_path(target: str | os.PathLike, *, overwrite: bool = True) -> Iterator[Path]:
    """Yield a temporary path in the target's folder; rename it onto ``target`` on success.

    Args:
        target: the final file name.
        overwrite: when False, refuse (FileExistsError) if ``target`` already exists.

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
        with contextlib.suppress(FileNotFoundError):
            os.chmod(tmp_path, 0o666 & ~_umask())
        os.replace(tmp_path, target)
    except BaseException as e:
        with contextlib.suppress(OSError):
            tmp_path.unlink()
        _remove_empty(created)
        if isinstance(e, OSError):
            raise _write_error(e, target) from None
        raise


def write_text(target: str | os.PathLike, text: str) -> None:
    """Write ``text`` to ``target`` atomically (UTF-8)."""
    with atomic_path(target) as tmp:
        tmp.write_text(text, encoding="utf-8")


def write_bytes(target: str | os.PathLike, data: bytes) -> None:
    """Write ``data`` to ``target`` atomically."""
    with atomic_path(target) as tmp:
        tmp.write_bytes(data)


@contextlib.contextmanager
def replace_folder(target: str | os.PathLike, *, marker: str | None = None
                   ) -> Iterator[Path]:
    """Yield a new empty folder beside ``target``; on success it replaces ``target`` whole.

    The old folder (if any) is renamed aside, the new one renamed onto ``target``, then the
    old one deleted; a failure before the swap deletes the new folder and leaves the old one
    as it was. So an output folder always holds exactly one run: no stale files of an earlier
    run survive beside the new results. ``marker``, when given, is written into the new folder
    as ``.spcp-run`` (the command kind; see :func:`spcp._plumbing.validate.output_folder`).
    """
    target = Path(target)
    staging, created = _beside(target, lambda: Path(tempfile.mkdtemp(
        prefix=f".{target.name}.", suffix=".part", dir=target.parent)))
    try:
        yield staging
        if marker is not None:
            (staging / RUN_MARKER).write_text(marker + "\n", encoding="utf-8")
        os.chmod(staging, 0o777 & ~_umask())
        old = None
        if target.exists():
            old = Path(tempfile.mkdtemp(prefix=f".{target.name}.", suffix=".old",
                                        dir=target.parent))
            os.replace(target, old / target.name)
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
        _remove_empty(created)
        if isinstance(e, OSError):
            raise _write_error(e, target) from None
        if isinstance(e, InputError) and e.path and e.path.startswith(str(staging)):
            # name the folder the user asked for, not our staging folder
            raise InputError(str(target) + e.path[len(str(staging)):], e.problem) from None
        raise
