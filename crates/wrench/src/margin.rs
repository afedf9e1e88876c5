//! The analytic margin `m_box(x, a)`, the analytic success call and the
//! quasi-static slip estimate.

use crate::contact::{GraspContacts, Miss, grasp_contacts};
use crate::error::Error;
use crate::gripper::GripperConfig;
use crate::quality::{N_DIRECTIONS, gravity_epsilon, min_of, support_function};
use crate::state::{ACTION_DIM, GraspAction, ObjectState, STATE_DIM};
use crate::wrench_space::{contact_bases, gravity_wrench};

/// The analytic labels of one grasp that touches the box.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct GraspLabel {
    /// `m_box(x, a)`: support-function epsilon of the wrench set (per unit
    /// total normal force; torques divided by `L`), dimensionless.
    pub margin: f64,
    /// `min_u (F h(u) + <w_g, u>) / (m g)`: the gravity-resistance epsilon in
    /// units of the object's weight. Its sign is the analytic success call.
    pub success_logit: f64,
    /// Quasi-static slip estimate, metres: `lift_height * clamp(-success_logit, 0, 1)`.
    pub slip_m: f64,
    /// Number of patch contacts.
    pub contact_count: usize,
}

impl GraspLabel {
    /// The analytic success call: gravity is resisted within the grip-force bound.
    pub fn success(&self) -> bool {
        self.success_logit > 0.0
    }

    /// The labels of the empty wrench set `{0}` (the convention the probe map
    /// uses for a miss): margin 0, success logit -1, slip = lift height.
    pub fn no_contact(gripper: &GripperConfig) -> Self {
        Self { margin: 0.0, success_logit: -1.0, slip_m: gripper.lift_height_m, contact_count: 0 }
    }
}

/// Outcome of evaluating one grasp.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum GraspEvaluation {
    /// The jaws touch the box.
    Grasp(GraspLabel),
    /// The typed miss (no number is attached).
    Miss(Miss),
}

impl GraspEvaluation {
    /// The label, or `None` for a miss.
    pub fn label(&self) -> Option<GraspLabel> {
        match self {
            GraspEvaluation::Grasp(l) => Some(*l),
            GraspEvaluation::Miss(_) => None,
        }
    }
}

/// Labels one grasp.
pub fn evaluate(state: &ObjectState, action: &GraspAction, gripper: &GripperConfig) -> Result<GraspEvaluation, Error> {
    let contacts = match grasp_contacts(state, action, gripper)? {
        GraspContacts::Touch(c) => c,
        GraspContacts::Miss(m) => return Ok(GraspEvaluation::Miss(m)),
    };
    let bases = contact_bases(&contacts, state);
    let h: [f64; N_DIRECTIONS] = support_function(&bases);
    let margin = min_of(&h);
    let weight_n = state.mass_kg * gripper.gravity_m_s2;
    let w_g = gravity_wrench(state, gripper.gravity_m_s2);
    let success_logit = gravity_epsilon(&bases, &h, gripper.max_grip_force_n, &w_g) / weight_n;
    let slip_m = gripper.lift_height_m * (-success_logit).clamp(0.0, 1.0);
    Ok(GraspEvaluation::Grasp(GraspLabel { margin, success_logit, slip_m, contact_count: contacts.len() }))
}

/// Labels one grasp given the raw vectors of Eq. state and Eq. action.
pub fn evaluate_vectors(state: &[f64], action: &[f64], gripper: &GripperConfig) -> Result<GraspEvaluation, Error> {
    let s = ObjectState::from_vector(state)?;
    let a = GraspAction::from_vector(action)?;
    evaluate(&s, &a, gripper)
}

/// Labels a batch: `states` is `S x 14` and `actions` is `S x A x 7`, both
/// row-major and flat; the result is `S x A`, row-major. The first invalid
/// state or action stops the batch with its error.
pub fn evaluate_batch(
    states: &[f64],
    actions: &[f64],
    actions_per_state: usize,
    gripper: &GripperConfig,
) -> Result<Vec<GraspEvaluation>, Error> {
    if !states.len().is_multiple_of(STATE_DIM) {
        return Err(Error::ShapeMismatch {
            what: "flat state buffer length (a multiple of 14)",
            expected: states.len() / STATE_DIM * STATE_DIM,
            found: states.len(),
        });
    }
    let s_count = states.len() / STATE_DIM;
    let expected = s_count * actions_per_state * ACTION_DIM;
    if actions.len() != expected {
        return Err(Error::ShapeMismatch {
            what: "flat action buffer length (states x actions_per_state x 7)",
            expected,
            found: actions.len(),
        });
    }
    let mut out = Vec::with_capacity(s_count * actions_per_state);
    for (si, x) in states.chunks_exact(STATE_DIM).enumerate() {
        let s = ObjectState::from_vector(x)?;
        let base = si * actions_per_state * ACTION_DIM;
        for a in actions[base..base + actions_per_state * ACTION_DIM].chunks_exact(ACTION_DIM) {
            let a = GraspAction::from_vector(a)?;
            out.push(evaluate(&s, &a, gripper)?);
        }
    }
    Ok(out)
}
