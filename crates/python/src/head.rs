//! Bindings of the `outcome-head` crate: `outcome_bottleneck.Head` and the
//! distribution helpers. Float64 arrays are converted to float32 (the head's
//! precision); other dtypes are refused with a `TypeError` naming the
//! argument.

use numpy::ndarray::{ArrayD, IxDyn};
use numpy::{IntoPyArray, PyArrayDyn, PyReadonlyArrayDyn};
use outcome_head::tta::{Gaussian, HeadProbe, TtaConfig, objective_grad};
use outcome_head::{Acquisition as RsAcquisition, Head as RsHead, LogLik, Outcome};
use pyo3::exceptions::{PyTypeError, PyValueError};
use pyo3::prelude::*;

use crate::convert::type_name;
use crate::surface::head::{self as surface, InputShapeError, to_py};

/// A float32 numpy array handed back to Python.
type F32Out<'py> = Bound<'py, PyArrayDyn<f32>>;

/// A float array converted to f32, with its shape.
struct F32Array {
    shape: Vec<usize>,
    data: Vec<f32>,
}

fn f32_array(obj: &Bound<'_, PyAny>, name: &str) -> PyResult<F32Array> {
    if let Ok(a) = obj.extract::<PyReadonlyArrayDyn<'_, f32>>() {
        let v = a.as_array();
        return Ok(F32Array { shape: v.shape().to_vec(), data: v.iter().copied().collect() });
    }
    if let Ok(a) = obj.extract::<PyReadonlyArrayDyn<'_, f64>>() {
        let v = a.as_array();
        return Ok(F32Array { shape: v.shape().to_vec(), data: v.iter().map(|&x| x as f32).collect() });
    }
    Err(PyTypeError::new_err(format!(
        "{name} must be a float32 (or float64, converted) numpy array, got {}",
        type_name(obj)
    )))
}

fn shape_err(name: &str, expected: &str, found: &[usize]) -> PyErr {
    InputShapeError::new_err(format!("input `{name}`: expected shape {expected}, found {found:?}"))
}

fn to_numpy<'py>(py: Python<'py>, shape: &[usize], data: Vec<f32>) -> PyResult<Bound<'py, PyArrayDyn<f32>>> {
    let arr = ArrayD::from_shape_vec(IxDyn(shape), data).map_err(|e| PyValueError::new_err(e.to_string()))?;
    Ok(arr.into_pyarray(py))
}

/// The result of `Head.mixture`: latent samples, outputs, s and v.
#[pyclass(module = "outcome_bottleneck", frozen)]
pub struct Mixture {
    k: usize,
    n_a: usize,
    d: usize,
    inner: outcome_head::Mixture,
}

#[pymethods]
impl Mixture {
    /// Latent samples, shape (k, d).
    #[getter]
    fn z<'py>(&self, py: Python<'py>) -> PyResult<Bound<'py, PyArrayDyn<f32>>> {
        to_numpy(py, &[self.k, self.d], self.inner.z.clone())
    }
    /// Head outputs, shape (k, n_a, 6).
    #[getter]
    fn outputs<'py>(&self, py: Python<'py>) -> PyResult<Bound<'py, PyArrayDyn<f32>>> {
        to_numpy(py, &[self.k, self.n_a, 6], self.inner.outputs.clone())
    }
    /// Mixture success mean per action, shape (n_a,).
    #[getter]
    fn s<'py>(&self, py: Python<'py>) -> PyResult<Bound<'py, PyArrayDyn<f32>>> {
        to_numpy(py, &[self.n_a], self.inner.s.clone())
    }
    /// Mixture success variance per action (divisor K), shape (n_a,).
    #[getter]
    fn v<'py>(&self, py: Python<'py>) -> PyResult<Bound<'py, PyArrayDyn<f32>>> {
        to_numpy(py, &[self.n_a], self.inner.v.clone())
    }
}

fn vec1(obj: &Bound<'_, PyAny>, name: &str, d: usize) -> PyResult<Vec<f32>> {
    let a = f32_array(obj, name)?;
    if a.shape != [d] {
        return Err(shape_err(name, &format!("({d},)"), &a.shape));
    }
    Ok(a.data)
}

fn gaussian(mu: &Bound<'_, PyAny>, logvar: &Bound<'_, PyAny>, d: usize, what: [&str; 2]) -> PyResult<Gaussian> {
    Ok(Gaussian { mu: vec1(mu, what[0], d)?, logvar: vec1(logvar, what[1], d)? })
}

/// An outcome head loaded from a bundle folder.
#[pyclass(module = "outcome_bottleneck", frozen)]
pub struct Head {
    inner: RsHead,
}

#[pymethods]
impl Head {
    /// Loads and validates the head of the bundle folder `dir`.
    #[staticmethod]
    fn load(dir: std::path::PathBuf) -> PyResult<Self> {
        Ok(Self { inner: RsHead::load(&dir).map_err(to_py)? })
    }

    /// Latent dimension d.
    #[getter]
    fn latent_dim(&self) -> usize {
        self.inner.latent_dim()
    }

    /// The same head for the gripper descriptor `g` (a head conditioned on the gripper; the
    /// crate's `Head::set_gripper` checks the length and the family's ranges).
    fn with_gripper(&self, g: Vec<f32>) -> PyResult<Self> {
        let mut inner = self.inner.clone();
        inner.set_gripper(&g).map_err(to_py)?;
        Ok(Self { inner })
    }

    /// The gripper descriptor set by `with_gripper`, or None.
    #[getter]
    fn gripper(&self) -> Option<Vec<f32>> {
        self.inner.gripper().map(<[f32]>::to_vec)
    }

    /// The descriptor's component names of a head conditioned on the gripper, or None (a head
    /// of the one gripper it was trained on).
    #[getter]
    fn gripper_names(&self) -> Option<Vec<String>> {
        self.inner.spec().gripper.as_ref().map(|g| g.names.clone())
    }

    /// Number of weights.
    #[getter]
    fn n_parameters(&self) -> usize {
        self.inner.n_parameters()
    }

    /// Flops of one forward over k x n_a pairs (2 per multiply-add).
    fn flops(&self, k: usize, n_a: usize) -> f64 {
        self.inner.flops(k, n_a)
    }

    /// Head outputs on the cross product: z (K, d), a (N_a, 7) -> (K, N_a, 6).
    fn forward<'py>(
        &self,
        py: Python<'py>,
        z: &Bound<'py, PyAny>,
        a: &Bound<'py, PyAny>,
    ) -> PyResult<Bound<'py, PyArrayDyn<f32>>> {
        let z = f32_array(z, "z")?;
        let a = f32_array(a, "a")?;
        let d = self.inner.latent_dim();
        if z.shape.len() != 2 || z.shape[1] != d {
            return Err(shape_err("z", &format!("(K, {d})"), &z.shape));
        }
        if a.shape.len() != 2 || a.shape[1] != 7 {
            return Err(shape_err("a", "(N_a, 7)", &a.shape));
        }
        let (k, n_a) = (z.shape[0], a.shape[0]);
        let head = &self.inner;
        let out = py.detach(|| head.forward_vec(&z.data, k, &a.data, n_a)).map_err(to_py)?;
        to_numpy(py, &[k, n_a, 6], out)
    }

    /// Draws k latents from (mu, logvar) with the ChaCha20 stream of
    /// (seed, stream), runs the head on every action, and returns a Mixture.
    #[pyo3(signature = (mu, logvar, actions, k, seed, stream = 0))]
    fn mixture(
        &self,
        py: Python<'_>,
        mu: &Bound<'_, PyAny>,
        logvar: &Bound<'_, PyAny>,
        actions: &Bound<'_, PyAny>,
        k: usize,
        seed: u64,
        stream: u64,
    ) -> PyResult<Mixture> {
        let mu = f32_array(mu, "mu")?;
        let logvar = f32_array(logvar, "logvar")?;
        let actions = f32_array(actions, "actions")?;
        let d = self.inner.latent_dim();
        if mu.shape != [d] {
            return Err(shape_err("mu", &format!("({d},)"), &mu.shape));
        }
        if logvar.shape != [d] {
            return Err(shape_err("logvar", &format!("({d},)"), &logvar.shape));
        }
        if actions.shape.len() != 2 || actions.shape[1] != 7 {
            return Err(shape_err("actions", "(N_a, 7)", &actions.shape));
        }
        let n_a = actions.shape[0];
        let head = &self.inner;
        let inner =
            py.detach(|| head.mixture(&mu.data, &logvar.data, &actions.data, k, seed, stream)).map_err(to_py)?;
        Ok(Mixture { k, n_a, d, inner })
    }

    /// The probe-assimilation objective of Eq. tta at q for explicit noise
    /// `eps` (m, d), and its gradient: returns (loss, grad_mu, grad_logvar).
    #[pyo3(signature = (prior_mu, prior_logvar, q_mu, q_logvar, eps, action, success, margin, slip, lambda_ = 1.0))]
    #[allow(clippy::too_many_arguments)] // the Python signature: one argument per keyword
    fn probe_gradient<'py>(
        &self,
        py: Python<'py>,
        prior_mu: &Bound<'py, PyAny>,
        prior_logvar: &Bound<'py, PyAny>,
        q_mu: &Bound<'py, PyAny>,
        q_logvar: &Bound<'py, PyAny>,
        eps: &Bound<'py, PyAny>,
        action: &Bound<'py, PyAny>,
        success: bool,
        margin: f32,
        slip: f32,
        lambda_: f32,
    ) -> PyResult<(f64, F32Out<'py>, F32Out<'py>)> {
        let d = self.inner.latent_dim();
        let prior = gaussian(prior_mu, prior_logvar, d, ["prior_mu", "prior_logvar"])?;
        let q = gaussian(q_mu, q_logvar, d, ["q_mu", "q_logvar"])?;
        let eps = f32_array(eps, "eps")?;
        if eps.shape.len() != 2 || eps.shape[1] != d {
            return Err(shape_err("eps", &format!("(m, {d})"), &eps.shape));
        }
        let action = vec1(action, "action", 7)?;
        let probe = HeadProbe::new(&self.inner, &action, Outcome { success, margin, slip }).map_err(to_py)?;
        let g = objective_grad(&probe, &prior, &q, &eps.data, lambda_).map_err(to_py)?;
        Ok((g.loss, to_numpy(py, &[d], g.grad_mu)?, to_numpy(py, &[d], g.grad_logvar)?))
    }

    /// Probe assimilation (Eq. tta) from the prior (mu, logvar) after the
    /// probe `action` observed (success, margin, slip); returns
    /// (mu', logvar', losses per step).
    #[pyo3(signature = (mu, logvar, action, success, margin, slip, steps = 5, samples = 16, step_size = 0.05,
                        trust_radius = 0.5, lambda_ = 1.0, seed = 0, stream = 0))]
    #[allow(clippy::too_many_arguments)] // the Python signature: one argument per keyword
    fn assimilate_probe<'py>(
        &self,
        py: Python<'py>,
        mu: &Bound<'py, PyAny>,
        logvar: &Bound<'py, PyAny>,
        action: &Bound<'py, PyAny>,
        success: bool,
        margin: f32,
        slip: f32,
        steps: usize,
        samples: usize,
        step_size: f32,
        trust_radius: f32,
        lambda_: f32,
        seed: u64,
        stream: u64,
    ) -> PyResult<(F32Out<'py>, F32Out<'py>, Vec<f64>)> {
        let d = self.inner.latent_dim();
        let prior = gaussian(mu, logvar, d, ["mu", "logvar"])?;
        let action = vec1(action, "action", 7)?;
        let cfg = TtaConfig { steps, samples, step_size, trust_radius, lambda: lambda_ };
        let res = self
            .inner
            .assimilate_probe(&prior, &action, Outcome { success, margin, slip }, &cfg, seed, stream)
            .map_err(to_py)?;
        Ok((to_numpy(py, &[d], res.posterior.mu)?, to_numpy(py, &[d], res.posterior.logvar)?, res.losses))
    }
}

/// The acquisition regressor alpha_omega of a bundle folder (docs/sensing.md).
#[pyclass(module = "outcome_bottleneck", frozen)]
pub struct Acquisition {
    inner: RsAcquisition,
}

#[pymethods]
impl Acquisition {
    /// Loads and validates `acquisition.json` + `acquisition.safetensors` of
    /// the bundle folder `dir` (hashes, fields, tensors, latent_dim against
    /// the bundle's head.json).
    #[staticmethod]
    fn load(dir: std::path::PathBuf) -> PyResult<Self> {
        Ok(Self { inner: RsAcquisition::load(&dir).map_err(to_py)? })
    }

    /// Latent dimension d.
    #[getter]
    fn latent_dim(&self) -> usize {
        self.inner.latent_dim()
    }

    /// Number of viewpoints scored.
    #[getter]
    fn n_viewpoints(&self) -> usize {
        self.inner.n_viewpoints()
    }

    /// Hidden layer widths.
    #[getter]
    fn hidden(&self) -> Vec<usize> {
        self.inner.spec().hidden.clone()
    }

    /// Number of weights.
    #[getter]
    fn n_parameters(&self) -> usize {
        self.inner.n_parameters()
    }

    /// alpha_omega(mu, logvar, b) for every viewpoint b: shape (n_viewpoints,).
    fn scores<'py>(
        &self,
        py: Python<'py>,
        mu: &Bound<'py, PyAny>,
        logvar: &Bound<'py, PyAny>,
    ) -> PyResult<Bound<'py, PyArrayDyn<f32>>> {
        let d = self.inner.latent_dim();
        let mu = vec1(mu, "mu", d)?;
        let logvar = vec1(logvar, "logvar", d)?;
        let out = self.inner.scores(&mu, &logvar).map_err(to_py)?;
        to_numpy(py, &[self.inner.n_viewpoints()], out)
    }

    /// `argmax_b alpha_omega(mu, logvar, b)`, ties to the smallest b.
    fn best_viewpoint(&self, mu: &Bound<'_, PyAny>, logvar: &Bound<'_, PyAny>) -> PyResult<usize> {
        let d = self.inner.latent_dim();
        let mu = vec1(mu, "mu", d)?;
        let logvar = vec1(logvar, "logvar", d)?;
        Ok(self.inner.best_viewpoint(&mu, &logvar).map_err(to_py)?.0)
    }
}

/// k latent samples (k, d) from (mu, logvar) with the stream of (seed, stream).
#[pyfunction]
#[pyo3(signature = (mu, logvar, k, seed, stream = 0))]
fn sample_latents<'py>(
    py: Python<'py>,
    mu: &Bound<'py, PyAny>,
    logvar: &Bound<'py, PyAny>,
    k: usize,
    seed: u64,
    stream: u64,
) -> PyResult<Bound<'py, PyArrayDyn<f32>>> {
    let mu = f32_array(mu, "mu")?;
    let logvar = f32_array(logvar, "logvar")?;
    if mu.shape.len() != 1 {
        return Err(shape_err("mu", "(d,)", &mu.shape));
    }
    let d = mu.shape[0];
    let mut z = vec![0.0; k * d];
    outcome_head::sample_latents(&mu.data, &logvar.data, k, seed, stream, &mut z).map_err(to_py)?;
    to_numpy(py, &[k, d], z)
}

/// n candidates (n, 7) drawn from the node's reference measure rho for decision `seq` of a node
/// seeded `seed` (`outcome_head::Rho::sample`, the sampler the decision node runs; the defaults are
/// configs/node.toml's `[rho]`).
#[pyfunction]
#[pyo3(signature = (n, seed, seq, translation_min_m = None, translation_max_m = None, rotation = "top-down",
                    width_min_m = None, width_max_m = None))]
#[allow(clippy::too_many_arguments)]
fn sample_rho<'py>(
    py: Python<'py>,
    n: usize,
    seed: u64,
    seq: u64,
    translation_min_m: Option<[f32; 3]>,
    translation_max_m: Option<[f32; 3]>,
    rotation: &str,
    width_min_m: Option<f32>,
    width_max_m: Option<f32>,
) -> PyResult<Bound<'py, PyArrayDyn<f32>>> {
    let d = outcome_head::Rho::default();
    let rho = outcome_head::Rho {
        translation_min_m: translation_min_m.unwrap_or(d.translation_min_m),
        translation_max_m: translation_max_m.unwrap_or(d.translation_max_m),
        rotation: outcome_head::RhoRotation::parse(rotation).map_err(to_py)?,
        width_min_m: width_min_m.unwrap_or(d.width_min_m),
        width_max_m: width_max_m.unwrap_or(d.width_max_m),
    };
    rho.validate().map_err(to_py)?;
    let mut out = Vec::with_capacity(n * 7);
    rho.sample(seed, seq, n, &mut out);
    to_numpy(py, &[n, 7], out)
}

/// Per-factor log-likelihoods (..., 3) = (success, margin, slip) of outcomes
/// under head outputs (..., 6), as float64.
#[pyfunction]
fn log_lik<'py>(
    py: Python<'py>,
    outputs: &Bound<'py, PyAny>,
    success: PyReadonlyArrayDyn<'py, bool>,
    margin: &Bound<'py, PyAny>,
    slip: &Bound<'py, PyAny>,
) -> PyResult<Bound<'py, PyArrayDyn<f64>>> {
    let outputs = f32_array(outputs, "outputs")?;
    let margin = f32_array(margin, "margin")?;
    let slip = f32_array(slip, "slip")?;
    let success = success.as_array();
    let lead = &outputs.shape[..outputs.shape.len().saturating_sub(1)];
    if outputs.shape.last() != Some(&6) {
        return Err(shape_err("outputs", "(..., 6)", &outputs.shape));
    }
    for (name, s) in [("success", success.shape()), ("margin", &margin.shape[..]), ("slip", &slip.shape[..])] {
        if s != lead {
            return Err(shape_err(name, &format!("{lead:?}"), s));
        }
    }
    let outcomes: Vec<Outcome> = success
        .iter()
        .zip(margin.data.iter().zip(&slip.data))
        .map(|(&success, (&margin, &slip))| Outcome { success, margin, slip })
        .collect();
    let out: Vec<f64> = LogLik::of_rows(&outputs.data, &outcomes)
        .map_err(to_py)?
        .iter()
        .flat_map(|l| [l.success, l.margin, l.slip])
        .collect();
    let mut shape = lead.to_vec();
    shape.push(3);
    let arr = ArrayD::from_shape_vec(IxDyn(&shape), out).map_err(|e| PyValueError::new_err(e.to_string()))?;
    Ok(arr.into_pyarray(py))
}

/// The marginal estimator -log (1/K) sum_k exp(log_p_k) of K log-likelihoods.
#[pyfunction]
fn d_marg(log_p: Vec<f64>) -> f64 {
    outcome_head::d_marg(&log_p)
}

/// The posterior estimator (1/K) sum_k -log_p_k.
#[pyfunction]
fn d_post(log_p: Vec<f64>) -> f64 {
    outcome_head::d_post(&log_p)
}

/// Measured single-core f32 FMA peak in GFLOP/s and the vector lanes used
/// (see `outcome_head::peak`); None without AVX2 + FMA.
#[pyfunction]
fn fma_peak_gflops(py: Python<'_>) -> Option<(f64, usize)> {
    py.detach(outcome_head::peak::fma_peak_gflops)
}

/// Adds the head classes, functions and exceptions to the native module.
pub fn register(m: &Bound<'_, PyModule>) -> PyResult<()> {
    m.add_class::<Head>()?;
    m.add_class::<Acquisition>()?;
    m.add_class::<Mixture>()?;
    m.add_function(wrap_pyfunction!(sample_latents, m)?)?;
    m.add_function(wrap_pyfunction!(sample_rho, m)?)?;
    m.add_function(wrap_pyfunction!(log_lik, m)?)?;
    m.add_function(wrap_pyfunction!(d_marg, m)?)?;
    m.add_function(wrap_pyfunction!(d_post, m)?)?;
    m.add_function(wrap_pyfunction!(fma_peak_gflops, m)?)?;
    surface::register(m)?;
    Ok(())
}
