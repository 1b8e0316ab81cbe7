"""The virtual spray booth: measured spectra, Kubelka-Munk paints, a true spray gun, a
D435i-like camera and the paper's protocols, writing ``spcp-capture/1`` folders + ``truth.npz``.

Modules: :mod:`~spcp.booth.spectra` (measured data, colorimetry), :mod:`~spcp.booth.paints`
(K, S, hiding), :mod:`~spcp.booth.render` (layers, Saunderson, sRGB),
:mod:`~spcp.booth.deposition` (the true gun), :mod:`~spcp.booth.sensor` (the camera),
:mod:`~spcp.booth.workpieces` (plate, lure), :mod:`~spcp.booth.protocols` (Tables 1-2,
Fig. 14), :mod:`~spcp.booth.generate` (running a protocol). See docs/booth.md.
"""
from spcp.booth.generate import DEFAULT_POINTS, write_group
from spcp.booth.paints import booth_paint, contrast_ratio, hiding_thickness_um, paint_from_spectrum
from spcp.booth.protocols import lure_workpiece, steps, table_1, table_2
from spcp.booth.render import render_srgb
from spcp.booth.truth import capture_noise_floor as noise_floor

__all__ = ["DEFAULT_POINTS", "noise_floor", "write_group", "booth_paint", "contrast_ratio",
           "hiding_thickness_um", "paint_from_spectrum", "lure_workpiece", "steps", "table_1",
           "table_2", "render_srgb"]
