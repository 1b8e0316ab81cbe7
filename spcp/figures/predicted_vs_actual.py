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

from spcp.capture import Capture, load_capture
from spcp.errors import InputError
from spcp.figures import render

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
        from spcp.models import load_model

        return load_model(model)
    return model


def surface(capture: Capture | str | os.PathLike, model, *, dataset_attrs: dict | None = None
            ) -> Surface:
    """Simulate, pair and predict every post point of a capture.

    Args:
        capture: a loaded capture or its folder.
        model: a fitted model or its folder; ``model.predict_painted`` does Eq. 11 and 14.
        dataset_attrs: ``df.attrs["spcp"]`` of the dataset the model was trained on, for the
            gun and path shift it used per capture (``spcp.dataset.dataset_simulation``); None:
            capture.json's gun and the capture's trajectory.
    Returns:
        The :class:`Surface`.
    """
    from spcp.coverage import nearest_pre_index
    from spcp.dataset import capture_thickness_um, dataset_simulation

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
    from spcp.metrics import color_metrics

    wet = surf.thickness_um > 0
    m = color_metrics(surf.predicted_rgb[wet], surf.capture.post.colors[wet])
    return {"capture": surf.capture.meta.id, "paint": surf.capture.meta.paint,
            "base": surf.capture.meta.base, **m}


def fig12(captures, model, *, dataset_attrs: dict | None = None):
    """Fig. 12: one row per capture, base | predicted | actual | error map.

    Args:
        captures: loaded captures or folders (the paper shows three).
        model: fitted model or model folder (SPCP-ANN in the paper).
        dataset_attrs: ``df.attrs["spcp"]`` of the training dataset (per-capture gun).
    Returns:
        (figure, info): the Figure and ``{"rows": [row_metrics per capture]}``.
    """
    import matplotlib.pyplot as plt
    from spcp.metrics import delta_e2000

    caps = load_captures(captures)
    if not caps:
        raise InputError("captures", "no capture given")
    model = load_model_arg(model)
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
        m = row_metrics(s)
        rows.append(m)
        k = 3 * i
        render.show(axes[i, 0], view, render.render(view, cap.pre.points_m, cap.pre.colors),
                    title=f"({letters[k % 26]}) {cap.meta.base} base, before spraying")
        render.show(axes[i, 1], view, render.render(view, cap.post.points_m, s.predicted_rgb),
                    title=f"({letters[(k + 1) % 26]}) predicted: {cap.meta.paint} paint")
        render.show(axes[i, 2], view, render.render(view, cap.post.points_m, cap.post.colors),
                    title=f"({letters[(k + 2) % 26]}) actual: {cap.meta.paint} paint")
        im = render.show(axes[i, 3], view, render.render(view, cap.post.points_m, err),
                         title=f"CIEDE2000 error, painted mean {m['de2000']:.2f}, "
                               f"RMSE {m['rmse']:.4f}", cmap="magma", vmin=0.0, vmax=vmax)
        fig.colorbar(im, ax=axes[i, 3], label="Delta E 2000 (CIEDE2000 units)", shrink=0.85)
    fig.suptitle(f"Fig. 12: predicted vs. actual painted surfaces ({model.name}), "
                 f"capture{'s' if len(caps) > 1 else ''} "
                 f"{', '.join(c.meta.id for c in caps)}")
    return fig, {"rows": rows, "error_scale_max": vmax}
