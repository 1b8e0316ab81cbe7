"""Network building blocks of Sec. 3 (Eq. 15-21): plain MLP stacks and the residual block.

Below the models: :mod:`spcp.models.networks` builds SPCP-ANN and the baselines from these, and
:mod:`spcp.models.pso` trains what it is handed.
"""
from __future__ import annotations

import torch
from torch import nn


def mlp(sizes: list[int], activation: type[nn.Module]) -> nn.Sequential:
    """Eq. 18: ``MLP(m, n, N, f)``, every layer ``f(W x + b)`` (Eq. 15)."""
    layers: list[nn.Module] = []
    for m, n in zip(sizes[:-1], sizes[1:]):
        layers += [nn.Linear(m, n), activation()]
    return nn.Sequential(*layers)


class Residual(nn.Module):
    """Eq. 21: ``x_i = MLP(x_{i-1}) + x_{i-1}``."""

    def __init__(self, width: int, layers: int):
        super().__init__()
        self.body = mlp([width] * (layers + 1), nn.ReLU)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return self.body(x) + x


def plain_mlp(n_features: int, hidden: list[int]) -> nn.Sequential:
    """ReLU hidden layers and a linear 3-value output (the baselines of Table 3)."""
    body = mlp([n_features] + list(hidden), nn.ReLU)
    return nn.Sequential(*body, nn.Linear(hidden[-1] if hidden else n_features, 3))
