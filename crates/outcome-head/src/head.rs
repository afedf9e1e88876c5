//! The outcome head p_psi(y | z, a) and its batched forward pass.
//!
//! Layout (paper, "Corpus, Architecture, and Training"):
//!
//! ```text
//! x     = ((phi(a) - action_mean) / action_std,           per candidate
//!          (g - gripper.mean) / gripper.std)              phi: the action chart of head.json
//!         (crate::features); g the gripper descriptor of a head conditioned on the gripper
//!         (head.json `gripper`, set once with Head::set_gripper), absent otherwise
//! e     = silu(A_L ... silu(A_1 x + a_1) ... + a_L)        action MLP, per candidate
//! gamma = 1 + W_g z + b_g,  beta = W_b z + b_b             FiLM, per latent sample
//! h_0   = gamma * e + beta                                 per (z, a) pair
//! h_i   = silu(T_i h_{i-1} + t_i)                          trunk
//! out   = W_o h_L + b_o                                    6 outputs (docs/ARCHITECTURE.md)
//! ```
//!
//! [`Head::forward`] evaluates the K x N_a cross product: FiLM parameters once
//! per z, the action embedding once per a, and the trunk as one matrix product
//! per layer over all K * N_a pairs ([`crate::gemm`], one thread, the same
//! bits on every path), so the hot path has no per-pair allocation; buffers
//! live in a reusable [`Scratch`] (the large ones on cache lines). On AVX-512 with an even
//! number of pairs, the last trunk layer's SiLU writes its rows zipped in
//! pairs and the output layer runs the pair kernel
//! ([`crate::gemm::matmul_pairs`]); the bits are the same.

use std::path::Path;

use crate::aligned::Aligned;
use crate::bundle::{HeadBundle, HeadSpec, N_OUTPUTS};
use crate::error::{Error, Result};
use crate::features::ActionFeatures;
use crate::gemm::{Isa, PackedB, PairedB, matmul};
use crate::kernels;

/// One affine layer, `y = W x + b`, with `W` stored row-major (out x in) and
/// packed for the kernels of one path: `W^T` for the forward pass and `W` for
/// the reverse pass ([`PackedB`]).
#[derive(Debug, Clone)]
pub(crate) struct Dense {
    pub(crate) weight: Vec<f32>,
    pub(crate) bias: Vec<f32>,
    pub(crate) n_in: usize,
    pub(crate) n_out: usize,
    fwd: PackedB,
    bwd: PackedB,
    /// `W^T` for the row-pair kernel: a narrow layer (the output layer) on
    /// the AVX-512F path only ([`crate::gemm::matmul_pairs`]).
    pairs: Option<PairedB>,
}

impl Dense {
    fn take(bundle: &mut HeadBundle, prefix: &str, n_in: usize, n_out: usize) -> Result<Self> {
        let file = bundle.dir.join(crate::bundle::HEAD_WEIGHTS);
        Self::take_from(&mut bundle.tensors, &file, prefix, n_in, n_out)
    }

    /// Moves `{prefix}.weight` and `{prefix}.bias` out of validated tensors
    /// (`file` names the safetensors file if one is absent).
    pub(crate) fn take_from(
        tensors: &mut std::collections::BTreeMap<String, Vec<f32>>,
        file: &Path,
        prefix: &str,
        n_in: usize,
        n_out: usize,
    ) -> Result<Self> {
        let mut get = |suffix: &str| {
            let name = format!("{prefix}.{suffix}");
            tensors.remove(&name).ok_or_else(|| Error::MissingTensor { file: file.to_path_buf(), tensor: name })
        };
        let isa = crate::gemm::isa()?;
        Ok(Self::new(get("weight")?, get("bias")?, n_in, n_out, isa))
    }

    /// A layer of `weight` (n_out x n_in row-major) and `bias`, packed for `isa`.
    pub(crate) fn new(weight: Vec<f32>, bias: Vec<f32>, n_in: usize, n_out: usize, isa: Isa) -> Self {
        let fwd = PackedB::transposed(isa, &weight, n_out, n_in);
        let bwd = PackedB::plain(isa, &weight, n_out, n_in);
        let pairs = if isa == Isa::Avx512 { PairedB::transposed(&weight, n_out, n_in) } else { None };
        Self { weight, bias, n_in, n_out, fwd, bwd, pairs }
    }

    /// The path the layer's kernels run.
    pub(crate) fn isa(&self) -> Isa {
        self.fwd.isa()
    }

    /// The same layer packed for `isa` (which the caller checked is supported).
    pub(crate) fn repacked(&self, isa: Isa) -> Self {
        Self::new(self.weight.clone(), self.bias.clone(), self.n_in, self.n_out, isa)
    }

    /// `y = x W^T` for `rows` row-major inputs, then bias (and SiLU), each
    /// block of rows finished while it is in L1.
    pub(crate) fn apply(&self, x: &[f32], rows: usize, y: &mut [f32], silu: bool) {
        let isa = self.isa();
        let bias = &self.bias;
        if silu {
            matmul(x, rows, &self.fwd, y, &mut |blk| kernels::bias_silu(isa, blk, bias));
        } else {
            matmul(x, rows, &self.fwd, y, &mut |blk| kernels::add_bias(isa, blk, bias));
        }
    }

    /// [`Dense::apply`] with SiLU, the activations written to `zipped`
    /// (rows x n_out) in interleaved row pairs (`kernels::bias_silu_pairs`)
    /// for a next layer that runs [`crate::gemm::matmul_pairs`]; `y` is left
    /// holding the pre-activations. On AVX-512F, for an even `rows` (the
    /// blocks the product hands its epilogue are then whole pairs: 64 rows,
    /// and the even rest).
    fn apply_zipped(&self, x: &[f32], rows: usize, y: &mut [f32], zipped: &mut [f32]) {
        let bias = &self.bias;
        let mut at = 0;
        matmul(x, rows, &self.fwd, y, &mut |blk| {
            kernels::bias_silu_pairs(blk, bias, &mut zipped[at..at + blk.len()]);
            at += blk.len();
        });
    }

    /// Reverse mode: `g_x = g_y W` for `rows` row-major output gradients.
    pub(crate) fn backward(&self, g_y: &[f32], rows: usize, g_x: &mut [f32]) {
        matmul(g_y, rows, &self.bwd, g_x, &mut |_| {});
    }
}

/// Reusable buffers of [`Head::forward`]; they grow to the largest batch
/// seen and are never shrunk, so repeated calls do not allocate.
#[derive(Debug, Default, Clone)]
pub struct Scratch {
    norm: Vec<f32>,
    emb: [Vec<f32>; 2],
    gamma: Aligned,
    beta: Aligned,
    /// The trunk's ping-pong buffers, on cache lines (`crate::aligned`).
    pairs: [Aligned; 2],
    /// The last trunk layer's activations in row pairs (AVX-512F path).
    zipped: Aligned,
}

fn grow(buf: &mut Vec<f32>, len: usize) {
    if buf.len() < len {
        buf.resize(len, 0.0);
    }
}

/// A loaded outcome head.
#[derive(Debug, Clone)]
pub struct Head {
    spec: HeadSpec,
    features: ActionFeatures,
    pub(crate) action: Vec<Dense>,
    pub(crate) gamma: Dense,
    pub(crate) beta: Dense,
    pub(crate) trunk: Vec<Dense>,
    pub(crate) out: Dense,
    /// The gripper descriptor g as given and normalised (set by [`Head::set_gripper`]).
    gripper: Option<(Vec<f32>, Vec<f32>)>,
}

impl Head {
    /// Loads and validates the head of the bundle folder `dir`.
    pub fn load(dir: impl AsRef<Path>) -> Result<Self> {
        Self::from_bundle(HeadBundle::read(dir.as_ref())?)
    }

    /// Builds the head from an already validated bundle.
    pub fn from_bundle(mut bundle: HeadBundle) -> Result<Self> {
        let spec = bundle.spec.clone();
        let features = spec.features(&bundle.dir.join(crate::bundle::HEAD_JSON))?;
        let mut n_in = spec.input_dim();
        let mut action = Vec::new();
        for (i, &w) in spec.action_layers.iter().enumerate() {
            action.push(Dense::take(&mut bundle, &format!("action.{i}"), n_in, w)?);
            n_in = w;
        }
        let gamma = Dense::take(&mut bundle, "film.gamma", spec.latent_dim, n_in)?;
        let beta = Dense::take(&mut bundle, "film.beta", spec.latent_dim, n_in)?;
        let mut trunk = Vec::new();
        for (i, &w) in spec.trunk_layers.iter().enumerate() {
            trunk.push(Dense::take(&mut bundle, &format!("trunk.{i}"), n_in, w)?);
            n_in = w;
        }
        let out = Dense::take(&mut bundle, "out", n_in, N_OUTPUTS)?;
        Ok(Self { spec, features, action, gamma, beta, trunk, out, gripper: None })
    }

    /// Sets the gripper descriptor g of a head conditioned on the gripper (head.json `gripper`):
    /// every decision of this head is for that gripper.
    ///
    /// # Errors
    /// [`Error::Gripper`] for a head of one gripper (no `gripper` block: it means the gripper it
    /// was trained on); [`Error::InputShape`] for the wrong number of components;
    /// [`Error::GripperOutOfRange`] naming the first component outside the family's range.
    pub fn set_gripper(&mut self, g: &[f32]) -> Result<()> {
        let Some(spec) = &self.spec.gripper else {
            return Err(Error::Gripper {
                message: "this head has no gripper descriptor (head.json without `gripper`): it is the head \
                          of the one gripper it was trained on"
                    .into(),
            });
        };
        let norm = spec.normalise(g)?;
        self.gripper = Some((g.to_vec(), norm));
        Ok(())
    }

    /// The gripper descriptor set by [`Head::set_gripper`], if any.
    pub fn gripper(&self) -> Option<&[f32]> {
        self.gripper.as_ref().map(|(g, _)| g.as_slice())
    }

    /// The kernel path this head runs ([`crate::gemm`]): the process default
    /// ([`crate::gemm::isa`]) unless [`Head::with_isa`] changed it.
    pub fn isa(&self) -> Isa {
        self.out.isa()
    }

    /// The same head on the kernel path `isa` (weights repacked): for tests
    /// and replays that compare paths in one process. Every path returns the
    /// same bits.
    ///
    /// # Errors
    /// [`Error::InvalidArgument`] when this CPU lacks `isa`.
    pub fn with_isa(&self, isa: Isa) -> Result<Self> {
        if !isa.supported() {
            return Err(Error::InvalidArgument {
                name: "isa",
                message: format!("{} is not supported by this CPU", isa.name()),
            });
        }
        let re = |layers: &[Dense]| layers.iter().map(|l| l.repacked(isa)).collect();
        Ok(Self {
            spec: self.spec.clone(),
            features: self.features,
            action: re(&self.action),
            gamma: self.gamma.repacked(isa),
            beta: self.beta.repacked(isa),
            trunk: re(&self.trunk),
            out: self.out.repacked(isa),
            gripper: self.gripper.clone(),
        })
    }

    /// The action chart the action MLP reads (`action_features` of `head.json`).
    pub fn action_features(&self) -> ActionFeatures {
        self.features
    }

    /// The normalised inputs of the action MLP for `n_a` actions (row-major
    /// n_a x 7) into `x` (row-major n_a x [`HeadSpec::input_dim`]): each row
    /// `(phi(a) - action_mean) / action_std` for the chart's F features, then
    /// the normalised gripper descriptor of a head conditioned on it. The one
    /// input map of the action MLP, shared by [`Head::forward`] and the probe
    /// likelihood of [`crate::tta`]; the caller checked the gripper is set.
    pub(crate) fn normalised_features(&self, actions: &[f32], n_a: usize, x: &mut [f32]) {
        let a_dim = self.spec.action_dim;
        let f_dim = self.features.dim();
        let width = self.spec.input_dim();
        let (mean, std) = (&self.spec.action_mean, &self.spec.action_std);
        let g = self.gripper.as_ref().map_or(&[][..], |(_, n)| n.as_slice());
        for (dst, src) in x[..n_a * width].chunks_exact_mut(width).zip(actions[..n_a * a_dim].chunks_exact(a_dim)) {
            self.features.map(src, &mut dst[..f_dim]);
            for c in 0..f_dim {
                dst[c] = (dst[c] - mean[c]) / std[c];
            }
            dst[f_dim..].copy_from_slice(g);
        }
    }

    /// [`Error::Gripper`] when the head reads a gripper descriptor that was not set.
    pub(crate) fn check_gripper(&self) -> Result<()> {
        if self.spec.gripper.is_some() && self.gripper.is_none() {
            return Err(Error::Gripper {
                message: "this head is conditioned on the gripper (head.json `gripper`): set it with \
                          Head::set_gripper before scoring"
                    .into(),
            });
        }
        Ok(())
    }

    /// The layout read from `head.json`.
    pub fn spec(&self) -> &HeadSpec {
        &self.spec
    }

    /// Latent dimension d.
    pub fn latent_dim(&self) -> usize {
        self.spec.latent_dim
    }

    /// Number of weights (for the parameter count printed by tools).
    pub fn n_parameters(&self) -> usize {
        let count = |d: &Dense| d.weight.len() + d.bias.len();
        self.action.iter().map(count).sum::<usize>()
            + count(&self.gamma)
            + count(&self.beta)
            + self.trunk.iter().map(count).sum::<usize>()
            + count(&self.out)
    }

    /// Multiply-adds of one [`Head::forward`] call over `k` x `n_a` pairs,
    /// counted as 2 flops each (the figure the benchmark reports).
    pub fn flops(&self, k: usize, n_a: usize) -> f64 {
        let macs = |d: &Dense| (d.n_in * d.n_out) as f64;
        let per_a: f64 = self.action.iter().map(macs).sum();
        let per_z = macs(&self.gamma) + macs(&self.beta);
        let per_pair: f64 = self.trunk.iter().map(macs).sum::<f64>() + macs(&self.out);
        2.0 * (per_a * n_a as f64 + per_z * k as f64 + per_pair * (k * n_a) as f64)
    }

    /// Checks the shapes and finiteness of forward inputs.
    fn check_inputs(&self, z: &[f32], k: usize, actions: &[f32], n_a: usize) -> Result<()> {
        let d = self.spec.latent_dim;
        let a_dim = self.spec.action_dim;
        if z.len() != k * d {
            return Err(Error::InputShape {
                name: "z",
                expected: format!("{k} x {d} = {} values", k * d),
                found: format!("{} values", z.len()),
            });
        }
        if actions.len() != n_a * a_dim {
            return Err(Error::InputShape {
                name: "actions",
                expected: format!("{n_a} x {a_dim} = {} values", n_a * a_dim),
                found: format!("{} values", actions.len()),
            });
        }
        for (name, v) in [("z", z), ("actions", actions)] {
            if let Some(index) = v.iter().position(|x| !x.is_finite()) {
                return Err(Error::NonFiniteInput { name, index });
            }
        }
        self.check_gripper()
    }

    /// Evaluates the head on every pair of `k` latent samples `z` (row-major
    /// k x d) and `n_a` candidate actions (row-major n_a x 7).
    ///
    /// `out` receives k x n_a x 6 values: row `kk * n_a + j` holds the six
    /// outputs (docs/ARCHITECTURE.md, "The outcome head") for sample `kk` and action `j`.
    pub fn forward(
        &self,
        z: &[f32],
        k: usize,
        actions: &[f32],
        n_a: usize,
        out: &mut [f32],
        scratch: &mut Scratch,
    ) -> Result<()> {
        self.check_inputs(z, k, actions, n_a)?;
        if out.len() != k * n_a * N_OUTPUTS {
            return Err(Error::InputShape {
                name: "out",
                expected: format!("{k} x {n_a} x {N_OUTPUTS} values"),
                found: format!("{} values", out.len()),
            });
        }
        if k == 0 || n_a == 0 {
            return Ok(());
        }
        let widest = |layers: &[Dense]| layers.iter().map(|l| l.n_out).max().unwrap_or(0);
        let emb_width = self.gamma.n_out;

        // Action MLP, once per candidate.
        grow(&mut scratch.norm, n_a * self.spec.input_dim());
        self.normalised_features(actions, n_a, &mut scratch.norm);
        let w = widest(&self.action);
        grow(&mut scratch.emb[0], n_a * w);
        grow(&mut scratch.emb[1], n_a * w);
        let [e0, e1] = &mut scratch.emb;
        let mut emb: &mut Vec<f32> = e0;
        let mut spare: &mut Vec<f32> = e1;
        self.action[0].apply(&scratch.norm, n_a, emb, true);
        for layer in &self.action[1..] {
            layer.apply(emb, n_a, spare, true);
            std::mem::swap(&mut emb, &mut spare);
        }

        // FiLM parameters once per latent sample, the cross product, the trunk over all pairs.
        let pairs = k * n_a;
        let w = widest(&self.trunk).max(emb_width);
        let [p0, p1] = &mut scratch.pairs;
        p0.grow(pairs * w);
        p1.grow(pairs * w);
        let (p0, p1) = (p0.as_mut_slice(), p1.as_mut_slice());
        self.film_rows(z, k, &emb[..n_a * emb_width], n_a, &mut scratch.gamma, &mut scratch.beta, p0);
        self.trunk_rows(p0, p1, pairs, out, None, Some(&mut scratch.zipped));
        Ok(())
    }

    /// FiLM over the cross product of `k` latent rows `z` (k x d) and `n_a`
    /// action embeddings `emb` (n_a x E): row `kk * n_a + j` of `h` is
    /// `(1 + W_g z_kk + b_g) * e_j + W_b z_kk + b_b`; `gamma` and `beta` are
    /// work buffers. Shared by [`Head::forward`] and the probe likelihood, so
    /// both compute the same bits.
    pub(crate) fn film_rows(
        &self,
        z: &[f32],
        k: usize,
        emb: &[f32],
        n_a: usize,
        gamma: &mut Aligned,
        beta: &mut Aligned,
        h: &mut [f32],
    ) {
        let width = self.gamma.n_out;
        gamma.grow(k * width);
        beta.grow(k * width);
        let (gamma, beta) = (gamma.as_mut_slice(), beta.as_mut_slice());
        self.gamma.apply(z, k, gamma, false);
        for g in &mut gamma[..k * width] {
            *g += 1.0;
        }
        self.beta.apply(z, k, beta, false);
        kernels::film(
            self.isa(),
            &gamma[..k * width],
            &beta[..k * width],
            &emb[..n_a * width],
            width,
            &mut h[..k * n_a * width],
        );
    }

    /// The trunk and the output layer over `rows` FiLM rows in `h` (rows x E)
    /// into `out` (rows x 6); `h` and `spare` are ping-pong buffers of at
    /// least rows x the widest layer (their contents are overwritten). With
    /// `pre`, each trunk layer's pre-activation `T_i h + t_i` is pushed there
    /// (the probe's reverse pass needs them) and the SiLU runs after the bias
    /// instead of inside the matrix product's epilogue: the same bits either
    /// way (`kernels::bias_silu` is `add_bias` then `silu`, tested).
    ///
    /// With `zipped` (grown to rows x the last trunk width when used), no
    /// `pre`, an even `rows` and an output layer packed for the pair kernel
    /// (AVX-512F), the last trunk layer writes its activations there in row
    /// pairs and the output layer runs [`crate::gemm::matmul_pairs`] on them:
    /// the same bits as the plain path, in about half the output layer's time.
    pub(crate) fn trunk_rows(
        &self,
        h: &mut [f32],
        spare: &mut [f32],
        rows: usize,
        out: &mut [f32],
        mut pre: Option<&mut Vec<Vec<f32>>>,
        zipped: Option<&mut Aligned>,
    ) {
        let (mut h, mut spare) = (h, spare);
        let last = self.trunk.len().wrapping_sub(1);
        let mut pair_out = match (zipped, self.out.pairs.as_ref(), self.trunk.last()) {
            (Some(buf), Some(packed), Some(layer)) if pre.is_none() && rows.is_multiple_of(2) => {
                buf.grow(rows * layer.n_out);
                Some((buf.as_mut_slice(), packed))
            }
            _ => None,
        };
        for (i, layer) in self.trunk.iter().enumerate() {
            let n = rows * layer.n_out;
            match (pre.as_mut(), pair_out.as_mut()) {
                (None, Some((zip, packed))) if i == last => {
                    layer.apply_zipped(h, rows, spare, zip);
                    crate::gemm::matmul_pairs(zip, rows, packed, out);
                    return kernels::add_bias(self.isa(), &mut out[..rows * self.out.n_out], &self.out.bias);
                }
                (None, _) => layer.apply(h, rows, spare, true),
                (Some(keep), _) => {
                    layer.apply(h, rows, spare, false);
                    keep.push(spare[..n].to_vec());
                    kernels::silu(self.isa(), &mut spare[..n]);
                }
            }
            std::mem::swap(&mut h, &mut spare);
        }
        self.out.apply(h, rows, out, false);
    }

    /// [`Head::forward`] into a new vector with its own scratch.
    pub fn forward_vec(&self, z: &[f32], k: usize, actions: &[f32], n_a: usize) -> Result<Vec<f32>> {
        let mut out = vec![0.0; k * n_a * N_OUTPUTS];
        self.forward(z, k, actions, n_a, &mut out, &mut Scratch::default())?;
        Ok(out)
    }
}
