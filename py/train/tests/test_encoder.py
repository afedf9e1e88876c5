"""Encoders: view fusion inside the encoder, the RGB-D stem, --init-weights."""

from __future__ import annotations

import math
from pathlib import Path

import pytest
import torch

from obtrain.config import ModelConfig
from obtrain.encoder import (
    Encoder,
    InitWeightsError,
    build_encoder,
    export_encoder,
    load_encoder,
    view_set_mask,
)


def _mlp_encoder(seed: int = 0) -> Encoder:
    torch.manual_seed(seed)
    return Encoder(ModelConfig(encoder="mlp", latent_dim=16, features=32, mlp_hidden=(32,)), (8,))


def test_fusion_inside_encoder() -> None:
    # Named regression fusion_inside_encoder (docs/contracts.md): views are fused by a mean over per-view
    # features *inside* the encoder. Repeating a view adds no information, so the
    # spread must not shrink; precision-fusing two independent encodings of the
    # same view would halve the variance (logvar - ln 2): the double count.
    enc = _mlp_encoder()
    gen = torch.Generator().manual_seed(1)
    view = torch.randn(5, 1, 8, generator=gen)
    mu1, lv1 = enc(view)
    mu2, lv2 = enc(torch.cat([view, view], dim=1))
    torch.testing.assert_close(lv2, lv1)
    torch.testing.assert_close(mu2, mu1)
    precision_fused = -torch.log(2.0 * torch.exp(-lv1))
    torch.testing.assert_close(precision_fused, lv1 - math.log(2.0))
    assert float((lv2 - precision_fused).abs().min().detach()) > 0.69


def test_fusion_is_permutation_invariant_and_uses_every_view() -> None:
    enc = _mlp_encoder()
    gen = torch.Generator().manual_seed(2)
    views = torch.randn(3, 4, 8, generator=gen)
    mu, lv = enc(views)
    mu_p, lv_p = enc(views[:, [2, 0, 3, 1]])
    torch.testing.assert_close(mu_p, mu)
    torch.testing.assert_close(lv_p, lv)
    mu_first, _ = enc(views[:, :1])
    assert float((mu_first - mu).abs().max().detach()) > 1e-3


def test_resnet18_stem_depth_filter_is_mean_rgb() -> None:
    torch.manual_seed(0)
    enc = build_encoder(ModelConfig(encoder="resnet18", latent_dim=8), (4, 32, 32))
    w = enc.backbone.conv1.weight
    assert tuple(w.shape) == (64, 4, 7, 7)
    torch.testing.assert_close(w[:, 3], w[:, :3].mean(dim=1))
    mu, lv = enc(torch.rand(2, 3, 4, 32, 32))
    assert mu.shape == (2, 8) and lv.shape == (2, 8)


def _torchvision_state(path: Path, bad_stem: bool = False) -> dict[str, torch.Tensor]:
    from torchvision.models import resnet18

    torch.manual_seed(5)
    state = resnet18(weights=None).state_dict()
    if bad_stem:
        state["conv1.weight"] = torch.zeros(64, 3, 5, 5)
    torch.save(state, path)
    return state


def test_init_weights_loads_a_torchvision_checkpoint(tmp_path: Path) -> None:
    state = _torchvision_state(tmp_path / "r18.pth")
    enc = build_encoder(ModelConfig(encoder="resnet18", latent_dim=8), (4, 32, 32), tmp_path / "r18.pth")
    w = enc.backbone.conv1.weight.detach()
    torch.testing.assert_close(w[:, :3], state["conv1.weight"])
    torch.testing.assert_close(w[:, 3], state["conv1.weight"].mean(dim=1))
    torch.testing.assert_close(enc.backbone.layer4[1].conv2.weight.detach(), state["layer4.1.conv2.weight"])


def test_init_weights_of_the_wrong_shape_is_refused(tmp_path: Path) -> None:
    _torchvision_state(tmp_path / "bad.pth", bad_stem=True)
    with pytest.raises(
        InitWeightsError, match=r"bad\.pth: tensor 'conv1.weight' expected shape \(64, 3, 7, 7\)"
    ):
        build_encoder(ModelConfig(encoder="resnet18", latent_dim=8), (4, 32, 32), tmp_path / "bad.pth")
    state = _torchvision_state(tmp_path / "bad2.pth")
    state["layer1.0.conv1.weight"] = torch.zeros(64, 64, 1, 1)
    torch.save(state, tmp_path / "bad2.pth")
    with pytest.raises(
        InitWeightsError, match=r"tensor 'layer1.0.conv1.weight' expected shape \(64, 64, 3, 3\)"
    ):
        build_encoder(ModelConfig(encoder="resnet18", latent_dim=8), (4, 32, 32), tmp_path / "bad2.pth")
    with pytest.raises(InitWeightsError, match="no such file"):
        build_encoder(ModelConfig(encoder="resnet18", latent_dim=8), (4, 32, 32), tmp_path / "none.pth")


def test_small_cnn_export_round_trip(tmp_path: Path) -> None:
    torch.manual_seed(0)
    enc = build_encoder(ModelConfig(encoder="small_cnn", latent_dim=8, features=32), (4, 24, 24))
    enc.set_input_normalisation(torch.tensor([0.5, 0.4, 0.3, 0.45]), torch.tensor([0.2, 0.2, 0.2, 0.05]))
    enc.eval()
    export_encoder(enc, tmp_path, "h")
    back = load_encoder(tmp_path)
    x = torch.rand(2, 3, 4, 24, 24)
    for a, b in zip(enc(x), back(x), strict=True):
        torch.testing.assert_close(a, b)


def test_masked_mean_is_the_mean_over_the_subset() -> None:
    # One batch holds view sets of different sizes; each scene's latent must be
    # the encoding of its subset alone (the masked mean over per-view features).
    for enc, views in (
        (_mlp_encoder(), torch.randn(4, 5, 8, generator=torch.Generator().manual_seed(3))),
        (
            build_encoder(ModelConfig(encoder="small_cnn", latent_dim=8, features=32), (4, 24, 24)),
            torch.rand(4, 5, 4, 24, 24, generator=torch.Generator().manual_seed(4)),
        ),
    ):
        subsets = [[0], [1, 3], [0, 2, 4], [0, 1, 2, 3, 4]]
        mask = torch.zeros(4, 5, dtype=torch.bool)
        for i, s in enumerate(subsets):
            mask[i, s] = True
        mu, lv = enc(views, mask)
        for i, s in enumerate(subsets):
            mu_i, lv_i = enc(views[i : i + 1, s])
            torch.testing.assert_close(mu[i], mu_i[0], rtol=0, atol=1e-6)
            torch.testing.assert_close(lv[i], lv_i[0], rtol=0, atol=1e-6)
        # the full mask is the plain mean; a masked-out view has no effect at all
        torch.testing.assert_close(enc(views, torch.ones(4, 5, dtype=torch.bool))[0], enc(views)[0])
        other = views.clone()
        other[~mask] = 7.0
        torch.testing.assert_close(enc(other, mask)[0], mu, rtol=0, atol=0)
        assert float((enc(other)[0] - enc(views)[0]).abs().max().detach()) > 1e-3


def test_masked_fusion_of_a_view_with_itself_does_not_shrink_spread() -> None:
    # fusion_inside_encoder under the mask: the same view twice (both fused, or
    # the duplicate masked out by view_set_mask) keeps logvar exactly.
    enc = _mlp_encoder()
    view = torch.randn(5, 1, 8, generator=torch.Generator().manual_seed(5))
    mu1, lv1 = enc(view)
    two = torch.cat([view, view], dim=1)
    for mask in (torch.ones(5, 2, dtype=torch.bool), view_set_mask([[0, 0]] * 5)):
        mu2, lv2 = enc(two, mask)
        torch.testing.assert_close(lv2, lv1, rtol=0, atol=1e-6)
        torch.testing.assert_close(mu2, mu1, rtol=0, atol=1e-6)
        assert float((lv2 - (lv1 - math.log(2.0))).abs().min().detach()) > 0.69


def test_view_set_mask_fuses_each_camera_once() -> None:
    mask = view_set_mask([[0, 0], [0, 3]])
    assert mask.tolist() == [[True, False], [True, True]]
    assert view_set_mask([[2, 5, 2, 5, 1]]).tolist() == [[True, True, False, False, True]]
    with pytest.raises(ValueError, match="non-empty lists of one length"):
        view_set_mask([[0], [0, 1]])
    enc = _mlp_encoder()
    views = torch.randn(1, 2, 8)
    with pytest.raises(ValueError, match="at least one view"):
        enc(views, torch.zeros(1, 2, dtype=torch.bool))
    with pytest.raises(ValueError, match="view mask must be bool"):
        enc(views, torch.ones(1, 3, dtype=torch.bool))
