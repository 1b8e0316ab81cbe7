"""What a real rig did to a capture, and ingest undoing what it can (issue 21).

:func:`check_capture` takes a loaded capture (its clouds already averaged over their frames,
:mod:`spcp.ingest.frames`) and, before any point of the post cloud is paired with the pre
cloud:

1. finds the pre points the spray cannot have reached: outside the nominal cone widened by
   half around the recorded trajectory (:func:`unreached`; less widening where that leaves
   too few, none where the spray covers everything);
2. registers the post cloud onto the pre cloud (:func:`spcp.ingest.registration.register_clouds`:
   surface, outline, and the color of the unreached points), keeping the identity below
   noise and refusing an untrustworthy alignment;
3. fits the post exposure onto the pre exposure on unreached point pairs
   (:func:`spcp.ingest.exposure.fit_exposure`) and applies it;
4. measures the noise: each cloud's depth noise from local plane fits, the color noise from
   the unreached pairs.

The result is the capture with its post cloud moved and recolored, and a :class:`RigCheck`
(``capture.rig``) for the rig report (:mod:`spcp.ingest.rig_report`). The trajectory is in
the pre cloud's frame (the part was sprayed where the pre capture saw it), so nothing else
moves. A capture that needed nothing comes back with the very same arrays.
"""
from __future__ import annotations

from dataclasses import dataclass, field, replace

import numpy as np
from scipy.spatial import cKDTree

from spcp._plumbing.errors import InputError
from spcp._plumbing.jsonable import finite_or_none
from spcp._plumbing.progress import pbar
from spcp.ingest.capture import Capture, find_frames
from spcp.ingest.clouds import Cloud
from spcp.ingest.coverage import STEP_M, footprint_radius_m
from spcp.ingest.exposure import DEFAULT_MODEL, MODELS, Exposure, fit_exposure, unchanged
from spcp.ingest.frames import FrameStats
from spcp.ingest.normals import estimate_normals
from spcp.ingest.registration import Registration, identity, register_clouds, surface_noise_m
from spcp.physics.spacing import point_spacing_m
from spcp.physics.trajectory import discretize

#: ``register``: align post onto pre ("auto": below noise the identity is kept) or not
REGISTER_MODES = ("auto", "none")
#: ``exposure``: a model of :data:`spcp.ingest.exposure.MODELS`, or "none"
EXPOSURE_MODES = (*MODELS, "none")
#: the nominal cone's radius is widened by these factors, in turn, until enough pre points
#: lie outside it (at least MIN_UNREACHED and this fraction of the cloud). Not less: on the
#: booth's crossed passes (group B) the points outside 1.1 R still showed the spray's fringe,
#: gains 0.5-1.8 % off 1 on captures whose exposure had not changed
WIDENING = (1.5, 1.25)
MIN_UNREACHED = 50
MIN_UNREACHED_FRACTION = 0.01


@dataclass(frozen=True)
class RigCheck:
    """One capture as the rig recorded it, and what ingest did about it.

    Attributes:
        capture: capture id.
        registration: post onto pre (:class:`~spcp.ingest.registration.Registration`).
        exposure: post exposure onto pre (:class:`~spcp.ingest.exposure.Exposure`).
        frames: per cloud (``"pre"``, ``"post"``) the frames averaged and their noise.
        depth_noise_m: per cloud the depth noise of the (averaged) cloud from local plane
            fits, m.
        color_noise: RGB noise per channel of one cloud, [0, 1]: the RMS difference of the
            unreached pairs after the exposure fit over sqrt(2) (NaN without pairs).
        unreached_points: pre points the spray cannot have reached.
        widening: the factor the nominal cone was widened by to find them (0: none found).
        warnings: what the report should say (the registration's and exposure's included).
    """

    capture: str
    registration: Registration
    exposure: Exposure
    frames: dict[str, FrameStats]
    depth_noise_m: dict[str, float]
    color_noise: float
    unreached_points: int
    widening: float
    warnings: tuple[str, ...] = field(default_factory=tuple)

    @property
    def changed(self) -> bool:
        """Whether the clouds differ from the files' single frames: registered, re-exposed
        or averaged over frames."""
        return bool(self.registration.applied or self.exposure.applied
                    or any(f.frames > 1 for f in self.frames.values()))

    def to_dict(self) -> dict:
        """Strict JSON: NaN (a value not measured) as None; :meth:`from_dict` reads it back."""
        return finite_or_none({"capture": self.capture,
                               "registration": self.registration.to_dict(),
                "exposure": self.exposure.to_dict(),
                "frames": {k: v.to_dict() for k, v in self.frames.items()},
                "depth_noise_m": {k: float(v) for k, v in self.depth_noise_m.items()},
                "color_noise": float(self.color_noise),
                "unreached_points": int(self.unreached_points),
                "widening": float(self.widening), "warnings": list(self.warnings)})

    @classmethod
    def from_dict(cls, d: dict) -> "RigCheck":
        return cls(capture=str(d["capture"]),
                   registration=Registration.from_dict(d["registration"]),
                   exposure=Exposure.from_dict(d["exposure"]),
                   frames={k: FrameStats.from_dict(v) for k, v in d["frames"].items()},
                   depth_noise_m={k: _num(v) for k, v in d["depth_noise_m"].items()},
                   color_noise=_num(d["color_noise"]),
                   unreached_points=int(d["unreached_points"]), widening=float(d["widening"]),
                   warnings=tuple(d.get("warnings", ())))


def _num(v) -> float:
    return float("nan") if v is None else float(v)


def check_modes(register: str, exposure: str) -> None:
    """Refuse unknown ``register`` / ``exposure`` modes (InputError naming the parameter)."""
    if register not in REGISTER_MODES:
        raise InputError("register", f"must be one of {', '.join(REGISTER_MODES)}, got "
                                     f"{register!r}")
    if exposure not in EXPOSURE_MODES:
        raise InputError("exposure", f"must be one of {', '.join(EXPOSURE_MODES)}, got "
                                     f"{exposure!r}")


def unreached(capture: Capture, normals: np.ndarray | None = None
              ) -> tuple[np.ndarray, float]:
    """Pre points the spray cannot have reached, and the widening that found them.

    A point is out of reach of the nominal cone widened by a factor w when no sample of the
    recorded trajectory sees it within ``w R`` (``spcp.ingest.coverage.footprint_radius_m``;
    R the capture.json gun's radius, its cut for a Gaussian gun, its major radius for an
    elliptic one). w runs through :data:`WIDENING` until enough points are out of reach.

    Returns:
        (N,) bool mask over the pre cloud, and w (0.0 and an empty mask when even the least
        widening leaves too few points).
    """
    pts = capture.pre.points_m
    normals = estimate_normals(pts) if normals is None else normals
    gun = capture.meta.gun
    samples = discretize(capture.trajectory, STEP_M)
    q = footprint_radius_m(pts, normals, samples, gun.height_m, np.zeros((1, 3)))[0]
    need = max(MIN_UNREACHED, int(MIN_UNREACHED_FRACTION * len(pts)))
    for w in WIDENING:
        mask = q > w * float(gun.radius_m)
        if int(mask.sum()) >= need:
            return mask, float(w)
    return np.zeros(len(pts), dtype=bool), 0.0


def check_capture(capture: Capture, *, register: str = "auto", exposure: str = DEFAULT_MODEL
                  ) -> Capture:
    """Register the post cloud onto the pre cloud and correct its exposure (see the module).

    Args:
        capture: a loaded capture (its ``frames`` say what averaging found).
        register: ``"auto"`` (align; below noise the identity is kept) or ``"none"``.
        exposure: a model of :data:`spcp.ingest.exposure.MODELS` or ``"none"``.

    Returns:
        The capture with its post cloud in the pre cloud's frame and exposure, and ``rig``
        set to the :class:`RigCheck`. Its arrays are the input's when nothing was applied.

    Raises:
        InputError: an unknown mode; an alignment that cannot be trusted (naming the post
            cloud's file).
    """
    check_modes(register, exposure)
    pre, post = capture.pre, capture.post
    pre_normals = estimate_normals(pre.points_m)
    free, widening = unreached(capture, pre_normals)
    warnings: list[str] = []
    if widening == 0.0:
        warnings.append("the spray may reach every pre point: registration by shape alone, "
                        "exposure not fitted")
    elif widening < WIDENING[0]:
        warnings.append(f"few points far from the spray: the unreached region is outside the "
                        f"nominal cone widened by {widening:g} only")
    noise = {"pre": surface_noise_m(pre.points_m), "post": surface_noise_m(post.points_m)}
    if register == "none":
        reg = identity(float(np.hypot(noise["pre"], noise["post"])),
                       ("not registered (register='none')",))
    else:
        reg = register_clouds(pre, post, pre_free=free, pre_normals=pre_normals,
                              source=_post_file(capture))
    points = reg.apply(post.points_m)
    pairs_pre, pairs_post = _pairs(pre, free, points)
    if exposure == "none":
        expo = unchanged(("not corrected (exposure='none')",), len(pairs_pre))
    elif widening == 0.0:
        expo = unchanged(("no pre point is out of the spray's reach: exposure not fitted",))
    else:
        expo = fit_exposure(pre.colors[pairs_pre], post.colors[pairs_post], model=exposure)
    colors = expo.apply(post.colors)
    color_noise = float("nan")
    if len(pairs_pre) >= 10:
        diff = pre.colors[pairs_pre] - colors[pairs_post]
        color_noise = float(np.sqrt(np.mean(diff ** 2)) / np.sqrt(2.0))
    frames = dict(capture.frames) if capture.frames else {}
    check = RigCheck(capture=capture.meta.id, registration=reg, exposure=expo, frames=frames,
                     depth_noise_m=noise, color_noise=color_noise,
                     unreached_points=int(free.sum()), widening=widening,
                     warnings=tuple(warnings) + reg.warnings + expo.warnings)
    new_post = post if (points is post.points_m and colors is post.colors) else \
        Cloud(np.ascontiguousarray(points), np.ascontiguousarray(colors))
    return replace(capture, post=new_post, rig=check)


def check_captures(captures: list[Capture], *, register: str = "auto",
                   exposure: str = DEFAULT_MODEL) -> list[Capture]:
    """:func:`check_capture` of each capture, with a progress bar."""
    check_modes(register, exposure)
    return [check_capture(c, register=register, exposure=exposure)
            for c in pbar(captures, total=len(captures), desc="rig check", unit="capture")]


def _post_file(capture: Capture) -> str:
    try:
        files = find_frames(capture.path, "post")
    except InputError:
        return str(capture.path / "post.ply")
    return str(files[0]) if len(files) == 1 else f"{files[0]} (and {len(files) - 1} frames)"


def unreached_pairs(capture: Capture, free: np.ndarray | None = None
                    ) -> tuple[np.ndarray, np.ndarray]:
    """Indices (pre, post) of the capture's post points whose nearest pre point is out of the
    spray's reach (``free``, default :func:`unreached`) and within two point spacings: the
    pairs the exposure is fitted on (the post cloud registered onto the pre cloud first)."""
    free = unreached(capture)[0] if free is None else free
    return _pairs(capture.pre, free, capture.post.points_m)


def _pairs(pre: Cloud, free: np.ndarray, post_points: np.ndarray
           ) -> tuple[np.ndarray, np.ndarray]:
    if not free.any():
        return np.zeros(0, dtype=np.int64), np.zeros(0, dtype=np.int64)
    spacing = point_spacing_m(pre.points_m)
    dist, j = cKDTree(pre.points_m).query(post_points)
    ok = (dist < 2.0 * max(spacing, 1e-9)) & free[j]
    return np.asarray(j[ok], dtype=np.int64), np.flatnonzero(ok)
