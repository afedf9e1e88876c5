//! Criterion benchmark of the head forward pass and mixture at the paper's
//! deployment size: K = 32 samples, N_a = 8 candidates, d = 64, on the
//! committed golden bundle `tests/vectors/head/d64-default`; then one line
//! with the kernel path (`isa`), the best of 2000 timed forwards, its GFLOP/s,
//! the measured FMA peak of that path and the fraction of it reached (1
//! thread). The probe update (5 steps x 16 samples) is timed by criterion too.

#![allow(clippy::unwrap_used, clippy::expect_used)]

use std::hint::black_box;
use std::path::PathBuf;
use std::time::Instant;

use criterion::{Criterion, criterion_group, criterion_main};
use outcome_head::{Gaussian, Head, Mixture, Outcome, Scratch, TtaConfig};

fn bundle() -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("../../tests/vectors/head/d64-default")
}

fn bench(c: &mut Criterion) {
    let head = Head::load(bundle()).expect("golden bundle d64-default (run tests/vectors/head/generate.py)");
    let (k, n_a, d) = (32, 8, head.latent_dim());
    let z: Vec<f32> = (0..k * d).map(|i| ((i * 37 % 101) as f32 - 50.0) * 0.02).collect();
    let actions: Vec<f32> = (0..n_a * 7).map(|i| ((i * 13 % 29) as f32 - 14.0) * 0.01).collect();
    let mut out = vec![0.0; k * n_a * 6];
    let mut scratch = Scratch::default();
    c.bench_function("forward_k32_na8_d64", |b| {
        b.iter(|| head.forward(black_box(&z), k, black_box(&actions), n_a, &mut out, &mut scratch))
    });
    let mu = vec![0.1_f32; d];
    let logvar = vec![-1.0_f32; d];
    let mut mix = Mixture::default();
    c.bench_function("mixture_k32_na8_d64", |b| {
        b.iter(|| head.mixture_into(black_box(&mu), &logvar, &actions, k, 7, 1, &mut mix, &mut scratch))
    });
    let prior = Gaussian { mu: mu.clone(), logvar: logvar.clone() };
    let outcome = Outcome { success: true, margin: 0.01, slip: 0.0 };
    let tta = TtaConfig::default();
    c.bench_function("probe_update_5x16_d64", |b| {
        b.iter(|| head.assimilate_probe(black_box(&prior), &actions[..7], outcome, &tta, 1, 2).unwrap())
    });

    // The fraction of the measured peak of the path that ran: best of 2000
    // forwards (on a shared machine the best run is the uninterrupted one).
    let mut best = f64::INFINITY;
    for _ in 0..2000 {
        let t = Instant::now();
        head.forward(&z, k, &actions, n_a, &mut out, &mut scratch).unwrap();
        best = best.min(t.elapsed().as_secs_f64());
    }
    let gflops = head.flops(k, n_a) / best / 1e9;
    let peak = outcome_head::peak::fma_peak_gflops_for(head.isa());
    println!(
        "head k={k} n_a={n_a} d={d} threads=1 isa={} best_us={:.1} gflops={gflops:.1} peak_gflops={} peak_fraction={}",
        head.isa().name(),
        best * 1e6,
        peak.map_or("n/a".into(), |p| format!("{p:.1}")),
        peak.map_or("n/a".into(), |p| format!("{:.3}", gflops / p)),
    );
}

criterion_group!(benches, bench);
criterion_main!(benches);
