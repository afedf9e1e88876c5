//! Bindings of the `wrench` crate, exposed as `outcome_bottleneck._native.wrench`
//! and re-exported by `outcome_bottleneck.wrench`.
//!
//! Only conversions live here: float64/float32 numpy arrays in, float64 numpy
//! arrays out (batched), and errors through `to_py`: one exception class per
//! `wrench::Error` variant, all subclasses of `WrenchError` (itself a
//! `ValueError`), generated from `surface.toml` into `surface.rs`. A Python callable
//! can serve as the probe map of the identifiability functions; it then runs
//! through the one Rust implementation of `J_N`, rank and kernel.

use numpy::ndarray::{Array1, Array2};
use numpy::{IntoPyArray, PyArrayMethods};
use pyo3::exceptions::PyTypeError;
use pyo3::prelude::*;
use pyo3::types::PyDict;
use wrench::ident::{ANALYTIC_OUTPUTS_PER_PROBE, DEFAULT_RANK_TOLERANCE, DEFAULT_RELATIVE_STEP};
use wrench::{
    ACTION_DIM, AnalyticProbeMap as RsProbe, Error, GraspAction, GraspContacts, GraspEvaluation, GripperConfig,
    Jacobian, JacobianOptions, ObbFit, ObjectState, ProbeMap, STATE_DIM,
};

use crate::convert::floats;

// The Python signatures spell their defaults as literals (a constant would read `...` in
// `inspect.signature` and the stubs); they are the crate's, checked at compile time.
const _: () = assert!(DEFAULT_RELATIVE_STEP == 1e-6 && DEFAULT_RANK_TOLERANCE == 1e-6);
use crate::surface::wrench::{self as surface, ShapeMismatchError, to_py};

fn shape_err(what: &str, shape: &[usize]) -> PyErr {
    ShapeMismatchError::new_err(format!("{what}: got shape {shape:?}"))
}

/// The parallel-jaw gripper of `configs/gripper.toml`.
#[pyclass(name = "Gripper", module = "outcome_bottleneck.wrench", frozen)]
#[derive(Clone)]
struct Gripper {
    inner: GripperConfig,
}

#[pymethods]
impl Gripper {
    /// Reads and validates a gripper config file.
    #[staticmethod]
    fn load(path: std::path::PathBuf) -> PyResult<Self> {
        Ok(Self { inner: GripperConfig::load(path).map_err(to_py)? })
    }

    /// Path of the repository's `configs/gripper.toml` (as built).
    #[staticmethod]
    fn repository_default_path() -> std::path::PathBuf {
        GripperConfig::repository_default_path()
    }

    /// All fields as a dict.
    fn to_dict<'py>(&self, py: Python<'py>) -> PyResult<Bound<'py, PyDict>> {
        let g = &self.inner;
        let d = PyDict::new(py);
        d.set_item("name", &g.name)?;
        d.set_item("max_opening_m", g.max_opening_m)?;
        d.set_item("pad_half_width_m", g.pad_half_width_m)?;
        d.set_item("pad_half_height_m", g.pad_half_height_m)?;
        d.set_item("jaw_depth_m", g.jaw_depth_m)?;
        d.set_item("finger_thickness_m", g.finger_thickness_m)?;
        d.set_item("max_grip_force_n", g.max_grip_force_n)?;
        d.set_item("pad_friction", g.pad_friction)?;
        d.set_item("patch_rows", g.patch_rows)?;
        d.set_item("patch_cols", g.patch_cols)?;
        d.set_item("pad_compliance_m", g.pad_compliance_m)?;
        d.set_item("lift_height_m", g.lift_height_m)?;
        d.set_item("gravity_m_s2", g.gravity_m_s2)?;
        Ok(d)
    }

    /// A copy with one or more patch settings replaced.
    #[pyo3(signature = (patch_rows=None, patch_cols=None))]
    fn with_patch(&self, patch_rows: Option<usize>, patch_cols: Option<usize>) -> PyResult<Self> {
        Ok(Self { inner: self.inner.with_patch(patch_rows, patch_cols).map_err(to_py)? })
    }

    fn __repr__(&self) -> String {
        format!("Gripper({:?})", self.inner)
    }
}

/// Oriented bounding box of `points` (N, 3); `method` is "best" (the tighter
/// of the two fits), "pca" (parry's covariance box) or "refined".
#[pyfunction]
#[pyo3(signature = (points, method="best"))]
fn fit_obb<'py>(py: Python<'py>, points: &Bound<'py, PyAny>, method: &str) -> PyResult<Bound<'py, PyDict>> {
    let (shape, v) = floats(points, "points")?;
    if shape.len() != 2 || shape[1] != 3 {
        return Err(shape_err("points must be (N, 3)", &shape));
    }
    let pts: Vec<[f64; 3]> = v.chunks_exact(3).map(|c| [c[0], c[1], c[2]]).collect();
    let obb = method.parse::<ObbFit>().and_then(|f| f.fit(&pts)).map_err(to_py)?;
    let m = obb.rotation_matrix();
    let d = PyDict::new(py);
    d.set_item("center", Array1::from(obb.center_m().to_vec()).into_pyarray(py))?;
    d.set_item("rotation", Array2::from_shape_fn((3, 3), |(i, j)| m[i][j]).into_pyarray(py))?;
    d.set_item("axis_angle", Array1::from(obb.axis_angle().to_vec()).into_pyarray(py))?;
    d.set_item("half_extents", Array1::from(obb.half_extents_m.to_vec()).into_pyarray(py))?;
    d.set_item("volume", obb.volume())?;
    d.set_item("method", obb.method.as_str())?;
    Ok(d)
}

fn state_of(v: &[f64]) -> PyResult<ObjectState> {
    ObjectState::from_vector(v).map_err(to_py)
}

fn action_of(v: &[f64]) -> PyResult<GraspAction> {
    GraspAction::from_vector(v).map_err(to_py)
}

fn one_vector(obj: &Bound<'_, PyAny>, name: &str, n: usize) -> PyResult<Vec<f64>> {
    let (shape, v) = floats(obj, name)?;
    if shape != [n] {
        return Err(shape_err(&format!("{name} must be ({n},)"), &shape));
    }
    Ok(v)
}

/// Analytic labels of a batch: `states` (S, 14), `actions` (S, A, 7) or
/// (S, 7). Returns a dict of (S, A) arrays (or (S,) for 2-D actions):
/// `margin`, `success_logit`, `slip_m` (NaN where the grasp misses),
/// `success` (bool), `miss` (uint8: 0 contact, 1/2 no contact on the
/// negative/positive jaw, 3/4 that pad starts inside the box, 5 palm
/// collision) and `contact_count`.
#[pyfunction]
fn evaluate<'py>(
    py: Python<'py>,
    states: &Bound<'py, PyAny>,
    actions: &Bound<'py, PyAny>,
    gripper: &Gripper,
) -> PyResult<Bound<'py, PyDict>> {
    let (ss, sv) = floats(states, "states")?;
    let (as_, av) = floats(actions, "actions")?;
    if ss.len() != 2 || ss[1] != STATE_DIM {
        return Err(shape_err("states must be (S, 14)", &ss));
    }
    let s = ss[0];
    let (per, flat) = match as_.as_slice() {
        [n, a, 7] if *n == s => (*a, false),
        [n, 7] if *n == s => (1, true),
        _ => return Err(shape_err("actions must be (S, A, 7) or (S, 7) with S = len(states)", &as_)),
    };
    let g = &gripper.inner;
    let out = py.detach(|| wrench::evaluate_batch(&sv, &av, per, g)).map_err(to_py)?;
    let mut margin = Array2::<f64>::from_elem((s, per), f64::NAN);
    let mut logit = margin.clone();
    let mut slip = margin.clone();
    let mut success = Array2::<bool>::from_elem((s, per), false);
    let mut miss = Array2::<u8>::zeros((s, per));
    let mut count = Array2::<u32>::zeros((s, per));
    for (k, e) in out.iter().enumerate() {
        let idx = (k / per, k % per);
        match e {
            GraspEvaluation::Grasp(l) => {
                margin[idx] = l.margin;
                logit[idx] = l.success_logit;
                slip[idx] = l.slip_m;
                success[idx] = l.success();
                count[idx] = l.contact_count as u32;
            }
            GraspEvaluation::Miss(m) => miss[idx] = m.code(),
        }
    }
    let d = PyDict::new(py);
    if flat {
        d.set_item("margin", margin.column(0).to_owned().into_pyarray(py))?;
        d.set_item("success_logit", logit.column(0).to_owned().into_pyarray(py))?;
        d.set_item("slip_m", slip.column(0).to_owned().into_pyarray(py))?;
        d.set_item("success", success.column(0).to_owned().into_pyarray(py))?;
        d.set_item("miss", miss.column(0).to_owned().into_pyarray(py))?;
        d.set_item("contact_count", count.column(0).to_owned().into_pyarray(py))?;
    } else {
        d.set_item("margin", margin.into_pyarray(py))?;
        d.set_item("success_logit", logit.into_pyarray(py))?;
        d.set_item("slip_m", slip.into_pyarray(py))?;
        d.set_item("success", success.into_pyarray(py))?;
        d.set_item("miss", miss.into_pyarray(py))?;
        d.set_item("contact_count", count.into_pyarray(py))?;
    }
    Ok(d)
}

/// Contacts of one grasp: dict with `miss` (code, 0 = contact) and (K, 3)
/// arrays `points`, `normals` (inward), `tangents_u`, `tangents_v`, world
/// frame, plus `weights` (K,) and `jaw` (K,) (0 negative, 1 positive).
#[pyfunction]
fn contacts<'py>(
    py: Python<'py>,
    state: &Bound<'py, PyAny>,
    action: &Bound<'py, PyAny>,
    gripper: &Gripper,
) -> PyResult<Bound<'py, PyDict>> {
    let s = state_of(&one_vector(state, "state", STATE_DIM)?)?;
    let a = action_of(&one_vector(action, "action", ACTION_DIM)?)?;
    let res = wrench::grasp_contacts(&s, &a, &gripper.inner).map_err(to_py)?;
    let (code, cs) = match res {
        GraspContacts::Touch(c) => (0u8, c),
        GraspContacts::Miss(m) => (m.code(), Vec::new()),
    };
    let k = cs.len();
    let arr = |f: &dyn Fn(&wrench::Contact) -> [f64; 3]| Array2::from_shape_fn((k, 3), |(i, j)| f(&cs[i])[j]);
    let d = PyDict::new(py);
    d.set_item("miss", code)?;
    d.set_item("points", arr(&|c| c.point_world).into_pyarray(py))?;
    d.set_item("normals", arr(&|c| c.normal_world).into_pyarray(py))?;
    d.set_item("tangents_u", arr(&|c| c.tangent_u_world).into_pyarray(py))?;
    d.set_item("tangents_v", arr(&|c| c.tangent_v_world).into_pyarray(py))?;
    d.set_item("weights", Array1::from_iter(cs.iter().map(|c| c.weight)).into_pyarray(py))?;
    d.set_item("jaw", Array1::from_iter(cs.iter().map(|c| c.jaw.index())).into_pyarray(py))?;
    Ok(d)
}

/// The primitive wrenches of one grasp, (8 K, 6), box frame, torques / L:
/// the points whose convex hull is the grasp wrench set. Returns
/// `(wrenches, miss_code)`; a miss gives a (0, 6) array.
#[pyfunction]
fn wrenches<'py>(
    py: Python<'py>,
    state: &Bound<'py, PyAny>,
    action: &Bound<'py, PyAny>,
    gripper: &Gripper,
) -> PyResult<(Bound<'py, numpy::PyArray2<f64>>, u8)> {
    let s = state_of(&one_vector(state, "state", STATE_DIM)?)?;
    let a = action_of(&one_vector(action, "action", ACTION_DIM)?)?;
    let (code, w) = match wrench::grasp_contacts(&s, &a, &gripper.inner).map_err(to_py)? {
        GraspContacts::Touch(c) => {
            let b = wrench::wrench_space::contact_bases(&c, &s);
            (0u8, wrench::wrench_space::primitive_wrenches(&b))
        }
        GraspContacts::Miss(m) => (m.code(), Vec::new()),
    };
    let arr = Array2::from_shape_fn((w.len(), 6), |(i, j)| w[i][j]);
    Ok((arr.into_pyarray(py), code))
}

/// Support-function epsilon of explicit wrench sets: (M, 6) -> float, or a
/// batch (B, M, 6) -> (B,).
#[pyfunction]
fn epsilon_of_wrenches<'py>(py: Python<'py>, wrenches: &Bound<'py, PyAny>) -> PyResult<Py<PyAny>> {
    let (shape, v) = floats(wrenches, "wrenches")?;
    let rows: Vec<[f64; 6]> = v.chunks_exact(6).map(|c| [c[0], c[1], c[2], c[3], c[4], c[5]]).collect();
    match shape.as_slice() {
        [_, 6] => Ok(wrench::quality::epsilon_of_wrenches(&rows).into_pyobject(py)?.into_any().unbind()),
        [b, m, 6] => {
            let out =
                Array1::from_iter((0..*b).map(|i| wrench::quality::epsilon_of_wrenches(&rows[i * m..(i + 1) * m])));
            Ok(out.into_pyarray(py).into_any().unbind())
        }
        _ => Err(shape_err("wrenches must be (M, 6) or (B, M, 6)", &shape)),
    }
}

/// The 140 unit directions of the support function, (140, 6).
#[pyfunction]
fn directions<'py>(py: Python<'py>) -> Bound<'py, numpy::PyArray2<f64>> {
    let d = wrench::quality::directions();
    Array2::from_shape_fn((d.len(), 6), |(i, j)| d[i][j]).into_pyarray(py)
}

/// The analytic probe map over a fixed probe set (callable on a state).
#[pyclass(name = "AnalyticProbeMap", module = "outcome_bottleneck.wrench")]
struct AnalyticProbeMap {
    inner: RsProbe,
}

#[pymethods]
impl AnalyticProbeMap {
    #[new]
    fn new(gripper: &Gripper, actions: &Bound<'_, PyAny>) -> PyResult<Self> {
        let (shape, v) = floats(actions, "actions")?;
        if shape.len() != 2 || shape[1] != ACTION_DIM {
            return Err(shape_err("actions must be (N, 7)", &shape));
        }
        let acts = v.chunks_exact(ACTION_DIM).map(action_of).collect::<PyResult<Vec<_>>>()?;
        Ok(Self { inner: RsProbe::new(gripper.inner.clone(), acts).map_err(to_py)? })
    }

    /// Outputs per probe: margin, success logit, slip.
    #[classattr]
    fn outputs_per_probe() -> usize {
        ANALYTIC_OUTPUTS_PER_PROBE
    }

    /// Phi_N at one state (14,) -> (3 N,), or a batch (S, 14) -> (S, 3 N).
    fn __call__<'py>(&mut self, py: Python<'py>, x: &Bound<'py, PyAny>) -> PyResult<Py<PyAny>> {
        let (shape, v) = floats(x, "x")?;
        match shape.as_slice() {
            [STATE_DIM] => {
                let out = self.inner.evaluate(&v).map_err(to_py)?;
                Ok(Array1::from(out).into_pyarray(py).into_any().unbind())
            }
            [s, STATE_DIM] => {
                let rows = self.inner.actions().len() * ANALYTIC_OUTPUTS_PER_PROBE;
                let mut out = Array2::<f64>::zeros((*s, rows));
                for (i, x) in v.chunks_exact(STATE_DIM).enumerate() {
                    let o = self.inner.evaluate(x).map_err(to_py)?;
                    for (j, val) in o.into_iter().enumerate() {
                        out[(i, j)] = val;
                    }
                }
                Ok(out.into_pyarray(py).into_any().unbind())
            }
            _ => Err(shape_err("x must be (14,) or (S, 14)", &shape)),
        }
    }
}

/// A Python callable `f(x: ndarray (n,)) -> array-like (m,)` as a probe map.
/// A Python exception inside `f` is kept and re-raised unchanged.
struct PyProbe<'py> {
    f: Bound<'py, PyAny>,
    dim: usize,
    error: Option<PyErr>,
}

impl ProbeMap for PyProbe<'_> {
    fn state_dim(&self) -> usize {
        self.dim
    }
    fn evaluate(&mut self, x: &[f64]) -> Result<Vec<f64>, Error> {
        let py = self.f.py();
        let arg = Array1::from(x.to_vec()).into_pyarray(py);
        let res = self.f.call1((arg,)).and_then(|r| {
            let np = py.import("numpy")?;
            let a = np.call_method1("asarray", (r, "float64"))?;
            let a = a.call_method0("ravel")?;
            let arr = a.cast_into::<numpy::PyArray1<f64>>()?;
            Ok(arr.readonly().as_slice()?.to_vec())
        });
        match res {
            Ok(v) => Ok(v),
            Err(e) => {
                let message = e.to_string();
                self.error = Some(e);
                Err(Error::ProbeMapFailed { message })
            }
        }
    }
}

fn with_probe<'py, T>(
    f: &Bound<'py, PyAny>,
    dim: usize,
    run: impl FnOnce(&mut dyn ProbeMap) -> Result<T, Error>,
) -> PyResult<T> {
    if let Ok(mut a) = f.cast::<AnalyticProbeMap>().map(|b| b.borrow_mut()) {
        return run(&mut a.inner).map_err(to_py);
    }
    if !f.is_callable() {
        return Err(PyTypeError::new_err("probe map must be an AnalyticProbeMap or a callable"));
    }
    let mut p = PyProbe { f: f.clone(), dim, error: None };
    match run(&mut p) {
        Ok(v) => Ok(v),
        Err(e) => Err(p.error.take().unwrap_or_else(|| to_py(e))),
    }
}

fn jacobian_array<'py>(py: Python<'py>, j: &Jacobian) -> Bound<'py, numpy::PyArray2<f64>> {
    Array2::from_shape_fn((j.rows, j.cols), |(r, c)| j.get(r, c)).into_pyarray(py)
}

/// `J_N(x)` of a probe map (an `AnalyticProbeMap` or any callable) by
/// central differences with step `relative_step * max(1, |x_i|)`: (m, n).
#[pyfunction]
#[pyo3(signature = (probe_map, x, relative_step=1e-6))]
fn jacobian<'py>(
    py: Python<'py>,
    probe_map: &Bound<'py, PyAny>,
    x: &Bound<'py, PyAny>,
    relative_step: f64,
) -> PyResult<Bound<'py, numpy::PyArray2<f64>>> {
    let (shape, xv) = floats(x, "x")?;
    if shape.len() != 1 {
        return Err(shape_err("x must be 1-D", &shape));
    }
    let opts = JacobianOptions { relative_step };
    let j = with_probe(probe_map, xv.len(), |p| wrench::jacobian(p, &xv, &opts))?;
    Ok(jacobian_array(py, &j))
}

fn rank_dict<'py>(py: Python<'py>, rk: &wrench::RankKernel, n: usize) -> PyResult<Bound<'py, PyDict>> {
    let d = PyDict::new(py);
    d.set_item("singular_values", Array1::from(rk.singular_values.clone()).into_pyarray(py))?;
    d.set_item("rank", rk.rank)?;
    d.set_item("threshold", rk.threshold)?;
    let k = rk.kernel.len();
    d.set_item("kernel", Array2::from_shape_fn((n, k), |(i, j)| rk.kernel[j][i]).into_pyarray(py))?;
    Ok(d)
}

/// Rank of `j` (m, n) at `relative_tolerance * sigma_max` and an orthonormal
/// kernel basis: dict `singular_values`, `rank`, `threshold`, `kernel` (n, k).
#[pyfunction]
#[pyo3(signature = (j, relative_tolerance=1e-6))]
fn rank_kernel<'py>(py: Python<'py>, j: &Bound<'py, PyAny>, relative_tolerance: f64) -> PyResult<Bound<'py, PyDict>> {
    let (shape, v) = floats(j, "j")?;
    if shape.len() != 2 {
        return Err(shape_err("j must be (m, n)", &shape));
    }
    let jac = Jacobian { rows: shape[0], cols: shape[1], data: v };
    let rk = wrench::rank_and_kernel(&jac, relative_tolerance).map_err(to_py)?;
    rank_dict(py, &rk, shape[1])
}

/// `J_N(x)`, its rank and kernel in one call: the dict of `rank_kernel`
/// plus `jacobian`.
#[pyfunction]
#[pyo3(signature = (probe_map, x, relative_step=1e-6, relative_tolerance=1e-6))]
fn identifiability<'py>(
    py: Python<'py>,
    probe_map: &Bound<'py, PyAny>,
    x: &Bound<'py, PyAny>,
    relative_step: f64,
    relative_tolerance: f64,
) -> PyResult<Bound<'py, PyDict>> {
    let (shape, xv) = floats(x, "x")?;
    if shape.len() != 1 {
        return Err(shape_err("x must be 1-D", &shape));
    }
    let opts = JacobianOptions { relative_step };
    let (j, rk) = with_probe(probe_map, xv.len(), |p| wrench::identifiability(p, &xv, &opts, relative_tolerance))?;
    let d = rank_dict(py, &rk, xv.len())?;
    d.set_item("jacobian", jacobian_array(py, &j))?;
    Ok(d)
}

/// Principal angles (radians, ascending) between the column spans of `a`
/// (n, p) and `b` (n, q): min(dim A, dim B) of them.
#[pyfunction]
fn principal_angles<'py>(
    py: Python<'py>,
    a: &Bound<'py, PyAny>,
    b: &Bound<'py, PyAny>,
) -> PyResult<Bound<'py, numpy::PyArray1<f64>>> {
    let cols = |obj: &Bound<'py, PyAny>, name: &str| -> PyResult<Vec<Vec<f64>>> {
        let (shape, v) = floats(obj, name)?;
        if shape.len() != 2 {
            return Err(shape_err(&format!("{name} must be (n, k)"), &shape));
        }
        let (n, k) = (shape[0], shape[1]);
        Ok((0..k).map(|j| (0..n).map(|i| v[i * k + j]).collect()).collect())
    };
    let (ca, cb) = (cols(a, "a")?, cols(b, "b")?);
    let ang = wrench::principal_angles(&ca, &cb).map_err(to_py)?;
    Ok(Array1::from(ang).into_pyarray(py))
}

/// Adds the `wrench` submodule to the native module.
pub fn register(parent: &Bound<'_, PyModule>) -> PyResult<()> {
    let py = parent.py();
    let m = PyModule::new(py, "wrench")?;
    m.add_class::<Gripper>()?;
    m.add_class::<AnalyticProbeMap>()?;
    m.add_function(wrap_pyfunction!(fit_obb, &m)?)?;
    m.add_function(wrap_pyfunction!(evaluate, &m)?)?;
    m.add_function(wrap_pyfunction!(contacts, &m)?)?;
    m.add_function(wrap_pyfunction!(wrenches, &m)?)?;
    m.add_function(wrap_pyfunction!(epsilon_of_wrenches, &m)?)?;
    m.add_function(wrap_pyfunction!(directions, &m)?)?;
    m.add_function(wrap_pyfunction!(jacobian, &m)?)?;
    m.add_function(wrap_pyfunction!(rank_kernel, &m)?)?;
    m.add_function(wrap_pyfunction!(identifiability, &m)?)?;
    m.add_function(wrap_pyfunction!(principal_angles, &m)?)?;
    m.add("STATE_DIM", STATE_DIM)?;
    m.add("ACTION_DIM", ACTION_DIM)?;
    m.add("N_DIRECTIONS", wrench::quality::N_DIRECTIONS)?;
    let miss_codes = PyDict::new(py);
    for (code, name) in wrench::MISS_CODE_NAMES.iter().enumerate() {
        miss_codes.set_item(code, *name)?;
    }
    m.add("MISS_CODES", miss_codes)?;
    surface::register(&m)?;
    parent.add_submodule(&m)?;
    Ok(())
}
