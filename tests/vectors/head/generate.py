"""Writes the golden vectors of the outcome head (tests/vectors/head/).

Regenerate with ``.venv/bin/python tests/vectors/head/generate.py [CASE ...]``
from the repository root (no case: all). For each case it exports a seeded
fresh head as a bundle folder ``<case>/`` (head.safetensors, head.json,
manifest.json) and writes ``<case>/io.safetensors`` with PyTorch's outputs on
fixed inputs:

- ``z`` (K, d) latent samples and ``actions`` (N_a, 7) candidates (for the
  ``rot6d`` case: top-down grasps at the axis-angle branch cut, see
  :func:`near_cut_actions`),
- ``outputs`` (K, N_a, 6), the head on the cross product,
- ``s``, ``v`` (N_a,), the mixture success mean and variance (divisor K),
- ``gripper`` (G,), the gripper descriptor, for the case of a head conditioned
  on it (``d32-gripper``; the head's ``head.json`` has a ``gripper`` block).

The Rust crate (``crates/outcome-head/tests/golden.rs``) and the bindings
(``tests/test_head_golden.py``) must reproduce them within 1e-5 absolute.

The four ``axis_angle`` cases were written before ``head.json`` had an
``action_features`` field: their committed head.json lacks it, which the
loaders read as ``axis_angle`` (the test of old bundles). Regenerating them
would add ``"action_features": "axis_angle"``, write the same head tensors and
z/actions, and outputs that may differ in the last bit with the machine's
BLAS; to add a case, regenerate only that one (``generate.py d32-rot6d``).
"""

from __future__ import annotations

import math
import os
import sys
from pathlib import Path

import torch
from safetensors.torch import save_file

from obdata.dataset import GRIPPER_DESCRIPTOR
from obtrain.config import HeadConfig, config_hash
from obtrain.distributions import success_moments
from obtrain.export import export_head, fresh_head, write_manifest

HERE = Path(__file__).resolve().parent
GRIPPER_NAMES = GRIPPER_DESCRIPTOR  # the descriptor of the dataset and the head (obdata.dataset)

#: name -> (config, seed); at least three random heads, d in {16, 32, 64}, one non-default layer list.
CASES: dict[str, tuple[HeadConfig, int]] = {
    "d16-default": (HeadConfig(latent_dim=16), 11),
    "d32-default": (HeadConfig(latent_dim=32), 12),
    "d64-default": (HeadConfig(latent_dim=64), 13),
    "d32-layers": (HeadConfig(latent_dim=32, action_layers=(128, 64), trunk_layers=(96, 48, 32)), 14),
    "d32-rot6d": (HeadConfig(latent_dim=32, action_features="rot6d"), 15),
    "d32-gripper": (HeadConfig(latent_dim=32, action_features="rot6d", gripper_names=GRIPPER_NAMES), 16),
}
K, N_A = 5, 6


def top_down_axis_angle(yaw: float, pitch: float) -> list[float]:
    """Axis-angle (principal branch, angle in [0, pi]) of Rz(yaw) Ry(pitch) Rx(pi), in float64.

    Rx(pi) maps the gripper's z onto the world's -z (a top-down grasp). The
    quaternion's scalar part is sin(pitch/2) sin(yaw/2): its sign, and with it
    the axis of the principal representative, flips as the pitch crosses 0.
    """
    cy, sy = math.cos(yaw / 2), math.sin(yaw / 2)
    cp, sp = math.cos(pitch / 2), math.sin(pitch / 2)
    # qz(yaw) * qy(pitch) * qx(pi), with qx(pi) = (0, 1, 0, 0).
    w, x, y, z = sy * sp, cy * cp, sy * cp, -cy * sp
    if w < 0:
        w, x, y, z = -w, -x, -y, -z
    n = math.sqrt(x * x + y * y + z * z)
    theta = 2.0 * math.atan2(n, w)
    return [theta * x / n, theta * y / n, theta * z / n]


def near_cut_actions(model: torch.nn.Module, gen: torch.Generator) -> torch.Tensor:
    """14 actions for the rot6d case: top-down grasps with yaw in [-pi/2, pi/2] and small pitch
    on both sides of the axis-angle branch cut, both representatives +-pi n of exact top-down
    grasps, a generic rotation and a rotation below the series threshold; translation and
    width drawn around the head's normalisation."""
    rotations = [
        top_down_axis_angle(0.7, 1e-6),
        top_down_axis_angle(0.7, -1e-6),
        top_down_axis_angle(-1.2, 0.05),
        top_down_axis_angle(-1.2, -0.05),
        top_down_axis_angle(math.pi / 2, 0.01),
        top_down_axis_angle(-math.pi / 2, -0.01),
    ]
    for yaw in (0.3, -0.9):
        n = [math.pi * math.cos(yaw / 2), math.pi * math.sin(yaw / 2), 0.0]
        rotations += [n, [-v for v in n]]
    rotations += [[0.4, -1.1, 0.6], [2e-4, -3e-4, 1e-4]]
    rotations += [top_down_axis_angle(0.0, 0.2), top_down_axis_angle(1.5, -0.3)]
    r = torch.tensor(rotations, dtype=torch.float64).float()
    mean, std = model.action_mean, model.action_std
    t = mean[:3] + std[:3] * torch.randn(len(rotations), 3, generator=gen)
    w = mean[9:] + std[9:] * torch.randn(len(rotations), 1, generator=gen)
    return torch.cat((t, r, w), dim=1)


def write_case(name: str, config: HeadConfig, seed: int) -> None:
    out = HERE / name
    model = fresh_head(config, seed)
    export_head(model, out, config_hash({"golden": name, "seed": seed}))
    gen = torch.Generator().manual_seed(1000 + seed)
    z = torch.randn(K, config.latent_dim, generator=gen) * 1.5
    if config.action_features == "axis_angle":
        actions = model.action_mean + model.action_std * torch.randn(N_A, 7, generator=gen)
    else:
        actions = near_cut_actions(model, gen)
    tensors: dict[str, torch.Tensor] = {}
    g = None
    if config.gripper_dim:  # a descriptor inside the family, away from its mean
        u = torch.rand(config.gripper_dim, generator=gen)
        g = model.gripper_mean + model.gripper_std * (2.0 * u - 1.0)
        tensors["gripper"] = g.contiguous()
    with torch.no_grad():
        outputs = model.cross(z, actions, g)
        s, v = success_moments(outputs[..., 0], dim=0)
    tensors |= {
        "z": z.contiguous(),
        "actions": actions.contiguous(),
        "outputs": outputs.contiguous(),
        "s": s.contiguous(),
        "v": v.contiguous(),
    }
    save_file(tensors, str(out / "io.safetensors"))
    write_manifest(out)


def main() -> None:
    os.environ.setdefault("PYTHONHASHSEED", "0")
    torch.set_num_threads(1)
    names = sys.argv[1:] or list(CASES)
    unknown = [n for n in names if n not in CASES]
    if unknown:
        raise SystemExit(f"unknown case(s) {unknown}; known: {list(CASES)}")
    for name in names:
        config, seed = CASES[name]
        write_case(name, config, seed)
        print(f"wrote {HERE / name}")


if __name__ == "__main__":
    main()
