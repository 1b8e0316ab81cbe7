"""Culled, batched thickness (spcp.physics.deposition.thickness_um) against plain dense NumPy.

Two cases, each timed side by side in this run:

1. One trajectory: a 2 m raster (1 mm steps, ~2000 samples) over a curved 0.4 x 0.3 m patch of
   200k points, beta gun R = 0.06 m, H = 0.15 m. Reference: the dense formula
   (``deposition_rate_um_s``) over every (sample, point) pair, in cache-sized tiles.
2. A population: P = 100 trajectories of K = 200 samples on 20k points, stacked and evaluated in
   one call, against looping the single-trajectory call (and, with ``--dense-population``,
   against the dense formula too).
3. The elliptic gun (two extra rows per sample in the hot loop) against the round one on
   case 1, same reach (a = R, b = 0.87 R, rolled 25 deg).

Run: ``.venv/bin/python benchmarks/bench_deposition.py [--points 200000] [--repeat 3]``.
"""
from __future__ import annotations

import argparse
import time

import numpy as np

from spcp.physics.deposition import deposition_rate_um_s, thickness_um
from spcp.physics.guns import BetaGun, EllipticBetaGun
from spcp.physics.trajectory import Trajectory, discretize, stack_samples

GUN = BetaGun(rate_um_s=20.0, radius_m=0.06, height_m=0.15)
ELLIPSE = EllipticBetaGun(rate_um_s=20.0, radius_m=0.06, radius_minor_m=0.052, roll_deg=25.0,
                          height_m=0.15)
STANDOFF_M = 0.15


def curved_patch(n: int, rng: np.random.Generator) -> tuple[np.ndarray, np.ndarray]:
    """(n, 3) points on a 0.4 x 0.3 m cylinder patch (radius 0.6 m, axis along y) at z ~ 0.5 m,
    with unit normals toward the camera/gun side (-z)."""
    x, y = rng.uniform(-0.2, 0.2, n), rng.uniform(-0.15, 0.15, n)
    r = 0.6
    z = 0.5 + r - np.sqrt(r * r - x * x)          # bulges away from the gun at the sides
    nrm = np.c_[-x, np.zeros(n), -(r - (z - 0.5))] / r
    return np.c_[x, y, z], nrm


def raster(length_m: float = 2.0) -> Trajectory:
    """Five 0.4 m passes along x, 0.06 m apart, 0.15 m off the patch, gun off on the turns."""
    rows, t = [], 0.0
    speed = 0.2
    for i, y in enumerate(np.linspace(-0.12, 0.12, 5)):
        xs = (-0.2, 0.2) if i % 2 == 0 else (0.2, -0.2)
        for x in xs:
            rows.append((t, x, y))
            t += 0.4 / speed if x == xs[0] else 0.5
    t_s, x, y = np.array(rows).T
    on = np.tile([1, 0], 5)
    pos = np.c_[x, y, np.full_like(x, 0.5 - STANDOFF_M)]
    traj = Trajectory.from_axis(t_s, pos, np.tile([0.0, 0.0, 1.0], (len(t_s), 1)), on)
    assert abs(np.sum(np.linalg.norm(np.diff(pos, axis=0), axis=1)[on[:-1] == 1]) - length_m) < 1e-9
    return traj


def dense_thickness(points, normals, samples, tile=1 << 15) -> np.ndarray:
    """Plain reference: the dense formula over every pair, in cache-sized tiles, (P?, N)."""
    pos = samples.position_m.reshape(-1, 3)
    axis = samples.direction.reshape(-1, 3)
    dt = samples.dt_s.reshape(-1)
    pop = np.repeat(np.arange(samples.dt_s.shape[0] if samples.batched else 1),
                    samples.dt_s.shape[-1])
    out = np.zeros((pop.max() + 1, points.shape[0]))
    ks, ps = 8, tile // 8
    for k0 in range(0, dt.size, ks):
        sl = slice(k0, k0 + ks)
        for p0 in range(0, points.shape[0], ps):
            rate = deposition_rate_um_s(GUN, points[p0:p0 + ps], normals[p0:p0 + ps], pos[sl],
                                        axis[sl])
            for g in np.unique(pop[sl]):              # Eq. 6, per trajectory
                mine = pop[sl] == g
                out[g, p0:p0 + ps] += dt[sl][mine] @ rate[mine]
    return out if samples.batched else out[0]


def best_of(fn, repeat):
    times, result = [], None
    for _ in range(repeat):
        t0 = time.perf_counter()
        result = fn()
        times.append(time.perf_counter() - t0)
    return min(times), result


def population(rng, p=100, k=200):
    """P straight passes of K 1 mm samples, random places and headings, tilted guns."""
    out = []
    for _ in range(p):
        a = rng.uniform([-0.15, -0.1], [0.15, 0.1])
        h = rng.uniform(0, 2 * np.pi)
        b = a + (k * 1e-3) * np.array([np.cos(h), np.sin(h)])
        tilt = rng.normal(0, 0.2, 2)
        traj = Trajectory.from_axis([0.0, 1.0], [[*a, 0.35], [*b, 0.35]],
                                    [[*tilt, 1.0]] * 2, [1, 0])
        out.append(discretize(traj))
    return out


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--points", type=int, default=200_000)
    ap.add_argument("--repeat", type=int, default=3)
    ap.add_argument("--dense-population", action="store_true",
                    help="also time the dense formula on the population (slow)")
    args = ap.parse_args()
    rng = np.random.default_rng(0)

    pts, nrm = curved_patch(args.points, rng)
    s = discretize(raster())
    print(f"case 1: one trajectory, {len(s)} samples x {len(pts)} points")
    t_cull, th = best_of(lambda: thickness_um(GUN, pts, nrm, s), args.repeat)
    t_dense, ref = best_of(lambda: dense_thickness(pts, nrm, s), 1)
    print(f"  culled thickness_um   {t_cull:8.3f} s")
    print(f"  dense NumPy reference {t_dense:8.3f} s")
    print(f"  speed-up {t_dense / t_cull:.1f}x   max |diff| {np.abs(th - ref).max():.2e} um "
          f"(max thickness {ref.max():.2f} um, painted points {np.mean(ref > 0):.0%})")

    pts2, nrm2 = curved_patch(20_000, rng)
    singles = population(rng)
    stacked = stack_samples(singles)
    print(f"case 2: population P={stacked.dt_s.shape[0]}, K={stacked.dt_s.shape[1]}, "
          f"N={len(pts2)}")
    t_batch, thb = best_of(lambda: thickness_um(GUN, pts2, nrm2, stacked), args.repeat)
    t_loop, thl = best_of(lambda: np.stack([thickness_um(GUN, pts2, nrm2, x) for x in singles]),
                          args.repeat)
    print(f"  batched (P, K) call   {t_batch:8.3f} s")
    print(f"  loop of P calls       {t_loop:8.3f} s")
    print(f"  speed-up {t_loop / t_batch:.1f}x   max |diff| {np.abs(thb - thl).max():.2e} um")
    sub = stack_samples(singles[:5])
    ref5 = dense_thickness(pts2, nrm2, sub)
    print(f"  batched vs dense on the first 5: max |diff| "
          f"{np.abs(thb[:5] - ref5).max():.2e} um (max {ref5.max():.2f} um)")
    if args.dense_population:
        t_dp, _ = best_of(lambda: dense_thickness(pts2, nrm2, stacked), 1)
        print(f"  dense NumPy reference {t_dp:8.3f} s   speed-up {t_dp / t_batch:.1f}x")

    print("case 3: elliptic gun on case 1, timed alternately with the round gun")
    t_round, t_ell = [], []
    for _ in range(args.repeat):
        t_round.append(best_of(lambda: thickness_um(GUN, pts, nrm, s), 1)[0])
        t_ell.append(best_of(lambda: thickness_um(ELLIPSE, pts, nrm, s), 1)[0])
    print(f"  round BetaGun         {min(t_round):8.3f} s")
    print(f"  EllipticBetaGun       {min(t_ell):8.3f} s   ratio {min(t_ell) / min(t_round):.2f}")


if __name__ == "__main__":
    main()
