"""Fingerprint of a ``spcp reproduce`` run: what the same seed must reproduce exactly.

sha256 of every dataset's rows (Parquet content and metadata, output folder masked), model
weights, CSV and Markdown tables, point clouds and truth files, and of every figure's decoded
pixels (PNG bytes carry metadata). Timings, stamps and the index pages are left out.

The digests are bitwise, so they hold for one kind of machine: numpy and torch pick SIMD
kernels at run time (AVX2 or AVX-512 exp, log, matmul), whose last bits differ. So
``tests/data/reproduce_tiny_seed0.json`` keeps one fingerprint per :func:`machine_key` of a
``reproduce(out, sizes="tiny", seed=0)`` run (OMP_NUM_THREADS=1); test_reproduce compares a
fresh run with the entry of its own machine kind, and on every machine a forced rerun with the
first run. Record (or rerecord after a deliberate change of numbers) this machine's entry::

    .venv/bin/python tests/fingerprint.py OUT --record tests/data/reproduce_tiny_seed0.json

After a deliberate change, remove the other machines' entries (they are stale) first.
"""
from __future__ import annotations

import hashlib
import json
import platform
import sys
from pathlib import Path

import numpy as np


def _sha(data: bytes) -> str:
    return hashlib.sha256(data).hexdigest()


def _png_pixels(p: Path) -> str:
    import matplotlib.image as mpimg

    a = mpimg.imread(p)
    return _sha(np.ascontiguousarray(a).tobytes()) + f" {a.shape}"


def _parquet_content(p: Path, out: Path) -> str:
    import pandas as pd
    import pyarrow.parquet as pq

    t = pq.read_table(p)
    h = hashlib.sha256()
    df = t.to_pandas()
    h.update(",".join(df.columns).encode())
    h.update(pd.util.hash_pandas_object(df, index=True).values.tobytes())
    meta = (t.schema.metadata or {}).get(b"spcp", b"")
    h.update(meta.replace(str(out).encode(), b"<OUT>"))
    return h.hexdigest()


def fingerprint(out: str | Path) -> dict[str, str]:
    """{relative path: digest} of a reproduce output folder."""
    out = Path(out)
    res = {}
    for p in sorted(out.rglob("*")):
        if not p.is_file() or ".stamps" in p.parts:
            continue
        rel = str(p.relative_to(out))
        if p.suffix == ".png":
            res[rel] = "px:" + _png_pixels(p)
        elif p.suffix == ".parquet":
            res[rel] = "content:" + _parquet_content(p, out)
        elif p.suffix in (".safetensors", ".csv", ".npz", ".ply", ".md") and p.name != "README.md":
            res[rel] = _sha(p.read_bytes())
        elif p.name == "model.json":
            res[rel] = "weights:" + json.loads(p.read_text())["weights"]["sha256"]
    return res


def machine_key() -> str:
    """What decides the last bits of the numbers: CPU architecture, numpy and the SIMD targets
    it dispatches to here, torch and its CPU capability."""
    import torch
    from numpy._core import _multiarray_umath as umath

    targets = [t for t in umath.__cpu_dispatch__ if umath.__cpu_features__.get(t)]
    return (f"{platform.machine()} numpy {np.__version__} {'+'.join(targets) or 'baseline'} "
            f"torch {torch.__version__} {torch.backends.cpu.get_cpu_capability()}")


def recorded(path: str | Path) -> dict[str, dict[str, str]]:
    """{machine key: fingerprint} of a record file (empty if it does not exist)."""
    path = Path(path)
    if not path.exists():
        return {}
    return json.loads(path.read_text(encoding="utf-8"))["machines"]


if __name__ == "__main__":
    import argparse

    ap = argparse.ArgumentParser(description="fingerprint of a spcp reproduce output folder")
    ap.add_argument("out")
    ap.add_argument("--record", metavar="JSON", help="add or replace this machine's entry in "
                    "JSON (default: print the fingerprint)")
    a = ap.parse_args()
    fp = fingerprint(a.out)
    if not a.record:
        print(json.dumps(fp, indent=1, sort_keys=True))
        sys.exit(0)
    machines = recorded(a.record)
    machines[machine_key()] = fp
    Path(a.record).write_text(json.dumps({"machines": machines}, indent=1, sort_keys=True)
                              + "\n", encoding="utf-8")
    print(f"{a.record}: {machine_key()} ({len(fp)} files; {len(machines)} machine kinds)")
