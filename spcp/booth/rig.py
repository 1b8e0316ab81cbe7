"""The booth as a real rig records (``spcp booth ... --rig real``, issue 21).

The booth's own captures honour the paper's Assumptions 1-2 exactly: the part does not move
between the pre and the post capture, and both are exposed alike. A real rig does neither, and
its camera is noisier. With a :class:`RealRig` a capture is recorded as such a rig would:

- **the part moves** between the captures: after spraying (the trajectory is where the part
  was for the pre capture) it is turned by 0.5-1 deg about a random axis through its center
  and shifted by 1-2 mm in a random direction (taken out and put back, or the camera bumped);
- **exposure and white balance change** for the post capture: all channels by a common factor
  3-8 % away from 1 (either way) and each by a further N(0, 3 %), in linear light, where a
  camera's exposure time and white-balance gains act;
- **depth noise as a D435's** at its working distance, from RealSense's RMS error model
  sigma_z = z^2 s / (f B) (subpixel s = 0.08, focal length f = 447 px of the 848 x 480 depth
  imager, baseline B = 50 mm: 0.44 mm at 0.35 m), independent in each frame. A fixed pattern
  on top (``pattern_subpixel``, smooth over ``pattern_px`` pixels, the same in every frame and
  fixed to the camera, as a projector's dots could leave) is not in Intel's model and is off
  by default; docs/booth.md says what it does to registration;
- **holes**: 1 % of the pixels drop out at random in each frame, pixels on the part's outline
  in half the frames, and a few persistent holes (2 per capture on average, 2-6 mm across)
  where the surface returns nothing;
- **several frames** (10 by default), written as ``pre.000.ply``, ``pre.001.ply``, ... and
  ``post.000.ply``, ...: the points of each frame that returned depth, on the same pixel rays
  (a still camera), with the booth's color noise in each.

The part's motion and the gains are recorded only in ``truth.npz`` (``rig_rotation``,
``rig_translation_m``: ``p_post = R p_pre + t`` in the camera frame; ``rig_gains``: linear
post = gain * linear reference), the answer sheet, which ingest never reads. The colors in
``truth.npz`` (``painted_rgb``, ``base_rgb``, ``pre_rgb``) are at the reference (pre)
exposure, per pixel of the scan (``surface_m``: the true surface point of the moved part,
camera frame; ``part_m``: the same point on the part where it was sprayed).
"""
from __future__ import annotations

import json
import math
from dataclasses import asdict, dataclass, replace

import numpy as np
from scipy.spatial import cKDTree

from spcp.booth.sensor import Camera, Scan
from spcp.booth.workpieces import Workpiece
from spcp.ingest.clouds import Cloud
from spcp.physics.color import linear_to_srgb, srgb_to_linear
from spcp.physics.rigid import rodrigues


@dataclass(frozen=True)
class RealRig:
    """A real rig's departures from the booth's ideal one (see the module).

    Attributes:
        rotation_deg: range of the part's turn between pre and post, deg.
        translation_m: range of its shift, m.
        exposure: range of the common gain's departure from 1 (either sign).
        white_balance_sd: sd of each channel's further gain.
        frames: frames per cloud.
        subpixel: RealSense RMS error model's subpixel error (temporal, per frame).
        pattern_subpixel: the same for a fixed pattern (smooth, every frame alike, fixed to the
            camera; 0: none).
        pattern_px: the fixed pattern's correlation length, pixels.
        focal_px, baseline_m: the depth imager's focal length (px) and baseline (m).
        dropout: fraction of pixels dropped at random per frame.
        edge_dropout: fraction of frames in which an outline pixel is dropped.
        holes: mean number of persistent holes per cloud; hole_m: their diameter range, m.
    """

    rotation_deg: tuple[float, float] = (0.5, 1.0)
    translation_m: tuple[float, float] = (1e-3, 2e-3)
    exposure: tuple[float, float] = (0.03, 0.08)
    white_balance_sd: float = 0.03
    frames: int = 10
    subpixel: float = 0.08
    pattern_subpixel: float = 0.0
    pattern_px: float = 8.0
    focal_px: float = 447.0
    baseline_m: float = 0.050
    dropout: float = 0.01
    edge_dropout: float = 0.5
    holes: float = 2.0
    hole_m: tuple[float, float] = (0.002, 0.006)

    def depth_sigma_m(self, z_m: np.ndarray, subpixel: float | None = None) -> np.ndarray:
        """RealSense's RMS depth error at depth z: z^2 subpixel / (f B), m."""
        s = self.subpixel if subpixel is None else subpixel
        return np.asarray(z_m, dtype=np.float64) ** 2 * s / (self.focal_px * self.baseline_m)

    def to_json(self) -> str:
        return json.dumps(asdict(self), sort_keys=True)


def part_motion(rig: RealRig, work: Workpiece, rng: np.random.Generator
                ) -> tuple[np.ndarray, np.ndarray]:
    """``(R, t)`` of the part's motion between the captures: ``p_post = R p_pre + t``."""
    axis = rng.normal(size=3)
    angle = math.radians(rng.uniform(*rig.rotation_deg))
    rot = rodrigues(angle * axis / np.linalg.norm(axis))
    direction = rng.normal(size=3)
    shift = rng.uniform(*rig.translation_m) * direction / np.linalg.norm(direction)
    c = work.center_m
    return rot, c - rot @ c + shift


def moved_workpiece(work: Workpiece, rot: np.ndarray, trans: np.ndarray) -> Workpiece:
    """The workpiece after the motion ``p -> R p + t``."""
    return replace(work, vertices_m=work.vertices_m @ rot.T + trans,
                   vertex_normals=work.vertex_normals @ rot.T,
                   center_m=rot @ work.center_m + trans, axes=rot @ work.axes)


def exposure_gains(rig: RealRig, rng: np.random.Generator) -> np.ndarray:
    """(3,) linear-light gains of the post capture against the pre capture's exposure."""
    common = 1.0 + rng.choice([-1.0, 1.0]) * rng.uniform(*rig.exposure)
    return common * (1.0 + rig.white_balance_sd * rng.standard_normal(3))


def apply_gains(rgb: np.ndarray, gains: np.ndarray) -> np.ndarray:
    """sRGB colors as a camera with these linear-light gains records them (clipped)."""
    return linear_to_srgb(srgb_to_linear(rgb) * gains)


def _pattern(rig: RealRig, camera: Camera, pixels: np.ndarray, rng: np.random.Generator
             ) -> np.ndarray:
    """(N,) a smooth N(0, 1) field over the image at the pixels (bilinear on a coarse grid)."""
    step = rig.pattern_px
    nu = int(math.ceil(camera.width / step)) + 2
    nv = int(math.ceil(camera.height / step)) + 2
    grid = rng.standard_normal((nv, nu))
    u = np.clip(pixels[:, 0] / step, 0, nu - 1.001)
    v = np.clip(pixels[:, 1] / step, 0, nv - 1.001)
    iu, iv = np.floor(u).astype(int), np.floor(v).astype(int)
    fu, fv = u - iu, v - iv
    val = ((1 - fu) * (1 - fv) * grid[iv, iu] + fu * (1 - fv) * grid[iv, iu + 1]
           + (1 - fu) * fv * grid[iv + 1, iu] + fu * fv * grid[iv + 1, iu + 1])
    # bilinear interpolation of unit noise has a variance below 1: restore it
    return val / 0.6667


def _outline_pixels(scan: Scan, step_px: float) -> np.ndarray:
    """(N,) bool: pixels with fewer than 8 hit neighbours on the sampling grid."""
    if len(scan) < 9:
        return np.ones(len(scan), dtype=bool)
    counts = cKDTree(scan.pixels).query_ball_point(scan.pixels, r=1.5 * step_px,
                                                   return_length=True)
    return np.asarray(counts) < 9     # itself and 8 neighbours


def _holes(rig: RealRig, scan: Scan, rng: np.random.Generator) -> np.ndarray:
    """(N,) bool: pixels inside the cloud's persistent holes."""
    hole = np.zeros(len(scan), dtype=bool)
    for _ in range(int(rng.poisson(rig.holes))):
        center = scan.surface_m[rng.integers(len(scan))]
        radius = 0.5 * rng.uniform(*rig.hole_m)
        hole |= np.linalg.norm(scan.surface_m - center, axis=1) < radius
    return hole


def sense_frames(rig: RealRig, camera: Camera, scan: Scan, rgb: np.ndarray, step_px: float,
                 rng: np.random.Generator) -> list[Cloud]:
    """What the rig's camera records of a scan in each of its frames.

    Args:
        rig: the rig.
        camera: the booth camera (pixel grid, color noise).
        scan: the true surface points of the capture (one per pixel ray).
        rgb: (N, 3) the colors the camera sees (noiseless sRGB, its exposure applied).
        step_px: the pixel grid's pitch.
        rng: the capture's random stream.
    Returns:
        One :class:`Cloud` per frame: the points that returned depth, in pixel order.
    """
    p = scan.surface_m
    z = p[:, 2]
    pattern = np.zeros(len(z))
    if rig.pattern_subpixel > 0:
        pattern = _pattern(rig, camera, scan.pixels, rng) * rig.depth_sigma_m(
            z, rig.pattern_subpixel)
    edge = _outline_pixels(scan, step_px)
    hole = _holes(rig, scan, rng)
    frames = []
    for _ in range(rig.frames):
        z_meas = z + pattern + rig.depth_sigma_m(z) * rng.standard_normal(len(z))
        drop = hole | (rng.random(len(z)) < rig.dropout) | (edge & (rng.random(len(z))
                                                                   < rig.edge_dropout))
        levels = rgb * 255.0 + camera.color_sigma * rng.standard_normal((len(z), 3))
        rgb8 = np.clip(np.rint(levels), 0, 255).astype(np.uint8)
        keep = ~drop
        frames.append(Cloud((p * (z_meas / z)[:, None])[keep], rgb8[keep] / 255.0))
    return frames
