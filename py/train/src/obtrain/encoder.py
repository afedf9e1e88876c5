"""Encoders q_theta(z | o) = N(mu(o), diag exp(logvar(o))) over a set of views.

Every encoder maps each view to a feature vector, fuses the view set
permutation-invariantly, and only then applies the linear layer to (mu,
logvar) in R^{2d} (paper, "Corpus, Architecture, and Training"). Fusion
happens inside the encoder on purpose: encoding views independently and
precision-fusing the Gaussians treats the views as independent evidence and
shrinks the spread even when a view is repeated (named regression
``fusion_inside_encoder``). Two fusions (``[model] fusion``):

- ``mean`` (the paper's): the mean over per-view features ``f_v``, then
  ``(mu, logvar) = A mean_v f_v + a``. The spread cannot see how many distinct
  views the set holds, so a second view moves mu and barely sigma.
- ``set``: a view set is a set of distinct views. Views whose input equals an
  earlier view of the same set (bit for bit) are dropped, so a view fused with
  itself, or the same camera twice, is the view alone. Of the ``n`` distinct
  views the encoder takes the mean ``m`` and the spread ``s = sqrt(var + eps) -
  sqrt(eps)`` (``eps`` = :data:`SPREAD_EPS`; exactly 0 for one view) of the
  features; ``(mu, lv) = A [m, s] + a`` and ``logvar = lv - softplus(g) log n``
  with one learned scalar ``g`` (:data:`VIEW_GAIN_INIT`). Each distinct view
  can shrink the spread, by an amount learned from the data (``softplus(g) =
  0`` is the mean fusion's "no shrink"), and disagreeing views can widen it
  through ``s``. Nothing rewards re-fusing the current view: it is a no-op.

Kinds:

- ``resnet18``: torchvision ``resnet18(weights=None)`` with a 4-channel stem
  (RGB + depth); the depth filter is the mean of the RGB filters. Optional
  ``init_weights``: a local torchvision ResNet-18 state dict (nothing is
  downloaded at run time).
- ``small_cnn``: four strided convolutions, for fast CPU runs.
- ``mlp``: vector observations (the synthetic oracle), input (B, V, D).
- ``state_mlp``: the privileged-state baseline; input is the 14-vector (Eq. state).

Inputs are raw: RGB in [0, 1] and depth in metres on a channel axis (B, V, 4, H, W),
or vectors (B, V, D); each encoder standardises with its ``in_mean``/``in_std``
buffers (set from the training fold, exported to ``encoder.json``).
"""

from __future__ import annotations

import json
import math
from pathlib import Path
from typing import Any

import torch
from safetensors.torch import load_file, save_file
from torch import nn

from obdata import jsonfloat
from obtrain.config import ModelConfig

ENCODER_SCHEMA_VERSION = 1
#: logvar is clamped to this band (the decision node rejects latents outside a configured band).
LOGVAR_MIN, LOGVAR_MAX = -12.0, 6.0
#: logvar handed to the Rust mixture for a point-estimate encoder: sigma = exp(-20) ~ 2e-9, so z = mu in f32.
POINT_LOGVAR = -40.0
#: ``set`` fusion: the spread of the distinct views' features, ``sqrt(var + SPREAD_EPS) - sqrt(SPREAD_EPS)``.
SPREAD_EPS = 1e-6
#: ``set`` fusion: initial ``g`` of the variance shrink ``softplus(g) log n`` (softplus(g) = 0.25).
VIEW_GAIN_INIT = -1.2587
#: encoder.json ``fusion`` of each ``[model] fusion``.
FUSION_NAMES = {"mean": "mean-of-view-features", "set": "set-of-distinct-views"}


class InitWeightsError(ValueError):
    """An ``--init-weights`` file that is not a torchvision ResNet-18 state dict."""


class EncoderLoadError(ValueError):
    """An ``encoder.safetensors``/``encoder.json`` pair that does not match."""


def _mlp(n_in: int, widths: tuple[int, ...], n_out: int) -> nn.Sequential:
    layers: list[nn.Module] = []
    for w in widths:
        layers += [nn.Linear(n_in, w), nn.SiLU()]
        n_in = w
    layers += [nn.Linear(n_in, n_out), nn.SiLU()]
    return nn.Sequential(*layers)


class SmallCnn(nn.Module):
    """Four strided 3x3/5x5 convolutions, global average pooling, a linear layer."""

    def __init__(self, channels: int, features: int) -> None:
        super().__init__()
        self.net = nn.Sequential(
            nn.Conv2d(channels, 32, 5, stride=2, padding=2),
            nn.SiLU(),
            nn.Conv2d(32, 64, 3, stride=2, padding=1),
            nn.SiLU(),
            nn.Conv2d(64, 128, 3, stride=2, padding=1),
            nn.SiLU(),
            nn.Conv2d(128, 128, 3, stride=2, padding=1),
            nn.SiLU(),
            nn.AdaptiveAvgPool2d(1),
            nn.Flatten(),
            nn.Linear(128, features),
            nn.SiLU(),
        )

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        out: torch.Tensor = self.net(x)
        return out


def resnet18_rgbd(features: int) -> nn.Module:
    """torchvision ResNet-18 with a 4-channel stem and a 512 -> ``features`` final layer."""
    from torchvision.models import resnet18

    net = resnet18(weights=None)
    _widen_stem(net)
    net.fc = nn.Sequential(nn.Linear(512, features), nn.SiLU())
    module: nn.Module = net
    return module


def _widen_stem(net: nn.Module) -> None:
    """Replaces the RGB stem by an RGB-D stem; the depth filter is the mean RGB filter."""
    old = net.conv1
    assert isinstance(old, nn.Conv2d)
    new = nn.Conv2d(4, 64, kernel_size=7, stride=2, padding=3, bias=False)
    with torch.no_grad():
        new.weight[:, :3] = old.weight
        new.weight[:, 3] = old.weight.mean(dim=1)
    net.conv1 = new


def load_init_weights(net: nn.Module, path: Path) -> None:
    """Loads a local torchvision ResNet-18 checkpoint (3-channel stem) into ``net``.

    The RGB stem filters are copied and the depth filter is set to their mean;
    ``fc`` is skipped (its shape differs by design). Raises
    :class:`InitWeightsError` naming the file and the first tensor that is
    missing or has the wrong shape.
    """
    try:
        state = torch.load(path, map_location="cpu", weights_only=True)
    except FileNotFoundError as exc:
        raise InitWeightsError(f"{path}: no such file") from exc
    except Exception as exc:
        raise InitWeightsError(f"{path}: not a torch state dict ({exc})") from exc
    if isinstance(state, dict) and "state_dict" in state and isinstance(state["state_dict"], dict):
        state = state["state_dict"]
    if not isinstance(state, dict):
        raise InitWeightsError(f"{path}: expected a state dict, got {type(state).__name__}")
    target = net.state_dict()
    stem = state.get("conv1.weight")
    if not isinstance(stem, torch.Tensor) or tuple(stem.shape) != (64, 3, 7, 7):
        found = tuple(stem.shape) if isinstance(stem, torch.Tensor) else None
        raise InitWeightsError(
            f"{path}: tensor 'conv1.weight' expected shape (64, 3, 7, 7) (torchvision ResNet-18 RGB stem), "
            f"found {found}"
        )
    new_state: dict[str, torch.Tensor] = {}
    for name, value in target.items():
        if name.startswith("fc."):
            new_state[name] = value
            continue
        if name == "conv1.weight":
            w = stem.to(value.dtype)
            new_state[name] = torch.cat([w, w.mean(dim=1, keepdim=True)], dim=1)
            continue
        src = state.get(name)
        if not isinstance(src, torch.Tensor):
            raise InitWeightsError(f"{path}: tensor {name!r} is missing")
        if tuple(src.shape) != tuple(value.shape):
            raise InitWeightsError(
                f"{path}: tensor {name!r} expected shape {tuple(value.shape)}, found {tuple(src.shape)}"
            )
        new_state[name] = src.to(value.dtype)
    net.load_state_dict(new_state)


class Encoder(nn.Module):
    """A view-set encoder: per-view features -> mean over views -> (mu, logvar)."""

    in_mean: torch.Tensor
    in_std: torch.Tensor

    def __init__(self, config: ModelConfig, input_shape: tuple[int, ...]) -> None:
        """``input_shape`` is one view's shape: (4, H, W) for images, (D,) for vectors."""
        super().__init__()
        self.config = config
        self.input_shape = tuple(int(s) for s in input_shape)
        kind = config.encoder
        if kind in ("resnet18", "small_cnn"):
            if len(self.input_shape) != 3 or self.input_shape[0] != 4:
                raise ValueError(f"{kind} expects RGB-D views (4, H, W), got {self.input_shape}")
            n_norm = 4
            self.backbone: nn.Module = (
                resnet18_rgbd(config.features) if kind == "resnet18" else SmallCnn(4, config.features)
            )
        else:
            if len(self.input_shape) != 1:
                raise ValueError(f"{kind} expects vector views (D,), got {self.input_shape}")
            n_norm = self.input_shape[0]
            self.backbone = _mlp(n_norm, config.mlp_hidden, config.features)
        self.register_buffer("in_mean", torch.zeros(n_norm))
        self.register_buffer("in_std", torch.ones(n_norm))
        self.set_fusion = config.fusion == "set"
        n_fused = 2 * config.features if self.set_fusion else config.features
        self.to_gaussian = nn.Linear(n_fused, 2 * config.latent_dim)
        if self.set_fusion:
            self.view_gain = nn.Parameter(torch.tensor(VIEW_GAIN_INIT))
        #: True for the point-estimate variants (z = mu): scoring then uses logvar = POINT_LOGVAR.
        self.point_estimate = False

    @property
    def latent_dim(self) -> int:
        return self.config.latent_dim

    def set_input_normalisation(self, mean: torch.Tensor, std: torch.Tensor) -> None:
        if mean.shape != self.in_mean.shape or std.shape != self.in_std.shape:
            raise ValueError(f"normalisation must have shape {tuple(self.in_mean.shape)}")
        self.in_mean.copy_(mean)
        self.in_std.copy_(torch.clamp(std, min=1e-6))

    def per_view(self, x: torch.Tensor) -> torch.Tensor:
        """Features of single views: (N, *input_shape) -> (N, features)."""
        if x.dim() == 4:
            x = (x - self.in_mean[None, :, None, None]) / self.in_std[None, :, None, None]
        else:
            x = (x - self.in_mean) / self.in_std
        out: torch.Tensor = self.backbone(x)
        return out

    def _fuse(self, obs: torch.Tensor, mask: torch.Tensor | None) -> tuple[torch.Tensor, torch.Tensor]:
        """The fused features (B, F) and the number of distinct fused views (B,)."""
        if not self.set_fusion:
            fused = self.fused_features(obs, mask)
            return fused, fused.new_ones(fused.shape[0])
        keep = distinct_views(obs, mask)
        feats = self.view_features(obs, keep)
        w = keep.to(feats.dtype)[:, :, None]
        n = w.sum(dim=1)
        mean = (feats * w).sum(dim=1) / n
        var = (((feats - mean[:, None]) ** 2) * w).sum(dim=1) / n
        spread = torch.sqrt(var + SPREAD_EPS) - math.sqrt(SPREAD_EPS)
        return torch.cat([mean, spread], dim=-1), n[:, 0]

    def view_features(self, obs: torch.Tensor, mask: torch.Tensor) -> torch.Tensor:
        """Per-view features (B, V, features) of the views with ``mask`` (others are zero and never
        pass the backbone)."""
        self._check_views(obs)
        b, v = obs.shape[:2]
        flat = obs.reshape(b * v, *self.input_shape)
        keep = mask.reshape(-1).to(obs.device)
        f_sel = self.per_view(flat[keep])
        f = f_sel.new_zeros(b * v, f_sel.shape[-1]).index_copy(0, torch.nonzero(keep).reshape(-1), f_sel)
        return f.reshape(b, v, -1)

    def _check_views(self, obs: torch.Tensor) -> None:
        if tuple(obs.shape[2:]) != self.input_shape:
            raise ValueError(
                f"observation views have shape {tuple(obs.shape[2:])}, the encoder expects {self.input_shape}"
            )

    def fused_features(self, obs: torch.Tensor, mask: torch.Tensor | None = None) -> torch.Tensor:
        """Mean over per-view features: (B, V, *input_shape) -> (B, features).

        ``mask`` (B, V) bool, optional: scene i fuses only the views with
        ``mask[i, v]`` (a masked mean, so one batch can hold view sets of
        different sizes); every row must hold at least one view. Only the
        selected views pass the backbone, so an unselected view has no effect
        at all (also not on batch statistics). Without a mask all V views are
        fused (the plain mean).
        """
        self._check_views(obs)
        b, v = obs.shape[:2]
        if mask is None:
            flat = obs.reshape(b * v, *self.input_shape)
            return self.per_view(flat).reshape(b, v, -1).mean(dim=1)
        _check_mask(mask, b, v)
        f = self.view_features(obs, mask)
        return f.sum(dim=1) / mask.sum(dim=1).to(f.device, f.dtype)[:, None]

    def forward(
        self, obs: torch.Tensor, mask: torch.Tensor | None = None
    ) -> tuple[torch.Tensor, torch.Tensor]:
        """(mu, logvar), each (B, d), of q(z | a view set); ``mask`` as in :meth:`fused_features`."""
        fused, n = self._fuse(obs, mask)
        mu, logvar = self.to_gaussian(fused).chunk(2, dim=-1)
        if self.set_fusion:
            logvar = logvar - nn.functional.softplus(self.view_gain) * torch.log(n)[:, None]
        return mu, torch.clamp(logvar, LOGVAR_MIN, LOGVAR_MAX)


def _check_mask(mask: torch.Tensor, b: int, v: int) -> None:
    if tuple(mask.shape) != (b, v) or mask.dtype != torch.bool:
        raise ValueError(f"view mask must be bool ({b}, {v}), got {mask.dtype} {tuple(mask.shape)}")
    if bool((mask.sum(dim=1) == 0).any()):
        raise ValueError("every view set must hold at least one view (a mask row is all False)")


def distinct_views(obs: torch.Tensor, mask: torch.Tensor | None = None) -> torch.Tensor:
    """(B, V) bool: the views of ``mask`` (all when None) whose input differs from every earlier
    selected view of the same set, bit for bit (the ``set`` fusion's view set)."""
    b, v = obs.shape[:2]
    if mask is None:
        mask = torch.ones(b, v, dtype=torch.bool, device=obs.device)
    _check_mask(mask, b, v)
    flat = obs.reshape(b, v, -1)
    same = (flat[:, :, None, :] == flat[:, None, :, :]).all(dim=-1)  # (B, V, V)
    earlier = torch.ones(v, v, dtype=torch.bool, device=obs.device).tril(-1)
    dup = (same & earlier & mask[:, None, :]).any(dim=-1)
    return mask & ~dup


def view_set_mask(view_ids: list[list[int]]) -> torch.Tensor:
    """The fusion mask of view sets given as lists of camera ids: (B, L) bool, True at the first
    occurrence of each id in its list.

    A view set is a set: a camera listed twice is fused once, so adding a view
    already seen leaves the latent unchanged. The closed loop
    (``obtrain.closed_loop``, the views rendered so far plus the sensed ones) and
    E6's look-ahead ``o_0 ∪ o_b`` (:func:`obtrain.sensing.encode_lookahead`)
    both pass their stacked views with this mask to :meth:`Encoder.forward`,
    the masked mean that training with ``[train] view_subsets = "random"``
    uses. Every list must have the same length L >= 1.
    """
    if not view_ids or not view_ids[0] or any(len(ids) != len(view_ids[0]) for ids in view_ids):
        raise ValueError(f"view sets must be non-empty lists of one length, got {view_ids}")
    rows = [[ids.index(c) == j for j, c in enumerate(ids)] for ids in view_ids]
    return torch.tensor(rows, dtype=torch.bool)


def _fusion_of(spec_path: Path, name: Any) -> str:
    for key, value in FUSION_NAMES.items():
        if name == value:
            return key
    raise EncoderLoadError(
        f"{spec_path}: unknown fusion {name!r} (known: {', '.join(FUSION_NAMES.values())})"
    )


def build_encoder(
    config: ModelConfig, input_shape: tuple[int, ...], init_weights: Path | None = None
) -> Encoder:
    enc = Encoder(config, input_shape)
    if init_weights is not None:
        if config.encoder != "resnet18":
            raise InitWeightsError(f"{init_weights}: --init-weights applies to the resnet18 encoder only")
        load_init_weights(enc.backbone, init_weights)
    return enc


def encoder_spec(
    enc: Encoder, config_hash: str, point_estimate: bool = False, view_subsets: str = "fixed"
) -> dict[str, Any]:
    c = enc.config
    tensors = {n: list(t.shape) for n, t in enc.state_dict().items()}
    return {
        "schema_version": ENCODER_SCHEMA_VERSION,
        "kind": c.encoder,
        "latent_dim": c.latent_dim,
        "features": c.features,
        "mlp_hidden": list(c.mlp_hidden),
        "view_shape": list(enc.input_shape),
        "views": c.views,
        "fusion": FUSION_NAMES[c.fusion],
        "training_view_subsets": view_subsets,
        "input": "rgb in [0,1] and depth in metres, channels (r,g,b,depth)"
        if c.encoder in ("resnet18", "small_cnn")
        else ("state 14-vector (Eq. state)" if c.encoder == "state_mlp" else "vector observation"),
        "in_mean": [float(v) for v in enc.in_mean.tolist()],
        "in_std": [float(v) for v in enc.in_std.tolist()],
        "logvar_clamp": [LOGVAR_MIN, LOGVAR_MAX],
        "outputs": ["mu", "logvar"],
        "point_estimate": point_estimate,
        "tensors": tensors,
        "config_hash": config_hash,
    }


def export_encoder(
    enc: Encoder, out_dir: Path, config_hash: str, point_estimate: bool = False, view_subsets: str = "fixed"
) -> None:
    """Writes ``encoder.safetensors`` (f32, state-dict names) and ``encoder.json``."""
    out_dir.mkdir(parents=True, exist_ok=True)
    tensors = {n: t.detach().to(torch.float32).cpu().contiguous() for n, t in enc.state_dict().items()}
    save_file(tensors, str(out_dir / "encoder.safetensors"))
    (out_dir / "encoder.json").write_text(
        jsonfloat.dumps(encoder_spec(enc, config_hash, point_estimate, view_subsets), indent=2) + "\n"
    )


def load_encoder(bundle: Path) -> Encoder:
    """Rebuilds the encoder of a bundle; refuses mismatching schema, names or shapes."""
    spec_path = bundle / "encoder.json"
    try:
        spec = json.loads(spec_path.read_text())
    except FileNotFoundError as exc:
        raise EncoderLoadError(f"{spec_path}: missing") from exc
    if spec.get("schema_version") != ENCODER_SCHEMA_VERSION:
        raise EncoderLoadError(
            f"{spec_path}: schema_version {spec.get('schema_version')!r}, expected {ENCODER_SCHEMA_VERSION}"
        )
    config = ModelConfig(
        encoder=spec["kind"],
        latent_dim=int(spec["latent_dim"]),
        features=int(spec["features"]),
        mlp_hidden=tuple(spec["mlp_hidden"]),
        views=int(spec.get("views", 0)),
        fusion=_fusion_of(spec_path, spec.get("fusion", FUSION_NAMES["mean"])),
    )
    enc = Encoder(config, tuple(spec["view_shape"]))
    tensors = load_file(str(bundle / "encoder.safetensors"))
    expected = enc.state_dict()
    for name, value in expected.items():
        if name not in tensors:
            raise EncoderLoadError(f"{bundle / 'encoder.safetensors'}: tensor {name!r} is missing")
        if tuple(tensors[name].shape) != tuple(value.shape):
            raise EncoderLoadError(
                f"{bundle / 'encoder.safetensors'}: tensor {name!r} expected shape {tuple(value.shape)}, "
                f"found {tuple(tensors[name].shape)}"
            )
    extra = sorted(set(tensors) - set(expected))
    if extra:
        raise EncoderLoadError(f"{bundle / 'encoder.safetensors'}: unexpected tensor {extra[0]!r}")
    enc.load_state_dict({n: t.to(expected[n].dtype) for n, t in tensors.items()})
    enc.eval()
    enc.point_estimate = bool(spec.get("point_estimate", False))
    return enc
