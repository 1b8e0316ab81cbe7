"""Every notebook runs top to bottom in a fresh kernel (fast mode); none is committed with outputs.

A run also checks what a person would see: fast mode said at the top, no library banners or
INFO logs, no stray traceback, tables rounded. Notebooks write outside ``results/`` (where
``spcp reproduce`` writes by default), so ``make test`` and ``make reproduce`` run in either order.
"""
from __future__ import annotations

import json
import re
from pathlib import Path

import nbformat
import pytest
from nbclient import NotebookClient
from nbclient.exceptions import CellExecutionError, CellTimeoutError

NOTEBOOKS = sorted((Path(__file__).resolve().parents[1] / "notebooks").glob("[0-9][0-9]_*.ipynb"))

#: What no output may contain: library banners, INFO logs, a traceback printed to a stream.
NOISE = re.compile(r"Jupyter environment detected|WebVisualizer|\[Open3D (INFO|WARNING)\]|WebRTC"
                   r"|^\s*(\[\s*)?INFO\b|\bINFO:|Traceback \(most recent call last\)", re.M)
#: A decimal number in a table (scientific notation is left alone).
NUMBER = re.compile(r"(?<![\w.])-?(\d+)\.(\d+)(?![\de])")


def unrounded(text: str) -> list[str]:
    """Numbers with more than 4 decimals and more than 4 significant digits (pandas' default
    0.123457 or 12.345678; a rounded 0.1235 or a learning rate 0.008329 pass)."""
    return [m.group(0) for m in NUMBER.finditer(text)
            if len(m.group(2)) > 4 and len((m.group(1) + m.group(2)).lstrip("0")) > 4]
#: Notebooks whose output checks are another issue's work: a problem there is an expected
#: failure (an error in a cell still fails); remove the entry once the notebook is clean.
NOT_YET_CLEAN: dict[str, str] = {}
#: Code that a harness appends after Run All (the notebook itself leaves its widgets open).
TEARDOWN = {"09_trajectory_editor": "editor.close()"}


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
        if path.stem in TEARDOWN:  # the harness closes what Run All leaves open
            nb.cells.append(nbformat.v4.new_code_cell(TEARDOWN[path.stem]))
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
    problems = output_problems(nb)
    if problems and path.stem in NOT_YET_CLEAN:  # it ran without error; its outputs are owed
        pytest.xfail(f"{NOT_YET_CLEAN[path.stem]}:\n" + "\n".join(problems))
    assert not problems, f"{path.name}:\n" + "\n".join(problems)


def _texts(output) -> list[tuple[str, str]]:
    """(kind, text) of one output: a stream's text, or each text-like mime bundle."""
    if output.get("output_type") == "stream":
        return [(output.get("name", "stream"), output.get("text", ""))]
    data = output.get("data", {})
    return [(k, v if isinstance(v, str) else "".join(v)) for k, v in data.items()
            if k in ("text/plain", "text/html", "text/markdown", "text/latex")]


def output_problems(nb) -> list[str]:
    """What is wrong with an executed notebook's outputs (empty: nothing)."""
    problems = []
    code = [c for c in nb.cells if c.cell_type == "code"]
    first = "".join(t for o in code[0].get("outputs", []) for _, t in _texts(o))
    if "FAST MODE" not in first:
        problems.append("the first code cell's output does not say that fast mode is on")
    for i, cell in enumerate(code):
        for o in cell.get("outputs", []):
            for kind, text in _texts(o):
                m = NOISE.search(text)
                if m:
                    line = text[max(0, m.start() - 60):m.end() + 60].strip()
                    problems.append(f"code cell {i}: {kind} holds {m.group(0)!r}: {line!r}")
                if kind == "text/html" and "<table" in text:
                    bad = unrounded(re.sub(r"<[^>]+>", " ", text))
                    if bad:
                        problems.append(f"code cell {i}: table with unrounded numbers {bad[:3]}")
    return problems


@pytest.mark.parametrize("text,bad", [
    ("Jupyter environment detected. Enabling Open3D WebVisualizer.", True),
    ("[Open3D INFO] WebRTC GUI backend enabled.", True),
    ("INFO:distributed.scheduler:State start", True),
    ('Traceback (most recent call last):\n  File "x"', True),
    ("captures go to /tmp/x", False),
    ("f1 0.7354, 12 points", False),
])
def test_noise_pattern(text: str, bad: bool) -> None:
    assert bool(NOISE.search(text)) is bad


def test_output_checks_catch_unrounded_tables_and_missing_fast_note() -> None:
    table = "<table><tr><td>0.123457</td><td>1.5e-05</td><td>0.008329</td></tr></table>"
    nb = nbformat.v4.new_notebook(cells=[nbformat.v4.new_code_cell("x")])
    nb.cells[0].outputs = [nbformat.v4.new_output("execute_result", {"text/html": table})]
    problems = output_problems(nb)
    assert any("fast mode" in p for p in problems) and any("0.123457" in p for p in problems)
    nb.cells[0].outputs = [nbformat.v4.new_output("stream", name="stdout", text="FAST MODE: x"),
                           nbformat.v4.new_output("execute_result",
                                                  {"text/html": table.replace("0.123457", "0.1235")})]
    assert output_problems(nb) == []


def _workdir_default(path: Path) -> str:
    """The folder a notebook writes to when SPCP_WORKDIR is not set (relative to notebooks/)."""
    nb = json.loads(path.read_text(encoding="utf-8"))
    code = "\n".join("".join(c["source"]) for c in nb["cells"] if c["cell_type"] == "code")
    m = re.search(r'SPCP_WORKDIR", "([^"]+)"', code)
    assert m, f"{path.name}: no SPCP_WORKDIR default"
    return m.group(1)


@pytest.mark.parametrize("path", NOTEBOOKS, ids=_ids(NOTEBOOKS))
def test_notebook_writes_then_reproduce_in_the_default_folder(path: Path, tmp_path: Path) -> None:
    """A notebook's writes, then `make reproduce` (``spcp reproduce --out results`` from the
    clone's root), then again: neither stops the other."""
    from spcp.experiments.reproduce import reproduce

    clone = tmp_path / "clone"
    (clone / "notebooks").mkdir(parents=True)
    target = (clone / "notebooks" / _workdir_default(path)).resolve()
    results = clone / "results"                       # the Makefile's `--out results`
    assert not target.is_relative_to(results.resolve())
    target.mkdir(parents=True)
    (target / "written-by-a-notebook.txt").write_text("x")
    for _ in range(2):                                # in that order, then on rerun
        reports = reproduce(results, sizes="tiny", only=["booth"])
        assert [r.name for r in reports] == ["booth"]
    assert (target / "written-by-a-notebook.txt").exists()
