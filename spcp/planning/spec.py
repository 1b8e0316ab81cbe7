"""A dry-film-thickness spec: a minimum and a maximum film, in um, over a region of the part.

A paint line's coating spec says how thick the film must be as well as how it must look: a
color match with 8 um of paint fails its corrosion or hiding spec. :class:`FilmSpec` states a
band ``[min_um, max_um]`` over a region: the target's painted region (``"target"``, the
default: where the target's color differs from the base, :func:`changed_region`), the whole
part (``"part"``), or the part's points near a region cloud (an (R, 3) array, e.g. a cropped
scan or a CAD sub-surface).

The film is the total over all paint passes (a dry film gauge reads the whole stack). Three
uses share the functions here:

- the optimizer's constraints (:func:`constraint_values`: per spec, the mean relative
  shortfall below the band and excess above it over the region, both <= 0 exactly when every
  region point is in the band; pymoo's ``G``),
- the report of a painted or predicted film (:func:`spec_report`: the share of the region in
  spec, too thin, too thick; ``spcp score``, the run outputs),
- the editor's and the figures' spec view (:func:`classify`: each point in spec, too thin,
  too thick or outside every region; :data:`CLASS_NAMES`, :data:`CLASS_COLORS`).

The planner may plan to a band narrower than the tolerance (``margin`` at its lower end,
``margin_max`` at its upper, shares of the thickness), since the film it predicts comes from a
gun fitted to a few gauge readings and the real spray, with its aim and flow errors, differs
from it by about 10 % (docs/optimization.md says how ``spcp optimize``'s defaults were chosen).
"""
from __future__ import annotations

from dataclasses import dataclass
from typing import Any, Sequence

import numpy as np

from spcp._plumbing.errors import InputError
from spcp.physics.spacing import point_spacing_m

#: color distance (RGB, 0..1) above which a target point counts as changed from its base
CHANGED_RGB = 0.1

#: neighbours of the majority vote that smooths the changed-region mask against noise
CHANGED_K = 12

#: the point classes of :func:`classify`
IN_SPEC, TOO_THIN, TOO_THICK, OUTSIDE = 0, 1, 2, 3
CLASS_NAMES = ("in spec", "too thin", "too thick", "outside the spec's region")
#: sRGB in [0, 1] of each class in the spec views: green, blue, red, light grey
CLASS_COLORS = np.array([[0.17, 0.63, 0.17], [0.12, 0.47, 0.71], [0.84, 0.15, 0.16],
                         [0.82, 0.82, 0.82]])

#: the largest film a spec may state, um (a coat of paint, not a casting)
MAX_SPEC_UM = 10_000.0

#: the planning margins ``spcp optimize --spec`` uses by default at the band's lower and
#: upper end (:attr:`FilmSpec.margin`, :attr:`FilmSpec.margin_max`): chosen on the closed
#: loop's development case "coat": the lower one where nearly every painted point out of the
#: spec was too thin, the upper one once the search started from the spec's coating raster
#: (:mod:`spcp.planning.spec_raster`), whose refined plans then erred too thick
#: (docs/optimization.md)
DEFAULT_MARGIN = 0.2
DEFAULT_MARGIN_MAX = 0.15


def changed_region(points_m: np.ndarray, base_rgb: np.ndarray, target_rgb: np.ndarray,
                   tree: Any = None) -> np.ndarray:
    """(N,) bool: the points whose target color differs from their base by more than
    :data:`CHANGED_RGB`, by a majority of their :data:`CHANGED_K` nearest neighbours
    (``tree``: a kd-tree of ``points_m`` to reuse)."""
    from scipy.spatial import cKDTree

    raw = np.linalg.norm(np.asarray(target_rgb) - np.asarray(base_rgb), axis=1) > CHANGED_RGB
    k = min(CHANGED_K, len(points_m))
    tree = cKDTree(points_m) if tree is None else tree
    nb = tree.query(points_m, k=k)[1].reshape(len(points_m), -1)
    return np.asarray(raw[nb].mean(axis=1) > 0.5)


@dataclass(frozen=True, eq=False)
class FilmSpec:
    """A dry-film-thickness band over a region of the part.

    Attributes:
        min_um, max_um: the band, um (0 <= min_um < max_um).
        region: ``"target"`` (the target's painted region, :func:`changed_region`),
            ``"part"`` (every point of the part) or an (R, 3) array of the region's points,
            metres, in the part's frame (a part point belongs to it when it lies within
            1.5 point spacings of one of them).
        name: a label for reports (default: the region's kind).
        margin: share of the thickness by which the planner narrows the band at both ends
            (plans to ``[min (1 + margin), max (1 - margin_max)]``); 0 plans to the band
            itself. Reports always use the band.
        margin_max: the margin at the band's upper end (None: ``margin``).
        share: the share of the region's points that must be in the band (1: every point;
            0.9 is a "90 %" acceptance rule of the kind paint-line specs state for gauge
            readings). The planner's constraints then leave the worst ``1 - share`` of the
            points out.
        edge_m: leave out the region's points within this distance of its edge, metres
            (where a sprayed coat tapers to nothing and a gauge is not put; 0: none). The
            edge is where the region meets the part's points outside it.
    """

    min_um: float
    max_um: float
    region: str | np.ndarray = "target"
    name: str = ""
    margin: float = 0.0
    share: float = 1.0
    edge_m: float = 0.0
    margin_max: float | None = None

    def __post_init__(self) -> None:
        lo, hi = self.min_um, self.max_um
        for v in (lo, hi):
            if isinstance(v, bool) or not isinstance(v, (int, float, np.integer, np.floating)):
                raise InputError("spec", f"thicknesses must be numbers, got {v!r}")
        if not (np.isfinite(lo) and np.isfinite(hi) and 0 <= lo < hi <= MAX_SPEC_UM):
            raise InputError("spec", f"need 0 <= MIN < MAX <= {MAX_SPEC_UM:g} um, got "
                                     f"{lo:g} {hi:g}")
        if self.margin_max is None:
            object.__setattr__(self, "margin_max", self.margin)
        for m in (float(self.margin), float(self.margin_max or 0.0)):
            if not (np.isfinite(m) and 0 <= m < 0.5):
                raise InputError("spec_margin", f"must be in [0, 0.5), got {m}")
        if not (np.isfinite(self.edge_m) and 0 <= self.edge_m <= 1.0):
            raise InputError("spec_edge", f"must be in [0, 1] m, got {self.edge_m}")
        if not (np.isfinite(self.share) and 0.5 <= self.share <= 1.0):
            raise InputError("spec_share", f"must be in [0.5, 1], got {self.share}")
        if (hi * (1 - float(self.margin_max or 0.0))) <= lo * (1 + self.margin):
            raise InputError("spec_margin", f"a margin of {self.margin:g} leaves no band of "
                                            f"{lo:g}-{hi:g} um")
        object.__setattr__(self, "min_um", float(lo))
        object.__setattr__(self, "max_um", float(hi))
        if isinstance(self.region, str):
            if self.region not in ("target", "part"):
                raise InputError("spec", f"unknown region {self.region!r} (target, part or "
                                         f"an (R, 3) cloud)")
        else:
            r = np.asarray(self.region, dtype=np.float64)
            if r.ndim != 2 or r.shape[1] != 3 or len(r) == 0 or not np.all(np.isfinite(r)):
                raise InputError("spec", f"a region cloud must be a finite (R, 3) array, "
                                         f"got shape {r.shape}")
            object.__setattr__(self, "region", r)
        if not self.name:
            object.__setattr__(self, "name", self.region if isinstance(self.region, str)
                               else "region")

    @property
    def plan_band_um(self) -> tuple[float, float]:
        """The band the planner plans to: narrowed by ``margin`` (``margin_max`` at the top),
        um."""
        top = float(self.margin_max or 0.0)
        return self.min_um * (1 + self.margin), self.max_um * (1 - top)

    def to_dict(self) -> dict[str, Any]:
        """The JSON form (summary.json): the band, the region's kind and size, the margin."""
        region = (self.region if isinstance(self.region, str)
                  else f"cloud of {len(self.region)} points")
        return {"name": self.name, "min_um": self.min_um, "max_um": self.max_um,
                "region": region, "margin": self.margin, "margin_max": self.margin_max,
                "share": self.share,
                "edge_m": self.edge_m}


def region_mask(spec: FilmSpec, points_m: np.ndarray, base_rgb: np.ndarray,
                target_rgb: np.ndarray | None) -> np.ndarray:
    """(N,) bool: the part's points the spec covers.

    Args:
        spec: the spec.
        points_m: (N, 3) the part's points, m; base_rgb: (N, 3) their bare colors.
        target_rgb: (N, 3) the target matched to them (needed for ``region="target"``).

    Raises:
        InputError: a target region without a target, or a region that covers no point.
    """
    from scipy.spatial import cKDTree

    pts = np.asarray(points_m, dtype=np.float64)
    if isinstance(spec.region, str):
        if spec.region == "part":
            mask = np.ones(len(pts), dtype=bool)
        else:
            if target_rgb is None:
                raise InputError("spec", "a spec over the target's region needs a target")
            mask = changed_region(pts, base_rgb, target_rgb)
    else:
        tol = 1.5 * max(point_spacing_m(pts), point_spacing_m(spec.region), 1e-6)
        d, _ = cKDTree(spec.region).query(pts, k=1)
        mask = np.asarray(d <= tol)
    if spec.edge_m > 0 and mask.any() and not mask.all():
        d, _ = cKDTree(pts[~mask]).query(pts[mask], k=1)
        core = np.zeros(len(pts), dtype=bool)
        core[np.flatnonzero(mask)[d > spec.edge_m]] = True
        mask = core
    if not mask.any():
        raise InputError("spec", f"the {spec.name} region covers none of the part's "
                                 f"{len(pts)} points")
    return np.asarray(mask)


def constraint_values(thickness_um: np.ndarray, specs: Sequence[FilmSpec],
                      masks: Sequence[np.ndarray]) -> np.ndarray:
    """The optimizer's inequality constraints (pymoo ``G <= 0``), two per spec.

    For each spec, over its region's points and the planner's band ``[lo, hi]``
    (:attr:`FilmSpec.plan_band_um`): the mean of ``max(0, lo - t) / lo`` (too thin; 0 when
    ``lo`` is 0) and the mean of ``max(0, t - hi) / hi`` (too thick). Both are 0 exactly when
    every region point is in the band, and grow smoothly with how far and how many points
    are out of it, which gives NSGA-II's constraint domination and the refinement a
    direction. With ``share < 1`` the ``floor((1 - share) n)`` points farthest out of the
    band are left out of both means (0 then when no more points than that are out).

    Args:
        thickness_um: (N, P) total film per point and individual, points first, um.
        specs: the specs; masks: their (N,) bool regions (:func:`region_mask`).

    Returns:
        (P, 2 S) float64.
    """
    t = np.asarray(thickness_um)
    cols = []
    for spec, mask in zip(specs, masks):
        lo, hi = spec.plan_band_um
        tr = t[np.asarray(mask)].astype(np.float64)
        thin = np.maximum(0.0, lo - tr) / lo if lo > 0 else np.zeros_like(tr)
        thick = np.maximum(0.0, tr - hi) / hi
        n = len(tr)
        drop = int(np.floor((1.0 - spec.share) * n + 1e-9))
        if drop > 0 and n > drop:
            # keep the n - drop points nearest the band (per individual)
            keep = np.argpartition(thin + thick, n - drop - 1, axis=0)[:n - drop]
            thin = np.take_along_axis(thin, keep, axis=0)
            thick = np.take_along_axis(thick, keep, axis=0)
        cols += [thin.mean(axis=0), thick.mean(axis=0)]
    return np.column_stack(cols) if cols else np.zeros((t.shape[1], 0))


def classify(thickness_um: np.ndarray, specs: FilmSpec | Sequence[FilmSpec],
             masks: np.ndarray | Sequence[np.ndarray] | None = None) -> np.ndarray:
    """(N,) int8 class per point: :data:`IN_SPEC`, :data:`TOO_THIN`, :data:`TOO_THICK` or
    :data:`OUTSIDE` (in no spec's region), against the specs' own bands (not the planner's).

    Args:
        thickness_um: (N,) total film per point, um.
        specs: one spec or several.
        masks: the specs' (N,) bool regions (:func:`region_mask`); None: every point (one
            spec over the whole part).

    A point in several regions takes the worst verdict: too thin over too thick over in spec.
    """
    t = np.asarray(thickness_um, dtype=np.float64).reshape(-1)
    spec_list = [specs] if isinstance(specs, FilmSpec) else list(specs)
    if masks is None:
        mask_list = [np.ones(len(t), dtype=bool)] * len(spec_list)
    elif isinstance(masks, np.ndarray) and masks.ndim == 1:
        mask_list = [masks]
    else:
        mask_list = [np.asarray(m, dtype=bool) for m in masks]
    if len(mask_list) != len(spec_list):
        raise InputError("masks", f"{len(mask_list)} regions for {len(spec_list)} specs")
    out = np.full(len(t), OUTSIDE, dtype=np.int8)
    thin = np.zeros(len(t), dtype=bool)
    thick = np.zeros(len(t), dtype=bool)
    for spec, mask in zip(spec_list, mask_list):
        if mask.shape != t.shape:
            raise InputError("masks", f"a region of {mask.shape} for {t.shape} points")
        out[mask] = IN_SPEC
        thin |= mask & (t < spec.min_um)
        thick |= mask & (t > spec.max_um)
    out[thick] = TOO_THICK
    out[thin] = TOO_THIN
    return out


def class_colors(classes: np.ndarray) -> np.ndarray:
    """(N, 3) sRGB of :func:`classify`'s classes (:data:`CLASS_COLORS`)."""
    return np.asarray(CLASS_COLORS[np.asarray(classes, dtype=np.int64)])


@dataclass(frozen=True)
class SpecReport:
    """How a film meets one spec over its region.

    Attributes:
        name, min_um, max_um: the spec.
        n: points in its region.
        in_spec, too_thin, too_thick: shares of them (add up to 1).
        median_um, p05_um, p95_um: the film's median and 5th / 95th percentiles there.
        share: the spec's required share in the band; meets: ``in_spec >= share``.
    """

    name: str
    min_um: float
    max_um: float
    n: int
    in_spec: float
    too_thin: float
    too_thick: float
    median_um: float
    p05_um: float
    p95_um: float
    share: float = 1.0

    @property
    def meets(self) -> bool:
        return bool(self.in_spec >= self.share - 1e-12)

    def to_dict(self) -> dict[str, Any]:
        return {**{k: getattr(self, k) for k in self.__dataclass_fields__}, "meets": self.meets}


def spec_report(thickness_um: np.ndarray, specs: Sequence[FilmSpec],
                masks: Sequence[np.ndarray]) -> list[SpecReport]:
    """One :class:`SpecReport` per spec for a film (N,) um over the specs' regions."""
    t = np.asarray(thickness_um, dtype=np.float64).reshape(-1)
    out = []
    for spec, mask in zip(specs, masks):
        tr = t[np.asarray(mask, dtype=bool)]
        n = len(tr)
        if n == 0:
            raise InputError("spec", f"the {spec.name} region covers no point")
        thin = float(np.mean(tr < spec.min_um))
        thick = float(np.mean(tr > spec.max_um))
        q = np.percentile(tr, [5, 50, 95])
        out.append(SpecReport(spec.name, spec.min_um, spec.max_um, n, 1.0 - thin - thick,
                              thin, thick, float(q[1]), float(q[0]), float(q[2]), spec.share))
    return out
