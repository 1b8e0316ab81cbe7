"""Rescale the gun from a test painting: the measured colors of a sprayed trajectory.

A model learns color against the thickness its dataset's gun simulates. When the
trajectories being optimized deposit differently from the dataset's sprayings (the paper's
dwell spots and slow lines against a fast raster: a nominal cone more peaked than the real
one puts a different share of the paint where the film is counted), the optimizer's
predicted color is off by a nearly constant film factor. One test painting measures it: the
film scale ``s`` whose predicted colors (thickness ``s * simulated``) best match the captured
colors of the painted trajectory, a grid search in ``s`` (log-spaced), one scale per paint
pass (coordinate sweeps). Each pass's gun rate times its ``s`` is then the gun for that pass
in the next optimization. Reads a capture (measured colors), never the
booth's truth.

Color does not say how thick a film is where it has hidden the base, nor, from the dataset's
sprayings alone, the gun's absolute flow. A film-thickness spec needs it: a test painting's
dry film gauge readings (``dft.csv``, :mod:`spcp.ingest.dft`) give it: :func:`fit_dft_gun`
fits the gun (rate, footprint size, profile exponent) whose film matches them, the planner's
``film_gun`` for the specs; :func:`fit_flow_scale` is the simpler rate-only ratio. The color
model keeps its own thickness unit, the one its dataset was simulated in.
"""
from __future__ import annotations

from dataclasses import replace
from typing import Any

import numpy as np

from spcp._plumbing.errors import InputError
from spcp.models.protocol import ColorModel
from spcp.ingest.dft import GaugeReadings
from spcp.physics.deposition import thickness_um as simulate_film_um
from spcp.physics.guns import Gun
from spcp.physics.trajectory import Trajectory, discretize
from spcp.planning.objective import rms_color_error
from spcp.planning.prediction import predict_colors

#: searched film scales (log-spaced)
SCALES = np.geomspace(0.2, 10.0, 61)


def fit_film_scale(model: ColorModel, base_rgb: np.ndarray, thickness_um: np.ndarray,
                   paints: list[str], painted_rgb: np.ndarray, scales: np.ndarray = SCALES,
                   sweeps: int = 2) -> tuple[np.ndarray, dict[str, Any]]:
    """The per-pass film scales that make the model's prediction match a measured painting.

    Args:
        model: fitted color model.
        base_rgb: (N, 3) the bare workpiece's colors at the points.
        thickness_um: (L, N) simulated film of each pass at the points, um.
        paints: the L passes' paints, in order.
        painted_rgb: (N, 3) measured colors after the painting.
        scales: candidate scales of each pass.
        sweeps: coordinate sweeps over the passes (one pass: one grid search).

    Returns:
        ((L,) scales, {"rms_before": f1 at scale 1, "rms_after": at the fitted scales,
        "points"}); only points that some pass reaches count.
    """
    t = np.atleast_2d(np.asarray(thickness_um, dtype=np.float64))
    if t.shape[0] != len(paints):
        raise InputError("paints", f"{len(paints)} paints for {t.shape[0]} passes")
    wet = t.sum(axis=0) > 0
    if not wet.any():
        raise InputError("trajectory", "the test painting reaches none of the points")
    base = np.asarray(base_rgb, dtype=np.float64)[wet]
    want = np.asarray(painted_rgb, dtype=np.float64)[wet]

    def err(sc: np.ndarray) -> float:
        c = base
        for j, p in enumerate(paints):
            c = predict_colors(model, c, sc[j] * t[j, wet], p)
        return float(rms_color_error(c, want))

    cur = np.ones(len(paints))
    before = err(cur)
    for _ in range(1 if len(paints) == 1 else int(sweeps)):
        for j in range(len(paints)):
            if not (t[j, wet] > 0).any():
                continue
            trial = [err(np.where(np.arange(len(paints)) == j, s, cur)) for s in scales]
            cur[j] = float(np.asarray(scales)[int(np.argmin(trial))])
    return cur, {"rms_before": before, "rms_after": err(cur), "points": int(wet.sum())}


def scaled_gun(gun: Gun, scale: float) -> Gun:
    """The gun with its rate times ``scale``."""
    if not scale > 0:
        raise InputError("scale", f"must be > 0, got {scale}")
    return replace(gun, rate_um_s=float(gun.rate_um_s) * float(scale))


#: readings whose simulated film is below this (um) do not count in :func:`fit_flow_scale`
#: (the spray's edge, where a millimetre of aim moves the film by its whole value)
MIN_SIMULATED_UM = 2.0


def fit_flow_scale(readings: GaugeReadings, normals: np.ndarray, trajectories: list[Trajectory],
                   gun: Gun, *, step_m: float = 1e-3) -> tuple[float, dict[str, Any]]:
    """The dry film per um of simulated film that makes the gun's film match gauge readings
    (the gun's rate times it would simulate the dry film).

    The film the gun simulates for the test painting's trajectories (all passes, Eq. 3-6)
    at the probed points, against the readings there: the scale is the median of their
    ratios over the readings whose simulated film is at least :data:`MIN_SIMULATED_UM`
    (a median: a reading on the spray's edge or a bad probe does not move it).

    Args:
        readings: the gauge readings (:class:`spcp.ingest.dft.GaugeReadings`).
        normals: (n, 3) the part's unit normals at the probed points.
        trajectories: the test painting's passes.
        gun: the gun the planner simulates with.

    Returns:
        (scale, {"readings", "used", "ratio_p10", "ratio_p90", "rms_rel_before",
        "rms_rel_after"}): the relative RMS misfit of the simulated film before and after.

    Raises:
        InputError: fewer than 5 readings where the simulation puts film.
    """
    pts = np.asarray(readings.points_m, dtype=np.float64)
    sim = np.zeros(len(pts))
    for tr in trajectories:
        sim += simulate_film_um(gun, pts, np.asarray(normals, dtype=np.float64),
                                discretize(tr, step_m))
    use = sim >= MIN_SIMULATED_UM
    if use.sum() < 5:
        raise InputError("readings", f"only {int(use.sum())} of {len(pts)} readings lie where "
                                     f"the test painting's simulated film reaches "
                                     f"{MIN_SIMULATED_UM:g} um")
    ratio = readings.dft_um[use] / sim[use]
    scale = float(np.median(ratio))

    def misfit(sc: float) -> float:
        return float(np.sqrt(np.mean(((sc * sim[use] - readings.dft_um[use])
                                      / np.maximum(readings.dft_um[use], 1.0)) ** 2)))

    q10, q90 = np.percentile(ratio, [10, 90])
    return scale, {"readings": int(len(pts)), "used": int(use.sum()),
                   "ratio_p10": float(q10), "ratio_p90": float(q90),
                   "rms_rel_before": misfit(1.0), "rms_rel_after": misfit(scale)}


def fit_dft_gun(readings: GaugeReadings, normals: np.ndarray, trajectories: list[Trajectory],
                gun: Gun, *, step_m: float = 1e-3) -> tuple[Gun, dict[str, Any]]:
    """The gun whose simulated film best matches gauge readings of a test painting: its rate,
    footprint size (both radii, or the Gaussian's sigma, by one factor) and profile exponent
    (beta) fitted by least squares to the readings, each weighted by a gauge's error
    (2 % + 1 um); its shape's roll and height kept.

    Color fixes a spray's footprint but not its absolute film, nor, where the film hides the
    base, how it falls off inside it; the readings tell both. The planner's film-thickness
    constraints use this gun (``PlanOptions.film_gun``), its colors the model's own.

    Args:
        readings: the gauge readings (:class:`spcp.ingest.dft.GaugeReadings`), at least 8.
        normals: (n, 3) the part's unit normals at the probed points.
        trajectories: the test painting's passes.
        gun: the gun to start from (the model's).

    Returns:
        (the fitted gun, {"readings", "rms_rel_before", "rms_rel_after", "rate_factor",
        "size_factor", "beta"}).
    """
    from scipy.optimize import least_squares

    pts = np.asarray(readings.points_m, dtype=np.float64)
    nrm = np.asarray(normals, dtype=np.float64)
    dft = np.asarray(readings.dft_um, dtype=np.float64)
    if len(pts) < 8:
        raise InputError("readings", f"need at least 8 gauge readings, got {len(pts)}")
    samples = [discretize(tr, step_m) for tr in trajectories]
    size_fields = [f for f in ("radius_m", "radius_minor_m", "sigma_m") if hasattr(gun, f)]
    has_beta = hasattr(gun, "beta")
    beta0 = float(getattr(gun, "beta", 2.0))

    def make(theta: np.ndarray) -> Gun:
        kw: dict[str, float] = {"rate_um_s": float(gun.rate_um_s) * float(np.exp(theta[0]))}
        for f in size_fields:
            kw[f] = float(getattr(gun, f)) * float(np.exp(theta[1]))
        if has_beta:
            kw["beta"] = 1.0 + (beta0 - 1.0 + 1e-3) * float(np.exp(theta[2]))
        return replace(gun, **kw)  # type: ignore[arg-type]

    def film(g: Gun) -> np.ndarray:
        return np.asarray(sum(simulate_film_um(g, pts, nrm, s) for s in samples))

    sigma = 0.02 * dft + 1.0

    def residual(theta: np.ndarray) -> np.ndarray:
        return np.asarray((film(make(theta)) - dft) / sigma)

    n_par = 3 if has_beta else 2
    lo = np.array([np.log(0.05), np.log(0.5), np.log(0.2)][:n_par])
    hi = np.array([np.log(20.0), np.log(2.0), np.log(5.0)][:n_par])
    theta0 = np.zeros(n_par)
    # start at the median film ratio, which least squares then refines with the shape
    s0 = film(gun)
    ok = s0 > MIN_SIMULATED_UM
    if ok.sum() >= 3:
        theta0[0] = float(np.clip(np.log(np.median(dft[ok] / s0[ok])), lo[0], hi[0]))
    fit = least_squares(residual, theta0, bounds=(lo, hi), x_scale=1.0, max_nfev=200)
    fitted = make(fit.x)

    def rms_rel(g: Gun) -> float:
        return float(np.sqrt(np.mean(((film(g) - dft) / np.maximum(dft, 1.0)) ** 2)))

    return fitted, {"readings": int(len(pts)), "rms_rel_before": rms_rel(gun),
                    "rms_rel_after": rms_rel(fitted), "rate_factor": float(np.exp(fit.x[0])),
                    "size_factor": float(np.exp(fit.x[1])),
                    "beta": float(getattr(fitted, "beta", float("nan")))}
