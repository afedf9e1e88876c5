//! A measured single-core f32 FMA peak, the denominator of the benchmark's
//! `peak_fraction`.
//!
//! The peak is measured, not computed from a nominal clock (turbo makes the
//! nominal figure wrong): a register-resident loop of 12 independent
//! accumulators, each a vector fused multiply-add per iteration (512-bit for
//! the AVX-512 path, 256-bit for the AVX2 path), so that no load, store or
//! dependency limits it. Flops = iterations x 12 x lanes x 2. Best of 40 short timed runs.
//! [`fma_peak_gflops_for`] measures the peak of one kernel path
//! ([`crate::gemm::Isa`]), the denominator for a head run on that path.

use std::time::Instant;

use crate::gemm::Isa;

/// Measured f32 FMA throughput of one core in GFLOP/s, and the vector width
/// (lanes) used, with the vectors of the process's default kernel path
/// ([`crate::gemm::isa`]: the widest the CPU reports, AVX-512F else AVX2 +
/// FMA, unless `OB_ISA` forces one; the widest if `OB_ISA` is invalid):
/// the denominator for a head loaded in this process. `None` on the scalar
/// path.
pub fn fma_peak_gflops() -> Option<(f64, usize)> {
    let isa = crate::gemm::isa().unwrap_or_else(|_| Isa::widest());
    fma_peak_gflops_for(isa).map(|g| (g, isa.lanes()))
}

/// Measured f32 FMA throughput of one core in GFLOP/s with the vectors of
/// `isa`; `None` for the scalar path or a path this CPU lacks.
pub fn fma_peak_gflops_for(isa: Isa) -> Option<f64> {
    if !isa.supported() {
        return None;
    }
    match isa {
        Isa::Scalar => None,
        #[cfg(target_arch = "x86_64")]
        // SAFETY: avx512f is reported by the CPU (checked above).
        Isa::Avx512 => Some(best(|n| unsafe { x86::fma512(n) }, 16)),
        #[cfg(target_arch = "x86_64")]
        // SAFETY: avx2 and fma are reported by the CPU (checked above).
        Isa::Avx2 => Some(best(|n| unsafe { x86::fma256(n) }, 8)),
        #[cfg(not(target_arch = "x86_64"))]
        _ => None,
    }
}

/// The best of many short timed runs (about 2 ms each at 200 GFLOP/s), after
/// a warm-up: on a shared core a short run is likelier to run uninterrupted,
/// and the best run is the one that did.
fn best(run: impl Fn(u64) -> f32, lanes: usize) -> f64 {
    let iters: u64 = 1_000_000;
    let mut best = 0.0_f64;
    let mut sink = run(4 * iters);
    for _ in 0..40 {
        let t = Instant::now();
        sink += run(iters);
        let secs = t.elapsed().as_secs_f64();
        best = best.max((iters * 12 * lanes as u64 * 2) as f64 / secs / 1e9);
    }
    std::hint::black_box(sink);
    best
}

#[cfg(target_arch = "x86_64")]
mod x86 {
    use std::arch::x86_64::*;

    macro_rules! fma_loop {
        ($name:ident, $feat:literal, $t:ty, $set1:ident, $fmadd:ident, $add:ident, $store:ident, $lanes:expr) => {
            #[target_feature(enable = $feat)]
            pub unsafe fn $name(iters: u64) -> f32 {
                let a = $set1(0.999_999);
                let b = $set1(1e-7);
                let mut acc: [$t; 12] = [$set1(1.0); 12];
                for _ in 0..iters {
                    for x in acc.iter_mut() {
                        *x = $fmadd(*x, a, b);
                    }
                }
                let mut total = acc[0];
                for x in &acc[1..] {
                    total = $add(total, *x);
                }
                let mut out = [0.0_f32; $lanes];
                // SAFETY: `out` holds exactly one vector of f32 lanes.
                unsafe { $store(out.as_mut_ptr(), total) };
                out.iter().sum()
            }
        };
    }

    fma_loop!(fma256, "avx2,fma", __m256, _mm256_set1_ps, _mm256_fmadd_ps, _mm256_add_ps, _mm256_storeu_ps, 8);
    fma_loop!(fma512, "avx512f", __m512, _mm512_set1_ps, _mm512_fmadd_ps, _mm512_add_ps, _mm512_storeu_ps, 16);
}
