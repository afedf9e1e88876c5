"""The synthetic oracle: rank J_N = 3 and the analytic kernel, checked with the wrench bindings.

Threshold (issue 5, paper: mean 0.013, max 0.056 degrees): over 50 states
(``default_rng(11)``) the largest principal angle between the kernel the
wrench crate estimates (central differences, relative step 1e-6) and the
analytic ker J_N is below 0.1 degree, and the rank is 3 at each state.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from obdata.dataset import load_fold, load_manifest
from obsim import synthetic
from obsim.cli import main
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


def test_batched_generator_writes_the_per_point_bytes(tmp_path: Path) -> None:
    """generate_synthetic (draws per point, the rest over a shard) against sample_point on
    default_rng(SeedSequence([seed, f, i])): identical arrays, key by key, for points on
    both sides of a shard boundary in every fold."""
    out = tmp_path / "syn"
    sizes = {"train": 30, "val": 7, "cal": 12, "test": 25}
    synthetic.generate_synthetic(out, sizes, seed=5, n_actions=3, shard_size=10)
    c = synthetic.observation_matrix(0)
    for f, name in enumerate(("train", "val", "cal", "test")):
        d = load_fold(out, name)
        assert d["obs"].shape == (sizes[name], 24)
        for i in sorted({0, 9, 10, sizes[name] - 1} & set(range(sizes[name]))):
            ref = synthetic.sample_point(np.random.default_rng(np.random.SeedSequence([5, f, i])), 3, c)
            assert set(ref) == set(d)
            for key, value in ref.items():
                got = d[key][i]
                assert got.dtype == value.dtype and got.tobytes() == value.tobytes(), (name, i, key)


def test_success_rate_is_not_degenerate(tmp_path: Path) -> None:
    """rho (p ~ U[-1, 1]^3) gives a success rate between alpha = 0.1 and 1 - alpha: over 2000
    pairs the mean of sigmoid(logit) is 0.20 +- 0.03 and most 8-candidate scenes hold both labels."""
    out = tmp_path / "syn"
    synthetic.generate_synthetic(out, {"train": 250}, seed=0, n_actions=8)
    d = load_fold(out, "train")
    p = 1 / (1 + np.exp(-d["success_logit"].astype(np.float64)))
    assert abs(p.mean() - 0.20) < 0.03
    both = (d["success"].sum(1) > 0) & (d["success"].sum(1) < 8)
    assert both.mean() > 0.5


def test_ring_oracle_writes_the_per_point_bytes(tmp_path: Path) -> None:
    """The ring variant (``--views 8``): V vector views per point, the batched generator equal to
    sample_point key by key, and the manifest naming the observation model."""
    out = tmp_path / "ring"
    rc = main(["synthetic", "--out", str(out), "--views", "8", "--train", "12", "--val", "0",
               "--cal", "0", "--test", "5", "--candidates", "3", "--seed", "4"])  # fmt: skip
    assert rc == 0
    man = load_manifest(out, verify=True)
    assert man["views"] == 8 and man["observation"]["model"] == "ring"
    mats = synthetic.ring_matrices(8)
    for f, name in ((0, "train"), (3, "test")):
        d = load_fold(out, name)
        assert d["obs"].shape == (len(d["state"]), 8, 24)
        for i in (0, len(d["state"]) - 1):
            ref = synthetic.sample_point(np.random.default_rng(np.random.SeedSequence([4, f, i])), 3, mats, 8)
            for key, value in ref.items():
                assert d[key][i].tobytes() == value.tobytes(), (name, i, key)
    # a camera sees the coordinate it faces best and the one behind it least
    w = synthetic.ring_visibility(6)
    assert np.array_equal(np.argmax(w, axis=1), np.arange(6))
    assert np.array_equal(np.argmin(w, axis=1), (np.arange(6) + 3) % 6)


def test_ring_posterior_is_the_gaussian_conditional() -> None:
    """ring_posterior against the conditional of the joint Gaussian (x, o_S) computed from its
    covariance, for a two-view set; more views never widen the posterior (P_{S+b} <= P_S), and the
    Bayes ambiguity of all views is below that of one."""
    v = 8
    mats = synthetic.ring_matrices(v)
    arr = synthetic.sample_points(0, 0, 64, 9, 8, mats, v)
    obs = arr["obs"].astype(np.float64)
    sets = np.zeros((64, v), dtype=bool)
    sets[:, [0, 3]] = True
    mean, cov = synthetic.ring_posterior(obs, sets, mats)
    a = np.concatenate([mats[0], mats[3]])  # (48, 6): o_S = A x + sigma eps
    s_oo = a @ a.T + synthetic.RING_SIGMA**2 * np.eye(48)
    gain = a.T @ np.linalg.inv(s_oo)
    ref_cov = np.eye(6) - gain @ a
    ref_mean = (gain @ np.concatenate([obs[:, 0], obs[:, 3]], axis=1).T).T
    assert np.allclose(cov, ref_cov[None], atol=1e-10) and np.allclose(mean, ref_mean, atol=1e-9)
    one = np.zeros_like(sets)
    one[:, 0] = True
    _, cov1 = synthetic.ring_posterior(obs, one, mats)
    assert np.linalg.eigvalsh(cov1[0] - cov[0]).min() > -1e-12
    eps = np.random.default_rng(0).standard_normal((256, 6))
    m1, _ = synthetic.ring_posterior(obs, one, mats)
    u1 = synthetic.bayes_ambiguities(m1, cov1, arr["actions"], eps)
    m8, cov8 = synthetic.ring_posterior(obs, np.ones_like(sets), mats)
    u8 = synthetic.bayes_ambiguities(m8, cov8, arr["actions"], eps)
    assert u8.sum() < 0.3 * u1.sum()
