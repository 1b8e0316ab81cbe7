"""Checks on what enters and leaves the library: one place per kind of input.

Every reader calls these before it trusts a value, so that hostile but realistic input (a
truncated file, a NaN, a number of 1e300, a header asking for 10^12 points, JSON nested ten
thousand deep, an output path inside someone's capture) becomes one
:class:`spcp._plumbing.errors.InputError` naming the file and the problem, never a traceback, an
allocation of gigabytes or a file overwritten.

- :func:`read_json`: capture.json, model.json, palettes, gun files (BOM accepted, depth and size
  bounded, unreadable files reported).
- :func:`read_text`: any small text file (trajectory.csv).
- :func:`number`, :func:`finite_array`: finiteness and sane ranges.
- :func:`check_ply`: a PLY header and body checked against the file's size before open3d
  allocates anything.
- :func:`output_file`, :func:`output_folder`: where a command may write.

Notebooks can call the same functions (they raise InputError; print ``str(e)``).
"""
from __future__ import annotations

import json
import math
import numbers
import os
import re
import stat
from pathlib import Path
from typing import Any

import numpy as np

from spcp._plumbing.errors import InputError
from spcp._plumbing.runs import RUN_MARKER, foreign_entry, run_kind  # noqa: F401 (re-exported)

#: deepest JSON nesting any of our files needs (capture.json holds a few levels)
MAX_JSON_DEPTH = 32
#: largest JSON file read (model.json with a training history is well under 1 MB)
MAX_JSON_BYTES = 64 << 20
#: largest text file read whole (trajectory.csv)
MAX_TEXT_BYTES = 512 << 20
#: most points a cloud may declare (a RealSense frame has about 1e6)
MAX_CLOUD_POINTS = 50_000_000

# Terminal control: CSI sequences (colors, cursor moves, screen clears), OSC sequences (window
# titles, hyperlinks; ended by BEL or ESC \\), other two-byte ESC sequences, and the bare "[0m"
# color codes open3d leaves behind once the ESC is gone.
_ANSI = re.compile(r"\x1b\[[0-?]*[ -/]*[@-~]|\x9b[0-?]*[ -/]*[@-~]"
                   r"|[\x1b\x9d]\][^\x07\x1b\x9c]*(?:\x07|\x1b\\|\x9c)?"
                   r"|\x1b[@-Z\\-_]|\[[0-9;]*m")
# Any other control character (C0 but the whitespace ones, which become spaces; DEL; C1) is
# shown as "?", never sent.
_CONTROL = re.compile(r"[\x00-\x08\x0e-\x1f\x7f-\x9f]")


def clean(text: str) -> str:
    """One line without terminal control: color codes (open3d colors its messages), and any
    escape sequence or control character that came from a file (a capture id, a paint name)
    and would otherwise move the cursor, clear the screen or retitle the terminal."""
    return " ".join(_CONTROL.sub("?", _ANSI.sub("", str(text))).split())


def describe_os_error(e: OSError) -> str:
    """``"permission denied"`` and the like, lower case, from an OSError."""
    msg = e.strerror or e.__class__.__name__
    return msg[0].lower() + msg[1:] if msg else "cannot be read"


# --------------------------------------------------------------------------- reading
def input_stat(path: Path, what: str) -> os.stat_result:
    """``os.stat`` of an input file that must exist and be a regular file (not a folder,
    device or pipe); InputError naming the file otherwise."""
    try:
        st = path.stat()
    except FileNotFoundError:
        raise InputError(path, "no such file (not found)") from None
    except OSError as e:
        raise InputError(path, f"cannot read ({describe_os_error(e)})") from None
    if stat.S_ISDIR(st.st_mode):
        raise InputError(path, f"is a directory, expected {what}")
    if not stat.S_ISREG(st.st_mode):
        raise InputError(path, f"not a regular file, expected {what}")
    return st


def _read_bytes(path: Path, limit: int, what: str) -> bytes:
    st = input_stat(path, what)
    if st.st_size > limit:
        raise InputError(path, f"too large for {what} ({st.st_size} bytes, limit {limit})")
    try:
        with open(path, "rb") as f:
            return f.read(limit + 1)
    except OSError as e:
        raise InputError(path, f"cannot read ({describe_os_error(e)})") from None


def read_text(path: str | os.PathLike, *, what: str = "a text file",
              limit: int = MAX_TEXT_BYTES) -> str:
    """A UTF-8 text file (a leading BOM dropped); InputError if missing, unreadable or binary."""
    p = Path(path)
    data = _read_bytes(p, limit, what)
    try:
        return data.decode("utf-8-sig")
    except UnicodeDecodeError:
        raise InputError(p, f"not UTF-8 text, expected {what}") from None


def _depth_ok(text: str, limit: int) -> bool:
    """True when brackets outside strings nest at most ``limit`` deep (no recursion)."""
    depth = 0
    in_str = False
    esc = False
    for ch in text:
        if in_str:
            if esc:
                esc = False
            elif ch == "\\":
                esc = True
            elif ch == '"':
                in_str = False
        elif ch == '"':
            in_str = True
        elif ch in "[{":
            depth += 1
            if depth > limit:
                return False
        elif ch in "]}":
            depth -= 1
    return True


def read_json(path: str | os.PathLike, *, what: str = "a JSON file",
              max_depth: int = MAX_JSON_DEPTH, limit: int = MAX_JSON_BYTES,
              allow_nan: bool = False) -> Any:
    """Parse a JSON file, refusing deep nesting before the parser recurses.

    A UTF-8 BOM is accepted (as for trajectory.csv). NaN and Infinity literals are refused
    unless ``allow_nan`` (model.json's training history may hold them; the values a model
    uses are checked one by one).
    """
    p = Path(path)
    text = read_text(p, what=what, limit=limit)
    # The character scan is only needed when there are many brackets at all.
    if (text.count("[") + text.count("{")) > max_depth and not _depth_ok(text, max_depth):
        raise InputError(p, f"JSON nested deeper than {max_depth} levels, expected {what}")

    def no_constant(name: str) -> Any:
        raise ValueError(f"{name} is not a JSON number")

    try:
        return json.loads(text, parse_constant=None if allow_nan else no_constant)
    except RecursionError:  # pragma: no cover - the depth scan comes first
        raise InputError(p, f"JSON nested too deeply, expected {what}") from None
    except ValueError as e:
        raise InputError(p, f"not {what} (not valid JSON: {clean(str(e))[:80]})") from None


# --------------------------------------------------------------------------- numbers
def number(value: Any, name: str, source: str | os.PathLike | None, *,
           lo: float | None = None, hi: float | None = None, positive: bool = False,
           integer: bool = False, unit: str = "") -> float:
    """A finite real number within [lo, hi] (and > 0 when ``positive``), else InputError."""
    u = f" {unit}" if unit else ""
    if isinstance(value, bool) or not isinstance(value, numbers.Real):
        raise InputError(source, f"{name} must be a number, got {value!r}")
    v = float(value)
    if not math.isfinite(v):
        raise InputError(source, f"{name} must be finite, got {value!r}")
    if integer and v != int(v):
        raise InputError(source, f"{name} must be a whole number, got {value!r}")
    if positive and not v > 0:
        raise InputError(source, f"{name} must be > 0, got {value!r}")
    if (lo is not None and v < lo) or (hi is not None and v > hi):
        raise InputError(source, f"{name} must lie in [{lo:g}, {hi:g}]{u}, got {value!r}"
                         if lo is not None and hi is not None else
                         f"{name} must be {'>=' if lo is not None else '<='} "
                         f"{lo if lo is not None else hi:g}{u}, got {value!r}")
    return v


#: largest seed taken (numpy's legacy seeding, which pymoo uses, needs < 2**32; headroom
#: for the offsets experiments add to a seed)
MAX_SEED = 2**31 - 1


def seed_value(value: Any, name: str = "seed") -> int:
    """A random seed: a whole number in [0, :data:`MAX_SEED`], else InputError naming
    ``name`` (numpy and torch refuse negative seeds with a traceback of their own)."""
    if isinstance(value, bool) or not isinstance(value, numbers.Integral):
        raise InputError(name, f"must be a whole number, got {value!r}")
    if not 0 <= int(value) <= MAX_SEED:
        raise InputError(name, f"must be in [0, {MAX_SEED}], got {value!r}")
    return int(value)


def finite_array(arr: Any, what: str, target: str | os.PathLike | None) -> np.ndarray:
    """``arr`` as an array, refusing NaN or infinity (before it is written or used)."""
    a = np.asarray(arr)
    if a.dtype.kind in "fc" and not np.isfinite(a).all():
        bad = int((~np.isfinite(a)).sum())
        raise InputError(target, f"{what} has {bad} NaN or infinite value(s); nothing written")
    return a


# --------------------------------------------------------------------------- clouds
_PLY_SIZES = {"char": 1, "uchar": 1, "int8": 1, "uint8": 1, "short": 2, "ushort": 2,
              "int16": 2, "uint16": 2, "int": 4, "uint": 4, "int32": 4, "uint32": 4,
              "float": 4, "float32": 4, "double": 8, "float64": 8}


def check_ply(path: str | os.PathLike) -> None:
    """Refuse a PLY file whose header and body disagree, before a reader allocates.

    Checks: a header ending in ``end_header`` within 64 KiB, a vertex count within
    :data:`MAX_CLOUD_POINTS` and what the file can hold, for binary files at least the bytes
    the vertices need, for ASCII files that many rows of numbers.
    """
    p = Path(path)
    try:
        size = p.stat().st_size
        with open(p, "rb") as f:
            head = f.read(1 << 16)
    except OSError as e:
        raise InputError(p, f"cannot read ({describe_os_error(e)})") from None
    if not head.startswith(b"ply"):
        return  # not a PLY: the reader reports it
    end = head.find(b"end_header")
    if end < 0:
        raise InputError(p, "damaged PLY: no end_header in the first 64 KiB")
    nl = head.find(b"\n", end)
    body_start = (nl + 1) if nl >= 0 else len(head)
    lines = head[:end].decode("ascii", "replace").splitlines()
    fmt = None
    elements: list[tuple[str, int, list[list[str]]]] = []
    for line in lines:
        tok = line.split()
        if not tok:
            continue
        if tok[0] == "format" and len(tok) >= 2:
            fmt = tok[1]
        elif tok[0] == "element" and len(tok) >= 3:
            try:
                count = int(tok[2])
            except ValueError:
                raise InputError(p, f"damaged PLY header: element count {tok[2]!r}") from None
            if count < 0:
                raise InputError(p, f"damaged PLY header: negative element count {count}")
            elements.append((tok[1], count, []))
        elif tok[0] == "property" and elements:
            elements[-1][2].append(tok[1:])
    vertex = [(i, e) for i, e in enumerate(elements) if e[0] == "vertex"]
    if not vertex:
        return
    index, (_, n, props) = vertex[0]
    if n > MAX_CLOUD_POINTS:
        raise InputError(p, f"damaged PLY: header claims {n} vertices "
                            f"(limit {MAX_CLOUD_POINTS})")
    body = size - body_start
    if fmt in ("binary_little_endian", "binary_big_endian"):
        scalar = all(len(pr) == 2 and pr[0] in _PLY_SIZES for pr in props)
        before_fixed = all(all(len(pr) == 2 and pr[0] in _PLY_SIZES for pr in e[2])
                           for e in elements[:index])
        if scalar and before_fixed:
            need = sum(e[1] * sum(_PLY_SIZES[pr[0]] for pr in e[2]) for e in elements[:index])
            need += n * sum(_PLY_SIZES[pr[0]] for pr in props)
            if body < need:
                raise InputError(p, f"damaged PLY: cut short ({body} bytes after the header, "
                                    f"{n} vertices need {need})")
    elif fmt == "ascii" and index == 0:
        if n * 2 > body:  # every vertex row needs at least a digit and a newline
            raise InputError(p, f"damaged PLY: header claims {n} vertices, the file holds "
                                f"fewer rows")
        _check_ascii_rows(p, body_start, n, props)


def _check_ascii_rows(p: Path, start: int, n: int, props: list[list[str]]) -> None:
    if any(len(pr) != 2 for pr in props):  # list properties in vertices: leave to the reader
        return
    width = len(props)
    with open(p, "rb") as f:
        f.seek(start)
        rows: list[bytes] = []
        for _ in range(n):
            line = f.readline()
            if not line:
                raise InputError(p, f"damaged PLY: {n} vertices declared, {len(rows)} rows "
                                    f"present")
            rows.append(line)
    for i, line in enumerate(rows):
        tok = line.split()
        if len(tok) < width:
            raise InputError(p, f"damaged PLY: vertex row {i + 1} has {len(tok)} values, "
                                f"expected {width}")
    try:
        vals = np.array(b" ".join(b" ".join(r.split()[:width]) for r in rows).split(),
                        dtype=np.float64)
    except ValueError:
        for i, line in enumerate(rows):
            try:
                _ = [float(t) for t in line.split()[:width]]
            except ValueError:
                raise InputError(p, f"damaged PLY: vertex row {i + 1} is not numeric "
                                    f"({clean(line.decode('ascii', 'replace'))[:40]!r})") \
                    from None
        raise InputError(p, "damaged PLY: a vertex row is not numeric") from None
    if vals.size != n * width:  # pragma: no cover - checked row by row above
        raise InputError(p, "damaged PLY: vertex rows do not match the header")


# --------------------------------------------------------------------------- outputs
def capture_folder_of(path: Path) -> Path | None:
    """The capture folder (holding capture.json) that ``path`` is, or lies inside."""
    for folder in (path, *path.parents):
        try:
            if (folder / "capture.json").is_file():
                return folder
        except OSError:
            continue
    return None


def outside_captures(path: str | os.PathLike) -> Path:
    """Refuse a folder output that is a capture folder or lies inside one."""
    p = Path(path)
    cap = capture_folder_of(_resolved(p))
    if cap is not None:
        raise InputError(p, "is a capture folder or inside one; write elsewhere (a capture "
                            "is never written into)")
    return p


def _resolved(path: str | os.PathLike) -> Path:
    p = Path(path)
    try:
        return p.resolve()
    except (OSError, RuntimeError):  # symlink loop
        raise InputError(p, "cannot resolve the output path (symlink loop?)") from None


def _output_stat(p: Path, r: Path, what: str) -> os.stat_result | None:
    """``os.stat`` of a resolved output path, None when it does not exist yet; refuses a path
    through a file and one whose parent is a file."""
    try:
        st = os.stat(r)
    except FileNotFoundError:
        st = None
    except NotADirectoryError:
        raise InputError(p, f"a parent of the {what} is a file, not a folder") from None
    except OSError as e:
        raise InputError(p, f"cannot use as output ({describe_os_error(e)})") from None
    if st is None:
        for parent in r.parents:
            if parent.exists():
                if not parent.is_dir():
                    raise InputError(p, f"{parent} is a file, not a folder")
                break
    return st


def output_file(path: str | os.PathLike) -> Path:
    """Refuse an output file that would touch a capture folder or replace a non-file.

    Refused: a path inside any capture folder (new file or not), a folder, a device, FIFO or
    socket (the temp-and-rename write would replace the node), a path through a file.
    Returns the path unchanged (as a Path).
    """
    p = Path(path)
    r = _resolved(p)
    cap = capture_folder_of(r.parent)
    if cap is not None:
        raise InputError(p, f"inside the capture folder {cap}; refusing to write into a capture"
                            f" (write outside it)")
    st = _output_stat(p, r, "output")
    if st is not None:
        if stat.S_ISDIR(st.st_mode):
            raise InputError(p, "is a folder; give a file name")
        if not stat.S_ISREG(st.st_mode):
            raise InputError(p, "exists and is not a regular file (a device, pipe or "
                                "socket); refusing to replace it")
    return p


def output_folder(path: str | os.PathLike, kind: str, *, recognise: tuple[str, ...] = (),
                  legacy: tuple[str, ...] = ()) -> Path:
    """Refuse an output folder that would touch a capture or anything but this command's own
    earlier results.

    Allowed: a folder that does not exist, an empty folder, or one that is wholly an earlier
    output of the same ``kind``: every file in it listed, unchanged, in its marker (or, for
    folders written before the marker listed files, every entry a file with one of the names
    in ``legacy`` and one of ``recognise`` there; :func:`spcp._plumbing.runs.foreign_entry`).
    Refused: a capture folder or anything inside one, a folder holding a capture at any
    depth, a file, a device, a folder holding anything else, named in the message.
    """
    p = Path(path)
    r = _resolved(p)
    cap = capture_folder_of(r)
    if cap is not None:
        raise InputError(p, f"is inside the capture folder {cap}" if cap != r else
                         "is a capture folder; write elsewhere (a capture is never "
                         "overwritten)")
    st = _output_stat(p, r, "output folder")
    if st is None and not p.is_symlink():
        return p
    if st is not None and not stat.S_ISDIR(st.st_mode):
        raise InputError(p, "exists and is not a folder")
    if p.is_symlink():  # the swap would replace the link, not the folder it points to
        raise InputError(p, "is a link to a folder; give the folder itself")
    problem = foreign_entry(r, kind, recognise=recognise, legacy=legacy)
    if problem is not None:
        raise InputError(p, problem)
    return p
