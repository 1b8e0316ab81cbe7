"""Paint names and their class codes (the paper's class(j), Sec. 2.3).

The codes follow the paper's order (0 white, 1 red, 2 yellow, 3 blue, ...) and never change
once given: a model trained with one palette one-hot encodes ``paint_class`` by these codes.
A palette file (JSON, ``{"paints": {"name": code, ...}}``) extends the default with more paints.
"""
from __future__ import annotations

import json
import os
from dataclasses import dataclass, field
from pathlib import Path

from spcp.errors import InputError

#: The default registry. 0-3 are the paper's order; the rest are ours, appended.
DEFAULT_PAINTS: dict[str, int] = {
    "white": 0,
    "red": 1,
    "yellow": 2,
    "blue": 3,
    "green": 4,
    "black": 5,
    "orange": 6,
    "purple": 7,
}


@dataclass(frozen=True)
class Palette:
    """A mapping paint name -> stable integer class code."""

    paints: dict[str, int] = field(default_factory=lambda: dict(DEFAULT_PAINTS))

    def __post_init__(self) -> None:
        codes = list(self.paints.values())
        if len(set(codes)) != len(codes):
            raise ValueError("palette codes must be unique")
        if any((not isinstance(c, int)) or c < 0 for c in codes):
            raise ValueError("palette codes must be non-negative integers")

    @property
    def n_classes(self) -> int:
        """Width of the one-hot encoding: the largest code plus one."""
        return max(self.paints.values()) + 1

    def code(self, name: str, *, source: str | os.PathLike | None = None) -> int:
        """Class code of ``name`` (case-insensitive); InputError naming ``source`` if unknown."""
        key = str(name).strip().lower()
        if key not in self.paints:
            known = ", ".join(sorted(self.paints, key=lambda n: self.paints[n]))
            raise InputError(source, f"unknown paint '{name}' (known: {known})")
        return self.paints[key]

    def name(self, code: int) -> str:
        """Paint name of a class code."""
        for k, v in self.paints.items():
            if v == int(code):
                return k
        raise KeyError(code)

    def to_json(self) -> str:
        return json.dumps({"paints": self.paints}, sort_keys=True)

    @classmethod
    def from_json(cls, text: str) -> "Palette":
        return cls(dict(json.loads(text)["paints"]))


def load_palette(path: str | os.PathLike | None = None) -> Palette:
    """The default palette, extended by a palette file when given.

    Entries in the file may add new paints; they may not move an existing paint to another code.
    """
    paints = dict(DEFAULT_PAINTS)
    if path is None:
        return Palette(paints)
    p = Path(path)
    try:
        extra = json.loads(p.read_text(encoding="utf-8"))["paints"]
    except FileNotFoundError:
        raise InputError(p, "no such file") from None
    except (ValueError, KeyError, TypeError):
        raise InputError(p, "not a palette file (expected JSON {\"paints\": {name: code}})") from None
    for name, code in extra.items():
        key = str(name).strip().lower()
        if key in paints and paints[key] != code:
            raise InputError(p, f"paint '{key}' already has class code {paints[key]}")
        paints[key] = int(code)
    try:
        return Palette(paints)
    except ValueError as e:
        raise InputError(p, str(e)) from None
