"""Synthetic-oracle training end to end on the oracle of docs/sim.md (``obsim.synthetic``):
fit, export, calibrate, score through the Rust head, and coverage through the
conformal crate (issue 6 acceptance).

Data: ``generate_synthetic`` with the oracle's default folds, train 8000 / val
1000 / cal 2000 / test 64,000 points, 4 candidates from rho per point, seed 0
(point i of fold f from ``default_rng(SeedSequence([0, f, i]))``, C from
``default_rng(0)``). Every pair is executable and has weight 1. Coverage is
measured on one seeded candidate per test point: 64,000 points. The shards'
closed-form ``success_logit`` gives the Bayes references.
"""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

import numpy as np
import numpy.typing as npt
import pytest
import torch

import outcome_bottleneck as ob
from obdata.dataset import load_fold
from obsim.synthetic import DEFAULT_FOLDS, STATE_DIM, generate_synthetic, outcome_parameters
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

N_ACTIONS = 4
ALPHA = 0.1


def _sigmoid(x: npt.NDArray[np.float64]) -> npt.NDArray[np.float64]:
    out: npt.NDArray[np.float64] = 1.0 / (1.0 + np.exp(-x))
    return out


def action_only_probability(
    actions: npt.NDArray[np.float32], n_prior: int = 256, seed: int = 7
) -> npt.NDArray[np.float64]:
    """E_x[sigmoid(l(x, a))] over n_prior prior states x ~ N(0, I_6) drawn from
    ``default_rng(seed)``: P[success | a], the best score of a head that ignores z."""
    x = np.random.default_rng(seed).standard_normal((n_prior, STATE_DIM))
    out = np.empty(actions.shape[:2])
    for start in range(0, len(actions), 2048):
        logit, _, _ = outcome_parameters(x, actions[start : start + 2048, :, None, :].astype(np.float64))
        out[start : start + 2048] = _sigmoid(logit).mean(axis=-1)
    return out


def bernoulli_nats(p: npt.NDArray[np.float64]) -> float:
    """Mean entropy of Bernoulli(p), nats."""
    p = np.clip(p, 1e-12, 1 - 1e-12)
    return float(np.mean(-(p * np.log(p) + (1 - p) * np.log(1 - p))))


@pytest.fixture(scope="module")
def trained(tmp_path_factory: pytest.TempPathFactory) -> dict[str, Any]:
    root = tmp_path_factory.mktemp("synth")
    data = root / "data"
    generate_synthetic(data, DEFAULT_FOLDS, seed=0, n_actions=N_ACTIONS)
    ds = load_dataset(data)
    config = load_fit_config(REPO / "configs" / "train" / "synthetic.toml")
    result = fit(data, config, root / "run", progress=False, dataset=ds)
    bundle = export_bundle(root / "run", root / "bundle")
    cal = calibrate_bundle(bundle, data, "cal", alpha=ALPHA, protocol="one-per-scene", seed=0)
    test = ds.folds["test"]
    scored = score_fold(bundle, test, k=8, seed=0)
    return {
        "data": data,
        "run": root / "run",
        "bundle": bundle,
        "history": result.history,
        "cal": cal,
        "val": ds.folds["val"],
        "test": test,
        "scored": scored,
        "logit": {f: load_fold(data, f, ("success_logit",))["success_logit"] for f in ("val", "test")},
    }


def test_synthetic_loss_falls(trained: dict[str, Any]) -> None:
    # References on the validation fold (4000 pairs): the label entropy H(base
    # rate) ~0.50 nats is what a constant predictor reaches; the oracle's
    # conditional entropy E H(sigmoid l) ~0.32 is the floor no model beats in
    # expectation (the mean log loss over 4000 pairs has sd ~0.01).
    h = trained["history"]
    assert len(h) == 10
    assert h[-1]["train_loss"] < h[0]["train_loss"] - 1.0
    assert h[-1]["train_D_succ"] < h[0]["train_D_succ"] - 0.05
    val = trained["val"]
    base = bernoulli_nats(np.array([val.success.mean()]))
    bayes = bernoulli_nats(_sigmoid(trained["logit"]["val"].astype(np.float64)))
    print(
        f"val D_succ: epoch 1 {h[0]['val_D_succ']:.4f}, epoch 10 {h[-1]['val_D_succ']:.4f}; "
        f"label entropy {base:.4f}, oracle {bayes:.4f}"
    )
    assert 0.45 < base < 0.55 and 0.25 < bayes < 0.40
    assert h[-1]["val_D_succ"] < h[0]["val_D_succ"]
    assert bayes - 0.03 < h[-1]["val_D_succ"] < base - 0.07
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
    # Threshold 0.75. References (4 candidates per point): the oracle's true
    # logit reaches ~0.88 (Bayes ceiling), the best action-only score
    # P[success | a] = E_x sigmoid(l) (what a head that ignores z can learn)
    # ~0.58. 0.75 is 0.17 above the action-only ceiling, so passing needs the
    # encoder to carry g(x); it sits ~0.05 below the trained model's 0.81 and
    # 0.13 below Bayes. The trained AUC is over all 64,000 test points (~32,000
    # hold both labels: SE ~0.002); the two references, whose margins to the
    # threshold are wide, over the first 16,000 (SE ~0.004; the metric loops
    # over scenes in Python, ~13 s per 64,000).
    test = trained["test"]
    ref = test.select(np.arange(16_000))
    oracle, _ = within_scene_auc(trained["logit"]["test"][:16_000], ref.success, ref.executable)
    prior, _ = within_scene_auc(action_only_probability(ref.actions), ref.success, ref.executable)
    m = fold_metrics(trained["scored"]["s"], test)
    print(f"within-scene AUC: trained {m['within_auc']:.4f}, oracle {oracle:.4f}, action-only {prior:.4f}")
    assert prior < 0.62 and oracle > 0.85
    assert m["within_auc"] > 0.75
    assert m["within_auc"] < oracle + 0.01
    assert m["within_scenes"] > 30_000


def test_synthetic_coverage_within_three_standard_errors(trained: dict[str, Any]) -> None:
    # Non-degenerate: the test fold's success rate (~0.20) exceeds alpha, so
    # {failure} alone covers only ~0.80 < 0.90 and the sets must admit successes.
    # One-per-scene calibration on the 2000-point calibration fold (n = 2000,
    # every pair executable). Given the calibration, coverage is
    # Beta(k, n + 1 - k) with sd sqrt(alpha (1 - alpha) / (n + 2)) = 0.00670;
    # the 64,000-point test adds sqrt(0.09 / 64,000) = 0.00119; SE = 0.00681,
    # so 3 SE = 0.0204 around 0.90.
    cal, test = trained["cal"], trained["test"]
    assert ALPHA + 0.05 < test.success.mean() < 1 - ALPHA - 0.05
    assert cal.protocol == "one-per-scene" and cal.n == 2000
    cov = coverage_metrics(cal, trained["scored"]["s"], test, seed=1)
    print(
        f"coverage {cov['coverage']:.4f} (SE {cov['coverage_se']:.5f}, "
        f"n_cal {cal.n}, n_test {cov['n_test_pairs']}, success rate {test.success.mean():.4f})"
    )
    assert cov["n_test_pairs"] == 64_000
    assert cov["coverage_se"] == pytest.approx(0.00681, abs=1e-5)
    assert abs(cov["coverage"] - (1 - ALPHA)) < 3 * cov["coverage_se"]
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
    # 1000 validation points, ~500 with both labels: within-scene AUC SE ~0.01.
    assert (
        res["n_scenes"] == 1000
        and res["within_auc"] > 0.72
        and res["conformal"]["protocol"] == "one-per-scene"
    )
    capsys.readouterr()
    for kind in ("random", "majority"):
        assert cli_main(["baseline", "--kind", kind, "--data", str(trained["data"]), "--fold", "val"]) == 0
        base = json.loads(capsys.readouterr().out)
        assert abs(base["within_auc"] - 0.5) < 0.05
    assert res["top1_success"] > base["top1_success"] + 0.1
