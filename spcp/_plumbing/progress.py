"""Progress bars (tqdm.auto) that stay quiet when the CLI's stderr is not a terminal.

Library code wraps long loops in :func:`pbar`. In notebooks bars show; the ``spcp`` command
calls :func:`set_enabled` with ``sys.stderr.isatty()`` so piped logs and error output stay clean.
One bar per long step: a bar opened while another is still open (a stage's booth, dataset and
training loops inside ``spcp reproduce``'s bar over its stages) stays silent, so a notebook cell
shows the outermost step's bar only, not one per inner loop.
"""
from __future__ import annotations

import sys
from collections.abc import Iterable
from typing import Any

_enabled: bool | None = None


def set_enabled(flag: bool | None) -> None:
    """Force bars on (True) or off (False); None restores the default (on)."""
    global _enabled
    _enabled = flag


def enabled() -> bool:
    return True if _enabled is None else _enabled


def _open_bars() -> int:
    """Bars shown and not yet closed (tqdm drops a disabled or closed bar from this set)."""
    std = sys.modules.get("tqdm.std")  # no tqdm imported yet: no bar open
    if std is None:
        return 0
    return sum(1 for b in list(std.tqdm._instances) if not getattr(b, "disable", True))


def pbar(iterable: Iterable[Any] | None = None, *, total: float | None = None,
         desc: str | None = None, **kwargs: Any) -> Any:
    """A tqdm.auto bar, disabled when progress is switched off or another bar is open.

    tqdm.auto (with asyncio, 30-70 ms) is imported at the first bar, not with this module:
    a short ``spcp simulate`` opens none.
    """
    from tqdm.auto import tqdm

    nested = _open_bars() > 0
    return tqdm(iterable, total=total, desc=desc, disable=nested or not enabled(), **kwargs)
