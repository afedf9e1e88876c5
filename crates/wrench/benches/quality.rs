//! Criterion benchmark of the analytic tier: labels per grasp (contacts,
//! wrench bases, support function, gravity call) on a fixed batch of side
//! grasps with random offsets and tilts.

use criterion::{Criterion, criterion_group, criterion_main};
use std::hint::black_box;
use wrench::{GripperConfig, evaluate_batch};

fn batch() -> (Vec<f64>, Vec<f64>) {
    let e: [f64; 3] = [0.03, 0.02, 0.05];
    let x = [0.0, 0.0, 0.0, 0.0, 0.0, 0.0, e[0].ln(), e[1].ln(), e[2].ln(), 0.5f64.ln(), 0.3f64.ln(), 0.0, 0.0, 0.0];
    let mut actions = Vec::new();
    // Deterministic low-discrepancy offsets and tilts.
    for i in 0..256 {
        let u = (i as f64 * 0.618_033_988_75).fract() - 0.5;
        let v = (i as f64 * 0.754_877_666_25).fract() - 0.5;
        let w = (i as f64 * 0.569_840_290_99).fract() - 0.5;
        actions.extend_from_slice(&[0.0, 0.02 * u, 0.06 * v, -std::f64::consts::FRAC_PI_2, 0.3 * w, 0.0, 0.075]);
    }
    (x.to_vec(), actions)
}

fn bench(c: &mut Criterion) {
    let g = match GripperConfig::load(GripperConfig::repository_default_path()) {
        Ok(g) => g,
        Err(e) => panic!("{e}"),
    };
    let (x, a) = batch();
    c.bench_function("evaluate_batch/256 grasps", |b| {
        b.iter(|| evaluate_batch(black_box(&x), black_box(&a), 256, &g).map(|v| v.len()))
    });
}

criterion_group!(benches, bench);
criterion_main!(benches);
