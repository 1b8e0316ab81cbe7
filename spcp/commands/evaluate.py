"""``spcp evaluate MODEL_DIR DATASET [--split test] [--json]``: a model's test metrics.

Prints RMSE (Eq. 24), MRE (Eq. 25, %) and the mean CIEDE2000 color difference of the model's
predictions on one split of the dataset (``--json``: one object with keys rmse, mre, de2000, n).
"""
from __future__ import annotations

import argparse
import json


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("model", metavar="MODEL_DIR", help="model folder (spcp train)")
    parser.add_argument("dataset", metavar="DATASET", help="dataset Parquet (spcp ingest)")
    parser.add_argument("--split", choices=("train", "val", "test", "all"), default="test",
                        help="rows to evaluate on (default test)")
    parser.add_argument("--json", action="store_true", help="print one JSON object")


def run(args: argparse.Namespace) -> int:
    from spcp.ingest.dataset import read_dataset
    from spcp.models.evaluation import evaluate_model
    from spcp.models.registry import load_model

    model = load_model(args.model)
    df, _, _ = read_dataset(args.dataset)
    m = evaluate_model(model, df, args.split, source=args.dataset)
    if args.json:
        print(json.dumps({k: m[k] for k in ("rmse", "mre", "de2000", "n")}))
    else:
        print(f"{model.name} on {args.split} ({m['n']} points): RMSE {m['rmse']:.4f}, "
              f"MRE {m['mre']:.2f} %, Delta E 2000 {m['de2000']:.2f}")
    return 0
