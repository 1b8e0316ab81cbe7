"""A Kubelka-Munk-structured color model (kind ``km``): paint as a layer over the base.

SPCP-ANN maps (base color, normalized thickness, paint) through an MLP and interpolates
between the bases it saw. This kind carries the physics instead: its output is a
Kubelka-Munk layer (Eq. 1 with coth) of the paint over the base color, with learned optical
constants per paint and the raw film thickness (um; the stored ``Normalization`` only undoes
Eq. 11 of the feature column):

- ``space="rgb"``: per channel in linear sRGB (:func:`spcp.physics.color.srgb_to_linear`),
  a masstone R_inf and a scattering S (1/um) per paint and channel; K/S from R_inf.
- ``space="spectral"``: per wavelength (380-730 nm, 10 nm), the base's reflectance recovered
  from its linear sRGB with the basis of Mallett and Yuksel (2019,
  ``colour.recovery``), made to reproduce the base exactly (the basis times the inverse of
  its own 3x3 color), a masstone and scattering spectrum per paint, and back to sRGB through
  the CIE 1931 2 degree observer and D65. The recovered base can leave [0, 1]; the layer is
  computed over the clipped spectrum and the color is ``base + (layer(t) - layer(0))``.
- ``saunderson``: the reflectance under the surface, k1 = 0.04, k2 = 0.60 (a binder of
  refractive index 1.5: a physical prior, not the booth's truth), on both sides of the layer.
- ``correction="scale"``: a small MLP of (base, paint) scales each point's optical thickness
  S t by a factor in [e^-0.5, e^0.5]; ``correction="power"``: per paint an exponent gamma
  (in [e^-0.5, e^0.5]) bends the thickness, S t_ref (t / t_ref)^gamma (t_ref = 10 um), for a
  simulated film whose profile differs from the true one. Neither can move the color at
  t = 0 nor break monotonicity or saturation.

So the color is exactly the base at t = 0, moves monotonically (``rgb``: per channel) toward
the paint's masstone and saturates there as t grows, by construction: no thin-film blend is
needed and :meth:`KMModel.predict_painted` applies none, nor any clip at the training
maximum. Trained like the networks (:func:`spcp.models.fit.fit_network`, Adam, Eq. 23).
"""
from __future__ import annotations

import functools
import numpy as np
import torch
from torch import nn

from spcp.models.base import register
from spcp.models.features import features
from spcp.models.layers import mlp
from spcp.models.networks import TorchColorModel

#: Saunderson's constants for a binder of refractive index 1.5 (specular excluded)
K1, K2 = 0.04, 0.60
#: the spectral variant's wavelengths, nm
WAVELENGTHS_NM = np.arange(380.0, 731.0, 10.0)
SPACES = ("rgb", "spectral")
CORRECTIONS = ("none", "scale", "power")
#: the reference film of the ``power`` correction, um: S t_ref (t / t_ref)^gamma
T_REF_UM = 10.0
_EPS = 1e-6


@functools.lru_cache(maxsize=1)
def spectral_matrices() -> tuple[np.ndarray, np.ndarray]:
    """(3, W) reflectance -> linear sRGB under D65 (CIE 1931 2 deg, Y = 1 for R = 1), and
    (W, 3) linear sRGB -> reflectance (Mallett-Yuksel basis, corrected to round-trip)."""
    import colour  # deferred: colour-science

    cmfs = colour.MSDS_CMFS["CIE 1931 2 Degree Standard Observer"]
    d65 = colour.SDS_ILLUMINANTS["D65"]
    xbar = np.stack([np.interp(WAVELENGTHS_NM, cmfs.wavelengths, cmfs.values[:, j])
                     for j in range(3)], axis=1)
    e = np.interp(WAVELENGTHS_NM, d65.wavelengths, d65.values)
    w = xbar * e[:, None]
    w /= w[:, 1].sum()
    to_rgb = np.asarray(colour.models.RGB_COLOURSPACE_sRGB.matrix_XYZ_to_RGB) @ w.T
    basis = colour.recovery.MSDS_BASIS_FUNCTIONS_sRGB_MALLETT2019
    b = np.stack([np.interp(WAVELENGTHS_NM, basis.wavelengths, basis.values[:, j])
                  for j in range(3)], axis=1)
    b = b @ np.linalg.inv(to_rgb @ b)        # to_rgb @ b == identity
    return to_rgb, b


def _srgb_to_linear(c: torch.Tensor) -> torch.Tensor:
    c = c.clamp(0.0, 1.0)
    return torch.where(c <= 0.04045, c / 12.92, ((c + 0.055) / 1.055) ** 2.4)


def _linear_to_srgb(c: torch.Tensor) -> torch.Tensor:
    c = c.clamp(0.0, 1.0)
    return torch.where(c <= 0.0031308, 12.92 * c, 1.055 * c.clamp_min(1e-12) ** (1 / 2.4) - 0.055)


def _internal(r: torch.Tensor) -> torch.Tensor:
    return r / ((1.0 - K1) * (1.0 - K2) + K2 * r)


def _external(r: torch.Tensor) -> torch.Tensor:
    return (1.0 - K1) * (1.0 - K2) * r / (1.0 - K2 * r)


def km_layer(r_g: torch.Tensor, r_inf: torch.Tensor, sx: torch.Tensor) -> torch.Tensor:
    """Eq. 1 with coth (as :func:`spcp.physics.kubelka_munk.layer_reflectance`, in torch):
    reflectance of a layer of optical thickness S X over a background R_g; K/S from R_inf."""
    ks = (1.0 - r_inf) ** 2 / (2.0 * r_inf)
    a = 1.0 + ks
    b = torch.sqrt((a * a - 1.0).clamp_min(1e-12))
    th = torch.tanh(b * sx)
    return (th * (1.0 - r_g * a) + r_g * b) / (th * (a - r_g) + b)


class KMNet(nn.Module):
    """Features (B, 4 + C) -> (B, 3) sRGB: a Kubelka-Munk layer of the paint over the base."""

    t_min: torch.Tensor
    t_span: torch.Tensor
    to_rgb: torch.Tensor
    to_spec: torch.Tensor

    def __init__(self, n_classes: int, thickness_min_um: float, thickness_span_um: float, *,
                 space: str = "rgb", saunderson: bool = True, correction: str = "none",
                 width: int = 32):
        super().__init__()
        if space not in SPACES:
            raise ValueError(f"space must be one of {SPACES}, got {space!r}")
        if correction not in CORRECTIONS:
            raise ValueError(f"correction must be one of {CORRECTIONS}, got {correction!r}")
        self.space, self.saunderson, self.correction = space, bool(saunderson), correction
        bands = 3 if space == "rgb" else len(WAVELENGTHS_NM)
        # logit of the masstone (0.3 to start) and ln S (S = 0.1 / um to start)
        self.logit_r_inf = nn.Parameter(torch.full((n_classes, bands), -0.85))
        self.log_s = nn.Parameter(torch.full((n_classes, bands), float(np.log(0.1))))
        self.register_buffer("t_min", torch.tensor(float(thickness_min_um)))
        self.register_buffer("t_span", torch.tensor(float(thickness_span_um)))
        if space == "spectral":
            to_rgb, to_spec = spectral_matrices()
            self.register_buffer("to_rgb", torch.tensor(to_rgb, dtype=torch.float32))
            self.register_buffer("to_spec", torch.tensor(to_spec, dtype=torch.float32))
        if correction == "scale":
            last = nn.Linear(width, 1)      # starts at no correction
            nn.init.zeros_(last.weight)
            nn.init.zeros_(last.bias)
            self.corr = nn.Sequential(*mlp([3 + n_classes, width, width], nn.ReLU), last)
        if correction == "power":
            self.log_gamma = nn.Parameter(torch.zeros(n_classes, 1))

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        rgb, tn, cls = x[:, :3], x[:, 3:4], x[:, 4:]
        t = (self.t_min + tn * self.t_span).clamp_min(0.0)            # raw thickness, um
        r_inf = torch.sigmoid(cls @ self.logit_r_inf).clamp(_EPS, 1 - _EPS)
        if self.correction == "power":
            gamma = torch.exp(0.5 * torch.tanh(cls @ self.log_gamma))
            t = T_REF_UM * (t / T_REF_UM).clamp_min(1e-12) ** gamma
        sx = torch.exp(cls @ self.log_s) * t
        if self.correction == "scale":
            sx = sx * torch.exp(0.5 * torch.tanh(self.corr(torch.cat([rgb, cls], dim=1))))
        base = _srgb_to_linear(rgb)
        if self.space == "rgb":
            r_g = _internal(base) if self.saunderson else base
            r = km_layer(r_g, r_inf, sx)
            lin = _external(r) if self.saunderson else r
            return _linear_to_srgb(lin)
        spec = base @ self.to_spec.T                                  # (B, W)
        r_g = spec.clamp(0.0, 1.0 - 1e-4)
        r_g = _internal(r_g) if self.saunderson else r_g
        r0 = _external(r_g) if self.saunderson else r_g
        r = km_layer(r_g, r_inf, sx)
        r = _external(r) if self.saunderson else r
        lin = base + (r - r0) @ self.to_rgb.T
        return _linear_to_srgb(lin)


@register
class KMModel(TorchColorModel):
    """Kubelka-Munk layer over the base with learned optical constants (see the module)."""

    name = "km"
    # chosen on the validation captures and bases of group C (docs/models.md): the spectral
    # layer without Saunderson, no correction, Adam at 0.1 for 80 epochs
    DEFAULTS = {"space": "spectral", "saunderson": False, "correction": "none",
                "width": 32, "lr": 0.1, "lr_final": 0.01, "batch_size": 512, "epochs": 80}

    def build(self) -> nn.Module:
        norm = self.normalization
        t_min = 0.0 if norm is None else float(norm.thickness_min_um)
        span = 1.0 if norm is None else float(norm.thickness_max_um - norm.thickness_min_um)
        hp = self.hp
        return KMNet(self.n_classes, t_min, span if span > 0 else 1.0, space=str(hp["space"]),
                     saunderson=bool(hp["saunderson"]), correction=str(hp["correction"]),
                     width=int(hp["width"]))

    def predict_painted(self, base_rgb: np.ndarray, thickness_um: np.ndarray,
                        paint_class: int | np.ndarray) -> np.ndarray:
        """Painted color from the raw thickness (um): the layer itself, with no thin-film
        blend and no clip at the training maximum (the layer saturates by itself); points
        with thickness <= 0 keep their base color."""
        if self.normalization is None:
            raise ValueError(f"{self.name}: model has no thickness normalization")
        norm = self.normalization
        return self._paint_wet(base_rgb, thickness_um, paint_class, lambda base, t, cls: (
            self.predict(features(base, norm.normalize(t), cls, self.n_classes))))

    def optical_constants(self) -> dict[str, np.ndarray]:
        """Per paint class the learned masstone R_inf (linear, per band) and S (1/um)."""
        net = self.net
        assert isinstance(net, KMNet)
        with torch.no_grad():
            return {"r_inf": torch.sigmoid(net.logit_r_inf).numpy().astype(np.float64),
                    "s_per_um": torch.exp(net.log_s).numpy().astype(np.float64)}
