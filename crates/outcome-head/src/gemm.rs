//! The head's matrix products, with one summation order on every CPU.
//!
//! Every product here is `y[r][c] = sum_t a[r][t] * B[t][c]` for row-major
//! `a` (rows x T) and `y` (rows x C): the forward pass of a layer
//! (`B[t][c] = W[c][t]`, T = n_in, C = n_out) and its reverse pass
//! `g_x = g_y W` (`B[t][c] = W[t][c]`, T = n_out, C = n_in).
//!
//! # Summation order
//!
//! Each output is one chain of fused multiply-adds, in a fixed order:
//!
//! ```text
//! acc = 0.0
//! for t in 0..T:  acc = fma(a[r][t], B[t][c], acc)     (one rounding per term)
//! y[r][c] = acc
//! ```
//!
//! The vector paths run that chain for 8 (AVX2) or 16 (AVX-512) outputs `c`
//! side by side in the lanes of one register, and the scalar path runs it with
//! `f32::mul_add`; no path splits, reorders or pairs the terms of one output.
//! So the AVX-512F, AVX2 + FMA and scalar paths return identical bits, for
//! any thread count and any split of the rows (an output depends only on its
//! own row). A bias, SiLU or other element-wise step runs after the chain
//! (`crate::kernels`, the same operations on every path).
//!
//! # Paths and dispatch
//!
//! [`Isa`] names the three paths. The process default is the widest the CPU
//! reports (AVX-512F, else AVX2 + FMA, else scalar), or the one named by the
//! environment variable [`ISA_ENV`] (`OB_ISA` = `scalar` | `avx2` | `avx512`),
//! read once per process; a value naming a path the CPU lacks, or an unknown
//! value, is refused ([`isa`] returns the error, and `Head::load` with it).
//! [`active_isa`] names the default path; a loaded head reports its own
//! (`Head::isa`, which `Head::with_isa` changes for tests and replay).
//!
//! # Blocking and packing
//!
//! `B` is packed once (when a layer is loaded) by [`PackedB::new`] for one
//! vector path: columns are cut into panels of `NR` vectors (`NR * lanes`
//! columns; the last panel narrower, its last vector zero-padded), and each
//! panel is stored t-major, so the kernel reads it front to back (the scalar
//! path reads B row-major). The micro-kernel keeps an `MR x NR` block of
//! accumulator registers: per t it loads `NR` vectors of B, broadcasts `MR`
//! values of `a` and issues `MR * NR` independent fused multiply-adds, four
//! t-steps per loop trip (still in t order) so that the loop's own
//! instructions do not take FMA issue slots. AVX-512: MR = 8, NR = 3 (24 of
//! the 32 zmm registers hold accumulators); AVX2: MR = 6, NR = 2 (12 of the
//! 16 ymm registers). Rows go in super-blocks of 8 row blocks (64 rows on
//! AVX-512): for each panel, every row block of the super-block in turn, so a
//! panel (48 columns x 256 t = 48 KB for the 256 x 256 trunk) is fetched from
//! L2 once per super-block. Partial row blocks and panels run the same kernel
//! with fewer rows or vectors; the last partial vector is stored with a mask.
//! A panel of one vector (the last 16 columns of a 256-wide layer on
//! AVX-512) runs 16-row tiles instead of 8, so that 16 independent chains,
//! not 8, cover the FMA latency (16 columns x 256 rows x 256 t: 13.6 us
//! instead of 14.1 us, AVX-512 Xeon, 1 thread). The epilogue (bias, SiLU) runs on
//! each finished super-block while it is in cache. The packed panels start
//! on a cache line ([`crate::aligned`]): packed into a plain `Vec`, every
//! vector load of them split two lines, and the 256 x 256 x 256 product took
//! 190 us instead of 180 us (AVX-512 Xeon, 1 thread).
//!
//! # Narrow layers: row pairs
//!
//! The output layer (6 outputs) fills 6 of a vector's 16 lanes under the
//! scheme above. On AVX-512, [`matmul_pairs`] takes its input rows zipped in
//! pairs (`a[p][2t + q] = x[2p + q][t]`, the layout the previous layer's
//! SiLU epilogue writes) and B packed by [`PairedB`] with each column twice;
//! one 64-bit broadcast puts both rows' value of t in every lane pair, so one
//! vector holds both rows' outputs (12 of 16 lanes): about 7 us instead of
//! 13.7 us for 256 x 256 x 6. Each output is still the chain above, so the bits
//! are those of [`matmul`].

use std::sync::OnceLock;

use crate::aligned::Aligned;
use crate::error::{Error, Result};

/// The environment variable that forces a path: `scalar`, `avx2` or `avx512`.
pub const ISA_ENV: &str = "OB_ISA";

/// A kernel path.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub enum Isa {
    /// Portable scalar code (`f32::mul_add`).
    Scalar,
    /// 256-bit AVX2 + FMA, 8 lanes.
    Avx2,
    /// 512-bit AVX-512F, 16 lanes.
    Avx512,
}

impl Isa {
    /// Every path, narrowest first.
    pub const ALL: [Isa; 3] = [Isa::Scalar, Isa::Avx2, Isa::Avx512];

    /// The name [`ISA_ENV`] takes and the benchmarks print.
    pub fn name(self) -> &'static str {
        match self {
            Isa::Scalar => "scalar",
            Isa::Avx2 => "avx2",
            Isa::Avx512 => "avx512",
        }
    }

    /// The path named `name` (as [`Isa::name`] writes it).
    pub fn from_name(name: &str) -> Option<Isa> {
        Isa::ALL.into_iter().find(|i| i.name() == name)
    }

    /// f32 lanes of one vector register (1 for scalar).
    pub fn lanes(self) -> usize {
        match self {
            Isa::Scalar => 1,
            Isa::Avx2 => 8,
            Isa::Avx512 => 16,
        }
    }

    /// Whether this CPU can run the path.
    pub fn supported(self) -> bool {
        match self {
            Isa::Scalar => true,
            #[cfg(target_arch = "x86_64")]
            Isa::Avx2 => std::arch::is_x86_feature_detected!("avx2") && std::arch::is_x86_feature_detected!("fma"),
            #[cfg(target_arch = "x86_64")]
            Isa::Avx512 => Isa::Avx2.supported() && std::arch::is_x86_feature_detected!("avx512f"),
            #[cfg(not(target_arch = "x86_64"))]
            Isa::Avx2 | Isa::Avx512 => false,
        }
    }

    /// The widest path this CPU supports.
    pub fn widest() -> Isa {
        Isa::ALL.into_iter().rev().find(|i| i.supported()).unwrap_or(Isa::Scalar)
    }

    /// The path selected by a value of [`ISA_ENV`] (`None`: unset, the widest).
    ///
    /// # Errors
    /// [`Error::InvalidArgument`] for an unknown name or a path this CPU lacks.
    pub fn select(value: Option<&str>) -> Result<Isa> {
        let Some(value) = value else { return Ok(Isa::widest()) };
        let bad = |message: String| Error::InvalidArgument { name: ISA_ENV, message };
        let isa = Isa::from_name(value.trim())
            .ok_or_else(|| bad(format!("unknown value {value:?}; expected scalar, avx2 or avx512")))?;
        if !isa.supported() {
            return Err(bad(format!(
                "{} is not supported by this CPU (widest supported: {})",
                isa.name(),
                Isa::widest().name()
            )));
        }
        Ok(isa)
    }
}

/// The process's default path: [`ISA_ENV`] if set, else the widest supported
/// (read once; later changes of the variable are not seen).
///
/// # Errors
/// [`Error::InvalidArgument`] when [`ISA_ENV`] holds an unknown name or names
/// a path this CPU lacks.
pub fn isa() -> Result<Isa> {
    static SELECTED: OnceLock<std::result::Result<Isa, String>> = OnceLock::new();
    let sel = SELECTED.get_or_init(|| {
        let value = std::env::var(ISA_ENV).ok();
        Isa::select(value.as_deref()).map_err(|e| match e {
            Error::InvalidArgument { message, .. } => message,
            other => other.to_string(),
        })
    });
    sel.clone().map_err(|message| Error::InvalidArgument { name: ISA_ENV, message })
}

/// The name of the path the kernels run by default in this process
/// (`"scalar"`, `"avx2"` or `"avx512"`, see [`isa`]).
///
/// # Panics
/// If [`ISA_ENV`] is invalid; `Head::load` refuses such a value first.
#[allow(clippy::panic)]
pub fn active_isa() -> &'static str {
    match isa() {
        Ok(i) => i.name(),
        Err(e) => panic!("{e}"),
    }
}

/// Micro-kernel shape (MR rows x NR vectors) of a path.
fn blocking(isa: Isa) -> (usize, usize) {
    match isa {
        Isa::Scalar => (1, 1),
        Isa::Avx2 => (6, 2),
        Isa::Avx512 => (8, 3),
    }
}

/// `B` (T x C) packed for the kernels of one path (see the module doc).
#[derive(Debug, Clone)]
pub struct PackedB {
    isa: Isa,
    t: usize,
    c: usize,
    data: Aligned,
}

impl PackedB {
    /// Packs `B[t][c] = get(t, c)` for `t < t_len`, `c < c_len` for `isa`.
    pub fn new(isa: Isa, t_len: usize, c_len: usize, get: impl Fn(usize, usize) -> f32) -> Self {
        let lanes = isa.lanes();
        let (_, nr) = blocking(isa);
        // The scalar path reads B as one row-major panel.
        let pw = if isa == Isa::Scalar { c_len.max(1) } else { nr * lanes };
        let mut data = Vec::with_capacity(t_len * c_len.div_ceil(lanes) * lanes);
        let mut c0 = 0;
        while c0 < c_len {
            let width = pw.min(c_len - c0).div_ceil(lanes) * lanes;
            for t in 0..t_len {
                for c in c0..c0 + width {
                    data.push(if c < c_len { get(t, c) } else { 0.0 });
                }
            }
            c0 += pw;
        }
        Self { isa, t: t_len, c: c_len, data: Aligned::from_slice(&data) }
    }

    /// `B = W^T` for a row-major `W` (`c_len x t_len`): the forward pass of a
    /// layer with `n_out = c_len`, `n_in = t_len`.
    pub fn transposed(isa: Isa, w: &[f32], c_len: usize, t_len: usize) -> Self {
        assert_eq!(w.len(), c_len * t_len, "W is {c_len} x {t_len}");
        Self::new(isa, t_len, c_len, |t, c| w[c * t_len + t])
    }

    /// `B = W` for a row-major `W` (`t_len x c_len`): the reverse pass of a
    /// layer with `n_out = t_len`, `n_in = c_len`.
    pub fn plain(isa: Isa, w: &[f32], t_len: usize, c_len: usize) -> Self {
        assert_eq!(w.len(), t_len * c_len, "W is {t_len} x {c_len}");
        Self::new(isa, t_len, c_len, |t, c| w[t * c_len + c])
    }

    /// The path this packing is for.
    pub fn isa(&self) -> Isa {
        self.isa
    }

    /// Rows of B (the summation length T).
    pub fn t(&self) -> usize {
        self.t
    }

    /// Columns of B (the output width C).
    pub fn c(&self) -> usize {
        self.c
    }
}

/// `y = a B` for `rows` rows of `a` (row-major rows x T) into `y` (row-major
/// rows x C), on the path `b` was packed for. `epilogue` is called on each
/// finished block of whole rows of `y` (at most 64 rows, in order), while the
/// block is still in cache: the bias and activation of a layer.
///
/// # Panics
/// If `a` or `y` is shorter than `rows` rows.
pub fn matmul(a: &[f32], rows: usize, b: &PackedB, y: &mut [f32], epilogue: &mut dyn FnMut(&mut [f32])) {
    let (t, c) = (b.t, b.c);
    let a = &a[..rows * t];
    let y = &mut y[..rows * c];
    if rows == 0 || c == 0 {
        return;
    }
    match b.isa {
        Isa::Scalar => scalar::matmul(a, rows, b, y, epilogue),
        #[cfg(target_arch = "x86_64")]
        Isa::Avx2 => {
            assert!(Isa::Avx2.supported(), "avx2 + fma path on a CPU without them");
            // SAFETY: the CPU reports avx2 and fma (checked above).
            unsafe { x86::matmul_avx2(a, rows, b, y, epilogue) }
        }
        #[cfg(target_arch = "x86_64")]
        Isa::Avx512 => {
            assert!(Isa::Avx512.supported(), "avx512f path on a CPU without it");
            // SAFETY: the CPU reports avx512f, avx2 and fma (checked above).
            unsafe { x86::matmul_avx512(a, rows, b, y, epilogue) }
        }
        #[cfg(not(target_arch = "x86_64"))]
        _ => unreachable!("vector paths are x86-64 only"),
    }
}

/// `B` of a narrow layer (at most [`PairedB::MAX_C`] outputs) packed for
/// [`matmul_pairs`]: per t, one 16-float vector holding `B[t][c]` twice, in
/// lanes `2c` and `2c + 1`, and zeros beyond lane `2C`.
#[derive(Debug, Clone)]
pub struct PairedB {
    t: usize,
    c: usize,
    data: Aligned,
}

impl PairedB {
    /// The widest layer the pair kernel takes: two rows of it fill 16 lanes.
    pub const MAX_C: usize = 8;

    /// `B = W^T` for a row-major `W` (`c_len x t_len`), as [`PackedB::transposed`];
    /// `None` when `c_len` is 0 or over [`PairedB::MAX_C`].
    pub fn transposed(w: &[f32], c_len: usize, t_len: usize) -> Option<Self> {
        assert_eq!(w.len(), c_len * t_len, "W is {c_len} x {t_len}");
        if c_len == 0 || c_len > Self::MAX_C {
            return None;
        }
        let mut data = Aligned::default();
        data.grow(t_len * 16);
        for (t, lanes) in data.as_mut_slice().chunks_exact_mut(16).enumerate() {
            for c in 0..c_len {
                lanes[2 * c] = w[c * t_len + t];
                lanes[2 * c + 1] = w[c * t_len + t];
            }
        }
        Some(Self { t: t_len, c: c_len, data })
    }
}

/// [`matmul`] for a narrow layer on the AVX-512F path, from rows stored in
/// interleaved pairs: `a[p][2t + q]` is `x[2p + q][t]` (rows 2p and 2p + 1
/// zipped, as `kernels::bias_silu_pairs` writes them), for an even `rows`;
/// `y` is row-major `rows x C` as from [`matmul`].
///
/// With C = 6, [`matmul`] fills 6 of a vector's 16 lanes; here one vector
/// holds both rows of a pair (lane `2c + q`, the pair's two values of t
/// broadcast as one 64-bit element), so 12 of 16. Each output is still the
/// one chain of the module doc, `fma(x[r][t], B[t][c], acc)` in t order: the
/// same bits as [`matmul`] on every path.
///
/// # Panics
/// On a CPU without AVX-512F, for an odd `rows`, or if `a` or `y` is short.
pub fn matmul_pairs(a: &[f32], rows: usize, b: &PairedB, y: &mut [f32]) {
    assert!(rows.is_multiple_of(2), "matmul_pairs takes row pairs, got {rows} rows");
    let a = &a[..rows * b.t];
    let y = &mut y[..rows * b.c];
    #[cfg(target_arch = "x86_64")]
    {
        assert!(Isa::Avx512.supported(), "avx512f pair kernel on a CPU without it");
        // SAFETY: the CPU reports avx512f (checked above); the slices hold
        // `rows` rows (checked by the slicing above).
        unsafe { x86::matmul_pairs_avx512(a, rows / 2, b.t, b.data.as_slice(), b.c, y) }
    }
    #[cfg(not(target_arch = "x86_64"))]
    {
        let _ = (a, y);
        unreachable!("the pair kernel is x86-64 only");
    }
}

mod scalar {
    use super::PackedB;

    #[inline(always)]
    fn body(a: &[f32], rows: usize, b: &PackedB, y: &mut [f32], epilogue: &mut dyn FnMut(&mut [f32])) {
        // Scalar packing: one panel, B row-major t x c.
        let (t_len, c) = (b.t, b.c);
        const BLOCK: usize = 8;
        for r0 in (0..rows).step_by(BLOCK) {
            let r1 = (r0 + BLOCK).min(rows);
            for r in r0..r1 {
                let acc = &mut y[r * c..(r + 1) * c];
                acc.fill(0.0);
                let ar = &a[r * t_len..(r + 1) * t_len];
                for (t, &av) in ar.iter().enumerate() {
                    let brow = &b.data.as_slice()[t * c..(t + 1) * c];
                    for (o, &bv) in acc.iter_mut().zip(brow) {
                        *o = av.mul_add(bv, *o);
                    }
                }
            }
            epilogue(&mut y[r0 * c..r1 * c]);
        }
    }

    /// The scalar chain; on a CPU with FMA compiled with it enabled, so that
    /// `mul_add` is one instruction instead of a libm call (the same exactly
    /// rounded result either way).
    pub(super) fn matmul(a: &[f32], rows: usize, b: &PackedB, y: &mut [f32], epilogue: &mut dyn FnMut(&mut [f32])) {
        #[cfg(target_arch = "x86_64")]
        {
            #[target_feature(enable = "fma")]
            fn with_fma(a: &[f32], rows: usize, b: &PackedB, y: &mut [f32], epilogue: &mut dyn FnMut(&mut [f32])) {
                body(a, rows, b, y, epilogue)
            }
            if std::arch::is_x86_feature_detected!("fma") {
                // SAFETY: the CPU reports fma.
                return unsafe { with_fma(a, rows, b, y, epilogue) };
            }
        }
        body(a, rows, b, y, epilogue)
    }
}

#[cfg(target_arch = "x86_64")]
mod x86 {
    use std::arch::x86_64::*;

    use super::{PackedB, blocking};

    /// The vector operations the micro-kernel needs.
    trait Simd {
        type V: Copy;
        const LANES: usize;
        unsafe fn zero() -> Self::V;
        unsafe fn splat(p: *const f32) -> Self::V;
        unsafe fn load(p: *const f32) -> Self::V;
        /// `a * b + c`, one rounding.
        unsafe fn fmadd(a: Self::V, b: Self::V, c: Self::V) -> Self::V;
        unsafe fn store(p: *mut f32, v: Self::V);
        /// Stores the first `n < LANES` lanes.
        unsafe fn store_first(p: *mut f32, v: Self::V, n: usize);
    }

    struct Avx2;
    struct Avx512;

    impl Simd for Avx2 {
        type V = __m256;
        const LANES: usize = 8;
        #[inline(always)]
        unsafe fn zero() -> __m256 {
            unsafe { _mm256_setzero_ps() }
        }
        #[inline(always)]
        unsafe fn splat(p: *const f32) -> __m256 {
            unsafe { _mm256_broadcast_ss(&*p) }
        }
        #[inline(always)]
        unsafe fn load(p: *const f32) -> __m256 {
            unsafe { _mm256_loadu_ps(p) }
        }
        #[inline(always)]
        unsafe fn fmadd(a: __m256, b: __m256, c: __m256) -> __m256 {
            unsafe { _mm256_fmadd_ps(a, b, c) }
        }
        #[inline(always)]
        unsafe fn store(p: *mut f32, v: __m256) {
            unsafe { _mm256_storeu_ps(p, v) }
        }
        #[inline(always)]
        unsafe fn store_first(p: *mut f32, v: __m256, n: usize) {
            unsafe {
                let idx = _mm256_setr_epi32(0, 1, 2, 3, 4, 5, 6, 7);
                let mask = _mm256_cmpgt_epi32(_mm256_set1_epi32(n as i32), idx);
                _mm256_maskstore_ps(p, mask, v)
            }
        }
    }

    impl Simd for Avx512 {
        type V = __m512;
        const LANES: usize = 16;
        #[inline(always)]
        unsafe fn zero() -> __m512 {
            unsafe { _mm512_setzero_ps() }
        }
        #[inline(always)]
        unsafe fn splat(p: *const f32) -> __m512 {
            unsafe { _mm512_set1_ps(*p) }
        }
        #[inline(always)]
        unsafe fn load(p: *const f32) -> __m512 {
            unsafe { _mm512_loadu_ps(p) }
        }
        #[inline(always)]
        unsafe fn fmadd(a: __m512, b: __m512, c: __m512) -> __m512 {
            unsafe { _mm512_fmadd_ps(a, b, c) }
        }
        #[inline(always)]
        unsafe fn store(p: *mut f32, v: __m512) {
            unsafe { _mm512_storeu_ps(p, v) }
        }
        #[inline(always)]
        unsafe fn store_first(p: *mut f32, v: __m512, n: usize) {
            unsafe { _mm512_mask_storeu_ps(p, ((1_u32 << n) - 1) as __mmask16, v) }
        }
    }

    /// One step of the chain, t advancing by one, for every accumulator of a
    /// tile: `ap` points at `a[row 0][t]`, `bp` at `B[t]` of the panel.
    #[inline(always)]
    unsafe fn step<S: Simd, const MR: usize, const NV: usize>(
        acc: &mut [[S::V; NV]; MR],
        ap: *const f32,
        lda: usize,
        bp: *const f32,
    ) {
        unsafe {
            let mut bv = [S::zero(); NV];
            for v in 0..NV {
                bv[v] = S::load(bp.add(v * S::LANES));
            }
            for i in 0..MR {
                let av = S::splat(ap.add(i * lda));
                for v in 0..NV {
                    acc[i][v] = S::fmadd(av, bv[v], acc[i][v]);
                }
            }
        }
    }

    /// One `MR x NV`-vector tile: `a` points at row 0, column 0 of the row
    /// block (row stride `lda`), `b` at the panel (t-major, `NV * LANES`
    /// floats per t), `y` at the tile's first output (row stride `ldy`), of
    /// which the first `cols` columns are stored.
    #[inline(always)]
    unsafe fn tile<S: Simd, const MR: usize, const NV: usize>(
        a: *const f32,
        lda: usize,
        b: *const f32,
        t_len: usize,
        y: *mut f32,
        ldy: usize,
        cols: usize,
    ) {
        unsafe {
            let mut acc = [[S::zero(); NV]; MR];
            let mut bp = b;
            let mut ap = a;
            // Unrolled by UNROLL steps (still in t order) so that the loop's
            // pointer and counter updates do not take the FMA ports' slots.
            const UNROLL: usize = 4;
            for _ in 0..t_len / UNROLL {
                for u in 0..UNROLL {
                    step::<S, MR, NV>(&mut acc, ap.add(u), lda, bp.add(u * NV * S::LANES));
                }
                bp = bp.add(UNROLL * NV * S::LANES);
                ap = ap.add(UNROLL);
            }
            for _ in 0..t_len % UNROLL {
                step::<S, MR, NV>(&mut acc, ap, lda, bp);
                bp = bp.add(NV * S::LANES);
                ap = ap.add(1);
            }
            for i in 0..MR {
                let yr = y.add(i * ldy);
                for v in 0..NV {
                    let col = v * S::LANES;
                    if col + S::LANES <= cols {
                        S::store(yr.add(col), acc[i][v]);
                    } else if col < cols {
                        S::store_first(yr.add(col), acc[i][v], cols - col);
                    }
                }
            }
        }
    }

    /// [`tile`] with the row count `mr` (1..=8) chosen at run time.
    #[inline(always)]
    unsafe fn tile_rows<S: Simd, const NV: usize>(
        mr: usize,
        a: *const f32,
        lda: usize,
        b: *const f32,
        t_len: usize,
        y: *mut f32,
        ldy: usize,
        cols: usize,
    ) {
        unsafe {
            match mr {
                1 => tile::<S, 1, NV>(a, lda, b, t_len, y, ldy, cols),
                2 => tile::<S, 2, NV>(a, lda, b, t_len, y, ldy, cols),
                3 => tile::<S, 3, NV>(a, lda, b, t_len, y, ldy, cols),
                4 => tile::<S, 4, NV>(a, lda, b, t_len, y, ldy, cols),
                5 => tile::<S, 5, NV>(a, lda, b, t_len, y, ldy, cols),
                6 => tile::<S, 6, NV>(a, lda, b, t_len, y, ldy, cols),
                7 => tile::<S, 7, NV>(a, lda, b, t_len, y, ldy, cols),
                8 => tile::<S, 8, NV>(a, lda, b, t_len, y, ldy, cols),
                16 if NV == 1 => tile::<S, 16, 1>(a, lda, b, t_len, y, ldy, cols),
                9..=15 if NV == 1 => {
                    tile::<S, 8, 1>(a, lda, b, t_len, y, ldy, cols);
                    tile_rows::<S, 1>(mr - 8, a.add(8 * lda), lda, b, t_len, y.add(8 * ldy), ldy, cols);
                }
                _ => unreachable!("row block of {mr}"),
            }
        }
    }

    /// Row blocks per super-block: all panels of B are run over GROUP * MR
    /// rows before the next rows, so each panel is read from L2 once per
    /// super-block and stays in L1 across its row blocks.
    const GROUP: usize = 8;

    #[inline(always)]
    unsafe fn matmul_simd<S: Simd>(
        a: &[f32],
        rows: usize,
        b: &PackedB,
        y: &mut [f32],
        epilogue: &mut dyn FnMut(&mut [f32]),
    ) {
        let (mr_max, nr) = blocking(b.isa);
        let (t_len, c) = (b.t, b.c);
        let pw = nr * S::LANES;
        debug_assert!(a.len() >= rows * t_len && y.len() >= rows * c);
        debug_assert_eq!(b.data.len(), t_len * c.div_ceil(S::LANES) * S::LANES);
        let sb = mr_max * GROUP;
        let mut s0 = 0;
        while s0 < rows {
            let s1 = rows.min(s0 + sb);
            let mut c0 = 0;
            while c0 < c {
                let cols = pw.min(c - c0);
                let nv = cols.div_ceil(S::LANES);
                let mut r0 = s0;
                // A one-vector panel (the last 16 columns at h = 256) on
                // AVX-512: 16 rows a tile, so that 16 chains of fused
                // multiply-adds, not 8, hide the FMA latency.
                let mr_here = if nv == 1 && S::LANES == 16 { 2 * mr_max } else { mr_max };
                while r0 < s1 {
                    let mr = mr_here.min(s1 - r0);
                    // SAFETY: rows r0..r0 + mr of `a` and `y` exist (slices checked
                    // by the caller); panel c0 starts at c0 * t_len in the packing
                    // and holds t_len * nv * LANES floats; columns c0..c0 + cols of
                    // `y` are inside each row.
                    unsafe {
                        let ap = a.as_ptr().add(r0 * t_len);
                        let bp = b.data.as_slice().as_ptr().add(c0 * t_len);
                        let yp = y.as_mut_ptr().add(r0 * c + c0);
                        match nv {
                            1 => tile_rows::<S, 1>(mr, ap, t_len, bp, t_len, yp, c, cols),
                            2 => tile_rows::<S, 2>(mr, ap, t_len, bp, t_len, yp, c, cols),
                            3 => tile_rows::<S, 3>(mr, ap, t_len, bp, t_len, yp, c, cols),
                            _ => unreachable!("panel of {nv} vectors"),
                        }
                    }
                    r0 += mr;
                }
                c0 += pw;
            }
            epilogue(&mut y[s0 * c..s1 * c]);
            s0 = s1;
        }
    }

    /// One t-step of [`pair_tile`]: `ap` points at pair 0's two values of t
    /// (pair stride `lda`), `bp` at the duplicated B of t.
    #[inline(always)]
    unsafe fn pair_step<const MP: usize>(acc: &mut [__m512; MP], ap: *const f32, lda: usize, bp: *const f32) {
        unsafe {
            let bv = _mm512_loadu_ps(bp);
            for (i, acc) in acc.iter_mut().enumerate() {
                // The values of rows 2p and 2p + 1 at t, in every lane pair.
                let two = ap.add(i * lda).cast::<f64>().read_unaligned();
                *acc = _mm512_fmadd_ps(_mm512_castpd_ps(_mm512_set1_pd(two)), bv, *acc);
            }
        }
    }

    /// `MP` row pairs of [`super::matmul_pairs`]: `a` points at pair 0 (pair
    /// stride `2 t_len`), `b` at the duplicated B (16 floats per t), `y` at
    /// the pair's first output row.
    #[inline(always)]
    unsafe fn pair_tile<const MP: usize>(a: *const f32, t_len: usize, b: *const f32, y: *mut f32, n_out: usize) {
        unsafe {
            let lda = 2 * t_len;
            let mut acc = [_mm512_setzero_ps(); MP];
            const UNROLL: usize = 4;
            let (mut ap, mut bp) = (a, b);
            for _ in 0..t_len / UNROLL {
                for u in 0..UNROLL {
                    pair_step::<MP>(&mut acc, ap.add(2 * u), lda, bp.add(16 * u));
                }
                ap = ap.add(2 * UNROLL);
                bp = bp.add(16 * UNROLL);
            }
            for _ in 0..t_len % UNROLL {
                pair_step::<MP>(&mut acc, ap, lda, bp);
                ap = ap.add(2);
                bp = bp.add(16);
            }
            // Lanes 2c hold row 2p, lanes 2c + 1 row 2p + 1.
            let even = _mm512_setr_epi32(0, 2, 4, 6, 8, 10, 12, 14, 1, 3, 5, 7, 9, 11, 13, 15);
            let odd = _mm512_setr_epi32(1, 3, 5, 7, 9, 11, 13, 15, 0, 2, 4, 6, 8, 10, 12, 14);
            let mask = ((1_u32 << n_out) - 1) as __mmask16;
            for (i, &v) in acc.iter().enumerate() {
                _mm512_mask_storeu_ps(y.add(2 * i * n_out), mask, _mm512_permutexvar_ps(even, v));
                _mm512_mask_storeu_ps(y.add((2 * i + 1) * n_out), mask, _mm512_permutexvar_ps(odd, v));
            }
        }
    }

    #[target_feature(enable = "avx512f,avx2,fma")]
    pub(super) unsafe fn matmul_pairs_avx512(
        a: &[f32],
        pairs: usize,
        t_len: usize,
        b: &[f32],
        n_out: usize,
        y: &mut [f32],
    ) {
        debug_assert!(a.len() >= pairs * 2 * t_len && y.len() >= 2 * pairs * n_out && n_out <= 8);
        let mut p0 = 0;
        while p0 < pairs {
            // SAFETY: pairs p0..p0 + mp of `a` and their 2 mp output rows of
            // `y` exist (checked by the caller); `b` holds 16 floats per t.
            unsafe {
                let ap = a.as_ptr().add(p0 * 2 * t_len);
                let yp = y.as_mut_ptr().add(2 * p0 * n_out);
                let bp = b.as_ptr();
                let mp = match pairs - p0 {
                    12.. => {
                        pair_tile::<12>(ap, t_len, bp, yp, n_out);
                        12
                    }
                    8.. => {
                        pair_tile::<8>(ap, t_len, bp, yp, n_out);
                        8
                    }
                    4.. => {
                        pair_tile::<4>(ap, t_len, bp, yp, n_out);
                        4
                    }
                    2.. => {
                        pair_tile::<2>(ap, t_len, bp, yp, n_out);
                        2
                    }
                    _ => {
                        pair_tile::<1>(ap, t_len, bp, yp, n_out);
                        1
                    }
                };
                p0 += mp;
            }
        }
    }

    #[target_feature(enable = "avx2,fma")]
    pub(super) unsafe fn matmul_avx2(
        a: &[f32],
        rows: usize,
        b: &PackedB,
        y: &mut [f32],
        epilogue: &mut dyn FnMut(&mut [f32]),
    ) {
        // SAFETY: this function's features are the ones Avx2 uses.
        unsafe { matmul_simd::<Avx2>(a, rows, b, y, epilogue) }
    }

    #[target_feature(enable = "avx512f,avx2,fma")]
    pub(super) unsafe fn matmul_avx512(
        a: &[f32],
        rows: usize,
        b: &PackedB,
        y: &mut [f32],
        epilogue: &mut dyn FnMut(&mut [f32]),
    ) {
        // SAFETY: this function's features are the ones Avx512 uses.
        unsafe { matmul_simd::<Avx512>(a, rows, b, y, epilogue) }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn wave(n: usize, salt: usize) -> Vec<f32> {
        (0..n).map(|i| ((i * 7919 + salt * 104_729) % 2003) as f32 / 1001.5 - 1.0).collect()
    }

    fn run(isa: Isa, a: &[f32], rows: usize, w: &[f32], t: usize, c: usize, forward: bool) -> Vec<f32> {
        let b = if forward { PackedB::transposed(isa, w, c, t) } else { PackedB::plain(isa, w, t, c) };
        let mut y = vec![f32::NAN; rows * c + 3];
        let mut seen = 0;
        matmul(a, rows, &b, &mut y, &mut |blk| seen += blk.len());
        assert_eq!(seen, rows * c);
        assert!(y[rows * c..].iter().all(|x| x.is_nan()), "wrote past the output");
        y.truncate(rows * c);
        y
    }

    fn bits(v: &[f32]) -> Vec<u32> {
        v.iter().map(|x| x.to_bits()).collect()
    }

    /// Every path returns the scalar path's bits on odd shapes (rows 1..=13,
    /// widths off the vector and panel sizes), forward and reverse packing,
    /// and all agree with an f64 reference.
    #[test]
    fn every_path_matches_scalar_bitwise_and_f64_reference() {
        let paths: Vec<Isa> = Isa::ALL.into_iter().filter(|i| i.supported()).collect();
        for &(t, c) in &[(1, 1), (7, 6), (17, 33), (64, 256), (256, 6), (37, 49), (100, 97), (13, 120)] {
            for rows in 1..=13 {
                for forward in [true, false] {
                    let a = wave(rows * t, t + c + rows);
                    let w = wave(t * c, 3 * t + c);
                    let get = |tt: usize, cc: usize| if forward { w[cc * t + tt] } else { w[tt * c + cc] };
                    let reference = run(Isa::Scalar, &a, rows, &w, t, c, forward);
                    for r in 0..rows {
                        for cc in 0..c {
                            let exact: f64 = (0..t).map(|tt| a[r * t + tt] as f64 * get(tt, cc) as f64).sum();
                            let got = reference[r * c + cc] as f64;
                            let bound: f64 = (0..t).map(|tt| (a[r * t + tt] * get(tt, cc)).abs() as f64).sum();
                            assert!(
                                (got - exact).abs() <= 1e-6 * bound.max(1.0),
                                "t {t} c {c} rows {rows}: {got} vs {exact}"
                            );
                        }
                    }
                    for &isa in &paths {
                        let y = run(isa, &a, rows, &w, t, c, forward);
                        assert_eq!(bits(&y), bits(&reference), "{} t {t} c {c} rows {rows} fwd {forward}", isa.name());
                    }
                }
            }
        }
    }

    /// Row counts past the 8-row tile: a one-vector panel runs 16-row tiles
    /// on AVX-512 (then 8 and the rest), the same bits as the scalar path.
    #[test]
    fn sixteen_row_tiles_match_scalar_bitwise() {
        for &(t, c) in &[(37, 16), (64, 256), (13, 7), (256, 6), (5, 61)] {
            for rows in [14, 15, 16, 17, 31, 33, 64, 65, 70] {
                let a = wave(rows * t, t + rows);
                let w = wave(t * c, c);
                let reference = run(Isa::Scalar, &a, rows, &w, t, c, true);
                for isa in Isa::ALL.into_iter().filter(|i| i.supported()) {
                    let y = run(isa, &a, rows, &w, t, c, true);
                    assert_eq!(bits(&y), bits(&reference), "{} t {t} c {c} rows {rows}", isa.name());
                }
            }
        }
    }

    /// The pair kernel, from rows zipped in pairs, gives the bits of
    /// `matmul` on the row-major rows, for every width it takes, lengths of
    /// t off the unroll and pair counts off its 12/8/4/2/1 tiles.
    #[test]
    fn pair_kernel_matches_matmul_bitwise() {
        if !Isa::Avx512.supported() {
            return;
        }
        assert!(PairedB::transposed(&[0.0; 9 * 2], 9, 2).is_none(), "9 outputs do not fit");
        for t in [1, 3, 4, 7, 64, 256] {
            for c in 1..=PairedB::MAX_C {
                for rows in [2, 4, 6, 24, 30, 32, 34, 40, 62, 256] {
                    let a = wave(rows * t, t + c + rows);
                    let w = wave(t * c, 5 * t + c);
                    let want = run(Isa::Scalar, &a, rows, &w, t, c, true);
                    let mut zipped = vec![0.0; rows * t];
                    for r in 0..rows {
                        for tt in 0..t {
                            zipped[(r / 2) * 2 * t + 2 * tt + r % 2] = a[r * t + tt];
                        }
                    }
                    let b = PairedB::transposed(&w, c, t).unwrap();
                    let mut y = vec![f32::NAN; rows * c + 3];
                    matmul_pairs(&zipped, rows, &b, &mut y);
                    assert!(y[rows * c..].iter().all(|x| x.is_nan()), "wrote past the output");
                    assert_eq!(bits(&y[..rows * c]), bits(&want), "t {t} c {c} rows {rows}");
                }
            }
        }
    }

    /// Splitting the rows (as threads do) changes no bit.
    #[test]
    fn row_split_changes_no_bit() {
        let (t, c, rows) = (64, 70, 29);
        let a = wave(rows * t, 1);
        let w = wave(t * c, 2);
        for isa in Isa::ALL.into_iter().filter(|i| i.supported()) {
            let whole = run(isa, &a, rows, &w, t, c, true);
            for split in [1, 5, 8, 13] {
                let top = run(isa, &a[..split * t], split, &w, t, c, true);
                let bottom = run(isa, &a[split * t..], rows - split, &w, t, c, true);
                assert_eq!(bits(&whole[..split * c]), bits(&top));
                assert_eq!(bits(&whole[split * c..]), bits(&bottom));
            }
        }
    }

    /// The chain is fused multiply-adds from 0.0 in t order: with
    /// x = 1 + 2^-12, `fma(x, x, -1)` keeps the 2^-24 that the rounded square
    /// `x * x` drops (a tie to even), so an unfused product, or the terms
    /// summed the other way round, give 2^-11 instead of 2^-11 + 2^-24.
    #[test]
    fn chain_is_fused_in_t_order() {
        let x = 1.0 + 2.0_f32.powi(-12);
        let a = [-1.0, x];
        let w = [1.0, x]; // one output, t = 2
        let expected = 2.0_f32.powi(-11) + 2.0_f32.powi(-24);
        assert_eq!(x.mul_add(x, -1.0), expected);
        assert_ne!(x * x - 1.0, expected);
        for isa in Isa::ALL.into_iter().filter(|i| i.supported()) {
            let y = run(isa, &a, 1, &w, 2, 1, true);
            assert_eq!(y[0].to_bits(), expected.to_bits(), "{}", isa.name());
        }
    }

    #[test]
    fn isa_selection() {
        assert_eq!(Isa::select(None).unwrap(), Isa::widest());
        assert_eq!(Isa::select(Some("scalar")).unwrap(), Isa::Scalar);
        let err = Isa::select(Some("sse9")).unwrap_err().to_string();
        assert_eq!(err, "argument `OB_ISA`: unknown value \"sse9\"; expected scalar, avx2 or avx512");
        for isa in Isa::ALL {
            assert_eq!(Isa::from_name(isa.name()), Some(isa));
            match Isa::select(Some(isa.name())) {
                Ok(got) => assert!(got == isa && isa.supported()),
                Err(e) => assert!(!isa.supported() && e.to_string().contains("not supported"), "{e}"),
            }
        }
        assert!(Isa::ALL.contains(&isa().unwrap()));
        assert_eq!(active_isa(), isa().unwrap().name());
    }
}
