"""Timed nozzle poses and their equal-arc-length discretization (Eq. 4).

A :class:`Trajectory` is what ``trajectory.csv`` holds: rows of time, nozzle position and
orientation, and the gun state until the next row. :func:`discretize` turns it into
:class:`Samples`, the trajectory points ``Tra(k)`` of Eq. 4, each with its equivalent residence
time ``dt_k = d / |v_k|``; :func:`spcp.physics.deposition.thickness_um` sums paint over them (Eq.
6).

Conventions: positions in metres in the camera frame, quaternions ``(w, x, y, z)`` whose tool
+z axis is the spray direction, times in seconds.
"""
from __future__ import annotations

import csv
import os
from dataclasses import dataclass
from pathlib import Path
from typing import Callable

import numpy as np
from numpy.typing import ArrayLike

from spcp._plumbing.errors import InputError
from spcp._plumbing.fileio import atomic_path
from spcp._plumbing.validate import read_text

HEADER = ("t", "x", "y", "z", "qw", "qx", "qy", "qz", "on")
QUAT_TOL = 1e-3          # accepted deviation of |q| from 1
# Below this a segment has no length: it is a dwell (a fixed-point spray).
DWELL_EPS_M = 1e-9
# A segment that turns the gun is cut into steps of at most this angle (about 1.5 mm of
# footprint at a 0.15 m stand-off), so that a pure rotation at a fixed point is resolved too.
ANGLE_STEP_RAD = 0.01
# Sane limits checked before anything is allocated: a booth is not 100 m across, a spraying
# does not last 11 days, and Eq. 4 never needs more samples than this.
MAX_ABS_POSITION_M = 100.0
MAX_ABS_TIME_S = 1e6
MAX_SAMPLES = 20_000_000


def quat_to_axis(quat_wxyz: np.ndarray) -> np.ndarray:
    """Tool +z axis of unit quaternions.

    Args:
        quat_wxyz: (..., 4) unit quaternions (w, x, y, z).
    Returns:
        (..., 3) unit spray axes, R(q) @ (0, 0, 1).
    """
    w, x, y, z = np.moveaxis(np.asarray(quat_wxyz, dtype=float), -1, 0)
    return np.stack([2.0 * (x * z + w * y), 2.0 * (y * z - w * x),
                     1.0 - 2.0 * (x * x + y * y)], axis=-1)


def axis_to_quat(direction: np.ndarray) -> np.ndarray:
    """Shortest-arc quaternions that turn the tool +z axis onto ``direction``.

    Args:
        direction: (..., 3) spray axes (need not be unit length, must not be zero).
    Returns:
        (..., 4) unit quaternions (w, x, y, z).
    """
    d = np.asarray(direction, dtype=float)
    d = d / np.linalg.norm(d, axis=-1, keepdims=True)
    # q ~ (1 + z.d, z x d) is the half-way rotation; it vanishes for d = -z, where any
    # half-turn about an axis in the xy plane will do (about x here).
    q = np.stack([1.0 + d[..., 2], -d[..., 1], d[..., 0], np.zeros_like(d[..., 0])], axis=-1)
    flip = q[..., 0] < 1e-12
    q[flip] = (0.0, 1.0, 0.0, 0.0)
    return np.asarray(q / np.linalg.norm(q, axis=-1, keepdims=True))


def slerp(q0: np.ndarray, q1: np.ndarray, u: np.ndarray) -> np.ndarray:
    """Spherical linear interpolation between unit quaternions, elementwise.

    Args:
        q0, q1: (K, 4) unit quaternions.
        u: (K,) interpolation parameters in [0, 1].
    Returns:
        (K, 4) unit quaternions.
    """
    q0 = np.asarray(q0, dtype=float)
    q1 = np.array(q1, dtype=float)
    u = np.asarray(u, dtype=float)[:, None]
    dot = np.sum(q0 * q1, axis=-1, keepdims=True)
    q1 = np.where(dot < 0.0, -q1, q1)          # the short way round
    dot = np.abs(dot)
    omega = np.arccos(np.clip(dot, -1.0, 1.0))
    sin_omega = np.sin(omega)
    near = sin_omega < 1e-9                    # (almost) the same rotation: lerp is exact enough
    safe = np.where(near, 1.0, sin_omega)
    w0 = np.where(near, 1.0 - u, np.sin((1.0 - u) * omega) / safe)
    w1 = np.where(near, u, np.sin(u * omega) / safe)
    q = w0 * q0 + w1 * q1
    return np.asarray(q / np.linalg.norm(q, axis=-1, keepdims=True))


def _validate(t: np.ndarray, pos: np.ndarray, quat: np.ndarray, on: np.ndarray,
              source: str | os.PathLike[str] | None, where: Callable[[int], str]) -> None:
    """Check trajectory arrays; raise InputError(source, problem) naming the row."""
    m = t.shape[0]
    if t.ndim != 1 or pos.shape != (m, 3) or quat.shape != (m, 4) or on.shape != (m,):
        raise InputError(source, f"inconsistent shapes: t {t.shape}, position {pos.shape}, "
                                 f"quaternion {quat.shape}, on {on.shape}")
    if m < 2:
        raise InputError(source, f"needs at least 2 rows, got {m}")
    for name, arr in (("t", t), ("position", pos), ("quaternion", quat), ("on", on)):
        bad = ~np.isfinite(arr.reshape(m, -1)).all(axis=1)
        if bad.any():
            raise InputError(source, f"{where(int(np.argmax(bad)))}: {name} is not finite")
    bad = np.abs(t) > MAX_ABS_TIME_S
    if bad.any():
        i = int(np.argmax(bad))
        raise InputError(source, f"{where(i)}: time {t[i]:g} s is beyond +-{MAX_ABS_TIME_S:g} s")
    bad = (np.abs(pos) > MAX_ABS_POSITION_M).any(axis=1)
    if bad.any():
        i = int(np.argmax(bad))
        raise InputError(source, f"{where(i)}: position is more than {MAX_ABS_POSITION_M:g} m "
                                 f"from the camera")
    step = np.diff(t)
    if (step <= 0).any():
        i = int(np.argmax(step <= 0)) + 1
        raise InputError(source, f"{where(i)}: time {t[i]:g} s does not increase "
                                 f"(previous {t[i - 1]:g} s)")
    norm = np.linalg.norm(quat, axis=1)
    bad = np.abs(norm - 1.0) > QUAT_TOL
    if bad.any():
        i = int(np.argmax(bad))
        raise InputError(source, f"{where(i)}: quaternion is not unit length (|q| = {norm[i]:.6g})")
    bad = (on != 0) & (on != 1)
    if bad.any():
        i = int(np.argmax(bad))
        raise InputError(source, f"{where(i)}: on must be 0 or 1, got {on[i]:g}")
    if not (on[:-1] == 1).any():
        raise InputError(source, "the gun is never on between two rows")


@dataclass(frozen=True, eq=False)   # arrays: compare fields with numpy, not ==
class Trajectory:
    """Timed nozzle poses; the gun state holds from one row to the next.

    Attributes:
        t_s: (M,) strictly increasing times, s.
        position_m: (M, 3) nozzle positions, m, camera frame.
        quat_wxyz: (M, 4) unit quaternions (w, x, y, z), tool +z = spray direction
            (normalized on construction; |q| may be off 1 by at most 1e-3).
        on: (M,) bool, gun state from row i to row i + 1 (the last row's value is unused).

    Raises:
        InputError: ("trajectory", problem) for bad arrays, as :meth:`from_csv` does for files.
    """

    t_s: np.ndarray
    position_m: np.ndarray
    quat_wxyz: np.ndarray
    on: np.ndarray

    def __post_init__(self) -> None:
        self._check("trajectory", lambda i: f"row {i}")

    def _check(self, source: str | os.PathLike[str] | None, where: Callable[[int], str]
               ) -> None:
        try:
            t = np.array(self.t_s, dtype=float)
            pos = np.array(self.position_m, dtype=float)
            quat = np.array(self.quat_wxyz, dtype=float)
            on = np.array(self.on, dtype=float)
        except (TypeError, ValueError) as e:
            raise InputError(source, f"arrays are not numeric ({e})") from None
        _validate(t, pos, quat, on, source, where)
        object.__setattr__(self, "t_s", t)
        object.__setattr__(self, "position_m", pos)
        # Renormalize, but leave quaternions that are unit to rounding bit for bit (so that a
        # CSV round trip is exact).
        norm = np.linalg.norm(quat, axis=1, keepdims=True)
        quat = np.where(np.abs(norm - 1.0) > 1e-14, quat / norm, quat)
        object.__setattr__(self, "quat_wxyz", quat)
        object.__setattr__(self, "on", on == 1)

    def __len__(self) -> int:
        return int(self.t_s.shape[0])

    def direction(self) -> np.ndarray:
        """(M, 3) unit spray axes (tool +z) of the rows."""
        return quat_to_axis(self.quat_wxyz)

    def on_time_s(self) -> float:
        """Total time the gun is on, s (the sum of the gun-on row-to-row spans)."""
        return float(np.sum(np.diff(self.t_s)[self.on[:-1]]))

    def duration_s(self) -> float:
        """The whole trajectory's time, s, gun-off moves included (Eq. 26's f2 sums every
        dt_k: last row's time minus the first's)."""
        return float(self.t_s[-1] - self.t_s[0])

    @classmethod
    def from_axis(cls, t_s: ArrayLike, position_m: ArrayLike, direction: ArrayLike,
                  on: ArrayLike) -> "Trajectory":
        """Build a trajectory from spray axes instead of quaternions.

        Args:
            t_s: (M,) strictly increasing times, s.
            position_m: (M, 3) nozzle positions, m.
            direction: (M, 3) spray axes (normalized here; the roll about them is the
                shortest-arc one from +z).
            on: (M,) bool or 0/1 gun state from row i to row i + 1.
        Raises:
            InputError: ("trajectory", problem) for bad arrays or a zero axis.
        """
        d = np.asarray(direction, dtype=float)
        if d.ndim != 2 or d.shape[1] != 3:
            raise InputError("trajectory", f"direction must be (M, 3), got {d.shape}")
        n = np.linalg.norm(d, axis=1)
        if not (np.isfinite(n).all() and (n > 0).all()):
            i = int(np.argmax(~(np.isfinite(n) & (n > 0))))
            raise InputError("trajectory", f"row {i}: direction is zero or not finite")
        return cls(np.asarray(t_s), np.asarray(position_m), axis_to_quat(d), np.asarray(on))

    @classmethod
    def from_csv(cls, path: str | os.PathLike[str]) -> "Trajectory":
        """Read and validate ``trajectory.csv`` (header ``t,x,y,z,qw,qx,qy,qz,on``).

        Raises:
            InputError: (path, problem) for a missing or unreadable file, a wrong header,
                non-numeric or NaN values, fewer than 2 rows, times that do not increase,
                non-unit quaternions, ``on`` not 0/1, or a gun that is never on. Problems in a
                row name its line number in the file.
        """
        path = Path(path)
        text = read_text(path, what="a trajectory CSV file")
        rows = [(n, r) for n, r in enumerate(csv.reader(text.splitlines()), start=1)
                if any(c.strip() for c in r)]
        if not rows:
            raise InputError(path, "empty file, expected header " + ",".join(HEADER))
        header = tuple(c.strip() for c in rows[0][1])
        if header != HEADER:
            raise InputError(path, f"wrong header {','.join(header)!r}, expected "
                                   f"{','.join(HEADER)!r}")
        lines = [n for n, _ in rows[1:]]
        values = np.empty((len(lines), len(HEADER)))
        for j, (n, r) in enumerate(rows[1:]):
            if len(r) != len(HEADER):
                raise InputError(path, f"line {n}: {len(r)} fields, expected {len(HEADER)}")
            for c, (name, cell) in enumerate(zip(HEADER, r)):
                try:
                    values[j, c] = float(cell)
                except ValueError:
                    raise InputError(path, f"line {n}: {name} is not a number: "
                                           f"{cell.strip()!r}") from None
        traj = object.__new__(cls)
        for name, arr in (("t_s", values[:, 0]), ("position_m", values[:, 1:4]),
                          ("quat_wxyz", values[:, 4:8]), ("on", values[:, 8])):
            object.__setattr__(traj, name, arr)
        traj._check(path, lambda i: f"line {lines[i]}" if i < len(lines) else "file")
        return traj

    def to_csv(self, path: str | os.PathLike[str]) -> None:
        """Write ``trajectory.csv`` atomically, with full float precision."""
        self._check(path, lambda i: f"row {i}")
        with atomic_path(path) as tmp, open(tmp, "w", newline="", encoding="utf-8") as f:
            w = csv.writer(f, lineterminator="\n")
            w.writerow(HEADER)
            for t, p, q, o in zip(self.t_s, self.position_m, self.quat_wxyz, self.on):
                w.writerow([repr(float(t)), *(repr(float(v)) for v in p),
                            *(repr(float(v)) for v in q), int(o)])


@dataclass(frozen=True, eq=False)
class Samples:
    """Trajectory points of Eq. 4 with their equivalent residence times.

    Attributes:
        position_m: (K, 3) nozzle positions, m (or (P, K, 3) for a stacked population).
        direction: (K, 3) unit spray axes (or (P, K, 3)).
        dt_s: (K,) equivalent residence times d / |v_k|, s (or (P, K); padding has dt = 0).
    """

    position_m: np.ndarray
    direction: np.ndarray
    dt_s: np.ndarray

    def __post_init__(self) -> None:
        pos = np.asarray(self.position_m, dtype=float)
        axis = np.asarray(self.direction, dtype=float)
        dt = np.asarray(self.dt_s, dtype=float)
        if pos.shape[-1:] != (3,) or axis.shape != pos.shape or dt.shape != pos.shape[:-1] \
                or dt.ndim not in (1, 2):
            raise ValueError(f"Samples shapes disagree: position {pos.shape}, direction "
                             f"{axis.shape}, dt {dt.shape}; expected (K,3),(K,3),(K,) or "
                             f"(P,K,3),(P,K,3),(P,K)")
        object.__setattr__(self, "position_m", pos)
        object.__setattr__(self, "direction", axis)
        object.__setattr__(self, "dt_s", dt)

    @property
    def batched(self) -> bool:
        """True for a stacked population (P, K, ...)."""
        return self.dt_s.ndim == 2

    def __len__(self) -> int:
        return int(self.dt_s.shape[-1])


def discretize(traj: Trajectory, step_m: float = 1e-3) -> Samples:
    """Cut the gun-on spans into steps of equal arc length (Eq. 4).

    Positions are linear between rows and orientations are slerped. Each gun-on segment is cut
    into steps of ``step_m`` (the last one partial) and each step becomes one sample at its
    midpoint, with residence time ``dt_k = length_k / |v|`` (the paper's ``d / |v_k|``). A
    segment that turns the gun takes smaller steps, at most ``ANGLE_STEP_RAD`` of rotation
    each. A dwell (no motion) gives one sample holding the whole segment duration (or, if the
    gun turns on the spot, equal-time steps of the rotation). Gun-off segments give nothing.
    The residence times of the samples add up to ``traj.on_time_s()``.

    Args:
        traj: the trajectory.
        step_m: arc-length step d, m, > 0.
    Returns:
        Samples with (K,) arrays, in trajectory order.
    """
    if not (np.isfinite(step_m) and step_m > 0):
        raise InputError("step_m", f"must be a positive length, got {step_m!r}")
    seg = np.flatnonzero(traj.on[:-1])
    p0, p1 = traj.position_m[seg], traj.position_m[seg + 1]
    q0, q1 = traj.quat_wxyz[seg], traj.quat_wxyz[seg + 1]
    dur = traj.t_s[seg + 1] - traj.t_s[seg]
    length = np.linalg.norm(p1 - p0, axis=1)
    angle = 2.0 * np.arccos(np.clip(np.abs(np.sum(q0 * q1, axis=1)), 0.0, 1.0))
    # Step as a fraction of its segment: d along the arc, or less where the gun turns more
    # than ANGLE_STEP_RAD per d; a whole dwell is one step unless the gun turns on the spot.
    with np.errstate(divide="ignore"):
        f_arc = np.where(length > DWELL_EPS_M, step_m / length, np.inf)
        f_rot = np.where(angle > 0.0, ANGLE_STEP_RAD / angle, np.inf)
    frac = np.minimum(1.0, np.minimum(f_arc, f_rot))
    # Guard against a near-integer count making a spurious sliver step.
    with np.errstate(over="ignore"):
        need = np.maximum(np.ceil(1.0 / frac - 1e-9), 1)
    if not np.isfinite(need).all() or need.sum() > MAX_SAMPLES:
        raise InputError("trajectory", f"needs {need.sum():.3g} samples at a {step_m:g} m step "
                                       f"(limit {MAX_SAMPLES}); a segment is far too long")
    counts = need.astype(np.int64)
    seg_of = np.repeat(np.arange(seg.size), counts)
    j = np.arange(counts.sum()) - np.repeat(np.cumsum(counts) - counts, counts)
    start = j * frac[seg_of]
    stop = np.where(j == counts[seg_of] - 1, 1.0, (j + 1) * frac[seg_of])
    u = 0.5 * (start + stop)                       # midpoint of each step
    pos = p0[seg_of] + u[:, None] * (p1 - p0)[seg_of]
    quat = slerp(q0[seg_of], q1[seg_of], u)
    # dt = length_k / |v| = (fraction of the segment) * duration: exact for dwells as well.
    dt = (stop - start) * dur[seg_of]
    return Samples(pos, quat_to_axis(quat), dt)


def stack_samples(samples: list[Samples]) -> Samples:
    """Stack several trajectories' samples into one population, padded with dt = 0.

    Args:
        samples: P unbatched Samples, of K_p samples each.
    Returns:
        Samples with (P, K, 3), (P, K, 3), (P, K) arrays, K = max K_p; padding sits at the
        last valid pose of each trajectory (or the origin, axis +z, for an empty one).
    """
    if not samples:
        raise ValueError("stack_samples needs at least one Samples")
    if any(s.batched for s in samples):
        raise ValueError("stack_samples takes unbatched Samples")
    k = max(len(s) for s in samples)
    p = len(samples)
    pos = np.zeros((p, k, 3))
    axis = np.zeros((p, k, 3))
    axis[..., 2] = 1.0
    dt = np.zeros((p, k))
    for i, s in enumerate(samples):
        n = len(s)
        pos[i, :n], axis[i, :n], dt[i, :n] = s.position_m, s.direction, s.dt_s
        if n:
            pos[i, n:], axis[i, n:] = s.position_m[-1], s.direction[-1]
    return Samples(pos, axis, dt)
