"""alpha_omega (docs/sensing.md, Eq. acq): training, the bundle files and manifest, the CLI,
and the Rust inference (``outcome_bottleneck.Acquisition``) against the torch reference.

Seeds: latents and targets from ``numpy.random.default_rng`` with the seeds written
below; network initialisation and row order from :class:`AcquisitionConfig.seed`.
"""

from __future__ import annotations

import hashlib
import json
import shutil
from pathlib import Path

import numpy as np
import pytest
import torch
from safetensors.numpy import load_file

import outcome_bottleneck as ob
from obtrain.acquisition import (
    AcquisitionConfig,
    TrainingSet,
    export_acquisition,
    fit_acquisition,
    load_acquisition_config,
    load_acquisition_torch,
    training_set,
)
from obtrain.cli import main as cli_main
from obtrain.config import ConfigError
from obtrain.sensing import Lookahead

REPO = Path(__file__).resolve().parents[3]
FIXTURE = REPO / "tests" / "fixtures" / "bundle-tiny"
D, N_V = 64, 8


def bundle_copy(tmp_path: Path) -> Path:
    out = tmp_path / "bundle"
    shutil.copytree(FIXTURE, out, ignore=shutil.ignore_patterns("generate.py"))
    return out


def synthetic_set(n: int, seed: int) -> TrainingSet:
    """Latents ~ N(0, 1) / logvar ~ U(-3, 0), and a known gain per viewpoint:
    IG(b) = 1e-3 (tanh(mu_b) + 0.5 (logvar_0 + 1.5) - 0.5 [b == 0]) (learnable, partly negative)."""
    rng = np.random.default_rng(seed)
    mu0 = rng.standard_normal((n, D)).astype(np.float32)
    lv0 = rng.uniform(-3.0, 0.0, (n, D)).astype(np.float32)
    ig = 1e-3 * (np.tanh(mu0[:, :N_V]) + 0.5 * (lv0[:, :1] + 1.5) - 0.5 * (np.arange(N_V) == 0))
    la = Lookahead(0, mu0, lv0, np.repeat(mu0[:, None], N_V, 1), np.repeat(lv0[:, None], N_V, 1))
    return TrainingSet(la, np.full(n, 0.01), ig.astype(np.float64), "synthetic")


@pytest.fixture(scope="module")
def trained() -> tuple[torch.nn.Module, dict[str, object], TrainingSet]:
    ts = synthetic_set(1200, 0)
    net, report = fit_acquisition(ts, AcquisitionConfig(hidden=(64, 64), epochs=60, lr=3e-3))
    return net, report, ts


def test_fit_learns_a_known_gain(trained: tuple[torch.nn.Module, dict[str, object], TrainingSet]) -> None:
    net, report, _ = trained
    assert report["rows"] == 1200 * N_V and report["n_viewpoints"] == N_V
    assert 0.2 < float(report["negative_target_fraction"]) < 0.8  # type: ignore[arg-type]
    assert float(report["train_r2"]) > 0.95, report  # type: ignore[arg-type]
    held_out = synthetic_set(200, 1)
    with torch.no_grad():
        la = held_out.lookahead
        pred = net.scores(torch.from_numpy(la.mu0), torch.from_numpy(la.logvar0))
    err = pred.numpy() - held_out.ig
    r2 = 1 - np.mean(err**2) / np.var(held_out.ig)
    # Measured 0.896 held out; in U units: the target scale is folded back into the output layer.
    assert r2 > 0.85, r2


def test_files_manifest_and_rust_scores_match_torch(
    trained: tuple[torch.nn.Module, dict[str, object], TrainingSet], tmp_path: Path
) -> None:
    net, _, _ = trained
    bundle = bundle_copy(tmp_path)
    before = json.loads((bundle / "manifest.json").read_text())
    export_acquisition(net, bundle, "c" * 64)  # type: ignore[arg-type]
    spec = json.loads((bundle / "acquisition.json").read_text())
    assert spec == {
        "schema_version": 1,
        "latent_dim": D,
        "n_viewpoints": N_V,
        "hidden": [64, 64],
        "activation": "silu",
        "input": ["mu", "logvar", "viewpoint_one_hot"],
        "target": "ig_true",
        "config_hash": "c" * 64,
    }
    tensors = load_file(str(bundle / "acquisition.safetensors"))
    shapes = {n: t.shape for n, t in tensors.items()}
    assert shapes == {
        "layers.0.weight": (64, 2 * D + N_V),
        "layers.0.bias": (64,),
        "layers.1.weight": (64, 64),
        "layers.1.bias": (64,),
        "out.weight": (1, 64),
        "out.bias": (1,),
    }
    assert all(t.dtype == np.float32 for t in tensors.values())
    manifest = json.loads((bundle / "manifest.json").read_text())
    for name in ("acquisition.json", "acquisition.safetensors"):
        assert manifest["files"][name] == hashlib.sha256((bundle / name).read_bytes()).hexdigest()
    kept = {n: h for n, h in before["files"].items() if not n.startswith("acquisition.")}
    assert kept and {n: manifest["files"][n] for n in kept} == kept  # head, encoder, calibration entries
    assert manifest["dataset_manifest_hash"] == before["dataset_manifest_hash"]

    # The Rust inference against the torch reference (docs/sensing.md: within 1e-5).
    rust = ob.Acquisition.load(bundle)
    ref = load_acquisition_torch(bundle)
    assert (rust.latent_dim, rust.n_viewpoints, list(rust.hidden)) == (D, N_V, [64, 64])
    rng = np.random.default_rng(5)
    worst = 0.0
    for _ in range(64):
        mu = rng.standard_normal(D).astype(np.float32)
        lv = rng.uniform(-3.0, 0.0, D).astype(np.float32)
        got = np.asarray(rust.scores(mu, lv), dtype=np.float64)
        with torch.no_grad():
            want = net.scores(torch.from_numpy(mu), torch.from_numpy(lv)).double().numpy()
            again = ref.scores(torch.from_numpy(mu), torch.from_numpy(lv)).double().numpy()
        np.testing.assert_array_equal(want, again)  # the files hold exactly the trained net
        worst = max(worst, float(np.max(np.abs(got - want))))
        assert rust.best_viewpoint(mu, lv) == int(np.argmax(got))
    assert worst <= 1e-5, worst

    # The manifest is what the Rust loader checks: a changed file is refused.
    raw = bytearray((bundle / "acquisition.safetensors").read_bytes())
    raw[-1] ^= 1
    (bundle / "acquisition.safetensors").write_bytes(bytes(raw))
    with pytest.raises(ValueError, match="acquisition"):
        ob.Acquisition.load(bundle)


def test_config_refuses_unknown_keys(tmp_path: Path) -> None:
    p = tmp_path / "acq.toml"
    p.write_text("[acquisition]\nepochs = 3\nhiden = [4]\n")
    with pytest.raises(ConfigError, match="unknown key 'hiden'"):
        load_acquisition_config(p)
    p.write_text("[acquisition]\nepochs = 0\n")
    with pytest.raises(ConfigError, match="epochs must be >= 1"):
        load_acquisition_config(p)
    assert load_acquisition_config(REPO / "configs/train/acquisition.toml") == AcquisitionConfig()


def test_cli_on_a_tiny_mujoco_corpus(tiny_corpus: Path, tmp_path: Path) -> None:
    """`obtrain acquisition` end to end: configs/sim/tiny.toml's 6 training scenes (8 ring views
    each) through the fixture bundle (its encoder takes the tiny config's 96 x 96 views)."""
    data = tiny_corpus
    bundle = bundle_copy(tmp_path)
    cfg = tmp_path / "acq.toml"
    cfg.write_text("[acquisition]\nepochs = 20\nhidden = [32]\ntarget_samples = 16\n")
    assert cli_main(["acquisition", "--bundle", str(bundle), "--data", str(data), "--config", str(cfg)]) == 0
    rust = ob.Acquisition.load(bundle)
    assert rust.n_viewpoints == 8 and rust.latent_dim == 64
    manifest = json.loads((bundle / "manifest.json").read_text())
    assert {"acquisition.json", "acquisition.safetensors"} <= set(manifest["files"])
    # fusion_inside_encoder, extended (issue 15): the first view is recorded and never chosen.
    assert json.loads((bundle / "acquisition.json").read_text())["first_view"] == 0
    for seed in range(8):
        rng = np.random.default_rng(seed)
        mu = rng.standard_normal(64).astype(np.float32)
        logvar = (rng.standard_normal(64) - 1.0).astype(np.float32)
        assert rust.best_viewpoint(mu, logvar) != 0
    # The targets: re-fusing ring view 0 with itself gains nothing; gains keep their sign.
    ts = training_set(bundle, data, load_acquisition_config(cfg))
    assert ts.ig.shape == (6, 8)
    assert np.all(np.abs(ts.ig[:, 0]) < 1e-6)
    assert np.all(np.isfinite(ts.ig)) and np.any(ts.ig[:, 1:] != 0)
