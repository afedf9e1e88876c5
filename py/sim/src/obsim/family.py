"""A corpus over a family of parallel-jaw grippers (issue 19): the members and their files.

``[gripper_family]`` in a sim config (:class:`obsim.config.GripperFamilyConfig`) describes K
grippers by a ``[min, max]`` range per component of the descriptor g
(:data:`obdata.dataset.GRIPPER_DESCRIPTOR`: opening, pad width, pad height, finger depth, grip force,
pad friction). Member 0 is the configuration's ``gripper`` file itself (its g inside the ranges,
checked by :func:`obsim.config.load_config`, pad friction
:data:`obsim.config.DEFAULT_PAD_FRICTION`); member ``k >= 1`` draws its six components, in
descriptor order, each uniform in its range from ``default_rng(SeedSequence([seed, 7, k]))``,
rounds lengths to 0.01 mm and the force and friction to 1e-3 (so the MJCF's ``%.6g`` numbers are the
file's exactly) and clips them back into the range. The other fields (finger thickness, contact
patch, lift) are the ``gripper`` file's.

Each member is written as a gripper file of the wrench crate's format (:func:`member_toml`,
``DIR/grippers/member-K.toml`` in a corpus folder) and read back by the crate's own parser for
both tiers: ``wrench.Gripper.load`` for the analytic tier and
:func:`obsim.config.load_gripper_geometry` for the MuJoCo hand. The crate refuses unknown keys, so
the pad friction is not in the file (a comment records it); it lives in the manifest's
``gripper_family.members`` and on the MJCF's pad geoms.

Which member a scene uses (:func:`scene_member`): ``cycle``: global scene index mod K (the same
index the object cycle uses); ``uniform``: ``integers(K)`` of ``default_rng(SeedSequence([dataset
seed, fold_index, scene_index, 19]))``, a stream of its own, so the scene's stream (object,
physics, drop, candidates) draws what it draws without a family.
"""

from __future__ import annotations

import math
import os
from pathlib import Path
from typing import Any

import numpy as np

from obsim.config import (
    GRIPPER_DESCRIPTOR,
    ConfigError,
    GripperFamilyConfig,
    GripperGeometry,
    SimConfig,
    load_gripper_geometry,
    resolve_gripper_path,
)

MEMBER_STREAM = 7
"""Member k >= 1 of a family: ``SeedSequence([family seed, MEMBER_STREAM, k])``."""
SCENE_MEMBER_STREAM = 19
"""``uniform`` sampling: ``SeedSequence([dataset seed, fold, scene, SCENE_MEMBER_STREAM])``."""
ROUND_DIGITS = (5, 5, 5, 5, 3, 3)
"""Decimal digits each drawn component is rounded to (lengths: 0.01 mm; force, friction: 1e-3)."""


def member_file(directory: str | Path, k: int) -> Path:
    """Where member ``k``'s gripper file lives in a folder (``DIR/grippers/member-K.toml``)."""
    return Path(directory) / f"member-{k}.toml"


def family_members(cfg: SimConfig) -> list[GripperGeometry]:
    """The K members of the configuration's family (member 0 the ``gripper`` file); ValueError
    without a family."""
    fam = cfg.gripper_family
    if fam is None:
        raise ValueError("the configuration has no [gripper_family]")
    base = load_gripper_geometry(resolve_gripper_path(cfg))
    return [base] + [draw_member(fam, k, base) for k in range(1, fam.members)]


def draw_member(fam: GripperFamilyConfig, k: int, base: GripperGeometry) -> GripperGeometry:
    """Member ``k >= 1``: each component uniform in its range, in descriptor order (module doc)."""
    rng = np.random.default_rng(np.random.SeedSequence([fam.seed, MEMBER_STREAM, k]))
    g = []
    for name, digits in zip(GRIPPER_DESCRIPTOR, ROUND_DIGITS, strict=True):
        lo, hi = fam.ranges[name]
        g.append(min(max(round(float(rng.uniform(lo, hi)), digits), lo), hi))
    return GripperGeometry.from_descriptor(g, base)


def _num(v: float) -> str:
    text = repr(float(v))
    if not math.isfinite(v):
        raise ValueError(f"non-finite gripper value {v}")
    return text


def member_toml(cfg: SimConfig, k: int, g: GripperGeometry) -> str:
    """Member ``k``'s gripper file (the format of configs/gripper.toml): ``[gripper]`` from ``g``,
    name and the ``[contact]`` / ``[lift]`` tables from the configuration's ``gripper`` file."""
    from outcome_bottleneck import wrench

    base = wrench.Gripper.load(str(resolve_gripper_path(cfg))).to_dict()
    name = str(base["name"]) if k == 0 else f"{base['name']}-family-{k}"
    return "\n".join(
        [
            f"# Member {k} of a gripper family ([gripper_family] of the sim config, obsim.family);",
            "# written by obsim generate, read by the wrench crate's parser for both tiers.",
            "# pad_friction: the MJCF pads' sliding friction (the contact takes max(object mu, it)).",
            "",
            "[gripper]",
            f"name = {json_str(name)}",
            f"max_opening_m = {_num(g.max_opening_m)}",
            f"pad_half_width_m = {_num(g.pad_half_width_m)}",
            f"pad_half_height_m = {_num(g.pad_half_height_m)}",
            f"jaw_depth_m = {_num(g.jaw_depth_m)}",
            f"finger_thickness_m = {_num(g.finger_thickness_m)}",
            f"max_grip_force_n = {_num(g.max_grip_force_n)}",
            f"pad_friction = {_num(g.pad_friction)}",
            "",
            "[contact]",
            f"patch_rows = {int(base['patch_rows'])}",
            f"patch_cols = {int(base['patch_cols'])}",
            f"pad_compliance_m = {_num(float(base['pad_compliance_m']))}",
            "",
            "[lift]",
            f"lift_height_m = {_num(float(base['lift_height_m']))}",
            f"gravity_m_s2 = {_num(float(base['gravity_m_s2']))}",
            "",
        ]
    )


def json_str(s: str) -> str:
    """A TOML basic string (JSON's escaping is valid TOML)."""
    from obdata import jsonfloat

    return jsonfloat.dumps(s)


def write_member_files(cfg: SimConfig, directory: str | Path) -> list[Path]:
    """Writes every member's gripper file into ``directory`` (atomically) and returns the paths.
    A file already there with other bytes (the ``gripper`` file changed since) is a ConfigError."""
    d = Path(directory)
    d.mkdir(parents=True, exist_ok=True)
    paths = []
    for k, g in enumerate(family_members(cfg)):
        text = member_toml(cfg, k, g)
        p = member_file(d, k)
        if p.exists():
            if p.read_text() != text:
                raise ConfigError(
                    f"{p}: holds another gripper than member {k} of this configuration (did the "
                    f"gripper file {cfg.gripper_path} change?); use another --out or remove it"
                )
        else:
            tmp = p.with_name(f"{p.name}.tmp-{os.getpid()}")
            tmp.write_text(text)
            os.replace(tmp, p)
        paths.append(p)
    return paths


def load_member(cfg: SimConfig, path: str | Path, g: GripperGeometry) -> tuple[GripperGeometry, Any]:
    """Member file ``path`` read by the wrench crate's parser for both tiers: (the MuJoCo geometry,
    with ``g``'s pad friction, and the analytic tier's ``wrench.Gripper``). The file must describe
    ``g`` (ConfigError otherwise)."""
    from outcome_bottleneck import wrench

    geom = load_gripper_geometry(path, pad_friction=g.pad_friction)
    if geom != g:
        raise ConfigError(f"{path}: describes {geom}, not the family member {g}")
    return geom, wrench.Gripper.load(str(path))


def scene_member(cfg: SimConfig, fold_index: int, scene_index: int, global_index: int) -> int:
    """The family member of scene (fold, index); 0 without a family (module docstring)."""
    fam = cfg.gripper_family
    if fam is None:
        return 0
    if fam.sampling == "cycle":
        return global_index % fam.members
    seq = np.random.SeedSequence([cfg.dataset.seed, fold_index, scene_index, SCENE_MEMBER_STREAM])
    return int(np.random.default_rng(seq).integers(fam.members))


def manifest_entry(cfg: SimConfig, members: list[GripperGeometry], files: list[str]) -> dict[str, Any]:
    """The manifest's ``gripper_family`` (docs/dataset.md)."""
    fam = cfg.gripper_family
    assert fam is not None
    from obsim.config import GRIPPER_DESCRIPTOR_UNITS

    return {
        "names": list(GRIPPER_DESCRIPTOR),
        "units": list(GRIPPER_DESCRIPTOR_UNITS),
        "min": fam.lows(),
        "max": fam.highs(),
        "members": [[float(x) for x in g.descriptor()] for g in members],
        "sampling": fam.sampling,
        "seed": fam.seed,
        "files": files,
        "effective_friction": "max(object mu_f, pad_friction)",
    }


__all__ = [
    "MEMBER_STREAM",
    "SCENE_MEMBER_STREAM",
    "draw_member",
    "family_members",
    "load_member",
    "manifest_entry",
    "member_file",
    "member_toml",
    "scene_member",
    "write_member_files",
]
