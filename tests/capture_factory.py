"""Small synthetic ``spcp-capture/1`` folders for tests, written from scratch.

A flat plate square to the camera at ``distance_m``, sampled twice on independently jittered
grids (pre and post), a uniform base color (or two halves of different color), sprayed by the
nominal beta gun along a line or at a fixed point. The painted color is a monotone blend of the
base and the paint color by the simulated thickness, plus a little color noise:

    painted = base + (paint - base) * (1 - exp(-thickness / thickness_scale_um))

``truth.npz`` holds the noiseless thickness and painted color per post point (the booth's keys).
The gun written into ``capture.json`` may differ from the gun that painted (``radius_meta_m``,
``rate_meta_um_s``), and the path that painted may be offset from the one written to
``trajectory.csv`` (``aim_offset_m``, a registration / aim error), to test coverage calibration.
"""
from __future__ import annotations

from dataclasses import dataclass, field
from io import BytesIO
from pathlib import Path

import numpy as np

from spcp.ingest.capture import CaptureMeta, write_capture
from spcp.ingest.clouds import Cloud
from spcp.physics.deposition import thickness_um
from spcp.physics.guns import BetaGun
from spcp.physics.trajectory import Trajectory, discretize

PAINT_RGB = {"red": (0.80, 0.10, 0.10), "blue": (0.10, 0.20, 0.75),
             "yellow": (0.95, 0.85, 0.10), "white": (0.97, 0.97, 0.97)}


@dataclass(frozen=True)
class CaptureSpec:
    """What :func:`make_capture` writes; every field has a small, sensible default."""

    id: str = "plate"
    paint: str = "red"
    kind: str = "line"                 # "line" (sweep along x) or "point" (dwell)
    n_points: int = 3600               # per cloud, on a jittered square grid
    plate_m: float = 0.24              # side of the plate, m
    distance_m: float = 0.35           # camera -> plate, m
    height_m: float = 0.20             # nozzle -> plate (gun calibration distance H), m
    rate_um_s: float = 40.0            # A
    radius_true_m: float = 0.04        # R of the gun that painted
    radius_meta_m: float | None = None  # R written to capture.json (default: the true one)
    rate_meta_um_s: float | None = None  # A written to capture.json (default: the true one)
    speed_m_s: float = 0.1             # line sweep speed
    dwell_s: float = 0.5               # point spray duration
    offset_m: tuple[float, float] = (0.0, 0.0)  # spray centre (x, y) on the plate, m
    aim_offset_m: tuple[float, float] = (0.0, 0.0)  # painting path minus written path (x, y), m
    base_rgb: tuple[float, float, float] = (0.85, 0.85, 0.82)
    base_right_rgb: tuple[float, float, float] | None = None  # color of the x > 0 half
    paint_rgb: tuple[float, float, float] | None = None       # default from PAINT_RGB
    thickness_scale_um: float = 4.0
    noise: float = 0.01                # color noise sigma, [0, 1] units
    jitter: float = 0.3                # grid jitter, fraction of the spacing
    seed: int = 0
    extra: dict = field(default_factory=dict)


def _plate(spec: CaptureSpec, rng: np.random.Generator) -> np.ndarray:
    side = int(round(np.sqrt(spec.n_points)))
    spacing = spec.plate_m / side
    g = (np.arange(side) + 0.5) * spacing - spec.plate_m / 2
    x, y = np.meshgrid(g, g, indexing="xy")
    xy = np.column_stack([x.ravel(), y.ravel()])
    xy += rng.uniform(-spec.jitter, spec.jitter, xy.shape) * spacing
    return np.column_stack([xy, np.full(len(xy), spec.distance_m)])


def _base(spec: CaptureSpec, points: np.ndarray) -> np.ndarray:
    base = np.tile(np.asarray(spec.base_rgb, dtype=float), (len(points), 1))
    if spec.base_right_rgb is not None:
        base[points[:, 0] > 0] = spec.base_right_rgb
    return base


def spec_trajectory(spec: CaptureSpec) -> Trajectory:
    """The spray path of ``spec``: nozzle ``height_m`` in front of the plate, axis +z."""
    z = spec.distance_m - spec.height_m
    x0, y0 = spec.offset_m
    if spec.kind == "line":
        half = spec.plate_m / 2 + spec.radius_true_m  # sweep past both edges
        t = np.array([0.0, 2 * half / spec.speed_m_s])
        pos = np.array([[x0 - half, y0, z], [x0 + half, y0, z]])
    elif spec.kind == "point":
        t = np.array([0.0, spec.dwell_s])
        pos = np.array([[x0, y0, z], [x0, y0, z]])
    else:
        raise ValueError(f"kind must be 'line' or 'point', got {spec.kind!r}")
    return Trajectory.from_axis(t, pos, np.tile([0.0, 0.0, 1.0], (2, 1)), [1, 0])


def true_thickness_um(spec: CaptureSpec, points_m: np.ndarray) -> np.ndarray:
    """Thickness the painting gun (radius_true_m, on the path offset by aim_offset_m) leaves
    on plate points, um."""
    gun = BetaGun(spec.rate_um_s, spec.radius_true_m, spec.height_m)
    normals = np.tile([0.0, 0.0, -1.0], (len(points_m), 1))  # the plate faces the camera
    traj = spec_trajectory(spec)
    aim = np.array([*spec.aim_offset_m, 0.0])
    traj = Trajectory(traj.t_s, traj.position_m + aim, traj.quat_wxyz, traj.on)
    return thickness_um(gun, points_m, normals, discretize(traj))


def make_capture(folder: str | Path, spec: CaptureSpec | None = None, **changes) -> Path:
    """Write a synthetic capture folder and return its path.

    Args:
        folder: the capture folder to create (must not exist or be empty).
        spec: the capture's description; keyword ``changes`` override its fields.
    """
    spec = spec or CaptureSpec()
    if changes:
        spec = CaptureSpec(**{**spec.__dict__, **changes})
    rng = np.random.default_rng(spec.seed)
    pre_pts = _plate(spec, rng)
    post_pts = _plate(spec, rng)
    pre_rgb = np.clip(_base(spec, pre_pts) + rng.normal(0, spec.noise, pre_pts.shape), 0, 1)
    thick = true_thickness_um(spec, post_pts)
    paint = np.asarray(spec.paint_rgb or PAINT_RGB[spec.paint], dtype=float)
    base_post = _base(spec, post_pts)
    w = 1.0 - np.exp(-thick / spec.thickness_scale_um)
    painted = base_post + (paint - base_post) * w[:, None]
    post_rgb = np.clip(painted + rng.normal(0, spec.noise, post_pts.shape), 0, 1)
    radius_meta = spec.radius_true_m if spec.radius_meta_m is None else spec.radius_meta_m
    rate_meta = spec.rate_um_s if spec.rate_meta_um_s is None else spec.rate_meta_um_s
    meta = CaptureMeta(id=spec.id, paint=spec.paint, base="synthetic plate",
                       gun=BetaGun(rate_meta, radius_meta, spec.height_m),
                       extra={"notes": "tests/capture_factory.py", **spec.extra})
    buf = BytesIO()
    np.savez(buf, thickness_um=thick, painted_rgb=np.clip(painted, 0, 1))
    return write_capture(folder, meta, Cloud(pre_pts, pre_rgb), Cloud(post_pts, post_rgb),
                         spec_trajectory(spec), extra_files={"truth.npz": buf.getvalue()})
