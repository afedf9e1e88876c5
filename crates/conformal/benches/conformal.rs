//! Criterion benchmarks: calibrating 16,000 scores, filtering 8 candidates,
//! one ACI step (`cargo bench -p conformal`).
#![allow(clippy::unwrap_used, clippy::expect_used)] // benchmark code

use std::hint::black_box;

use conformal::{Aci, AllPairs, Calibrator, OnePerScene, Scenes};
use criterion::{Criterion, criterion_group, criterion_main};

/// 2,000 scenes of 8 candidates (16,000 pairs), deterministic.
fn data() -> (Vec<f64>, Vec<u8>) {
    let mut x = 0x9E37_79B9_7F4A_7C15_u64;
    let mut next = move || {
        x ^= x << 13;
        x ^= x >> 7;
        x ^= x << 17;
        (x >> 11) as f64 / (1_u64 << 53) as f64
    };
    let mut s = Vec::with_capacity(16_000);
    let mut y = Vec::with_capacity(16_000);
    for _ in 0..16_000 {
        let p = next();
        s.push(p);
        y.push(u8::from(next() < p));
    }
    (s, y)
}

fn benches(c: &mut Criterion) {
    let (s, y) = data();
    let scenes = Scenes::new(&s, &y, 8).unwrap();

    c.bench_function("calibrate 16000 scores (all-pairs)", |b| {
        b.iter(|| AllPairs.calibrate(black_box(&scenes), 0.1).unwrap())
    });
    let one_scene_per_pair = Scenes::new(&s, &y, 1).unwrap();
    c.bench_function("calibrate 16000 scenes (one-per-scene)", |b| {
        b.iter(|| OnePerScene { seed: 1 }.calibrate(black_box(&one_scene_per_pair), 0.1).unwrap())
    });

    let cal = AllPairs.calibrate(&scenes, 0.1).unwrap();
    let filter = cal.filter();
    let cand = [0.95, 0.2, 0.71, 0.5, 0.99, 0.88, 0.05, 0.93];
    c.bench_function("filter 8 candidates", |b| b.iter(|| filter.filter(black_box(&cand)).unwrap()));

    let mut aci = Aci::new(cal, 0.005).unwrap();
    let mut i = 0_usize;
    c.bench_function("ACI step (level refresh + update)", |b| {
        b.iter(|| {
            i = i.wrapping_add(1);
            let step = aci.observe_pair(black_box(s[i % 16_000]), y[i % 16_000]).unwrap();
            black_box(step)
        })
    });
}

criterion_group!(conformal_benches, benches);
criterion_main!(conformal_benches);
