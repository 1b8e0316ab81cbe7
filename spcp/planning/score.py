"""Score a painted result against a target: Eq. 26's f1 and the painted-region IoU.

The closed loop's "score it": any capture (from the booth, ``spcp booth paint``, or a real
camera) against a target cloud. f1 is the optimizer's own definition and code
(:func:`spcp.planning.objective.rms_color_error` over the capture's post points, the target matched
to them by nearest neighbour, :func:`spcp.planning.objective.match_target`), so a predicted f1 and
a painted one compare directly. The painted region of a cloud is where its color differs from
the base (the capture's pre color at the nearest pre point, Eq. 10) by more than
:data:`PAINTED_DELTA`; the IoU compares the capture's painted region with the target's on the
capture's points.

With film-thickness specs (:mod:`spcp.planning.spec`) the score also says which share of each
spec's region is in spec, too thin or too thick. The film comes from, in this order: a
thickness given per post point (a gauge's readings, or ``spcp simulate``'s output), the
booth's answer sheet (``truth.npz``: the film the booth laid, what a dry film gauge would
read; for scoring only), or the simulation of the capture's own trajectories with its
capture.json gun (Eq. 3-6; normals from the capture's workpiece mesh when it names one). The
score says which (``thickness_source``).
"""
from __future__ import annotations

import os
from pathlib import Path
from typing import Any, Sequence

import numpy as np

from spcp._plumbing.errors import InputError
from spcp.ingest.capture import Capture, load_capture
from spcp.ingest.coverage import nearest_pre_index, region_iou
from spcp.ingest.dataset import simulate_thickness_um
from spcp.ingest.mesh import capture_mesh, normals_at
from spcp.physics.trajectory import Trajectory
from spcp.planning.objective import match_target, rms_color_error
from spcp.planning.spec import FilmSpec, region_mask, spec_report

#: a point counts as painted where its color is this far (RGB distance, 0-1) from the base
PAINTED_DELTA = 0.1


def check_target_near(part_m: np.ndarray, target_m: np.ndarray,
                      source: str | os.PathLike[str] | None, *, part: str = "the workpiece"
                      ) -> None:
    """Refuse a target cloud that cannot be compared with a part: one that does not lie on
    it, or covers little of it.

    The tolerance is a quarter of the part's size (its bounding-box diagonal), at least
    2 cm. Refused: the target's points lie farther than that from every part point (median
    over up to 5,000 of them: another part, or this one moved), or the part's points lie
    farther than that from every target point (a target of another piece of it). Used by
    ``spcp optimize`` (the workpiece against the target) and ``spcp score`` (the capture's
    post cloud), so both refuse the same targets.

    Args:
        part_m: (N, 3) the part's points, m; target_m: (M, 3) the target's points, m.
        source: the target's file, named in the error.
        part: how the message names the part.

    Raises:
        InputError: naming ``source``, with both distances.
    """
    from scipy.spatial import cKDTree

    part_m = np.asarray(part_m, dtype=np.float64)
    target_m = np.asarray(target_m, dtype=np.float64)
    extent = float(np.linalg.norm(np.ptp(part_m, axis=0)))
    tol = max(0.02, 0.25 * extent)
    sub = target_m[:: max(1, len(target_m) // 5000)]
    med = float(np.median(cKDTree(part_m).query(sub, k=1)[0]))
    if med > tol:
        raise InputError(source, f"the target lies {med:.3g} m from {part} (median), beyond "
                                 f"{tol:.3g} m: not a sample of this part")
    sub = part_m[:: max(1, len(part_m) // 5000)]
    med = float(np.median(cKDTree(target_m).query(sub, k=1)[0]))
    if med > tol:
        raise InputError(source, f"the target covers little of {part}: its points lie "
                                 f"{med:.3g} m from the target's (median), beyond {tol:.3g} "
                                 f"m: not a sample of this part")


def painted_mask(colors: np.ndarray, base_rgb: np.ndarray,
                 delta: float = PAINTED_DELTA) -> np.ndarray:
    """(N,) bool: points whose color differs from the base by more than ``delta``."""
    return np.asarray(np.linalg.norm(np.asarray(colors) - np.asarray(base_rgb), axis=-1) > delta)


def score_colors(colors: np.ndarray, base_rgb: np.ndarray, target_rgb: np.ndarray, *,
                 delta: float = PAINTED_DELTA) -> dict[str, float]:
    """f1 and painted-region IoU of colors against target colors on the same points.

    Args:
        colors: (N, 3) painted (or predicted) colors; base_rgb: (N, 3) the bare workpiece;
            target_rgb: (N, 3) the target matched to the same points; all in [0, 1].
        delta: painted-region threshold (RGB distance).

    Returns:
        ``{"f1", "iou", "painted_points", "target_painted_points", "n"}``.
    """
    mine, want = painted_mask(colors, base_rgb, delta), painted_mask(target_rgb, base_rgb, delta)
    return {"f1": float(rms_color_error(np.asarray(colors, np.float64), target_rgb)),
            "iou": region_iou(mine, want), "painted_points": int(mine.sum()),
            "target_painted_points": int(want.sum()), "n": int(len(colors))}


def score_capture(capture_dir: str | os.PathLike[str], target_points_m: np.ndarray,
                  target_rgb: np.ndarray, *, delta: float = PAINTED_DELTA,
                  target_source: str | os.PathLike[str] | None = None,
                  specs: Sequence[FilmSpec] = (),
                  thickness_um: np.ndarray | None = None,
                  capture: Capture | None = None) -> dict[str, Any]:
    """Score a capture's post cloud against a target cloud.

    Args:
        capture_dir: the capture.
        target_points_m, target_rgb: the target cloud (matched to the post points).
        delta: the painted-region threshold.
        target_source: the target's file, named in a refusal.
        specs: film-thickness specs to report (their regions on the post points).
        thickness_um: (N',) the film at each post point, um (default: the booth's answer
            sheet, else simulated; the module text).
        capture: the capture as checked (:func:`spcp.ingest.rig.check_capture`: its post cloud
            registered, re-exposed or averaged over frames) to score instead of its files; the
            booth's per-point answer sheet (noise floor, true film) then does not apply.

    Returns:
        :func:`score_colors`'s dict plus ``target_match_median_mm`` (how far the target's
        points lie from the capture's) and, for a booth capture with its ``truth.npz``,
        ``noise_floor_f1``: the f1 of the capture's noiseless colors against its captured
        ones (what sensor noise alone costs; reported, never used to score). With specs,
        ``spec``: a :meth:`spcp.planning.spec.SpecReport.to_dict` per spec, and
        ``thickness_source``.

    Raises:
        InputError: naming ``target_source``, a target that cannot be compared with the
            capture (:func:`check_target_near`); a thickness of the wrong length, a spec
            region that covers no point.
    """
    cap = load_capture(capture_dir) if capture is None else capture
    post = cap.post
    check_target_near(post.points_m, target_points_m, target_source,
                      part=f"the capture {cap.meta.id!r}")
    base = cap.pre.colors[nearest_pre_index(cap.pre, post.points_m)]
    want, dist = match_target(post.points_m, target_points_m, target_rgb)
    out: dict[str, Any] = dict(score_colors(post.colors, base, want, delta=delta))
    out["target_match_median_mm"] = float(1e3 * np.median(dist))
    truth = Path(capture_dir) / "truth.npz"
    floor = noise_floor_f1(truth, post.colors) if capture is None else None
    if floor is not None:
        out["noise_floor_f1"] = floor
    booth_film = booth_film_um(truth, len(post.points_m)) if capture is None else None
    if specs:
        if thickness_um is not None:
            film, source = np.asarray(thickness_um, dtype=np.float64).reshape(-1), "given"
            if len(film) != len(post.points_m):
                raise InputError("thickness", f"{len(film)} values for the capture's "
                                              f"{len(post.points_m)} post points")
        elif booth_film is not None:
            film, source = np.asarray(booth_film, dtype=np.float64), "booth truth.npz"
        else:
            film, source = capture_film_um(cap), "simulated (capture.json gun)"
        masks = [region_mask(sp, post.points_m, base, want) for sp in specs]
        out["spec"] = [r.to_dict() for r in spec_report(film, specs, masks)]
        out["thickness_source"] = source
    return out


def noise_floor_f1(truth_path: Path, colors: np.ndarray) -> float | None:
    """f1 of a booth capture's captured post colors against its noiseless ones (its
    ``truth.npz``), or None: no truth file, or one that is damaged, of another cloud, or not
    (N, 3) finite colors in [0, 1]. Reported beside a score, never used in it."""
    if not truth_path.is_file():
        return None
    try:
        with np.load(truth_path, allow_pickle=False) as z:
            clean = np.asarray(z["painted_rgb"])
    except Exception:  # noqa: BLE001 - any damage (zip, npy header, pickled member): no floor
        return None
    if clean.shape != colors.shape or clean.dtype.kind != "f" \
            or not np.isfinite(clean).all() or clean.min() < 0 or clean.max() > 1:
        return None
    return float(rms_color_error(colors, clean))


def booth_film_um(truth_path: Path, n: int) -> np.ndarray | None:
    """A booth capture's true film on its n post points, um (its ``truth.npz``), or None: no
    truth file, or one that is damaged or of another cloud. For scoring a spec only."""
    if not truth_path.is_file():
        return None
    try:
        with np.load(truth_path, allow_pickle=False) as z:
            film = np.asarray(z["thickness_um"]) if "thickness_um" in z else None
    except Exception:  # noqa: BLE001 - any damage (zip, npy header, pickled member): none
        return None
    if film is None or film.shape != (n,) or film.dtype.kind != "f" \
            or not np.isfinite(film).all() or film.min() < 0:
        return None
    return film


def capture_film_um(cap: Capture) -> np.ndarray:
    """(N',) the simulated total film on a capture's post points, um: its trajectory and
    ``trajectory_passJ.csv`` files, with its capture.json gun (Eq. 3-6); normals from its
    workpiece mesh when capture.json names one, else estimated toward the camera."""
    pts = cap.post.points_m
    mesh = capture_mesh(cap.path, cap.meta.extra)
    normals = normals_at(mesh, pts) if mesh is not None else None
    trajs = [cap.trajectory]
    j = 2
    while (cap.path / f"trajectory_pass{j}.csv").is_file():
        trajs.append(Trajectory.from_csv(cap.path / f"trajectory_pass{j}.csv"))
        j += 1
    film = np.zeros(len(pts))
    for tr in trajs:
        film += simulate_thickness_um(pts, cap.meta.gun, tr, normals=normals)
    return film
