"""The bundle manifest's one writer and reader (obdata.bundle) and the run folder's names
(obdata.runs): hashes checked with the file named, the bundle hash over the model files only,
metrics lines with non-finite values spelled and read back."""

from __future__ import annotations

import json
import math
from pathlib import Path

import pytest

from obdata import bundle, runs


def test_manifest_lists_every_file_and_catches_a_changed_one(tmp_path: Path) -> None:
    (tmp_path / "head.json").write_text("{}\n")
    (tmp_path / "calibration.json").write_text("{}\n")
    man = bundle.write_manifest(tmp_path, "abc")
    assert sorted(man["files"]) == ["calibration.json", "head.json"] and man["dataset_manifest_hash"] == "abc"
    assert bundle.read_manifest(tmp_path)["files"] == man["files"]
    h = bundle.bundle_hash(tmp_path)
    (tmp_path / "calibration.json").write_text('{"x": 1}\n')
    assert bundle.bundle_hash(tmp_path) == h  # calibration is not part of the model
    with pytest.raises(bundle.BundleError, match=r"files\.calibration\.json: sha256 does not match"):
        bundle.read_manifest(tmp_path)
    (tmp_path / "head.json").write_text('{"y": 2}\n')
    assert bundle.bundle_hash(tmp_path) != h
    (tmp_path / "manifest.json").write_text(json.dumps({"files": 3}))
    with pytest.raises(bundle.BundleError, match="field 'files'"):
        bundle.read_manifest(tmp_path)


def test_metrics_lines_spell_non_finite_values(tmp_path: Path) -> None:
    runs.append_metrics(tmp_path, {"epoch": 0, "val_auc": math.nan, "loss": 1.5})
    runs.append_metrics(tmp_path, {"epoch": 1, "val_auc": 0.75, "loss": math.inf})
    text = (tmp_path / runs.METRICS).read_text()
    assert '"val_auc": "nan"' in text and "NaN" not in text
    back = runs.read_metrics(tmp_path)
    assert math.isnan(back[0]["val_auc"]) and back[1]["loss"] == math.inf and back[1]["val_auc"] == 0.75
    assert runs.checkpoint_path(tmp_path) == tmp_path / runs.CHECKPOINT and not runs.is_run(tmp_path)
