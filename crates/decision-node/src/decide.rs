//! The engine of Algorithm 2: a deterministic state machine that drives the
//! engine's parts in input order (docs/decision-node.md, "One decision").
//!
//! A latent goes through two stages:
//!
//! 1. [`Engine::score`] (pure): the input checks ([`crate::check`]), then
//!    scoring ([`crate::score`]: candidates, K latent samples, the head's s
//!    and v per candidate on `node.threads` threads, [`crate::pool`]) on the
//!    scene's persisted latent as it stands or the message's.
//! 2. [`Engine::decide`] (in input order): the latent the decision uses
//!    (persisted, re-assimilated from a new prior: [`crate::sensing`]),
//!    scoring again when that differs bitwise, Algorithm 2's rule
//!    ([`crate::rule`], a pure function: U, the filtered set, sense /
//!    abstain / act), the viewpoint of a sense verdict
//!    ([`crate::sensing::choose_viewpoint`]), the decision memory and scene
//!    state ([`crate::store`]), and the `/ob/decision` record, built in one
//!    place (`Engine::decision_record`).
//!
//! Feedback ([`Engine::on_feedback`]) computes err_t from the executed
//! action's prediction set at the q_hat its decision used and takes the
//! anchored ACI step (`conformal::Aci`). A `PROBE` feedback also runs probe
//! assimilation (Eq. tta) from the latent its decision used and persists the
//! posterior for the scene (docs/sensing.md). The engine's state is the ACI
//! level, the decision memory and the per-scene state (sensing budget,
//! outstanding sense verdict, stored probes, persisted latent), all driven by
//! the inputs alone, so a replay of the logged inputs reproduces every output.
//!
//! Stage 1 scores on the scene's persisted latent as it stands when the
//! stage runs; stage 2 resolves the latent the decision uses, in order, and
//! scores again when that differs (bitwise), so the result never depends on
//! how inputs were batched or on the thread count.

use conformal::{AcceptRule, Aci, AciConfig, Filter, PredictionSet, Projection};
use outcome_head::{Acquisition, AcquisitionScratch, Gaussian, Head, Outcome};

use crate::bundle::Bundle;
use crate::check;
pub use crate::check::Reject;
use crate::config::NodeConfig;
use crate::error::{Error, Result};
use crate::msg::{
    ACTION_DIM, DecisionMsg, FEEDBACK_FLAG_PROBE, FeedbackMsg, LATENT_FLAG_REENCODED, LATENT_FLAG_SENSE_RESPONSE,
    LatentMsg, RejectCode, Verdict, bytes_of,
};
use crate::pool::{Pool, SharedPool};
use crate::record::{
    AciRecord, DecisionRecord, DecisionTiming, J32, J64, LatentUsedRecord, ProbeRecord, RejectRecord, RngRecord, hex,
    j32s,
};
use crate::rng::RHO_KEY_TAG;
use crate::rule::{RuleInput, RuleOutcome, rule};
use crate::score;
pub use crate::score::{Scored, Workspace};
use crate::sensing;
use crate::store::{Bounded, Probe, Scenes};

/// Latent flags that make a latent a new prior for its scene.
const NEW_PRIOR: u32 = LATENT_FLAG_REENCODED | LATENT_FLAG_SENSE_RESPONSE;

/// What a decided (not rejected) latent adds to its `/ob/decision` record.
struct Decided<'a> {
    scored: &'a Scored,
    filtered: &'a [usize],
    alpha: &'a [f32],
    sense_response_to: Option<u64>,
    latent_used: LatentUsedRecord,
}

/// What the engine answers to one latent.
#[derive(Debug, Clone)]
pub struct LatentOutcome {
    /// The message to publish.
    pub msg: DecisionMsg,
    /// The `/ob/decision` record (its timing still zero).
    pub record: DecisionRecord,
    /// The `/ob/reject` record, when rejected.
    pub reject: Option<RejectRecord>,
    /// The `/ob/probe` record, when this latent was a new prior and the
    /// scene's stored probes were re-assimilated from it.
    pub probe: Option<ProbeRecord>,
}

/// What the engine answers to one feedback message.
#[derive(Debug, Clone)]
pub enum FeedbackOutcome {
    /// The feedback was used: the `/ob/aci` record, and the `/ob/probe`
    /// record when it was a `PROBE` feedback and assimilation is enabled.
    Applied(AciRecord, Option<Box<ProbeRecord>>),
    /// The feedback was rejected: a verdict-3 message to publish and the record.
    Rejected(DecisionMsg, RejectRecord),
}

#[derive(Debug, Clone)]
struct Remembered {
    scene_id: u64,
    verdict: Verdict,
    action_index: i32,
    s_exec: f32,
    q_hat: f64,
    alpha_t: f64,
    feedback_seen: bool,
    /// The executed action (act verdicts).
    action: [f32; ACTION_DIM],
    /// The latent the decision used and the probes it carried (act verdicts).
    latent: Option<(Gaussian, u32)>,
}

fn same_bits(a: &Gaussian, b: &Gaussian) -> bool {
    let bits = |v: &[f32]| v.iter().map(|x| x.to_bits()).collect::<Vec<_>>();
    bits(&a.mu) == bits(&b.mu) && bits(&a.logvar) == bits(&b.logvar)
}

/// Counts of verdicts and rejects so far.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct Counts {
    /// Latents answered, by verdict code.
    pub verdicts: [u64; 4],
    /// Rejects by code.
    pub rejects: std::collections::BTreeMap<u32, u64>,
    /// All rejects (latent and feedback).
    pub rejects_total: u64,
    /// Feedback messages applied.
    pub feedback: u64,
    /// Miscovered feedback (err_t = 1).
    pub miscovered: u64,
    /// Persisted-latent updates (probe assimilations and re-assimilations).
    pub probe_updates: u64,
}

/// The decision node's logic and state, without any I/O.
#[derive(Debug, Clone)]
pub struct Engine {
    cfg: NodeConfig,
    head: Head,
    aci: Aci,
    acquisition: Option<Acquisition>,
    acq_scratch: AcquisitionScratch,
    rescore: Workspace,
    /// The decisions feedback may refer to (at most `node.decision_memory`).
    decisions: Bounded<u64, Remembered>,
    /// The per-scene state (at most `node.decision_memory` scenes and stored probes).
    scenes: Scenes,
    counts: Counts,
    /// The `node.threads - 1` scoring workers, started once (shared by clones).
    pool: SharedPool,
    /// `decision.tau_u`, resolved.
    tau_u: f64,
}

impl Engine {
    /// A fresh engine for a bundle and a validated config.
    ///
    /// # Errors
    /// [`Error::ConfigField`] when the ACI settings do not suit the calibration,
    /// [`Error::BundleField`] when the acquisition regressor's `n_viewpoints`
    /// differs from `[decision].n_viewpoints`, or when `decision.tau_u =
    /// "bundle"` and the bundle has no `sensing.json` ([`NodeConfig::resolve`]).
    pub fn new(bundle: &Bundle, mut cfg: NodeConfig) -> Result<Self> {
        cfg.resolve(bundle)?;
        let tau_u = cfg.decision.tau_u.value().unwrap_or(f64::INFINITY);
        if let Some(acq) = &bundle.acquisition
            && acq.n_viewpoints() != cfg.decision.n_viewpoints as usize
        {
            return Err(Error::BundleField {
                file: bundle.dir.join(outcome_head::acquisition::ACQ_JSON),
                field: "n_viewpoints".into(),
                reason: format!(
                    "{} differs from [decision].n_viewpoints = {} of the node config",
                    acq.n_viewpoints(),
                    cfg.decision.n_viewpoints
                ),
            });
        }
        let aci = Aci::with_config(
            bundle.calibration.clone(),
            AciConfig {
                target: bundle.calibration.alpha(),
                gamma: cfg.aci.gamma,
                alpha_1: None,
                projection: cfg.aci.projection.map(|[lower, upper]| Projection { lower, upper }),
            },
        )
        .map_err(|e| Error::ConfigField {
            file: "(config)".into(),
            field: "aci".into(),
            reason: e.to_string(),
        })?;
        let cfg_threads = cfg.node.threads.clamp(1, cfg.decision.k.max(1));
        let memory = cfg.node.decision_memory;
        Ok(Self {
            cfg,
            head: bundle.head.clone(),
            aci,
            acquisition: bundle.acquisition.clone(),
            acq_scratch: AcquisitionScratch::default(),
            rescore: Workspace::default(),
            decisions: Bounded::new(memory),
            scenes: Scenes::new(memory),
            counts: Counts::default(),
            pool: SharedPool::new(Pool::new(cfg_threads.saturating_sub(1))),
            tau_u,
        })
    }

    /// Whether sense verdicts can be issued (the bundle has acquisition files).
    pub fn sensing_enabled(&self) -> bool {
        self.acquisition.is_some()
    }

    /// The scene's persisted latent, if it has one.
    pub fn persisted_latent(&self, scene: u64) -> Option<&Gaussian> {
        self.scenes.get(scene).and_then(|s| s.persisted.as_ref()).map(|(g, _)| g)
    }

    /// The seq of the scene's outstanding sense verdict, if any.
    pub fn outstanding_sense(&self, scene: u64) -> Option<u64> {
        self.scenes.get(scene).and_then(|s| s.outstanding_sense)
    }

    /// The config.
    pub fn config(&self) -> &NodeConfig {
        &self.cfg
    }

    /// Counts so far.
    pub fn counts(&self) -> &Counts {
        &self.counts
    }

    /// The level the next decision uses.
    pub fn alpha_t(&self) -> f64 {
        self.aci.alpha_t()
    }

    /// The filter at the current level.
    pub fn filter(&self) -> Filter {
        self.aci.filter()
    }

    fn message_latent(&self, m: &LatentMsg) -> Gaussian {
        let d = self.head.latent_dim();
        Gaussian { mu: m.mu[..d].to_vec(), logvar: m.logvar[..d].to_vec() }
    }

    /// Draws ahead the latent samples' standard normals of the decision on
    /// `seq` into `ws` ([`crate::score::prepare`]; the same bits as drawing
    /// them when its message comes).
    pub fn prepare(&self, seq: u64, ws: &mut Workspace) {
        score::prepare(&self.head, &self.cfg, seq, ws);
    }

    /// Stage 1: validation, candidates, samples, s and v. Pure in `self`.
    /// A latent without new-prior flags is scored on the scene's persisted
    /// latent as it stands now (stage 2 checks it is still the one to use).
    pub fn score(&self, m: &LatentMsg, ws: &mut Workspace) -> Scored {
        if let Some(reject) = check::latent(m, self.head.latent_dim(), &self.cfg) {
            return Scored { reject: Some(reject), ..Scored::default() };
        }
        let latent = match self.persisted_latent(m.scene_id) {
            Some(p) if m.flags & NEW_PRIOR == 0 => p.clone(),
            _ => self.message_latent(m),
        };
        score::score_on(&self.head, &self.cfg, &self.pool, m, latent, ws)
    }

    /// Counts the reject and builds its `/ob/reject` record (`kind` is
    /// `latent` or `feedback`; `seq` the latent seq or the feedback's decision_seq).
    fn reject_record(&mut self, kind: &str, seq: u64, scene_id: u64, rej: Reject) -> RejectRecord {
        self.counts.rejects_total += 1;
        let c = self.counts.rejects.entry(rej.code as u32).or_insert(0);
        *c += 1;
        RejectRecord {
            kind: kind.into(),
            seq,
            scene_id,
            code: rej.code as u32,
            name: rej.code.name().into(),
            detail: rej.detail,
            count_total: self.counts.rejects_total,
            count_code: *c,
        }
    }

    /// Keeps what feedback on the decision `msg` will need: the executed
    /// action's s and the filter level the decision used.
    fn remember(
        &mut self,
        msg: &DecisionMsg,
        verdict: Verdict,
        q_hat: f64,
        alpha_t: f64,
        latent: Option<(Gaussian, u32)>,
    ) {
        let seq = msg.seq;
        let entry = Remembered {
            scene_id: msg.scene_id,
            verdict,
            action_index: msg.action_index,
            s_exec: msg.s,
            q_hat,
            alpha_t,
            feedback_seen: false,
            action: msg.action,
            latent,
        };
        self.decisions.insert(seq, entry);
    }

    fn sense_left(&self, scene: u64) -> u32 {
        self.scenes.sense_left(scene, self.cfg.decision.sense_budget)
    }

    /// A new prior for the scene: its stored probes are assimilated again
    /// from it, in order, and the result persisted. `None` (and no persisted
    /// latent) when the scene has no stored probes.
    fn reassimilate(&mut self, m: &LatentMsg, prior: &Gaussian) -> Option<(ProbeRecord, Option<(Gaussian, u32)>)> {
        let probes: Vec<Probe> = self.scenes.get(m.scene_id).map(|s| s.probes.iter().copied().collect())?;
        if probes.is_empty() {
            if let Some(state) = self.scenes.get_mut(m.scene_id) {
                state.persisted = None;
            }
            return None;
        }
        let chain = sensing::reassimilate(&self.head, &self.cfg, prior, &probes);
        let persisted = chain.error.is_none().then(|| (chain.latent.clone(), probes.len() as u32));
        let seqs = probes.iter().map(|p| p.decision_seq).collect();
        let shown = if chain.error.is_none() { &chain.latent } else { prior };
        let record = sensing::probe_record(
            &self.cfg,
            "reassimilated",
            m.seq,
            m.scene_id,
            seqs,
            prior,
            shown,
            chain.last.as_ref(),
            chain.error.clone(),
        );
        self.counts.probe_updates += 1;
        if let Some(state) = self.scenes.get_mut(m.scene_id) {
            state.persisted = persisted.clone();
        }
        Some((record, persisted))
    }

    /// The `/ob/decision` record of one latent, the one place it is built:
    /// from the published message, the verdict (with the reject code when
    /// rejected), the filter level used, the RNG streams, and, for a decided
    /// latent, what the decision computed. `sense_budget_left` is the
    /// scene's after this decision.
    #[allow(clippy::too_many_arguments)] // one record part each
    fn decision_record(
        &self,
        m: &LatentMsg,
        msg: &DecisionMsg,
        verdict: Verdict,
        reject: Option<RejectCode>,
        filter: &Filter,
        rng: RngRecord,
        decided: Option<Decided<'_>>,
    ) -> DecisionRecord {
        let (candidates, cand, cand_s, cand_v, filtered, alpha, sense_response_to, latent_used) = match decided {
            None => ("none", Vec::new(), Vec::new(), Vec::new(), Vec::new(), Vec::new(), None, None),
            Some(d) => (
                if d.scored.from_rho { "rho" } else { "message" },
                if d.scored.from_rho { j32s(&d.scored.cand) } else { Vec::new() },
                j32s(&d.scored.s),
                j32s(&d.scored.v),
                d.filtered.iter().map(|&j| j as u32).collect(),
                j32s(d.alpha),
                d.sense_response_to,
                Some(d.latent_used),
            ),
        };
        DecisionRecord {
            seq: m.seq,
            scene_id: m.scene_id,
            stamp_ns: m.stamp_ns,
            verdict: msg.verdict,
            verdict_name: verdict.name().into(),
            reject_code: msg.reject_code,
            reject_name: reject.map(|c| c.name().into()),
            action_index: msg.action_index,
            viewpoint: msg.viewpoint,
            n_filtered: msg.n_filtered,
            n_cand: msg.n_cand,
            action: j32s(&msg.action),
            s: J32(msg.s),
            v: J32(msg.v),
            u: J32(msg.u),
            q_hat: J64(filter.q_hat),
            alpha_t: filter.alpha_t,
            candidates: candidates.into(),
            cand,
            cand_s,
            cand_v,
            filtered,
            sense_budget_left: self.sense_left(m.scene_id),
            alpha,
            sense_response_to,
            latent_used,
            rng,
            payload: hex(bytes_of(msg)),
            timing: DecisionTiming::default(),
        }
    }

    /// The verdict-3 answer to a latent.
    fn reject_latent(
        &mut self,
        m: &LatentMsg,
        mut msg: DecisionMsg,
        rej: Reject,
        filter: Filter,
        rng: RngRecord,
        probe: Option<ProbeRecord>,
    ) -> LatentOutcome {
        msg.verdict = Verdict::Rejected as u32;
        msg.reject_code = rej.code as u32;
        msg.n_cand = m.n_cand;
        self.counts.verdicts[Verdict::Rejected as usize] += 1;
        self.remember(&msg, Verdict::Rejected, filter.q_hat, filter.alpha_t, None);
        let record = self.decision_record(m, &msg, Verdict::Rejected, Some(rej.code), &filter, rng, None);
        let reject = self.reject_record("latent", m.seq, m.scene_id, rej);
        LatentOutcome { msg, record, reject: Some(reject), probe }
    }

    /// Stage 2: the verdict, in input order. Updates the decision memory and
    /// the sensing budgets.
    pub fn decide(&mut self, m: &LatentMsg, scored: Scored) -> LatentOutcome {
        let filter = self.aci.filter();
        let q_hat32 = filter.q_hat as f32;
        let alpha32 = filter.alpha_t as f32;
        let k = self.cfg.decision.k as u32;
        let rng = RngRecord {
            seed: self.cfg.node.seed,
            stream: m.seq,
            k,
            cand_key: scored.from_rho.then_some(self.cfg.node.seed ^ RHO_KEY_TAG),
        };
        let mut msg = DecisionMsg {
            seq: m.seq,
            scene_id: m.scene_id,
            stamp_ns: m.stamp_ns,
            action_index: -1,
            viewpoint: -1,
            q_hat: q_hat32,
            alpha_t: alpha32,
            ..DecisionMsg::default()
        };
        let mut reject = scored.reject.clone();
        let mut sense_response_to = None;
        if reject.is_none() && m.flags & LATENT_FLAG_SENSE_RESPONSE != 0 {
            match self.outstanding_sense(m.scene_id) {
                Some(seq) => sense_response_to = Some(seq),
                None => {
                    reject = Some(Reject {
                        code: RejectCode::SenseUnknownScene,
                        detail: format!("scene {} has no outstanding sense verdict", m.scene_id),
                    });
                }
            }
        }
        if let Some(rej) = reject {
            return self.reject_latent(m, msg, rej, filter, rng, None);
        }

        // The latent this decision uses (docs/sensing.md).
        let mut probe = None;
        let message = self.message_latent(m);
        let (latent, source, carried) = if m.flags & NEW_PRIOR != 0 {
            if sense_response_to.is_some()
                && let Some(state) = self.scenes.get_mut(m.scene_id)
            {
                state.outstanding_sense = None;
            }
            match self.reassimilate(m, &message) {
                Some((record, Some((q, n)))) => {
                    probe = Some(record);
                    (q, "reassimilated", n)
                }
                Some((record, None)) => {
                    probe = Some(record);
                    (message, "message", 0)
                }
                None => (message, "message", 0),
            }
        } else if let Some(state) = self.scenes.get(m.scene_id)
            && let Some((q, n)) = &state.persisted
        {
            (q.clone(), "persisted", *n)
        } else {
            (message, "message", 0)
        };
        let scored = if scored.scored_on.as_ref().is_some_and(|g| same_bits(g, &latent)) {
            scored
        } else {
            let mut ws = std::mem::take(&mut self.rescore);
            let again = score::score_on(&self.head, &self.cfg, &self.pool, m, latent.clone(), &mut ws);
            self.rescore = ws;
            again
        };
        if let Some(rej) = scored.reject {
            return self.reject_latent(m, msg, rej, filter, rng, probe);
        }

        let n = scored.s.len();
        // Algorithm 2's rule (rule.rs): U, the filtered set, sense / abstain / act.
        let RuleOutcome { verdict, chosen, reported, filtered, u } = rule(&RuleInput {
            s: &scored.s,
            v: &scored.v,
            filter: &filter,
            lambda: self.cfg.decision.lambda,
            tau_u: self.tau_u,
            sense_budget_left: self.sense_left(m.scene_id),
            acquisition: self.acquisition.is_some(),
        });
        // Sense: b* = argmax_b alpha_omega on the latent used (sensing.rs).
        let mut alpha = Vec::new();
        let mut viewpoint = None;
        if verdict == Verdict::Sense
            && let Some(acq) = &self.acquisition
        {
            match sensing::choose_viewpoint(acq, &mut self.acq_scratch, &latent) {
                Ok((b, scores)) => {
                    viewpoint = Some(b);
                    alpha = scores;
                }
                Err(detail) => {
                    let rej = Reject { code: RejectCode::Internal, detail: format!("acquisition: {detail}") };
                    return self.reject_latent(m, msg, rej, filter, rng, probe);
                }
            }
        }
        if let Some(b) = viewpoint {
            self.scenes.use_sense(m.scene_id, m.seq);
            msg.viewpoint = b as i32;
        }
        msg.verdict = verdict as u32;
        msg.n_filtered = filtered.len() as u32;
        msg.n_cand = n as u32;
        msg.u = u;
        if let Some(j) = reported {
            msg.s = scored.s[j];
            msg.v = scored.v[j];
        }
        if let Some(j) = chosen {
            msg.action_index = j as i32;
            msg.action.copy_from_slice(&scored.cand[j * ACTION_DIM..(j + 1) * ACTION_DIM]);
        }
        self.counts.verdicts[verdict as usize] += 1;
        let latent_used = LatentUsedRecord {
            source: source.into(),
            probes: carried,
            mu: if source == "message" { Vec::new() } else { j32s(&latent.mu) },
            logvar: if source == "message" { Vec::new() } else { j32s(&latent.logvar) },
        };
        let keep = (verdict == Verdict::Act).then_some((latent, carried));
        self.remember(&msg, verdict, filter.q_hat, filter.alpha_t, keep);
        let decided = Decided { scored: &scored, filtered: &filtered, alpha: &alpha, sense_response_to, latent_used };
        let record = self.decision_record(m, &msg, verdict, None, &filter, rng, Some(decided));
        LatentOutcome { msg, record, reject: None, probe }
    }

    /// Both stages for one latent.
    pub fn on_latent(&mut self, m: &LatentMsg, ws: &mut Workspace) -> LatentOutcome {
        let scored = self.score(m, ws);
        self.decide(m, scored)
    }

    fn feedback_check(&self, f: &FeedbackMsg) -> std::result::Result<Remembered, Reject> {
        let reject = |code, detail: String| Err(Reject { code, detail });
        check::feedback_values(f)?;
        let probe = f.flags & FEEDBACK_FLAG_PROBE != 0;
        let Some(entry) = self.decisions.get(&f.decision_seq).cloned() else {
            return reject(
                if probe { RejectCode::ProbeWithoutDecision } else { RejectCode::FeedbackUnknownDecision },
                format!("no decision with seq {} in the last {}", f.decision_seq, self.cfg.node.decision_memory),
            );
        };
        if entry.scene_id != f.scene_id {
            return reject(
                RejectCode::FeedbackSceneMismatch,
                format!("scene_id = {}, the decision's is {}", f.scene_id, entry.scene_id),
            );
        }
        if entry.verdict != Verdict::Act {
            return reject(
                if probe { RejectCode::ProbeWithoutDecision } else { RejectCode::FeedbackNotActed },
                format!("decision {} was {}", f.decision_seq, entry.verdict.name()),
            );
        }
        if entry.feedback_seen {
            return reject(RejectCode::FeedbackDuplicate, format!("decision {} already has feedback", f.decision_seq));
        }
        Ok(entry)
    }

    /// Feedback for an executed action: err_t and the anchored ACI step, or a reject.
    pub fn on_feedback(&mut self, f: &FeedbackMsg) -> FeedbackOutcome {
        match self.feedback_check(f) {
            Err(rej) => {
                let filter = self.aci.filter();
                let msg = DecisionMsg {
                    seq: f.decision_seq,
                    scene_id: f.scene_id,
                    stamp_ns: f.stamp_ns,
                    verdict: Verdict::Rejected as u32,
                    reject_code: rej.code as u32,
                    action_index: -1,
                    viewpoint: -1,
                    q_hat: filter.q_hat as f32,
                    alpha_t: filter.alpha_t as f32,
                    ..DecisionMsg::default()
                };
                let record = self.reject_record("feedback", f.decision_seq, f.scene_id, rej);
                FeedbackOutcome::Rejected(msg, record)
            }
            Ok(entry) => {
                if let Some(e) = self.decisions.get_mut(&f.decision_seq) {
                    e.feedback_seen = true;
                }
                let set = PredictionSet::new(entry.s_exec as f64, entry.q_hat);
                let protocol = self.aci.calibration().protocol();
                let err = match protocol.rule() {
                    // Pairwise protocols: the label must be in C(o, a*).
                    AcceptRule::Singleton => !set.contains(f.success),
                    // Selected action: every accepted candidate must succeed.
                    AcceptRule::AboveThreshold => f.success == 0,
                };
                let step = self.cfg.aci.enabled.then(|| self.aci.update(err));
                self.counts.feedback += 1;
                self.counts.miscovered += u64::from(err);
                let probe = (f.flags & FEEDBACK_FLAG_PROBE != 0 && self.cfg.probe.enabled)
                    .then(|| self.assimilate_feedback(f, &entry))
                    .flatten();
                let aci = AciRecord {
                    decision_seq: f.decision_seq,
                    scene_id: f.scene_id,
                    action_index: entry.action_index,
                    s_exec: J32(entry.s_exec),
                    q_hat_decision: J64(entry.q_hat),
                    alpha_decision: entry.alpha_t,
                    protocol: protocol.as_str().into(),
                    prediction_set: match set {
                        PredictionSet::Empty => "empty",
                        PredictionSet::Zero => "zero",
                        PredictionSet::One => "one",
                        PredictionSet::Both => "both",
                    }
                    .into(),
                    success: f.success,
                    err,
                    step,
                    alpha_next: self.aci.alpha_t(),
                };
                FeedbackOutcome::Applied(aci, probe)
            }
        }
    }

    /// Probe assimilation of a valid `PROBE` feedback: from the latent its
    /// decision used, with the decision's action and the observed outcome,
    /// stream `decision_seq`; the posterior becomes the scene's persisted
    /// latent and the probe is stored for re-assimilation.
    fn assimilate_feedback(&mut self, f: &FeedbackMsg, entry: &Remembered) -> Option<Box<ProbeRecord>> {
        let (prior, carried) = entry.latent.clone()?;
        let probe = Probe {
            decision_seq: f.decision_seq,
            action: entry.action,
            outcome: Outcome { success: f.success == 1, margin: f.margin, slip: f.slip },
        };
        self.counts.probe_updates += 1;
        let seqs = vec![f.decision_seq];
        match sensing::assimilate_one(&self.head, &self.cfg, &prior, &probe) {
            Ok(res) => {
                let record = sensing::probe_record(
                    &self.cfg,
                    "probe",
                    f.decision_seq,
                    f.scene_id,
                    seqs,
                    &prior,
                    &res.posterior,
                    Some(&res),
                    None,
                );
                self.scenes.store_probe(f.scene_id, probe);
                self.scenes.scene_mut(f.scene_id).persisted = Some((res.posterior, carried + 1));
                Some(Box::new(record))
            }
            Err(e) => Some(Box::new(sensing::probe_record(
                &self.cfg,
                "probe",
                f.decision_seq,
                f.scene_id,
                seqs,
                &prior,
                &prior,
                None,
                Some(e),
            ))),
        }
    }
}
