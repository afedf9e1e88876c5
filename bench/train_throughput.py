"""Training throughput of Algorithm 1, old and new paths side by side: prints JSON lines.

For the small CNN and the ResNet-18 RGB-D encoder at the paper's shapes (8 views of
96x96 RGB-D per scene, N_a = 8, K = 8, d = 64, the 256-wide head), runs the real
training loop (``obtrain.fit.fit``: batch assembly from a uint8/f16 fold, forward, fp32
loss, backward, clipping, AdamW, the per-step or per-epoch host syncs) on an in-memory
random corpus (seed 0) of ``--batch x --steps`` scenes, and reports scenes/s of the
epochs' training time (``train_seconds``: the validation pass and the checkpoint are not
timed). Each measurement is one ``fit`` of 1 + ``--epochs`` epochs whose first epoch is
not timed (one-time kernel creation); the paths of an encoder run in turn, ``--rounds``
times, and the median epoch time of each path is reported, so load drift on a shared
machine hits every path alike.

Paths (``[train]`` keys, docs/training.md "The CPU fast path"):

- ``old-fp32``: today's code before the fast path: ``autocast = "none"``,
  ``channels_last = false``, ``optimizer_impl = "loop"``, ``host_sync = "step"``,
  ``prefetch = false`` (``obtrain.fit.OLD_PATH``);
- ``old-bf16``: the same with ``autocast = "bf16"`` (what configs/train/paper.toml ran);
- ``new``: the defaults (``autocast = "auto"``: bf16 on a CPU with native bf16, else fp32;
  channels-last, fused AdamW, one host sync per epoch, prefetch).

Output: one line per (encoder, path) with its scenes/s, and a summary line with the
detected ISA (``obtrain.fit.cpu_isa``), the load average before and after, the threads,
``new / best old`` per encoder (``speedup_vs_best_old``, the larger of old-fp32 and
old-bf16 as the reference) and ``new / old-fp32``, the forward+backward GFLOP per scene
(``torch.utils.flop_counter``, fp32) and the estimated hours of the paper config (60
epochs x 8000 scenes) at each rate.

    python bench/train_throughput.py [--threads N] [--batch 8] [--steps 3] [--epochs 1]
                                     [--rounds 2] [--views 8] [--image 96]
                                     [--encoders small_cnn,resnet18] [--paths old-fp32,old-bf16,new]
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import tempfile
import time
from pathlib import Path
from typing import Any

import numpy as np
import torch
from torch.utils.flop_counter import FlopCounterMode

from obtrain.config import FitConfig, ModelConfig, TrainConfig
from obtrain.data import Dataset, Fold
from obtrain.fit import OLD_PATH, build_model, cpu_isa, fit, resolve_speed
from obtrain.loss import LossWeights, outcome_loss, pair_weights

PAPER_SCENES = 60 * 8000  # epochs x training scenes of configs/train/paper.toml
N_CAND = 8
SAMPLES = 8
LATENT = 64
PATHS: dict[str, dict[str, object]] = {
    "old-fp32": {**OLD_PATH, "autocast": "none"},
    "old-bf16": {**OLD_PATH, "autocast": "bf16"},
    "new": {},
}


def random_fold(name: str, scenes: int, views: int, image: int, seed: int) -> Fold:
    """A corpus-shaped fold of random views and labels (every pair executable, weight 1)."""
    rng = np.random.default_rng(seed)
    return Fold(
        name=name,
        images=rng.integers(0, 256, (scenes, views, image, image, 3), dtype=np.uint8),
        depth=rng.uniform(0.3, 1.5, (scenes, views, image, image)).astype(np.float16),
        obs=None,
        state=rng.standard_normal((scenes, 14)).astype(np.float32),
        object_id=np.zeros(scenes, dtype=np.int16),
        actions=rng.standard_normal((scenes, N_CAND, 7)).astype(np.float32),
        success=(rng.random((scenes, N_CAND)) < 0.5).astype(np.uint8),
        slip=(rng.random((scenes, N_CAND)) * 0.01).astype(np.float32),
        margin=rng.standard_normal((scenes, N_CAND)).astype(np.float32),
        executable=np.ones((scenes, N_CAND), dtype=np.bool_),
        weight=np.ones((scenes, N_CAND), dtype=np.float32),
    )


def bench_config(encoder: str, batch: int, epochs: int, path: dict[str, object]) -> FitConfig:
    """The paper's model and objective, no warmup (every timed step samples K latents)."""
    train: dict[str, Any] = {
        "epochs": epochs,
        "batch_size": batch,
        "samples": SAMPLES,
        "warmup_epochs": 0,
        "rate_anneal_epochs": 1,
        **path,
    }
    return FitConfig(model=ModelConfig(encoder=encoder, latent_dim=LATENT), train=TrainConfig(**train))


def epoch_seconds(ds: Dataset, config: FitConfig, threads: int | None) -> list[float]:
    """``train_seconds`` of the epochs after the first of one ``fit``."""
    with tempfile.TemporaryDirectory(prefix="ob-bench-") as tmp:
        result = fit(Path(tmp), config, Path(tmp) / "run", threads=threads, progress=False, dataset=ds)
    return [float(r["train_seconds"]) for r in result.history[1:]]


def flops_per_scene(encoder: str, batch: int, views: int, image: int) -> float:
    """Forward + backward FLOPs of one fp32 step per scene (the optimizer's elementwise work not counted)."""
    config = bench_config(encoder, batch, 1, {})
    model = build_model(config, (4, image, image), None)
    gen = torch.Generator().manual_seed(0)
    obs = torch.rand(batch, views, 4, image, image, generator=gen)
    act = torch.randn(batch, N_CAND, 7, generator=gen)
    eps = torch.randn(batch, SAMPLES, LATENT, generator=gen)
    ones = torch.ones(batch, N_CAND)
    w = pair_weights(ones, ones > 0)
    counter = FlopCounterMode(display=False)
    with counter:
        out, mu, logvar = model(obs, act, eps)
        loss = outcome_loss(out, ones > 0.5, ones, ones * 0.01, w, mu, logvar, LossWeights())
        loss.total.backward()  # type: ignore[no-untyped-call]
    return float(counter.get_total_flops()) / batch


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--threads", type=int, default=None, help="torch threads (default: torch's)")
    p.add_argument("--batch", type=int, default=8, help="scenes per step")
    p.add_argument("--steps", type=int, default=3, help="steps per epoch (the corpus: batch x steps scenes)")
    p.add_argument("--epochs", type=int, default=1, help="timed epochs per fit (after one untimed epoch)")
    p.add_argument("--rounds", type=int, default=2, help="fits per (encoder, path), the paths in turn")
    p.add_argument("--views", type=int, default=8, help="views per scene (paper: 8)")
    p.add_argument("--image", type=int, default=96, help="view height = width (paper: 96)")
    p.add_argument("--encoders", default="small_cnn,resnet18", help="comma-separated encoders")
    p.add_argument("--paths", default=",".join(PATHS), help=f"comma-separated paths of {tuple(PATHS)}")
    args = p.parse_args()
    if min(args.batch, args.views, args.image, args.steps, args.epochs, args.rounds) < 1:
        p.error("batch, steps, epochs, rounds, views and image must be >= 1")
    encoders = [e for e in args.encoders.split(",") if e]
    paths = [x for x in args.paths.split(",") if x]
    if not set(encoders) <= {"small_cnn", "resnet18"} or not set(paths) <= set(PATHS) or not paths:
        p.error(f"encoders from small_cnn,resnet18 and paths from {','.join(PATHS)}")
    if args.threads:
        torch.set_num_threads(args.threads)
    device = torch.device("cuda" if torch.cuda.is_available() else "cpu")
    isa = cpu_isa() if device.type == "cpu" else {"gpu": torch.cuda.get_device_name(0)}
    load_before = [round(x, 2) for x in os.getloadavg()]
    scenes = args.batch * args.steps
    ds = Dataset(
        root=Path("<in-memory>"),
        manifest={},
        manifest_hash="bench",
        folds={
            "train": random_fold("train", scenes, args.views, args.image, 0),
            "val": random_fold("val", args.batch, args.views, args.image, 1),
        },
    )
    shape = {
        "threads": torch.get_num_threads(),
        "batch": args.batch,
        "steps": args.steps,
        "views": args.views,
        "image_hw": [args.image, args.image],
        "candidates": N_CAND,
        "samples_K": SAMPLES,
        "latent_dim": LATENT,
    }
    t_start = time.perf_counter()
    rates: dict[str, dict[str, float]] = {}
    summary: dict[str, Any] = {"bench": "train_throughput", "summary": True, "isa": isa, **shape}
    for enc in encoders:
        summary[f"{enc}_gflop_per_scene"] = round(flops_per_scene(enc, 2, args.views, args.image) / 1e9, 3)
        times: dict[str, list[float]] = {name: [] for name in paths}
        for _ in range(args.rounds):
            for name in paths:
                config = bench_config(enc, args.batch, 1 + args.epochs, PATHS[name])
                times[name] += epoch_seconds(ds, config, args.threads)
        rates[enc] = {}
        for name in paths:
            config = bench_config(enc, args.batch, 1, PATHS[name])
            speed = resolve_speed(config, device, isa if device.type == "cpu" else None)[1]
            med = statistics.median(times[name])
            rate = scenes / med
            rates[enc][name] = rate
            line = {
                "bench": "train_throughput",
                "encoder": enc,
                "path": name,
                "scenes_per_s": round(rate, 3),
                "epoch_seconds": [round(t, 3) for t in times[name]],
                "paper_config_hours": round(PAPER_SCENES / rate / 3600, 1),
                "ran": {k: v for k, v in speed.items() if k not in ("isa",)},
                **shape,
            }
            print(json.dumps(line), flush=True)
        for name in paths:
            summary[f"{enc}_{name}_scenes_per_s"] = round(rates[enc][name], 3)
            summary[f"{enc}_{name}_paper_config_hours"] = round(PAPER_SCENES / rates[enc][name] / 3600, 1)
        olds = [rates[enc][n] for n in paths if n.startswith("old")]
        if "new" in rates[enc] and olds:
            summary[f"{enc}_speedup_vs_best_old"] = round(rates[enc]["new"] / max(olds), 2)
            if "old-fp32" in rates[enc]:
                summary[f"{enc}_speedup_vs_old_fp32"] = round(rates[enc]["new"] / rates[enc]["old-fp32"], 2)
    summary["paper_config_scenes"] = PAPER_SCENES
    summary["load_average_before"] = load_before
    summary["load_average_after"] = [round(x, 2) for x in os.getloadavg()]
    summary["wall_s"] = round(time.perf_counter() - t_start, 1)
    print(json.dumps(summary), flush=True)


if __name__ == "__main__":
    main()
