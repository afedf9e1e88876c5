//! Labels one side grasp on a box with the analytic tier and prints the result.
//!
//! `cargo run -p wrench --example label_grasp`

use wrench::{GraspEvaluation, GripperConfig, evaluate_vectors};

fn main() -> Result<(), wrench::Error> {
    let gripper = GripperConfig::load(GripperConfig::repository_default_path())?;
    let e: [f64; 3] = [0.03, 0.02, 0.05];
    // State (Eq. state): box at the origin, mu_f = 0.5, m = 0.3 kg, COM at the centre.
    let x = [0.0, 0.0, 0.0, 0.0, 0.0, 0.0, e[0].ln(), e[1].ln(), e[2].ln(), 0.5f64.ln(), 0.3f64.ln(), 0.0, 0.0, 0.0];
    // Action (Eq. action): close along world x, approach along world +y, 7.5 cm open.
    let a = [0.0, 0.0, 0.0, -std::f64::consts::FRAC_PI_2, 0.0, 0.0, 0.075];
    match evaluate_vectors(&x, &a, &gripper)? {
        GraspEvaluation::Grasp(l) => println!(
            "margin {:.4}  success_logit {:.3}  success {}  slip {:.4} m  contacts {}",
            l.margin,
            l.success_logit,
            l.success(),
            l.slip_m,
            l.contact_count
        ),
        GraspEvaluation::Miss(m) => println!("miss: {m:?}"),
    }
    Ok(())
}
