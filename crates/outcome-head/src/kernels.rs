//! Element-wise kernels of the forward pass: bias + SiLU, FiLM.
//!
//! Each kernel is written once as plain Rust and compiled for the baseline
//! target, with FMA, with AVX2 + FMA and with AVX-512F enabled, so that LLVM
//! vectorises it 8 or 16 lanes wide; the caller names the path ([`Isa`], the
//! head's path of [`crate::gemm`]). All builds run the same operations in the
//! same order: Rust never contracts `a * b + c` into a fused multiply-add on
//! its own, and the fused ones are written as `f32::mul_add`, exactly rounded
//! in every build. So they return the same bits and the choice of path cannot
//! change a logged decision.

use crate::gemm::Isa;

/// `exp(x)` for f32, Cephes-style: range reduction by `ln 2` with a two-part
/// constant and a degree-6 polynomial (Horner), then scaling by `2^n` through
/// the exponent bits. Every multiply-add is an explicit `f32::mul_add` (one
/// rounding, a vector FMA in the SIMD builds), so every build rounds alike.
/// Relative error about 2 ulp on `[-87, 88]`; inputs are clamped to that
/// interval (so it saturates instead of overflowing).
#[inline(always)]
fn exp_f32(x: f32) -> f32 {
    const LOG2E: f32 = std::f32::consts::LOG2_E;
    const LN2_HI: f32 = 0.693_359_4;
    const LN2_LO: f32 = -2.121_944_4e-4;
    // 1.5 * 2^23: adding it rounds to the nearest integer and leaves that
    // integer in the low mantissa bits.
    const ROUND: f32 = 12_582_912.0;
    let x = x.clamp(-87.0, 88.0);
    let shifted = x.mul_add(LOG2E, ROUND);
    let n = shifted - ROUND;
    let n_int = (shifted.to_bits() as i32).wrapping_sub(ROUND.to_bits() as i32);
    let r = (-n).mul_add(LN2_HI, x);
    let r = (-n).mul_add(LN2_LO, r);
    let mut p = 1.987_569_1e-4_f32;
    p = p.mul_add(r, 1.398_199_9e-3);
    p = p.mul_add(r, 8.333_452e-3);
    p = p.mul_add(r, 4.166_579_6e-2);
    p = p.mul_add(r, 1.666_666_5e-1);
    p = p.mul_add(r, 0.5);
    let e = p.mul_add(r * r, r) + 1.0;
    let scale = f32::from_bits(((n_int + 127) as u32) << 23);
    e * scale
}

#[inline(always)]
fn bias_silu_body(y: &mut [f32], bias: &[f32]) {
    for row in y.chunks_exact_mut(bias.len()) {
        for (v, &b) in row.iter_mut().zip(bias) {
            let x = *v + b;
            *v = x / (1.0 + exp_f32(-x));
        }
    }
}

#[inline(always)]
fn silu_body(y: &mut [f32]) {
    for v in y.iter_mut() {
        let x = *v;
        *v = x / (1.0 + exp_f32(-x));
    }
}

#[inline(always)]
fn silu_backward_body(g: &mut [f32], u: &[f32]) {
    for (g, &x) in g.iter_mut().zip(u) {
        let s = 1.0 / (1.0 + exp_f32(-x));
        *g *= s * (1.0 + x * (1.0 - s));
    }
}

#[inline(always)]
fn bias_body(y: &mut [f32], bias: &[f32]) {
    for row in y.chunks_exact_mut(bias.len()) {
        for (v, &b) in row.iter_mut().zip(bias) {
            *v += b;
        }
    }
}

#[inline(always)]
fn film_body(gamma: &[f32], beta: &[f32], emb: &[f32], width: usize, out: &mut [f32]) {
    let n_a = emb.len() / width;
    let mut rows = out.chunks_exact_mut(width);
    for (g, b) in gamma.chunks_exact(width).zip(beta.chunks_exact(width)) {
        for e in emb.chunks_exact(width) {
            if let Some(dst) = rows.next() {
                for c in 0..width {
                    dst[c] = g[c] * e[c] + b[c];
                }
            }
        }
    }
    debug_assert_eq!(out.len(), gamma.len() / width * n_a * width);
}

macro_rules! dispatch {
    ($(#[$doc:meta])* pub fn $name:ident($($arg:ident: $ty:ty),*) => $body:ident) => {
        $(#[$doc])*
        ///
        /// Runs on `isa` ([`Isa::Scalar`], or a path this CPU lacks: the
        /// portable build, compiled with FMA where the CPU has it so that
        /// `mul_add` is one instruction, not a libm call); every build
        /// returns the same bits.
        pub fn $name(isa: Isa, $($arg: $ty),*) {
            #[cfg(target_arch = "x86_64")]
            {
                #[target_feature(enable = "fma")]
                fn fma($($arg: $ty),*) {
                    $body($($arg),*)
                }
                #[target_feature(enable = "avx2,fma")]
                fn avx2($($arg: $ty),*) {
                    $body($($arg),*)
                }
                #[target_feature(enable = "avx512f,avx2,fma")]
                fn avx512($($arg: $ty),*) {
                    $body($($arg),*)
                }
                let path = if isa.supported() { isa } else { Isa::Scalar };
                // SAFETY: each build runs only where the CPU reports its features.
                unsafe {
                    match path {
                        Isa::Avx512 => return avx512($($arg),*),
                        Isa::Avx2 => return avx2($($arg),*),
                        Isa::Scalar if std::arch::is_x86_feature_detected!("fma") => return fma($($arg),*),
                        Isa::Scalar => {}
                    }
                }
            }
            let _ = isa;
            $body($($arg),*)
        }
    };
}

dispatch! {
    /// `y[r, c] = silu(y[r, c] + bias[c])` over a row-major matrix whose
    /// rows are `bias.len()` wide, with `silu(x) = x / (1 + exp(-x))`.
    pub fn bias_silu(y: &mut [f32], bias: &[f32]) => bias_silu_body
}

dispatch! {
    /// `y[r, c] += bias[c]` over a row-major matrix `bias.len()` wide.
    pub fn add_bias(y: &mut [f32], bias: &[f32]) => bias_body
}

dispatch! {
    /// The reverse pass of SiLU: `g *= silu'(u)` with `silu'(u) = s (1 + u (1 - s))`,
    /// `s = 1 / (1 + exp(-u))` by the kernels' own exp (that of [`silu`]).
    pub fn silu_backward(g: &mut [f32], u: &[f32]) => silu_backward_body
}

dispatch! {
    /// SiLU in place, the arithmetic of [`bias_silu`] after its bias:
    /// `y = y / (1 + exp(-y))`.
    pub fn silu(y: &mut [f32]) => silu_body
}

dispatch! {
    /// FiLM over the cross product: row `k * N_a + j` of `out` is
    /// `gamma[k] * emb[j] + beta[k]` (all rows `width` wide).
    pub fn film(gamma: &[f32], beta: &[f32], emb: &[f32], width: usize, out: &mut [f32]) => film_body
}

/// `silu(x)` of one value with the same arithmetic as [`bias_silu`].
#[cfg(test)]
fn silu_scalar(x: f32) -> f32 {
    x / (1.0 + exp_f32(-x))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn exp_matches_std_within_4_ulp() {
        let mut worst = 0.0_f64;
        let mut worst_x = 0.0_f32;
        for i in -86_900..87_900 {
            let x = i as f32 * 1e-3;
            let rel = ((exp_f32(x) as f64) - (x as f64).exp()).abs() / (x as f64).exp();
            if rel > worst {
                worst = rel;
                worst_x = x;
            }
        }
        assert!(worst < 4.0 * f32::EPSILON as f64, "worst relative error {worst} at {worst_x}");
    }

    #[test]
    fn silu_limits() {
        assert_eq!(silu_scalar(0.0), 0.0);
        assert!((silu_scalar(30.0) - 30.0).abs() < 1e-6);
        assert!(silu_scalar(-100.0).abs() < 1e-30);
        assert!((silu_scalar(1.0) - 0.731_058_6).abs() < 1e-6);
    }

    #[test]
    fn dispatched_and_scalar_paths_agree_bitwise() {
        let bias: Vec<f32> = (0..37).map(|i| (i as f32 - 18.0) * 0.37).collect();
        let base: Vec<f32> = (0..37 * 5).map(|i| ((i * 7919) % 211) as f32 * 0.11 - 11.0).collect();
        let mut slow = base.clone();
        bias_silu_body(&mut slow, &bias);
        for isa in Isa::ALL {
            let mut fast = base.clone();
            bias_silu(isa, &mut fast, &bias);
            assert_eq!(
                fast.iter().map(|x| x.to_bits()).collect::<Vec<_>>(),
                slow.iter().map(|x| x.to_bits()).collect::<Vec<_>>(),
                "{}",
                isa.name()
            );
            // the bias, then SiLU on its own: the same bits as the fused epilogue
            let mut split = base.clone();
            add_bias(isa, &mut split, &bias);
            silu(isa, &mut split);
            assert_eq!(
                split.iter().map(|x| x.to_bits()).collect::<Vec<_>>(),
                slow.iter().map(|x| x.to_bits()).collect::<Vec<_>>(),
                "split {}",
                isa.name()
            );
        }
    }

    #[test]
    fn film_cross_product_order() {
        // K = 2, N_a = 3, width 2: row k * 3 + j.
        let gamma = [1.0, 2.0, 3.0, 4.0];
        let beta = [0.5, -0.5, 1.0, -1.0];
        let emb = [1.0, 1.0, 2.0, 2.0, 3.0, 3.0];
        let mut out = [0.0; 12];
        film(Isa::widest(), &gamma, &beta, &emb, 2, &mut out);
        assert_eq!(out, [1.5, 1.5, 2.5, 3.5, 3.5, 5.5, 4.0, 3.0, 7.0, 7.0, 10.0, 11.0]);
    }
}
