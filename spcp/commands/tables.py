"""``spcp tables --group {A,B} --out DIR``: the model comparison (Tables 3, 4, 6, Fig. 13).

Writes the group's booth captures and dataset (or uses ``--dataset``), trains all seven models
on ``--seeds`` seeds (split and training), evaluates them on the test split beside the noise
floor, and writes the tables (CSV and
Markdown, with the paper's numbers in their own columns) and Fig. 13 under DIR.
"""
from __future__ import annotations

import argparse


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--group", required=True, choices=("A", "B"),
                        help="booth group (Table 1: A, Table 2: B)")
    parser.add_argument("--out", required=True, metavar="DIR", help="output folder")
    parser.add_argument("--dataset", metavar="PATH", default=None,
                        help="use this dataset instead of generating booth captures")
    parser.add_argument("--quick", action="store_true", help="smoke-test sizes")
    parser.add_argument("--seed", type=int, default=0, help="seed (default 0)")
    parser.add_argument("--epochs", type=int, default=None, help="network epochs")
    parser.add_argument("--seeds", type=int, default=None, metavar="N",
                        help="runs per model, seeds SEED .. SEED+N-1 for the split and the "
                             "training; the tables show mean, std and range (default 3)")


#: the library's parameter names and the flags they come from (errors name the flag)
FLAGS = {"n_seeds": "--seeds"}


def run(args: argparse.Namespace) -> int:
    from spcp._plumbing.validate import outside_captures
    from spcp.experiments.comparison import N_SEEDS, run_comparison
    from spcp.figures.tables import table4, table6, to_markdown

    from spcp._plumbing.errors import InputError
    from spcp._plumbing.validate import seed_value

    seed_value(args.seed, "--seed")
    if args.seeds is not None and not 1 <= args.seeds <= 100:
        raise InputError("--seeds", f"need 1 to 100 runs per model, got {args.seeds}")
    if args.epochs is not None and not 1 <= args.epochs <= 100_000:
        raise InputError("--epochs", f"must be in [1, 100000], got {args.epochs}")
    outside_captures(args.out)
    res = run_comparison(args.group, args.out, dataset_path=args.dataset, quick=args.quick,
                         seed=args.seed, epochs=args.epochs,
                         n_seeds=N_SEEDS if args.seeds is None else args.seeds)
    print(to_markdown(table4({args.group: res})))
    print(to_markdown(table6({args.group: res})))
    print(f"order of the mean test RMSE: {', '.join(res['ranking'])}")
    print(res["ranking_sentence"])
    print(f"wrote {len(res['files'])} files under {args.out}")
    return 0
