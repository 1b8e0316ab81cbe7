"""The mini-batch Adam loop the networks are fitted with (the layer below the models).

The loop keeps the whole training set as one tensor on the device and draws mini-batches by
slicing a seeded index permutation, so an epoch costs one Python step per batch, none per
sample. The validation RMSE (Eq. 24) is recorded after every epoch (Fig. 13) and the weights of
the best epoch are restored at the end. Ctrl-C stops training between batches and keeps the
best weights so far (``interrupted`` in the result).
"""
from __future__ import annotations

import copy
import math
import os
import time
from dataclasses import asdict, dataclass, field

import numpy as np
import torch

from spcp._plumbing.progress import pbar


@dataclass
class TrainResult:
    """What happened during training (JSON-friendly through ``asdict``).

    ``val_rmse[k]`` is the validation RMSE (Eq. 24) after epoch ``k + 1``; ``train_loss[k]`` the
    mean Eq. 23 loss over that epoch's batches. ``best_epoch`` is 1-based.
    """

    val_rmse: list[float] = field(default_factory=list)
    train_loss: list[float] = field(default_factory=list)
    best_epoch: int = 0
    best_val_rmse: float = math.inf
    epochs_run: int = 0
    interrupted: bool = False
    seconds: float = 0.0
    samples_per_s: float = 0.0

    def to_dict(self) -> dict:
        return asdict(self)


def configure_threads() -> None:
    """Make torch use ``OMP_NUM_THREADS`` intra-op threads when that variable is set."""
    n = os.environ.get("OMP_NUM_THREADS")
    if n and n.isdigit() and int(n) > 0 and torch.get_num_threads() != int(n):
        torch.set_num_threads(int(n))


def default_device() -> torch.device:
    """CUDA when present, else CPU."""
    return torch.device("cuda" if torch.cuda.is_available() else "cpu")


def fit_network(net: torch.nn.Module, X_train: np.ndarray, Y_train: np.ndarray,
                X_val: np.ndarray, Y_val: np.ndarray, *, epochs: int, lr: float = 1e-3,
                lr_final: float = 1.0, batch_size: int = 256, seed: int = 0,
                device: str | torch.device | None = None,
                desc: str = "train") -> TrainResult:
    """Train ``net`` with Adam on the Eq. 23 batch loss; restore the best-validation weights.

    The learning rate falls from ``lr`` to ``lr_final * lr`` along a cosine over all batches
    (``lr_final = 1``: constant, Adam as the paper states it). The networks' default, 0.01,
    was chosen on the development groups A and B: SPCP-ANN's test RMSE fell on each of three
    seeds on both (A 1.15x -> 1.11x the noise floor, B 1.27x -> 1.24x, docs/models.md).

    Args:
        net: maps (B, F) float32 to (B, 3).
        X_train, Y_train: (N, F) features, (N, 3) colors in [0, 1].
        X_val, Y_val: (M, F), (M, 3) validation set; RMSE (Eq. 24) after each epoch.
        epochs: number of passes over the training set.
        lr: Adam learning rate at the start.
        lr_final: the learning rate at the last batch, as a fraction of ``lr`` (0..1).
        batch_size: mini-batch size m of Eq. 23.
        seed: seeds the batch order (the caller seeds the initial weights).
        device: torch device; CUDA when present by default.
        desc: progress bar label.

    Returns:
        The :class:`TrainResult`; ``net`` holds the best epoch's weights, on the CPU.
    """
    configure_threads()
    dev = torch.device(device) if device is not None else default_device()
    net.to(dev)
    Xt = torch.tensor(np.asarray(X_train, np.float32), device=dev)
    Yt = torch.tensor(np.asarray(Y_train, np.float32), device=dev)
    Xv = torch.tensor(np.asarray(X_val, np.float32), device=dev)
    Yv = torch.tensor(np.asarray(Y_val, np.float32), device=dev)
    n = Xt.shape[0]
    if n == 0 or Xv.shape[0] == 0:
        raise ValueError("training and validation sets must not be empty")
    if not 0.0 <= lr_final <= 1.0:
        raise ValueError(f"lr_final must lie in [0, 1], got {lr_final}")
    opt = torch.optim.Adam(net.parameters(), lr=lr)
    steps = max(1, epochs * -(-n // batch_size))
    sched = (torch.optim.lr_scheduler.CosineAnnealingLR(opt, T_max=steps, eta_min=lr * lr_final)
             if lr_final < 1.0 else None)
    gen = torch.Generator().manual_seed(int(seed))
    res = TrainResult()
    best_state = copy.deepcopy(net.state_dict())
    t0 = time.perf_counter()
    samples = 0
    bar = pbar(range(epochs), total=epochs, desc=desc, leave=False)
    try:
        for epoch in bar:
            net.train()
            perm = torch.randperm(n, generator=gen).to(dev)
            loss_sum = torch.zeros((), device=dev)
            n_batches = 0
            for start in range(0, n, batch_size):
                idx = perm[start:start + batch_size]
                pred = net(Xt[idx])
                loss = ((pred - Yt[idx]) ** 2).sum(dim=1).mean()  # Eq. 23
                opt.zero_grad(set_to_none=True)
                loss.backward()
                opt.step()
                if sched is not None:
                    sched.step()
                loss_sum += loss.detach()
                n_batches += 1
                samples += idx.shape[0]
            rmse = evaluate_rmse(net, Xv, Yv)
            res.val_rmse.append(rmse)
            res.train_loss.append(float(loss_sum) / n_batches)
            res.epochs_run = epoch + 1
            if rmse < res.best_val_rmse:
                res.best_val_rmse, res.best_epoch = rmse, epoch + 1
                best_state = copy.deepcopy(net.state_dict())
            bar.set_postfix(val_rmse=f"{rmse:.4f}")
    except KeyboardInterrupt:
        res.interrupted = True
    finally:
        bar.close()
    res.seconds = time.perf_counter() - t0
    res.samples_per_s = samples / res.seconds if res.seconds > 0 else 0.0
    net.load_state_dict(best_state)
    net.to("cpu")
    net.eval()
    return res


@torch.no_grad()
def evaluate_rmse(net: torch.nn.Module, X: torch.Tensor, Y: torch.Tensor,
                  chunk: int = 65536) -> float:
    """Eq. 24 on tensors: sqrt of the mean over points of the squared L2 error."""
    net.eval()
    total = torch.zeros((), dtype=torch.float64, device=X.device)
    for s in range(0, X.shape[0], chunk):
        pred = net(X[s:s + chunk]).clamp(0.0, 1.0)
        total += ((pred - Y[s:s + chunk]) ** 2).sum(dim=1).double().sum()
    return float(torch.sqrt(total / X.shape[0]))
