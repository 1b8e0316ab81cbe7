"""The gun a model's thickness was simulated with, travelling with the model folder.

A model learned color against the thickness that one gun (after step b's coverage
calibration, when the dataset was calibrated) leaves on its captures. Predicting or
optimizing with another gun feeds it thicknesses it never learned, so the gun is part of the
model: ``spcp train`` writes ``gun.json`` into the model folder (:func:`write_model_gun`)
from the per-capture guns the dataset recorded, and ``spcp optimize`` / ``spcp predict`` (and
the editor, through :func:`resolve_gun`) use it unless ``--gun`` overrides it. There is no
silent default: a model without ``gun.json``, or whose captures were simulated with different
guns, needs ``--gun``.

``gun.json`` (format ``spcp-gun/1``)::

    {"format": "spcp-gun/1", "gun": {capture.json gun entry} or null (mixed),
     "captures": {capture id: gun entry, ...},
     "consensus": the median cone of the captures' guns (used with ``--gun consensus``),
     "shift_m": {capture id: [dx, dy, dz], ...},
     "pooled": {capture id: pooled gun entry, ...} (profile-calibrated datasets only)}

``shift_m`` holds the aim shift (m, camera frame) that step b (coverage or profile) found
for each capture the dataset calibrated: ``spcp predict`` of one of the model's captures (or
of its own trajectory) simulates with the trajectory shifted by it, as the dataset did
(:func:`capture_aim_shift`); a new trajectory gets no shift. Older files without the key
apply none.

A profile-calibrated dataset (``spcp.ingest.profile``) simulates each capture with its own fitted
flow, so its captures' guns differ by design; it also records per capture the *pooled* gun
(the shape its gun's captures share, at capture.json's rate), and then ``gun`` and
``consensus`` come from the pooled guns.
"""
from __future__ import annotations

import json
import os
from pathlib import Path

import numpy as np

from spcp._plumbing.errors import InputError
from spcp._plumbing.fileio import record_files, write_text
from spcp._plumbing.validate import number, read_json
from spcp.ingest.record import DatasetRecord
from spcp.physics.guns import (BetaGun, EllipticBetaGun, GaussianGun, Gun, gun_from_dict,
                               gun_to_dict, same_gun_entry)

GUN_FILE = "gun.json"
FORMAT = "spcp-gun/1"


def dataset_guns(dataset_attrs: DatasetRecord | dict | None) -> dict[str, dict]:
    """Capture id -> gun entry, as a dataset recorded them
    (:class:`~spcp.ingest.record.DatasetRecord`, or ``df.attrs["spcp"]``)."""
    caps = DatasetRecord.of(dataset_attrs).captures
    return {cid: dict(c.gun) for cid, c in caps.items() if c.gun}


def dataset_shifts(dataset_attrs: DatasetRecord | dict | None) -> dict[str, list[float]]:
    """Capture id -> aim shift (3,) m of the captures the dataset calibrated."""
    caps = DatasetRecord.of(dataset_attrs).captures
    return {cid: list(c.shift_m) for cid, c in caps.items() if c.shift_m is not None}


def pooled_guns(dataset_attrs: DatasetRecord | dict | None) -> dict[str, dict]:
    """Capture id -> the pooled gun a profile-calibrated dataset recorded (``pooled_gun``:
    the shape shared by the captures of one gun, at capture.json's rate); empty otherwise."""
    caps = DatasetRecord.of(dataset_attrs).captures
    return {cid: dict(c.pooled_gun) for cid, c in caps.items() if c.pooled_gun}


def common_gun(guns: dict[str, dict]) -> dict | None:
    """The one gun all captures share (the first capture's entry; entries calibrated at
    different heights count as one gun when they are the same cone, see
    :func:`spcp.physics.guns.gun_entry_key`),
    or None when they differ (or there is none)."""
    entries = list(guns.values())
    if not entries or any(not same_gun_entry(entries[0], g) for g in entries[1:]):
        return None
    return entries[0]


def consensus_gun(guns: dict[str, dict]) -> dict | None:
    """The median cone of several captures' guns (one model kind needed), calibrated at
    their median height: a single gun for a model whose captures' calibrations differ a
    little. Used only when asked for (``--gun consensus``)."""
    if not guns:
        return None
    parsed = [gun_from_dict(g, source="gun") for g in guns.values()]
    if len({type(g) for g in parsed}) != 1:
        return None
    h = float(np.median([g.height_m for g in parsed]))
    rate = float(np.median([g.rate_um_s * (g.height_m / h) ** 2 for g in parsed]))
    betas = [g for g in parsed if isinstance(g, BetaGun)]
    if len(betas) == len(parsed):
        return gun_to_dict(BetaGun(rate_um_s=rate, radius_m=float(np.median(
            [g.radius_m * h / g.height_m for g in betas])), height_m=h,
            beta=float(np.median([g.beta for g in betas]))))
    ellipses = [g for g in parsed if isinstance(g, EllipticBetaGun)]
    if len(ellipses) == len(parsed):
        if len({len(g.knots) for g in ellipses}) != 1:
            return None                       # measured radial factors of different sizes
        knots = tuple(float(v) for v in np.median([g.knots for g in ellipses], axis=0)) \
            if ellipses[0].knots else ()
        # The roll's mean direction modulo 180 deg (doubled angles), not a plain median.
        doubled = np.radians(2.0 * np.array([g.roll_deg for g in ellipses]))
        roll = 0.5 * float(np.degrees(np.arctan2(np.sin(doubled).mean(), np.cos(doubled).mean())))
        return gun_to_dict(EllipticBetaGun(
            rate_um_s=rate, radius_m=float(np.median([g.radius_m * h / g.height_m
                                                      for g in ellipses])),
            radius_minor_m=float(np.median([g.radius_minor_m * h / g.height_m
                                            for g in ellipses])),
            roll_deg=roll, height_m=h, beta=float(np.median([g.beta for g in ellipses])),
            kappa=float(np.median([g.kappa for g in ellipses])), knots=knots))
    gaussians = [g for g in parsed if isinstance(g, GaussianGun)]
    return gun_to_dict(GaussianGun(rate_um_s=rate, sigma_m=float(np.median(
        [g.sigma_m * h / g.height_m for g in gaussians])), height_m=h))


def write_model_gun(folder: str | os.PathLike, dataset_attrs: dict | None) -> dict:
    """Write ``gun.json`` into a model folder from the dataset's per-capture guns (the pooled
    guns when every capture has one: a profile-calibrated dataset).

    Returns:
        The written document.
    """
    guns = dataset_guns(dataset_attrs)
    pooled = pooled_guns(dataset_attrs)
    # The profile calibration fits per-spraying flows by design: the captures' guns differ,
    # and the model's gun is the pooled one (shape shared per gun, rate at capture.json's).
    shared = pooled if pooled and len(pooled) == len(guns) else guns
    doc = {"format": FORMAT, "gun": common_gun(shared), "captures": guns,
           "consensus": consensus_gun(shared),
           "shift_m": dataset_shifts(dataset_attrs)}
    if shared is pooled:
        doc["pooled"] = pooled
    write_text(Path(folder) / GUN_FILE, json.dumps(doc, indent=1, sort_keys=True) + "\n")
    record_files(folder, [GUN_FILE])  # a saved model folder's marker lists it too
    return doc


#: largest gun file read (gun.json of a model trained on thousands of captures is well under)
MAX_GUN_BYTES = 16 << 20


def _read_json(path: Path):
    """A gun JSON file through the checked reader: a FIFO, a device, a folder or a huge file
    is refused before anything is read (:func:`spcp._plumbing.validate.read_json`)."""
    return read_json(path, what="a JSON gun description", limit=MAX_GUN_BYTES)


def _shift(value, where: str, path: Path) -> list[float]:
    if not isinstance(value, list) or len(value) != 3:
        raise InputError(path, f"{where} must be 3 numbers (m), got {value!r}")
    return [number(v, where, path, lo=-10.0, hi=10.0, unit="m") for v in value]


def read_gun_doc(path: str | os.PathLike) -> dict:
    """A model's ``gun.json``, checked by type and range where its values are used.

    Returns:
        The document: ``gun`` and ``consensus`` an object or null, ``captures`` and
        ``pooled`` objects of capture id -> gun entry (each entry checked by
        :func:`spcp.physics.guns.gun_from_dict` when used), ``shift_m`` capture id -> 3
        finite numbers (m).

    Raises:
        InputError: naming the file and the bad key.
    """
    path = Path(path)
    doc = _read_json(path)
    if not isinstance(doc, dict) or doc.get("format") != FORMAT:
        raise InputError(path, f"not a {FORMAT} file")
    for key in ("gun", "consensus"):
        if doc.get(key) is not None and not isinstance(doc[key], dict):
            raise InputError(path, f"'{key}' must be a gun object or null, got "
                                   f"{type(doc[key]).__name__}")
    for key in ("captures", "pooled", "shift_m"):
        v = doc.get(key)
        if v is None:
            continue
        if not isinstance(v, dict):
            raise InputError(path, f"'{key}' must be an object of capture id -> entry, got "
                                   f"{type(v).__name__}")
        for cid, entry in v.items():
            if key == "shift_m":
                _shift(entry, f"shift_m of capture {cid!r}", path)
            elif not isinstance(entry, dict):
                raise InputError(path, f"'{key}' entry of capture {cid!r} must be a gun "
                                       f"object, got {type(entry).__name__}")
    return doc


def load_gun_file(arg: str | os.PathLike) -> Gun:
    """A gun from a JSON file holding a capture.json ``"gun"`` entry, a whole capture.json, a
    capture folder, or a model folder / its ``gun.json`` whose captures share one gun."""
    path = Path(arg)
    if path.is_dir():
        if not any(os.path.lexists(path / n) for n in ("capture.json", GUN_FILE)):
            raise InputError(path, f"a folder without capture.json or {GUN_FILE}; expected a "
                                   f"gun JSON file, a capture folder or a model folder")
        path = path / ("capture.json" if os.path.lexists(path / "capture.json") else GUN_FILE)
    data = _read_json(path)
    if isinstance(data, dict) and data.get("format") == FORMAT:
        data = read_gun_doc(path)
        if data.get("gun") is None:
            raise InputError(path, _mixed_problem(data))
        return gun_from_dict(data["gun"], source=path)
    if isinstance(data, dict) and "gun" in data:
        data = data["gun"]
    return gun_from_dict(data, source=path)


def _mixed_problem(doc: dict) -> str:
    caps = doc.get("captures") or {}
    if not caps:
        return "records no gun; name one"
    return (f"the model's {len(caps)} captures were simulated with different guns; name "
            f"one (a gun JSON, a capture folder, 'consensus' for their median cone, or "
            f"one of the capture ids: "
            f"{', '.join(sorted(caps)[:6])}{', ...' if len(caps) > 6 else ''})")


def resolve_gun(model_dir: str | os.PathLike, override: str | None = None
                ) -> Gun:
    """The gun to predict or optimize with for a model folder.

    Args:
        model_dir: the model folder.
        override: ``--gun``: a gun JSON, capture.json, capture folder or model folder, the
            id of one of the model's captures (its recorded gun), or ``consensus`` (the
            median cone of the model's captures' guns, :func:`consensus_gun`).

    Raises:
        InputError: no ``gun.json`` and no override; captures with different guns and no
            override; a bad override.
    """
    model_dir = Path(model_dir)
    path = model_dir / GUN_FILE
    if override is not None:
        if not os.path.lexists(override) and os.path.lexists(path):
            doc = read_gun_doc(path)
            caps = doc.get("captures") or {}
            if override in caps:
                return gun_from_dict(caps[override], source=f"{path} (capture {override})")
            if override == "consensus" and doc.get("consensus"):
                return gun_from_dict(doc["consensus"], source=f"{path} (consensus)")
        return load_gun_file(override)
    if not os.path.lexists(path):
        raise InputError("gun", f"{model_dir} has no {GUN_FILE} (the gun its dataset was "
                                f"simulated with; retrain with spcp train): name a gun")
    doc = read_gun_doc(path)
    if doc.get("gun") is None:
        raise InputError("gun", f"{path}: {_mixed_problem(doc)}")
    return gun_from_dict(doc["gun"], source=path)


def _same_trajectory(a, b) -> bool:
    return (a.t_s.shape == b.t_s.shape and np.array_equal(a.t_s, b.t_s)
            and np.array_equal(a.position_m, b.position_m)
            and np.array_equal(a.quat_wxyz, b.quat_wxyz) and np.array_equal(a.on, b.on))


def capture_aim_shift(model_dir: str | os.PathLike, capture, trajectory=None
                      ) -> np.ndarray | None:
    """The aim shift the model's dataset simulated this capture with, if it applies.

    It applies when the model's ``gun.json`` records a calibrated shift for the capture's id
    and the trajectory is the capture's own (``trajectory`` None, or equal to it row for
    row): the dataset then simulated the capture's thickness with the trajectory moved by it
    (:func:`spcp.ingest.dataset.dataset_simulation`), and so must a prediction of it. A new
    trajectory gets no shift (the calibration is of that capture's recorded path).

    Args:
        model_dir: the model folder.
        capture: a loaded :class:`spcp.ingest.capture.Capture` (matched by its id).
        trajectory: the :class:`spcp.physics.trajectory.Trajectory` to predict for, or None (the
            capture's own).

    Returns:
        (3,) float shift, m (camera frame), to add to every nozzle position once, or None
        (none recorded, a zero shift, or another trajectory).

    Raises:
        InputError: an unreadable ``gun.json``.
    """
    path = Path(model_dir) / GUN_FILE
    if not os.path.lexists(path):
        return None
    doc = read_gun_doc(path)  # shift_m checked there: 3 finite numbers per capture
    shift = (doc.get("shift_m") or {}).get(capture.meta.id)
    if shift is None:
        return None
    if trajectory is not None and not _same_trajectory(trajectory, capture.trajectory):
        return None
    out = np.asarray(shift, dtype=np.float64)
    return out if np.any(out != 0.0) else None
