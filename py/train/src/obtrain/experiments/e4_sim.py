"""E4 on the MuJoCo corpus: the simulator's outcome-invariant subspace, measured by rollouts.

For one settled scene (rebuilt by ``obsim``'s :meth:`SceneGenerator.settle` from the
corpus seed, so the object pose and physics are the dataset's to float64), the state
``x`` of Eq. state is perturbed along each *perturbable* basis direction ``e_j`` by
``+-h`` and the probe grasps are rolled out again (``GraspExecutor.rollout``; MuJoCo is
deterministic, so the same input gives the same rollout). The measured outcome of a
probe is a pair of continuous quantities from the rollout, ``(height_m, slip_m)``: the
object's height at the end of the hold relative to the unperturbed settled height (the
rollout's ``lift_m`` re-referenced, so a probe that misses does not respond to ``t_z``)
and the slip (the success indicator is binary and its finite difference is 0 or 1/h; it
is not used). Rollouts MuJoCo flags unstable are counted (``unstable_rollouts``).
Central differences give the measured Jacobian ``J_sim`` (2 P x |S|); its
numerical null space (crate ``rank_kernel`` at relative tolerance ``rel_tol``) is the
measured outcome-invariant subspace, compared by principal angles (crate
``principal_angles``) with the analytic ``ker J_N`` of the same probes
(``AnalyticProbeMap``, crate ``identifiability``) restricted to the same coordinates
(the kernel of ``J_N[:, S]``, by the same ``rank_kernel`` and tolerance 1e-6).

Perturbable coordinates ``S`` (11 of 14): box centre ``t`` (the object is translated),
box axis-angle ``r`` (the object is rotated about the box centre by
``R(r + dr) R(r)^T``), ``log mu_f`` (the object's geom friction), ``log m`` (mass and
inertia scaled) and the centre of mass ``c`` in the box frame (the body's inertial
position). The box extents ``log e`` cannot be changed in the compiled MuJoCo model
without rescaling the object's collision mesh, so they are not perturbed and both
subspaces are taken within the 11 coordinates. The realised state of every perturbed
pose is recomputed (``SceneModel.state``) and its largest deviation from the intended
``x + h e_j`` is reported (``state_error_max``).
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import numpy.typing as npt
from scipy.spatial.transform import Rotation

import outcome_bottleneck.wrench as wrench

F64 = npt.NDArray[np.float64]

STATE_NAMES = (
    "t_x", "t_y", "t_z", "r_x", "r_y", "r_z", "log_e_x", "log_e_y", "log_e_z",
    "log_mu_f", "log_m", "c_x", "c_y", "c_z",
)  # fmt: skip
PERTURBABLE = (0, 1, 2, 3, 4, 5, 9, 10, 11, 12, 13)
"""Indices of the state coordinates the simulator can be moved along (not the extents 6-8)."""
OUTCOMES = ("height_m", "slip_m")
ANALYTIC_REL_TOL = 1e-6


@dataclass(frozen=True)
class SimIdentConfig:
    """Settings of the measured subspace (``[eval]`` keys ``ident_sim_*``)."""

    scenes_per_object: int = 2
    probes: int = 4
    step: float = 1e-3
    rel_tol: float = 1e-2

    @staticmethod
    def from_extra(extra: dict[str, Any]) -> SimIdentConfig:
        return SimIdentConfig(
            scenes_per_object=int(extra.get("ident_sim_scenes_per_object", 2)),
            probes=int(extra.get("ident_sim_probes", 4)),
            step=float(extra.get("ident_sim_step", 1e-3)),
            rel_tol=float(extra.get("ident_sim_rel_tol", 1e-2)),
        )


def measured_null_space(
    outcome: Callable[[F64], F64], x: F64, coords: tuple[int, ...], step: float, rel_tol: float
) -> dict[str, Any]:
    """Central-difference Jacobian of ``outcome`` (state -> outcome vector) at ``x`` along the
    basis directions ``coords`` (step ``step``), its rank and null space (crate ``rank_kernel``
    at ``rel_tol``), the null space embedded in the full state (columns outside ``coords`` 0)."""
    cols = []
    for j in coords:
        e = np.zeros_like(x)
        e[j] = step
        cols.append((outcome(x + e) - outcome(x - e)) / (2.0 * step))
    jac = np.stack(cols, axis=1)
    rk = wrench.rank_kernel(jac, rel_tol)
    kern = np.asarray(rk["kernel"], dtype=np.float64)
    full = np.zeros((x.size, kern.shape[1]))
    full[list(coords)] = kern
    return {
        "jacobian": jac,
        "rank": int(rk["rank"]),
        "singular_values": np.asarray(rk["singular_values"], dtype=np.float64),
        "kernel": full,
    }


def restricted_kernel(jac: F64, coords: tuple[int, ...], rel_tol: float, dim: int) -> tuple[int, F64]:
    """Rank and kernel of ``jac[:, coords]`` (crate ``rank_kernel``), embedded in ``dim`` coordinates."""
    rk = wrench.rank_kernel(np.ascontiguousarray(jac[:, list(coords)]), rel_tol)
    kern = np.asarray(rk["kernel"], dtype=np.float64)
    full = np.zeros((dim, kern.shape[1]))
    full[list(coords)] = kern
    return int(rk["rank"]), full


def subspace_angles_deg(a: F64, b: F64) -> list[float] | None:
    """Principal angles (degrees, ascending; crate ``principal_angles``), None if either is empty."""
    if a.shape[1] == 0 or b.shape[1] == 0:
        return None
    return [float(v) for v in np.degrees(np.asarray(wrench.principal_angles(a, b)))]


def _box_symmetries() -> list[F64]:
    """The 24 proper signed permutation matrices (the box's relabellings of its axes)."""
    import itertools

    out = []
    for perm in itertools.permutations(range(3)):
        for signs in itertools.product((1.0, -1.0), repeat=3):
            m = np.zeros((3, 3))
            m[list(perm), range(3)] = signs
            if np.linalg.det(m) > 0:
                out.append(m)
    return out


BOX_SYMMETRIES = _box_symmetries()


def state_error(realised: F64, intended: F64) -> float:
    """Largest deviation of a realised state from the intended one over the perturbable
    coordinates, modulo the box fit's axis relabelling: the fit may return the same box with
    its axes permuted or flipped, so the rotation is compared as the angle (rad) of
    ``R_int^T R_real P`` and ``c`` as ``P^T c_int``, minimised over the 24 relabellings P."""
    r_int = Rotation.from_rotvec(intended[3:6]).as_matrix()
    r_real = Rotation.from_rotvec(realised[3:6]).as_matrix()
    best = math.inf
    for p in BOX_SYMMETRIES:
        ang = float(Rotation.from_matrix(r_int.T @ r_real @ p.T).magnitude())
        dc = float(np.max(np.abs(realised[11:14] - p.T @ intended[11:14])))
        best = min(best, max(ang, dc))
    other = np.abs(realised[[0, 1, 2, 9, 10]] - intended[[0, 1, 2, 9, 10]])
    return max(best, float(other.max()))


class PerturbedScene:
    """Moves a settled scene's object and physics to a nearby state and rolls out probes."""

    def __init__(self, settled: Any) -> None:
        from obsim.objects import quat_to_matrix

        self.s = settled
        self.sm = settled.model
        self.ex = settled.executor
        self.x0 = np.asarray(settled.state, dtype=np.float64)
        q = np.asarray(settled.qpos, dtype=np.float64)
        self.p0 = q[:3].copy()
        self.r_obj0 = quat_to_matrix(q[3:7])
        self.r_box0 = Rotation.from_rotvec(self.x0[3:6]).as_matrix()
        self.centre = np.asarray(self.sm.spec.centre(), dtype=np.float64)
        self.state_error_max = 0.0
        self.unstable = 0

    def configure(self, x: F64) -> tuple[F64, Any]:
        """Object ``qpos`` and physics realising the perturbable coordinates of ``x`` (written
        into the model); the realised state's deviation from ``x`` updates ``state_error_max``."""
        from obsim.physics import Physics

        c0 = self.x0[:3]
        r_box = Rotation.from_rotvec(x[3:6]).as_matrix()
        d_rot = r_box @ self.r_box0.T
        r_obj = d_rot @ self.r_obj0
        p = c0 + d_rot @ (self.p0 - c0) + (x[:3] - c0)
        com_world = r_box @ x[11:14] + x[:3]
        offset = r_obj.T @ (com_world - p) - self.centre
        phys = Physics(math.exp(float(x[9])), math.exp(float(x[10])), (offset[0], offset[1], offset[2]))
        qw = Rotation.from_matrix(r_obj).as_quat()
        qpos = np.concatenate([p, [qw[3], qw[0], qw[1], qw[2]]])
        self.sm.set_physics(phys)
        realised, _ = self.sm.state(qpos, phys)
        self.state_error_max = max(self.state_error_max, state_error(np.asarray(realised), x))
        return qpos, phys

    def outcomes(self, x: F64, probes: F64) -> F64:
        """``(height_m, slip_m)`` of every probe at state ``x`` (2 P), probe-major: the object's
        height at the end of the hold relative to the *unperturbed* settled height (the rollout's
        ``lift_m`` plus the perturbed start height minus the settled one), and the rollout's slip."""
        qpos, _ = self.configure(x)
        out = []
        for a in probes:
            r = self.ex.rollout(qpos, a)
            self.unstable += int(self.diverged())
            out.extend([r.lift_m + float(qpos[2]) - float(self.p0[2]), r.slip_m])
        return np.asarray(out, dtype=np.float64)

    def diverged(self) -> bool:
        """Whether MuJoCo flagged the last rollout unstable (:meth:`obsim.scene.SceneModel.unstable`:
        it then resets the state and goes on, so the rollout's outcome is not the physics' answer)."""
        return bool(self.sm.unstable())

    def close(self) -> None:
        self.sm.set_physics(self.s.physics)


def sim_config_from_manifest(manifest: dict[str, Any]) -> Any:
    """The generator's :class:`SimConfig` from a dataset manifest's ``config`` (its hash checked)."""
    from obsim import config as oc

    c = manifest["config"]
    cfg = oc.SimConfig(
        dataset=oc.DatasetConfig(**c["dataset"]),
        scene=oc.SceneConfig(**c["scene"]),
        camera=oc.CameraConfig(**c["camera"]),
        rollout=oc.RolloutConfig(**c["rollout"]),
        proposal=oc.ProposalConfig(**c["proposal"]),
        gripper_path=c["gripper_path"],
    )
    if cfg.hash() != manifest.get("config_hash"):
        raise ValueError("the manifest's config does not reproduce its config_hash")
    return cfg


def measure_scene(
    gen: Any,
    fold_index: int,
    scene_index: int,
    global_index: int,
    probes: F64,
    grip: Any,
    cfg: SimIdentConfig,
) -> dict[str, Any]:
    """Measured and analytic subspaces of one scene with the given probe actions (P, 7)."""
    t0 = time.perf_counter()
    settled = gen.settle(fold_index, scene_index, global_index)
    ps = PerturbedScene(settled)
    x0 = ps.x0
    try:
        qpos0, _ = ps.configure(x0)
        base_res = []
        for a in probes:
            base_res.append(ps.ex.rollout(qpos0, a))
            ps.unstable += int(ps.diverged())
        meas = measured_null_space(lambda x: ps.outcomes(x, probes), x0, PERTURBABLE, cfg.step, cfg.rel_tol)
        jac = meas["jacobian"]
    finally:
        ps.close()
    pm = wrench.AnalyticProbeMap(grip, np.ascontiguousarray(probes, dtype=np.float64))
    ana = wrench.identifiability(pm, x0)
    ana_rank, ana_kern = restricted_kernel(
        np.asarray(ana["jacobian"], dtype=np.float64), PERTURBABLE, ANALYTIC_REL_TOL, x0.size
    )
    angles = subspace_angles_deg(meas["kernel"], ana_kern)
    return {
        "object_id": int(settled.object_id),
        "scene": int(scene_index),
        "n_probes": int(probes.shape[0]),
        "state": x0,
        "base_success": [int(r.success) for r in base_res],
        "base_lift_m": [r.lift_m for r in base_res],
        "base_slip_m": [r.slip_m for r in base_res],
        "measured_rank": meas["rank"],
        "measured_kernel_dim": int(meas["kernel"].shape[1]),
        "measured_singular_values": meas["singular_values"].tolist(),
        "jacobian": jac,
        "analytic_rank_full": int(ana["rank"]),
        "analytic_kernel_dim_full": int(np.asarray(ana["kernel"]).shape[1]),
        "analytic_rank": ana_rank,
        "analytic_kernel_dim": int(ana_kern.shape[1]),
        "angles_deg": angles,
        "max_angle_deg": None if angles is None else max(angles),
        "rollouts": int(probes.shape[0] * (1 + 2 * len(PERTURBABLE))),
        "state_error_max": ps.state_error_max,
        "unstable_rollouts": ps.unstable,
        "seconds": time.perf_counter() - t0,
        "measured_kernel": meas["kernel"],
        "analytic_kernel": ana_kern,
    }


def corpus_measurement(data: Path, ds: Any, cfg: SimIdentConfig) -> dict[str, Any]:
    """The measured subspace on the first ``scenes_per_object`` test scenes of every object,
    with each scene's first ``probes`` executable candidates (dataset order) as the probes."""
    from obsim.config import FOLD_NAMES
    from obsim.generate import SceneGenerator

    t0 = time.perf_counter()
    sim_cfg = sim_config_from_manifest(ds.manifest)
    corpus = str(ds.manifest["corpus"])
    gen = SceneGenerator(corpus, sim_cfg)
    fold = ds.folds["test"]
    fold_index = FOLD_NAMES.index("test")
    offset = sum(sim_cfg.dataset.folds[f] for f in FOLD_NAMES[:fold_index])
    rows = []
    try:
        for obj in sorted({int(o) for o in fold.object_id}):
            picked = 0
            for i in np.flatnonzero(fold.object_id == obj):
                ex = np.flatnonzero(fold.executable[i])
                if ex.size == 0 or picked >= cfg.scenes_per_object:
                    continue
                probes = fold.actions[i][ex[: cfg.probes]].astype(np.float64)
                row = measure_scene(gen, fold_index, int(i), offset + int(i), probes, gen.wrench_gripper, cfg)
                row["dataset_state_diff"] = float(
                    np.max(np.abs(fold.state[i].astype(np.float64) - row["state"]))
                )
                row["probe_candidates"] = ex[: cfg.probes].tolist()
                row["dataset_slip_m"] = fold.slip[i][ex[: cfg.probes]].astype(np.float64).tolist()
                row["dataset_success"] = fold.success[i][ex[: cfg.probes]].astype(int).tolist()
                rows.append(row)
                picked += 1
    finally:
        gen.close()
    return {"rows": rows, "seconds": time.perf_counter() - t0}
