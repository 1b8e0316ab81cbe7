"""A small SPCP-ANN trained on the virtual booth, shipped with the package for fast mode.

In fast mode (``SPCP_FAST=1``, as the tests run the notebooks) a notebook trains its networks
on a few hundred points for two epochs, which leaves them untrained: the figures would show
broken science. The notebooks then show this model's predictions beside their own smoke run,
so that what they draw is qualitatively right.

The model is an ordinary model folder (``model.json`` + ``weights.safetensors``; no pickle),
trained on booth captures of groups A and B and the lure (:data:`CAPTURES`, :data:`POINTS`
points each, coverage calibrated as the group datasets of ``spcp reproduce`` are), with the
same seed every time (:data:`SEED`, another than the notebooks'). Regenerate it after a change to the booth, the models or their file
format with one command (a few minutes on two cores)::

    python -m spcp.reference            # rewrites spcp/reference_model/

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

#: the shipped model folder
FOLDER = Path(__file__).resolve().parent / "reference_model"
#: booth captures it is trained on (None: the whole protocol): all of Table 1, two of
#: Table 2's gradient experiments and the lure, so every paint the notebooks spray, over
#: every base they use
CAPTURES: dict[str, tuple[str, ...] | None] = {"A": None, "B": ("2-1", "2-4"), "lure": None}
#: points per capture
POINTS = {"A": 4000, "B": 4000, "lure": 8000}
EPOCHS = 40
#: the booth's seed: not the notebooks' and ``spcp reproduce``'s 0, so the sprays (flow and pose
#: errors) and sensor noise the notebooks show in fast mode are ones this model never saw
SEED = 1


def reference_model():
    """The shipped reference SPCP-ANN (:func:`spcp.models.load_model` of :data:`FOLDER`)."""
    from spcp.models import load_model

    return load_model(FOLDER)


def build(out: str | Path, *, seed: int = SEED, epochs: int = EPOCHS,
          points: dict[str, int] | None = None,
          log: Callable[[str], None] | None = None) -> dict:
    """Write the booth captures to a temporary folder, build the calibrated dataset, train
    SPCP-ANN and save it to ``out`` (replaced).

    Returns:
        ``{"rows", "epochs", "test_rmse", "lr_test_rmse", "seconds"}``: the model's test RMSE
        (Eq. 24) on its dataset's test split beside the linear regression baseline's.
    """
    from spcp.booth import write_group
    from spcp.capture import load_capture
    from spcp.dataset import build_dataset
    from spcp.evaluation import evaluate_model
    from spcp.palette import load_palette
    from spcp.train import train_model

    say = log or (lambda line: None)
    points = points or POINTS
    t0 = time.perf_counter()
    palette = load_palette()
    with tempfile.TemporaryDirectory(prefix="spcp-reference-") as tmp:
        folders = []
        for group, ids in CAPTURES.items():
            say(f"booth {group}: {', '.join(ids) if ids else 'all'}")
            folders += write_group(group, Path(tmp) / group, seed=seed, points=points[group],
                                   only=list(ids) if ids else None)
        captures = [load_capture(f, palette) for f in folders]
        df, norm = build_dataset(captures, seed=seed, calibrate=True, palette=palette)
    say(f"dataset: {len(df)} rows from {len(captures)} captures; training SPCP-ANN")
    model, history = train_model("spcp-ann", df, norm, palette, epochs=epochs, seed=seed)
    lr, _ = train_model("lr", df, norm, palette, seed=seed)
    out = Path(out)
    staging = out.with_name(out.name + ".new")
    shutil.rmtree(staging, ignore_errors=True)
    model.save(staging)
    shutil.rmtree(out, ignore_errors=True)
    staging.rename(out)
    return {"rows": int(len(df)), "epochs": len(history["val_rmse"]),
            "test_rmse": evaluate_model(model, df, "test")["rmse"],
            "lr_test_rmse": evaluate_model(lr, df, "test")["rmse"],
            "seconds": time.perf_counter() - t0}


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="python -m spcp.reference",
                                 description="regenerate the shipped reference SPCP-ANN")
    ap.add_argument("--out", default=str(FOLDER), help=f"model folder (default {FOLDER})")
    ap.add_argument("--epochs", type=int, default=EPOCHS, help=f"epochs (default {EPOCHS})")
    args = ap.parse_args(argv)
    info = build(args.out, epochs=args.epochs, log=lambda s: print(s, file=sys.stderr))
    print(f"wrote {args.out}: {info['rows']} rows, {info['epochs']} epochs, test RMSE "
          f"{info['test_rmse']:.4f} (linear regression {info['lr_test_rmse']:.4f}), "
          f"{info['seconds']:.0f} s")
    return 0


if __name__ == "__main__":
    sys.exit(main())
