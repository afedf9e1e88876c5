"""Bundle export: ``head.safetensors`` + ``head.json`` + ``manifest.json`` (docs/training.md, "Bundle").

The Rust crate ``outcome-head`` refuses a bundle whose hashes, schema version,
tensor names, shapes or dtypes do not match what is written here.
"""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

import numpy as np
import torch
from safetensors.torch import save_file

from obdata import jsonfloat
from obdata.bundle import BUNDLE_CORE, MANIFEST, bundle_hash, write_manifest
from obtrain.config import HEAD_SCHEMA_VERSION, OUTPUT_NAMES, HeadConfig
from obtrain.head import OutcomeHead


def _exact_floats(t: torch.Tensor) -> list[float]:
    # float(np.float32) is the exact double of the f32 value: the Rust loader
    # parses it as f64 and rounds back to the same f32.
    return [float(v) for v in t.detach().cpu().numpy().astype(np.float32)]


GRIPPER_BUFFERS = ("gripper_mean", "gripper_std", "gripper_min", "gripper_max")


def head_spec(model: OutcomeHead, config_hash: str) -> dict[str, Any]:
    c = model.config
    spec: dict[str, Any] = {
        "schema_version": HEAD_SCHEMA_VERSION,
        "latent_dim": c.latent_dim,
        "action_dim": c.action_dim,
        "hidden": c.hidden,
        "action_layers": list(c.action_layers),
        "trunk_layers": list(c.trunk_layers),
        "activation": c.activation,
        "action_features": c.action_features,
        "action_mean": _exact_floats(model.action_mean),
        "action_std": _exact_floats(model.action_std),
        "outputs": list(OUTPUT_NAMES),
        "config_hash": config_hash,
    }
    if c.gripper_dim:
        spec["gripper"] = {
            "names": list(c.gripper_names),
            "min": _exact_floats(model.gripper_min),
            "max": _exact_floats(model.gripper_max),
            "mean": _exact_floats(model.gripper_mean),
            "std": _exact_floats(model.gripper_std),
        }
    return spec


def head_tensors(model: OutcomeHead) -> dict[str, torch.Tensor]:
    """The head's weights by the names the Rust crate expects (buffers excluded)."""
    return {name: p.detach().to(torch.float32).cpu().contiguous() for name, p in model.named_parameters()}


def export_head(
    model: OutcomeHead, out_dir: Path, config_hash: str, dataset_manifest_hash: str | None = None
) -> Path:
    """Writes the head files and refreshes the bundle manifest; returns ``out_dir``."""
    out_dir.mkdir(parents=True, exist_ok=True)
    write_head_files(model, out_dir, config_hash)
    write_manifest(out_dir, dataset_manifest_hash)
    return out_dir


def write_head_files(model: OutcomeHead, out_dir: Path, config_hash: str) -> None:
    """``head.safetensors`` + ``head.json`` of ``model`` into an existing bundle folder."""
    save_file(head_tensors(model), str(out_dir / "head.safetensors"))
    (out_dir / "head.json").write_text(jsonfloat.dumps(head_spec(model, config_hash), indent=2) + "\n")


def load_head_bundle(bundle: Path) -> OutcomeHead:
    """The PyTorch head of an exported bundle (the inverse of :func:`write_head_files`), in eval mode.

    Refuses a ``head.safetensors`` whose tensor names differ from the layout in
    ``head.json``; the action normalisation comes from ``head.json``.
    """
    from safetensors.torch import load_file

    spec = json.loads((bundle / "head.json").read_text())
    model = OutcomeHead(HeadConfig.from_dict(spec))
    missing, unexpected = model.load_state_dict(load_file(str(bundle / "head.safetensors")), strict=False)
    buffers = {"action_mean", "action_std", *(GRIPPER_BUFFERS if model.config.gripper_dim else ())}
    if set(missing) != buffers or unexpected:
        raise ValueError(
            f"{bundle}: head tensors do not match head.json (missing {missing}, unexpected {unexpected})"
        )
    model.set_action_normalisation(torch.tensor(spec["action_mean"]), torch.tensor(spec["action_std"]))
    if "gripper" in spec:
        g = spec["gripper"]
        model.set_gripper_family(*(torch.tensor(g[k]) for k in ("mean", "std", "min", "max")))
    return model.eval()


def fresh_head(config: HeadConfig, seed: int, randomise_normalisation: bool = True) -> OutcomeHead:
    """A seeded, untrained head (for tests and golden vectors).

    With ``randomise_normalisation`` the action mean/std (one per feature of the
    chart) are drawn too, so that tests exercise the normalisation rather than
    the identity. A head conditioned on the gripper always gets a drawn gripper
    normalisation and family (mean +- 3 std), which export needs finite.
    """
    gen = torch.Generator().manual_seed(seed)
    torch.manual_seed(seed)
    model = OutcomeHead(config)
    if randomise_normalisation:
        mean = torch.randn(config.feature_dim, generator=gen) * 0.1
        std = torch.rand(config.feature_dim, generator=gen) * 0.5 + 0.1
        model.set_action_normalisation(mean, std)
    if config.gripper_dim:  # drawn after the action's, so heads without a gripper are unchanged
        g_mean = torch.randn(config.gripper_dim, generator=gen)
        g_std = torch.rand(config.gripper_dim, generator=gen) * 0.5 + 0.1
        model.set_gripper_family(g_mean, g_std, g_mean - 3.0 * g_std, g_mean + 3.0 * g_std)
    return model


def load_checkpoint(path: Path) -> tuple[OutcomeHead, str]:
    """The head of a checkpoint (a run's ``checkpoint.pt`` or a head-only one:
    ``{"head_config", "head_state", "config_hash"}``), read by :func:`obtrain.fit.read_checkpoint`."""
    from obtrain.fit import read_checkpoint

    ckpt = read_checkpoint(path, ("head_config", "head_state"))
    model = OutcomeHead(HeadConfig.from_dict(ckpt["head_config"]))
    model.load_state_dict(ckpt["head_state"])
    return model, str(ckpt.get("config_hash", ""))


__all__ = [
    "BUNDLE_CORE",
    "MANIFEST",
    "bundle_hash",
    "export_bundle",
    "export_head",
    "fresh_head",
    "head_spec",
    "head_tensors",
    "load_checkpoint",
    "load_head_bundle",
    "write_head_files",
    "write_manifest",
]


def export_bundle(run: Path, out_dir: Path) -> Path:
    """Writes head, encoder and manifest of a training run into ``out_dir`` (docs/training.md, "Bundle").

    ``calibration.json`` is added by ``obtrain calibrate``, which refreshes the manifest.
    """
    from obtrain.encoder import export_encoder
    from obtrain.fit import load_run

    model, config, ckpt = load_run(run)
    out_dir.mkdir(parents=True, exist_ok=True)
    for name in ("calibration.json", "sensing.json"):
        stale = out_dir / name
        if stale.exists():  # a calibration or sense threshold of another model must not ride along
            stale.unlink()
    chash = str(ckpt["config_hash"])
    write_head_files(model.head, out_dir, chash)
    export_encoder(
        model.encoder,
        out_dir,
        chash,
        point_estimate=config.train.deterministic or config.train.constant_z,
        view_subsets=config.train.view_subsets,
    )
    write_manifest(out_dir, str(ckpt.get("dataset_manifest_hash")))
    return out_dir
