"""One writer per output: a lock file beside the target, held while a command writes it.

Two commands writing one output at once (two ``spcp booth`` runs into one folder, two
``spcp train`` runs onto one ``--out``) would each read the old state and the last rename
would win: an index row lost, both reporting "wrote". :func:`output_lock` holds
``.<name>.lock`` beside the target with ``flock`` for the whole command; a second writer is
refused at once with one line naming the output and the holder's process id. The kernel
drops the lock when its holder exits, however it exits, so a killed run leaves no lock that
blocks the next one; the file itself is removed on the way out.
"""
from __future__ import annotations

import contextlib
import fcntl
import os
from pathlib import Path
from typing import Iterator

from spcp._plumbing.errors import InputError
from spcp._plumbing.fileio import remove_empty_folders
from spcp._plumbing.validate import capture_folder_of


def lock_path(target: str | os.PathLike) -> Path:
    """The lock file of an output: ``.<name>.lock`` in the target's folder."""
    t = Path(os.path.abspath(target))
    return t.parent / f".{t.name}.lock"


def _holder(path: Path) -> str:
    with contextlib.suppress(OSError, ValueError):
        pid = int(path.read_text(encoding="ascii").split()[0])
        return f" (process {pid})"
    return ""


def _missing_parents(folder: Path) -> list[Path]:
    missing = []
    p = folder
    while not p.exists() and p.parent != p:
        missing.append(p)
        p = p.parent
    return missing


class LockHeld(InputError):
    """Another process writes the same output."""


def _acquire(target: str | os.PathLike) -> tuple[int, Path, list[Path]]:
    """Create and lock the lock file of ``target``: (fd, lock path, parents created)."""
    lock = lock_path(target)
    created = _missing_parents(lock.parent)
    fd = -1
    try:
        for d in reversed(created):
            with contextlib.suppress(FileExistsError):
                d.mkdir()
        for _ in range(100):
            fd = os.open(lock, os.O_RDWR | os.O_CREAT | os.O_CLOEXEC, 0o666)
            try:
                fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
            except BlockingIOError:
                os.close(fd)
                fd = -1
                raise LockHeld(target, f"another spcp command is writing it{_holder(lock)}; "
                                       f"try again when it has finished") from None
            # The holder before us may have removed the file between our open and our lock:
            # then we hold a lock on a name nobody sees; take the lock on the current file.
            try:
                same = os.fstat(fd).st_ino == os.stat(lock).st_ino
            except FileNotFoundError:
                same = False
            if same:
                break
            os.close(fd)
            fd = -1
        else:  # pragma: no cover - a hundred removals in a row
            raise LockHeld(target, "could not take the output lock")
        with contextlib.suppress(OSError):  # the pid is for the refusal message only
            os.ftruncate(fd, 0)
            os.write(fd, f"{os.getpid()}\n".encode("ascii"))
        return fd, lock, created
    except BaseException as e:
        if fd >= 0:
            os.close(fd)
        remove_empty_folders(created)
        if isinstance(e, OSError):
            what = (e.strerror or type(e).__name__)
            raise InputError(target, f"cannot write ({what[0].lower() + what[1:]})") from None
        raise


def _release(fd: int, lock: Path, created: list[Path]) -> None:
    with contextlib.suppress(OSError):
        lock.unlink()   # while still holding it: a waiter re-checks the inode
    os.close(fd)
    remove_empty_folders(created)


@contextlib.contextmanager
def output_lock(target: str | os.PathLike) -> Iterator[Path]:
    """Hold the output lock of ``target`` (a file or folder to be written) while the block
    runs.

    Missing parent folders are created for the lock file and removed again on the way out
    when nothing else was put in them.

    Raises:
        LockHeld: another process holds the lock (an :class:`InputError` naming the target).
        InputError: the lock file cannot be created (the folder is read-only, the disk full).
    """
    fd, lock, created = _acquire(target)
    try:
        yield lock
    finally:
        _release(fd, lock, created)


@contextlib.contextmanager
def command_lock(target: str | os.PathLike | None) -> Iterator[Path | None]:
    """:func:`output_lock` for a command's ``--out``, where a lock file may go.

    No lock (and nothing created) for no target, for a target whose folder is or lies in a
    capture folder (nothing is ever written into a capture; the command refuses such an
    output with its own message), or where the lock file cannot be created (a read-only
    folder, a path through a file: the command's own checks and writes report that, naming
    the output). A lock another process holds is refused (:class:`LockHeld`).
    """
    if not target:
        yield None
        return
    parent = Path(os.path.abspath(target)).parent
    try:
        inside = capture_folder_of(parent.resolve()) is not None
    except (OSError, RuntimeError):
        inside = True
    held = None
    if not inside:
        try:
            held = _acquire(target)
        except LockHeld:
            raise
        except InputError:
            held = None
    try:
        yield None if held is None else held[1]
    finally:
        if held is not None:
            _release(*held)
