"""Training (Algorithm 1): ``obtrain fit --data DIR --config FILE --out RUN``.

A run folder holds ``config.json`` (resolved config, seeds, git commit, dataset
manifest hash, world size), ``metrics.jsonl`` (one JSON object per epoch) and
``checkpoint.pt`` (the last epoch whose every step had a finite loss; written
atomically, so a diverging epoch never replaces it).

Randomness: every draw derives from ``train.seed`` through
``torch.Generator().manual_seed(hash(seed, purpose, epoch, step))``: the
shuffling of epoch e, the encoder noise eps of each step, and the validation
noise (``train.val_samples_seed``); with ``[train] view_subsets = "random"``
also the fused view subset of every training scene, per (seed, epoch, scene
index) (:func:`random_view_mask`), so it does not depend on the batch, the
rank or the thread count. Model initialisation uses
``torch.manual_seed(seed)``. A resumed run therefore continues exactly as an
uninterrupted one, and a data-parallel run draws the same global batch and the
same eps as one process (each rank takes its slice).

Data parallel: under ``torchrun`` (``WORLD_SIZE`` > 1) the model is wrapped
in DistributedDataParallel (gloo on CPU, nccl on GPU); every rank reads the
whole dataset, takes a contiguous slice of each global batch, and normalises
the loss by the all-reduced counts of scenes (those with an executable pair, whose
weights are self-normalised per scene) and of all scenes, so the averaged gradient
equals the one-process gradient of the global batch. Rank 0 writes the run
folder.

Speed (docs/training.md, "The CPU fast path"): :func:`resolve_speed` turns the ``[train]``
speed options into what runs (bf16 autocast only where the CPU has native bf16, detected
by :func:`cpu_isa`) and the run folder records it (``config.json`` ``speed``, each metrics
line's ``autocast``). None of the options changes a random draw: the batches, the eps and
the view subsets are the same whatever the options and the thread count.
"""

from __future__ import annotations

import math
import os
import platform
import sys
import time
from collections.abc import Callable, Iterator
from concurrent.futures import Future, ThreadPoolExecutor
from dataclasses import asdict, dataclass, replace
from pathlib import Path
from typing import Any

import numpy as np
import numpy.typing as npt
import torch
import torch.distributed as dist
from torch import nn

from obdata.jsonfloat import dumps
from obdata.provenance import git_commit
from obdata.runs import CHECKPOINT, CHECKPOINT_KEYS, RUN_CONFIG, append_metrics, checkpoint_path
from obtrain.config import FitConfig, HeadConfig
from obtrain.data import Dataset, Fold, load_dataset
from obtrain.encoder import Encoder, build_encoder
from obtrain.head import OutcomeHead
from obtrain.infer import NATIVE_BF16_FLAGS, cpu_info
from obtrain.loss import (
    OUTCOMES,
    LossWeights,
    head_cross_batch,
    is_warmup,
    outcome_loss,
    rate_weight,
    scene_weights,
)
from obtrain.metrics import action_response, pooled_auc, within_scene_auc


class TrainingDiverged(RuntimeError):
    """A non-finite loss; the last good checkpoint is kept."""


def _seed_for(*parts: int) -> int:
    h = 1469598103934665603
    for p in parts:
        h = ((h ^ (p & 0xFFFFFFFFFFFFFFFF)) * 1099511628211) & 0xFFFFFFFFFFFFFFFF
    return h & 0x7FFFFFFFFFFFFFFF


PURPOSE_SHUFFLE, PURPOSE_EPS, PURPOSE_VAL, PURPOSE_VIEWS = 1, 2, 3, 4


def random_view_mask(seed: int, epoch: int, scenes: npt.NDArray[np.int64], n_views: int) -> torch.Tensor:
    """The fused view subsets of ``[train] view_subsets = "random"``: (len(scenes), n_views) bool.

    Scene ``j`` (its row in the training fold, after ``exclude_objects`` and
    ``max_train_scenes``) in epoch ``e`` draws from
    ``torch.Generator().manual_seed(_seed_for(seed, PURPOSE_VIEWS, e, j))``:
    first the subset size ``k = torch.randint(1, n_views + 1)`` (uniform in
    1..V, so single views and pairs are as frequent as the full set), then
    ``torch.randperm(n_views)``, whose first ``k`` entries are the fused views.
    """
    if n_views < 1:
        raise ValueError(f"n_views must be >= 1, got {n_views}")
    mask = torch.zeros(len(scenes), n_views, dtype=torch.bool)
    for row, j in enumerate(scenes.tolist()):
        gen = torch.Generator().manual_seed(_seed_for(seed, PURPOSE_VIEWS, epoch, int(j)))
        k = int(torch.randint(1, n_views + 1, (1,), generator=gen))
        mask[row, torch.randperm(n_views, generator=gen)[:k]] = True
    return mask


class OutcomeModel(nn.Module):
    """Encoder + head; ``forward`` is the whole training forward (one DDP call)."""

    def __init__(self, encoder: Encoder, head: OutcomeHead, constant_z: bool = False) -> None:
        super().__init__()
        self.encoder = encoder
        self.head = head
        self.constant_z = constant_z

    def encode(
        self, obs: torch.Tensor, mask: torch.Tensor | None = None
    ) -> tuple[torch.Tensor, torch.Tensor]:
        mu, logvar = self.encoder(obs, mask)
        if self.constant_z:
            # E8 (ii): the representation is replaced by a constant; the
            # encoder output is multiplied by zero to keep the graph connected.
            return mu * 0.0, logvar * 0.0
        return mu, logvar

    def forward(
        self,
        obs: torch.Tensor,
        actions: torch.Tensor,
        eps: torch.Tensor | None,
        mask: torch.Tensor | None = None,
        gripper: torch.Tensor | None = None,
    ) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
        """(head outputs (B, K, N_a, 6), mu, logvar); ``eps=None`` means z = mu; ``mask``
        (B, V) bool: the fused views of each scene (None: all); ``gripper`` (B, G) each scene's
        descriptor, read only by a head conditioned on it."""
        mu, logvar = self.encode(obs, mask)
        if eps is None:
            z = mu[:, None, :]
        else:
            z = mu[:, None, :] + torch.exp(0.5 * logvar)[:, None, :] * eps
        g = gripper if self.head.config.gripper_dim else None
        return head_cross_batch(self.head, z, actions, g), mu, logvar


@dataclass
class Batch:
    obs: torch.Tensor
    actions: torch.Tensor
    success: torch.Tensor
    margin: torch.Tensor
    slip: torch.Tensor
    weight: torch.Tensor
    executable: torch.Tensor
    gripper: torch.Tensor | None = None  # (B, G): a corpus over a gripper family


def observations_nhwc(fold: Fold, idx: npt.NDArray[np.int64], views: int) -> torch.Tensor:
    """:meth:`Fold.observations` of an image fold assembled channels-last: the same values bit for
    bit, shape (B, V, 4, H, W) with NHWC strides (each view is a ``torch.channels_last`` image),
    built by numpy in one pass (u8 -> f32 / 255 and f16 -> f32 written in place; numpy
    releases the GIL, so a prefetch thread overlaps it with the step)."""
    assert fold.images is not None and fold.depth is not None
    v = slice(None) if views <= 0 else slice(0, views)
    rgb = fold.images[idx, v]
    depth = fold.depth[idx, v]
    out = np.empty((*rgb.shape[:4], 4), dtype=np.float32)
    np.divide(rgb, np.float32(255.0), out=out[..., :3], dtype=np.float32)
    out[..., 3] = depth
    return torch.from_numpy(out).permute(0, 1, 4, 2, 3)


def make_batch(
    fold: Fold,
    idx: npt.NDArray[np.int64],
    views: int,
    state_input: bool,
    device: torch.device,
    channels_last: bool = False,
) -> Batch:
    """The batch of scenes ``idx``; ``channels_last`` assembles image views NHWC
    (:func:`observations_nhwc`, the same values)."""

    def t(a: npt.NDArray[Any]) -> torch.Tensor:
        return torch.from_numpy(np.ascontiguousarray(a[idx])).to(device)

    if channels_last and fold.is_image and not state_input:
        obs = observations_nhwc(fold, idx, views)
    else:
        obs = fold.observations(idx, views, state_input)
    return Batch(
        obs=obs.to(device),
        actions=t(fold.actions),
        success=t(fold.success),
        margin=t(fold.margin),
        slip=t(fold.slip),
        weight=t(fold.weight),
        executable=t(fold.executable),
        gripper=None if fold.gripper is None else t(fold.gripper),
    )


def input_normalisation(
    fold: Fold, state_input: bool, max_scenes: int = 512
) -> tuple[torch.Tensor, torch.Tensor]:
    """Per-channel (images) or per-feature (vectors) mean/std over (up to) the first scenes."""
    idx = np.arange(min(fold.n_scenes, max_scenes))
    x = fold.observations(idx, 0, state_input)
    if x.dim() == 5:
        flat = x.permute(2, 0, 1, 3, 4).reshape(x.shape[2], -1)
    else:
        flat = x.reshape(-1, x.shape[-1]).T
    return flat.mean(dim=1), flat.std(dim=1)


def build_model(
    config: FitConfig,
    view_shape: tuple[int, ...],
    init_weights: Path | None,
    gripper_names: tuple[str, ...] = (),
) -> OutcomeModel:
    torch.manual_seed(config.train.seed)
    encoder = build_encoder(config.model, view_shape, init_weights)
    head = OutcomeHead(config.model.head_config(gripper_names))
    return OutcomeModel(encoder, head, constant_z=config.train.constant_z)


def gripper_family(
    config: FitConfig, manifest: dict[str, Any], fold: Fold, where: object
) -> dict[str, Any] | None:
    """The gripper family the head is conditioned on (``[model] gripper``), or None: ``names``,
    ``min``, ``max`` from the dataset manifest's ``gripper_family``; ValueError naming the dataset
    when "on" meets a dataset without one."""
    mode = config.model.gripper
    has = fold.gripper is not None
    if mode == "on" and not has:
        raise ValueError(
            f"{where}: [model] gripper = \"on\" needs a corpus over a gripper family (key 'gripper')"
        )
    if mode == "off" or not has:
        return None
    fam = manifest.get("gripper_family")
    if not isinstance(fam, dict) or not all(k in fam for k in ("names", "min", "max")):
        raise ValueError(
            f"{where}: the shards store 'gripper' but manifest.json has no gripper_family names/min/max"
        )
    assert fold.gripper is not None
    if fold.gripper.shape[1] != len(fam["names"]):
        raise ValueError(
            f"{where}: 'gripper' has {fold.gripper.shape[1]} components, the family names {fam['names']}"
        )
    return {"names": tuple(str(n) for n in fam["names"]), "min": list(fam["min"]), "max": list(fam["max"])}


def _filter_grippers(fold: Fold, keep: tuple[int, ...], where: object) -> Fold:
    if not keep:
        return fold
    if fold.gripper_id is None:
        raise ValueError(f"{where}: [train] grippers = {list(keep)} needs a corpus over a gripper family")
    return fold.select(np.flatnonzero(np.isin(fold.gripper_id, np.asarray(keep))))


#: The /proc/cpuinfo flags recorded with a run and the benchmark (the ones that decide speed).
ISA_FLAGS = ("avx2", "fma", "avx512f", "avx512_vnni", "avx512_bf16", "amx_tile", "amx_bf16")
#: Encoders for which ``autocast = "auto"`` picks bf16 on a native-bf16 CPU: the CNNs, whose
#: convolutions run on AMX; the MLP encoders' small matmuls are faster in fp32 (docs/training.md).
BF16_ENCODERS = ("resnet18", "small_cnn")
#: The smallest view side on which the resnet18 encoder trains in bf16 on a CPU. On a view of 16
#: px or less a stride-2 3x3 convolution of layer4 (layer3 too at 8 px) sees a 1x1 input, and
#: torch 2.15's oneDNN bf16 backward for it returns weight gradients that differ from run to run
#: and reach 1e35 or NaN at the kernel taps that see only padding (measured on AMX and on the
#: avx512_core_bf16 kernels; 17 px and up repeat bit for bit). ``auto`` picks fp32 there and an
#: explicit ``bf16`` is refused (docs/training.md, "The CPU fast path").
BF16_MIN_RESNET_SIDE = 17
#: The ``[train]`` values of today's (pre-fast-path) training loop, for ``--set`` and the benchmark.
OLD_PATH: dict[str, object] = {
    "channels_last": False,
    "optimizer_impl": "loop",
    "host_sync": "step",
    "prefetch": False,
}


def cpu_isa(cpuinfo_text: str | None = None) -> dict[str, Any]:
    """The CPU as the speed options see it, from the one detector :func:`obtrain.infer.cpu_info`:
    model name, torch's kernel capability, the :data:`ISA_FLAGS` present, and ``native_bf16`` (a
    :data:`NATIVE_BF16_FLAGS` flag and oneDNN reporting bf16 support). ``cpuinfo_text`` replaces
    /proc/cpuinfo (tests); a system without it (not Linux) has no flags, so no native bf16."""
    info = cpu_info(cpuinfo_text)
    return {
        "cpu": info["cpu"],
        "capability": info["torch_cpu_capability"],
        "flags": [f for f in ISA_FLAGS if f in info["isa_flags"]],
        "onednn_bf16": info["onednn_bf16"],
        "native_bf16": info["native_bf16"],
    }


@dataclass(frozen=True)
class Speed:
    """What runs for the ``[train]`` speed options (:func:`resolve_speed`)."""

    autocast: str  # "bf16" | "none": resolved
    channels_last: bool
    optimizer_impl: str
    host_sync: str
    prefetch: bool


def resolve_speed(
    config: FitConfig,
    device: torch.device,
    isa: dict[str, Any] | None = None,
    view_shape: tuple[int, ...] | None = None,
) -> tuple[Speed, dict[str, Any]]:
    """The speed options that run and the record of them (``config.json`` ``speed``).

    ``autocast = "auto"`` is bf16 on CUDA where bf16 is supported, and on a CPU with native
    bf16 (:func:`cpu_isa`) for the :data:`BF16_ENCODERS`; fp32 elsewhere, and for resnet18 on a
    CPU when ``view_shape`` (one view, (4, H, W)) has a side under :data:`BF16_MIN_RESNET_SIDE`,
    where an explicit ``bf16`` raises ``ValueError``. ``channels_last`` applies to the CNN
    encoders only (the MLPs have no images)."""
    tc = config.train
    cnn = config.model.encoder in BF16_ENCODERS
    isa = cpu_isa() if isa is None and device.type == "cpu" else (isa or {})
    side = min(view_shape[1:]) if view_shape is not None and len(view_shape) == 3 else None
    tiny_resnet = (
        device.type == "cpu"
        and config.model.encoder == "resnet18"
        and side is not None
        and side < BF16_MIN_RESNET_SIDE
    )
    if tc.autocast == "bf16" and tiny_resnet:
        raise ValueError(
            f"[train] autocast = 'bf16': the resnet18 encoder on {side} px views trains in bf16 "
            f"on a CPU only from {BF16_MIN_RESNET_SIDE} px (torch's bf16 convolution backward "
            "returns garbage gradients there; docs/training.md); use 'auto' or 'none'"
        )
    if tc.autocast != "auto":
        ac, why = tc.autocast, "as configured"
    elif tiny_resnet:
        ac = "none"
        why = f"resnet18 on {side} px views: bf16 on a CPU needs {BF16_MIN_RESNET_SIDE} px or more"
    elif device.type == "cuda":
        native = bool(torch.cuda.is_bf16_supported())
        ac, why = ("bf16" if native else "none"), f"cuda bf16 supported: {native}"
    elif not isa.get("native_bf16", False):
        ac, why = "none", "no native bf16 on this CPU (avx512_bf16 / amx_bf16)"
    elif not cnn:
        ac, why = "none", f"encoder {config.model.encoder!r}: fp32 is faster for its small matmuls"
    else:
        ac, why = (
            "bf16",
            "native bf16 on this CPU: "
            + ", ".join(f for f in NATIVE_BF16_FLAGS if f in isa.get("flags", [])),
        )
    speed = Speed(
        autocast=ac,
        channels_last=tc.channels_last and cnn,
        optimizer_impl=tc.optimizer_impl,
        host_sync=tc.host_sync,
        prefetch=tc.prefetch,
    )
    record = {**asdict(speed), "autocast_requested": tc.autocast, "autocast_reason": why, "isa": isa}
    return speed, record


def make_optimizer(model: nn.Module, config: FitConfig, speed: Speed) -> torch.optim.AdamW:
    """AdamW with the kernel of ``optimizer_impl`` (the same update; ``loop`` is torch's CPU default)."""
    tc = config.train
    fused = True if speed.optimizer_impl == "fused" else None
    foreach = {"fused": None, "foreach": True, "loop": False}[speed.optimizer_impl]
    return torch.optim.AdamW(
        model.parameters(), lr=tc.lr, weight_decay=tc.weight_decay, foreach=foreach, fused=fused
    )


def _autocast(speed: Speed, device: torch.device) -> torch.autocast:
    enabled = speed.autocast == "bf16"
    return torch.autocast(device_type=device.type, dtype=torch.bfloat16, enabled=enabled)


@torch.no_grad()
def predict(
    model: OutcomeModel,
    fold: Fold,
    config: FitConfig,
    k: int,
    seed: int,
    batch_size: int = 256,
    device: torch.device | None = None,
    speed: Speed | None = None,
) -> dict[str, Any]:
    """Torch-side validation: mixture s (S, N_a), mu, logvar, and weighted D_j, R over the fold.

    ``speed``: the precision and layout (default: :func:`resolve_speed` of ``config``)."""
    device = device or torch.device("cpu")
    if speed is None:
        speed = resolve_speed(config, device)[0]
    model.eval()
    state_input = config.model.encoder == "state_mlp"
    deterministic = config.train.deterministic or config.train.constant_z
    gen = torch.Generator().manual_seed(_seed_for(seed, PURPOSE_VAL))
    s_all, mu_all, lv_all = [], [], []
    d_sum = torch.zeros(3, dtype=torch.float64)
    w_sum = 0.0
    kl_sum = 0.0
    weights = LossWeights(1.0, 1.0, 1.0, 1.0)
    for start in range(0, fold.n_scenes, batch_size):
        idx = np.arange(start, min(start + batch_size, fold.n_scenes))
        b = make_batch(fold, idx, config.model.views, state_input, device, speed.channels_last)
        eps = None
        if not deterministic:
            eps = torch.randn(len(idx), k, config.model.latent_dim, generator=gen).to(device)
        with _autocast(speed, device):
            out, mu, logvar = model(b.obs, b.actions, eps, None, b.gripper)
        out = out.float()
        s_all.append(torch.sigmoid(out[..., 0]).mean(dim=1).cpu())
        mu_all.append(mu.float().cpu())
        lv_all.append(logvar.float().cpu())
        w, n_scenes = scene_weights(b.weight, b.executable)
        tot = float(n_scenes)
        if tot > 0:
            terms = outcome_loss(out, b.success, b.margin, b.slip, w / tot, None, None, weights, "marg")
            d_sum += torch.stack([terms.d[n] for n in OUTCOMES]).double().cpu() * tot
            w_sum += tot
        if not deterministic:
            kl = 0.5 * (torch.exp(logvar.float()) + mu.float() ** 2 - 1.0 - logvar.float()).sum(-1)
            kl_sum += float(kl.sum())
    model.train()
    d = (d_sum / w_sum).tolist() if w_sum > 0 else [float("nan")] * 3
    return {
        "s": torch.cat(s_all).numpy(),
        "mu": torch.cat(mu_all).numpy(),
        "logvar": torch.cat(lv_all).numpy(),
        "D": dict(zip(OUTCOMES, d, strict=True)),
        "R": kl_sum / fold.n_scenes,
    }


def pair_weight_fold(fold: Fold, config: FitConfig) -> Fold:
    """The fold whose ``weight`` the objective uses: d rho / d nu as stored
    (``importance_weights = "rho"``), or ones (``"none"``, the nu-risk)."""
    if config.train.importance_weights == "none":
        return replace(fold, weight=np.ones_like(fold.weight))
    return fold


def validation_metrics(
    model: OutcomeModel, fold: Fold, config: FitConfig, device: torch.device, speed: Speed | None = None
) -> dict[str, Any]:
    fold = pair_weight_fold(fold, config)
    p = predict(
        model, fold, config, config.train.samples, config.train.val_samples_seed, device=device, speed=speed
    )
    s = p["s"]
    within, n_within = within_scene_auc(s, fold.success, fold.executable)
    return {
        "val_D_succ": p["D"]["succ"],
        "val_D_margin": p["D"]["margin"],
        "val_D_slip": p["D"]["slip"],
        "val_R_nats": p["R"],
        "val_pooled_auc": pooled_auc(s, fold.success, fold.executable),
        "val_within_auc": within,
        "val_within_scenes": n_within,
        "val_action_response": action_response(s, fold.executable),
        "val_mu_abs": float(np.abs(p["mu"]).mean()),
        "val_sigma": float(np.exp(0.5 * p["logvar"]).mean()),
    }


def _filter_objects(fold: Fold, exclude: tuple[int, ...]) -> Fold:
    if not exclude:
        return fold
    keep = np.flatnonzero(~np.isin(fold.object_id, np.asarray(exclude)))
    return fold.select(keep)


def _dist_info() -> tuple[int, int]:
    world = int(os.environ.get("WORLD_SIZE", "1"))
    rank = int(os.environ.get("RANK", "0"))
    return world, rank


def _atomic_save(obj: object, path: Path) -> None:
    tmp = path.with_suffix(path.suffix + ".tmp")
    torch.save(obj, tmp)
    os.replace(tmp, path)


def _json_default(o: object) -> object:
    if isinstance(o, (np.floating, np.integer)):
        return o.item()
    return str(o)


@dataclass
class FitResult:
    run: Path
    history: list[dict[str, Any]]
    model: OutcomeModel


@dataclass
class _StepInput:
    """One training step's inputs, assembled (possibly on the prefetch thread) before the step."""

    step: int
    batch: Batch
    mask: torch.Tensor | None
    eps: torch.Tensor | None
    n_exec: int  # scenes of the global batch with an executable pair of positive weight
    n_all: int  # scenes of the global batch


def _prefetched(make: Callable[[int], _StepInput], n: int, enabled: bool) -> Iterator[_StepInput]:
    """``make(0), ..., make(n - 1)`` in order; with ``enabled`` step i + 1 is assembled on one worker
    thread while the caller runs step i (the items do not depend on the timing, only on i)."""
    if not enabled:
        for i in range(n):
            yield make(i)
        return
    with ThreadPoolExecutor(max_workers=1, thread_name_prefix="obtrain-prefetch") as pool:
        fut: Future[_StepInput] = pool.submit(make, 0)
        for i in range(n):
            item = fut.result()
            if i + 1 < n:
                fut = pool.submit(make, i + 1)
            yield item


def _match_state_layout(optim: torch.optim.Optimizer) -> None:
    """Gives every optimizer state tensor its parameter's memory format (a checkpoint written with
    another ``channels_last`` setting resumes with the same values in this run's layout)."""
    for group in optim.param_groups:
        for param in group["params"]:
            state = optim.state.get(param, {})
            for key, value in list(state.items()):
                if isinstance(value, torch.Tensor) and value.shape == param.shape:
                    state[key] = torch.empty_like(param, dtype=value.dtype).copy_(value)


def _diverged(epoch: int, step: int, parts: list[float], ckpt_path: Path) -> TrainingDiverged:
    good = "none yet" if not ckpt_path.is_file() else f"{ckpt_path} (epoch {epoch - 1})"
    names = ("loss", "D_succ", "D_margin", "D_slip", "R")
    vals = ", ".join(f"{n}={float(v):.4g}" for n, v in zip(names, parts, strict=True))
    return TrainingDiverged(
        f"non-finite loss at epoch {epoch}, step {step + 1} ({vals}); training stopped, "
        f"last good checkpoint kept: {good}. Lower train.lr or check the data."
    )


def fit(
    data: Path,
    config: FitConfig,
    out: Path,
    resume: bool = False,
    threads: int | None = None,
    init_weights: Path | None = None,
    progress: bool = True,
    dataset: Dataset | None = None,
) -> FitResult:
    """Trains encoder and head by Algorithm 1; see the module docstring."""
    if threads is not None:
        torch.set_num_threads(threads)
    world, rank = _dist_info()
    if world > 1 and not dist.is_initialized():
        dist.init_process_group("nccl" if torch.cuda.is_available() else "gloo")
    device = torch.device(
        f"cuda:{int(os.environ.get('LOCAL_RANK', '0'))}" if torch.cuda.is_available() else "cpu"
    )
    tc = config.train
    if init_weights is None and tc.init_weights:
        init_weights = Path(tc.init_weights)
    ds = dataset if dataset is not None else load_dataset(data, ("train", "val"))
    train = _filter_grippers(_filter_objects(ds.folds["train"], tc.exclude_objects), tc.grippers, data)
    train = pair_weight_fold(train, config)
    val = _filter_grippers(_filter_objects(ds.folds["val"], tc.exclude_objects), tc.grippers, data)
    if tc.max_train_scenes:
        train = train.select(np.arange(min(tc.max_train_scenes, train.n_scenes)))
    if train.n_scenes == 0 or val.n_scenes == 0:
        raise ValueError(
            f"{data}: no training or validation scene left after exclude_objects={tc.exclude_objects}, "
            f"grippers={list(tc.grippers)}"
        )
    family = gripper_family(config, ds.manifest, train, data)
    state_input = config.model.encoder == "state_mlp"
    if not state_input and config.model.encoder in ("resnet18", "small_cnn") and not train.is_image:
        raise ValueError(f"{data}: encoder {config.model.encoder!r} needs image folds (rgb/depth)")
    if config.model.encoder == "mlp" and train.is_image:
        raise ValueError(f"{data}: encoder 'mlp' needs vector observations ('obs')")
    view_shape = (int(train.state.shape[1]),) if state_input else train.view_shape()
    speed, speed_record = resolve_speed(config, device, view_shape=view_shape)

    out.mkdir(parents=True, exist_ok=True)
    ckpt_path = out / CHECKPOINT
    model = build_model(config, view_shape, init_weights, family["names"] if family else ())
    model.to(device)
    if speed.channels_last:
        model.to(memory_format=torch.channels_last)
    history: list[dict[str, Any]] = []
    start_epoch = 1
    optim = make_optimizer(model, config, speed)
    if resume:
        if not ckpt_path.is_file():
            raise FileNotFoundError(f"{ckpt_path}: nothing to resume")
        ckpt = torch.load(ckpt_path, map_location=device, weights_only=False)
        model.encoder.load_state_dict(ckpt["encoder_state"])
        model.head.load_state_dict(ckpt["head_state"])
        optim.load_state_dict(ckpt["optimizer"])
        for group in optim.param_groups:  # a resumed run may lower lr or extend epochs
            group["lr"] = tc.lr
            group["weight_decay"] = tc.weight_decay
            group["foreach"], group["fused"] = optim.defaults["foreach"], optim.defaults["fused"]
        _match_state_layout(optim)
        start_epoch = int(ckpt["epoch"]) + 1
        history = list(ckpt["history"])
    else:
        mean, std = input_normalisation(train, state_input)
        model.encoder.set_input_normalisation(mean, std)
        a = train.actions[train.executable]  # features of the executable pairs (all, if fewer than 2)
        model.head.fit_action_normalisation(torch.from_numpy(a if a.shape[0] >= 2 else train.actions))
        if family is not None:
            assert train.gripper is not None
            g = torch.from_numpy(train.gripper).double()
            lo, hi = torch.tensor(family["min"]), torch.tensor(family["max"])
            std = g.std(dim=0, correction=0).float().clamp(min=1e-3 * float((hi - lo).abs().max()) + 1e-12)
            model.head.set_gripper_family(g.mean(dim=0).float(), std, lo, hi)
        model.to(device)

    run_info = {
        "config": config.to_dict(),
        "config_hash": config.hash(),
        "seed": tc.seed,
        "git_commit": git_commit(),
        "dataset": str(data),
        "dataset_manifest_hash": ds.manifest_hash,
        "world_size": world,
        "threads": torch.get_num_threads(),
        "torch": torch.__version__,
        "python": platform.python_version(),
        "speed": speed_record,
        "n_train_scenes": train.n_scenes,
        "n_val_scenes": val.n_scenes,
        "view_shape": list(view_shape),
        "resumed_at_epoch": start_epoch if resume else None,
        "n_parameters": {
            "encoder": sum(p.numel() for p in model.encoder.parameters()),
            "head": model.head.n_parameters(),
        },
    }
    if rank == 0:
        name = RUN_CONFIG if not resume else f"config.resume-{start_epoch}.json"
        (out / name).write_text(dumps(run_info, indent=2, default=_json_default) + "\n")

    net: nn.Module = model
    if world > 1:
        net = nn.parallel.DistributedDataParallel(model)
    weights_base = LossWeights(tc.beta_succ, tc.beta_margin, tc.beta_slip, 1.0)
    d = config.model.latent_dim
    n_batches = max(1, math.ceil(train.n_scenes / tc.batch_size))
    # Scenes with an executable pair of positive weight (scene_weights' count), from the host arrays:
    # the per-step totals need no device sync and no all-reduce (every rank holds the whole fold).
    has_exec: npt.NDArray[np.bool_] = np.any((train.weight > 0) & train.executable, axis=1)
    per_epoch = speed.host_sync == "epoch"
    clip_foreach = True if speed.optimizer_impl != "loop" else None  # None: torch's default (the old path)

    bar = None
    if progress and rank == 0:
        from tqdm import tqdm

        bar = tqdm(total=(tc.epochs - start_epoch + 1) * n_batches, desc="fit", unit="batch", file=sys.stderr)
    try:
        for epoch in range(start_epoch, tc.epochs + 1):
            t0 = time.perf_counter()
            w_r = rate_weight(epoch, tc.rate_anneal_epochs)
            warm = is_warmup(epoch, tc.warmup_epochs)
            point = tc.deterministic or tc.constant_z
            lw = LossWeights(weights_base.beta_succ, weights_base.beta_margin, weights_base.beta_slip, w_r)
            perm_gen = torch.Generator().manual_seed(_seed_for(tc.seed, PURPOSE_SHUFFLE, epoch))
            perm = torch.randperm(train.n_scenes, generator=perm_gen).numpy()
            sums = {"loss": 0.0, "D_succ": 0.0, "D_margin": 0.0, "D_slip": 0.0, "R": 0.0}
            n_steps = 0

            def assemble(
                step: int,
                epoch: int = epoch,
                perm: npt.NDArray[np.int64] = perm,
                sample: bool = not (point or warm),
            ) -> _StepInput:
                gidx = perm[step * tc.batch_size : (step + 1) * tc.batch_size]
                bounds = np.linspace(0, len(gidx), world + 1).astype(int)
                idx = gidx[bounds[rank] : bounds[rank + 1]]
                b = make_batch(train, idx, config.model.views, state_input, device, speed.channels_last)
                mask = None
                if tc.view_subsets == "random" and not state_input:
                    mask = random_view_mask(tc.seed, epoch, idx, int(b.obs.shape[1])).to(device)
                eps = None
                if sample:
                    eps_gen = torch.Generator().manual_seed(_seed_for(tc.seed, PURPOSE_EPS, epoch, step))
                    eps_all = torch.randn(len(gidx), tc.samples, d, generator=eps_gen)
                    eps = eps_all[bounds[rank] : bounds[rank + 1]].to(device)
                return _StepInput(step, b, mask, eps, int(has_exec[gidx].sum()), len(gidx))

            # host_sync = "epoch": each step's (loss, D_*, R) stays on the device in this table,
            # read (and all-reduced) once after the epoch; a non-finite row stops the run there,
            # before the checkpoint is written.
            table = torch.zeros(n_batches if per_epoch else 0, 5, dtype=torch.float64, device=device)
            rows: list[int] = []
            for item in _prefetched(assemble, n_batches, speed.prefetch):
                step, b = item.step, item.batch
                w_local, n_local = scene_weights(b.weight, b.executable)
                if per_epoch:
                    n_exec, n_all = item.n_exec, item.n_all
                    if n_exec == 0:
                        continue
                    w = w_local / float(n_exec)
                else:  # the old path: counts from the device, all-reduced per step
                    totals = torch.tensor(
                        [float(n_local), float(len(b.actions))], dtype=torch.float64, device=device
                    )
                    if world > 1:
                        dist.all_reduce(totals)
                    if not totals[0] > 0:
                        continue
                    w = w_local / totals[0].float()
                    n_all = int(totals[1])
                with _autocast(speed, device):
                    out_t, mu, logvar = net(b.obs, b.actions, item.eps, item.mask, b.gripper)
                terms = outcome_loss(
                    out_t,
                    b.success,
                    b.margin,
                    b.slip,
                    w,
                    None if point else mu,
                    None if point else logvar,
                    lw,
                    tc.estimator,
                    batch_total=n_all,
                    world_size=world,
                )
                parts = torch.stack(
                    [terms.total.detach(), *(terms.d[n].detach() for n in OUTCOMES), terms.rate.detach()]
                ).double()
                parts = parts / world
                if per_epoch:
                    table[step] = parts
                    rows.append(step)
                else:
                    if world > 1:
                        dist.all_reduce(parts)
                    if not bool(torch.isfinite(parts).all()):
                        raise _diverged(epoch, step, parts.tolist(), ckpt_path)
                optim.zero_grad(set_to_none=True)
                terms.total.backward()  # type: ignore[no-untyped-call]
                torch.nn.utils.clip_grad_norm_(model.parameters(), tc.grad_clip, foreach=clip_foreach)
                optim.step()
                if not per_epoch:
                    for key, v in zip(sums, parts.tolist(), strict=True):
                        sums[key] += v
                n_steps += 1
                if bar is not None:
                    bar.update(1)
                    if not per_epoch:
                        bar.set_postfix(epoch=epoch, loss=f"{float(parts[0]):.3f}")
            if per_epoch:
                if world > 1:
                    dist.all_reduce(table)
                values = table.tolist()  # the epoch's one host sync
                for step in rows:
                    if not all(math.isfinite(v) for v in values[step]):
                        raise _diverged(epoch, step, values[step], ckpt_path)
                    for key, v in zip(sums, values[step], strict=True):
                        sums[key] += v
                if bar is not None:
                    bar.set_postfix(epoch=epoch, loss=f"{sums['loss'] / max(n_steps, 1):.3f}")
            train_time = time.perf_counter() - t0
            if rank == 0:
                record: dict[str, Any] = {
                    "epoch": epoch,
                    "rate_weight": w_r,
                    "warmup": warm,
                    "steps": n_steps,
                    **{f"train_{k}": v / max(n_steps, 1) for k, v in sums.items()},
                    "train_seconds": train_time,
                    "samples_per_second": train.n_scenes / train_time if train_time > 0 else None,
                    "autocast": speed.autocast,
                }
                record.update(validation_metrics(model, val, config, device, speed))
                history.append(record)
                append_metrics(out, record)
                _atomic_save(
                    {
                        "epoch": epoch,
                        "fit_config": config.to_dict(),
                        "config_hash": config.hash(),
                        "view_shape": list(view_shape),
                        "encoder_state": {k: v.contiguous() for k, v in model.encoder.state_dict().items()},
                        "head_state": model.head.state_dict(),
                        "head_config": model.head.config.to_dict(),
                        "optimizer": optim.state_dict(),
                        "history": history,
                        "dataset_manifest_hash": ds.manifest_hash,
                    },
                    ckpt_path,
                )
            if world > 1:
                dist.barrier()
    finally:
        if bar is not None:
            bar.close()
    return FitResult(run=out, history=history, model=model)


def read_checkpoint(run: Path, required: tuple[str, ...] = CHECKPOINT_KEYS) -> dict[str, Any]:
    """The checkpoint dict of a run folder (or a checkpoint file), the ``required`` keys checked
    (:data:`obdata.runs.CHECKPOINT_KEYS`); the one reader of what :func:`fit` writes."""
    path = checkpoint_path(Path(run))
    if not path.is_file():
        raise FileNotFoundError(f"{path}: no checkpoint")
    ckpt = torch.load(path, map_location="cpu", weights_only=False)
    if not isinstance(ckpt, dict):
        raise ValueError(f"{path}: not a checkpoint (a dict of {', '.join(required)})")
    for key in required:
        if key not in ckpt:
            raise ValueError(f"{path}: checkpoint lacks {key!r}")
    return ckpt


def load_run(run: Path) -> tuple[OutcomeModel, FitConfig, dict[str, Any]]:
    """Model, config and checkpoint dict of a run folder (or a checkpoint file)."""
    from obtrain.config import fit_config_from_dict

    path = checkpoint_path(run)
    ckpt = read_checkpoint(path, ("fit_config", "head_config", "view_shape", "encoder_state", "head_state"))
    config = fit_config_from_dict(ckpt["fit_config"], str(path))
    head_cfg = HeadConfig.from_dict(ckpt["head_config"])
    encoder = build_encoder(config.model, tuple(ckpt["view_shape"]))
    encoder.load_state_dict(ckpt["encoder_state"])
    head = OutcomeHead(head_cfg)
    head.load_state_dict(ckpt["head_state"])
    model = OutcomeModel(encoder, head, constant_z=config.train.constant_z)
    model.eval()
    return model, config, ckpt
