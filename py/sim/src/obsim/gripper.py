"""The free-floating parallel-jaw gripper of the simulation tier (MJCF fragment).

The finger geometry comes from ``configs/gripper.toml``, the file the wrench
crate reads, so that both tiers grasp with the same fingers. Gripper frame (the
action of Eq. action is ``world_from_gripper`` plus the opening ``w``): origin
at the midpoint between the pad surfaces, ``x`` the closing axis, ``y`` along
the pad width, ``z`` the approach direction (palm towards fingertips).

Bodies: ``gripper_base`` is a jointless child of the world whose pose
(``model.body_pos`` / ``body_quat``) is set to the grasp pose before each
rollout; ``palm`` hangs from it on three slide joints along the gripper axes
(``gripper_x/y/z``, position servos ``palm_kp`` with force limit
``palm_force_limit_n``, gravity compensated); each finger slides along its
closing direction (joint value = distance of the pad surface from the centre,
``0 .. max_opening_m / 2``) under a position servo ``finger_kp`` whose force
is limited to ``max_grip_force_n / 2`` per finger (the gripper file bounds
the total grip force of both jaws). Pads are boxes
``finger_thickness x 2 pad_half_width x 2 pad_half_height``; the finger link
behind each pad is set back 2 mm so that only the pads touch; the palm is a
slab ``finger_thickness`` thick behind ``jaw_depth_m``. All gripper geoms are
in geom group 2, which the sensor renders hide.

Pad friction. Without ``pad_contact`` (a corpus of one gripper) the pads carry friction ``0.1
0.005 0.0001`` at priority 0, below the object geoms' priority 1, so the object's friction governs
every pad contact (the pads' own is never used). With ``pad_contact = (sliding, torsional,
rolling)`` (a gripper family, :mod:`obsim.family`) the pads carry that friction at priority 1,
the object's: MuJoCo then takes the element-wise maximum of the two geoms' friction, so a contact's
sliding friction is ``max(object mu_f, pad friction)`` (and its torsional and rolling ones the same
maximum times the scene's lengths, when ``pad_contact`` is built from them).
"""

from __future__ import annotations

from obsim.config import GripperGeometry, RolloutConfig

GRIPPER_GEOMS = ("palm", "pad_neg", "link_neg", "pad_pos", "link_pos")
"""Names of the gripper's collision geoms."""
PAD_GEOMS = ("pad_neg", "pad_pos")
"""The two pads (the geoms that hold the object)."""
PALM_JOINTS = ("gripper_x", "gripper_y", "gripper_z")
FINGER_JOINTS = ("finger_neg", "finger_pos")
PARK_POS = (0.0, 0.0, 3.0)
"""Where the gripper waits (out of every camera's view) while the object settles."""


PALM_EXTRA_HALF_WIDTH_M = 0.01
"""The palm is this much wider than the pads on each side along the pad width (gripper y)."""


def palm_geometry(g: GripperGeometry) -> tuple[float, float, float]:
    """The palm slab as the admissible set sees it: (distance of its centre behind the pad centre
    along the approach, half-size along the pad width y, half-thickness along the approach)."""
    th = g.finger_thickness_m
    return g.jaw_depth_m + th / 2, g.pad_half_width_m + PALM_EXTRA_HALF_WIDTH_M, th / 2


def _f(*v: float) -> str:
    return " ".join(f"{x:.6g}" for x in v)


def gripper_mjcf(
    g: GripperGeometry, r: RolloutConfig, pad_contact: tuple[float, float, float] | None = None
) -> tuple[str, str]:
    """Returns the (worldbody, actuator) MJCF fragments of the gripper; ``pad_contact``: the
    pads' (sliding, torsional, rolling) friction at the object's priority (module docstring)."""
    if pad_contact is None:
        pad_attr = 'friction="0.1 0.005 0.0001"'
    else:
        pad_attr = f'friction="{_f(*pad_contact)}" priority="1"'

    th, hw, hh, depth = g.finger_thickness_m, g.pad_half_width_m, g.pad_half_height_m, g.jaw_depth_m
    half_open = g.max_opening_m / 2
    grip = g.max_grip_force_n / 2
    palm_half_x = half_open + th + 0.004
    link_half_z = max((depth - hh) / 2, 1e-4)
    link_z = -(depth + hh) / 2
    palm_damping = 2.0 * (r.palm_kp * 0.6) ** 0.5
    fingers = []
    for name, sign in (("neg", -1.0), ("pos", 1.0)):
        fingers.append(
            f"""
        <body name="finger_{name}" gravcomp="1">
          <joint name="finger_{name}" type="slide" axis="{_f(sign, 0, 0)}" range="0 {half_open:.6g}"
                 damping="100"/>
          <inertial pos="{_f(sign * th, 0, link_z)}" mass="{r.finger_mass_kg:.6g}"
                    diaginertia="1e-5 1e-5 1e-5"/>
          <geom name="pad_{name}" type="box" pos="{_f(sign * th / 2, 0, 0)}" size="{_f(th / 2, hw, hh)}"
                group="2" rgba="0.2 0.2 0.2 1" {pad_attr} condim="4"/>
          <geom name="link_{name}" type="box" pos="{_f(sign * (th / 2 + 0.002), 0, link_z)}"
                size="{_f(th / 2, hw, link_half_z)}" group="2" rgba="0.5 0.5 0.5 1"
                friction="0.1 0.005 0.0001"/>
        </body>"""
        )
    body = f"""
    <body name="gripper_base" pos="{_f(*PARK_POS)}">
      <body name="palm" gravcomp="1">
        <joint name="gripper_x" type="slide" axis="1 0 0" damping="{palm_damping:.6g}"/>
        <joint name="gripper_y" type="slide" axis="0 1 0" damping="{palm_damping:.6g}"/>
        <joint name="gripper_z" type="slide" axis="0 0 1" damping="{palm_damping:.6g}"/>
        <inertial pos="{_f(0, 0, -depth - th / 2)}" mass="0.5" diaginertia="1e-3 1e-3 1e-3"/>
        <geom name="palm" type="box" pos="{_f(0, 0, -depth - th / 2)}"
              size="{_f(palm_half_x, hw + PALM_EXTRA_HALF_WIDTH_M, th / 2)}"
              group="2" rgba="0.3 0.3 0.35 1" friction="0.1 0.005 0.0001"/>{"".join(fingers)}
      </body>
    </body>"""
    f_palm = r.palm_force_limit_n
    actuators = f"""
    <position name="gripper_x" joint="gripper_x" kp="{r.palm_kp:.6g}" forcerange="{_f(-f_palm, f_palm)}"/>
    <position name="gripper_y" joint="gripper_y" kp="{r.palm_kp:.6g}" forcerange="{_f(-f_palm, f_palm)}"/>
    <position name="gripper_z" joint="gripper_z" kp="{r.palm_kp:.6g}" forcerange="{_f(-f_palm, f_palm)}"/>
    <position name="finger_neg" joint="finger_neg" kp="{r.finger_kp:.6g}" forcerange="{_f(-grip, grip)}"
              ctrlrange="0 {half_open:.6g}"/>
    <position name="finger_pos" joint="finger_pos" kp="{r.finger_kp:.6g}" forcerange="{_f(-grip, grip)}"
              ctrlrange="0 {half_open:.6g}"/>"""
    return body, actuators
