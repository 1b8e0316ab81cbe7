"""A KUKA KRL source (``.src``) of a :class:`spcp.export.program.RobotProgram`.

``DEF name( )`` ... ``END``: ``BAS(#INITMOV,0)``, the tool and base frames (``$TOOL``,
``$BASE``: the user's TCP and the trajectory's frame in the world, as ``FRAME`` aggregates
``{X, Y, Z, A, B, C}``, mm and degrees, ``A B C`` = rotations about z, y, x), the approach
with ``PTP`` (the gun off), the path as ``LIN`` moves (``C_DIS`` fly-by within
``$APO.CDIS``, or stops), each preceded by ``$VEL.CP`` (m/s) where the speed changes, and a
``TRIGGER WHEN DISTANCE=1 DELAY=0 DO $OUT[n]=...`` before the move at whose end point the gun
switches (DISTANCE=1: at the end point, the middle of its fly-by arc; a plain ``$OUT``
assignment would switch in the advance run, before the robot gets there). Dwells are
``WAIT SEC``. The approach's ``PTP`` gives no Status and Turn (S, T): without the robot's
kinematics the tool cannot choose them (the header says what is not checked). KUKA's tools
spray along their x axis by convention, so that is the default spray axis here.
"""
from __future__ import annotations

import numpy as np

from spcp.export.program import RobotProgram, header_lines, zyx_euler_deg

#: $VEL.ORI1 / ORI2 at least, deg/s (BAS(#INITMOV)'s default is 200)
ORI_DEG_S = 200.0


def _num(v: float, digits: int) -> str:
    s = f"{float(v):.{digits}f}"
    if "." in s:
        s = s.rstrip("0").rstrip(".")
    return "0" if s in ("-0", "") else s


def _frame(p: np.ndarray, abc: np.ndarray) -> str:
    return (f"{{X {_num(p[0], 3)}, Y {_num(p[1], 3)}, Z {_num(p[2], 3)}, "
            f"A {_num(abc[0], 4)}, B {_num(abc[1], 4)}, C {_num(abc[2], 4)}}}")


def krl_text(program: RobotProgram, *, name: str) -> str:
    """The KRL source's text (``DEF name( )`` ... ``END``)."""
    o = program.options
    out = o.gun_output or "1"
    abc = zyx_euler_deg(program.quat_wxyz)
    t, w = o.tool, o.wobj
    ori = max(ORI_DEG_S, max(m.ori_deg_s for m in program.moves if m.kind == "path")
              if any(m.kind == "path" for m in program.moves) else ORI_DEG_S)
    lines = [f"DEF {name}( )"]
    lines += [f"; {line}" for line in header_lines(program, "KUKA KRL")]
    lines += [f"; Gun: $OUT[{out}] (TRUE = spraying).", "BAS(#INITMOV, 0)",
              f"$TOOL = {_frame(np.array(t.position_mm), np.array(t.euler_deg()))}",
              f"$BASE = {_frame(np.array(w.position_mm), np.array(w.euler_deg()))}",
              f"$APO.CDIS = {_num(max(o.zone_mm, 0.0), 3)}",
              # the orientation may turn as fast as the path's timing asks (the TCP speed
              # then governs every move)
              f"$VEL.ORI1 = {_num(ori, 1)}", f"$VEL.ORI2 = {_num(ori, 1)}",
              f"$OUT[{out}] = FALSE"]
    state = False
    vel = None
    for k, m in enumerate(program.moves):
        v = _num(m.speed_mm_s * 1e-3, 6)
        target = _frame(program.position_mm[m.pose], abc[m.pose])
        if k == 0:
            lines.append(f"PTP {target}")
            continue
        if v != vel:
            lines.append(f"$VEL.CP = {v}")
            vel = v
        if m.gun is not None and m.gun != state:
            lines.append(f"TRIGGER WHEN DISTANCE=1 DELAY=0 DO $OUT[{out}] = "
                         f"{'TRUE' if m.gun else 'FALSE'}")
            state = m.gun
        lines.append(f"LIN {target}" + ("" if m.fine else " C_DIS"))
        for seconds, gun in m.waits:
            lines.append(f"WAIT SEC {_num(seconds, 4)}")
            if gun != state:
                lines.append(f"$OUT[{out}] = {'TRUE' if gun else 'FALSE'}")
                state = gun
    lines += [f"$OUT[{out}] = FALSE", "END", ""]
    return "\n".join(lines)
