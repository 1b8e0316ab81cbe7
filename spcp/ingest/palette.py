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

from spcp._plumbing.errors import InputError
from spcp._plumbing.validate import read_json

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


#: the largest class code a palette may give (the one-hot width follows it)
MAX_CODE = 255


def checked_paints(paints: object, source: str | os.PathLike | None) -> dict[str, int]:
    """``{name: code}`` with non-empty names and integer codes in [0, MAX_CODE], else
    InputError naming ``source``."""
    if not isinstance(paints, dict) or not paints:
        raise InputError(source, "palette 'paints' must be a non-empty object {name: code}")
    out: dict[str, int] = {}
    for name, code in paints.items():
        key = str(name).strip().lower()
        if not key or len(key) > 64:
            raise InputError(source, f"palette paint name {name!r} must be 1-64 characters")
        if isinstance(code, bool) or not isinstance(code, int) or not 0 <= code <= MAX_CODE:
            raise InputError(source, f"palette code of '{key}' must be an integer in "
                                     f"[0, {MAX_CODE}], got {code!r}")
        if key in out:
            raise InputError(source, f"palette names '{key}' twice")
        out[key] = code
    return out


def load_palette(path: str | os.PathLike | None = None) -> Palette:
    """The default palette, extended by a palette file when given.

    Entries in the file may add new paints; they may not move an existing paint to another code.
    """
    paints = dict(DEFAULT_PAINTS)
    if path is None:
        return Palette(paints)
    p = Path(path)
    doc = read_json(p, what="a palette file", max_depth=4)
    extra = doc.get("paints") if isinstance(doc, dict) else None
    if not isinstance(extra, dict):
        raise InputError(p, "not a palette file (expected JSON {\"paints\": {name: code}})")
    for name, code in checked_paints(extra, p).items():
        if name in paints and paints[name] != code:
            raise InputError(p, f"paint '{name}' already has class code {paints[name]}")
        paints[name] = code
    try:
        return Palette(paints)
    except ValueError as e:
        raise InputError(p, str(e)) from None
