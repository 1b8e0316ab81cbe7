"""Several frames of a still part, averaged per pixel into one cloud (issue 21).

A depth camera's single frame is noisy (depth noise grows with the square of the distance,
RealSense's RMS error model) and has holes; a user records ten frames of the still part and
averages them. Here the frames are stacks over pixels (a RealSense ``.bag``: its depth and
color images; numbered cloud files ``pre.000.ply``, ``pre.001.ply``, ...: their points matched
into pixels by their rays, :func:`pixel_stacks`), and :func:`average_stack` averages each
pixel's depth and color over the frames that saw it, after rejecting outliers: a sample whose
depth is more than :data:`OUTLIER_SIGMAS` robust sigmas from the pixel's median depth (a
flying pixel, a stereo mismatch) or whose color is that far from the pixel's median color (a
glint). Each pixel seen in fewer than half the frames (flickering at the part's edge) is left
out of the averaged cloud; those seen (an inlier) in at least one frame are the stack's
*fringe* (:attr:`StackAverage.fringe`): where the part's outline lies, which the cloud's
reader keeps beside the cloud for the plate-edge fit (:mod:`spcp.ingest.edges`) only. The
depth sigma is one for all pixels, scaled with z^2 (:func:`average_stack`), so
that ten samples suffice per pixel.

Numpy only: the readers in :mod:`spcp.ingest.clouds` call it.
"""
from __future__ import annotations

import math
from dataclasses import asdict, dataclass
from typing import Any

import numpy as np
from scipy.spatial import cKDTree

#: frames averaged by default (``spcp ingest --frames``): a user records about ten of a still part
DEFAULT_FRAMES = 10
#: a sample farther than this many robust sigmas from its pixel's median is an outlier
OUTLIER_SIGMAS = 4.0
#: a pixel must be seen (after rejection) in at least this fraction of the frames
MIN_FRACTION = 0.5
#: colors closer than this to the pixel's median are never outliers (8-bit quantization)
COLOR_FLOOR = 1.5 / 255
#: rays of two frames' points closer than this fraction of the ray spacing are one pixel
RAY_MATCH = 0.25


@dataclass(frozen=True)
class FrameStats:
    """What averaging the frames of one cloud found.

    Attributes:
        frames: frames averaged (1: a single frame, nothing averaged).
        pixels: pixels (rays) valid in at least one frame.
        points: points kept (pixels seen in at least half the frames, after rejection).
        depth_noise_m: one frame's depth noise at the median depth: median over pixels of the
            robust spread of their depths across frames, m (NaN for one frame).
        averaged_depth_noise_m: the same for the average (divided by the root of the frames
            each kept pixel averaged), m.
        color_noise: one frame's color noise, RGB in [0, 1] per channel (NaN for one frame).
        rejected: fraction of valid samples rejected as outliers.
        median_depth_m: median depth of the kept points, m.
    """

    frames: int
    pixels: int
    points: int
    depth_noise_m: float
    averaged_depth_noise_m: float
    color_noise: float
    rejected: float
    median_depth_m: float

    def to_dict(self) -> dict:
        return {k: (float(v) if isinstance(v, float) else v) for k, v in asdict(self).items()}

    @classmethod
    def from_dict(cls, d: dict) -> "FrameStats":
        values: dict[str, Any] = {k: (float("nan") if d[k] is None else d[k])
                                  for k in cls.__dataclass_fields__}
        return cls(**values)


def single_frame(points: int, median_depth_m: float) -> FrameStats:
    """The stats of a cloud read from one frame (nothing averaged, nothing measured)."""
    nan = float("nan")
    return FrameStats(1, points, points, nan, nan, nan, 0.0, float(median_depth_m))


@dataclass(frozen=True)
class StackAverage:
    """Per pixel averages of a frame stack.

    Attributes:
        depth_m: (M,) mean inlier depth, m (0 where not kept).
        colors: (M, 3) mean inlier color in [0, 1].
        keep: (M,) bool pixels kept.
        inliers: (M,) int samples averaged per pixel.
        stats: the :class:`FrameStats`.
        fringe: (M,) bool pixels not kept that had an inlier sample in some frame (seen in
            fewer than :data:`MIN_FRACTION` of the frames: mostly the part's outline).
        fringe_depth_m: (M,) mean inlier depth of the fringe pixels, m (0 elsewhere).
    """

    depth_m: np.ndarray
    colors: np.ndarray
    keep: np.ndarray
    inliers: np.ndarray
    stats: FrameStats
    fringe: np.ndarray
    fringe_depth_m: np.ndarray


def average_stack(depth_m: np.ndarray, colors: np.ndarray, valid: np.ndarray | None = None
                  ) -> StackAverage:
    """Average F frames of M pixels, rejecting outliers.

    The depth noise is taken as one relative sigma for the whole stack, scaled by z^2 (the
    stereo error model), estimated robustly from the differences of consecutive frames of a
    pixel; the color sigma likewise, one per channel. A sample is an outlier when its depth
    or any channel lies beyond :data:`OUTLIER_SIGMAS` sigmas from the pixel's median.

    Args:
        depth_m: (F, M) depth along each pixel's ray (z), m; 0 or non-finite: no measurement.
        colors: (F, M, 3) colors in [0, 1].
        valid: (F, M) bool, optional: samples that were measured (default ``depth_m > 0``).

    Returns:
        The :class:`StackAverage`.
    """
    z = np.asarray(depth_m, dtype=np.float64)
    f, m = z.shape
    ok = np.isfinite(z) & (z > 0)
    if valid is not None:
        ok &= np.asarray(valid, dtype=bool)
    seen = ok.any(axis=0)
    if f == 1:
        keep = ok[0]
        stats = single_frame(int(keep.sum()), float(np.median(z[0, keep])) if keep.any() else 0.0)
        return StackAverage(np.where(keep, z[0], 0.0), np.asarray(colors[0], np.float64),
                            keep, keep.astype(np.int64), stats, np.zeros(m, dtype=bool),
                            np.zeros(m))
    c = np.asarray(colors, dtype=np.float32)   # ten frames of a full image: half the memory
    zn = np.where(ok, z, np.nan)
    med = np.nanmedian(zn[:, seen], axis=0)
    z_med = np.zeros(m)
    z_med[seen] = med
    scale = np.where(seen, z_med, 1.0) ** 2
    dev = np.abs(z - z_med[None, :]) / scale[None, :]
    # sigmas from differences of consecutive frames of one pixel (both measured): unbiased
    # for any number of frames, where deviations from a median of a few shrink
    pair = ok[1:] & ok[:-1]
    rel_sigma = _pair_sigma(((z[1:] - z[:-1]) / scale[None, :])[pair])
    cn = np.where(ok[..., None], c, np.nan)
    c_med = np.zeros((m, 3), dtype=np.float32)
    c_med[seen] = np.nanmedian(cn[:, seen], axis=0)
    cdev = np.abs(c - c_med[None])
    c_sigma = np.array([_pair_sigma((c[1:, :, j] - c[:-1, :, j])[pair]) for j in range(3)])
    c_limit = np.maximum(OUTLIER_SIGMAS * c_sigma, COLOR_FLOOR)
    inlier = ok & (dev <= OUTLIER_SIGMAS * max(rel_sigma, 1e-12))
    inlier &= (cdev <= c_limit[None, None, :]).all(axis=2)
    count = inlier.sum(axis=0)
    keep = count >= max(1, math.ceil(MIN_FRACTION * f))
    w = inlier.astype(np.float64)
    mean_z = (np.where(inlier, z, 0.0)).sum(axis=0) / np.maximum(count, 1)
    depth = np.where(keep, mean_z, 0.0)
    fringe = (count >= 1) & ~keep
    col = (np.where(inlier[..., None], c, 0.0).sum(axis=0) / np.maximum(count, 1)[:, None])
    col = np.clip(col.astype(np.float64), 0.0, 1.0)
    z_typ = float(np.median(depth[keep])) if keep.any() else float("nan")
    frame_noise = rel_sigma * z_typ ** 2
    mean_n = float(np.mean(count[keep])) if keep.any() else float("nan")
    stats = FrameStats(frames=int(f), pixels=int(seen.sum()), points=int(keep.sum()),
                       depth_noise_m=float(frame_noise),
                       averaged_depth_noise_m=float(frame_noise / math.sqrt(mean_n)),
                       color_noise=float(np.mean(c_sigma)),
                       rejected=float(1.0 - w.sum() / max(int(ok.sum()), 1)),
                       median_depth_m=z_typ)
    return StackAverage(depth, col, keep, count.astype(np.int64), stats, fringe,
                        np.where(fringe, mean_z, 0.0))


def _pair_sigma(diff: np.ndarray) -> float:
    """Sigma of one sample from differences of two independent samples: 1.4826 MAD / sqrt 2."""
    if len(diff) == 0:
        return 0.0
    return float(1.4826 * np.median(np.abs(diff)) / math.sqrt(2.0))


def pixel_stacks(points: list[np.ndarray], colors: list[np.ndarray]
                 ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Stacks of several frames' points, matched into pixels by their rays.

    A still camera measures each pixel along one fixed ray, so a point's ray direction
    (x / z, y / z) names its pixel in every frame, whatever its depth. The first frame's rays
    are the first pixels; a later frame's point joins the pixel whose ray is nearest, within
    :data:`RAY_MATCH` of the first frame's ray spacing (one point per pixel and frame), and
    starts a new pixel otherwise.

    Args:
        points: F arrays (N_f, 3), m, camera frame, z > 0.
        colors: F arrays (N_f, 3) in [0, 1].

    Returns:
        rays (M, 2) the pixels' (x / z, y / z), depth (F, M) z (0 where a frame has no point),
        and colors (F, M, 3).
    """
    rays = [np.asarray(p[:, :2] / p[:, 2:3], dtype=np.float64) for p in points]
    pix = rays[0].copy()
    d, _ = cKDTree(pix).query(pix, k=2) if len(pix) > 1 else (np.ones((1, 2)), None)
    tol = RAY_MATCH * float(np.median(d[:, 1])) if len(pix) > 1 else 1e-9
    owner = [np.arange(len(pix))]
    for r in rays[1:]:
        dist, idx = cKDTree(pix).query(r, distance_upper_bound=tol)
        hit = np.isfinite(dist)
        # one point per pixel and frame: the nearest claims it, others start new pixels
        order = np.argsort(np.where(hit, dist, np.inf), kind="stable")
        first = np.zeros(len(r), dtype=bool)
        _, uniq = np.unique(idx[order], return_index=True)
        first[order[uniq]] = True
        hit &= first
        own = np.empty(len(r), dtype=np.int64)
        own[hit] = idx[hit]
        new = np.flatnonzero(~hit)
        own[new] = len(pix) + np.arange(len(new))
        pix = np.concatenate([pix, r[new]])
        owner.append(own)
    depth = np.zeros((len(points), len(pix)))
    cols = np.zeros((len(points), len(pix), 3), dtype=np.float32)
    for f, (p, c, own) in enumerate(zip(points, colors, owner)):
        depth[f, own] = p[:, 2]
        cols[f, own] = c
    return pix, depth, cols
