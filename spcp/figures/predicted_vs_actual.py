"""Fig. 12: base, predicted and actual painted surfaces side by side, with an error map.

For each capture (the paper: green base + red paint, red base + blue paint, white base + green
paint, Table 1's 1-9/1-10, 1-19/1-20, 1-17/1-18) one row: the unpainted surface (pre cloud),
the model's predicted painted surface and the actual painted surface (post cloud), all rendered
orthographically from the camera on one pixel grid and one color scale, then the CIEDE2000
difference between prediction and actual per point (one colorbar shared by all rows).

:func:`surface` also gives Fig. 11 and Fig. 15 their per-point inputs: the base color by
nearest pre point (Eq. 10), the simulated thickness (Eq. 5-6) with the gun and path the dataset
used for that capture and the model's prediction (Eq. 11, 14).
"""
from __future__ import annotations

import os
from dataclasses import dataclass

import numpy as np

from spcp._plumbing.errors import InputError
from spcp.figures import render
from spcp.ingest.capture import Capture, load_capture
from spcp.ingest.coverage import nearest_pre_index
from spcp.ingest.dataset import capture_thickness_um, dataset_simulation
from spcp.models.metrics import color_metrics, delta_e2000
from spcp.models.registry import load_model

#: error map color limit when nothing larger is seen: CIEDE2000 of about 2 is just noticeable
MIN_ERROR_SCALE = 5.0


@dataclass(frozen=True)
class Surface:
    """Per post point of a capture: what Fig. 11, 12 and 15 compare.

    Attributes:
        capture: the loaded capture.
        base_rgb: (N', 3) base color from the nearest pre point (Eq. 10), [0, 1].
        thickness_um: (N',) simulated thickness as the dataset simulated it (Eq. 5-6), um.
        predicted_rgb: (N', 3) the model's painted color (base color where thickness is 0).
        true_thickness_um: (N',) the booth's true thickness, or None without ``truth.npz``.
    """

    capture: Capture
    base_rgb: np.ndarray
    thickness_um: np.ndarray
    predicted_rgb: np.ndarray
    true_thickness_um: np.ndarray | None


def load_model_arg(model):
    """A fitted model, or a model folder loaded with ``spcp.models.load_model``."""
    if isinstance(model, (str, os.PathLike)):

        return load_model(model)
    return model


def surface(capture: Capture | str | os.PathLike, model, *, dataset_attrs: dict | None = None
            ) -> Surface:
    """Simulate, pair and predict every post point of a capture.

    Args:
        capture: a loaded capture or its folder.
        model: a fitted model or its folder; ``model.predict_painted`` does Eq. 11 and 14.
        dataset_attrs: ``df.attrs["spcp"]`` of the dataset the model was trained on, for the
            gun and path shift it used per capture (``spcp.ingest.dataset.dataset_simulation``);
            None: capture.json's gun and the capture's trajectory.
    Returns:
        The :class:`Surface`.
    """
    cap = capture if isinstance(capture, Capture) else load_capture(capture)
    model = load_model_arg(model)
    gun, traj = dataset_simulation(cap, dataset_attrs)
    t = capture_thickness_um(cap, gun=gun, trajectory=traj)
    base = cap.pre.colors[nearest_pre_index(cap.pre, cap.post.points_m)]      # Eq. 10
    code = model.palette.code(cap.meta.paint, source=cap.path / "capture.json")
    pred = model.predict_painted(base, t, code)
    return Surface(cap, base, t, pred, true_thickness(cap))


def true_thickness(capture: Capture) -> np.ndarray | None:
    """The booth's noiseless thickness per post point (``truth.npz``), or None."""
    path = capture.path / "truth.npz"
    if not path.is_file():
        return None
    try:
        with np.load(path, allow_pickle=False) as z:
            t = np.asarray(z["thickness_um"], dtype=float)
    except (OSError, KeyError, ValueError):
        raise InputError(path, "not a truth file with 'thickness_um'") from None
    if t.shape != (len(capture.post),):
        raise InputError(path, f"thickness_um has {t.shape[0]} values for "
                               f"{len(capture.post)} post points")
    return t


def load_captures(captures) -> list[Capture]:
    """Loaded captures from captures or folders."""
    return [c if isinstance(c, Capture) else load_capture(c) for c in captures]


def row_metrics(surf: Surface) -> dict:
    """Eq. 24-25 and mean CIEDE2000 of the prediction over the painted points (thickness > 0)."""
    wet = surf.thickness_um > 0
    m = color_metrics(surf.predicted_rgb[wet], surf.capture.post.colors[wet])
    return {"capture": surf.capture.meta.id, "paint": surf.capture.meta.paint,
            "base": surf.capture.meta.base, **m}


def post_splits(capture: Capture, dataset) -> np.ndarray:
    """The split of the dataset row of each post point of a capture.

    Args:
        capture: a loaded capture.
        dataset: the model's training dataset (``spcp.ingest.dataset.read_dataset``'s frame); its
            rows of this capture are matched to post points by their coordinates.
    Returns:
        (N,) str: ``"train"``, ``"val"`` or ``"test"``, or ``""`` where the point is no row
        (unpainted, or a capture the dataset does not hold: held out).
    Raises:
        InputError: a row of this capture that is no post point of it.
    """
    out = np.full(len(capture.post), "", dtype="<U5")
    rows = dataset[dataset["capture"].astype(str) == capture.meta.id]
    if len(rows) == 0:
        return out
    where = {p: i for i, p in enumerate(map(tuple, capture.post.points_m.tolist()))}
    idx = [where.get(p, -1) for p in map(tuple, rows[["x", "y", "z"]].to_numpy(float).tolist())]
    if min(idx) < 0:
        raise InputError(capture.path, f"{idx.count(-1)} dataset rows of capture "
                                       f"'{capture.meta.id}' are not points of its post cloud")
    out[np.asarray(idx)] = rows["split"].astype(str).to_numpy()
    return out


def split_metrics(surf: Surface, splits: np.ndarray | None) -> dict:
    """:func:`row_metrics` over the painted points, and over those that are test rows.

    Returns:
        ``row_metrics`` plus ``"rows"``: ``"test"`` (the capture's test rows, which the model
        never trained on), ``"held-out"`` (the dataset holds no row of the capture) or
        ``"unknown"`` (no dataset given), ``"test"``: the metrics over the test rows (or
        None), and ``"train_share"``: the fraction of painted points that are training rows.
    """
    m = row_metrics(surf)
    if splits is None:
        return {**m, "rows": "unknown", "test": None, "train_share": None}
    wet = surf.thickness_um > 0
    if not (splits != "").any():
        return {**m, "rows": "held-out", "test": None, "train_share": 0.0}
    test = wet & (splits == "test")
    tm = (color_metrics(surf.predicted_rgb[test], surf.capture.post.colors[test])
          if test.any() else None)
    share = float((wet & (splits == "train")).sum() / max(1, int(wet.sum())))
    return {**m, "rows": "test", "test": tm, "train_share": share}


def rows_said(m: dict, what: str = "de2000") -> str:
    """Which points a figure's error number covers, with the number (``split_metrics``)."""
    fmt = "{:.2f}" if what == "de2000" else "{:.4f}"
    if m["rows"] == "held-out":
        return f"{fmt.format(m[what])} (held-out capture, never trained on)"
    if m["rows"] == "test" and m["test"] is not None:
        return (f"{fmt.format(m['test'][what])} on its {m['test']['n']} test rows,\n"
                f"{fmt.format(m[what])} on all painted ({100 * m['train_share']:.0f} % trained on)")
    if m["rows"] == "test":
        return f"{fmt.format(m[what])} on all painted (no test row; " \
               f"{100 * m['train_share']:.0f} % trained on)"
    return f"{fmt.format(m[what])} on all painted (training rows among them)"


def fig12(captures, model, *, dataset_attrs: dict | None = None, dataset=None):
    """Fig. 12: one row per capture, base | predicted | actual | error map.

    The surfaces show every post point. The error numbers say which points they cover: a
    capture's test rows (rows of ``dataset`` split ``"test"``, never trained on) beside all
    its painted points, of which most are training rows; all painted points of a held-out
    capture (one ``dataset`` holds no row of).

    Args:
        captures: loaded captures or folders (the paper shows three).
        model: fitted model or model folder (SPCP-ANN in the paper).
        dataset_attrs: ``df.attrs["spcp"]`` of the training dataset (per-capture gun); by
            default ``dataset``'s.
        dataset: the model's training dataset frame, to tell training from test rows; None:
            the figure says it does not know.
    Returns:
        (figure, info): the Figure and ``{"rows": [split_metrics per capture]}``.
    """
    import matplotlib.pyplot as plt

    caps = load_captures(captures)
    if not caps:
        raise InputError("captures", "no capture given")
    model = load_model_arg(model)
    if dataset_attrs is None and dataset is not None:
        dataset_attrs = dataset.attrs.get("spcp")
    surfs = [surface(c, model, dataset_attrs=dataset_attrs) for c in caps]
    errors = [delta_e2000(s.predicted_rgb, s.capture.post.colors) for s in surfs]
    vmax = max(MIN_ERROR_SCALE, max(float(np.percentile(e, 99)) for e in errors))
    fig, axes = plt.subplots(len(caps), 4, figsize=(17, 4.2 * len(caps)), squeeze=False,
                             constrained_layout=True)
    rows = []
    letters = "abcdefghijklmnopqrstuvwxyz"
    for i, (s, err) in enumerate(zip(surfs, errors)):
        cap = s.capture
        view = render.fit_view(cap.pre.points_m, cap.post.points_m)
        m = split_metrics(s, None if dataset is None else post_splits(cap, dataset))
        rows.append(m)
        k = 3 * i
        render.show(axes[i, 0], view, render.render(view, cap.pre.points_m, cap.pre.colors),
                    title=f"({letters[k % 26]}) {cap.meta.base} base, before spraying")
        render.show(axes[i, 1], view, render.render(view, cap.post.points_m, s.predicted_rgb),
                    title=f"({letters[(k + 1) % 26]}) predicted: {cap.meta.paint} paint")
        render.show(axes[i, 2], view, render.render(view, cap.post.points_m, cap.post.colors),
                    title=f"({letters[(k + 2) % 26]}) actual: {cap.meta.paint} paint")
        im = render.show(axes[i, 3], view, render.render(view, cap.post.points_m, err),
                         title=f"CIEDE2000 error, mean {rows_said(m)}", cmap="magma",
                         vmin=0.0, vmax=vmax)
        fig.colorbar(im, ax=axes[i, 3], label="Delta E 2000 (CIEDE2000 units)", shrink=0.85)
    kinds = {r["rows"] for r in rows}
    shown = ("held-out captures: no point of them trained the model" if kinds == {"held-out"}
             else "every post point shown; the training rows among them trained the model, "
                  "the test rows did not" if "unknown" not in kinds
             else "every post point shown; which are training rows is not known here")
    fig.suptitle(f"Fig. 12: predicted vs. actual painted surfaces ({model.name}), "
                 f"capture{'s' if len(caps) > 1 else ''} "
                 f"{', '.join(c.meta.id for c in caps)} ({shown})")
    return fig, {"rows": rows, "error_scale_max": vmax}
