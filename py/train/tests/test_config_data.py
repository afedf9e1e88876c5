"""Configs (TOML, unknown keys rejected) and dataset bad input."""

from __future__ import annotations

import shutil
from collections.abc import Callable
from pathlib import Path

import numpy as np
import pytest

from obtrain.acquisition import load_acquisition_config
from obtrain.cli import main as cli_main
from obtrain.config import ConfigError, FitConfig, load_fit_config
from obtrain.data import DatasetError, load_dataset

# The repository root (py/train/tests/<file> -> three levels up).
REPO = Path(__file__).resolve().parents[3]


TRAIN_CONFIGS = sorted((REPO / "configs" / "train").rglob("*.toml"))
ACQUISITION = REPO / "configs" / "train" / "acquisition.toml"
#: configs/train files of another command than ``obtrain fit``, with that command's loader.
NON_FIT_CONFIGS: dict[Path, Callable[[Path], object]] = {
    ACQUISITION: load_acquisition_config,
    REPO / "configs" / "train" / "acquisition-ring.toml": load_acquisition_config,
}


@pytest.mark.parametrize("path", [p for p in TRAIN_CONFIGS if p not in NON_FIT_CONFIGS], ids=lambda p: p.name)
def test_every_shipped_config_loads(path: Path) -> None:
    cfg = load_fit_config(path)
    assert isinstance(cfg, FitConfig)


def test_every_shipped_non_fit_config_loads_with_its_own_loader() -> None:
    # Every non-fit config is listed and exists (nothing in configs/train escapes both tests)
    # and is refused by the fit loader, so it cannot be passed to `obtrain fit` by mistake.
    assert set(NON_FIT_CONFIGS) <= set(TRAIN_CONFIGS)
    for path, loader in NON_FIT_CONFIGS.items():
        assert loader(path) is not None
        with pytest.raises(ConfigError, match=rf"{path.name}: unknown table"):
            load_fit_config(path)
    cfg = load_acquisition_config(ACQUISITION)
    assert cfg.hidden == (128, 128) and (cfg.epochs, cfg.batch_size, cfg.seed) == (300, 256, 0)
    assert (cfg.lr, cfg.weight_decay) == (1e-3, 1e-4)
    assert (cfg.target_samples, cfg.target_seed, cfg.first_view, cfg.fold) == (32, 0, 0, "train")


def test_paper_config_is_the_paper() -> None:
    cfg = load_fit_config(REPO / "configs" / "train" / "paper.toml")
    t = cfg.train
    assert (t.epochs, t.batch_size, t.lr, t.weight_decay, t.samples) == (60, 128, 5e-4, 1e-4, 8)
    assert (t.beta_succ, t.beta_margin, t.beta_slip) == (300.0, 1e-2, 1e-2)
    assert (t.rate_anneal_epochs, t.warmup_epochs, t.grad_clip, t.autocast, t.estimator) == (
        15,
        10,
        1.0,
        "auto",  # bf16 where the device has native bf16 (obtrain.fit.resolve_speed), as the paper's GPU runs
        "marg",
    )
    assert (cfg.model.encoder, cfg.model.latent_dim, cfg.model.features) == ("resnet18", 64, 256)


def test_unknown_config_keys_are_rejected_with_file_and_key(tmp_path: Path) -> None:
    bad = tmp_path / "bad.toml"
    bad.write_text("[train]\nepochs = 3\nlearning_rate = 0.1\n")
    with pytest.raises(ConfigError, match=r"bad\.toml: unknown key 'learning_rate' in \[train\]"):
        load_fit_config(bad)
    bad.write_text("[optim]\nlr = 0.1\n")
    with pytest.raises(ConfigError, match=r"bad\.toml: unknown table \[optim\]"):
        load_fit_config(bad)
    bad.write_text("[train]\nepochs = 'ten'\n")
    with pytest.raises(ConfigError, match=r"\[train\] epochs must be an integer"):
        load_fit_config(bad)
    with pytest.raises(ConfigError, match="unknown key 'sampels'"):
        load_fit_config(None, ["train.sampels=4"])
    assert load_fit_config(None, ["train.samples=1", "model.latent_dim=16"]).train.samples == 1


def test_cli_reports_config_errors(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    bad = tmp_path / "x.toml"
    bad.write_text("[model]\nencoderr = 'mlp'\n")
    assert cli_main(["fit", "--data", str(tmp_path), "--config", str(bad), "--out", str(tmp_path / "r")]) == 2
    assert "unknown key 'encoderr' in [model]" in capsys.readouterr().err


def test_dataset_missing_fold_or_key(small_synthetic: Path, tmp_path: Path) -> None:
    ds = load_dataset(small_synthetic)
    assert ds.folds["train"].n_scenes == 384 and ds.folds["train"].view_shape() == (8,)
    broken = tmp_path / "d"
    shutil.copytree(small_synthetic, broken)
    shutil.rmtree(broken / "val")
    with pytest.raises(DatasetError, match=r"fold 'val' is missing"):
        load_dataset(broken)
    shutil.copytree(small_synthetic / "val", broken / "val")
    shard = broken / "train" / "shard-00000.npz"
    with np.load(shard) as z:
        arrays = {k: z[k] for k in z.files if k != "weight"}
    np.savez(shard, **arrays)
    with pytest.raises(DatasetError, match=r"shard-00000\.npz: missing key 'weight'"):
        load_dataset(broken)
    arrays["weight"] = np.ones(arrays["success"].shape[:1], dtype=np.float32)
    np.savez(shard, **arrays)
    with pytest.raises(DatasetError, match=r"key 'weight' must have shape"):
        load_dataset(broken)
    (broken / "manifest.json").unlink()
    with pytest.raises(DatasetError, match="missing dataset manifest"):
        load_dataset(broken)


def test_image_shards_become_rgbd_channels(tmp_path: Path) -> None:
    rng = np.random.default_rng(0)
    s, v, n = 3, 2, 4
    arrays = {
        "rgb": rng.integers(0, 256, (s, v, 6, 5, 3), dtype=np.uint8),
        "depth": rng.random((s, v, 6, 5)).astype(np.float16),
        "state": np.zeros((s, 14), np.float32),
        "object_id": np.zeros(s, np.int16),
        "actions": np.zeros((s, n, 7), np.float32),
        "success": np.zeros((s, n), np.uint8),
        "slip": np.zeros((s, n), np.float32),
        "margin": np.zeros((s, n), np.float32),
        "executable": np.ones((s, n), bool),
        "weight": np.ones((s, n), np.float32),
    }
    for fold in ("train", "val"):
        (tmp_path / fold).mkdir()
        np.savez(tmp_path / fold / "shard-00000.npz", **arrays)
    (tmp_path / "manifest.json").write_text("{}")
    fold = load_dataset(tmp_path, ("train", "val")).folds["train"]
    x = fold.observations(np.arange(3))
    assert tuple(x.shape) == (3, 2, 4, 6, 5)
    np.testing.assert_allclose(x[1, 0, 2].numpy(), arrays["rgb"][1, 0, :, :, 2] / 255.0, rtol=1e-6)
    np.testing.assert_allclose(x[2, 1, 3].numpy(), arrays["depth"][2, 1].astype(np.float32))
