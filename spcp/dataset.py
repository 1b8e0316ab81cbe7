"""From captures to the machine-learning dataset (Sec. 2.3-2.4, Eq. 7-13).

For each capture: the film thickness the nominal gun leaves on the post cloud (Eq. 3-6, normals
estimated on the post cloud), optionally after fitting the gun's coverage to the region whose
color changed (step b), the points with thickness > 0 (Eq. 7-9), their base color from the
nearest pre point (Eq. 10) and their painted color. Over all captures together the thickness is
min-max normalized (Eq. 11) and the rows are split 0.9 / 0.05 / 0.05 at random (Sec. 2.4).
Colors are already floats in [0, 1] (``spcp.capture``), which is Eq. 12-13's ``/ 255``.

The dataset is one Parquet file, a row per painted point, with the :class:`Normalization`, the
palette and per-capture details (gun used, calibration) in the schema metadata (key ``spcp``).
"""
from __future__ import annotations

import json
import os
from dataclasses import asdict, dataclass, replace
from pathlib import Path

import numpy as np
import pandas as pd
from scipy.spatial import cKDTree

from spcp.capture import Capture, Cloud, estimate_normals
from spcp.deposition import BetaGun, GaussianGun, gun_to_dict, thickness_um
from spcp.errors import InputError
from spcp.fileio import atomic_path
from spcp.palette import Palette, load_palette
from spcp.progress import pbar
from spcp.trajectory import Trajectory, discretize

FORMAT = "spcp-dataset/1"
COLUMNS = ["capture", "x", "y", "z", "base_r", "base_g", "base_b", "thickness_um",
           "thickness_norm", "paint", "paint_class", "painted_r", "painted_g", "painted_b",
           "split"]
SPLITS = ("train", "val", "test")
SPLIT_FRACTIONS = (0.9, 0.05, 0.05)  # Sec. 2.4
STEP_M = 1e-3                        # Eq. 4 arc-length step d
CHANGE_NEIGHBOURS = 16               # color change is median-filtered over this many points
CHANGE_SIGMAS = 6.0                  # changed = above the far-field median + 6 robust sigmas
CHANGE_FLOOR = 0.5 / 255             # never below half an 8-bit level (noiseless data)


@dataclass(frozen=True)
class Normalization:
    """Min-max scaling of the simulated thickness (Eq. 11), fixed by the training dataset.

    Attributes:
        thickness_min_um: smallest painted-point thickness over all captures, um.
        thickness_max_um: largest, um.
    """

    thickness_min_um: float
    thickness_max_um: float

    def normalize(self, thickness_um: np.ndarray) -> np.ndarray:
        """Eq. 11: (t - min) / (max - min); not clipped, so thicker films map above 1.

        Args:
            thickness_um: (...,) film thickness, um.
        Returns:
            (...,) float64 normalized thickness (0 everywhere if max == min).
        """
        t = np.asarray(thickness_um, dtype=np.float64)
        span = self.thickness_max_um - self.thickness_min_um
        if span <= 0:
            return np.zeros_like(t)
        return (t - self.thickness_min_um) / span

    def to_dict(self) -> dict:
        return asdict(self)

    @classmethod
    def from_dict(cls, d: dict) -> "Normalization":
        return cls(float(d["thickness_min_um"]), float(d["thickness_max_um"]))


@dataclass(frozen=True)
class Calibration:
    """Result of fitting the gun's coverage to the changed region of one capture (step b).

    Attributes:
        capture: capture id.
        parameter: the fitted spread, ``radius_m`` (BetaGun) or ``sigma_m`` (GaussianGun).
        value_before, value_after: that parameter in capture.json and fitted, m.
        rate_um_s_before, rate_um_s_after: A before and after (changes only when fitted).
        iou_before, iou_after: IoU of simulated footprint and changed region.
        color_threshold: color distance above which a point counts as changed, [0, 1] RGB.
        changed_points: number of post points counted as changed.
    """

    capture: str
    parameter: str
    value_before: float
    value_after: float
    rate_um_s_before: float
    rate_um_s_after: float
    iou_before: float
    iou_after: float
    color_threshold: float
    changed_points: int

    def to_dict(self) -> dict:
        return asdict(self)


# --------------------------------------------------------------------------- thickness
def simulate_thickness_um(points_m: np.ndarray, gun: BetaGun | GaussianGun,
                          trajectory: Trajectory, *, normals: np.ndarray | None = None,
                          step_m: float = STEP_M) -> np.ndarray:
    """Simulated film thickness on cloud points (Eq. 3-6).

    Args:
        points_m: (N, 3) float, m, camera frame.
        gun: the spray cone.
        trajectory: the gun's path (discretized with ``step_m``, Eq. 4).
        normals: (N, 3) unit normals; estimated toward the camera when None.
        step_m: arc-length step d, m.
    Returns:
        (N,) float64 thickness, um.
    """
    if normals is None:
        normals = estimate_normals(points_m)
    return thickness_um(gun, points_m, normals, discretize(trajectory, step_m))


def capture_thickness_um(capture: Capture, *, cloud: str = "post",
                         trajectory: Trajectory | None = None,
                         trajectory_source: str | os.PathLike | None = None,
                         gun: BetaGun | GaussianGun | None = None,
                         normals: np.ndarray | None = None) -> np.ndarray:
    """Thickness on one of a capture's clouds, in file order; the spray must reach the cloud.

    Args:
        capture: a loaded capture.
        cloud: ``"post"`` (the dataset's points) or ``"pre"``.
        trajectory: another path than the capture's own (``spcp simulate --trajectory``).
        trajectory_source: file named in errors (default: the capture's trajectory.csv).
        gun: another gun than capture.json's (e.g. a calibrated one).
        normals: (N, 3) normals of that cloud if already estimated.
    Returns:
        (N,) float64 thickness, um.
    Raises:
        InputError: the spray misses the cloud (thickness zero at every point).
    """
    if cloud not in ("post", "pre"):
        raise InputError("--cloud", f"must be 'post' or 'pre', got {cloud!r}")
    pts = (capture.post if cloud == "post" else capture.pre).points_m
    traj = trajectory if trajectory is not None else capture.trajectory
    t = simulate_thickness_um(pts, gun or capture.meta.gun, traj, normals=normals)
    if not (t > 0).any():
        source = trajectory_source or capture.path / "trajectory.csv"
        raise InputError(source, f"the spray misses the {cloud} cloud of capture "
                                 f"'{capture.meta.id}' (simulated thickness is 0 at all "
                                 f"{len(pts)} points)")
    return t


# --------------------------------------------------------------------------- step b
def color_change(pre: Cloud, post: Cloud, *, k: int = CHANGE_NEIGHBOURS) -> np.ndarray:
    """How much each post point's color differs from the nearest pre point's (Eq. 10 pairing).

    The per-channel difference is median-filtered over the ``k`` nearest post points, which
    suppresses sensor noise without moving a sharp coverage edge (half the neighbours of an
    edge point lie on each side).

    Returns:
        (N',) float64 Euclidean RGB distance, [0, 1] units.
    """
    diff = post.colors - pre.colors[nearest_pre_index(pre, post.points_m)]
    k = min(k, len(post))
    _, nbr = cKDTree(post.points_m).query(post.points_m, k=k)
    nbr = nbr.reshape(len(post), k)
    return np.linalg.norm(np.median(diff[nbr], axis=1), axis=1)


def pre_noise_change(pre: Cloud, *, k: int = CHANGE_NEIGHBOURS, seed: int = 0) -> np.ndarray:
    """:func:`color_change` between two random halves of the pre cloud: sensor noise only.

    Two independent samplings of one unchanged surface, as pre and post are where the spray
    did not reach; the reference for the changed threshold when no region is far from it.

    Returns:
        (M,) float64 RGB distances for the points of one half.
    """
    half = np.random.default_rng(seed).random(len(pre)) < 0.5
    a = Cloud(pre.points_m[half], pre.colors[half])
    b = Cloud(pre.points_m[~half], pre.colors[~half])
    return color_change(b, a, k=k)


def change_threshold(change: np.ndarray, far: np.ndarray) -> float:
    """Noise-robust threshold: median + CHANGE_SIGMAS robust sigmas of the far-field change."""
    ref = change[far]
    med = float(np.median(ref))
    sigma = 1.4826 * float(np.median(np.abs(ref - med)))
    return max(med + CHANGE_SIGMAS * sigma, CHANGE_FLOOR)


def _iou(a: np.ndarray, b: np.ndarray) -> float:
    union = np.count_nonzero(a | b)
    return np.count_nonzero(a & b) / union if union else 0.0


def _best(values: np.ndarray, scores: np.ndarray) -> float:
    # IoU is piecewise constant over a cloud; take the middle of the best plateau.
    top = np.flatnonzero(scores >= scores.max() - 1e-12)
    return float(values[top[len(top) // 2]])


def calibrate_coverage(capture: Capture, *, normals: np.ndarray | None = None,
                       fit_rate: bool = False, min_thickness_um: float = 0.0
                       ) -> tuple[BetaGun | GaussianGun, Calibration]:
    """Fit the gun's spread so the simulated footprint best matches the changed region (step b).

    The paper adjusts the simulation by hand until the simulated coating range coincides
    with the real one; here the spread (R, or sigma for a Gaussian gun) maximizes the IoU
    between ``thickness > min_thickness_um`` and the points whose color changed. The changed
    threshold comes from the change distribution far from the spray (points the nominal cone
    widened by half does not reach) or, where the spray covers nearly everything, from two
    random halves of the pre cloud compared the same way (:func:`pre_noise_change`). The
    search is a log grid from R/3 to 3R, then a fine grid around the best. A only moves the footprint when ``min_thickness_um > 0``; then, with
    ``fit_rate``, a scale factor of A (0.01 to 100) is searched next and R refitted. A thin
    film at the footprint's edge may not change color visibly, so R comes out at most a few
    % small for paints that saturate slowly.

    Args:
        capture: a loaded capture.
        normals: (N', 3) post-cloud normals if already estimated.
        fit_rate: also fit A (only meaningful with ``min_thickness_um > 0``).
        min_thickness_um: footprint threshold, um (Eq. 7 uses 0).
    Returns:
        The calibrated gun and a :class:`Calibration` with IoU before and after.
    Raises:
        InputError: nothing changed color beyond sensor noise.
    """
    gun0 = capture.meta.gun
    post = capture.post
    if normals is None:
        normals = estimate_normals(post.points_m)
    samples = discretize(capture.trajectory, STEP_M)
    param = "sigma_m" if isinstance(gun0, GaussianGun) else "radius_m"
    v0 = float(getattr(gun0, param))
    source = capture.path / "capture.json"

    def thick(gun):
        return thickness_um(gun, post.points_m, normals, samples)

    change = color_change(capture.pre, post)
    far = thick(replace(gun0, **{param: 1.5 * v0})) <= 0
    if far.sum() < max(50, 0.05 * len(post)):
        far = thick(gun0) <= 0
    if far.sum() >= max(50, 0.05 * len(post)):
        threshold = change_threshold(change, far)
    else:  # the spray covers (nearly) everything: learn the noise from the pre cloud
        noise = pre_noise_change(capture.pre)
        threshold = change_threshold(noise, np.ones(len(noise), dtype=bool))
    changed = change > threshold
    if not changed.any():
        raise InputError(source, "coverage calibration: no point of the post cloud changed "
                                 "color beyond sensor noise")
    iou_before = float(_iou(thick(gun0) > min_thickness_um, changed))

    def search(values, make):
        scores = np.array([_iou(thick(make(v)) > min_thickness_um, changed)
                           for v in pbar(values, desc=f"calibrate {capture.meta.id}",
                                         leave=False)])
        return _best(values, scores), float(scores.max())

    def fit_spread(gun):
        v = float(getattr(gun, param))
        coarse = np.geomspace(v / 3, v * 3, 41)
        v, _ = search(coarse, lambda x: replace(gun, **{param: x}))
        step = coarse[1] / coarse[0]
        return search(np.geomspace(v / step, v * step, 21), lambda x: replace(gun, **{param: x}))

    v, iou = fit_spread(gun0)
    gun = replace(gun0, **{param: v})
    if fit_rate and min_thickness_um > 0:
        # Thickness is linear in A: rescale one simulation instead of re-simulating.
        base = thick(gun)
        scales = np.geomspace(0.01, 100, 161)
        scores = np.array([_iou(base * s > min_thickness_um, changed) for s in scales])
        if scores.max() > iou:
            gun = replace(gun, rate_um_s=gun.rate_um_s * _best(scales, scores))
            v, iou = fit_spread(gun)  # then the spread again, at the new rate
            gun = replace(gun, **{param: v})
    return gun, Calibration(capture=capture.meta.id, parameter=param, value_before=v0,
                            value_after=float(getattr(gun, param)),
                            rate_um_s_before=float(gun0.rate_um_s),
                            rate_um_s_after=float(gun.rate_um_s), iou_before=iou_before,
                            iou_after=iou, color_threshold=threshold,
                            changed_points=int(changed.sum()))


# --------------------------------------------------------------------------- dataset
def nearest_pre_index(pre: Cloud, points_m: np.ndarray) -> np.ndarray:
    """Eq. 10's t(j): index of the pre point nearest (Euclidean) to each given point.

    Args:
        pre: the unpainted cloud.
        points_m: (n, 3) float, m (the painted post points).
    Returns:
        (n,) int64 indices into ``pre``.
    """
    _, idx = cKDTree(pre.points_m).query(np.asarray(points_m, dtype=np.float64))
    return np.asarray(idx, dtype=np.int64)


def _capture_rows(capture: Capture, palette: Palette, calibrate: bool
                  ) -> tuple[dict, dict]:
    post = capture.post
    normals = estimate_normals(post.points_m)
    gun, calib = capture.meta.gun, None
    if calibrate:
        gun, calib = calibrate_coverage(capture, normals=normals)
    t = capture_thickness_um(capture, gun=gun, normals=normals)
    keep = t > 0                                                        # Eq. 7-9
    pts = post.points_m[keep]
    base = capture.pre.colors[nearest_pre_index(capture.pre, pts)]      # Eq. 10
    painted = post.colors[keep]
    n = int(keep.sum())
    cols = {"capture": np.full(n, capture.meta.id, dtype=object),
            "x": pts[:, 0], "y": pts[:, 1], "z": pts[:, 2],
            "base_r": base[:, 0], "base_g": base[:, 1], "base_b": base[:, 2],
            "thickness_um": t[keep],
            "paint": np.full(n, capture.meta.paint, dtype=object),
            "paint_class": np.full(n, palette.code(capture.meta.paint,
                                                   source=capture.path / "capture.json"),
                                   dtype=np.int64),
            "painted_r": painted[:, 0], "painted_g": painted[:, 1], "painted_b": painted[:, 2]}
    info = {"path": str(capture.path), "post_points": len(post), "painted_points": n,
            "gun": gun_to_dict(gun), "calibration": calib.to_dict() if calib else None}
    return cols, info


def split_labels(n: int, seed: int) -> np.ndarray:
    """Seeded random 0.9 / 0.05 / 0.05 train / val / test labels for n rows (Sec. 2.4)."""
    n_train = int(round(SPLIT_FRACTIONS[0] * n))
    n_val = int(round(SPLIT_FRACTIONS[1] * n))
    labels = np.empty(n, dtype=object)
    order = np.random.default_rng(seed).permutation(n)
    labels[order[:n_train]] = SPLITS[0]
    labels[order[n_train:n_train + n_val]] = SPLITS[1]
    labels[order[n_train + n_val:]] = SPLITS[2]
    return labels


def build_dataset(captures: list[Capture], *, seed: int = 0, calibrate: bool = False,
                  palette: Palette | None = None) -> tuple[pd.DataFrame, Normalization]:
    """The Eq. 7-13 dataset of one or more captures.

    Args:
        captures: loaded captures (ids must be unique).
        seed: seed of the train/val/test split (numpy ``default_rng``).
        calibrate: fit each capture's coverage first (:func:`calibrate_coverage`).
        palette: paint registry for ``paint_class`` (default palette if None).
    Returns:
        The frame (columns :data:`COLUMNS`, a row per painted post point, captures in the
        order given, points in file order) and the thickness normalization over all of them.
        ``df.attrs["spcp"]`` holds the seed and per-capture details (gun used, calibration
        with IoU before and after), which :func:`write_dataset` stores.
    Raises:
        InputError: duplicate capture ids, a spray that misses its cloud, calibration failure.
    """
    palette = palette or load_palette()
    if not captures:
        raise InputError(None, "no captures given")
    parts, infos = [], {}
    for cap in pbar(captures, desc="captures", unit="capture"):
        if cap.meta.id in infos:
            raise InputError(cap.path / "capture.json",
                             f"capture id '{cap.meta.id}' appears twice in the dataset")
        cols, infos[cap.meta.id] = _capture_rows(cap, palette, calibrate)
        parts.append(cols)
    merged = {k: np.concatenate([p[k] for p in parts]) for k in parts[0]}
    thick = merged["thickness_um"]
    norm = Normalization(float(thick.min()), float(thick.max()))
    merged["thickness_norm"] = norm.normalize(thick)                    # Eq. 11
    merged["split"] = split_labels(len(thick), seed)
    df = pd.DataFrame({c: merged[c] for c in COLUMNS})
    for c in ("capture", "paint", "split"):
        df[c] = df[c].astype(str)
    df.attrs["spcp"] = {"seed": int(seed), "captures": infos}
    return df, norm


def write_dataset(path: str | os.PathLike, df: pd.DataFrame, norm: Normalization,
                  palette: Palette) -> None:
    """Write the dataset as one Parquet file, atomically.

    The schema metadata key ``b"spcp"`` holds JSON: format, normalization, palette, and
    ``df.attrs["spcp"]`` (seed, per-capture gun and calibration).
    """
    import pyarrow as pa
    import pyarrow.parquet as pq

    missing = [c for c in COLUMNS if c not in df.columns]
    if missing:
        raise ValueError(f"dataset frame lacks columns {missing}")
    frame = df[COLUMNS].copy()
    frame.attrs = {}
    table = pa.Table.from_pandas(frame, preserve_index=False)
    meta = {"format": FORMAT, "normalization": norm.to_dict(),
            "palette": json.loads(palette.to_json()), **df.attrs.get("spcp", {})}
    schema_meta = dict(table.schema.metadata or {})
    schema_meta[b"spcp"] = json.dumps(meta, sort_keys=True).encode("utf-8")
    table = table.replace_schema_metadata(schema_meta)
    with atomic_path(path) as tmp:
        pq.write_table(table, tmp)


def read_dataset(path: str | os.PathLike) -> tuple[pd.DataFrame, Normalization, Palette]:
    """Read a dataset written by :func:`write_dataset`.

    Returns:
        The frame (``attrs["spcp"]`` restored), its normalization and palette.
    Raises:
        InputError: missing file, not Parquet, not an spcp dataset, columns missing.
    """
    import pyarrow as pa
    import pyarrow.parquet as pq

    p = Path(path)
    if not p.is_file():
        raise InputError(p, "no such file")
    try:
        table = pq.read_table(p)
    except (pa.ArrowException, OSError) as e:
        raise InputError(p, f"not a Parquet file ({str(e).splitlines()[0][:80]})") from None
    raw = (table.schema.metadata or {}).get(b"spcp")
    try:
        meta = json.loads(raw)
        if meta.get("format") != FORMAT:
            raise ValueError(meta.get("format"))
        norm = Normalization.from_dict(meta["normalization"])
        palette = Palette.from_json(json.dumps(meta["palette"]))
    except (TypeError, ValueError, KeyError, AttributeError):
        raise InputError(p, f"not an spcp dataset (no valid '{FORMAT}' metadata)") from None
    missing = [c for c in COLUMNS if c not in table.column_names]
    if missing:
        raise InputError(p, f"dataset lacks columns {', '.join(missing)}")
    df = table.select(COLUMNS).to_pandas()
    df.attrs["spcp"] = {k: v for k, v in meta.items()
                        if k not in ("format", "normalization", "palette")}
    return df, norm, palette
