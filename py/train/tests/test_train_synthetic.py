"""Synthetic-oracle training end to end: fit, export, calibrate, score through the
Rust head, and coverage through the conformal crate (DESIGN §7, issue acceptance).

Sizes: train 4000 / val 500 / cal 2000 scenes of 4 candidates, test 64,000
scenes of 2 candidates; coverage is measured on one seeded candidate per test
scene (64,000 points less the few whose chosen candidate is not executable).
"""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

import numpy as np
import pytest
import torch
from synthetic_data import fold_arrays, true_success_probability, write_dataset

import outcome_bottleneck as ob
from obtrain.calibrate import calibrate_bundle
from obtrain.cli import main as cli_main
from obtrain.config import load_fit_config
from obtrain.data import load_dataset
from obtrain.export import export_bundle
from obtrain.fit import fit, load_run
from obtrain.metrics import within_scene_auc
from obtrain.score import coverage_metrics, fold_metrics, score_fold

# The repository root (py/train/tests/<file> -> three levels up).
REPO = Path(__file__).resolve().parents[3]

SIZES = {"train": 4000, "val": 500, "cal": 2000, "test": 64_000}


@pytest.fixture(scope="module")
def trained(tmp_path_factory: pytest.TempPathFactory) -> dict[str, Any]:
    root = tmp_path_factory.mktemp("synth")
    data = write_dataset(root / "data", SIZES, n_cand=4, n_cand_by_fold={"test": 2}, seed=0)
    config = load_fit_config(REPO / "configs" / "train" / "synthetic.toml")
    result = fit(data, config, root / "run", progress=False)
    bundle = export_bundle(root / "run", root / "bundle")
    cal = calibrate_bundle(bundle, data, "cal", alpha=0.1, protocol="one-per-scene", seed=0)
    test = load_dataset(data, ("test",)).folds["test"]
    scored = score_fold(bundle, test, k=8, seed=0)
    return {
        "data": data,
        "run": root / "run",
        "bundle": bundle,
        "history": result.history,
        "cal": cal,
        "test": test,
        "scored": scored,
    }


def test_synthetic_loss_falls(trained: dict[str, Any]) -> None:
    h = trained["history"]
    assert len(h) == 10
    # The loss over the last epoch is well below the first (same rate weight
    # after the anneal, so compare D_succ too).
    assert h[-1]["train_loss"] < h[0]["train_loss"] - 1.0
    assert h[-1]["train_D_succ"] < h[0]["train_D_succ"] - 0.08
    assert h[-1]["val_D_succ"] < 0.62 < h[0]["val_D_succ"]
    for key in (
        "val_D_margin",
        "val_D_slip",
        "val_R_nats",
        "val_pooled_auc",
        "val_within_auc",
        "val_action_response",
    ):
        assert isinstance(h[-1][key], float)
    lines = (trained["run"] / "metrics.jsonl").read_text().splitlines()
    assert [json.loads(x)["epoch"] for x in lines] == list(range(1, 11))
    info = json.loads((trained["run"] / "config.json").read_text())
    assert (
        info["seed"] == 0
        and len(info["dataset_manifest_hash"]) == 64
        and info["config"]["model"]["encoder"] == "mlp"
    )


def test_synthetic_within_scene_auc_above_threshold(trained: dict[str, Any]) -> None:
    # Threshold 0.70. References on the same test fold: the oracle's true
    # P[success | x, a] reaches ~0.87 (Bayes ceiling, printed below) and the best
    # action-only score (the true logit with u = 0, i.e. what a head ignoring z
    # can learn) ~0.60; 0.70 sits between them, so passing needs the encoder to
    # carry the manipulation-relevant u = x[:3], not just an action prior. With
    # ~32,000 test scenes holding both labels the AUC's standard error is ~0.002.
    test = trained["test"]
    arrays = fold_arrays(SIZES["test"], 2, 2, 0, "test")
    oracle, _ = within_scene_auc(true_success_probability(arrays), test.success, test.executable)
    prior_only = -0.5 * test.actions[..., 6] ** 2
    prior, _ = within_scene_auc(prior_only, test.success, test.executable)
    m = fold_metrics(trained["scored"]["s"], test)
    print(f"within-scene AUC: trained {m['within_auc']:.4f}, oracle {oracle:.4f}, action prior {prior:.4f}")
    assert prior < 0.65 and oracle > 0.75
    assert m["within_auc"] > 0.70
    assert m["within_auc"] < oracle + 0.005
    assert m["within_scenes"] > 25_000


def test_synthetic_coverage_within_three_standard_errors(trained: dict[str, Any]) -> None:
    # One-per-scene calibration on the 2000-scene calibration fold (n ~ 1980
    # after dropping non-executable choices). Given the calibration, coverage is
    # Beta(k, n + 1 - k) with sd sqrt(alpha (1 - alpha) / (n + 2)) ~ 0.0067; the
    # 64,000-point test adds sqrt(0.09 / 64,000) ~ 0.0012; SE ~ 0.0068, so
    # 3 SE ~ 0.020 around 0.90.
    cal = trained["cal"]
    assert cal.protocol == "one-per-scene" and cal.n > 1900
    cov = coverage_metrics(cal, trained["scored"]["s"], trained["test"], seed=1)
    print(
        f"coverage {cov['coverage']:.4f} (SE {cov['coverage_se']:.4f}, "
        f"n_cal {cal.n}, n_test {cov['n_test_pairs']})"
    )
    assert cov["n_test_pairs"] > 63_700
    assert 0.0060 < cov["coverage_se"] < 0.0075
    assert abs(cov["coverage"] - 0.90) < 3 * cov["coverage_se"]
    written = ob.conformal.Calibration.read(trained["bundle"] / "calibration.json")
    assert written.n == cal.n and written.q_hat == cal.q_hat and written.bundle_hash is not None


def test_export_then_rust_matches_torch_mixture(trained: dict[str, Any]) -> None:
    # s from the bindings against the torch head's mixture on the same z (Rust's samples).
    model, _, _ = load_run(trained["run"])
    head = ob.Head.load(trained["bundle"])
    mu, logvar = (trained["scored"]["mu"], trained["scored"]["logvar"])
    test = trained["test"]
    worst = 0.0
    for i in range(64):
        mix = head.mixture(mu[i], logvar[i], test.actions[i], 8, 7, i)
        with torch.no_grad():
            out = model.head.cross(torch.from_numpy(mix.z), torch.from_numpy(test.actions[i]))
        s_torch = torch.sigmoid(out[..., 0].double()).mean(dim=0).numpy()
        worst = max(worst, float(np.abs(s_torch - mix.s).max()))
    assert worst < 1e-5
    with torch.no_grad():
        mu_t, _ = model.encoder(test.observations(np.arange(8)))
    np.testing.assert_allclose(mu_t.numpy(), mu[:8], rtol=0, atol=1e-6)


def test_cli_score_and_baselines(
    trained: dict[str, Any], tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    out = tmp_path / "score.json"
    code = cli_main(
        [
            "score",
            "--bundle",
            str(trained["bundle"]),
            "--data",
            str(trained["data"]),
            "--fold",
            "val",
            "--out",
            str(out),
        ]
    )
    assert code == 0
    res = json.loads(out.read_text())
    assert (
        res["n_scenes"] == 500
        and res["within_auc"] > 0.65
        and res["conformal"]["protocol"] == "one-per-scene"
    )
    capsys.readouterr()
    for kind in ("random", "majority"):
        assert cli_main(["baseline", "--kind", kind, "--data", str(trained["data"]), "--fold", "val"]) == 0
        base = json.loads(capsys.readouterr().out)
        assert abs(base["within_auc"] - 0.5) < 0.05
    assert res["top1_success"] > base["top1_success"] + 0.1


def test_trains_on_the_obsim_synthetic_oracle(tmp_path: Path) -> None:
    # The oracle of DESIGN §7 as py/sim writes it (obs (S, 24), state (S, 6), no
    # object_id): the reader takes it as one view, and a short run ranks a scene's
    # candidates better than the action-only reference -|p|^2 (the ranking a head
    # that ignores z would learn: the logit is 2 - 1.5 |g - p|^2 + d . g with g ~ 0 a priori).
    from obsim.synthetic import generate_synthetic

    generate_synthetic(tmp_path / "oracle", {"train": 3000, "val": 500}, seed=0, n_actions=4)
    ds = load_dataset(tmp_path / "oracle", ("train", "val"))
    assert ds.folds["train"].view_shape() == (24,) and ds.folds["train"].state.shape == (3000, 6)
    config = load_fit_config(REPO / "configs" / "train" / "synthetic.toml")
    h = fit(tmp_path / "oracle", config, tmp_path / "run", progress=False, dataset=ds).history
    val = ds.folds["val"]
    prior, n = within_scene_auc(-(val.actions[..., :3] ** 2).sum(-1), val.success, val.executable)
    with np.load(tmp_path / "oracle" / "val" / "shard-00000.npz") as z:
        oracle, _ = within_scene_auc(z["success_logit"], val.success, val.executable)
    print(
        f"obsim oracle: trained {h[-1]['val_within_auc']:.4f}, action prior {prior:.4f}, "
        f"oracle {oracle:.4f}, n {n}"
    )
    assert n > 100
    assert h[-1]["val_within_auc"] > prior + 0.02
    assert h[-1]["val_D_succ"] < h[0]["val_D_succ"]
