"""One JSON spelling of non-finite floats for every file the Python side writes (docs/ARCHITECTURE.md,
"Formats and their owners"): the packages write JSON through :mod:`obdata.jsonfloat` only. The two
canonical config hashes are the exception: their inputs are checked finite and their bytes must not
change."""

from __future__ import annotations

import ast
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
SOURCES = [ROOT / "py/sim/src", ROOT / "py/train/src"]
HASHES = {("obsim/config.py", "hash"), ("obtrain/config.py", "config_hash")}
"""(file, function) pairs allowed to call json.dumps directly."""


def _direct_dumps(src: Path) -> list[tuple[str, str, int]]:
    """(file, innermost enclosing function or "<module>", line) of every ``json.dump(s)`` call."""
    found = []

    def visit(node: ast.AST, rel: str, fn: str) -> None:
        for child in ast.iter_child_nodes(node):
            inner = child.name if isinstance(child, (ast.FunctionDef, ast.AsyncFunctionDef)) else fn
            if (
                isinstance(child, ast.Call)
                and isinstance(child.func, ast.Attribute)
                and child.func.attr in ("dumps", "dump")
                and isinstance(child.func.value, ast.Name)
                and child.func.value.id == "json"
            ):
                found.append((rel, fn, child.lineno))
            visit(child, rel, inner)

    for f in sorted(src.rglob("*.py")):
        visit(ast.parse(f.read_text()), f.relative_to(src).as_posix(), "<module>")
    return found


def test_json_is_written_through_jsonfloat() -> None:
    calls = [c for src in SOURCES for c in _direct_dumps(src)]
    stray = sorted({(f, line) for f, fn, line in calls if (f, fn) not in HASHES})
    assert not stray, f"json.dumps outside obdata.jsonfloat: {stray}"
    allowed = {(f, fn) for f, fn, _ in calls if (f, fn) in HASHES}
    assert allowed == HASHES, allowed


def test_the_check_sees_a_direct_call(tmp_path: Path) -> None:
    (tmp_path / "m.py").write_text("import json\n\ndef w(x):\n    return json.dumps(x)\n")
    assert _direct_dumps(tmp_path) == [("m.py", "w", 4)]
