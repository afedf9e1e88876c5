"""U(o), IG_true(b) and the Monte-Carlo protocol of viewpoint selection (docs/sensing.md).

Named regressions (docs/contracts.md): ``ig_not_clipped`` and ``independent_scoring``.
Every draw is seeded: images and candidates from ``torch.Generator`` /
``numpy.random.default_rng`` with the seeds written below, latent samples from
the Rust ChaCha20 streams of :mod:`obtrain.sensing`.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
import torch

import outcome_bottleneck as ob
from obtrain.config import HeadConfig
from obtrain.encoder import load_encoder
from obtrain.export import export_head, fresh_head
from obtrain.sensing import (
    SCORING_DRAW,
    SELECTION_DRAW,
    ambiguity,
    encode_lookahead,
    ig_true,
    mc_stream,
    scene_ambiguities,
)

REPO = Path(__file__).resolve().parents[3]
BUNDLE = REPO / "tests" / "fixtures" / "bundle-tiny"


def candidates(seq: int, n: int) -> np.ndarray:
    """n grasps from configs/node.toml's rho, drawn by the node's own sampler (decision ``seq``)."""
    return np.asarray(ob.sample_rho(n, 0, seq))


def random_views(seed: int, v: int = 8) -> torch.Tensor:
    """One scene of ``v`` seeded RGB-D views (1, V, 4, 96, 96): RGB in [0, 1], depth around 0.3 m."""
    g = torch.Generator().manual_seed(seed)
    rgb = torch.rand(1, v, 3, 96, 96, generator=g)
    depth = 0.3 + 0.1 * torch.randn(1, v, 1, 96, 96, generator=g)
    return torch.cat([rgb, depth], dim=2)


def test_ambiguity_is_the_mean_of_the_rust_mixture_variance() -> None:
    head = ob.Head.load(BUNDLE)
    rng = np.random.default_rng(3)
    mu = (0.5 * rng.standard_normal(64)).astype(np.float32)
    lv = np.full(64, -2.0, dtype=np.float32)
    acts = candidates(3, 8)
    mix = head.mixture(mu, lv, acts, 16, 0, 5)
    assert ambiguity(head, mu, lv, acts, 16, 0, 5) == float(np.mean(np.asarray(mix.v, dtype=np.float64)))
    assert (mc_stream(7, SELECTION_DRAW), mc_stream(7, SCORING_DRAW)) == (14, 15)
    with pytest.raises(ValueError, match="draw must be"):
        mc_stream(0, 2)


def test_ig_not_clipped() -> None:
    """Named regression ``ig_not_clipped``; paper "Active viewpoint selection" (Eq. ig): negative gain
    is meaningful and must not be clipped, fusing a poor view can worsen the predictive spread.

    The fixture encoder and head, one seeded scene (views from torch seed 0,
    candidates from the node's rho, seed 0, decision 0): fusing ring view 4 with view 0
    raises U (measured IG -1.5e-4, -1.8e-4 and -1.8e-4 on K = 1024 streams,
    U(o_0) ~ 0.12). The
    gain is negative on three independent K = 1024 estimates (so it is not
    Monte-Carlo noise) and ig_true returns it as it is.
    """
    enc, head = load_encoder(BUNDLE), ob.Head.load(BUNDLE)
    la = encode_lookahead(enc, random_views(0), first=0)
    acts = candidates(0, 8)
    gains = []
    for stream in (101, 102, 103):
        u0, u = scene_ambiguities(
            head, la.mu0[0], la.logvar0[0], la.mu[0], la.logvar[0], acts, 1024, 0, stream
        )
        ig = ig_true(u0, u)
        np.testing.assert_array_equal(ig, u0 - u)  # the raw difference, nothing clipped
        gains.append(ig)
    g = np.array(gains)  # (3 streams, 8 viewpoints)
    b = int(np.argmin(g.mean(axis=0)))  # view 4 for the committed fixture
    assert np.all(g[:, b] < -1e-4), g[:, b]
    assert g[:, b].mean() + 5 * g[:, b].std(ddof=1) / np.sqrt(3) < 0
    # Re-fusing the first view with itself gains nothing (fusion inside the encoder: mean
    # of identical features), up to the rounding of the batched convolution.
    assert np.all(np.abs(g[:, 0]) < 1e-6)
    # Some views do reduce U: the sign is the estimate's, not a convention.
    assert np.any(g.mean(axis=0) > 1e-4)


@pytest.fixture(scope="module")
def small_head(tmp_path_factory: pytest.TempPathFactory) -> ob.Head:
    """A seeded d = 8, 32-unit head (fresh_head seed 11) with its success logit widened 30x
    so that s spreads over (0, 1) and v is not negligible; small enough for K = 1024."""
    out = tmp_path_factory.mktemp("small-head")
    model = fresh_head(HeadConfig(latent_dim=8, hidden=32), 11)
    with torch.no_grad():
        model.out.weight[0] *= 30.0
        model.out.bias[0] = 0.0
    export_head(model, out, "independent-scoring-test")
    return ob.Head.load(out)


def test_independent_scoring(small_head: ob.Head) -> None:
    """Named regression ``independent_scoring``; paper E6 ("Active Perception with Independent
    Scoring"): selecting b* and scoring it on the same Monte-Carlo draw inflates the gain
    (a winner's curse); scoring on an independent draw does not.

    1000 seeded scenes (numpy seed 2026): o_0 ~ (mu ~ N(0, 0.7^2), logvar -1.5), eight
    look-ahead latents with mu perturbed by N(0, 0.3^2) and logvar by U(-1, 1), four
    candidates. K = 4 on the selection stream 2 i and the scoring stream 2 i + 1 (seed 0;
    every view set of a scene shares its draw's stream, so the winner's curse comes from
    the viewpoint-specific noise only); the reference is K_ref = 512 on seed 1 (stream i),
    scaled to the K-sample estimator's expectation:
    with the divisor-K variance of Eq. svar, E[v_K] = (K - 1)/K Var, so
    E[IG_K(b)] = ((K - 1)/K) / ((K_ref - 1)/K_ref) IG_Kref(b) in expectation.
    Measured: inflation 4.8e-4 (SE 7.9e-5; mean |IG| 1.4e-3), selection-draw bias against
    the reference 5.5e-4 (SE 5.7e-5), independent-draw bias 7.3e-5 (SE 5.7e-5).
    """
    rng = np.random.default_rng(2026)
    n_scenes, n_v, d, k, k_ref = 1000, 8, 8, 4, 512
    scale = ((k - 1) / k) / ((k_ref - 1) / k_ref)
    sel_at_pick, score_at_pick, ref_at_pick = (np.empty(n_scenes) for _ in range(3))
    for i in range(n_scenes):
        mu0 = (0.7 * rng.standard_normal(d)).astype(np.float32)
        lv0 = np.full(d, -1.5, dtype=np.float32)
        mu = (mu0 + 0.3 * rng.standard_normal((n_v, d))).astype(np.float32)
        lv = (lv0 + rng.uniform(-1.0, 1.0, (n_v, d))).astype(np.float32)
        acts = rng.uniform(-1.0, 1.0, (4, 7)).astype(np.float32)

        def gains(kk: int, seed: int, stream: int) -> np.ndarray:
            u0, u = scene_ambiguities(small_head, mu0, lv0, mu, lv, acts, kk, seed, stream)  # noqa: B023
            return ig_true(u0, u)

        sel = gains(k, 0, mc_stream(i, SELECTION_DRAW))
        b = int(np.argmax(sel))  # b* chosen on the selection draw
        sel_at_pick[i] = sel[b]
        score_at_pick[i] = gains(k, 0, mc_stream(i, SCORING_DRAW))[b]
        ref_at_pick[i] = scale * gains(k_ref, 1, i)[b]

    def mean_se(x: np.ndarray) -> tuple[float, float]:
        return float(x.mean()), float(x.std(ddof=1) / np.sqrt(x.size))

    inflation, inflation_se = mean_se(sel_at_pick - score_at_pick)
    sel_bias, sel_bias_se = mean_se(sel_at_pick - ref_at_pick)
    ind_bias, ind_bias_se = mean_se(score_at_pick - ref_at_pick)
    typical_gain = float(np.mean(np.abs(ref_at_pick)))
    # Reusing the selection draw inflates the gain, far beyond its standard error ...
    assert inflation > 5 * inflation_se and inflation > 0.2 * typical_gain, (inflation, inflation_se)
    assert sel_bias > 5 * sel_bias_se, (sel_bias, sel_bias_se)
    # ... the independent draw is unbiased against the high-K reference.
    assert abs(ind_bias) < 3 * ind_bias_se, (ind_bias, ind_bias_se)
    assert abs(ind_bias) < 0.25 * inflation, (ind_bias, inflation)
