"""Writes the golden vectors of the outcome head (tests/vectors/head/).

Regenerate with ``.venv/bin/python tests/vectors/head/generate.py`` from the
repository root. For each case it exports a seeded fresh head as a bundle
folder ``<case>/`` (head.safetensors, head.json, manifest.json) and writes
``<case>/io.safetensors`` with PyTorch's outputs on fixed inputs:

- ``z`` (K, d) latent samples and ``actions`` (N_a, 7) candidates,
- ``outputs`` (K, N_a, 6), the head on the cross product,
- ``s``, ``v`` (N_a,), the mixture success mean and variance (divisor K).

The Rust crate (``crates/outcome-head/tests/golden.rs``) and the bindings
(``tests/test_head_golden.py``) must reproduce them within 1e-5 absolute.
"""

from __future__ import annotations

import os
from pathlib import Path

import torch
from safetensors.torch import save_file

from obtrain.config import HeadConfig, config_hash
from obtrain.distributions import success_moments
from obtrain.export import export_head, fresh_head, write_manifest

HERE = Path(__file__).resolve().parent

#: name -> (config, seed); at least three random heads, d in {16, 32, 64}, one non-default layer list.
CASES: dict[str, tuple[HeadConfig, int]] = {
    "d16-default": (HeadConfig(latent_dim=16), 11),
    "d32-default": (HeadConfig(latent_dim=32), 12),
    "d64-default": (HeadConfig(latent_dim=64), 13),
    "d32-layers": (HeadConfig(latent_dim=32, action_layers=(128, 64), trunk_layers=(96, 48, 32)), 14),
}
K, N_A = 5, 6


def write_case(name: str, config: HeadConfig, seed: int) -> None:
    out = HERE / name
    model = fresh_head(config, seed)
    export_head(model, out, config_hash({"golden": name, "seed": seed}))
    gen = torch.Generator().manual_seed(1000 + seed)
    z = torch.randn(K, config.latent_dim, generator=gen) * 1.5
    actions = model.action_mean + model.action_std * torch.randn(N_A, 7, generator=gen)
    with torch.no_grad():
        outputs = model.cross(z, actions)
        s, v = success_moments(outputs[..., 0], dim=0)
    save_file(
        {
            "z": z.contiguous(),
            "actions": actions.contiguous(),
            "outputs": outputs.contiguous(),
            "s": s.contiguous(),
            "v": v.contiguous(),
        },
        str(out / "io.safetensors"),
    )
    write_manifest(out)


def main() -> None:
    os.environ.setdefault("PYTHONHASHSEED", "0")
    torch.set_num_threads(1)
    for name, (config, seed) in CASES.items():
        write_case(name, config, seed)
        print(f"wrote {HERE / name}")


if __name__ == "__main__":
    main()
