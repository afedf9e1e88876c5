//! The amortised acquisition regressor alpha_omega(mu, logvar, b) (paper Eq.
//! acq; contract in `docs/sensing.md`): the predicted information gain of
//! acquiring viewpoint `b` of the camera ring, in units of U.
//!
//! Files (optional in a bundle, both listed in `manifest.json`):
//! `acquisition.json` (layout) and `acquisition.safetensors` (f32, torch
//! `Linear` layout out x in). Network:
//!
//! ```text
//! x   = concat(mu (d), logvar (d), one_hot(b) (n_viewpoints))
//! h_i = silu(W_i h_{i-1} + b_i)        for each width of `hidden`
//! a   = w_o h + b_o                    one output per viewpoint
//! ```
//!
//! Validation follows [`crate::bundle`]: the manifest hashes of both files
//! first, then the schema version and fields (including `latent_dim` against
//! the bundle's `head.json`), then every tensor's presence, dtype, shape and
//! finiteness; tensors the layout does not name are refused. The forward
//! pass runs all viewpoints as one batch through the head's [`Dense`] layers
//! and kernels.

use std::path::{Path, PathBuf};

use serde::{Deserialize, Serialize};

use crate::bundle::{HEAD_JSON, check_hash, parse_spec, parse_tensors, read_file, read_manifest};
use crate::error::{Error, Result};
use crate::head::Dense;

/// The `acquisition.json` schema version this build reads.
pub const ACQ_SCHEMA_VERSION: u64 = 1;
/// File name of the regressor's weights inside a bundle.
pub const ACQ_WEIGHTS: &str = "acquisition.safetensors";
/// File name of the regressor's description inside a bundle.
pub const ACQ_JSON: &str = "acquisition.json";
/// The input blocks, in order (docs/sensing.md).
pub const ACQ_INPUT: [&str; 3] = ["mu", "logvar", "viewpoint_one_hot"];
/// The regression target (docs/sensing.md).
pub const ACQ_TARGET: &str = "ig_true";

/// The content of `acquisition.json`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct AcquisitionSpec {
    /// Version of this schema; must equal [`ACQ_SCHEMA_VERSION`].
    pub schema_version: u64,
    /// Latent dimension d (must equal the head's).
    pub latent_dim: usize,
    /// Viewpoints of the camera ring (the one-hot width).
    pub n_viewpoints: usize,
    /// Widths of the hidden layers, each followed by SiLU.
    pub hidden: Vec<usize>,
    /// Activation function; only `"silu"` is defined.
    pub activation: String,
    /// Input blocks; must equal [`ACQ_INPUT`].
    pub input: Vec<String>,
    /// Regression target; must equal [`ACQ_TARGET`].
    pub target: String,
    /// Hash of the training configuration that produced the regressor.
    pub config_hash: String,
    /// The ring camera of the first view the regressor was trained from
    /// (`first_view` of `obtrain acquisition`). Re-fusing it gains nothing,
    /// so [`Acquisition::choose`] never picks it. Absent in files written
    /// before it existed (then every viewpoint is a candidate).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub first_view: Option<usize>,
}

impl AcquisitionSpec {
    /// Checks every field for values the regressor cannot use.
    pub fn validate(&self, file: &Path) -> Result<()> {
        let bad = |field: &str, message: String| Error::InvalidField {
            file: file.to_path_buf(),
            field: field.to_string(),
            message,
        };
        if self.schema_version != ACQ_SCHEMA_VERSION {
            return Err(Error::SchemaVersion {
                file: file.to_path_buf(),
                found: self.schema_version,
                supported: ACQ_SCHEMA_VERSION,
            });
        }
        if self.latent_dim == 0 {
            return Err(bad("latent_dim", "must be positive".into()));
        }
        if self.n_viewpoints == 0 {
            return Err(bad("n_viewpoints", "must be positive".into()));
        }
        // The input width 2 d + n_viewpoints must exist (a fuzzed file with
        // n_viewpoints near usize::MAX overflowed it, issue 18).
        if self.latent_dim.checked_mul(2).and_then(|w| w.checked_add(self.n_viewpoints)).is_none() {
            return Err(bad(
                "n_viewpoints",
                format!("the input width 2 * {} + {} overflows", self.latent_dim, self.n_viewpoints),
            ));
        }
        if self.hidden.contains(&0) {
            return Err(bad("hidden", format!("widths must be positive, found {:?}", self.hidden)));
        }
        if self.activation != "silu" {
            return Err(bad("activation", format!("only \"silu\" is defined, found {:?}", self.activation)));
        }
        if self.input.iter().map(String::as_str).ne(ACQ_INPUT) {
            return Err(bad("input", format!("must be {ACQ_INPUT:?}, found {:?}", self.input)));
        }
        if self.target != ACQ_TARGET {
            return Err(bad("target", format!("must be {ACQ_TARGET:?}, found {:?}", self.target)));
        }
        if let Some(v) = self.first_view
            && v >= self.n_viewpoints
        {
            return Err(bad("first_view", format!("{v} is not one of the {} viewpoints", self.n_viewpoints)));
        }
        Ok(())
    }

    /// Input width `2 d + n_viewpoints` (saturating; [`AcquisitionSpec::validate`]
    /// refuses a spec where it overflows).
    pub fn input_dim(&self) -> usize {
        self.latent_dim.saturating_mul(2).saturating_add(self.n_viewpoints)
    }

    /// The tensors the layout needs, as (name, shape) in a fixed order.
    pub fn tensor_shapes(&self) -> Vec<(String, Vec<usize>)> {
        let mut v = Vec::new();
        let mut n_in = self.input_dim();
        for (i, &w) in self.hidden.iter().enumerate() {
            v.push((format!("layers.{i}.weight"), vec![w, n_in]));
            v.push((format!("layers.{i}.bias"), vec![w]));
            n_in = w;
        }
        v.push(("out.weight".into(), vec![1, n_in]));
        v.push(("out.bias".into(), vec![1]));
        v
    }
}

/// Parses and validates `acquisition.json` bytes; the schema version is
/// checked before any other field.
pub fn parse_acquisition_spec(file: &Path, bytes: &[u8]) -> Result<AcquisitionSpec> {
    let spec: AcquisitionSpec = crate::bundle::parse_versioned_json(file, bytes, ACQ_SCHEMA_VERSION)?;
    spec.validate(file)?;
    Ok(spec)
}

/// Reusable buffers of [`Acquisition::scores_into`].
#[derive(Debug, Default, Clone)]
pub struct AcquisitionScratch {
    x: Vec<f32>,
    h: [Vec<f32>; 2],
}

/// A loaded acquisition regressor alpha_omega.
#[derive(Debug, Clone)]
pub struct Acquisition {
    spec: AcquisitionSpec,
    layers: Vec<Dense>,
    out: Dense,
    dir: PathBuf,
}

impl Acquisition {
    /// Loads and validates the acquisition files of the bundle folder `dir`
    /// (checking `latent_dim` against the bundle's `head.json`).
    pub fn load(dir: impl AsRef<Path>) -> Result<Self> {
        let dir = dir.as_ref();
        let manifest = read_manifest(dir)?;
        let json_path = dir.join(ACQ_JSON);
        let json_bytes = read_file(&json_path)?;
        check_hash(dir, &manifest, ACQ_JSON, &json_bytes)?;
        let st_path = dir.join(ACQ_WEIGHTS);
        let st_bytes = read_file(&st_path)?;
        check_hash(dir, &manifest, ACQ_WEIGHTS, &st_bytes)?;
        let head_path = dir.join(HEAD_JSON);
        let head_bytes = read_file(&head_path)?;
        check_hash(dir, &manifest, HEAD_JSON, &head_bytes)?;

        let spec = parse_acquisition_spec(&json_path, &json_bytes)?;
        let head_d = parse_spec(&head_path, &head_bytes)?.latent_dim;
        if spec.latent_dim != head_d {
            return Err(Error::InvalidField {
                file: json_path,
                field: "latent_dim".into(),
                message: format!("{} differs from the head's latent_dim {head_d} ({})", spec.latent_dim, HEAD_JSON),
            });
        }
        let mut tensors = parse_tensors(&st_path, &st_bytes, &spec.tensor_shapes())?;
        let mut n_in = spec.input_dim();
        let mut layers = Vec::with_capacity(spec.hidden.len());
        for (i, &w) in spec.hidden.iter().enumerate() {
            layers.push(Dense::take_from(&mut tensors, &st_path, &format!("layers.{i}"), n_in, w)?);
            n_in = w;
        }
        let out = Dense::take_from(&mut tensors, &st_path, "out", n_in, 1)?;
        Ok(Self { spec, layers, out, dir: dir.to_path_buf() })
    }

    /// [`Acquisition::load`] when the bundle holds acquisition files; `None`
    /// when it holds neither. One file without the other is refused (the
    /// missing one is named).
    pub fn load_optional(dir: impl AsRef<Path>) -> Result<Option<Self>> {
        let dir = dir.as_ref();
        if !dir.join(ACQ_JSON).exists() && !dir.join(ACQ_WEIGHTS).exists() {
            return Ok(None);
        }
        Self::load(dir).map(Some)
    }

    /// The layout read from `acquisition.json`.
    pub fn spec(&self) -> &AcquisitionSpec {
        &self.spec
    }

    /// The bundle folder it was read from.
    pub fn dir(&self) -> &Path {
        &self.dir
    }

    /// Latent dimension d.
    pub fn latent_dim(&self) -> usize {
        self.spec.latent_dim
    }

    /// Number of viewpoints scored.
    pub fn n_viewpoints(&self) -> usize {
        self.spec.n_viewpoints
    }

    /// Number of weights.
    pub fn n_parameters(&self) -> usize {
        self.layers.iter().chain(std::iter::once(&self.out)).map(|d| d.weight.len() + d.bias.len()).sum()
    }

    /// alpha_omega(mu, logvar, b) for every viewpoint b into `out`
    /// (`n_viewpoints` values), all viewpoints as one batch.
    pub fn scores_into(
        &self,
        mu: &[f32],
        logvar: &[f32],
        out: &mut [f32],
        scratch: &mut AcquisitionScratch,
    ) -> Result<()> {
        let d = self.spec.latent_dim;
        let nv = self.spec.n_viewpoints;
        for (name, v) in [("mu", mu), ("logvar", logvar)] {
            if v.len() != d {
                return Err(Error::InputShape {
                    name,
                    expected: format!("{d} values"),
                    found: format!("{} values", v.len()),
                });
            }
            if let Some(index) = v.iter().position(|x| !x.is_finite()) {
                return Err(Error::NonFiniteInput { name, index });
            }
        }
        if out.len() != nv {
            return Err(Error::InputShape {
                name: "out",
                expected: format!("{nv} values"),
                found: format!("{} values", out.len()),
            });
        }
        let width = self.spec.input_dim();
        scratch.x.clear();
        scratch.x.resize(nv * width, 0.0);
        for (b, row) in scratch.x.chunks_exact_mut(width).enumerate() {
            row[..d].copy_from_slice(mu);
            row[d..2 * d].copy_from_slice(logvar);
            row[2 * d + b] = 1.0;
        }
        let widest = self.layers.iter().map(|l| l.n_out).max().unwrap_or(0);
        for buf in &mut scratch.h {
            if buf.len() < nv * widest {
                buf.resize(nv * widest, 0.0);
            }
        }
        // Layer i reads x (i = 0) or h[(i - 1) % 2] and writes h[i % 2].
        let [h0, h1] = &mut scratch.h;
        for (i, layer) in self.layers.iter().enumerate() {
            let (src, dst) = if i % 2 == 0 { (&*h1, &mut *h0) } else { (&*h0, &mut *h1) };
            let input: &[f32] = if i == 0 { &scratch.x } else { src };
            layer.apply(input, nv, dst, true);
        }
        let last: &[f32] = match self.layers.len() {
            0 => &scratch.x,
            n if n % 2 == 1 => h0,
            _ => h1,
        };
        self.out.apply(last, nv, out, false);
        Ok(())
    }

    /// [`Acquisition::scores_into`] into a new vector with its own scratch.
    pub fn scores(&self, mu: &[f32], logvar: &[f32]) -> Result<Vec<f32>> {
        let mut out = vec![0.0; self.spec.n_viewpoints];
        self.scores_into(mu, logvar, &mut out, &mut AcquisitionScratch::default())?;
        Ok(out)
    }

    /// `b* = argmax_b alpha_omega(mu, logvar, b)` over the viewpoints other
    /// than the spec's `first_view` (all of them when it is absent or the
    /// ring has one viewpoint), the smallest index among ties; `None` when
    /// no candidate score is finite.
    pub fn choose(&self, scores: &[f32]) -> Option<usize> {
        argmax_first_except(scores, self.spec.first_view.filter(|_| scores.len() > 1))
    }

    /// [`Acquisition::choose`] on the scores of `(mu, logvar)`, and the scores.
    pub fn best_viewpoint(&self, mu: &[f32], logvar: &[f32]) -> Result<(usize, Vec<f32>)> {
        let scores = self.scores(mu, logvar)?;
        let b = self.choose(&scores).ok_or_else(|| Error::InvalidArgument {
            name: "scores",
            message: format!("no finite acquisition score among {scores:?}"),
        })?;
        Ok((b, scores))
    }
}

/// The index of the largest finite value, the smallest index among ties;
/// `None` when no value is finite.
pub fn argmax_first(values: &[f32]) -> Option<usize> {
    argmax_first_except(values, None)
}

/// [`argmax_first`] over every index but `skip`.
fn argmax_first_except(values: &[f32], skip: Option<usize>) -> Option<usize> {
    let mut best: Option<usize> = None;
    for (i, &x) in values.iter().enumerate() {
        if Some(i) != skip && x.is_finite() && best.is_none_or(|b| x > values[b]) {
            best = Some(i);
        }
    }
    best
}

#[cfg(test)]
mod tests {
    use std::collections::HashMap;
    use std::fs;

    use safetensors::Dtype;
    use safetensors::tensor::TensorView;

    use super::*;
    use crate::bundle::{MANIFEST, Manifest, sha256_hex};

    /// A seeded acquisition regressor written next to a minimal head.json.
    struct Fixture {
        dir: PathBuf,
        spec: AcquisitionSpec,
        tensors: Vec<(String, Vec<usize>, Vec<f32>)>,
    }

    fn lcg(state: &mut u64) -> f32 {
        *state = state.wrapping_mul(6_364_136_223_846_793_005).wrapping_add(1_442_695_040_888_963_407);
        ((*state >> 40) as f32 / (1_u64 << 24) as f32) - 0.5
    }

    fn head_json(d: usize) -> String {
        serde_json::json!({
            "schema_version": 1, "latent_dim": d, "action_dim": 7, "hidden": 8,
            "action_layers": [8], "trunk_layers": [8], "activation": "silu",
            "action_mean": vec![0.0; 7], "action_std": vec![1.0; 7],
            "outputs": crate::bundle::OUTPUT_NAMES, "config_hash": "test"
        })
        .to_string()
    }

    impl Fixture {
        fn new(tag: &str, d: usize, nv: usize, hidden: Vec<usize>) -> Self {
            let dir = std::env::temp_dir().join(format!("ob-acq-{}-{tag}", std::process::id()));
            let _ = fs::remove_dir_all(&dir);
            fs::create_dir_all(&dir).unwrap();
            let spec = AcquisitionSpec {
                schema_version: 1,
                latent_dim: d,
                n_viewpoints: nv,
                hidden,
                activation: "silu".into(),
                input: ACQ_INPUT.iter().map(|s| s.to_string()).collect(),
                target: ACQ_TARGET.into(),
                config_hash: "0".repeat(64),
                first_view: None,
            };
            let mut state = 17_u64;
            let tensors = spec
                .tensor_shapes()
                .into_iter()
                .map(|(n, s)| {
                    let len = s.iter().product();
                    (n, s, (0..len).map(|_| lcg(&mut state)).collect())
                })
                .collect();
            let f = Self { dir, spec, tensors };
            fs::write(f.dir.join(HEAD_JSON), head_json(d)).unwrap();
            f.write();
            f
        }

        fn write_raw(&self, json: &str, tensors: &[(String, Dtype, Vec<usize>, Vec<u8>)]) {
            fs::write(self.dir.join(ACQ_JSON), json).unwrap();
            let views: Vec<(String, TensorView<'_>)> =
                tensors.iter().map(|(n, dt, s, b)| (n.clone(), TensorView::new(*dt, s.clone(), b).unwrap())).collect();
            let bytes = safetensors::serialize(views, None::<HashMap<String, String>>).unwrap();
            fs::write(self.dir.join(ACQ_WEIGHTS), bytes).unwrap();
            self.rehash();
        }

        fn raw(&self) -> Vec<(String, Dtype, Vec<usize>, Vec<u8>)> {
            self.tensors
                .iter()
                .map(|(n, s, v)| (n.clone(), Dtype::F32, s.clone(), v.iter().flat_map(|x| x.to_le_bytes()).collect()))
                .collect()
        }

        fn write(&self) {
            self.write_raw(&serde_json::to_string(&self.spec).unwrap(), &self.raw());
        }

        fn rehash(&self) {
            let mut files = std::collections::BTreeMap::new();
            for name in [HEAD_JSON, ACQ_JSON, ACQ_WEIGHTS] {
                if let Ok(b) = fs::read(self.dir.join(name)) {
                    files.insert(name.to_string(), sha256_hex(&b));
                }
            }
            let m = Manifest { files, dataset_manifest_hash: None, git_commit: None };
            fs::write(self.dir.join(MANIFEST), serde_json::to_vec(&m).unwrap()).unwrap();
        }

        fn tensor(&self, name: &str) -> &[f32] {
            &self.tensors.iter().find(|(n, ..)| n == name).unwrap().2
        }

        /// The network of docs/sensing.md in f64, one viewpoint at a time.
        fn reference(&self, mu: &[f32], logvar: &[f32], b: usize) -> f64 {
            let (d, nv) = (self.spec.latent_dim, self.spec.n_viewpoints);
            let mut x: Vec<f64> = mu.iter().chain(logvar).map(|&v| v as f64).collect();
            x.extend((0..nv).map(|i| if i == b { 1.0 } else { 0.0 }));
            assert_eq!(x.len(), 2 * d + nv);
            let dense = |x: &[f64], prefix: &str, silu: bool| -> Vec<f64> {
                let w = self.tensor(&format!("{prefix}.weight"));
                let bias = self.tensor(&format!("{prefix}.bias"));
                (0..bias.len())
                    .map(|o| {
                        let mut y = bias[o] as f64;
                        for (i, xi) in x.iter().enumerate() {
                            y += w[o * x.len() + i] as f64 * xi;
                        }
                        if silu { y / (1.0 + (-y).exp()) } else { y }
                    })
                    .collect()
            };
            for i in 0..self.spec.hidden.len() {
                x = dense(&x, &format!("layers.{i}"), true);
            }
            dense(&x, "out", false)[0]
        }
    }

    impl Drop for Fixture {
        fn drop(&mut self) {
            let _ = fs::remove_dir_all(&self.dir);
        }
    }

    fn latent(d: usize, seed: u64) -> (Vec<f32>, Vec<f32>) {
        let mut s = seed;
        let mu = (0..d).map(|_| 2.0 * lcg(&mut s)).collect();
        let logvar = (0..d).map(|_| -2.0 + lcg(&mut s)).collect();
        (mu, logvar)
    }

    #[test]
    fn forward_matches_the_reference_network_for_every_viewpoint() {
        for (tag, hidden) in [("two", vec![16, 12]), ("one", vec![9]), ("none", vec![])] {
            let f = Fixture::new(tag, 6, 5, hidden);
            let acq = Acquisition::load(&f.dir).unwrap();
            assert_eq!((acq.latent_dim(), acq.n_viewpoints()), (6, 5));
            for seed in 0..4 {
                let (mu, logvar) = latent(6, seed);
                let got = acq.scores(&mu, &logvar).unwrap();
                for (b, &g) in got.iter().enumerate() {
                    let want = f.reference(&mu, &logvar, b);
                    assert!((g as f64 - want).abs() < 1e-5 * (1.0 + want.abs()), "{tag} b {b}: {g} vs {want}");
                }
                let (best, scores) = acq.best_viewpoint(&mu, &logvar).unwrap();
                assert_eq!(scores, got);
                assert!(got.iter().all(|&x| x <= got[best]));
            }
        }
    }

    #[test]
    fn argmax_ties_go_to_the_smallest_index() {
        assert_eq!(argmax_first(&[0.1, 0.3, 0.3, 0.2]), Some(1));
        assert_eq!(argmax_first(&[0.5, 0.5]), Some(0));
        assert_eq!(argmax_first(&[f32::NAN, -1.0, -1.0]), Some(1));
        assert_eq!(argmax_first(&[f32::NAN]), None);
        assert_eq!(argmax_first(&[]), None);
    }

    #[test]
    fn scratch_reuse_and_bad_inputs() {
        let f = Fixture::new("inputs", 4, 3, vec![8]);
        let acq = Acquisition::load(&f.dir).unwrap();
        let mut scratch = AcquisitionScratch::default();
        let (mu, logvar) = latent(4, 9);
        let mut a = [0.0; 3];
        let mut b = [0.0; 3];
        acq.scores_into(&mu, &logvar, &mut a, &mut scratch).unwrap();
        acq.scores_into(&mu, &logvar, &mut b, &mut scratch).unwrap();
        assert_eq!(a, b);
        assert!(matches!(acq.scores(&mu[..3], &logvar), Err(Error::InputShape { name: "mu", .. })));
        let mut nan = logvar.clone();
        nan[2] = f32::NAN;
        assert!(matches!(acq.scores(&mu, &nan), Err(Error::NonFiniteInput { name: "logvar", index: 2 })));
        assert!(matches!(
            acq.scores_into(&mu, &logvar, &mut [0.0; 2], &mut scratch),
            Err(Error::InputShape { name: "out", .. })
        ));
    }

    #[test]
    fn the_first_view_is_never_chosen() {
        // fusion_inside_encoder, extended (issue 15): re-fusing the current view gains
        // nothing (docs/sensing.md), so the argmax runs over the other viewpoints.
        let mut f = Fixture::new("first-view", 4, 5, vec![8]);
        let scores = [0.1_f32, 0.9, 0.3, 0.9, 0.2];
        assert_eq!(Acquisition::load(&f.dir).unwrap().choose(&scores), Some(1));
        f.spec.first_view = Some(1);
        f.write();
        let acq = Acquisition::load(&f.dir).unwrap();
        assert_eq!(acq.choose(&scores), Some(3));
        assert_eq!(acq.choose(&[f32::NAN, 1.0, f32::NAN, f32::NAN, f32::NAN]), None);
        for seed in 0..32 {
            let (mu, logvar) = latent(4, seed);
            assert_ne!(acq.best_viewpoint(&mu, &logvar).unwrap().0, 1);
        }
        f.spec.first_view = Some(5);
        f.write();
        let e = load_err(&f).to_string();
        assert!(e.contains("first_view") && e.contains("5 is not one of the 5 viewpoints"), "{e}");
    }

    fn load_err(f: &Fixture) -> Error {
        Acquisition::load(&f.dir).expect_err("the acquisition files must be refused")
    }

    #[test]
    fn bad_tensors_are_named() {
        let f = Fixture::new("tensors", 4, 3, vec![8]);
        let json = serde_json::to_string(&f.spec).unwrap();
        let mut t = f.raw();
        t.retain(|(n, ..)| n != "layers.0.bias");
        f.write_raw(&json, &t);
        assert!(
            matches!(load_err(&f), Error::MissingTensor { tensor, file } if tensor == "layers.0.bias" && file.ends_with(ACQ_WEIGHTS))
        );

        let mut t = f.raw();
        t.push(("extra".into(), Dtype::F32, vec![1], vec![0; 4]));
        f.write_raw(&json, &t);
        assert!(matches!(load_err(&f), Error::UnexpectedTensor { tensor, .. } if tensor == "extra"));

        let mut t = f.raw();
        t.iter_mut().find(|(n, ..)| n == "layers.0.weight").unwrap().2 = vec![11, 8];
        f.write_raw(&json, &t);
        match load_err(&f) {
            Error::ShapeMismatch { tensor, expected, found, .. } => {
                assert_eq!((tensor.as_str(), expected, found), ("layers.0.weight", vec![8, 11], vec![11, 8]));
            }
            e => panic!("wrong error: {e}"),
        }

        let mut t = f.raw();
        t.iter_mut().find(|(n, ..)| n == "out.bias").unwrap().1 = Dtype::I32;
        f.write_raw(&json, &t);
        assert!(
            matches!(load_err(&f), Error::DtypeMismatch { tensor, found, .. } if tensor == "out.bias" && found == "I32")
        );

        let mut t = f.raw();
        t.iter_mut().find(|(n, ..)| n == "out.weight").unwrap().3[4..8].copy_from_slice(&f32::INFINITY.to_le_bytes());
        f.write_raw(&json, &t);
        assert!(matches!(load_err(&f), Error::NonFiniteWeight { tensor, index: 1, .. } if tensor == "out.weight"));

        f.write();
        fs::write(f.dir.join(ACQ_WEIGHTS), b"\x08\x00\x00\x00\x00\x00\x00\x00{\"a\":").unwrap();
        f.rehash();
        assert!(matches!(load_err(&f), Error::Safetensors { file, .. } if file.ends_with(ACQ_WEIGHTS)));
    }

    #[test]
    fn bad_fields_are_named() {
        let f = Fixture::new("fields", 4, 3, vec![8]);
        let raw = f.raw();
        let with = |edit: &dyn Fn(&mut serde_json::Value)| {
            let mut v = serde_json::to_value(&f.spec).unwrap();
            edit(&mut v);
            f.write_raw(&v.to_string(), &raw);
            load_err(&f)
        };
        let field_of = |e: Error| match e {
            Error::InvalidField { field, file, .. } => {
                assert!(file.ends_with(ACQ_JSON), "{}", file.display());
                field
            }
            e => panic!("wrong error: {e}"),
        };
        assert!(matches!(
            with(&|v| v["schema_version"] = 2.into()),
            Error::SchemaVersion { found: 2, supported: 1, .. }
        ));
        assert_eq!(field_of(with(&|v| v["latent_dim"] = 5.into())), "latent_dim");
        assert_eq!(field_of(with(&|v| v["n_viewpoints"] = 0.into())), "n_viewpoints");
        assert_eq!(field_of(with(&|v| v["hidden"] = serde_json::json!([0]))), "hidden");
        assert_eq!(field_of(with(&|v| v["activation"] = "relu".into())), "activation");
        assert_eq!(field_of(with(&|v| v["input"] = serde_json::json!(["mu", "logvar"]))), "input");
        assert_eq!(field_of(with(&|v| v["target"] = "u".into())), "target");
        assert!(matches!(with(&|v| v["bogus"] = 1.into()), Error::Json { message, .. } if message.contains("bogus")));
        assert!(matches!(
            with(&|v| { v.as_object_mut().unwrap().remove("config_hash"); }),
            Error::Json { message, .. } if message.contains("config_hash")
        ));
    }

    #[test]
    fn hashes_and_missing_files() {
        let f = Fixture::new("hash", 4, 3, vec![8]);
        assert!(Acquisition::load_optional(&f.dir).unwrap().is_some());
        // A changed file after the manifest was written.
        let mut bytes = fs::read(f.dir.join(ACQ_WEIGHTS)).unwrap();
        let last = bytes.len() - 1;
        bytes[last] ^= 1;
        fs::write(f.dir.join(ACQ_WEIGHTS), &bytes).unwrap();
        assert!(matches!(load_err(&f), Error::HashMismatch { file, .. } if file.ends_with(ACQ_WEIGHTS)));
        // Not listed in the manifest.
        f.write();
        let mpath = f.dir.join(MANIFEST);
        let mut m: Manifest = serde_json::from_slice(&fs::read(&mpath).unwrap()).unwrap();
        m.files.remove(ACQ_JSON);
        fs::write(&mpath, serde_json::to_vec(&m).unwrap()).unwrap();
        assert!(matches!(load_err(&f), Error::InvalidField { field, .. } if field == "files.acquisition.json"));
        // One file without the other: the missing one is named.
        f.write();
        fs::remove_file(f.dir.join(ACQ_JSON)).unwrap();
        assert!(matches!(Acquisition::load_optional(&f.dir), Err(Error::Io { file, .. }) if file.ends_with(ACQ_JSON)));
        // Neither: sensing is simply not available.
        fs::remove_file(f.dir.join(ACQ_WEIGHTS)).unwrap();
        assert!(Acquisition::load_optional(&f.dir).unwrap().is_none());
    }

    /// Fuzz regression (issue 18, `fuzz/` target acquisition_json): an
    /// `acquisition.json` whose `n_viewpoints` is near `usize::MAX` panicked
    /// in `input_dim` (attempt to add with overflow) instead of being refused.
    #[test]
    fn fuzz_regression_n_viewpoints_overflowing_the_input_width_is_refused() {
        for (d, nv) in [("8", "18446744073709551615"), ("9223372036854775808", "4")] {
            let text = format!(
                r#"{{"schema_version": 1, "latent_dim": {d}, "n_viewpoints": {nv}, "hidden": [4], "activation": "silu",
                "input": ["mu", "logvar", "viewpoint_one_hot"], "target": "ig_true", "config_hash": "x"}}"#
            );
            let err = parse_acquisition_spec(Path::new("acquisition.json"), text.as_bytes()).unwrap_err().to_string();
            assert!(
                err.contains("acquisition.json") && err.contains("n_viewpoints") && err.contains("overflows"),
                "{err}"
            );
        }
    }
}
