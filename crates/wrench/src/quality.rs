//! The Ferrari-Canny epsilon of a grasp wrench set by its support function on
//! a fixed direction set.
//!
//! `epsilon = min_u h(u)`, `h(u) = max_i <w_i, u>`, over [`N_DIRECTIONS`]
//! unit directions of R^6 (force components first, then scaled torque): 128
//! quasi-uniform directions ([`N_QUASI_UNIFORM`]) plus the 12 canonical
//! `+-` axes. When the origin lies inside the hull, the exact inradius is
//! `min` over *all* unit `u`, so this is an upper bound on it that is exact
//! whenever the nearest facet's normal is in the set; when the origin lies
//! outside, some `h(u)` is negative, and the value is negative as soon as a
//! separating direction is in the set.
//!
//! The 128 directions are 64 antipodal pairs `+-v_j`. The `v_j` start at the
//! first 64 points of the 6-D Halton sequence (bases 2, 3, 5, 7, 11, 13),
//! mapped to `[-1, 1]^6` and normalised, and are spread by 400 steps of
//! Riesz-energy repulsion (exponent 4) on the projective sphere, with the 6
//! canonical axes as fixed repellers. Only `+ - * /` and `sqrt` are used, so
//! the set is bit-identical on every IEEE-754 platform. It is computed once.

use crate::wrench_space::ContactWrenchBasis;
use std::sync::OnceLock;

/// Quasi-uniform directions (64 antipodal pairs).
pub const N_QUASI_UNIFORM: usize = 128;
/// All directions: the quasi-uniform set plus the 12 canonical axes.
pub const N_DIRECTIONS: usize = N_QUASI_UNIFORM + 12;

const N_HALF: usize = N_QUASI_UNIFORM / 2;
const REPULSION_STEPS: usize = 400;
const PRIMES: [u64; 6] = [2, 3, 5, 7, 11, 13];

struct DirectionSet {
    /// Row-major directions, `N_DIRECTIONS x 6`.
    rows: Vec<[f64; 6]>,
    /// The same, one array per coordinate (structure of arrays).
    cols: [[f64; N_DIRECTIONS]; 6],
    /// The `+v_j` of the antipodal pairs, one array per coordinate.
    half: [[f64; N_HALF]; 6],
}

fn halton(mut index: u64, base: u64) -> f64 {
    let mut f = 1.0;
    let mut r = 0.0;
    let b = base as f64;
    while index > 0 {
        f /= b;
        r += f * (index % base) as f64;
        index /= base;
    }
    r
}

fn normalise(v: &mut [f64; 6]) {
    let n = v.iter().map(|x| x * x).sum::<f64>().sqrt();
    for x in v.iter_mut() {
        *x /= n;
    }
}

fn repel(force: &mut [f64; 6], x: &[f64; 6], y: &[f64; 6], sign: f64) {
    // Repulsion of x from sign * y, Riesz exponent 4: d / |d|^6.
    let mut d = [0.0; 6];
    let mut d2 = 0.0;
    for k in 0..6 {
        d[k] = x[k] - sign * y[k];
        d2 += d[k] * d[k];
    }
    let inv = 1.0 / (d2 * d2 * d2);
    for k in 0..6 {
        force[k] += d[k] * inv;
    }
}

fn build() -> DirectionSet {
    let mut pts: Vec<[f64; 6]> = (0..N_HALF)
        .map(|i| {
            let mut v = [0.0; 6];
            for (k, p) in PRIMES.iter().enumerate() {
                v[k] = 2.0 * halton(i as u64 + 1, *p) - 1.0;
            }
            normalise(&mut v);
            v
        })
        .collect();
    let axes: Vec<[f64; 6]> = (0..6)
        .map(|k| {
            let mut v = [0.0; 6];
            v[k] = 1.0;
            v
        })
        .collect();
    for step in 0..REPULSION_STEPS {
        let size = 0.05 * (1.0 - step as f64 / REPULSION_STEPS as f64) + 1e-4;
        let mut next = pts.clone();
        for (i, x) in pts.iter().enumerate() {
            let mut f = [0.0; 6];
            for (j, y) in pts.iter().enumerate() {
                if i != j {
                    repel(&mut f, x, y, 1.0);
                    repel(&mut f, x, y, -1.0);
                }
            }
            for a in &axes {
                repel(&mut f, x, a, 1.0);
                repel(&mut f, x, a, -1.0);
            }
            let radial: f64 = (0..6).map(|k| f[k] * x[k]).sum();
            for k in 0..6 {
                f[k] -= radial * x[k];
            }
            let norm = f.iter().map(|v| v * v).sum::<f64>().sqrt();
            if norm > 0.0 {
                for k in 0..6 {
                    next[i][k] = x[k] + size * f[k] / norm;
                }
                normalise(&mut next[i]);
            }
        }
        pts = next;
    }
    let mut rows = Vec::with_capacity(N_DIRECTIONS);
    for p in &pts {
        rows.push(*p);
        rows.push(p.map(|v| -v));
    }
    for a in &axes {
        rows.push(*a);
        rows.push(a.map(|v| -v));
    }
    let mut cols = [[0.0; N_DIRECTIONS]; 6];
    for (i, r) in rows.iter().enumerate() {
        for k in 0..6 {
            cols[k][i] = r[k];
        }
    }
    let mut half = [[0.0; N_HALF]; 6];
    for (i, p) in pts.iter().enumerate() {
        for k in 0..6 {
            half[k][i] = p[k];
        }
    }
    DirectionSet { rows, cols, half }
}

fn set() -> &'static DirectionSet {
    static SET: OnceLock<DirectionSet> = OnceLock::new();
    SET.get_or_init(build)
}

/// The [`N_DIRECTIONS`] unit directions: first the 128 quasi-uniform ones
/// (`+v_j, -v_j` interleaved), then `+e_0, -e_0, ..., +e_5, -e_5`.
pub fn directions() -> &'static [[f64; 6]] {
    &set().rows
}

#[inline(always)]
fn fmax(a: f64, b: f64) -> f64 {
    if a > b { a } else { b }
}

/// Support function `h(u_i)` of the grasp wrench set on every direction,
/// without forming the 8 cone edges: for a contact,
/// `max_k <w_k, u> = <n, u> + max(|a|, |b|, (|a| + |b|) / sqrt 2)` with
/// `a = <t_u, u>`, `b = <t_v, u>` (the 8 edges sit at multiples of 45
/// degrees). The set is closed under `u -> -u`, which flips the sign of
/// `<n, u>` and keeps the tangential term, so each antipodal pair costs one
/// set of dot products. An empty set has `h = 0` (the wrench set `{0}`).
pub fn support_function(bases: &[ContactWrenchBasis]) -> [f64; N_DIRECTIONS] {
    support_kernel(bases)
}

#[inline(always)]
fn support_kernel(bases: &[ContactWrenchBasis]) -> [f64; N_DIRECTIONS] {
    let half = &set().half;
    let mut h = [0.0; N_DIRECTIONS];
    if bases.is_empty() {
        return h;
    }
    let r = std::f64::consts::FRAC_1_SQRT_2;
    let mut plus = [f64::NEG_INFINITY; N_HALF];
    let mut minus = [f64::NEG_INFINITY; N_HALF];
    let mut axis_plus = [f64::NEG_INFINITY; 6];
    let mut axis_minus = [f64::NEG_INFINITY; 6];
    for b in bases {
        let (wn, wu, wv) = (&b.normal, &b.tangent_u, &b.tangent_v);
        for i in 0..N_HALF {
            let mut s = 0.0;
            let mut a = 0.0;
            let mut c = 0.0;
            for d in 0..6 {
                let u = half[d][i];
                s += u * wn[d];
                a += u * wu[d];
                c += u * wv[d];
            }
            let a = a.abs();
            let c = c.abs();
            let t = fmax(fmax(a, c), (a + c) * r);
            plus[i] = fmax(plus[i], t + s);
            minus[i] = fmax(minus[i], t - s);
        }
        for k in 0..6 {
            let a = wu[k].abs();
            let c = wv[k].abs();
            let t = fmax(fmax(a, c), (a + c) * r);
            axis_plus[k] = fmax(axis_plus[k], t + wn[k]);
            axis_minus[k] = fmax(axis_minus[k], t - wn[k]);
        }
    }
    for i in 0..N_HALF {
        h[2 * i] = plus[i];
        h[2 * i + 1] = minus[i];
    }
    for k in 0..6 {
        h[N_QUASI_UNIFORM + 2 * k] = axis_plus[k];
        h[N_QUASI_UNIFORM + 2 * k + 1] = axis_minus[k];
    }
    h
}

/// Support-function epsilon of the wrench set given by contact bases.
pub fn epsilon(bases: &[ContactWrenchBasis]) -> f64 {
    min_of(&support_function(bases))
}

/// Support-function epsilon of an explicit wrench point set (an empty set
/// counts as `{0}`).
pub fn epsilon_of_wrenches(wrenches: &[[f64; 6]]) -> f64 {
    if wrenches.is_empty() {
        return 0.0;
    }
    directions()
        .iter()
        .map(|u| wrenches.iter().map(|w| (0..6).map(|k| w[k] * u[k]).sum::<f64>()).fold(f64::NEG_INFINITY, f64::max))
        .fold(f64::INFINITY, f64::min)
}

pub(crate) fn min_of(h: &[f64]) -> f64 {
    h.iter().copied().fold(f64::INFINITY, f64::min)
}

/// Support function of the wrench set at one unit direction `u`.
pub fn support_at(bases: &[ContactWrenchBasis], u: &[f64; 6]) -> f64 {
    if bases.is_empty() {
        return 0.0;
    }
    let r = std::f64::consts::FRAC_1_SQRT_2;
    bases
        .iter()
        .map(|b| {
            let dot = |w: &[f64; 6]| (0..6).map(|k| w[k] * u[k]).sum::<f64>();
            let a = dot(&b.tangent_u).abs();
            let c = dot(&b.tangent_v).abs();
            dot(&b.normal) + fmax(fmax(a, c), (a + c) * r)
        })
        .fold(f64::NEG_INFINITY, fmax)
}

/// The gravity-resistance epsilon `min_u (F h(u) + <w_g, u>)`, newtons: the
/// support-function inradius of the wrench set reachable with total normal
/// force `F`, shifted by the gravity wrench `w_g` (box frame, see
/// `wrench_space::gravity_wrench`). The minimum runs over the fixed
/// directions (`h` from [`support_function`]) and the direction `-w_g/|w_g|`
/// that opposes gravity. Positive when, on these directions, the hand
/// cancels gravity with a margin in every direction.
pub fn gravity_epsilon(
    bases: &[ContactWrenchBasis],
    h: &[f64; N_DIRECTIONS],
    max_force_n: f64,
    gravity_wrench: &[f64; 6],
) -> f64 {
    let cols = &set().cols;
    let mut best = f64::INFINITY;
    for (i, hi) in h.iter().enumerate() {
        let mut dot = 0.0;
        for (k, col) in cols.iter().enumerate() {
            dot += gravity_wrench[k] * col[i];
        }
        let v = max_force_n * hi + dot;
        if v < best {
            best = v;
        }
    }
    let norm = gravity_wrench.iter().map(|v| v * v).sum::<f64>().sqrt();
    if norm > 0.0 {
        let up = gravity_wrench.map(|v| -v / norm);
        best = best.min(max_force_n * support_at(bases, &up) - norm);
    }
    best
}
