"""The rig report: per capture, what the rig did and what ingest undid (issue 21).

One row per capture (:func:`report_rows`): the frames averaged and the depth noise left, the
registration (the motion of the post cloud onto the pre cloud, its residual against the
clouds' noise, whether it was applied), the exposure gains, the color noise, the calibration's
fit, and the warnings. ``spcp ingest`` prints :func:`rig_table` and writes
:func:`write_rig_report`'s ``<dataset>.rig.json`` (everything, ``spcp-rig-report/1``) and
``<dataset>.rig.md`` beside the dataset.
"""
from __future__ import annotations

import json
import math
import os
from pathlib import Path

import numpy as np

from spcp._plumbing.fileio import write_text
from spcp._plumbing.jsonable import finite_or_none, jsonable
from spcp._plumbing.validate import output_file
from spcp.ingest.capture import Capture
from spcp.ingest.registration import rotation_angle_deg
from spcp.ingest.rig import RigCheck

FORMAT = "spcp-rig-report/1"


def _motion(check: RigCheck, center_m: np.ndarray) -> tuple[float, np.ndarray]:
    """The estimate's angle (deg) and the displacement of the pre cloud's center, m."""
    reg = check.registration
    rot, trans = reg.estimate_rotation, reg.estimate_translation_m
    return rotation_angle_deg(rot), rot @ center_m + trans - center_m


def _calibration(info: dict | None) -> str:
    c = (info or {}).get("calibration")
    if not c:
        return "-"
    if c.get("mode") == "profile":
        return f"residual {c['residual_after']:.4f}, IoU {c['iou_after']:.2f}"
    return f"IoU {c['iou_after']:.2f}"


def report_rows(captures: list[Capture], dataset_attrs: dict | None = None) -> list[dict]:
    """One plain row per checked capture (``capture.rig`` set by
    :func:`spcp.ingest.rig.check_capture`), with the dataset's calibration when given."""
    infos = (dataset_attrs or {}).get("captures") or {}
    rows = []
    for cap in captures:
        check = cap.rig
        if not isinstance(check, RigCheck):
            continue
        reg, expo = check.registration, check.exposure
        angle, shift = _motion(check, cap.pre.points_m.mean(axis=0))
        post = check.frames.get("post")
        rows.append({
            "capture": check.capture,
            "frames": f"{check.frames['pre'].frames}/{post.frames}" if post else "1/1",
            "depth_noise_mm": 1e3 * check.depth_noise_m["post"],
            "motion": (f"{angle:.2f} deg, {1e3 * float(np.linalg.norm(shift)):.2f} mm"
                       if reg.method != "none" else "not registered"),
            "registered": "yes" if reg.applied else "no (below noise)" if reg.method != "none"
            else "no",
            "residual_mm": (f"{1e3 * reg.residual_before_m:.3f} -> {1e3 * reg.residual_m:.3f}"
                            if math.isfinite(reg.residual_m) else "-"),
            "noise_mm": 1e3 * reg.noise_m,
            "gains": ("-" if not np.isfinite(expo.gains).all()
                      else " ".join(f"{g:.3f}" for g in expo.gains)),
            "exposure": "corrected" if expo.applied else "kept",
            "color_noise_8bit": 255.0 * check.color_noise,
            "calibration": _calibration(infos.get(check.capture)),
            "warnings": list(check.warnings),
        })
    return rows


def rig_table(rows: list[dict]) -> str:
    """A short fixed-width table of :func:`report_rows` (one line per capture, then the
    warnings)."""
    head = ("capture", "frames", "moved (found)", "applied", "residual mm", "gains R G B",
            "exposure", "noise mm / 8-bit", "calibration")
    lines = [[r["capture"], r["frames"], r["motion"], r["registered"], r["residual_mm"],
              r["gains"], r["exposure"],
              f"{r['depth_noise_mm']:.3f} / {r['color_noise_8bit']:.2f}", r["calibration"]]
             for r in rows]
    width = [max(len(h), *(len(str(x[i])) for x in lines)) if lines else len(h)
             for i, h in enumerate(head)]
    out = ["  ".join(h.ljust(w) for h, w in zip(head, width))]
    out += ["  ".join(str(x).ljust(w) for x, w in zip(line, width)) for line in lines]
    for r in rows:
        out += [f"warning {r['capture']}: {w}" for w in r["warnings"]]
    return "\n".join(line.rstrip() for line in out)


def rig_markdown(rows: list[dict]) -> str:
    """The report as Markdown: the table, the warnings, and what the columns mean."""
    cols = ("capture", "frames", "motion", "registered", "residual_mm", "noise_mm", "gains",
            "exposure", "depth_noise_mm", "color_noise_8bit", "calibration")
    head = ("capture", "frames pre/post", "motion found (angle, center)", "applied",
            "residual mm (before -> after)", "clouds' depth noise mm", "exposure gains R G B",
            "exposure", "post depth noise mm", "color noise (8-bit)", "calibration fit")

    def cell(v) -> str:
        return f"{v:.3f}" if isinstance(v, float) else str(v)

    lines = ["# Rig report", "",
             "| " + " | ".join(head) + " |", "|" + " --- |" * len(head)]
    lines += ["| " + " | ".join(cell(r[c]) for c in cols) + " |" for r in rows]
    warned = [(r["capture"], w) for r in rows for w in r["warnings"]]
    if warned:
        lines += ["", "## Warnings", ""] + [f"- {c}: {w}" for c, w in warned]
    lines += ["", "What the columns mean (docs/capture-format.md, 'Real rigs'):", "",
              "- motion found: the rigid motion that carries the post cloud onto the pre cloud "
              "(its angle, and how far it moves the pre cloud's center); applied: 'no (below "
              "noise)' when it is within the clouds' noise, and the capture is left as it was;",
              "- residual: RMS point-to-plane distance before and after, against the clouds' own "
              "depth noise (an alignment that leaves more than 3x that is refused);",
              "- exposure gains: the linear-light gains that carry the post colors onto the pre "
              "exposure, fitted where the spray cannot have reached; 'kept' when they are 1 "
              "within noise;",
              "- noise: depth noise of the post cloud after averaging its frames (local plane "
              "fits) and color noise of one cloud (unreached pre/post pairs after the exposure "
              "fit), 8-bit levels;",
              "- calibration fit: the spray-profile calibration's color residual and IoU (or the "
              "coverage fit's IoU)."]
    return "\n".join(lines) + "\n"


def report_paths(dataset_path: str | os.PathLike) -> tuple[Path, Path]:
    """``<dataset stem>.rig.json`` and ``<dataset stem>.rig.md`` beside the dataset."""
    p = Path(dataset_path)
    return p.with_name(p.stem + ".rig.json"), p.with_name(p.stem + ".rig.md")


def write_rig_report(dataset_path: str | os.PathLike, captures: list[Capture],
                     dataset_attrs: dict | None = None) -> tuple[Path, Path]:
    """Write the rig report beside the dataset (atomically; :func:`report_paths`).

    Returns:
        The JSON and Markdown paths.
    """
    rows = report_rows(captures, dataset_attrs)
    doc = {"format": FORMAT, "dataset": str(dataset_path), "rows": rows,
           "captures": {c.rig.capture: c.rig.to_dict() for c in captures
                        if isinstance(c.rig, RigCheck)}}
    js, md = report_paths(dataset_path)
    for p in (js, md):
        output_file(p)
    write_text(js, json.dumps(finite_or_none(doc), indent=1, default=jsonable,
                              allow_nan=False) + "\n")
    write_text(md, rig_markdown(rows))
    return js, md
