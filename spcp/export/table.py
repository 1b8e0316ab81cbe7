"""A robot program as a table of TCP poses with gun events: ``spcp-robot-path/1`` CSV or JSON.

For a robot or an offline-programming tool that reads neither RAPID nor KRL. One row per
move of the program (:class:`spcp.export.program.RobotProgram`), in order:

``i`` (row), ``kind`` (approach / path / retract), ``t_s`` (time at the pose, from the
approach pose), ``x_mm y_mm z_mm`` (the TCP in the work-object frame), ``qw qx qy qz`` (the
tool orientation; the spray axis is the tool axis named in the header), ``speed_mm_s`` (TCP
speed of the move onto the pose; empty on the first row, a joint move), ``fine`` (1: stop
there), ``gun`` (the gun's state from the pose on, 0/1), ``event`` (``on`` / ``off`` where
it switches there, else empty), ``wait_s`` (seconds to stand there, with the gun as
``gun_after_wait`` afterwards).

The CSV starts with ``#`` comment lines (format, frames, what is not checked); the JSON holds
the same rows under ``"poses"`` beside ``"format"``, ``"tool"``, ``"wobj"``,
``"spray_axis"``, ``"gun_output"`` and ``"not_checked"``.
"""
from __future__ import annotations

import csv
import io
import json
from typing import Any

import numpy as np

from spcp.export.program import NOT_CHECKED, RobotProgram, header_lines

FORMAT = "spcp-robot-path/1"
COLUMNS = ("i", "kind", "t_s", "x_mm", "y_mm", "z_mm", "qw", "qx", "qy", "qz", "speed_mm_s",
           "fine", "gun", "event", "wait_s", "gun_after_wait")


def rows(program: RobotProgram) -> list[dict[str, Any]]:
    """One dict per move (the columns of :data:`COLUMNS`)."""
    out = []
    state, t = False, 0.0
    prev = None
    for k, m in enumerate(program.moves):
        p, q = program.position_mm[m.pose], program.quat_wxyz[m.pose]
        if prev is not None:
            t += float(np.linalg.norm(p - prev)) / m.speed_mm_s if m.speed_mm_s > 0 else 0.0
        event = ""
        if m.gun is not None and m.gun != state:
            event, state = ("on" if m.gun else "off"), m.gun
        wait = sum(s for s, _ in m.waits)
        after = state
        for _, g in m.waits:
            if g != after:
                event = (event + ";" if event else "") + ("on" if g else "off") + "@wait"
                after = g
        out.append({"i": k, "kind": m.kind, "t_s": round(t, 6),
                    **{c: round(float(v), 4) for c, v in zip(("x_mm", "y_mm", "z_mm"), p)},
                    **{c: round(float(v), 8) for c, v in zip(("qw", "qx", "qy", "qz"), q)},
                    "speed_mm_s": "" if k == 0 else round(m.speed_mm_s, 4),
                    "fine": int(m.fine), "gun": int(state), "event": event,
                    "wait_s": round(wait, 6), "gun_after_wait": int(after)})
        t += wait
        state = after
        prev = p
    return out


def _meta(program: RobotProgram) -> dict[str, Any]:
    o = program.options
    return {"format": FORMAT, "units": {"position": "mm", "time": "s", "speed": "mm/s"},
            "frame": "TCP in the work-object frame (the trajectory's camera frame)",
            "spray_axis": program.spray_axis,
            "tool": {"position_mm": list(o.tool.position_mm), "quat_wxyz": list(o.tool.quat_wxyz)},
            "wobj": {"position_mm": list(o.wobj.position_mm), "quat_wxyz": list(o.wobj.quat_wxyz)},
            "gun_output": o.gun_output or "gun", "duration_s": program.duration_s,
            "not_checked": NOT_CHECKED}


def csv_text(program: RobotProgram) -> str:
    """The CSV: ``#`` header lines, then :data:`COLUMNS` and one row per move."""
    buf = io.StringIO()
    meta = _meta(program)
    buf.write(f"# {FORMAT}\n")
    for line in header_lines(program, "CSV"):
        buf.write(f"# {line}\n")
    buf.write(f"# tool {json.dumps(meta['tool'])}\n# wobj {json.dumps(meta['wobj'])}\n")
    w = csv.DictWriter(buf, fieldnames=COLUMNS, lineterminator="\n")
    w.writeheader()
    w.writerows(rows(program))
    return buf.getvalue()


def json_text(program: RobotProgram) -> str:
    """The JSON document (``"poses"``: the rows)."""
    return json.dumps({**_meta(program), "header": header_lines(program, "JSON"),
                       "poses": rows(program)}, indent=1) + "\n"
