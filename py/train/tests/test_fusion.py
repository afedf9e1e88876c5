"""The ``set`` fusion of the encoder (docs/sensing.md, "What the latent means"): a view set is a set
of distinct views, and the spread shrinks with the number of distinct views it holds.

Named regression ``spread_shrinks_with_views`` (paper, "Sense": the ambiguity U and a second view
that reduces it; issue "Sensing that reduces ambiguity"): on the ring oracle (``obsim synthetic
--views 8``, 1024 training points, configs/train/synthetic-ring.toml for 4 epochs) and on the tiny
MuJoCo corpus (8 ring cameras, configs/train/tiny.toml), trained with ``fusion = "set"`` and random
view subsets, the mean sigma
over the test scenes is smaller with 2 distinct views than with 1, and with 8 than with 2.
"""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest
import torch

from obsim.synthetic import generate_synthetic
from obtrain.config import ModelConfig, load_fit_config
from obtrain.data import load_dataset
from obtrain.encoder import Encoder, distinct_views, export_encoder, load_encoder, view_set_mask
from obtrain.fit import fit

REPO = Path(__file__).resolve().parents[3]


def _set_encoder(seed: int = 0) -> Encoder:
    torch.manual_seed(seed)
    cfg = ModelConfig(encoder="mlp", latent_dim=16, features=32, mlp_hidden=(32,), fusion="set")
    return Encoder(cfg, (8,))


def test_set_fusion_of_a_view_with_itself_is_the_view() -> None:
    # fusion_inside_encoder for the set fusion: the same view twice, fused without a mask (equal
    # content), with both fused, or with the duplicate camera masked out, is the view alone, and
    # the spread is not that of a precision fusion (logvar - ln 2).
    enc = _set_encoder()
    view = torch.randn(5, 1, 8, generator=torch.Generator().manual_seed(5))
    mu1, lv1 = enc(view)
    two = torch.cat([view, view], dim=1)
    for mask in (None, torch.ones(5, 2, dtype=torch.bool), view_set_mask([[0, 0]] * 5)):
        mu2, lv2 = enc(two, mask)
        torch.testing.assert_close(mu2, mu1, rtol=0, atol=1e-6)
        torch.testing.assert_close(lv2, lv1, rtol=0, atol=1e-6)
        assert float((lv2 - (lv1 - math.log(2.0))).abs().min().detach()) > 0.69
    # a distinct second view does change the latent and (with the shrink) the spread
    other = torch.randn(5, 1, 8, generator=torch.Generator().manual_seed(6))
    mu3, lv3 = enc(torch.cat([view, other], dim=1))
    assert float((mu3 - mu1).abs().max().detach()) > 1e-3
    assert float((lv3 - lv1).abs().max().detach()) > 1e-3


def test_distinct_views_drops_repeated_content() -> None:
    a, b = torch.zeros(1, 1, 3), torch.ones(1, 1, 3)
    obs = torch.cat([a, b, a, b, a], dim=1)
    assert distinct_views(obs).tolist() == [[True, True, False, False, False]]
    mask = torch.tensor([[False, True, True, True, False]])
    assert distinct_views(obs, mask).tolist() == [[False, True, True, False, False]]
    with pytest.raises(ValueError, match="at least one view"):
        distinct_views(obs, torch.zeros(1, 5, dtype=torch.bool))


def test_set_fusion_is_permutation_invariant_and_round_trips(tmp_path: Path) -> None:
    enc = _set_encoder()
    views = torch.randn(3, 4, 8, generator=torch.Generator().manual_seed(2))
    mu, lv = enc(views)
    mu_p, lv_p = enc(views[:, [2, 0, 3, 1]])
    torch.testing.assert_close(mu_p, mu)
    torch.testing.assert_close(lv_p, lv)
    enc.eval()
    export_encoder(enc, tmp_path, "h")
    back = load_encoder(tmp_path)
    assert back.set_fusion and back.config.fusion == "set"
    for x, y in zip(enc(views), back(views), strict=True):
        torch.testing.assert_close(x, y, rtol=0, atol=0)


def _mean_sigma(enc: Encoder, obs: torch.Tensor, views: list[int]) -> float:
    with torch.no_grad():
        _, lv = enc(obs[:, views])
    return float(torch.exp(0.5 * lv).mean())


def _sigmas(enc: Encoder, obs: torch.Tensor) -> tuple[float, float, float]:
    return _mean_sigma(enc, obs, [0]), _mean_sigma(enc, obs, [0, 4]), _mean_sigma(enc, obs, list(range(8)))


def test_spread_shrinks_with_views(tmp_path: Path, tiny_corpus: Path) -> None:
    # Named regression spread_shrinks_with_views (paper, "Sense"; module docstring).
    synth = tmp_path / "ring"
    generate_synthetic(synth, {"train": 1024, "val": 128, "cal": 16, "test": 200}, seed=3, views=8)
    cfg = load_fit_config(REPO / "configs/train/synthetic-ring.toml", ["train.epochs=4"])
    enc = fit(synth, cfg, tmp_path / "synth-run", progress=False).model.encoder.eval()
    test = load_dataset(synth, ("test",)).folds["test"]
    s1, s2, s8 = _sigmas(enc, test.observations(np.arange(200)))
    print(f"ring oracle sigma 1/2/8 views: {s1:.4f} {s2:.4f} {s8:.4f}")
    assert s2 < s1 and s8 < s2

    over = ["train.view_subsets=random", "model.fusion=set"]
    cfg = load_fit_config(REPO / "configs/train/tiny.toml", over)
    enc = fit(tiny_corpus, cfg, tmp_path / "tiny-run", progress=False).model.encoder.eval()
    test = load_dataset(tiny_corpus, ("test",)).folds["test"]
    obs = test.observations(np.arange(len(test.state)))
    assert obs.shape[1] == 8
    s1, s2, s8 = _sigmas(enc, obs)
    print(f"MuJoCo sigma 1/2/8 views: {s1:.4f} {s2:.4f} {s8:.4f}")
    assert s2 < s1 and s8 < s2
