//! Criterion benchmark of the head forward pass and mixture at the paper's
//! deployment size: K = 32 samples, N_a = 8 candidates, d = 64, on the
//! committed golden bundle `tests/vectors/head/d64-default`.

#![allow(clippy::unwrap_used, clippy::expect_used)]

use std::hint::black_box;
use std::path::PathBuf;

use criterion::{Criterion, criterion_group, criterion_main};
use outcome_head::{Head, Mixture, Scratch};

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
}

criterion_group!(benches, bench);
criterion_main!(benches);
