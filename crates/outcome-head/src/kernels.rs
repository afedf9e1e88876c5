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
//!
//! The SiLU of the forward pass (`bias_silu`, `silu`, and `bias_silu_pairs`,
//! which also zips rows in pairs for [`crate::gemm::matmul_pairs`]) is
//! hand-written for AVX-512F: the same operations, except that `e * 2^n` is
//! one `vscalefps` instead of building `2^n` in the exponent bits and
//! multiplying (both round the exact product once, so the bits agree). Its
//! exp is written on `x` rather than `-x` (`exp_neg`), which saves the
//! negation. The SiLU is checked against `x / (1 + exp_f32(-x))` on every
//! non-NaN f32 (`every_f32_gives_the_reference_silu_bits_on_every_path`,
//! all 2^32 in a release build). The AVX-512 SiLU takes 17.0 us instead of
//! 18.8 us over 256 x 256 values.

use crate::gemm::Isa;

/// `exp(x)` for f32, Cephes-style: range reduction by `ln 2` with a two-part
/// constant and a degree-6 polynomial (Horner), then scaling by `2^n` through
/// the exponent bits. Every multiply-add is an explicit `f32::mul_add` (one
/// rounding, a vector FMA in the SIMD builds), so every build rounds alike.
/// Relative error about 2 ulp on `[-87, 88]`; inputs are clamped to that
/// interval (so it saturates instead of overflowing). This is the definition
/// of the kernels' exp; they compute `exp_f32(-x)` as [`exp_neg`], which the
/// tests check against it on every f32.
#[cfg(test)]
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

/// `exp(-x)`, the same bits as `exp_f32(-x)` for every non-NaN `x`, with
/// the negation folded into the operations: `clamp(-x, -87, 88)` is
/// `-clamp(x, -88, 87)`, and every later use of the reduced argument
/// `r = -s` is rewritten on `s` (`fma(p, r, c) = fnmadd(p, s, c)`,
/// `fma(p, r * r, r) = fmsub(p, s * s, s)`, `fma(-n, l, -a) = -fma(n, l, a)`),
/// each exact because negation is exact and rounding to nearest is symmetric.
/// One vector operation fewer than `exp_f32(-x)`.
#[inline(always)]
fn exp_neg(x: f32) -> f32 {
    const LOG2E: f32 = std::f32::consts::LOG2_E;
    const LN2_HI: f32 = 0.693_359_4;
    const LN2_LO: f32 = -2.121_944_4e-4;
    const ROUND: f32 = 12_582_912.0;
    let xc = x.clamp(-88.0, 87.0);
    let shifted = (-xc).mul_add(LOG2E, ROUND);
    let n = shifted - ROUND;
    let n_int = (shifted.to_bits() as i32).wrapping_sub(ROUND.to_bits() as i32);
    let s = n.mul_add(LN2_HI, xc);
    let s = n.mul_add(LN2_LO, s);
    let mut p = 1.987_569_1e-4_f32;
    p = (-p).mul_add(s, 1.398_199_9e-3);
    p = (-p).mul_add(s, 8.333_452e-3);
    p = (-p).mul_add(s, 4.166_579_6e-2);
    p = (-p).mul_add(s, 1.666_666_5e-1);
    p = (-p).mul_add(s, 0.5);
    let e = p.mul_add(s * s, -s) + 1.0;
    let scale = f32::from_bits(((n_int + 127) as u32) << 23);
    e * scale
}

#[inline(always)]
fn bias_silu_body(y: &mut [f32], bias: &[f32]) {
    for row in y.chunks_exact_mut(bias.len()) {
        for (v, &b) in row.iter_mut().zip(bias) {
            let x = *v + b;
            *v = x / (1.0 + exp_neg(x));
        }
    }
}

#[inline(always)]
fn silu_body(y: &mut [f32]) {
    for v in y.iter_mut() {
        let x = *v;
        *v = x / (1.0 + exp_neg(x));
    }
}

#[inline(always)]
fn silu_backward_body(g: &mut [f32], u: &[f32]) {
    for (g, &x) in g.iter_mut().zip(u) {
        let s = 1.0 / (1.0 + exp_neg(x));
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
    /// [`bias_silu`] as plain Rust, vectorised by LLVM.
    pub fn bias_silu_auto(y: &mut [f32], bias: &[f32]) => bias_silu_body
}

/// `y[r, c] = silu(y[r, c] + bias[c])` over a row-major matrix whose rows
/// are `bias.len()` wide, with `silu(x) = x / (1 + exp(-x))`.
///
/// On [`Isa::Avx512`] a hand-written loop that scales by `vscalefps` instead
/// of building `2^n` in the exponent bits (the same product: both round the
/// exact `e * 2^n` once); elsewhere [`bias_silu_auto`]. Every path returns
/// the same bits (`every_f32_gives_the_reference_silu_bits_on_every_path`,
/// over all 2^32 inputs in a release build).
pub fn bias_silu(isa: Isa, y: &mut [f32], bias: &[f32]) {
    #[cfg(target_arch = "x86_64")]
    if isa == Isa::Avx512 && isa.supported() {
        // SAFETY: the CPU reports avx512f (checked above).
        return unsafe { avx512::bias_silu(y, bias) };
    }
    bias_silu_auto(isa, y, bias)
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
    /// [`silu`] as plain Rust, vectorised by LLVM.
    pub fn silu_auto(y: &mut [f32]) => silu_body
}

/// SiLU in place, the arithmetic of [`bias_silu`] after its bias:
/// `y = y / (1 + exp(-y))` (on [`Isa::Avx512`] the loop of [`bias_silu`]).
pub fn silu(isa: Isa, y: &mut [f32]) {
    #[cfg(target_arch = "x86_64")]
    if isa == Isa::Avx512 && isa.supported() {
        // SAFETY: the CPU reports avx512f (checked above).
        return unsafe { avx512::silu(y) };
    }
    silu_auto(isa, y)
}

/// [`bias_silu`] of a row-major `y` (an even number of rows, `bias.len()`
/// wide) written into `dst` in interleaved row pairs:
/// `dst[p][2c + q] = silu(y[2p + q][c] + bias[c])`, the layout
/// [`crate::gemm::matmul_pairs`] reads. The same bits as [`bias_silu`].
///
/// # Panics
/// On a CPU without AVX-512F (the only path that needs the layout), or if
/// `y` is not whole row pairs or `dst` is shorter than `y`.
pub fn bias_silu_pairs(y: &[f32], bias: &[f32], dst: &mut [f32]) {
    let w = bias.len();
    assert!(w > 0 && y.len().is_multiple_of(2 * w) && dst.len() >= y.len(), "bias_silu_pairs: whole row pairs");
    #[cfg(target_arch = "x86_64")]
    {
        assert!(Isa::Avx512.supported(), "bias_silu_pairs on a CPU without avx512f");
        // SAFETY: the CPU reports avx512f (checked above).
        unsafe { avx512::bias_silu_pairs(y, bias, dst) }
    }
    #[cfg(not(target_arch = "x86_64"))]
    unreachable!("the pair layout is x86-64 only");
}

#[cfg(target_arch = "x86_64")]
mod avx512 {
    use std::arch::x86_64::*;

    /// [`super::exp_neg`] and the SiLU around it on 16 lanes, the same
    /// operations in the same order except the scaling by `2^n`.
    #[inline(always)]
    unsafe fn silu16(x: __m512) -> __m512 {
        unsafe {
            let c = _mm512_set1_ps;
            let xc = _mm512_min_ps(c(87.0), _mm512_max_ps(c(-88.0), x));
            let shifted = _mm512_fnmadd_ps(xc, c(std::f32::consts::LOG2_E), c(12_582_912.0));
            let n = _mm512_sub_ps(shifted, c(12_582_912.0));
            let s = _mm512_fmadd_ps(n, c(0.693_359_4), xc);
            let s = _mm512_fmadd_ps(n, c(-2.121_944_4e-4), s);
            let mut p = c(1.987_569_1e-4);
            p = _mm512_fnmadd_ps(p, s, c(1.398_199_9e-3));
            p = _mm512_fnmadd_ps(p, s, c(8.333_452e-3));
            p = _mm512_fnmadd_ps(p, s, c(4.166_579_6e-2));
            p = _mm512_fnmadd_ps(p, s, c(1.666_666_5e-1));
            p = _mm512_fnmadd_ps(p, s, c(0.5));
            let e = _mm512_add_ps(_mm512_fmsub_ps(p, _mm512_mul_ps(s, s), s), c(1.0));
            let ex = _mm512_scalef_ps(e, n);
            _mm512_div_ps(x, _mm512_add_ps(c(1.0), ex))
        }
    }

    #[target_feature(enable = "avx512f")]
    pub(super) unsafe fn bias_silu(y: &mut [f32], bias: &[f32]) {
        let w = bias.len();
        let tail = w % 16;
        let mask = ((1_u32 << tail) - 1) as __mmask16;
        for row in y.chunks_exact_mut(w) {
            let mut c0 = 0;
            // SAFETY: every access is inside `row` and `bias` (whole vectors
            // below w - tail, the first `tail` lanes after).
            unsafe {
                while c0 + 16 <= w {
                    let p = row.as_mut_ptr().add(c0);
                    let x = _mm512_add_ps(_mm512_loadu_ps(p), _mm512_loadu_ps(bias.as_ptr().add(c0)));
                    _mm512_storeu_ps(p, silu16(x));
                    c0 += 16;
                }
                if tail > 0 {
                    let p = row.as_mut_ptr().add(c0);
                    let x = _mm512_add_ps(
                        _mm512_maskz_loadu_ps(mask, p),
                        _mm512_maskz_loadu_ps(mask, bias.as_ptr().add(c0)),
                    );
                    _mm512_mask_storeu_ps(p, mask, silu16(x));
                }
            }
        }
    }

    #[target_feature(enable = "avx512f")]
    pub(super) unsafe fn bias_silu_pairs(y: &[f32], bias: &[f32], dst: &mut [f32]) {
        let w = bias.len();
        let tail = w % 16;
        let mask = ((1_u32 << tail) - 1) as __mmask16;
        // Lanes 0..8 and 8..16 of the two rows, zipped.
        let lo = _mm512_setr_epi32(0, 16, 1, 17, 2, 18, 3, 19, 4, 20, 5, 21, 6, 22, 7, 23);
        let hi = _mm512_setr_epi32(8, 24, 9, 25, 10, 26, 11, 27, 12, 28, 13, 29, 14, 30, 15, 31);
        let first = |n: usize| ((1_u32 << n.min(16)) - 1) as __mmask16;
        for (pair, out) in y.chunks_exact(2 * w).zip(dst.chunks_exact_mut(2 * w)) {
            let (r0, r1) = pair.split_at(w);
            let mut c0 = 0;
            // SAFETY: reads inside `r0`, `r1`, `bias` (whole vectors below
            // w - tail, `tail` lanes after) and writes inside `out` (2w floats:
            // 32 per whole vector, 2 tail after).
            unsafe {
                let b = bias.as_ptr();
                while c0 + 16 <= w {
                    let bv = _mm512_loadu_ps(b.add(c0));
                    let x0 = silu16(_mm512_add_ps(_mm512_loadu_ps(r0.as_ptr().add(c0)), bv));
                    let x1 = silu16(_mm512_add_ps(_mm512_loadu_ps(r1.as_ptr().add(c0)), bv));
                    let o = out.as_mut_ptr().add(2 * c0);
                    _mm512_storeu_ps(o, _mm512_permutex2var_ps(x0, lo, x1));
                    _mm512_storeu_ps(o.add(16), _mm512_permutex2var_ps(x0, hi, x1));
                    c0 += 16;
                }
                if tail > 0 {
                    let bv = _mm512_maskz_loadu_ps(mask, b.add(c0));
                    let x0 = silu16(_mm512_add_ps(_mm512_maskz_loadu_ps(mask, r0.as_ptr().add(c0)), bv));
                    let x1 = silu16(_mm512_add_ps(_mm512_maskz_loadu_ps(mask, r1.as_ptr().add(c0)), bv));
                    let o = out.as_mut_ptr().add(2 * c0);
                    _mm512_mask_storeu_ps(o, first(2 * tail), _mm512_permutex2var_ps(x0, lo, x1));
                    if tail > 8 {
                        _mm512_mask_storeu_ps(o.add(16), first(2 * tail - 16), _mm512_permutex2var_ps(x0, hi, x1));
                    }
                }
            }
        }
    }

    #[target_feature(enable = "avx512f")]
    pub(super) unsafe fn silu(y: &mut [f32]) {
        let mut chunks = y.chunks_exact_mut(16);
        for v in &mut chunks {
            // SAFETY: `v` is 16 floats.
            unsafe { _mm512_storeu_ps(v.as_mut_ptr(), silu16(_mm512_loadu_ps(v.as_ptr()))) };
        }
        let rest = chunks.into_remainder();
        let mask = ((1_u32 << rest.len()) - 1) as __mmask16;
        // SAFETY: the first rest.len() < 16 lanes are inside `rest`.
        unsafe {
            let x = _mm512_maskz_loadu_ps(mask, rest.as_ptr());
            _mm512_mask_storeu_ps(rest.as_mut_ptr(), mask, silu16(x));
        }
    }
}

dispatch! {
    /// FiLM over the cross product: row `k * N_a + j` of `out` is
    /// `gamma[k] * emb[j] + beta[k]` (all rows `width` wide).
    pub fn film(gamma: &[f32], beta: &[f32], emb: &[f32], width: usize, out: &mut [f32]) => film_body
}

/// `silu(x)` of one value with the same arithmetic as [`bias_silu`].
#[cfg(test)]
fn silu_scalar(x: f32) -> f32 {
    x / (1.0 + exp_neg(x))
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

    /// Every non-NaN f32 (every one in a release build: `cargo test --release
    /// -p outcome-head every_f32`; every 997th bit pattern and all of
    /// [-2, 2] in steps of 2^-12 in the unoptimised build `make test` runs):
    /// the folded `exp_neg(x)` is `exp_f32(-x)`, and the SiLU of every path
    /// (the AVX-512 loop with `vscalefps`, the LLVM-vectorised builds, the
    /// pair-interleaving epilogue) is `x / (1 + exp_f32(-x))`, bit for bit.
    /// NaN gives NaN everywhere.
    #[test]
    fn every_f32_gives_the_reference_silu_bits_on_every_path() {
        let stride: u64 = if cfg!(debug_assertions) { 997 } else { 1 };
        const CHUNK: u64 = 1 << 16;
        let specials =
            [-0.0, f32::INFINITY, f32::NEG_INFINITY, f32::NAN, f32::MAX, f32::MIN, 1e-40, -1e-40, 87.0, -88.0];
        let dense: Vec<f32> = (-8192..=8192).map(|i| i as f32 / 4096.0).chain(specials).collect();
        let chunks = (0..(1_u64 << 32) / (CHUNK * stride))
            .map(|c| (0..CHUNK).map(|i| f32::from_bits(((c * CHUNK + i) * stride) as u32)).collect::<Vec<f32>>());
        let reference = |x: f32| x / (1.0 + exp_f32(-x));
        let same = |a: f32, b: f32| a.to_bits() == b.to_bits() || (a.is_nan() && b.is_nan());
        let paths: Vec<Isa> = Isa::ALL.into_iter().filter(|i| i.supported()).collect();
        let width = 64;
        // -0.0, not 0.0: x + -0.0 is x for every x, -0.0 included.
        let zeros = vec![-0.0_f32; width];
        for chunk in chunks.chain(std::iter::once(dense)) {
            // Whole row pairs for the pair epilogue: pad with zeros.
            let mut base = chunk.to_vec();
            base.resize(chunk.len().div_ceil(2 * width) * 2 * width, 0.0);
            let want: Vec<f32> = base.iter().map(|&x| reference(x)).collect();
            for (&x, &w) in base.iter().zip(&want) {
                assert!(same(exp_neg(x), exp_f32(-x)), "exp_neg({x:e}) ({:#x})", x.to_bits());
                assert!(same(silu_scalar(x), w), "silu_scalar({x:e})");
            }
            let check = |got: &[f32], what: &str| {
                for (i, (&g, &w)) in got.iter().zip(&want).enumerate() {
                    assert!(same(g, w), "{what}: silu({:e}) = {g:e}, reference {w:e}", base[i]);
                }
            };
            for &isa in &paths {
                let mut y = base.clone();
                silu(isa, &mut y);
                check(&y, isa.name());
                let mut y = base.clone();
                bias_silu(isa, &mut y, &zeros);
                check(&y, isa.name());
            }
            if Isa::Avx512.supported() {
                let mut zipped = vec![0.0; base.len()];
                bias_silu_pairs(&base, &zeros, &mut zipped);
                let unzipped: Vec<f32> = (0..base.len())
                    .map(|i| {
                        let (pair, rest) = (i / (2 * width), i % (2 * width));
                        let (q, c) = (rest / width, rest % width);
                        zipped[pair * 2 * width + 2 * c + q]
                    })
                    .collect();
                check(&unzipped, "pairs");
            }
        }
    }

    /// The pair epilogue on widths off the vector size: rows 2p and 2p + 1
    /// zipped, with the bias, the same bits as `bias_silu`.
    #[test]
    fn bias_silu_pairs_zips_rows_with_the_same_bits() {
        if !Isa::Avx512.supported() {
            return;
        }
        for width in [1, 7, 8, 9, 15, 16, 17, 33, 256] {
            for rows in [2, 4, 10] {
                let bias: Vec<f32> = (0..width).map(|i| (i as f32 - 3.0) * 0.37).collect();
                let base: Vec<f32> = (0..rows * width).map(|i| ((i * 7919) % 211) as f32 * 0.11 - 11.0).collect();
                let mut plain = base.clone();
                bias_silu(Isa::Scalar, &mut plain, &bias);
                let mut zipped = vec![f32::NAN; rows * width + 5];
                bias_silu_pairs(&base, &bias, &mut zipped);
                for r in 0..rows {
                    for c in 0..width {
                        let got = zipped[(r / 2) * 2 * width + 2 * c + r % 2];
                        assert_eq!(got.to_bits(), plain[r * width + c].to_bits(), "width {width} row {r} col {c}");
                    }
                }
                assert!(zipped[rows * width..].iter().all(|x| x.is_nan()), "wrote past the pairs");
            }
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
