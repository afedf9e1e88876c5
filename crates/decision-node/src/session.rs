//! One node session without the transport: the engine plus the MCAP log,
//! processing inputs in arrival order exactly as the serving loop does
//! (input record, stage 1, stage 2, publish, probe record, reject record,
//! decision record; for feedback: input record, aci or reject record, probe record).
//! The serving loop ([`crate::ipc::serve`]), the benchmark and the tests all
//! drive this one type, so what they log is what the node logs.

use crate::bundle::Bundle;
use crate::config::NodeConfig;
use crate::decide::{Engine, FeedbackOutcome, Workspace};
use crate::error::Result;
use crate::ipc::monotonic_ns;
use crate::log::{Channel, LogWriter};
use crate::msg::{DecisionMsg, FeedbackMsg, LatentMsg};
use crate::record::{DecisionTiming, FeedbackRecord, LatentRecord};

/// The engine and its log.
#[derive(Debug)]
pub struct Session {
    /// The decision logic and state.
    pub engine: Engine,
    /// The MCAP log.
    pub log: LogWriter,
    wss: Vec<Workspace>,
    threads: usize,
    /// Keep per-decision latencies.
    pub collect: bool,
    /// Receive-to-publish per decision, ns (when `collect`).
    pub recv_to_publish_ns: Vec<u64>,
    /// Receive-to-logged per decision, ns (when `collect`).
    pub recv_to_logged_ns: Vec<u64>,
}

impl Session {
    /// A fresh engine, the log at `cfg.node.log` created, the config record written.
    ///
    /// # Errors
    /// Engine, I/O or MCAP errors.
    pub fn create(bundle: &Bundle, cfg: NodeConfig) -> Result<Self> {
        let engine = Engine::new(bundle, cfg.clone())?;
        let mut log = LogWriter::create(&cfg.node.log, cfg.node.flush_every)?;
        log.write(Channel::Config, &crate::ipc::config_record(bundle, &cfg))?;
        log.flush()?;
        Ok(Self {
            engine,
            log,
            wss: vec![Workspace::default(); cfg.node.threads],
            threads: cfg.node.threads,
            collect: false,
            recv_to_publish_ns: Vec::new(),
            recv_to_logged_ns: Vec::new(),
        })
    }

    /// One feedback message; a reject is published as a verdict-3 decision.
    ///
    /// # Errors
    /// Log or publish errors.
    pub fn feedback(
        &mut self,
        f: &FeedbackMsg,
        recv_ns: u64,
        publish: &mut dyn FnMut(DecisionMsg) -> Result<()>,
    ) -> Result<()> {
        self.log.write(Channel::Feedback, &FeedbackRecord::of(f, recv_ns))?;
        match self.engine.on_feedback(f) {
            FeedbackOutcome::Applied(rec, probe) => {
                self.log.write(Channel::Aci, &rec)?;
                match probe {
                    Some(p) => self.log.write(Channel::Probe, &p),
                    None => Ok(()),
                }
            }
            FeedbackOutcome::Rejected(msg, rec) => {
                publish(msg)?;
                self.log.write(Channel::Reject, &rec)
            }
        }
    }

    /// A burst of latents (with their receive times), scored on the
    /// configured threads and decided in order.
    ///
    /// # Errors
    /// Log or publish errors.
    pub fn latents(
        &mut self,
        batch: &[(LatentMsg, u64)],
        publish: &mut dyn FnMut(DecisionMsg) -> Result<()>,
    ) -> Result<()> {
        let mut scored = if self.threads > 1 && batch.len() > 1 {
            let msgs: Vec<LatentMsg> = batch.iter().map(|(m, _)| *m).collect();
            Some(self.engine.score_batch(&msgs, self.threads, &mut self.wss).into_iter())
        } else {
            None
        };
        for (m, recv_ns) in batch {
            self.log.write(Channel::Latent, &LatentRecord::of(m, *recv_ns))?;
            let s = match scored.as_mut().and_then(Iterator::next) {
                Some(s) => s,
                None => self.engine.score(m, &mut self.wss[0]),
            };
            let mut out = self.engine.decide(m, s);
            publish(out.msg)?;
            let publish_ns = monotonic_ns();
            out.record.timing =
                DecisionTiming { recv_ns: *recv_ns, publish_ns, latency_ns: publish_ns.saturating_sub(*recv_ns) };
            if let Some(p) = &out.probe {
                self.log.write(Channel::Probe, p)?;
            }
            if let Some(rej) = &out.reject {
                self.log.write(Channel::Reject, rej)?;
            }
            self.log.write(Channel::Decision, &out.record)?;
            if self.collect {
                self.recv_to_publish_ns.push(out.record.timing.latency_ns);
                self.recv_to_logged_ns.push(monotonic_ns().saturating_sub(*recv_ns));
            }
        }
        Ok(())
    }

    /// Finishes the log (summary and footer).
    ///
    /// # Errors
    /// MCAP errors.
    pub fn finish(&mut self) -> Result<()> {
        self.log.finish()
    }
}
