//! Input checks (docs/messages.md, reject codes): what makes a LatentMsg or
//! the values of a FeedbackMsg malformed. A latent is checked in this order:
//! `latent_dim` (1), `n_cand` (2), `view_count` in 1..=`n_viewpoints` (9),
//! a non-finite latent (3), the logvar band (4), each candidate (5, then 6:
//! the rotation angle, the gripper opening, the workspace box). Checks that
//! need the engine's state (a `SENSE_RESPONSE` without an outstanding sense
//! verdict, feedback for an unknown or unacted decision) are the engine's.

use crate::config::NodeConfig;
use crate::msg::{FeedbackMsg, LatentMsg, MAX_CAND, RejectCode};

/// Why an input was rejected.
#[derive(Debug, Clone, PartialEq)]
pub struct Reject {
    /// The code.
    pub code: RejectCode,
    /// What exactly was wrong.
    pub detail: String,
}

fn first_non_finite(v: &[f32]) -> Option<usize> {
    v.iter().position(|x| !x.is_finite())
}

/// The first reason the latent `m` is malformed for a head of dimension `d`
/// and the config `cfg`, if any.
pub fn latent(m: &LatentMsg, d: usize, cfg: &NodeConfig) -> Option<Reject> {
    let space = &cfg.action_space;
    let reject = |code, detail: String| Some(Reject { code, detail });
    if m.latent_dim as usize != d {
        return reject(RejectCode::LatentDim, format!("latent_dim = {}, the bundle's head has d = {d}", m.latent_dim));
    }
    if m.n_cand as usize > MAX_CAND {
        return reject(RejectCode::NCand, format!("n_cand = {} exceeds {MAX_CAND}", m.n_cand));
    }
    let nv = cfg.decision.n_viewpoints;
    if m.view_count == 0 || m.view_count > nv {
        return reject(RejectCode::ViewpointOutOfRange, format!("view_count = {} is not in 1..={nv}", m.view_count));
    }
    for (name, v) in [("mu", &m.mu[..d]), ("logvar", &m.logvar[..d])] {
        if let Some(i) = first_non_finite(v) {
            return reject(RejectCode::NonFiniteLatent, format!("{name}[{i}] = {}", v[i]));
        }
    }
    let (lo, hi) = (cfg.decision.logvar_min, cfg.decision.logvar_max);
    if let Some(i) = m.logvar[..d].iter().position(|&x| x < lo || x > hi) {
        return reject(RejectCode::LogvarBand, format!("logvar[{i}] = {} outside [{lo}, {hi}]", m.logvar[i]));
    }
    for (j, row) in m.cand[..m.n_cand as usize].iter().enumerate() {
        if let Some(c) = first_non_finite(row) {
            return reject(RejectCode::NonFiniteCandidate, format!("cand[{j}][{c}] = {}", row[c]));
        }
        let angle = (row[3] as f64).hypot(row[4] as f64).hypot(row[5] as f64);
        if angle > std::f64::consts::PI + 1e-5 {
            return reject(
                RejectCode::CandidateOutOfSpace,
                format!("cand[{j}]: rotation angle {angle} exceeds pi (axis-angle branch)"),
            );
        }
        if !(row[6] >= 0.0 && row[6] <= space.max_opening_m) {
            return reject(
                RejectCode::CandidateOutOfSpace,
                format!("cand[{j}]: width {} outside [0, {}]", row[6], space.max_opening_m),
            );
        }
        if let Some(i) = (0..3).find(|&i| row[i] < space.workspace_min_m[i] || row[i] > space.workspace_max_m[i]) {
            return reject(
                RejectCode::CandidateOutOfSpace,
                format!("cand[{j}]: translation[{i}] = {} outside the workspace", row[i]),
            );
        }
    }
    None
}

/// The first reason the values of feedback `f` are malformed (codes 102,
/// 103, 107), if any.
///
/// # Errors
/// The reject.
pub fn feedback_values(f: &FeedbackMsg) -> Result<(), Reject> {
    let reject = |code, detail: String| Err(Reject { code, detail });
    if f.success > 1 {
        return reject(RejectCode::FeedbackBadSuccess, format!("success = {}", f.success));
    }
    if !(f.margin.is_finite() && f.slip.is_finite()) {
        return reject(RejectCode::FeedbackNonFinite, format!("margin = {}, slip = {}", f.margin, f.slip));
    }
    if f.slip < 0.0 {
        return reject(RejectCode::FeedbackNegativeSlip, format!("slip = {}", f.slip));
    }
    Ok(())
}
