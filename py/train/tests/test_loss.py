"""The loss of Algorithm 1: estimator over the K x N_a cross product, weights, schedules, budget."""

from __future__ import annotations

import math

import pytest
import torch

from obtrain.config import HeadConfig
from obtrain.distributions import d_marg, d_post, kl_standard_normal, log_lik
from obtrain.export import fresh_head
from obtrain.loss import (
    LossWeights,
    head_cross_batch,
    is_warmup,
    outcome_loss,
    pair_weights,
    rate_weight,
    scene_weights,
)


def _batch(seed: int = 0, b: int = 3, k: int = 8, n: int = 5, d: int = 4) -> dict[str, torch.Tensor]:
    g = torch.Generator().manual_seed(seed)
    return {
        "out": torch.randn(b, k, n, 6, generator=g, dtype=torch.float64),
        "success": torch.rand(b, n, generator=g) < 0.5,
        "margin": torch.randn(b, n, generator=g, dtype=torch.float64),
        "slip": torch.where(torch.rand(b, n, generator=g) < 0.5, 0.0, torch.rand(b, n, generator=g) * 0.1),
        "weight": torch.rand(b, n, generator=g) + 0.1,
        "executable": torch.rand(b, n, generator=g) < 0.8,
        "mu": torch.randn(b, d, generator=g),
        "logvar": torch.randn(b, d, generator=g) * 0.3,
    }


def test_rate_anneal_schedule() -> None:
    # Algorithm 1: w_R = min(1, e / E_R) with E_R = 15 and 1-based epochs.
    assert [rate_weight(e, 15) for e in (1, 5, 14, 15, 16, 60)] == [1 / 15, 1 / 3, 14 / 15, 1.0, 1.0, 1.0]
    with pytest.raises(ValueError):
        rate_weight(0, 15)


def test_deterministic_warmup_is_the_first_ten_epochs() -> None:
    assert [is_warmup(e, 10) for e in (1, 10, 11, 60)] == [True, True, False, False]
    assert not is_warmup(1, 0)


def test_marginal_estimator_over_the_full_cross_product() -> None:
    # D_j = sum_{b,i} w_bi * (-log (1/K) sum_k p_j(y_bi | z_bk, a_bi)), w self-normalised
    # over the executable pairs of the batch; checked against an explicit loop.
    x = _batch()
    w = pair_weights(x["weight"], x["executable"])
    assert float(w.sum()) == pytest.approx(1.0)
    assert float(w[~x["executable"]].abs().sum()) == 0.0
    terms = outcome_loss(
        x["out"], x["success"], x["margin"], x["slip"], w, x["mu"], x["logvar"], LossWeights(1, 1, 1, 1)
    )
    b, k, n, _ = x["out"].shape
    expect = [0.0, 0.0, 0.0]
    for bi in range(b):
        for i in range(n):
            if not x["executable"][bi, i]:
                continue
            lp = log_lik(
                x["out"][bi, :, i].double(),
                x["success"][bi, i].expand(k),
                x["margin"][bi, i].expand(k).double(),
                x["slip"][bi, i].expand(k).double(),
            )
            for j in range(3):
                p = torch.exp(lp[:, j]).mean()
                expect[j] += float(w[bi, i]) * -math.log(float(p))
    for j, name in enumerate(("succ", "margin", "slip")):
        assert float(terms.d[name]) == pytest.approx(expect[j], rel=1e-5, abs=1e-6)
    assert float(terms.rate) == pytest.approx(
        float(kl_standard_normal(x["mu"], x["logvar"]).mean()), rel=1e-6
    )


def test_posterior_variant_is_never_below_marginal() -> None:
    x = _batch(1)
    w = pair_weights(x["weight"], x["executable"])
    lw = LossWeights(1, 1, 1, 0)
    marg = outcome_loss(x["out"], x["success"], x["margin"], x["slip"], w, None, None, lw, "marg")
    post = outcome_loss(x["out"], x["success"], x["margin"], x["slip"], w, None, None, lw, "post")
    for name in ("succ", "margin", "slip"):
        assert float(post.d[name]) >= float(marg.d[name])
    assert float(post.d["succ"]) - float(marg.d["succ"]) > 0.05
    lp = torch.randn(4, 8, dtype=torch.float64)
    assert torch.all(d_post(lp, dim=1) >= d_marg(lp, dim=1))


def test_beta_multiplies_distortion() -> None:
    # Named regression beta_multiplies_distortion (docs/contracts.md); paper Eq. loss:
    # L = sum_j beta_j D_j + w_R R.
    # Raising beta_succ must raise the weight of D_succ (emphasise fit), not lower it
    # as the reversed convention sum_j D_j / beta_j + R would.
    x = _batch(2)
    w = pair_weights(x["weight"], x["executable"])

    def total(bs: float, bm: float = 1e-2, bsl: float = 1e-2, wr: float = 0.5) -> float:
        t = outcome_loss(
            x["out"],
            x["success"],
            x["margin"],
            x["slip"],
            w,
            x["mu"],
            x["logvar"],
            LossWeights(bs, bm, bsl, wr),
        )
        return float(t.total)

    ref = outcome_loss(
        x["out"], x["success"], x["margin"], x["slip"], w, x["mu"], x["logvar"], LossWeights(1, 1, 1, 1)
    )
    d_s, d_m, d_sl, r = (float(ref.d["succ"]), float(ref.d["margin"]), float(ref.d["slip"]), float(ref.rate))
    assert total(300.0) == pytest.approx(300.0 * d_s + 1e-2 * d_m + 1e-2 * d_sl + 0.5 * r, rel=1e-6)
    # d total / d beta_succ = D_succ > 0 (the reversed convention gives -D_succ / beta^2).
    assert total(301.0) - total(300.0) == pytest.approx(d_s, rel=1e-4)
    assert d_s > 0


def test_head_cross_batch_matches_per_scene_cross() -> None:
    head = fresh_head(HeadConfig(latent_dim=6, hidden=32), seed=3)
    g = torch.Generator().manual_seed(4)
    z = torch.randn(2, 5, 6, generator=g)
    a = torch.randn(2, 3, 7, generator=g)
    out = head_cross_batch(head, z, a)
    assert out.shape == (2, 5, 3, 6)
    for b in range(2):
        torch.testing.assert_close(out[b], head.cross(z[b], a[b]))


def test_importance_weights_need_an_executable_pair() -> None:
    with pytest.raises(ValueError, match="no scene with an executable pair"):
        pair_weights(torch.ones(2, 3), torch.zeros(2, 3, dtype=torch.bool))


def test_weights_self_normalised_per_scene() -> None:
    # Algorithm 1: w = d rho / d nu, self-normalised within each scene (the per-scene estimate of
    # the scene's rho-risk), scenes averaged: a scene whose weights are all scaled by 100 keeps
    # its share of the batch, and a scene without an executable pair gets none.
    weight = torch.tensor([[1.0, 3.0, 2.0], [100.0, 100.0, 300.0], [5.0, 5.0, 5.0]])
    executable = torch.tensor([[True, True, False], [True, True, True], [False, False, False]])
    w_scene, n = scene_weights(weight, executable)
    assert int(n) == 2
    torch.testing.assert_close(w_scene[0], torch.tensor([0.25, 0.75, 0.0]))
    torch.testing.assert_close(w_scene[1], torch.tensor([0.2, 0.2, 0.6]))
    assert float(w_scene[2].abs().sum()) == 0.0
    w = pair_weights(weight, executable)
    torch.testing.assert_close(w.sum(dim=1), torch.tensor([0.5, 0.5, 0.0]))
