//! The exact rank against an independent rational computation, and the
//! order-statistic properties of q_hat.
#![allow(clippy::unwrap_used, clippy::expect_used)] // test code: panics are failures

use conformal::{Calibration, Error, Protocol, conformal_rank, min_calibration_size};
use proptest::prelude::*;

/// `alpha = a / 2^p` exactly, found by doubling (exact in binary floating
/// point) until the value is an integer: independent of the library's
/// bit-level decomposition.
fn as_dyadic(alpha: f64) -> (u128, u32) {
    let (mut x, mut p) = (alpha, 0_u32);
    while x.fract() != 0.0 {
        x *= 2.0;
        p += 1;
    }
    assert!(p < 100, "alpha {alpha} needs 2^{p}");
    (x as u128, p)
}

/// `ceil((n+1)(1 - a/2^p))` by ceiling division of integers, with a check of
/// the defining inequality `(k-1) 2^p < N (2^p - a) <= k 2^p`.
fn reference_rank(n: usize, alpha: f64) -> u128 {
    let (a, p) = as_dyadic(alpha);
    let den = 1_u128 << p;
    let num = (n as u128 + 1) * (den - a);
    let k = num.div_ceil(den);
    assert!((k - 1) * den < num && num <= k * den);
    k
}

/// Smallest n with `(n+1) a >= 2^p`, i.e. `ceil(1/alpha - 1)`.
fn reference_min_n(alpha: f64) -> u128 {
    let (a, p) = as_dyadic(alpha);
    (1_u128 << p).div_ceil(a) - 1
}

fn check(n: usize, alpha: f64) {
    let k = reference_rank(n, alpha);
    match conformal_rank(n, alpha) {
        Ok(r) => {
            assert_eq!(r as u128, k, "n {n} alpha {alpha}");
            assert!(k <= n as u128);
        }
        Err(Error::CalibrationTooSmall { required, .. }) => {
            assert_eq!(k, n as u128 + 1, "refused n {n} alpha {alpha} with rank {k}");
            assert_eq!(u128::from(required), reference_min_n(alpha));
            assert!((n as u128) < reference_min_n(alpha));
        }
        Err(e) => panic!("n {n} alpha {alpha}: {e}"),
    }
}

#[test]
fn rank_exact_exhaustive_grid() {
    // Every n <= 2000 against every alpha = i/1000.
    for i in 1..1000 {
        let alpha = f64::from(i) / 1000.0;
        assert_eq!(u128::from(min_calibration_size(alpha).unwrap()), reference_min_n(alpha));
        for n in 0..=2000 {
            check(n, alpha);
        }
    }
}

#[test]
fn float_ceil_is_wrong_where_the_issue_says() {
    // The plain floating-point formula is one rank off here...
    assert_eq!((25.0 * (1.0 - 0.44_f64)).ceil(), 15.0);
    // ...and the exact rank is 14.
    assert_eq!(conformal_rank(24, 0.44).unwrap(), 14);
    assert_eq!(reference_rank(24, 0.44), 14);
    // f64(0.95) = 0.9499999999999999555910790149937..., so
    // 20 (1 - alpha) = 1.00000000000000088... and the exact rank is 2.
    assert_eq!(conformal_rank(19, 0.95).unwrap(), 2);
    assert_eq!(reference_rank(19, 0.95), 2);
    // How often the float formula disagrees on the grid (informational floor).
    let mut off = 0;
    let mut total = 0;
    for i in 1..1000 {
        let alpha = f64::from(i) / 1000.0;
        for n in 0..=2000_usize {
            let k = reference_rank(n, alpha);
            let float = ((n as f64 + 1.0) * (1.0 - alpha)).ceil() as u128;
            off += usize::from(float != k);
            total += 1;
        }
    }
    assert!(off > 0, "float ceil never disagreed");
    eprintln!("float ceil disagrees with the exact rank on {off} of {total} grid pairs");
}

fn sorted_scores() -> impl Strategy<Value = Vec<f64>> {
    prop::collection::vec(0.0..=1.0_f64, 1..400)
}

proptest! {
    #![proptest_config(ProptestConfig::with_cases(2000))]

    #[test]
    fn rank_exact_fine_grid(n in 0_usize..=2000, i in 1_u32..100_000) {
        check(n, f64::from(i) / 100_000.0);
    }

    #[test]
    fn rank_exact_any_binary_alpha(n in 0_usize..=2000, bits in 1_u64..(1_u64 << 52)) {
        // alpha in [0.5, 1) with arbitrary mantissa, and its halves down to 2^-40.
        let base = f64::from_bits((1022_u64 << 52) | bits);
        for shift in [0, 3, 10, 40] {
            check(n, base / f64::from(2_u32).powi(shift));
        }
    }
}

proptest! {
    #![proptest_config(ProptestConfig::with_cases(300))]

    #[test]
    fn q_hat_is_a_score_and_monotone(scores in sorted_scores(), a in 0.001..0.999_f64, b in 0.001..0.999_f64) {
        let (lo, hi) = if a <= b { (a, b) } else { (b, a) };
        let n = scores.len();
        let at = |alpha: f64| Calibration::from_scores(Protocol::OnePerScene, scores.clone(), alpha);
        match (at(lo), at(hi)) {
            (Ok(c_lo), Ok(c_hi)) => {
                prop_assert!(scores.contains(&c_lo.q_hat()));
                prop_assert!(scores.contains(&c_hi.q_hat()));
                prop_assert!(c_lo.q_hat() >= c_hi.q_hat());
                prop_assert!(c_lo.rank() >= c_hi.rank());
                // q_hat is the rank-th smallest: exactly rank scores are <= it
                // when scores are distinct, at least rank otherwise.
                let below = scores.iter().filter(|&&x| x <= c_lo.q_hat()).count();
                prop_assert!(below >= c_lo.rank());
                // The O(1) refresh at any level agrees with a fresh calibration.
                let f = c_lo.filter_at(hi).unwrap();
                prop_assert_eq!(f.q_hat, c_hi.q_hat());
            }
            (Err(Error::CalibrationTooSmall { .. }), Ok(_)) => {
                prop_assert!((n as u64) < min_calibration_size(lo).unwrap());
            }
            (Err(Error::CalibrationTooSmall { .. }), Err(Error::CalibrationTooSmall { .. })) => {
                prop_assert!((n as u64) < min_calibration_size(hi).unwrap());
            }
            (l, h) => prop_assert!(false, "unexpected {:?} / {:?}", l.err(), h.err()),
        }
    }
}
