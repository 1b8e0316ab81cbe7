"""From captures to the machine-learning dataset (Sec. 2.3-2.4, Eq. 7-13).

For each capture: the film thickness the nominal gun leaves on the post cloud (Eq. 3-6, normals
estimated on the post cloud), optionally after fitting the simulated coverage (an in-plane
shift of the path for the registration and aim error, and the cone's spread) to the region
whose color changed (step b, :mod:`spcp.ingest.coverage`) or the spray profile (aim, flow,
footprint shape, exponent) to the color change itself (:mod:`spcp.ingest.profile`), the points with
thickness > 0 (Eq. 7-9), their base color from the nearest pre point (Eq. 10) and their painted
color. Over all captures together the thickness is min-max normalized (Eq. 11) and the rows are
split 0.9 / 0.05 / 0.05 at random (Sec. 2.4).
Colors are already floats in [0, 1] (``spcp.ingest.capture``), which is Eq. 12-13's ``/ 255``.

The dataset is one Parquet file, a row per painted point, with the :class:`Normalization`, the
palette and per-capture details (gun used, calibration) in the schema metadata (key ``spcp``).
"""
from __future__ import annotations

import json
import os
from dataclasses import replace
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np

from spcp._plumbing.errors import InputError
from spcp._plumbing.fileio import atomic_path
from spcp._plumbing.progress import pbar
from spcp._plumbing.validate import clean, describe_os_error, finite_array, seed_value
from spcp.ingest.capture import Capture
from spcp.ingest.coverage import (STEP_M, Calibration, calibrate_coverage, nearest_pre_index,
                                  shift_trajectory)
from spcp.ingest.normals import estimate_normals
from spcp.ingest.palette import Palette, checked_paints, load_palette
from spcp.ingest.profile import ProfileFit, fit_profiles
from spcp.ingest.profile_shape import RADIAL_KNOTS
from spcp.ingest.record import CaptureRecord, DatasetRecord
from spcp.ingest.schema import SPLITS, Normalization
from spcp.physics.deposition import thickness_um
from spcp.physics.guns import Gun, gun_from_dict, gun_to_dict
from spcp.physics.trajectory import Trajectory, discretize

if TYPE_CHECKING:  # pandas is imported where a DataFrame is made or read: `spcp simulate`
    import pandas as pd  # and the other commands that need no table start faster

FORMAT = "spcp-dataset/1"
COLUMNS = ["capture", "x", "y", "z", "base_r", "base_g", "base_b", "thickness_um",
           "thickness_norm", "paint", "paint_class", "painted_r", "painted_g", "painted_b",
           "split"]
SPLIT_FRACTIONS = (0.9, 0.05, 0.05)  # Sec. 2.4


# --------------------------------------------------------------------------- thickness
def simulate_thickness_um(points_m: np.ndarray, gun: Gun,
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
                         gun: Gun | None = None,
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
        raise InputError("cloud", f"must be 'post' or 'pre', got {cloud!r}")
    pts = (capture.post if cloud == "post" else capture.pre).points_m
    traj = trajectory if trajectory is not None else capture.trajectory
    t = simulate_thickness_um(pts, gun or capture.meta.gun, traj, normals=normals)
    if not (t > 0).any():
        source = trajectory_source or capture.path / "trajectory.csv"
        raise InputError(source, f"the spray misses the {cloud} cloud of capture "
                                 f"'{capture.meta.id}' (simulated thickness is 0 at all "
                                 f"{len(pts)} points)")
    return t


# --------------------------------------------------------------------------- dataset
#: capture.json key naming the captures sprayed before this one on the same part, bottom first
LAYERS_KEY = "layers_below"


def layers_below(capture: Capture) -> tuple[str, ...]:
    """Ids of the captures sprayed before this one on the same part, bottom first.

    Read from ``capture.json``'s optional ``layers_below`` (a list of capture ids); a rig
    records the order it sprayed in, so this is what a real capture can say too.

    Raises:
        InputError: ``layers_below`` is not a list of non-empty strings.
    """
    raw = capture.meta.extra.get(LAYERS_KEY, [])
    if not isinstance(raw, list) or not all(isinstance(i, str) and i for i in raw):
        raise InputError(capture.path / "capture.json",
                         f"'{LAYERS_KEY}' must be a list of capture ids, got {raw!r}")
    if capture.meta.id in raw:
        raise InputError(capture.path / "capture.json",
                         f"'{LAYERS_KEY}' names the capture itself ({capture.meta.id!r})")
    return tuple(raw)


def _check_layer_order(below: dict[str, tuple[str, ...]], by_id: dict[str, Capture]) -> None:
    """Refuse layers that lie below each other (a cycle): no order of spraying has them."""
    done: set[str] = set()
    for start in below:
        if start in done:
            continue
        path = [start]
        stack = [iter(below[start])]
        while stack:
            nxt = next(stack[-1], None)
            if nxt is None:
                done.add(path.pop())
                stack.pop()
            elif nxt in path:
                cycle = path[path.index(nxt):] + [nxt]
                raise InputError(by_id[path[-1]].path / "capture.json",
                                 f"'{LAYERS_KEY}' form a cycle ({' -> '.join(cycle)}, each "
                                 f"listing the next as below it): no spraying order has them")
            elif nxt not in done and nxt in below:
                path.append(nxt)
                stack.append(iter(below[nxt]))


#: ``build_dataset(calibrate=...)``: step b's coverage fit (True means it), the spray-profile
#: fit (:mod:`spcp.ingest.profile`), the same with the flexible radial profile (the beta cone
#: times a Gaussian factor, "profile-gauss"), the same with a measured radial profile (a
#: non-increasing piecewise-linear function of the elliptical radius in place of the beta
#: exponent, "profile-radial"), the profile fit with each capture's footprint scaled by its
#: own factor ("profile-size"), or none (False / None / "none")
CALIBRATE_MODES = ("coverage", "profile", "profile-gauss", "profile-radial", "profile-size",
                   "none")
PROFILE_MODES = ("profile", "profile-gauss", "profile-radial", "profile-size")


def calibrate_mode(calibrate: bool | str | None) -> str:
    """The calibration mode of a ``calibrate`` argument: "coverage", "profile" or "none".

    Raises:
        InputError: an unknown mode.
    """
    if calibrate is None or calibrate is False:
        return "none"
    if calibrate is True:
        return "coverage"
    if calibrate not in CALIBRATE_MODES:
        raise InputError("calibrate", f"must be one of {', '.join(CALIBRATE_MODES)}, got "
                                        f"{calibrate!r}")
    return str(calibrate)


def _simulation(capture: Capture, mode: str, normals: np.ndarray
                ) -> tuple[Gun, Trajectory, Calibration | None]:
    """The gun and trajectory the dataset simulates a capture with, and its calibration
    (per capture: the coverage mode; the profile mode fits all captures together)."""
    gun: Gun = capture.meta.gun
    calib: Calibration | None = None
    traj = capture.trajectory
    if mode == "coverage":
        gun, calib = calibrate_coverage(capture, normals=normals)
        traj = calib.apply(traj)
    return gun, traj, calib


def _capture_rows(capture: Capture, palette: Palette, gun: Gun,
                  traj: Trajectory, normals: np.ndarray,
                  overlap: list[tuple[str, Gun, Trajectory]]
                  ) -> tuple[dict, CaptureRecord]:
    post = capture.post
    t = capture_thickness_um(capture, gun=gun, trajectory=traj, normals=normals)
    keep = t > 0                                                        # Eq. 7-9
    inside = {}
    for below_id, below_gun, below_traj in overlap:
        # Fig. 7 (g): only where the layer below (its own simulation, as the dataset fitted
        # it) also put paint, i.e. where the base is the gradient and not the plain coat.
        t_below = simulate_thickness_um(post.points_m, below_gun, below_traj, normals=normals)
        inside[below_id] = int((keep & (t_below > 0)).sum())
        keep &= t_below > 0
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
    info = CaptureRecord(path=str(capture.path), post_points=len(post), painted_points=n,
                         gun=gun_to_dict(gun),
                         overlap={"layers_below": [o[0] for o in overlap],
                                  "sprayed_points": int((t > 0).sum()), "kept_points": n}
                         if overlap else None)
    return cols, info


def dataset_simulation(capture: Capture, dataset_attrs: DatasetRecord | dict | None
                       ) -> tuple[Gun, Trajectory]:
    """The gun and trajectory a dataset simulated this capture with (step b applied, if it
    was calibrated); capture.json's gun and the recorded trajectory when the dataset does not
    know the capture.

    Args:
        capture: a loaded capture.
        dataset_attrs: the :class:`~spcp.ingest.record.DatasetRecord` (or ``df.attrs["spcp"]``)
            of a :func:`build_dataset` / :func:`read_dataset` frame, or None.
    """
    rec = DatasetRecord.of(dataset_attrs).captures.get(capture.meta.id) or CaptureRecord()
    gun = rec.simulated_gun(f"dataset gun of {capture.meta.id}") or capture.meta.gun
    return gun, shift_trajectory(capture.trajectory, rec.shift_m or (0.0, 0.0, 0.0))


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


def build_dataset(captures: list[Capture], *, seed: int = 0, calibrate: bool | str = False,
                  palette: Palette | None = None, overlap_only: bool = False,
                  fit_exclude: dict[str, np.ndarray] | None = None
                  ) -> tuple[pd.DataFrame, Normalization]:
    """The Eq. 7-13 dataset of one or more captures.

    Args:
        captures: loaded captures (ids must be unique).
        seed: seed of the train/val/test split (numpy ``default_rng``).
        calibrate: ``"coverage"`` (or True): fit each capture's coverage first
            (:func:`calibrate_coverage`: the aim shift and the spread); ``"profile"``: fit
            the spray profile to the color change (:func:`spcp.ingest.profile.fit_profiles`: per
            capture the aim and a relative flow, per gun the footprint's radii, roll and
            beta, pooled over the captures whose capture.json guns are one gun);
            False / ``"none"``: capture.json's gun and path. Calibrated, the thickness comes
            from the fitted gun and the shifted trajectory (:func:`dataset_simulation` gives
            both back); the profile mode also records each capture's ``pooled_gun`` (the
            gun's shape at capture.json's rate), which :func:`spcp.models.gun.write_model_gun`
            makes the model's gun.
        palette: paint registry for ``paint_class`` (default palette if None).
        overlap_only: build layered captures as the paper's group B (Fig. 4 d-g, Fig. 7 g):
            a capture sprayed over earlier captures of the list (:func:`layers_below`) keeps
            only the points inside every earlier layer's simulated film (the overlap), and a
            capture that lies below another one gives no rows (it made the gradient base; its
            points are single-base data). Captures without layers are unaffected. The
            selection uses only what a rig records: the simulated thickness of each layer.
        fit_exclude: (profile mode) capture id -> (N',) bool over its post points that the
            spray-profile fit must not use (:func:`spcp.ingest.profile.fit_profiles`'s
            ``exclude``): e.g. an earlier split's validation and test rows, to measure what
            the calibration seeing their colors is worth (benchmarks/bench_clean_calibration.py).
    Returns:
        The frame (columns :data:`COLUMNS`, a row per painted post point, captures in the
        order given, points in file order) and the thickness normalization over all of them.
        ``df.attrs["spcp"]`` holds the seed, ``calibrate: "profile"`` in that mode, and
        per-capture details (gun used, calibration with shift and IoU before and after, and
        in the profile mode the pooled gun), which :func:`write_dataset` stores.
    Raises:
        InputError: duplicate capture ids, a spray that misses its cloud, calibration failure.
    """
    import pandas as pd

    seed = seed_value(seed)
    palette = palette or load_palette()
    mode = calibrate_mode(calibrate)
    if not captures:
        raise InputError(None, "no captures given")
    by_id: dict[str, Capture] = {}
    for cap in captures:
        if cap.meta.id in by_id:
            raise InputError(cap.path / "capture.json",
                             f"capture id '{cap.meta.id}' appears twice in the dataset")
        by_id[cap.meta.id] = cap
    below = {cid: layers_below(cap) if overlap_only else () for cid, cap in by_id.items()}
    for cid, ids in below.items():
        missing = [i for i in ids if i not in by_id]
        if missing:
            raise InputError(by_id[cid].path / "capture.json",
                             f"layer(s) below {', '.join(missing)} not among the captures "
                             f"given (needed to keep only the overlap)")
    _check_layer_order(below, by_id)
    bases = {i for ids in below.values() for i in ids}
    sims: dict[str, tuple[Gun, Trajectory, Calibration | ProfileFit | None]] = {}
    normals = {}
    for cid, cap in pbar(by_id.items(), total=len(by_id), desc="captures", unit="capture"):
        normals[cid] = estimate_normals(cap.post.points_m)
        sims[cid] = _simulation(cap, mode, normals[cid])
    if mode in PROFILE_MODES:
        fits = fit_profiles(list(by_id.values()), normals=[normals[c] for c in by_id],
                            exclude=fit_exclude, kappa=mode == "profile-gauss",
                            knots=RADIAL_KNOTS if mode == "profile-radial" else 0,
                            size=mode == "profile-size")
        sims = {cid: (f.gun, f.apply(by_id[cid].trajectory), f) for cid, f in fits.items()}
    parts: list[dict] = []
    infos: dict[str, CaptureRecord] = {}
    for cid, cap in by_id.items():
        gun, traj, calib = sims[cid]
        if cid in bases:
            # a gradient base (2-Na): single-base data, not a row of a layered dataset
            infos[cid] = CaptureRecord(path=str(cap.path), post_points=len(cap.post),
                                       gun=gun_to_dict(gun), base_of=tuple(
                                           sorted(c for c, ids in below.items() if cid in ids)))
        else:
            overlap = [(i, sims[i][0], sims[i][1]) for i in below[cid]]
            cols, infos[cid] = _capture_rows(cap, palette, gun, traj, normals[cid], overlap)
            parts.append(cols)
        # a capture the rig check changed (registered, re-exposed or averaged: spcp.ingest.rig)
        # records it; one left as it was records nothing, so such datasets keep their bytes
        rig = cap.rig.to_dict() if cap.rig is not None and cap.rig.changed else None
        infos[cid] = replace(infos[cid],
                             calibration=calib.to_dict() if calib is not None else None,
                             pooled_gun=gun_to_dict(calib.pooled_gun)
                             if isinstance(calib, ProfileFit) else None, rig=rig)
    if not parts:
        raise InputError(None, "no rows: every capture given lies below another one "
                               "(layers_below), and only the top layers make rows")
    merged = {k: np.concatenate([p[k] for p in parts]) for k in parts[0]}
    if len(merged["thickness_um"]) == 0:
        raise InputError(None, "no painted points to make rows of (every spray misses its "
                               "layers below)")
    thick = merged["thickness_um"]
    norm = Normalization(float(thick.min()), float(thick.max()))
    merged["thickness_norm"] = norm.normalize(thick)                    # Eq. 11
    merged["split"] = split_labels(len(thick), seed)
    df = pd.DataFrame({c: merged[c] for c in COLUMNS})
    for c in ("capture", "paint", "split"):
        df[c] = df[c].astype(str)
    # (only the profile modes are recorded: the other modes' datasets stay byte for byte what
    # they were)
    df.attrs["spcp"] = DatasetRecord(int(seed), infos,
                                     calibrate=mode if mode in PROFILE_MODES
                                     else None, overlap_only=bool(bases)).to_attrs()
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

    for col in COLUMNS:
        if df[col].dtype.kind in "fc":
            finite_array(df[col].to_numpy(), f"dataset column {col}", path)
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


def _check_rows(p: Path, df: pd.DataFrame, palette: Palette) -> None:
    """Refuse NaN, colors outside [0, 1] and paint classes the palette does not know."""
    numeric = ["x", "y", "z", "base_r", "base_g", "base_b", "thickness_um", "thickness_norm",
               "painted_r", "painted_g", "painted_b", "paint_class"]
    for col in numeric:
        try:
            v = df[col].to_numpy(dtype=np.float64)
        except (TypeError, ValueError):
            raise InputError(p, f"column {col} is not numeric") from None
        bad = ~np.isfinite(v)
        if bad.any():
            raise InputError(p, f"column {col}: {int(bad.sum())} NaN or infinite value(s) "
                                f"(row {int(np.argmax(bad))})")
        if col.startswith(("base_", "painted_")):
            out = (v < 0) | (v > 1)
            if out.any():
                i = int(np.argmax(out))
                raise InputError(p, f"column {col}: {int(out.sum())} color(s) outside [0, 1] "
                                    f"(row {i}: {v[i]:g})")
        if col == "thickness_um" and (v < 0).any():
            raise InputError(p, f"column thickness_um: negative thickness (row "
                                f"{int(np.argmax(v < 0))})")
        if col == "paint_class":
            codes = set(palette.paints.values())
            bad = ~np.isin(v, list(codes))
            if bad.any():
                i = int(np.argmax(bad))
                raise InputError(p, f"column paint_class: {v[i]:g} (row {i}) is not a class of "
                                    f"the dataset's palette")
    split = df["split"].astype(str)
    bad = ~split.isin(SPLITS)
    if bad.any():
        i = int(np.argmax(bad.to_numpy()))
        raise InputError(p, f"column split: {split.iloc[i]!r} (row {i}) is not one of "
                            f"{', '.join(SPLITS)}")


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
    if not p.exists():
        raise InputError(p, "no such file")
    if not p.is_file():
        raise InputError(p, "not a file, expected a dataset (.parquet)")
    try:
        with open(p, "rb"):
            pass
        table = pq.read_table(p)
    except pa.ArrowException as e:
        raise InputError(p, f"not a Parquet file ({clean(str(e))[:80]})") from None
    except OSError as e:
        raise InputError(p, f"cannot read ({describe_os_error(e)})") from None
    raw = (table.schema.metadata or {}).get(b"spcp")
    try:
        if raw is None or len(raw) > (16 << 20):
            raise ValueError("no metadata")
        meta = json.loads(raw)
        if meta.get("format") != FORMAT:
            raise ValueError(meta.get("format"))
        norm = Normalization.from_dict(meta["normalization"])

        palette = Palette(checked_paints(meta["palette"]["paints"], p))
    except (TypeError, ValueError, KeyError, AttributeError, RecursionError):
        raise InputError(p, f"not an spcp dataset (no valid '{FORMAT}' metadata)") from None
    if not (np.isfinite(norm.thickness_min_um) and np.isfinite(norm.thickness_max_um)
            and norm.thickness_min_um <= norm.thickness_max_um):
        raise InputError(p, f"normalization is not finite and ordered (min "
                            f"{norm.thickness_min_um!r}, max {norm.thickness_max_um!r} um)")
    missing = [c for c in COLUMNS if c not in table.column_names]
    if missing:
        raise InputError(p, f"dataset lacks columns {', '.join(missing)}")
    _check_captures_meta(p, meta.get("captures"))
    df = table.select(COLUMNS).to_pandas()
    _check_rows(p, df, palette)
    df.attrs["spcp"] = {k: v for k, v in meta.items()
                        if k not in ("format", "normalization", "palette")}
    return df, norm, palette


def _check_captures_meta(p: Path, caps: object) -> None:
    """The per-capture details a model takes from the dataset (``spcp train`` writes them to
    gun.json), checked by type and range: each capture's ``gun`` and ``pooled_gun`` a valid
    gun entry, its calibration's ``shift_m`` three finite numbers (m)."""
    if caps is None:
        return
    if not isinstance(caps, dict):
        raise InputError(p, f"metadata 'captures' must be an object, got {type(caps).__name__}")
    for cid, info in caps.items():
        if not isinstance(info, dict):
            raise InputError(p, f"metadata of capture {cid!r} must be an object")
        for key in ("gun", "pooled_gun"):
            if info.get(key) is not None:
                try:
                    gun_from_dict(info[key], source=p)
                except InputError as e:
                    raise InputError(p, f"metadata {key} of capture {cid!r}: {e.problem}") \
                        from None
        calib = info.get("calibration")
        if calib is None:
            continue
        shift = calib.get("shift_m") if isinstance(calib, dict) else calib
        if not isinstance(calib, dict) or (shift is not None and not (
                isinstance(shift, list) and len(shift) == 3
                and all(isinstance(v, (int, float)) and not isinstance(v, bool)
                        and -10 <= v <= 10 for v in shift))):  # (NaN fails the range too)
            raise InputError(p, f"metadata calibration of capture {cid!r}: shift_m must be "
                                f"3 finite numbers (m), got {shift!r}")
