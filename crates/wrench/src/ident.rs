//! Finite-probe identifiability (section "Identifiability: What Outcomes
//! Cannot Tell", Eqs. jacobian and kernel): a probe map `Phi_N`, its Jacobian
//! `J_N` by central differences, the rank of `J_N` at a stated singular-value
//! tolerance, an orthonormal basis of `ker J_N`, and principal angles between
//! subspaces.
//!
//! Everything is generic over [`ProbeMap`], so the analytic tier
//! ([`AnalyticProbeMap`]) and any other probe map (the synthetic oracle of
//! py/sim, a Python callable through the bindings) share one implementation.

use crate::error::Error;
use crate::gripper::GripperConfig;
use crate::margin::{GraspEvaluation, GraspLabel, evaluate};
use crate::state::{GraspAction, ObjectState, STATE_DIM};
use nalgebra::DMatrix;

/// A map `x -> Phi_N(x)` from a state vector to the stacked outcome
/// parameters of a finite probe set.
pub trait ProbeMap {
    /// Length of the state vector `x`.
    fn state_dim(&self) -> usize;
    /// Evaluates `Phi_N(x)`; the output length must not depend on `x`.
    fn evaluate(&mut self, x: &[f64]) -> Result<Vec<f64>, Error>;
}

impl<P: ProbeMap + ?Sized> ProbeMap for &mut P {
    fn state_dim(&self) -> usize {
        (**self).state_dim()
    }
    fn evaluate(&mut self, x: &[f64]) -> Result<Vec<f64>, Error> {
        (**self).evaluate(x)
    }
}

/// Outputs per probe of [`AnalyticProbeMap`]: margin, success logit, slip.
pub const ANALYTIC_OUTPUTS_PER_PROBE: usize = 3;

/// The analytic tier as a probe map on the 14-D state: per probe action
/// `(m_box, success_logit, slip_m)`. A miss is mapped to the labels of the
/// empty wrench set ([`GraspLabel::no_contact`]), so `Phi_N` is defined on
/// every valid state.
#[derive(Debug, Clone)]
pub struct AnalyticProbeMap {
    gripper: GripperConfig,
    actions: Vec<GraspAction>,
}

impl AnalyticProbeMap {
    /// A probe map over the given probe actions.
    pub fn new(gripper: GripperConfig, actions: Vec<GraspAction>) -> Result<Self, Error> {
        for a in &actions {
            if a.width_m > gripper.max_opening_m {
                return Err(Error::WidthAboveMaximum { width_m: a.width_m, max_opening_m: gripper.max_opening_m });
            }
        }
        Ok(Self { gripper, actions })
    }

    /// The probe actions.
    pub fn actions(&self) -> &[GraspAction] {
        &self.actions
    }
}

impl ProbeMap for AnalyticProbeMap {
    fn state_dim(&self) -> usize {
        STATE_DIM
    }

    fn evaluate(&mut self, x: &[f64]) -> Result<Vec<f64>, Error> {
        let s = ObjectState::from_vector(x)?;
        let mut out = Vec::with_capacity(self.actions.len() * ANALYTIC_OUTPUTS_PER_PROBE);
        for a in &self.actions {
            let l = match evaluate(&s, a, &self.gripper)? {
                GraspEvaluation::Grasp(l) => l,
                GraspEvaluation::Miss(_) => GraspLabel::no_contact(&self.gripper),
            };
            out.extend_from_slice(&[l.margin, l.success_logit, l.slip_m]);
        }
        Ok(out)
    }
}

/// Finite-difference options.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct JacobianOptions {
    /// Coordinate `i` is perturbed by `h_i = relative_step * max(1, |x_i|)`
    /// in a central difference `(Phi(x + h_i e_i) - Phi(x - h_i e_i)) / (2 h_i)`.
    pub relative_step: f64,
}

/// Default relative step of the central differences: `1e-6`. With f64
/// arithmetic the rounding error is about `1e-16 |Phi| / h ~ 1e-10`, and
/// the truncation error `h^2 |Phi'''| / 6` is far smaller on the scales of
/// Eq. state (metres, radians, log units).
pub const DEFAULT_RELATIVE_STEP: f64 = 1e-6;

impl Default for JacobianOptions {
    fn default() -> Self {
        Self { relative_step: DEFAULT_RELATIVE_STEP }
    }
}

/// A dense Jacobian, row-major: `rows` outputs by `cols` state coordinates.
#[derive(Debug, Clone, PartialEq)]
pub struct Jacobian {
    /// Number of outputs `N p`.
    pub rows: usize,
    /// Number of state coordinates.
    pub cols: usize,
    /// `rows * cols` entries, row-major.
    pub data: Vec<f64>,
}

impl Jacobian {
    /// Entry `(i, j)`.
    pub fn get(&self, i: usize, j: usize) -> f64 {
        self.data[i * self.cols + j]
    }
}

fn check_finite(v: &[f64]) -> Result<(), Error> {
    match v.iter().position(|y| !y.is_finite()) {
        Some(index) => Err(Error::NonFiniteProbeOutput { index, value: v[index] }),
        None => Ok(()),
    }
}

/// `J_N(x)` by central differences (see [`JacobianOptions`]).
pub fn jacobian<P: ProbeMap + ?Sized>(map: &mut P, x: &[f64], options: &JacobianOptions) -> Result<Jacobian, Error> {
    let step = options.relative_step;
    if !(step.is_finite() && step > 0.0) {
        return Err(Error::InvalidOption { name: "relative_step", value: step });
    }
    let n = map.state_dim();
    if x.len() != n {
        return Err(Error::ShapeMismatch { what: "probe-map state length", expected: n, found: x.len() });
    }
    if let Some(index) = x.iter().position(|v| !v.is_finite()) {
        return Err(Error::NonFiniteState { index, value: x[index] });
    }
    let centre = map.evaluate(x)?;
    check_finite(&centre)?;
    let rows = centre.len();
    let mut data = vec![0.0; rows * n];
    let mut xp = x.to_vec();
    for j in 0..n {
        let h = step * x[j].abs().max(1.0);
        xp[j] = x[j] + h;
        let hi = map.evaluate(&xp)?;
        xp[j] = x[j] - h;
        let lo = map.evaluate(&xp)?;
        xp[j] = x[j];
        for v in [&hi, &lo] {
            if v.len() != rows {
                return Err(Error::ShapeMismatch { what: "probe-map output length", expected: rows, found: v.len() });
            }
            check_finite(v)?;
        }
        // The actual spacing in floating point, so the quotient is exact in h.
        let spacing = (x[j] + h) - (x[j] - h);
        for i in 0..rows {
            data[i * n + j] = (hi[i] - lo[i]) / spacing;
        }
    }
    Ok(Jacobian { rows, cols: n, data })
}

/// Default relative singular-value tolerance: a singular value counts
/// towards the rank when it exceeds `1e-6 * sigma_max`.
pub const DEFAULT_RANK_TOLERANCE: f64 = 1e-6;

/// Rank and kernel of a Jacobian.
#[derive(Debug, Clone, PartialEq)]
pub struct RankKernel {
    /// Singular values, descending (`min(rows, cols)` of them, padded with
    /// zeros up to `cols` when there are fewer rows than columns).
    pub singular_values: Vec<f64>,
    /// The absolute threshold used: `relative_tolerance * sigma_max`.
    pub threshold: f64,
    /// Number of singular values above the threshold.
    pub rank: usize,
    /// Orthonormal basis of `ker J` (right singular vectors of the
    /// singular values at or below the threshold), each of length `cols`.
    pub kernel: Vec<Vec<f64>>,
}

/// Rank of `J` at the relative singular-value tolerance, and an orthonormal
/// basis of its kernel (nalgebra SVD). A zero matrix has rank 0.
pub fn rank_and_kernel(j: &Jacobian, relative_tolerance: f64) -> Result<RankKernel, Error> {
    if !(relative_tolerance.is_finite() && relative_tolerance > 0.0) {
        return Err(Error::InvalidOption { name: "relative_tolerance", value: relative_tolerance });
    }
    if j.data.len() != j.rows * j.cols {
        return Err(Error::ShapeMismatch { what: "jacobian entries", expected: j.rows * j.cols, found: j.data.len() });
    }
    if let Some(index) = j.data.iter().position(|v| !v.is_finite()) {
        return Err(Error::NonFiniteProbeOutput { index, value: j.data[index] });
    }
    // Zero rows leave singular values and right singular vectors unchanged;
    // padding to at least `cols` rows makes V square, so the full kernel is
    // available.
    let rows = j.rows.max(j.cols);
    let mut m = DMatrix::<f64>::zeros(rows, j.cols);
    for r in 0..j.rows {
        for c in 0..j.cols {
            m[(r, c)] = j.get(r, c);
        }
    }
    let svd = m.svd(false, true);
    let sv: Vec<f64> = svd.singular_values.iter().copied().collect();
    let Some(v_t) = svd.v_t else {
        return Err(Error::ShapeMismatch { what: "SVD right singular vectors", expected: j.cols, found: 0 });
    };
    let sigma_max = sv.first().copied().unwrap_or(0.0);
    let threshold = relative_tolerance * sigma_max;
    let rank = if sigma_max > 0.0 { sv.iter().filter(|&&s| s > threshold).count() } else { 0 };
    let kernel = (rank..j.cols).map(|k| (0..j.cols).map(|c| v_t[(k, c)]).collect()).collect();
    Ok(RankKernel { singular_values: sv, threshold, rank, kernel })
}

/// `J_N(x)` and its rank/kernel in one call.
pub fn identifiability<P: ProbeMap + ?Sized>(
    map: &mut P,
    x: &[f64],
    options: &JacobianOptions,
    relative_tolerance: f64,
) -> Result<(Jacobian, RankKernel), Error> {
    let j = jacobian(map, x, options)?;
    let rk = rank_and_kernel(&j, relative_tolerance)?;
    Ok((j, rk))
}

/// Orthonormal basis of the span of `vectors` (columns), rank at `1e-10`
/// relative tolerance.
fn orthonormal_basis(vectors: &[Vec<f64>], n: usize) -> Result<DMatrix<f64>, Error> {
    for v in vectors {
        if v.len() != n {
            return Err(Error::ShapeMismatch { what: "subspace vector length", expected: n, found: v.len() });
        }
        if let Some(index) = v.iter().position(|x| !x.is_finite()) {
            return Err(Error::NonFiniteProbeOutput { index, value: v[index] });
        }
    }
    if vectors.is_empty() {
        return Ok(DMatrix::zeros(n, 0));
    }
    let a = DMatrix::from_fn(n, vectors.len(), |i, j| vectors[j][i]);
    let svd = a.svd(true, false);
    let Some(u) = svd.u else {
        return Ok(DMatrix::zeros(n, 0));
    };
    let smax = svd.singular_values.iter().copied().fold(0.0, f64::max);
    let mut cols = Vec::new();
    for (k, s) in svd.singular_values.iter().enumerate() {
        if smax > 0.0 && *s > 1e-10 * smax {
            cols.push(u.column(k).into_owned());
        }
    }
    Ok(DMatrix::from_columns(&cols).resize(n, cols.len(), 0.0))
}

/// Principal angles (radians, ascending) between the subspaces spanned by
/// `a` and `b` (each a list of vectors of one length `n`; they need not be
/// orthonormal or independent). There are `min(dim A, dim B)` angles. Small
/// angles come from the sines (singular values of `Q_B - Q_A Q_A^T Q_B`),
/// large ones from the cosines (singular values of `Q_A^T Q_B`), which keeps
/// both ends accurate.
pub fn principal_angles(a: &[Vec<f64>], b: &[Vec<f64>]) -> Result<Vec<f64>, Error> {
    let n = a.first().or(b.first()).map_or(0, |v| v.len());
    let qa0 = orthonormal_basis(a, n)?;
    let qb0 = orthonormal_basis(b, n)?;
    // Let A be the larger subspace.
    let (qa, qb) = if qa0.ncols() >= qb0.ncols() { (qa0, qb0) } else { (qb0, qa0) };
    let k = qb.ncols();
    if k == 0 {
        return Ok(Vec::new());
    }
    let m = qa.transpose() * &qb;
    let mut cos: Vec<f64> = m.singular_values().iter().copied().collect();
    cos.sort_by(|x, y| y.total_cmp(x));
    let resid = &qb - &qa * &m;
    let mut sin: Vec<f64> = resid.singular_values().iter().copied().collect();
    sin.sort_by(|x, y| x.total_cmp(y));
    let angles = (0..k)
        .map(|i| {
            let c = cos[i].clamp(0.0, 1.0);
            if c * c < 0.5 { c.acos() } else { sin.get(i).copied().unwrap_or(0.0).clamp(0.0, 1.0).asin() }
        })
        .collect();
    Ok(angles)
}
