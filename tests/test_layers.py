"""The layers import downward only, read statically from every import statement.

docs/ARCHITECTURE.md draws the layers; :data:`LAYERS` declares them, bottom first. Every
``import`` / ``from ... import`` of a project module in ``spcp/`` and ``widgets/``, at module
level, inside a function or under ``TYPE_CHECKING``, must name a module of its own layer or
one below. Inside a layer the modules form no circle. A function-local import of a project
module is allowed only in the commands (a command imports its library when it runs, so that
``spcp --help`` stays light) or where a ``# deferred: <why>`` comment on the import says which
heavy library it keeps out of the importing module. The checks run on source text, so an
import hidden in a function that no test calls is seen as well; ``test_*_can_fail`` shows each
check catching a planted violation. No private name (`_x`) is taken from another project module.
"""
from __future__ import annotations

import ast
from dataclasses import dataclass
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]

#: the layers, bottom first; a module may import its own layer and the ones below
LAYERS: tuple[tuple[str, ...], ...] = (
    ("spcp._plumbing",),
    ("spcp.physics",),
    ("spcp.ingest",),
    ("spcp.models",),
    ("spcp.planning",),
    ("spcp.export",),
    ("spcp.booth",),
    ("spcp.figures",),
    ("spcp.experiments",),
    ("widgets",),
    ("spcp.commands", "spcp.cli"),
)
#: packages whose modules may import project modules inside functions without a comment
LOCAL_IMPORTS_ALLOWED = ("spcp.commands", "spcp.cli")
DEFERRED = "# deferred:"


@dataclass(frozen=True)
class Edge:
    source: str      # importing module
    target: str      # imported project module
    line: int
    local: bool      # inside a function
    deferred: bool   # carries a "# deferred: ..." comment


def module_name(path: Path) -> str:
    rel = path.relative_to(ROOT).with_suffix("")
    parts = list(rel.parts)
    if parts[-1] == "__init__":
        parts = parts[:-1]
    return ".".join(parts)


def project_modules() -> dict[str, Path]:
    return {module_name(p): p for top in ("spcp", "widgets") for p in (ROOT / top).rglob("*.py")}


def _resolve(name: str, modules: dict[str, Path]) -> str | None:
    """The project module an imported dotted name refers to (a module, or a name in one)."""
    while name:
        if name in modules:
            return name
        name = name.rpartition(".")[0]
    return None


def imports(source: str, text: str, modules: dict[str, Path]) -> list[Edge]:
    """Every import of a project module in one module's source."""
    tree = ast.parse(text)
    lines = text.splitlines()
    local_nodes: set[int] = set()
    for fn in ast.walk(tree):
        if isinstance(fn, (ast.FunctionDef, ast.AsyncFunctionDef, ast.Lambda)):
            local_nodes.update(id(n) for n in ast.walk(fn)
                               if isinstance(n, (ast.Import, ast.ImportFrom)))
    is_pkg = modules[source].name == "__init__.py"
    out = []
    for node in ast.walk(tree):
        names: list[str] = []
        if isinstance(node, ast.Import):
            names = [a.name for a in node.names]
        elif isinstance(node, ast.ImportFrom):
            if node.level:
                base = source.split(".")
                keep = len(base) - node.level + (1 if is_pkg else 0)
                mod = ".".join(base[:keep] + ([node.module] if node.module else []))
            else:
                mod = node.module or ""
            names = [f"{mod}.{a.name}" for a in node.names]
        else:
            continue
        seg = "\n".join(lines[node.lineno - 1:node.end_lineno])
        for name in names:
            target = _resolve(name, modules)
            if target is not None and target != source:
                out.append(Edge(source, target, node.lineno, id(node) in local_nodes,
                                DEFERRED in seg))
    return out


def layer_of(module: str) -> int | None:
    """Index in :data:`LAYERS` (the root package ``spcp`` counts as the bottom), or None."""
    if module == "spcp":
        return 0
    for i, packages in enumerate(LAYERS):
        if any(module == p or module.startswith(p + ".") for p in packages):
            return i
    return None


def all_edges() -> list[Edge]:
    modules = project_modules()
    return [e for m, p in sorted(modules.items())
            for e in imports(m, p.read_text(encoding="utf-8"), modules)]


def upward(edges: list[Edge]) -> list[str]:
    bad = []
    for e in edges:
        a, b = layer_of(e.source), layer_of(e.target)
        if a is None or b is None or b > a:
            bad.append(f"{e.source}:{e.line} imports {e.target}")
    return bad


def undeclared_local(edges: list[Edge]) -> list[str]:
    return [f"{e.source}:{e.line} imports {e.target} inside a function"
            for e in edges if e.local and not e.deferred
            and not any(e.source == p or e.source.startswith(p + ".")
                        for p in LOCAL_IMPORTS_ALLOWED)]


def circles(edges: list[Edge]) -> list[list[str]]:
    """Strongly connected sets of more than one module (Tarjan)."""
    graph: dict[str, set[str]] = {}
    for e in edges:
        graph.setdefault(e.source, set()).add(e.target)
        graph.setdefault(e.target, set())
    index: dict[str, int] = {}
    low: dict[str, int] = {}
    stack: list[str] = []
    on: set[str] = set()
    found: list[list[str]] = []

    def visit(v: str) -> None:
        index[v] = low[v] = len(index)
        stack.append(v)
        on.add(v)
        for w in sorted(graph[v]):
            if w not in index:
                visit(w)
                low[v] = min(low[v], low[w])
            elif w in on:
                low[v] = min(low[v], index[w])
        if low[v] == index[v]:
            comp = []
            while True:
                w = stack.pop()
                on.discard(w)
                comp.append(w)
                if w == v:
                    break
            if len(comp) > 1:
                found.append(sorted(comp))

    for v in sorted(graph):
        if v not in index:
            visit(v)
    return found


def _parents_are_packages(edges: list[Edge]) -> list[Edge]:
    """A module's import of its own package (``from spcp.models import x`` for a submodule
    x) is the submodule import, not an import of the package's ``__init__``."""
    return [e for e in edges if not e.source.startswith(e.target + ".")]


def test_every_module_belongs_to_a_layer():
    assert [m for m in project_modules() if layer_of(m) is None] == []


def test_imports_go_downward_only():
    assert upward(all_edges()) == []


def test_function_local_imports_are_commands_or_declared_deferrals():
    assert undeclared_local(all_edges()) == []


def test_no_circle_of_imports():
    assert circles(_parents_are_packages(all_edges())) == []


def _planted(source: str, text: str, *also: str) -> list[Edge]:
    """The edges of a module that does not exist, as if ``source`` (and ``also``) did."""
    extra = {m: ROOT / (m.replace(".", "/") + ".py") for m in (source, *also)}
    return imports(source, text, {**project_modules(), **extra})


def test_upward_check_can_fail():
    planted = _planted("spcp.planning.planted",
                       "def f():\n    from spcp.experiments.closed_loop import run_case\n")
    assert upward(planted) == ["spcp.planning.planted:2 imports spcp.experiments.closed_loop"]
    typing_only = _planted("spcp.physics.planted",
                           "from typing import TYPE_CHECKING\nif TYPE_CHECKING:\n"
                           "    from spcp.ingest.capture import Capture\n")
    assert upward(typing_only) == ["spcp.physics.planted:3 imports spcp.ingest.capture"]


def test_local_import_check_can_fail():
    plain = _planted("spcp.planning.planted", "def f():\n    import spcp.planning.raster\n")
    assert undeclared_local(plain) == [
        "spcp.planning.planted:2 imports spcp.planning.raster inside a function"]
    declared = _planted("spcp.planning.planted",
                        "def f():\n    import spcp.planning.raster  # deferred: x\n")
    assert undeclared_local(declared) == []
    command = _planted("spcp.commands.planted", "def run():\n    import spcp.planning.raster\n")
    assert undeclared_local(command) == []


def test_circle_check_can_fail():
    a = _planted("spcp.planning.score", "from spcp.planning.planted import x\n",
                 "spcp.planning.planted")
    b = _planted("spcp.planning.planted", "def f():\n    from spcp.planning.score import y\n")
    assert circles(a + b) == [["spcp.planning.planted", "spcp.planning.score"]]


def test_loading_a_model_needs_no_point_cloud_stack():
    """A model file is read (and predicts) without open3d or the capture/dataset modules:
    the models take arrays, the ingest layer gives them only its schema and palette."""
    import json
    import subprocess
    import sys

    code = ("import sys, json; import spcp.models.registry, spcp.models.train, "
            "spcp.models.evaluation, spcp.models.gun; print(json.dumps(sorted(sys.modules)))")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                         check=True)
    loaded = json.loads(out.stdout.strip().splitlines()[-1])
    heavy = ("open3d", "spcp.ingest.dataset", "spcp.ingest.coverage", "spcp.ingest.capture",
             "spcp.ingest.clouds")
    assert [m for m in loaded if any(m == h or m.startswith(h + ".") for h in heavy)] == []


def private_imports(source: str, text: str, modules: dict[str, Path]) -> list[str]:
    """Private names (``_x``) a module takes from another project module: imported by name,
    or read as an attribute of an imported project module."""
    tree = ast.parse(text)
    bad, aliases = [], {}
    for node in ast.walk(tree):
        if isinstance(node, ast.ImportFrom) and not node.level and node.module:
            for a in node.names:
                full = f"{node.module}.{a.name}"
                if full in modules:  # a module imported by name: remember its alias
                    aliases[a.asname or a.name] = full
                elif _resolve(node.module, modules) not in (None, source) \
                        and a.name.startswith("_") and not a.name.startswith("__"):
                    bad.append(f"{source}:{node.lineno} imports {node.module}.{a.name}")
        elif isinstance(node, ast.Import):
            for a in node.names:
                if a.asname and a.name in modules:
                    aliases[a.asname] = a.name
    for node in ast.walk(tree):
        if isinstance(node, ast.Attribute) and isinstance(node.value, ast.Name) \
                and node.value.id in aliases and aliases[node.value.id] != source \
                and node.attr.startswith("_") and not node.attr.startswith("__"):
            bad.append(f"{source}:{node.lineno} reads {aliases[node.value.id]}.{node.attr}")
    return bad


def test_no_private_name_crosses_modules():
    modules = project_modules()
    assert [b for m, p in sorted(modules.items())
            for b in private_imports(m, p.read_text(encoding="utf-8"), modules)] == []


def test_private_name_check_can_fail():
    modules = project_modules()
    text = ("from spcp.ingest.coverage import _changed_threshold\n"
            "from spcp.booth import protocols\nprotocols._tilted\n")
    assert private_imports("spcp.planning.planted", text, modules) == [
        "spcp.planning.planted:1 imports spcp.ingest.coverage._changed_threshold",
        "spcp.planning.planted:3 reads spcp.booth.protocols._tilted"]
