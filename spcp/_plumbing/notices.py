"""One-line notes from the library to the person running it.

Some input is used after a repair that the person should hear about, never silently: a cloud
whose stray far points were dropped (:mod:`spcp.ingest.clouds`). :func:`note` sends one line,
cleaned of terminal control (:func:`spcp._plumbing.validate.clean`), to the sink the ``spcp``
command sets (``spcp <command>: note: ...`` on stderr); without one, to stderr as
``spcp: note: ...`` (notebooks show it under the cell).
"""
from __future__ import annotations

import sys
from typing import Callable

from spcp._plumbing.validate import clean

_sink: Callable[[str], None] | None = None


def set_sink(sink: Callable[[str], None] | None) -> None:
    """Where notes go (None: stderr)."""
    global _sink
    _sink = sink


def note(text: str) -> None:
    """Say one line (cleaned) to the person running the command."""
    line = clean(text)
    if _sink is not None:
        _sink(line)
    else:
        print(f"spcp: note: {line}", file=sys.stderr, flush=True)
