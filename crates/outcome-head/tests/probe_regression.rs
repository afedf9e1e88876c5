//! The probe update (Eq. tta, 5 steps x 16 samples) against the values the
//! code returned before the kernel rewrite (issue 16), recorded in
//! `tests/fixtures/probe_before.json` by the faer-based implementation at
//! commit efbe5cb: every posterior mean and log-variance, every loss and the
//! mean shift within 1e-6 (absolute, relative above 1). Regenerate only on
//! purpose: `OB_WRITE_PROBE_FIXTURE=1 cargo test -p outcome-head --test probe_regression`.

#![allow(clippy::unwrap_used, clippy::expect_used)]

mod common;

use std::path::PathBuf;

use outcome_head::{Gaussian, Head, Outcome, TtaConfig};
use serde_json::{Value, json};

const TOL: f64 = 1e-6;

fn fixture() -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("tests/fixtures/probe_before.json")
}

/// A deterministic pseudo-random value in [-1, 1).
fn wave(i: usize, salt: usize) -> f32 {
    let x = (i.wrapping_mul(2_654_435_761).wrapping_add(salt.wrapping_mul(40_503))) % 10_007;
    x as f32 / 5_003.5 - 1.0
}

fn cases() -> Vec<Value> {
    let mut all = Vec::new();
    for (ci, case) in ["d64-default", "d32-layers", "d32-rot6d", "d16-default"].iter().enumerate() {
        let head = Head::load(common::golden(case)).unwrap();
        let d = head.latent_dim();
        for trial in 0..4_usize {
            let salt = ci * 10 + trial;
            let prior = Gaussian {
                mu: (0..d).map(|j| 0.5 * wave(j, salt)).collect(),
                logvar: (0..d).map(|j| -2.0 + 0.1 * wave(j, salt + 100)).collect(),
            };
            let action: Vec<f32> = (0..7).map(|j| 0.3 * wave(j, salt + 200)).collect();
            let outcome = Outcome {
                success: trial % 2 == 0,
                margin: 0.01 * (trial as f32 + 1.0),
                slip: if trial >= 2 { 0.02 * trial as f32 } else { 0.0 },
            };
            let cfg = TtaConfig::default();
            let res = head.assimilate_probe(&prior, &action, outcome, &cfg, 7 + trial as u64, salt as u64).unwrap();
            all.push(json!({
                "case": case,
                "trial": trial,
                "mu": res.posterior.mu,
                "logvar": res.posterior.logvar,
                "losses": res.losses,
                "mean_shift": res.mean_shift,
            }));
        }
    }
    all
}

fn close(name: &str, got: &Value, want: &Value) {
    let (g, w) = (got.as_array().unwrap(), want.as_array().unwrap());
    assert_eq!(g.len(), w.len(), "{name}");
    for (i, (a, b)) in g.iter().zip(w).enumerate() {
        let (a, b) = (a.as_f64().unwrap(), b.as_f64().unwrap());
        assert!((a - b).abs() <= TOL * b.abs().max(1.0), "{name}[{i}]: {a} vs recorded {b}");
    }
}

#[test]
fn probe_update_matches_the_recorded_values() {
    let now = cases();
    if std::env::var_os("OB_WRITE_PROBE_FIXTURE").is_some() {
        std::fs::write(fixture(), serde_json::to_string_pretty(&now).unwrap() + "\n").unwrap();
    }
    let before: Vec<Value> = serde_json::from_str(&std::fs::read_to_string(fixture()).unwrap()).unwrap();
    assert_eq!(now.len(), before.len());
    for (n, b) in now.iter().zip(&before) {
        let tag = format!("{} trial {}", b["case"], b["trial"]);
        assert_eq!(n["case"], b["case"]);
        for key in ["mu", "logvar", "losses"] {
            close(&format!("{tag} {key}"), &n[key], &b[key]);
        }
        close(&format!("{tag} mean_shift"), &json!([n["mean_shift"]]), &json!([b["mean_shift"]]));
    }
}

/// The probe likelihood runs the head's own forward (one implementation, issue 17): at any latent
/// rows its NLL is, bit for bit, minus the log-likelihood of `Head::forward`'s outputs for the
/// probe action, on every golden head and every ISA path.
#[test]
fn probe_likelihood_is_the_scoring_forward() {
    use outcome_head::{Isa, LogLik, N_OUTPUTS, ProbeLikelihood};
    for case in ["d64-default", "d32-layers", "d32-rot6d", "d16-default"] {
        let loaded = Head::load(common::golden(case)).unwrap();
        for isa in Isa::ALL.into_iter().filter(|i| i.supported()) {
            let head = loaded.with_isa(isa).unwrap();
            let d = head.latent_dim();
            let m = 5;
            let z: Vec<f32> = (0..m * d).map(|i| wave(i, 7)).collect();
            let action: Vec<f32> = (0..7).map(|j| 0.3 * wave(j, 9)).collect();
            let outcome = Outcome { success: true, margin: 0.02, slip: 0.01 };
            let probe = outcome_head::HeadProbe::new(&head, &action, outcome).unwrap();
            let (mut nll, mut grad) = (vec![0.0; m], vec![0.0; m * d]);
            probe.nll_grad(&z, m, &mut nll, &mut grad);
            let out = head.forward_vec(&z, m, &action, 1).unwrap();
            for (i, got) in nll.iter().enumerate() {
                let want = -LogLik::of(&out[i * N_OUTPUTS..(i + 1) * N_OUTPUTS], outcome).total();
                assert_eq!(got.to_bits(), want.to_bits(), "{case} {} row {i}", isa.name());
            }
        }
    }
}
