"""``[train] view_subsets = "random"``: per training scene a seeded random non-empty subset of
the scene's views is fused inside the encoder (masked mean); validation keeps the fixed set.
Seeds: configs/train/synthetic.toml (seed 0) on the 2-view ``small_synthetic`` fixture, and
the documented rule of :func:`obtrain.fit.random_view_mask`."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
import torch

from obtrain.config import ConfigError, load_fit_config
from obtrain.encoder import Encoder
from obtrain.export import export_bundle
from obtrain.fit import PURPOSE_SHUFFLE, _seed_for, fit, random_view_mask

REPO = Path(__file__).resolve().parents[3]
SYNTH = REPO / "configs" / "train" / "synthetic.toml"


def test_view_subsets_key_is_validated() -> None:
    assert load_fit_config(None).train.view_subsets == "fixed"
    cfg = load_fit_config(None, ["train.view_subsets=random"])
    assert cfg.train.view_subsets == "random" and cfg.to_dict()["train"]["view_subsets"] == "random"
    assert cfg.hash() != load_fit_config(None).hash()
    with pytest.raises(ConfigError, match=r"view_subsets must be one of \('fixed', 'random'\)"):
        load_fit_config(None, ["train.view_subsets=all"])
    with pytest.raises(ConfigError, match=r"\[train\] view_subsets must be a string"):
        load_fit_config(None, ["train.view_subsets=2"])


def test_random_view_mask_is_the_documented_seeded_rule() -> None:
    # Pinned bytes of seed 0, epoch 1, scenes 0..5 over 8 views.
    m = random_view_mask(0, 1, np.arange(6), 8)
    assert m.int().tolist() == [
        [1, 0, 1, 0, 0, 0, 1, 1],
        [0, 0, 0, 0, 0, 0, 0, 1],
        [1, 1, 1, 1, 1, 1, 0, 1],
        [0, 1, 1, 0, 1, 1, 0, 1],
        [1, 1, 1, 0, 1, 0, 1, 0],
        [1, 1, 1, 1, 1, 1, 1, 1],
    ]
    # Per (seed, epoch, scene): independent of which other scenes share the batch, and of threads.
    scenes = np.array([5, 2, 9, 0])
    torch.set_num_threads(2)
    try:
        again = random_view_mask(0, 1, scenes, 8)
    finally:
        torch.set_num_threads(1)
    full = random_view_mask(0, 1, np.arange(10), 8)
    assert torch.equal(again, full[scenes])
    assert not torch.equal(random_view_mask(1, 1, np.arange(10), 8), full)
    assert not torch.equal(random_view_mask(0, 2, np.arange(10), 8), full)
    # Subset size uniform in 1..V, every view equally likely: counts of 4000 scenes.
    big = random_view_mask(0, 1, np.arange(4000), 8)
    sizes = np.bincount(big.sum(dim=1).numpy(), minlength=9)
    assert sizes[0] == 0 and sizes.sum() == 4000
    assert np.all(np.abs(sizes[1:] - 500) < 80), sizes.tolist()
    assert np.all(np.abs(big.float().mean(dim=0).numpy() - 4.5 / 8) < 0.03)


def _record_masks(monkeypatch: pytest.MonkeyPatch) -> list[torch.Tensor | None]:
    seen: list[torch.Tensor | None] = []
    original = Encoder.fused_features

    def spy(self: Encoder, obs: torch.Tensor, mask: torch.Tensor | None = None) -> torch.Tensor:
        seen.append(None if mask is None else mask.clone())
        return original(self, obs, mask)

    monkeypatch.setattr(Encoder, "fused_features", spy)
    return seen


def test_random_view_subsets_change_the_fused_views(
    small_synthetic: Path, tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    over = ["train.epochs=2", "train.batch_size=128"]
    seen = _record_masks(monkeypatch)
    rand = fit(
        small_synthetic,
        load_fit_config(SYNTH, [*over, "train.view_subsets=random"]),
        tmp_path / "r",
        progress=False,
    )
    # 384 training scenes / 128 = 3 steps per epoch, then validation (128 scenes, one batch).
    assert len(seen) == 2 * (3 + 1)
    perm_masks = [m for m in seen if m is not None]
    assert len(perm_masks) == 6 and seen[3] is None and seen[7] is None  # validation: the fixed set
    stacked = torch.cat(perm_masks[:3])
    assert stacked.shape == (384, 2) and bool(stacked.any(dim=1).all())
    sizes = np.bincount(stacked.sum(dim=1).numpy(), minlength=3)
    assert sizes[1] > 100 and sizes[2] > 100  # both single views and the pair are trained
    # The masks are those of the documented rule for the scenes of each step (the epoch's permutation).
    for epoch, masks in ((1, perm_masks[:3]), (2, perm_masks[3:])):
        gen = torch.Generator().manual_seed(_seed_for(0, PURPOSE_SHUFFLE, epoch))
        perm = torch.randperm(384, generator=gen).numpy()
        assert torch.equal(torch.cat(masks), random_view_mask(0, epoch, perm, 2))

    seen.clear()
    fixed = fit(small_synthetic, load_fit_config(SYNTH, over), tmp_path / "f", progress=False)
    assert seen == [None] * 8
    assert rand.history[-1]["train_loss"] != fixed.history[-1]["train_loss"]
    # Deterministic per seed: a second run draws the same subsets and trains to the same bytes.
    again = fit(
        small_synthetic,
        load_fit_config(SYNTH, [*over, "train.view_subsets=random"]),
        tmp_path / "r2",
        progress=False,
    )
    assert again.history[-1]["train_loss"] == rand.history[-1]["train_loss"]
    for name, t in rand.model.encoder.state_dict().items():
        torch.testing.assert_close(again.model.encoder.state_dict()[name], t, rtol=0, atol=0)
    # The bundle records the rule for E6.
    export_bundle(tmp_path / "r", tmp_path / "bundle")
    spec = json.loads((tmp_path / "bundle" / "encoder.json").read_text())
    assert spec["training_view_subsets"] == "random" and spec["fusion"] == "mean-of-view-features"
    export_bundle(tmp_path / "f", tmp_path / "bundle-f")
    assert (
        json.loads((tmp_path / "bundle-f" / "encoder.json").read_text())["training_view_subsets"] == "fixed"
    )
