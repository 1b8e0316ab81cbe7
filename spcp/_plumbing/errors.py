"""The one exception type that bad user input raises.

Library code raises :class:`InputError` naming the offending file (or parameter) and the
problem; only ``spcp.cli`` turns it into a one-line message on stderr and exit code 2. The
library names its own parameters (``paints``, ``pop_size``); a command maps them to its flags
(``--paint``, ``--pop``) through its ``FLAGS`` table and :meth:`InputError.naming`.
"""
from __future__ import annotations

import os
from collections.abc import Mapping


class InputError(Exception):
    """Bad user input: a missing or malformed file, an invalid value, an unknown name.

    Args:
        path: the file (or argument name) the problem is in.
        problem: a short lower-case description, no trailing period.
    """

    def __init__(self, path: str | os.PathLike | None, problem: str):
        self.path = None if path is None else os.fspath(path)
        self.problem = problem
        super().__init__(str(self))

    def __str__(self) -> str:
        return f"{self.path}: {self.problem}" if self.path else self.problem

    def naming(self, names: Mapping[str, str]) -> "InputError":
        """This error with its path renamed when it is one of ``names`` (a parameter the
        caller knows by another name, e.g. a command's flag); itself otherwise."""
        if self.path is not None and self.path in names:
            return InputError(names[self.path], self.problem)
        return self
