"""Configuration dataclasses of the training package."""

from __future__ import annotations

import hashlib
import json
from dataclasses import asdict, dataclass, field

#: Head outputs per (z, a) pair, in storage order (DESIGN §3, Eq. headfactor).
OUTPUT_NAMES: tuple[str, ...] = (
    "success_logit",
    "margin_mean",
    "margin_log_std",
    "slip_zero_logit",
    "slip_log_mean",
    "slip_log_std",
)

#: The ``head.json`` schema version written by this package and read by the Rust crate.
HEAD_SCHEMA_VERSION = 1


@dataclass(frozen=True)
class HeadConfig:
    """Layout of the outcome head p_psi(y | z, a).

    ``action_layers`` are the output widths of the action MLP (each followed by
    SiLU; the last is the embedding width FiLM modulates); ``trunk_layers`` the
    widths of the trunk after FiLM. Empty lists default to two layers of
    ``hidden`` units each, the paper's architecture.
    """

    latent_dim: int = 64
    action_dim: int = 7
    hidden: int = 256
    action_layers: tuple[int, ...] = field(default_factory=tuple)
    trunk_layers: tuple[int, ...] = field(default_factory=tuple)
    activation: str = "silu"

    def __post_init__(self) -> None:
        if not self.action_layers:
            object.__setattr__(self, "action_layers", (self.hidden, self.hidden))
        if not self.trunk_layers:
            object.__setattr__(self, "trunk_layers", (self.hidden, self.hidden))
        object.__setattr__(self, "action_layers", tuple(int(w) for w in self.action_layers))
        object.__setattr__(self, "trunk_layers", tuple(int(w) for w in self.trunk_layers))
        if self.latent_dim <= 0:
            raise ValueError(f"latent_dim must be positive, got {self.latent_dim}")
        if self.action_dim != 7:
            raise ValueError(f"action_dim must be 7 (Eq. action), got {self.action_dim}")
        if self.activation != "silu":
            raise ValueError(f"only the 'silu' activation is defined, got {self.activation!r}")
        for name in ("action_layers", "trunk_layers"):
            widths = getattr(self, name)
            if any(w <= 0 for w in widths):
                raise ValueError(f"{name} must hold positive widths, got {widths}")

    def to_dict(self) -> dict[str, object]:
        d = asdict(self)
        d["action_layers"] = list(self.action_layers)
        d["trunk_layers"] = list(self.trunk_layers)
        return d


def config_hash(config: object) -> str:
    """sha256 of a configuration's canonical JSON (sorted keys, no spaces)."""
    blob = json.dumps(config, sort_keys=True, separators=(",", ":"), default=str)
    return hashlib.sha256(blob.encode()).hexdigest()
