"""Training throughput and test RMSE over the noise floor, every model, default group A data.

    .venv/bin/python benchmarks/bench_training.py [--dataset PATH --captures DIR] [--epochs N]
                                                  [--quick] [--out DIR]

Without ``--dataset`` it writes the default booth group A captures and dataset into a temporary
folder (or ``--out``). For each model it prints the training throughput (samples per second per
epoch; for scikit-learn models, training rows over fit time), the test RMSE, the noise floor's
RMSE and their ratio, side by side. It also times one epoch of SPCP-ANN with our training loop
(whole tensors, index-permutation batches) against a ``torch.utils.data.DataLoader`` over the
same tensors, and prints the ratio.
"""
from __future__ import annotations

import argparse
import sys
import tempfile
import time
from pathlib import Path

import torch

from spcp._plumbing import progress


def dataloader_epoch_samples_per_s(net, X, Y, batch_size: int, lr: float = 1e-3) -> float:
    """One epoch through a shuffling DataLoader (per-sample indexing and collation)."""
    from torch.utils.data import DataLoader, TensorDataset

    loader = DataLoader(TensorDataset(torch.tensor(X), torch.tensor(Y)), batch_size=batch_size,
                        shuffle=True, generator=torch.Generator().manual_seed(0))
    opt = torch.optim.Adam(net.parameters(), lr=lr)
    t0 = time.perf_counter()
    for xb, yb in loader:
        loss = ((net(xb) - yb) ** 2).sum(1).mean()
        opt.zero_grad()
        loss.backward()
        opt.step()
    return len(X) / (time.perf_counter() - t0)


def main(argv=None) -> int:
    from spcp.booth.truth import noise_floor
    from spcp.experiments.settings import comparison_settings
    from spcp.figures.tables import LABELS
    from spcp.ingest.dataset import read_dataset
    from spcp.models.evaluation import evaluate_model
    from spcp.models.features import split_arrays
    from spcp.models.fit import configure_threads, fit_network
    from spcp.models.networks import SPCPANN, SPCPANNNet
    from spcp.models.protocol import MODEL_KINDS as ALL_KINDS
    from spcp.models.train import train_model

    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--dataset", default=None)
    ap.add_argument("--captures", default=None, help="booth captures of --dataset")
    ap.add_argument("--epochs", type=int, default=None)
    ap.add_argument("--quick", action="store_true")
    ap.add_argument("--out", default=None)
    args = ap.parse_args(argv)
    progress.set_enabled(sys.stderr.isatty())
    configure_threads()

    work = Path(args.out or tempfile.mkdtemp(prefix="spcp-bench-"))
    if args.dataset is None:
        from spcp.booth import write_group
        from spcp.ingest.capture import load_capture
        from spcp.ingest.dataset import build_dataset, write_dataset
        from spcp.ingest.palette import load_palette

        t0 = time.perf_counter()
        dirs = write_group("A", work / "captures", seed=0, points=1500 if args.quick else None)
        pal = load_palette()
        df, norm = build_dataset([load_capture(d, pal) for d in dirs], seed=0, palette=pal)
        write_dataset(work / "dataset.parquet", df, norm, pal)
        print(f"booth group A + dataset: {time.perf_counter() - t0:.1f} s, {len(df)} rows")
        dataset, captures = work / "dataset.parquet", dirs
    else:
        dataset = Path(args.dataset)
        captures = sorted(p for p in Path(args.captures).iterdir() if p.is_dir()) \
            if args.captures else []
    df, norm, pal = read_dataset(dataset)
    floor = noise_floor(df, captures, "test")["rmse"] if captures else float("nan")
    settings = comparison_settings(args.quick, args.epochs)
    print(f"threads {torch.get_num_threads()}, train rows {(df['split'] == 'train').sum()}, "
          f"noise floor RMSE {floor:.4f}")
    print(f"{'model':<34}{'params':>9}{'fit s':>9}{'samples/s':>12}{'test RMSE':>11}"
          f"{'floor':>8}{'ratio':>8}")
    total = 0.0
    for kind in ALL_KINDS:
        t0 = time.perf_counter()
        model, h = train_model(kind, df, norm, pal, seed=0, **settings[kind])
        fit_s = time.perf_counter() - t0
        total += fit_s
        rmse = evaluate_model(model, df, "test")["rmse"]
        print(f"{LABELS[kind]:<34}{model.n_parameters():>9}{fit_s:>9.1f}"
              f"{h['samples_per_s']:>12.0f}{rmse:>11.4f}{floor:>8.4f}{rmse / floor:>8.2f}")
    print(f"all seven models: {total:.1f} s")

    a = split_arrays(df, pal.n_classes)
    bs = int(SPCPANN.DEFAULTS["batch_size"])
    torch.manual_seed(0)
    ours = fit_network(SPCPANNNet(pal.n_classes), *a["train"], *a["val"], epochs=1,
                       batch_size=bs, seed=0).samples_per_s
    torch.manual_seed(0)
    theirs = dataloader_epoch_samples_per_s(SPCPANNNet(pal.n_classes), *a["train"], bs)
    print(f"SPCP-ANN one epoch, batch {bs}: our loop {ours:.0f} samples/s, DataLoader "
          f"{theirs:.0f} samples/s, ratio {ours / theirs:.2f}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
