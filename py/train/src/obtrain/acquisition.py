"""The amortised information-gain regressor alpha_omega(mu, logvar, b) (docs/sensing.md, Eq. acq).

Training (paper, "Active viewpoint selection", Eq. acq; Algorithm 1, last
lines): one row per training-fold scene and ring viewpoint b, input the latent
of the first view ``o_0`` (ring camera ``first_view``) and the one-hot of b,
target ``IG_true(b)`` of :mod:`obtrain.sensing` (K ``target_samples`` latent
samples, ChaCha seed ``target_seed``, selection draw, i.e. stream 2 i), loss
the mean squared error, AdamW.

The network is trained on targets divided by their RMS (IG is of the order of
1e-3 in U units) and the scale is folded back into ``out`` before export, so
the exported network predicts IG in U units exactly as docs/sensing.md writes
it: ``x = concat(mu, logvar, one_hot(b))``, ``h_i = silu(W_i h_{i-1} + b_i)``,
``alpha = w_o h + b_o``.

Randomness: the initial weights from ``torch.manual_seed(seed)``, the row order
of each epoch from ``torch.Generator().manual_seed(seed + 1 + epoch)``.

Files: ``acquisition.safetensors`` (f32, torch ``Linear`` layout,
``layers.{i}.weight/bias``, ``out.weight/bias``) and ``acquisition.json``;
``manifest.json`` is refreshed by :func:`obdata.bundle.refresh_manifest` (the
dataset hash of the bundle is kept). Inference is the Rust crate's
(``outcome_bottleneck.Acquisition``); :func:`load_acquisition_torch` is the
training-side reference the bindings are checked against.
"""

from __future__ import annotations

import itertools
import json
import time
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import numpy.typing as npt
import torch
from safetensors.torch import load_file, save_file
from torch import nn

import outcome_bottleneck as ob
from obdata import jsonfloat
from obdata.bundle import refresh_manifest
from obtrain.config import ConfigError, config_hash, read_toml, table_to_dataclass
from obtrain.data import load_dataset
from obtrain.encoder import load_encoder
from obtrain.sensing import SELECTION_DRAW, Lookahead, fold_ambiguities, ig_true, lookahead_fold

ACQUISITION_SCHEMA_VERSION = 1
ACQ_TENSORS = "acquisition.safetensors"
ACQ_SPEC = "acquisition.json"
F32 = npt.NDArray[np.float32]


@dataclass(frozen=True)
class AcquisitionConfig:
    """``[acquisition]`` of ``configs/train/acquisition.toml`` (unknown keys are refused)."""

    hidden: tuple[int, ...] = (128, 128)
    epochs: int = 300
    batch_size: int = 256
    lr: float = 1e-3
    weight_decay: float = 1e-4
    seed: int = 0
    #: Latent samples K and ChaCha seed of the IG_true targets (selection draw, stream 2 i).
    target_samples: int = 32
    target_seed: int = 0
    #: The ring camera of o_0.
    first_view: int = 0
    fold: str = "train"

    def __post_init__(self) -> None:
        object.__setattr__(self, "hidden", tuple(int(w) for w in self.hidden))
        if not self.hidden or any(w <= 0 for w in self.hidden):
            raise ValueError(f"hidden must hold positive widths, got {self.hidden}")
        for name in ("epochs", "batch_size", "target_samples"):
            if getattr(self, name) < 1:
                raise ValueError(f"{name} must be >= 1, got {getattr(self, name)}")
        if self.lr <= 0 or self.weight_decay < 0:
            raise ValueError("lr must be > 0 and weight_decay >= 0")
        if self.first_view < 0:
            raise ValueError(f"first_view must be >= 0, got {self.first_view}")

    def to_dict(self) -> dict[str, object]:
        d = asdict(self)
        d["hidden"] = list(self.hidden)
        return d


def load_acquisition_config(path: Path | None) -> AcquisitionConfig:
    """Reads ``[acquisition]`` from a TOML file (defaults without one)."""
    if path is None:
        return AcquisitionConfig()
    data = read_toml(path)
    for section in data:
        if section != "acquisition":
            raise ConfigError(f"{path}: unknown table [{section}] (known: acquisition)")
    return table_to_dataclass(AcquisitionConfig, "acquisition", data.get("acquisition", {}), str(path))


class AcquisitionNet(nn.Module):
    """alpha_omega: concat(mu, logvar, one_hot(b)) -> SiLU MLP -> one scalar (predicted IG)."""

    def __init__(self, latent_dim: int, n_viewpoints: int, hidden: tuple[int, ...]) -> None:
        super().__init__()
        self.latent_dim, self.n_viewpoints, self.hidden = latent_dim, n_viewpoints, tuple(hidden)
        widths = [2 * latent_dim + n_viewpoints, *hidden]
        self.layers = nn.ModuleList(nn.Linear(a, b) for a, b in itertools.pairwise(widths))
        self.out = nn.Linear(widths[-1], 1)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        """(N, 2d + n_viewpoints) rows -> (N,) predicted gains."""
        h = x
        for layer in self.layers:
            h = nn.functional.silu(layer(h))
        out: torch.Tensor = self.out(h).squeeze(-1)
        return out

    def scores(self, mu: torch.Tensor, logvar: torch.Tensor) -> torch.Tensor:
        """alpha_omega(mu, logvar, b) for every b: (d,) -> (n_viewpoints,) or (B, d) -> (B, n_viewpoints)."""
        single = mu.dim() == 1
        mu2, lv2 = (mu[None], logvar[None]) if single else (mu, logvar)
        out = self.forward(rows(mu2, lv2, self.n_viewpoints)).reshape(mu2.shape[0], self.n_viewpoints)
        return out[0] if single else out


def rows(mu: torch.Tensor, logvar: torch.Tensor, n_viewpoints: int) -> torch.Tensor:
    """Regressor input of every (scene, b), b fastest: (B, d) x2 -> (B * n_viewpoints, 2d + n_viewpoints)."""
    b = mu.shape[0]
    eye = torch.eye(n_viewpoints, dtype=mu.dtype)
    lat = torch.cat([mu, logvar], dim=1)[:, None, :].expand(b, n_viewpoints, -1)
    return torch.cat([lat, eye[None].expand(b, -1, -1)], dim=2).reshape(b * n_viewpoints, -1)


def acquisition_spec(net: AcquisitionNet, chash: str, first_view: int | None = None) -> dict[str, Any]:
    """``acquisition.json``; ``first_view`` (the ring camera of ``o_0`` in training) is written when
    known: re-fusing it gains nothing, so the Rust choice never picks it (docs/sensing.md)."""
    extra = {} if first_view is None else {"first_view": int(first_view)}
    return {
        "schema_version": ACQUISITION_SCHEMA_VERSION,
        "latent_dim": net.latent_dim,
        "n_viewpoints": net.n_viewpoints,
        "hidden": list(net.hidden),
        "activation": "silu",
        "input": ["mu", "logvar", "viewpoint_one_hot"],
        "target": "ig_true",
        "config_hash": chash,
        **extra,
    }


def export_acquisition(
    net: AcquisitionNet, bundle: Path, chash: str, first_view: int | None = None
) -> dict[str, Any]:
    """Writes the two acquisition files into ``bundle`` and refreshes its manifest (dataset hash kept)."""
    tensors = {n: p.detach().to(torch.float32).cpu().contiguous() for n, p in net.named_parameters()}
    save_file(tensors, str(bundle / ACQ_TENSORS))
    spec = acquisition_spec(net, chash, first_view)
    (bundle / ACQ_SPEC).write_text(jsonfloat.dumps(spec, indent=2) + "\n")
    return refresh_manifest(bundle)


def load_acquisition_torch(bundle: Path) -> AcquisitionNet:
    """The torch reference of a bundle's acquisition files (tests and training only)."""
    spec = json.loads((bundle / ACQ_SPEC).read_text())
    if spec.get("schema_version") != ACQUISITION_SCHEMA_VERSION:
        raise ValueError(f"{bundle / ACQ_SPEC}: schema_version {spec.get('schema_version')!r}, expected 1")
    net = AcquisitionNet(int(spec["latent_dim"]), int(spec["n_viewpoints"]), tuple(spec["hidden"]))
    net.load_state_dict(load_file(str(bundle / ACQ_TENSORS)), strict=True)
    return net.eval()


@dataclass
class TrainingSet:
    """Look-ahead rows of one fold: latents of o_0 and IG_true (S, V)."""

    lookahead: Lookahead
    u0: npt.NDArray[np.float64]
    ig: npt.NDArray[np.float64]
    dataset_manifest_hash: str = ""


def training_set(bundle: Path, data: Path, config: AcquisitionConfig) -> TrainingSet:
    """Encodes the fold's look-ahead with the bundle's encoder and scores IG_true with its Rust head."""
    ds = load_dataset(data, (config.fold,))
    fold = ds.folds[config.fold]
    if fold.n_views < 2:
        raise ValueError(f"{data}: fold {config.fold!r} holds one view per scene: no ring views to acquire")
    encoder = load_encoder(bundle)
    head = ob.Head.load(bundle)
    if head.latent_dim != encoder.latent_dim:
        raise ValueError(f"{bundle}: head latent_dim {head.latent_dim} != encoder's {encoder.latent_dim}")
    la = lookahead_fold(encoder, fold, config.first_view)
    u0, u = fold_ambiguities(
        head, la, fold.actions, config.target_samples, config.target_seed, SELECTION_DRAW
    )
    return TrainingSet(la, u0, ig_true(u0, u), ds.manifest_hash)


def fit_acquisition(ts: TrainingSet, config: AcquisitionConfig) -> tuple[AcquisitionNet, dict[str, Any]]:
    """Eq. acq: MSE of alpha_omega against IG_true over every (scene, b) row; returns the net and a report."""
    la = ts.lookahead
    n_v = la.n_viewpoints
    x = rows(torch.from_numpy(la.mu0), torch.from_numpy(la.logvar0), n_v)
    y = torch.from_numpy(ts.ig.reshape(-1)).float()
    scale = float(torch.sqrt(torch.mean(y**2)).item()) or 1.0
    torch.manual_seed(config.seed)
    net = AcquisitionNet(la.mu0.shape[1], n_v, config.hidden)
    opt = torch.optim.AdamW(net.parameters(), lr=config.lr, weight_decay=config.weight_decay)
    t0 = time.perf_counter()
    yt = y / scale
    for epoch in range(config.epochs):
        perm = torch.randperm(x.shape[0], generator=torch.Generator().manual_seed(config.seed + 1 + epoch))
        for start in range(0, x.shape[0], config.batch_size):
            idx = perm[start : start + config.batch_size]
            loss = torch.mean((net(x[idx]) - yt[idx]) ** 2)
            opt.zero_grad(set_to_none=True)
            loss.backward()  # type: ignore[no-untyped-call]
            opt.step()
    with torch.no_grad():  # fold the target scale into the output layer: alpha in U units
        net.out.weight.mul_(scale)
        net.out.bias.mul_(scale)
        pred = net(x)
    mse = float(torch.mean((pred - y) ** 2))
    var = float(torch.var(y, unbiased=False))
    report = {
        "rows": int(x.shape[0]),
        "scenes": la.n_scenes,
        "n_viewpoints": n_v,
        "target_rms": scale,
        "target_mean": float(y.mean()),
        "negative_target_fraction": float((y < 0).float().mean()),
        "train_mse": mse,
        "train_r2": 1.0 - mse / var if var > 0 else None,
        "seconds": time.perf_counter() - t0,
    }
    return net.eval(), report


@dataclass
class AcquisitionResult:
    net: AcquisitionNet
    report: dict[str, Any] = field(default_factory=dict)


def train_and_export(bundle: Path, data: Path, config: AcquisitionConfig) -> AcquisitionResult:
    """``obtrain acquisition``: training-fold look-ahead, Eq. acq, files + manifest into the bundle."""
    ts = training_set(bundle, data, config)
    net, report = fit_acquisition(ts, config)
    chash = config_hash({"acquisition": config.to_dict(), "dataset_manifest_hash": ts.dataset_manifest_hash})
    manifest = export_acquisition(net, bundle, chash, config.first_view)
    report.update(config=config.to_dict(), config_hash=chash, files=sorted(manifest["files"]))
    return AcquisitionResult(net, report)


__all__ = [
    "ACQUISITION_SCHEMA_VERSION",
    "AcquisitionConfig",
    "AcquisitionNet",
    "acquisition_spec",
    "export_acquisition",
    "fit_acquisition",
    "load_acquisition_config",
    "load_acquisition_torch",
    "rows",
    "train_and_export",
    "training_set",
]
