"""The package layers (DEVELOPERS.md, "Dependencies"): ``planner -> robots -> solvers``, no import
cycle inside ``planner``, and no lower part of ``planner`` importing the parts that drive it.

The import graph is read from the source with :mod:`ast` (top-level and function-level imports
alike: a lazy import is still a dependency), so nothing is imported to check it."""

from __future__ import annotations

import ast
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
PACKAGES = ("planner", "robots", "solvers")
# entry points and runners: only they may import each other (and everything below them)
TOP = ("planner.cli", "planner.bench", "planner.validation")
# Known cycles left by work in flight, each edge named with why it is still there: none.
KNOWN_CYCLE_EDGES: set[tuple[str, str]] = set()


def _module_name(path: Path) -> str:
    parts = list(path.relative_to(ROOT).with_suffix("").parts)
    return ".".join(parts[:-1] if parts[-1] == "__init__" else parts)


def import_graph() -> dict[str, dict[str, int]]:
    """{module: {imported module of this repository: first line}} over the three packages."""
    files = {_module_name(p): p for pkg in PACKAGES for p in (ROOT / pkg).rglob("*.py")}

    def resolve(name: str) -> str | None:
        while name and name not in files:
            name = name.rpartition(".")[0]
        return name or None

    graph: dict[str, dict[str, int]] = {}
    for module, path in files.items():
        package = module.split(".") if path.name == "__init__.py" else module.split(".")[:-1]
        edges: dict[str, int] = {}
        for node in ast.walk(ast.parse(path.read_text(), str(path))):
            if isinstance(node, ast.Import):
                names = [a.name for a in node.names]
            elif isinstance(node, ast.ImportFrom):
                base = node.module or ""
                if node.level:
                    base = ".".join(package[:len(package) - node.level + 1] + ([base] if base else []))
                names = [base] + [f"{base}.{a.name}" for a in node.names]
            else:
                continue
            for name in names:
                target = resolve(name)
                if target and target != module:
                    edges.setdefault(target, node.lineno)
        graph[module] = edges
    return graph


def cycles(graph: dict[str, dict[str, int]], prefix: str) -> list[list[str]]:
    """Strongly connected components (more than one module) among the modules under ``prefix``."""
    nodes = [m for m in graph if m == prefix or m.startswith(prefix + ".")]
    index: dict[str, int] = {}
    low: dict[str, int] = {}
    stack: list[str] = []
    found: list[list[str]] = []

    def visit(v: str) -> None:      # Tarjan; the graph is a few hundred modules deep at most
        index[v] = low[v] = len(index)
        stack.append(v)
        for w in graph[v]:
            if w not in nodes or (v, w) in KNOWN_CYCLE_EDGES:
                continue
            if w not in index:
                visit(w)
                low[v] = min(low[v], low[w])
            elif w in stack:
                low[v] = min(low[v], index[w])
        if low[v] == index[v]:
            component = []
            while True:
                w = stack.pop()
                component.append(w)
                if w == v:
                    break
            if len(component) > 1:
                found.append(sorted(component))

    for v in nodes:
        if v not in index:
            visit(v)
    return found


def _edges(graph, source: str, target: str) -> list[str]:
    def under(m: str, p: str) -> bool:
        return m == p or m.startswith(p + ".")

    return [f"{a} -> {b} (line {line})" for a, out in graph.items() if under(a, source)
            for b, line in out.items() if under(b, target)]


def test_no_import_cycle_in_planner():
    graph = import_graph()
    found = cycles(graph, "planner")
    detail = [f"{c}: " + "; ".join(f"{a} -> {b} (line {graph[a][b]})" for a in c for b in graph[a] if b in c)
              for c in found]
    assert not found, "\n".join(detail)


def test_robots_never_imports_planner():
    assert not _edges(import_graph(), "robots", "planner")


def test_solvers_imports_neither_robots_nor_planner():
    graph = import_graph()
    assert not _edges(graph, "solvers", "robots") + _edges(graph, "solvers", "planner")


def test_lower_planner_layers_do_not_import_the_entry_points():
    """Only the CLI, the benches and the validation suites drive the rest: nothing below them
    (datasets, fitting, service, executor, ...) imports one of them back."""
    graph = import_graph()
    parts = {".".join(m.split(".")[:2]) for m in graph if m.startswith("planner.")} - set(TOP)
    back = [e for low in sorted(parts) for top in TOP for e in _edges(graph, low, top)]
    assert not back, "\n".join(back)


def test_the_graph_sees_lazy_imports():
    """A function-level import counts (the batch used to reach crp plan's writers that way)."""
    graph = import_graph()
    assert "planner.pipeline" in graph["planner.batch"]
    assert "planner.plots" in graph["planner.outputs"]
