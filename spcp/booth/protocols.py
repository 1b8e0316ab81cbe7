"""The spraying protocols: groups A and B (the paper's Tables 1-2, Fig. 4) and the lure (Fig. 14).

- **Group A** (single base color, Fig. 4 a-c): 24 fixed-point sprays, one per row of Table 1,
  on plates brushed with a uniform red, green, blue or white base coat, gun square to the
  plate at 12 or 16 cm, dwelling long enough that the center hides fully and the rim fades.
- **Group B** (gradient base color, Fig. 4 d-g): 6 experiments at 16 cm, one per row of
  Table 2. On a plate brushed white, a straight-line spray of the second paint makes a
  white-to-color gradient (capture ``2-Na``: base ``white``, paint the gradient color); then
  two crossed straight-line sprays of the third paint (capture ``2-Nb``: base e.g.
  ``white-red gradient``, paint the third paint). The pre cloud of ``2-Nb`` shows the result
  of ``2-Na``.
- **Group C** (other base colors, off the paper's tables): fixed-point sprays as group A's,
  on plates brushed with each of the 24 ColorChecker patches (the base chart's, *N Ohta*),
  three captures per base: every paint of group A but the one closest to the base color
  (:func:`table_c`). It is for predicting new parts: the held-out bases and captures are
  fixed below (:data:`C_TEST_BASES`, ...), chosen before anything was measured on them.
- **Lure** (Fig. 14): a lure body with a white base coat, a two-pass raster of green over the
  back of its front part, gun 8 cm off the flank (:func:`lure_workpiece`).

Trajectories are in the camera frame; every capture of a protocol shares the camera.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import pandas as pd

from spcp.booth.workpieces import Workpiece, lure, plate
from spcp.physics.guns import BetaGun
from spcp.physics.trajectory import Trajectory

GROUPS = ("A", "B", "C", "lure")

#: Table 1 of the paper: (base color, paint color, gun height in cm) for ids 1-1 .. 1-24.
TABLE_1: tuple[tuple[str, str, int], ...] = tuple(
    (base, paint, h)
    for base, paint in [("red", "white"), ("green", "white"), ("blue", "white"),
                        ("white", "red"), ("green", "red"), ("blue", "red"),
                        ("red", "green"), ("blue", "green"), ("white", "green"),
                        ("red", "blue"), ("green", "blue"), ("white", "blue")]
    for h in (12, 16))
#: Table 2 of the paper: (gradient color, paint color, gun height in cm) for ids 2-1 .. 2-6.
TABLE_2: tuple[tuple[str, str, int], ...] = (
    ("red", "green", 16), ("red", "blue", 16), ("green", "red", 16),
    ("green", "blue", 16), ("blue", "red", 16), ("blue", "green", 16))

#: Group C: the paints sprayed (group A's), the base chart's patches are the base coats
C_PAINTS = ("white", "red", "green", "blue")
#: Group C: captures per base coat (every paint of C_PAINTS but the one closest to the base)
C_PER_BASE = 3

# The held-out parts of group C, fixed on 2026-12-19 before any capture of group C was made
# or any number measured on it. Drawn once with numpy's default_rng(20261219): a permutation
# of the 20 patches that group A does not use as a base (red, green, blue, white); its first
# six are the test bases, the next four the validation bases. Then a permutation of the 14
# development bases (the other 10 and group A's 4): from the first seven one capture each is
# a held-out test capture, from the other seven one each a validation capture (the capture
# index 0-2 drawn by the same generator: test blue flower 1, yellow 2, blue sky 0, yellow
# green 0, white 0, red 2, orange 2; validation magenta 0, neutral 5 1, neutral 3.5 1,
# neutral 6.5 0, neutral 8 1, green 2, blue 1). Of a held-out base's three captures the first two
# are scored and the third is given only to the comparison model "trained on those bases".
#: bases no training capture has; all their captures are held out (test)
C_TEST_BASES = ("purplish blue", "light skin", "purple", "orange yellow", "moderate red",
                "foliage")
#: bases held out while the design is chosen (validation); training data for the final model
C_VALIDATION_BASES = ("black 2 (1.5 D)", "cyan", "bluish green", "dark skin")
#: whole captures of development bases held out for the test (the new-captures protocol)
C_TEST_CAPTURES = ("3-14", "3-48", "3-7", "3-31", "3-55", "3-45", "3-21")
#: whole captures of development bases held out while the design is chosen (validation)
C_VALIDATION_CAPTURES = ("3-49", "3-65", "3-68", "3-61", "3-59", "3-42", "3-38")

#: Group A dwell at each gun height, s: about 2.5x the slowest paint's hiding at the center.
DWELL_S = {12: 1.5, 16: 2.6}
#: Group B gun speed along the gradient line and along the crossed lines, m/s.
GRADIENT_SPEED_M_S = 0.025
CROSS_SPEED_M_S = 0.030
#: Group B: half length of the gradient line and of each crossed line, m (past the plate's
#: edges, so the gun is at speed over the whole plate).
LINE_HALF_M = 0.11

#: The nominal (calibrated) gun written to capture.json: a beta cone of this half-angle
#: tangent, on-axis rate NOMINAL_RATE_UM_S at 16 cm scaled by inverse square.
NOMINAL_TAN = 0.28
NOMINAL_RATE_UM_S = 45.0
NOMINAL_BETA = 2.0

#: Lure protocol: paint, base coat, gun distance from the flank, raster passes.
LURE_PAINT = "green"
LURE_COAT = "white"
LURE_HEIGHT_M = 0.08
LURE_SPEED_M_S = 0.08
LURE_X_RANGE_M = (-0.07, -0.01)        # along the body, from beyond the nose to mid-body
LURE_DORSAL_M = (0.024, 0.015)         # pass offsets above the body axis (toward the back)


@dataclass(frozen=True)
class Step:
    """One spraying step of a protocol, i.e. one capture.

    Attributes:
        id: capture id (``1-7``, ``2-3a``, ``L-1``).
        experiment: the table row it belongs to (``1-7``, ``2-3``, ``L-1``).
        group: ``"A"``, ``"B"`` or ``"lure"``.
        base: ``capture.json`` base text.
        paint: the paint sprayed in this step.
        height_cm: gun distance from the surface, cm.
        coat: the opaque base coat under everything.
        below: ids of the steps sprayed before this one on the same workpiece, bottom first.
    """

    id: str
    experiment: str
    group: str
    base: str
    paint: str
    height_cm: float
    coat: str
    below: tuple[str, ...] = ()


def table_1() -> pd.DataFrame:
    """The paper's Table 1 (group A): id, base, paint, height_cm."""
    return pd.DataFrame([{"id": f"1-{i}", "base": b, "paint": p, "height_cm": h}
                         for i, (b, p, h) in enumerate(TABLE_1, start=1)])


def table_2() -> pd.DataFrame:
    """The paper's Table 2 (group B): id, base (``White-Red gradient``), paint, height_cm."""
    return pd.DataFrame([{"id": f"2-{i}", "base": f"White-{g.capitalize()} gradient",
                          "paint": p, "height_cm": h}
                         for i, (g, p, h) in enumerate(TABLE_2, start=1)])


def c_bases() -> tuple[str, ...]:
    """Group C's base coats: the 24 patches of the base chart (ColorChecker N Ohta), in the
    chart's order."""
    from spcp.booth.spectra import BASE_CHART, chart_patches   # deferred: colour-science

    return chart_patches(BASE_CHART)


def table_c() -> pd.DataFrame:
    """Group C: id, base, paint, height_cm; ids ``3-1`` .. ``3-72``, three per base in the
    chart's order. A base gets every paint of :data:`C_PAINTS` but the one whose masstone is
    closest to it in sRGB (white on the white patch would show nothing), and the heights
    alternate between 12 and 16 cm."""
    from spcp.booth import spectra   # deferred: colour-science

    masstones = {p: spectra.reflectance_to_srgb(spectra.paint_masstone(p)) for p in C_PAINTS}
    rows = []
    for i, base in enumerate(c_bases()):
        rgb = spectra.reflectance_to_srgb(spectra.base_coat(base))
        nearest = min(C_PAINTS, key=lambda p: float(np.linalg.norm(masstones[p] - rgb)))
        chosen = [p for p in C_PAINTS if p != nearest][:C_PER_BASE]
        for j, paint in enumerate(chosen):
            rows.append({"id": f"3-{C_PER_BASE * i + j + 1}", "base": base, "paint": paint,
                         "height_cm": 12 if (i + j) % 2 == 0 else 16})
    return pd.DataFrame(rows)


def c_split(role: str) -> tuple[str, ...]:
    """Capture ids of one part of group C's held-out design.

    Args:
        role: ``"test-captures"`` (:data:`C_TEST_CAPTURES`), ``"test-bases"`` (the first two
            captures of each :data:`C_TEST_BASES`, scored), ``"test-bases-train"`` (their
            third, for the model trained on those bases), the same three with
            ``validation`` (:data:`C_VALIDATION_CAPTURES`, :data:`C_VALIDATION_BASES`), or
            ``"train"`` (every capture of the development bases that is neither a test nor a
            validation capture).
    """
    t = table_c()
    by_base = {b: list(g["id"]) for b, g in t.groupby("base", sort=False)}
    kind, _, part = role.partition("-")
    if role == "train":
        held = set(C_TEST_CAPTURES) | set(C_VALIDATION_CAPTURES)
        out = [i for b, ids in by_base.items()
               if b not in C_TEST_BASES + C_VALIDATION_BASES for i in ids if i not in held]
        return tuple(out)
    if kind not in ("test", "validation"):
        raise ValueError(f"unknown group C role {role!r}")
    caps, bases = ((C_TEST_CAPTURES, C_TEST_BASES) if kind == "test"
                   else (C_VALIDATION_CAPTURES, C_VALIDATION_BASES))
    if part == "captures":
        return tuple(caps)
    if part == "bases":
        return tuple(i for b in bases for i in by_base[b][:2])
    if part == "bases-train":
        return tuple(by_base[b][2] for b in bases)
    raise ValueError(f"unknown group C role {role!r}")


def steps(group: str) -> list[Step]:
    """Every capture of a protocol, in spraying order.

    Args:
        group: ``"A"``, ``"B"`` or ``"lure"``.
    Raises:
        ValueError: unknown group.
    """
    if group == "A":
        return [Step(f"1-{i}", f"1-{i}", "A", b, p, float(h), b)
                for i, (b, p, h) in enumerate(TABLE_1, start=1)]
    if group == "B":
        out = []
        for i, (g, p, h) in enumerate(TABLE_2, start=1):
            out.append(Step(f"2-{i}a", f"2-{i}", "B", "white", g, float(h), "white"))
            out.append(Step(f"2-{i}b", f"2-{i}", "B", f"white-{g} gradient", p, float(h),
                            "white", (f"2-{i}a",)))
        return out
    if group == "C":
        return [Step(r.id, r.id, "C", r.base, r.paint, float(r.height_cm), r.base)
                for r in table_c().itertuples()]
    if group == "lure":
        return [Step("L-1", "L-1", "lure", LURE_COAT, LURE_PAINT, LURE_HEIGHT_M * 100,
                     LURE_COAT)]
    raise ValueError(f"unknown booth group {group!r} (use one of {', '.join(GROUPS)})")


#: Plate side per group, m: room around a 16 cm spot (A) and around the crossed passes (B).
PLATE_SIZE_M = {"A": 0.14, "B": 0.16, "C": 0.14}


def workpiece(group: str) -> Workpiece:
    """The part a protocol sprays: a plate (A and C: 14 cm, B: 16 cm square) or the lure
    body."""
    return lure() if group == "lure" else plate(size_m=PLATE_SIZE_M[group])


def nominal_gun(height_m: float):
    """The calibrated beta gun written to ``capture.json`` for a spraying at ``height_m``."""
    return BetaGun(rate_um_s=round(NOMINAL_RATE_UM_S * (0.16 / height_m) ** 2, 3),
                   radius_m=round(NOMINAL_TAN * height_m, 6), height_m=height_m,
                   beta=NOMINAL_BETA)


def polyline(points: list[np.ndarray], speed_m_s: float, on: list[bool], axis: np.ndarray
             ) -> Trajectory:
    """A polyline at constant speed; ``on[i]`` is the gun state along segment i."""
    p = np.asarray(points, dtype=float)
    seg = np.linalg.norm(np.diff(p, axis=0), axis=1)
    t = np.concatenate([[0.0], np.cumsum(seg / speed_m_s)])
    return Trajectory.from_axis(t, p, np.broadcast_to(axis, p.shape), [*on, False])


def fixed_point(work: Workpiece, height_m: float, dwell_s: float) -> Trajectory:
    """A dwell square to the plate over its center (Fig. 4 b)."""
    n = work.axes[:, 2]
    nozzle = work.center_m + height_m * n
    return Trajectory.from_axis([0.0, dwell_s], [nozzle, nozzle], [-n, -n], [True, False])


def gradient_line(work: Workpiece, height_m: float, speed_m_s: float = GRADIENT_SPEED_M_S
                  ) -> Trajectory:
    """One straight pass along the plate's u axis through its center (Fig. 4 e)."""
    u, n = work.axes[:, 0], work.axes[:, 2]
    c = work.center_m + height_m * n
    return polyline([c - LINE_HALF_M * u, c + LINE_HALF_M * u], speed_m_s, [True], -n)


def crossed_lines(work: Workpiece, height_m: float, speed_m_s: float = CROSS_SPEED_M_S
                  ) -> Trajectory:
    """Two straight passes crossing at the plate center at +-45 deg to the gradient (Fig. 4 f).

    The gun is off while it moves from the end of the first pass to the start of the second.
    """
    u, v, n = work.axes[:, 0], work.axes[:, 1], work.axes[:, 2]
    c = work.center_m + height_m * n
    d1, d2 = (u + v) / np.sqrt(2), (u - v) / np.sqrt(2)
    pts = [c - LINE_HALF_M * d1, c + LINE_HALF_M * d1, c - LINE_HALF_M * d2,
           c + LINE_HALF_M * d2]
    return polyline(pts, speed_m_s, [True, False, True], -n)


def lure_raster(work: Workpiece, *, height_m: float = LURE_HEIGHT_M,
                x_range_m: tuple[float, float] = LURE_X_RANGE_M,
                dorsal_m: tuple[float, ...] = LURE_DORSAL_M,
                speed_m_s: float = LURE_SPEED_M_S) -> Trajectory:
    """A raster over the lure's flank facing the camera: passes along the body, gun off
    between passes, alternating direction (Fig. 14 c).

    Args:
        work: the lure (:func:`spcp.booth.workpieces.lure`).
        height_m: nozzle distance from the flank's widest point, m.
        x_range_m: start and end of each pass along the body axis (0 = mid-length), m.
        dorsal_m: pass offsets from the body axis toward the back, m, one per pass.
        speed_m_s: gun speed, m/s.
    Returns:
        The trajectory (spray axis into the flank).
    """
    ax, lat, up = work.axes[:, 0], work.axes[:, 1], work.axes[:, 2]
    half_width = float(np.max(np.abs((work.vertices_m - work.center_m) @ lat)))
    off = work.center_m - (half_width + height_m) * lat   # on the camera's side
    pts, on = [], []
    for i, d in enumerate(dorsal_m):
        xs = x_range_m if i % 2 == 0 else x_range_m[::-1]
        pts += [off + xs[0] * ax + d * up, off + xs[1] * ax + d * up]
        on += [True, False]
    return polyline(pts, speed_m_s, on[:-1], lat)


def trajectory(step: Step, work: Workpiece) -> Trajectory:
    """The commanded trajectory of a protocol step on its workpiece."""
    h = step.height_cm / 100.0
    if step.group in ("A", "C"):
        return fixed_point(work, h, DWELL_S[int(step.height_cm)])
    if step.group == "B":
        return crossed_lines(work, h) if step.below else gradient_line(work, h)
    return lure_raster(work, height_m=h)


@dataclass(frozen=True)
class LureCase:
    """The lure bait of the optimization case (Figs. 14-18).

    Attributes:
        workpiece: the triangle mesh (``vertices_m``, ``triangles``, ``vertex_normals``).
        points_m: (V, 3) the whole surface as a point set, m, camera frame.
        normals: (V, 3) unit outward normals of ``points_m``.
        trajectory: the raster the booth sprays (:func:`lure_raster`).
        coat: base coat name; paint: sprayed paint name.
        gun: the nominal gun for the raster's height (``spcp.physics.guns.BetaGun``).
    """

    workpiece: Workpiece
    points_m: np.ndarray
    normals: np.ndarray
    trajectory: Trajectory
    coat: str
    paint: str
    gun: BetaGun


def lure_workpiece(**raster) -> LureCase:
    """The lure workpiece, its point set with normals and the raster the booth sprays on it.

    Args:
        **raster: overrides of :func:`lure_raster`'s keywords (``height_m``, ``x_range_m``,
            ``dorsal_m``, ``speed_m_s``) for other rasters on the same part.
    """
    work = lure()
    traj = lure_raster(work, **raster)
    return LureCase(work, work.points_m, work.normals, traj, LURE_COAT, LURE_PAINT,
                    nominal_gun(raster.get("height_m", LURE_HEIGHT_M)))
