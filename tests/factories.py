"""Shared test factories: synthetic datasets, small fitted models and clouds.

Test modules import these (``from factories import ...``; tests/ is on ``sys.path`` through
conftest.py) instead of importing each other. Every factory is seeded.
"""
from __future__ import annotations

import functools
import math

import numpy as np
import pandas as pd

from spcp.ingest.palette import Palette
from spcp.ingest.schema import Normalization
from spcp.ingest.clouds import Cloud
from spcp.planning.case import Part, PathOptions, make_case
from spcp.planning.objective import Bounds

#: masstone sRGB of the first paints of the default palette (white, red, yellow, blue, green)
_MASS = np.array([[0.95, 0.95, 0.93], [0.80, 0.10, 0.10], [0.95, 0.85, 0.10],
                  [0.10, 0.20, 0.70], [0.10, 0.60, 0.20]])


def synthetic_dataset(n: int = 3000, seed: int = 0
                      ) -> tuple[pd.DataFrame, Normalization, Palette]:
    """A K-M-like stand-in for a booth dataset: the paint hides the base as the film thickens.

    painted = base * (1 - h) + masstone * h, h = 1 - exp(-t / 8 um), plus 1 % noise.
    """
    rng = np.random.default_rng(seed)
    paint = rng.choice([0, 1, 3, 4], size=n)
    base = np.clip(_MASS[rng.choice([0, 1, 3, 4], size=n)] + rng.normal(0, 0.03, (n, 3)), 0, 1)
    t_um = rng.uniform(0.5, 40.0, n)
    norm = Normalization(thickness_min_um=float(t_um.min()), thickness_max_um=float(t_um.max()))
    hide = (1.0 - np.exp(-t_um / 8.0))[:, None]
    painted = np.clip(base * (1 - hide) + _MASS[paint] * hide + rng.normal(0, 0.01, (n, 3)), 0, 1)
    split = rng.choice(["train", "val", "test"], p=[0.8, 0.1, 0.1], size=n)
    pal = Palette()
    df = pd.DataFrame({
        "capture": "synthetic", "x": rng.normal(size=n), "y": rng.normal(size=n), "z": 0.5,
        "base_r": base[:, 0], "base_g": base[:, 1], "base_b": base[:, 2], "thickness_um": t_um,
        "thickness_norm": norm.normalize(t_um), "paint": [pal.name(c) for c in paint],
        "paint_class": paint, "painted_r": painted[:, 0], "painted_g": painted[:, 1],
        "painted_b": painted[:, 2], "split": split})
    return df, norm, pal


#: Kubelka-Munk masstone reflectances (per RGB channel) of the synthetic paints
MASSTONE = {"green": (0.10, 0.45, 0.12), "blue": (0.08, 0.12, 0.55)}
T_MAX_UM = 40.0


def km_rows(n: int, seed: int):
    """A K-M-like dataset: random bases, one layer of green or blue, and some blue over green.

    Returns (base (M, 3), thickness_um (M,), paint code (M,), painted (M, 3)).
    """
    from spcp.physics.kubelka_munk import ks_from_r_inf, layer_reflectance

    pal = Palette()
    rng = np.random.default_rng(seed)
    s = 0.12  # scattering, 1/um: hiding within about 20 um

    def paint(name, base, t):
        r_inf = np.asarray(MASSTONE[name])
        return layer_reflectance(ks_from_r_inf(r_inf) * s, s, t[:, None], base)

    base = rng.uniform(0.35, 0.98, (n, 3))
    t = T_MAX_UM * rng.random(n) ** 1.5
    t[: n // 6] = 0.5 * rng.random(n // 6)  # thin films: the model must start at the base
    names = rng.choice(["green", "blue"], n)
    out = np.where((names == "green")[:, None], paint("green", base, t), paint("blue", base, t))
    # blue over green-over-base, the second pass of a two-paint case
    m = n // 3
    t1 = T_MAX_UM * rng.random(m) ** 1.5
    b2 = paint("green", base[:m], t1)
    t2 = T_MAX_UM * rng.random(m) ** 1.5
    base = np.vstack([base, b2])
    t = np.concatenate([t, t2])
    codes = np.concatenate([[pal.code(x) for x in names], np.full(m, pal.code("blue"))])
    out = np.vstack([out, paint("blue", b2, t2)])
    return base, t, codes, out


@functools.lru_cache(maxsize=None)
def km_model():
    """A small MLP trained (through the models API) on :func:`km_rows`; cached per process."""
    from spcp.models.features import features
    from spcp.models.registry import make_model

    base, t, codes, y = km_rows(4000, seed=0)
    norm = Normalization(0.0, T_MAX_UM)
    pal = Palette()
    X = features(base, norm.normalize(t), codes, pal.n_classes)
    model = make_model("mlp", pal.n_classes, normalization=norm, palette=pal,
                       hidden=[64, 64], lr=3e-3, batch_size=128)
    n_val = len(X) // 8
    from spcp._plumbing import progress
    progress.set_enabled(False)  # no training bar in the test log
    try:
        model.fit(X[n_val:], y[n_val:].astype(np.float32), X[:n_val],
                  y[:n_val].astype(np.float32), epochs=40, seed=0)
    finally:
        progress.set_enabled(None)
    return model


def dome(n: int = 3000, seed: int = 0) -> tuple[np.ndarray, np.ndarray]:
    """The camera-facing half of an elongated ellipsoid (12 x 4 x 3 cm) at 0.3 m, with its
    outward normals: a lure-like curved surface."""
    rng = np.random.default_rng(seed)
    axes = np.array([0.06, 0.02, 0.015])
    v = rng.normal(size=(4 * n, 3))
    v /= np.linalg.norm(v, axis=1, keepdims=True)
    v = v[v[:, 2] < -0.05][:n]
    p = np.array([0.0, 0.0, 0.3]) + v * axes
    nrm = v / axes ** 2
    return p, nrm / np.linalg.norm(nrm, axis=1, keepdims=True)


def linear_model(n: int = 3000, classes: tuple[int, ...] = (1, 3)):
    """A fitted "lr" model of a linear-in-hiding color law over the given paint classes
    (default red and blue): fast and exact enough for the editor's and the optimizer's tests."""
    from spcp.models.features import features
    from spcp.models.registry import make_model

    rng = np.random.default_rng(0)
    pal = Palette()
    n = 3000
    base = rng.uniform(0.2, 0.9, (n, 3))
    t = rng.uniform(0.0, 1.0, n)
    cls = rng.choice(list(classes), n)
    paint = np.array([[0.9, 0.9, 0.9], [0.8, 0.1, 0.1], [0.9, 0.8, 0.1], [0.1, 0.2, 0.8],
                      [0.1, 0.6, 0.2]])
    a = (1.0 - np.exp(-3.0 * t))[:, None]
    y = base * (1.0 - a) + paint[cls] * a
    X = features(base, t, cls, pal.n_classes)
    m = make_model("lr", pal.n_classes, normalization=Normalization(0.0, 40.0), palette=pal)
    n_train = 4 * n // 5
    m.fit(X[:n_train], y[:n_train], X[n_train:], y[n_train:])
    return m


#: tiny settings so every kind fits in well under a second
FAST_HP: dict[str, dict] = {
    "spcp-ann": {"width": 8, "hidden": 16, "blocks": 2},
    "mlp": {"hidden": [16, 16]},
    "mlp-pso": {"pso_pop": 3, "pso_generations": 2, "pso_epochs": 1, "hidden_range": [4, 24]},
    "lr": {},
    "adaboost": {"n_estimators": 5},
    "rf": {"n_estimators": 4, "max_depth": 4},
    "svr": {"max_train": 300},
    "km": {"lr": 0.1},
}


def fit_every_kind(df: pd.DataFrame, norm: Normalization, palette: Palette) -> dict:
    """Each model kind fitted on a dataset's train/val rows with
    :data:`FAST_HP` (2 epochs, seed 0): kind -> fitted model."""
    from spcp.models.features import split_arrays
    from spcp.models.protocol import MODEL_KINDS
    from spcp.models.registry import make_model

    arrays = split_arrays(df, palette.n_classes)
    out = {}
    for kind in MODEL_KINDS:
        m = make_model(kind, palette.n_classes, normalization=norm, palette=palette,
                       **FAST_HP[kind])
        m.fit(*arrays["train"], *arrays["val"], epochs=2, seed=0)
        out[kind] = m
    return out


#: the dome cases of the optimizer tests (:func:`dome_case`): control points per pass, bounds
OPT_K = 8
OPT_BOUNDS = Bounds(height_m=(0.06, 0.16), speed_m_s=(0.04, 0.3))


def opt_gun():
    """The nominal gun of :func:`dome_case`."""
    from spcp.physics.guns import BetaGun

    return BetaGun(rate_um_s=60.0, radius_m=0.012, height_m=0.10)


def _dome_base(n: int) -> np.ndarray:
    rng = np.random.default_rng(5)
    return np.clip(np.array([0.85, 0.82, 0.75]) + 0.01 * rng.standard_normal((n, 3)), 0, 1)


def _dome_x_true(obj) -> np.ndarray:
    """The known trajectory that painted the sample: slow, gun on over the first 30 %."""
    x = []
    for p in obj.passes:
        k = p.path.n_control
        conf = (np.arange(k) < 0.3 * k).astype(float)
        x.append(np.concatenate([np.full(k, 0.09), np.full(k, 0.06), conf]))
    return np.concatenate(x)


@functools.lru_cache(maxsize=None)
def dome_case(paints: tuple[str, ...] = ("green",), n: int = 1500):
    """A curved part, a sample painted by :func:`_x_true` (through the same model and gun),
    and the case set up from the slicing raster, gun on everywhere."""
    p, nrm = dome(n)
    base = _dome_base(n)
    model = km_model()
    kw = dict(bounds=OPT_BOUNDS, path=PathOptions(n_control=OPT_K, spacing_m=0.012),
              show_progress=False)
    part = Part(p, nrm, base)
    blank = make_case(model, part, Cloud(p, base), list(paints), opt_gun(), **kw)
    x_true = _dome_x_true(blank.objective)
    t_true, c_true, _ = blank.objective.simulate(x_true[None])
    case = make_case(model, part, Cloud(p, c_true[0].astype(float)), list(paints), opt_gun(),
                     **kw)
    return case, x_true, t_true[:, 0].sum(axis=0)


def tilted_plate(gun, distance_m, tilt_deg, spacing_m):
    """Grid on a plane crossing the gun axis at ``distance_m``, tilted about x, covering the
    cone's footprint (any gun with ``tan_half_angle``). Returns points (N, 3), unit normals
    toward the gun, area per point."""
    phi = math.radians(tilt_deg)
    n = np.array([0.0, math.sin(phi), math.cos(phi)])       # away from the gun
    c0 = np.array([0.0, 0.0, distance_m])
    e_u, e_v = np.array([1.0, 0.0, 0.0]), np.array([0.0, math.cos(phi), -math.sin(phi)])
    alpha = math.atan(gun.tan_half_angle)
    psi = np.linspace(0, 2 * np.pi, 721)
    rays = np.c_[np.sin(alpha) * np.cos(psi), np.sin(alpha) * np.sin(psi),
                 np.full_like(psi, np.cos(alpha))]
    hits = rays * (c0 @ n / (rays @ n))[:, None] - c0
    u, v = hits @ e_u, hits @ e_v
    gu = np.arange(u.min() - 3 * spacing_m, u.max() + 3 * spacing_m, spacing_m)
    gv = np.arange(v.min() - 3 * spacing_m, v.max() + 3 * spacing_m, spacing_m)
    uu, vv = np.meshgrid(gu, gv, indexing="ij")
    pts = c0 + uu.reshape(-1, 1) * e_u + vv.reshape(-1, 1) * e_v
    return pts, np.tile(-n, (pts.shape[0], 1)), spacing_m ** 2
