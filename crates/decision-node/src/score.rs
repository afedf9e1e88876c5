//! Scoring one latent (docs/decision-node.md, "One decision", steps 3 and 4):
//! the candidates (the message's rows, or N_a draws from rho, [`crate::rng`]),
//! K latent samples from the ChaCha20 stream (node seed, decision seq), the
//! head's K x N_a rows on `node.threads` threads ([`crate::pool`]: block 0 on
//! the calling thread, block i on worker i - 1, a fixed partition of the
//! samples) and s and v reduced over the samples in sample order, so the
//! result is the same for any thread count. Pure in its inputs.
//!
//! The standard normals of a decision depend only on (node seed, seq, K x d),
//! so they can be drawn ahead: [`prepare`] draws them for the seq the node
//! expects next (the serving session calls it after each decision is
//! published, while it would otherwise wait), and the decision on that seq
//! scales them instead of drawing (`outcome_head::scale_normals`, the second
//! half of `sample_latents`: the same bits). Any other seq draws as usual.

use outcome_head::{
    Gaussian, Head, Mixture, N_OUTPUTS, Scratch, rng_for, sample_latents, scale_normals, standard_normals,
    success_moments,
};

use crate::check::Reject;
use crate::config::NodeConfig;
use crate::msg::{ACTION_DIM, LatentMsg, RejectCode};
use crate::pool::Pool;
use crate::rng::sample_candidates;

/// Buffers of [`crate::decide::Engine::score`]: the samples, head outputs, s and v of one
/// decision, and one head scratch per scoring thread.
#[derive(Debug, Default, Clone)]
pub struct Workspace {
    mix: Mixture,
    scratch: Vec<Scratch>,
    ahead: Ahead,
}

/// Standard normals drawn ahead ([`prepare`]) for one seq (with the node
/// seed and K x d of the config the workspace is used with).
#[derive(Debug, Default, Clone)]
struct Ahead {
    seq: Option<u64>,
    normals: Vec<f32>,
}

/// Draws the K x d standard normals of the decision on `seq` into `ws`,
/// ahead of its message; the next [`score_on`] with that seq uses them once.
pub fn prepare(head: &Head, cfg: &NodeConfig, seq: u64, ws: &mut Workspace) {
    let ahead = &mut ws.ahead;
    ahead.normals.resize(cfg.decision.k * head.latent_dim(), 0.0);
    standard_normals(&mut rng_for(cfg.node.seed, seq), &mut ahead.normals);
    ahead.seq = Some(seq);
}

impl Workspace {
    /// The seq whose normals are drawn ahead and not yet used.
    pub fn prepared(&self) -> Option<u64> {
        self.ahead.seq
    }
}

/// The result of the pure scoring stage of one latent.
#[derive(Debug, Clone, PartialEq, Default)]
pub struct Scored {
    /// Set when the latent is malformed.
    pub reject: Option<Reject>,
    /// The candidates came from rho.
    pub from_rho: bool,
    /// Candidates, row-major n x 7.
    pub cand: Vec<f32>,
    /// s per candidate.
    pub s: Vec<f32>,
    /// v per candidate.
    pub v: Vec<f32>,
    /// The latent s and v were computed on (`None` when rejected in validation).
    pub scored_on: Option<Gaussian>,
}

/// Candidates, samples, s and v of a validated message on `latent`.
pub fn score_on(
    head: &Head,
    cfg: &NodeConfig,
    pool: &Pool,
    m: &LatentMsg,
    latent: Gaussian,
    ws: &mut Workspace,
) -> Scored {
    let mut out = Scored::default();
    if m.n_cand == 0 {
        out.from_rho = true;
        sample_candidates(&cfg.rho, cfg.node.seed, m.seq, cfg.decision.n_a, &mut out.cand);
    } else {
        out.cand = m.cand[..m.n_cand as usize].iter().flatten().copied().collect();
    }
    if let Err(e) = mixture(head, cfg, pool, &latent, &out.cand, m.seq, ws) {
        return Scored { reject: Some(Reject { code: RejectCode::Internal, detail: e.to_string() }), ..out };
    }
    if let Some(j) = ws.mix.s.iter().zip(&ws.mix.v).position(|(s, v)| !(s.is_finite() && v.is_finite())) {
        let detail = format!("head gave s[{j}] = {}, v[{j}] = {}", ws.mix.s[j], ws.mix.v[j]);
        return Scored { reject: Some(Reject { code: RejectCode::Internal, detail }), ..out };
    }
    out.s = ws.mix.s.clone();
    out.v = ws.mix.v.clone();
    out.scored_on = Some(latent);
    out
}

/// s and v of `cand` (row-major n x 7) on `latent`: K samples from the
/// ChaCha20 stream (node seed, `stream`) on this thread, the K x n head
/// rows on `node.threads` threads (the samples split into contiguous
/// blocks of ceil(K / threads), block 0 on this thread and block i on
/// the engine's persistent worker i - 1 ([`crate::pool`]), each writing
/// its own rows), then s and v reduced over the samples in sample order after the
/// join (`outcome_head::success_moments`). Each head row depends on its
/// sample and candidate only, so the result is the same for every
/// thread count (and the same as `Head::mixture_into`).
fn mixture(
    head: &Head,
    cfg: &NodeConfig,
    pool: &Pool,
    latent: &Gaussian,
    cand: &[f32],
    stream: u64,
    ws: &mut Workspace,
) -> outcome_head::Result<()> {
    let (k, d, n_a) = (cfg.decision.k, head.latent_dim(), cand.len() / ACTION_DIM);
    let mix = &mut ws.mix;
    mix.z.resize(k * d, 0.0);
    let ahead = &mut ws.ahead;
    if ahead.seq.take() == Some(stream) {
        // The drawn-ahead buffer becomes the samples; the old one is redrawn by the next prepare.
        debug_assert_eq!(ahead.normals.len(), k * d);
        std::mem::swap(&mut mix.z, &mut ahead.normals);
        scale_normals(&latent.mu, &latent.logvar, k, &mut mix.z)?;
    } else {
        sample_latents(&latent.mu, &latent.logvar, k, cfg.node.seed, stream, &mut mix.z)?;
    }
    mix.outputs.resize(k * n_a * N_OUTPUTS, 0.0);
    let threads = cfg.node.threads.clamp(1, k.max(1));
    if ws.scratch.len() < threads {
        ws.scratch.resize_with(threads, Scratch::default);
    }
    if threads == 1 {
        head.forward(&mix.z, k, cand, n_a, &mut mix.outputs, &mut ws.scratch[0])?;
    } else {
        let per = k.div_ceil(threads);
        let blocks = k.div_ceil(per);
        let mut results: Vec<outcome_head::Result<()>> = (0..blocks).map(|_| Ok(())).collect();
        let mut tasks: Vec<_> = mix
            .z
            .chunks(per * d)
            .zip(mix.outputs.chunks_mut(per * n_a * N_OUTPUTS))
            .zip(&mut ws.scratch)
            .zip(&mut results)
            .map(|(((z, out), sc), res)| move || *res = head.forward(z, z.len() / d, cand, n_a, out, sc))
            .collect();
        // Block 0 on this thread, block i on the engine's worker i - 1.
        pool.run_each(&mut tasks);
        drop(tasks);
        // The first error in block order.
        results.into_iter().collect::<outcome_head::Result<Vec<()>>>()?;
    }
    mix.s.resize(n_a, 0.0);
    mix.v.resize(n_a, 0.0);
    success_moments(&mix.outputs, k, n_a, &mut mix.s, &mut mix.v);
    Ok(())
}
