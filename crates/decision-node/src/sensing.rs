//! Sensing and probes (docs/sensing.md), the parts of the engine that act
//! on a latent rather than on candidates: the sense verdict's viewpoint
//! (argmax_b alpha_omega over all viewpoints, ties to the smallest b), one
//! probe update (Eq. tta, `outcome_head::Head::assimilate_probe` with the
//! `[probe]` settings and the ChaCha20 stream (node seed, decision seq)),
//! the re-assimilation of a scene's stored probes from a new prior, and the
//! `/ob/probe` record. The engine ([`crate::decide`]) keeps the state these
//! read and write ([`crate::store::Scenes`]).

use outcome_head::{Acquisition, AcquisitionScratch, Assimilation, Gaussian, Head};

use crate::config::NodeConfig;
use crate::record::{J32, J64, ProbeRecord, j32s};
use crate::store::Probe;

fn finite(g: &Gaussian) -> bool {
    g.mu.iter().chain(&g.logvar).all(|x| x.is_finite())
}

/// The sense verdict's viewpoint: alpha_omega(mu, logvar, b) for every b on
/// `latent`, and the first argmax over the viewpoints other than the
/// regressor's first view ([`Acquisition::choose`]).
///
/// # Errors
/// What went wrong (the engine rejects the latent with `internal`).
pub fn choose_viewpoint(
    acq: &Acquisition,
    scratch: &mut AcquisitionScratch,
    latent: &Gaussian,
) -> Result<(usize, Vec<f32>), String> {
    let mut alpha = vec![0.0_f32; acq.n_viewpoints()];
    acq.scores_into(&latent.mu, &latent.logvar, &mut alpha, scratch).map_err(|e| e.to_string())?;
    let b = acq.choose(&alpha).ok_or_else(|| format!("alpha_omega gave {alpha:?}"))?;
    Ok((b, alpha))
}

/// One probe update (Eq. tta) from `prior`, ChaCha stream `decision_seq`
/// of the node seed.
///
/// # Errors
/// The head's error, or a non-finite posterior.
pub fn assimilate_one(head: &Head, cfg: &NodeConfig, prior: &Gaussian, probe: &Probe) -> Result<Assimilation, String> {
    let res = head
        .assimilate_probe(prior, &probe.action, probe.outcome, &cfg.probe.tta(), cfg.node.seed, probe.decision_seq)
        .map_err(|e| e.to_string())?;
    if !finite(&res.posterior) {
        return Err(format!("probe {}: the posterior is not finite", probe.decision_seq));
    }
    Ok(res)
}

/// The stored probes assimilated again from a new prior, in order.
#[derive(Debug, Clone)]
pub struct Chain {
    /// The latent after the last update that succeeded (the prior when none did).
    pub latent: Gaussian,
    /// That update.
    pub last: Option<Assimilation>,
    /// The first update's error, after which the chain stopped.
    pub error: Option<String>,
}

/// Assimilates `probes` in order from `prior`, stopping at the first error.
pub fn reassimilate(head: &Head, cfg: &NodeConfig, prior: &Gaussian, probes: &[Probe]) -> Chain {
    let mut chain = Chain { latent: prior.clone(), last: None, error: None };
    for probe in probes {
        match assimilate_one(head, cfg, &chain.latent, probe) {
            Ok(res) => {
                chain.latent = res.posterior.clone();
                chain.last = Some(res);
            }
            Err(e) => {
                chain.error = Some(e);
                break;
            }
        }
    }
    chain
}

/// The `/ob/probe` record of one update of a scene's persisted latent
/// (`kind` `probe` or `reassimilated`).
#[allow(clippy::too_many_arguments)] // one record field each
pub fn probe_record(
    cfg: &NodeConfig,
    kind: &str,
    seq: u64,
    scene_id: u64,
    probes: Vec<u64>,
    prior: &Gaussian,
    posterior: &Gaussian,
    last: Option<&Assimilation>,
    error: Option<String>,
) -> ProbeRecord {
    let p = &cfg.probe;
    ProbeRecord {
        kind: kind.into(),
        seq,
        scene_id,
        probes,
        seed: cfg.node.seed,
        steps: p.steps,
        samples: p.samples,
        step_size: J32(p.step_size),
        trust_radius: J32(p.trust_radius),
        lambda: J32(p.tta().lambda),
        prior_mu: j32s(&prior.mu),
        prior_logvar: j32s(&prior.logvar),
        mu: j32s(&posterior.mu),
        logvar: j32s(&posterior.logvar),
        losses: last.map(|a| a.losses.iter().map(|&l| J64(l)).collect()).unwrap_or_default(),
        mean_shift: J64(last.map_or(0.0, |a| a.mean_shift)),
        error,
    }
}
