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

Two more checks read what a run leaves: progress (a cell shows at most
:data:`MAX_PROGRESS` progress bars once it ran: one per long step, inner loops' bars quiet or
removed) and the notebooks' stated claims (:data:`CLAIMS`: each sentence that compares
computed numbers must agree with the numbers printed beside it, in whichever mode ran).
"""
from __future__ import annotations

import json
import re
import sys
import time
from queue import Empty
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

import nbformat
import pytest
import zmq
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
    # the (idle) kernel already sent (jupyter/nbclient#312; 1 run of 03 in 4 once). The
    # client polls in slices (_poll_in_slices), which picks such a message up; should a hang
    # remain, a cell timeout well above any fast-mode cell turns it into a timeout, and the
    # notebook then gets one more run in a fresh kernel. An error in a cell is never retried.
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
    problems = output_problems(nb) + missing_figures(nb, figures) + claim_problems(nb, path.stem)
    if problems and path.stem in NOT_YET_CLEAN:  # it ran without error; its outputs are owed
        pytest.xfail(f"{NOT_YET_CLEAN[path.stem]}:\n" + "\n".join(problems))
    assert not problems, f"{path.name}:\n" + "\n".join(problems)


#: The longest single wait on a kernel channel (s); see :func:`_poll_in_slices`.
POLL_SLICE_S = 1.0


def _poll_in_slices(channel, missed: list[str]) -> None:
    """Make ``channel.get_msg(timeout)`` wait in slices of :data:`POLL_SLICE_S`, each a fresh
    poll of the socket, until its message comes or its own timeout ends.

    One wait for the whole timeout can miss a message that is already there: the hang of
    jupyter/nbclient#312 (a cell displaying ipywidgets, nbclient still waiting on a reply the
    idle kernel sent). A fresh poll sees a pending message at once. A slice that ran out while
    the socket had a message pending (ZMQ_EVENTS says so) is noted in ``missed``."""
    get = channel.get_msg

    async def get_msg(timeout: float | None = None):
        deadline = None if timeout is None else time.monotonic() + timeout
        while True:
            left = POLL_SLICE_S if deadline is None else deadline - time.monotonic()
            try:
                return await get(timeout=max(0.0, min(POLL_SLICE_S, left)))
            except Empty:
                if channel.socket is not None and channel.socket.get(zmq.EVENTS) & zmq.POLLIN:
                    missed.append(f"{type(channel).__name__} {time.strftime('%H:%M:%S')}")
                elif deadline is not None and time.monotonic() >= deadline:
                    raise

    channel.get_msg = get_msg


class _Client(NotebookClient):
    """nbclient that also notes the widgets the kernel closed (a tqdm.auto bar with
    ``leave=False`` closes its widget when done: a browser removes it from the page), and
    polls the kernel's channels in slices (:func:`_poll_in_slices`)."""

    def __init__(self, *args, **kwargs):
        super().__init__(*args, **kwargs)
        self.closed: set[str] = set()
        self.missed: list[str] = []

    async def async_start_new_kernel_client(self):
        kc = await super().async_start_new_kernel_client()
        _poll_in_slices(kc.shell_channel, self.missed)
        _poll_in_slices(kc.iopub_channel, self.missed)
        return kc

    def handle_comm_msg(self, outs, msg, cell_index):
        if msg["msg_type"] == "comm_close":
            self.closed.add(msg["content"]["comm_id"])
        super().handle_comm_msg(outs, msg, cell_index)


def run_probed(nb, cwd: Path, teardown: str | None = None, timeout_s: int = 300):
    """Execute a notebook behind :data:`FIGURE_PROBE`; returns the notebook as it ran (the
    harness's own cells removed again) and the probe's {execution count: figures bound}."""
    n = len(nb.cells)
    nb.cells.insert(0, nbformat.v4.new_code_cell(FIGURE_PROBE))
    if teardown:  # the harness closes what Run All leaves open
        nb.cells.append(nbformat.v4.new_code_cell(teardown))
    nb.cells.append(nbformat.v4.new_code_cell(FIGURE_REPORT))
    client = _Client(nb, timeout=timeout_s, kernel_name="python3",
                     resources={"metadata": {"path": str(cwd)}})
    client.execute()
    nb.metadata["spcp_closed_widgets"] = sorted(client.closed)  # in memory only
    nb.metadata["spcp_missed_polls"] = list(client.missed)  # in memory only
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
    for i, n in enumerate(progress_displays(nb)):
        if n > MAX_PROGRESS:
            problems.append(f"code cell {i} leaves {n} progress bars (at most {MAX_PROGRESS}: "
                            "one per long step, inner bars quiet or leave=False)")
    return problems


#: progress bars one code cell may leave on the page once it ran
MAX_PROGRESS = 2


def progress_displays(nb) -> list[int]:
    """Per code cell, the progress bars it leaves shown: displayed widgets that are a
    progress bar or a box holding one (tqdm.auto's), less those the kernel closed."""
    state = (nb.metadata.get("widgets", {})
             .get("application/vnd.jupyter.widget-state+json", {}).get("state", {}))
    closed = set(nb.metadata.get("spcp_closed_widgets", []))

    def is_progress(mid: str) -> bool:
        w = state.get(mid, {})
        if w.get("model_name", "").endswith("ProgressModel"):
            return True
        kids = w.get("state", {}).get("children", [])
        return any(isinstance(k, str) and is_progress(k[len("IPY_MODEL_"):]) for k in kids)

    counts = []
    for cell in (c for c in nb.cells if c.cell_type == "code"):
        ids = [o.get("data", {}).get("application/vnd.jupyter.widget-view+json", {})
               .get("model_id") for o in cell.get("outputs", [])]
        counts.append(sum(1 for m in ids if m and m not in closed and is_progress(m)))
    return counts


@dataclass(frozen=True)
class Claim:
    """A sentence a notebook states about its own results, and how to check it.

    ``said`` is searched in the notebook's markdown and text outputs (all of them, in order,
    as one text); each match must satisfy ``holds`` (on the match's groups). A claim whose
    sentence is missing is a problem too: a reworded sentence must bring its check along.
    """
    notebook: str
    what: str
    said: re.Pattern
    holds: Callable[[re.Match], bool]


def _f(m: re.Match, name: str) -> float:
    return float(m.group(name))


NUM = r"-?\d+(?:\.\d+)?"
#: the notebooks' stated comparisons of computed numbers (the sentences are printed by code
#: from the numbers, so they hold in both modes; these checks catch a sentence that does not)
CLAIMS = [
    Claim("03_cross_section", "the better of SPCP-ANN and the linear baseline on the section",
          re.compile(rf"RMSE along the section: SPCP-ANN (?P<ann>{NUM}), linear in thickness "
                     rf"(?P<lin>{NUM}) .*?: (?P<who>SPCP-ANN|the linear baseline) follows the "
                     r"actual color more closely"),
          lambda m: (m["who"] == "SPCP-ANN") == (_f(m, "ann") < _f(m, "lin"))),
    Claim("04_training", "Fig. 13's finding, per group",
          re.compile(rf"SPCP-ANN at epoch \d+: (?P<ann>{NUM}); best of the baselines from epoch "
                     rf"\d+ on: mlp (?P<mlp>{NUM}), mlp-pso (?P<pso>{NUM}): the paper's finding "
                     r"(?P<v>holds|does not hold) here"),
          lambda m: (m["v"] == "holds") == (_f(m, "ann") < min(_f(m, "mlp"), _f(m, "pso")))),
    Claim("05_metric_tables", "the ranking: models in order of mean RMSE, the first named first",
          re.compile(r"over \d+ seeds?: (?P<sentence>[^\n]+)\n  mean test RMSE / noise floor: "
                     r"(?P<ratios>[^\n]+)"),
          lambda m: _ranking_holds(m["sentence"], m["ratios"])),
    Claim("08_trajectory_optimization", "NSGA-II leaves the initial trajectory for a better one",
          re.compile(rf"initial trajectory: f1 (?P<f0>{NUM}).*?chosen f1 (?P<f1>{NUM})", re.S),
          lambda m: _f(m, "f1") < _f(m, "f0")),
]


def _ranking_holds(sentence: str, ratios: str) -> bool:
    """05's ranking sentence ("Random Forest 0.0187 ± 0.0013 (...); AdaBoost ...; X ranks
    first: ...") against its ratio line ("Random Forest 1.02, AdaBoost 7.31, ..."): the same
    models in the same order, means and ratios ascending, and a model said to rank first is
    the first."""
    means = re.findall(rf"(?:^|; )(.+?) ({NUM}) ± ", sentence)
    shown = re.findall(rf"(?:^|, )(.+?) ({NUM})(?=, |$)", ratios)
    first = re.search(r"(?:^|\. )([^.;]+?) ranks first", sentence)
    values = [float(v) for _, v in means], [float(v) for _, v in shown]
    return (bool(means) and [k for k, _ in means] == [k for k, _ in shown]
            and all(v == sorted(v) for v in values)
            and (first is None or first.group(1) == means[0][0]))


def claim_problems(nb, stem: str) -> list[str]:
    """Claims of notebook ``stem`` (:data:`CLAIMS`) that its text or numbers contradict."""
    parts = []
    for cell in nb.cells:
        if cell.cell_type == "markdown":
            parts.append(cell.source)
        elif cell.cell_type == "code":
            parts += [t for o in cell.get("outputs", []) for k, t in _texts(o)
                      if k in ("stdout", "stderr", "stream", "text/plain")]
    text = "\n".join(parts)
    problems = []
    for claim in (c for c in CLAIMS if c.notebook == stem):
        found = list(claim.said.finditer(text))
        if not found:
            problems.append(f"claim '{claim.what}': its sentence is not in the notebook")
        problems += [f"claim '{claim.what}' disagrees with its numbers: {m.group(0)!r}"
                     for m in found if not claim.holds(m)]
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


def _printed(*texts: str, markdown: str = ""):
    """A notebook whose one code cell printed ``texts`` (FAST MODE first)."""
    cell = nbformat.v4.new_code_cell("x")
    cell.outputs = [nbformat.v4.new_output("stream", name="stdout", text=t)
                    for t in ("FAST MODE: x\n", *texts)]
    return nbformat.v4.new_notebook(cells=[nbformat.v4.new_markdown_cell(markdown), cell])


RANKING = ("group A: test RMSE, mean ± std (min-max) over 2 seeds: Random Forest 0.0187 ± 0.0013 "
           "(0.0178-0.0195); Kubelka-Munk layer (km, not the paper's) 0.1548 ± 0.0042 "
           "(0.1518-0.1578); LR 0.3150 ± 0.0303 (0.2936-0.3364). Random Forest ranks first: its "
           "worst seed beats every other model's best.\n"
           "  mean test RMSE / noise floor: Random Forest 1.10, Kubelka-Munk layer (km, not the "
           "paper's) 9.11, LR 18.53\n")


@pytest.mark.parametrize("stem,right,wrong", [
    ("03_cross_section",
     "RMSE along the section: SPCP-ANN 0.0504, linear in thickness 0.1233 (fit on ['1-9']): "
     "SPCP-ANN follows the actual color more closely here\n",
     # issue 23's case: the text said the model wins where the linear baseline did
     "RMSE along the section: SPCP-ANN 0.0954, linear in thickness 0.0656 (fit on ['1-9']): "
     "SPCP-ANN follows the actual color more closely here\n"),
    ("04_training",
     "group A: SPCP-ANN at epoch 4: 0.1000; best of the baselines from epoch 4 on: mlp 0.2000, "
     "mlp-pso 0.3000: the paper's finding holds here\n",
     "group A: SPCP-ANN at epoch 4: 0.2500; best of the baselines from epoch 4 on: mlp 0.2000, "
     "mlp-pso 0.3000: the paper's finding holds here\n"),
    ("05_metric_tables", RANKING, RANKING.replace("Random Forest ranks", "LR ranks")),
    ("05_metric_tables", RANKING, RANKING.replace("LR 18.53", "LR 8.53")),
    ("08_trajectory_optimization",
     "initial trajectory: f1 0.5753, f2 5.72 s\n48 evaluations; chosen f1 0.2840, f2 1.52 s\n",
     # issue 23's case: NSGA-II kept the initial path, the figure showed before = after
     "initial trajectory: f1 0.5753, f2 5.72 s\n48 evaluations; chosen f1 0.5753, f2 5.72 s\n"),
])
def test_claim_check_fails_on_a_planted_wrong_claim(stem: str, right: str, wrong: str) -> None:
    assert claim_problems(_printed(right), stem) == []
    problems = claim_problems(_printed(right, wrong), stem)   # one wrong sentence is enough
    assert len(problems) == 1 and "disagrees with its numbers" in problems[0], problems
    missing = claim_problems(_printed("something else\n"), stem)
    assert len(missing) == 1 and "not in the notebook" in missing[0], missing


def test_every_claim_names_a_notebook() -> None:
    assert {c.notebook for c in CLAIMS} <= {p.stem for p in NOTEBOOKS}


def _progress_notebook(n_bars: int, closed: int = 0):
    """One code cell showing ``n_bars`` tqdm-style bars (a box holding a FloatProgress), the
    first ``closed`` of them closed by the kernel, and one other widget."""
    state, outputs = {}, []
    for i in range(n_bars):
        state[f"p{i}"] = {"model_name": "FloatProgressModel", "state": {}}
        state[f"h{i}"] = {"model_name": "HBoxModel",
                          "state": {"children": [f"IPY_MODEL_l{i}", f"IPY_MODEL_p{i}"]}}
        state[f"l{i}"] = {"model_name": "HTMLModel", "state": {}}
        outputs.append(nbformat.v4.new_output(
            "display_data", {"application/vnd.jupyter.widget-view+json": {"model_id": f"h{i}"},
                             "text/plain": "bar"}))
    state["s"] = {"model_name": "FloatSliderModel", "state": {}}
    outputs.append(nbformat.v4.new_output(
        "display_data", {"application/vnd.jupyter.widget-view+json": {"model_id": "s"}}))
    outputs.insert(0, nbformat.v4.new_output("stream", name="stdout", text="FAST MODE: x"))
    cell = nbformat.v4.new_code_cell("x")
    cell.outputs = outputs
    nb = nbformat.v4.new_notebook(cells=[cell])
    nb.metadata["widgets"] = {"application/vnd.jupyter.widget-state+json": {"state": state}}
    nb.metadata["spcp_closed_widgets"] = [f"h{i}" for i in range(closed)]
    return nb


def test_progress_check_counts_bars_left_on_the_page() -> None:
    assert progress_displays(_progress_notebook(3)) == [3]
    problems = output_problems(_progress_notebook(MAX_PROGRESS + 1))
    assert len(problems) == 1 and "progress bars" in problems[0], problems
    assert output_problems(_progress_notebook(MAX_PROGRESS)) == []
    assert output_problems(_progress_notebook(MAX_PROGRESS + 3, closed=3)) == []


@pytest.mark.slow
def test_progress_check_in_a_kernel(tmp_path: Path) -> None:
    """tqdm.auto bars in a real kernel: finished bars that stay count, ``leave=False`` ones
    (closed by the kernel, so removed from the page) do not, nor do bars nested in an open one
    that spcp's ``pbar`` keeps quiet."""
    cells = [
        "from tqdm.auto import tqdm\nfrom spcp._plumbing.progress import pbar",
        "for _ in range(3):\n    for i in tqdm(range(3)):\n        pass",
        "for _ in range(3):\n    for i in tqdm(range(3), leave=False):\n        pass",
        "for _ in tqdm(range(2)):\n    for _ in range(3):\n        for i in pbar(range(3)):\n"
        "            pass",
    ]
    nb = nbformat.v4.new_notebook(cells=[nbformat.v4.new_code_cell(c) for c in cells])
    nb, _ = run_probed(nb, tmp_path, timeout_s=120)
    assert progress_displays(nb) == [0, 3, 0, 1]


def test_poll_in_slices_returns_a_pending_message_and_keeps_the_timeout(monkeypatch) -> None:
    """The harness's sliced wait: each slice is one poll of at most POLL_SLICE_S; a message
    that a slice's poll missed while the socket had it pending is returned by the next one
    (and noted); with nothing there the caller's timeout still ends the wait with Empty."""
    import asyncio

    monkeypatch.setattr(sys.modules[__name__], "POLL_SLICE_S", 0.01)

    class Socket:
        def __init__(self):
            self.pending = False

        def get(self, option):
            assert option == zmq.EVENTS
            return zmq.POLLIN if self.pending else 0

    class Channel:
        def __init__(self, miss: int | None):
            self.socket, self.miss, self.waits = Socket(), miss, []

        async def get_msg(self, timeout=None):
            self.waits.append(timeout)
            if self.miss is not None and len(self.waits) > self.miss:
                return {"msg": "reply"}
            if self.miss is not None and len(self.waits) == self.miss:
                self.socket.pending = True  # it arrived, but this poll did not see it
            await asyncio.sleep(timeout)
            raise Empty

    missed: list[str] = []
    ch = Channel(miss=3)
    _poll_in_slices(ch, missed)
    assert asyncio.run(ch.get_msg(timeout=None)) == {"msg": "reply"}
    assert ch.waits == [0.01] * 4 and len(missed) == 1 and "Channel" in missed[0]

    quiet = Channel(miss=None)
    _poll_in_slices(quiet, missed)
    t0 = time.monotonic()
    with pytest.raises(Empty):
        asyncio.run(quiet.get_msg(timeout=0.05))
    assert 0.05 <= time.monotonic() - t0 < 1.0
    assert all(w <= 0.01 for w in quiet.waits) and len(quiet.waits) >= 5 and len(missed) == 1
