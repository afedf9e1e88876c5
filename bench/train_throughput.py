"""Training throughput of Algorithm 1 on this machine: prints one JSON line.

For the ResNet-18 RGB-D encoder and the small CNN at the paper's shapes (8
views of 96x96 RGB-D per scene, N_a = 8, K = 8, d = 64, the 256-wide head),
times full training steps (forward, fp32 loss, backward, clipping, AdamW) on
random data (``torch.manual_seed(0)``) and reports scenes/s. After
``--warmup`` untimed steps, exactly ``--steps`` steps are timed, so the run
length is fixed: the default (batch 4, 8 views, 2 timed steps) takes a few
minutes on 2 CPU cores, most of it ResNet-18 under bf16 autocast. CPU: fp32
and bf16 autocast; a GPU, when present, bf16 (use ``--batch 128 --steps 20``
there). The JSON states batch, views, image size, steps and threads, the
forward+backward FLOPs per scene (``torch.utils.flop_counter`` over one
fp32 step), and the estimated hours of the paper config (60 epochs x 8000
scenes) at each measured rate.

    python bench/train_throughput.py [--threads N] [--batch 4] [--views 8] [--image 96]
                                     [--steps 2] [--warmup 1]
"""

from __future__ import annotations

import argparse
import json
import platform
import time
from collections.abc import Callable

import torch
from torch.utils.flop_counter import FlopCounterMode

from obtrain.config import ModelConfig
from obtrain.encoder import build_encoder
from obtrain.fit import OutcomeModel
from obtrain.head import OutcomeHead
from obtrain.loss import LossWeights, outcome_loss, pair_weights

PAPER_SCENES = 60 * 8000  # epochs x training scenes of configs/train/paper.toml
N_CAND = 8
SAMPLES = 8
LATENT = 64


def make_step(
    encoder: str, batch: int, views: int, image: int, autocast: bool, device: torch.device
) -> Callable[[], None]:
    """One full training step of the paper's model on fixed random data."""
    torch.manual_seed(0)
    mc = ModelConfig(encoder=encoder, latent_dim=LATENT)
    model = OutcomeModel(build_encoder(mc, (4, image, image)), OutcomeHead(mc.head_config())).to(device)
    opt = torch.optim.AdamW(model.parameters(), lr=5e-4, weight_decay=1e-4)
    obs = torch.rand(batch, views, 4, image, image, device=device)
    act = torch.randn(batch, N_CAND, 7, device=device)
    succ = torch.rand(batch, N_CAND, device=device) < 0.6
    margin = torch.randn(batch, N_CAND, device=device)
    slip = torch.rand(batch, N_CAND, device=device) * 0.01
    w = pair_weights(
        torch.ones(batch, N_CAND, device=device),
        torch.ones(batch, N_CAND, dtype=torch.bool, device=device),
    )

    def step() -> None:
        eps = torch.randn(batch, SAMPLES, LATENT, device=device)
        with torch.autocast(device_type=device.type, dtype=torch.bfloat16, enabled=autocast):
            out, mu, logvar = model(obs, act, eps)
        loss = outcome_loss(out, succ, margin, slip, w, mu, logvar, LossWeights())
        opt.zero_grad()
        loss.total.backward()  # type: ignore[no-untyped-call]
        torch.nn.utils.clip_grad_norm_(model.parameters(), 1.0)
        opt.step()

    return step


def timed_rate(step: Callable[[], None], batch: int, steps: int, warmup: int, device: torch.device) -> float:
    """Scenes/s over exactly ``steps`` steps after ``warmup`` untimed ones."""
    for _ in range(warmup):
        step()
    if device.type == "cuda":
        torch.cuda.synchronize()
    t0 = time.perf_counter()
    for _ in range(steps):
        step()
    if device.type == "cuda":
        torch.cuda.synchronize()
    return steps * batch / (time.perf_counter() - t0)


def flops_per_scene(step: Callable[[], None], batch: int) -> float:
    """Forward + backward FLOPs of one step per scene (the optimizer's elementwise work is not counted)."""
    counter = FlopCounterMode(display=False)
    with counter:
        step()
    return float(counter.get_total_flops()) / batch


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--threads", type=int, default=None, help="torch threads (default: torch's)")
    p.add_argument("--batch", type=int, default=4, help="scenes per step")
    p.add_argument("--views", type=int, default=8, help="views per scene (paper: 8)")
    p.add_argument("--image", type=int, default=96, help="view height = width (paper: 96)")
    p.add_argument("--steps", type=int, default=2, help="timed steps")
    p.add_argument("--warmup", type=int, default=1, help="untimed steps before timing")
    args = p.parse_args()
    if min(args.batch, args.views, args.image, args.steps) < 1 or args.warmup < 0:
        p.error("batch, views, image and steps must be >= 1, warmup >= 0")
    if args.threads:
        torch.set_num_threads(args.threads)
    device = torch.device("cuda" if torch.cuda.is_available() else "cpu")
    result: dict[str, object] = {
        "bench": "train_throughput",
        "device": torch.cuda.get_device_name(0) if device.type == "cuda" else platform.processor() or "cpu",
        "threads": torch.get_num_threads(),
        "batch": args.batch,
        "views": args.views,
        "image_hw": [args.image, args.image],
        "candidates": N_CAND,
        "samples_K": SAMPLES,
        "latent_dim": LATENT,
        "warmup_steps": args.warmup,
        "timed_steps": args.steps,
        "unit": "scenes/s (full training steps)",
        "paper_config_scenes": PAPER_SCENES,
    }
    modes = [("bf16", True)] if device.type == "cuda" else [("fp32", False), ("bf16", True)]
    t_start = time.perf_counter()
    for enc in ("resnet18", "small_cnn"):
        fp32_step = make_step(enc, args.batch, args.views, args.image, False, device)
        result[f"{enc}_gflop_per_scene"] = round(flops_per_scene(fp32_step, args.batch) / 1e9, 3)
        for name, ac in modes:
            step = fp32_step if not ac else make_step(enc, args.batch, args.views, args.image, ac, device)
            rate = timed_rate(step, args.batch, args.steps, args.warmup, device)
            result[f"{enc}_{name}_scenes_per_s"] = round(rate, 3)
            result[f"{enc}_{name}_paper_config_hours"] = round(PAPER_SCENES / rate / 3600, 1)
    result["wall_s"] = round(time.perf_counter() - t_start, 1)
    print(json.dumps(result))


if __name__ == "__main__":
    main()
