"""The house's import rules, read off the source with :mod:`ast` (nothing is imported): no import
cycle inside any package (lazy and ``TYPE_CHECKING`` imports count too), the kernel imports neither
``database/`` nor ``cli/`` nor a service, and no service imports another."""

from __future__ import annotations

import ast
import functools
from pathlib import Path

from tests.helpers import REPO

ROOTS = ("shared", "database", "services", "cli")


def _module_name(path: Path) -> str:
    parts = list(path.relative_to(REPO).with_suffix("").parts)
    return ".".join(parts[:-1] if parts[-1] == "__init__" else parts)


@functools.cache
def import_graph() -> dict[str, set[str]]:
    """Module -> the project modules it names in any ``import`` (the deepest that is a module: ``from
    a.b import c`` is ``a.b.c`` where that is a module, else ``a.b``); read once per session."""
    files = {_module_name(p): p for root in ROOTS for p in (REPO / root).rglob("*.py")}
    graph: dict[str, set[str]] = {}
    for name, path in files.items():
        package = name if path.name == "__init__.py" else name.rpartition(".")[0]
        targets: set[str] = set()
        for node in ast.walk(ast.parse(path.read_text(), str(path))):
            if isinstance(node, ast.Import):
                targets |= {a.name for a in node.names}
            elif isinstance(node, ast.ImportFrom):
                base = node.module or ""
                if node.level:
                    up = package.split(".")[: len(package.split(".")) - node.level + 1]
                    base = ".".join([*up, base] if base else up)
                targets |= {f"{base}.{a.name}" if f"{base}.{a.name}" in files else base for a in node.names}
        graph[name] = {t for t in targets if t in files and t != name}
    return graph


def cycles(graph: dict[str, set[str]]) -> list[list[str]]:
    """The strongly connected components of more than one module (Tarjan)."""
    index: dict[str, int] = {}
    low: dict[str, int] = {}
    stack: list[str] = []
    out: list[list[str]] = []

    def visit(v: str) -> None:
        index[v] = low[v] = len(index)
        stack.append(v)
        for w in graph[v]:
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
                out.append(sorted(component))

    for v in sorted(graph):
        if v not in index:
            visit(v)
    return out


def test_no_import_cycle_inside_a_package():
    assert cycles(import_graph()) == []


def test_the_kernel_and_the_services_import_only_downward():
    graph = import_graph()
    for module, targets in graph.items():
        if module.startswith("shared"):
            assert not {t for t in targets if t.split(".")[0] in ("database", "services", "cli")}, module
        if module.startswith("services."):
            wing = module.split(".")[1]
            assert not {t for t in targets if t.startswith("cli") or
                        (t.startswith("services.") and t.split(".")[1] != wing)}, module


def test_the_cycle_finder_finds_a_cycle():
    assert cycles({"a": {"b"}, "b": {"c"}, "c": {"a"}, "d": {"a"}}) == [["a", "b", "c"]]
