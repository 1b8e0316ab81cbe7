"""``spcp simulate`` against a plain dense NumPy loop, both as whole processes.

Writes one synthetic capture (tests/capture_factory.py: a 0.24 m plate of ``--points`` points per
cloud, 0.35 m from the camera; its trajectory.csv then replaced by a 2 m raster, eight 0.24 m
passes 30 mm apart with the gun off on the turns, as bench_deposition.py's case 1), then times,
side by side and interleaved in this run (min and median of ``--repeat`` and ``--dense-repeat``
runs; the load average is printed, as the machine may be shared):

1. ``spcp simulate CAPTURE --out t.npy`` (the installed command: start-up, imports, loading the
   capture, normals, culled thickness, writing the file);
2. ``python bench_simulate.py --dense CAPTURE OUT``: the same loading and normals, then the
   dense formula (``deposition_rate_um_s``) over every (sample, point) pair in cache-sized tiles.

It also times ``spcp --help``. Run: ``.venv/bin/python benchmarks/bench_simulate.py``.
"""
from __future__ import annotations

import argparse
import os
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]


def dense(capture_dir: str, out: str, tile: int = 1 << 15) -> None:
    """The plain reference as a process of its own: load, normals, dense Eq. 5-6, save."""
    import numpy as np

    from spcp.ingest.capture import load_capture
    from spcp.ingest.normals import estimate_normals
    from spcp.physics.deposition import deposition_rate_um_s
    from spcp.physics.trajectory import discretize

    cap = load_capture(capture_dir)
    pts = cap.post.points_m
    nrm = estimate_normals(pts)
    s = discretize(cap.trajectory, 1e-3)
    t = np.zeros(len(pts))
    ks, ps = 8, tile // 8
    for k0 in range(0, len(s.dt_s), ks):
        sl = slice(k0, k0 + ks)
        for p0 in range(0, len(pts), ps):
            rate = deposition_rate_um_s(cap.meta.gun, pts[p0:p0 + ps], nrm[p0:p0 + ps],
                                        s.position_m[sl], s.direction[sl])
            t[p0:p0 + ps] += s.dt_s[sl] @ rate
    np.save(out, t)


def raster_csv(path: Path) -> None:
    """Eight 0.24 m passes along x, 30 mm apart, 0.20 m off the plate, 0.2 m/s."""
    import numpy as np

    from spcp.physics.trajectory import Trajectory

    rows, t = [], 0.0
    for i, y in enumerate(np.linspace(-0.105, 0.105, 8)):
        xs = (-0.12, 0.12) if i % 2 == 0 else (0.12, -0.12)
        rows += [(t, xs[0], y), (t + 1.2, xs[1], y)]
        t += 1.2 + 0.5
    t_s, x, y = np.array(rows).T
    pos = np.c_[x, y, np.full_like(x, 0.15)]
    Trajectory.from_axis(t_s, pos, np.tile([0.0, 0.0, 1.0], (len(t_s), 1)),
                         np.tile([1, 0], 8)).to_csv(path)


def timed(cmd: list[str], repeat: int) -> list[float]:
    """Wall times of ``repeat`` runs of ``cmd``, s."""
    times = []
    for _ in range(repeat):
        t0 = time.perf_counter()
        subprocess.run(cmd, check=True, stdout=subprocess.DEVNULL)
        times.append(time.perf_counter() - t0)
    return times


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--points", type=int, default=189_225)
    ap.add_argument("--repeat", type=int, default=3, help="runs of spcp simulate (default 3)")
    ap.add_argument("--dense-repeat", type=int, default=1,
                    help="runs of the dense loop (default 1; 10-21 s each on a quiet "
                         "machine, by CPU)")
    ap.add_argument("--dense", nargs=2, metavar=("CAPTURE", "OUT"), help=argparse.SUPPRESS)
    args = ap.parse_args()
    if args.dense:
        dense(*args.dense)
        return
    import numpy as np

    sys.path.insert(0, str(ROOT / "tests"))
    from capture_factory import make_capture

    spcp = str(Path(sys.executable).with_name("spcp"))
    with tempfile.TemporaryDirectory() as tmp:
        cap = make_capture(Path(tmp) / "plate", n_points=args.points)
        (cap / "trajectory.csv").unlink()     # a throwaway capture of this run only
        raster_csv(cap / "trajectory.csv")
        t_help = min(timed([spcp, "--help"], 5))
        load_before = os.getloadavg()[0]
        t_cli, t_dense = [], []
        # interleaved, so that a change of load on a shared machine touches both
        for i in range(max(args.repeat, args.dense_repeat)):
            if i < args.repeat:
                t_cli += timed([spcp, "simulate", str(cap), "--out", f"{tmp}/culled.npy"], 1)
            if i < args.dense_repeat:
                t_dense += timed([sys.executable, __file__, "--dense", str(cap),
                                  f"{tmp}/dense.npy"], 1)
        a, b = np.load(f"{tmp}/culled.npy"), np.load(f"{tmp}/dense.npy")
    med = statistics.median
    print(f"capture: {args.points} points per cloud; load average {load_before:.2f} before, "
          f"{os.getloadavg()[0]:.2f} after ({os.cpu_count()} CPUs)")
    print(f"  spcp --help                  {t_help:7.3f} s (best of 5)")
    print(f"  spcp simulate (process)      {min(t_cli):7.3f} s min, {med(t_cli):7.3f} s median "
          f"of {len(t_cli)}")
    print(f"  dense NumPy loop (process)   {min(t_dense):7.3f} s min, {med(t_dense):7.3f} s median "
          f"of {len(t_dense)}")
    print(f"  ratio {min(t_dense) / min(t_cli):.1f}x (min/min), "
          f"{med(t_dense) / med(t_cli):.1f}x (median/median)   max |diff| "
          f"{np.abs(a - b).max():.2e} um (max {b.max():.2f} um)")


if __name__ == "__main__":
    main()
