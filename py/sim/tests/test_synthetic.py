"""The synthetic oracle: rank J_N = 3 and the analytic kernel, checked with the wrench bindings.

Threshold (issue 5, paper: mean 0.013, max 0.056 degrees): over 50 states
(``default_rng(11)``) the largest principal angle between the kernel the
wrench crate estimates (central differences, relative step 1e-6) and the
analytic ker J_N is below 0.1 degree, and the rank is 3 at each state.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from obsim import synthetic
from obsim.cli import main
from obsim.dataset import load_fold, load_manifest
from outcome_bottleneck import wrench


def test_rank_and_principal_angles_over_50_states() -> None:
    phi = synthetic.probe_map(synthetic.default_probes(16))
    rng = np.random.default_rng(11)
    worst = []
    for _ in range(50):
        x = rng.standard_normal(6)
        res = wrench.identifiability(phi, x)
        assert res["rank"] == 3
        angles = np.degrees(wrench.principal_angles(res["kernel"], synthetic.kernel_basis(x)))
        worst.append(float(np.max(angles)))
    assert max(worst) < 0.1, max(worst)
    print(f"principal angles: mean of max {np.mean(worst):.4f} deg, max {max(worst):.4f} deg")


def test_kernel_is_annihilated() -> None:
    """J_N K = 0 for the analytic basis (finite differences of Phi_N, tol 1e-6 relative)."""
    probes = synthetic.default_probes(16)
    x = np.random.default_rng(2).standard_normal(6)
    j = wrench.jacobian(synthetic.probe_map(probes), x)
    k = synthetic.kernel_basis(x)
    assert np.allclose(k.T @ k, np.eye(3), atol=1e-12)
    assert np.linalg.norm(j @ k) < 1e-6 * np.linalg.norm(j)


def test_synthetic_folds(tmp_path: Path) -> None:
    out = tmp_path / "syn"
    rc = main(["synthetic", "--out", str(out), "--train", "40", "--val", "8", "--cal", "16", "--test", "64"])
    assert rc == 0
    man = load_manifest(out, verify=True)
    assert man["folds"]["test"]["scenes"] == 64 and man["rank_J_N"] == 3
    d = load_fold(out, "train")
    assert d["obs"].shape == (40, 24) and d["state"].shape == (40, 6) and d["actions"].shape == (40, 8, 7)
    assert d["kernel"].shape == (40, 6, 3)
    assert set(np.unique(d["success"])) <= {0, 1}
    # labels follow the closed-form logit: mean success tracks mean sigmoid (tolerance 0.06 over 320 draws)
    p = 1 / (1 + np.exp(-d["success_logit"].astype(np.float64)))
    assert abs(d["success"].mean() - p.mean()) < 0.06
    again = tmp_path / "syn2"
    main(["synthetic", "--out", str(again), "--train", "40", "--val", "8", "--cal", "16", "--test", "64"])
    assert (out / "test" / "shard-00000.npz").read_bytes() == (
        again / "test" / "shard-00000.npz"
    ).read_bytes()
