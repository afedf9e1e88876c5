"""Scene physics: the one place that draws and writes an object's hidden physical parameters.

Paper, "Corpus, Architecture, and Training": friction ``log mu_f ~ N(log 0.8,
0.3^2)``, mass ``log m ~ N(log 0.25, 0.5^2)`` and a centre of mass displaced
*inside the hull*, "so scenes that render identically grasp differently".
Deliberate deviation (docs/sim.md, "Hidden physics"): the friction median is
that of the object's contact material, ``log mu_f ~ N(log
material_friction[material], log_friction_std^2)``; with every material at 0.8
(configs/sim/paper.toml) it is the paper's prior.

:func:`sample_physics` draws them (in this order, from the scene's generator):
``log mu_f``, ``log m``, then the centre of mass by rejection from the box
``centre +- com_fraction * half_extents`` (object frame), batches of
:data:`COM_BATCH` uniform points, the first one inside the collision geoms by
at least ``com_inset_m``. The number of draws per batch is fixed, so the
draws after it do not depend on which point was accepted.

:func:`apply_physics` writes them into a compiled model (mass, inertia,
centre of mass; sliding friction ``mu_f``, torsional ``mu_f *
torsional_length_m``, rolling ``mu_f * rolling_length_m`` on every object
geom) and then calls ``mujoco.mj_setConst``, which recomputes every
mass-derived constant and the body's inertial frame. The object body is
compiled with ``simple="false"`` (:func:`obsim.scene.build_mjcf`): without it
MuJoCo ignores a moved ``body_ipos`` on bodies compiled with
``body_sameframe`` (the centre of mass exactly at the frame origin) and
``mj_setConst`` refuses the model. Every caller (the generator, the closed
loop, E4's simulator Jacobians, the tests) goes through this module.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import TYPE_CHECKING

import mujoco
import numpy as np
import numpy.typing as npt
from scipy.spatial import ConvexHull

from obsim.objects import ObjectSpec, quat_to_matrix

if TYPE_CHECKING:
    from obsim.config import SceneConfig, SimConfig

FloatArray = npt.NDArray[np.float64]

COM_BATCH = 64
"""Uniform points per rejection batch of the centre-of-mass draw."""
COM_MAX_BATCHES = 16
"""Batches tried before the draw fails (an object whose hull misses its own range)."""


class PhysicsError(ValueError):
    """The centre-of-mass range of an object holds no point inside its hull."""


@dataclass(frozen=True)
class Physics:
    """Sampled physical parameters of one scene."""

    friction: float
    mass_kg: float
    com_offset_m: tuple[float, float, float]
    """Centre of mass minus the hull's box centre, object frame."""


def inside_hull(spec: ObjectSpec, points: FloatArray, inset_m: float = 0.0) -> npt.NDArray[np.bool_]:
    """Whether each point (object frame, (n, 3)) lies inside some collision geom by ``inset_m``."""
    pts = np.atleast_2d(np.asarray(points, dtype=np.float64))
    inside = np.zeros(len(pts), dtype=bool)
    for g in spec.collision:
        local = (pts - np.asarray(g.pos)) @ quat_to_matrix(g.quat)
        if g.kind == "box":
            ok = np.all(np.abs(local) <= np.asarray(g.size) - inset_m, axis=1)
        elif g.kind == "cylinder":
            r, h = g.size
            ok = (np.hypot(local[:, 0], local[:, 1]) <= r - inset_m) & (np.abs(local[:, 2]) <= h - inset_m)
        else:
            assert g.vertices is not None
            eq = ConvexHull(np.asarray(g.vertices, dtype=np.float64)).equations
            ok = np.all(local @ eq[:, :3].T + eq[:, 3] <= -inset_m, axis=1)
        inside |= ok
    return inside


def com_range(spec: ObjectSpec, scene: SceneConfig) -> tuple[FloatArray, FloatArray]:
    """The box the centre of mass is drawn from: (centre, half-sizes), object frame."""
    return spec.centre(), scene.com_fraction * spec.half_extents()


def sample_com_offset(spec: ObjectSpec, scene: SceneConfig, rng: np.random.Generator) -> FloatArray:
    """A centre-of-mass offset from the box centre, uniform on the range inside the hull."""
    centre, half = com_range(spec, scene)
    for _ in range(COM_MAX_BATCHES):
        cand = centre + rng.uniform(-1.0, 1.0, (COM_BATCH, 3)) * half
        ok = np.flatnonzero(inside_hull(spec, cand, scene.com_inset_m))
        if len(ok):
            out: FloatArray = cand[ok[0]] - centre
            return out
    raise PhysicsError(
        f"object '{spec.name}': no centre of mass inside the hull within com_fraction "
        f"{scene.com_fraction} of its half-extents (inset {scene.com_inset_m} m)"
    )


def sample_physics(cfg: SimConfig, spec: ObjectSpec, rng: np.random.Generator) -> Physics:
    """Draws friction, mass and centre of mass from the scene prior (module docstring)."""
    scene = cfg.scene
    median = scene.material_friction[spec.material]
    friction = math.exp(math.log(median) + scene.log_friction_std * rng.standard_normal())
    mass = math.exp(scene.log_mass_mean + scene.log_mass_std * rng.standard_normal())
    off = sample_com_offset(spec, scene, rng)
    return Physics(friction, mass, (float(off[0]), float(off[1]), float(off[2])))


@dataclass(frozen=True)
class ObjectBody:
    """Where an object's physics lives in a compiled model."""

    body: int
    geoms: npt.NDArray[np.int64]
    centre: FloatArray
    """The hull's box centre (object frame); the centre of mass is ``centre + com_offset``."""
    inertia_per_kg: FloatArray
    """Principal moments of the unit-mass body (kg m^2 per kg)."""


def apply_physics(
    model: mujoco.MjModel, data: mujoco.MjData, obj: ObjectBody, phys: Physics, scene: SceneConfig
) -> None:
    """Writes mass, inertia, centre of mass and friction into ``model``, then ``mj_setConst``."""
    b = obj.body
    model.body_mass[b] = phys.mass_kg
    model.body_inertia[b] = obj.inertia_per_kg * phys.mass_kg
    model.body_ipos[b] = obj.centre + np.asarray(phys.com_offset_m)
    model.geom_friction[obj.geoms, 0] = phys.friction
    model.geom_friction[obj.geoms, 1] = phys.friction * scene.torsional_length_m
    model.geom_friction[obj.geoms, 2] = phys.friction * scene.rolling_length_m
    mujoco.mj_setConst(model, data)
