"""Progress bars (tqdm.auto) that stay quiet when the CLI's stderr is not a terminal.

Library code wraps long loops in :func:`pbar`. In notebooks bars show; the ``spcp`` command
calls :func:`set_enabled` with ``sys.stderr.isatty()`` so piped logs and error output stay clean.
"""
from __future__ import annotations

from tqdm.auto import tqdm

_enabled: bool | None = None


def set_enabled(flag: bool | None) -> None:
    """Force bars on (True) or off (False); None restores the default (on)."""
    global _enabled
    _enabled = flag


def enabled() -> bool:
    return True if _enabled is None else _enabled


def pbar(iterable=None, *, total=None, desc=None, **kwargs):
    """A tqdm.auto bar, disabled when progress is switched off."""
    return tqdm(iterable, total=total, desc=desc, disable=not enabled(), **kwargs)
