"""An independent reader of the RAPID and KRL subsets ``spcp export`` writes, with a grammar.

Written from the languages' documentation, not from spcp.export: every line must match one
statement kind of the subset (a regular expression per kind, aggregates parsed by a small
recursive-descent parser and checked against their data type's shape), identifiers must be
declared before use, and the program is executed symbolically: the poses the robot moves to,
each move's TCP speed, and where the gun's output switches. Nothing here imports spcp.

RAPID (ABB): ``MODULE``/``ENDMODULE``, ``!`` comments, ``PERS tooldata``/``wobjdata``,
``CONST zonedata``/``speeddata``/``robtarget``, ``VAR triggdata``, ``PROC main()``/``ENDPROC``,
``ConfJ``/``ConfL \\Off``, ``SetDO``, ``TriggIO``, ``MoveJ``, ``MoveL``, ``TriggL``,
``WaitTime \\InPos``.

KRL (KUKA): ``DEF name( )``/``END``, ``;`` comments, ``BAS(#INITMOV, 0)``, ``$TOOL``/``$BASE``
frames, ``$APO.CDIS``, ``$VEL.CP``, ``$VEL.ORI1/2``, ``$OUT[n] = TRUE|FALSE``, ``PTP``,
``LIN ... [C_DIS]``, ``TRIGGER WHEN DISTANCE=0|1 DELAY=0 DO $OUT[n] = ...``, ``WAIT SEC``.
"""
from __future__ import annotations

import math
import re
from dataclasses import dataclass, field

NUM = r"[-+]?(?:\d+\.?\d*|\.\d+)(?:[Ee][-+]?\d+)?"
IDENT = r"[A-Za-z][A-Za-z0-9_]*"


class ProgramError(ValueError):
    """A line outside the subset's grammar, or a program that does not make sense."""


# --------------------------------------------------------------------------- aggregates
def parse_aggregate(text: str):
    """RAPID aggregate ``[a, [b, c], "s", TRUE]`` -> nested lists of float / str / bool."""
    pos = 0

    def skip() -> None:
        nonlocal pos
        while pos < len(text) and text[pos] in " \t":
            pos += 1

    def value():
        nonlocal pos
        skip()
        if pos >= len(text):
            raise ProgramError(f"aggregate ends early: {text!r}")
        c = text[pos]
        if c == "[":
            pos += 1
            items = [value()]
            skip()
            while pos < len(text) and text[pos] == ",":
                pos += 1
                items.append(value())
                skip()
            if pos >= len(text) or text[pos] != "]":
                raise ProgramError(f"missing ']' in {text!r}")
            pos += 1
            return items
        if c == '"':
            end = text.index('"', pos + 1)
            s = text[pos + 1:end]
            pos = end + 1
            return s
        m = re.compile(r"TRUE|FALSE").match(text, pos)
        if m:
            pos = m.end()
            return m.group() == "TRUE"
        m = re.compile(NUM).match(text, pos)
        if not m:
            raise ProgramError(f"bad value at {text[pos:pos + 12]!r}")
        pos = m.end()
        return float(m.group())

    v = value()
    skip()
    if pos != len(text):
        raise ProgramError(f"trailing text after aggregate: {text[pos:]!r}")
    return v


def _shape(v):
    """The nesting shape of an aggregate: 'n' number, 'b' bool, 's' string, lists."""
    if isinstance(v, list):
        return [_shape(x) for x in v]
    return "b" if isinstance(v, bool) else "s" if isinstance(v, str) else "n"


POSE = [["n"] * 3, ["n"] * 4]
SHAPES = {
    "robtarget": [["n"] * 3, ["n"] * 4, ["n"] * 4, ["n"] * 6],
    "speeddata": ["n"] * 4,
    "zonedata": ["b"] + ["n"] * 6,
    "tooldata": ["b", POSE, ["n", ["n"] * 3, ["n"] * 4, "n", "n", "n"]],
    "wobjdata": ["b", "b", "s", POSE, POSE],
}


# --------------------------------------------------------------------------- RAPID
RAPID_RULES = {
    "module": re.compile(rf"MODULE ({IDENT})"),
    "endmodule": re.compile(r"ENDMODULE"),
    "comment": re.compile(r"!.*"),
    "decl": re.compile(rf"(PERS|CONST) (tooldata|wobjdata|zonedata|speeddata|robtarget) "
                       rf"({IDENT}) := (\[.*\]);"),
    "var": re.compile(rf"VAR triggdata ({IDENT});"),
    "proc": re.compile(r"PROC main\(\)"),
    "endproc": re.compile(r"ENDPROC"),
    "conf": re.compile(r"Conf[JL] \\Off;"),
    "setdo": re.compile(rf"SetDO ({IDENT}), ([01]);"),
    "triggio": re.compile(rf"TriggIO ({IDENT}), ({NUM}) \\DOp:=({IDENT}), ([01]);"),
    "movej": re.compile(rf"MoveJ ({IDENT}), ({IDENT}), (fine|{IDENT}), ({IDENT}) "
                        rf"\\WObj:=({IDENT});"),
    "movel": re.compile(rf"MoveL ({IDENT}), ({IDENT}), (fine|{IDENT}), ({IDENT}) "
                        rf"\\WObj:=({IDENT});"),
    "triggl": re.compile(rf"TriggL ({IDENT}), ({IDENT}), ({IDENT}), (fine|{IDENT}), ({IDENT}) "
                         rf"\\WObj:=({IDENT});"),
    "wait": re.compile(rf"WaitTime \\InPos, ({NUM});"),
}
#: where each statement kind may stand: in the module's data part or in the procedure
RAPID_WHERE = {"decl": "data", "var": "data", "conf": "proc", "setdo": "proc",
               "triggio": "proc", "movej": "proc", "movel": "proc", "triggl": "proc",
               "wait": "proc"}


@dataclass
class Move:
    """One motion the program commands: its target pose, TCP speed (mm/s, None for a joint
    move), whether it stops there, and the gun's state from its end point on."""

    x_mm: tuple[float, float, float]
    quat_wxyz: tuple[float, float, float, float] | None
    abc_deg: tuple[float, float, float] | None
    speed_mm_s: float | None
    fine: bool
    gun: bool
    wait_s: float = 0.0
    gun_after_wait: bool | None = None


@dataclass
class Program:
    name: str
    moves: list[Move] = field(default_factory=list)
    tool: object = None
    base: object = None
    events: list[tuple[int, bool]] = field(default_factory=list)   # (move index, new state)
    statements: dict[str, int] = field(default_factory=dict)


def read_rapid(text: str) -> Program:
    """Parse and run a RAPID module of the subset; ProgramError on anything outside it."""
    lines = [ln.strip() for ln in text.splitlines() if ln.strip()]
    if not lines or not RAPID_RULES["module"].fullmatch(lines[0]):
        raise ProgramError("a module starts with MODULE name")
    if lines[-1] != "ENDMODULE":
        raise ProgramError("a module ends with ENDMODULE")
    prog = Program(RAPID_RULES["module"].fullmatch(lines[0]).group(1))
    data: dict[str, tuple[str, object]] = {}
    trig: dict[str, tuple[str, float, bool] | None] = {}
    signal_state: dict[str, bool] = {}
    where = "data"
    gun_signal = None
    for ln in lines[1:-1]:
        kind = next((k for k, rx in RAPID_RULES.items() if rx.fullmatch(ln)), None)
        if kind is None:
            raise ProgramError(f"not in the RAPID subset: {ln!r}")
        prog.statements[kind] = prog.statements.get(kind, 0) + 1
        m = RAPID_RULES[kind].fullmatch(ln)
        if kind == "comment":
            continue
        if kind == "proc":
            if where != "data":
                raise ProgramError("a second PROC")
            where = "proc"
            continue
        if kind == "endproc":
            if where != "proc":
                raise ProgramError("ENDPROC without PROC")
            where = "done"
            continue
        if RAPID_WHERE.get(kind) != where:
            raise ProgramError(f"{kind} statement in the {where} part: {ln!r}")
        if kind == "decl":
            _, typ, name, agg = m.groups()
            if name in data or name in trig:
                raise ProgramError(f"{name} declared twice")
            if len(name) > 32:
                raise ProgramError(f"identifier longer than 32 characters: {name}")
            val = parse_aggregate(agg)
            if _shape(val) != SHAPES[typ]:
                raise ProgramError(f"{typ} {name} has the wrong structure: {_shape(val)}")
            if typ in ("robtarget",):
                q = val[1]
                if abs(math.sqrt(sum(c * c for c in q)) - 1.0) > 1e-5:
                    raise ProgramError(f"{name}: the quaternion is not unit length")
            data[name] = (typ, val)
        elif kind == "conf":
            continue
        elif kind == "var":
            trig[m.group(1)] = None
        elif kind == "triggio":
            name, dist, sig, value = m.groups()
            if name not in trig:
                raise ProgramError(f"TriggIO on undeclared {name}")
            if float(dist) != 0.0:
                raise ProgramError("the gun triggers at the end point (distance 0)")
            trig[name] = (sig, float(dist), value == "1")
            gun_signal = gun_signal or sig
            if sig != gun_signal:
                raise ProgramError("one gun signal")
        elif kind == "setdo":
            sig, value = m.groups()
            gun_signal = gun_signal or sig
            if sig != gun_signal:
                raise ProgramError("one gun signal")
            new = value == "1"
            if prog.moves and new != signal_state.get(sig, False):
                last = prog.moves[-1]
                if not last.fine:
                    raise ProgramError("SetDO after a fly-by point switches early")
                last.gun_after_wait = new
                prog.events.append((len(prog.moves) - 1, new))
            signal_state[sig] = new
        elif kind == "wait":
            if not prog.moves or not prog.moves[-1].fine:
                raise ProgramError("WaitTime after a fly-by point")
            prog.moves[-1].wait_s += float(m.group(1))
        else:  # a move
            if kind == "triggl":
                target, speed, tname, zone, tool, wobj = m.groups()
            else:
                target, speed, zone, tool, wobj = m.groups()
                tname = None
            for ident, typ in ((target, "robtarget"), (speed, "speeddata"), (tool, "tooldata"),
                               (wobj, "wobjdata")) + (((zone, "zonedata"),) if zone != "fine"
                                                      else ()):
                if ident not in data or data[ident][0] != typ:
                    raise ProgramError(f"{ident} is not a declared {typ}")
            if kind == "movej" and prog.moves:
                raise ProgramError("the joint move is the first one (the approach)")
            prog.tool, prog.base = data[tool][1], data[wobj][1]
            state = signal_state.get(gun_signal, False) if gun_signal else False
            if tname is not None:
                if trig.get(tname) is None:
                    raise ProgramError(f"TriggL with {tname} before its TriggIO")
                sig, _, value = trig[tname]
                if value != state:
                    prog.events.append((len(prog.moves), value))
                state = value
                signal_state[sig] = value
            rt = data[target][1]
            sp = data[speed][1]
            prog.moves.append(Move(tuple(rt[0]), tuple(rt[1]), None,
                                   None if kind == "movej" else sp[0], zone == "fine", state))
    if where != "done":
        raise ProgramError("PROC main() ... ENDPROC missing")
    return prog


# --------------------------------------------------------------------------- KRL
FRAME = r"\{[^{}]*\}"
KRL_RULES = {
    "comment": re.compile(r";.*"),
    "bas": re.compile(r"BAS\(#INITMOV, ?0\)"),
    "frame": re.compile(rf"\$(TOOL|BASE) = ({FRAME})"),
    "sysvar": re.compile(rf"\$(APO\.CDIS|VEL\.CP|VEL\.ORI1|VEL\.ORI2) = ({NUM})"),
    "out": re.compile(r"\$OUT\[(\d+)\] = (TRUE|FALSE)"),
    "ptp": re.compile(rf"PTP ({FRAME})"),
    "lin": re.compile(rf"LIN ({FRAME})( C_DIS)?"),
    "trigger": re.compile(r"TRIGGER WHEN DISTANCE=([01]) DELAY=0 DO \$OUT\[(\d+)\] = "
                          r"(TRUE|FALSE)"),
    "wait": re.compile(rf"WAIT SEC ({NUM})"),
}


def parse_frame(text: str) -> dict[str, float]:
    """``{X 1, Y 2, Z 3, A 4, B 5, C 6}`` -> {"X": 1.0, ...}; exactly those six, in order."""
    body = text.strip()
    if not (body.startswith("{") and body.endswith("}")):
        raise ProgramError(f"not a frame: {text!r}")
    out = {}
    items = body[1:-1].split(",")
    for item in items:
        m = re.fullmatch(rf"\s*([XYZABC]) ({NUM})\s*", item)
        if not m:
            raise ProgramError(f"bad frame component {item!r}")
        out[m.group(1)] = float(m.group(2))
    if len(items) != 6 or list(out) != list("XYZABC"):
        raise ProgramError(f"a frame has X Y Z A B C in order, got {list(out)}")
    return out


def read_krl(text: str) -> Program:
    """Parse and run a KRL source of the subset; ProgramError on anything outside it."""
    lines = [ln.strip() for ln in text.splitlines() if ln.strip()]
    m = re.fullmatch(rf"DEF ({IDENT})\( ?\)", lines[0]) if lines else None
    if not m:
        raise ProgramError("a source starts with DEF name( )")
    if lines[-1] != "END":
        raise ProgramError("a source ends with END")
    prog = Program(m.group(1))
    vel = None
    pending: tuple[int, bool] | None = None
    outs: dict[int, bool] = {}
    gun = None
    seen_bas = False
    for ln in lines[1:-1]:
        kind = next((k for k, rx in KRL_RULES.items() if rx.fullmatch(ln)), None)
        if kind is None:
            raise ProgramError(f"not in the KRL subset: {ln!r}")
        prog.statements[kind] = prog.statements.get(kind, 0) + 1
        m = KRL_RULES[kind].fullmatch(ln)
        if kind == "comment":
            continue
        if kind == "bas":
            seen_bas = True
        elif kind == "frame":
            fr = parse_frame(m.group(2))
            if m.group(1) == "TOOL":
                prog.tool = fr
            else:
                prog.base = fr
        elif kind == "sysvar":
            if m.group(1) == "VEL.CP":
                vel = float(m.group(2))
                if not 0 < vel <= 10:
                    raise ProgramError(f"$VEL.CP {vel} m/s")
        elif kind == "out":
            n, value = int(m.group(1)), m.group(2) == "TRUE"
            gun = gun or n
            if n != gun:
                raise ProgramError("one gun output")
            if prog.moves and value != outs.get(n, False):
                last = prog.moves[-1]
                if not (last.fine and last.wait_s > 0):
                    raise ProgramError("a plain $OUT between moves switches in the advance run")
                last.gun_after_wait = value
                prog.events.append((len(prog.moves) - 1, value))
            outs[n] = value
        elif kind == "trigger":
            dist, n, value = m.groups()
            gun = gun or int(n)
            if int(n) != gun or dist != "1":
                raise ProgramError("the gun triggers at the end point of its move")
            pending = (int(n), value == "TRUE")
        elif kind == "wait":
            if not prog.moves or not prog.moves[-1].fine:
                raise ProgramError("WAIT SEC after a fly-by point")
            prog.moves[-1].wait_s += float(m.group(1))
        else:  # ptp or lin
            if not seen_bas or prog.tool is None or prog.base is None:
                raise ProgramError("a move before BAS(#INITMOV), $TOOL and $BASE")
            if kind == "ptp" and prog.moves:
                raise ProgramError("the PTP is the first move (the approach)")
            fr = parse_frame(m.group(1))
            state = outs.get(gun, False) if gun else False
            if pending is not None:
                if kind != "lin":
                    raise ProgramError("TRIGGER before a PTP")
                if pending[1] != state:
                    prog.events.append((len(prog.moves), pending[1]))
                state = pending[1]
                outs[pending[0]] = state
                pending = None
            if kind == "lin" and vel is None:
                raise ProgramError("LIN before $VEL.CP")
            prog.moves.append(Move((fr["X"], fr["Y"], fr["Z"]), None,
                                   (fr["A"], fr["B"], fr["C"]),
                                   None if kind == "ptp" else vel * 1e3,
                                   kind == "ptp" or m.group(2) is None, state))
    if pending is not None:
        raise ProgramError("a TRIGGER without its move")
    return prog


# --------------------------------------------------------------------------- geometry
def quat_matrix(q) -> list[list[float]]:
    w, x, y, z = q
    return [[1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)],
            [2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)],
            [2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)]]


def abc_matrix(a_deg: float, b_deg: float, c_deg: float) -> list[list[float]]:
    """KUKA's A, B, C: R = Rz(A) Ry(B) Rx(C)."""
    a, b, c = (math.radians(v) for v in (a_deg, b_deg, c_deg))
    ca, sa, cb, sb, cc, sc = math.cos(a), math.sin(a), math.cos(b), math.sin(b), math.cos(c), \
        math.sin(c)
    return [[ca * cb, ca * sb * sc - sa * cc, ca * sb * cc + sa * sc],
            [sa * cb, sa * sb * sc + ca * cc, sa * sb * cc - ca * sc],
            [-sb, cb * sc, cb * cc]]


def angle_deg(r1, r2) -> float:
    """The angle of the rotation between two rotation matrices, degrees, from
    ||R1 - R2||_F = 2 sqrt(2) sin(angle / 2) (well conditioned for small angles, unlike the
    arc cosine of the trace)."""
    fro = math.sqrt(sum((r1[i][j] - r2[i][j]) ** 2 for i in range(3) for j in range(3)))
    return math.degrees(2.0 * math.asin(min(1.0, fro / (2.0 * math.sqrt(2.0)))))
