"""Every notebook runs top to bottom in a fresh kernel (fast mode); none is committed with outputs.

A run also checks what a person would see: fast mode said at the top, no library banners or
INFO logs, no stray traceback, tables rounded, and every figure a cell draws shown. The kernel
plots with matplotlib's inline backend, as in JupyterLab (not Agg, under which a figure prints
as ``<Figure size ...>``), and a probe the harness puts in front of the notebook records, per
cell, the pyplot figures the cell opened and left bound to a name of the notebook (``fig =
...``): such a cell must show an image (a figure closed before it was displayed shows none).
Figures that library code opens and closes on its own (files it writes) are not the cell's.
Notebooks write outside ``results/`` (where ``spcp reproduce`` writes by default), so ``make
test`` and ``make reproduce`` run in either order.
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
#: matplotlib's inline backend, the one a JupyterLab kernel plots with
INLINE = "module://matplotlib_inline.backend_inline"
#: Put in front of a notebook by the harness: per cell (execution count), how many pyplot
#: figures it opened that a name of the notebook still refers to once it ran.
FIGURE_PROBE = """\
import matplotlib.pyplot as _spcp_plt
from IPython import get_ipython as _spcp_ip
_spcp_opened, _spcp_bound = [], {}
_spcp_figure = _spcp_plt.figure
def _spcp_counting_figure(*args, **kwargs):
    fig = _spcp_figure(*args, **kwargs)
    _spcp_opened.append(fig)
    return fig
_spcp_plt.figure = _spcp_counting_figure
def _spcp_post_run(result):
    names = [v for k, v in list(_spcp_ip().user_ns.items()) if not k.startswith("_")]
    names += list(_spcp_ip().user_ns.get("Out", {}).values())
    n = sum(any(v is f or (isinstance(v, tuple) and any(x is f for x in v)) for v in names)
            for f in _spcp_opened)
    if n:
        _spcp_bound[result.execution_count] = n
    _spcp_opened.clear()
_spcp_ip().events.register("post_run_cell", _spcp_post_run)
"""
FIGURE_REPORT = "import json as _spcp_json; print('SPCP_FIGURES=' + _spcp_json.dumps(_spcp_bound))"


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
    for k, v in {"SPCP_FAST": "1", "MPLBACKEND": INLINE, "OMP_NUM_THREADS": "1",
                 "MKL_NUM_THREADS": "1", "SPCP_WORKDIR": str(tmp_path)}.items():
        monkeypatch.setenv(k, v)
    # A cell that displays ipywidgets can, rarely, leave nbclient waiting for a message that
    # the (idle) kernel already sent (jupyter/nbclient#312); seen here once in a full CI run
    # and never when rerun. A cell timeout well above any fast-mode cell turns that hang
    # into a timeout, and the notebook then gets one more run in a fresh kernel. An error in
    # a cell is never retried.
    for attempt in (1, 2):
        nb = nbformat.read(path, as_version=4)
        try:
            nb, figures = run_probed(nb, path.parent, TEARDOWN.get(path.stem))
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
    problems = output_problems(nb) + missing_figures(nb, figures)
    if problems and path.stem in NOT_YET_CLEAN:  # it ran without error; its outputs are owed
        pytest.xfail(f"{NOT_YET_CLEAN[path.stem]}:\n" + "\n".join(problems))
    assert not problems, f"{path.name}:\n" + "\n".join(problems)


def run_probed(nb, cwd: Path, teardown: str | None = None, timeout_s: int = 300):
    """Execute a notebook behind :data:`FIGURE_PROBE`; returns the notebook as it ran (the
    harness's own cells removed again) and the probe's {execution count: figures bound}."""
    n = len(nb.cells)
    nb.cells.insert(0, nbformat.v4.new_code_cell(FIGURE_PROBE))
    if teardown:  # the harness closes what Run All leaves open
        nb.cells.append(nbformat.v4.new_code_cell(teardown))
    nb.cells.append(nbformat.v4.new_code_cell(FIGURE_REPORT))
    NotebookClient(nb, timeout=timeout_s, kernel_name="python3",
                   resources={"metadata": {"path": str(cwd)}}).execute()
    report = "".join(o.get("text", "") for o in nb.cells[-1].get("outputs", []))
    m = re.search(r"SPCP_FIGURES=(\{.*\})", report)
    assert m, f"the figure probe did not report: {report!r}"
    figures = {int(k): v for k, v in json.loads(m.group(1)).items()}
    nb.cells = nb.cells[1:1 + n]
    return nb, figures


def _images(output, widgets: dict, seen: set | None = None) -> int:
    """image/png outputs in one output, including those of the widgets it displays (an
    ipywidgets Output keeps what it captured in its state)."""
    seen = set() if seen is None else seen
    data = output.get("data", {})
    count = int("image/png" in data)
    view = data.get("application/vnd.jupyter.widget-view+json")
    todo = [view["model_id"]] if view else []
    while todo:
        mid = todo.pop()
        if mid in seen or mid not in widgets:
            continue
        seen.add(mid)
        state = widgets[mid].get("state", {})
        count += sum(_images(o, widgets, seen) for o in state.get("outputs", []))
        kids = state.get("children", [])
        todo += [c[len("IPY_MODEL_"):] for c in kids if isinstance(c, str)
                 and c.startswith("IPY_MODEL_")]
    return count


def missing_figures(nb, figures: dict[int, int]) -> list[str]:
    """Cells that drew a figure (the probe's count) but show no image."""
    widgets = (nb.metadata.get("widgets", {})
               .get("application/vnd.jupyter.widget-state+json", {}).get("state", {}))
    problems = []
    code = [c for c in nb.cells if c.cell_type == "code"]
    for i, cell in enumerate(code):
        drawn = figures.get(cell.get("execution_count") or -1, 0)
        if drawn and not sum(_images(o, widgets) for o in cell.get("outputs", [])):
            problems.append(f"code cell {i} draws {drawn} matplotlib figure(s) but shows no "
                            "image (closed before it was displayed?)")
    return problems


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


@pytest.mark.slow
def test_figure_check_catches_a_figure_closed_before_display(tmp_path: Path, monkeypatch) -> None:
    """The check fails a cell whose figure was closed before it could show (as render.save
    did in notebook 03), and passes a shown one, a figure only a library function opened
    and closed, and one shown inside a widget."""
    monkeypatch.setenv("MPLBACKEND", INLINE)
    cells = [
        "import matplotlib.pyplot as plt\nimport ipywidgets as W\nfrom IPython.display import display",
        "fig, ax = plt.subplots()\nax.plot([0, 1])\nplt.close(fig)",          # hidden: caught
        "fig, ax = plt.subplots()\nax.plot([0, 1]);",                          # shown inline
        "def save():\n    f, _ = plt.subplots()\n    plt.close(f)\nsave()",   # a library's file
        "out = W.Output()\nwith out:\n    fig2, ax2 = plt.subplots()\n    display(fig2)\n"
        "plt.close(fig2)\nout",                                                 # in a widget
    ]
    nb = nbformat.v4.new_notebook(cells=[nbformat.v4.new_code_cell(c) for c in cells])
    nb, figures = run_probed(nb, tmp_path, timeout_s=120)
    problems = missing_figures(nb, figures)
    assert len(problems) == 1 and problems[0].startswith("code cell 1 draws 1"), problems


def test_make_lab_plots_inline() -> None:
    """`make lab` runs JupyterLab without the Agg backend the Makefile exports to every other
    target (a kernel without MPLBACKEND plots inline; under Agg figures print as text)."""
    import subprocess

    root = Path(__file__).resolve().parents[1]
    out = subprocess.run(["make", "-n", "lab"], cwd=root,
                         capture_output=True, text=True, timeout=60, check=True).stdout
    lab = [line for line in out.splitlines() if "jupyter lab" in line]
    assert len(lab) == 1 and lab[0].startswith("env -u MPLBACKEND "), out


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
