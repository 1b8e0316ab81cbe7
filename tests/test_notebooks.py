"""Every notebook runs top to bottom in a fresh kernel (fast mode); none is committed with outputs."""
from __future__ import annotations

import json
import os
from pathlib import Path

import nbformat
import pytest
from nbclient import NotebookClient
from nbclient.exceptions import CellExecutionError, CellTimeoutError

NOTEBOOKS = sorted((Path(__file__).resolve().parents[1] / "notebooks").glob("[0-9][0-9]_*.ipynb"))


def _ids(paths):
    return [p.stem for p in paths]


@pytest.mark.parametrize("path", NOTEBOOKS, ids=_ids(NOTEBOOKS))
def test_committed_without_outputs(path: Path) -> None:
    nb = json.loads(path.read_text(encoding="utf-8"))
    dirty = [i for i, c in enumerate(nb["cells"]) if c["cell_type"] == "code"
             and (c.get("outputs") or c.get("execution_count") is not None)]
    assert not dirty, f"{path.name}: cells {dirty} carry outputs or execution counts; clear them"


@pytest.mark.slow
@pytest.mark.parametrize("path", NOTEBOOKS, ids=_ids(NOTEBOOKS))
def test_runs_in_fresh_kernel(path: Path, tmp_path: Path, monkeypatch) -> None:
    # The kernel inherits this environment: fast mode, headless plots, pinned threads.
    for k, v in {"SPCP_FAST": "1", "MPLBACKEND": "Agg", "OMP_NUM_THREADS": "1",
                 "MKL_NUM_THREADS": "1", "SPCP_WORKDIR": str(tmp_path)}.items():
        monkeypatch.setenv(k, v)
    # A cell that displays ipywidgets can, rarely, leave nbclient waiting for a message that
    # the (idle) kernel already sent (jupyter/nbclient#312); seen here once in a full CI run
    # and never when rerun. A cell timeout well above any fast-mode cell turns that hang
    # into a timeout, and the notebook then gets one more run in a fresh kernel. An error in
    # a cell is never retried.
    for attempt in (1, 2):
        nb = nbformat.read(path, as_version=4)
        client = NotebookClient(nb, timeout=300, kernel_name="python3",
                                resources={"metadata": {"path": str(path.parent)}})
        try:
            client.execute()
            break
        except CellTimeoutError as e:
            if attempt == 2:
                pytest.fail(f"{path.name} timed out twice:\n{e}", pytrace=False)
        except CellExecutionError as e:
            pytest.fail(f"{path.name} failed:\n{e}", pytrace=False)
    # Show the notebook's full output when something goes wrong later in the test run.
    errors = [o for c in nb.cells if c.cell_type == "code" for o in c.get("outputs", [])
              if o.get("output_type") == "error"]
    assert not errors, f"{path.name}: {errors[0].get('ename')}: {errors[0].get('evalue')}"
