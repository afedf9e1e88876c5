"""Tiny MuJoCo corpus end to end: obsim generate (the session fixture `tiny_corpus`), obtrain fit, export,
calibrate, score."""

from __future__ import annotations

import json
from pathlib import Path

import outcome_bottleneck as ob
import outcome_bottleneck.conformal
from obtrain.cli import main as cli_main
from obtrain.encoder import load_encoder

# The repository root (py/train/tests/<file> -> three levels up).
REPO = Path(__file__).resolve().parents[3]


def test_tiny_mujoco_corpus_end_to_end(tiny_corpus: Path, tmp_path: Path) -> None:
    data = tiny_corpus
    run, bundle = tmp_path / "run", tmp_path / "bundle"
    cfg = str(REPO / "configs/train/tiny.toml")
    assert (
        cli_main(
            [
                "fit",
                "--data",
                str(data),
                "--config",
                cfg,
                "--out",
                str(run),
                "--threads",
                "1",
                "--no-progress",
            ]
        )
        == 0
    )
    assert cli_main(["export", "--run", str(run), "--out", str(bundle)]) == 0
    # The tiny calibration fold has 2 scenes: alpha = 0.5 is the smallest level
    # the crate accepts there (n >= ceil(1/alpha - 1)).
    assert cli_main(["calibrate", "--bundle", str(bundle), "--data", str(data), "--alpha", "0.5"]) == 0
    out = tmp_path / "score.json"
    assert (
        cli_main(["score", "--bundle", str(bundle), "--data", str(data), "--fold", "test", "--out", str(out)])
        == 0
    )
    res = json.loads(out.read_text())
    assert res["n_scenes"] == 3 and res["conformal"]["n_calibration"] >= 1
    assert 0.0 <= res["top1_success"] <= 1.0
    spec = json.loads((bundle / "encoder.json").read_text())
    assert spec["kind"] == "small_cnn" and spec["view_shape"] == [4, 96, 96] and spec["latent_dim"] == 16
    manifest = json.loads((bundle / "manifest.json").read_text())
    assert set(manifest["files"]) == {
        "head.safetensors",
        "head.json",
        "encoder.safetensors",
        "encoder.json",
        "calibration.json",
    }
    assert ob.Head.load(bundle).latent_dim == 16 and load_encoder(bundle).latent_dim == 16
    assert ob.conformal.Calibration.read(bundle / "calibration.json").alpha == 0.5
