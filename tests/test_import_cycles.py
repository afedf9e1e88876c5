"""No import circle inside a Python package of the project: for obdata, obsim and obtrain, every
``import`` / ``from ... import`` of the package's own modules (at module level or inside a
function) forms a graph without cycles. Between the packages the imports run one way
(``tests/test_layers.py``; docs/ARCHITECTURE.md, "Python layers")."""

from __future__ import annotations

import ast
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
PACKAGES = {"obdata": ROOT / "py/data/src", "obtrain": ROOT / "py/train/src", "obsim": ROOT / "py/sim/src"}


def module_imports(src: Path, package: str) -> dict[str, set[str]]:
    """Module of ``package`` (under ``src``) -> every module it imports by absolute name, at module
    level or inside a function (also used by tests/test_layers.py)."""
    out: dict[str, set[str]] = {}
    for f in sorted((src / package).rglob("*.py")):
        parts = f.relative_to(src).with_suffix("").parts
        name = ".".join(parts[:-1] if parts[-1] == "__init__" else parts)
        deps: set[str] = set()
        for node in ast.walk(ast.parse(f.read_text())):
            if isinstance(node, ast.ImportFrom) and node.module and node.level == 0:
                deps.add(node.module)
            elif isinstance(node, ast.Import):
                deps.update(a.name for a in node.names)
        out[name] = deps
    return out


def _graph(package: str, src: Path) -> dict[str, set[str]]:
    return {
        name: {d for d in deps if d.split(".")[0] == package and d != name and d != package}
        for name, deps in module_imports(src, package).items()
    }


def _cycle(graph: dict[str, set[str]]) -> list[str] | None:
    state: dict[str, int] = {}
    stack: list[str] = []

    def visit(node: str) -> list[str] | None:
        state[node] = 1
        stack.append(node)
        for dep in sorted(graph.get(node, ())):
            if state.get(dep) == 1:
                return [*stack[stack.index(dep) :], dep]
            if dep not in state and (found := visit(dep)) is not None:
                return found
        stack.pop()
        state[node] = 2
        return None

    for node in sorted(graph):
        if node not in state and (found := visit(node)) is not None:
            return found
    return None


@pytest.mark.parametrize("package", sorted(PACKAGES))
def test_no_import_cycle_inside_the_package(package: str) -> None:
    graph = _graph(package, PACKAGES[package])
    assert len(graph) > 5
    cycle = _cycle(graph)
    assert cycle is None, " -> ".join(cycle or [])


def test_the_cycle_finder_finds_one() -> None:
    assert _cycle({"a": {"b"}, "b": {"c"}, "c": {"a"}}) == ["a", "b", "c", "a"]
    assert _cycle({"a": {"b"}, "b": set()}) is None
