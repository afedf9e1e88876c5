"""One object on a table with the gripper and the camera ring: model, scene prior, state.

:class:`SceneModel` compiles the MJCF of one object once (per worker) and is
reused for every scene of that object: the sampled mass, friction and centre
of mass are written into the compiled model before each scene
(:meth:`SceneModel.set_physics`), so no scene depends on the ones before it.

Scene prior (section "Corpus"): :func:`obsim.physics.sample_physics` draws
``log mu_f ~ N(log 0.8, 0.3^2)``, ``log m ~ N(log 0.25, 0.5^2)`` and a centre
of mass inside the hull; :func:`obsim.physics.apply_physics` (the one owner of
the physics writes, through :meth:`SceneModel.set_physics`) writes them and
calls ``mj_setConst``. :meth:`SceneModel.drop_and_settle` drops the object
with a random yaw, a small random tilt and a random position onto the plane
and steps until it rests; it reports whether it settled and whether MuJoCo
flagged the simulation as unstable (:meth:`SceneModel.unstable`).
:meth:`SceneModel.state` fits the oriented bounding box to the true hull with
the wrench crate (``outcome_bottleneck.wrench.fit_obb``) and returns the 14-D
state of Eq. state ``(t, r, log e, log mu_f, log m, c)``, ``c`` in the box frame
(the wrench crate's convention).

Object inertia: the body's inertia is that of a uniform solid filling the
hull's axis-aligned box, scaled with the sampled mass (the displaced centre of
mass moves the inertial frame, not its principal moments).
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from typing import Any

import mujoco
import numpy as np
import numpy.typing as npt
from scipy.spatial.transform import Rotation

from obsim.config import GripperGeometry, SimConfig
from obsim.gripper import gripper_mjcf
from obsim.objects import ObjectSpec, quat_to_matrix
from obsim.physics import ObjectBody, Physics, apply_physics

FloatArray = npt.NDArray[np.float64]


def _arr(v: Any) -> str:
    return " ".join(f"{float(x):.7g}" for x in np.asarray(v).ravel())


def camera_poses(cfg: SimConfig) -> list[FloatArray]:
    """``world_from_camera`` (4x4) of the ring: camera ``i`` at angle ``2 pi i / count``.

    OpenGL convention: the camera looks along its ``-z`` axis, ``y`` is up in
    the image, ``x`` to the right.
    """
    c = cfg.camera
    target = np.array([0.0, 0.0, c.target_height_m])
    poses = []
    for i in range(c.count):
        a = 2 * math.pi * i / c.count
        pos = np.array([c.ring_radius_m * math.cos(a), c.ring_radius_m * math.sin(a), c.ring_height_m])
        f = target - pos
        f /= np.linalg.norm(f)
        x = np.cross(f, [0.0, 0.0, 1.0])
        x /= np.linalg.norm(x)
        y = np.cross(-f, x)
        t = np.eye(4)
        t[:3, 0], t[:3, 1], t[:3, 2], t[:3, 3] = x, y, -f, pos
        poses.append(t)
    return poses


def camera_intrinsics(cfg: SimConfig) -> FloatArray:
    """Pinhole matrix K (pixels; u right, v down; square pixels from MuJoCo's vertical fovy)."""
    c = cfg.camera
    fy = (c.height / 2) / math.tan(math.radians(c.fovy_deg) / 2)
    return np.array([[fy, 0.0, c.width / 2], [0.0, fy, c.height / 2], [0.0, 0.0, 1.0]])


STATE_LOG_FRICTION = 9
"""Index of ``log mu_f`` in the 14-D state ``(t, r, log e, log mu_f, log m, c)``."""


def pad_contact(grip: GripperGeometry, cfg: SimConfig) -> tuple[float, float, float] | None:
    """The pads' MJCF friction of a gripper family's corpus, ``pad_friction x (1,
    torsional_length_m, rolling_length_m)`` at the object's priority, so that every pad contact has
    friction ``max(object mu_f, pad_friction)`` (:mod:`obsim.gripper`); None without a family
    (today's pads, the object's friction governs)."""
    if cfg.gripper_family is None:
        return None
    mu = grip.pad_friction
    return mu, mu * cfg.scene.torsional_length_m, mu * cfg.scene.rolling_length_m


def effective_friction(state_log_mu: float, grip: GripperGeometry, cfg: SimConfig) -> float:
    """The sliding friction of a pad contact in the MuJoCo tier: ``max(mu_f, pad_friction)`` in a
    family's corpus, ``mu_f`` without one."""
    mu = math.exp(state_log_mu)
    return mu if cfg.gripper_family is None else max(mu, grip.pad_friction)


def analytic_state(state: FloatArray, grip: GripperGeometry, cfg: SimConfig) -> FloatArray:
    """The state the analytic tier is given: ``state`` with its friction entry (``log mu_f``,
    :data:`STATE_LOG_FRICTION`) replaced by the log of :func:`effective_friction` in a family's
    corpus; ``state`` itself without a family."""
    if cfg.gripper_family is None:
        return state
    out = np.array(state, dtype=np.float64, copy=True)
    out[STATE_LOG_FRICTION] = max(float(state[STATE_LOG_FRICTION]), math.log(grip.pad_friction))
    return out


def build_mjcf(spec: ObjectSpec, cfg: SimConfig, grip: GripperGeometry) -> tuple[str, dict[str, bytes]]:
    """The scene's MJCF text and its asset dictionary (texture PNG, visual mesh)."""
    assets: dict[str, bytes] = {"object_texture.png": spec.texture_png}
    mesh_assets = []
    if spec.visual_msh is not None:
        assets["object_visual.msh"] = spec.visual_msh
        mesh_assets.append(
            f'<mesh name="object_visual" file="object_visual.msh" scale="{_arr(spec.visual_scale)}"/>'
        )
    else:
        assert spec.visual_vertices is not None and spec.visual_faces is not None
        assert spec.visual_texcoords is not None
        # MuJoCo's texcoord origin is the bottom-left corner of the image.
        mesh_assets.append(
            f'<mesh name="object_visual" vertex="{_arr(spec.visual_vertices)}"'
            f' face="{_arr(spec.visual_faces)}"'
            f' texcoord="{_arr(spec.visual_texcoords)}"/>'
        )
    geoms = []
    for k, g in enumerate(spec.collision):
        common = (
            f'name="object_col_{k}" pos="{_arr(g.pos)}" quat="{_arr(g.quat)}" group="0" priority="1"'
            ' condim="4" friction="0.8 0.005 0.0001"'
            ' rgba="0.8 0.3 0.3 1"'
        )
        if g.kind == "box":
            geoms.append(f'<geom type="box" size="{_arr(g.size)}" {common}/>')
        elif g.kind == "cylinder":
            geoms.append(f'<geom type="cylinder" size="{_arr(g.size)}" {common}/>')
        else:
            assert g.vertices is not None
            mesh_assets.append(f'<mesh name="object_hull_{k}" vertex="{_arr(g.vertices)}"/>')
            geoms.append(f'<geom type="mesh" mesh="object_hull_{k}" {common}/>')
    e = spec.half_extents()
    inertia = [(e[1] ** 2 + e[2] ** 2) / 3, (e[0] ** 2 + e[2] ** 2) / 3, (e[0] ** 2 + e[1] ** 2) / 3]
    cameras = []
    for i, t in enumerate(camera_poses(cfg)):
        cameras.append(
            f'<camera name="cam{i}" pos="{_arr(t[:3, 3])}" xyaxes="{_arr(t[:3, 0])} {_arr(t[:3, 1])}"'
            f' fovy="{cfg.camera.fovy_deg:.7g}"/>'
        )
    grip_body, grip_act = gripper_mjcf(grip, cfg.rollout, pad_contact(grip, cfg))
    c = cfg.camera
    xml = f"""<mujoco model="obsim-{spec.name}">
  <compiler angle="radian" autolimits="true"/>
  <option timestep="{cfg.rollout.timestep_s:.7g}" integrator="implicitfast">
    <flag multiccd="enable"/>
  </option>
  <statistic extent="1" center="0 0 0.1"/>
  <visual>
    <global offwidth="{max(c.width, 640)}" offheight="{max(c.height, 480)}"/>
    <quality shadowsize="0"/>
    <map znear="0.01" zfar="4"/>
    <headlight ambient="0.35 0.35 0.35" diffuse="0.5 0.5 0.5"/>
  </visual>
  <asset>
    <texture name="object_texture" type="2d" file="object_texture.png"/>
    <material name="object_material" texture="object_texture" specular="0.2"/>
    <texture name="table_texture" type="2d" builtin="checker" rgb1="0.55 0.5 0.45" rgb2="0.45 0.42 0.38"
             width="128" height="128"/>
    <material name="table_material" texture="table_texture" texrepeat="6 6"/>
    {"".join(mesh_assets)}
  </asset>
  <worldbody>
    <light name="key" pos="0.3 -0.3 1.2" dir="-0.25 0.25 -1" directional="true" castshadow="false"
           diffuse="0.5 0.5 0.5"/>
    <geom name="table" type="plane" size="1 1 0.05" material="table_material" group="1"/>
    {"".join(cameras)}
    <body name="object" pos="0 0 0.5" simple="false">
      <freejoint name="object_free"/>
      <inertial pos="{_arr(spec.centre())}" mass="0.25" diaginertia="{_arr(0.25 * np.array(inertia))}"/>
      {"".join(geoms)}
      <geom name="object_visual" type="mesh" mesh="object_visual" material="object_material" contype="0"
            conaffinity="0" group="1" mass="0" pos="{_arr(spec.visual_pos)}" quat="{_arr(spec.visual_quat)}"/>
    </body>{grip_body}
  </worldbody>
  <actuator>{grip_act}
  </actuator>
</mujoco>"""
    return xml, assets


class SceneModel:
    """The compiled model of one object plus its data, ids and (lazily) a renderer."""

    def __init__(self, spec: ObjectSpec, cfg: SimConfig, grip: GripperGeometry) -> None:
        self.spec = spec
        self.cfg = cfg
        self.grip = grip
        xml, assets = build_mjcf(spec, cfg, grip)
        try:
            self.model = mujoco.MjModel.from_xml_string(xml, assets)
        except ValueError as e:
            raise ValueError(
                f"object '{spec.name}' ({spec.source}): MuJoCo could not compile it: {e}"
            ) from None
        self.data = mujoco.MjData(self.model)
        m = self.model
        self.object_body = m.body("object").id
        self.base_body = m.body("gripper_base").id
        self.object_geoms = np.array([m.geom(f"object_col_{k}").id for k in range(len(spec.collision))])
        self.table_geom = m.geom("table").id
        qadr = m.jnt_qposadr[m.joint("object_free").id]
        self.obj_qpos = slice(int(qadr), int(qadr) + 7)
        vadr = m.jnt_dofadr[m.joint("object_free").id]
        self.obj_qvel = slice(int(vadr), int(vadr) + 6)
        self._centre = spec.centre()
        self.object = ObjectBody(
            self.object_body,
            self.object_geoms,
            self._centre,
            m.body_inertia[self.object_body].copy() / m.body_mass[self.object_body],
        )
        self._renderer: mujoco.Renderer | None = None

    # -- physics -----------------------------------------------------------

    def set_physics(self, phys: Physics) -> None:
        """Writes the scene's physics through :func:`obsim.physics.apply_physics` (mj_setConst included)."""
        apply_physics(self.model, self.data, self.object, phys, self.cfg.scene)

    def unstable(self) -> bool:
        """Whether MuJoCo flagged the run since the last reset: any warning counter (bad qacc and the
        automatic reset it triggers, full contact or constraint buffers, ...) or a non-finite state."""
        d = self.data
        if any(int(d.warning[i].number) > 0 for i in range(len(d.warning))):
            return True
        return not (np.isfinite(d.qpos).all() and np.isfinite(d.qvel).all())

    def park_gripper(self) -> None:
        """Moves the gripper out of the scene (above every camera's view), jaws open."""
        from obsim.gripper import PARK_POS

        self.model.body_pos[self.base_body] = PARK_POS
        self.model.body_quat[self.base_body] = (1.0, 0.0, 0.0, 0.0)

    def drop_and_settle(self, rng: np.random.Generator) -> tuple[FloatArray, int, bool]:
        """Drops the object (random yaw, tilt, position) and steps until it rests.

        Returns the settled ``qpos`` of the object's free joint (7), the number
        of steps taken and whether the drop is usable: it came to rest within
        ``settle_max_steps`` and MuJoCo raised no instability. At rest: linear
        speed below ``settle_speed_tol`` and angular speed below 10 x that for
        25 consecutive steps (after at least 50 steps), or ``settle_max_steps``.
        While settling the free joint is
        damped (see below) so that rocking and rim-spinning die out.
        """
        s = self.cfg.scene
        m, d = self.model, self.data
        self.park_gripper()
        mujoco.mj_resetData(m, d)
        self._open_jaws_now(self.grip.max_opening_m / 2)
        yaw = rng.uniform(-math.pi, math.pi)
        tilt_axis = rng.uniform(-math.pi, math.pi)
        tilt = rng.uniform(0.0, s.drop_tilt_max_rad)
        rot = Rotation.from_rotvec([0, 0, yaw]) * Rotation.from_rotvec(
            [tilt * math.cos(tilt_axis), tilt * math.sin(tilt_axis), 0.0]
        )
        xy = rng.uniform(-s.drop_xy_half_range_m, s.drop_xy_half_range_m, 2)
        pts = self.spec.hull_points() @ rot.as_matrix().T
        z = s.drop_height_m - float(pts[:, 2].min())
        q = rot.as_quat()  # x, y, z, w
        d.qpos[self.obj_qpos] = [xy[0], xy[1], z, q[3], q[0], q[1], q[2]]
        mujoco.mj_forward(m, d)
        # Settling only: damping on the free joint (linear 2 m N s/m per kg, angular 0.01 N m s/rad)
        # so that rocking and spinning on a rim die out; the rollouts run undamped.
        dofs = np.arange(self.obj_qvel.start, self.obj_qvel.stop)
        m.dof_damping[dofs[:3]] = 2.0 * m.body_mass[self.object_body]
        m.dof_damping[dofs[3:]] = 0.01
        calm = 0
        steps = 0
        rested = False
        while steps < s.settle_max_steps:
            mujoco.mj_step(m, d)
            steps += 1
            v = d.qvel[self.obj_qvel]
            if (
                steps > 50
                and np.linalg.norm(v[:3]) < s.settle_speed_tol
                and np.linalg.norm(v[3:]) < 10 * s.settle_speed_tol
            ):
                calm += 1
                if calm >= 25:
                    rested = True
                    break
            else:
                calm = 0
        m.dof_damping[dofs] = 0.0
        return d.qpos[self.obj_qpos].copy(), steps, rested and not self.unstable()

    def _open_jaws_now(self, half_opening: float) -> None:
        m, d = self.model, self.data
        for name in ("finger_neg", "finger_pos"):
            d.qpos[m.jnt_qposadr[m.joint(name).id]] = half_opening
            d.ctrl[m.actuator(name).id] = half_opening

    def restore(self, object_qpos: FloatArray) -> None:
        """Resets the data to the settled object pose, everything at rest."""
        mujoco.mj_resetData(self.model, self.data)
        self.data.qpos[self.obj_qpos] = object_qpos

    def hull_world(self, object_qpos: FloatArray) -> FloatArray:
        """The true hull's points in the world frame at an object pose."""
        rot = quat_to_matrix(object_qpos[3:7])
        out: FloatArray = self.spec.hull_points() @ rot.T + object_qpos[:3]
        return out

    def state(self, object_qpos: FloatArray, phys: Physics) -> tuple[FloatArray, dict[str, Any]]:
        """The 14-D state of Eq. state with the box fitted by the wrench crate, and the fit."""
        from outcome_bottleneck import wrench

        pts = self.hull_world(object_qpos)
        box = wrench.fit_obb(pts)
        centre = np.asarray(box["center"], dtype=np.float64)
        rot = np.asarray(box["rotation"], dtype=np.float64)
        half = np.asarray(box["half_extents"], dtype=np.float64)
        rot_obj = quat_to_matrix(object_qpos[3:7])
        com_world = rot_obj @ (self._centre + np.asarray(phys.com_offset_m)) + object_qpos[:3]
        com_box = rot.T @ (com_world - centre)
        r = np.asarray(box["axis_angle"], dtype=np.float64)
        x = np.concatenate(
            [centre, r, np.log(half), [math.log(phys.friction), math.log(phys.mass_kg)], com_box]
        )
        return x, box

    # -- rendering ---------------------------------------------------------

    def renderer(self) -> mujoco.Renderer:
        """The model's offscreen renderer (created on first use)."""
        if self._renderer is None:
            c = self.cfg.camera
            self._renderer = mujoco.Renderer(self.model, height=c.height, width=c.width)
        return self._renderer

    def render_views(
        self, cameras: Sequence[int] | None = None
    ) -> tuple[npt.NDArray[np.uint8], npt.NDArray[np.float32]]:
        """RGB (V, H, W, 3) uint8 and metric depth (V, H, W) float32 of the ring.

        ``cameras``: the ring cameras to render, in that order (default: all).

        Shadows and reflections are off; the gripper (group 2) and the
        collision hull (group 0) are hidden, only the visual mesh and the table
        (group 1) are drawn. Depth is the distance along the optical axis, in
        metres (``zfar`` = 4 m where nothing is hit).
        """
        r = self.renderer()
        opt = mujoco.MjvOption()
        opt.geomgroup[:] = 0
        opt.geomgroup[1] = 1
        mujoco.mj_forward(self.model, self.data)
        cams = list(range(self.cfg.camera.count)) if cameras is None else [int(c) for c in cameras]
        v = len(cams)
        rgb = np.empty((v, self.cfg.camera.height, self.cfg.camera.width, 3), dtype=np.uint8)
        depth = np.empty((v, self.cfg.camera.height, self.cfg.camera.width), dtype=np.float32)
        for i, cam in enumerate(cams):
            r.update_scene(self.data, camera=cam, scene_option=opt)
            r.scene.flags[mujoco.mjtRndFlag.mjRND_SHADOW] = False
            r.scene.flags[mujoco.mjtRndFlag.mjRND_REFLECTION] = False
            rgb[i] = r.render()
            r.enable_depth_rendering()
            depth[i] = r.render()
            r.disable_depth_rendering()
        return rgb, depth

    def close(self) -> None:
        """Frees the renderer."""
        if self._renderer is not None:
            self._renderer.close()
            self._renderer = None
