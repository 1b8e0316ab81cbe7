"""Writes checked after they happen: a file is read back before it takes the target's name.

Some writers report success for a file they did not finish: open3d's PLY writer returns True
for a 0-byte file on a full disk, and a C library that ignores a failed ``fwrite`` leaves a
truncated one. :func:`check_written` reads back what is on disk (its size and, per format,
its header and end) and raises :class:`spcp._plumbing.errors.InputError` when the file is
not whole. :func:`spcp._plumbing.fileio.atomic_path` calls it on every temporary file before
the rename, so no incomplete file ever gets a target's name.

Checked by suffix: ``.ply`` (header, vertex count, body size), ``.csv`` (UTF-8, ends with a
newline), ``.json`` (parses), ``.parquet`` (leading and trailing magic, footer length),
``.safetensors`` (header length, JSON header, data size), ``.npy`` (header, data size),
``.npz`` (a zip whose members' checksums hold), ``.png`` (signature, final IEND chunk),
``.svg`` (opening tag, closing ``</svg>``), ``.md``/``.html``/``.txt`` (UTF-8). Other
suffixes are only checked to exist.
"""
from __future__ import annotations

import codecs
import json
import os
import struct
import zipfile
from pathlib import Path

from spcp._plumbing.errors import InputError

_PNG_SIGNATURE = b"\x89PNG\r\n\x1a\n"
_PNG_END = b"\x00\x00\x00\x00IEND\xaeB`\x82"
_PLY_SIZES = {"char": 1, "uchar": 1, "int8": 1, "uint8": 1, "short": 2, "ushort": 2,
              "int16": 2, "uint16": 2, "int": 4, "uint": 4, "int32": 4, "uint32": 4,
              "float": 4, "float32": 4, "double": 8, "float64": 8}
#: read whole for the check below this size (JSON parse, zip checksums)
_WHOLE = 256 << 20


class _Bad(Exception):
    pass


def _head_tail(path: Path, size: int, n: int = 1 << 16) -> tuple[bytes, bytes]:
    with open(path, "rb") as f:
        head = f.read(n)
        if size > n:
            f.seek(max(0, size - n))
        tail = f.read(n) if size > n else head
    return head, tail


def _ply(path: Path, size: int, head: bytes, count: int | None) -> None:
    if not head.startswith(b"ply"):
        raise _Bad("no PLY header")
    end = head.find(b"end_header")
    nl = head.find(b"\n", end) if end >= 0 else -1
    if nl < 0:
        raise _Bad("PLY header not finished")
    fmt = ""
    names: list[str] = []
    counts: list[int] = []
    row_bytes: list[int] = []   # -1: a list property, size not known from the header
    for line in head[:end].decode("ascii", "replace").splitlines():
        tok = line.split()
        if len(tok) >= 2 and tok[0] == "format":
            fmt = tok[1]
        elif len(tok) == 3 and tok[0] == "element":
            names.append(tok[1])
            counts.append(int(tok[2]))
            row_bytes.append(0)
        elif tok and tok[0] == "property" and names:
            ok = len(tok) == 3 and tok[1] in _PLY_SIZES and row_bytes[-1] >= 0
            row_bytes[-1] = row_bytes[-1] + _PLY_SIZES[tok[1]] if ok else -1
    vertices = counts[names.index("vertex")] if "vertex" in names else None
    if count is not None and vertices != count:
        raise _Bad(f"header has {vertices} vertices, {count} were written")
    if fmt.startswith("binary") and all(b >= 0 for b in row_bytes):
        need = nl + 1 + sum(c * b for c, b in zip(counts, row_bytes))
        if size != need:
            raise _Bad(f"{size} bytes, its header needs {need}")


def _safetensors(path: Path, size: int, head: bytes) -> None:
    if size < 8:
        raise _Bad(f"{size} bytes")
    (n,) = struct.unpack("<Q", head[:8])
    if n > size - 8:
        raise _Bad("header longer than the file")
    with open(path, "rb") as f:
        f.seek(8)
        doc = json.loads(f.read(n))
    ends = [v["data_offsets"][1] for k, v in doc.items() if k != "__metadata__"]
    need = 8 + n + max(ends, default=0)
    if size != need:
        raise _Bad(f"{size} bytes, its header needs {need}")


def _npy(path: Path, size: int) -> None:
    import numpy as np  # numpy only for the .npy check: this module stays light

    fmt = np.lib.format
    with open(path, "rb") as f:
        version = fmt.read_magic(f)
        read = fmt.read_array_header_1_0 if version == (1, 0) else fmt.read_array_header_2_0
        shape, _, dtype = read(f)
        offset = f.tell()
    if dtype.hasobject:
        return
    need = offset + int(np.prod(shape, dtype=np.int64)) * dtype.itemsize
    if size != need:
        raise _Bad(f"{size} bytes, its header needs {need}")


def _check(path: Path, suffix: str, count: int | None) -> None:
    size = path.stat().st_size
    if suffix not in (".ply", ".csv", ".json", ".parquet", ".safetensors", ".npy", ".npz",
                      ".png", ".svg", ".md", ".html", ".txt"):
        return
    if size == 0 and suffix not in (".md", ".html", ".txt"):
        raise _Bad("0 bytes")
    head, tail = _head_tail(path, size)
    if suffix == ".ply":
        _ply(path, size, head, count)
    elif suffix in (".csv", ".md", ".html", ".txt"):
        if suffix == ".csv" and not tail.endswith(b"\n"):
            raise _Bad("last line not finished")
        # a head cut inside a multi-byte character is fine: decode it incrementally
        codecs.getincrementaldecoder("utf-8")().decode(
            path.read_bytes() if size <= _WHOLE else head, final=size <= _WHOLE)
    elif suffix == ".json":
        if size <= _WHOLE:
            json.loads(path.read_bytes().decode("utf-8"))
        elif not tail.rstrip().endswith((b"}", b"]")):
            raise _Bad("JSON not finished")
    elif suffix == ".parquet":
        if size < 12 or not head.startswith(b"PAR1") or not tail.endswith(b"PAR1"):
            raise _Bad("no Parquet magic at both ends")
        (footer,) = struct.unpack("<I", tail[-8:-4])
        if footer > size - 12:
            raise _Bad("Parquet footer longer than the file")
    elif suffix == ".safetensors":
        _safetensors(path, size, head)
    elif suffix == ".npy":
        _npy(path, size)
    elif suffix == ".npz":
        with zipfile.ZipFile(path) as z:
            if not z.namelist():
                raise _Bad("no arrays")
            if size <= _WHOLE and z.testzip() is not None:
                raise _Bad("a member's checksum does not hold")
    elif suffix == ".png":
        if not head.startswith(_PNG_SIGNATURE) or not tail.endswith(_PNG_END):
            raise _Bad("no PNG signature or no final IEND chunk")
    elif suffix == ".svg":
        if b"<svg" not in head or not tail.rstrip().endswith(b"</svg>"):
            raise _Bad("no <svg> ... </svg>")


def check_written(path: str | os.PathLike, *, name: str | os.PathLike | None = None,
                  count: int | None = None) -> None:
    """Read back a file just written and refuse it unless it is whole.

    Args:
        path: the file on disk (a temporary name whose suffix is the format's).
        name: the file named in the error (the target), default ``path``.
        count: for a PLY, the number of vertices that were written.

    Raises:
        InputError: ``name``: the file on disk is missing, cut short or damaged.
    """
    p = Path(path)
    try:
        _check(p, p.suffix.lower(), count)
    except FileNotFoundError:
        raise InputError(name or p, "cannot write (the file was not created; is the disk "
                                    "full?)") from None
    except (_Bad, ValueError, KeyError, TypeError, IndexError, OSError, struct.error,
            zipfile.BadZipFile, UnicodeDecodeError) as e:
        detail = str(e) if isinstance(e, _Bad) else type(e).__name__
        raise InputError(name or p, f"cannot write (read back incomplete: {detail}; is the "
                                    f"disk full?)") from None
