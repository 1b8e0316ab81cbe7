"""A coating raster built from a film-thickness spec: the constrained search's own start.

What paint-line offline programming does for a coat area: rows along the area's long axis,
their pitch from the gun's footprint so the rows' films add up to an even coat, the rows
ending a fraction of a footprint past the area's edge, the gun off on the turns, a low
standoff and the speed that puts the film in the spec's band. :func:`spec_start` designs one
from what the planner knows (the spec's region on the part, the spec's planning band and the
gun of the dry film, :attr:`spcp.planning.plan.PlanOptions.film_gun`), never from the target's
trajectory: it tries a small grid of standoffs, pitches, row insets and overruns, simulates
each raster's dry film with the film gun, sets its speed so the most region points lie in the
band, and keeps, among the designs within :data:`SHARE_SLACK` of the best share in the band,
the one whose color the optimizer's model predicts nearest the target (``color_error``; without
one, the one that sprays the least film outside the region).

:func:`spcp.planning.search.solve_layouts` searches from it as one more layout ("spec") when
a plan has specs; its refinement starts from the raster as well as from NSGA-II's choice
(docs/optimization.md, "Film-thickness specs").
"""
from __future__ import annotations

from dataclasses import asdict, dataclass, replace
from typing import Any, Callable, Sequence

import numpy as np

from spcp._plumbing.errors import InputError
from spcp.ingest.clouds import Cloud
from spcp.models.protocol import ColorModel
from spcp.physics.deposition import thickness_um
from spcp.physics.guns import Gun
from spcp.physics.trajectory import Trajectory, discretize
from spcp.planning.case import Part
from spcp.planning.objective import Bounds, match_target, rms_color_error
from spcp.planning.prediction import predict_colors
from spcp.planning.spec import FilmSpec, region_mask

#: standoffs tried, as shares of the film gun's calibration height (clipped to the bounds)
HEIGHT_SHARES = (0.5, 0.67, 0.83, 1.0)
#: row pitches tried, as shares of the footprint radius at the standoff
PITCH_SHARES = (0.35, 0.5, 0.65)
#: how far the outer rows lie inside the region's edge, shares of the footprint radius
INSET_SHARES = (0.0, 0.15)
#: how far the rows run past the region's edge, shares of the footprint radius
OVERRUN_SHARES = (0.1, 0.25, 0.4)
#: designs whose share of the region in the band is within this of the best one compete on
#: color (or overspray)
SHARE_SLACK = 0.01
#: the film scales tried when the speed is set (film ~ 1 / speed)
FILM_SCALES = np.geomspace(0.2, 5.0, 61)
#: nozzle travel between the raster's poses, m
POSE_STEP_M = 0.002
#: a part point faces the way the region does when its normal is within 45 degrees of the
#: region's mean normal (the surface :func:`coat_raster` follows and aims at)
FACING_COS = float(np.cos(np.radians(45.0)))


@dataclass(frozen=True)
class SpecStart:
    """A coating raster over a spec's region (:func:`spec_start`).

    Attributes:
        trajectory: the raster, gun on along the rows and off on the turns.
        height_m, speed_m_s: its standoff and speed.
        rows, pitch_m: its rows and their spacing.
        inset_m, overrun_m: the outer rows' distance inside the region's edge and the rows'
            run past it, m.
        in_band: the share of the region's points whose film (the film gun's) lies in the
            planning band.
        outside_um: the mean film on the part's points outside the region, um.
        color_error: the design's predicted color error (NaN without ``color_error``).
        designs: how many designs were compared.
    """

    trajectory: Trajectory
    height_m: float
    speed_m_s: float
    rows: int
    pitch_m: float
    inset_m: float
    overrun_m: float
    in_band: float
    outside_um: float
    color_error: float
    designs: int

    def to_dict(self) -> dict[str, Any]:
        """The JSON form (without the trajectory)."""
        return {k: v for k, v in asdict(self).items() if k != "trajectory"}


def footprint_radius_m(gun: Gun, height_m: float) -> float:
    """The spray's footprint radius at a standoff, m (the mean of an elliptic gun's axes)."""
    minor = float(getattr(gun, "radius_minor_m", gun.radius_m))
    return 0.5 * (float(gun.radius_m) + minor) * float(height_m) / float(gun.height_m)


def region_frame(points_m: np.ndarray, normals: np.ndarray
                 ) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """The region's centre, long axis u, cross axis w and mean normal n (unit, n toward the
    gun's side; u with a fixed sign so the same region gives the same raster)."""
    centre = points_m.mean(axis=0)
    _, _, vt = np.linalg.svd(points_m - centre, full_matrices=False)
    u, n = vt[0], vt[2]
    if float(np.dot(n, normals.mean(axis=0))) < 0:
        n = -n
    if u[np.argmax(np.abs(u))] < 0:
        u = -u
    w = np.cross(n, u)
    return centre, u, w, n


def coat_raster(points_m: np.ndarray, normals: np.ndarray, mask: np.ndarray, *,
                height_m: float, rows: int, inset_m: float, overrun_m: float,
                speed_m_s: float, step_m: float = POSE_STEP_M) -> Trajectory:
    """A raster of ``rows`` rows along the region's long axis, the outer ones ``inset_m``
    inside its edge, each running ``overrun_m`` past the region's extent along it; the nozzle
    ``height_m`` above the part's surface along its normal, gun on along the rows, off on the
    turns.

    Args:
        points_m, normals: (N, 3) the part; mask: (N,) bool its points in the region.
        rows: >= 1; speed_m_s: > 0.
    """
    from scipy.spatial import cKDTree

    pts, nrm = np.asarray(points_m, dtype=np.float64), np.asarray(normals, dtype=np.float64)
    reg = pts[np.asarray(mask, dtype=bool)]
    if len(reg) < 3:
        raise InputError("spec", "the spec's region has fewer than 3 points")
    if rows < 1 or not speed_m_s > 0:
        raise InputError("spec_start", f"need rows >= 1 and a speed > 0, got {rows}, "
                                       f"{speed_m_s}")
    centre, u, w, n = region_frame(reg, nrm[np.asarray(mask, dtype=bool)])
    ru, rw = (reg - centre) @ u, (reg - centre) @ w
    w_lo, w_hi = rw.min() + inset_m, rw.max() - inset_m
    w_rows = np.array([0.5 * (w_lo + w_hi)]) if rows == 1 or w_hi <= w_lo \
        else np.linspace(w_lo, w_hi, rows)
    half = 0.5 * (w_rows[1] - w_rows[0]) if len(w_rows) > 1 else 0.5 * (rw.max() - rw.min())
    # the surface the raster follows: the part's points facing the way the region does (not
    # a solid's side faces beyond the region's edge, which the rows must not aim at)
    facing = nrm @ n >= FACING_COS
    pts, nrm = pts[facing], nrm[facing]
    pu, pw = (pts - centre) @ u, (pts - centre) @ w
    tree = cKDTree(pts)
    k = min(8, len(pts))
    pos, on = [], []
    for i, wk in enumerate(w_rows):
        near = np.abs(rw - wk) <= max(half, 1e-4)
        u0, u1 = (ru[near].min(), ru[near].max()) if near.any() else (ru.min(), ru.max())
        # past the region's ends by the overrun, but not past the part's facing surface
        band = np.abs(pw - wk) <= max(half, 1e-4)
        a, b = u0 - overrun_m, u1 + overrun_m
        if band.any():
            a, b = max(a, min(u0, float(pu[band].min()))), min(b, max(u1, float(pu[band].max())))
        us = np.linspace(a, b, max(2, int(np.ceil((b - a) / step_m)) + 1))
        if i % 2 == 1:
            us = us[::-1]
        q = centre + us[:, None] * u + wk * w
        nb = tree.query(q, k=k)[1].reshape(len(q), -1)
        surf_n = nrm[nb].mean(axis=1)
        surf_n /= np.maximum(np.linalg.norm(surf_n, axis=1, keepdims=True), 1e-12)
        # onto the surface: along n to the plane of the nearest points
        q = q + (((pts[nb].mean(axis=1) - q) @ n))[:, None] * n
        pos.append(q + height_m * surf_n)
        on.append(np.ones(len(q), dtype=bool))
        on[-1][-1] = False  # the turn to the next row: gun off
    p = np.vstack(pos)
    o = np.concatenate(on)
    # the spray axis: back along the surface normal under each pose
    nb = tree.query(p, k=k)[1].reshape(len(p), -1)
    sn = nrm[nb].mean(axis=1)
    axis = -sn / np.maximum(np.linalg.norm(sn, axis=1, keepdims=True), 1e-12)
    seg = np.linalg.norm(np.diff(p, axis=0), axis=1)
    t = np.concatenate([[0.0], np.cumsum(np.maximum(seg, 1e-9) / speed_m_s)])
    return Trajectory.from_axis(t, p, axis, o)


def _film(gun: Gun, points_m: np.ndarray, normals: np.ndarray, traj: Trajectory) -> np.ndarray:
    return np.asarray(thickness_um(gun, points_m, normals, discretize(traj, POSE_STEP_M / 2)))


def spec_start(points_m: np.ndarray, normals: np.ndarray, mask: np.ndarray,
               band_um: tuple[float, float], film_gun: Gun, bounds: Bounds, *,
               color_gun: Gun | None = None,
               color_error: Callable[[np.ndarray], float] | None = None) -> SpecStart:
    """Design the coating raster over a spec's region (see the module's docstring).

    Args:
        points_m, normals: (N, 3) the part; mask: (N,) bool the spec's region.
        band_um: the planning band (:attr:`spcp.planning.spec.FilmSpec.plan_band_um`).
        film_gun: the gun of the dry film; bounds: the search's height and speed bounds.
        color_gun: the gun whose film the color model reads (default ``film_gun``).
        color_error: the predicted color error of a color film (N,) um (the optimizer's
            f1 of a single pass); None: designs compete on the film outside the region.

    Returns:
        The :class:`SpecStart`.
    """
    pts, nrm = np.asarray(points_m, dtype=np.float64), np.asarray(normals, dtype=np.float64)
    m = np.asarray(mask, dtype=bool)
    lo, hi = float(band_um[0]), float(band_um[1])
    if not 0 <= lo < hi:
        raise InputError("spec", f"need a band 0 <= lo < hi, got {lo:g} {hi:g}")
    centre, u, w, _ = region_frame(pts[m], nrm[m])
    width = float(np.ptp((pts[m] - centre) @ w))
    h_lo, h_hi = bounds.height_m
    v_lo, v_hi = bounds.speed_m_s
    v_ref = float(np.sqrt(v_lo * v_hi))
    heights = sorted({float(np.clip(s * film_gun.height_m, h_lo, h_hi)) for s in HEIGHT_SHARES})
    cands: list[tuple[float, float, SpecStart]] = []
    for h in heights:
        r = footprint_radius_m(film_gun, h)
        seen: set[tuple[int, float]] = set()
        for ps in PITCH_SHARES:
            for ins in INSET_SHARES:
                inset = ins * r
                rows = max(1, int(round((width - 2 * inset) / (ps * r))) + 1)
                if (rows, inset) in seen:
                    continue
                seen.add((rows, inset))
                for ov in OVERRUN_SHARES:
                    traj = coat_raster(pts, nrm, m, height_m=h, rows=rows, inset_m=inset,
                                       overrun_m=ov * r, speed_m_s=v_ref)
                    film = _film(film_gun, pts, nrm, traj)
                    # the film scale (speed v_ref / scale, within the bounds) with the most
                    # region points in the band, then the median nearest the band's middle
                    scales = np.clip(FILM_SCALES, v_ref / v_hi, v_ref / v_lo)
                    reg = film[m][None] * scales[:, None]
                    share = np.mean((reg >= lo) & (reg <= hi), axis=1)
                    mid = np.sqrt(max(lo, 1e-6) * hi)
                    off = np.abs(np.log(np.maximum(np.median(reg, axis=1), 1e-9) / mid))
                    i = int(np.lexsort((off, -share))[0])
                    speed = v_ref / float(scales[i])
                    outside = float(np.mean(film[~m]) * scales[i]) if (~m).any() else 0.0
                    traj = coat_raster(pts, nrm, m, height_m=h, rows=rows, inset_m=inset,
                                       overrun_m=ov * r, speed_m_s=speed)
                    pitch = (width - 2 * inset) / max(rows - 1, 1)
                    cands.append((float(share[i]), outside, SpecStart(
                        traj, h, speed, rows, pitch, inset, ov * r, float(share[i]), outside,
                        float("nan"), 0)))
    best_share = max(c[0] for c in cands)
    near = [c for c in cands if c[0] >= best_share - SHARE_SLACK]
    if color_error is not None:
        cgun = color_gun or film_gun
        scored = []
        for share, outside, st in near:
            err = float(color_error(_film(cgun, pts, nrm, st.trajectory)))
            scored.append((err, -share, outside, st))
        scored.sort(key=lambda c: c[:3])
        err, _, _, st = scored[0]
    else:
        near.sort(key=lambda c: (c[1], -c[0]))
        st, err = near[0][2], float("nan")
    return SpecStart(st.trajectory, st.height_m, st.speed_m_s, st.rows, st.pitch_m, st.inset_m,
                     st.overrun_m, st.in_band, st.outside_um, err, len(cands))


def spec_band(specs: Sequence[FilmSpec]) -> tuple[float, float]:
    """The planning band a start over several specs' regions aims at: the bands' overlap,
    or the first spec's band when they do not overlap."""
    bands = [sp.plan_band_um for sp in specs]
    lo, hi = max(b[0] for b in bands), min(b[1] for b in bands)
    return (lo, hi) if lo < hi else bands[0]


def plan_spec_start(model: ColorModel, part: Part, target: Cloud, paints: Sequence[str],
                    gun: Gun, specs: Sequence[FilmSpec], bounds: Bounds, *,
                    film_gun: Gun | None = None) -> SpecStart:
    """:func:`spec_start` for a plan: over the union of the specs' regions on the part (the
    target matched to it by nearest neighbour), aiming at :func:`spec_band`, the dry film
    from ``film_gun`` (None: ``gun``'s own film), designs compared on the color the model
    predicts from ``gun``'s film (one paint; with several passes on the film outside the
    regions, every pass then following the raster at ``len(paints)`` times its speed so
    that their films add up to the designed one)."""
    if not specs:
        raise InputError("specs", "a spec start needs at least one spec")
    target_rgb, _ = match_target(part.points_m, target.points_m, target.colors)
    mask = np.zeros(len(part), dtype=bool)
    for sp in specs:
        mask |= region_mask(sp, part.points_m, part.base_rgb, target_rgb)
    color_error = None
    if len(paints) == 1:
        def color_error(film_um: np.ndarray) -> float:
            pred = predict_colors(model, part.base_rgb, film_um, paints[0])
            return float(rms_color_error(pred, target_rgb))
    start = spec_start(part.points_m, part.normals, mask, spec_band(specs), film_gun or gun,
                       bounds, color_gun=gun, color_error=color_error)
    if len(paints) > 1:
        speed = min(start.speed_m_s * len(paints), bounds.speed_m_s[1])
        traj = coat_raster(part.points_m, part.normals, mask, height_m=start.height_m,
                           rows=start.rows, inset_m=start.inset_m, overrun_m=start.overrun_m,
                           speed_m_s=speed)
        start = replace(start, trajectory=traj, speed_m_s=speed)
    return start
