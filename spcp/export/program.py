"""A trajectory as a robot program: poses, speeds, gun events, approach and retract.

:func:`build_program` turns a :class:`spcp.physics.trajectory.Trajectory` (nozzle poses in the
camera frame, metres, tool +z along the spray) into a :class:`RobotProgram`, the neutral form
the writers (:mod:`spcp.export.rapid`, :mod:`spcp.export.krl`, :mod:`spcp.export.table`)
print:

- every trajectory row becomes a linear move to its pose, in millimetres, in the work-object
  frame (the trajectory's frame: ``ExportOptions.wobj`` places it in the robot's world, so
  the controller, not this tool, does that transform);
- each move's TCP speed is the trajectory's own timing, ``|p_i - p_(i-1)| / (t_i - t_(i-1))``
  (its orientation speed likewise, so that the TCP speed governs);
- the gun is a digital output switched *at* the pose where the trajectory's gun state
  changes (a trigger at the move's end point, fly-by zones included);
- an approach pose before the first and a retract pose after the last, ``standoff_m`` back
  along the spray axis, reached with the gun off at ``approach_speed_m_s``;
- a zero-length step (a dwell, e.g. a fixed-point spray) becomes a stop at a fine point
  and a wait of its duration, the gun switched there directly.

The tool axis that sprays is the tool's z (ABB's convention, RAPID's default here) or its x
(KUKA's, KRL's default): the exported orientation is the trajectory's, turned about the tool
y axis when x is the spray axis. Nothing here checks reachability, joint limits,
singularities or collisions: that needs the robot's kinematics and cell, which this tool does
not have (every file's header says so: :data:`NOT_CHECKED`).
"""
from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from spcp._plumbing.errors import InputError
from spcp.physics.trajectory import Trajectory

#: what an exported program's header says is not checked
NOT_CHECKED = (
    "NOT CHECKED by spcp: reachability of each pose, joint limits, singularities, the robot's "
    "configuration (left to the controller), collisions with the part, the booth or the robot "
    "itself, and the tool's load data. These need the robot's kinematics and cell model, which "
    "spcp does not have: simulate the program (RobotStudio, KUKA.Sim, ...) or run it at reduced "
    "speed before painting. The gun output switches at the poses where the trajectory turns "
    "the gun; the gun's own opening and closing lag is not compensated.")

#: below this the TCP does not move between two rows (a dwell), mm
STILL_MM = 1e-3
#: below this the tool does not turn between two rows, degrees
STILL_DEG = 1e-4
#: orientation speed of every move at least, deg/s (the TCP speed then governs)
MIN_ORI_DEG_S = 500.0
#: the most poses a program may have
MAX_POSES = 200_000


def quat_multiply(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Hamilton product of (..., 4) quaternions (w, x, y, z)."""
    aw, ax, ay, az = np.moveaxis(np.asarray(a, dtype=np.float64), -1, 0)
    bw, bx, by, bz = np.moveaxis(np.asarray(b, dtype=np.float64), -1, 0)
    return np.stack([aw * bw - ax * bx - ay * by - az * bz, aw * bx + ax * bw + ay * bz - az * by,
                     aw * by - ax * bz + ay * bw + az * bx, aw * bz + ax * by - ay * bx + az * bw],
                    axis=-1)


def quat_to_matrix(q: np.ndarray) -> np.ndarray:
    """(..., 3, 3) rotation matrices of unit quaternions (..., 4) (w, x, y, z)."""
    w, x, y, z = np.moveaxis(np.asarray(q, dtype=np.float64), -1, 0)
    return np.stack([
        np.stack([1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)], -1),
        np.stack([2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)], -1),
        np.stack([2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)], -1)], -2)


def quat_angle_deg(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """(...) angle of the rotation from a to b, degrees (unit quaternions, either sign)."""
    d = np.abs(np.sum(np.asarray(a) * np.asarray(b), axis=-1))
    return np.asarray(np.degrees(2.0 * np.arccos(np.clip(d, 0.0, 1.0))))


def zyx_euler_deg(q: np.ndarray) -> np.ndarray:
    """(..., 3) KUKA's A, B, C (degrees) of unit quaternions: R = Rz(A) Ry(B) Rx(C)."""
    R = quat_to_matrix(q)
    b = np.arcsin(np.clip(-R[..., 2, 0], -1.0, 1.0))
    a = np.arctan2(R[..., 1, 0], R[..., 0, 0])
    c = np.arctan2(R[..., 2, 1], R[..., 2, 2])
    gimbal = np.abs(R[..., 2, 0]) > 1 - 1e-12  # B = +-90 deg: A and C share one rotation
    a = np.where(gimbal, np.arctan2(-R[..., 0, 1], R[..., 1, 1]), a)
    c = np.where(gimbal, 0.0, c)
    return np.degrees(np.stack([a, b, c], axis=-1))


#: the tool-frame turn that puts the spray axis (trajectory tool +z) onto the tool's x:
#: x_tool = z_traj, y_tool = y_traj, z_tool = -x_traj (a -90 deg turn about y)
SPRAY_ON_X = np.array([np.cos(np.pi / 4), 0.0, -np.sin(np.pi / 4), 0.0])


@dataclass(frozen=True)
class Frame:
    """A frame's pose: position in millimetres and a unit quaternion (w, x, y, z).

    Used for the tool (the TCP in the robot's flange frame) and the work object (the
    trajectory's frame, the camera frame, in the robot's world frame).
    """

    position_mm: tuple[float, float, float] = (0.0, 0.0, 0.0)
    quat_wxyz: tuple[float, float, float, float] = (1.0, 0.0, 0.0, 0.0)

    def __post_init__(self) -> None:
        p = np.asarray(self.position_mm, dtype=np.float64).reshape(-1)
        q = np.asarray(self.quat_wxyz, dtype=np.float64).reshape(-1)
        if p.shape != (3,) or not np.all(np.isfinite(p)) or np.abs(p).max() > 1e6:
            raise InputError("frame", f"a position is three finite values within 1 km (mm), "
                                      f"got {self.position_mm!r}")
        n = float(np.linalg.norm(q)) if q.shape == (4,) and np.all(np.isfinite(q)) else 0.0
        if abs(n - 1.0) > 1e-3:
            raise InputError("frame", f"the quaternion must be unit length (w x y z), got "
                                      f"{self.quat_wxyz!r}")
        object.__setattr__(self, "position_mm", tuple(float(v) for v in p))
        object.__setattr__(self, "quat_wxyz", tuple(float(v) for v in q / n))

    @classmethod
    def parse(cls, values: list[float] | tuple[float, ...] | None, what: str) -> "Frame":
        """A frame from ``X Y Z`` (mm) or ``X Y Z QW QX QY QZ``; InputError naming ``what``."""
        if values is None:
            return cls()
        v = [float(x) for x in values]
        if len(v) not in (3, 7):
            raise InputError(what, f"give X Y Z (mm) or X Y Z QW QX QY QZ, got {len(v)} values")
        try:
            return cls(tuple(v[:3]), tuple(v[3:]) if len(v) == 7  # type: ignore[arg-type]
                       else (1.0, 0.0, 0.0, 0.0))
        except InputError as e:
            raise InputError(what, e.problem) from None

    def euler_deg(self) -> tuple[float, float, float]:
        """KUKA A, B, C of the frame's orientation, degrees."""
        a, b, c = zyx_euler_deg(np.asarray(self.quat_wxyz))
        return float(a), float(b), float(c)


@dataclass(frozen=True)
class ExportOptions:
    """How a trajectory becomes a program.

    Attributes:
        tool: the TCP (the nozzle) in the robot's flange frame.
        wobj: the trajectory's frame (the camera frame) in the robot's world frame.
        standoff_m: approach and retract distance back along the spray axis, metres.
        approach_speed_m_s: speed of the approach and retract moves, m/s.
        gun_output: the gun's digital output: a signal name (RAPID, default ``doGun``) or an
            output number (KRL ``$OUT[n]``, default 1).
        zone_mm: the fly-by zone of the path's moves, mm (0: fine points).
        spray_axis: the tool axis that sprays, ``"z"`` or ``"x"`` (None: the format's
            convention, z for RAPID and the tables, x for KRL).
        name: the program's (module's, DEF's) name; None: from the output file's name.
        source: what the program was made from (for the header).
    """

    tool: Frame = field(default_factory=Frame)
    wobj: Frame = field(default_factory=Frame)
    standoff_m: float = 0.10
    approach_speed_m_s: float = 0.20
    gun_output: str | None = None
    zone_mm: float = 1.0
    spray_axis: str | None = None
    name: str | None = None
    source: str = ""

    def __post_init__(self) -> None:
        for name, lo, hi in (("standoff_m", 0.0, 5.0), ("approach_speed_m_s", 1e-3, 10.0),
                             ("zone_mm", 0.0, 200.0)):
            v = getattr(self, name)
            if isinstance(v, bool) or not (np.isfinite(v) and lo <= v <= hi):
                raise InputError(name, f"must be in {lo:g} to {hi:g}, got {v!r}")
        if self.spray_axis not in (None, "x", "z"):
            raise InputError("spray_axis", f"must be x or z, got {self.spray_axis!r}")


@dataclass(frozen=True)
class Move:
    """One linear move of the program.

    Attributes:
        pose: index into :attr:`RobotProgram.position_mm` of its end point.
        speed_mm_s: TCP speed, mm/s; ori_deg_s: orientation speed, deg/s.
        fine: stop at the end point (else fly by within the zone).
        gun: the gun's state from the end point on: True / False switches it there when it
            differs from the state before (a trigger at the end point), None leaves it.
        kind: ``"approach"``, ``"path"`` or ``"retract"``.
        waits: at the end point (then a fine point), ``(seconds, gun state after)`` pairs:
            stand still that long, then switch the gun to that state if it differs.
    """

    pose: int
    speed_mm_s: float
    ori_deg_s: float
    fine: bool
    gun: bool | None
    kind: str
    waits: tuple[tuple[float, bool], ...] = ()


@dataclass(frozen=True)
class RobotProgram:
    """The neutral program the writers print.

    Attributes:
        position_mm: (M, 3) poses in the work-object frame, mm.
        quat_wxyz: (M, 4) tool orientations (the export's tool convention).
        moves: the moves, in order; the first is the (joint) move to the approach pose.
        options: the options it was built with (frames, output, zone, name).
        spray_axis: ``"z"`` or ``"x"``.
        duration_s: the program's time from the approach pose to the retract pose, s.
    """

    position_mm: np.ndarray
    quat_wxyz: np.ndarray
    moves: tuple[Move, ...]
    options: ExportOptions
    spray_axis: str
    duration_s: float

    @property
    def gun_events(self) -> list[tuple[int, bool]]:
        """(pose index, new state) of every gun switch, in order."""
        out, state = [], False
        for m in self.moves:
            for g in (m.gun, *(g for _, g in m.waits)):
                if g is not None and g != state:
                    out.append((m.pose, g))
                    state = g
        return out


def build_program(traj: Trajectory, options: ExportOptions, *, default_axis: str = "z"
                  ) -> RobotProgram:
    """The :class:`RobotProgram` of one trajectory (see the module text).

    Args:
        traj: the trajectory (camera frame, metres, tool +z the spray axis).
        options: frames, stand-off, speeds, output, zone.
        default_axis: the spray axis when ``options.spray_axis`` is None.

    Raises:
        InputError: a trajectory with more than :data:`MAX_POSES` rows.
    """
    if len(traj) + 2 > MAX_POSES:
        raise InputError("trajectory", f"{len(traj)} poses (a program holds at most "
                                       f"{MAX_POSES - 2})")
    axis = options.spray_axis or default_axis
    q = np.asarray(traj.quat_wxyz, dtype=np.float64)
    if axis == "x":
        q = quat_multiply(q, SPRAY_ON_X)
    q = q / np.linalg.norm(q, axis=1, keepdims=True)
    q = np.where(q[:, :1] < 0, -q, q)  # one sign: w >= 0
    p = np.asarray(traj.position_m, dtype=np.float64) * 1e3
    spray = traj.direction()
    standoff = options.standoff_m * 1e3
    approach, retract = p[0] - standoff * spray[0], p[-1] - standoff * spray[-1]
    pos = np.vstack([approach[None], p, retract[None]])
    quat = np.vstack([q[:1], q, q[-1:]])
    v_air = options.approach_speed_m_s * 1e3
    fine_path = options.zone_mm <= 0
    dt = np.diff(traj.t_s)
    step = np.linalg.norm(np.diff(p, axis=0), axis=1)
    turn = quat_angle_deg(q[1:], q[:-1])
    on = traj.on
    moves = [Move(0, v_air, MIN_ORI_DEG_S, True, False, "approach")]
    # the move onto the first pose: the gun opens there if the trajectory starts on
    moves.append(Move(1, v_air, MIN_ORI_DEG_S, fine_path, bool(on[0]), "approach"))
    duration = (float(np.linalg.norm(pos[1] - pos[0])) / v_air)
    for i in range(len(dt)):
        j = i + 1  # trajectory row j is program pose j + 1
        gun = bool(on[j]) if j < len(on) - 1 else False  # the state from row j on
        if step[i] < STILL_MM and turn[i] < STILL_DEG:
            # a dwell: the robot stands at row i for dt[i] with the gun as it is, then the
            # gun takes row j's state; the move onto row i becomes a fine point that waits
            last = moves[-1]
            moves[-1] = Move(last.pose, last.speed_mm_s, last.ori_deg_s, True, last.gun,
                             last.kind, (*last.waits, (float(dt[i]), gun)))
        else:
            v = float(step[i] / dt[i])
            w = float(turn[i] / dt[i])
            moves.append(Move(j + 1, v, max(MIN_ORI_DEG_S, 1.1 * w), fine_path, gun, "path"))
        duration += float(dt[i])
    moves.append(Move(len(pos) - 1, v_air, MIN_ORI_DEG_S, True, False, "retract"))
    duration += float(np.linalg.norm(pos[-1] - pos[-2])) / v_air
    # poses a dwell merged away are still listed (the writers skip unreferenced ones)
    return RobotProgram(pos, quat, tuple(moves), options, axis, duration)


def program_name(stem: str, *, limit: int = 24) -> str:
    """A program identifier from a file stem: letters, digits and underscores, a letter
    first, at most ``limit`` characters (RAPID and KRL both accept it)."""
    out = "".join(c if (c.isascii() and c.isalnum()) or c == "_" else "_" for c in stem)
    if not out or not out[0].isalpha():
        out = "spcp_" + out
    return out[:limit]


def header_lines(program: RobotProgram, fmt: str) -> list[str]:
    """The comment lines every format's header carries (without comment markers)."""
    o = program.options
    words = NOT_CHECKED.split()
    wrapped, line = [], ""
    for w in words:
        if len(line) + len(w) + 1 > 88:
            wrapped.append(line)
            line = w
        else:
            line = f"{line} {w}" if line else w
    wrapped.append(line)
    n_path = sum(m.kind == "path" for m in program.moves)
    return [f"Spray program written by spcp export ({fmt}) from {o.source or 'a trajectory'}.",
            f"{n_path + 1} path poses, {len(program.gun_events)} gun switches, "
            f"{program.duration_s:.2f} s from the approach to the retract pose.",
            "Poses: the TCP in the work-object frame (the trajectory's camera frame), mm; "
            f"the tool's {program.spray_axis} axis is the spray axis.",
            f"Approach and retract {o.standoff_m * 1e3:.1f} mm back along the spray axis at "
            f"{o.approach_speed_m_s * 1e3:.1f} mm/s, gun off. Speeds from the trajectory's "
            "timing.",
            *wrapped]
