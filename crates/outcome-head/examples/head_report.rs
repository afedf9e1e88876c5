//! Prints the head's speed at the paper's deployment size (K = 32, N_a = 8,
//! d = 64, h = 256, 1 thread) against the measured FMA peak, and the probe
//! update's latency (5 steps x 16 samples), as one JSON line:
//! `cargo run --release -p outcome-head --example head_report`.

#![allow(clippy::unwrap_used, clippy::expect_used)]

use std::path::PathBuf;
use std::time::Instant;

use outcome_head::{Gaussian, Head, Isa, Outcome, Scratch, TtaConfig};

fn main() {
    let dir = PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("../../tests/vectors/head/d64-default");
    let base = Head::load(dir).unwrap();
    let only_probe = std::env::args().any(|a| a == "--probe");
    let (k, n_a, d) = (32, 8, base.latent_dim());
    let z: Vec<f32> = (0..k * d).map(|i| ((i * 37 % 101) as f32 - 50.0) * 0.02).collect();
    let actions: Vec<f32> = (0..n_a * 7).map(|i| ((i * 13 % 29) as f32 - 14.0) * 0.01).collect();
    let args: Vec<String> = std::env::args().collect();
    let only_isa = args.iter().position(|a| a == "--isa").map(|i| Isa::from_name(&args[i + 1]).unwrap());
    for isa in Isa::ALL.into_iter().rev().filter(|i| i.supported() && only_isa.is_none_or(|o| o == *i)) {
        let head = base.with_isa(isa).unwrap();
        let mut out = vec![0.0; k * n_a * 6];
        let mut scratch = Scratch::default();
        let mut forward_ns = Vec::new();
        let n = if only_probe || isa == Isa::Scalar { 20 } else { 2000 };
        for _ in 0..n {
            let t = Instant::now();
            head.forward(&z, k, &actions, n_a, &mut out, &mut scratch).unwrap();
            forward_ns.push(t.elapsed().as_nanos() as f64);
        }
        let prior = Gaussian { mu: vec![0.1; d], logvar: vec![-2.0; d] };
        let outcome = Outcome { success: true, margin: 0.01, slip: 0.0 };
        let mut probe_ns = Vec::new();
        for i in 0..if only_probe { 2000 } else { 200 } {
            let t = Instant::now();
            let r = head.assimilate_probe(&prior, &actions[..7], outcome, &TtaConfig::default(), 1, i).unwrap();
            probe_ns.push(t.elapsed().as_nanos() as f64);
            std::hint::black_box(r);
        }
        forward_ns.sort_by(f64::total_cmp);
        probe_ns.sort_by(f64::total_cmp);
        let flops = head.flops(k, n_a);
        let peak = outcome_head::peak::fma_peak_gflops_for(isa).unwrap_or(f64::NAN);
        let g = flops / forward_ns[0];
        println!(
            "{:7} forward min {:.1} us p50 {:.1} us  {:.1} GFLOP/s (min) peak {:.1} fraction {:.3}   probe p50 {:.1} us min {:.1} us",
            isa.name(),
            forward_ns[0] / 1e3,
            forward_ns[forward_ns.len() / 2] / 1e3,
            g,
            peak,
            g / peak,
            probe_ns[probe_ns.len() / 2] / 1e3,
            probe_ns[0] / 1e3
        );
    }
}
