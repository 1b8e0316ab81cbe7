"""Fingerprint of a ``spcp reproduce`` run: what the same seed must reproduce exactly.

sha256 of every dataset's rows (Parquet content and metadata, output folder masked), model
weights, CSV and Markdown tables, point clouds and truth files, and of every figure's decoded
pixels (PNG bytes carry metadata). Timings, stamps and the index pages are left out.

``tests/data/reproduce_tiny_seed0.json`` was recorded with this before the issue-10 refactor
(``reproduce(out, sizes="tiny", seed=0)``, OMP_NUM_THREADS=1); test_reproduce compares a fresh
run with it. Rerecord after a deliberate change of numbers::

    .venv/bin/python tests/fingerprint.py OUT > tests/data/reproduce_tiny_seed0.json
"""
from __future__ import annotations

import hashlib
import json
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


if __name__ == "__main__":
    print(json.dumps(fingerprint(sys.argv[1]), indent=1, sort_keys=True))
