"""The editor's small matplotlib plot: f1 and f2 over the edits (Agg, off any pyplot state)."""
from __future__ import annotations

import io

import numpy as np


def history_figure():
    """(figure, f1 axes, f2 axes, f1 line, f2 line), made once and redrawn per update."""
    from matplotlib.figure import Figure
    from matplotlib.ticker import MaxNLocator

    fig = Figure(figsize=(4.1, 1.9), dpi=90)
    fig.subplots_adjust(left=0.19, right=0.81, bottom=0.24, top=0.86)  # fixed: layout is slow
    ax = fig.add_subplot()
    ax2 = ax.twinx()
    # f1 solid on top, f2 dashed with hollow markers under it: each autoscaled axis spans
    # its own range, so two updates (or any that move both alike) would draw the same line
    (l1,) = ax.plot([], [], "o-", color="tab:red", ms=3.5, lw=1.4, label="f1")
    (l2,) = ax2.plot([], [], "s--", color="tab:blue", ms=5, lw=1.1, mfc="none", label="f2")
    ax.set_zorder(ax2.get_zorder() + 1)
    ax.patch.set_visible(False)  # the twin's line shows through the f1 axes on top
    ax.xaxis.set_major_locator(MaxNLocator(integer=True))
    ax.set_xlabel("update #")
    ax.set_ylabel("f1 color RMSE (RGB)", color="tab:red")
    ax2.set_ylabel("f2 spray time (s)", color="tab:blue")
    ax.set_title("objectives while editing", fontsize=9)
    for a in (ax, ax2):
        a.ticklabel_format(axis="y", useOffset=False)  # plain values, no "1e-8+7.3788e-1"
        a.tick_params(labelsize=7)
        a.yaxis.label.set_size(8)
    ax.xaxis.label.set_size(8)
    return fig, ax, ax2, l1, l2


def history_png(f_history: list[tuple[float, float]], cache=None) -> bytes:
    """A small PNG of f1 and f2 over the edits."""
    fig, ax, ax2, l1, l2 = cache or history_figure()
    f = np.asarray(f_history, dtype=float).reshape(-1, 2)
    i = np.arange(1, len(f) + 1)
    l1.set_data(i, f[:, 0])
    l2.set_data(i, f[:, 1])
    for a, col in ((ax, f[:, 0]), (ax2, f[:, 1])):
        lo, hi = (col.min(), col.max()) if len(col) else (0.0, 1.0)
        pad = 0.08 * (hi - lo) or 0.05 * abs(hi) or 0.05
        a.set_ylim(lo - pad, hi + pad)
    ax.set_xlim(0.5, max(2, len(f)) + 0.5)
    buf = io.BytesIO()
    fig.savefig(buf, format="png")
    return buf.getvalue()
