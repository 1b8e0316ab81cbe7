"""What a dataset records of its captures (``df.attrs["spcp"]``, stored in the Parquet file's
metadata), as typed objects: :class:`DatasetRecord` of :class:`CaptureRecord` s.

:func:`spcp.ingest.dataset.build_dataset` writes one, :func:`spcp.ingest.dataset.read_dataset`
reads it back, and every reader (the model's ``gun.json``, the figures, the notes) takes it
through :meth:`DatasetRecord.of` rather than by string keys. The JSON form
(:meth:`DatasetRecord.to_attrs`) is the one the datasets have always had.
"""
from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any, Mapping

from spcp.physics.guns import Gun, gun_from_dict


@dataclass(frozen=True)
class CaptureRecord:
    """One capture of a dataset.

    Attributes:
        path: the capture folder it was read from.
        post_points: points of its post cloud; painted_points: rows it gave.
        gun: the gun entry its thickness was simulated with (capture.json's, or the
            calibrated one).
        calibration: the calibration's record (``Calibration.to_dict`` /
            ``ProfileFit.to_dict``), None without one.
        pooled_gun: the profile calibration's pooled gun (the shape shared by the captures of
            one gun, at capture.json's rate), None otherwise.
        base_of: for a gradient base of a layered dataset, the captures sprayed over it (it
            gives no rows); None otherwise.
        overlap: for a capture sprayed over others, its layers below and the points kept.
        rig: the rig check's record (:meth:`spcp.ingest.rig.RigCheck.to_dict`) for a capture
            it changed (registered, re-exposed or averaged over frames); None otherwise.
    """

    path: str | None = None
    post_points: int = 0
    painted_points: int = 0
    gun: dict[str, Any] | None = None
    calibration: dict[str, Any] | None = None
    pooled_gun: dict[str, Any] | None = None
    base_of: tuple[str, ...] | None = None
    overlap: dict[str, Any] | None = None
    rig: dict[str, Any] | None = None

    @property
    def shift_m(self) -> tuple[float, float, float] | None:
        """The calibrated aim shift (3,) m, None when the capture was not calibrated."""
        s = (self.calibration or {}).get("shift_m")
        return None if s is None else (float(s[0]), float(s[1]), float(s[2]))

    def simulated_gun(self, source: str) -> Gun | None:
        """The gun the dataset simulated this capture with (None if not recorded)."""
        return None if not self.gun else gun_from_dict(self.gun, source=source)

    @classmethod
    def from_dict(cls, d: Mapping[str, Any]) -> "CaptureRecord":
        base_of = d.get("base_of")
        return cls(path=d.get("path"), post_points=int(d.get("post_points", 0)),
                   painted_points=int(d.get("painted_points", 0)),
                   gun=dict(d["gun"]) if d.get("gun") else None,
                   calibration=dict(d["calibration"]) if d.get("calibration") else None,
                   pooled_gun=dict(d["pooled_gun"]) if d.get("pooled_gun") else None,
                   base_of=None if base_of is None else tuple(base_of),
                   overlap=dict(d["overlap"]) if d.get("overlap") else None,
                   rig=dict(d["rig"]) if d.get("rig") else None)

    def to_dict(self) -> dict[str, Any]:
        """The JSON form (keys absent where the dataset never wrote them)."""
        out: dict[str, Any] = {"path": self.path, "post_points": self.post_points,
                               "painted_points": self.painted_points, "gun": self.gun}
        if self.base_of is not None:
            out["base_of"] = list(self.base_of)
        if self.overlap is not None:
            out["overlap"] = self.overlap
        out["calibration"] = self.calibration
        if self.rig is not None:
            out["rig"] = self.rig
        if self.pooled_gun is not None:
            out["pooled_gun"] = self.pooled_gun
        return out


@dataclass(frozen=True)
class DatasetRecord:
    """A dataset's record of how it was built.

    Attributes:
        seed: the split's seed.
        captures: capture id -> its record, in the dataset's order.
        calibrate: ``"profile"`` for a profile-calibrated dataset, None otherwise (the
            other modes' datasets never recorded their mode).
        overlap_only: built as the paper's group B (only the layers' overlap).
    """

    seed: int = 0
    captures: dict[str, CaptureRecord] = field(default_factory=dict)
    calibrate: str | None = None
    overlap_only: bool = False

    @classmethod
    def of(cls, attrs: Mapping[str, Any] | "DatasetRecord" | None) -> "DatasetRecord":
        """The record of ``df.attrs["spcp"]`` (a dict, a record, or None: an empty one)."""
        if isinstance(attrs, DatasetRecord):
            return attrs
        attrs = attrs or {}
        caps = attrs.get("captures") or {}
        return cls(seed=int(attrs.get("seed", 0)),
                   captures={str(k): CaptureRecord.from_dict(v) for k, v in caps.items()},
                   calibrate=attrs.get("calibrate"),
                   overlap_only=bool(attrs.get("overlap_only", False)))

    def to_attrs(self) -> dict[str, Any]:
        """``df.attrs["spcp"]``: the form :func:`spcp.ingest.dataset.write_dataset` stores."""
        out: dict[str, Any] = {"seed": self.seed,
                               "captures": {k: v.to_dict() for k, v in self.captures.items()}}
        if self.calibrate is not None:
            out["calibrate"] = self.calibrate
        if self.overlap_only:
            out["overlap_only"] = True
        return out

    def calibrations(self) -> list[dict[str, Any]]:
        """The calibration records of the calibrated captures, in order."""
        return [c.calibration for c in self.captures.values() if c.calibration]
