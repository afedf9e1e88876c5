"""Generator configuration: ``configs/sim/*.toml`` read into frozen dataclasses.

Every table and key is checked: an unknown key, a missing key or an invalid
value raises :class:`ConfigError` naming the file and the dotted key, so a typo
never silently falls back to a default.
"""

from __future__ import annotations

import dataclasses
import hashlib
import json
import math
import tomllib
from dataclasses import dataclass, fields
from pathlib import Path
from typing import Any

import numpy as np
import numpy.typing as npt

from obdata.dataset import GRIPPER_DESCRIPTOR as GRIPPER_DESCRIPTOR  # re-exported: the contract's owner
from obdata.dataset import GRIPPER_DESCRIPTOR_UNITS as GRIPPER_DESCRIPTOR_UNITS
from obsim.objects import MATERIALS

FOLD_NAMES = ("train", "val", "cal", "test")
"""The dataset folds of docs/dataset.md, in order (train/validation/calibration/test)."""

DEFAULT_PAD_FRICTION = 0.1
"""The pads' sliding friction in the MJCF (:func:`obsim.gripper.gripper_mjcf`): a gripper file's
``pad_friction`` (the optional key of the wrench crate's format; this is its default)."""
GRIPPER_SAMPLING = ("cycle", "uniform")
"""``[gripper_family] sampling``: member = global scene index mod K, or drawn per scene."""


class ConfigError(ValueError):
    """A configuration file is unreadable, has an unknown key, or an invalid value."""


@dataclass(frozen=True)
class DatasetConfig:
    """Fold sizes, shard size and the base seed."""

    seed: int
    """Base seed; scene ``i`` of fold ``f`` uses ``SeedSequence([seed, f, i])``."""
    folds: dict[str, int]
    """Scenes per fold (keys: train, val, cal, test)."""
    shard_size: int
    """Scenes per shard file."""
    object_sampling: str
    """``uniform``: object drawn from the scene RNG; ``cycle``: object = scene index mod count."""
    compress: bool
    """Deflate the arrays inside the npz shards (deterministic either way)."""


@dataclass(frozen=True)
class SceneConfig:
    """Scene prior: drop region, settle criterion and the physical-parameter prior."""

    drop_xy_half_range_m: float
    drop_height_m: float
    drop_tilt_max_rad: float
    settle_max_steps: int
    settle_speed_tol: float
    material_friction: dict[str, float]
    """Median friction ``mu_f`` per contact material (:data:`obsim.objects.MATERIALS`)."""
    log_friction_std: float
    log_mass_mean: float
    log_mass_std: float
    com_fraction: float
    """Centre of mass drawn uniformly in this fraction of the hull's half-extents, inside the hull."""
    com_inset_m: float
    """The centre of mass lies at least this far inside a collision geom."""
    torsional_length_m: float
    """Torsional friction coefficient of the object's contacts = ``mu_f`` times this length."""
    rolling_length_m: float
    """Rolling friction coefficient = ``mu_f`` times this length."""
    settle_max_redraws: int
    """A scene that does not settle (or goes unstable) is redrawn from its stream at most this often."""


@dataclass(frozen=True)
class CameraConfig:
    """The camera ring of the sensor."""

    count: int
    width: int
    height: int
    fovy_deg: float
    ring_radius_m: float
    ring_height_m: float
    target_height_m: float


@dataclass(frozen=True)
class RolloutConfig:
    """The paper's lift protocol and the gripper servo gains."""

    timestep_s: float
    close_steps: int
    settle_steps: int
    lift_height_m: float
    lift_speed_m_s: float
    hold_steps: int
    success_height_m: float
    palm_kp: float
    palm_force_limit_n: float
    finger_kp: float
    finger_mass_kg: float
    penetration_tol_m: float


@dataclass(frozen=True)
class ProposalConfig:
    """Target measure rho and proposal nu on the admissible set (see :mod:`obsim.proposal`)."""

    candidates: int
    rho_mix: float
    """lambda: nu = lambda rho + (1 - lambda) f, so w = d rho / d nu <= 1 / lambda."""
    focus_share: float
    """kappa: each focused coordinate's density is (1 - kappa) + kappa 3 (2 t - 1)^2 on [0, 1]."""
    yaw_tolerance_rad: float
    """Largest yaw of the closing axis away from the fitted box's axis."""
    topdown_pitch_max_rad: float
    """Top-down family: approach tilted about the closing axis by up to this much."""
    side_tilt_max_rad: float
    """Side family: approach tilted down from horizontal by up to this much."""
    clearance_min_m: float
    """Opening minus the box's projected width across the closing axis: lower bound."""
    clearance_max_m: float
    """... and upper bound (also capped by the gripper's largest opening)."""
    palm_clearance_m: float
    """The palm stays this far from the fitted box."""
    table_clearance_m: float
    """Every gripper part stays this far above the table."""
    face_margin_m: float
    """The pad centre stays this far inside the box face along the pad width."""
    height_margin_m: float
    """The pad centre stays this far inside the box's vertical extent."""


@dataclass(frozen=True)
class GripperFamilyConfig:
    """The optional ``[gripper_family]`` table: K grippers, member 0 the ``gripper`` file, members
    1..K-1 drawn uniformly in the ranges (:func:`family_members`)."""

    members: int
    """K >= 2."""
    seed: int
    """Member k >= 1 is drawn from ``default_rng(SeedSequence([seed, 7, k]))``."""
    sampling: str
    """``cycle``: member = global scene index mod K; ``uniform``: drawn per scene from
    ``default_rng(SeedSequence([dataset.seed, fold_index, scene_index, 19]))``."""
    ranges: dict[str, tuple[float, float]]
    """``[min, max]`` per :data:`GRIPPER_DESCRIPTOR` component, in that order."""

    def lows(self) -> list[float]:
        """The ranges' lower bounds in descriptor order."""
        return [self.ranges[n][0] for n in GRIPPER_DESCRIPTOR]

    def highs(self) -> list[float]:
        """The ranges' upper bounds in descriptor order."""
        return [self.ranges[n][1] for n in GRIPPER_DESCRIPTOR]


@dataclass(frozen=True)
class SimConfig:
    """The whole generator configuration."""

    dataset: DatasetConfig
    scene: SceneConfig
    camera: CameraConfig
    rollout: RolloutConfig
    proposal: ProposalConfig
    gripper_path: str
    """Path of the gripper TOML shared with the wrench crate (relative paths: to the repository root)."""
    source: str = ""
    """The file this configuration was read from (not part of the hash)."""
    gripper_family: GripperFamilyConfig | None = None
    """The optional ``[gripper_family]`` table; None: every scene uses the ``gripper`` file."""

    def to_dict(self) -> dict[str, Any]:
        """Plain-dict form (written to the manifest); without a family exactly what it was before
        the table existed, so the configuration hash of such a corpus is unchanged."""
        out = dataclasses.asdict(self)
        out.pop("source")
        if self.gripper_family is None:
            out.pop("gripper_family")
        else:
            fam = out["gripper_family"]
            fam["ranges"] = {k: list(v) for k, v in fam["ranges"].items()}
        return out

    def hash(self) -> str:
        """sha256 of the canonical JSON of :meth:`to_dict`."""
        text = json.dumps(self.to_dict(), sort_keys=True, separators=(",", ":"))
        return hashlib.sha256(text.encode()).hexdigest()


_SECTIONS: dict[str, type[Any]] = {
    "scene": SceneConfig,
    "camera": CameraConfig,
    "rollout": RolloutConfig,
    "proposal": ProposalConfig,
}


def repository_root() -> Path:
    """The repository root (three levels above this package's ``src``)."""
    return Path(__file__).resolve().parents[4]


def _check_number(path: str, key: str, value: Any, kind: type) -> Any:
    if kind is bool:
        if not isinstance(value, bool):
            raise ConfigError(f"{path}: key '{key}' must be a boolean, got {value!r}")
        return value
    if kind is int:
        if isinstance(value, bool) or not isinstance(value, int):
            raise ConfigError(f"{path}: key '{key}' must be an integer, got {value!r}")
        return value
    if kind is float:
        if isinstance(value, bool) or not isinstance(value, (int, float)) or not math.isfinite(value):
            raise ConfigError(f"{path}: key '{key}' must be a finite number, got {value!r}")
        return float(value)
    if kind is str:
        if not isinstance(value, str):
            raise ConfigError(f"{path}: key '{key}' must be a string, got {value!r}")
        return value
    raise ConfigError(f"{path}: key '{key}' has an unsupported type")


def _check_table(path: str, name: str, table: Any, keys: Any) -> None:
    """``table`` is a table holding exactly ``keys`` (unknown and missing keys named ``name.key``)."""
    if not isinstance(table, dict):
        raise ConfigError(f"{path}: '{name}' must be a table")
    for key in table:
        if key not in keys:
            raise ConfigError(f"{path}: unknown key '{name}.{key}' (known: {', '.join(sorted(keys))})")
    for key in keys:
        if key not in table:
            raise ConfigError(f"{path}: missing key '{name}.{key}'")


def _read_float_table(path: str, name: str, table: Any, keys: tuple[str, ...]) -> dict[str, float]:
    """A table with exactly the keys ``keys``, each a finite number."""
    _check_table(path, name, table, keys)
    return {key: _check_number(path, f"{name}.{key}", table[key], float) for key in keys}


def _read_section(path: str, name: str, table: Any, cls: type[Any]) -> Any:
    known = {f.name: f for f in fields(cls)}
    _check_table(path, name, table, known)
    values: dict[str, Any] = {}
    for key, f in known.items():
        kind = {"int": int, "float": float, "bool": bool, "str": str}.get(str(f.type))
        if str(f.type) == "dict[str, float]":
            values[key] = _read_float_table(path, f"{name}.{key}", table[key], MATERIALS)
        elif kind is None:
            values[key] = table[key]
        else:
            values[key] = _check_number(path, f"{name}.{key}", table[key], kind)
    return cls(**values)


def _validate(path: str, cfg: SimConfig) -> None:
    def need(ok: bool, key: str, why: str) -> None:
        if not ok:
            raise ConfigError(f"{path}: invalid value of '{key}': {why}")

    d = cfg.dataset
    need(d.shard_size >= 1, "dataset.shard_size", "must be >= 1")
    need(d.object_sampling in ("uniform", "cycle"), "dataset.object_sampling", "must be 'uniform' or 'cycle'")
    need(d.seed >= 0, "dataset.seed", "must be >= 0")
    for name, n in d.folds.items():
        need(n >= 0, f"dataset.folds.{name}", "must be >= 0")
    s = cfg.scene
    for key in ("drop_height_m", "settle_speed_tol", "log_friction_std", "log_mass_std"):
        need(getattr(s, key) > 0, f"scene.{key}", "must be > 0")
    for material, mu in s.material_friction.items():
        need(mu > 0, f"scene.material_friction.{material}", "must be > 0")
    need(s.settle_max_steps >= 1, "scene.settle_max_steps", "must be >= 1")
    need(0 <= s.com_fraction <= 1, "scene.com_fraction", "must be in [0, 1]")
    for key in ("com_inset_m", "torsional_length_m", "rolling_length_m"):
        need(getattr(s, key) >= 0, f"scene.{key}", "must be >= 0")
    need(s.settle_max_redraws >= 0, "scene.settle_max_redraws", "must be >= 0")
    need(s.drop_xy_half_range_m >= 0, "scene.drop_xy_half_range_m", "must be >= 0")
    c = cfg.camera
    need(c.count >= 1, "camera.count", "must be >= 1")
    need(8 <= c.width <= 1024 and 8 <= c.height <= 1024, "camera.width", "sizes must be in [8, 1024]")
    need(1 < c.fovy_deg < 170, "camera.fovy_deg", "must be in (1, 170)")
    need(c.ring_radius_m > 0, "camera.ring_radius_m", "must be > 0")
    r = cfg.rollout
    need(0 < r.timestep_s <= 0.01, "rollout.timestep_s", "must be in (0, 0.01]")
    for key in ("close_steps", "hold_steps"):
        need(getattr(r, key) >= 1, f"rollout.{key}", "must be >= 1")
    need(r.settle_steps >= 0, "rollout.settle_steps", "must be >= 0")
    for key in (
        "lift_height_m",
        "lift_speed_m_s",
        "palm_kp",
        "palm_force_limit_n",
        "finger_kp",
        "finger_mass_kg",
    ):
        need(getattr(r, key) > 0, f"rollout.{key}", "must be > 0")
    need(
        0 < r.success_height_m <= r.lift_height_m, "rollout.success_height_m", "must be in (0, lift_height_m]"
    )
    p = cfg.proposal
    need(1 <= p.candidates <= 32, "proposal.candidates", "must be in [1, 32] (LatentMsg holds 32)")
    need(0 < p.rho_mix <= 1, "proposal.rho_mix", "must be in (0, 1] (w <= 1 / rho_mix)")
    need(0 <= p.focus_share <= 1, "proposal.focus_share", "must be in [0, 1]")
    need(0 <= p.yaw_tolerance_rad < math.pi / 4, "proposal.yaw_tolerance_rad", "must be in [0, pi/4)")
    need(0 <= p.topdown_pitch_max_rad < math.pi / 2, "proposal.topdown_pitch_max_rad", "must be in [0, pi/2)")
    need(0 <= p.side_tilt_max_rad < math.pi / 2, "proposal.side_tilt_max_rad", "must be in [0, pi/2)")
    need(p.clearance_min_m > 0, "proposal.clearance_min_m", "must be > 0")
    need(p.clearance_max_m > p.clearance_min_m, "proposal.clearance_max_m", "must exceed clearance_min_m")
    for key in ("palm_clearance_m", "table_clearance_m", "face_margin_m", "height_margin_m"):
        need(getattr(p, key) >= 0, f"proposal.{key}", "must be >= 0")


def load_config(path: str | Path) -> SimConfig:
    """Reads and validates a generator configuration file.

    Raises :class:`ConfigError` naming the file and the key for an unreadable
    file, invalid TOML, an unknown or missing key, or an out-of-range value.
    """
    p = Path(path)
    spath = str(p)
    try:
        raw = tomllib.loads(p.read_text())
    except FileNotFoundError:
        raise ConfigError(f"{spath}: configuration file not found") from None
    except OSError as e:
        raise ConfigError(f"{spath}: cannot read configuration: {e}") from None
    except tomllib.TOMLDecodeError as e:
        raise ConfigError(f"{spath}: invalid TOML: {e}") from None
    allowed = {"dataset", "gripper", *_SECTIONS}
    optional = {"gripper_family"}
    for key in raw:
        if key not in allowed | optional:
            known = ", ".join(sorted(allowed | optional))
            raise ConfigError(f"{spath}: unknown key '{key}' (known: {known})")
    for key in allowed:
        if key not in raw:
            raise ConfigError(f"{spath}: missing table or key '{key}'")
    ds = raw["dataset"]
    _check_table(spath, "dataset", ds, {"seed", "folds", "shard_size", "object_sampling", "compress"})
    folds_raw = ds["folds"]
    if not isinstance(folds_raw, dict):
        raise ConfigError(f"{spath}: 'dataset.folds' must be a table")
    for key in folds_raw:
        if key not in FOLD_NAMES:
            raise ConfigError(f"{spath}: unknown key 'dataset.folds.{key}' (known: {', '.join(FOLD_NAMES)})")
    folds = {
        name: _check_number(spath, f"dataset.folds.{name}", folds_raw.get(name, 0), int)
        for name in FOLD_NAMES
    }
    dataset = DatasetConfig(
        seed=_check_number(spath, "dataset.seed", ds["seed"], int),
        folds=folds,
        shard_size=_check_number(spath, "dataset.shard_size", ds["shard_size"], int),
        object_sampling=_check_number(spath, "dataset.object_sampling", ds["object_sampling"], str),
        compress=_check_number(spath, "dataset.compress", ds["compress"], bool),
    )
    sections = {name: _read_section(spath, name, raw[name], cls) for name, cls in _SECTIONS.items()}
    gripper = _check_number(spath, "gripper", raw["gripper"], str)
    family = _read_family(spath, raw["gripper_family"]) if "gripper_family" in raw else None
    cfg = SimConfig(dataset=dataset, gripper_path=gripper, source=spath, gripper_family=family, **sections)
    _validate(spath, cfg)
    if family is not None:
        _check_member_zero(spath, cfg, family)
    return cfg


def _read_family(path: str, table: Any) -> GripperFamilyConfig:
    """The ``[gripper_family]`` table: every key required, unknown keys refused, ranges checked."""
    name = "gripper_family"
    _check_table(path, name, table, ("members", "seed", "sampling", *GRIPPER_DESCRIPTOR))
    members = _check_number(path, f"{name}.members", table["members"], int)
    seed = _check_number(path, f"{name}.seed", table["seed"], int)
    sampling = _check_number(path, f"{name}.sampling", table["sampling"], str)

    def need(ok: bool, key: str, why: str) -> None:
        if not ok:
            raise ConfigError(f"{path}: invalid value of '{name}.{key}': {why}")

    need(2 <= members <= 1000, "members", f"must be in [2, 1000], got {members}")
    need(seed >= 0, "seed", "must be >= 0")
    need(sampling in GRIPPER_SAMPLING, "sampling", f"must be 'cycle' or 'uniform', got {sampling!r}")
    ranges: dict[str, tuple[float, float]] = {}
    for comp in GRIPPER_DESCRIPTOR:
        v = table[comp]
        need(isinstance(v, list) and len(v) == 2, comp, f"must be [min, max], got {v!r}")
        lo = _check_number(path, f"{name}.{comp}[0]", v[0], float)
        hi = _check_number(path, f"{name}.{comp}[1]", v[1], float)
        need(0 < lo <= hi, comp, f"need 0 < min <= max, got [{lo}, {hi}]")
        ranges[comp] = (lo, hi)
    need(
        ranges["finger_depth_m"][0] >= ranges["pad_height_m"][1] / 2,
        "finger_depth_m",
        "its min must be at least half the largest pad_height_m (the wrench crate requires "
        "jaw_depth_m >= pad_half_height_m)",
    )
    return GripperFamilyConfig(members=members, seed=seed, sampling=sampling, ranges=ranges)


def _check_member_zero(path: str, cfg: SimConfig, family: GripperFamilyConfig) -> None:
    """Member 0 is the ``gripper`` file: each of its descriptor values inside the family's range."""
    g = load_gripper_geometry(resolve_gripper_path(cfg)).descriptor()
    for comp, value in zip(GRIPPER_DESCRIPTOR, g, strict=True):
        lo, hi = family.ranges[comp]
        if not lo <= value <= hi:
            raise ConfigError(
                f"{path}: invalid value of 'gripper_family.{comp}': the gripper file {cfg.gripper_path} "
                f"(member 0) has {comp} = {value:g}, outside [{lo:g}, {hi:g}]"
            )


def resolve_gripper_path(cfg: SimConfig) -> Path:
    """Absolute path of the configuration's gripper TOML (relative paths from the repository root)."""
    p = Path(cfg.gripper_path)
    return p if p.is_absolute() else repository_root() / p


@dataclass(frozen=True)
class GripperGeometry:
    """The ``[gripper]`` and ``[lift]`` tables of ``configs/gripper.toml`` that the MuJoCo gripper uses."""

    max_opening_m: float
    pad_half_width_m: float
    pad_half_height_m: float
    jaw_depth_m: float
    finger_thickness_m: float
    max_grip_force_n: float
    pad_friction: float = DEFAULT_PAD_FRICTION
    """The pads' sliding friction coefficient (not in the wrench crate's file: the MJCF's pads)."""

    def descriptor(self) -> npt.NDArray[np.float64]:
        """The gripper descriptor g (:data:`GRIPPER_DESCRIPTOR`), float64 (6,)."""
        return np.array(
            [
                self.max_opening_m,
                2 * self.pad_half_width_m,
                2 * self.pad_half_height_m,
                self.jaw_depth_m,
                self.max_grip_force_n,
                self.pad_friction,
            ],
            dtype=np.float64,
        )

    @classmethod
    def from_descriptor(cls, g: Any, base: GripperGeometry) -> GripperGeometry:
        """The gripper of descriptor ``g`` (6 values, :data:`GRIPPER_DESCRIPTOR`), the fields g does
        not hold (``finger_thickness_m``) from ``base``."""
        v = [float(x) for x in np.asarray(g, dtype=np.float64).ravel()]
        if len(v) != len(GRIPPER_DESCRIPTOR):
            raise ValueError(f"a gripper descriptor has {len(GRIPPER_DESCRIPTOR)} values, got {len(v)}")
        return cls(
            max_opening_m=v[0],
            pad_half_width_m=v[1] / 2,
            pad_half_height_m=v[2] / 2,
            jaw_depth_m=v[3],
            finger_thickness_m=base.finger_thickness_m,
            max_grip_force_n=v[4],
            pad_friction=v[5],
        )


def load_gripper_geometry(path: str | Path, pad_friction: float | None = None) -> GripperGeometry:
    """The finger geometry of the gripper file shared with the wrench crate, read by the crate's own
    parser (``outcome_bottleneck.wrench.Gripper.load``: every key required and checked, unknown
    tables and keys refused), so that the simulator and the analytic tier cannot read one file two
    ways. A file the crate refuses raises :class:`ConfigError` with its message (file and field).
    ``pad_friction``: the pads' friction if given, else the file's (the optional ``[gripper]
    pad_friction``, default 0.1, the MJCF pads')."""
    from outcome_bottleneck import wrench

    try:
        g = wrench.Gripper.load(Path(path)).to_dict()
    except wrench.WrenchError as e:
        raise ConfigError(str(e)) from None
    names = [f.name for f in fields(GripperGeometry) if f.name != "pad_friction"]
    mu = float(g["pad_friction"]) if pad_friction is None else float(pad_friction)
    return GripperGeometry(**{n: float(g[n]) for n in names}, pad_friction=mu)
