"""``spcp train DATASET [--model KIND] --out MODEL_DIR``: fit one color model on a dataset
(default kind: :data:`spcp.models.protocol.PRODUCT_KIND`).

Trains on the dataset's ``train`` split, keeps the epoch with the lowest validation RMSE
(Eq. 24) and writes the model folder (``model.json`` + ``weights.safetensors``; no pickle) with ``gun.json``, the gun the
dataset simulated each capture with (:mod:`spcp.models.gun`).
Ctrl-C during network training stops it and saves the best epoch so far (exit code 130).
"""
from __future__ import annotations

import argparse

from spcp.models.protocol import MODEL_KINDS, PRODUCT_KIND

#: the model kinds, from the torch-free spcp.ingest.schema so that building the parser stays cheap
KINDS = MODEL_KINDS


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("dataset", metavar="DATASET", help="dataset Parquet (spcp ingest)")
    parser.add_argument("--model", default=PRODUCT_KIND, choices=KINDS,
                        help=f"model kind (default {PRODUCT_KIND}: a Kubelka-Munk layer over the "
                             f"base, which predicts new captures and new base colors best; "
                             f"spcp-ann: the paper's network)")
    parser.add_argument("--out", required=True, metavar="MODEL_DIR",
                        help="model folder to write (new, or an earlier model folder)")
    parser.add_argument("--epochs", type=int, default=None,
                        help="network epochs (default: the model's own; ignored by lr, "
                             "adaboost, rf, svr)")
    parser.add_argument("--seed", type=int, default=0, help="seed (default 0)")
    parser.add_argument("--thickness-input", default=None, metavar="minmax|log[:S]",
                        help="how a network (spcp-ann, mlp, mlp-pso) sees the film: minmax, "
                             "Eq. 11 (the default, the paper's), or log[:S], ln(1 + t/S) / "
                             "ln(1 + t_max/S) at the scale S um (default 1), which spreads the "
                             "thin films")


def thickness_input(text: str | None, kind: str) -> dict:
    """The network hyperparameters of ``--thickness-input`` (InputError naming the flag)."""
    from spcp._plumbing.errors import InputError
    from spcp.models.networks import INPUT_KINDS, parse_thickness_input

    if text is None:
        return {}
    if kind not in INPUT_KINDS:
        raise InputError("--thickness-input", f"only for the networks "
                                              f"({', '.join(INPUT_KINDS)}), not {kind}")
    try:
        return parse_thickness_input(text)
    except ValueError as e:
        raise InputError("--thickness-input", str(e)) from None


#: the library's parameter names and the flags they come from (errors name the flag)
FLAGS = {"kind": "--model"}


def run(args: argparse.Namespace) -> int:
    from spcp._plumbing.errors import InputError
    from spcp._plumbing.validate import output_folder, seed_value
    from spcp.ingest.dataset import read_dataset
    from spcp.models.base import META, MODEL_FILES
    from spcp.models.gun import GUN_FILE, write_model_gun
    from spcp.models.train import train_model

    if args.epochs is not None and not 1 <= args.epochs <= 100_000:
        raise InputError("--epochs", f"must be in [1, 100000], got {args.epochs}")
    seed_value(args.seed, "--seed")
    hp = thickness_input(args.thickness_input, args.model)
    output_folder(args.out, "train", recognise=(META,), legacy=MODEL_FILES)
    df, norm, palette = read_dataset(args.dataset)
    try:
        model, h = train_model(args.model, df, norm, palette, epochs=args.epochs,
                               seed=args.seed, **hp)
    except InputError as e:
        if e.path is None:  # the dataset's rows: name the dataset
            raise InputError(args.dataset, e.problem) from None
        raise
    docs = []
    # gun.json goes in before the folder is swapped in: a model folder is complete or not
    # there at all
    model.save(args.out, also=lambda d: docs.append(write_model_gun(d, df.attrs.get("spcp"))),
               required=(GUN_FILE,))
    gun_doc = docs[0]
    line = (f"wrote {args.out}: {args.model}, {model.n_parameters()} parameters, "
            f"{h['n_train']} training rows, validation RMSE {h['best_val_rmse']:.4f}")
    if h.get("epochs_run", 1) > 1 or args.model in ("spcp-ann", "mlp", "mlp-pso", "km"):
        line += f" (best epoch {h['best_epoch']} of {h['epochs_run']})"
    print(line)
    if gun_doc["gun"] is None:
        n_guns = len(gun_doc["captures"])
        print("note: " + (f"the {n_guns} captures used different guns" if n_guns else
                          "the dataset records no gun")
              + "; spcp optimize / predict with this model need --gun")
    if h.get("note"):
        print(f"note: {h['note']}")
    if h.get("interrupted"):
        print(f"spcp train: interrupted; saved the best epoch so far ({h['best_epoch']})",
              file=__import__("sys").stderr)
        return 130
    return 0
