//! The Rust head against PyTorch's golden outputs (tests/vectors/head/),
//! within 1e-5 absolute on all six outputs, and s, v from the same z.

#![allow(clippy::unwrap_used, clippy::expect_used)]

mod common;

use outcome_head::{Head, N_OUTPUTS, success_moments};

const TOL: f32 = 1e-5;

#[test]
fn forward_matches_torch_on_every_golden_head() {
    for case in common::CASES {
        let dir = common::golden(case);
        let head = Head::load(&dir).unwrap_or_else(|e| panic!("{case}: {e}"));
        let io = common::read_f32(&dir.join("io.safetensors"));
        let (zs, z) = &io["z"];
        let (as_, a) = &io["actions"];
        let (k, n_a) = (zs[0], as_[0]);
        assert_eq!(zs[1], head.latent_dim(), "{case}");
        let out = head.forward_vec(z, k, a, n_a).unwrap();
        let (_, expected) = &io["outputs"];
        assert_eq!(out.len(), expected.len());
        let worst = out.iter().zip(expected).map(|(x, y)| (x - y).abs()).fold(0.0_f32, f32::max);
        assert!(worst <= TOL, "{case}: worst |rust - torch| = {worst:e}");

        let (mut s, mut v) = (vec![0.0; n_a], vec![0.0; n_a]);
        success_moments(&out, k, n_a, &mut s, &mut v);
        for (name, got) in [("s", &s), ("v", &v)] {
            let (_, want) = &io[name];
            let worst = got.iter().zip(want).map(|(x, y)| (x - y).abs()).fold(0.0_f32, f32::max);
            assert!(worst <= TOL, "{case}: {name} worst {worst:e}");
        }
    }
}

#[test]
fn parameter_count_matches_the_paper_size_at_defaults() {
    let head = Head::load(common::golden("d64-default")).unwrap();
    assert_eq!(head.n_parameters(), 234_246);
    assert_eq!(head.spec().action_layers, vec![256, 256]);
}

#[test]
fn scratch_reuse_gives_identical_bits() {
    let dir = common::golden("d32-layers");
    let head = Head::load(&dir).unwrap();
    let io = common::read_f32(&dir.join("io.safetensors"));
    let (z, a) = (&io["z"].1, &io["actions"].1);
    let mut scratch = outcome_head::Scratch::default();
    let mut first = vec![0.0; 5 * 6 * N_OUTPUTS];
    head.forward(z, 5, a, 6, &mut first, &mut scratch).unwrap();
    // A larger call in between must not leak into the next small one.
    let big_z: Vec<f32> = z.iter().cycle().take(40 * 32).copied().collect();
    let mut big = vec![0.0; 40 * 6 * N_OUTPUTS];
    head.forward(&big_z, 40, a, 6, &mut big, &mut scratch).unwrap();
    let mut second = vec![0.0; 5 * 6 * N_OUTPUTS];
    head.forward(z, 5, a, 6, &mut second, &mut scratch).unwrap();
    assert_eq!(first, second);
    // Each sample's row of the big batch equals the small batch's row.
    assert_eq!(&big[..first.len()], &first[..]);
}

#[test]
fn mixture_is_reproducible_per_seed_and_stream() {
    let head = Head::load(common::golden("d16-default")).unwrap();
    let mu = vec![0.2_f32; 16];
    let logvar = vec![-0.5_f32; 16];
    let a: Vec<f32> = (0..3 * 7).map(|i| (i as f32) * 0.01).collect();
    let m1 = head.mixture(&mu, &logvar, &a, 8, 42, 7).unwrap();
    let m2 = head.mixture(&mu, &logvar, &a, 8, 42, 7).unwrap();
    let m3 = head.mixture(&mu, &logvar, &a, 8, 42, 8).unwrap();
    assert_eq!(m1.z, m2.z);
    assert_eq!(m1.s, m2.s);
    assert_ne!(m1.z, m3.z);
    assert_eq!(m1.s.len(), 3);
    // s, v recomputed from the returned z agree.
    let out = head.forward_vec(&m1.z, 8, &a, 3).unwrap();
    let (mut s, mut v) = (vec![0.0; 3], vec![0.0; 3]);
    success_moments(&out, 8, 3, &mut s, &mut v);
    assert_eq!(s, m1.s);
    assert_eq!(v, m1.v);
}

/// Every kernel path (scalar, AVX2 + FMA, AVX-512F, those this CPU has)
/// returns the same bits for the forward pass and the probe update, on every
/// golden head and on batch sizes off the kernels' block sizes.
#[test]
fn every_kernel_path_gives_identical_bits() {
    use outcome_head::{Gaussian, Isa, Outcome, TtaConfig};
    let bits = |v: &[f32]| v.iter().map(|x| x.to_bits()).collect::<Vec<_>>();
    for case in common::CASES {
        let base = Head::load(common::golden(case)).unwrap();
        let d = base.latent_dim();
        let reference = base.with_isa(Isa::Scalar).unwrap();
        for isa in Isa::ALL.into_iter().filter(|i| i.supported()) {
            let head = base.with_isa(isa).unwrap();
            assert_eq!(head.isa(), isa);
            // The deployment size on one head only: the unoptimised test
            // build runs the kernels slowly.
            let big: &[(usize, usize)] = if case == "d64-default" { &[(32, 8)] } else { &[] };
            // Odd pair counts run the plain output layer, even ones (2 x 3,
            // 9 x 8: 72 rows, past one 64-row block) the AVX-512 pair kernel.
            for &(k, n_a) in [(1, 1), (3, 5), (13, 7), (2, 3), (9, 8)].iter().chain(big) {
                let z: Vec<f32> = (0..k * d).map(|i| ((i * 37 % 101) as f32 - 50.0) * 0.02).collect();
                let a: Vec<f32> = (0..n_a * 7).map(|i| ((i * 13 % 29) as f32 - 14.0) * 0.01).collect();
                let want = reference.forward_vec(&z, k, &a, n_a).unwrap();
                let got = head.forward_vec(&z, k, &a, n_a).unwrap();
                assert_eq!(bits(&got), bits(&want), "{case} {} k {k} n_a {n_a}", isa.name());
            }
            if case != "d32-rot6d" && case != "d64-default" {
                continue;
            }
            let prior = Gaussian { mu: vec![0.1; d], logvar: vec![-1.5; d] };
            let y = Outcome { success: false, margin: 0.02, slip: 0.01 };
            let cfg = TtaConfig::default();
            let want = reference.assimilate_probe(&prior, &[0.1; 7], y, &cfg, 3, 4).unwrap();
            let got = head.assimilate_probe(&prior, &[0.1; 7], y, &cfg, 3, 4).unwrap();
            assert_eq!(bits(&got.posterior.mu), bits(&want.posterior.mu), "{case} {}", isa.name());
            assert_eq!(bits(&got.posterior.logvar), bits(&want.posterior.logvar), "{case} {}", isa.name());
            assert_eq!(got.losses, want.losses, "{case} {}", isa.name());
        }
    }
}
