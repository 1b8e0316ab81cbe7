"""A model trained on the virtual booth, in one recipe: booth captures -> dataset -> model
folder with its ``gun.json``.

The closed loop (:mod:`spcp.experiments.closed_loop`), the shipped reference model
(:mod:`spcp.experiments.reference`) and the trajectory editor's notebook all make their
models this way; only which captures, how many points and which kind differ.
"""
from __future__ import annotations

import os
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Mapping, Sequence

import pandas as pd

from spcp.booth import protocols
from spcp.booth.generate import write_group
from spcp.ingest.capture import load_capture
from spcp.ingest.dataset import build_dataset
from spcp.ingest.palette import load_palette
from spcp.ingest.schema import Normalization
from spcp.models.base import ColorModel
from spcp.models.gun import write_model_gun
from spcp.models.protocol import PRODUCT_KIND
from spcp.models.train import train_model


@dataclass
class BoothModel:
    """What :func:`build_booth_model` made.

    Attributes:
        folder: the model folder (``model.json``, weights, ``gun.json``).
        model: the fitted model.
        dataset, normalization: the dataset it was trained on (rows, Eq. 11 scaling).
        history: the training history (``spcp.models.base.ColorModel.fit``).
    """

    folder: Path
    model: ColorModel
    dataset: pd.DataFrame
    normalization: Normalization
    history: dict[str, Any]


def booth_captures(booth_folder: str | os.PathLike, groups: Mapping[str, Sequence[str] | None],
                   *, points: int | Mapping[str, int] | None = None, seed: int = 0
                   ) -> list[Path]:
    """The booth capture folders of ``groups`` (group -> capture ids; None: the whole
    protocol) in ``booth_folder/<group>/<id>``, in protocol order; the missing ones are
    written (:func:`spcp.booth.generate.write_group`), the others reused.

    Args:
        points: points per capture, one number or per group (None: the booth's default).
        seed: the booth's seed.
    """
    out: list[Path] = []
    for group, ids in groups.items():
        d = Path(booth_folder) / group
        wanted = list(ids) if ids else [s.id for s in protocols.steps(group)]
        missing = [i for i in wanted if not (d / i / "capture.json").is_file()]
        if missing:
            n = points.get(group) if isinstance(points, Mapping) else points
            write_group(group, d, seed=seed, points=n,
                        only=None if ids is None and len(missing) == len(wanted) else missing)
        out += [d / i for i in wanted]
    return out


def build_booth_model(folder: str | os.PathLike, captures: Sequence[str | os.PathLike], *,
                      kind: str = PRODUCT_KIND, seed: int = 0,
                      calibrate: bool | str = "profile",
                      epochs: int | None = None, **hyperparameters: Any) -> BoothModel:
    """A model of ``kind`` trained on the dataset of ``captures``, saved to ``folder`` with
    the dataset's guns (``gun.json``, :func:`spcp.models.gun.write_model_gun`).

    Args:
        folder: the model folder to write.
        captures: capture folders (e.g. :func:`booth_captures`), in the dataset's row order.
        kind: the model kind (default the product's, :data:`spcp.models.protocol.PRODUCT_KIND`).
        seed: the split's and the training's seed.
        calibrate: the dataset's calibration (``spcp.ingest.dataset.build_dataset``).
        epochs: network epochs (None: the kind's default).
        **hyperparameters: the kind's hyperparameter overrides.
    """
    palette = load_palette()
    df, norm = build_dataset([load_capture(c, palette) for c in captures], seed=seed,
                             calibrate=calibrate, palette=palette)
    model, history = train_model(kind, df, norm, palette, epochs=epochs, seed=seed,
                                 **hyperparameters)
    model.save(folder)
    write_model_gun(folder, df.attrs.get("spcp"))
    return BoothModel(Path(folder), model, df, norm, history)
