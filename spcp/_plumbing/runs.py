"""Run folders: whose folder it is, before a command replaces it.

A command that writes a whole folder (``spcp train``'s model folder, ``spcp optimize``'s run)
writes it beside the old one and swaps it in whole (:func:`spcp._plumbing.fileio.replace_folder`).
It may do that only to a folder that is wholly an earlier output of the same command. The
folder's marker ``.spcp-run`` says so: JSON ``{"format": "spcp-run/1", "kind": <command>,
"files": {<path relative to the folder>: {"size": <bytes>, "sha256": <hex>}}}``, the files
the command wrote. A folder is the command's when its marker names the command and every
file in it is one of those files, unchanged. Anything else (a file someone added or edited,
a folder, a link, a pipe, a capture folder at any depth) is in the way, and the command
refuses (:func:`foreign_entry` says what).

Folders written before markers listed their files (a plain-text marker holding only the
command's name, or no marker) count as the command's when every entry is a regular file
with a name that command writes (``legacy`` patterns) and, without a marker, one of the
``recognise`` names is there.
"""
from __future__ import annotations

import fnmatch
import hashlib
import json
import os
import stat
from pathlib import Path
from typing import Iterable

#: the marker file naming which command wrote a run folder, and its files
RUN_MARKER = ".spcp-run"
MARKER_FORMAT = "spcp-run/1"
#: markers are small (a list of a few files); anything larger is not one of ours
_MAX_MARKER_BYTES = 1 << 20


def file_record(path: str | os.PathLike) -> dict:
    """``{"size": bytes, "sha256": hex}`` of a file."""
    h = hashlib.sha256()
    size = 0
    with open(path, "rb") as f:
        for chunk in iter(lambda: f.read(1 << 20), b""):
            h.update(chunk)
            size += len(chunk)
    return {"size": size, "sha256": h.hexdigest()}


def folder_records(folder: str | os.PathLike) -> dict[str, dict]:
    """Every regular file under ``folder`` but the marker -> :func:`file_record`
    (paths relative to the folder, ``/``-separated, sorted)."""
    root = Path(folder)
    out = {}
    for dirpath, _, filenames in os.walk(root):
        for name in filenames:
            p = Path(dirpath) / name
            rel = p.relative_to(root).as_posix()
            if rel != RUN_MARKER and p.is_file() and not p.is_symlink():
                out[rel] = file_record(p)
    return dict(sorted(out.items()))


def marker_text(kind: str, files: dict[str, dict]) -> str:
    """The marker's JSON text."""
    return json.dumps({"format": MARKER_FORMAT, "kind": kind, "files": files}, indent=1,
                      sort_keys=True) + "\n"


def read_marker(folder: str | os.PathLike) -> tuple[str | None, dict[str, dict] | None]:
    """(kind, files) of a folder's marker: (None, None) without a readable one, (kind, None)
    for a plain-text marker of an earlier version, which names the command only."""
    p = Path(folder) / RUN_MARKER
    try:
        st = p.lstat()
        if not stat.S_ISREG(st.st_mode) or st.st_size > _MAX_MARKER_BYTES:
            return None, None
        text = p.read_text(encoding="utf-8")
    except (OSError, UnicodeDecodeError):
        return None, None
    try:
        doc = json.loads(text)
    except ValueError:
        word = text.strip()
        return (word if word and len(word.split()) == 1 else None), None
    if not isinstance(doc, dict) or doc.get("format") != MARKER_FORMAT \
            or not isinstance(doc.get("kind"), str):
        return None, None
    files = doc.get("files")
    if not isinstance(files, dict) or not all(
            isinstance(k, str) and isinstance(v, dict) and isinstance(v.get("size"), int)
            and isinstance(v.get("sha256"), str) for k, v in files.items()):
        return doc["kind"], {}
    return doc["kind"], files


def run_kind(folder: str | os.PathLike) -> str | None:
    """The command kind recorded in a run folder's marker, or None."""
    return read_marker(folder)[0]


def _walk(root: Path) -> Iterable[tuple[str, os.stat_result]]:
    """(relative path, lstat) of every entry under ``root``, folders before their contents;
    links are not followed. OSError when a folder cannot be listed."""
    def fail(e: OSError) -> None:
        raise e
    for dirpath, dirnames, filenames in os.walk(root, onerror=fail):
        for name in sorted(dirnames) + sorted(filenames):
            p = Path(dirpath) / name
            yield p.relative_to(root).as_posix(), p.lstat()


def foreign_entry(folder: str | os.PathLike, kind: str, *, recognise: tuple[str, ...] = (),
                  legacy: tuple[str, ...] = ()) -> str | None:
    """Why ``folder`` (an existing folder) is not wholly an earlier output of ``spcp kind``,
    or None when it is (or is empty).

    Args:
        folder: the folder a command is about to replace.
        kind: the command (``train``, ``optimize``).
        recognise: names one of which an unmarked folder of this command holds.
        legacy: name patterns (``fnmatch``) of every file the command writes, for folders
            whose marker lists no files.

    Returns:
        A short phrase for :class:`spcp._plumbing.errors.InputError`, or None.
    """
    root = Path(folder)
    try:
        entries = list(_walk(root))
    except OSError as e:
        what = (e.strerror or type(e).__name__).lower()
        return f"cannot list the folder ({what}); refusing to replace it"
    if not entries:
        return None
    for rel, _ in entries:
        if rel == "capture.json" or rel.endswith("/capture.json"):
            cap = rel.rpartition("/")[0] or "."
            return (f"holds the capture folder {cap}; a capture is never removed (choose "
                    f"another folder)")
    found_kind, files = read_marker(root)
    if found_kind is not None and found_kind != kind:
        return f"was written by spcp {found_kind}, not written by spcp {kind}; choose another folder"
    if found_kind is None and not any((root / n).is_file() for n in recognise):
        return (f"exists, is not empty and was not written by spcp {kind}; choose another "
                f"folder")
    refuse = f", which spcp {kind} did not write; refusing to replace the folder (move it " \
             f"or choose another folder)"
    if files is None:  # no file list: an unmarked or older folder, judged by its names
        for rel, st in entries:
            if rel == RUN_MARKER:
                continue
            if "/" in rel or not stat.S_ISREG(st.st_mode) \
                    or not any(fnmatch.fnmatchcase(rel, pat) for pat in legacy):
                return f"holds {rel}{refuse}"
        return None
    folders = {p.as_posix() for f in files for p in Path(f).parents} - {"."}
    for rel, st in entries:
        if rel == RUN_MARKER:
            continue
        if stat.S_ISDIR(st.st_mode) and rel in folders:
            continue
        if not stat.S_ISREG(st.st_mode) or rel not in files:
            return f"holds {rel}{refuse}"
        rec = files[rel]
        try:
            same = st.st_size == rec["size"] and file_record(root / rel) == rec
        except OSError as e:
            what = (e.strerror or type(e).__name__).lower()
            return f"cannot read {rel} ({what}); refusing to replace the folder"
        if not same:
            return (f"holds {rel}, changed since spcp {kind} wrote it; refusing to replace "
                    f"the folder (move it or choose another folder)")
    return None
