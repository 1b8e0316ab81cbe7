"""``spcp reproduce --out DIR [--quick] [--force] [--seed N]``: every table and figure."""
from __future__ import annotations

import argparse
import sys
import time


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--out", required=True, metavar="DIR",
                        help="output folder (new, empty, or an earlier reproduce run to resume)")
    parser.add_argument("--quick", action="store_true",
                        help="the same outputs at reduced size (fewer points, epochs, generations)")
    parser.add_argument("--force", action="store_true",
                        help="rerun every stage even where an earlier run finished it")
    parser.add_argument("--seed", type=int, default=0, help="seed of every random step (default 0)")


def run(args: argparse.Namespace) -> int:
    from spcp._plumbing.validate import outside_captures
    from spcp.experiments.reproduce import reproduce

    from spcp._plumbing.validate import seed_value

    seed_value(args.seed, "--seed")
    outside_captures(args.out)
    t0 = time.perf_counter()
    reports = reproduce(args.out, quick=args.quick, force=args.force, seed=args.seed,
                        log=lambda line: print(line, file=sys.stderr, flush=True))
    ran = sum(r.status == "ran" for r in reports)
    print(f"spcp reproduce: {ran} of {len(reports)} stages ran, "
          f"{time.perf_counter() - t0:.1f} s; open {args.out}/index.html or {args.out}/README.md")
    return 0
