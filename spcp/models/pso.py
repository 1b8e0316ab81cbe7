"""Particle swarm search of the single-hidden-layer MLP's hidden size and learning rate.

The paper tuned its single-hidden-layer baseline with PSO and ended near 1k parameters with a
learning rate of 0.0087 (Table 3). Here pymoo's PSO minimizes the validation RMSE (Eq. 24) of
short training runs over ``(hidden size, log10 lr)``. Each particle is one short training run,
so the budget (swarm size x generations x epochs on a training subsample) is kept small and
set through the model's hyperparameters (``pso_*``).
"""
from __future__ import annotations

from typing import Any, Callable

import numpy as np
import torch
from pymoo.algorithms.soo.nonconvex.pso import PSO
from pymoo.core.callback import Callback
from pymoo.core.problem import Problem
from pymoo.optimize import minimize
from torch import nn

from spcp._plumbing.progress import pbar
from spcp.models.fit import fit_network

#: what the search trains: hidden size -> a fresh network mapping (B, F) features to (B, 3)
Build = Callable[[int], nn.Module]


class _HiddenLrProblem(Problem):
    """x = (hidden size, log10 learning rate) -> best validation RMSE of a short run."""

    def __init__(self, build: Build, data: tuple, hp: dict[str, Any], seed: int):
        lo_h, hi_h = hp["hidden_range"]
        lo_lr, hi_lr = hp["log10_lr_range"]
        super().__init__(n_var=2, n_obj=1, xl=np.array([lo_h, lo_lr], float),
                         xu=np.array([hi_h, hi_lr], float))
        self.build, self.data, self.hp, self.seed = build, data, hp, seed
        self.trials: list[dict] = []
        self.cache: dict[tuple[int, float], float] = {}

    def _evaluate(self, X, out, *args, **kwargs):
        # Each particle trains its own network, so this loops over the swarm (not over points).
        F = np.empty(len(X))
        for i, (h, log_lr) in enumerate(X):
            hidden = int(round(h))
            lr = float(10.0 ** log_lr)
            key = (hidden, round(lr, 10))
            if key not in self.cache:
                torch.manual_seed(self.seed)
                net = self.build(hidden)
                res = fit_network(net, *self.data, epochs=int(self.hp["pso_epochs"]), lr=lr,
                                  lr_final=float(self.hp["lr_final"]),
                                  batch_size=int(self.hp["batch_size"]), seed=self.seed,
                                  desc=f"pso h={hidden}")
                if res.interrupted:  # Ctrl-C stops the whole search, not one trial
                    raise KeyboardInterrupt
                self.cache[key] = res.best_val_rmse
                self.trials.append({"hidden": hidden, "lr": lr, "val_rmse": res.best_val_rmse,
                                    "n_parameters": sum(p.numel() for p in net.parameters())})
            F[i] = self.cache[key]
        out["F"] = F[:, None]


class _Bar(Callback):
    def __init__(self, bar):
        super().__init__()
        self.bar = bar

    def notify(self, algorithm):
        self.bar.update(1)
        self.bar.set_postfix(best=f"{algorithm.opt[0].F[0]:.4f}")


def search(build: Build, hp: dict[str, Any], X_train: np.ndarray, Y_train: np.ndarray,
           X_val: np.ndarray, Y_val: np.ndarray, *, seed: int = 0) -> dict:
    """Search the hidden size and learning rate of the networks ``build`` makes.

    Args:
        build: hidden size -> a fresh network (the single-hidden-layer MLP of
            :class:`spcp.models.networks.PSOMLP`).
        hp: the model's hyperparameters (``hidden_range``, ``log10_lr_range``, ``batch_size``
            and the ``pso_*`` budget).
        X_train, Y_train, X_val, Y_val: features and colors of the two splits.
        seed: seeds the subsample, every short run and the swarm.

    The short runs train on a seeded random subsample of at most ``pso_max_train`` rows.

    Returns:
        ``{"hidden", "lr", "val_rmse", "n_parameters", "trials": [...], "pop", "generations",
        "epochs", "n_train"}``.
    """
    rng = np.random.default_rng(seed)
    n = len(X_train)
    take = np.sort(rng.choice(n, size=min(n, int(hp["pso_max_train"])), replace=False))
    data = (X_train[take], Y_train[take], X_val, Y_val)
    problem = _HiddenLrProblem(build, data, hp, seed)
    gens = int(hp["pso_generations"])
    bar = pbar(total=gens, desc="mlp-pso search", leave=False)
    try:
        res = minimize(problem, PSO(pop_size=int(hp["pso_pop"])), ("n_gen", gens), seed=seed,
                       callback=_Bar(bar), verbose=False)
    finally:
        bar.close()
    hidden = int(round(res.X[0]))
    lr = float(10.0 ** res.X[1])
    return {"hidden": hidden, "lr": lr, "val_rmse": float(res.F[0]),
            "n_parameters": sum(p.numel() for p in build(hidden).parameters()),
            "trials": problem.trials, "pop": int(hp["pso_pop"]), "generations": gens,
            "epochs": int(hp["pso_epochs"]), "n_train": int(len(take))}
