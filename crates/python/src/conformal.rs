//! Bindings of the `conformal` crate, exposed as `outcome_bottleneck._native.conformal`
//! and re-exported by `outcome_bottleneck.conformal`.
//!
//! Only conversions live here: numpy float64/float32 arrays (float32 widened
//! exactly) and bool/integer label arrays in, numpy arrays and plain Python
//! values out, and errors through `to_py`: one exception class per
//! `conformal::Error` variant, all subclasses of `ConformalError` (itself a
//! `ValueError`), generated from `surface.toml` into `surface.rs`.

use conformal::diagnostics;
use conformal::{
    Aci as RsAci, AciConfig, AciStep, Calibration as RsCalibration, Error, Filter as RsFilter, OnePerScene, Projection,
    Protocol, Scenes,
};
use numpy::{IntoPyArray, PyArray1, PyReadonlyArrayDyn};
use pyo3::exceptions::PyTypeError;
use pyo3::prelude::*;
use pyo3::types::{PyDict, PyFrozenSet};

use crate::convert::{floats, type_name};
use crate::surface::conformal::{self as surface, to_py};

macro_rules! try_int_array {
    ($obj:expr, $($t:ty),*) => {
        $(
            if let Ok(a) = $obj.extract::<PyReadonlyArrayDyn<'_, $t>>() {
                let v = a.as_array();
                return Ok((
                    v.shape().to_vec(),
                    v.iter().map(|&x| i64::try_from(x).unwrap_or(i64::MAX)).collect(),
                ));
            }
        )*
    };
}

/// A bool or integer numpy array (any shape) or a sequence of ints, as i64.
fn ints(obj: &Bound<'_, PyAny>, name: &str) -> PyResult<(Vec<usize>, Vec<i64>)> {
    if let Ok(a) = obj.extract::<PyReadonlyArrayDyn<'_, bool>>() {
        let v = a.as_array();
        return Ok((v.shape().to_vec(), v.iter().map(|&x| i64::from(x)).collect()));
    }
    try_int_array!(obj, i64, i32, i16, i8, u64, u32, u16, u8);
    if let Ok(v) = obj.extract::<Vec<i64>>() {
        return Ok((vec![v.len()], v));
    }
    Err(PyTypeError::new_err(format!(
        "{name} must be a bool or integer numpy array (or a sequence of ints), got {}",
        type_name(obj)
    )))
}

/// 0/1 labels of the same shape as `s_shape`.
fn labels(obj: &Bound<'_, PyAny>, s_shape: &[usize]) -> PyResult<Vec<u8>> {
    let (shape, values) = ints(obj, "success")?;
    if shape != s_shape {
        return Err(to_py(Error::ShapeMismatch {
            what: "success (same shape as s)",
            expected: s_shape.iter().product(),
            found: shape.iter().product(),
        }));
    }
    conformal::labels_from_ints(&values).map_err(to_py)
}

/// Scene data: s and labels of shape (S, n_cand).
struct SceneData {
    s: Vec<f64>,
    y: Vec<u8>,
    n_cand: usize,
}

impl SceneData {
    fn new(s: &Bound<'_, PyAny>, success: &Bound<'_, PyAny>) -> PyResult<Self> {
        let (shape, s) = floats(s, "s")?;
        if shape.len() != 2 {
            return Err(to_py(Error::ShapeMismatch {
                what: "dimensions of s, (S, n_cand)",
                expected: 2,
                found: shape.len(),
            }));
        }
        let y = labels(success, &shape)?;
        Ok(Self { s, y, n_cand: shape[1] })
    }

    fn scenes(&self) -> PyResult<Scenes<'_>> {
        Scenes::new(&self.s, &self.y, self.n_cand).map_err(to_py)
    }
}

fn bools(obj: &Bound<'_, PyAny>, name: &str) -> PyResult<Vec<bool>> {
    if let Ok(a) = obj.extract::<PyReadonlyArrayDyn<'_, bool>>() {
        return Ok(a.as_array().iter().copied().collect());
    }
    if let Ok(v) = obj.extract::<Vec<bool>>() {
        return Ok(v);
    }
    Err(PyTypeError::new_err(format!(
        "{name} must be a bool numpy array or a sequence of bools, got {}",
        type_name(obj)
    )))
}

fn protocol_arg(name: &str) -> PyResult<Protocol> {
    name.parse().map_err(to_py)
}

/// The exact conformal rank ceil((n+1)(1-alpha)) of a calibration set of n.
#[pyfunction]
fn conformal_rank(n: usize, alpha: f64) -> PyResult<usize> {
    conformal::conformal_rank(n, alpha).map_err(to_py)
}

/// The smallest admissible calibration size ceil(1/alpha - 1), exact.
#[pyfunction]
fn min_calibration_size(alpha: f64) -> PyResult<u64> {
    conformal::min_calibration_size(alpha).map_err(to_py)
}

/// Eq. scores per pair: 1 - s for a success, s for a failure.
#[pyfunction]
fn scores<'py>(
    py: Python<'py>,
    s: &Bound<'py, PyAny>,
    success: &Bound<'py, PyAny>,
) -> PyResult<Bound<'py, PyArray1<f64>>> {
    let (shape, s) = floats(s, "s")?;
    let y = labels(success, &shape)?;
    Ok(conformal::pair_scores(&s, &y).map_err(to_py)?.into_pyarray(py))
}

/// The candidate index one-per-scene picks in each scene (seeded ChaCha8).
#[pyfunction]
fn one_per_scene_choices<'py>(
    py: Python<'py>,
    n_scenes: usize,
    n_cand: usize,
    seed: u64,
) -> PyResult<Bound<'py, PyArray1<i64>>> {
    let choices = OnePerScene { seed }.checked_choices(n_scenes, n_cand).map_err(to_py)?;
    let v: Vec<i64> = choices.into_iter().map(|j| j as i64).collect();
    Ok(v.into_pyarray(py))
}

/// The unit nonconformity scores a protocol computes from scenes (S, n_cand).
#[pyfunction]
#[pyo3(signature = (protocol, s, success, seed = None))]
fn unit_scores<'py>(
    py: Python<'py>,
    protocol: &str,
    s: &Bound<'py, PyAny>,
    success: &Bound<'py, PyAny>,
    seed: Option<u64>,
) -> PyResult<Bound<'py, PyArray1<f64>>> {
    let c = protocol_arg(protocol)?.calibrator(seed).map_err(to_py)?;
    let data = SceneData::new(s, success)?;
    let scenes = data.scenes()?;
    Ok(c.unit_scores(&scenes).into_pyarray(py))
}

/// A calibration: protocol, alpha and the n unit scores sorted ascending.
#[pyclass(module = "outcome_bottleneck.conformal", frozen, eq)]
#[derive(PartialEq)]
pub struct Calibration {
    inner: RsCalibration,
}

fn calibrate(
    py: Python<'_>,
    protocol: Protocol,
    seed: Option<u64>,
    s: &Bound<'_, PyAny>,
    success: &Bound<'_, PyAny>,
    alpha: f64,
) -> PyResult<Calibration> {
    let c = protocol.calibrator(seed).map_err(to_py)?;
    let data = SceneData::new(s, success)?;
    let inner = py
        .detach(|| {
            let scenes = Scenes::new(&data.s, &data.y, data.n_cand)?;
            c.calibrate(&scenes, alpha)
        })
        .map_err(to_py)?;
    Ok(Calibration { inner })
}

#[pymethods]
impl Calibration {
    /// From unit scores (any order) at level alpha.
    #[staticmethod]
    fn from_scores(protocol: &str, scores: &Bound<'_, PyAny>, alpha: f64) -> PyResult<Self> {
        let (_, scores) = floats(scores, "scores")?;
        let inner = RsCalibration::from_scores(protocol_arg(protocol)?, scores, alpha).map_err(to_py)?;
        Ok(Self { inner })
    }

    /// One seeded, outcome-independent candidate per scene; s, success: (S, n_cand).
    #[staticmethod]
    fn one_per_scene(
        py: Python<'_>,
        s: &Bound<'_, PyAny>,
        success: &Bound<'_, PyAny>,
        alpha: f64,
        seed: u64,
    ) -> PyResult<Self> {
        calibrate(py, Protocol::OnePerScene, Some(seed), s, success, alpha)
    }

    /// Every pair (descriptive only); s, success: (S, n_cand).
    #[staticmethod]
    fn all_pairs(py: Python<'_>, s: &Bound<'_, PyAny>, success: &Bound<'_, PyAny>, alpha: f64) -> PyResult<Self> {
        calibrate(py, Protocol::AllPairs, None, s, success, alpha)
    }

    /// Max of s over each scene's failing candidates; s, success: (S, n_cand).
    #[staticmethod]
    fn selected_action(py: Python<'_>, s: &Bound<'_, PyAny>, success: &Bound<'_, PyAny>, alpha: f64) -> PyResult<Self> {
        calibrate(py, Protocol::SelectedAction, None, s, success, alpha)
    }

    /// Reads calibration.json.
    #[staticmethod]
    fn read(path: std::path::PathBuf) -> PyResult<Self> {
        Ok(Self { inner: RsCalibration::read_json(&path).map_err(to_py)? })
    }

    /// Parses calibration.json text (`path` only names the file in errors).
    #[staticmethod]
    #[pyo3(signature = (text, path = "<string>"))]
    fn from_json(text: &str, path: &str) -> PyResult<Self> {
        Ok(Self { inner: RsCalibration::from_json_str(text, path).map_err(to_py)? })
    }

    /// Writes calibration.json.
    fn write(&self, path: std::path::PathBuf) -> PyResult<()> {
        self.inner.write_json(&path).map_err(to_py)
    }

    /// The calibration.json text.
    fn to_json(&self) -> String {
        self.inner.to_json_string()
    }

    /// A copy with the bundle hash recorded.
    #[pyo3(signature = (bundle_hash))]
    fn with_bundle_hash(&self, bundle_hash: Option<String>) -> Self {
        Self { inner: self.inner.clone().with_bundle_hash(bundle_hash) }
    }

    /// The calibrated level.
    #[getter]
    fn alpha(&self) -> f64 {
        self.inner.alpha()
    }

    /// "one-per-scene", "all-pairs" or "selected-action".
    #[getter]
    fn protocol(&self) -> &'static str {
        self.inner.protocol().as_str()
    }

    /// True for the all-pairs protocol: no theorem applies.
    #[getter]
    fn descriptive(&self) -> bool {
        self.inner.is_descriptive()
    }

    /// Number of calibration units.
    #[getter]
    fn n(&self) -> usize {
        self.inner.n()
    }

    /// The rank k = ceil((n+1)(1-alpha)).
    #[getter]
    fn rank(&self) -> usize {
        self.inner.rank()
    }

    /// The k-th smallest score.
    #[getter]
    fn q_hat(&self) -> f64 {
        self.inner.q_hat()
    }

    /// The unit scores, sorted ascending.
    #[getter]
    fn scores<'py>(&self, py: Python<'py>) -> Bound<'py, PyArray1<f64>> {
        self.inner.scores().to_vec().into_pyarray(py)
    }

    /// The seed of the candidate randomisation, if any.
    #[getter]
    fn seed(&self) -> Option<u64> {
        self.inner.seed()
    }

    /// The bundle hash, if recorded.
    #[getter]
    fn bundle_hash(&self) -> Option<String> {
        self.inner.bundle_hash().map(str::to_string)
    }

    /// The filter at the calibrated level, or at an ACI level alpha_t (fails closed out of range).
    #[pyo3(signature = (alpha_t = None))]
    fn filter(&self, alpha_t: Option<f64>) -> PyResult<Filter> {
        let inner = match alpha_t {
            None => self.inner.filter(),
            Some(a) => self.inner.filter_at(a).map_err(to_py)?,
        };
        Ok(Filter { inner })
    }

    fn __repr__(&self) -> String {
        format!(
            "Calibration(protocol={:?}, alpha={}, n={}, q_hat={})",
            self.inner.protocol().as_str(),
            self.inner.alpha(),
            self.inner.n(),
            self.inner.q_hat()
        )
    }
}

/// The filter at one level: q_hat, regime and acceptance rule.
#[pyclass(module = "outcome_bottleneck.conformal", frozen)]
pub struct Filter {
    inner: RsFilter,
}

#[pymethods]
impl Filter {
    /// The level.
    #[getter]
    fn alpha_t(&self) -> f64 {
        self.inner.alpha_t
    }

    /// The threshold (+inf / -inf in the fail-closed regimes).
    #[getter]
    fn q_hat(&self) -> f64 {
        self.inner.q_hat
    }

    /// "order-statistic", "full-set" or "empty-set".
    #[getter]
    fn regime(&self) -> &'static str {
        self.inner.regime.as_str()
    }

    /// "singleton" or "above-threshold".
    #[getter]
    fn rule(&self) -> &'static str {
        self.inner.rule.as_str()
    }

    /// The prediction set C(s) as a frozenset of labels.
    fn prediction_set<'py>(&self, py: Python<'py>, s: f64) -> PyResult<Bound<'py, PyFrozenSet>> {
        let set = self.inner.prediction_set(s).map_err(to_py)?;
        PyFrozenSet::new(py, set.labels())
    }

    /// Whether a candidate with probability s passes.
    fn accepts(&self, s: f64) -> PyResult<bool> {
        self.inner.accepts(s).map_err(to_py)
    }

    /// Pass/fail for each candidate (any shape), as a bool array (flattened).
    fn accept_mask<'py>(&self, py: Python<'py>, s: &Bound<'py, PyAny>) -> PyResult<Bound<'py, PyArray1<bool>>> {
        let (_, s) = floats(s, "s")?;
        Ok(self.inner.accept_mask(&s).map_err(to_py)?.into_pyarray(py))
    }

    /// Indices of the candidates that pass (empty: abstain).
    fn filter<'py>(&self, py: Python<'py>, s: &Bound<'py, PyAny>) -> PyResult<Bound<'py, PyArray1<i64>>> {
        let (_, s) = floats(s, "s")?;
        let idx: Vec<i64> = self.inner.filter(&s).map_err(to_py)?.into_iter().map(|i| i as i64).collect();
        Ok(idx.into_pyarray(py))
    }

    /// Whether a unit score is covered (score <= q_hat).
    fn covers(&self, unit_score: f64) -> bool {
        self.inner.covers(unit_score)
    }

    fn __repr__(&self) -> String {
        format!(
            "Filter(alpha_t={}, q_hat={}, regime={:?}, rule={:?})",
            self.inner.alpha_t,
            self.inner.q_hat,
            self.inner.regime.as_str(),
            self.inner.rule.as_str()
        )
    }
}

fn step_dict<'py>(py: Python<'py>, s: &AciStep) -> PyResult<Bound<'py, PyDict>> {
    let d = PyDict::new(py);
    d.set_item("t", s.t)?;
    d.set_item("alpha_t", s.alpha_t)?;
    d.set_item("q_hat", s.q_hat)?;
    d.set_item("regime", s.regime.as_str())?;
    d.set_item("err", s.err)?;
    d.set_item("alpha_next_unprojected", s.alpha_next_unprojected)?;
    d.set_item("alpha_next", s.alpha_next)?;
    d.set_item("projected", s.projected)?;
    d.set_item("mean_err", s.mean_err)?;
    d.set_item("anchor_gap", s.anchor_gap)?;
    Ok(d)
}

/// The anchored ACI recursion alpha_{t+1} = alpha_t + gamma (alpha - err_t).
#[pyclass(module = "outcome_bottleneck.conformal")]
pub struct Aci {
    inner: RsAci,
}

#[pymethods]
impl Aci {
    /// target defaults to calibration.alpha, alpha_1 to the target;
    /// projection is an optional (lower, upper) interval.
    #[new]
    #[pyo3(signature = (calibration, gamma, target = None, alpha_1 = None, projection = None))]
    fn new(
        calibration: &Calibration,
        gamma: f64,
        target: Option<f64>,
        alpha_1: Option<f64>,
        projection: Option<(f64, f64)>,
    ) -> PyResult<Self> {
        let config = AciConfig {
            target: target.unwrap_or(calibration.inner.alpha()),
            gamma,
            alpha_1,
            projection: projection.map(|(lower, upper)| Projection { lower, upper }),
        };
        Ok(Self { inner: RsAci::with_config(calibration.inner.clone(), config).map_err(to_py)? })
    }

    /// The level the next step uses.
    #[getter]
    fn alpha_t(&self) -> f64 {
        self.inner.alpha_t()
    }

    /// Steps taken.
    #[getter]
    fn t(&self) -> u64 {
        self.inner.state().t
    }

    /// The filter at the current level.
    fn filter(&self) -> Filter {
        Filter { inner: self.inner.filter() }
    }

    /// One step with a given miscoverage indicator; returns the step as a dict.
    fn update<'py>(&mut self, py: Python<'py>, err: bool) -> PyResult<Bound<'py, PyDict>> {
        let step = self.inner.update(err);
        step_dict(py, &step)
    }

    /// One step with a unit score: err = score > q_hat(alpha_t).
    fn observe_score<'py>(&mut self, py: Python<'py>, score: f64) -> PyResult<Bound<'py, PyDict>> {
        let step = self.inner.observe_score(score).map_err(to_py)?;
        step_dict(py, &step)
    }

    /// One step with a labelled pair: err = success not in C(s).
    fn observe_pair<'py>(&mut self, py: Python<'py>, s: f64, success: i64) -> PyResult<Bound<'py, PyDict>> {
        let y = conformal::labels_from_ints(&[success]).map_err(to_py)?;
        let step = self.inner.observe_pair(s, y[0]).map_err(to_py)?;
        step_dict(py, &step)
    }

    /// The state (t, alpha_t, n_err, target, gamma, alpha_1, projection) as a dict.
    fn state<'py>(&self, py: Python<'py>) -> PyResult<Bound<'py, PyDict>> {
        let s = self.inner.state();
        let d = PyDict::new(py);
        d.set_item("t", s.t)?;
        d.set_item("alpha_t", s.alpha_t)?;
        d.set_item("n_err", s.n_err)?;
        d.set_item("target", s.config.target)?;
        d.set_item("gamma", s.config.gamma)?;
        d.set_item("alpha_1", s.config.alpha_1)?;
        d.set_item("projection", s.config.projection.map(|p| (p.lower, p.upper)))?;
        Ok(d)
    }
}

/// Fraction of covered steps.
#[pyfunction]
fn marginal_coverage(covered: &Bound<'_, PyAny>) -> PyResult<f64> {
    diagnostics::marginal_coverage(&bools(covered, "covered")?).map_err(to_py)
}

/// (worst coverage over windows of length `window`, start index of that window).
#[pyfunction]
fn worst_window_coverage(covered: &Bound<'_, PyAny>, window: usize) -> PyResult<(f64, usize)> {
    let w = diagnostics::worst_window_coverage(&bools(covered, "covered")?, window).map_err(to_py)?;
    Ok((w.worst, w.start))
}

/// Per-segment coverage: dict with per_segment (array), mean, std (population), dropped.
#[pyfunction]
fn segment_coverage<'py>(
    py: Python<'py>,
    covered: &Bound<'py, PyAny>,
    segment_len: usize,
) -> PyResult<Bound<'py, PyDict>> {
    let seg = diagnostics::segment_coverage(&bools(covered, "covered")?, segment_len).map_err(to_py)?;
    let d = PyDict::new(py);
    d.set_item("per_segment", seg.per_segment.into_pyarray(py))?;
    d.set_item("mean", seg.mean)?;
    d.set_item("std", seg.std)?;
    d.set_item("dropped", seg.dropped)?;
    Ok(d)
}

/// What a filter does on labelled test scenes s, success: (S, n_cand); a dict.
#[pyfunction]
fn evaluate<'py>(
    py: Python<'py>,
    filter: &Filter,
    s: &Bound<'py, PyAny>,
    success: &Bound<'py, PyAny>,
) -> PyResult<Bound<'py, PyDict>> {
    let data = SceneData::new(s, success)?;
    let f = filter.inner;
    let r = py
        .detach(|| {
            let scenes = Scenes::new(&data.s, &data.y, data.n_cand)?;
            diagnostics::evaluate(&f, &scenes)
        })
        .map_err(to_py)?;
    let d = PyDict::new(py);
    d.set_item("n_scenes", r.n_scenes)?;
    d.set_item("n_pairs", r.n_pairs)?;
    d.set_item("pair_coverage", r.pair_coverage)?;
    d.set_item("n_accepted", r.n_accepted)?;
    d.set_item("singleton_precision", r.singleton_precision)?;
    d.set_item("abstention_rate", r.abstention_rate)?;
    d.set_item("retained_fraction", r.retained_fraction)?;
    d.set_item("accepted_failure_rate", r.accepted_failure_rate)?;
    Ok(d)
}

/// Adds the `conformal` submodule to the native module.
pub fn register(parent: &Bound<'_, PyModule>) -> PyResult<()> {
    let py = parent.py();
    let m = PyModule::new(py, "conformal")?;
    m.add_class::<Calibration>()?;
    m.add_class::<Filter>()?;
    m.add_class::<Aci>()?;
    m.add_function(wrap_pyfunction!(conformal_rank, &m)?)?;
    m.add_function(wrap_pyfunction!(min_calibration_size, &m)?)?;
    m.add_function(wrap_pyfunction!(scores, &m)?)?;
    m.add_function(wrap_pyfunction!(unit_scores, &m)?)?;
    m.add_function(wrap_pyfunction!(one_per_scene_choices, &m)?)?;
    m.add_function(wrap_pyfunction!(marginal_coverage, &m)?)?;
    m.add_function(wrap_pyfunction!(worst_window_coverage, &m)?)?;
    m.add_function(wrap_pyfunction!(segment_coverage, &m)?)?;
    m.add_function(wrap_pyfunction!(evaluate, &m)?)?;
    surface::register(&m)?;
    parent.add_submodule(&m)?;
    Ok(())
}
