"""A small model of the product's kind (:data:`spcp.models.protocol.PRODUCT_KIND`, the
Kubelka-Munk layer ``km``) trained on the virtual booth, shipped with the package for fast mode.

In fast mode (``SPCP_FAST=1``, as the tests run the notebooks) a notebook trains its networks
on a few hundred points for two epochs, which leaves them untrained: the figures would show
broken science. The notebooks then show this model's predictions beside their own smoke run,
so that what they draw is qualitatively right.

The model is an ordinary model folder (``model.json`` + ``weights.safetensors``; no pickle;
``gun.json``, the guns its calibrated dataset simulated each capture with, :mod:`spcp.models.gun`),
trained on booth captures of groups A and B and the lure (:data:`CAPTURES`, :data:`POINTS`
points each, spray-profile calibrated as `spcp ingest` does by default), with the
same seed every time (:data:`SEED`, another than the notebooks'). Regenerate it after a change
to the booth, the models or their file format with one command (a few minutes on two cores)::

    python -m spcp.experiments.reference            # rewrites spcp/experiments/reference_model/

``tests/test_reference.py`` checks that the shipped folder loads and beats the linear
baseline on a fresh booth capture.
"""
from __future__ import annotations

import argparse
import shutil
import sys
import tempfile
import time
from pathlib import Path
from typing import Callable

from spcp.experiments.booth_model import booth_captures, build_booth_model
from spcp.ingest.capture import load_capture
from spcp.ingest.dataset import build_dataset
from spcp.ingest.record import DatasetRecord
from spcp.models.evaluation import evaluate_model
from spcp.models.gun import write_model_gun
from spcp.models.protocol import PRODUCT_KIND
from spcp.models.registry import load_model
from spcp.models.train import train_model

#: the shipped model folder
FOLDER = Path(__file__).resolve().parent / "reference_model"
#: booth captures it is trained on (None: the whole protocol): all of Table 1, two of
#: Table 2's gradient experiments and the lure, so every paint the notebooks spray, over
#: every base they use
CAPTURES: dict[str, tuple[str, ...] | None] = {"A": None, "B": ("2-1", "2-4"), "lure": None}
#: points per capture
POINTS = {"A": 4000, "B": 4000, "lure": 8000}
#: the shipped kind (the product's) and its epochs (the kind's own default)
KIND = PRODUCT_KIND
EPOCHS = 80
#: the booth's seed: not the notebooks' and ``spcp reproduce``'s 0, so the sprays (flow and pose
#: errors) and sensor noise the notebooks show in fast mode are ones this model never saw
SEED = 1


def reference_model():
    """The shipped reference model (:func:`spcp.models.load_model` of :data:`FOLDER`)."""
    return load_model(FOLDER)


def _captures(where: Path, seed: int, points: dict[str, int] | None,
              say: Callable[[str], None]) -> list[Path]:
    """The booth captures the reference model is trained on, written into ``where``."""
    points = points or POINTS
    for group, ids in CAPTURES.items():
        say(f"booth {group}: {', '.join(ids) if ids else 'all'}")
    return booth_captures(where, CAPTURES, points=points, seed=seed)


def write_gun(out: str | Path = FOLDER, *, seed: int = SEED,
              points: dict[str, int] | None = None,
              log: Callable[[str], None] | None = None) -> dict:
    """Write only ``gun.json`` of a reference model folder (the dataset is rebuilt as
    :func:`build` builds it; no training): ``python -m spcp.experiments.reference --gun-only``.

    Returns:
        The written :mod:`spcp.models.gun` document.
    """
    with tempfile.TemporaryDirectory(prefix="spcp-reference-") as tmp:
        caps = _captures(Path(tmp), seed, points, log or (lambda line: None))
        df, _ = build_dataset([load_capture(c) for c in caps], seed=seed, calibrate="profile")
    return write_model_gun(out, df.attrs.get("spcp"))


def build(out: str | Path, *, seed: int = SEED, epochs: int = EPOCHS,
          points: dict[str, int] | None = None,
          log: Callable[[str], None] | None = None) -> dict:
    """Write the booth captures to a temporary folder, build the calibrated dataset, train
    :data:`KIND` and save it to ``out`` (replaced;
    :func:`spcp.experiments.booth_model.build_booth_model`).

    Returns:
        ``{"rows", "epochs", "test_rmse", "lr_test_rmse", "seconds"}``: the model's test RMSE
        (Eq. 24) on its dataset's test split beside the linear regression baseline's.
    """
    say = log or (lambda line: None)
    t0 = time.perf_counter()
    out = Path(out)
    staging = out.with_name(out.name + ".new")
    shutil.rmtree(staging, ignore_errors=True)
    with tempfile.TemporaryDirectory(prefix="spcp-reference-") as tmp:
        caps = _captures(Path(tmp), seed, points, say)
        say(f"training {KIND}")
        made = build_booth_model(staging, caps, kind=KIND, seed=seed, calibrate="profile",
                                 epochs=epochs)
    df = made.dataset
    say(f"dataset: {len(df)} rows from {len(DatasetRecord.of(df.attrs['spcp']).captures)} "
        f"captures")
    lr, _ = train_model("lr", df, made.normalization, made.model.palette, seed=seed)
    shutil.rmtree(out, ignore_errors=True)
    staging.rename(out)
    return {"rows": int(len(df)), "epochs": len(made.history["val_rmse"]),
            "test_rmse": evaluate_model(made.model, df, "test")["rmse"],
            "lr_test_rmse": evaluate_model(lr, df, "test")["rmse"],
            "seconds": time.perf_counter() - t0}


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="python -m spcp.experiments.reference",
                                 description="regenerate the shipped reference model")
    ap.add_argument("--out", default=str(FOLDER), help=f"model folder (default {FOLDER})")
    ap.add_argument("--epochs", type=int, default=EPOCHS, help=f"epochs (default {EPOCHS})")
    ap.add_argument("--gun-only", action="store_true",
                    help="rewrite only gun.json (the dataset's guns; no training)")
    args = ap.parse_args(argv)
    if args.gun_only:
        doc = write_gun(args.out, log=lambda s: print(s, file=sys.stderr))
        print(f"wrote {Path(args.out) / 'gun.json'}: {len(doc['captures'])} captures, "
              + ("one gun" if doc["gun"] else "different guns (pass --gun)"))
        return 0
    info = build(args.out, epochs=args.epochs, log=lambda s: print(s, file=sys.stderr))
    print(f"wrote {args.out}: {info['rows']} rows, {info['epochs']} epochs, test RMSE "
          f"{info['test_rmse']:.4f} (linear regression {info['lr_test_rmse']:.4f}), "
          f"{info['seconds']:.0f} s")
    return 0


if __name__ == "__main__":
    sys.exit(main())
