"""``spcp evaluate MODEL_DIR DATASET [--split test] [--json]`` and
``spcp evaluate MODEL_DIR --captures DIR [DIR ...] [--json]``: a model's metrics.

With a dataset: RMSE (Eq. 24), MRE (Eq. 25, %) and the mean CIEDE2000 color difference of the
model's predictions on one split (the paper's per-point protocol; ``--json``: one object with
keys rmse, mre, de2000, n). With ``--captures``: the new-part protocols
(:mod:`spcp.experiments.new_parts`): each whole capture predicted as ``spcp predict`` does
(the model's gun, no per-capture fit) and scored on its post points; booth captures against
their clean painted color on the truly painted points, beside the physics floor and its
ratio; pooled over all captures (``--json``: per_capture, n, rmse, floor_rmse, ratio).
"""
from __future__ import annotations

import argparse
import json


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("model", metavar="MODEL_DIR", help="model folder (spcp train)")
    parser.add_argument("dataset", metavar="DATASET", nargs="?", default=None,
                        help="dataset Parquet (spcp ingest): the per-point protocol")
    parser.add_argument("--captures", nargs="+", metavar="DIR", default=None,
                        help="capture folders to predict whole (the new-capture and "
                             "new-base protocols)")
    parser.add_argument("--gun", metavar="JSON", default=None,
                        help="(--captures) gun override, as for spcp predict")
    parser.add_argument("--split", choices=("train", "val", "test", "all"), default="test",
                        help="rows to evaluate on (default test)")
    parser.add_argument("--json", action="store_true", help="print one JSON object")


def run(args: argparse.Namespace) -> int:
    from spcp._plumbing.errors import InputError
    from spcp.models.registry import load_model

    if (args.dataset is None) == (args.captures is None):
        raise InputError("evaluate", "give a DATASET or --captures DIR ... (one of them)")
    model = load_model(args.model)
    if args.captures is not None:
        from spcp.experiments.new_parts import score_captures

        res = score_captures(args.model, args.captures, model=model, gun=args.gun)
        if args.json:
            print(json.dumps(res))
            return 0
        for s in res["per_capture"]:
            print(f"{s['capture']} ({s['paint']} on {s['base']}, {s['n']} points): RMSE "
                  f"{s['rmse']:.4f}" + (f", physics floor {s['floor_rmse']:.4f}, "
                                       f"{s['ratio']:.2f}x" if s["truth"] else
                                       " (no booth truth: against the captured colors)"))
        print(f"{model.name} on {res['captures']} captures ({res['n']} points): RMSE "
              f"{res['rmse']:.4f}" + (f", physics floor {res['floor_rmse']:.4f}, "
                                      f"{res['ratio']:.2f}x the floor"
                                      if res["ratio"] is not None else ""))
        return 0
    from spcp.ingest.dataset import read_dataset
    from spcp.models.evaluation import evaluate_model

    df, _, _ = read_dataset(args.dataset)
    m = evaluate_model(model, df, args.split, source=args.dataset)
    if args.json:
        print(json.dumps({k: m[k] for k in ("rmse", "mre", "de2000", "n")}))
    else:
        print(f"{model.name} on {args.split} ({m['n']} points): RMSE {m['rmse']:.4f}, "
              f"MRE {m['mre']:.2f} %, Delta E 2000 {m['de2000']:.2f}")
    return 0
