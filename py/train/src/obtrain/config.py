"""Configuration dataclasses of the training package."""

from __future__ import annotations

import dataclasses
import hashlib
import json
import tomllib
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any, TypeVar

_T = TypeVar("_T")

#: Head outputs per (z, a) pair, in storage order (docs/ARCHITECTURE.md, "The outcome head"; Eq. headfactor).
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

#: The action charts of the head (``head.json`` ``action_features``) and their feature counts:
#: ``axis_angle`` feeds the raw 7-D action; ``rot6d`` replaces the axis-angle r_a by the first
#: and third columns of R = exp(r_a), continuous across the angle-pi branch cut (obtrain.head).
ACTION_FEATURES: dict[str, int] = {"axis_angle": 7, "rot6d": 10}


@dataclass(frozen=True)
class HeadConfig:
    """Layout of the outcome head p_psi(y | z, a).

    ``action_layers`` are the output widths of the action MLP (each followed by
    SiLU; the last is the embedding width FiLM modulates); ``trunk_layers`` the
    widths of the trunk after FiLM. Empty lists default to two layers of
    ``hidden`` units each, the paper's architecture. ``action_features`` is
    the action chart (:data:`ACTION_FEATURES`); the default ``axis_angle`` is
    the layout of heads written before the chart existed, training sets it
    from ``[model] action_features`` (default ``rot6d``).
    """

    latent_dim: int = 64
    action_dim: int = 7
    hidden: int = 256
    action_layers: tuple[int, ...] = field(default_factory=tuple)
    trunk_layers: tuple[int, ...] = field(default_factory=tuple)
    activation: str = "silu"
    action_features: str = "axis_angle"
    gripper_names: tuple[str, ...] = ()
    """Components of the gripper descriptor g the head is conditioned on (issue 19), in input order;
    empty: a head of one gripper (the one it was trained on)."""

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
        if self.action_features not in ACTION_FEATURES:
            raise ValueError(
                f"action_features must be one of {tuple(ACTION_FEATURES)}, got {self.action_features!r}"
            )
        for name in ("action_layers", "trunk_layers"):
            widths = getattr(self, name)
            if any(w <= 0 for w in widths):
                raise ValueError(f"{name} must hold positive widths, got {widths}")
        object.__setattr__(self, "gripper_names", tuple(str(n) for n in self.gripper_names))
        if len(set(self.gripper_names)) != len(self.gripper_names) or "" in self.gripper_names:
            raise ValueError(f"gripper_names must be distinct non-empty names, got {self.gripper_names}")

    @property
    def feature_dim(self) -> int:
        """Features per action under :attr:`action_features` (the action MLP's input width)."""
        return ACTION_FEATURES[self.action_features]

    @property
    def gripper_dim(self) -> int:
        """Components G of the gripper descriptor (0: a head of one gripper)."""
        return len(self.gripper_names)

    @property
    def input_dim(self) -> int:
        """Width of the action MLP's input: the chart's features, then the gripper's."""
        return self.feature_dim + self.gripper_dim

    def to_dict(self) -> dict[str, object]:
        d = asdict(self)
        d["action_layers"] = list(self.action_layers)
        d["trunk_layers"] = list(self.trunk_layers)
        if self.gripper_names:
            d["gripper_names"] = list(self.gripper_names)
        else:  # a head of one gripper records what it did before the field existed (same hashes)
            del d["gripper_names"]
        return d

    @staticmethod
    def from_dict(d: dict[str, Any]) -> HeadConfig:
        """The layout recorded by :meth:`to_dict` (a checkpoint's ``head_config``, a bundle's
        ``head.json``); a record without ``action_features`` predates the field: its head reads
        the raw action (``axis_angle``)."""
        return HeadConfig(
            latent_dim=d["latent_dim"],
            action_dim=d["action_dim"],
            hidden=d["hidden"],
            action_layers=tuple(d["action_layers"]),
            trunk_layers=tuple(d["trunk_layers"]),
            activation=d["activation"],
            action_features=d.get("action_features", "axis_angle"),
            # a checkpoint's head_config lists gripper_names; head.json has a gripper block
            gripper_names=tuple(d.get("gripper_names") or (d.get("gripper") or {}).get("names", ())),
        )


def config_hash(config: object) -> str:
    """sha256 of a configuration's canonical JSON (sorted keys, no spaces)."""
    blob = json.dumps(config, sort_keys=True, separators=(",", ":"), default=str)
    return hashlib.sha256(blob.encode()).hexdigest()


# ---------------------------------------------------------------------------
# Training configuration (TOML, unknown keys rejected)
# ---------------------------------------------------------------------------

ENCODER_KINDS = ("resnet18", "small_cnn", "mlp", "state_mlp")
FUSIONS = ("mean", "set")
#: ``[model] gripper``: condition the head on the gripper descriptor g of each scene (issue 19):
#: "auto" when the dataset stores one (a corpus over a gripper family), "on" (required), "off".
GRIPPER_MODES = ("auto", "on", "off")
"""View-set fusions of the encoder (:class:`ModelConfig` ``fusion``)."""
ESTIMATORS = ("marg", "post")
#: ``[train] autocast``: "auto" (bf16 where the device computes bf16 natively, fp32 elsewhere:
#: obtrain.fit.resolve_speed), "bf16" (always), "none" (fp32).
AUTOCAST = ("auto", "bf16", "none")
#: ``[train] optimizer_impl``: torch's AdamW kernels: "fused" (one kernel over all parameters),
#: "foreach" (multi-tensor ops), "loop" (one parameter at a time: torch's CPU default, the old path).
OPTIMIZER_IMPLS = ("fused", "foreach", "loop")
#: ``[train] host_sync``: "epoch" (loss sums and the finiteness check stay on the device; one
#: host sync per epoch) or "step" (a host sync per step, the old path).
HOST_SYNC = ("epoch", "step")
#: ``[train] view_subsets``: "fixed" fuses the model's view set (``[model] views``) in every step;
#: "random" fuses a seeded random non-empty subset of it per training scene (docs/training.md).
VIEW_SUBSETS = ("fixed", "random")
#: ``[train] importance_weights``: "rho" weights each executable pair by d rho / d nu (the
#: rho-risk of Algorithm 1); "none" weights them equally (the nu-risk; a diagnostic, docs/training.md).
IMPORTANCE_WEIGHTS = ("rho", "none")


class ConfigError(ValueError):
    """A training configuration that cannot be used; the message names the file and the key."""


@dataclass(frozen=True)
class ModelConfig:
    """Encoder and head layout (paper, "Corpus, Architecture, and Training").

    ``encoder``: ``resnet18`` (4-channel stem, the paper's encoder), ``small_cnn``
    (fast CPU runs), ``mlp`` (vector observations: the synthetic oracle) or
    ``state_mlp`` (the privileged-state baseline on the 14-vector).
    ``views``: views fused per scene (0 = all of the dataset's views).
    ``action_features``: the head's action chart, ``rot6d`` (default: the
    rotation as two columns of its matrix, continuous at angle pi) or
    ``axis_angle`` (the raw 7-D action, the layout of older runs).
    ``fusion``: how a view set becomes one Gaussian (:mod:`obtrain.encoder`):
    ``mean`` (the paper's mean over per-view features) or ``set`` (distinct
    views only, their mean and spread, and a learned shrink of the variance with
    the number of distinct views).
    ``gripper``: :data:`GRIPPER_MODES`; conditioned, the head reads each scene's gripper
    descriptor (the dataset's ``gripper`` key) and exports the family's ranges.
    """

    encoder: str = "resnet18"
    latent_dim: int = 64
    features: int = 256
    mlp_hidden: tuple[int, ...] = (256, 256)
    head_hidden: int = 256
    views: int = 0
    action_features: str = "rot6d"
    fusion: str = "mean"
    gripper: str = "auto"

    def __post_init__(self) -> None:
        object.__setattr__(self, "mlp_hidden", tuple(int(w) for w in self.mlp_hidden))
        if self.encoder not in ENCODER_KINDS:
            raise ValueError(f"encoder must be one of {ENCODER_KINDS}, got {self.encoder!r}")
        if self.latent_dim <= 0 or self.latent_dim > 64:
            raise ValueError(f"latent_dim must be in 1..64 (LatentMsg holds 64), got {self.latent_dim}")
        for name in ("features", "head_hidden"):
            if getattr(self, name) <= 0:
                raise ValueError(f"{name} must be positive, got {getattr(self, name)}")
        if self.views < 0:
            raise ValueError(f"views must be >= 0, got {self.views}")
        if self.fusion not in FUSIONS:
            raise ValueError(f"fusion must be one of {FUSIONS}, got {self.fusion!r}")
        if self.gripper not in GRIPPER_MODES:
            raise ValueError(f"gripper must be one of {GRIPPER_MODES}, got {self.gripper!r}")
        if self.action_features not in ACTION_FEATURES:
            raise ValueError(
                f"action_features must be one of {tuple(ACTION_FEATURES)}, got {self.action_features!r}"
            )

    def head_config(self, gripper_names: tuple[str, ...] = ()) -> HeadConfig:
        return HeadConfig(
            latent_dim=self.latent_dim,
            hidden=self.head_hidden,
            action_features=self.action_features,
            gripper_names=gripper_names,
        )


@dataclass(frozen=True)
class TrainConfig:
    """Algorithm 1 and its variants; defaults are the paper's.

    ``estimator``: ``marg`` (Eq. estimators, the marginal estimator used by all
    reported models) or ``post``. ``samples`` is K. ``beta_*`` multiply the
    distortions (Eq. loss). ``rate_anneal_epochs`` is E_R of w_R = min(1, e/E_R);
    ``warmup_epochs`` is the deterministic warmup (z = mu, no sampling, for
    epochs e <= warmup_epochs). ``deterministic`` is the point-estimate system
    of E7 (z = mu always, no KL); ``constant_z`` replaces z by zeros (E8 (ii)).
    ``view_subsets``: ``fixed`` (every training step fuses the model's view set,
    the first ``[model] views`` or all) or ``random`` (each training scene fuses
    a random non-empty subset of that set, drawn per (seed, epoch, scene); see
    :func:`obtrain.fit.random_view_mask`). Validation, calibration, scoring and
    the experiments always use the fixed set. ``importance_weights``: ``rho``
    (Algorithm 1) or ``none`` (every executable pair weighs the same, in training
    and in the validation distortions).

    Speed options (none changes the objective; docs/training.md, "The CPU fast path"; each
    default is the fast path, the other value today's old path): ``autocast`` ``auto``
    (bf16 autocast of the forward where the CPU has native bf16, AVX512_BF16 or AMX, and the
    encoder is a CNN; on CUDA where bf16 is supported; fp32 elsewhere; the loss is fp32
    always), ``bf16`` or ``none``; ``channels_last`` (CNN weights and the assembled views in
    NHWC memory); ``optimizer_impl`` (``fused``, ``foreach`` or ``loop``); ``host_sync``
    (``epoch`` or ``step``); ``prefetch`` (the next batch assembled on a worker thread while
    the current step runs).
    """

    epochs: int = 60
    batch_size: int = 128
    lr: float = 5e-4
    weight_decay: float = 1e-4
    samples: int = 8
    estimator: str = "marg"
    beta_succ: float = 300.0
    beta_margin: float = 1e-2
    beta_slip: float = 1e-2
    rate_anneal_epochs: int = 15
    warmup_epochs: int = 10
    deterministic: bool = False
    constant_z: bool = False
    grad_clip: float = 1.0
    autocast: str = "auto"
    seed: int = 0
    init_weights: str = ""
    exclude_objects: tuple[int, ...] = ()
    grippers: tuple[int, ...] = ()
    max_train_scenes: int = 0
    val_samples_seed: int = 12345
    view_subsets: str = "fixed"
    importance_weights: str = "rho"
    channels_last: bool = True
    optimizer_impl: str = "fused"
    host_sync: str = "epoch"
    prefetch: bool = True

    def __post_init__(self) -> None:
        object.__setattr__(self, "exclude_objects", tuple(int(o) for o in self.exclude_objects))
        object.__setattr__(self, "grippers", tuple(int(o) for o in self.grippers))
        if self.view_subsets not in VIEW_SUBSETS:
            raise ValueError(f"view_subsets must be one of {VIEW_SUBSETS}, got {self.view_subsets!r}")
        if self.importance_weights not in IMPORTANCE_WEIGHTS:
            raise ValueError(
                f"importance_weights must be one of {IMPORTANCE_WEIGHTS}, got {self.importance_weights!r}"
            )
        if self.estimator not in ESTIMATORS:
            raise ValueError(f"estimator must be one of {ESTIMATORS}, got {self.estimator!r}")
        if self.autocast not in AUTOCAST:
            raise ValueError(f"autocast must be one of {AUTOCAST}, got {self.autocast!r}")
        if self.optimizer_impl not in OPTIMIZER_IMPLS:
            raise ValueError(f"optimizer_impl must be one of {OPTIMIZER_IMPLS}, got {self.optimizer_impl!r}")
        if self.host_sync not in HOST_SYNC:
            raise ValueError(f"host_sync must be one of {HOST_SYNC}, got {self.host_sync!r}")
        for name in ("epochs", "batch_size", "samples"):
            if getattr(self, name) <= 0:
                raise ValueError(f"{name} must be positive, got {getattr(self, name)}")
        for name in ("rate_anneal_epochs",):
            if getattr(self, name) <= 0:
                raise ValueError(f"{name} must be positive, got {getattr(self, name)}")
        for name in ("warmup_epochs", "max_train_scenes"):
            if getattr(self, name) < 0:
                raise ValueError(f"{name} must be >= 0, got {getattr(self, name)}")
        for name in ("lr", "beta_succ", "beta_margin", "beta_slip", "grad_clip"):
            v = getattr(self, name)
            if not (v > 0 and v < float("inf")):
                raise ValueError(f"{name} must be positive and finite, got {v}")
        if self.weight_decay < 0:
            raise ValueError(f"weight_decay must be >= 0, got {self.weight_decay}")


@dataclass(frozen=True)
class FitConfig:
    """A whole training run: ``[model]`` and ``[train]`` tables of a TOML file."""

    model: ModelConfig = field(default_factory=ModelConfig)
    train: TrainConfig = field(default_factory=TrainConfig)

    def to_dict(self) -> dict[str, dict[str, object]]:
        out: dict[str, dict[str, object]] = {}
        for section in ("model", "train"):
            d = asdict(getattr(self, section))
            out[section] = {k: list(v) if isinstance(v, tuple) else v for k, v in d.items()}
        return out

    def hash(self) -> str:
        return config_hash(self.to_dict())


_SECTIONS: dict[str, type] = {"model": ModelConfig, "train": TrainConfig}


def _coerce(section: str, key: str, value: object, default: object, where: str) -> object:
    if isinstance(default, bool):
        if not isinstance(value, bool):
            raise ConfigError(f"{where}: [{section}] {key} must be a boolean, got {value!r}")
        return value
    if isinstance(default, int):
        if isinstance(value, bool) or not isinstance(value, int):
            raise ConfigError(f"{where}: [{section}] {key} must be an integer, got {value!r}")
        return value
    if isinstance(default, float):
        if isinstance(value, bool) or not isinstance(value, (int, float)):
            raise ConfigError(f"{where}: [{section}] {key} must be a number, got {value!r}")
        return float(value)
    if isinstance(default, str):
        if not isinstance(value, str):
            raise ConfigError(f"{where}: [{section}] {key} must be a string, got {value!r}")
        return value
    if isinstance(default, tuple):
        if not isinstance(value, list) or not all(
            isinstance(v, int) and not isinstance(v, bool) for v in value
        ):
            raise ConfigError(f"{where}: [{section}] {key} must be a list of integers, got {value!r}")
        return tuple(value)
    raise ConfigError(f"{where}: [{section}] {key}: unsupported type")


def fit_config_from_dict(data: dict[str, object], where: str = "<config>") -> FitConfig:
    """Builds a :class:`FitConfig`, rejecting unknown tables and keys (named with ``where``)."""
    for section in data:
        if section not in _SECTIONS:
            raise ConfigError(f"{where}: unknown table [{section}] (known: {', '.join(_SECTIONS)})")
    parts: dict[str, object] = {}
    for section, cls in _SECTIONS.items():
        table = data.get(section, {})
        if not isinstance(table, dict):
            raise ConfigError(f"{where}: [{section}] must be a table")
        parts[section] = table_to_dataclass(cls, section, table, where)
    return FitConfig(**parts)  # type: ignore[arg-type]


def table_to_dataclass(cls: type[_T], section: str, table: dict[str, Any], where: str) -> _T:
    """``cls(**table)`` with unknown keys refused and each value coerced to its default's type."""
    defaults = cls()
    known = {f.name for f in dataclasses.fields(cls)}  # type: ignore[arg-type]
    kwargs: dict[str, object] = {}
    for key, value in table.items():
        if key not in known:
            raise ConfigError(
                f"{where}: unknown key {key!r} in [{section}] (known: {', '.join(sorted(known))})"
            )
        kwargs[key] = _coerce(section, key, value, getattr(defaults, key), where)
    try:
        return cls(**kwargs)
    except ValueError as exc:
        raise ConfigError(f"{where}: [{section}] {exc}") from exc


def parse_override(text: str) -> tuple[str, str, object]:
    """``section.key=value`` with the value parsed as TOML (bare words as strings)."""
    if "=" not in text or "." not in text.split("=", 1)[0]:
        raise ConfigError(f"--set {text!r}: expected section.key=value")
    lhs, rhs = text.split("=", 1)
    section, key = lhs.strip().split(".", 1)
    try:
        value = tomllib.loads(f"v = {rhs.strip()}")["v"]
    except tomllib.TOMLDecodeError:
        value = rhs.strip()
    return section, key, value


def read_toml(path: Path) -> dict[str, Any]:
    """The TOML table of ``path``; a missing file or invalid TOML is a :class:`ConfigError` naming it."""
    try:
        return tomllib.loads(Path(path).read_text())
    except FileNotFoundError as exc:
        raise ConfigError(f"{path}: no such config file") from exc
    except tomllib.TOMLDecodeError as exc:
        raise ConfigError(f"{path}: invalid TOML: {exc}") from exc


def load_fit_config(path: Path | None, overrides: list[str] | None = None) -> FitConfig:
    """Reads a TOML training config and applies ``--set section.key=value`` overrides."""
    data: dict[str, object] = {}
    where = "<defaults>"
    if path is not None:
        where = str(path)
        data = read_toml(path)
    for text in overrides or []:
        section, key, value = parse_override(text)
        table = data.setdefault(section, {})
        if not isinstance(table, dict):
            raise ConfigError(f"{where}: [{section}] must be a table")
        table[key] = value
        where = f"{where} (with --set overrides)" if "--set" not in where else where
    return fit_config_from_dict(data, where)
