"""The CPU fast path of ``obtrain fit`` (docs/training.md, "The CPU fast path"): bf16 detection
and its fp32 fallback, the speed keys' validation, the channels-last batch assembly, the fast
path against the old path on tiny image fits, and determinism (prefetch and the per-epoch host
sync change no value; a run repeats bit for bit)."""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

import numpy as np
import pytest
import torch

from obtrain.config import ConfigError, FitConfig, ModelConfig, TrainConfig, load_fit_config
from obtrain.data import Dataset, Fold
from obtrain.fit import CHECKPOINT, OLD_PATH, cpu_isa, fit, make_batch, observations_nhwc, resolve_speed

CPU = torch.device("cpu")
FLAGS_BF16 = (
    "processor : 0\nmodel name : Test CPU\nflags : fpu sse2 avx2 fma avx512f avx512_bf16 amx_tile amx_bf16\n"
)
FLAGS_AVX2 = "processor : 0\nmodel name : Old CPU\nflags : fpu sse2 avx2 fma\n"


def _isa(native: bool) -> dict[str, Any]:
    return {"cpu": "x", "flags": ["avx512_bf16"] if native else ["avx2"], "native_bf16": native}


def test_cpu_isa_reads_the_flags_and_needs_a_bf16_flag() -> None:
    with_bf16 = cpu_isa(FLAGS_BF16)
    assert with_bf16["cpu"] == "Test CPU"
    assert {"avx512_bf16", "amx_bf16", "amx_tile", "avx512f"} <= set(with_bf16["flags"])
    assert with_bf16["native_bf16"] == with_bf16["onednn_bf16"]
    old = cpu_isa(FLAGS_AVX2)
    assert old["native_bf16"] is False and old["flags"] == ["avx2", "fma"]
    assert cpu_isa("")["native_bf16"] is False  # no /proc/cpuinfo (not Linux): fp32


@pytest.mark.parametrize(
    ("encoder", "autocast", "native", "expect"),
    [
        ("small_cnn", "auto", True, "bf16"),
        ("resnet18", "auto", True, "bf16"),
        ("small_cnn", "auto", False, "none"),  # the fallback: no AVX512_BF16 / AMX
        ("resnet18", "auto", False, "none"),
        ("mlp", "auto", True, "none"),  # small matmuls: fp32 is faster
        ("state_mlp", "auto", True, "none"),
        ("small_cnn", "bf16", False, "bf16"),  # explicit values are kept
        ("small_cnn", "none", True, "none"),
    ],
)
def test_autocast_auto_resolves_per_cpu_and_encoder(
    encoder: str, autocast: str, native: bool, expect: str
) -> None:
    cfg = FitConfig(model=ModelConfig(encoder=encoder), train=TrainConfig(autocast=autocast))
    speed, record = resolve_speed(cfg, CPU, _isa(native))
    assert speed.autocast == expect
    assert (
        record["autocast"] == expect
        and record["autocast_requested"] == autocast
        and record["autocast_reason"]
    )
    assert speed.channels_last == (encoder in ("small_cnn", "resnet18"))
    assert record["isa"]["native_bf16"] is native


def test_resnet18_on_tiny_views_trains_in_fp32_on_a_cpu() -> None:
    # torch's CPU bf16 convolution backward returns garbage weight gradients where a stride-2 3x3
    # convolution sees a 1x1 input (resnet18 on views of 16 px or less): auto picks fp32 there,
    # an explicit bf16 is refused naming the key, and CUDA and 17 px keep bf16.
    auto = FitConfig(model=ModelConfig(encoder="resnet18"), train=TrainConfig(autocast="auto"))
    speed, record = resolve_speed(auto, CPU, _isa(True), view_shape=(4, 16, 16))
    assert speed.autocast == "none" and "16 px" in record["autocast_reason"]
    assert resolve_speed(auto, CPU, _isa(True), view_shape=(4, 17, 40))[0].autocast == "bf16"
    small = FitConfig(model=ModelConfig(encoder="small_cnn"), train=TrainConfig(autocast="auto"))
    assert resolve_speed(small, CPU, _isa(True), view_shape=(4, 16, 16))[0].autocast == "bf16"
    forced = FitConfig(model=ModelConfig(encoder="resnet18"), train=TrainConfig(autocast="bf16"))
    with pytest.raises(ValueError, match=r"\[train\] autocast = 'bf16'.*12 px views"):
        resolve_speed(forced, CPU, _isa(True), view_shape=(4, 12, 64))
    assert resolve_speed(forced, CPU, _isa(True), view_shape=(4, 17, 17))[0].autocast == "bf16"


def test_speed_keys_are_validated_with_file_and_key(tmp_path: Path) -> None:
    bad = tmp_path / "speed.toml"
    cases = {
        "optimizer_impl = 'fast'": r"speed\.toml: \[train\] optimizer_impl must be one of",
        "host_sync = 'never'": r"speed\.toml: \[train\] host_sync must be one of",
        "autocast = 'fp16'": r"speed\.toml: \[train\] autocast must be one of",
        "channels_last = 'yes'": r"speed\.toml: \[train\] channels_last must be a boolean",
        "prefetch = 1": r"speed\.toml: \[train\] prefetch must be a boolean",
        "host_sync = 3": r"speed\.toml: \[train\] host_sync must be a string",
        "fast_path = false": r"speed\.toml: unknown key 'fast_path' in \[train\]",
    }
    for line, message in cases.items():
        bad.write_text(f"[train]\n{line}\n")
        with pytest.raises(ConfigError, match=message):
            load_fit_config(bad)
    t = load_fit_config(None).train
    assert (t.autocast, t.channels_last, t.optimizer_impl, t.host_sync, t.prefetch) == (
        "auto",
        True,
        "fused",
        "epoch",
        True,
    )
    old = load_fit_config(None, [f"train.{k}={json.dumps(v)}" for k, v in OLD_PATH.items()]).train
    assert (old.channels_last, old.optimizer_impl, old.host_sync, old.prefetch) == (
        False,
        "loop",
        "step",
        False,
    )


def image_fold(name: str, scenes: int, views: int = 2, hw: int = 16, seed: int = 0) -> Fold:
    """Random RGB-D views; success follows the mean red of the first view (something to learn)."""
    rng = np.random.default_rng(seed)
    images = rng.integers(0, 256, (scenes, views, hw, hw, 3), dtype=np.uint8)
    red = images[:, 0, :, :, 0].mean(axis=(1, 2)) / 255.0
    n_a = 4
    actions = rng.standard_normal((scenes, n_a, 7)).astype(np.float32)
    p = 1.0 / (1.0 + np.exp(-(8.0 * (red[:, None] - 0.5) + actions[..., 0])))
    executable = np.ones((scenes, n_a), dtype=np.bool_)
    executable[::5, 1] = False
    return Fold(
        name=name,
        images=images,
        depth=rng.uniform(0.3, 1.2, (scenes, views, hw, hw)).astype(np.float16),
        obs=None,
        state=rng.standard_normal((scenes, 14)).astype(np.float32),
        object_id=(np.arange(scenes) % 3).astype(np.int16),
        actions=actions,
        success=(rng.random((scenes, n_a)) < p).astype(np.uint8),
        slip=(rng.random((scenes, n_a)) * 0.01).astype(np.float32),
        margin=rng.standard_normal((scenes, n_a)).astype(np.float32),
        executable=executable,
        weight=rng.uniform(0.5, 2.0, (scenes, n_a)).astype(np.float32),
    )


def image_dataset(hw: int = 16) -> Dataset:
    folds = {"train": image_fold("train", 24, hw=hw, seed=0), "val": image_fold("val", 8, hw=hw, seed=1)}
    return Dataset(root=Path("<memory>"), manifest={}, manifest_hash="test", folds=folds)


@pytest.fixture(scope="module")
def images() -> Dataset:
    return image_dataset()


#: The view side of each encoder's fits: resnet18 trains in bf16 on a CPU from 17 px only
#: (obtrain.fit.BF16_MIN_RESNET_SIDE).
FIT_SIDE = {"small_cnn": 16, "resnet18": 32}


def test_channels_last_assembly_is_the_same_values(images: Dataset) -> None:
    fold = images.folds["train"]
    idx = np.array([5, 0, 17, 3])
    for views in (0, 1):
        ref = fold.observations(idx, views)
        nhwc = observations_nhwc(fold, idx, views)
        assert torch.equal(ref, nhwc) and nhwc.shape == ref.shape
        flat = nhwc.reshape(-1, *nhwc.shape[2:])
        assert flat.is_contiguous(memory_format=torch.channels_last)
    b = make_batch(fold, idx, 0, False, CPU, channels_last=True)
    assert torch.equal(b.obs, fold.observations(idx, 0))


def _cfg(encoder: str, epochs: int = 2, **train: Any) -> FitConfig:
    model = ModelConfig(encoder=encoder, latent_dim=8, features=16, head_hidden=16)
    base: dict[str, Any] = {"epochs": epochs, "batch_size": 8, "warmup_epochs": 1, "rate_anneal_epochs": 2}
    return FitConfig(model=model, train=TrainConfig(**{**base, **train}))


def _run(ds: Dataset, cfg: FitConfig, out: Path) -> list[dict[str, Any]]:
    return fit(out, cfg, out, progress=False, dataset=ds).history


@pytest.mark.parametrize("encoder", ["small_cnn", "resnet18"])
def test_fast_path_matches_the_old_path(tmp_path: Path, encoder: str) -> None:
    # The same objective, batches and eps: in fp32 the fast path's layout and kernels differ from
    # the old path's only in float summation order, which Adam's normalisation amplifies most in the
    # rate R (its gradient is tiny early on): on the 32 px ResNet fit, measured over the oneDNN
    # AMX, avx512_core_bf16 and AVX2 kernels and torch's native convolutions, the two paths differ
    # by up to 1.3e-4 in D_succ and 2.7% in R after 3 steps. bf16 autocast (the loss stays fp32)
    # moves the loss and the distortions by under 0.1% there; the rate R of this tiny ResNet fit
    # (BatchNorm over 16 images) is chaotic between any two precisions, so it is compared in fp32 only.
    images = image_dataset(FIT_SIDE[encoder])
    old = _run(images, _cfg(encoder, **OLD_PATH, autocast="none"), tmp_path / "old")
    fp32 = _run(images, _cfg(encoder, autocast="none"), tmp_path / "fp32")
    bf16 = _run(images, _cfg(encoder, autocast="bf16"), tmp_path / "bf16")
    for a, b, c in zip(old, fp32, bf16, strict=True):
        for key in ("train_loss", "train_D_succ", "val_D_succ"):
            assert b[key] == pytest.approx(a[key], rel=1e-3), (key, a[key], b[key])
        assert b["train_R"] == pytest.approx(a["train_R"], rel=5e-2), (a["train_R"], b["train_R"])
        for key in ("train_loss", "train_D_succ", "val_D_succ"):
            assert c[key] == pytest.approx(a[key], rel=0.01), (key, a[key], c[key])
        assert (a["autocast"], b["autocast"], c["autocast"]) == ("none", "none", "bf16")
        assert a["steps"] == b["steps"] == c["steps"] == 3
    info = json.loads((tmp_path / "bf16" / "config.json").read_text())
    assert info["speed"]["autocast"] == "bf16" and info["speed"]["channels_last"] is True
    assert info["speed"]["optimizer_impl"] == "fused" and "native_bf16" in info["speed"]["isa"]
    # The exported weights keep the standard layout whatever ran.
    state = torch.load(tmp_path / "fp32" / CHECKPOINT, weights_only=False)["encoder_state"]
    assert all(t.is_contiguous() for t in state.values())


def _states(run: Path) -> dict[str, torch.Tensor]:
    ckpt = torch.load(run / CHECKPOINT, weights_only=False)
    return {
        **{f"e.{k}": v for k, v in ckpt["encoder_state"].items()},
        **{f"h.{k}": v for k, v in ckpt["head_state"].items()},
    }


def test_prefetch_and_host_sync_change_no_value(images: Dataset, tmp_path: Path) -> None:
    # Prefetch only moves the batch assembly to a thread and "epoch" only moves the loss
    # readout: the same bytes of every weight and the same metrics as per-step syncing in line.
    runs = {
        "fast": _cfg("small_cnn", autocast="bf16"),
        "again": _cfg("small_cnn", autocast="bf16"),
        "inline": _cfg("small_cnn", autocast="bf16", prefetch=False, host_sync="step"),
    }
    hist = {name: _run(images, cfg, tmp_path / name) for name, cfg in runs.items()}
    ref = _states(tmp_path / "fast")
    for name in ("again", "inline"):
        other = _states(tmp_path / name)
        assert ref.keys() == other.keys()
        for k in ref:
            assert torch.equal(ref[k], other[k]), (name, k)
        for a, b in zip(hist["fast"], hist[name], strict=True):
            for key in ("train_loss", "train_D_succ", "train_R", "val_D_succ", "val_within_auc"):
                assert a[key] == b[key], (name, key)


def test_resume_across_speed_settings(images: Dataset, tmp_path: Path) -> None:
    # A checkpoint of the old path resumes on the fast path (optimizer state moved to the
    # parameters' layout, the fused kernel switched on) and continues like the old path would.
    run = tmp_path / "run"
    _run(images, _cfg("small_cnn", epochs=1, **OLD_PATH, autocast="none"), run)
    resumed = fit(
        run, _cfg("small_cnn", epochs=2, autocast="none"), run, resume=True, progress=False, dataset=images
    )
    full = _run(images, _cfg("small_cnn", epochs=2, **OLD_PATH, autocast="none"), tmp_path / "full")
    assert resumed.history[-1]["train_loss"] == pytest.approx(full[-1]["train_loss"], rel=1e-4)
    info = json.loads((run / "config.resume-2.json").read_text())
    assert info["speed"]["optimizer_impl"] == "fused"


@pytest.mark.parametrize("host_sync", ["epoch", "step"])
def test_non_finite_epoch_keeps_the_checkpoint(images: Dataset, tmp_path: Path, host_sync: str) -> None:
    from obtrain.fit import TrainingDiverged

    run = tmp_path / "run"
    _run(images, _cfg("small_cnn", epochs=1, host_sync=host_sync), run)
    before = (run / CHECKPOINT).read_bytes()
    with pytest.raises(TrainingDiverged, match=r"non-finite loss at epoch 2, step \d+ .*\(epoch 1\)"):
        fit(
            run,
            _cfg("small_cnn", epochs=3, lr=1e30, host_sync=host_sync),
            run,
            resume=True,
            progress=False,
            dataset=images,
        )
    assert (run / CHECKPOINT).read_bytes() == before
    assert len((run / "metrics.jsonl").read_text().splitlines()) == 1
