"""An ABB RAPID module of a :class:`spcp.export.program.RobotProgram`.

The module declares the tool (``PERS tooldata``, the user's TCP), the work object (``PERS
wobjdata``: the trajectory's frame in the world), a zone, one ``CONST speeddata`` per
distinct speed and one ``CONST robtarget`` per pose, and a ``PROC main`` that moves through
them: ``MoveJ`` to the approach pose, ``MoveL`` along the path (``TriggL`` where the gun
switches: ``TriggIO`` sets the gun's digital output at the move's end point, distance 0, so
it switches at that pose even in a fly-by zone), ``WaitTime`` at dwells, and ``MoveL`` to the
retract pose. Configuration monitoring is off (``ConfJ \\Off``, ``ConfL \\Off``) and every
robtarget's confdata is ``[0,0,0,0]``: without the robot's kinematics the tool cannot know
the configuration (the header says what is not checked). Numbers are written to 0.001 mm,
quaternions to 1e-7, speeds to 0.01 mm/s (RAPID's ``num`` is a 32-bit float).
"""
from __future__ import annotations

import numpy as np

from spcp.export.program import RobotProgram, header_lines

#: the robtargets' external axes: not used
NO_EXTERNAL_AXES = "[9E+09,9E+09,9E+09,9E+09,9E+09,9E+09]"


def _num(v: float, digits: int) -> str:
    s = f"{float(v):.{digits}f}"
    if "." in s:
        s = s.rstrip("0").rstrip(".")
    return "0" if s in ("-0", "") else s


def _pos(p: np.ndarray) -> str:
    return "[" + ",".join(_num(v, 3) for v in p) + "]"


def _quat(q: np.ndarray) -> str:
    return "[" + ",".join(_num(v, 7) for v in q) + "]"


def rapid_text(program: RobotProgram, *, name: str) -> str:
    """The RAPID module's text (``MODULE name ... ENDMODULE``)."""
    o = program.options
    signal = o.gun_output or "doGun"
    tool, wobj = f"t{name}", f"w{name}"
    zone = "fine" if o.zone_mm <= 0 else f"z{name}"
    lines = [f"MODULE {name}"]
    lines += [f"  ! {line}" for line in header_lines(program, "ABB RAPID")]
    lines.append(f"  ! Gun: digital output {signal} (1 = spraying).")
    t = o.tool
    lines.append(f"  PERS tooldata {tool} := [TRUE,[{_pos(np.array(t.position_mm))},"
                 f"{_quat(np.array(t.quat_wxyz))}],[1,[0,0,1],[1,0,0,0],0,0,0]];")
    w = o.wobj
    lines.append(f"  PERS wobjdata {wobj} := [FALSE,TRUE,\"\",[{_pos(np.array(w.position_mm))},"
                 f"{_quat(np.array(w.quat_wxyz))}],[[0,0,0],[1,0,0,0]]];")
    if o.zone_mm > 0:
        z = o.zone_mm
        lines.append(f"  CONST zonedata {zone} := [FALSE,{_num(z, 3)},{_num(z, 3)},"
                     f"{_num(z, 3)},{_num(0.1 * z, 4)},{_num(z, 3)},{_num(0.1 * z, 4)}];")
    speeds: dict[tuple[str, str], str] = {}
    for m in program.moves:
        key = (_num(m.speed_mm_s, 2), _num(m.ori_deg_s, 1))
        if key not in speeds:
            speeds[key] = f"v{name}_{len(speeds) + 1}"
            lines.append(f"  CONST speeddata {speeds[key]} := [{key[0]},{key[1]},5000,1000];")
    used = sorted({m.pose for m in program.moves})
    for i in used:
        lines.append(f"  CONST robtarget p{name}_{i} := [{_pos(program.position_mm[i])},"
                     f"{_quat(program.quat_wxyz[i])},[0,0,0,0],{NO_EXTERNAL_AXES}];")
    lines += [f"  VAR triggdata gunOn{name};", f"  VAR triggdata gunOff{name};", "",
              "  PROC main()", "    ConfJ \\Off;", "    ConfL \\Off;", f"    SetDO {signal}, 0;",
              f"    TriggIO gunOn{name}, 0 \\DOp:={signal}, 1;",
              f"    TriggIO gunOff{name}, 0 \\DOp:={signal}, 0;"]
    state = False
    for k, m in enumerate(program.moves):
        sp = speeds[(_num(m.speed_mm_s, 2), _num(m.ori_deg_s, 1))]
        zd = "fine" if m.fine else zone
        target = f"p{name}_{m.pose}"
        args = f"{tool} \\WObj:={wobj};"
        if k == 0:
            lines.append(f"    MoveJ {target}, {sp}, fine, {args}")
        elif m.gun is not None and m.gun != state:
            trig = f"gunOn{name}" if m.gun else f"gunOff{name}"
            lines.append(f"    TriggL {target}, {sp}, {trig}, {zd}, {args}")
            state = m.gun
        else:
            lines.append(f"    MoveL {target}, {sp}, {zd}, {args}")
        for seconds, gun in m.waits:
            lines.append(f"    WaitTime \\InPos, {_num(seconds, 4)};")
            if gun != state:
                lines.append(f"    SetDO {signal}, {int(gun)};")
                state = gun
    lines += [f"    SetDO {signal}, 0;", "  ENDPROC", "ENDMODULE", ""]
    return "\n".join(lines)
