//! Coverage on exchangeable synthetic scenes, marginal over the calibration
//! draw (paper, Theorem "Marginal pairwise coverage"; the selected-action
//! guarantee of docs/conformal.md).
//!
//! 200 independent calibration sets of n = 1,000 scenes (8 candidates each),
//! each with 64,000 fresh test scenes; alpha in {0.02, 0.05, 0.1, 0.2, 0.3}.
//! The test statistic is the mean over draws, never a single draw.
#![allow(clippy::unwrap_used, clippy::expect_used)] // test code: panics are failures

mod common;

use common::{SplitMix64, simulate_scenes};
use conformal::diagnostics::evaluate;
use conformal::{Calibrator, OnePerScene, SelectedAction, conformal_rank};

const ALPHAS: [f64; 5] = [0.02, 0.05, 0.1, 0.2, 0.3];
const DRAWS: usize = 200;
const N_CAL: usize = 1000;
const N_TEST: usize = 64_000;
const N_CAND: usize = 8;

/// Fraction of sorted `test` scores `<= q`.
fn covered_fraction(sorted_test: &[f64], q: f64) -> f64 {
    sorted_test.partition_point(|&x| x <= q) as f64 / sorted_test.len() as f64
}

#[test]
fn coverage_is_marginally_exact() {
    let one = OnePerScene { seed: 0x5eed };
    let one_test = OnePerScene { seed: 0x7e57 };
    let selected = SelectedAction;
    let mut rng = SplitMix64(0xC0FFEE);
    let mut pair_cov = [0.0_f64; 5];
    let mut sel_fail = [0.0_f64; 5];
    let mut sel_act = [0.0_f64; 5];

    for draw in 0..DRAWS {
        let (cs, cy) = simulate_scenes(&mut rng, N_CAL, N_CAND);
        let cal_scenes = conformal::Scenes::new(&cs, &cy, N_CAND).unwrap();
        let (ts, ty) = simulate_scenes(&mut rng, N_TEST, N_CAND);
        let test_scenes = conformal::Scenes::new(&ts, &ty, N_CAND).unwrap();

        // The test units are drawn by the same kind of outcome-independent
        // randomisation, with its own seed.
        let mut pair_test = one_test.unit_scores(&test_scenes);
        pair_test.sort_by(f64::total_cmp);
        let mut scene_test = selected.unit_scores(&test_scenes);
        scene_test.sort_by(f64::total_cmp);

        for (j, &alpha) in ALPHAS.iter().enumerate() {
            let cal = one.calibrate(&cal_scenes, alpha).unwrap();
            pair_cov[j] += covered_fraction(&pair_test, cal.q_hat());

            let cal = selected.calibrate(&cal_scenes, alpha).unwrap();
            let fail = 1.0 - covered_fraction(&scene_test, cal.q_hat());
            sel_fail[j] += fail;
            if draw < 10 {
                // The guarantee event computed through the filter itself: some
                // accepted candidate fails. It must equal "E > q_hat".
                let report = evaluate(&cal.filter(), &test_scenes).unwrap();
                let failing = scene_test.len() - scene_test.partition_point(|&x| x <= cal.q_hat());
                let failing_direct = (report.accepted_failure_rate * N_TEST as f64).round() as usize;
                assert_eq!(failing_direct, failing, "draw {draw} alpha {alpha}");
                sel_act[j] += 1.0 - report.abstention_rate;
            }
        }
    }

    for (j, &alpha) in ALPHAS.iter().enumerate() {
        let mean = pair_cov[j] / DRAWS as f64;
        let k = conformal_rank(N_CAL, alpha).unwrap();
        let expected = k as f64 / (N_CAL + 1) as f64;
        let fail = sel_fail[j] / DRAWS as f64;
        eprintln!(
            "alpha {alpha}: one-per-scene mean coverage {mean:.5} (exact {expected:.5}, diff {:+.5}); \
             selected-action mean P(accepted failure) {fail:.5}; act rate (10 draws) {:.4}",
            mean - expected,
            sel_act[j] / 10.0
        );
        assert!((mean - expected).abs() <= 0.003, "alpha {alpha}: mean coverage {mean} vs exact {expected}");
        assert!(fail <= alpha + 0.003, "alpha {alpha}: selected-action failure {fail}");
        // The guarantee is not vacuous: it is close to alpha, not far below.
        assert!(fail >= alpha - 0.02, "alpha {alpha}: selected-action failure {fail}");
    }
}
