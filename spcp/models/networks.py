"""The three networks of Sec. 3 and Table 3: SPCP-ANN, a multi-hidden-layer MLP, and the
single-hidden-layer MLP whose size and learning rate particle swarm optimization picks.

SPCP-ANN (Fig. 10), for features ``[base rgb, thickness_norm, one-hot class]``:

    base    = MLP_relu(3 -> width -> width)(rgb)                    # Eq. 15-16, 18
    gate    = MLP_sigmoid(1 -> width -> width)(thickness)           # Eq. 17-18
    gated   = base * gate                                           # Eq. 19
    thick   = MLP_relu(1 -> width -> width)(thickness)
    x0      = relu(W [gated, thick, one-hot] + b)                   # Eq. 20, then to the trunk
    x_i     = MLP_relu(hidden -> hidden -> hidden)(x_{i-1}) + x_{i-1}   # Eq. 21, i = 1..blocks
    color   = W_out x_blocks + b_out                                # 3 values

The base color reaches the trunk only through the gate, so a closed gate (thick film)
removes its influence, as the paper's reading of K-M hiding says it should.
"""
from __future__ import annotations

from typing import Any

import numpy as np
import torch
from torch import nn

from spcp.models.base import ColorModel, register
from spcp.models.fit import fit_network
from spcp.models.layers import Residual, mlp, plain_mlp
from spcp.models.pso import search

#: the networks' learning rate at the last batch, as a fraction of ``lr`` (a cosine decay in
#: :func:`spcp.models.fit.fit_network`; 1.0 is the paper's constant rate)
LR_FINAL = 0.01

#: how a network sees the film (hyperparameter ``thickness_input``): ``"minmax"`` is Eq. 11's
#: min-max normalized thickness, the paper's input and the default; ``"log"`` is
#: ln(1 + t / s) / ln(1 + t_max / s) of the raw film t (um, recovered from Eq. 11 with the
#: dataset's normalization) at the scale s = ``thickness_scale_um``: also 0 at t = 0 and 1 at
#: the thickest training film, but it spreads the thin films where Kubelka-Munk's color moves
#: fastest, which min-max squeezes into the bottom few percent of the input
THICKNESS_INPUTS = ("minmax", "log")
#: the input hyperparameters every network kind takes (their defaults: the paper's input)
INPUT_DEFAULTS = {"thickness_input": "minmax", "thickness_scale_um": 1.0}
#: the kinds that take them
INPUT_KINDS = ("spcp-ann", "mlp", "mlp-pso")


def parse_thickness_input(text: str) -> dict:
    """The input hyperparameters of ``minmax``, ``log`` or ``log:S`` (S > 0 um; ``log`` is
    ``log:1``), as ``spcp train --thickness-input`` and the benchmarks take them.

    Raises:
        ValueError: anything else.
    """
    how, sep, scale = text.partition(":")
    if how == "minmax" and not sep:
        return {"thickness_input": "minmax"}
    try:
        s = float(scale) if sep else 1.0
    except ValueError:
        s = float("nan")
    if how != "log" or not (s > 0 and s < 1e6):
        raise ValueError(f"use minmax, log or log:S with S > 0 um, got {text!r}")
    return {"thickness_input": "log", "thickness_scale_um": s}


class SPCPANNNet(nn.Module):
    """The SPCP-ANN network (Fig. 10, Eq. 15-21); input (B, 4 + C), output (B, 3)."""

    def __init__(self, n_classes: int, width: int = 64, hidden: int = 124, blocks: int = 4,
                 block_layers: int = 2, branch_layers: int = 2):
        super().__init__()
        self.n_classes = n_classes
        self.base = mlp([3] + [width] * branch_layers, nn.ReLU)          # Eq. 15-16
        self.gate = mlp([1] + [width] * branch_layers, nn.Sigmoid)       # Eq. 17
        self.thick = mlp([1] + [width] * branch_layers, nn.ReLU)
        self.link = nn.Sequential(nn.Linear(2 * width + n_classes, hidden), nn.ReLU())
        self.trunk = nn.Sequential(*[Residual(hidden, block_layers) for _ in range(blocks)])
        self.out = nn.Linear(hidden, 3)

    def gate_values(self, x: torch.Tensor) -> torch.Tensor:
        """(B, width) gate in (0, 1) from the thickness column."""
        return self.gate(x[:, 3:4])

    def forward(self, x: torch.Tensor, gate_override: torch.Tensor | None = None
                ) -> torch.Tensor:
        rgb, t, cls = x[:, :3], x[:, 3:4], x[:, 4:]
        g = self.gate(t) if gate_override is None else gate_override
        gated = self.base(rgb) * g                                        # Eq. 19
        z = self.link(torch.cat([gated, self.thick(t), cls], dim=1))      # Eq. 20
        return self.out(self.trunk(z))                                   # Eq. 21


class TorchColorModel(ColorModel):
    """A torch network trained by :func:`spcp.models.fit.fit_network` (Adam, Eq. 22-23)."""

    def __init__(self, n_classes: int, **kwargs: Any):
        super().__init__(n_classes, **kwargs)
        if self.hp.get("thickness_input", "minmax") not in THICKNESS_INPUTS:
            raise ValueError(f"{self.name}: thickness_input must be one of "
                             f"{', '.join(THICKNESS_INPUTS)}, got {self.hp['thickness_input']!r}")
        scale = self.hp.get("thickness_scale_um", 1.0)
        if isinstance(scale, bool) or not isinstance(scale, (int, float)) or not scale > 0:
            raise ValueError(f"{self.name}: thickness_scale_um must be a number > 0, got "
                             f"{scale!r}")
        self.net: nn.Module = self.build()

    def _inputs(self, X: np.ndarray) -> np.ndarray:
        """The features as the network sees them: column 3 (Eq. 11's thickness) mapped by
        :data:`THICKNESS_INPUTS`'s ``log`` when the model asks for it, else ``X`` itself."""
        if self.hp.get("thickness_input", "minmax") == "minmax":
            return X
        n = self.normalization
        if n is None:
            raise ValueError(f"{self.name}: a log thickness input needs the dataset's "
                             f"normalization")
        s = float(self.hp["thickness_scale_um"])
        t_max = max(float(n.thickness_max_um), 0.0)
        t = n.thickness_min_um + X[:, 3].astype(np.float64) * (t_max - n.thickness_min_um)
        X = X.copy()
        X[:, 3] = np.log1p(np.clip(t, 0.0, None) / s) / max(np.log1p(t_max / s), 1e-12)
        return X

    def build(self) -> nn.Module:
        raise NotImplementedError

    @property
    def lr(self) -> float:
        return float(self.hp["lr"])

    def fit(self, X_train, Y_train, X_val, Y_val, *, epochs=None, seed=0) -> dict:
        epochs = int(self.hp["epochs"] if epochs is None else epochs)
        torch.manual_seed(int(seed))
        self.net = self.build()  # initial weights from the seed
        res = fit_network(self.net, self._inputs(X_train), Y_train, self._inputs(X_val), Y_val,
                          epochs=epochs,
                          lr=self.lr, lr_final=float(self.hp["lr_final"]),
                          batch_size=int(self.hp["batch_size"]), seed=seed, desc=self.name)
        self.fitted = True
        self.history = {**self.history, **res.to_dict(), "seed": int(seed),
                        "n_train": int(len(X_train)), "lr": self.lr}
        return self.history

    @torch.no_grad()
    def _predict(self, X: np.ndarray) -> np.ndarray:
        self.net.eval()
        X = self._inputs(X)
        out = [self.net(torch.from_numpy(X[s:s + 65536])).numpy()
               for s in range(0, X.shape[0], 65536)]
        return np.concatenate(out, axis=0).astype(np.float64) if out else np.zeros((0, 3))

    def _to_arrays(self) -> dict[str, np.ndarray]:
        return {k: v.detach().cpu().numpy() for k, v in self.net.state_dict().items()}

    def load_arrays(self, arrays: dict[str, np.ndarray]) -> None:
        self.net = self.build()
        # strict: names and shapes must match this architecture exactly
        self.net.load_state_dict({k: torch.from_numpy(np.ascontiguousarray(v, np.float32))
                                  for k, v in arrays.items()}, strict=True)
        self.net.eval()


@register
class SPCPANN(TorchColorModel):
    """SPCP-ANN (Sec. 3.2-3.3): gate control, vector link and residual blocks."""

    name = "spcp-ann"
    DEFAULTS = {"width": 64, "hidden": 124, "blocks": 4, "block_layers": 2,
                "branch_layers": 2, "lr": 1e-3, "lr_final": LR_FINAL, "batch_size": 512,
                "epochs": 40, **INPUT_DEFAULTS}

    def build(self) -> nn.Module:
        hp = self.hp
        return SPCPANNNet(self.n_classes, int(hp["width"]), int(hp["hidden"]), int(hp["blocks"]),
                          int(hp["block_layers"]), int(hp["branch_layers"]))


@register
class MultiLayerMLP(TorchColorModel):
    """Multi-hidden-layer MLP with about SPCP-ANN's parameter count (Table 3)."""

    name = "mlp"
    DEFAULTS = {"hidden": [194] * 5, "lr": 1e-3, "lr_final": LR_FINAL, "batch_size": 512,
                "epochs": 40, **INPUT_DEFAULTS}

    def build(self) -> nn.Module:
        return plain_mlp(self.n_features, [int(h) for h in self.hp["hidden"]])


@register
class PSOMLP(TorchColorModel):
    """Single-hidden-layer MLP; ``fit`` first searches hidden size and learning rate by PSO
    on the validation RMSE (:mod:`spcp.models.pso`), then trains the chosen network.

    ``hidden``/``lr`` given explicitly (e.g. when loading) skip the search.
    """

    name = "mlp-pso"
    DEFAULTS = {"hidden": None, "lr": None, "lr_final": LR_FINAL, "batch_size": 512,
                "epochs": 40,
                "hidden_range": [4, 256], "log10_lr_range": [-4.0, -1.0],
                "pso_pop": 8, "pso_generations": 5, "pso_epochs": 4, "pso_max_train": 20000,
                "pso_result": None, **INPUT_DEFAULTS}

    def build(self) -> nn.Module:
        h = self.hp["hidden"]
        return plain_mlp(self.n_features, [int(h) if h is not None else 1])

    @property
    def lr(self) -> float:
        return float(self.hp["lr"] if self.hp["lr"] is not None else 1e-3)

    def fit(self, X_train, Y_train, X_val, Y_val, *, epochs=None, seed=0) -> dict:
        if self.hp["hidden"] is None or self.hp["lr"] is None:
            found = search(lambda hidden: plain_mlp(self.n_features, [hidden]), self.hp,
                           self._inputs(X_train), Y_train, self._inputs(X_val), Y_val,
                           seed=seed)
            self.hp.update(hidden=found["hidden"], lr=found["lr"], pso_result=found)
        return super().fit(X_train, Y_train, X_val, Y_val, epochs=epochs, seed=seed)
