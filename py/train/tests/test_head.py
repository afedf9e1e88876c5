"""The PyTorch head, its distribution math, and export, against the Rust crate."""

from __future__ import annotations

import json
import math
from pathlib import Path

import numpy as np
import pytest
import torch

import outcome_bottleneck as ob
from obtrain.cli import main as cli_main
from obtrain.config import HeadConfig
from obtrain.distributions import (
    d_marg,
    d_post,
    kl_standard_normal,
    log_lik,
    success_moments,
)
from obtrain.export import export_head, fresh_head
from obtrain.head import OutcomeHead


def test_default_parameter_count_is_the_paper_size() -> None:
    n = OutcomeHead().n_parameters()
    assert n == 234_246
    assert 230_000 <= n <= 250_000


def test_cross_equals_pairwise_forward() -> None:
    model = fresh_head(HeadConfig(latent_dim=16), seed=1)
    z = torch.randn(4, 16)
    a = torch.randn(3, 7)
    cross = model.cross(z, a)
    pair = model(z[:, None, :].expand(4, 3, 16), a[None, :, :].expand(4, 3, 7))
    torch.testing.assert_close(cross, pair)


def test_layer_lists_are_recorded_in_head_json(tmp_path: Path) -> None:
    cfg = HeadConfig(latent_dim=8, action_layers=(32, 16), trunk_layers=(24,))
    export_head(fresh_head(cfg, seed=2), tmp_path, "h")
    spec = json.loads((tmp_path / "head.json").read_text())
    assert spec["action_layers"] == [32, 16] and spec["trunk_layers"] == [24]
    assert spec["outputs"][0] == "success_logit" and len(spec["outputs"]) == 6
    head = ob.Head.load(tmp_path)
    assert head.n_parameters == fresh_head(cfg, seed=2).n_parameters()


def test_cli_export_head_prints_parameter_count(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    assert cli_main(["export-head", "--seed", "3", "--out", str(tmp_path / "b")]) == 0
    assert "234,246 parameters" in capsys.readouterr().out
    assert ob.Head.load(tmp_path / "b").latent_dim == 64


def test_log_likelihoods_match_rust() -> None:
    rng = np.random.default_rng(0)
    out = rng.standard_normal((50, 6)).astype(np.float32)
    success = rng.random(50) < 0.5
    margin = rng.standard_normal(50).astype(np.float32)
    slip = np.where(rng.random(50) < 0.3, 0.0, rng.random(50) * 0.05).astype(np.float32)
    ref = log_lik(
        torch.from_numpy(out).double(),
        torch.from_numpy(success),
        torch.from_numpy(margin).double(),
        torch.from_numpy(slip).double(),
    ).numpy()
    np.testing.assert_allclose(ob.log_lik(out, success, margin, slip), ref, rtol=1e-9, atol=1e-9)


def test_d_marg_matches_rust_and_logsumexp() -> None:
    lp = torch.tensor([-0.1, -2.0, -7.5, -0.3], dtype=torch.float64)
    expect = -math.log(float(torch.exp(lp).mean()))
    assert float(d_marg(lp)) == pytest.approx(expect, abs=1e-12)
    assert ob.d_marg(lp.tolist()) == pytest.approx(expect, abs=1e-12)
    assert ob.d_post(lp.tolist()) == pytest.approx(float(d_post(lp)), abs=1e-12)


def test_marginal_not_posterior() -> None:
    # DESIGN §8 marginal_not_posterior; paper "The Marginal-Likelihood Estimator",
    # Prop. marginal: E[D_post] >= E[D_marg] by Jensen, strictly when the
    # per-sample likelihoods differ; training uses D_marg.
    gen = torch.Generator().manual_seed(0)
    lp = -torch.rand(1000, 8, generator=gen, dtype=torch.float64) * 5.0
    post = d_post(lp, dim=1)
    marg = d_marg(lp, dim=1)
    assert torch.all(post >= marg - 1e-12)
    assert float((post - marg).mean()) > 0.1


def test_kl_closed_form() -> None:
    # DESIGN §8 kl_closed_form; paper Eq. klclosed, against torch.distributions.
    gen = torch.Generator().manual_seed(1)
    mu = torch.randn(5, 16, generator=gen, dtype=torch.float64)
    logvar = torch.randn(5, 16, generator=gen, dtype=torch.float64)
    q = torch.distributions.Normal(mu, torch.exp(0.5 * logvar))
    p = torch.distributions.Normal(torch.zeros_like(mu), torch.ones_like(mu))
    ref = torch.distributions.kl_divergence(q, p).sum(-1)
    torch.testing.assert_close(kl_standard_normal(mu, logvar), ref)


def test_success_moments_use_divisor_k() -> None:
    logits = torch.tensor([[0.0], [0.0], [math.log(3.0)], [math.log(3.0)]])
    s, v = success_moments(logits)
    assert float(s) == pytest.approx(0.625)
    assert float(v) == pytest.approx(0.015625)
