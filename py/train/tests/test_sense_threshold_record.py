"""``obtrain sense-threshold`` records tau_u in the bundle (``sensing.json``, issue 15): the file's
fields, the refreshed manifest (its sha256 listed, the dataset hash kept), and the CLI writing it
beside the node config copy. The quantile itself is computed by ``sense_threshold`` (exercised on a
real corpus by ``tests/e2e/test_demo_cut_down.py``); here it is replaced by a fixed result."""

from __future__ import annotations

import hashlib
import json
from pathlib import Path
from typing import Any

import pytest

import obtrain.sensing
from obtrain.cli import main
from obtrain.export import MANIFEST, bundle_hash
from obtrain.sensing import SENSING_FORMAT, SENSING_JSON, write_sensing_record

RESULT: dict[str, Any] = {
    "dataset_manifest_hash": "ab" * 32,
    "fold": "cal",
    "scenes": 12,
    "quantile": 0.9,
    "k": 32,
    "seed": 0,
    "views": 1,
    "tau_u": 0.0123,
    "u_quantiles": {"0.1": 0.001, "0.5": 0.005, "0.9": 0.0123},
}


def _bundle(tmp_path: Path) -> Path:
    b = tmp_path / "bundle"
    b.mkdir()
    (b / "head.json").write_text('{"latent_dim": 4}\n')
    (b / MANIFEST).write_text(json.dumps({"files": {}, "dataset_manifest_hash": "cd" * 32}) + "\n")
    return b


def _sha(p: Path) -> str:
    return hashlib.sha256(p.read_bytes()).hexdigest()


def test_record_fields_and_manifest(tmp_path: Path) -> None:
    b = _bundle(tmp_path)
    rec = write_sensing_record(b, RESULT)
    on_disk = json.loads((b / SENSING_JSON).read_text())
    assert on_disk == rec
    assert on_disk["format"] == SENSING_FORMAT
    assert on_disk["tau_u"] == RESULT["tau_u"]
    for key in ("quantile", "fold", "scenes", "k", "seed", "views", "dataset_manifest_hash", "u_quantiles"):
        assert on_disk[key] == RESULT[key], key
    assert on_disk["bundle_hash"] == bundle_hash(b)
    manifest = json.loads((b / MANIFEST).read_text())
    assert manifest["files"][SENSING_JSON] == _sha(b / SENSING_JSON)
    assert manifest["files"]["head.json"] == _sha(b / "head.json")
    # The bundle's dataset hash is kept (the record has the threshold fold's own).
    assert manifest["dataset_manifest_hash"] == "cd" * 32


def test_bad_tau_u_is_refused(tmp_path: Path) -> None:
    b = _bundle(tmp_path)
    with pytest.raises(ValueError, match="tau_u"):
        write_sensing_record(b, {**RESULT, "tau_u": float("nan")})
    assert not (b / SENSING_JSON).exists()


def test_cli_writes_the_record_and_the_config_copy(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch, capsys: pytest.CaptureFixture[str]
) -> None:
    b = _bundle(tmp_path)
    seen: dict[str, Any] = {}

    def fake(
        bundle: Path, data: Path, fold: str, quantile: float, k: int, seed: int, views: int
    ) -> dict[str, Any]:
        seen.update(bundle=bundle, fold=fold, quantile=quantile, k=k, seed=seed, views=views)
        return dict(RESULT)

    monkeypatch.setattr(obtrain.sensing, "sense_threshold", fake)
    node = tmp_path / "node.toml"
    node.write_text("[decision]\n# the threshold\ntau_u = 0.02\nk = 32\n")
    out = tmp_path / "out" / "node.toml"
    argv = ["sense-threshold", "--bundle", str(b), "--data", str(tmp_path), "--quantile", "0.9"]
    assert main([*argv, "--node-config", str(node), "--out", str(out)]) == 0
    assert seen["quantile"] == 0.9 and seen["fold"] == "cal"
    printed = json.loads(capsys.readouterr().out)
    assert printed["bundle_record"] == str(b / SENSING_JSON)
    assert json.loads((b / SENSING_JSON).read_text())["tau_u"] == RESULT["tau_u"]
    assert SENSING_JSON in json.loads((b / MANIFEST).read_text())["files"]
    assert out.read_text() == f"[decision]\n# the threshold\ntau_u = {RESULT['tau_u']!r}\nk = 32\n"
