"""The booth's answer sheet, for scoring only: ``truth.npz`` (the noiseless painted color and the
true film thickness of every post point) read back for the noise floor of a capture
(:func:`capture_noise_floor`) or of a dataset split (:func:`noise_floor`), and the
true-thickness diagnostic (:func:`with_true_thickness`).

No calibration and no model reads this module: only experiments and benchmarks score with it.
A perfect predictor would output the noiseless color; its error against the *captured*
painted color (sensor noise, 8-bit quantization) is the floor under every model's RMSE / MRE /
Delta E. Dataset rows are matched to the capture's post points by their coordinates (a
kd-tree; the dataset keeps the post points' coordinates, so the distance is ~0); rows of a
capture that ingest registered or averaged over frames (``spcp booth --rig real``) by their
pixel rays, through the registration the dataset recorded.
"""
from __future__ import annotations

import os
from pathlib import Path

import numpy as np
import pandas as pd

from spcp._plumbing.errors import InputError
from spcp.booth.generate import PAINTED_EPS_UM
from spcp.ingest.capture import load_capture
from spcp.ingest.clouds import load_cloud
from spcp.ingest.schema import Normalization
from spcp.models.evaluation import split_rows
from spcp.models.features import PAINTED_COLUMNS
from spcp.models.metrics import color_metrics, mre

#: a dataset row farther than this from every post point of its capture is not that capture's
MATCH_TOL_M = 1e-6


def match_truth(df: pd.DataFrame, capture_dirs: list[str | os.PathLike],
                key: str = "painted_rgb") -> np.ndarray:
    """A ``truth.npz`` array (per post point) for each dataset row, matched by coordinates.

    Args:
        df: dataset rows; ``capture`` names the capture id, ``x, y, z`` the post point.
        capture_dirs: booth capture folders (capture.json + post cloud + truth.npz).
        key: ``"painted_rgb"`` (noiseless painted color, (N', 3)) or ``"thickness_um"``
            (true film thickness, (N',)).

    Returns:
        (len(df), 3) or (len(df),) float64, rows in ``df`` order.

    Raises:
        InputError: a capture of ``df`` is not among the folders, has no truth.npz, or a row
            has no post point at its coordinates.
    """
    from scipy.spatial import cKDTree


    infos = (df.attrs.get("spcp") or {}).get("captures") or {}
    by_id = {}
    for d in capture_dirs:
        cap = load_capture(d)
        rig = (infos.get(cap.meta.id) or {}).get("rig")
        if rig and rig["frames"]["post"]["frames"] != cap.frames["post"].frames:
            cap = load_capture(d, frames=int(rig["frames"]["post"]["frames"]))
        by_id[cap.meta.id] = cap
    if len(df) == 0:
        raise InputError(None, "no dataset rows to match")
    truth: np.ndarray | None = None
    pos = np.arange(len(df))
    for cid, idx in df.groupby("capture", sort=False).indices.items():
        if cid not in by_id:
            raise InputError(None, f"capture '{cid}' of the dataset is not among the captures "
                                   f"given")
        cap = by_id[cid]
        tpath = Path(cap.path) / "truth.npz"
        if not tpath.is_file():
            raise InputError(tpath, "no truth.npz (only booth captures have a noise floor)")
        try:
            with np.load(tpath, allow_pickle=False) as z:
                if key not in z:
                    raise InputError(tpath, f"no array '{key}'")
                values = np.asarray(z[key], dtype=np.float64)
        except InputError:
            raise
        except Exception:  # noqa: BLE001 - any damage: a zip, a member's header, a pickle
            raise InputError(tpath, f"damaged truth.npz (no readable array '{key}')") from None
        if not np.isfinite(values).all():
            raise InputError(tpath, f"{key} holds NaN or infinite values")
        rig = (infos.get(cid) or {}).get("rig")
        if not rig and values.shape[0] != len(cap.post.points_m):
            raise InputError(tpath, f"{key} has {values.shape[0]} rows, the post cloud "
                                    f"{len(cap.post.points_m)} points")
        if truth is None:
            truth = np.full((len(df),) + values.shape[1:], np.nan)
        xyz = df.iloc[idx][["x", "y", "z"]].to_numpy(np.float64)
        if rig:
            nearest = _match_rays(tpath, xyz, rig, values.shape[0])
        else:
            dist, nearest = cKDTree(cap.post.points_m).query(xyz)
            if np.any(dist > MATCH_TOL_M):
                raise InputError(tpath, f"{int((dist > MATCH_TOL_M).sum())} dataset rows have "
                                        f"no post point at their coordinates")
        truth[pos[idx]] = values[nearest]
    assert truth is not None  # df has rows, so some capture matched
    return truth


def _match_rays(tpath: Path, xyz: np.ndarray, rig: dict | None, n_truth: int) -> np.ndarray:
    """Truth rows (per pixel of the post scan) of dataset rows of a capture ingest registered
    or averaged over frames: the rows' points taken back through the registration the dataset
    recorded lie on the pixel rays of the truth's ``surface_m`` (depth noise moves a point
    along its ray, averaging frames keeps it there)."""
    from scipy.spatial import cKDTree

    with np.load(tpath, allow_pickle=False) as z:
        if "surface_m" not in z or len(z["surface_m"]) != n_truth:
            raise InputError(tpath, "no per-pixel surface_m to match rows by their rays")
        surface = np.asarray(z["surface_m"], dtype=np.float64)
    reg = (rig or {}).get("registration") or {}
    raw = xyz
    if reg.get("applied"):
        rot = np.asarray(reg["rotation"], dtype=np.float64)
        raw = (xyz - np.asarray(reg["translation_m"], dtype=np.float64)) @ rot  # R^T (x - t)
    dist, nearest = cKDTree(surface[:, :2] / surface[:, 2:]).query(raw[:, :2] / raw[:, 2:])
    if np.any(dist > MATCH_TOL_M):
        raise InputError(tpath, f"{int((dist > MATCH_TOL_M).sum())} dataset rows lie on no "
                                f"pixel ray of the capture")
    return np.asarray(nearest)


def post_truth(capture, key: str = "painted_rgb") -> np.ndarray:
    """A ``truth.npz`` array for each post point of a loaded booth capture, in the order of
    ``capture.post`` (matched by coordinates, or for a real rig's averaged frames by pixel ray;
    a capture registered by :func:`spcp.ingest.rig.check_capture` is taken back first).

    Raises:
        InputError: no truth.npz, no such array, or a post point on no pixel ray.
    """
    tpath = Path(capture.path) / "truth.npz"
    if not tpath.is_file():
        raise InputError(tpath, "no truth.npz (only booth captures have one)")
    with np.load(tpath, allow_pickle=False) as z:
        if key not in z:
            raise InputError(tpath, f"no array '{key}'")
        values = np.asarray(z[key], dtype=np.float64)
    rig = capture.rig.to_dict() if capture.rig is not None else None
    frames = capture.frames.get("post") if capture.frames else None
    if rig is None and (frames is None or frames.frames == 1) \
            and len(values) == len(capture.post.points_m):
        return values
    return values[_match_rays(tpath, capture.post.points_m, rig, len(values))]


def noise_floor(df: pd.DataFrame, capture_dirs: list[str | os.PathLike],
                split: str | None = "test") -> dict[str, float | int]:
    """Metrics of a perfect predictor (truth painted color vs the captured one) on a split.

    Returns:
        ``{"rmse", "mre", "de2000", "n"}``, comparable with :func:`evaluate_model`.
    """
    rows = split_rows(df, split)
    truth = match_truth(rows, capture_dirs)
    return color_metrics(truth, rows[PAINTED_COLUMNS].to_numpy(np.float64))


def with_true_thickness(df: pd.DataFrame, capture_dirs: list[str | os.PathLike]):
    """Diagnostic: the dataset with the booth's *true* film thickness in place of the simulated
    one (re-normalized by Eq. 11 over all rows).

    A model trained on it shows how much of its error comes from the simulated thickness
    (nominal gun vs the booth's true deposition) rather than from the model.

    Returns:
        (frame, Normalization) like ``spcp.ingest.dataset.build_dataset``.
    """

    t = match_truth(df, capture_dirs, "thickness_um")
    norm = Normalization(float(t.min()), float(t.max()))
    out = df.copy()
    out["thickness_um"] = t
    out["thickness_norm"] = norm.normalize(t)
    return out, norm


def capture_noise_floor(folder: str | os.PathLike) -> dict:
    """How well a perfect predictor could do on a booth capture (its noise floor).

    Compares the noiseless painted color in ``truth.npz`` with the captured post colors over
    the truly painted points (thickness > :data:`PAINTED_EPS_UM`).

    Returns:
        ``{"rmse": ..., "mre": ..., "points": n}``: RMSE with the Eq. 24 norm (the mean over
        points of the squared RGB distance, rooted), colors in [0, 1], and MRE (Eq. 25) in
        percent, the captured color in the denominator (:func:`spcp.models.metrics.mre` with the
        truth as the prediction, as :func:`spcp.booth.truth.noise_floor` scores it).
    Raises:
        InputError: the folder has no readable ``truth.npz`` (not a booth capture).
    """

    folder = Path(folder)
    path = folder / "truth.npz"
    try:
        with np.load(path, allow_pickle=False) as z:
            thick = np.asarray(z["thickness_um"], dtype=np.float64)
            truth = np.asarray(z["painted_rgb"], dtype=np.float64)
    except Exception:  # noqa: BLE001 - any damage: a zip, a member's header, a pickle
        raise InputError(path, "no readable booth truth (thickness_um, painted_rgb)") from None
    if thick.ndim != 1 or truth.shape != (len(thick), 3):
        raise InputError(path, f"damaged booth truth: thickness_um {thick.shape}, painted_rgb "
                               f"{truth.shape}")
    if (folder / "post.ply").is_file():
        post = load_cloud(folder / "post.ply")
    else:   # a real rig's frames (spcp booth --rig real): their average, matched by pixel ray
        post = load_capture(folder).post
        nearest = _match_rays(path, post.points_m, None, len(thick))
        thick, truth = thick[nearest], truth[nearest]
    if len(post) != len(thick):
        raise InputError(path, f"{len(thick)} truth rows for {len(post)} post points")
    painted = thick > PAINTED_EPS_UM
    err = np.linalg.norm(post.colors[painted] - truth[painted], axis=1)
    return {"rmse": float(np.sqrt(np.mean(err ** 2))),                       # Eq. 24
            "mre": mre(truth[painted], post.colors[painted]),                   # Eq. 25, %
            "points": int(painted.sum())}
