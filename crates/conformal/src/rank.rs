//! The exact conformal rank `k = ceil((n+1)(1-alpha))` and the refusal rule.
//!
//! The rank is computed in integer arithmetic on the exact binary value of the
//! `f64` alpha, never with a floating-point `ceil`. Every finite `f64` in
//! `(0, 1)` is `m / 2^p` for integers `m < 2^53` and `1 <= p <= 1074`, so with
//! `N = n + 1`,
//!
//! ```text
//! ceil(N (1 - alpha)) = N - floor(N alpha) = N - floor(N m / 2^p) = N - ((N m) >> p),
//! ```
//!
//! and `N m < 2^117` fits a `u128`. The construction is non-vacuous exactly when
//! `k <= n`, i.e. when `floor(N alpha) >= 1`, i.e. when `n >= ceil(1/alpha - 1)`.
//!
//! The value certified is the binary one the caller passes, not its shortest
//! decimal spelling: the `f64` nearest 0.95 lies below 0.95, so at `n = 19` the
//! rank is 2 (rank 1 would cover `1/20`, less than `1 - alpha`).

use crate::error::{Error, Result};

/// `alpha = m / 2^p` exactly. Requires `0 < alpha < 1` (checked by callers).
fn decompose(alpha: f64) -> (u128, u32) {
    let bits = alpha.to_bits();
    let exp_bits = ((bits >> 52) & 0x7ff) as i32;
    let frac = u128::from(bits & ((1_u64 << 52) - 1));
    let (m, e) = if exp_bits == 0 { (frac, -1074) } else { (frac | (1_u128 << 52), exp_bits - 1075) };
    // alpha < 1 and m < 2^53 imply e <= -1, so p = -e >= 1.
    (m, e.unsigned_abs())
}

/// `Ok(())` when `alpha` is a number strictly inside `(0, 1)`.
pub(crate) fn check_alpha(alpha: f64) -> Result<()> {
    if alpha > 0.0 && alpha < 1.0 { Ok(()) } else { Err(Error::InvalidAlpha { alpha }) }
}

/// `floor((n + 1) alpha)` for `alpha` in `(0, 1)`.
fn floor_n1_alpha(n: usize, alpha: f64) -> u128 {
    let (m, p) = decompose(alpha);
    let big_n = n as u128 + 1;
    if p >= 128 { 0 } else { (big_n * m) >> p }
}

/// `ceil((n + 1)(1 - alpha))` for `alpha` in `(0, 1)`, possibly `n + 1` (no
/// finite order statistic).
pub(crate) fn raw_rank(n: usize, alpha: f64) -> u128 {
    n as u128 + 1 - floor_n1_alpha(n, alpha)
}

/// The conformal rank `k = ceil((n+1)(1-alpha))`, exact, in `1..=n`: `q_hat`
/// is the `k`-th smallest of `n` calibration scores.
///
/// # Errors
/// [`Error::InvalidAlpha`] unless `0 < alpha < 1`; [`Error::CalibrationTooSmall`]
/// when `n < ceil(1/alpha - 1)` (then `k = n + 1` and no score qualifies).
pub fn conformal_rank(n: usize, alpha: f64) -> Result<usize> {
    check_alpha(alpha)?;
    let k = raw_rank(n, alpha);
    if k > n as u128 {
        return Err(Error::CalibrationTooSmall { n, alpha, required: min_calibration_size(alpha)? });
    }
    // k <= n, so it fits a usize.
    Ok(k as usize)
}

/// The smallest calibration size `ceil(1/alpha - 1)` accepted at level
/// `alpha`, exact (alpha = 0.1 needs 9, alpha = 0.05 needs 19). Saturates at
/// `u64::MAX` for tiny alpha.
///
/// # Errors
/// [`Error::InvalidAlpha`] unless `0 < alpha < 1`.
pub fn min_calibration_size(alpha: f64) -> Result<u64> {
    check_alpha(alpha)?;
    let (m, p) = decompose(alpha);
    if p >= 128 {
        return Ok(u64::MAX);
    }
    // smallest N = n + 1 with N m >= 2^p is ceil(2^p / m).
    let big_n = (1_u128 << p).div_ceil(m);
    Ok(u64::try_from(big_n - 1).unwrap_or(u64::MAX))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn issue_examples() {
        // (n + 1)(1 - alpha) = 14 - 25 * 2.2e-18: rank 14 (float ceil says 15).
        assert_eq!(conformal_rank(24, 0.44).unwrap(), 14);
        // f64(0.95) < 0.95, so 20 (1 - alpha) is just above 1: rank 2.
        assert_eq!(conformal_rank(19, 0.95).unwrap(), 2);
        assert_eq!(conformal_rank(35, 0.2).unwrap(), 29);
        assert_eq!(min_calibration_size(0.1).unwrap(), 9);
        assert_eq!(min_calibration_size(0.05).unwrap(), 19);
        assert_eq!(min_calibration_size(0.5).unwrap(), 1);
        assert_eq!(min_calibration_size(f64::MIN_POSITIVE).unwrap(), u64::MAX);
        assert_eq!(min_calibration_size(5e-324).unwrap(), u64::MAX);
    }

    #[test]
    fn refusal_boundary_is_the_rank_boundary() {
        for alpha in [0.5, 0.3, 0.1, 0.05, 0.02, 1.0 / 3.0, 0.999, 1e-3] {
            let need = min_calibration_size(alpha).unwrap() as usize;
            assert!(conformal_rank(need, alpha).is_ok(), "alpha {alpha}");
            if need > 0 {
                assert!(matches!(conformal_rank(need - 1, alpha), Err(Error::CalibrationTooSmall { .. })));
            }
        }
    }

    #[test]
    fn bad_alpha() {
        for alpha in [0.0, 1.0, -0.1, 1.5, f64::NAN, f64::INFINITY] {
            assert!(matches!(conformal_rank(100, alpha), Err(Error::InvalidAlpha { .. })));
        }
    }
}
