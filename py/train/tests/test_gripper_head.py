"""The PyTorch head conditioned on a gripper descriptor (issue 19): layout records, export and load
round trip with the family's ranges, g required where the head reads it, a head of one gripper
unchanged (its records and hashes are what they were before the field)."""

from __future__ import annotations

import json
from pathlib import Path

import pytest
import torch

from obdata.dataset import GRIPPER_DESCRIPTOR
from obtrain.config import HeadConfig, config_hash
from obtrain.export import export_head, fresh_head, load_head_bundle

NAMES = GRIPPER_DESCRIPTOR


def test_a_head_of_one_gripper_records_what_it_did_before() -> None:
    c = HeadConfig(latent_dim=16)
    assert "gripper_names" not in c.to_dict() and c.gripper_dim == 0 and c.input_dim == c.feature_dim
    # the record (and so every config hash over it) is the one written before the field existed
    assert c.to_dict() == {
        "latent_dim": 16,
        "action_dim": 7,
        "hidden": 256,
        "action_layers": [256, 256],
        "trunk_layers": [256, 256],
        "activation": "silu",
        "action_features": "axis_angle",
    }
    assert config_hash(c.to_dict()) == config_hash(HeadConfig.from_dict(c.to_dict()).to_dict())
    g = HeadConfig(latent_dim=16, gripper_names=NAMES)
    assert HeadConfig.from_dict(g.to_dict()) == g and g.input_dim == 7 + 6
    with pytest.raises(ValueError, match="distinct"):
        HeadConfig(gripper_names=("a", "a"))


def test_export_and_load_round_trip_with_the_family(tmp_path: Path) -> None:
    c = HeadConfig(latent_dim=8, hidden=16, action_features="rot6d", gripper_names=NAMES)
    model = fresh_head(c, 3)
    export_head(model, tmp_path, "h")
    spec = json.loads((tmp_path / "head.json").read_text())
    assert spec["gripper"]["names"] == list(NAMES)
    assert all(lo < hi for lo, hi in zip(spec["gripper"]["min"], spec["gripper"]["max"], strict=True))
    back = load_head_bundle(tmp_path)
    assert HeadConfig.from_dict(spec) == c
    z, a = torch.randn(4, 8), torch.randn(5, 7) * 0.3
    g = model.gripper_mean.clone()
    with torch.no_grad():
        ref, out = model.cross(z, a, g), back.cross(z, a, g)
        assert torch.equal(ref, out)
        moved = back.cross(z, a, g + back.gripper_std)
    assert (moved - out).abs().max() > 1e-4  # the head reads g


def test_g_is_required_exactly_where_the_head_reads_it() -> None:
    with_g = fresh_head(HeadConfig(latent_dim=8, hidden=16, gripper_names=NAMES), 1)
    without = fresh_head(HeadConfig(latent_dim=8, hidden=16), 1)
    z, a = torch.randn(2, 8), torch.randn(3, 7)
    with pytest.raises(ValueError, match="conditioned on the gripper"):
        with_g.cross(z, a)
    with pytest.raises(ValueError, match="no gripper descriptor"):
        without.cross(z, a, torch.zeros(6))
    # per-pair descriptors (training batches): (..., G) broadcast with the actions
    per_pair = with_g(torch.randn(3, 8), a, with_g.gripper_mean.expand(3, 6))
    assert per_pair.shape == (3, 6)
