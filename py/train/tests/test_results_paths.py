"""Results name paths relative to the checkout (``runs/...``), never the machine's absolute path:
``write_results`` makes every path under the working directory relative (``portable_paths``), and
no committed results file under docs/results holds an absolute path."""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

import pytest

from obtrain.experiments.common import portable_paths, write_results

REPO = Path(__file__).resolve().parents[3]


def _strings(obj: Any) -> list[str]:
    if isinstance(obj, dict):
        return [s for v in obj.values() for s in _strings(v)]
    if isinstance(obj, list):
        return [s for v in obj for s in _strings(v)]
    return [obj] if isinstance(obj, str) else []


def test_paths_under_the_root_become_relative(tmp_path: Path) -> None:
    root = tmp_path / "repo"
    root.mkdir()
    inside, outside = str(root / "runs" / "x" / "run"), "/elsewhere/data"
    got = portable_paths({"a": [inside, {"b": outside}], "c": 3, "d": str(root) + "-other/y"}, root)
    assert got == {"a": ["runs/x/run", {"b": outside}], "c": 3, "d": str(root) + "-other/y"}


def test_write_results_writes_relative_paths(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.chdir(tmp_path)
    res = write_results(tmp_path / "out", "E0", {"run": str(tmp_path / "runs" / "main"), "n": 1.5})
    assert res["run"] == "runs/main"
    assert json.loads((tmp_path / "out" / "E0.json").read_text())["run"] == "runs/main"


def test_committed_results_hold_no_absolute_path() -> None:
    files = sorted((REPO / "docs" / "results").rglob("*.json"))
    assert files
    for f in files:
        bad = [
            s for s in _strings(json.loads(f.read_text())) if s.startswith("/") and not s.startswith("/ob/")
        ]
        assert not bad, f"{f.relative_to(REPO)}: {bad[:3]}"
