"""Robot programs from trajectories: ABB RAPID, KUKA KRL, or a CSV / JSON table of TCP poses.

The one entry point is :func:`write_program` (``spcp export``, notebook 08 and the editor's
export call it); :func:`program_text` gives the text without writing. See
:mod:`spcp.export.program` for what a program contains and what it does not check.

```python
from spcp.export import ExportOptions, Frame, write_program
write_program(trajectory, "paint.mod", "rapid",
              ExportOptions(tool=Frame((0, 0, 180)), wobj=Frame((900, 0, 600))))
```
"""
from __future__ import annotations

import os
from pathlib import Path

from spcp._plumbing.errors import InputError
from spcp._plumbing.fileio import write_text
from spcp.export.krl import krl_text
from spcp.export.program import ExportOptions, Frame, RobotProgram, build_program, program_name
from spcp.export.rapid import rapid_text
from spcp.export.table import csv_text, json_text
from spcp.physics.trajectory import Trajectory

__all__ = ["FORMATS", "ExportOptions", "Frame", "RobotProgram", "build_program",
           "program_text", "write_program", "suffix"]

#: format -> (file suffix, the spray axis convention it defaults to)
FORMATS = {"rapid": (".mod", "z"), "krl": (".src", "x"), "csv": (".csv", "z"),
           "json": (".json", "z")}


def suffix(fmt: str) -> str:
    """The usual file suffix of a format."""
    if fmt not in FORMATS:
        raise InputError("format", f"unknown format {fmt!r} (one of {', '.join(FORMATS)})")
    return FORMATS[fmt][0]


def program_text(trajectory: Trajectory, fmt: str, options: ExportOptions | None = None,
                 *, name: str = "spcp_paint") -> str:
    """The program of one trajectory in a format (``rapid``, ``krl``, ``csv``, ``json``).

    Args:
        trajectory: the trajectory (camera frame, metres, tool +z the spray axis).
        fmt: the format.
        options: frames, stand-off, speeds, the gun's output, zone (default
            :class:`ExportOptions`).
        name: the program's name when ``options.name`` is None (letters, digits and
            underscores are kept).
    """
    suffix(fmt)
    opts = options or ExportOptions()
    program = build_program(trajectory, opts, default_axis=FORMATS[fmt][1])
    ident = program_name(opts.name or name)
    if fmt == "rapid":
        return rapid_text(program, name=ident)
    if fmt == "krl":
        return krl_text(program, name=ident)
    return csv_text(program) if fmt == "csv" else json_text(program)


def write_program(trajectory: Trajectory, path: str | os.PathLike[str], fmt: str,
                  options: ExportOptions | None = None) -> Path:
    """Write the program of one trajectory to ``path`` (atomically); its name is the file's
    stem unless ``options.name`` says otherwise (a KRL ``DEF`` must match its file's name).

    Returns:
        The path written.
    """
    p = Path(path)
    if fmt == "krl" and not (options and options.name) and program_name(p.stem) != p.stem:
        raise InputError(p, "a KRL source's DEF must have its file's name: name the file with "
                            "letters, digits and underscores, a letter first, at most 24")
    write_text(p, program_text(trajectory, fmt, options, name=p.stem))
    return p
