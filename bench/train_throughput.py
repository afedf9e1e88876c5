"""Training throughput of Algorithm 1 on this machine: prints one JSON line.

For the ResNet-18 RGB-D encoder and the small CNN (paper shapes: 96x96 views,
8 views per scene, N_a = 8, K = 8, d = 64, the 256-wide head), times full
training steps (forward, fp32 loss, backward, AdamW) on random data and
reports scenes/s. CPU: fp32 and bf16 autocast; a GPU, when present, bf16.
The estimated time of the paper config (60 epochs x 8000 scenes) follows.

    python bench/train_throughput.py [--threads N] [--batch 32] [--steps 3] [--views 8]
"""

from __future__ import annotations

import argparse
import json
import platform
import time

import torch

from obtrain.config import ModelConfig
from obtrain.encoder import build_encoder
from obtrain.fit import OutcomeModel
from obtrain.head import OutcomeHead
from obtrain.loss import LossWeights, outcome_loss, pair_weights


def steps_per_second(
    encoder: str, batch: int, views: int, steps: int, autocast: bool, device: torch.device
) -> float:
    torch.manual_seed(0)
    mc = ModelConfig(encoder=encoder, latent_dim=64)
    model = OutcomeModel(build_encoder(mc, (4, 96, 96)), OutcomeHead(mc.head_config())).to(device)
    opt = torch.optim.AdamW(model.parameters(), lr=5e-4, weight_decay=1e-4)
    obs = torch.rand(batch, views, 4, 96, 96, device=device)
    act = torch.randn(batch, 8, 7, device=device)
    succ = torch.rand(batch, 8, device=device) < 0.6
    margin = torch.randn(batch, 8, device=device)
    slip = torch.rand(batch, 8, device=device) * 0.01
    w = pair_weights(
        torch.ones(batch, 8, device=device), torch.ones(batch, 8, dtype=torch.bool, device=device)
    )

    def step() -> None:
        eps = torch.randn(batch, 8, 64, device=device)
        with torch.autocast(device_type=device.type, dtype=torch.bfloat16, enabled=autocast):
            out, mu, logvar = model(obs, act, eps)
        loss = outcome_loss(out, succ, margin, slip, w, mu, logvar, LossWeights())
        opt.zero_grad()
        loss.total.backward()  # type: ignore[no-untyped-call]
        torch.nn.utils.clip_grad_norm_(model.parameters(), 1.0)
        opt.step()

    step()  # warm-up
    if device.type == "cuda":
        torch.cuda.synchronize()
    t0 = time.perf_counter()
    for _ in range(steps):
        step()
    if device.type == "cuda":
        torch.cuda.synchronize()
    return steps * batch / (time.perf_counter() - t0)


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__)
    p.add_argument("--threads", type=int, default=None)
    p.add_argument("--batch", type=int, default=32)
    p.add_argument("--steps", type=int, default=3)
    p.add_argument("--views", type=int, default=8)
    args = p.parse_args()
    if args.threads:
        torch.set_num_threads(args.threads)
    device = torch.device("cuda" if torch.cuda.is_available() else "cpu")
    result: dict[str, object] = {
        "bench": "train_throughput",
        "device": torch.cuda.get_device_name(0) if device.type == "cuda" else platform.processor() or "cpu",
        "threads": torch.get_num_threads(),
        "batch": args.batch,
        "views": args.views,
        "unit": "scenes/s (training steps, N_a=8, K=8, d=64)",
    }
    modes = [("bf16", True)] if device.type == "cuda" else [("fp32", False), ("bf16", True)]
    scenes_paper = 60 * 8000
    for enc in ("resnet18", "small_cnn"):
        for name, ac in modes:
            rate = steps_per_second(enc, args.batch, args.views, args.steps, ac, device)
            result[f"{enc}_{name}_scenes_per_s"] = round(rate, 2)
            result[f"{enc}_{name}_paper_config_hours"] = round(scenes_paper / rate / 3600, 2)
    print(json.dumps(result))


if __name__ == "__main__":
    main()
