"""Training over a gripper family (issue 19): a dataset whose shards store each scene's gripper
descriptor trains a head conditioned on it (``[model] gripper = "auto"``), exports the family's
ranges, and learns an outcome that depends on g; ``[train] grippers`` keeps the named members;
``gripper = "off"`` trains a head of one gripper; "on" without a family is refused."""

from __future__ import annotations

import json
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest
import torch
from synthetic_data import MEMBERS, NAMES, write_family_dataset

from obtrain.config import load_fit_config
from obtrain.data import load_dataset
from obtrain.export import export_bundle, load_head_bundle
from obtrain.fit import fit
from obtrain.score import score_fold

REPO = Path(__file__).resolve().parents[3]
SYNTH = REPO / "configs" / "train" / "synthetic.toml"


@pytest.fixture(scope="module")
def family(tmp_path_factory: pytest.TempPathFactory) -> Path:
    return write_family_dataset(tmp_path_factory.mktemp("family"), {"train": 256, "val": 64})


def test_a_family_dataset_trains_a_conditioned_head(family: Path, tmp_path: Path) -> None:
    cfg = load_fit_config(SYNTH, ["train.epochs=6"])
    fit(family, cfg, tmp_path / "run", progress=False)
    export_bundle(tmp_path / "run", tmp_path / "bundle")
    spec = json.loads((tmp_path / "bundle" / "head.json").read_text())
    assert spec["gripper"]["names"] == list(NAMES)
    np.testing.assert_allclose(spec["gripper"]["min"], MEMBERS.min(0), rtol=1e-6)
    head = load_head_bundle(tmp_path / "bundle")
    z, a = torch.zeros(1, head.config.latent_dim), torch.zeros(4, 7)
    with torch.no_grad():
        s0 = torch.sigmoid(head.cross(z, a, torch.from_numpy(MEMBERS[0]))[..., 0]).mean()
        s1 = torch.sigmoid(head.cross(z, a, torch.from_numpy(MEMBERS[1]))[..., 0]).mean()
    assert float(s1 - s0) > 0.1, (float(s0), float(s1))  # it learned what g does
    # the Rust head scores each scene with its own descriptor (obtrain.score.score_fold)
    val = load_dataset(family, ("val",)).folds["val"]
    assert val.gripper_id is not None
    s = score_fold(tmp_path / "bundle", val, k=4)["s"]
    by_member = [float(s[val.gripper_id == m].mean()) for m in (0, 1)]
    assert by_member[1] - by_member[0] > 0.05, by_member
    with pytest.raises(ValueError, match="stores no 'gripper'"):
        score_fold(tmp_path / "bundle", replace(val, gripper=None), k=4)


def test_off_and_member_selection_and_refusals(family: Path, tmp_path: Path, small_synthetic: Path) -> None:
    off = load_fit_config(SYNTH, ["train.epochs=1", 'model.gripper="off"', "train.grippers=[1]"])
    res = fit(family, off, tmp_path / "off", progress=False)
    assert res.model.head.config.gripper_dim == 0
    info = json.loads((tmp_path / "off" / "config.json").read_text())
    assert info["n_train_scenes"] == 128  # member 1 only
    on = load_fit_config(SYNTH, ["train.epochs=1", 'model.gripper="on"'])
    with pytest.raises(ValueError, match="needs a corpus over a gripper family"):
        fit(small_synthetic, on, tmp_path / "on", progress=False)
    sel = load_fit_config(SYNTH, ["train.epochs=1", "train.grippers=[0]"])
    with pytest.raises(ValueError, match=r"grippers = \[0\] needs a corpus over a gripper family"):
        fit(small_synthetic, sel, tmp_path / "sel", progress=False)
