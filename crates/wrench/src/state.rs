//! The 14-D object state of Eq. state and the 7-D grasp action of Eq. action.
//!
//! State `x = (t, r, log e, log mu_f, log m, c)`: box centre `t` (world,
//! metres), box orientation `r` (axis-angle, world from box), log half-extents
//! `log e` of the fitted box, log friction coefficient, log mass (kg) and the
//! centre of mass `c` **in the box frame** (metres from the box centre), so
//! that a rigid motion of the state moves the centre of mass with the box.
//!
//! Action `a = (t_a, r_a, w)`: grasp centre `t_a` (world, the midpoint between
//! the two pads), grasp orientation `r_a` (axis-angle, world from gripper) and
//! opening `w` (metres). Gripper frame: `x` is the closing axis (the pads sit
//! at `-w/2` and `+w/2` along it), `y` runs along the pad width, `z` is the
//! approach direction (from the palm towards the fingertips).

use crate::error::Error;
use parry3d_f64::math::{Pose, Rotation, Vector};

/// Length of the state vector of Eq. state.
pub const STATE_DIM: usize = 14;
/// Length of the action vector of Eq. action.
pub const ACTION_DIM: usize = 7;

/// A validated object state: the fitted box and its physical parameters.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ObjectState {
    /// World from box.
    pub world_from_box: Pose,
    /// Box half-extents in metres, all positive.
    pub half_extents_m: [f64; 3],
    /// Coulomb friction coefficient, positive.
    pub friction: f64,
    /// Mass in kilograms, positive.
    pub mass_kg: f64,
    /// Centre of mass in the box frame, metres.
    pub com_box_m: [f64; 3],
}

impl ObjectState {
    /// Validates raw physical parameters (not their logarithms).
    pub fn new(
        world_from_box: Pose,
        half_extents_m: [f64; 3],
        friction: f64,
        mass_kg: f64,
        com_box_m: [f64; 3],
    ) -> Result<Self, Error> {
        for (axis, &value) in half_extents_m.iter().enumerate() {
            if !(value.is_finite() && value > 0.0) {
                return Err(Error::NonPositiveExtent { axis, value });
            }
        }
        if !(friction.is_finite() && friction > 0.0) {
            return Err(Error::NonPositiveFriction { value: friction });
        }
        if !(mass_kg.is_finite() && mass_kg > 0.0) {
            return Err(Error::NonPositiveMass { value_kg: mass_kg });
        }
        let t = world_from_box.translation;
        let q = world_from_box.rotation;
        let pose_ok = [t.x, t.y, t.z, q.x, q.y, q.z, q.w].iter().all(|v| v.is_finite());
        if !pose_ok {
            return Err(Error::NonFiniteState { index: 0, value: f64::NAN });
        }
        for (i, &value) in com_box_m.iter().enumerate() {
            if !value.is_finite() {
                return Err(Error::NonFiniteState { index: 11 + i, value });
            }
        }
        Ok(Self { world_from_box, half_extents_m, friction, mass_kg, com_box_m })
    }

    /// Reads the 14-vector of Eq. state.
    pub fn from_vector(x: &[f64]) -> Result<Self, Error> {
        if x.len() != STATE_DIM {
            return Err(Error::ShapeMismatch { what: "state length", expected: STATE_DIM, found: x.len() });
        }
        for (index, &value) in x.iter().enumerate() {
            if !value.is_finite() {
                return Err(Error::NonFiniteState { index, value });
            }
        }
        let pose = Pose::from_parts(Vector::new(x[0], x[1], x[2]), rotation_from_axis_angle([x[3], x[4], x[5]]));
        Self::new(pose, [x[6].exp(), x[7].exp(), x[8].exp()], x[9].exp(), x[10].exp(), [x[11], x[12], x[13]])
    }

    /// Writes the 14-vector of Eq. state (rotation on the principal branch).
    pub fn to_vector(&self) -> [f64; STATE_DIM] {
        let t = self.world_from_box.translation;
        let r = self.world_from_box.rotation.to_scaled_axis();
        let e = self.half_extents_m;
        let c = self.com_box_m;
        [
            t.x,
            t.y,
            t.z,
            r.x,
            r.y,
            r.z,
            e[0].ln(),
            e[1].ln(),
            e[2].ln(),
            self.friction.ln(),
            self.mass_kg.ln(),
            c[0],
            c[1],
            c[2],
        ]
    }

    /// Centre of mass in world coordinates.
    pub fn com_world(&self) -> Vector {
        self.world_from_box.transform_point(Vector::new(self.com_box_m[0], self.com_box_m[1], self.com_box_m[2]))
    }
}

/// A validated grasp: pose of the gripper frame and opening.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct GraspAction {
    /// World from gripper (origin at the midpoint between the pads).
    pub world_from_gripper: Pose,
    /// Opening in metres, non-negative.
    pub width_m: f64,
}

impl GraspAction {
    /// Validates a grasp pose and opening.
    pub fn new(world_from_gripper: Pose, width_m: f64) -> Result<Self, Error> {
        if !width_m.is_finite() {
            return Err(Error::NonFiniteAction { index: 6, value: width_m });
        }
        if width_m < 0.0 {
            return Err(Error::NegativeWidth { width_m });
        }
        Ok(Self { world_from_gripper, width_m })
    }

    /// Reads the 7-vector of Eq. action.
    pub fn from_vector(a: &[f64]) -> Result<Self, Error> {
        if a.len() != ACTION_DIM {
            return Err(Error::ShapeMismatch { what: "action length", expected: ACTION_DIM, found: a.len() });
        }
        for (index, &value) in a.iter().enumerate() {
            if !value.is_finite() {
                return Err(Error::NonFiniteAction { index, value });
            }
        }
        let pose = Pose::from_parts(Vector::new(a[0], a[1], a[2]), rotation_from_axis_angle([a[3], a[4], a[5]]));
        Self::new(pose, a[6])
    }

    /// Writes the 7-vector of Eq. action.
    pub fn to_vector(&self) -> [f64; ACTION_DIM] {
        let t = self.world_from_gripper.translation;
        let r = self.world_from_gripper.rotation.to_scaled_axis();
        [t.x, t.y, t.z, r.x, r.y, r.z, self.width_m]
    }
}

/// The rotation `exp([r]x)` of an axis-angle vector (angle = norm, radians).
pub fn rotation_from_axis_angle(r: [f64; 3]) -> Rotation {
    Rotation::from_scaled_axis(Vector::new(r[0], r[1], r[2]))
}
