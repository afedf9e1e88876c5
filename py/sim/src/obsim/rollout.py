"""Grasp rollouts of the simulation tier and the kinematic executability check.

Protocol (section "A Two-Tier Physics Stack"), with the defaults of
``configs/sim/paper.toml``: the gripper is placed at the grasp pose of Eq.
action with the jaws open to ``w``; the jaws close for ``close_steps`` (300)
steps of ``timestep_s`` (2 ms), contacts settle for ``settle_steps`` (100), the
palm lifts ``lift_height_m`` (0.12 m) along world ``+z`` at ``lift_speed_m_s``
(0.15 m/s) and holds for ``hold_steps`` (400). Success (the paper's rule): at
the end of the hold the object's origin is at least ``success_height_m``
(0.05 m) above its settled height. Recorded beside it: whether both pads
touch the object once the jaws have closed and settled (``jaws_on_object``),
and whether MuJoCo flagged the rollout as unstable (``unstable``: a warning
such as bad accelerations and the automatic reset they trigger, or a
non-finite state; :meth:`obsim.scene.SceneModel.unstable`). Slip: the realised drop of the object
relative to the palm during the hold, ``max(0, dz_start - dz_end)`` with
``dz = z_object - z_palm``, in metres.

Executability (:func:`executable`): at the pre-grasp pose, jaws open to ``w``,
no gripper geom penetrates the table or the object deeper than
``penetration_tol_m``, and ``0 < w <= max_opening_m``. Non-executable grasps are
not rolled out (``success = 0``, ``slip = 0``).
"""

from __future__ import annotations

from dataclasses import dataclass

import mujoco
import numpy as np
import numpy.typing as npt
from scipy.spatial.transform import Rotation

from obsim.gripper import FINGER_JOINTS, GRIPPER_GEOMS, PAD_GEOMS, PALM_JOINTS
from obsim.scene import SceneModel

FloatArray = npt.NDArray[np.float64]


@dataclass(frozen=True)
class RolloutResult:
    """Outcome of one grasp."""

    executable: bool
    success: bool
    slip_m: float
    lift_m: float
    """Object height gain at the end of the hold (0 when not executable)."""
    jaws_on_object: bool = False
    """At the pre-grasp pose the object lies between the jaws: each pad's face, swept along the
    closing axis, meets the true hull within the opening (:meth:`GraspExecutor.jaws_on_object`)."""
    pads_closed_on_object: bool = False
    """Both pads touch the object once the jaws have closed and settled (False when not executable)."""
    unstable: bool = False
    """MuJoCo flagged the rollout (warnings or a non-finite state)."""


class GraspExecutor:
    """Executes grasps on a :class:`SceneModel` whose object has settled."""

    def __init__(self, scene: SceneModel) -> None:
        self.scene = scene
        m = scene.model
        self.gripper_geoms = {m.geom(n).id for n in GRIPPER_GEOMS}
        self.pads = [m.geom(n).id for n in PAD_GEOMS]
        self.palm_act = [m.actuator(n).id for n in PALM_JOINTS]
        self.finger_act = [m.actuator(n).id for n in FINGER_JOINTS]
        self.finger_qpos = [int(m.jnt_qposadr[m.joint(n).id]) for n in FINGER_JOINTS]
        self.palm_body = m.body("palm").id
        self.obstacles = {scene.table_geom, *(int(g) for g in scene.object_geoms)}
        self.object_geoms = {int(g) for g in scene.object_geoms}

    def _place(self, object_qpos: FloatArray, action: FloatArray) -> npt.NDArray[np.float64]:
        """Resets to the settled scene with the gripper at the action's pose; returns world_from_gripper R."""
        s = self.scene
        s.restore(object_qpos)
        rot = Rotation.from_rotvec(action[3:6])
        q = rot.as_quat()
        s.model.body_pos[s.base_body] = action[:3]
        s.model.body_quat[s.base_body] = (q[3], q[0], q[1], q[2])
        half = 0.5 * float(action[6])
        d = s.data
        for adr in self.finger_qpos:
            d.qpos[adr] = half
        for a in self.finger_act:
            d.ctrl[a] = half
        for a in self.palm_act:
            d.ctrl[a] = 0.0
        mujoco.mj_forward(s.model, d)
        out: FloatArray = rot.as_matrix()
        return out

    def executable(self, object_qpos: FloatArray, action: FloatArray) -> bool:
        """The kinematic check at the pre-grasp pose (see the module docstring)."""
        w = float(action[6])
        if not (0.0 < w <= self.scene.grip.max_opening_m + 1e-9):
            return False
        self._place(object_qpos, action)
        d = self.scene.data
        tol = self.scene.cfg.rollout.penetration_tol_m
        for i in range(d.ncon):
            c = d.contact[i]
            g1, g2 = int(c.geom1), int(c.geom2)
            pair = (g1 in self.gripper_geoms and g2 in self.obstacles) or (
                g2 in self.gripper_geoms and g1 in self.obstacles
            )
            if pair and c.dist < -tol:
                return False
        return True

    def _pads_touch(self) -> bool:
        d = self.scene.data
        touched = [False, False]
        for i in range(d.ncon):
            c = d.contact[i]
            g1, g2 = int(c.geom1), int(c.geom2)
            for k, pad in enumerate(self.pads):
                if (g1 == pad and g2 in self.object_geoms) or (g2 == pad and g1 in self.object_geoms):
                    touched[k] = True
        return touched[0] and touched[1]

    def rollout(self, object_qpos: FloatArray, action: FloatArray) -> RolloutResult:
        """Checks executability and, if it passes, runs the lift protocol."""
        if not self.executable(object_qpos, action):
            return RolloutResult(False, False, 0.0, 0.0)
        s = self.scene
        m, d = s.model, s.data
        r = s.cfg.rollout
        jaws = self.jaws_on_object(object_qpos, action)
        rot = self._place(object_qpos, action)
        z_obj0 = float(object_qpos[2])
        obj_z = s.obj_qpos.start + 2
        for a in self.finger_act:
            d.ctrl[a] = 0.0
        mujoco.mj_step(m, d, nstep=r.close_steps + r.settle_steps)
        mujoco.mj_forward(m, d)
        closed_on = self._pads_touch()
        lift_steps = round(r.lift_height_m / r.lift_speed_m_s / r.timestep_s)
        up_gripper = rot.T @ np.array([0.0, 0.0, 1.0])
        for k in range(1, lift_steps + 1):
            h = min(r.lift_height_m, r.lift_speed_m_s * k * r.timestep_s)
            d.ctrl[self.palm_act] = h * up_gripper
            mujoco.mj_step(m, d)
        d.ctrl[self.palm_act] = r.lift_height_m * up_gripper
        dz_start = float(d.qpos[obj_z]) - float(d.xpos[self.palm_body][2])
        mujoco.mj_step(m, d, nstep=r.hold_steps)
        mujoco.mj_forward(m, d)
        dz_end = float(d.qpos[obj_z]) - float(d.xpos[self.palm_body][2])
        lift = float(d.qpos[obj_z]) - z_obj0
        unstable = s.unstable()
        if not np.isfinite(lift):
            lift = 0.0
        success = bool(lift >= r.success_height_m) and not unstable
        slip = max(0.0, dz_start - dz_end) if np.isfinite(dz_start - dz_end) else 0.0
        return RolloutResult(True, success, slip, lift, jaws, closed_on, unstable)

    def jaws_on_object(self, object_qpos: FloatArray, action: FloatArray) -> bool:
        """Whether, at the pre-grasp pose, the object lies between the jaws: for each pad, a ray
        along the closing axis (towards the other pad) from at least one point of a 3 x 3 grid over
        the pad face meets one of the object's collision geoms within the opening plus a pad."""
        s = self.scene
        rot = self._place(object_qpos, action)
        m, d = s.model, s.data
        groups = np.zeros(6, dtype=np.uint8)
        groups[0] = 1  # the true hull (group 0) only: not the table (1) or the gripper (2)
        reach = float(action[6]) + 2 * s.grip.finger_thickness_m
        geom = np.zeros(1, dtype=np.int32)
        hw, hh = s.grip.pad_half_width_m, s.grip.pad_half_height_m
        grid = [(u * hw, v * hh) for u in (-1.0, 0.0, 1.0) for v in (-1.0, 0.0, 1.0)]
        for pad, sign in zip(self.pads, (1.0, -1.0), strict=True):
            direction = sign * rot[:, 0]
            hit = False
            for gy, gz in grid:
                start = d.geom_xpos[pad] + gy * rot[:, 1] + gz * rot[:, 2]
                dist = mujoco.mj_ray(m, d, start, direction, groups, 1, -1, geom)
                if 0 <= dist <= reach and int(geom[0]) in self.object_geoms:
                    hit = True
                    break
            if not hit:
                return False
        return True

    def close_jaws(self, object_qpos: FloatArray, action: FloatArray) -> tuple[bool, bool, bool]:
        """Executability, :meth:`jaws_on_object`, and whether both pads touch the object after the
        jaws close and settle (no lift): the cheap part of :meth:`rollout`."""
        if not self.executable(object_qpos, action):
            return False, False, False
        jaws = self.jaws_on_object(object_qpos, action)
        s = self.scene
        r = s.cfg.rollout
        self._place(object_qpos, action)
        for a in self.finger_act:
            s.data.ctrl[a] = 0.0
        mujoco.mj_step(s.model, s.data, nstep=r.close_steps + r.settle_steps)
        mujoco.mj_forward(s.model, s.data)
        return True, jaws, self._pads_touch()
