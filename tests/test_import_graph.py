"""emos_plugin's modules import each other without a circle, counting every import (top level, inside
functions and under TYPE_CHECKING), and each module imports on its own."""

import ast
import importlib
from pathlib import Path

import pytest

PACKAGE = Path(__file__).resolve().parent.parent / "emos_plugin"
MODULES = sorted(p.stem for p in PACKAGE.glob("*.py") if p.stem != "__init__")
# the package's public names, imported on first use (``from emos_plugin import EMOS`` imports emos_plugin.emos)
HOME = {k: v.split(".")[1] for k, v in importlib.import_module("emos_plugin")._HOME.items()}


def _imports(module: str) -> set[str]:
    """The emos_plugin modules ``module`` names in any import statement."""
    tree = ast.parse((PACKAGE / f"{module}.py").read_text())
    found = set()
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            names = [a.name for a in node.names]
        elif isinstance(node, ast.ImportFrom) and node.module is not None:
            names = [node.module] + [f"{node.module}.{a.name}" for a in node.names]
        else:
            continue
        for name in names:
            parts = name.split(".")
            if parts[0] == "emos_plugin" and len(parts) > 1 and parts[1] in MODULES:
                found.add(parts[1])
            elif parts[0] == "emos_plugin" and len(parts) > 1 and parts[1] in HOME:
                found.add(HOME[parts[1]])
    found.discard(module)
    return found


def _cycle(graph: dict[str, set[str]]):
    """One import circle of ``graph`` as a list of modules, or None."""
    state: dict[str, int] = {}
    stack: list[str] = []

    def visit(node):
        state[node] = 1
        stack.append(node)
        for nxt in sorted(graph[node]):
            if state.get(nxt) == 1:
                return stack[stack.index(nxt):] + [nxt]
            if nxt not in state:
                found = visit(nxt)
                if found:
                    return found
        stack.pop()
        state[node] = 2
        return None

    for node in sorted(graph):
        if node not in state:
            found = visit(node)
            if found:
                return found
    return None


def test_the_import_graph_has_no_circle():
    graph = {m: _imports(m) for m in MODULES}
    assert graph["emos"] >= {"population", "generation", "persistence"}  # the graph is read, not empty
    assert _cycle(graph) is None, f"import circle: {' -> '.join(_cycle(graph))}"


def test_the_cycle_finder_finds_a_circle():
    assert _cycle({"a": {"b"}, "b": {"c"}, "c": {"a"}}) == ["a", "b", "c", "a"]
    assert _cycle({"a": {"b"}, "b": set()}) is None


@pytest.mark.parametrize("module", MODULES)
def test_every_module_imports(module):
    assert importlib.import_module(f"emos_plugin.{module}").__name__ == f"emos_plugin.{module}"
