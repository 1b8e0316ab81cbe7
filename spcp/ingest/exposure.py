"""The post capture's exposure and white balance, fitted to the pre capture's (issue 21).

The paper assumes one exposure for both captures (its Assumption 2). A RealSense's auto
exposure and auto white balance re-adjust to the freshly painted scene, which changes every
color of the post capture by a few percent overall and per channel. Where the spray cannot
have reached, pre and post saw the same surface, so their colors there give the transform:
:func:`fit_exposure` fits it on such point pairs (``spcp.ingest.rig`` makes them), in linear
light, where exposure time and white balance act (the camera's gamma comes after them):

- ``"gain"``: one gain per channel, ``lin_pre = g * lin_post`` (3 parameters);
- ``"gain-offset"``: a gain and an offset per channel (6);
- ``"matrix"``: a 3x3 matrix (9).

A gain is identifiable from a single surface color, which is what an unpainted base coat
offers; offsets and cross terms need several colors, so they are fitted with priors
(:data:`PRIOR_SD`) that hold them near 0 where the colors say nothing.
The default, ``"gain"``, was chosen by measuring all three on the booth's real-rig captures
(docs/capture-format.md, benchmarks/bench_rig.py).

The transform is applied only when the gains differ from 1 beyond noise (chi-square of the
three gains above its 1e-4 tail) and by more than :data:`MIN_CHANGE`: a capture whose exposure
did not change is left exactly as it was.
"""
from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from spcp._plumbing.errors import InputError
from spcp.physics.color import linear_to_srgb, srgb_to_linear

MODELS = ("gain", "gain-offset", "matrix")
#: chosen by measurement on the booth's real-rig captures (docs/capture-format.md)
DEFAULT_MODEL = "gain"
#: fewer unreached point pairs than this: the exposure is not fitted
MIN_POINTS = 50
#: a gain must differ from 1 by more than this to be applied (0.2 %: half an 8-bit level)
MIN_CHANGE = 0.002
#: chi-square of the three gains, 1e-4 tail
CHI2_3_1E4 = 21.11
#: prior sds (linear light) of the models a single surface color cannot determine: a gain
#: (around 1) is left nearly free, an offset (a black level; a camera's barely moves) and a
#: cross term (white balance acts per channel) are held near 0
PRIOR_SD = {"gain": 0.5, "offset": 0.01, "cross": 0.02}
#: channel values at or beyond these (8-bit) are clipped and never fitted
CLIP_LOW, CLIP_HIGH = 1.5 / 255, 253.5 / 255


def _num(v) -> float:
    return float("nan") if v is None else float(v)


@dataclass(frozen=True)
class Exposure:
    """A linear-light color transform of the post capture onto the pre capture's exposure:
    ``lin_corrected = matrix @ lin_post + offset``.

    Attributes:
        model: ``"gain"``, ``"gain-offset"``, ``"matrix"`` (or ``"none"``: not fitted).
        matrix: (3, 3) applied matrix (identity when not applied).
        offset: (3,) applied offset, linear light.
        applied: False when the exposure did not change beyond noise (or was not fitted).
        gains: (3,) the per-channel gains fitted (whatever the model), applied or not.
        gain_se: (3,) their standard errors.
        points: unreached point pairs the fit used (after rejecting outliers).
        residual: RMS RGB distance (sRGB, [0, 1]) of the pairs after the fit.
        residual_before: the same before it.
        significance: chi-square of the gains against 1.
        warnings: what the report should say.
    """

    model: str
    matrix: np.ndarray
    offset: np.ndarray
    applied: bool
    gains: np.ndarray
    gain_se: np.ndarray
    points: int
    residual: float
    residual_before: float
    significance: float
    warnings: tuple[str, ...] = field(default_factory=tuple)

    def apply(self, colors: np.ndarray) -> np.ndarray:
        """(N, 3) sRGB colors in [0, 1] at the pre capture's exposure."""
        if not self.applied:
            return np.asarray(colors, dtype=np.float64)
        lin = srgb_to_linear(colors) @ self.matrix.T + self.offset
        return linear_to_srgb(lin)

    def to_dict(self) -> dict:
        return {"model": self.model, "applied": bool(self.applied),
                "matrix": np.asarray(self.matrix).tolist(),
                "offset": [float(x) for x in self.offset],
                "gains": [float(x) for x in self.gains],
                "gain_se": [float(x) for x in self.gain_se], "points": int(self.points),
                "residual": float(self.residual), "residual_before": float(self.residual_before),
                "significance": float(self.significance), "warnings": list(self.warnings)}

    @classmethod
    def from_dict(cls, d: dict) -> "Exposure":
        return cls(model=str(d["model"]), matrix=np.asarray(d["matrix"], dtype=np.float64),
                   offset=np.asarray(d["offset"], dtype=np.float64), applied=bool(d["applied"]),
                   gains=np.asarray(d["gains"], dtype=np.float64),
                   gain_se=np.asarray(d["gain_se"], dtype=np.float64), points=int(d["points"]),
                   residual=_num(d["residual"]), residual_before=_num(d["residual_before"]),
                   significance=_num(d["significance"]), warnings=tuple(d.get("warnings", ())))


def unchanged(warnings: tuple[str, ...] = (), points: int = 0) -> Exposure:
    """The exposure of a capture that was not corrected."""
    nan3 = np.full(3, np.nan)
    return Exposure("none", np.eye(3), np.zeros(3), False, nan3, nan3, points, float("nan"),
                    float("nan"), 0.0, warnings)


def _gains(a: np.ndarray, b: np.ndarray, w: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Per-channel gains g = sum(w a) / sum(w b) (w: (n, 3) per channel weights) and their
    delta-method standard errors."""
    sb = (w * b).sum(axis=0)
    g = (w * a).sum(axis=0) / np.maximum(sb, 1e-12)
    e = a - g * b
    se = np.sqrt((w ** 2 * e ** 2).sum(axis=0)) / np.maximum(sb, 1e-12)
    return g, se


def _with_prior(a: np.ndarray, b: np.ndarray, w: np.ndarray, model: str, sigma: float
                ) -> tuple[np.ndarray, np.ndarray]:
    """Weighted least squares of ``a = M b + o`` per channel, with priors toward M = I, o = 0,
    on the means of color bins.

    Regressed point by point, a cloud of one surface color would fit its slope to the noise
    of ``b`` (errors in both variables: the slope goes to 0, the offset takes the color); the
    means of pairs binned by their pre color (1/16 of the sRGB range) average that noise out,
    and within one color the priors decide what the data cannot.
    """
    pre_srgb = linear_to_srgb(a)
    key = np.floor(pre_srgb * 16).astype(np.int64) @ np.array([256, 16, 1])
    inv = np.unique(key, return_inverse=True)[1]
    wsum = np.bincount(inv, weights=w).astype(np.float64)
    ok = wsum > 0
    n = wsum[ok]
    am = np.column_stack([np.bincount(inv, weights=w * a[:, c]) for c in range(3)])[ok] / n[:, None]
    bm = np.column_stack([np.bincount(inv, weights=w * b[:, c]) for c in range(3)])[ok] / n[:, None]
    mat, off = np.eye(3), np.zeros(3)
    for c in range(3):
        if model == "gain-offset":
            x = np.column_stack([bm[:, c], np.ones(len(bm))])
            prior = np.array([1.0, 0.0])
            sd = np.array([PRIOR_SD["gain"], PRIOR_SD["offset"]])
        else:
            x = bm
            prior = np.eye(3)[c]
            sd = np.where(prior > 0, PRIOR_SD["gain"], PRIOR_SD["cross"])
        xtx = (x * n[:, None]).T @ x / sigma ** 2 + np.diag(1.0 / sd ** 2)
        xty = (x * n[:, None]).T @ am[:, c] / sigma ** 2 + prior / sd ** 2
        sol = np.linalg.solve(xtx, xty)
        if model == "gain-offset":
            mat[c, c], off[c] = sol
        else:
            mat[c] = sol
    return mat, off


def fit_exposure(pre_colors: np.ndarray, post_colors: np.ndarray, *, model: str = DEFAULT_MODEL
                 ) -> Exposure:
    """Fit the post exposure onto the pre exposure on pairs of the same unreached surface.

    Args:
        pre_colors: (n, 3) sRGB in [0, 1], pre points the spray cannot have reached.
        post_colors: (n, 3) sRGB in [0, 1], the post points on the same surface (after
            registration), in the same order.
        model: one of :data:`MODELS`.

    Returns:
        The :class:`Exposure`; not applied (identity) when the gains are 1 within noise or
        there are fewer than :data:`MIN_POINTS` usable pairs.

    Raises:
        InputError: an unknown model.
    """
    if model not in MODELS:
        raise InputError("exposure", f"must be one of {', '.join(MODELS)}, got {model!r}")
    pre = np.asarray(pre_colors, dtype=np.float64).reshape(-1, 3)
    post = np.asarray(post_colors, dtype=np.float64).reshape(-1, 3)
    # a channel clipped (at 0 or 255) in either capture says nothing about its gain; each
    # channel is fitted on its own unclipped pairs (a green surface has blue at 0)
    ok = (pre > CLIP_LOW) & (pre < CLIP_HIGH) & (post > CLIP_LOW) & (post < CLIP_HIGH)
    counts = ok.sum(axis=0)
    if counts.max() < MIN_POINTS:
        return unchanged((f"{int(counts.max())} unclipped point pairs where the spray cannot "
                          f"have reached (need {MIN_POINTS}): exposure not fitted",),
                         int(counts.max()))
    a, b = srgb_to_linear(pre), srgb_to_linear(post)
    w = ok.astype(np.float64)                        # (n, 3): per channel weights
    for _ in range(6):   # Tukey-reweighted: a missed fleck of paint or a glint is dropped
        g, se = _gains(a, b, w)
        e = np.abs(a - g * b)
        for c in range(3):
            sig = max(1.4826 * float(np.median(e[ok[:, c], c])) if counts[c] else 1.0, 1e-6)
            u = e[:, c] / (4.685 * sig)
            w[:, c] = np.where(ok[:, c] & (u < 1.0), (1.0 - u * u) ** 2, 0.0)
    g, se = _gains(a, b, w)
    fitted_ch = counts >= MIN_POINTS
    g = np.where(fitted_ch, g, 1.0)
    se = np.where(fitted_ch, se, np.inf)
    sigma = max(1.4826 * float(np.median(np.linalg.norm(a - g * b, axis=1))), 1e-6)
    rows = (w > 0).all(axis=1)
    chi2 = float(np.sum(((g - 1.0) / np.maximum(se, 1e-12)) ** 2))
    applied = chi2 > CHI2_3_1E4 and float(np.max(np.abs(g - 1.0))) > MIN_CHANGE
    warnings = []
    if model == "gain" or rows.sum() < MIN_POINTS:
        mat, off = np.diag(g), np.zeros(3)
        if model != "gain":
            warnings.append(f"{int(rows.sum())} pairs unclipped in every channel: the "
                            f"{model} model fell back to per-channel gains")
    else:
        mat, off = _with_prior(a[rows], b[rows], np.ones(int(rows.sum())), model, sigma)
    if not fitted_ch.all():
        warnings.append(f"channel(s) {', '.join('RGB'[c] for c in np.flatnonzero(~fitted_ch))} "
                        f"clipped at too many unreached points: gain kept at 1")
    keep = rows if rows.any() else (w > 0).any(axis=1)
    before = float(np.sqrt(np.mean(np.sum((pre[keep] - post[keep]) ** 2, axis=1))))
    fitted = linear_to_srgb(b[keep] @ mat.T + off)
    after = float(np.sqrt(np.mean(np.sum((pre[keep] - fitted) ** 2, axis=1))))
    if applied and float(np.max(np.abs(g - 1.0))) > 0.15:
        warnings.append(f"exposure changed by up to {100 * float(np.max(np.abs(g - 1))):.0f} % "
                        f"between pre and post: lock the camera's exposure and white balance")
    return Exposure(model=model, matrix=mat if applied else np.eye(3),
                    offset=off if applied else np.zeros(3), applied=bool(applied), gains=g,
                    gain_se=se, points=int(keep.sum()), residual=after, residual_before=before,
                    significance=chi2, warnings=tuple(warnings))
